"""Ground truth of the digital speaker: the true face surface and markers at any time.

The articulation and head motion of the recording are analytic functions of
time (:mod:`facevis.speaker.timeline`), so the true surface can be rebuilt at
any instant, not only at the 60 Hz frames stored in ``truth/``.

This module is the digital speaker's reference surface (``[truth] surface =
"facevis.speaker.truth"`` in its session.toml): it provides the
reference-surface protocol of :mod:`facevis.evaluation.reference`,
:func:`reference_surface` and :func:`lab_from_head`.

Examples
--------
>>> from facevis.speaker.truth import true_surface, true_markers
>>> face = true_surface(1.17, frame="head", resolution=4.0)
>>> face.n_points > 1000
True
>>> true_markers([0.0, 1.17]).shape
(2, 23, 3)
"""

from __future__ import annotations

import numpy as np

from .articulation import Articulation, deform
from .layout import MARKERS, marker_points
from .model import LAB_ROTATION, LAB_TRANSLATION, apply
from .surface import true_surface as _surface
from .timeline import articulation_at, head_pose_at

__all__ = ["lab_from_head", "reference_surface", "true_articulation", "true_markers", "true_surface"]


def true_articulation(t) -> np.ndarray:
    """Articulatory controls ``(n, 4)`` (jaw, aperture, rounding, spread) at marker-clock times ``t``."""
    return articulation_at(t)


def lab_from_head(t) -> tuple[np.ndarray, np.ndarray]:
    """``(R (n, 3, 3), t (n, 3))`` with ``p_lab = R p_head + t`` at times ``t``."""
    Rh, th = head_pose_at(t)
    return np.einsum("ij,njk->nik", LAB_ROTATION, Rh), th @ LAB_ROTATION.T + LAB_TRANSLATION


def true_surface(t: float, *, frame: str = "head", resolution: float = 1.0):
    """The true skin surface at time ``t`` (s) as a :class:`pyvista.PolyData`.

    ``frame`` is ``"head"`` (the head model frame, as the scans before their
    pose) or ``"lab"`` (the marker frame).  ``resolution`` scales the material
    grid (1.0: 0.5 x 0.4 mm).
    """
    if frame not in ("head", "lab"):
        raise ValueError(f"frame must be 'head' or 'lab', not {frame!r}")
    mesh = _surface(Articulation(*articulation_at(t)[0]), resolution=resolution)
    if frame == "lab":
        R, tt = lab_from_head(t)
        mesh.points = apply(R[0], tt[0], mesh.points)
    return mesh


def reference_surface(t: float, frame: str = "lab", resolution: float = 1.0):
    """The reference-surface protocol (:mod:`facevis.evaluation.reference`): :func:`true_surface` at ``t``.

    ``frame`` is ``"lab"`` (the default of the protocol) or ``"head"``;
    ``resolution`` scales the material grid (1.0: 0.5 x 0.4 mm).
    """
    return true_surface(t, frame=frame, resolution=resolution)


def true_markers(t, *, frame: str = "lab", names=None) -> np.ndarray:
    """Noise-free marker positions ``(n, n_markers, 3)`` at times ``t`` (all 23 markers by default)."""
    names = list(MARKERS) if names is None else list(names)
    s, h, side = marker_points(names)
    arts = articulation_at(t)
    pts = np.stack([deform(s, h, side, Articulation(*a)) for a in arts])
    if frame == "head":
        return pts
    R, tt = lab_from_head(t)
    return np.einsum("nij,nkj->nki", R, pts) + tt[:, None, :]
