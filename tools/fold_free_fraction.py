"""How often the fit folds on consistent marks: the untangler beside the relaxation it replaced.

Consistent marks are made from a session's own marks by a random warp of the
(theta, height) plane toward the proportions of a real face (issue 13: outer
eye corners +-60 mm where the generic mesh has +-44, inner +-26 (+-17), mouth
corners +-30 (+-25), jaw angles +-96 (+-67); eye line to mouth line 68 mm (51),
eye line to brows 22 (13), mouth to chin 40 (42)).  Each warp is injective by
construction (heights through a monotone piecewise-linear map, each row's arc
length through a monotone piecewise-linear map whose knots move with the
height), so it keeps every order among the marks: which side of a contour a
marker lies on, which contour lies above which.  A fold-free fit of these marks
exists whenever the generic mesh's own marker nodes are consistent with them.

For every warp (random fraction of the way from the generic proportions to the
real ones and somewhat beyond, left and right apart, a small random shear) and
every scan's marks, it runs the feature morph in the plane twice: with
:func:`facevis.fit.morph.untangle` (now) and with the neighbour-averaging
relaxation it replaced (before, copied here as :func:`relax_before`), and
counts the fits that end with no flipped triangle.

Run it as ``python tools/fold_free_fraction.py [SESSION] [--warps N] [--seed S]``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from facevis.errors import InputError  # noqa: E402
from facevis.fit import filters  # noqa: E402
from facevis.fit.generic import read_generic  # noqa: E402
from facevis.fit.marks import Marks  # noqa: E402
from facevis.fit.morph import FoldError, flipped_triangles  # noqa: E402
from facevis.fit.sampler import ARC_RADIUS  # noqa: E402
from facevis.io.session import load_session  # noqa: E402

#: (generic, real) arc lengths from the midline (mm) at the eye line and at the mouth line.
EYE_KNOTS = ((17.0, 26.0), (44.0, 60.0))
MOUTH_KNOTS = ((25.0, 30.0), (67.0, 96.0))
#: (generic, real) heights relative to the eye line (mm): brows, mouth, chin (mouth - 42 -> mouth - 40).
HEIGHT_KNOTS = ((13.0, 22.0), (-51.0, -68.0), (-93.0, -108.0))


def relax_before(points, triangles, fixed, *, max_iterations: int = 200, reference=None):
    """The relaxation of facevis before the untangler: free nodes of flipped triangles to their neighbours' mean."""
    X = np.array(points, dtype=np.float64)
    tri = np.asarray(triangles, dtype=np.int64)
    fixed = np.asarray(fixed, dtype=bool)
    n = len(X)
    edges = np.concatenate([tri[:, [0, 1]], tri[:, [1, 2]], tri[:, [2, 0]]])
    edges = np.concatenate([edges, edges[:, ::-1]])
    for it in range(max_iterations + 1):
        bad = flipped_triangles(X, tri)
        if not bad.any():
            return X, it
        if it == max_iterations:
            break
        active = np.zeros(n, bool)
        active[tri[bad].ravel()] = True
        active[edges[active[edges[:, 0]], 1]] = True
        active &= ~fixed
        acc = np.zeros_like(X)
        cnt = np.zeros(n)
        np.add.at(acc, edges[:, 0], X[edges[:, 1]])
        np.add.at(cnt, edges[:, 0], 1)
        X[active] = acc[active] / cnt[active, None]
    raise FoldError("stays flipped", np.nonzero(flipped_triangles(X, tri))[0])


def _piecewise(x, knots_from, knots_to):
    """Monotone piecewise-linear map through (0, 0) and the knots, slope 1 beyond the last knot."""
    xf = np.concatenate([[0.0], knots_from])
    xt = np.concatenate([[0.0], knots_to])
    y = np.interp(x, xf, xt)
    return np.where(x > xf[-1], xt[-1] + (x - xf[-1]), y)


