"""Refinement of automatic marks on the scan's colour map and surface (docs: marking).

The landmark model places features within a few millimetres; a scan's colour
map and surface say exactly where most of them are.  Every refinement
searches near the model's point and keeps it when nothing clear is found:

* **edges of colour** (eyes, outer lips, the open mouth): along rays from the
  feature's centre, the point where the colour is halfway between the
  feature's inside and the skin outside, the edge's 50 % point, which is
  where a colour map painted or photographed with a soft edge has its border;
* **stripes** (brows): across the stripe its middle, along it its two ends;
* **the hairline**: going up from the model's forehead line, where the skin ends;
* **ridges and creases of the surface** (the nose bridge, a closed mouth's
  slit): the largest or smallest radius across the feature;
* **marker dots**: the centroid of the small blob of colour nearest the
  predicted marker, when the texture shows one (markers glued for the scan).

"Skin" is a robust Gaussian of the colours at the model's landmarks that lie
on no feature; "not skin" is a Mahalanobis distance from it above
:data:`SKIN_SIGMA`.  A point refined by a clear edge gets confidence
:data:`REFINED`; one that found none keeps the model's, lowered.
"""

from __future__ import annotations

import numpy as np

from facevis.fit.sampler import ARC_RADIUS

__all__ = ["REFINED", "REFINED_FEATURES", "SKIN_SIGMA", "TexturePlane", "arc_fractions", "at_fractions",
           "contour_anchors", "dot_centroids", "refine_marks", "share_corners"]

#: The contours refined on edges of colour or surface, which carry the others.
REFINED_FEATURES = ("eye_right", "eye_left", "brow_right", "brow_left", "lips_outer", "nose_bridge", "hairline")

#: Mahalanobis distance from the skin colour beyond which a colour is "not skin".
SKIN_SIGMA = 6

#: Confidence of a point that a clear edge, stripe, ridge or dot placed.
REFINED = 0.9

#: Confidence factor of a point whose search found nothing.
UNREFINED = 0.6

#: Closed lips: the inner lip chains run this far apart (mm) about the slit (as a careful person marks them).
SLIT_GAP = 0.4

#: (theta, height) -> the mm plane.
_MM = np.array([ARC_RADIUS, 1.0])

#: Step of every profile, mm.
STEP = 0.2


class TexturePlane:
    """A scan's colour map and radius as functions of the mm plane ``(x = theta * ARC_RADIUS, height)``."""

    def __init__(self, scan):
        self.scan = scan
        self.rgb = np.asarray(scan.texture, dtype=np.float64)
        r = np.asarray(scan.radius, dtype=np.float64)
        self.valid = np.isfinite(r)
        self.radius = np.where(self.valid, r, np.nan)
        self._lt0 = scan.nlt // 2
        self.skin_mean = None
        self.skin_icov = None

    def _grid(self, pts):
        pts = np.asarray(pts, dtype=np.float64)
        lg = pts[..., 0] / ARC_RADIUS / self.scan.lgincr
        lt = pts[..., 1] / self.scan.ltincr + self._lt0
        return lg, lt

    def colour(self, pts) -> np.ndarray:
        """Bilinear colour (..., 3) at mm points (..., 2)."""
        from scipy import ndimage

        lg, lt = self._grid(pts)
        coords = np.stack([lg.ravel(), lt.ravel()])
        out = np.stack([ndimage.map_coordinates(self.rgb[:, :, c], coords, order=1, mode="nearest")
                        for c in range(3)], axis=-1)
        return out.reshape(np.shape(pts)[:-1] + (3,))

    def radius_at(self, pts) -> np.ndarray:
        """Bilinear radius (mm) at mm points, NaN near voids."""
        from scipy import ndimage

        lg, lt = self._grid(pts)
        coords = np.stack([lg.ravel(), lt.ravel()])
        filled = np.where(self.valid, self.radius, 0.0)
        r = ndimage.map_coordinates(filled, coords, order=1, mode="nearest")
        ok = ndimage.map_coordinates(self.valid.astype(np.float64), coords, order=1, mode="nearest") > 0.999
        return np.where(ok, r, np.nan).reshape(np.shape(pts)[:-1])

    def fit_skin(self, pts) -> None:
        """The skin colour model from colours at ``pts`` (mm), robustly (the 80 % nearest the median)."""
        c = self.colour(np.asarray(pts, dtype=np.float64).reshape(-1, 2))
        m = np.median(c, axis=0)
        for _ in range(3):
            d = np.linalg.norm(c - m, axis=1)
            keep = c[d <= np.quantile(d, 0.8)]
            m = keep.mean(axis=0)
        cov = np.cov(keep.T) + np.eye(3) * 4.0          # a floor: 2 levels of 255 of noise per channel
        self.skin_mean, self.skin_icov = m, np.linalg.inv(cov)

    def not_skin(self, colours) -> np.ndarray:
        """Mahalanobis distance of colours (..., 3) from the skin model."""
        d = np.asarray(colours, dtype=np.float64) - self.skin_mean
        return np.sqrt(np.einsum("...i,ij,...j->...", d, self.skin_icov, d))


