"""Rigid transforms: Kabsch (single and batched), application, robust fits."""

from __future__ import annotations

import time

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from facevis.errors import InputError
from facevis.kinematics.rigid import (
    apply_rigid,
    invert_rigid,
    kabsch,
    kabsch_batch,
    rigid_residuals,
    robust_rigid,
    rotation_angle,
)


def _random_transform(rng, scale=100.0):
    return Rotation.random(random_state=rng).as_matrix(), rng.normal(size=3) * scale


def _readonly(a):
    a = np.array(a, dtype=float)
    a.setflags(write=False)
    return a


# ---------------------------------------------------------------------------------------------
# kabsch


@pytest.mark.parametrize("seed", range(20))
def test_kabsch_recovers_random_transforms_exactly(seed):
    rng = np.random.default_rng(seed)
    src = rng.normal(size=(int(rng.integers(3, 30)), 3)) * 50
    R0, t0 = _random_transform(rng, scale=1500.0)            # lab distances, as for markers
    R, t = kabsch(src, apply_rigid(R0, t0, src))
    assert np.abs(R - R0).max() < 1e-9
    assert np.abs(t - t0).max() < 1e-9
    assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-12)


def test_kabsch_returns_a_proper_rotation_for_mirrored_points():
    rng = np.random.default_rng(3)
    src = rng.normal(size=(10, 3))
    R, _ = kabsch(src, src * [-1.0, 1.0, 1.0])               # a reflection is not a rotation
    assert np.allclose(R @ R.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)


def test_kabsch_ignores_nan_rows():
    rng = np.random.default_rng(4)
    src = rng.normal(size=(8, 3)) * 40
    R0, t0 = _random_transform(rng)
    dst = apply_rigid(R0, t0, src)
    dst[2] = [1e3, 1e3, 1e3]                                  # garbage, but NaN in src: not used
    src_nan = src.copy()
    src_nan[2] = np.nan
    dst[5] = np.nan
    R, t = kabsch(src_nan, dst)
    assert np.abs(R - R0).max() < 1e-9 and np.abs(t - t0).max() < 1e-9


def test_kabsch_weights_equal_repeated_points_and_zero_drops():
    rng = np.random.default_rng(5)
    src = rng.normal(size=(6, 3)) * 30
    dst = src @ Rotation.from_rotvec([0.1, 0.2, 0.3]).as_matrix().T + rng.normal(size=(6, 3))
    Rw, tw = kabsch(src, dst, weights=[2, 1, 1, 1, 1, 0])
    Rr, tr = kabsch(np.vstack([src[:5], src[:1]]), np.vstack([dst[:5], dst[:1]]))
    assert np.allclose(Rw, Rr, atol=1e-12) and np.allclose(tw, tr, atol=1e-10)


def test_kabsch_never_modifies_its_inputs():
    rng = np.random.default_rng(6)
    src = _readonly(rng.normal(size=(5, 3)))
    dst = _readonly(src + 1.0)
    before = src.copy(), dst.copy()
    kabsch(src, dst)
    robust_rigid(src, dst, method="irls")
    robust_rigid(src, dst, method="trimmed")
    kabsch_batch(src, np.stack([dst, dst]))
    assert np.array_equal(src, before[0]) and np.array_equal(dst, before[1])


def test_kabsch_refuses_fewer_than_three_points():
    src = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [np.nan, 0, 0]])
    dst = src.copy()
    dst[1] = np.nan
    with pytest.raises(InputError, match="2 usable point"):
        kabsch(src, dst)


def test_kabsch_refuses_collinear_points():
    src = np.outer(np.arange(5.0), [1.0, 2.0, 3.0])
    with pytest.raises(InputError, match="collinear"):
        kabsch(src, src + 1.0)


@pytest.mark.parametrize("src,dst,match", [
    (np.zeros((4, 3)), np.zeros((5, 3)), "same shape"),
    (np.zeros((4, 2)), np.zeros((4, 2)), "shape"),
    (np.full((4, 3), np.inf), np.zeros((4, 3)), "infinite"),
])
def test_kabsch_bad_shapes_are_input_errors(src, dst, match):
    with pytest.raises(InputError, match=match):
        kabsch(src, dst)


def test_kabsch_negative_weights_are_refused():
    with pytest.raises(InputError, match="non-negative"):
        kabsch(np.eye(3), np.eye(3), weights=[1, -1, 1])


