"""MP4 writing through PyAV: frame count, audio length, atomicity, frame content."""

from __future__ import annotations

import struct
import threading

import numpy as np
import pytest
from _damage import damaged_bytes as _damaged_bytes
from _damage import fifo as _fifo

from facevis import FacevisError, FileFormatError
from facevis.io.video import VideoSource, VideoWriter, probe_video, read_video_audio, read_video_frames, video_info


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


# --------------------------------------------------------------------------------------------
# Reading on the recording clock
# --------------------------------------------------------------------------------------------

@pytest.fixture
def sample_video(speaker_dir):
    return speaker_dir / "recording" / "video.mp4"


def test_video_info_keys_of_the_sample(sample_video):
    info = video_info(sample_video)
    assert {"fps", "n_frames", "width", "height", "duration_s", "has_audio", "audio_rate_hz", "codec"} <= set(info)
    assert (info["n_frames"], info["fps"], info["width"], info["height"]) == (156, 30.0, 640, 480)
    assert info["duration_s"] == pytest.approx(5.2) and info["has_audio"] and info["audio_rate_hz"] == 48000
    assert probe_video is video_info


def test_frame_k_is_at_start_plus_k_over_fps(sample_video):
    with VideoSource(sample_video, start_time_s=-0.1) as src:
        assert (src.n_frames, src.fps, src.width, src.height) == (156, 30.0, 640, 480)
        assert src.time_of(0) == pytest.approx(-0.1) and src.time_of(33) == pytest.approx(1.0)
        np.testing.assert_allclose(src.time_of(np.arange(156)), -0.1 + np.arange(156) / 30)
        ks = np.arange(156)
        np.testing.assert_array_equal(src.frame_index(src.time_of(ks)), ks)
        # nearest frame: a little less than half a frame either side
        assert src.frame_index(1.0 + 0.49 / 30) == 33 and src.frame_index(1.0 - 0.49 / 30) == 33
        assert src.end_time_s == pytest.approx(5.1)


def test_sequential_frames_match_read_video_frames(sample_video):
    video = sample_video
    reference = list(read_video_frames(video))
    with VideoSource(video) as src:
        got = list(src.frames())
    assert [k for k, _ in got] == list(range(156)) == [k for k, _ in reference]
    for (_, a), (_, b) in zip(got, reference, strict=True):
        np.testing.assert_array_equal(a, b)


def test_random_access_and_backward_jumps_match_sequential_decoding(sample_video):
    video = sample_video
    reference = dict(read_video_frames(video))
    order = [150, 3, 3, 77, 76, 0, 155, 40, 41, 42, 140]
    with VideoSource(video, start_time_s=2.0) as src:
        for k, rgb in src.frames(src.time_of(np.array(order))):
            np.testing.assert_array_equal(rgb, reference[k])
        k, rgb = src.frame_at(2.0 + 10 / 30)
        assert k == 10
        np.testing.assert_array_equal(rgb, reference[10])


def test_frames_stream_one_at_a_time(sample_video):
    """The iterator holds only the current frame: peak memory stays near a few frames."""
    import tracemalloc

    with VideoSource(sample_video) as src:
        tracemalloc.start()
        for _ in src.frames():
            pass
        _, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
    assert peak < 10 * 640 * 480 * 3  # all 156 frames would be 144 MB


@pytest.mark.parametrize("t, hint", [(5.2, "shorter than the recording"), (-0.2, "starts after")])
def test_times_outside_the_video_name_the_file(t, hint, sample_video):
    with VideoSource(sample_video, start_time_s=-0.1) as src:
        with pytest.raises(FacevisError, match="video.mp4.*outside the video") as err:
            src.frame_at(t)
        assert hint in str(err.value)
        with pytest.raises(FacevisError, match="outside"):
            src.frames([0.0, 1.0, t])  # checked before any decoding


def test_unreadable_or_missing_video_is_a_clear_error(tmp_path):
    bad = tmp_path / "broken.mp4"
    bad.write_bytes(b"\x00" * 1000)
    with pytest.raises(FacevisError, match="broken.mp4"):
        VideoSource(bad)
    with pytest.raises(FacevisError, match="not found"):
        VideoSource(tmp_path / "none.mp4")


def test_any_frame_rate_and_size_reads_back(tmp_path):
    out = tmp_path / "odd.mp4"
    with VideoWriter(out, fps=25, size=(50, 30)) as w:
        for k in range(12):
            w.write(np.full((30, 50, 3), 20 * k, np.uint8))
    with VideoSource(out, start_time_s=1.0) as src:
        assert (src.fps, src.n_frames, src.width, src.height) == (25.0, 12, 50, 30)
        k, rgb = src.frame_at(1.0 + 7 / 25)
        assert k == 7 and abs(rgb.mean() - 140) < 3


