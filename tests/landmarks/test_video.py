"""Video landmarks: every frame of a video gets its 468 landmarks or a stated reason, as a points-2D CSV."""

from __future__ import annotations

import json

import numpy as np
import pytest

from facevis_apps.cli import main


def _reencode(src, dst, *, fps: int = 25, codec: str = "mpeg1video", blank=()):
    """``src`` re-encoded with ``codec`` at ``fps`` (every frame kept, frames ``blank`` black); the frame count."""
    import av

    from facevis.io.video import read_video_frames

    n = 0
    with av.open(str(dst), "w") as out:
        stream = out.add_stream(codec, rate=fps)
        stream.pix_fmt = "yuv420p"
        for k, rgb in read_video_frames(src):
            if n == 0:
                stream.width, stream.height = rgb.shape[1], rgb.shape[0]
            if k in blank:
                rgb = np.zeros_like(rgb)
            for packet in stream.encode(av.VideoFrame.from_ndarray(rgb, format="rgb24")):
                out.mux(packet)
            n += 1
        for packet in stream.encode():
            out.mux(packet)
    return n


@pytest.fixture(scope="module")
def mpeg1(speaker_dir, tmp_path_factory):
    """The digital speaker's video re-encoded as a 25 fps MPEG-1 clip, frames 40-42 black (no face)."""
    path = tmp_path_factory.mktemp("mpeg1") / "clip.mpg"
    n = _reencode(speaker_dir / "recording" / "video.mp4", path, blank=(40, 41, 42))
    return path, n


def test_every_frame_of_an_mpeg1_clip_gets_landmarks_or_a_reason(mpeg1, tmp_path, capsys):
    from facevis.evaluation.camera import read_points2d
    from facevis.io.video import video_info

    clip, n = mpeg1
    assert video_info(clip)["n_frames"] == n and video_info(clip)["fps"] == pytest.approx(25)
    out = tmp_path / "landmarks.csv"
    assert main(["video", "landmarks", str(clip), "--out", str(out), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["n_frames"] == n
    assert set(summary["without"]) == {"40", "41", "42"} and summary["n_with_landmarks"] == n - 3
    # the face is found again after it was lost: the detector runs on the first frame and on frame 43
    assert summary["n_detected"] == 2
    text = out.read_text()
    assert "# frame 41: no face found" in text
    # the CSV is the points-2D format, confidence column and all
    points = read_points2d(out)
    assert sorted(points) == [k for k in range(n) if k not in (40, 41, 42)]
    assert all(len(p) == 468 for p in points.values())
    header = next(line for line in text.splitlines() if not line.startswith("#"))
    assert header == "frame,marker,u,v,confidence"


def test_landmarks_follow_the_face_from_frame_to_frame(speaker_dir):
    """Tracked landmarks match those found from scratch in the same frame (the region does not drift)."""
    from facevis.io.video import VideoSource
    from facevis.landmarks.model import FaceLandmarker
    from facevis.landmarks.video import video_landmarks

    fl = FaceLandmarker()
    video = speaker_dir / "recording" / "video.mp4"
    tracked = video_landmarks(video, landmarker=fl)
    assert tracked.found.all() and tracked.detected.sum() == 1
    with VideoSource(video) as src:
        for k, rgb in src.frames():
            if k in (30, 90, 150):
                fresh = fl(rgb)
                d = np.linalg.norm(fresh.uv - tracked.uv[k], axis=1)
                # the face spans ~200 px: tracking and a fresh detection agree within a few pixels
                assert np.median(d) < 3.0, (k, np.median(d))


def test_video_landmarks_refuses_bad_input_in_one_line(tmp_path, capsys):
    bad = tmp_path / "bad.mp4"
    bad.write_bytes(b"not a video")
    assert main(["video", "landmarks", str(bad), "--out", str(tmp_path / "x.csv")]) == 2
    err = capsys.readouterr().err
    assert "bad.mp4" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "x.csv").exists()


def test_a_video_without_any_face_is_refused_and_nothing_written(speaker_dir, tmp_path, capsys):
    clip = tmp_path / "black.mpg"
    _reencode(speaker_dir / "recording" / "video.mp4", clip, blank=range(10_000))
    out = tmp_path / "landmarks.csv"
    assert main(["video", "landmarks", str(clip), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "no frame" in err and "no face found" in err and not out.exists()
