"""Head-motion removal and gap filling, on synthetic poses and on the digital speaker."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from facevis.errors import InputError
from facevis.io.markers import MarkerData, read_markers
from facevis.io.session import load_session
from facevis.kinematics.headmotion import (
    fill_short_gaps,
    head_poses,
    mean_configuration,
    remove_head_motion,
    smooth_poses,
    to_head_frame,
)
from facevis.kinematics.rigid import apply_rigid, kabsch

HEAD = ["H1", "H2", "H3", "H4"]
FACE = ["F1", "F2", "F3"]


def _synthetic(n=50, seed=0):
    """Head and face markers on a rigid head moving with known poses (face markers fixed too)."""
    rng = np.random.default_rng(seed)
    head = np.array([[0.0, 60, 90], [-30, 55, 80], [30, 55, 80], [0, 20, 100]])
    face = np.array([[0.0, -35, 100], [-20, -30, 90], [20, -30, 90]])
    R = Rotation.from_rotvec(rng.normal(size=(n, 3)) * 0.1).as_matrix()
    t = rng.normal(size=(n, 3)) * 20 + [0, 1500, 1100]
    pos = apply_rigid(R, t, np.vstack([head, face]))
    return MarkerData(pos, HEAD + FACE, 60.0), head, face, R, t


# ---------------------------------------------------------------------------------------------
# synthetic


def test_face_markers_in_the_head_frame_of_the_first_frame():
    data, head, face, R, t = _synthetic()
    hm = remove_head_motion(data, head=HEAD, face=FACE, reference="first")
    # the head frame is the lab frame at the head's pose in frame 0: there p_head = p_lab
    expected = apply_rigid(R[0], t[0], face)
    assert np.abs(hm.markers.positions - expected[None]).max() < 1e-9
    assert hm.valid.all() and hm.reference_frame == 0 and hm.reference_mode == "first"
    # the poses are lab-from-head: p_lab = R_f p_head + t_f
    assert np.abs(apply_rigid(hm.R, hm.t, hm.reference) - data.positions[:, :4]).max() < 1e-9
    assert np.abs(hm.R[0] - np.eye(3)).max() < 1e-12
    assert np.nanmax(hm.rms) < 1e-9
    assert hm.markers.names == tuple(FACE) and hm.markers.rate_hz == 60.0


@pytest.mark.parametrize("reference", ["mean", "first", 7, "array"])
def test_every_reference_gives_one_rigid_copy_of_the_face(reference):
    data, head, face, _, _ = _synthetic()
    ref = head if reference == "array" else reference
    hm = remove_head_motion(data, head=HEAD, face=FACE, reference=ref)
    if reference == "array":
        assert np.abs(hm.markers.positions - face[None]).max() < 1e-9
        assert hm.reference_frame is None
    else:
        R, t = kabsch(hm.markers.positions[0], face)
        assert np.abs(apply_rigid(R, t, hm.markers.positions) - face[None]).max() < 1e-9


def test_a_frame_with_two_head_markers_is_flagged():
    data, _, _, _, _ = _synthetic()
    pos = data.positions.copy()
    pos[10, [0, 2]] = np.nan              # two of four head markers left
    pos[11, 1] = np.nan                   # three left: still solved
    hm = remove_head_motion(MarkerData(pos, data.names, 60.0), head=HEAD, face=FACE)
    assert np.flatnonzero(~hm.valid).tolist() == [10]
    assert hm.n_head[10] == 2 and hm.n_head[11] == 3
    assert np.isnan(hm.R[10]).all() and np.isnan(hm.t[10]).all() and np.isnan(hm.rms[10])
    assert np.isnan(hm.markers.positions[10]).all()
    assert np.isfinite(hm.markers.positions[11]).all()
    rep = hm.report()
    assert rep["invalid_frames"] == [10] and rep["n_invalid"] == 1
    json.dumps(rep)


def test_a_short_invalid_head_frame_is_filled_like_a_gap():
    data, _, _, _, _ = _synthetic()
    pos = data.positions.copy()
    pos[10, :3] = np.nan
    hm = remove_head_motion(MarkerData(pos, data.names, 60.0), head=HEAD, face=FACE, reference=head_config(data),
                            fill_gaps=2)
    assert not hm.valid[10] and hm.filled[10].all() and hm.filled.sum() == 3
    assert np.abs(hm.markers.positions[10] - data.positions[0, 4:]).max() < 1e-9      # constant in the head frame


def head_config(data):
    return data.positions[0, :4]


def test_mean_reference_is_the_procrustes_mean_at_the_first_complete_frame():
    data, head, _, R, t = _synthetic()
    rng = np.random.default_rng(1)
    pos = data.positions + rng.normal(size=data.positions.shape) * 0.1
    pos[0, 1] = np.nan                       # frame 0 incomplete: frame 1 defines the head frame
    ref, f0 = mean_configuration(pos[:, :4])
    assert f0 == 1
    Rs, ts = kabsch(head, ref)               # the mean shape is the true shape, averaged
    assert np.abs(apply_rigid(Rs, ts, head) - ref).max() < 0.1
    assert np.abs(ref - apply_rigid(R[1], t[1], head)).max() < 0.2      # placed at frame 1's pose


def test_mean_configuration_needs_a_complete_frame():
    pos = np.zeros((3, 4, 3))
    pos[0, 0] = pos[1, 1] = pos[2, 2] = np.nan
    with pytest.raises(InputError, match="no frame"):
        mean_configuration(pos)


def test_head_poses_and_to_head_frame_are_inverse():
    data, head, face, R, t = _synthetic()
    Rf, tf, valid, rms = head_poses(data.positions[:, :4], head)
    assert valid.all() and np.abs(Rf - R).max() < 1e-9 and np.abs(tf - t).max() < 1e-9
    back = to_head_frame(Rf, tf, data.positions[:, 4:])
    assert np.abs(back - face[None]).max() < 1e-9


def test_smooth_poses_keeps_polynomial_motion_and_reduces_noise():
    n = 120
    s = np.linspace(0.0, 1.0, n)
    rv = np.stack([0.1 * s, 0.05 * s**2, -0.02 * s], axis=1)       # small rotations, smooth
    R = Rotation.from_rotvec(rv).as_matrix()
    c = np.array([0.0, 50.0, 80.0])
    u = np.stack([10 * s, 5 * s**3, 2 * s], axis=1) + [0, 1500, 1100]
    t = u - R @ c
    valid = np.ones(n, bool)
    valid[60] = False
    Rs, ts = smooth_poses(R, t, valid, 9, center=c)
    pts = np.array([[0.0, -35, 100], [30, 55, 80]])
    exact = apply_rigid(R, t, pts)
    assert np.abs(apply_rigid(Rs, ts, pts) - exact)[valid].max() < 0.02
    rng = np.random.default_rng(2)
    Rn = Rotation.from_rotvec(rng.normal(size=(n, 3)) * 1e-3).as_matrix() @ R
    tn = t + rng.normal(size=(n, 3)) * 0.1
    Rs, ts = smooth_poses(Rn, tn, valid, 21, center=c)
    err_raw = np.sqrt(np.mean((apply_rigid(Rn, tn, pts) - exact)[valid] ** 2))
    err_smooth = np.sqrt(np.mean((apply_rigid(Rs, ts, pts) - exact)[valid] ** 2))
    assert err_smooth < 0.5 * err_raw
    with pytest.raises(InputError, match="odd"):
        smooth_poses(R, t, valid, 4)


@pytest.mark.parametrize("kwargs,match", [
    ({"head": ["H1", "H2", "XX"], "face": FACE}, "'XX' not found"),
    ({"head": HEAD, "face": ["F1", "H1"]}, "both head and face"),
    ({"head": ["H1", "H2"], "face": FACE}, "at least 3"),
    ({"head": HEAD, "face": FACE, "reference": "median"}, "unknown reference"),
    ({"head": HEAD, "face": FACE, "reference": 99}, "out of range"),
    ({"head": HEAD, "face": FACE, "reference": np.zeros((3, 3))}, "expected \\(4, 3\\)"),
    ({"head": HEAD, "face": FACE, "reference": np.outer(np.arange(4.0), [1, 1, 1])}, "collinear"),
    ({"head": HEAD, "face": FACE, "fill_gaps": -1}, "fill_gaps"),
    ({"head": HEAD, "face": FACE, "smooth_pose": 6}, "smooth_pose"),
    ({"head": "H1", "face": FACE}, "not one str"),
])
def test_bad_arguments_are_input_errors(kwargs, match):
    data, _, _, _, _ = _synthetic(n=10)
    with pytest.raises(InputError, match=match):
        remove_head_motion(data, **kwargs)


def test_reference_frame_must_hold_every_head_marker():
    data, _, _, _, _ = _synthetic(n=10)
    pos = data.positions.copy()
    pos[3, 2] = np.nan
    with pytest.raises(InputError, match="lacks head marker"):
        remove_head_motion(MarkerData(pos, data.names, 60.0), head=HEAD, face=FACE, reference=3)


# ---------------------------------------------------------------------------------------------
# gap filling


def test_fill_short_gaps_rule():
    n = 40
    x = np.sin(np.arange(n) / 6.0) * 10
    pos = np.repeat(np.stack([x, 2 * x, -x], axis=1)[:, None, :], 4, axis=1)
    pos[0:2, 0] = np.nan          # touches the start: never filled
    pos[10:13, 1] = np.nan        # 3 frames: filled
    pos[20:26, 2] = np.nan        # 6 frames: too long
    pos[37:, 3] = np.nan          # touches the end
    pos[5, 3] = np.nan            # 1 frame: filled
    before = pos.copy()
    out, mask = fill_short_gaps(pos, 5)
    assert np.array_equal(np.isnan(before), np.isnan(pos), equal_nan=True)        # input untouched
    assert np.flatnonzero(mask[:, 1]).tolist() == [10, 11, 12]
    assert np.flatnonzero(mask[:, 3]).tolist() == [5]
    assert not mask[:, 0].any() and not mask[:, 2].any()
    assert np.isnan(out[20:26, 2]).all() and np.isnan(out[:2, 0]).all() and np.isnan(out[37:, 3]).all()
    truth = np.stack([x, 2 * x, -x], axis=1)
    assert np.abs(out[10:13, 1] - truth[10:13]).max() < 0.02            # of an amplitude of 20
    assert np.abs(out[5, 3] - truth[5]).max() < 2e-3
    assert not fill_short_gaps(pos, 0)[1].any()


def test_fill_short_gaps_is_exact_for_cubic_motion():
    f = np.arange(30.0)
    y = 0.01 * f**3 - 0.3 * f**2 + f
    pos = np.stack([y, y, y], axis=1)[:, None, :]
    pos[14:17] = np.nan
    out, _ = fill_short_gaps(pos, 3)
    assert np.abs(out[14:17, 0, 0] - y[14:17]).max() < 1e-9


# ---------------------------------------------------------------------------------------------
# the digital speaker


@pytest.fixture(scope="module")
def speaker(speaker_dir):
    session = load_session(speaker_dir / "session.toml")
    recorded = read_markers(session.markers)
    lab = read_markers(speaker_dir / "truth" / "markers_lab.trc")
    truth = read_markers(speaker_dir / "truth" / "markers_head.trc")
    return session, recorded, lab, truth


def _aligned_error(positions, truth):
    """Per-sample distance after one Kabsch over all frames and markers."""
    ok = np.isfinite(positions[..., 0])
    R, t = kabsch(positions[ok], truth[ok])
    return np.linalg.norm(apply_rigid(R, t, positions) - truth, axis=-1)


@pytest.mark.parametrize("reference", ["mean", "first", 100])
def test_speaker_noise_free_markers_give_the_true_face_in_a_fixed_frame(speaker, reference):
    session, _, lab, truth = speaker
    hm = remove_head_motion(lab, head=session.head_markers, face=session.face_markers, reference=reference)
    err = _aligned_error(hm.markers.positions, truth.select(session.face_markers).positions)
    assert np.nanmax(err) < 1e-5          # the files keep 1e-6 mm
    assert hm.valid.all() and np.nanmax(hm.rms) < 1e-5


def test_speaker_recorded_markers_in_the_head_frame(speaker):
    session, recorded, _, truth = speaker
    face_truth = truth.select(session.face_markers).positions
    hm = remove_head_motion(recorded, head=session.head_markers, face=session.face_markers)
    err = _aligned_error(hm.markers.positions, face_truth)
    rms = float(np.sqrt(np.nanmean(err**2)))
    # per-frame poses: the 0.17 mm of the face markers' own noise plus ~0.23 mm that the head
    # markers' noise carries through each pose (module docstring); 0.29 mm expected
    assert rms < 0.35
    # the HTL dropout (frames 40..46) leaves 4 head markers: still solved
    assert hm.valid.all()
    assert (hm.n_head[40:47] == 4).all() and (hm.n_head[:40] == 5).all()
    assert np.nanmax(hm.rms) < 0.5
    smoothed = remove_head_motion(recorded, head=session.head_markers, face=session.face_markers, smooth_pose=21)
    rms_s = float(np.sqrt(np.nanmean(_aligned_error(smoothed.markers.positions, face_truth) ** 2)))
    assert rms_s < 0.2                    # within the marker noise (0.173 mm)


def test_speaker_mean_head_configuration_is_the_true_head(speaker):
    session, recorded, _, truth = speaker
    hm = remove_head_motion(recorded, head=session.head_markers, face=session.face_markers)
    true_head = truth.select(session.head_markers).positions[0]
    R, t = kabsch(true_head, hm.reference)
    assert np.abs(apply_rigid(R, t, true_head) - hm.reference).max() < 0.05
    assert hm.reference_frame == 0


def test_speaker_gap_filling(speaker):
    session, recorded, _, truth = speaker
    face = list(session.face_markers)
    face_truth = truth.select(face).positions
    hm = remove_head_motion(recorded, head=session.head_markers, face=face, fill_gaps=5, smooth_pose=21)
    err = _aligned_error(hm.markers.positions, face_truth)
    llc, lcl, clr, ulr = (face.index(n) for n in ("LLC", "LCL", "CLR", "ULR"))
    assert np.flatnonzero(hm.filled[:, llc]).tolist() == [251, 252, 253]
    assert err[251:254, llc].max() < 0.3
    assert np.flatnonzero(hm.filled[:, ulr]).tolist() == [270, 271]
    assert np.isnan(hm.markers.positions[130:142, lcl]).all() and not hm.filled[:, lcl].any()     # 12 frames
    assert np.isnan(hm.markers.positions[200:206, clr]).all()                                     # 6 frames
    assert hm.filled.sum() == 5
    rep = hm.report()
    assert rep["filled"]["LLC"] == [251, 252, 253] and rep["missing"]["LCL"] == 12
    json.dumps(rep)


def test_speaker_gap_filling_is_accurate_on_true_motion(speaker):
    session, _, lab, truth = speaker
    face = list(session.face_markers)
    pos = lab.positions.copy()
    j = lab.names.index("ULC")
    pos[100:103, j] = np.nan                  # a 3-frame dropout during speech
    hm = remove_head_motion(MarkerData(pos, lab.names, lab.rate_hz), head=session.head_markers, face=face,
                            fill_gaps=3)
    err = _aligned_error(hm.markers.positions, truth.select(face).positions)
    assert hm.filled[:, face.index("ULC")].sum() == 3
    assert err[100:103, face.index("ULC")].max() < 0.3
