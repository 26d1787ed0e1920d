"""Feature marks and the generic mesh's feature contours (docs: formats/feature_marks).

A scan's *marks* place the features of the generic mesh on that scan, in the
scan's (theta, height) plane: every generic feature contour as a polyline of
the same number of points, in the same order, and the marker positions.
:func:`match_marks` pairs them with the generic mesh's feature nodes, which is
what fitting needs: source points (generic), target points (scan), and the
line segments of the contours for line-pair morphing.

Marks may carry a *confidence* per point in [0, 1] (1, the default, is the
mark of a careful person; automatic marks come with less): fitting does not
use it (feature nodes land on their marks whatever it is), the fit report
lists the points below :data:`LOW_CONFIDENCE` and the viewer's mark editor
draws them hollow so that a person checks them.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from facevis.errors import FileFormatError, InputError
from facevis.files import read_regular_file, write_json

__all__ = ["LOW_CONFIDENCE", "FeatureCorrespondence", "GenericContours", "Marks", "match_marks",
           "read_generic_contours", "read_marks", "write_marks"]

MARKS_FORMAT = "facevis-feature-marks"
CONTOURS_FORMAT = "facevis-generic-contours"


#: Points of a confidence below this are *low-confidence*: listed by the fit report, drawn hollow by the editor.
LOW_CONFIDENCE = 0.5


def _confidence_value(value) -> float | None:
    """``value`` as a float when it is a finite number in [0, 1] (not a bool), else None."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        return None
    v = float(value)
    return v if math.isfinite(v) and 0.0 <= v <= 1.0 else None


