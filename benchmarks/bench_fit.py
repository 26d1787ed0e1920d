"""Benchmark: fitting one scan with the 544-node generic mesh and with a 50,000-node refinement of it.

Targets (issue 3, kept by issue 13): 50 ms for the 544-node mesh, 1 s for the 50,000-node one.
Baselines in the same run: the same Beier-Neely warp written node by node in
plain Python (the 544-node case), and the thin-plate-spline method (both).

The digital speaker's own scans do not fold under the warp, so the untangler
(:func:`facevis.fit.morph.untangle`) returns at once there.  A third line
times the fit of scan ``a`` with marks whose warp does fold: the first random
consistent warp toward real proportions of ``tools/fold_free_fraction.py``
(seed 13) that flips triangles of the 544-node mesh, at both sizes (the
refinement untangles its coarse mesh), beside the same scan's fit above.
"""

from __future__ import annotations

import importlib.util
import statistics
import time
from pathlib import Path

import numpy as np

from facevis.fit.generic import read_generic, refine_generic
from facevis.fit.marks import match_marks, read_marks
from facevis.fit.morph import BN_A, BN_B, BN_P, flipped_triangles
from facevis.fit.stage import fit_generic_mesh
from facevis.io.session import load_session

REPO = Path(__file__).resolve().parents[1]
SESSION = REPO / "sample_data" / "digital_speaker"


def _median_ms(f, repeats):
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        f()
        times.append(time.perf_counter() - t0)
    return 1000 * statistics.median(times)


def naive_beier_neely(nodes_mm, src_seg, dst_seg):
    """The same warp, one node and one segment at a time (the loop the vectorized kernel replaces)."""
    out = []
    for x, y in nodes_mm:
        dx = dy = wsum = 0.0
        for (P, Q), (Pd, Qd) in zip(src_seg, dst_seg):
            ex, ey = Q[0] - P[0], Q[1] - P[1]
            L2 = ex * ex + ey * ey
            u = ((x - P[0]) * ex + (y - P[1]) * ey) / L2
            v = ((x - P[0]) * -ey + (y - P[1]) * ex) / L2
            fx, fy = Qd[0] - Pd[0], Qd[1] - Pd[1]
            X = Pd[0] + u * fx - v * fy
            Y = Pd[1] + u * fy + v * fx
            if u < 0:
                dist = ((x - P[0]) ** 2 + (y - P[1]) ** 2) ** 0.5
            elif u > 1:
                dist = ((x - Q[0]) ** 2 + (y - Q[1]) ** 2) ** 0.5
            else:
                dist = abs(v) * L2**0.5
            w = (L2 ** (BN_P / 2) / (BN_A + dist)) ** BN_B
            dx += w * (X - x)
            dy += w * (Y - y)
            wsum += w
        out.append((x + dx / wsum, y + dy / wsum))
    return np.array(out)


def folding_marks(session, generic, marks, *, seed: int = 13, n_max: int = 200):
    """The first of ``tools/fold_free_fraction.py``'s random warps of ``marks`` whose Beier-Neely warp folds.

    Returns the warped marks, the warp's index and the triangles flipped before untangling.
    """
    from facevis.fit import filters
    from facevis.fit.marks import read_marks

    spec = importlib.util.spec_from_file_location("fold_free_fraction", REPO / "tools" / "fold_free_fraction.py")
    fff = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(fff)
    neutral = read_marks(session.scans[session.shapes[0]].marks)
    centre = float(np.median(np.concatenate([v[:, 0] for v in neutral.contours.values()])))
    eye_h = float(np.mean([v[:, 1].mean() for k, v in neutral.contours.items() if k.startswith("eye")]))
    rng = np.random.default_rng(seed)
    flips = []
    real = filters.untangle

    def counting(points, triangles, *args, **kw):
        flips.append(int(flipped_triangles(points, triangles).sum()))
        return real(points, triangles, *args, **kw)

    filters.untangle = counting
    try:
        for k in range(n_max):
            warped = fff.warp_marks(marks, fff.RealProportionsWarp(rng, centre_theta=centre, eye_h=eye_h))
            morph = filters.FeatureMorphFilter()
            morph.SetInputDataObject(0, generic.mesh)
            morph.SetContours(generic.contours)
            morph.SetMarks(warped)
            flips.clear()
            try:
                morph.update()
            except Exception:  # noqa: BLE001 - a warp the untangler cannot unfold: try the next one
                continue
            if flips and flips[0] > 0:
                return warped, k, flips[0]
    finally:
        filters.untangle = real
    raise RuntimeError(f"none of {n_max} random warps folds scan {marks.scan}")


