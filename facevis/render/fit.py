"""Heatmaps of fit quality: every scan's face region coloured by its signed distance to its fitted mesh.

:func:`render_fit_heatmaps` draws every scan's face region, seen from the
front in the scan frame, coloured by its signed distance to its fitted mesh
on one shared absolute scale; :func:`fit_heatmap_mesh` is one such tile as
a mesh (the viewer shows it in 3-D).  The histograms of the same distances
are :func:`facevis.figures.fit.plot_fit_histograms`; the measures themselves
are in :mod:`facevis.fit.quality`.  PyVista's plotting is imported only
when a function is called.
"""

from __future__ import annotations

import dataclasses
import logging
import os

import numpy as np

from facevis.errors import InputError
from facevis.fit.quality import face_region, scan_to_mesh_distance
from facevis.render.colors import distance_colormap, nice_ceil
from facevis.render.scene import add_horizontal_colorbar, front_camera, plotter, screenshot, write_png

__all__ = ["fit_heatmap_mesh", "render_fit_heatmaps"]

log = logging.getLogger(__name__)


def fit_heatmap_mesh(scan, fitted, *, label: str = "scan"):
    """The face region of a scan as a mesh with point array ``signed_distance``, and those distances.

    Parameters
    ----------
    scan : CylindricalScan
        The scan.
    fitted : pyvista.PolyData
        Its fitted mesh (with the generic mesh's ``theta`` and ``height`` point data).
    label : str
        Names the scan in the error.

    Returns
    -------
    mesh : pyvista.PolyData
        The scan's samples inside the fitted mesh's (theta, height) outline
        (:func:`facevis.fit.quality.face_region`), without colours, with
        ``signed_distance`` (mm, positive outside the mesh).
    distances : ndarray, shape (mesh.n_points,)
        :func:`facevis.fit.quality.scan_to_mesh_distance` of its points.

    Raises
    ------
    InputError
        No valid sample lies in the face region.
    """
    from facevis.io.scans import scan_to_mesh

    region = face_region(scan, fitted)
    if not region.any():
        raise InputError(f"{label}: empty face region: no valid scan sample lies inside the fitted mesh "
                         f"in (theta, height)")
    radius = np.where(region, np.asarray(scan.radius, dtype=np.float64), np.nan)
    mesh = scan_to_mesh(dataclasses.replace(scan, radius=radius))
    d = scan_to_mesh_distance(mesh.points, fitted)
    if "rgb" in mesh.point_data:
        del mesh.point_data["rgb"]
    mesh.point_data["signed_distance"] = d
    return mesh, d


def _heatmap_tiles(items):
    """Per item: label, the face-region scan mesh with ``signed_distance``, the distances."""
    tiles = []
    for item in items:
        try:
            label, scan, fitted = item
        except (TypeError, ValueError):
            raise InputError("render_fit_heatmaps: items must be (label, scan, fitted mesh) triples") from None
        tiles.append((str(label), *fit_heatmap_mesh(scan, fitted, label=str(label))))
    return tiles


def render_fit_heatmaps(items, path: str | os.PathLike | None = None, *, vmax: float | None = None,
                        tolerance: float | None = None, cmap="coolwarm", ncols: int = 4,
                        tile_size: tuple[int, int] = (360, 440), title: str | None = None,
                        background=(0.74, 0.77, 0.82), above_color="darkred", below_color="darkblue",
                        tolerance_color="lightgrey", bar_height: int = 170) -> np.ndarray:
    """Render scans coloured by their signed distance to their fitted meshes, in one labelled grid.

    Every tile shows one scan's face region (:func:`facevis.fit.quality.face_region`)
    as a surface seen from the front (the view of
    :func:`facevis.render.scans.render_scan_grid`, :func:`facevis.render.scene.front_camera`
    in the scan frame: from +z, up +y, 20 degrees;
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
        percentile of ``|d|`` over all tiles, rounded up by
        :func:`facevis.render.colors.nice_ceil`.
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

    p = plotter(size, shape=(nrows + 1, ncols), row_weights=[th] * nrows + [int(bar_height)],
                groups=[(nrows, np.s_[:])])
    try:
        mapper = None
        for k, (label, mesh, d) in enumerate(tiles):
            p.subplot(k // ncols, k % ncols)
            p.set_background(background, all_renderers=False)
            actor = p.add_mesh(mesh, scalars="signed_distance", cmap=lut, clim=[-vmax, vmax], n_colors=n_colors,
                               above_color=above_color, below_color=below_color, show_scalar_bar=False,
                               smooth_shading=True, ambient=0.35, diffuse=0.7, specular=0.0)
            mapper = mapper or actor.mapper
            rms = float(np.sqrt(np.mean(d * d)))
            p.add_text(f"{label}   RMS {rms:.2f} mm", position="upper_left", font_size=11, color="black")
            front_camera(p, union, (tw, th))
        for k in range(len(tiles), nrows * ncols):               # empty tiles keep the background
            p.subplot(k // ncols, k % ncols)
            p.set_background(background, all_renderers=False)
        p.subplot(nrows, 0)
        p.set_background("white", all_renderers=False)
        bar_title = "signed distance, scan to fitted mesh (mm)"
        add_horizontal_colorbar(p, mapper, title=bar_title, n_labels=5 if size[0] >= 600 else 3, fmt="%+.2f",
                                position_x=0.2, position_y=0.4, width=0.6,
                                below_label=f"< {-vmax:g}", above_label=f"> {vmax:g}")
        note = "warm: scan in front, cool: behind the mesh"
        if tolerance is not None:
            note += f"\ngrey: within \u00b1{tolerance:g} mm (tolerance)"
        p.add_text(note, position=(8, 6), font_size=8, color="dimgray")
        if title:
            p.add_text(title, position="upper_left", font_size=9, color="black")
        image = screenshot(p)
    finally:
        p.close()
    if path is not None:
        write_png(image, path)
    log.debug("fit heatmaps: %d tiles, scale +-%g mm", len(tiles), vmax)
    return image
