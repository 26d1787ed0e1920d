"""Via-point analysis: marker trajectories as minimum-jerk splines through a few via points.

The paper's last result (after Wada & Kawato's via-point representation of
arm movements): the kinematic data are represented by 5th-order splines
through a few *via points*, with far fewer numbers and the same animation.

The model
---------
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

Extraction
----------
:func:`extract_via_points` starts from the end points (the first and last
frames with data), then repeatedly refits and inserts via points at the
frames where the error is largest: in every segment (between two via points)
whose error exceeds the tolerance, the worst half of them get a new via point
at their worst frame.  At every refit the via-point **positions** are the
least-squares best ones for the data (with the velocities and accelerations
still the minimum-jerk ones: a sparse equality-constrained least-squares
problem, solved through its KKT system with SuperLU), not the raw samples:
noise is not interpolated.  It stops when the error (``criterion="rms"``:
the RMS over every marker and frame of the 3D distance; ``"max"``: the
largest 3D distance) is within the tolerance.  ``refine=True`` then moves
the inner via-point times (scipy's ``least_squares``, each time kept
between its neighbours' midpoints) to lower the error further.  Frames
where a marker is missing (NaN) carry no weight; the spline runs through
the gap, and the reconstruction marks the gap missing again unless asked to
fill it.

Compression ratio: the finite numbers of the input (``3`` per present
marker sample) over the numbers kept (one time per via point, ``3`` per
marker and via point, ``2`` per gap).
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import FileFormatError, InputError
from .markers import MarkerData

__all__ = ["CRITERIA", "ENDS", "ViaPoints", "ViaTrack", "compress_markers", "extract_via_points",
           "fit_via_positions", "min_jerk_states", "min_jerk_trajectory", "principal_components", "read_via_points",
           "tolerance_sweep", "write_via_points"]

#: Error criteria of the extraction.
CRITERIA = ("rms", "max")
#: End conditions of the spline.
ENDS = ("natural", "rest")

FORMAT = "facevis-via-points"
#: The most frames a via-point file may ask to reconstruct (a day at 1 kHz).
MAX_FRAMES = 86_400_000
VERSION = 1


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


def _check_ends(ends: str, who: str) -> str:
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
    _check_ends(ends, who)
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
            states[free] = splu(huu).solve(rhs)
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
    seg, w = _segment_basis(t, tc)
    q = np.concatenate([flat[seg], flat[seg + 1]], axis=1)           # (k, 6, d)
    out = np.einsum("ks,ksd->kd", w, q)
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
    _check_ends(ends, who)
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


def _evaluate_columns(times, positions, t_eval, ends) -> np.ndarray:
    """Evaluate columns ``positions (n_via, d)`` whose via points may differ (NaN: not a via point of it).

    Each column runs through its own finite via points and holds its end
    values outside them; a column with none is NaN.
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


@dataclass
class ViaTrack:
    """Via points of one group of markers (all markers in joint mode, one in per-marker mode)."""

    markers: tuple[str, ...]
    times: np.ndarray                         # (n_via,)
    positions: np.ndarray                     # (n_via, n_markers_of_the_track, 3); NaN: not a via point of that
                                              # marker (outside the span of its data)

    def evaluate(self, t_eval, ends: str) -> np.ndarray:
        """Positions ``(k, n_markers, 3)`` at times ``t_eval`` (with principal components: padded scores)."""
        m = self.positions.shape[1]
        te = np.asarray(t_eval, dtype=np.float64).ravel()
        if self.times.size == 0:
            return np.full((te.size, m, 3), np.nan)
        flat = self.positions.reshape(self.times.size, m * 3)
        return _evaluate_columns(self.times, flat, te, ends).reshape(te.size, m, 3)


