"""Marker trajectories: the :class:`MarkerData` container and its files.

Three file formats are read and written, chosen by the file extension:

``.c3d``
    The biomechanics standard, through `ezc3d <https://github.com/pyomeca/ezc3d>`_.
    POINT:UNITS (``mm``, ``cm`` or ``m``) is converted to mm; a sample is
    missing when its residual is negative or its coordinates are NaN.
``.trc``
    The tab-separated text format of Motion Analysis and OpenSim.
``.csv``
    The facevis CSV: a ``time_s`` column, then ``<name>_x,<name>_y,<name>_z``
    per marker, in mm.

In memory positions are always millimetres, shape ``(n_frames, n_markers, 3)``,
float64, with NaN where a marker is missing (DESIGN section 4).  A marker is
missing in a frame when any of its coordinates is: all three are then NaN.

Time convention: frame ``k`` is sampled at ``start_time_s + k / rate_hz``; the
recording lasts ``n_frames / rate_hz`` seconds (each frame stands for one
sample period), so its last frame is at ``start_time_s + duration_s - 1 / rate_hz``.

The file formats are described in ``docs/formats/markers.rst``.
"""

from __future__ import annotations

import logging
import math
import os
import struct
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ._atomic import atomic_path, check_not_input
from .errors import FileFormatError, InputError

__all__ = ["MARKER_EXTENSIONS", "MarkerData", "markers_info", "read_markers", "write_markers"]

log = logging.getLogger(__name__)

#: The marker file extensions facevis reads and writes.
MARKER_EXTENSIONS = (".c3d", ".trc", ".csv")

#: Millimetres per unit of every length unit a marker file may declare.
_MM_PER_UNIT = {"mm": 1.0, "cm": 10.0, "m": 1000.0}
_UNIT_ALIASES = {
    "mm": "mm", "millimeter": "mm", "millimeters": "mm", "millimetre": "mm", "millimetres": "mm",
    "cm": "cm", "centimeter": "cm", "centimeters": "cm", "centimetre": "cm", "centimetres": "cm",
    "m": "m", "meter": "m", "meters": "m", "metre": "m", "metres": "m",
}
#: Decimals written per unit, so that TRC/CSV files keep positions to 1e-6 mm.
_DECIMALS = {"mm": 6, "cm": 7, "m": 9}
#: Relative tolerance on the frame spacing of a CSV file.
CSV_RATE_TOLERANCE = 1e-6


def _canonical_units(text: str) -> str | None:
    """``'mm'``, ``'cm'`` or ``'m'`` for a units string, None if unknown."""
    return _UNIT_ALIASES.get(str(text).strip().lower())


