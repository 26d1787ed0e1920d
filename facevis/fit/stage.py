"""Generalized fitting: the generic mesh warped onto a scan by feature morphing (the paper's section 4).

:func:`fit_generic_mesh` runs the two VTK filters of :mod:`facevis.fit.filters`
(:class:`~facevis.fit.filters.FeatureMorphFilter`, then
:class:`~facevis.fit.filters.ScanSampler`) on the generic mesh of
:mod:`facevis.fit.generic`; :func:`fit_session` fits every basis scan of a
session and measures the fits.  The fitted mesh's arrays are listed in
:mod:`facevis.fit.filters`.
"""

from __future__ import annotations

import os
from dataclasses import replace
from pathlib import Path

import numpy as np

from facevis.errors import InputError
from facevis.fit.filters import FeatureMorphFilter, ScanSampler
from facevis.fit.generic import GenericMesh, read_generic
from facevis.fit.marks import Marks, read_marks
from facevis.fit.morph import BN_A, BN_B, BN_P, FoldError

#: The adapted generic mesh and its contours in the fit folder, when the fit adapted it (:mod:`facevis.fit.adapt`).
ADAPTED_MESH, ADAPTED_CONTOURS = "generic_mesh.vtp", "generic_contours.json"

__all__ = ["ADAPTED_CONTOURS", "ADAPTED_MESH", "fit_generic_mesh", "fit_session", "fitted_generic",
           "read_fitted_mesh", "read_fitted_meshes"]


def fit_generic_mesh(scan, marks, *, generic: GenericMesh, method: str = "beier-neely", a: float = BN_A,
                     b: float = BN_B, p: float = BN_P):
    """Fit the generic mesh to one scan.

    Parameters
    ----------
    scan : CylindricalScan
        The scan (with its texture, if any).
    marks : Marks or path-like
        The scan's feature marks.
    generic : GenericMesh
        From :func:`facevis.fit.generic.read_generic`.
    method : {"beier-neely", "tps"}
        The warp of the non-feature nodes.
    a, b, p : float
        Beier-Neely weights (see :mod:`facevis.fit.morph`).

    Returns
    -------
    pyvista.PolyData
        The fitted mesh (its arrays: :mod:`facevis.fit.filters`).

    Raises
    ------
    FacevisError
        Marks that do not match the generic contours, marks outside the
        scan, a scan without valid samples under the face, folded marks.

    Examples
    --------
    >>> from pathlib import Path
    >>> import facevis
    >>> from facevis.io.session import load_session
    >>> s = load_session(Path(facevis.__file__).parents[1] / "sample_data" / "digital_speaker")
    >>> generic = read_generic(s.generic_mesh, s.generic_contours)
    >>> fitted = fit_generic_mesh(s.read_scan("a"), s.scans["a"].marks, generic=generic)
    >>> fitted.n_points == generic.mesh.n_points
    True
    """
    import pyvista as pv

    from facevis.io.readers import scan_to_grid

    if not isinstance(marks, Marks):
        marks = read_marks(marks)
    _check_marks_on_scan(scan, marks)
    morph = FeatureMorphFilter()
    morph.SetInputDataObject(0, generic.mesh)
    morph.SetContours(generic.contours)
    morph.SetMarks(marks)
    morph.SetMethod(method)
    morph.SetWeights(a, b, p)
    sampler = ScanSampler()
    sampler.SetInputConnection(0, morph.GetOutputPort())
    sampler.SetInputDataObject(1, scan_to_grid(scan))
    morph.update()
    sampler.update()
    return pv.wrap(sampler.GetOutputDataObject(0)).copy(deep=True)


def _check_marks_on_scan(scan, marks: Marks) -> None:
    """Refuse a mark outside the scan's grid (by more than MAX_MARK_VOID_MM) before it can fold the warp."""
    from facevis.fit.filters import MAX_MARK_VOID_MM
    from facevis.fit.sampler import ARC_RADIUS

    theta, height = np.asarray(scan.theta), np.asarray(scan.height)
    h0, h1 = float(height.min()), float(height.max())
    t0, t1 = float(theta.min()), float(theta.max())
    points = [(f"contour {c} point {i}", p) for c, pts in marks.contours.items() for i, p in enumerate(pts)]
    points += [(f"marker {m}", p) for m, p in marks.markers.items()]
    for what, (t, h) in points:
        dh = max(h0 - h, h - h1, 0.0)
        dt = max(t0 - t, t - t1, 0.0) * ARC_RADIUS
        if not (np.isfinite(t) and np.isfinite(h)) or max(dh, dt) > MAX_MARK_VOID_MM:
            where = (f"the scan's longitudes (theta {t0:.3f}..{t1:.3f} rad)" if not np.isfinite(t) or dt >= dh
                     else f"the scan's heights ({h0:.1f}..{h1:.1f} mm)")
            raise InputError(f"scan {scan.name!r}: the mark of {what} at (theta {t:.4f} rad, height {h:.1f} mm) lies "
                             f"outside {where}")


