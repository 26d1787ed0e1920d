"""``facevis compress`` and ``facevis decompress``: marker trajectories as minimum-jerk splines through via points."""

from __future__ import annotations

import json
import logging
from pathlib import Path

from facevis.errors import InputError
from facevis.files import check_output_file

from ._common import number

log = logging.getLogger("facevis")

#: What ``facevis compress --out DIR`` writes into DIR.
_OUTPUTS = ("via_points.json", "reconstructed.trc", "sweep.png", "sweep.pdf", "sweep.json", "trajectory.png",
            "trajectory.pdf")
#: The largest tolerance (mm) accepted: beyond it a face has no motion left to keep.
MAX_TOL_MM = 1.0e4
#: The most principal components ``--components`` accepts (3 per marker is checked once the markers are read).
MAX_COMPONENTS = 10_000
#: The file types ``decompress --out`` writes.
_MARKER_SUFFIXES = (".trc", ".c3d", ".csv")


#: ``--tol`` (and ``facevis run --compress``): a tolerance in mm, > 0 and at most MAX_TOL_MM.
tolerance_mm = number("number", unit="mm", positive=True, maximum=MAX_TOL_MM, plausible="tolerance")
#: ``--components`` (and ``facevis run --compress-components``): 'auto' or 1 .. MAX_COMPONENTS.
components = number("number of components", integer=True, minimum=1, maximum=MAX_COMPONENTS, allow_auto=True,
                    note="3 per marker at most")


def _rate(text: str) -> float:
    """``decompress --rate``: a frame rate in MIN_RATE_HZ .. MAX_RATE_HZ Hz (read from kinematics.viapoints)."""
    from facevis.kinematics.viapoints import MAX_RATE_HZ, MIN_RATE_HZ

    return number("marker frame rate", unit="Hz", minimum=MIN_RATE_HZ, maximum=MAX_RATE_HZ,
                  plausible="marker frame rate")(text)


def _no_folder_where_a_file_goes(out: Path, option: str, names) -> None:
    """Refuse, before any work, an output folder holding a folder under the name of one of its output files."""
    for name in names:
        if (Path(out) / name).is_dir():
            raise InputError(f"{option} {out}: {Path(out) / name} is a folder where the file {name} goes")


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
    parser.add_argument("--components", type=components, default=None, metavar="K|auto",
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
               "(the marker with the most motion, its via points and reconstruction). The files are staged and "
               "move into DIR only when all are written; DIR may not be a file or hold the input.")
    p.add_argument("markers", type=Path, metavar="MARKERS", help="a marker file (.c3d, .trc or .csv)")
    p.add_argument("--tol", type=tolerance_mm, default=0.3, metavar="MM", help="error tolerance in mm (default 0.3)")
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
    d.add_argument("--rate", type=_rate, required=True, metavar="HZ",
                   help="frame rate of the output, 0.01 to 10000 Hz; the output may hold at most 10,000,000 marker "
                        "samples (frames x markers)")
    d.add_argument("--out", type=Path, required=True, metavar="FILE.trc", help="the TRC file to write")
    d.add_argument("--fill-gaps", action="store_true",
                   help="reconstruct through the gaps of the original recording (default: leave them missing)")
    d.set_defaults(func=run_decompress)


def _settings(args, tol) -> dict:
    return {"tol_mm": tol, "criterion": args.criterion, "mode": "joint" if args.joint else "per-marker",
            "ends": args.ends, "components": args.components, "refine": args.refine}


def run_compress(args) -> int:
    from facevis.figures.viapoints import write_compression_figures
    from facevis.files import check_not_input, check_output_folder, staged_folder
    from facevis.io.markers import read_markers, write_markers
    from facevis.kinematics.viapoints import MAX_SAMPLES, compress_markers, write_via_points

    if args.out is not None:  # before any work: a file, a folder holding the input (or a link to it), ...
        check_output_folder(args.out, [args.markers])
        _no_folder_where_a_file_goes(args.out, "--out", _OUTPUTS)
        for name in _OUTPUTS:
            check_not_input(args.out / name, [args.markers])
    markers = read_markers(args.markers)
    if args.marker is not None and args.marker not in markers.names:
        raise InputError(f"{args.markers}: no marker {args.marker!r} (markers: {', '.join(markers.names)})")
    if isinstance(args.components, int) and args.components > 3 * markers.n_markers:
        raise InputError(f"--components {args.components}: {args.markers} has {markers.n_markers} markers, so at "
                         f"most {3 * markers.n_markers} components")
    samples = markers.n_frames * markers.n_markers
    if args.out is not None and samples > MAX_SAMPLES:
        raise InputError(f"--out {args.out}: the reconstruction of {args.markers} would hold {markers.n_frames:,} "
                         f"frames x {markers.n_markers} markers = {samples:,} marker samples; at most "
                         f"{MAX_SAMPLES:,} (compress without --out, or a shorter recording)")
    via = compress_markers(markers, tol=args.tol, show_progress=args.progress, **compress_kwargs(args))
    s = via.stats
    if args.out is not None:
        with staged_folder(args.out, inputs=[args.markers]) as stage:  # all the files, or none
            write_via_points(via, stage / "via_points.json")
            write_markers(via.reconstruct(), stage / "reconstructed.trc")
            if not args.no_figures:
                write_compression_figures(markers, via, stage, show_progress=args.progress, marker=args.marker,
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
    from facevis.files import check_not_input
    from facevis.io.markers import write_markers
    from facevis.kinematics.viapoints import read_via_points

    if args.out.suffix.lower() not in _MARKER_SUFFIXES:
        raise InputError(f"--out {args.out}: expected a marker file to write, {', '.join(_MARKER_SUFFIXES[:-1])} or "
                         f"{_MARKER_SUFFIXES[-1]}")
    check_output_file(args.out, "--out")
    check_not_input(args.out, [args.via])
    via = read_via_points(args.via)
    try:
        via.frames_at(args.rate)  # the size of the output, checked before anything is made
    except InputError as exc:
        raise InputError(f"--rate {args.rate:g}: {exc}") from exc
    data = via.reconstruct(args.rate, fill_gaps=args.fill_gaps)
    write_markers(data, args.out)
    print(f"wrote {args.out}: {data.n_markers} markers x {data.n_frames} frames at {args.rate:g} Hz "
          f"from {via.n_via} via points")
    return 0