# --------------------------------------------------------------------------------------------
# The container
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True, eq=False, repr=False)
class MarkerData:
    """Marker trajectories at a constant frame rate.

    Parameters
    ----------
    positions : array_like, shape (n_frames, n_markers, 3)
        Positions in mm; NaN where a marker is missing.  The array is copied
        and made read-only; a marker with any NaN coordinate in a frame gets
        NaN in all three.
    names : sequence of str
        One unique, non-empty name per marker (no tabs, newlines or
        surrounding spaces).
    rate_hz : float
        Frame rate, positive.
    start_time_s : float, optional
        Time of frame 0 in seconds (default 0).
    units : str, optional
        Length unit of the file the data came from (``'mm'``, ``'cm'`` or
        ``'m'``).  Informative only: ``positions`` are always in mm.
    source : str, optional
        Path of the file the data came from, or ``""``.

    Notes
    -----
    Frame ``k`` is at time ``start_time_s + k / rate_hz``; ``duration_s`` is
    ``n_frames / rate_hz``: each frame stands for one sample period, so the
    last frame lies one period before ``start_time_s + duration_s``.

    Examples
    --------
    >>> import numpy as np
    >>> pos = np.zeros((120, 2, 3))
    >>> pos[10:15, 1] = np.nan
    >>> data = MarkerData(pos, ("ULIP", "LLIP"), 60.0)
    >>> data.n_frames, data.n_markers, data.duration_s
    (120, 2, 2.0)
    >>> data.gaps()
    {'ULIP': [], 'LLIP': [(10, 5)]}
    """

    positions: np.ndarray
    names: tuple[str, ...]
    rate_hz: float
    start_time_s: float = 0.0
    units: str = "mm"
    source: str = ""

    def __post_init__(self):
        try:
            pos = np.array(self.positions, dtype=np.float64, copy=True, order="C")
        except (TypeError, ValueError) as exc:
            raise InputError(f"marker positions must be numeric: {exc}") from None
        if pos.ndim != 3 or pos.shape[2] != 3:
            raise InputError(f"marker positions must have shape (n_frames, n_markers, 3), got {pos.shape}")
        if pos.shape[0] == 0:
            raise InputError("marker data must hold at least one frame")
        if pos.shape[1] == 0:
            raise InputError("marker data must hold at least one marker")
        if np.isinf(pos).any():
            raise InputError("marker positions must be finite or NaN (missing), not infinite")
        pos[np.isnan(pos).any(axis=2)] = np.nan
        pos.setflags(write=False)

        if isinstance(self.names, str):
            raise InputError("marker names must be a sequence of str, not one str")
        names = tuple(self.names)
        for name in names:
            if not isinstance(name, str) or not name or name != name.strip() or any(c in name for c in "\t\r\n"):
                raise InputError(f"marker name {name!r} must be a non-empty str without tabs, newlines "
                                 "or surrounding spaces")
        if len(names) != pos.shape[1]:
            raise InputError(f"{len(names)} marker names for {pos.shape[1]} markers in the positions")
        dupes = sorted({n for n in names if names.count(n) > 1})
        if dupes:
            raise InputError(f"marker names must be unique; repeated: {', '.join(dupes)}")

        try:
            rate = float(self.rate_hz)
            start = float(self.start_time_s)
        except (TypeError, ValueError):
            raise InputError(f"rate_hz and start_time_s must be numbers, got {self.rate_hz!r}, "
                             f"{self.start_time_s!r}") from None
        if not (math.isfinite(rate) and rate > 0):
            raise InputError(f"rate_hz must be a positive number, got {self.rate_hz!r}")
        if not math.isfinite(start):
            raise InputError(f"start_time_s must be finite, got {self.start_time_s!r}")
        units = _canonical_units(self.units)
        if units is None:
            raise InputError(f"unknown units {self.units!r}; expected one of mm, cm, m")

        object.__setattr__(self, "positions", pos)
        object.__setattr__(self, "names", names)
        object.__setattr__(self, "rate_hz", rate)
        object.__setattr__(self, "start_time_s", start)
        object.__setattr__(self, "units", units)
        object.__setattr__(self, "source", os.fspath(self.source))

    def __repr__(self) -> str:
        return (f"MarkerData(n_frames={self.n_frames}, n_markers={self.n_markers}, rate_hz={self.rate_hz!r}, "
                f"start_time_s={self.start_time_s!r}, units={self.units!r}, source={self.source!r})")

    @property
    def n_frames(self) -> int:
        """Number of frames."""
        return self.positions.shape[0]

    @property
    def n_markers(self) -> int:
        """Number of markers."""
        return self.positions.shape[1]

    @property
    def times(self) -> np.ndarray:
        """Time of every frame in seconds, ``start_time_s + arange(n_frames) / rate_hz``."""
        return self.start_time_s + np.arange(self.n_frames, dtype=np.float64) / self.rate_hz

    @property
    def duration_s(self) -> float:
        """Length of the recording, ``n_frames / rate_hz`` seconds (one sample period per frame)."""
        return self.n_frames / self.rate_hz

    @property
    def missing(self) -> np.ndarray:
        """Boolean mask ``(n_frames, n_markers)``, True where a marker is missing."""
        return np.isnan(self.positions[:, :, 0])

    def select(self, names: Iterable[str] | str) -> MarkerData:
        """A new :class:`MarkerData` with only the given markers, in the given order.

        Parameters
        ----------
        names : str or iterable of str
            The markers to keep (a single str is one name).

        Returns
        -------
        MarkerData

        Raises
        ------
        InputError
            When a name is not among the markers (all such names are listed),
            is repeated, or no name is given.

        Examples
        --------
        >>> import numpy as np
        >>> data = MarkerData(np.zeros((3, 3, 3)), ("a", "b", "c"), 100.0)
        >>> data.select(["c", "a"]).names
        ('c', 'a')
        """
        wanted = [names] if isinstance(names, str) else list(names)
        if not wanted:
            raise InputError("select: no marker names given")
        index = {n: i for i, n in enumerate(self.names)}
        unknown = [n for n in wanted if n not in index]
        if unknown:
            where = f" of {self.source}" if self.source else ""
            raise InputError(f"select: no marker named {', '.join(map(repr, unknown))} among the "
                             f"{self.n_markers} markers{where} ({', '.join(self.names)})")
        return MarkerData(self.positions[:, [index[n] for n in wanted]], tuple(wanted), self.rate_hz,
                          start_time_s=self.start_time_s, units=self.units, source=self.source)

    def gaps(self) -> dict[str, list[tuple[int, int]]]:
        """Runs of missing frames per marker.

        Returns
        -------
        dict of str to list of (int, int)
            For every marker, in order, the ``(start_frame, length)`` of each
            run of consecutive missing frames; an empty list if none.

        Examples
        --------
        >>> import numpy as np
        >>> pos = np.zeros((6, 1, 3))
        >>> pos[[0, 3, 4]] = np.nan
        >>> MarkerData(pos, ("m",), 60.0).gaps()
        {'m': [(0, 1), (3, 2)]}
        """
        missing = self.missing
        out = {}
        for j, name in enumerate(self.names):
            edges = np.diff(np.concatenate(([0], missing[:, j].astype(np.int8), [0])))
            starts = np.flatnonzero(edges == 1)
            ends = np.flatnonzero(edges == -1)
            out[name] = [(int(s), int(e - s)) for s, e in zip(starts, ends, strict=True)]
        return out


