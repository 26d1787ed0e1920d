"""Feature morphing kernels: identity, similarity transforms, exact features, folds."""

from __future__ import annotations

import numpy as np
import pytest

from facevis import FacevisError
from facevis.fit.morph import beier_neely, flipped_triangles, morph_points, tps_warp, untangle


def _features(rng):
    """Two polylines and three isolated points, like contours and markers."""
    a = np.column_stack([np.linspace(-30, 30, 7), 10 + 3 * np.sin(np.linspace(0, 3, 7))])
    t = np.linspace(0, 2 * np.pi, 9)[:-1]
    b = np.column_stack([20 * np.cos(t), -20 + 8 * np.sin(t)])
    pts = rng.uniform(-40, 40, size=(3, 2))
    src = np.concatenate([a, b, pts])
    seg = [(i, i + 1) for i in range(6)] + [(7 + i, 7 + (i + 1) % 8) for i in range(8)]
    iso = np.arange(15, 18)
    return src, np.array(seg), iso


def _similarity(angle, scale, shift):
    c, s = np.cos(angle), np.sin(angle)
    R = scale * np.array([[c, -s], [s, c]])
    return lambda X: np.asarray(X) @ R.T + shift


@pytest.mark.parametrize("method", ["beier-neely", "tps"])
def test_identity_leaves_points_in_place(method):
    rng = np.random.default_rng(1)
    src, seg, iso = _features(rng)
    X = rng.uniform(-50, 50, size=(500, 2))
    np.testing.assert_allclose(morph_points(X, src, src, seg, iso, method=method), X, atol=1e-9)


@pytest.mark.parametrize("method", ["beier-neely", "tps"])
@pytest.mark.parametrize("angle, scale, shift", [(0.0, 1.0, (3.0, -2.0)), (0.3, 1.0, (0.0, 0.0)),
                                                 (0.0, 1.25, (0.0, 0.0)), (-0.2, 0.8, (5.0, 7.0))])
def test_known_similarity_is_recovered_exactly(method, angle, scale, shift):
    rng = np.random.default_rng(2)
    src, seg, iso = _features(rng)
    S = _similarity(angle, scale, np.asarray(shift))
    X = rng.uniform(-50, 50, size=(500, 2))
    np.testing.assert_allclose(morph_points(X, src, S(src), seg, iso, method=method), S(X), atol=1e-8)


@pytest.mark.parametrize("method", ["beier-neely", "tps"])
def test_feature_points_land_exactly_on_their_marks(method):
    rng = np.random.default_rng(3)
    src, seg, iso = _features(rng)
    dst = src + rng.normal(scale=2.0, size=src.shape)
    X = np.concatenate([src, rng.uniform(-50, 50, size=(200, 2))])
    out = morph_points(X, src, dst, seg, iso, method=method)
    np.testing.assert_allclose(out[: len(src)], dst, atol=1e-8)


def test_beier_neely_follows_a_single_segment_pair():
    # one segment moved: every point moves by that segment's similarity
    src = np.array([[[0.0, 0.0], [10.0, 0.0]]])
    dst = np.array([[[5.0, 5.0], [5.0, 25.0]]])  # rotated 90 degrees, scaled 2, shifted
    X = np.array([[5.0, 1.0], [0.0, -3.0], [12.0, 4.0]])
    expected = np.array([[5.0, 5.0], [5.0, 5.0], [5.0, 5.0]]) + np.column_stack([-2 * X[:, 1], 2 * X[:, 0]])
    np.testing.assert_allclose(beier_neely(X, src, dst), expected, atol=1e-12)


def test_morph_never_modifies_its_inputs():
    rng = np.random.default_rng(4)
    src, seg, iso = _features(rng)
    dst = src + 1.0
    X = rng.uniform(-50, 50, size=(50, 2))
    copies = [a.copy() for a in (X, src, dst, seg, iso)]
    morph_points(X, src, dst, seg, iso)
    for a, b in zip((X, src, dst, seg, iso), copies):
        np.testing.assert_array_equal(a, b)


def test_zero_length_segment_and_unknown_method_are_refused():
    with pytest.raises(FacevisError, match="zero length"):
        beier_neely(np.zeros((1, 2)), np.zeros((1, 2, 2)), np.ones((1, 2, 2)))
    with pytest.raises(FacevisError, match="unknown morph method"):
        morph_points(np.zeros((1, 2)), np.zeros((3, 2)), np.zeros((3, 2)), [], [], method="magic")
    with pytest.raises(FacevisError, match="at least 3"):
        tps_warp(np.zeros((1, 2)), np.zeros((2, 2)), np.zeros((2, 2)))


def _grid(n=6):
    x, y = np.meshgrid(np.arange(n, dtype=float), np.arange(n, dtype=float), indexing="ij")
    pts = np.column_stack([x.ravel(), y.ravel()])
    idx = np.arange(n * n).reshape(n, n)
    a, b, c, d = idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]
    tri = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)])
    return pts, tri


