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

Readers check what they read against plausible ranges (:data:`MARKER_RATE_RANGE_HZ`,
:data:`MAX_DURATION_S`, :data:`MAX_SAMPLES`, :data:`MAX_ABS_TIME_S`,
:data:`MAX_ABS_POSITION_MM`, ...) and raise only :class:`~facevis.errors.FileFormatError`
for any content of a file.  A C3D file is checked byte by byte as ezc3d 1.7 will read it
before ezc3d sees it (:func:`_c3d_layout`): ezc3d decides what the file holds, facevis
refuses what would make it hang, crash or read short.

The file formats are described in ``docs/formats/markers.rst``.
"""

from __future__ import annotations

import logging
import math
import mmap
import os
import stat
import struct
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from facevis.errors import FileFormatError, InputError
from facevis.files import atomic_path, check_not_input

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
# Plausible ranges (every reader checks what it reads against them; docs/formats/markers.rst)
# --------------------------------------------------------------------------------------------

#: The frame rates a marker file may declare, in Hz (both ends included).  No motion-capture
#: system records markers slower than one frame per 100 s or faster than 100 kHz; the bounds
#: refuse garbage such as 1e300 or 1e-300 Hz.
MARKER_RATE_RANGE_HZ = (0.01, 100_000.0)
#: The longest recording a marker file may hold, ``n_frames / rate_hz`` seconds (about 11.6 days).
MAX_DURATION_S = 1e6
#: The most markers a marker file may hold (65535, the 16-bit count of the C3D header).
MAX_MARKERS = 65_535
#: The most marker samples (frames x markers) a TRC or CSV file may hold: 1e8 samples are 2.4 GB
#: of float64 positions (for instance 100 markers for 4.6 hours at 60 Hz).
MAX_SAMPLES = 100_000_000
#: The most point samples (frames x points) of a C3D file: ezc3d keeps about 200 bytes per point
#: sample in memory, so 5e7 samples are about 10 GB (763 points for 65535 frames).
C3D_MAX_POINT_SAMPLES = 50_000_000
#: The most analog samples (frames x analog subframes x channels, at least one channel counted)
#: of a C3D file: ezc3d keeps about 20 bytes per analog sample, so 5e8 are about 10 GB.
C3D_MAX_ANALOG_SAMPLES = 500_000_000
#: The largest magnitude of a time in a marker file (the start time, any CSV time), in seconds:
#: 1e10 s (317 years) leaves room for Unix times.
MAX_ABS_TIME_S = 1e10
#: The largest magnitude of a coordinate, in mm (1000 km): anything larger is garbage.
MAX_ABS_POSITION_MM = 1e9


def _check_rate(path: Path, rate: float, field: str) -> float:
    """``rate`` if it is a plausible marker frame rate, else a FileFormatError naming ``field``."""
    low, high = MARKER_RATE_RANGE_HZ
    if not (math.isfinite(rate) and low <= rate <= high):
        raise FileFormatError(path, f"{field} is {rate!r} Hz; expected a marker frame rate from {low:g} to "
                                    f"{high:g} Hz")
    return rate


def _check_extent(path: Path, n_frames: int, n_markers: int, rate: float, what: str,
                  max_samples: int = MAX_SAMPLES) -> None:
    """Refuse a frame or marker count no real recording has, before anything is allocated for it."""
    if n_markers > MAX_MARKERS:
        raise FileFormatError(path, f"{what} {n_markers} markers; expected at most {MAX_MARKERS}")
    if n_frames * n_markers > max_samples:
        raise FileFormatError(path, f"{what} {n_frames} frames of {n_markers} markers ({n_frames * n_markers} "
                                    f"samples); expected at most {max_samples:.3g} samples")
    if n_frames / rate > MAX_DURATION_S:
        raise FileFormatError(path, f"{what} {n_frames} frames at {rate:g} Hz, {n_frames / rate:.6g} s; expected "
                                    f"a recording of at most {MAX_DURATION_S:g} s")


def _check_time(path: Path, value: float, where: str) -> float:
    if not (math.isfinite(value) and abs(value) <= MAX_ABS_TIME_S):
        raise FileFormatError(path, f"{where}: time {value!r} s; expected a finite time within "
                                    f"+-{MAX_ABS_TIME_S:g} s")
    return value


def _implausible(values: np.ndarray) -> np.ndarray:
    """Mask of the values that are neither NaN (missing) nor a finite coordinate within the bound (in mm)."""
    with np.errstate(invalid="ignore"):
        return ~np.isnan(values) & ~(np.abs(values) <= MAX_ABS_POSITION_MM)


_POSITION_EXPECTED = (f"expected a finite coordinate within +-{MAX_ABS_POSITION_MM:g} mm "
                      "(or a missing sample)")


# --------------------------------------------------------------------------------------------
# Reading and writing: dispatch
# --------------------------------------------------------------------------------------------

def _extension(path: Path) -> str:
    ext = path.suffix.lower()
    if ext not in MARKER_EXTENSIONS:
        raise FileFormatError(path, f"unknown marker file extension {path.suffix!r}; "
                                    f"expected one of {', '.join(MARKER_EXTENSIONS)}")
    return ext


_FILE_KINDS = ((stat.S_ISDIR, "a directory"), (stat.S_ISFIFO, "a FIFO (named pipe)"), (stat.S_ISSOCK, "a socket"),
               (stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"))


def _not_regular(path: Path, mode: int) -> FileFormatError:
    kind = next((name for test, name in _FILE_KINDS if test(mode)), "not a regular file")
    return FileFormatError(path, f"{kind}, not a regular file; expected a marker file")


def _check_regular_file(path: Path) -> None:
    """Refuse a path that is missing or not a regular file, without opening it (a FIFO would block)."""
    try:
        mode = os.stat(path).st_mode
    except FileNotFoundError:
        raise FileFormatError(path, "no such file") from None
    except OSError as exc:
        raise FileFormatError(path, f"cannot access the file ({exc.strerror or exc})") from None
    if not stat.S_ISREG(mode):
        raise _not_regular(path, mode)


def _open_regular(path: Path) -> int:
    """A read-only descriptor of a regular file.

    Opened non-blocking and checked on the descriptor, so a path swapped for a FIFO after
    :func:`_check_regular_file` cannot hang the reader.
    """
    flags = os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_CLOEXEC", 0) | getattr(os, "O_BINARY", 0)
    try:
        fd = os.open(path, flags)
    except OSError as exc:
        raise FileFormatError(path, f"cannot read the file ({exc.strerror or exc})") from None
    try:
        mode = os.fstat(fd).st_mode
    except OSError as exc:
        os.close(fd)
        raise FileFormatError(path, f"cannot read the file ({exc.strerror or exc})") from None
    if not stat.S_ISREG(mode):
        os.close(fd)
        raise _not_regular(path, mode)
    return fd


def _read_fd(path: Path, fd: int) -> bytes:
    try:
        with os.fdopen(fd, "rb", closefd=False) as f:
            return f.read()
    except OSError as exc:
        raise FileFormatError(path, f"cannot read the file ({exc.strerror or exc})") from None


def _read_bytes(path: Path) -> bytes:
    """The bytes of a regular file (see :func:`_open_regular`)."""
    fd = _open_regular(path)
    try:
        return _read_fd(path, fd)
    finally:
        os.close(fd)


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
        When the file is missing, not a regular file, unreadable, damaged,
        truncated, has an unknown extension or units, non-numeric data, zero
        frames, a header that disagrees with its data, or a number outside
        its plausible range (frame rate, duration, sample count, time,
        coordinate: see :data:`MARKER_RATE_RANGE_HZ` and the other bounds).
        The message names the file.  No other exception escapes for any
        content of the file.

    Examples
    --------
    >>> data = read_markers("sample_data/digital_speaker/markers.trc")   # doctest: +SKIP
    >>> data.positions.shape                                             # doctest: +SKIP
    (300, 23, 3)
    """
    path = Path(path)
    reader = {".c3d": _read_c3d, ".trc": _read_trc, ".csv": _read_csv}[_extension(path)]
    _check_regular_file(path)
    try:
        data = reader(path)
    except MemoryError:
        raise FileFormatError(path, "the file is too large to read into memory") from None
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
    _check_writable(data, path)
    if data.source:
        check_not_input(path, [data.source])
    writer = {".c3d": _write_c3d, ".trc": _write_trc, ".csv": _write_csv}[ext]
    with atomic_path(path) as tmp:
        writer(data, tmp, canonical, path)
    log.debug("wrote %s: %d frames x %d markers", path, data.n_frames, data.n_markers)
    return path


