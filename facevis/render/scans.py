"""Off-screen rendering of scan meshes (imports PyVista's plotting only when called).

Headless machines need ``VTK_DEFAULT_OPENGL_WINDOW=vtkEGLRenderWindow`` in
the environment before the first render.
"""

from __future__ import annotations

import logging
import os
from pathlib import Path

import numpy as np

from facevis.errors import InputError
from facevis.files import atomic_path
from facevis.render.offscreen import ensure_offscreen

__all__ = ["add_horizontal_colorbar", "render_front", "render_scan_grid", "write_png"]

log = logging.getLogger(__name__)


def render_front(mesh, *, texture: np.ndarray | None = None, window_size: tuple[int, int] = (480, 600),
                 background="white", zoom: float = 1.0, path: str | os.PathLike | None = None) -> np.ndarray:
    """Render a scan mesh from the front, off screen.

    The camera sits on the +z axis looking along -z at the centre of the
    mesh's bounds, up +y (the face of :mod:`facevis.conventions` looks
    toward it), with a perspective view of 20 degrees.

    Parameters
    ----------
    mesh : pyvista.PolyData
        A mesh of :func:`facevis.io.scans.scan_to_mesh`.
    texture : ndarray, shape (nlg, nlt, 3), uint8, optional
        A grid texture (``texture[lg, lt]``) mapped through the mesh's
        texture coordinates.  Without it the mesh's ``rgb`` point data
        colours it when present, else it is plain grey.
    window_size : tuple of int
        ``(width, height)`` in pixels.
    background : color
        Any PyVista colour.
    zoom : float
        Camera zoom after fitting the mesh in the view.
    path : str or os.PathLike, optional
        Also save the picture here as PNG (atomically).

    Returns
    -------
    ndarray, shape (height, width, 3), uint8
        The picture, top row first.
    """
    import pyvista as pv

    ensure_offscreen()
    if mesh.n_points == 0:
        raise InputError("render_front: the mesh has no points")
    plotter = pv.Plotter(off_screen=True, window_size=list(window_size))
    try:
        plotter.set_background(background)
        _add_scan_mesh(plotter, mesh, texture)
        _front_camera(plotter, mesh.bounds, window_size, zoom)
        image = np.asarray(plotter.screenshot(return_img=True))[:, :, :3].copy()
    finally:
        plotter.close()
    if path is not None:
        write_png(image, path)
    return image


def _add_scan_mesh(plotter, mesh, texture=None):
    """Add a scan mesh: textured when a grid texture is given, else by its ``rgb`` point data, else grey."""
    import pyvista as pv

    from facevis.io.texture import texture_to_image

    kwargs = {"smooth_shading": True, "ambient": 0.25, "diffuse": 0.8, "specular": 0.05}
    if texture is not None:
        tex = pv.Texture(texture_to_image(np.asarray(texture, dtype=np.uint8)))
        tex.interpolate = True
        plotter.add_mesh(mesh, texture=tex, **kwargs)
    elif "rgb" in mesh.point_data:
        plotter.add_mesh(mesh, scalars="rgb", rgb=True, **kwargs)
    else:
        plotter.add_mesh(mesh, color="lightgrey", **kwargs)


def _front_camera(plotter, bounds, window_size, zoom=1.0, *, margin: float = 1.05):
    """Look along -z at the centre of ``bounds``, up +y, with a 20 degree (vertical) view angle.

    The camera is placed so that the front face of ``bounds`` fills the
    window in both directions (with ``margin``): the view angle is vertical,
    so a bound wider than the window's aspect sets the distance through it.
    """
    xmin, xmax, ymin, ymax, zmin, zmax = bounds
    centre = np.array([(xmin + xmax) / 2, (ymin + ymax) / 2, (zmin + zmax) / 2])
    aspect = window_size[0] / window_size[1]
    half_height = margin * max((ymax - ymin) / 2, (xmax - xmin) / 2 / aspect)
    distance = half_height / np.tan(np.radians(10.0)) + (zmax - zmin) / 2
    plotter.camera.view_angle = 20.0
    plotter.camera_position = [tuple(centre + [0.0, 0.0, distance]), tuple(centre), (0.0, 1.0, 0.0)]
    plotter.camera.zoom(zoom)