def fit_session(session, out: str | os.PathLike, *, method: str = "beier-neely", crosscheck: bool = True,
                show_progress=None) -> dict:
    """Fit the generic mesh to every basis scan of a session and measure the fits.

    Writes, under ``out/fit/``: ``<shape>.vtp`` (the fitted basis meshes, one
    topology), the generic mesh adapted to the session's markers when the
    session's generic mesh lacks some of them
    (:func:`facevis.fit.adapt.session_generic`; ``generic_mesh.vtp`` and
    ``generic_contours.json``) and ``report.json`` (per scan
    :func:`facevis.fit.quality.fit_report`, and the settings), every file atomically.  Nothing is rendered: the
    pictures of the fit (``heatmaps.png``, ``histogram.png``) are
    :func:`facevis.pipeline.figures.fit_figures`, made from this folder.

    Parameters
    ----------
    session : Session
        From :func:`facevis.io.session.load_session`; it must name the generic
        mesh and the marks of every scan.
    out : path-like
        Output folder (``fit/`` is created in it).
    method : {"beier-neely", "tps"}
    crosscheck : bool
        Also measure the scan-to-mesh distances with pymeshlab.

    Returns
    -------
    dict
        The report (as written to ``report.json``).
    """
    from facevis.files import atomic_path, write_json
    from facevis.fit.quality import fit_report

    if session.generic_mesh is None or session.generic_contours is None:
        raise InputError(f"{session.manifest}: [generic] must name the generic mesh and its contours to fit")
    missing = [name for name, e in session.scans.items() if e.marks is None]
    if missing:
        raise InputError(f"{session.manifest}: scans {missing} have no feature marks ([scans.<name>] marks)")
    from facevis.fit.adapt import session_generic, write_generic

    generic, adaptation = session_generic(session)
    truth = None
    if session.truth_scan_markers is not None:
        from facevis.io.reference import read_scan_markers

        truth = read_scan_markers(session.truth_scan_markers, session.shapes)
    fitted, generic, adaptation, reason = _fit_all(session, generic, adaptation, method, show_progress)
    folder = Path(out) / "fit"
    folder.mkdir(parents=True, exist_ok=True)
    if adaptation is not None:      # the generic mesh the fits were made from, beside them
        write_generic(generic, folder / ADAPTED_MESH, folder / ADAPTED_CONTOURS)
    reports = {}
    for name in session.shapes:
        with atomic_path(folder / f"{name}.vtp") as tmp:
            fitted[name].save(tmp)
        true_markers = None if truth is None else truth.get(name)
        reports[name] = fit_report(session.read_scan(name), fitted[name], true_markers=true_markers,
                                   crosscheck=crosscheck, marks=read_marks(session.scans[name].marks))
    marker_errors = [m["error_mm"] for r in reports.values() if r["markers"]
                     for m in r["markers"]["per_marker"].values()]
    report = {
        "session": session.name,
        "method": method,
        "weights": {"a_mm": BN_A, "b": BN_B, "p": BN_P} if method == "beier-neely" else None,
        "generic": {"mesh": str(session.generic_mesh), "n_nodes": int(generic.mesh.n_points),
                    "n_triangles": int(generic.mesh.n_cells),
                    "n_features": int((np.asarray(generic.mesh.point_data["feature_id"]) >= 0).sum()),
                    "adapted": None if adaptation is None else {
                        **adaptation.to_json(), "mesh": ADAPTED_MESH, "contours": ADAPTED_CONTOURS, "why": reason}},
        "summary": {
            "rms_mm_max": max(r["distance"]["rms"] for r in reports.values()),
            "n_flipped_total": int(sum(r["triangles"]["n_flipped"] for r in reports.values())),
            "marker_rms_mm": float(np.sqrt(np.mean(np.square(marker_errors)))) if marker_errors else None,
        },
        "scans": reports,
    }
    write_json(folder / "report.json", report)
    return report


def _fit_one(session, name, generic, method):
    """One scan's fit, its errors naming the scan's files."""
    scan = session.read_scan(name)
    entry = session.scans[name]
    try:
        return fit_generic_mesh(scan, entry.marks, generic=generic, method=method)
    except FoldError as exc:
        conflict = None if exc.conflict is None else replace(exc.conflict, scan=name, marks_file=str(entry.marks))
        raise FoldError(f"{entry.marks}: {exc} (scan {name}, {entry.file.name})", exc.triangles,
                        conflict=conflict, proven=exc.proven) from None
    except InputError as exc:
        msg = str(exc)
        if msg.startswith(f"scan {name!r}:"):
            raise InputError(f"{entry.file}: {msg.split(': ', 1)[1]} where the marks {entry.marks} place the "
                             f"feature nodes") from None
        if not Path(msg.split(": ", 1)[0]).exists():      # a message that names no file: the marks are at fault
            raise InputError(f"{entry.marks}: {msg} (scan {name}, {entry.file.name})") from None
        raise


