"""Generalized fitting: the generic mesh warped onto a scan by feature morphing (the paper's section 4).

Two VTK algorithms that chain like any VTK filter, and the friendly function
over them (DESIGN section 3)::

    generic mesh (theta, height) --FeatureMorphFilter(marks)--> warped (theta, height) mesh
    warped mesh + scan grid      --ScanSampler-->               fitted 3D mesh

Every fitted mesh keeps the generic mesh's topology, so the fitted basis
meshes of one session can be blended vertex by vertex.  Its point data:
``theta`` and ``height`` (the node in the scan's plane), ``radius``,
``in_void`` (1 where the node fell into a void and its radius was filled),
``void_distance`` (mm to the nearest valid sample), ``feature_id``,
``marker``, ``contour``, colours ``rgb`` and texture coordinates into the
scan's colour map; field data ``marker_names``, ``contour_names``,
``scan_name``, ``morph_method``.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from vtkmodules.util.vtkAlgorithm import VTKPythonAlgorithmBase
from vtkmodules.vtkCommonDataModel import vtkImageData, vtkPolyData

from facevis.errors import InputError
from facevis.fit.marks import GenericContours, Marks, match_marks, read_generic_contours, read_marks
from facevis.fit.morph import BN_A, BN_B, BN_P, morph_points, untangle
from facevis.fit.sampler import ARC_RADIUS, sample_scan

__all__ = ["FeatureMorphFilter", "GenericMesh", "ScanSampler", "fit_generic_mesh", "fit_session", "read_generic",
           "refine_generic", "segment_nodes"]

#: Marks farther than this (mm) from any valid scan sample are refused (nearer ones in a void are filled).
MAX_MARK_VOID_MM = 10.0
#: A fit with more of its nodes in void than this fraction is refused.
MAX_VOID_FRACTION = 0.5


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
    and ``coarse_triangles``).  :class:`FeatureMorphFilter` then warps the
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


class _Algorithm(VTKPythonAlgorithmBase):
    """VTKPythonAlgorithmBase that keeps the exception of a failed RequestData for the caller.

    VTK reports an exception raised in ``RequestData`` as an error message
    and an empty output; the friendly functions call :meth:`update` instead
    of ``Update`` and get the original exception.
    """

    error: BaseException | None = None

    def _set(self, name, value):
        if getattr(self, name, None) is not value and not _same(getattr(self, name, None), value):
            setattr(self, name, value)
            self.Modified()

    def RequestData(self, request, inInfo, outInfo):  # noqa: N802 - VTK's name
        self.error = None
        try:
            self._request_data(request, inInfo, outInfo)
        except BaseException as exc:  # noqa: BLE001 - kept and re-raised by update()
            # leave the output empty and report success to VTK, which would otherwise print the
            # failure (or an interrupt, SIGINT / SIGTERM) as a pipeline error; update() raises it instead
            self.error = exc
        return 1

    def update(self):
        """``Update()`` and re-raise the exception that made it fail, if any."""
        self.Update()
        if self.error is not None:
            raise self.error
        return self


def _same(a, b):
    if isinstance(a, Marks) and isinstance(b, Marks):
        return json.dumps(a.to_json(), sort_keys=True) == json.dumps(b.to_json(), sort_keys=True)
    try:
        return bool(a == b)
    except (ValueError, TypeError):
        return False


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


class FeatureMorphFilter(_Algorithm):
    """Warp the generic mesh in the (theta, height) plane so its feature nodes land on a scan's marks.

    Input: the generic mesh (vtkPolyData, points (theta, height, 0)).
    Output: the same mesh, warped, with point data ``theta`` and ``height``.
    Set the generic contours (:meth:`SetContours`), the marks
    (:meth:`SetMarks`) and optionally the method (``"beier-neely"`` or
    ``"tps"``) and the Beier-Neely weights ``a`` (mm), ``b``, ``p``.  Theta
    is turned into arc length with :data:`facevis.fit.sampler.ARC_RADIUS` so
    that the warp is isotropic in millimetres.  Nodes on a contour edge (a
    refined generic mesh) follow their marked segment
    (:func:`segment_nodes`).  Triangles the marks fold
    are untangled by relaxing non-feature nodes; the number of relaxation
    steps is in the output's field data ``untangle_iterations``.
    """

    def __init__(self):
        super().__init__(nInputPorts=1, inputType="vtkPolyData", nOutputPorts=1, outputType="vtkPolyData")
        self._contours = None
        self._marks = None
        self._method = "beier-neely"
        self._a, self._b, self._p = BN_A, BN_B, BN_P

    def SetContours(self, contours: GenericContours):  # noqa: N802
        """The generic mesh's feature contours (:func:`facevis.fit.marks.read_generic_contours`)."""
        self._set("_contours", contours)

    def SetMarks(self, marks: Marks):  # noqa: N802
        """The scan's feature marks; the filter re-executes only when they differ from the last ones."""
        self._set("_marks", marks)

    def GetMarks(self) -> Marks:  # noqa: N802
        """The current marks."""
        return self._marks

    def SetMethod(self, method: str):  # noqa: N802
        """``"beier-neely"`` (default) or ``"tps"``."""
        if method not in ("beier-neely", "tps"):
            raise InputError(f"unknown morph method {method!r} (expected 'beier-neely' or 'tps')")
        self._set("_method", method)

    def SetWeights(self, a: float, b: float, p: float):  # noqa: N802
        """Beier-Neely weights: ``a`` (mm), ``b``, ``p`` (see :mod:`facevis.fit.morph`)."""
        self._set("_a", float(a))
        self._set("_b", float(b))
        self._set("_p", float(p))

    def _request_data(self, request, inInfo, outInfo):
        import pyvista as pv

        if self._contours is None or self._marks is None:
            raise InputError("FeatureMorphFilter: set the generic contours and the marks first")
        inp = pv.wrap(vtkPolyData.GetData(inInfo[0]))
        out = vtkPolyData.GetData(outInfo)
        corr = match_marks(self._contours, self._marks)
        if "coarse_points" in inp.field_data and "coarse_bary" in inp.point_data:
            self._morph_refined(inp, out, corr)
            return
        th_h = np.asarray(inp.points, dtype=np.float64)[:, :2]
        scale = np.array([ARC_RADIUS, 1.0])
        mm = th_h * scale
        src = mm[corr.nodes]
        dst = corr.target * scale
        warped = morph_points(mm, src, dst, corr.segments, corr.points, method=self._method,
                              a=self._a, b=self._b, p=self._p)
        warped[corr.nodes] = dst  # exact, not to rounding
        on_seg, on_seg_target = segment_nodes(mm, src, dst, corr.segments, exclude=corr.nodes)
        warped[on_seg] = on_seg_target
        fixed = np.zeros(len(mm), bool)
        fixed[corr.nodes] = True
        fixed[on_seg] = True
        warped, iterations = untangle(warped, inp.regular_faces, fixed)
        res = inp.copy(deep=True)
        new = warped / scale
        new[corr.nodes] = corr.target  # exactly the marks, not their round trip through millimetres
        res.points = np.column_stack([new, np.zeros(len(new))])
        res.point_data["theta"] = new[:, 0]
        res.point_data["height"] = new[:, 1]
        res.field_data["morph_method"] = np.array([self._method])
        res.field_data["untangle_iterations"] = np.array([iterations])
        out.ShallowCopy(res)

    def _morph_refined(self, inp, out, corr):
        """A mesh of :func:`refine_generic`: warp its coarse mesh, carry the fine nodes piecewise linearly."""
        import pyvista as pv

        cpts = np.asarray(inp.field_data["coarse_points"], dtype=np.float64).reshape(-1, 3)
        ctri = np.asarray(inp.field_data["coarse_triangles"], dtype=np.int64).reshape(-1, 3)
        coarse = pv.PolyData.from_regular_faces(cpts, ctri)
        for name in ("feature_id", "marker", "contour"):
            if name in inp.point_data:
                coarse.point_data[name] = np.asarray(inp.point_data[name])[: len(cpts)]
        sub = FeatureMorphFilter()
        sub.SetInputDataObject(0, coarse)
        sub.SetContours(self._contours)
        sub.SetMarks(self._marks)
        sub.SetMethod(self._method)
        sub.SetWeights(self._a, self._b, self._p)
        sub.update()
        warped = pv.wrap(sub.GetOutputDataObject(0))
        wc = np.asarray(warped.points, dtype=np.float64)
        cell = np.asarray(inp.point_data["coarse_cell"], dtype=np.int64)
        bary = np.asarray(inp.point_data["coarse_bary"], dtype=np.float64).reshape(-1, 3)
        new = np.einsum("nk,nkj->nj", bary, wc[ctri[cell]])
        res = inp.copy(deep=True)
        res.points = new
        res.point_data["theta"] = new[:, 0]
        res.point_data["height"] = new[:, 1]
        res.field_data["morph_method"] = np.array([self._method])
        res.field_data["untangle_iterations"] = warped.field_data["untangle_iterations"]
        out.ShallowCopy(res)


