"""Registration of basis shapes to the mean marker positions."""

from __future__ import annotations

import json
import warnings

import numpy as np
import pytest
import pyvista as pv
from scipy.spatial.transform import Rotation

from facevis.errors import InputError
from facevis.io.markers import MarkerData, read_markers
from facevis.io.session import load_session
from facevis.kinematics.headmotion import remove_head_motion
from facevis.kinematics.registration import (
    Registration,
    basis_marker_positions,
    mean_marker_positions,
    register_basis,
    registration_report,
)
from facevis.kinematics.rigid import apply_rigid

NAMES = [f"M{i}" for i in range(16)] + ["MNT", "CHN"]
METHODS = ["lstsq", "irls", "trimmed"]


def _basis(seed=0):
    """Mean markers in the head frame and, per shape, the same points in a scan frame."""
    rng = np.random.default_rng(seed)
    mean = rng.normal(size=(len(NAMES), 3)) * 30 + [0, -30, 90]
    basis, truth = {}, {}
    for shape in ("neutral", "a", "close"):
        R = Rotation.random(random_state=rng).as_matrix()
        t = rng.normal(size=3) * 50
        basis[shape] = apply_rigid(R.T, -R.T @ t, mean)         # p_head = R p_scan + t
        truth[shape] = (R, t)
    return mean, basis, truth


@pytest.mark.parametrize("method", METHODS)
def test_known_transforms_recovered_exactly(method):
    mean, basis, truth = _basis()
    regs = register_basis(basis, mean, names=NAMES, method=method)
    assert list(regs) == ["neutral", "a", "close"]
    for shape, (R, t) in truth.items():
        reg = regs[shape]
        assert np.abs(reg.R - R).max() < 1e-9 and np.abs(reg.t - t).max() < 1e-9
        assert reg.used.all() and reg.rms < 1e-9 and np.nanmax(reg.residuals) < 1e-9
        assert np.abs(reg.apply(basis[shape]) - mean).max() < 1e-9
        assert reg.method == method and reg.excluded == ()


@pytest.mark.parametrize("method", METHODS)
def test_excluded_markers_are_not_used_but_reported(method):
    mean, basis, truth = _basis(1)
    moved = {s: b.copy() for s, b in basis.items()}
    for b in moved.values():
        b[NAMES.index("CHN")] += [0.0, -15.0, 10.0]              # the chin moves a lot between postures
        b[NAMES.index("MNT")] += [0.0, -8.0, 6.0]
    regs = register_basis(moved, mean, names=NAMES, exclude=["CHN", "MNT"], method=method)
    for shape, (R, t) in truth.items():
        reg = regs[shape]
        assert np.abs(reg.R - R).max() < 1e-9 and np.abs(reg.t - t).max() < 1e-9
        assert reg.excluded == ("CHN", "MNT")
        assert not reg.used[-2:].any() and reg.used[:-2].all() and (reg.weights[-2:] == 0).all()
        assert reg.residuals[NAMES.index("CHN")] == pytest.approx(np.hypot(15.0, 10.0), rel=1e-9)
        rep = reg.report()
        assert rep["excluded"] == ["CHN", "MNT"] and "CHN" not in rep["used"]
        assert rep["residuals_mm"]["CHN"] == pytest.approx(np.hypot(15.0, 10.0), rel=1e-9)


@pytest.mark.parametrize("method", ["irls", "trimmed"])
def test_robust_methods_ignore_two_corrupted_markers(method):
    mean, basis, truth = _basis(2)
    bad = {s: b.copy() for s, b in basis.items()}
    for b in bad.values():
        b[2] += [6.0, -3.0, 4.0]
        b[9] += [-4.0, 5.0, 2.0]
    robust = register_basis(bad, mean, names=NAMES, method=method)
    lsq = register_basis(bad, mean, names=NAMES, method="lstsq")
    for shape, (R, t) in truth.items():
        r = robust[shape]
        assert np.abs(r.R - R).max() < 1e-6 and np.abs(r.t - t).max() < 1e-6
        assert set(np.flatnonzero(~r.inliers)) == {2, 9}
        assert r.report()["outliers"] == ([] if method == "trimmed" else ["M2", "M9"])
        assert np.abs(lsq[shape].t - t).max() > 0.05
    if method == "trimmed":
        assert set(np.flatnonzero(~robust["a"].used)) == {2, 9}


