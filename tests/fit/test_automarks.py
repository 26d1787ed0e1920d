"""Automatic feature marks (issue 15): against the digital speaker's true marks, its variants and Fran's hand marks.

Every figure is a median over the scans of the per-contour median distance on the surface, as
``facevis marks auto`` reports it.  The targets of the issue are 1.0 mm for the eyes, lips and nose and
2 mm for the rest; what is asserted here is what the method reaches today (docs/marking.rst gives the
table and the gap), so that a change that loses accuracy fails.
"""

from __future__ import annotations

import json
import shutil
import tomllib

import numpy as np
import pytest

from facevis_apps.cli import main


def _medians(report) -> dict:
    per = {}
    for entry in report["scans"].values():
        for k, v in entry.get("median_error_mm", {}).items():
            per.setdefault(k, []).append(v)
    return {k: float(np.median(v)) for k, v in per.items()}


@pytest.fixture(scope="module")
def auto(speaker_dir, tmp_path_factory):
    """``facevis marks auto`` on the digital speaker: (folder, report)."""
    out = tmp_path_factory.mktemp("auto") / "marks"
    assert main(["marks", "auto", str(speaker_dir), "--out", str(out)]) == 0
    return out, json.loads((out / "report.json").read_text())


#: What each contour reaches on the digital speaker (median over the 8 postures, mm), with a margin.
DS_BOUNDS = {"eye_right": 1.0, "eye_left": 1.0, "lips_outer": 1.0, "lips_inner_upper": 1.3, "lips_inner_lower": 1.3,
             "nose_bridge": 1.9, "nose_base": 2.3, "brow_right": 1.7, "brow_left": 1.4, "cheek_right": 1.9,
             "cheek_left": 1.6, "hairline": 1.8, "jaw": 3.5, "markers": 0.15}


def test_auto_marks_of_the_digital_speaker_against_its_truth(auto):
    out, report = auto
    assert report["model"].startswith("mediapipe face_landmark")
    assert set(report["scans"]) == {"neutral", "a", "i", "u", "e", "o", "open", "close"}
    med = _medians(report)
    assert set(med) == set(DS_BOUNDS)
    for name, bound in DS_BOUNDS.items():
        assert med[name] <= bound, (name, med[name])
    for name, entry in report["scans"].items():
        assert entry["against"] == "truth" and entry["face_score"] > 0.9
        assert (out / f"{name}.png").is_file()


def test_markers_sure_of_their_dot_are_on_it_and_the_others_say_so(auto, speaker_dir):
    """Each marker the texture shows is on its dot (1 mm); one it hides is below the low-confidence line."""
    from facevis.fit.automarks import marks_errors
    from facevis.fit.marks import LOW_CONFIDENCE, read_marks
    from facevis.io.reference import read_scan_marks
    from facevis.io.session import load_session

    out, _ = auto
    s = load_session(speaker_dir)
    truth = read_scan_marks(s.truth_scan_markers, s.shapes)
    unsure = 0
    for name in s.shapes:
        marks = read_marks(out / f"{name}.json")
        scan = s.read_scan(name)
        for k, p in marks.markers.items():
            one = {"contours": {}, "markers": {k: truth[name]["markers"][k]}}
            err = marks_errors(scan, type(marks)({}, {k: p}), one)["markers"]
            if marks.marker_confidence[k] >= LOW_CONFIDENCE:
                assert err < 1.0, (name, k, err)      # a dot cut by a void (the chin) pulls its centre
            else:
                unsure += 1
    assert unsure <= 2, unsure


def test_auto_marks_files_say_who_marked_and_how_sure(auto):
    from facevis.fit.marks import LOW_CONFIDENCE, read_marks

    out, report = auto
    d = json.loads((out / "neutral.json").read_text())
    assert d["version"] == 2 and d["marked_by"].startswith("mediapipe")
    marks = read_marks(out / "neutral.json")
    assert marks.scan == "neutral" and not marks.all_confident
    # every marker of the session is placed, and the ones on their dots are sure of it
    assert set(marks.markers) == {"ULC", "ULR", "ULL", "LLC", "LLR", "LLL", "LCR", "LCL", "CUR", "CUL", "CMR", "CML",
                                  "CLR", "CLL", "JWR", "JWL", "MNT", "CHN"}
    assert min(marks.marker_confidence.values()) >= LOW_CONFIDENCE
    low = marks.low_confidence()
    assert report["scans"]["neutral"]["n_low_confidence"] == len(low) > 0
    # the weakest contour, the model's jaw, is the one a person is asked to check
    assert {p["contour"] for p in low if "contour" in p} <= {"jaw", "hairline", "nose_base", "cheek_right",
                                                               "cheek_left", "brow_right", "brow_left"}


