"""The solve stage of a session: markers to per-frame blend weights and the moving face (the paper's section 5).

:func:`solve_session` chains the stages::

    markers (lab) --head-motion removal--> face markers (head frame)
    fitted basis meshes --registration (to the mean markers)--> registered basis (head frame)
    registered basis + face markers --weight solve--> weights(t) --BlendShapes--> face(t)

and writes the results under ``out/solve/`` (documented in ``docs/solve.rst``).
"""

from __future__ import annotations

import json
import logging
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from facevis.errors import FileFormatError, InputError
from facevis.fit.generic import marker_nodes

__all__ = ["PRIOR_SD", "REGISTRATIONS", "SOLVE_FILES", "SolveResult", "check_solve_model", "read_solve",
           "solve_recording", "solve_session"]

#: The files of a solve folder that :func:`read_solve` needs (besides ``basis/<shape>.vtp``).
SOLVE_FILES = ("report.json", "weights.csv", "head_pose.csv", "markers_head.trc", "held_out.csv")

#: The default prior toward neutral: standard deviation of each blend weight around the neutral shape.
PRIOR_SD = 0.5

#: The registrations of :func:`solve_session`: the joint solve, or the paper's per-scan criteria.
REGISTRATIONS = ("joint", "lstsq", "irls", "trimmed")

log = logging.getLogger(__name__)


def _basis_markers(mesh, names, path) -> np.ndarray:
    """Marker-node positions of a basis mesh; every face marker must have its node."""
    return np.asarray(mesh.points, dtype=np.float64)[marker_nodes(mesh, names, who=str(path))]


@dataclass(frozen=True)
class SolveResult:
    """What ``facevis solve`` wrote into a solve folder, read once and checked (:func:`read_solve`).

    Every reader of a solve (the animation, the comparison, the figures, the
    error fields, the viewer) takes its numbers from here: nothing is solved
    again.

    Attributes
    ----------
    folder : Path
        The solve folder.
    report : dict
        ``report.json``.
    times : ndarray (n_frames,)
        Marker-clock times, s.
    weights : ndarray (n_frames, n_shapes)
        NaN in unsolved frames.
    shapes : tuple of str
    R, t : ndarray (n_frames, 3, 3), (n_frames, 3)
        Lab-from-head poses (``p_lab = R p_head + t``), NaN where no pose.
    markers : MarkerData
        The measured face markers in the head frame.
    held_out : ndarray (n_frames, n_markers)
        Leave-one-marker-out errors, mm (NaN where not defined).
    basis_meshes : list of pyvista.PolyData
        The registered basis meshes (head frame), one per shape.
    """

    folder: Path
    report: dict
    times: np.ndarray
    weights: np.ndarray
    shapes: tuple[str, ...]
    R: np.ndarray
    t: np.ndarray
    markers: object
    held_out: np.ndarray
    basis_meshes: list = field(repr=False)

    @property
    def recording(self) -> str | None:
        """The recording this solve describes (absolute): the one it was derived from, else its marker file."""
        return self.report.get("truth_of") or self.report.get("markers_file")

    @property
    def names(self) -> tuple[str, ...]:
        """Face marker names, in the column order of the markers and the held-out errors."""
        return tuple(self.markers.names)

    @property
    def basis(self) -> np.ndarray:
        """The basis points ``(n_shapes, n_points, 3)``, head frame, mm."""
        return np.stack([np.asarray(m.points, dtype=np.float64) for m in self.basis_meshes])

    def face_axes(self) -> tuple[np.ndarray, np.ndarray] | None:
        """``(front, up)`` of the face in the head frame, from the basis registrations (None without them).

        See :func:`facevis.kinematics.registration.face_axes`.
        """
        from facevis.kinematics.registration import face_axes

        shapes = (self.report.get("registration") or {}).get("shapes") or {}
        rotations = [s["R"] for s in shapes.values() if isinstance(s, dict) and s.get("R") is not None]
        if not rotations:
            return None
        try:
            return face_axes(rotations)
        except InputError:
            return None

    @property
    def marker_nodes(self) -> np.ndarray:
        """The node of each face marker on the basis meshes ``(n_markers,)``."""
        return marker_nodes(self.basis_meshes[0], self.names, who="the registered basis")

    @property
    def basis_markers(self) -> np.ndarray:
        """The marker nodes of every registered basis shape ``(n_shapes, n_markers, 3)``."""
        return self.basis[:, self.marker_nodes]

    @property
    def node_offsets(self) -> np.ndarray:
        """How far each marker's node was slid along each shape's surface ``(n_shapes, n_markers, 3)``, head frame, mm.

        Zeros when the solve did not calibrate the nodes.
        """
        stored = (self.report.get("calibration") or {}).get("node_offsets_mm") or {}
        out = np.zeros((len(self.shapes), len(self.names), 3))
        for j, s in enumerate(self.shapes):
            for i, n in enumerate(self.names):
                if n in stored.get(s, {}):
                    out[j, i] = np.asarray(stored[s][n], dtype=np.float64)
        return out

    @property
    def offsets(self) -> np.ndarray:
        """Each face marker's calibrated offset from its node ``(n_markers, 3)``, head frame, mm (zeros if none)."""
        stored = (self.report.get("calibration") or {}).get("offsets_mm") or {}
        out = np.zeros((len(self.names), 3))
        for i, n in enumerate(self.names):
            if n in stored:
                out[i] = np.asarray(stored[n], dtype=np.float64)
        return out

    @property
    def solved(self) -> np.ndarray:
        """Frames whose weights were solved ``(n_frames,)`` bool."""
        return np.isfinite(self.weights).all(axis=1)

    def synthesized_markers(self) -> np.ndarray:
        """The model's markers of every frame ``(n_frames, n_markers, 3)``, head frame (NaN if unsolved).

        The blended marker nodes, each slid along its shape's surface as calibrated
        (:attr:`node_offsets`), plus each marker's calibrated offset (:attr:`offsets`).
        """
        from facevis.kinematics.weights import blend

        synth = blend(self.basis_markers + self.node_offsets, np.nan_to_num(self.weights)) + self.offsets
        synth[~self.solved] = np.nan
        return synth

    def marker_errors(self) -> np.ndarray:
        """3-D distance of the synthesized to the measured markers ``(n_frames, n_markers)``, mm."""
        return np.linalg.norm(self.synthesized_markers() - np.asarray(self.markers.positions), axis=2)


