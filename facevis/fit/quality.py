"""How well a fitted mesh matches its scan, independent of how the fit was made.

A *fitted mesh* (the output of :mod:`facevis.fit.stage`) is a triangle
:class:`pyvista.PolyData` in the Cartesian frame of its scan
(:mod:`facevis.conventions`) with point data ``theta`` (rad) and ``height``
(mm), the node's place in the scan's (theta, height) plane, ``radius`` (mm),
``in_void`` (uint8), ``feature_id`` and ``marker`` (int, -1 for none), and
field data ``marker_names``.  Its triangles are counter-clockwise in the
(theta, height) plane drawn with theta increasing to the right and height
up.  Because x = r sin(theta) *decreases* with theta on the face, that
winding makes the 3-D triangle normals point toward the cylinder axis;
the distance functions here therefore orient the mesh themselves (normals
away from the axis) and never rely on the winding.

This module measures, over the *face region* (the valid scan samples that
fall inside a triangle of the fitted mesh in (theta, height), so the open
mouth between the lips is left out):

- the signed distance of the scan to the fitted mesh, positive where the
  scan lies outside the mesh (in front of it, away from the axis), with
  libigl's ``signed_distance`` (:func:`scan_to_mesh_distance`; VTK's
  implicit distance gives the same values, ``method="vtk"``) and, as a
  cross-check, with pymeshlab's Hausdorff filter
  (:func:`hausdorff_pymeshlab`);
- the triangles: flipped in (theta, height), smallest angles, degenerate
  (:func:`triangle_quality`);
- the nodes that landed in a void, and the error of the marker nodes
  against known marker positions (:func:`fit_report`).

Nothing here renders; the figures are in :mod:`facevis.render.fit`.
"""

from __future__ import annotations

import contextlib
import logging
import math

import numpy as np

from facevis.conventions import cylindrical_to_cartesian
from facevis.errors import InputError
from facevis.fit.generic import marker_nodes, mesh_marker_names
from facevis.io.scan import CylindricalScan

__all__ = [
    "DISTANCE_METHODS",
    "THETA_SCALE_MM",
    "distance_statistics",
    "face_region",
    "fit_report",
    "format_report_table",
    "hausdorff_pymeshlab",
    "scan_to_mesh_distance",
    "subsampled_scan_mesh",
    "triangle_quality",
    "triangles_cover_grid",
]

log = logging.getLogger(__name__)

#: Millimetres per radian of theta used to measure angles in the (theta, height)
#: plane: about the radius of a face, so the plane is roughly isometric to it.
THETA_SCALE_MM = 90.0

#: The libraries :func:`scan_to_mesh_distance` can measure with: ``"libigl"`` (the default, the fastest:
#: ``benchmarks/bench_distance.py``) and ``"vtk"`` (the same values, a cross-check).
DISTANCE_METHODS = ("libigl", "vtk")


# ---------------------------------------------------------------------------------------------
# input checks


def _as_polydata(mesh, what: str = "fitted mesh"):
    """``mesh`` as a :class:`pyvista.PolyData` (a bare ``vtkPolyData`` is wrapped, not copied)."""
    import pyvista as pv

    if isinstance(mesh, pv.PolyData):
        return mesh
    if hasattr(mesh, "IsA") and mesh.IsA("vtkPolyData"):
        return pv.wrap(mesh)
    raise InputError(f"{what}: expected a pyvista.PolyData, got {type(mesh).__name__}")


def _triangles(mesh, what: str = "fitted mesh") -> np.ndarray:
    """The ``(n, 3)`` int64 triangles of a PolyData, refusing other cells."""
    mesh = _as_polydata(mesh, what)
    n_polys = mesh.GetNumberOfPolys()
    if mesh.n_cells == 0 or n_polys == 0:
        raise InputError(f"{what}: the mesh has no triangles")
    if mesh.n_cells != n_polys or not mesh.is_all_triangles:
        raise InputError(f"{what}: the mesh must hold triangles only ({mesh.n_cells} cells, {n_polys} polygons)")
    return np.asarray(mesh.regular_faces, dtype=np.int64)


def _point_array(mesh, name: str, what: str = "fitted mesh") -> np.ndarray:
    if name not in mesh.point_data:
        have = ", ".join(mesh.point_data.keys()) or "none"
        raise InputError(f"{what}: point data {name!r} is missing (has: {have})")
    return np.asarray(mesh.point_data[name])


def _theta_height(mesh, what: str = "fitted mesh") -> tuple[np.ndarray, np.ndarray]:
    theta = np.asarray(_point_array(mesh, "theta", what), dtype=np.float64)
    height = np.asarray(_point_array(mesh, "height", what), dtype=np.float64)
    if theta.ndim != 1 or height.ndim != 1:
        raise InputError(f"{what}: point data 'theta' and 'height' must have one component")
    if not (np.all(np.isfinite(theta)) and np.all(np.isfinite(height))):
        raise InputError(f"{what}: point data 'theta'/'height' hold NaN or infinite values")
    return theta, height


