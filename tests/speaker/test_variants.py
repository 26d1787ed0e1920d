"""The family of digital speakers (``facevis sample build --variant NAME``): each variant's defining property.

Every property is measured from the files a build writes (marks, C3D, manifest, truth), not from the
generator's constants.  One build per variant, shared by the whole test session (without video).
"""

from __future__ import annotations

import json
import tomllib

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from facevis.conventions import BASIS_SHAPES
from facevis.io.echo import read_echo
from facevis.io.markers import read_markers
from facevis.io.session import load_session
from facevis.io.texture import read_texture
from facevis.speaker.variants import VARIANTS

NAMES = [n for n in VARIANTS if n != "default"]
#: The arc radius (mm per radian) at which issue 13's real head was measured.
ARC = 85.0


@pytest.fixture(scope="session")
def built(speaker_variant):
    """Variant name -> its session folder (the shared, session-wide builds of tests/conftest.py)."""
    return speaker_variant


def _truth(root, name):
    return json.loads((root / "truth" / name).read_text())


def proportions(marks) -> dict:
    """Issue 13's proportions from a scan's marks: arc lengths at 85 mm/rad (half the right-left spread), mm."""
    c = {k: np.asarray(v, dtype=np.float64) for k, v in marks["contours"].items()}
    er, el, lips, jaw = c["eye_right"], c["eye_left"], c["lips_outer"], c["jaw"]

    def half_arc(a, b):
        return abs(a[0] - b[0]) / 2 * ARC

    eye_line = np.mean([er[0, 1], er[6, 1], el[0, 1], el[6, 1]])  # the four eye corners
    mouth_line = np.mean([lips[0, 1], lips[8, 1]])                # the mouth corners
    brow_line = np.mean(np.concatenate([c["brow_right"][:, 1], c["brow_left"][:, 1]]))
    return {"outer_eye": half_arc(er[0], el[0]), "inner_eye": half_arc(er[6], el[6]),
            "mouth": half_arc(lips[0], lips[8]), "jaw": half_arc(jaw[0], jaw[-1]),
            "eye_to_mouth": eye_line - mouth_line, "eye_to_brow": brow_line - eye_line,
            "mouth_to_chin": mouth_line - jaw[:, 1].min()}


def _head_up_from_markers(rec, top, bottom):
    """Unit vectors (lab) from the mean of ``bottom`` markers to the mean of ``top`` markers, per frame."""
    d = np.nanmean(rec.select(top).positions, axis=1) - np.nanmean(rec.select(bottom).positions, axis=1)
    return d / np.linalg.norm(d, axis=1, keepdims=True)


# --- every variant ------------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", NAMES)
def test_every_variant_passes_check_session(built, name):
    from facevis.pipeline.validate import check_session

    session = load_session(built(name))
    facts = check_session(session, stages=("fit", "solve", "video"))
    assert facts["markers"]["n_frames"] == 300
    assert set(session.shapes) == set(BASIS_SHAPES)


@pytest.mark.parametrize("name", NAMES)
def test_every_variant_has_its_full_truth(built, name):
    from facevis.evaluation.reference import load_reference

    root = built(name)
    session = load_session(root)
    model = _truth(root, "model.json")
    assert model["variant"]["name"] == name
    # the truth protocol: the variant's own reference, consistent with the truth files it wrote
    ref = load_reference(session)
    pose = np.loadtxt(root / "truth" / "head_pose.csv", delimiter=",", skiprows=1)
    k = 123
    R, t = ref.lab_from_head(pose[k, 0])
    np.testing.assert_allclose(R[0], Rotation.from_rotvec(pose[k, 1:4]).as_matrix(), atol=1e-6)
    np.testing.assert_allclose(t[0], pose[k, 4:7], atol=1e-5)
    clean = read_markers(root / "truth" / "markers_lab.trc")
    assert clean.names == session.face_markers + session.head_markers
    np.testing.assert_allclose(ref.true_markers(clean.times[[0, k]], frame="lab"), clean.positions[[0, k]],
                               atol=2e-5)
    surface = ref.reference_surface(float(clean.times[k]), "lab", 2.0)
    _, closest = surface.find_closest_cell(clean.positions[k], return_closest_point=True)
    assert np.linalg.norm(closest - clean.positions[k], axis=1).max() < 0.2  # on the 1 x 0.8 mm surface grid
    # the scans see the variant's geometry where its truth puts the markers
    scans = _truth(root, "scans.json")
    scan = read_echo(session.scans["neutral"].file)
    err = []
    for m in session.face_markers:
        tm = scans["neutral"]["markers"][m]
        i, j = int(round(tm["theta"] / scan.lgincr)), int(round(tm["height"] / scan.ltincr)) + scan.nlt // 2
        if np.isfinite(scan.radius[i, j]):
            err.append(scan.radius[i, j] - tm["r"])
    assert len(err) >= 0.8 * len(session.face_markers)
    assert np.sqrt(np.mean(np.square(err))) < 0.6  # noise, quantization and the nearest sample