def markers_info(data: MarkerData) -> dict:
    """A JSON-ready summary of marker data, as ``facevis markers info --json`` prints it.

    Parameters
    ----------
    data : MarkerData

    Returns
    -------
    dict
        ``markers`` (names), ``n_markers``, ``n_frames``, ``rate_hz``,
        ``duration_s``, ``start_time_s``, ``units`` (of the file),
        ``source``, and ``gaps``: per marker name a dict with ``n_missing``
        (number of missing frames) and ``runs`` (list of
        ``[start_frame, length]``).

    Examples
    --------
    >>> import numpy as np
    >>> pos = np.zeros((60, 1, 3))
    >>> pos[5:8] = np.nan
    >>> markers_info(MarkerData(pos, ("chin",), 60.0))["gaps"]
    {'chin': {'n_missing': 3, 'runs': [[5, 3]]}}
    """
    if not isinstance(data, MarkerData):
        raise InputError(f"markers_info expects MarkerData, got {type(data).__name__}")
    gaps = data.gaps()
    return {
        "source": data.source,
        "markers": list(data.names),
        "n_markers": data.n_markers,
        "n_frames": data.n_frames,
        "rate_hz": data.rate_hz,
        "duration_s": data.duration_s,
        "start_time_s": data.start_time_s,
        "units": data.units,
        "gaps": {name: {"n_missing": sum(length for _, length in runs), "runs": [list(r) for r in runs]}
                 for name, runs in gaps.items()},
    }


# --------------------------------------------------------------------------------------------
# Reading and writing: dispatch
# --------------------------------------------------------------------------------------------

def _extension(path: Path) -> str:
    ext = path.suffix.lower()
    if ext not in MARKER_EXTENSIONS:
        raise FileFormatError(path, f"unknown marker file extension {path.suffix!r}; "
                                    f"expected one of {', '.join(MARKER_EXTENSIONS)}")
    return ext


def read_markers(path: str | os.PathLike) -> MarkerData:
    """Read a marker file (C3D, TRC or facevis CSV, by extension).

    Parameters
    ----------
    path : str or os.PathLike
        A ``.c3d``, ``.trc`` or ``.csv`` file (case-insensitive extension).

    Returns
    -------
    MarkerData
        Positions converted to mm; ``units`` tells the units of the file,
        ``source`` its path.

    Raises
    ------
    FileFormatError
        When the file is missing, unreadable, damaged, has an unknown
        extension or units, non-numeric data, zero frames, or a header that
        disagrees with its data.  The message names the file.

    Examples
    --------
    >>> data = read_markers("sample_data/digital_speaker/markers.trc")   # doctest: +SKIP
    >>> data.positions.shape                                             # doctest: +SKIP
    (300, 23, 3)
    """
    path = Path(path)
    reader = {".c3d": _read_c3d, ".trc": _read_trc, ".csv": _read_csv}[_extension(path)]
    if not path.is_file():
        raise FileFormatError(path, "no such file" if not path.exists() else "not a regular file")
    data = reader(path)
    log.debug("read %s: %d frames x %d markers at %g Hz (%s)", path, data.n_frames, data.n_markers,
              data.rate_hz, data.units)
    return data


def write_markers(data: MarkerData, path: str | os.PathLike, *, units: str = "mm") -> Path:
    """Write marker data as C3D, TRC or facevis CSV (by the extension of ``path``).

    The write is atomic (a temporary file, then a rename) and refuses to
    replace ``data.source``.

    Parameters
    ----------
    data : MarkerData
        The trajectories (positions in mm).
    path : str or os.PathLike
        The output file, ``.c3d``, ``.trc`` or ``.csv``.
    units : {'mm', 'cm', 'm'}, optional
        Length unit of the file (C3D POINT:UNITS, TRC Units).  The facevis
        CSV is always in mm.

    Returns
    -------
    pathlib.Path
        ``path``.

    Notes
    -----
    TRC and CSV keep positions to 1e-6 mm (enough decimals for the unit)
    and missing samples as empty fields.  C3D stores float32 values; missing
    samples are written as zeros with residual -1, and the file is read back
    through ezc3d to verify it before it replaces ``path``.  ``start_time_s``
    goes to the TRC Time column, the CSV ``time_s`` column, and the C3D
    header's first frame (when it is a whole number of frames, else the
    parameter FACEVIS:START_TIME).

    Examples
    --------
    >>> import numpy as np
    >>> data = MarkerData(np.zeros((10, 1, 3)), ("nose",), 60.0)
    >>> write_markers(data, tmp_path / "nose.trc")            # doctest: +SKIP
    PosixPath('.../nose.trc')
    """
    if not isinstance(data, MarkerData):
        raise InputError(f"write_markers expects MarkerData, got {type(data).__name__}")
    path = Path(path)
    ext = _extension(path)
    canonical = _canonical_units(units)
    if canonical is None:
        raise InputError(f"{path}: unknown units {units!r}; expected one of mm, cm, m")
    if ext == ".csv" and canonical != "mm":
        raise InputError(f"{path}: the facevis CSV is always in mm, not {units!r}")
    if data.source:
        check_not_input(path, [data.source])
    writer = {".c3d": _write_c3d, ".trc": _write_trc, ".csv": _write_csv}[ext]
    with atomic_path(path) as tmp:
        writer(data, tmp, canonical, path)
    log.debug("wrote %s: %d frames x %d markers", path, data.n_frames, data.n_markers)
    return path


