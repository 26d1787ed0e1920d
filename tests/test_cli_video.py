"""``facevis video info`` and ``facevis camera calibrate``, run in-process."""

from __future__ import annotations

import json

import pytest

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
