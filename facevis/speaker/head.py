"""The neutral head of the digital speaker: a procedural radial height field.

The head is described in *material coordinates* ``(s, h)``: ``s`` is the
arc length in mm across the face (``s = phi * ARC_RADIUS`` with
``phi = theta - pi``, positive toward the speaker's right, the viewer's
left), ``h`` the height in mm.  The neutral skin is the surface
``r = radius0(s, h)`` in the cylindrical coordinates of docs: conventions;
every feature is an explicit smooth term so the anatomy can be read off the
code.  Colour is a function of the same material coordinates, so it moves
with the skin when the face articulates.

Landmarks (mm, neutral): eyes at h = 22, ``|s| = 31``; nose tip at h = -2; mouth
slit at h = -32 with corners at ``|s| = 25``; chin at h = -60; chin underside at
h = -75 to -85.
"""

from __future__ import annotations

import numpy as np
from scipy.interpolate import PchipInterpolator

__all__ = [
    "ARC_RADIUS",
    "EYE",
    "MOUTH_HALF_WIDTH",
    "color0",
    "mouth_profile",
    "radius0",
    "slit_height",
]

#: Radius (mm) that converts longitude to material arc length.
ARC_RADIUS = 90.0
#: Half width of the mouth (corner position ``|s|``, mm).
MOUTH_HALF_WIDTH = 25.0
#: Eye centre (``|s|``, ``h``) and palpebral fissure semi-axes (mm).
EYE = {"s": 31.0, "h": 22.0, "half_width": 13.5, "half_height": 5.0}

_H = np.array([-140, -110, -90, -80, -72, -62, -50, -35, -15, 0, 20, 40, 60, 80, 100, 115, 130], float)
_DEPTH = np.array([58, 58, 60, 66, 80, 88, 90, 91, 92, 91, 88, 92, 91, 87, 78, 64, 40], float)
_HALF_WIDTH = np.array([50, 50, 51, 53, 55, 57, 61, 66, 71, 73.5, 75, 75, 74, 70, 62, 50, 30], float)
_depth = PchipInterpolator(_H, _DEPTH, extrapolate=True)
_half_width = PchipInterpolator(_H, _HALF_WIDTH, extrapolate=True)

# Nose: protrusion above the base surface along the midline, and its half width.
_NOSE_H = np.array([-22, -17, -13.5, -9, -4, -1, 4, 12, 20, 28, 34, 40], float)
_NOSE_P = np.array([0, 1.5, 7.5, 17.5, 22.0, 21.5, 15.5, 11.0, 7.0, 4.0, 2, 0], float)
_NOSE_W = np.array([5, 6, 7, 8.0, 8.0, 7.5, 6.5, 5.5, 5.0, 5.5, 6.5, 8], float)
_nose_p = PchipInterpolator(_NOSE_H, _NOSE_P, extrapolate=False)
_nose_w = PchipInterpolator(_NOSE_H, _NOSE_W, extrapolate=True)


def _g(s, h, s0, h0, ss, sh):
    return np.exp(-0.5 * (((s - s0) / ss) ** 2 + ((h - h0) / sh) ** 2))


def slit_height(s):
    """Height (mm) of the mouth slit (where the lips meet) at material ``s``."""
    sc = np.clip(s, -MOUTH_HALF_WIDTH, MOUTH_HALF_WIDTH) / MOUTH_HALF_WIDTH
    return -32.0 + 1.6 * sc**2


def mouth_profile(s):
    """Lateral profile of the mouth opening: 1 at the midline, 0 at and beyond the corners.

    ``cos^2`` shaped, so the opening is a smooth lens with pointed corners.
    """
    u = np.clip(np.abs(s) / MOUTH_HALF_WIDTH, 0.0, 1.0)
    return np.cos(0.5 * np.pi * u) ** 2


def _eye_terms(s, h):
    a = np.abs(s)
    e = EYE
    dr = -9.0 * _g(a, h, e["s"], e["h"], 11.0, 9.0)  # socket
    d2 = (a - e["s"]) ** 2 + (h - e["h"]) ** 2
    dr = dr + 6.5 * np.cos(0.5 * np.pi * np.clip(np.sqrt(d2) / 12.5, 0.0, 1.0)) ** 2  # eyeball
    # palpebral fissure: elliptic distance, 1 on the lid margin
    q = np.sqrt(((a - e["s"]) / e["half_width"]) ** 2 + ((h - e["h"] - 0.04 * (a - e["s"])) / e["half_height"]) ** 2)
    dr = dr + 1.3 * np.exp(-0.5 * ((q - 1.0) / 0.12) ** 2)  # lid margins
    dr = dr - 0.8 * np.exp(-0.5 * ((h - (e["h"] + 9.0 - 0.004 * (a - e["s"]) ** 2)) / 1.2) ** 2) * _g(
        a, h, e["s"], e["h"] + 9.0, 12.0, 50.0)  # upper lid crease
    return dr