def read_solve(folder: str | os.PathLike, *, session=None) -> SolveResult:
    """Read and check a solve folder (``RUN/solve``): the one reader of what :func:`solve_session` writes.

    With ``session``, the solve must be one of that session (its shapes and
    face markers).  ``report["markers_file"]`` (and ``truth_of``) are made
    absolute (they are stored relative to the solve folder when they lie in
    the same run).

    Raises
    ------
    FileFormatError
        Naming the file that is missing, damaged, or inconsistent with the
        others (frame counts, shapes, marker names) or with ``session``.
    """
    import pyvista as pv

    from facevis.io.markers import read_markers
    from facevis.io.session import is_safe_name
    from facevis.io.tables import read_head_poses, read_weights_csv

    folder = Path(folder)
    if not folder.is_dir():
        raise FileFormatError(folder, "no solve here; run 'facevis solve' (or 'facevis run') first")
    for name in SOLVE_FILES:
        if not (folder / name).is_file():
            raise FileFormatError(folder / name, "missing from the solve folder; run 'facevis solve' again")
    try:
        report = json.loads((folder / "report.json").read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError, RecursionError) as exc:
        raise FileFormatError(folder / "report.json", f"not valid JSON ({exc})") from None
    if not isinstance(report, dict) or not isinstance(report.get("settings"), dict) or "method" not in report:
        raise FileFormatError(folder / "report.json", "not the report of a solve (no method and settings)")
    for key in ("markers_file", "truth_of"):
        value = report.get(key)
        if value is not None and (not isinstance(value, str) or not value or "\0" in value):
            raise FileFormatError(folder / "report.json", f"{key} must be a path, got {value!r}")
        if value is not None:
            report[key] = str((folder / value).absolute()) if not os.path.isabs(value) else value
    times, weights, shapes = read_weights_csv(folder / "weights.csv")
    bad = [n for n in shapes if not is_safe_name(n)]
    if bad:
        raise FileFormatError(folder / "weights.csv", f"shape name {bad[0]!r} cannot name a basis file")
    if session is not None and tuple(shapes) != tuple(session.shapes):
        raise FileFormatError(folder / "weights.csv", f"shapes {list(shapes)} are not the session's "
                                                      f"{list(session.shapes)} ({session.manifest})")
    t_pose, R, t = read_head_poses(folder / "head_pose.csv")
    markers = read_markers(folder / "markers_head.trc")
    t_held, held, held_names = read_weights_csv(folder / "held_out.csv")
    n = times.size
    for path, count in ((folder / "head_pose.csv", t_pose.size), (folder / "markers_head.trc", markers.n_frames),
                        (folder / "held_out.csv", t_held.size)):
        if count != n:
            raise FileFormatError(path, f"{count} frames, but weights.csv has {n}")
    if tuple(held_names) != tuple(markers.names):
        raise FileFormatError(folder / "held_out.csv", f"markers {list(held_names)} differ from markers_head.trc's "
                                                       f"{list(markers.names)}")
    if session is not None and tuple(markers.names) != tuple(session.face_markers):
        raise FileFormatError(folder / "markers_head.trc", f"markers {list(markers.names)} are not the session's "
                                                           f"face markers ({session.manifest})")
    meshes = []
    for shape in shapes:
        path = folder / "basis" / f"{shape}.vtp"
        if not path.is_file():
            raise FileFormatError(path, "missing from the solve folder; run 'facevis solve' again")
        try:
            mesh = pv.read(path)
        except Exception as exc:  # noqa: BLE001 - VTK raises many kinds
            raise FileFormatError(path, f"not a readable mesh ({exc})") from None
        if not isinstance(mesh, pv.PolyData) or mesh.n_points == 0 or "marker" not in mesh.point_data \
                or "marker_names" not in mesh.field_data:
            raise FileFormatError(path, "not a registered basis mesh (marker point data and names needed)")
        if meshes and mesh.n_points != meshes[0].n_points:
            raise FileFormatError(path, f"{mesh.n_points} points, but {shapes[0]}.vtp has {meshes[0].n_points}")
        meshes.append(mesh)
    try:
        marker_nodes(meshes[0], markers.names, who="the mesh")
    except InputError as exc:
        raise FileFormatError(folder / "basis" / f"{shapes[0]}.vtp", f"has no node for some of the markers "
                                                                     f"{list(markers.names)} ({exc})") from None
    return SolveResult(folder=folder, report=report, times=times, weights=weights, shapes=tuple(shapes), R=R, t=t,
                       markers=markers, held_out=held, basis_meshes=meshes)