@dataclass
class ViaPoints:
    """Via points of a marker recording, with what reconstruction needs and the quality reached."""

    names: tuple[str, ...]
    tracks: list[ViaTrack]
    rate_hz: float
    start_time_s: float
    n_frames: int
    ends: str = "natural"
    mode: str = "joint"
    criterion: str = "rms"
    tolerance_mm: float = 0.3
    refine: bool = False
    gaps: dict = field(default_factory=dict)  # marker -> [(start_frame, length)]
    stats: dict = field(default_factory=dict)
    mean: np.ndarray | None = None            # (m, 3): with principal components, the mean posture
    components: np.ndarray | None = None      # (K, m, 3): orthonormal; the track then holds K scores per via

    def _evaluate(self, track: ViaTrack, t: np.ndarray) -> np.ndarray:
        if self.components is None:
            return track.evaluate(t, self.ends)
        k = self.components.shape[0]
        scores = _unpad(track.evaluate(t, self.ends), k)               # (n, K)
        return self.mean[None] + np.einsum("nk,kmc->nmc", scores, self.components)

    @property
    def n_via(self) -> int:
        """Via points in all (in joint mode, the shared times)."""
        return int(sum(t.times.size for t in self.tracks))

    @property
    def numbers_kept(self) -> int:
        """Times and positions stored, plus two numbers per gap."""
        if self.components is not None:
            k, m = self.components.shape[:2]
            n = sum(t.times.size * (1 + k) for t in self.tracks) + (k + 1) * 3 * m
        else:  # the times and the positions stored (a marker's via points outside its data are null)
            n = sum(t.times.size + int(np.isfinite(t.positions).all(axis=2).sum()) * 3 for t in self.tracks)
        return int(n + 2 * sum(len(g) for g in self.gaps.values()))

    def reconstruct(self, rate_hz: float | None = None, *, fill_gaps: bool = False) -> MarkerData:
        """The trajectories sampled at ``rate_hz`` (default the input's) over the input's time span.

        Frames within a gap of the input (by time) are NaN unless
        ``fill_gaps``; outside any track's span the markers hold still.
        """
        rate = float(self.rate_hz if rate_hz is None else rate_hz)
        if not (math.isfinite(rate) and rate > 0):
            raise InputError(f"reconstruction rate must be a positive number of Hz, got {rate_hz!r}")
        span = (self.n_frames - 1) / self.rate_hz
        k = int(math.floor(span * rate + 1e-9)) + 1
        if k > MAX_FRAMES:
            raise InputError(f"reconstruction at {rate:g} Hz would hold {k} frames (at most {MAX_FRAMES})")
        t = self.start_time_s + np.arange(k) / rate
        pos = np.full((k, len(self.names), 3), np.nan)
        index = {n: i for i, n in enumerate(self.names)}
        for track in self.tracks:
            cols = [index[n] for n in track.markers]
            pos[:, cols] = self._evaluate(track, t)
        if not fill_gaps:
            frame = (t - self.start_time_s) * self.rate_hz
            for name, runs in self.gaps.items():
                j = index[name]
                for start, length in runs:
                    # a frame of the output is missing when the nearest input frame was
                    pos[(frame > start - 0.5) & (frame < start + length - 0.5), j] = np.nan
        return MarkerData(pos, self.names, rate, start_time_s=self.start_time_s, units="mm",
                          source="via points")


def _group_error(recon: np.ndarray, data: np.ndarray) -> np.ndarray:
    """3D distance per frame and marker, NaN where the data are missing."""
    return np.sqrt(((recon - data) ** 2).sum(axis=-1))


def _criterion_value(err: np.ndarray, criterion: str) -> float:
    if not np.isfinite(err).any():
        return 0.0
    return float(np.sqrt(np.nanmean(err ** 2)) if criterion == "rms" else np.nanmax(err))


def _fit_track(times_frames, t, data, ends):
    """Fit positions at via frames (or times) to the data; reconstruction and error."""
    tv = np.asarray(times_frames, dtype=np.float64)
    m = data.shape[1]
    flat = data.reshape(data.shape[0], m * 3)
    pos, _ = fit_via_positions(tv, t, flat, ends=ends)
    recon = _evaluate_columns(tv, pos, t, ends).reshape(data.shape)
    return pos.reshape(tv.size, m, 3), recon, _group_error(recon, data)