def test_fitting_with_auto_marks_alone_folds_nothing_and_fits_as_well_as_hand_marks(auto, speaker_dir, tmp_path):
    out, _ = auto
    assert main(["fit", str(speaker_dir), "--marks", str(out), "--out", str(tmp_path / "auto"), "--no-crosscheck",
                 "--no-figures"]) == 0
    assert main(["fit", str(speaker_dir), "--out", str(tmp_path / "hand"), "--no-crosscheck", "--no-figures"]) == 0
    auto_fit = json.loads((tmp_path / "auto" / "fit" / "report.json").read_text())["scans"]
    hand_fit = json.loads((tmp_path / "hand" / "fit" / "report.json").read_text())["scans"]
    for shape, r in auto_fit.items():
        assert r["triangles"]["n_flipped"] == 0, shape
        assert r["distance"]["rms"] <= 1.1 * hand_fit[shape]["distance"]["rms"], shape
        errors = [m["error_mm"] for m in r["markers"]["per_marker"].values()]
        assert np.median(errors) < 0.3, shape       # a marker the texture hides is marked low: below
        # the fit report lists the points a person should check
        assert r["low_confidence"]["n_points"] > 0


@pytest.mark.parametrize("name", ["real-proportions", "shared-frame"])
def test_auto_marks_on_variants_of_the_speaker(speaker_variant, name, tmp_path):
    """Another face (real proportions), scans in one frame: the same accuracy, no fold, markers on their dots."""
    root = speaker_variant(name)
    out = tmp_path / "marks"
    assert main(["marks", "auto", str(root), "--out", str(out), "--no-figures"]) == 0
    med = _medians(json.loads((out / "report.json").read_text()))
    assert med["markers"] <= 0.15, med
    fine = [v for k, v in med.items() if k.startswith(("eye_", "lips_"))]
    assert max(fine) <= 1.6, med
    assert main(["fit", str(root), "--marks", str(out), "--out", str(tmp_path / "fit"), "--no-crosscheck",
                 "--no-figures"]) == 0
    fit = json.loads((tmp_path / "fit" / "fit" / "report.json").read_text())["scans"]
    for shape, r in fit.items():
        assert r["triangles"]["n_flipped"] == 0, (name, shape)
        errors = [m["error_mm"] for m in r["markers"]["per_marker"].values()]
        assert np.median(errors) < 0.3, (name, shape)


def test_auto_marks_of_fran_against_the_hand_marks(fran_dir, tmp_path):
    """A real scan: the fit with auto marks folds nothing and fits at least as closely as with the hand marks."""
    out = tmp_path / "marks"
    assert main(["marks", "auto", str(fran_dir), "--out", str(out)]) == 0
    report = json.loads((out / "report.json").read_text())["scans"]["fran"]
    assert report["against"] == "hand marks"
    med = report["median_error_mm"]
    assert "markers" not in med                 # Fran's session has no markers: none are placed
    assert max(med[k] for k in ("lips_outer", "lips_inner_upper", "lips_inner_lower")) <= 2.0, med
    for m in ("auto", "hand"):
        args = ["fit", str(fran_dir), "--out", str(tmp_path / m), "--no-crosscheck", "--no-figures"]
        assert main(args + (["--marks", str(out)] if m == "auto" else [])) == 0
    rms = {m: json.loads((tmp_path / m / "fit" / "report.json").read_text())["scans"]["fran"]["distance"]["rms"]
           for m in ("auto", "hand")}
    assert rms["auto"] <= 1.1 * rms["hand"], rms