def _halfway(plane: TexturePlane, a, b, dots=None) -> float | None:
    """Along the segment from ``a`` (inside a feature) to ``b`` (skin), the fraction where the colour is halfway.

    The first crossing from "not skin" to skin is found on the Mahalanobis
    distance, then placed at the point where the colour, projected on the
    line between the colours 1.2 mm inside and outside it, is halfway between
    them.  None when the segment does not leave the feature or does not start
    in it.
    """
    a, b = np.asarray(a, float), np.asarray(b, float)
    length = float(np.linalg.norm(b - a))
    if length < 4 * STEP:
        return None
    t = np.arange(0.0, length + STEP / 2, STEP)
    pts = a + (b - a) * (t / length)[:, None]
    col = plane.colour(pts)
    d = plane.not_skin(col)
    inside = d > SKIN_SIGMA
    if dots is not None and len(dots):
        # a marker dot is neither the feature nor skin: its samples take the state before them, and an edge
        # next to a dot is hidden by it (None: the caller interpolates from its neighbours)
        on_dot = np.linalg.norm(pts[:, None, :] - dots[None], axis=2).min(axis=1) <= DOT_RADIUS
        for k in np.nonzero(on_dot)[0]:
            inside[k] = inside[k - 1] if k > 0 else True
    else:
        on_dot = np.zeros(len(t), dtype=bool)
    if not inside[:3].any():
        return None
    out = np.nonzero(~inside & np.r_[False, inside[:-1]])[0]
    # the last exit from the feature before the skin stays skin for 1 mm
    run = max(1, int(round(1.0 / STEP)))
    exits = [k for k in out if not inside[k:k + run].any()]
    if not exits:
        return None
    k = exits[0]
    near = slice(max(k - int(1.0 / STEP), 0), k + int(1.0 / STEP) + 1)
    if on_dot[near].any():
        return None
    lo, hi = max(k - int(1.2 / STEP), 0), min(k + int(1.2 / STEP), len(t) - 1)
    u = col[lo] - col[hi]
    if np.linalg.norm(u) < 1e-6:
        return float(t[k] / length)
    p = (col[lo:hi + 1] - col[hi]) @ u / (u @ u)      # 1 inside, 0 outside
    j = np.nonzero((p[:-1] >= 0.5) & (p[1:] < 0.5))[0]
    if len(j) == 0:
        return float(t[k] / length)
    j = int(j[np.argmin(np.abs(lo + j - k))])
    f = (p[j] - 0.5) / max(p[j] - p[j + 1], 1e-12)
    return float((t[lo + j] + f * STEP) / length)


def arc_fractions(pts) -> np.ndarray:
    """The cumulative arc-length fractions (0 to 1) of a polyline's points."""
    d = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))]
    return d / d[-1] if d[-1] > 0 else np.linspace(0.0, 1.0, len(pts))


def at_fractions(chain, fractions) -> np.ndarray:
    """Points along the polyline ``chain`` at arc-length ``fractions`` in [0, 1]."""
    s = arc_fractions(chain)
    return np.stack([np.interp(fractions, s, chain[:, k]) for k in range(chain.shape[1])], axis=1)


def _closed_boundary(plane: TexturePlane, rough: np.ndarray, n_rays: int = 96, dots=None):
    """The feature's colour edge around the rough closed contour: points (n_rays, 2) and which rays found it."""
    c = rough.mean(axis=0)
    rel = rough - c
    ang = np.arctan2(rel[:, 1], rel[:, 0])
    order = np.argsort(ang)
    ang_s, rad_s = ang[order], np.linalg.norm(rel, axis=1)[order]
    phis = np.linspace(-np.pi, np.pi, n_rays, endpoint=False)
    rho = np.interp(phis, np.r_[ang_s - 2 * np.pi, ang_s, ang_s + 2 * np.pi], np.r_[rad_s, rad_s, rad_s])
    pts = np.empty((n_rays, 2))
    found = np.zeros(n_rays, dtype=bool)
    for i, (phi, r) in enumerate(zip(phis, rho)):
        d = np.array([np.cos(phi), np.sin(phi)])
        reach = 1.7 * r + 2.0
        f = _halfway(plane, c, c + reach * d, dots)
        if f is not None and abs(f * reach - r) < 0.6 * r + 2.0:
            pts[i], found[i] = c + f * reach * d, True
        else:
            pts[i] = c + r * d
    if found.sum() >= 3:
        # rays without an edge (hidden by a dot, or none) take the radius of their found neighbours
        rad = np.linalg.norm(pts - c, axis=1)
        fa = phis[found]
        rad_i = np.interp(phis, np.r_[fa - 2 * np.pi, fa, fa + 2 * np.pi], np.r_[rad[found], rad[found], rad[found]])
        pts[~found] = c + rad_i[~found, None] * np.stack([np.cos(phis[~found]), np.sin(phis[~found])], axis=1)
    return pts, found


