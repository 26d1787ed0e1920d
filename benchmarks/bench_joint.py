"""Benchmark: the joint solve (registration, weights and offsets together) for one hour of markers, and its error.

Speed: :func:`facevis.kinematics.joint.solve_joint` (registration, node slides and offsets, as ``facevis
solve`` runs it) on 216,000 frames (one hour at 60 Hz) x 18 markers x 8 shapes (the problem of
``bench_solve.py`` with weights that sum to one, the lab rotated and its origin 1.9 m away, 0.1 mm noise
and gaps), beside today's per-frame least-squares weights (``solve_weights(method="lstsq")`` on the same
frames, with the registration given) measured in the same run.  Target: >= 1e5 frames/s.

Error: ``facevis solve`` on the digital speaker (the joint default and ``--paper``), each number beside the floor
the solve reports (the true marker positions of the postures, truly registered; the fitted marker nodes, truly
registered), and known weights solved back: markers made from the registered basis with the solve's own
weights (neutral for the first 40 frames), exact and with 0.1 mm noise.

Run it as ``python benchmarks/bench_joint.py``; ``benchmarks/run.py`` calls :func:`main`.
"""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_solve import face_problem  # noqa: E402

from facevis.kinematics.joint import solve_joint  # noqa: E402
from facevis.kinematics.weights import solve_weights  # noqa: E402

N_FRAMES = 216_000
TARGET_FPS = 1e5
NOISE_MM = 0.1
ROOT = Path(__file__).resolve().parents[1]
SAMPLE = ROOT / "sample_data" / "digital_speaker"


def joint_problem(n_frames: int = N_FRAMES, *, seed: int = 1):
    """Basis (8, 18, 3), affine weights (n_frames, 8), lab-frame markers with noise and gaps, the true rotation."""
    basis, weights, measured = face_problem(n_frames)
    weights = weights.copy()
    weights[:, 0] += 1.0 - weights.sum(axis=1)
    rng = np.random.default_rng(seed)
    clean = np.einsum("fs,smc->fmc", weights, basis)
    noisy = clean + rng.normal(scale=NOISE_MM, size=clean.shape)
    noisy[np.isnan(measured)] = np.nan
    c, s = np.cos(0.4), np.sin(0.4)
    R = np.array([[1.0, 0, 0], [0, c, -s], [0, s, c]])
    return basis, weights, noisy @ R.T + [40.0, 1500.0, 1150.0], R


def _median_time(fn, repeats):
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), min(times)


def speed(n_frames: int = N_FRAMES, *, repeats: int = 3) -> dict:
    basis, truth, lab, R = joint_problem(n_frames)
    given = lab @ R - np.array([40.0, 1500.0, 1150.0]) @ R          # the paper's lstsq needs the registration given
    normals = basis * [1.0, 0.0, 1.0]                                 # the face's cylinder: radial normals
    normals /= np.linalg.norm(normals, axis=2, keepdims=True)
    solve_joint(basis, lab[:2000], normals=normals)                   # warm up
    t_joint, best_joint = _median_time(lambda: solve_joint(basis, lab, normals=normals), repeats)
    t_lstsq, best_lstsq = _median_time(lambda: solve_weights(basis, given, method="lstsq"), repeats)
    sol = solve_joint(basis, lab, normals=normals)
    err = (sol.weights - truth)[sol.solved]
    lst = solve_weights(basis, given, method="lstsq")
    err_l = (np.asarray(lst.weights) - truth)[np.asarray(lst.solved)]
    rot = np.degrees(np.arccos(np.clip((np.trace(sol.R @ R.T) - 1) / 2, -1, 1)))
    fps, fps_l = n_frames / t_joint, n_frames / t_lstsq
    ok = fps >= TARGET_FPS
    print(f"{n_frames} frames x {basis.shape[1]} markers x {basis.shape[0]} shapes, "
          f"{int(np.isnan(lab[:, :, 0]).sum())} missing marker samples, noise {NOISE_MM} mm; {os.cpu_count()} CPUs, "
          f"load average {os.getloadavg()[0]:.2f} (median of {repeats} runs, best in brackets)")
    print(f"joint solve   {fps:12,.0f} [{n_frames / best_joint:,.0f}] frames/s ({sol.iterations} rounds) | per-frame "
          f"lstsq weights, registration given: {fps_l:,.0f} [{n_frames / best_lstsq:,.0f}] frames/s | target >= "
          f"{TARGET_FPS:,.0f}: {'ok' if ok else 'MISSED'}")
    print(f"   accuracy: weight error RMS {np.sqrt(np.mean(err ** 2)):.4f} (lstsq with the true registration: "
          f"{np.sqrt(np.mean(err_l ** 2)):.4f}), registration off by {rot:.4f} deg, marker RMS {sol.rms:.3f} mm")
    return {"joint_fps": fps, "lstsq_fps": fps_l, "ok": ok, "weight_rms": float(np.sqrt(np.mean(err ** 2)))}


