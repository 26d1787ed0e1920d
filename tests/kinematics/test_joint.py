"""The joint solve (facevis.kinematics.joint): scan alignment, registration with the weights, offsets, flags."""

from __future__ import annotations

import numpy as np
import pytest

from facevis import InputError
from facevis.kinematics.joint import (
    _alternate,
    _by_moments,
    _Weights,
    align_scans,
    basis_conditioning,
    joint_held_out,
    marker_flags,
    solve_joint,
)
from facevis.kinematics.rigid import apply_rigid, rotation_angle


def _rotation(rng, max_angle):
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    a = rng.uniform(-max_angle, max_angle)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(a) * K + (1 - np.cos(a)) * K @ K


def _face(rng, m=18, S=6):
    """A basis of S shapes of m markers on a 90 mm cylinder: neutral plus smooth, distinct deformations (mm)."""
    theta = rng.uniform(-0.9, 0.9, m)
    h = rng.uniform(-60, 20, m)
    neutral = np.stack([90 * np.sin(theta), h, 90 * np.cos(theta)], axis=1)
    basis = [neutral]
    for _ in range(S - 1):
        field = rng.normal(size=(3, 3)) * 0.08
        basis.append(neutral + (neutral - neutral.mean(0)) @ field.T * (h[:, None] < 0) + rng.normal(size=(m, 3)))
    return np.stack(basis)


def _weights(rng, F, S):
    t = np.linspace(0, 4 * np.pi, F)
    K = np.zeros((F, S))
    for j in range(1, S):
        K[:, j] = 0.4 * np.sin(t * (0.5 + 0.3 * j) + j) ** 2 * rng.uniform(0.5, 1.5)
    K[:, 0] = 1.0 - K[:, 1:].sum(axis=1)
    return K


def _recording(rng, F=400, m=18, S=6, *, offsets=False, noise=0.0):
    basis = _face(rng, m, S)
    K = _weights(rng, F, S)
    R = _rotation(rng, 0.6)
    t = np.array([40.0, 1500.0, 1150.0])        # a lab origin far from the face
    head = np.einsum("fs,smc->fmc", K, basis) @ R.T + t
    o = np.zeros((m, 3))
    if offsets:
        o = rng.normal(size=(m, 3)) * 0.8
        head = head + o
    head = head + rng.normal(scale=noise, size=head.shape) if noise else head
    return basis, K, (R, t), o, head


def test_align_scans_finds_each_scans_pose_on_the_nodes_that_do_not_move():
    rng = np.random.default_rng(3)
    n = 600
    nodes = rng.normal(size=(n, 3)) * [40, 50, 30]
    lower = np.arange(n) >= 300                      # half the face deforms between the scans
    scans, truth = [], []
    for s in range(5):
        shape = nodes.copy()
        if s:
            shape[lower] += rng.normal(size=(lower.sum(), 3)) * 3.0 + [0, -5.0 * s, 2.0]
        R, t = _rotation(rng, 0.1), rng.normal(size=3) * 5
        if s == 0:
            R, t = np.eye(3), np.zeros(3)
        scans.append(apply_rigid(R, t, shape))
        truth.append((R, t))
    al = align_scans(np.stack(scans), [f"s{k}" for k in range(5)])
    assert not al.shared and al.reference == "s0"
    assert not al.rigid[lower].any()              # the rigid set is all upper-face nodes
    for s in range(5):
        back = al.apply(s, scans[s])
        np.testing.assert_allclose(back[~lower], nodes[~lower], atol=1e-9)
    report = al.report()
    assert set(report["shapes"]) == {f"s{k}" for k in range(5)} and report["rigid_nodes"] == al.rigid.sum()


def test_align_scans_tells_a_shared_scanner_frame():
    rng = np.random.default_rng(4)
    nodes = rng.normal(size=(300, 3)) * 40
    scans = np.stack([nodes, nodes + np.r_[np.zeros((150, 3)), rng.normal(size=(150, 3)) * 2]])
    shared = align_scans(scans, ["a", "b"])
    assert shared.shared and np.allclose(shared.R, np.eye(3)) and np.allclose(shared.t, 0)
    forced = align_scans(scans, ["a", "b"], frames="separate")
    assert not forced.shared and forced.moved_mm.max() < 0.1
    moved = scans.copy()
    moved[1] = apply_rigid(_rotation(rng, 0.05), [1.0, 0, 0], moved[1])
    assert not align_scans(moved, ["a", "b"]).shared
    assert align_scans(moved, ["a", "b"], frames="shared").shared
    with pytest.raises(InputError, match="frames"):
        align_scans(scans, ["a", "b"], frames="lab")
    with pytest.raises(InputError, match="shapes"):
        align_scans(scans, ["a"])


