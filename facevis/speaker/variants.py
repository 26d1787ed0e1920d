"""The family of digital speakers: ``facevis sample build --variant NAME`` (docs: digital_speaker, Variants).

Every variant changes one property of today's digital speaker (the
``default``) and keeps everything else, so that a tool that works on the
default only because of that property fails on the variant:

``real-proportions``
    a face with the proportions measured on a real head (:mod:`.warp`); the
    generic mesh stays today's.
``lab-y-up``
    a lab frame with y up and the face looking along lab -x, another origin.
``lab-rotated``
    a lab rotated by Euler xyz (-110, 30, 40) degrees (every head axis 35 degrees or
    more off every lab axis) plus a shift; the manifest
    gives no ``up`` / ``front``.
``markers24``
    another lab's marker set: 24 face markers (cheek markers that move with the
    jaw among them) and 4 head markers, other names.
``no-video``
    no video and no camera.
``shared-frame``
    all 8 scans in one scanner frame exactly (the same scan pose for every posture).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from .layout import DEFAULT_LAYOUT, LAYOUT_24, MarkerLayout
from .model import LAB_ROTATION, LAB_TRANSLATION
from .warp import MaterialWarp, real_proportions_warp

__all__ = ["DEFAULT", "VARIANTS", "Variant", "get_variant"]


@dataclass(frozen=True)
class Variant:
    """One digital speaker of the family.

    Attributes
    ----------
    name : str
        ``--variant`` name (kebab-case).
    summary : str
        One line for ``--help``.
    warp : MaterialWarp or None
        Where the neutral material points are placed (None: today's proportions).
    lab_rotation, lab_translation : ndarray
        ``p_lab = R p_head + t`` for the reference head pose.
    lab_axes_in_manifest : bool
        Whether ``session.toml`` states the lab's ``up`` and ``front``.
    layout : MarkerLayout
        The marker set.
    video : bool
        Whether the session has a video and its camera.
    shared_frame : bool
        Whether all scans share one scan pose (one scanner frame).
    """

    name: str
    summary: str
    warp: MaterialWarp | None = None
    lab_rotation: np.ndarray = field(default_factory=lambda: LAB_ROTATION)
    lab_translation: np.ndarray = field(default_factory=lambda: LAB_TRANSLATION)
    lab_axes_in_manifest: bool = True
    layout: MarkerLayout = DEFAULT_LAYOUT
    video: bool = True
    shared_frame: bool = False

    @property
    def is_default(self) -> bool:
        """True for today's digital speaker."""
        return self.name == "default"

    def params(self) -> dict:
        """The variant and its parameters, as recorded in ``truth/model.json``."""
        return {"name": self.name, "summary": self.summary,
                "warp": None if self.warp is None else self.warp.params(),
                "lab_rotation": np.asarray(self.lab_rotation).tolist(),
                "lab_translation": np.asarray(self.lab_translation).tolist(),
                "lab_axes_in_manifest": self.lab_axes_in_manifest, "marker_layout": self.layout.name,
                "face_markers": list(self.layout.face), "head_markers": list(self.layout.head),
                "video": self.video, "shared_frame": self.shared_frame}


def _y_up():
    # head +y (up) -> lab +y; head +z (front) -> lab -x; head +x -> lab +z (right-handed)
    return np.array([[0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]])


#: Euler angles (xyz, degrees) of the rotated lab.
ROTATED_LAB_EULER_XYZ_DEG = (-110.0, 30.0, 40.0)

DEFAULT = Variant("default", "today's digital speaker (the shipped sample_data/digital_speaker)")

VARIANTS: dict[str, Variant] = {v.name: v for v in (
    DEFAULT,
    Variant("real-proportions", "real proportions (eyes +-60/26 mm, mouth +-30, jaw +-96, eye-mouth 68 mm)",
            warp=real_proportions_warp()),
    Variant("lab-y-up", "lab frame with y up, the face along lab -x, another origin (manifest up/front say so)",
            lab_rotation=_y_up(), lab_translation=np.array([-350.0, 1650.0, 220.0])),
    Variant("lab-rotated", "lab rotated by Euler xyz (-110, 30, 40) deg plus a shift; no up/front in the manifest",
            lab_rotation=Rotation.from_euler("xyz", ROTATED_LAB_EULER_XYZ_DEG, degrees=True).as_matrix(),
            lab_translation=np.array([812.5, -233.0, 1404.0]), lab_axes_in_manifest=False),
    Variant("markers24", "24 face markers and 4 head markers with other names (cheek markers move with the jaw)",
            layout=LAYOUT_24),
    Variant("no-video", "no video and no camera", video=False),
    Variant("shared-frame", "all 8 scans in one scanner frame exactly (one scan pose)", shared_frame=True),
)}


def get_variant(name: str) -> Variant:
    """The variant called ``name``; ``ValueError`` naming the known ones otherwise."""
    try:
        return VARIANTS[name]
    except KeyError:
        raise ValueError(f"unknown digital-speaker variant {name!r} (known: {', '.join(VARIANTS)})") from None