# ---------------------------------------------------------------------------------------------
# batch


def test_kabsch_batch_equals_per_frame_kabsch_with_nan_masks():
    rng = np.random.default_rng(7)
    n, k = 200, 6
    src = rng.normal(size=(n, k, 3)) * 50
    R0 = Rotation.random(n, random_state=8).as_matrix()
    t0 = rng.normal(size=(n, 3)) * 200
    dst = apply_rigid(R0, t0, src) + rng.normal(size=(n, k, 3)) * 0.1
    drop = rng.random((n, k)) < 0.2
    dst[drop] = np.nan
    R, t, ok = kabsch_batch(src, dst)
    for f in range(n):
        if (~drop[f]).sum() >= 3:
            assert ok[f]
            Rf, tf = kabsch(src[f], dst[f])
            assert np.abs(R[f] - Rf).max() < 1e-10 and np.abs(t[f] - tf).max() < 1e-9
        else:
            assert not ok[f]


def test_kabsch_batch_flags_frames_with_fewer_than_three_points():
    ref = np.array([[0.0, 0, 0], [80, 0, 0], [0, 60, 0], [0, 0, 50]])
    frames = np.stack([ref, ref + 5.0, ref])
    frames[1, :2] = np.nan                    # 2 left
    frames[2, 1:3] = np.nan                   # 2 left
    R, t, ok = kabsch_batch(ref, frames)
    assert ok.tolist() == [True, False, False]
    assert np.isnan(R[1:]).all() and np.isnan(t[1:]).all()
    assert np.allclose(R[0], np.eye(3)) and np.allclose(t[0], 0.0, atol=1e-12)


def test_kabsch_batch_flags_collinear_frames():
    ref = np.array([[0.0, 0, 0], [80, 0, 0], [40, 0, 0], [0, 60, 0]])   # the first three on a line
    frames = np.stack([ref, ref, ref + 1.0])
    frames[1, 3] = np.nan                     # only the collinear three left
    frames[2, 3] = [20.0, 1.0, 1.0]           # the fourth measured on the line too: dst collinear
    _, _, ok = kabsch_batch(ref, frames)
    assert ok.tolist() == [True, False, False]


def test_kabsch_batch_is_fast():
    rng = np.random.default_rng(9)
    n = 100_000
    ref = rng.normal(size=(5, 3)) * 50
    R0 = Rotation.random(n, random_state=10).as_matrix()
    t0 = rng.normal(size=(n, 3)) * 100
    dst = apply_rigid(R0, t0, ref)
    best = np.inf
    for _ in range(2):
        start = time.perf_counter()
        R, t, ok = kabsch_batch(ref, dst)
        best = min(best, time.perf_counter() - start)
    assert ok.all() and np.abs(R - R0).max() < 1e-9 and np.abs(t - t0).max() < 1e-9
    assert best < 1.0, f"kabsch_batch took {best:.2f} s for 1e5 frames"


def test_kabsch_batch_refuses_mismatched_shapes():
    with pytest.raises(InputError, match="does not match"):
        kabsch_batch(np.zeros((4, 3)), np.zeros((2, 5, 3)))
    with pytest.raises(InputError, match="same shape"):
        kabsch_batch(np.zeros((3, 4, 3)), np.zeros((2, 4, 3)))


# ---------------------------------------------------------------------------------------------
# applying, inverting, residuals, angles


def test_apply_rigid_broadcasts_over_frames():
    rng = np.random.default_rng(11)
    R = Rotation.random(4, random_state=12).as_matrix()
    t = rng.normal(size=(4, 3))
    pts = rng.normal(size=(7, 3))
    out = apply_rigid(R, t, pts)
    assert out.shape == (4, 7, 3)
    assert np.allclose(out[2], pts @ R[2].T + t[2])
    per_frame = apply_rigid(R, t, np.stack([pts] * 4))
    assert np.allclose(out, per_frame)
    assert apply_rigid(R[0], t[0], pts[0]).shape == (3,)
    Ri, ti = invert_rigid(R, t)
    assert np.allclose(apply_rigid(Ri, ti, out), pts[None])


def test_apply_rigid_keeps_nan_points():
    pts = np.array([[1.0, 2, 3], [np.nan] * 3])
    out = apply_rigid(np.eye(3), np.zeros(3), pts)
    assert np.isnan(out[1]).all() and np.allclose(out[0], pts[0])


