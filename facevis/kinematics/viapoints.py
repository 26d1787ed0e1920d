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

from facevis.errors import FileFormatError, InputError
from facevis.io.markers import MarkerData

__all__ = ["CRITERIA", "ENDS", "FILE_RATE_RANGE_HZ", "MAX_FRAMES", "MAX_RATE_HZ", "MAX_SAMPLES", "MAX_VIA_FILE_BYTES",
           "MIN_RATE_HZ", "MODES",
           "ViaPoints", "ViaTrack", "compress_markers", "extract_via_points", "fit_via_positions", "min_jerk_states",
           "min_jerk_trajectory", "principal_components", "read_via_points", "tolerance_sweep", "write_via_points"]

#: Error criteria of the extraction.
CRITERIA = ("rms", "max")
#: End conditions of the spline.
ENDS = ("natural", "rest")
#: Modes: one set of via-point times for all markers, or one per marker.
MODES = ("joint", "per-marker")

FORMAT = "facevis-via-points"
VERSION = 1
#: The model a via-point file names (``"model"``).
MODEL = "minimum-jerk quintic spline"
#: The most frames a via-point file may describe (a day at 1 kHz).
MAX_FRAMES = 86_400_000
#: The frame rates (Hz) a reconstruction may be asked for: plausible marker rates.  The recording's own
#: rate is always allowed.
MIN_RATE_HZ = 0.01
MAX_RATE_HZ = 10_000.0
#: The frame rates (Hz) of the recording a via-point file may name (those of the marker readers).
FILE_RATE_RANGE_HZ = (0.01, 100_000.0)
#: The most marker samples (frames x markers) one reconstruction may hold: 240 MB of positions (a TRC
#: file of them takes about as much again), 10 minutes at 120 Hz of 100 markers, say.
MAX_SAMPLES = 10_000_000
#: The largest via-point file read (bytes).
MAX_VIA_FILE_BYTES = 256 << 20
#: The largest start time (seconds, either sign) of a via-point file.
MAX_TIME_S = 1.0e9
#: The largest coordinate (mm; also a principal-component score or a component entry) of a via-point file.
MAX_COORDINATE_MM = 1.0e9
#: The least spacing of two via-point times, in frames of the recording.
MIN_SPACING_FRAMES = 1.0e-6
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

    def frames_at(self, rate_hz: float) -> int:
        """The frames of a reconstruction at ``rate_hz`` over the input's time span, checked before anything is made.

        Raises
        ------
        InputError
            When the rate is not in :data:`MIN_RATE_HZ` .. :data:`MAX_RATE_HZ`
            Hz (nor the recording's own), or the reconstruction would hold more
            than :data:`MAX_SAMPLES` marker samples (the message gives the
            numbers).
        """
        try:
            rate = float(rate_hz)
        except (TypeError, ValueError):
            rate = math.nan
        own = rate == self.rate_hz
        if not (math.isfinite(rate) and (own or MIN_RATE_HZ <= rate <= MAX_RATE_HZ)):
            raise InputError(f"reconstruction rate must be a number of Hz in {MIN_RATE_HZ:g}..{MAX_RATE_HZ:g} (or the "
                             f"recording's {self.rate_hz:g}), got {rate_hz!r}")
        span = (self.n_frames - 1) / self.rate_hz
        frames = math.floor(span * rate + 1e-9) + 1 if math.isfinite(span * rate) else math.inf
        samples = frames * len(self.names)
        if frames > MAX_FRAMES or samples > MAX_SAMPLES:
            gb = samples * 3 * 8 / 1e9
            limit = f"{MAX_SAMPLES:,} marker samples" + (f" and {MAX_FRAMES:,} frames" if frames > MAX_FRAMES else "")
            raise InputError(f"reconstruction at {rate:g} Hz over {span:g} s would hold {frames:,} frames x "
                             f"{len(self.names)} markers = {samples:,} marker samples ({gb:,.1f} GB of positions); "
                             f"at most {limit}: lower the rate")
        return int(frames)

    def reconstruct(self, rate_hz: float | None = None, *, fill_gaps: bool = False) -> MarkerData:
        """The trajectories sampled at ``rate_hz`` (default the input's) over the input's time span.

        Frames within a gap of the input (by time) are NaN unless
        ``fill_gaps``; outside any track's span the markers hold still.
        """
        k = self.frames_at(self.rate_hz if rate_hz is None else rate_hz)
        rate = float(self.rate_hz if rate_hz is None else rate_hz)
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
    from facevis.progress import progress

    who = "compress"
    try:
        tol = float(tol)
    except (TypeError, ValueError):
        raise InputError(f"{who}: the tolerance must be a number of mm, got {tol!r}") from None
    if not (math.isfinite(tol) and tol > 0):
        raise InputError(f"{who}: the tolerance must be a positive finite number of mm, got {tol!r}")
    if criterion not in CRITERIA:
        raise InputError(f"{who}: unknown criterion {criterion!r}; expected one of {', '.join(CRITERIA)}")
    _check_ends(ends, who)
    if components is not None and components != "auto":
        available = 3 * markers.n_markers
        if isinstance(components, bool) or not isinstance(components, (int, np.integer)) \
                or not 1 <= components <= available:
            raise InputError(f"{who}: components must be 'auto' or a whole number in 1..{available} (3 per "
                             f"marker), got {components!r}")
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
    from facevis.progress import progress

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


