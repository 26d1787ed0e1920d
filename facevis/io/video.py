"""Video files through PyAV (FFmpeg): reading on the recording clock, probing, and H.264 + AAC MP4 writing.

Two clocks meet here.  A video's own clock puts frame ``k`` at ``k / fps``
seconds.  The recording (marker) clock is the one every other stage uses; a
session's manifest gives the marker-clock time of the first video frame,
``[video] start_time_s``, so frame ``k`` is at ``start_time_s + k / fps`` on
the marker clock (:class:`VideoSource`).  Constant-frame-rate video is
assumed (the rate is the stream's average rate).

Frame ``n`` of a video written here (:class:`VideoWriter`) is shown at
``n / fps`` seconds of the video's own clock; the audio track starts at 0 on
the same clock.  Audio is resampled to an AAC rate (48 kHz by default) with a
polyphase filter.

Read: any video FFmpeg decodes; written: H.264 (+ AAC) MP4.  Described in
``docs/video_camera.rst`` (there is no page under ``docs/formats`` for video).
"""

from __future__ import annotations

import contextlib
import logging
import math
import os
import struct
from fractions import Fraction
from pathlib import Path

import numpy as np

from facevis.errors import FacevisError, FileFormatError, InputError
from facevis.files import AtomicFile, open_regular_file, require_regular_file
from facevis.io.audio import MAX_RATE_HZ, MIN_RATE_HZ

__all__ = ["MAX_FPS", "MAX_FRAME_SIDE", "MIN_FPS", "VideoSource", "VideoWriter", "probe_video", "read_video_audio",
           "read_video_frames", "video_info"]

log = logging.getLogger(__name__)

#: A forward jump of more than this many frames seeks instead of decoding through.
SEEK_AHEAD_FRAMES = 90

_AAC_RATES = (8000, 11025, 12000, 16000, 22050, 24000, 32000, 44100, 48000)

#: The plausible frame rates of a video, in frames per second: a frame every 10 s (time lapse) to 10000
#: (a high-speed camera).  Outside, the header is damaged (a zero time scale gives 1/512 fps, say).
MIN_FPS = 0.1
MAX_FPS = 10_000.0
#: The largest plausible frame width or height, in pixels.
MAX_FRAME_SIDE = 32768


def _damage_errors() -> tuple:
    """What FFmpeg (through PyAV) can raise on a damaged or foreign file, besides its own errors."""
    import av

    return (av.error.FFmpegError, UnicodeDecodeError, ValueError, IndexError, KeyError, OverflowError,
            ZeroDivisionError, MemoryError)


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split()) or type(exc).__name__


def _open_input(path):
    """``av.open`` of a regular file for reading, its errors as :class:`FileFormatError` naming the file."""
    import av

    require_regular_file(path, "a video file", missing="video file not found")
    try:
        # metadata in a damaged file need not be UTF-8: PyAV raises UnicodeDecodeError unless told to replace
        container = av.open(os.fspath(path), metadata_errors="replace")
    except _damage_errors() as exc:
        raise FileFormatError(path, f"not a readable video ({_one_line(exc)})") from None
    try:
        if set(container.format.name.split(",")) & {"mov", "mp4"}:
            _check_iso_boxes(path)
    except BaseException:
        container.close()
        raise
    return container


