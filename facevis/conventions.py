"""The coordinate conventions of facevis, in one place: the scan frame, the lab frame, units.

The scan (head) frame
---------------------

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

The fitted basis meshes, the synthesized face and every per-vertex error field
live in this scan frame (the *head frame*).

The lab frame
-------------
Markers are recorded in the lab frame of the motion-capture system, whose
axes and origin are the lab's own.  Head-motion removal expresses them in a
head frame (the lab's axes at a reference head pose), and registration
carries every scan frame into it (``p_head = R p_scan + t``); nothing in
facevis depends on where the lab's origin is or how its axes point.  A view
of the solved face without a camera looks at it from its own front and up:
the scan frame's :data:`SCAN_FRONT` and :data:`SCAN_UP` carried by the
registrations (:func:`facevis.kinematics.registration.face_axes`).  Only
where no registration is at hand does facevis fall back to the lab
directions a session states in ``[markers] up`` and ``[markers] front``
(``"+x"`` ... ``"-z"`` or a 3-vector), by default :data:`LAB_UP` and
:data:`LAB_FRONT`, the usual Z-up convention of C3D labs with the subject
facing -y.

Phonetics
---------
:data:`BILABIALS` are the phonemes at which the lips close.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "BASIS_SHAPES",
    "BILABIALS",
    "LAB_FRONT",
    "LAB_UP",
    "SCAN_FRONT",
    "SCAN_UP",
    "axis_vector",
    "cartesian_to_cylindrical",
    "cylindrical_to_cartesian",
    "grid_height",
    "grid_theta",
]

#: The basis shape names of the paper, in their canonical order.
BASIS_SHAPES = ("neutral", "a", "i", "u", "e", "o", "open", "close")

#: The direction the face looks in the scan (head) frame: +z.
SCAN_FRONT = (0.0, 0.0, 1.0)

#: Up in the scan (head) frame: +y.
SCAN_UP = (0.0, 1.0, 0.0)

#: The phonemes at which the lips close (bilabial stops and nasal).
BILABIALS = ("p", "b", "m")

#: The lab's up direction when a session does not state ``[markers] up`` (a fallback: views use the registration).
LAB_UP = "+z"

#: The direction the face looks in the lab when a session does not state ``[markers] front``.
LAB_FRONT = "-y"

_AXES = {"x": 0, "y": 1, "z": 2}


def axis_vector(spec) -> np.ndarray:
    """The unit vector of a direction: ``"+x"``, ``"-y"``, ... or three numbers.

    Examples
    --------
    >>> axis_vector("-y")
    array([ 0., -1.,  0.])
    >>> axis_vector([0, 0, 2])
    array([0., 0., 1.])
    """
    if isinstance(spec, str):
        s = spec.strip().lower()
        sign = -1.0 if s.startswith("-") else 1.0
        s = s.lstrip("+-")
        if s not in _AXES or len(spec.strip()) > 2:
            raise ValueError(f"a direction is '+x', '-x', '+y', '-y', '+z', '-z' or three numbers, not {spec!r}")
        v = np.zeros(3)
        v[_AXES[s]] = sign
        return v
    try:
        v = np.asarray(spec, dtype=np.float64).reshape(3)
    except (TypeError, ValueError):
        raise ValueError(f"a direction is '+x', '-x', '+y', '-y', '+z', '-z' or three numbers, not {spec!r}") from None
    n = float(np.linalg.norm(v))
    if not np.isfinite(v).all() or n < 1e-9:
        raise ValueError(f"a direction must be a finite, non-zero vector, not {spec!r}")
    return v / n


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
