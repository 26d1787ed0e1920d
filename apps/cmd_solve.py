"""``facevis solve``: blend weights from the markers, registered basis meshes and the animation."""

from __future__ import annotations

import logging
import time
from pathlib import Path

from ._common import add_verb, default_out, fold_pictures, number, run_inputs

log = logging.getLogger("facevis")


def solve_options(args) -> dict:
    """The solve options of parsed arguments, checked together (``--bounds`` needs ``--method bounded``...)."""
    from facevis.pipeline.validate import check_solve_options

    options = {"markers": args.markers, "method": args.method, "bounds": args.bounds, "ridge": args.ridge,
               "smooth": args.smooth, "registration": args.registration, "fill_gaps": args.fill_gaps,
               "correction": args.correct}
    check_solve_options(**options)
    return options


def register(subparsers) -> None:
    parser = add_verb(
        subparsers, "solve", help="head-motion removal, registration, per-frame blend weights and the animation",
        description="The paper's section 5: remove head motion from the markers, register every fitted basis mesh "
                    "to the mean markers (6-DOF, the session's registration exclusions left out), solve the blend "
                    "weights of every frame, and blend the moving face. Writes DIR/solve/weights.csv, "
                    "DIR/solve/report.json, DIR/solve/basis/<shape>.vtp, DIR/solve/markers_head.trc and the "
                    "animation as a ParaView time series (DIR/solve/face.pvd). Runs the fit stage first when DIR "
                    "holds no fit.",
        session=True, out="output folder (default: out/<session name>)", progress="show progress bars")
    add_solve_options(parser)
    parser.set_defaults(func=run)


def add_solve_options(parser) -> None:
    """The options of the solve stage (shared with ``facevis run``)."""
    parser.add_argument("--markers", type=Path, default=None, metavar="FILE",
                        help="use this marker file (C3D, TRC or CSV, the session's marker names) instead")
    parser.add_argument("--method", choices=("lstsq", "affine", "bounded", "nnls"), default="lstsq",
                        help="weight solver (default: lstsq, the paper's; negative weights allowed)")
    parser.add_argument("--bounds", type=number("bound", allow_inf=True), nargs=2, default=None, metavar=("LO", "HI"),
                        help="weight bounds for --method bounded (LO < HI; -inf and inf allowed)")
    parser.add_argument("--ridge", type=number("penalty", minimum=0.0), default=0.0, metavar="L",
                        help="Tikhonov penalty on the weights (>= 0)")
    parser.add_argument("--smooth", type=number("penalty", minimum=0.0), default=0.0, metavar="S",
                        help="temporal smoothing penalty (second differences, >= 0), solved over the whole sequence")
    parser.add_argument("--registration", choices=("lstsq", "irls", "trimmed"), default="lstsq",
                        help="rigid registration of the basis meshes (default: closed-form least squares)")
    parser.add_argument("--fill-gaps", type=number("number of frames", integer=True, minimum=0), default=5, metavar="N",
                        help="fill marker gaps of at most N frames (default 5; 0: none)")
    parser.add_argument("--correct", action="store_true",
                        help="apply the local correction so the animated face meets the measured markers")


def solve(session, out: Path, args, *, fit_dir: Path | None = None) -> dict:
    """Run the solve stage into ``out`` (a staging folder) and log its summary; the caller logs what it wrote."""
    from facevis.evaluation.reference import evaluate_solution
    from facevis.kinematics.solve import solve_session

    t0 = time.perf_counter()
    options = solve_options(args)
    report = solve_session(session, out, fit_dir=fit_dir, evaluate=evaluate_solution, show_progress=args.progress,
                           **options)
    ho = report["held_out"]
    msg = (f"solve ({report['method']}): marker RMS {report['marker_rms_mm']:.2f} mm, held-out RMS "
           f"{ho['rms']:.2f} mm, condition number {report['condition_number']:.0f}")
    if report["truth"] is not None:
        tr = report["truth"]
        msg += (f"; against the truth: surface RMS {tr['surface']['rms_mm']:.2f} mm "
                f"({tr['surface_corrected']['rms_mm']:.2f} with the local correction)")
        worst = tr["closure_max_abs_difference_mm"]
        if worst["blend"] is not None:
            msg += (f", lip gap at the lip closures off by at most {worst['blend']:.2f} mm "
                    f"({worst['corrected_held_out']:.2f} corrected without the lip markers)")
    if report.get("truth_note"):
        msg += f" ({report['truth_note']})"
    log.info("%s (%.1f s)", msg, time.perf_counter() - t0)
    return report


def run(args) -> int:
    from facevis.files import check_output_folder, staged_folder
    from facevis.io.session import load_session
    from facevis.pipeline.validate import check_session

    solve_options(args)
    session = load_session(args.session)
    out = default_out(args, session)
    inputs = run_inputs(session, args.markers)
    check_output_folder(out, inputs)  # the cheap check first
    fit_dir = out / "fit"
    have_fit = all((fit_dir / f"{s}.vtp").is_file() for s in session.shapes)
    check_session(session, stages=("solve",) if have_fit else ("fit", "solve"), markers=args.markers,
                  show_progress=args.progress)
    with fold_pictures(session, out), staged_folder(out, inputs=inputs) as stage:
        solve(session, stage, args, fit_dir=fit_dir if have_fit else None)
        if not have_fit:    # the fit ran here: its figures too, as 'facevis fit' draws them
            from facevis.pipeline.figures import fit_figures

            fit_figures(session, stage, show_progress=args.progress)
    log.info("wrote %s%s", out / "solve", "" if have_fit else f" and {out / 'fit'}")  # in place only now
    return 0
