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

The format and what is refused are described in ``docs/formats/audio.rst``.
"""

from __future__ import annotations

import logging
import os
import re
import struct
import wave
from pathlib import Path

import numpy as np

from facevis.errors import FileFormatError, InputError
from facevis.files import atomic_path, open_regular_file

__all__ = ["MAX_CHANNELS", "MAX_RATE_HZ", "MIN_RATE_HZ", "read_wav", "write_wav"]

log = logging.getLogger(__name__)

#: The plausible sample rates of a recording, in Hz (read and written); outside, the header is damaged.
MIN_RATE_HZ = 1_000
MAX_RATE_HZ = 1_000_000
#: The most channels a WAV file may have (64: third-order ambisonics and more; a damaged header says 65535).
MAX_CHANNELS = 64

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


def _fmt_chunk(fh) -> tuple[int, int, int, int, int, int] | None:
    """``(format tag, channels, rate, byte rate, block align, bits per sample)`` of a RIFF/WAVE file's fmt chunk.

    None when the file is not RIFF/WAVE or has no complete fmt chunk (the
    :mod:`wave` module then says what is wrong).  The wave module rounds the
    bits per sample up to whole bytes and ignores the block align; facevis
    checks both.
    """
    head = fh.read(12)
    if len(head) < 12 or head[:4] != b"RIFF" or head[8:] != b"WAVE":
        return None
    for _ in range(1000):                           # chunks before fmt: LIST, JUNK, bext, ... never this many
        chunk = fh.read(8)
        if len(chunk) < 8:
            return None
        name, size = struct.unpack("<4sI", chunk)
        if name == b"fmt ":
            body = fh.read(16)
            return struct.unpack("<HHIIHH", body) if size >= 16 and len(body) == 16 else None
        fh.seek(size + (size & 1), os.SEEK_CUR)
    return None


def _check_wav_header(path: Path, channels: int, width: int, rate: int, n: int, fmt=None) -> None:
    if not 1 <= channels <= MAX_CHANNELS:
        raise FileFormatError(path, f"damaged WAV header: {channels} channels; expected 1..{MAX_CHANNELS}")
    bits = fmt[5] if fmt is not None else 8 * width
    if bits not in (8, 16, 24, 32) or width not in (1, 2, 3, 4):
        raise FileFormatError(path, f"damaged WAV header: {bits} bits per sample; expected 8, 16, 24 or 32")
    if fmt is not None and fmt[4] != channels * width:
        raise FileFormatError(path, f"damaged WAV header: block align {fmt[4]} bytes, but {channels} channel(s) of "
                                    f"{bits}-bit samples make frames of {channels * width} bytes")
    if not MIN_RATE_HZ <= rate <= MAX_RATE_HZ:
        raise FileFormatError(path, f"damaged WAV header: sample rate {rate} Hz; a recording is sampled at "
                                    f"{MIN_RATE_HZ} Hz to {MAX_RATE_HZ} Hz")
    if n < 1:
        raise FileFormatError(path, "the WAV file holds no samples (an empty data chunk)")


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
        When the file is missing or not a regular file, not a WAV file,
        damaged or truncated, holds no samples, has a sample rate outside
        1 kHz..1 MHz or more than 64 channels, or is compressed / floating
        point (convert it to integer PCM first, e.g.
        ``ffmpeg -i in.wav -c:a pcm_s16le out.wav``).

    Examples
    --------
    >>> samples, rate = read_wav("sample_data/digital_speaker/audio.wav")   # doctest: +SKIP
    >>> rate, samples.dtype                                                 # doctest: +SKIP
    (10000, dtype('float64'))
    """
    path = Path(path)
    with open_regular_file(path, "a WAV file") as fh:
        try:
            fmt = _fmt_chunk(fh)
            fh.seek(0)
            with wave.open(fh, "rb") as w:
                channels, width, rate, n = w.getnchannels(), w.getsampwidth(), w.getframerate(), w.getnframes()
                _check_wav_header(path, channels, width, rate, n, fmt)
                raw = w.readframes(n)
        except wave.Error as exc:
            message = " ".join(str(exc).split())
            match = re.search(r"unknown format: (\d+)", message)
            if match:
                code = int(match.group(1))
                name = _FORMAT_NAMES.get(code, f"format tag {code}")
                raise FileFormatError(path, f"{name} WAV is not supported; expected uncompressed integer PCM "
                                            "(convert with: ffmpeg -i IN -c:a pcm_s16le OUT.wav)") from None
            if "RIFF" in message or "WAVE" in message:
                raise FileFormatError(path, "not a WAV file (no RIFF/WAVE header)") from None
            raise FileFormatError(path, f"damaged WAV file ({message})") from None
        except (EOFError, struct.error):
            raise FileFormatError(path, "truncated WAV file: the header ends early") from None
        except RuntimeError:        # the wave module's chunk reader, on a size past its parent chunk
            raise FileFormatError(path, "damaged WAV file: a chunk's size runs past the end of the RIFF data") \
                from None
        except (ValueError, OverflowError, MemoryError) as exc:
            raise FileFormatError(path, f"damaged WAV file ({type(exc).__name__}: {' '.join(str(exc).split())})") \
                from None
        except OSError as exc:
            raise FileFormatError(path, f"cannot read the file ({exc.strerror or exc})") from None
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
        warning.  The input is not modified.  At least one sample and at
        most 64 channels (:func:`read_wav` refuses the others).
    rate_hz : float
        Samples per second; a whole number from 1000 to 1000000
        (:data:`MIN_RATE_HZ`, :data:`MAX_RATE_HZ`).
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
    elif x.ndim == 2 and 1 <= x.shape[1] <= MAX_CHANNELS:
        channels = x.shape[1]
    else:
        raise InputError(f"{path}: audio samples must have shape (n,) or (n, channels) with 1..{MAX_CHANNELS} "
                         f"channels, got {x.shape}")
    if x.shape[0] == 0:
        raise InputError(f"{path}: no audio samples to write (read_wav refuses a WAV file without samples)")
    if not np.isfinite(x).all():
        raise InputError(f"{path}: audio samples contain NaN or infinite values")
    try:
        rate = float(rate_hz)
    except (TypeError, ValueError):
        raise InputError(f"{path}: rate_hz must be a number, got {rate_hz!r}") from None
    if not (rate > 0 and rate == int(rate) and MIN_RATE_HZ <= rate <= MAX_RATE_HZ):
        raise InputError(f"{path}: rate_hz must be a positive whole number of samples per second, "
                         f"{MIN_RATE_HZ}..{MAX_RATE_HZ}, got {rate_hz!r}")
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
