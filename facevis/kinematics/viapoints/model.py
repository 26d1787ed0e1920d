"""The minimum-jerk model of via-point trajectories: quintic splines of least jerk through via points.

Between two via points ``(t_k, p_k)`` and ``(t_k+1, p_k+1)`` the trajectory
is the quintic with given position, velocity and acceleration at both ends
(quintic Hermite interpolation), so position, velocity and acceleration are
continuous everywhere.  The velocities and accelerations at the via points
are not guessed: they are the ones that **minimize the squared jerk**
``sum_k integral |x'''(t)|^2 dt`` of the whole trajectory (Flash & Hogan's
minimum-jerk criterion), one banded linear system for all dimensions.  At
the optimum jerk and snap are continuous too (the 5th derivative jumps at
the via points): the trajectory is the minimum-jerk path through the via
points.  End conditions: ``ends="natural"`` leaves the end velocities and
accelerations free (optimal; with only two via points, where every
parabola has zero jerk, the straight line), ``ends="rest"`` sets them to zero (the
classic point-to-point movement; two via points then give Flash and
Hogan's ``p0 + (p1 - p0)(10 s^3 - 15 s^4 + 6 s^5)``).  The trajectory is
multi-dimensional: one marker in 3D, or all markers together with shared
via-point times.

Per segment, with duration ``T``, ``s = (t - t_k) / T`` and the scaled end
states ``q = (p_k, T v_k, T^2 a_k, p_k+1, T v_k+1, T^2 a_k+1)``, the
trajectory is ``x(t) = [1, s, ..., s^5] M q`` (``M`` the 6 x 6 quintic
Hermite matrix) and its jerk cost ``q^T M^T K M q / T^5`` (``K`` the Gram
matrix of the third derivatives of the monomials); summing the segments gives
a quadratic form in all states with bandwidth 5.

:func:`fit_via_positions` chooses the via-point positions that fit samples
best (least squares), the velocities and accelerations staying the
minimum-jerk ones; :func:`min_jerk_columns` evaluates columns whose via
points differ.
"""

from __future__ import annotations

import math

import numpy as np

from facevis.errors import InputError

__all__ = ["ENDS", "check_ends", "fit_via_positions", "min_jerk_columns", "min_jerk_states", "min_jerk_trajectory"]

#: End conditions of the spline.
ENDS = ("natural", "rest")
#: Evaluation times per block (bounds the memory of the evaluation whatever their number).
_EVAL_BLOCK_VALUES = 1 << 21


def _hermite_matrix() -> np.ndarray:
    """M (6 x 6): monomial coefficients c = M q of the quintic with end states q on [0, 1]."""
    a = np.zeros((6, 6))
    for s, row0 in ((0.0, 0), (1.0, 3)):
        for d in range(3):  # value, first, second derivative at s
            for i in range(6):
                if i >= d:
                    a[row0 + d, i] = math.factorial(i) / math.factorial(i - d) * s ** (i - d)
    return np.linalg.inv(a)


def _jerk_gram() -> np.ndarray:
    """K (6 x 6): integral over [0, 1] of the products of the third derivatives of the monomials."""
    k = np.zeros((6, 6))
    for i in range(3, 6):
        for j in range(3, 6):
            ci = math.factorial(i) / math.factorial(i - 3)
            cj = math.factorial(j) / math.factorial(j - 3)
            k[i, j] = ci * cj / (i - 3 + j - 3 + 1)
    return k


_M = _hermite_matrix()
_Q1 = _M.T @ _jerk_gram() @ _M


def _check_times(times, who: str) -> np.ndarray:
    t = np.asarray(times, dtype=np.float64).ravel()
    if t.size == 0:
        raise InputError(f"{who}: no via points")
    if not np.all(np.isfinite(t)):
        raise InputError(f"{who}: via-point times must be finite")
    if np.any(np.diff(t) <= 0):
        raise InputError(f"{who}: via-point times must increase strictly")
    return t


def check_ends(ends: str, who: str) -> str:
    """``ends`` if it is one of :data:`ENDS`, else an :class:`~facevis.errors.InputError` naming ``who``.

    Examples
    --------
    >>> check_ends("rest", "compress")
    'rest'
    """
    if ends not in ENDS:
        raise InputError(f"{who}: unknown end condition {ends!r}; expected one of {', '.join(ENDS)}")
    return ends