def _as_points(points, what: str = "points") -> np.ndarray:
    if hasattr(points, "points") and not isinstance(points, np.ndarray):
        points = points.points
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise InputError(f"{what}: expected an (n, 3) array, got shape {p.shape}")
    if not np.all(np.isfinite(p)):
        raise InputError(f"{what}: {int(np.count_nonzero(~np.isfinite(p).all(axis=1)))} points are NaN or infinite")
    return p


# ---------------------------------------------------------------------------------------------
# the face region


def _signed_areas_2d(u: np.ndarray, v: np.ndarray, tris: np.ndarray) -> np.ndarray:
    """Twice the signed area of every triangle in the (u, v) plane (> 0: counter-clockwise)."""
    u0, u1, u2 = u[tris[:, 0]], u[tris[:, 1]], u[tris[:, 2]]
    v0, v1, v2 = v[tris[:, 0]], v[tris[:, 1]], v[tris[:, 2]]
    return (u1 - u0) * (v2 - v0) - (u2 - u0) * (v1 - v0)


def triangles_cover_grid(u: np.ndarray, v: np.ndarray, tris: np.ndarray, shape: tuple[int, int], *,
                         wrap_u: bool = False, eps: float = 1e-9) -> np.ndarray:
    """Grid nodes covered by triangles given in grid-index coordinates (kernel).

    Parameters
    ----------
    u, v : ndarray, shape (n_points,)
        Vertex positions in fractional grid indices (``u`` along axis 0,
        ``v`` along axis 1).
    tris : ndarray of int, shape (n_triangles, 3)
    shape : tuple of int
        The grid shape ``(nu, nv)``.
    wrap_u : bool
        Axis 0 is periodic (a scan that closes the circle): index ``k``
        stands for ``k mod nu``.
    eps : float
        Barycentric tolerance, so nodes on an edge shared by two triangles
        are always covered.

    Returns
    -------
    ndarray of bool, shape ``shape``
        True at every integer node ``(i, j)`` inside (or on the border of) at
        least one non-degenerate triangle, whatever its orientation.
    """
    nu, nv = shape
    covered = np.zeros(shape, dtype=bool)
    if len(tris) == 0:
        return covered
    tris = np.asarray(tris, dtype=np.int64)
    us = [np.asarray(u, dtype=np.float64)[tris[:, k]] for k in range(3)]       # per corner: (m,) arrays
    vs = [np.asarray(v, dtype=np.float64)[tris[:, k]] for k in range(3)]
    umin, umax = np.minimum(np.minimum(us[0], us[1]), us[2]), np.maximum(np.maximum(us[0], us[1]), us[2])
    vmin, vmax = np.minimum(np.minimum(vs[0], vs[1]), vs[2]), np.maximum(np.maximum(vs[0], vs[1]), vs[2])
    twice = (us[1] - us[0]) * (vs[2] - vs[0]) - (us[2] - us[0]) * (vs[1] - vs[0])
    keep = np.nonzero(np.abs(twice) > eps * np.maximum((umax - umin) * (vmax - vmin), 1e-300))[0]
    us, vs, umin, umax = [a[keep] for a in us], [a[keep] for a in vs], umin[keep], umax[keep]
    # scanlines: every (triangle, grid column i) pair of the triangles' u ranges ...
    i0, i1 = np.ceil(umin - eps).astype(np.int64), np.floor(umax + eps).astype(np.int64)
    count = np.maximum(i1 - i0 + 1, 0)
    total = int(count.sum())
    if total == 0:
        return covered
    tri_of = np.repeat(np.arange(len(count)), count)
    ii = i0[tri_of] + np.arange(total) - np.repeat(np.cumsum(count) - count, count)
    x = ii.astype(np.float64)
    # ... and the interval [lo, hi] of v where the column line u = i crosses the triangle (its three edges)
    lo = np.full(total, np.inf)
    hi = np.full(total, -np.inf)
    for a, b in ((0, 1), (1, 2), (2, 0)):
        du_t = us[b] - us[a]
        # an edge along the column (|du| <= eps) gives its first end only: the other end comes from the next edge
        slope_t = (vs[b] - vs[a]) / np.where(np.abs(du_t) <= eps, np.inf, du_t)
        elo_t, ehi_t = np.minimum(us[a], us[b]) - eps, np.maximum(us[a], us[b]) + eps
        vlo_t, vhi_t = np.minimum(vs[a], vs[b]), np.maximum(vs[a], vs[b])
        # v on the edge at u = x, kept within the edge's own v range (x may be eps beyond its end)
        at = np.clip(vs[a][tri_of] + (x - us[a][tri_of]) * slope_t[tri_of], vlo_t[tri_of], vhi_t[tri_of])
        miss = np.where((x >= elo_t[tri_of]) & (x <= ehi_t[tri_of]), 0.0, np.inf)    # the column misses the edge
        lo = np.minimum(lo, at + miss)
        hi = np.maximum(hi, at - miss)
    j0 = np.ceil(lo - eps)
    j1 = np.floor(hi + eps)
    if wrap_u:
        ii = np.mod(ii, nu)
    ok = (j1 >= j0) & (ii >= 0) & (ii < nu) & (j1 >= 0) & (j0 <= nv - 1)
    ii, j0, j1 = ii[ok], np.maximum(j0[ok], 0).astype(np.int64), np.minimum(j1[ok], nv - 1).astype(np.int64)
    if ii.size == 0:
        return covered
    # mark the runs j0..j1 of each column: +1 at the start, -1 past the end, and a running sum along v,
    # within the bounding box of the runs
    a0, a1, b0 = int(ii.min()), int(ii.max()) + 1, int(j0.min())
    width = int(j1.max()) + 2 - b0
    rows = (ii - a0) * width
    size = (a1 - a0) * width
    edges = np.bincount(rows + (j0 - b0), minlength=size) - np.bincount(rows + (j1 + 1 - b0), minlength=size)
    covered[a0:a1, b0:b0 + width - 1] = np.cumsum(edges.reshape(a1 - a0, width), axis=1)[:, :width - 1] > 0
    return covered


