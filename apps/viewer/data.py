"""What the viewer shows, loaded from a run folder: no trame here, so every function is testable on its own.

The run folder of a path, made when it is incomplete (:func:`resolve_run`, :func:`missing_run_files`);
images and figures as ``data:`` URLs, the way they reach the page (:func:`png_data_url`,
:func:`jpeg_data_url`, :func:`read_image`); the weights and waveform plots with their time axes
(:func:`time_plots`); the mark editor's unwrapped texture (:func:`editor_image`) and the conversions
between marks and the editor's SVG points (:func:`marks_to_points`, :func:`points_to_marks`,
:func:`contour_polylines`), with the marks' confidences: low-confidence points (:func:`low_confidence_count`)
are drawn hollow, and a point the user drags gets confidence 1 (:func:`drop_point`, which moves the
contour points at the same place with it: the shared mouth corners).
"""

from __future__ import annotations

import base64
import io
import json
import logging
import math
from pathlib import Path

import numpy as np

from facevis.errors import InputError

__all__ = ["contour_polylines", "drop_point", "dropped_point", "editor_image", "jpeg_data_url", "low_confidence_count",
           "marks_to_points", "missing_run_files", "png_data_url", "points_to_marks", "read_image", "resolve_run",
           "time_plots"]

log = logging.getLogger("facevis")


def resolve_run(path, *, out=None, show_progress=None):
    """The session and run folder of ``path``: a run folder, or a session (its missing outputs are made).

    A run folder holds ``session.json`` (its ``root`` names the session)
    and ``solve/``; a session folder holds ``session.toml``; for a session,
    the run goes to ``out`` (default ``out/view/<session name>`` under the
    current folder).  A run is complete when its solve folder holds every
    file :func:`facevis.kinematics.solve.read_solve` needs (:data:`facevis.kinematics.solve.SOLVE_FILES`
    and a basis mesh per shape) and ``fit/report.json`` exists; otherwise
    (no run yet, or one made before a file was added, such as
    ``held_out.csv``) fit, solve and the figures run there, as every verb
    runs: the folder and the session are checked first, and the outputs are
    staged, so a failure leaves the folder as it was.
    """
    from facevis.io.session import load_session

    path = Path(path)
    if (path / "session.json").is_file():
        try:
            summary = json.loads((path / "session.json").read_text())
            root = summary["root"]
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise InputError(f"{path / 'session.json'}: not the session summary of a run ({exc})") from None
        session = _with_run_marks(load_session(root), summary)
        run = path
    else:
        session = load_session(path)
        run = Path(out) if out is not None else Path("out") / "view" / session.name
    missing = missing_run_files(session, run)
    if missing:
        _make_run(session, run, missing, show_progress=show_progress)
    return session, run


def _with_run_marks(session, summary: dict):
    """The session with the marks its run used (``facevis run --marks DIR`` records them in session.json)."""
    import dataclasses

    scans = dict(session.scans)
    for name, entry in (summary.get("scans") or {}).items():
        marks = entry.get("marks") if isinstance(entry, dict) else None
        if name in scans and isinstance(marks, str):
            p = (session.root / marks).resolve()
            if p.is_file() and p != scans[name].marks:
                scans[name] = dataclasses.replace(scans[name], marks=p)
    return dataclasses.replace(session, scans=scans)


def missing_run_files(session, run) -> list[str]:
    """The files of a complete run (fit and solve, as the viewer reads them) that ``run`` lacks, relative to it."""
    from facevis.kinematics.solve import SOLVE_FILES

    run = Path(run)
    needed = ["fit/report.json", *(f"solve/{name}" for name in SOLVE_FILES),
              *(f"solve/basis/{shape}.vtp" for shape in session.shapes)]
    return [rel for rel in needed if not (run / rel).is_file()]