def conditions() -> str:
    """The machine's state that the untangler's times depend on (L-BFGS-B calls threaded OpenBLAS, scipy >= 1.15)."""
    import os

    load = ", ".join(f"{x:.1f}" for x in os.getloadavg())
    return (f"[{os.cpu_count()} cores, load average {load}; OPENBLAS_NUM_THREADS="
            f"{os.environ.get('OPENBLAS_NUM_THREADS', 'unset')}]")


def folded_line(session, generic, fine, scan, marks) -> str:
    """The fit of scan ``a`` with marks whose warp folds (see the module docstring), beside its unfolded fit."""
    bn = _median_ms(lambda: fit_generic_mesh(scan, marks, generic=generic), 15)
    bn_fine = _median_ms(lambda: fit_generic_mesh(scan, marks, generic=fine), 3)
    folded, k, flipped = folding_marks(session, generic, marks)
    fitted = fit_generic_mesh(scan, folded, generic=generic)
    iterations = int(fitted.field_data["untangle_iterations"][0])
    bn_fold = _median_ms(lambda: fit_generic_mesh(scan, folded, generic=generic), 15)
    bn_fold_fine = _median_ms(lambda: fit_generic_mesh(scan, folded, generic=fine), 3)
    return (f"fit one scan whose warp folds (random warp #{k}, {flipped} triangles flipped before untangling, "
            f"{iterations} L-BFGS iterations): {generic.mesh.n_points} nodes {bn_fold:.1f} ms "
            f"(unfolded {bn:.1f} ms), target < 50 ms: {'ok' if bn_fold < 50 else 'MISSED'}  | "
            f"{fine.mesh.n_points} nodes {bn_fold_fine:.0f} ms (unfolded {bn_fine:.0f} ms), "
            f"target < 1000 ms: {'ok' if bn_fold_fine < 1000 else 'MISSED'}")


def main(argv=None):
    """Print the fit times beside their targets and baselines (``--folded-only``: the folded fit's line alone)."""
    import os
    import subprocess
    import sys

    argv = list(sys.argv[1:] if argv is None and __name__ == "__main__" else argv or [])
    session = load_session(SESSION)
    generic = read_generic(session.generic_mesh, session.generic_contours)
    scan = session.read_scan("a")
    marks = read_marks(session.scans["a"].marks)
    fine = refine_generic(generic, max_edge_mm=1.1)
    if "--folded-only" in argv:
        print(folded_line(session, generic, fine, scan, marks))
        return
    print(conditions())

    bn = _median_ms(lambda: fit_generic_mesh(scan, marks, generic=generic), 15)
    tps = _median_ms(lambda: fit_generic_mesh(scan, marks, generic=generic, method="tps"), 15)
    corr = match_marks(generic.contours, marks)
    mm = np.asarray(generic.mesh.points)[:, :2] * [90.0, 1.0]
    src, dst = mm[corr.nodes], corr.target * [90.0, 1.0]
    naive = _median_ms(lambda: naive_beier_neely(mm, src[corr.segments], dst[corr.segments]), 3)
    print(f"fit one scan, {generic.mesh.n_points} nodes: beier-neely {bn:.1f} ms, tps {tps:.1f} ms  | "
          f"naive per-node Beier-Neely warp alone {naive:.1f} ms  | target < 50 ms: {'ok' if bn < 50 else 'MISSED'}")

    bn_fine = _median_ms(lambda: fit_generic_mesh(scan, marks, generic=fine), 3)
    tps_fine = _median_ms(lambda: fit_generic_mesh(scan, marks, generic=fine, method="tps"), 3)
    print(f"fit one scan, {fine.mesh.n_points} nodes (refinement, edges <= 1.1 mm): beier-neely {bn_fine:.0f} ms, "
          f"tps {tps_fine:.0f} ms  | target < 1000 ms: {'ok' if bn_fine < 1000 else 'MISSED'}")

    print(folded_line(session, generic, fine, scan, marks), flush=True)
    if os.environ.get("OPENBLAS_NUM_THREADS") != "1":
        # the same in a process whose OpenBLAS runs one thread (it reads the variable when it loads)
        env = dict(os.environ, OPENBLAS_NUM_THREADS="1")
        child = subprocess.run([sys.executable, __file__, "--folded-only"], env=env, capture_output=True, text=True,
                               check=True)
        print("  with OPENBLAS_NUM_THREADS=1 (a child process): " + child.stdout.strip())


if __name__ == "__main__":
    main()
