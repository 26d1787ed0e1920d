"""The session's own marker layout: a generic mesh with marker nodes for exactly the session's markers.

A generic mesh is drawn once, with nodes for the markers of one lab's
layout.  Another lab's markers (other names, other counts, other spots)
need nodes of their own.  :func:`adapt_generic` gives them one each,
placed from the marks of one scan (the first basis shape, the rest posture,
by default), without touching the contours:

1. the scan's marks of the markers are carried back into the generic mesh's
   plane by the feature morph that takes the scan's contour marks onto the
   generic contours (the inverse of the fit's warp, contours only);
2. each marker takes the nearest ordinary node (not a contour node, not on
   the mesh's outline, not another marker), moved to that place; where that
   would put the node on the wrong side of a contour (a flipped triangle of
   fixed nodes), the triangle that holds the place is split at it instead;
3. the nodes around are re-placed by the foldover-free solve of
   :func:`facevis.fit.morph.untangle` and smoothed by the same energy, the
   generic triangles as reference shapes.

Markers the generic mesh already has keep their nodes (unless
``replace=True``); generic markers the session does not use become ordinary
nodes.  :func:`session_generic` does this for a session when its generic
mesh lacks some of the session's face markers, which is what ``facevis fit``
does by itself; ``facevis generic adapt`` writes the adapted mesh.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from facevis.errors import InputError
from facevis.fit.generic import GenericMesh
from facevis.fit.marks import CONTOURS_FORMAT, GenericContours, Marks, match_marks
from facevis.fit.morph import morph_points, smooth_shapes, untangle
from facevis.fit.sampler import ARC_RADIUS

__all__ = ["Adaptation", "adapt_generic", "crossings", "missing_markers", "session_generic", "write_generic"]

_SCALE = np.array([ARC_RADIUS, 1.0])


@dataclass(frozen=True)
class Adaptation:
    """What :func:`adapt_generic` did: markers kept, added and dropped, and how far nodes moved (mm)."""

    reference_scan: str
    kept: tuple[str, ...]
    added: tuple[str, ...]
    dropped: tuple[str, ...]
    inserted: tuple[str, ...] = ()
    node_shift_mm: dict = field(default_factory=dict)
    max_neighbour_shift_mm: float = 0.0
    replaced: bool = False
    split_edges: int = 0

    def to_json(self) -> dict:
        """The adaptation as a JSON object (for report.json)."""
        return {"reference_scan": self.reference_scan, "kept": list(self.kept), "added": list(self.added),
                "dropped": list(self.dropped), "inserted": list(self.inserted),
                "marker_node_shift_mm": {k: float(v) for k, v in self.node_shift_mm.items()},
                "max_neighbour_shift_mm": float(self.max_neighbour_shift_mm), "replaced": bool(self.replaced),
                "split_edges": int(self.split_edges)}


def missing_markers(generic: GenericMesh, markers: Sequence[str]) -> list[str]:
    """The ``markers`` that have no node on the generic mesh, in order."""
    have = set(generic.contours.markers)
    return [m for m in markers if m not in have]


def _boundary_nodes(tri: np.ndarray, n: int) -> np.ndarray:
    """Nodes on the mesh's outline (and its holes' outlines)."""
    out = np.zeros(n, bool)
    out[_outline_edges(tri).ravel()] = True
    return out


def _nearest_segment(p, A, B):
    """Index, parameter ``u`` in [0, 1], signed side and distance of ``p`` to the nearest segment ``A[k] B[k]``."""
    d = B - A
    L2 = np.maximum(np.einsum("ij,ij->i", d, d), 1e-300)
    u = np.clip(np.einsum("ij,ij->i", p - A, d) / L2, 0.0, 1.0)
    foot = A + u[:, None] * d
    dist = np.linalg.norm(p - foot, axis=1)
    k = int(np.argmin(dist))
    side = np.sign(d[k, 0] * (p[1] - A[k, 1]) - d[k, 1] * (p[0] - A[k, 0]))
    return k, float(u[k]), float(side), float(dist[k])


def _in_generic_plane(generic: GenericMesh, marks: Marks, names: Sequence[str]) -> np.ndarray:
    """The marks of ``names`` carried into the generic plane (mm), each on its own side of every contour.

    The contours-only inverse morph carries them; a marker that it puts on the
    other side of its nearest contour than the marks do, or into a hole of the
    generic mesh (the mouth slit), is placed instead between the same two
    contours as on the scan, at the same fraction of the way
    (:func:`_between_contours`).
    """
    contours_only = GenericContours(contours=generic.contours.contours, markers={}, source=generic.contours.source)
    corr = match_marks(contours_only, Marks(contours=marks.contours, markers={}, scan=marks.scan,
                                            source=marks.source))
    gen_mm = np.asarray(generic.mesh.points, dtype=np.float64)[:, :2] * _SCALE
    tri = np.asarray(generic.mesh.regular_faces, dtype=np.int64)
    src, dst = corr.target * _SCALE, gen_mm[corr.nodes]
    pts = np.array([marks.markers[m] for m in names], dtype=np.float64).reshape(-1, 2) * _SCALE
    out = morph_points(pts, src, dst, corr.segments, [])
    sa, sb = src[corr.segments[:, 0]], src[corr.segments[:, 1]]
    ga, gb = dst[corr.segments[:, 0]], dst[corr.segments[:, 1]]
    contour_of = _segment_contours(generic.contours, corr)
    for i, p in enumerate(pts):
        k, u, side, dist = _nearest_segment(p, sa, sb)
        sides = _sides(p, sa, sb, contour_of)          # the side of each nearby contour the mark lies on

        def consistent(q, sides=sides):
            return _containing_triangle(gen_mm, tri, q)[0] >= 0 and all(
                _side_of(q, ga[j], gb[j]) == sg for j, sg in sides.items())

        if consistent(out[i]):
            continue
        q = _between_contours(p, k, u, side, dist, sa, sb, ga, gb)
        if not consistent(q):
            q = _into_mesh(gen_mm, tri, q, accept=consistent)
        out[i] = q
    return out


def _segment_contours(gc: GenericContours, corr) -> np.ndarray:
    """The contour (index in ``gc.contours``) of each segment of ``corr.segments``."""
    node_contour = {}
    for c, (nodes, _) in enumerate(gc.contours.values()):
        for node in nodes:
            node_contour.setdefault(node, set()).add(c)
    seg_nodes = corr.nodes[corr.segments]
    return np.array([min(node_contour[a] & node_contour[b]) if node_contour[a] & node_contour[b] else -1
                     for a, b in seg_nodes.tolist()], dtype=np.int64)


def _side_of(p, a, b) -> float:
    d = b - a
    return float(np.sign(d[0] * (p[1] - a[1]) - d[1] * (p[0] - a[0])))


def _sides(p, sa, sb, contour_of, *, reach_mm: float = 4.0) -> dict:
    """Segment -> side of ``p``, for the nearest segment of each contour within ``reach_mm`` (not at its ends)."""
    out = {}
    for c in np.unique(contour_of):
        idx = np.nonzero(contour_of == c)[0]
        k, u, side, dist = _nearest_segment(p, sa[idx], sb[idx])
        if dist < reach_mm and side and 0.0 < u < 1.0:
            out[int(idx[k])] = side
    return out


def _split_fixed_edges(points, reference, tri, fixed, feature, contour_edges):
    """Split every edge between two feature nodes that is not a contour edge at its midpoint.

    A triangle of three feature nodes keeps its orientation only while the
    three marks keep theirs, which a marker a few millimetres from a contour
    need not do from one scan to the next, though it never crosses the
    contour; and a chord between two contours is a wall a marker cannot
    pass, though nothing on the face stops it.  With a free node on each such
    edge, only the contours themselves bind.  ``feature`` marks the feature
    nodes (contours and markers); ``fixed`` (what the untangler holds) grows
    with the new, free nodes.  Returns the new points, reference points,
    triangles and fixed mask.
    """
    pts, ref, t = points.copy(), reference.copy(), tri.copy()
    fixed, feature = fixed.copy(), feature.copy()
    keep = {tuple(sorted(e)) for e in np.asarray(contour_edges).tolist()}
    while True:
        e = np.unique(np.sort(np.concatenate([t[:, [0, 1]], t[:, [1, 2]], t[:, [2, 0]]]), axis=1), axis=0)
        bad = feature[e].all(axis=1)
        bad &= np.array([tuple(x) not in keep for x in e.tolist()], dtype=bool)
        if not bad.any():
            return pts, ref, t, fixed
        a, b = e[np.nonzero(bad)[0][0]]
        m = len(pts)
        pts = np.vstack([pts, 0.5 * (pts[a] + pts[b])])
        ref = np.vstack([ref, 0.5 * (ref[a] + ref[b])])
        fixed, feature = np.append(fixed, False), np.append(feature, False)
        rows = []
        for k, tri_k in enumerate(t.tolist()):
            for s in range(3):
                u, v = tri_k[s], tri_k[(s + 1) % 3]
                if {u, v} == {a, b}:
                    w = tri_k[(s + 2) % 3]
                    rows.append((k, [[u, m, w], [m, v, w]]))
                    break
        t = np.vstack([np.delete(t, [k for k, _ in rows], axis=0), np.array([r for _, pair in rows for r in pair])])


#: A marker marked closer than this (mm of arc) to a contour, or to another marker, cannot get a node of its own.
MIN_MARK_SPACING_MM = 0.05


def _check_marker_spots(marks: Marks, names, src) -> None:
    """Refuse markers marked on a contour or on another marker: their nodes would make degenerate triangles."""
    if not names:
        return
    pts = {m: np.asarray(v, dtype=np.float64) * _SCALE for m, v in marks.markers.items()}
    for m in names:
        p = pts[m]
        for c, line in marks.contours.items():
            P = np.asarray(line, dtype=np.float64) * _SCALE
            if len(P) < 2:
                continue
            _, _, _, dist = _nearest_segment(p, P[:-1], P[1:])
            if dist < MIN_MARK_SPACING_MM:
                raise InputError(f"{src}: marker {m} is marked on contour {c} ({dist:.2f} mm from it): a marker node "
                                 f"needs a place of its own, off the contours")
        for other, q in pts.items():
            if other != m and np.linalg.norm(p - q) < MIN_MARK_SPACING_MM:
                raise InputError(f"{src}: markers {m} and {other} are marked at one place "
                                 f"({np.linalg.norm(p - q):.2f} mm apart): each needs a node of its own")


def _check_degenerate(points, tri, src) -> None:
    """Refuse an adapted mesh with a triangle of (nearly) no area."""
    P = points[tri]
    area = 0.5 * ((P[:, 1, 0] - P[:, 0, 0]) * (P[:, 2, 1] - P[:, 0, 1])
                  - (P[:, 1, 1] - P[:, 0, 1]) * (P[:, 2, 0] - P[:, 0, 0]))
    small = area <= 1e-6 * float(np.median(np.abs(area)))
    if small.any():
        at = P[small].reshape(-1, 2).mean(axis=0)
        raise InputError(f"{src}: placing the marker nodes leaves {int(small.sum())} triangles without area at theta "
                         f"{at[0] / ARC_RADIUS:.3f} rad, height {at[1]:.1f} mm of the generic plane: a marker is "
                         f"marked too close to a contour or to another marker")


def _outline_edges(tri) -> np.ndarray:
    """The edges of the mesh's outline (and of its holes): those of one triangle only."""
    e = np.sort(np.concatenate([tri[:, [0, 1]], tri[:, [1, 2]], tri[:, [2, 0]]]), axis=1)
    uniq, count = np.unique(e, axis=0, return_counts=True)
    return uniq[count == 1]