def _finite_json(v):
    """``v`` with every non-finite float (and numpy scalar) made JSON: NaN and infinities become null."""
    if isinstance(v, dict):
        return {str(k): _finite_json(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_finite_json(x) for x in v]
    if isinstance(v, (bool, np.bool_)):
        return bool(v)
    if isinstance(v, (int, np.integer)):
        return int(v)
    if isinstance(v, (float, np.floating)):
        return float(v) if math.isfinite(v) else None
    return v


def write_via_points(via: ViaPoints, path: str | os.PathLike) -> Path:
    """Write via points as JSON (atomically); see ``docs/via_points.rst`` for the format."""
    from facevis.files import atomic_path

    doc = {
        "format": FORMAT, "version": VERSION, "model": MODEL,
        "ends": via.ends, "mode": via.mode, "criterion": via.criterion, "tolerance_mm": via.tolerance_mm,
        "refine": via.refine, "units": "mm", "rate_hz": via.rate_hz, "start_time_s": via.start_time_s,
        "n_frames": via.n_frames, "markers": list(via.names),
        "tracks": [_track_json(via, tr) for tr in via.tracks],
        "gaps": {k: [[int(a), int(b)] for a, b in v] for k, v in via.gaps.items()},
        "stats": _finite_json(via.stats),
    }
    if via.components is not None:
        doc["principal_components"] = {
            "n": int(via.components.shape[0]),
            "mean_mm": _json_positions([via.mean])[0],                # null: a marker never seen
            "components": [[[float(c) for c in p] for p in comp] for comp in via.components]}
    path = Path(path)
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(doc, indent=1, allow_nan=False) + "\n")
    return path


