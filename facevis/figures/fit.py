"""Figures of fit quality: histograms of the scan-to-mesh distances, with their statistics.

:func:`plot_fit_histograms` draws the distributions of the signed
distances that :func:`facevis.render.fit.render_fit_heatmaps` colours the
scans by, one small panel per scan, in the colours of the heatmaps and the
style of :mod:`facevis.figures.style`.  The measures themselves are in
:mod:`facevis.fit.quality`.  matplotlib is imported only when the function
is called.
"""

from __future__ import annotations

import logging
import os
from pathlib import Path

import numpy as np

from facevis.errors import InputError
from facevis.figures.style import check_dpi, check_figure_path, figure_style, new_figure, save_figure
from facevis.fit.quality import distance_statistics
from facevis.render.colors import distance_colormap, nice_ceil

__all__ = ["plot_fit_histograms"]

log = logging.getLogger(__name__)


def plot_fit_histograms(distances: dict, path: str | os.PathLike, *, vmax: float | None = None, bins: int = 61,
                        ncols: int = 4, cmap="coolwarm", tolerance: float | None = None, title: str | None = None,
                        dpi: int = 200) -> Path:
    """Histograms of signed scan-to-mesh distances, one small panel per scan, with their statistics.

    Parameters
    ----------
    distances : dict of str to array_like
        Label -> signed distances (mm), e.g. of
        :func:`facevis.fit.quality.scan_to_mesh_distance` over the face region.
    path : str or os.PathLike
        ``.png`` (at ``dpi``), ``.pdf`` or ``.svg``; written atomically.
    vmax : float, optional
        All panels span ``[-vmax, vmax]`` mm; values beyond go to the end
        bins and are counted in the panel.  Default: as
        :func:`facevis.render.fit.render_fit_heatmaps` (the 99th percentile
        of ``|d|``, rounded up by :func:`facevis.render.colors.nice_ceil`).
    bins : int
        Bins per panel.
    ncols : int
        Panels per row.
    cmap : str or matplotlib.colors.Colormap
        Bars are coloured like the heatmaps.
    tolerance : float, optional
        The neutral band of the heatmaps, shaded in the panels.
    title : str, optional
        A figure title.
    dpi : int
        Resolution of a PNG.

    Returns
    -------
    pathlib.Path
        ``path``.

    Raises
    ------
    InputError
        No data, an empty distance array, a tolerance outside ``(0, vmax)``,
        a bad dpi or an unknown extension.

    Examples
    --------
    >>> import numpy as np, tempfile, pathlib
    >>> d = {"neutral": np.random.default_rng(0).normal(0.0, 0.2, 1000)}
    >>> plot_fit_histograms(d, pathlib.Path(tempfile.mkdtemp()) / "h.png").suffix
    '.png'
    """
    who = "plot_fit_histograms"
    path = check_figure_path(path, who)
    dpi = check_dpi(dpi, who)
    if not distances:
        raise InputError(f"{who}: no distances to plot")
    data = {}
    for label, d in distances.items():
        d = np.asarray(d, dtype=np.float64).ravel()
        d = d[np.isfinite(d)]
        if d.size == 0:
            raise InputError(f"{who}: {label}: no finite distances")
        data[str(label)] = d
    if vmax is None:
        p99 = float(np.percentile(np.abs(np.concatenate(list(data.values()))), 99.0))
        vmax = nice_ceil(p99) if p99 > 0 else 0.1
    vmax = float(vmax)
    if tolerance is not None and not 0 < tolerance < vmax:
        raise InputError(f"tolerance must be > 0 and below the scale's {vmax:g} mm, got {tolerance:g}")
    lut = distance_colormap(cmap, vmax=vmax, tolerance=tolerance, n_colors=256)

    n = len(data)
    ncols = max(1, min(int(ncols), n))
    nrows = -(-n // ncols)
    edges = np.linspace(-vmax, vmax, int(bins) + 1)
    centres = 0.5 * (edges[:-1] + edges[1:])
    with figure_style():
        fig = new_figure((3.1 * ncols, 2.5 * nrows + (0.4 if title else 0.0)))
        axes = fig.subplots(nrows, ncols, sharex=True, squeeze=False)
        for k, (label, d) in enumerate(data.items()):
            ax = axes[k // ncols][k % ncols]
            counts, _ = np.histogram(np.clip(d, -vmax, vmax), bins=edges)
            ax.bar(centres, counts, width=np.diff(edges), color=lut((centres + vmax) / (2 * vmax)),
                   edgecolor="none", align="center")
            ax.axvline(0.0, color="0.25", lw=0.5, ls=":")
            if tolerance is not None:
                ax.axvspan(-tolerance, tolerance, color="0.5", alpha=0.12, lw=0)
            s = distance_statistics(d)
            beyond = int(np.count_nonzero(np.abs(d) > vmax))
            text = (f"RMS {s['rms']:.3f} mm\nmean {s['mean']:+.3f}\np95 |d| {s['p95']:.3f}\n"
                    f"max |d| {s['max']:.3f}\nn = {s['n_samples']}")
            if beyond:
                text += f"\n{beyond} beyond $\\pm${vmax:g}"
            ax.text(0.98, 0.96, text, transform=ax.transAxes, ha="right", va="top", fontsize=7,
                    bbox={"boxstyle": "round,pad=0.3", "fc": "white", "ec": "0.8", "alpha": 0.9})
            ax.set_title(label)
            ax.set_xlim(-vmax, vmax)
            if k % ncols == 0:
                ax.set_ylabel("samples")
            if k // ncols == nrows - 1 or k + ncols >= n:
                ax.set_xlabel("signed distance (mm)")
                ax.tick_params(labelbottom=True)
        for k in range(n, nrows * ncols):
            axes[k // ncols][k % ncols].set_visible(False)
        if title:
            fig.suptitle(title)
        save_figure(fig, path, dpi, who=who)
    log.debug("wrote %s (%d panels)", path, n)
    return path