def extract_via_points(t, data, *, tol: float = 0.3, criterion: str = "rms", ends: str = "natural",
                       refine: bool = False, max_via: int | None = None, batch: float = 0.5,
                       refine_nfev: int = 20):
    """Via points of one group of trajectories sharing their times (greedy insertion, least-squares positions).

    Parameters
    ----------
    t : array_like, shape (k,)
        Frame times (s), increasing.
    data : array_like, shape (k, m, 3)
        Positions (mm), NaN where missing.
    tol : float
        Error tolerance (mm).
    criterion : {"rms", "max"}
        ``"rms"``: RMS over every present sample of the 3D distance;
        ``"max"``: the largest 3D distance.
    ends : {"natural", "rest"}
    refine : bool
        After the insertion, optimize the inner via-point times, then drop
        the least needed via points one by one (re-optimizing the times
        each time) while the tolerance still holds: fewer via points for the
        same tolerance, at many times the cost.
    max_via : int, optional
        Stop inserting at this many via points (default: no limit but the frames).
    batch : float
        How many via points a round inserts (0 < batch <= 1; smaller is closer to one-at-a-time
        insertion, fewer via points, more rounds): ``"max"``: this fraction of the segments over the
        tolerance; ``"rms"``: the worst segments whose excess squared error covers this fraction of
        the excess over the tolerance.
    refine_nfev : int
        Function evaluations of each time optimization.

    Returns
    -------
    times : ndarray (n_via,)
    positions : ndarray (n_via, m, 3)
    recon : ndarray (k, m, 3)
    error : float
        The criterion's value reached.
    """
    who = "extract_via_points"
    t = np.asarray(t, dtype=np.float64).ravel()
    y = np.asarray(data, dtype=np.float64)
    if y.ndim != 3 or y.shape[0] != t.size or y.shape[2] != 3:
        raise InputError(f"{who}: data have shape {y.shape}, expected ({t.size}, m, 3)")
    if not (math.isfinite(tol) and tol > 0):
        raise InputError(f"{who}: the tolerance must be a positive number of mm, got {tol}")
    if criterion not in CRITERIA:
        raise InputError(f"{who}: unknown criterion {criterion!r}; expected one of {', '.join(CRITERIA)}")
    _check_ends(ends, who)
    if not 0 < batch <= 1:
        raise InputError(f"{who}: batch must be in (0, 1], got {batch}")
    if t.size > 1 and np.any(np.diff(t) <= 0):
        raise InputError(f"{who}: frame times must increase strictly")
    m = y.shape[1]
    frame_ok = np.isfinite(y).all(axis=2).any(axis=1)                # frames where some marker is present
    valid = np.flatnonzero(frame_ok)
    if valid.size == 0:
        return np.empty(0), np.empty((0, m, 3)), np.full_like(y, np.nan), 0.0
    if valid.size == 1 or valid[0] == valid[-1]:
        via = [int(valid[0])]
    else:
        via = [int(valid[0]), int(valid[-1])]
    limit = valid.size if max_via is None else max(len(via), int(max_via))
    while True:
        pos, recon, err = _fit_track(t[via], t, y, ends)
        value = _criterion_value(err, criterion)
        if value <= tol or len(via) >= limit:
            break
        via, grew = _insert(via, err, frame_ok, tol, criterion, batch, limit)
        if not grew:
            break                                                     # every frame with data is a via point
    times = t[via]
    if refine and len(via) > 2 and value <= tol:
        r_times, r_pos, r_recon, r_err = _prune(t, y, times, ends, tol, criterion, max_nfev=refine_nfev)
        r_value = _criterion_value(r_err, criterion)
        if r_value <= tol:  # the time optimization lowers the squared error; keep it only if it meets the criterion
            times, pos, recon, value = r_times, r_pos, r_recon, r_value
    return times, pos, recon, value


