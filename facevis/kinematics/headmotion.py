"""Head-motion removal: face markers expressed in a frame that moves with the head.

The markers of a recording are measured in the *lab frame* of the tracker.
The head markers (forehead, temples) move rigidly with the skull; the face
markers move with the skull *and* with articulation.  Removing head motion
means expressing the face markers in a frame fixed to the skull.

The head frame
--------------
A *reference configuration* ``ref`` (h, 3) of the head markers defines it:
the head frame is the coordinate frame in which the head markers sit at
``ref``.  For every frame ``f`` the least-squares rigid transform
``(R_f, t_f)`` that carries the reference onto that frame's measured head
markers, ``p_lab ~ R_f ref + t_f`` (:func:`facevis.kinematics.rigid.kabsch_batch`), is
the *lab-from-head* pose of the head; a face marker in the head frame is

    ``p_head = R_f^T (p_lab - t_f)``.

With ``reference="first"`` (or a frame index) ``ref`` is the lab position of
the head markers at that frame, so the head frame is the lab frame frozen at
the head's pose in that frame (``R_f = I``, ``t_f = 0`` there, up to the
marker noise).  With ``reference="mean"`` (the default) ``ref`` is the mean
shape of the head-marker constellation over the whole recording (a
generalized Procrustes average, less noisy than any single frame) placed, by
one more Kabsch fit, onto the head markers of the *first complete frame* (the
first frame in which every head marker was seen); the head frame is again the
lab frame at the head's pose in that frame, in the least-squares sense.
With an array, ``ref`` is taken as given and the head frame is the frame of
that array.

Frames with fewer than 3 usable head markers (or collinear ones) have no
pose: they are flagged (``valid`` False), their transforms are NaN and their
face markers NaN.

Pose noise
----------
Each per-frame pose is fitted to noisy head markers, and its error reaches
every face marker multiplied by the lever arm from the head markers to the
face.  On the digital speaker (5 head markers on the forehead and temples,
nearly coplanar, 0.1 mm noise per axis, lips 80 mm below them) that adds
about 0.23 mm RMS to the 0.17 mm of each face marker's own noise.  Head
motion is slow compared with the 60 Hz frame rate, so ``smooth_pose``
(off by default, as in the paper) can smooth the poses in time
(:func:`smooth_poses`) before the face markers are moved.

Gap filling
-----------
With ``fill_gaps = g > 0`` a run of missing samples of one face marker *in
the head frame* (after head-motion removal) is filled when it is at most
``g`` frames long and has a valid sample on both sides (a run touching the
start or the end of the recording is never filled).  The filling is a cubic
spline (:class:`scipy.interpolate.CubicSpline`, not-a-knot) through the
nearest :data:`FILL_CONTEXT` valid samples on each side of the run (fewer
when fewer exist), evaluated at the missing frames, per coordinate.  Longer
runs stay NaN.  ``HeadMotion.filled`` marks every filled sample.  A frame
without a head pose is a missing sample of every face marker and is filled
by the same rule.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from facevis.errors import InputError
from facevis.io.markers import MarkerData
from facevis.kinematics.rigid import apply_rigid, invert_rigid, kabsch, kabsch_batch

__all__ = [
    "FILL_CONTEXT",
    "HeadMotion",
    "fill_short_gaps",
    "head_poses",
    "mean_configuration",
    "remove_head_motion",
    "smooth_poses",
    "to_head_frame",
]

#: Valid samples taken on each side of a gap for the cubic spline that fills it.
FILL_CONTEXT = 4


# ---------------------------------------------------------------------------------------------
# kernels


def _frames_array(positions, what: str) -> np.ndarray:
    try:
        pos = np.asarray(positions, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{what}: expected a numeric array, {exc}") from None
    if pos.ndim != 3 or pos.shape[2] != 3:
        raise InputError(f"{what}: expected shape (n_frames, n_markers, 3), got {pos.shape}")
    return pos


def head_poses(head_positions, reference) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per frame the lab-from-head pose that carries ``reference`` onto the head markers.

    Parameters
    ----------
    head_positions : array_like, shape (n, h, 3)
        Head markers per frame in the lab frame, NaN where missing.
    reference : array_like, shape (h, 3)
        The reference configuration (the head markers in the head frame);
        NaN rows are not used.

    Returns
    -------
    R : numpy.ndarray, shape (n, 3, 3)
        ``p_lab = R[f] p_head + t[f]``; NaN where ``valid`` is False.
    t : numpy.ndarray, shape (n, 3)
    valid : numpy.ndarray of bool, shape (n,)
        False where fewer than 3 usable, non-collinear head markers exist.
    rms : numpy.ndarray, shape (n,)
        RMS distance (mm) of the used head markers from the fitted
        reference, NaN where not valid.

    Examples
    --------
    >>> import numpy as np
    >>> ref = np.array([[0.0, 0, 0], [80, 0, 0], [0, 60, 0], [0, 0, 50]])
    >>> R, t, valid, rms = head_poses(np.stack([ref, ref + 1.0]), ref)
    >>> valid, t.round(12) + 0.0
    (array([ True,  True]), array([[0., 0., 0.],
           [1., 1., 1.]]))
    """
    pos = _frames_array(head_positions, "head_poses: head_positions")
    ref = np.asarray(reference, dtype=np.float64)
    R, t, valid = kabsch_batch(ref, pos)
    return R, t, valid, _fit_rms(R, t, valid, ref, pos)


