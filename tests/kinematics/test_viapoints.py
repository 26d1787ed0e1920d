"""Via points: the minimum-jerk model, extraction, files, the commands."""

from __future__ import annotations

import copy
import json
import math
import os

import numpy as np
import pytest
from _damage import mutated_json

from facevis import FacevisError
from facevis.errors import FileFormatError, InputError
from facevis.io.markers import MarkerData, read_markers, write_markers
from facevis.kinematics.viapoints import (
    MAX_SAMPLES,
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
    from facevis.kinematics.viapoints.model import _M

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
        from facevis.kinematics.viapoints.model import _segment_basis  # noqa: F401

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
    from facevis.io.session import load_session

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
    with pytest.raises(FileFormatError, match="bad.json: not a via-point file"):
        read_via_points(bad)
    bad.write_text(json.dumps({"format": "facevis-via-points", "version": 1, "markers": ["a"]}))
    with pytest.raises(FileFormatError, match="bad.json: model: missing"):
        read_via_points(bad)
    with pytest.raises(FileFormatError, match="missing.json: no such file"):
        read_via_points(tmp_path / "missing.json")
    with pytest.raises(FileFormatError, match="is a directory, expected a via-point file"):
        read_via_points(tmp_path)
    fifo = tmp_path / "fifo.json"
    os.mkfifo(fifo)  # reading would block until a writer came
    with pytest.raises(FileFormatError, match=r"fifo.json: is a named pipe \(FIFO\), not a regular file"):
        read_via_points(fifo)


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
    from facevis.io.texture import read_texture

    markers = speaker_dir / "recording" / "markers.trc"
    assert main(["compress", str(markers), "--out", str(tmp_path), "--marker", "LLC"]) == 0
    for name in ("sweep", "trajectory"):
        img = np.asarray(read_texture(tmp_path / f"{name}.png"), dtype=float)
        assert img.std() > 10 and (tmp_path / f"{name}.pdf").stat().st_size > 5000
    sweep = json.loads((tmp_path / "sweep.json").read_text())
    assert set(sweep) == {"joint", "per marker", "joint, principal components"}


def test_the_animation_driven_from_compressed_trajectories(speaker_dir, tmp_path):
    from facevis.io.session import load_session
    from facevis.pipeline.run import compress_run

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


def _small_markers(n=120, m=3, seed=2):
    t, y = _speaker_like(n=n, noise=0.02, seed=seed)
    return MarkerData(y[:, :m], tuple("abcd"[:m]), 60.0)


@pytest.fixture(scope="module")
def via_docs(tmp_path_factory):
    """The JSON of a small joint, per-marker and principal-component compression."""
    folder = tmp_path_factory.mktemp("via_docs")
    docs = {}
    for name, kw in (("joint", {}), ("per-marker", {"joint": False}), ("pcs", {"components": "auto"})):
        path = write_via_points(compress_markers(_small_markers(), tol=0.3, **kw), folder / f"{name}.json")
        docs[name] = json.loads(path.read_text())
    return docs


def _at(path, value=None, *, delete=False):
    """A change of the document: set (or delete) the entry at ``path`` (keys and indices)."""
    def change(d):
        node = d
        for key in path[:-1]:
            node = node[key]
        if delete:
            del node[path[-1]]
        else:
            node[path[-1]] = value
    return change


NAN = float("nan")


@pytest.mark.parametrize("which, change, message", [
    # NaN and infinities (JSON's NaN / Infinity literals)
    ("joint", _at(["tracks", 0, "positions_mm", 0, 1, 2], NAN), r"tracks\[0\]\.positions_mm\[0\]\[1\]\[2\]: "
                                                                 r"expected a finite number, got nan"),
    ("joint", _at(["tracks", 0, "times_s", 1], float("inf")), r"tracks\[0\]\.times_s\[1\]: expected a finite"),
    ("joint", _at(["rate_hz"], NAN), "rate_hz: expected a finite"),
    ("joint", _at(["start_time_s"], float("-inf")), "start_time_s: expected a finite"),
    ("pcs", _at(["tracks", 0, "scores", 0, 0], NAN), r"tracks\[0\]\.scores\[0\]\[0\]: expected a finite"),
    ("pcs", _at(["principal_components", "components", 0, 0, 0], NAN), "components.*expected a finite"),
    ("joint", _at(["tracks", 0, "positions_mm", 0, 0, 0], 1e300), r"beyond the 1e\+09 accepted"),
    # unknown names
    ("joint", _at(["model"], "cubic spline"), "model: unknown 'cubic spline'; expected 'minimum-jerk quintic"),
    ("joint", _at(["ends"], "free"), "ends: unknown 'free'"),
    ("joint", _at(["mode"], "sideways"), "mode: unknown 'sideways'"),
    ("joint", _at(["criterion"], "mean"), "criterion: unknown 'mean'"),
    ("joint", _at(["units"], "inch"), "units: unknown 'inch'"),
    ("joint", _at(["format"], "facevis-camera"), "not a via-point file"),
    ("joint", _at(["version"], 2), "version 2"),
    ("joint", _at(["version"], True), "version True"),
    # times: unsorted, repeated, too close, outside the recording
    ("joint", lambda d: d["tracks"][0]["times_s"].reverse(), r"times_s\[1\]: .* is before the time before it"),
    ("joint", lambda d: d["tracks"][0]["times_s"].__setitem__(1, d["tracks"][0]["times_s"][0]),
     r"times_s\[1\]: .* repeats the time before it"),
    ("joint", lambda d: d["tracks"][0]["times_s"].__setitem__(1, d["tracks"][0]["times_s"][0] + 1e-12),
     r"times_s\[1\]: .* within 1e-06 of a frame"),
    ("joint", lambda d: d["tracks"][0]["times_s"].__setitem__(-1, 99.0), "outside the recording"),
    ("per-marker", lambda d: d.update(start_time_s=10.0), "outside the recording"),
    # shapes
    ("joint", lambda d: d["tracks"][0]["positions_mm"].pop(), r"positions_mm: expected a list of \d+, got"),
    ("joint", lambda d: d["tracks"][0]["positions_mm"][0].pop(), r"positions_mm\[0\]: expected a list of 3"),
    ("joint", _at(["tracks", 0, "positions_mm", 0, 0], [1.0, 2.0]), r"positions_mm\[0\]\[0\]: expected a list of 3"),
    ("pcs", lambda d: d["principal_components"]["components"].pop(), r"components: expected a list of 8"),
    ("pcs", _at(["principal_components", "mean_mm"], [[0, 0, 0]]), r"mean_mm: expected a list of 3"),
    ("pcs", _at(["principal_components", "n"], 99), r"principal_components\.n: 99 is outside 1\.\.9"),
    # types
    ("joint", _at(["rate_hz"], "60"), "rate_hz: expected a number, got a string '60'"),
    ("joint", _at(["n_frames"], 120.0), "n_frames: expected a whole number"),
    ("joint", _at(["n_frames"], 10**12), "n_frames: .* is outside 1..86400000"),
    ("joint", _at(["markers"], "abc"), "markers: expected a list"),
    ("joint", _at(["markers", 0], 7), r"markers\[0\]: expected a string"),
    ("joint", _at(["tracks"], {}), "tracks: expected a list"),
    ("joint", _at(["tracks", 0], []), r"tracks\[0\]: expected an object"),
    ("joint", _at(["tracks", 0, "times_s"], None), r"times_s: expected a list, got null"),
    ("joint", _at(["tracks", 0, "times_s", 0], "0"), r"times_s\[0\]: expected a number"),
    ("joint", _at(["tracks", 0, "times_s", 0], True), r"times_s\[0\]: expected a number, got a boolean"),
    ("joint", _at(["refine"], "yes"), "refine: expected true or false"),
    ("joint", _at(["tolerance_mm"], -0.3), "tolerance_mm: expected a positive number"),
    ("joint", _at(["rate_hz"], 1e7), r"rate_hz: 1e\+07 is beyond"),
    ("joint", _at(["stats"], []), "stats: expected an object"),
    ("joint", _at(["stats", "ratio"], "big"), "stats.ratio: expected a number"),
    ("joint", _at(["gaps"], [1, 2]), "gaps: expected an object"),
    # missing keys
    *[("joint", _at([key], delete=True), f"{key}: missing")
      for key in ("model", "ends", "mode", "criterion", "tolerance_mm", "rate_hz", "start_time_s", "n_frames",
                  "markers", "tracks")],
    ("joint", _at(["tracks", 0, "positions_mm"], delete=True), r"tracks\[0\]\.positions_mm: missing"),
    ("pcs", _at(["tracks", 0, "scores"], delete=True), r"tracks\[0\]\.scores: missing"),
    ("pcs", _at(["principal_components", "mean_mm"], delete=True), "principal_components.mean_mm: missing"),
    # markers and tracks that do not add up
    ("joint", lambda d: d["markers"].append("a"), r"markers: repeated name\(s\) \['a'\]"),
    ("joint", lambda d: d["markers"].append("z"), r"tracks: marker\(s\) z belong to no track"),
    ("joint", _at(["tracks", 0, "markers", 0], "z"), "'z' is not among 'markers'"),
    ("per-marker", _at(["tracks", 1, "markers", 0], "a"), r"'a' is already in tracks\[0\]"),
    ("per-marker", _at(["mode"], "joint"), "mode 'joint' has one track"),
    ("joint", _at(["mode"], "per-marker"), "mode 'per-marker' has one marker per track"),
    ("pcs", _at(["mode"], "per-marker"), "principal_components: go with mode 'joint'"),
    ("joint", _at(["markers"], []), "markers: no markers"),
    ("joint", _at(["tracks"], []), "tracks: no tracks"),
    # gaps
    ("joint", _at(["gaps"], {"zz": [[0, 2]]}), "gaps.zz: a marker that is not among 'markers'"),
    ("joint", _at(["gaps"], {"a": [[0, 0]]}), r"gaps\.a\[0\]\[1\]: 0 is outside 1\.\.120"),
    ("joint", _at(["gaps"], {"a": [[110, 20]]}), r"gaps\.a\[0\]\[1\]: 20 is outside 1\.\.10"),
    ("joint", _at(["gaps"], {"a": [[-1, 2]]}), r"gaps\.a\[0\]\[0\]: -1 is outside"),
    ("joint", _at(["gaps"], {"a": [[1, 2, 3]]}), r"gaps\.a\[0\]: expected a list of 2"),
])
def test_damaged_via_files_name_the_file_and_field(via_docs, tmp_path, which, change, message):
    doc = copy.deepcopy(via_docs[which])
    change(doc)
    path = tmp_path / "v.json"
    path.write_text(json.dumps(doc))
    with pytest.raises(FileFormatError, match=message) as err:
        read_via_points(path)
    assert str(err.value).startswith(f"{path}: ") and "\n" not in str(err.value)


@pytest.mark.parametrize("content, message", [
    (b"", "not valid JSON"), (b"\xff\xfe\x00", "not UTF-8"), (b"[]", "not a via-point file"),
    (b"[" * 100_000 + b"]" * 100_000, "nested too deeply|not valid JSON"), (b"9" * 5000, "not valid JSON"),
])
def test_damaged_via_bytes_give_one_line(tmp_path, content, message):
    path = tmp_path / "v.json"
    path.write_bytes(content)
    with pytest.raises(FileFormatError, match=message):
        read_via_points(path)


def test_a_truncated_via_file_gives_one_line(via_docs, tmp_path):
    text = json.dumps(via_docs["joint"])
    path = tmp_path / "v.json"
    for cut in range(0, len(text), max(1, len(text) // 37)):
        path.write_text(text[:cut])
        with pytest.raises(FileFormatError, match="v.json: "):
            read_via_points(path)




def _mutated(data, doc):
    return mutated_json(data, doc, depth=6, numbers=True)


def test_property_damaged_via_json_is_valid_or_one_file_error(via_docs, tmp_path_factory):
    pytest.importorskip("hypothesis")
    from hypothesis import HealthCheck, given, settings
    from hypothesis import strategies as st

    folder = tmp_path_factory.mktemp("via_property")

    @settings(max_examples=40, deadline=None, derandomize=True,
              suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
    @given(data=st.data())
    def check(data):
        doc = via_docs[data.draw(st.sampled_from(sorted(via_docs)), label="file")]
        how = data.draw(st.sampled_from(["mutate", "mutate", "truncate", "flip"]), label="damage")
        text = json.dumps(doc).encode()
        if how == "mutate":
            content = json.dumps(_mutated(data, doc)).encode()
        elif how == "truncate":
            content = text[:data.draw(st.integers(0, len(text)), label="cut")]
        else:
            content = bytearray(text)
            for _ in range(data.draw(st.integers(1, 4), label="flips")):
                content[data.draw(st.integers(0, len(text) - 1), label="at")] = data.draw(st.integers(0, 255))
        path = folder / "via.json"
        path.write_bytes(bytes(content))
        try:
            via = read_via_points(path)
        except FileFormatError as exc:
            assert str(exc).startswith(f"{path}: ") and "\n" not in str(exc)
            return
        # a valid result reconstructs (at a rate that keeps it small)
        span = (via.n_frames - 1) / via.rate_hz
        rate = via.rate_hz if span * via.rate_hz <= 1000 else 1000 / span
        rec = via.reconstruct(rate, fill_gaps=bool(data.draw(st.booleans(), label="fill")))
        assert rec.n_frames >= 1 and rec.names == via.names

    check()


def test_writing_principal_components_with_a_marker_never_seen(tmp_path):
    """The mean of a marker never seen is null in the file (NaN once made the writer fail)."""
    m = _small_markers(m=3)
    y = np.array(m.positions)
    y[:, 2] = np.nan
    via = compress_markers(MarkerData(y, m.names, 60.0), tol=0.3, components="auto")
    again = read_via_points(write_via_points(via, tmp_path / "v.json"))
    assert np.isnan(again.mean[2]).all() and np.isnan(np.asarray(again.reconstruct().positions)[:, 2]).all()
    np.testing.assert_allclose(np.asarray(again.reconstruct().positions)[:, :2], np.asarray(
        via.reconstruct().positions)[:, :2])


# --------------------------------------------------------------------------------------------
# What a request may cost
# --------------------------------------------------------------------------------------------

def test_a_reconstruction_is_bounded_before_anything_is_allocated():
    via = compress_markers(_small_markers(), tol=0.5)
    for rate in (0.0, -1.0, 1e-3, float("nan"), float("inf"), 1e7, "x"):
        with pytest.raises(InputError, match=r"rate must be a number of Hz in 0\.01\.\.10000 \(or the recording's "
                                             r"60\)"):
            via.reconstruct(rate)
    via.n_frames = 50_000_000                                  # a long recording claimed by a file
    with pytest.raises(InputError, match=r"50,000,000 frames x 3 markers = 150,000,000 marker samples .* at most "
                                         r"10,000,000 marker samples"):
        via.reconstruct(60.0)
    assert via.frames_at(0.01) == 8334 and 8334 * 3 <= MAX_SAMPLES


@pytest.mark.parametrize("kw, message", [
    ({"tol": float("nan")}, "positive finite"), ({"tol": float("inf")}, "positive finite"), ({"tol": 0}, "positive"),
    ({"tol": "x"}, "a number of mm"), ({"components": 0}, r"1\.\.9"), ({"components": 10}, r"1\.\.9"),
    ({"components": True}, "components"), ({"criterion": "mean"}, "criterion"), ({"ends": "free"}, "end condition"),
])
def test_compress_refuses_bad_settings_before_any_work(kw, message):
    with pytest.raises(InputError, match=message):
        compress_markers(_small_markers(), **kw)


def _run(argv, capsys):
    try:
        code = main([str(a) for a in argv])
    except SystemExit as exc:  # argparse refusing an option
        code = exc.code
    return code, capsys.readouterr()


@pytest.fixture()
def small_trc(tmp_path):
    return write_markers(_small_markers(), tmp_path / "in" / "m.trc")


@pytest.mark.parametrize("argv, message", [
    (["--tol", "inf"], "argument --tol: 'inf' must be a positive finite number"),
    (["--tol", "nan"], "argument --tol: 'nan' must be a positive finite number"),
    (["--tol", "0"], "argument --tol"), (["--tol", "1e300"], "argument --tol: .* not a plausible tolerance"),
    (["--components", "0"], "argument --components"), (["--components", "1e9"], "argument --components"),
    (["--components", "10"], "--components 10: .* has 3 markers, so at most 9 components"),
])
def test_compress_command_refuses_absurd_options(small_trc, tmp_path, capsys, argv, message):
    code, io = _run(["compress", small_trc, "--out", tmp_path / "out", *argv], capsys)
    assert code == 2 and "Traceback" not in io.err and __import__("re").search(message, io.err), io.err
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("rate", ["1e7", "0", "-5", "1e-300", "0.001", "nan", "inf", "fast", "10000.5"])
def test_decompress_refuses_an_absurd_rate_at_the_parser(via_docs, tmp_path, capsys, rate):
    via = tmp_path / "v.json"
    via.write_text(json.dumps(via_docs["joint"]))
    code, io = _run(["decompress", via, "--rate", rate, "--out", tmp_path / "r.trc"], capsys)
    assert code == 2 and "argument --rate" in io.err and io.err.count("\n") == 1
    assert not (tmp_path / "r.trc").exists()


def test_decompress_says_what_an_output_would_cost_before_making_it(via_docs, tmp_path, capsys):
    doc = copy.deepcopy(via_docs["joint"])
    doc["n_frames"] = 5_000_000                                # 23 hours at 60 Hz: the via points still fit in
    via = tmp_path / "v.json"
    via.write_text(json.dumps(doc))
    code, io = _run(["decompress", via, "--rate", "1000", "--out", tmp_path / "r.trc"], capsys)
    assert code == 2 and io.err.count("\n") == 1, io.err
    assert "--rate 1000: " in io.err and "83,333,317 frames x 3 markers" in io.err and "10,000,000" in io.err
    assert not (tmp_path / "r.trc").exists()


def test_decompress_never_writes_over_its_input_or_into_a_folder(via_docs, tmp_path, capsys):
    via = tmp_path / "v.trc"                                   # a via-point file under a marker file's name
    via.write_text(json.dumps(via_docs["joint"]))
    before = via.read_bytes()
    afile = tmp_path / "afile"
    afile.write_text("keep")
    for out, message in ((via, "overwrite the input"), (tmp_path, "expected a marker file"),
                         (tmp_path / "x.json", "expected a marker file"), (tmp_path / "d.trc", "is a folder"),
                         (afile / "r.trc", "afile is a file, not a folder")):
        if out.name == "d.trc":
            out.mkdir()
        code, io = _run(["decompress", via, "--rate", "30", "--out", out], capsys)
        assert code == 2 and message in io.err and io.err.count("\n") == 1, (out, io.err)
    assert via.read_bytes() == before and afile.read_text() == "keep"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["afile", "d.trc", "v.trc"]
    code, io = _run(["decompress", via, "--rate", "30", "--out", tmp_path / "r.trc"], capsys)
    assert code == 0 and read_markers(tmp_path / "r.trc").n_frames == 60


# --------------------------------------------------------------------------------------------
# compress --out: never over an input, all the files or none
# --------------------------------------------------------------------------------------------

def test_compress_refuses_an_out_folder_that_holds_its_input_or_is_a_file(small_trc, tmp_path, capsys):
    before = small_trc.read_bytes()
    inside = small_trc.parent / "reconstructed.trc"
    os.link(small_trc, inside)                                 # the input, under an output's name
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    os.link(small_trc, elsewhere / "reconstructed.trc")        # a hard link of the input inside --out
    (tmp_path / "dirs").mkdir()
    (tmp_path / "dirs" / "via_points.json").mkdir()
    afile = tmp_path / "afile"
    afile.write_text("keep")
    cases = [(small_trc, small_trc.parent, "holds an input"), (inside, small_trc.parent, "holds an input"),
             (small_trc, elsewhere, "overwrite the input"), (small_trc, small_trc, "not a folder"),
             (small_trc, afile, "not a folder"), (small_trc, afile / "sub", "not a folder"),
             (small_trc, tmp_path / "dirs", "is a folder where the file via_points.json goes")]
    for markers, out, message in cases:
        code, io = _run(["compress", markers, "--out", out, "--no-figures"], capsys)
        assert code == 2 and message in io.err and io.err.count("\n") == 1, (out, io.err)
    assert small_trc.read_bytes() == before and afile.read_text() == "keep"
    assert sorted(p.name for p in small_trc.parent.iterdir()) == ["m.trc", "reconstructed.trc"]
    assert sorted(p.name for p in elsewhere.iterdir()) == ["reconstructed.trc"]


@pytest.mark.parametrize("existing", [False, True])
def test_a_failed_compress_leaves_no_half_written_folder(small_trc, tmp_path, capsys, monkeypatch, existing):
    import facevis.figures.viapoints

    out = tmp_path / "deep" / "out"
    if existing:
        out.mkdir(parents=True)
        (out / "via_points.json").write_text("old")
        (out / "notes.txt").write_text("mine")

    def fail(markers, via, folder, **kw):
        (folder / "sweep.png").write_bytes(b"half")
        raise FileFormatError(folder / "sweep.png", "the figure failed halfway")

    monkeypatch.setattr(facevis.figures.viapoints, "write_compression_figures", fail)
    code, io = _run(["compress", small_trc, "--out", out], capsys)
    assert code == 2 and "the figure failed halfway" in io.err
    if existing:
        assert sorted(p.name for p in out.iterdir()) == ["notes.txt", "via_points.json"]
        assert (out / "via_points.json").read_text() == "old"
    else:
        assert not (tmp_path / "deep").exists()
    monkeypatch.undo()
    code, io = _run(["compress", small_trc, "--out", out, "--no-figures"], capsys)
    assert code == 0 and read_via_points(out / "via_points.json").n_via > 0
    assert read_markers(out / "reconstructed.trc").n_frames == 120
    assert [p.name for p in out.iterdir() if p.name.startswith(".")] == []