def _insert(via: list[int], err: np.ndarray, frame_ok: np.ndarray, tol: float, criterion: str, batch: float,
            limit: int) -> tuple[list[int], bool]:
    """New via points at the worst frames of the worst segments (vectorized over the segments).

    ``"max"``: every segment whose worst frame is over the tolerance is a
    candidate, the worst ``batch`` of them get a via point.  ``"rms"``: a
    segment's *excess* is its squared error beyond ``tol^2`` per sample; the
    segments with the largest excess get a via point until their excess
    covers ``batch`` of the whole excess over the tolerance, so the number
    of rounds stays about the same whatever the length of the recording.
    """
    n = err.shape[0]
    sq = np.where(np.isfinite(err), err, 0.0) ** 2
    cnt = np.isfinite(err).sum(axis=1)
    with np.errstate(invalid="ignore"):
        worst = np.where(cnt > 0, np.max(np.where(np.isfinite(err), err, -np.inf), axis=1), -np.inf)
    vv = np.asarray(via)
    seg = np.searchsorted(vv, np.arange(n), side="right") - 1           # frame -> segment (via k .. k+1)
    inner = np.ones(n, bool)
    inner[vv] = False
    inner &= frame_ok & (cnt > 0) & (seg >= 0) & (seg < vv.size - 1)
    if not inner.any():
        return via, False
    f = np.flatnonzero(inner)
    score_frame = worst[f] if criterion == "max" else sq[f].sum(axis=1)
    # the worst inner frame of every segment
    order = np.lexsort((-score_frame, seg[f]))
    first = np.concatenate([[True], seg[f][order][1:] != seg[f][order][:-1]])
    pick = f[order][first]                                            # one frame per segment, its worst
    segs = seg[pick]
    if criterion == "max":
        seg_score = worst[pick]
        cand = np.flatnonzero(seg_score > tol)
        if cand.size == 0:
            # the worst frames are via points themselves (least-squares positions do not pass through the
            # samples): refine the segments on either side of those
            bad = np.flatnonzero(worst[vv] > tol)
            near = np.isin(segs, np.concatenate([bad - 1, bad]))
            cand = np.flatnonzero(near)
            if cand.size == 0:
                return via, False
            seg_score = np.where(near, worst[pick], -np.inf)
        cand = cand[np.argsort(-seg_score[cand])]
        n_new = int(math.ceil(batch * cand.size))
    else:
        seg_sse = np.bincount(seg[f], weights=sq[f].sum(axis=1), minlength=vv.size)
        seg_n = np.bincount(seg[f], weights=cnt[f], minlength=vv.size)
        excess_seg = seg_sse[segs] - tol * tol * seg_n[segs]
        total_excess = sq[frame_ok].sum() - tol * tol * cnt[frame_ok].sum()
        cand = np.flatnonzero(excess_seg > 0)
        if cand.size == 0:  # over the tolerance overall while no segment is: the segments with the most error
            cand = np.arange(segs.size)
            excess_seg = seg_sse[segs]
        cand = cand[np.argsort(-excess_seg[cand])]
        n_new = int(np.searchsorted(np.cumsum(excess_seg[cand]), batch * total_excess)) + 1
    n_new = max(1, min(n_new, cand.size, limit - len(via)))
    if n_new <= 0:
        return via, False
    return sorted(set(via) | {int(j) for j in pick[cand[:n_new]]}), True


def _refine_times(t, y, times, ends, *, max_nfev: int = 20):
    """Move the inner via-point times (each between its neighbours' midpoints) to lower the squared error.

    scipy's ``least_squares`` (trust region, finite differences) over the
    time offsets in frames; the Jacobian is taken as banded (a time acts on
    the frames of the four segments on either side), so one Jacobian costs
    about nine fits whatever the number of via points.
    """
    from scipy.optimize import least_squares
    from scipy.sparse import lil_matrix

    present = np.isfinite(y).all(axis=2)
    n = times.size
    frame = 1.0 / (t[1] - t[0]) if t.size > 1 else 1.0
    lo = (0.5 * (times[:-2] + times[1:-1]) - times[1:-1]) * frame + 1e-3
    hi = (0.5 * (times[1:-1] + times[2:]) - times[1:-1]) * frame - 1e-3

    def with_offsets(x):
        return np.concatenate([[times[0]], times[1:-1] + x / frame, [times[-1]]])

    def residual(x):
        _, recon, _ = _fit_track(with_offsets(x), t, y, ends)
        return (recon - y)[present].ravel()

    per_frame = present.sum(axis=1) * 3
    start_row = np.concatenate([[0], np.cumsum(per_frame)])
    sparsity = lil_matrix((int(start_row[-1]), n - 2), dtype=np.int8)
    for k in range(n - 2):
        a = np.searchsorted(t, times[max(0, k + 1 - 4)])
        b = np.searchsorted(t, times[min(n - 1, k + 1 + 4)], side="right")
        sparsity[int(start_row[a]):int(start_row[b]), k] = 1
    sol = least_squares(residual, np.zeros(n - 2), bounds=(lo, hi), jac_sparsity=sparsity, diff_step=1e-3,
                        max_nfev=max_nfev, method="trf")
    tv = with_offsets(sol.x)
    pos, recon, err = _fit_track(tv, t, y, ends)
    return tv, pos, recon, err


