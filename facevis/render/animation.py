"""The animation: the synthesized face rendered frame by frame into an MP4 with the recording's audio.

Clock: video frame ``n`` of an animation shows marker-clock time
``start + n / fps`` where ``start`` is the time of the first marker frame;
the audio is placed on the same clock (a WAV that starts at
``session.audio_start_s`` is shifted accordingly and padded with silence)
and resampled by :class:`facevis.io.video.VideoWriter`.  Weights and head
poses are taken at the nearest marker frame (60 fps animations of 60 Hz
markers: exactly the frames).  Rendering is streamed: one frame is in
memory at a time.

The face is drawn with the neutral scan's colour map (its void samples
given the colour of the nearest valid one) through the basis mesh's
texture coordinates (the basis meshes share them), seen from the
session's video camera when there is one (so it can be laid beside the
video), else from the front of the face, upright: the face's own front and
up, carried from the scans into the head frame by the registration
(:attr:`AnimationData.front`, :attr:`AnimationData.up`), whatever the lab's
axes.  :func:`render_animation` returns the view it used (``view``, kept in
the run's report).  The scene's pieces are :mod:`facevis.render.scene`'s.
"""

from __future__ import annotations

import numpy as np

from facevis.errors import InputError
from facevis.progress import progress
from facevis.render.scene import (
    BACKGROUND,
    face_actor,
    fill_void_texture,
    front_camera,
    grab,
    heat_actor,
    plotter,
    set_points,
)

__all__ = ["AnimationData", "COMPARE_PANELS", "animation_scale", "draw_overlay", "front_view", "load_animation",
           "marker_field", "render_animation", "render_compare", "render_frames", "view_of"]


class AnimationData:
    """What the renderers need, loaded from a solve folder: basis, weights, head poses, markers, view directions.

    ``front`` and ``up`` are the directions the face looks and up in the
    solve's head frame, from the registrations of the basis (the scans' own
    front and up, :meth:`facevis.kinematics.solve.SolveResult.face_axes`), so
    that a view without a camera is frontal and upright whatever the lab's
    axes; a solve without registrations falls back to the session's
    ``lab_front`` and ``lab_up``, and without those to the usual Z-up lab
    (:data:`facevis.conventions.LAB_UP`; ``view_source`` says which:
    ``"registration"``, ``"session"`` or ``"default"``); ``texture`` is
    the neutral scan's colour map
    with its voids filled (:func:`facevis.render.scene.fill_void_texture`),
    or None.
    """

    def __init__(self, session, solve_dir):
        from facevis.kinematics.solve import SolveResult, read_solve

        result = solve_dir if isinstance(solve_dir, SolveResult) else read_solve(solve_dir)
        self.result = result
        self.times, self.weights, self.shapes = result.times, result.weights, result.shapes
        self.R, self.t = result.R, result.t
        self.markers = result.markers
        self.basis_meshes = result.basis_meshes
        self.basis = result.basis
        self.session = session
        self.marker_nodes = result.marker_nodes
        axes = result.face_axes()
        if axes is not None:
            self.front, self.up = (tuple(float(x) for x in v) for v in axes)
            self.view_source = "registration"
        elif session.lab_front is not None and session.lab_up is not None:
            self.front, self.up = tuple(session.lab_front), tuple(session.lab_up)
            self.view_source = "session"
        else:               # neither registrations nor the manifest's directions: the usual Z-up C3D lab
            from facevis.conventions import LAB_FRONT, LAB_UP, axis_vector

            self.front, self.up = tuple(axis_vector(LAB_FRONT)), tuple(axis_vector(LAB_UP))
            self.view_source = "default"
        scan = session.read_scan(session.shapes[0])
        self.texture = fill_void_texture(scan.texture, scan.valid) if scan.texture is not None else None

    def frame(self, t: float) -> int:
        """Marker frame nearest time ``t``."""
        return int(np.argmin(np.abs(self.times - t)))

    def points(self, k: int, *, frame: str = "lab") -> np.ndarray:
        """Synthesized mesh points of marker frame ``k`` (``"head"`` or ``"lab"`` frame)."""
        from facevis.kinematics.rigid import apply_rigid
        from facevis.kinematics.weights import blend

        w = np.nan_to_num(self.weights[k])
        p = blend(self.basis, w)
        if frame == "head":
            return p
        if not np.all(np.isfinite(self.R[k])):
            return np.full_like(p, np.nan)
        return apply_rigid(self.R[k], self.t[k], p)

    def measured_lab(self, k: int) -> np.ndarray:
        """Measured face markers of frame ``k`` in the lab frame."""
        from facevis.kinematics.rigid import apply_rigid

        return apply_rigid(self.R[k], self.t[k], np.asarray(self.markers.positions[k]))