def _fit_rms(R, t, valid, ref, pos) -> np.ndarray:
    """RMS distance per frame of the head markers from the posed reference (NaN where not valid)."""
    fitted = apply_rigid(np.where(valid[:, None, None], R, 0.0), np.where(valid[:, None], t, 0.0), ref)
    d2 = np.sum((fitted - pos) ** 2, axis=2)                      # NaN where a marker is missing
    used = np.isfinite(d2)
    n_used = used.sum(axis=1)
    rms = np.full(len(pos), np.nan)
    ok = valid & (n_used > 0)
    rms[ok] = np.sqrt(np.where(used, d2, 0.0).sum(axis=1)[ok] / n_used[ok])
    return rms


def to_head_frame(R, t, points) -> np.ndarray:
    """Lab points per frame expressed in the head frame, ``R[f]^T (p - t[f])``.

    Parameters
    ----------
    R : array_like, shape (n, 3, 3)
        Lab-from-head rotations (NaN for frames without a pose).
    t : array_like, shape (n, 3)
    points : array_like, shape (n, m, 3)
        Lab positions.

    Returns
    -------
    numpy.ndarray, shape (n, m, 3)
        Head-frame positions; NaN for missing points and frames without a
        pose.
    """
    Ri, ti = invert_rigid(R, t)
    return apply_rigid(Ri, ti, _frames_array(points, "to_head_frame: points"))


def mean_configuration(head_positions, *, iterations: int = 3) -> tuple[np.ndarray, int]:
    """The mean head-marker configuration, placed at the first complete frame.

    Parameters
    ----------
    head_positions : array_like, shape (n, h, 3)
        Head markers per frame, lab frame, NaN where missing.
    iterations : int, optional
        Rounds of generalized Procrustes averaging (default 3): align every
        frame with at least 3 head markers onto the current mean (Kabsch),
        average the aligned markers over frames (each marker over the frames
        that saw it), repeat.  The start is the first complete frame.

    Returns
    -------
    reference : numpy.ndarray, shape (h, 3)
        The mean configuration, moved by one final Kabsch fit onto the head
        markers of the first complete frame (so its frame is the lab frame at
        the head's pose in that frame).
    first_complete : int
        The index of that frame.

    Raises
    ------
    InputError
        When no frame holds every head marker.
    """
    pos = _frames_array(head_positions, "mean_configuration: head_positions")
    if not (isinstance(iterations, int | np.integer) and iterations >= 0):
        raise InputError(f"mean_configuration: iterations must be a non-negative int, got {iterations!r}")
    complete = np.flatnonzero(np.isfinite(pos).all(axis=(1, 2)))
    if complete.size == 0:
        raise InputError(f"no frame of {len(pos)} holds all {pos.shape[1]} head markers; give the reference "
                         "configuration or frame explicitly")
    f0 = int(complete[0])
    first = pos[f0].copy()
    ref = first
    for _ in range(iterations):
        R, t, valid = kabsch_batch(ref, pos)
        aligned = to_head_frame(R[valid], t[valid], pos[valid])       # (n_valid, h, 3), NaN where missing
        seen = np.isfinite(aligned[..., 0])
        ref = np.where(seen[..., None], aligned, 0.0).sum(axis=0) / seen.sum(axis=0)[:, None]
    if iterations:
        R0, t0 = kabsch(ref, first)
        ref = apply_rigid(R0, t0, ref)
    return ref, f0


