"""Benchmark: side-by-side export (video | synthesized | error) beside the bare render loop of the same scene.

Issue 5's targets: the export at least 0.7 of the bare render loop, and at least 60 frames/s (real time for
60 Hz data) on 2 cores; peak memory flat in the number of frames.  The bare loop renders the same three-panel
scene (updating the face's points) and takes its screenshots, without decoding the video, computing the error
field or encoding; the export does everything.  Peak Python memory (tracemalloc) is measured for two lengths.
"""

from __future__ import annotations

import tempfile
import time
import tracemalloc
from pathlib import Path

import numpy as np

from facevis.animate import _face_actor, _plotter, load_animation, render_compare
from facevis.camera import read_camera
from facevis.session import load_session
from facevis.solve import solve_session

REPO = Path(__file__).resolve().parents[1]
SESSION = REPO / "sample_data" / "digital_speaker"


def bare_loop(session, solve_dir, n):
    """Render the synthesized face in three 640 x 480 panels n times, taking the screenshot."""
    data = load_animation(session, solve_dir)
    camera = read_camera(session.camera)
    p = _plotter((3 * camera.width, camera.height), shape=(1, 3))
    meshes = []
    for c in range(3):
        p.subplot(0, c)
        meshes.append(_face_actor(p, data))
        camera.apply_to_plotter(p, clipping_range=(100.0, 1e4))
    t0 = time.perf_counter()
    for i in range(n):
        pts = data.points(i % data.times.size, frame="lab")
        for m in meshes:
            m.points = pts
        p.render()
        np.asarray(p.screenshot(return_img=True))
    dt = time.perf_counter() - t0
    p.close()
    return n / dt


def main():
    session = load_session(SESSION)
    with tempfile.TemporaryDirectory() as tmp:
        solve_session(session, tmp, time_series=False)
        solve_dir = Path(tmp) / "solve"
        bare = bare_loop(session, solve_dir, 60)
        t0 = time.perf_counter()
        info = render_compare(session, solve_dir, Path(tmp) / "c.mp4")
        export = info["n_frames"] / (time.perf_counter() - t0)
        peaks = {}
        for n in (30, 120):
            tracemalloc.start()
            render_compare(session, solve_dir, Path(tmp) / f"c{n}.mp4", max_frames=n)
            peaks[n] = tracemalloc.get_traced_memory()[1] / 2**20
            tracemalloc.stop()
    w, h = info["size"]
    ratio_ok = "ok" if export >= 0.7 * bare else "MISSED"
    print(f"side-by-side export {w} x {h}: {export:.1f} frames/s  | bare render loop of the same scene "
          f"{bare:.1f} frames/s  | ratio {export / bare:.2f} (target >= 0.7: {ratio_ok})"
          f"; target >= 60 frames/s: {'ok' if export >= 60 else 'MISSED'} (llvmpipe, software rendering)")
    print(f"peak Python memory: {peaks[30]:.1f} MiB for 30 frames, {peaks[120]:.1f} MiB for 120 frames "
          f"(flat: {'ok' if peaks[120] < 1.5 * peaks[30] + 5 else 'MISSED'})")


if __name__ == "__main__":
    main()