@dataclass(frozen=True)
class Marks:
    """Feature marks of one scan: contour polylines and marker points in (theta rad, height mm).

    Attributes
    ----------
    contours : dict of str to ndarray (n, 2)
        Every contour's points, in the order of the generic contours.
    markers : dict of str to ndarray (2,)
        Every marker's point.
    scan : str
        The scan's name.
    source : str
        The file the marks were read from ("" when made in memory), for messages.
    contour_confidence : dict of str to ndarray (n,)
        The confidence in [0, 1] of every contour point (1: a careful person's
        mark).  Given for some contours or none; the others get ones.  Stored
        as read-only arrays for every contour.
    marker_confidence : dict of str to float
        The confidence of the markers; missing markers get 1.
    marked_by : str
        Who or what placed the marks: ``"hand"``, a model's name, or ""
        (not said).

    Raises
    ------
    InputError
        A confidence of a contour or marker the marks do not have, a count that
        is not the contour's, or a value that is not a finite number in [0, 1].
    """

    contours: dict[str, np.ndarray]
    markers: dict[str, np.ndarray]
    scan: str = ""
    source: str = ""
    contour_confidence: dict[str, np.ndarray] = field(default_factory=dict)
    marker_confidence: dict[str, float] = field(default_factory=dict)
    marked_by: str = ""

    def __post_init__(self):
        src = self.source or "marks"
        unknown = sorted(set(self.contour_confidence) - set(self.contours))
        if unknown:
            raise InputError(f"{src}: confidence of contours {unknown} that the marks do not have")
        unknown = sorted(set(self.marker_confidence) - set(self.markers))
        if unknown:
            raise InputError(f"{src}: confidence of markers {unknown} that the marks do not have")
        contour_conf = {}
        for name, pts in self.contours.items():
            n = len(pts)
            if name in self.contour_confidence:
                c = np.array(self.contour_confidence[name], dtype=np.float64, copy=True).reshape(-1)
                if c.size != n:
                    raise InputError(f"{src}: contour {name!r} has {n} points but {c.size} confidences")
                bad = np.nonzero(~(np.isfinite(c) & (c >= 0) & (c <= 1)))[0]
                if bad.size:
                    raise InputError(f"{src}: confidence of contour {name!r} point {int(bad[0])} is "
                                     f"{float(c[bad[0]])!r}, not in [0, 1]")
            else:
                c = np.ones(n)
            c.setflags(write=False)
            contour_conf[name] = c
        marker_conf = {}
        for name in self.markers:
            v = _confidence_value(self.marker_confidence.get(name, 1.0))
            if v is None:
                raise InputError(f"{src}: confidence of marker {name!r} is {self.marker_confidence[name]!r}, "
                                 f"not a number in [0, 1]")
            marker_conf[name] = v
        object.__setattr__(self, "contour_confidence", contour_conf)
        object.__setattr__(self, "marker_confidence", marker_conf)

    def confidence(self, *, contour=None, marker=None, index=0) -> float:
        """The confidence of one contour point (``contour``, ``index``) or of one marker."""
        if contour is not None:
            return float(self.contour_confidence[contour][index])
        return self.marker_confidence[marker]

    def low_confidence(self, threshold: float = LOW_CONFIDENCE) -> list[dict]:
        """The points of a confidence below ``threshold``, contours first, in file order.

        Each is ``{"contour": name, "index": k, "confidence": c, "at": [theta, height]}``
        or ``{"marker": name, "confidence": c, "at": [theta, height]}``.

        Examples
        --------
        >>> import numpy as np
        >>> m = Marks({"jaw": np.zeros((3, 2))}, {"ULC": np.ones(2)},
        ...           contour_confidence={"jaw": [1, 0.2, 1]}, marker_confidence={"ULC": 0.6})
        >>> [(p.get("contour") or p["marker"], p.get("index"), p["confidence"]) for p in m.low_confidence()]
        [('jaw', 1, 0.2)]
        """
        out = []
        for name, c in self.contour_confidence.items():
            for k in np.nonzero(c < threshold)[0]:
                out.append({"contour": name, "index": int(k), "confidence": float(c[k]),
                            "at": np.asarray(self.contours[name][k], float).tolist()})
        for name, c in self.marker_confidence.items():
            if c < threshold:
                out.append({"marker": name, "confidence": c, "at": np.asarray(self.markers[name], float).tolist()})
        return out

    @property
    def all_confident(self) -> bool:
        """Whether every point has confidence 1 (hand marks)."""
        return (all(bool(np.all(c == 1.0)) for c in self.contour_confidence.values())
                and all(c == 1.0 for c in self.marker_confidence.values()))

    def to_json(self) -> dict:
        """The marks as the JSON object of the file format.

        ``confidence`` is written only when some point's is below 1, and then
        only for the contours and markers that have such a point, with
        ``"version": 2``; hand marks are version 1, as before.  ``marked_by``
        only when set.
        """
        version = 1 if self.all_confident else 2
        d = {"format": MARKS_FORMAT, "version": version, "scan": self.scan,
             "coordinates": ["theta_rad", "height_mm"]}
        if self.marked_by:
            d["marked_by"] = self.marked_by
        d["contours"] = {k: np.asarray(v, float).tolist() for k, v in self.contours.items()}
        d["markers"] = {k: np.asarray(v, float).tolist() for k, v in self.markers.items()}
        if not self.all_confident:
            d["confidence"] = {
                "contours": {k: c.tolist() for k, c in self.contour_confidence.items() if np.any(c < 1.0)},
                "markers": {k: c for k, c in self.marker_confidence.items() if c < 1.0}}
        return d

    def moved(self, *, contour=None, marker=None, index=0, to=None) -> Marks:
        """A copy with one contour point (``contour``, ``index``) or one marker moved to ``to``.

        The moved point's confidence becomes 1: a person placed it.
        """
        contours = {k: v.copy() for k, v in self.contours.items()}
        markers = {k: v.copy() for k, v in self.markers.items()}
        contour_conf = {k: v.copy() for k, v in self.contour_confidence.items()}
        marker_conf = dict(self.marker_confidence)
        if contour is not None:
            contours[contour][index] = to
            contour_conf[contour][index] = 1.0
        if marker is not None:
            markers[marker] = np.asarray(to, dtype=np.float64)
            marker_conf[marker] = 1.0
        return Marks(contours=contours, markers=markers, scan=self.scan, source=self.source,
                     contour_confidence=contour_conf, marker_confidence=marker_conf, marked_by=self.marked_by)


@dataclass(frozen=True)
class GenericContours:
    """The generic mesh's feature bookkeeping: contour node lists and marker nodes."""

    contours: dict[str, tuple[tuple[int, ...], bool]]
    markers: dict[str, int]
    source: str = ""
    #: Markers of the generic layout that an adaptation to a session's markers made ordinary nodes
    #: (:mod:`facevis.fit.adapt`): marks that still place them are left out, not refused.
    dropped: tuple[str, ...] = ()