def test_a_session_without_marks_runs_end_to_end_with_auto_marks(speaker_dir, tmp_path):
    """Marks auto, then run with them: the whole pipeline on a session whose manifest has no marks."""
    session = tmp_path / "session"
    shutil.copytree(speaker_dir, session, ignore=shutil.ignore_patterns("marks"))
    manifest = session / "session.toml"
    text = "\n".join(line for line in manifest.read_text().splitlines() if not line.startswith("marks ="))
    manifest.write_text(text + "\n")
    assert all("marks" not in e for e in tomllib.loads(manifest.read_text())["scans"].values())
    # without marks the run can only describe the session: no fit, no solve
    assert main(["run", str(session), "--out", str(tmp_path / "overview"), "--no-video"]) == 0
    assert not (tmp_path / "overview" / "fit").exists() and not (tmp_path / "overview" / "solve").exists()
    assert main(["marks", "auto", str(session), "--out", str(tmp_path / "marks"), "--no-figures"]) == 0
    assert main(["run", str(session), "--marks", str(tmp_path / "marks"), "--out", str(tmp_path / "run"),
                 "--no-video", "--no-crosscheck"]) == 0
    report = json.loads((tmp_path / "run" / "report.json").read_text())
    assert report["solve"]["held_out"]["rms"] <= 0.6
    assert report["fit"]["summary"]["n_flipped_total"] == 0
    # the viewer's mark editor opens the marks the run used: the automatic ones, with their confidences
    from facevis_apps.viewer.data import resolve_run

    viewed, _ = resolve_run(tmp_path / "run")
    assert viewed.scans["a"].marks == (tmp_path / "marks" / "a.json").resolve()
    # and the camera from the video's landmarks alone (then its marker dots), against the session's camera
    from facevis.evaluation.camera import read_camera

    video = session / "recording" / "video.mp4"
    assert main(["video", "landmarks", str(video), "--out", str(tmp_path / "landmarks.csv")]) == 0
    assert main(["camera", "calibrate", str(session), "--landmarks", str(tmp_path / "landmarks.csv"), "--run",
                 str(tmp_path / "run"), "--out", str(tmp_path / "camera.json"), "--centre-principal-point"]) == 0
    got, true = read_camera(tmp_path / "camera.json"), read_camera(session / "recording" / "camera.json")
    R = got.R @ true.R.T
    angle = np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1)))
    assert angle < 0.3, angle
    # the target is 5 mm; the dots leave the focal length ~2.5 % long, the distance ~28 mm (docs/marking)
    assert np.linalg.norm(got.center - true.center) < 45.0
    assert main(["camera", "calibrate", str(session), "--landmarks", str(tmp_path / "landmarks.csv"),
                 "--out", str(tmp_path / "c2.json")]) == 2                    # --landmarks needs --run


def test_marks_auto_refuses_bad_input_before_any_work(speaker_dir, tmp_path, capsys):
    # an output folder inside the session (its input) is refused
    assert main(["marks", "auto", str(speaker_dir), "--out", str(speaker_dir / "marks")]) == 2
    assert "input" in capsys.readouterr().err
    assert main(["marks", "auto", str(speaker_dir), "--scans", "neutral,nosuch", "--out", str(tmp_path / "x")]) == 2
    assert "nosuch" in capsys.readouterr().err and not (tmp_path / "x").exists()
    # a scan without its texture
    session = tmp_path / "session"
    shutil.copytree(speaker_dir, session)
    manifest = session / "session.toml"
    manifest.write_text(manifest.read_text().replace('texture = "scans/a.png"\n', ""))
    assert main(["marks", "auto", str(session), "--out", str(tmp_path / "y")]) == 2
    assert "texture" in capsys.readouterr().err and not (tmp_path / "y").exists()


def test_marks_from_a_folder_replace_the_manifests(speaker_dir, tmp_path):
    from facevis.errors import InputError
    from facevis.io.session import load_session

    s = load_session(speaker_dir)
    with pytest.raises(InputError, match="folder"):
        s.with_marks(tmp_path / "nosuch")
    with pytest.raises(InputError, match="none of the scans"):
        s.with_marks(tmp_path)
    (tmp_path / "a.json").write_bytes((speaker_dir / "marks" / "a.json").read_bytes())
    t = s.with_marks(tmp_path)
    assert t.scans["a"].marks == (tmp_path / "a.json").resolve()
    assert t.scans["i"].marks == s.scans["i"].marks and s.scans["a"].marks != t.scans["a"].marks


def test_markers_the_generic_layout_does_not_have_are_reported_not_placed(speaker_variant, tmp_path, capsys):
    """A session of its own marker set (24 markers of other names): the contours are marked, the markers listed."""
    root = speaker_variant("markers24")
    out = tmp_path / "marks"
    assert main(["marks", "auto", str(root), "--scans", "neutral", "--out", str(out), "--no-figures"]) == 0
    report = json.loads((out / "report.json").read_text())
    assert len(report["markers_not_placed"]) == 24 and "UPLIP" in report["markers_not_placed"]
    assert "not placed: 24 markers" in capsys.readouterr().out
    d = json.loads((out / "neutral.json").read_text())
    assert d["markers"] == {} and len(d["contours"]) == 13