def _crosses(p, q, A, B) -> np.ndarray:
    """Whether the segment ``p q`` crosses each segment ``A B`` (properly, not at an end point)."""
    def orient(a, b, c):
        return (b[..., 0] - a[..., 0]) * (c[..., 1] - a[..., 1]) - (b[..., 1] - a[..., 1]) * (c[..., 0] - a[..., 0])

    d1, d2 = orient(A, B, p), orient(A, B, q)
    d3, d4 = orient(p, q, A), orient(p, q, B)
    return (d1 * d2 < 0) & (d3 * d4 < 0)


def _snap_candidate(points, candidate, p, A, B, *, n_try: int = 12) -> int:
    """The nearest candidate node that can move to ``p`` without crossing a contour or the outline; -1 if none."""
    d = np.linalg.norm(points - p, axis=1)
    d[~candidate] = np.inf
    for k in np.argsort(d)[:n_try]:
        if not np.isfinite(d[k]):
            break
        if not _crosses(points[k], p, A, B).any():
            return int(k)
    return -1


def _into_mesh(points, tri, p, *, max_mm: float = 3.0, accept=None):
    """A point of a hole (the mouth slit) moved just inside the mesh, by its nearest outline edge.

    With ``accept``, by the nearest outline edge whose point ``accept`` takes
    (the side of the slit the marks put it on).  Points farther than
    ``max_mm`` from the mesh are left where they are (the caller refuses them).
    """
    e = np.concatenate([tri[:, [0, 1]], tri[:, [1, 2]], tri[:, [2, 0]]])
    owner = np.tile(np.arange(len(tri)), 3)
    key = np.sort(e, axis=1)
    _, inv, count = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    outline = count[inv.ravel()] == 1
    A, B = points[e[outline, 0]], points[e[outline, 1]]
    d = B - A
    u = np.clip(np.einsum("ij,ij->i", p - A, d) / np.maximum(np.einsum("ij,ij->i", d, d), 1e-300), 0.0, 1.0)
    foot = A + u[:, None] * d
    dist = np.linalg.norm(p - foot, axis=1)
    owners = owner[outline]
    for k in np.argsort(dist)[:12]:
        if dist[k] > max_mm:
            break
        centre = points[tri[owners[k]]].mean(axis=0)
        q = foot[k] + 0.3 * (centre - foot[k])
        if accept is None or accept(q):
            return q
    k = int(np.argmin(dist))
    if dist[k] > max_mm:
        return p
    return foot[k] + 0.3 * (points[tri[owners[k]]].mean(axis=0) - foot[k])