def _check_writable(data: MarkerData, path: Path) -> None:
    """Refuse to write what :func:`read_markers` would refuse as implausible (the bounds of the readers)."""
    low, high = MARKER_RATE_RANGE_HZ
    if not low <= data.rate_hz <= high:
        raise InputError(f"{path}: rate_hz {data.rate_hz!r} Hz is outside the plausible {low:g} to {high:g} Hz "
                         "of a marker file")
    if data.duration_s > MAX_DURATION_S or data.n_frames * data.n_markers > MAX_SAMPLES \
            or data.n_markers > MAX_MARKERS:
        raise InputError(f"{path}: {data.n_frames} frames of {data.n_markers} markers at {data.rate_hz:g} Hz exceed "
                         f"the bounds of a marker file ({MAX_DURATION_S:g} s, {MAX_SAMPLES:.3g} samples, "
                         f"{MAX_MARKERS} markers)")
    if not abs(data.start_time_s) <= MAX_ABS_TIME_S:
        raise InputError(f"{path}: start_time_s {data.start_time_s!r} s is outside +-{MAX_ABS_TIME_S:g} s")
    if _implausible(data.positions).any():
        raise InputError(f"{path}: a position is beyond +-{MAX_ABS_POSITION_MM:g} mm, not a plausible marker")


# --------------------------------------------------------------------------------------------
# Text helpers (TRC and CSV)
# --------------------------------------------------------------------------------------------

#: Rows converted to numbers at a time, so a large file never holds more than this many rows as
#: Python strings at once.
_ROWS_PER_BLOCK = 4096


def _read_text(path: Path) -> str:
    raw = _read_bytes(path)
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


class _Table:
    """Numeric rows of a text file, converted a block at a time (see :data:`_ROWS_PER_BLOCK`)."""

    def __init__(self, width: int, path: Path, first_col: int = 1):
        self.width, self.path, self.first_col = width, path, first_col
        self.line_numbers: list[int] = []
        self._fields: list[str] = []
        self._pending: list[int] = []
        self._blocks: list[np.ndarray] = []

    def add(self, line_number: int, row: list[str]) -> None:
        """Add one row of exactly ``width`` fields."""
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
        self._flush()
        if not self._blocks:
            return np.empty((0, self.width))
        return self._blocks[0] if len(self._blocks) == 1 else np.concatenate(self._blocks)