def face_region(scan: CylindricalScan, fitted) -> np.ndarray:
    """The valid scan samples that lie inside a triangle of the fitted mesh in (theta, height).

    Parameters
    ----------
    scan : CylindricalScan
    fitted : pyvista.PolyData
        A fitted mesh with point data ``theta`` and ``height`` (see the
        module docstring).

    Returns
    -------
    ndarray of bool, shape (nlg, nlt)
        True where the sample is valid and its (theta, height) is inside, or
        on the border of, a triangle of the mesh.  Holes of the mesh (the
        mouth opening between the lips) are left out.  Theta wraps around
        the circle when the scan covers it.

    Raises
    ------
    InputError
        The mesh is not a triangle mesh or lacks ``theta``/``height``.

    Examples
    --------
    >>> import numpy as np, pyvista as pv
    >>> from facevis import CylindricalScan
    >>> scan = CylindricalScan(np.full((8, 8), 100.0), lgincr=0.1, ltincr=1.0)
    >>> mesh = pv.PolyData.from_regular_faces(np.zeros((3, 3)), [[0, 1, 2]])
    >>> mesh.point_data["theta"] = [0.1, 0.5, 0.1]     # lg 1..5
    >>> mesh.point_data["height"] = [-3.0, -3.0, 1.0]  # lt 1..5 (height = lt - 4)
    >>> int(face_region(scan, mesh).sum())             # the samples of a right triangle
    15
    """
    fitted = _as_polydata(fitted)
    tris = _triangles(fitted)
    theta, height = _theta_height(fitted)
    from facevis.io.scans import covers_full_circle

    u = theta / scan.lgincr
    v = height / scan.ltincr + scan.nlt // 2
    wrap = covers_full_circle(scan.nlg, scan.lgincr)
    covered = triangles_cover_grid(u, v, tris, (scan.nlg, scan.nlt), wrap_u=wrap)
    return covered & scan.valid


# ---------------------------------------------------------------------------------------------
# distances


def _outward_triangles(mesh) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The mesh's points, its triangles wound so that their normals point away from the y axis, and those normals.

    New arrays: ``(n, 3)`` float64 points, ``(t, 3)`` int64 triangles (reversed when most of the
    area faces the axis) and ``(t, 3)`` unit normals (zero for a degenerate triangle).
    """
    mesh = _as_polydata(mesh, "mesh")
    tris = _triangles(mesh, "mesh")
    pts = np.array(mesh.points, dtype=np.float64)
    p0, p1, p2 = pts[tris[:, 0]], pts[tris[:, 1]], pts[tris[:, 2]]
    fn = np.cross(p1 - p0, p2 - p0)                          # twice the area times the unit normal
    centre = (p0 + p1 + p2) / 3.0
    radial = centre * np.array([1.0, 0.0, 1.0])
    if float(np.einsum("ij,ij->", fn, radial)) < 0.0:         # wound toward the axis: reverse
        tris = np.ascontiguousarray(tris[:, [0, 2, 1]])
        fn = -fn
    norm = np.linalg.norm(fn, axis=1)
    unit = fn / np.where(norm > 0, norm, 1.0)[:, None]
    return pts, tris, unit


def _outward_polydata(mesh):
    """A new vtkPolyData of the mesh's triangles, wound and with cell normals pointing away from the y axis."""
    import pyvista as pv

    pts, tris, unit = _outward_triangles(mesh)
    out = pv.PolyData.from_regular_faces(pts, tris)
    out.cell_data["Normals"] = unit
    out.cell_data.active_normals_name = "Normals"
    return out


@contextlib.contextmanager
def _smp_backend(name: str | None):
    """Run VTK's SMP loops on backend ``name`` (if VTK has it) inside the block, then restore the previous one."""
    from vtkmodules.vtkCommonCore import vtkSMPTools

    before = vtkSMPTools.GetBackend()
    if name is None or name == before:
        yield
        return
    changed = vtkSMPTools.SetBackend(name) and vtkSMPTools.GetBackend() == name
    try:
        yield
    finally:
        if changed:
            vtkSMPTools.SetBackend(before)