def _between_contours(p, k, u, side, dist, sa, sb, ga, gb):
    """``p`` placed in the generic plane between its nearest contour segment ``k`` and the next one across.

    From ``p``, away from segment ``k`` along its normal, the first other
    contour segment hit: ``p`` keeps its fraction of the way between the
    two, in the generic plane between the corresponding points of the same
    segments.  With nothing hit within 40 mm, ``p`` keeps its signed distance
    from segment ``k``, scaled with the segment.
    """
    d = sb[k] - sa[k]
    n = np.array([-d[1], d[0]]) / max(float(np.hypot(*d)), 1e-12) * side
    foot_g = ga[k] + u * (gb[k] - ga[k])
    e = sb - sa
    den = n[0] * e[:, 1] - n[1] * e[:, 0]
    w = sa - p
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (w[:, 0] * e[:, 1] - w[:, 1] * e[:, 0]) / den          # along the ray
        s = (w[:, 0] * n[1] - w[:, 1] * n[0]) / den                # along the segment
    hit = np.isfinite(t) & (t > 1e-9) & (s >= 0) & (s <= 1) & (np.arange(len(sa)) != k) & (t < 40.0)
    if hit.any():
        j = int(np.argmin(np.where(hit, t, np.inf)))
        other_g = ga[j] + s[j] * (gb[j] - ga[j])
        return foot_g + dist / (dist + t[j]) * (other_g - foot_g)
    dg = gb[k] - ga[k]
    length = float(np.hypot(*dg))
    scale = length / max(float(np.hypot(*d)), 1e-12)
    normal = np.array([-dg[1], dg[0]]) / max(length, 1e-12) * side
    return foot_g + max(dist * scale, 0.1 * length) * normal


