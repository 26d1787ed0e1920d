"""Pictures of error fields: heatmaps with marker overlays, and the estimate held against the truth.

:func:`render_error_heatmap` draws one error field (:mod:`facevis.evaluation.fields`)
on its mesh with a colour bar in mm, the measured markers and the
synthesized marker nodes as small spheres in two colours, the error vectors
between them as lines, and optional labels; vertices without evidence (NaN)
are drawn grey.  :func:`render_error_comparison` puts the marker-based
estimate, its held-out version and the true error side by side on one
scale; the scatter plot of estimate against truth per vertex is
:func:`facevis.figures.errors.plot_error_scatter`.

Views: without a :class:`facevis.evaluation.camera.Camera` the face is seen
from its front (:func:`facevis.render.scene.front_camera`) in the frame of
the mesh, whose directions the caller gives: ``front`` (where the face looks)
and ``up``; for a solve's meshes the face's own front and up in the head
frame (:attr:`facevis.render.animation.AnimationData.front`, from the
registrations; default the lab directions of :mod:`facevis.conventions`).  The speaker's left is on the right of
the picture, as a person facing the speaker sees it.  PyVista's plotting and
matplotlib are imported only when a function is called.
"""

from __future__ import annotations

import logging
import os

import numpy as np

from facevis.conventions import LAB_FRONT, LAB_UP
from facevis.errors import InputError
from facevis.render.colors import distance_colormap, fixed_scale
from facevis.render.scene import add_horizontal_colorbar, front_camera, plotter, screenshot, write_png

__all__ = ["MEASURED_COLOR", "SYNTH_COLOR", "VECTOR_COLOR", "render_error_comparison", "render_error_heatmap"]

log = logging.getLogger(__name__)

#: Colours of the measured markers and of the synthesized marker nodes (and of the error vectors).
MEASURED_COLOR = "white"
SYNTH_COLOR = "black"
VECTOR_COLOR = "black"

def _colormap(cmap, signed: bool, vmax: float, n_colors: int = 256):
    import matplotlib as mpl
    from matplotlib.colors import ListedColormap

    if signed:
        return distance_colormap(cmap or "coolwarm", vmax=vmax, n_colors=n_colors)
    base = mpl.colormaps[cmap or "viridis"] if isinstance(cmap, str | None) else cmap
    return ListedColormap(base((np.arange(n_colors) + 0.5) / n_colors), name=f"{getattr(base, 'name', 'cmap')}_error")


