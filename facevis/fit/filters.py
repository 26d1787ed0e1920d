"""The fit as two VTK algorithms that chain like any VTK filter (the paper's section 4).

docs: conventions::

    generic mesh (theta, height) --FeatureMorphFilter(marks)--> warped (theta, height) mesh
    warped mesh + scan grid      --ScanSampler-->               fitted 3D mesh

:func:`facevis.fit.stage.fit_generic_mesh` runs the two.  Every fitted mesh
keeps the generic mesh's topology, so the fitted basis meshes of one session
can be blended vertex by vertex.  Its point data: ``theta`` and ``height``
(the node in the scan's plane), ``radius``, ``in_void`` (1 where the node fell
into a void and its radius was filled), ``void_distance`` (mm to the nearest
valid sample), ``feature_id``, ``marker``, ``contour``, colours ``rgb`` and
texture coordinates into the scan's colour map; field data ``marker_names``,
``contour_names``, ``scan_name``, ``morph_method``.  Both are
:class:`facevis.vtkfilter.FacevisFilter`: call ``update()`` to get the
exception of a failed execution.
"""

from __future__ import annotations

import numpy as np
from vtkmodules.vtkCommonDataModel import vtkImageData, vtkPolyData

from facevis.errors import InputError
from facevis.fit.generic import segment_nodes
from facevis.fit.marks import GenericContours, Marks, match_marks
from facevis.fit.morph import BN_A, BN_B, BN_P, FoldConflict, FoldError, morph_points, untangle
from facevis.fit.sampler import ARC_RADIUS, sample_scan
from facevis.vtkfilter import FacevisFilter

__all__ = ["MAX_MARK_VOID_MM", "MAX_VOID_FRACTION", "FeatureMorphFilter", "ScanSampler", "fold_features",
           "fold_message"]

#: Marks farther than this (mm) from any valid scan sample are refused (nearer ones in a void are filled).
MAX_MARK_VOID_MM = 10.0
#: A fit with more of its nodes in void than this fraction is refused.
MAX_VOID_FRACTION = 0.5


class FeatureMorphFilter(FacevisFilter):
    """Warp the generic mesh in the (theta, height) plane so its feature nodes land on a scan's marks.

    Input: the generic mesh (vtkPolyData, points (theta, height, 0)).
    Output: the same mesh, warped, with point data ``theta`` and ``height``.
    Set the generic contours (:meth:`SetContours`), the marks
    (:meth:`SetMarks`) and optionally the method (``"beier-neely"`` or
    ``"tps"``) and the Beier-Neely weights ``a`` (mm), ``b``, ``p``.  Theta
    is turned into arc length with :data:`facevis.fit.sampler.ARC_RADIUS` so
    that the warp is isotropic in millimetres.  Nodes on a contour edge (a
    refined generic mesh) follow their marked segment
    (:func:`segment_nodes`).  Triangles the warp folds are untangled by
    :func:`facevis.fit.morph.untangle` (the foldover-free solve of Garanzha
    et al. with the feature nodes fixed, the generic triangles as reference
    shapes); the number of its iterations is in the output's field data
    ``untangle_iterations`` (0: the warp folded nothing).
    """

    def __init__(self):
        super().__init__(nInputPorts=1, inputType="vtkPolyData", nOutputPorts=1, outputType="vtkPolyData")
        self._contours = None
        self._marks = None
        self._method = "beier-neely"
        self._a, self._b, self._p = BN_A, BN_B, BN_P

    def SetContours(self, contours: GenericContours):  # noqa: N802
        """The generic mesh's feature contours (:func:`facevis.fit.marks.read_generic_contours`)."""
        self.set_parameter("_contours", contours)

    def SetMarks(self, marks: Marks):  # noqa: N802
        """The scan's feature marks; the filter re-executes only when they differ from the last ones."""
        self.set_parameter("_marks", marks)

    def GetMarks(self) -> Marks:  # noqa: N802
        """The current marks."""
        return self._marks

    def SetMethod(self, method: str):  # noqa: N802
        """``"beier-neely"`` (default) or ``"tps"``."""
        if method not in ("beier-neely", "tps"):
            raise InputError(f"unknown morph method {method!r} (expected 'beier-neely' or 'tps')")
        self.set_parameter("_method", method)

    def SetWeights(self, a: float, b: float, p: float):  # noqa: N802
        """Beier-Neely weights: ``a`` (mm), ``b``, ``p`` (see :mod:`facevis.fit.morph`)."""
        self.set_parameter("_a", float(a))
        self.set_parameter("_b", float(b))
        self.set_parameter("_p", float(p))

    def execute(self, request, inInfo, outInfo):
        """Warp the input mesh onto the marks (see the class docstring)."""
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
        try:
            warped, iterations = untangle(warped, inp.regular_faces, fixed, reference=mm)
        except FoldError as exc:
            labels = fold_features(inp, exc.triangles)
            conflict = FoldConflict(theta_height=warped / scale, triangles=np.asarray(inp.regular_faces),
                                    flipped=exc.triangles, labels=labels, marks=self._marks,
                                    scan=self._marks.scan)
            raise FoldError(fold_message(inp, exc.triangles, warped / scale, proven=exc.proven), exc.triangles,
                            conflict=conflict, proven=exc.proven) from None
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
        """A mesh of :func:`facevis.fit.generic.refine_generic`: its coarse mesh warped, fine nodes carried."""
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