def test_variants_are_deterministic(built, tmp_path):
    """The same seed rebuilds the same arrays (the warped, most derived variant)."""
    from facevis.speaker.build import build_session

    a = built("real-proportions")
    b = build_session(tmp_path / "again", video=False, variant="real-proportions")
    for shape in ("neutral", "open"):
        ea, eb = read_echo(a / "scans" / f"{shape}.echo"), read_echo(b / "scans" / f"{shape}.echo")
        np.testing.assert_array_equal(ea.radius, eb.radius)
        np.testing.assert_array_equal(read_texture(a / "scans" / f"{shape}.png"),
                                      read_texture(b / "scans" / f"{shape}.png"))
        assert json.loads((a / "marks" / f"{shape}.json").read_text()) == \
            json.loads((b / "marks" / f"{shape}.json").read_text())
    np.testing.assert_array_equal(read_markers(a / "recording" / "markers.c3d").positions,
                                  read_markers(b / "recording" / "markers.c3d").positions)
    assert _truth(a, "model.json") == _truth(b, "model.json")


def test_the_default_build_records_no_variant(speaker_dir):
    """The shipped session is the default (tests/speaker/test_digital_speaker.py rebuilds it file by file)."""
    import facevis.speaker.truth as truth

    assert "variant" not in _truth(speaker_dir, "model.json")
    assert truth.reference_for(speaker_dir) is truth


def test_reference_for_names_the_file_when_the_variant_is_unknown(tmp_path):
    from facevis.errors import FileFormatError
    from facevis.speaker.truth import reference_for

    (tmp_path / "truth").mkdir()
    (tmp_path / "truth" / "model.json").write_text(json.dumps({"variant": {"name": "no-such-speaker"}}))
    with pytest.raises(FileFormatError, match=r"model\.json: variant 'no-such-speaker'"):
        reference_for(tmp_path)
    with pytest.raises(FileFormatError, match="cannot read"):
        reference_for(tmp_path / "elsewhere")


# --- real proportions ---------------------------------------------------------------------------------------

REAL = {"outer_eye": 60.0, "inner_eye": 26.0, "mouth": 30.0, "jaw": 96.0, "eye_to_mouth": 68.0,
        "eye_to_brow": 22.0, "mouth_to_chin": 40.0}


def test_real_proportions_are_measured_on_the_marks(built, speaker_dir):
    root = built("real-proportions")
    got = proportions(json.loads((root / "marks" / "neutral.json").read_text()))
    for key, want in REAL.items():
        assert abs(got[key] - want) < 2.0, (key, got[key], want)
    # the measurement is not vacuous: today's speaker has its own, different proportions
    today = proportions(json.loads((speaker_dir / "marks" / "neutral.json").read_text()))
    assert today["outer_eye"] < 46 and today["jaw"] < 70 and today["eye_to_mouth"] < 55


def test_real_proportions_warp_is_smooth_fold_free_and_symmetric():
    from facevis.speaker.warp import real_proportions_warp

    w = real_proportions_warp()
    s, h = np.meshgrid(np.linspace(-153.0, 153.0, 307), np.linspace(-128.0, 118.0, 247))
    det = w.jacobian_det(s, h)
    assert det.min() > 0.3
    e = 1e-4  # the analytic determinant is the determinant of the warp (central differences)
    s1, h1 = w(s + e, h)
    s0, h0 = w(s - e, h)
    s3, h3 = w(s, h + e)
    s2, h2 = w(s, h - e)
    fd = ((s1 - s0) * (h3 - h2) - (s3 - s2) * (h1 - h0)) / (4 * e * e)
    np.testing.assert_allclose(fd, det, atol=1e-4)
    ws, wh = w(s, h)
    np.testing.assert_array_equal(w(-s, h)[0], -ws)
    np.testing.assert_array_equal(w(-s, h)[1], wh)


