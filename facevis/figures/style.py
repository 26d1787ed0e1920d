"""The one style of every matplotlib figure of facevis, its checks and its one way to a file.

Every figure is drawn inside :func:`figure_style` (:data:`STYLE`: small
sans-serif fonts, thin lines, a light grid, the colour-blind safe
:data:`OKABE_ITO` cycle) on a :func:`new_figure` (an Agg canvas: the pyplot
state and the user's backend are left alone), :data:`WIDTH_IN` wide when it
spans a page, and written by :func:`save_figure`: atomically, PNG at the
given dpi, PDF or SVG when the extension says so (:data:`FIGURE_EXTENSIONS`).
A figure function checks its path and dpi (:func:`check_figure_path`,
:func:`check_dpi`) before it draws, so bad input writes nothing.

matplotlib is imported only when a function is called.
"""

from __future__ import annotations

import contextlib
import logging
import os
from collections.abc import Iterator
from pathlib import Path

from facevis.errors import InputError
from facevis.files import atomic_path

__all__ = ["FIGURE_EXTENSIONS", "MIN_DPI", "OKABE_ITO", "STYLE", "WIDTH_IN", "check_dpi", "check_figure_path",
           "figure_style", "new_figure", "save_figure", "time_axis"]

log = logging.getLogger(__name__)

#: Extensions every figure function writes (the format follows the extension).
FIGURE_EXTENSIONS = (".png", ".pdf", ".svg")

#: The width (inches) of a figure that spans the two columns of a paper.
WIDTH_IN = 7.0

#: The lowest resolution :func:`check_dpi` accepts.
MIN_DPI = 50

#: The Okabe-Ito palette (Okabe & Ito 2008), distinguishable with every common colour-vision deficiency.
OKABE_ITO = ("#0072B2", "#D55E00", "#009E73", "#CC79A7", "#E69F00", "#56B4E9", "#000000", "#F0E442")

#: matplotlib rc settings shared by every figure (see :func:`figure_style`).
STYLE = {
    "font.family": "sans-serif",
    "font.size": 8.0,
    "axes.titlesize": 9.0,
    "axes.labelsize": 8.0,
    "xtick.labelsize": 7.0,
    "ytick.labelsize": 7.0,
    "legend.fontsize": 7.0,
    "figure.titlesize": 10.0,
    "lines.linewidth": 1.0,
    "axes.linewidth": 0.6,
    "xtick.major.width": 0.6,
    "ytick.major.width": 0.6,
    "xtick.major.size": 2.5,
    "ytick.major.size": 2.5,
    "axes.grid": True,
    "grid.color": "0.88",
    "grid.linewidth": 0.5,
    "grid.linestyle": "-",
    "axes.axisbelow": True,
    "axes.spines.top": False,
    "axes.spines.right": False,
    "legend.frameon": False,
    "image.cmap": "viridis",
    "savefig.facecolor": "white",
    "figure.facecolor": "white",
    "svg.fonttype": "none",
    "pdf.fonttype": 42,
}


@contextlib.contextmanager
def figure_style() -> Iterator[None]:
    """Context in which matplotlib uses :data:`STYLE` and the Okabe-Ito colour cycle.

    The cycle runs through the eight colours with solid lines, then again
    dashed, so up to 16 lines stay distinct.  The global rc settings are
    restored on exit.
    """
    import matplotlib as mpl
    from cycler import cycler

    rc = dict(STYLE)
    rc["axes.prop_cycle"] = cycler(linestyle=["-", "--"]) * cycler(color=list(OKABE_ITO))
    with mpl.rc_context(rc):
        yield


def check_figure_path(path: str | os.PathLike, who: str) -> Path:
    """``path`` as a Path when its extension is one of :data:`FIGURE_EXTENSIONS` (any case).

    Raises
    ------
    InputError
        Another extension (the message starts with ``who``).
    """
    path = Path(path)
    if path.suffix.lower() not in FIGURE_EXTENSIONS:
        raise InputError(f"{who}: {path}: unknown figure extension {path.suffix!r}; expected one of "
                         f"{', '.join(FIGURE_EXTENSIONS)}")
    return path


def check_dpi(dpi, who: str) -> int:
    """``dpi`` as an int of at least :data:`MIN_DPI`.

    Raises
    ------
    InputError
        Not an integer, or below :data:`MIN_DPI`.
    """
    try:
        value = int(dpi)
    except (TypeError, ValueError):
        raise InputError(f"{who}: dpi must be an integer, got {dpi!r}") from None
    if value < MIN_DPI:
        raise InputError(f"{who}: dpi must be at least {MIN_DPI}, got {value}")
    return value


def new_figure(size: tuple[float, float], *, layout: str | None = "constrained"):
    """A matplotlib Figure of ``size`` inches on an Agg canvas (no pyplot, no global backend change).

    Draw it inside :func:`figure_style` (the rc settings apply to what is
    drawn while the context is active).
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=size, layout=layout)
    FigureCanvasAgg(fig)
    return fig


def save_figure(fig, path: str | os.PathLike, dpi: int, *, who: str = "save_figure") -> Path:
    """Write ``fig`` to ``path`` atomically, in the format of its extension (PNG at ``dpi``).

    Parameters
    ----------
    fig : matplotlib.figure.Figure
    path : str or os.PathLike
        ``.png``, ``.pdf`` or ``.svg``; an existing file is replaced only
        once the new one is complete.
    dpi : int
        Resolution of a PNG (and of raster parts of a PDF/SVG).
    who : str
        Names the caller in the errors.

    Returns
    -------
    pathlib.Path
        ``path``.

    Raises
    ------
    InputError
        An unknown extension or a bad dpi (:func:`check_figure_path`, :func:`check_dpi`).
    """
    path = check_figure_path(path, who)
    dpi = check_dpi(dpi, who)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format=path.suffix.lower()[1:], dpi=dpi)
    log.debug("wrote %s", path)
    return path


def time_axis(ax, t0: float, t1: float, *, label: bool = True) -> None:
    """A time axis from ``t0`` to ``t1`` seconds (marker clock), labelled ``time (s)``."""
    ax.set_xlim(t0, t1)
    if label:
        ax.set_xlabel("time (s)")