def _prune(t, y, times, ends, tol, criterion, max_nfev):
    """Drop via points while the refined trajectory still meets the tolerance (the weakest one first)."""
    unrefined = (times, *_fit_track(times, t, y, ends))
    times, pos, recon, err = _refine_times(t, y, times, ends, max_nfev=max_nfev)
    if _criterion_value(err, criterion) > tol:
        return unrefined
    best = (times, pos, recon, err)
    failures = 0
    while times.size > 2 and failures < 3:
        # the inner via point whose two segments fit best is the one least needed
        per = np.nansum(err ** 2, axis=1)
        seg = np.clip(np.searchsorted(times, t, side="right") - 1, 0, times.size - 2)
        seg_err = np.bincount(seg, weights=np.nan_to_num(per), minlength=times.size - 1)
        local = seg_err[:-1] + seg_err[1:]
        order = np.argsort(local)
        k = 1 + int(order[min(failures, order.size - 1)])
        trial = np.delete(times, k)
        tv, p2, r2, e2 = _refine_times(t, y, trial, ends, max_nfev=max_nfev) if trial.size > 2 else \
            (trial, *_fit_track(trial, t, y, ends))
        if _criterion_value(e2, criterion) <= tol:
            times, pos, recon, err = tv, p2, r2, e2
            best = (times, pos, recon, err)
            failures = 0
        else:
            failures += 1
    return best


def _pad(scores: np.ndarray) -> np.ndarray:
    """Scores (n, K) as pseudo-markers (n, ceil(K / 3), 3), zero-padded, for the 3D-distance machinery."""
    n, k = scores.shape
    out = np.zeros((n, 3 * math.ceil(k / 3)))
    out[:, :k] = scores
    out[~np.isfinite(scores).all(axis=1)] = np.nan
    return out.reshape(n, -1, 3)


def _unpad(pseudo: np.ndarray, k: int) -> np.ndarray:
    return pseudo.reshape(pseudo.shape[0], -1)[:, :k]


def principal_components(y: np.ndarray, n_components=None, *, tol: float | None = None):
    """Principal components of marker trajectories ``(n, m, 3)`` (frames with every marker present).

    Returns ``mean (m, 3)``, ``components (K, m, 3)`` (orthonormal over the
    ``3 m`` coordinates), ``scores (n, K)`` (least squares on the present
    coordinates of each frame; NaN for a frame with none) and the RMS (3D,
    per marker sample) of what the K components leave out.  ``n_components``
    ``None`` takes the fewest components leaving at most ``tol / 2``.
    """
    n, m, _ = y.shape
    flat = y.reshape(n, 3 * m)
    alive = np.isfinite(flat).any(axis=0)                             # coordinates of markers ever seen
    full = np.isfinite(flat[:, alive]).all(axis=1)
    if full.sum() < 2:
        raise InputError("principal components: fewer than two frames have every (ever seen) marker; "
                         "use joint or per-marker mode")
    flat = np.where(alive[None, :], flat, 0.0)                        # a marker never seen: zero, reset below
    mean = flat[full].mean(axis=0)
    _, sv, vt = np.linalg.svd(flat[full] - mean, full_matrices=False)
    # truncation error per marker sample (3D RMS) with k components, on the complete frames
    tail = np.concatenate([np.cumsum((sv ** 2)[::-1])[::-1], [0.0]])
    trunc = np.sqrt(tail / (full.sum() * m))
    if n_components is None:
        if tol is None:
            raise InputError("principal components: give their number or a tolerance")
        n_components = int(np.argmax(trunc <= 0.5 * tol)) if np.any(trunc <= 0.5 * tol) else vt.shape[0]
        n_components = max(1, n_components)
    k = int(n_components)
    if not 1 <= k <= vt.shape[0]:
        raise InputError(f"principal components: {k} asked for, 1..{vt.shape[0]} available")
    basis = vt[:k]                                                    # (K, 3m)
    scores = np.full((n, k), np.nan)
    scores[full] = (flat[full] - mean) @ basis.T
    for i in np.flatnonzero(~full):
        ok = np.isfinite(flat[i]) & alive
        if ok.any():  # least squares on what the frame has (minimum norm when it has fewer than K numbers)
            scores[i] = np.linalg.lstsq(basis[:, ok].T, flat[i, ok] - mean[ok], rcond=None)[0]
    mean = np.where(alive, mean, np.nan)
    basis = np.where(alive[None, :], basis, 0.0)
    return mean.reshape(m, 3), basis.reshape(k, m, 3), scores, float(trunc[k])