def test_missing_markers_are_not_used():
    mean, basis, truth = _basis(3)
    basis["a"] = basis["a"].copy()
    basis["a"][4] = np.nan                 # no node for M4 on that mesh
    mean = mean.copy()
    mean[7] = np.nan                       # M7 never seen
    regs = register_basis(basis, mean, names=NAMES)
    R, t = truth["a"]
    assert np.abs(regs["a"].R - R).max() < 1e-9
    assert not regs["a"].used[4] and not regs["a"].used[7] and np.isnan(regs["a"].residuals[[4, 7]]).all()
    assert regs["a"].report()["residuals_mm"]["M4"] is None


def test_registration_report_is_json_ready():
    mean, basis, _ = _basis(4)
    rep = registration_report(register_basis(basis, mean, names=NAMES, exclude=["CHN"], method="irls"))
    text = json.dumps(rep)
    assert json.loads(text)["excluded"] == ["CHN"]
    assert rep["method"] == "irls" and rep["markers"] == NAMES
    assert set(rep["rms_mm"]) == {"neutral", "a", "close"}
    assert set(rep["residuals_mm"]["M0"]) == {"neutral", "a", "close"}
    assert rep["shapes"]["a"]["rotation_deg"] >= 0


def test_registrations_are_frozen_and_read_only():
    mean, basis, _ = _basis(5)
    reg = register_basis(basis, mean, names=NAMES)["neutral"]
    assert isinstance(reg, Registration)
    with pytest.raises(ValueError):
        reg.R[0, 0] = 2.0
    with pytest.raises(AttributeError):
        reg.rms = 0.0


@pytest.mark.parametrize("kwargs,match", [
    ({"exclude": ["CHN", "NOSE"]}, "'NOSE', not among"),
    ({"exclude": "CHN"}, "not one str"),
    ({"exclude": ["CHN", "CHN"]}, "repeats"),
    ({"method": "l1"}, "unknown method"),
    ({"names": NAMES[:-1]}, "17 names for 18"),
    ({"names": NAMES[:-1] + ["M0"]}, "repeated"),
])
def test_bad_arguments_are_input_errors(kwargs, match):
    mean, basis, _ = _basis(6)
    args = {"names": NAMES} | kwargs
    with pytest.raises(InputError, match=match):
        register_basis(basis, mean, **args)


def test_mismatched_shapes_are_input_errors():
    mean, basis, _ = _basis(7)
    with pytest.raises(InputError, match="basis shape 'a'.*expected shape \\(18, 3\\)"):
        register_basis(basis | {"a": basis["a"][:10]}, mean, names=NAMES)
    with pytest.raises(InputError, match="mean_markers"):
        register_basis(basis, mean[:, :2], names=NAMES)
    with pytest.raises(InputError, match="non-empty mapping"):
        register_basis({}, mean, names=NAMES)


def test_fewer_than_three_usable_markers_is_an_input_error():
    mean, basis, _ = _basis(8)
    names = NAMES[:4]
    b = {"a": basis["a"][:4].copy()}
    b["a"][0] = np.nan
    with pytest.raises(InputError, match="basis shape 'a' has 2 usable"):
        register_basis(b, mean[:4], names=names, exclude=[names[1]])
    line = {"a": np.outer(np.arange(4.0), [1.0, 2.0, 3.0])}
    with pytest.raises(InputError, match="collinear"):
        register_basis(line, np.outer(np.arange(4.0), [1.0, 2.0, 3.0]), names=names)