@pytest.mark.parametrize("offsets", [False, True])
def test_exact_markers_give_back_the_weights_and_the_registration(offsets):
    rng = np.random.default_rng(5)
    basis, K, (R, t), o, head = _recording(rng)
    sol = solve_joint(basis, head, offsets=offsets)
    assert sol.converged
    assert np.abs(sol.weights - K).max() < 1e-6
    np.testing.assert_allclose(sol.R, R, atol=1e-8)
    np.testing.assert_allclose(sol.t, t, atol=1e-5)
    np.testing.assert_allclose(sol.offsets, 0.0, atol=1e-6)
    assert sol.rms < 1e-6 and sol.ridge < 1e-9          # no residual: the prior has nothing to decide
    np.testing.assert_allclose(sol.weights.sum(axis=1), 1.0, atol=1e-12)
    held = joint_held_out(sol, basis, head)
    assert np.nanmax(held) < 1e-5


def test_constant_offsets_are_calibrated():
    rng = np.random.default_rng(12)
    basis, K, (R, t), o, head = _recording(rng, offsets=True, noise=0.05)
    sol = solve_joint(basis, head)
    plain = solve_joint(basis, head, offsets=False)
    assert sol.rms < 0.1 < plain.rms                     # the noise, once the offsets are taken
    synth = sol.synthesized(basis)
    assert np.sqrt(np.nanmean(np.sum((synth - head) ** 2, axis=2))) == pytest.approx(sol.rms, rel=1e-6)
    # offsets and weights trade only along what the blend can make: the markers' model is what counts
    truth = np.einsum("fs,smc->fmc", K, basis) @ R.T + t + o
    assert np.sqrt(np.nanmean(np.sum((synth - truth) ** 2, axis=2))) < 0.05
    held = joint_held_out(sol, basis, head)
    assert np.sqrt(np.nanmean(held ** 2)) < 0.3


def test_rotating_and_moving_the_lab_changes_no_weight():
    rng = np.random.default_rng(6)
    basis, K, _, _, head = _recording(rng, offsets=True, noise=0.1)
    head[rng.random(head.shape[:2]) < 0.03] = np.nan                 # some markers missing
    Q = _rotation(rng, np.pi)
    other = head @ Q.T + [-700.0, 2500.0, 30.0]
    normals = _normals(basis)          # the scans' frame: the lab does not move them
    a = solve_joint(basis, head, normals=normals)
    b = solve_joint(basis, other, normals=normals)
    assert np.nanmax(np.abs(a.weights - b.weights)) < 1e-9
    np.testing.assert_allclose(b.node_offsets, a.node_offsets, atol=1e-9)
    np.testing.assert_allclose(b.R, Q @ a.R, atol=1e-9)
    np.testing.assert_allclose(b.offsets, a.offsets @ Q.T, atol=1e-8)
    np.testing.assert_allclose(b.marker_weights, a.marker_weights, atol=1e-9)


def test_the_moments_give_the_alternation_over_the_frames():
    rng = np.random.default_rng(7)
    basis, K, _, _, head = _recording(rng, offsets=True, noise=0.2)
    head[rng.random(head.shape[:2]) < 0.05] = np.nan
    S, m = basis.shape[:2]
    present = np.isfinite(head).all(axis=2)
    centre = np.nanmean(head.reshape(-1, 3), axis=0)
    Mc = head - centre
    base = np.nanmean(np.where(present[..., None], Mc, np.nan), axis=0)
    from facevis.kinematics.rigid import kabsch

    results = []
    for fn in (_alternate, _by_moments):
        state = {"G": kabsch(basis.mean(0), base), "o": np.zeros((m, 3)), "w": np.ones(m), "ridge": 0.0}
        args = (basis, Mc, present, np.ones(m, bool), base, 0, 0.5, True, True, 2000, 1e-15)
        if fn is _alternate:
            fn(state, _Weights(S, 0, 0.0, 2, None, "test"), *args)
        else:
            fn(state, *args)
        results.append(state)
    a, b = results
    np.testing.assert_allclose(a["G"][0], b["G"][0], atol=1e-6)
    np.testing.assert_allclose(a["o"], b["o"], atol=1e-3)
    assert abs(a["ridge"] - b["ridge"]) < 1e-6 * max(a["ridge"], 1e-9)


