"""``facevis video``: inspect video files (any format FFmpeg reads)."""

from __future__ import annotations

import argparse
import json
import math
import numbers
from pathlib import Path

from facevis.errors import FacevisError, FileFormatError

from ._common import add_progress, add_subverbs


def register(subparsers) -> None:
    """Add the ``video`` verb and its sub-verbs ``info`` and ``landmarks``."""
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
    lm = sub.add_parser(
        "landmarks", help="2-D face landmarks of every frame (a points-2D CSV for 'facevis camera calibrate')",
        description="Find the face's 468 landmarks (MediaPipe's face mesh, run by LiteRT) in every frame: the "
                    "detector places the face in the first frame, then each frame's landmarks place the next's. "
                    "Writes FILE.csv in the points-2D format (frame,marker,u,v,confidence; the landmarks named "
                    "lm000 to lm467, MediaPipe's mesh indices); a frame without a face has a comment line with "
                    "the reason. Prints how many frames have landmarks.",
        epilog="Needs the marks extra: pip install \"facevis[marks]\". docs: video_landmarks.")
    lm.add_argument("file", type=Path, metavar="VIDEO", help="video file (.mp4, .mov, .avi, .mkv, .mpg, ...)")
    lm.add_argument("--out", type=Path, required=True, metavar="FILE.csv", help="the landmarks CSV to write")
    lm.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    add_progress(lm)
    lm.set_defaults(func=run_landmarks)


def run_landmarks(args: argparse.Namespace) -> int:
    """``facevis video landmarks``."""
    import logging
    import time

    from facevis.files import check_not_input, check_output_file
    from facevis.landmarks.model import FaceLandmarker
    from facevis.landmarks.video import video_landmarks, write_landmarks_csv

    t0 = time.perf_counter()
    if checked_video_info(args.file)["n_frames"] == 0:
        raise FileFormatError(args.file, "the video has no frames")
    check_output_file(args.out, "--out")
    check_not_input(args.out, [args.file])
    landmarker = FaceLandmarker()
    result = video_landmarks(args.file, landmarker=landmarker, show_progress=args.progress)
    if not result.found.any():
        first = result.reasons.get(0, "no face found")
        raise FileFormatError(args.file, f"no frame of the {result.n_frames} has a face ({first}); nothing written")
    write_landmarks_csv(result, args.out, source=args.file.name)
    dt = time.perf_counter() - t0
    summary = {"file": str(args.file), "out": str(args.out), "n_frames": result.n_frames,
               "n_with_landmarks": int(result.found.sum()), "n_detected": int(result.detected.sum()),
               "without": {str(k): v for k, v in sorted(result.reasons.items())}, "seconds": round(dt, 2)}
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        print(f"{summary['n_with_landmarks']} of {result.n_frames} frames have landmarks "
              f"(the detector ran on {summary['n_detected']}); "
              f"{len(result.reasons)} without" + (": " + "; ".join(f"frame {k}: {v}" for k, v in
                                                  list(sorted(result.reasons.items()))[:5]) if result.reasons else ""))
    logging.getLogger("facevis").info("wrote %s (%.1f s, %.0f frames/s)", args.out, dt, result.n_frames / max(dt, 1e-9))
    return 0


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
