"""The reference of a session (its truth), and a solved session held against it (docs: session.toml, ``[truth]``).

A session may know what its recording really was.  Its manifest says so in
``[truth]``; every entry is optional, and a session without them is solved
and drawn the same, only not evaluated:

``scan_markers``
    The reference marker positions on each scan (JSON, read by
    :func:`facevis.io.reference.read_scan_markers`); the fit stage measures
    the marker nodes of the fitted meshes against them.
``surface``
    The name of a Python module that gives the **reference surface** at any
    time (importable: installed, or on ``sys.path``).  It provides the
    reference-surface protocol, two functions:

    ``reference_surface(t: float, frame: str = "lab", resolution: float = ...) -> pyvista.PolyData``
        The reference skin at marker-clock time ``t`` (s), a triangle mesh
        in mm: in the lab (marker) frame with ``frame="lab"``, in the
        module's head frame with ``frame="head"``.  The head frame follows
        the scans' convention: the skin is wound around the y axis (the
        axis of the scanner's cylinder), so that the sign of a distance
        (outside / inside the skin) is defined there.  ``resolution`` scales
        the surface's sampling: 1.0 the finest, larger coarser and cheaper;
        the evaluation asks for :data:`SURFACE_RESOLUTION`.
    ``lab_from_head(t) -> (R, t)``
        The pose of that head frame in the lab at the times ``t`` (s, a
        number or an array of ``n``): ``R`` of shape ``(n, 3, 3)``, ``t`` of
        shape ``(n, 3)``, with ``p_lab = R p_head + t``.

    The sample session ``sample_data/digital_speaker`` names the digital
    speaker's own truth module there; nothing in facevis outside the
    speaker's package names it.
``recordings``
    The marker files the truth describes (by default ``[markers] file``):
    a solve of any other marker file is not evaluated against it.

:func:`evaluate_solution` is the evaluation of a solve: the distance of the
synthesized face to the reference surface, and the lip gap at the lip
closures when the session names its lip markers (``[markers] lips``) and the
phonemes of its recording (``[annotations] phonemes``, the closures being
those of :data:`facevis.conventions.BILABIALS`).  The solve stage stores it
as the ``truth`` section of ``solve/report.json`` when its caller passes it
(``solve_session(..., evaluate=evaluate_solution)``, as ``facevis solve``
and ``facevis run`` do).  :func:`reference_error_frames` holds the
marker-based error fields of chosen frames against the true per-vertex error
(:func:`reference_vertex_error`).
"""

from __future__ import annotations

import importlib
import os
from pathlib import Path

import numpy as np

from facevis.errors import FileFormatError, InputError
from facevis.fit.generic import marker_nodes

__all__ = ["REFERENCE_PROTOCOL", "SURFACE_FRAME_STEP", "SURFACE_RESOLUTION", "evaluate_solution", "lip_gaps",
           "load_reference", "reference_error_frames", "reference_vertex_error", "registration_truth"]

#: The functions a ``[truth] surface`` module must provide (see the module docstring).
REFERENCE_PROTOCOL = ("reference_surface", "lab_from_head")

#: Every how many marker frames :func:`evaluate_solution` holds the synthesized surface against the reference.
SURFACE_FRAME_STEP = 6

#: The ``resolution`` at which the evaluation asks for the reference surface.
SURFACE_RESOLUTION = 2.0