def compress_markers(markers: MarkerData, *, tol: float = 0.3, criterion: str = "rms", joint: bool = True,
                     ends: str = "natural", refine: bool = False, components=None,
                     show_progress=None) -> ViaPoints:
    """Compress a recording's trajectories to via points (see the module docstring).

    Parameters
    ----------
    markers : MarkerData
    tol : float
        Tolerance (mm) of the error ``criterion``.  In joint mode it holds
        for all markers together, per marker otherwise.
    criterion : {"rms", "max"}
    joint : bool
        One set of via-point times for all markers (True) or one per marker.
    ends : {"natural", "rest"}
    refine : bool
        Optimize the via-point times after the insertion and drop the least
        needed via points (see :func:`extract_via_points`).
    components : int or "auto", optional
        Joint mode in a principal-component space: the trajectories are
        first reduced to ``K`` principal components (``"auto"``: the fewest
        that leave at most half the tolerance), and the via points carry
        ``K`` scores instead of ``3 m`` coordinates; the mean posture and the
        components are kept too (and counted).  The face has few degrees
        of freedom, so this keeps far fewer numbers.  RMS criterion only.

    Returns
    -------
    ViaPoints
        With ``stats``: ``ratio``, ``rms_mm``, ``max_mm``, ``n_via``,
        ``numbers_in``, ``numbers_kept`` and per-marker RMS and max errors.
    """
    from ._progress import progress

    t = markers.times
    y = np.asarray(markers.positions)
    gaps = {n: [list(r) for r in runs] for n, runs in markers.gaps().items() if runs}
    common = {"ends": ends, "criterion": criterion, "tolerance_mm": float(tol), "refine": refine, "gaps": gaps}
    if components is not None:
        if not joint:
            raise InputError("compress: principal components go with joint mode (one set of via-point times)")
        if criterion != "rms":
            raise InputError("compress: principal components go with the rms criterion")
        k = None if components == "auto" else int(components)
        mean, comps, scores, trunc = principal_components(y, k, tol=tol)
        k = comps.shape[0]
        m = markers.n_markers
        # marker-space MSE per marker sample = truncation MSE + (score-space squared error) / m, and the
        # pseudo-markers' MSE is the score-space squared error / (number of pseudo-markers)
        n_pseudo = math.ceil(k / 3)
        budget = tol * tol - trunc * trunc
        if budget <= 0:
            raise InputError(f"compress: {k} components alone leave {trunc:.3f} mm RMS, over the tolerance {tol:g} mm")
        tol_scores = math.sqrt(budget * m / n_pseudo)
        for _ in range(4):                                            # gaps make the split approximate: tighten
            times, pos, _, _ = extract_via_points(t, _pad(scores), tol=tol_scores, criterion="rms", ends=ends,
                                                  refine=refine)
            via = ViaPoints(markers.names, [ViaTrack(tuple(markers.names), times, pos)], markers.rate_hz,
                            markers.start_time_s, markers.n_frames, mode="joint", mean=mean, components=comps,
                            **common)
            recon = via._evaluate(via.tracks[0], t)
            via.stats = _stats(via, y, recon)
            if via.stats["rms_mm"] <= tol:
                break
            tol_scores *= 0.9 * tol / via.stats["rms_mm"]
        via.stats["components"] = k
        via.stats["truncation_rms_mm"] = trunc
        return _checked(via, tol, criterion)
    groups = [list(range(markers.n_markers))] if joint else [[j] for j in range(markers.n_markers)]
    tracks = []
    recon = np.full_like(y, np.nan)
    for g in progress(groups, desc="via points", enable=show_progress):
        times, pos, rec, _ = extract_via_points(t, y[:, g], tol=tol, criterion=criterion, ends=ends, refine=refine)
        tracks.append(ViaTrack(tuple(markers.names[j] for j in g), times, pos))
        recon[:, g] = rec
    via = ViaPoints(markers.names, tracks, markers.rate_hz, markers.start_time_s, markers.n_frames,
                    mode="joint" if joint else "per-marker", **common)
    via.stats = _stats(via, y, recon)
    return _checked(via, tol, criterion)


