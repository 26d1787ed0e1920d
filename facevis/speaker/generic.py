"""The project's generic face mesh, drawn in the (theta, height) plane (docs: fitting).

Like the paper's (544 nodes, 942 polygons, about 120 feature nodes), the mesh
is dense around the eyes and the mouth and sparse toward the boundary.  Its
feature nodes are the points of the feature contours of
:data:`facevis.speaker.layout.CONTOURS` and the 18 face-marker positions,
laid out for a *generic* face (the speaker's proportions, widened by 4 % and
shortened by 3 %), so that fitting has real work to do on every scan.

The mouth is a slit: the two inner-lip chains share only the mouth corners,
and no triangle spans the space between them, so the lips can part.  In the
generic layout each chain is drawn 0.6 mm off the slit line (1.2 mm apart
before the generic scaling), so that the triangulation sees two chains.
"""

from __future__ import annotations

import numpy as np
from matplotlib.path import Path as MplPath
from scipy.spatial import Delaunay, cKDTree

from .head import ARC_RADIUS, mouth_profile
from .layout import CONTOURS, FACE_MARKERS, MOUTH_CORNERS

__all__ = ["GENERIC_SCALE", "GenericMesh", "build_generic_mesh"]

#: Generic layout from the speaker's material layout: s * 1.04, h * 0.97 + 1 mm.
GENERIC_SCALE = (1.04, 0.97, 1.0)
_SLIT_HALF_GAP = 0.6
#: The mouth is triangulated opened this far (half gap, mm), then closed to _SLIT_HALF_GAP, so that
#: the unconstrained Delaunay triangulation keeps the two lip chains apart.
_OPEN_HALF_GAP = 1.5
_TARGET_NODES = 544


class GenericMesh:
    """Nodes ``(n, 2)`` in (theta, height), triangles ``(m, 3)``, and the feature bookkeeping.

    Attributes
    ----------
    nodes : ndarray (n, 2)
        theta (rad), height (mm).
    triangles : ndarray (m, 3)
        Counter-clockwise in (theta, height)... seen with theta to the right
        and height up.
    feature_id : ndarray (n,) int
        Index of the feature node (0..n_features-1) or -1.
    marker : ndarray (n,) int
        Index into :attr:`marker_names` or -1.
    contour : ndarray (n,) int
        Index into :attr:`contour_names` (the contour the node belongs to; a mouth corner is
        in ``lips_outer``) or -1.
    contours : dict
        name -> {"nodes": [node ids in contour order], "closed": bool}.
    markers : dict
        name -> node id.
    """

    def __init__(self, nodes, triangles, contours, markers):
        self.nodes = np.asarray(nodes, dtype=np.float64)
        self.triangles = np.asarray(triangles, dtype=np.int64)
        self.contours = contours
        self.markers = markers
        self.contour_names = list(contours)
        self.marker_names = list(markers)
        n = len(self.nodes)
        self.feature_id = np.full(n, -1, dtype=np.int64)
        self.marker = np.full(n, -1, dtype=np.int64)
        self.contour = np.full(n, -1, dtype=np.int64)
        fid = 0
        for ci, (_name, c) in enumerate(contours.items()):
            for node in c["nodes"]:
                if self.feature_id[node] < 0:
                    self.feature_id[node] = fid
                    fid += 1
                    self.contour[node] = ci
        for mi, (_name, node) in enumerate(markers.items()):
            self.feature_id[node] = fid
            fid += 1
            self.marker[node] = mi

    @property
    def n_features(self) -> int:
        """Number of feature nodes."""
        return int((self.feature_id >= 0).sum())

    def to_polydata(self):
        """A :class:`pyvista.PolyData` with points (theta, height, 0) and the feature arrays."""
        import pyvista as pv

        pts = np.column_stack([self.nodes, np.zeros(len(self.nodes))])
        mesh = pv.PolyData.from_regular_faces(pts, self.triangles)
        mesh.point_data["feature_id"] = self.feature_id
        mesh.point_data["marker"] = self.marker
        mesh.point_data["contour"] = self.contour
        mesh.field_data["marker_names"] = np.array(self.marker_names)
        mesh.field_data["contour_names"] = np.array(self.contour_names)
        return mesh

    def contours_json(self) -> dict:
        """The contours JSON object (format ``facevis-generic-contours``)."""
        return {
            "format": "facevis-generic-contours",
            "version": 1,
            "coordinates": ["theta_rad", "height_mm"],
            "n_nodes": int(len(self.nodes)),
            "n_triangles": int(len(self.triangles)),
            "contours": {k: {"nodes": [int(i) for i in v["nodes"]], "closed": bool(v["closed"])}
                         for k, v in self.contours.items()},
            "markers": {k: int(v) for k, v in self.markers.items()},
            "mouth_slit": {"upper": "lips_inner_upper", "lower": "lips_inner_lower",
                           "corners": [int(self.contours["lips_outer"]["nodes"][k]) for k in MOUTH_CORNERS]},
        }


