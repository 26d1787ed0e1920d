"""The error field as a VTK algorithm, and geodesic distances along the face.

:class:`MarkerErrorField` is the pipeline layer of :mod:`facevis.evaluation.fields`:
it takes a synthesized mesh (for example the output of
:class:`facevis.kinematics.synthesis.BlendShapes`, which carries ``marker``,
``marker_names`` and the ``time`` of its frame) and the measured markers of
the recording, and adds to a copy of the mesh the point arrays

``error_mm``
    the per-marker distances (synthesized marker node to measured marker),
    spread over the face by :func:`facevis.evaluation.fields.marker_error_field`;
    NaN where no marker reaches (drawn grey),
``error_vector_mm``
    the residual vectors (measured minus synthesized), spread the same way,
``evidence``
    the sum of the Gaussian window weights,

and the field data ``marker_residual_mm`` (one value per marker, NaN where
the marker is missing) and ``time``.  With several frames of markers it
uses the frame nearest the input mesh's ``time``, so it follows
``BlendShapes`` through ParaView's time controls.

Distances
---------
``distance="euclidean"`` (the default) measures straight lines;
``distance="geodesic"`` measures along the mesh: the shortest path over its
edges from each marker node (:func:`geodesic_distances`, Dijkstra on the
edge graph, cut off at the window's reach).  Along the skin an upper-lip
marker is far from the lower lip (the path goes round the mouth corner), so
an error at one lip no longer leaks onto the other across the mouth slit.
Paths over edges zig-zag; with the edges across each pair of neighbouring
triangles (unfolded flat) added to the graph they overestimate the true
geodesic by at most about 8 % (measured on a flat grid in the tests), which
the Gaussian window of 20 mm hardly notices.
"""

from __future__ import annotations

import numpy as np
from vtkmodules.vtkCommonDataModel import vtkPolyData

from facevis.errors import InputError
from facevis.evaluation.fields import METHODS, marker_error_field
from facevis.fit.stage import _Algorithm

__all__ = ["DISTANCES", "MarkerErrorField", "geodesic_distances", "mesh_error_field"]

#: Distance measures of :class:`MarkerErrorField`.
DISTANCES = ("euclidean", "geodesic")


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


def _names(obj, who: str) -> list[str]:
    import pyvista as pv

    mesh = pv.wrap(obj)
    if "marker_names" not in mesh.field_data:
        raise InputError(f"{who}: the input carries no 'marker_names' field data")
    return [str(n) for n in np.asarray(mesh.field_data["marker_names"]).ravel()]


