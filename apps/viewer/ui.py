"""The viewer's page: the trame application of one run (its state, its layout and the callbacks).

:class:`FaceViewer` loads what a run shows (through :mod:`facevis_apps.viewer.data`), builds the 3D
scenes (VTK, rendered on the server and streamed as images), the page (trame-vuetify) and the
callbacks of its controls, and serves it. The page's own script, ``playback.js`` beside this
module, is read when the page is built.
"""

from __future__ import annotations

import importlib.resources
import json
import logging
import shutil
import time
from pathlib import Path

import numpy as np

from facevis.errors import FacevisError, InputError
from facevis.fit.marks import LOW_CONFIDENCE

from .data import (
    contour_polylines,
    drop_point,
    editor_image,
    jpeg_data_url,
    low_confidence_count,
    marks_to_points,
    png_data_url,
    points_to_marks,
    read_image,
    time_plots,
)

__all__ = ["COLORMAPS", "VIEW_SIZE", "FaceViewer"]

log = logging.getLogger("facevis")

#: Colormaps offered for the error heatmap (perceptually uniform).
COLORMAPS = ("viridis", "cividis", "magma", "inferno", "plasma")
#: The size of the 3D views in the page, in pixels (width, height).
VIEW_SIZE = (640, 480)
#: The mark editor's colours: contour points, markers, and the ring of a low-confidence point.
MARK_COLOURS = {"contour": "yellow", "marker": "cyan", "low": "#ff5a1f"}


def _page_script() -> str:
    """The page's own JavaScript (``playback.js``, package data): the audio clock drives the time while it plays."""
    return importlib.resources.files(__package__).joinpath("playback.js").read_text(encoding="utf-8")


def _svg_element(tag, props, events=(), **kwargs):
    """An SVG element of the page (trame's html module has only ``svg`` itself)."""
    from trame_client.widgets.html import HtmlElement

    class _Element(HtmlElement):
        def __init__(self, children=None, **kw):
            super().__init__(tag, children, **kw)
            self.props += list(props)
            self.events += list(events)

    return _Element(**kwargs)


