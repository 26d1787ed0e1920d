"""The whole run on every digital-speaker variant, held against each variant's own truth (issue 13).

Each variant changes one thing a real session brings (a face of real proportions, a lab with y up, a lab
turned off every axis with no directions in the manifest, 24 markers of other names, no video, scans in one
scanner frame); ``facevis run`` must complete on each, every posture must fit without a fold, and the views
must show the face frontal and upright, measured against the variant's true head frame.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from facevis.speaker.variants import VARIANTS

NAMES = [n for n in VARIANTS if n != "default"]
#: Variants whose run also renders the animation (the view report.json records); the others skip the videos.
ANIMATED = ("lab-rotated", "markers24")


def _angle_deg(a, b) -> float:
    a, b = np.asarray(a, float), np.asarray(b, float)
    return float(np.degrees(np.arccos(np.clip(a @ b / np.linalg.norm(a) / np.linalg.norm(b), -1.0, 1.0))))


@pytest.fixture(scope="module")
def runs(speaker_variant, tmp_path_factory):
    """Variant name -> (session folder, run folder), each run made once."""
    from facevis_apps.cli import main

    done = {}

    def get(name):
        if name not in done:
            root = speaker_variant(name)
            out = tmp_path_factory.mktemp(f"run-{name}") / "run"
            args = ["run", str(root), "--out", str(out), "--no-crosscheck"]
            if name not in ANIMATED:
                args.append("--no-video")
            assert main(args) == 0, name
            done[name] = (root, out)
        return done[name]

    return get


@pytest.mark.parametrize("name", NAMES)
def test_every_variant_runs_and_fits_every_posture_without_a_fold(runs, name):
    root, out = runs(name)
    report = json.loads((out / "report.json").read_text())
    fit = json.loads((out / "fit" / "report.json").read_text())
    for shape, r in fit["scans"].items():
        assert r["triangles"]["n_flipped"] == 0, (name, shape)
        assert r["distance"]["rms"] <= 0.6, (name, shape, r["distance"]["rms"])
        # the marker nodes land within the marks' error of the true markers (0.57 mm RMS per mark in the plane)
        errors = [m["error_mm"] for m in r["markers"]["per_marker"].values()]
        assert np.sqrt(np.mean(np.square(errors))) < 1.0, (name, shape)
    solve = report["solve"]
    assert solve["marker_rms_mm"] < 1.5, name
    truth = solve["truth"]
    # issue 14's targets for every variant: held-out and surface error, each scan's registration, no flag
    assert solve["held_out"]["rms"] <= 0.6, (name, solve["held_out"]["rms"])
    assert truth is not None and truth["surface"]["rms_mm"] <= 0.5, (name, truth["surface"]["rms_mm"])
    assert truth["registration"]["rotation_error_deg_max"] < 0.5, name
    assert truth["closure_max_abs_difference_mm"]["blend"] <= 0.5, name       # the lip gap at /b/ and /m/
    assert solve["flagged_markers"] == {}, name
    assert solve["scan_alignment"]["shared_frame"] == (name == "shared-frame"), name
    for png in ("weights.png", "error_heatmap.png", "lip_gap.png"):
        assert (out / "figures" / png).is_file(), (name, png)


@pytest.mark.parametrize("name", NAMES)
def test_the_views_show_the_face_frontal_and_upright_whatever_the_lab(runs, name):
    """The default view of the animation and the heatmaps, against the variant's true head frame in the lab."""
    from facevis.io.session import load_session
    from facevis.render.animation import load_animation

    root, out = runs(name)
    R = np.asarray(json.loads((root / "truth" / "model.json").read_text())["lab_from_reference_head"]["R"])
    true_front, true_up = R @ [0.0, 0.0, 1.0], R @ [0.0, 1.0, 0.0]       # the head frame: y up, face along +z
    data = load_animation(load_session(root), out / "solve")
    assert data.view_source == "registration", name
    assert _angle_deg(data.front, true_front) < 10.0 and _angle_deg(data.up, true_up) < 10.0, name
    if name in ANIMATED:
        view = json.loads((out / "report.json").read_text())["outputs"]["animation"]["view"]
        looking = np.subtract(view["focal_point_mm"], view["position_mm"])
        assert _angle_deg(looking, -true_front) < 10.0 and _angle_deg(view["view_up"], true_up) < 10.0, name
        # and the face fills the frame, however the lab's axes lie: skin from the hair to the chin
        from facevis.io.video import read_video_frames

        _, frame = next(read_video_frames(out / "animation.mp4", [10]))
        skin = frame[..., 0].astype(int) > frame[..., 2].astype(int) + 30
        rows = np.nonzero(skin.mean(axis=1) > 0.02)[0]
        assert (rows.max() - rows.min()) / frame.shape[0] > 0.65, name


def test_a_session_of_24_markers_with_other_names_solves_without_a_hand_made_generic_mesh(runs):
    root, out = runs("markers24")
    from facevis.io.session import load_session

    session = load_session(root)
    fit = json.loads((out / "fit" / "report.json").read_text())
    adapted = fit["generic"]["adapted"]
    assert adapted is not None and sorted(adapted["added"]) == sorted(session.face_markers)
    assert len(session.face_markers) == 24 and (out / "fit" / adapted["mesh"]).is_file()
    solve = json.loads((out / "report.json").read_text())["solve"]
    assert set(solve["marker_rms_per_marker_mm"]) == set(session.face_markers)
    html = (out / "report.html").read_text()
    assert "generic mesh adapted to the session&#x27;s markers" in html or "generic mesh adapted to the session's" \
        in html
    assert "24 marker nodes placed from scan neutral" in html
