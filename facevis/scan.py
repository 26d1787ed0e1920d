"""The in-memory cylindrical scan: a radius grid with its sampling and colour map."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .conventions import cylindrical_to_cartesian, grid_height, grid_theta
from .errors import InputError

__all__ = ["CylindricalScan"]


@dataclass(frozen=True, eq=False)
class CylindricalScan:
    """A cylindrical range scan (DESIGN sections 4 and 5).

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
