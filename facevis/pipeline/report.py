"""The run's report: every number as one JSON-ready dict, and one self-contained HTML page.

:func:`report_numbers` merges the stage reports (``out/fit/report.json``,
``out/solve/report.json`` and whatever else a run adds) into one dict that
:func:`json.dumps` writes as strict JSON: numpy values become Python
numbers and lists, NaN and infinities become ``null``.

:func:`write_report_html` turns that dict and a set of PNG figures into one
HTML file with no outside reference at all: the figures are embedded as
base64 ``data:`` URIs, the style sheet is inline, there are no scripts and no
links, so the page opens in any browser from a mail attachment or a USB
stick.  All text from the reports is escaped.

Examples
--------
>>> import json
>>> numbers = report_numbers({"session": "s", "summary": {"rms_mm_max": float("nan")}}, None)
>>> json.dumps(numbers["fit"])
'{"session": "s", "summary": {"rms_mm_max": null}}'
"""

from __future__ import annotations

import base64
import datetime as _dt
import html
import logging
import math
import os
from collections.abc import Mapping
from pathlib import Path

from facevis import __version__
from facevis.errors import FileFormatError, InputError
from facevis.files import atomic_path, json_ready

__all__ = ["report_numbers", "write_report_html"]

log = logging.getLogger(__name__)

_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_RESERVED = ("facevis_version", "session", "fit", "solve")


def report_numbers(fit_report: Mapping | None, solve_report: Mapping | None, extra: Mapping | None = None) -> dict:
    """Merge the stage reports of a run into one JSON-ready dict.

    Parameters
    ----------
    fit_report : dict or None
        The fit stage's report (``out/fit/report.json``), or None if the
        stage did not run.
    solve_report : dict or None
        The solve stage's report (``out/solve/report.json``), or None.
    extra : dict, optional
        More sections by name (for instance ``"evaluate"``, ``"animation"``
        or ``"sentence"``); they are added at the top level.

    Returns
    -------
    dict
        ``facevis_version``, ``session`` (the session name both stage
        reports give, or None), ``fit``, ``solve`` and the ``extra``
        sections, every value passed through :func:`facevis.files.json_ready` (NaN ->
        ``None``), so ``json.dumps(..., allow_nan=False)`` succeeds.

    Raises
    ------
    InputError
        A report that is not a dict, reports of two different sessions, an
        ``extra`` section named like a reserved key (``facevis_version``,
        ``session``, ``fit``, ``solve``), or a value JSON cannot hold.
    """
    sessions = set()
    for name, rep in (("fit_report", fit_report), ("solve_report", solve_report)):
        if rep is None:
            continue
        if not isinstance(rep, Mapping):
            raise InputError(f"report_numbers: {name} must be a dict (a stage's report.json) or None, "
                             f"got {type(rep).__name__}")
        if rep.get("session") is not None:
            sessions.add(str(rep["session"]))
    if len(sessions) > 1:
        raise InputError(f"report_numbers: the stage reports are of different sessions: {', '.join(sorted(sessions))}")
    out = {"facevis_version": __version__, "session": sessions.pop() if sessions else None,
           "fit": json_ready(fit_report, where="fit"), "solve": json_ready(solve_report, where="solve")}
    if extra is not None:
        if not isinstance(extra, Mapping):
            raise InputError(f"report_numbers: extra must be a dict of sections, got {type(extra).__name__}")
        for key, value in extra.items():
            key = str(key)
            if key in _RESERVED:
                raise InputError(f"report_numbers: extra section {key!r} clashes with a reserved key "
                                 f"({', '.join(_RESERVED)})")
            out[key] = json_ready(value, where=key)
    return out


# --------------------------------------------------------------------------------------------
# HTML
# --------------------------------------------------------------------------------------------

