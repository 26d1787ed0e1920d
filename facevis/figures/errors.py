"""Figures of error fields: the estimated error against the true error per vertex, with their correlation.

:func:`plot_error_scatter` is the scatter plot beside the heatmaps of
:mod:`facevis.render.errors` (the estimate, the held-out estimate and the
truth on one scale), in the style of :mod:`facevis.figures.style`.
matplotlib is imported only when the function is called.
"""

from __future__ import annotations

import logging
import os

import numpy as np

from facevis.evaluation.fields import field_correlation
from facevis.figures.style import OKABE_ITO, check_dpi, check_figure_path, figure_style, new_figure, save_figure

__all__ = ["plot_error_scatter"]

log = logging.getLogger(__name__)


def plot_error_scatter(estimate, truth, path: str | os.PathLike, *, held_out=None, dpi: int = 300,
                       title: str | None = None, max_points: int = 20000) -> dict:
    """Scatter plot of an estimated error field against the true error per vertex, with the correlation.

    Parameters
    ----------
    estimate, truth : array_like, same shape
        Per-vertex errors (mm), any shape (e.g. pooled over frames); pairs
        with a NaN are left out.
    path : str or os.PathLike
        ``.png`` (at ``dpi``), ``.pdf`` or ``.svg``; written atomically.
    held_out : array_like, optional
        The held-out estimate, plotted beside the estimate.
    dpi : int
        PNG resolution.
    title : str, optional
        Figure title.
    max_points : int
        At most this many points are drawn per panel (an even subsample);
        the correlation uses all pairs.

    Returns
    -------
    dict
        ``estimate`` (and ``held_out``): :func:`facevis.evaluation.fields.field_correlation`.

    Raises
    ------
    InputError
        An unknown extension or a bad dpi.

    Examples
    --------
    >>> import numpy as np, tempfile, pathlib
    >>> rng = np.random.default_rng(0)
    >>> truth = rng.random(500)
    >>> r = plot_error_scatter(truth + 0.1 * rng.random(500), truth, pathlib.Path(tempfile.mkdtemp()) / "s.png")
    >>> r["estimate"]["pearson"] > 0.9
    True
    """
    who = "plot_error_scatter"
    path = check_figure_path(path, who)
    dpi = check_dpi(dpi, who)
    panels = {"estimate": np.asarray(estimate, dtype=np.float64)}
    if held_out is not None:
        panels["held_out"] = np.asarray(held_out, dtype=np.float64)
    t = np.asarray(truth, dtype=np.float64)
    stats = {k: field_correlation(v, t) for k, v in panels.items()}
    with figure_style():
        fig = new_figure((3.3 * len(panels), 3.3 + (0.3 if title else 0.0)))
        axes = fig.subplots(1, len(panels), squeeze=False)[0]
        top = 0.0
        for ax, (key, v) in zip(axes, panels.items()):
            a, b = v.ravel(), t.ravel()
            ok = np.isfinite(a) & np.isfinite(b)
            a, b = a[ok], b[ok]
            if a.size > max_points:
                pick = np.linspace(0, a.size - 1, max_points).astype(int)
                a, b = a[pick], b[pick]
            top = max(top, float(np.percentile(np.concatenate([a, b]), 99.5)) if a.size else 0.0)
            ax.scatter(a, b, s=2, alpha=0.25, color=OKABE_ITO[0], edgecolors="none", rasterized=True)
            s = stats[key]
            ax.text(0.03, 0.97, f"Pearson r = {s['pearson']:.2f}\nSpearman = {s['spearman']:.2f}\nn = {s['n']}",
                    transform=ax.transAxes, ha="left", va="top", fontsize=7,
                    bbox={"boxstyle": "round,pad=0.3", "fc": "white", "ec": "0.8", "alpha": 0.9})
            ax.set_xlabel(("held-out estimate" if key == "held_out" else "estimate") + " (mm)")
            ax.set_ylabel("true error (mm)")
        top = top if top > 0 else 1.0
        for ax in axes:
            ax.plot([0, top], [0, top], color="0.4", lw=0.6, ls="--")
            ax.set_xlim(0, top)
            ax.set_ylim(0, top)
            ax.set_aspect("equal")
        if title:
            fig.suptitle(title, fontsize=9)
        save_figure(fig, path, dpi, who=who)
    log.debug("wrote %s", path)
    return stats
