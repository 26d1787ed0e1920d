"""The digital speaker's truth held against a solved session: true surface error and lip closures.

Used by :func:`facevis.kinematics.solve.solve_session` when the session has the
digital speaker's ground truth (``truth/model.json``).
"""

from __future__ import annotations

import numpy as np

from facevis.kinematics.rigid import apply_rigid
from facevis.kinematics.weights import blend
from facevis.progress import progress

__all__ = ["evaluate_solution", "lip_gaps"]

#: Every how many marker frames the synthesized surface is compared with the true one.
SURFACE_FRAME_STEP = 6


def _bilabial_segments(truth_dir):
    from facevis.figures.timeseries import read_phonemes

    path = truth_dir / "phonemes.csv"
    if not path.is_file():
        return []
    return [(ph, a, b) for ph, a, b in read_phonemes(path) if ph in ("b", "m")]


def lip_gaps(points, upper_lip: int, lower_lip: int) -> np.ndarray:
    """Upper-to-lower lip marker distance (mm) per frame of points ``(n_frames, m, 3)``."""
    return np.linalg.norm(points[:, upper_lip] - points[:, lower_lip], axis=-1)


def evaluate_solution(session, registered: dict, weights, head_motion, face_names, *,
                      correction_radius: float | None = None, show_progress=None) -> dict:
    """Compare the synthesized face with the digital speaker's truth.

    The synthesized mesh of a frame is carried into the lab frame by the
    estimated head pose and held against the true surface of that instant.
    Three versions of the face are measured: the plain blend (the paper's
    method), the blend with the local correction toward all measured markers
    (:func:`facevis.kinematics.synthesis.local_correction`), and, for the lip closures,
    the correction toward every marker but the two lip markers measured
    (the honest version: the correction cannot just copy them).

    Returns
    -------
    dict
        ``surface`` and ``surface_corrected``: the RMS, mean, 95th percentile
        and maximum of the distance from the mesh nodes to the true surface
        over every :data:`SURFACE_FRAME_STEP`-th frame (and per sampled
        frame); ``closures``: at every /b/ and /m/, the frame of the smallest
        measured ULC-LLC distance, the measured gap and the synthesized gaps
        ``blend``, ``corrected`` and ``corrected_held_out``, with their
        differences; ``closure_max_abs_difference_mm`` per version.
    """
    from facevis.fit.quality import scan_to_mesh_distance
    from facevis.kinematics.synthesis import CORRECTION_RADIUS_MM, local_correction

    from .truth import true_surface

    radius = CORRECTION_RADIUS_MM if correction_radius is None else correction_radius
    shapes = list(registered)
    basis = np.stack([np.asarray(registered[s].points, dtype=np.float64) for s in shapes])
    weights = np.asarray(weights, dtype=np.float64)
    times = np.asarray(head_motion.markers.times)
    measured = np.asarray(head_motion.markers.positions)
    ok = np.isfinite(weights).all(axis=1) & np.asarray(head_motion.valid)
    mesh0 = registered[shapes[0]]
    names = [str(n) for n in np.asarray(mesh0.field_data["marker_names"]).ravel()]
    marker = np.asarray(mesh0.point_data["marker"])
    nodes = np.array([int(np.nonzero(marker == names.index(n))[0][0]) for n in face_names])

    def surface_stats(corrected):
        per_frame, all_d = [], []
        for f in progress(np.nonzero(ok)[0][::SURFACE_FRAME_STEP], desc="truth", enable=show_progress):
            pts = blend(basis, weights[f])
            if corrected:
                pts = local_correction(pts, nodes, measured[f], radius=radius)
            pts = apply_rigid(head_motion.R[f], head_motion.t[f], pts)
            d = np.abs(scan_to_mesh_distance(pts, true_surface(float(times[f]), frame="lab", resolution=2.0),
                                             signed=False))
            all_d.append(d)
            per_frame.append({"time_s": float(times[f]), "rms_mm": float(np.sqrt(np.mean(d * d)))})
        d = np.concatenate(all_d)
        return {"rms_mm": float(np.sqrt(np.mean(d * d))), "mean_mm": float(d.mean()),
                "p95_mm": float(np.percentile(d, 95)), "max_mm": float(d.max()),
                "frame_step": SURFACE_FRAME_STEP, "n_frames": len(per_frame), "per_frame": per_frame}

    closures = []
    if "ULC" in face_names and "LLC" in face_names:
        u, lo = face_names.index("ULC"), face_names.index("LLC")
        mgap = lip_gaps(measured, u, lo)
        others = np.ones(len(face_names), bool)
        others[[u, lo]] = False
        for ph, a, b in _bilabial_segments(session.truth):
            inside = np.nonzero((times >= a) & (times <= b) & np.isfinite(mgap) & ok)[0]
            if inside.size == 0:
                continue
            f = int(inside[np.argmin(mgap[inside])])
            pts = blend(basis, weights[f])
            versions = {
                "blend": pts,
                "corrected": local_correction(pts, nodes, measured[f], radius=radius),
                "corrected_held_out": local_correction(pts, nodes[others], measured[f][others], radius=radius),
            }
            entry = {"phoneme": ph, "time_s": float(times[f]), "measured_gap_mm": float(mgap[f])}
            for k, p in versions.items():
                gap = float(np.linalg.norm(p[nodes[u]] - p[nodes[lo]]))
                entry[f"{k}_gap_mm"] = gap
                entry[f"{k}_difference_mm"] = gap - float(mgap[f])
            closures.append(entry)
    worst = {k: max((abs(c[f"{k}_difference_mm"]) for c in closures), default=None)
             for k in ("blend", "corrected", "corrected_held_out")}
    return {
        "surface": surface_stats(False),
        "surface_corrected": surface_stats(True),
        "correction_radius_mm": radius,
        "closures": closures,
        "closure_max_abs_difference_mm": worst,
    }
