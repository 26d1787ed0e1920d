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
        assert abs(r["crosscheck"]["rms_diff"]) < 0.05, name  # libigl and pymeshlab agree
        assert (fit / f"{name}.vtp").is_file()
    assert report["summary"]["marker_rms_mm"] <= 1.0
    for png in ("heatmaps.png", "histogram.png"):
        img = oiio.ImageBuf(str(fit / png)).get_pixels(oiio.UINT8).astype(int)
        assert img.std() > 20  # not blank
    # the figures step draws, from the fit folder, the very distances the report measured
    from facevis.fit.quality import distance_statistics
    from facevis.fit.stage import read_fitted_mesh
    from facevis.io.session import load_session
    from facevis.pipeline.figures import fit_distances

    session = load_session(speaker_dir)
    for name in ("neutral", "open"):
        d = fit_distances(session.read_scan(name), read_fitted_mesh(fit / f"{name}.vtp"))
        assert distance_statistics(d) == pytest.approx(report["scans"][name]["distance"], rel=1e-12, abs=1e-12)


def test_fit_with_the_thin_plate_spline_renders_nothing_without_figures(speaker_dir, tmp_path, monkeypatch):
    import facevis.figures.fit
    import facevis.render.fit

    def no_rendering(*args, **kwargs):
        raise AssertionError("the fit rendered")

    monkeypatch.setattr(facevis.render.fit, "render_fit_heatmaps", no_rendering)
    monkeypatch.setattr(facevis.figures.fit, "plot_fit_histograms", no_rendering)
    assert main(["fit", str(speaker_dir), "--out", str(tmp_path), "--method", "tps", "--no-crosscheck",
                 "--no-figures"]) == 0
    report = json.loads((tmp_path / "fit" / "report.json").read_text())
    assert report["method"] == "tps" and report["summary"]["n_flipped_total"] == 0
    assert not (tmp_path / "fit" / "heatmaps.png").exists() and not (tmp_path / "fit" / "histogram.png").exists()


# ------------------------------------------------------------------------------------------ number options

def _type_error(parse, text):
    import argparse

    with pytest.raises(argparse.ArgumentTypeError) as e:
        parse(text)
    return str(e.value)


@pytest.mark.parametrize("kwargs, good, bad", [
    ({"kind": "penalty", "minimum": 0.0}, {"0": 0.0, "2.5": 2.5}, ["-1", "nan", "inf", "x"]),
    ({"kind": "bound", "allow_inf": True}, {"-inf": -np.inf, "inf": np.inf, "-3": -3.0}, ["nan", "x"]),
    ({"kind": "tolerance", "unit": "mm", "positive": True}, {"0.1": 0.1}, ["0", "-1", "inf", "nan"]),
    ({"kind": "rate", "unit": "Hz", "minimum": 0.01, "maximum": 1e4}, {"0.01": 0.01, "10000": 1e4},
     ["0.001", "10000.5", "nan"]),
    ({"kind": "number of frames", "integer": True, "minimum": 0}, {"0": 0, "5": 5}, ["-1", "1.5", "1e3", "inf"]),
    ({"kind": "number of components", "integer": True, "minimum": 1, "maximum": 9, "allow_auto": True},
     {"auto": "auto", "1": 1, "9": 9}, ["0", "10", "Auto", "2.0"]),
])
def test_number_options_accept_their_range_only(kwargs, good, bad):
    from facevis_apps._common import number

    parse = number(**kwargs)
    for text, value in good.items():
        assert parse(text) == value and type(parse(text)) is type(value)
    for text in bad:
        message = _type_error(parse, text)
        assert message.startswith(repr(text)) and kwargs["kind"] in message