class _Fields:
    """Typed access to the fields of a via-point document; every failure a FileFormatError naming the field."""

    def __init__(self, path: Path):
        self.path = path

    def fail(self, where: str, problem: str):
        raise FileFormatError(self.path, f"{where}: {problem}" if where else problem)

    def get(self, d: dict, key: str, where: str = ""):
        if key not in d:
            self.fail(where + key if not where else f"{where}.{key}", "missing")
        return d[key]

    def number(self, v, where: str, *, positive: bool = False, limit: float | None = None) -> float:
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            self.fail(where, f"expected a number, got {_describe(v)}")
        try:
            x = float(v)
        except OverflowError:
            self.fail(where, f"{_short(v)} is out of range")
        if not math.isfinite(x):
            self.fail(where, f"expected a finite number, got {x!r}")
        if positive and not x > 0:
            self.fail(where, f"expected a positive number, got {x:g}")
        if limit is not None and abs(x) > limit:
            self.fail(where, f"{x:g} is beyond the {limit:g} accepted")
        return x

    def integer(self, v, where: str, lo: int, hi: int) -> int:
        if isinstance(v, bool) or not isinstance(v, int):
            self.fail(where, f"expected a whole number, got {_describe(v)}")
        if not lo <= v <= hi:
            self.fail(where, f"{_short(v)} is outside {lo}..{hi}")
        return v

    def string(self, v, where: str, choices=None) -> str:
        if not isinstance(v, str):
            self.fail(where, f"expected a string, got {_describe(v)}")
        if choices is not None and v not in choices:
            self.fail(where, f"unknown {_short(v)}; expected {' or '.join(repr(c) for c in choices)}")
        return v

    def listing(self, v, where: str, length: int | None = None) -> list:
        if not isinstance(v, list):
            self.fail(where, f"expected a list, got {_describe(v)}")
        if length is not None and len(v) != length:
            self.fail(where, f"expected a list of {length}, got {len(v)} item(s)")
        return v

    def mapping(self, v, where: str) -> dict:
        if not isinstance(v, dict):
            self.fail(where, f"expected an object, got {_describe(v)}")
        return v

    def vectors(self, rows, where: str, n: int, width: int, *, nullable: bool) -> np.ndarray:
        """``n`` vectors of ``width`` finite numbers within MAX_COORDINATE_MM (``null``: NaN, if ``nullable``)."""
        self.listing(rows, where, n)
        out = np.full((n, width), np.nan)
        for i, row in enumerate(rows):
            if row is None and nullable:
                continue
            self.listing(row, f"{where}[{i}]", width)
            for c, v in enumerate(row):
                out[i, c] = self.number(v, f"{where}[{i}][{c}]", limit=MAX_COORDINATE_MM)
        return out


def _describe(v) -> str:
    return {type(None): "null", bool: "a boolean", str: "a string", list: "a list", dict: "an object"}.get(
        type(v), type(v).__name__) + ("" if isinstance(v, (list, dict)) or v is None else f" {_short(v)}")


def _short(v) -> str:
    text = repr(v)
    return text if len(text) <= 40 else text[:37] + "..."


def _read_json(path: Path, what: str, limit: int):
    """The JSON of a regular file of at most ``limit`` bytes, or a FileFormatError naming it (never blocks)."""
    import stat

    try:
        st = path.stat()
    except FileNotFoundError:
        raise FileFormatError(path, "no such file") from None
    except OSError as exc:
        raise FileFormatError(path, f"cannot be read ({exc.strerror or exc})") from None
    if not stat.S_ISREG(st.st_mode):
        raise FileFormatError(path, "not a regular file" + (" (a folder)" if stat.S_ISDIR(st.st_mode) else ""))
    if st.st_size > limit:
        raise FileFormatError(path, f"a {what} of {st.st_size} bytes is larger than the {limit} bytes accepted")
    try:
        return json.loads(path.read_bytes().decode("utf-8-sig"))
    except OSError as exc:
        raise FileFormatError(path, f"cannot be read ({exc.strerror or exc})") from None
    except UnicodeDecodeError as exc:
        raise FileFormatError(path, f"not a {what} (not UTF-8 text: byte {exc.start})") from None
    except RecursionError:
        raise FileFormatError(path, f"not a {what} (JSON nested too deeply)") from None
    except ValueError as exc:  # json.JSONDecodeError, or an integer of more than 4300 digits
        raise FileFormatError(path, f"not a {what} (not valid JSON: {str(exc)[:100]})") from None