def _make_run(session, run: Path, missing: list[str], *, show_progress=None) -> None:
    """Fit, solve and the figures into ``run`` (checked first, staged), saying why in the log."""
    from facevis.files import check_output_folder, staged_folder, write_json
    from facevis.pipeline.run import run_pipeline
    from facevis.pipeline.validate import check_session

    inputs = session.inputs()
    check_output_folder(run, inputs)  # the cheap check first, then every input of the run
    summary = check_session(session, stages=("fit", "solve"), show_progress=show_progress)
    if not (run / "fit").exists() and not (run / "solve").exists():
        why = "holds no run"
    else:
        shown = ", ".join(missing[:3]) + (f" and {len(missing) - 3} more" if len(missing) > 3 else "")
        why = f"holds an incomplete or older run (no {shown})"
    log.info("%s %s: running fit, solve and the figures there", run, why)
    with staged_folder(run, inputs=inputs) as stage:
        run_pipeline(session, stage, video=False, crosscheck=False, check=False, show_progress=show_progress)
        write_json(stage / "session.json", summary, indent=2)     # as 'facevis run': RUN alone reopens it


def png_data_url(rgb: np.ndarray) -> str:
    """An RGB image (``uint8``, rows by columns by 3) as a PNG ``data:`` URL, the way images reach the page."""
    from PIL import Image  # matplotlib's own dependency: in-memory encoding for the page

    buf = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(rgb)).save(buf, format="PNG")
    return "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode()


def jpeg_data_url(rgb: np.ndarray, quality: int = 85) -> str:
    """An RGB image (``uint8``) as a JPEG ``data:`` URL of that ``quality`` (the video frames: smaller than PNG)."""
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(rgb)).save(buf, format="JPEG", quality=quality)
    return "data:image/jpeg;base64," + base64.b64encode(buf.getvalue()).decode()


