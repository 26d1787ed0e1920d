"""BlendShapes, the local correction and the ParaView time series."""

from __future__ import annotations

import numpy as np
import pytest
import pyvista as pv
from vtkmodules.vtkCommonExecutionModel import vtkStreamingDemandDrivenPipeline

from facevis import FacevisError
from facevis.kinematics.synthesis import BlendShapes, local_correction, write_time_series
from facevis.kinematics.weights import blend


def _basis(n_shapes=3, seed=0):
    rng = np.random.default_rng(seed)
    base = pv.Sphere(radius=50.0, theta_resolution=16, phi_resolution=12)
    meshes = []
    for _ in range(n_shapes):
        m = base.copy()
        m.points = np.asarray(base.points) + rng.normal(scale=2.0, size=(base.n_points, 3))
        meshes.append(m)
    return meshes


def _blend(meshes, times, weights):
    b = BlendShapes()
    for m in meshes:
        b.AddInputDataObject(0, m)
    b.SetWeights(times, weights)
    return b


def test_weight_one_on_shape_j_reproduces_shape_j_exactly():
    meshes = _basis()
    times = np.array([0.0, 0.5, 1.0])
    b = _blend(meshes, times, np.eye(3))
    for j, t in enumerate(times):
        b.update(t)
        out = pv.wrap(b.GetOutputDataObject(0))
        np.testing.assert_array_equal(out.points, meshes[j].points)
        assert out.field_data["frame"][0] == j


def test_time_steps_are_published_and_the_nearest_frame_is_output():
    meshes = _basis()
    times = np.arange(5) / 60.0
    w = np.random.default_rng(1).normal(size=(5, 3))
    b = _blend(meshes, times, w)
    b.UpdateInformation()
    info = b.GetOutputInformation(0)
    np.testing.assert_allclose(info.Get(vtkStreamingDemandDrivenPipeline.TIME_STEPS()), times)
    np.testing.assert_allclose(info.Get(vtkStreamingDemandDrivenPipeline.TIME_RANGE()), [0.0, 4 / 60])
    b.update(2.4 / 60)
    out = pv.wrap(b.GetOutputDataObject(0))
    expected = blend(np.stack([m.points for m in meshes]), w[2])
    np.testing.assert_allclose(out.points, expected, atol=1e-9)


def test_a_basis_mesh_of_another_topology_is_refused():
    meshes = _basis(2)
    other = pv.Sphere(theta_resolution=10, phi_resolution=8)
    b = _blend([meshes[0], other], [0.0], [[0.5, 0.5]])
    with pytest.raises(FacevisError, match="another topology"):
        b.update()


def test_weights_must_match_the_frames_and_the_shapes():
    b = BlendShapes()
    with pytest.raises(FacevisError, match="one time per frame"):
        b.SetWeights([0.0, 1.0], np.ones((3, 2)))
    with pytest.raises(FacevisError, match="increase"):
        b.SetWeights([1.0, 0.0], np.ones((2, 2)))
    b2 = _blend(_basis(2), [0.0], [[1.0, 0.0, 0.0]])
    with pytest.raises(FacevisError, match="2 basis meshes connected for 3 weight columns"):
        b2.update()


def test_local_correction_meets_the_markers_and_stays_local():
    rng = np.random.default_rng(2)
    pts = rng.uniform(-100, 100, size=(2000, 3))
    nodes = np.array([3, 50, 700])
    target = pts[nodes] + np.array([[1.0, -2.0, 0.5], [0.0, 1.5, 1.0], [np.nan, np.nan, np.nan]])
    out = local_correction(pts, nodes, target, radius=10.0)
    np.testing.assert_allclose(out[nodes[:2]], target[:2], atol=1e-9)
    far = np.min(np.linalg.norm(pts[:, None] - pts[nodes[:2]][None], axis=2), axis=1) > 60.0
    assert np.abs(out[far] - pts[far]).max() < 1e-6
    np.testing.assert_array_equal(local_correction(pts, nodes, np.full((3, 3), np.nan)), pts)


def test_blend_with_correction_meets_the_measured_markers():
    meshes = _basis()
    nodes = np.array([0, 10, 20, 30])
    measured = np.stack([meshes[1].points[nodes] + 0.7, meshes[2].points[nodes] - 0.4])
    b = _blend(meshes, [0.0, 1.0], [[0.2, 0.5, 0.3], [0.0, 0.0, 1.0]])
    b.SetCorrection(nodes, measured, radius=15.0)
    b.update(1.0)
    out = pv.wrap(b.GetOutputDataObject(0))
    np.testing.assert_allclose(out.points[nodes], measured[1], atol=1e-8)


def test_time_series_is_a_paraview_collection(tmp_path):
    meshes = _basis()
    times = np.arange(4) / 60.0
    b = _blend(meshes, times, np.tile(np.eye(3)[[0]], (4, 1)))
    pvd = write_time_series(b, tmp_path, name="face")
    reader = pv.get_reader(str(pvd))
    np.testing.assert_allclose(reader.time_values, times, atol=1e-9)
    reader.set_active_time_value(reader.time_values[2])
    block = reader.read()[0]
    np.testing.assert_allclose(block.points, meshes[0].points, atol=1e-6)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["face", "face.pvd"]


def test_blending_never_modifies_the_basis_meshes():
    meshes = _basis()
    before = [np.array(m.points) for m in meshes]
    b = _blend(meshes, [0.0, 1.0], [[0.3, 0.3, 0.4], [1.0, 2.0, -2.0]])
    b.SetCorrection([0, 5], np.ones((2, 2, 3)))
    for t in (0.0, 1.0, 0.0):
        b.update(t)
    for m, p in zip(meshes, before):
        np.testing.assert_array_equal(m.points, p)
