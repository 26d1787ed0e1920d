"""Geodesic distances along a mesh against analytic truths: plane, cylinder (unrolled), sphere (great circle).

The meshes are irregular (a jittered grid, Delaunay in the parameter plane), so the zig-zag of paths over
edges shows; every method is held to the error that follows from how it works.
"""

from __future__ import annotations

import numpy as np
import pytest
import pyvista as pv
from scipy.spatial import Delaunay

from facevis import FacevisError
from facevis.evaluation.geodesics import GEODESIC_METHODS, geodesic_distances

R = 90.0


def _mesh(kind: str, n: int = 17, half: float = 60.0, seed: int = 0):
    """Points, triangles and the true geodesic from vertex i, on an n x n jittered grid of [-half, half]^2."""
    g = np.linspace(-half, half, n)
    uv = np.stack(np.meshgrid(g, g, indexing="ij"), axis=-1).reshape(-1, 2)
    inner = np.all(np.abs(uv) < half - 1e-9, axis=1)
    uv[inner] += np.random.default_rng(seed).uniform(-0.3, 0.3, (int(inner.sum()), 2)) * (g[1] - g[0])
    if kind == "sphere":
        uv = uv[np.hypot(uv[:, 0], uv[:, 1]) <= half + 1e-9]
    tri = Delaunay(uv).simplices
    if kind == "plane":
        pts = np.c_[uv, np.zeros(len(uv))]
    elif kind == "cylinder":
        pts = np.c_[R * np.sin(uv[:, 0] / R), uv[:, 1], R * np.cos(uv[:, 0] / R)]
    else:
        rho, az = np.hypot(uv[:, 0], uv[:, 1]) / R, np.arctan2(uv[:, 1], uv[:, 0])
        unit = np.c_[np.sin(rho) * np.cos(az), np.sin(rho) * np.sin(az), np.cos(rho)]
        pts = R * unit

    def truth(i):
        if kind == "sphere":
            return R * np.arccos(np.clip(unit @ unit[i], -1.0, 1.0))
        return np.linalg.norm(uv - uv[i], axis=1)

    return pts, tri, truth


def _middle(pts, k=3):
    return list(np.argsort(np.linalg.norm(pts[:, :2], axis=1))[:k * 4:4])


def test_exact_geodesic_on_a_plane_is_the_euclidean_distance():
    pts, tri, truth = _mesh("plane")
    src = _middle(pts)
    d = geodesic_distances(pts, tri, src, method="exact")
    true = np.stack([truth(i) for i in src], axis=1)
    # the square is convex, so the straight segment lies on the mesh: flips straighten the path onto it exactly
    np.testing.assert_allclose(d, true, atol=1e-9)


@pytest.mark.parametrize("kind", ["cylinder", "sphere"])
def test_exact_geodesic_on_a_curved_mesh_is_the_true_one_within_the_chords(kind):
    pts, tri, truth = _mesh(kind)
    src = _middle(pts)
    d = geodesic_distances(pts, tri, src, method="exact")
    true = np.stack([truth(i) for i in src], axis=1)
    far = (true > 5.0) & (true < 35.0)                          # paths inside the middle 45 mm: no border slivers
    rel = d[far] / true[far] - 1.0
    # the flat triangles lie inside the surface, at most depth = R - sqrt(R^2 - rho^2) below it (rho: the largest
    # circumradius, the circumcircle lies on the surface); pushing a path on them out onto the surface stretches
    # it by at most R / (R - depth), so the mesh's geodesic is shorter than the true one by at most depth / R; it
    # can also be longer, where it crosses the ridges of the edges, by as much
    middle = tri[np.linalg.norm(pts[tri].mean(axis=1)[:, :2], axis=1) < 46.0]
    a, b, c = (pts[middle[:, k]] for k in range(3))
    la, lb, lc = (np.linalg.norm(x, axis=1) for x in (b - c, c - a, a - b))
    rho = (la * lb * lc / (2.0 * np.linalg.norm(np.cross(b - a, c - a), axis=1))).max()
    depth = R - np.sqrt(R**2 - rho**2)
    assert 0.05 < depth < 0.3                                  # mm, for 7.5 mm edges jittered
    assert rel.min() >= -depth / R - 1e-9
    assert rel.max() <= depth / R
    assert np.abs(rel).max() > 1e-5                            # the chords do show: this is not the flat plane