def _to_generic(sh):
    a, b, c = GENERIC_SCALE
    sh = np.asarray(sh, dtype=np.float64)
    return np.column_stack([np.pi + a * sh[:, 0] / ARC_RADIUS, b * sh[:, 1] + c])


def _boundary(n_side):
    """A convex outline of the face region in material coordinates (mm), jaw-following at the bottom."""
    s_top = np.linspace(-72.0, 72.0, n_side)
    top = np.column_stack([s_top, 94.0 - 0.0035 * s_top**2])
    # bottom: 9 mm under the jaw contour (a smooth convex U), from +72 to -72
    s_bot = np.linspace(72.0, -72.0, n_side)
    a = np.abs(s_bot)
    bot = np.column_stack([s_bot, -83.0 + 0.0088 * a**2])
    sides_h = np.linspace(bot[0, 1], top[-1, 1], 12)[1:-1]
    right = np.column_stack([np.full(sides_h.size, 72.0), sides_h[::-1]])
    left = np.column_stack([np.full(sides_h.size, -72.0), sides_h])
    return np.concatenate([top, right, bot, left])  # one loop: top, down the right, bottom, up the left


def _spacing(sh, dense_pts, scale):
    d, _ = cKDTree(dense_pts).query(sh)
    return scale * (3.6 + 8.0 * np.clip(d / 28.0, 0.0, 1.0))


