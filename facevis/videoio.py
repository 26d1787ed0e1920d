"""Video files through PyAV (FFmpeg): H.264 + AAC MP4 writing, streamed, and probing.

Frame ``n`` of a video written here is shown at ``n / fps`` seconds of the
video's own clock; the audio track starts at 0 on the same clock.  Audio is
resampled to an AAC rate (48 kHz by default) with a polyphase filter.
"""

from __future__ import annotations

import contextlib
import os
from fractions import Fraction
from pathlib import Path

import numpy as np

from ._atomic import AtomicFile
from .errors import FileFormatError, InputError

__all__ = ["VideoWriter", "probe_video", "read_video_frames"]

_AAC_RATES = (8000, 11025, 12000, 16000, 22050, 24000, 32000, 44100, 48000)


def _resample(samples: np.ndarray, rate_in: int, rate_out: int) -> np.ndarray:
    from scipy.signal import resample_poly

    if rate_in == rate_out:
        return samples
    g = np.gcd(int(rate_in), int(rate_out))
    return resample_poly(samples, rate_out // g, rate_in // g)


class VideoWriter:
    """Write RGB frames (and optionally one mono audio track) to an MP4, streamed and atomic.

    Parameters
    ----------
    path : path-like
        The ``.mp4`` to write; it appears only when :meth:`close` succeeds.
    fps : float or Fraction
        Frame rate.
    size : (width, height)
        Frame size in pixels (even numbers, for yuv420p).
    audio : ndarray, optional
        Mono samples in [-1, 1], starting at video time 0.
    audio_rate : int, optional
        Sample rate of ``audio``; resampled to ``aac_rate``.
    crf : int
        x264 constant rate factor (quality; lower is better).

    Examples
    --------
    >>> import numpy as np, tempfile, os
    >>> out = os.path.join(tempfile.mkdtemp(), "gray.mp4")
    >>> with VideoWriter(out, fps=30, size=(64, 48)) as w:
    ...     for k in range(10):
    ...         w.write(np.full((48, 64, 3), 25 * k, np.uint8))
    >>> probe_video(out)["n_frames"]
    10
    """

    def __init__(self, path, *, fps, size, audio=None, audio_rate=None, crf: int = 18, aac_rate: int = 48000,
                 preset: str = "medium"):
        import av

        width, height = (int(v) for v in size)
        if width % 2 or height % 2 or width <= 0 or height <= 0:
            raise InputError(f"{path}: video size must be positive and even, got {width} x {height}")
        if audio is not None and audio_rate is None:
            raise InputError(f"{path}: audio given without its sample rate")
        if aac_rate not in _AAC_RATES:
            raise InputError(f"{path}: AAC rate {aac_rate} Hz is not one of {_AAC_RATES}")
        self.path = Path(path)
        self.size = (width, height)
        self._file = AtomicFile(self.path)
        self._closed = False
        self.n_frames = 0
        try:
            self._container = av.open(str(self._file.tmp), mode="w", format="mp4")
            rate = Fraction(fps).limit_denominator(1001)
            self._video = self._container.add_stream("libx264", rate=rate)
            self._video.width, self._video.height = width, height
            self._video.pix_fmt = "yuv420p"
            self._video.options = {"crf": str(crf), "preset": preset}
            self._audio = None
            if audio is not None:
                self._audio_samples = _resample(np.asarray(audio, dtype=np.float64), int(audio_rate), aac_rate)
                self._audio = self._container.add_stream("aac", rate=aac_rate, layout="mono")
                self._aac_rate = aac_rate
        except BaseException:
            self._abort()
            raise

    def write(self, frame: np.ndarray) -> None:
        """Append one frame, ``(height, width, 3)`` uint8 RGB."""
        import av

        frame = np.asarray(frame)
        if frame.shape != (self.size[1], self.size[0], 3) or frame.dtype != np.uint8:
            raise InputError(f"{self.path}: frame must be ({self.size[1]}, {self.size[0]}, 3) uint8, "
                             f"got {frame.shape} {frame.dtype}")
        vf = av.VideoFrame.from_ndarray(np.ascontiguousarray(frame), format="rgb24")
        vf.pts = self.n_frames
        for packet in self._video.encode(vf):
            self._container.mux(packet)
        self.n_frames += 1

    def _write_audio(self):
        import av

        x = np.clip(self._audio_samples, -1.0, 1.0).astype(np.float32)
        n = self._audio.codec_context.frame_size or 1024
        for i0 in range(0, x.size, n):
            chunk = x[i0:i0 + n]
            af = av.AudioFrame.from_ndarray(chunk[None, :], format="flt", layout="mono")
            af.sample_rate = self._aac_rate
            af.pts = i0
            af.time_base = Fraction(1, self._aac_rate)
            for packet in self._audio.encode(af):
                self._container.mux(packet)
        for packet in self._audio.encode(None):
            self._container.mux(packet)

    def close(self) -> None:
        """Flush the encoders and move the finished file into place."""
        if self._closed:
            return
        try:
            for packet in self._video.encode(None):
                self._container.mux(packet)
            if self._audio is not None:
                self._write_audio()
            self._container.close()
        except BaseException:
            self._abort()
            raise
        self._closed = True
        self._file.commit()

    def _abort(self):
        self._closed = True
        container = getattr(self, "_container", None)
        if container is not None:
            with contextlib.suppress(Exception):
                container.close()
        self._file.discard()

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb):
        if exc_type is None:
            self.close()
        else:
            self._abort()
        return False


def probe_video(path: str | os.PathLike) -> dict:
    """Facts about a video file.

    Keys: ``fps``, ``n_frames``, ``width``, ``height``, ``duration_s``,
    ``codec``, ``has_audio``, ``audio_rate_hz``, ``audio_duration_s``.

    ``n_frames`` is counted by demuxing (exact), not taken from the header.
    """
    import av

    try:
        with av.open(os.fspath(path)) as c:
            if not c.streams.video:
                raise FileFormatError(path, "has no video stream")
            vs = c.streams.video[0]
            fps = float(vs.average_rate) if vs.average_rate else float(vs.guessed_rate)
            a = c.streams.audio[0] if c.streams.audio else None
            n = 0
            audio_samples = 0
            streams = [vs] + ([a] if a is not None else [])
            for packet in c.demux(*streams):
                if packet.size == 0:
                    continue
                if packet.stream.type == "video":
                    n += 1
                elif a is not None:
                    audio_samples += sum(fr.samples for fr in packet.decode())
            info = {
                "fps": fps, "n_frames": n, "width": vs.codec_context.width, "height": vs.codec_context.height,
                "duration_s": n / fps if fps else 0.0, "codec": vs.codec_context.name,
                "has_audio": a is not None, "audio_rate_hz": int(a.rate) if a is not None else None,
                "audio_duration_s": audio_samples / a.rate if a is not None else None,
            }
    except av.error.FFmpegError as exc:
        raise FileFormatError(path, f"not a readable video ({exc})") from None
    return info


def read_video_frames(path: str | os.PathLike, indices=None):
    """Yield ``(index, rgb ndarray)`` for the frames of a video (all, or those in ``indices``)."""
    import av

    wanted = None if indices is None else set(int(i) for i in indices)
    try:
        with av.open(os.fspath(path)) as c:
            for k, frame in enumerate(c.decode(video=0)):
                if wanted is None or k in wanted:
                    yield k, frame.to_ndarray(format="rgb24")
                if wanted is not None and k >= max(wanted):
                    break
    except av.error.FFmpegError as exc:
        raise FileFormatError(path, f"not a readable video ({exc})") from None
