"""The joint solve: the scans' registration, the blend weights and the markers' calibration estimated together.

The paper registers each basis scan to the recording on its own, on a
hand-picked set of markers, then solves least-squares weights
(:mod:`facevis.kinematics.registration`, :mod:`facevis.kinematics.weights`).  On
a face whose "rigid" markers move with the jaw that design, not the data, sets
the error: a few degrees of registration error per scan move the marker nodes
by millimetres.  This module estimates everything the recording can tell
together (docs: solve).

The model
    The fitted basis meshes are first brought into one scan frame
    (:func:`align_scans`): the scans are registered to each other on their
    rigid anatomy (the nodes that move least between the scans: forehead, nose,
    temples), or are found to share one scanner frame already.  In that common
    frame the marker nodes of shape ``s`` are ``b_s,i``.  Then, for every frame
    ``f`` and face marker ``i``, the measured marker in the head frame is

        ``m_f,i = G(sum_s k_f,s (b_s,i + d_s,i)) + o_i + noise``,  with ``sum_s k_f,s = 1``,

    where ``G`` is one rigid transform (common scan frame to head frame), ``k_f``
    the affine blend weights of the frame, ``d_s,i = T_s,i a_s,i`` the slide of
    marker ``i``'s node along scan ``s``'s surface (its tangent plane; given the
    ``normals``, :func:`solve_joint`) and ``o_i`` a constant offset of the marker
    from its node (where the marker really sits).  The unknowns are found by
    minimizing

        ``sum_f,i w_i |G(sum_s k_f,s (b_s,i + d_s,i)) + o_i - m_f,i|^2 + lambda sum_f |k_f - e_neutral|^2
        + mu sum_s,i |a_s,i|^2``

    by alternation: the weights of every frame (one batched linear solve,
    :mod:`facevis.kinematics.weights`), then ``G`` (one weighted Procrustes over
    every frame and marker), then the marker weights ``w_i``.  ``G`` is found
    first with ``d = 0`` and ``o = 0`` (and the robust marker weights); the
    slides and the offsets are then calibrated together with ``G`` held, so that
    a marker's calibration never tilts the registration of the surface.  The
    offsets are kept orthogonal to the fields that a change of the weights makes
    (the differences of the shapes at the markers), which are left to the
    weights, and so are the slides; ``mu = sigma^2 tau / node_sd^2`` counts the
    frames by the residuals' correlation time ``tau``.  Without slides or offsets
    in the data every unknown comes back exactly from exact markers.

    * **Affine weights** (sum one) make the answer independent of the lab frame:
      a rotation or translation of the lab moves ``G`` and leaves every weight
      unchanged (to rounding); the solve also works about the centroid of the
      markers, so coordinates 1 m from the lab origin cost no precision.
    * **The prior toward neutral** (``lambda = sigma^2 / prior_sd^2``) is a
      Gaussian prior of standard deviation ``prior_sd`` on each weight around the
      neutral shape, with ``sigma^2`` the per-coordinate residual variance
      estimated from the fit itself.  It decides only the directions the markers
      do not (near-collinear shapes); with exact data ``sigma`` and ``lambda``
      go to 0 and known weights come back exactly.
    * **Robust marker weights**: a marker whose RMS residual exceeds
      :data:`ROBUST_K` times the median of the markers' is weighted down by the
      square of the ratio (it still counts, as one marker ``ROBUST_K`` medians
      off would), so one marker no basis can fit does not spread its error
      over the others and no hand-made exclusion list is needed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from facevis.errors import InputError
from facevis.kinematics.rigid import apply_rigid, kabsch, rotation_angle

__all__ = [
    "NODE_SD",
    "OFFSET_FLAG_MM",
    "ROBUST_K",
    "SCAN_FRAMES",
    "JointSolution",
    "ScanAlignment",
    "align_scans",
    "basis_conditioning",
    "joint_held_out",
    "marker_flags",
    "solve_joint",
]

#: How :func:`align_scans` may treat the scans' frames.
SCAN_FRAMES = ("auto", "shared", "separate")

#: A marker whose RMS residual exceeds this many times the median marker's is weighted down.
ROBUST_K = 3.0

#: The prior of the node calibration: standard deviation (mm) of a marker node's slide along a scan's surface,
#: per direction.  Weak (about twice a mark's error on a scan's texture): the slides a change of the weights
#: would make up for are taken out, so the prior only keeps the slides of little-used shapes small.
NODE_SD = 1.0

#: Over-relaxation of the node calibration's rounds.
RELAX = 1.8

#: The frames (from the first) on which the residuals' correlation time is measured.
TAU_FRAMES = 1 << 15

#: A calibrated offset (marker from its node) beyond this many mm is flagged in the report.
OFFSET_FLAG_MM = 2.0

#: The fraction of the mesh nodes that :func:`align_scans` takes as rigid anatomy.
RIGID_FRACTION = 0.4



# ---------------------------------------------------------------------------------------------
# The scans among themselves


@dataclass(frozen=True, eq=False)
class ScanAlignment:
    """The scans brought into one frame (:func:`align_scans`); arrays are read-only.

    Attributes
    ----------
    shapes : tuple of str
    reference : str
        The shape whose scan frame is the common frame.
    R, t : ndarray (n_shapes, 3, 3), (n_shapes, 3)
        ``p_common = R[s] p_scan_s + t[s]`` (identity where the frames are shared).
    rigid : ndarray (n_nodes,) of bool
        The nodes taken as rigid anatomy (those that move least between the scans).
    spread_mm : ndarray (n_nodes,)
        RMS distance of each node from its mean over the aligned scans.
    rms_mm : ndarray (n_shapes,)
        RMS distance of each aligned scan's rigid nodes from the reference scan's.
    moved_mm : ndarray (n_shapes,)
        RMS displacement of the rigid nodes by each scan's alignment (0 for a shared frame).
    shared : bool
        True when the scans are used as sharing one frame (no alignment applied).
    mode : str
        The ``frames`` asked for (:data:`SCAN_FRAMES`).
    """

    shapes: tuple
    reference: str
    R: np.ndarray
    t: np.ndarray
    rigid: np.ndarray
    spread_mm: np.ndarray
    rms_mm: np.ndarray
    moved_mm: np.ndarray
    shared: bool
    mode: str

    def __post_init__(self):
        for name in ("R", "t", "rigid", "spread_mm", "rms_mm", "moved_mm"):
            arr = np.array(getattr(self, name), copy=True)
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)

    def apply(self, s: int, points) -> np.ndarray:
        """Scan ``s``'s points in the common frame."""
        return apply_rigid(self.R[s], self.t[s], points)

    def report(self) -> dict:
        """JSON-ready: the scan-to-scan transforms and how the frames were treated."""
        return {
            "mode": self.mode,
            "shared_frame": bool(self.shared),
            "reference": self.reference,
            "rigid_nodes": int(self.rigid.sum()),
            "n_nodes": int(self.rigid.size),
            "shapes": {s: {"R": [[float(v) for v in row] for row in self.R[j]],
                           "t_mm": [float(v) for v in self.t[j]],
                           "rotation_deg": math.degrees(float(rotation_angle(self.R[j]))),
                           "translation_mm": float(np.linalg.norm(self.t[j])),
                           "moved_mm": float(self.moved_mm[j]),
                           "rigid_rms_mm": float(self.rms_mm[j])}
                       for j, s in enumerate(self.shapes)},
        }