def load_reference(session):
    """The reference surface of a session (``[truth] surface``), or None when it names none.

    The manifest names a module.  A module that serves more than one session
    (a family of synthetic speakers, say) may also provide
    ``reference_for(session_root: pathlib.Path)``: it is then called with the
    session's folder (the manifest's folder, ``session.root``) and its answer
    (any object with the functions of the protocol, or the module itself) is
    the reference.  Otherwise the module itself is.

    Parameters
    ----------
    session : Session

    Returns
    -------
    module, object or None
        The reference; it provides :data:`REFERENCE_PROTOCOL`.

    Raises
    ------
    FileFormatError
        Naming the manifest, when the module cannot be imported, when its
        ``reference_for`` fails, or when the reference lacks a function of the
        protocol.

    Examples
    --------
    >>> from pathlib import Path
    >>> import facevis
    >>> from facevis.io.session import load_session
    >>> s = load_session(Path(facevis.__file__).resolve().parents[1] / "sample_data" / "digital_speaker")
    >>> load_reference(s).__name__ == s.truth_surface
    True
    """
    name = session.truth_surface
    if name is None:
        return None
    try:
        module = importlib.import_module(name)
    except ImportError as exc:
        raise FileFormatError(session.manifest, f"[truth] surface = {name!r}: no such module can be imported "
                                                f"({exc})") from None
    except Exception as exc:                # the module itself fails: still the manifest's choice to report
        raise FileFormatError(session.manifest, f"[truth] surface = {name!r}: the module fails to import "
                                                f"({type(exc).__name__}: {exc})") from None
    reference, what = module, "the module"
    reference_for = getattr(module, "reference_for", None)
    if callable(reference_for):
        root = Path(getattr(session, "root", None) or Path(session.manifest).parent)
        try:
            reference = reference_for(root)
        except FileFormatError:
            raise
        except Exception as exc:            # the module's own failure: still reported against the manifest
            raise FileFormatError(session.manifest, f"[truth] surface = {name!r}: reference_for({str(root)!r}) "
                                                    f"fails ({type(exc).__name__}: {exc})") from None
        what = f"reference_for({str(root)!r}) returns an object that"
    missing = [f for f in REFERENCE_PROTOCOL if not callable(getattr(reference, f, None))]
    if missing:
        lacks = "lacks" if what == "the module" else "has no"
        raise FileFormatError(session.manifest, f"[truth] surface = {name!r}: {what} {lacks} "
                                                f"{' and '.join(missing)} (a reference surface provides "
                                                f"{', '.join(REFERENCE_PROTOCOL)}; docs: session.toml)")
    return reference


def _head_pose(reference, time: float) -> tuple[np.ndarray, np.ndarray]:
    R, t = reference.lab_from_head(float(time))
    R, t = np.asarray(R, dtype=np.float64), np.asarray(t, dtype=np.float64)
    try:
        return R.reshape(3, 3), t.reshape(3)
    except ValueError:
        raise InputError(f"{getattr(reference, '__name__', reference)}.lab_from_head({time:g}) returned shapes "
                         f"{R.shape} and {t.shape}, expected (1, 3, 3) and (1, 3)") from None


def reference_vertex_error(reference, points, time: float, *, signed: bool = False,
                           resolution: float = SURFACE_RESOLUTION, surface=None) -> np.ndarray:
    """Distance (mm) of synthesized vertices to the reference skin at ``time``.

    Parameters
    ----------
    reference : module
        A reference-surface module (:func:`load_reference`).
    points : array_like, shape (n, 3)
        The synthesized mesh in the **lab** (marker) frame: the blended mesh
        of the head frame carried by the estimated head pose
        (``p_lab = R p_head + t`` of :class:`facevis.kinematics.headmotion.HeadMotion`).
    time : float
        Recording time (s) of the frame.
    signed : bool
        Positive where a vertex lies outside the reference skin, negative
        inside.  The points are carried into the reference's head frame (by
        the inverse of its ``lab_from_head``), where the skin is wound
        around the y axis and the sign is defined.
    resolution : float
        Sampling of the reference surface (its ``reference_surface``).
    surface : pyvista.PolyData, optional
        The reference surface at ``time`` in the head frame
        (``reference.reference_surface(time, frame="head")``), if already built.

    Returns
    -------
    ndarray, shape (n,)
    """
    from facevis.fit.quality import scan_to_mesh_distance

    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise InputError(f"reference_vertex_error: points have shape {p.shape}, expected (n, 3)")
    R, t = _head_pose(reference, time)
    head = (p - t) @ R                                        # p_head = R^T (p_lab - t)
    if surface is None:
        surface = reference.reference_surface(float(time), frame="head", resolution=resolution)
    return scan_to_mesh_distance(head, surface, signed=signed)


def lip_gaps(points, upper_lip: int, lower_lip: int) -> np.ndarray:
    """Upper-to-lower lip marker distance (mm) per frame of points ``(n_frames, m, 3)``.

    Examples
    --------
    >>> lip_gaps(np.array([[[0.0, 0, 0], [0, 0, -3.0]]]), 0, 1)
    array([3.])
    """
    return np.linalg.norm(points[:, upper_lip] - points[:, lower_lip], axis=-1)