def _solve(out: Path, *extra) -> dict:
    env = dict(os.environ, VTK_DEFAULT_OPENGL_WINDOW=os.environ.get("VTK_DEFAULT_OPENGL_WINDOW",
                                                                    "vtkEGLRenderWindow"))
    subprocess.run([sys.executable, "-m", "facevis_apps.cli", "solve", str(SAMPLE), "--out", str(out), *extra],
                   check=True, env=env, capture_output=True)
    return json.loads((out / "solve" / "report.json").read_text())


def digital_speaker() -> dict:
    from facevis.kinematics.solve import read_solve

    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        joint = _solve(tmp / "joint")
        paper = _solve(tmp / "paper", "--paper")
        floor = joint["truth"]["registration"]["floor"]
        print("digital speaker (mm)             marker RMS  held-out RMS  surface RMS  lip gap at closures  "
              "registration off by")
        for name, r in (("joint (default)", joint), ("paper (--paper)", paper)):
            t = r["truth"]
            print(f"  {name:30s} {r['marker_rms_mm']:9.3f} {r['held_out']['rms']:13.3f} "
                  f"{t['surface']['rms_mm']:12.3f} {t['closure_max_abs_difference_mm']['blend']:20.2f}  "
                  f"{t['registration']['rotation_error_deg_max']:.2f} deg")
        for name, key in (("floor: true markers, true reg.", "true_basis"),
                          ("floor: fitted nodes, true reg.", "fitted_nodes")):
            print(f"  {name:30s} {floor[key]['marker_rms_mm']:9.3f} {floor[key]['held_out_rms_mm']:13.3f}")
        result = read_solve(tmp / "joint" / "solve")
        known = np.array(result.weights)
        known[:40] = np.eye(known.shape[1])[0]
        basis_common = result.basis_markers
        normals = np.stack([np.asarray(m.compute_normals(point_normals=True, cell_normals=False)
                                       .point_data["Normals"])[result.marker_nodes] for m in result.basis_meshes])
        clean = np.einsum("fs,smc->fmc", known, basis_common)
        rng = np.random.default_rng(0)
        for noise in (0.0, NOISE_MM):
            sol = solve_joint(basis_common, clean + rng.normal(scale=noise, size=clean.shape) if noise else clean,
                              normals=normals)
            err = sol.weights - known
            print(f"  known weights, noise {noise:.1f} mm: weight error RMS {np.sqrt(np.mean(err ** 2)):.2e}, max "
                  f"{np.abs(err).max():.2e}; at rest the neutral weight reads {sol.weights[:40, 0].mean():.3f}")
    return {"held_out": joint["held_out"]["rms"], "surface": joint["truth"]["surface"]["rms_mm"]}


def main(n_frames: int = N_FRAMES) -> dict:
    """Run the benchmark, print the results, and return them as a dict."""
    result = {"benchmark": "solve_joint", **speed(n_frames)}
    result.update(digital_speaker())
    return result


if __name__ == "__main__":
    sys.exit(0 if main()["ok"] else 1)