def radius0(s, h):
    """Neutral skin radius (mm) at material coordinates ``(s, h)`` (mm).

    Vectorized over broadcastable arrays.
    """
    s = np.asarray(s, dtype=np.float64)
    h = np.asarray(h, dtype=np.float64)
    phi = s / ARC_RADIUS
    a = _half_width(h)
    b = _depth(h)
    r = a * b / np.sqrt((b * np.sin(phi)) ** 2 + (a * np.cos(phi)) ** 2)
    front = np.clip(np.cos(phi), 0.0, None) ** 0.5  # features live on the front
    aa = np.abs(s)

    dr = 3.5 * _g(aa, h, 30.0, 36.0, 14.0, 5.0) + 2.0 * _g(s, h, 0.0, 37.0, 10.0, 5.0)  # brow ridge, glabella
    dr += _eye_terms(s, h)
    # nose: a flat-sided ridge with the tip 25+ mm in front of the cheeks
    p = np.nan_to_num(_nose_p(h), nan=0.0)
    w = _nose_w(h)
    dr += np.clip(p, 0.0, None) * np.exp(-0.5 * np.abs(s / w) ** 2.6)
    dr += 5.0 * _g(aa, h, 12.5, -9.0, 4.0, 3.8)  # alae
    dr -= 1.0 * _g(aa, h, 16.5, -8.0, 1.5, 4.0)  # alar groove
    # nasolabial folds: grooves from the alae toward the mouth corners
    t = np.clip((h + 6.0) / (-28.0), 0.0, 1.0)
    line_s = 18.0 + 11.0 * t
    dr -= 1.4 * np.exp(-0.5 * ((aa - line_s) / 2.5) ** 2) * ((h < -4) & (h > -36)) * np.sin(np.pi * t)
    dr += 5.0 * _g(aa, h, 40.0, 2.0, 15.0, 14.0) + 3.0 * _g(aa, h, 46.0, 14.0, 12.0, 7.0)  # cheeks, cheekbones
    dr -= 2.0 * _g(aa, h, 64.0, 36.0, 10.0, 15.0)  # temples
    dr += 2.0 * _g(aa, h, 60.0, -50.0, 8.0, 10.0)  # jaw angle
    # philtrum: a groove between two ridges
    dr += -1.1 * _g(s, h, 0.0, -20.0, 2.6, 4.0) + 0.8 * _g(aa, h, 4.5, -20.5, 1.6, 4.0)
    # lips (with the muzzle of the teeth behind them) and the crease where they meet
    dr += 3.0 * _g(s, h, 0.0, -31.0, 24.0, 12.0)
    dr += 5.5 * _g(s, h, 0.0, -27.5, 16.0, 3.6) * mouth_profile(0.75 * s) ** 0.3
    dr += 5.8 * _g(s, h, 0.0, -37.5, 15.0, 3.8) * mouth_profile(0.75 * s) ** 0.3
    dr -= 2.2 * np.exp(-0.5 * ((h - slit_height(s)) / 1.0) ** 2) * mouth_profile(s) ** 0.5
    dr -= 1.5 * _g(aa, h, MOUTH_HALF_WIDTH + 0.5, slit_height(MOUTH_HALF_WIDTH), 2.2, 2.2)  # corners
    dr -= 2.5 * _g(s, h, 0.0, -46.5, 12.0, 3.0)  # mentolabial sulcus
    dr += 9.0 * _g(s, h, 0.0, -61.0, 12.0, 7.0)  # chin
    return r + dr * front


# ---------------------------------------------------------------------------
# colour

_SKIN = np.array([224, 180, 152], float) / 255
_BLUSH = np.array([214, 128, 118], float) / 255
_LIP = np.array([176, 72, 78], float) / 255
_BROW = np.array([62, 44, 34], float) / 255
_HAIR = np.array([40, 30, 24], float) / 255
_SCLERA = np.array([236, 234, 228], float) / 255
_IRIS = np.array([92, 62, 40], float) / 255
_PUPIL = np.array([12, 10, 10], float) / 255
_NOSTRIL = np.array([70, 34, 32], float) / 255
_MARKER = np.array([30, 90, 200], float) / 255


def _mix(base, color, weight):
    w = np.clip(weight, 0.0, 1.0)[..., None]
    return base * (1.0 - w) + color * w


def _smooth_noise(s, h, seed):
    """Low-frequency deterministic skin mottling in [-1, 1]."""
    rng = np.random.default_rng(seed)
    k = rng.normal(size=(6, 4))
    out = np.zeros(np.broadcast(s, h).shape)
    for fs, fh, ps, ph in k:
        out += np.sin(0.06 * fs * s + ps * 3) * np.cos(0.06 * fh * h + ph * 3)
    return out / 6.0


