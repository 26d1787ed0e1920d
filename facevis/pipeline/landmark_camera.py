"""The video camera from face landmarks alone: 3D-2D pairs between the synthesized face and the video's landmarks.

A landmark of the video (``facevis video landmarks``) is a point of the skin.  The same model finds the
same landmark on the rest scan's frontal render (:func:`facevis.render.landmarks.landmarks_on_scan`),
which places it on the fitted rest mesh: a triangle and barycentric weights in the (theta, height) plane
of the fit.  Every basis mesh shares that mesh's topology, so the synthesized face of any frame (the
solve's blend, carried into the lab by its head pose) says where that skin point is in 3D at the time of
each video frame; the video says where it is in the picture.  These pairs calibrate the camera
(:func:`facevis.evaluation.camera.calibrate_dlt`) without a hand-clicked point.

Only landmarks of features the model places well are used (:data:`STABLE`: eyes, brows, nose, lips);
the face outline's landmarks slide along the silhouette with the view, and are left out.
"""

from __future__ import annotations

import numpy as np

from facevis.errors import InputError

__all__ = ["STABLE", "landmark_anchors", "landmark_correspondences"]


def _stable() -> tuple[int, ...]:
    from facevis.fit.automarks import CHAINS

    ids = set()
    for name, spec in CHAINS.items():
        if name in ("jaw", "hairline"):
            continue
        for key in ("upper", "lower", "chain"):
            ids.update(spec.get(key, ()))
        for pair in spec.get("pairs", ()):
            ids.update(pair)
    return tuple(sorted(ids))


#: The landmarks that pair with the synthesized face: those of the eyes, brows, nose and lips.
STABLE = _stable()


def landmark_anchors(session, fit_dir, landmarker, *, ids=STABLE):
    """Where the landmarks ``ids`` lie on the fitted rest mesh: ``(ids, triangles (n, 3), weights (n, 3))``.

    Landmarks that miss the scan or fall outside the fitted mesh are left out.
    """
    from pathlib import Path

    from facevis.fit.sampler import ARC_RADIUS
    from facevis.fit.stage import read_fitted_mesh
    from facevis.io.scans import scan_to_mesh
    from facevis.render.landmarks import landmarks_on_scan

    name = session.neutral
    scan = session.read_scan(name)
    found = landmarks_on_scan(scan, scan_to_mesh(scan), landmarker)
    fitted = read_fitted_mesh(Path(fit_dir) / f"{name}.vtp")
    plane = np.column_stack([np.asarray(fitted.point_data["theta"], float) * ARC_RADIUS,
                             np.asarray(fitted.point_data["height"], float)])
    tri = np.asarray(fitted.regular_faces, dtype=np.int64)
    ids = np.asarray(ids, dtype=np.int64)
    q = found.theta_height[ids] * np.array([ARC_RADIUS, 1.0])
    a, b, c = plane[tri[:, 0]], plane[tri[:, 1]], plane[tri[:, 2]]
    v0, v1 = b - a, c - a
    den = v0[:, 0] * v1[:, 1] - v0[:, 1] * v1[:, 0]
    keep, tris, wts = [], [], []
    for i, p in enumerate(q):
        if not np.isfinite(p).all():
            continue
        d = p - a
        s = (d[:, 0] * v1[:, 1] - d[:, 1] * v1[:, 0]) / den
        t = (v0[:, 0] * d[:, 1] - v0[:, 1] * d[:, 0]) / den
        inside = np.nonzero((s >= -1e-9) & (t >= -1e-9) & (s + t <= 1 + 1e-9))[0]
        if len(inside) == 0:
            continue
        k = int(inside[0])
        keep.append(int(ids[i]))
        tris.append(tri[k])
        wts.append([1.0 - s[k] - t[k], s[k], t[k]])
    if len(keep) < 6:
        raise InputError(f"{session.manifest}: only {len(keep)} landmarks of the rest scan {name!r} fall on its "
                         f"fitted mesh; the camera needs more")
    return np.array(keep), np.array(tris), np.array(wts)


