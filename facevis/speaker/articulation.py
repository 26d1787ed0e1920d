"""Articulation of the digital speaker: four controls and the skin deformation they cause.

Controls (:class:`Articulation`):

``jaw``
    Jaw opening, mm: the downward displacement of the chin point.  The lower
    face rotates about a hinge axis (x) through the temporomandibular joint.
``aperture``
    Lip opening at the midline, mm (negative: lips pressed together, the
    overlap of a sealed, compressed closure).  The lower lip follows the jaw
    and is then raised or lowered so that the inner-lip gap is
    ``aperture * mouth_profile(s)`` along the mouth.
``rounding``
    0..1: lip rounding; the mouth narrows by about 30 % and protrudes by 7 mm.
``spread``
    0..1: lip spreading; the corners move out by about 12 % and back.

The deformation acts on material points ``(s, h)`` of the neutral skin with
a ``side`` flag (+1 upper lip side of the mouth slit, -1 lower side, 0 away
from the mouth), because the lips part: the displacement field is
discontinuous across the slit between the mouth corners and continuous
everywhere else.
"""

from __future__ import annotations

from dataclasses import astuple, dataclass

import numpy as np

from .head import MOUTH_HALF_WIDTH, mouth_profile, radius0, slit_height
from .warp import place

__all__ = ["Articulation", "HINGE", "POSTURES", "deform", "jaw_angle", "rotate_about_hinge", "side_of", "smoothstep"]

#: Jaw hinge: a line parallel to x through (y, z) = (5, 0) mm in the head frame.
HINGE = np.array([0.0, 5.0, 0.0])
#: Material position of the chin point whose displacement defines ``jaw``.
CHIN = (0.0, -61.0)


@dataclass(frozen=True)
class Articulation:
    """Articulatory state (see the module docstring for the meaning and units)."""

    jaw: float = 0.0
    aperture: float = 0.0
    rounding: float = 0.0
    spread: float = 0.0

    def as_array(self) -> np.ndarray:
        """The controls as ``[jaw, aperture, rounding, spread]``."""
        return np.array(astuple(self), dtype=np.float64)

    @classmethod
    def fields(cls) -> tuple[str, ...]:
        """Names of the controls, in array order."""
        return ("jaw", "aperture", "rounding", "spread")


#: The eight basis postures scanned in the paper.
POSTURES = {
    "neutral": Articulation(jaw=1.5, aperture=0.0, rounding=0.0, spread=0.0),
    "a": Articulation(jaw=17.0, aperture=14.0, rounding=0.0, spread=0.15),
    "i": Articulation(jaw=4.0, aperture=3.0, rounding=0.0, spread=1.0),
    "u": Articulation(jaw=5.0, aperture=4.5, rounding=1.0, spread=0.0),
    "e": Articulation(jaw=9.0, aperture=7.5, rounding=0.0, spread=0.6),
    "o": Articulation(jaw=11.0, aperture=9.5, rounding=0.75, spread=0.0),
    "open": Articulation(jaw=20.0, aperture=18.0, rounding=0.0, spread=0.0),
    "close": Articulation(jaw=0.5, aperture=-1.2, rounding=0.0, spread=0.25),
}


def side_of(s, h):
    """Side of the mouth slit of material points: +1 above, -1 below, 0 beyond the corners."""
    s = np.asarray(s, dtype=np.float64)
    h = np.asarray(h, dtype=np.float64)
    inside = np.abs(s) < MOUTH_HALF_WIDTH
    return np.where(inside, np.where(h >= slit_height(s), 1, -1), 0).astype(np.int8)


def smoothstep(x):
    """The cubic smoothstep ``3x^2 - 2x^3`` of ``x`` clipped to [0, 1]: 0 below 0, 1 above 1, smooth between.

    Examples
    --------
    >>> smoothstep(np.array([-1.0, 0.5, 2.0]))
    array([0. , 0.5, 1. ])
    """
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def _jaw_weight(s, h, side):
    """Fraction of the jaw rotation a material point follows (discontinuous only across the slit)."""
    w = smoothstep((-12.0 - h) / 40.0)
    m = mouth_profile(s)
    return np.where(side < 0, w + (1.0 - w) * m, np.where(side > 0, w - w * m, w))


