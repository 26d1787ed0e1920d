"""Registration: each fitted basis mesh moved into the head frame of the markers.

The basis meshes come out of fitting in the Cartesian frame of their own scan
(:mod:`facevis.conventions`); the markers, after head-motion removal
(:mod:`facevis.kinematics.headmotion`), live in the head frame of the recording.  As in
Kuratate et al. (1998, section 5), the mesh nodes at marker positions are the
*reference points* of a scan, and one 6-DOF rigid transform per scan brings
them as close as possible to the *mean marker positions* of the recording:

    ``p_head = R p_scan + t``.

Criteria (``method``):

``"lstsq"`` (default)
    The closed-form least-squares fit (Kabsch): minimizes
    ``sum_i |R b_i + t - m_i|^2`` over the used markers ``i``.
``"irls"``
    The paper's criterion, the sum of distances ``sum_i |R b_i + t - m_i|``,
    by iteratively reweighted least squares (:func:`facevis.kinematics.rigid.robust_rigid`):
    a few markers with large disagreement pull less than in least squares.
``"trimmed"``
    Least squares refitted without the markers whose residual exceeds
    ``k`` times the median residual (or without the worst ``trim`` fraction),
    until the kept set is stable.

The *exclusion list* (``session.toml``, ``[markers] registration_exclude``;
the paper left out the chin tip; the digital speaker leaves out every marker
of the lips, mouth corners, lower cheeks and jaw) names markers that move so much between postures that
they would mislead the fit: they are never used to fit, but their residuals
are still computed and reported.  Markers missing on a mesh or in the mean
(NaN) are not used either.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from facevis.errors import InputError
from facevis.fit.generic import marker_nodes
from facevis.io.markers import MarkerData
from facevis.kinematics.rigid import ROBUST_METHODS, apply_rigid, robust_rigid, rotation_angle

__all__ = [
    "REGISTRATION_METHODS",
    "Registration",
    "basis_marker_positions",
    "face_axes",
    "mean_marker_positions",
    "register_basis",
    "registration_report",
]

#: The registration criteria.
REGISTRATION_METHODS = ROBUST_METHODS


@dataclass(frozen=True, eq=False, repr=False)
class Registration:
    """The rigid registration of one basis shape (arrays are read-only).

    Attributes
    ----------
    shape : str
        The basis shape's name.
    R : numpy.ndarray, shape (3, 3)
        Rotation, head frame from scan frame: ``p_head = R p_scan + t``.
    t : numpy.ndarray, shape (3,)
        Translation (mm).
    names : tuple of str
        The markers, in the order of the arrays below.
    residuals : numpy.ndarray, shape (m,)
        Distance (mm) of every registered marker node from its mean marker
        position, ``|R b_i + t - m_i|``, for all markers, used or not (NaN
        where the node or the mean is missing).
    used : numpy.ndarray of bool, shape (m,)
        The markers the final fit used: not excluded, present on the mesh
        and in the mean, and (``"trimmed"``) kept by the trimming.
    inliers : numpy.ndarray of bool, shape (m,)
        Used markers whose residual is within ``k`` median residuals (see
        :func:`facevis.kinematics.rigid.robust_rigid`); the same as ``used`` for
        ``"trimmed"``.
    weights : numpy.ndarray, shape (m,)
        Relative weights of the final least-squares step (0 where not used;
        for ``"irls"`` the inverse residuals).
    excluded : tuple of str
        The markers left out by the exclusion list.
    method : str
        ``"lstsq"``, ``"irls"`` or ``"trimmed"``.
    iterations : int
        Least-squares solves made.
    converged : bool
        Whether the iteration met its stopping rule.
    rms : float
        RMS residual (mm) of the used markers.
    """

    shape: str
    R: np.ndarray
    t: np.ndarray
    names: tuple[str, ...]
    residuals: np.ndarray
    used: np.ndarray
    inliers: np.ndarray
    weights: np.ndarray
    excluded: tuple[str, ...]
    method: str
    iterations: int
    converged: bool
    rms: float

    def __post_init__(self):
        for name in ("R", "t", "residuals", "used", "inliers", "weights"):
            arr = np.array(getattr(self, name), copy=True)
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)

    def __repr__(self) -> str:
        return (f"Registration(shape={self.shape!r}, method={self.method!r}, rms={self.rms:.4g} mm, "
                f"used={int(self.used.sum())}/{len(self.names)}, excluded={list(self.excluded)})")

    def apply(self, points) -> np.ndarray:
        """Scan-frame points moved into the head frame, ``R p + t``.

        Parameters
        ----------
        points : array_like, shape (3,) or (k, 3)

        Returns
        -------
        numpy.ndarray
            A new array of the same shape.
        """
        return apply_rigid(self.R, self.t, points)

    def report(self) -> dict:
        """A JSON-ready summary of this registration.

        Returns
        -------
        dict
            ``method``, ``R`` (3 x 3 list), ``t_mm``, ``rotation_deg`` (angle
            of ``R``), ``rms_mm`` (used markers), ``max_used_mm``,
            ``iterations``, ``converged``, ``used``, ``excluded`` and
            ``outliers`` (used markers beyond the inlier threshold; names),
            ``residuals_mm`` (every marker name to its residual, None where
            missing), ``weights`` (name to final relative weight).
        """
        r_used = self.residuals[self.used]
        return {
            "method": self.method,
            "R": [[float(v) for v in row] for row in self.R],
            "t_mm": [float(v) for v in self.t],
            "rotation_deg": math.degrees(rotation_angle(self.R)),
            "rms_mm": float(self.rms),
            "max_used_mm": float(r_used.max()) if r_used.size else None,
            "iterations": int(self.iterations),
            "converged": bool(self.converged),
            "used": [n for n, u in zip(self.names, self.used) if u],
            "excluded": list(self.excluded),
            "outliers": [n for n, u, i in zip(self.names, self.used, self.inliers) if u and not i],
            "residuals_mm": {n: (float(r) if math.isfinite(r) else None) for n, r in zip(self.names, self.residuals)},
            "weights": {n: float(w) for n, w in zip(self.names, self.weights)},
        }


# ---------------------------------------------------------------------------------------------
# inputs


def mean_marker_positions(markers) -> np.ndarray:
    """The mean position of every marker over the frames that saw it.

    Parameters
    ----------
    markers : MarkerData or array_like, shape (n_frames, m, 3)
        Trajectories, NaN where missing (for registration: the face markers
        in the head frame, ``HeadMotion.markers``).

    Returns
    -------
    numpy.ndarray, shape (m, 3)
        NaN-aware mean over frames; NaN for a marker missing in every frame.

    Examples
    --------
    >>> import numpy as np
    >>> pos = np.array([[[0.0, 0, 0]], [[2.0, 2, 2]], [[np.nan] * 3]])
    >>> mean_marker_positions(pos)
    array([[1., 1., 1.]])
    """
    pos = markers.positions if isinstance(markers, MarkerData) else np.asarray(markers, dtype=np.float64)
    if pos.ndim != 3 or pos.shape[2] != 3:
        raise InputError(f"mean_marker_positions: expected (n_frames, n_markers, 3) positions, got {pos.shape}")
    seen = np.isfinite(pos).all(axis=2)
    count = seen.sum(axis=0)
    total = np.where(seen[..., None], pos, 0.0).sum(axis=0)
    out = np.full((pos.shape[1], 3), np.nan)
    out[count > 0] = total[count > 0] / count[count > 0, None]
    return out


def basis_marker_positions(mesh, names: Sequence[str]) -> np.ndarray:
    """The marker-node positions of a fitted basis mesh, in the order of ``names``.

    Parameters
    ----------
    mesh : pyvista.PolyData
        A fitted mesh (docs: conventions): point data ``marker`` (index into
        the field data ``marker_names``, -1 for none).
    names : sequence of str
        The markers wanted (e.g. the session's face markers).

    Returns
    -------
    numpy.ndarray, shape (len(names), 3)
        The node position of each named marker in the mesh's (scan) frame
        (:func:`facevis.fit.generic.marker_nodes`); NaN for a name without a
        node on the mesh.

    Raises
    ------
    InputError
        When the mesh lacks ``marker`` or ``marker_names``, has an index out
        of range, or two nodes for one marker.
    """
    import pyvista as pv

    nodes = marker_nodes(mesh, names, missing="skip", who="basis mesh")
    pts = np.asarray(pv.wrap(mesh).points, dtype=np.float64)
    out = np.full((len(nodes), 3), np.nan)
    out[nodes >= 0] = pts[nodes[nodes >= 0]]
    return out


def _check_names(names, m: int) -> tuple[str, ...]:
    if isinstance(names, str):
        raise InputError("register_basis: names must be a list of marker names, not one str")
    names = tuple(names)
    if len(names) != m:
        raise InputError(f"register_basis: {len(names)} names for {m} mean marker positions")
    if any(not isinstance(n, str) for n in names):
        raise InputError("register_basis: marker names must be str")
    dupes = sorted({n for n in names if names.count(n) > 1})
    if dupes:
        raise InputError(f"register_basis: marker names repeated: {', '.join(dupes)}")
    return names


def _array(a, what: str, m: int) -> np.ndarray:
    try:
        arr = np.asarray(a, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{what}: expected a numeric (m, 3) array, {exc}") from None
    if arr.shape != (m, 3):
        raise InputError(f"{what}: expected shape ({m}, 3), one row per marker name, got {arr.shape}")
    if np.isinf(arr).any():
        raise InputError(f"{what}: coordinates must be finite or NaN (missing)")
    return arr


# ---------------------------------------------------------------------------------------------
# registration


def register_basis(basis_markers: Mapping[str, np.ndarray], mean_markers, *, names: Sequence[str],
                   exclude: Sequence[str] = (), method: str = "lstsq", k: float = 3.0,
                   trim: float | None = None, max_iter: int = 100) -> dict[str, Registration]:
    """Rigid transforms, one per basis shape, from its scan frame to the head frame.

    Parameters
    ----------
    basis_markers : mapping of str to array_like, shape (m, 3)
        Per basis shape, the positions of the marker nodes of its fitted mesh
        in its scan frame (:func:`basis_marker_positions`), one row per name
        in ``names``; NaN where the mesh has no node for a marker.
    mean_markers : array_like, shape (m, 3)
        Mean face-marker positions in the head frame
        (:func:`mean_marker_positions` of ``HeadMotion.markers``).
    names : sequence of str
        The marker names of the rows.
    exclude : sequence of str, optional
        Markers never used to fit (``session.toml`` ``[markers]
        registration_exclude``); their residuals are still reported.
    method : {"lstsq", "irls", "trimmed"}, optional
        The criterion (module docstring); default ``"lstsq"``.
    k : float, optional
        Outlier threshold in median residuals, for ``"trimmed"`` (the
        trimming rule) and for the ``inliers`` mask of every method
        (default 3).
    trim : float, optional
        ``"trimmed"`` only: drop this fraction of the used markers instead
        of applying the ``k`` rule.
    max_iter : int, optional
        Most least-squares solves for ``"irls"`` and ``"trimmed"``.

    Returns
    -------
    dict of str to Registration
        In the order of ``basis_markers``.

    Raises
    ------
    InputError
        No basis shapes, mismatched shapes or names, unknown or repeated
        names in ``exclude``, an unknown method, or fewer than 3 usable
        non-collinear markers for a shape.

    Examples
    --------
    >>> import numpy as np
    >>> rng = np.random.default_rng(1)
    >>> mean = rng.normal(size=(6, 3)) * 30
    >>> names = ["m0", "m1", "m2", "m3", "m4", "chin"]
    >>> regs = register_basis({"neutral": mean - [0.0, 0.0, 5.0]}, mean, names=names, exclude=["chin"])
    >>> regs["neutral"].t.round(9) + 0.0, regs["neutral"].excluded
    (array([0., 0., 5.]), ('chin',))
    """
    if method not in REGISTRATION_METHODS:
        raise InputError(f"register_basis: unknown method {method!r}; expected one of "
                         f"{', '.join(REGISTRATION_METHODS)}")
    if not isinstance(basis_markers, Mapping) or not basis_markers:
        raise InputError("register_basis: basis_markers must be a non-empty mapping of shape name to (m, 3) array")
    try:
        m = len(mean_markers)
    except TypeError:
        raise InputError("register_basis: mean_markers must be an (m, 3) array") from None
    names = _check_names(names, m)
    mean = _array(mean_markers, "register_basis: mean_markers", m)
    if isinstance(exclude, str):
        raise InputError("register_basis: exclude must be a list of marker names, not one str")
    exclude = tuple(exclude)
    unknown = [n for n in exclude if n not in names]
    if unknown:
        raise InputError(f"register_basis: exclude names {', '.join(map(repr, unknown))}, not among the markers "
                         f"({', '.join(names)})")
    dupes = sorted({n for n in exclude if exclude.count(n) > 1})
    if dupes:
        raise InputError(f"register_basis: exclude repeats {', '.join(dupes)}")
    allowed = np.array([n not in exclude for n in names])

    out = {}
    for shape, pts in basis_markers.items():
        b = _array(pts, f"register_basis: basis shape {shape!r}", m)
        usable = allowed & np.isfinite(b).all(axis=1) & np.isfinite(mean).all(axis=1)
        if usable.sum() < 3:
            raise InputError(f"register_basis: basis shape {shape!r} has {int(usable.sum())} usable marker(s) "
                             f"(present on the mesh and in the mean, not excluded); at least 3 are needed")
        try:
            fit = robust_rigid(b, mean, method=method, weights=usable.astype(np.float64), k=k, trim=trim,
                               max_iter=max_iter)
        except InputError as exc:
            raise InputError(f"register_basis: basis shape {shape!r}: {exc}") from None
        residuals = np.linalg.norm(apply_rigid(fit.R, fit.t, b) - mean, axis=1)   # NaN where missing
        used = fit.weights > 0
        inliers = fit.inliers & used
        rms = float(np.sqrt(np.mean(residuals[used] ** 2)))
        out[str(shape)] = Registration(shape=str(shape), R=fit.R, t=fit.t, names=names, residuals=residuals,
                                       used=used, inliers=inliers, weights=fit.weights, excluded=exclude,
                                       method=method, iterations=fit.iterations, converged=fit.converged, rms=rms)
    return out


def registration_report(regs: Mapping[str, Registration]) -> dict:
    """A JSON-ready report of the registrations of all basis shapes.

    Parameters
    ----------
    regs : mapping of str to Registration
        The result of :func:`register_basis`.

    Returns
    -------
    dict
        ``method``, ``markers`` (names), ``excluded``, ``rms_mm`` (shape to
        RMS of its used markers), ``residuals_mm`` (marker name to a dict of
        shape to residual, None where missing: the per-marker table), and
        ``shapes``: per shape :meth:`Registration.report`.

    Examples
    --------
    >>> import json, numpy as np
    >>> mean = np.eye(3) * 10.0
    >>> rep = registration_report(register_basis({"a": mean}, mean, names=["x", "y", "z"]))
    >>> sorted(rep)
    ['excluded', 'markers', 'method', 'residuals_mm', 'rms_mm', 'shapes']
    >>> len(json.dumps(rep)) > 0
    True
    """
    if not isinstance(regs, Mapping) or not regs:
        raise InputError("registration_report: expected a non-empty mapping of shape name to Registration")
    first = next(iter(regs.values()))
    if not all(isinstance(r, Registration) for r in regs.values()):
        raise InputError("registration_report: every value must be a Registration")
    per_shape = {s: r.report() for s, r in regs.items()}
    return {
        "method": first.method,
        "markers": list(first.names),
        "excluded": list(first.excluded),
        "rms_mm": {s: float(r.rms) for s, r in regs.items()},
        "residuals_mm": {n: {s: per_shape[s]["residuals_mm"][n] for s in regs} for n in first.names},
        "shapes": per_shape,
    }


def face_axes(rotations) -> tuple[np.ndarray, np.ndarray]:
    """Where the face looks and which way is up in the head frame, from the registrations of the basis.

    A scan frame has a known front (+z) and up (+y) (:mod:`facevis.conventions`);
    registration carries each basis shape's scan frame into the head frame
    (``p_head = R p_scan + t``).  The face's axes in the head frame are those
    of the mean rotation of the shapes (the chordal mean: the average of the
    matrices, made a rotation again by SVD), so that views of a solved face
    are frontal and upright whatever the lab's axes.

    Parameters
    ----------
    rotations : array_like, shape (3, 3) or (n, 3, 3)
        The registration rotations (scan frame to head frame).

    Returns
    -------
    front, up : numpy.ndarray, shape (3,)
        Unit vectors in the head frame, perpendicular.

    Raises
    ------
    InputError
        When no rotation is given or one is not a finite rotation matrix.

    Examples
    --------
    >>> import numpy as np
    >>> to_lab = np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])     # scan +z to -y, +y to +z
    >>> front, up = face_axes([to_lab, to_lab])
    >>> front.round(12).tolist(), up.round(12).tolist()
    ([0.0, -1.0, 0.0], [0.0, 0.0, 1.0])
    """
    from facevis.conventions import SCAN_FRONT, SCAN_UP

    R = np.asarray(rotations, dtype=np.float64)
    R = R[None] if R.ndim == 2 else R
    if R.ndim != 3 or R.shape[1:] != (3, 3) or R.shape[0] == 0:
        raise InputError(f"face_axes: expected rotations of shape (n, 3, 3), got {np.shape(rotations)}")
    if not np.isfinite(R).all() or not np.allclose(R @ np.swapaxes(R, 1, 2), np.eye(3), atol=1e-6) or \
            not np.allclose(np.linalg.det(R), 1.0, atol=1e-6):
        raise InputError("face_axes: the registrations are not all finite rotation matrices")
    u, _, vt = np.linalg.svd(R.mean(axis=0))
    mean = u @ np.diag([1.0, 1.0, np.sign(np.linalg.det(u @ vt))]) @ vt
    return mean @ np.asarray(SCAN_FRONT), mean @ np.asarray(SCAN_UP)
