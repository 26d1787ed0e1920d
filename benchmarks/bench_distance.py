"""Benchmark: scan-to-mesh distance with VTK beside pymeshlab's Hausdorff filter, on the same pairs.

The pairs are the digital speaker's neutral scan, over its face region,
against

- the generic mesh fitted to it (``facevis.fit.stage.fit_generic_mesh``, when that
  module is present): the real case, 544 nodes;
- the scan resampled on coarse grids (every 4th and every 2nd sample,
  :func:`facevis.fit.quality.subsampled_scan_mesh`): larger meshes.

For each pair it times :func:`facevis.fit.quality.scan_to_mesh_distance`
(vtkImplicitPolyDataDistance, on all cores, and on one) and
:func:`facevis.fit.quality.hausdorff_pymeshlab` (``get_hausdorff_distance``),
both from numpy arrays to per-point distances, and prints the medians, both
RMS values and the largest per-point difference.  Target: VTK no slower than
pymeshlab, the same values within sampling tolerance (1e-5 mm).

Run it as ``python benchmarks/bench_distance.py``; ``benchmarks/run.py``
calls :func:`main`.
"""

from __future__ import annotations

import statistics
import sys
import time
from pathlib import Path

import numpy as np

from facevis.conventions import cylindrical_to_cartesian
from facevis.fit.quality import face_region, hausdorff_pymeshlab, scan_to_mesh_distance, subsampled_scan_mesh
from facevis.io.scans import read_scan

REPO = Path(__file__).resolve().parents[1]
SPEAKER = REPO / "sample_data" / "digital_speaker"
TOLERANCE_MM = 1e-5


def _seconds(func) -> float:
    t0 = time.perf_counter()
    func()
    return time.perf_counter() - t0


def _pairs(scan):
    pairs = []
    try:
        from facevis.fit.generic import read_generic
        from facevis.fit.stage import fit_generic_mesh

        generic = read_generic(SPEAKER / "generic" / "generic_mesh.vtp", SPEAKER / "generic" / "contours.json")
        pairs.append(("fitted generic mesh", fit_generic_mesh(scan, SPEAKER / "marks" / "neutral.json",
                                                              generic=generic)))
    except ImportError:
        print("(facevis.fit.stage not available: only the resampled meshes)")
    pairs.append(("scan resampled every 4th sample", subsampled_scan_mesh(scan, step=4)))
    pairs.append(("scan resampled every 2nd sample", subsampled_scan_mesh(scan, step=2)))
    return pairs


def main(*, repeats: int = 9) -> dict:
    """Run the benchmark, print the result, and return it as a dict (times in ms, distances in mm)."""
    scan = read_scan(SPEAKER / "scans" / "neutral.echo")
    results = []
    for label, mesh in _pairs(scan):
        region = face_region(scan, mesh)
        lg, lt = np.nonzero(region)
        points = cylindrical_to_cartesian(scan.theta[lg], scan.height[lt], scan.radius[lg, lt])
        d_vtk = np.abs(scan_to_mesh_distance(points, mesh))              # warm up (imports, first VTK calls)
        pml = hausdorff_pymeshlab(points, mesh)
        rms_vtk = float(np.sqrt(np.mean(d_vtk**2)))
        point_diff = float(np.max(np.abs(d_vtk - pml["distances"]))) if pml["distances"] is not None else None
        # interleave the three so that load from elsewhere on the machine hits them alike
        times = {"vtk": [], "vtk_1": [], "pml": []}
        runs = {"vtk": lambda p=points, m=mesh: scan_to_mesh_distance(p, m),
                "vtk_1": lambda p=points, m=mesh: scan_to_mesh_distance(p, m, threads=False),
                "pml": lambda p=points, m=mesh: hausdorff_pymeshlab(p, m)}
        for _ in range(repeats):
            for key, run in runs.items():
                times[key].append(_seconds(run))
        t = {k: 1000.0 * statistics.median(v) for k, v in times.items()}
        same = abs(rms_vtk - pml["rms"]) <= TOLERANCE_MM and (point_diff is None or point_diff <= TOLERANCE_MM)
        r = {"pair": label, "n_points": int(len(points)), "n_triangles": int(mesh.n_cells),
             "vtk_ms": t["vtk"], "vtk_one_thread_ms": t["vtk_1"], "pymeshlab_ms": t["pml"],
             "rms_vtk_mm": rms_vtk, "rms_pymeshlab_mm": pml["rms"], "rms_diff_mm": rms_vtk - pml["rms"],
             "max_point_diff_mm": point_diff, "same_values": same, "no_slower": t["vtk"] <= t["pml"]}
        results.append(r)
        print(f"{label}: {r['n_points']} scan samples vs {r['n_triangles']} triangles\n"
              f"   VTK implicit distance {t['vtk']:.1f} ms (one thread {t['vtk_1']:.1f} ms)  "
              f"| pymeshlab Hausdorff {t['pml']:.1f} ms   (median of {repeats})\n"
              f"   RMS VTK {rms_vtk:.6f} mm, pymeshlab {pml['rms']:.6f} mm, difference {r['rms_diff_mm']:+.1e} mm, "
              f"largest per-point difference {point_diff if point_diff is None else f'{point_diff:.1e}'} mm\n"
              f"   target no slower: {'ok' if r['no_slower'] else 'MISSED'}; same values within "
              f"{TOLERANCE_MM:g} mm: {'ok' if same else 'MISSED'}", flush=True)
    ok = all(r["same_values"] for r in results)
    return {"benchmark": "scan_to_mesh_distance", "results": results, "ok": ok,
            "no_slower": all(r["no_slower"] for r in results)}


if __name__ == "__main__":
    sys.exit(0 if main()["ok"] else 1)