def landmark_correspondences(session, run_dir, points2d: dict, *, fps: float, video_start_s: float,
                             frames=None, landmarker=None, ids=None):
    """3D-2D pairs of the video's landmarks and the synthesized face at each frame's time.

    Parameters
    ----------
    session : facevis.io.session.Session
    run_dir : path-like
        A run folder with ``fit/`` and ``solve/`` (``facevis run``).
    points2d : dict
        ``{frame: {"lm033": (u, v), ...}}`` (:func:`facevis.evaluation.camera.read_points2d` of the CSV of
        ``facevis video landmarks``).
    fps, video_start_s : float
        Video frame ``k`` is at marker-clock time ``video_start_s + k / fps``.
    frames : sequence of int, optional
        Only these video frames.
    ids : sequence of int, optional
        The landmarks to pair (default :data:`STABLE`).

    Returns
    -------
    X : ndarray (n, 3)
        Synthesized skin points, lab frame (mm).
    uv : ndarray (n, 2)
    pairs : dict
        ``n_points``, ``frames_used``, ``frames_outside_markers``, ``points_missing_3d`` (as
        :func:`facevis.evaluation.camera.marker_correspondences`) and ``landmarks`` (the ids used).
    """
    from pathlib import Path

    from facevis.landmarks.model import FaceLandmarker
    from facevis.landmarks.video import landmark_name
    from facevis.render.animation import load_animation

    run_dir = Path(run_dir)
    fl = landmarker if landmarker is not None else FaceLandmarker()
    ids, tris, wts = landmark_anchors(session, run_dir / "fit", fl, ids=STABLE if ids is None else ids)
    names = [landmark_name(i) for i in ids]
    data = load_animation(session, run_dir / "solve")
    if len(data.times) < 2:
        raise InputError(f"{run_dir / 'solve'}: a solve of {len(data.times)} frame; the pairs need two or more")
    t0, t1 = float(data.times[0]), float(data.times[-1])
    X, uv, used, outside, missing = [], [], [], [], 0
    for f in sorted(points2d):
        if frames is not None and f not in set(frames):
            continue
        t = video_start_s + f / fps
        if not t0 <= t <= t1:
            outside.append(f)
            continue
        # the synthesized face at the frame's time, between the two marker frames about it
        k = int(np.clip(np.searchsorted(data.times, t) - 1, 0, len(data.times) - 2))
        a = (t - data.times[k]) / (data.times[k + 1] - data.times[k])
        P = (1.0 - a) * data.points(k) + a * data.points(k + 1)
        pts = np.einsum("nj,njd->nd", wts, P[tris])
        row = points2d[f]
        got = False
        for n, p in zip(names, pts):
            if n not in row:
                continue
            if not np.isfinite(p).all():
                missing += 1
                continue
            X.append(p)
            uv.append(row[n])
            got = True
        if got:
            used.append(f)
    pairs = {"n_points": len(X), "frames_used": used, "frames_outside_markers": outside,
             "points_missing_3d": missing, "landmarks": [int(i) for i in ids]}
    return np.array(X, dtype=np.float64).reshape(-1, 3), np.array(uv, dtype=np.float64).reshape(-1, 2), pairs