def _check_coordinates(path: Path, values: np.ndarray, mm_per_unit: float, units: str,
                       line_numbers: list[int], first_col: int) -> None:
    """Refuse an infinite or absurd coordinate of a text table (``values`` in the file's units)."""
    with np.errstate(invalid="ignore"):
        bad = ~np.isnan(values) & ~(np.abs(values) <= MAX_ABS_POSITION_MM / mm_per_unit)
    if bad.any():
        row, col = (int(i) for i in np.argwhere(bad)[0])
        raise FileFormatError(path, f"line {line_numbers[row]}, column {col + first_col}: coordinate "
                                    f"{float(values[row, col])!r} {units}; {_POSITION_EXPECTED}")


def _check_last_line_end(path: Path, text: str, last_data_line: int, n_lines: int) -> None:
    """Refuse a text file whose last data line has no line end: it was cut, perhaps inside a number."""
    if last_data_line == n_lines and not text.endswith(("\n", "\r")):
        raise FileFormatError(path, f"line {last_data_line}, the last data line, has no line end: the file is "
                                    "truncated (if it is complete, end its last line)")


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
    text = _read_text(path)
    lines = text.splitlines()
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

    def count(key: str, limit: int) -> int:
        text = header.get(key, "")
        if not text:
            raise FileFormatError(path, f"TRC header lacks {key} (line 3)")
        try:
            value = float(text)
        except ValueError:
            value = math.nan
        if not (value.is_integer() and 0 <= value <= limit):
            raise FileFormatError(path, f"TRC header {key} is {text[:40]!r}; expected a whole number from 0 to "
                                        f"{limit}")
        return int(value)

    rate_key = "DataRate" if header.get("DataRate") else "CameraRate"
    rate_text = header.get(rate_key, "")
    if not rate_text:
        raise FileFormatError(path, "TRC header gives neither DataRate nor CameraRate (line 3)")
    try:
        rate = float(rate_text)
    except ValueError:
        raise FileFormatError(path, f"TRC header {rate_key} is {rate_text[:40]!r}, expected a number") from None
    _check_rate(path, rate, f"TRC header {rate_key}")
    n_markers = count("NumMarkers", MAX_MARKERS)
    n_frames_header = count("NumFrames", MAX_SAMPLES)
    _check_extent(path, n_frames_header, n_markers, rate, "the TRC header declares")
    units_text = header.get("Units", "")
    units = _canonical_units(units_text)
    if units is None:
        raise FileFormatError(path, f"unknown TRC units {units_text[:40]!r}; expected mm, cm or m")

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

    data_lines = [(number, line) for number, line in enumerate(lines[5:], start=6) if line.strip()]
    if not data_lines:
        raise FileFormatError(path, "the TRC file holds zero frames")
    if len(data_lines) != n_frames_header:
        raise FileFormatError(path, f"the TRC header declares NumFrames={n_frames_header} but the file has "
                                    f"{len(data_lines)} data rows")
    _check_last_line_end(path, text, data_lines[-1][0], len(lines))
    width = 2 + 3 * n_markers
    table = _Table(width, path)
    widest = 0
    for number, line in data_lines:
        row = line.split("\t") if "\t" in line else line.split()
        while len(row) > width and not row[-1].strip():
            row.pop()
        if len(row) > width:
            raise FileFormatError(path, f"line {number} has {len(row)} columns, but the TRC header declares "
                                        f"{n_markers} markers ({width} columns)")
        widest = max(widest, len(row))
        if len(row) < width:
            _check_short_trc_row(path, row, width, names, number)
        table.add(number, row + [""] * (width - len(row)))
    if widest < width:
        raise FileFormatError(path, f"the TRC header declares {n_markers} markers but the data rows hold at most "
                                    f"{(widest - 2) // 3} ({widest} columns, expected {width})")
    values_ = table.array()
    line_numbers = table.line_numbers
    start = float(values_[0, 1])
    if math.isnan(start):
        raise FileFormatError(path, f"line {line_numbers[0]}: the Time of the first frame is missing")
    _check_time(path, start, f"line {line_numbers[0]}, column 2 (the Time of the first frame)")
    coords = values_[:, 2:]
    _check_coordinates(path, coords, _MM_PER_UNIT[units], units, line_numbers, first_col=3)
    positions = coords.reshape(-1, n_markers, 3) * _MM_PER_UNIT[units]
    try:
        return MarkerData(positions, tuple(names), rate, start_time_s=start, units=units, source=str(path))
    except InputError as exc:
        raise FileFormatError(path, str(exc)) from None