def rotate_about_hinge(p, angle):
    """Rotate points (n, 3) about the hinge axis by per-point angles (n,); positive opens the jaw."""
    c, s = np.cos(angle), np.sin(angle)
    d = p - HINGE
    y = c * d[:, 1] - s * d[:, 2]
    z = s * d[:, 1] + c * d[:, 2]
    return np.stack([p[:, 0], y + HINGE[1], z + HINGE[2]], axis=1)


def jaw_angle(jaw, warp=None):
    """The jaw rotation (radians) about the hinge that lowers the chin by ``jaw`` mm (along its arc).

    ``warp`` (:class:`~facevis.speaker.warp.MaterialWarp` or None) places the chin point.
    """
    chin = place(0.0, CHIN[1], radius0(*CHIN), warp) - HINGE
    return jaw / np.hypot(chin[1], chin[2])


def _lip_stage(s, h, side, art, r0=None, warp=None):
    """Lateral and radial lip shaping (rounding, spreading) in material space; cartesian points.

    ``r0`` is the neutral radius at ``(s, h)`` when already known; ``warp`` places the points
    (:func:`~facevis.speaker.warp.place`).
    """
    hs = slit_height(s)
    w_lip = np.exp(-0.5 * ((s / 30.0) ** 2 + ((h - hs) / 11.0) ** 2))
    w_lat = np.exp(-0.5 * (s / 40.0) ** 4) * np.exp(-0.5 * ((h - hs) / 12.0) ** 2)
    ds = (-0.33 * art.rounding + 0.12 * art.spread) * s * w_lat
    dr = (7.0 * art.rounding - 1.5 * art.spread) * w_lip
    dh = 1.0 * art.spread * w_lip * np.clip(np.abs(s) / MOUTH_HALF_WIDTH, 0, 1) ** 2
    r = (radius0(s, h) if r0 is None else r0) + dr
    return place(s + ds, h + dh, r, warp)


def deform(s, h, side, art: Articulation, *, neutral_radius=None, warp=None) -> np.ndarray:
    """Head-frame positions ``(n, 3)`` of material points ``(s, h, side)`` under ``art``.

    Parameters
    ----------
    s, h : array_like, shape (n,)
        Material coordinates (mm) on the neutral skin.
    side : array_like of int, shape (n,)
        Mouth-slit side of every point (:func:`side_of`); points exactly on the
        slit exist twice, once per side.
    art : Articulation
    neutral_radius : array_like, shape (n,), optional
        ``radius0(s, h)``, when the caller has it (it does not depend on ``art``).
    warp : MaterialWarp, optional
        Where the neutral material points are placed (:mod:`facevis.speaker.warp`); None: today's speaker.

    Returns
    -------
    ndarray, shape (n, 3)
        Cartesian head-frame positions in mm (docs: conventions).
    """
    s = np.asarray(s, dtype=np.float64).ravel()
    h = np.asarray(h, dtype=np.float64).ravel()
    side = np.asarray(side).ravel()
    alpha = jaw_angle(art.jaw, warp)
    p = rotate_about_hinge(_lip_stage(s, h, side, art, neutral_radius, warp), alpha * _jaw_weight(s, h, side))

    # Lip opening: the gap the jaw leaves at the slit, corrected to aperture * profile.  It depends
    # on s only, so it is evaluated once per distinct s of the points on the lower lip side.
    hs = slit_height(s)
    m = mouth_profile(s)
    lower = np.nonzero(side < 0)[0]
    lift_lower = np.zeros(s.size)
    raise_upper = 0.25 * max(art.aperture, 0.0) * m
    if lower.size:
        su, inv = np.unique(s[lower], return_inverse=True)
        hu = slit_height(su)
        n = su.size
        both = np.concatenate([su, su])
        sides = np.concatenate([np.ones(n), -np.ones(n)])
        slit_pts = rotate_about_hinge(_lip_stage(both, np.concatenate([hu, hu]), sides, art, warp=warp),
                             alpha * _jaw_weight(both, np.concatenate([hu, hu]), sides))
        jaw_gap = slit_pts[:n, 1] - slit_pts[n:, 1]
        lift_lower[lower] = (jaw_gap + 0.25 * max(art.aperture, 0.0) * mouth_profile(su)
                             - art.aperture * mouth_profile(su))[inv]
    f_up = np.exp(-0.5 * (np.clip(h - hs, 0, None) / 7.0) ** 2)
    f_lo = smoothstep(1.0 - (hs - h) / 15.0)
    p[:, 1] += np.where(side > 0, raise_upper * f_up, 0.0) + lift_lower * f_lo
    return p
