"""The automatic-marks stage of a session: ``facevis marks auto`` (docs: marking).

For each scan the landmarks of its frontal render (:mod:`facevis.render.landmarks`) become feature marks
(:mod:`facevis.fit.automarks`), written with their figure (:mod:`facevis.figures.marks`) and measured
against the session's truth or hand marks.
"""

from __future__ import annotations

import numpy as np

from facevis.errors import InputError

__all__ = ["FINE_FEATURES", "auto_mark_session", "reference_marks"]

#: Contour groups of the accuracy targets: eyes, lips and nose (1 mm), the rest (2 mm).
FINE_FEATURES = ("eye_", "lips_", "nose_")


def reference_marks(session, name: str) -> tuple[dict | None, str]:
    """The marks automatic marks of scan ``name`` are measured against, and what they are.

    The session's truth (``[truth] scan_markers`` with ``marks``) first, else
    the manifest's marks when a person made them (every confidence 1).
    """
    from facevis.fit.marks import read_marks
    from facevis.io.reference import read_scan_marks

    if session.truth_scan_markers is not None:
        truth = read_scan_marks(session.truth_scan_markers, [name])
        if name in truth:
            return truth[name], "truth"
    entry = session.scans[name]
    if entry.marks is not None:
        hand = read_marks(entry.marks)
        if hand.all_confident and hand.marked_by in ("", "hand"):
            return {"contours": hand.contours, "markers": hand.markers}, "hand marks"
    return None, ""


def auto_mark_session(session, out, *, scans=None, figures: bool = True, show_progress: bool = False) -> dict:
    """Automatic marks of a session's scans, written into the folder ``out``.

    Writes ``out/<scan>.json`` (feature-marks format, version 2 with the
    confidences), ``out/<scan>.png`` (the marks over the colour map, with the
    reference marks when the session has them) and ``out/report.json``: per
    scan the model's face score, the low-confidence points, and the median
    error per contour against the reference (the truth or hand marks).

    Parameters
    ----------
    session : facevis.io.session.Session
    out : path-like
        The folder (a staging folder: the caller commits it).
    scans : sequence of str, optional
        The scans to mark (default: all).

    Markers of the session that the generic layout does not have (a session
    of its own marker set) cannot be placed: ``markers_not_placed`` lists
    them, and they are to be marked by hand.

    Raises
    ------
    InputError
        An unknown scan, a scan without a colour map, no generic mesh, the
        model's runtime missing, or a scan where the model finds no face.
    """
    import dataclasses
    from pathlib import Path

    from facevis.files import write_json
    from facevis.fit.automarks import auto_mark_scan, marks_errors
    from facevis.fit.generic import read_generic
    from facevis.fit.marks import write_marks
    from facevis.io.scans import scan_to_mesh
    from facevis.landmarks.model import MODEL_NAME, FaceLandmarker
    from facevis.progress import progress
    from facevis.render.landmarks import landmarks_on_scan

    names = list(session.shapes if scans is None else scans)
    unknown = [n for n in names if n not in session.scans]
    if unknown:
        raise InputError(f"{session.manifest}: no scans {unknown} (the session's are {list(session.shapes)})")
    missing = [n for n in names if session.scans[n].texture is None]
    if missing:
        raise InputError(f"{session.manifest}: scans {missing} have no texture (colour map); automatic marks need it")
    if session.generic_mesh is None or session.generic_contours is None:
        raise InputError(f"{session.manifest}: no [generic] mesh and contours to mark the features of")
    generic = read_generic(session.generic_mesh, session.generic_contours)
    from facevis.fit.automarks import CHAINS

    needed = ("eye_right", "eye_left", "lips_outer")
    lacking = [k for k in needed if k not in generic.contours.contours]
    if lacking:
        known = ", ".join(sorted(CHAINS))
        raise InputError(f"{session.generic_contours}: automatic marks need the contours {list(needed)}, and this "
                         f"generic mesh lacks {lacking} (the landmark rules know {known}; the other contours are "
                         f"carried by them)")
    landmarker = FaceLandmarker()
    out = Path(out)
    layout = set(generic.contours.markers) - set(generic.contours.dropped)
    unplaced = [m for m in session.face_markers if m not in layout]
    report = {"model": MODEL_NAME, "scans": {}, "markers_not_placed": unplaced}
    for name in progress(names, desc="auto marks", enable=show_progress, unit="scan"):
        scan = session.read_scan(name)
        try:
            found = landmarks_on_scan(scan, scan_to_mesh(scan), landmarker)
            am = auto_mark_scan(scan, generic, found, markers=session.face_markers)
        except InputError as exc:
            raise InputError(f"{session.scans[name].file}: scan {name!r}: {exc}") from exc
        marks = dataclasses.replace(am.marks, scan=name)
        write_marks(marks, out / f"{name}.json")
        reference, what = reference_marks(session, name)
        errors = marks_errors(scan, marks, reference) if reference is not None else None
        entry = {"face_score": am.landmarks.score, "marks": f"{name}.json",
                 "low_confidence": marks.low_confidence(), "n_low_confidence": len(marks.low_confidence())}
        if errors is not None:
            fine = [v for k, v in errors.items() if k.startswith(FINE_FEATURES)]
            rest = [v for k, v in errors.items() if not k.startswith(FINE_FEATURES) and k != "markers"]
            entry["against"] = what
            entry["median_error_mm"] = errors
            entry["median_error_fine_mm"] = float(np.median(fine)) if fine else None
            entry["median_error_rest_mm"] = float(np.median(rest)) if rest else None
        if figures:
            from facevis.figures.marks import plot_marks

            plot_marks(scan, marks, out / f"{name}.png", reference=reference, errors=errors,
                       closed={k: c for k, (_, c) in generic.contours.contours.items()},
                       title=f"scan {name}: automatic marks" + (f" (black: the {what})" if what else ""))
            entry["figure"] = f"{name}.png"
        report["scans"][name] = entry
    write_json(out / "report.json", report)
    return report
