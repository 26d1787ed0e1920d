"""``facevis run``: the whole pipeline on a session."""

from __future__ import annotations

import argparse
import logging
import time
from pathlib import Path

from ._common import (
    add_frame_times,
    add_marks_option,
    add_verb,
    default_out,
    fold_pictures,
    number,
    run_inputs,
    session_with_marks,
)
from .cmd_compress import components, tolerance_mm
from .cmd_session import format_text
from .cmd_solve import add_solve_options, solve_options

log = logging.getLogger("facevis")


def register(subparsers) -> None:
    parser = add_verb(
        subparsers, "run", help="the whole pipeline: fit, solve, animate, compare, figures, report",
        description="Run every stage on a session into DIR: DIR/session.json and DIR/scans.png (the session and its "
                    "basis scans), DIR/fit/ (as 'facevis fit'), DIR/solve/ (as 'facevis solve'), DIR/animation.mp4 "
                    "(the synthesized face with the audio, at the marker rate), DIR/compare.mp4 ([video | synthesized "
                    "| error] side by side, when the session has a video and a camera), DIR/figures/ (as 'facevis "
                    "figures'), DIR/report.json (every number) and DIR/report.html (one self-contained page).",
        session=True, out="output folder (default: out/<session name>)", progress="show progress bars")
    parser.add_argument("--fit-method", dest="fit_method", choices=("beier-neely", "tps"), default="beier-neely",
                        help="fitting warp (see 'facevis fit')")
    add_marks_option(parser)
    add_solve_options(parser)
    parser.add_argument("--tolerance", type=number("tolerance", unit="mm", positive=True), default=None, metavar="MM",
                        help="heatmap tolerance band")
    parser.add_argument("--no-crosscheck", action="store_true", help="skip the pymeshlab cross-check of the fit")
    add_frame_times(parser)
    parser.add_argument("--no-video", action="store_true", help="skip animation.mp4 and compare.mp4")
    parser.add_argument("--overlay", action="store_true",
                        help="in compare.mp4, project the synthesized wireframe and markers onto the video frames")
    parser.add_argument("--panels", type=_panels, default=None, metavar="LIST",
                        help="the panels of compare.mp4, comma-separated, in order, from video, face, error "
                             "(default video,face,error: 1920 x 480 for a 640 x 480 video)")
    parser.add_argument("--compress", type=tolerance_mm, default=None, metavar="MM",
                        help="also compress the recording to via points within MM (RMS) and drive the videos "
                             "from the compressed trajectories; the report gives the difference (DIR/compress/)")
    parser.add_argument("--compress-components", type=components, default=None, metavar="K|auto",
                        help="with --compress: in K principal components (auto: the fewest leaving half the "
                             "tolerance)")
    parser.set_defaults(func=run)


def _panels(text: str) -> tuple[str, ...]:
    from facevis.render.animation import COMPARE_PANELS

    panels = tuple(p.strip() for p in text.split(",") if p.strip())
    if not panels or len(set(panels)) != len(panels) or not set(panels) <= set(COMPARE_PANELS):
        raise argparse.ArgumentTypeError(f"{text!r}: distinct panels from {', '.join(COMPARE_PANELS)}")
    return panels


def run(args) -> int:
    from facevis.files import check_output_folder, staged_folder
    from facevis.io.session import load_session
    from facevis.pipeline.validate import check_session, session_stages

    t0 = time.perf_counter()
    options = solve_options(args)
    session = session_with_marks(load_session(args.session), args)
    args.out = default_out(args, session)
    inputs = run_inputs(session, args.markers)
    check_output_folder(args.out, inputs)  # the cheap check first
    stages = session_stages(session, markers=args.markers)
    fit, solve = "fit" in stages, "solve" in stages
    summary = check_session(session, stages=stages, markers=args.markers, times=args.times if solve else None,
                            show_progress=args.progress)
    print(format_text(summary), flush=True)
    with fold_pictures(session, args.out), staged_folder(args.out, inputs=inputs) as stage:
        report = _run(session, summary, stage, args, options, fit=fit, solve=solve)
    if report is not None:
        _log_summary(report, args, t0)
    else:  # the files are in place only once the staging folder is committed
        log.info("wrote %s: session.json, scans.png%s (%.1f s)", args.out, ", fit/" if fit else "",
                 time.perf_counter() - t0)
    return 0


def _run(session, summary, stage: Path, args, options, *, fit: bool, solve: bool):
    """Every stage into the staging folder ``stage``; the report, or None when the session allows no solve."""
    from facevis.files import write_json
    from facevis.fit.quality import format_report_table
    from facevis.io.scans import scan_to_mesh
    from facevis.pipeline.run import run_pipeline
    from facevis.render.scans import render_scan_grid

    write_json(stage / "session.json", summary, indent=2)
    items = [(name, scan_to_mesh(session.read_scan(name))) for name in session.shapes]
    render_scan_grid(items, path=stage / "scans.png")
    if not fit:
        log.info("no generic mesh or marks in the session: the rest of the pipeline is skipped")
        return None
    if not solve:
        log.info("no markers in the session: only the fit runs")
        from .cmd_fit import fit as fit_stage

        fit_stage(session, stage, args, method=args.fit_method)
        return None
    report = run_pipeline(session, stage, fit_method=args.fit_method, crosscheck=not args.no_crosscheck,
                          solve_options=options, times=args.times, video=not args.no_video, overlay=args.overlay,
                          panels=args.panels, compress=args.compress, compress_components=args.compress_components,
                          check=False, tolerance=args.tolerance, show_progress=args.progress)
    print(format_report_table(report["fit"]["scans"]), flush=True)
    return report


def _log_summary(report: dict, args, t0: float) -> None:
    s = report["solve"]
    msg = (f"solve ({s['method']}): marker RMS {s['marker_rms_mm']:.2f} mm, held-out RMS {s['held_out']['rms']:.2f} mm")
    if s.get("truth"):
        tr = s["truth"]
        msg += f"; against the truth: surface RMS {tr['surface']['rms_mm']:.2f} mm"
        if tr["closure_max_abs_difference_mm"]["blend"] is not None:
            msg += (f", lip gap at the lip closures off by {tr['closure_max_abs_difference_mm']['blend']:.2f} mm "
                    f"(blend), {tr['closure_max_abs_difference_mm']['corrected_held_out']:.2f} mm (corrected)")
    elif s.get("truth_note"):
        msg += f" ({s['truth_note']})"
    log.info(msg)
    if report.get("compression"):
        c = report["compression"]
        log.info("compression: %.1fx at %.3f mm RMS (%d via points); the synthesized face differs from the "
                 "uncompressed one by %.3f mm RMS, %.3f mm max", c["ratio"], c["trajectory_rms_mm"], c["n_via"],
                 c["face_difference_mm"]["rms"], c["face_difference_mm"]["max"])
    outputs = report.get("outputs") or {}
    videos = "".join(f"{name}.mp4, " for name in ("animation", "compare") if outputs.get(name))
    log.info("wrote %s: session.json, scans.png, fit/, solve/, %s%sfigures/, report.json, report.html (%.1f s)",
             args.out, "compress/, " if report.get("compression") else "", videos, time.perf_counter() - t0)
