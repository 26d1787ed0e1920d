"""Geodesic distances along a triangle mesh: the shortest paths over its edges, and across its flat quads.

:func:`geodesic_distances` runs Dijkstra on the mesh's edge graph from a
few source vertices (the marker nodes), cut off at a given reach.  Paths
over edges zig-zag; with the edges across each pair of neighbouring
triangles (unfolded flat) added to the graph they overestimate the true
geodesic by at most about 8 % (measured on a flat grid in the tests).
Along the skin an upper-lip marker is far from the lower lip (the path goes
round the mouth corner), so an error field spread by these distances
(:mod:`facevis.evaluation.fields`, :mod:`facevis.evaluation.filter`) does
not leak across the mouth slit.
"""

from __future__ import annotations

import numpy as np

from facevis.errors import InputError

__all__ = ["geodesic_distances"]


def geodesic_distances(points, triangles, sources, *, limit: float = np.inf) -> np.ndarray:
    """Shortest-path distances along a triangle mesh's edges from ``sources`` to every vertex.

    Parameters
    ----------
    points : array_like, shape (n, 3)
    triangles : array_like of int, shape (t, 3)
    sources : array_like of int, shape (m,)
        Vertex indices (the marker nodes).
    limit : float
        Paths longer than this are not followed (their distance is ``inf``);
        a cut-off at the reach of a window keeps the search local and fast.

    Returns
    -------
    ndarray, shape (n, m)
        Distance (mm) from source ``j`` to vertex ``i``; ``inf`` where the
        vertex is not connected to the source or farther than ``limit``.

    Examples
    --------
    >>> import numpy as np
    >>> pts = np.array([[0.0, 0, 0], [3.0, 0, 0], [3.0, 4.0, 0]])
    >>> geodesic_distances(pts, [[0, 1, 2]], [0]).ravel()
    array([0., 3., 5.])
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import dijkstra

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
    i, j, w = _geodesic_edges(p, tri)
    graph = coo_matrix((w, (i, j)), shape=(n, n)).tocsr()
    if src.size == 0:
        return np.empty((n, 0))
    d = dijkstra(graph, directed=False, indices=src, limit=float(limit))
    return np.ascontiguousarray(d.T)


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
