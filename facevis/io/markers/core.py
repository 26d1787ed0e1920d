"""Marker trajectories in memory: :class:`MarkerData`, its summary, and the bounds every marker reader checks.

The file formats (C3D, TRC, the facevis CSV) are in :mod:`facevis.io.markers.c3d`,
:mod:`facevis.io.markers.trc` and :mod:`facevis.io.markers.csv`; :mod:`facevis.io.markers`
chooses one by extension.  This module holds what they share: the container, the length
units (:data:`MM_PER_UNIT`, :func:`canonical_units`), the plausible ranges
(:data:`MARKER_RATE_RANGE_HZ`, :data:`MAX_DURATION_S`, :data:`MAX_MARKERS`,
:data:`MAX_SAMPLES`, :data:`MAX_ABS_TIME_S`, :data:`MAX_ABS_POSITION_MM`) with the checks
that refuse a file outside them (:func:`check_rate`, :func:`check_extent`, :func:`check_time`,
:func:`implausible`), and :func:`open_marker_file`, which refuses what is not a regular file.

In memory positions are always millimetres, shape ``(n_frames, n_markers, 3)``, float64,
with NaN where a marker is missing (docs: conventions).  The formats and the bounds are
described in ``docs/formats/markers.rst``.
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO

import numpy as np

from facevis.errors import FileFormatError, InputError
from facevis.files import open_regular_file, read_regular_file

__all__ = ["MARKER_RATE_RANGE_HZ", "MAX_ABS_POSITION_MM", "MAX_ABS_TIME_S", "MAX_DURATION_S", "MAX_MARKERS",
           "MAX_SAMPLES", "MM_PER_UNIT", "POSITION_EXPECTED", "WRITE_DECIMALS", "MarkerData", "canonical_units",
           "check_extent", "check_rate", "check_time", "implausible", "markers_info", "open_marker_file",
           "read_marker_file"]

#: Millimetres per unit of every length unit a marker file may declare.
MM_PER_UNIT = {"mm": 1.0, "cm": 10.0, "m": 1000.0}
_UNIT_ALIASES = {
    "mm": "mm", "millimeter": "mm", "millimeters": "mm", "millimetre": "mm", "millimetres": "mm",
    "cm": "cm", "centimeter": "cm", "centimeters": "cm", "centimetre": "cm", "centimetres": "cm",
    "m": "m", "meter": "m", "meters": "m", "metre": "m", "metres": "m",
}
#: Decimals written per unit, so that TRC/CSV files keep positions to 1e-6 mm.
WRITE_DECIMALS = {"mm": 6, "cm": 7, "m": 9}


def canonical_units(text: str) -> str | None:
    """The canonical name of a length unit.

    Parameters
    ----------
    text : str
        A unit as a file or a caller gives it (``"mm"``, ``" Millimeters "``, ``"m"``, ...).

    Returns
    -------
    str or None
        ``'mm'``, ``'cm'`` or ``'m'``; None for a unit facevis does not know.

    Examples
    --------
    >>> canonical_units(" Centimetres"), canonical_units("inch")
    ('cm', None)
    """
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
        units = canonical_units(self.units)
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
#: The largest magnitude of a time in a marker file (the start time, any CSV time), in seconds:
#: 1e10 s (317 years) leaves room for Unix times.
MAX_ABS_TIME_S = 1e10
#: The largest magnitude of a coordinate, in mm (1000 km): anything larger is garbage.
MAX_ABS_POSITION_MM = 1e9
#: The end of the message that refuses a coordinate outside :data:`MAX_ABS_POSITION_MM`.
POSITION_EXPECTED = (f"expected a finite coordinate within +-{MAX_ABS_POSITION_MM:g} mm "
                     "(or a missing sample)")


def check_rate(path: Path, rate: float, field: str) -> float:
    """Refuse a frame rate outside :data:`MARKER_RATE_RANGE_HZ`.

    Parameters
    ----------
    path : pathlib.Path
        The file, named in the message.
    rate : float
        The rate it declares, in Hz.
    field : str
        Where the file declares it, for the message (``"TRC header DataRate"``).

    Returns
    -------
    float
        ``rate``.

    Raises
    ------
    FileFormatError
        ``rate`` is not finite or outside :data:`MARKER_RATE_RANGE_HZ`.

    Examples
    --------
    >>> check_rate(Path("m.trc"), 0.0, "DataRate")
    Traceback (most recent call last):
    ...
    facevis.errors.FileFormatError: m.trc: DataRate is 0.0 Hz; expected a marker frame rate from 0.01 to 100000 Hz
    """
    low, high = MARKER_RATE_RANGE_HZ
    if not (math.isfinite(rate) and low <= rate <= high):
        raise FileFormatError(path, f"{field} is {rate!r} Hz; expected a marker frame rate from {low:g} to "
                                    f"{high:g} Hz")
    return rate


def check_extent(path: Path, n_frames: int, n_markers: int, rate: float, what: str,
                 max_samples: int = MAX_SAMPLES) -> None:
    """Refuse a frame or marker count no real recording has, before anything is allocated for it.

    Parameters
    ----------
    path : pathlib.Path
        The file, named in the message.
    n_frames, n_markers : int
        The counts the file declares (or holds).
    rate : float
        Its frame rate in Hz (already checked by :func:`check_rate`).
    what : str
        The start of the message (``"the TRC header declares"``).
    max_samples : int, optional
        The most frames x markers accepted (:data:`MAX_SAMPLES`).

    Raises
    ------
    FileFormatError
        More than :data:`MAX_MARKERS` markers, more than ``max_samples``
        samples, or longer than :data:`MAX_DURATION_S`.

    Examples
    --------
    >>> check_extent(Path("m.csv"), 300, 23, 60.0, "the CSV file holds")      # a plausible recording
    """
    if n_markers > MAX_MARKERS:
        raise FileFormatError(path, f"{what} {n_markers} markers; expected at most {MAX_MARKERS}")
    if n_frames * n_markers > max_samples:
        raise FileFormatError(path, f"{what} {n_frames} frames of {n_markers} markers ({n_frames * n_markers} "
                                    f"samples); expected at most {max_samples:.3g} samples")
    if n_frames / rate > MAX_DURATION_S:
        raise FileFormatError(path, f"{what} {n_frames} frames at {rate:g} Hz, {n_frames / rate:.6g} s; expected "
                                    f"a recording of at most {MAX_DURATION_S:g} s")


def check_time(path: Path, value: float, where: str) -> float:
    """Refuse a time that is not finite or beyond :data:`MAX_ABS_TIME_S`.

    Parameters
    ----------
    path : pathlib.Path
        The file, named in the message.
    value : float
        The time, in seconds.
    where : str
        Where the file holds it (``"line 7, column 1 (time_s)"``).

    Returns
    -------
    float
        ``value``.

    Raises
    ------
    FileFormatError
        ``value`` is NaN, infinite or beyond +-:data:`MAX_ABS_TIME_S`.

    Examples
    --------
    >>> check_time(Path("m.csv"), 0.5, "line 2, column 1 (time_s)")
    0.5
    """
    if not (math.isfinite(value) and abs(value) <= MAX_ABS_TIME_S):
        raise FileFormatError(path, f"{where}: time {value!r} s; expected a finite time within "
                                    f"+-{MAX_ABS_TIME_S:g} s")
    return value


def implausible(values: np.ndarray, mm_per_unit: float = 1.0) -> np.ndarray:
    """Mask of the coordinates that are neither NaN (missing) nor finite within :data:`MAX_ABS_POSITION_MM`.

    Parameters
    ----------
    values : ndarray
        Coordinates in a file's unit.
    mm_per_unit : float, optional
        Millimetres per unit of ``values`` (:data:`MM_PER_UNIT`); 1 for mm.

    Returns
    -------
    ndarray of bool
        The shape of ``values``; True where a value is infinite or too large.

    Examples
    --------
    >>> implausible(np.array([1.0, np.nan, np.inf, 2e6]), mm_per_unit=1000.0).tolist()
    [False, False, True, True]
    """
    with np.errstate(invalid="ignore"):
        return ~np.isnan(values) & ~(np.abs(values) <= MAX_ABS_POSITION_MM / mm_per_unit)


def open_marker_file(path: Path) -> BinaryIO:
    """Open a marker file for binary reading, refusing what is not a regular file (without blocking on a FIFO).

    Parameters
    ----------
    path : pathlib.Path

    Returns
    -------
    BinaryIO
        The open file (the caller closes it).

    Raises
    ------
    FileFormatError
        As :func:`facevis.files.open_regular_file` (missing, a directory, a
        named pipe, a device, or it cannot be opened).

    Examples
    --------
    >>> open_marker_file(Path("/"))
    Traceback (most recent call last):
    ...
    facevis.errors.FileFormatError: /: is a directory, expected a marker file
    """
    return open_regular_file(path, "a marker file")


def read_marker_file(path: Path) -> bytes:
    """The bytes of a marker file (see :func:`open_marker_file`).

    Parameters
    ----------
    path : pathlib.Path

    Returns
    -------
    bytes

    Raises
    ------
    FileFormatError
        As :func:`open_marker_file`, or the read fails (:func:`facevis.files.read_regular_file`).
    """
    return read_regular_file(path, "a marker file")
