"""Compression of a marker recording to via points, and its reconstruction.

:func:`compress_markers` extracts the via points of the markers
(:func:`facevis.kinematics.viapoints.extraction.extract_via_points`) in
joint mode (one set of via-point times for all markers), per marker, or in
a principal-component space; :class:`ViaPoints` holds them with what the
reconstruction (:meth:`ViaPoints.reconstruct`) needs and the quality
reached.  :func:`tolerance_sweep` compresses at several tolerances.

Compression ratio: the finite numbers of the input (``3`` per present
marker sample) over the numbers kept (one time per via point, ``3`` per
marker and via point, ``2`` per gap).  The reconstruction marks a gap of the
input missing again unless asked to fill it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from facevis.errors import InputError
from facevis.io.markers import MarkerData
from facevis.kinematics.viapoints.extraction import CRITERIA, extract_via_points
from facevis.kinematics.viapoints.model import check_ends, min_jerk_columns

__all__ = ["MAX_FRAMES", "MAX_RATE_HZ", "MAX_SAMPLES", "MIN_RATE_HZ", "MODES", "ViaPoints", "ViaTrack",
           "compress_markers", "principal_components", "tolerance_sweep"]

#: Modes: one set of via-point times for all markers, or one per marker.
MODES = ("joint", "per-marker")
#: The most frames a via-point file may describe (a day at 1 kHz).
MAX_FRAMES = 86_400_000
#: The frame rates (Hz) a reconstruction may be asked for: plausible marker rates.  The recording's own
#: rate is always allowed.
MIN_RATE_HZ = 0.01
MAX_RATE_HZ = 10_000.0
#: The most marker samples (frames x markers) one reconstruction may hold: 240 MB of positions (a TRC
#: file of them takes about as much again), 10 minutes at 120 Hz of 100 markers, say.
MAX_SAMPLES = 10_000_000


def _pad(scores: np.ndarray) -> np.ndarray:
    """Scores (n, K) as pseudo-markers (n, ceil(K / 3), 3), zero-padded, for the 3D-distance machinery."""
    n, k = scores.shape
    out = np.zeros((n, 3 * math.ceil(k / 3)))
    out[:, :k] = scores
    out[~np.isfinite(scores).all(axis=1)] = np.nan
    return out.reshape(n, -1, 3)


def _unpad(pseudo: np.ndarray, k: int) -> np.ndarray:
    return pseudo.reshape(pseudo.shape[0], -1)[:, :k]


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
        return min_jerk_columns(self.times, flat, te, ends).reshape(te.size, m, 3)

    @classmethod
    def from_scores(cls, markers, times, scores) -> ViaTrack:
        """The track of principal-component ``scores`` ``(n_via, K)``, held as zero-padded pseudo-markers."""
        return cls(tuple(markers), np.asarray(times, dtype=np.float64), _pad(np.asarray(scores, dtype=np.float64)))

    def scores(self, k: int) -> np.ndarray:
        """The ``k`` principal-component scores ``(n_via, k)`` of a track of :meth:`from_scores`."""
        return _unpad(self.positions, k)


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

    def evaluate_track(self, track: ViaTrack, t) -> np.ndarray:
        """The positions ``(k, n_markers_of_the_track, 3)`` of one track's markers at times ``t`` (s).

        With principal components, the mean posture plus the components
        weighted by the track's scores at ``t``.
        """
        t = np.asarray(t, dtype=np.float64).ravel()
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
            pos[:, cols] = self.evaluate_track(track, t)
        if not fill_gaps:
            frame = (t - self.start_time_s) * self.rate_hz
            for name, runs in self.gaps.items():
                j = index[name]
                for start, length in runs:
                    # a frame of the output is missing when the nearest input frame was
                    pos[(frame > start - 0.5) & (frame < start + length - 0.5), j] = np.nan
        return MarkerData(pos, self.names, rate, start_time_s=self.start_time_s, units="mm",
                          source="via points")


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
    check_ends(ends, who)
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
            recon = via.evaluate_track(via.tracks[0], t)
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
    err = np.sqrt(((recon - y) ** 2).sum(axis=-1))                  # 3D distance, NaN where missing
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
