"""facevis run: the whole pipeline on the digital speaker, and its documented outputs."""

from __future__ import annotations

import json
from html.parser import HTMLParser
from pathlib import Path

import pytest

from facevis.io.video import probe_video
from facevis_apps.cli import main


@pytest.fixture(scope="module")
def run(speaker_dir, tmp_path_factory):
    out = tmp_path_factory.mktemp("run") / "demo"
    assert main(["run", str(speaker_dir), "--out", str(out)]) == 0
    return out


def test_documented_outputs_exist(run):
    for rel in ("animation.mp4", "compare.mp4", "report.json", "report.html", "scans.png", "fit/report.json",
                "fit/heatmaps.png", "solve/weights.csv", "solve/report.json", "solve/face.pvd",
                "figures/waveform.png", "figures/waveform.pdf", "figures/weights.png", "figures/marker_errors.png",
                "figures/frames.png", "figures/lip_gap.png", "figures/fit_heatmaps.png"):
        assert (run / rel).is_file(), rel


def test_both_videos_have_sound_and_the_right_length(run):
    a = probe_video(run / "animation.mp4")
    c = probe_video(run / "compare.mp4")
    assert a["has_audio"] and c["has_audio"]
    assert abs(a["n_frames"] - a["duration_s"] * a["fps"]) <= 1 and a["fps"] == pytest.approx(60.0)
    assert abs(a["audio_duration_s"] - a["duration_s"]) <= 1 / a["fps"] + 1e-3
    assert (c["width"], c["height"]) == (1920, 480)
    assert abs(c["audio_duration_s"] - c["duration_s"]) <= 1 / c["fps"] + 1e-3


def test_figures_are_not_blank_and_print_quality(run):
    import OpenImageIO as oiio

    for name in ("waveform", "weights", "marker_errors", "frames", "lip_gap"):
        buf = oiio.ImageBuf(str(run / "figures" / f"{name}.png"))
        img = buf.get_pixels(oiio.UINT8).astype(float)
        assert img.std() > 10, name
        assert buf.spec().width >= 1800, name  # 7 inches at 300 dpi or more


def test_report_holds_every_stage_and_the_page_is_self_contained(run):
    report = json.loads((run / "report.json").read_text())
    assert report["fit"]["summary"]["n_flipped_total"] == 0
    assert report["solve"]["held_out"]["rms"] <= 1.5
    assert "animation" in report["outputs"] and "compare" in report["outputs"]

    class Refs(HTMLParser):
        def __init__(self):
            super().__init__()
            self.srcs, self.hrefs, self.tables = [], [], 0

        def handle_starttag(self, tag, attrs):
            a = dict(attrs)
            if tag == "img":
                self.srcs.append(a.get("src", ""))
            if tag in ("a", "link", "script") and (a.get("href") or a.get("src")):
                self.hrefs.append(a.get("href") or a.get("src"))
            self.tables += tag == "table"

    p = Refs()
    p.feed((run / "report.html").read_text())
    assert len(p.srcs) >= 5 and all(s.startswith("data:image/png;base64,") for s in p.srcs)
    assert p.hrefs == [] and p.tables >= 3


def test_times_outside_the_recording_are_refused(run, speaker_dir, capsys):
    assert main(["figures", str(speaker_dir), "--out", str(run), "--times", "9.0"]) == 2
    assert "outside the recording" in capsys.readouterr().err