def _checked(via: ViaPoints, tol: float, criterion: str) -> ViaPoints:
    """Record (and warn) whether the tolerance was met: it may not be when frames lack the data to fit."""
    import logging

    value = via.stats["rms_mm"] if criterion == "rms" else via.stats["max_mm"]
    via.stats["tolerance_met"] = bool(value <= tol * (1 + 1e-9))
    if not via.stats["tolerance_met"]:
        logging.getLogger("facevis").warning("via points: the %s error %.3f mm is over the tolerance %g mm "
                                             "(every frame with data is a via point, or principal components "
                                             "cannot follow frames with few markers)", criterion, value, tol)
    return via


def _stats(via: ViaPoints, y: np.ndarray, recon: np.ndarray) -> dict:
    err = _group_error(recon, y)
    numbers_in = int(np.isfinite(y).all(axis=2).sum() * 3)
    kept = via.numbers_kept
    per_marker = {}
    for j, name in enumerate(via.names):
        e = err[:, j]
        f = e[np.isfinite(e)]
        per_marker[name] = {"rms_mm": float(np.sqrt(np.mean(f ** 2))) if f.size else None,
                            "max_mm": float(f.max()) if f.size else None,
                            "n_via": int(next(tr.times.size for tr in via.tracks if name in tr.markers))}
    f = err[np.isfinite(err)]
    return {"ratio": numbers_in / kept if kept else None, "rms_mm": float(np.sqrt(np.mean(f ** 2))) if f.size else 0.0,
            "max_mm": float(f.max()) if f.size else 0.0, "n_via": via.n_via, "numbers_in": numbers_in,
            "numbers_kept": kept, "per_marker": per_marker}


def tolerance_sweep(markers: MarkerData, tolerances, *, criterion: str = "rms", joint: bool = True,
                    ends: str = "natural", components=None, show_progress=None) -> list[dict]:
    """Compression ratio and errors over a range of tolerances (one row per tolerance)."""
    from ._progress import progress

    rows = []
    for tol in progress(list(tolerances), desc="tolerance sweep", enable=show_progress):
        s = compress_markers(markers, tol=float(tol), criterion=criterion, joint=joint, ends=ends,
                             components=components).stats
        rows.append({"tol_mm": float(tol), **{k: s[k] for k in ("ratio", "rms_mm", "max_mm", "n_via",
                                                                 "numbers_kept")}})
    return rows


def _json_positions(a: np.ndarray):
    return [[None if not np.all(np.isfinite(p)) else [float(v) for v in p] for p in row] for row in a]


def _track_json(via: ViaPoints, tr: ViaTrack) -> dict:
    out = {"markers": list(tr.markers), "times_s": [float(v) for v in tr.times]}
    if via.components is None:
        out["positions_mm"] = _json_positions(tr.positions)
    else:
        out["scores"] = [[float(v) for v in row] for row in _unpad(tr.positions, via.components.shape[0])]
    return out


