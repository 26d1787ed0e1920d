"""Geodesic distances along a triangle mesh from a few source vertices (the marker nodes).

:func:`geodesic_distances` measures, from each source to every vertex, the
shortest path along the surface, cut off at a given reach, in one of three
ways (:data:`GEODESIC_METHODS`):

``"dijkstra"`` (the default)
    Dijkstra (scipy) on the mesh's edge graph, with the straight line across
    every pair of neighbouring triangles unfolded flat added to the graph.
    Every path is a real path on the surface, so it never underestimates; on
    a regular grid it overestimates the geodesic by at most about 8 %, on an
    irregular triangulation of the fitted face's resolution (7-8 mm edges)
    by about 2 % on average and up to 14-22 %, on a finer one (1.3 mm) by
    1.8 % and up to 6-7 % (``benchmarks/bench_geodesics.py``).  About 2.5 ms
    for 18 markers within 40 mm on the 544-node face.
``"exact"``
    The Dijkstra distances, then every vertex within the reach straightened
    into a true geodesic by edge flips (potpourri3d's
    ``EdgeFlipGeodesicSolver``, Sharp and Crane 2020): the exact
    polyhedral geodesic (within 0.15 % of a cylinder's or a sphere's, the
    chords' own error), 30-65 times slower than ``"dijkstra"`` on the face
    (60-160 ms) and several hundred times on a 20 000-node mesh.
``"heat"``
    potpourri3d's heat method (``MeshHeatMethodDistanceSolver``, Crane et al.
    2013): smooth, but on meshes as coarse as the face it errs by up to
    20-27 % (3.5 % short on average) and costs 3-5 times ``"dijkstra"``; on
    a fine mesh it is more accurate than Dijkstra (up to 4 %) but 4-8 times
    slower.  Kept for comparison.

The default stays Dijkstra: on meshes of the face's resolution neither
potpourri3d method is more accurate at no more cost (the edge flips are
exact but 30-65 times slower, the heat method is less accurate and 3-5
times slower; the numbers are in the benchmark and the error-field docs).
Along the skin an upper-lip marker is far from the lower lip (the path goes
round the mouth corner) with every method, so an error field spread by
these distances (:mod:`facevis.evaluation.fields`,
:mod:`facevis.evaluation.filter`) does not leak across the mouth slit.
"""

from __future__ import annotations

import numpy as np

from facevis.errors import InputError

__all__ = ["GEODESIC_METHODS", "geodesic_distances"]

#: The ways :func:`geodesic_distances` can measure (see the module docstring).
GEODESIC_METHODS = ("dijkstra", "exact", "heat")


def geodesic_distances(points, triangles, sources, *, limit: float = np.inf, method: str = "dijkstra") -> np.ndarray:
    """Distances along a triangle mesh from ``sources`` to every vertex.

    Parameters
    ----------
    points : array_like, shape (n, 3)
    triangles : array_like of int, shape (t, 3)
    sources : array_like of int, shape (m,)
        Vertex indices (the marker nodes).
    limit : float
        Paths longer than this are not followed (their distance is ``inf``);
        a cut-off at the reach of a window keeps the search local and fast.
    method : {"dijkstra", "exact", "heat"}
        How to measure (:data:`GEODESIC_METHODS`, the module docstring):
        Dijkstra over the edges and unfolded triangle pairs (the default),
        those paths straightened into exact geodesics by potpourri3d's edge
        flips, or potpourri3d's heat method.

    Returns
    -------
    ndarray, shape (n, m)
        Distance (mm) from source ``j`` to vertex ``i``; ``inf`` where the
        vertex is not connected to the source or farther than ``limit``.

    Raises
    ------
    InputError
        Points that are not finite ``(n, 3)``, triangles or sources that do
        not index them, an unknown ``method``, or (``"exact"``) a mesh that
        is not a manifold the edge flips can work on.

    Notes
    -----
    ``"exact"`` straightens the path to every vertex whose straight-line
    distance is within ``limit`` and whose Dijkstra distance is not already
    that straight line, and keeps the shorter of the two (edge flips find a
    locally shortest path, which is the global one except in rare cases);
    vertices whose Dijkstra distance exceeds twice the limit are taken as
    out of reach.  ``"heat"`` solves on the whole mesh and then cuts at
    ``limit``; vertices in another connected component are ``inf``.

    Examples
    --------
    >>> import numpy as np
    >>> pts = np.array([[0.0, 0, 0], [3.0, 0, 0], [3.0, 4.0, 0]])
    >>> geodesic_distances(pts, [[0, 1, 2]], [0]).ravel()
    array([0., 3., 5.])
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import dijkstra

    if method not in GEODESIC_METHODS:
        raise InputError(f"geodesic_distances: unknown method {method!r}; expected one of "
                         f"{', '.join(GEODESIC_METHODS)}")
    p = np.asarray(points, dtype=np.float64)
    tri = np.asarray(triangles, dtype=np.int64)
    src = np.asarray(sources, dtype=np.int64).ravel()
    n = p.shape[0]
    if p.ndim != 2 or p.shape[1] != 3 or not np.isfinite(p).all():
        raise InputError(f"geodesic_distances: points must be finite (n, 3), got shape {p.shape}")
    if tri.ndim != 2 or tri.shape[1] != 3 or (tri.size and (tri.min() < 0 or tri.max() >= n)):
        raise InputError(f"geodesic_distances: triangles must be (t, 3) indices into the {n} points")
    if src.size and (src.min() < 0 or src.max() >= n):
        raise InputError(f"geodesic_distances: source nodes must index the {n} points")
    limit = float(limit)
    i, j, w = _geodesic_edges(p, tri)
    graph = coo_matrix((w, (i, j)), shape=(n, n)).tocsr()
    if src.size == 0:
        return np.empty((n, 0))
    if method == "heat":
        return _heat(p, tri, src, limit, graph)
    reach = limit if method == "dijkstra" else 2.0 * limit
    d = np.ascontiguousarray(dijkstra(graph, directed=False, indices=src, limit=reach).T)
    if method == "exact":
        d = _straightened(p, tri, src, limit, d)
    return d


def _straightened(p: np.ndarray, tri: np.ndarray, src: np.ndarray, limit: float, d0: np.ndarray) -> np.ndarray:
    """The Dijkstra distances ``d0`` with every vertex within ``limit`` replaced by its edge-flip geodesic."""
    import potpourri3d as pp3d

    try:
        solver = pp3d.EdgeFlipGeodesicSolver(p, tri)
    except (RuntimeError, ValueError) as exc:
        raise InputError(f"geodesic_distances: exact geodesics need a manifold, oriented triangle mesh: {exc}") from exc
    d = d0.copy()
    for col, s in enumerate(src):
        straight = np.linalg.norm(p - p[s], axis=1)
        todo = np.nonzero(np.isfinite(d0[:, col]) & (straight <= limit) & (d0[:, col] > straight * (1.0 + 1e-12)))[0]
        for k in todo[todo != s]:
            try:
                path = solver.find_geodesic_path(int(s), int(k))
            except RuntimeError:                                          # coincident vertices and the like
                continue
            length = float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum())
            if length < d[k, col]:
                d[k, col] = length
    d[d > limit] = np.inf
    return d


def _heat(p: np.ndarray, tri: np.ndarray, src: np.ndarray, limit: float, graph) -> np.ndarray:
    """potpourri3d's heat-method distances from each source, cut at ``limit``, ``inf`` off its component."""
    import potpourri3d as pp3d
    from scipy.sparse.csgraph import connected_components

    solver = pp3d.MeshHeatMethodDistanceSolver(p, tri)
    d = np.stack([np.asarray(solver.compute_distance(int(s)), dtype=np.float64) for s in src], axis=1)
    _, label = connected_components(graph, directed=False)
    d = np.where(label[:, None] == label[src][None, :], np.maximum(d, 0.0), np.inf)
    d[~np.isfinite(d) | (d > limit)] = np.inf
    return d


