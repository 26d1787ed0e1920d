"""Marker trajectories: the :class:`MarkerData` container and its files, chosen by extension.

Three file formats are read and written, one module each, chosen by the file extension
(:data:`MARKER_FORMATS`):

``.c3d`` (:mod:`facevis.io.markers.c3d`)
    The biomechanics standard, through `ezc3d <https://github.com/pyomeca/ezc3d>`_.
    POINT:UNITS (``mm``, ``cm`` or ``m``) is converted to mm; a sample is
    missing when its residual is negative or its coordinates are NaN.
``.trc`` (:mod:`facevis.io.markers.trc`)
    The tab-separated text format of Motion Analysis and OpenSim.
``.csv`` (:mod:`facevis.io.markers.csv`)
    The facevis CSV: a ``time_s`` column, then ``<name>_x,<name>_y,<name>_z``
    per marker, in mm.

:mod:`facevis.io.markers.core` holds the container and the bounds the readers share;
everything public is re-exported here, so ``from facevis.io.markers import read_markers,
MarkerData`` is all a caller needs.

In memory positions are always millimetres, shape ``(n_frames, n_markers, 3)``,
float64, with NaN where a marker is missing (docs: conventions).  A marker is
missing in a frame when any of its coordinates is: all three are then NaN.

Time convention: frame ``k`` is sampled at ``start_time_s + k / rate_hz``; the
recording lasts ``n_frames / rate_hz`` seconds (each frame stands for one
sample period), so its last frame is at ``start_time_s + duration_s - 1 / rate_hz``.

Readers check what they read against plausible ranges (:data:`MARKER_RATE_RANGE_HZ`,
:data:`MAX_DURATION_S`, :data:`MAX_SAMPLES`, :data:`MAX_ABS_TIME_S`,
:data:`MAX_ABS_POSITION_MM`, ...) and raise only :class:`~facevis.errors.FileFormatError`
for any content of a file.  A C3D file is checked byte by byte as ezc3d 1.7 will read it
before ezc3d sees it: ezc3d decides what the file holds, facevis refuses what would make
it hang, crash or read short.

The file formats are described in ``docs/formats/markers.rst``.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from facevis.errors import FileFormatError, InputError
from facevis.files import atomic_path, check_not_input, require_regular_file
from facevis.io.markers import c3d, csv, trc
from facevis.io.markers.c3d import C3D_MAX_ANALOG_SAMPLES, C3D_MAX_FRAMES, C3D_MAX_POINT_SAMPLES
from facevis.io.markers.core import (
    MARKER_RATE_RANGE_HZ,
    MAX_ABS_POSITION_MM,
    MAX_ABS_TIME_S,
    MAX_DURATION_S,
    MAX_MARKERS,
    MAX_SAMPLES,
    MarkerData,
    canonical_units,
    implausible,
    markers_info,
)
from facevis.io.markers.csv import CSV_RATE_TOLERANCE

__all__ = ["C3D_MAX_ANALOG_SAMPLES", "C3D_MAX_FRAMES", "C3D_MAX_POINT_SAMPLES", "CSV_RATE_TOLERANCE",
           "MARKER_EXTENSIONS", "MARKER_FORMATS", "MARKER_RATE_RANGE_HZ", "MAX_ABS_POSITION_MM", "MAX_ABS_TIME_S",
           "MAX_DURATION_S", "MAX_MARKERS", "MAX_SAMPLES", "MarkerData", "MarkerFormat", "markers_info",
           "read_markers", "write_markers"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class MarkerFormat:
    """One marker file format: its name and the module functions that read and write it.

    Attributes
    ----------
    name : str
        The format's name, for messages and docs (``"C3D"``).
    read : callable
        ``read(path) -> MarkerData``; raises only :class:`~facevis.errors.FileFormatError`
        for any content of the file (:func:`read_markers` has already checked the path is a
        regular file).
    write : callable
        ``write(data, tmp, units, target) -> None``: write ``data`` at the temporary path
        ``tmp`` in the canonical ``units``, naming ``target`` in messages
        (:func:`write_markers` makes the write atomic).
    """

    name: str
    read: Callable[[Path], MarkerData]
    write: Callable[[MarkerData, Path, str, Path], None]


#: Marker file extension -> its format (the order is the order of :data:`MARKER_EXTENSIONS`).
MARKER_FORMATS = {
    ".c3d": MarkerFormat("C3D", c3d.read_c3d, c3d.write_c3d),
    ".trc": MarkerFormat("TRC", trc.read_trc, trc.write_trc),
    ".csv": MarkerFormat("facevis CSV", csv.read_csv, csv.write_csv),
}
#: The marker file extensions facevis reads and writes.
MARKER_EXTENSIONS = tuple(MARKER_FORMATS)


def _extension(path: Path) -> str:
    ext = path.suffix.lower()
    if ext not in MARKER_FORMATS:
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
    reader = MARKER_FORMATS[_extension(path)].read
    require_regular_file(path, "a marker file")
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
    canonical = canonical_units(units)
    if canonical is None:
        raise InputError(f"{path}: unknown units {units!r}; expected one of mm, cm, m")
    if ext == ".csv" and canonical != "mm":
        raise InputError(f"{path}: the facevis CSV is always in mm, not {units!r}")
    _check_writable(data, path)
    if data.source:
        check_not_input(path, [data.source])
    writer = MARKER_FORMATS[ext].write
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
    if implausible(data.positions).any():
        raise InputError(f"{path}: a position is beyond +-{MAX_ABS_POSITION_MM:g} mm, not a plausible marker")