# --------------------------------------------------------------------------------------------
# Text helpers (TRC and CSV)
# --------------------------------------------------------------------------------------------

def _read_text(path: Path) -> str:
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise FileFormatError(path, f"cannot read the file ({exc.strerror or exc})") from None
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
    raise AssertionError("unreachable")  # pragma: no cover


def _format_rows(first: np.ndarray, values: np.ndarray, *, head: str, decimals: int, sep: str) -> str:
    """Text of the data rows: ``head`` formats ``first`` columns, then ``values`` with ``decimals``; NaN is empty."""
    fmt = head + (f"{sep}%.{decimals}f" * values.shape[1])
    rows = np.concatenate([first, values], axis=1)
    text = "\n".join(fmt % tuple(row) for row in rows.tolist())
    return text.replace("nan", "") + "\n"


# --------------------------------------------------------------------------------------------
# TRC
# --------------------------------------------------------------------------------------------

def _read_trc(path: Path) -> MarkerData:
    lines = _read_text(path).splitlines()
    if not lines[0].startswith("PathFileType"):
        raise FileFormatError(path, "not a TRC file: the first line should start with 'PathFileType'")
    if len(lines) < 5:
        raise FileFormatError(path, f"truncated TRC header: {len(lines)} lines, expected at least 5 "
                                    "(PathFileType, keys, values, marker names, X/Y/Z labels)")
    keys = [k.strip() for k in lines[1].split("\t")]
    values = [v.strip() for v in lines[2].split("\t")]
    if len(keys) == 1:
        keys, values = lines[1].split(), lines[2].split()
    header = dict(zip(keys, values, strict=False))

    def number(key, kind=float, required=True):
        text = header.get(key, "")
        if not text:
            if required:
                raise FileFormatError(path, f"TRC header lacks {key} (line 3)")
            return None
        try:
            value = kind(float(text)) if kind is int else kind(text)
        except ValueError:
            raise FileFormatError(path, f"TRC header {key} is {text!r}, expected a number") from None
        return value

    rate = number("DataRate", required=False) or number("CameraRate", required=False)
    if rate is None:
        raise FileFormatError(path, "TRC header gives neither DataRate nor CameraRate (line 3)")
    if not (math.isfinite(rate) and rate > 0):
        raise FileFormatError(path, f"TRC DataRate is {rate}, expected a positive rate")
    n_frames_header = number("NumFrames", int)
    n_markers = number("NumMarkers", int)
    units_text = header.get("Units", "")
    units = _canonical_units(units_text)
    if units is None:
        raise FileFormatError(path, f"unknown TRC units {units_text!r}; expected mm, cm or m")

    name_fields = lines[3].split("\t")
    if len(name_fields) == 1:
        name_fields = lines[3].split()
    names = [n.strip() for n in name_fields[2:] if n.strip()]
    n_xyz = len([f for f in lines[4].replace("\t", " ").split() if f])
    if len(names) != n_markers:
        raise FileFormatError(path, f"the TRC header declares NumMarkers={n_markers} but line 4 names "
                                    f"{len(names)} markers")
    if n_xyz != 3 * n_markers:
        raise FileFormatError(path, f"the TRC header declares NumMarkers={n_markers} but line 5 has {n_xyz} "
                                    f"coordinate labels, expected {3 * n_markers}")
    if len(set(names)) != len(names):
        dupes = sorted({n for n in names if names.count(n) > 1})
        raise FileFormatError(path, f"repeated marker names in the TRC header: {', '.join(dupes)}")

    width = 2 + 3 * n_markers
    fields: list[str] = []
    line_numbers: list[int] = []
    widest = 0
    for number_, line in enumerate(lines[5:], start=6):
        if not line.strip():
            continue
        row = line.split("\t") if "\t" in line else line.split()
        while len(row) > width and not row[-1].strip():
            row.pop()
        if len(row) > width:
            raise FileFormatError(path, f"line {number_} has {len(row)} columns, but the TRC header declares "
                                        f"{n_markers} markers ({width} columns)")
        widest = max(widest, len(row))
        fields.extend(row + [""] * (width - len(row)))
        line_numbers.append(number_)
    if not line_numbers:
        raise FileFormatError(path, "the TRC file holds zero frames")
    if widest < width:
        raise FileFormatError(path, f"the TRC header declares {n_markers} markers but the data rows hold at most "
                                    f"{(widest - 2) // 3} ({widest} columns, expected {width})")
    if len(line_numbers) != n_frames_header:
        raise FileFormatError(path, f"the TRC header declares NumFrames={n_frames_header} but the file has "
                                    f"{len(line_numbers)} data rows")
    table = _to_float(fields, width, path, line_numbers)
    start = float(table[0, 1])
    if not math.isfinite(start):
        raise FileFormatError(path, f"line {line_numbers[0]}: the Time of the first frame is missing")
    positions = table[:, 2:].reshape(-1, n_markers, 3) * _MM_PER_UNIT[units]
    try:
        return MarkerData(positions, tuple(names), rate, start_time_s=start, units=units, source=str(path))
    except InputError as exc:
        raise FileFormatError(path, str(exc)) from None


