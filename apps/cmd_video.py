"""``facevis video``: inspect video files (any format FFmpeg reads)."""

from __future__ import annotations

import argparse
import json
import math
import numbers
from pathlib import Path

from facevis.errors import FacevisError, FileFormatError

from ._common import add_subverbs


def register(subparsers) -> None:
    """Add the ``video`` verb and its sub-verb ``info``."""
    sub = add_subverbs(subparsers,
        "video", help="inspect video files (frame rate, frames, size, codec, audio)",
        description="Inspect video files read through PyAV (FFmpeg): any codec, frame rate and resolution.")
    info = sub.add_parser(
        "info", help="print frame rate, frame count, size, duration, codec and audio track",
        description="Print a video's frame rate, exact frame count (counted by demuxing), size, duration, "
                    "codec and audio track. Keys of --json: file, fps, n_frames, width, height, duration_s, "
                    "codec, has_audio, audio_rate_hz, audio_duration_s. A missing or damaged file exits with "
                    "status 2 and one line.")
    info.add_argument("file", type=Path, metavar="FILE", help="video file (.mp4, .mov, .avi, .mkv, ...)")
    info.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    info.set_defaults(func=run_info)


def _positive(v, integral: bool) -> bool:
    if isinstance(v, bool) or not isinstance(v, numbers.Integral if integral else numbers.Real):
        return False
    return math.isfinite(v) and v > 0


def checked_video_info(path: Path) -> dict:
    """:func:`facevis.io.video.video_info`, with any failure of the reader on a damaged file as one FileFormatError.

    The reader is FFmpeg's (through PyAV): whatever it raises on a damaged
    file (a decoding error, undecodable metadata, ...) is the file's fault,
    and so is a result without a positive frame rate or image size. The
    original exception stays chained for ``--debug``.
    """
    from facevis.io.video import video_info

    path = Path(path)
    try:
        info = video_info(path)
    except FacevisError:
        raise
    except (KeyboardInterrupt, MemoryError):
        raise
    except Exception as exc:  # a damaged file may make FFmpeg or PyAV fail in any way
        raise FileFormatError(path, f"not a readable video ({type(exc).__name__}: {str(exc)[:120]})") from exc
    if not isinstance(info, dict):
        raise FileFormatError(path, "not a readable video (no stream information)")
    for key, integral in (("fps", False), ("width", True), ("height", True)):
        if not _positive(info.get(key), integral):
            raise FileFormatError(path, f"damaged video: its {key} is {info.get(key)!r}, expected a positive "
                                        f"{'whole ' if integral else ''}number")
    n = info.get("n_frames")
    if isinstance(n, bool) or not isinstance(n, numbers.Integral) or n < 0:
        raise FileFormatError(path, f"damaged video: its frame count is {n!r}, expected a whole number")
    for key in ("duration_s", "audio_rate_hz", "audio_duration_s"):
        v = info.get(key)
        if v is not None and not (_positive(v, False) or v == 0):
            raise FileFormatError(path, f"damaged video: its {key} is {v!r}, expected a finite number")
    return info


def run_info(args: argparse.Namespace) -> int:
    info = {"file": str(args.file), **checked_video_info(args.file)}
    if args.json:
        print(json.dumps(info, indent=2, allow_nan=False))
        return 0
    audio = "none"
    if info["has_audio"]:
        rate, duration = info["audio_rate_hz"], info["audio_duration_s"]
        audio = f"{rate} Hz, {duration:.3f} s" if rate is not None and duration is not None else "present"
    rows = [
        ("file", info["file"]),
        ("codec", str(info["codec"])),
        ("size", f"{info['width']} x {info['height']} px"),
        ("frame rate", f"{info['fps']:g} fps"),
        ("frames", f"{info['n_frames']}"),
        ("duration", f"{info['duration_s']:.3f} s"),
        ("audio", audio),
    ]
    width = max(len(k) for k, _ in rows)
    for key, value in rows:
        print(f"{key:<{width}}  {value}")
    return 0
