"""The shared 3-D scene: off-screen plotters, the front camera, the face and heatmap actors, the read-back.

Every VTK picture and video of facevis (scan renders, fit and error
heatmaps, the animation and the side-by-side comparison) and the browser
viewer build their scenes from these pieces, so they look alike and are
tested once.  PyVista's plotting is imported only when a function is called.

Directions: :func:`front_camera` takes the direction the face looks
(``front``) and the picture's ``up``.  In the scan (head) frame of
:mod:`facevis.conventions` the face looks along +z with +y up
(:data:`SCAN_FRONT`, :data:`SCAN_UP`); the fitted basis, the synthesized face
and the markers of a solve are in the head frame, which has the lab's axes:
there the face's front and up come from the registrations
(:func:`facevis.kinematics.registration.face_axes`).

Headless machines need ``VTK_DEFAULT_OPENGL_WINDOW=vtkEGLRenderWindow``
before the first render (:func:`facevis.render.offscreen.ensure_offscreen`
chooses it when there is no display).
"""

from __future__ import annotations

import logging
import os
from pathlib import Path

import numpy as np

from facevis.conventions import SCAN_FRONT, SCAN_UP, axis_vector
from facevis.errors import InputError
from facevis.files import atomic_path
from facevis.render.offscreen import ensure_offscreen

__all__ = ["BACKGROUND", "SKIN", "add_horizontal_colorbar", "face_actor", "fill_void_texture",
           "front_camera", "grab", "heat_actor", "plotter", "screenshot", "set_points", "write_png"]

log = logging.getLogger(__name__)

#: Background of the animation, the comparison video and the viewer.
BACKGROUND = (0.16, 0.18, 0.22)


#: Colour of the untextured synthesized face.
SKIN = (0.85, 0.7, 0.6)


def plotter(window_size, *, shape=(1, 1), multi_samples: int | None = 0, border: bool = False, **kwargs):
    """An off-screen PyVista plotter of ``window_size`` pixels.

    Parameters
    ----------
    window_size : tuple of int
        ``(width, height)`` in pixels.
    shape : tuple of int
        ``(rows, columns)`` of viewports.
    multi_samples : int or None
        Multisampling of the render window; 0 (the default) costs about a
        fourth of the time on a software renderer (llvmpipe); None keeps
        PyVista's theme.
    border : bool
        Draw borders between the viewports.
    **kwargs
        More arguments of :class:`pyvista.Plotter` (``row_weights``, ``groups``).

    Returns
    -------
    pyvista.Plotter
        The caller closes it.
    """
    import pyvista as pv

    ensure_offscreen()
    theme = None
    if multi_samples is not None:
        theme = pv.themes.Theme()
        theme.multi_samples = int(multi_samples)
    return pv.Plotter(off_screen=True, window_size=[int(v) for v in window_size], shape=shape, border=border,
                      theme=theme, **kwargs)


def _unit(v, name: str) -> np.ndarray:
    try:
        return axis_vector(v)
    except ValueError as exc:
        raise InputError(f"front_camera: {name}: {exc}") from None