class FaceViewer:
    """The viewer of one run (see :mod:`facevis_apps.viewer`); :meth:`start` serves it."""

    def __init__(self, session, run_dir, *, server=None):
        from trame.app import get_server

        self.session = session
        self.run = Path(run_dir)
        self.media = self.run / "view"
        self.media.mkdir(parents=True, exist_ok=True)
        self.server = server or get_server(f"facevis-{id(self)}", client_type="vue3")
        self.state, self.ctrl = self.server.state, self.server.controller
        self._video = None
        self._scan_cache = {}
        self._load()
        self._build_scene()
        self._build_ui()

    # -- data ------------------------------------------------------------------------------
    def _load(self):
        from facevis.io.audio import read_wav
        from facevis.io.video import VideoSource
        from facevis.render.animation import animation_scale, load_animation

        s = self.state
        s.error = ""
        self.data = load_animation(self.session, self.run / "solve")
        d = self.data
        self.times = d.times
        self.vmax0 = float(animation_scale(d))
        audio = rate = None
        s.audio_url = ""
        s.audio_t0 = float(self.session.audio_start_s)
        if self.session.audio is not None:
            try:
                samples, rate = read_wav(self.session.audio)
                audio = samples.mean(axis=1) if samples.ndim > 1 else samples
                shutil.copyfile(self.session.audio, self.media / "audio.wav")
                s.audio_url = f"/fv/audio.wav?v={int(time.time())}"
            except (FacevisError, OSError) as exc:
                s.error = f"audio: {exc}"
        plots = time_plots(d.times, np.nan_to_num(d.weights), d.shapes, audio, rate, self.session.audio_start_s)
        s.weights_png, s.wave_png = plots["weights"], plots["waveform"]
        s.plot_x0, s.plot_x1 = plots["x0"], plots["x1"]
        s.t_min, s.t_max = plots["t0"], plots["t1"]
        s.video_src, s.video_note = "", ""
        if self.session.video is not None:
            try:
                self._video = VideoSource.from_session(self.session)
            except FacevisError as exc:
                s.video_note = str(exc)
        else:
            s.video_note = "this session has no video"
        s.n_frames = int(d.times.size)
        s.frame, s.t = 0, float(d.times[0])
        s.t_text = f"{d.times[0]:.3f}"
        s.playing = False
        s.play_cmd = None
        s.mode = "texture"
        s.show_markers, s.show_vectors = True, False
        s.cmap, s.vmax = "viridis", self.vmax0
        s.vmax_max = max(4.0 * self.vmax0, 1.0)
        s.tab = "animation"
        s.shapes = list(self.session.shapes)
        s.scan = self.session.shapes[0]
        s.scan_note = ""
        s.show_fitted = False
        grid = self.run / "fit" / "heatmaps.png"
        s.fit_grid = ""
        if grid.is_file():
            try:
                s.fit_grid = png_data_url(read_image(grid))
            except (FacevisError, OSError) as exc:
                s.error = f"fit heatmaps: {exc}"
        s.exports = []
        s.edit_scan = self.session.shapes[0]
        s.drag = -1
        s.edit_points, s.edit_lines, s.edit_map, s.edit_img = [], [], {}, ""
        s.edit_note, s.edit_heat = "", ""

    # -- 3D --------------------------------------------------------------------------------
    def _build_scene(self):
        import pyvista as pv

        from facevis.render.animation import front_view
        from facevis.render.scene import BACKGROUND, face_actor, heat_actor, plotter

        d = self.data
        self.plotter = p = plotter(VIEW_SIZE)
        p.set_background(BACKGROUND)
        self.face, self.face_actor = face_actor(p, d.basis_meshes[0], d.texture)
        self.heat, self.heat_actor = heat_actor(p, d.basis_meshes[0], self.vmax0)
        self.bar = p.scalar_bar
        self.measured = pv.PolyData(np.zeros((len(d.marker_nodes), 3)))
        self.synth = pv.PolyData(np.zeros((len(d.marker_nodes), 3)))
        self.measured_actor = p.add_mesh(self.measured, color="white", point_size=9, render_points_as_spheres=True)
        self.synth_actor = p.add_mesh(self.synth, color="black", point_size=7, render_points_as_spheres=True)
        self.vectors = pv.PolyData(np.zeros((2 * len(d.marker_nodes), 3)),
                                   lines=np.hstack([[2, 2 * i, 2 * i + 1] for i in range(len(d.marker_nodes))]))
        self.vector_actor = p.add_mesh(self.vectors, color="yellow", line_width=3)
        front_view(p, d, VIEW_SIZE, margin=1.2)  # the session's lab directions: the face from its front
        self.scan_plotter = plotter(VIEW_SIZE)
        self.scan_plotter.set_background(BACKGROUND)
        self._update_frame()

    def _update_frame(self):
        from facevis.render.animation import marker_field
        from facevis.render.scene import set_points

        s, d = self.state, self.data
        k = int(np.clip(s.frame, 0, d.times.size - 1))
        pts = d.points(k, frame="head")
        heat = s.mode == "heatmap"
        self.face_actor.SetVisibility(not heat)
        self.heat_actor.SetVisibility(heat)
        self.bar.SetVisibility(heat)
        if np.all(np.isfinite(pts)):
            if heat:
                set_points(self.heat, pts)
                self.heat.point_data["error_mm"][:] = marker_field(d, k)
                self.heat.GetPointData().GetArray("error_mm").Modified()
            else:
                set_points(self.face, pts)
        synth = pts[d.marker_nodes]
        meas = np.asarray(d.markers.positions[k])
        self.measured.points = np.nan_to_num(meas, nan=0.0)
        self.synth.points = np.nan_to_num(synth, nan=0.0)
        self.measured_actor.SetVisibility(bool(s.show_markers))
        self.synth_actor.SetVisibility(bool(s.show_markers))
        v = np.empty((2 * len(synth), 3))
        v[0::2], v[1::2] = np.nan_to_num(synth), np.nan_to_num(np.where(np.isfinite(meas), meas, synth))
        self.vectors.points = v
        self.vector_actor.SetVisibility(bool(s.show_vectors))
        self._update_video()

    def _update_video(self):
        s = self.state
        if self._video is None:
            return
        try:
            kv, rgb = self._video.frame_at(float(s.t))
            s.video_src = jpeg_data_url(rgb)
            s.video_note = f"video frame {kv} at {self._video.time_of(kv):.3f} s"
        except FacevisError as exc:
            s.video_src, s.video_note = "", str(exc)

    def _apply_colormap(self):
        from matplotlib import colormaps

        s = self.state
        cmap = colormaps[s.cmap if s.cmap in COLORMAPS else "viridis"]
        lut = self.heat_actor.mapper.lookup_table
        lut.apply_cmap(cmap, n_values=256)
        lut.scalar_range = (0.0, max(float(s.vmax), 1e-3))
        self.heat_actor.mapper.scalar_range = (0.0, max(float(s.vmax), 1e-3))
        self.bar.SetAboveRangeAnnotation(f"> {float(s.vmax):.1f}")
        lut.nan_color = "lightgrey"
        lut.above_range_color = "magenta"

    # -- scans ------------------------------------------------------------------------------
    def _show_scan(self):
        """The selected scan coloured by its signed distance to its fitted mesh (the fit heatmap), in 3D."""
        from facevis.fit.stage import read_fitted_mesh
        from facevis.render.colors import distance_colormap, nice_ceil
        from facevis.render.fit import fit_heatmap_mesh
        from facevis.render.scene import front_camera

        s = self.state
        s.scan_note = ""
        self.scan_plotter.clear_actors()  # a scan that fails to load leaves no stale picture
        name = self._shape(s.scan)
        if name not in self._scan_cache:
            fitted = read_fitted_mesh(self.run / "fit" / f"{name}.vtp")
            mesh, _ = fit_heatmap_mesh(self.session.read_scan(name), fitted, label=name)
            self._scan_cache[name] = (mesh, fitted)
        mesh, fitted = self._scan_cache[name]
        d = np.asarray(mesh.point_data["signed_distance"])
        d = d[np.isfinite(d)]
        vmax = nice_ceil(max(float(np.percentile(np.abs(d), 99)), 0.05))
        p = self.scan_plotter
        p.clear_actors()
        p.add_mesh(mesh, scalars="signed_distance", cmap=distance_colormap(vmax=vmax), clim=[-vmax, vmax],
                   smooth_shading=True, nan_color="lightgrey",
                   scalar_bar_args={"title": "mm", "color": "white", "vertical": True, "position_x": 0.86,
                                    "position_y": 0.1, "height": 0.8, "width": 0.06, "n_labels": 5,
                                    "fmt": "%.2f"})
        if s.show_fitted:  # the fitted mesh's triangles over the heatmap
            p.add_mesh(fitted.extract_all_edges(), color="black", line_width=0.6, opacity=0.55)
        front_camera(p, mesh.bounds, VIEW_SIZE, zoom=0.95)  # the scan frame's front
        rms = float(np.sqrt(np.mean(d ** 2)))
        s.scan_note = (f"{name}: {d.size} face samples, RMS {rms:.3f} mm; warm: scan in front of the mesh, "
                       f"cool: behind; scale +-{vmax:g} mm")

    # -- the mark editor --------------------------------------------------------------------------
    def _edit_marks_path(self, name):
        return self._media_path("marks", f"{self._shape(name)}.json")

    def _load_editor(self):
        from facevis.fit.marks import read_marks

        s = self.state
        name = self._shape(s.edit_scan)
        edited = self._edit_marks_path(name)
        marks = read_marks(edited if edited.is_file() else self.session.scans[name].marks)
        scan = self.session.read_scan(name)
        url, mapping = editor_image(scan, marks)
        self._edit_template = marks
        s.edit_img, s.edit_map = url, mapping
        pts = marks_to_points(marks, mapping)
        s.edit_points, s.edit_lines = pts, contour_polylines(pts)
        by = f" (marked by {marks.marked_by})" if marks.marked_by else ""
        s.edit_note = (f"{name}: {len(pts)} points from {marks.source}{by}, {low_confidence_count(pts)} of low "
                       f"confidence (below {LOW_CONFIDENCE:g}, hollow)")
        s.edit_heat = ""

    def _edited_marks(self):
        return points_to_marks(self.state.edit_points, self.state.edit_map, self._edit_template)

    def save_marks(self):
        """Write the edited marks to ``RUN/view/marks/<scan>.json`` (the marks file format)."""
        from facevis.fit.marks import read_marks, write_marks

        marks = self._edited_marks()
        path = self._edit_marks_path(self.state.edit_scan)
        path.parent.mkdir(parents=True, exist_ok=True)
        write_marks(marks, path)
        read_marks(path)  # what was written reads back
        self.state.edit_note = (f"saved {path}"
                                + (f", {len(marks.low_confidence())} points of low confidence left to check"
                                   if not marks.all_confident else ""))
        return path

    def refit(self):
        """Fit the edited scan again with the edited marks; show its fit heatmap and numbers."""
        import tempfile

        from facevis.fit.quality import fit_report
        from facevis.fit.stage import fit_generic_mesh, fitted_generic
        from facevis.render.fit import render_fit_heatmaps

        s = self.state
        name = self._shape(s.edit_scan)
        marks = self._edited_marks()
        scan = self.session.read_scan(name)
        generic = fitted_generic(self.session, self.run / "fit")     # the very mesh the run's fit used
        fitted = fit_generic_mesh(scan, marks, generic=generic)
        rep = fit_report(scan, fitted, crosscheck=False, marks=marks)
        with tempfile.TemporaryDirectory() as tmp:
            render_fit_heatmaps([(name, scan, fitted)], Path(tmp) / "h.png")
            s.edit_heat = png_data_url(read_image(Path(tmp) / "h.png"))
        before = json.loads((self.run / "fit" / "report.json").read_text())["scans"].get(name, {})
        b = before.get("distance", {}).get("rms")
        s.edit_note = (f"refitted {name}: scan-to-mesh RMS {rep['distance']['rms']:.3f} mm"
                       + (f" (run's fit: {b:.3f} mm)" if b is not None else "")
                       + f", {rep['triangles']['n_flipped']} flipped triangles"
                       + (f", {rep['low_confidence']['n_points']} marks of low confidence"
                          if rep["low_confidence"]["n_points"] else ""))
        return rep

    # -- export -----------------------------------------------------------------------------
    def export_png(self):
        """The current 3D view as PNG into ``RUN/view/exports/``; returns the path."""
        from facevis.render.scene import grab, write_png

        p = self.scan_plotter if self.state.tab == "scans" else self.plotter
        if self.state.tab == "scans":
            stamp = f"scan_{self._shape(self.state.scan)}"
        else:
            stamp = f"t{float(self.state.t):.3f}_{self.state.mode}"
        path = self._media_path("exports", f"view_{stamp}.png")
        path.parent.mkdir(parents=True, exist_ok=True)
        write_png(grab(p), path)
        self._add_exports([{"name": path.name, "url": f"/fv/exports/{path.name}"}])
        return path

    def _add_exports(self, links):
        known = {e["url"] for e in self.state.exports}
        self.state.exports = [*self.state.exports, *[e for e in links if e["url"] not in known]]

    def export_figures(self):
        """The figure set (``facevis figures``) into ``RUN/view/exports/figures/``, linked in the page.

        Made in a scratch folder that sees the run's ``fit`` and ``solve``, so
        the run's own ``figures/`` stay as they are; the frame grid at the
        default times of :func:`facevis.pipeline.figures.make_figures` (the paper's
        when the recording spans them, else four frames spread over it).
        """
        import tempfile

        from facevis.pipeline.figures import make_figures

        dest = self._media_path("exports", "figures")
        dest.mkdir(parents=True, exist_ok=True)
        links = []
        with tempfile.TemporaryDirectory() as tmp:
            for part in ("fit", "solve"):
                (Path(tmp) / part).symlink_to((self.run / part).resolve(), target_is_directory=True)
            figs = make_figures(self.session, tmp, times=None)  # the default times of facevis figures
            for _, path in sorted(figs.items()):
                path = Path(path)
                shutil.copyfile(path, dest / path.name)
                links.append({"name": f"figures/{path.name}", "url": f"/fv/exports/figures/{path.name}"})
        self._add_exports(links)
        return dest

    # -- the page ------------------------------------------------------------------------------
    def _guard(self, fn, *, clear: bool = False):
        """Run a handler; a failure is shown in the page and the server stays up.

        ``clear``: the handler is a user's action, so an earlier error is
        taken down first (updates of the time do not hide an error).
        """
        def wrapped(*args, **kwargs):
            try:
                if clear:
                    self.state.error = ""
                return fn(*args, **kwargs)
            except FacevisError as exc:
                self.state.error = str(exc)
            except Exception as exc:  # noqa: BLE001 - shown to the user, logged with its traceback
                log.exception("viewer handler %s failed", getattr(fn, "__name__", fn))
                self.state.error = f"{type(exc).__name__}: {exc}"
            return None
        wrapped.__name__ = getattr(fn, "__name__", "handler")
        return wrapped

    def _action(self, fn):
        return self._guard(fn, clear=True)

    def _shape(self, name) -> str:
        """A scan name from the page, checked against the session (nothing else reaches a path)."""
        if not isinstance(name, str) or name not in self.session.shapes:
            raise InputError(f"no scan named {name!r} in the session")
        return name

    def _media_path(self, *parts) -> Path:
        """A path inside ``RUN/view/`` (refused if it would leave it)."""
        root = self.media.resolve()
        path = root.joinpath(*parts).resolve()
        if not path.is_relative_to(root):
            raise InputError(f"{path}: outside the viewer's folder {root}")
        return path

    def _build_ui(self):
        from trame.ui.vuetify3 import SinglePageLayout
        from trame.widgets import client, html
        from trame.widgets import vtk as vtk_widgets
        from trame.widgets import vuetify3 as v

        server, state, ctrl = self.server, self.state, self.ctrl
        server.enable_module({"serve": {"fv": str(self.media)}})
        g, act = self._guard, self._action

        @state.change("frame")
        def _frame(frame, **_):
            def run():
                k = int(np.clip(int(frame), 0, self.data.times.size - 1))
                if abs(self.data.frame(float(state.t)) - k) > 0:
                    state.t = float(self.data.times[k])
                state.t_text = f"{float(self.data.times[k]):.3f}"
                self._update_frame()
                ctrl.view_update()
            g(run)()

        @state.change("t")
        def _time(t, **_):
            def run():
                k = self.data.frame(float(t))
                if k != int(state.frame):
                    state.frame = k
                else:
                    self._update_video()
            g(run)()

        @state.change("mode", "show_markers", "show_vectors", "cmap", "vmax")
        def _look(**_):
            def run():
                self._apply_colormap()
                self._update_frame()
                ctrl.view_update()
            act(run)()

        @state.change("scan", "show_fitted")
        def _scan(**_):
            def run():
                try:
                    self._show_scan()
                finally:
                    ctrl.scan_view_update()
            act(run)()

        @state.change("tab")
        def _tab(tab, **_):  # a view shown again is drawn again (at its size in the page)
            if tab == "scans":
                ctrl.scan_view_update()
            elif tab == "animation":
                ctrl.view_update()

        @state.change("edit_scan")
        def _edit(**_):
            act(self._load_editor)()

        @ctrl.trigger("mark_drop")
        def _drop(i, x, y):
            def run():
                # a person placed it (confidence 1); a shared mouth corner moves in all its contours
                pts = drop_point(state.edit_points, int(i), x, y, state.edit_map)
                state.edit_points = pts
                state.edit_lines = contour_polylines(pts)
            g(run)()

        def step(n):
            state.frame = int(np.clip(int(state.frame) + n, 0, self.data.times.size - 1))
            if state.playing:
                state.play_cmd = {"action": "pause", "n": time.time()}

        def jump():
            try:
                t = float(state.t_text)
            except (TypeError, ValueError):
                raise InputError(f"{state.t_text!r} is not a time in seconds") from None
            if not float(self.times[0]) - 1e-9 <= t <= float(self.times[-1]) + 1e-9:
                raise InputError(f"time {t} s lies outside the recording ({self.times[0]:.2f}..{self.times[-1]:.2f} s)")
            state.t = t
            state.play_cmd = {"action": "seek", "at": t - float(state.audio_t0), "n": time.time()}

        def play():
            if not state.audio_url:
                raise InputError("this session has no audio to play: step through the frames or move the slider")
            at = max(0.0, float(state.t) - float(state.audio_t0))
            state.play_cmd = {"action": "pause" if state.playing else "play", "at": at, "n": time.time()}

        def on_slider_end(*_):
            state.play_cmd = {"action": "seek", "at": float(state.t) - float(state.audio_t0), "n": time.time()}

        with SinglePageLayout(server) as layout:
            layout.title.set_text(f"facevis: {self.session.name}")
            client.Script(_page_script())
            with layout.toolbar:
                v.VSpacer()
                with v.VBtnToggle(v_model=("tab",), mandatory=True, density="compact", classes="mr-4"):
                    v.VBtn("Animation", value="animation", id="tab-animation")
                    v.VBtn("Scans", value="scans", id="tab-scans")
                    v.VBtn("Marks", value="marks", id="tab-marks")
                v.VBtn("Export PNG", click=act(self.export_png), id="export-png", variant="tonal", classes="mr-2")
                v.VBtn("Export figures", click=act(self.export_figures), id="export-figures", variant="tonal")
            with layout.content:
                with v.VContainer(fluid=True):
                    v.VAlert(v_if=("error",), text=("error",), type="error", density="compact", id="error",
                             classes="mb-2")
                    with html.Div(v_if=("exports.length",), classes="mb-2", id="exports"):
                        html.Span("exports: ")
                        html.A("{{ e.name }}", v_for="e in exports", key="e.url", href=("e.url",),
                               download=True, classes="mr-3")
                    # -- animation --
                    with html.Div(v_show=("tab == 'animation'",), id="panel-animation"):
                        with v.VRow(dense=True):
                            with v.VCol(cols="auto"):
                                with html.Div(style=f"width:{VIEW_SIZE[0]}px;height:{VIEW_SIZE[1]}px",
                                              id="face-view"):
                                    view = vtk_widgets.VtkRemoteView(self.plotter.ren_win, interactive_ratio=1)
                                    ctrl.view_update = view.update
                            with v.VCol(cols="auto"):
                                html.Img(src=("video_src",), v_if=("video_src",), id="video-frame",
                                         style=f"width:{VIEW_SIZE[0]}px;height:{VIEW_SIZE[1]}px;display:block")
                                html.Div("{{ video_note }}", classes="text-caption", id="video-note")
                        with v.VRow(dense=True, align="center"):
                            v.VBtn("-1", click=lambda: step(-1), id="step-back", density="compact")
                            v.VBtn("{{ playing ? 'Pause' : 'Play' }}", click=act(play), id="play",
                                   density="compact", classes="mx-1")
                            v.VBtn("+1", click=lambda: step(1), id="step-fwd", density="compact")
                            v.VSlider(v_model=("frame",), min=0, max=("n_frames - 1",), step=1, hide_details=True,
                                      id="timeline", classes="mx-4", end=on_slider_end, style="min-width:500px")
                            html.Span("frame {{ frame }} / {{ n_frames - 1 }},&nbsp;", id="frame-label")
                            v.VTextField(v_model=("t_text",), label="time (s)", density="compact", hide_details=True,
                                         style="max-width:110px", id="time-field")
                            v.VBtn("Go", click=act(jump), density="compact", id="jump", classes="ml-1")
                        html.Audio(src=("audio_url",), v_if=("audio_url",), id="fv-audio", controls=True,
                                   preload="auto", style="width:640px")
                        with v.VRow(dense=True, align="center"):
                            v.VSelect(v_model=("mode",), items=("[{title: 'textured', value: 'texture'}, "
                                                              "{title: 'error heatmap', value: 'heatmap'}]",),
                                      label="face", density="compact", hide_details=True, style="max-width:180px",
                                      id="mode")
                            v.VCheckbox(v_model=("show_markers",), label="markers", density="compact",
                                        hide_details=True, id="show-markers")
                            v.VCheckbox(v_model=("show_vectors",), label="error vectors", density="compact",
                                        hide_details=True, id="show-vectors")
                            v.VSelect(v_model=("cmap",), items=(list(COLORMAPS),), label="colormap",
                                      density="compact", hide_details=True, style="max-width:150px", id="cmap")
                            v.VSlider(v_model=("vmax",), min=0.1, max=("vmax_max",), step=0.1, label="scale (mm)",
                                      hide_details=True, thumb_label=True, style="max-width:300px", id="vmax")
                        for key, ident in (("weights_png", "weights"), ("wave_png", "waveform")):
                            with html.Div(style="position:relative;display:inline-block", v_if=(key,),
                                          id=f"{ident}-plot"):
                                html.Img(src=(key,), style="display:block;width:900px")
                                html.Div(style=("{position:'absolute', top:0, bottom:0, width:'2px', "
                                                "background:'#D55E00', left: ((plot_x0 + (t - t_min) / "
                                                "(t_max - t_min) * (plot_x1 - plot_x0)) * 100) + '%'}",),
                                         classes=f"{ident}-cursor")
                    # -- scans --
                    with html.Div(v_show=("tab == 'scans'",), id="panel-scans"):
                        with v.VRow(dense=True):
                            with v.VCol(cols="auto"):
                                v.VSelect(v_model=("scan",), items=("shapes",), label="scan", density="compact",
                                          hide_details=True, style="max-width:200px", id="scan-select")
                                v.VCheckbox(v_model=("show_fitted",), label="fitted mesh", density="compact",
                                            hide_details=True, id="show-fitted")
                                with html.Div(style=f"width:{VIEW_SIZE[0]}px;height:{VIEW_SIZE[1]}px",
                                              id="scan-view"):
                                    sview = vtk_widgets.VtkRemoteView(self.scan_plotter.ren_win, interactive_ratio=1)
                                    ctrl.scan_view_update = sview.update
                                html.Div("{{ scan_note }}", classes="text-caption", id="scan-note")
                            with v.VCol(cols="auto"):
                                html.Img(src=("fit_grid",), v_if=("fit_grid",), style="max-width:900px",
                                         id="fit-grid")
                    # -- the mark editor --
                    with html.Div(v_show=("tab == 'marks'",), id="panel-marks"):
                        with v.VRow(dense=True, align="center"):
                            v.VSelect(v_model=("edit_scan",), items=("shapes",), label="scan", density="compact",
                                      hide_details=True, style="max-width:200px", id="edit-scan")
                            v.VBtn("Save marks", click=act(self.save_marks), id="save-marks", classes="mx-2")
                            v.VBtn("Refit", click=act(self.refit), id="refit")
                            html.Span("{{ edit_note }}", classes="ml-4 text-caption", id="edit-note")
                        with v.VRow(dense=True):
                            with v.VCol(cols="auto"):
                                with _svg_element(
                                        "svg", ["width", "height", "viewBox"],
                                        ["pointermove", "pointerup", "pointerleave"],
                                        id="mark-editor", width=720, height=("720 * edit_map.height / "
                                                                            "edit_map.width",),
                                        viewBox=("`0 0 ${edit_map.width} ${edit_map.height}`",),
                                        v_if=("edit_img",), style="touch-action:none;background:#222",
                                        pointermove=("const r = $event.currentTarget.getBoundingClientRect(); "
                                                     "if (drag >= 0) { edit_points[drag].x = ($event.clientX - "
                                                     "r.left) * edit_map.width / r.width; edit_points[drag].y = "
                                                     "($event.clientY - r.top) * edit_map.height / r.height; }"),
                                        pointerup=("if (drag >= 0) { trigger('mark_drop', [drag, "
                                                   "edit_points[drag].x, edit_points[drag].y]); } drag = -1;"),
                                        pointerleave=("if (drag >= 0) { trigger('mark_drop', [drag, "
                                                      "edit_points[drag].x, edit_points[drag].y]); } drag = -1;")):
                                    _svg_element("image", ["href", "x", "y", "width", "height",
                                                           "preserveAspectRatio"],
                                                 href=("edit_img",), x=0, y=0, width=("edit_map.width",),
                                                 height=("edit_map.height",), preserveAspectRatio="none")
                                    _svg_element("polyline", ["points", "fill", "stroke",
                                                              ("stroke_width", "stroke-width")],
                                                 v_for="l in edit_lines", key="l.name", points=("l.points",),
                                                 fill="none", stroke="yellow", stroke_width=0.6)
                                    _svg_element("circle", ["cx", "cy", "r", "fill", "stroke",
                                                            ("stroke_width", "stroke-width")], ["pointerdown"],
                                                 v_for="(p, i) in edit_points", key="i", cx=("p.x",), cy=("p.y",),
                                                 # low confidence: a hollow orange ring (its inside still
                                                 # takes the pointer: a transparent fill, not none)
                                                 r=("(p.kind == 'marker' ? 2.2 : 1.4) + (p.low ? 0.4 : 0)",),
                                                 fill=(f"p.low ? 'rgba(0,0,0,0)' : (p.kind == 'marker' ? "
                                                       f"'{MARK_COLOURS['marker']}' : '{MARK_COLOURS['contour']}')",),
                                                 stroke=(f"p.low ? '{MARK_COLOURS['low']}' : 'black'",),
                                                 stroke_width=("p.low ? 0.7 : 0.3",),
                                                 classes=("'mark ' + p.kind + (p.low ? ' low' : '')",),
                                                 pointerdown="drag = i;")
                                html.Div(
                                    f"<span style='color:{MARK_COLOURS['contour']}'>&#9679;</span> contour point "
                                    f"&nbsp; <span style='color:{MARK_COLOURS['marker']}'>&#9679;</span> marker "
                                    f"&nbsp; <span style='color:{MARK_COLOURS['low']}'>&#9675;</span> low "
                                    f"confidence (below {LOW_CONFIDENCE:g}; check it, a dragged point gets 1): "
                                    "{{ edit_points.filter((p) => p.low).length }}", v_if=("edit_img",),
                                    classes="text-caption",
                                    style="background:#222;color:#ddd;padding:2px 6px", id="edit-legend")
                            with v.VCol(cols="auto"):
                                html.Img(src=("edit_heat",), v_if=("edit_heat",), style="max-width:520px",
                                         id="edit-heatmap")
        self._apply_colormap()
        self._show_scan_safely()
        g(self._load_editor)()

    def _show_scan_safely(self):
        self._guard(self._show_scan)()

    def start(self, *, port: int = 8080, host: str = "127.0.0.1", open_browser: bool = False, **kwargs):
        """Serve the viewer (blocking) at ``http://host:port/``."""
        self.server.start(port=port, host=host, open_browser=open_browser, timeout=0, **kwargs)