def align_scans(points, shapes, *, reference: int = 0, frames: str = "auto", rigid_fraction: float = RIGID_FRACTION,
                max_iter: int = 20) -> ScanAlignment:
    """Register the fitted scans to each other on their rigid anatomy, or find that they share one frame.

    The fitted meshes share one topology, so node ``n`` of every scan is the same
    point of the face: the rigid anatomy is found from the data, as the
    ``rigid_fraction`` of the nodes that move least between the scans once they
    are aligned (forehead, nose, temples on a face; the jaw, lips and cheeks
    move).  Alternately: align every scan to the reference on the current rigid
    nodes (least squares over corresponding nodes), then take the nodes of the
    smallest spread as the new rigid set, until the set is stable.

    Parameters
    ----------
    points : array_like (n_shapes, n_nodes, 3)
        The fitted meshes' nodes, each in its own scan frame, mm.
    shapes : sequence of str
    reference : int
        The shape whose frame is the common one.
    frames : {"auto", "shared", "separate"}
        ``"separate"``: apply the alignment.  ``"shared"``: the scans share one
        scanner frame (the alignment is measured and reported, not applied).
        ``"auto"``: shared when the alignment moves no scan's rigid nodes by more
        than they still disagree with the reference scan's after it (RMS): the
        motion found is then within the fitted meshes' own scatter.
    rigid_fraction : float
        In (0, 1]: the share of the nodes taken as rigid.

    Returns
    -------
    ScanAlignment

    Examples
    --------
    >>> import numpy as np
    >>> rng = np.random.default_rng(0)
    >>> a = rng.normal(size=(200, 3)) * 40
    >>> c, s = np.cos(0.1), np.sin(0.1)
    >>> b = a @ np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]).T + [1.0, 2.0, 3.0]
    >>> al = align_scans([a, b], ["neutral", "a"])
    >>> bool(np.allclose(al.apply(1, b), a)), al.shared
    (True, False)
    """
    P = np.asarray(points, dtype=np.float64)
    shapes = tuple(shapes)
    if P.ndim != 3 or P.shape[2] != 3 or P.shape[0] != len(shapes) or P.shape[0] < 1:
        raise InputError(f"align_scans: expected points (n_shapes, n_nodes, 3) for {len(shapes)} shapes, "
                         f"got {P.shape}")
    if frames not in SCAN_FRAMES:
        raise InputError(f"align_scans: frames {frames!r} is not one of {', '.join(SCAN_FRAMES)}")
    if not 0.0 < rigid_fraction <= 1.0:
        raise InputError(f"align_scans: rigid_fraction must be in (0, 1], got {rigid_fraction!r}")
    if not np.isfinite(P).all():
        raise InputError("align_scans: the fitted meshes hold NaN or infinite coordinates")
    S, n = P.shape[:2]
    if n < 3:
        raise InputError(f"align_scans: {n} nodes; at least 3 are needed")
    keep = max(3, int(math.ceil(rigid_fraction * n)))
    rigid = np.ones(n, dtype=bool)
    Rs, ts = np.tile(np.eye(3), (S, 1, 1)), np.zeros((S, 3))
    for _ in range(max_iter):
        for s in range(S):
            Rs[s], ts[s] = kabsch(P[s][rigid], P[reference][rigid])
        Q = np.einsum("sij,snj->sni", Rs, P) + ts[:, None, :]
        spread = np.sqrt(((Q - Q.mean(axis=0)) ** 2).sum(axis=2).mean(axis=0))
        order = np.argsort(spread, kind="stable")
        new = np.zeros(n, dtype=bool)
        new[order[:keep]] = True
        if (new == rigid).all():
            break
        rigid = new
    Q = np.einsum("sij,snj->sni", Rs, P) + ts[:, None, :]
    rms = np.sqrt(((Q[:, rigid] - Q[reference, rigid]) ** 2).sum(axis=2).mean(axis=1))
    moved = np.sqrt(((Q[:, rigid] - P[:, rigid]) ** 2).sum(axis=2).mean(axis=1))
    others = np.arange(S) != reference
    shared = frames == "shared" or (frames == "auto" and bool(np.all(moved[others] <= rms[others] + 1e-6)))
    if shared:
        spread = np.sqrt(((P - P.mean(axis=0)) ** 2).sum(axis=2).mean(axis=0))
        rms = np.sqrt(((P[:, rigid] - P[reference, rigid]) ** 2).sum(axis=2).mean(axis=1))
        Rs, ts = np.tile(np.eye(3), (S, 1, 1)), np.zeros((S, 3))
    return ScanAlignment(shapes=shapes, reference=shapes[reference], R=Rs, t=ts, rigid=rigid, spread_mm=spread,
                         rms_mm=rms, moved_mm=moved, shared=bool(shared), mode=frames)


# ---------------------------------------------------------------------------------------------
# The joint solve


@dataclass(frozen=True, eq=False)
class JointSolution:
    """The result of :func:`solve_joint` (arrays read-only).

    Attributes
    ----------
    weights : ndarray (n_frames, n_shapes)
        Affine blend weights (sum one); NaN in unsolved frames.
    solved : ndarray (n_frames,) of bool
    R, t : ndarray (3, 3), (3,)
        ``G``: head frame from the common scan frame, ``p_head = R p_common + t``.
    offsets : ndarray (n_markers, 3)
        Each marker's calibrated offset from its node (head frame, mm); zeros without calibration.
    node_offsets : ndarray (n_shapes, n_markers, 3)
        How far each marker's node was slid along each shape's surface (common scan frame, mm; zeros
        without the node calibration): the shape's marker is at ``basis + node_offsets``.
    marker_weights : ndarray (n_markers,)
        The robust weights ``w_i`` in (0, 1] (0 for a marker excluded by the caller).
    residual : ndarray (n_frames, n_markers)
        ``|G(blend) + o_i - m_f,i|`` (mm), NaN where missing or unsolved.
    rms_per_marker : ndarray (n_markers,)
    rms : float
        Over every finite residual, mm.
    sigma_mm : float
        The estimated residual standard deviation per coordinate (weighted), mm.
    ridge : float
        ``lambda`` of the prior (mm^2), ``sigma^2 / prior_sd^2``; 0 without a prior.
    prior_sd : float or None
    neutral : int
    iterations : int
    converged : bool
    settings : dict
    """

    weights: np.ndarray
    solved: np.ndarray
    R: np.ndarray
    t: np.ndarray
    offsets: np.ndarray
    node_offsets: np.ndarray
    marker_weights: np.ndarray
    residual: np.ndarray
    rms_per_marker: np.ndarray
    rms: float
    sigma_mm: float
    ridge: float
    prior_sd: float | None
    neutral: int
    iterations: int
    converged: bool
    settings: dict = field(default_factory=dict)

    def __post_init__(self):
        for name in ("weights", "solved", "R", "t", "offsets", "node_offsets", "marker_weights", "residual",
                     "rms_per_marker"):
            arr = np.array(getattr(self, name), copy=True)
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)

    def registered(self, basis) -> np.ndarray:
        """Common-frame points ``(..., 3)`` carried into the head frame by ``G``."""
        return apply_rigid(self.R, self.t, basis)

    def markers(self, basis) -> np.ndarray:
        """The shapes' calibrated markers ``(n_shapes, n_markers, 3)``, head frame: ``G(basis + node_offsets)``."""
        return self.registered(np.asarray(basis, dtype=np.float64) + self.node_offsets)

    def synthesized(self, basis) -> np.ndarray:
        """The model's markers ``(n_frames, n_markers, 3)``: the blend of :meth:`markers` plus the offsets.

        NaN where unsolved.
        """
        from facevis.kinematics.weights import blend

        out = blend(self.markers(basis), np.nan_to_num(self.weights)) + self.offsets
        out[~self.solved] = np.nan
        return out


