"""The CSV tables of a solve: per-frame blend weights (and held-out errors) and head poses.

Both are one CSV table of numbers (:func:`write_table`, :func:`read_table`):
a header line of column names, then one line per frame, every number
written ``%.9g``, an empty field where a value is missing (NaN), UTF-8,
newline line ends, the first column the frame time ``time_s``.

``weights.csv`` and ``held_out.csv``
    ``time_s,<shape or marker>,...`` (:func:`weights_to_csv`,
    :func:`read_weights_csv`).
``head_pose.csv``
    ``time_s,rx,ry,rz,tx_mm,ty_mm,tz_mm``: the lab-from-head pose
    ``p_lab = R p_head + t``, ``R`` as a rotation vector (rad)
    (:func:`write_head_poses`, :func:`read_head_poses`).

Every write is atomic; every reader error is a
:class:`~facevis.errors.FileFormatError` naming the file and, for a bad
row, its line.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from facevis.errors import FileFormatError, InputError
from facevis.files import atomic_path, require_regular_file

__all__ = ["HEAD_POSE_COLUMNS", "read_head_poses", "read_table", "read_weights_csv", "weights_to_csv",
           "write_head_poses", "write_table"]

#: The columns of ``head_pose.csv``.
HEAD_POSE_COLUMNS = ("time_s", "rx", "ry", "rz", "tx_mm", "ty_mm", "tz_mm")


def write_table(path: str | os.PathLike, columns: Sequence[str], rows) -> Path:
    """Write a table of numbers as CSV, atomically: the header, then ``%.9g`` per value, empty where not finite.

    Parameters
    ----------
    path : str or os.PathLike
        The output file (its folder is created).
    columns : sequence of str
        The header's column names (the caller checks them).
    rows : array_like, shape (n_rows, len(columns))
        The values; NaN (and any non-finite value) is written as an empty field.

    Returns
    -------
    pathlib.Path
        ``path``.

    Examples
    --------
    >>> import tempfile, pathlib
    >>> out = write_table(pathlib.Path(tempfile.mkdtemp()) / "t.csv", ["time_s", "x"], [[0.0, 1 / 3], [0.5, None]])
    >>> print(out.read_text(), end="")
    time_s,x
    0,0.333333333
    0.5,
    """
    path = Path(path)
    values = np.asarray(rows, dtype=np.float64)
    if values.ndim != 2 or values.shape[1] != len(columns):
        raise InputError(f"{path}: a table of {len(columns)} columns, got values of shape {values.shape}")
    lines = [",".join(columns)]
    lines += [",".join(format(v, ".9g") if math.isfinite(v) else "" for v in row) for row in values.tolist()]
    with atomic_path(path) as tmp:
        tmp.write_text("\n".join(lines) + "\n", encoding="utf-8", newline="\n")
    return path


def read_table(path: str | os.PathLike, what: str, *, columns: Sequence[str] | None = None
               ) -> tuple[tuple[str, ...], np.ndarray]:
    """Read a CSV table of :func:`write_table`: its header and its values.

    Parameters
    ----------
    path : str or os.PathLike
    what : str
        What the file is, for the messages (``"a weights CSV"``).
    columns : sequence of str, optional
        The header the file must have.

    Returns
    -------
    header : tuple of str
        The column names (stripped).
    values : ndarray (n_rows, n_columns)
        NaN where a field is empty.  Blank lines are skipped.

    Raises
    ------
    FileFormatError
        The file is missing, not a regular file, not UTF-8 text or empty;
        its header is not ``columns``; a line has another number of fields
        than the header, a field that is not a number, an infinite value,
        or no finite value in the first column (the time).
    """
    path = Path(path)
    require_regular_file(path, what, missing="cannot read the file (no such file)")
    try:
        text = path.read_text(encoding="utf-8-sig")
    except OSError as exc:
        raise FileFormatError(path, f"cannot read the file ({exc.strerror or exc})") from None
    except UnicodeDecodeError:
        raise FileFormatError(path, f"not a text file; expected {what}") from None
    lines = text.splitlines()
    if not lines or not lines[0].strip():
        expected = f" (header {','.join(columns)})" if columns is not None else ""
        raise FileFormatError(path, f"the file is empty; expected {what}{expected}")
    header = tuple(h.strip() for h in lines[0].split(","))
    if columns is not None and header != tuple(columns):
        raise FileFormatError(path, f"not {what}: header {lines[0][:60]!r}, expected {','.join(columns)}")
    width = len(header)
    values: list[list[float]] = []
    for number, line in enumerate(lines[1:], start=2):
        if not line.strip():
            continue
        fields = line.split(",")
        if len(fields) != width:
            raise FileFormatError(path, f"line {number} has {len(fields)} fields, the header has {width}")
        try:
            row = [float(f) if f.strip() else math.nan for f in fields]
        except ValueError:
            raise FileFormatError(path, f"line {number}: a field is not a number") from None
        if not math.isfinite(row[0]):
            raise FileFormatError(path, f"line {number}: {header[0]} is missing or not finite")
        if any(math.isinf(v) for v in row):
            raise FileFormatError(path, f"line {number}: an infinite value")
        values.append(row)
    return header, np.array(values, dtype=np.float64).reshape(-1, width)


def weights_to_csv(path: str | os.PathLike, times, weights, names) -> Path:
    """Write weights to a CSV: header ``time_s,<shape>,...``, one row per frame, ``%.9g``.

    NaN weights (unsolved frames) are written as empty fields.  The write is
    atomic (a temporary file, then a rename).

    Parameters
    ----------
    path : str or os.PathLike
        The output file.
    times : array_like (n_frames,)
        Frame times in seconds, finite.
    weights : array_like (n_frames, n_shapes)
        The weights.
    names : sequence of str
        Shape names, one per column; no commas, quotes or newlines, unique.

    Returns
    -------
    pathlib.Path
        ``path``.

    Examples
    --------
    >>> import tempfile, pathlib
    >>> out = pathlib.Path(tempfile.mkdtemp()) / "weights.csv"
    >>> _ = weights_to_csv(out, [0.0, 1 / 60], [[1.0, 0.0], [0.75, 0.25]], ["neutral", "a"])
    >>> print(out.read_text(), end="")
    time_s,neutral,a
    0,1,0
    0.0166666667,0.75,0.25
    """
    path = Path(path)
    t = np.asarray(times, dtype=np.float64)
    w = np.asarray(weights, dtype=np.float64)
    names = [str(n) for n in names]
    if w.ndim != 2:
        raise InputError(f"{path}: weights have shape {w.shape}, expected (n_frames, n_shapes)")
    if t.shape != (w.shape[0],):
        raise InputError(f"{path}: {t.size} times for {w.shape[0]} frames of weights")
    if not np.isfinite(t).all():
        raise InputError(f"{path}: the times hold NaN or infinite values")
    if len(names) != w.shape[1]:
        raise InputError(f"{path}: {len(names)} shape names for {w.shape[1]} weight columns")
    bad = [n for n in names if not n or any(ch in n for ch in ',"\n\r')]
    if bad:
        raise InputError(f"{path}: shape names must be non-empty, without commas, quotes or newlines: {bad[0]!r}")
    if len(set(names)) != len(names) or "time_s" in names:
        raise InputError(f"{path}: shape names must be unique and not 'time_s': {', '.join(names)}")
    if np.isinf(w).any():
        raise InputError(f"{path}: the weights hold infinite values")
    return write_table(path, ["time_s", *names], np.concatenate([t[:, None], w], axis=1))


def read_weights_csv(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray, tuple[str, ...]]:
    """Read a weights CSV written by :func:`weights_to_csv`.

    Parameters
    ----------
    path : str or os.PathLike
        The CSV file.

    Returns
    -------
    times : ndarray (n_frames,)
    weights : ndarray (n_frames, n_shapes)
        NaN where a field is empty.
    names : tuple of str

    Raises
    ------
    FileFormatError
        If the file is missing, not a weights CSV, or has a bad row (:func:`read_table`).
    """
    path = Path(path)
    header, table = read_table(path, "a weights CSV with the header time_s,<shape>,...")
    if header[0] != "time_s" or len(header) < 2:
        raise FileFormatError(path, f"not a weights CSV: header {','.join(header)[:60]!r}, expected "
                                    f"time_s,<shape>,...")
    names = header[1:]
    if not all(names) or len(set(names)) != len(names):
        raise FileFormatError(path, "the header's shape names must be non-empty and unique")
    return table[:, 0].copy(), table[:, 1:].copy(), names


def write_head_poses(path: str | os.PathLike, times, R, t) -> Path:
    """Write per-frame lab-from-head poses (``p_lab = R p_head + t``) as ``head_pose.csv``.

    Parameters
    ----------
    path : str or os.PathLike
    times : array_like (n,)
        Frame times, s.
    R : array_like (n, 3, 3)
        Rotations; a frame with a non-finite entry has no pose (empty fields).
    t : array_like (n, 3)
        Translations, mm.

    Returns
    -------
    pathlib.Path
        ``path``.
    """
    from scipy.spatial.transform import Rotation

    R = np.asarray(R, dtype=np.float64)
    ok = np.isfinite(R).all(axis=(1, 2))
    rv = np.full((len(R), 3), np.nan)
    if ok.any():
        rv[ok] = Rotation.from_matrix(R[ok]).as_rotvec()
    rows = np.column_stack([np.asarray(times, dtype=np.float64).reshape(len(R)), rv,
                            np.asarray(t, dtype=np.float64).reshape(len(R), 3)])
    return write_table(path, HEAD_POSE_COLUMNS, rows)


def read_head_poses(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Read :func:`write_head_poses`: ``(times, R (n, 3, 3), t (n, 3))``, NaN where no pose.

    Raises
    ------
    FileFormatError
        When the file is missing or not a head-pose CSV (the header of
        :data:`HEAD_POSE_COLUMNS`, 7 numbers or empty fields a row, finite
        times; :func:`read_table`).
    """
    from scipy.spatial.transform import Rotation

    _, data = read_table(path, "a head-pose CSV", columns=HEAD_POSE_COLUMNS)
    R = np.full((len(data), 3, 3), np.nan)
    ok = np.isfinite(data[:, 1:7]).all(axis=1)
    if ok.any():
        R[ok] = Rotation.from_rotvec(data[ok, 1:4]).as_matrix()
    t = data[:, 4:7].copy()
    t[~ok] = np.nan
    return data[:, 0].copy(), R, t