@pytest.mark.parametrize("kind", ["plane", "cylinder", "sphere"])
def test_dijkstra_is_an_upper_bound_within_its_zigzag(kind):
    pts, tri, truth = _mesh(kind)
    src = _middle(pts)
    d = geodesic_distances(pts, tri, src)
    exact = geodesic_distances(pts, tri, src, method="exact")
    true = np.stack([truth(i) for i in src], axis=1)
    assert np.all(d >= exact - 1e-9)                  # every Dijkstra path is a path on the surface
    far = true > 10.0
    rel = d[far] / true[far] - 1.0
    # over edges and unfolded pairs of triangles on an irregular mesh: about 2 % on average, at most ~20 %
    assert 0.005 < rel.mean() < 0.04 and rel.max() < 0.25
    assert d.shape == (len(pts), len(src))
    np.testing.assert_array_equal(d[src, np.arange(len(src))], 0.0)


def test_heat_method_is_close_on_a_fine_mesh_and_rough_on_a_coarse_one():
    fine_pts, fine_tri, fine_truth = _mesh("cylinder", n=61)
    src = _middle(fine_pts, 2)
    true = np.stack([fine_truth(i) for i in src], axis=1)
    d = geodesic_distances(fine_pts, fine_tri, src, method="heat")
    far = (true > 10.0) & (true < 50.0)
    assert np.abs(d[far] / true[far] - 1.0).max() < 0.06       # 2 mm edges: a few per cent
    coarse_pts, coarse_tri, coarse_truth = _mesh("cylinder", n=9)
    src = _middle(coarse_pts, 1)
    d = geodesic_distances(coarse_pts, coarse_tri, src, method="heat")
    true = coarse_truth(src[0])[:, None]
    far = true > 10.0
    assert np.abs(d[far] / true[far] - 1.0).max() < 0.4         # 15 mm edges: the heat flow smooths it out


@pytest.mark.parametrize("method", GEODESIC_METHODS)
def test_every_method_cuts_at_the_limit_and_keeps_components_apart(method):
    pts, tri, _ = _mesh("plane", n=9)
    other = np.c_[pts[:, :2] + [500.0, 0.0], pts[:, 2]]             # a second, separate plane
    both = np.vstack([pts, other])
    tris = np.vstack([tri, tri + len(pts)])
    src = [int(np.argmin(np.linalg.norm(pts, axis=1)))]
    d = geodesic_distances(both, tris, src, method=method)[:, 0]
    assert np.all(np.isfinite(d[:len(pts)])) and np.all(np.isinf(d[len(pts):]))
    cut = geodesic_distances(both, tris, src, limit=30.0, method=method)[:, 0]
    assert np.all(np.isinf(cut[d > 30.0 + 1e-9])) and np.all(np.isfinite(cut[d < 25.0]))


@pytest.mark.parametrize("method", ["exact", "heat"])
def test_library_geodesics_go_round_a_slit(method):
    a = pv.Plane(center=(0, 6, 0), i_size=40, j_size=10, i_resolution=20, j_resolution=5).triangulate()
    b = pv.Plane(center=(0, -6, 0), i_size=40, j_size=10, i_resolution=20, j_resolution=5).triangulate()
    bridge = pv.Plane(center=(-22, 0, 0), i_size=4, j_size=22, i_resolution=2, j_resolution=11).triangulate()
    u = (a + b + bridge).clean(tolerance=1e-6)
    pts = np.asarray(u.points)
    top = int(np.argmin(np.linalg.norm(pts - [20, 1, 0], axis=1)))
    bottom = int(np.argmin(np.linalg.norm(pts - [20, -1, 0], axis=1)))
    d = geodesic_distances(pts, u.regular_faces, [top], method=method)[:, 0]
    assert d[bottom] > 75                    # round the bridge (about 2 x 40 mm), not the 2 mm across the gap


def test_bad_methods_and_meshes_are_refused():
    pts = np.array([[0.0, 0, 0], [1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0]])
    with pytest.raises(FacevisError, match="unknown method 'fmm'"):
        geodesic_distances(pts, [[0, 1, 2]], [0], method="fmm")
    # a tetrahedron wound inconsistently: the edge flips need an oriented manifold
    with pytest.raises(FacevisError, match="manifold, oriented"):
        geodesic_distances(pts, [[0, 1, 2], [0, 1, 3], [0, 2, 3], [1, 2, 3]], [0], method="exact")
