"""Benchmark: side-by-side export (video | synthesized | error) beside the bare render loop of the same scene.

Issue 5's targets: the export at least 0.7 of the bare render loop, and at least 60 frames/s (real time for
60 Hz data) on 2 cores; peak memory flat in the number of frames.  Two layouts: the default three 640 x 480
panels (1920 x 480) and the issue's 1280 x 480 (two panels, video | error heatmap).  The bare loop renders the
same 3D panels in the same window (updating the face's points and normals) and reads the pixels back, without
decoding the video, computing the error field, composing or encoding; the export does everything.  Peak Python
memory (tracemalloc) is measured for two lengths.
"""

from __future__ import annotations

import tempfile
import time
import tracemalloc
from pathlib import Path

import numpy as np

from facevis.evaluation.camera import read_camera
from facevis.io.session import load_session
from facevis.io.video import VideoWriter, read_video_frames
from facevis.kinematics.solve import solve_session
from facevis.render.animation import COMPARE_PANELS, load_animation, render_compare
from facevis.render.scene import face_actor, grab, plotter, set_points

REPO = Path(__file__).resolve().parents[1]
SESSION = REPO / "sample_data" / "digital_speaker"


def bare_loop(session, solve_dir, panels, n):
    """Render the synthesized face in the export's 3D panels (640 x 480 each) n times, reading the pixels back."""
    data = load_animation(session, solve_dir)
    camera = read_camera(session.camera)
    n3d = sum(p != "video" for p in panels)
    p = plotter((n3d * camera.width, camera.height), shape=(1, n3d))
    meshes = []
    for c in range(n3d):
        p.subplot(0, c)
        meshes.append(face_actor(p, data.basis_meshes[0], data.texture)[0])
        camera.apply_to_plotter(p, clipping_range=(100.0, 1e4))
    grab(p)
    t0 = time.perf_counter()
    for i in range(n):
        pts = data.points(i % data.times.size, frame="lab")
        for m in meshes:
            set_points(m, pts)
        grab(p)
    dt = time.perf_counter() - t0
    p.close()
    return n / dt


def decode_rate(session) -> float:
    """Frames/s of decoding the session's video to RGB (the export's first step), alone."""
    t0 = time.perf_counter()
    n = sum(1 for _ in read_video_frames(session.video))
    return n / (time.perf_counter() - t0)


def encode_rate(size, n=120) -> float:
    """Frames/s of H.264 encoding (x264 ultrafast, the export's preset) of camera-like frames, alone."""
    w, h = size
    rng = np.random.default_rng(0)
    base = rng.integers(0, 255, (h, w, 3), dtype=np.uint8)
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        with VideoWriter(Path(tmp) / "e.mp4", fps=60, size=size, preset="ultrafast") as writer:
            for i in range(n):
                writer.write(np.roll(base, i, axis=1))
        return n / (time.perf_counter() - t0)


def main():
    session = load_session(SESSION)
    with tempfile.TemporaryDirectory() as tmp:
        solve_session(session, tmp, time_series=False)
        solve_dir = Path(tmp) / "solve"
        render_compare(session, solve_dir, Path(tmp) / "warm.mp4", max_frames=5, show_progress=False)  # imports
        for panels in (COMPARE_PANELS, ("video", "error")):
            bare = bare_loop(session, solve_dir, panels, 90)
            t0 = time.perf_counter()
            info = render_compare(session, solve_dir, Path(tmp) / "c.mp4", panels=panels, show_progress=False)
            export = info["n_frames"] / (time.perf_counter() - t0)
            w, h = info["size"]
            dec, enc = decode_rate(session), encode_rate((w, h))
            bound = 1.0 / (1.0 / bare + 1.0 / enc + 1.0 / dec)
            print(f"  alone, in the same run: decoding the 640 x 480 video {dec:.0f} frames/s, encoding {w} x {h} "
                  f"{enc:.0f} frames/s; render, decode and encode each take both cores, so back to back they "
                  f"allow {bound:.0f} frames/s = {bound / bare:.2f} of the bare loop")
            ratio_ok = "ok" if export >= 0.7 * bare else "MISSED"
            print(f"side-by-side export {w} x {h} [{' | '.join(panels)}]: {export:.1f} frames/s  | bare render "
                  f"loop of the same scene {bare:.1f} frames/s  | ratio {export / bare:.2f} (target >= 0.7: "
                  f"{ratio_ok}); target >= 60 frames/s: {'ok' if export >= 60 else 'MISSED'} "
                  f"(llvmpipe, software rendering, {info['n_frames']} frames)")
        peaks = {}
        for n in (30, 120):
            tracemalloc.start()
            render_compare(session, solve_dir, Path(tmp) / f"c{n}.mp4", max_frames=n, show_progress=False)
            peaks[n] = tracemalloc.get_traced_memory()[1] / 2**20
            tracemalloc.stop()
    print(f"peak Python memory: {peaks[30]:.1f} MiB for 30 frames, {peaks[120]:.1f} MiB for 120 frames "
          f"(flat: {'ok' if peaks[120] < 1.5 * peaks[30] + 5 else 'MISSED'})")


if __name__ == "__main__":
    main()
