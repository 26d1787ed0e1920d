"""Ground truth of the digital speaker: the true face surface and markers at any time.

The articulation and head motion of the recording are analytic functions of
time (:mod:`facevis.speaker.timeline`), so the true surface can be rebuilt at
any instant, not only at the 60 Hz frames stored in ``truth/``.

This module is the digital speaker's reference surface (``[truth] surface =
"facevis.speaker.truth"`` in its session.toml): it provides the
reference-surface protocol of :mod:`facevis.evaluation.reference`,
:func:`reference_surface` and :func:`lab_from_head` (today's speaker), and
:func:`reference_for`, which reads a session's ``truth/model.json`` and
returns the reference of the variant it was built as
(:mod:`facevis.speaker.variants`).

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

import json
import sys
from pathlib import Path

import numpy as np

from ..errors import FileFormatError
from .articulation import Articulation, deform
from .layout import marker_points
from .model import apply
from .surface import true_surface as _surface
from .timeline import articulation_at, head_pose_at
from .variants import DEFAULT, VARIANTS, Variant

__all__ = ["SpeakerTruth", "lab_from_head", "reference_for", "reference_surface", "true_articulation",
           "true_markers", "true_surface"]


class SpeakerTruth:
    """The truth of one digital speaker (a :class:`~facevis.speaker.variants.Variant`).

    Provides the reference-surface protocol (:meth:`reference_surface`,
    :meth:`lab_from_head`) and the true markers and surface.

    Parameters
    ----------
    variant : Variant
    lab_rotation, lab_translation : array_like, optional
        The lab frame of the reference head pose as recorded in ``truth/model.json`` (default: the variant's).
    """

    def __init__(self, variant: Variant = DEFAULT, *, lab_rotation=None, lab_translation=None):
        self.variant = variant
        self.lab_rotation = np.asarray(variant.lab_rotation if lab_rotation is None else lab_rotation, dtype=np.float64)
        self.lab_translation = np.asarray(variant.lab_translation if lab_translation is None else lab_translation,
                                          dtype=np.float64)
        self.__name__ = f"{__name__}.reference_for(variant {variant.name!r})"

    def __repr__(self) -> str:
        return f"SpeakerTruth(variant={self.variant.name!r})"

    def true_articulation(self, t) -> np.ndarray:
        """Articulatory controls ``(n, 4)`` (jaw, aperture, rounding, spread) at marker-clock times ``t``."""
        return articulation_at(t)

    def lab_from_head(self, t) -> tuple[np.ndarray, np.ndarray]:
        """``(R (n, 3, 3), t (n, 3))`` with ``p_lab = R p_head + t`` at times ``t``."""
        Rh, th = head_pose_at(t)
        R = self.lab_rotation
        return np.einsum("ij,njk->nik", R, Rh), th @ R.T + self.lab_translation

    def true_surface(self, t: float, *, frame: str = "head", resolution: float = 1.0):
        """The true skin surface at time ``t`` (s) as a :class:`pyvista.PolyData`.

        ``frame`` is ``"head"`` (the head model frame, as the scans before their
        pose) or ``"lab"`` (the marker frame).  ``resolution`` scales the material
        grid (1.0: 0.5 x 0.4 mm).
        """
        if frame not in ("head", "lab"):
            raise ValueError(f"frame must be 'head' or 'lab', not {frame!r}")
        mesh = _surface(Articulation(*articulation_at(t)[0]), resolution=resolution, warp=self.variant.warp)
        if frame == "lab":
            R, tt = self.lab_from_head(t)
            mesh.points = apply(R[0], tt[0], mesh.points)
        return mesh

    def reference_surface(self, t: float, frame: str = "lab", resolution: float = 1.0):
        """The reference-surface protocol (:mod:`facevis.evaluation.reference`): :meth:`true_surface` at ``t``."""
        return self.true_surface(t, frame=frame, resolution=resolution)

    def true_markers(self, t, *, frame: str = "lab", names=None) -> np.ndarray:
        """Noise-free marker positions ``(n, n_markers, 3)`` at times ``t`` (all the variant's markers by default)."""
        markers = self.variant.layout.markers
        names = list(markers) if names is None else list(names)
        s, h, side = marker_points(names, markers=markers)
        arts = articulation_at(t)
        pts = np.stack([deform(s, h, side, Articulation(*a), warp=self.variant.warp) for a in arts])
        if frame == "head":
            return pts
        R, tt = self.lab_from_head(t)
        return np.einsum("nij,nkj->nki", R, pts) + tt[:, None, :]


_DEFAULT_TRUTH = SpeakerTruth(DEFAULT)


def reference_for(session_root):
    """The reference of the digital speaker built into the session folder ``session_root``.

    Reads ``truth/model.json``: a session without a ``variant`` entry is today's speaker, whose
    reference is this module itself; a variant's is a :class:`SpeakerTruth` with the lab frame the
    file records.

    Raises
    ------
    FileFormatError
        Naming ``truth/model.json`` when it is missing, unreadable or names an unknown variant.
    """
    path = Path(session_root) / "truth" / "model.json"
    try:
        model = json.loads(path.read_text())
    except OSError as exc:
        raise FileFormatError(path, f"cannot read the digital speaker's model ({exc.strerror or exc})") from None
    except ValueError as exc:
        raise FileFormatError(path, f"not valid JSON ({exc})") from None
    entry = model.get("variant") if isinstance(model, dict) else None
    if entry is None:
        return sys.modules[__name__]
    name = entry.get("name") if isinstance(entry, dict) else None
    if name not in VARIANTS:
        raise FileFormatError(path, f"variant {name!r} is not a digital-speaker variant (known: {', '.join(VARIANTS)})")
    lab = model.get("lab_from_reference_head", {})
    try:
        R = np.asarray(lab["R"], dtype=np.float64).reshape(3, 3)
        t = np.asarray(lab["t"], dtype=np.float64).reshape(3)
    except (KeyError, TypeError, ValueError):
        raise FileFormatError(path, "lab_from_reference_head must hold R (3 x 3) and t (3)") from None
    return SpeakerTruth(VARIANTS[name], lab_rotation=R, lab_translation=t)


def true_articulation(t) -> np.ndarray:
    """Articulatory controls ``(n, 4)`` (jaw, aperture, rounding, spread) at marker-clock times ``t``."""
    return _DEFAULT_TRUTH.true_articulation(t)


def lab_from_head(t) -> tuple[np.ndarray, np.ndarray]:
    """``(R (n, 3, 3), t (n, 3))`` with ``p_lab = R p_head + t`` at times ``t``."""
    return _DEFAULT_TRUTH.lab_from_head(t)


def true_surface(t: float, *, frame: str = "head", resolution: float = 1.0):
    """The true skin surface at time ``t`` (s) as a :class:`pyvista.PolyData`.

    ``frame`` is ``"head"`` (the head model frame, as the scans before their
    pose) or ``"lab"`` (the marker frame).  ``resolution`` scales the material
    grid (1.0: 0.5 x 0.4 mm).
    """
    return _DEFAULT_TRUTH.true_surface(t, frame=frame, resolution=resolution)


def reference_surface(t: float, frame: str = "lab", resolution: float = 1.0):
    """The reference-surface protocol (:mod:`facevis.evaluation.reference`): :func:`true_surface` at ``t``.

    ``frame`` is ``"lab"`` (the default of the protocol) or ``"head"``;
    ``resolution`` scales the material grid (1.0: 0.5 x 0.4 mm).
    """
    return true_surface(t, frame=frame, resolution=resolution)


def true_markers(t, *, frame: str = "lab", names=None) -> np.ndarray:
    """Noise-free marker positions ``(n, n_markers, 3)`` at times ``t`` (all 23 markers by default)."""
    return _DEFAULT_TRUTH.true_markers(t, frame=frame, names=names)
