"""``facevis run``: the whole pipeline on a session (the stages that exist so far)."""

from __future__ import annotations

import json
import logging
import time
from pathlib import Path

from .cmd_solve import add_solve_options

log = logging.getLogger("facevis")


def register(subparsers) -> None:
    parser = subparsers.add_parser(
        "run", help="run the pipeline on a session (today: summary, scan overview, fitting, solving)",
        description="Run every available stage on a session and write the results into DIR. Today that is: "
                    "validate and summarize the session (DIR/session.json), render the basis scans, textured, "
                    "front view, in one labelled grid (DIR/scans.png), fit the generic mesh to every scan "
                    "(DIR/fit/, as 'facevis fit') and solve the blend weights and the animation (DIR/solve/, as "
                    "'facevis solve'). Evaluation, video and figures join as they are built.")
    parser.add_argument("session", type=Path, metavar="SESSION", help="a session folder or its session.toml")
    parser.add_argument("--out", type=Path, required=True, metavar="DIR", help="output folder")
    parser.add_argument("--fit-method", dest="fit_method", choices=("beier-neely", "tps"), default="beier-neely",
                        help="fitting warp (see 'facevis fit')")
    add_solve_options(parser)
    parser.add_argument("--tolerance", type=float, default=None, metavar="MM", help="heatmap tolerance band")
    parser.add_argument("--no-crosscheck", action="store_true", help="skip the pymeshlab cross-check of the fit")
    parser.add_argument("--progress", action="store_true", default=None, help="show progress bars")
    parser.set_defaults(func=run)


def run(args) -> int:
    from facevis._atomic import atomic_path
    from facevis.render import render_scan_grid
    from facevis.scanio import scan_to_mesh
    from facevis.session import load_session

    from .cmd_fit import fit
    from .cmd_session import describe, format_text
    from .cmd_solve import solve

    t0 = time.perf_counter()
    session = load_session(args.session)
    summary = describe(session)
    print(format_text(summary), flush=True)
    args.out.mkdir(parents=True, exist_ok=True)
    with atomic_path(args.out / "session.json") as tmp:
        tmp.write_text(json.dumps(summary, indent=2) + "\n")
    items = [(name, scan_to_mesh(session.read_scan(name))) for name in session.shapes]
    render_scan_grid(items, path=args.out / "scans.png")
    log.info("wrote %s and %s", args.out / "session.json", args.out / "scans.png")
    if session.generic_mesh is not None and all(e.marks is not None for e in session.scans.values()):
        fit(session, args.out, args, method=args.fit_method)
        if session.markers is not None or args.markers is not None:
            solve(session, args.out, args)
        else:
            log.info("no markers in the session: solving skipped")
    else:
        log.info("no generic mesh or marks in the session: fitting and solving skipped")
    log.info("run finished in %.1f s", time.perf_counter() - t0)
    return 0
