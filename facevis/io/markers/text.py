"""What the two text marker formats share: decoding, numeric tables read a block at a time, row formatting.

Used by :mod:`facevis.io.markers.trc` (TRC) and :mod:`facevis.io.markers.csv` (the facevis
CSV); both formats are described in ``docs/formats/markers.rst``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from facevis.errors import FileFormatError
from facevis.io.markers.core import POSITION_EXPECTED, implausible, read_marker_file

__all__ = ["NumericTable", "check_coordinates", "check_last_line_end", "format_rows", "read_text"]

#: Rows converted to numbers at a time, so a large file never holds more than this many rows as
#: Python strings at once.
_ROWS_PER_BLOCK = 4096


def read_text(path: Path) -> str:
    """The text of a marker file: UTF-8 (with or without a BOM), else Latin-1.

    Parameters
    ----------
    path : pathlib.Path

    Returns
    -------
    str

    Raises
    ------
    FileFormatError
        The file is not a regular file or cannot be read
        (:func:`facevis.io.markers.core.open_marker_file`), is empty or
        blank, or holds a NUL byte in its first 4096 bytes (binary data).
    """
    raw = read_marker_file(path)
    if not raw.strip():
        raise FileFormatError(path, "the file is empty")
    if b"\x00" in raw[:4096]:
        raise FileFormatError(path, "binary data where a text file was expected")
    try:
        return raw.decode("utf-8-sig")
    except UnicodeDecodeError:
        return raw.decode("latin-1")


def _to_float(fields: list[str], width: int, path: Path, line_numbers: list[int], first_col: int = 1) -> np.ndarray:
    """Convert a row-major list of string fields (``width`` per row) to floats; '' is NaN."""
    flat = [f.strip() or "nan" for f in fields]
    try:
        return np.array(flat, dtype=np.float64).reshape(-1, width)
    except ValueError:
        pass
    for k, f in enumerate(flat):
        try:
            float(f)
        except ValueError:
            row, col = divmod(k, width)
            raise FileFormatError(path, f"line {line_numbers[row]}, column {col + first_col}: non-numeric value "
                                        f"{f[:40]!r}; expected a number or an empty field") from None
    raise FileFormatError(path, f"lines {line_numbers[0]}-{line_numbers[-1]}: values that are not numbers")


class NumericTable:
    """The numeric rows of a text file, converted to floats a block of rows at a time.

    Parameters
    ----------
    width : int
        Fields per row.
    path : pathlib.Path
        The file, named in the messages.
    first_col : int, optional
        The column number (1-based) of a row's first field, for the messages.

    Attributes
    ----------
    line_numbers : list of int
        The line number of every row converted so far.

    Examples
    --------
    >>> table = NumericTable(2, Path("m.csv"))
    >>> table.add(2, ["0.0", "1.5"])
    >>> table.add(3, ["0.1", ""])
    >>> table.array().tolist(), table.line_numbers
    ([[0.0, 1.5], [0.1, nan]], [2, 3])
    """

    def __init__(self, width: int, path: Path, first_col: int = 1):
        self.width, self.path, self.first_col = width, path, first_col
        self.line_numbers: list[int] = []
        self._fields: list[str] = []
        self._pending: list[int] = []
        self._blocks: list[np.ndarray] = []

    def add(self, line_number: int, row: list[str]) -> None:
        """Add one row of exactly ``width`` fields (an empty field is a missing value, NaN)."""
        self._fields.extend(row)
        self._pending.append(line_number)
        if len(self._pending) >= _ROWS_PER_BLOCK:
            self._flush()

    def _flush(self) -> None:
        if self._pending:
            self._blocks.append(_to_float(self._fields, self.width, self.path, self._pending, self.first_col))
            self.line_numbers.extend(self._pending)
            self._fields, self._pending = [], []

    def array(self) -> np.ndarray:
        """All the rows, shape ``(n_rows, width)``, float64.

        Raises
        ------
        FileFormatError
            A field is not a number, naming its line and column.
        """
        self._flush()
        if not self._blocks:
            return np.empty((0, self.width))
        return self._blocks[0] if len(self._blocks) == 1 else np.concatenate(self._blocks)


def check_coordinates(path: Path, values: np.ndarray, mm_per_unit: float, units: str,
                      line_numbers: list[int], first_col: int) -> None:
    """Refuse an infinite or absurd coordinate of a text table.

    Parameters
    ----------
    path : pathlib.Path
        The file, named in the message.
    values : ndarray, shape (n_rows, n_columns)
        The coordinates, in the file's unit.
    mm_per_unit : float
        Millimetres per unit of the file.
    units : str
        The file's unit, for the message.
    line_numbers : list of int
        The line of every row.
    first_col : int
        The column number (1-based) of ``values[:, 0]``.

    Raises
    ------
    FileFormatError
        The first value :func:`facevis.io.markers.core.implausible` finds, by line and column.
    """
    bad = implausible(values, mm_per_unit)
    if bad.any():
        row, col = (int(i) for i in np.argwhere(bad)[0])
        raise FileFormatError(path, f"line {line_numbers[row]}, column {col + first_col}: coordinate "
                                    f"{float(values[row, col])!r} {units}; {POSITION_EXPECTED}")


def check_last_line_end(path: Path, text: str, last_data_line: int, n_lines: int) -> None:
    """Refuse a text file whose last data line has no line end: it was cut, perhaps inside a number.

    Parameters
    ----------
    path : pathlib.Path
        The file, named in the message.
    text : str
        Its text.
    last_data_line : int
        The number (1-based) of its last data line.
    n_lines : int
        The number of lines of ``text``.

    Raises
    ------
    FileFormatError
        The last data line is the file's last line and ``text`` does not end with a line end.
    """
    if last_data_line == n_lines and not text.endswith(("\n", "\r")):
        raise FileFormatError(path, f"line {last_data_line}, the last data line, has no line end: the file is "
                                    "truncated (if it is complete, end its last line)")


def format_rows(first: np.ndarray, values: np.ndarray, *, head: str, decimals: int, sep: str) -> str:
    """The text of the data rows of a marker table, one line a row, NaN written as an empty field.

    Parameters
    ----------
    first : ndarray, shape (n_rows, k)
        The leading columns (frame number, time), formatted by ``head``.
    values : ndarray, shape (n_rows, n)
        The coordinates, written with ``decimals`` decimals.
    head : str
        A ``%`` format of the ``k`` leading columns.
    decimals : int
    sep : str
        The field separator.

    Returns
    -------
    str
        The rows, each ending with a newline.

    Examples
    --------
    >>> format_rows(np.array([[0.0]]), np.array([[1.0, np.nan]]), head="%.3f", decimals=2, sep=",").splitlines()
    ['0.000,1.00,']
    """
    fmt = head + (f"{sep}%.{decimals}f" * values.shape[1])
    rows = np.concatenate([first, values], axis=1)
    text = "\n".join(fmt % tuple(row) for row in rows.tolist())
    return text.replace("nan", "") + "\n"