def front_camera(plotter, bounds, window_size, *, front=SCAN_FRONT, up=SCAN_UP, zoom: float = 1.0,
                 margin: float = 1.05, view_angle: float = 20.0, room_below: float = 0.0, points=None) -> None:
    """Look at the centre of ``bounds`` from in front of the face, so that the box fills the window.

    The camera stands on the line through the centre of the box along
    ``front`` (the direction the face looks) and looks back along
    ``-front``, with ``up`` up: the face is seen as a person facing it sees
    it (not mirrored).  Its distance makes the box's extent across the view
    fill the window in both directions (times ``margin``; the view angle is
    vertical, so a box wider than the window's aspect sets the distance
    through its width), measured from the front face of the box.

    Parameters
    ----------
    plotter : pyvista.Plotter
        Its current renderer gets the camera.
    bounds : sequence of 6 float
        ``(xmin, xmax, ymin, ymax, zmin, zmax)``, e.g. ``mesh.bounds``.
    window_size : tuple of int
        ``(width, height)`` in pixels of the viewport.
    front, up : str or sequence of 3 float
        Directions (:func:`facevis.conventions.axis_vector`); default the scan
        frame's (:data:`SCAN_FRONT`, :data:`SCAN_UP`).  ``up`` is made
        perpendicular to ``front``.
    zoom : float
        Camera zoom after fitting the box.
    margin : float
        How much larger than the box the view is.
    view_angle : float
        Vertical view angle in degrees.
    room_below : float
        Extra room under the box, as a fraction of its height (for a colour bar).
    points : array_like (n, 3), optional
        Frame these points instead of the box: their extents along the view's
        own axes, so that a face turned in the box's axes (a lab off the
        face's axes) fills the window as much as a face along them.

    Raises
    ------
    InputError
        A direction that is not one, or ``up`` along ``front``.
    """
    f, u = _unit(front, "front"), _unit(up, "up")
    u = u - float(u @ f) * f
    if np.linalg.norm(u) < 1e-6:
        raise InputError(f"front_camera: up {tuple(up)} lies along front {tuple(front)}")
    u = u / np.linalg.norm(u)
    right = np.cross(-f, u)
    if points is not None:
        corners = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        corners = corners[np.isfinite(corners).all(axis=1)]
        basis = np.stack([right, u, f])
        s = corners @ basis.T
        centre = basis.T @ ((s.min(axis=0) + s.max(axis=0)) / 2)
    else:
        b = np.asarray(bounds, dtype=np.float64).reshape(3, 2)
        corners = np.array([[x, y, z] for x in b[0] for y in b[1] for z in b[2]])
        centre = b.mean(axis=1)

    def half(axis):
        s = corners @ axis
        return (s.max() - s.min()) / 2

    pad = float(room_below) * 2 * half(u)
    centre = centre - u * (pad / 2)
    aspect = window_size[0] / window_size[1]
    half_height = margin * max(half(u) + pad / 2, half(right) / aspect)
    distance = half_height / np.tan(np.radians(view_angle / 2)) + half(f)
    plotter.camera.view_angle = float(view_angle)
    plotter.camera_position = [tuple(centre + distance * f), tuple(centre), tuple(u)]
    plotter.camera.zoom(zoom)


