"""Benchmark: scan-to-mesh distance with libigl and VTK beside pymeshlab's Hausdorff filter, on the same pairs.

The pairs are the digital speaker's neutral scan, over its face region,
against

- the generic mesh fitted to it (``facevis.fit.stage.fit_generic_mesh``, when that
  module is present): the real case, 544 nodes;
- the scan resampled on coarse grids (every 4th and every 2nd sample,
  :func:`facevis.fit.quality.subsampled_scan_mesh`): larger meshes.

For each pair it times, interleaved in one run, from numpy arrays to
per-point distances:

- :func:`facevis.fit.quality.scan_to_mesh_distance` with libigl
  (``igl.signed_distance``, the fit report's main computation),
- the same with VTK (``vtkImplicitPolyDataDistance``, on all cores and on one),
- :func:`facevis.fit.quality.hausdorff_pymeshlab` (``get_hausdorff_distance``),
- the whole :func:`facevis.fit.quality.fit_report` without its cross-check
  (face region, distances, triangle quality),

and prints the medians beside pymeshlab's, the RMS values and the largest
per-point differences.  Targets: libigl, and the whole fit report, no slower
than pymeshlab; the same values within sampling tolerance (1e-5 mm;
pymeshlab works in single precision).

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
from facevis.fit.quality import (
    face_region,
    fit_report,
    hausdorff_pymeshlab,
    scan_to_mesh_distance,
    subsampled_scan_mesh,
)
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


def _fmt(x) -> str:
    return "-" if x is None else f"{x:.1e}"


def main(*, repeats: int = 9) -> dict:
    """Run the benchmark, print the result, and return it as a dict (times in ms, distances in mm)."""
    scan = read_scan(SPEAKER / "scans" / "neutral.echo")
    results = []
    for label, mesh in _pairs(scan):
        region = face_region(scan, mesh)
        lg, lt = np.nonzero(region)
        points = cylindrical_to_cartesian(scan.theta[lg], scan.height[lt], scan.radius[lg, lt])
        # warm up (imports, first calls) and the values
        d_igl = scan_to_mesh_distance(points, mesh)
        d_vtk = scan_to_mesh_distance(points, mesh, method="vtk")
        pml = hausdorff_pymeshlab(points, mesh)
        fit_report(scan, mesh, crosscheck=False)
        a = np.abs(d_igl)
        rms = {"libigl": float(np.sqrt(np.mean(a**2))), "vtk": float(np.sqrt(np.mean(d_vtk**2))),
               "pymeshlab": pml["rms"]}
        igl_vtk = float(np.max(np.abs(d_igl - d_vtk)))                           # signed
        off = np.abs(d_vtk) > 1e-9                                              # on the mesh the sign is noise
        sign_flips = int(np.count_nonzero(np.sign(d_igl[off]) != np.sign(d_vtk[off])))
        igl_pml = float(np.max(np.abs(a - pml["distances"]))) if pml["distances"] is not None else None
        # interleave the runs so that load from elsewhere on the machine hits them alike
        runs = {"libigl": lambda p=points, m=mesh: scan_to_mesh_distance(p, m),
                "vtk": lambda p=points, m=mesh: scan_to_mesh_distance(p, m, method="vtk"),
                "vtk_1": lambda p=points, m=mesh: scan_to_mesh_distance(p, m, method="vtk", threads=False),
                "pml": lambda p=points, m=mesh: hausdorff_pymeshlab(p, m),
                "report": lambda m=mesh: fit_report(scan, m, crosscheck=False)}
        times = {k: [] for k in runs}
        for _ in range(repeats):
            for key, run in runs.items():
                times[key].append(_seconds(run))
        t = {k: 1000.0 * statistics.median(v) for k, v in times.items()}
        same = (igl_vtk <= TOLERANCE_MM and sign_flips == 0 and abs(rms["libigl"] - rms["pymeshlab"]) <= TOLERANCE_MM
                and (igl_pml is None or igl_pml <= TOLERANCE_MM))
        r = {"pair": label, "n_points": int(len(points)), "n_triangles": int(mesh.n_cells),
             "libigl_ms": t["libigl"], "vtk_ms": t["vtk"], "vtk_one_thread_ms": t["vtk_1"],
             "pymeshlab_ms": t["pml"], "fit_report_ms": t["report"],
             "rms_libigl_mm": rms["libigl"], "rms_vtk_mm": rms["vtk"], "rms_pymeshlab_mm": rms["pymeshlab"],
             "max_point_diff_libigl_vtk_mm": igl_vtk, "sign_differences_libigl_vtk": sign_flips,
             "max_point_diff_libigl_pymeshlab_mm": igl_pml, "same_values": same,
             "no_slower": t["libigl"] <= t["pml"], "report_no_slower": t["report"] <= t["pml"]}
        results.append(r)
        pm = t["pml"]
        print(f"{label}: {r['n_points']} scan samples vs {r['n_triangles']} triangles  (median of {repeats}, ms)\n"
              f"   pymeshlab Hausdorff        {pm:7.1f}\n"
              f"   libigl signed_distance     {t['libigl']:7.1f}  ({t['libigl'] / pm:.2f} x pymeshlab)  <- main\n"
              f"   VTK implicit distance      {t['vtk']:7.1f}  ({t['vtk'] / pm:.2f} x; one thread "
              f"{t['vtk_1']:.1f})\n"
              f"   fit_report (no crosscheck) {t['report']:7.1f}  ({t['report'] / pm:.2f} x pymeshlab)\n"
              f"   RMS libigl {rms['libigl']:.6f} mm, VTK {rms['vtk']:.6f}, pymeshlab {rms['pymeshlab']:.6f}; "
              f"largest per-point difference libigl-VTK {igl_vtk:.1e} mm (signed; {sign_flips} sign "
              f"differences off the mesh), libigl-pymeshlab {_fmt(igl_pml)} mm\n"
              f"   targets: libigl no slower {'ok' if r['no_slower'] else 'MISSED'}, fit report no slower "
              f"{'ok' if r['report_no_slower'] else 'MISSED'}, same values within {TOLERANCE_MM:g} mm "
              f"{'ok' if same else 'MISSED'}", flush=True)
    ok = all(r["same_values"] for r in results)
    return {"benchmark": "scan_to_mesh_distance", "results": results, "ok": ok,
            "no_slower": all(r["no_slower"] and r["report_no_slower"] for r in results)}


if __name__ == "__main__":
    sys.exit(0 if main()["ok"] else 1)
