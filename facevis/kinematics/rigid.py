"""Rigid (6-DOF) transforms between point sets: Kabsch least squares, batched and robust.

Every function here is a numpy kernel (docs: conventions): arrays in,
new arrays out, inputs never modified.

Convention
----------
A rigid transform is a pair ``(R, t)``: a proper rotation ``R`` (3, 3),
``det(R) = +1``, and a translation ``t`` (3,), acting on column vectors as
``p' = R p + t``.  On arrays of points stored as rows (``(..., k, 3)``) that
is ``points @ R.T + t`` (:func:`apply_rigid`).  A fit from ``src`` to
``dst`` returns the transform with ``dst ~ R src + t``.

Missing points
--------------
A point is *usable* when its row is finite in both ``src`` and ``dst`` and,
when weights are given, its weight is positive.  Rows with a NaN in either
set are ignored, never propagated.  A transform is determined when at least
three usable points are not collinear; otherwise :func:`kabsch` raises
:class:`~facevis.errors.InputError` and :func:`kabsch_batch` flags the frame
(``ok`` False, NaN transform).

Criteria
--------
:func:`kabsch` and :func:`kabsch_batch` minimize the weighted sum of squared
distances ``sum_i w_i |R s_i + t - d_i|^2`` in closed form (centroids, SVD
of the 3 x 3 cross-covariance, sign correction of the smallest singular
direction so that ``det(R) = +1``).  :func:`robust_rigid` minimizes the sum
of *distances* ``sum_i |R s_i + t - d_i|`` (iteratively reweighted least
squares, the criterion of Kuratate et al. 1998) or refits on a trimmed set of
points.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from facevis.errors import InputError

__all__ = [
    "DEGENERACY_TOLERANCE",
    "ROBUST_METHODS",
    "RigidFit",
    "apply_rigid",
    "invert_rigid",
    "kabsch",
    "kabsch_batch",
    "rigid_residuals",
    "robust_rigid",
    "rotation_angle",
]

#: A fit counts as undetermined (collinear points: the rotation about their line
#: is free) when the second singular value of the weighted cross-covariance
#: ``sum_i w_i (s_i - s_c)(d_i - d_c)^T`` is below this fraction of the first.
#: For a rigid match that ratio is the square of the ratio of the second to the
#: first spread of the points, so 1e-9 means a width below ~3e-5 of the length.
DEGENERACY_TOLERANCE = 1e-9


# ---------------------------------------------------------------------------------------------
# input checks


def _points(a, what: str, *, ndim: int) -> np.ndarray:
    try:
        arr = np.asarray(a, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{what}: expected a numeric array, {exc}") from None
    if arr.ndim != ndim or arr.shape[-1] != 3:
        want = "(k, 3)" if ndim == 2 else "(n, k, 3)"
        raise InputError(f"{what}: expected shape {want}, got {arr.shape}")
    if np.isinf(arr).any():
        raise InputError(f"{what}: coordinates must be finite or NaN (missing), not infinite")
    return arr


def _weights(weights, shape: tuple[int, ...], what: str = "weights") -> np.ndarray:
    try:
        w = np.asarray(weights, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{what}: expected a numeric array, {exc}") from None
    try:
        w = np.broadcast_to(w, shape)
    except ValueError:
        raise InputError(f"{what}: shape {w.shape} does not match the {shape} points") from None
    if not np.all(np.isfinite(w)) or np.any(w < 0):
        raise InputError(f"{what}: must be finite and non-negative")
    return w


# ---------------------------------------------------------------------------------------------
# applying transforms


def apply_rigid(R, t, points) -> np.ndarray:
    """Points moved by a rigid transform, ``R p + t`` (broadcast over frames).

    Parameters
    ----------
    R : array_like, shape (3, 3) or (n, 3, 3)
        Rotation(s).
    t : array_like, shape (3,) or (n, 3)
        Translation(s).
    points : array_like, shape (3,), (k, 3) or (n, k, 3)
        Points as rows.  With a batch of ``n`` transforms, ``(k, 3)`` points
        are moved by every transform and ``(n, k, 3)`` points frame by frame.

    Returns
    -------
    numpy.ndarray
        The moved points, ``points @ R.T + t``: shape ``(3,)`` for one point
        and one transform, otherwise ``(k, 3)`` or ``(n, k, 3)``.  NaN points
        stay NaN.

    Examples
    --------
    >>> import numpy as np
    >>> Rz = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    >>> apply_rigid(Rz, [10.0, 0.0, 0.0], [[1.0, 0.0, 0.0]])
    array([[10.,  1.,  0.]])
    """
    R = np.asarray(R, dtype=np.float64)
    t = np.asarray(t, dtype=np.float64)
    p = np.asarray(points, dtype=np.float64)
    if R.shape[-2:] != (3, 3) or R.ndim not in (2, 3):
        raise InputError(f"apply_rigid: R must have shape (3, 3) or (n, 3, 3), got {R.shape}")
    if t.shape != R.shape[:-1]:
        raise InputError(f"apply_rigid: t of shape {t.shape} does not match R of shape {R.shape}")
    if p.shape[-1:] != (3,) or p.ndim > 3:
        raise InputError(f"apply_rigid: points must have shape (3,), (k, 3) or (n, k, 3), got {p.shape}")
    single = p.ndim == 1
    if single:
        p = p[None, :]
    if R.ndim == 3 and p.ndim == 3 and p.shape[0] != R.shape[0]:
        raise InputError(f"apply_rigid: {p.shape[0]} frames of points for {R.shape[0]} transforms")
    out = p @ np.swapaxes(R, -1, -2) + t[..., None, :]
    return out[..., 0, :] if single else out


def invert_rigid(R, t) -> tuple[np.ndarray, np.ndarray]:
    """The inverse transform ``(R.T, -R.T t)`` (broadcast over frames).

    Parameters
    ----------
    R : array_like, shape (3, 3) or (n, 3, 3)
    t : array_like, shape (3,) or (n, 3)

    Returns
    -------
    R_inv : numpy.ndarray, shape like ``R``
    t_inv : numpy.ndarray, shape like ``t``

    Examples
    --------
    >>> import numpy as np
    >>> Ri, ti = invert_rigid(np.eye(3), [1.0, 2.0, 3.0])
    >>> ti
    array([-1., -2., -3.])
    """
    R = np.asarray(R, dtype=np.float64)
    t = np.asarray(t, dtype=np.float64)
    if R.shape[-2:] != (3, 3) or t.shape != R.shape[:-1]:
        raise InputError(f"invert_rigid: expected R (..., 3, 3) and t (..., 3), got {R.shape} and {t.shape}")
    Rt = np.swapaxes(R, -1, -2).copy()
    return Rt, -np.einsum("...ij,...j->...i", Rt, t)


def rigid_residuals(R, t, src, dst) -> np.ndarray:
    """Distances ``|R src + t - dst|`` per point (NaN where a point is missing).

    Parameters
    ----------
    R, t : array_like
        The transform, as in :func:`apply_rigid`.
    src, dst : array_like, shape (k, 3) or (n, k, 3)
        Corresponding points.

    Returns
    -------
    numpy.ndarray, shape (k,) or (n, k)
        Euclidean distances in the units of the points.
    """
    moved = apply_rigid(R, t, src)
    dst = np.asarray(dst, dtype=np.float64)
    return np.sqrt(np.sum((moved - dst) ** 2, axis=-1))


def rotation_angle(R) -> np.ndarray | float:
    """The rotation angle (radians, 0..pi) of rotation matrices.

    Parameters
    ----------
    R : array_like, shape (3, 3) or (n, 3, 3)

    Returns
    -------
    float or numpy.ndarray, shape (n,)

    Examples
    --------
    >>> import numpy as np
    >>> round(float(rotation_angle(np.diag([1.0, -1.0, -1.0]))), 12) == round(np.pi, 12)
    True
    """
    R = np.asarray(R, dtype=np.float64)
    # the angle from the skew part and the trace together: accurate near 0 and near pi
    skew = np.stack([R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]], -1)
    s = 0.5 * np.linalg.norm(skew, axis=-1)
    c = 0.5 * (np.trace(R, axis1=-2, axis2=-1) - 1.0)
    ang = np.arctan2(s, c)
    return float(ang) if np.ndim(ang) == 0 else ang


# ---------------------------------------------------------------------------------------------
# Kabsch


def _kabsch_core(src: np.ndarray, dst: np.ndarray, w: np.ndarray):
    """Batched weighted Kabsch on clean arrays.

    ``src``, ``dst`` (n, k, 3) without NaN (missing rows zeroed), ``w`` (n, k)
    with zeros for unusable rows.  Returns R (n, 3, 3), t (n, 3), the count of
    usable rows (n,) and a flag (n,) that the usable points determine the
    rotation (at least 3, cross-covariance of rank >= 2).
    """
    count = np.count_nonzero(w > 0, axis=1)
    wsum = w.sum(axis=1)
    safe = np.where(wsum > 0, wsum, 1.0)
    cs = np.einsum("nk,nki->ni", w, src) / safe[:, None]
    cd = np.einsum("nk,nki->ni", w, dst) / safe[:, None]
    a = (src - cs[:, None, :]) * np.sqrt(w)[:, :, None]
    b = (dst - cd[:, None, :]) * np.sqrt(w)[:, :, None]
    H = np.swapaxes(a, 1, 2) @ b                                  # (n, 3, 3) = sum w s d^T
    U, S, Vt = np.linalg.svd(H)
    d = np.sign(np.linalg.det(U) * np.linalg.det(Vt))
    d[d == 0] = 1.0
    Vt = Vt.copy()
    Vt[:, 2, :] *= d[:, None]
    R = np.swapaxes(Vt, 1, 2) @ np.swapaxes(U, 1, 2)              # V diag(1, 1, d) U^T
    t = cd - np.einsum("nij,nj->ni", R, cs)
    # determinacy: the least-squares rotation is unique when H has rank >= 2 (the sign fix settles the
    # third direction); H has rank <= 1 when either set is collinear (or a single point)
    determined = (count >= 3) & (S[:, 1] > DEGENERACY_TOLERANCE * S[:, 0])
    return R, t, count, determined


def _usable(src: np.ndarray, dst: np.ndarray, w: np.ndarray | None) -> np.ndarray:
    mask = np.isfinite(src).all(axis=-1) & np.isfinite(dst).all(axis=-1)
    if w is not None:
        mask &= w > 0
    return mask


def kabsch(src, dst, *, weights=None) -> tuple[np.ndarray, np.ndarray]:
    """The least-squares rigid transform from ``src`` to ``dst``: ``dst ~ R src + t``.

    Parameters
    ----------
    src, dst : array_like, shape (k, 3)
        Corresponding points as rows.  Rows with a NaN in either are ignored.
    weights : array_like, shape (k,), optional
        Non-negative weight per point (default: all 1); a zero weight leaves
        the point out.

    Returns
    -------
    R : numpy.ndarray, shape (3, 3)
        A proper rotation (``det(R) = +1``).
    t : numpy.ndarray, shape (3,)
        The translation.  Together they minimize
        ``sum_i w_i |R src_i + t - dst_i|^2``.

    Raises
    ------
    InputError
        On arrays of the wrong shape, infinite coordinates, negative
        weights, or when fewer than 3 usable points remain or they are
        collinear (the rotation is then not determined).

    See Also
    --------
    kabsch_batch : the same, vectorized over frames.
    robust_rigid : sum-of-distances and trimmed fits.

    Examples
    --------
    >>> import numpy as np
    >>> src = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]])
    >>> Rz = np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]])
    >>> R, t = kabsch(src, src @ Rz.T + [1.0, 2.0, 3.0])
    >>> bool(np.allclose(R, Rz)), bool(np.allclose(t, [1, 2, 3]))
    (True, True)
    """
    src = _points(src, "kabsch: src", ndim=2)
    dst = _points(dst, "kabsch: dst", ndim=2)
    if src.shape != dst.shape:
        raise InputError(f"kabsch: src {src.shape} and dst {dst.shape} must have the same shape")
    w = None if weights is None else _weights(weights, src.shape[:1], "kabsch: weights")
    mask = _usable(src, dst, w)
    n_use = int(mask.sum())
    if n_use < 3:
        raise InputError(f"kabsch: {n_use} usable point(s) of {len(src)} (finite in both sets, positive "
                         "weight); a rigid transform needs at least 3 non-collinear points")
    ww = mask * (1.0 if w is None else w)
    R, t, _, ok = _kabsch_core(np.where(mask[:, None], src, 0.0)[None], np.where(mask[:, None], dst, 0.0)[None],
                               ww[None])
    if not ok[0]:
        raise InputError(f"kabsch: the {n_use} usable points are collinear; a rigid transform needs at least "
                         "3 non-collinear points")
    return R[0], t[0]


def kabsch_batch(src, dst, *, weights=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Least-squares rigid transforms frame by frame, ``dst[f] ~ R[f] src[f] + t[f]``.

    Parameters
    ----------
    src : array_like, shape (n, k, 3) or (k, 3)
        Source points per frame, or one set used for every frame (a
        reference configuration).
    dst : array_like, shape (n, k, 3)
        Destination points per frame.  A row with a NaN in ``src`` or
        ``dst`` is left out of that frame's fit only.
    weights : array_like, shape (k,) or (n, k), optional
        Non-negative weights per point (and frame); default all 1.

    Returns
    -------
    R : numpy.ndarray, shape (n, 3, 3)
        Proper rotations; NaN where ``ok`` is False.
    t : numpy.ndarray, shape (n, 3)
        Translations; NaN where ``ok`` is False.
    ok : numpy.ndarray of bool, shape (n,)
        False for frames with fewer than 3 usable points or collinear ones.

    Notes
    -----
    Fully vectorized: one batched SVD of the ``(n, 3, 3)`` cross-covariances,
    whose singular values also give the degeneracy test
    (:data:`DEGENERACY_TOLERANCE`).  Frame ``f``
    gives the same result as ``kabsch(src[f], dst[f])`` to rounding.

    Examples
    --------
    >>> import numpy as np
    >>> ref = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]])
    >>> frames = np.stack([ref + [0.0, 0, 1], ref + [0.0, 0, 2]])
    >>> frames[1, 2] = np.nan                  # only 2 points left in frame 1
    >>> R, t, ok = kabsch_batch(ref, frames)
    >>> ok
    array([ True, False])
    >>> t[0].round(12)
    array([0., 0., 1.])
    """
    dst = _points(dst, "kabsch_batch: dst", ndim=3)
    src = np.asarray(src, dtype=np.float64)
    if src.ndim == 2:
        src = _points(src, "kabsch_batch: src", ndim=2)
        if src.shape != dst.shape[1:]:
            raise InputError(f"kabsch_batch: src {src.shape} does not match the {dst.shape[1]} points per frame "
                             f"of dst {dst.shape}")
        src = np.broadcast_to(src, dst.shape)
    else:
        src = _points(src, "kabsch_batch: src", ndim=3)
        if src.shape != dst.shape:
            raise InputError(f"kabsch_batch: src {src.shape} and dst {dst.shape} must have the same shape")
    w = None if weights is None else _weights(weights, dst.shape[:2], "kabsch_batch: weights")
    mask = _usable(src, dst, w)
    ww = mask * (1.0 if w is None else w)
    R, t, _, ok = _kabsch_core(np.where(mask[..., None], src, 0.0), np.where(mask[..., None], dst, 0.0), ww)
    R[~ok] = np.nan
    t[~ok] = np.nan
    return R, t, ok


