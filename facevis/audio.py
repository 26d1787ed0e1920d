"""WAV audio: read and write uncompressed PCM through the standard library.

facevis uses Python's :mod:`wave` module and numpy rather than
``scipy.io.wavfile``: the recordings of the paper and of the digital speaker
are plain PCM, and ``wave`` gives clear errors for everything else.  Samples
in memory are float64 in ``[-1, 1]``.

Integer codes map to floats by the full scale ``2**(bits - 1)``:
``x = code / 2**(bits - 1)`` on reading and ``code = round(x * 2**(bits - 1))``
(clipped to the integer range) on writing, so a read/write round trip is exact
and a write/read round trip is within half a quantization step.  8-bit WAV is
unsigned (offset 128), as the format defines.
"""

from __future__ import annotations

import logging
import os
import re
import wave
from pathlib import Path

import numpy as np

from ._atomic import atomic_path
from .errors import FileFormatError, InputError

__all__ = ["read_wav", "write_wav"]

log = logging.getLogger(__name__)

#: WAVE format tags that the wave module refuses, for a helpful message.
_FORMAT_NAMES = {
    2: "Microsoft ADPCM", 3: "IEEE floating point", 6: "A-law", 7: "mu-law", 17: "IMA ADPCM",
    85: "MPEG layer 3", 65534: "WAVE_FORMAT_EXTENSIBLE",
}


def _decode(raw: bytes, width: int) -> np.ndarray:
    """Integer PCM bytes to float64 in [-1, 1)."""
    if width == 1:
        return (np.frombuffer(raw, dtype=np.uint8).astype(np.float64) - 128.0) / 128.0
    if width == 2:
        return np.frombuffer(raw, dtype="<i2") / 32768.0
    if width == 3:
        b = np.frombuffer(raw, dtype=np.uint8).reshape(-1, 3).astype(np.int32)
        codes = b[:, 0] | (b[:, 1] << 8) | (b[:, 2] << 16)
        codes = np.where(codes >= 1 << 23, codes - (1 << 24), codes)
        return codes / float(1 << 23)
    return np.frombuffer(raw, dtype="<i4") / float(1 << 31)


def _encode(x: np.ndarray, width: int) -> bytes:
    """float64 in [-1, 1] to little-endian integer PCM bytes."""
    full = float(1 << (8 * width - 1))
    codes = np.clip(np.rint(x * full), -full, full - 1).astype(np.int64)
    if width == 1:
        return (codes + 128).astype(np.uint8).tobytes()
    if width == 2:
        return codes.astype("<i2").tobytes()
    if width == 3:
        u = (codes & 0xFFFFFF).astype("<u4")
        return u.view(np.uint8).reshape(-1, 4)[:, :3].tobytes()
    return codes.astype("<i4").tobytes()