def _poisson_fill(fixed, boundary_poly, dense_pts, scale, rng):
    """Greedy Poisson-disc fill (mm coordinates) with a spacing that grows away from eyes and mouth."""
    g = 0.7
    xs = np.arange(-72.0, 72.0 + g, g)
    ys = np.arange(-84.0, 95.0 + g, g)
    X, Y = np.meshgrid(xs, ys, indexing="ij")
    cand = np.column_stack([X.ravel(), Y.ravel()]) + rng.uniform(-0.3, 0.3, size=(X.size, 2))
    inside = MplPath(boundary_poly).contains_points(cand)
    cand = cand[inside]
    cand = cand[rng.permutation(len(cand))]
    sp_c = _spacing(cand, dense_pts, scale)
    accepted = [p for p in fixed]
    sp_acc = list(_spacing(np.asarray(fixed), dense_pts, scale))
    cell = 3.0 * scale
    grid: dict[tuple[int, int], list[int]] = {}
    for i, p in enumerate(accepted):
        grid.setdefault((int(p[0] // cell), int(p[1] // cell)), []).append(i)
    reach = int(np.ceil(12.0 * scale / cell)) + 1
    for p, sp in zip(cand, sp_c):
        ci, cj = int(p[0] // cell), int(p[1] // cell)
        ok = True
        for di in range(-reach, reach + 1):
            for dj in range(-reach, reach + 1):
                for k in grid.get((ci + di, cj + dj), ()):
                    q = accepted[k]
                    if (p[0] - q[0]) ** 2 + (p[1] - q[1]) ** 2 < (0.5 * (sp + sp_acc[k])) ** 2:
                        ok = False
                        break
                if not ok:
                    break
            if not ok:
                break
        if ok:
            grid.setdefault((ci, cj), []).append(len(accepted))
            accepted.append(p)
            sp_acc.append(sp)
    return np.asarray(accepted[len(fixed):])


def _feature_layout(half_gap=_SLIT_HALF_GAP):
    """Feature points in material mm: contour points (mouth corners shared) and face markers.

    The inner-lip chains are drawn ``half_gap`` mm above and below the slit, tapering to the corners.
    """
    pts, contours = [], {}
    corner_r, corner_l = MOUTH_CORNERS
    for name, (cpts, closed) in CONTOURS.items():
        ids = []
        cpts = np.array(cpts, dtype=np.float64)
        taper = mouth_profile(cpts[:, 0]) ** 0.25
        if name == "lips_inner_upper":
            cpts[:, 1] += half_gap * taper
        if name == "lips_inner_lower":
            cpts[:, 1] -= half_gap * taper
        for p in cpts:
            ids.append(len(pts))
            pts.append(p)
        contours[name] = {"nodes": ids, "closed": closed}
    # the inner chains run from corner to corner, the corners being those of lips_outer
    cr = contours["lips_outer"]["nodes"][corner_r]
    cl = contours["lips_outer"]["nodes"][corner_l]
    for name in ("lips_inner_upper", "lips_inner_lower"):
        contours[name]["nodes"] = [cr] + contours[name]["nodes"] + [cl]
    markers = {}
    for name, p in FACE_MARKERS.items():
        markers[name] = len(pts)
        pts.append(np.asarray(p, dtype=np.float64))
    return np.asarray(pts), contours, markers


def _slit_polygon(nodes_mm, contours):
    up = contours["lips_inner_upper"]["nodes"]
    lo = contours["lips_inner_lower"]["nodes"]
    return nodes_mm[up + lo[::-1][1:-1]]


def _triangulate(nodes_mm, contours):
    tri = Delaunay(nodes_mm).simplices
    cent = nodes_mm[tri].mean(axis=1)
    slit = MplPath(_slit_polygon(nodes_mm, contours))
    keep = ~slit.contains_points(cent)
    # and no triangle may bridge the slit, touching both lips' inner chains
    upper = np.isin(tri, contours["lips_inner_upper"]["nodes"][1:-1]).any(axis=1)
    lower = np.isin(tri, contours["lips_inner_lower"]["nodes"][1:-1]).any(axis=1)
    keep &= ~(upper & lower)
    tri = tri[keep]
    # counter-clockwise in (s, h)
    cross = _signed_areas(nodes_mm, tri)
    tri[cross < 0] = tri[cross < 0][:, [0, 2, 1]]
    return tri


def _smooth(nodes_mm, tri, movable, iterations=6):
    """Laplacian smoothing of the movable nodes (fill nodes), re-triangulating between passes."""
    p = nodes_mm.copy()
    n = len(p)
    for _ in range(iterations):
        edges = np.concatenate([tri[:, [0, 1]], tri[:, [1, 2]], tri[:, [2, 0]]])
        acc = np.zeros_like(p)
        cnt = np.zeros(n)
        np.add.at(acc, edges[:, 0], p[edges[:, 1]])
        np.add.at(cnt, edges[:, 0], 1)
        np.add.at(acc, edges[:, 1], p[edges[:, 0]])
        np.add.at(cnt, edges[:, 1], 1)
        target = acc / np.maximum(cnt, 1)[:, None]
        p[movable] = 0.5 * p[movable] + 0.5 * target[movable]
        tri = Delaunay(p).simplices
    return p


def min_angles_deg(nodes, tri):
    """Smallest interior angle (degrees) of every triangle."""
    P = nodes[tri]
    out = np.full(len(tri), 180.0)
    for k in range(3):
        a = P[:, (k + 1) % 3] - P[:, k]
        b = P[:, (k + 2) % 3] - P[:, k]
        cosang = np.einsum("ij,ij->i", a, b) / (np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1))
        out = np.minimum(out, np.degrees(np.arccos(np.clip(cosang, -1, 1))))
    return out


def build_generic_mesh(*, seed: int = 544) -> GenericMesh:
    """Build the generic mesh deterministically (544 nodes).

    Fill nodes are laid by a greedy Poisson-disc fill whose spacing is scaled
    by bisection until the node count is the paper's 544, kept out of the
    lips (their vermilion is spanned by the lip contours and markers alone),
    and relaxed.  The mouth is triangulated opened (so that Delaunay keeps
    the lip chains apart), its slit triangles removed, and then closed to
    the generic gap.
    """
    feat_open, contours, markers = _feature_layout(_OPEN_HALF_GAP)
    feat, _, _ = _feature_layout(_SLIT_HALF_GAP)
    dense = np.concatenate([CONTOURS[k][0] for k in ("eye_right", "eye_left", "lips_outer")])
    boundary = _boundary(21)
    fixed = np.concatenate([feat_open, boundary])
    lips = MplPath(CONTOURS["lips_outer"][0])
    lo, hi = 0.6, 1.6
    best = None
    for _ in range(14):
        scale = 0.5 * (lo + hi)
        fill = _poisson_fill(fixed, boundary, dense, scale, np.random.default_rng(seed))
        fill = fill[~lips.contains_points(fill, radius=-3.0) & ~lips.contains_points(fill, radius=3.0)]
        n = len(fixed) + len(fill)
        if best is None or abs(n - _TARGET_NODES) < abs(best[0] - _TARGET_NODES):
            best = (n, fill)
        if n > _TARGET_NODES:
            lo = scale
        elif n < _TARGET_NODES:
            hi = scale
        else:
            break
    fill = best[1]
    nodes_mm = np.concatenate([fixed, fill])
    movable = np.zeros(len(nodes_mm), bool)
    movable[len(fixed):] = True
    tri = _triangulate(nodes_mm, contours)
    nodes_mm = _smooth(nodes_mm, tri, movable)
    tri = _triangulate(nodes_mm, contours)
    nodes_mm[: len(feat)] = feat  # close the mouth to the generic gap, keeping the connectivity
    cross = _signed_areas(nodes_mm, tri)
    if np.any(cross <= 0):
        raise RuntimeError(f"generic mesh: closing the mouth flipped {int((cross <= 0).sum())} triangles")
    unused = np.setdiff1d(np.arange(len(nodes_mm)), tri)
    if unused.size:
        raise RuntimeError(f"generic mesh: nodes {unused.tolist()} belong to no triangle")
    nodes = _to_generic(nodes_mm)
    return GenericMesh(nodes, tri, contours, markers)


def _signed_areas(nodes, tri):
    a, b, c = (nodes[tri[:, k]] for k in range(3))
    return (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