def load_animation(session, solve_dir) -> AnimationData:
    """Load :class:`AnimationData` from ``solve_dir`` (a run's ``solve`` folder, or its :class:`SolveResult`)."""
    return AnimationData(session, solve_dir)


def _audio_on_marker_clock(session, t0: float, duration: float):
    """The session's audio from marker time ``t0`` for ``duration`` s, as (samples, rate), or (None, None)."""
    from facevis.io.audio import read_wav

    if session.audio is None:
        return None, None
    samples, rate = read_wav(session.audio)
    if samples.ndim > 1:
        samples = samples.mean(axis=1)
    n = int(round(duration * rate))
    start = int(round((t0 - session.audio_start_s) * rate))
    out = np.zeros(n)
    lo, hi = max(start, 0), min(start + n, samples.size)
    if hi > lo:
        out[lo - start:hi - start] = samples[lo:hi]
    return out, rate


def front_view(p, data: AnimationData, size, *, margin: float = 1.25) -> None:
    """Look at the face of the first frame (head frame) from its front, ``data.front`` and ``data.up``.

    The face fills the view (times ``margin``), measured along the view's own
    axes, so the framing does not depend on how the lab's axes lie.

    Parameters
    ----------
    p : pyvista.Plotter
        Its current renderer gets the camera.
    data : AnimationData
    size : tuple of int
        ``(width, height)`` of the viewport.
    margin : float
        How much larger than the face the view is (room to move).
    """
    pts = data.points(0, frame="head")
    pts = pts[np.isfinite(pts).all(axis=1)]
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    front_camera(p, (lo[0], hi[0], lo[1], hi[1], lo[2], hi[2]), size, front=data.front, up=data.up, margin=margin,
                 view_angle=22.0, points=pts)


def _camera_or_front(p, data: AnimationData, camera, size):
    """Look through the session's camera (lab frame) or, without one, at the face in the head frame."""
    if camera is not None:
        camera.apply_to_plotter(p, clipping_range=(100.0, 1e4))
        return "lab"
    front_view(p, data, size)
    return "head"


def view_of(p, frame: str, source: str) -> dict:
    """The view a plotter shows, for the report: its frame, where the camera is, what it looks at, its up.

    ``frame`` is ``"head"`` (the solve's head frame) or ``"lab"``; ``source``
    says where the view came from (``"camera"``: the session's camera;
    ``"registration"``: the face's own front and up; ``"session"``: the
    session's ``[markers] front`` and ``up``).
    """
    cam = p.camera
    return {"frame": frame, "source": source, "position_mm": [float(x) for x in cam.position],
            "focal_point_mm": [float(x) for x in cam.focal_point], "view_up": [float(x) for x in cam.up]}


def render_animation(session, solve_dir, path, *, fps: float | None = None, size=(640, 480), audio: bool = True,
                     show_progress=None) -> dict:
    """Render the synthesized face to an MP4 (H.264, AAC audio) on the marker clock.

    Parameters
    ----------
    session : Session
    solve_dir : path-like
        The ``solve`` folder of a run.
    path : path-like
        The ``.mp4`` to write (atomically).
    fps : float, optional
        Frame rate; default the marker rate (60 fps for 60 Hz markers).
    size : (width, height)
        Frame size; with a session camera, its size (the camera's intrinsics).
    audio : bool
        Include the session's audio on the same clock.

    Returns
    -------
    dict
        ``n_frames``, ``fps``, ``duration_s``, ``start_time_s``, ``has_audio``.
    """
    from facevis.evaluation.camera import read_camera
    from facevis.io.video import VideoWriter

    data = load_animation(session, solve_dir)
    fps = float(data.markers.rate_hz if fps is None else fps)
    camera = read_camera(session.camera) if session.camera is not None else None
    if camera is not None:
        size = (camera.width, camera.height)
    t0 = float(data.times[0])
    duration = float(data.times.size / data.markers.rate_hz)
    n = int(round(duration * fps))
    samples, rate = _audio_on_marker_clock(session, t0, n / fps) if audio else (None, None)
    p = plotter(size)
    try:
        p.set_background(BACKGROUND)
        mesh, _ = face_actor(p, data.basis_meshes[0], data.texture)
        frame_kind = _camera_or_front(p, data, camera, size)
        view = view_of(p, frame_kind, "camera" if camera is not None else data.view_source)
        with VideoWriter(path, fps=fps, size=size, audio=samples, audio_rate=rate, threaded=True) as writer:
            for i in progress(range(n), desc="animation", enable=show_progress):
                k = data.frame(t0 + i / fps)
                set_points(mesh, data.points(k, frame=frame_kind))
                writer.write(grab(p))
    finally:
        p.close()
    return {"n_frames": n, "fps": fps, "duration_s": n / fps, "start_time_s": t0, "has_audio": samples is not None,
            "view": view}


