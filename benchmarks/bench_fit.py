"""Benchmark: fitting one scan with the 544-node generic mesh and with a 50,000-node refinement of it.

Targets (issue 3): 50 ms for the 544-node mesh, 1 s for the 50,000-node one.
Baselines in the same run: the same Beier-Neely warp written node by node in
plain Python (the 544-node case), and the thin-plate-spline method (both).
"""

from __future__ import annotations

import statistics
import time
from pathlib import Path

import numpy as np

from facevis.fit.generic import read_generic, refine_generic
from facevis.fit.marks import match_marks, read_marks
from facevis.fit.morph import BN_A, BN_B, BN_P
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


def main():
    session = load_session(SESSION)
    generic = read_generic(session.generic_mesh, session.generic_contours)
    scan = session.read_scan("a")
    marks = read_marks(session.scans["a"].marks)
    fine = refine_generic(generic, max_edge_mm=1.1)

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


if __name__ == "__main__":
    main()
