"""Feature-based warps of the (theta, height) plane: Beier-Neely line pairs and thin-plate splines.

These are the kernels of :class:`facevis.fit.filters.FeatureMorphFilter` (docs: conventions): arrays
in, new arrays out. Both work in a plane with isotropic millimetre units; the callers convert theta
(radians) to arc length with a nominal radius.

Beier-Neely (1992), as used here
    Every contour segment ``PQ`` of the source (the generic mesh) and its
    counterpart ``P'Q'`` (the marks) map a point ``X`` by the similarity
    that takes ``PQ`` onto ``P'Q'``: with ``u = (X-P).(Q-P) / |Q-P|^2`` and
    ``v = (X-P).perp(Q-P) / |Q-P|^2``, ``X_i = P' + u (Q'-P') + v perp(Q'-P')``.
    (The paper keeps the perpendicular distance absolute; scaling it with
    the segment, as here, makes a global translation, rotation and scale
    exact.)  The displacements of all segments are blended with the weights
    ``w = (length^p / (a + dist))^b``, ``dist`` the distance from ``X`` to
    the segment.  ``a`` (mm) keeps the weights
    finite near a segment and sets how local the warp is; ``b`` sets how
    fast influence falls with distance; ``p`` how much longer segments
    weigh.  A final thin-plate-spline correction of the residuals at the
    feature points (contour points and isolated points such as markers)
    makes every feature node land exactly on its mark, and keeps a global
    similarity exact.

Thin-plate spline
    The interpolating thin-plate spline with an affine part through the
    feature points (``scipy.interpolate.RBFInterpolator``); exact at the
    features and for any affine map.
"""

from __future__ import annotations

import numpy as np
from scipy.interpolate import RBFInterpolator

from facevis.errors import InputError

#: Default Beier-Neely weights: ``a`` in mm, ``b``, ``p`` (chosen on the digital speaker: no folds, see docs).
BN_A, BN_B, BN_P = 5.0, 1.5, 0.5

__all__ = ["BN_A", "BN_B", "BN_P", "FoldError", "beier_neely", "flipped_triangles", "morph_points", "tps_warp",
           "untangle"]


class FoldError(InputError):
    """Triangles that stay flipped: the marks fold the mesh.  ``triangles`` are their indices.

    The caller that knows the features (:class:`facevis.fit.filters.FeatureMorphFilter`)
    turns it into a message that says which features and where.
    """

    def __init__(self, message: str, triangles):
        super().__init__(message)
        self.triangles = np.asarray(triangles, dtype=np.int64)


def _perp(d):
    return np.stack([-d[..., 1], d[..., 0]], axis=-1)


def beier_neely(points, src_segments, dst_segments, *, a: float = BN_A, b: float = BN_B,
                p: float = BN_P) -> np.ndarray:
    """Warp ``points`` (n, 2) by Beier-Neely line pairs (see the module docstring).

    Parameters
    ----------
    points : array_like (n, 2)
    src_segments, dst_segments : array_like (m, 2, 2)
        Segment end points ``[[P, Q], ...]`` before and after.
    a, b, p : float
        Weight parameters (``a`` in the units of the points).

    Returns
    -------
    ndarray (n, 2)
    """
    X = np.asarray(points, dtype=np.float64)
    S = np.asarray(src_segments, dtype=np.float64).reshape(-1, 2, 2)
    D = np.asarray(dst_segments, dtype=np.float64).reshape(-1, 2, 2)
    if S.shape != D.shape:
        raise InputError(f"beier_neely: {len(S)} source segments but {len(D)} target segments")
    P, Q = S[:, 0], S[:, 1]
    d = Q - P
    L2 = np.einsum("ij,ij->i", d, d)
    if np.any(L2 <= 0):
        raise InputError("beier_neely: a source segment has zero length (two feature points coincide)")
    L = np.sqrt(L2)
    # (n, m) arrays, one per coordinate: cheaper than (n, m, 2) ones
    rx = X[:, 0, None] - P[None, :, 0]
    ry = X[:, 1, None] - P[None, :, 1]
    u = (rx * d[:, 0] + ry * d[:, 1]) / L2
    v = (ry * d[:, 0] - rx * d[:, 1]) / L2            # (X-P).perp(Q-P) / |Q-P|^2, perp(x, y) = (-y, x)
    dd = D[:, 1] - D[:, 0]
    # distance to the segment: to P before it, to Q after it, perpendicular along it
    dist = np.where(u < 0, np.hypot(rx, ry),
                    np.where(u > 1, np.hypot(rx - d[:, 0], ry - d[:, 1]), np.abs(v) * L))
    w = np.power(L**p / (a + dist), b)
    wsum = w.sum(axis=1)
    # X_i - X = P' + u dd + v perp(dd) - X, blended by w
    disp_x = w @ D[:, 0, 0] + np.einsum("nm,nm->n", w, u * dd[:, 0] - v * dd[:, 1]) - wsum * X[:, 0]
    disp_y = w @ D[:, 0, 1] + np.einsum("nm,nm->n", w, u * dd[:, 1] + v * dd[:, 0]) - wsum * X[:, 1]
    return X + np.column_stack([disp_x, disp_y]) / wsum[:, None]