def render_frames(session, solve_dir, times, *, size=(640, 480)) -> list[np.ndarray]:
    """Images of the synthesized face at marker-clock ``times`` (the nearest frames), from the session camera."""
    from facevis.evaluation.camera import read_camera

    data = load_animation(session, solve_dir)
    camera = read_camera(session.camera) if session.camera is not None else None
    if camera is not None:
        size = (camera.width, camera.height)
    from facevis.io.session import check_times

    times = check_times(times, float(data.times[0]), float(data.times[-1]), what="times")
    p = plotter(size)
    images = []
    try:
        p.set_background(BACKGROUND)
        mesh, _ = face_actor(p, data.basis_meshes[0], data.texture)
        kind = _camera_or_front(p, data, camera, size)
        for t in times:
            set_points(mesh, data.points(data.frame(t), frame=kind))
            images.append(grab(p).copy())
    finally:
        p.close()
    return images


def _label(p, text, position="upper_left", size=10):
    return p.add_text(text, position=position, font_size=size, color="white")


class _TextStamp:
    """Text rasterized by VTK's FreeType renderer and blended onto a numpy image (labels on the video panel)."""

    def __init__(self, size: int = 15):
        import vtkmodules.vtkRenderingFreeType  # noqa: F401  (registers the FreeType text backend)
        from vtkmodules.vtkCommonDataModel import vtkImageData
        from vtkmodules.vtkRenderingCore import vtkTextProperty, vtkTextRenderer

        self._renderer = vtkTextRenderer()
        self._prop = vtkTextProperty()
        self._prop.SetFontSize(size)
        self._prop.SetColor(1.0, 1.0, 1.0)
        self._prop.SetShadow(True)
        self._image = vtkImageData()
        self._cache: dict[str, np.ndarray] = {}

    def rgba(self, text: str) -> np.ndarray:
        """The text as an ``(h, w, 4)`` uint8 RGBA image, top row first."""
        if text in self._cache:
            return self._cache[text]
        from vtkmodules.util.numpy_support import vtk_to_numpy

        dims = [0, 0]
        if not self._renderer.RenderString(self._prop, text, self._image, dims, 72):
            raise RuntimeError(f"VTK could not rasterize the text {text!r}")
        nx, ny, _ = self._image.GetDimensions()
        img = vtk_to_numpy(self._image.GetPointData().GetScalars()).reshape(ny, nx, 4)[::-1]
        img = np.ascontiguousarray(img[ny - dims[1]:, :dims[0]]) if dims[1] <= ny else np.ascontiguousarray(img)
        if len(self._cache) < 64:
            self._cache[text] = img
        return img

    def draw(self, image: np.ndarray, text: str, corner: str = "upper_left", margin: int = 6) -> None:
        """Blend ``text`` onto ``image`` (in place) at a corner."""
        rgba = self.rgba(text)
        th, tw = rgba.shape[:2]
        h, w = image.shape[:2]
        th, tw = min(th, h - margin), min(tw, w - margin)
        y0 = margin if corner.startswith("upper") else h - margin - th
        x0 = margin if corner.endswith("left") else w - margin - tw
        a = rgba[:th, :tw, 3:4].astype(np.float32) / 255.0
        region = image[y0:y0 + th, x0:x0 + tw]
        region[:] = (region * (1.0 - a) + rgba[:th, :tw, :3] * a).astype(np.uint8)


COMPARE_PANELS = ("video", "face", "error")