def _check_iso_boxes(path) -> None:
    """Refuse an MP4/MOV whose top-level boxes do not tile the file.

    FFmpeg reads past a damaged ``ftyp`` box or a cut ``mdat`` (it finds the
    ``moov`` box anyway, and decodes fewer frames); a file whose top-level
    boxes lack a four-letter type or run past its end is damaged, so it is
    refused here.  A tail of zero bytes shorter than a box header is allowed.
    """
    pos = 0
    with open_regular_file(path, "a video file", missing="video file not found") as fh:
        size = os.fstat(fh.fileno()).st_size
        while pos < size:
            fh.seek(pos)
            head = fh.read(16)
            if len(head) < 8:
                if not head.strip(b"\0"):
                    return
                raise FileFormatError(path, f"damaged MP4: {len(head)} stray bytes after the last box (at byte {pos})")
            box_size, kind = struct.unpack(">I4s", head[:8])
            if not all(32 <= b < 127 for b in kind):
                raise FileFormatError(path, f"damaged MP4: the top-level box at byte {pos} has no four-letter type "
                                            f"({kind!r}); expected ftyp, moov, mdat, free, ...")
            if box_size == 1 and len(head) == 16:
                box_size = struct.unpack(">Q", head[8:])[0]
            elif box_size == 0:                     # the last box, to the end of the file
                box_size = size - pos
            if box_size < 8:
                raise FileFormatError(path, f"damaged MP4: the {kind.decode('ascii')!r} box at byte {pos} declares "
                                            f"{box_size} bytes, less than its own header")
            if pos + box_size > size:
                raise FileFormatError(path, f"truncated MP4: the {kind.decode('ascii')!r} box at byte {pos} declares "
                                            f"{box_size} bytes, the file ends {size - pos} bytes after its start")
            pos += box_size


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
    preset : str
        x264 speed preset (``"medium"``; ``"veryfast"`` for large frames).
    threaded : bool
        Encode in a worker thread (a queue of at most 4 frames), so that the
        caller renders the next frame while this one is encoded.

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
                 preset: str = "medium", threaded: bool = False):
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
        self._queue = None
        self._worker = None
        self._worker_error = None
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

        if threaded:  # encode in a worker thread, so rendering the next frame overlaps the encoding
            import queue
            import threading

            self._queue = queue.Queue(maxsize=4)  # a few frames at most: memory stays flat
            self._worker = threading.Thread(target=self._encode_loop, name="facevis-video-encoder", daemon=True)
            self._worker.start()

    def _encode(self, frame: np.ndarray, pts: int) -> None:
        import av

        vf = av.VideoFrame.from_ndarray(frame, format="rgb24")
        vf.pts = pts
        for packet in self._video.encode(vf):
            self._container.mux(packet)

    def _encode_loop(self):
        while True:
            item = self._queue.get()
            if item is None:
                return
            if self._worker_error is None:
                try:
                    self._encode(*item)
                except BaseException as exc:  # noqa: BLE001 - handed to the writing thread
                    self._worker_error = exc

    def write(self, frame: np.ndarray) -> None:
        """Append one frame, ``(height, width, 3)`` uint8 RGB."""
        frame = np.asarray(frame)
        if frame.shape != (self.size[1], self.size[0], 3) or frame.dtype != np.uint8:
            raise InputError(f"{self.path}: frame must be ({self.size[1]}, {self.size[0]}, 3) uint8, "
                             f"got {frame.shape} {frame.dtype}")
        if self._worker is not None:
            if self._worker_error is not None:
                raise self._worker_error
            self._queue.put((np.array(frame, copy=True, order="C"), self.n_frames))
        else:
            self._encode(np.ascontiguousarray(frame), self.n_frames)
        self.n_frames += 1

    def _stop_worker(self):
        if self._worker is not None and self._worker.is_alive():
            self._queue.put(None)
            self._worker.join()
        if self._worker_error is not None:
            raise self._worker_error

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
            self._stop_worker()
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
        try:
            self._stop_worker()
        except BaseException:  # noqa: BLE001 - aborting anyway
            pass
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


def video_info(path: str | os.PathLike) -> dict:
    """Facts about a video file.

    Parameters
    ----------
    path : path-like
        Any file FFmpeg reads with at least one video stream.

    Returns
    -------
    dict
        ``fps`` (float, the stream's average rate), ``n_frames`` (counted by
        demuxing, exact, not taken from the header), ``width``, ``height``
        (pixels), ``duration_s`` (``n_frames / fps``), ``codec`` (FFmpeg's
        decoder name), ``has_audio``, ``audio_rate_hz`` (None without audio),
        ``audio_duration_s`` (decoded samples over the rate; None without
        audio).

    Raises
    ------
    FileFormatError
        When the file is missing or not a regular file, not a video FFmpeg
        reads (a damaged header, undecodable packets; metadata that is not
        UTF-8 is read with replacement characters, not refused), an MP4/MOV
        whose top-level boxes do not tile the file (a damaged ``ftyp``, a cut
        ``mdat``: FFmpeg would read on), a stream FFmpeg has no decoder for,
        no video stream, no frames, no frame rate or an implausible one
        (outside :data:`MIN_FPS`..:data:`MAX_FPS`), a frame size outside
        1..:data:`MAX_FRAME_SIDE` pixels, or an audio track whose rate is
        outside 1 kHz..1 MHz.

    Examples
    --------
    >>> from pathlib import Path
    >>> import facevis
    >>> video = Path(facevis.__file__).resolve().parents[1] / "sample_data/digital_speaker/recording/video.mp4"
    >>> info = video_info(video)
    >>> info["n_frames"], info["fps"], (info["width"], info["height"]), info["has_audio"]
    (156, 30.0, (640, 480), True)
    """
    with _open_input(path) as c:
        try:
            if not c.streams.video:
                raise FileFormatError(path, "has no video stream")
            vs = c.streams.video[0]
            cc = _codec_context(vs, path)
            fps = _stream_fps(vs, path)
            width, height = cc.width, cc.height
            if not (1 <= width <= MAX_FRAME_SIDE and 1 <= height <= MAX_FRAME_SIDE):
                raise FileFormatError(path, f"the video stream's frames are {width} x {height} pixels; expected 1 to "
                                            f"{MAX_FRAME_SIDE} pixels a side (a damaged header?)")
            a = c.streams.audio[0] if c.streams.audio else None
            audio_rate = _audio_rate(a, path) if a is not None else None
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
            codec = cc.name
        except FacevisError:
            raise
        except _damage_errors() as exc:
            raise FileFormatError(path, f"not a readable video ({_one_line(exc)})") from None
    if n == 0:
        raise FileFormatError(path, "the video stream holds no frames")
    return {
        "fps": fps, "n_frames": n, "width": width, "height": height, "duration_s": n / fps, "codec": codec,
        "has_audio": a is not None, "audio_rate_hz": audio_rate,
        "audio_duration_s": audio_samples / audio_rate if a is not None else None,
    }