class MarkerErrorField(_Algorithm):
    """Spread the marker residuals of a synthesized mesh over its vertices (a VTK filter).

    Input: a vtkPolyData with the point array ``marker`` (index into its
    field data ``marker_names``, -1 elsewhere) and, for a sequence of
    markers, the field data ``time``.  Set the measured markers with
    :meth:`SetMarkers`; the options with :meth:`SetRadius`, :meth:`SetReach`,
    :meth:`SetMethod`, :meth:`SetPower` and :meth:`SetDistance`.  Output: a
    copy of the input with ``error_mm``, ``error_vector_mm`` and
    ``evidence`` (see the module docstring).  The input is never modified.
    """

    def __init__(self):
        super().__init__(nInputPorts=1, inputType="vtkPolyData", nOutputPorts=1, outputType="vtkPolyData")
        self.radius = 20.0
        self.reach = 2.0
        self.method = "shepard"
        self.power = 2.0
        self.distance = "euclidean"
        self.markers = None  # (times (f,), names [m], positions (f, m, 3))

    def SetRadius(self, radius: float):  # noqa: N802 - VTK's style
        """Width (mm) of the Gaussian window."""
        self._set("radius", float(radius))

    def SetReach(self, reach: float):  # noqa: N802
        """Cut-off of the window, in radii."""
        self._set("reach", float(reach))

    def SetMethod(self, method: str):  # noqa: N802
        """``"shepard"`` (exact at the markers) or ``"gaussian"``."""
        if method not in METHODS:
            raise InputError(f"MarkerErrorField: unknown method {method!r}; expected one of {', '.join(METHODS)}")
        self._set("method", method)

    def SetPower(self, power: float):  # noqa: N802
        """Shepard exponent."""
        self._set("power", float(power))

    def SetDistance(self, distance: str):  # noqa: N802
        """``"euclidean"`` or ``"geodesic"`` (along the mesh's edges)."""
        if distance not in DISTANCES:
            raise InputError(f"MarkerErrorField: unknown distance {distance!r}; expected one of "
                             f"{', '.join(DISTANCES)}")
        self._set("distance", distance)

    def SetMarkers(self, names, positions, times=None):  # noqa: N802
        """Measured markers: ``names`` (m), ``positions`` (m, 3) or (n_frames, m, 3) in the mesh's frame (mm).

        With several frames give their ``times`` (s); the filter uses the
        frame nearest the input mesh's ``time`` field.  NaN marks a missing
        marker.
        """
        names = [str(n) for n in names]
        pos = np.asarray(positions, dtype=np.float64)
        if pos.ndim == 2:
            pos = pos[None]
        if pos.ndim != 3 or pos.shape[1:] != (len(names), 3):
            raise InputError(f"MarkerErrorField: positions have shape {pos.shape}, expected ({len(names)}, 3) or "
                             f"(n_frames, {len(names)}, 3)")
        t = np.zeros(1) if times is None else np.asarray(times, dtype=np.float64).ravel()
        if t.size != pos.shape[0]:
            raise InputError(f"MarkerErrorField: {t.size} times for {pos.shape[0]} frames of markers")
        new = (t.copy(), names, pos.copy())
        old = self.markers
        if (old is None or old[1] != names or not np.array_equal(old[0], new[0])
                or not np.array_equal(old[2], new[2], equal_nan=True)):
            self.markers = new
            self.Modified()

    def _request_data(self, request, inInfo, outInfo):
        import pyvista as pv

        who = "MarkerErrorField"
        src = pv.wrap(vtkPolyData.GetData(inInfo[0]))
        if self.markers is None:
            raise InputError(f"{who}: no measured markers; call SetMarkers")
        if "marker" not in src.point_data:
            raise InputError(f"{who}: the input mesh has no 'marker' point array")
        mesh_names = _names(src, who)
        times, names, positions = self.markers
        if positions.shape[0] > 1:
            if "time" not in src.field_data:
                raise InputError(f"{who}: markers of {positions.shape[0]} frames need the input's 'time' field")
            t = float(np.asarray(src.field_data["time"]).ravel()[0])
            k = int(np.argmin(np.abs(times - t)))
        else:
            k = 0
        missing = [n for n in names if n not in mesh_names]
        if missing:
            raise InputError(f"{who}: markers {', '.join(missing)} have no node on the mesh")
        marker = np.asarray(src.point_data["marker"])
        nodes = np.empty(len(names), dtype=np.int64)
        for j, n in enumerate(names):
            hit = np.nonzero(marker == mesh_names.index(n))[0]
            if hit.size == 0:
                raise InputError(f"{who}: marker {n} has no node on the mesh")
            nodes[j] = hit[0]
        pts = np.asarray(src.points, dtype=np.float64)
        synth = pts[nodes]
        vec = positions[k] - synth
        dist = np.linalg.norm(vec, axis=1)
        distances = None
        if self.distance == "geodesic":
            tri = src if src.is_all_triangles else src.triangulate()
            distances = geodesic_distances(pts, tri.regular_faces, nodes, limit=self.reach * self.radius)
        opts = {"radius": self.radius, "method": self.method, "reach": self.reach, "power": self.power,
                "distances": distances}
        field, evidence = marker_error_field(pts, synth, dist, **opts)
        vfield, _ = marker_error_field(pts, synth, vec, **opts)
        out = src.copy(deep=False)
        out.point_data["error_mm"] = field
        out.point_data["error_vector_mm"] = vfield
        out.point_data["evidence"] = evidence
        out.field_data["marker_residual_mm"] = dist
        if positions.shape[0] > 1 or "time" not in out.field_data:  # one frame of markers keeps the mesh's time
            out.field_data["time"] = np.array([times[k]])
        vtkPolyData.GetData(outInfo).ShallowCopy(out)


def mesh_error_field(mesh, names, positions, *, radius: float = 20.0, reach: float = 2.0, method: str = "shepard",
                     power: float = 2.0, distance: str = "euclidean"):
    """The friendly function: a copy of ``mesh`` with the marker error field of one frame.

    ``mesh`` is a synthesized mesh with ``marker`` and ``marker_names``;
    ``names`` and ``positions`` (m, 3) the measured markers in its frame.
    Returns a :class:`pyvista.PolyData` with ``error_mm``,
    ``error_vector_mm``, ``evidence`` and ``marker_residual_mm``.
    """
    import pyvista as pv

    f = MarkerErrorField()
    f.SetInputDataObject(0, mesh)
    f.SetRadius(radius)
    f.SetReach(reach)
    f.SetMethod(method)
    f.SetPower(power)
    f.SetDistance(distance)
    f.SetMarkers(names, positions)
    f.update()
    return pv.wrap(f.GetOutputDataObject(0))