def _image_dots(rgb: np.ndarray, *, window: int = 15, min_area: float = 6.0, max_area: float = 400.0):
    """Centroids (pixels, (u, v)) of the small filled blobs of a picture that differ from their surroundings."""
    from scipy import ndimage

    from facevis.fit.autorefine import dot_centroids

    img = np.asarray(rgb, dtype=np.float64)
    med = np.stack([ndimage.median_filter(img[::2, ::2, c], size=window // 2 | 1, mode="nearest")
                    for c in range(3)], axis=-1)
    med = np.repeat(np.repeat(med, 2, axis=0), 2, axis=1)[: img.shape[0], : img.shape[1]]
    diff = np.linalg.norm(img - med, axis=2)
    thresh = max(30.0, 6.0 * float(np.median(diff)) + 1e-9)
    vv, uu = np.mgrid[0:img.shape[0], 0:img.shape[1]]
    return dot_centroids(diff > thresh, diff, uu + 0.5, vv + 0.5, 1.0, min_area=min_area, max_area=max_area)


def marker_dots(markers, camera, video, *, video_start_s: float, frames, reach_px: float = 10.0) -> dict:
    """2-D marker positions from the dots of video frames: each marker where ``camera`` puts it, snapped to a dot.

    For each frame, the recorded markers at the frame's time are projected
    through ``camera`` (the one the landmarks gave: it projects the face
    well even where it is unsure of its depth), and each takes the dot of the
    frame nearest its projection within ``reach_px``, one dot per marker
    (least total distance).  Returns ``{frame: {marker: (u, v)}}``, the
    points-2D of :func:`facevis.evaluation.camera.read_points2d`.
    """
    from scipy.optimize import linear_sum_assignment

    from facevis.io.video import VideoSource

    out: dict[int, dict[str, tuple[float, float]]] = {}
    t0 = markers.start_time_s
    times = t0 + np.arange(markers.n_frames) / markers.rate_hz
    with VideoSource(video) as src:
        for f, rgb in src.frames(np.asarray(sorted(frames)) / src.fps):
            t = video_start_s + f / src.fps
            if not times[0] <= t <= times[-1]:
                continue
            k = int(np.clip(np.searchsorted(times, t) - 1, 0, len(times) - 2))
            a = (t - times[k]) / (times[k + 1] - times[k])
            X = (1 - a) * np.asarray(markers.positions[k], float) + a * np.asarray(markers.positions[k + 1], float)
            ok = np.isfinite(X).all(axis=1)
            if ok.sum() < 3:
                continue
            uv = camera.project(X[ok])
            dots = _image_dots(rgb)
            if len(dots) == 0:
                continue
            D = np.linalg.norm(uv[:, None] - dots[None], axis=2)
            rows, cols = linear_sum_assignment(np.where(D <= reach_px, D, 1e6))
            names = [n for n, o in zip(markers.names, ok) if o]
            got = {names[i]: (float(dots[j, 0]), float(dots[j, 1])) for i, j in zip(rows, cols) if D[i, j] <= reach_px}
            if got:
                out[int(f)] = got
    return out


def calibrate_from_landmarks(session, run_dir, points2d: dict, *, width: int, height: int, fps: float,
                             video_start_s: float, markers=None, video=None, n_video_frames: int | None = None,
                             frames=None, every: int = 3, rounds=(10.0, 5.0, 3.0), source: str = "landmarks",
                             **options):
    """The video camera from the video's landmarks alone, refined on the marker dots the video shows.

    1. The landmarks paired with the synthesized face (:func:`landmark_correspondences`) give a first camera.
       It projects the face well (a few pixels) but is unsure of its depth: a narrow lens trades the
       focal length for the distance, and each landmark sits a pixel or two off the skin point it stands for.
    2. Every ``every``-th frame's recorded markers are projected through it and snapped to the frame's dots
       (:func:`marker_dots`), first within 10 px, then 5 and 3 px with the camera of the round before; the
       marker-dot pairs beyond 3 times the median reprojection error are left out, and the camera is
       calibrated from them as from hand-clicked points.

    ``markers`` (a :class:`facevis.io.markers.MarkerData`) and ``video`` (a path) default to the
    session's; ``n_video_frames`` checks the frames of ``points2d`` and ``source`` names it in errors.
    ``options`` go to :func:`facevis.evaluation.camera.calibrate_dlt` (``square_pixels``,
    ``centre_principal_point``, ``refine``).  Returns ``(camera, report)``; the report has the first
    camera's reprojection error (``landmarks``), and per round the pairs found and kept.

    Raises
    ------
    InputError
        Fewer than 6 pairs at any step.
    """
    from facevis.evaluation.camera import calibrate_dlt, marker_correspondences
    from facevis.io.markers import read_markers

    beyond = [f for f in points2d if n_video_frames is not None and f >= n_video_frames]
    if beyond:
        raise InputError(f"{source}: frame {min(beyond)} is beyond the video's {n_video_frames} frames")
    outside = [(f, m, p) for f, row in points2d.items() for m, p in row.items()
               if not (0 <= p[0] <= width and 0 <= p[1] <= height)]
    if outside:
        f, m, p = outside[0]
        raise InputError(f"{source}: frame {f}, {m} at ({p[0]:g}, {p[1]:g}) px lies outside the {width} x {height} "
                         f"image")
    X, uv, pairs = landmark_correspondences(session, run_dir, points2d, fps=fps, video_start_s=video_start_s,
                                            frames=frames)
    if pairs["n_points"] < 6:
        raise InputError(f"{source}: {pairs['n_points']} landmark correspondences (frames within the marker "
                         f"recording); the calibration needs at least 6")
    camera, first = calibrate_dlt(X, uv, width=width, height=height, **options)
    report = {"landmarks": {"n_points": pairs["n_points"], "n_frames": len(pairs["frames_used"]),
                            "rms_px": first["rms_px"], "max_px": first["max_px"], "fx": camera.fx},
              "rounds": []}
    if markers is None:
        if session.markers is None:
            report["final"] = first
            return camera, report
        markers = read_markers(session.markers)
    video = session.video if video is None else video
    video_frames = sorted(points2d)[::max(int(every), 1)] if frames is None else sorted(frames)
    n_video = int(max(points2d) + 1) if points2d else 0
    rep = first
    for reach in rounds:
        dots = marker_dots(markers, camera, video, video_start_s=video_start_s, frames=video_frames,
                           reach_px=reach)
        Xm, uvm, _ = marker_correspondences(markers, dots, fps=fps, video_start_s=video_start_s,
                                            n_video_frames=max(n_video, max(dots, default=0) + 1),
                                            image_size=(width, height))
        if len(Xm) < 6:
            break
        trial, _ = calibrate_dlt(Xm, uvm, width=width, height=height, **options)
        r = np.linalg.norm(trial.project(Xm) - uvm, axis=1)
        keep = r <= max(3.0 * float(np.median(r)), 0.5)
        if keep.sum() < 6:
            break
        camera, rep = calibrate_dlt(Xm[keep], uvm[keep], width=width, height=height, **options)
        report["rounds"].append({"reach_px": reach, "n_pairs": int(len(Xm)), "n_kept": int(keep.sum()),
                                 "rms_px": rep["rms_px"]})
    report["final"] = rep
    return camera, report