#: The same function under its first name.
probe_video = video_info


def _stream_fps(vs, path) -> float:
    rate = vs.average_rate or vs.guessed_rate
    try:
        fps = float(rate) if rate else 0.0
    except (ZeroDivisionError, OverflowError):
        fps = math.nan
    if not (math.isfinite(fps) and fps > 0):
        raise FileFormatError(path, f"the video stream has no frame rate ({rate}); expected a positive rate")
    if not MIN_FPS <= fps <= MAX_FPS:
        raise FileFormatError(path, f"the video stream's frame rate {fps:g} fps is not plausible; expected "
                                    f"{MIN_FPS:g} to {MAX_FPS:g} fps (a damaged header?)")
    return fps


def _codec_context(stream, path):
    """The stream's codec context; PyAV gives None when FFmpeg has no decoder for its (damaged?) codec tag."""
    cc = stream.codec_context
    if cc is None:
        raise FileFormatError(path, f"the {stream.type} stream's codec cannot be decoded (FFmpeg has no decoder "
                                    f"for it: a damaged header?)")
    return cc


def _audio_rate(a, path) -> int:
    rate = int(_codec_context(a, path).sample_rate or 0)
    if not MIN_RATE_HZ <= rate <= MAX_RATE_HZ:
        raise FileFormatError(path, f"the audio track's sample rate {rate} Hz is not plausible; expected "
                                    f"{MIN_RATE_HZ} Hz to {MAX_RATE_HZ} Hz")
    return rate


def read_video_frames(path: str | os.PathLike, indices=None, *, prefetch: int = 0):
    """Yield ``(index, rgb ndarray)`` for the frames of a video (all, or those in ``indices``).

    With ``prefetch > 0`` a worker thread decodes up to that many frames
    ahead (FFmpeg releases the GIL while it decodes), so decoding overlaps
    what the caller does with each frame; memory stays bounded by the depth.

    Raises
    ------
    FileFormatError
        At once when the path is not an existing regular file; while
        iterating when the video cannot be opened or decoded.
    """
    require_regular_file(path, "a video file", missing="video file not found")
    frames = _decode_frames(path, indices)
    if prefetch <= 0:
        return frames
    return _prefetched(frames, prefetch)


def _decode_frames(path, indices):
    wanted = None if indices is None else set(int(i) for i in indices)
    with _open_input(path) as c:
        try:
            for k, frame in enumerate(c.decode(video=0)):
                if wanted is None or k in wanted:
                    yield k, frame.to_ndarray(format="rgb24")
                if wanted is not None and k >= max(wanted):
                    break
        except _damage_errors() as exc:
            raise FileFormatError(path, f"not a readable video ({_one_line(exc)})") from None


def _prefetched(iterator, depth: int):
    """Run ``iterator`` in a worker thread, at most ``depth`` items ahead; its exceptions reach the consumer."""
    import queue
    import threading

    q: queue.Queue = queue.Queue(maxsize=depth)
    stop = threading.Event()
    done = object()

    def put(item) -> bool:
        while not stop.is_set():
            try:
                q.put(item, timeout=0.1)
                return True
            except queue.Full:
                continue
        return False

    def work():
        try:
            for item in iterator:
                if not put((item, None)):
                    return
            put((done, None))
        except BaseException as exc:  # noqa: BLE001 - handed to the consumer
            put((done, exc))
        finally:
            iterator.close()

    worker = threading.Thread(target=work, name="facevis-video-decoder", daemon=True)
    worker.start()
    try:
        while True:
            item, exc = q.get()
            if item is done:
                if exc is not None:
                    raise exc
                return
            yield item
    finally:
        stop.set()
        worker.join()


