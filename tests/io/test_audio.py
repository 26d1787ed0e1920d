"""WAV audio: PCM round trips, clipping, and clear errors for what is not integer PCM."""

from __future__ import annotations

import logging
import struct
import wave

import numpy as np
import pytest
from _damage import damaged_bytes as _damaged_bytes
from _damage import fifo as _fifo

from facevis import FileFormatError, InputError
from facevis.io.audio import read_wav, write_wav


def _tone(n=2000, rate=10_000, amp=0.8):
    t = np.arange(n) / rate
    return amp * np.sin(2 * np.pi * 440.0 * t)


@pytest.mark.parametrize("width", [1, 2, 3, 4])
def test_write_read_is_within_half_a_quantization_step(tmp_path, width):
    x = _tone()
    y, rate = read_wav(write_wav(tmp_path / "t.wav", x, 10_000, sample_width=width))
    assert rate == 10_000 and y.shape == x.shape and y.dtype == np.float64
    assert np.abs(y - x).max() <= 0.5 / 2 ** (8 * width - 1) + 1e-15


def test_read_write_read_is_exact(tmp_path):
    y, rate = read_wav(write_wav(tmp_path / "a.wav", _tone(), 10_000))
    z, _ = read_wav(write_wav(tmp_path / "b.wav", y, rate))
    np.testing.assert_array_equal(z, y)
    assert (tmp_path / "a.wav").read_bytes() == (tmp_path / "b.wav").read_bytes()


def test_default_is_16_bit_pcm_mono(tmp_path):
    path = write_wav(tmp_path / "t.wav", _tone(), 10_000)
    with wave.open(str(path)) as w:
        assert (w.getnchannels(), w.getsampwidth(), w.getframerate(), w.getnframes()) == (1, 2, 10_000, 2000)


def test_stereo_keeps_its_channels(tmp_path):
    x = np.stack([_tone(), -0.5 * _tone()], axis=1)
    y, _ = read_wav(write_wav(tmp_path / "s.wav", x, 44_100))
    assert y.shape == (2000, 2)
    np.testing.assert_allclose(y, x, atol=1 / 32768)


def test_full_scale_codes_map_to_minus_one_and_just_below_one(tmp_path):
    y, _ = read_wav(write_wav(tmp_path / "f.wav", np.array([-1.0, 0.0, 1.0]), 8000))
    np.testing.assert_array_equal(y, [-1.0, 0.0, 32767 / 32768])


def test_clipping_is_logged_and_the_input_is_not_modified(tmp_path, caplog):
    x = np.array([0.0, 1.5, -2.0, 0.5])
    before = x.copy()
    with caplog.at_level(logging.WARNING, logger="facevis.io.audio"):
        y, _ = read_wav(write_wav(tmp_path / "c.wav", x, 8000))
    assert "clipping 2 of 4 samples" in caplog.text
    np.testing.assert_array_equal(x, before)
    np.testing.assert_allclose(y, [0.0, 32767 / 32768, -1.0, 0.5], atol=1 / 65536)


def test_a_recording_without_samples_is_refused_and_not_written(tmp_path):
    path = tmp_path / "e.wav"
    with wave.open(str(path), "wb") as w:           # a well-formed WAV with an empty data chunk
        w.setnchannels(1)
        w.setsampwidth(2)
        w.setframerate(10_000)
    with pytest.raises(FileFormatError, match=r"e\.wav: the WAV file holds no samples"):
        read_wav(path)
    with pytest.raises(InputError, match="no audio samples"):
        write_wav(tmp_path / "out" / "e.wav", np.zeros(0), 10_000)
    assert not (tmp_path / "out").exists()


def _float_wav(path):
    """A valid IEEE-float WAV header (format tag 3), which the wave module refuses."""
    data = np.zeros(10, dtype="<f4").tobytes()
    fmt = struct.pack("<HHIIHH", 3, 1, 8000, 32000, 4, 32)
    body = b"WAVE" + b"fmt " + struct.pack("<I", len(fmt)) + fmt + b"data" + struct.pack("<I", len(data)) + data
    path.write_bytes(b"RIFF" + struct.pack("<I", len(body)) + body)
    return path


def test_float_wav_is_refused_with_the_reason(tmp_path):
    with pytest.raises(FileFormatError, match=r"float\.wav: IEEE floating point WAV is not supported"):
        read_wav(_float_wav(tmp_path / "float.wav"))


@pytest.mark.parametrize("content, match", [
    (b"not a wave file at all, just text", "not a WAV file"),
    (b"RIFF", "truncated|damaged|not a WAV"),
    (b"", "truncated|damaged|not a WAV"),
])
def test_non_wav_is_one_clear_error_naming_the_file(tmp_path, content, match):
    path = tmp_path / "bad.wav"
    path.write_bytes(content)
    with pytest.raises(FileFormatError, match=match) as info:
        read_wav(path)
    assert str(info.value).startswith(str(path))


