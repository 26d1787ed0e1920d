"""Where things are on the digital speaker's face: markers and feature contours, in material coordinates.

Marker names (18 face markers, as in the paper: lips, cheeks, jaw; and 5 head
markers).  ``R``/``L`` are the speaker's right and left (the viewer's left
and right in a frontal view; speaker's right is material ``s > 0``, head
frame ``x < 0``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .head import EYE, MOUTH_HALF_WIDTH, brow_height, slit_height, vermilion_borders

__all__ = ["CONTOURS", "DEFAULT_LAYOUT", "FACE_MARKERS", "HEAD_MARKERS", "LAYOUT_24", "LIP_MARKERS", "MARKERS",
           "MOUTH_CORNERS", "MarkerLayout", "contour_points", "marker_points"]


def _lr(name, s, h):
    return {f"{name}R": (s, h), f"{name}L": (-s, h)}


#: Face markers: material (s, h) in mm.
FACE_MARKERS: dict[str, tuple[float, float]] = {
    "ULC": (0.0, -29.3),   # upper lip, centre (mid-vermilion)
    **_lr("UL", 12.5, -28.9),
    "LLC": (0.0, -36.6),   # lower lip, centre
    **_lr("LL", 12.5, -35.6),
    **_lr("LC", 30.5, -30.0),  # mouth corners (on the skin just outside the commissure)
    **_lr("CU", 44.0, 8.0),    # upper cheek
    **_lr("CM", 38.0, -14.0),  # mid cheek
    **_lr("CL", 40.0, -38.0),  # lower cheek
    **_lr("JW", 46.0, -58.0),  # jaw line
    "MNT": (0.0, -48.0),   # mentolabial sulcus
    "CHN": (0.0, -63.0),   # chin
}
#: Head markers, on rigid parts of the head (forehead and temples).
HEAD_MARKERS: dict[str, tuple[float, float]] = {
    "HFC": (0.0, 60.0),
    **_lr("HF", 32.0, 56.0),
    **_lr("HT", 66.0, 28.0),
}
MARKERS = {**FACE_MARKERS, **HEAD_MARKERS}
#: The upper and lower lip midline markers (the session's ``[markers] lips``).
LIP_MARKERS = ("ULC", "LLC")


def _eye(sign):
    t = np.linspace(0, 2 * np.pi, 12, endpoint=False)
    s = EYE["s"] + EYE["half_width"] * np.cos(t)
    h = EYE["h"] + 0.04 * (s - EYE["s"]) + EYE["half_height"] * np.sin(t)
    return np.stack([sign * s, h], axis=1)


def _brow(sign):
    a = np.linspace(18.0, 45.0, 5)
    return np.stack([sign * a, brow_height(a)], axis=1)


def _lips_outer():
    """The vermilion border, from the speaker's right corner over the upper lip and back under the lower."""
    s_up = np.linspace(MOUTH_HALF_WIDTH, -MOUTH_HALF_WIDTH, 9)
    h_up = vermilion_borders(s_up)[0]
    h_up[[0, -1]] = slit_height(s_up[[0, -1]])  # the corners are where the lips meet
    s_lo = s_up[::-1][1:-1]
    h_lo = vermilion_borders(s_lo)[1]
    return np.concatenate([np.stack([s_up, h_up], 1), np.stack([s_lo, h_lo], 1)])


def _inner(n_interior=5):
    s = np.linspace(MOUTH_HALF_WIDTH, -MOUTH_HALF_WIDTH, n_interior + 2)[1:-1]
    return np.stack([s, slit_height(s)], axis=1)


def _jaw():
    """The lower edge of the face seen from the front: chin bottom to the jaw angles."""
    s = np.linspace(68.0, -68.0, 11)
    a = np.abs(s)
    h = np.where(a < 25.0, -74.0 + 6.0 * (a / 25.0) ** 2, -68.0 + 0.55 * (a - 25.0) + 0.004 * (a - 25.0) ** 2)
    return np.stack([s, h], axis=1)


def _nasolabial(sign):
    t = np.linspace(0.15, 0.9, 4)
    return np.stack([sign * (18.0 + 11.0 * t), -6.0 - 28.0 * t], axis=1)


#: Feature contours: name -> (points (k, 2) material (s, h), closed?).  The
#: corners of the mouth are the first point of ``lips_outer`` (speaker's
#: right corner) and its point 8 (left corner); the inner-lip chains run
#: between them, exclusive.
CONTOURS: dict[str, tuple[np.ndarray, bool]] = {
    "eye_right": (_eye(+1), True),
    "eye_left": (_eye(-1), True),
    "brow_right": (_brow(+1), False),
    "brow_left": (_brow(-1), False),
    "nose_bridge": (np.array([[0.0, 28.0], [0.0, 16.0], [0.0, 6.0], [0.0, -2.0]]), False),
    "nose_base": (np.array([[15.5, -8.0], [11.0, -12.0], [5.0, -14.0], [0.0, -14.5],
                            [-5.0, -14.0], [-11.0, -12.0], [-15.5, -8.0]]), False),
    "lips_outer": (_lips_outer(), True),
    "lips_inner_upper": (_inner(), False),
    "lips_inner_lower": (_inner(), False),
    "cheek_right": (_nasolabial(+1), False),
    "cheek_left": (_nasolabial(-1), False),
    "jaw": (_jaw(), False),
    "hairline": (np.stack([np.linspace(45, -45, 7), 86.0 - 0.002 * np.linspace(45, -45, 7) ** 2], 1), False),
}

