"""Check a whole session, and the options of a run, before the first stage does any work (docs: the error contract).

:func:`check_session` reads every file a run would read, with the same
readers, and the cross-file facts no single reader can see: the markers the
manifest names are in the marker file, every scan's marks match the generic
mesh's contours, the audio has samples, the video covers the recording, the
camera has the video's size, the chosen times lie in the recording.  It
returns the facts it read (what ``facevis session info`` prints) or raises
the first problem as a :class:`~facevis.errors.FacevisError` naming its file.

Checking costs one read of each input (about a second for the digital
speaker), which a stage then repeats: the price of failing before anything
is written.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np

from facevis.errors import FileFormatError, InputError
from facevis.io.session import check_times

__all__ = ["STAGES", "check_session", "check_solve_options", "session_stages"]

#: What a call will do with the session: ``fit`` needs the generic mesh and every scan's marks, ``solve`` the
#: markers (and a fit), ``video`` the audio, video and camera it finds, ``info`` only reads what is there.
STAGES = ("info", "fit", "solve", "video")


def session_stages(session, *, markers=None) -> tuple[str, ...]:
    """The stages a whole run can do on ``session``: fit with a generic mesh and marks, solve with markers too."""
    fit = session.generic_mesh is not None and all(e.marks is not None for e in session.scans.values())
    solve = fit and (session.markers is not None or markers is not None)
    return ("fit", "solve", "video") if solve else ("fit",) if fit else ("info",)


def check_solve_options(*, n_shapes: int | None = None, method: str = "lstsq", bounds=None, ridge: float = 0.0,
                        smooth: float = 0.0, fill_gaps: int = 5, **_ignored) -> None:
    """The weight-solve options, checked before any work, with the checks of the solver itself.

    ``n_shapes`` (the session's number of basis shapes) lets per-shape bounds
    be checked; without it the bounds must be numbers.

    Raises
    ------
    InputError
        ``bounds`` without ``method="bounded"`` or the reverse, bounds that are
        NaN or not ``lo < hi``, a negative or non-finite ``ridge`` or
        ``smooth``, smoothing with bounds, a negative ``fill_gaps``.
    """
    from facevis.kinematics.weights import METHODS, check_weight_options

    if method not in METHODS:
        raise InputError(f"--method {method!r}: expected one of {', '.join(METHODS)}")
    if bounds is not None and method == "bounded" and all(np.ndim(b) == 0 for b in bounds):
        lo, hi = (float(b) for b in bounds)
        if math.isnan(lo) or math.isnan(hi) or not lo < hi:
            raise InputError(f"--bounds {lo:g} {hi:g}: expected LO < HI (-inf and inf allowed)")
    for name, v in (("--ridge", ridge), ("--smooth", smooth)):
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v) or v < 0:
            raise InputError(f"{name} {v}: expected a finite penalty >= 0")
    if isinstance(fill_gaps, bool) or not isinstance(fill_gaps, int) or fill_gaps < 0:
        raise InputError(f"--fill-gaps {fill_gaps}: expected a number of frames >= 0")
    who = "--method/--bounds" if bounds is not None or method in ("bounded", "nnls") else "solve options"
    check_weight_options(n_shapes or 1, method=method, bounds=bounds, ridge=ridge, smooth=smooth, who=who)


def _recording(session, markers) -> tuple[dict, object]:
    from facevis.io.markers import markers_info, read_markers

    path = Path(markers) if markers is not None else session.markers
    rec = read_markers(path)
    if rec.n_frames < 1:
        raise FileFormatError(path, "holds no frame")
    names = list(session.face_markers) + list(session.head_markers)
    missing = [n for n in names if n not in rec.names]
    if missing:
        raise FileFormatError(path, f"markers {missing} of the session ({session.manifest.name}) are not in the "
                                    f"file (it has {list(rec.names)})")
    info = markers_info(rec)
    return {k: info[k] for k in ("n_markers", "n_frames", "rate_hz", "duration_s", "units")}, rec


def check_session(session, *, stages=("info",), markers: str | os.PathLike | None = None, times=None,
                  show_progress=None) -> dict:
    """Read every input of ``session`` a call of ``stages`` will use, and check them together.

    Parameters
    ----------
    session : Session
        From :func:`facevis.io.session.load_session`.
    stages : sequence of str
        From :data:`STAGES`.  ``info`` reads what is there; ``fit`` also
        requires the generic mesh and every scan's marks; ``solve`` the markers
        and at least 3 face markers; ``video`` checks the audio, the video and
        its camera (when the session has them).
    markers : path-like, optional
        A marker file used instead of the session's (``--markers``).
    times : sequence of float, optional
        Marker-clock times (``--times``): each must lie within the recording.

    Returns
    -------
    dict
        :meth:`Session.summary` with the facts read from the files: per scan
        ``nlg``, ``nlt``, ``n_valid``, ``void_fraction``, ``r_min_mm``,
        ``r_max_mm``; the markers' ``n_markers``, ``n_frames``, ``rate_hz``,
        ``duration_s``, ``units``; the audio's ``rate_hz`` and ``duration_s``;
        the video's ``fps``, ``n_frames``, ``width``, ``height``,
        ``duration_s``, ``has_audio``.

    Raises
    ------
    FacevisError
        The first problem found, naming its file.

    Examples
    --------
    >>> from pathlib import Path
    >>> import facevis
    >>> from facevis.io.session import load_session
    >>> root = Path(facevis.__file__).resolve().parents[1] / "sample_data" / "digital_speaker"
    >>> facts = check_session(load_session(root), stages=("fit", "solve"))
    >>> facts["markers"]["n_frames"], facts["markers"]["rate_hz"]
    (300, 60.0)
    """
    from facevis.io.scans import scan_summary
    from facevis.progress import progress

    stages = set(stages)
    unknown = stages - set(STAGES)
    if unknown:
        raise InputError(f"check_session: unknown stages {sorted(unknown)}; expected some of {', '.join(STAGES)}")
    d = session.summary()
    fit = "fit" in stages or "solve" in stages
    generic = None
    if fit:
        if session.generic_mesh is None or session.generic_contours is None:
            raise FileFormatError(session.manifest, "[generic] must name the generic mesh and its contours to fit")
        unmarked = [name for name, e in session.scans.items() if e.marks is None]
        if unmarked:
            raise FileFormatError(session.manifest, f"scans {unmarked} have no feature marks ([scans.<name>] marks)")
        from facevis.fit.adapt import session_generic

        generic, _ = session_generic(session)     # adapted to the session's markers, as the fit will
    elif session.generic_mesh is not None and session.generic_contours is not None \
            and all(e.marks is not None for e in session.scans.values()):
        from facevis.fit.adapt import session_generic

        generic, _ = session_generic(session)
    elif session.generic_mesh is not None and session.generic_contours is not None:
        from facevis.fit.generic import read_generic

        generic = read_generic(session.generic_mesh, session.generic_contours)
    for name in progress(session.shapes, desc="check scans", enable=show_progress):
        s = scan_summary(session.read_scan(name))
        d["scans"][name].update({k: s[k] for k in ("nlg", "nlt", "n_valid", "void_fraction", "r_min_mm", "r_max_mm")})
        marks_path = session.scans[name].marks
        if marks_path is not None:
            from facevis.fit.marks import match_marks, read_marks

            marks = read_marks(marks_path)
            if generic is not None:
                match_marks(generic.contours, marks)

    span = None
    if markers is not None or session.markers is not None:
        facts, rec = _recording(session, markers)
        d["markers"].update(facts)
        span = (float(rec.times[0]), float(rec.times[-1]))
        d["markers"]["span_s"] = list(span)
    if "solve" in stages:
        if span is None:
            raise FileFormatError(session.manifest, "[markers] names no marker file, and none was given")
        if len(session.face_markers) < 3:
            raise FileFormatError(session.manifest, f"at least 3 face markers are needed, [markers] face lists "
                                                    f"{len(session.face_markers)}")
    if times is not None:
        if span is None:
            raise InputError("--times: the session has no marker recording to place them in")
        check_times(times, *span)

    if session.truth_scan_markers is not None:    # the reference and the annotations, when the session has them
        from facevis.io.reference import read_scan_markers

        read_scan_markers(session.truth_scan_markers, session.shapes)
    if session.phonemes is not None:
        from facevis.io.annotations import read_phonemes

        read_phonemes(session.phonemes)
    if session.truth_surface is not None:
        from facevis.evaluation.reference import load_reference

        load_reference(session)

    if session.audio is not None:
        from facevis.io.audio import read_wav

        samples, rate = read_wav(session.audio)
        if len(samples) == 0:
            raise FileFormatError(session.audio, "holds no audio samples")
        d["audio"].update({"rate_hz": rate, "duration_s": len(samples) / rate})
    if session.video is not None:
        from facevis.io.video import probe_video

        v = probe_video(session.video)
        if v["n_frames"] < 1:
            raise FileFormatError(session.video, "holds no video frame")
        d["video"].update({k: v[k] for k in ("fps", "n_frames", "width", "height", "duration_s", "has_audio")})
        first = session.video_start_s
        last = first + (v["n_frames"] - 1) / v["fps"]
        d["video"]["span_s"] = [first, last]
        if "video" in stages and span is not None and session.camera is not None and (
                first > span[0] + 1.0 / v["fps"] or last < span[1] - 1.0 / v["fps"]):
            raise FileFormatError(session.video, f"the video covers {first:.2f} .. {last:.2f} s of the marker clock "
                                                 f"(start_time_s {session.video_start_s:+g} in "
                                                 f"{session.manifest.name}), shorter than the recording "
                                                 f"({span[0]:.2f} .. {span[1]:.2f} s)")
        if session.camera is not None:
            from facevis.evaluation.camera import read_camera

            cam = read_camera(session.camera)
            if (cam.width, cam.height) != (v["width"], v["height"]):
                raise FileFormatError(session.camera, f"the camera is {cam.width} x {cam.height} but the video "
                                                      f"{session.video.name} is {v['width']} x {v['height']}")
    elif session.camera is not None:
        from facevis.evaluation.camera import read_camera

        read_camera(session.camera)
    return d
