"""Via points: the minimum-jerk model, extraction, files, the commands."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from facevis import FacevisError
from facevis.markers import MarkerData, read_markers
from facevis.viapoints import (
    compress_markers,
    extract_via_points,
    fit_via_positions,
    min_jerk_states,
    min_jerk_trajectory,
    read_via_points,
    write_via_points,
)
from facevis_apps.cli import main


def _derivative(times, states, k, side, order):
    """The ``order``-th derivative at via point ``k`` from the segment on ``side``."""
    from facevis.viapoints import _M

    seg = k if side == "right" else k - 1
    T = times[seg + 1] - times[seg]
    q = np.concatenate([states[seg], states[seg + 1]], axis=0) * np.array([1, T, T * T, 1, T, T * T])[:, None]
    c = _M @ q
    s = 0.0 if side == "right" else 1.0
    return sum(c[i] * math.factorial(i) / math.factorial(i - order) * s ** (i - order)
               for i in range(order, 6)) / T ** order


def test_two_via_points_at_rest_give_flash_and_hogans_movement():
    t = np.linspace(0.0, 0.8, 97)
    x = min_jerk_trajectory([0.0, 0.8], [[1.0, 0.0, 0.0], [4.0, -2.0, 0.5]], t, ends="rest")
    s = t / 0.8
    shape = 10 * s ** 3 - 15 * s ** 4 + 6 * s ** 5
    np.testing.assert_allclose(x, np.array([1.0, 0.0, 0.0]) + shape[:, None] * [3.0, -2.0, 0.5], atol=1e-12)


def test_natural_ends_through_two_points_is_the_straight_line():
    t = np.linspace(0.0, 1.0, 11)
    np.testing.assert_allclose(min_jerk_trajectory([0.0, 1.0], [[0.0], [2.0]], t).ravel(), 2 * t, atol=1e-12)


@pytest.mark.parametrize("ends", ["natural", "rest"])
def test_velocities_and_accelerations_are_the_minimum_jerk_ones(ends):
    rng = np.random.default_rng(3)
    times = np.array([0.0, 0.25, 0.4, 0.8, 1.1, 1.5])
    p = rng.normal(size=(6, 3))
    st = min_jerk_states(times, p, ends=ends)
    for k in range(1, 5):  # at the optimum, jerk and snap are continuous too; the 5th derivative jumps
        for order in range(5):
            a, b = _derivative(times, st, k, "right", order), _derivative(times, st, k, "left", order)
            np.testing.assert_allclose(a, b, atol=1e-6 * (1 + np.abs(a).max()))
        assert np.abs(_derivative(times, st, k, "right", 5) - _derivative(times, st, k, "left", 5)).max() > 1.0
    if ends == "rest":
        np.testing.assert_allclose(st[[0, -1], 1:], 0.0)
    else:  # natural boundary conditions: no jerk and no snap at the ends
        np.testing.assert_allclose(_derivative(times, st, 0, "right", 3), 0.0, atol=1e-6)
        np.testing.assert_allclose(_derivative(times, st, 5, "left", 4), 0.0, atol=1e-5)
    # and any other velocities cost more jerk: perturb one and compare numerically integrated jerk
    t = np.linspace(0, 1.5, 6001)

    def jerk_cost(states):
        from facevis.viapoints import _segment_basis  # noqa: F401

        x = min_jerk_trajectory(times, p, t, states=states)
        j = np.diff(x, 3, axis=0) / (t[1] - t[0]) ** 3
        return float((j ** 2).sum() * (t[1] - t[0]))

    worse = st.copy()
    worse[2, 1] += 0.3
    assert jerk_cost(worse) > jerk_cost(st)


def test_a_minimum_jerk_trajectory_is_reproduced_from_its_own_via_points():
    rng = np.random.default_rng(0)
    times = np.array([0.0, 0.3, 0.55, 1.0, 1.4, 2.0])
    p = rng.normal(scale=5.0, size=(6, 3))
    t = np.arange(0.0, 2.0 + 1e-9, 1 / 60)
    traj = min_jerk_trajectory(times, p, t)
    pos, _ = fit_via_positions(times, t, traj)
    np.testing.assert_allclose(pos, p, atol=1e-9)
    np.testing.assert_allclose(min_jerk_trajectory(times, pos, t), traj, atol=1e-9)


def _speaker_like(n=300, rate=60.0, noise=0.0, seed=1):
    rng = np.random.default_rng(seed)
    t = np.arange(n) / rate
    base = rng.normal(scale=20, size=(4, 3))
    f = rng.uniform(0.5, 4.0, size=(4, 3))
    y = base[None] + 3.0 * np.sin(2 * np.pi * f[None] * t[:, None, None] + base[None])
    return t, y + rng.normal(scale=noise, size=y.shape)


def test_error_falls_as_the_tolerance_falls_and_the_tolerance_is_met():
    t, y = _speaker_like(noise=0.05)
    last = None
    for tol in (1.0, 0.5, 0.2, 0.1):
        times, _, recon, value = extract_via_points(t, y, tol=tol)
        rms = np.sqrt(np.mean(np.sum((recon - y) ** 2, axis=-1)))
        assert rms <= tol and value == pytest.approx(rms)
        if last is not None:
            assert rms < last[0] and times.size >= last[1]
        last = (rms, times.size)
    times, _, recon, value = extract_via_points(t, y, tol=0.3, criterion="max")
    assert np.sqrt(np.sum((recon - y) ** 2, axis=-1)).max() <= 0.3


def test_refinement_keeps_the_tolerance_with_no_more_via_points():
    t, y = _speaker_like(noise=0.05)
    plain = extract_via_points(t, y, tol=0.2)
    refined = extract_via_points(t, y, tol=0.2, refine=True, refine_nfev=6)
    assert refined[3] <= 0.2 and refined[0].size <= plain[0].size
    assert np.all(np.diff(refined[0]) > 0)


def test_edge_cases_constant_two_frames_and_gaps():
    y = np.tile([[1.0, 2.0, 3.0]], (50, 1))[:, None]
    times, pos, recon, value = extract_via_points(np.arange(50) / 60, y, tol=0.01)
    assert times.size == 2 and value < 1e-12
    times, pos, recon, value = extract_via_points([0.0, 1 / 60], np.array([[[0.0, 0, 0]], [[1.0, 0, 0]]]), tol=1e-6)
    assert times.size == 2 and value < 1e-9
    t, y = _speaker_like(noise=0.0)
    y = y.copy()
    y[100:112, 1] = np.nan  # a gap of 12 frames in one marker
    y[:5, 2] = np.nan
    times, pos, recon, value = extract_via_points(t, y, tol=0.2)
    assert value <= 0.2 and np.all(np.isfinite(recon))
    truth = _speaker_like(noise=0.0)[1]
    assert np.abs(recon[100:112, 1] - truth[100:112, 1]).max() < 3.0  # the spline bridges the gap plausibly
    one = np.full((10, 1, 3), np.nan)
    one[4] = 7.0
    times, pos, recon, _ = extract_via_points(np.arange(10) / 60, one, tol=0.1)
    assert times.size == 1 and np.allclose(recon, 7.0)


def test_bad_input_is_named():
    t, y = _speaker_like()
    with pytest.raises(FacevisError, match="tolerance must be a positive"):
        extract_via_points(t, y, tol=0.0)
    with pytest.raises(FacevisError, match="unknown criterion"):
        extract_via_points(t, y, criterion="mean")
    with pytest.raises(FacevisError, match="expected \\(300, m, 3\\)"):
        extract_via_points(t, y[:, :, :2])
    with pytest.raises(FacevisError, match="increase strictly"):
        min_jerk_states([0.0, 0.0], [[0.0], [1.0]])
    with pytest.raises(FacevisError, match="unknown end condition"):
        min_jerk_states([0.0, 1.0], [[0.0], [1.0]], ends="free")


@pytest.fixture(scope="module")
def speaker_markers(speaker_dir):
    from facevis.session import load_session

    return read_markers(load_session(speaker_dir).markers)


def test_speaker_targets(speaker_markers):
    plain = compress_markers(speaker_markers, tol=0.3)
    assert plain.stats["rms_mm"] <= 0.3 and plain.stats["ratio"] > 4.0
    pcs = compress_markers(speaker_markers, tol=0.3, components="auto")
    assert pcs.stats["rms_mm"] <= 0.3 and pcs.stats["ratio"] >= 6.0  # the target
    per = compress_markers(speaker_markers, tol=0.3, joint=False)
    assert all(v["rms_mm"] <= 0.3 for v in per.stats["per_marker"].values())


@pytest.mark.parametrize("kw", [{}, {"components": "auto"}, {"joint": False}])
def test_files_round_trip_and_reconstruct_at_any_rate(speaker_markers, tmp_path, kw):
    via = compress_markers(speaker_markers, tol=0.4, **kw)
    path = write_via_points(via, tmp_path / "v.json")
    again = read_via_points(path)
    a, b = via.reconstruct(), again.reconstruct()
    np.testing.assert_array_equal(a.positions, b.positions)
    assert np.array_equal(np.isnan(a.positions), np.isnan(speaker_markers.positions))  # gaps stay gaps
    up = again.reconstruct(120.0)
    assert up.n_frames == 2 * speaker_markers.n_frames - 1
    np.testing.assert_allclose(np.asarray(up.positions)[::2], a.positions, atol=1e-9, equal_nan=True)
    assert np.isfinite(again.reconstruct(fill_gaps=True).positions).all()


def test_damaged_via_file_is_named(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(FacevisError, match="bad.json"):
        read_via_points(bad)
    bad.write_text(json.dumps({"format": "facevis-via-points", "version": 1, "markers": ["a"]}))
    with pytest.raises(FacevisError, match="damaged via-point file"):
        read_via_points(bad)


def test_compress_and_decompress_commands(speaker_dir, tmp_path, capsys):
    markers = speaker_dir / "recording" / "markers.c3d"
    assert main(["compress", str(markers), "--tol", "0.3", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert {"ratio", "rms_mm", "max_mm", "n_via", "settings"} <= set(out) and out["rms_mm"] <= 0.3
    assert out["settings"]["mode"] == "joint" and out["settings"]["tol_mm"] == 0.3
    assert main(["compress", str(markers), "--per-marker", "--tol", "0.5", "--out", str(tmp_path / "c"),
                 "--no-figures"]) == 0
    rec = read_markers(tmp_path / "c" / "reconstructed.trc")
    assert rec.n_frames == 300 and rec.rate_hz == 60.0 and rec.names == read_markers(markers).names
    assert main(["decompress", str(tmp_path / "c" / "via_points.json"), "--rate", "30",
                 "--out", str(tmp_path / "r30.trc")]) == 0
    assert read_markers(tmp_path / "r30.trc").n_frames == 150
    assert main(["compress", str(tmp_path / "missing.trc")]) == 2
    assert "missing.trc" in capsys.readouterr().err


def test_compress_figures_are_drawn(speaker_dir, tmp_path):
    from facevis.texture import read_texture

    markers = speaker_dir / "recording" / "markers.trc"
    assert main(["compress", str(markers), "--out", str(tmp_path), "--marker", "LLC"]) == 0
    for name in ("sweep", "trajectory"):
        img = np.asarray(read_texture(tmp_path / f"{name}.png"), dtype=float)
        assert img.std() > 10 and (tmp_path / f"{name}.pdf").stat().st_size > 5000
    sweep = json.loads((tmp_path / "sweep.json").read_text())
    assert set(sweep) == {"joint", "per marker", "joint, principal components"}


def test_the_animation_driven_from_compressed_trajectories(speaker_dir, tmp_path):
    from facevis.pipeline import compress_run
    from facevis.session import load_session

    out = tmp_path / "run"
    assert main(["solve", str(speaker_dir), "--out", str(out)]) == 0
    session = load_session(speaker_dir)
    fit_before = sorted(p.stat().st_mtime_ns for p in (out / "fit").glob("*.vtp"))
    res = compress_run(session, out, 0.3, components="auto")
    assert res["ratio"] >= 6.0 and res["trajectory_rms_mm"] <= 0.3
    face = res["face_difference_mm"]
    assert 0 < face["rms"] < 1.0 and face["p95"] <= face["max"] and face["frames"] > 250
    for rel in ("via_points.json", "reconstructed.trc", "sweep.png", "trajectory.png", "solve/weights.csv"):
        assert (out / "compress" / rel).is_file(), rel
    assert sorted(p.stat().st_mtime_ns for p in (out / "fit").glob("*.vtp")) == fit_before  # the same fit
    with pytest.raises(SystemExit) as e:
        main(["run", str(speaker_dir), "--out", str(tmp_path / "x"), "--compress", "0.3",
              "--compress-components", "many"])
    assert e.value.code == 2 and not (tmp_path / "x").exists()


def test_sparse_markers_and_leading_trailing_gaps_stay_bounded():
    t, y = _speaker_like(n=150, noise=0.05)
    y = y.copy()
    y[:149, 1] = np.nan                   # seen in one frame only
    y[:30, 2] = np.nan                    # leading and trailing gaps
    y[120:, 2] = np.nan
    y[:, 3] = np.nan                      # never seen
    m = MarkerData(y, ("a", "b", "c", "d"), 60.0)
    lo, hi = np.nanmin(y) - 5.0, np.nanmax(y) + 5.0
    for kw in ({}, {"joint": False}, {"refine": True, "criterion": "max"}):
        via = compress_markers(m, tol=0.3, **kw)
        assert via.stats["tolerance_met"]
        value = via.stats["rms_mm"] if kw.get("criterion", "rms") == "rms" else via.stats["max_mm"]
        assert value <= 0.3
        filled = np.asarray(via.reconstruct(fill_gaps=True).positions)
        seen = filled[:, :3]
        assert np.all(np.isfinite(seen)) and seen.min() > lo and seen.max() < hi  # held, not extrapolated
        assert np.isnan(filled[:, 3]).all()
        np.testing.assert_allclose(filled[:, 1], np.broadcast_to(y[149, 1], filled[:, 1].shape), atol=1e-9)


def test_refinement_with_the_max_criterion_meets_it():
    t, y = _speaker_like(n=120, noise=0.05)
    for tol in (0.15, 0.3):
        times, _, recon, value = extract_via_points(t, y, tol=tol, criterion="max", refine=True, refine_nfev=6)
        assert value <= tol and np.sqrt(np.sum((recon - y) ** 2, axis=-1)).max() <= tol


def test_principal_components_with_gaps_and_with_still_data():
    t, y = _speaker_like(noise=0.05)
    y = y.copy()
    y[100:110, 2] = np.nan
    via = compress_markers(MarkerData(y, ("a", "b", "c", "d"), 60.0), tol=0.3, components="auto")
    assert via.stats["rms_mm"] <= 0.3 and via.stats["tolerance_met"]
    still = compress_markers(MarkerData(np.ones((50, 2, 3)), ("a", "b"), 60.0), tol=0.2, components="auto")
    assert still.stats["components"] == 1 and still.stats["rms_mm"] < 1e-9


@pytest.mark.parametrize("change, message", [
    (lambda d: d.update(gaps={"zz": [[0, 2]]}), "not among 'markers'"),
    (lambda d: d.update(gaps=[1, 2]), "damaged"),
    (lambda d: d.update(n_frames=10 ** 12), "n_frames"),
    (lambda d: d.update(mode="sideways"), "mode"),
    (lambda d: d["tracks"][0].update(times_s=[1.0, 0.5]), "damaged"),
])
def test_damaged_via_files_name_the_problem(speaker_markers, tmp_path, change, message):
    via = compress_markers(speaker_markers, tol=1.0)
    path = write_via_points(via, tmp_path / "v.json")
    doc = json.loads(path.read_text())
    change(doc)
    path.write_text(json.dumps(doc))
    with pytest.raises(FacevisError, match=message):
        read_via_points(path)