def fill_void_texture(texture: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """A scan's colour map with every void sample given the colour of the nearest valid one (no black holes).

    Parameters
    ----------
    texture : ndarray, shape (nlg, nlt, 3)
        The grid texture ``texture[lg, lt]``.
    valid : ndarray of bool, shape (nlg, nlt)
        The scan's valid samples.

    Returns
    -------
    ndarray, shape (nlg, nlt, 3)
        ``texture`` itself when every sample (or none) is valid, else a filled copy.
    """
    from scipy.ndimage import distance_transform_edt

    valid = np.asarray(valid, dtype=bool)
    if valid.all() or not valid.any():
        return texture
    _, (ii, jj) = distance_transform_edt(~valid, return_indices=True)
    return texture[ii, jj]


def face_actor(plotter, mesh, texture: np.ndarray | None = None, *, color=SKIN):
    """Add a face: a copy of ``mesh``, textured through its texture coordinates, or plain skin colour.

    Parameters
    ----------
    plotter : pyvista.Plotter
    mesh : pyvista.PolyData
        A basis mesh (with the texture coordinates of the generic mesh).
    texture : ndarray, shape (nlg, nlt, 3), uint8, optional
        A grid texture (:func:`fill_void_texture` of the neutral scan's).
    color : color
        The colour without a texture.

    Returns
    -------
    mesh : pyvista.PolyData
        The copy drawn: move it with :func:`set_points`.
    actor : pyvista.Actor
    """
    import pyvista as pv

    from facevis.io.texture import texture_to_image

    mesh = mesh.copy(deep=True)
    if texture is None:
        return mesh, plotter.add_mesh(mesh, color=color, smooth_shading=True, ambient=0.25, diffuse=0.8)
    tex = pv.Texture(texture_to_image(np.asarray(texture, dtype=np.uint8)))
    tex.interpolate = True
    return mesh, plotter.add_mesh(mesh, texture=tex, smooth_shading=True, ambient=0.25, diffuse=0.8, specular=0.05)


def heat_actor(plotter, mesh, vmax: float, *, cmap="viridis", text_color="white", scalars: str = "error_mm"):
    """Add an error-heatmap face (point array ``scalars``, zero until set) with its vertical colour bar in mm.

    One scale ``[0, vmax]``, grey where the field is NaN (no marker near),
    magenta above the scale.

    Parameters
    ----------
    plotter : pyvista.Plotter
    mesh : pyvista.PolyData
        The face; a copy is drawn.
    vmax : float
        Top of the scale (mm), e.g. :func:`facevis.render.colors.fixed_scale`.
    cmap : str
        A sequential matplotlib colour map.
    text_color : color
        Colour of the bar's texts.
    scalars : str
        Name of the point array.

    Returns
    -------
    mesh : pyvista.PolyData
        The copy drawn: move it with :func:`set_points`, set ``mesh.point_data[scalars]``.
    actor : pyvista.Actor
    """
    heat = mesh.copy(deep=True)
    heat.point_data[scalars] = np.zeros(heat.n_points)
    actor = plotter.add_mesh(heat, scalars=scalars, cmap=cmap, clim=[0.0, float(vmax)], nan_color="lightgrey",
                             above_color="magenta", smooth_shading=True,
                             scalar_bar_args={"title": "error (mm)", "color": text_color, "vertical": True,
                                              "position_x": 0.80, "position_y": 0.15, "height": 0.7, "width": 0.08,
                                              "title_font_size": 16, "label_font_size": 14, "n_labels": 3,
                                              "above_label": f"> {float(vmax):g}", "fmt": "%.1f"})
    return heat, actor


def set_points(mesh, points) -> None:
    """Move a drawn mesh to ``points`` ``(n_points, 3)`` and recompute its point normals (for smooth shading).

    The normals the mesh had (point and cell) are dropped first: VTK's
    normals filter takes normals it is given instead of computing them again.
    """
    mesh.points = points
    for data in (mesh.point_data, mesh.cell_data):
        if "Normals" in data:
            del data["Normals"]
    mesh.compute_normals(inplace=True, cell_normals=False, split_vertices=False, consistent_normals=False,
                         auto_orient_normals=False)


def grab(plotter) -> np.ndarray:
    """Render the window and read its pixels back as an ``(height, width, 3)`` uint8 image, top row first.

    Every call renders (PyVista's screenshot may return the last image when
    it believes nothing changed); this is the whole cost of a video frame.
    The image is a view of VTK's buffer: copy it to keep it past the next call.
    """
    from vtkmodules.util.numpy_support import vtk_to_numpy
    from vtkmodules.vtkCommonCore import vtkUnsignedCharArray

    rw = plotter.ren_win
    rw.Render()
    w, h = rw.GetSize()
    arr = vtkUnsignedCharArray()
    rw.GetPixelData(0, 0, w - 1, h - 1, 0, arr, 0)
    return vtk_to_numpy(arr).reshape(h, w, 3)[::-1]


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


def screenshot(plotter) -> np.ndarray:
    """The plotter's picture as a new ``(height, width, 3)`` uint8 array, top row first (PyVista's screenshot)."""
    return np.asarray(plotter.screenshot(return_img=True))[:, :, :3].copy()


def write_png(image: np.ndarray, path: str | os.PathLike) -> Path:
    """Write an RGB ``(height, width, 3)`` uint8 image as PNG, atomically.

    Every OpenImageIO call is checked: when the writer cannot be made, the
    file cannot be opened, or a write or the close fails (a full disk, a
    file-size limit: OpenImageIO's PNG writer then reports the short writes
    through its error state while still returning success), an ``OSError``
    naming ``path`` with OpenImageIO's message is raised and nothing is left
    behind (neither ``path`` nor a temporary file).

    Parameters
    ----------
    image : ndarray, shape (height, width, 3), uint8
    path : str or os.PathLike

    Returns
    -------
    pathlib.Path
        ``path``.

    Raises
    ------
    InputError
        Not an RGB uint8 image.
    OSError
        The write failed.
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
