"""Pinhole camera: projection, JSON round trip, VTK camera agreement, bad input."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from facevis import FacevisError
from facevis.camera import Camera, calibrate_dlt, marker_correspondences, read_camera, read_points2d, write_camera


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


# --------------------------------------------------------------------------------------------
# Calibration (DLT + refinement)
# --------------------------------------------------------------------------------------------

def _wide_camera():
    R = Rotation.from_rotvec([0.3, -0.5, 0.2]).as_matrix()
    return Camera(width=800, height=600, fx=900.0, fy=880.0, cx=410.0, cy=290.0, R=R, t=np.array([20.0, -10.0, 600.0]))


def _points_in_front(cam, n, rng):
    """Points in a 300 mm box around a spot 600 mm in front of the camera."""
    centre = cam.center + 600.0 * np.asarray(cam.R)[2]
    return centre + rng.uniform(-150, 150, (n, 3))


def test_dlt_recovers_a_known_camera_exactly():
    cam = _wide_camera()
    X = _points_in_front(cam, 40, np.random.default_rng(3))
    got, report = calibrate_dlt(X, cam.project(X), width=800, height=600)
    assert report["n_points"] == 40 and report["refined"]
    assert report["dlt_rms_px"] < 1e-6 and report["rms_px"] < 0.01 and report["max_px"] < 0.01
    np.testing.assert_allclose([got.fx, got.fy, got.cx, got.cy], [900.0, 880.0, 410.0, 290.0], atol=1e-6)
    np.testing.assert_allclose(got.R, cam.R, atol=1e-9)
    np.testing.assert_allclose(got.t, cam.t, atol=1e-6)
    assert abs(report["dlt_skew"]) < 1e-6 and np.linalg.det(got.R) == pytest.approx(1.0)


def test_dlt_alone_recovers_a_known_camera_from_six_points():
    cam = _wide_camera()
    X = _points_in_front(cam, 6, np.random.default_rng(4))
    got, report = calibrate_dlt(X, cam.project(X), width=800, height=600, refine=False)
    assert not report["refined"] and report["rms_px"] == report["dlt_rms_px"] < 1e-6
    np.testing.assert_allclose(got.K, cam.K, atol=1e-5)
    np.testing.assert_allclose(got.center, cam.center, atol=1e-5)


def test_with_noise_the_refinement_lowers_the_error_and_stays_near_the_truth():
    cam = _wide_camera()
    rng = np.random.default_rng(5)
    X = _points_in_front(cam, 200, rng)
    truth_uv = cam.project(X)
    noisy = truth_uv + rng.normal(0.0, 2.0, truth_uv.shape)
    got, report = calibrate_dlt(X, noisy, width=800, height=600)
    assert report["rms_px"] < report["dlt_rms_px"]
    assert report["rms_px"] == pytest.approx(2.0 * np.sqrt(2), rel=0.15)  # the noise floor
    assert np.sqrt(np.mean(np.sum((got.project(X) - truth_uv) ** 2, axis=1))) < 0.6  # far below the noise
    assert got.fx == pytest.approx(900.0, rel=0.02) and got.fy == pytest.approx(880.0, rel=0.02)


def test_square_pixels_and_centred_principal_point_options():
    cam = Camera(width=640, height=480, fx=1200.0, fy=1200.0, cx=320.0, cy=240.0, R=_wide_camera().R,
                 t=_wide_camera().t)
    X = _points_in_front(cam, 30, np.random.default_rng(6))
    got, report = calibrate_dlt(X, cam.project(X) + 0.1, width=640, height=480, square_pixels=True,
                                centre_principal_point=True)
    assert got.fx == got.fy and (got.cx, got.cy) == (320.0, 240.0)
    assert report["square_pixels"] and report["centre_principal_point"] and report["rms_px"] < 0.2


def test_the_digital_speaker_camera_is_recovered_from_its_markers(speaker_dir):
    from facevis.markers import read_markers

    cam = read_camera(speaker_dir / "recording" / "camera.json")
    X = read_markers(speaker_dir / "truth" / "markers_lab.trc").positions[::10].reshape(-1, 3)
    got, report = calibrate_dlt(X, cam.project(X), width=640, height=480)
    assert report["rms_px"] < 0.01
    np.testing.assert_allclose(got.K, cam.K, atol=1e-3)
    np.testing.assert_allclose(got.R, cam.R, atol=1e-6)
    np.testing.assert_allclose(got.t, cam.t, atol=1e-3)


@pytest.mark.parametrize("make, message", [
    (lambda X, uv: (X[:5], uv[:5]), "at least 6"),
    (lambda X, uv: (X, uv[:-1]), "one 2D point per 3D point"),
    (lambda X, uv: (X[:, :2], uv), "shape"),
    (lambda X, uv: (np.where(np.arange(len(X))[:, None] == 3, np.nan, X), uv), "NaN"),
    (lambda X, uv: (np.c_[X[:, :2], np.zeros(len(X))], uv), "coplanar"),
    (lambda X, uv: (np.repeat(X[:1], len(X), axis=0), uv), "coplanar"),
    (lambda X, uv: (X, np.repeat(uv[:1], len(uv), axis=0)), "rank deficient"),
])
def test_bad_calibration_input_is_refused(make, message):
    cam = _wide_camera()
    X = _points_in_front(cam, 12, np.random.default_rng(7))
    X2, uv2 = make(X, cam.project(X))
    with pytest.raises(FacevisError, match=message):
        calibrate_dlt(X2, uv2, width=800, height=600)


def test_calibration_never_modifies_its_input():
    cam = _wide_camera()
    X = _points_in_front(cam, 12, np.random.default_rng(8))
    uv = cam.project(X)
    X0, uv0 = X.copy(), uv.copy()
    calibrate_dlt(X, uv, width=800, height=600)
    np.testing.assert_array_equal(X, X0)
    np.testing.assert_array_equal(uv, uv0)


# --------------------------------------------------------------------------------------------
# 2D points CSV and correspondences
# --------------------------------------------------------------------------------------------

def test_points2d_csv_reads_frames_markers_and_skips_invisible(tmp_path):
    path = tmp_path / "p.csv"
    path.write_text("# picked by hand\nmarker,frame,u,v,confidence\nA,0,10.5,20.25,1\nB,0,,,0\nA,3,11,21,1\n")
    assert read_points2d(path) == {0: {"A": (10.5, 20.25)}, 3: {"A": (11.0, 21.0)}}


@pytest.mark.parametrize("text, message", [
    ("frame,marker,u\n0,A,1\n", "lacks the column"),
    ("frame,marker,u,v\nx,A,1,2\n", "line 2"),
    ("frame,marker,u,v\n0,A,1,2\n0,A,3,4\n", "given twice"),
    ("frame,marker,u,v\n-1,A,1,2\n", ">= 0"),
    ("", "empty"),
])
def test_bad_points2d_files_name_the_file_and_line(tmp_path, text, message):
    path = tmp_path / "bad.csv"
    path.write_text(text)
    with pytest.raises(FacevisError, match=message) as err:
        read_points2d(path)
    assert "bad.csv" in str(err.value)


def test_correspondences_follow_the_video_clock():
    from facevis.markers import MarkerData

    # marker A moves along x at 60 mm/s, sampled at 60 Hz from t = 0
    pos = np.zeros((61, 2, 3))
    pos[:, 0, 0] = np.arange(61)
    pos[:, 1] = np.nan
    markers = MarkerData(pos, ("A", "B"), 60.0)
    pts = {0: {"A": (1.0, 2.0)}, 1: {"A": (3.0, 4.0), "B": (5.0, 6.0)}, 4: {"A": (7.0, 8.0)}, 40: {"A": (0.0, 0.0)}}
    X, uv, info = marker_correspondences(markers, pts, fps=25.0, video_start_s=-0.04)
    # frame 0 at -0.04 s is before the markers; frame 1 at 0 s; frame 4 at 0.12 s = marker frame 7.2
    np.testing.assert_allclose(X[:, 0], [0.0, 7.2])
    np.testing.assert_allclose(uv, [[3.0, 4.0], [7.0, 8.0]])
    assert info["frames_used"] == [1, 4] and info["frames_outside_markers"] == [0, 40]
    assert info["points_missing_3d"] == 1 and info["n_points"] == 2
    with pytest.raises(FacevisError, match="unknown marker"):
        marker_correspondences(markers, {0: {"Z": (0.0, 0.0)}}, fps=25.0, video_start_s=0.0)
    with pytest.raises(FacevisError, match="no 2D points for video frame"):
        marker_correspondences(markers, pts, fps=25.0, video_start_s=0.0, frames=[2])