_CSS = """
body { font-family: system-ui, -apple-system, "Segoe UI", Roboto, Helvetica, Arial, sans-serif;
       margin: 2em auto; max-width: 1100px; padding: 0 1em; color: #222; line-height: 1.4; }
header { border-bottom: 2px solid #0072B2; margin-bottom: 1.5em; }
h1 { font-size: 1.6em; margin-bottom: 0.2em; }
h2 { font-size: 1.25em; margin-top: 2em; border-bottom: 1px solid #ddd; }
h3 { font-size: 1.05em; }
.meta { color: #555; margin: 0.2em 0 1em 0; }
.meta span { margin-right: 1.5em; }
table { border-collapse: collapse; margin: 0.6em 0 1.2em 0; font-size: 0.9em; }
th, td { border: 1px solid #ccc; padding: 0.25em 0.6em; text-align: right; }
th { background: #f0f4f8; }
td.k, th.k { text-align: left; }
tr:nth-child(even) td { background: #fafafa; }
figure { margin: 1em 0 2em 0; }
figure img { max-width: 100%; height: auto; border: 1px solid #eee; }
figcaption { color: #444; font-size: 0.9em; }
details summary { cursor: pointer; color: #0072B2; }
.none { color: #999; }
"""


def _fmt(value) -> str:
    """Format one value for a table cell (escaped)."""
    if value is None:
        return '<span class="none">&ndash;</span>'
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, int):
        return html.escape(str(value))
    if isinstance(value, float):
        if not math.isfinite(value):
            return '<span class="none">&ndash;</span>'
        if value != 0 and (abs(value) >= 1e4 or abs(value) < 1e-3):
            return html.escape(f"{value:.3e}")
        return html.escape(f"{value:.4g}")
    if isinstance(value, list):
        if len(value) <= 6 and all(v is None or isinstance(v, (int, float, str)) for v in value):
            return html.escape("[") + ", ".join(_fmt(v) for v in value) + html.escape("]")
        return html.escape(f"({len(value)} values)")
    return html.escape(str(value))


def _table(header: list[str], rows: list[list], *, key_columns: int = 1) -> str:
    if not rows:
        return ""
    head = "".join(f'<th class="k">{html.escape(h)}</th>' if i < key_columns else f"<th>{html.escape(h)}</th>"
                   for i, h in enumerate(header))
    body = []
    for row in rows:
        cells = "".join(f'<td class="k">{_fmt(v)}</td>' if i < key_columns else f"<td>{_fmt(v)}</td>"
                        for i, v in enumerate(row))
        body.append(f"<tr>{cells}</tr>")
    return f"<table>\n<thead><tr>{head}</tr></thead>\n<tbody>\n" + "\n".join(body) + "\n</tbody>\n</table>\n"


def _get(d, *keys):
    for k in keys:
        if not isinstance(d, Mapping) or k not in d:
            return None
        d = d[k]
    return d


def _flatten(d, prefix: str = "") -> list[list]:
    """Every scalar leaf as (dotted key, value); long lists are summarized."""
    rows = []
    if isinstance(d, Mapping):
        for k, v in d.items():
            rows.extend(_flatten(v, f"{prefix}.{k}" if prefix else str(k)))
    elif isinstance(d, list) and d and all(isinstance(v, Mapping) for v in d) and len(d) <= 20:
        for i, v in enumerate(d):
            rows.extend(_flatten(v, f"{prefix}[{i}]"))
    else:
        rows.append([prefix, d])
    return rows