@pytest.mark.parametrize("method, bounds", [("nnls", None), ("bounded", (0.0, 1.0)), ("affine", None)])
def test_the_figures_of_every_solve_method(run, speaker_dir, tmp_path, method, bounds):  # noqa: PLR0913
    """The figures read what the solve wrote (its held-out errors too): any method, any bounds, nothing re-solved."""
    import numpy as np

    import facevis.kinematics.weights
    from facevis.io.session import load_session
    from facevis.kinematics.solve import read_solve, solve_session
    from facevis.pipeline.figures import make_figures

    session = load_session(speaker_dir)
    out = tmp_path / method
    registration = "joint" if method == "affine" else "lstsq"       # bounds go with the paper's registration
    report = solve_session(session, out, method=method, bounds=bounds, registration=registration,
                           fit_dir=run / "fit", time_series=False)

    def no_solving(*a, **k):
        raise AssertionError("the figures solved again")

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(facevis.kinematics.weights, "solve_weights", no_solving)
        mp.setattr(facevis.kinematics.weights, "held_out_errors", no_solving)
        figs = make_figures(session, out)
    assert {p.name for p in figs.values()} >= {"weights.png", "marker_errors.png", "frames.png", "error_heatmap.png"}
    result = read_solve(out / "solve")
    assert np.sqrt(np.nanmean(result.held_out ** 2)) == pytest.approx(report["held_out"]["rms"], rel=1e-6)
    if bounds is not None or method == "nnls":
        lo, hi = bounds or (0.0, np.inf)
        w = result.weights[result.solved]
        assert w.min() >= lo - 1e-9 and w.max() <= hi + 1e-9
    if method == "affine":
        np.testing.assert_allclose(result.weights[result.solved].sum(axis=1), 1.0, atol=1e-9)


def test_a_session_without_a_reference_is_solved_and_drawn_without_the_truth(run, session_copy, tmp_path):
    """No [truth] surface, no scan markers: no truth section, no comparison with the true error; the rest is drawn."""
    from facevis.evaluation.reference import evaluate_solution
    from facevis.io.session import load_session
    from facevis.kinematics.solve import solve_session
    from facevis.pipeline.figures import make_figures

    report = json.loads((run / "report.json").read_text())
    assert len(report["solve"]["truth"]["closures"]) == 2 and report["fit"]["summary"]["marker_rms_mm"] is not None
    session_copy.edit('surface = "facevis.speaker.truth"', "")
    session_copy.edit('scan_markers = "truth/scans.json"', "")
    session = load_session(session_copy.path)
    solved = solve_session(session, tmp_path, fit_dir=run / "fit", time_series=False, evaluate=evaluate_solution)
    assert solved["truth"] is None and solved["truth_note"] is None
    names = {p.name for p in make_figures(session, tmp_path).values()}
    assert "error_comparison.png" not in names and {"lip_gap.png", "error_heatmap.png", "weights.png"} <= names


@pytest.fixture(scope="module")
def paper_run(speaker_dir, tmp_path_factory):
    out = tmp_path_factory.mktemp("paper") / "demo"
    assert main(["run", str(speaker_dir), "--paper", "--out", str(out)]) == 0
    return out


def test_the_demo_gives_the_numbers_it_gave_before_the_redesign(paper_run):
    """Every number of report.json (timings aside) as before the architecture redesign (docs: architecture).

    The paper's procedure (``--paper``; the default solve is the joint one since issue 14, with numbers of its own).
    The docs show the comparison at 1e-9 on the machine that made it; here 1e-6 relative, so that another
    machine's floating point (BLAS kernels, iterative solvers) cannot fail it while any real change does.
    """
    run = paper_run
    import importlib.util

    root = Path(__file__).resolve().parents[2]
    spec = importlib.util.spec_from_file_location("facevis_compare_reports", root / "tools" / "compare_reports.py")
    tool = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(tool)
    reference = json.loads(tool.REFERENCE.read_text())["numbers"]
    numbers = tool.report_numbers(json.loads((run / "report.json").read_text()))
    # later work adds numbers (the view the animation used, the marks to check first, issue 13; the basis
    # conditioning, the calibration, the rest weights and the registration against the truth, issue 14); none
    # may change or go missing
    result = tool.compare(reference, numbers, tol=1e-6,
                          allow_new=("/outputs/animation/view/", "/fit/scans/*/low_confidence/", "/solve/conditioning/",
                                     "/solve/calibration/", "/solve/rest_weights/", "/solve/truth/registration/"))
    assert result["compared"] == len(reference) > 2000
    assert not result["missing"] and not result["new"], (result["missing"][:5], result["new"][:5])
    assert not result["differ"], result["differ"][:5]
    # the comparison can fail: one changed number is caught
    changed = dict(numbers, **{"/solve/marker_rms_mm": numbers["/solve/marker_rms_mm"] * (1 + 1e-5)})
    assert tool.compare(reference, changed, tol=1e-6)["differ"]
