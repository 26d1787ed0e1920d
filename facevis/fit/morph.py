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

from dataclasses import dataclass

import numpy as np
from scipy.interpolate import RBFInterpolator

from facevis.errors import InputError

#: Default Beier-Neely weights: ``a`` in mm, ``b``, ``p`` (chosen on the digital speaker: no folds, see docs).
BN_A, BN_B, BN_P = 5.0, 1.5, 0.5
#: L-BFGS iterations per region of :func:`untangle`, and how many times its ``eps`` is updated.
UNTANGLE_MAX_ITERATIONS = 2000
UNTANGLE_EPS_UPDATES = 12

__all__ = ["BN_A", "BN_B", "BN_P", "UNTANGLE_EPS_UPDATES", "UNTANGLE_MAX_ITERATIONS", "FoldConflict", "FoldError",
           "beier_neely", "flipped_triangles", "morph_points", "smooth_shapes", "tps_warp", "untangle"]


@dataclass(frozen=True)
class FoldConflict:
    """What a picture of a fold needs: the warped mesh, its flipped triangles, the features and the marks.

    ``theta_height`` (n, 2) are the warped nodes (rad, mm), ``triangles``
    (m, 3) the mesh's, ``flipped`` the indices of the triangles that stay
    flipped, ``labels`` the names of the feature nodes around them (node
    index -> "marker ULC", "contour jaw"), ``marks`` the scan's marks; ``scan``
    and ``marks_file`` say whose, when the fit stage knows.
    """

    theta_height: np.ndarray
    triangles: np.ndarray
    flipped: np.ndarray
    labels: dict
    marks: object = None
    scan: str = ""
    marks_file: str = ""

    def centre(self) -> np.ndarray:
        """Mean (theta rad, height mm) of the flipped triangles' nodes."""
        return self.theta_height[np.unique(self.triangles[self.flipped])].mean(axis=0)


class FoldError(InputError):
    """Triangles that stay flipped: the marks fold the mesh.  ``triangles`` are their indices.

    The caller that knows the features (:class:`facevis.fit.filters.FeatureMorphFilter`)
    turns it into a message that says which features and where, and attaches
    a :class:`FoldConflict` as ``conflict`` (None until then) for a picture
    (:func:`facevis.figures.fit.plot_fold_conflict`).
    """

    def __init__(self, message: str, triangles, *, conflict: FoldConflict | None = None, proven: bool = False):
        super().__init__(message)
        self.triangles = np.asarray(triangles, dtype=np.int64)
        self.conflict = conflict
        #: True when no fold-free placement exists (a flipped triangle of three fixed nodes).
        self.proven = bool(proven)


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


def _chi(D, eps):
    return 0.5 * (D + np.sqrt(eps * eps + D * D))


def _chi_deriv(D, eps):
    return 0.5 + 0.5 * D / np.sqrt(eps * eps + D * D)


def _reference_inverses(reference, tri):
    """Per triangle the inverse of its reference edge matrix ``[b-a, c-a]``, scaled to unit mean area."""
    R = np.asarray(reference, dtype=np.float64)[:, :2]
    E = np.stack([R[tri[:, 1]] - R[tri[:, 0]], R[tri[:, 2]] - R[tri[:, 0]]], axis=2)   # (T, 2, 2), columns
    det = E[:, 0, 0] * E[:, 1, 1] - E[:, 0, 1] * E[:, 1, 0]
    good = det > 1e-12 * max(float(np.abs(det).max()), 1e-300)
    if not good.all():          # a degenerate or inverted reference triangle: an equilateral one instead
        eq = np.array([[1.0, 0.5], [0.0, np.sqrt(3) / 2]]) * np.sqrt(np.median(det[good]) / (np.sqrt(3) / 2)
                                                                   if good.any() else 1.0)
        E[~good] = eq
        det[~good] = eq[0, 0] * eq[1, 1]
    inv = np.stack([np.stack([E[:, 1, 1], -E[:, 0, 1]], axis=1),
                    np.stack([-E[:, 1, 0], E[:, 0, 0]], axis=1)], axis=1) / det[:, None, None]
    return inv, 0.5 * det


def _energy_terms(X, tri, reference):
    """Per triangle the Jacobian factor ``M`` (reference shape scaled to the area of ``X``) and weight ``w``."""
    inv, ref_area = _reference_inverses(reference, tri)
    cur = X[tri]
    cur_area = 0.5 * ((cur[:, 1, 0] - cur[:, 0, 0]) * (cur[:, 2, 1] - cur[:, 0, 1])
                      - (cur[:, 1, 1] - cur[:, 0, 1]) * (cur[:, 2, 0] - cur[:, 0, 0]))
    scale = np.sqrt(max(cur_area.sum(), 1e-12 * ref_area.sum()) / ref_area.sum())
    return inv / scale, ref_area / ref_area.mean()