def scan_to_mesh_distance(points, mesh, *, signed: bool = True, method: str = "libigl",
                          threads: bool = True) -> np.ndarray:
    """Distance of points to the surface of a mesh, with libigl (or VTK).

    Parameters
    ----------
    points : array_like, shape (n, 3), or pyvista.DataSet
        Points (mm) in the mesh's frame, typically the scan samples of the
        face region.
    mesh : pyvista.PolyData
        A triangle mesh around the y axis (a fitted mesh, or any mesh in a
        scan's frame).
    signed : bool
        Keep the sign: positive where a point lies outside the mesh (in
        front of it along the normal that points away from the cylinder
        axis), negative behind it.  Else the absolute distance.
    method : {"libigl", "vtk"}
        The library that measures (:data:`DISTANCE_METHODS`): libigl's
        ``signed_distance`` (the default, 1.5-3 times faster) or VTK's
        ``vtkImplicitPolyDataDistance``.  Both give the exact distance to
        the closest point of the triangles, signed by the angle-weighted
        pseudo-normal there; they agree to about 1e-13 mm
        (``benchmarks/bench_distance.py``).
    threads : bool
        ``"vtk"`` only: evaluate on all cores (VTK's ``STDThread`` SMP
        backend, chosen for the call and restored after it), else on VTK's
        current backend.  libigl always runs on its own thread pool (all
        cores, or ``IGL_NUM_THREADS``).

    Returns
    -------
    ndarray, shape (n,), float64
        Distances in mm.

    Raises
    ------
    InputError
        The points are not finite ``(n, 3)``, the mesh is not a triangle
        :class:`pyvista.PolyData`, or ``method`` is unknown.

    Notes
    -----
    The mesh is first wound so that its normals point away from the y axis
    (the triangles' winding is reversed when most of the area faces the
    axis), so the sign does not depend on how the mesh was wound.
    ``"libigl"``: ``igl.signed_distance(points, V, F,
    SIGNED_DISTANCE_TYPE_PSEUDONORMAL)`` (an AABB tree, then the
    pseudo-normal of the closest face, edge or vertex; Baerentzen and
    Aanaes 2005), ``SIGNED_DISTANCE_TYPE_UNSIGNED`` when ``signed`` is
    false.  ``"vtk"``: :class:`vtkImplicitPolyDataDistance` over all points
    in one call (``FunctionValue`` on a ``vtkDoubleArray``), with cell
    normals on the oriented mesh.  On a point that lies on the mesh
    (``|d|`` about 1e-14 mm) the two may give opposite signs.  Neither
    input is modified.

    Examples
    --------
    >>> import pyvista as pv
    >>> square = pv.Plane(center=(0, 0, 100), direction=(0, 0, 1), i_size=10, j_size=10).triangulate()
    >>> scan_to_mesh_distance([[0, 0, 100.5], [1, 1, 99.0]], square).round(6)
    array([ 0.5, -1. ])
    >>> scan_to_mesh_distance([[0, 0, 100.5], [1, 1, 99.0]], square, method="vtk").round(6)
    array([ 0.5, -1. ])
    """
    if method not in DISTANCE_METHODS:
        raise InputError(f"scan_to_mesh_distance: unknown method {method!r}; expected one of "
                         f"{', '.join(DISTANCE_METHODS)}")
    p = _as_points(points)
    if method == "vtk":
        return _vtk_distance(p, mesh, signed=signed, threads=threads)
    import igl

    pts, tris, _ = _outward_triangles(mesh)
    if len(p) == 0:
        return np.empty(0, dtype=np.float64)
    kind = igl.SIGNED_DISTANCE_TYPE_PSEUDONORMAL if signed else igl.SIGNED_DISTANCE_TYPE_UNSIGNED
    d = igl.signed_distance(np.ascontiguousarray(p), pts, tris, kind)[0]
    return np.asarray(d, dtype=np.float64)


def _vtk_distance(p: np.ndarray, mesh, *, signed: bool, threads: bool) -> np.ndarray:
    """:func:`scan_to_mesh_distance` with ``vtkImplicitPolyDataDistance`` (checked points ``p``)."""
    from vtkmodules.util.numpy_support import numpy_to_vtk, vtk_to_numpy
    from vtkmodules.vtkCommonCore import vtkDoubleArray
    from vtkmodules.vtkFiltersCore import vtkImplicitPolyDataDistance

    surface = _outward_polydata(mesh)
    if len(p) == 0:
        return np.empty(0, dtype=np.float64)
    implicit = vtkImplicitPolyDataDistance()
    implicit.SetInput(surface)
    src = numpy_to_vtk(np.ascontiguousarray(p), deep=True)
    out = vtkDoubleArray()
    out.SetNumberOfComponents(1)
    out.SetNumberOfTuples(len(p))
    with _smp_backend("STDThread" if threads else None):
        implicit.FunctionValue(src, out)
    d = vtk_to_numpy(out).astype(np.float64, copy=True)
    return d if signed else np.abs(d)