def _containing_triangle(points, tri, p) -> tuple[int, np.ndarray]:
    P = points[tri]
    v0, v1 = P[:, 1] - P[:, 0], P[:, 2] - P[:, 0]
    w = p - P[:, 0]
    den = v0[:, 0] * v1[:, 1] - v0[:, 1] * v1[:, 0]
    with np.errstate(divide="ignore", invalid="ignore"):
        b1 = (w[:, 0] * v1[:, 1] - w[:, 1] * v1[:, 0]) / den
        b2 = (v0[:, 0] * w[:, 1] - v0[:, 1] * w[:, 0]) / den
    bary = np.column_stack([1 - b1 - b2, b1, b2])
    inside = np.nonzero((bary >= -1e-9).all(axis=1) & (den > 0))[0]
    if inside.size == 0:
        return -1, bary[0]
    k = int(inside[np.argmax(bary[inside].min(axis=1))])
    return k, bary[k]


def adapt_generic(generic: GenericMesh, marks: Marks, markers: Sequence[str], *, replace: bool = False,
                  reference_scan: str = "") -> tuple[GenericMesh, Adaptation]:
    """A generic mesh with marker nodes for exactly ``markers``, placed from one scan's ``marks``.

    Parameters
    ----------
    generic : GenericMesh
    marks : Marks
        The marks of the scan the markers are placed from (contours and every
        marker to add).
    markers : sequence of str
        The session's face markers, in the session's order.
    replace : bool
        Re-place the markers the generic mesh already has as well (default:
        they keep their nodes).
    reference_scan : str
        The scan's name, for the report and the messages.

    Returns
    -------
    (GenericMesh, Adaptation)
        The adapted mesh (its contours untouched, node for node) and what was done.

    Raises
    ------
    InputError
        The marks do not place a marker that needs a node, or a marker
        lies outside the generic mesh once carried into its plane.
    """
    import pyvista as pv

    markers = [str(m) for m in markers]
    if len(set(markers)) != len(markers):
        raise InputError(f"adapt_generic: a marker is listed twice in {markers}")
    gc = generic.contours
    src = marks.source or f"the marks of scan {reference_scan or marks.scan}"
    keep = {m: gc.markers[m] for m in markers if m in gc.markers and not replace}
    place = [m for m in markers if m not in keep]
    unmarked = [m for m in place if m not in marks.markers]
    if unmarked:
        why = "their nodes are placed again from these marks" if replace else \
            "the generic mesh has no node for them, and their nodes are placed from these marks"
        raise InputError(f"{src}: marks no position for markers {unmarked}: {why}")
    if "coarse_points" in generic.mesh.field_data:
        raise InputError("adapt_generic: the generic mesh is a refinement (refine_generic); adapt the coarse generic "
                         "mesh, then refine the adapted one")
    _check_marker_spots(marks, place, src)
    mesh = generic.mesh
    pts = np.asarray(mesh.points, dtype=np.float64)[:, :2] * _SCALE
    tri = np.asarray(mesh.regular_faces, dtype=np.int64)
    n = len(pts)
    contour_node = np.zeros(n, bool)
    for nodes, _ in gc.contours.values():
        contour_node[list(nodes)] = True
    boundary = _boundary_nodes(tri, n)
    targets = _in_generic_plane(generic, marks, place) if place else np.zeros((0, 2))
    for m, p in zip(place, targets):
        if _containing_triangle(pts, tri, p)[0] < 0:
            raise InputError(f"{src}: marker {m} falls outside the generic mesh ({p[0] / ARC_RADIUS:.3f} rad, "
                             f"{p[1]:.1f} mm in its plane) once its marks are carried there: the generic mesh does "
                             f"not reach that part of the face")
    seg = np.array([pair for nodes, closed in gc.contours.values()
                    for pair in list(zip(nodes[:-1], nodes[1:])) + ([(nodes[-1], nodes[0])] if closed else [])],
                   dtype=np.int64).reshape(-1, 2)
    outline = _outline_edges(tri)
    walls = np.vstack([seg, outline])
    taken = np.zeros(n, bool)
    taken[list(keep.values())] = True
    candidate = ~contour_node & ~boundary & ~taken
    node_of: dict[str, int] = dict(keep)
    shift: dict[str, float] = {}
    split: list[str] = []
    for m, p in zip(place, targets):
        k = _snap_candidate(pts, candidate, p, pts[walls[:, 0]], pts[walls[:, 1]])
        if k < 0:
            split.append(m)
            continue
        candidate[k] = False
        node_of[m] = k
        shift[m] = float(np.linalg.norm(pts[k] - p))
    from facevis.fit.morph import FoldError

    for attempt in range(2):
        ref, new_pts, t, fixed = pts.copy(), pts.copy(), tri.copy(), contour_node | boundary
        for m in place:
            if m in split:
                continue
            new_pts[node_of[m]] = targets[place.index(m)]
            fixed[node_of[m]] = True
        fixed[list(keep.values())] = True
        for m in split:                   # a new node where no ordinary node can go: split its triangle
            p = targets[place.index(m)]
            cell, _ = _containing_triangle(ref, t, p)
            a, b, c = t[cell]
            new = len(new_pts)
            new_pts, ref = np.vstack([new_pts, p]), np.vstack([ref, p])
            fixed = np.append(fixed, True)
            t = np.vstack([np.delete(t, cell, axis=0), [[a, b, new], [b, c, new], [c, a, new]]])
            node_of[m] = new
            shift[m] = 0.0
        feature = np.zeros(len(new_pts), bool)
        feature[:n] = contour_node
        feature[list(node_of.values())] = True
        new_pts, ref, t, fixed = _split_fixed_edges(new_pts, ref, t, fixed, feature, seg)
        try:
            new_pts, _ = untangle(new_pts, t, fixed, reference=ref)
            break
        except FoldError as exc:
            near = [m for m in place if m not in split and node_of[m] in set(np.unique(t[exc.triangles]).tolist())]
            if attempt or not near:
                at = new_pts[np.unique(t[exc.triangles])].mean(axis=0)
                raise InputError(f"{src}: the nodes of markers {near or place} cannot be placed without folding the "
                                 f"generic mesh: {exc.triangles.size} triangles stay flipped at theta "
                                 f"{at[0] / ARC_RADIUS:.3f} rad, height {at[1]:.1f} mm of its plane") from None
            for m in near:              # their snapped nodes fold the mesh: insert new nodes instead
                candidate[node_of[m]] = True
                split.append(m)
    tri, pts = t, ref
    inserted = list(split)
    moved_region = np.zeros(len(new_pts), bool)
    moved_region[[node_of[m] for m in place]] = True
    for _ in range(3):
        moved_region[tri[moved_region[tri].any(axis=1)].ravel()] = True
    new_pts = smooth_shapes(new_pts, tri, fixed | ~moved_region, reference=pts)
    others = np.ones(len(new_pts), bool)
    others[list(node_of.values())] = False
    neighbour_shift = float(np.linalg.norm(new_pts - pts, axis=1)[others].max()) if others.any() else 0.0

    # the adapted mesh: same contour nodes, the session's markers, arrays rebuilt
    n_new = len(new_pts)
    feature_id = np.full(n_new, -1, dtype=np.int32)
    old_fid = np.asarray(mesh.point_data["feature_id"], dtype=np.int64)
    feature_id[:n][contour_node[:n]] = old_fid[contour_node[:n]]
    next_id = int(old_fid.max()) + 1 if old_fid.size else 0
    marker = np.full(n_new, -1, dtype=np.int32)
    for j, m in enumerate(markers):
        marker[node_of[m]] = j
        if feature_id[node_of[m]] < 0:
            feature_id[node_of[m]] = next_id
            next_id += 1
    contour = np.full(n_new, -1, dtype=np.int32)
    if "contour" in mesh.point_data:
        contour[:n] = np.asarray(mesh.point_data["contour"])
    th_h = new_pts / _SCALE
    original = np.asarray(mesh.points, dtype=np.float64)[:, :2]
    same = np.all(new_pts[:n] == pts[:n], axis=1)
    th_h[:n][same] = original[same]                   # not through the arc-length round trip: bit for bit
    _check_degenerate(th_h * _SCALE, tri, src)
    out = pv.PolyData.from_regular_faces(np.column_stack([th_h, np.zeros(n_new)]), tri)
    out.point_data["feature_id"] = feature_id
    out.point_data["marker"] = marker
    out.point_data["contour"] = contour
    out.field_data["marker_names"] = np.array(markers)
    if "contour_names" in mesh.field_data:
        out.field_data["contour_names"] = np.asarray(mesh.field_data["contour_names"])
    contours = GenericContours(contours=dict(gc.contours), markers={m: int(node_of[m]) for m in markers},
                               source=f"{gc.source} (adapted to the session's markers)" if gc.source else "",
                               dropped=tuple(dict.fromkeys([*gc.dropped, *(m for m in gc.markers
                                                                          if m not in markers)])))
    report = Adaptation(reference_scan=reference_scan or marks.scan, kept=tuple(keep), added=tuple(place),
                        dropped=tuple(m for m in gc.markers if m not in markers), inserted=tuple(inserted),
                        node_shift_mm=shift, max_neighbour_shift_mm=neighbour_shift, replaced=bool(replace),
                        split_edges=int(n_new - n - len(inserted)))
    return GenericMesh(mesh=out, contours=contours), report


