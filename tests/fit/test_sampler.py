"""The scan sampler: bilinear exactness, wrap in theta, void-aware weights and the void fill."""

from __future__ import annotations

import numpy as np
import pytest

from facevis import CylindricalScan, FacevisError
from facevis.fit.sampler import sample_scan


def _scan(radius, *, nlg=None, lgincr=None, texture=None):
    nlg = radius.shape[0] if nlg is None else nlg
    return CylindricalScan(radius=radius, lgincr=2 * np.pi / nlg if lgincr is None else lgincr, ltincr=0.8,
                           texture=texture, name="test")


def _linear(nlg=64, nlt=48, *, a=80.0, b=0.05, c=0.02):
    lg, lt = np.meshgrid(np.arange(nlg), np.arange(nlt), indexing="ij")
    return a + b * lg + c * lt


def test_bilinear_is_exact_for_a_field_linear_in_the_grid():
    r = _linear()
    scan = _scan(r, lgincr=0.01)
    rng = np.random.default_rng(0)
    lg = rng.uniform(0, 62.9, 300)
    lt = rng.uniform(0, 46.9, 300)
    s = sample_scan(scan, lg * scan.lgincr, (lt - 24) * scan.ltincr)
    np.testing.assert_allclose(s.radius, 80.0 + 0.05 * lg + 0.02 * lt, atol=1e-10)
    assert not s.in_void.any()
    np.testing.assert_allclose(s.tcoords[:, 0], lt / 47, atol=1e-12)
    np.testing.assert_allclose(s.tcoords[:, 1], lg / 63, atol=1e-12)
    # points are on the cylinder of the sampled radius (docs: conventions)
    np.testing.assert_allclose(np.hypot(s.points[:, 0], s.points[:, 2]), s.radius, atol=1e-10)


def test_wraps_in_theta_on_a_full_circle():
    nlg = 64
    r = np.full((nlg, 20), 90.0)
    r[0] = 100.0  # the seam column
    scan = _scan(r)
    theta = np.array([(nlg - 0.5) * scan.lgincr, 2 * np.pi + 0.25 * scan.lgincr])
    s = sample_scan(scan, theta, np.zeros(2))
    np.testing.assert_allclose(s.radius, [95.0, 97.5], atol=1e-10)


def test_void_neighbours_are_ignored():
    r = np.full((10, 10), 90.0)
    r[5, 5] = np.nan
    r[6, 5] = 120.0
    scan = _scan(r, lgincr=0.01)
    s = sample_scan(scan, [5.5 * 0.01], [(5.0 - 5) * 0.8])
    # neighbours (5,5) void, (6,5)=120 with weight 0.5; the rest of the weight is on the void one
    np.testing.assert_allclose(s.radius, [120.0])
    assert not s.in_void.any()


def test_a_point_in_a_void_is_filled_by_a_plane_and_reported():
    r = _linear(40, 40)
    r[15:25, 15:25] = np.nan
    scan = _scan(r, lgincr=0.01)
    lg, lt = 19.3, 20.6
    s = sample_scan(scan, [lg * 0.01], [(lt - 20) * 0.8])
    assert s.in_void.all()
    np.testing.assert_allclose(s.radius, [80.0 + 0.05 * lg + 0.02 * lt], atol=1e-8)  # a plane is exact
    assert 2.0 < s.void_distance[0] < 6.0  # mm to the nearest valid sample


def test_texture_is_sampled_with_the_same_weights():
    r = np.full((10, 10), 90.0)
    tex = np.zeros((10, 10, 3), np.uint8)
    tex[:, :, 0] = np.arange(10)[:, None] * 20
    scan = _scan(r, lgincr=0.01, texture=tex)
    s = sample_scan(scan, [4.5 * 0.01], [0.0])
    assert s.rgb[0, 0] == 90


def test_points_outside_the_grid_are_refused():
    scan = _scan(np.full((10, 10), 90.0), lgincr=0.01)
    with pytest.raises(FacevisError, match="outside the scan's heights"):
        sample_scan(scan, [0.02], [100.0])
    with pytest.raises(FacevisError, match="outside the scan's longitudes"):
        sample_scan(scan, [1.0], [0.0])


def test_sampler_never_modifies_the_scan():
    r = _linear(20, 20)
    r[5, 5] = np.nan
    before = r.copy()
    sample_scan(_scan(r, lgincr=0.01), [0.055], [0.4])
    np.testing.assert_array_equal(r, before)


@pytest.mark.parametrize("hole", [3, 40])
def test_void_fill_neighbours_are_the_nearest_over_the_whole_scan(hole):
    """The windowed search finds the same k nearest valid samples as a search over every valid sample.

    A small hole is served from the window around each point; a hole wider
    than the window makes the search fall back to the whole scan.
    """
    from scipy.spatial import cKDTree

    from facevis.fit.sampler import _WINDOW, ARC_RADIUS, _nearest_valid

    rng = np.random.default_rng(3)
    r = _linear(nlg=160, nlt=120) + rng.normal(0, 0.01, (160, 120))
    r[rng.random(r.shape) < 0.05] = np.nan                     # scattered voids
    r[60:60 + hole, 50:50 + hole] = np.nan                     # one hole
    scan = _scan(r, lgincr=0.004)
    valid = np.isfinite(r)
    lg = rng.uniform(60, 60 + hole - 1, 50)
    lt = rng.uniform(50, 50 + hole - 1, 50)
    q = np.column_stack([lg * scan.lgincr * ARC_RADIUS, (lt - 60) * scan.ltincr])
    k = 24
    dist, vi, vj, data = _nearest_valid(scan, valid, q, k)
    ai, aj = np.nonzero(valid)
    every = np.column_stack([scan.theta[ai] * ARC_RADIUS, scan.height[aj]])
    d_ref, _ = cKDTree(every).query(q, k=k)
    np.testing.assert_allclose(dist, d_ref, rtol=0, atol=1e-9)
    assert valid[vi, vj].all()
    np.testing.assert_allclose(np.linalg.norm(data - q[:, None, :], axis=2), dist, atol=1e-9)
    # the wide hole needs the whole scan: its nearest samples lie beyond the window
    reach = _WINDOW * min(scan.lgincr * ARC_RADIUS, scan.ltincr)
    assert (dist[:, -1] > reach).any() == (hole > 2 * _WINDOW)
