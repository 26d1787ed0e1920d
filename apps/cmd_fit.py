"""``facevis fit``: fit the generic mesh to every basis scan of a session, measure the fits, draw them."""

from __future__ import annotations

import logging
import time
from pathlib import Path

from ._common import add_marks_option, add_verb, default_out, fold_pictures, number, run_inputs, session_with_marks

log = logging.getLogger("facevis")


def register(subparsers) -> None:
    parser = add_verb(
        subparsers, "fit", help="fit the generic mesh to every basis scan by feature morphing; report and heatmaps",
        description="Generalized fitting (the paper's section 4): the generic mesh is warped in the (theta, height) "
                    "plane so that its feature nodes land on each scan's marks (Beier-Neely line pairs or a "
                    "thin-plate spline), then every node takes the scan's radius. Writes DIR/fit/<shape>.vtp (one "
                    "topology for all shapes), DIR/fit/report.json (scan-to-mesh distance over the face region, "
                    "flipped triangles, angles, nodes in void, marker-node error against the truth when the "
                    "session has it, a pymeshlab cross-check), DIR/fit/heatmaps.png and DIR/fit/histogram.png (drawn "
                    "from the fit folder after the fit; --no-figures skips them, and the fit then needs no OpenGL), "
                    "and prints the report as a table.",
        session=True, out="output folder (default: out/<session name>)", progress="show progress bars")
    parser.add_argument("--method", choices=("beier-neely", "tps"), default="beier-neely",
                        help="warp of the non-feature nodes (default: beier-neely)")
    parser.add_argument("--tolerance", type=number("tolerance", unit="mm", positive=True), default=None, metavar="MM",
                        help="draw |distance| <= MM in neutral grey on the heatmaps")
    parser.add_argument("--no-crosscheck", action="store_true", help="skip the pymeshlab cross-check")
    add_marks_option(parser)
    parser.add_argument("--no-figures", action="store_true",
                        help="write the fitted meshes and report.json only, not heatmaps.png and histogram.png")
    parser.set_defaults(func=run)


def fit(session, out: Path, args, *, method: str | None = None) -> dict:
    """Run the fit stage into ``out`` (a staging folder), then its figures, and print its table.

    The caller logs what it wrote.  The figures are skipped with ``args.no_figures``.
    """
    from facevis.fit.quality import format_report_table
    from facevis.fit.stage import fit_session
    from facevis.pipeline.figures import fit_figures

    t0 = time.perf_counter()
    method = args.method if method is None else method
    report = fit_session(session, out, method=method, crosscheck=not args.no_crosscheck, show_progress=args.progress)
    if not getattr(args, "no_figures", False):
        fit_figures(session, out, tolerance=args.tolerance)
    print(format_report_table(report["scans"]), flush=True)
    s = report["summary"]
    marker = "" if s["marker_rms_mm"] is None else f", marker nodes {s['marker_rms_mm']:.2f} mm RMS against the truth"
    log.info("fit (%s): worst scan-to-mesh RMS %.3f mm, %d flipped triangles%s (%.1f s)", method,
             s["rms_mm_max"], s["n_flipped_total"], marker, time.perf_counter() - t0)
    return report


def run(args) -> int:
    from facevis.files import check_output_folder, staged_folder
    from facevis.io.session import load_session
    from facevis.pipeline.validate import check_session

    session = session_with_marks(load_session(args.session), args)
    out = default_out(args, session)
    inputs = run_inputs(session)
    check_output_folder(out, inputs)  # the cheap check first
    check_session(session, stages=("fit",), show_progress=args.progress)
    with fold_pictures(session, out), staged_folder(out, inputs=inputs) as stage:
        fit(session, stage, args)
    log.info("wrote %s", out / "fit")  # in place only once the staging folder is committed
    return 0