def test_audio_of_a_video_is_mono_float_at_its_rate(tmp_path):
    rate = 16000
    tone = 0.5 * np.sin(2 * np.pi * 440 * np.arange(rate) / rate)
    out = tmp_path / "tone.mp4"
    with VideoWriter(out, fps=10, size=(32, 32), audio=tone, audio_rate=rate, aac_rate=16000) as w:
        for _ in range(10):
            w.write(np.zeros((32, 32, 3), np.uint8))
    samples, got_rate = read_video_audio(out)
    assert got_rate == 16000 and samples.ndim == 1 and samples.dtype == np.float64
    assert abs(samples.size / got_rate - 1.0) < 0.1
    assert np.sqrt(np.mean(samples[2000:14000] ** 2)) == pytest.approx(0.5 / np.sqrt(2), rel=0.1)
    silent = tmp_path / "silent.mp4"
    with VideoWriter(silent, fps=10, size=(32, 32)) as w:
        w.write(np.zeros((32, 32, 3), np.uint8))
    with pytest.raises(FacevisError, match="no audio"):
        read_video_audio(silent)


def test_threaded_writer_keeps_every_frame_in_order(tmp_path):
    from facevis.io.video import VideoWriter as Writer

    out = tmp_path / "t.mp4"
    with Writer(out, fps=30, size=(64, 48), threaded=True) as w:
        for k in range(40):
            w.write(np.full((48, 64, 3), 5 * k, np.uint8))
    frames = dict(read_video_frames(out))
    assert len(frames) == 40
    means = [frames[k].mean() for k in range(40)]
    assert np.all(np.diff(means) > 0)  # frames in the order written


def test_threaded_writer_failure_leaves_nothing(tmp_path):
    from facevis.io.video import VideoWriter as Writer

    out = tmp_path / "t.mp4"
    with pytest.raises(FacevisError, match="frame must be"):
        with Writer(out, fps=30, size=(64, 48), threaded=True) as w:
            w.write(np.zeros((48, 64, 3), np.uint8))
            w.write(np.zeros((10, 64, 3), np.uint8))
    assert list(tmp_path.iterdir()) == []


def test_prefetched_frames_equal_direct_decoding(sample_video):
    direct = list(read_video_frames(sample_video, [2, 5, 9]))
    ahead = list(read_video_frames(sample_video, [2, 5, 9], prefetch=3))
    assert [k for k, _ in ahead] == [2, 5, 9]
    assert all(np.array_equal(a, b) for (_, a), (_, b) in zip(direct, ahead))


def test_prefetch_stops_its_worker_when_the_consumer_stops(sample_video):

    frames = read_video_frames(sample_video, prefetch=2)
    next(frames)
    frames.close()  # the consumer leaves early: the decoder thread must end, not hang on a full queue
    assert not any(t.name == "facevis-video-decoder" for t in threading.enumerate())


def test_prefetch_hands_decoding_errors_to_the_consumer(tmp_path):
    bad = tmp_path / "bad.mp4"
    bad.write_bytes(b"\x00" * 1000)
    with pytest.raises(FacevisError, match="bad.mp4"):
        list(read_video_frames(bad, prefetch=2))


# --------------------------------------------------------------------------------------------
# Damaged and implausible files
# --------------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def sample_bytes(speaker_dir):
    return (speaker_dir / "recording" / "video.mp4").read_bytes()


def _video_box(data: bytes, tag: bytes) -> int:
    """Offset of the first ``tag`` box of the video track (the sample's first track), just after the tag."""
    first = data.index(b"trak")
    second = data.index(b"trak", first + 4)
    assert b"vide" in data[first:second]
    i = data.index(tag, first) + 4
    assert i < second
    return i


def _patched(data: bytes, offset: int, value: int) -> bytes:
    return data[:offset] + struct.pack(">I", value) + data[offset + 4:]