def session_generic(session, *, replace: bool = False, reference_scan: str | None = None,
                    force: bool = False) -> tuple[GenericMesh, Adaptation | None]:
    """The session's generic mesh, adapted to its face markers when it lacks some of them.

    Parameters
    ----------
    session : Session
    replace, force : bool
        Re-place every marker node (``replace``); adapt even when nothing is
        missing (``force``; implied by ``replace``).
    reference_scan : str, optional
        The scan whose marks place the nodes (default: the first basis shape).

    Returns
    -------
    (GenericMesh, Adaptation or None)
        None when the generic mesh already had every face marker and nothing was forced.
    """
    from facevis.fit.generic import read_generic
    from facevis.fit.marks import read_marks

    if session.generic_mesh is None or session.generic_contours is None:
        raise InputError(f"{session.manifest}: [generic] must name the generic mesh and its contours")
    generic = read_generic(session.generic_mesh, session.generic_contours)
    face = list(session.face_markers)
    if not face or not (replace or force or missing_markers(generic, face)):
        return generic, None
    name = session.shapes[0] if reference_scan is None else reference_scan
    if name not in session.scans:
        raise InputError(f"{session.manifest}: no scan {name!r} to place the marker nodes from "
                         f"(the scans are {', '.join(session.shapes)})")
    if session.scans[name].marks is None:
        raise InputError(f"{session.manifest}: scan {name!r} has no marks to place the marker nodes from")
    marks = read_marks(session.scans[name].marks)
    return adapt_generic(generic, marks, face, replace=replace, reference_scan=name)


