"""Pinhole camera: projection, JSON round trip, VTK camera agreement, bad input."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest
from _damage import mutated_json
from scipy.spatial.transform import Rotation

from facevis import FacevisError
from facevis.errors import FileFormatError, InputError
from facevis.evaluation.camera import (
    Camera,
    calibrate_dlt,
    camera_from_json,
    check_camera,
    marker_correspondences,
    read_camera,
    read_points2d,
    write_camera,
)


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


def _set(path, value):
    """A change of the camera JSON: the entry at ``path`` (keys and indices) becomes ``value``."""
    def change(d):
        node = d
        for key in path[:-1]:
            node = node[key]
        node[path[-1]] = value
    return change


@pytest.mark.parametrize("change, message", [
    # missing keys
    (lambda d: d.pop("K"), "lacks K"),
    (lambda d: (d.pop("width"), d.pop("t")), "lacks width, t"),
    # NaN and infinities (JSON's NaN / Infinity literals)
    (_set(["K", 0, 0], float("nan")), "K holds a non-finite"),
    (_set(["K", 1, 2], float("inf")), "K holds a non-finite"),
    (_set(["R", 0, 0], float("nan")), "R holds a non-finite"),
    (_set(["t", 2], float("-inf")), "t holds a non-finite"),
    # image size and focal length: zero, negative, not whole, absurd
    (_set(["width"], 0), "width must be a whole number of pixels in 1..100000, got 0"),
    (_set(["height"], -480), "height must be"),
    (_set(["width"], 640.5), "width must be"),
    (_set(["width"], 10**9), "width must be"),
    (_set(["K", 0, 0], 0.0), "focal length fx .* positive"),
    (_set(["K", 1, 1], -2300.0), "focal length fy .* positive"),
    # not a rotation
    (lambda d: d.update(R=[[1, 0, 0], [0, 1, 0], [0, 0, 2]]), "not a rotation"),
    (lambda d: d.update(R=[[1, 0, 0], [0, 1, 0], [0, 0, -1]]), "reflection"),
    (lambda d: d.update(R=[[0, 0, 0], [0, 0, 0], [0, 0, 0]]), "not a rotation"),
    # wrong types and shapes
    (_set(["width"], "640"), "width must be"),
    (_set(["height"], True), "height must be"),
    (_set(["K"], "identity"), "K must be a list of 3"),
    (_set(["K", 2], [0, 0]), r"K\[2\] must be a list of 3"),
    (_set(["R", 1, 1], "1"), r"R\[1\]\[1\] must be a number"),
    (_set(["R", 1, 1], None), r"R\[1\]\[1\] must be a number"),
    (_set(["t", 0], False), r"t\[0\] must be a number"),
    (lambda d: d.update(t=[1, 2]), "t must be a list of 3, got a list of 2"),
    (lambda d: d.update(t={"x": 1}), "t must be a list of 3"),
    (lambda d: d.update(distortion="none"), "distortion must be a list"),
    (lambda d: d.update(distortion=[0.0] * 20), "distortion must be a list of at most 14"),
    # what the model cannot represent
    (lambda d: d.update(distortion=[0.1, 0, 0, 0, 0]), "distortion is not supported"),
    (_set(["K", 0, 1], 3.0), "skewed K"),
    (_set(["K", 2, 2], 2.0), "K must be"),
    # another format or version
    (lambda d: d.update(format="opencv-yaml"), "format"),
    (lambda d: d.update(version=2), "version 2"),
    (lambda d: d.update(version=True), "version True"),
])
def test_bad_camera_files_name_the_file_and_field(tmp_path, change, message):
    d = _camera().to_json()
    change(d)
    path = tmp_path / "cam.json"
    path.write_text(json.dumps(d))
    with pytest.raises(FileFormatError, match=message) as err:
        read_camera(path)
    assert str(err.value).startswith(str(path) + ": ") and "\n" not in str(err.value)


@pytest.mark.parametrize("content, message", [
    (None, "camera file not found"),
    (b"", "not valid JSON"),
    (b"{\"width\": 640,", "not valid JSON"),
    (b"[1, 2, 3]", "JSON object, got list"),
    (b"\xff\xfe{}", "not UTF-8"),
    (b"[" * 100_000 + b"]" * 100_000, "nested too deeply|not valid JSON"),
    (b'{"width": ' + b"9" * 5000 + b"}", "not valid JSON"),
    (b" " * (2 << 20), "larger than"),
])
def test_damaged_camera_files_give_one_line(tmp_path, content, message):
    path = tmp_path / "cam.json"
    if content is not None:
        path.write_bytes(content)
    with pytest.raises(FileFormatError, match=message) as err:
        read_camera(path)
    assert str(path) in str(err.value) and "\n" not in str(err.value)


def test_a_folder_or_a_fifo_is_refused_without_blocking(tmp_path):
    with pytest.raises(FileFormatError, match="is a directory, expected a camera file"):
        read_camera(tmp_path)
    fifo = tmp_path / "cam.json"
    os.mkfifo(fifo)  # opening it for reading would block until a writer came
    with pytest.raises(FileFormatError, match="not a regular file"):
        read_camera(fifo)
    with pytest.raises(FileFormatError, match="not a regular file"):
        read_points2d(fifo)


def test_the_validating_reader_is_the_one_for_sessions(speaker_dir):
    """read_camera validates fully; camera_from_json does the same on a parsed object."""
    path = speaker_dir / "recording" / "camera.json"
    cam = read_camera(path)
    assert check_camera(cam) is None and cam.source == str(path)
    again = camera_from_json(json.loads(path.read_text()), path)
    np.testing.assert_array_equal(again.K, cam.K)
    with pytest.raises(FileFormatError, match="where.json: width must be"):
        camera_from_json({**cam.to_json(), "width": 0}, "where.json")


def test_an_invalid_camera_is_never_written(tmp_path):
    cam = _camera()
    for bad in (Camera(width=640, height=480, fx=float("nan"), fy=1.0, cx=0.0, cy=0.0, R=cam.R, t=cam.t),
                Camera(width=0, height=480, fx=1.0, fy=1.0, cx=0.0, cy=0.0, R=cam.R, t=cam.t),
                Camera(width=640, height=480, fx=1.0, fy=1.0, cx=0.0, cy=0.0, R=2 * cam.R, t=cam.t)):
        with pytest.raises(InputError, match="invalid camera"):
            write_camera(bad, tmp_path / "c.json")
    assert list(tmp_path.iterdir()) == []


def test_rendering_with_an_off_centre_camera_names_its_file(tmp_path):
    import pyvista as pv

    d = _camera().to_json()
    d["K"][0][2] = 300.0
    path = tmp_path / "off.json"
    path.write_text(json.dumps(d))
    with pytest.raises(FileFormatError, match="off.json: rendering needs the principal point"):
        read_camera(path).apply_to_vtk(pv.Camera())




def _mutated(data, doc):
    return mutated_json(data, doc, depth=5)


def _damaged_bytes(data, doc) -> bytes:
    """The document mutated, or its text cut short or with a few bytes changed (drawn by Hypothesis)."""
    from hypothesis import strategies as st

    how = data.draw(st.sampled_from(["mutate", "truncate", "flip", "random"]), label="damage")
    if how == "mutate":
        return json.dumps(_mutated(data, doc)).encode()
    text = bytearray(json.dumps(doc).encode())
    if how == "truncate":
        return bytes(text[:data.draw(st.integers(0, len(text)), label="cut")])
    if how == "flip":
        for _ in range(data.draw(st.integers(1, 4), label="flips")):
            text[data.draw(st.integers(0, len(text) - 1), label="at")] = data.draw(st.integers(0, 255), label="b")
        return bytes(text)
    return data.draw(st.binary(max_size=200), label="bytes")


def test_property_damaged_camera_json_is_a_camera_or_one_file_error(tmp_path_factory):
    pytest.importorskip("hypothesis")
    from hypothesis import HealthCheck, given, settings
    from hypothesis import strategies as st

    folder = tmp_path_factory.mktemp("camera_property")
    base = _camera().to_json()

    @settings(max_examples=40, deadline=None, derandomize=True,
              suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
    @given(data=st.data())
    def check(data):
        path = folder / "camera.json"
        path.write_bytes(_damaged_bytes(data, base))
        try:
            cam = read_camera(path)
        except FileFormatError as exc:
            assert str(exc).startswith(f"{path}: ") and "\n" not in str(exc)
            return
        assert check_camera(cam) is None
        assert np.all(np.isfinite(cam.project(cam.center + np.asarray(cam.R)[2] * 100.0)))

    check()


def test_vtk_render_agrees_with_projection():
    """A small sphere rendered with the camera lands where Camera.project puts its centre."""
    import pyvista as pv

    from facevis.render.offscreen import ensure_offscreen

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
    from facevis.io.markers import read_markers

    cam = read_camera(speaker_dir / "recording" / "camera.json")
    X = read_markers(speaker_dir / "truth" / "markers_lab.trc").positions[::10].reshape(-1, 3)
    got, report = calibrate_dlt(X, cam.project(X), width=640, height=480)
    assert report["rms_px"] < 0.01
    np.testing.assert_allclose(got.K, cam.K, atol=1e-3)
    np.testing.assert_allclose(got.R, cam.R, atol=1e-6)
    np.testing.assert_allclose(got.t, cam.t, atol=1e-3)


def _line(n):
    return np.outer(np.linspace(-1.0, 1.0, n), [30.0, 10.0, 5.0]) + [0.0, 0.0, 600.0]


@pytest.mark.parametrize("make, message", [
    (lambda X, uv: (X[:5], uv[:5]), "at least 6 correspondences, got 5"),
    (lambda X, uv: (X, uv[:-1]), "one 2D point per 3D point"),
    (lambda X, uv: (X[:, :2], uv), "shape"),
    (lambda X, uv: ([["a", "b", "c"]] * 12, uv), "arrays of numbers"),
    (lambda X, uv: (np.where(np.arange(len(X))[:, None] == 3, np.nan, X), uv), "NaN"),
    (lambda X, uv: (X, np.where(np.arange(len(uv))[:, None] == 3, np.inf, uv)), "finite"),
    (lambda X, uv: (X * 1e200, uv), "beyond"),
    # degenerate: the DLT's SVD used to fail ("SVD did not converge") or meet a rank-deficient system
    (lambda X, uv: (X, np.repeat(uv[:1], len(uv), axis=0)), "all 12 2D points are the same pixel"),
    (lambda X, uv: (X, np.c_[uv[:, 0], 2.0 * uv[:, 0] + 1.0]), "2D points lie on one line"),
    (lambda X, uv: (np.repeat(X[:1], len(X), axis=0), uv), "all 12 3D points are the same point"),
    (lambda X, uv: (_line(len(X)), uv), "3D points are collinear"),
    (lambda X, uv: (np.c_[X[:, :2], np.zeros(len(X))], uv), "3D points are coplanar"),
    (lambda X, uv: (np.tile(X[:3], (4, 1)), np.tile(uv[:3], (4, 1))), "6 distinct correspondences, got 3"),
])
def test_bad_calibration_input_is_refused(make, message):
    cam = _wide_camera()
    X = _points_in_front(cam, 12, np.random.default_rng(7))
    X2, uv2 = make(X, cam.project(X))
    with pytest.raises(InputError, match=message) as err:
        calibrate_dlt(X2, uv2, width=800, height=600)
    assert "\n" not in str(err.value)


@pytest.mark.parametrize("width, height", [(0, 600), (800, -1), (float("nan"), 600), ("800", 600), (10**7, 600)])
def test_calibration_refuses_an_absurd_image_size(width, height):
    cam = _wide_camera()
    X = _points_in_front(cam, 12, np.random.default_rng(7))
    with pytest.raises(InputError, match="image (width|height) must be"):
        calibrate_dlt(X, cam.project(X), width=width, height=height)


def test_property_random_correspondences_calibrate_or_say_why():
    """Random (mostly degenerate) point sets: a valid camera or one InputError, never numpy's LinAlgError."""
    rng = np.random.default_rng(11)
    outcomes = set()
    for trial in range(40):
        n = int(rng.integers(4, 14))
        X = rng.integers(-2, 3, (n, 3)).astype(float) * rng.choice([0.0, 1.0, 100.0], 3)
        uv = rng.integers(0, 4, (n, 2)).astype(float) * rng.choice([0.0, 1.0, 50.0], 2)
        try:
            cam, report = calibrate_dlt(X, uv, width=640, height=480, refine=bool(trial % 2))
        except InputError as exc:
            assert "\n" not in str(exc)
            outcomes.add("refused")
            continue
        assert check_camera(cam) is None and np.isfinite(report["rms_px"])
        outcomes.add("camera")
    assert "refused" in outcomes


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
    ("frame,marker,u,v\n1.5,A,1,2\n", "line 2: frame must be an integer"),
    ("frame,marker,u,v\n" + "9" * 5000 + ",A,1,2\n", "line 2: frame must be an integer"),
    ("frame,marker,u,v\n0,A,1,2\n0,A,3,4\n", "given twice"),
    ("frame,marker,u,v\n0,A,,\n0,A,3,4\n", "line 3: frame 0, marker A given twice"),
    ("frame,marker,u,v\n-1,A,1,2\n", ">= 0"),
    ("frame,marker,u,v\n0,,1,2\n", "marker named"),
    ("", "empty"),
    ("# only a comment\n", "empty"),
    # NaN and infinities
    ("frame,marker,u,v\n0,A,inf,2\n", "line 2: u, v must be finite"),
    ("frame,marker,u,v\n0,A,1,-Infinity\n", "line 2: u, v must be finite"),
    ("frame,marker,u,v\n0,A,nan,2\n", "line 2: u and v must both be given or both be empty"),
    ("frame,marker,u,v\n0,A,1,\n", "line 2: u and v must both be given or both be empty"),
    ("frame,marker,u,v\n0,A,1e300,2\n", "line 2: .* is not a pixel position"),
    ("frame,marker,u,v\n0,A,1,2,3\n1,A,\"open quote\n", "not a readable CSV|line 3"),
    # cut short: a row cut in a number still parses, only the missing line end tells
    ("frame,marker,u,v\n0,A,1,2\n1,A,3,4", "line 3, the last, has no line end: the file looks cut short"),
])
def test_bad_points2d_files_name_the_file_and_line(tmp_path, text, message):
    path = tmp_path / "bad.csv"
    path.write_text(text)
    with pytest.raises(FileFormatError, match=message) as err:
        read_points2d(path)
    assert str(err.value).startswith(str(path)) and "\n" not in str(err.value)


