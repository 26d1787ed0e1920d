"""The ``facevis`` command: one verb per pipeline stage.

Each verb lives in a module ``cmd_<verb>.py`` beside this one that defines
``register(subparsers)``; the verb's handler receives the parsed arguments and
returns an exit status.  Bad input (any :class:`facevis.FacevisError`) exits
with status 2 and one line on standard error, without a traceback unless
``--debug`` is given.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import sys

from facevis import FacevisError, __version__

#: Verb modules, in the order ``facevis --help`` lists them.
VERB_MODULES: tuple[str, ...] = (
    "cmd_run", "cmd_session", "cmd_fit", "cmd_solve", "cmd_figures", "cmd_scan", "cmd_markers", "cmd_video",
    "cmd_camera", "cmd_compress", "cmd_sample", "cmd_view",
)

log = logging.getLogger("facevis")


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of the ``facevis`` command, with every verb registered."""
    parser = argparse.ArgumentParser(
        prog="facevis",
        description="Speech-synchronized 3D face animation from kinematic data: "
                    "scans, fitting, blend weights, synthesis and error visualization.",
        epilog="Run 'facevis VERB --help' for the options of a verb. Exit status: 0 on success, "
               "2 for bad input (one line names the file and the problem), 1 for an internal error.",
    )
    parser.add_argument("--version", action="version", version=f"facevis {__version__}")
    parser.add_argument("--debug", action="store_true",
                        help="show debug logging and full tracebacks")
    sub = parser.add_subparsers(dest="verb", metavar="VERB", required=True)
    for name in VERB_MODULES:
        importlib.import_module(f"{__package__}.{name}").register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run the ``facevis`` command; returns the exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    # facevis reports at INFO; other libraries (fontTools, VTK's Python layer ...) only warn, unless --debug
    logging.basicConfig(level=logging.DEBUG if args.debug else logging.WARNING,
                        format="%(message)s" if not args.debug else "%(levelname)s %(name)s: %(message)s")
    logging.getLogger("facevis").setLevel(logging.DEBUG if args.debug else logging.INFO)
    try:
        return int(args.func(args) or 0)
    except FacevisError as exc:
        if args.debug:
            raise
        print(f"facevis {args.verb}: error: {exc}", file=sys.stderr)
        return 2
    except (FileNotFoundError, IsADirectoryError, PermissionError) as exc:
        if args.debug:
            raise
        print(f"facevis {args.verb}: error: {exc.filename}: {exc.strerror}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        # the reader of our standard output went away (`facevis ... | head`): not an error of ours;
        # point stdout at devnull so the interpreter's final flush does not fail again
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