def hausdorff_pymeshlab(points, mesh) -> dict:
    """Scan-to-mesh distances through pymeshlab's Hausdorff filter (a cross-check).

    Parameters
    ----------
    points : array_like, shape (n, 3), or pyvista.DataSet
        The sampled points (a point cloud; every point is a sample).
    mesh : pyvista.PolyData
        The target triangle mesh.

    Returns
    -------
    dict
        ``rms``, ``mean``, ``max``, ``min`` (mm, unsigned, as pymeshlab
        reports them), ``n_samples`` (int) and ``distances`` (ndarray
        ``(n,)`` of the per-point distances in the order of ``points``, from
        the filter's saved samples; None if pymeshlab did not give them
        back one per point).

    Notes
    -----
    ``get_hausdorff_distance(sampledmesh=points, targetmesh=mesh,
    samplevert=True, sampleedge=False, sampleface=False, samplenum=n)``
    with ``maxdist`` set beyond the bounding box diagonal, so no point is
    dropped.  On face scans the values agree with the unsigned
    :func:`scan_to_mesh_distance` to 1e-7 mm or better (4e-14 mm on the
    fitted face).
    """
    import pymeshlab

    p = _as_points(points)
    if len(p) == 0:
        raise InputError("hausdorff_pymeshlab: no points")
    mesh = _as_polydata(mesh, "mesh")
    tris = _triangles(mesh, "mesh")
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=p), "points")
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=np.asarray(mesh.points, dtype=np.float64), face_matrix=tris), "mesh")
    both = np.vstack([p, np.asarray(mesh.points)])
    diag = float(np.linalg.norm(np.ptp(both, axis=0)))
    res = ms.get_hausdorff_distance(sampledmesh=0, targetmesh=1, savesample=True, samplevert=True,
                                    sampleedge=False, samplefauxedge=False, sampleface=False,
                                    samplenum=len(p), maxdist=pymeshlab.PureValue(2.0 * diag + 1.0))
    distances = None
    # savesample adds two layers, the closest points and the samples themselves, each holding the
    # distance as vertex scalar; take the layer whose vertices are the input points, in order
    for k in range(ms.mesh_number() - 1, 1, -1):
        layer = ms.mesh(k)
        if (layer.vertex_number() == len(p) and layer.has_vertex_scalar()
                and np.allclose(layer.vertex_matrix(), p, rtol=0.0, atol=1e-6 * max(diag, 1.0))):
            distances = np.asarray(layer.vertex_scalar_array(), dtype=np.float64).copy()
            break
    return {"rms": float(res["RMS"]), "mean": float(res["mean"]), "max": float(res["max"]),
            "min": float(res["min"]), "n_samples": int(res["n_samples"]), "distances": distances}


def distance_statistics(d) -> dict:
    """Summary statistics of signed distances (kernel).

    Parameters
    ----------
    d : array_like, shape (n,)
        Signed distances in mm.

    Returns
    -------
    dict
        ``n_samples``, ``rms``, ``mean`` (signed), ``mean_abs``, ``p95``
        (95th percentile of ``|d|``), ``max`` (of ``|d|``), ``min_signed``,
        ``max_signed``; plain floats (None for no samples).

    Examples
    --------
    >>> distance_statistics([0.5, -0.5, 1.0])["rms"] == (1.5 / 3) ** 0.5
    True
    """
    d = np.asarray(d, dtype=np.float64).ravel()
    if d.size == 0:
        return {"n_samples": 0, "rms": None, "mean": None, "mean_abs": None, "p95": None, "max": None,
                "min_signed": None, "max_signed": None}
    a = np.abs(d)
    return {"n_samples": int(d.size), "rms": float(np.sqrt(np.mean(d * d))), "mean": float(d.mean()),
            "mean_abs": float(a.mean()), "p95": float(np.percentile(a, 95.0)), "max": float(a.max()),
            "min_signed": float(d.min()), "max_signed": float(d.max())}


# ---------------------------------------------------------------------------------------------
# triangles