def test_rigid_residuals_and_rotation_angle():
    R = Rotation.from_rotvec([0.0, 0.0, 0.3]).as_matrix()
    src = np.eye(3)
    dst = apply_rigid(R, [1.0, 0, 0], src)
    dst[0] += [0, 0, 2.0]
    r = rigid_residuals(R, [1.0, 0, 0], src, dst)
    assert np.allclose(r, [2.0, 0, 0])
    assert rotation_angle(R) == pytest.approx(0.3, abs=1e-14)
    angles = rotation_angle(Rotation.from_rotvec([[0, 0, 1e-9], [0, np.pi, 0]]).as_matrix())
    assert np.allclose(angles, [1e-9, np.pi], rtol=1e-6)


# ---------------------------------------------------------------------------------------------
# robust


def _corrupted(seed=13, m=18):
    rng = np.random.default_rng(seed)
    src = rng.normal(size=(m, 3)) * 30
    R0, t0 = _random_transform(rng)
    dst = apply_rigid(R0, t0, src)
    dst[3] += [12.0, -4.0, 6.0]
    dst[11] += [-5.0, 9.0, -8.0]
    return src, dst, R0, t0


@pytest.mark.parametrize("method", ["irls", "trimmed"])
def test_robust_fits_ignore_two_corrupted_markers(method):
    src, dst, R0, t0 = _corrupted()
    fit = robust_rigid(src, dst, method=method)
    assert fit.converged
    assert np.abs(fit.R - R0).max() < 1e-6 and np.abs(fit.t - t0).max() < 1e-6
    assert np.flatnonzero(~fit.inliers).tolist() == [3, 11]
    assert fit.residuals[3] == pytest.approx(np.linalg.norm([12.0, -4.0, 6.0]), abs=1e-5)
    lsq = robust_rigid(src, dst, method="lstsq")
    assert np.abs(lsq.t - t0).max() > 1e3 * np.abs(fit.t - t0).max() + 0.05
    assert lsq.iterations == 1


def test_trimmed_by_fraction_drops_the_worst_points():
    src, dst, R0, t0 = _corrupted()
    fit = robust_rigid(src, dst, method="trimmed", trim=0.2)      # drops 3 of 18
    assert (~fit.inliers).sum() == 3 and not fit.inliers[3] and not fit.inliers[11]
    assert np.abs(fit.t - t0).max() < 1e-6


def test_robust_irls_minimizes_the_sum_of_distances():
    rng = np.random.default_rng(14)
    src = rng.normal(size=(10, 3)) * 20
    dst = src + rng.normal(size=(10, 3)) * 2.0
    fit = robust_rigid(src, dst, method="irls", eps=1e-9, tol=1e-12, max_iter=500)
    cost = np.sum(fit.residuals)
    for _ in range(50):                      # any small perturbation costs more
        dR = Rotation.from_rotvec(rng.normal(size=3) * 1e-4).as_matrix()
        dt = rng.normal(size=3) * 1e-3
        assert np.sum(rigid_residuals(dR @ fit.R, dR @ fit.t + dt, src, dst)) >= cost - 1e-9


def test_robust_weights_respected_and_missing_points_ignored():
    src, dst, R0, t0 = _corrupted()
    dst[5] = np.nan
    w = np.ones(len(src))
    w[[3, 11]] = 0.0
    fit = robust_rigid(src, dst, method="lstsq", weights=w)
    assert np.abs(fit.t - t0).max() < 1e-9
    assert np.isnan(fit.residuals[5]) and fit.weights[3] == 0 and not fit.inliers[5]


@pytest.mark.parametrize("kwargs,match", [
    ({"method": "l1"}, "unknown method"),
    ({"method": "trimmed", "trim": 1.0}, "trim"),
    ({"method": "trimmed", "trim": 0.9}, "leaves"),
    ({"eps": 0.0}, "eps"),
    ({"max_iter": 0}, "max_iter"),
])
def test_robust_bad_options_are_input_errors(kwargs, match):
    src, dst, _, _ = _corrupted()
    with pytest.raises(InputError, match=match):
        robust_rigid(src, dst, **kwargs)


def test_robust_refuses_too_few_points():
    src = np.array([[0.0, 0, 0], [1, 0, 0], [np.nan, 0, 0]])
    with pytest.raises(InputError, match="2 usable"):
        robust_rigid(src, src, method="irls")