@pytest.mark.parametrize("content, message", [
    (None, "not found"), (b"frame,marker,u,v\n0,A,\xff\xfe,1\n", "not UTF-8"),
    (b"frame,marker,u,v\n0,A\x00,1,2\n", ""),
])
def test_damaged_points2d_files_give_one_line(tmp_path, content, message):
    path = tmp_path / "bad.csv"
    if content is not None:
        path.write_bytes(content)
    try:
        read_points2d(path)
    except FileFormatError as exc:
        assert message in str(exc) and str(path) in str(exc)
    with pytest.raises(FileFormatError, match="is a directory, expected a 2D points file"):
        read_points2d(tmp_path)


def test_nan_for_both_coordinates_means_not_visible(tmp_path):
    path = tmp_path / "p.csv"
    path.write_text("frame,marker,u,v\n0,A,nan,NaN\n0,B,1,2\n")
    assert read_points2d(path) == {0: {"B": (1.0, 2.0)}}


def test_correspondences_follow_the_video_clock():
    from facevis.io.markers import MarkerData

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


def test_correspondences_refuse_frames_beyond_the_video_points_off_the_image_and_bad_clocks():
    from facevis.io.markers import MarkerData

    markers = MarkerData(np.zeros((61, 1, 3)), ("A",), 60.0)
    pts = {0: {"A": (1.0, 2.0)}, 200: {"A": (3.0, 4.0)}}
    with pytest.raises(FileFormatError, match=r"p.csv: video frame\(s\) 200 beyond the video's 156 frames"):
        marker_correspondences(markers, pts, fps=30.0, video_start_s=0.0, source="p.csv", n_video_frames=156)
    with pytest.raises(FileFormatError, match="p.csv: 1 point.* outside the 640 x 480 image.*frame 0, marker A"):
        marker_correspondences(markers, {0: {"A": (-1.0, 2.0)}}, fps=30.0, video_start_s=0.0, source="p.csv",
                               image_size=(640, 480))
    with pytest.raises(FileFormatError, match=r"p.csv: unknown marker\(s\) Z0, Z1, .* and 2 more"):
        marker_correspondences(markers, {0: {f"Z{i}": (0.0, 0.0) for i in range(12)}}, fps=30.0,
                               video_start_s=0.0, source="p.csv")
    for start in (float("nan"), float("inf")):
        with pytest.raises(InputError, match="video start must be a finite"):
            marker_correspondences(markers, pts, fps=30.0, video_start_s=start)
    for fps in (0.0, float("nan"), "x"):
        with pytest.raises(InputError, match="frame rate must be a positive"):
            marker_correspondences(markers, pts, fps=fps, video_start_s=0.0)
    with pytest.raises(InputError, match="numbered from 0"):
        marker_correspondences(markers, pts, fps=30.0, video_start_s=0.0, frames=[-1])