def tps_warp(points, src, dst, *, smoothing: float = 0.0) -> np.ndarray:
    """Warp ``points`` (n, 2) by the thin-plate spline that takes ``src`` (k, 2) to ``dst`` (k, 2)."""
    src = np.asarray(src, dtype=np.float64)
    dst = np.asarray(dst, dtype=np.float64)
    if len(src) < 3:
        raise InputError(f"tps_warp: needs at least 3 feature points, got {len(src)}")
    f = RBFInterpolator(src, dst - src, kernel="thin_plate_spline", degree=1, smoothing=smoothing)
    X = np.asarray(points, dtype=np.float64)
    return X + f(X)


def morph_points(points, src, dst, segments, isolated, *, method: str = "beier-neely", a: float = BN_A,
                 b: float = BN_B, p: float = BN_P) -> np.ndarray:
    """Warp ``points`` so that the feature points ``src`` land exactly on ``dst``.

    Parameters
    ----------
    points : array_like (n, 2)
        Everything to warp (in isotropic units, mm).
    src, dst : array_like (k, 2)
        Feature points before and after.
    segments : array_like (m, 2) int
        Contour segments as index pairs into ``src``.
    isolated : array_like (j,) int
        Indices into ``src`` of features that are points, not on contours
        (markers).  They do not pull as line pairs; the final thin-plate
        correction brings them, like every feature, exactly onto ``dst``.
    method : {"beier-neely", "tps"}
    a, b, p : float
        Beier-Neely weights.

    Returns
    -------
    ndarray (n, 2)
        The warped points.  Points equal to a ``src`` point map exactly to
        its ``dst``.
    """
    src = np.asarray(src, dtype=np.float64)
    dst = np.asarray(dst, dtype=np.float64)
    X = np.asarray(points, dtype=np.float64)
    if method == "tps":
        out = tps_warp(X, src, dst)
    elif method == "beier-neely":
        seg = np.asarray(segments, dtype=np.int64).reshape(-1, 2)
        if len(seg) == 0:
            return tps_warp(X, src, dst)
        out = beier_neely(X, src[seg], dst[seg], a=a, b=b, p=p)
        # residuals at every feature (contour points and the isolated ones), spread smoothly by a
        # thin-plate spline: the features land exactly on their marks
        resid = dst - beier_neely(src, src[seg], dst[seg], a=a, b=b, p=p)
        if np.abs(resid).max() > 0:
            out = out + RBFInterpolator(src, resid, kernel="thin_plate_spline", degree=1)(X)
    else:
        raise InputError(f"unknown morph method {method!r} (expected 'beier-neely' or 'tps')")
    return out


def flipped_triangles(points, triangles) -> np.ndarray:
    """Boolean mask of triangles whose signed area in the plane is not positive."""
    P = np.asarray(points, dtype=np.float64)[np.asarray(triangles)]
    e1 = P[:, 1] - P[:, 0]
    e2 = P[:, 2] - P[:, 0]
    return e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0] <= 0


def untangle(points, triangles, fixed, *, max_iterations: int = 200) -> tuple[np.ndarray, int]:
    """Remove flipped triangles by relaxing free nodes toward the centroid of their neighbours.

    Only nodes of flipped triangles and their neighbours move; ``fixed`` nodes
    (features) never do.  Returns the new points and the number of
    iterations used (0 when nothing was flipped).

    Raises
    ------
    FoldError
        If triangles are still flipped after ``max_iterations`` (an
        :class:`~facevis.errors.InputError`; its ``triangles`` say which).
    """
    X = np.array(points, dtype=np.float64)
    tri = np.asarray(triangles, dtype=np.int64)
    fixed = np.asarray(fixed, dtype=bool)
    n = len(X)
    edges = np.concatenate([tri[:, [0, 1]], tri[:, [1, 2]], tri[:, [2, 0]]])
    edges = np.concatenate([edges, edges[:, ::-1]])
    for it in range(max_iterations + 1):
        bad = flipped_triangles(X, tri)
        if not bad.any():
            return X, it
        if it == max_iterations:
            break
        active = np.zeros(n, bool)
        active[tri[bad].ravel()] = True
        active[edges[active[edges[:, 0]], 1]] = True  # and their neighbours
        active &= ~fixed
        acc = np.zeros_like(X)
        cnt = np.zeros(n)
        np.add.at(acc, edges[:, 0], X[edges[:, 1]])
        np.add.at(cnt, edges[:, 0], 1)
        X[active] = acc[active] / cnt[active, None]
    still = np.nonzero(flipped_triangles(X, tri))[0]
    at = X[tri[still]].reshape(-1, X.shape[1]).mean(axis=0)
    raise FoldError(f"{still.size} triangles stay flipped after {max_iterations} relaxation steps around "
                    f"({at[0]:.1f}, {at[1]:.1f}) in the plane: the marks fold the mesh there", still)