def _summary_rows(report: Mapping) -> list[list]:
    fit, solve = report.get("fit"), report.get("solve")
    rows = [
        ["fit: largest scan RMS distance (mm)", _get(fit, "summary", "rms_mm_max")],
        ["fit: flipped triangles (all scans)", _get(fit, "summary", "n_flipped_total")],
        ["fit: marker RMS on the scans (mm)", _get(fit, "summary", "marker_rms_mm")],
        ["fit: generic mesh adapted to the session's markers", _adapted(fit)],
        ["solve: method", _get(solve, "method")],
        ["solve: registration", _get(solve, "registration_method")],
        ["solve: flagged markers", None if solve is None or not isinstance(solve.get("flagged_markers"), Mapping)
         else (", ".join(f"{n} ({', '.join(f)})" for n, f in solve["flagged_markers"].items()) or "none")],
        ["solve: neutral weight at rest", _get(solve, "rest_weights", "neutral_weight")],
        ["solve: frames solved", None if solve is None else
         f"{_get(solve, 'frames_solved')} of {_get(solve, 'n_frames')}"],
        ["solve: condition number of the basis", _get(solve, "condition_number")],
        ["solve: marker RMS (mm)", _get(solve, "marker_rms_mm")],
        ["solve: held-out marker RMS (mm)", _get(solve, "held_out", "rms")],
        ["truth: surface RMS (mm)", _get(solve, "truth", "surface", "rms_mm")],
        ["truth: surface RMS, corrected (mm)", _get(solve, "truth", "surface_corrected", "rms_mm")],
        ["truth: largest registration error of a scan (deg)",
         _get(solve, "truth", "registration", "rotation_error_deg_max")],
        ["truth: floor, held-out RMS with the fitted nodes truly registered (mm)",
         _get(solve, "truth", "registration", "floor", "fitted_nodes", "held_out_rms_mm")],
    ]
    return [r for r in rows if r[1] is not None]


def _adapted(fit: Mapping | None) -> str | None:
    """One phrase on the adaptation of the generic mesh (``fit.generic.adapted``), or None when there was none."""
    a = _get(fit, "generic", "adapted")
    if not a:
        return None
    return (f"{len(a.get('added', []))} marker nodes placed from scan {a.get('reference_scan')}, "
            f"{len(a.get('kept', []))} kept, {len(a.get('dropped', []))} dropped: {a.get('why')}")


def _fit_rows(fit: Mapping | None) -> list[list]:
    scans = _get(fit, "scans")
    if not isinstance(scans, Mapping):
        return []
    rows = []
    for name, s in scans.items():
        rows.append([name, _get(s, "face_region", "n_samples"), _get(s, "distance", "rms"),
                     _get(s, "distance", "mean"), _get(s, "distance", "p95"), _get(s, "distance", "max"),
                     _get(s, "triangles", "n_flipped"), _get(s, "triangles", "min_angle_3d_deg"),
                     _get(s, "void", "n_nodes"), _get(s, "markers", "rms_mm"), _get(s, "markers", "max_mm")])
    return rows


def _marker_rows(solve: Mapping | None) -> list[list]:
    per = _get(solve, "marker_rms_per_marker_mm")
    if not isinstance(per, Mapping):
        return []
    held = _get(solve, "held_out", "rms_per_marker")
    n_held = _get(solve, "held_out", "n_per_marker")
    names = list(per)
    held = held if isinstance(held, list) and len(held) == len(names) else [None] * len(names)
    n_held = n_held if isinstance(n_held, list) and len(n_held) == len(names) else [None] * len(names)
    excluded = set(_get(solve, "excluded_markers") or [])
    markers = _get(solve, "markers", "markers")
    markers = markers if isinstance(markers, Mapping) else {}

    def extra(name):
        m = markers.get(name) if isinstance(markers.get(name), Mapping) else {}
        return [m.get("weight"), m.get("offset_norm_mm"), ", ".join(m.get("flags") or []) or None]

    return [[name, per[name], held[i], n_held[i], name not in excluded, *extra(name)] for i, name in enumerate(names)]


def _registration_rows(solve: Mapping | None) -> list[list]:
    shapes = _get(solve, "registration", "shapes")
    if not isinstance(shapes, Mapping):
        return []
    return [[name, _get(s, "rms_mm"), _get(s, "max_used_mm"), _get(s, "rotation_deg"),
             len(_get(s, "used") or []), _get(s, "converged")] for name, s in shapes.items()]


def _list_table(items) -> str:
    if not isinstance(items, list) or not items or not all(isinstance(v, Mapping) for v in items):
        return ""
    keys: list[str] = []
    for item in items:
        keys.extend(k for k in item if k not in keys and not isinstance(item[k], (Mapping, list)))
    return _table(keys, [[item.get(k) for k in keys] for item in items])