#: The largest marks or contours file read, in bytes (a real one is tens of kilobytes).
MAX_JSON_BYTES = 16 << 20


def _load_json(path, what):
    """The JSON of a regular file of at most :data:`MAX_JSON_BYTES` (:func:`facevis.files.read_regular_file`)."""
    path = Path(path)
    raw = read_regular_file(path, f"a {what} JSON file", missing=f"{what} file not found", limit=MAX_JSON_BYTES)
    try:
        return json.loads(raw.decode("utf-8"))
    except RecursionError:
        raise FileFormatError(path, f"not a {what} file: nested too deeply") from None
    except ValueError as exc:       # json.JSONDecodeError, UnicodeDecodeError, an integer of too many digits
        raise FileFormatError(path, f"not valid JSON ({exc})") from None


#: The versions of the contours format this facevis reads.
FORMAT_VERSIONS = (1,)
#: The versions of the marks format this facevis reads: 2 is a file with confidences (a version-1
#: reader would take its points for hand marks, so it must refuse it), 1 every other.
MARKS_VERSIONS = (1, 2)


def _check_version(path, d: dict, versions=FORMAT_VERSIONS) -> int:
    version = d.get("version", 1)
    if isinstance(version, bool) or version not in versions:
        raise FileFormatError(path, f"format version {version!r}; this facevis reads version "
                                    f"{', '.join(map(str, versions))}")
    return version


def _points(path, where, value, shape_tail):
    try:
        a = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise FileFormatError(path, f"{where}: not a list of numbers") from None
    if a.shape[-1:] != shape_tail or not np.all(np.isfinite(a)):
        raise FileFormatError(path, f"{where}: expected finite [theta_rad, height_mm] pairs, got shape {a.shape}")
    return a


def _read_confidence(path, d: dict, contours: dict, markers: dict) -> tuple[dict, dict]:
    """The ``confidence`` object of a marks file, checked against its contours and markers."""
    conf = d.get("confidence", {})
    if not isinstance(conf, dict) or not set(conf) <= {"contours", "markers"}:
        raise FileFormatError(path, "confidence must be {\"contours\": {name: [c, ...]}, \"markers\": {name: c}}")
    cc, mc = conf.get("contours", {}), conf.get("markers", {})
    if not isinstance(cc, dict) or not isinstance(mc, dict):
        raise FileFormatError(path, "confidence: contours and markers must be JSON objects")
    contour_conf = {}
    for name, values in cc.items():
        if name not in contours:
            raise FileFormatError(path, f"confidence of contour {name!r}, which the marks do not have")
        if not isinstance(values, list) or len(values) != len(contours[name]):
            n = len(values) if isinstance(values, list) else "not a list of"
            raise FileFormatError(path, f"confidence of contour {name!r}: {n} values for its "
                                        f"{len(contours[name])} points")
        checked = [_confidence_value(v) for v in values]
        for k, (v, c) in enumerate(zip(values, checked)):
            if c is None:
                raise FileFormatError(path, f"confidence of contour {name!r} point {k}: {v!r} is not a number "
                                            f"in [0, 1]")
        contour_conf[name] = np.asarray(checked, dtype=np.float64)
    marker_conf = {}
    for name, v in mc.items():
        if name not in markers:
            raise FileFormatError(path, f"confidence of marker {name!r}, which the marks do not have")
        c = _confidence_value(v)
        if c is None:
            raise FileFormatError(path, f"confidence of marker {name!r}: {v!r} is not a number in [0, 1]")
        marker_conf[name] = c
    return contour_conf, marker_conf


