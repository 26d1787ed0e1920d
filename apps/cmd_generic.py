"""``facevis generic``: the generic mesh adapted to a session's own markers."""

from __future__ import annotations

import logging
from pathlib import Path

from ._common import add_subverbs, run_inputs

log = logging.getLogger("facevis")


def register(subparsers) -> None:
    """Add the ``generic`` verb and its sub-verb ``adapt``."""
    sub = add_subverbs(subparsers,
        "generic", help="the generic mesh: adapt it to a session's own markers",
        description="The generic mesh every scan is fitted with: give it marker nodes for the session's own "
                    "markers (any number, any names).")
    adapt = sub.add_parser(
        "adapt", help="write the generic mesh with nodes for exactly the session's face markers",
        description="Give the generic mesh a node for each of the session's face markers ([markers] face), placed "
                    "from the marks of one scan (the first basis shape by default) and carried into the generic "
                    "plane by the contours, without moving any contour node: the nearest ordinary node moves "
                    "there, or a new node splits the triangle that holds the place, and the nodes around are "
                    "re-placed without folds. Markers the generic mesh already has keep their nodes unless "
                    "--replace. Writes DIR/generic_mesh.vtp, DIR/contours.json (point [generic] of the manifest "
                    "at them to use them), DIR/adaptation.json and DIR/adaptation.png. 'facevis fit' does the "
                    "same by itself when the generic mesh lacks some of the session's markers.")
    adapt.add_argument("session", type=Path, metavar="SESSION", help="session folder or its session.toml")
    adapt.add_argument("--out", type=Path, required=True, metavar="DIR", help="output folder")
    adapt.add_argument("--replace", action="store_true",
                       help="re-place the markers the generic mesh already has too")
    adapt.add_argument("--reference-scan", metavar="SHAPE", default=None,
                       help="the scan whose marks place the marker nodes (default: the first basis shape)")
    adapt.set_defaults(func=run_adapt)


def run_adapt(args) -> int:
    from facevis.errors import InputError
    from facevis.figures.fit import plot_generic_adaptation
    from facevis.files import check_output_folder, staged_folder, write_json
    from facevis.fit.adapt import session_generic, write_generic
    from facevis.fit.generic import read_generic
    from facevis.io.session import load_session

    session = load_session(args.session)
    inputs = run_inputs(session)
    check_output_folder(args.out, inputs)
    if not session.face_markers:
        raise InputError(f"{session.manifest}: [markers] face lists no markers to adapt the generic mesh to")
    adapted, report = session_generic(session, replace=args.replace, reference_scan=args.reference_scan,
                                      force=True)
    original = read_generic(session.generic_mesh, session.generic_contours)
    with staged_folder(args.out, inputs=inputs) as stage:
        write_generic(adapted, stage / "generic_mesh.vtp", stage / "contours.json")
        write_json(stage / "adaptation.json", {"session": session.name, "generic": str(session.generic_mesh),
                                                "n_nodes": int(adapted.mesh.n_points),
                                                "n_triangles": int(adapted.mesh.n_cells), **report.to_json()})
        plot_generic_adaptation(original, adapted, report, stage / "adaptation.png")
    log.info("generic mesh adapted to %d markers (%d placed from scan %s, %d new nodes, %d kept, %d dropped): "
             "wrote %s", len(adapted.contours.markers), len(report.added), report.reference_scan,
             len(report.inserted), len(report.kept), len(report.dropped), args.out)
    return 0