class ScanSampler(FacevisFilter):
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
        self.set_parameter("_max_mark_void", float(mm))

    def execute(self, request, inInfo, outInfo):
        """Sample the scan under every node of the warped mesh (see the class docstring)."""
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


def fold_message(mesh, triangles, theta_height, *, proven: bool = False) -> str:
    """Where the marks fold the mesh: how many triangles, at what (theta, height), between which features.

    ``triangles`` are the flipped ones (indices into ``mesh.regular_faces``);
    ``theta_height`` the warped nodes (rad, mm).  The features named are the
    feature nodes (contour points and markers) of those triangles and of the
    triangles around them, nearest first.  ``proven``: the flipped triangles
    have only feature nodes, so no placement of the others can help.
    """
    tri = np.asarray(mesh.regular_faces)[np.asarray(triangles, dtype=np.int64)]
    nodes = np.unique(tri)
    th_h = np.asarray(theta_height, dtype=np.float64)
    centre = th_h[nodes].mean(axis=0)
    labels = fold_features(mesh, triangles)
    near = np.array(sorted(labels), dtype=np.int64)
    near = near[np.argsort(np.linalg.norm((th_h[near] - centre) * [ARC_RADIUS, 1.0], axis=1))]
    names = list(dict.fromkeys(labels[int(k)] for k in near))
    between = f" between {', '.join(names[:4])}" if names else ""
    why = ("these features are out of the generic mesh's order (a triangle of three of them is flipped), so no "
           "fold-free fit exists" if proven else "no fold-free placement of the other nodes was found there")
    return (f"the marks fold the mesh: {len(tri)} triangles stay flipped at theta {centre[0]:.3f} rad "
            f"({np.degrees(centre[0]):.1f} deg), height {centre[1]:.1f} mm{between}; {why}: check that these "
            f"marks keep their order (which side of a contour a marker lies on, which contour lies above which)")


def fold_features(mesh, triangles) -> dict[int, str]:
    """The feature nodes of ``triangles`` and of the triangles around them: node -> "marker X" / "contour Y"."""
    faces = np.asarray(mesh.regular_faces)
    nodes = np.unique(faces[np.asarray(triangles, dtype=np.int64)])
    ring = np.unique(faces[np.isin(faces, nodes).any(axis=1)])
    feature = np.asarray(mesh.point_data["feature_id"]) >= 0 if "feature_id" in mesh.point_data else \
        np.zeros(mesh.n_points, bool)
    return {int(k): _feature_name(mesh, int(k)).replace("a point of contour", "contour") for k in ring[feature[ring]]}


def _feature_name(mesh, k):
    c = int(mesh.point_data["contour"][k]) if "contour" in mesh.point_data else -1
    m = int(mesh.point_data["marker"][k]) if "marker" in mesh.point_data else -1
    if m >= 0 and "marker_names" in mesh.field_data:
        return f"marker {mesh.field_data['marker_names'][m]}"
    if c >= 0 and "contour_names" in mesh.field_data:
        return f"a point of contour {mesh.field_data['contour_names'][c]}"
    return f"feature node {k}"
