"""Automatic feature marks: a face-landmark model marks a scan's contours and markers (docs: marking).

For each scan:

The picture and the landmarks on the surface (steps 1 and 2) are
:mod:`facevis.render.landmarks`; the session's stage is
:mod:`facevis.pipeline.automarks`.

1. **A frontal picture.**  The textured scan is rendered off screen through a
   pinhole camera in front of the face (the scan frame's +z, up +y), framing
   the front half of the head: the picture the model was trained on, not the
   cylindrical unwrap (on which it misses the face or stretches its sides).
2. **Landmarks on the surface.**  The 468 landmarks of
   :class:`facevis.landmarks.model.FaceLandmarker` are cast back along their
   camera rays onto the scan mesh, which gives each its (theta, height).
3. **Contours.**  Every contour of the generic mesh is drawn from the
   landmark chains of the same feature (:data:`CHAINS`), resampled to the
   generic contour's number of points at the generic contour's arc-length
   spacing, its ends and corners where the generic contour has them:

   * closed contours (eyes, outer lips) split at their two corners (the
     nodes of least and greatest theta) into an upper and a lower arc;
   * open contours run the way the generic contour runs; where the model's
     chain is longer than the feature (nose, jaw, hairline) it is cut where
     a warp of the generic plane fitted to the already placed features puts
     the generic contour's ends;
   * the inner lip chains share the outer contour's corners, as in the
     generic mesh;
   * contours the model has no chain for (the nasolabial folds) are the
     generic contour carried by that warp.
4. **Refinement** on the texture (:mod:`facevis.fit.autorefine`): contour
   points slide across their contour to the texture's edge where the feature
   has one (eyes, lips, brows, hairline), and markers snap to the dot they
   are glued as when the texture shows one.
5. **Markers** are placed where the generic layout puts them, by the same
   feature morph that fitting uses, then snapped.

Every point gets a confidence (:mod:`facevis.fit.marks`): what the model and
the refinement can vouch for; points below 0.5 are drawn hollow by the mark
editor and listed by the fit report.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np

from facevis.errors import InputError
from facevis.fit.autorefine import arc_fractions, at_fractions, contour_anchors, share_corners
from facevis.fit.marks import Marks
from facevis.fit.sampler import ARC_RADIUS

__all__ = ["CHAINS", "AutoMarks", "auto_mark_scan", "map_landmarks", "marks_errors", "place_markers"]

log = logging.getLogger(__name__)

# MediaPipe face-mesh landmark chains, on the speaker's right first ("right" is the speaker's own).
_EYE_R_UP = (33, 246, 161, 160, 159, 158, 157, 173, 133)
_EYE_R_LO = (33, 7, 163, 144, 145, 153, 154, 155, 133)
_EYE_L_UP = (263, 466, 388, 387, 386, 385, 384, 398, 362)
_EYE_L_LO = (263, 249, 390, 373, 374, 380, 381, 382, 362)
_LIP_OUT_UP = (61, 185, 40, 39, 37, 0, 267, 269, 270, 409, 291)
_LIP_OUT_LO = (61, 146, 91, 181, 84, 17, 314, 405, 321, 375, 291)
_LIP_IN_UP = (61, 191, 80, 81, 82, 13, 312, 311, 310, 415, 291)
_LIP_IN_LO = (61, 95, 88, 178, 87, 14, 317, 402, 318, 324, 291)
_BROW_R = ((70, 46), (63, 53), (105, 52), (66, 65), (107, 55))      # (upper, lower) pairs, outer to inner
_BROW_L = ((300, 276), (293, 283), (334, 282), (296, 295), (336, 285))
_NOSE_BRIDGE = (168, 6, 197, 195, 5, 4, 1, 19, 94, 2)
_NOSE_BASE = (129, 64, 98, 97, 2, 326, 327, 294, 358)
_OVAL = (10, 338, 297, 332, 284, 251, 389, 356, 454, 323, 361, 288, 397, 365, 379, 378, 400, 377, 152, 148, 176,
         149, 150, 136, 172, 58, 132, 93, 234, 127, 162, 21, 54, 103, 67, 109)


def _oval_arc(start: int, end: int, through: int) -> tuple[int, ...]:
    """The face oval's landmarks from ``start`` to ``end`` along the way that passes ``through``."""
    n = len(_OVAL)
    i, j = _OVAL.index(start), _OVAL.index(end)
    fwd = [_OVAL[(i + k) % n] for k in range((j - i) % n + 1)]
    return tuple(fwd) if through in fwd else tuple(reversed([_OVAL[(j + k) % n] for k in range((i - j) % n + 1)]))