def _check_inputs(basis, measured, who):
    B = np.asarray(basis, dtype=np.float64)
    M = np.asarray(measured, dtype=np.float64)
    if B.ndim != 3 or B.shape[2] != 3 or B.shape[0] < 1 or B.shape[1] < 1:
        raise InputError(f"{who}: basis has shape {B.shape}, expected (n_shapes, n_markers, 3)")
    if not np.isfinite(B).all():
        raise InputError(f"{who}: basis holds NaN or infinite coordinates")
    if M.ndim != 3 or M.shape[2] != 3 or M.shape[1] != B.shape[1] or M.shape[0] < 1:
        raise InputError(f"{who}: measured has shape {M.shape}, expected (n_frames, {B.shape[1]}, 3)")
    present = np.isfinite(M).all(axis=2)
    if np.isinf(M).any():
        raise InputError(f"{who}: measured holds infinite coordinates; mark missing markers with NaN")
    if present.sum(axis=0).max(initial=0) == 0:
        raise InputError(f"{who}: no marker is measured in any frame")
    return B, M, present


class _Weights:
    """The batched affine weight solve with per-marker weights, the prior and the smoothing fixed per call."""

    def __init__(self, n_shapes, neutral, smooth, smooth_order, rate_hz, who):
        self.S, self.neutral, self.who = n_shapes, neutral, who
        self.smooth, self.smooth_order, self.rate_hz = smooth, smooth_order, rate_hz

    def __call__(self, Bh, target, present, w, ridge, *, residual=False):
        """Weights (n_frames, S) and solved (n_frames,); with ``residual`` also each marker's distance (mm)."""
        from facevis.kinematics.weights import solve_weights

        sq = np.sqrt(w)[None, :, None]
        use = present & (w > 0)[None, :]
        b = np.where(use[..., None], target * sq, np.nan)
        sol = solve_weights(Bh * sq, b, method="affine", ridge=ridge, reference=np.eye(self.S)[self.neutral],
                            smooth=self.smooth, smooth_order=self.smooth_order, rate_hz=self.rate_hz)
        K, solved = np.array(sol.weights), np.array(sol.solved)
        if not residual:
            return K, solved
        # the solver's residuals are of the scaled markers: sqrt(w_i) times the distance
        dist = np.asarray(sol.residual) / np.where(w > 0, np.sqrt(np.maximum(w, 1e-300)), 1.0)[None, :]
        if not use.all() and (present & (w <= 0)[None, :]).any():      # markers left out of the solve
            idx = np.flatnonzero(w <= 0)
            d = np.einsum("fs,smc->fmc", np.nan_to_num(K), Bh[:, idx]) - target[:, idx]
            left = np.sqrt(np.einsum("fmc,fmc->fm", d, d))
            left[~present[:, idx]] = np.nan
            dist[:, idx] = left
            dist[~solved] = np.nan
        return K, solved, dist


def _residuals(G, B, K, target, present):
    """Per frame and marker the residual vectors ``target - G(blend)`` (NaN where missing or unsolved)."""
    q = np.einsum("fs,smc->fmc", np.nan_to_num(K), B)
    r = target - apply_rigid(G[0], G[1], q)
    r[~present] = np.nan
    r[~np.isfinite(K).all(axis=1)] = np.nan
    return q, r


def _marker_rms(r):
    d2 = np.einsum("fmc,fmc->fm", np.nan_to_num(r), np.nan_to_num(r))
    n = np.isfinite(r).all(axis=2).sum(axis=0)
    out = np.full(r.shape[1], np.nan)
    out[n > 0] = np.sqrt(d2.sum(axis=0)[n > 0] / n[n > 0])
    return out


def _robust(rms_i, allowed, k=ROBUST_K):
    w = np.where(allowed, 1.0, 0.0)
    ok = allowed & np.isfinite(rms_i)
    if ok.sum() < 2:
        return w
    med = float(np.median(rms_i[ok]))
    if med <= 0:
        return w
    limit = k * med
    big = ok & (rms_i > limit)
    w[big] = (limit / rms_i[big]) ** 2
    return w


def _offsets(r):
    """Each marker's mean residual over the frames that saw it (0 for a marker never seen)."""
    n = np.isfinite(r).all(axis=2).sum(axis=0)
    o = np.zeros((r.shape[1], 3))
    have = n > 0
    o[have] = np.nansum(r, axis=0)[have] / n[have, None]
    return o


def _shape_free(Bh, neutral, keep, trust):
    """An orthonormal basis ``(3 m, k)`` of the offset fields that no change of the weights can make.

    A change ``dk`` of the weights (sum zero) moves the markers by the field
    ``sum_s dk_s (b_s - b_neutral)``; an offset along such a field cannot be told
    from a weight, so the offsets are kept orthogonal to them (on the markers
    ``keep``; the others' offsets are zero here), in the metric of ``trust``
    (per marker, the robust weights of the registration): a marker that no shape
    fitted before its offset was calibrated does not decide what the weights are.
    """
    S, m = Bh.shape[:2]
    D = np.stack([(Bh[s] - Bh[neutral]).reshape(-1) for s in range(S) if s != neutral], axis=1) if S > 1 else \
        np.zeros((3 * m, 0))
    rows = np.repeat(keep, 3)
    WD = (D * np.repeat(trust, 3)[:, None])[rows]
    Q = np.zeros((3 * m, 0))
    if rows.any():
        # {o : D^T W o = 0}: the null space of (W D)^T
        U, sv, _ = np.linalg.svd(WD, full_matrices=True)
        rank = int((sv > sv[0] * 1e-10).sum()) if sv.size and sv[0] > 0 else 0
        Q = np.zeros((3 * m, U.shape[1] - rank))
        Q[rows] = U[:, rank:]
    return Q


def _project_offsets(o, Bh, neutral, keep, trust):
    """``o`` with its part along the fields the weights can make taken out (markers ``keep``; the rest as given)."""
    Q = _shape_free(Bh, neutral, keep, trust)
    flat = o.reshape(-1).copy()
    rows = np.repeat(keep, 3)
    flat[rows] = (Q @ np.linalg.lstsq(Q, flat, rcond=None)[0])[rows] if Q.shape[1] else 0.0
    return flat.reshape(o.shape)


def _offsets_exact(Bh, groups, w, ridge, neutral, trust, measured):
    """The offsets that, with each frame's weights eliminated, minimize the joint objective exactly (``G`` held).

    Per pattern of present markers ``p``, minimizing over a frame's weights leaves
    ``(y - M rho)^T H (y - M rho)`` with ``H = I - M (M^T M + ridge I)^-1 M^T`` (``M`` the
    affine design of the pattern, ``y`` the frame's scaled markers minus offsets and the
    constant of the affine elimination): a quadratic in the offsets, summed over the
    frames (only their sum enters) and solved in the space of offset fields without net
    rigid motion.
    """
    S, m = Bh.shape[:2]
    sq = np.repeat(np.sqrt(w), 3)
    A = Bh.transpose(1, 2, 0).reshape(3 * m, S) * sq[:, None]
    k0 = np.full(S, 1.0 / S)
    N = _null_one(S)
    rho = N.T @ (np.eye(S)[neutral] - k0)
    Hs = np.zeros((3 * m, 3 * m))
    h = np.zeros(3 * m)
    for g in groups:
        rows = g.rows
        Mp = A[rows] @ N
        n = Mp.shape[1]
        H = np.eye(rows.size) - Mp @ np.linalg.pinv(Mp.T @ Mp + ridge * np.eye(n)) @ Mp.T if n else \
            np.eye(rows.size)
        ysum = sq[rows] * g.s1 - g.n * (A[rows] @ k0 + Mp @ rho)
        Hs[np.ix_(rows, rows)] += g.n * H
        h[rows] += H @ ysum
    # an offset field the blend itself can make (a difference of shapes) is left to the weights
    Q = _shape_free(Bh, neutral, (w > 0) & measured, trust)      # a marker never seen has no offset
    L = Q.T @ (sq[:, None] * Hs * sq[None, :]) @ Q
    return (Q @ np.linalg.lstsq(L, Q.T @ (sq * h), rcond=None)[0]).reshape(m, 3)