def read_video_audio(path: str | os.PathLike) -> tuple[np.ndarray, int]:
    """The first audio track of a video, decoded and mixed down to mono.

    Parameters
    ----------
    path : path-like
        A video (or audio) file FFmpeg reads.

    Returns
    -------
    samples : ndarray of float64, shape (n,)
        Mono samples in [-1, 1] (channels mixed by FFmpeg's resampler), the
        first one at the video's time 0.
    rate : int
        Sample rate in Hz (the track's own; not resampled).

    Raises
    ------
    FileFormatError
        When the file is missing or not a regular file, not readable, has no
        audio track, or one whose rate is outside 1 kHz..1 MHz.
    """
    import av

    chunks = []
    with _open_input(path) as c:
        try:
            if not c.streams.audio:
                raise FileFormatError(path, "has no audio track")
            a = c.streams.audio[0]
            rate = _audio_rate(a, path)
            resampler = av.AudioResampler(format="flt", layout="mono", rate=rate)
            for frame in c.decode(a):
                for out in resampler.resample(frame):
                    chunks.append(out.to_ndarray().reshape(-1))
            for out in resampler.resample(None):
                chunks.append(out.to_ndarray().reshape(-1))
        except FacevisError:
            raise
        except _damage_errors() as exc:
            raise FileFormatError(path, f"not a readable video ({_one_line(exc)})") from None
    samples = np.concatenate(chunks).astype(np.float64) if chunks else np.zeros(0)
    return samples, rate