def _refine_closed(plane: TexturePlane, rough: np.ndarray, generic: np.ndarray, dots=None):
    """A closed contour (eye, outer lips) moved to its colour edge, its points spaced as the generic contour's."""
    pts, found = _closed_boundary(plane, rough, dots=dots)
    if found.mean() < 0.6:
        return None, None
    # the boundary's corners are its least and greatest theta; arcs between them resampled as the generic's
    n = len(generic)
    g_lo, g_hi = int(np.argmin(generic[:, 0])), int(np.argmax(generic[:, 0]))
    b_lo, b_hi = int(np.argmin(pts[:, 0])), int(np.argmax(pts[:, 0]))
    m = len(pts)
    out = np.empty_like(generic)
    conf = np.full(n, REFINED)
    for ga, gb in ((g_lo, g_hi), (g_hi, g_lo)):
        arc = [(ga + k) % n for k in range((gb - ga) % n + 1)]
        g_arc = generic[arc]
        upper = g_arc[1:-1, 1].mean() > (generic[ga, 1] + generic[gb, 1]) / 2 if len(arc) > 2 else True
        # the boundary arc from the corner matching ga to the one matching gb, on the same side
        ba, bb = (b_lo, b_hi) if ga == g_lo else (b_hi, b_lo)
        fwd = [(ba + k) % m for k in range((bb - ba) % m + 1)]
        bwd = [(ba - k) % m for k in range((ba - bb) % m + 1)]
        cand = fwd if (pts[fwd[1:-1], 1].mean() > (pts[ba, 1] + pts[bb, 1]) / 2) == upper else bwd
        out[arc] = at_fractions(pts[cand], arc_fractions(g_arc))
        fr = np.interp(arc_fractions(g_arc), arc_fractions(pts[cand]), found[cand].astype(float))
        conf[arc] = np.where(fr > 0.5, REFINED, UNREFINED * REFINED)
    return out, conf


def _ascending(pts):
    """``(x, y)`` of a polyline ordered by x, for ``np.interp``."""
    o = np.argsort(pts[:, 0])
    return pts[o, 0], pts[o, 1]


def _normals(pts: np.ndarray) -> np.ndarray:
    t = np.gradient(pts, axis=0)
    t /= np.maximum(np.linalg.norm(t, axis=1, keepdims=True), 1e-12)
    return np.stack([-t[:, 1], t[:, 0]], axis=1)


def _refine_stripe(plane: TexturePlane, rough: np.ndarray, generic: np.ndarray, half_width: float = 6.0):
    """A stripe feature (a brow): its middle line between its ends, spaced as the generic contour's."""
    ext = 0.6
    f = np.linspace(-ext, 1 + ext, 120)
    base = at_fractions(rough, np.clip(f, 0, 1))
    tang = rough[-1] - rough[0]
    tang /= max(np.linalg.norm(tang), 1e-12)
    base[f < 0] = rough[0] + np.outer(f[f < 0] * np.linalg.norm(rough[-1] - rough[0]), tang)
    base[f > 1] = rough[-1] + np.outer((f[f > 1] - 1) * np.linalg.norm(rough[-1] - rough[0]), tang)
    nrm = _normals(base)
    s = np.arange(-half_width, half_width + STEP / 2, STEP)
    centre = np.full(len(f), np.nan)
    for i in range(len(f)):
        prof = base[i] + np.outer(s, nrm[i])
        w = plane.not_skin(plane.colour(prof))
        inside = w > SKIN_SIGMA
        if not inside.any():
            continue
        lab = np.cumsum(np.r_[1, np.diff(inside.astype(int)) != 0])
        runs = [(lab == v) & inside for v in np.unique(lab[inside])]
        best = min(runs, key=lambda r: abs(s[r].mean()))
        if abs(s[best].mean()) > half_width * 0.8 or best.sum() * STEP < 1.0:
            continue
        ww = np.clip(w[best] - SKIN_SIGMA, 0, None)
        centre[i] = float((s[best] * ww).sum() / max(ww.sum(), 1e-12))
    ok = np.isfinite(centre)
    if ok.sum() < 10:
        return None, None
    # the stripe's ends: the longest run of found profiles
    lab = np.cumsum(np.r_[1, np.diff(ok.astype(int)) != 0])
    run = max(((lab == v) & ok for v in np.unique(lab[ok])), key=lambda r: r.sum())
    idx = np.nonzero(run)[0]
    line = base[idx] + centre[idx, None] * nrm[idx]
    from scipy.ndimage import uniform_filter1d

    line = np.stack([uniform_filter1d(line[:, k], 5, mode="nearest") for k in range(2)], axis=1)
    out = at_fractions(line, arc_fractions(generic))
    return out, np.full(len(generic), REFINED)