def _tangents(normals):
    """Two unit vectors ``(S, m, 3, 2)`` across each normal ``(S, m, 3)``: the plane a node may slide in."""
    n = np.asarray(normals, dtype=np.float64)
    n = n / np.linalg.norm(n, axis=-1, keepdims=True)
    helper = np.where(np.abs(n[..., :1]) < 0.9, [1.0, 0.0, 0.0], [0.0, 1.0, 0.0])
    a = np.cross(n, helper)
    a /= np.linalg.norm(a, axis=-1, keepdims=True)
    b = np.cross(n, a)
    return np.stack([a, b], axis=-1)


def _node_offsets(k2, ky, k1, B0, G, o, T, w, mu, neutral=0, centred=False):
    """Each marker's node on every scan slid along the scan's surface to where the recording puts it.

    Per marker ``i`` (with ``k2``: the sum over its frames of ``k k^T``, ``ky``: of
    ``k m_i^T``, ``k1``: of ``k``; centred head frame): the slides ``d_s,i = T_s,i a_s,i``
    (``T``: the tangent planes) minimize ``w_i sum_f |G(sum_s k_f,s (b_s,i + d_s,i)) + o_i -
    m_f,i|^2 + mu sum_s |a_s,i|^2``, one ``(2 S)``-square solve per marker, then kept apart
    from the slides that a change of the weights would make up for.
    """
    S, m = B0.shape[:2]
    R, t = G
    a = np.zeros((S, m, 2))
    for i in range(m):
        if w[i] <= 0 or not np.any(k2[i]):
            continue
        Ti = T[:, i]                                        # (S, 3, 2)
        # the residual target in the common frame: R^T (m - o - t) - sum_s k_s b_s, summed with k
        c = (ky[i] - np.outer(k1[i], o[i] + t)) @ R - k2[i] @ B0[:, i]        # (S, 3)
        g = np.einsum("sca,sc->sa", Ti, c).reshape(-1)
        H = np.einsum("st,sca,tcb->satb", k2[i], Ti, Ti).reshape(2 * S, 2 * S)
        if centred:     # the slides sum to zero over the shapes: what all scans share is the offset's
            C = Ti.transpose(1, 0, 2).reshape(3, 2 * S)
            kkt = np.block([[w[i] * H + mu * np.eye(2 * S), C.T], [C, np.zeros((3, 3))]])
            a[:, i] = np.linalg.lstsq(kkt, np.r_[w[i] * g, np.zeros(3)], rcond=None)[0][:2 * S].reshape(S, 2)
        else:
            a[:, i] = np.linalg.solve(w[i] * H + mu * np.eye(2 * S), w[i] * g).reshape(S, 2)
    # Slides along the differences of the shapes trade with the weights (scaling every shape's difference
    # from neutral by 1 + e and the weights' by 1 / (1 + e) changes no marker): they are left out.
    active = (w > 0) & np.array([np.any(k2[i]) for i in range(m)])
    a[:, ~active] = 0.0
    D = (B0 - B0[neutral])[:, active]
    for s in range(S):
        modes = np.einsum("mca,tmc->mat", T[s][active], np.delete(D, neutral, axis=0))
        modes = modes.reshape(2 * int(active.sum()), -1)
        if modes.size and np.any(modes):
            part = a[s][active].reshape(-1)
            a[s][active] = (part - modes @ np.linalg.lstsq(modes, part, rcond=None)[0]).reshape(-1, 2)
    return np.einsum("smca,sma->smc", T, a)


def _correlation_time(r) -> float:
    """The residuals' integrated autocorrelation time in frames (median over the markers, >= 1).

    ``r`` (n_frames, m, 3), NaN where missing: each marker's residual vectors, less
    their mean, with the trace of their autocovariance (so that no axis of the lab
    matters) summed up to its first negative lag.
    """
    F = r.shape[0]
    if F < 4:
        return 1.0
    seen = np.isfinite(r).any(axis=(0, 2))
    if not seen.any():
        return 1.0
    r = r[:, seen]
    x = np.nan_to_num(r - np.nanmean(r, axis=0))
    # the autocovariance summed over chunks of the recording (lags up to a chunk's length): O(F log chunk)
    L = min(F, 4096)
    n = 1 << int(np.ceil(np.log2(2 * L)))
    ac = np.zeros((L, r.shape[1]))
    for start in range(0, F - L + 1, L):
        spec = np.fft.rfft(x[start:start + L], n=n, axis=0)
        ac += np.fft.irfft(spec * np.conj(spec), n=n, axis=0)[:L].sum(axis=2)      # trace over x, y, z
    F = L
    taus = []
    for j in range(ac.shape[1]):
        if ac[0, j] <= 0:
            continue
        rho = ac[:, j] / ac[0, j]
        neg = np.flatnonzero(rho < 0)
        end = int(neg[0]) if neg.size else F
        taus.append(1.0 + 2.0 * float(rho[1:end].sum()))
    return float(np.clip(np.median(taus), 1.0, F)) if taus else 1.0


def _sigma2(r, w):
    d2 = np.einsum("fmc,fmc->fm", np.nan_to_num(r), np.nan_to_num(r))
    valid = np.isfinite(r).all(axis=2)
    den = 3.0 * float((valid * w[None, :]).sum())
    return float((d2 * w[None, :]).sum()) / den if den > 0 else 0.0


def _alternate(state, solve_k, B, Mc, present, allowed, base, neutral, prior_sd, offsets, robust, max_iter, tol,
               T=None, node_sd=None):
    """The alternation over the frames: weights, then ``G`` (the nodes, the offsets), then the marker weights."""
    S, m = B.shape[:2]
    B0 = B
    G, o, w, ridge = state["G"], state["o"], state["w"], state["ridge"]
    delta = state.get("delta", np.zeros_like(B0))
    B = B0 + delta
    iterations, converged = 0, False
    trust = None

    def objective(r, K, ridge):
        d2 = np.einsum("fmc,fmc->fm", np.nan_to_num(r), np.nan_to_num(r))
        dk = np.nan_to_num(K) - np.eye(S)[neutral]
        return float((d2 * w[None, :]).sum()) + ridge * float(np.einsum("fs,fs->", dk, dk))

    phases = state.get("phases") or (["registration"] + (["calibration"] if T is not None or offsets else []))
    for phase in phases:
        previous = math.inf
        for _ in range(max_iter):
            iterations += 1
            Bh = apply_rigid(G[0], G[1], B)
            K, solved = solve_k(Bh, Mc - o, present, w, ridge)
            q, r = _residuals(G, B, K, Mc - o, present)
            if phase == "calibration" and T is not None:
                Kz = np.nan_to_num(K)
                use = present & np.isfinite(K).all(axis=1)[:, None]
                target = np.where(use[..., None], Mc, 0.0)
                k2 = np.einsum("fi,fs,ft->ist", use, Kz, Kz)
                ky = np.einsum("fi,fs,fic->isc", use, Kz, target)
                k1 = np.einsum("fi,fs->is", use, Kz)
                delta = _node_offsets(k2, ky, k1, B0, G, o, T, w, _sigma2(r, w) * state.get("tau", 1.0) / node_sd ** 2,
                                      neutral, centred=offsets)
                B = B0 + delta
                q, r = _residuals(G, B, K, Mc - o, present)
            if phase == "registration":
                valid = np.isfinite(r).all(axis=2) & (w > 0)[None, :]
                ww = np.broadcast_to(w[None, :], valid.shape)[valid]
                G = kabsch(q[valid], (Mc - o)[valid], weights=ww)
            elif offsets:
                if trust is None:
                    trust = w.copy()
                Bh = apply_rigid(G[0], G[1], B)
                o = _project_offsets(_offsets(r + o), Bh, neutral, (w > 0) & present.any(axis=0), trust)  # raw residual
            q, r = _residuals(G, B, K, Mc - o, present)
            if robust:
                w = _robust(_marker_rms(r), allowed)
            ridge = 0.0 if prior_sd is None else _sigma2(r, w) / prior_sd ** 2
            value = objective(r, K, ridge)
            converged = abs(previous - value) <= tol * max(value, 1e-300) or value <= 1e-24
            if converged:
                break
            previous = value
    state.update(G=G, o=o, w=w, ridge=ridge, delta=delta)
    return iterations, converged


