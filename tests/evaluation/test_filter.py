"""MarkerErrorField (the VTK layer of the error field) and geodesic distances along the mesh."""

from __future__ import annotations

import numpy as np
import pytest
import pyvista as pv

from facevis import FacevisError
from facevis.evaluation.filter import MarkerErrorField, mesh_error_field
from facevis.evaluation.geodesics import geodesic_distances
from facevis.kinematics.synthesis import BlendShapes


def _grid(n=21, step=2.0):
    plane = pv.Plane(i_size=(n - 1) * step, j_size=(n - 1) * step, i_resolution=n - 1,
                     j_resolution=n - 1).triangulate()
    return plane


def _marked(mesh, nodes, names):
    m = mesh.copy()
    marker = np.full(m.n_points, -1, dtype=np.int64)
    marker[list(nodes)] = np.arange(len(nodes))
    m.point_data["marker"] = marker
    m.field_data["marker_names"] = np.array(names)
    return m


def _slit():
    """A U: two arms 2 mm apart joined at one end (a mouth slit in miniature)."""
    a = pv.Plane(center=(0, 6, 0), i_size=40, j_size=10, i_resolution=20, j_resolution=5).triangulate()
    b = pv.Plane(center=(0, -6, 0), i_size=40, j_size=10, i_resolution=20, j_resolution=5).triangulate()
    bridge = pv.Plane(center=(-22, 0, 0), i_size=4, j_size=22, i_resolution=2, j_resolution=11).triangulate()
    return (a + b + bridge).clean(tolerance=1e-6)


def test_geodesic_on_a_plane_is_euclidean_within_the_edge_zigzag():
    g = _grid()
    pts = np.asarray(g.points)
    src = [int(np.argmin(np.linalg.norm(pts, axis=1)))]
    d = geodesic_distances(pts, g.regular_faces, src)[:, 0]
    e = np.linalg.norm(pts - pts[src[0]], axis=1)
    far = e > 5
    assert np.all(d >= e - 1e-4) and np.max(d[far] / e[far]) < 1.09
    np.testing.assert_allclose(d[e < 1e-9], 0.0)


def test_geodesic_goes_round_a_slit_and_respects_the_limit():
    u = _slit()  # across the gap it is far along the surface
    pts = np.asarray(u.points)
    top = int(np.argmin(np.linalg.norm(pts - [20, 1, 0], axis=1)))
    bottom = int(np.argmin(np.linalg.norm(pts - [20, -1, 0], axis=1)))
    d = geodesic_distances(pts, u.regular_faces, [top])[:, 0]
    assert np.linalg.norm(pts[top] - pts[bottom]) == pytest.approx(2.0)
    assert d[bottom] > 80  # round the bridge: about 2 x 42 mm
    cut = geodesic_distances(pts, u.regular_faces, [top], limit=30.0)[:, 0]
    assert np.isinf(cut[bottom]) and np.isfinite(cut[top])


def test_filter_is_exact_at_the_markers_and_zero_for_zero_error():
    g = _grid()
    nodes = [30, 200, 410]
    mesh = _marked(g, nodes, ["A", "B", "C"])
    pts = np.asarray(mesh.points)
    offsets = np.array([[0, 0, 1.0], [0, 0, -2.0], [0.0, 3.0, 0]])
    out = mesh_error_field(mesh, ["C", "A", "B"], pts[[410, 30, 200]] + offsets[[2, 0, 1]])
    np.testing.assert_allclose(out.point_data["error_mm"][nodes], [1.0, 2.0, 3.0], atol=1e-12)
    np.testing.assert_allclose(out.point_data["error_vector_mm"][nodes], offsets, atol=1e-12)
    np.testing.assert_allclose(out.field_data["marker_residual_mm"], [3.0, 1.0, 2.0])
    zero = mesh_error_field(mesh, ["A", "B", "C"], pts[nodes], distance="geodesic")
    f = zero.point_data["error_mm"]
    assert np.all(f[np.isfinite(f)] == 0.0) and np.isfinite(f).sum() > 100
    assert "error_mm" not in mesh.point_data  # the input is untouched


