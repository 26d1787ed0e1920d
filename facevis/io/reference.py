"""Reference files of a session: the reference marker positions on its scans (docs: session.toml, ``[truth]``).

``[truth] scan_markers`` names a JSON file that says where the markers
really were on each basis scan, in the scan's own Cartesian frame (mm)::

    {"<shape>": {"markers": {"<marker>": {"xyz": [x, y, z], ...}, ...}, ...}, ...}

A shape may also say where the scanned head really was, ``"pose": {"R":
[[...], [...], [...]], "t": [x, y, z]}`` with ``p_scan = R p_head + t``, the
head frame being the one of the reference surface's ``lab_from_head``
(:func:`read_scan_poses`); the solve then measures its registration of each
scan against the true one and reports the floor of the data (the true
marker positions of each posture, truly registered).

Other keys (per shape or per marker) are allowed and ignored.  The fit stage
measures the marker nodes of each fitted mesh against them
(``true_markers`` of :func:`facevis.fit.quality.fit_report`).  The reference surface and
the evaluation of a solve against it are in :mod:`facevis.evaluation.reference`.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from facevis.errors import FileFormatError
from facevis.files import open_regular_file

__all__ = ["read_scan_marks", "read_scan_markers", "read_scan_poses"]


def read_scan_markers(path: str | os.PathLike, shapes) -> dict[str, dict[str, np.ndarray]]:
    """The reference marker positions on each scan: shape -> marker -> xyz (mm, the scan's frame).

    Parameters
    ----------
    path : path-like
        The JSON file of ``[truth] scan_markers``.
    shapes : iterable of str
        The shapes wanted; a shape the file does not list is left out.

    Returns
    -------
    dict
        Per listed shape, its markers' positions as ``(3,)`` float arrays.

    Raises
    ------
    FileFormatError
        When the file is missing or not a regular file, not JSON, or a listed
        shape lacks its markers' ``xyz``.

    Examples
    --------
    >>> from pathlib import Path
    >>> import facevis
    >>> from facevis.io.session import load_session
    >>> s = load_session(Path(facevis.__file__).resolve().parents[1] / "sample_data" / "digital_speaker")
    >>> read_scan_markers(s.truth_scan_markers, ["a"])["a"]["ULC"].shape
    (3,)
    """
    path = Path(path)
    with open_regular_file(path, "the reference markers of the scans (JSON)") as fh:
        try:
            d = json.loads(fh.read().decode("utf-8"))
            if not isinstance(d, dict):
                raise TypeError(f"a JSON object of shapes expected, got {type(d).__name__}")
            return {name: {k: np.asarray(v["xyz"], dtype=np.float64).reshape(3) for k, v in d[name]["markers"].items()}
                    for name in shapes if name in d}
        except (OSError, UnicodeDecodeError, json.JSONDecodeError, RecursionError, KeyError, TypeError, ValueError,
                AttributeError) as exc:
            raise FileFormatError(path, f"not the reference markers of the scans: expected per shape its markers' "
                                        f"xyz ({type(exc).__name__}: {exc})") from None


def _shapes_json(path: Path) -> dict:
    """The JSON object of a ``[truth] scan_markers`` file (shape -> entry), or a FileFormatError."""
    with open_regular_file(path, "the reference markers of the scans (JSON)") as fh:
        try:
            d = json.loads(fh.read().decode("utf-8"))
        except (OSError, UnicodeDecodeError, json.JSONDecodeError, RecursionError) as exc:
            raise FileFormatError(path, f"not valid JSON ({type(exc).__name__}: {exc})") from None
    if not isinstance(d, dict):
        raise FileFormatError(path, "not the reference markers of the scans: a JSON object of shapes expected")
    return d


def read_scan_poses(path: str | os.PathLike, shapes) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """The true pose of the head in each scan, where the file gives it: shape -> ``(R, t)``, ``p_scan = R p_head + t``.

    Shapes without a ``pose`` are left out (an empty dict when none has one).

    Raises
    ------
    FileFormatError
        When the file is unreadable, or a ``pose`` is not a rotation ``R`` (3 x 3) and ``t`` (3).

    Examples
    --------
    >>> from pathlib import Path
    >>> import facevis
    >>> from facevis.io.session import load_session
    >>> s = load_session(Path(facevis.__file__).resolve().parents[1] / "sample_data" / "digital_speaker")
    >>> R, t = read_scan_poses(s.truth_scan_markers, ["a"])["a"]
    >>> R.shape, t.shape
    ((3, 3), (3,))
    """
    path = Path(path)
    d = _shapes_json(path)
    out = {}
    for name in shapes:
        pose = d.get(name, {}).get("pose") if isinstance(d.get(name), dict) else None
        if pose is None:
            continue
        try:
            R = np.asarray(pose["R"], dtype=np.float64).reshape(3, 3)
            t = np.asarray(pose["t"], dtype=np.float64).reshape(3)
        except (KeyError, TypeError, ValueError):
            raise FileFormatError(path, f"{name}: pose must hold R (3 x 3) and t (3)") from None
        if not (np.isfinite(R).all() and np.isfinite(t).all() and np.allclose(R @ R.T, np.eye(3), atol=1e-6)
                and np.linalg.det(R) > 0):
            raise FileFormatError(path, f"{name}: pose R is not a rotation")
        out[name] = (R, t)
    return out


def read_scan_marks(path: str | os.PathLike, shapes) -> dict[str, dict]:
    """The true feature marks of each scan, where the file gives them: shape -> ``{"contours", "markers"}``.

    ``contours`` maps a contour to its (n, 2) (theta, height) points (the
    file's ``marks``, in the layout of the feature-marks format) and
    ``markers`` a marker to its (2,) point (the ``theta`` and ``height`` of
    its reference position).  Shapes without ``marks`` are left out.

    Raises
    ------
    FileFormatError
        When the file is unreadable or a shape's ``marks`` are not lists of
        (theta, height) pairs.

    Examples
    --------
    >>> from pathlib import Path
    >>> import facevis
    >>> from facevis.io.session import load_session
    >>> s = load_session(Path(facevis.__file__).resolve().parents[1] / "sample_data" / "digital_speaker")
    >>> m = read_scan_marks(s.truth_scan_markers, ["a"])["a"]
    >>> m["contours"]["jaw"].shape[1], m["markers"]["ULC"].shape
    (2, (2,))
    """
    path = Path(path)
    d = _shapes_json(path)
    out = {}
    for name in shapes:
        entry = d.get(name)
        if not isinstance(entry, dict) or "marks" not in entry:
            continue
        try:
            contours = {k: np.asarray(v, dtype=np.float64).reshape(-1, 2) for k, v in entry["marks"].items()}
            markers = {k: np.array([float(v["theta"]), float(v["height"])])
                       for k, v in entry.get("markers", {}).items() if "theta" in v and "height" in v}
        except (AttributeError, KeyError, TypeError, ValueError):
            raise FileFormatError(path, f"{name}: marks must be (theta, height) points per contour") from None
        out[name] = {"contours": contours, "markers": markers}
    return out
