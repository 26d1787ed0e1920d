"""The command line's promise on bad input: exit 2, one line naming the file, nothing written, nothing changed."""

from __future__ import annotations

import hashlib
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from facevis_apps.cli import main


def _facevis(*args, timeout=600, **kw):
    env = {**os.environ, "VTK_DEFAULT_OPENGL_WINDOW": "vtkEGLRenderWindow"}
    return subprocess.run([sys.executable, "-m", "facevis_apps.cli", *map(str, args)], capture_output=True,
                          text=True, timeout=timeout, env=env, **kw)


def _tree(root: Path) -> dict:
    """Every file under ``root`` (links followed) with the hash of its content."""
    return {p.relative_to(root): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


def _one_line(r, *names):
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2, r.stderr
    assert len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
    for name in names:
        assert str(name) in lines[0], (name, lines[0])
    return lines[0]


def test_run_into_the_session_folder_is_refused_and_nothing_changes(session_copy):
    video = session_copy.own("recording/video.mp4")
    compare = video.with_name("compare.mp4")
    video.rename(compare)
    session_copy.edit('file = "recording/video.mp4"', 'file = "recording/compare.mp4"')
    before = _tree(session_copy.path)
    for out in (session_copy.path, session_copy.path / "recording"):
        line = _one_line(_facevis("run", session_copy.path, "--out", out), "holds an input of the run")
        assert line.startswith("facevis run: error: ")
    assert _tree(session_copy.path) == before


@pytest.mark.parametrize("name", ["../../escape", "/tmp/facevis-escape"])
def test_a_shape_name_cannot_write_outside_out(session_copy, tmp_path, name):
    text = session_copy.manifest.read_text().replace("[scans.a]", f'[scans."{name}"]')
    session_copy.manifest.write_text(text.replace('"a", "i"', f'"{name}", "i"'))
    out = tmp_path / "deep" / "out"
    _one_line(_facevis("fit", session_copy.path, "--out", out), "session.toml", "cannot name a file")
    assert not (tmp_path / "deep").exists() and not Path("/tmp/facevis-escape.vtp").exists()


@pytest.mark.parametrize("options, message", [
    (["--method", "bounded", "--bounds", "1", "0"], "expected LO < HI"),
    (["--method", "bounded"], "needs bounds"),
    (["--ridge", "nan"], "--ridge"),
    (["--smooth", "-5"], "--smooth"),
    (["--fill-gaps", "-2"], "--fill-gaps"),
    (["--bounds", "0", "nan", "--method", "bounded"], "--bounds"),
])
def test_bad_solve_options_fail_before_any_work(speaker_dir, tmp_path, options, message):
    out = tmp_path / "out"
    for verb in ("solve", "run"):
        r = _facevis(verb, speaker_dir, "--out", out, *options)
        _one_line(r, message)
        assert not out.exists()


def test_times_outside_the_recording_fail_before_the_fit(speaker_dir, tmp_path):
    out = tmp_path / "out"
    _one_line(_facevis("run", speaker_dir, "--out", out, "--times", "1.0", "9.0"), "9 s lies outside the recording")
    assert not out.exists()
    r = _facevis("run", speaker_dir, "--out", out, "--times", "nan")
    _one_line(r, "--times")


def test_a_file_where_the_output_folder_goes(speaker_dir, tmp_path):
    f = tmp_path / "file"
    f.write_text("keep")
    for verb in ("fit", "solve", "run"):
        _one_line(_facevis(verb, speaker_dir, "--out", f / "out"), "is not a folder")
    assert f.read_text() == "keep"


def test_a_late_failure_leaves_the_output_folder_as_it_was(speaker_dir, tmp_path, monkeypatch, capsys):
    """A stage that fails after others wrote their files: nothing of the call lands in --out, and the error names
    the file where the user will look for it, not the hidden staging folder."""
    import facevis.figures.fit

    out = tmp_path / "out"
    out.mkdir()
    (out / "notes.txt").write_text("mine")

    def full_disk(distances, path, **kw):
        raise OSError(28, "No space left on device", str(path))      # the path the stage really writes

    monkeypatch.setattr(facevis.figures.fit, "plot_fit_histograms", full_disk)
    assert main(["fit", str(speaker_dir), "--out", str(out), "--no-crosscheck"]) == 2
    err = capsys.readouterr().err
    assert f"{out / 'fit' / 'histogram.png'}: No space left on device" in err and ".facevis-" not in err
    assert sorted(p.name for p in out.iterdir()) == ["notes.txt"]


def test_sigterm_leaves_no_partial_output(speaker_dir, tmp_path):
    out = tmp_path / "out"
    env = {**os.environ, "VTK_DEFAULT_OPENGL_WINDOW": "vtkEGLRenderWindow"}
    p = subprocess.Popen([sys.executable, "-m", "facevis_apps.cli", "fit", str(speaker_dir), "--out", str(out),
                          "--no-crosscheck"], stderr=subprocess.PIPE, text=True, env=env)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and not list(out.glob(".facevis-*.part/fit/*.vtp")):
        time.sleep(0.05)
    assert list(out.glob(".facevis-*.part/fit/*.vtp")), "the fit never started writing"
    p.send_signal(signal.SIGTERM)
    _, err = p.communicate(timeout=120)
    assert p.returncode == 128 + signal.SIGTERM and err.strip().splitlines()[-1] == "terminated"
    assert not out.exists()


def test_figures_on_a_damaged_solve_report(speaker_dir, tmp_path):
    solve = tmp_path / "run" / "solve"
    solve.mkdir(parents=True)
    (solve / "report.json").write_text("{not json")
    for name in ("weights.csv", "head_pose.csv", "markers_head.trc", "held_out.csv"):
        (solve / name).write_text("")
    _one_line(_facevis("figures", speaker_dir, "--out", tmp_path / "run"), "report.json", "not valid JSON")
    assert not (tmp_path / "run" / "figures").exists()


def test_library_noise_stays_off_stderr(session_copy, tmp_path):
    """A damaged mesh makes VTK's XML reader print pages of errors; the user sees the one line."""
    mesh = session_copy.own("generic/generic_mesh.vtp")
    raw = mesh.read_bytes()
    mesh.write_bytes(raw[: len(raw) // 2])
    out = tmp_path / "out"
    for verb in ("fit", "session"):
        args = ("session", "info", session_copy.path) if verb == "session" else ("fit", session_copy.path, "--out", out)
        _one_line(_facevis(*args), "generic_mesh.vtp")
    assert not out.exists()


def test_marks_outside_a_scan_name_the_scan_file_and_the_marks(session_copy, tmp_path):
    echo = session_copy.own("scans/a.echo")
    raw = echo.read_bytes()
    echo.write_bytes(raw.replace(b"LGINCR=12272", b"LGINCR=02000", 1))     # a narrower scan: the marks fall off it
    line = _one_line(_facevis("fit", session_copy.path, "--out", tmp_path / "out", "--no-crosscheck"),
                     "a.echo:", "marks/a.json", "longitudes")
    assert line.startswith("facevis fit: error: ") and not (tmp_path / "out").exists()


def test_marks_that_fold_the_mesh_name_the_marks_file(session_copy, tmp_path):
    import json

    marks = session_copy.own("marks/a.json")
    d = json.loads(marks.read_text())
    d["contours"]["jaw"][2] = [d["contours"]["jaw"][2][0], -1e6]      # one jaw point far below the face
    marks.write_text(json.dumps(d))
    line = _one_line(_facevis("fit", session_copy.path, "--out", tmp_path / "out", "--no-crosscheck"),
                     "marks/a.json")
    assert not (tmp_path / "out").exists(), line


@pytest.mark.parametrize("rel", ["marks/a.json", "generic/contours.json"])
def test_a_newer_format_version_is_refused(session_copy, tmp_path, rel):
    import json

    path = session_copy.own(rel)
    d = json.loads(path.read_text())
    d["version"] = 99
    path.write_text(json.dumps(d))
    _one_line(_facevis("session", "info", session_copy.path), rel, "format version 99")


def test_marks_that_fold_the_mesh_are_refused_naming_the_scan_the_features_and_the_place(session_copy, tmp_path):
    """The upper and lower lip markers swapped on one scan: no fold-free fit exists; the line says where and why."""
    import json
    import re

    marks = session_copy.own("marks/o.json")
    d = json.loads(marks.read_text())
    d["markers"]["ULC"], d["markers"]["LLC"] = d["markers"]["LLC"], d["markers"]["ULC"]
    marks.write_text(json.dumps(d))
    out = tmp_path / "out"
    line = _one_line(_facevis("fit", session_copy.path, "--out", out, "--no-crosscheck", "--no-figures"),
                     "marks/o.json", "fold the mesh", "marker ULC", "marker LLC", "scan o",
                     "marker ULC lies below contour lips_inner_lower here, above it on scan neutral")
    theta, height = (float(v) for v in re.search(r"theta ([-0-9.]+) rad .*height ([-0-9.]+) mm", line).groups())
    # the place is between the two swapped marks (the lips' midline, in theta and in height)
    (t_u, h_u), (t_l, h_l) = d["markers"]["LLC"], d["markers"]["ULC"]
    assert abs(theta - (t_u + t_l) / 2) < 0.05 and min(h_u, h_l) - 5 < height < max(h_u, h_l) + 5
    assert "check crossing contours" not in line
    # nothing of the run is left, only the picture of the marks and the fold, which the line names
    assert sorted(p.name for p in out.iterdir()) == ["fit_fold_o.png"]
    assert line.endswith(f"picture of the marks and the fold: {out / 'fit_fold_o.png'}")
    import OpenImageIO as oiio

    img = oiio.ImageBuf(str(out / "fit_fold_o.png")).get_pixels(oiio.UINT8)
    assert img.shape[0] > 400 and img.shape[1] > 800 and img.std() > 10       # a picture, not a blank page
