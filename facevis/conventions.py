"""The coordinate conventions of facevis, in one place (DESIGN section 4).

Cylindrical scans are sampled on a grid of longitude index ``lg`` (0..NLG-1)
and latitude index ``lt`` (0..NLT-1)::

    theta  = lg * lgincr                 (radians)
    height = (lt - NLT // 2) * ltincr    (mm, up)
    x = r sin(theta),  y = height,  z = -r cos(theta)

The face looks along +z (theta near pi, the middle column of the unwrapped
image), toward VTK's default camera.  Units are millimetres, seconds and
radians throughout; degrees appear only in user-facing text.

Colour maps (textures) of a scan live on the same grid: in memory an array
``texture[lg, lt]`` of RGB; in an image file, pixel (row ``NLG-1-lg``,
column ``lt``), which is the bottom-up SGI layout of the Cyberware colour map
and of ``fran_cut.ppm``.  Texture coordinates of sample (lg, lt) are
``(s, t) = (lt / (NLT-1), lg / (NLG-1))`` in VTK's convention (t = 0 at the
bottom row of the image), as in VTK's original ``vtkCyberReader``.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "BASIS_SHAPES",
    "cartesian_to_cylindrical",
    "cylindrical_to_cartesian",
    "grid_height",
    "grid_theta",
]

#: The basis shape names of the paper, in their canonical order.
BASIS_SHAPES = ("neutral", "a", "i", "u", "e", "o", "open", "close")


def grid_theta(nlg: int, lgincr: float) -> np.ndarray:
    """Longitude of every grid column, ``lg * lgincr`` (radians), shape ``(nlg,)``."""
    return np.arange(nlg, dtype=np.float64) * lgincr


def grid_height(nlt: int, ltincr: float) -> np.ndarray:
    """Height of every grid row, ``(lt - nlt // 2) * ltincr`` (mm), shape ``(nlt,)``."""
    return (np.arange(nlt, dtype=np.float64) - nlt // 2) * ltincr


def cylindrical_to_cartesian(theta, height, r) -> np.ndarray:
    """Points ``(..., 3)`` from cylindrical coordinates (radians, mm, mm).

    Examples
    --------
    >>> import numpy as np
    >>> cylindrical_to_cartesian(np.pi, 0.0, 100.0).round(9)   # the face: +z
    array([  0.,   0., 100.])
    """
    theta, height, r = np.broadcast_arrays(*(np.asarray(a, dtype=np.float64) for a in (theta, height, r)))
    return np.stack([r * np.sin(theta), height, -r * np.cos(theta)], axis=-1)


def cartesian_to_cylindrical(points) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(theta, height, r)`` of points ``(..., 3)``; theta in ``[0, 2 pi)``.

    The inverse of :func:`cylindrical_to_cartesian`.
    """
    p = np.asarray(points, dtype=np.float64)
    x, y, z = p[..., 0], p[..., 1], p[..., 2]
    theta = np.mod(np.arctan2(x, -z), 2.0 * np.pi)
    return theta, y.copy(), np.hypot(x, z)
