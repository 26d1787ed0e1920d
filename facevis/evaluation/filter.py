"""The error field as a VTK algorithm.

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
edges from each marker node (:func:`facevis.evaluation.geodesics.geodesic_distances`, Dijkstra on the
edge graph, cut off at the window's reach).  Along the skin an upper-lip
marker is far from the lower lip (the path goes round the mouth corner), so
an error at one lip no longer leaks onto the other across the mouth slit.
Paths over edges zig-zag; with the edges across each pair of neighbouring
triangles (unfolded flat) added to the graph they overestimate the true
geodesic by about 2 % on average and by up to 15-22 % on irregular meshes
like the fitted face (8 % on a regular grid; docs: error fields), which the
Gaussian window of 20 mm hardly notices; ``geodesic_distances`` also offers
potpourri3d's exact and heat-method distances (``method=``).
"""

from __future__ import annotations

import numpy as np
from vtkmodules.vtkCommonDataModel import vtkPolyData

from facevis.errors import InputError
from facevis.evaluation.fields import METHODS, marker_error_field
from facevis.evaluation.geodesics import geodesic_distances
from facevis.fit.generic import marker_nodes
from facevis.vtkfilter import FacevisFilter

__all__ = ["DISTANCES", "MarkerErrorField", "mesh_error_field"]

#: Distance measures of :class:`MarkerErrorField`.
DISTANCES = ("euclidean", "geodesic")


class MarkerErrorField(FacevisFilter):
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
        self.set_parameter("radius", float(radius))

    def SetReach(self, reach: float):  # noqa: N802
        """Cut-off of the window, in radii."""
        self.set_parameter("reach", float(reach))

    def SetMethod(self, method: str):  # noqa: N802
        """``"shepard"`` (exact at the markers) or ``"gaussian"``."""
        if method not in METHODS:
            raise InputError(f"MarkerErrorField: unknown method {method!r}; expected one of {', '.join(METHODS)}")
        self.set_parameter("method", method)

    def SetPower(self, power: float):  # noqa: N802
        """Shepard exponent."""
        self.set_parameter("power", float(power))

    def SetDistance(self, distance: str):  # noqa: N802
        """``"euclidean"`` or ``"geodesic"`` (along the mesh's edges)."""
        if distance not in DISTANCES:
            raise InputError(f"MarkerErrorField: unknown distance {distance!r}; expected one of "
                             f"{', '.join(DISTANCES)}")
        self.set_parameter("distance", distance)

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

    def execute(self, request, inInfo, outInfo):
        """Spread the residuals of the measured markers over a copy of the input mesh."""
        import pyvista as pv

        who = "MarkerErrorField"
        src = pv.wrap(vtkPolyData.GetData(inInfo[0]))
        if self.markers is None:
            raise InputError(f"{who}: no measured markers; call SetMarkers")
        if "marker" not in src.point_data:
            raise InputError(f"{who}: the input mesh has no 'marker' point array")
        times, names, positions = self.markers
        nodes = marker_nodes(src, names, who=who)
        if positions.shape[0] > 1:
            if "time" not in src.field_data:
                raise InputError(f"{who}: markers of {positions.shape[0]} frames need the input's 'time' field")
            t = float(np.asarray(src.field_data["time"]).ravel()[0])
            k = int(np.argmin(np.abs(times - t)))
        else:
            k = 0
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