class _Group:
    """The frames of one pattern of present markers, by their moments: count, sum and sum of outer products."""

    def __init__(self, pattern, n, s1, S2):
        self.pattern = pattern
        self.rows = (3 * np.flatnonzero(pattern)[:, None] + np.arange(3)).reshape(-1)
        self.n = int(n)
        self.s1 = s1[self.rows]
        self.S2 = S2[np.ix_(self.rows, self.rows)]


def _groups(Mc, present):
    """The moments of every pattern of present markers; the largest one's as the whole less the others (no copy)."""
    from facevis.kinematics.weights import pattern_groups

    y = np.where(present[..., None], Mc, 0.0).reshape(Mc.shape[0], -1)
    groups = [(p, f) for p, f in pattern_groups(present) if p.any()]
    if not groups:
        return []
    moments = []
    for pattern, frames in groups[1:]:
        yy = y[frames]
        moments.append((pattern, frames.size, yy.sum(axis=0), yy.T @ yy))
    # missing markers are zeros in y: the others' sums subtract exactly from the totals
    s1 = y.sum(axis=0) - sum((mo[2] for mo in moments), np.zeros(y.shape[1]))
    S2 = y.T @ y - sum((mo[3] for mo in moments), np.zeros((y.shape[1], y.shape[1])))
    first = groups[0]
    return [_Group(first[0], first[1].size, s1, S2)] + [_Group(p, n, a, b) for p, n, a, b in moments]


def _group_stats(g, Bc, Bh_flat, o_flat, sq_flat, ridge, neutral, S):
    """The linear map from a frame's markers to its weights (``k = L y + l0``) and the sums it gives.

    ``Bc``: the design of the common-frame basis (3 m, S); ``Bh_flat`` that of the head-frame basis.
    Returns None when the pattern does not determine the weights.
    """
    rows = g.rows
    D = sq_flat[rows]
    A = Bh_flat[rows]                                   # (r, S), head frame (centred)
    At = D[:, None] * A
    k0 = np.full(S, 1.0 / S)
    N = _null_one(S)
    M = At @ N
    c0 = At @ k0
    e0 = np.eye(S)[neutral]
    rho = N.T @ (e0 - k0)
    n_free = M.shape[1]
    MtM = M.T @ M + ridge * np.eye(n_free)
    if n_free:
        s = np.linalg.svd(MtM, compute_uv=False)
        if not s[-1] > s[0] * 1e-13 or D.sum() == 0:
            return None
        Wm = np.linalg.inv(MtM)
    else:
        Wm = np.zeros((0, 0))
    P = N @ Wm @ M.T                                    # (S, r)
    p0 = k0 + N @ Wm @ (ridge * rho - M.T @ c0)
    L = P * D[None, :]
    l0 = p0 - L @ o_flat[rows]
    n, s1, S2 = g.n, g.s1, g.S2
    k1 = L @ s1 + n * l0                                 # sum of k
    Ls1 = L @ s1
    k2 = L @ S2 @ L.T + np.outer(Ls1, l0) + np.outer(l0, Ls1) + n * np.outer(l0, l0)
    ky = L @ S2 + np.outer(l0, s1)                       # sum of k y^T (S, r)
    # residual e = y - o - A k = T y - tau
    T = np.eye(rows.size) - A @ L
    tau = o_flat[rows] + A @ l0
    Ts1 = T @ s1
    diag_E2 = np.einsum("ij,jk,ik->i", T, S2, T) - 2.0 * Ts1 * tau + n * tau * tau
    return {"k1": k1, "k2": k2, "ky": ky, "diag_E2": diag_E2, "e1": Ts1 - n * tau, "L": L, "l0": l0}


def _null_one(S):
    """An orthonormal basis ``(S, S - 1)`` of the weight changes that keep the sum (as the affine solve's)."""
    return np.linalg.svd(np.ones((1, S)))[2][1:].T