def _check_short_trc_row(path: Path, row: list[str], width: int, names: list[str], number: int) -> None:
    """A data row with fewer columns than the header may only have dropped whole markers at its end.

    Writers that drop trailing empty fields end a row after a marker's Z; a row that stops inside a
    marker's coordinates was cut.
    """
    k = len(row)
    while k > 2 and not row[k - 1].strip():
        k -= 1
    if k < 2 or (k - 2) % 3:
        where = "before its Time" if k < 2 else f"inside the coordinates of marker {names[(k - 2) // 3]!r}"
        raise FileFormatError(path, f"line {number} stops {where} ({k} of {width} columns): the row is cut; "
                                    "expected whole markers (a row may end early only after a marker's Z)")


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
    text = _read_text(path)
    lines = text.splitlines()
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
            raise FileFormatError(path, f"CSV columns {k + 2}-{k + 4} are {','.join(triple)[:120]}; expected "
                                        "<name>_x,<name>_y,<name>_z")
        names.append(name)
    if len(set(names)) != len(names):
        dupes = sorted({n for n in names if names.count(n) > 1})
        raise FileFormatError(path, f"repeated marker names in the CSV header: {', '.join(dupes)}")
    if len(names) > MAX_MARKERS:
        raise FileFormatError(path, f"the CSV header names {len(names)} markers; expected at most {MAX_MARKERS}")

    data_lines = [(number, line) for number, line in enumerate(lines[1:], start=2) if line.strip()]
    if not data_lines:
        raise FileFormatError(path, "the CSV file holds zero frames")
    if len(data_lines) < 2:
        raise FileFormatError(path, "the CSV file holds one frame; at least two are needed to infer the rate")
    if len(data_lines) * len(names) > MAX_SAMPLES:
        raise FileFormatError(path, f"the CSV file holds {len(data_lines)} frames of {len(names)} markers; "
                                    f"expected at most {MAX_SAMPLES:.3g} samples")
    _check_last_line_end(path, text, data_lines[-1][0], len(lines))
    width = len(header)
    table = _Table(width, path)
    for number, line in data_lines:
        row = line.split(",")
        if len(row) != width:
            raise FileFormatError(path, f"line {number} has {len(row)} fields, the header has {width}")
        table.add(number, row)
    values = table.array()
    line_numbers = table.line_numbers
    times = values[:, 0]
    missing = np.flatnonzero(np.isnan(times))
    if missing.size:
        raise FileFormatError(path, f"line {line_numbers[missing[0]]}: time_s is missing")
    bad = np.flatnonzero(~(np.abs(times) <= MAX_ABS_TIME_S))
    if bad.size:
        _check_time(path, float(times[bad[0]]), f"line {line_numbers[bad[0]]}, column 1 (time_s)")
    rate = _infer_rate(times, path, line_numbers)
    _check_extent(path, len(times), len(names), rate, "the CSV file holds")
    coords = values[:, 1:]
    _check_coordinates(path, coords, 1.0, "mm", line_numbers, first_col=2)
    positions = coords.reshape(-1, len(names), 3)
    try:
        return MarkerData(positions, tuple(names), rate, start_time_s=float(times[0]), units="mm", source=str(path))
    except InputError as exc:
        raise FileFormatError(path, str(exc)) from None


