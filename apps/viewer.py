"""The facevis browser viewer: a run inspected in the browser, in sync with its video and audio.

A trame application (trame-vtk for the 3D views, rendered on the server
with VTK and streamed as images, trame-vuetify for the page).  Three tabs:

Animation
    The synthesized face (textured, or the marker-based error heatmap with
    its colour bar; marker glyphs and error vectors on demand; colormap and
    scale), the original video frame of the same time beside it, the
    weights of the basis shapes and the audio waveform with a time cursor,
    and the timeline: a slider, frame stepping, a jump to a time, play and
    pause with the recording's audio playing in the browser (the audio
    clock drives the frames).
Scans
    The basis scans, each coloured by its signed distance to its fitted
    mesh (the fit heatmap, one scale), and the run's heatmap grid.
Marks
    The feature-mark editor: a scan's texture unwrapped in (theta, height)
    with its feature contours and marker points; drag them, save the marks
    (the same file format, into ``RUN/view/marks/``: the session's files are
    never overwritten), refit that scan and see its fit heatmap change.

Export: the current 3D view as PNG and the figure set, into
``RUN/view/exports/``, offered as downloads.

Safety: the server binds 127.0.0.1 unless told otherwise; the only folder
it serves is ``RUN/view/`` (media it writes itself: the audio, exports);
everything else reaches the page through the trame state; names from the
page (a scan) are checked against the session; a damaged file shows an
error in the page and the server stays up.
"""

from __future__ import annotations

import base64
import io
import json
import logging
import math
import shutil
import time
from pathlib import Path

import numpy as np

from facevis.errors import FacevisError, InputError

log = logging.getLogger("facevis")

#: Colormaps offered for the error heatmap (perceptually uniform).
COLORMAPS = ("viridis", "cividis", "magma", "inferno", "plasma")
VIEW_SIZE = (640, 480)


# --------------------------------------------------------------------------------------------
# What the viewer shows, loaded from a run folder (no trame here: testable on its own)
# --------------------------------------------------------------------------------------------

def resolve_run(path, *, out=None, show_progress=None):
    """The session and run folder of ``path``: a run folder, or a session (its missing outputs are made).

    A run folder holds ``session.json`` (its ``root`` names the session)
    and ``solve/``; a session folder holds ``session.toml``; for a session,
    the run goes to ``out`` (default ``out/view/<session name>`` under the
    current folder).  A run is complete when its solve folder holds every
    file :func:`facevis.kinematics.solve.read_solve` needs (:data:`facevis.kinematics.solve.SOLVE_FILES`
    and a basis mesh per shape) and ``fit/report.json`` exists; otherwise
    (no run yet, or one made before a file was added, such as
    ``held_out.csv``) fit, solve and the figures run there, as every verb
    runs: the folder and the session are checked first, and the outputs are
    staged, so a failure leaves the folder as it was.
    """
    from facevis.io.session import load_session

    path = Path(path)
    if (path / "session.json").is_file():
        try:
            root = json.loads((path / "session.json").read_text())["root"]
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise InputError(f"{path / 'session.json'}: not the session summary of a run ({exc})") from None
        session = load_session(root)
        run = path
    else:
        session = load_session(path)
        run = Path(out) if out is not None else Path("out") / "view" / session.name
    missing = missing_run_files(session, run)
    if missing:
        _make_run(session, run, missing, show_progress=show_progress)
    return session, run


def missing_run_files(session, run) -> list[str]:
    """The files of a complete run (fit and solve, as the viewer reads them) that ``run`` lacks, relative to it."""
    from facevis.kinematics.solve import SOLVE_FILES

    run = Path(run)
    needed = ["fit/report.json", *(f"solve/{name}" for name in SOLVE_FILES),
              *(f"solve/basis/{shape}.vtp" for shape in session.shapes)]
    return [rel for rel in needed if not (run / rel).is_file()]


