"""Pinhole camera: projection, JSON round trip, VTK camera agreement, bad input."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from facevis import FacevisError
from facevis.camera import Camera, read_camera, write_camera


def _camera():
    R = Rotation.from_rotvec([0.1, -0.2, 0.05]).as_matrix()
    return Camera(width=640, height=480, fx=1500.0, fy=1500.0, cx=320.0, cy=240.0, R=R, t=np.array([10.0, -5.0, 900.0]))


def test_projection_of_the_optical_axis_is_the_principal_point():
    cam = _camera()
    on_axis = cam.center + 500.0 * np.asarray(cam.R)[2]
    np.testing.assert_allclose(cam.project(on_axis), [320.0, 240.0], atol=1e-9)


def test_json_round_trip(tmp_path):
    cam = _camera()
    path = write_camera(cam, tmp_path / "camera.json")
    back = read_camera(path)
    np.testing.assert_allclose(back.K, cam.K)
    np.testing.assert_allclose(back.R, cam.R)
    np.testing.assert_allclose(back.t, cam.t)


@pytest.mark.parametrize("change, message", [
    (lambda d: d.pop("K"), "needs"),
    (lambda d: d.update(R=[[1, 0, 0], [0, 1, 0], [0, 0, 2]]), "rotation"),
    (lambda d: d.update(distortion=[0.1, 0, 0, 0, 0]), "distortion"),
    (lambda d: d.update(t=[1, 2]), "length 3"),
])
def test_bad_camera_files_name_the_file(tmp_path, change, message):
    d = _camera().to_json()
    change(d)
    path = tmp_path / "cam.json"
    path.write_text(json.dumps(d))
    with pytest.raises(FacevisError, match=message) as err:
        read_camera(path)
    assert "cam.json" in str(err.value)


def test_vtk_render_agrees_with_projection():
    """A small sphere rendered with the camera lands where Camera.project puts its centre."""
    import pyvista as pv

    from facevis._gl import ensure_offscreen

    ensure_offscreen()
    cam = Camera(width=320, height=240, fx=600.0, fy=600.0, cx=160.0, cy=120.0, R=_camera().R, t=_camera().t)
    target = cam.center + 800.0 * np.asarray(cam.R)[2] + 60.0 * np.asarray(cam.R)[0] - 40.0 * np.asarray(cam.R)[1]
    theme = pv.themes.Theme()
    theme.multi_samples = 0
    p = pv.Plotter(off_screen=True, window_size=[cam.width, cam.height], theme=theme)
    p.set_background("black")
    p.add_mesh(pv.Sphere(radius=4.0, center=target, theta_resolution=40, phi_resolution=40), color="white",
               lighting=False)
    cam.apply_to_plotter(p)
    img = np.asarray(p.screenshot(return_img=True))[:, :, 0].astype(float)
    p.close()
    v, u = np.nonzero(img > 128)
    centroid = np.array([u.mean() + 0.5, v.mean() + 0.5])
    np.testing.assert_allclose(centroid, cam.project(target), atol=0.5)
