"""A simulated Cyberware cylindrical scanner.

The scanner turns around the head; for each longitude a laser sheet lights
the surface along horizontal radial rays and a camera above the sheet, at
``camera_elevation`` radians, sees the lit line.  A sample (lg, lt) is the
outermost surface point on its radial ray (a z-buffer in the cylindrical
coordinates of docs: conventions).  It comes out void where:

* no surface lies on the ray, or the ray is outside the face region cut;
* the camera's line of sight from the point is blocked by the head above it
  (under the chin, under the nose tip): an *occlusion void*;
* the surface is hit at a grazing angle (beyond ``max_incidence``).

Range noise (Gaussian, ``noise_mm``) is added and radii are quantized to the
echo format's ``2**rshift`` micrometre steps.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..conventions import cartesian_to_cylindrical

__all__ = ["ScannerModel", "occlusion_mask", "rasterize_max_radius"]


@dataclass(frozen=True)
class ScannerModel:
    """Sampling and imperfections of the simulated scanner (defaults match Fran's grid)."""

    nlg: int = 512
    nlt: int = 512
    lgincr_urad: int = 12272  # 2 pi / 512 to the microradian, as Fran
    ltincr_um: int = 800
    rshift: int = 3
    noise_mm: float = 0.1
    camera_elevation: float = np.deg2rad(25.0)
    max_incidence: float = np.deg2rad(80.0)
    #: Face-region cut: longitude half-width around theta = pi (rad) and height range (mm).
    cut_half_width: float = 1.35
    cut_height: tuple[float, float] = (-112.0, 100.0)

    @property
    def lgincr(self) -> float:
        """Longitude step in radians."""
        return self.lgincr_urad * 1e-6

    @property
    def ltincr(self) -> float:
        """Latitude step in mm."""
        return self.ltincr_um * 1e-3


def rasterize_max_radius(points, triangles, attributes, *, nlg, nlt, lgincr, ltincr):
    """Outermost surface point on every radial ray of a cylindrical grid.

    Parameters
    ----------
    points : ndarray (n, 3)
        Vertices in the scanner frame (mm).  The mesh must not cross theta = 0.
    triangles : ndarray (m, 3)
        Vertex ids.
    attributes : ndarray (n, k)
        Per-vertex values interpolated (barycentric, in (theta, height)) at the hit.
    nlg, nlt, lgincr, ltincr
        The grid (docs: conventions).

    Returns
    -------
    radius : ndarray (nlg, nlt)
        Radius of the outermost hit, NaN where no triangle covers the sample.
    attrs : ndarray (nlg, nlt, k)
        Interpolated attributes at the hit (NaN where none).

    Notes
    -----
    Triangles are linear in (theta, height, r), which for triangles much
    smaller than a sample is the exact ray-cast to within their curvature.
    """
    theta, height, r = cartesian_to_cylindrical(points)
    u = theta / lgincr
    w = height / ltincr + nlt // 2
    tri = np.asarray(triangles)
    U, W = u[tri], w[tri]
    lo_u = np.ceil(U.min(axis=1)).astype(np.int64)
    lo_w = np.ceil(W.min(axis=1)).astype(np.int64)
    span = int(max((np.floor(U.max(axis=1)) - lo_u + 1).max(initial=0),
                   (np.floor(W.max(axis=1)) - lo_w + 1).max(initial=0)))
    # barycentric set-up
    u0, u1, u2 = U[:, 0], U[:, 1], U[:, 2]
    w0, w1, w2 = W[:, 0], W[:, 1], W[:, 2]
    det = (w1 - w2) * (u0 - u2) + (u2 - u1) * (w0 - w2)
    ok = np.abs(det) > 1e-12
    cand_pix, cand_r, cand_tri, cand_b = [], [], [], []
    for di in range(span):
        for dj in range(span):
            iu = lo_u + di
            iw = lo_w + dj
            with np.errstate(divide="ignore", invalid="ignore"):
                b0 = ((w1 - w2) * (iu - u2) + (u2 - u1) * (iw - w2)) / det
                b1 = ((w2 - w0) * (iu - u2) + (u0 - u2) * (iw - w2)) / det
            b2 = 1.0 - b0 - b1
            eps = -1e-9
            inside = ok & (b0 >= eps) & (b1 >= eps) & (b2 >= eps)
            inside &= (iu >= 0) & (iu < nlg) & (iw >= 0) & (iw < nlt)
            k = np.nonzero(inside)[0]
            if k.size == 0:
                continue
            bb = np.stack([b0[k], b1[k], b2[k]], axis=1)
            cand_pix.append(iu[k] * nlt + iw[k])
            cand_r.append(np.einsum("ij,ij->i", bb, r[tri[k]]))
            cand_tri.append(k)
            cand_b.append(bb)
    attributes = np.asarray(attributes, dtype=np.float64)
    radius = np.full(nlg * nlt, np.nan)
    attrs = np.full((nlg * nlt, attributes.shape[1]), np.nan)
    if cand_pix:
        pix = np.concatenate(cand_pix)
        rr = np.concatenate(cand_r)
        kk = np.concatenate(cand_tri)
        bb = np.concatenate(cand_b)
        order = np.lexsort((rr, pix))  # by pixel, then radius: the last of each pixel is the outermost
        last = np.r_[pix[order][1:] != pix[order][:-1], True]
        sel = order[last]
        radius[pix[sel]] = rr[sel]
        attrs[pix[sel]] = np.einsum("ij,ijk->ik", bb[sel], attributes[tri[kk[sel]]])
    return radius.reshape(nlg, nlt), attrs.reshape(nlg, nlt, -1)


def occlusion_mask(radius, height, *, elevation):
    """Samples the camera above the laser sheet cannot see, per longitude.

    A sample at (r_i, h_i) is seen along the direction (cos e, sin e) in the
    (r, h) plane; it is hidden when a sample higher up on the same longitude
    lies beyond that line of sight: ``r_j - h_j cot e > r_i - h_i cot e``.

    Parameters
    ----------
    radius : ndarray (nlg, nlt)
        NaN where void.
    height : ndarray (nlt,)
        Height of every latitude (increasing).
    elevation : float
        Camera elevation above the laser sheet (radians).
    """
    q = np.where(np.isfinite(radius), radius - height[None, :] / np.tan(elevation), -np.inf)
    # maximum of q over the rows strictly above each row
    above = np.maximum.accumulate(q[:, ::-1], axis=1)[:, ::-1]
    above = np.concatenate([above[:, 1:], np.full((q.shape[0], 1), -np.inf)], axis=1)
    return np.isfinite(radius) & (above > q + 1e-9)


def incidence_cosine(radius, *, lgincr, ltincr):
    """Cosine of the angle between the radial ray and the surface normal of a radius grid."""
    dr_dlg = np.gradient(radius, axis=0) / lgincr
    dr_dh = np.gradient(radius, axis=1) / ltincr
    return 1.0 / np.sqrt(1.0 + (dr_dlg / radius) ** 2 + dr_dh**2)