def check_solve_model(*, method: str = "affine", bounds=None, ridge: float = 0.0, registration: str = "joint",
                      prior_sd: float | None = PRIOR_SD, scan_frames: str = "auto", node_sd: float | None = None,
                      **_ignored) -> None:
    """The choices of the solve's model checked together, before any work (raises InputError naming the options)."""
    from facevis.kinematics.joint import SCAN_FRAMES

    if registration not in REGISTRATIONS:
        raise InputError(f"--registration {registration!r}: expected one of {', '.join(REGISTRATIONS)}")
    if registration == "joint":
        if method != "affine":
            raise InputError(f"--method {method}: the joint registration solves affine weights (they sum to one, "
                             f"so the lab frame cannot change them); use --method affine, or --registration lstsq "
                             f"for the paper's procedure with another solver")
        if bounds is not None or (ridge or 0) > 0:
            raise InputError("--bounds and --ridge go with the paper's registration (--registration lstsq); the "
                             "joint solve's prior toward neutral is --prior")
    if prior_sd is not None and (isinstance(prior_sd, bool) or not isinstance(prior_sd, int | float)
                                 or not np.isfinite(prior_sd) or prior_sd <= 0):
        raise InputError(f"--prior {prior_sd!r}: expected a standard deviation > 0, or none")
    if scan_frames not in SCAN_FRAMES:
        raise InputError(f"--scan-frames {scan_frames!r}: expected one of {', '.join(SCAN_FRAMES)}")
    if node_sd is not None and (isinstance(node_sd, bool) or not isinstance(node_sd, int | float)
                                or not np.isfinite(node_sd) or node_sd <= 0):
        raise InputError(f"--node-sd {node_sd!r}: expected a standard deviation > 0 (mm)")


def _per_frame_rms(residual: np.ndarray) -> np.ndarray:
    valid = np.isfinite(residual)
    n = valid.sum(axis=1)
    out = np.full(residual.shape[0], np.nan)
    out[n > 0] = np.sqrt(np.nansum(residual ** 2, axis=1)[n > 0] / n[n > 0])
    return out


def _registered_mesh(mesh, R, t):
    """A basis mesh moved into the head frame, ``p_head = R p_scan + t``, with the transform in its field data."""
    from facevis.kinematics.rigid import apply_rigid

    m = mesh.copy(deep=True)
    m.points = apply_rigid(R, t, np.asarray(mesh.points, dtype=np.float64))
    if "Normals" in m.point_data:
        m.point_data["Normals"] = np.asarray(mesh.point_data["Normals"]) @ np.asarray(R).T
    m.field_data["registration_R"] = np.asarray(R)
    m.field_data["registration_t"] = np.asarray(t)
    return m