def read_marks(path: str | os.PathLike) -> Marks:
    """Read a feature-marks JSON file.

    Raises
    ------
    FileFormatError
        Not JSON, not the marks format, points that are not finite (theta,
        height) pairs, or a ``confidence`` that does not fit the points (a
        count that is not the contour's, a value not in [0, 1], a name the
        marks do not have).
    """
    d = _load_json(path, "marks")
    if not isinstance(d, dict) or d.get("format") != MARKS_FORMAT:
        raise FileFormatError(path, f"not a feature-marks file (expected \"format\": \"{MARKS_FORMAT}\")")
    version = _check_version(path, d, MARKS_VERSIONS)
    if "confidence" in d and version < 2:
        raise FileFormatError(path, "marks with a confidence must say \"version\": 2 (a version-1 reader would "
                                    "take every point for a hand mark)")
    if d.get("coordinates", ["theta_rad", "height_mm"]) != ["theta_rad", "height_mm"]:
        raise FileFormatError(path, "coordinates must be [\"theta_rad\", \"height_mm\"]")
    if not isinstance(d.get("contours", {}), dict) or not isinstance(d.get("markers", {}), dict):
        raise FileFormatError(path, "contours and markers must be JSON objects")
    contours = {}
    for name, pts in d.get("contours", {}).items():
        a = _points(path, f"contour {name!r}", pts, (2,))
        if a.ndim != 2 or len(a) < 1:
            raise FileFormatError(path, f"contour {name!r}: expected a list of points")
        contours[name] = a
    markers = {name: _points(path, f"marker {name!r}", p, (2,)) for name, p in d.get("markers", {}).items()}
    for name, p in markers.items():
        if p.shape != (2,):
            raise FileFormatError(path, f"marker {name!r}: expected one [theta_rad, height_mm] pair")
    contour_conf, marker_conf = _read_confidence(path, d, contours, markers)
    marked_by = d.get("marked_by", "")
    if not isinstance(marked_by, str):
        raise FileFormatError(path, f"marked_by must be a string, got {marked_by!r}")
    return Marks(contours=contours, markers=markers, scan=str(d.get("scan", "")), source=str(path),
                 contour_confidence=contour_conf, marker_confidence=marker_conf, marked_by=marked_by)


def write_marks(marks: Marks, path: str | os.PathLike) -> Path:
    """Write feature marks as JSON, atomically."""
    return write_json(path, marks.to_json())


def read_generic_contours(path: str | os.PathLike, *, n_nodes: int | None = None) -> GenericContours:
    """Read the generic mesh's contours JSON (node ids must be below ``n_nodes`` when given)."""
    d = _load_json(path, "generic contours")
    if not isinstance(d, dict) or d.get("format") != CONTOURS_FORMAT:
        raise FileFormatError(path, f"not a generic-contours file (expected \"format\": \"{CONTOURS_FORMAT}\")")
    _check_version(path, d)
    if n_nodes is not None and "n_nodes" in d and d["n_nodes"] != n_nodes:
        raise FileFormatError(path, f"made for a generic mesh of {d['n_nodes']!r} nodes, but the mesh has {n_nodes}")
    contours = {}

    def node_id(i):
        if isinstance(i, bool) or not isinstance(i, int):
            raise TypeError(f"node id {i!r} is not an integer")
        return i

    try:
        for name, c in d["contours"].items():
            nodes = tuple(node_id(i) for i in c["nodes"])
            closed = c.get("closed", False)
            if not isinstance(closed, bool):
                raise TypeError(f"contour {name!r}: closed must be true or false, got {closed!r}")
            contours[name] = (nodes, closed)
        markers = {name: node_id(i) for name, i in d.get("markers", {}).items()}
        dropped = d.get("dropped_markers", [])
        if not isinstance(dropped, list) or not all(isinstance(m, str) for m in dropped):
            raise TypeError(f"dropped_markers must be a list of names, got {dropped!r}")
    except (KeyError, TypeError, ValueError, AttributeError) as exc:
        raise FileFormatError(path, f"contours need {{name: {{nodes: [...], closed: bool}}}} ({exc})") from None
    for name, (nodes, _) in contours.items():
        if len(nodes) < 2:
            raise FileFormatError(path, f"contour {name!r} has {len(nodes)} node(s); a contour needs at least 2")
        if len(set(nodes)) != len(nodes):
            raise FileFormatError(path, f"contour {name!r} lists a node twice")
    contour_nodes = {i for nodes, _ in contours.values() for i in nodes}
    both = sorted(name for name, i in markers.items() if i in contour_nodes)
    if both:
        raise FileFormatError(path, f"marker nodes of {both} are also contour nodes")
    if len(set(markers.values())) != len(markers):
        raise FileFormatError(path, "two markers share one node")
    if n_nodes is not None:
        ids = [i for nodes, _ in contours.values() for i in nodes] + list(markers.values())
        bad = [i for i in ids if not 0 <= i < n_nodes]
        if bad:
            raise FileFormatError(path, f"node ids {bad[:5]} outside the generic mesh's {n_nodes} nodes")
    return GenericContours(contours=contours, markers=markers, source=str(path),
                           dropped=tuple(m for m in dropped if m not in markers))