def _jacobians(X, tri, M):
    E = np.stack([X[tri[:, 1]] - X[tri[:, 0]], X[tri[:, 2]] - X[tri[:, 0]]], axis=2)
    return E @ M


def _winslow(X, tri, M, w, eps):
    """The regularized Winslow energy of Garanzha et al. (2021) and its gradient in ``X`` (n, 2)."""
    J = _jacobians(X, tri, M)
    D = J[:, 0, 0] * J[:, 1, 1] - J[:, 0, 1] * J[:, 1, 0]
    c = _chi(D, eps)
    if not (c > 1e-200).all():          # so inverted that chi underflows: beyond the barrier, no step goes there
        return np.inf, np.zeros_like(X), D
    cd = _chi_deriv(D, eps)
    f = np.einsum("tij,tij->t", J, J) / c
    g = (D * D + 1.0) / c
    energy = float(np.dot(w, f + g))
    K = np.stack([np.stack([J[:, 1, 1], -J[:, 1, 0]], axis=1),
                  np.stack([-J[:, 0, 1], J[:, 0, 0]], axis=1)], axis=1)       # dD/dJ
    dJ = (2.0 * J - K * (f * cd)[:, None, None]) / c[:, None, None] \
        + K * ((2.0 * D - g * cd) / c)[:, None, None]
    dE = (dJ * w[:, None, None]) @ np.transpose(M, (0, 2, 1))                 # (T, 2, 2): columns b-a, c-a
    grad = np.zeros_like(X)
    for k, col in ((1, dE[:, :, 0]), (2, dE[:, :, 1]), (0, -(dE[:, :, 0] + dE[:, :, 1]))):
        grad[:, 0] += np.bincount(tri[:, k], col[:, 0], minlength=len(X))
        grad[:, 1] += np.bincount(tri[:, k], col[:, 1], minlength=len(X))
    return energy, grad, D


def _one_blas_thread():
    """BLAS on one thread while L-BFGS-B runs: its many tiny BLAS calls cost ~10x more with threads.

    Measured (benchmarks/bench_untangle.py): a 26-variable L-BFGS-B solve 47 ms with OpenBLAS's threads,
    0.46 ms with one; the fit of a folded 544-node scan 66-360 ms against 29 ms.
    """
    from threadpoolctl import threadpool_limits

    return threadpool_limits(limits=1, user_api="blas")


def _objective(z, X, idx, tri, M, w, eps):
    """The energy and gradient in the free coordinates ``z`` (``X[idx]`` flattened); ``X`` is updated."""
    X[idx] = z.reshape(-1, 2)
    e, g, _ = _winslow(X, tri, M, w, eps)
    return e, g[idx].ravel()


def smooth_shapes(points, triangles, fixed, *, reference, max_iterations: int = 500) -> np.ndarray:
    """Lower the Winslow energy of :func:`untangle` over the free nodes of a mesh without folds.

    The energy is a barrier (``eps`` tiny), so no triangle flips on the way:
    the triangles come closer to their ``reference`` shapes.  Used after
    nodes are moved on purpose (:func:`facevis.fit.adapt.adapt_generic`).

    Raises
    ------
    InputError
        If the mesh given has a flipped triangle.
    """
    from scipy.optimize import minimize

    X = np.array(points, dtype=np.float64)
    tri = np.asarray(triangles, dtype=np.int64)
    free = ~np.asarray(fixed, dtype=bool)
    if flipped_triangles(X, tri).any():
        raise InputError("smooth_shapes: the mesh has flipped triangles; untangle it first")
    act = free[tri].any(axis=1)
    idx = np.nonzero(free)[0]
    if idx.size == 0 or not act.any():
        return X
    M, w = _energy_terms(X, tri, reference)
    with _one_blas_thread():
        res = minimize(_objective, X[idx].ravel(), args=(X, idx, tri[act], M[act], w[act], 1e-6), jac=True,
                       method="L-BFGS-B", options={"maxiter": int(max_iterations), "gtol": 1e-9})
    Y = X.copy()
    Y[idx] = res.x.reshape(-1, 2)
    return Y if not flipped_triangles(Y, tri).any() else np.array(points, dtype=np.float64)


def _rings(tri, seeds, k, n):
    """Nodes within ``k`` edge rings of the ``seeds`` mask (all nodes when ``k`` is None)."""
    if k is None:
        return np.ones(n, bool)
    mask = seeds.copy()
    for _ in range(k):
        grown = mask.copy()
        grown[tri[mask[tri].any(axis=1)].ravel()] = True
        mask = grown
    return mask