def _make_run(session, run: Path, missing: list[str], *, show_progress=None) -> None:
    """Fit, solve and the figures into ``run`` (checked first, staged), saying why in the log."""
    from facevis.files import check_output_folder, staged_folder
    from facevis.pipeline.run import run_pipeline
    from facevis.pipeline.validate import check_session

    inputs = session.inputs()
    check_output_folder(run, inputs)  # the cheap check first, then every input of the run
    check_session(session, stages=("fit", "solve"), show_progress=show_progress)
    if not (run / "fit").exists() and not (run / "solve").exists():
        why = "holds no run"
    else:
        shown = ", ".join(missing[:3]) + (f" and {len(missing) - 3} more" if len(missing) > 3 else "")
        why = f"holds an incomplete or older run (no {shown})"
    log.info("%s %s: running fit, solve and the figures there", run, why)
    with staged_folder(run, inputs=inputs) as stage:
        run_pipeline(session, stage, video=False, crosscheck=False, check=False, show_progress=show_progress)


def _png_data_url(rgb: np.ndarray) -> str:
    from PIL import Image  # matplotlib's own dependency: in-memory encoding for the page

    buf = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(rgb)).save(buf, format="PNG")
    return "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode()


def _jpeg_data_url(rgb: np.ndarray, quality: int = 85) -> str:
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(rgb)).save(buf, format="JPEG", quality=quality)
    return "data:image/jpeg;base64," + base64.b64encode(buf.getvalue()).decode()


def _figure_data_url(fig) -> str:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100)
    return "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode()