def _refine_hairline(plane: TexturePlane, rough: np.ndarray, up: float = 45.0, down: float = 10.0):
    """Each hairline point moved along height to where the skin ends going up (the first 8 mm of hair: no dot)."""
    out = rough.copy()
    conf = np.full(len(rough), UNREFINED * 0.5)
    s = np.arange(-down, up + STEP / 2, STEP)
    run = int(round(8.0 / STEP))
    for i, p in enumerate(rough):
        prof = p + np.outer(s, [0.0, 1.0])
        col = plane.colour(prof)
        hair = plane.not_skin(col) > SKIN_SIGMA
        valid = np.isfinite(plane.radius_at(prof))
        starts = [k for k in range(1, len(s) - run) if hair[k:k + run].all() and not hair[k - 1] and valid[k]]
        if not starts:
            continue
        k = starts[0]
        lo, hi = max(k - int(1.2 / STEP), 0), min(k + int(1.2 / STEP), len(s) - 1)
        u = col[hi] - col[lo]
        pp = (col[lo:hi + 1] - col[lo]) @ u / max(u @ u, 1e-12)
        j = np.nonzero((pp[:-1] < 0.5) & (pp[1:] >= 0.5))[0]
        shift = s[k] if len(j) == 0 else s[lo + j[0]] + STEP * (0.5 - pp[j[0]]) / max(pp[j[0] + 1] - pp[j[0]], 1e-12)
        out[i, 1] = p[1] + shift
        conf[i] = REFINED * 0.9
    return out, conf


def _refine_ridge(plane: TexturePlane, rough: np.ndarray, half_width: float = 5.0, *, lowest: bool = False):
    """Each point moved across (in x) to the surface's largest (ridge) or smallest (crease) radius nearby."""
    out = rough.copy()
    conf = np.full(len(rough), UNREFINED)
    s = np.arange(-half_width, half_width + STEP / 2, STEP)
    for i, p in enumerate(rough):
        prof = p + np.outer(s, [1.0, 0.0])
        r = plane.radius_at(prof)
        if not np.isfinite(r).all():
            continue
        r = -r if lowest else r
        k = int(np.argmax(r))
        if k in (0, len(s) - 1):
            continue
        a, b, c = r[k - 1], r[k], r[k + 1]
        den = a - 2 * b + c
        off = 0.5 * (a - c) / den if den < 0 else 0.0
        out[i, 0] = p[0] + s[k] + off * STEP
        conf[i] = REFINED
    return out, conf


def _refine_inner_lip(plane: TexturePlane, rough: np.ndarray, outer: np.ndarray, *, upper: bool, dots=()):
    """An inner lip chain moved to the edge of the open mouth, or to the slit's crease when the lips close.

    Along the vertical through each point, between the outer lips' borders:
    the lip colour is the colour 1.5 mm inside the two borders; a run of
    colours far from it in the middle is the open mouth, whose top (upper
    lip) or bottom (lower lip) edge is the point, at the halfway colour.
    Without such a run the lips touch, and the point goes to the smallest
    radius (the slit) within 3 mm.  Marker dots on the lips (``dots``, mm)
    count as lip.
    """
    dots = np.asarray(dots, dtype=np.float64).reshape(-1, 2)
    out = rough.copy()
    conf = np.full(len(rough), UNREFINED)
    # the outer contour's upper and lower borders as functions of x
    i_lo, i_hi = int(np.argmin(outer[:, 0])), int(np.argmax(outer[:, 0]))
    n = len(outer)
    arcs = [[(i_lo + k) % n for k in range((i_hi - i_lo) % n + 1)],
            [(i_hi + k) % n for k in range((i_lo - i_hi) % n + 1)]]
    borders = [outer[arc][np.argsort(outer[arc][:, 0])] for arc in arcs]
    top, bottom = sorted(borders, key=lambda a: -a[:, 1].mean())
    for i, p in enumerate(rough[1:-1], start=1):
        ht = float(np.interp(p[0], top[:, 0], top[:, 1]))
        hb = float(np.interp(p[0], bottom[:, 0], bottom[:, 1]))
        if ht - hb < 4.0:
            continue
        s = np.arange(hb + 1.5, ht - 1.5 + STEP / 2, STEP)
        prof = np.stack([np.full(len(s), p[0]), s], axis=1)
        col = plane.colour(prof)
        lip = np.concatenate([col[: int(1.0 / STEP)], col[-int(1.0 / STEP):]])
        m = lip.mean(axis=0)
        icov = np.linalg.inv(np.cov(lip.T) + np.eye(3) * 16.0)
        dd = col - m
        far = np.sqrt(np.einsum("ij,jk,ik->i", dd, icov, dd)) > SKIN_SIGMA
        if len(dots):
            far &= np.linalg.norm(prof[:, None, :] - dots[None], axis=2).min(axis=1) > DOT_RADIUS
        if far.sum() * STEP >= 0.6:
            k = np.nonzero(far)[0]
            edge = k[-1] if upper else k[0]
            step = 1 if upper else -1
            a, b = edge, min(max(edge + step * int(1.2 / STEP), 0), len(s) - 1)
            u = col[a] - col[b]
            if u @ u > 1e-6:
                pp = (col - col[b]) @ u / (u @ u)
                j = edge
                while 0 <= j + step < len(s) and pp[j + step] >= 0.5:
                    j += step
                out[i, 1] = s[j] + step * STEP * 0.5
            else:
                out[i, 1] = s[edge]
            conf[i] = REFINED
        else:
            win = np.abs(s - p[1]) <= 3.0
            r = plane.radius_at(prof[win])
            if np.isfinite(r).all() and win.sum() > 2:
                out[i, 1] = float(s[win][int(np.argmin(r))])
                conf[i] = REFINED * 0.8
    return out, conf