def test_number_messages_name_the_bounds():
    from facevis_apps._common import number

    assert _type_error(number("penalty", minimum=0.0), "-1") == "'-1' must be a finite penalty >= 0"
    assert "from 0.01 Hz to 10000 Hz" in _type_error(number("rate", unit="Hz", minimum=0.01, maximum=1e4), "0")
    assert "from 0 to 1000000000" in _type_error(number("frame", integer=True, minimum=0, maximum=10**9), "-1")
    assert "is not a plausible tolerance" in _type_error(
        number("number", unit="mm", positive=True, maximum=1e4, plausible="tolerance"), "1e300")
    assert _type_error(number("bound", allow_inf=True), "nan") == "'nan' must be a bound: a number, -inf or inf"


@pytest.mark.parametrize("argv, message", [
    (["fit", "S", "--tolerance", "0"], "argument --tolerance: '0' must be a positive finite tolerance in mm"),
    (["figures", "S", "--out", "D", "--times", "nan"], "argument --times: 'nan' must be a finite time in seconds"),
    (["solve", "S", "--fill-gaps", "1.5"], "argument --fill-gaps: '1.5' is not a whole number"),
    (["solve", "S", "--ridge", "-1"], "argument --ridge: '-1' must be a finite penalty >= 0"),
    (["solve", "S", "--bounds", "0", "nan"], "argument --bounds: 'nan' must be a bound"),
    (["run", "S", "--out", "D", "--compress", "inf"], "argument --compress: 'inf' must be a positive finite number"),
    (["run", "S", "--out", "D", "--compress-components", "0"], "from 1 to 10000 (3 per marker at most)"),
    (["decompress", "V", "--out", "x.trc", "--rate", "0"], "not a plausible marker frame rate"),
    (["view", "S", "--port", "70000"], "argument --port: '70000' must be a whole TCP port from 0 to 65535"),
    (["sample", "build", "--out", "D", "--seed", "-1"], "argument --seed: '-1' must be a whole seed >= 0"),
    (["camera", "calibrate", "S", "--points2d", "p", "--out", "c", "--video-start", "1e9"],
     "not a plausible video offset; expected a finite number of seconds from -1e+06 s to 1e+06 s"),
])
def test_every_verb_refuses_bad_numbers_at_the_parser_in_one_line(argv, message, capsys):
    with pytest.raises(SystemExit) as e:
        main(argv)
    err = capsys.readouterr().err
    assert e.value.code == 2 and err.count("\n") == 1 and message in err, err


# ------------------------------------------------------------------------------------------ errors of the environment

@pytest.mark.parametrize("exc, line", [
    (OSError(28, "No space left on device"), "facevis markers: error: No space left on device"),
    (OSError(28, "No space left on device", "/x/y.trc"), "facevis markers: error: /x/y.trc: No space left on device"),
    (OSError(18, "Invalid cross-device link", "/a", None, "/b"), "facevis markers: error: /a -> /b: Invalid "
                                                                 "cross-device link"),
    (OSError(5, "cannot write\nthe image", b"/x/z.png"), "facevis markers: error: /x/z.png: cannot write the image"),
])
def test_an_os_error_is_one_line_naming_its_files(monkeypatch, capsys, exc, line):
    import facevis_apps.cmd_markers

    def fail(path):
        raise exc

    monkeypatch.setattr(facevis_apps.cmd_markers, "read_markers", fail)
    assert main(["markers", "info", "m.trc"]) == 2
    assert capsys.readouterr().err == line + "\n"


def test_run_says_it_wrote_only_what_it_committed(speaker_dir, tmp_path, monkeypatch, caplog):
    """A run that fails after the scans overview was staged: no 'wrote' in the log, no --out."""
    import logging

    import facevis.pipeline.run
    from facevis import InputError

    def failing(*args, **kwargs):
        raise InputError("a later stage failed")

    monkeypatch.setattr(facevis.pipeline.run, "run_pipeline", failing)
    out = tmp_path / "out"
    with caplog.at_level(logging.INFO, logger="facevis"):
        assert main(["run", str(speaker_dir), "--out", str(out), "--no-video"]) == 2
    assert "wrote" not in caplog.text and "session.json" not in caplog.text
    assert not out.exists()
