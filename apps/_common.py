"""What the verbs share: the output folder of a call, checked before any work and written through a staging folder."""

from __future__ import annotations

import contextlib
import math
from pathlib import Path


def run_inputs(session, *extra) -> list[Path]:
    """Every input of a call on ``session``: the session's files and any extra ones given (None skipped)."""
    return [*session.inputs(), *(Path(p) for p in extra if p is not None)]


@contextlib.contextmanager
def staged_output(out: Path, inputs):
    """Check ``out`` (a folder that holds no input, writable) and yield a staging folder inside it.

    The call writes everything into the staging folder; its entries replace
    those of ``out`` only when the call succeeds.  A failed or interrupted
    call leaves ``out`` as it was, and no folder where there was none.
    """
    from facevis._atomic import staged_folder

    with staged_folder(out, inputs=inputs) as stage:
        yield stage


def default_out(args, session) -> Path:
    """``--out``, or ``out/<session name>`` (the name is a safe file name, checked by the manifest reader)."""
    return args.out if args.out is not None else Path("out") / session.name


def finite(kind: str = "number", *, minimum: float | None = None, positive: bool = False):
    """An argparse type: a finite float, optionally ``>= minimum`` or ``> 0``."""
    import argparse

    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
        if not math.isfinite(v):
            raise argparse.ArgumentTypeError(f"{text!r}: expected a finite {kind}")
        if positive and v <= 0:
            raise argparse.ArgumentTypeError(f"{text!r}: expected a {kind} > 0")
        if minimum is not None and v < minimum:
            raise argparse.ArgumentTypeError(f"{text!r}: expected a {kind} >= {minimum:g}")
        return v

    parse.__name__ = kind
    return parse


def bound(text: str) -> float:
    """An argparse type for a weight bound: a number, or -inf / inf; never NaN."""
    import argparse

    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if math.isnan(v):
        raise argparse.ArgumentTypeError(f"{text!r}: a bound must be a number, -inf or inf")
    return v