def _dots(plane: TexturePlane, lo, hi, *, step: float = 0.5, window: float = 9.0):
    """Centroids (mm) of the small round colour blobs (2 to 60 mm^2) in the box ``lo``-``hi`` (mm): marker dots.

    A dot is where the colour differs from its surroundings' median (a
    ``window`` mm square) by more than the skin's spread allows.
    """
    from scipy import ndimage

    xs = np.arange(lo[0], hi[0] + step / 2, step)
    ys = np.arange(lo[1], hi[1] + step / 2, step)
    X, Y = np.meshgrid(xs, ys, indexing="ij")
    pts = np.stack([X, Y], axis=-1)
    col = plane.colour(pts)
    # the surroundings' median on a grid of 1.5 mm (a dot of 5 mm is still a minority of the window), then
    # interpolated back onto the fine grid
    coarse = col[::3, ::3]
    size = int(round(window / (3 * step))) | 1
    med_c = np.stack([ndimage.median_filter(coarse[:, :, c], size=size, mode="nearest") for c in range(3)], axis=-1)
    gi = np.arange(col.shape[0]) / 3.0
    gj = np.arange(col.shape[1]) / 3.0
    GI, GJ = np.meshgrid(gi, gj, indexing="ij")
    med = np.stack([ndimage.map_coordinates(med_c[:, :, c], [GI, GJ], order=1, mode="nearest") for c in range(3)],
                   axis=-1)
    diff = col - med
    d = np.sqrt(np.einsum("...i,ij,...j->...", diff, plane.skin_icov, diff))
    surface = np.isfinite(plane.radius_at(pts))      # the colour of a void is no dot (nor joins one to it)
    d = np.where(surface, d, 0.0)
    found = dot_centroids(d > SKIN_SIGMA, d, X, Y, step)
    if len(found) >= 3:
        # second pass: the colour of the dots found on skin finds the dots on other colours (the lips) and
        # where the light falls off (the sides of the face): compared by chromaticity, brightness aside
        def chroma(c):
            c = np.asarray(c, dtype=np.float64) + 1.0
            return c / c.sum(axis=-1, keepdims=True)

        cols = chroma(plane.colour(found))
        m = np.median(cols, axis=0)           # the markers' colour: most dots found are markers
        alike = np.linalg.norm(cols - m, axis=1) < 0.06
        found = found[alike]                  # not the pupils, nostrils or other round features
        if alike.sum() >= 3:
            same = cols[alike]
            m = same.mean(axis=0)
            spread = max(float(np.sqrt(np.mean(np.sum((same - m) ** 2, axis=1)))), 0.01)
            near = np.where(surface, np.linalg.norm(chroma(col) - m, axis=-1) / spread, np.inf)
            more = dot_centroids(near < 3.0, np.clip(3.0 - near, 0, None), X, Y, step)
            if len(more):
                dist = np.linalg.norm(more[:, None] - found[None], axis=2).min(axis=1) if len(found) else \
                    np.full(len(more), np.inf)
                found = np.concatenate([found, more[dist > 2.0]])
    return found


