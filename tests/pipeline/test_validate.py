"""Checking a whole session and the run's options before the first stage: each problem named in its file."""

from __future__ import annotations

import json

import numpy as np
import pytest

from facevis import FacevisError
from facevis.errors import InputError
from facevis.io.session import check_times, load_session
from facevis.pipeline.validate import check_session, check_solve_options, session_stages


def test_the_digital_speaker_passes_every_check(speaker_dir):
    s = load_session(speaker_dir)
    assert session_stages(s) == ("fit", "solve", "video")
    d = check_session(s, stages=session_stages(s), times=[0.0, 1.17, 2.43, 3.2])
    assert d["markers"]["n_frames"] == 300 and d["markers"]["span_s"] == [0.0, pytest.approx(299 / 60)]
    assert d["video"]["span_s"][0] == pytest.approx(-0.1) and d["audio"]["duration_s"] == pytest.approx(5.0)
    assert d["scans"]["o"]["nlg"] == 512


def _fails(copy, match, **kw):
    with pytest.raises(FacevisError, match=match) as err:
        check_session(load_session(copy.path), stages=("fit", "solve", "video"), **kw)
    return str(err.value)


def test_an_empty_wav_is_named(session_copy):
    wav = session_copy.own("recording/audio.wav")
    raw = wav.read_bytes()
    data = raw.index(b"data")
    wav.write_bytes(raw[:data + 4] + (0).to_bytes(4, "little"))
    fixed = bytearray(wav.read_bytes())
    fixed[4:8] = (len(fixed) - 8).to_bytes(4, "little")
    wav.write_bytes(bytes(fixed))
    assert "audio.wav" in _fails(session_copy, "audio")


def test_a_video_shorter_than_the_recording_is_named(session_copy):
    session_copy.edit("start_time_s = -0.1", "start_time_s = -2.0")
    msg = _fails(session_copy, "shorter than the recording")
    assert msg.split(": ")[0].endswith("recording/video.mp4")


def test_a_camera_of_another_size_than_the_video(session_copy):
    cam = session_copy.own("recording/camera.json")
    d = json.loads(cam.read_text())
    d["width"] = 320
    cam.write_text(json.dumps(d))
    assert "camera.json" in _fails(session_copy, "320 x 480 but the video")


def test_damaged_contours_are_blamed_on_the_contours_file(session_copy):
    path = session_copy.own("generic/contours.json")
    d = json.loads(path.read_text())
    name = next(iter(d["contours"]))
    d["contours"][name]["nodes"] = d["contours"][name]["nodes"][:-1]
    path.write_text(json.dumps(d))
    msg = _fails(session_copy, "contours.json")
    assert name in msg


def test_a_marker_file_without_the_session_names(session_copy, tmp_path):
    from facevis.io.markers import MarkerData, read_markers, write_markers

    rec = read_markers(session_copy.path / "recording" / "markers.trc")
    other = write_markers(MarkerData(rec.positions, tuple(n.lower() for n in rec.names), rec.rate_hz),
                          tmp_path / "other.trc")
    assert _fails(session_copy, "are not in the file", markers=other).startswith(str(other))


def test_times_outside_the_recording(session_copy):
    _fails(session_copy, "--times: 9 s lies outside the recording", times=[1.0, 9.0])
    with pytest.raises(InputError, match="not a finite time"):
        check_times([float("nan")], 0.0, 5.0)
    assert check_times([0.0, 4.98], 0.0, 299 / 60) == [0.0, 4.98]


@pytest.mark.parametrize("options, match", [
    ({"method": "bounded", "bounds": (1.0, 0.0)}, "expected LO < HI"),
    ({"method": "bounded", "bounds": (float("nan"), 1.0)}, "expected LO < HI"),
    ({"method": "bounded"}, "needs bounds"),
    ({"method": "lstsq", "bounds": (0.0, 1.0)}, "bounds are not used by method 'lstsq'"),
    ({"method": "nnls", "smooth": 1.0}, "smoothing .* not with the bounds of 'nnls'"),
    ({"method": "bounded", "bounds": ([0.0] * 7, 1.0), "n_shapes": 8}, "bounds must be"),
    ({"ridge": float("nan")}, "--ridge nan"),
    ({"smooth": -5.0}, "--smooth -5"),
    ({"fill_gaps": -1}, "--fill-gaps -1"),
    ({"method": "magic"}, "--method 'magic'"),
])
def test_bad_solve_options(options, match):
    with pytest.raises(InputError, match=match):
        check_solve_options(**options)


def test_good_solve_options_pass():
    check_solve_options(method="bounded", bounds=(-np.inf, 1.0), ridge=0.1, fill_gaps=0)
    check_solve_options(method="bounded", bounds=(np.zeros(8), np.linspace(1, 2, 8)), n_shapes=8)   # per shape
    check_solve_options(method="lstsq", smooth=2.0, ridge=0.5)
    check_solve_options(method="nnls")


@pytest.mark.parametrize("rel, damage", [("truth/scans.json", '{"neutral": '),
                                         ("truth/scans.json", '{"neutral": {"markers": {"ULC": {"xyz": "x"}}}}'),
                                         ("recording/phonemes.csv", "phoneme,start_s,end_s\nb,0.1,x\n"),
                                         ("recording/phonemes.csv", "label,from,to\nb,0.1,0.2\n")])
def test_damaged_reference_and_annotation_files_are_named_before_any_work(session_copy, rel, damage):
    session_copy.own(rel).write_text(damage)
    _fails(session_copy, rel.split("/")[1].replace(".", r"\."))


@pytest.mark.parametrize("surface, match", [("no_such_reference_module", "no such module can be imported"),
                                            ("facevis.conventions", "lacks reference_surface and lab_from_head"),
                                            ("facevis.speaker.layout", "lacks reference_surface and lab_from_head")])
def test_a_truth_surface_that_is_no_reference_is_named_in_the_manifest(session_copy, surface, match):
    session_copy.edit('surface = "facevis.speaker.truth"', f'surface = "{surface}"')
    message = _fails(session_copy, match)
    assert str(session_copy.manifest.resolve()) in message and surface in message and "[truth] surface" in message