def _rest_weights(weights: np.ndarray, shapes, neutral: int) -> dict:
    """The weights of the stillest second of the recording: the rest pose, which should read neutral."""
    solved = np.isfinite(weights).all(axis=1)
    frames = np.flatnonzero(solved)
    if frames.size == 0:
        return {"neutral": shapes[neutral], "frames": [], "weights": None}
    k = weights[frames]
    d = np.linalg.norm(k - np.eye(len(shapes))[neutral], axis=1)
    # the frames closest to neutral in the solve's own answer say nothing; take the stillest run instead
    speed = np.r_[0.0, np.linalg.norm(np.diff(k, axis=0), axis=1)]
    n = max(1, min(frames.size, 30))
    window = np.convolve(speed, np.ones(n) / n, mode="valid")
    start = int(np.argmin(window))
    mean = k[start:start + n].mean(axis=0)
    return {"neutral": shapes[neutral], "frames": [int(frames[start]), int(frames[start + n - 1])],
            "weights": {s: float(v) for s, v in zip(shapes, mean)}, "neutral_weight": float(mean[neutral]),
            "distance_from_neutral": float(np.linalg.norm(mean - np.eye(len(shapes))[neutral])),
            "closest_frame_distance": float(d.min())}


def _normals_at(mesh, nodes) -> np.ndarray:
    """The surface normals of a fitted mesh at the given nodes (its own ``Normals`` when it has them)."""
    if "Normals" not in mesh.point_data:
        mesh = mesh.compute_normals(point_normals=True, cell_normals=False, auto_orient_normals=False,
                                    consistent_normals=True, split_vertices=False)
    return np.asarray(mesh.point_data["Normals"], dtype=np.float64)[nodes]


def _solve_joint(session, fits, fit_dir, measured, face_names, options, *, neutral, prior_sd, offsets, robust,
                 scan_frames, use_exclusions, nodes_calibration=True, node_sd=None) -> dict:
    """The joint solve (:mod:`facevis.kinematics.joint`) and what the solve stage writes of it."""
    from facevis.kinematics.joint import (
        NODE_SD,
        align_scans,
        basis_conditioning,
        joint_held_out,
        marker_flags,
        solve_joint,
    )
    from facevis.kinematics.rigid import rotation_angle

    shapes = list(session.shapes)
    P = np.stack([np.asarray(fits[s].points, dtype=np.float64) for s in shapes])
    nodes = marker_nodes(fits[shapes[0]], face_names, who=str(fit_dir / f"{shapes[0]}.vtp"))
    for s in shapes[1:]:
        _basis_markers(fits[s], face_names, fit_dir / f"{s}.vtp")       # every mesh has every marker node
    alignment = align_scans(P, shapes, reference=neutral, frames=scan_frames)
    B = np.stack([alignment.apply(j, P[j][nodes]) for j in range(len(shapes))])
    exclude = np.array([n in session.registration_exclude for n in face_names]) if use_exclusions else None
    normals = np.stack([_normals_at(fits[s], nodes) @ alignment.R[j].T for j, s in enumerate(shapes)]) \
        if nodes_calibration else None
    sol = solve_joint(B, measured, neutral=neutral, prior_sd=prior_sd, offsets=offsets, robust=robust,
                      exclude=exclude, normals=normals, node_sd=NODE_SD if node_sd is None else node_sd,
                      smooth=options["smooth"],
                      smooth_order=options["smooth_order"], rate_hz=options["rate_hz"])
    held = joint_held_out(sol, B, measured, normals=normals)
    registered, per_shape = {}, {}
    for j, s in enumerate(shapes):
        R = sol.R @ alignment.R[j]
        t = sol.R @ alignment.t[j] + sol.t
        registered[s] = _registered_mesh(fits[s], R, t)
        per_shape[s] = {"method": "joint", "R": [[float(v) for v in row] for row in R], "t_mm": [float(v) for v in t],
                        "rotation_deg": float(np.degrees(rotation_angle(R)))}
    flags = marker_flags(sol, face_names, postures=shapes)
    settings = dict(sol.settings)
    settings.update({"ridge_mm2": float(sol.ridge), "sigma_mm": float(sol.sigma_mm), "iterations": sol.iterations,
                     "converged": sol.converged, "scan_frames": scan_frames,
                     "excluded": [face_names[i] for i in settings.get("excluded", [])]})
    weights = np.asarray(sol.weights)
    return {
        "registered": registered, "weights": weights, "held": held, "offsets": np.asarray(sol.offsets),
        "node_offsets": np.asarray(sol.node_offsets) @ sol.R.T,
        "rms": sol.rms, "rms_per_marker": np.asarray(sol.rms_per_marker),
        "rms_per_frame": _per_frame_rms(np.asarray(sol.residual)), "settings": settings,
        "conditioning": basis_conditioning(sol.registered(B), shapes, neutral=neutral),
        "scan_alignment": alignment.report(),
        "registration": {"method": "joint", "markers": list(face_names), "excluded": settings["excluded"],
                         "marker_weights": {n: float(w) for n, w in zip(face_names, sol.marker_weights)},
                         "shapes": per_shape},
        "excluded": settings["excluded"], "markers": flags, "rest_weights": _rest_weights(weights, shapes, neutral),
    }