def untangle(points, triangles, fixed, *, reference=None,
             max_iterations: int = UNTANGLE_MAX_ITERATIONS) -> tuple[np.ndarray, int]:
    """Move the free nodes so that no triangle is flipped: the foldover-free untangler of Garanzha et al.

    Minimizes the regularized Winslow energy of Garanzha, Kaporin,
    Kudryavtseva, Protais, Ray and Sokolov, "Foldover-free maps in 50 lines
    of code" (ACM TOG 40(4), 2021): per triangle ``(|J|^2 + det J^2 + 1) /
    chi(det J, eps)`` with ``chi(D, eps) = (D + sqrt(eps^2 + D^2)) / 2``,
    ``J`` the Jacobian from the triangle's ``reference`` shape (scaled to the
    warped area), weighted by the reference area; ``eps`` follows the most
    negative determinant and shrinks as the folds open (L-BFGS between
    updates).  The energy is infinite for flipped triangles as ``eps -> 0``,
    so once the mesh is untangled it stays so.

    Only nodes near the flipped triangles move: a region of 2, 4, 8 and 16
    edge rings around them, then the whole mesh, until one works; the rest
    of the mesh keeps the positions it came with.  ``fixed`` nodes (the
    features) never move.

    Parameters
    ----------
    points : array_like (n, 2)
        The warped nodes (isotropic units).
    triangles : array_like (m, 3)
        Counter-clockwise in the reference.
    fixed : array_like (n,) bool
    reference : array_like (n, 2), optional
        The mesh before the warp (the generic mesh): the shapes the
        triangles keep as well as they can.  Default: ``points``.
    max_iterations : int
        L-BFGS iterations per region.

    Returns
    -------
    points : ndarray (n, 2)
    iterations : int
        L-BFGS iterations used (0 when nothing was flipped).

    Raises
    ------
    FoldError
        If no fold-free placement of the free nodes was found: a flipped
        triangle of three fixed nodes (then no placement exists), or
        triangles still flipped after the whole mesh was free.  Its
        ``triangles`` say which.

    Examples
    --------
    A square of four fixed corners and a free centre pulled outside it:

    >>> import numpy as np
    >>> X = np.array([[0, 0], [1, 0], [1, 1], [0, 1], [1.6, 0.5]], float)
    >>> tri = np.array([[0, 1, 4], [1, 2, 4], [2, 3, 4], [3, 0, 4]])
    >>> int(flipped_triangles(X, tri).sum())
    1
    >>> fixed = np.array([1, 1, 1, 1, 0], bool)
    >>> ref = np.array([[0, 0], [1, 0], [1, 1], [0, 1], [0.5, 0.5]], float)
    >>> Y, it = untangle(X, tri, fixed, reference=ref)
    >>> int(flipped_triangles(Y, tri).sum()), np.round(Y[4], 3).tolist()
    (0, [0.5, 0.5])
    """
    from scipy.optimize import minimize

    X = np.array(points, dtype=np.float64)
    tri = np.asarray(triangles, dtype=np.int64)
    fixed = np.asarray(fixed, dtype=bool)
    n = len(X)
    bad = flipped_triangles(X, tri)
    if not bad.any():
        return X, 0
    stuck = bad & fixed[tri].all(axis=1)
    if stuck.any():
        at = X[tri[stuck]].reshape(-1, 2).mean(axis=0)
        raise FoldError(f"{int(stuck.sum())} flipped triangles have only fixed nodes around "
                        f"({at[0]:.1f}, {at[1]:.1f}) in the plane: no placement of the other nodes can unfold "
                        "them", np.nonzero(stuck)[0], proven=True)
    M, w_all = _energy_terms(X, tri, X if reference is None else reference)
    start = X.copy()
    total = 0
    seeds = np.zeros(n, bool)
    seeds[tri[bad].ravel()] = True
    for k in (2, 4, 8, 16, None):
        X = start.copy()
        free = _rings(tri, seeds, k, n) & ~fixed
        act = free[tri].any(axis=1)
        t_act, M_act, w_act = tri[act], M[act], w_all[act]
        idx = np.nonzero(free)[0]
        budget = max_iterations
        positive_rounds = 0
        for _ in range(UNTANGLE_EPS_UPDATES):
            D = np.linalg.det(_jacobians(X, t_act, M_act))
            mindet = float(D.min())
            if mindet > 0:
                positive_rounds += 1
                if positive_rounds > 1 or budget <= 0:
                    break
            eps = np.sqrt(1e-12 + 0.04 * min(mindet, 0.0) ** 2)
            with _one_blas_thread():
                res = minimize(_objective, X[idx].ravel(), args=(X, idx, t_act, M_act, w_act, eps), jac=True,
                               method="L-BFGS-B", options={"maxiter": max(budget, 1), "gtol": 1e-9})
            X[idx] = res.x.reshape(-1, 2)
            total += int(res.nit)
            budget -= int(res.nit)
        if not flipped_triangles(X, tri).any():
            return X, total
    still = np.nonzero(flipped_triangles(X, tri))[0]
    at = X[tri[still]].reshape(-1, 2).mean(axis=0)
    raise FoldError(f"{still.size} triangles stay flipped around ({at[0]:.1f}, {at[1]:.1f}) in the plane with "
                    "every non-feature node free: the marks fold the mesh there", still)
