"""``facevis solve``: blend weights from the markers, registered basis meshes and the animation."""

from __future__ import annotations

import logging
import time
from pathlib import Path

from facevis.errors import InputError
from facevis.kinematics.solve import PRIOR_SD

from ._common import add_verb, default_out, fold_pictures, number, run_inputs

log = logging.getLogger("facevis")


def solve_options(args) -> dict:
    """The solve options of parsed arguments, checked together (``--bounds`` needs ``--method bounded``...)."""
    from facevis.kinematics.solve import check_solve_model
    from facevis.pipeline.validate import check_solve_options

    if args.paper:
        given = [o for o, v in (("--method", args.method), ("--registration", args.registration),
                                ("--prior", args.prior)) if v is not None]
        if given:
            raise InputError(f"--paper sets the paper's procedure; it cannot go with {', '.join(given)}")
    method = args.method or ("lstsq" if args.paper else "affine")
    registration = args.registration or ("lstsq" if args.paper else "joint")
    prior = args.prior if args.prior is not None else ("none" if args.paper else PRIOR_SD)
    options = {"markers": args.markers, "method": method, "bounds": args.bounds, "ridge": args.ridge,
               "smooth": args.smooth, "registration": registration, "fill_gaps": args.fill_gaps,
               "correction": args.correct, "prior_sd": None if prior == "none" else prior,
               "offsets": not args.no_offsets and not args.paper, "robust": not args.no_robust and not args.paper,
               "scan_frames": args.scan_frames, "use_exclusions": args.use_exclusions,
               "nodes": not args.no_node_calibration and not args.paper, "node_sd": args.node_sd,
               "smooth_pose": args.smooth_pose}
    if args.smooth_pose not in (0,) and (args.smooth_pose < 5 or args.smooth_pose % 2 == 0):
        raise InputError(f"--smooth-pose {args.smooth_pose}: expected 0 (none) or an odd number of frames >= 5")
    check_solve_options(**options)
    check_solve_model(**options)
    return options


def _prior(text: str):
    """``--prior``: a standard deviation > 0, or ``none``."""
    import argparse

    if text.strip().lower() == "none":
        return "none"
    value = number("standard deviation", minimum=0.0)(text)
    if value <= 0:
        raise argparse.ArgumentTypeError(f"expected a standard deviation > 0 or 'none', got {text!r}")
    return value


def register(subparsers) -> None:
    parser = add_verb(
        subparsers, "solve", help="head-motion removal, registration, per-frame blend weights and the animation",
        description="Remove head motion from the markers, then estimate the registration of the fitted basis "
                    "meshes, the blend weights of every frame and each marker's offset from its node together (the "
                    "scans first aligned to each other on their rigid anatomy; affine weights with a prior toward "
                    "the neutral shape; every marker used, with robust weights), and blend the moving face. "
                    "--paper runs the paper's section 5 instead: each mesh registered on its own to the mean "
                    "markers without the session's excluded markers, then least-squares weights. Writes "
                    "DIR/solve/weights.csv, DIR/solve/report.json, DIR/solve/basis/<shape>.vtp, "
                    "DIR/solve/markers_head.trc and the animation as a ParaView time series (DIR/solve/face.pvd). "
                    "Runs the fit stage first when DIR holds no fit.",
        session=True, out="output folder (default: out/<session name>)", progress="show progress bars")
    add_solve_options(parser)
    parser.set_defaults(func=run)


def add_solve_options(parser) -> None:
    """The options of the solve stage (shared with ``facevis run``)."""
    parser.add_argument("--markers", type=Path, default=None, metavar="FILE",
                        help="use this marker file (C3D, TRC or CSV, the session's marker names) instead")
    parser.add_argument("--paper", action="store_true",
                        help="the paper's procedure: per-scan registration on the non-excluded markers, then "
                             "unconstrained least-squares weights (--registration lstsq --method lstsq --prior none, "
                             "no offsets, no node calibration, no robust weights)")
    parser.add_argument("--method", choices=("affine", "lstsq", "bounded", "nnls"), default=None,
                        help="weight solver (default: affine, weights that sum to one; lstsq is the paper's, any "
                             "sum; bounded and nnls need --registration lstsq)")
    parser.add_argument("--prior", type=_prior, default=None, metavar="SD",
                        help=f"prior toward the neutral shape: standard deviation of each weight around it "
                             f"(default {PRIOR_SD}; 'none' for no prior); it decides only what the markers do not")
    parser.add_argument("--no-offsets", action="store_true",
                        help="do not calibrate a constant offset per marker (where the marker sits from its node)")
    parser.add_argument("--no-node-calibration", action="store_true",
                        help="do not slide each marker's node along each scan's surface to where the recording "
                             "puts the marker (the calibration of the marks' error)")
    parser.add_argument("--node-sd", type=number("standard deviation", minimum=0.0), default=None, metavar="MM",
                        help="prior of that slide: standard deviation in mm per direction (default 1.0, about twice a "
                             "mark's error on a scan), the recording's frames counted by their correlation time")
    parser.add_argument("--no-robust", action="store_true",
                        help="weight every marker fully, even one that no basis shape fits")
    parser.add_argument("--scan-frames", choices=("auto", "shared", "separate"), default="auto",
                        help="the scans share one scanner frame (shared), or are aligned to each other on their "
                             "rigid anatomy first (separate); auto decides from the scans (default)")
    parser.add_argument("--use-exclusions", action="store_true",
                        help="leave the session's registration_exclude markers out of the joint solve (by default "
                             "every marker counts with its robust weight)")
    parser.add_argument("--smooth-pose", type=number("number of frames", integer=True, minimum=0), default=0,
                        metavar="N", help="smooth the head poses over N frames (odd, >= 5; 0: per-frame poses, the "
                                          "default) where the head markers are noisy")
    parser.add_argument("--bounds", type=number("bound", allow_inf=True), nargs=2, default=None, metavar=("LO", "HI"),
                        help="weight bounds for --method bounded (LO < HI; -inf and inf allowed)")
    parser.add_argument("--ridge", type=number("penalty", minimum=0.0), default=0.0, metavar="L",
                        help="Tikhonov penalty on the weights (>= 0)")
    parser.add_argument("--smooth", type=number("penalty", minimum=0.0), default=0.0, metavar="S",
                        help="temporal smoothing penalty (second differences, >= 0), solved over the whole sequence")
    parser.add_argument("--registration", choices=("joint", "lstsq", "irls", "trimmed"), default=None,
                        help="registration of the basis meshes: joint (default) with the weights, or the paper's "
                             "per-scan fit to the mean markers by least squares (lstsq), sum of distances (irls) or "
                             "trimmed least squares")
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