def _closure_segments(session) -> list[tuple[str, float, float]]:
    """The phoneme intervals of the lip closures of the session's recording (none without phonemes)."""
    from facevis.conventions import BILABIALS
    from facevis.io.annotations import read_phonemes

    if session.phonemes is None:
        return []
    return [(ph, a, b) for ph, a, b in read_phonemes(session.phonemes) if ph in BILABIALS]


def _mean_rigid(R, t) -> tuple[np.ndarray, np.ndarray]:
    """The mean of rigid transforms ``(n, 3, 3), (n, 3)``: the chordal mean rotation and the mean translation."""
    u, _, vt = np.linalg.svd(R.mean(axis=0))
    return u @ np.diag([1.0, 1.0, np.sign(np.linalg.det(u @ vt))]) @ vt, t.mean(axis=0)


def registration_truth(session, reference, registered: dict, head_motion, face_names, fits=None,
                       closures=()) -> dict | None:
    """The solve's registration of each scan against the true one, and the floor of the data.

    Needs the true pose of the head in each scan (``pose`` in ``[truth] scan_markers``,
    :func:`facevis.io.reference.read_scan_poses`) and the reference's ``lab_from_head``.
    The head frame of the solve is the recording's mean head pose; it is tied
    to the reference's head frame through the estimated and the true head poses
    of every frame (their mean transform).

    Returns
    -------
    dict or None
        None without poses.  ``shapes``: per scan ``rotation_error_deg`` and
        ``node_error_mm`` (RMS over the marker nodes of the registered mesh
        against the truly registered one); ``floor``: marker RMS and held-out
        RMS of affine weights (no prior) with the true marker positions of each
        posture truly registered (``true_basis``, when the file lists every face
        marker of every shape) and with the fitted marker nodes truly
        registered (``fitted_nodes``): what the data allow, before the solve's
        registration; with ``closures`` (``(frame, upper, lower, measured gap)``:
        the frames of the lip closures and the lip markers' columns) also the
        largest difference of the floor's lip gap from the measured one.
    """
    from facevis.io.reference import read_scan_markers, read_scan_poses
    from facevis.kinematics.rigid import apply_rigid, invert_rigid, rotation_angle
    from facevis.kinematics.weights import blend, held_out_errors, solve_weights

    if getattr(session, "truth_scan_markers", None) is None:
        return None
    shapes = list(registered)
    poses = read_scan_poses(session.truth_scan_markers, shapes)
    if set(poses) != set(shapes):
        return None
    ok = np.asarray(head_motion.valid)
    times = np.asarray(head_motion.markers.times)
    if not ok.any():
        return None
    Rt, tt = reference.lab_from_head(times[ok])
    Rt, tt = np.asarray(Rt, dtype=np.float64).reshape(-1, 3, 3), np.asarray(tt, dtype=np.float64).reshape(-1, 3)
    Re, te = np.asarray(head_motion.R)[ok], np.asarray(head_motion.t)[ok]
    # p_solve = Re^T (Rt p_true + tt - te), per frame; their mean ties the two head frames
    X_R, X_t = _mean_rigid(np.einsum("nji,njk->nik", Re, Rt), np.einsum("nji,nj->ni", Re, tt - te))
    nodes = marker_nodes(registered[shapes[0]], face_names, who="the registered basis")
    true_reg, out_shapes = {}, {}
    for s in shapes:
        Ri, ti = invert_rigid(*poses[s])                           # p_true_head = Ri p_scan + ti
        R_true, t_true = X_R @ Ri, X_R @ ti + X_t
        true_reg[s] = (R_true, t_true)
        R_s = np.asarray(registered[s].field_data["registration_R"], dtype=np.float64).reshape(3, 3)
        t_s = np.asarray(registered[s].field_data["registration_t"], dtype=np.float64).reshape(3)
        scan_pts = apply_rigid(*invert_rigid(R_s, t_s), np.asarray(registered[s].points, dtype=np.float64)[nodes])
        d = apply_rigid(R_s, t_s, scan_pts) - apply_rigid(R_true, t_true, scan_pts)
        out_shapes[s] = {"rotation_error_deg": float(np.degrees(rotation_angle(R_s @ R_true.T))),
                         "node_error_mm": float(np.sqrt(np.mean(np.sum(d * d, axis=1))))}
    measured = np.asarray(head_motion.markers.positions)

    def floor(basis):
        sol = solve_weights(basis, measured, method="affine")
        held = held_out_errors(basis, measured, method="affine")
        out = {"marker_rms_mm": float(sol.rms), "held_out_rms_mm": float(np.sqrt(np.nanmean(held ** 2)))}
        gaps = []
        for f, u, lo, gap in closures:
            if np.isfinite(sol.weights[f]).all():
                p = blend(basis, np.asarray(sol.weights)[f])
                gaps.append(abs(float(np.linalg.norm(p[u] - p[lo])) - gap))
        out["lip_gap_max_abs_difference_mm"] = max(gaps) if gaps else None
        return out

    result = {"shapes": out_shapes,
              "rotation_error_deg_max": max(v["rotation_error_deg"] for v in out_shapes.values()),
              "node_error_mm_max": max(v["node_error_mm"] for v in out_shapes.values()), "floor": {}}
    truth = read_scan_markers(session.truth_scan_markers, shapes)
    if all(all(n in truth.get(s, {}) for n in face_names) for s in shapes):
        true_basis = np.stack([apply_rigid(*true_reg[s], np.stack([truth[s][n] for n in face_names]))
                               for s in shapes])
        result["floor"]["true_basis"] = floor(true_basis)
    if fits is not None:
        fitted = np.stack([apply_rigid(*true_reg[s], np.asarray(fits[s].points, dtype=np.float64)[nodes])
                           for s in shapes])
        result["floor"]["fitted_nodes"] = floor(fitted)
    return result


