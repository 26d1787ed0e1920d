"""Progress bars for long work (tqdm), silent when not on a terminal unless asked."""

from __future__ import annotations

import sys

from tqdm.auto import tqdm

__all__ = ["progress"]


def progress(iterable=None, *, total=None, desc=None, enable=None, unit="it"):
    """Wrap ``iterable`` in a progress bar.

    ``enable=None`` shows the bar only when standard error is a terminal, so
    logs and CI output stay clean; ``True`` or ``False`` force it.
    """
    if enable is None:
        enable = sys.stderr.isatty()
    return tqdm(iterable, total=total, desc=desc, disable=not enable, unit=unit,
                leave=False, dynamic_ncols=True)