def test_truncated_data_is_reported(tmp_path):
    raw = write_wav(tmp_path / "t.wav", _tone(), 10_000).read_bytes()
    path = tmp_path / "cut.wav"
    path.write_bytes(raw[:len(raw) - 1000])
    with pytest.raises(FileFormatError, match="declares 2000 frames, the data hold 1500"):
        read_wav(path)


def test_missing_file(tmp_path):
    with pytest.raises(FileFormatError, match="no such file"):
        read_wav(tmp_path / "none.wav")


@pytest.mark.parametrize("samples, rate, kwargs, match", [
    (np.array([0.0, np.nan]), 8000, {}, "NaN"),
    (np.zeros((2, 2, 2)), 8000, {}, "shape"),
    (np.zeros(4), 8000.5, {}, "whole number"),
    (np.zeros(4), 0, {}, "positive"),
    (np.zeros(4), 4_000_000_000, {}, "1000..1000000"),
    (np.zeros(4), 999, {}, "1000..1000000"),
    (np.zeros((4, 65)), 8000, {}, "1..64 channels"),
    (np.zeros(4), 8000, {"sample_width": 5}, "sample_width"),
])
def test_bad_arguments_write_nothing(tmp_path, samples, rate, kwargs, match):
    out = tmp_path / "out"
    out.mkdir()
    with pytest.raises(InputError, match=match):
        write_wav(out / "x.wav", samples, rate, **kwargs)
    assert list(out.iterdir()) == []


# ------------------------------------------------------------------------------------------ damaged headers

def _patched(data: bytes, offset: int, fmt: str, value) -> bytes:
    return data[:offset] + struct.pack(fmt, value) + data[offset + struct.calcsize(fmt):]


@pytest.fixture(scope="module")
def speaker_wav(speaker_dir):
    """The digital speaker's 10 kHz 16-bit mono WAV: RIFF, fmt at 12 (channels at 22, rate at 24), data at 36."""
    return (speaker_dir / "recording" / "audio.wav").read_bytes()


@pytest.mark.parametrize("damage, expected", [
    (lambda d: _patched(d, 24, "<I", 4_000_000_000), "sample rate 4000000000 Hz; a recording is sampled at 1000 Hz "
                                                     "to 1000000 Hz"),
    (lambda d: _patched(d, 24, "<I", 10), "sample rate 10 Hz"),
    (lambda d: _patched(d, 22, "<H", 65535), "65535 channels; expected 1..64"),
    (lambda d: _patched(d, 22, "<H", 0), "damaged WAV file (bad # of channels)"),
    (lambda d: _patched(d, 16, "<I", 0x7FFFFFF0), "a chunk's size runs past the end of the RIFF data"),   # RuntimeError
    (lambda d: _patched(d, 34, "<H", 7), "7 bits per sample; expected 8, 16, 24 or 32"),     # wave reads it as 8
    (lambda d: _patched(d, 32, "<H", 0), "block align 0 bytes, but 1 channel(s) of 16-bit samples make frames of 2"),
    (lambda d: _patched(d, 40, "<I", 0), "holds no samples"),
    (lambda d: d[:30], "truncated WAV file: the header ends early"),
    (lambda d: d[:44] + d[44:1044], "declares 50000 frames, the data hold 500"),
])
def test_damaged_wav_header_is_one_clear_error(damage, expected, speaker_wav, tmp_path):
    path = tmp_path / "bad.wav"
    path.write_bytes(damage(speaker_wav))
    with pytest.raises(FileFormatError) as info:
        read_wav(path)
    assert str(info.value).startswith(f"{path}: ") and expected in str(info.value)



def test_what_is_not_a_regular_file_is_refused(tmp_path):
    with pytest.raises(FileFormatError, match="pipe.wav: is a named pipe"):
        read_wav(_fifo(tmp_path / "pipe.wav"))
    (tmp_path / "dir.wav").mkdir()
    with pytest.raises(FileFormatError, match="dir.wav: is a directory, expected a WAV file"):
        read_wav(tmp_path / "dir.wav")



def test_damaged_bytes_give_samples_or_one_clear_error(speaker_wav, tmp_path, capfd):
    hypothesis = pytest.importorskip("hypothesis")
    path = tmp_path / "damaged.wav"

    @hypothesis.settings(max_examples=40, deadline=None, database=None)
    @hypothesis.given(_damaged_bytes(hypothesis.strategies, speaker_wav, hot=44))
    def check(damaged):
        path.write_bytes(damaged)
        try:
            samples, rate = read_wav(path)
        except FileFormatError as exc:
            assert str(exc).startswith(f"{path}: ") and "\n" not in str(exc)
        else:
            assert 1000 <= rate <= 1_000_000 and len(samples) > 0 and np.all(np.abs(samples) <= 1.0)

    check()
    assert capfd.readouterr().err == ""
