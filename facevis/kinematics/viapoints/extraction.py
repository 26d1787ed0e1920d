"""Via-point extraction: the fewest via points whose minimum-jerk trajectory fits the data within a tolerance.

:func:`extract_via_points` starts from the end points (the first and last
frames with data), then repeatedly refits and inserts via points at the
frames where the error is largest: in every segment (between two via points)
whose error exceeds the tolerance, the worst half of them get a new via point
at their worst frame.  At every refit the via-point **positions** are the
least-squares best ones for the data (with the velocities and accelerations
still the minimum-jerk ones: a sparse equality-constrained least-squares
problem, solved through its KKT system with SuperLU,
:func:`facevis.kinematics.viapoints.model.fit_via_positions`), not the raw
samples: noise is not interpolated.  It stops when the error
(``criterion="rms"``: the RMS over every marker and frame of the 3D
distance; ``"max"``: the largest 3D distance) is within the tolerance.
``refine=True`` then moves the inner via-point times (scipy's
``least_squares``, each time kept between its neighbours' midpoints) to
lower the error further.  Frames where a marker is missing (NaN) carry no
weight; the spline runs through the gap.
"""

from __future__ import annotations

import math

import numpy as np

from facevis.errors import InputError
from facevis.kinematics.viapoints.model import check_ends, fit_via_positions, min_jerk_columns

__all__ = ["CRITERIA", "extract_via_points"]

#: Error criteria of the extraction.
CRITERIA = ("rms", "max")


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
    recon = min_jerk_columns(tv, pos, t, ends).reshape(data.shape)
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
    check_ends(ends, who)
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