_JAW = _oval_arc(234, 454, through=152)
_HAIRLINE = _oval_arc(234, 454, through=10)

#: How each generic contour is drawn from the model's landmarks.  ``kind``: ``"closed"`` (upper and lower
#: chains between two corners), ``"open"`` (one chain, end to end), ``"cut"`` (one chain, cut at the generic
#: contour's ends), ``"inner"`` (a lip chain between the outer lip's corners), ``"carried"`` (no chain: the
#: generic contour carried by the warp of the other features).  ``confidence`` is what the model vouches for
#: before refinement (what was measured against the digital speaker's truth and Fran's hand marks).
CHAINS: dict[str, dict] = {
    "eye_right": {"kind": "closed", "upper": _EYE_R_UP, "lower": _EYE_R_LO, "confidence": 0.7},
    "eye_left": {"kind": "closed", "upper": _EYE_L_UP, "lower": _EYE_L_LO, "confidence": 0.7},
    "lips_outer": {"kind": "closed", "upper": _LIP_OUT_UP, "lower": _LIP_OUT_LO, "confidence": 0.7},
    "lips_inner_upper": {"kind": "inner", "chain": _LIP_IN_UP, "confidence": 0.6},
    "lips_inner_lower": {"kind": "inner", "chain": _LIP_IN_LO, "confidence": 0.6},
    "brow_right": {"kind": "open", "pairs": _BROW_R, "confidence": 0.6},
    "brow_left": {"kind": "open", "pairs": _BROW_L, "confidence": 0.6},
    "nose_bridge": {"kind": "cut", "chain": _NOSE_BRIDGE, "confidence": 0.6},
    "nose_base": {"kind": "cut", "chain": _NOSE_BASE, "confidence": 0.6},
    "jaw": {"kind": "cut", "chain": _JAW, "confidence": 0.4},
    "hairline": {"kind": "cut", "chain": _HAIRLINE, "confidence": 0.3},
}

#: Confidence of a point whose landmark ray missed the scan (it fell on a void), or of a carried contour.
WEAK = 0.2


# --- mapping landmark chains to the generic contours ---------------------------------------------------

def _mm(th_h) -> np.ndarray:
    """(theta, height) -> the plane in mm (theta as arc length at :data:`ARC_RADIUS`)."""
    return np.asarray(th_h, dtype=np.float64) * np.array([ARC_RADIUS, 1.0])


def _th_h(mm) -> np.ndarray:
    return np.asarray(mm, dtype=np.float64) / np.array([ARC_RADIUS, 1.0])


def _project_on_chain(chain, p) -> float:
    """The arc-length fraction of the point of polyline ``chain`` nearest ``p``."""
    a, b = chain[:-1], chain[1:]
    d = b - a
    t = np.clip(np.einsum("ij,ij->i", p - a, d) / np.maximum(np.einsum("ij,ij->i", d, d), 1e-12), 0, 1)
    q = a + t[:, None] * d
    k = int(np.argmin(np.linalg.norm(q - p, axis=1)))
    seg = np.linalg.norm(d, axis=1)
    total = seg.sum()
    return float((seg[:k].sum() + t[k] * seg[k]) / total) if total > 0 else 0.0


def _sub_chain(chain, f0: float, f1: float, n: int = 64) -> np.ndarray:
    return at_fractions(chain, np.linspace(f0, f1, n))


