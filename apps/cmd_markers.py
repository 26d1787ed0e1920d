"""``facevis markers``: inspect marker trajectory files (C3D, TRC, facevis CSV)."""

from __future__ import annotations

import argparse
import json

from facevis.io.markers import markers_info, read_markers

from ._common import add_subverbs

#: Gap runs listed per marker in the table before "... and N more".
MAX_RUNS_SHOWN = 6


def register(subparsers) -> None:
    """Add the ``markers`` verb and its sub-verbs to the ``facevis`` parser."""
    sub = add_subverbs(subparsers,
        "markers", help="inspect marker trajectory files (C3D, TRC, CSV)",
        description="Inspect marker trajectory files: C3D (through ezc3d), TRC and the facevis CSV.")
    info = sub.add_parser(
        "info", help="marker names, rate, frames, duration, units and gaps of a marker file",
        description="Print the marker names, frame rate, frame count, duration, units of the file and the "
                    "gaps (runs of missing frames) of every marker.",
        epilog="Frames are numbered from 0; a gap 'A-B' covers frames A to B inclusive. With --json each "
               "gap is [start_frame, length].")
    info.add_argument("file", metavar="FILE", help="a .c3d, .trc or .csv marker file")
    info.add_argument("--json", action="store_true",
                      help="print the summary as JSON (keys: source, markers, n_markers, n_frames, rate_hz, "
                           "duration_s, start_time_s, units, gaps)")
    info.set_defaults(func=_info)


def _info(args: argparse.Namespace) -> int:
    info = markers_info(read_markers(args.file))
    if args.json:
        print(json.dumps(info, indent=2))
    else:
        print(format_info(info))
    return 0


def format_info(info: dict) -> str:
    """The readable table of ``facevis markers info`` for a :func:`facevis.io.markers.markers_info` dict."""
    n_frames = info["n_frames"]
    last = info["start_time_s"] + (n_frames - 1) / info["rate_hz"]
    lines = [
        f"file:      {info['source']}",
        f"markers:   {info['n_markers']}",
        f"rate:      {info['rate_hz']:g} Hz",
        f"frames:    {n_frames}",
        f"duration:  {info['duration_s']:.3f} s (frame 0 at {info['start_time_s']:.3f} s, "
        f"last frame at {last:.3f} s)",
        f"units:     {info['units']} in the file (facevis works in mm)",
        "",
    ]
    width = max(6, *(len(name) for name in info["markers"]))
    lines.append(f"{'marker':<{width}}  {'missing':>7}  {'%':>6}  gaps (frames, from 0)")
    total = 0
    for name in info["markers"]:
        gap = info["gaps"][name]
        total += gap["n_missing"]
        runs = gap["runs"]
        shown = ", ".join(_run_text(start, length) for start, length in runs[:MAX_RUNS_SHOWN]) or "-"
        if len(runs) > MAX_RUNS_SHOWN:
            shown += f", ... and {len(runs) - MAX_RUNS_SHOWN} more"
        pct = 100.0 * gap["n_missing"] / n_frames
        lines.append(f"{name:<{width}}  {gap['n_missing']:>7}  {pct:>5.1f}%  {shown}")
    n_samples = n_frames * info["n_markers"]
    lines.append("")
    lines.append(f"missing:   {total} of {n_samples} marker samples ({100.0 * total / n_samples:.2f} %)")
    return "\n".join(lines)


def _run_text(start: int, length: int) -> str:
    return str(start) if length == 1 else f"{start}-{start + length - 1}"