def evaluate_solution(session, registered: dict, weights, head_motion, face_names, *,
                      correction_radius: float | None = None, show_progress=None, offsets=None, node_offsets=None,
                      fits=None) -> dict:
    """Hold a solved face against the session's reference: surface distance and lip closures.

    The synthesized mesh of a frame is carried into the lab frame by the
    estimated head pose and held against the reference surface of that
    instant (:func:`load_reference`).  Three versions of the face are
    measured: the plain blend (the paper's method), the blend with the local
    correction toward all measured markers
    (:func:`facevis.kinematics.synthesis.local_correction`), and, for the lip
    closures, the correction toward every marker but the two lip markers
    measured (the honest version: the correction cannot just copy them).

    This is the ``evaluate`` of :func:`facevis.kinematics.solve.solve_session`
    (which calls it only when the session's truth describes the recording).

    Parameters
    ----------
    session : Session
        With ``[truth] surface``; ``[markers] lips`` and ``[annotations]
        phonemes`` for the closures.
    registered : dict of str to pyvista.PolyData
        The registered basis meshes (head frame), in shape order, with their
        ``marker`` point array and ``marker_names`` field.
    weights : array_like, shape (n_frames, n_shapes)
        The solved weights (NaN rows: unsolved).
    head_motion : HeadMotion
        Of :func:`facevis.kinematics.headmotion.remove_head_motion`: the
        head-frame markers, the poses and which frames are valid.
    face_names : sequence of str
        The face markers, in the columns of ``head_motion.markers``.
    correction_radius : float, optional
        Of the local correction; default
        :data:`facevis.kinematics.synthesis.CORRECTION_RADIUS_MM`.
    offsets : array_like (n_markers, 3), optional
        The markers' calibrated offsets from their nodes (head frame): the
        synthesized markers are the blended nodes plus these.
    node_offsets : array_like (n_shapes, n_markers, 3), optional
        How far the solve slid each marker's node along each shape's surface
        (head frame): the blended slides are added to the blended nodes too.
    fits : dict of str to pyvista.PolyData, optional
        The fitted basis meshes (scan frames), for the floor of
        :func:`registration_truth`.

    Returns
    -------
    dict
        ``surface`` and ``surface_corrected``: the RMS, mean, 95th percentile
        and maximum of the distance from the mesh nodes to the reference
        surface over every :data:`SURFACE_FRAME_STEP`-th frame (and per
        sampled frame); ``closures``: at every lip closure, the frame of the
        smallest measured lip gap, the measured gap and the synthesized gaps
        ``blend``, ``corrected`` and ``corrected_held_out``, with their
        differences (empty without lip markers or phonemes);
        ``closure_max_abs_difference_mm`` per version (None without
        closures); ``registration``: :func:`registration_truth` (None
        without the true scan poses).

    Raises
    ------
    InputError
        When the session names no reference surface.
    """
    from facevis.fit.quality import scan_to_mesh_distance
    from facevis.kinematics.rigid import apply_rigid
    from facevis.kinematics.synthesis import CORRECTION_RADIUS_MM, local_correction
    from facevis.kinematics.weights import blend
    from facevis.progress import progress

    reference = load_reference(session)
    if reference is None:
        raise InputError(f"{session.manifest}: the session names no reference surface ([truth] surface)")
    radius = CORRECTION_RADIUS_MM if correction_radius is None else correction_radius
    face_names = list(face_names)
    shapes = list(registered)
    basis = np.stack([np.asarray(registered[s].points, dtype=np.float64) for s in shapes])
    weights = np.asarray(weights, dtype=np.float64)
    times = np.asarray(head_motion.markers.times)
    measured = np.asarray(head_motion.markers.positions)
    offsets = np.zeros((len(face_names), 3)) if offsets is None else np.asarray(offsets, dtype=np.float64)
    node_offsets = np.zeros((len(registered), len(face_names), 3)) if node_offsets is None else \
        np.asarray(node_offsets, dtype=np.float64)
    ok = np.isfinite(weights).all(axis=1) & np.asarray(head_motion.valid)
    mesh0 = registered[shapes[0]]
    nodes = marker_nodes(mesh0, face_names, who="the registered basis")

    def surface_stats(corrected):
        per_frame, all_d = [], []
        for f in progress(np.nonzero(ok)[0][::SURFACE_FRAME_STEP], desc="truth", enable=show_progress):
            pts = blend(basis, weights[f])
            if corrected:
                slide = blend(node_offsets, weights[f])
                pts = local_correction(pts, nodes, measured[f] - offsets - slide, radius=radius)
            pts = apply_rigid(head_motion.R[f], head_motion.t[f], pts)
            surface = reference.reference_surface(float(times[f]), frame="lab", resolution=SURFACE_RESOLUTION)
            d = np.abs(scan_to_mesh_distance(pts, surface, signed=False))
            all_d.append(d)
            per_frame.append({"time_s": float(times[f]), "rms_mm": float(np.sqrt(np.mean(d * d)))})
        d = np.concatenate(all_d)
        return {"rms_mm": float(np.sqrt(np.mean(d * d))), "mean_mm": float(d.mean()),
                "p95_mm": float(np.percentile(d, 95)), "max_mm": float(d.max()),
                "frame_step": SURFACE_FRAME_STEP, "n_frames": len(per_frame), "per_frame": per_frame}

    closures, closure_frames = [], []
    lips = list(session.lip_markers)
    if len(lips) == 2 and all(n in face_names for n in lips):
        u, lo = face_names.index(lips[0]), face_names.index(lips[1])
        mgap = lip_gaps(measured, u, lo)
        others = np.ones(len(face_names), bool)
        others[[u, lo]] = False
        for ph, a, b in _closure_segments(session):
            inside = np.nonzero((times >= a) & (times <= b) & np.isfinite(mgap) & ok)[0]
            if inside.size == 0:
                continue
            f = int(inside[np.argmin(mgap[inside])])
            pts = blend(basis, weights[f])
            slide = blend(node_offsets, weights[f])
            target = measured[f] - offsets - slide      # where the nodes should be, for the measured markers
            versions = {
                "blend": pts,
                "corrected": local_correction(pts, nodes, target, radius=radius),
                "corrected_held_out": local_correction(pts, nodes[others], target[others], radius=radius),
            }
            entry = {"phoneme": ph, "time_s": float(times[f]), "measured_gap_mm": float(mgap[f])}
            closure_frames.append((f, u, lo, float(mgap[f])))
            for k, p in versions.items():
                marks = p[nodes] + offsets + slide          # the model's markers
                gap = float(np.linalg.norm(marks[u] - marks[lo]))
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
        "registration": registration_truth(session, reference, registered, head_motion, face_names, fits=fits,
                                           closures=closure_frames),
    }