def brow_height(a):
    """Height (mm) of the eyebrow centre line at lateral distance ``a = |s|`` (mm)."""
    return 36.0 + 2.2 * np.exp(-0.5 * ((a - 31.0) / 9.0) ** 2) - 0.002 * (a - 31.0) ** 2


def vermilion_borders(s):
    """Heights (mm) of the upper and lower vermilion borders at ``s``: lens-shaped, meeting at the corners."""
    hs = slit_height(s)
    u = np.clip(np.abs(s) / (MOUTH_HALF_WIDTH + 0.5), 0.0, 1.0)
    taper = (1.0 - u**2) ** 0.55
    bow = 0.9 * np.exp(-0.5 * ((np.abs(s) - 4.5) / 2.5) ** 2) - 0.6 * np.exp(-0.5 * (s / 1.8) ** 2)
    return hs + (6.0 + bow) * taper, hs - 8.5 * taper


def lip_weight(s, h):
    """1 on the vermilion of both lips, 0 on skin (soft edge)."""
    hs = slit_height(s)
    upper_border, lower_border = vermilion_borders(s)
    inside_up = np.clip((upper_border - h) / 0.5 + 0.5, 0, 1) * (h >= hs)
    inside_lo = np.clip((h - lower_border) / 0.5 + 0.5, 0, 1) * (h < hs)
    return (inside_up + inside_lo) * (np.abs(s) < MOUTH_HALF_WIDTH + 0.5)


def color0(s, h, *, markers=(), seed=1998):
    """Skin colour (RGB floats in [0, 1], shape ``(..., 3)``) at material ``(s, h)``.

    ``markers`` is a sequence of ``(s, h)`` positions where a marker dot of
    2.5 mm radius is painted.
    """
    s = np.asarray(s, dtype=np.float64)
    h = np.asarray(h, dtype=np.float64)
    s, h = np.broadcast_arrays(s, h)
    aa = np.abs(s)
    c = np.broadcast_to(_SKIN, s.shape + (3,)) * (1.0 + 0.035 * _smooth_noise(s, h, seed))[..., None]
    c = _mix(c, _BLUSH, 0.28 * _g(aa, h, 42.0, 0.0, 11.0, 10.0) + 0.15 * _g(s, h, 0.0, -4.0, 6.0, 5.0))
    # hair: above the hairline and beyond the temples
    hairline = 86.0 - 0.002 * s**2 + 1.2 * np.sin(0.25 * s)
    side = np.clip((h - 10.0) / 6.0, 0, 1)
    c = _mix(c, _HAIR, np.clip((h - hairline) / 2.0, 0, 1) + side * np.clip((aa - 84.0) / 6.0, 0, 1))
    # brows
    brow_h = brow_height(aa)
    lateral = np.clip((aa - 15.0) / 2.0, 0, 1) * np.clip((47.0 - aa) / 3.0, 0, 1)
    brow = np.exp(-0.5 * ((h - brow_h) / 1.9) ** 4) * lateral
    c = _mix(c, _BROW, 0.92 * brow)
    # eyes
    e = EYE
    q = np.sqrt(((aa - e["s"]) / e["half_width"]) ** 2 + ((h - e["h"] - 0.04 * (aa - e["s"])) / e["half_height"]) ** 2)
    open_eye = np.clip((1.0 - q) / 0.08, 0, 1)
    d = np.hypot(aa - e["s"] + 0.8, h - e["h"])
    eye_col = _mix(np.broadcast_to(_SCLERA, c.shape), _IRIS, np.clip((5.6 - d) / 0.4, 0, 1))
    eye_col = _mix(eye_col, _PUPIL, np.clip((2.3 - d) / 0.3, 0, 1))
    c = _mix(c, eye_col, open_eye)
    c = _mix(c, _HAIR, 0.7 * np.exp(-0.5 * ((q - 1.0) / 0.05) ** 2) * (h > e["h"]))  # lashes line
    # nostrils
    nq = np.hypot((aa - 5.5) / 3.0, (h + 12.5) / 1.5)
    c = _mix(c, _NOSTRIL, 0.7 * np.clip((1.0 - nq) / 0.3, 0, 1))
    # lips
    c = _mix(c, _LIP, lip_weight(s, h))
    for ms, mh in markers:
        c = _mix(c, _MARKER, np.clip((2.5 - np.hypot(s - ms, h - mh)) / 0.4, 0, 1))
    return np.clip(c, 0.0, 1.0)


#: Colour of the oral cavity seen through parted lips.
CAVITY_COLOR = np.array([48, 14, 18], float) / 255
