"""Sampling a cylindrical scan at arbitrary (theta, height): the kernel of :class:`facevis.fit.filters.ScanSampler`.

Bilinear interpolation between the four grid samples around a point,
wrapping in longitude when the scan covers the whole circle.  Void-aware:
void neighbours are left out and the weights of the others renormalized; a
point none of whose four neighbours is valid is *in void*, and takes the
radius of a plane fitted (weighted least squares) to the nearest valid
samples, which fills small voids smoothly; its distance to the nearest valid
sample is reported so that large voids are visible.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from facevis.conventions import cylindrical_to_cartesian
from facevis.errors import InputError
from facevis.io.scans import covers_full_circle

__all__ = ["Sample", "sample_scan"]

#: Nominal radius (mm) that turns longitude into arc length for distances across the scan.
ARC_RADIUS = 90.0


@dataclass(frozen=True)
class Sample:
    """What :func:`sample_scan` finds at each query point."""

    radius: np.ndarray  # (n,) mm
    points: np.ndarray  # (n, 3) Cartesian, scan frame
    tcoords: np.ndarray  # (n, 2) texture coordinates (s, t)
    rgb: np.ndarray | None  # (n, 3) uint8, when the scan has a texture
    in_void: np.ndarray  # (n,) bool
    void_distance: np.ndarray  # (n,) mm to the nearest valid sample (0 when not in void)


def _neighbours(u, w, nlg, nlt, wrap):
    i0 = np.floor(u).astype(np.int64)
    j0 = np.floor(w).astype(np.int64)
    fu = u - i0
    fw = w - j0
    ii = np.stack([i0, i0 + 1, i0, i0 + 1], axis=1)
    jj = np.stack([j0, j0, j0 + 1, j0 + 1], axis=1)
    ww = np.stack([(1 - fu) * (1 - fw), fu * (1 - fw), (1 - fu) * fw, fu * fw], axis=1)
    if wrap:
        ii = np.mod(ii, nlg)
        inside = (jj >= 0) & (jj < nlt)
    else:
        inside = (ii >= 0) & (ii < nlg) & (jj >= 0) & (jj < nlt)
    return np.clip(ii, 0, nlg - 1), np.clip(jj, 0, nlt - 1), ww, inside


#: Half-width (grid cells) of the window around a void point searched first for its nearest valid samples.
_WINDOW = 12


def _nearest_valid(scan, valid, q, k):
    """The ``k`` valid samples nearest to each query ``q`` (arc mm, mm): distances, indices, coordinates.

    Exactly the ``k`` nearest over the whole scan (the metric: longitude as
    arc length at :data:`ARC_RADIUS`, height in mm, no wrap), found first
    among the valid samples in a window of :data:`_WINDOW` cells around
    each query; a query whose ``k``-th neighbour lies farther than the
    window's reach is searched again over every valid sample.  The
    distances are those of a search over the whole scan; among samples at
    exactly the same distance (a query on a grid node or half-way between
    two), which one is taken is arbitrary, as it is for any k-d tree.
    """
    nlg, nlt = valid.shape
    u = q[:, 0] / (ARC_RADIUS * scan.lgincr)
    w = q[:, 1] / scan.ltincr + nlt // 2
    i0 = np.clip(np.floor(u).astype(np.int64) - _WINDOW, 0, nlg)
    i1 = np.clip(np.ceil(u).astype(np.int64) + _WINDOW + 1, 0, nlg)
    j0 = np.clip(np.floor(w).astype(np.int64) - _WINDOW, 0, nlt)
    j1 = np.clip(np.ceil(w).astype(np.int64) + _WINDOW + 1, 0, nlt)
    # union of the windows, within their bounding box: corner marks, summed along both axes
    a0, a1, b0, b1 = int(i0.min()), int(i1.max()), int(j0.min()), int(j1.max())
    marks = np.zeros((a1 - a0 + 1, b1 - b0 + 1), dtype=np.int32)
    np.add.at(marks, (i0 - a0, j0 - b0), 1)
    np.add.at(marks, (i0 - a0, j1 - b0), -1)
    np.add.at(marks, (i1 - a0, j0 - b0), -1)
    np.add.at(marks, (i1 - a0, j1 - b0), 1)
    window = np.zeros((nlg, nlt), dtype=bool)
    window[a0:a1, b0:b1] = np.cumsum(np.cumsum(marks, axis=0), axis=1)[:-1, :-1] > 0
    reach = _WINDOW * min(scan.lgincr * ARC_RADIUS, scan.ltincr)

    def search(sel):
        vi, vj = np.nonzero(sel)
        data = np.column_stack([scan.theta[vi] * ARC_RADIUS, scan.height[vj]])
        return vi, vj, data, cKDTree(data)

    n = len(q)
    dist = np.empty((n, k))
    idx_i = np.empty((n, k), dtype=np.int64)
    idx_j = np.empty((n, k), dtype=np.int64)
    data_q = np.empty((n, k, 2))
    again = np.ones(n, dtype=bool)
    vi, vj, data, tree = search(valid & window)
    if len(vi) >= k:
        d, ix = tree.query(q, k=k)
        d, ix = d.reshape(n, k), ix.reshape(n, k)
        again = d[:, -1] > reach
        ok = ~again
        dist[ok], idx_i[ok], idx_j[ok], data_q[ok] = d[ok], vi[ix[ok]], vj[ix[ok]], data[ix[ok]]
    if again.any():
        vi, vj, data, tree = search(valid)
        d, ix = tree.query(q[again], k=k)
        d, ix = d.reshape(-1, k), ix.reshape(-1, k)
        dist[again], idx_i[again], idx_j[again], data_q[again] = d, vi[ix], vj[ix], data[ix]
    return dist, idx_i, idx_j, data_q


def sample_scan(scan, theta, height, *, k_fill: int = 24) -> Sample:
    """Sample ``scan`` at points ``(theta, height)`` (radians, mm).

    Parameters
    ----------
    scan : CylindricalScan
    theta, height : array_like (n,)
        Where to sample; theta in radians (any value when the scan wraps,
        else within the grid), height in mm.
    k_fill : int
        Number of nearest valid samples the void fill fits its plane to.

    Returns
    -------
    Sample

    Raises
    ------
    InputError
        A point outside the scan's grid, or a scan without valid samples.
    """
    theta = np.asarray(theta, dtype=np.float64).ravel()
    height = np.asarray(height, dtype=np.float64).ravel()
    nlg, nlt = scan.nlg, scan.nlt
    wrap = covers_full_circle(nlg, scan.lgincr)
    u = theta / scan.lgincr
    w = height / scan.ltincr + nlt // 2
    if not wrap and (np.any(u < 0) | np.any(u > nlg - 1)):
        raise InputError(f"scan {scan.name!r}: a point lies outside the scan's longitudes "
                         f"(theta {theta.min():.3f}..{theta.max():.3f} rad)")
    if np.any(w < 0) | np.any(w > nlt - 1):
        raise InputError(f"scan {scan.name!r}: a point lies outside the scan's heights "
                         f"({height.min():.1f}..{height.max():.1f} mm)")
    ii, jj, ww, inside = _neighbours(u, w, nlg, nlt, wrap)
    r4 = scan.radius[ii, jj]
    ok = inside & np.isfinite(r4)
    wv = np.where(ok, ww, 0.0)
    wsum = wv.sum(axis=1)
    in_void = wsum <= 1e-12
    radius = np.einsum("nk,nk->n", wv, np.where(ok, r4, 0.0)) / np.where(in_void, 1.0, wsum)
    rgb = None
    if scan.texture is not None:
        c4 = scan.texture[ii, jj].astype(np.float64)
        rgb = np.einsum("nk,nkc->nc", wv, c4) / np.where(in_void, 1.0, wsum)[:, None]
    void_distance = np.zeros(theta.size)
    if in_void.any():
        valid = scan.valid
        n_valid = int(np.count_nonzero(valid))
        if n_valid < 3:
            raise InputError(f"scan {scan.name!r}: no valid samples to sample from")
        k = min(k_fill, n_valid)
        q = np.column_stack([theta[in_void] * ARC_RADIUS, height[in_void]])
        if wrap:  # bring the query near the samples' longitudes
            q[:, 0] = np.mod(q[:, 0], 2 * np.pi * ARC_RADIUS)
        dist, vi, vj, data = _nearest_valid(scan, valid, q, k)
        rr = scan.radius[vi, vj]
        # weighted plane r = c0 + c1 x + c2 y through the neighbours, solved per point
        dx = data - q[:, None, :]
        A = np.concatenate([np.ones(dx.shape[:2] + (1,)), dx], axis=2)
        wts = 1.0 / (dist + 0.5) ** 2
        AtW = A.transpose(0, 2, 1) * wts[:, None, :]
        coef = np.linalg.solve(AtW @ A + 1e-9 * np.eye(3), (AtW @ rr[..., None]))[:, :, 0]
        radius[in_void] = coef[:, 0]
        void_distance[in_void] = dist[:, 0]
        if rgb is not None:
            rgb[in_void] = scan.texture[vi[:, 0], vj[:, 0]]
    tcoords = np.column_stack([np.mod(w, nlt) / (nlt - 1), (np.mod(u, nlg) if wrap else u) / (nlg - 1)])
    return Sample(
        radius=radius,
        points=cylindrical_to_cartesian(theta, height, radius),
        tcoords=tcoords,
        rgb=None if rgb is None else np.clip(np.round(rgb), 0, 255).astype(np.uint8),
        in_void=in_void,
        void_distance=void_distance,
    )
