"""``facevis marks``: the basis scans' feature marks; ``facevis marks auto`` places them with a landmark model."""

from __future__ import annotations

import argparse
import logging
import time
from pathlib import Path

from ._common import SESSION_HELP, add_progress, add_subverbs

log = logging.getLogger("facevis")


def register(subparsers) -> None:
    """Add the ``marks`` verb and its sub-verbs to the ``facevis`` parser."""
    sub = add_subverbs(
        subparsers, "marks", help="feature marks of the scans: place them automatically",
        description="Feature marks of a session's basis scans (docs: marking).")
    auto = sub.add_parser(
        "auto", help="mark every scan's contours and markers with a face-landmark model",
        description="For each scan: render the textured scan from the front, find the face's 468 landmarks "
                    "(MediaPipe's face mesh, run by LiteRT), cast them onto the scan surface, draw the generic "
                    "mesh's contours from them and refine them on the colour map and surface, place the session's "
                    "markers where the generic layout puts them (snapped to the dots the texture shows). Writes "
                    "DIR/<scan>.json (feature marks with a confidence per point), DIR/<scan>.png (the marks over "
                    "the colour map: check it) and DIR/report.json (the median error per contour against the "
                    "session's truth or hand marks, when it has them).",
        epilog="Then fit or run with these marks: facevis run SESSION --marks DIR. Points of confidence below 0.5 "
               "are hollow in the figure and in the viewer's mark editor (facevis view SESSION), where a drag "
               "corrects them. Needs the marks extra: pip install \"facevis[marks]\".")
    auto.add_argument("session", type=Path, metavar="SESSION", help=SESSION_HELP)
    auto.add_argument("--scans", type=_names, default=None, metavar="LIST",
                      help="comma-separated scans to mark (default: every scan)")
    auto.add_argument("--out", type=Path, default=None, metavar="DIR",
                      help="output folder (default: out/<session name>-marks)")
    auto.add_argument("--no-figures", action="store_true", help="write the marks and report.json only")
    add_progress(auto)
    auto.set_defaults(func=_auto)


def _names(text: str) -> tuple[str, ...]:
    names = tuple(p.strip() for p in text.split(",") if p.strip())
    if not names or len(set(names)) != len(names):
        raise argparse.ArgumentTypeError(f"{text!r}: distinct scan names, comma-separated")
    return names


def _auto(args) -> int:
    from facevis.files import check_output_folder, staged_folder
    from facevis.io.session import load_session
    from facevis.landmarks.model import FaceLandmarker
    from facevis.pipeline.automarks import auto_mark_session

    t0 = time.perf_counter()
    session = load_session(args.session)
    out = args.out if args.out is not None else Path("out") / f"{session.name}-marks"
    inputs = session.inputs()
    check_output_folder(out, inputs)
    FaceLandmarker()        # the runtime is there (else one line says how to install it), before any work
    with staged_folder(out, inputs=inputs) as stage:
        report = auto_mark_session(session, stage, scans=args.scans, figures=not args.no_figures,
                                   show_progress=args.progress)
    for name, entry in report["scans"].items():
        line = f"{name:<12} face score {entry['face_score']:.2f}, {entry['n_low_confidence']} points to check"
        if entry.get("median_error_mm"):
            fine, rest = entry["median_error_fine_mm"], entry["median_error_rest_mm"]
            parts = [f"{what} {v:.2f} mm" for what, v in (("eyes/lips/nose", fine), ("rest", rest)) if v is not None]
            if parts:
                line += f"; against the {entry['against']}: {', '.join(parts)} (medians)"
            if "markers" in entry["median_error_mm"]:
                line += f", markers {entry['median_error_mm']['markers']:.2f} mm"
        print(line, flush=True)
    if report["markers_not_placed"]:
        names = report["markers_not_placed"]
        print(f"not placed: {len(names)} markers of the session that the generic layout does not have "
              f"({', '.join(names[:8])}{', ...' if len(names) > 8 else ''}); mark them by hand before fitting",
              flush=True)
    log.info("wrote %s: %d scans marked (%.1f s); fit with: facevis run %s --marks %s", out, len(report["scans"]),
             time.perf_counter() - t0, args.session, out)
    return 0