def _truth_html(truth: Mapping | None) -> str:
    if not isinstance(truth, Mapping):
        return ""
    parts = ["<h2>Against the truth</h2>\n"]
    surf = [[label, _get(truth, key, "rms_mm"), _get(truth, key, "mean_mm"), _get(truth, key, "p95_mm"),
             _get(truth, key, "max_mm"), _get(truth, key, "n_frames")]
            for key, label in (("surface", "blend"), ("surface_corrected", "blend + local correction"))
            if isinstance(truth.get(key), Mapping)]
    if surf:
        parts.append("<h3>Surface distance to the true face</h3>\n")
        parts.append(_table(["face", "RMS (mm)", "mean (mm)", "p95 (mm)", "max (mm)", "frames checked"], surf))
    if truth.get("closures"):
        parts.append("<h3>Lip gap at the lip closures</h3>\n")
        parts.append(_list_table(truth["closures"]))
    rest = [r for r in _flatten({k: v for k, v in truth.items() if k not in ("surface", "surface_corrected",
                                                                                  "closures")})]
    if rest:
        parts.append("<h3>Other checks</h3>\n")
        parts.append(_table(["quantity", "value"], rest))
    return "".join(parts)


def _figure_html(title: str, path) -> str:
    path = Path(path)
    if path.suffix.lower() != ".png":
        raise InputError(f"write_report_html: figure {title!r}: {path} is not a PNG (only PNG figures are embedded)")
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise FileFormatError(path, f"cannot read the figure {title!r} ({exc.strerror})") from None
    if not data.startswith(_PNG_SIGNATURE):
        raise FileFormatError(path, f"figure {title!r} is not a PNG file (bad signature)")
    uri = "data:image/png;base64," + base64.b64encode(data).decode("ascii")
    t = html.escape(str(title))
    return f'<figure>\n<img src="{uri}" alt="{t}">\n<figcaption>{t}</figcaption>\n</figure>\n'