def _infer_rate(times: np.ndarray, path: Path, line_numbers: list[int]) -> float:
    """Rate of uniformly spaced times, ``(n - 1) / (t[-1] - t[0])`` rounded to 9 significant digits.

    The times are finite and within +-:data:`MAX_ABS_TIME_S`, so no difference overflows.
    """
    dt = np.diff(times)
    if (dt <= 0).any():
        k = int(np.flatnonzero(dt <= 0)[0])
        raise FileFormatError(path, f"line {line_numbers[k + 1]}: time_s {float(times[k + 1])!r} does not increase "
                                    f"(previous {float(times[k])!r})")
    mean = float(times[-1] - times[0]) / (len(times) - 1)
    _check_rate(path, 1.0 / mean, f"the frame rate implied by time_s (mean step {mean!r} s)")
    dev = np.abs(dt - mean)
    k = int(np.argmax(dev))
    if dev[k] > CSV_RATE_TOLERANCE * mean:
        raise FileFormatError(path, f"time_s is not uniformly spaced: step {float(dt[k])!r} s at line "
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

#: The most frames facevis writes to a C3D file (the 16-bit frame count of the C3D header).
C3D_MAX_FRAMES = 65535

#: POINT parameters that list points which are model outputs, not markers (Vicon Nexus, Plug-in Gait).
_NON_MARKER_POINT_GROUPS = ("ANGLES", "FORCES", "MOMENTS", "POWERS", "SCALARS", "REACTIONS")

_C3D_PROCESSORS = {84: "Intel", 85: "DEC", 86: "MIPS"}
_C3D_TYPES = {-1: "char", 1: "byte", 2: "int", 4: "float"}
#: ezc3d walks a parameter with a zero dimension through the dimensions before it: refuse more
#: steps than this (real files have a few hundred at most).
_C3D_MAX_EMPTY_WALK = 1 << 20


@dataclass(frozen=True)
class _C3DLayout:
    """What ezc3d 1.7 will read from a C3D file, worked out from its bytes before ezc3d reads it."""

    n_frames: int        # the frames ezc3d reads
    n_points: int        # POINT:USED
    rate_hz: float       # the point rate ezc3d reports
    to_end: bool         # frames are read to the end of the file (header count 65535, Vicon convention)
    processor: str


def _int8(byte: int) -> int:
    return byte - 256 if byte > 127 else byte


class _C3DParameters:
    """The parameter records of a C3D file, walked as ezc3d 1.7 walks them (``Parameters::Parameters``).

    ezc3d reads records back to back from byte 4 of the parameter section: it stops at a record
    whose name length is 0 or whose offset to the next record is 0, and otherwise requires the
    offset to point just past the record (else it raises "The format is not standard").  Here every
    record is also checked to lie inside the file, and every count ezc3d would act on to be sane,
    because ezc3d itself loops forever, crashes or allocates gigabytes on a record that runs past the
    end of the file, a negative description length, a negative or missing dimension, or a zero
    dimension behind huge ones.
    """

    def __init__(self, path: Path, raw, start: int, dec: bool):
        self.path, self.raw, self.dec = path, raw, dec
        self.groups: dict[int, str] = {}                                   # group id -> name
        self.params: dict[tuple[int, str], tuple[int, tuple[int, ...], int]] = {}  # -> (type, dims, data offset)
        size = len(raw)
        pos = start + 4

        def need(end: int, what: str) -> None:
            if end > size:
                raise FileFormatError(path, f"truncated C3D file: {what} at byte {pos} runs past the end of the "
                                            f"{size}-byte file")

        while True:
            if pos >= size:
                raise FileFormatError(path, f"truncated C3D file: the parameter section is cut at byte {pos}, the end "
                                            "of the file (expected another record or the end of the section)")
            n_chars = _int8(raw[pos])
            if n_chars == 0:
                self.end = pos + 1
                break
            need(pos + 2, "a parameter record")
            gid = _int8(raw[pos + 1])
            if gid == 0:
                raise FileFormatError(path, f"damaged C3D parameter record at byte {pos}: group id 0")
            name_end = pos + 2 + abs(n_chars)
            need(name_end + 2, "a parameter record")
            name = bytes(raw[pos + 2:name_end]).split(b"\0", 1)[0].decode("latin-1")
            (offset,) = struct.unpack_from("<H", raw, name_end)
            body = name_end + 2
            if gid < 0:
                desc = body
            else:
                need(body + 2, f"the parameter record {name!r}")
                ptype, ndims = _int8(raw[body]), _int8(raw[body + 1])
                if ptype not in _C3D_TYPES:
                    raise FileFormatError(path, f"damaged C3D parameter {name!r} at byte {pos}: type {ptype}, "
                                                "expected -1 (char), 1 (byte), 2 (int) or 4 (float)")
                if ndims < 0 or (ndims == 0 and ptype == -1):
                    raise FileFormatError(path, f"damaged C3D parameter {name!r} at byte {pos}: {ndims} dimensions "
                                                f"for a {_C3D_TYPES[ptype]} parameter (ezc3d cannot read it)")
                need(body + 2 + ndims, f"the parameter record {name!r}")
                dims = tuple(raw[body + 2:body + 2 + ndims]) or (1,)
                if 0 in dims and math.prod(dims[:dims.index(0)]) > _C3D_MAX_EMPTY_WALK:
                    raise FileFormatError(path, f"damaged C3D parameter {name!r} at byte {pos}: dimensions {dims}")
                data = body + 2 + ndims
                desc = data + abs(ptype) * math.prod(dims)
                need(desc, f"the parameter record {name!r}")
            need(desc + 1, f"the record {name!r}")
            n_desc = _int8(raw[desc])
            if n_desc < 0:
                raise FileFormatError(path, f"C3D parameter record {name!r} at byte {pos} declares a description of "
                                            f"{n_desc + 256} characters; ezc3d reads at most 127")
            record_end = desc + 1 + n_desc
            need(record_end, f"the record {name!r}")
            if gid < 0:
                self.groups[-gid] = name
            else:
                self.params[(gid, name)] = (ptype, dims, data)
            if offset == 0:
                self.end = record_end
                break
            if name_end + offset != record_end:
                raise FileFormatError(path, f"damaged C3D parameter section: the record {name!r} at byte {pos} ends "
                                            f"at byte {record_end} but points to the next one at byte "
                                            f"{name_end + offset} (ezc3d reads records only back to back)")
            pos = record_end

    def has_group(self, group: str) -> bool:
        return group in self.groups.values()

    def _entry(self, group: str, name: str):
        ids = [gid for gid, g in self.groups.items() if g == group]
        return self.params.get((min(ids), name)) if ids else None

    def values(self, group: str, name: str, kinds: tuple[int, ...]) -> list | None:
        """The values of a numeric parameter, None when absent; refused when of another type."""
        entry = self._entry(group, name)
        if entry is None:
            return None
        ptype, dims, data = entry
        n = math.prod(dims)
        if n and ptype not in kinds:
            raise FileFormatError(self.path, f"the C3D parameter {group}:{name} is of type {_C3D_TYPES[ptype]}; "
                                             f"ezc3d reads it as {' or '.join(_C3D_TYPES[k] for k in kinds)}")
        if ptype == 4:
            return [self._float(data + 4 * k) for k in range(n)]
        if ptype == 2:
            return list(struct.unpack_from(f"<{n}h", self.raw, data))
        return [_int8(b) for b in self.raw[data:data + n]]

    def first(self, group: str, name: str, kinds: tuple[int, ...], default):
        """The first value of a parameter ezc3d reads as a single number (absent: ezc3d's default)."""
        values = self.values(group, name, kinds)
        if values is None:
            return default
        if not values:
            raise FileFormatError(self.path, f"the C3D parameter {group}:{name} holds no value (ezc3d needs one)")
        return values[0]

    def series(self, group: str, name: str, kinds: tuple[int, ...], default: list) -> list:
        """``NAME`` (``default`` when absent), ``NAME2``, ``NAME3``, ... concatenated.

        As ezc3d reads POINT:SCALE or ANALOG:OFFSET.
        """
        first = self.values(group, name, kinds)
        out = list(default if first is None else first)
        k = 2
        while (more := self.values(group, f"{name}{k}", kinds)) is not None:
            out += more
            k += 1
        return out

    def _float(self, at: int) -> float:
        return _c3d_float(self.raw, at, self.dec)


def _c3d_float(raw, at: int, dec: bool) -> float:
    """A 32-bit float of a C3D file: IEEE little-endian, or DEC converted as ezc3d's ``c3d::readFloat`` does."""
    b = bytes(raw[at:at + 4])
    if dec:
        b = bytes((b[2], b[3], b[0], (b[1] - 1) & 0xFF if b[1] else 0))
    return struct.unpack("<f", b)[0]


def _c3d_layout(path: Path, raw) -> _C3DLayout:
    """What ezc3d 1.7 will read from a C3D file; refuse what would hang or crash it, or be read short.

    Also refuses what is implausible (the point rate, the frame and sample counts).

    Mirrors ezc3d 1.7.2: ``Header::read`` (header words, 1-based frame numbers), ``Parameters::
    Parameters`` and ``setMandatoryParameters`` (record walk, defaults, POINT:FRAMES read as 16-bit
    unsigned), ``c3d::updateHeader`` (POINT:FRAMES overrides the header's frame count when not 0;
    POINT:RATE overrides the header's rate unless 0; analog samples per frame from ANALOG:RATE /
    POINT:RATE; POINT:USED and ANALOG:USED override the header's counts) and ``DataNS::Data::Data``
    (data read from the header's data block, ``(first, last)`` frames, or to the end of the file when
    the count is 65535 and there is no ROTATION group; point values are float when their POINT:SCALE
    is negative, analog values when the header's scale factor is).  TRIAL:ACTUAL_START_FIELD /
    ACTUAL_END_FIELD and POINT:LONG_FRAMES are not used by ezc3d, and not here.
    """
    size = len(raw)
    if size == 0:
        raise FileFormatError(path, "the file is empty")
    if size < 512 or raw[1] != 0x50 or raw[0] == 0:
        raise FileFormatError(path, "not a C3D file (no C3D header: byte 1 should give the parameter block and "
                                    "byte 2 be 0x50)")
    if raw[0] < 2:
        raise FileFormatError(path, f"damaged C3D header: the parameter section is at block {raw[0]}, inside the "
                                    "header (expected block 2 or later)")
    start = (raw[0] - 1) * 512
    if size < start + 4:
        raise FileFormatError(path, f"truncated C3D file: the parameter section (block {raw[0]}, byte {start}) lies "
                                    f"outside the {size}-byte file")
    processor = raw[start + 3]
    if processor == 86:
        raise FileFormatError(path, "MIPS (big-endian) C3D file: ezc3d 1.7 does not read this processor type; "
                                    "expected an Intel or DEC C3D file (convert it with the capture software)")
    if processor not in _C3D_PROCESSORS:
        raise FileFormatError(path, f"damaged C3D file: unknown processor type {processor} in the parameter "
                                    "section (expected 84 Intel, 85 DEC or 86 MIPS)")
    dec = processor == 85
    params = _C3DParameters(path, raw, start, dec)

    header_first, header_last, data_block, header_apf = (struct.unpack_from("<H", raw, k)[0] for k in (6, 8, 16, 18))
    header_scale, header_rate = _c3d_float(raw, 12, dec), _c3d_float(raw, 20, dec)
    integer, real = (1, 2), (4,)

    n_points = params.first("POINT", "USED", integer, 0)
    if not 1 <= n_points <= MAX_MARKERS:
        raise FileFormatError(path, f"the C3D file holds {n_points} 3-D points (POINT:USED); expected 1 to "
                                    f"{MAX_MARKERS} markers")
    frames_param = params.values("POINT", "FRAMES", integer)
    frames = params.first("POINT", "FRAMES", integer, 0)
    if frames < 0 or (frames_param is not None and len(frames_param) > 1):
        frames &= 0xFFFF                                  # setMandatoryParameters: a 16-bit unsigned count

    point_rate = params.first("POINT", "RATE", real, 0.0)
    rate = header_rate if point_rate == 0 else point_rate
    _check_rate(path, rate, "the C3D point rate (POINT:RATE, else the header's rate)")

    # Analog samples per point frame and channels, as c3d::updateHeader settles them.
    analog_per_frame = header_apf
    if point_rate >= 1:
        analog_rate = params.first("ANALOG", "RATE", real, 0.0)
        ratio = analog_rate / point_rate
        if not (math.isfinite(ratio) and 0 <= ratio <= 65535):
            raise FileFormatError(path, f"ANALOG:RATE {analog_rate!r} Hz is {ratio!r} times POINT:RATE; expected "
                                        "0 to 65535 analog samples per point frame")
        if int(ratio) != header_apf and not (header_apf == 1 and params.has_group("SHADOW")):
            analog_per_frame = int(ratio)
    analog_used = params.first("ANALOG", "USED", integer, 0)
    if analog_used < 0:
        raise FileFormatError(path, f"ANALOG:USED is {analog_used}; expected a number of analog channels >= 0")
    n_channels = analog_used if analog_per_frame else 0
    params.first("ANALOG", "GEN_SCALE", real, 1.0)
    params.series("ANALOG", "OFFSET", integer, [])
    rotations = params.has_group("ROTATION")

    # The frames ezc3d reads: POINT:FRAMES if not 0, else the header's (1-based) first..last.
    if frames:
        n_frames, source = frames, f"POINT:FRAMES = {frames}"
    else:
        first = header_first - 1 if header_first else 0
        last = header_last - 1 if header_last and header_first else header_last
        n_frames, source = last - first + 1, f"the header's frames {header_first} to {header_last}"
        if n_frames <= 0:
            raise FileFormatError(path, f"damaged C3D header: first frame {header_first} after last frame "
                                        f"{header_last}, and POINT:FRAMES is 0")
    to_end = n_frames == 0xFFFF and not rotations

    scales = params.series("POINT", "SCALE", real, [-1.0])
    if not scales:
        raise FileFormatError(path, "the C3D parameter POINT:SCALE holds no value (ezc3d needs one)")
    point_bytes = sum(16 if (scales[k] if k < len(scales) else scales[0]) < 0 else 8 for k in range(n_points))
    analog_bytes = analog_per_frame * n_channels * (4 if header_scale < 0 else 2)
    frame_bytes = point_bytes + analog_bytes

    if data_block < 2:
        raise FileFormatError(path, f"damaged C3D header: the data start at block {data_block} (expected block 3 "
                                    "or later, after the parameter section)")
    data_start = (data_block - 1) * 512
    available = max(size - data_start, 0) // frame_bytes
    if to_end:
        n_frames = available
    data_end = data_start + n_frames * frame_bytes
    if data_start < params.end and data_end > start:
        raise FileFormatError(path, f"damaged C3D file: the data section (block {data_block}, byte {data_start}) "
                                    f"overlaps the parameter section (bytes {start}-{params.end})")
    if n_frames == 0:
        raise FileFormatError(path, "the C3D file holds zero frames")
    if available < n_frames:
        raise FileFormatError(path, f"truncated C3D file: ezc3d would read {n_frames} frames ({source}); the data "
                                    f"section (from byte {data_start}, {frame_bytes} bytes a frame) holds at most "
                                    f"{available}")
    _check_extent(path, n_frames, n_points, rate, "the C3D file holds", C3D_MAX_POINT_SAMPLES)
    analog_samples = n_frames * analog_per_frame * max(n_channels, 1)
    if analog_samples > C3D_MAX_ANALOG_SAMPLES:
        raise FileFormatError(path, f"the C3D file holds {analog_samples} analog samples ({analog_per_frame} per "
                                    f"frame); expected at most {C3D_MAX_ANALOG_SAMPLES:.3g}")
    if n_channels:                      # ezc3d indexes one scale and one offset per channel
        shadow = params.has_group("SHADOW")
        for name, kinds in (("SCALE", real), ("OFFSET", integer)):
            held = len(params.series("ANALOG", name, kinds, []))
            if held < n_channels and not (shadow and held == 0):
                raise FileFormatError(path, f"the C3D parameter ANALOG:{name} holds {held} values for {n_channels} "
                                            "analog channels (ANALOG:USED); expected one per channel")
    if rotations:
        _check_c3d_rotations(path, params, n_frames, rate, size)
    return _C3DLayout(n_frames, n_points, rate, to_end, _C3D_PROCESSORS[processor])


def _check_c3d_rotations(path: Path, params: _C3DParameters, n_frames: int, rate: float, size: int) -> None:
    """The ROTATION section ezc3d reads after the points (``RotationNS::Info``, ``DataNS::Data::Data``).

    ezc3d 1.7 writes an empty ROTATION group (USED 0) into every file.  When the section starts past the
    end of the file ezc3d reads none; otherwise, per frame, RATIO subframes of USED rotations of 17
    floats each.  Rotation samples are bounded like point samples (:data:`C3D_MAX_POINT_SAMPLES`).
    """
    integer = (1, 2)
    block = params.first("ROTATION", "DATA_START", integer, None)
    used = params.first("ROTATION", "USED", integer, None)
    if params.values("ROTATION", "RATIO", integer) is not None:
        ratio = params.first("ROTATION", "RATIO", integer, None)
    else:
        ratio_rate = params.first("ROTATION", "RATE", (4,), None)
        ratio = None if ratio_rate is None else ratio_rate / rate
    if block is None or used is None or ratio is None:
        return                          # ezc3d raises a clear error itself
    # ezc3d's Python binding sizes its rotation array from these even when no rotation is read.
    if not (math.isfinite(ratio) and 0 <= ratio <= 65535):
        raise FileFormatError(path, f"damaged C3D ROTATION group: {ratio!r} subframes per frame; expected 0 to 65535")
    ratio = int(ratio)
    if ratio and not 0 <= used <= MAX_MARKERS:
        raise FileFormatError(path, f"damaged C3D ROTATION group: USED {used}; expected 0 to {MAX_MARKERS} rotations")
    samples = n_frames * ratio * max(used, 1)
    if samples > C3D_MAX_POINT_SAMPLES:
        raise FileFormatError(path, f"the C3D file holds {samples} rotation samples ({ratio} subframes of {used} "
                                    f"rotations a frame); expected at most {C3D_MAX_POINT_SAMPLES:.3g}")
    start = (block - 1) * 512
    if start <= size and ratio and used:
        need = start + n_frames * ratio * used * 68
        if block < 2 or need > size:
            raise FileFormatError(path, f"truncated C3D file: the rotations of {n_frames} frames (ROTATION:"
                                        f"DATA_START {block}) need bytes {start} to {need}, the file has {size}")


def _c3d_value(group: dict, key: str, default=None):
    entry = group.get(key)
    if not isinstance(entry, dict):
        return default
    value = entry.get("value")
    if value is None or len(value) == 0:
        return default
    return value


def _c3d_text(value) -> str:
    """A C3D string as ezc3d gives it (undecodable bytes as surrogates): UTF-8 if it is, else Latin-1."""
    raw = str(value).encode("utf-8", "surrogateescape")
    try:
        return raw.decode("utf-8").strip()
    except UnicodeDecodeError:
        return raw.decode("latin-1").strip()


def _read_c3d(path: Path) -> MarkerData:
    import ezc3d

    fd = _open_regular(path)
    try:
        try:                            # mapped, not read: the check touches only the header and parameters
            mapped = mmap.mmap(fd, 0, access=mmap.ACCESS_READ) if os.fstat(fd).st_size >= 512 else None
        except (OSError, ValueError):
            mapped = None
        if mapped is None:
            layout = _c3d_layout(path, _read_fd(path, fd))
        else:
            with mapped:
                layout = _c3d_layout(path, mapped)
    except OSError as exc:
        raise FileFormatError(path, f"cannot read the file ({exc.strerror or exc})") from None
    finally:
        os.close(fd)
    try:
        c = ezc3d.c3d(str(path))
        params = c["parameters"]
        points = np.asarray(c["data"]["points"], dtype=np.float64)
        residuals = c["data"].get("meta_points", {}).get("residuals")
        hdr = c["header"]["points"]
    except MemoryError:
        raise FileFormatError(path, "the C3D file is too large for ezc3d to read into memory") from None
    except Exception as exc:            # ezc3d's C++ errors come as OSError, RuntimeError, ValueError, IndexError...
        raise FileFormatError(path, f"damaged or unreadable C3D file (ezc3d: {type(exc).__name__}: "
                                    f"{' '.join(str(exc).split())[:200]})") from None
    point = params.get("POINT", {})
    if points.ndim != 3 or points.shape[:2] != (4, layout.n_points) or points.shape[2] != layout.n_frames:
        raise FileFormatError(path, f"ezc3d read {points.shape[1:]} points x frames where the file declares "
                                    f"{layout.n_points} x {layout.n_frames}; the file is inconsistent")
    n_markers, n_frames = layout.n_points, layout.n_frames
    log.debug("%s: %s C3D, %d points x %d frames at %g Hz", path, layout.processor, n_markers, n_frames,
              layout.rate_hz)
    if layout.to_end:
        log.info("%s: the header counts 65535 frames, so ezc3d read the %d frames up to the end of the file",
                 path, n_frames)

    rate = _c3d_value(point, "RATE")
    rate = float(rate[0]) if rate is not None else float(hdr["frame_rate"])
    _check_rate(path, rate, "the C3D point rate (POINT:RATE)")

    units_value = _c3d_value(point, "UNITS")
    units_text = _c3d_text(units_value[0]) if units_value is not None else ""
    if not units_text:
        log.info("%s: no POINT:UNITS, assuming mm (the C3D default)", path)
        units_text = "mm"
    units = _canonical_units(units_text)
    if units is None:
        raise FileFormatError(path, f"unknown C3D POINT:UNITS {units_text[:40]!r}; expected mm, cm or m")

    labels: list[str] = []
    for key in ["LABELS"] + [f"LABELS{k}" for k in range(2, 100)]:
        value = _c3d_value(point, key)
        if value is None:
            if key != "LABELS":
                break
            continue
        labels.extend(_c3d_text(s) for s in value)
    if len(labels) < n_markers:
        log.warning("%s: %d point labels for %d points; naming the rest point_<index>", path, len(labels), n_markers)
        labels += [f"point_{k + 1}" for k in range(len(labels), n_markers)]
    labels = labels[:n_markers]
    for k, label in enumerate(labels):
        if not label:
            labels[k] = f"point_{k + 1}"
        elif any(c in label for c in "\t\r\n"):
            labels[k] = " ".join(label.split())

    missing = np.isnan(points[:3]).any(axis=0)
    if residuals is not None and np.shape(residuals) == (1, n_markers, n_frames):
        missing |= np.asarray(residuals)[0] < 0
    xyz = points[:3].transpose(2, 1, 0)
    xyz[missing.T] = np.nan

    model = set()
    for key in _NON_MARKER_POINT_GROUPS:
        value = _c3d_value(point, key)
        if value is not None:
            model.update(_c3d_text(s) for s in value)
    keep = [k for k, label in enumerate(labels) if label not in model]
    if not keep:
        raise FileFormatError(path, "the C3D file holds only model outputs (angles, forces, ...), no markers")
    if len(keep) < n_markers:
        log.debug("%s: leaving out %d model-output points", path, n_markers - len(keep))
    labels = [labels[k] for k in keep]
    xyz = xyz[:, keep]
    with np.errstate(invalid="ignore"):
        bad = ~np.isnan(xyz) & ~(np.abs(xyz) <= MAX_ABS_POSITION_MM / _MM_PER_UNIT[units])
    if bad.any():
        frame, marker, axis = (int(i) for i in np.argwhere(bad)[0])
        raise FileFormatError(path, f"point {labels[marker]!r}, frame {frame}: {'xyz'[axis]} = "
                                    f"{float(xyz[frame, marker, axis])!r} {units}; {_POSITION_EXPECTED}")
    xyz = xyz * _MM_PER_UNIT[units]
    dupes = sorted({n for n in labels if labels.count(n) > 1})
    if dupes:
        raise FileFormatError(path, f"repeated C3D point labels: {', '.join(dupes)}")

    start_value = _c3d_value(params.get("FACEVIS", {}), "START_TIME")
    try:
        start = float(start_value[0]) if start_value is not None else int(hdr["first_frame"]) / rate
    except (TypeError, ValueError):
        raise FileFormatError(path, f"the C3D parameter FACEVIS:START_TIME is {start_value!r}, expected a "
                                    "number") from None
    _check_time(path, start, "the start time (FACEVIS:START_TIME, else the header's first frame)")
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
