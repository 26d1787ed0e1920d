"""Benchmark: blend-weight solves for one hour of markers (216,000 frames at 60 Hz x 18 markers x 8 shapes).

The problem is synthetic but shaped like the paper's: 18 markers on a face-like layout (the digital
speaker's lips, cheeks and jaw on a 90 mm cylinder), 8 basis shapes that move them as the postures
do (jaw opening, spreading, rounding, closure) plus 0.3 mm of scan-to-scan scatter, weights near
the neutral one-hot with smooth variation (some exactly zero, so bounds are active), 0.1 mm marker
noise and a few gaps (NaN runs on some markers).

Times :func:`facevis.kinematics.weights.solve_weights` for ``lstsq`` (target >= 1e6 frames/s) and ``bounded``
(target >= 2e4 frames/s), each beside a per-frame ``scipy.optimize.lsq_linear`` loop measured in the
same run on the first 2,000 frames (frames/s extrapolated), and the bounded solution's largest
difference from lsq_linear there; also ``affine``, ``nnls`` and smoothed ``lstsq``.  Run it as
``python benchmarks/bench_solve.py``; ``benchmarks/run.py`` calls :func:`main`.

The solves are short (about 0.1 s for ``lstsq``), so they are sensitive to other load on the
machine: OpenBLAS's threads slow down several-fold when another process holds a core.  The load
average is printed with the results.
"""

from __future__ import annotations

import os
import statistics
import sys
import time

import numpy as np
import scipy.optimize

from facevis.kinematics.weights import condition_number, solve_weights

N_FRAMES = 216_000
RATE_HZ = 60.0
NOISE_MM = 0.1
BASELINE_FRAMES = 2_000
TARGET_LSTSQ = 1e6
TARGET_BOUNDED = 2e4
SHAPES = ("neutral", "a", "i", "u", "e", "o", "open", "close")
#: The 18 face markers of the layout: material (s, h) in mm (s > 0 on the speaker's right), as the digital speaker's.
FACE_MARKERS = {"ULC": (0.0, -29.3), "ULR": (12.5, -28.9), "ULL": (-12.5, -28.9), "LLC": (0.0, -36.6),
                "LLR": (12.5, -35.6), "LLL": (-12.5, -35.6), "LCR": (30.5, -30.0), "LCL": (-30.5, -30.0),
                "CUR": (44.0, 8.0), "CUL": (-44.0, 8.0), "CMR": (38.0, -14.0), "CML": (-38.0, -14.0),
                "CLR": (40.0, -38.0), "CLL": (-40.0, -38.0), "JWR": (46.0, -58.0), "JWL": (-46.0, -58.0),
                "MNT": (0.0, -48.0), "CHN": (0.0, -63.0)}


def face_problem(n_frames: int = N_FRAMES, *, seed: int = 0):
    """Basis (8, 18, 3), true weights (n_frames, 8) and measured markers (n_frames, 18, 3) with gaps."""
    rng = np.random.default_rng(seed)
    names = list(FACE_MARKERS)
    s, h = np.array([FACE_MARKERS[n] for n in names]).T
    radius = 90.0
    neutral = np.stack([-radius * np.sin(s / radius), h, radius * np.cos(s / radius)], axis=1)
    lower = np.array([n.startswith(("LL", "CL", "JW", "MNT", "CHN")) for n in names], dtype=float)
    lips = np.array([n.startswith(("UL", "LL")) for n in names], dtype=float)
    corner = np.array([n.startswith("LC") for n in names], dtype=float)
    side = np.sign(-neutral[:, 0])

    def moved(jaw=0.0, spread=0.0, protrude=0.0, lift=0.0):
        d = np.zeros_like(neutral)
        d[:, 1] -= jaw * lower * (0.4 + 0.6 * (h < -40))
        d[:, 2] -= 0.3 * jaw * lower
        d[:, 0] -= spread * corner * side
        d[:, 2] += protrude * (lips + 0.6 * corner)
        d[:, 1] += lift * lips * (neutral[:, 1] < -33)
        return neutral + d + rng.normal(scale=0.3, size=neutral.shape)

    basis = np.stack([neutral, moved(jaw=12, spread=2), moved(jaw=3, spread=6), moved(jaw=4, spread=-6, protrude=6),
                      moved(jaw=7, spread=4), moved(jaw=9, spread=-4, protrude=4), moved(jaw=20),
                      moved(jaw=-1, lift=2, protrude=1)])
    t = np.arange(n_frames) / RATE_HZ
    others = np.empty((n_frames, len(SHAPES) - 1))
    for j in range(others.shape[1]):
        freqs = rng.uniform(0.3, 4.0, size=4)
        phases = rng.uniform(0, 2 * np.pi, size=4)
        wave = sum(np.sin(2 * np.pi * f * t + p) for f, p in zip(freqs, phases)) / 4
        others[:, j] = np.maximum(0.0, 0.5 * wave - 0.05)
    weights = np.concatenate([1.0 - 0.5 * others.sum(axis=1, keepdims=True), others], axis=1)
    measured = np.einsum("fs,smc->fmc", weights, basis) + rng.normal(scale=NOISE_MM, size=(n_frames, len(names), 3))
    for _ in range(12):  # gaps of 0.5 to 5 s on random markers
        i = rng.integers(len(names), size=rng.integers(1, 4))
        first = int(rng.integers(BASELINE_FRAMES, n_frames - 300))
        measured[first:first + int(rng.integers(30, 300)), i] = np.nan
    measured[BASELINE_FRAMES // 2:BASELINE_FRAMES // 2 + 60, [0, 5]] = np.nan  # one gap in the baseline subset
    return basis, weights, measured


def _times_s(func, repeats: int) -> tuple[float, float]:
    """Median and best of ``repeats`` timed calls (s)."""
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        func()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), min(times)