def _figure_data_url(fig) -> str:
    """A matplotlib figure as a PNG ``data:`` URL (100 dpi)."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100)
    return "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode()


def time_plots(times, weights, names, audio=None, audio_rate=None, audio_start=0.0, *, width_in=6.4):
    """The weights and waveform plots as PNG data URLs, and where their time axes lie (fractions of the width).

    Returns ``{"weights": url, "waveform": url or None, "x0": .., "x1": .., "t0": .., "t1": ..}``;
    time ``t`` is at ``x0 + (t - t0) / (t1 - t0) * (x1 - x0)`` of the image width, so the page draws
    the cursor without redrawing the plots.
    """
    from facevis.figures.style import figure_style, new_figure

    t0, t1 = float(times[0]), float(times[-1])
    out = {"t0": t0, "t1": t1}
    with figure_style():
        fig = new_figure((width_in, 1.9), layout=None)
        ax = fig.add_axes((0.08, 0.2, 0.74, 0.72))
        for j, n in enumerate(names):
            ax.plot(times, weights[:, j], label=n)
        ax.set_xlim(t0, t1)
        ax.set_ylabel("weight")
        ax.set_xlabel("time (s)")
        ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=6, ncol=1)
        out["weights"] = _figure_data_url(fig)
        box = ax.get_position()
        out["x0"], out["x1"] = float(box.x0), float(box.x1)
        out["waveform"] = None
        if audio is not None:
            fig = new_figure((width_in, 1.2), layout=None)
            ax = fig.add_axes((0.08, 0.3, 0.74, 0.62))
            ta = audio_start + np.arange(audio.size) / audio_rate
            keep = (ta >= t0) & (ta <= t1)
            step = max(1, int(keep.sum() // 4000))
            ax.plot(ta[keep][::step], audio[keep][::step], color="0.25", lw=0.5)
            ax.set_xlim(t0, t1)
            ax.set_ylabel("audio")
            ax.set_xlabel("time (s)")
            out["waveform"] = _figure_data_url(fig)
    return out


def editor_image(scan, marks, *, margin_rad=0.25, margin_mm=15.0, scale_mm_per_rad=90.0):
    """The unwrapped texture of a scan around its marks, for the mark editor.

    The image runs in theta decreasing to the right (the speaker's right on
    the viewer's left, as in a frontal view) and height upward; returns the
    PNG data URL and the mapping ``{"theta_max", "height_max", "sx", "width",
    "height"}`` between (theta, height) and the SVG's coordinates:
    ``X = (theta_max - theta) * sx`` (mm, ``sx`` = ``scale_mm_per_rad``),
    ``Y = height_max - height``.
    """
    from facevis.render.scene import fill_void_texture

    pts = np.concatenate([*marks.contours.values(), *[p[None] for p in marks.markers.values()]])
    th0, th1 = pts[:, 0].min() - margin_rad, pts[:, 0].max() + margin_rad
    h0, h1 = pts[:, 1].min() - margin_mm, pts[:, 1].max() + margin_mm
    lg = np.nonzero((scan.theta >= th0) & (scan.theta <= th1))[0]
    lt = np.nonzero((scan.height >= h0) & (scan.height <= h1))[0]
    if lg.size < 2 or lt.size < 2:
        raise InputError(f"{scan.source}: the marks lie outside the scan")
    tex = scan.texture if scan.texture is not None else np.full(scan.radius.shape + (3,), 128, np.uint8)
    tex = fill_void_texture(tex, scan.valid) if scan.texture is not None else tex
    img = tex[lg[::-1]][:, lt[::-1]].transpose(1, 0, 2)               # rows: height down; cols: theta down
    theta_max, height_max = float(scan.theta[lg[-1]]), float(scan.height[lt[-1]])
    theta_min, height_min = float(scan.theta[lg[0]]), float(scan.height[lt[0]])
    return png_data_url(img), {"theta_max": theta_max, "height_max": height_max, "sx": scale_mm_per_rad,
                                "width": (theta_max - theta_min) * scale_mm_per_rad,
                                "height": height_max - height_min}


def marks_to_points(marks, mapping) -> list[dict]:
    """Every contour point and marker as an editable point in SVG coordinates.

    Each point is ``{"kind": "contour" | "marker", "name", "index", "x", "y",
    "confidence", "low"}``: ``confidence`` the mark's (1 for hand marks),
    ``low`` whether it is below :data:`facevis.fit.marks.LOW_CONFIDENCE` (the
    editor draws those hollow).
    """
    from facevis.fit.marks import LOW_CONFIDENCE

    out = []
    for name, pts in marks.contours.items():
        conf = marks.contour_confidence[name]
        for i, (th, h) in enumerate(np.asarray(pts)):
            c = float(conf[i])
            out.append({"kind": "contour", "name": name, "index": i,
                        "x": (mapping["theta_max"] - th) * mapping["sx"], "y": mapping["height_max"] - h,
                        "confidence": c, "low": c < LOW_CONFIDENCE})
    for name, (th, h) in marks.markers.items():
        c = float(marks.marker_confidence[name])
        out.append({"kind": "marker", "name": name, "index": 0,
                    "x": (mapping["theta_max"] - th) * mapping["sx"], "y": mapping["height_max"] - h,
                    "confidence": c, "low": c < LOW_CONFIDENCE})
    return out


def dropped_point(point: dict, x: float, y: float, mapping) -> dict:
    """An editor point dragged to SVG ``(x, y)`` (kept inside the image): a person placed it, confidence 1."""
    return {**point, "x": float(np.clip(float(x), 0, mapping["width"])),
            "y": float(np.clip(float(y), 0, mapping["height"])), "confidence": 1.0, "low": False}


def drop_point(points, i: int, x: float, y: float, mapping) -> list[dict]:
    """The editor's points after point ``i`` was dragged to SVG ``(x, y)`` (:func:`dropped_point`).

    Contour points that sat exactly where point ``i`` sat move with it: the
    mouth corners are points of three contours (``lips_outer`` and both
    inner-lip chains) that must stay at one place for the fit.
    """
    pts = list(points)
    if not 0 <= int(i) < len(pts):
        raise InputError(f"no mark number {i}")
    i = int(i)
    old = pts[i]
    pts[i] = dropped_point(old, x, y, mapping)
    if old["kind"] == "contour":
        for k, p in enumerate(pts):
            if (k != i and p["kind"] == "contour" and abs(p["x"] - old["x"]) < 1e-9
                    and abs(p["y"] - old["y"]) < 1e-9):
                pts[k] = {**dropped_point(p, x, y, mapping), "x": pts[i]["x"], "y": pts[i]["y"]}
    return pts


def low_confidence_count(points) -> int:
    """How many editor points are low-confidence (drawn hollow)."""
    return sum(1 for p in points if p.get("low"))


#: A point farther than this from its template position (rad or mm) was moved, so a person placed it.
_MOVED = 1e-7


def points_to_marks(points, mapping, template):
    """The marks of edited points (the inverse of :func:`marks_to_points`).

    Confidences come from the points (``confidence``; the template's when a
    point has none), and a point that is not where the template has it
    was moved by a person: its confidence is 1.  Contour points that the
    template has at one place (the mouth corners) move together.  The
    result keeps the template's ``marked_by``.
    """
    from facevis.fit.marks import Marks

    contours = {k: np.array(v, dtype=np.float64, copy=True) for k, v in template.contours.items()}
    markers = {k: np.array(v, dtype=np.float64, copy=True) for k, v in template.markers.items()}
    contour_conf = {k: np.array(v, dtype=np.float64, copy=True) for k, v in template.contour_confidence.items()}
    marker_conf = dict(template.marker_confidence)
    for p in points:
        th = mapping["theta_max"] - float(p["x"]) / mapping["sx"]
        h = mapping["height_max"] - float(p["y"])
        if not (math.isfinite(th) and math.isfinite(h)):
            raise InputError(f"mark {p.get('name')!r}: not a finite position")
        if p["kind"] == "contour":
            if p["name"] not in contours or not 0 <= int(p["index"]) < len(contours[p["name"]]):
                raise InputError(f"no contour point {p['name']!r}[{p['index']}] in the marks")
            k = int(p["index"])
            moved = np.abs(contours[p["name"]][k] - (th, h)).max() > _MOVED
            contours[p["name"]][k] = (th, h)
            contour_conf[p["name"]][k] = 1.0 if moved else float(p.get("confidence", contour_conf[p["name"]][k]))
        else:
            if p["name"] not in markers:
                raise InputError(f"no marker {p['name']!r} in the marks")
            moved = np.abs(markers[p["name"]] - (th, h)).max() > _MOVED
            markers[p["name"]] = np.array([th, h])
            marker_conf[p["name"]] = 1.0 if moved else float(p.get("confidence", marker_conf[p["name"]]))
    _move_shared_points(template, contours, contour_conf)
    return Marks(contours=contours, markers=markers, scan=template.scan, source=template.source,
                 contour_confidence=contour_conf, marker_confidence=marker_conf, marked_by=template.marked_by)


def _move_shared_points(template, contours, contour_conf) -> None:
    """Contour points the template has at one place (a mouth corner of three contours) move together.

    When some of them were moved, all take the position of the first moved
    one (in file order) and confidence 1, so the marks stay consistent for
    the fit (:func:`facevis.fit.marks.match_marks`).
    """
    groups: dict[tuple, list] = {}
    for name, pts in template.contours.items():
        for k, (th, h) in enumerate(np.asarray(pts, dtype=np.float64)):
            groups.setdefault((float(th), float(h)), []).append((name, k))
    for (th, h), members in groups.items():
        if len(members) < 2:
            continue
        moved = [(n, k) for n, k in members if np.abs(contours[n][k] - (th, h)).max() > _MOVED]
        if moved:
            to = contours[moved[0][0]][moved[0][1]].copy()
            for n, k in members:
                contours[n][k] = to
                contour_conf[n][k] = 1.0


def contour_polylines(points) -> list[dict]:
    """SVG polylines of the contours of edited points."""
    lines: dict[str, list] = {}
    for p in points:
        if p["kind"] == "contour":
            lines.setdefault(p["name"], []).append((p["index"], p["x"], p["y"]))
    return [{"name": k, "points": " ".join(f"{x:.2f},{y:.2f}" for _, x, y in sorted(v))} for k, v in lines.items()]


def read_image(path) -> np.ndarray:
    """The RGB pixels (``uint8``, rows by columns by 3, alpha dropped) of an image file (OpenImageIO).

    Raises :class:`facevis.errors.InputError`, naming the file, when it cannot be read.
    """
    import OpenImageIO as oiio

    buf = oiio.ImageBuf(str(path))
    if buf.has_error:
        raise InputError(f"{path}: not a readable image ({buf.geterror()})")
    px = buf.get_pixels(oiio.UINT8)
    if px is None or px.size == 0:
        raise InputError(f"{path}: not a readable image")
    return np.ascontiguousarray(px[..., :3])