def _jerk_system(times: np.ndarray):
    """The global jerk cost as a sparse (3n x 3n) matrix over the states (p_0, v_0, a_0, p_1, ...)."""
    from scipy.sparse import coo_matrix

    n = times.size
    T = np.diff(times)
    scale = np.stack([np.ones_like(T), T, T * T, np.ones_like(T), T, T * T], axis=1)  # (n-1, 6)
    blocks = _Q1[None] * scale[:, :, None] * scale[:, None, :] / T[:, None, None] ** 5
    idx = 3 * np.arange(n - 1)[:, None] + np.arange(6)[None, :]
    rows = np.broadcast_to(idx[:, :, None], blocks.shape).ravel()
    cols = np.broadcast_to(idx[:, None, :], blocks.shape).ravel()
    return coo_matrix((blocks.ravel(), (rows, cols)), shape=(3 * n, 3 * n)).tocsr()


def _free_and_fixed(n: int, ends: str):
    """Indices of the positions, of the free velocity/acceleration states and of the fixed ones."""
    pos = 3 * np.arange(n)
    va = np.setdiff1d(np.arange(3 * n), pos)
    if ends == "rest" and n >= 2:
        fixed = np.array([1, 2, 3 * (n - 1) + 1, 3 * (n - 1) + 2])
    elif n == 2:
        # natural ends through two points: every quadratic has zero jerk; take the one with zero
        # acceleration, the straight line at constant velocity
        fixed = np.array([2, 5])
    else:
        fixed = np.empty(0, dtype=np.int64)
    free = np.setdiff1d(va, fixed)
    return pos, free, fixed


def min_jerk_states(times, positions, *, ends: str = "natural") -> np.ndarray:
    """Velocities and accelerations at the via points of the minimum-jerk trajectory through them.

    Parameters
    ----------
    times : array_like, shape (n,)
        Via-point times (s), strictly increasing.
    positions : array_like, shape (n, ...)
        Via-point positions (any trailing shape: one marker ``(n, 3)``, all
        markers ``(n, m, 3)``).
    ends : {"natural", "rest"}

    Returns
    -------
    ndarray, shape (n, 3, ...)
        ``[:, 0]`` the positions, ``[:, 1]`` the velocities, ``[:, 2]`` the
        accelerations.
    """
    from scipy.sparse.linalg import splu

    who = "min_jerk_states"
    t = _check_times(times, who)
    check_ends(ends, who)
    p = np.asarray(positions, dtype=np.float64)
    if p.shape[:1] != (t.size,):
        raise InputError(f"{who}: {p.shape[0] if p.ndim else 0} positions for {t.size} via-point times")
    if not np.all(np.isfinite(p)):
        raise InputError(f"{who}: via-point positions must be finite")
    n = t.size
    tail = p.shape[1:]
    y = p.reshape(n, -1)
    states = np.zeros((3 * n, y.shape[1]))
    states[0::3] = y
    if n >= 2:
        H = _jerk_system(t)
        pos, free, _ = _free_and_fixed(n, ends)
        if free.size:
            huu = H[free][:, free].tocsc()
            rhs = -(H[free][:, pos] @ y)
            try:
                states[free] = splu(huu).solve(rhs)
            except RuntimeError as exc:  # exactly singular: via-point times too unevenly spaced for float64
                raise InputError(f"{who}: the via-point times give no solvable spline ({exc})") from None
    return states.reshape((n, 3) + tail)


def _segment_basis(times: np.ndarray, t_eval: np.ndarray):
    """Per evaluation time: its segment, and the 6 weights of the segment's states (unscaled units)."""
    seg = np.clip(np.searchsorted(times, t_eval, side="right") - 1, 0, times.size - 2)
    T = times[seg + 1] - times[seg]
    s = (t_eval - times[seg]) / T
    powers = s[:, None] ** np.arange(6)[None, :]
    w = powers @ _M                                                   # weights of the scaled states
    scale = np.stack([np.ones_like(T), T, T * T, np.ones_like(T), T, T * T], axis=1)
    return seg, w * scale