# --------------------------------------------------------------------------------------------
# facevis camera calibrate and facevis video info
# --------------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def speaker_points2d(speaker_dir, tmp_path_factory):
    """Exact projections of the recorded markers in video frames 10..39 of the digital speaker."""
    from facevis.io.markers import read_markers
    from facevis.io.session import load_session

    session = load_session(speaker_dir)
    cam = read_camera(session.camera)
    markers = read_markers(session.markers)
    rows = ["frame,marker,u,v"]
    for k in range(10, 40):
        i = round((session.video_start_s + k / 30.0 - markers.start_time_s) * markers.rate_hz)
        for j, name in enumerate(markers.names):
            p = markers.positions[i, j]
            if np.isfinite(p).all():
                u, v = cam.project(p)
                rows.append(f"{k},{name},{u:.4f},{v:.4f}")
    path = tmp_path_factory.mktemp("points2d") / "points2d.csv"
    path.write_text("\n".join(rows) + "\n")
    return path


def _cli(argv, capsys):
    from facevis_apps.cli import main

    try:
        code = main([str(a) for a in argv])
    except SystemExit as exc:  # argparse refusing an option
        code = exc.code
    return code, capsys.readouterr()


def test_calibrate_command_recovers_the_camera(speaker_dir, speaker_points2d, tmp_path, capsys):
    out = tmp_path / "new" / "camera.json"
    code, io = _cli(["camera", "calibrate", speaker_dir, "--points2d", speaker_points2d, "--out", out,
                     "--centre-principal-point", "--json"], capsys)
    assert code == 0, io.err
    truth = read_camera(speaker_dir / "recording" / "camera.json")
    np.testing.assert_allclose(read_camera(out).K, truth.K, rtol=1e-3)