def render_compare(session, solve_dir, path, *, field_fn=None, vmax: float | None = None, overlay: bool = False,
                   panels=COMPARE_PANELS, max_frames: int | None = None, preset: str = "ultrafast",
                   show_progress=None) -> dict:
    """Side by side, per video frame: [original video | synthesized face from the same camera | error heatmap].

    The output runs at the video's frame rate and size per panel, over the
    part of the video that lies within the recording; frame ``k`` of the
    video (marker time ``video_start_s + k / fps``) is shown beside the
    synthesized face of the nearest marker frame.  ``field_fn(data, k)``
    gives the per-vertex error (mm) drawn on the error panel (default
    :func:`marker_field`: the marker residuals spread over the face by
    :func:`facevis.evaluation.fields.marker_error_field`, grey where no marker
    reaches), on one colour scale for the whole video (``vmax``, default
    :func:`animation_scale`).  With ``overlay`` the video panel also shows
    the synthesized wireframe and marker nodes (red) and the measured
    markers (white) projected through the camera.  ``panels`` chooses the
    panels and their order from ``"video"``, ``"face"`` and ``"error"``
    (default all three: 3 x 640 x 480 for a 640 x 480 video; two panels give
    1280 x 480).  Labels on every panel and the time stamp (video time,
    video frame, marker frame) on the first; the recording's audio on the
    same clock.  ``max_frames`` stops after that many frames (for previews
    and benchmarks); ``preset`` is x264's speed preset (``"ultrafast"``: on
    2 cores the encoder shares the processors with the software renderer).

    The 3D panels are rendered in one window (one viewport each, one
    render and one read-back per frame); the video panel is composed in
    numpy, with its labels rasterized by VTK's text renderer, so the video
    never travels through the GPU.

    Raises
    ------
    InputError
        No video or camera in the session, a camera of another size than
        the video, a video that does not cover the recording, or unknown
        panels.
    """
    from facevis.evaluation.camera import read_camera
    from facevis.io.video import VideoWriter, probe_video, read_video_frames

    panels = tuple(panels)
    if not panels or len(set(panels)) != len(panels) or not set(panels) <= set(COMPARE_PANELS):
        raise InputError(f"panels {','.join(panels) or '(none)'}: choose distinct panels from "
                         f"{', '.join(COMPARE_PANELS)}")
    if session.video is None or session.camera is None:
        raise InputError(f"{session.manifest}: [video] needs a file and a camera for the side-by-side comparison")
    data = load_animation(session, solve_dir)
    camera = read_camera(session.camera)
    info = probe_video(session.video)
    fps = info["fps"]
    w, h = info["width"], info["height"]
    if (w, h) != (camera.width, camera.height):
        raise InputError(f"{session.camera}: camera is {camera.width} x {camera.height} but the video "
                         f"{session.video} is {w} x {h}")
    vt = session.video_start_s + np.arange(info["n_frames"]) / fps
    if vt[0] > data.times[0] + 1.0 / fps or vt[-1] < data.times[-1] - 1.0 / fps:
        raise InputError(f"{session.video}: the video covers {vt[0]:.2f}..{vt[-1]:.2f} s of the marker clock, "
                         f"shorter than the recording ({data.times[0]:.2f}..{data.times[-1]:.2f} s)")
    inside = np.nonzero((vt >= data.times[0]) & (vt <= data.times[-1]))[0]
    if max_frames is not None:
        inside = inside[:max_frames]
    if field_fn is None:
        field_fn = marker_field
    if vmax is None:
        vmax = animation_scale(data)
    samples, rate = _audio_on_marker_clock(session, float(vt[inside[0]]), inside.size / fps)
    rendered = [p for p in panels if p != "video"]
    size = (len(panels) * w, h)
    text = _TextStamp()
    stamp_on_video = panels[0] == "video"
    p = plotter((len(rendered) * w, h), shape=(1, len(rendered))) if rendered else None
    face = heat = t_text = None
    try:
        for c, kind in enumerate(rendered):
            p.subplot(0, c)
            p.set_background(BACKGROUND)
            if kind == "face":
                face, _ = face_actor(p, data.basis_meshes[0], data.texture)
                _label(p, "synthesized (same camera)")
            else:
                heat, _ = heat_actor(p, data.basis_meshes[0], vmax)
                _label(p, "marker-based error (grey: no marker near)")
            camera.apply_to_plotter(p, clipping_range=(100.0, 1e4))
            if c == 0 and not stamp_on_video:
                t_text = _label(p, "", position="lower_left")
        frames = read_video_frames(session.video, inside, prefetch=4)
        out = np.empty((h, size[0], 3), np.uint8)
        with VideoWriter(path, fps=fps, size=size, audio=samples, audio_rate=rate, preset=preset,
                         threaded=True) as writer:
            for kv, rgb in progress(frames, total=inside.size, desc="compare", enable=show_progress):
                k = data.frame(float(vt[kv]))
                stamp = f"t = {vt[kv]:.3f} s (video frame {kv}, marker frame {k})"
                pts = data.points(k, frame="lab")
                if face is not None:
                    set_points(face, pts)
                if heat is not None:
                    set_points(heat, pts)
                    heat.point_data["error_mm"][:] = field_fn(data, k)
                    heat.GetPointData().GetArray("error_mm").Modified()
                if t_text is not None:
                    t_text.SetText(0, stamp)
                image3d = grab(p) if p is not None else None
                c3d = 0
                for c, kind in enumerate(panels):
                    panel = out[:, c * w:(c + 1) * w]
                    if kind == "video":
                        panel[:] = draw_overlay(rgb, camera, data, k) if overlay else rgb
                        text.draw(panel, "original video" + (" + synthesized overlay" if overlay else ""))
                        if stamp_on_video:
                            text.draw(panel, stamp, corner="lower_left")
                    else:
                        panel[:] = image3d[:, c3d * w:(c3d + 1) * w]
                        c3d += 1
                writer.write(out)
    finally:
        if p is not None:
            p.close()
    return {"n_frames": int(inside.size), "fps": fps, "size": list(size), "panels": list(panels),
            "has_audio": samples is not None}