def _solve_paper(session, fits, fit_dir, measured, face, face_names, options, *, registration, neutral,
                 prior_sd) -> dict:
    """The paper's procedure: each basis mesh registered on its own to the mean markers, then the weights."""
    from facevis.kinematics.joint import basis_conditioning
    from facevis.kinematics.registration import mean_marker_positions, register_basis, registration_report
    from facevis.kinematics.weights import condition_number, held_out_errors, solve_weights

    shapes = list(session.shapes)
    mean = mean_marker_positions(face)
    basis_markers = {name: _basis_markers(m, face_names, fit_dir / f"{name}.vtp") for name, m in fits.items()}
    regs = register_basis(basis_markers, mean, names=face_names, exclude=list(session.registration_exclude),
                          method=registration)
    registered = {name: _registered_mesh(mesh, regs[name].R, regs[name].t) for name, mesh in fits.items()}
    basis = np.stack([_basis_markers(registered[n], face_names, fit_dir / f"{n}.vtp") for n in shapes])
    options = dict(options)
    if prior_sd is not None:
        # the same prior as the joint solve's: a ridge toward neutral, sigma^2 / prior_sd^2, sigma from a plain solve
        plain = solve_weights(basis, measured, **options)
        sigma2 = float(np.nanmean(np.asarray(plain.residual) ** 2)) / 3.0
        options.update(ridge=options["ridge"] + sigma2 / prior_sd ** 2, reference=np.eye(len(shapes))[neutral])
    sol = solve_weights(basis, measured, **options)
    held = held_out_errors(basis, measured, **options)
    conditioning = basis_conditioning(basis, shapes, neutral=neutral)
    conditioning["condition_number_design"] = float(condition_number(basis))
    if options["method"] != "affine":
        conditioning["condition_number"] = conditioning["condition_number_design"]
    weights = np.asarray(sol.weights)
    return {"registered": registered, "weights": weights, "held": held, "offsets": np.zeros((len(face_names), 3)),
            "node_offsets": np.zeros((len(shapes), len(face_names), 3)),
            "rms": sol.rms, "rms_per_marker": np.asarray(sol.rms_per_marker),
            "rms_per_frame": np.asarray(sol.rms_per_frame), "settings": dict(sol.settings, registration=registration,
                                                                             prior_sd=prior_sd),
            "conditioning": conditioning, "registration": registration_report(regs),
            "excluded": list(session.registration_exclude), "rest_weights": _rest_weights(weights, shapes, neutral)}