def _valid_runs(valid: np.ndarray):
    edges = np.diff(np.concatenate(([0], valid.astype(np.int8), [0])))
    return zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1))


def smooth_poses(R, t, valid, window: int, *, center=(0.0, 0.0, 0.0)) -> tuple[np.ndarray, np.ndarray]:
    """Head poses smoothed in time by a cubic Savitzky-Golay filter.

    Parameters
    ----------
    R : array_like, shape (n, 3, 3)
        Lab-from-head rotations (NaN where not valid).
    t : array_like, shape (n, 3)
        Lab-from-head translations.
    valid : array_like of bool, shape (n,)
        Frames with a pose.
    window : int
        Filter length in frames, odd and at least 5 (0 returns copies).
    center : array_like, shape (3,), optional
        The head-frame point whose lab trajectory is smoothed as the
        translation part (use the centroid of the head markers, so that
        rotation and translation are smoothed about the head and not about a
        far-away origin).

    Returns
    -------
    R_s : numpy.ndarray, shape (n, 3, 3)
    t_s : numpy.ndarray, shape (n, 3)
        The smoothed poses; NaN where not valid.

    Notes
    -----
    Each run of consecutive valid frames is filtered on its own
    (:func:`scipy.signal.savgol_filter`, polynomial order 3, ``mode="interp"``,
    so the ends of a run are fitted, not padded): the rotation as the
    rotation vector of ``R[mid]^T R[f]`` relative to the run's middle frame,
    the translation as the lab trajectory ``R[f] c + t[f]`` of ``center``.
    A run shorter than ``window`` uses the longest odd window it holds; a run
    of fewer than 5 frames is left as it is.
    """
    from scipy.signal import savgol_filter
    from scipy.spatial.transform import Rotation

    R = np.array(R, dtype=np.float64)
    t = np.array(t, dtype=np.float64)
    valid = np.asarray(valid, dtype=bool)
    if R.shape[1:] != (3, 3) or t.shape != (len(R), 3) or valid.shape != (len(R),):
        raise InputError(f"smooth_poses: expected R (n, 3, 3), t (n, 3), valid (n,), got {R.shape}, {t.shape}, "
                         f"{valid.shape}")
    if not (isinstance(window, int | np.integer) and not isinstance(window, bool)
            and (window == 0 or (window >= 5 and window % 2 == 1))):
        raise InputError(f"smooth_pose must be 0 (off) or an odd number of frames >= 5, got {window!r}")
    c = np.asarray(center, dtype=np.float64).reshape(3)
    if window == 0:
        return R, t
    for s, e in _valid_runs(valid):
        length = e - s
        w = min(int(window), length if length % 2 else length - 1)
        if w < 5:
            continue
        mid = R[(s + e) // 2]
        rv = Rotation.from_matrix(np.swapaxes(mid, 0, 1) @ R[s:e]).as_rotvec()
        u = R[s:e] @ c + t[s:e]
        rv = savgol_filter(rv, w, 3, axis=0, mode="interp")
        u = savgol_filter(u, w, 3, axis=0, mode="interp")
        R[s:e] = mid @ Rotation.from_rotvec(rv).as_matrix()
        t[s:e] = u - R[s:e] @ c
    return R, t


def _runs(missing: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    edges = np.diff(np.concatenate(([0], missing.astype(np.int8), [0])))
    return np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)


def fill_short_gaps(positions, max_gap: int, *, context: int = FILL_CONTEXT) -> tuple[np.ndarray, np.ndarray]:
    """Short runs of missing samples filled by a local cubic spline in time.

    Parameters
    ----------
    positions : array_like, shape (n, m, 3)
        Marker trajectories at a constant rate, NaN where missing.
    max_gap : int
        Longest run (frames) that is filled; 0 fills nothing.
    context : int, optional
        Valid samples used on each side of a run (default
        :data:`FILL_CONTEXT`); fewer when fewer exist.

    Returns
    -------
    filled : numpy.ndarray, shape (n, m, 3)
        A copy with the short runs filled.
    mask : numpy.ndarray of bool, shape (n, m)
        True at every filled sample.

    Notes
    -----
    A run is filled only when it is at most ``max_gap`` frames long and has
    a valid sample before and after it.  The spline is
    :class:`scipy.interpolate.CubicSpline` (not-a-knot) through the nearest
    ``context`` valid samples on each side, against the frame index; with
    two samples in all it is a straight line, with three a parabola.

    Examples
    --------
    >>> import numpy as np
    >>> x = np.arange(10.0) ** 2
    >>> pos = np.stack([x, x, x], axis=-1)[:, None, :]
    >>> pos[4:6] = np.nan
    >>> out, mask = fill_short_gaps(pos, 3)
    >>> out[4:6, 0, 0].round(9), int(mask.sum())
    (array([16., 25.]), 2)
    """
    from scipy.interpolate import CubicSpline

    pos = _frames_array(positions, "fill_short_gaps: positions")
    if not (isinstance(max_gap, int | np.integer) and max_gap >= 0):
        raise InputError(f"fill_gaps must be a non-negative int (frames), got {max_gap!r}")
    if not (isinstance(context, int | np.integer) and context >= 1):
        raise InputError(f"fill context must be a positive int (samples), got {context!r}")
    out = pos.copy()
    mask = np.zeros(pos.shape[:2], dtype=bool)
    if max_gap == 0:
        return out, mask
    n = len(pos)
    for j in range(pos.shape[1]):
        missing = np.isnan(pos[:, j, 0])
        if not missing.any():
            continue
        valid_idx = np.flatnonzero(~missing)
        starts, ends = _runs(missing)
        for s, e in zip(starts, ends):
            if e - s > max_gap or s == 0 or e == n:
                continue
            k = np.searchsorted(valid_idx, s)                  # valid_idx[k-1] = s - 1, valid_idx[k] = e
            knots = valid_idx[max(0, k - context):k + context]
            spline = CubicSpline(knots, pos[knots, j], axis=0, bc_type="not-a-knot")
            frames = np.arange(s, e)
            out[frames, j] = spline(frames)
            mask[frames, j] = True
    return out, mask


# ---------------------------------------------------------------------------------------------
# the friendly function


@dataclass(frozen=True, eq=False, repr=False)
class HeadMotion:
    """The result of :func:`remove_head_motion` (arrays are read-only).

    Attributes
    ----------
    markers : MarkerData
        The face markers in the head frame (names: the face markers, in the
        order asked for), same rate, start time and source as the input;
        NaN where missing, in frames without a head pose and in gaps left
        unfilled.
    R : numpy.ndarray, shape (n_frames, 3, 3)
        Lab-from-head rotation per frame, ``p_lab = R[f] p_head + t[f]``;
        NaN where ``valid`` is False.
    t : numpy.ndarray, shape (n_frames, 3)
        Lab-from-head translation per frame (mm).
    valid : numpy.ndarray of bool, shape (n_frames,)
        True where the head pose was solved (at least 3 non-collinear head
        markers).
    rms : numpy.ndarray, shape (n_frames,)
        RMS (mm) of the head-marker fit residuals per frame, NaN where not
        valid.
    n_head : numpy.ndarray of int, shape (n_frames,)
        Head markers seen per frame.
    reference : numpy.ndarray, shape (h, 3)
        The head markers in the head frame (the reference configuration).
    head_names : tuple of str
        The head markers, in the order of ``reference``.
    reference_mode : str
        ``"mean"``, ``"first"``, ``"frame"`` or ``"array"``.
    reference_frame : int or None
        The frame whose head pose defines the head frame (the first complete
        frame for ``"mean"`` and ``"first"``, the given frame for
        ``"frame"``); None for ``"array"``.
    filled : numpy.ndarray of bool, shape (n_frames, n_face)
        True at the face-marker samples filled by gap filling.
    fill_gaps : int
        The longest gap (frames) that was allowed to be filled.
    smooth_pose : int
        The pose smoothing window in frames (0: none).
    """

    markers: MarkerData
    R: np.ndarray
    t: np.ndarray
    valid: np.ndarray
    rms: np.ndarray
    n_head: np.ndarray
    reference: np.ndarray
    head_names: tuple[str, ...]
    reference_mode: str
    reference_frame: int | None
    filled: np.ndarray
    fill_gaps: int
    smooth_pose: int = 0

    def __post_init__(self):
        for name in ("R", "t", "valid", "rms", "n_head", "reference", "filled"):
            arr = np.array(getattr(self, name), copy=True)
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)

    def __repr__(self) -> str:
        return (f"HeadMotion(n_frames={self.markers.n_frames}, face={len(self.markers.names)}, "
                f"head={len(self.head_names)}, invalid_frames={int((~self.valid).sum())}, "
                f"filled={int(self.filled.sum())}, reference={self.reference_mode!r})")

    def report(self) -> dict:
        """A JSON-ready summary.

        Returns
        -------
        dict
            ``head_markers``, ``face_markers``, ``reference`` (mode, frame,
            configuration in mm), ``n_frames``, ``n_invalid`` and
            ``invalid_frames`` (frames without a head pose),
            ``head_fit_rms_mm`` (``mean``, ``median``, ``max`` over valid
            frames), ``smooth_pose``, ``fill_gaps``, ``n_filled`` and ``filled`` (per face
            marker the list of filled frames), ``missing`` (per face marker
            the number of samples still missing).
        """
        ok = self.valid
        r = self.rms[ok]

        def stat(fn):
            return float(fn(r)) if r.size else None

        missing = self.markers.missing
        return {
            "head_markers": list(self.head_names),
            "face_markers": list(self.markers.names),
            "reference": {"mode": self.reference_mode, "frame": self.reference_frame,
                          "configuration_mm": {n: [float(v) for v in p]
                                               for n, p in zip(self.head_names, self.reference)}},
            "n_frames": int(self.markers.n_frames),
            "n_invalid": int((~ok).sum()),
            "invalid_frames": [int(i) for i in np.flatnonzero(~ok)],
            "head_fit_rms_mm": {"mean": stat(np.mean), "median": stat(np.median), "max": stat(np.max)},
            "smooth_pose": int(self.smooth_pose),
            "fill_gaps": int(self.fill_gaps),
            "n_filled": int(self.filled.sum()),
            "filled": {n: [int(i) for i in np.flatnonzero(self.filled[:, j])]
                       for j, n in enumerate(self.markers.names)},
            "missing": {n: int(missing[:, j].sum()) for j, n in enumerate(self.markers.names)},
        }