def dot_centroids(mask, weight, X, Y, step, *, min_area: float = 2.0, max_area: float = 60.0):
    """Weighted centroids of the dot-shaped (filled elliptic) components of ``mask``.

    ``X``, ``Y`` are the coordinates of the grid's samples, ``step`` their
    spacing; a component counts when its area (in the units of X and Y,
    squared) is within ``min_area`` to ``max_area`` (default 2 to 60
    mm^2: a marker dot in the mm plane).
    """
    from scipy import ndimage

    lab, n = ndimage.label(mask)
    d = weight
    if n == 0:
        return np.zeros((0, 2))
    idx = np.arange(1, n + 1)
    area = ndimage.sum(np.ones_like(d), lab, idx) * step * step
    w = np.where(lab > 0, d, 0.0)
    wsum = ndimage.sum(w, lab, idx)
    cx = ndimage.sum(w * X, lab, idx) / wsum
    cy = ndimage.sum(w * Y, lab, idx) / wsum
    # a filled ellipse (a dot, seen obliquely on the sides of the face), not a piece of an edge: the blob
    # fills most of the ellipse of its second moments, which is at most 3 times as long as wide
    keep = (area >= min_area) & (area <= max_area)
    for i, (k, sl) in enumerate(zip(idx, ndimage.find_objects(lab))):
        if not keep[i]:
            continue
        m = lab[sl] == k
        if m.sum() < 3:
            keep[i] = False
            continue
        cov = np.cov(np.stack([X[sl][m], Y[sl][m]])) + np.eye(2) * step * step / 12
        ev = np.linalg.eigvalsh(cov)
        ellipse = 4.0 * np.pi * np.sqrt(max(ev[0] * ev[1], 1e-12))
        keep[i] = area[i] >= 0.7 * ellipse and ev[1] <= 9.0 * ev[0]
    return np.stack([cx[keep], cy[keep]], axis=1)


#: Around a marker dot's centre this far (mm) the colour is the dot's, not the skin's or the lip's.
DOT_RADIUS = 3.5

#: A marker snaps to a dot within this distance (mm) of where the generic layout puts it.
SNAP_MM = 10.0

#: A marker left without a dot that near takes a free dot up to this far (at low confidence).
SNAP_FAR_MM = 25.0


def _assign_dots(predicted: dict, dots: np.ndarray, layout: dict | None = None, anchors=None):
    """Each predicted marker (mm) moved to a dot of its own.

    Rounds of: the markers and dots that are each other's nearest within
    4 mm are paired; a thin-plate warp of the generic ``layout`` (marker ->
    generic position, mm) through the pairs (and the contours' ``anchors``,
    ``(src, dst)``) predicts the others again.  The
    rest are then assigned with least total distance within 10 mm.  A marker
    without a dot that near keeps its place at confidence 0.2; one whose dot
    is much nearer than any other gets :data:`REFINED`, one with another dot
    about as near 0.6.
    """
    from scipy.optimize import linear_sum_assignment

    names = list(predicted)
    out = {k: np.asarray(predicted[k], float).copy() for k in names}
    conf = {k: 0.2 for k in names}
    if not names or len(dots) == 0:
        return out, conf
    P0 = np.array([predicted[k] for k in names], dtype=np.float64)
    P = P0.copy()

    def distances():
        # from the first prediction or the latest, whichever is nearer: a warp through few pairs can stray
        return np.minimum(np.linalg.norm(P0[:, None, :] - dots[None, :, :], axis=2),
                          np.linalg.norm(P[:, None, :] - dots[None, :, :], axis=2))

    paired: dict[int, int] = {}
    for _ in range(4):
        D = distances()
        for i in range(len(names)):
            if i in paired:
                continue
            j = int(np.argmin(D[i]))
            if D[i, j] < 4.0 and int(np.argmin(D[:, j])) == i and j not in paired.values():
                paired[i] = j
        if layout is None or len(paired) < 4 or len(paired) == len(names):
            break
        from facevis.fit.morph import tps_warp

        src = np.array([layout[names[i]] for i in paired])
        dst = np.array([dots[j] for j in paired.values()])
        if anchors is not None:
            src, dst = np.concatenate([src, anchors[0]]), np.concatenate([dst, anchors[1]])
        rest = [i for i in range(len(names)) if i not in paired]
        P[rest] = tps_warp(np.array([layout[names[i]] for i in rest]), src, dst, smoothing=0.1 * len(src))
    D = distances()
    for i, j in paired.items():
        D[i, :] = 1e6
        D[i, j] = 0.0
        D[[k for k in range(len(names)) if k != i], j] = 1e6
    rows, cols = linear_sum_assignment(np.where(D <= SNAP_FAR_MM, D, 1e6))
    Dtrue = distances()
    for i, j in zip(rows, cols):
        if D[i, j] <= SNAP_FAR_MM:
            out[names[i]] = dots[j].copy()
            others = np.delete(Dtrue[i], j)
            margin = (others.min() - Dtrue[i, j]) if len(others) else SNAP_MM
            if i in paired or (D[i, j] <= SNAP_MM and margin > 3.0):
                conf[names[i]] = REFINED
            elif D[i, j] <= SNAP_MM:
                conf[names[i]] = 0.6
            else:
                conf[names[i]] = 0.45          # a dot far from where the layout says: a person checks it
    return out, conf