class ScanSampler(_Algorithm):
    """Give every node of a (theta, height) mesh the scan's radius there: the fitted 3D mesh.

    Input port 0: the warped mesh (vtkPolyData with points (theta, height, 0)).
    Input port 1: the scan grid (vtkImageData of :class:`facevis.io.readers.CylindricalScanReader`).
    Output: the 3D mesh in the scan frame, with the point data of the
    module docstring.  Feature nodes more than ``MaxMarkVoid`` mm from any
    valid sample fail the update, naming the feature.
    """

    def __init__(self):
        super().__init__(nInputPorts=2, inputType="vtkDataObject", nOutputPorts=1, outputType="vtkPolyData")
        self._max_mark_void = MAX_MARK_VOID_MM

    def FillInputPortInformation(self, port, info):  # noqa: N802
        """Port 0 takes the warped mesh, port 1 the scan grid."""
        info.Set(self.INPUT_REQUIRED_DATA_TYPE(), "vtkPolyData" if port == 0 else "vtkImageData")
        return 1

    def SetMaxMarkVoid(self, mm: float):  # noqa: N802
        """Refuse feature nodes farther than ``mm`` from any valid sample (default :data:`MAX_MARK_VOID_MM`)."""
        self._set("_max_mark_void", float(mm))

    def _request_data(self, request, inInfo, outInfo):
        import pyvista as pv

        from facevis.io.readers import grid_to_scan

        mesh = pv.wrap(vtkPolyData.GetData(inInfo[0]))
        scan = grid_to_scan(pv.wrap(vtkImageData.GetData(inInfo[1])), copy=False)  # read only, not kept
        out = vtkPolyData.GetData(outInfo)
        th_h = np.asarray(mesh.points, dtype=np.float64)[:, :2]
        s = sample_scan(scan, th_h[:, 0], th_h[:, 1])
        if "feature_id" in mesh.point_data:
            feat = np.asarray(mesh.point_data["feature_id"]) >= 0
            far = feat & (s.void_distance > self._max_mark_void)
            if far.any():
                k = int(np.nonzero(far)[0][0])
                raise InputError(f"scan {scan.name!r}: the mark of {_feature_name(mesh, k)} at "
                                 f"(theta {th_h[k, 0]:.4f} rad, height {th_h[k, 1]:.1f} mm) is "
                                 f"{s.void_distance[k]:.1f} mm from the nearest valid sample: outside the scan")
        if s.in_void.mean() > MAX_VOID_FRACTION:
            raise InputError(f"scan {scan.name!r}: {100 * s.in_void.mean():.0f} % of the mesh nodes fall into "
                             "void: the scan has no valid samples under the face")
        res = mesh.copy(deep=True)
        res.points = s.points
        res.point_data["theta"] = th_h[:, 0]
        res.point_data["height"] = th_h[:, 1]
        res.point_data["radius"] = s.radius
        res.point_data["in_void"] = s.in_void.astype(np.uint8)
        res.point_data["void_distance"] = s.void_distance
        if s.rgb is not None:
            res.point_data["rgb"] = s.rgb
        res.active_texture_coordinates = s.tcoords
        res.field_data["scan_name"] = np.array([scan.name])
        res = res.compute_normals(cell_normals=False, split_vertices=False, auto_orient_normals=False,
                                  consistent_normals=False)
        out.ShallowCopy(res)


