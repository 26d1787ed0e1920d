"""``facevis view``: the browser viewer of a run (trame)."""

from __future__ import annotations

import logging
from pathlib import Path

from ._common import add_verb, number

log = logging.getLogger("facevis")


def register(subparsers) -> None:
    """Add the ``view`` verb."""
    p = add_verb(
        subparsers, "view",
        help="inspect a run in the browser: the face, the video, weights and audio in sync; edit marks",
        description="Serve the browser viewer of a run: the synthesized face (textured or as the error heatmap, "
                    "markers and error vectors on demand) beside the original video frame, the weights and the "
                    "audio waveform with a time cursor, a timeline with play and pause (the audio plays in the "
                    "browser and drives the frames), the basis scans with their fit heatmaps, and the "
                    "feature-mark editor (drag, save, refit). Open the printed address in a browser.",
        epilog="SESSION_OR_RUN_DIR is a run folder (the --out of facevis run) or a session folder; for a session "
               "the run goes to --out (default out/view/<session>) and fit, solve and the figures run there when it "
               "holds no complete run (checked first and staged, as in facevis run: a failure leaves DIR as it "
               "was). "
               "The server binds 127.0.0.1 unless --host says otherwise and serves no file outside "
               "RUN/view/ (its own media and exports); edited marks are saved to RUN/view/marks/.",
        out="the run folder for a session (default: out/view/<session>)",
        progress="show progress bars while preparing")
    p.add_argument("path", type=Path, metavar="SESSION_OR_RUN_DIR")
    p.add_argument("--port", type=number("TCP port", integer=True, minimum=0, maximum=65535), default=8080,
                   metavar="P", help="TCP port (default 8080; 0: any free one)")
    p.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1: this machine only)")
    p.set_defaults(func=run)


def run(args) -> int:
    from .viewer import FaceViewer, resolve_run

    if args.host not in ("127.0.0.1", "localhost", "::1"):
        log.warning("binding %s: the viewer is reachable from other machines", args.host)
    session, run_dir = resolve_run(args.path, out=args.out, show_progress=args.progress)
    viewer = FaceViewer(session, run_dir)
    log.info("facevis viewer of %s on http://%s:%d/", run_dir, args.host, args.port)
    viewer.start(port=args.port, host=args.host)
    return 0