def _edges(faces) -> np.ndarray:
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    return np.unique(np.sort(e, axis=1), axis=0)


def _disc(img, uv, radius, color):
    h, w = img.shape[:2]
    r = int(np.ceil(radius))
    dy, dx = np.mgrid[-r:r + 1, -r:r + 1]
    inside = dx * dx + dy * dy <= radius * radius
    for u, v in uv[np.all(np.isfinite(uv), axis=1)]:
        x = np.floor(u).astype(int) + dx[inside]
        y = np.floor(v).astype(int) + dy[inside]
        ok = (x >= 0) & (x < w) & (y >= 0) & (y < h)
        img[y[ok], x[ok]] = color


def draw_overlay(image, camera, data: AnimationData, k: int) -> np.ndarray:
    """The video frame with the synthesized wireframe (thin, translucent), marker nodes and measured markers.

    Everything is projected through ``camera`` (lab frame); the lines are
    sampled every half pixel, so no drawing library is needed.
    """
    img = np.array(image, copy=True)
    pts = data.points(k, frame="lab")
    if not np.all(np.isfinite(pts)):
        return img
    uv = camera.project(pts)
    edges = _edges(data.basis_meshes[0].regular_faces)
    a, b = uv[edges[:, 0]], uv[edges[:, 1]]
    n = np.clip(np.ceil(2 * np.linalg.norm(b - a, axis=1)).astype(int), 1, 400)
    s = np.repeat(np.arange(len(edges)), n)
    f = (np.arange(n.sum()) - np.repeat(np.cumsum(n) - n, n)) / np.repeat(n, n)
    line = a[s] + f[:, None] * (b[s] - a[s])
    x, y = np.floor(line[:, 0]).astype(int), np.floor(line[:, 1]).astype(int)
    ok = (x >= 0) & (x < img.shape[1]) & (y >= 0) & (y < img.shape[0])
    img[y[ok], x[ok]] = (0.5 * img[y[ok], x[ok]] + 0.5 * np.array([255, 255, 160])).astype(np.uint8)
    _disc(img, camera.project(data.measured_lab(k)), 3.0, np.array([255, 255, 255], np.uint8))
    _disc(img, uv[data.marker_nodes], 2.0, np.array([230, 40, 40], np.uint8))
    return img


def marker_field(data: AnimationData, k: int, *, radius: float = 20.0) -> np.ndarray:
    """The marker-based error field of frame ``k`` (mm, NaN where no marker reaches)."""
    from facevis.evaluation.fields import marker_error_field

    p = data.points(k, frame="head")
    synth = p[data.marker_nodes]
    residual = np.linalg.norm(synth - np.asarray(data.markers.positions[k]), axis=1)
    return marker_error_field(p, synth, residual, radius=radius)[0]


def animation_scale(data: AnimationData, *, percentile: float = 99.0) -> float:
    """One colour scale (mm) for a whole animation: the ``percentile`` of every marker residual, rounded up."""
    from facevis.kinematics.weights import blend
    from facevis.render.colors import fixed_scale

    synth = blend(data.basis[:, data.marker_nodes], np.nan_to_num(data.weights))
    return fixed_scale(np.linalg.norm(synth - np.asarray(data.markers.positions), axis=2), percentile=percentile)