def solve_recording(session, fits: dict, recording, *, who=None, fit_dir=None, method: str = "affine", bounds=None,
                    ridge: float = 0.0, smooth: float = 0.0, smooth_order: int = 2, registration: str = "joint",
                    prior_sd: float | None = PRIOR_SD, offsets: bool = True, robust: bool = True,
                    scan_frames: str = "auto", use_exclusions: bool = False, nodes: bool = True,
                    node_sd: float | None = None, fill_gaps: int = 5, smooth_pose: int = 0) -> dict:
    """The solve of one recording on fitted basis meshes, in memory: what :func:`solve_session` writes.

    Parameters
    ----------
    session : Session
    fits : dict of str to pyvista.PolyData
        The fitted basis meshes (scan frames), in the session's shape order.
    recording : MarkerData
        The markers (lab frame), with the session's face and head markers.
    who : path-like, optional
        What to name in errors (the marker file).
    **options
        ``method``, ``bounds``, ``ridge``, ``smooth``, ``smooth_order``, ``registration``, ``prior_sd``,
        ``offsets``, ``robust``, ``scan_frames``, ``use_exclusions``, ``nodes``, ``node_sd``,
        ``fill_gaps``, ``smooth_pose``: as for :func:`solve_session`.

    Returns
    -------
    dict
        ``weights`` (n_frames, n_shapes), ``held`` (leave-one-marker-out errors), ``offsets`` (n_markers, 3),
        ``registered`` (shape to registered mesh), ``head_motion``, ``rms`` and the report's sections
        (``settings``, ``conditioning``, ``registration``, ``scan_alignment``, ``markers``, ``rest_weights``).
    """
    from facevis.kinematics.headmotion import remove_head_motion

    check_solve_model(method=method, bounds=bounds, ridge=ridge, registration=registration, prior_sd=prior_sd,
                      scan_frames=scan_frames, node_sd=node_sd)
    who = who or recording.source or "the markers"
    fit_dir = Path(fit_dir) if fit_dir is not None else Path("fit")
    face_names = list(session.face_markers)
    head_names = list(session.head_markers)
    missing = [n for n in face_names + head_names if n not in recording.names]
    if missing:
        raise InputError(f"{who}: markers {missing} of the session are not in the file "
                         f"(it has {list(recording.names)})")
    if len(face_names) < 3:
        raise InputError(f"{session.manifest}: at least 3 face markers are needed, the session lists {len(face_names)}")
    try:
        hm = remove_head_motion(recording, head=head_names, face=face_names, reference="mean", fill_gaps=fill_gaps,
                                smooth_pose=smooth_pose)
    except InputError as exc:
        raise InputError(f"{who}: {exc}") from None
    face = hm.markers
    measured = np.asarray(face.positions)
    empty = ~np.isfinite(measured).all(axis=2).any(axis=1)
    if empty.all():
        raise InputError(f"{who}: no frame has a face marker (and a head pose)")
    options = {"method": method, "bounds": bounds, "ridge": ridge, "smooth": smooth, "smooth_order": smooth_order,
               "rate_hz": face.rate_hz}
    neutral = session.shapes.index(session.neutral)
    if registration == "joint":
        fit = _solve_joint(session, fits, fit_dir, measured, face_names, options, neutral=neutral,
                           prior_sd=prior_sd, offsets=offsets, robust=robust, scan_frames=scan_frames,
                           use_exclusions=use_exclusions, nodes_calibration=nodes, node_sd=node_sd)
    else:
        fit = _solve_paper(session, fits, fit_dir, measured, face, face_names, options, registration=registration,
                           neutral=neutral, prior_sd=prior_sd)
    fit["head_motion"] = hm
    return fit


def _stored_path(path, solve_dir: Path) -> str:
    """How report.json names a file: relative to the solve folder when it lies in the same run, else absolute."""
    path = Path(path).absolute()
    run = Path(solve_dir).absolute().parent
    if run in path.parents:
        return os.path.relpath(path, Path(solve_dir).absolute())
    return str(path)