def _by_moments(state, B, Mc, present, allowed, base, neutral, prior_sd, offsets, robust, max_iter, tol,
                T=None, node_sd=None):
    """The alternation on sufficient statistics: one pass over the frames, then work independent of their number.

    Per pattern of present markers the weights of a frame are a linear function
    of its markers (``k = L y + l0``), so every sum the alternation needs (the
    cross-covariance of ``G``'s Procrustes, each marker's squared residual, the
    prior's term) follows from the count, sum and sum of outer products of the
    pattern's frames.
    """
    S, m = B.shape[:2]
    B0 = B
    G, o, w, ridge = state["G"], state["o"], state["w"], state["ridge"]
    delta = state.get("delta", np.zeros_like(B0))
    B = B0 + delta
    if "groups" not in state:
        state["groups"] = _groups(Mc, present)
    groups = state["groups"]
    Bc = B.transpose(1, 2, 0).reshape(3 * m, S)          # design of the common-frame basis
    e0 = np.eye(S)[neutral]
    sigma2 = 0.0
    iterations, converged = 0, False
    trust = None
    scale = max(float(np.sqrt((base ** 2).sum(axis=1).mean())), 1.0)     # mm: a rotation's reach over the face
    step = math.inf

    def stats(G, o, w, ridge):
        Bh_flat = apply_rigid(G[0], G[1], B).transpose(1, 2, 0).reshape(3 * m, S)
        sq = np.repeat(np.sqrt(w), 3)
        return [(g, _group_stats(g, Bc, Bh_flat, o.reshape(-1), sq, ridge, neutral, S)) for g in groups]

    def marker_sums(st):
        sse, n = np.zeros(m), np.zeros(m)
        prior = 0.0
        for g, r in st:
            if r is None:
                continue
            idx = np.flatnonzero(g.pattern)
            sse[idx] += r["diag_E2"].reshape(-1, 3).sum(axis=1)
            n[idx] += g.n
            prior += float(np.trace(r["k2"]) - 2.0 * e0 @ r["k1"] + g.n)
        return sse, n, prior

    def procrustes(st, o, w):
        wt, sq_, su, H = 0.0, np.zeros(3), np.zeros(3), np.zeros((3, 3))
        for g, r in st:
            if r is None:
                continue
            idx = np.flatnonzero(g.pattern)
            wi = w[idx]
            Bp = Bc.reshape(m, 3, S)[idx]                          # (p, 3, S)
            ky = r["ky"].reshape(S, idx.size, 3)                    # (S, p, 3)
            wt += float(wi.sum()) * g.n
            sq_ += np.einsum("i,ics,s->c", wi, Bp, r["k1"])
            su += np.einsum("i,ic->c", wi, g.s1.reshape(-1, 3) - g.n * o[idx])
            H += np.einsum("i,ics,sid->cd", wi, Bp, ky) - np.einsum("i,ics,s,id->cd", wi, Bp, r["k1"], o[idx])
        qbar, ubar = sq_ / wt, su / wt
        Hc = H - wt * np.outer(qbar, ubar)
        U, _, Vt = np.linalg.svd(Hc)
        d = np.sign(np.linalg.det(U) * np.linalg.det(Vt)) or 1.0
        R = Vt.T @ np.diag([1.0, 1.0, d]) @ U.T
        return R, ubar - R @ qbar

    def update(st):
        nonlocal w, ridge, sigma2
        sse, n, prior = marker_sums(st)
        sse = np.maximum(sse, 0.0)          # exact data: the sums' rounding may dip below zero
        prior = max(prior, 0.0)
        rms_i = np.full(m, np.nan)
        rms_i[n > 0] = np.sqrt(sse[n > 0] / n[n > 0])
        value = float((w * sse).sum()) + ridge * prior
        if robust:
            w = _robust(rms_i, allowed)
        den = 3.0 * float((w * n).sum())
        sigma2 = float((w * sse).sum()) / den if den > 0 else 0.0
        ridge = 0.0 if prior_sd is None else sigma2 / prior_sd ** 2
        return value

    def node_sums(st):
        k2, ky, k1 = np.zeros((m, S, S)), np.zeros((m, S, 3)), np.zeros((m, S))
        for g, r in st:
            if r is None:
                continue
            for a, i in enumerate(np.flatnonzero(g.pattern)):
                k2[i] += r["k2"]
                ky[i] += r["ky"][:, 3 * a:3 * a + 3]
                k1[i] += r["k1"]
        return k2, ky, k1

    phases = state.get("phases") or (["registration"] + (["calibration"] if T is not None or offsets else []))
    for phase in phases:
        previous = math.inf
        for _ in range(max_iter):
            iterations += 1
            if phase == "registration":
                G_new = procrustes(stats(G, o, w, ridge), o, w)
                step = float(rotation_angle(G_new[0] @ G[0].T)) * scale + float(np.linalg.norm(G_new[1] - G[1]))
                G = G_new
            step = step if phase == "registration" else 0.0
            if phase == "calibration" and T is not None:
                if sigma2 == 0.0:
                    update(stats(G, o, w, ridge))
                mu = sigma2 * state.get("tau", 1.0) / node_sd ** 2
                new = _node_offsets(*node_sums(stats(G, o, w, ridge)), B0, G, o, T, w, mu, neutral, centred=offsets)
                # over-relaxed: the slides and the weights converge together slowly (a ratio near 0.95 per
                # round on the digital speaker); the same fixed point, reached in a fraction of the rounds
                new = delta + RELAX * (new - delta) if iterations > 1 and np.any(delta) else new
                step = float(np.linalg.norm(new - delta, axis=2).max())
                delta = new
                B = B0 + delta
                Bc = B.transpose(1, 2, 0).reshape(3 * m, S)
            if phase == "calibration" and offsets:
                Bh = apply_rigid(G[0], G[1], B)
                o_previous = o
                if trust is None:
                    trust = w.copy()                  # the robust weights of the markers before their offsets
                o = _offsets_exact(Bh, groups, w, ridge, neutral, trust, present.any(axis=0))
                excluded = (w <= 0) & present.any(axis=0)
                if excluded.any():                 # not in the solve: their offset is their mean residual
                    # the solve without them (their columns of the weights' map are zero), their offset zeroed
                    st = stats(G, np.where(excluded[:, None], 0.0, o), w, ridge)
                    o = o.copy()
                    for i in np.flatnonzero(excluded):
                        tot, cnt = np.zeros(3), 0
                        for g, r in st:
                            if r is not None and g.pattern[i]:
                                a = int(np.flatnonzero(np.flatnonzero(g.pattern) == i)[0])
                                tot += r["e1"][3 * a:3 * a + 3]
                                cnt += g.n
                        o[i] = tot / max(cnt, 1)
                step = max(step, float(np.linalg.norm(o - o_previous, axis=1).max()))
            w_previous = w
            value = update(stats(G, o, w, ridge))
            step = max(step, float(np.abs(w - w_previous).max()) * scale)
            # the sums carry the rounding of the moments (about 1e-12 of them): stop on the steps too
            converged = abs(previous - value) <= tol * max(value, 1e-300) or value <= 1e-24 or step <= 1e-8 * scale
            if converged:
                break
            previous = value
    state.update(G=G, o=o, w=w, ridge=ridge, delta=delta)
    return iterations, converged


