"""Error fields: marker residuals spread into a smooth per-vertex error over the face.

The marker-based estimate
-------------------------
At every frame the solve leaves a residual at each face marker: the distance
(or the vector) from the synthesized marker node to the measured marker.
:func:`marker_error_field` spreads these ``m`` numbers over the ``n`` mesh
vertices with **Gaussian-windowed Shepard interpolation** (the default,
``method="shepard"``)::

    g_ij = exp(-d_ij^2 / (2 radius^2))          if d_ij <= reach * radius, else 0
    w_ij = g_ij / d_ij^power
    field_i = sum_j w_ij e_j / sum_j w_ij
    evidence_i = sum_j g_ij

where ``d_ij`` is the distance from vertex ``i`` to marker ``j`` and ``e_j``
the residual of marker ``j``.  The field is a convex combination of the
residuals, so it is

* **exact at the markers** (``w_ij`` is singular at ``d_ij = 0``: a vertex on
  a marker takes that marker's residual),
* **zero for zero residuals**, **non-negative** for magnitudes and never
  outside ``[min e, max e]`` (no overshoot, unlike an interpolating radial
  basis function),
* **local**: the Gaussian window fades a marker's influence within about
  ``radius`` mm and cuts it off at ``reach * radius``.  A vertex farther
  than ``reach * radius`` from every (present) marker has **no evidence**:
  its field is NaN and it is drawn grey.

``evidence`` (the sum of the Gaussian window weights, without the Shepard
singularity) tells how many markers support a vertex: about 1 next to a
lone marker, more where markers are dense, tending to 0 at the edge of the
reach.  ``method="gaussian"`` drops the singular factor (``power = 0``): the
Nadaraya-Watson kernel average, smoother but *not* exact at the markers (it
averages neighbouring markers even there).

Distances are **Euclidean** by default: the face between markers is smooth
and gently curved at the scale of the marker spacing (10-25 mm on the
digital speaker), so the straight-line distance is within a few per cent of
the distance along the skin, and it needs no mesh.  Geodesic distances would
be better across the **mouth slit**, where an upper-lip marker is close to
the lower lip in space but far along the skin (around the mouth corner):
with Euclidean distances an error at the upper lip leaks onto the lower one.
Pass precomputed geodesic distances ``(n, m)`` as ``distances`` to use them.

The honest version
------------------
The residuals of the solve itself are small because the weights were fitted
to those very markers.  The leave-one-marker-out residuals
(:func:`facevis.kinematics.weights.held_out_errors`: the error at marker ``i`` of the
solve without marker ``i``) say how wrong the face is *where nothing pins
it*, which is what the field should show between the markers.

All functions here are numpy kernels (arrays in, new arrays out, the inputs
are never modified).  The true error, the distance to a session's reference
surface, and the comparison of the estimate with it are in
:mod:`facevis.evaluation.reference`.
"""

from __future__ import annotations

import math

import numpy as np

from facevis.errors import InputError

__all__ = ["METHODS", "error_field_sequence", "field_correlation", "frame_marker_residuals",
           "marker_error_field"]

#: Interpolation methods of :func:`marker_error_field`.
METHODS = ("shepard", "gaussian")

#: Temporaries of :func:`error_field_sequence` are kept below about this many float64 values per chunk.
_CHUNK_VALUES = 4_000_000