def test_untangle_unfolds_a_pushed_node_and_keeps_fixed_nodes():
    pts, tri = _grid()
    assert not flipped_triangles(pts, tri).any()
    bad = pts.copy()
    bad[14] += [1.6, 1.3]  # an interior node pushed across its neighbours
    assert flipped_triangles(bad, tri).any()
    fixed = np.zeros(len(pts), bool)
    fixed[[0, 5, 30, 35, 7]] = True
    out, iterations = untangle(bad, tri, fixed)
    assert iterations > 0 and not flipped_triangles(out, tri).any()
    np.testing.assert_array_equal(out[fixed], bad[fixed])
    np.testing.assert_array_equal(bad[14], pts[14] + [1.6, 1.3])  # input untouched


def test_untangle_refuses_a_fold_of_fixed_nodes():
    pts, tri = _grid(3)
    bad = pts.copy()
    bad[4] += [1.5, 1.5]
    with pytest.raises(FacevisError, match="only fixed nodes") as err:
        untangle(bad, tri, np.ones(len(pts), bool), max_iterations=5)
    from facevis.fit.morph import FoldError

    assert isinstance(err.value, FoldError) and err.value.triangles.size > 0
    assert flipped_triangles(bad, tri)[err.value.triangles].all()       # the triangles it names are the flipped ones
    assert "around (" in str(err.value)


def _boundary_nodes(n):
    i, j = np.divmod(np.arange(n * n), n)
    return (i == 0) | (j == 0) | (i == n - 1) | (j == n - 1)


def _to_c_shape(pts, n):
    """The unit square's boundary carried onto a C (a square with a notch cut from its right side)."""
    out = pts.copy()
    right = np.isclose(pts[:, 0], n - 1)
    mid = right & (pts[:, 1] > (n - 1) * 0.25) & (pts[:, 1] < (n - 1) * 0.75)
    out[mid, 0] = (n - 1) * 0.35          # the middle of the right side pushed deep into the square
    return out


def test_untangle_finds_the_fold_free_map_that_relaxation_cannot():
    """Fixed boundary on a non-convex C, interior where the square had it: folded; a fold-free map exists."""
    n = 9
    pts, tri = _grid(n)
    fixed = _boundary_nodes(n)
    start = _to_c_shape(pts, n)
    assert flipped_triangles(start, tri).any()
    out, iterations = untangle(start, tri, fixed, reference=pts)
    assert iterations > 0 and not flipped_triangles(out, tri).any()
    np.testing.assert_array_equal(out[fixed], start[fixed])
    # the neighbour-averaging relaxation it replaced cannot: the notch's interior neighbours average outside it
    import importlib.util
    from pathlib import Path

    spec = importlib.util.spec_from_file_location("fff", Path(__file__).parents[2] / "tools" / "fold_free_fraction.py")
    fff = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(fff)
    with pytest.raises(FacevisError):
        fff.relax_before(start, tri, fixed)


def test_untangle_moves_only_the_nodes_near_the_fold():
    pts, tri = _grid(16)
    bad = pts.copy()
    bad[5 * 16 + 5] += [1.7, 1.4]                 # one interior node pushed across its neighbours
    fixed = _boundary_nodes(16)
    out, _ = untangle(bad, tri, fixed, reference=pts)
    assert not flipped_triangles(out, tri).any()
    moved = np.linalg.norm(out - bad, axis=1) > 0
    far = np.linalg.norm(pts - pts[5 * 16 + 5], axis=1) > 5.0     # beyond 2 edge rings of the flipped triangles
    assert moved.any() and not (moved & far).any()


def test_untangle_keeps_a_mesh_without_folds_exactly():
    pts, tri = _grid(5)
    out, iterations = untangle(pts * [2.0, 0.5], tri, _boundary_nodes(5))
    assert iterations == 0
    np.testing.assert_array_equal(out, pts * [2.0, 0.5])


def test_untangle_proves_a_fold_of_fixed_nodes_impossible():
    pts, tri = _grid(3)
    bad = pts.copy()
    bad[[6, 7]] = bad[[7, 6]]                      # two fixed nodes of a fixed triangle swapped: it flips
    fixed = np.ones(len(pts), bool)
    fixed[4] = False
    from facevis.fit.morph import FoldError

    with pytest.raises(FoldError) as err:
        untangle(bad, tri, fixed)
    assert err.value.proven and flipped_triangles(bad, tri)[err.value.triangles].all()


def test_consistent_marks_toward_real_proportions_always_fit(speaker_dir):
    """Random warps of the digital speaker's marks toward a real face's proportions (tools/fold_free_fraction.py):
    every order among the marks is kept, so every fit must come out without a flipped triangle."""
    import importlib.util
    from pathlib import Path

    spec = importlib.util.spec_from_file_location("fff", Path(__file__).parents[2] / "tools" / "fold_free_fraction.py")
    fff = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(fff)
    res = fff.measure(speaker_dir, n_warps=6, seed=5)
    assert res["after"]["scans"] == 1.0, res
    assert res["after"]["scans"] >= res["before"]["scans"]
