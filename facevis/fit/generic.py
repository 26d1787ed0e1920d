"""The generic mesh: the one topology every fitted mesh shares, and the arrays that name its feature nodes.

The generic mesh (points ``(theta, height, 0)`` in the plane of a
cylindrical scan) carries the point data ``feature_id`` (the feature point
of a node, -1 elsewhere), ``marker`` (index into the field data
``marker_names``, -1 elsewhere) and ``contour`` (index into
``contour_names``), and its feature contours (:mod:`facevis.fit.marks`).
Every fitted, registered and synthesized mesh keeps these arrays, so
:func:`marker_nodes` finds the node of a named marker on any of them.
:func:`refine_generic` makes a finer generic mesh whose coarse nodes keep
their ids.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from facevis.errors import InputError
from facevis.fit.marks import GenericContours, read_generic_contours
from facevis.fit.sampler import ARC_RADIUS

__all__ = ["GenericMesh", "marker_nodes", "mesh_marker_names", "read_generic", "refine_generic", "segment_nodes"]


@dataclass(frozen=True)
class GenericMesh:
    """The generic mesh (points (theta, height, 0)) and its feature contours."""

    mesh: object  # pyvista.PolyData
    contours: GenericContours


def read_generic(mesh_path: str | os.PathLike, contours_path: str | os.PathLike) -> GenericMesh:
    """Read the generic mesh VTP and its contours JSON."""
    import pyvista as pv

    from facevis.errors import FileFormatError

    mesh_path = Path(mesh_path)
    if not mesh_path.is_file():
        raise FileFormatError(mesh_path, "generic mesh file not found")
    try:
        mesh = pv.read(mesh_path)
    except Exception as exc:  # noqa: BLE001 - VTK raises many kinds
        raise FileFormatError(mesh_path, f"not a readable mesh ({exc})") from None
    if not isinstance(mesh, pv.PolyData) or mesh.n_cells == 0 or not mesh.is_all_triangles:
        raise FileFormatError(mesh_path, "the generic mesh must be a triangle PolyData")
    for name in ("feature_id", "marker"):
        if name not in mesh.point_data:
            raise FileFormatError(mesh_path, f"the generic mesh lacks point data {name!r}")
    return GenericMesh(mesh=mesh, contours=read_generic_contours(contours_path, n_nodes=mesh.n_points))


def _barycentric(points, triangles, cell, query):
    """Barycentric coordinates ``(n, 3)`` of ``query`` points in the triangles ``cell``."""
    a, b, c = (points[triangles[cell, k]] for k in range(3))
    det = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
    l1 = ((query[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (query[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])) / det
    l2 = ((b[:, 0] - a[:, 0]) * (query[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (query[:, 0] - a[:, 0])) / det
    return np.column_stack([1.0 - l1 - l2, l1, l2])


def refine_generic(generic: GenericMesh, *, max_edge_mm: float = 1.1) -> GenericMesh:
    """A finer generic mesh: every edge split until none is longer than ``max_edge_mm``.

    The nodes of ``generic`` keep their ids (so its contours and markers still
    apply) and every node records where it lies in the coarse mesh (point
    data ``coarse_cell`` and ``coarse_bary``, field data ``coarse_points``
    and ``coarse_triangles``).  :class:`facevis.fit.filters.FeatureMorphFilter` then warps the
    coarse mesh and carries the fine nodes along piecewise linearly, so a
    refined fit folds exactly when the coarse one does: never, once the
    coarse fit has no flipped triangle.  Lengths are measured in the
    (theta * ARC_RADIUS, height) plane.
    """
    import pyvista as pv
    from matplotlib.tri import Triangulation
    from vtkmodules.vtkCommonExecutionModel import vtkAlgorithm
    from vtkmodules.vtkFiltersModeling import vtkAdaptiveSubdivisionFilter

    scale = np.array([ARC_RADIUS, 1.0, 1.0])
    coarse = generic.mesh
    mm = coarse.copy(deep=True)
    mm.points = np.asarray(coarse.points, dtype=np.float64) * scale
    sub = vtkAdaptiveSubdivisionFilter()
    sub.SetInputData(mm)
    sub.SetMaximumEdgeLength(float(max_edge_mm))
    sub.SetMaximumTriangleArea(1e30)
    sub.SetOutputPointsPrecision(vtkAlgorithm.DOUBLE_PRECISION)
    sub.Update()
    fine_mm = pv.wrap(sub.GetOutput())
    n0 = coarse.n_points
    if not np.array_equal(np.asarray(fine_mm.points[:n0]), np.asarray(mm.points)):
        raise RuntimeError("adaptive subdivision reordered the coarse nodes")
    pts = np.asarray(fine_mm.points) / scale
    pts[:n0] = coarse.points  # the coarse nodes exactly, not their round trip through millimetres
    fine = pv.PolyData(pts, fine_mm.faces)
    tri_c = coarse.regular_faces
    cp = np.asarray(mm.points)[:, :2]
    finder = Triangulation(cp[:, 0], cp[:, 1], tri_c).get_trifinder()
    fp = np.asarray(fine_mm.points)[:, :2]
    cell = finder(fp[:, 0], fp[:, 1])
    lost = np.nonzero(cell < 0)[0]
    if lost.size:  # on the boundary, to rounding: take the nearby triangle that contains them best
        from scipy.spatial import cKDTree

        _, cand = cKDTree(cp[tri_c].mean(axis=1)).query(fp[lost], k=8)
        best = np.stack([_barycentric(cp, tri_c, cand[:, k], fp[lost]).min(axis=1) for k in range(8)], axis=1)
        cell[lost] = cand[np.arange(lost.size), best.argmax(axis=1)]
        if best.max(axis=1).min() < -1e-6:
            raise RuntimeError("refined nodes lie outside the coarse mesh")
    # coarse nodes: exactly themselves, in a triangle they are a vertex of
    first = np.full(n0, -1, dtype=np.int64)
    for k in range(3):
        first[tri_c[::-1, k]] = np.arange(len(tri_c))[::-1]
    cell[:n0] = first
    bary = _barycentric(cp, tri_c, cell, fp)
    bary[:n0] = (tri_c[cell[:n0]] == np.arange(n0)[:, None]).astype(np.float64)
    for name in ("feature_id", "marker", "contour"):
        arr = np.full(fine.n_points, -1, dtype=np.int64)
        if name in coarse.point_data:
            arr[:n0] = coarse.point_data[name]
        fine.point_data[name] = arr
    fine.point_data["coarse_cell"] = cell.astype(np.int64)
    fine.point_data["coarse_bary"] = bary
    for name in ("marker_names", "contour_names"):
        if name in coarse.field_data:
            fine.field_data[name] = coarse.field_data[name]
    fine.field_data["coarse_points"] = np.asarray(coarse.points, dtype=np.float64)
    fine.field_data["coarse_triangles"] = tri_c.astype(np.int64)
    return GenericMesh(mesh=fine, contours=generic.contours)


def segment_nodes(points, src, dst, segments, *, exclude=(), rtol: float = 1e-9):
    """Nodes that lie on a source contour segment, and where that segment's mark puts them.

    A refined generic mesh has nodes on its contour edges; they belong to the
    contour, so they go to the same fraction of the marked segment (linear
    interpolation between the two marks) instead of being morphed freely.

    Parameters
    ----------
    points : ndarray (n, 2)
        All nodes (mm).
    src, dst : ndarray (k, 2)
        Feature points before and after (mm).
    segments : ndarray (m, 2) int
        Contour segments, index pairs into ``src``.
    exclude : array_like of int
        Node ids to leave out (the feature nodes themselves).

    Returns
    -------
    ids : ndarray (j,) int
    targets : ndarray (j, 2)
    """
    if len(segments) == 0:
        return np.zeros(0, np.int64), np.zeros((0, 2))
    P, Q = src[segments[:, 0]], src[segments[:, 1]]
    d = Q - P
    L2 = np.einsum("ij,ij->i", d, d)
    rel = points[:, None, :] - P[None]
    t = np.einsum("nmj,mj->nm", rel, d) / L2
    perp = np.abs(rel[..., 0] * d[:, 1] - rel[..., 1] * d[:, 0]) / np.sqrt(L2)
    on = (t > rtol) & (t < 1 - rtol) & (perp <= rtol * np.sqrt(L2))
    on[np.asarray(exclude, dtype=np.int64)] = False
    ids = np.nonzero(on.any(axis=1))[0]
    seg = on[ids].argmax(axis=1)
    tt = t[ids, seg][:, None]
    targets = dst[segments[seg, 0]] + tt * (dst[segments[seg, 1]] - dst[segments[seg, 0]])
    return ids, targets



def mesh_marker_names(mesh, *, who: str = "mesh") -> list[str]:
    """The marker names of a generic, fitted, registered or synthesized mesh (its field data ``marker_names``).

    Parameters
    ----------
    mesh : pyvista.DataSet or vtkDataSet
    who : str
        What the mesh is, for the message (a file name, say).

    Returns
    -------
    list of str
        Index ``k`` names the nodes whose point data ``marker`` is ``k``.

    Raises
    ------
    InputError
        When the mesh has no field data ``marker_names``.
    """
    mesh = _wrap(mesh, who)
    if "marker_names" not in mesh.field_data:
        raise InputError(f"{who}: the mesh carries no 'marker_names' field data (needed to find its marker nodes)")
    return [str(n) for n in np.asarray(mesh.field_data["marker_names"]).ravel()]


def marker_nodes(mesh, names: Sequence[str], *, missing: str = "raise", who: str = "mesh") -> np.ndarray:
    """The node index of each named marker on a mesh with the generic mesh's arrays (``marker``, ``marker_names``).

    Parameters
    ----------
    mesh : pyvista.DataSet or vtkDataSet
        A generic, fitted, registered or synthesized mesh.
    names : sequence of str
        The markers wanted, in the order wanted.
    missing : {"raise", "skip"}
        A name without a node on the mesh: an error (the default), or
        ``-1`` in its place.
    who : str
        What the mesh is, for the messages (a file name, say).

    Returns
    -------
    ndarray of int64, shape (len(names),)
        The node of each marker (``-1`` for a missing one with ``missing="skip"``).

    Raises
    ------
    InputError
        When the mesh lacks the point data ``marker`` or the field data
        ``marker_names``, has a marker index beyond its names, puts a named
        marker on two nodes, or (``missing="raise"``) has no node for some
        of ``names`` (the message lists them).

    Examples
    --------
    >>> import numpy as np, pyvista as pv
    >>> mesh = pv.PolyData(np.zeros((4, 3)))
    >>> mesh.point_data["marker"] = np.array([-1, 1, -1, 0])
    >>> mesh.field_data["marker_names"] = np.array(["ULC", "LLC"])
    >>> marker_nodes(mesh, ["LLC", "ULC"])
    array([1, 3])
    >>> marker_nodes(mesh, ["CHN", "ULC"], missing="skip")
    array([-1,  3])
    """
    if missing not in ("raise", "skip"):
        raise InputError(f"marker_nodes: missing must be 'raise' or 'skip', got {missing!r}")
    if isinstance(names, str):
        raise InputError(f"marker_nodes: names must be a list of marker names, not one str ({names!r})")
    mesh = _wrap(mesh, who)
    if "marker" not in mesh.point_data:
        raise InputError(f"{who}: the mesh has no 'marker' point array (needed to find its marker nodes)")
    mesh_names = mesh_marker_names(mesh, who=who)
    idx = np.asarray(mesh.point_data["marker"], dtype=np.int64).ravel()
    if idx.size and idx.max() >= len(mesh_names):
        raise InputError(f"{who}: marker index {int(idx.max())} but only {len(mesh_names)} marker_names")
    index = {n: k for k, n in enumerate(mesh_names)}
    out = np.full(len(names), -1, dtype=np.int64)
    for j, name in enumerate(names):
        k = index.get(str(name))
        if k is None:
            continue
        hit = np.flatnonzero(idx == k)
        if hit.size > 1:
            raise InputError(f"{who}: marker {name!r} is on two nodes ({int(hit[0])} and {int(hit[1])})")
        if hit.size:
            out[j] = hit[0]
    lost = [str(n) for n, node in zip(names, out) if node < 0]
    if lost and missing == "raise":
        raise InputError(f"{who}: markers {', '.join(lost)} have no node on the mesh")
    return out


def _wrap(mesh, who: str):
    import pyvista as pv

    if isinstance(mesh, pv.DataSet):
        return mesh
    if hasattr(mesh, "IsA") and mesh.IsA("vtkDataSet"):
        return pv.wrap(mesh)
    raise InputError(f"{who}: expected a mesh (pyvista.PolyData), got {type(mesh).__name__}")
