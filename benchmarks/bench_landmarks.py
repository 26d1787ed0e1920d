"""Benchmark: automatic marks of the digital speaker's 8 scans, and face landmarks of a 640 x 480 video.

Automatic marks: :func:`facevis.pipeline.automarks.auto_mark_session` on the 8 scans (no figures), as
``facevis marks auto --no-figures`` runs it after its start-up, beside the part that is the model's alone
(the frontal render, the landmarks and their cast onto each scan) measured in the same run.  Target: the 8
scans in under 10 s.  It also prints the median error per contour against the truth.

Video landmarks: :func:`facevis.landmarks.video.video_landmarks` on the digital speaker's video (640 x 480,
tracked from frame to frame), beside decoding the same frames alone, in the same run.  Target: >= 30
frames/s.

Run it as ``python benchmarks/bench_landmarks.py``; ``benchmarks/run.py`` calls :func:`main`.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SPEAKER = ROOT / "sample_data" / "digital_speaker"
TARGET_MARKS_S = 10.0
TARGET_FPS = 30.0


def _best(fn, repeat: int = 2) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def bench_marks() -> None:
    from facevis.io.scans import scan_to_mesh
    from facevis.io.session import load_session
    from facevis.landmarks.model import FaceLandmarker
    from facevis.pipeline.automarks import auto_mark_session
    from facevis.render.landmarks import landmarks_on_scan

    session = load_session(SPEAKER)
    landmarker = FaceLandmarker()
    landmarks_on_scan(session.read_scan("neutral"), scan_to_mesh(session.read_scan("neutral")), landmarker)  # warm-up

    def model_only():
        for name in session.shapes:
            scan = session.read_scan(name)
            landmarks_on_scan(scan, scan_to_mesh(scan), landmarker)

    with tempfile.TemporaryDirectory() as tmp:
        report = {}

        def whole():
            report.update(auto_mark_session(session, tmp, figures=False))

        t_model = _best(model_only)
        t_whole = _best(whole)
    n = len(session.shapes)
    print(f"auto marks, {n} scans: {t_whole:.2f} s ({t_whole / n:.2f} s per scan; target < {TARGET_MARKS_S:g} s) "
          f"{'MET' if t_whole < TARGET_MARKS_S else 'NOT MET'}")
    print(f"   baseline, the model alone (render, landmarks, cast): {t_model:.2f} s")
    per = {}
    for entry in report["scans"].values():
        for k, v in entry["median_error_mm"].items():
            per.setdefault(k, []).append(v)
    print("   median error against the truth (mm, median over the scans; targets 1.0 eyes/lips/nose, 2.0 rest):")
    print("   " + ", ".join(f"{k} {np.median(v):.2f}" for k, v in per.items()))


def bench_video() -> None:
    from facevis.io.video import VideoSource
    from facevis.landmarks.model import FaceLandmarker
    from facevis.landmarks.video import video_landmarks

    video = SPEAKER / "recording" / "video.mp4"
    landmarker = FaceLandmarker()

    def decode():
        with VideoSource(video) as src:
            for _ in src.frames():
                pass

    result = {}

    def track():
        result["r"] = video_landmarks(video, landmarker=landmarker, show_progress=False)

    t_decode = _best(decode)
    t_track = _best(track)
    r = result["r"]
    fps = r.n_frames / t_track
    print(f"video landmarks, {r.width} x {r.height}, {r.n_frames} frames: {fps:.1f} frames/s (target >= "
          f"{TARGET_FPS:g}) {'MET' if fps >= TARGET_FPS else 'NOT MET'}; {int(r.found.sum())} frames with "
          f"landmarks, the detector ran on {int(r.detected.sum())}")
    print(f"   baseline, decoding alone: {r.n_frames / t_decode:.1f} frames/s")


def main() -> None:
    bench_marks()
    bench_video()


if __name__ == "__main__":
    main()