# ---------------------------------------------------------------------------------------------
# robust fits


@dataclass(frozen=True, eq=False)
class RigidFit:
    """The result of :func:`robust_rigid`.

    Attributes
    ----------
    R : numpy.ndarray, shape (3, 3)
        Rotation, ``dst ~ R src + t``.
    t : numpy.ndarray, shape (3,)
        Translation.
    residuals : numpy.ndarray, shape (k,)
        Distance ``|R src_i + t - dst_i|`` of every point (NaN where a point
        is missing in either set), whether it was used or not.
    inliers : numpy.ndarray of bool, shape (k,)
        The points judged consistent with the fit: for ``"trimmed"`` the
        points of the final refit; for ``"irls"`` and ``"lstsq"`` the usable
        points with ``residual <= k * median(residuals) + atol``.
    weights : numpy.ndarray, shape (k,)
        The weights of the final least-squares step (0 for points left out).
    iterations : int
        Least-squares solves made (1 for ``"lstsq"``).
    converged : bool
        Whether the iteration met its stopping rule within ``max_iter``.
    method : str
        ``"lstsq"``, ``"irls"`` or ``"trimmed"``.
    """

    R: np.ndarray
    t: np.ndarray
    residuals: np.ndarray
    inliers: np.ndarray
    weights: np.ndarray
    iterations: int
    converged: bool
    method: str

    @property
    def rms(self) -> float:
        """RMS of the residuals of the inliers (mm for points in mm)."""
        r = self.residuals[self.inliers]
        return float(np.sqrt(np.mean(r**2))) if r.size else math.nan