def write_generic(generic: GenericMesh, mesh_path: str | os.PathLike, contours_path: str | os.PathLike) -> None:
    """Write a generic mesh (VTP) and its contours (JSON, ``facevis-generic-contours``), each atomically."""
    from facevis.files import atomic_path, write_json

    mesh_path, contours_path = Path(mesh_path), Path(contours_path)
    with atomic_path(mesh_path) as tmp:
        generic.mesh.save(tmp)
    gc = generic.contours
    write_json(contours_path, {
        "format": CONTOURS_FORMAT, "version": 1, "coordinates": ["theta_rad", "height_mm"],
        "n_nodes": int(generic.mesh.n_points), "n_triangles": int(generic.mesh.n_cells),
        "contours": {k: {"nodes": [int(i) for i in nodes], "closed": bool(closed)}
                     for k, (nodes, closed) in gc.contours.items()},
        "markers": {k: int(v) for k, v in gc.markers.items()},
        "dropped_markers": list(gc.dropped),
        **_carried_keys(gc.source),
    })


def _carried_keys(source: str) -> dict:
    """Keys of the original contours file that the adaptation keeps as they are (``mouth_slit``)."""
    import json

    path = Path(source.split(" (adapted")[0]) if source else None
    try:
        d = json.loads(path.read_text()) if path is not None and path.is_file() else {}
    except (OSError, ValueError):
        return {}
    return {k: d[k] for k in ("mouth_slit",) if isinstance(d, dict) and k in d}