def solve_joint(basis, measured, *, neutral: int = 0, prior_sd: float | None = 0.5, offsets: bool = True,
                robust: bool = True, exclude=None, normals=None, node_sd: float = NODE_SD, smooth: float = 0.0,
                smooth_order: int = 2, rate_hz: float | None = None, max_iter: int = 200,
                tol: float = 1e-9) -> JointSolution:
    """The rigid registration ``G``, the affine weights of every frame and the markers' offsets, together.

    See the module docstring for the model and its objective.

    Parameters
    ----------
    basis : array_like (n_shapes, n_markers, 3)
        The basis shapes' marker nodes in one common scan frame (:func:`align_scans`), mm.
    measured : array_like (n_frames, n_markers, 3)
        The face markers in the head frame, NaN where missing.
    neutral : int
        The shape the prior pulls toward (the rest posture).
    prior_sd : float or None
        Standard deviation of the prior on each weight around neutral; None for no prior.
    offsets : bool
        Calibrate a constant offset per marker.
    robust : bool
        Weight down markers whose residual stays far above the others'.
    exclude : array_like (n_markers,) of bool, optional
        Markers given no weight at all (a hand-made exclusion list; their residuals are still computed).
    normals : array_like (n_shapes, n_markers, 3), optional
        The surface normals of the basis shapes at their marker nodes (common frame).  Given, each
        marker's node on each shape is calibrated: slid along that shape's surface (in its tangent
        plane) to where the recording puts the marker, with a Gaussian prior of ``node_sd`` mm per
        direction (the marks' error on a scan).
    node_sd : float
        See ``normals``.
    smooth, smooth_order, rate_hz
        Temporal smoothing of the weights (:func:`facevis.kinematics.weights.solve_weights`).
    max_iter, tol
        Alternation rounds per phase, and the relative change of the objective that stops them.

    Returns
    -------
    JointSolution

    Raises
    ------
    InputError
        On mismatched or non-finite inputs, an unknown neutral shape, a prior
        that is not a positive number, or fewer than 3 usable markers.

    Examples
    --------
    >>> import numpy as np
    >>> rng = np.random.default_rng(2)
    >>> basis = rng.normal(size=(3, 8, 3)) * 20
    >>> k = np.c_[np.ones(5), rng.normal(size=(5, 2)) * 0.3]
    >>> k[:, 0] -= k[:, 1:].sum(axis=1)
    >>> c, s = np.cos(0.3), np.sin(0.3)
    >>> R = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    >>> measured = np.einsum("fs,smc->fmc", k, basis) @ R.T + [10.0, 0, 500.0]
    >>> sol = solve_joint(basis, measured, offsets=False)
    >>> bool(np.abs(sol.weights - k).max() < 1e-6), bool(np.allclose(sol.R, R))
    (True, True)
    """
    who = "solve_joint"
    B, M, present = _check_inputs(basis, measured, who)
    S, m = B.shape[:2]
    if isinstance(neutral, bool) or not isinstance(neutral, int | np.integer) or not 0 <= neutral < S:
        raise InputError(f"{who}: neutral must be a shape index 0..{S - 1}, got {neutral!r}")
    if prior_sd is not None and (isinstance(prior_sd, bool) or not isinstance(prior_sd, int | float)
                                 or not math.isfinite(prior_sd) or prior_sd <= 0):
        raise InputError(f"{who}: prior_sd must be a positive number or None, got {prior_sd!r}")
    allowed = np.ones(m, dtype=bool)
    if exclude is not None:
        ex = np.asarray(exclude)
        if ex.shape != (m,) or ex.dtype != np.bool_:
            raise InputError(f"{who}: exclude must be {m} booleans (one per marker)")
        allowed &= ~ex
    if (allowed & present.any(axis=0)).sum() < 3:
        raise InputError(f"{who}: fewer than 3 markers are measured and not excluded; the registration needs 3")
    T = None
    if normals is not None:
        nrm = np.asarray(normals, dtype=np.float64)
        if nrm.shape != B.shape or not np.isfinite(nrm).all() or (np.linalg.norm(nrm, axis=-1) < 1e-9).any():
            raise InputError(f"{who}: normals must be finite, non-zero vectors of shape {B.shape}")
        if isinstance(node_sd, bool) or not isinstance(node_sd, int | float) or not math.isfinite(node_sd) \
                or node_sd <= 0:
            raise InputError(f"{who}: node_sd must be a positive number of mm, got {node_sd!r}")
        T = _tangents(nrm)

    # about the centroid of the measured markers (no precision lost to a far lab origin)
    M = np.where(present[..., None], M, np.nan)             # a marker with one NaN coordinate is missing
    centre = np.nanmean(M.reshape(-1, 3), axis=0)
    Mc = M - centre
    count = present.sum(axis=0)
    base = np.zeros((m, 3))
    base[count > 0] = np.nansum(Mc, axis=0)[count > 0] / count[count > 0, None]
    solve_k = _Weights(S, int(neutral), float(smooth), smooth_order, rate_hz, who)
    w = allowed.astype(np.float64)
    use0 = allowed & (count > 0)
    G = kabsch(B.mean(axis=0)[use0], base[use0])
    o = np.zeros((m, 3))

    state = {"G": G, "o": o, "w": w, "ridge": 0.0}
    args = (B, Mc, present, allowed, base, int(neutral), prior_sd, offsets, robust, max_iter, tol)
    iterations, converged, tau = 0, True, 1.0
    later = ["calibration"] if T is not None or offsets else []
    for phases in (["registration"], later):
        if not phases:
            continue
        state["phases"] = phases
        if phases[0] != "registration":
            # the residuals' correlation time: how many frames count as one independent observation (a local
            # property of the recording: measured on its first TAU_FRAMES frames)
            Bh = apply_rigid(state["G"][0], state["G"][1], B)
            part = slice(0, TAU_FRAMES)
            K, _ = solve_k(Bh, (Mc - state["o"])[part], present[part], state["w"], state["ridge"])
            tau = _correlation_time(_residuals(state["G"], B, K, (Mc - state["o"])[part], present[part])[1])
            state["tau"] = tau
        if smooth > 0:      # frames coupled in time: alternate over the frames themselves
            n, ok = _alternate(state, solve_k, *args, T=T, node_sd=node_sd)
        else:               # frames independent: alternate on the moments of the markers, per missing-marker pattern
            n, ok = _by_moments(state, *args, T=T, node_sd=node_sd)
        iterations, converged = iterations + n, converged and ok
    G, o, w, ridge = state["G"], state["o"], state["w"], state["ridge"]
    delta = state.get("delta", np.zeros_like(B))
    B = B + delta
    Bh = apply_rigid(G[0], G[1], B)
    K, solved, dist = solve_k(Bh, Mc - o, present, w, ridge, residual=True)
    d2 = dist * dist                                     # NaN where missing or unsolved
    fin = np.isfinite(d2)
    sse = np.where(fin, d2, 0.0).sum(axis=0)
    n_i = fin.sum(axis=0)
    rms_i = np.full(m, np.nan)
    rms_i[n_i > 0] = np.sqrt(sse[n_i > 0] / n_i[n_i > 0])
    rms = float(np.sqrt(sse.sum() / n_i.sum())) if n_i.sum() else math.nan
    den = 3.0 * float((w * n_i).sum())
    sigma = math.sqrt(float((w * sse).sum()) / den) if den > 0 else 0.0
    R, t = G[0], G[1] + centre
    settings = {"registration": "joint", "method": "affine", "neutral": int(neutral),
                "prior_sd": None if prior_sd is None else float(prior_sd), "offsets": bool(offsets),
                "robust": bool(robust), "robust_k": ROBUST_K, "smooth": float(smooth),
                "smooth_order": int(smooth_order),
                "rate_hz": None if rate_hz is None else float(rate_hz),
                "excluded": [int(i) for i in np.flatnonzero(~allowed)],
                "nodes": T is not None, "node_sd_mm": float(node_sd) if T is not None else None,
                "correlation_frames": float(tau)}
    return JointSolution(weights=K, solved=solved, R=R, t=t, offsets=o, node_offsets=delta, marker_weights=w,
                         residual=dist,
                         rms_per_marker=rms_i, rms=rms, sigma_mm=sigma, ridge=ridge,
                         prior_sd=prior_sd, neutral=int(neutral), iterations=iterations, converged=converged,
                         settings=settings)


def _leave_one_out(sol: JointSolution, basis, M, present, who) -> np.ndarray:
    """Leave-one-marker-out errors ``(n_frames, m)`` of the frames ``M`` with the calibration of ``sol``."""
    S, m = basis.shape[:2]
    st = sol.settings
    solve_k = _Weights(S, sol.neutral, st.get("smooth", 0.0), st.get("smooth_order", 2), st.get("rate_hz"), who)
    Bh = sol.markers(basis)
    o = np.asarray(sol.offsets)
    w = np.asarray(sol.marker_weights)
    errors = np.full(M.shape[:2], np.nan)
    for i in range(m):
        if not present[:, i].any():
            continue
        pres = present.copy()
        pres[:, i] = False
        K, solved = solve_k(Bh, M - o, pres, w, sol.ridge)
        pred = np.nan_to_num(K) @ Bh[:, i, :] + o[i]
        d = np.linalg.norm(pred - M[:, i, :], axis=1)
        d[~solved | ~present[:, i]] = np.nan
        errors[:, i] = d
    return errors