def _triangle_measures(p0, p1, p2) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Twice the area, the smallest interior angle (degrees) and the longest edge of triangles ``(m, 2 or 3)``.

    The smallest angle is the one opposite the shortest edge: ``atan2(2 area, u . v)`` with
    ``u . v`` from the law of cosines, ``(|u|^2 + |v|^2 - |shortest|^2) / 2`` (accurate for thin
    triangles too, the area is computed directly); 0 for a triangle with a zero-length edge.
    """
    u, v, w = p1 - p0, p2 - p0, p2 - p1
    l0 = np.einsum("ij,ij->i", w, w)                                  # squared edge lengths
    l1 = np.einsum("ij,ij->i", v, v)
    l2 = np.einsum("ij,ij->i", u, u)
    if u.shape[1] == 2:
        twice = np.abs(u[:, 0] * v[:, 1] - u[:, 1] * v[:, 0])
    else:
        cx = u[:, 1] * v[:, 2] - u[:, 2] * v[:, 1]
        cy = u[:, 2] * v[:, 0] - u[:, 0] * v[:, 2]
        cz = u[:, 0] * v[:, 1] - u[:, 1] * v[:, 0]
        twice = np.sqrt(cx * cx + cy * cy + cz * cz)
    shortest = np.minimum(np.minimum(l0, l1), l2)
    angle = np.degrees(np.arctan2(twice, 0.5 * (l0 + l1 + l2) - shortest))
    return twice, angle, np.sqrt(np.maximum(np.maximum(l0, l1), l2))


def triangle_quality(fitted, *, theta_scale: float = THETA_SCALE_MM, degenerate_tol: float = 1e-6) -> dict:
    """Flipped, thin and degenerate triangles of a fitted mesh.

    Parameters
    ----------
    fitted : pyvista.PolyData
        A fitted mesh with point data ``theta`` and ``height``.
    theta_scale : float
        Millimetres per radian of theta for the angles in the (theta, height)
        plane (a face radius: :data:`THETA_SCALE_MM`).
    degenerate_tol : float
        A triangle is degenerate when twice its 3-D area is at most this
        fraction of its longest edge squared (height / base below the
        tolerance), or when it repeats a node.

    Returns
    -------
    dict
        ``n_triangles``; ``n_flipped`` and ``flipped_ids``: triangles whose
        signed area in the (theta, height) plane (theta to the right,
        height up) is <= 0, i.e. not counter-clockwise, which a good fit
        never has; ``min_angle_plane_deg`` (in the ``(theta *
        theta_scale, height)`` plane) and ``min_angle_3d_deg``, with the
        ids of the triangles they belong to; ``n_degenerate`` and
        ``degenerate_ids``.

    Examples
    --------
    >>> import numpy as np, pyvista as pv
    >>> mesh = pv.PolyData.from_regular_faces(np.array([[0, 0, 100.0], [-10, 0, 100], [0, 10, 100]]), [[0, 1, 2]])
    >>> mesh.point_data["theta"] = [np.pi, np.pi + 0.1, np.pi]
    >>> mesh.point_data["height"] = [0.0, 0.0, 10.0]
    >>> q = triangle_quality(mesh)
    >>> q["n_flipped"], round(q["min_angle_3d_deg"], 6)
    (0, 45.0)
    """
    fitted = _as_polydata(fitted)
    tris = _triangles(fitted)
    theta, height = _theta_height(fitted)
    twice = _signed_areas_2d(theta, height, tris)
    flipped = np.nonzero(twice <= 0.0)[0]
    plane = np.stack([theta * theta_scale, height], axis=1)
    _, ang2, _ = _triangle_measures(plane[tris[:, 0]], plane[tris[:, 1]], plane[tris[:, 2]])
    pts = np.asarray(fitted.points, dtype=np.float64)
    area2, ang3, longest = _triangle_measures(pts[tris[:, 0]], pts[tris[:, 1]], pts[tris[:, 2]])
    repeated = (tris[:, 0] == tris[:, 1]) | (tris[:, 1] == tris[:, 2]) | (tris[:, 2] == tris[:, 0])
    degenerate = np.nonzero(repeated | (area2 <= degenerate_tol * longest**2))[0]
    k2, k3 = int(np.argmin(ang2)), int(np.argmin(ang3))
    return {
        "n_triangles": int(len(tris)),
        "n_flipped": int(flipped.size),
        "flipped_ids": [int(i) for i in flipped],
        "min_angle_plane_deg": float(ang2[k2]),
        "min_angle_plane_id": k2,
        "min_angle_3d_deg": float(ang3[k3]),
        "min_angle_3d_id": k3,
        "theta_scale_mm": float(theta_scale),
        "n_degenerate": int(degenerate.size),
        "degenerate_ids": [int(i) for i in degenerate],
    }


# ---------------------------------------------------------------------------------------------
# the report


def _marker_errors(fitted, true_markers: dict) -> dict:
    _point_array(fitted, "marker")
    names = mesh_marker_names(fitted, who="fitted mesh")
    found = marker_nodes(fitted, names, missing="skip", who="fitted mesh")
    pts = np.asarray(fitted.points, dtype=np.float64)
    per, matched = {}, []
    nodes = np.sort(found[found >= 0])                                # in node order, as the report lists them
    unknown = []
    for node in nodes:
        name = names[int(np.flatnonzero(found == node)[0])]
        if name not in true_markers:
            unknown.append(name)
            continue
        truth = np.asarray(true_markers[name], dtype=np.float64).reshape(-1)
        if truth.shape != (3,) or not np.all(np.isfinite(truth)):
            raise InputError(f"true marker {name!r}: expected a finite (x, y, z), got {true_markers[name]!r}")
        offset = pts[node] - truth
        err = float(np.linalg.norm(offset))
        per[name] = {"node": int(node), "error_mm": err, "offset_mm": [float(v) for v in offset]}
        matched.append(err)
    if not matched:
        raise InputError(f"fitted mesh: none of its marker nodes ({len(nodes)}, names "
                         f"{sorted(set(names))[:5]}...) matches a true marker ({sorted(true_markers)[:5]}...)")
    errs = np.array(matched)
    return {
        "n_markers": int(errs.size),
        "rms_mm": float(np.sqrt(np.mean(errs**2))),
        "mean_mm": float(errs.mean()),
        "max_mm": float(errs.max()),
        "per_marker": per,
        "not_in_truth": sorted(set(unknown)),
        "not_on_mesh": sorted(set(true_markers) - set(per) - set(unknown)),
    }


def fit_report(scan: CylindricalScan, fitted, *, true_markers: dict | None = None, crosscheck: bool = True,
               marks=None) -> dict:
    """The fit quality of one fitted mesh against its scan, as a JSON-ready dict.

    Parameters
    ----------
    scan : CylindricalScan
        The scan the mesh was fitted to.
    fitted : pyvista.PolyData
        The fitted mesh (see the module docstring).
    true_markers : dict of str to (3,) array_like, optional
        Known marker positions in the scan's frame (on the digital speaker:
        ``truth[shape]["markers"][name]["xyz"]`` of ``truth/scans.json``);
        the marker nodes of the mesh, matched by ``marker_names``, are
        measured against them.
    crosscheck : bool
        Also measure the distances with pymeshlab (:func:`hausdorff_pymeshlab`).
    marks : facevis.fit.marks.Marks, optional
        The marks the mesh was fitted to; their low-confidence points are
        listed (``low_confidence``), for a person to check.

    Returns
    -------
    dict
        ``scan`` (name), ``n_nodes``, ``n_triangles``;
        ``face_region``: ``n_samples``, ``theta_range_deg``,
        ``height_range_mm``;
        ``distance``: :func:`distance_statistics` of the signed
        scan-to-mesh distances over the face region (mm; positive where
        the scan lies outside the mesh);
        ``triangles``: :func:`triangle_quality`;
        ``void``: ``n_nodes`` and ``node_ids`` of the nodes with
        ``in_void`` set (None when the mesh has no ``in_void``);
        ``markers``: per marker ``node``, ``error_mm`` and ``offset_mm``
        (mesh minus truth), their ``rms_mm``, ``mean_mm``, ``max_mm``, and
        the names found on one side only (None without ``true_markers``);
        ``crosscheck``: pymeshlab's ``rms``, ``mean``, ``max``,
        ``n_samples``, the unsigned ``rms``, ``mean``, ``max`` of the
        distances above (``libigl``) beside them, their differences
        ``rms_diff``, ``mean_diff``, ``max_diff`` (libigl minus pymeshlab)
        and ``max_abs_point_diff`` (None when pymeshlab gave no per-point
        values); None without ``crosscheck``;
        ``low_confidence``: ``threshold`` (:data:`facevis.fit.marks.LOW_CONFIDENCE`),
        ``n_points`` and ``points`` (:meth:`Marks.low_confidence
        <facevis.fit.marks.Marks.low_confidence>`: contour and index or
        marker, confidence, ``at`` [theta, height]) of the marks' points below
        it; None without ``marks``.  The fit itself does not use confidences.

    Raises
    ------
    InputError
        The mesh lacks ``theta``/``height`` (or ``marker``/``marker_names``
        when ``true_markers`` is given), is not a triangle mesh, or covers
        no valid scan sample.

    Notes
    -----
    The distances are :func:`scan_to_mesh_distance` (libigl).  Without the
    cross-check the whole report takes less time than pymeshlab's Hausdorff
    filter alone on the same pair, on a quiet machine
    (``benchmarks/bench_distance.py``, docs: fit quality).
    """
    fitted = _as_polydata(fitted)
    region = face_region(scan, fitted)
    n = int(np.count_nonzero(region))
    if n == 0:
        raise InputError(f"scan {scan.name!r}: empty face region: no valid scan sample lies inside the "
                         f"fitted mesh in (theta, height)")
    lg, lt = np.nonzero(region)
    points = cylindrical_to_cartesian(scan.theta[lg], scan.height[lt], np.asarray(scan.radius)[lg, lt])
    d = scan_to_mesh_distance(points, fitted)
    quality = triangle_quality(fitted)
    void = None
    if "in_void" in fitted.point_data:
        ids = np.nonzero(np.asarray(fitted.point_data["in_void"]) != 0)[0]
        void = {"n_nodes": int(ids.size), "node_ids": [int(i) for i in ids]}
    report = {
        "scan": scan.name,
        "n_nodes": int(fitted.n_points),
        "n_triangles": quality["n_triangles"],
        "face_region": {
            "n_samples": n,
            "theta_range_deg": [float(np.degrees(scan.theta[lg].min())), float(np.degrees(scan.theta[lg].max()))],
            "height_range_mm": [float(scan.height[lt].min()), float(scan.height[lt].max())],
        },
        "distance": distance_statistics(d),
        "triangles": quality,
        "void": void,
        "markers": _marker_errors(fitted, true_markers) if true_markers is not None else None,
        "crosscheck": None,
        "low_confidence": _low_confidence(marks),
    }
    if crosscheck:
        pml = hausdorff_pymeshlab(points, fitted)
        a = np.abs(d)
        main = {"rms": float(np.sqrt(np.mean(a * a))), "mean": float(a.mean()), "max": float(a.max())}
        report["crosscheck"] = {
            "pymeshlab": {k: pml[k] for k in ("rms", "mean", "max", "n_samples")},
            "libigl": main,
            **{f"{k}_diff": main[k] - pml[k] for k in ("rms", "mean", "max")},
            "max_abs_point_diff": (float(np.max(np.abs(a - pml["distances"])))
                                   if pml["distances"] is not None else None),
        }
    log.debug("fit report %r: %d samples, rms %.3f mm, %d flipped", scan.name, n, report["distance"]["rms"],
              quality["n_flipped"])
    return report


def _low_confidence(marks) -> dict | None:
    """The fit report's list of the marks' low-confidence points (None without marks)."""
    if marks is None:
        return None
    from facevis.fit.marks import LOW_CONFIDENCE

    points = marks.low_confidence(LOW_CONFIDENCE)
    return {"threshold": LOW_CONFIDENCE, "n_points": len(points), "points": points}


def _fmt(value, spec: str) -> str:
    if value is None:
        return "-"
    if isinstance(value, float) and not math.isfinite(value):
        return "nan"
    return format(value, spec)


def format_report_table(reports: dict) -> str:
    """A console table of fit reports, one row per scan.

    Parameters
    ----------
    reports : dict of str to dict
        Scan name -> :func:`fit_report`.

    Returns
    -------
    str
        Columns: scan, RMS, mean (signed), p95 and max of ``|d|`` (mm),
        flipped triangles, the smallest angle in the (theta, height) plane
        and in 3-D (degrees), nodes in void, marker-node RMS error (mm;
        ``-`` when not measured).  No trailing newline.
    """
    head = ("scan", "rms mm", "mean mm", "p95 mm", "max mm", "flips", "min angle deg", "void", "marker rms mm")
    rows = []
    for name, r in reports.items():
        d, t = r["distance"], r["triangles"]
        rows.append((
            str(name), _fmt(d["rms"], ".3f"), _fmt(d["mean"], "+.3f"), _fmt(d["p95"], ".3f"), _fmt(d["max"], ".3f"),
            str(t["n_flipped"]), f"{t['min_angle_plane_deg']:.1f} / {t['min_angle_3d_deg']:.1f}",
            "-" if r.get("void") is None else str(r["void"]["n_nodes"]),
            "-" if r.get("markers") is None else _fmt(r["markers"]["rms_mm"], ".3f"),
        ))
    widths = [max(len(h), *(len(row[k]) for row in rows)) if rows else len(h) for k, h in enumerate(head)]

    def line(cells):
        return "  ".join(c.ljust(w) if k == 0 else c.rjust(w) for k, (c, w) in enumerate(zip(cells, widths)))

    out = [line(head), "  ".join("-" * w for w in widths)] + [line(row) for row in rows]
    return "\n".join(out) + ("\n(min angle: (theta, height) plane / 3-D)" if rows else "")


# ---------------------------------------------------------------------------------------------
# a reference mesh


def subsampled_scan_mesh(scan: CylindricalScan, *, step: int = 4, region: np.ndarray | None = None):
    """A mesh in the fitted-mesh layout whose nodes are every ``step``-th scan sample.

    A reference for the measures of this module: a "fit" that follows the
    scan exactly at its nodes, so its distances are the chordal error of a
    mesh of that resolution.  The benchmark and the tests use it; it is not
    a fitting method.

    Parameters
    ----------
    scan : CylindricalScan
    step : int
        Keep samples ``lg, lt`` that are multiples of ``step``.
    region : ndarray of bool, shape (nlg, nlt), optional
        Keep only these samples (default: the valid ones).

    Returns
    -------
    pyvista.PolyData
        Triangles of the kept grid (counter-clockwise in (theta, height)),
        point data ``theta``, ``height``, ``radius``, ``in_void`` (0),
        ``feature_id`` and ``marker`` (-1), field data ``marker_names``
        (empty).

    Examples
    --------
    >>> import numpy as np
    >>> from facevis import CylindricalScan
    >>> scan = CylindricalScan(np.full((9, 9), 100.0), lgincr=0.05, ltincr=1.0)
    >>> subsampled_scan_mesh(scan, step=4).n_points
    9
    """
    import pyvista as pv

    from facevis.io.scans import grid_triangles

    if int(step) < 1:
        raise InputError(f"subsampled_scan_mesh: step must be >= 1, got {step}")
    step = int(step)
    keep = scan.valid if region is None else (np.asarray(region, dtype=bool) & scan.valid)
    sub = keep[::step, ::step]
    lg, lt = np.nonzero(sub)
    tris = grid_triangles(sub)[:, [0, 2, 1]]             # grid_triangles winds clockwise in (theta, height)
    if len(tris) == 0:
        raise InputError(f"scan {scan.name!r}: no grid quad of step {step} has three valid corners")
    lg, lt = lg * step, lt * step
    theta, height = scan.theta[lg], scan.height[lt]
    radius = np.asarray(scan.radius, dtype=np.float64)[lg, lt]
    mesh = pv.PolyData.from_regular_faces(cylindrical_to_cartesian(theta, height, radius), tris)
    mesh.point_data["theta"] = theta
    mesh.point_data["height"] = height
    mesh.point_data["radius"] = radius
    mesh.point_data["in_void"] = np.zeros(len(lg), dtype=np.uint8)
    mesh.point_data["feature_id"] = np.full(len(lg), -1, dtype=np.int32)
    mesh.point_data["marker"] = np.full(len(lg), -1, dtype=np.int32)
    mesh.field_data["marker_names"] = np.array([], dtype=str)
    return mesh
