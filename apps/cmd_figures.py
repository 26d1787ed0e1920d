"""``facevis figures``: the figure set of a solved run (for papers: PNG at 300 dpi, plots also as PDF)."""

from __future__ import annotations

import logging

from ._common import add_frame_times, add_verb, default_out, run_inputs

log = logging.getLogger("facevis")


def register(subparsers) -> None:
    parser = add_verb(
        subparsers, "figures", help="the paper figures of a solved run: waveform, weights, errors, frames, heatmaps",
        description="Write the figure set of a run into DIR/figures/: the audio waveform (the paper's Fig. 9), "
                    "the blend weights over time (Fig. 10), the per-marker error over time (fit and held out), "
                    "the lip gap, a grid of original video frames against synthesized ones at the chosen times "
                    "(Fig. 11) and the fit heatmaps. PNG at 300 dpi; the plots also as PDF. DIR must hold the "
                    "run's solve/ (and fit/) folders: run 'facevis run' or 'facevis solve' first.",
        session=True, out="the run's output folder (default: out/<session name>)")
    add_frame_times(parser)
    parser.set_defaults(func=run)


def run(args) -> int:
    from facevis.files import check_output_folder, staged_folder
    from facevis.io.session import load_session
    from facevis.pipeline.figures import make_figures
    from facevis.pipeline.validate import check_session

    session = load_session(args.session)
    args.out = default_out(args, session)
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
