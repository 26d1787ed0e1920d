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

__all__ = ["SOLVE_FILES", "SolveResult", "read_solve", "solve_session"]

#: The files of a solve folder that :func:`read_solve` needs (besides ``basis/<shape>.vtp``).
SOLVE_FILES = ("report.json", "weights.csv", "head_pose.csv", "markers_head.trc", "held_out.csv")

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
    def solved(self) -> np.ndarray:
        """Frames whose weights were solved ``(n_frames,)`` bool."""
        return np.isfinite(self.weights).all(axis=1)

    def synthesized_markers(self) -> np.ndarray:
        """The blended marker nodes of every frame ``(n_frames, n_markers, 3)``, head frame (NaN if unsolved)."""
        from facevis.kinematics.weights import blend

        synth = blend(self.basis_markers, np.nan_to_num(self.weights))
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


def _stored_path(path, solve_dir: Path) -> str:
    """How report.json names a file: relative to the solve folder when it lies in the same run, else absolute."""
    path = Path(path).absolute()
    run = Path(solve_dir).absolute().parent
    if run in path.parents:
        return os.path.relpath(path, Path(solve_dir).absolute())
    return str(path)


def solve_session(session, out: str | os.PathLike, *, markers: str | os.PathLike | None = None,
                  method: str = "lstsq", bounds=None, ridge: float = 0.0, smooth: float = 0.0,
                  smooth_order: int = 2, registration: str = "lstsq", fill_gaps: int = 5, smooth_pose: int = 0,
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
    method : {"lstsq", "affine", "bounded", "nnls"}
        Weight solver (:func:`facevis.kinematics.weights.solve_weights`); ``bounds``,
        ``ridge``, ``smooth`` and ``smooth_order`` are passed on.
    registration : {"lstsq", "irls", "trimmed"}
        Rigid registration of the basis meshes (:mod:`facevis.kinematics.registration`).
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
    from facevis.kinematics.headmotion import remove_head_motion
    from facevis.kinematics.registration import mean_marker_positions, register_basis, registration_report
    from facevis.kinematics.rigid import apply_rigid
    from facevis.kinematics.synthesis import CORRECTION_RADIUS_MM, BlendShapes, write_time_series
    from facevis.kinematics.weights import condition_number, held_out_errors, held_out_summary, solve_weights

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
    face_names = list(session.face_markers)
    head_names = list(session.head_markers)
    missing = [n for n in face_names + head_names if n not in rec.names]
    if missing:
        raise InputError(f"{marker_path}: markers {missing} of the session are not in the file "
                         f"(it has {list(rec.names)})")
    if len(face_names) < 3:
        raise InputError(f"{session.manifest}: at least 3 face markers are needed, the session lists {len(face_names)}")
    try:
        hm = remove_head_motion(rec, head=head_names, face=face_names, reference="mean", fill_gaps=fill_gaps,
                                smooth_pose=smooth_pose)
    except InputError as exc:
        raise InputError(f"{marker_path}: {exc}") from None
    face = hm.markers
    measured = np.asarray(face.positions)
    empty = ~np.isfinite(measured).all(axis=2).any(axis=1)
    if empty.all():
        raise InputError(f"{marker_path}: no frame has a face marker (and a head pose)")

    # registration of every basis mesh onto the mean markers of the recording (head frame)
    mean = mean_marker_positions(face)
    basis_markers = {name: _basis_markers(m, face_names, fit_dir / f"{name}.vtp") for name, m in fits.items()}
    regs = register_basis(basis_markers, mean, names=face_names, exclude=list(session.registration_exclude),
                          method=registration)
    solve_dir = out / "solve"
    (solve_dir / "basis").mkdir(parents=True, exist_ok=True)
    registered = {}
    for name, mesh in fits.items():
        r = regs[name]
        m = mesh.copy(deep=True)
        m.points = apply_rigid(r.R, r.t, np.asarray(mesh.points, dtype=np.float64))
        if "Normals" in m.point_data:
            m.point_data["Normals"] = np.asarray(mesh.point_data["Normals"]) @ np.asarray(r.R).T
        m.field_data["registration_R"] = np.asarray(r.R)
        m.field_data["registration_t"] = np.asarray(r.t)
        registered[name] = m
        with atomic_path(solve_dir / "basis" / f"{name}.vtp") as tmp:
            m.save(tmp)
    basis = np.stack([_basis_markers(registered[n], face_names, solve_dir / "basis" / f"{n}.vtp")
                      for n in session.shapes])

    options = {"method": method, "bounds": bounds, "ridge": ridge, "smooth": smooth, "smooth_order": smooth_order,
               "rate_hz": face.rate_hz}
    sol = solve_weights(basis, measured, **options)
    held = held_out_errors(basis, measured, **options)
    times = np.asarray(face.times)
    weights_to_csv(solve_dir / "weights.csv", times, sol.weights, list(session.shapes))
    weights_to_csv(solve_dir / "held_out.csv", times, held, face_names)
    write_markers(face, solve_dir / "markers_head.trc")
    write_head_poses(solve_dir / "head_pose.csv", times, hm.R, hm.t)

    blend = BlendShapes()
    for name in session.shapes:
        blend.AddInputDataObject(0, registered[name])
    solved = np.asarray(sol.solved)
    blend.SetWeights(times, np.where(solved[:, None], sol.weights, np.nan_to_num(sol.weights)))
    if correction:
        nodes = marker_nodes(registered[session.shapes[0]], face_names, who="the registered basis")
        blend.SetCorrection(nodes, measured, radius=correction_radius or CORRECTION_RADIUS_MM)
    if time_series:
        write_time_series(blend, solve_dir, name="face", show_progress=show_progress)

    def per_marker(values):
        return {n: (None if not np.isfinite(v) else float(v)) for n, v in zip(face_names, values)}

    report = {
        "session": session.name,
        "markers_file": _stored_path(marker_path, solve_dir),
        "method": method,
        "settings": sol.settings,
        "n_frames": int(times.size),
        "frames_solved": int(solved.sum()),
        "condition_number": float(condition_number(basis)),
        "head_motion": hm.report(),
        "registration": registration_report(regs),
        "excluded_markers": list(session.registration_exclude),
        "marker_rms_mm": float(sol.rms),
        "marker_rms_per_marker_mm": per_marker(sol.rms_per_marker),
        "marker_rms_per_frame_mm": [None if not np.isfinite(v) else float(v) for v in sol.rms_per_frame],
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
            report["truth"] = evaluate(session, registered, sol.weights, hm, face_names,
                                       correction_radius=correction_radius, show_progress=show_progress)
    write_json(solve_dir / "report.json", report)
    return report