@dataclass
class _Mapping:
    """Landmark positions in mm, which ones are usable, and the contours placed so far."""

    lm: np.ndarray            # (468, 2) mm, NaN where missed
    generic: dict             # name -> (k, 2) generic node positions, mm
    placed: dict = field(default_factory=dict)
    confidence: dict = field(default_factory=dict)

    def chain(self, idx) -> tuple[np.ndarray, np.ndarray]:
        """The landmarks ``idx`` (drop the missed ones) and a per-landmark hit mask."""
        pts = self.lm[list(idx)]
        ok = np.isfinite(pts).all(axis=1)
        return pts, ok

    def warp(self):
        """Generic mm -> scan mm, by a smoothed thin-plate spline through every contour placed so far."""
        from facevis.fit.morph import tps_warp

        src = np.concatenate([self.generic[k] for k in self.placed])
        dst = np.concatenate([self.placed[k] for k in self.placed])
        return lambda x: tps_warp(np.asarray(x, float).reshape(-1, 2), src, dst, smoothing=float(len(src)))


def _filled(pts, ok):
    """A chain with its missed points dropped (at least the two ends are needed)."""
    if ok.sum() < 2:
        raise InputError("too few landmarks of a feature fell on the scan surface")
    return pts[ok]


def _closed_contour(m: _Mapping, name: str, spec: dict) -> tuple[np.ndarray, np.ndarray]:
    g = m.generic[name]
    i_lo, i_hi = int(np.argmin(g[:, 0])), int(np.argmax(g[:, 0]))   # corners: least and greatest theta
    n = len(g)
    out = np.empty_like(g)
    conf = np.full(n, float(spec["confidence"]))
    up, ok_up = m.chain(spec["upper"])
    lo, ok_lo = m.chain(spec["lower"])
    up, lo = _filled(up, ok_up), _filled(lo, ok_lo)
    if up[0, 0] > up[-1, 0]:     # make both chains run toward greater theta
        up, lo = up[::-1], lo[::-1]
    for a, b in ((i_lo, i_hi), (i_hi, i_lo)):
        arc = [(a + k) % n for k in range((b - a) % n + 1)]
        ga = g[arc]
        upper = ga[1:-1, 1].mean() > (g[a, 1] + g[b, 1]) / 2 if len(arc) > 2 else True
        chain = up if upper else lo
        fr = arc_fractions(ga)
        if ga[0, 0] > ga[-1, 0]:
            fr = 1.0 - fr
        out[arc] = at_fractions(chain, fr)
    for chain_ok in (ok_up, ok_lo):
        if not chain_ok.all():
            conf[:] = np.minimum(conf, 0.5)
    return out, conf


def _open_contour(m: _Mapping, name: str, pts: np.ndarray, conf_value: float, *, cut: bool) -> tuple:
    g = m.generic[name]
    warp = m.warp() if m.placed else None
    if warp is not None:
        ends = warp(g[[0, -1]])
        if np.linalg.norm(pts[0] - ends[0]) + np.linalg.norm(pts[-1] - ends[1]) > \
                np.linalg.norm(pts[-1] - ends[0]) + np.linalg.norm(pts[0] - ends[1]):
            pts = pts[::-1]
    elif (g[-1, 0] - g[0, 0]) * (pts[-1, 0] - pts[0, 0]) < 0:
        pts = pts[::-1]
    if cut:
        if warp is None:
            raise InputError(f"contour {name!r} is cut by the warp of other features, and none is placed yet")
        f0, f1 = _project_on_chain(pts, ends[0]), _project_on_chain(pts, ends[1])
        if f1 - f0 < 0.05:
            raise InputError(f"contour {name!r}: the generic contour's ends fall on one point of the model's chain")
        pts = _sub_chain(pts, f0, f1)
    out = at_fractions(pts, arc_fractions(g))
    return out, np.full(len(g), float(conf_value))