def _keep_marker_sides(pts, generic_pts, markers: dict, generic, gpts, clearance: float = 1.5):
    """An open contour's interior points moved in height so that every marker keeps its generic side of it.

    Where a marker (mm) lies within the contour's span, the contour's height
    under it must be on the side it is in the generic layout, at least
    ``clearance`` mm or half the generic layout's distance away; the two
    points about the marker move.
    """
    out = np.array(pts, dtype=np.float64, copy=True)
    gm = generic.contours.markers
    for name, p in markers.items():
        if name not in gm:
            continue
        g = gpts[gm[name]]
        if not (min(generic_pts[0, 0], generic_pts[-1, 0]) < g[0] < max(generic_pts[0, 0], generic_pts[-1, 0])):
            continue
        order = np.argsort(generic_pts[:, 0])
        offset = g[1] - np.interp(g[0], generic_pts[order, 0], generic_pts[order, 1])
        side = np.sign(offset)
        room = max(clearance, 0.5 * abs(offset))
        o = np.argsort(out[:, 0])
        if not (out[o[0], 0] < p[0] < out[o[-1], 0]) or side == 0:
            continue
        here = np.interp(p[0], out[o, 0], out[o, 1])
        if side * (p[1] - here) >= room:
            continue
        # the two points around the marker's x move by the shortfall
        k = int(np.searchsorted(out[o, 0], p[0]))
        for j in (o[max(k - 1, 1)], o[min(k, len(o) - 2)]):
            if 0 < j < len(out) - 1:
                out[j, 1] = min(out[j, 1], p[1] - room) if side > 0 else max(out[j, 1], p[1] + room)
    return out


def _skin_points(theta_height_mm, features: dict, margin: float = 4.0) -> np.ndarray:
    """Landmarks at least ``margin`` mm from every feature contour point."""
    feats = np.concatenate(list(features.values()))
    lm = theta_height_mm[np.isfinite(theta_height_mm).all(axis=1)]
    from scipy.spatial import cKDTree

    d, _ = cKDTree(feats).query(lm)
    return lm[d > margin]