def test_a_marker_far_from_its_node_is_flagged_and_the_others_keep_their_accuracy():
    rng = np.random.default_rng(8)
    basis, K, _, _, head = _recording(rng, noise=0.1)
    clean = solve_joint(basis, head, offsets=False)
    bad = head.copy()
    bad[:, 5] += [0.0, 8.0, 0.0] @ np.eye(3)        # 8 mm off, the same in every frame
    # calibrated: the offset takes the 8 mm, the flag says so, nothing else moves
    cal = solve_joint(basis, bad)
    flags = marker_flags(cal, [f"m{i}" for i in range(18)], postures=[f"s{j}" for j in range(6)])
    assert flags["flagged"] == {"m5": ["offset"]}
    assert abs(np.linalg.norm(cal.offsets[5]) - 8.0) < 0.3
    others = np.arange(18) != 5
    assert np.sqrt(np.mean(cal.rms_per_marker[others] ** 2)) < 1.05 * np.sqrt(np.mean(clean.rms_per_marker ** 2))
    # not calibrated: the robust weights keep it from spreading, the flag says no shape fits it
    rob = solve_joint(basis, bad, offsets=False)
    flags = marker_flags(rob, [f"m{i}" for i in range(18)], postures=[f"s{j}" for j in range(6)])
    assert flags["flagged"] == {"m5": ["unfit"]} and rob.marker_weights[5] < 0.05
    assert np.sqrt(np.mean((rob.weights - clean.weights) ** 2)) < 0.02
    plain = solve_joint(basis, bad, offsets=False, robust=False)    # at full weight it spreads
    assert np.sqrt(np.mean((plain.weights - clean.weights) ** 2)) > 3 * np.sqrt(
        np.mean((rob.weights - clean.weights) ** 2))


def test_the_prior_decides_only_what_the_markers_do_not():
    rng = np.random.default_rng(9)
    basis, K, _, _, head = _recording(rng, noise=0.0)
    basis = np.concatenate([basis, basis[2:3] + rng.normal(size=(1, 18, 3)) * 0.01])   # a near copy of shape 2
    K = np.c_[K, np.zeros(len(K))]
    cond = basis_conditioning(basis, [f"s{j}" for j in range(7)])
    assert ["s2", "s6"] in cond["near_collinear"] and cond["condition_number"] > 100
    noisy = head + rng.normal(scale=0.1, size=head.shape)
    with_prior = solve_joint(basis, noisy, offsets=False)
    without = solve_joint(basis, noisy, offsets=False, prior_sd=None)
    err, err_without = (np.abs(s.weights - K) for s in (with_prior, without))
    # the markers see the sum of the two near copies, and so do both solves ...
    for s, e in ((with_prior, err), (without, err_without)):
        assert np.abs((s.weights - K)[:, 2] + (s.weights - K)[:, 6]).max() < 0.03
        assert e[:, [0, 1, 3, 4, 5]].max() < 0.06
    # ... the split between them is the prior's: without it noise decides, up to several units
    assert err.max() < 0.5 and err_without.max() > 2.0
    assert with_prior.rms < 1.02 * without.rms                   # the markers are fitted as well


def test_frames_without_markers_and_bad_input():
    rng = np.random.default_rng(10)
    basis, K, _, _, head = _recording(rng, F=50)
    head[7] = np.nan
    sol = solve_joint(basis, head)
    assert not sol.solved[7] and np.isnan(sol.weights[7]).all() and sol.solved.sum() == 49
    with pytest.raises(InputError, match="basis"):
        solve_joint(basis[:, :, :2], head)
    with pytest.raises(InputError, match="measured"):
        solve_joint(basis, head[:, :5])
    with pytest.raises(InputError, match="neutral"):
        solve_joint(basis, head, neutral=6)
    with pytest.raises(InputError, match="prior_sd"):
        solve_joint(basis, head, prior_sd=0.0)
    with pytest.raises(InputError, match="fewer than 3"):
        solve_joint(basis, head, exclude=np.arange(18) > 1)
    with pytest.raises(InputError, match="no marker"):
        solve_joint(basis, np.full_like(head, np.nan))


