"""Figures of fit quality: heatmaps of the scan-to-mesh distance and their histograms.

:func:`render_fit_heatmaps` draws every scan's face region, seen from the
front, coloured by its signed distance to its fitted mesh on one shared
absolute scale; :func:`plot_fit_histograms` draws the distributions of the
same distances with their statistics.  The measures themselves are in
:mod:`facevis.fit.quality`.  PyVista's plotting and matplotlib are imported
only when a function is called.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import os
from pathlib import Path

import numpy as np

from facevis.errors import InputError
from facevis.files import atomic_path
from facevis.fit.quality import distance_statistics, face_region, scan_to_mesh_distance

__all__ = ["FIGURE_EXTENSIONS", "distance_colormap", "nice_ceil", "plot_fit_histograms", "render_fit_heatmaps"]

log = logging.getLogger(__name__)

#: Extensions :func:`plot_fit_histograms` writes.
FIGURE_EXTENSIONS = (".png", ".pdf", ".svg")


def nice_ceil(value: float) -> float:
    """The smallest of 1, 2, 2.5, 5 times a power of ten that is >= ``value`` (> 0).

    Examples
    --------
    >>> nice_ceil(0.37), nice_ceil(1.0), nice_ceil(1.01), nice_ceil(2.2), nice_ceil(7)
    (0.5, 1.0, 2.0, 2.5, 10.0)
    """
    value = float(value)
    if not math.isfinite(value) or value <= 0:
        raise InputError(f"nice_ceil: expected a positive finite value, got {value}")
    exp = math.floor(math.log10(value))
    for m in (1.0, 2.0, 2.5, 5.0):
        if m * 10.0**exp >= value * (1 - 1e-12):
            return float(f"{m * 10.0**exp:.12g}")
    return float(f"{10.0 ** (exp + 1):.12g}")


def distance_colormap(cmap="coolwarm", *, vmax: float, tolerance: float | None = None,
                      tolerance_color="lightgrey", n_colors: int = 256):
    """A diverging colour map over ``[-vmax, vmax]`` with an optional neutral tolerance band.

    Parameters
    ----------
    cmap : str or matplotlib.colors.Colormap
        The diverging map.
    vmax : float
        Half the range (mm); the map spans ``[-vmax, vmax]``.
    tolerance : float, optional
        Colours whose level centre has ``|d| <= tolerance`` become
        ``tolerance_color``.
    tolerance_color : color
        Any matplotlib colour.
    n_colors : int
        Number of levels.

    Returns
    -------
    matplotlib.colors.ListedColormap
    """
    import matplotlib as mpl
    from matplotlib.colors import ListedColormap, to_rgba

    base = mpl.colormaps[cmap] if isinstance(cmap, str) else cmap
    centres = (np.arange(n_colors) + 0.5) / n_colors                 # in [0, 1]
    colors = base(centres)
    if tolerance is not None:
        if not 0 < tolerance < vmax:
            raise InputError(f"tolerance must be > 0 and below the colour scale's {vmax:g} mm, got {tolerance:g}")
        band = np.abs((2.0 * centres - 1.0) * vmax) <= tolerance
        colors[band] = to_rgba(tolerance_color)
    return ListedColormap(colors, name=f"{getattr(base, 'name', 'cmap')}_distance")


def _heatmap_tiles(items):
    """Per item: label, the face-region scan mesh with ``signed_distance``, the distances."""
    from facevis.io.scans import scan_to_mesh

    tiles = []
    for item in items:
        try:
            label, scan, fitted = item
        except (TypeError, ValueError):
            raise InputError("render_fit_heatmaps: items must be (label, scan, fitted mesh) triples") from None
        region = face_region(scan, fitted)
        if not region.any():
            raise InputError(f"{label}: empty face region: no valid scan sample lies inside the fitted mesh "
                             f"in (theta, height)")
        radius = np.where(region, np.asarray(scan.radius, dtype=np.float64), np.nan)
        masked = dataclasses.replace(scan, radius=radius)
        mesh = scan_to_mesh(masked)
        d = scan_to_mesh_distance(mesh.points, fitted)
        for name in ("rgb",):
            if name in mesh.point_data:
                del mesh.point_data[name]
        mesh.point_data["signed_distance"] = d
        tiles.append((str(label), mesh, d))
    return tiles


def render_fit_heatmaps(items, path: str | os.PathLike | None = None, *, vmax: float | None = None,
                        tolerance: float | None = None, cmap="coolwarm", ncols: int = 4,
                        tile_size: tuple[int, int] = (360, 440), title: str | None = None,
                        background=(0.74, 0.77, 0.82), above_color="darkred", below_color="darkblue",
                        tolerance_color="lightgrey", bar_height: int = 170) -> np.ndarray:
    """Render scans coloured by their signed distance to their fitted meshes, in one labelled grid.

    Every tile shows one scan's face region (:func:`facevis.fit.quality.face_region`)
    as a surface seen from the front (the view of
    :func:`facevis.render.scans.render_scan_grid`: from +z, up +y, 20 degrees;
    one distance for all tiles, so sizes compare, fitted so that the
    largest face region fills its tile), coloured by :func:`facevis.fit.quality.scan_to_mesh_distance`:
    positive (warm) where the scan lies outside the fitted mesh, negative
    (cool) where it lies inside.  All tiles share one absolute colour scale,
    drawn once as a colour bar under the grid.

    Parameters
    ----------
    items : sequence of (str, CylindricalScan, pyvista.PolyData)
        Label, scan and fitted mesh of every tile.  The label is printed
        with the tile's RMS distance.
    path : str or os.PathLike, optional
        Also save the picture here as PNG (atomically).
    vmax : float, optional
        The colour scale is ``[-vmax, vmax]`` mm.  Default: the 99th
        percentile of ``|d|`` over all tiles, rounded up by :func:`nice_ceil`.
    tolerance : float, optional
        Distances with ``|d| <= tolerance`` mm are drawn in
        ``tolerance_color`` (stated under the colour bar).
    cmap : str or matplotlib.colors.Colormap
        A diverging colour map.
    ncols : int
        Tiles per row.
    tile_size : tuple of int
        ``(width, height)`` of one tile in pixels.
    title : str, optional
        A line of text across the bottom strip.
    background : color
        Tile background.
    above_color, below_color : color
        Colours of distances above ``vmax`` and below ``-vmax``.
    tolerance_color : color
        Colour of the tolerance band.
    bar_height : int
        Height in pixels of the strip under the tiles that holds the colour bar.

    Returns
    -------
    ndarray, shape (height, width, 3), uint8
        The picture, top row first: ``ncols * tile_size[0]`` wide,
        ``nrows * tile_size[1] + bar_height`` high.

    Raises
    ------
    InputError
        No items, a face region without samples, or a tolerance outside
        ``(0, vmax)``.
    """
    import pyvista as pv

    from facevis.render.offscreen import ensure_offscreen
    from facevis.render.scans import _front_camera, add_horizontal_colorbar, write_png

    items = list(items)
    if not items:
        raise InputError("render_fit_heatmaps: nothing to render")
    ncols = max(1, min(int(ncols), len(items)))
    tiles = _heatmap_tiles(items)
    all_abs = np.abs(np.concatenate([d for _, _, d in tiles]))
    if vmax is None:
        p99 = float(np.percentile(all_abs, 99.0))
        vmax = nice_ceil(p99) if p99 > 0 else (nice_ceil(2 * tolerance) if tolerance else 0.1)
        if tolerance is not None and vmax <= tolerance:
            vmax = nice_ceil(2 * tolerance)
    vmax = float(vmax)
    if not vmax > 0:
        raise InputError(f"render_fit_heatmaps: vmax must be positive, got {vmax}")
    n_colors = 256
    lut = distance_colormap(cmap, vmax=vmax, tolerance=tolerance, tolerance_color=tolerance_color, n_colors=n_colors)

    nrows = -(-len(tiles) // ncols)
    tw, th = int(tile_size[0]), int(tile_size[1])
    size = [tw * ncols, th * nrows + int(bar_height)]
    bounds = np.array([m.bounds for _, m, _ in tiles], dtype=float)
    union = (bounds[:, 0].min(), bounds[:, 1].max(), bounds[:, 2].min(), bounds[:, 3].max(),
             bounds[:, 4].min(), bounds[:, 5].max())

    ensure_offscreen()
    theme = pv.themes.Theme()
    theme.multi_samples = 0
    plotter = pv.Plotter(off_screen=True, window_size=size, shape=(nrows + 1, ncols), theme=theme,
                         row_weights=[th] * nrows + [int(bar_height)], groups=[(nrows, np.s_[:])], border=False)
    try:
        mapper = None
        for k, (label, mesh, d) in enumerate(tiles):
            plotter.subplot(k // ncols, k % ncols)
            plotter.set_background(background, all_renderers=False)
            actor = plotter.add_mesh(mesh, scalars="signed_distance", cmap=lut, clim=[-vmax, vmax], n_colors=n_colors,
                                     above_color=above_color, below_color=below_color, show_scalar_bar=False,
                                     smooth_shading=True, ambient=0.35, diffuse=0.7, specular=0.0)
            mapper = mapper or actor.mapper
            rms = float(np.sqrt(np.mean(d * d)))
            plotter.add_text(f"{label}   RMS {rms:.2f} mm", position="upper_left", font_size=11, color="black")
            _front_camera(plotter, union, (tw, th))
        for k in range(len(tiles), nrows * ncols):               # empty tiles keep the background
            plotter.subplot(k // ncols, k % ncols)
            plotter.set_background(background, all_renderers=False)
        plotter.subplot(nrows, 0)
        plotter.set_background("white", all_renderers=False)
        bar_title = "signed distance, scan to fitted mesh (mm)"
        add_horizontal_colorbar(plotter, mapper, title=bar_title, n_labels=5 if size[0] >= 600 else 3, fmt="%+.2f",
                                position_x=0.2, position_y=0.4, width=0.6,
                                below_label=f"< {-vmax:g}", above_label=f"> {vmax:g}")
        note = "warm: scan in front, cool: behind the mesh"
        if tolerance is not None:
            note += f"\ngrey: within \u00b1{tolerance:g} mm (tolerance)"
        plotter.add_text(note, position=(8, 6), font_size=8, color="dimgray")
        if title:
            plotter.add_text(title, position="upper_left", font_size=9, color="black")
        image = np.asarray(plotter.screenshot(return_img=True))[:, :, :3].copy()
    finally:
        plotter.close()
    if path is not None:
        write_png(image, path)
    log.debug("fit heatmaps: %d tiles, scale +-%g mm", len(tiles), vmax)
    return image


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
        :func:`render_fit_heatmaps` (the 99th percentile of ``|d|``, rounded
        up).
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
        Resolution of a PNG (at least 150).

    Returns
    -------
    pathlib.Path
        ``path``.

    Raises
    ------
    InputError
        No data, an empty distance array, or an unknown extension.

    Examples
    --------
    >>> import numpy as np, tempfile, pathlib
    >>> d = {"neutral": np.random.default_rng(0).normal(0.0, 0.2, 1000)}
    >>> plot_fit_histograms(d, pathlib.Path(tempfile.mkdtemp()) / "h.png").suffix
    '.png'
    """
    from matplotlib.figure import Figure

    path = Path(path)
    ext = path.suffix.lower()
    if ext not in FIGURE_EXTENSIONS:
        raise InputError(f"{path}: unknown figure extension {path.suffix!r}; expected one of "
                         f"{', '.join(FIGURE_EXTENSIONS)}")
    if not distances:
        raise InputError("plot_fit_histograms: no distances to plot")
    data = {}
    for label, d in distances.items():
        d = np.asarray(d, dtype=np.float64).ravel()
        d = d[np.isfinite(d)]
        if d.size == 0:
            raise InputError(f"plot_fit_histograms: {label}: no finite distances")
        data[str(label)] = d
    if vmax is None:
        p99 = float(np.percentile(np.abs(np.concatenate(list(data.values()))), 99.0))
        vmax = nice_ceil(p99) if p99 > 0 else 0.1
    vmax = float(vmax)
    if tolerance is not None and not 0 < tolerance < vmax:
        raise InputError(f"tolerance must be > 0 and below the scale's {vmax:g} mm, got {tolerance:g}")
    dpi = max(int(dpi), 150)
    lut = distance_colormap(cmap, vmax=vmax, tolerance=tolerance, n_colors=256)

    n = len(data)
    ncols = max(1, min(int(ncols), n))
    nrows = -(-n // ncols)
    fig = Figure(figsize=(3.1 * ncols, 2.5 * nrows + (0.4 if title else 0.0)), layout="constrained")
    axes = fig.subplots(nrows, ncols, sharex=True, squeeze=False)
    edges = np.linspace(-vmax, vmax, int(bins) + 1)
    centres = 0.5 * (edges[:-1] + edges[1:])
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
        ax.set_title(label, fontsize=9)
        ax.set_xlim(-vmax, vmax)
        ax.tick_params(labelsize=7)
        if k % ncols == 0:
            ax.set_ylabel("samples", fontsize=8)
        if k // ncols == nrows - 1 or k + ncols >= n:
            ax.set_xlabel("signed distance (mm)", fontsize=8)
            ax.tick_params(labelbottom=True)
    for k in range(n, nrows * ncols):
        axes[k // ncols][k % ncols].set_visible(False)
    if title:
        fig.suptitle(title, fontsize=10)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format=ext[1:], dpi=dpi)
    log.debug("wrote %s (%d panels)", path, n)
    return path