def _points(a, name: str, who: str) -> np.ndarray:
    p = np.asarray(a, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise InputError(f"{who}: {name} have shape {p.shape}, expected (n, 3)")
    return p


def _check_options(radius, reach, method, power, who: str) -> tuple[float, float, float]:
    radius, reach = float(radius), float(reach)
    if not (math.isfinite(radius) and radius > 0):
        raise InputError(f"{who}: radius must be a positive number of mm, got {radius}")
    if not (math.isfinite(reach) and reach > 0):
        raise InputError(f"{who}: reach must be positive (in radii), got {reach}")
    if method not in METHODS:
        raise InputError(f"{who}: unknown method {method!r}; expected one of {', '.join(METHODS)}")
    power = float(power)
    if method == "shepard" and not (math.isfinite(power) and power > 0):
        raise InputError(f"{who}: the Shepard power must be positive, got {power}")
    return radius, reach, (power if method == "shepard" else 0.0)


def _weights(d: np.ndarray, radius: float, reach: float, power: float):
    """Window weights ``g``, interpolation weights ``w`` and the zero-distance hits of distances ``d`` (..., n, m)."""
    inside = d <= reach * radius
    g = np.where(inside, np.exp(-0.5 * (d / radius) ** 2), 0.0)
    if power > 0:
        with np.errstate(divide="ignore"):
            w = np.where(inside, g / np.maximum(d, 1e-300) ** power, 0.0)
    else:
        w = g
    return g, w, (d == 0.0) if power > 0 else np.zeros(d.shape, dtype=bool)


def _combine(g, w, hit, e, present):
    """Field and evidence from weights (..., n, m), residuals e (..., m) or (..., m, 3), present mask (..., m)."""
    scalar = e.ndim == present.ndim
    ev = e[..., None] if scalar else e                                # (..., m, k)
    ev = np.where(present[..., None], ev, 0.0)
    pm = present[..., None, :]
    g = np.where(pm, g, 0.0)
    w = np.where(pm, w, 0.0)
    hit = hit & pm
    den = w.sum(axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        field = np.einsum("...nm,...mk->...nk", w, ev) / den[..., None]
    on = hit.any(axis=-1)
    if on.any():                                                      # a vertex on a marker takes its residual
        j = np.argmax(hit, axis=-1)                                   # (..., n)
        exact = np.take_along_axis(ev, np.broadcast_to(j[..., None], j.shape + ev.shape[-1:]), axis=-2)
        field = np.where(on[..., None], exact, field)
    field = np.where(((den > 0) | on)[..., None], field, np.nan)
    return (field[..., 0] if scalar else field), g.sum(axis=-1)


def marker_error_field(vertices, marker_positions, residuals, *, radius: float = 20.0, method: str = "shepard",
                       reach: float = 2.0, power: float = 2.0, distances=None) -> tuple[np.ndarray, np.ndarray]:
    """Spread per-marker errors over the vertices of a mesh (Gaussian-windowed Shepard interpolation).

    See the module docstring for the formulas.

    Parameters
    ----------
    vertices : array_like, shape (n, 3)
        Mesh vertices (mm).
    marker_positions : array_like, shape (m, 3)
        Where the residuals live: the synthesized marker nodes, in the frame
        of ``vertices``.  A NaN row leaves that marker out.
    residuals : array_like, shape (m,) or (m, 3)
        Error per marker: magnitudes (mm), signed values, or vectors.  NaN
        leaves that marker out.
    radius : float
        Width (mm) of the Gaussian window, the ``sigma`` of
        ``exp(-d^2 / (2 sigma^2))``.
    method : {"shepard", "gaussian"}
        ``"shepard"``: weights ``g / d^power``, exact at the markers.
        ``"gaussian"``: the plain kernel average (weights ``g``), not exact.
    reach : float
        Markers farther than ``reach * radius`` mm from a vertex do not act
        on it; a vertex beyond the reach of every marker gets NaN.
    power : float
        Shepard exponent (``"shepard"`` only).
    distances : array_like, shape (n, m), optional
        Precomputed vertex-to-marker distances (mm), e.g. geodesic along the
        skin; then ``marker_positions`` only mark missing markers by NaN.
        ``inf`` (or NaN) marks a vertex the marker does not reach (for
        example beyond the cut-off of
        :func:`facevis.evaluation.geodesics.geodesic_distances`).

    Returns
    -------
    field : ndarray, shape (n,) or (n, 3)
        The error at every vertex, NaN where there is no evidence.
    evidence : ndarray, shape (n,)
        Sum of the Gaussian window weights of the present markers.

    Raises
    ------
    InputError
        Shapes that do not match, or a non-positive radius or reach.

    Examples
    --------
    >>> import numpy as np
    >>> markers = np.array([[0.0, 0, 0], [30.0, 0, 0]])
    >>> verts = np.array([[0.0, 0, 0], [15.0, 0, 0], [30.0, 0, 0], [200.0, 0, 0]])
    >>> field, evidence = marker_error_field(verts, markers, [1.0, 3.0], radius=20.0)
    >>> field
    array([ 1.,  2.,  3., nan])
    """
    who = "marker_error_field"
    radius, reach, power = _check_options(radius, reach, method, power, who)
    v = _points(vertices, "vertices", who)
    mk = _points(marker_positions, "marker positions", who)
    e = np.asarray(residuals, dtype=np.float64)
    m = mk.shape[0]
    if e.shape not in ((m,), (m, 3)):
        raise InputError(f"{who}: residuals have shape {e.shape}, expected ({m},) or ({m}, 3) for the {m} markers")
    present = np.isfinite(mk).all(axis=1) & (np.isfinite(e) if e.ndim == 1 else np.isfinite(e).all(axis=1))
    if distances is None:
        d = np.sqrt(((v[:, None, :] - np.where(present[:, None], mk, 0.0)[None, :, :]) ** 2).sum(axis=-1))
    else:
        d = np.asarray(distances, dtype=np.float64)
        if d.shape != (v.shape[0], m):
            raise InputError(f"{who}: distances have shape {d.shape}, expected ({v.shape[0]}, {m})")
        if np.any(d[:, present] < 0):
            raise InputError(f"{who}: distances must not be negative")
        d = np.where(np.isnan(d), np.inf, d)  # unreachable from that marker: no weight
    g, w, hit = _weights(d, radius, reach, power)
    return _combine(g, w, hit, e, present)


def frame_marker_residuals(synth_markers, measured, *, vectors: bool = False) -> np.ndarray:
    """Per-frame, per-marker error of the synthesized marker nodes against the measured markers.

    Parameters
    ----------
    synth_markers : array_like, shape (n_frames, m, 3)
        The synthesized marker nodes (e.g. :func:`facevis.kinematics.weights.blend` of
        the basis markers with the weights).
    measured : array_like, shape (n_frames, m, 3)
        The measured markers in the same frame, NaN where missing.
    vectors : bool
        Return the vectors ``measured - synth`` instead of their lengths.

    Returns
    -------
    ndarray, shape (n_frames, m) or (n_frames, m, 3)
        Distances (mm), NaN where either is missing.

    Notes
    -----
    These are the residuals of the solve itself, small because the weights
    were fitted to the same markers; the honest residuals are
    :func:`facevis.kinematics.weights.held_out_errors` (same shape).

    Examples
    --------
    >>> import numpy as np
    >>> frame_marker_residuals(np.zeros((1, 2, 3)), [[[3.0, 4.0, 0.0], [np.nan, 0, 0]]])
    array([[ 5., nan]])
    """
    s = np.asarray(synth_markers, dtype=np.float64)
    mm = np.asarray(measured, dtype=np.float64)
    if s.ndim != 3 or s.shape[2] != 3 or s.shape != mm.shape:
        raise InputError(f"frame_marker_residuals: synthesized markers {s.shape} and measured {mm.shape} must both "
                         f"be (n_frames, m, 3)")
    d = mm - s
    if vectors:
        return d
    return np.sqrt(np.einsum("fmc,fmc->fm", d, d))


def error_field_sequence(vertices, marker_positions, residuals, *, radius: float = 20.0, method: str = "shepard",
                         reach: float = 2.0, power: float = 2.0, distances=None) -> tuple[np.ndarray, np.ndarray]:
    """:func:`marker_error_field` for every frame of an animation, vectorized and in bounded chunks.

    Parameters
    ----------
    vertices : array_like, shape (n, 3) or (n_frames, n, 3)
        The mesh, one for all frames (e.g. the neutral registered basis in
        the head frame, where the face hardly moves relative to its markers)
        or one per frame.
    marker_positions : array_like, shape (m, 3) or (n_frames, m, 3)
        The synthesized marker nodes, fixed or per frame.
    residuals : array_like, shape (n_frames, m) or (n_frames, m, 3)
        Per-frame residuals, NaN where a marker is missing.
    radius, method, reach, power, distances
        As for :func:`marker_error_field` (``distances`` ``(n, m)``, fixed).

    Returns
    -------
    field : ndarray, shape (n_frames, n) or (n_frames, n, 3)
    evidence : ndarray, shape (n_frames, n)

    Notes
    -----
    With a fixed mesh and fixed markers the weights are computed once and
    every frame is two matrix products.  Otherwise frames are processed in
    chunks, so temporaries stay below a few tens of MB whatever the number of
    frames; the output itself grows with the frames.

    Examples
    --------
    >>> import numpy as np
    >>> markers = np.array([[0.0, 0, 0], [30.0, 0, 0]])
    >>> field, _ = error_field_sequence(markers, markers, [[1.0, 2.0], [0.0, np.nan]], radius=10.0)
    >>> field
    array([[ 1.,  2.],
           [ 0., nan]])
    """
    who = "error_field_sequence"
    radius, reach, power = _check_options(radius, reach, method, power, who)
    v = np.asarray(vertices, dtype=np.float64)
    mk = np.asarray(marker_positions, dtype=np.float64)
    e = np.asarray(residuals, dtype=np.float64)
    if e.ndim not in (2, 3) or (e.ndim == 3 and e.shape[2] != 3):
        raise InputError(f"{who}: residuals have shape {e.shape}, expected (n_frames, m) or (n_frames, m, 3)")
    n_frames, m = e.shape[:2]
    if v.shape[-1:] != (3,) or v.ndim not in (2, 3) or (v.ndim == 3 and v.shape[0] != n_frames):
        raise InputError(f"{who}: vertices have shape {v.shape}, expected (n, 3) or ({n_frames}, n, 3)")
    if mk.shape not in ((m, 3), (n_frames, m, 3)):
        raise InputError(f"{who}: marker positions have shape {mk.shape}, expected ({m}, 3) or ({n_frames}, {m}, 3)")
    n = v.shape[-2]
    present = np.isfinite(e) if e.ndim == 2 else np.isfinite(e).all(axis=2)
    present = present & np.isfinite(mk).all(axis=-1)                    # broadcasts (m,) or (n_frames, m)
    if distances is not None:
        d = np.asarray(distances, dtype=np.float64)
        if d.shape != (n, m) or v.ndim == 3 or mk.ndim == 3:
            raise InputError(f"{who}: distances must be ({n}, {m}) and go with one fixed mesh and fixed markers")
        d = np.where(np.isnan(d), np.inf, d)  # unreachable from that marker: no weight
    elif v.ndim == 2 and mk.ndim == 2:
        d = np.sqrt(((v[:, None, :] - np.nan_to_num(mk)[None]) ** 2).sum(axis=-1))
    else:
        d = None
    field = np.empty((n_frames, n) + e.shape[2:])
    evidence = np.empty((n_frames, n))
    if d is not None:                                                   # one set of weights for all frames
        g, w, hit = _weights(d, radius, reach, power)
        step = max(1, _CHUNK_VALUES // max(1, n * m))
    else:
        step = max(1, _CHUNK_VALUES // max(1, 4 * n * m))
    for a in range(0, n_frames, step):
        b = min(n_frames, a + step)
        if d is None:
            vv = v[a:b] if v.ndim == 3 else v[None]
            mm = np.nan_to_num(mk[a:b] if mk.ndim == 3 else mk[None])
            dd = np.sqrt(((vv[:, :, None, :] - mm[:, None, :, :]) ** 2).sum(axis=-1))
            g, w, hit = _weights(dd, radius, reach, power)
        field[a:b], evidence[a:b] = _combine(g, w, hit, e[a:b], present[a:b])
    return field, evidence


def field_correlation(estimate, truth) -> dict:
    """How well an estimated error field follows the true one, over the vertices where both are finite.

    Parameters
    ----------
    estimate, truth : array_like, same shape
        Per-vertex values (any shape, e.g. ``(n_frames, n)``); NaN entries
        (no evidence) are left out.

    Returns
    -------
    dict
        ``pearson`` and ``spearman`` correlation coefficients, ``n`` (the
        number of pairs), ``mean_estimate`` and ``mean_truth``.

    Examples
    --------
    >>> field_correlation([1.0, 2.0, 3.0, float("nan")], [2.0, 4.1, 5.9, 1.0])["n"]
    3
    """
    from scipy.stats import rankdata

    a = np.asarray(estimate, dtype=np.float64).ravel()
    b = np.asarray(truth, dtype=np.float64).ravel()
    if a.shape != b.shape:
        raise InputError(f"field_correlation: estimate {np.shape(estimate)} and truth {np.shape(truth)} differ")
    ok = np.isfinite(a) & np.isfinite(b)
    a, b = a[ok], b[ok]
    if a.size < 3 or a.std() == 0 or b.std() == 0:
        raise InputError(f"field_correlation: need at least 3 finite, non-constant pairs, got {a.size}")
    pearson = float(np.corrcoef(a, b)[0, 1])
    spearman = float(np.corrcoef(rankdata(a), rankdata(b))[0, 1])
    return {"pearson": pearson, "spearman": spearman, "n": int(a.size), "mean_estimate": float(a.mean()),
            "mean_truth": float(b.mean())}