def _write_trc(data: MarkerData, tmp: Path, units: str, target: Path) -> None:
    m = data.n_markers
    rate = repr(data.rate_hz)
    head = [
        f"PathFileType\t4\t(X/Y/Z)\t{target.name}",
        "DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\tOrigDataRate\tOrigDataStartFrame\tOrigNumFrames",
        f"{rate}\t{rate}\t{data.n_frames}\t{m}\t{units}\t{rate}\t1\t{data.n_frames}",
        "Frame#\tTime\t" + "".join(f"{name}\t\t\t" for name in data.names),
        "\t\t" + "\t".join(f"X{i}\tY{i}\tZ{i}" for i in range(1, m + 1)),
        "",
    ]
    frames = np.arange(1, data.n_frames + 1, dtype=np.float64)[:, None]
    first = np.concatenate([frames, data.times[:, None]], axis=1)
    values = data.positions.reshape(data.n_frames, 3 * m) / _MM_PER_UNIT[units]
    body = _format_rows(first, values, head="%d\t%.9f", decimals=_DECIMALS[units], sep="\t")
    tmp.write_text("\n".join(head) + "\n" + body, encoding="utf-8", newline="\n")


# --------------------------------------------------------------------------------------------
# facevis CSV
# --------------------------------------------------------------------------------------------

def _read_csv(path: Path) -> MarkerData:
    lines = _read_text(path).splitlines()
    header = [h.strip() for h in lines[0].split(",")]
    if header[0] != "time_s":
        raise FileFormatError(path, f"not a facevis marker CSV: the first column is {header[0][:40]!r}, "
                                    "expected 'time_s'")
    cols = header[1:]
    if not cols or len(cols) % 3:
        raise FileFormatError(path, f"the CSV header has {len(cols)} columns after time_s, expected 3 per marker "
                                    "(<name>_x,<name>_y,<name>_z)")
    names = []
    for k in range(0, len(cols), 3):
        triple = cols[k:k + 3]
        name = triple[0][:-2]
        if not name or [c[-2:] for c in triple] != ["_x", "_y", "_z"] or {c[:-2] for c in triple} != {name}:
            raise FileFormatError(path, f"CSV columns {k + 2}-{k + 4} are {','.join(triple)}; expected "
                                        "<name>_x,<name>_y,<name>_z")
        names.append(name)
    if len(set(names)) != len(names):
        dupes = sorted({n for n in names if names.count(n) > 1})
        raise FileFormatError(path, f"repeated marker names in the CSV header: {', '.join(dupes)}")

    width = len(header)
    fields: list[str] = []
    line_numbers: list[int] = []
    for number_, line in enumerate(lines[1:], start=2):
        if not line.strip():
            continue
        row = line.split(",")
        if len(row) != width:
            raise FileFormatError(path, f"line {number_} has {len(row)} fields, the header has {width}")
        fields.extend(row)
        line_numbers.append(number_)
    if not line_numbers:
        raise FileFormatError(path, "the CSV file holds zero frames")
    if len(line_numbers) < 2:
        raise FileFormatError(path, "the CSV file holds one frame; at least two are needed to infer the rate")
    table = _to_float(fields, width, path, line_numbers)
    times = table[:, 0]
    bad = np.flatnonzero(~np.isfinite(times))
    if bad.size:
        raise FileFormatError(path, f"line {line_numbers[bad[0]]}: time_s is missing")
    rate = _infer_rate(times, path, line_numbers)
    positions = table[:, 1:].reshape(-1, len(names), 3)
    try:
        return MarkerData(positions, tuple(names), rate, start_time_s=float(times[0]), units="mm", source=str(path))
    except InputError as exc:
        raise FileFormatError(path, str(exc)) from None