def reference_error_frames(session, solve_dir: str | os.PathLike, *, frames=None, radius: float = 20.0,
                           reach: float = 2.0, method: str = "shepard", resolution: float = SURFACE_RESOLUTION,
                           distance: str = "euclidean") -> list[dict]:
    """The estimated, held-out and true error fields of chosen frames of a solved session with a reference.

    Reads what ``facevis solve`` wrote (:func:`facevis.kinematics.solve.read_solve`: the
    registered basis, the weights, the head poses, the head-frame markers and
    the held-out errors; nothing is solved again) and, for every frame asked
    for, builds the synthesized face, spreads the solve's marker residuals and
    the leave-one-marker-out errors over it
    (:func:`facevis.evaluation.fields.marker_error_field`) and measures the
    true per-vertex error against the reference surface
    (:func:`reference_vertex_error`).

    Parameters
    ----------
    session : Session
        With a reference surface (``[truth] surface``) that describes the
        solved recording.
    solve_dir : path-like or SolveResult
        The ``solve`` folder of ``facevis solve SESSION --out DIR`` (``DIR/solve``), or it read.
    frames : sequence of int, optional
        Marker frames; default every 6th solved frame.
    radius, reach, method
        As for :func:`facevis.evaluation.fields.marker_error_field`.
    resolution : float
        Of the reference surface (:func:`reference_vertex_error`).
    distance : {"euclidean", "geodesic"}
        Straight lines, or along the synthesized mesh
        (:func:`facevis.evaluation.geodesics.geodesic_distances`).

    Returns
    -------
    list of dict
        Per frame: ``frame``, ``time_s``, ``mesh`` (the synthesized face in
        the lab frame, a :class:`pyvista.PolyData`), ``estimate``,
        ``held_out`` and ``truth`` (per vertex, mm), ``evidence``,
        ``markers_synth`` and ``markers_measured`` (lab frame, ``(m, 3)``),
        ``residuals`` and ``held_out_residuals`` (``(m,)``) and ``names``.

    Raises
    ------
    InputError
        When the session names no reference surface, its truth does not
        describe the solved recording, or a frame is not a solved one.
    """
    from facevis.evaluation.fields import frame_marker_residuals, marker_error_field
    from facevis.kinematics.rigid import apply_rigid
    from facevis.kinematics.solve import SolveResult, read_solve
    from facevis.kinematics.weights import blend

    reference = load_reference(session)
    if reference is None:
        raise InputError(f"{session.manifest}: the session names no reference surface ([truth] surface)")
    if distance not in ("euclidean", "geodesic"):
        raise InputError(f"reference_error_frames: unknown distance {distance!r}; expected euclidean or geodesic")
    result = solve_dir if isinstance(solve_dir, SolveResult) else read_solve(solve_dir, session=session)
    if not session.truth_applies(result.recording):
        raise InputError(f"{result.folder}: this solve is of {result.recording}, which the session's truth does not "
                         f"describe ({session.manifest} [truth] recordings)")
    times, weights, registered = result.times, result.weights, result.basis_meshes
    face = list(result.names)
    measured = np.asarray(result.markers.positions)
    basis = result.basis
    held = result.held_out
    synth = result.synthesized_markers()
    residuals = frame_marker_residuals(synth, measured)
    ok = result.solved & np.isfinite(result.R).all(axis=(1, 2))
    nodes = result.marker_nodes
    if frames is None:
        frames = np.nonzero(ok)[0][::6]
    out = []
    for f in np.asarray(frames, dtype=int).ravel():
        if not 0 <= f < len(times) or not ok[f]:
            raise InputError(f"{result.folder}: frame {f} is not a solved frame (0..{len(times) - 1})")
        pts = blend(basis, weights[f])
        opts = {"radius": radius, "reach": reach, "method": method}
        if distance == "geodesic":
            from facevis.evaluation.geodesics import geodesic_distances

            opts["distances"] = geodesic_distances(pts, registered[0].regular_faces, nodes, limit=reach * radius)
        est, evidence = marker_error_field(pts, synth[f], residuals[f], **opts)
        hld, _ = marker_error_field(pts, synth[f], held[f], **opts)
        R, t = result.R[f], result.t[f]
        mesh = registered[0].copy(deep=True)
        mesh.points = apply_rigid(R, t, pts)
        for key in list(mesh.point_data):
            if key not in ("feature_id", "marker"):
                del mesh.point_data[key]
        out.append({"frame": int(f), "time_s": float(times[f]), "mesh": mesh, "estimate": est, "held_out": hld,
                    "truth": reference_vertex_error(reference, mesh.points, float(times[f]), resolution=resolution),
                    "evidence": evidence, "markers_synth": apply_rigid(R, t, synth[f]),
                    "markers_measured": apply_rigid(R, t, measured[f]), "residuals": residuals[f],
                    "held_out_residuals": held[f], "names": face})
    return out
