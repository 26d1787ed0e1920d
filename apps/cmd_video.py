"""``facevis video``: inspect video files (any format FFmpeg reads)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from facevis.videoio import video_info


def register(subparsers) -> None:
    """Add the ``video`` verb and its sub-verb ``info``."""
    parser = subparsers.add_parser(
        "video", help="inspect video files (frame rate, frames, size, codec, audio)",
        description="Inspect video files read through PyAV (FFmpeg): any codec, frame rate and resolution.")
    sub = parser.add_subparsers(dest="video_verb", metavar="SUBVERB", required=True)
    info = sub.add_parser(
        "info", help="print frame rate, frame count, size, duration, codec and audio track",
        description="Print a video's frame rate, exact frame count (counted by demuxing), size, duration, "
                    "codec and audio track. Keys of --json: file, fps, n_frames, width, height, duration_s, "
                    "codec, has_audio, audio_rate_hz, audio_duration_s.")
    info.add_argument("file", type=Path, metavar="FILE", help="video file (.mp4, .mov, .avi, .mkv, ...)")
    info.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    info.set_defaults(func=run_info)


def run_info(args: argparse.Namespace) -> int:
    info = {"file": str(args.file), **video_info(args.file)}
    if args.json:
        print(json.dumps(info, indent=2))
        return 0
    audio = "none"
    if info["has_audio"]:
        audio = f"{info['audio_rate_hz']} Hz, {info['audio_duration_s']:.3f} s"
    rows = [
        ("file", info["file"]),
        ("codec", info["codec"]),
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