def _geodesic_edges(p: np.ndarray, tri: np.ndarray):
    """The mesh's edges plus, across every interior edge, the straight line of its two unfolded triangles.

    For triangles ``(a, b, c)`` and ``(b, a, d)`` that share the edge
    ``ab``, laid flat into one plane, the segment ``cd`` is a shortest path
    on the surface when it crosses ``ab`` (a convex quadrilateral); it is
    added as an edge of that length.  With these shortcuts Dijkstra's paths
    run in 8 or more directions instead of the 3 of a triangle fan, so they
    overestimate a geodesic by at most about 8 % instead of up to 41 %.
    """
    e = np.concatenate([tri[:, [0, 1]], tri[:, [1, 2]], tri[:, [2, 0]]])
    opp = np.concatenate([tri[:, 2], tri[:, 0], tri[:, 1]])
    key = np.sort(e, axis=1)
    order = np.lexsort((key[:, 1], key[:, 0]))
    key, e, opp = key[order], e[order], opp[order]
    same = np.all(key[1:] == key[:-1], axis=1)
    first = np.nonzero(same)[0]                                       # pairs (first, first + 1) share an edge
    uniq = np.concatenate([[True], ~same])
    edges = key[uniq]
    length = np.linalg.norm(p[edges[:, 0]] - p[edges[:, 1]], axis=1)
    a, b = key[first, 0], key[first, 1]
    c, d = opp[first], opp[first + 1]
    ab = p[b] - p[a]
    lab = np.linalg.norm(ab, axis=1)
    ok = lab > 0
    u = ab / np.where(ok, lab, 1.0)[:, None]

    def planar(q):                                                    # (x along ab, distance from the line ab)
        v = p[q] - p[a]
        x = np.einsum("ij,ij->i", v, u)
        y = np.linalg.norm(v - x[:, None] * u, axis=1)
        return x, y

    xc, yc = planar(c)
    xd, yd = planar(d)
    den = yc + yd
    ok &= (den > 0) & (c != d)
    with np.errstate(invalid="ignore", divide="ignore"):
        xcross = xc + (xd - xc) * yc / den                              # where cd (unfolded) crosses the line ab
    ok &= (xcross > 0) & (xcross < lab)
    short = np.hypot(xd - xc, yd + yc)
    i = np.concatenate([edges[:, 0], c[ok]])
    j = np.concatenate([edges[:, 1], d[ok]])
    w = np.concatenate([length, short[ok]])
    # one weight per node pair, the shortest (a sparse matrix would add duplicates up)
    a_, b_ = np.minimum(i, j), np.maximum(i, j)
    order = np.lexsort((w, b_, a_))
    a_, b_, w = a_[order], b_[order], w[order]
    first = np.concatenate([[True], (a_[1:] != a_[:-1]) | (b_[1:] != b_[:-1])])
    a_, b_, w = a_[first], b_[first], w[first]
    return a_, b_, np.where(w > 0, w, 1e-12)  # csgraph drops explicit zeros: coincident nodes stay joined