def _feature_name(mesh, k):
    c = int(mesh.point_data["contour"][k]) if "contour" in mesh.point_data else -1
    m = int(mesh.point_data["marker"][k]) if "marker" in mesh.point_data else -1
    if m >= 0 and "marker_names" in mesh.field_data:
        return f"marker {mesh.field_data['marker_names'][m]}"
    if c >= 0 and "contour_names" in mesh.field_data:
        return f"a point of contour {mesh.field_data['contour_names'][c]}"
    return f"feature node {k}"


def fit_generic_mesh(scan, marks, *, generic: GenericMesh, method: str = "beier-neely", a: float = BN_A,
                     b: float = BN_B, p: float = BN_P):
    """Fit the generic mesh to one scan.

    Parameters
    ----------
    scan : CylindricalScan
        The scan (with its texture, if any).
    marks : Marks or path-like
        The scan's feature marks.
    generic : GenericMesh
        From :func:`read_generic`.
    method : {"beier-neely", "tps"}
        The warp of the non-feature nodes.
    a, b, p : float
        Beier-Neely weights (see :mod:`facevis.fit.morph`).

    Returns
    -------
    pyvista.PolyData
        The fitted mesh (see the module docstring for its arrays).

    Raises
    ------
    FacevisError
        Marks that do not match the generic contours, marks outside the
        scan, a scan without valid samples under the face, folded marks.

    Examples
    --------
    >>> from pathlib import Path
    >>> import facevis
    >>> from facevis.io.session import load_session
    >>> s = load_session(Path(facevis.__file__).parents[1] / "sample_data" / "digital_speaker")
    >>> generic = read_generic(s.generic_mesh, s.generic_contours)
    >>> fitted = fit_generic_mesh(s.read_scan("a"), s.scans["a"].marks, generic=generic)
    >>> fitted.n_points == generic.mesh.n_points
    True
    """
    import pyvista as pv

    from facevis.io.readers import scan_to_grid

    if not isinstance(marks, Marks):
        marks = read_marks(marks)
    morph = FeatureMorphFilter()
    morph.SetInputDataObject(0, generic.mesh)
    morph.SetContours(generic.contours)
    morph.SetMarks(marks)
    morph.SetMethod(method)
    morph.SetWeights(a, b, p)
    sampler = ScanSampler()
    sampler.SetInputConnection(0, morph.GetOutputPort())
    sampler.SetInputDataObject(1, scan_to_grid(scan))
    morph.update()
    sampler.update()
    return pv.wrap(sampler.GetOutputDataObject(0)).copy(deep=True)