def test_smoothing_goes_through_the_frames():
    rng = np.random.default_rng(11)
    basis, K, (R, _), _, head = _recording(rng, noise=0.1)
    rough = solve_joint(basis, head, offsets=False)
    smooth = solve_joint(basis, head, offsets=False, smooth=1e-3, rate_hz=60.0)
    assert float(rotation_angle(smooth.R @ R.T)) < 1e-3
    jitter = [np.abs(np.diff(s.weights, 2, axis=0)).mean() for s in (rough, smooth)]
    assert jitter[1] < 0.5 * jitter[0]


def _normals(basis):
    """Radial normals of the cylinder the synthetic face's markers sit on (about the y axis)."""
    n = basis * [1.0, 0.0, 1.0]
    return n / np.linalg.norm(n, axis=2, keepdims=True)


def test_the_nodes_slide_along_the_surface_to_where_the_markers_are():
    rng = np.random.default_rng(13)
    basis, K, (R, t), _, _ = _recording(rng)
    normals = _normals(basis)
    # every shape's marker nodes placed 0.5 mm off along its surface (the marks' error), independently
    T = np.stack([np.cross(normals, [0.0, 1.0, 0.0]), np.broadcast_to([0.0, 1.0, 0.0], normals.shape)], axis=-1)
    slide = np.einsum("smca,sma->smc", T, rng.normal(size=basis.shape[:2] + (2,)) * 0.5)
    true_markers = basis + slide
    head = np.einsum("fs,smc->fmc", K, true_markers) @ R.T + t + rng.normal(scale=0.05, size=(len(K), 18, 3))
    plain = solve_joint(basis, head, offsets=False)
    cal = solve_joint(basis, head, offsets=False, normals=normals)
    assert np.allclose(np.einsum("smc,smc->sm", cal.node_offsets, normals), 0.0, atol=1e-9)   # along the surface
    before = np.sqrt(np.mean(np.sum(slide ** 2, axis=2)))
    after = np.sqrt(np.mean(np.sum((cal.node_offsets - slide) ** 2, axis=2)))
    assert after < 0.5 * before                    # the nodes moved toward where the markers are
    assert cal.rms < 0.5 * plain.rms and cal.settings["correlation_frames"] >= 1.0
    held = joint_held_out(cal, basis, head, normals=normals)
    held_plain = joint_held_out(plain, basis, head)
    assert np.sqrt(np.nanmean(held ** 2)) < 0.7 * np.sqrt(np.nanmean(held_plain ** 2))
    with pytest.raises(InputError, match="normals"):
        joint_held_out(cal, basis, head)
    with pytest.raises(InputError, match="normals"):
        solve_joint(basis, head, normals=normals[:, :5])


def test_excluded_markers_are_left_out_and_still_measured():
    rng = np.random.default_rng(14)
    basis, K, _, _, head = _recording(rng, noise=0.05)
    bad = head.copy()
    bad[:, [3, 7]] += 5.0                                # two markers no basis fits, left out by hand
    exclude = np.zeros(18, bool)
    exclude[[3, 7]] = True
    sol = solve_joint(basis, bad, exclude=exclude, offsets=False, robust=False)
    ref = solve_joint(basis, head, offsets=False, robust=False)
    assert np.sqrt(np.mean((sol.weights - ref.weights) ** 2)) < 0.01
    assert sol.marker_weights[[3, 7]].tolist() == [0.0, 0.0]
    assert np.all(sol.rms_per_marker[[3, 7]] > 7.0) and np.isfinite(sol.residual[:, [3, 7]]).all()
    assert sol.settings["excluded"] == [3, 7]


def test_a_marker_never_seen_gets_no_calibration_and_others_are_not_disturbed():
    rng = np.random.default_rng(15)
    basis, K, _, _, head = _recording(rng, noise=0.2)
    normals = _normals(basis)
    gone = head.copy()
    gone[:, 7] = np.nan                                   # never measured
    sol = solve_joint(basis, gone, normals=normals)
    assert np.all(sol.offsets[7] == 0.0) and np.all(sol.node_offsets[:, 7] == 0.0)
    assert not marker_flags(sol, [f"m{i}" for i in range(18)])["flagged"]
    half = head.copy()
    half[:200, 7] = np.nan                                # missing in the first half only
    held = joint_held_out(solve_joint(basis, half, normals=normals), basis, half, normals=normals)
    assert np.nanmax(np.sqrt(np.nanmean(held ** 2, axis=0))) < 1.0
