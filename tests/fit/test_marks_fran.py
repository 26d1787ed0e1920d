"""Fran's feature marks (sample_data/fran/fran_marks.json) and its one-scan session."""

from __future__ import annotations

import json

import numpy as np
import pytest

from facevis.conventions import cylindrical_to_cartesian
from facevis.io.echo import read_echo
from facevis.io.session import load_session


@pytest.fixture(scope="module")
def marks(fran_dir):
    return json.loads((fran_dir / "fran_marks.json").read_text(encoding="utf-8"))


@pytest.fixture(scope="module")
def generic(speaker_dir):
    return json.loads((speaker_dir / "generic" / "contours.json").read_text(encoding="utf-8"))


@pytest.fixture(scope="module")
def contours(marks):
    return {name: np.asarray(pts, dtype=np.float64) for name, pts in marks["contours"].items()}


@pytest.fixture(scope="module")
def fran(fran_dir):
    return read_echo(fran_dir / "fran_cut.echo")


def test_marks_file_has_the_feature_marks_header(marks):
    assert marks["format"] == "facevis-feature-marks"
    assert marks["version"] == 1
    assert marks["scan"] == "fran"
    assert marks["coordinates"] == ["theta_rad", "height_mm"]
    assert "by eye" in marks["note"]
    assert marks["markers"] == {}


def test_contours_match_the_generic_contours_in_names_order_and_counts(contours, generic):
    assert list(contours) == list(generic["contours"])
    for name, c in contours.items():
        assert c.shape == (len(generic["contours"][name]["nodes"]), 2), name
        assert np.all(np.isfinite(c)), name


def test_inner_lip_chains_run_between_the_mouth_corners_of_lips_outer(contours, generic):
    outer = contours["lips_outer"]
    corners = generic["mouth_slit"]["corners"]
    nodes = generic["contours"]["lips_outer"]["nodes"]
    assert [nodes.index(c) for c in corners] == [0, 8]
    for name in ("lips_inner_upper", "lips_inner_lower"):
        np.testing.assert_array_equal(contours[name][0], outer[0])
        np.testing.assert_array_equal(contours[name][-1], outer[8])
    # the upper chain is never below the lower one (the lips do not cross)
    assert np.all(contours["lips_inner_upper"][1:-1, 1] >= contours["lips_inner_lower"][1:-1, 1])


def test_every_mark_lies_on_a_valid_fran_sample(contours, fran):
    valid = fran.valid
    for name, c in contours.items():
        lg = np.rint(c[:, 0] / fran.lgincr).astype(int)
        lt = np.rint(c[:, 1] / fran.ltincr + fran.nlt // 2).astype(int)
        assert np.all((lg >= 2) & (lg < fran.nlg - 2) & (lt >= 2) & (lt < fran.nlt - 2)), name
        for i, j in zip(lg, lt):
            assert valid[i - 2:i + 3, j - 2:j + 3].any(), f"{name}: ({i}, {j}) is not near a valid sample"


def test_features_are_stacked_from_the_hairline_to_the_jaw(contours):
    def top(name):
        return contours[name][:, 1].max()

    def bottom(name):
        return contours[name][:, 1].min()

    for side in ("right", "left"):
        assert bottom(f"brow_{side}") > top(f"eye_{side}")
        assert bottom("hairline") > top(f"brow_{side}")
        assert bottom(f"eye_{side}") > top("nose_base")
    assert bottom("nose_base") > top("lips_outer")
    assert bottom("lips_outer") > top("jaw")
    # the nose bridge runs down from between the eyes to the tip, above the base of the nose
    bridge = contours["nose_bridge"]
    assert np.all(np.diff(bridge[:, 1]) < 0)
    assert bridge[-1, 1] > contours["nose_base"][3, 1]


def test_right_and_left_are_the_speakers(contours):
    # speaker's right: larger theta, head-frame x < 0 (the viewer's left in a frontal view).  Fran's face is
    # turned a little toward smaller theta (its midline, the nose, is near theta = 3.0, not pi), so the sides
    # are told apart by the midline
    midline = contours["nose_bridge"][:, 0].mean()
    assert 2.9 < midline < 3.1
    for part in ("eye", "brow", "cheek"):
        right, left = contours[f"{part}_right"], contours[f"{part}_left"]
        assert right[:, 0].min() > midline > left[:, 0].max(), part
    centres = {side: contours[f"eye_{side}"].mean(axis=0) for side in ("right", "left")}
    assert centres["right"][0] > np.pi > centres["left"][0]
    x = {side: cylindrical_to_cartesian(c[0], c[1], 100.0)[0] for side, c in centres.items()}
    assert x["right"] < 0 < x["left"]


def test_points_follow_the_order_of_the_digital_speakers_marks(contours):
    for side, outer_is_max in (("right", True), ("left", False)):
        eye = contours[f"eye_{side}"]
        th = eye[:, 0]
        # point 0 the outer corner, point 6 the inner corner, upper lid (1..5) above the lower lid (7..11)
        assert (th[0] == th.max()) if outer_is_max else (th[0] == th.min())
        assert (th[6] == th.min()) if outer_is_max else (th[6] == th.max())
        assert np.all(eye[1:6, 1] > eye[[11, 10, 9, 8, 7], 1])
        brow = contours[f"brow_{side}"]
        # inner end first: the brow starts next to the nose and runs outward (away from the midline)
        outward = np.diff(brow[:, 0]) * (1 if outer_is_max else -1)
        assert np.all(outward > 0)
        midline = contours["nose_bridge"][:, 0].mean()
        assert abs(brow[0, 0] - midline) < abs(brow[-1, 0] - midline)
        cheek = contours[f"cheek_{side}"]
        assert np.all(np.diff(cheek[:, 1]) < 0)           # down from beside the ala toward the mouth
    outer = contours["lips_outer"]
    assert outer[0, 0] == outer[:, 0].max() and outer[8, 0] == outer[:, 0].min()
    assert np.all(np.diff(outer[:9, 0]) < 0) and np.all(np.diff(outer[8:, 0]) > 0)
    # the upper lip (points 1..7) is above the lower lip (points 15..9, same longitudes)
    np.testing.assert_allclose(outer[1:8, 0], outer[15:8:-1, 0])
    assert np.all(outer[1:8, 1] > outer[15:8:-1, 1])
    for name in ("nose_base", "lips_inner_upper", "lips_inner_lower", "jaw", "hairline"):
        assert np.all(np.diff(contours[name][:, 0]) < 0), f"{name} runs from the speaker's right to the left"
    jaw = contours["jaw"]
    assert jaw[5, 1] == jaw[:, 1].min()                  # the bottom of the chin in the middle


def test_fran_session_loads(fran_dir, speaker_dir):
    session = load_session(fran_dir)
    assert session.name == "fran"
    assert session.shapes == ("fran",)
    entry = session.scans["fran"]
    assert entry.file == (fran_dir / "fran_cut.echo").resolve()
    assert entry.texture == (fran_dir / "fran_cut.ppm").resolve()
    assert entry.marks == (fran_dir / "fran_marks.json").resolve()
    assert session.generic_mesh == (speaker_dir / "generic" / "generic_mesh.vtp").resolve()
    assert session.generic_contours == (speaker_dir / "generic" / "contours.json").resolve()
    assert (session.markers, session.audio, session.video, session.truth) == (None, None, None, None)
    scan = session.read_scan("fran")
    assert scan.n_valid == 115_164
    assert scan.texture.shape == (512, 512, 3)