def read_scan_truth(path: str | os.PathLike, shapes) -> dict[str, dict[str, np.ndarray]]:
    """The true marker positions on each scan (a session truth's ``scans.json``): shape -> marker -> xyz (mm).

    Raises
    ------
    FileFormatError
        When the file is not JSON or a listed shape lacks its markers' ``xyz``.
    """
    from facevis.errors import FileFormatError

    path = Path(path)
    try:
        d = json.loads(path.read_text(encoding="utf-8"))
        return {name: {k: np.asarray(v["xyz"], dtype=np.float64).reshape(3) for k, v in d[name]["markers"].items()}
                for name in shapes if name in d}
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, RecursionError, KeyError, TypeError, ValueError,
            AttributeError) as exc:
        raise FileFormatError(path, f"not the truth of the scans: expected per shape its markers' xyz "
                                    f"({type(exc).__name__}: {exc})") from None


def fit_session(session, out: str | os.PathLike, *, method: str = "beier-neely", crosscheck: bool = True,
                tolerance: float | None = None, show_progress=None) -> dict:
    """Fit the generic mesh to every basis scan of a session and measure the fits.

    Writes, under ``out/fit/``: ``<shape>.vtp`` (the fitted basis meshes, one
    topology), ``report.json`` (per scan :func:`facevis.fit.quality.fit_report`,
    and the settings), ``heatmaps.png`` (the scans coloured by their signed
    distance to their fitted meshes, one shared scale) and ``histogram.png``.
    Every file is written atomically.

    Parameters
    ----------
    session : Session
        From :func:`facevis.io.session.load_session`; it must name the generic
        mesh and the marks of every scan.
    out : path-like
        Output folder (``fit/`` is created in it).
    method : {"beier-neely", "tps"}
    crosscheck : bool
        Also measure the scan-to-mesh distances with pymeshlab.
    tolerance : float, optional
        Tolerance band of the heatmaps (mm).

    Returns
    -------
    dict
        The report (as written to ``report.json``).
    """
    from facevis.conventions import cylindrical_to_cartesian
    from facevis.files import atomic_path
    from facevis.fit.quality import face_region, fit_report, scan_to_mesh_distance
    from facevis.progress import progress
    from facevis.render.fit import plot_fit_histograms, render_fit_heatmaps

    if session.generic_mesh is None or session.generic_contours is None:
        raise InputError(f"{session.manifest}: [generic] must name the generic mesh and its contours to fit")
    missing = [name for name, e in session.scans.items() if e.marks is None]
    if missing:
        raise InputError(f"{session.manifest}: scans {missing} have no feature marks ([scans.<name>] marks)")
    generic = read_generic(session.generic_mesh, session.generic_contours)
    truth = None
    if session.truth is not None and (session.truth / "scans.json").is_file():
        truth = read_scan_truth(session.truth / "scans.json", session.shapes)
    folder = Path(out) / "fit"
    folder.mkdir(parents=True, exist_ok=True)
    reports, items, distances = {}, [], {}
    for name in progress(session.shapes, desc="fit", enable=show_progress):
        scan = session.read_scan(name)
        try:
            fitted = fit_generic_mesh(scan, session.scans[name].marks, generic=generic, method=method)
        except InputError as exc:
            entry, msg = session.scans[name], str(exc)
            if msg.startswith(f"scan {name!r}:"):
                raise InputError(f"{entry.file}: {msg.split(': ', 1)[1]} where the marks {entry.marks} place the "
                                 f"feature nodes") from None
            if not Path(msg.split(": ", 1)[0]).exists():      # a message that names no file: the marks are at fault
                raise InputError(f"{entry.marks}: {msg} (scan {name}, {entry.file.name})") from None
            raise
        with atomic_path(folder / f"{name}.vtp") as tmp:
            fitted.save(tmp)
        true_markers = None if truth is None else truth.get(name)
        reports[name] = fit_report(scan, fitted, true_markers=true_markers, crosscheck=crosscheck)
        region = face_region(scan, fitted)
        lg, lt = np.nonzero(region)
        distances[name] = scan_to_mesh_distance(
            cylindrical_to_cartesian(scan.theta[lg], scan.height[lt], scan.radius[lg, lt]), fitted)
        items.append((name, scan, fitted))
    render_fit_heatmaps(items, folder / "heatmaps.png", tolerance=tolerance)
    plot_fit_histograms(distances, folder / "histogram.png", tolerance=tolerance)
    marker_errors = [m["error_mm"] for r in reports.values() if r["markers"]
                     for m in r["markers"]["per_marker"].values()]
    report = {
        "session": session.name,
        "method": method,
        "weights": {"a_mm": BN_A, "b": BN_B, "p": BN_P} if method == "beier-neely" else None,
        "generic": {"mesh": str(session.generic_mesh), "n_nodes": int(generic.mesh.n_points),
                    "n_triangles": int(generic.mesh.n_cells),
                    "n_features": int((np.asarray(generic.mesh.point_data["feature_id"]) >= 0).sum())},
        "summary": {
            "rms_mm_max": max(r["distance"]["rms"] for r in reports.values()),
            "n_flipped_total": int(sum(r["triangles"]["n_flipped"] for r in reports.values())),
            "marker_rms_mm": float(np.sqrt(np.mean(np.square(marker_errors)))) if marker_errors else None,
        },
        "scans": reports,
    }
    with atomic_path(folder / "report.json") as tmp:
        tmp.write_text(json.dumps(report, indent=1) + "\n")
    return report
