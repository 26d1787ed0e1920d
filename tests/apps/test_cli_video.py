"""``facevis video info`` and ``facevis camera calibrate``, run in-process."""

from __future__ import annotations

import json
import struct
import time

import numpy as np
import pytest
from _damage import fifo as _fifo

from facevis_apps.cli import main


def test_video_info_prints_a_table(speaker_dir, capsys):
    assert main(["video", "info", str(speaker_dir / "recording" / "video.mp4")]) == 0
    out = capsys.readouterr().out
    for text in ("640 x 480 px", "30 fps", "156", "5.200 s", "48000 Hz", "h264"):
        assert text in out


def test_video_info_json_has_the_documented_keys(speaker_dir, capsys):
    assert main(["video", "info", str(speaker_dir / "recording" / "video.mp4"), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert {"fps", "n_frames", "width", "height", "duration_s", "has_audio", "audio_rate_hz", "codec"} <= set(info)
    assert (info["fps"], info["n_frames"], info["width"], info["height"]) == (30.0, 156, 640, 480)
    assert info["duration_s"] == pytest.approx(5.2) and info["has_audio"] is True and info["audio_rate_hz"] == 48000


@pytest.mark.parametrize("content", [b"garbage, not a video", None])
def test_video_info_of_a_bad_file_exits_2_with_one_line(tmp_path, capsys, content):
    path = tmp_path / "bad.mp4"
    if content is not None:
        path.write_bytes(content)
    assert main(["video", "info", str(path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "bad.mp4" in err and "Traceback" not in err



def _zero_timescale(data: bytes) -> bytes:
    """The sample video with the time scale of its video track (mdhd) set to 0."""
    i = data.index(b"mdhd", data.index(b"trak")) + 4 + 12
    return data[:i] + struct.pack(">I", 0) + data[i + 4:]


@pytest.mark.parametrize("name, expected", [
    ("fifo", "is a named pipe (FIFO), not a regular file; expected a video file"),
    ("directory", "is a directory, expected a video file"),
    ("zero_timescale", "frame rate 0.00195312 fps is not plausible"),
    ("no_frames", "the video stream holds no frames"),
])
def test_video_info_of_bad_input_is_one_line_at_once(name, expected, speaker_dir, tmp_path, capfd):
    path = tmp_path / "bad.mp4"
    data = (speaker_dir / "recording" / "video.mp4").read_bytes()
    if name == "fifo":
        _fifo(path)
    elif name == "directory":
        path.mkdir()
    elif name == "zero_timescale":
        path.write_bytes(_zero_timescale(data))
    else:                                       # the video track's sample count (stsz) set to 0
        i = data.index(b"stsz", data.index(b"trak")) + 4 + 8
        path.write_bytes(data[:i] + struct.pack(">I", 0) + data[i + 4:])
    t0 = time.monotonic()
    assert main(["video", "info", str(path)]) == 2
    assert time.monotonic() - t0 < 5.0
    captured = capfd.readouterr()
    lines = captured.err.splitlines()
    assert captured.out == "" and len(lines) == 1
    assert lines[0].startswith(f"facevis video: error: {path}: ") and expected in lines[0]


def test_video_info_reads_metadata_that_is_not_utf8(speaker_dir, tmp_path, capfd):
    path = tmp_path / "latin.mp4"
    data = (speaker_dir / "recording" / "video.mp4").read_bytes()
    path.write_bytes(data.replace(b"Lavf62.12.103", b"Lavf\xd4\xff.12.103"))    # was a UnicodeDecodeError traceback
    assert main(["video", "info", str(path), "--json"]) == 0
    captured = capfd.readouterr()
    assert json.loads(captured.out)["n_frames"] == 156 and captured.err == ""


# --------------------------------------------------------------------------------------------
# facevis camera calibrate
# --------------------------------------------------------------------------------------------

def _write_points2d(path, speaker_dir, *, noise_px, frames=range(0, 156, 5), seed=0):
    """Truth markers at the video frames' times, projected through the true camera, as the CSV a tracker writes."""
    from facevis.evaluation.camera import read_camera
    from facevis.io.markers import read_markers

    cam = read_camera(speaker_dir / "recording" / "camera.json")
    markers = read_markers(speaker_dir / "truth" / "markers_lab.trc")
    rng = np.random.default_rng(seed)
    lines = ["frame,marker,u,v"]
    for k in frames:
        i = round((-0.1 + k / 30 - markers.start_time_s) * markers.rate_hz)  # 60 Hz markers, 30 fps video
        if not 0 <= i < markers.n_frames:
            continue  # a tracker may also give frames outside the recording; the CLI skips them
        uv = cam.project(markers.positions[i]) + rng.normal(0.0, noise_px, (markers.n_markers, 2))
        lines += [f"{k},{name},{u:.6f},{v:.6f}" for name, (u, v) in zip(markers.names, uv, strict=True)]
    path.write_text("\n".join(lines) + "\n")
    return cam


@pytest.mark.parametrize("noise_px, bound_px", [(0.0, 0.01), (0.3, 0.5)])
def test_calibrate_recovers_the_digital_speaker_camera(speaker_dir, tmp_path, capsys, noise_px, bound_px):
    from facevis.evaluation.camera import read_camera

    csv_path = tmp_path / "points2d.csv"
    truth = _write_points2d(csv_path, speaker_dir, noise_px=noise_px)
    out = tmp_path / "cal" / "camera.json"
    assert main(["camera", "calibrate", str(speaker_dir), "--points2d", str(csv_path), "--out", str(out),
                 "--markers", str(speaker_dir / "truth" / "markers_lab.trc"), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["rms_px"] < bound_px and report["rms_px"] <= report["dlt_rms_px"] + 1e-9
    assert report["n_points"] == 23 * report["n_frames_used"] and report["n_frames_used"] == 30
    got = read_camera(out)
    tol = 1e-3 if noise_px == 0 else 0.02
    np.testing.assert_allclose(got.K, truth.K, rtol=tol, atol=tol * 500)
    np.testing.assert_allclose(got.center, truth.center, rtol=tol, atol=tol * 50)
    np.testing.assert_allclose(got.R, truth.R, atol=tol)


def test_calibrate_with_a_marker_file_and_a_centred_principal_point(speaker_dir, tmp_path, capsys):
    csv_path = tmp_path / "points2d.csv"
    _write_points2d(csv_path, speaker_dir, noise_px=0.0, frames=range(0, 156, 10))
    out = tmp_path / "camera.json"
    assert main(["camera", "calibrate", str(speaker_dir / "truth" / "markers_lab.trc"), "--points2d", str(csv_path),
                 "--out", str(out), "--video", str(speaker_dir / "recording" / "video.mp4"),
                 "--video-start", "-0.1", "--centre-principal-point", "--frames", "10", "20", "30"]) == 0
    text = capsys.readouterr().out
    assert "69 correspondences in 3 video frames" in text and "RMS 0.000 px" in text
    from facevis.evaluation.camera import read_camera

    cam = read_camera(out)
    assert (cam.cx, cam.cy) == (320.0, 240.0)


def test_calibrate_from_the_recorded_markers_of_the_session(speaker_dir, tmp_path, capsys):
    """The session's own (noisy, 0.16 mm) markers: the error is the 3D noise seen through the camera."""
    csv_path = tmp_path / "points2d.csv"
    _write_points2d(csv_path, speaker_dir, noise_px=0.0)
    out = tmp_path / "camera.json"
    assert main(["camera", "calibrate", str(speaker_dir / "session.toml"), "--points2d", str(csv_path),
                 "--out", str(out), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["rms_px"] < 1.0 and report["points_missing_3d"] > 0


@pytest.mark.parametrize("make, message", [
    (lambda d, p: ["--points2d", str(p / "none.csv")], "not found"),
    (lambda d, p: ["--points2d", str(p / "few.csv")], "at least 6"),
    (lambda d, p: ["--points2d", str(p / "unknown.csv")], "unknown marker"),
    (lambda d, p: ["--points2d", str(p / "few.csv"), "--video", str(p / "broken.mp4")], "broken.mp4"),
])
def test_calibrate_bad_input_exits_2_and_writes_nothing(speaker_dir, tmp_path, capsys, make, message):
    (tmp_path / "few.csv").write_text("frame,marker,u,v\n30,ULC,300,200\n30,ULR,310,200\n")
    (tmp_path / "unknown.csv").write_text("frame,marker,u,v\n30,NOSE,300,200\n")
    (tmp_path / "broken.mp4").write_bytes(b"not a video")
    out = tmp_path / "out" / "camera.json"
    argv = ["camera", "calibrate", str(speaker_dir), "--out", str(out), *make(speaker_dir, tmp_path)]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and message in err and "Traceback" not in err
    assert not out.exists()


def test_calibrate_refuses_to_overwrite_the_session_camera(speaker_dir, tmp_path, capsys):
    csv_path = tmp_path / "points2d.csv"
    _write_points2d(csv_path, speaker_dir, noise_px=0.0, frames=[30, 60])
    camera = speaker_dir / "recording" / "camera.json"
    before = camera.read_bytes()
    assert main(["camera", "calibrate", str(speaker_dir), "--points2d", str(csv_path), "--out", str(camera)]) == 2
    assert "overwrite" in capsys.readouterr().err and camera.read_bytes() == before


def test_calibrate_a_marker_file_needs_the_video(speaker_dir, tmp_path, capsys):
    csv_path = tmp_path / "points2d.csv"
    csv_path.write_text("frame,marker,u,v\n")
    assert main(["camera", "calibrate", str(speaker_dir / "truth" / "markers_lab.trc"), "--points2d",
                 str(csv_path), "--out", str(tmp_path / "c.json")]) == 2
    assert "--video" in capsys.readouterr().err
