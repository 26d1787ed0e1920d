"""Blend weights of the basis shapes from measured markers (the paper's weight solve).

The kernels of the weight stage (docs: conventions): numpy / scipy
arrays in, new arrays out, batched over all frames; no VTK, no I/O (the weights CSV is
:mod:`facevis.io.tables`), and the inputs are never modified.

The model
    Per frame ``f`` the weights ``k_f`` (``n_shapes``,) blend the registered
    basis shapes so that every measured marker ``i`` is matched,
    ``v_d(f, i) ~ sum_j k_fj v_s(i, j)``, positions absolute in mm, all in
    one frame.  With the design matrix ``A`` (``3 m`` x ``n_shapes``),
    ``A[3 i + c, j] = basis[j, i, c]``, and the measured vector ``b_f``
    (``3 m``,), the weights minimize ``|A k_f - b_f|^2`` (the paper's sum of
    distances, solved in the least-squares sense).

Missing markers
    A marker is missing in a frame when any of its coordinates is NaN; its
    three rows are dropped from that frame's system.  Frames are grouped by
    their pattern of missing markers and each group is solved with one
    factorization.  A frame with no marker, or whose remaining system does not
    determine the weights (``3 m_avail < n_shapes`` or rank deficient, to
    numpy's ``matrix_rank`` tolerance), is not solved: its weights are NaN and
    :attr:`WeightSolution.solved` is False (or :class:`~facevis.errors.InputError`
    with ``on_missing="raise"``).  A ridge term (``ridge > 0``) or temporal
    smoothing determines every frame that has at least one marker.

Solvers
    ``lstsq`` (the paper's; any sign), ``affine`` (weights sum to 1),
    ``bounded`` (``lo <= k <= hi`` per shape) and ``nnls`` (``k >= 0``); a
    ridge term ``ridge |k - reference|^2`` with any of them, and a temporal
    smoothing penalty ``smooth |D k|^2`` (first or second differences over
    time, the whole sequence as one banded system) with ``lstsq`` and
    ``affine``.  See :func:`solve_weights` and ``docs/weights.rst``.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg
import scipy.optimize

from facevis.errors import InputError

__all__ = [
    "METHODS",
    "check_weight_options",
    "WeightSolution",
    "blend",
    "condition_number",
    "design_matrix",
    "pattern_groups",
    "held_out_errors",
    "held_out_summary",
    "solve_weights",
]

log = logging.getLogger(__name__)

#: The weight solvers of :func:`solve_weights`.
METHODS = ("lstsq", "affine", "bounded", "nnls")

#: Tolerance of the bounded solver, in weight units: a free weight may overstep its bound by this
#: much before it is fixed there, and a fixed weight is released when its scaled gradient
#: (``g_j / G_jj``, also in weight units) points inward by more than this.
BOX_TOL = 1e-11

#: Active-set iterations of the batched bounded solver before the frames still open are handed to
#: ``scipy.optimize.lsq_linear(method="bvls")`` one by one (never reached on the test problems).
_BOX_MAX_ITER_PER_SHAPE = 8

_EPS = np.finfo(np.float64).eps


# --------------------------------------------------------------------------------------------
# Result
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class WeightSolution:
    """Weights solved by :func:`solve_weights`, with their residuals.

    The arrays are read-only; copy them to modify.

    Attributes
    ----------
    weights : ndarray (n_frames, n_shapes)
        The blend weights; NaN in frames that were not solved.
    solved : ndarray (n_frames,) of bool
        True where the frame's weights were determined.
    residual : ndarray (n_frames, n_markers)
        3-D distance in mm between each measured marker and the blended one;
        NaN where the marker is missing or the frame was not solved.
    rms_per_frame : ndarray (n_frames,)
        RMS over the frame's markers of ``residual`` (mm); NaN in unsolved frames.
    rms_per_marker : ndarray (n_markers,)
        RMS over the solved frames of each marker's ``residual`` (mm); NaN for a
        marker never seen.
    rms : float
        RMS of every finite ``residual`` (mm); NaN if there is none.
    method : str
        One of :data:`METHODS`.
    settings : dict
        The options of the solve (JSON-friendly: lists and floats).
    """

    weights: np.ndarray
    solved: np.ndarray
    residual: np.ndarray
    rms_per_frame: np.ndarray
    rms_per_marker: np.ndarray
    rms: float
    method: str
    settings: dict = field(default_factory=dict)

    @property
    def n_frames(self) -> int:
        """Number of frames."""
        return int(self.weights.shape[0])

    @property
    def n_shapes(self) -> int:
        """Number of basis shapes."""
        return int(self.weights.shape[1])


# --------------------------------------------------------------------------------------------
# Input checks
# --------------------------------------------------------------------------------------------

def _check_basis(basis, who: str) -> np.ndarray:
    arr = np.asarray(basis, dtype=np.float64)
    if arr.ndim != 3 or arr.shape[2] != 3:
        raise InputError(f"{who}: basis has shape {arr.shape}, expected (n_shapes, n_markers, 3)")
    if arr.shape[0] < 1:
        raise InputError(f"{who}: basis holds no shape, expected at least 1")
    if arr.shape[1] < 1:
        raise InputError(f"{who}: basis holds no marker, expected at least 1")
    if not np.isfinite(arr).all():
        raise InputError(f"{who}: basis holds NaN or infinite coordinates; every basis marker must be known")
    return arr


def _check_measured(measured, n_markers: int, who: str) -> np.ndarray:
    arr = np.asarray(measured, dtype=np.float64)
    if arr.ndim != 3 or arr.shape[2] != 3:
        raise InputError(f"{who}: measured has shape {arr.shape}, expected (n_frames, n_markers, 3)")
    if arr.shape[1] != n_markers:
        raise InputError(f"{who}: measured has {arr.shape[1]} markers but the basis has {n_markers}")
    if arr.shape[0] < 1:
        raise InputError(f"{who}: measured holds zero frames")
    return arr


def _check_float(value, name: str, who: str, *, minimum: float = 0.0) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise InputError(f"{who}: {name} must be a number, got {value!r}") from None
    if not math.isfinite(v) or v < minimum:
        raise InputError(f"{who}: {name} must be finite and >= {minimum:g}, got {value!r}")
    return v


def _check_bounds(bounds, n_shapes: int, who: str) -> tuple[np.ndarray, np.ndarray]:
    try:
        lo, hi = bounds
        lo = np.broadcast_to(np.asarray(lo, dtype=np.float64), (n_shapes,)).copy()
        hi = np.broadcast_to(np.asarray(hi, dtype=np.float64), (n_shapes,)).copy()
    except (TypeError, ValueError):
        raise InputError(f"{who}: bounds must be (lo, hi), each a number or {n_shapes} numbers (one per "
                         f"shape), got {bounds!r}") from None
    if np.isnan(lo).any() or np.isnan(hi).any():
        raise InputError(f"{who}: bounds hold NaN; use -inf or inf for no bound")
    if not (lo < hi).all():
        j = int(np.flatnonzero(~(lo < hi))[0])
        raise InputError(f"{who}: bounds of shape {j} are lo={lo[j]:g}, hi={hi[j]:g}; expected lo < hi")
    if (lo == np.inf).any() or (hi == -np.inf).any():
        raise InputError(f"{who}: a lower bound is +inf or an upper bound -inf")
    return lo, hi


def _options(n_shapes: int, method, bounds, ridge, smooth, smooth_order, rate_hz, reference, on_missing,
             who: str) -> dict:
    """Check the options of a solve; return them normalized (arrays for bounds and reference)."""
    if method not in METHODS:
        raise InputError(f"{who}: method {method!r} is not one of {', '.join(METHODS)}")
    if method == "bounded":
        if bounds is None:
            raise InputError(f"{who}: method 'bounded' needs bounds=(lo, hi)")
        lo, hi = _check_bounds(bounds, n_shapes, who)
    elif bounds is not None:
        hint = "method 'nnls' fixes them to (0, inf); use method='bounded'" if method == "nnls" else \
            "use method='bounded'"
        raise InputError(f"{who}: bounds are not used by method {method!r}: {hint}")
    elif method == "nnls":
        lo, hi = np.zeros(n_shapes), np.full(n_shapes, np.inf)
    else:
        lo = hi = None
    ridge = _check_float(ridge, "ridge", who)
    smooth = _check_float(smooth, "smooth", who)
    if smooth_order not in (1, 2) or isinstance(smooth_order, bool):
        raise InputError(f"{who}: smooth_order must be 1 (first differences) or 2 (second), got {smooth_order!r}")
    if rate_hz is not None:
        rate_hz = _check_float(rate_hz, "rate_hz", who)
        if rate_hz <= 0:
            raise InputError(f"{who}: rate_hz must be > 0, got {rate_hz!r}")
    if smooth > 0 and method in ("bounded", "nnls"):
        raise InputError(f"{who}: temporal smoothing (smooth > 0) is solved for methods 'lstsq' and 'affine' "
                         f"only, not with the bounds of {method!r}")
    if reference is None:
        ref = np.zeros(n_shapes)
    else:
        ref = np.asarray(reference, dtype=np.float64)
        if ref.shape != (n_shapes,) or not np.isfinite(ref).all():
            raise InputError(f"{who}: reference must be {n_shapes} finite weights (one per shape), "
                             f"got shape {ref.shape}")
    if on_missing not in ("nan", "raise"):
        raise InputError(f"{who}: on_missing must be 'nan' or 'raise', got {on_missing!r}")
    smooth_order = int(smooth_order)
    weight = smooth * (rate_hz ** (2 * smooth_order - 1) if rate_hz is not None else 1.0)
    return {"method": method, "lo": lo, "hi": hi, "ridge": ridge, "smooth": smooth, "smooth_order": smooth_order,
            "rate_hz": rate_hz, "reference": ref, "reference_given": reference is not None,
            "on_missing": on_missing, "smooth_weight": weight, "who": who}


def check_weight_options(n_shapes: int, *, method: str = "lstsq", bounds=None, ridge: float = 0.0,
                         smooth: float = 0.0, smooth_order: int = 2, rate_hz: float | None = None, reference=None,
                         who: str = "solve options") -> None:
    """Check the options of :func:`solve_weights` before any work (the same checks it makes; raises InputError)."""
    _options(int(n_shapes), method, bounds, ridge, smooth, smooth_order, rate_hz, reference, "nan", who)


# --------------------------------------------------------------------------------------------
# Design matrix and missing-marker patterns
# --------------------------------------------------------------------------------------------

def design_matrix(basis, markers_mask=None) -> np.ndarray:
    """The design matrix ``A`` of the weight solve, ``A[3 i + c, j] = basis[j, i, c]``.

    Parameters
    ----------
    basis : array_like (n_shapes, n_markers, 3)
        Marker points of the registered basis shapes (mm).
    markers_mask : array_like (n_markers,) of bool, optional
        Markers to keep (True); all by default.

    Returns
    -------
    ndarray (3 n_kept, n_shapes)

    Examples
    --------
    >>> import numpy as np
    >>> basis = np.arange(12.0).reshape(2, 2, 3)
    >>> design_matrix(basis)[:, 1]
    array([ 6.,  7.,  8.,  9., 10., 11.])
    """
    arr = _check_basis(basis, "design_matrix")
    A = arr.transpose(1, 2, 0)  # (m, 3, n_shapes)
    if markers_mask is not None:
        A = A[_check_mask(markers_mask, arr.shape[1], "design_matrix")]
    return np.ascontiguousarray(A.reshape(-1, arr.shape[0]))


def _check_mask(mask, n_markers: int, who: str) -> np.ndarray:
    m = np.asarray(mask)
    if m.shape != (n_markers,) or m.dtype != np.bool_:
        raise InputError(f"{who}: markers_mask must be {n_markers} booleans (one per marker), "
                         f"got {m.dtype} of shape {m.shape}")
    return m


def pattern_groups(present) -> list[tuple[np.ndarray, np.ndarray]]:
    """Group frames by their pattern of present markers: ``[(pattern (m,) bool, frames), ...]``, largest first.

    Parameters
    ----------
    present : array_like (n_frames, n_markers) of bool

    Examples
    --------
    >>> import numpy as np
    >>> [(p.tolist(), f.tolist()) for p, f in pattern_groups(np.array([[1, 1], [1, 0], [1, 1]], dtype=bool))]
    [([True, True], [0, 2]), ([True, False], [1])]
    """
    present = np.asarray(present, dtype=bool)
    n_frames, m = present.shape
    if present.all():
        return [(np.ones(m, dtype=bool), np.arange(n_frames))]
    packed = np.packbits(present, axis=1, bitorder="little")
    if packed.shape[1] <= 8:
        padded = np.zeros((n_frames, 8), dtype=np.uint8)
        padded[:, :packed.shape[1]] = packed
        keys = padded.view(np.uint64)[:, 0]
        _, first, inverse, counts = np.unique(keys, return_index=True, return_inverse=True, return_counts=True)
    else:
        _, first, inverse, counts = np.unique(packed, axis=0, return_index=True, return_inverse=True,
                                              return_counts=True)
    inverse = inverse.reshape(-1)
    order = np.argsort(inverse, kind="stable")
    frames = np.split(order, np.cumsum(counts)[:-1])
    groups = [(present[first[u]].copy(), frames[u]) for u in range(len(counts))]
    groups.sort(key=lambda g: -len(g[1]))
    return groups


def _rows(pattern: np.ndarray) -> np.ndarray:
    """Row indices of the design matrix for the markers of ``pattern``."""
    return (3 * np.flatnonzero(pattern)[:, None] + np.arange(3)).reshape(-1)


def _full_rank(s: np.ndarray, shape: tuple[int, int]) -> bool:
    """Whether singular values ``s`` of a matrix of ``shape`` give full column rank (numpy's rank tolerance)."""
    n = shape[1]
    if n == 0:
        return True
    if len(s) < n or s[0] <= 0:
        return False
    return bool(s[n - 1] > s[0] * max(shape) * _EPS)


# --------------------------------------------------------------------------------------------
# The solve
# --------------------------------------------------------------------------------------------

@dataclass
class _Problem:
    """The problem in the unknowns ``z``: ``k = k0 + T z``, minimize ``|M_p z - (b - o)_p|^2 + ridge |z - rho|^2``."""

    M: np.ndarray      # (3m, n)
    o: np.ndarray      # (3m,)
    rho: np.ndarray    # (n,)
    k0: np.ndarray     # (S,)
    T: np.ndarray      # (S, n)


def _problem(A: np.ndarray, opts: dict) -> _Problem:
    S = A.shape[1]
    ref = opts["reference"]
    if opts["method"] != "affine":
        return _Problem(A, np.zeros(A.shape[0]), ref, np.zeros(S), np.eye(S))
    # Eliminate the sum-to-one constraint: k = 1/S + N z with N an orthonormal basis of the null space
    # of 1^T; ridge |k - ref|^2 = |z - N^T (ref - k0)|^2 + a constant, as N is orthonormal.
    k0 = np.full(S, 1.0 / S)
    N = np.linalg.svd(np.ones((1, S)))[2][1:].T  # (S, S - 1)
    return _Problem(A @ N, A @ k0, N.T @ (ref - k0), k0, N)


def _solve_core(A: np.ndarray, B: np.ndarray, present: np.ndarray, opts: dict) -> tuple[np.ndarray, np.ndarray]:
    """Weights (n_frames, S) and solved mask from ``B`` (n_frames, 3 m) and ``present`` (n_frames, m).

    ``B`` is read only at the markers of ``present`` (what it holds elsewhere, NaN or numbers, is
    never used).
    """
    prob = _problem(A, opts)
    n_frames = B.shape[0]
    n = prob.M.shape[1]
    if opts["smooth"] > 0:
        Z, solved = _solve_smoothed(prob, B, present, opts)
    else:
        Z = np.full((n_frames, n), np.nan)
        solved = np.zeros(n_frames, dtype=bool)
        for g, (pattern, frames) in enumerate(pattern_groups(present)):
            _solve_pattern(prob, B, pattern, frames, opts, Z, solved, largest=g == 0)
    if opts["method"] == "affine":
        K = prob.k0 + Z @ prob.T.T
    else:
        K = Z
    K[~solved] = np.nan
    return K, solved


def _solve_pattern(prob: _Problem, B, pattern, frames, opts, Z, solved, *, largest: bool) -> None:
    """Solve the frames of one missing-marker pattern into ``Z`` (rows ``frames``)."""
    M, n = prob.M, prob.M.shape[1]
    if not pattern.any():
        return
    if n == 0:
        Z[frames] = np.zeros((frames.size, 0))
        solved[frames] = True
        return
    rows = _rows(pattern)
    r = rows.size
    ridge = opts["ridge"]
    Mp = M[rows]
    Ma = np.vstack([Mp, math.sqrt(ridge) * np.eye(n)]) if ridge > 0 else Mp
    U, s, Vt = np.linalg.svd(Ma, full_matrices=False)
    if not (ridge > 0 or _full_rank(s, Mp.shape)):
        return
    full = r == B.shape[1]
    # The measured rows of the pattern; the largest group of an unbounded solve with every marker is
    # computed over all frames at once (one product, no gather; the frames of the other groups are
    # overwritten by their own solve, or set to NaN as unsolved).
    everything = full and (frames.size == B.shape[0] or (largest and opts["lo"] is None))
    if everything:
        Bp, target = B, slice(None)
    else:
        Bp, target = (B[frames] if full else B[frames[:, None], rows]), frames
    # Through U^T, plus the constant parts (the offset o of the affine elimination, the ridge rows).
    const = -U[:r].T @ prob.o[rows]
    if ridge > 0:
        const += math.sqrt(ridge) * (U[r:].T @ prob.rho)
    if opts["lo"] is None:
        Z[target] = Bp @ ((U[:r] / s) @ Vt) + (const / s) @ Vt
    else:
        d = Bp @ U[:r] + const         # |A k - b|^2 = |R k - d|^2 + const, R = diag(s) Vt
        Z[target] = _box_solve(s[:, None] * Vt, d, opts["lo"], opts["hi"])
    solved[frames] = True


def _state_groups(state: np.ndarray):
    """Group rows of ``state`` (int8, values -1/0/1): yields ``(state_row, rows)``."""
    n_rows, n = state.shape
    if n <= 39:
        keys = (state.astype(np.int64) + 1) @ (3 ** np.arange(n, dtype=np.int64))
        _, first, inverse, counts = np.unique(keys, return_index=True, return_inverse=True, return_counts=True)
    else:
        _, first, inverse, counts = np.unique(state, axis=0, return_index=True, return_inverse=True,
                                              return_counts=True)
    inverse = inverse.reshape(-1)
    if len(counts) == 1:
        yield state[first[0]], np.arange(n_rows)
        return
    order = np.argsort(inverse, kind="stable")
    for u, rows in enumerate(np.split(order, np.cumsum(counts)[:-1])):
        yield state[first[u]], rows


def _box_eqp(R, d, state, lo, hi, cache: dict) -> np.ndarray:
    """Minimize ``|R x - d|^2`` with the weights of ``state`` -1 / +1 fixed at lo / hi, the others free."""
    y = np.empty_like(d)
    for st, rows in _state_groups(state):
        key = st.tobytes()
        if key not in cache:
            free = st == 0
            fixed_val = np.where(st < 0, lo, hi)[~free]
            P = np.linalg.pinv(R[:, free]) if free.any() else np.zeros((0, R.shape[0]))
            cache[key] = (free, fixed_val, P, R[:, ~free] @ fixed_val)
        free, fixed_val, P, shift = cache[key]
        block = np.empty((rows.size, d.shape[1]))
        block[:, ~free] = fixed_val
        block[:, free] = (d[rows] - shift) @ P.T
        y[rows] = block
    return y


def _box_solve(R: np.ndarray, d: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Minimize ``|R k_f - d_f|^2`` subject to ``lo <= k_f <= hi`` for every row ``d_f`` of ``d``.

    ``R`` (n, n) is nonsingular.  A primal active-set method (Nocedal & Wright, section 16.5),
    vectorized over frames: every open frame takes one step per iteration; the equality-constrained
    sub-problems are solved exactly with one pseudo-inverse per distinct set of fixed weights.
    """
    n_rows, n = d.shape
    G = R.T @ R
    gdiag = np.diag(G).copy()
    k_free = np.linalg.solve(R, d.T).T  # unconstrained solution
    out = np.clip(k_free, lo, hi)
    tol = BOX_TOL * np.maximum(1.0, np.maximum(np.where(np.isfinite(lo), np.abs(lo), 0),
                                               np.where(np.isfinite(hi), np.abs(hi), 0)))
    todo = np.flatnonzero(((k_free < lo - tol) | (k_free > hi + tol)).any(axis=1))
    if todo.size == 0:
        return out
    x = out[todo]
    state = np.where(k_free[todo] < lo - tol, -1, np.where(k_free[todo] > hi + tol, 1, 0)).astype(np.int8)
    x = np.where(state < 0, lo, np.where(state > 0, hi, x))
    dd = d[todo]
    cache: dict = {}
    for _ in range(_BOX_MAX_ITER_PER_SHAPE * (n + 1)):
        y = _box_eqp(R, dd, state, lo, hi, cache)
        free = state == 0
        below = free & (y < lo - tol)
        above = free & (y > hi + tol)
        blocked = (below | above).any(axis=1)
        # Frames whose step is blocked: go as far as the first bound and fix that weight there.
        if blocked.any():
            b = np.flatnonzero(blocked)
            p = y[b] - x[b]
            with np.errstate(divide="ignore", invalid="ignore"):
                alpha = np.where(below[b], (lo - x[b]) / p, np.where(above[b], (hi - x[b]) / p, np.inf))
            j = np.argmin(alpha, axis=1)
            a = np.clip(alpha[np.arange(b.size), j], 0.0, 1.0)
            xb = np.clip(x[b] + a[:, None] * p, lo, hi)
            hit_hi = above[b, j]
            xb[np.arange(b.size), j] = np.where(hit_hi, hi[j], lo[j])
            x[b] = xb
            state[b, j] = np.where(hit_hi, 1, -1)
        # Frames with a full step: take it, then check the multipliers of the fixed weights.
        f = np.flatnonzero(~blocked)
        done = np.zeros(x.shape[0], dtype=bool)
        if f.size:
            xf = np.clip(y[f], lo, hi)
            x[f] = xf
            g = (xf @ G - dd[f] @ R) / gdiag  # scaled gradient of |R x - d|^2 / 2
            sf = state[f]
            wrong = np.where(sf < 0, -g, np.where(sf > 0, g, 0.0))  # > 0: the fixed weight wants to move inward
            worst = np.argmax(wrong, axis=1)
            release = wrong[np.arange(f.size), worst] > tol[worst]
            state[f[release], worst[release]] = 0
            done[f[~release]] = True
        if done.any():
            out[todo[done]] = x[done]
            keep = ~done
            todo, x, state, dd = todo[keep], x[keep], state[keep], dd[keep]
        if todo.size == 0:
            return out
    log.warning("bounded solver: %d frames still open after %d active-set iterations; solving them one by one",
                todo.size, _BOX_MAX_ITER_PER_SHAPE * (n + 1))
    for row, dj in zip(todo, dd):
        out[row] = scipy.optimize.lsq_linear(R, dj, bounds=(lo, hi), method="bvls", tol=1e-14).x
    return out


def _solve_smoothed(prob: _Problem, B, present, opts) -> tuple[np.ndarray, np.ndarray]:
    """All frames at once: ``sum_f |M_f z_f - b_f|^2 + ridge |z_f - rho|^2 + w |D z|^2`` as one banded system."""
    M, n = prob.M, prob.M.shape[1]
    n_frames, m = present.shape
    solved = present.any(axis=1)
    if n == 0:
        return np.zeros((n_frames, 0)), solved
    order, w = opts["smooth_order"], opts["smooth_weight"]
    ridge = opts["ridge"]
    Mr = M.reshape(m, 3, n)
    H = np.einsum("ica,icb->iab", Mr, Mr).reshape(m, n * n)   # per-marker Gram contributions
    Q = np.einsum("ic,ica->ia", prob.o.reshape(m, 3), Mr)      # per-marker offset contributions
    pres = present.astype(np.float64)
    G = (pres @ H).reshape(n_frames, n, n)
    B0 = np.where(np.repeat(present, 3, axis=1), B, 0.0)
    rhs = B0 @ M - pres @ Q
    del B0
    if ridge > 0:
        G[:, np.arange(n), np.arange(n)] += ridge
        rhs += ridge * prob.rho
    # Lower banded storage of the (n_frames n)^2 symmetric matrix, unknowns frame-major (z[f n + j]):
    # band[d, c] = matrix[c + d, c]. The frame blocks G_f fill offsets 0..n-1, the smoothing couples
    # z[f n + j] with z[(f + e) n + j] at offset e n, e = 1..order.
    nt = n_frames * n
    band = np.zeros((order * n + 1, nt))
    for off in range(n):
        band[off].reshape(n_frames, n)[:, :n - off] = np.diagonal(G, offset=-off, axis1=1, axis2=2)
    # w D_t^T D_t of the first or second differences in time (n_frames x n_frames, half-bandwidth order)
    stencil = np.array([-1.0, 1.0]) if order == 1 else np.array([1.0, -2.0, 1.0])
    if n_frames > order:
        for e in range(order + 1):
            diag_e = np.zeros(n_frames - e)
            for a in range(order + 1 - e):
                # rows r of D (0 .. n_frames - order - 1) touch frames r + a and r + a + e
                diag_e[a:a + n_frames - order] += w * stencil[a] * stencil[a + e]
            band[e * n, :(n_frames - e) * n] += np.repeat(diag_e, n)
    try:
        chol = scipy.linalg.cholesky_banded(band, lower=True, check_finite=False)
    except np.linalg.LinAlgError:
        chol = None
    scale = band[0].max()
    if chol is None or not (chol[0] ** 2 > 1e-13 * scale).all():
        raise InputError(f"{opts['who']}: the smoothed system over all frames is singular (too few markers in "
                         f"too many frames for {n} unknown weights per frame); add ridge > 0")
    z = scipy.linalg.cho_solve_banded((chol, True), rhs.reshape(-1), check_finite=False)
    return z.reshape(n_frames, n), solved


def _prepare(basis, measured, who: str):
    basis = _check_basis(basis, who)
    measured = _check_measured(measured, basis.shape[1], who)
    A = design_matrix(basis)
    n_frames, m = measured.shape[:2]
    finite = np.isfinite(measured)
    present = finite[:, :, 0] & finite[:, :, 1]
    present &= finite[:, :, 2]
    if not present.all() and np.isinf(measured[~present]).any():
        raise InputError(f"{who}: measured holds infinite coordinates; mark missing markers with NaN")
    return basis, measured, A, measured.reshape(n_frames, 3 * m), present


def _unsolved_message(solved, present, n_shapes, opts, who) -> str:
    bad = np.flatnonzero(~solved)
    f = int(bad[0])
    count = int(present[f].sum())
    m = present.shape[1]
    why = "no marker" if count == 0 else f"{count} of {m} markers, too few or degenerate for {n_shapes} shapes"
    return (f"{who}: {bad.size} of {solved.size} frames cannot be solved (first: frame {f}, {why}); "
            "pass on_missing='nan' to flag them with NaN weights")


def solve_weights(basis, measured, *, method: str = "lstsq", bounds=None, ridge: float = 0.0, smooth: float = 0.0,
                  smooth_order: int = 2, rate_hz: float | None = None, reference=None,
                  on_missing: str = "nan") -> WeightSolution:
    """Solve the blend weights of every frame from its measured markers.

    Per frame ``f``, ``k_f`` minimizes ``|A k_f - b_f|^2`` (the rows of the markers
    present in that frame), plus the optional ridge and smoothing terms::

        sum_f |A_f k_f - b_f|^2 + ridge sum_f |k_f - reference|^2 + w sum_j |D k[:, j]|^2

    subject to the constraints of ``method``; ``D`` is the first or second
    difference over frames and ``w = smooth`` (times ``rate_hz ** (2 order - 1)``
    when ``rate_hz`` is given, see below).

    Parameters
    ----------
    basis : array_like (n_shapes, n_markers, 3)
        Marker points of the registered basis shapes, mm, in the frame of ``measured``.
    measured : array_like (n_frames, n_markers, 3)
        Measured markers, mm; NaN where missing (a marker with any NaN
        coordinate is missing).
    method : {"lstsq", "affine", "bounded", "nnls"}
        ``lstsq``: unconstrained (the paper's; weights of any sign).
        ``affine``: the weights sum to 1 (the sum-to-one constraint is
        eliminated, so it holds to rounding).  ``bounded``: ``lo <= k <= hi``
        per shape (``bounds`` required); batched primal active-set solver,
        exact to :data:`BOX_TOL`.  ``nnls``: bounds ``(0, inf)``.
    bounds : (lo, hi), optional
        For ``bounded`` only: each a number or ``n_shapes`` numbers, ``lo < hi``,
        ``-inf`` / ``inf`` for none.
    ridge : float
        Tikhonov term ``ridge |k - reference|^2`` (mm^2), with any method.  With
        ``affine`` the pull is toward the projection of ``reference`` onto the
        plane ``sum k = 1``.
    smooth : float
        Weight of the temporal penalty on the differences of each shape's
        weight over frames (``lstsq`` and ``affine`` only: with ``bounded`` or
        ``nnls`` it is refused).  The whole sequence is solved as one symmetric
        banded system of ``n_frames * n_shapes`` unknowns.
    smooth_order : {1, 2}
        First (velocity) or second (acceleration) differences.
    rate_hz : float, optional
        Frame rate.  When given, the penalty approximates ``smooth`` times the
        integral over time of the squared derivative, ``w = smooth *
        rate_hz ** (2 smooth_order - 1)``, so one ``smooth`` means the same at
        any rate; when None, ``w = smooth`` on the raw differences.
    reference : array_like (n_shapes,), optional
        The weights the ridge pulls toward; zeros by default (the neutral
        one-hot ``np.eye(n_shapes)[0]`` is a common choice).
    on_missing : {"nan", "raise"}
        What to do with a frame that cannot be solved (no marker, or without
        ridge or smoothing too few or degenerate markers for the shapes): give
        it NaN weights and ``solved = False``, or raise
        :class:`~facevis.errors.InputError`.

    Returns
    -------
    WeightSolution

    Raises
    ------
    InputError
        On a shape mismatch, a basis with no shape, NaN in the basis, invalid
        options or bounds, a singular smoothed system, or unsolvable frames
        with ``on_missing="raise"``.

    Notes
    -----
    Frames are grouped by missing-marker pattern; each group is solved with
    one SVD of its design matrix (and ridge rows), so the cost is one small
    matrix product per frame.  With smoothing, frames with too few markers
    are determined by their neighbours and count as solved; frames with no
    marker take part in the system (the smoothing bridges them) but are
    reported as NaN and unsolved.

    Examples
    --------
    >>> import numpy as np
    >>> rng = np.random.default_rng(0)
    >>> basis = rng.normal(size=(3, 6, 3))
    >>> truth = np.array([[0.5, 0.3, 0.2], [1.0, -0.5, 0.5]])
    >>> measured = np.einsum("fs,smc->fmc", truth, basis)
    >>> solution = solve_weights(basis, measured, method="affine")
    >>> np.allclose(solution.weights, truth), bool(solution.rms < 1e-9)
    (True, True)
    """
    who = "solve_weights"
    basis, measured, A, B, present = _prepare(basis, measured, who)
    opts = _options(basis.shape[0], method, bounds, ridge, smooth, smooth_order, rate_hz, reference, on_missing, who)
    K, solved = _solve_core(A, B, present, opts)
    if opts["on_missing"] == "raise" and not solved.all():
        raise InputError(_unsolved_message(solved, present, basis.shape[0], opts, who))
    res2 = _squared_residual(K, A, B)       # NaN where missing or unsolved
    rms_frame, rms_marker, rms = _rms_summaries(res2, present & solved[:, None], squared=True)
    residual = np.sqrt(res2, out=res2)
    for arr in (K, solved, residual, rms_frame, rms_marker):
        arr.flags.writeable = False
    return WeightSolution(K, solved, residual, rms_frame, rms_marker, rms, method, _settings(opts))


def _squared_residual(K: np.ndarray, A: np.ndarray, B: np.ndarray, *, chunk: int = 4096) -> np.ndarray:
    """``|A_i k_f - b_fi|^2`` per frame and marker (n_frames, m), in cache-sized chunks of frames."""
    n_frames, m = B.shape[0], B.shape[1] // 3
    At = np.ascontiguousarray(A.T)
    out = np.empty((n_frames, m))
    for start in range(0, n_frames, chunk):
        d = K[start:start + chunk] @ At
        d -= B[start:start + chunk]
        d *= d
        d = d.reshape(-1, m, 3)
        o = out[start:start + chunk]
        np.add(d[:, :, 0], d[:, :, 1], out=o)
        o += d[:, :, 2]
    return out


def _settings(opts: dict) -> dict:
    def listed(a):
        return None if a is None else [float(v) for v in a]

    return {"method": opts["method"],
            "bounds": None if opts["lo"] is None else [listed(opts["lo"]), listed(opts["hi"])],
            "ridge": opts["ridge"], "reference": listed(opts["reference"]) if opts["reference_given"] else None,
            "smooth": opts["smooth"], "smooth_order": opts["smooth_order"], "rate_hz": opts["rate_hz"],
            "on_missing": opts["on_missing"]}


def _rms(sq_sum: np.ndarray, count: np.ndarray) -> np.ndarray:
    out = np.full(np.shape(sq_sum), np.nan)
    np.sqrt(np.divide(sq_sum, count, out=out, where=count > 0), out=out, where=count > 0)
    return out


def _rms_summaries(errors: np.ndarray, valid: np.ndarray | None = None, *,
                   squared: bool = False) -> tuple[np.ndarray, np.ndarray, float]:
    """RMS of the ``valid`` (default: finite) entries of ``errors`` (n_frames, n_markers).

    Returns the RMS per frame, per marker and overall; ``squared`` when ``errors`` are squared already.
    """
    if valid is None:
        valid = np.isfinite(errors)
    sq = np.where(valid, errors, 0.0)
    if not squared:
        sq *= sq
    count = valid.astype(np.float64)
    ones_m, ones_f = np.ones(errors.shape[1]), np.ones(errors.shape[0])
    marker_sums, marker_counts = ones_f @ sq, ones_f @ count
    per_frame = _rms(sq @ ones_m, count @ ones_m)
    per_marker = _rms(marker_sums, marker_counts)
    overall = float(_rms(np.array(marker_sums.sum()), np.array(marker_counts.sum())))
    return per_frame, per_marker, overall


# --------------------------------------------------------------------------------------------
# Diagnostics
# --------------------------------------------------------------------------------------------

def condition_number(basis, markers_mask=None) -> float:
    """2-norm condition number of the design matrix ``A`` (``s_max / s_min``).

    Parameters
    ----------
    basis : array_like (n_shapes, n_markers, 3)
        Marker points of the basis shapes.
    markers_mask : array_like (n_markers,) of bool, optional
        Markers to use (True); all by default.

    Returns
    -------
    float
        ``inf`` when ``A`` has fewer rows than columns or a zero singular value.
        The error of the weights grows with it: a relative marker error
        ``e`` gives a relative weight error up to ``cond * e``.

    Examples
    --------
    >>> import numpy as np
    >>> basis = np.zeros((2, 1, 3))
    >>> basis[0, 0, 0], basis[1, 0, 1] = 1.0, 2.0      # A = [[1, 0], [0, 2], [0, 0]]
    >>> condition_number(basis)
    2.0
    """
    A = design_matrix(basis, markers_mask)
    if A.shape[0] < A.shape[1]:
        return math.inf
    s = np.linalg.svd(A, compute_uv=False)
    if s[-1] <= 0:
        return math.inf
    return float(s[0] / s[-1])


def held_out_errors(basis, measured, *, method: str = "lstsq", bounds=None, ridge: float = 0.0,
                    smooth: float = 0.0, smooth_order: int = 2, rate_hz: float | None = None,
                    reference=None) -> np.ndarray:
    """Leave-one-marker-out error: solve without marker ``i``, measure the error at marker ``i``.

    For each marker ``i`` the weights of every frame are solved with the same
    options as :func:`solve_weights` but without marker ``i`` (``n_markers``
    batched solves over all frames), and the blended marker ``i`` is compared
    with the measured one.

    Parameters
    ----------
    basis, measured, method, bounds, ridge, smooth, smooth_order, rate_hz, reference
        As for :func:`solve_weights`.

    Returns
    -------
    ndarray (n_frames, n_markers)
        3-D distance in mm; NaN where marker ``i`` is missing or the frame
        cannot be solved without it.

    Examples
    --------
    >>> import numpy as np
    >>> rng = np.random.default_rng(1)
    >>> basis = rng.normal(size=(2, 5, 3))
    >>> measured = np.einsum("fs,smc->fmc", rng.normal(size=(4, 2)), basis)
    >>> bool(np.nanmax(held_out_errors(basis, measured)) < 1e-9)
    True
    """
    who = "held_out_errors"
    basis, measured, A, B, present = _prepare(basis, measured, who)
    opts = _options(basis.shape[0], method, bounds, ridge, smooth, smooth_order, rate_hz, reference, "nan", who)
    n_frames, m = present.shape
    errors = np.full((n_frames, m), np.nan)
    for i in range(m):
        pres_i = present.copy()
        pres_i[:, i] = False
        opts["who"] = f"{who} (without marker {i})"
        K, _ = _solve_core(A, B, pres_i, opts)
        d = K @ basis[:, i, :] - measured[:, i, :]
        errors[:, i] = np.sqrt(np.einsum("fc,fc->f", d, d))
    return errors


def held_out_summary(errors) -> dict:
    """Summary of :func:`held_out_errors` (or any per-frame, per-marker error array, mm).

    Parameters
    ----------
    errors : array_like (n_frames, n_markers)
        Errors in mm, NaN where unknown.

    Returns
    -------
    dict
        ``rms``, ``mean``, ``max`` (floats over every finite error, NaN if
        none), ``n`` (the number of finite errors), ``rms_per_marker`` (list of
        floats in marker order, NaN for a marker without any) and
        ``n_per_marker`` (list of ints).

    Examples
    --------
    >>> held_out_summary([[3.0, 1.0], [4.0, float("nan")]])["rms_per_marker"]
    [3.5355339059327378, 1.0]
    """
    e = np.asarray(errors, dtype=np.float64)
    if e.ndim != 2:
        raise InputError(f"held_out_summary: errors have shape {e.shape}, expected (n_frames, n_markers)")
    valid = np.isfinite(e)
    _, per_marker, overall = _rms_summaries(e)
    n = int(valid.sum())
    return {"rms": overall, "mean": float(e[valid].mean()) if n else math.nan,
            "max": float(e[valid].max()) if n else math.nan, "n": n,
            "rms_per_marker": [float(v) for v in per_marker], "n_per_marker": [int(v) for v in valid.sum(axis=0)]}


# --------------------------------------------------------------------------------------------
# Blending and the weights CSV
# --------------------------------------------------------------------------------------------

def blend(basis_points, weights) -> np.ndarray:
    """Blend basis points with weights: ``out[f, p] = sum_j weights[f, j] basis_points[j, p]``.

    Parameters
    ----------
    basis_points : array_like (n_shapes, n_points, 3)
        Marker points or mesh points of the basis shapes (one topology).
    weights : array_like (n_frames, n_shapes) or (n_shapes,)
        Blend weights; NaN weights give NaN points.

    Returns
    -------
    ndarray (n_frames, n_points, 3), or (n_points, 3) for one weight vector.

    Examples
    --------
    >>> import numpy as np
    >>> shapes = np.stack([np.zeros((2, 3)), np.ones((2, 3))])
    >>> blend(shapes, [0.25, 0.75])[0]
    array([0.75, 0.75, 0.75])
    """
    P = np.asarray(basis_points, dtype=np.float64)
    w = np.asarray(weights, dtype=np.float64)
    if P.ndim != 3 or P.shape[2] != 3:
        raise InputError(f"blend: basis_points have shape {P.shape}, expected (n_shapes, n_points, 3)")
    if w.ndim not in (1, 2) or w.shape[-1] != P.shape[0]:
        raise InputError(f"blend: weights have shape {w.shape}, expected (n_frames, {P.shape[0]}) or "
                         f"({P.shape[0]},) for the {P.shape[0]} shapes")
    out = np.atleast_2d(w) @ P.reshape(P.shape[0], -1)
    out = out.reshape(-1, P.shape[1], 3)
    return out[0] if w.ndim == 1 else out