def _infer_rate(times: np.ndarray, path: Path, line_numbers: list[int]) -> float:
    """Rate of uniformly spaced times, ``(n - 1) / (t[-1] - t[0])`` rounded to 9 significant digits."""
    dt = np.diff(times)
    if (dt <= 0).any():
        k = int(np.flatnonzero(dt <= 0)[0])
        raise FileFormatError(path, f"line {line_numbers[k + 1]}: time_s {times[k + 1]!r} does not increase "
                                    f"(previous {times[k]!r})")
    mean = (times[-1] - times[0]) / (len(times) - 1)
    dev = np.abs(dt - mean)
    k = int(np.argmax(dev))
    if dev[k] > CSV_RATE_TOLERANCE * mean:
        raise FileFormatError(path, f"time_s is not uniformly spaced: step {dt[k]!r} s at line "
                                    f"{line_numbers[k + 1]} against the mean {mean!r} s; expected a constant "
                                    f"rate within {CSV_RATE_TOLERANCE:g} relative (write times with enough digits)")
    return float(f"{1.0 / mean:.9g}")


def _write_csv(data: MarkerData, tmp: Path, units: str, target: Path) -> None:
    if data.n_frames < 2:
        raise InputError(f"{target}: a facevis CSV needs at least two frames to carry the rate "
                         f"({data.n_frames} given); use TRC or C3D")
    bad = [n for n in data.names if "," in n or '"' in n]
    if bad:
        raise InputError(f"{target}: marker names with commas or quotes cannot go to CSV: {', '.join(bad)}")
    header = ",".join(["time_s"] + [f"{n}_{axis}" for n in data.names for axis in "xyz"])
    values = data.positions.reshape(data.n_frames, 3 * data.n_markers)
    body = _format_rows(data.times[:, None], values, head="%.12f", decimals=_DECIMALS["mm"], sep=",")
    tmp.write_text(header + "\n" + body, encoding="utf-8", newline="\n")


# --------------------------------------------------------------------------------------------
# C3D
# --------------------------------------------------------------------------------------------

#: The most frames ezc3d reads or writes (the 16-bit frame count of the C3D header).
C3D_MAX_FRAMES = 65535

#: POINT parameters that list points which are model outputs, not markers (Vicon Nexus, Plug-in Gait).
_NON_MARKER_POINT_GROUPS = ("ANGLES", "FORCES", "MOMENTS", "POWERS", "SCALARS", "REACTIONS")


