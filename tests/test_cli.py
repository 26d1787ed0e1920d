"""The facevis command: version, help of every verb, session info, run, sample build, exit status 2."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from facevis import __version__
from facevis_apps.cli import build_parser, main


def _verbs(parser, prefix=()):
    import argparse

    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield (*prefix, name)
                yield from _verbs(sub, (*prefix, name))


def test_version(capsys):
    with pytest.raises(SystemExit) as e:
        main(["--version"])
    assert e.value.code == 0 and __version__ in capsys.readouterr().out


@pytest.mark.parametrize("verb", sorted(_verbs(build_parser())))
def test_every_verb_has_help(verb, capsys):
    with pytest.raises(SystemExit) as e:
        main([*verb, "--help"])
    assert e.value.code == 0
    assert "usage: facevis " + " ".join(verb) in capsys.readouterr().out


def test_session_info_json(speaker_dir, capsys):
    assert main(["session", "info", str(speaker_dir), "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["shapes"] == ["neutral", "a", "i", "u", "e", "o", "open", "close"]
    assert d["markers"]["n_markers"] == 23 and d["markers"]["rate_hz"] == 60.0
    assert d["video"]["n_frames"] == 156 and d["audio"]["rate_hz"] == 10_000
    assert d["scans"]["a"]["nlg"] == 512


def test_run_writes_the_scan_overview(speaker_dir, tmp_path, capsys):
    import OpenImageIO as oiio

    out = tmp_path / "demo"
    assert main(["run", str(speaker_dir), "--out", str(out), "--no-video", "--no-crosscheck"]) == 0
    assert "session digital_speaker" in capsys.readouterr().out
    img = oiio.ImageBuf(str(out / "scans.png")).get_pixels(oiio.UINT8)
    assert img.shape == (880, 1440, 3)
    # eight tiles, each with a face in it (skin-coloured pixels), and the vowels differ
    tiles = [img[r * 440:(r + 1) * 440, c * 360:(c + 1) * 360].astype(int) for r in range(2) for c in range(4)]
    for tile in tiles:
        skin = (tile[..., 0] > 150) & (tile[..., 0] > tile[..., 2] + 40)
        assert skin.mean() > 0.25
    mouths = [t[230:330, 110:250] for t in tiles]
    diffs = [np.abs(mouths[0] - m).mean() for m in mouths[1:]]
    assert min(diffs) > 2.0
    assert json.loads((out / "session.json").read_text())["name"] == "digital_speaker"


def test_bad_input_exits_2_with_one_line(tmp_path):
    bad = tmp_path / "nothing"
    bad.mkdir()
    r = subprocess.run([sys.executable, "-m", "facevis_apps.cli", "session", "info", str(bad)],
                       capture_output=True, text=True)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "session.toml" in lines[0] and "Traceback" not in r.stderr


def test_sample_build_refuses_a_non_empty_folder(tmp_path, capsys):
    (tmp_path / "x").write_text("keep me")
    assert main(["sample", "build", "--out", str(tmp_path)]) == 2
    assert "not empty" in capsys.readouterr().err
    assert (tmp_path / "x").read_text() == "keep me"


def test_fit_meets_the_targets_on_the_digital_speaker(speaker_dir, tmp_path, capsys):
    """facevis fit: the issue's targets (RMS <= 0.6 mm, no flips, marker nodes <= 1.0 mm RMS) and its files."""
    import OpenImageIO as oiio

    assert main(["fit", str(speaker_dir), "--out", str(tmp_path)]) == 0
    table = capsys.readouterr().out
    assert "rms mm" in table and "close" in table
    fit = tmp_path / "fit"
    report = json.loads((fit / "report.json").read_text())
    assert report["method"] == "beier-neely" and set(report["scans"]) == {
        "neutral", "a", "i", "u", "e", "o", "open", "close"}
    for name, r in report["scans"].items():
        assert r["distance"]["rms"] <= 0.6, name
        assert r["triangles"]["n_flipped"] == 0, name
        assert abs(r["crosscheck"]["rms_diff"]) < 0.05, name  # VTK and pymeshlab agree
        assert (fit / f"{name}.vtp").is_file()
    assert report["summary"]["marker_rms_mm"] <= 1.0
    for png in ("heatmaps.png", "histogram.png"):
        img = oiio.ImageBuf(str(fit / png)).get_pixels(oiio.UINT8).astype(int)
        assert img.std() > 20  # not blank


def test_fit_with_the_thin_plate_spline(speaker_dir, tmp_path):
    assert main(["fit", str(speaker_dir), "--out", str(tmp_path), "--method", "tps", "--no-crosscheck"]) == 0
    report = json.loads((tmp_path / "fit" / "report.json").read_text())
    assert report["method"] == "tps" and report["summary"]["n_flipped_total"] == 0