def map_landmarks(theta_height, generic) -> tuple[dict, dict]:
    """The generic mesh's contours drawn from landmarks: (theta, height) points and confidences per contour.

    Parameters
    ----------
    theta_height : ndarray (468, 2)
        Landmarks on the scan (NaN where missed).
    generic : facevis.fit.generic.GenericMesh

    Returns
    -------
    contours, confidence : dict of str to ndarray
        In the generic contours' order, every contour of the generic mesh.

    Raises
    ------
    InputError
        A generic contour this mapping has no rule for (:data:`CHAINS`), or a
        feature whose landmarks all missed the scan.
    """
    gpts = np.asarray(generic.mesh.points, dtype=np.float64)[:, :2]
    gc = generic.contours
    unknown = [k for k in gc.contours if k not in CHAINS and not k.startswith("cheek")]
    m = _Mapping(lm=_mm(theta_height), generic={k: _mm(gpts[list(nodes)]) for k, (nodes, _) in gc.contours.items()})
    if unknown:
        log.info("contours without a landmark rule, carried by the warp of the others: %s", unknown)
    order = [k for k in ("eye_right", "eye_left", "lips_outer", "brow_right", "brow_left") if k in gc.contours]
    for name in order:
        spec = CHAINS[name]
        if spec["kind"] == "closed":
            pts, conf = _closed_contour(m, name, spec)
        else:
            pairs = np.array(spec["pairs"])
            a, ok_a = m.chain(pairs[:, 0])
            b, ok_b = m.chain(pairs[:, 1])
            ok = ok_a & ok_b
            pts, conf = _open_contour(m, name, _filled((a + b) / 2, ok), spec["confidence"], cut=False)
        m.placed[name], m.confidence[name] = pts, conf
    outer = list(gc.contours["lips_outer"][0]) if "lips_outer" in m.placed else []
    for name in ("lips_inner_upper", "lips_inner_lower"):
        if name not in gc.contours:
            continue
        spec = CHAINS[name]
        chain, ok = m.chain(spec["chain"])
        chain = _filled(chain, ok)
        nodes = list(gc.contours[name][0])
        g = m.generic[name]
        if (g[-1, 0] - g[0, 0]) * (chain[-1, 0] - chain[0, 0]) < 0:
            chain = chain[::-1]
        if nodes[0] in outer and nodes[-1] in outer:    # the corners the inner chains share with the outer lips
            ends = m.placed["lips_outer"][[outer.index(nodes[0]), outer.index(nodes[-1])]]
            chain = np.concatenate([ends[:1], chain[1:-1], ends[1:]])
        pts = at_fractions(chain, arc_fractions(g))
        m.placed[name], m.confidence[name] = pts, np.full(len(g), float(spec["confidence"]))
    for name in ("nose_bridge", "nose_base", "jaw", "hairline"):
        if name not in gc.contours:
            continue
        spec = CHAINS[name]
        chain, ok = m.chain(spec["chain"])
        pts, conf = _open_contour(m, name, _filled(chain, ok), spec["confidence"], cut=True)
        m.placed[name], m.confidence[name] = pts, conf
    rest = [k for k in gc.contours if k not in m.placed]
    if rest:
        warp = m.warp()
        for name in rest:
            m.placed[name] = warp(m.generic[name])
            m.confidence[name] = np.full(len(m.generic[name]), WEAK)
    contours = {k: _th_h(m.placed[k]) for k in gc.contours}
    confidence = {k: m.confidence[k] for k in gc.contours}
    return contours, confidence


@dataclass(frozen=True)
class AutoMarks:
    """Automatic marks of one scan and what made them."""

    marks: Marks
    landmarks: object         # the model's landmarks on the scan (facevis.render.landmarks.ScanLandmarks)
    raw_contours: dict        # the contours before refinement, (theta, height)


#: A marker within this distance (mm, generic plane) of a contour is placed in that contour's frame.
NEAR_CONTOUR_MM = 6.0


