"""What the verbs share: their parser, the session/--out/--progress options, the inputs and the output folder.

Every verb that writes a folder checks it first
(:func:`facevis.files.check_output_folder`, before the slower
:func:`facevis.pipeline.validate.check_session`) and then writes through
:func:`facevis.files.staged_folder`: a failed or interrupted call leaves
``--out`` as it was.
"""

from __future__ import annotations

import contextlib
import math
from pathlib import Path

#: The help of the positional session argument of every verb that reads a session.
SESSION_HELP = "a session folder or its session.toml"


def add_verb(subparsers, name: str, *, help: str, description: str, session: bool = False,  # noqa: A002
             out: str | None = None, progress: str | None = None, **kwargs):
    """Add verb ``name`` with the options every verb spells the same way; return its parser.

    ``session``: the positional ``SESSION``. ``out``: the help of ``--out DIR``
    (default None: :func:`default_out` resolves it to ``out/<session name>``).
    ``progress``: the help of ``--progress``.  Other keywords go to ``add_parser`` (``epilog``).
    """
    parser = subparsers.add_parser(name, help=help, description=description, **kwargs)
    if session:
        parser.add_argument("session", type=Path, metavar="SESSION", help=SESSION_HELP)
    if out is not None:
        parser.add_argument("--out", type=Path, default=None, metavar="DIR", help=out)
    if progress is not None:
        add_progress(parser, progress)
    return parser


def add_frame_times(parser) -> None:
    """``--times S ...``: the marker-clock times of the frame-grid figure."""
    parser.add_argument("--times", type=number("time in seconds"), nargs="+", default=None, metavar="S",
                        help="marker-clock times of the frame grid figure (default 0.00 1.17 2.43 3.20, the "
                             "paper's, when the recording spans them, else four frames spread over it)")


def add_progress(parser, help: str = "show progress bars") -> None:  # noqa: A002
    """``--progress``: progress bars even when standard error is not a terminal (None: only on a terminal)."""
    parser.add_argument("--progress", action="store_true", default=None, help=help)


def add_subverbs(subparsers, name: str, *, help: str, description: str):  # noqa: A002
    """Add verb ``name`` whose work is done by sub-verbs (``facevis scan info``); return their subparsers."""
    parser = subparsers.add_parser(name, help=help, description=description)
    return parser.add_subparsers(dest=f"{name}_verb", metavar="SUBVERB", required=True)


def add_marks_option(parser) -> None:
    """``--marks DIR``: the scans' marks from DIR/<scan>.json (the folder of 'facevis marks auto')."""
    parser.add_argument("--marks", type=Path, default=None, metavar="DIR",
                        help="take each scan's feature marks from DIR/<scan>.json where it exists (the folder "
                             "'facevis marks auto' writes) instead of the manifest's")


def session_with_marks(session, args):
    """The session with ``--marks`` applied (:meth:`facevis.io.session.Session.with_marks`)."""
    return session if getattr(args, "marks", None) is None else session.with_marks(args.marks)


def run_inputs(session, *extra) -> list[Path]:
    """Every input of a call on ``session``: the session's files and any extra ones given (None skipped)."""
    return [*session.inputs(), *(Path(p) for p in extra if p is not None)]


def default_out(args, session) -> Path:
    """``--out``, or ``out/<session name>`` (the name is a safe file name, checked by the manifest reader)."""
    return args.out if args.out is not None else Path("out") / session.name


@contextlib.contextmanager
def fold_pictures(session, out):
    """Around a stage that fits: marks that fold the mesh leave their picture in ``out`` and say where it is.

    A :class:`facevis.fit.morph.FoldError` that leaves the block (its staging
    folder already discarded) is drawn as ``out/fit_fold_<scan>.png``
    (:func:`facevis.pipeline.figures.fold_figure`) and re-raised as one line
    that ends with the picture's path.  A successful block removes the
    pictures an earlier failure left there.
    """
    from facevis.errors import InputError
    from facevis.fit.morph import FoldError
    from facevis.pipeline.figures import FOLD_PICTURE

    try:
        yield
    except FoldError as exc:
        try:
            path = fold_figure_of(session, exc, out)
        except Exception as draw:  # noqa: BLE001 - the fold is the error to report; the picture is a help
            raise InputError(f"{exc} (its picture could not be drawn: {type(draw).__name__}: {draw})") from None
        raise InputError(f"{exc}; picture of the marks and the fold: {path}" if path else str(exc)) from None
    for stale in Path(out).glob(FOLD_PICTURE.format(scan="*")):
        stale.unlink(missing_ok=True)