@dataclass(frozen=True)
class FeatureCorrespondence:
    """Generic feature nodes paired with their marked positions on a scan.

    Attributes
    ----------
    nodes : ndarray (k,) int
        Generic node ids of the feature nodes (each once).
    target : ndarray (k, 2)
        Their marked (theta, height) on the scan.
    segments : ndarray (m, 2) int
        Contour segments as pairs of indices into ``nodes`` (consecutive
        contour points; closed contours close).
    points : ndarray (p,) int
        Indices into ``nodes`` of isolated feature points (markers).
    """

    nodes: np.ndarray
    target: np.ndarray
    segments: np.ndarray
    points: np.ndarray


def match_marks(generic: GenericContours, marks: Marks, *, tolerance: float = 1e-9) -> FeatureCorrespondence:
    """Pair the generic feature nodes with the marks of a scan.

    Every generic contour must be marked with the same number of points; a
    node shared by two contours (a mouth corner) must be marked at the same
    place in both.  Markers of the generic mesh that the marks do not place
    are left out (their nodes are then placed by the morph like any other);
    marks of markers or contours the generic mesh does not have are an error.

    Raises
    ------
    InputError
        Naming the marks file and the contour or marker that does not match.
    """
    src = marks.source or "marks"
    gen = f"the generic mesh's ({generic.source})" if generic.source else "the generic mesh's"
    missing = sorted(set(generic.contours) - set(marks.contours))
    extra = sorted(set(marks.contours) - set(generic.contours))
    if missing or extra:
        raise InputError(f"{src}: contours do not match {gen}: "
                         + (f"missing {missing}" if missing else "") + (" " if missing and extra else "")
                         + (f"unknown {extra}" if extra else ""))
    unknown_markers = sorted(set(marks.markers) - set(generic.markers) - set(generic.dropped))
    if unknown_markers:
        raise InputError(f"{src}: markers {unknown_markers} are not markers of {gen[4:]}")
    pos: dict[int, np.ndarray] = {}
    order: list[int] = []
    segments = []
    for name, (nodes, closed) in generic.contours.items():
        pts = marks.contours[name]
        if len(pts) != len(nodes):
            raise InputError(f"{src}: contour {name!r} has {len(pts)} points, {gen} has {len(nodes)}")
        for node, p in zip(nodes, pts):
            if node in pos:
                if np.abs(pos[node] - p).max() > tolerance:
                    raise InputError(f"{src}: contour {name!r} marks node {node} at {p.tolist()}, "
                                     f"but another contour marks it at {pos[node].tolist()} (the node is shared "
                                     f"in {generic.source or 'the generic contours'})")
            else:
                pos[node] = p
                order.append(node)
        pairs = list(zip(nodes[:-1], nodes[1:])) + ([(nodes[-1], nodes[0])] if closed and len(nodes) > 2 else [])
        segments.extend(pairs)
    point_nodes = []
    for name, node in generic.markers.items():
        if name in marks.markers:
            if node in pos:
                raise InputError(f"{generic.source or 'generic contours'}: marker {name!r} node {node} is also a "
                                 f"contour node")
            pos[node] = marks.markers[name]
            order.append(node)
            point_nodes.append(node)
    index = {n: k for k, n in enumerate(order)}
    return FeatureCorrespondence(
        nodes=np.asarray(order, dtype=np.int64),
        target=np.asarray([pos[n] for n in order], dtype=np.float64).reshape(-1, 2),
        segments=np.asarray([(index[a], index[b]) for a, b in segments], dtype=np.int64).reshape(-1, 2),
        points=np.asarray([index[n] for n in point_nodes], dtype=np.int64),
    )