@pytest.mark.parametrize("rows, message", [
    (["10,ULC,100,100", "10,ULR,100,100", "11,ULC,100,100", "11,ULR,100,100", "12,ULC,100,100", "12,ULR,100,100",
      "13,ULL,100,100"], "all 7 2D points are the same pixel"),
    (["10,ULC,100,100", "11,ULR,101,100", "12,ULC,102,101"], "3 usable correspondences.* at least 6"),
    (["10,ULC,100,nan"], "line 2: u and v must both be given"),
    (["10,ULC,inf,100"], "line 2: u, v must be finite"),
    (["10,NOSE,100,100"], "unknown marker.*NOSE"),
    (["400,ULC,100,100"], "400 beyond the video's 156 frames"),
    (["10,ULC,900,100"], "outside the 640 x 480 image"),
])
def test_calibrate_command_refuses_bad_points_in_one_line(speaker_dir, tmp_path, capsys, rows, message):
    points = tmp_path / "p.csv"
    points.write_text("frame,marker,u,v\n" + "\n".join(rows) + "\n")
    out = tmp_path / "camera.json"
    code, io = _cli(["camera", "calibrate", speaker_dir, "--points2d", points, "--out", out], capsys)
    assert code == 2
    line = io.err.strip()
    assert line.startswith("facevis camera: error: ") and "\n" not in line and "Traceback" not in line
    assert "p.csv" in line and __import__("re").search(message, line), line
    assert not out.exists()