def test_geodesic_field_does_not_leak_across_a_slit():
    u = _slit()
    pts = np.asarray(u.points)
    top = int(np.argmin(np.linalg.norm(pts - [18, 1, 0], axis=1)))
    bottom = int(np.argmin(np.linalg.norm(pts - [18, -1, 0], axis=1)))
    mesh = _marked(u, [top, bottom], ["upper", "lower"])
    measured = pts[[top, bottom]] + [[0, 0, 4.0], [0, 0, 0.0]]
    near_lower = (np.linalg.norm(pts - pts[bottom], axis=1) < 4.5) & (pts[:, 1] < 0)  # on the lower arm
    eu = mesh_error_field(mesh, ["upper", "lower"], measured, radius=5.0).point_data["error_mm"]
    geo = mesh_error_field(mesh, ["upper", "lower"], measured, radius=5.0,
                           distance="geodesic").point_data["error_mm"]
    assert np.nanmax(eu[near_lower]) > 1.0           # the straight line leaks the upper error onto the lower arm
    assert np.nanmax(geo[near_lower]) == pytest.approx(0.0)  # along the surface it does not


def test_filter_follows_blend_shapes_through_time_and_reexecutes_on_new_markers():
    g = _grid(11)
    nodes = [5, 60, 115]
    base = _marked(g, nodes, ["A", "B", "C"])
    moved = base.copy()
    moved.points = np.asarray(base.points) + [0.0, 0.0, 1.0]
    blend = BlendShapes()
    blend.AddInputDataObject(0, base)
    blend.AddInputDataObject(0, moved)
    times = np.array([0.0, 0.5])
    blend.SetWeights(times, [[1.0, 0.0], [0.0, 1.0]])
    measured = np.stack([np.asarray(base.points)[nodes]] * 2)  # the markers never move
    f = MarkerErrorField()
    f.SetInputConnection(blend.GetOutputPort())
    f.SetMarkers(["A", "B", "C"], measured, times)
    f.UpdateTimeStep(0.0)
    assert f.error is None
    np.testing.assert_allclose(pv.wrap(f.GetOutputDataObject(0)).field_data["marker_residual_mm"], 0.0)
    f.UpdateTimeStep(0.5)
    out = pv.wrap(f.GetOutputDataObject(0))
    np.testing.assert_allclose(out.field_data["marker_residual_mm"], 1.0)
    np.testing.assert_allclose(out.field_data["time"], [0.5])
    f.SetMarkers(["A", "B", "C"], measured + [0.0, 0.0, 3.0], times)
    f.UpdateTimeStep(0.5)
    np.testing.assert_allclose(pv.wrap(f.GetOutputDataObject(0)).field_data["marker_residual_mm"], 2.0)


def test_bad_input_is_named():
    g = _grid(5)
    mesh = _marked(g, [0, 3], ["A", "B"])
    with pytest.raises(FacevisError, match="have no node on the mesh"):
        mesh_error_field(mesh, ["A", "Z"], np.zeros((2, 3)))
    with pytest.raises(FacevisError, match="no 'marker' point array"):
        mesh_error_field(g, ["A"], np.zeros((1, 3)))
    with pytest.raises(FacevisError, match="unknown distance"):
        MarkerErrorField().SetDistance("manhattan")
    with pytest.raises(FacevisError, match="expected \\(2, 3\\)"):
        MarkerErrorField().SetMarkers(["A", "B"], np.zeros((3, 3)))
    with pytest.raises(FacevisError, match="source nodes"):
        geodesic_distances(np.zeros((3, 3)), [[0, 1, 2]], [7])


def test_a_shortcut_that_is_also_an_edge_counts_once():
    # a tetrahedron: across each edge the unfolded opposite vertices are joined by another edge
    pts = np.array([[0.0, 0, 0], [1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0]])
    tets = [[0, 1, 2], [0, 1, 3], [0, 2, 3], [1, 2, 3]]
    d = geodesic_distances(pts, tets, [0])[:, 0]
    np.testing.assert_allclose(d, [0.0, 1.0, 1.0, 1.0])


def test_filter_keeps_the_mesh_time_and_reads_quads():
    g = pv.Plane(i_size=40, j_size=40, i_resolution=10, j_resolution=10)  # quads
    mesh = _marked(g, [10, 60], ["A", "B"])
    mesh.field_data["time"] = np.array([2.5])
    pts = np.asarray(mesh.points)
    out = mesh_error_field(mesh, ["A", "B"], pts[[10, 60]] + [0, 0, 1.0], distance="geodesic")
    np.testing.assert_allclose(out.field_data["time"], [2.5])
    np.testing.assert_allclose(out.point_data["error_mm"][[10, 60]], 1.0)
    far = np.linalg.norm(pts - pts[10], axis=1) > 60
    assert np.isnan(out.point_data["error_mm"][far]).all()  # beyond the reach: no evidence