def read_wav(path: str | os.PathLike) -> tuple[np.ndarray, int]:
    """Read an uncompressed PCM WAV file.

    Parameters
    ----------
    path : str or os.PathLike
        A RIFF/WAVE file with 8-, 16-, 24- or 32-bit integer PCM samples.

    Returns
    -------
    samples : ndarray, float64
        Shape ``(n,)`` for mono, ``(n, channels)`` otherwise, values in
        ``[-1, 1)``.
    rate_hz : int
        Samples per second (per channel).

    Raises
    ------
    FileFormatError
        When the file is missing, not a WAV file, damaged or truncated, or
        compressed / floating point (convert it to integer PCM first, e.g.
        ``ffmpeg -i in.wav -c:a pcm_s16le out.wav``).

    Examples
    --------
    >>> samples, rate = read_wav("sample_data/digital_speaker/audio.wav")   # doctest: +SKIP
    >>> rate, samples.dtype                                                 # doctest: +SKIP
    (10000, dtype('float64'))
    """
    path = Path(path)
    if not path.is_file():
        raise FileFormatError(path, "no such file" if not path.exists() else "not a regular file")
    try:
        with wave.open(str(path), "rb") as w:
            channels, width, rate, n = w.getnchannels(), w.getsampwidth(), w.getframerate(), w.getnframes()
            raw = w.readframes(n)
    except wave.Error as exc:
        message = str(exc)
        match = re.search(r"unknown format: (\d+)", message)
        if match:
            code = int(match.group(1))
            name = _FORMAT_NAMES.get(code, f"format tag {code}")
            raise FileFormatError(path, f"{name} WAV is not supported; expected uncompressed integer PCM "
                                        "(convert with: ffmpeg -i IN -c:a pcm_s16le OUT.wav)") from None
        if "RIFF" in message or "WAVE" in message:
            raise FileFormatError(path, "not a WAV file (no RIFF/WAVE header)") from None
        raise FileFormatError(path, f"damaged WAV file ({message})") from None
    except EOFError:
        raise FileFormatError(path, "truncated WAV file: the header ends early") from None
    except OSError as exc:
        raise FileFormatError(path, f"cannot read the file ({exc.strerror or exc})") from None
    if channels < 1 or width not in (1, 2, 3, 4) or rate <= 0:
        raise FileFormatError(path, f"damaged WAV header: {channels} channels, {8 * width}-bit samples, {rate} Hz")
    frame_bytes = channels * width
    if len(raw) < n * frame_bytes:
        raise FileFormatError(path, f"truncated WAV file: the header declares {n} frames, the data hold "
                                    f"{len(raw) // frame_bytes}")
    samples = _decode(raw[:n * frame_bytes], width)
    samples = samples.reshape(n, channels) if channels > 1 else samples.reshape(n)
    return np.ascontiguousarray(samples, dtype=np.float64), int(rate)


def write_wav(path: str | os.PathLike, samples, rate_hz: float, *, sample_width: int = 2) -> Path:
    """Write samples as an uncompressed integer PCM WAV file (atomically).

    Parameters
    ----------
    path : str or os.PathLike
        The output file.
    samples : array_like, shape (n,) or (n, channels)
        Values in ``[-1, 1]``; larger magnitudes are clipped, with a logged
        warning.  The input is not modified.
    rate_hz : float
        Samples per second; must be a positive whole number.
    sample_width : {1, 2, 3, 4}, optional
        Bytes per sample: 2 (16-bit, the default), 1 (8-bit unsigned),
        3 (24-bit) or 4 (32-bit).

    Returns
    -------
    pathlib.Path
        ``path``.

    Examples
    --------
    >>> import numpy as np
    >>> t = np.arange(10000) / 10000
    >>> write_wav(tmp_path / "tone.wav", 0.5 * np.sin(2 * np.pi * 220 * t), 10000)   # doctest: +SKIP
    PosixPath('.../tone.wav')
    """
    path = Path(path)
    if sample_width not in (1, 2, 3, 4):
        raise InputError(f"{path}: sample_width must be 1, 2, 3 or 4 bytes, got {sample_width!r}")
    try:
        x = np.asarray(samples, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(f"{path}: audio samples must be numeric") from None
    if x.ndim == 1:
        channels = 1
    elif x.ndim == 2 and x.shape[1] >= 1:
        channels = x.shape[1]
    else:
        raise InputError(f"{path}: audio samples must have shape (n,) or (n, channels), got {x.shape}")
    if not np.isfinite(x).all():
        raise InputError(f"{path}: audio samples contain NaN or infinite values")
    try:
        rate = float(rate_hz)
    except (TypeError, ValueError):
        raise InputError(f"{path}: rate_hz must be a number, got {rate_hz!r}") from None
    if not (rate > 0 and rate == int(rate)):
        raise InputError(f"{path}: rate_hz must be a positive whole number of samples per second, got {rate_hz!r}")
    over = int(np.count_nonzero(np.abs(x) > 1.0))
    if over:
        log.warning("%s: clipping %d of %d samples with |x| > 1 (peak %.3g)", path, over, x.size,
                    float(np.abs(x).max()))
    data = _encode(np.clip(x, -1.0, 1.0).reshape(-1), sample_width)
    with atomic_path(path) as tmp:
        with wave.open(str(tmp), "wb") as w:
            w.setnchannels(channels)
            w.setsampwidth(sample_width)
            w.setframerate(int(rate))
            w.writeframes(data)
    return path
