"""MP4 writing through PyAV: frame count, audio length, atomicity, frame content."""

from __future__ import annotations

import numpy as np
import pytest

from facevis import FacevisError
from facevis.videoio import VideoWriter, probe_video, read_video_frames


def test_video_with_audio_round_trip(tmp_path):
    rate = 10_000
    audio = 0.3 * np.sin(2 * np.pi * 220 * np.arange(2 * rate) / rate)
    out = tmp_path / "a.mp4"
    with VideoWriter(out, fps=30, size=(96, 64), audio=audio, audio_rate=rate) as w:
        for k in range(60):
            frame = np.zeros((64, 96, 3), np.uint8)
            frame[:, : k + 1] = 200  # a growing bright band
            w.write(frame)
    info = probe_video(out)
    assert info["n_frames"] == 60 and info["fps"] == pytest.approx(30.0)
    assert (info["width"], info["height"]) == (96, 64)
    assert info["has_audio"] and abs(info["audio_duration_s"] - 2.0) < 1 / 30
    frames = dict(read_video_frames(out, [0, 59]))
    assert frames[0][:, 10:].mean() < 20 and frames[59][:, :50].mean() > 180


def test_failed_write_leaves_nothing(tmp_path):
    out = tmp_path / "b.mp4"
    with pytest.raises(FacevisError, match="frame must be"):
        with VideoWriter(out, fps=30, size=(32, 32)) as w:
            w.write(np.zeros((32, 32, 3), np.uint8))
            w.write(np.zeros((16, 32, 3), np.uint8))
    assert list(tmp_path.iterdir()) == []


def test_odd_size_is_refused(tmp_path):
    with pytest.raises(FacevisError, match="even"):
        VideoWriter(tmp_path / "c.mp4", fps=30, size=(33, 32))
    assert list(tmp_path.iterdir()) == []


def test_probe_of_a_non_video_names_the_file(tmp_path):
    bad = tmp_path / "x.mp4"
    bad.write_bytes(b"not a video at all")
    with pytest.raises(FacevisError, match="x.mp4"):
        probe_video(bad)