def read_via_points(path: str | os.PathLike) -> ViaPoints:
    """Read and fully validate a via-point JSON file written by :func:`write_via_points`.

    This is the one validating reader of the format (``docs/via_points.rst``
    lists every check): what it returns reconstructs without error at any
    rate of :data:`MIN_RATE_HZ` .. :data:`MAX_RATE_HZ` within :data:`MAX_SAMPLES`.

    Raises
    ------
    FileFormatError
        Naming the file and the field: missing, not a regular file, larger
        than :data:`MAX_VIA_FILE_BYTES`, not UTF-8 JSON, another format or
        version, an unknown model, end condition, mode or criterion, a
        missing key, a value of the wrong type or shape, a non-finite
        number (NaN), via-point times that are not strictly increasing or lie
        outside the recording, markers unknown, repeated or in no track,
        gaps outside the recording.
    """
    path = Path(path)
    doc = _read_json(path, "via-point file", MAX_VIA_FILE_BYTES)
    f = _Fields(path)
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise FileFormatError(path, f"not a via-point file (no \"format\": \"{FORMAT}\")")
    version = doc.get("version")
    if isinstance(version, bool) or version != VERSION:
        raise FileFormatError(path, f"via-point format version {_short(version)}; this facevis reads {VERSION}")
    f.string(f.get(doc, "model"), "model", (MODEL,))
    if "units" in doc:
        f.string(doc["units"], "units", ("mm",))
    ends = f.string(f.get(doc, "ends"), "ends", ENDS)
    mode = f.string(f.get(doc, "mode"), "mode", MODES)
    criterion = f.string(f.get(doc, "criterion"), "criterion", CRITERIA)
    tolerance = f.number(f.get(doc, "tolerance_mm"), "tolerance_mm", positive=True)
    refine = doc.get("refine", False)
    if not isinstance(refine, bool):
        f.fail("refine", f"expected true or false, got {_describe(refine)}")
    rate = f.number(f.get(doc, "rate_hz"), "rate_hz", positive=True, limit=FILE_RATE_RANGE_HZ[1])
    if rate < FILE_RATE_RANGE_HZ[0]:
        f.fail("rate_hz", f"{rate:g} Hz is below the {FILE_RATE_RANGE_HZ[0]:g} Hz of any marker recording")
    start = f.number(f.get(doc, "start_time_s"), "start_time_s", limit=MAX_TIME_S)
    n_frames = f.integer(f.get(doc, "n_frames"), "n_frames", 1, MAX_FRAMES)
    names = f.listing(f.get(doc, "markers"), "markers")
    if not names:
        f.fail("markers", "no markers")
    for i, name in enumerate(names):
        if not f.string(name, f"markers[{i}]"):
            f.fail(f"markers[{i}]", "an empty name")
    if len(set(names)) != len(names):
        f.fail("markers", f"repeated name(s) {sorted({n for n in names if names.count(n) > 1})[:5]}")
    names = tuple(names)
    m = len(names)

    mean = comps = None
    pcs = doc.get("principal_components")
    if pcs is not None:
        f.mapping(pcs, "principal_components")
        if mode != "joint":
            f.fail("principal_components", f"go with mode 'joint', not {mode!r}")
        k = f.integer(f.get(pcs, "n", "principal_components"), "principal_components.n", 1, 3 * m)
        mean = f.vectors(f.get(pcs, "mean_mm", "principal_components"), "principal_components.mean_mm", m, 3,
                         nullable=True)
        raw = f.listing(f.get(pcs, "components", "principal_components"), "principal_components.components", k)
        comps = np.stack([f.vectors(c, f"principal_components.components[{i}]", m, 3, nullable=False)
                          for i, c in enumerate(raw)])

    end = start + (n_frames - 1) / rate
    slack = 0.5 / rate
    tracks = []
    owner: dict[str, int] = {}
    for i, tr in enumerate(f.listing(f.get(doc, "tracks"), "tracks")):
        where = f"tracks[{i}]"
        f.mapping(tr, where)
        ms = f.listing(f.get(tr, "markers", where), f"{where}.markers")
        if not ms:
            f.fail(f"{where}.markers", "no markers")
        for j, name in enumerate(ms):
            f.string(name, f"{where}.markers[{j}]")
            if name not in names:
                f.fail(f"{where}.markers[{j}]", f"{_short(name)} is not among 'markers'")
            if name in owner:
                f.fail(f"{where}.markers[{j}]", f"{name!r} is already in tracks[{owner[name]}] (every marker "
                                                f"belongs to exactly one track)")
            owner[name] = i
        raw_times = f.listing(f.get(tr, "times_s", where), f"{where}.times_s")
        times = np.array([f.number(v, f"{where}.times_s[{j}]") for j, v in enumerate(raw_times)], dtype=np.float64)
        steps = np.diff(times)
        if np.any(steps <= 0):
            j = int(np.argmax(steps <= 0)) + 1
            what = "repeats" if steps[j - 1] == 0 else "is before"
            f.fail(f"{where}.times_s[{j}]", f"{times[j]:g} s {what} the time before it ({times[j - 1]:g} s): via-"
                                            f"point times must increase strictly")
        if np.any(steps < MIN_SPACING_FRAMES / rate):
            j = int(np.argmax(steps < MIN_SPACING_FRAMES / rate)) + 1
            f.fail(f"{where}.times_s[{j}]", f"{times[j]!r} s is within {MIN_SPACING_FRAMES:g} of a frame of the time "
                                            f"before it ({times[j - 1]!r} s)")
        if times.size and (times[0] < start - slack or times[-1] > end + slack):
            f.fail(f"{where}.times_s", f"via points at {times[0]:g} .. {times[-1]:g} s, outside the recording "
                                       f"({start:g} .. {end:g} s)")
        if comps is None:
            if "positions_mm" not in tr:
                f.fail(f"{where}.positions_mm", "missing")
            rows = f.listing(tr["positions_mm"], f"{where}.positions_mm", times.size)
            pos = np.stack([f.vectors(row, f"{where}.positions_mm[{j}]", len(ms), 3, nullable=True)
                            for j, row in enumerate(rows)]) if rows else np.empty((0, len(ms), 3))
        else:
            if len(ms) != m:
                f.fail(f"{where}.markers", "with principal components the one track holds every marker")
            scores = f.vectors(f.get(tr, "scores", where), f"{where}.scores", times.size, comps.shape[0],
                               nullable=False)
            pos = _pad(scores.reshape(times.size, comps.shape[0]))
        tracks.append(ViaTrack(tuple(ms), times, pos))
    if not tracks:
        f.fail("tracks", "no tracks")
    lost = [n for n in names if n not in owner]
    if lost:
        f.fail("tracks", f"marker(s) {', '.join(lost[:10])} belong to no track (every marker belongs to exactly "
                         f"one)")
    if mode == "joint" and len(tracks) != 1:
        f.fail("tracks", f"mode 'joint' has one track, got {len(tracks)}")
    if mode == "per-marker" and any(len(tr.markers) != 1 for tr in tracks):
        f.fail("tracks", "mode 'per-marker' has one marker per track")

    gaps: dict[str, list[tuple[int, int]]] = {}
    for name, runs in f.mapping(doc.get("gaps", {}), "gaps").items():
        if name not in names:
            f.fail(f"gaps.{name}", "a marker that is not among 'markers'")
        out = []
        for j, run in enumerate(f.listing(runs, f"gaps.{name}")):
            f.listing(run, f"gaps.{name}[{j}]", 2)
            a = f.integer(run[0], f"gaps.{name}[{j}][0]", 0, n_frames - 1)
            b = f.integer(run[1], f"gaps.{name}[{j}][1]", 1, n_frames - a)
            out.append((a, b))
        gaps[name] = out
    stats = f.mapping(doc.get("stats", {}), "stats")
    for key in ("ratio", "rms_mm", "max_mm"):                         # what figures and reports print
        if stats.get(key) is not None:
            f.number(stats[key], f"stats.{key}")
    return ViaPoints(names, tracks, rate, start, n_frames, ends=ends, mode=mode, criterion=criterion,
                     tolerance_mm=tolerance, refine=refine, gaps=gaps, stats=dict(stats), mean=mean,
                     components=comps)