def time_plots(times, weights, names, audio=None, audio_rate=None, audio_start=0.0, *, width_in=6.4):
    """The weights and waveform plots as PNG data URLs, and where their time axes lie (fractions of the width).

    Returns ``{"weights": url, "waveform": url or None, "x0": .., "x1": .., "t0": .., "t1": ..}``;
    time ``t`` is at ``x0 + (t - t0) / (t1 - t0) * (x1 - x0)`` of the image width, so the page draws
    the cursor without redrawing the plots.
    """
    from facevis.figures.style import figure_style, new_figure

    t0, t1 = float(times[0]), float(times[-1])
    out = {"t0": t0, "t1": t1}
    with figure_style():
        fig = new_figure((width_in, 1.9), layout=None)
        ax = fig.add_axes((0.08, 0.2, 0.74, 0.72))
        for j, n in enumerate(names):
            ax.plot(times, weights[:, j], label=n)
        ax.set_xlim(t0, t1)
        ax.set_ylabel("weight")
        ax.set_xlabel("time (s)")
        ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=6, ncol=1)
        out["weights"] = _figure_data_url(fig)
        box = ax.get_position()
        out["x0"], out["x1"] = float(box.x0), float(box.x1)
        out["waveform"] = None
        if audio is not None:
            fig = new_figure((width_in, 1.2), layout=None)
            ax = fig.add_axes((0.08, 0.3, 0.74, 0.62))
            ta = audio_start + np.arange(audio.size) / audio_rate
            keep = (ta >= t0) & (ta <= t1)
            step = max(1, int(keep.sum() // 4000))
            ax.plot(ta[keep][::step], audio[keep][::step], color="0.25", lw=0.5)
            ax.set_xlim(t0, t1)
            ax.set_ylabel("audio")
            ax.set_xlabel("time (s)")
            out["waveform"] = _figure_data_url(fig)
    return out


def editor_image(scan, marks, *, margin_rad=0.25, margin_mm=15.0, scale_mm_per_rad=90.0):
    """The unwrapped texture of a scan around its marks, for the mark editor.

    The image runs in theta decreasing to the right (the speaker's right on
    the viewer's left, as in a frontal view) and height upward; returns the
    PNG data URL and the mapping ``{"theta_max", "height_max", "sx", "width",
    "height"}`` between (theta, height) and the SVG's coordinates:
    ``X = (theta_max - theta) * sx`` (mm, ``sx`` = ``scale_mm_per_rad``),
    ``Y = height_max - height``.
    """
    from facevis.render.scene import fill_void_texture

    pts = np.concatenate([*marks.contours.values(), *[p[None] for p in marks.markers.values()]])
    th0, th1 = pts[:, 0].min() - margin_rad, pts[:, 0].max() + margin_rad
    h0, h1 = pts[:, 1].min() - margin_mm, pts[:, 1].max() + margin_mm
    lg = np.nonzero((scan.theta >= th0) & (scan.theta <= th1))[0]
    lt = np.nonzero((scan.height >= h0) & (scan.height <= h1))[0]
    if lg.size < 2 or lt.size < 2:
        raise InputError(f"{scan.source}: the marks lie outside the scan")
    tex = scan.texture if scan.texture is not None else np.full(scan.radius.shape + (3,), 128, np.uint8)
    tex = fill_void_texture(tex, scan.valid) if scan.texture is not None else tex
    img = tex[lg[::-1]][:, lt[::-1]].transpose(1, 0, 2)               # rows: height down; cols: theta down
    theta_max, height_max = float(scan.theta[lg[-1]]), float(scan.height[lt[-1]])
    theta_min, height_min = float(scan.theta[lg[0]]), float(scan.height[lt[0]])
    return _png_data_url(img), {"theta_max": theta_max, "height_max": height_max, "sx": scale_mm_per_rad,
                                "width": (theta_max - theta_min) * scale_mm_per_rad,
                                "height": height_max - height_min}


def marks_to_points(marks, mapping) -> list[dict]:
    """Every contour point and marker as an editable point in SVG coordinates."""
    out = []
    for name, pts in marks.contours.items():
        for i, (th, h) in enumerate(np.asarray(pts)):
            out.append({"kind": "contour", "name": name, "index": i,
                        "x": (mapping["theta_max"] - th) * mapping["sx"], "y": mapping["height_max"] - h})
    for name, (th, h) in marks.markers.items():
        out.append({"kind": "marker", "name": name, "index": 0,
                    "x": (mapping["theta_max"] - th) * mapping["sx"], "y": mapping["height_max"] - h})
    return out


def points_to_marks(points, mapping, template):
    """The marks of edited points (the inverse of :func:`marks_to_points`)."""
    from facevis.fit.marks import Marks

    contours = {k: np.array(v, dtype=np.float64, copy=True) for k, v in template.contours.items()}
    markers = {k: np.array(v, dtype=np.float64, copy=True) for k, v in template.markers.items()}
    for p in points:
        th = mapping["theta_max"] - float(p["x"]) / mapping["sx"]
        h = mapping["height_max"] - float(p["y"])
        if not (math.isfinite(th) and math.isfinite(h)):
            raise InputError(f"mark {p.get('name')!r}: not a finite position")
        if p["kind"] == "contour":
            if p["name"] not in contours or not 0 <= int(p["index"]) < len(contours[p["name"]]):
                raise InputError(f"no contour point {p['name']!r}[{p['index']}] in the marks")
            contours[p["name"]][int(p["index"])] = (th, h)
        else:
            if p["name"] not in markers:
                raise InputError(f"no marker {p['name']!r} in the marks")
            markers[p["name"]] = np.array([th, h])
    return Marks(contours=contours, markers=markers, scan=template.scan, source=template.source)


def contour_polylines(points) -> list[dict]:
    """SVG polylines of the contours of edited points."""
    lines: dict[str, list] = {}
    for p in points:
        if p["kind"] == "contour":
            lines.setdefault(p["name"], []).append((p["index"], p["x"], p["y"]))
    return [{"name": k, "points": " ".join(f"{x:.2f},{y:.2f}" for _, x, y in sorted(v))} for k, v in lines.items()]


# --------------------------------------------------------------------------------------------
# The trame application
# --------------------------------------------------------------------------------------------

_SCRIPT = r"""
(function () {
  // the audio element's clock drives the viewer's time while it plays
  let last = 0;
  function audio() { return document.getElementById('fv-audio'); }
  function loop() {
    const a = audio();
    if (!a || a.paused || !window.trame || !window.trame.state) { return; }
    const now = performance.now();
    if (now - last > 40) {
      last = now;
      const t0 = window.trame.state.get('audio_t0') || 0;
      window.trame.state.set('t', t0 + a.currentTime);
    }
    requestAnimationFrame(loop);
  }
  document.addEventListener('play', function (e) {
    if (e.target && e.target.id === 'fv-audio') {
      window.trame.state.set('playing', true);
      requestAnimationFrame(loop);
    }
  }, true);
  document.addEventListener('pause', function (e) {
    if (e.target && e.target.id === 'fv-audio') { window.trame.state.set('playing', false); }
  }, true);
  function hook() {
    if (!window.trame || !window.trame.state) { setTimeout(hook, 200); return; }
    // the server asks for play, pause or a seek through these counters
    window.trame.state.watch(['play_cmd'], function (cmd) {
      const a = audio();
      if (!a || !cmd) { return; }
      if (cmd.action === 'play') { a.currentTime = cmd.at; a.play().catch(function () {}); }
      else if (cmd.action === 'pause') { a.pause(); }
      else if (cmd.action === 'seek') { a.currentTime = cmd.at; }
    });
  }
  hook();
})();
"""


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
    """The viewer of one run (see the module docstring); :meth:`start` serves it."""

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
                s.fit_grid = _png_data_url(_oiio_read(grid))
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
            s.video_src = _jpeg_data_url(rgb)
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
        from facevis.pipeline.figures import read_fitted_mesh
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
        s.edit_note = f"{name}: {len(pts)} points from {marks.source}"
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
        self.state.edit_note = f"saved {path}"
        return path

    def refit(self):
        """Fit the edited scan again with the edited marks; show its fit heatmap and numbers."""
        import tempfile

        from facevis.fit.generic import read_generic
        from facevis.fit.quality import fit_report
        from facevis.fit.stage import fit_generic_mesh
        from facevis.render.fit import render_fit_heatmaps

        s = self.state
        name = self._shape(s.edit_scan)
        marks = self._edited_marks()
        scan = self.session.read_scan(name)
        generic = read_generic(self.session.generic_mesh, self.session.generic_contours)
        fitted = fit_generic_mesh(scan, marks, generic=generic)
        rep = fit_report(scan, fitted, crosscheck=False)
        with tempfile.TemporaryDirectory() as tmp:
            render_fit_heatmaps([(name, scan, fitted)], Path(tmp) / "h.png")
            s.edit_heat = _png_data_url(_oiio_read(Path(tmp) / "h.png"))
        before = json.loads((self.run / "fit" / "report.json").read_text())["scans"].get(name, {})
        b = before.get("distance", {}).get("rms")
        s.edit_note = (f"refitted {name}: scan-to-mesh RMS {rep['distance']['rms']:.3f} mm"
                       + (f" (run's fit: {b:.3f} mm)" if b is not None else "")
                       + f", {rep['triangles']['n_flipped']} flipped triangles")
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
                pts = list(state.edit_points)
                i_ = int(i)
                if not 0 <= i_ < len(pts):
                    raise InputError(f"no mark number {i}")
                w, h = state.edit_map["width"], state.edit_map["height"]
                pts[i_] = {**pts[i_], "x": float(np.clip(float(x), 0, w)), "y": float(np.clip(float(y), 0, h))}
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
            client.Script(_SCRIPT)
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
                                                 r=("p.kind == 'marker' ? 2.2 : 1.4",),
                                                 fill=("p.kind == 'marker' ? 'cyan' : 'yellow'",),
                                                 stroke="black", stroke_width=0.3,
                                                 classes=("p.kind == 'marker' ? 'mark marker' : 'mark contour'",),
                                                 pointerdown="drag = i;")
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


def _oiio_read(path) -> np.ndarray:
    import OpenImageIO as oiio

    buf = oiio.ImageBuf(str(path))
    if buf.has_error:
        raise InputError(f"{path}: not a readable image ({buf.geterror()})")
    px = buf.get_pixels(oiio.UINT8)
    if px is None or px.size == 0:
        raise InputError(f"{path}: not a readable image")
    return np.ascontiguousarray(px[..., :3])