@pytest.mark.parametrize("option", [["--video-start", "nan"], ["--video-start", "inf"], ["--video-start", "-1e300"],
                                    ["--video-start", "soon"], ["--frames", "-1"], ["--frames", "1.5"]])
def test_calibrate_command_refuses_absurd_options_at_the_parser(speaker_dir, speaker_points2d, tmp_path, capsys,
                                                                option):
    out = tmp_path / "camera.json"
    code, io = _cli(["camera", "calibrate", speaker_dir, "--points2d", speaker_points2d, "--out", out, *option],
                    capsys)
    assert code == 2 and f"argument {option[0]}" in io.err and "Traceback" not in io.err
    assert not out.exists()


def test_calibrate_command_refuses_frames_beyond_the_video(speaker_dir, speaker_points2d, tmp_path, capsys):
    code, io = _cli(["camera", "calibrate", speaker_dir, "--points2d", speaker_points2d, "--out",
                     tmp_path / "c.json", "--frames", "12", "500"], capsys)
    assert code == 2 and "--frames 500: beyond the 156 frames" in io.err


def test_calibrate_command_never_writes_over_an_input_or_into_a_file(speaker_dir, speaker_points2d, tmp_path,
                                                                     capsys):
    before = speaker_points2d.read_bytes()
    afile = tmp_path / "afile"
    afile.write_text("keep")
    link = tmp_path / "link.csv"
    os.link(speaker_points2d, link)
    cases = [(speaker_points2d, "overwrite the input"), (link, "overwrite the input"),
             (speaker_dir / "recording" / "camera.json", "overwrite the input"),
             (speaker_dir / "session.toml", "overwrite the input"),
             (tmp_path, "is a folder"), (afile / "camera.json", "is a file, not a folder")]
    for out, message in cases:
        code, io = _cli(["camera", "calibrate", speaker_dir, "--points2d", link if out == link else speaker_points2d,
                         "--out", out], capsys)
        assert code == 2 and message in io.err, (out, io.err)
    assert speaker_points2d.read_bytes() == before and afile.read_text() == "keep"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["afile", "link.csv"]


def test_video_info_on_damaged_files_gives_one_line(speaker_dir, tmp_path, capsys, monkeypatch):
    import facevis.io.video

    video = speaker_dir / "recording" / "video.mp4"
    cut = tmp_path / "cut.mp4"
    cut.write_bytes(video.read_bytes()[:2000])
    junk = tmp_path / "junk.mp4"
    junk.write_bytes(b"not a video at all")
    for path in (cut, junk, tmp_path / "missing.mp4", tmp_path):
        code, io = _cli(["video", "info", path], capsys)
        assert code == 2 and io.err.startswith("facevis video: error: ") and io.err.count("\n") == 1, io.err
    # whatever the reader raises on a damaged file, or a result without a frame rate, is one line too
    real = facevis.io.video.video_info
    for fake in (lambda p: b"\x9e".decode(), lambda p: {**real(p), "fps": float("nan")},
                 lambda p: {**real(p), "width": 0}):
        monkeypatch.setattr(facevis.io.video, "video_info", fake)
        code, io = _cli(["video", "info", video, "--json"], capsys)
        assert code == 2 and io.err.startswith(f"facevis video: error: {video}: ") and io.err.count("\n") == 1
        assert io.out == ""