def lsq_linear_loop(basis, measured, bounds) -> tuple[np.ndarray, np.ndarray]:
    """The baseline: one ``scipy.optimize.lsq_linear`` per frame on the markers it has; weights and ``|A k - b|^2``."""
    n_shapes = basis.shape[0]
    out = np.empty((len(measured), n_shapes))
    cost = np.empty(len(measured))
    for f, frame in enumerate(measured):
        ok = ~np.isnan(frame).any(axis=1)
        A = basis[:, ok].transpose(1, 2, 0).reshape(-1, n_shapes)
        res = scipy.optimize.lsq_linear(A, frame[ok].reshape(-1), bounds=bounds)
        out[f], cost[f] = res.x, 2.0 * res.cost
    return out, cost


def main(n_frames: int = N_FRAMES, *, repeats: int = 9) -> dict:
    """Run the benchmark, print the results, and return them as a dict (frames/s)."""
    basis, truth, measured = face_problem(n_frames)
    bounds = (0.0, 1.0)
    sub = measured[:BASELINE_FRAMES]
    print(f"{n_frames} frames x {basis.shape[1]} markers x {basis.shape[0]} shapes, "
          f"{int(np.isnan(measured[:, :, 0]).sum())} missing marker samples, "
          f"condition number {condition_number(basis):.0f}; {os.cpu_count()} CPUs, load average "
          f"{os.getloadavg()[0]:.2f} (frames/s: median of {repeats} runs, best in brackets)")
    result = {"benchmark": "solve_weights", "n_frames": n_frames}

    best = {}

    def rate(**kw):
        solve_weights(basis, measured, **kw)  # warm up
        median, fastest = _times_s(lambda: solve_weights(basis, measured, **kw), repeats)
        best[kw.get("method"), kw.get("smooth", 0.0)] = n_frames / fastest
        return n_frames / median

    # baseline: per-frame lsq_linear, unbounded (the lstsq problem) and bounded, on the subset
    t0 = time.perf_counter()
    lsq_linear_loop(basis, sub, (-np.inf, np.inf))
    base_free = len(sub) / (time.perf_counter() - t0)
    t0 = time.perf_counter()
    base_k, base_cost = lsq_linear_loop(basis, sub, bounds)
    base_bounded = len(sub) / (time.perf_counter() - t0)

    lstsq = rate(method="lstsq")
    ok = lstsq >= TARGET_LSTSQ
    print(f"lstsq    {lstsq:12,.0f} [{best['lstsq', 0.0]:,.0f}] frames/s | lsq_linear per frame: "
          f"{base_free:8,.0f} frames/s "
          f"({lstsq / base_free:,.0f}x) | target >= {TARGET_LSTSQ:,.0f}: {'ok' if ok else 'MISSED'}")
    bounded = rate(method="bounded", bounds=bounds)
    mine = solve_weights(basis, sub, method="bounded", bounds=bounds)
    diff = float(np.max(np.abs(mine.weights - base_k)))
    cost = np.nansum(mine.residual ** 2, axis=1)
    lower = float(np.mean(cost <= base_cost * (1 + 1e-12)))
    ok_b = bounded >= TARGET_BOUNDED
    print(f"bounded  {bounded:12,.0f} [{best['bounded', 0.0]:,.0f}] frames/s | lsq_linear per frame: "
          f"{base_bounded:8,.0f} frames/s "
          f"({bounded / base_bounded:,.0f}x) | target >= {TARGET_BOUNDED:,.0f}: {'ok' if ok_b else 'MISSED'}")
    print(f"         on the first {len(sub)} frames: max |k - k_lsq_linear| {diff:.1e} (lsq_linear's default "
          f"tolerance), cost <= lsq_linear's in {100 * lower:.1f} % of the frames")
    affine = rate(method="affine")
    nnls = rate(method="nnls")
    smooth = rate(method="lstsq", smooth=1.0, smooth_order=2, rate_hz=RATE_HZ)
    print(f"affine   {affine:12,.0f} [{best['affine', 0.0]:,.0f}] frames/s | nnls {nnls:,.0f} "
          f"[{best['nnls', 0.0]:,.0f}] frames/s | lstsq smoothed (order 2, whole sequence) {smooth:,.0f} "
          f"[{best['lstsq', 1.0]:,.0f}] frames/s")
    sol = solve_weights(basis, measured)
    err = np.abs(sol.weights - truth)[sol.solved]
    print(f"lstsq accuracy: weight error RMS {np.sqrt(np.mean(err ** 2)):.4f}, marker RMS {sol.rms:.3f} mm "
          f"(noise {NOISE_MM} mm per axis)")
    result.update(lstsq_fps=lstsq, bounded_fps=bounded, affine_fps=affine, nnls_fps=nnls, smoothed_fps=smooth,
                  lsq_linear_fps=base_free, lsq_linear_bounded_fps=base_bounded, bounded_vs_lsq_linear=diff,
                  bounded_cost_not_higher=lower,
                  target_lstsq_fps=TARGET_LSTSQ, target_bounded_fps=TARGET_BOUNDED, ok=ok and ok_b)
    return result


if __name__ == "__main__":
    sys.exit(0 if main()["ok"] else 1)