class RealProportionsWarp:
    """A random injective warp of the plane toward real proportions (see the module docstring).

    ``t`` in [0, beyond]: 0 keeps the generic proportions, 1 reaches the real ones; drawn per knot and side.
    """

    def __init__(self, rng, *, centre_theta: float, eye_h: float, beyond: float = 1.25, shear_deg: float = 4.0):
        self.c, self.eye_h = centre_theta, eye_h

        def draw(pairs):
            t = rng.uniform(0.0, beyond, size=len(pairs))
            return np.array([a for a, _ in pairs]), np.array([a + ti * (b - a) for (a, b), ti in zip(pairs, t)])

        self.rows = {side: (draw(EYE_KNOTS), draw(MOUTH_KNOTS)) for side in (1, -1)}
        hf, ht = draw(HEIGHT_KNOTS)
        order = np.argsort(hf)
        self.h_from, self.h_to = hf[order], ht[order]
        self.shear = np.tan(np.radians(rng.uniform(-shear_deg, shear_deg)))

    def _height(self, h):
        rel = h - self.eye_h
        xf = np.concatenate([self.h_from[:2], [0.0], self.h_from[2:]])
        xt = np.concatenate([self.h_to[:2], [0.0], self.h_to[2:]])
        y = np.interp(rel, xf, xt)
        y = np.where(rel < xf[0], xt[0] + (rel - xf[0]), y)
        y = np.where(rel > xf[-1], xt[-1] + (rel - xf[-1]), y)
        return self.eye_h + y

    def __call__(self, theta_height):
        """The warped ``(n, 2)`` (theta rad, height mm)."""
        th = np.asarray(theta_height, dtype=np.float64).reshape(-1, 2)
        x = (th[:, 0] - self.c) * ARC_RADIUS
        rel = th[:, 1] - self.eye_h
        mouth_rel = HEIGHT_KNOTS[1][0]
        # 0 at and above the eye line, 1 at and below the mouth line
        a = np.clip(rel / mouth_rel, 0.0, 1.0)
        out_x = np.empty_like(x)
        for side in (1, -1):
            m = (np.sign(x) == side) | ((x == 0) & (side == 1))
            (ef, et), (mf, mt) = self.rows[side]
            ax = np.abs(x[m])
            out_x[m] = side * ((1 - a[m]) * _piecewise(ax, ef, et) + a[m] * _piecewise(ax, mf, mt))
        out_h = self._height(th[:, 1])
        out_x = out_x + self.shear * (out_h - self.eye_h)
        return np.column_stack([self.c + out_x / ARC_RADIUS, out_h])


def warp_marks(marks: Marks, warp) -> Marks:
    """The marks carried by ``warp``."""
    return Marks(contours={k: warp(v) for k, v in marks.contours.items()},
                 markers={k: warp(v)[0] for k, v in marks.markers.items()}, scan=marks.scan, source=marks.source)


def _fits(generic, marks) -> bool:
    morph = filters.FeatureMorphFilter()
    morph.SetInputDataObject(0, generic.mesh)
    morph.SetContours(generic.contours)
    morph.SetMarks(marks)
    try:
        morph.update()
    except InputError:
        return False
    out = morph.GetOutputDataObject(0)
    import pyvista as pv

    m = pv.wrap(out)
    return not flipped_triangles(np.asarray(m.points)[:, :2] * [ARC_RADIUS, 1.0], m.regular_faces).any()


def draw_warps(session_dir, *, n_warps: int, seed: int):
    """``(generic, marks by scan, warps)``: a session's generic mesh and marks, and random warps.

    ``n_warps`` warps toward real proportions centred on the session's first
    scan's face; the same for the same ``seed``.
    """
    from facevis.fit.marks import read_marks

    session = load_session(session_dir)
    generic = read_generic(session.generic_mesh, session.generic_contours)
    marks = {name: read_marks(session.scans[name].marks) for name in session.shapes}
    neutral = marks[session.shapes[0]]
    centre = float(np.median(np.concatenate([v[:, 0] for v in neutral.contours.values()])))
    eye_h = float(np.mean([v[:, 1].mean() for k, v in neutral.contours.items() if k.startswith("eye")]))
    rng = np.random.default_rng(seed)
    return generic, marks, [RealProportionsWarp(rng, centre_theta=centre, eye_h=eye_h) for _ in range(n_warps)]


def measure(session_dir, *, n_warps: int = 40, seed: int = 13) -> dict:
    """Fractions of fits without a flipped triangle, before and after, over ``n_warps`` random warps."""
    generic, marks, warps = draw_warps(session_dir, n_warps=n_warps, seed=seed)
    result = {}
    for label, func in (("before", relax_before), ("after", filters.untangle)):
        saved = filters.untangle
        filters.untangle = func
        try:
            t0 = time.perf_counter()
            ok = np.array([[_fits(generic, warp_marks(m, w)) for m in marks.values()] for w in warps])
            result[label] = {"scans": float(ok.mean()), "sessions": float(ok.all(axis=1).mean()),
                             "seconds": time.perf_counter() - t0, "n": int(ok.size)}
        finally:
            filters.untangle = saved
    return result