def fold_figure_of(session, exc, out):
    """:func:`facevis.pipeline.figures.fold_figure` (a seam for the tests)."""
    from facevis.pipeline.figures import fold_figure

    return fold_figure(session, exc, out)


def number(kind: str = "number", *, unit: str = "", minimum: float | None = None, maximum: float | None = None,
           positive: bool = False, integer: bool = False, allow_inf: bool = False, allow_auto: bool = False,
           plausible: str | None = None, note: str | None = None):
    """An argparse type for a number option, with a message that says what is expected.

    Parameters
    ----------
    kind : str
        What the value is, for the messages (``"penalty"``, ``"marker frame rate"``).
    unit : str
        The unit written after the numbers of the range (``"mm"``, ``"Hz"``).
    minimum, maximum : float, optional
        The accepted range, both ends included.
    positive : bool
        Only values ``> 0``.
    integer : bool
        A whole number (parsed by :class:`int`: ``1.5`` and ``1e3`` are refused), else a float.
    allow_inf : bool
        ``inf`` and ``-inf`` accepted (never NaN); else only finite values.
    allow_auto : bool
        The word ``auto`` accepted too, returned as the string ``"auto"``.
    plausible : str, optional
        The range is a plausibility limit: a value outside it is called
        "not a plausible <plausible>".
    note : str, optional
        Added in parentheses to the messages (e.g. a limit checked later).

    Examples
    --------
    >>> number("penalty", minimum=0)("0.5")
    0.5
    >>> number("penalty", minimum=0)("-1")
    Traceback (most recent call last):
    ...
    argparse.ArgumentTypeError: '-1' must be a finite penalty >= 0
    """
    import argparse

    def show(v: float) -> str:
        text = str(int(v)) if integer and float(v).is_integer() else f"{v:g}"
        return text + (f" {unit}" if unit else "")

    if minimum is not None and maximum is not None:
        span = f"from {show(minimum)} to {show(maximum)}"
    elif maximum is not None:
        span = f"at most {show(maximum)}"
    elif minimum is not None:
        span = f">= {show(minimum)}"
    else:
        span = f"in {unit}" if unit else ""
    quality = "whole" if integer else "finite" if not allow_inf else ""
    expected = " ".join(w for w in ("a", "positive" if positive else "", quality, kind, span) if w)
    if allow_inf:
        expected += ": a number, -inf or inf"
    if allow_auto:
        expected = f"'auto' or {expected}"
    if note:
        expected += f" ({note})"

    def parse(text: str):
        if allow_auto and text == "auto":
            return "auto"
        try:
            v = int(text) if integer else float(text)
        except ValueError:
            what = "a whole number" if integer else "a number"
            raise argparse.ArgumentTypeError(f"{text!r} is not {what}; expected {expected}") from None
        if math.isnan(v) or (math.isinf(v) and not allow_inf):
            raise argparse.ArgumentTypeError(f"{text!r} must be {expected}")
        if positive and v <= 0:
            raise argparse.ArgumentTypeError(f"{text!r} must be {expected}")
        if (minimum is not None and v < minimum) or (maximum is not None and v > maximum):
            if plausible is not None:
                raise argparse.ArgumentTypeError(f"{text!r}{' ' + unit if unit else ''} is not a plausible "
                                                 f"{plausible}; expected {expected}")
            raise argparse.ArgumentTypeError(f"{text!r} must be {expected}")
        return v

    parse.__name__ = kind
    return parse
