"""Benchmark: geodesic distances for the error field, Dijkstra with unfolding against potpourri3d, on true geodesics.

:func:`facevis.evaluation.geodesics.geodesic_distances` is timed as the error
field calls it (:mod:`facevis.evaluation.filter`,
:func:`facevis.evaluation.reference.reference_error_frames`): 18 marker nodes
as sources, cut off at the reach of the window (``reach * radius`` = 40 mm),
a new mesh every call (the face moves), once per method:

- ``dijkstra``: scipy Dijkstra on the edges plus the unfolded triangle pairs
  (the default);
- ``heat``: potpourri3d's ``MeshHeatMethodDistanceSolver``;
- ``exact``: the Dijkstra paths straightened by potpourri3d's
  ``EdgeFlipGeodesicSolver``.

Meshes with a known geodesic, irregular triangulations (a jittered grid,
Delaunay in the parameter plane) at the fitted face's resolution (about 550
nodes, 7.8 mm edges) and finer (about 20 000 nodes, 1.3 mm edges):

- a plane: the Euclidean distance;
- a cylinder of radius 90 mm (a face's): the distance in the unrolled plane;
- a spherical cap of radius 90 mm: the great-circle distance.

The error is measured on the vertices 10-40 mm from a source along the true
geodesic (relative: mean and largest) and 0-40 mm (RMS, mm), with the share of
the vertices within 40 mm that the method reaches.  On the fitted generic
mesh (when ``facevis.fit.stage`` is present) the ``exact`` distances are the
reference.  On the fine meshes ``exact`` runs from 1 of the 18 sources and
its time is scaled to 18 (it grows with the number of sources; about 3-5 s
per source there).

Choice: the error field switches to a potpourri3d method only if it is more
accurate at no more cost than ``dijkstra``.

Run it as ``python benchmarks/bench_geodesics.py``; ``benchmarks/run.py``
calls :func:`main`.
"""

from __future__ import annotations

import statistics
import sys
import time
from pathlib import Path

import numpy as np

from facevis.evaluation.geodesics import geodesic_distances

REPO = Path(__file__).resolve().parents[1]
SPEAKER = REPO / "sample_data" / "digital_speaker"
RADIUS_MM = 90.0
LIMIT_MM = 40.0                      # the error field's reach * radius (2 x 20 mm)
N_SOURCES = 18                       # the marker nodes of the fitted face
METHODS = ("dijkstra", "heat", "exact")


def analytic_mesh(kind: str, n_side: int, *, seed: int = 0):
    """An irregular triangle mesh of a plane, a cylinder or a spherical cap, and its true geodesic distance.

    Returns ``(points, triangles, truth)`` with ``truth(i)`` the ``(n,)`` geodesic distances (mm) from vertex ``i``.
    """
    from scipy.spatial import Delaunay

    rng = np.random.default_rng(seed)
    half = (90.0, 80.0) if kind in ("plane", "cylinder") else (90.0, 90.0)
    g = [np.linspace(-h, h, n_side) for h in half]
    uv = np.stack(np.meshgrid(*g, indexing="ij"), axis=-1).reshape(-1, 2)
    step = np.array([g[0][1] - g[0][0], g[1][1] - g[1][0]])
    inner = np.all(np.abs(uv) < np.array(half) - 1e-9, axis=1)
    uv[inner] += rng.uniform(-0.3, 0.3, (int(inner.sum()), 2)) * step
    if kind == "sphere":                                   # a geodesic disc: azimuthal equidistant coordinates
        uv = uv[np.hypot(uv[:, 0], uv[:, 1]) <= half[0] + 1e-9]
    tri = Delaunay(uv).simplices.astype(np.int64)
    if kind == "plane":
        pts = np.c_[uv, np.zeros(len(uv))]
    elif kind == "cylinder":
        th = uv[:, 0] / RADIUS_MM
        pts = np.c_[RADIUS_MM * np.sin(th), uv[:, 1], RADIUS_MM * np.cos(th)]
    elif kind == "sphere":
        rho, az = np.hypot(uv[:, 0], uv[:, 1]) / RADIUS_MM, np.arctan2(uv[:, 1], uv[:, 0])
        unit = np.c_[np.sin(rho) * np.cos(az), np.sin(rho) * np.sin(az), np.cos(rho)]
        pts = RADIUS_MM * unit
    else:
        raise ValueError(kind)

    def truth(i: int) -> np.ndarray:
        if kind == "sphere":
            return RADIUS_MM * np.arccos(np.clip(unit @ unit[i], -1.0, 1.0))
        return np.linalg.norm(uv - uv[i], axis=1)

    return pts, tri, truth