def _fit_all(session, generic, adaptation, method, show_progress):
    """Every scan's fit; marker nodes of the generic layout that fold a scan are re-placed from the marks, once.

    Returns ``(fitted, generic, adaptation, reason)``: the meshes by shape, the
    generic mesh they come from, its :class:`~facevis.fit.adapt.Adaptation`
    (None: the session's generic mesh as it is) and why it was adapted.
    """
    from facevis.fit.adapt import session_generic
    from facevis.progress import progress

    reason = None if adaptation is None else "the generic mesh lacks some of the session's face markers"
    while True:
        fitted = {}
        try:
            for name in progress(session.shapes, desc="fit", enable=show_progress):
                fitted[name] = _fit_one(session, name, generic, method)
            return fitted, generic, adaptation, reason
        except FoldError as exc:
            labels = {} if exc.conflict is None else exc.conflict.labels
            markers = sorted({v.split(" ", 1)[1] for v in labels.values() if v.startswith("marker ")})
            if not markers or not session.face_markers or (adaptation is not None and adaptation.replaced):
                raise _with_crossings(session, exc, markers) from None
            # the generic mesh's own marker nodes sit elsewhere, relative to the contours, than this face's
            try:
                generic, adaptation = session_generic(session, replace=True)
            except InputError as why:
                raise _with_crossings(session, exc, markers,
                                      note=f"placing the marker nodes again was not possible: {why}") from None
            reason = (f"the generic mesh's nodes of markers {', '.join(markers)} fold scan "
                      f"{exc.conflict.scan}: every marker node placed again from the marks of scan "
                      f"{adaptation.reference_scan}")


def _with_crossings(session, exc, markers, *, note: str | None = None):
    """The fold error, told what crosses (:func:`facevis.fit.adapt.crossings`) and, with ``note``, more.

    Contours that cross, markers on the other side of a contour than on the first scan.
    """
    from facevis.fit.adapt import crossings
    from facevis.fit.marks import read_generic_contours, read_marks

    conflict = exc.conflict
    if conflict is None or not conflict.scan:
        return exc
    first = session.shapes[0]
    try:
        closed = {k for k, (_, c) in read_generic_contours(session.generic_contours).contours.items() if c}
        here = read_marks(session.scans[conflict.scan].marks)
        found = crossings(here, read_marks(session.scans[first].marks), markers=markers, closed=closed) \
            if conflict.scan != first else crossings(here, here, closed=closed)
    except InputError:
        found = []
    if note:
        found.append(note)
    if not found:
        return exc
    msg = str(exc)
    cut = msg.rfind(" (scan ")
    text = f"{msg[:cut]}: {'; '.join(found)}{msg[cut:]}" if cut > 0 else f"{msg}: {'; '.join(found)}"
    return FoldError(text, exc.triangles, conflict=conflict, proven=exc.proven)


def fitted_generic(session, fit_dir: str | os.PathLike) -> GenericMesh:
    """The generic mesh a fit folder's meshes come from.

    Its adapted mesh when the fit adapted one, else the session's (adapted as
    the fit would, :func:`facevis.fit.adapt.session_generic`).
    """
    from facevis.fit.adapt import session_generic

    fit_dir = Path(fit_dir)
    if (fit_dir / ADAPTED_MESH).is_file() and (fit_dir / ADAPTED_CONTOURS).is_file():
        return read_generic(fit_dir / ADAPTED_MESH, fit_dir / ADAPTED_CONTOURS)
    return session_generic(session)[0]


def read_fitted_mesh(path: str | os.PathLike):
    """A fitted basis mesh of a fit folder (``fit/<shape>.vtp``), checked to be one.

    Parameters
    ----------
    path : str or os.PathLike

    Returns
    -------
    pyvista.PolyData

    Raises
    ------
    InputError
        A missing or unreadable file, or a mesh without points or without the
        ``marker`` array of the generic mesh.
    """
    import pyvista as pv

    path = Path(path)
    try:
        mesh = pv.read(path)
        if mesh.n_points == 0 or "marker" not in mesh.point_data:
            raise ValueError("no points or no 'marker' array")
    except Exception as exc:  # noqa: BLE001 - VTK's readers raise many kinds
        raise InputError(f"{path}: not a readable fitted mesh ({type(exc).__name__}: {exc})") from None
    return mesh


def read_fitted_meshes(fit_dir: str | os.PathLike, shapes) -> dict:
    """The fitted basis meshes of a fit folder, ``{shape: mesh}`` in ``shapes`` order, all of one topology.

    Each is read by :func:`read_fitted_mesh`.

    Raises
    ------
    InputError
        As :func:`read_fitted_mesh`, or a mesh of another topology than the
        first shape's.
    """
    fit_dir = Path(fit_dir)
    shapes = list(shapes)
    meshes = {name: read_fitted_mesh(fit_dir / f"{name}.vtp") for name in shapes}
    ref = meshes[shapes[0]]
    for name, m in meshes.items():
        if m.n_points != ref.n_points or not np.array_equal(m.regular_faces, ref.regular_faces):
            raise InputError(f"{fit_dir / (name + '.vtp')}: basis mesh of another topology than "
                             f"{shapes[0]}.vtp ({m.n_points} points vs {ref.n_points})")
    return meshes
