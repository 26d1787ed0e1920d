"""The in-memory cylindrical scan, and the checks every scan (and input file) reader applies.

:class:`CylindricalScan` is a radius grid with its sampling and colour map.

The readers of scan files (:mod:`facevis.io.echo`, :mod:`facevis.io.rangeimage`)
share the plausibility rules of this module, so a damaged file is refused the
same way whatever its format (:func:`grid_problem`, :func:`radius_problem`),
and every reader of facevis refuses what is not a regular file before opening
it (:func:`facevis.files.require_regular_file`, :func:`facevis.files.open_regular_file`):
a named pipe would block the reader forever, a device could feed it without end.
No file format here: the scan files are :mod:`facevis.io.echo`
(``docs/formats/echo.rst``) and :mod:`facevis.io.rangeimage`
(``docs/formats/range_image.rst``), chosen by :mod:`facevis.io.scans`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from facevis.conventions import cylindrical_to_cartesian, grid_height, grid_theta
from facevis.errors import InputError

__all__ = [
    "LGINCR_ROUNDING_RAD",
    "MAX_GRID_SAMPLES",
    "MAX_GRID_SIDE",
    "MAX_HEIGHT_MM",
    "MAX_RADIUS_MM",
    "CylindricalScan",
    "grid_problem",
    "radius_problem",
]

#: The largest NLG or NLT a scan file may declare (checked before anything is allocated).
MAX_GRID_SIDE = 16384
#: The largest number of samples ``NLG * NLT`` of a scan file (64 Mi: 512 MiB of float64 radii).
MAX_GRID_SAMPLES = 1 << 26
#: The tallest plausible grid, ``NLT * ltincr``, in mm (10 m).
MAX_HEIGHT_MM = 10_000.0
#: The largest plausible radius, in mm (10 m).
MAX_RADIUS_MM = 10_000.0
#: Echo files store the longitude step in whole microradians: a closed grid may exceed one turn
#: by up to this much per longitude.
LGINCR_ROUNDING_RAD = 0.5e-6


# --------------------------------------------------------------------------------------------- plausibility

def grid_problem(nlg: int, nlt: int, lgincr: float, ltincr: float, labels: dict[str, str]) -> str | None:
    """What makes a scan grid implausible, or None; the rule every scan reader applies.

    A grid is plausible when NLG and NLT are 1..:data:`MAX_GRID_SIDE` with
    at most :data:`MAX_GRID_SAMPLES` samples, both steps are positive and
    finite, the longitudes cover at most one turn (``NLG * lgincr <= 2 pi``
    once each step is allowed :data:`LGINCR_ROUNDING_RAD` of rounding) and
    the grid is at most :data:`MAX_HEIGHT_MM` high (``NLT * ltincr``).

    Parameters
    ----------
    nlg, nlt : int
    lgincr : float
        Longitude step, radians.
    ltincr : float
        Latitude step, mm.
    labels : dict
        How the file calls each value, with the value as the file holds it,
        for the message: keys ``nlg``, ``nlt``, ``lgincr``, ``ltincr``
        (``{"lgincr": "LGINCR=12272 (urad)", ...}``).

    Returns
    -------
    str or None
        The problem, as the end of a :class:`FileFormatError` message.

    Examples
    --------
    >>> labels = {"nlg": "NLG=512", "nlt": "NLT=512", "lgincr": "LGINCR=12272000", "ltincr": "LTINCR=800"}
    >>> grid_problem(512, 512, 12272e-6, 0.8, labels) is None
    True
    >>> grid_problem(512, 512, 12.272, 0.8, labels).split(";")[0]
    'NLG=512 longitudes of LGINCR=12272000 cover 360005 degrees'
    """
    for key, n in (("nlg", nlg), ("nlt", nlt)):
        if not 1 <= n <= MAX_GRID_SIDE:
            return f"{labels[key]} must be 1..{MAX_GRID_SIDE}"
    if nlg * nlt > MAX_GRID_SAMPLES:
        return (f"{labels['nlg']} x {labels['nlt']} is {nlg * nlt} samples, more than the {MAX_GRID_SAMPLES} of the "
                f"largest grid facevis reads")
    for key, step in (("lgincr", lgincr), ("ltincr", ltincr)):
        if not (math.isfinite(step) and step > 0):
            return f"{labels[key]} must be a positive step"
    if nlg * (lgincr - LGINCR_ROUNDING_RAD) > 2.0 * math.pi * (1.0 + 1e-12):
        return (f"{labels['nlg']} longitudes of {labels['lgincr']} cover {math.degrees(nlg * lgincr):.6g} degrees; "
                f"a cylindrical scan covers at most one turn (360 degrees, with the step rounded to whole "
                f"microradians)")
    if nlt * ltincr > MAX_HEIGHT_MM:
        return (f"{labels['nlt']} latitudes of {labels['ltincr']} make a grid {nlt * ltincr / 1000.0:.6g} m high; "
                f"a plausible scan is at most {MAX_HEIGHT_MM / 1000.0:g} m high")
    return None


def radius_problem(radius: np.ndarray) -> str | None:
    """What makes the radii of a scan implausible, or None; the rule every scan reader applies.

    A scan is refused when no sample holds a positive radius (every sample
    void, or every radius zero or negative: the data are damaged), when a
    radius is infinite (void samples are NaN), or when a radius exceeds
    :data:`MAX_RADIUS_MM`.

    Parameters
    ----------
    radius : ndarray of float
        Radii in mm, NaN where void.

    Returns
    -------
    str or None
        The problem, as the end of a :class:`FileFormatError` message.

    Examples
    --------
    >>> radius_problem(np.array([np.nan, 80.0])) is None
    True
    >>> radius_problem(np.array([np.nan, -80.0, 0.0]))
    'no positive radius among its 2 valid samples (the largest is 0 mm): the data are damaged'
    """
    flat = np.asarray(radius, dtype=np.float64).reshape(-1)
    if flat.size == 0:
        return "the grid holds no samples"
    hi, lo = float(np.fmax.reduce(flat)), float(np.fmin.reduce(flat))      # NaN-ignoring, no warnings
    if math.isnan(hi):
        return "every sample is void: the scan holds no radius"
    if math.isinf(hi) or math.isinf(lo):
        return "holds infinite radii (void samples are NaN): the data are damaged"
    if hi <= 0:
        n = int(np.count_nonzero(~np.isnan(flat)))
        return f"no positive radius among its {n} valid samples (the largest is {hi:g} mm): the data are damaged"
    if hi > MAX_RADIUS_MM:
        return (f"radius {hi:.6g} mm is more than {MAX_RADIUS_MM:g} mm ({MAX_RADIUS_MM / 1000.0:g} m): "
                f"not a plausible scan")
    return None


@dataclass(frozen=True, eq=False)
class CylindricalScan:
    """A cylindrical range scan (docs: conventions and formats/echo).

    Parameters
    ----------
    radius : ndarray, shape (nlg, nlt), float64
        Radius in mm of every sample, NaN where the sample is void.
    lgincr : float
        Longitude step in radians.
    ltincr : float
        Latitude (height) step in mm.
    lg_window, lt_window : tuple of int
        Inclusive index bounds of the data window (the echo header's
        LGMIN/LGMAX and LTMIN/LTMAX).
    header : dict of str to str
        Every header field, verbatim, in file order (empty for a new scan).
    texture : ndarray, shape (nlg, nlt, 3), uint8, optional
        The colour map on the same grid, ``texture[lg, lt]``.
    name : str
        A label (the file stem, or the basis shape name).
    rshift : int
        Radius quantization of the echo format: radii are multiples of
        ``2**rshift`` micrometres.

    Notes
    -----
    Arrays are not copied; a scan is treated as immutable.  Functions that
    change a scan return a new one.
    """

    radius: np.ndarray
    lgincr: float
    ltincr: float
    lg_window: tuple[int, int] | None = None
    lt_window: tuple[int, int] | None = None
    header: dict = field(default_factory=dict)
    texture: np.ndarray | None = None
    name: str = ""
    rshift: int = 0

    def __post_init__(self):
        r = np.asarray(self.radius)
        if r.ndim != 2:
            raise InputError(f"scan {self.name!r}: radius must be a 2-D (nlg, nlt) grid, got shape {r.shape}")
        if self.texture is not None and np.shape(self.texture)[:2] != r.shape:
            raise InputError(
                f"scan {self.name!r}: texture grid {np.shape(self.texture)[:2]} does not match radius grid {r.shape}")
        nlg, nlt = r.shape
        if self.lg_window is None:
            object.__setattr__(self, "lg_window", (0, nlg - 1))
        if self.lt_window is None:
            object.__setattr__(self, "lt_window", (0, nlt - 1))

    @property
    def nlg(self) -> int:
        """Number of longitudes."""
        return self.radius.shape[0]

    @property
    def nlt(self) -> int:
        """Number of latitudes."""
        return self.radius.shape[1]

    @property
    def valid(self) -> np.ndarray:
        """Boolean mask ``(nlg, nlt)`` of the samples that hold a radius."""
        return np.isfinite(self.radius)

    @property
    def n_valid(self) -> int:
        """Number of valid samples."""
        return int(np.count_nonzero(self.valid))

    @property
    def void_fraction(self) -> float:
        """Fraction of the grid that is void."""
        return 1.0 - self.n_valid / self.radius.size

    @property
    def theta(self) -> np.ndarray:
        """Longitude of every column, radians, shape ``(nlg,)``."""
        return grid_theta(self.nlg, self.lgincr)

    @property
    def height(self) -> np.ndarray:
        """Height of every row, mm, shape ``(nlt,)``."""
        return grid_height(self.nlt, self.ltincr)

    def points(self) -> np.ndarray:
        """Cartesian points ``(nlg, nlt, 3)`` of every sample (NaN where void)."""
        return cylindrical_to_cartesian(self.theta[:, None], self.height[None, :], self.radius)