def _check_c3d_structure(path: Path) -> int:
    """Walk the C3D header and parameter section; refuse what would crash or hang ezc3d.

    ezc3d (1.5 to 1.7) loops forever or crashes on a truncated or corrupted
    parameter section, and silently reads fewer frames from a truncated data
    section (adjusting its header to match).  So every parameter record is
    checked to lie inside its section, and the file to hold the frames it
    declares, before ezc3d sees it.  Returns the number of frames the file
    declares: the largest of the header's count, POINT:FRAMES, POINT:LONG_FRAMES
    and TRIAL:ACTUAL_START_FIELD/ACTUAL_END_FIELD (the last two carry counts
    above 65535).
    """
    try:
        with open(path, "rb") as f:
            raw = f.read()
    except OSError as exc:
        raise FileFormatError(path, f"cannot read the file ({exc.strerror or exc})") from None
    if len(raw) < 512 or raw[1] != 0x50:
        raise FileFormatError(path, "not a C3D file (no C3D header: byte 2 should be 0x50)")
    start = (raw[0] - 1) * 512
    if raw[0] < 2 or len(raw) < start + 4:
        raise FileFormatError(path, f"damaged C3D file: the parameter section (block {raw[0]}) lies outside "
                                    f"the {len(raw)}-byte file")
    n_blocks, processor = raw[start + 2], raw[start + 3]
    if processor not in (84, 85, 86):
        raise FileFormatError(path, f"damaged C3D file: unknown processor type {processor} "
                                    "(expected 84 Intel, 85 DEC or 86 MIPS)")
    end = start + n_blocks * 512
    if n_blocks == 0 or len(raw) < end:
        raise FileFormatError(path, f"truncated C3D file: the parameter section needs {n_blocks} blocks "
                                    f"({end} bytes), the file has {len(raw)} bytes")
    endian = ">" if processor == 86 else "<"
    i16 = struct.Struct(endian + "h")
    pos = start + 4
    groups: dict[int, str] = {}
    params: dict[tuple[int, str], tuple[int, int]] = {}      # (group id, name) -> (type, offset of the data)
    while True:
        if pos + 2 > end:
            raise FileFormatError(path, "damaged C3D parameter section: a record runs past its end")
        n_chars, gid = struct.unpack_from("bb", raw, pos)
        n_chars = abs(n_chars)
        if n_chars == 0:
            break
        name_end = pos + 2 + n_chars
        if gid == 0 or name_end + 2 > end:
            raise FileFormatError(path, f"damaged C3D parameter section at byte {pos}")
        name = raw[pos + 2:name_end].decode("latin-1").upper()
        (offset,) = i16.unpack_from(raw, name_end)
        body = name_end + 2
        if gid < 0:
            groups[-gid] = name
            need = body + 1 + raw[body] if body < end else end + 1
        else:
            if body + 2 > end:
                raise FileFormatError(path, f"damaged C3D parameter section at byte {pos}")
            ptype, ndims = struct.unpack_from("bb", raw, body)
            if ptype not in (-1, 1, 2, 4) or not 0 <= ndims <= 7 or body + 2 + ndims > end:
                raise FileFormatError(path, f"damaged C3D parameter at byte {pos} (type {ptype}, {ndims} dimensions)")
            size = abs(ptype) * math.prod(raw[body + 2:body + 2 + ndims])
            params[(gid, name)] = (ptype, body + 2 + ndims)
            desc = body + 2 + ndims + size
            need = desc + 1 + raw[desc] if desc < end else end + 1
        if need > end:
            raise FileFormatError(path, f"damaged C3D parameter section: the record at byte {pos} runs past its end")
        if offset == 0:
            break
        nxt = name_end + offset
        if offset < 0 or nxt > end:
            raise FileFormatError(path, f"damaged C3D parameter section: the record at byte {pos} points to "
                                        f"byte {nxt}, outside the section ({start}-{end})")
        if need > nxt:
            raise FileFormatError(path, f"damaged C3D parameter section: the record at byte {pos} overlaps "
                                        f"the next one (byte {nxt})")
        pos = nxt
    orphans = sorted({gid for gid, _ in params} - set(groups))
    if orphans:
        raise FileFormatError(path, f"damaged C3D parameter section: parameters of undefined groups {orphans}")

    # The data section must hold every frame the header declares.
    n_points, n_analog, first, last = struct.unpack_from(endian + "HHHH", raw, 2)
    (data_block,) = struct.unpack_from(endian + "H", raw, 16)
    is_float = bool(raw[{84: 15, 85: 13, 86: 12}[processor]] & 0x80)      # sign of the header's scale factor
    n_frames = last - first + 1 if last >= first else 0
    gid_of = {n: g for g, n in groups.items()}

    def words(group, key, count):       # unsigned 16-bit words of an integer parameter, or None
        entry = params.get((gid_of.get(group), key))
        if entry is None or entry[0] != 2 or entry[1] + 2 * count > end:
            return None
        return struct.unpack_from(endian + "H" * count, raw, entry[1])

    if (value := words("POINT", "FRAMES", 1)) is not None:
        n_frames = max(n_frames, value[0])
    if (value := words("POINT", "DATA_START", 1)) is not None and value[0]:
        data_block = value[0]
    long_frames = params.get((gid_of.get("POINT"), "LONG_FRAMES"))
    if long_frames is not None and long_frames[0] == 4 and processor != 85 and long_frames[1] + 4 <= end:
        (value,) = struct.unpack_from(endian + "f", raw, long_frames[1])
        if math.isfinite(value) and 0 < value < 2**31:
            n_frames = max(n_frames, int(value))
    first_field, last_field = words("TRIAL", "ACTUAL_START_FIELD", 2), words("TRIAL", "ACTUAL_END_FIELD", 2)
    if first_field is not None and last_field is not None:
        first32 = first_field[0] | first_field[1] << 16
        last32 = last_field[0] | last_field[1] << 16
        if last32 >= first32:
            n_frames = max(n_frames, last32 - first32 + 1)
    frame_bytes = (4 * n_points + n_analog) * (4 if is_float else 2)
    data_start = (max(data_block, 1) - 1) * 512
    if n_frames and frame_bytes and len(raw) < data_start + n_frames * frame_bytes:
        held = max(len(raw) - data_start, 0) // frame_bytes
        raise FileFormatError(path, f"truncated C3D file: it declares {n_frames} frames, the data "
                                    f"hold at most {held}")
    return n_frames


def _c3d_value(group: dict, key: str, default=None):
    entry = group.get(key)
    if not isinstance(entry, dict):
        return default
    value = entry.get("value")
    if value is None or len(value) == 0:
        return default
    return value


