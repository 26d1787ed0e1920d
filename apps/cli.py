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
import signal
import sys
import threading

from facevis import FacevisError, __version__

#: Verb modules, in the order ``facevis --help`` lists them.
VERB_MODULES: tuple[str, ...] = (
    "cmd_run", "cmd_session", "cmd_marks", "cmd_fit", "cmd_solve", "cmd_figures", "cmd_scan", "cmd_markers",
    "cmd_video", "cmd_camera", "cmd_compress", "cmd_generic", "cmd_sample", "cmd_view",
)

log = logging.getLogger("facevis")


class _Parser(argparse.ArgumentParser):
    """An argument parser whose errors are one line, as every other error of facevis (and exit with status 2)."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message} (see '{self.prog} --help')\n")


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of the ``facevis`` command, with every verb registered."""
    parser = _Parser(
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


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised in the main thread so that every staged or temporary output is removed on the way out."""


#: Set once SIGTERM arrived: whatever the interrupted work raises after it is the termination, not a bug.
_terminated = threading.Event()


def _terminate(signum, frame):  # noqa: ARG001 - the signal handler's signature
    _terminated.set()
    signal.signal(signal.SIGTERM, signal.SIG_DFL)    # a second SIGTERM ends the process at once
    raise Terminated()


def _quiet_libraries(debug: bool):
    """Keep library noise off stderr: the one line of an error is the message (``--debug`` shows it all).

    Python warnings (numpy's RuntimeWarnings, pyvista's, matplotlib's) go to
    the log, shown only with ``--debug``, and VTK's output window is silenced.
    Returns a function that restores what was changed (for in-process calls).
    """
    from vtkmodules.vtkCommonCore import vtkObject

    logging.captureWarnings(True)
    logging.getLogger("py.warnings").setLevel(logging.WARNING if debug else logging.CRITICAL)
    display = vtkObject.GetGlobalWarningDisplay()
    if not debug:
        vtkObject.GlobalWarningDisplayOff()

    def restore():
        logging.captureWarnings(False)
        vtkObject.SetGlobalWarningDisplay(display)

    return restore


def main(argv: list[str] | None = None) -> int:
    """Run the ``facevis`` command; returns the exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    # facevis reports at INFO; other libraries (fontTools, VTK's Python layer ...) only warn, unless --debug
    logging.basicConfig(level=logging.DEBUG if args.debug else logging.WARNING,
                        format="%(message)s" if not args.debug else "%(levelname)s %(name)s: %(message)s")
    logging.getLogger("facevis").setLevel(logging.DEBUG if args.debug else logging.INFO)
    restore = _quiet_libraries(args.debug)
    in_main = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGTERM, _terminate) if in_main else None
    try:
        return int(args.func(args) or 0)
    except FacevisError as exc:
        if args.debug:
            raise
        if _terminated.is_set():         # raised by work that the termination cut short
            print("terminated", file=sys.stderr)
            return 128 + signal.SIGTERM
        print(f"facevis {args.verb}: error: {_one_line(str(exc))}", file=sys.stderr)
        return 2
    except BrokenPipeError:
        # the reader of our standard output went away (`facevis ... | head`): not an error of ours;
        # point stdout at devnull so the interpreter's final flush does not fail again
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    except OSError as exc:
        # the environment, not a bug: a file that vanished, a full or read-only disk, a folder where a file goes
        if args.debug or exc.strerror is None:
            raise
        print(f"facevis {args.verb}: error: {_one_line(_os_error_text(exc))}", file=sys.stderr)
        return 2
    except Terminated:
        print("terminated", file=sys.stderr)
        return 128 + signal.SIGTERM
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except Exception:
        # a library that caught the interrupt (VTK inside a filter) fails on the empty result it left behind
        if not _terminated.is_set() or args.debug:
            raise
        print("terminated", file=sys.stderr)
        return 128 + signal.SIGTERM
    finally:
        _terminated.clear()
        if in_main:
            signal.signal(signal.SIGTERM, previous)
        restore()


def _os_error_text(exc: OSError) -> str:
    """``FILE: strerror`` (``FILE -> FILE2: strerror`` for a rename), or the strerror alone when no file is named."""
    names = [os.fsdecode(n) if isinstance(n, bytes) else str(n)
             for n in (exc.filename, exc.filename2) if n is not None]
    return f"{' -> '.join(names)}: {exc.strerror}" if names else exc.strerror


def _one_line(text: str) -> str:
    """An error message on one line (a library's message may carry newlines)."""
    return " ".join(text.split()) if "\n" in text or "\r" in text else text


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
