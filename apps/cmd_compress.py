"""``facevis compress`` and ``facevis decompress``: marker trajectories as minimum-jerk splines through via points."""

from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path

log = logging.getLogger("facevis")

#: What ``facevis compress --out DIR`` writes into DIR.
_OUTPUTS = ("via_points.json", "reconstructed.trc", "sweep.png", "sweep.pdf", "sweep.json", "trajectory.png",
            "trajectory.pdf")


def _positive(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not v > 0:
        raise argparse.ArgumentTypeError(f"{text!r} must be positive")
    return v


def _components(text: str):
    if text == "auto":
        return "auto"
    try:
        k = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: a number of components or 'auto'") from None
    if k < 1:
        raise argparse.ArgumentTypeError(f"{text!r}: at least 1 component")
    return k


def add_compress_options(parser) -> None:
    """The options that choose how trajectories are compressed (shared with ``facevis run --compress``)."""
    mode = parser.add_mutually_exclusive_group()
    mode.add_argument("--joint", dest="joint", action="store_true", default=True,
                      help="one set of via-point times for all markers (default)")
    mode.add_argument("--per-marker", dest="joint", action="store_false",
                      help="via points of their own for every marker")
    parser.add_argument("--criterion", choices=("rms", "max"), default="rms",
                        help="the error the tolerance bounds: RMS or max of the 3D distance (default rms)")
    parser.add_argument("--ends", choices=("natural", "rest"), default="natural",
                        help="end velocities and accelerations free (natural, default) or zero (rest)")
    parser.add_argument("--components", type=_components, default=None, metavar="K|auto",
                        help="joint mode in K principal components (auto: the fewest leaving half the "
                             "tolerance); the via points then carry K scores instead of 3 per marker")
    parser.add_argument("--refine", action="store_true",
                        help="optimize the via-point times and drop the least needed via points (slower)")


def compress_kwargs(args) -> dict:
    return {"criterion": args.criterion, "joint": args.joint, "ends": args.ends, "refine": args.refine,
            "components": args.components}


def register(subparsers) -> None:
    """Add the ``compress`` and ``decompress`` verbs."""
    p = subparsers.add_parser(
        "compress", help="marker trajectories as minimum-jerk splines through a few via points",
        description="Compress marker trajectories to via points: minimum-jerk quintic splines (position, "
                    "velocity and acceleration continuous, the velocities and accelerations at the via points "
                    "solved for the least jerk) through via points inserted where the error is largest until it "
                    "is within the tolerance. Prints the compression ratio (numbers in / numbers kept) and the "
                    "RMS and max error (mm, 3D distance).",
        epilog="With --out DIR: DIR/via_points.json (times, positions, gaps, settings, statistics), "
               "DIR/reconstructed.trc (at the input's rate; gaps of the input stay missing), "
               "DIR/sweep.png/.pdf (ratio against error over a tolerance sweep) and DIR/trajectory.png/.pdf "
               "(the marker with the most motion, its via points and reconstruction).")
    p.add_argument("markers", type=Path, metavar="MARKERS", help="a marker file (.c3d, .trc or .csv)")
    p.add_argument("--tol", type=_positive, default=0.3, metavar="MM", help="error tolerance in mm (default 0.3)")
    add_compress_options(p)
    p.add_argument("--out", type=Path, default=None, metavar="DIR", help="write the files listed below into DIR")
    p.add_argument("--marker", default=None, metavar="NAME",
                   help="the marker of the trajectory figure (default: the one with the quickest motion)")
    p.add_argument("--no-figures", action="store_true", help="with --out, skip the sweep and trajectory figures")
    p.add_argument("--json", action="store_true",
                   help="print one JSON object: ratio, rms_mm, max_mm, n_via, numbers_in, numbers_kept and the "
                        "settings")
    p.add_argument("--progress", action="store_true", default=None, help="show progress bars")
    p.set_defaults(func=run_compress)

    d = subparsers.add_parser(
        "decompress", help="via points back to trajectories (TRC) at any rate",
        description="Evaluate the minimum-jerk splines of a via-point file (facevis compress) at a frame rate "
                    "and write them as a TRC file.")
    d.add_argument("via", type=Path, metavar="VIA", help="a via_points.json of facevis compress")
    d.add_argument("--rate", type=_positive, required=True, metavar="HZ", help="frame rate of the output")
    d.add_argument("--out", type=Path, required=True, metavar="FILE.trc", help="the TRC file to write")
    d.add_argument("--fill-gaps", action="store_true",
                   help="reconstruct through the gaps of the original recording (default: leave them missing)")
    d.set_defaults(func=run_decompress)


def _settings(args, tol) -> dict:
    return {"tol_mm": tol, "criterion": args.criterion, "mode": "joint" if args.joint else "per-marker",
            "ends": args.ends, "components": args.components, "refine": args.refine}


def run_compress(args) -> int:
    from facevis.errors import InputError
    from facevis.markers import read_markers, write_markers
    from facevis.viafigures import write_compression_figures
    from facevis.viapoints import compress_markers, write_via_points

    markers = read_markers(args.markers)
    if args.marker is not None and args.marker not in markers.names:
        raise InputError(f"{args.markers}: no marker {args.marker!r} (markers: {', '.join(markers.names)})")
    if args.out is not None and args.markers.resolve() in {(args.out / n).resolve() for n in _OUTPUTS}:
        raise InputError(f"{args.markers}: --out {args.out} would overwrite the input; choose another folder")
    via = compress_markers(markers, tol=args.tol, show_progress=args.progress, **compress_kwargs(args))
    s = via.stats
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        write_via_points(via, args.out / "via_points.json")
        write_markers(via.reconstruct(), args.out / "reconstructed.trc")
        if not args.no_figures:
            write_compression_figures(markers, via, args.out, show_progress=args.progress, marker=args.marker,
                                   **compress_kwargs(args))
    out = {k: s[k] for k in ("ratio", "rms_mm", "max_mm", "n_via", "numbers_in", "numbers_kept")}
    out.update({k: s[k] for k in ("components", "truncation_rms_mm") if k in s})
    out["settings"] = _settings(args, args.tol)
    out["markers_file"] = str(args.markers)
    if args.json:
        print(json.dumps(out, indent=2))
    else:
        mode = out["settings"]["mode"] + (f", {s['components']} principal components" if "components" in s else "")
        print(f"{args.markers}: {markers.n_markers} markers x {markers.n_frames} frames at {markers.rate_hz:g} Hz")
        print(f"via points: {s['n_via']} ({mode}, {args.criterion} <= {args.tol:g} mm, ends {args.ends})")
        print(f"ratio:      {s['ratio']:.2f}x ({s['numbers_in']} numbers in, {s['numbers_kept']} kept)")
        print(f"error:      RMS {s['rms_mm']:.3f} mm, max {s['max_mm']:.3f} mm (3D distance)")
        if args.out is not None:
            print(f"wrote:      {args.out / 'via_points.json'}, {args.out / 'reconstructed.trc'}")
    return 0


def run_decompress(args) -> int:
    from facevis.markers import write_markers
    from facevis.viapoints import read_via_points

    via = read_via_points(args.via)
    data = via.reconstruct(args.rate, fill_gaps=args.fill_gaps)
    write_markers(data, args.out)
    print(f"wrote {args.out}: {data.n_markers} markers x {data.n_frames} frames at {args.rate:g} Hz "
          f"from {via.n_via} via points")
    return 0