def place_markers(generic, contours: dict) -> dict:
    """The generic layout's markers carried onto the scan, from the contours.

    A marker near a contour (within :data:`NEAR_CONTOUR_MM` in the generic
    plane) sits at some fraction along its nearest contour segment and some
    millimetres across it; on the scan it goes to the same fraction along the
    same segment and as far across it, so that a lip marker moves with its
    lip when the mouth opens (a warp of the whole plane folds between the
    lips).  A marker away from the contours is carried by a smooth
    thin-plate warp through all of them, which scales with the face.
    """
    from facevis.fit.morph import tps_warp

    gpts = np.asarray(generic.mesh.points, dtype=np.float64)[:, :2]
    gc = generic.contours
    segs_g, segs_s = [], []
    for name, (nodes, closed) in gc.contours.items():
        g = _mm(gpts[list(nodes)])
        c = _mm(contours[name])
        idx = list(range(len(nodes)))
        pairs = list(zip(idx[:-1], idx[1:])) + ([(idx[-1], idx[0])] if closed else [])
        for i, j in pairs:
            if np.linalg.norm(g[j] - g[i]) > 1e-9:
                segs_g.append((g[i], g[j]))
                segs_s.append((c[i], c[j]))
    A = np.array([a for a, _ in segs_g])
    B = np.array([b for _, b in segs_g])
    As = np.array([a for a, _ in segs_s])
    Bs = np.array([b for _, b in segs_s])
    out = {}
    names = [k for k in gc.markers if k not in gc.dropped]
    src, dst = contour_anchors(generic, contours)
    far = tps_warp(_mm(gpts[[gc.markers[k] for k in names]]), src, dst, smoothing=float(len(src)) * 0.1)
    for n_i, name in enumerate(names):
        p = _mm(gpts[gc.markers[name]])
        d = B - A
        t = np.clip(np.einsum("ij,ij->i", p - A, d) / np.einsum("ij,ij->i", d, d), 0.0, 1.0)
        q = A + t[:, None] * d
        k = int(np.argmin(np.linalg.norm(q - p, axis=1)))
        if np.linalg.norm(q[k] - p) > NEAR_CONTOUR_MM:
            out[name] = _th_h(far[n_i])
            continue
        u = d[k] / np.linalg.norm(d[k])
        across = float(u[0] * (p - q[k])[1] - u[1] * (p - q[k])[0])
        along = float((p - q[k]) @ u)              # beyond the segment's end (t clipped)
        ds = Bs[k] - As[k]
        us = ds / max(np.linalg.norm(ds), 1e-12)
        ns = np.array([-us[1], us[0]])
        at = As[k] + t[k] * ds + along * us + across * ns
        out[name] = _th_h(at)
    return out


def auto_mark_scan(scan, generic, found, *, markers=None, refine: bool = True) -> AutoMarks:
    """Automatic marks of one scan from its landmarks (see the module docstring).

    Parameters
    ----------
    scan : facevis.io.scan.CylindricalScan
        With its texture.
    generic : facevis.fit.generic.GenericMesh
    found : facevis.render.landmarks.ScanLandmarks
        The model's landmarks on the scan (``theta_height`` (468, 2), NaN
        where missed, and ``score``).
    markers : sequence of str, optional
        The markers to place (default: every marker of the generic layout;
        a session places its face markers, none when it has no recording).
    refine : bool
        Refine on the texture (:mod:`facevis.fit.autorefine`).
    """
    from facevis.landmarks.model import MODEL_NAME

    contours, conf = map_landmarks(found.theta_height, generic)
    raw = {k: v.copy() for k, v in contours.items()}
    keep = None if markers is None else set(markers)
    if refine:
        from facevis.fit.autorefine import refine_marks

        contours, conf, placed, marker_conf = refine_marks(
            scan, generic, contours, conf, place=lambda c: place_markers(generic, c), markers=keep,
            landmarks=found.theta_height)
    else:
        placed = {k: v for k, v in place_markers(generic, contours).items() if keep is None or k in keep}
        marker_conf = {k: WEAK for k in placed}
    marks = Marks(contours=contours, markers=placed, scan=scan.name, contour_confidence=conf,
                  marker_confidence=marker_conf, marked_by=MODEL_NAME)
    if refine:
        marks = _unfolded(marks, generic, raw)
    return AutoMarks(marks=marks, landmarks=found, raw_contours=raw)


def _fold_of(marks: Marks, generic):
    """The features around the fold the marks make of the generic mesh (the fit's morph), or None."""
    from facevis.fit.filters import FeatureMorphFilter
    from facevis.fit.morph import FoldError

    morph = FeatureMorphFilter()
    morph.SetInputDataObject(0, generic.mesh)
    morph.SetContours(generic.contours)
    morph.SetMarks(marks)
    try:
        morph.update()
    except FoldError as exc:
        labels = exc.conflict.labels.values() if exc.conflict is not None else ()
        return sorted({v.split(" ", 1)[1] for v in labels if v.startswith("contour ")}) or ["*"]
    return None