@pytest.mark.parametrize("damage, expected", [
    (lambda d: _patched(d, _video_box(d, b"stsz") + 8, 0), "the video stream holds no frames"),
    (lambda d: _patched(d, _video_box(d, b"mdhd") + 12, 0), "frame rate 0.00195312 fps is not plausible"),
    (lambda d: _patched(d, _video_box(d, b"stts") + 12, 1), "frame rate 15360 fps is not plausible"),
    (lambda d: _patched(d, _video_box(d, b"stts") + 12, 2**31), "fps is not plausible; expected 0.1 to 10000 fps"),
    (lambda d: d[: len(d) // 2], "not a readable video"),
    (lambda d: d[:100], "not a readable video"),
    (lambda d: d[:4] + bytes(b ^ 0xFF for b in d[4:8]) + d[8:], "the top-level box at byte 0 has no four-letter type"),
    (lambda d: d + b"junk", "4 stray bytes after the last box"),
    (lambda d: d.replace(b"stsd", b"stsX", 1), "the video stream's codec cannot be decoded"),   # was AttributeError
])
def test_implausible_or_damaged_video_is_one_clear_error(damage, expected, sample_bytes, tmp_path):
    path = tmp_path / "bad.mp4"
    path.write_bytes(damage(sample_bytes))
    with pytest.raises(FileFormatError) as info:
        video_info(path)
    message = str(info.value)
    assert message.startswith(f"{path}: ") and expected in message and "\n" not in message


def test_a_cut_mdat_is_refused_even_when_ffmpeg_would_read_on(sample_video, tmp_path):
    import av

    fast = tmp_path / "fast.mp4"                       # the header first ("faststart"): FFmpeg reads a cut file
    with av.open(str(sample_video)) as src, av.open(str(fast), "w", format="mp4",
                                                    options={"movflags": "faststart"}) as dst:
        streams = {s.index: dst.add_stream_from_template(s) for s in src.streams}
        for packet in src.demux():
            if packet.dts is not None:
                packet.stream = streams[packet.stream.index]
                dst.mux(packet)
    data = fast.read_bytes()
    assert data.index(b"moov") < data.index(b"mdat") and video_info(fast)["n_frames"] == 156
    cut = tmp_path / "cut.mp4"
    cut.write_bytes(data[: len(data) // 2])
    with pytest.raises(FileFormatError, match=r"cut\.mp4: truncated MP4: the 'mdat' box at byte \d+ declares"):
        video_info(cut)
    with pytest.raises(FileFormatError, match="truncated MP4"):
        list(read_video_frames(cut, [0]))


def test_metadata_that_is_not_utf8_does_not_stop_reading(sample_bytes, tmp_path):
    assert sample_bytes.count(b"Lavf62.12.103") == 1 and len(b"Lavf\xd4\xff.12.103") == len(b"Lavf62.12.103")
    path = tmp_path / "latin.mp4"
    path.write_bytes(sample_bytes.replace(b"Lavf62.12.103", b"Lavf\xd4\xff.12.103"))    # PyAV: UnicodeDecodeError
    assert video_info(path)["n_frames"] == 156
    assert [k for k, _ in read_video_frames(path, [0, 3])] == [0, 3]
    assert read_video_audio(path)[1] == 48000
    with VideoSource(path) as src:
        assert src.frame(2).shape == (480, 640, 3)



@pytest.mark.parametrize("read", [video_info, VideoSource, read_video_audio, lambda p: read_video_frames(p, [0]),
                                  lambda p: read_video_frames(p, prefetch=2)],
                         ids=["video_info", "VideoSource", "read_video_audio", "read_video_frames", "prefetched"])
def test_what_is_not_a_regular_file_is_refused_at_once(read, tmp_path):
    with pytest.raises(FileFormatError, match="pipe.mp4: is a named pipe"):
        read(_fifo(tmp_path / "pipe.mp4"))              # read_video_frames too: before the first frame is asked for
    (tmp_path / "dir.mp4").mkdir()
    with pytest.raises(FileFormatError, match="dir.mp4: is a directory, expected a video file"):
        read(tmp_path / "dir.mp4")



def test_damaged_bytes_give_a_video_or_one_clear_error(sample_bytes, tmp_path, capfd):
    hypothesis = pytest.importorskip("hypothesis")
    path = tmp_path / "damaged.mp4"
    moov = range(sample_bytes.index(b"moov") - 4, len(sample_bytes))     # the header: at the end of this file

    @hypothesis.settings(max_examples=40, deadline=None, database=None)
    @hypothesis.given(_damaged_bytes(hypothesis.strategies, sample_bytes, hot=moov))
    def check(damaged):
        path.write_bytes(damaged)
        try:
            info = video_info(path)
            with VideoSource(path) as src:
                assert src.frame(0).shape == (info["height"], info["width"], 3)
            if info["has_audio"]:
                read_video_audio(path)
        except FileFormatError as exc:
            assert str(exc).startswith(f"{path}: ") and "\n" not in str(exc)
        else:
            assert info["n_frames"] > 0 and 0.1 <= info["fps"] <= 10_000

    check()
    assert capfd.readouterr().err == ""
