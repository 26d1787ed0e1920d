"""Weight solvers: known weights recovered, constraints, missing markers, ridge, smoothing, held-out error, I/O."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.optimize
import scipy.sparse
import scipy.sparse.linalg

from facevis import FileFormatError, InputError
from facevis.io.tables import read_weights_csv, weights_to_csv
from facevis.kinematics import weights as fw
from facevis.kinematics.weights import (
    WeightSolution,
    blend,
    condition_number,
    design_matrix,
    held_out_errors,
    held_out_summary,
    solve_weights,
)

N_SHAPES, N_MARKERS = 5, 12


def _basis(n_shapes=N_SHAPES, n_markers=N_MARKERS, seed=0):
    """A random, well-conditioned basis: a face-sized layout plus independent displacements per shape."""
    rng = np.random.default_rng(seed)
    layout = rng.uniform(-50, 50, size=(n_markers, 3))
    return layout + rng.normal(scale=20.0, size=(n_shapes, n_markers, 3))


def _markers(basis, weights):
    return np.einsum("fs,smc->fmc", weights, basis)


def _weights(kind, n_frames=40, n_shapes=N_SHAPES, seed=1):
    rng = np.random.default_rng(seed)
    if kind == "lstsq":
        return rng.normal(scale=0.8, size=(n_frames, n_shapes))
    if kind == "affine":
        w = rng.normal(scale=0.5, size=(n_frames, n_shapes))
        return w - w.mean(axis=1, keepdims=True) + 1.0 / n_shapes
    if kind == "bounded":  # inside (-0.5, 1.5)
        return rng.uniform(-0.4, 1.4, size=(n_frames, n_shapes))
    if kind == "nnls":
        return rng.uniform(0.05, 1.0, size=(n_frames, n_shapes))
    raise AssertionError(kind)


OPTIONS = {"lstsq": {}, "affine": {}, "bounded": {"bounds": (-0.5, 1.5)}, "nnls": {}}


def _frame_lstsq(basis, frame, *, ridge=0.0, reference=None):
    ok = ~np.isnan(frame).any(axis=1)
    A = basis[:, ok].transpose(1, 2, 0).reshape(-1, basis.shape[0])
    b = frame[ok].reshape(-1)
    if ridge:
        ref = np.zeros(basis.shape[0]) if reference is None else reference
        return np.linalg.solve(A.T @ A + ridge * np.eye(len(ref)), A.T @ b + ridge * ref)
    return np.linalg.lstsq(A, b, rcond=None)[0]


# ------------------------------------------------------------------------------------------
# Known weights, exactly
# ------------------------------------------------------------------------------------------

def test_design_matrix_puts_marker_coordinates_in_rows_and_shapes_in_columns():
    basis = _basis()
    A = design_matrix(basis)
    assert A.shape == (3 * N_MARKERS, N_SHAPES)
    assert A[3 * 4 + 2, 3] == basis[3, 4, 2]
    mask = np.zeros(N_MARKERS, dtype=bool)
    mask[[1, 7]] = True
    np.testing.assert_array_equal(design_matrix(basis, mask), A[[3, 4, 5, 21, 22, 23]])


@pytest.mark.parametrize("method", fw.METHODS)
def test_every_solver_recovers_known_weights_from_noise_free_markers(method):
    basis = _basis()
    truth = _weights(method)
    sol = solve_weights(basis, _markers(basis, truth), method=method, **OPTIONS[method])
    assert isinstance(sol, WeightSolution) and sol.method == method
    assert sol.solved.all()
    np.testing.assert_allclose(sol.weights, truth, rtol=0, atol=1e-9)
    assert sol.rms < 1e-9 and np.nanmax(sol.residual) < 1e-9


@pytest.mark.parametrize("method", fw.METHODS)
def test_a_frame_missing_three_markers_still_recovers_its_weights(method):
    basis = _basis()
    truth = _weights(method)
    measured = _markers(basis, truth)
    measured[3, [0, 4, 9]] = np.nan
    measured[7, 2, 1] = np.nan  # one coordinate missing: the whole marker is dropped
    measured[8:12, 5] = np.nan
    sol = solve_weights(basis, measured, method=method, **OPTIONS[method])
    assert sol.solved.all()
    np.testing.assert_allclose(sol.weights, truth, rtol=0, atol=1e-9)
    assert np.isnan(sol.residual[3, [0, 4, 9]]).all() and np.isnan(sol.residual[7, 2])
    assert np.isfinite(sol.residual[3, [1, 2, 3]]).all()


@pytest.mark.parametrize("method", ["lstsq", "affine"])
@pytest.mark.parametrize("order", [1, 2])
def test_smoothed_solve_recovers_weights_that_change_linearly_in_time(method, order):
    basis = _basis()
    t = np.linspace(0.0, 1.0, 50)[:, None]
    truth = _weights(method, n_frames=1) + t * (_weights(method, n_frames=1, seed=5) - _weights(method, n_frames=1))
    if order == 1:
        truth = np.repeat(truth[:1], 50, axis=0)  # first differences vanish only for constant weights
    measured = _markers(basis, truth)
    measured[10, [0, 3, 6]] = np.nan
    sol = solve_weights(basis, measured, method=method, smooth=1e4, smooth_order=order)
    assert sol.solved.all()
    np.testing.assert_allclose(sol.weights, truth, rtol=0, atol=1e-9)


def test_batched_lstsq_equals_a_per_frame_lstsq_on_noisy_data_with_many_gap_patterns():
    basis = _basis()
    rng = np.random.default_rng(3)
    measured = _markers(basis, _weights("lstsq", n_frames=200)) + rng.normal(scale=1.0, size=(200, N_MARKERS, 3))
    measured[rng.random((200, N_MARKERS)) < 0.15] = np.nan
    sol = solve_weights(basis, measured)
    expected = np.array([_frame_lstsq(basis, f) for f in measured])
    np.testing.assert_allclose(sol.weights, expected, rtol=0, atol=1e-9)
    pred = np.einsum("fs,smc->fmc", sol.weights, basis)
    np.testing.assert_allclose(sol.residual, np.linalg.norm(pred - measured, axis=2), rtol=1e-12, atol=1e-12)
    valid = ~np.isnan(sol.residual)
    assert sol.rms == pytest.approx(np.sqrt(np.mean(sol.residual[valid] ** 2)), rel=1e-12)
    np.testing.assert_allclose(sol.rms_per_frame, np.sqrt(np.nanmean(sol.residual ** 2, axis=1)), rtol=1e-12)
    np.testing.assert_allclose(sol.rms_per_marker, np.sqrt(np.nanmean(sol.residual ** 2, axis=0)), rtol=1e-12)


# ------------------------------------------------------------------------------------------
# Constraints on noisy data
# ------------------------------------------------------------------------------------------

def _noisy(kind="lstsq", n_frames=300, noise=3.0, seed=2):
    basis = _basis()
    rng = np.random.default_rng(seed)
    truth = _weights(kind, n_frames=n_frames, seed=seed)
    measured = _markers(basis, truth) + rng.normal(scale=noise, size=(n_frames, N_MARKERS, 3))
    measured[5, [1, 2, 3]] = np.nan
    measured[20:25, 7] = np.nan
    return basis, truth, measured


def test_affine_weights_sum_to_one_on_noisy_data():
    basis, _, measured = _noisy("affine")
    sol = solve_weights(basis, measured, method="affine")
    np.testing.assert_allclose(sol.weights.sum(axis=1), 1.0, rtol=0, atol=1e-12)
    # it is the equality-constrained least-squares solution: the KKT system of one frame
    f = 5
    ok = ~np.isnan(measured[f]).any(axis=1)
    A = basis[:, ok].transpose(1, 2, 0).reshape(-1, N_SHAPES)
    kkt = np.block([[2 * A.T @ A, np.ones((N_SHAPES, 1))], [np.ones((1, N_SHAPES)), np.zeros((1, 1))]])
    k = np.linalg.solve(kkt, np.concatenate([2 * A.T @ measured[f, ok].reshape(-1), [1.0]]))[:N_SHAPES]
    np.testing.assert_allclose(sol.weights[f], k, rtol=0, atol=1e-9)


@pytest.mark.parametrize(("method", "bounds"), [("bounded", (-0.1, 0.6)), ("bounded", ([0, -1, 0, 0.2, 0], 0.5)),
                                                ("nnls", None)])
def test_bounded_weights_hold_their_bounds_and_match_lsq_linear_per_frame(method, bounds):
    basis, _, measured = _noisy("lstsq", n_frames=250, noise=5.0)
    sol = solve_weights(basis, measured, method=method, bounds=bounds)
    lo, hi = (0.0, np.inf) if bounds is None else bounds
    lo, hi = np.broadcast_to(lo, (N_SHAPES,)), np.broadcast_to(hi, (N_SHAPES,))
    assert (sol.weights >= lo).all() and (sol.weights <= hi).all()
    active = (sol.weights == lo) | (sol.weights == hi)
    assert active.any(axis=1).mean() > 0.5  # the bounds matter
    for f, frame in enumerate(measured):
        ok = ~np.isnan(frame).any(axis=1)
        A = basis[:, ok].transpose(1, 2, 0).reshape(-1, N_SHAPES)
        ref = scipy.optimize.lsq_linear(A, frame[ok].reshape(-1), bounds=(lo, hi), method="bvls", tol=1e-14).x
        np.testing.assert_allclose(sol.weights[f], ref, rtol=0, atol=1e-6)
        if f < 40:  # and the default (trf) lsq_linear, to its own tolerance
            trf = scipy.optimize.lsq_linear(A, frame[ok].reshape(-1), bounds=(lo, hi), tol=1e-12).x
            np.testing.assert_allclose(sol.weights[f], trf, rtol=0, atol=1e-6)


def test_bounded_solver_fallback_gives_the_same_weights(monkeypatch, caplog):
    basis, _, measured = _noisy("lstsq", n_frames=60, noise=5.0)
    fast = solve_weights(basis, measured, method="bounded", bounds=(-0.1, 0.6))
    monkeypatch.setattr(fw, "_BOX_MAX_ITER_PER_SHAPE", 0)  # no batched iteration: every open frame falls back
    with caplog.at_level("WARNING", logger="facevis.kinematics.weights"):
        slow = solve_weights(basis, measured, method="bounded", bounds=(-0.1, 0.6))
    assert "solving them one by one" in caplog.text
    np.testing.assert_allclose(slow.weights, fast.weights, rtol=0, atol=1e-9)


def test_wide_bounds_give_the_unconstrained_solution():
    basis, _, measured = _noisy()
    free = solve_weights(basis, measured)
    wide = solve_weights(basis, measured, method="bounded", bounds=(-np.inf, np.inf))
    np.testing.assert_allclose(wide.weights, free.weights, rtol=0, atol=1e-10)


# ------------------------------------------------------------------------------------------
# Frames that cannot be solved
# ------------------------------------------------------------------------------------------

@pytest.mark.parametrize("method", fw.METHODS)
def test_frames_with_every_marker_missing_are_flagged_with_nan_weights(method):
    basis = _basis()
    measured = _markers(basis, _weights(method))
    measured[[4, 30]] = np.nan
    sol = solve_weights(basis, measured, method=method, **OPTIONS[method])
    assert not sol.solved[[4, 30]].any() and sol.solved.sum() == 38
    assert np.isnan(sol.weights[[4, 30]]).all() and np.isfinite(sol.weights[sol.solved]).all()
    assert np.isnan(sol.residual[[4, 30]]).all() and np.isnan(sol.rms_per_frame[[4, 30]]).all()
    assert np.isfinite(sol.rms) and np.isfinite(sol.rms_per_marker).all()
    with pytest.raises(InputError, match=r"2 of 40 frames cannot be solved \(first: frame 4, no marker\)") as exc:
        solve_weights(basis, measured, method=method, on_missing="raise", **OPTIONS[method])
    assert "\n" not in str(exc.value)


def test_too_few_markers_or_a_degenerate_frame_is_unsolved_unless_a_ridge_determines_it():
    basis = _basis()
    measured = _markers(basis, _weights("lstsq", n_frames=6))
    measured[2, 1:] = np.nan  # one marker: 3 equations for 5 shapes
    sol = solve_weights(basis, measured)
    assert sol.solved.tolist() == [True, True, False, True, True, True]
    with pytest.raises(InputError, match="frame 2, 1 of 12 markers"):
        solve_weights(basis, measured, on_missing="raise")
    ridged = solve_weights(basis, measured, ridge=1e-3)
    assert ridged.solved.all()
    np.testing.assert_allclose(ridged.weights[2], _frame_lstsq(basis, measured[2], ridge=1e-3), rtol=1e-9)
    # two identical shapes: no frame determines their split
    twin = np.concatenate([basis, basis[:1]])
    assert not solve_weights(twin, _markers(twin, _weights("lstsq", n_frames=6, n_shapes=6))).solved.any()


def test_smoothing_bridges_frames_without_markers_but_reports_them_unsolved():
    basis = _basis()
    t = np.linspace(0, 1, 60)[:, None]
    truth = 0.2 + t * np.linspace(-1, 1, N_SHAPES)
    measured = _markers(basis, truth)
    measured[20:26] = np.nan
    measured[40, 2:] = np.nan  # two markers: too few alone, determined through its neighbours
    sol = solve_weights(basis, measured, smooth=10.0, smooth_order=2)
    assert not sol.solved[20:26].any() and np.isnan(sol.weights[20:26]).all()
    assert sol.solved[40]
    keep = sol.solved
    np.testing.assert_allclose(sol.weights[keep], truth[keep], rtol=0, atol=1e-9)


def test_a_singular_smoothed_system_is_refused():
    basis = _basis()
    measured = _markers(basis, _weights("lstsq", n_frames=3))
    measured[:, 1:] = np.nan  # one marker per frame, three frames, second differences
    with pytest.raises(InputError, match="smoothed system over all frames is singular.*add ridge > 0"):
        solve_weights(basis, measured, smooth=1.0)
    assert solve_weights(basis, measured, smooth=1.0, ridge=1e-2).solved.all()


# ------------------------------------------------------------------------------------------
# Ridge and smoothing
# ------------------------------------------------------------------------------------------

def test_ridge_shrinks_toward_the_reference():
    basis, _, measured = _noisy()
    neutral = np.eye(N_SHAPES)[0]
    free = solve_weights(basis, measured).weights
    dist = [np.linalg.norm(free - neutral, axis=1).mean()]
    for ridge in (1e2, 1e4, 1e6, 1e9):
        sol = solve_weights(basis, measured, ridge=ridge, reference=neutral)
        dist.append(np.linalg.norm(sol.weights - neutral, axis=1).mean())
        assert sol.settings["ridge"] == ridge and sol.settings["reference"] == neutral.tolist()
    assert all(a > b for a, b in zip(dist, dist[1:]))
    assert dist[-1] < 1e-3
    sol = solve_weights(basis, measured, ridge=1e4, reference=neutral)
    for f in (0, 5, 21):
        np.testing.assert_allclose(sol.weights[f], _frame_lstsq(basis, measured[f], ridge=1e4, reference=neutral),
                                   rtol=0, atol=1e-9)
    # with no reference the pull is toward zero
    assert np.abs(solve_weights(basis, measured, ridge=1e9).weights).max() < 1e-3


def test_ridge_with_affine_and_bounds_keeps_the_constraints():
    basis, _, measured = _noisy()
    neutral = np.eye(N_SHAPES)[0]
    aff = solve_weights(basis, measured, method="affine", ridge=1e9, reference=neutral)
    np.testing.assert_allclose(aff.weights.sum(axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(aff.weights, np.broadcast_to(neutral, aff.weights.shape), atol=1e-3)
    bnd = solve_weights(basis, measured, method="nnls", ridge=1e3, reference=neutral)
    assert (bnd.weights >= 0).all()
    f = 0
    ok = ~np.isnan(measured[f]).any(axis=1)
    A = np.vstack([basis[:, ok].transpose(1, 2, 0).reshape(-1, N_SHAPES), np.sqrt(1e3) * np.eye(N_SHAPES)])
    b = np.concatenate([measured[f, ok].reshape(-1), np.sqrt(1e3) * neutral])
    ref = scipy.optimize.lsq_linear(A, b, bounds=(0, np.inf), method="bvls", tol=1e-14).x
    np.testing.assert_allclose(bnd.weights[f], ref, atol=1e-6)


def _jitter(weights):
    return np.sqrt(np.mean(np.diff(weights, n=2, axis=0) ** 2))


@pytest.mark.parametrize("method", ["lstsq", "affine"])
def test_smoothing_reduces_jitter_on_noisy_input(method):
    basis = _basis()
    rng = np.random.default_rng(7)
    t = np.arange(600) / 60.0
    truth = np.stack([0.3 + 0.3 * np.sin(2 * np.pi * (0.5 + 0.2 * j) * t + j) for j in range(N_SHAPES)], axis=1)
    if method == "affine":
        truth += (1 - truth.sum(axis=1, keepdims=True)) / N_SHAPES
    measured = _markers(basis, truth) + rng.normal(scale=1.0, size=(len(t), N_MARKERS, 3))
    raw = solve_weights(basis, measured, method=method)
    # second differences of the weights fall by more than 3x while the marker RMS grows by under 5 %,
    # and the weights come closer to the truth
    for order, smooth in ((2, 0.1), (1, 300.0)):
        sol = solve_weights(basis, measured, method=method, smooth=smooth, smooth_order=order, rate_hz=60.0)
        assert _jitter(sol.weights) < _jitter(raw.weights) / 3
        assert sol.rms < 1.05 * raw.rms
        assert np.abs(sol.weights - truth).mean() < 0.8 * np.abs(raw.weights - truth).mean()


def test_rate_hz_scales_the_smoothing_weight_like_a_time_integral():
    basis, _, measured = _noisy(n_frames=80)
    for order in (1, 2):
        a = solve_weights(basis, measured, smooth=0.5, smooth_order=order, rate_hz=60.0)
        b = solve_weights(basis, measured, smooth=0.5 * 60.0 ** (2 * order - 1), smooth_order=order)
        np.testing.assert_allclose(a.weights, b.weights, rtol=0, atol=1e-10)
        assert a.settings["rate_hz"] == 60.0 and a.settings["smooth_order"] == order


@pytest.mark.parametrize("method", ["lstsq", "affine"])
@pytest.mark.parametrize("order", [1, 2])
def test_smoothed_solve_equals_the_explicit_sparse_system(method, order):
    basis, _, measured = _noisy(n_frames=30)
    measured[12] = np.nan
    measured[13, 3:] = np.nan
    ridge, smooth, ref = 2.0, 50.0, np.eye(N_SHAPES)[1]
    sol = solve_weights(basis, measured, method=method, ridge=ridge, smooth=smooth, smooth_order=order, reference=ref)
    n_frames, n = len(measured), N_SHAPES
    blocks, rhs = [], []
    for frame in measured:
        ok = ~np.isnan(frame).any(axis=1)
        A = basis[:, ok].transpose(1, 2, 0).reshape(-1, n)
        blocks.append(A.T @ A + ridge * np.eye(n))
        rhs.append(A.T @ frame[ok].reshape(-1) + ridge * ref)
    D = scipy.sparse.diags([1.0, -1.0] if order == 1 else [1.0, -2.0, 1.0], list(range(order + 1)),
                           shape=(n_frames - order, n_frames))
    H = scipy.sparse.block_diag(blocks) + smooth * scipy.sparse.kron(D.T @ D, scipy.sparse.eye(n))
    b = np.concatenate(rhs)
    if method == "affine":  # the equality rows: each frame's weights sum to 1 (KKT system)
        C = scipy.sparse.kron(scipy.sparse.eye(n_frames), np.ones((1, n)))
        H = scipy.sparse.bmat([[H, C.T], [C, None]])
        b = np.concatenate([b, np.ones(n_frames)])
    x = scipy.sparse.linalg.spsolve(H.tocsc(), b)[:n_frames * n].reshape(n_frames, n)
    x[12] = np.nan
    np.testing.assert_allclose(sol.weights, x, rtol=0, atol=1e-9)


# ------------------------------------------------------------------------------------------
# Diagnostics
# ------------------------------------------------------------------------------------------

def test_condition_number_of_a_basis_with_two_identical_shapes_is_huge():
    basis = _basis()
    assert condition_number(basis) < 50
    twin = np.concatenate([basis, basis[2:3]])
    assert condition_number(twin) > 1e12
    mask = np.zeros(N_MARKERS, dtype=bool)
    mask[0] = True  # 3 rows for 5 shapes
    assert condition_number(basis, mask) == np.inf
    A = design_matrix(basis)
    s = np.linalg.svd(A, compute_uv=False)
    assert condition_number(basis) == pytest.approx(s[0] / s[-1], rel=1e-12)


@pytest.mark.parametrize(("method", "extra"), [("lstsq", {}), ("affine", {"ridge": 5.0}),
                                               ("nnls", {}), ("lstsq", {"smooth": 20.0, "smooth_order": 1})])
def test_held_out_error_equals_a_manual_re_solve_without_each_marker(method, extra):
    basis, _, measured = _noisy(n_frames=25)
    measured[3, 0] = np.nan
    errors = held_out_errors(basis, measured, method=method, **extra)
    assert errors.shape == (25, N_MARKERS)
    for i in range(N_MARKERS):
        keep = np.arange(N_MARKERS) != i
        k = solve_weights(basis[:, keep], measured[:, keep], method=method, **extra).weights
        manual = np.linalg.norm(k @ basis[:, i] - measured[:, i], axis=1)
        np.testing.assert_allclose(errors[:, i], manual, rtol=1e-9, atol=1e-9)
    np.testing.assert_array_equal(np.isnan(errors), np.isnan(measured[:, :, 0]))  # NaN exactly where missing


def test_held_out_error_is_zero_on_noise_free_markers_and_summarized():
    basis = _basis()
    errors = held_out_errors(basis, _markers(basis, _weights("lstsq")))
    assert np.nanmax(errors) < 1e-8
    summary = held_out_summary([[3.0, np.nan], [4.0, 1.0]])
    assert summary["rms"] == pytest.approx(np.sqrt(26 / 3))
    assert summary["rms_per_marker"] == pytest.approx([np.sqrt(12.5), 1.0])
    assert summary["n"] == 3 and summary["n_per_marker"] == [2, 1] and summary["max"] == 4.0
    empty = held_out_summary(np.full((2, 2), np.nan))
    assert np.isnan(empty["rms"]) and empty["n"] == 0


# ------------------------------------------------------------------------------------------
# Inputs, outputs
# ------------------------------------------------------------------------------------------

def test_inputs_are_never_modified_and_results_are_read_only():
    basis, _, measured = _noisy()
    b0, m0 = basis.copy(), measured.copy()
    for method in fw.METHODS:
        sol = solve_weights(basis, measured, method=method, **OPTIONS[method])
    held_out_errors(basis, measured)
    solve_weights(basis, measured, smooth=1.0, ridge=1.0)
    np.testing.assert_array_equal(basis, b0)
    np.testing.assert_array_equal(measured, m0)
    with pytest.raises(ValueError):
        sol.weights[0, 0] = 1.0


@pytest.mark.parametrize(("kwargs", "message"), [
    ({"basis": np.zeros((0, N_MARKERS, 3))}, "basis holds no shape"),
    ({"basis": np.zeros((N_SHAPES, N_MARKERS, 2))}, r"basis has shape \(5, 12, 2\), expected"),
    ({"measured": np.zeros((4, N_MARKERS - 1, 3))}, "measured has 11 markers but the basis has 12"),
    ({"measured": np.zeros((4, N_MARKERS * 3))}, "measured has shape"),
    ({"measured": np.zeros((0, N_MARKERS, 3))}, "measured holds zero frames"),
    ({"measured": np.full((2, N_MARKERS, 3), np.inf)}, "infinite coordinates"),
    ({"method": "ls"}, "method 'ls' is not one of lstsq, affine, bounded, nnls"),
    ({"method": "bounded"}, "method 'bounded' needs bounds"),
    ({"method": "bounded", "bounds": (1.0, 0.0)}, "bounds of shape 0 are lo=1, hi=0; expected lo < hi"),
    ({"method": "bounded", "bounds": (0.0, [1.0, 1.0])}, "bounds must be"),
    ({"method": "bounded", "bounds": (np.nan, 1.0)}, "bounds hold NaN"),
    ({"method": "bounded", "bounds": 3.0}, "bounds must be"),
    ({"method": "lstsq", "bounds": (0, 1)}, "bounds are not used by method 'lstsq'"),
    ({"method": "nnls", "bounds": (0, 1)}, "method 'nnls' fixes them"),
    ({"method": "nnls", "smooth": 1.0}, "smoothing .* not with the bounds of 'nnls'"),
    ({"ridge": -1.0}, "ridge must be finite and >= 0"),
    ({"smooth": np.nan}, "smooth must be finite"),
    ({"smooth": 1.0, "smooth_order": 3}, "smooth_order must be 1"),
    ({"smooth": 1.0, "rate_hz": 0.0}, "rate_hz must be > 0"),
    ({"reference": [1.0, 0.0]}, "reference must be 5 finite weights"),
    ({"on_missing": "skip"}, "on_missing must be 'nan' or 'raise'"),
])
def test_bad_input_gets_one_clear_line(kwargs, message):
    args = {"basis": _basis(), "measured": _markers(_basis(), _weights("lstsq", n_frames=4))}
    basis, measured = kwargs.pop("basis", args["basis"]), kwargs.pop("measured", args["measured"])
    with pytest.raises(InputError, match=message) as exc:
        solve_weights(basis, measured, **kwargs)
    assert "\n" not in str(exc.value) and str(exc.value).startswith("solve_weights: ")
    with pytest.raises(InputError, match=message):
        held_out_errors(basis, measured, **{k: v for k, v in kwargs.items() if k != "on_missing"}) \
            if "on_missing" not in kwargs else solve_weights(basis, measured, **kwargs)


def test_nan_in_the_basis_is_refused():
    basis = _basis()
    basis[1, 2, 0] = np.nan
    with pytest.raises(InputError, match="basis holds NaN"):
        solve_weights(basis, np.zeros((3, N_MARKERS, 3)))
    with pytest.raises(InputError, match="markers_mask must be 12 booleans"):
        condition_number(_basis(), [0, 1])


def test_blend_reproduces_each_basis_shape_from_its_one_hot_weight():
    basis = _basis()
    out = blend(basis, np.eye(N_SHAPES))
    np.testing.assert_array_equal(out, basis)
    mix = blend(basis, [0.5, 0.5, 0, 0, 0])
    np.testing.assert_allclose(mix, (basis[0] + basis[1]) / 2, rtol=1e-15)
    assert np.isnan(blend(basis, np.full((2, N_SHAPES), np.nan))).all()
    with pytest.raises(InputError, match="weights have shape"):
        blend(basis, np.ones((2, 3)))


def test_weights_csv_round_trip_with_unsolved_frames(tmp_path):
    names = ("neutral", "a", "i", "u", "e")
    times = np.arange(5) / 60.0
    weights = np.random.default_rng(0).normal(size=(5, 5))
    weights[2] = np.nan
    path = weights_to_csv(tmp_path / "solve" / "weights.csv", times, weights, names)
    text = path.read_text()
    assert text.splitlines()[0] == "time_s,neutral,a,i,u,e"
    assert text.splitlines()[3] == "0.0333333333,,,,,"
    t, w, n = read_weights_csv(path)
    assert n == names
    np.testing.assert_allclose(t, times, rtol=5e-9)  # %.9g
    np.testing.assert_allclose(w, weights, rtol=1e-8, atol=0, equal_nan=True)
    assert sorted(p.name for p in path.parent.iterdir()) == ["weights.csv"]


@pytest.mark.parametrize(("names", "message"), [(("a", "b"), "2 shape names for 3"), (("a", "a", "b"), "unique"),
                                                (("a", "b,c", "d"), "without commas")])
def test_weights_csv_refuses_bad_names_and_leaves_nothing(tmp_path, names, message):
    with pytest.raises(InputError, match=message):
        weights_to_csv(tmp_path / "w.csv", [0.0], [[1.0, 0.0, 0.0]], names)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize(("text", "message"), [("", "the file is empty"), ("t,a\n0,1\n", "not a weights CSV"),
                                               ("time_s,a,b\n0,1\n", "line 2 has 2 fields"),
                                               ("time_s,a\n0,x\n", "line 2: a field is not a number"),
                                               ("time_s,a\n,1\n", "line 2: time_s is missing")])
def test_read_weights_csv_refuses_damaged_files(tmp_path, text, message):
    path = tmp_path / "w.csv"
    path.write_text(text)
    with pytest.raises(FileFormatError, match=message):
        read_weights_csv(path)
    with pytest.raises(FileFormatError, match="cannot read"):
        read_weights_csv(tmp_path / "missing.csv")
