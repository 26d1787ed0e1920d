"""``facevis sample``: build the digital-speaker sample session."""

from __future__ import annotations

import argparse
import logging
import textwrap
import time
from pathlib import Path

from ._common import add_subverbs, number

log = logging.getLogger("facevis")


def register(subparsers) -> None:
    sub = add_subverbs(subparsers,
        "sample", help="build the digital-speaker sample session",
        description="Sample data: the digital speaker, a procedural articulated head that knows the truth.")
    from facevis.speaker.variants import VARIANTS

    variants = "\n".join(f"  {name:<17} {v.summary}" for name, v in VARIANTS.items())
    build = sub.add_parser(
        "build", formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="variants (--variant NAME; each changes one property of the default; deterministic per\n"
               f"seed; its full truth in truth/model.json; docs: digital_speaker, Variants):\n{variants}",
        help="generate the digital speaker's session (scans, marks, generic mesh, recording, truth)",
        description=textwrap.fill(
            "Generate the digital speaker's complete session into DIR: 8 echo scans with textures, "
            "feature marks, the generic mesh, markers (C3D, TRC), audio (WAV), a frontal video (MP4) "
            "with its camera, and the ground truth. Deterministic for a given --seed. DIR must not exist "
            "or be empty; nothing is left behind if the build fails.", 100))
    build.add_argument("--out", type=Path, required=True, metavar="DIR", help="output folder")
    build.add_argument("--seed", type=number("seed", integer=True, minimum=0), default=None,
                       help="random seed (default: the shipped session's)")
    build.add_argument("--no-video", action="store_true", help="skip rendering the video (the slowest part)")
    build.add_argument("--variant", choices=list(VARIANTS), default="default", metavar="NAME",
                       help="which digital speaker of the family (default: %(default)s, the shipped one); "
                            "the variants are listed below")
    build.add_argument("--progress", action="store_true", default=None,
                       help="show progress bars even when standard error is not a terminal")
    build.set_defaults(func=run_build)


def run_build(args) -> int:
    from facevis.speaker.build import SEED, build_session

    t0 = time.perf_counter()
    out = build_session(args.out, seed=SEED if args.seed is None else args.seed, video=not args.no_video,
                        show_progress=args.progress, variant=args.variant)
    log.info("digital speaker session%s written to %s (%.1f s)",
             "" if args.variant == "default" else f" (variant {args.variant})", out, time.perf_counter() - t0)
    return 0