def _inside(p, poly) -> bool:
    """Whether ``p`` lies inside the closed polygon ``poly`` (even-odd rule)."""
    x, y = p
    a, b = poly, np.roll(poly, -1, axis=0)
    cross = (a[:, 1] > y) != (b[:, 1] > y)
    with np.errstate(divide="ignore", invalid="ignore"):
        xs = a[:, 0] + (y - a[:, 1]) * (b[:, 0] - a[:, 0]) / (b[:, 1] - a[:, 1])
    return bool(np.count_nonzero(cross & (xs > x)) % 2)


def crossings(marks: Marks, reference: Marks, *, markers: Sequence[str] = (), closed=(),
              reach_mm: float = 6.0) -> list[str]:
    """What in ``marks`` is out of the order ``reference`` (another scan's marks of the same face) has.

    Two kinds: two contours whose polylines cross here (not at a shared
    point), and a marker on the other side of a contour than on the
    reference: inside rather than outside a ``closed`` contour (the lips'
    outline, an eye), or, for an open one, on the other side of its nearest
    segment within ``reach_mm`` (in both scans away from the contour's ends).
    Returns one phrase per finding, e.g.
    ``"marker ULC lies below contour lips_inner_upper here, above it on scan neutral"``.
    """
    closed = set(closed)
    found = []

    def polyline(c, pts):
        P = np.asarray(pts, dtype=np.float64) * _SCALE
        return np.vstack([P, P[:1]]) if c in closed and len(P) > 2 else P

    polys = {k: polyline(k, v) for k, v in marks.contours.items()}
    names = list(polys)
    for i, a in enumerate(names):
        for b in names[i + 1:]:
            A, B = polys[a], polys[b]
            pa, pb = np.stack([A[:-1], A[1:]], 1), np.stack([B[:-1], B[1:]], 1)
            hit = _crosses(pa[:, None, 0], pa[:, None, 1], pb[None, :, 0], pb[None, :, 1])
            shared = (np.linalg.norm(pa[:, None, :, None] - pb[None, :, None, :], axis=-1) < 1e-9).any(axis=(2, 3))
            if (hit & ~shared).any():
                found.append(f"contours {a} and {b} cross here")
    ref_polys = {k: polyline(k, v) for k, v in reference.contours.items()}
    where = reference.scan or "the reference"
    for m in markers:
        if m not in marks.markers or m not in reference.markers:
            continue
        p = np.asarray(marks.markers[m], dtype=np.float64) * _SCALE
        q = np.asarray(reference.markers[m], dtype=np.float64) * _SCALE
        for c, P in polys.items():
            R = ref_polys.get(c)
            if R is None or len(P) < 2 or len(R) != len(P):
                continue
            if c in closed and len(P) > 3:
                here, there = _inside(p, P[:-1]), _inside(q, R[:-1])
                if here != there:
                    found.append(f"marker {m} lies {'inside' if here else 'outside'} contour {c} here, "
                                 f"{'inside' if there else 'outside'} it on scan {where}")
                continue
            k, u, side, dist = _nearest_segment(p, P[:-1], P[1:])
            kr, ur, side_r, dist_r = _nearest_segment(q, R[:-1], R[1:])
            ends = (k == 0 and u == 0.0) or (k == len(P) - 2 and u == 1.0) or \
                   (kr == 0 and ur == 0.0) or (kr == len(R) - 2 and ur == 1.0)
            if side != side_r and side and side_r and dist < reach_mm and dist_r < reach_mm and not ends:
                d = P[k + 1] - P[k]
                here = "below" if (side > 0) == (d[0] < 0) else "above"
                there = "above" if here == "below" else "below"
                found.append(f"marker {m} lies {here} contour {c} here, {there} it on scan {where}")
    return found
