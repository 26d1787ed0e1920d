"""Warps of the material plane: where a material point ``(s, h)`` of the neutral skin is placed.

The digital speaker's anatomy (geometry, texture, contours, markers and
articulation) is written in material coordinates ``(s, h)`` (:mod:`.head`).
A :class:`MaterialWarp` ``W`` moves the material point to ``(s', h') = W(s, h)``
before it is placed on the head: the neutral point is at longitude
``pi + s' / ARC_RADIUS``, height ``h'`` and radius ``radius0(s, h)``.  As
everything else stays in material coordinates, a single warp changes the
proportions of the whole face consistently: the texture, the contours, the
markers and the articulation follow the geometry.

:func:`place` is that one place; with ``warp=None`` it is exactly today's
placement, bit for bit.

The warp of :func:`real_proportions_warp` is

* ``h' = g(h)``: a monotone (PCHIP) spline of the height through the eye line,
  the brows, the mouth line and the chin;
* ``s' = sign(s) ((1 - w(h)) F_mouth(|s|) + w(h) F_eye(|s|))``: two monotone
  splines of the arc length, one through the eye corners (upper face), one
  through the mouth corners and the jaw angles (lower face), blended by a
  smoothstep of the height.

Both splines are increasing and ``g`` is increasing, and ``h'`` does not depend
on ``s``, so the Jacobian determinant ``ds'/ds * dh'/dh`` is positive
everywhere: the warp is smooth, fold-free and symmetric about ``s = 0``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.interpolate import PchipInterpolator

from ..conventions import cylindrical_to_cartesian
from .head import ARC_RADIUS

__all__ = ["MEASURE_ARC_RADIUS", "REAL_PROPORTIONS", "MaterialWarp", "place", "real_proportions_warp"]

#: The radius (mm per radian) at which the real head's arc lengths were measured (issue 13).
MEASURE_ARC_RADIUS = 85.0

#: Real proportions measured on a real head (issue 13): lateral arc lengths from the midline at
#: 85 mm per radian and vertical distances, mm.
REAL_PROPORTIONS = {
    "outer_eye_corner_arc_mm": 60.0, "inner_eye_corner_arc_mm": 26.0, "mouth_corner_arc_mm": 30.0,
    "jaw_angle_arc_mm": 96.0, "eye_to_mouth_mm": 68.0, "eye_to_brow_mm": 22.0, "mouth_to_chin_mm": 40.0,
}


def _sym_spline(x, y):
    """A monotone spline through ``(0, 0)`` and ``(+-x, +-y)``: odd data, so a C1 odd function."""
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    return PchipInterpolator(np.concatenate([-x[::-1], [0.0], x]), np.concatenate([-y[::-1], [0.0], y]))


def _smoothstep(x):
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def _dsmoothstep(x):
    inside = (x > 0.0) & (x < 1.0)
    return np.where(inside, 6.0 * x * (1.0 - x), 0.0)


@dataclass(frozen=True)
class MaterialWarp:
    """A fold-free, symmetric warp ``(s, h) -> (s', h')`` of the material plane (mm).

    Attributes
    ----------
    eye_s, eye_s_to : tuple of float
        Control points ``|s| -> |s'|`` of the upper-face arc-length spline.
    mouth_s, mouth_s_to : tuple of float
        Control points of the lower-face arc-length spline.
    blend_h : (float, float)
        Material heights between which the lower-face spline gives way to the upper-face one.
    h, h_to : tuple of float
        Control points ``h -> h'`` of the height spline (increasing).
    """

    eye_s: tuple
    eye_s_to: tuple
    mouth_s: tuple
    mouth_s_to: tuple
    blend_h: tuple
    h: tuple
    h_to: tuple
    _splines: dict = field(init=False, repr=False, compare=False)

    def __post_init__(self):
        for name in ("eye_s", "eye_s_to", "mouth_s", "mouth_s_to", "h", "h_to"):
            v = np.asarray(getattr(self, name), dtype=np.float64)
            if v.size < 2 or np.any(np.diff(v) <= 0):
                raise ValueError(f"warp control points {name} must increase, got {v.tolist()}")
        object.__setattr__(self, "_splines", {
            "eye": _sym_spline(self.eye_s, self.eye_s_to), "mouth": _sym_spline(self.mouth_s, self.mouth_s_to),
            "h": PchipInterpolator(np.asarray(self.h, float), np.asarray(self.h_to, float), extrapolate=True)})

    def _blend(self, h):
        lo, hi = self.blend_h
        return (h - lo) / (hi - lo)

    def __call__(self, s, h):
        """Warped ``(s', h')`` of material ``(s, h)`` (broadcastable arrays, mm)."""
        s = np.asarray(s, dtype=np.float64)
        h = np.asarray(h, dtype=np.float64)
        w = _smoothstep(self._blend(h))
        sp = self._splines
        a = np.abs(s)
        reach = self.eye_s[-1]
        inside = np.minimum(a, reach)
        f = (1.0 - w) * sp["mouth"](inside) + w * sp["eye"](inside)
        # beyond the last control point (the same for both splines): the identity's slope
        f = f + np.clip(a - reach, 0.0, None)
        return np.sign(s) * f, sp["h"](h)

    def jacobian_det(self, s, h):
        """``det dW/d(s, h)`` (dimensionless): positive everywhere for a fold-free warp."""
        s = np.asarray(s, dtype=np.float64)
        h = np.asarray(h, dtype=np.float64)
        x = self._blend(h)
        w = _smoothstep(x)
        sp = self._splines
        a = np.minimum(np.abs(s), self.eye_s[-1])
        dsds = np.where(np.abs(s) < self.eye_s[-1],
                        (1.0 - w) * sp["mouth"](a, 1) + w * sp["eye"](a, 1), 1.0)
        dhdh = sp["h"](h, 1)
        del x  # dh'/ds = 0, so ds'/dh (which the blend makes nonzero) does not enter the determinant
        return dsds * dhdh

    def params(self) -> dict:
        """The control points as plain lists (for ``truth/model.json``)."""
        return {"kind": "pchip-blend", "eye_s": list(self.eye_s), "eye_s_to": list(self.eye_s_to),
                "mouth_s": list(self.mouth_s), "mouth_s_to": list(self.mouth_s_to),
                "blend_h": list(self.blend_h), "h": list(self.h), "h_to": list(self.h_to),
                "meaning": "s' = sign(s) ((1 - w(h)) F_mouth(|s|) + w(h) F_eye(|s|)), h' = g(h); "
                           "w = smoothstep((h - blend_h[0]) / (blend_h[1] - blend_h[0])); PCHIP splines"}


def place(s, h, r, warp: MaterialWarp | None = None):
    """Head-frame position ``(n, 3)`` of material ``(s, h)`` at radius ``r``: the one place a warp acts.

    ``warp=None``: longitude ``pi + s / ARC_RADIUS``, height ``h`` (the default speaker).
    """
    if warp is None:
        return cylindrical_to_cartesian(np.pi + s / ARC_RADIUS, h, r)
    sw, hw = warp(s, h)
    return cylindrical_to_cartesian(np.pi + sw / ARC_RADIUS, hw, r)


def real_proportions_warp() -> MaterialWarp:
    """The warp that gives the digital speaker the real proportions of :data:`REAL_PROPORTIONS`.

    The material features it moves (today's speaker): the outer and inner eye
    corners (``|s|`` = 44.5, 17.5 at the eye line h = 22), the mouth corners
    (``|s|`` = 25, h = -30.4), the jaw angles (the ends of the jaw contour,
    ``|s|`` = 68), the brow line (the mean height of the brow contours,
    37.2) and the chin (the bottom of the jaw contour, h = -74).  Arc lengths
    measured at 85 mm per radian become material arc lengths at
    :data:`~facevis.speaker.head.ARC_RADIUS`.
    """
    from .head import brow_height, slit_height

    p = REAL_PROPORTIONS
    k = ARC_RADIUS / MEASURE_ARC_RADIUS
    # beyond the skin sheet (153 mm) the warp returns to the identity: 160 -> 160, then slope 1 to 250
    edge, reach = 160.0, 250.0
    eye_s = (17.5, 44.5, 68.0, edge, reach)
    eye_to = (p["inner_eye_corner_arc_mm"] * k, p["outer_eye_corner_arc_mm"] * k, p["jaw_angle_arc_mm"] * k, edge,
              reach)
    mouth_s = (25.0, 68.0, edge, reach)
    mouth_to = (p["mouth_corner_arc_mm"] * k, p["jaw_angle_arc_mm"] * k, edge, reach)
    eye_h, mouth_h, chin_h = 22.0, float(slit_height(25.0)), -74.0
    brow_h = float(np.mean(brow_height(np.linspace(18.0, 45.0, 5))))
    eye_to_h = 26.0  # the eye line 4 mm higher, so the longer face stays on the head
    h = (-250.0, -150.0, chin_h, mouth_h, eye_h, brow_h, 150.0, 250.0)
    h_to = (-250.0, -150.0, eye_to_h - p["eye_to_mouth_mm"] - p["mouth_to_chin_mm"], eye_to_h - p["eye_to_mouth_mm"],
            eye_to_h, eye_to_h + p["eye_to_brow_mm"], 150.0, 250.0)
    return MaterialWarp(eye_s=eye_s, eye_s_to=eye_to, mouth_s=mouth_s, mouth_s_to=mouth_to,
                        blend_h=(-28.0, 14.0), h=h, h_to=h_to)