def write_via_points(via: ViaPoints, path: str | os.PathLike) -> Path:
    """Write via points as JSON (atomically); see ``docs/via_points.rst`` for the format."""
    from ._atomic import atomic_path

    doc = {
        "format": FORMAT, "version": VERSION, "model": "minimum-jerk quintic spline",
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
            "mean_mm": [[float(c) for c in p] for p in via.mean],
            "components": [[[float(c) for c in p] for p in comp] for comp in via.components]}
    path = Path(path)
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(doc, indent=1, allow_nan=False) + "\n")
    return path


def read_via_points(path: str | os.PathLike) -> ViaPoints:
    """Read a via-point JSON file written by :func:`write_via_points`.

    Raises
    ------
    FileFormatError
        Not such a file, or a damaged one (named field).
    """
    path = Path(path)
    try:
        doc = json.loads(path.read_text())
    except FileNotFoundError:
        raise InputError(f"{path}: no such file") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise FileFormatError(path, f"not a via-point JSON file ({exc})") from None
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise FileFormatError(path, f"not a via-point file (no \"format\": \"{FORMAT}\")")
    if doc.get("version") != VERSION:
        raise FileFormatError(path, f"via-point format version {doc.get('version')!r}; this facevis reads {VERSION}")
    try:
        names = tuple(str(n) for n in doc["markers"])
        pcs = doc.get("principal_components")
        mean = comps = None
        if pcs is not None:
            mean = np.asarray(pcs["mean_mm"], dtype=np.float64).reshape(len(names), 3)
            comps = np.asarray(pcs["components"], dtype=np.float64).reshape(int(pcs["n"]), len(names), 3)
        tracks = []
        for i, tr in enumerate(doc["tracks"]):
            ms = tuple(str(n) for n in tr["markers"])
            times = np.asarray(tr["times_s"], dtype=np.float64)
            if comps is None:
                pos = np.array([[p if p is not None else [np.nan] * 3 for p in row] for row in tr["positions_mm"]],
                               dtype=np.float64).reshape(times.size, len(ms), 3)
            else:
                pos = _pad(np.asarray(tr["scores"], dtype=np.float64).reshape(times.size, comps.shape[0]))
            if times.size > 1 and np.any(np.diff(times) <= 0):
                raise ValueError(f"track {i}: times do not increase")
            unknown = [n for n in ms if n not in names]
            if unknown:
                raise ValueError(f"track {i}: markers {unknown} are not among 'markers'")
            tracks.append(ViaTrack(ms, times, pos))
        via = ViaPoints(names, tracks, float(doc["rate_hz"]), float(doc["start_time_s"]), int(doc["n_frames"]),
                        ends=_check_ends(doc["ends"], str(path)), mode=str(doc["mode"]),
                        criterion=str(doc["criterion"]), tolerance_mm=float(doc["tolerance_mm"]),
                        refine=bool(doc.get("refine", False)),
                        gaps={str(k): [(int(a), int(b)) for a, b in v] for k, v in dict(doc.get("gaps", {})).items()},
                        stats=dict(doc.get("stats", {})), mean=mean, components=comps)
    except (KeyError, TypeError, ValueError) as exc:
        raise FileFormatError(path, f"damaged via-point file ({type(exc).__name__}: {exc})") from None
    if not (math.isfinite(via.rate_hz) and via.rate_hz > 0 and 1 <= via.n_frames <= MAX_FRAMES):
        raise FileFormatError(path, f"rate_hz must be positive and n_frames within 1..{MAX_FRAMES}")
    if via.mode not in ("joint", "per-marker") or via.criterion not in CRITERIA:
        raise FileFormatError(path, f"mode {via.mode!r} or criterion {via.criterion!r} unknown")
    unknown = [k for k in via.gaps if k not in names]
    if unknown:
        raise FileFormatError(path, f"gaps of markers {unknown} that are not among 'markers'")
    covered = [n for tr in via.tracks for n in tr.markers]
    if sorted(covered) != sorted(names):
        raise FileFormatError(path, "every marker must belong to exactly one track")
    return via