def solve_session(session, out: str | os.PathLike, *, markers: str | os.PathLike | None = None,
                  method: str = "affine", bounds=None, ridge: float = 0.0, smooth: float = 0.0,
                  smooth_order: int = 2, registration: str = "joint", prior_sd: float | None = PRIOR_SD,
                  offsets: bool = True, robust: bool = True, scan_frames: str = "auto", use_exclusions: bool = False,
                  nodes: bool = True, node_sd: float | None = None, fill_gaps: int = 5, smooth_pose: int = 0,
                  correction: bool = False, correction_radius: float | None = None,
                  time_series: bool = True, fit_dir: str | os.PathLike | None = None,
                  truth_of: str | os.PathLike | None = None, evaluate=None, show_progress=None) -> dict:
    """Solve a session's blend weights from its markers and synthesize the moving face.

    Runs the fit stage first when ``out/fit/`` holds no fitted meshes.

    Parameters
    ----------
    session : Session
    out : path-like
        Output folder; results go to ``out/solve/``.
    markers : path-like, optional
        A marker file to use instead of the session's (same marker names).
    method : {"affine", "lstsq", "bounded", "nnls"}
        Weight solver (:func:`facevis.kinematics.weights.solve_weights`); ``bounds``,
        ``ridge``, ``smooth`` and ``smooth_order`` are passed on.  The joint
        registration solves affine weights only.
    registration : {"joint", "lstsq", "irls", "trimmed"}
        ``"joint"`` (default): the scans aligned to each other on their rigid
        anatomy, then one registration estimated together with the weights and
        the markers' offsets (:mod:`facevis.kinematics.joint`).  The others: the
        paper's procedure, each basis mesh registered on its own to the mean
        markers (:mod:`facevis.kinematics.registration`, with the session's
        exclusion list), then the weights.
    prior_sd : float or None
        The prior toward the neutral shape (:func:`facevis.kinematics.joint.solve_joint`):
        standard deviation of each weight around neutral; None for none.  With
        the paper's registration it is a ridge of the same strength.
    offsets : bool
        Calibrate a constant offset per marker (joint only).
    robust : bool
        Weight down markers that no shape fits (joint only).
    scan_frames : {"auto", "shared", "separate"}
        How the scans' frames are treated (:func:`facevis.kinematics.joint.align_scans`; joint only).
    use_exclusions : bool
        Joint: leave the session's ``registration_exclude`` markers out of the
        solve (by default every marker counts, with its robust weight).
    nodes : bool
        Joint: calibrate each marker's node on each shape, slid along the shape's
        surface to where the recording puts the marker (the marks' error).
    node_sd : float, optional
        The prior of that slide, mm (default :data:`facevis.kinematics.joint.NODE_SD`).
    fill_gaps : int
        Fill marker gaps up to this many frames (:mod:`facevis.kinematics.headmotion`).
    smooth_pose : int
        Smooth the head poses over this many frames (0: per-frame poses).
    correction : bool
        Apply the local correction (:mod:`facevis.kinematics.synthesis`) in the time series.
    correction_radius : float, optional
        Its radius (mm); default :data:`facevis.kinematics.synthesis.CORRECTION_RADIUS_MM`.
    time_series : bool
        Write the animation as a PVD + VTP time series.
    fit_dir : path-like, optional
        Take the fitted meshes from this folder (it must hold them) instead
        of ``out/fit`` (e.g. to solve another marker file on the same fit).
    truth_of : path-like, optional
        The recording ``markers`` was derived from (a compressed copy of it,
        say): the session's truth is applied when it belongs to that one.
    evaluate : callable, optional
        The evaluation against the session's reference, called as
        ``evaluate(session, registered, weights, head_motion, face_names,
        correction_radius=..., show_progress=...)`` when the session names a
        reference surface (``[truth] surface``) and its truth describes the
        recording; what it returns is the report's ``truth`` section.  The
        callers pass :func:`facevis.evaluation.reference.evaluate_solution`
        (``facevis solve``, ``facevis run``).  It is handed in rather than
        imported because the evaluation is a layer above the solve; so the
        report is still written once, whole, with the evaluation in it.
        Without it ``truth`` is None and nothing is evaluated.

    Returns
    -------
    dict
        The report (as written to ``out/solve/report.json``).
    """
    from facevis.files import atomic_path, write_json
    from facevis.fit.stage import fit_session, read_fitted_meshes
    from facevis.io.markers import read_markers, write_markers
    from facevis.io.tables import weights_to_csv, write_head_poses
    from facevis.kinematics.synthesis import CORRECTION_RADIUS_MM, BlendShapes, write_time_series
    from facevis.kinematics.weights import held_out_summary

    check_solve_model(method=method, bounds=bounds, ridge=ridge, registration=registration, prior_sd=prior_sd,
                      scan_frames=scan_frames, node_sd=node_sd)
    out = Path(out)
    if fit_dir is not None:
        fit_dir = Path(fit_dir)
        missing = [s for s in session.shapes if not (fit_dir / f"{s}.vtp").is_file()]
        if missing:
            raise InputError(f"{fit_dir}: no fitted mesh for {', '.join(missing)}")
    else:
        fit_dir = out / "fit"
    if not all((fit_dir / f"{s}.vtp").is_file() for s in session.shapes):
        log.info("no fitted basis meshes yet: running the fit stage first")
        fit_session(session, out, show_progress=show_progress)
    fits = read_fitted_meshes(fit_dir, session.shapes)

    marker_path = Path(markers) if markers is not None else session.markers
    if marker_path is None:
        raise InputError(f"{session.manifest}: [markers] names no marker file, and none was given")
    rec = read_markers(marker_path)
    fit = solve_recording(session, fits, rec, who=marker_path, fit_dir=fit_dir, method=method, bounds=bounds,
                          ridge=ridge, smooth=smooth, smooth_order=smooth_order, registration=registration,
                          prior_sd=prior_sd, offsets=offsets, robust=robust, scan_frames=scan_frames,
                          use_exclusions=use_exclusions, nodes=nodes, node_sd=node_sd, fill_gaps=fill_gaps,
                          smooth_pose=smooth_pose)
    hm = fit["head_motion"]
    face = hm.markers
    face_names = list(session.face_markers)
    measured = np.asarray(face.positions)
    solve_dir = out / "solve"
    (solve_dir / "basis").mkdir(parents=True, exist_ok=True)
    registered = fit["registered"]
    for name, m in registered.items():
        with atomic_path(solve_dir / "basis" / f"{name}.vtp") as tmp:
            m.save(tmp)
    held = fit["held"]
    weights = fit["weights"]
    offsets_mm = fit["offsets"]
    node_offsets_mm = fit["node_offsets"]
    times = np.asarray(face.times)
    weights_to_csv(solve_dir / "weights.csv", times, weights, list(session.shapes))
    weights_to_csv(solve_dir / "held_out.csv", times, held, face_names)
    write_markers(face, solve_dir / "markers_head.trc")
    write_head_poses(solve_dir / "head_pose.csv", times, hm.R, hm.t)

    blend = BlendShapes()
    for name in session.shapes:
        blend.AddInputDataObject(0, registered[name])
    solved = np.isfinite(weights).all(axis=1)
    blend.SetWeights(times, np.where(solved[:, None], weights, np.nan_to_num(weights)))
    if correction:
        from facevis.kinematics.weights import blend as blend_points

        # where the nodes should be for the measured markers: less the offsets and the blended node slides
        slides = blend_points(node_offsets_mm, np.nan_to_num(weights))
        blend.SetCorrection(marker_nodes(registered[session.shapes[0]], face_names, who="the registered basis"),
                            measured - offsets_mm - slides, radius=correction_radius or CORRECTION_RADIUS_MM)
    if time_series:
        write_time_series(blend, solve_dir, name="face", show_progress=show_progress)

    def per_marker(values):
        return {n: (None if not np.isfinite(v) else float(v)) for n, v in zip(face_names, values)}

    report = {
        "session": session.name,
        "markers_file": _stored_path(marker_path, solve_dir),
        "method": method,
        "registration_method": registration,
        "settings": fit["settings"],
        "n_frames": int(times.size),
        "frames_solved": int(solved.sum()),
        "condition_number": float(fit["conditioning"]["condition_number"]),
        "conditioning": fit["conditioning"],
        "head_motion": hm.report(),
        "scan_alignment": fit.get("scan_alignment"),
        "registration": fit["registration"],
        "excluded_markers": fit["excluded"],
        "calibration": {"offsets": bool(np.any(offsets_mm != 0)),
                        "offsets_mm": {n: [float(v) for v in o] for n, o in zip(face_names, offsets_mm)},
                        "nodes": bool(np.any(node_offsets_mm != 0)),
                        "node_sd_mm": fit["settings"].get("node_sd_mm"),
                        "node_offset_rms_mm": {s: float(np.sqrt(np.mean(np.sum(d * d, axis=1))))
                                               for s, d in zip(session.shapes, node_offsets_mm)},
                        "node_offsets_mm": {s: {n: [float(v) for v in d[i]] for i, n in enumerate(face_names)}
                                            for s, d in zip(session.shapes, node_offsets_mm)}},
        "markers": fit.get("markers"),
        "flagged_markers": (fit.get("markers") or {}).get("flagged", {}),
        "rest_weights": fit["rest_weights"],
        "marker_rms_mm": float(fit["rms"]),
        "marker_rms_per_marker_mm": per_marker(fit["rms_per_marker"]),
        "marker_rms_per_frame_mm": [None if not np.isfinite(v) else float(v) for v in fit["rms_per_frame"]],
        "held_out": held_out_summary(held),
        "correction": {"on": bool(correction), "radius_mm": correction_radius or CORRECTION_RADIUS_MM},
        "truth": None,
        "truth_note": None,
    }
    recording = marker_path if truth_of is None else Path(truth_of)
    report["truth_of"] = None if truth_of is None else _stored_path(recording, solve_dir)
    if evaluate is not None and session.truth_surface is not None:
        if not session.truth_applies(recording):
            report["truth_note"] = (f"not evaluated against the session's truth: it belongs to "
                                    f"{', '.join(p.name for p in session.truth_recordings) or 'no recording'}, "
                                    f"this solve used {Path(recording).name}")
            log.info("%s", report["truth_note"])
        else:
            report["truth"] = evaluate(session, registered, weights, hm, face_names,
                                       correction_radius=correction_radius, show_progress=show_progress,
                                       offsets=offsets_mm, node_offsets=node_offsets_mm, fits=fits)
    write_json(solve_dir / "report.json", report)
    return report