def joint_held_out(solution: JointSolution, basis, measured, *, normals=None, blocks: int = 2) -> np.ndarray:
    """Leave-one-marker-out errors of a joint solve, each frame's from a calibration that never saw it.

    For each marker ``i`` the weights of every frame are solved again without
    it, and the model's marker ``i`` (its calibrated node blended, plus its
    offset) is held against the measured marker.  Without calibration
    (offsets, nodes) ``G`` and the prior are those of the solve.  With it, the
    recording is cut in ``blocks`` equal parts in time and the frames of each
    part are predicted by a joint solve of the other parts only (``G``, the
    calibration, the marker weights and the prior all made without them), so
    that no marker is predicted with a calibration made from the frames it is
    tested on.

    Parameters
    ----------
    solution : JointSolution
    basis, measured
        As given to :func:`solve_joint`.
    normals : array_like, optional
        As given to :func:`solve_joint` (needed when the solve calibrated the nodes).
    blocks : int
        Parts of the recording for the cross-validation of the calibration.

    Returns
    -------
    ndarray (n_frames, n_markers)
        mm; NaN where the marker is missing or the frame unsolved.
    """
    who = "joint_held_out"
    B, M, present = _check_inputs(basis, measured, who)
    st = solution.settings
    calibrated = bool(st.get("offsets")) or bool(st.get("nodes"))
    F, m = M.shape[:2]
    if st.get("nodes") and normals is None:
        raise InputError(f"{who}: the solve calibrated the nodes; pass the same normals")
    if not calibrated or blocks < 2 or F < 2 * blocks:
        return _leave_one_out(solution, B, M, present, who)
    exclude = np.zeros(m, dtype=bool)
    exclude[list(st.get("excluded", []))] = True
    block = np.minimum((np.arange(F) * blocks) // F, blocks - 1)
    errors = np.full((F, m), np.nan)
    for b in range(blocks):
        mine = block == b
        others = M.copy()
        others[mine] = np.nan
        if not np.isfinite(others).all(axis=2).any():
            continue
        sub = solve_joint(B, others, neutral=solution.neutral, prior_sd=solution.prior_sd, offsets=st["offsets"],
                          robust=st["robust"], exclude=exclude if exclude.any() else None,
                          normals=normals if st.get("nodes") else None,
                          node_sd=NODE_SD if st.get("node_sd_mm") is None else st["node_sd_mm"],
                          smooth=st.get("smooth", 0.0), smooth_order=st.get("smooth_order", 2),
                          rate_hz=st.get("rate_hz"))
        errors[mine] = _leave_one_out(sub, B, M[mine], present[mine], who)
    return errors


def marker_flags(solution: JointSolution, names, *, postures=None, k: float = ROBUST_K,
                 offset_mm: float = OFFSET_FLAG_MM) -> dict:
    """Per marker: its residual, weight and offset, and what to check.

    ``"unfit"`` flags a marker whose RMS residual exceeds ``k`` times the median
    marker's in every posture of the recording (the frames grouped by their
    largest weight, ``postures`` naming the groups): no shape of the basis
    fits it, so its node is not where the marker sits.  ``"offset"`` flags a
    calibrated offset larger than ``offset_mm``: the marker sits that far from
    its node on every scan (a mark placed on the wrong spot, or a marker
    moved after the scans).

    Returns
    -------
    dict
        ``markers``: name to ``rms_mm``, ``weight``, ``offset_mm`` (vector),
        ``offset_norm_mm``, ``rms_per_posture_mm`` and ``flags``; ``flagged``:
        name to its list of flags (only the flagged ones).
    """
    names = list(names)
    K = np.asarray(solution.weights)
    res = np.asarray(solution.residual)
    S = K.shape[1]
    postures = list(postures) if postures is not None else [str(j) for j in range(S)]
    solved = np.asarray(solution.solved)
    dominant = np.where(solved, np.argmax(np.nan_to_num(K, nan=-np.inf), axis=1), -1)
    per_posture = {}
    large_everywhere = np.ones(len(names), dtype=bool)
    groups = 0
    for j in range(S):
        frames = dominant == j
        if frames.sum() < 3:
            continue
        r = res[frames]
        n = np.isfinite(r).sum(axis=0)
        rms = np.full(len(names), np.nan)
        rms[n > 0] = np.sqrt(np.nansum(r ** 2, axis=0)[n > 0] / n[n > 0])
        med = float(np.nanmedian(rms)) if np.isfinite(rms).any() else math.nan
        per_posture[postures[j]] = rms
        large_everywhere &= np.isfinite(rms) & (rms > k * med)
        groups += 1
    if groups == 0:
        large_everywhere[:] = False
    markers, flagged = {}, {}
    for i, name in enumerate(names):
        off = np.asarray(solution.offsets[i])
        flags = []
        if large_everywhere[i]:
            flags.append("unfit")
        if float(np.linalg.norm(off)) > offset_mm:
            flags.append("offset")
        rms_i = float(solution.rms_per_marker[i])
        markers[name] = {"rms_mm": rms_i if math.isfinite(rms_i) else None,
                         "weight": float(solution.marker_weights[i]),
                         "offset_mm": [float(v) for v in off], "offset_norm_mm": float(np.linalg.norm(off)),
                         "rms_per_posture_mm": {p: (float(v[i]) if math.isfinite(v[i]) else None)
                                                for p, v in per_posture.items()},
                         "flags": flags}
        if flags:
            flagged[name] = flags
    return {"markers": markers, "flagged": flagged, "unfit_k": k, "offset_flag_mm": offset_mm}


def basis_conditioning(basis, shapes, *, neutral: int = 0, collinear_cos: float = 0.95) -> dict:
    """How well the markers tell the shapes apart: the affine design's conditioning and near-collinear pairs.

    With affine weights what the markers see of shape ``s`` is its difference
    from neutral, ``d_s = b_s - b_neutral`` (``3 m`` numbers).  Reported: the
    singular values of the matrix of the ``d_s`` (mm) and its condition number,
    and every pair of shapes whose differences are nearly parallel
    (``|cos| >= collinear_cos``, one shape nearly a multiple of the other as
    the markers see them) or of nearly equal ``d`` (their distance, mm).

    Returns
    -------
    dict
        ``singular_values_mm``, ``condition_number``, ``pairs``: a list of
        ``{"shapes": [a, b], "cos": c, "distance_mm": d}`` sorted by ``|cos|``
        (the near-collinear ones, ``near_collinear`` True) and
        ``smallest_direction``: the weights' combination the markers see least.
    """
    B = np.asarray(basis, dtype=np.float64)
    shapes = list(shapes)
    S = B.shape[0]
    others = [j for j in range(S) if j != neutral]
    D = np.stack([(B[j] - B[neutral]).ravel() for j in others], axis=1) if others else np.zeros((3 * B.shape[1], 0))
    if D.shape[1]:
        U, s, Vt = np.linalg.svd(D, full_matrices=False)
        cond = float(s[0] / s[-1]) if s[-1] > 0 else math.inf
        direction = {shapes[others[a]]: float(v) for a, v in enumerate(Vt[-1])}
    else:
        s, cond, direction = np.zeros(0), 1.0, {}
    pairs = []
    norms = np.linalg.norm(D, axis=0)
    # pairs among all shapes: neutral's difference is 0, so pair it through distances only
    for a in range(S):
        for b in range(a + 1, S):
            da, db = (B[a] - B[neutral]).ravel(), (B[b] - B[neutral]).ravel()
            na, nb = np.linalg.norm(da), np.linalg.norm(db)
            cos = float(da @ db / (na * nb)) if na > 0 and nb > 0 else None
            dist = float(np.sqrt(np.mean(np.sum((B[a] - B[b]) ** 2, axis=1))))
            pairs.append({"shapes": [shapes[a], shapes[b]], "cos": cos, "distance_mm": dist,
                          "near_collinear": cos is not None and abs(cos) >= collinear_cos})
    pairs.sort(key=lambda p: -(abs(p["cos"]) if p["cos"] is not None else 0.0))
    return {"neutral": shapes[neutral], "singular_values_mm": [float(v) for v in s], "condition_number": cond,
            "difference_norms_mm": {shapes[j]: float(n) for j, n in zip(others, norms)},
            "smallest_direction": direction, "collinear_cos": collinear_cos, "pairs": pairs,
            "near_collinear": [p["shapes"] for p in pairs if p["near_collinear"]]}
