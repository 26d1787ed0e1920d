"""Off-screen renders of scan meshes in the scan (head) frame, seen from the front (PyVista imported when called).

Headless machines need ``VTK_DEFAULT_OPENGL_WINDOW=vtkEGLRenderWindow`` in
the environment before the first render.
"""

from __future__ import annotations

import os

import numpy as np

from facevis.errors import InputError
from facevis.render.scene import front_camera, plotter, screenshot, write_png

__all__ = ["add_scan_mesh", "render_front", "render_scan_grid"]


def render_front(mesh, *, texture: np.ndarray | None = None, window_size: tuple[int, int] = (480, 600),
                 background="white", zoom: float = 1.0, path: str | os.PathLike | None = None) -> np.ndarray:
    """Render a scan mesh from the front, off screen.

    The camera (:func:`facevis.render.scene.front_camera` in the scan
    frame) sits on the +z axis looking along -z at the centre of the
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
    if mesh.n_points == 0:
        raise InputError("render_front: the mesh has no points")
    p = plotter(window_size, multi_samples=None)
    try:
        p.set_background(background)
        add_scan_mesh(p, mesh, texture)
        front_camera(p, mesh.bounds, window_size, zoom=zoom)
        image = screenshot(p)
    finally:
        p.close()
    if path is not None:
        write_png(image, path)
    return image


def add_scan_mesh(plotter, mesh, texture=None):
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
    items = list(items)
    if not items:
        raise InputError("render_scan_grid: nothing to render")
    nrows = -(-len(items) // ncols)
    size = (tile_size[0] * ncols, tile_size[1] * nrows)
    bounds = np.array([m.bounds for _, m in items], dtype=float)
    union = (bounds[:, 0].min(), bounds[:, 1].max(), bounds[:, 2].min(), bounds[:, 3].max(),
             bounds[:, 4].min(), bounds[:, 5].max())
    p = plotter(size, shape=(nrows, ncols), multi_samples=None)
    try:
        for k, (label, mesh) in enumerate(items):
            p.subplot(k // ncols, k % ncols)
            p.set_background(background)
            add_scan_mesh(p, mesh)
            p.add_text(label, position="upper_left", font_size=14, color="black")
            front_camera(p, union, tile_size)
        if title:
            p.subplot(0, 0)
            p.add_text(title, position="lower_left", font_size=9, color="dimgray")
        image = screenshot(p)
    finally:
        p.close()
    if path is not None:
        write_png(image, path)
    return image