#: Indices in ``lips_outer`` of the speaker's right and left mouth corners; the inner-lip chains
#: (in the generic contours and in the marks) run from the first to the second.
MOUTH_CORNERS = (0, 8)

#: Contour points that lie on the upper (+1) or lower (-1) lip side of the slit.
CONTOUR_SIDES = {"lips_inner_upper": 1, "lips_inner_lower": -1}


def contour_points():
    """All contour points: ``(names, index_in_contour, s, h, side)`` as flat arrays.

    The inner-lip chains lie on the slit itself, so their side is their lip's; every other point
    is on the side of the slit its height puts it (:func:`~facevis.speaker.articulation.side_of`).
    """
    from .articulation import side_of

    names, idx, s, h = [], [], [], []
    for name, (pts, _closed) in CONTOURS.items():
        for k, (ps, ph) in enumerate(pts):
            names.append(name)
            idx.append(k)
            s.append(ps)
            h.append(ph)
    s, h = np.array(s), np.array(h)
    side = side_of(s, h)
    for name, lip in CONTOUR_SIDES.items():
        side[np.array(names) == name] = lip
    return names, np.array(idx), s, h, side


def marker_points(names=None, markers=None):
    """Material coordinates ``(s, h, side)`` of markers (all, in :data:`MARKERS` order, by default).

    ``markers`` is the name -> ``(s, h)`` table to look the names up in (default :data:`MARKERS`).
    """
    from .articulation import side_of

    markers = MARKERS if markers is None else markers
    names = list(markers) if names is None else list(names)
    sh = np.array([markers[n] for n in names], dtype=np.float64)
    return sh[:, 0], sh[:, 1], side_of(sh[:, 0], sh[:, 1])


@dataclass(frozen=True)
class MarkerLayout:
    """A marker set of the digital speaker: where the markers sit and what the session says about them.

    Attributes
    ----------
    name : str
    face, head : dict
        Marker name -> material ``(s, h)`` (mm), face and head markers.
    lips : tuple of str
        The upper and lower lip midline markers (``[markers] lips``).
    registration_exclude : tuple of str
        Markers left out of the registration of the basis scans: those that move with the jaw and the lips.
    dropouts : tuple
        ``(marker, first frame, number of frames)`` gaps of the recording.
    """

    name: str
    face: dict
    head: dict
    lips: tuple
    registration_exclude: tuple
    dropouts: tuple

    @property
    def markers(self) -> dict:
        """Face then head markers, name -> ``(s, h)``."""
        return {**self.face, **self.head}


#: Today's 18 face and 5 head markers.
DEFAULT_LAYOUT = MarkerLayout(
    name="default", face=FACE_MARKERS, head=HEAD_MARKERS, lips=LIP_MARKERS,
    registration_exclude=("ULC", "ULR", "ULL", "LLC", "LLR", "LLL", "LCR", "LCL", "CLR", "CLL", "JWR", "JWL", "MNT",
                          "CHN"),
    dropouts=(("LCL", 130, 12), ("CLR", 200, 6), ("LLC", 251, 3), ("HTL", 40, 7), ("ULR", 270, 2)))


def _rl(name, s, h):
    return {f"R_{name}": (s, h), f"L_{name}": (-s, h)}


#: Another lab's scheme: 24 face markers (lips, mouth corners, nasolabial folds, cheeks,
#: cheekbones, brows, lower cheeks and jaw that move with the jaw, chin) and 4 head markers.
LAYOUT_24 = MarkerLayout(
    name="markers24",
    face={
        "UPLIP": (0.0, -29.3), **_rl("UPLIP", 10.0, -28.8),
        "LOLIP": (0.0, -36.6), **_rl("LOLIP", 10.0, -35.9),
        **_rl("MCOR", 30.0, -30.6),       # mouth corners
        **_rl("NLF", 26.0, -16.0),        # nasolabial folds
        **_rl("CHEEK", 42.0, -2.0),
        **_rl("ZYGO", 50.0, 14.0),        # cheekbones
        **_rl("BROW", 30.0, 45.0),
        **_rl("LCHEEK", 36.0, -46.0),     # lower cheeks: they move with the jaw
        **_rl("JAW", 55.0, -52.0),
        **_rl("CHINS", 18.0, -58.0),      # chin sides
        "MENTO": (0.0, -48.0),
        "CHIN": (0.0, -63.0),
    },
    head={**_rl("FHEAD", 30.0, 60.0), **_rl("TEMP", 66.0, 30.0)},
    lips=("UPLIP", "LOLIP"),
    registration_exclude=("UPLIP", "R_UPLIP", "L_UPLIP", "LOLIP", "R_LOLIP", "L_LOLIP", "R_MCOR", "L_MCOR",
                          "R_NLF", "L_NLF", "R_LCHEEK", "L_LCHEEK", "R_JAW", "L_JAW", "R_CHINS", "L_CHINS", "MENTO",
                          "CHIN"),
    dropouts=(("L_MCOR", 130, 12), ("R_LCHEEK", 200, 6), ("LOLIP", 251, 3), ("L_TEMP", 40, 7),
              ("R_UPLIP", 270, 2)))