def test_mean_marker_positions_is_nan_aware_without_warnings():
    pos = np.full((4, 3, 3), np.nan)
    pos[:, 0] = [[0, 0, 0], [1, 1, 1], [2, 2, 2], [3, 3, 3]]
    pos[1:3, 1] = [[10, 0, 0], [20, 0, 0]]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        out = mean_marker_positions(MarkerData(pos, ("a", "b", "c"), 60.0))
    assert np.allclose(out[0], 1.5) and np.allclose(out[1], [15, 0, 0]) and np.isnan(out[2]).all()
    assert np.allclose(mean_marker_positions(pos), out, equal_nan=True)


def test_basis_marker_positions_from_a_fitted_mesh():
    mesh = pv.PolyData(np.arange(15.0).reshape(5, 3))
    mesh.point_data["marker"] = np.array([-1, 1, -1, 0, 2], dtype=np.int32)
    mesh.field_data["marker_names"] = np.array(["ULC", "LLC", "CHN"])
    out = basis_marker_positions(mesh, ["LLC", "ULC", "JWR"])
    assert np.array_equal(out[:2], [[3, 4, 5], [9, 10, 11]]) and np.isnan(out[2]).all()
    del mesh.field_data["marker_names"]
    with pytest.raises(InputError, match="marker_names"):
        basis_marker_positions(mesh, ["LLC"])


def test_speaker_scans_register_to_the_recording(speaker_dir):
    session = load_session(speaker_dir / "session.toml")
    names = list(session.face_markers)
    hm = remove_head_motion(read_markers(session.markers), head=session.head_markers, face=names, fill_gaps=5)
    mean = mean_marker_positions(hm.markers)
    scans = json.loads((speaker_dir / "truth" / "scans.json").read_text())
    basis = {s: np.array([scans[s]["markers"][n]["xyz"] for n in names]) for s in session.shapes}
    regs = register_basis(basis, mean, names=names, exclude=session.registration_exclude, method="lstsq")
    assert list(regs) == list(session.shapes)
    for reg in regs.values():
        assert reg.excluded == tuple(session.registration_exclude)
        assert reg.rms < 2.5
    # the session registers on the cheek markers, which the jaw does not move: the postures without lip
    # rounding register almost exactly, the rounded ones (whose mid-cheek markers follow the lips) less so
    assert regs["neutral"].rms < 0.2 and regs["open"].rms < 0.2
    assert regs["u"].rms > 5 * regs["neutral"].rms


def _rotation(axis, deg):
    return Rotation.from_rotvec(np.radians(deg) * np.asarray(axis, float) / np.linalg.norm(axis)).as_matrix()


def test_face_axes_are_the_scan_axes_carried_by_the_registration():
    from facevis.conventions import SCAN_FRONT, SCAN_UP
    from facevis.kinematics.registration import face_axes

    front, up = face_axes(np.eye(3))
    np.testing.assert_allclose(front, SCAN_FRONT, atol=1e-12)
    np.testing.assert_allclose(up, SCAN_UP, atol=1e-12)
    Q = _rotation([1.0, 2.0, -0.5], 73.0)
    front, up = face_axes(Q)
    np.testing.assert_allclose(front, Q @ SCAN_FRONT, atol=1e-12)
    np.testing.assert_allclose(up, Q @ SCAN_UP, atol=1e-12)
    # the mean of rotations 4 degrees either side of Q about one axis is Q itself
    a = _rotation([0.0, 1.0, 0.0], 4.0)
    front, up = face_axes([Q @ a, Q @ a.T])
    np.testing.assert_allclose(front, Q @ SCAN_FRONT, atol=1e-12)
    assert abs(float(front @ up)) < 1e-12


@pytest.mark.parametrize("bad", [np.zeros((0, 3, 3)), np.ones((2, 2)), np.diag([1.0, 1.0, -1.0]),
                                 np.full((3, 3), np.nan), 2 * np.eye(3)])
def test_face_axes_refuse_what_is_not_a_rotation(bad):
    from facevis.kinematics.registration import face_axes

    with pytest.raises(InputError, match="face_axes"):
        face_axes(bad)