#: The criteria of :func:`robust_rigid`.
ROBUST_METHODS = ("lstsq", "irls", "trimmed")


def _step(src, dst, w):
    R, t, _, ok = _kabsch_core(src[None], dst[None], w[None])
    return R[0], t[0], bool(ok[0])


def robust_rigid(src, dst, *, method: str = "irls", weights=None, max_iter: int = 100, tol: float = 1e-10,
                 eps: float = 1e-9, trim: float | None = None, k: float = 3.0, atol: float = 1e-6) -> RigidFit:
    """A rigid transform ``dst ~ R src + t`` that resists a few wrong points.

    Parameters
    ----------
    src, dst : array_like, shape (k, 3)
        Corresponding points; rows with a NaN in either are ignored.
    method : {"irls", "trimmed", "lstsq"}, optional
        ``"irls"`` (default) minimizes the sum of distances
        ``sum_i w_i |R src_i + t - dst_i|`` by iteratively reweighted least
        squares: start from the least-squares fit, then repeat a weighted
        Kabsch fit with weights ``w_i / max(r_i, eps)`` from the current
        residuals ``r_i``.  ``"trimmed"`` repeats a least-squares fit on the
        points kept by a trimming rule (below) until the kept set no longer
        changes.  ``"lstsq"`` is one plain :func:`kabsch` fit (given for
        uniformity).
    weights : array_like, shape (k,), optional
        Prior non-negative weights (default all 1), multiplied into every
        step.
    max_iter : int, optional
        Most least-squares solves (default 100).
    tol : float, optional
        IRLS stops when no usable source point moves by more than ``tol``
        (units of the points) between two successive transforms (default
        1e-10).
    eps : float, optional
        IRLS floor on the residual in the weights (default 1e-9): residuals
        below it count as ``eps``, so the criterion is the sum of distances
        made quadratic within ``eps`` of zero.
    trim : float, optional
        ``"trimmed"`` only: the fraction of usable points dropped per
        refit, the worst first (least trimmed squares by concentration
        steps).  When None (default) a point is dropped when its residual
        exceeds ``k * median(residuals of all usable points) + atol``.
    k : float, optional
        Multiple of the median residual beyond which a point is an outlier
        (default 3; for Gaussian noise the distance median is about 1.54
        sigma, so 3 medians is 4.6 sigma).
    atol : float, optional
        Absolute slack added to the outlier threshold (default 1e-6, units of
        the points), so that noise-free fits do not drop points whose
        residuals differ only by rounding.

    Returns
    -------
    RigidFit
        ``R``, ``t``, per-point ``residuals``, ``inliers`` mask, final
        ``weights``, ``iterations``, ``converged``, ``method``.

    Raises
    ------
    InputError
        On bad shapes or options, or fewer than 3 usable non-collinear
        points (in the first fit, or left after trimming).

    Examples
    --------
    >>> import numpy as np
    >>> rng = np.random.default_rng(0)
    >>> src = rng.normal(size=(12, 3)) * 30
    >>> dst = src + [5.0, 0.0, 0.0]
    >>> dst[0] += 40.0                               # one wrong point
    >>> fit = robust_rigid(src, dst, method="irls")
    >>> bool(np.allclose(fit.t, [5, 0, 0], atol=1e-6)), bool(fit.inliers[0])
    (True, False)
    """
    if method not in ROBUST_METHODS:
        raise InputError(f"robust_rigid: unknown method {method!r}; expected one of {', '.join(ROBUST_METHODS)}")
    src = _points(src, "robust_rigid: src", ndim=2)
    dst = _points(dst, "robust_rigid: dst", ndim=2)
    if src.shape != dst.shape:
        raise InputError(f"robust_rigid: src {src.shape} and dst {dst.shape} must have the same shape")
    if not (isinstance(max_iter, int | np.integer) and max_iter >= 1):
        raise InputError(f"robust_rigid: max_iter must be a positive int, got {max_iter!r}")
    for name, val in (("tol", tol), ("eps", eps), ("k", k)):
        if not (math.isfinite(val) and val > 0):
            raise InputError(f"robust_rigid: {name} must be a positive number, got {val!r}")
    if not (math.isfinite(atol) and atol >= 0):
        raise InputError(f"robust_rigid: atol must be a non-negative number, got {atol!r}")
    if trim is not None and not (0.0 <= trim < 1.0):
        raise InputError(f"robust_rigid: trim must be a fraction in [0, 1), got {trim!r}")
    prior = np.ones(len(src)) if weights is None else _weights(weights, src.shape[:1], "robust_rigid: weights")
    usable = _usable(src, dst, prior)
    n_use = int(usable.sum())
    s0 = np.where(usable[:, None], src, 0.0)
    d0 = np.where(usable[:, None], dst, 0.0)
    if n_use < 3:
        raise InputError(f"robust_rigid: {n_use} usable point(s) of {len(src)}; a rigid transform needs at least "
                         "3 non-collinear points")

    w = np.where(usable, prior, 0.0)
    R, t, ok = _step(s0, d0, w)
    if not ok:
        raise InputError(f"robust_rigid: the {n_use} usable points are collinear; a rigid transform needs at "
                         "least 3 non-collinear points")
    iterations, converged = 1, True

    def residuals(R, t):
        return np.where(usable, np.linalg.norm(s0 @ R.T + t - d0, axis=1), np.nan)

    if method == "irls":
        converged = False
        while iterations < max_iter:
            r = residuals(R, t)
            w = np.where(usable, prior / np.maximum(np.nan_to_num(r), eps), 0.0)
            R_new, t_new, ok = _step(s0, d0, w / w.max())
            iterations += 1
            if not ok:          # cannot happen with positive weights on a determined set; keep the last fit
                break
            move = np.max(np.linalg.norm(s0[usable] @ (R_new - R).T + (t_new - t), axis=1))
            R, t = R_new, t_new
            if move <= tol:
                converged = True
                break
    elif method == "trimmed":
        converged = False
        keep = usable.copy()
        n_keep = n_use - int(math.floor(trim * n_use)) if trim is not None else None
        if n_keep is not None and n_keep < 3:
            raise InputError(f"robust_rigid: trimming {trim} of {n_use} usable points leaves {n_keep}; at least 3 "
                             "are needed")
        while iterations < max_iter:
            r = residuals(R, t)
            if n_keep is not None:
                order = np.argsort(np.where(usable, r, np.inf), kind="stable")
                new_keep = np.zeros_like(keep)
                new_keep[order[:n_keep]] = True
            else:
                new_keep = usable & (r <= k * np.median(r[usable]) + atol)
            if np.array_equal(new_keep, keep):
                converged = True
                break
            if new_keep.sum() < 3:
                raise InputError(f"robust_rigid: trimming left {int(new_keep.sum())} of {n_use} usable points; at "
                                 "least 3 are needed (raise k or atol)")
            keep = new_keep
            R, t, ok = _step(s0, d0, np.where(keep, prior, 0.0))
            iterations += 1
            if not ok:
                raise InputError(f"robust_rigid: the {int(keep.sum())} points kept after trimming are collinear")
        w = np.where(keep, prior, 0.0)

    r = residuals(R, t)
    if method == "trimmed":
        inliers = w > 0
    else:
        inliers = usable & (r <= k * np.median(r[usable]) + atol)
    w = w / w.max() if w.max() > 0 else w
    return RigidFit(R=R, t=t, residuals=r, inliers=inliers, weights=w, iterations=iterations,
                    converged=converged, method=method)
