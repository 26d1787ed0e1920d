"""Benchmark: synthesis frames per second, the 544-node basis and a 52,772-node refinement of it.

For each mesh size: the blend kernel alone (``facevis.kinematics.weights.blend`` over all frames
at once), ``BlendShapes`` driven frame by frame through the VTK pipeline
(``UPDATE_TIME_STEP``), and the same with the local correction on.  The
baseline in the same run is a per-frame Python loop over the shapes
(``sum(w * P for ...)``).  The issue names no target; the numbers are
printed for the record.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from facevis.fit.generic import marker_nodes, mesh_marker_names, read_generic, refine_generic
from facevis.fit.stage import fit_generic_mesh
from facevis.io.session import load_session
from facevis.kinematics.synthesis import BlendShapes
from facevis.kinematics.weights import blend

REPO = Path(__file__).resolve().parents[1]
SESSION = REPO / "sample_data" / "digital_speaker"


def _fps(f, n_frames, repeats=3):
    """Frames per second of the best of ``repeats`` runs (the first one warms caches up)."""
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        f()
        best = min(best, time.perf_counter() - t0)
    return n_frames / best


def _run(label, basis_meshes, n_frames=300):
    rng = np.random.default_rng(0)
    w = np.eye(len(basis_meshes))[0] + rng.normal(scale=0.1, size=(n_frames, len(basis_meshes)))
    times = np.arange(n_frames) / 60.0
    P = np.stack([np.asarray(m.points) for m in basis_meshes])

    kernel = _fps(lambda: blend(P, w), n_frames)

    def loop():
        for k in range(n_frames):
            sum(w[k, j] * P[j] for j in range(len(P)))

    baseline = _fps(loop, n_frames)
    algo = BlendShapes()
    for m in basis_meshes:
        algo.AddInputDataObject(0, m)
    algo.SetWeights(times, w)

    def pipeline():
        for t in times:
            algo.update(t)

    vtk_fps = _fps(pipeline, n_frames)
    nodes = marker_nodes(basis_meshes[0], mesh_marker_names(basis_meshes[0]))
    measured = P[0][nodes][None] + rng.normal(scale=0.5, size=(n_frames, nodes.size, 3))
    algo.SetCorrection(nodes, measured)
    corr_fps = _fps(pipeline, n_frames)
    print(f"{label}: blend kernel {kernel:,.0f} frames/s, BlendShapes pipeline {vtk_fps:,.0f} frames/s, "
          f"with local correction {corr_fps:,.0f} frames/s  | per-frame Python loop over shapes {baseline:,.0f} "
          "frames/s")


def main():
    session = load_session(SESSION)
    generic = read_generic(session.generic_mesh, session.generic_contours)
    fine = refine_generic(generic, max_edge_mm=1.1)
    for label, g in (("544 nodes", generic), (f"{fine.mesh.n_points:,} nodes", fine)):
        meshes = [fit_generic_mesh(session.read_scan(n), session.scans[n].marks, generic=g) for n in session.shapes]
        _run(label, meshes)


if __name__ == "__main__":
    main()