def min_jerk_trajectory(times, positions, t_eval, *, ends: str = "natural", states=None) -> np.ndarray:
    """Evaluate the minimum-jerk trajectory through via points at times ``t_eval``.

    Parameters
    ----------
    times : array_like, shape (n,)
    positions : array_like, shape (n, ...)
    t_eval : array_like, shape (k,)
        Times to evaluate; before the first via point the trajectory holds
        the first position, after the last the last one.
    ends : {"natural", "rest"}
    states : ndarray, optional
        The output of :func:`min_jerk_states` (saves solving again).

    Returns
    -------
    ndarray, shape (k, ...)

    Examples
    --------
    >>> import numpy as np
    >>> x = min_jerk_trajectory([0.0, 1.0], [[0.0], [1.0]], [0.0, 0.5, 1.0], ends="rest")
    >>> np.round(x.ravel(), 12)
    array([0. , 0.5, 1. ])
    """
    t = _check_times(times, "min_jerk_trajectory")
    p = np.asarray(positions, dtype=np.float64)
    te = np.asarray(t_eval, dtype=np.float64).ravel()
    if states is None:
        states = min_jerk_states(t, p, ends=ends)
    n = t.size
    tail = p.shape[1:]
    flat = states.reshape(n, 3, -1)
    if n == 1:
        return np.broadcast_to(flat[0, 0], (te.size, flat.shape[2])).reshape((te.size,) + tail).copy()
    tc = np.clip(te, t[0], t[-1])
    d = flat.shape[2]
    out = np.empty((te.size, d))
    block = max(1024, _EVAL_BLOCK_VALUES // (6 * max(d, 1)))         # the (k, 6, d) stack is made in blocks
    for a in range(0, te.size, block):
        seg, w = _segment_basis(t, tc[a:a + block])
        q = np.concatenate([flat[seg], flat[seg + 1]], axis=1)       # (k, 6, d)
        out[a:a + block] = np.einsum("ks,ksd->kd", w, q)
    return out.reshape((te.size,) + tail)


def fit_via_positions(times, t_data, data, *, ends: str = "natural"):
    """The via-point positions whose minimum-jerk trajectory fits ``data`` best (least squares).

    The velocities and accelerations stay the minimum-jerk ones of the
    positions, so the result is a minimum-jerk trajectory through via points;
    only where the via points sit is chosen for the data.  Solved as one
    sparse KKT system (SuperLU), for all dimensions with the same missing
    pattern at once.

    Parameters
    ----------
    times : array_like, shape (n,)
        Via-point times; the data must cover each segment (with a sample in
        it or at its ends).
    t_data : array_like, shape (k,)
    data : array_like, shape (k, d)
        Samples; NaN entries carry no weight (per column).
    ends : {"natural", "rest"}

    Returns
    -------
    positions : ndarray, shape (n, d)
        NaN where a via point lies outside the span of a column's data (the
        column holds its end values there, :func:`min_jerk_trajectory`
        clips), and for a column with no data.  A column whose samples do
        not pin at least two via points is one held value (its mean).
    states : ndarray, shape (n, 3, d)
    """
    who = "fit_via_positions"
    t = _check_times(times, who)
    check_ends(ends, who)
    td = np.asarray(t_data, dtype=np.float64).ravel()
    y = np.asarray(data, dtype=np.float64)
    if y.ndim != 2 or y.shape[0] != td.size:
        raise InputError(f"{who}: data have shape {y.shape}, expected ({td.size}, d)")
    n, d = t.size, y.shape[1]
    states = np.full((n, 3, d), np.nan)
    present = np.isfinite(y)
    groups: dict[bytes, list[int]] = {}
    for j in range(d):
        groups.setdefault(np.packbits(present[:, j]).tobytes(), []).append(j)
    for js in groups.values():
        rows = present[:, js[0]]
        if not rows.any():
            continue                                                  # no data: no via point for these columns
        tr, yr = td[rows], y[rows][:, js]
        # the via points of these columns: those within the span of their data (outside it the
        # trajectory holds its end values instead of running on as a free parabola)
        eps = 1e-9 * max(1.0, float(np.abs(t).max()))
        sub = np.flatnonzero((t >= tr.min() - eps) & (t <= tr.max() + eps))
        if sub.size == 0:
            sub = np.array([int(np.argmin(np.abs(t - 0.5 * (tr.min() + tr.max()))))])
        if sub.size >= 2 and np.unique(tr).size >= 2:
            try:
                z = _fit_subset(t[sub], tr, yr, ends)
                states[np.ix_(sub, [0, 1, 2], js)] = z
                continue
            except _Singular:
                pass                                                  # too few samples: hold the mean
        k = sub[np.argmin(np.abs(t[sub] - 0.5 * (tr.min() + tr.max())))]
        states[k, 0, js] = yr.mean(axis=0)
        states[k, 1:, js] = 0.0
    return states[:, 0].copy(), states


class _Singular(Exception):
    pass


def _fit_subset(t, td, y, ends) -> np.ndarray:
    """Least-squares via positions at times ``t`` for samples ``y (k, d)`` at ``td`` (no NaN): states (n, 3, d).

    Samples outside ``[t[0], t[-1]]`` are fitted by the held end value.
    """
    from scipy.sparse import bmat, coo_matrix
    from scipy.sparse.linalg import splu

    n = t.size
    H = _jerk_system(t)
    pos, free, fixed = _free_and_fixed(n, ends)
    keep = np.setdiff1d(np.arange(3 * n), fixed)                      # the unknowns
    where = np.full(3 * n, -1)
    where[keep] = np.arange(keep.size)
    seg, w = _segment_basis(t, np.clip(td, t[0], t[-1]))
    cols = 3 * seg[:, None] + np.arange(6)[None, :]
    cr = where[cols]
    ok = (cr >= 0) & (np.abs(w) > 0)
    r = np.broadcast_to(np.arange(td.size)[:, None], cr.shape)
    E = coo_matrix((w[ok], (r[ok], cr[ok])), shape=(td.size, keep.size)).tocsr()
    A = (E.T @ E).tocsr()
    # a via point with no sample in its two segments (inside a gap) has no data to fit: its position
    # is then chosen like the velocities and accelerations, for the least jerk
    seen = np.zeros(keep.size, bool)
    seen[np.unique(cr[ok & (np.abs(w) > 1e-12)])] = True
    blind = pos[~seen[where[pos]]]
    cg = H[np.concatenate([free, blind])][:, keep]
    kkt = bmat([[A, cg.T], [cg, None]], format="csc")
    rhs = np.zeros((kkt.shape[0], y.shape[1]))
    rhs[:keep.size] = E.T @ y
    try:
        sol = splu(kkt).solve(rhs)
    except RuntimeError as exc:  # singular: the samples do not pin every via point
        raise _Singular(str(exc)) from None
    if not np.all(np.isfinite(sol)):
        raise _Singular("non-finite solution")
    z = np.zeros((3 * n, y.shape[1]))
    z[keep] = sol[:keep.size]
    return z.reshape(n, 3, y.shape[1])


def min_jerk_columns(times, positions, t_eval, ends: str) -> np.ndarray:
    """Evaluate columns ``positions (n_via, d)`` whose via points may differ (NaN: not a via point of it).

    Each column runs through its own finite via points and holds its end
    values outside them; a column with none is NaN.

    Parameters
    ----------
    times : ndarray, shape (n_via,)
        Via-point times, strictly increasing.
    positions : array_like, shape (n_via, d)
        One column per dimension; NaN where a via point is not one of that column.
    t_eval : array_like, shape (k,)
    ends : {"natural", "rest"}

    Returns
    -------
    ndarray, shape (k, d)

    Examples
    --------
    >>> import numpy as np
    >>> min_jerk_columns(np.array([0.0, 1.0, 2.0]), [[0.0, np.nan], [1.0, 5.0], [2.0, 5.0]], [0.5, 1.5], "natural")
    array([[0.5, 5. ],
           [1.5, 5. ]])
    """
    te = np.asarray(t_eval, dtype=np.float64).ravel()
    pos = np.asarray(positions, dtype=np.float64)
    out = np.full((te.size, pos.shape[1]), np.nan)
    groups: dict[bytes, list[int]] = {}
    for j in range(pos.shape[1]):
        groups.setdefault(np.packbits(np.isfinite(pos[:, j])).tobytes(), []).append(j)
    for js in groups.values():
        sub = np.flatnonzero(np.isfinite(pos[:, js[0]]))
        if sub.size:
            out[:, js] = min_jerk_trajectory(times[sub], pos[np.ix_(sub, js)], te, ends=ends)
    return out