def _crosses_any(p, q, segments) -> bool:
    A, B = segments[:, 0], segments[:, 1]

    def orient(a, b, c):
        return (b[..., 0] - a[..., 0]) * (c[..., 1] - a[..., 1]) - (b[..., 1] - a[..., 1]) * (c[..., 0] - a[..., 0])

    return bool(((orient(A, B, p) * orient(A, B, q) < 0) & (orient(p, q, A) * orient(p, q, B) < 0)).any())


def measure_spots(session_dir, *, n_trials: int = 20, radius_mm: float = 4.0, seed: int = 13) -> dict:
    """Other, equally reasonable marker spots: fits with the generic mesh as it is, and adapted to the spots.

    Each trial moves every marker's marks by one random offset (uniform in a
    disk of ``radius_mm``, the same (theta, height) offset on every scan, so
    the marks stay consistent: an offset that would carry a marker across a
    contour on any scan is drawn again).  Before: the fit with
    the generic mesh's own marker nodes; after: with the mesh adapted to the
    spots (:func:`facevis.fit.adapt.adapt_generic`, from the first scan's marks).
    """
    from facevis.fit.adapt import adapt_generic
    from facevis.fit.marks import read_marks

    session = load_session(session_dir)
    generic = read_generic(session.generic_mesh, session.generic_contours)
    marks = {name: read_marks(session.scans[name].marks) for name in session.shapes}
    first = marks[session.shapes[0]]
    segs = {k: np.concatenate([np.stack([v[:-1], v[1:]], axis=1) for v in m.contours.values()]) * [ARC_RADIUS, 1]
            for k, m in marks.items()}
    rng = np.random.default_rng(seed)
    ok = {"before": [], "after": []}
    t0 = time.perf_counter()
    for _ in range(n_trials):
        offset = {}
        for name in first.markers:
            while True:
                r, a = radius_mm * np.sqrt(rng.uniform()), rng.uniform(0, 2 * np.pi)
                d = np.array([r * np.cos(a), r * np.sin(a)])
                if not any(_crosses_any(np.asarray(m.markers[name]) * [ARC_RADIUS, 1],
                                        np.asarray(m.markers[name]) * [ARC_RADIUS, 1] + d, segs[k])
                           for k, m in marks.items()):
                    offset[name] = d / [ARC_RADIUS, 1]
                    break
        moved = {k: Marks(contours=m.contours, markers={n: v + offset[n] for n, v in m.markers.items()},
                          scan=m.scan, source=m.source) for k, m in marks.items()}
        ok["before"].append([_fits(generic, m) for m in moved.values()])
        try:
            adapted, _ = adapt_generic(generic, moved[session.shapes[0]], list(first.markers), replace=True)
            ok["after"].append([_fits(adapted, m) for m in moved.values()])
        except InputError:
            ok["after"].append([False] * len(moved))
    return {k: {"scans": float(np.mean(v)), "sessions": float(np.all(v, axis=1).mean()), "n": int(np.size(v)),
                "seconds": time.perf_counter() - t0} for k, v in ok.items()}


def main(argv=None) -> int:
    """Print the fractions before and after (see the module docstring)."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("session", nargs="?", default=str(REPO / "sample_data" / "digital_speaker"))
    ap.add_argument("--warps", type=int, default=40)
    ap.add_argument("--seed", type=int, default=13)
    ap.add_argument("--spots", type=int, default=0, metavar="N",
                    help="also N trials of other marker spots (the generic layout as it is vs adapted)")
    args = ap.parse_args(argv)
    if args.spots:
        res = measure_spots(args.session, n_trials=args.spots, seed=args.seed)
        n_scans = len(load_session(args.session).shapes)
        print(f"{args.spots} trials of marker spots moved up to 4 mm (consistent), x {n_scans} scans")
        print(f"{'':22} {'scans that fit':>15} {'sessions that fit':>18}")
        for label, text in (("before", "generic layout as is"), ("after", "adapted to the spots")):
            r = res[label]
            print(f"{text:22} {100 * r['scans']:14.1f}% {100 * r['sessions']:17.1f}%")
    res = measure(args.session, n_warps=args.warps, seed=args.seed)
    print(f"{args.warps} random consistent warps toward real proportions x {res['after']['n'] // args.warps} scans")
    print(f"{'':8} {'scans that fit':>15} {'sessions that fit':>18} {'time (s)':>9}")
    for label in ("before", "after"):
        r = res[label]
        print(f"{label:8} {100 * r['scans']:14.1f}% {100 * r['sessions']:17.1f}% {r['seconds']:9.1f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