def test_real_proportions_texture_follows_the_warp(built):
    """The marker dots and the lips are painted where the warped geometry puts them."""
    root = built("real-proportions")
    scans = _truth(root, "scans.json")
    scan = read_echo(root / "scans" / "neutral.echo")
    tex = read_texture(root / "scans" / "neutral.png", shape=(scan.nlg, scan.nlt)).astype(int)
    for m in ("ULC", "LCR", "JWL", "CUR"):
        tm = scans["neutral"]["markers"][m]
        r, g, b = tex[int(round(tm["theta"] / scan.lgincr)), int(round(tm["height"] / scan.ltincr)) + scan.nlt // 2]
        assert b > r and b > g, (m, r, g, b)


def test_real_proportions_keep_todays_generic_mesh(built, speaker_dir):
    root = built("real-proportions")
    for f in ("contours.json",):
        assert json.loads((root / "generic" / f).read_text()) == json.loads((speaker_dir / "generic" / f).read_text())


# --- lab frames ---------------------------------------------------------------------------------------------


def test_lab_y_up_maps_the_head_up_to_lab_plus_y(built):
    root = built("lab-y-up")
    session = load_session(root)
    assert session.lab_up == (0.0, 1.0, 0.0)
    pose = np.loadtxt(root / "truth" / "head_pose.csv", delimiter=",", skiprows=1)
    R = Rotation.from_rotvec(pose[:, 1:4]).as_matrix()
    up, front = R[:, :, 1], R[:, :, 2]
    assert np.degrees(np.arccos(up[:, 1])).max() < 6.0  # the head nods and tilts by a few degrees
    assert abs(front[:, 1]).max() < 0.1                    # the face looks along a horizontal axis ...
    lab_front = np.asarray(session.lab_front)
    assert np.degrees(np.arccos(front @ lab_front)).max() < 6.0  # ... the one the manifest names
    # the recorded markers agree: chin to forehead points up the lab's +y
    rec = read_markers(session.markers)
    d = _head_up_from_markers(rec, ["HFC"], ["CHN"])
    assert (d[:, 1] > 0.9).all()
    # and another origin than today's
    assert np.linalg.norm(np.nanmean(rec.positions, axis=(0, 1)) - [40.0, 1500.0, 1150.0]) > 500.0


def test_lab_rotated_is_off_axis_and_the_manifest_gives_no_lab_axes(built):
    root = built("lab-rotated")
    raw = tomllib.loads((root / "session.toml").read_text())
    assert "up" not in raw["markers"] and "front" not in raw["markers"]
    assert load_session(root).lab_up is None and load_session(root).lab_front is None
    rec = read_markers(load_session(root).markers)
    d = np.nanmean(_head_up_from_markers(rec, ["HFC"], ["CHN"]), axis=0)
    assert np.abs(d).max() < 0.9  # the face's up is along no lab axis
    R = np.asarray(_truth(root, "model.json")["lab_from_reference_head"]["R"])
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) > 0
    assert np.degrees(np.arccos(np.abs(R).max())) > 30.0  # every head axis 30 degrees or more off every lab axis


# --- another marker layout ----------------------------------------------------------------------------------


def test_markers24_have_their_own_names_in_the_c3d_the_marks_and_the_manifest(built):
    root = built("markers24")
    session = load_session(root)
    assert len(session.face_markers) == 24 and len(session.head_markers) == 4
    default = set(VARIANTS["default"].layout.markers)
    assert not (set(session.face_markers) | set(session.head_markers)) & default
    rec = read_markers(session.markers)
    assert rec.names == session.face_markers + session.head_markers
    for shape in session.shapes:
        marks = json.loads(session.scans[shape].marks.read_text())
        assert list(marks["markers"]) == list(session.face_markers), shape
    assert set(session.lip_markers) <= set(session.face_markers)
    assert set(session.registration_exclude) < set(session.face_markers)
    # cheek markers that move with the jaw, and ones that do not
    head = read_markers(root / "truth" / "markers_head.trc")
    moving = head.select(["R_LCHEEK", "L_LCHEEK"]).positions
    still = head.select(["R_ZYGO", "L_ZYGO"]).positions
    assert np.ptp(moving[:, :, 1], axis=0).min() > 5.0
    assert np.ptp(still, axis=0).max() < 0.5
    assert {"R_LCHEEK", "L_LCHEEK"} <= set(session.registration_exclude)
    assert not {"R_ZYGO", "L_ZYGO"} & set(session.registration_exclude)
    hp = head.select(list(session.head_markers)).positions
    assert np.abs(hp - hp[0]).max() < 1e-5


# --- no video, shared frame ---------------------------------------------------------------------------------


def test_no_video_has_neither_video_nor_camera(built):
    root = built("no-video")
    session = load_session(root)
    assert session.video is None and session.camera is None
    assert not (root / "recording" / "video.mp4").exists() and not (root / "recording" / "camera.json").exists()
    assert "video" not in tomllib.loads((root / "session.toml").read_text())
    # the other variants keep their camera (a --no-video build skips only the rendering)
    assert (built("shared-frame") / "recording" / "camera.json").exists()


def test_shared_frame_scans_have_one_pose(built, speaker_dir):
    poses = _truth(built("shared-frame"), "scans.json")
    R0, t0 = np.asarray(poses["neutral"]["pose"]["R"]), np.asarray(poses["neutral"]["pose"]["t"])
    for shape, entry in poses.items():
        np.testing.assert_array_equal(np.asarray(entry["pose"]["R"]), R0, err_msg=shape)
        np.testing.assert_array_equal(np.asarray(entry["pose"]["t"]), t0, err_msg=shape)
    today = _truth(speaker_dir, "scans.json")
    ts = np.array([today[s]["pose"]["t"] for s in today])
    assert np.ptp(ts, axis=0).max() > 0.5  # the default's scans each have their own pose