class VideoSource:
    """A video opened for reading, its frames mapped to the recording (marker) clock.

    Frame ``k`` is at marker-clock time ``start_time_s + k / fps``.  Frames
    are decoded in order and one at a time (:meth:`frames` is an iterator), so
    memory does not grow with the number of frames; the decoder seeks only
    when asked for an earlier frame or one more than
    :data:`SEEK_AHEAD_FRAMES` ahead.

    Parameters
    ----------
    path : path-like
        Any video FFmpeg reads (any codec, frame rate and resolution);
        constant frame rate is assumed.
    start_time_s : float, optional
        Marker-clock time of frame 0 in seconds (a session's
        ``video_start_s``; default 0).

    Attributes
    ----------
    path : Path
    fps : float
    n_frames : int
    width, height : int
    duration_s : float
        ``n_frames / fps``.
    start_time_s : float

    Raises
    ------
    FileFormatError
        When the file is missing or not a readable video.

    Examples
    --------
    >>> from pathlib import Path
    >>> import facevis
    >>> video = Path(facevis.__file__).resolve().parents[1] / "sample_data/digital_speaker/recording/video.mp4"
    >>> with VideoSource(video, start_time_s=-0.1) as src:
    ...     k, rgb = src.frame_at(1.0)
    >>> k, rgb.shape
    (33, (480, 640, 3))
    """

    def __init__(self, path: str | os.PathLike, *, start_time_s: float = 0.0):
        try:
            start = float(start_time_s)
        except (TypeError, ValueError):
            raise InputError(f"{path}: start_time_s must be a number, got {start_time_s!r}") from None
        if not math.isfinite(start):
            raise InputError(f"{path}: start_time_s must be finite, got {start_time_s!r}")
        self.path = Path(path)
        info = video_info(self.path)
        self.fps = float(info["fps"])
        self.n_frames = int(info["n_frames"])
        self.width = int(info["width"])
        self.height = int(info["height"])
        self.codec = info["codec"]
        self.duration_s = self.n_frames / self.fps
        self.start_time_s = start
        self._container = None
        self._decoder = None
        self._next = 0  # index of the frame the decoder yields next
        self._first_pts = None

    @classmethod
    def from_session(cls, session) -> VideoSource:
        """The video of a :class:`~facevis.io.session.Session`, on its marker clock."""
        if session.video is None:
            raise FileFormatError(session.manifest, "the session has no [video] file")
        return cls(session.video, start_time_s=session.video_start_s)

    @property
    def end_time_s(self) -> float:
        """Marker-clock time at the end of the last frame's period."""
        return self.start_time_s + self.duration_s

    def __repr__(self) -> str:
        return (f"VideoSource({str(self.path)!r}, {self.width}x{self.height}, fps={self.fps:g}, "
                f"n_frames={self.n_frames}, start_time_s={self.start_time_s:g})")

    def time_of(self, k):
        """Marker-clock time of frame ``k`` (int or array): ``start_time_s + k / fps``."""
        t = self.start_time_s + np.asarray(k, dtype=np.float64) / self.fps
        return float(t) if t.ndim == 0 else t

    def frame_index(self, t):
        """The nearest frame to marker-clock time ``t`` (float or array).

        Raises
        ------
        FileFormatError
            When a time is not within the video (half a frame before frame 0
            up to half a frame after the last frame), naming the file, the
            time and the span the video covers.
        """
        ts = np.asarray(t, dtype=np.float64)
        if not np.all(np.isfinite(ts)):
            raise InputError(f"{self.path}: times must be finite")
        k = np.floor((ts - self.start_time_s) * self.fps + 0.5 + 1e-9).astype(np.int64)
        bad = (k < 0) | (k >= self.n_frames)
        if np.any(bad):
            tb = float(np.atleast_1d(ts)[np.flatnonzero(np.atleast_1d(bad))[0]])
            first, last = self.time_of(0), self.time_of(self.n_frames - 1)
            hint = " (the video is shorter than the recording?)" if tb > last else \
                " (the video starts after the recording?)"
            raise FileFormatError(self.path, f"time {tb:.4f} s is outside the video, whose {self.n_frames} frames "
                                             f"cover {first:.4f} .. {last:.4f} s on the marker clock{hint}")
        return int(k) if k.ndim == 0 else k

    def frame_at(self, t: float) -> tuple[int, np.ndarray]:
        """``(k, rgb)``: the index and ``(height, width, 3)`` uint8 RGB of the frame nearest to time ``t``."""
        k = self.frame_index(float(t))
        return k, self._read(k)

    def frame(self, k: int) -> np.ndarray:
        """The ``(height, width, 3)`` uint8 RGB of frame ``k``."""
        k = int(k)
        if not 0 <= k < self.n_frames:
            raise FileFormatError(self.path, f"frame {k} is outside the video (frames 0 .. {self.n_frames - 1})")
        return self._read(k)

    def frames(self, times=None):
        """Iterate ``(k, rgb)`` over the frames nearest to ``times`` (all frames if None), decoding as it goes.

        Every time is checked before any frame is decoded, so a time outside
        the video fails at once.  Repeated frames are decoded once.
        """
        ks = np.arange(self.n_frames) if times is None else np.atleast_1d(self.frame_index(times))
        return self._iter(ks)

    def _iter(self, ks):
        last_k, last = None, None
        for k in ks:
            k = int(k)
            if k != last_k:
                last_k, last = k, self._read(k)
            yield k, last

    # -- decoding -----------------------------------------------------------------------------

    def _open(self):
        self._container = _open_input(self.path)
        try:
            self._stream = self._container.streams.video[0]
            self._stream.thread_type = "AUTO"
            self._decoder = self._container.decode(self._stream)
        except _damage_errors() as exc:
            self.close()
            raise FileFormatError(self.path, f"not a readable video ({_one_line(exc)})") from None
        self._next = 0

    def _index_of(self, frame) -> int:
        if frame.pts is None or self._first_pts is None:
            return self._next
        return int(round(float((frame.pts - self._first_pts) * self._stream.time_base) * self.fps))

    def _seek(self, k: int):
        self.close()
        self._open()
        if k == 0 or self._first_pts is None:
            return
        target = self._first_pts + int(k / self.fps / float(self._stream.time_base))
        self._container.seek(target, stream=self._stream, backward=True, any_frame=False)
        self._decoder = self._container.decode(self._stream)
        self._next = None  # known after the next decoded frame

    def _read(self, k: int) -> np.ndarray:
        try:
            if self._container is None:
                self._open()
            elif self._next is not None and (k < self._next or k > self._next + SEEK_AHEAD_FRAMES):
                self._seek(k)
            while True:
                try:
                    frame = next(self._decoder)
                except StopIteration:
                    raise FileFormatError(self.path, f"frame {k} could not be decoded (the stream ended early)") \
                        from None
                if self._first_pts is None:
                    self._first_pts = frame.pts
                index = self._index_of(frame) if self._next is None else self._next
                self._next = index + 1
                if index > k:  # a seek landed past the frame: start again from the beginning
                    log.debug("%s: seek to frame %d landed on %d; decoding from the start", self.path, k, index)
                    self.close()
                    self._open()
                    continue
                if index == k:
                    return frame.to_ndarray(format="rgb24")
        except FacevisError:
            raise
        except _damage_errors() as exc:
            raise FileFormatError(self.path, f"frame {k} could not be decoded ({_one_line(exc)})") from None

    def close(self) -> None:
        """Close the decoder (it reopens when a frame is asked for)."""
        if self._container is not None:
            with contextlib.suppress(Exception):
                self._container.close()
        self._container = None
        self._decoder = None

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb):
        self.close()
        return False