def _read_c3d(path: Path) -> MarkerData:
    import ezc3d

    declared = _check_c3d_structure(path)
    try:
        c = ezc3d.c3d(str(path))
    except (OSError, RuntimeError, ValueError, IndexError) as exc:
        raise FileFormatError(path, f"damaged or unreadable C3D file ({exc})") from None
    params = c["parameters"]
    point = params.get("POINT", {})
    points = np.asarray(c["data"]["points"], dtype=np.float64)
    if points.ndim != 3 or points.shape[1] == 0:
        raise FileFormatError(path, "the C3D file holds no 3-D points (markers)")
    n_markers, n_frames = points.shape[1], points.shape[2]
    if n_frames == 0:
        raise FileFormatError(path, "the C3D file holds zero frames")
    if n_frames < declared:
        raise FileFormatError(path, f"the file declares {declared} frames but ezc3d reads {n_frames} (ezc3d reads "
                                    f"at most {C3D_MAX_FRAMES} frames); convert it to TRC or CSV")

    hdr = c["header"]["points"]

    rate = _c3d_value(point, "RATE")
    rate = float(rate[0]) if rate is not None else float(hdr["frame_rate"])
    if not (math.isfinite(rate) and rate > 0):
        raise FileFormatError(path, f"the C3D point rate is {rate}, expected a positive rate")

    units_value = _c3d_value(point, "UNITS")
    units_text = str(units_value[0]).strip() if units_value is not None else ""
    if not units_text:
        log.info("%s: no POINT:UNITS, assuming mm (the C3D default)", path)
        units_text = "mm"
    units = _canonical_units(units_text)
    if units is None:
        raise FileFormatError(path, f"unknown C3D POINT:UNITS {units_text!r}; expected mm, cm or m")

    labels: list[str] = []
    for key in ["LABELS"] + [f"LABELS{k}" for k in range(2, 100)]:
        value = _c3d_value(point, key)
        if value is None:
            if key != "LABELS":
                break
            continue
        labels.extend(str(s).strip() for s in value)
    if len(labels) < n_markers:
        log.warning("%s: %d point labels for %d points; naming the rest point_<index>", path, len(labels), n_markers)
        labels += [f"point_{k + 1}" for k in range(len(labels), n_markers)]
    labels = labels[:n_markers]
    for k, label in enumerate(labels):
        if not label:
            labels[k] = f"point_{k + 1}"

    missing = np.isnan(points[:3]).any(axis=0)
    residuals = c["data"].get("meta_points", {}).get("residuals")
    if residuals is not None and np.shape(residuals) == (1, n_markers, n_frames):
        missing |= np.asarray(residuals)[0] < 0
    xyz = points[:3].transpose(2, 1, 0) * _MM_PER_UNIT[units]
    xyz[missing.T] = np.nan

    model = set()
    for key in _NON_MARKER_POINT_GROUPS:
        value = _c3d_value(point, key)
        if value is not None:
            model.update(str(s).strip() for s in value)
    keep = [k for k, label in enumerate(labels) if label not in model]
    if not keep:
        raise FileFormatError(path, "the C3D file holds only model outputs (angles, forces, ...), no markers")
    if len(keep) < n_markers:
        log.debug("%s: leaving out %d model-output points", path, n_markers - len(keep))
    labels = [labels[k] for k in keep]
    xyz = xyz[:, keep]
    dupes = sorted({n for n in labels if labels.count(n) > 1})
    if dupes:
        raise FileFormatError(path, f"repeated C3D point labels: {', '.join(dupes)}")

    start_value = _c3d_value(params.get("FACEVIS", {}), "START_TIME")
    start = float(start_value[0]) if start_value is not None else int(hdr["first_frame"]) / rate
    try:
        return MarkerData(xyz, tuple(labels), rate, start_time_s=start, units=units, source=str(path))
    except InputError as exc:
        raise FileFormatError(path, str(exc)) from None


def _write_c3d(data: MarkerData, tmp: Path, units: str, target: Path) -> None:
    import ezc3d

    if data.n_frames > C3D_MAX_FRAMES:
        raise InputError(f"{target}: {data.n_frames} frames; C3D files through ezc3d hold at most "
                         f"{C3D_MAX_FRAMES} frames (use TRC or CSV)")

    scale = _MM_PER_UNIT[units]
    missing = data.missing.T                                   # (n_markers, n_frames)
    points = np.ones((4, data.n_markers, data.n_frames))
    points[:3] = data.positions.transpose(2, 1, 0) / scale
    points[:3, missing] = 0.0
    residuals = np.where(missing, -1.0, 0.0)[None]

    c = ezc3d.c3d()
    c["parameters"]["POINT"]["RATE"]["value"] = [data.rate_hz]
    c["parameters"]["POINT"]["LABELS"]["value"] = tuple(data.names)
    c.add_parameter("POINT", "UNITS", units)
    c["data"]["points"] = points
    c["data"]["meta_points"] = {"residuals": residuals,
                                "camera_masks": np.zeros((7, data.n_markers, data.n_frames), dtype=bool)}
    first = data.start_time_s * data.rate_hz
    if 0 <= round(first) <= 65535 and abs(first - round(first)) <= 1e-6:
        c["header"]["points"]["first_frame"] = int(round(first))
    else:
        c.add_parameter("FACEVIS", "START_TIME", [data.start_time_s])
    try:
        c.write(str(tmp))
    except (OSError, RuntimeError, ValueError) as exc:
        raise FileFormatError(target, f"ezc3d could not write the C3D file ({exc})") from None

    back = _read_c3d(tmp)
    same = (back.names == data.names and back.n_frames == data.n_frames
            and math.isclose(back.rate_hz, data.rate_hz, rel_tol=1e-6)
            and np.array_equal(back.missing, data.missing)
            and np.allclose(back.positions, data.positions, rtol=1e-6, atol=1e-9 * scale, equal_nan=True))
    if not same:
        raise FileFormatError(target, "the C3D file written by ezc3d does not read back the same; nothing written")
