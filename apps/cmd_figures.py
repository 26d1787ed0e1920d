"""``facevis figures``: the figure set of a solved run (for papers: PNG at 300 dpi, plots also as PDF)."""

from __future__ import annotations

import logging
from pathlib import Path

from ._common import number, run_inputs

log = logging.getLogger("facevis")


def register(subparsers) -> None:
    parser = subparsers.add_parser(
        "figures", help="the paper figures of a solved run: waveform, weights, errors, frames, heatmaps",
        description="Write the figure set of a run into DIR/figures/: the audio waveform (the paper's Fig. 9), "
                    "the blend weights over time (Fig. 10), the per-marker error over time (fit and held out), "
                    "the lip gap, a grid of original video frames against synthesized ones at the chosen times "
                    "(Fig. 11) and the fit heatmaps. PNG at 300 dpi; the plots also as PDF. DIR must hold the "
                    "run's solve/ (and fit/) folders: run 'facevis run' or 'facevis solve' first.")
    parser.add_argument("session", type=Path, metavar="SESSION", help="a session folder or its session.toml")
    parser.add_argument("--out", type=Path, required=True, metavar="DIR", help="the run's output folder")
    parser.add_argument("--times", type=number("time in seconds"), nargs="+", default=None, metavar="S",
                        help="marker-clock times of the frame grid (default 0.00 1.17 2.43 3.20 when the "
                             "recording spans them, else four frames spread over it)")
    parser.set_defaults(func=run)


def run(args) -> int:
    from facevis.files import check_output_folder, staged_folder
    from facevis.io.session import load_session
    from facevis.pipeline.run import make_figures
    from facevis.pipeline.validate import check_session

    session = load_session(args.session)
    inputs = run_inputs(session)
    check_output_folder(args.out, inputs)  # the cheap check first
    check_session(session, stages=("video",))
    with staged_folder(args.out, inputs=inputs) as stage:
        # make_figures reads and checks the solve (once), and --times against it, before it writes anything
        figs = make_figures(session, args.out, times=args.times, dest=stage)
    for caption, path in figs.items():
        print(f"{args.out / path.relative_to(stage)}  {caption}")
    log.info("wrote %d figures to %s", len(figs), args.out / "figures")
    return 0