def add_horizontal_colorbar(plotter, mapper, *, title: str, fmt: str = "%.2f", n_labels: int = 5,
                            below_label: str | None = None, above_label: str | None = None, position_x: float = 0.2,
                            position_y: float = 0.3, width: float = 0.6, height_px: int = 48,
                            title_font_size: int = 13, label_font_size: int = 11, color="black"):
    """Add a horizontal colour bar to the plotter's current renderer, its title above its labels.

    Parameters
    ----------
    plotter : pyvista.Plotter
    mapper : vtkMapper
        The mapper whose lookup table the bar shows.
    title : str
        The bar's title (with its unit).
    fmt : str
        printf format of the tick labels.
    n_labels : int
        Number of tick labels.
    below_label, above_label : str, optional
        Captions of the out-of-range swatches (shown when the mapper's
        table has below/above-range colours).
    position_x, position_y, width : float
        Left end, bottom and width of the bar in the renderer's normalized
        viewport.  The captions of the swatches hang about 20 pixels below
        ``position_y``.
    height_px : int
        Height in pixels of the bar and its tick labels; the title sits
        just above.
    title_font_size, label_font_size : int
        Font sizes in points.
    color : color
        Text colour.

    Returns
    -------
    vtkScalarBarActor

    Notes
    -----
    ``vtkScalarBarActor`` draws the title of a horizontal bar over its
    tick labels; here the bar gets no title of its own and the title is a
    separate text actor, centred above the bar's box (bar at the bottom,
    tick labels above it; the box is kept small so that the labels reach
    its top).
    """
    import pyvista as pv
    from vtkmodules.vtkRenderingCore import vtkTextActor

    viewport = plotter.renderer.GetViewport()
    viewport_px = max(1.0, plotter.window_size[1] * (viewport[3] - viewport[1]))
    height = height_px / viewport_px
    bar = plotter.add_scalar_bar(title=title, mapper=mapper, n_labels=n_labels, fmt=fmt, color=color, vertical=False,
                                 position_x=position_x, position_y=position_y, width=width, height=height,
                                 title_font_size=title_font_size, label_font_size=label_font_size,
                                 below_label=below_label, above_label=above_label, unconstrained_font_size=True)
    if bar is None:  # pyvista shares the bar already made with this title: it has its title text
        return plotter.scalar_bars[title]
    bar.SetTitle("")
    text = vtkTextActor()
    text.SetInput(title)
    prop = text.GetTextProperty()
    prop.SetFontSize(title_font_size)
    prop.SetColor(pv.Color(color).float_rgb)
    prop.SetJustificationToCentered()
    prop.SetVerticalJustificationToBottom()
    coord = text.GetPositionCoordinate()
    coord.SetCoordinateSystemToNormalizedViewport()
    coord.SetValue(position_x + 0.5 * width, position_y + height)
    plotter.renderer.AddViewProp(text)
    return bar


def write_png(image: np.ndarray, path: str | os.PathLike) -> Path:
    """Write an RGB ``(height, width, 3)`` uint8 image as PNG, atomically.

    Every OpenImageIO call is checked: when the writer cannot be made, the
    file cannot be opened, or a write or the close fails (a full disk, a
    file-size limit: OpenImageIO's PNG writer then reports the short writes
    through its error state while still returning success), an ``OSError``
    naming ``path`` with OpenImageIO's message is raised and nothing is left
    behind (neither ``path`` nor a temporary file).
    """
    import OpenImageIO as oiio

    from facevis.io.texture import write_image_checked

    path = Path(path)
    image = np.ascontiguousarray(image)
    if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
        raise InputError(f"{path}: write_png needs a (height, width, 3) uint8 image, got {image.shape} {image.dtype}")
    with atomic_path(path) as tmp:
        write_image_checked(image, tmp, path, oiio.ImageSpec(image.shape[1], image.shape[0], 3, "uint8"),
                            what="PNG image")
    log.debug("wrote %s", path)
    return path


def render_scan_grid(items, *, ncols: int = 4, tile_size: tuple[int, int] = (360, 440), background=(0.74, 0.77, 0.82),
                     title: str | None = None, path: str | os.PathLike | None = None) -> np.ndarray:
    """Render several scan meshes from the front in one labelled grid.

    All tiles share one camera distance (the largest bounds), so sizes compare.

    Parameters
    ----------
    items : sequence of (str, pyvista.PolyData)
        Label and mesh (with ``rgb`` point data for colour) of every tile.
    ncols : int
        Tiles per row.
    tile_size : tuple of int
        ``(width, height)`` of one tile in pixels.
    title : str, optional
        A line of text across the top.
    path : path-like, optional
        Also save the picture as PNG.

    Returns
    -------
    ndarray (height, width, 3) uint8
    """
    import pyvista as pv

    ensure_offscreen()
    items = list(items)
    if not items:
        raise InputError("render_scan_grid: nothing to render")
    nrows = -(-len(items) // ncols)
    size = (tile_size[0] * ncols, tile_size[1] * nrows)
    bounds = np.array([m.bounds for _, m in items], dtype=float)
    union = (bounds[:, 0].min(), bounds[:, 1].max(), bounds[:, 2].min(), bounds[:, 3].max(),
             bounds[:, 4].min(), bounds[:, 5].max())
    plotter = pv.Plotter(off_screen=True, window_size=list(size), shape=(nrows, ncols), border=False)
    try:
        for k, (label, mesh) in enumerate(items):
            plotter.subplot(k // ncols, k % ncols)
            plotter.set_background(background)
            _add_scan_mesh(plotter, mesh)
            plotter.add_text(label, position="upper_left", font_size=14, color="black")
            _front_camera(plotter, union, tile_size, 1.0)
        if title:
            plotter.subplot(0, 0)
            plotter.add_text(title, position="lower_left", font_size=9, color="dimgray")
        image = np.asarray(plotter.screenshot(return_img=True))[:, :, :3].copy()
    finally:
        plotter.close()
    if path is not None:
        write_png(image, path)
    return image