def refine_marks(scan, generic, contours: dict, confidence: dict, *, place, markers=None, landmarks=None):
    """Refine automatic marks on the scan's colour map and surface (see the module docstring).

    Parameters
    ----------
    scan : facevis.io.scan.CylindricalScan
    generic : facevis.fit.generic.GenericMesh
    contours, confidence : dict
        The model's contours (theta, height) and their confidences.
    place : callable
        ``place(contours) -> {marker: (theta, height)}``: where the generic
        layout puts the markers given the contours (called on the refined ones).
    markers : collection of str, optional
        The markers to keep (default all that ``place`` gives).
    landmarks : ndarray (468, 2), optional
        The landmarks on the scan; those on no feature sample the skin.

    Returns
    -------
    contours, confidence, markers, marker_confidence : dict
    """
    mm = np.array([ARC_RADIUS, 1.0])
    plane = TexturePlane(scan)
    c_mm = {k: np.asarray(v, float) * mm for k, v in contours.items()}
    gpts = np.asarray(generic.mesh.points, dtype=np.float64)[:, :2] * mm
    g_mm = {k: gpts[list(nodes)] for k, (nodes, _) in generic.contours.contours.items()}
    if landmarks is not None:
        probes = _skin_points(np.asarray(landmarks, float) * mm, c_mm)
    else:
        probes = np.concatenate([v for v in c_mm.values()])
    plane.fit_skin(probes)
    out = dict(c_mm)
    conf = {k: np.asarray(v, float).copy() for k, v in confidence.items()}

    def put(name, pts, cf):
        if pts is not None:
            out[name], conf[name] = pts, cf
        else:
            conf[name] = conf[name] * UNREFINED

    every = np.concatenate(list(c_mm.values()))
    dots = _dots(plane, every.min(axis=0) - 15.0, every.max(axis=0) + 15.0)
    for name in ("eye_right", "eye_left", "lips_outer"):
        if name in out:
            put(name, *_refine_closed(plane, c_mm[name], g_mm[name], dots=dots))
    for name in ("brow_right", "brow_left"):
        if name in out:
            put(name, *_refine_stripe(plane, c_mm[name], g_mm[name]))
    if "hairline" in out:
        # along the hairline its points are where a warp of the refined features nearer the centre of the face
        # puts them (the model's forehead outline says nothing of where the generic hairline ends), then each
        # moves up or down to the hair's edge
        start = c_mm["hairline"]
        inner = [k for k in ("eye_right", "eye_left", "brow_right", "brow_left") if k in out]
        if len(inner) >= 2:
            from facevis.fit.morph import tps_warp

            start = tps_warp(g_mm["hairline"], np.concatenate([g_mm[k] for k in inner]),
                             np.concatenate([out[k] for k in inner]))
            start[:, 1] = np.interp(start[:, 0], *_ascending(c_mm["hairline"]))
        put("hairline", *_refine_hairline(plane, start))
    if "nose_bridge" in out:
        # the model's chain, cut where the generic contour's ends fall, moved onto the ridge (a warp of the eyes
        # and brows, as for the hairline, misplaces it on Fran by 8 mm: noses differ more than foreheads)
        put("nose_bridge", *_refine_ridge(plane, c_mm["nose_bridge"]))
    if "lips_outer" in out:
        for name in ("lips_inner_upper", "lips_inner_lower"):
            if name in out:
                put(name, *_refine_inner_lip(plane, out[name], out["lips_outer"], upper=name.endswith("upper"),
                                             dots=dots))
    share_corners(out, generic)
    # contours without an edge to refine on (the nasolabial folds, the nose's base) are carried by a warp of the
    # refined ones: the model's nose base crosses the carried folds where it errs (3 mm on the digital speaker)
    refined = [k for k in REFINED_FEATURES if k in out]
    carried = [k for k in out if k.startswith("cheek") or k == "nose_base"]
    if carried and len(refined) >= 3:
        from facevis.fit.morph import tps_warp

        src = np.concatenate([g_mm[k] for k in refined])
        dst = np.concatenate([out[k] for k in refined])
        for k in carried:
            out[k] = tps_warp(g_mm[k], src, dst)
    # the markers: where the generic layout puts them given the refined contours, then on their dots
    predicted = {k: np.asarray(v, float) * mm for k, v in place({k: v / mm for k, v in out.items()}).items()
                 if markers is None or k in markers}
    gm = generic.contours.markers
    new_markers, new_mconf = _assign_dots(predicted, dots, {k: gpts[gm[k]] for k in predicted if k in gm},
                                          anchors=contour_anchors(generic, {k: v / mm for k, v in out.items()}))
    if "lips_inner_upper" in out and "lips_inner_lower" in out:
        up, lo = out["lips_inner_upper"], out["lips_inner_lower"]
        if len(up) == len(lo):
            # closed lips: the two chains run SLIT_GAP apart about the slit, never crossed
            crossed = up[1:-1, 1] < lo[1:-1, 1] + SLIT_GAP
            mid = (up[1:-1, 1][crossed] + lo[1:-1, 1][crossed]) / 2
            up[1:-1, 1][crossed], lo[1:-1, 1][crossed] = mid + SLIT_GAP / 2, mid - SLIT_GAP / 2
        for name in ("lips_inner_upper", "lips_inner_lower"):
            out[name] = _keep_marker_sides(out[name], g_mm[name], new_markers, generic, gpts)
    if "jaw" in out:          # the model's jaw is the weakest contour: the chin and jaw markers say where it is not
        out["jaw"] = _keep_marker_sides(out["jaw"], g_mm["jaw"], new_markers, generic, gpts)
    share_corners(out, generic)
    return ({k: v / mm for k, v in out.items()}, {k: np.clip(v, 0, 1) for k, v in conf.items()},
            {k: v / mm for k, v in new_markers.items()}, new_mconf)


def contour_anchors(generic, contours: dict, names=None) -> tuple[np.ndarray, np.ndarray]:
    """Generic contour nodes and their points on the scan, each node once: ``(src, dst)`` in mm.

    Only the contours ``names`` (default: all) that the generic mesh has.
    """
    gpts = np.asarray(generic.mesh.points, dtype=np.float64)[:, :2]
    gc = generic.contours.contours
    nodes, pts = [], []
    for name, (ids, _) in gc.items():
        if names is not None and name not in names:
            continue
        nodes += list(ids)
        pts.append(np.asarray(contours[name], float))
    nodes, first = np.unique(np.array(nodes), return_index=True)
    return gpts[nodes] * _MM, np.concatenate(pts)[first] * _MM


def share_corners(out: dict, generic) -> None:
    """The inner lip chains' ends put on the outer lips' corners (the nodes they share), in place."""
    gc = generic.contours.contours
    if "lips_outer" not in out or "lips_outer" not in gc:
        return
    nodes_outer = list(gc["lips_outer"][0])
    for name in ("lips_inner_upper", "lips_inner_lower"):
        if name not in out:
            continue
        nodes = list(gc[name][0])
        pts = np.array(out[name], dtype=np.float64, copy=True)
        for end in (0, -1):
            if nodes[end] in nodes_outer:
                pts[end] = out["lips_outer"][nodes_outer.index(nodes[end])]
        out[name] = pts