def _with_contours(marks: Marks, contours: dict, lowered: dict) -> Marks:
    """``marks`` with some contours replaced and their confidences set to ``lowered``."""
    new = {k: np.asarray(contours.get(k, v), float) for k, v in marks.contours.items()}
    conf = {k: (np.full(len(v), lowered[k]) if k in lowered else marks.contour_confidence[k])
            for k, v in new.items()}
    return Marks(contours=new, markers=marks.markers, scan=marks.scan, contour_confidence=conf,
                 marker_confidence=marks.marker_confidence, marked_by=marks.marked_by)


def _with_shared_corners(contours: dict, generic) -> dict:
    """The inner lip chains' ends put on the outer lips' corners (a new dict)."""
    out = {k: np.array(v, dtype=np.float64, copy=True) for k, v in contours.items()}
    share_corners(out, generic)
    return out


def _unfolded(marks: Marks, generic, raw: dict) -> Marks:
    """Marks that fold the generic mesh made fold-free where the refinement caused it.

    The contours around a fold go back to the model's (unrefined) contours;
    if that still folds, they are carried by the warp of the other contours;
    what still folds is left for a person, at low confidence (the fit then
    says where, with its picture).
    """
    named = _fold_of(marks, generic)
    if named is None:
        return marks
    log.info("scan %s: the refined marks fold the generic mesh around %s; trying the model's", marks.scan, named)
    names = list(marks.contours) if named == ["*"] else named
    trial = _with_contours(marks, _with_shared_corners({**marks.contours, **{k: raw[k] for k in names}}, generic),
                           {k: 0.45 for k in names})
    again = _fold_of(trial, generic)
    if again is None:
        return trial
    if again == ["*"]:
        again = list(marks.contours)
    from facevis.fit.morph import tps_warp

    gpts = np.asarray(generic.mesh.points, dtype=np.float64)[:, :2]
    gc = generic.contours.contours
    keep = [k for k in marks.contours if k not in names and k not in again]
    if len(keep) >= 3:
        nodes, first = np.unique(np.concatenate([list(gc[k][0]) for k in keep]), return_index=True)
        src = _mm(gpts[nodes])
        dst = _mm(np.concatenate([marks.contours[k] for k in keep])[first])
        carried = {k: _th_h(tps_warp(_mm(gpts[list(gc[k][0])]), src, dst)) for k in set(names) | set(again)}
        trial2 = _with_contours(marks, _with_shared_corners({**marks.contours, **carried}, generic),
                                {k: 0.3 for k in carried})
        if _fold_of(trial2, generic) is None:
            return trial2
    return _with_contours(marks, {}, {k: 0.2 for k in set(names) | set(again)})


def marks_errors(scan, marks: Marks, reference: dict) -> dict:
    """Median distance (mm, on the surface) per contour and over the markers between ``marks`` and ``reference``.

    ``reference`` is ``{"contours": {name: (n, 2)}, "markers": {name: (2,)}}``
    in (theta, height); a theta difference counts as arc length at the scan's
    radius there.  Contours or markers that either lacks are left out.
    """
    from facevis.fit.autorefine import TexturePlane

    plane = TexturePlane(scan)
    mm = np.array([ARC_RADIUS, 1.0])

    def dist(a, b):
        a, b = np.asarray(a, float).reshape(-1, 2), np.asarray(b, float).reshape(-1, 2)
        r = plane.radius_at(b * mm)
        r = np.where(np.isfinite(r), r, np.nanmedian(r) if np.isfinite(r).any() else ARC_RADIUS)
        return np.hypot((a[:, 0] - b[:, 0]) * r, a[:, 1] - b[:, 1])

    out = {}
    for name, ref in reference.get("contours", {}).items():
        if name in marks.contours and len(marks.contours[name]) == len(ref):
            out[name] = float(np.median(dist(marks.contours[name], ref)))
    common = [k for k in reference.get("markers", {}) if k in marks.markers]
    if common:
        out["markers"] = float(np.median(dist([marks.markers[k] for k in common],
                                              [reference["markers"][k] for k in common])))
    return out