def _names(markers: MarkerData, names, what: str) -> list[str]:
    if isinstance(names, str):
        raise InputError(f"{what} markers must be a list of names, not one str {names!r}")
    names = list(names)
    unknown = [n for n in names if n not in markers.names]
    if unknown:
        where = f" in {markers.source}" if markers.source else ""
        raise InputError(f"{what} marker(s) {', '.join(map(repr, unknown))} not found{where}; the markers are "
                         f"{', '.join(markers.names)}")
    dupes = sorted({n for n in names if names.count(n) > 1})
    if dupes:
        raise InputError(f"{what} markers repeated: {', '.join(dupes)}")
    return names


def remove_head_motion(markers: MarkerData, *, head, face, reference="mean", fill_gaps: int = 0,
                       smooth_pose: int = 0, mean_iterations: int = 3) -> HeadMotion:
    """Face markers expressed in the head frame, frame by frame.

    Parameters
    ----------
    markers : MarkerData
        The recording, lab frame.
    head : list of str
        The head markers (at least 3; 4 or more make every frame robust to
        one dropout).
    face : list of str
        The face markers to express in the head frame.
    reference : {"mean", "first"} or int or array_like, optional
        What defines the head frame (module docstring): ``"mean"`` (default)
        the Procrustes-mean head-marker configuration placed at the first
        complete frame; ``"first"`` the head markers of the first complete
        frame; an int, the head markers of that frame (all must be present);
        an ``(h, 3)`` array, the head-marker positions in the head frame, in
        the order of ``head`` (NaN rows not used).
    fill_gaps : int, optional
        Fill runs of at most this many missing frames of a face marker (in
        the head frame) by a local cubic spline (module docstring); 0
        (default) fills nothing.
    smooth_pose : int, optional
        0 (default): every frame keeps its own least-squares pose, as in the
        paper.  An odd number of frames >= 5: the poses are smoothed in time
        by a cubic Savitzky-Golay filter of that length
        (:func:`smooth_poses`) before the face markers are moved, which
        cuts the head-marker noise that each per-frame pose carries into
        every face marker (module docstring, "Pose noise").
    mean_iterations : int, optional
        Procrustes rounds for ``reference="mean"`` (default 3).

    Returns
    -------
    HeadMotion
        Face markers in the head frame, per-frame poses, validity, head-fit
        RMS, the reference and the filled samples.

    Raises
    ------
    InputError
        Unknown, repeated or overlapping marker names, fewer than 3 head
        markers, a bad reference (unknown mode, frame out of range or
        missing head markers, wrong shape, collinear), a bad ``fill_gaps``.

    Examples
    --------
    >>> from facevis.io.markers import read_markers
    >>> from facevis.io.session import load_session
    >>> s = load_session("sample_data/digital_speaker/session.toml")
    >>> hm = remove_head_motion(read_markers(s.markers), head=s.head_markers, face=s.face_markers, fill_gaps=5)
    >>> hm.markers.names == s.face_markers, bool(hm.valid.all())
    (True, True)
    """
    if not isinstance(markers, MarkerData):
        raise InputError(f"remove_head_motion expects MarkerData, got {type(markers).__name__}")
    head = _names(markers, head, "head")
    face = _names(markers, face, "face")
    both = [n for n in head if n in face]
    if both:
        raise InputError(f"marker(s) {', '.join(both)} listed as both head and face markers")
    if not (isinstance(fill_gaps, int | np.integer) and not isinstance(fill_gaps, bool) and fill_gaps >= 0):
        raise InputError(f"fill_gaps must be a non-negative int (frames), got {fill_gaps!r}")
    if not (isinstance(smooth_pose, int | np.integer) and not isinstance(smooth_pose, bool)
            and (smooth_pose == 0 or (smooth_pose >= 5 and smooth_pose % 2 == 1))):
        raise InputError(f"smooth_pose must be 0 (off) or an odd number of frames >= 5, got {smooth_pose!r}")
    if len(head) < 3:
        raise InputError(f"{len(head)} head marker(s) given; the head pose needs at least 3")
    if not face:
        raise InputError("no face markers given")
    index = {n: i for i, n in enumerate(markers.names)}
    hpos = markers.positions[:, [index[n] for n in head]]
    fpos = markers.positions[:, [index[n] for n in face]]
    n = markers.n_frames

    if isinstance(reference, str):
        if reference == "mean":
            ref, ref_frame = mean_configuration(hpos, iterations=mean_iterations)
            mode = "mean"
        elif reference == "first":
            ref, ref_frame = mean_configuration(hpos, iterations=0)
            mode = "first"
        else:
            raise InputError(f"unknown reference {reference!r}; expected 'mean', 'first', a frame index or an "
                             "(h, 3) array")
    elif isinstance(reference, int | np.integer) and not isinstance(reference, bool):
        f = int(reference)
        if not -n <= f < n:
            raise InputError(f"reference frame {f} out of range for {n} frames")
        f %= n
        gone = [head[i] for i in np.flatnonzero(np.isnan(hpos[f, :, 0]))]
        if gone:
            raise InputError(f"reference frame {f} lacks head marker(s) {', '.join(gone)}; choose a frame where "
                             "all head markers are present")
        ref, ref_frame, mode = hpos[f].copy(), f, "frame"
    else:
        try:
            ref = np.array(reference, dtype=np.float64)
        except (TypeError, ValueError):
            raise InputError(f"reference must be 'mean', 'first', a frame index or an (h, 3) array, got "
                             f"{type(reference).__name__}") from None
        if ref.shape != (len(head), 3):
            raise InputError(f"reference array has shape {ref.shape}; expected ({len(head)}, 3), one row per "
                             "head marker")
        if np.isinf(ref).any():
            raise InputError("reference array must be finite or NaN")
        ref_frame, mode = None, "array"
    ref = np.where(np.isnan(ref).any(axis=1)[:, None], np.nan, ref)
    usable = np.isfinite(ref).all(axis=1)
    if usable.sum() < 3:
        raise InputError(f"the reference has {int(usable.sum())} usable head marker(s); at least 3 are needed")
    kabsch(ref, ref)                                   # raises InputError when the reference is collinear

    R, t, valid, rms = head_poses(hpos, ref)
    if smooth_pose:
        R, t = smooth_poses(R, t, valid, smooth_pose, center=ref[usable].mean(axis=0))
        rms = _fit_rms(R, t, valid, ref, hpos)
    face_head = to_head_frame(R, t, fpos)
    face_head, filled = fill_short_gaps(face_head, int(fill_gaps))

    out = MarkerData(face_head, tuple(face), markers.rate_hz, start_time_s=markers.start_time_s,
                     units=markers.units, source=markers.source)
    n_head = np.isfinite(hpos[..., 0]).sum(axis=1)
    return HeadMotion(markers=out, R=R, t=t, valid=valid, rms=rms, n_head=n_head, reference=ref,
                      head_names=tuple(head), reference_mode=mode, reference_frame=ref_frame, filled=filled,
                      fill_gaps=int(fill_gaps), smooth_pose=int(smooth_pose))