def _sources(pts: np.ndarray, n: int = N_SOURCES, seed: int = 1) -> np.ndarray:
    """``n`` vertices within 40 mm of the middle (the window around each stays on the mesh)."""
    near = np.nonzero(np.linalg.norm(pts[:, :2], axis=1) < 40.0)[0]
    return np.random.default_rng(seed).choice(near, n, replace=False)


def _median_ms(func, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        func()
        times.append(time.perf_counter() - t0)
    return 1000.0 * statistics.median(times)


def _errors(d: np.ndarray, true: np.ndarray) -> dict:
    within = true <= LIMIT_MM
    far = (true >= 10.0) & within & np.isfinite(d)
    rel = d[far] / true[far] - 1.0
    both = within & np.isfinite(d)
    return {"rel_mean": float(rel.mean()), "rel_max_abs": float(np.abs(rel).max()),
            "rms_mm": float(np.sqrt(np.mean((d[both] - true[both]) ** 2))),
            "reached": float(np.count_nonzero(both) / np.count_nonzero(within))}


def _measure(label: str, pts, tri, src, true, *, repeats: int) -> dict:
    fine = len(pts) > 5000
    row = {"mesh": label, "n_nodes": int(len(pts)), "n_triangles": int(len(tri))}
    for method in METHODS:
        s = src[:1] if (fine and method == "exact") else src
        d = geodesic_distances(pts, tri, s, limit=LIMIT_MM, method=method)
        ms = _median_ms(lambda m=method, s=s: geodesic_distances(pts, tri, s, limit=LIMIT_MM, method=m),
                        1 if (fine and method == "exact") else repeats)
        row[method] = {"ms": ms * len(src) / len(s), "estimated": len(s) != len(src),
                       **_errors(d, true[:, :len(s)])}
    return row


def _print(row: dict) -> None:
    print(f"{row['mesh']}: {row['n_nodes']} nodes, {row['n_triangles']} triangles, {N_SOURCES} sources, "
          f"limit {LIMIT_MM:g} mm")
    base = row["dijkstra"]["ms"]
    for method in METHODS:
        r = row[method]
        est = " (est.)" if r["estimated"] else ""
        print(f"   {method:9s} {r['ms']:9.1f} ms{est:7s} ({r['ms'] / base:5.1f} x dijkstra)   "
              f"rel. error 10-40 mm: mean {r['rel_mean']:+.2%}, largest {r['rel_max_abs']:.2%};  "
              f"RMS {r['rms_mm']:.3f} mm; reached {r['reached']:.1%}", flush=True)


def _fitted_face():
    try:
        from facevis.fit.generic import read_generic
        from facevis.fit.stage import fit_generic_mesh
        from facevis.io.scans import read_scan
    except ImportError:
        return None
    scan = read_scan(SPEAKER / "scans" / "neutral.echo")
    generic = read_generic(SPEAKER / "generic" / "generic_mesh.vtp", SPEAKER / "generic" / "contours.json")
    return fit_generic_mesh(scan, SPEAKER / "marks" / "neutral.json", generic=generic)


def main(*, repeats: int = 5) -> dict:
    """Run the benchmark, print the result, and return it as a dict (times in ms, relative errors as fractions)."""
    rows = []
    for n_side, size in ((24, "face resolution"), (141, "fine")):
        for kind in ("plane", "cylinder", "sphere"):
            pts, tri, truth = analytic_mesh(kind, n_side)
            src = _sources(pts)
            true = np.stack([truth(int(i)) for i in src], axis=1)
            rows.append(_measure(f"{kind} ({size})", pts, tri, src, true, repeats=repeats))
            _print(rows[-1])
    fitted = _fitted_face()
    if fitted is None:
        print("(facevis.fit.stage not available: no fitted face)")
    else:
        pts = np.asarray(fitted.points, dtype=np.float64)
        tri = np.asarray(fitted.regular_faces, dtype=np.int64)
        src = np.nonzero(np.asarray(fitted.point_data["marker"]) >= 0)[0]
        ref = geodesic_distances(pts, tri, src, method="exact", limit=np.inf)
        rows.append(_measure("fitted generic mesh (reference: exact)", pts, tri, src, ref, repeats=repeats))
        _print(rows[-1])
    coarse = [r for r in rows if r["n_nodes"] < 5000]

    def better(m: str, rs) -> bool:
        return all(r[m]["rel_max_abs"] < r["dijkstra"]["rel_max_abs"] and r[m]["ms"] <= r["dijkstra"]["ms"]
                   for r in rs)

    choice = next((m for m in ("exact", "heat") if better(m, coarse)), "dijkstra")
    print(f"   choice for the error field (meshes of the face's resolution): {choice}"
          f"{'' if choice != 'dijkstra' else ' (no potpourri3d method is more accurate at no more cost)'}")
    return {"benchmark": "geodesic_distances", "results": rows, "choice": choice, "ok": True}


if __name__ == "__main__":
    sys.exit(0 if main()["ok"] else 1)
