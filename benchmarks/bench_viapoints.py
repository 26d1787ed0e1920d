"""Benchmark: via-point compression of the digital speaker's recording, and of a 10-minute recording.

Issue 6's targets: the digital speaker's recording (23 markers x 300 frames) within 0.5 s; a 10-minute
recording (36,000 frames at 60 Hz) with time growing about linearly.  The long recordings are the digital
speaker's played forward and backward in turn (no jumps), so their motion is as complex as the original's.
Joint mode, 0.3 mm RMS; the principal-component mode is timed beside it.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from facevis.io.markers import MarkerData, read_markers
from facevis.io.session import load_session
from facevis.kinematics.viapoints import compress_markers

REPO = Path(__file__).resolve().parents[1]
SESSION = REPO / "sample_data" / "digital_speaker"


def tiled(markers: MarkerData, n_frames: int) -> MarkerData:
    """The recording repeated forward, backward, forward ... to ``n_frames`` frames."""
    y = np.asarray(markers.positions)
    reps = int(np.ceil(n_frames / y.shape[0]))
    parts = [y if r % 2 == 0 else y[::-1] for r in range(reps)]
    return MarkerData(np.concatenate(parts)[:n_frames], markers.names, markers.rate_hz)


def timed(markers, **kw):
    t0 = time.perf_counter()
    via = compress_markers(markers, tol=0.3, **kw)
    return time.perf_counter() - t0, via.stats


def main():
    markers = read_markers(load_session(SESSION).markers)
    timed(markers)  # warm up (imports)
    best = min(timed(markers)[0] for _ in range(3))
    _, s = timed(markers)
    print(f"digital speaker ({markers.n_markers} markers x {markers.n_frames} frames), joint, 0.3 mm: "
          f"{best:.3f} s (target <= 0.5 s: {'ok' if best <= 0.5 else 'MISSED'}); ratio {s['ratio']:.1f}x, "
          f"RMS {s['rms_mm']:.3f} mm, {s['n_via']} via points")
    tp, sp = timed(markers, components="auto")
    print(f"  principal components (auto): {tp:.3f} s; ratio {sp['ratio']:.1f}x, RMS {sp['rms_mm']:.3f} mm, "
          f"{sp['components']} components")
    rows = []
    for n in (3000, 9000, 18000, 36000):
        dt, st = timed(tiled(markers, n))
        rows.append((n, dt))
        print(f"{n:6d} frames ({n / 3600:.1f} min at 60 Hz): {dt:6.2f} s, {1e3 * dt / n:.3f} ms per frame, "
              f"ratio {st['ratio']:.1f}x, RMS {st['rms_mm']:.3f} mm, {st['n_via']} via points")
    (n0, t0), (n1, t1) = rows[0], rows[-1]
    exponent = np.log(t1 / t0) / np.log(n1 / n0)
    print(f"scaling: time ~ frames^{exponent:.2f} from {n0} to {n1} frames (linear: 1.00; "
          f"{'ok' if exponent < 1.25 else 'MISSED'} for 'about linear')")


if __name__ == "__main__":
    main()