def write_report_html(report: Mapping, figures: Mapping[str, str | os.PathLike], path: str | os.PathLike, *,
                      title: str, sentence: str | None = None, date: str | None = None) -> Path:
    """Write one self-contained HTML page with the run's key numbers and figures.

    Parameters
    ----------
    report : dict
        The merged report of :func:`report_numbers` (``session``, ``fit``,
        ``solve`` and extra sections; any of them may be missing).
    figures : dict of str to path
        Caption -> PNG file, in display order; each is embedded as a base64
        ``data:`` URI.
    path : str or os.PathLike
        The ``.html`` file; written atomically.
    title : str
        The page's title and heading.
    sentence : str, optional
        The spoken sentence for the header; default ``report["sentence"]``
        if present.
    date : str, optional
        The date for the header; default now (UTC, ISO 8601 to the minute).

    Returns
    -------
    pathlib.Path
        ``path``.

    Raises
    ------
    InputError
        ``report`` not a dict, a path not ending in ``.html``, or a figure
        that is not a ``.png``.
    FileFormatError
        A figure that cannot be read or is not a PNG file.

    Notes
    -----
    The page holds: a header (session, sentence, date, facevis version);
    the key numbers; the fit per scan (face-region samples, signed
    scan-to-mesh distance RMS, mean, p95 and max, flipped triangles,
    smallest angle, void nodes, marker RMS); the solve per marker (RMS,
    held-out RMS) and the registration per shape; the checks against the
    truth when present; the figures; and, folded away, every scalar of
    the report (the full numbers stay in ``report.json``).  No scripts, no
    links, no external files.
    """
    who = "write_report_html"
    if not isinstance(report, Mapping):
        raise InputError(f"{who}: report must be a dict (of report_numbers), got {type(report).__name__}")
    if not isinstance(figures, Mapping):
        raise InputError(f"{who}: figures must be a dict of caption -> PNG path, got {type(figures).__name__}")
    path = Path(path)
    if path.suffix.lower() not in (".html", ".htm"):
        raise InputError(f"{who}: {path}: expected an .html file name")
    figure_parts = [_figure_html(str(k), v) for k, v in figures.items()]     # read every figure before writing

    esc = html.escape
    session = report.get("session")
    sentence = sentence if sentence is not None else report.get("sentence")
    date = date or _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%d %H:%M UTC")
    version = report.get("facevis_version") or __version__
    meta = [("session", session), ("sentence", sentence), ("date", date), ("facevis", version)]
    meta_html = "".join(f"<span><b>{esc(k)}:</b> {esc(str(v))}</span>" for k, v in meta if v is not None)

    parts = ["<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n",
             "<meta name=\"viewport\" content=\"width=device-width, initial-scale=1\">\n",
             f"<title>{esc(title)}</title>\n<style>{_CSS}</style>\n</head>\n<body>\n",
             f"<header>\n<h1>{esc(title)}</h1>\n<p class=\"meta\">{meta_html}</p>\n</header>\n"]
    summary = _summary_rows(report)
    if summary:
        parts += ["<h2>Key numbers</h2>\n", _table(["quantity", "value"], summary)]
    fit_rows = _fit_rows(report.get("fit"))
    if fit_rows:
        parts += ["<h2>Fit per scan</h2>\n",
                  "<p>Signed distance from the scan's face region to its fitted mesh; markers: fitted marker "
                  "nodes against the scan's marked points.</p>\n",
                  _table(["scan", "samples", "RMS (mm)", "mean (mm)", "p95 |d| (mm)", "max |d| (mm)", "flipped",
                          "min angle 3-D (deg)", "void nodes", "marker RMS (mm)", "marker max (mm)"], fit_rows)]
    solve = report.get("solve")
    marker_rows = _marker_rows(solve)
    if marker_rows or isinstance(solve, Mapping):
        parts.append("<h2>Solve</h2>\n")
        if isinstance(solve, Mapping):
            settings = solve.get("settings") if isinstance(solve.get("settings"), Mapping) else {}
            rows = [["method", solve.get("method")], ["frames", solve.get("n_frames")],
                    ["frames solved", solve.get("frames_solved")],
                    ["condition number", solve.get("condition_number")]]
            rows += [r for r in _flatten(settings) if r[0] != "method"]
            parts.append(_table(["setting", "value"], [r for r in rows if r[1] is not None]))
        if marker_rows:
            parts += ["<h3>Per marker</h3>\n",
                      "<p>RMS over the frames of the distance between the measured and the blended marker; "
                      "held out: the same with the marker left out of the solve.</p>\n",
                      _table(["marker", "RMS (mm)", "held-out RMS (mm)", "held-out frames", "used in registration",
                              "robust weight", "offset (mm)", "flags"], marker_rows)]
        reg_rows = _registration_rows(solve)
        if reg_rows:
            parts += ["<h3>Registration per shape</h3>\n",
                      _table(["shape", "RMS used (mm)", "max used (mm)", "rotation (deg)", "markers used",
                              "converged"], reg_rows)]
        parts.append(_truth_html(_get(solve, "truth")))
    if figure_parts:
        parts += ["<h2>Figures</h2>\n", *figure_parts]
    others = {k: v for k, v in report.items() if k not in ("facevis_version", "session", "sentence", "fit", "solve")}
    for key, value in others.items():
        rows = _flatten(value, key) if isinstance(value, (Mapping, list)) else [[key, value]]
        parts += [f"<h2>{esc(key)}</h2>\n", _table(["quantity", "value"], rows)]
    everything = _flatten({k: report.get(k) for k in ("fit", "solve") if report.get(k) is not None})
    if everything:
        parts += ["<h2>All numbers</h2>\n<details>\n<summary>Every scalar of the fit and solve reports "
                  f"({len(everything)} entries)</summary>\n", _table(["key", "value"], everything), "</details>\n"]
    parts.append("</body>\n</html>\n")
    text = "".join(parts)
    with atomic_path(path) as tmp:
        tmp.write_text(text, encoding="utf-8")
    log.debug("wrote %s (%d figures, %d bytes)", path, len(figure_parts), len(text))
    return path
