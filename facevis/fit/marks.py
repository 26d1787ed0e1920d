"""Feature marks and the generic mesh's feature contours (docs: formats/feature_marks).

A scan's *marks* place the features of the generic mesh on that scan, in the
scan's (theta, height) plane: every generic feature contour as a polyline of
the same number of points, in the same order, and the marker positions.
:func:`match_marks` pairs them with the generic mesh's feature nodes, which is
what fitting needs: source points (generic), target points (scan), and the
line segments of the contours for line-pair morphing.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from facevis.errors import FileFormatError, InputError
from facevis.files import read_regular_file, write_json

__all__ = ["FeatureCorrespondence", "GenericContours", "Marks", "match_marks", "read_generic_contours",
           "read_marks", "write_marks"]

MARKS_FORMAT = "facevis-feature-marks"
CONTOURS_FORMAT = "facevis-generic-contours"


@dataclass(frozen=True)
class Marks:
    """Feature marks of one scan: contour polylines and marker points in (theta rad, height mm)."""

    contours: dict[str, np.ndarray]
    markers: dict[str, np.ndarray]
    scan: str = ""
    source: str = ""

    def to_json(self) -> dict:
        """The marks as the JSON object of the file format."""
        return {"format": MARKS_FORMAT, "version": 1, "scan": self.scan, "coordinates": ["theta_rad", "height_mm"],
                "contours": {k: np.asarray(v, float).tolist() for k, v in self.contours.items()},
                "markers": {k: np.asarray(v, float).tolist() for k, v in self.markers.items()}}

    def moved(self, *, contour=None, marker=None, index=0, to=None) -> Marks:
        """A copy with one contour point (``contour``, ``index``) or one marker moved to ``to``."""
        contours = {k: v.copy() for k, v in self.contours.items()}
        markers = {k: v.copy() for k, v in self.markers.items()}
        if contour is not None:
            contours[contour][index] = to
        if marker is not None:
            markers[marker] = np.asarray(to, dtype=np.float64)
        return Marks(contours=contours, markers=markers, scan=self.scan, source=self.source)


@dataclass(frozen=True)
class GenericContours:
    """The generic mesh's feature bookkeeping: contour node lists and marker nodes."""

    contours: dict[str, tuple[tuple[int, ...], bool]]
    markers: dict[str, int]
    source: str = ""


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


#: The versions of the marks and contours formats this facevis reads.
FORMAT_VERSIONS = (1,)


def _check_version(path, d: dict) -> None:
    version = d.get("version", 1)
    if isinstance(version, bool) or version not in FORMAT_VERSIONS:
        raise FileFormatError(path, f"format version {version!r}; this facevis reads version "
                                    f"{', '.join(map(str, FORMAT_VERSIONS))}")


def _points(path, where, value, shape_tail):
    try:
        a = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise FileFormatError(path, f"{where}: not a list of numbers") from None
    if a.shape[-1:] != shape_tail or not np.all(np.isfinite(a)):
        raise FileFormatError(path, f"{where}: expected finite [theta_rad, height_mm] pairs, got shape {a.shape}")
    return a


def read_marks(path: str | os.PathLike) -> Marks:
    """Read a feature-marks JSON file.

    Raises
    ------
    FileFormatError
        Not JSON, not the marks format, or points that are not finite (theta, height) pairs.
    """
    d = _load_json(path, "marks")
    if not isinstance(d, dict) or d.get("format") != MARKS_FORMAT:
        raise FileFormatError(path, f"not a feature-marks file (expected \"format\": \"{MARKS_FORMAT}\")")
    _check_version(path, d)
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
    return Marks(contours=contours, markers=markers, scan=str(d.get("scan", "")), source=str(path))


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
    return GenericContours(contours=contours, markers=markers, source=str(path))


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
    unknown_markers = sorted(set(marks.markers) - set(generic.markers))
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
