"""The via-point file (JSON, ``docs/via_points.rst``): :func:`write_via_points` and its one validating reader.

:func:`read_via_points` checks every field (naming it in the error) so that
what it returns reconstructs without error at any rate of
:data:`~facevis.kinematics.viapoints.compression.MIN_RATE_HZ` ..
:data:`~facevis.kinematics.viapoints.compression.MAX_RATE_HZ` within
:data:`~facevis.kinematics.viapoints.compression.MAX_SAMPLES`.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import numpy as np

from facevis.errors import FileFormatError
from facevis.files import open_regular_file, require_regular_file, write_json
from facevis.kinematics.viapoints.compression import MAX_FRAMES, MODES, ViaPoints, ViaTrack
from facevis.kinematics.viapoints.extraction import CRITERIA
from facevis.kinematics.viapoints.model import ENDS

__all__ = ["FILE_RATE_RANGE_HZ", "FORMAT", "MAX_VIA_FILE_BYTES", "MODEL", "VERSION", "read_via_points",
           "write_via_points"]

#: The ``"format"`` of a via-point file, and its version.
FORMAT = "facevis-via-points"
VERSION = 1
#: The model a via-point file names (``"model"``).
MODEL = "minimum-jerk quintic spline"
#: The frame rates (Hz) of the recording a via-point file may name (those of the marker readers).
FILE_RATE_RANGE_HZ = (0.01, 100_000.0)
#: The largest via-point file read (bytes).
MAX_VIA_FILE_BYTES = 256 << 20
#: The largest start time (seconds, either sign) of a via-point file.
MAX_TIME_S = 1.0e9
#: The largest coordinate (mm; also a principal-component score or a component entry) of a via-point file.
MAX_COORDINATE_MM = 1.0e9
#: The least spacing of two via-point times, in frames of the recording.
MIN_SPACING_FRAMES = 1.0e-6


def _json_positions(a: np.ndarray):
    return [[None if not np.all(np.isfinite(p)) else [float(v) for v in p] for p in row] for row in a]


def _track_json(via: ViaPoints, tr: ViaTrack) -> dict:
    out = {"markers": list(tr.markers), "times_s": [float(v) for v in tr.times]}
    if via.components is None:
        out["positions_mm"] = _json_positions(tr.positions)
    else:
        out["scores"] = [[float(v) for v in row] for row in tr.scores(via.components.shape[0])]
    return out


def write_via_points(via: ViaPoints, path: str | os.PathLike) -> Path:
    """Write via points as JSON (atomically); see ``docs/via_points.rst`` for the format."""
    doc = {
        "format": FORMAT, "version": VERSION, "model": MODEL,
        "ends": via.ends, "mode": via.mode, "criterion": via.criterion, "tolerance_mm": via.tolerance_mm,
        "refine": via.refine, "units": "mm", "rate_hz": via.rate_hz, "start_time_s": via.start_time_s,
        "n_frames": via.n_frames, "markers": list(via.names),
        "tracks": [_track_json(via, tr) for tr in via.tracks],
        "gaps": {k: [[int(a), int(b)] for a, b in v] for k, v in via.gaps.items()},
        "stats": via.stats,
    }
    if via.components is not None:
        doc["principal_components"] = {
            "n": int(via.components.shape[0]),
            "mean_mm": _json_positions([via.mean])[0],                # null: a marker never seen
            "components": [[[float(c) for c in p] for p in comp] for comp in via.components]}
    path = Path(path)
    return write_json(path, doc)


class _Fields:
    """Typed access to the fields of a via-point document; every failure a FileFormatError naming the field."""

    def __init__(self, path: Path):
        self.path = path

    def fail(self, where: str, problem: str):
        raise FileFormatError(self.path, f"{where}: {problem}" if where else problem)

    def get(self, d: dict, key: str, where: str = ""):
        if key not in d:
            self.fail(where + key if not where else f"{where}.{key}", "missing")
        return d[key]

    def number(self, v, where: str, *, positive: bool = False, limit: float | None = None) -> float:
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            self.fail(where, f"expected a number, got {_describe(v)}")
        try:
            x = float(v)
        except OverflowError:
            self.fail(where, f"{_short(v)} is out of range")
        if not math.isfinite(x):
            self.fail(where, f"expected a finite number, got {x!r}")
        if positive and not x > 0:
            self.fail(where, f"expected a positive number, got {x:g}")
        if limit is not None and abs(x) > limit:
            self.fail(where, f"{x:g} is beyond the {limit:g} accepted")
        return x

    def integer(self, v, where: str, lo: int, hi: int) -> int:
        if isinstance(v, bool) or not isinstance(v, int):
            self.fail(where, f"expected a whole number, got {_describe(v)}")
        if not lo <= v <= hi:
            self.fail(where, f"{_short(v)} is outside {lo}..{hi}")
        return v

    def string(self, v, where: str, choices=None) -> str:
        if not isinstance(v, str):
            self.fail(where, f"expected a string, got {_describe(v)}")
        if choices is not None and v not in choices:
            self.fail(where, f"unknown {_short(v)}; expected {' or '.join(repr(c) for c in choices)}")
        return v

    def listing(self, v, where: str, length: int | None = None) -> list:
        if not isinstance(v, list):
            self.fail(where, f"expected a list, got {_describe(v)}")
        if length is not None and len(v) != length:
            self.fail(where, f"expected a list of {length}, got {len(v)} item(s)")
        return v

    def mapping(self, v, where: str) -> dict:
        if not isinstance(v, dict):
            self.fail(where, f"expected an object, got {_describe(v)}")
        return v

    def vectors(self, rows, where: str, n: int, width: int, *, nullable: bool) -> np.ndarray:
        """``n`` vectors of ``width`` finite numbers within MAX_COORDINATE_MM (``null``: NaN, if ``nullable``)."""
        self.listing(rows, where, n)
        out = np.full((n, width), np.nan)
        for i, row in enumerate(rows):
            if row is None and nullable:
                continue
            self.listing(row, f"{where}[{i}]", width)
            for c, v in enumerate(row):
                out[i, c] = self.number(v, f"{where}[{i}][{c}]", limit=MAX_COORDINATE_MM)
        return out


def _describe(v) -> str:
    return {type(None): "null", bool: "a boolean", str: "a string", list: "a list", dict: "an object"}.get(
        type(v), type(v).__name__) + ("" if isinstance(v, (list, dict)) or v is None else f" {_short(v)}")


def _short(v) -> str:
    text = repr(v)
    return text if len(text) <= 40 else text[:37] + "..."


def _read_json(path: Path, what: str, limit: int):
    """The JSON of a regular file of at most ``limit`` bytes, or a FileFormatError naming it (never blocks)."""
    st = require_regular_file(path, f"a {what}")
    if st.st_size > limit:
        raise FileFormatError(path, f"a {what} of {st.st_size} bytes is larger than the {limit} bytes accepted")
    try:
        with open_regular_file(path, f"a {what}") as fh:
            raw = fh.read(limit + 1)
        if len(raw) > limit:
            raise FileFormatError(path, f"a {what} of more than {limit} bytes is larger than the {limit} bytes "
                                        f"accepted")
        return json.loads(raw.decode("utf-8-sig"))
    except OSError as exc:
        raise FileFormatError(path, f"cannot be read ({exc.strerror or exc})") from None
    except UnicodeDecodeError as exc:
        raise FileFormatError(path, f"not a {what} (not UTF-8 text: byte {exc.start})") from None
    except RecursionError:
        raise FileFormatError(path, f"not a {what} (JSON nested too deeply)") from None
    except ValueError as exc:  # json.JSONDecodeError, or an integer of more than 4300 digits
        raise FileFormatError(path, f"not a {what} (not valid JSON: {str(exc)[:100]})") from None


def read_via_points(path: str | os.PathLike) -> ViaPoints:
    """Read and fully validate a via-point JSON file written by :func:`write_via_points`.

    This is the one validating reader of the format (``docs/via_points.rst``
    lists every check): what it returns reconstructs without error at any
    rate of :data:`MIN_RATE_HZ` .. :data:`MAX_RATE_HZ` within :data:`MAX_SAMPLES`.

    Raises
    ------
    FileFormatError
        Naming the file and the field: missing, not a regular file, larger
        than :data:`MAX_VIA_FILE_BYTES`, not UTF-8 JSON, another format or
        version, an unknown model, end condition, mode or criterion, a
        missing key, a value of the wrong type or shape, a non-finite
        number (NaN), via-point times that are not strictly increasing or lie
        outside the recording, markers unknown, repeated or in no track,
        gaps outside the recording.
    """
    path = Path(path)
    doc = _read_json(path, "via-point file", MAX_VIA_FILE_BYTES)
    f = _Fields(path)
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise FileFormatError(path, f"not a via-point file (no \"format\": \"{FORMAT}\")")
    version = doc.get("version")
    if isinstance(version, bool) or version != VERSION:
        raise FileFormatError(path, f"via-point format version {_short(version)}; this facevis reads {VERSION}")
    f.string(f.get(doc, "model"), "model", (MODEL,))
    if "units" in doc:
        f.string(doc["units"], "units", ("mm",))
    ends = f.string(f.get(doc, "ends"), "ends", ENDS)
    mode = f.string(f.get(doc, "mode"), "mode", MODES)
    criterion = f.string(f.get(doc, "criterion"), "criterion", CRITERIA)
    tolerance = f.number(f.get(doc, "tolerance_mm"), "tolerance_mm", positive=True)
    refine = doc.get("refine", False)
    if not isinstance(refine, bool):
        f.fail("refine", f"expected true or false, got {_describe(refine)}")
    rate = f.number(f.get(doc, "rate_hz"), "rate_hz", positive=True, limit=FILE_RATE_RANGE_HZ[1])
    if rate < FILE_RATE_RANGE_HZ[0]:
        f.fail("rate_hz", f"{rate:g} Hz is below the {FILE_RATE_RANGE_HZ[0]:g} Hz of any marker recording")
    start = f.number(f.get(doc, "start_time_s"), "start_time_s", limit=MAX_TIME_S)
    n_frames = f.integer(f.get(doc, "n_frames"), "n_frames", 1, MAX_FRAMES)
    names = f.listing(f.get(doc, "markers"), "markers")
    if not names:
        f.fail("markers", "no markers")
    for i, name in enumerate(names):
        if not f.string(name, f"markers[{i}]"):
            f.fail(f"markers[{i}]", "an empty name")
    if len(set(names)) != len(names):
        f.fail("markers", f"repeated name(s) {sorted({n for n in names if names.count(n) > 1})[:5]}")
    names = tuple(names)
    m = len(names)

    mean = comps = None
    pcs = doc.get("principal_components")
    if pcs is not None:
        f.mapping(pcs, "principal_components")
        if mode != "joint":
            f.fail("principal_components", f"go with mode 'joint', not {mode!r}")
        k = f.integer(f.get(pcs, "n", "principal_components"), "principal_components.n", 1, 3 * m)
        mean = f.vectors(f.get(pcs, "mean_mm", "principal_components"), "principal_components.mean_mm", m, 3,
                         nullable=True)
        raw = f.listing(f.get(pcs, "components", "principal_components"), "principal_components.components", k)
        comps = np.stack([f.vectors(c, f"principal_components.components[{i}]", m, 3, nullable=False)
                          for i, c in enumerate(raw)])

    end = start + (n_frames - 1) / rate
    slack = 0.5 / rate
    tracks = []
    owner: dict[str, int] = {}
    for i, tr in enumerate(f.listing(f.get(doc, "tracks"), "tracks")):
        where = f"tracks[{i}]"
        f.mapping(tr, where)
        ms = f.listing(f.get(tr, "markers", where), f"{where}.markers")
        if not ms:
            f.fail(f"{where}.markers", "no markers")
        for j, name in enumerate(ms):
            f.string(name, f"{where}.markers[{j}]")
            if name not in names:
                f.fail(f"{where}.markers[{j}]", f"{_short(name)} is not among 'markers'")
            if name in owner:
                f.fail(f"{where}.markers[{j}]", f"{name!r} is already in tracks[{owner[name]}] (every marker "
                                                f"belongs to exactly one track)")
            owner[name] = i
        raw_times = f.listing(f.get(tr, "times_s", where), f"{where}.times_s")
        times = np.array([f.number(v, f"{where}.times_s[{j}]") for j, v in enumerate(raw_times)], dtype=np.float64)
        steps = np.diff(times)
        if np.any(steps <= 0):
            j = int(np.argmax(steps <= 0)) + 1
            what = "repeats" if steps[j - 1] == 0 else "is before"
            f.fail(f"{where}.times_s[{j}]", f"{times[j]:g} s {what} the time before it ({times[j - 1]:g} s): via-"
                                            f"point times must increase strictly")
        if np.any(steps < MIN_SPACING_FRAMES / rate):
            j = int(np.argmax(steps < MIN_SPACING_FRAMES / rate)) + 1
            f.fail(f"{where}.times_s[{j}]", f"{times[j]!r} s is within {MIN_SPACING_FRAMES:g} of a frame of the time "
                                            f"before it ({times[j - 1]!r} s)")
        if times.size and (times[0] < start - slack or times[-1] > end + slack):
            f.fail(f"{where}.times_s", f"via points at {times[0]:g} .. {times[-1]:g} s, outside the recording "
                                       f"({start:g} .. {end:g} s)")
        if comps is None:
            if "positions_mm" not in tr:
                f.fail(f"{where}.positions_mm", "missing")
            rows = f.listing(tr["positions_mm"], f"{where}.positions_mm", times.size)
            pos = np.stack([f.vectors(row, f"{where}.positions_mm[{j}]", len(ms), 3, nullable=True)
                            for j, row in enumerate(rows)]) if rows else np.empty((0, len(ms), 3))
        else:
            if len(ms) != m:
                f.fail(f"{where}.markers", "with principal components the one track holds every marker")
            scores = f.vectors(f.get(tr, "scores", where), f"{where}.scores", times.size, comps.shape[0],
                               nullable=False)
            tracks.append(ViaTrack.from_scores(ms, times, scores.reshape(times.size, comps.shape[0])))
            continue
        tracks.append(ViaTrack(tuple(ms), times, pos))
    if not tracks:
        f.fail("tracks", "no tracks")
    lost = [n for n in names if n not in owner]
    if lost:
        f.fail("tracks", f"marker(s) {', '.join(lost[:10])} belong to no track (every marker belongs to exactly "
                         f"one)")
    if mode == "joint" and len(tracks) != 1:
        f.fail("tracks", f"mode 'joint' has one track, got {len(tracks)}")
    if mode == "per-marker" and any(len(tr.markers) != 1 for tr in tracks):
        f.fail("tracks", "mode 'per-marker' has one marker per track")

    gaps: dict[str, list[tuple[int, int]]] = {}
    for name, runs in f.mapping(doc.get("gaps", {}), "gaps").items():
        if name not in names:
            f.fail(f"gaps.{name}", "a marker that is not among 'markers'")
        out = []
        for j, run in enumerate(f.listing(runs, f"gaps.{name}")):
            f.listing(run, f"gaps.{name}[{j}]", 2)
            a = f.integer(run[0], f"gaps.{name}[{j}][0]", 0, n_frames - 1)
            b = f.integer(run[1], f"gaps.{name}[{j}][1]", 1, n_frames - a)
            out.append((a, b))
        gaps[name] = out
    stats = f.mapping(doc.get("stats", {}), "stats")
    for key in ("ratio", "rms_mm", "max_mm"):                         # what figures and reports print
        if stats.get(key) is not None:
            f.number(stats[key], f"stats.{key}")
    return ViaPoints(names, tracks, rate, start, n_frames, ends=ends, mode=mode, criterion=criterion,
                     tolerance_mm=tolerance, refine=refine, gaps=gaps, stats=dict(stats), mean=mean,
                     components=comps)