def _points3(a, name: str, who: str):
    if a is None:
        return None
    p = np.asarray(a, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise InputError(f"{who}: {name} have shape {p.shape}, expected (m, 3)")
    return p


def _check_field(mesh, field, who: str) -> np.ndarray:
    f = np.asarray(field, dtype=np.float64)
    if mesh.n_points == 0:
        raise InputError(f"{who}: the mesh has no points")
    if f.shape != (mesh.n_points,):
        raise InputError(f"{who}: the field has shape {f.shape}, expected ({mesh.n_points},) for the mesh's points")
    return f


def _add_field(plotter, mesh, field, *, lut, clim, no_evidence_color, above_color, below_color):
    surf = mesh.copy(deep=False)
    surf.clear_data()
    surf.point_data["error_mm"] = field
    return plotter.add_mesh(surf, scalars="error_mm", cmap=lut, clim=clim, n_colors=lut.N, nan_color=no_evidence_color,
                            above_color=above_color, below_color=below_color, show_scalar_bar=False,
                            smooth_shading=True, ambient=0.35, diffuse=0.7, specular=0.0)


def _add_overlays(plotter, measured, synth, labels, *, radius: float, who: str, text_scale: float = 1.0):
    import pyvista as pv

    if measured is not None and synth is not None and measured.shape != synth.shape:
        raise InputError(f"{who}: measured markers {measured.shape} and synthesized nodes {synth.shape} differ")
    for pts, color in ((measured, MEASURED_COLOR), (synth, SYNTH_COLOR)):
        if pts is None:
            continue
        ok = np.isfinite(pts).all(axis=1)
        if ok.any():
            glyphs = pv.PolyData(pts[ok]).glyph(geom=pv.Sphere(radius=radius, theta_resolution=12, phi_resolution=12),
                                                scale=False, orient=False)
            plotter.add_mesh(glyphs, color=color, smooth_shading=True, ambient=0.3, specular=0.2)
    if measured is not None and synth is not None:
        ok = np.isfinite(measured).all(axis=1) & np.isfinite(synth).all(axis=1)
        k = int(ok.sum())
        if k:
            seg = pv.PolyData(np.concatenate([synth[ok], measured[ok]]))
            seg.lines = np.column_stack([np.full(k, 2), np.arange(k), np.arange(k) + k]).ravel()
            plotter.add_mesh(seg, color=VECTOR_COLOR, line_width=3)
    if labels is not None:
        where = measured if measured is not None else synth
        if where is None:
            raise InputError(f"{who}: labels need marker positions")
        labels = [str(s) for s in labels]
        if len(labels) != len(where):
            raise InputError(f"{who}: {len(labels)} labels for {len(where)} markers")
        ok = np.isfinite(where).all(axis=1)
        if ok.any():
            plotter.add_point_labels(where[ok], [s for s, o in zip(labels, ok) if o], font_size=round(10 * text_scale),
                                     point_size=1,
                                     shape_opacity=0.55, show_points=False, always_visible=True,
                                     text_color="black", shape_color="white", margin=1)


def _add_bar(plotter, mapper, *, signed: bool, vmax: float, width_px: int, title: str, text_scale: float = 1.0,
             **position):
    n_labels = 5 if width_px * position.get("width", 1.0) >= 700 * text_scale else 3
    add_horizontal_colorbar(plotter, mapper, title=title, fmt="%+.2f" if signed else "%.2f", n_labels=n_labels,
                            above_label=f"> {vmax:g}", below_label=f"< {-vmax:g}" if signed else None,
                            title_font_size=round(13 * text_scale), label_font_size=round(11 * text_scale),
                            height_px=round(48 * text_scale), **position)


def _text_scale(size) -> float:
    """How much larger than at the default 480-pixel width the texts of a heatmap are drawn (1 to 4)."""
    return float(np.clip(size[0] / 480.0, 1.0, 4.0))


def _options(field_values, vmax, signed, cmap, above_color, below_color):
    vmax = fixed_scale(field_values, vmax=vmax) if vmax is not None or np.isfinite(field_values).any() else 1.0
    lut = _colormap(cmap, signed, vmax)
    clim = [-vmax, vmax] if signed else [0.0, vmax]
    if above_color is None:
        above_color = "darkred" if signed else "magenta"
    if below_color is None and signed:
        below_color = "darkblue"
    return vmax, lut, clim, above_color, below_color


def render_error_heatmap(mesh, field, *, markers_measured=None, markers_synth=None, labels=None,
                         vmax: float | None = None, signed: bool = False, cmap=None, no_evidence_color="lightgrey",
                         above_color=None, below_color=None, camera=None, window_size: tuple[int, int] = (480, 600),
                         title: str | None = None, bar_title: str | None = None, marker_radius: float = 1.3,
                         background="white", front=LAB_FRONT, up=LAB_UP,
                         path: str | os.PathLike | None = None) -> np.ndarray:
    """Render an error field on its mesh, with markers, error vectors and a colour bar in mm.

    Parameters
    ----------
    mesh : pyvista.PolyData
        The (synthesized) face, in the frame of the markers.
    field : array_like, shape (n_points,)
        Error per vertex (mm), NaN where there is no evidence
        (:func:`facevis.evaluation.fields.marker_error_field`).
    markers_measured, markers_synth : array_like, shape (m, 3), optional
        Measured markers (white spheres) and synthesized marker nodes (black
        spheres); with both, the error vectors are drawn as black lines from
        the node to the measured marker.  NaN rows are skipped.
    labels : sequence of str, optional
        Marker names, written at the measured markers (else the nodes).
    vmax : float, optional
        Top of the colour scale (mm); pass one value for every frame of an
        animation (:func:`facevis.render.colors.fixed_scale`).  Default: the
        99th percentile of this field, rounded up.
    signed : bool
        A signed field: diverging map over ``[-vmax, vmax]``; else a
        sequential one over ``[0, vmax]``.
    cmap : str or matplotlib.colors.Colormap, optional
        Default ``"viridis"`` (perceptually uniform) for magnitudes,
        ``"coolwarm"`` (diverging) for signed fields.
    no_evidence_color : color
        Colour of NaN (no evidence) vertices.
    above_color, below_color : color, optional
        Colours beyond the scale (default magenta above for magnitudes;
        dark red and dark blue for signed fields).
    camera : facevis.evaluation.camera.Camera, optional
        Render from this camera (at its image size); else a front view (see
        the module docstring) of ``window_size``, with room for the colour
        bar under the face.
    window_size : tuple of int
        ``(width, height)`` in pixels without a camera.  The marker labels
        and the colour bar grow with the width (their sizes at 480 pixels,
        times up to 4), so that a large render stays readable when printed
        as small.
    title : str, optional
        Text at the top left.
    bar_title : str, optional
        Colour bar title; default ``"error (mm)"``.
    marker_radius : float
        Radius of the marker spheres (mm).
    background : color
        Background colour.
    front, up : str or sequence of 3 float
        Where the face looks and which way is up in the mesh's frame, for the
        front view without a camera (for a solve's meshes
        :attr:`facevis.render.animation.AnimationData.front` and ``up``).
    path : str or os.PathLike, optional
        Also save the picture as PNG.

    Returns
    -------
    ndarray, shape (height, width, 3), uint8
        The picture, top row first.

    Raises
    ------
    InputError
        A field that does not match the mesh, marker arrays of other shapes,
        or labels without markers.
    """
    who = "render_error_heatmap"
    f = _check_field(mesh, field, who)
    measured = _points3(markers_measured, "measured markers", who)
    synth = _points3(markers_synth, "synthesized marker nodes", who)
    vmax, lut, clim, above_color, below_color = _options(f, vmax, signed, cmap, above_color, below_color)
    size = [int(camera.width), int(camera.height)] if camera is not None else [int(v) for v in window_size]

    p = plotter(size)
    try:
        p.set_background(background)
        actor = _add_field(p, mesh, f, lut=lut, clim=clim, no_evidence_color=no_evidence_color,
                           above_color=above_color, below_color=below_color)
        scale = _text_scale(size)
        _add_overlays(p, measured, synth, labels, radius=marker_radius, who=who, text_scale=scale)
        if camera is not None:
            camera.apply_to_plotter(p)
        else:
            front_camera(p, mesh.bounds, size, front=front, up=up, margin=1.06, room_below=0.16,
                         points=mesh.points)
        _add_bar(p, actor.mapper, signed=signed, vmax=vmax, width_px=size[0], title=bar_title or "error (mm)",
                 text_scale=scale, position_x=0.1, position_y=0.06, width=0.8)
        # corner texts: vtkCornerAnnotation already scales them with the window
        p.add_text("grey: no evidence", position="upper_right", font_size=8, color="dimgray")
        if title:
            p.add_text(title, position="upper_left", font_size=10, color="black")
        image = screenshot(p)
    finally:
        p.close()
    if path is not None:
        write_png(image, path)
    log.debug("error heatmap: scale %g mm", vmax)
    return image


def render_error_comparison(mesh, estimate, held_out, truth, *, markers_measured=None, markers_synth=None,
                            labels=None, vmax: float | None = None, cmap=None, no_evidence_color="lightgrey",
                            above_color=None, camera=None, tile_size: tuple[int, int] = (400, 500),
                            titles=("estimate (solve residuals)", "held-out estimate", "true error"),
                            title: str | None = None, bar_height: int = 110, marker_radius: float = 1.3,
                            front=LAB_FRONT, up=LAB_UP, path: str | os.PathLike | None = None) -> np.ndarray:
    """The marker-based error estimate held against the truth: [estimate | held-out estimate | true error].

    The three magnitude fields share one colour scale and one colour bar
    under the tiles; the markers and error vectors are drawn on the two
    estimates.  The scatter plot of estimate against truth per vertex is
    :func:`facevis.figures.errors.plot_error_scatter`.

    Parameters
    ----------
    mesh : pyvista.PolyData
        The synthesized face, in the frame of the markers.
    estimate, held_out, truth : array_like, shape (n_points,)
        The field from the solve's residuals, from the held-out residuals,
        and the true per-vertex error (mm); NaN: no evidence.
    markers_measured, markers_synth, labels, cmap, no_evidence_color, above_color, camera, marker_radius, front, up
        As for :func:`render_error_heatmap`.
    vmax : float, optional
        The shared scale; default from all three fields
        (:func:`facevis.render.colors.fixed_scale`).
    tile_size : tuple of int
        ``(width, height)`` of one tile (a camera's image size overrides it).
    titles : tuple of 3 str
        Tile captions.
    title : str, optional
        A line of text in the colour-bar strip.
    bar_height : int
        Height in pixels of the colour-bar strip.
    path : str or os.PathLike, optional
        Save the picture as PNG.

    Returns
    -------
    ndarray, shape (tile height + bar_height, 3 * tile width, 3), uint8
    """
    who = "render_error_comparison"
    fields = [_check_field(mesh, a, who) for a in (estimate, held_out, truth)]
    measured = _points3(markers_measured, "measured markers", who)
    synth = _points3(markers_synth, "synthesized marker nodes", who)
    if len(titles) != 3:
        raise InputError(f"{who}: expected 3 titles, got {len(titles)}")
    vmax, lut, clim, above_color, below_color = _options(np.concatenate(fields), vmax, False, cmap, above_color, None)
    tw, th = (int(camera.width), int(camera.height)) if camera is not None else (int(tile_size[0]), int(tile_size[1]))
    size = [3 * tw, th + int(bar_height)]

    p = plotter(size, shape=(2, 3), row_weights=[th, int(bar_height)], groups=[(1, np.s_[:])])
    try:
        mapper = None
        for k, (f, caption) in enumerate(zip(fields, titles)):
            p.subplot(0, k)
            p.set_background("white", all_renderers=False)
            actor = _add_field(p, mesh, f, lut=lut, clim=clim, no_evidence_color=no_evidence_color,
                               above_color=above_color, below_color=below_color)
            mapper = mapper or actor.mapper
            if k < 2:
                _add_overlays(p, measured, synth, labels, radius=marker_radius, who=who)
            if camera is not None:
                camera.apply_to_plotter(p)
            else:
                front_camera(p, mesh.bounds, (tw, th), front=front, up=up, margin=1.06, points=mesh.points)
            mean = np.nanmean(f) if np.isfinite(f).any() else float("nan")
            p.add_text(f"{caption}\nmean {mean:.2f} mm", position="upper_left", font_size=10, color="black")
        p.subplot(1, 0)
        p.set_background("white", all_renderers=False)
        _add_bar(p, mapper, signed=False, vmax=vmax, width_px=size[0], title="error (mm)",
                 position_x=0.25, position_y=0.3, width=0.5)
        note = "grey: no evidence (beyond every marker's reach)"
        if measured is not None or synth is not None:
            note += f";  {MEASURED_COLOR}: measured markers,  {SYNTH_COLOR}: synthesized nodes"
        p.add_text(note, position=(8, 6), font_size=8, color="dimgray")
        if title:
            p.add_text(title, position=(8, int(bar_height) - 22), font_size=9, color="black")
        image = screenshot(p)
    finally:
        p.close()
    if path is not None:
        write_png(image, path)
    return image
