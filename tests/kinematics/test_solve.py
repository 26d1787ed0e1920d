"""The solve stage on the digital speaker: targets, files, --markers, and bad input."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
import pyvista as pv

from facevis import FacevisError
from facevis.evaluation.reference import evaluate_solution
from facevis.io.markers import MarkerData, read_markers, write_markers
from facevis.io.session import load_session
from facevis.io.tables import read_weights_csv
from facevis.kinematics.solve import solve_session
from facevis_apps.cli import main


@pytest.fixture(scope="module")
def solved(speaker_dir, tmp_path_factory):
    out = tmp_path_factory.mktemp("solve")
    assert main(["solve", str(speaker_dir), "--out", str(out)]) == 0
    return out, json.loads((out / "solve" / "report.json").read_text())


def test_solve_writes_its_files_and_runs_the_fit_first(solved, speaker_dir):
    out, report = solved
    session = load_session(speaker_dir)
    assert all((out / "fit" / f"{s}.vtp").is_file() for s in session.shapes)
    # the fit ran here, so its figures are drawn as 'facevis fit' draws them (the fit stage itself renders nothing)
    assert (out / "fit" / "heatmaps.png").stat().st_size > 10_000 and (out / "fit" / "histogram.png").is_file()
    times, weights, names = read_weights_csv(out / "solve" / "weights.csv")
    assert names == session.shapes and weights.shape == (300, 8)
    np.testing.assert_allclose(times, np.arange(300) / 60.0, atol=1e-9)
    head = read_markers(out / "solve" / "markers_head.trc")
    assert head.names == session.face_markers
    for s in session.shapes:
        m = pv.read(out / "solve" / "basis" / f"{s}.vtp")
        for key in ("feature_id", "marker"):
            assert key in m.point_data
        assert "marker_names" in m.field_data and m.active_texture_coordinates is not None
    reader = pv.get_reader(str(out / "solve" / "face.pvd"))
    assert len(reader.time_values) == 300
    for key in ("method", "condition_number", "marker_rms_mm", "marker_rms_per_marker_mm", "marker_rms_per_frame_mm",
                "held_out", "excluded_markers", "registration"):
        assert key in report
    # the joint solve uses every marker, with its robust weight; the session's list is an option
    assert report["registration_method"] == "joint" and report["excluded_markers"] == []
    assert set(report["registration"]["marker_weights"]) == set(session.face_markers)
    listed = solve_session(session, out / "listed", fit_dir=out / "fit", time_series=False, use_exclusions=True)
    assert listed["excluded_markers"] == list(session.registration_exclude)
    paper = solve_session(session, out / "paper", fit_dir=out / "fit", time_series=False, method="lstsq",
                          registration="lstsq", prior_sd=None, offsets=False, robust=False)
    assert paper["excluded_markers"] == list(session.registration_exclude)


def test_targets_on_the_digital_speaker(solved):
    _, report = solved
    assert report["held_out"]["rms"] <= 0.6  # issue 14: held-out marker RMS (the paper's procedure: 0.87)
    assert report["truth"]["surface"]["rms_mm"] <= 0.5  # synthesized face against the true surface (paper: 0.70)
    reg = report["truth"]["registration"]
    assert reg["rotation_error_deg_max"] < 0.5    # every scan registered within half a degree (paper: up to 5.9)
    floor = reg["floor"]
    # the floors: the fitted marker nodes, truly registered, allow 0.59 mm held-out; the true markers 0.25 mm.
    # The calibration of the nodes (each slid along its scan's surface) takes the solve below the first.
    assert floor["true_basis"]["held_out_rms_mm"] < report["held_out"]["rms"] < floor["fitted_nodes"]["held_out_rms_mm"]
    assert report["held_out"]["rms"] <= floor["true_basis"]["held_out_rms_mm"] + 0.15
    worst = report["truth"]["closure_max_abs_difference_mm"]
    assert len(report["truth"]["closures"]) == 2  # /b/ in obaasan, /m/ in dekakemashita
    # the plain blend meets the lip gap at the closures (the paper's procedure misses it by 2.6 mm; with the
    # fitted nodes truly registered 2.8 mm; with the true markers 0.04 mm)
    assert worst["blend"] <= 0.5 and floor["fitted_nodes"]["lip_gap_max_abs_difference_mm"] > 2.0
    assert worst["corrected_held_out"] <= 0.5
    assert report["flagged_markers"] == {}


def _synthetic_recording(result, session, weights, *, noise=0.0, seed=0):
    """The session's recording with its face markers replaced by the registered basis blended with ``weights``."""
    from facevis.kinematics.rigid import apply_rigid

    rec = read_markers(session.markers)
    head = np.einsum("fs,smc->fmc", weights, result.basis_markers)
    lab = np.stack([apply_rigid(result.R[f], result.t[f], head[f]) for f in range(len(head))])
    lab += np.random.default_rng(seed).normal(scale=noise, size=lab.shape) if noise else 0.0
    pos = np.array(rec.positions)
    for i, name in enumerate(result.names):
        pos[:, rec.names.index(name)] = lab[:, i]
    return MarkerData(pos, rec.names, rec.rate_hz, rec.start_time_s)


def test_known_weights_come_back(solved, speaker_dir, tmp_path):
    """Markers made from the registered basis with known weights, the recording's head motion: solved back."""
    from facevis.kinematics.solve import read_solve

    out, _ = solved
    session = load_session(speaker_dir)
    result = read_solve(out / "solve")
    known = np.array(result.weights)
    rest = slice(0, 40)
    known[rest] = np.eye(len(session.shapes))[0]          # at rest: neutral
    errors = {}
    for noise in (0.0, 0.1):
        path = write_markers(_synthetic_recording(result, session, known, noise=noise), tmp_path / f"k{noise}.trc")
        solve_session(session, tmp_path / f"o{noise}", markers=path, fit_dir=out / "fit", time_series=False)
        _, weights, _ = read_weights_csv(tmp_path / f"o{noise}" / "solve" / "weights.csv")
        errors[noise] = weights - known
        if noise == 0.0:
            assert np.abs(errors[noise]).max() < 1e-3
        else:
            assert np.sqrt(np.mean(errors[noise] ** 2)) < 0.05
            assert abs(weights[rest, 0].mean() - 1.0) <= 0.05


@pytest.mark.parametrize("calibrated", [True, False])
def test_one_marker_far_from_its_node_is_flagged_and_the_others_keep_their_accuracy(solved, speaker_dir, calibrated):
    """A marker that sits 8 mm from its node on every scan (moved after the scans): flagged, nothing spreads."""
    from facevis.fit.stage import read_fitted_meshes
    from facevis.kinematics.solve import read_solve, solve_recording

    out, _ = solved
    session = load_session(speaker_dir)
    fits = read_fitted_meshes(out / "fit", session.shapes)
    result = read_solve(out / "solve")
    rec = read_markers(session.markers)
    name = "CMR"
    pos = np.array(rec.positions)
    j = rec.names.index(name)
    pos[:, j] += np.einsum("fij,j->fi", np.nan_to_num(result.R), [0.0, 6.0, 5.3])     # 8 mm in the head frame
    moved = MarkerData(pos, rec.names, rec.rate_hz, rec.start_time_s)
    options = {} if calibrated else {"offsets": False, "nodes": False}
    clean = solve_recording(session, fits, rec, **options)
    bad = solve_recording(session, fits, moved, **options)
    flags = bad["markers"]["flagged"]
    assert list(flags) == [name] and flags[name] == (["offset"] if calibrated else ["unfit"])
    others = [i for i, n in enumerate(session.face_markers) if n != name]
    held = [np.sqrt(np.nanmean(s["held"][:, others] ** 2)) for s in (clean, bad)]
    assert held[1] < 1.05 * held[0]
    assert np.sqrt(np.nanmean((bad["weights"] - clean["weights"]) ** 2)) < 0.05


def test_rotating_and_moving_the_lab_changes_no_weight(solved, speaker_dir):
    """The whole lab turned and shifted (no up/front in the manifest): the solver's weights agree to 1e-9."""
    from scipy.spatial.transform import Rotation

    from facevis.fit.stage import read_fitted_meshes
    from facevis.kinematics.solve import solve_recording

    out, _ = solved
    session = load_session(speaker_dir)
    fits = read_fitted_meshes(out / "fit", session.shapes)
    rec = read_markers(session.markers)
    R = Rotation.from_euler("xyz", [-90, 35, 8], degrees=True).as_matrix()
    moved = MarkerData(np.asarray(rec.positions) @ R.T + [-800.0, 300.0, 2000.0], rec.names, rec.rate_hz,
                       rec.start_time_s)
    a = solve_recording(session, fits, rec)
    b = solve_recording(session, fits, moved)
    assert np.nanmax(np.abs(a["weights"] - b["weights"])) < 1e-9
    assert abs(a["rms"] - b["rms"]) < 1e-9 and np.nanmax(np.abs(a["held"] - b["held"])) < 1e-7  # mm


def test_registered_basis_shapes_are_in_the_head_frame(solved, speaker_dir):
    out, _ = solved
    session = load_session(speaker_dir)
    head = read_markers(out / "solve" / "markers_head.trc")
    mean = np.nanmean(head.positions, axis=0)
    m = pv.read(out / "solve" / "basis" / "neutral.vtp")
    names = list(m.field_data["marker_names"])
    cheek = [i for i, n in enumerate(session.face_markers) if n.startswith("CU")]
    for i in cheek:
        node = int(np.nonzero(m.point_data["marker"] == names.index(session.face_markers[i]))[0][0])
        assert np.linalg.norm(m.points[node] - mean[i]) < 2.0


def test_other_marker_file_with_the_same_names(solved, speaker_dir, tmp_path):
    out, _ = solved
    csv = tmp_path / "markers.csv"
    write_markers(read_markers(speaker_dir / "recording" / "markers.trc"), csv)
    report = solve_session(load_session(speaker_dir), out, markers=csv, time_series=False)
    assert report["markers_file"] == str(csv) and report["held_out"]["rms"] <= 1.5


def test_marker_names_that_do_not_match_the_session(solved, speaker_dir, tmp_path):
    out, _ = solved
    rec = read_markers(speaker_dir / "recording" / "markers.c3d")
    renamed = MarkerData(positions=rec.positions, names=tuple(n.lower() for n in rec.names), rate_hz=rec.rate_hz)
    path = write_markers(renamed, tmp_path / "other.trc")
    with pytest.raises(FacevisError, match="other.trc: markers .* are not in the file"):
        solve_session(load_session(speaker_dir), out, markers=path, time_series=False)


def test_every_marker_missing(solved, speaker_dir, tmp_path):
    out, _ = solved
    rec = read_markers(speaker_dir / "recording" / "markers.c3d")
    gone = MarkerData(positions=np.full_like(rec.positions, np.nan), names=rec.names, rate_hz=rec.rate_hz)
    path = write_markers(gone, tmp_path / "gone.csv")
    with pytest.raises(FacevisError, match="gone.csv"):
        solve_session(load_session(speaker_dir), out, markers=path, time_series=False)


def test_a_basis_mesh_of_another_topology(solved, speaker_dir, tmp_path):
    out, _ = solved
    bad = tmp_path / "out"
    shutil.copytree(out / "fit", bad / "fit")
    m = pv.read(bad / "fit" / "o.vtp")
    m.extract_cells(np.arange(m.n_cells - 10)).extract_surface(algorithm="dataset_surface").save(bad / "fit" / "o.vtp")
    with pytest.raises(FacevisError, match="o.vtp: basis mesh of another topology"):
        solve_session(load_session(speaker_dir), bad, time_series=False)


def test_too_few_face_markers_in_the_session(solved, speaker_dir, tmp_path):
    out, _ = solved
    root = tmp_path / "s"
    root.mkdir()
    for sub in ("scans", "marks", "generic", "recording", "truth"):
        (root / sub).symlink_to(speaker_dir / sub)
    text = (speaker_dir / "session.toml").read_text()
    start = text.index("face = [")
    end = text.index("\n", text.index("registration_exclude"))
    markers = 'face = ["ULC", "LLC"]\nhead = ["HFC", "HFR", "HFL", "HTR", "HTL"]\nregistration_exclude = []'
    text = text[:start] + markers + text[end:]
    (root / "session.toml").write_text(text)
    with pytest.raises(FacevisError, match="at least 3 face markers"):
        solve_session(load_session(root), out, time_series=False)


def test_the_solve_saves_its_held_out_errors_and_read_solve_gives_them_back(solved, speaker_dir, tmp_path):
    from facevis.kinematics.solve import read_solve
    from facevis.kinematics.weights import held_out_errors

    out, _ = solved
    joint = read_solve(out / "solve")
    assert np.sqrt(np.nanmean(joint.held_out ** 2)) == pytest.approx(joint.report["held_out"]["rms"], rel=1e-6)
    offsets = joint.report["calibration"]["offsets_mm"]
    np.testing.assert_allclose(joint.offsets, [offsets[n] for n in joint.names])
    np.testing.assert_allclose(joint.synthesized_markers() - joint.offsets,
                               np.einsum("fs,smc->fmc", joint.weights, joint.basis_markers + joint.node_offsets),
                               atol=1e-9)
    assert np.abs(joint.node_offsets).max() > 0.05          # the nodes were calibrated
    # the paper's procedure: its held-out errors solved again from the files
    solve_session(load_session(speaker_dir), tmp_path, fit_dir=out / "fit", time_series=False, method="lstsq",
                  registration="lstsq", prior_sd=None, offsets=False, robust=False)
    result = read_solve(tmp_path / "solve")
    report = result.report
    st = report["settings"]
    again = held_out_errors(result.basis_markers, result.markers.positions, method=st["method"], ridge=st["ridge"],
                            smooth=st["smooth"], smooth_order=st["smooth_order"], rate_hz=st["rate_hz"])
    # the same numbers: what the CSV keeps (%.9g) and what solving again from the written inputs allows (markers
    # to 1e-6 mm in the TRC, basis points as float32 in the VTP: a few 1e-6 mm at 100 mm)
    np.testing.assert_allclose(result.held_out, again, rtol=1e-8, atol=2e-5)
    assert result.names == load_session(speaker_dir).face_markers
    rms = np.sqrt(np.nanmean(result.held_out ** 2))
    assert rms == pytest.approx(report["held_out"]["rms"], rel=1e-6)


@pytest.mark.parametrize("name, damage, match", [
    ("report.json", "{broken", "not valid JSON"),
    ("report.json", "[1, 2]", "not the report of a solve"),
    ("head_pose.csv", "time_s,rx,ry,rz,tx_mm,ty_mm,tz_mm\n0,1,2\n", "line 2"),
    ("held_out.csv", None, "missing from the solve folder"),
    ("weights.csv", "time_s,neutral\n0,x\n", "not a number"),
])
def test_read_solve_names_the_damaged_file(solved, tmp_path, name, damage, match):
    from facevis.kinematics.solve import read_solve

    out, _ = solved
    copy = tmp_path / "solve"
    shutil.copytree(out / "solve", copy)
    if damage is None:
        (copy / name).unlink()
    else:
        (copy / name).write_text(damage)
    with pytest.raises(FacevisError, match=match) as err:
        read_solve(copy)
    assert str(err.value).startswith(str(copy / name))


def test_read_solve_catches_files_of_different_solves(solved, tmp_path):
    from facevis.kinematics.solve import read_solve

    out, _ = solved
    copy = tmp_path / "solve"
    shutil.copytree(out / "solve", copy)
    lines = (copy / "head_pose.csv").read_text().splitlines()
    (copy / "head_pose.csv").write_text("\n".join(lines[:-5]) + "\n")
    with pytest.raises(FacevisError, match="head_pose.csv: 295 frames, but weights.csv has 300"):
        read_solve(copy)


def test_another_recording_is_not_evaluated_against_the_session_truth(solved, speaker_dir, tmp_path):
    out, _ = solved
    rec = read_markers(speaker_dir / "recording" / "markers.trc")
    other = write_markers(MarkerData(rec.positions[:120], rec.names, rec.rate_hz), tmp_path / "short.trc")
    report = solve_session(load_session(speaker_dir), tmp_path / "o", markers=other, fit_dir=out / "fit",
                           time_series=False, evaluate=evaluate_solution)
    assert report["truth"] is None and "short.trc" in report["truth_note"]
    # the same recording in its other format is the truth's (the manifest lists both)
    same = solve_session(load_session(speaker_dir), tmp_path / "o2", markers=speaker_dir / "recording" / "markers.trc",
                         fit_dir=out / "fit", time_series=False, evaluate=evaluate_solution)
    assert same["truth"] is not None and same["truth_note"] is None


def test_the_solve_stage_evaluates_only_through_the_evaluation_it_is_given(solved, speaker_dir, tmp_path):
    """The evaluation is a layer above the solve: without ``evaluate`` nothing is held against the truth."""
    out, _ = solved
    session = load_session(speaker_dir)
    plain = solve_session(session, tmp_path / "o", fit_dir=out / "fit", time_series=False)
    assert plain["truth"] is None and plain["truth_note"] is None
    calls = []

    def evaluate(session_, registered, weights, head_motion, face_names, **kw):
        calls.append((list(registered), np.shape(weights), list(face_names), sorted(kw)))
        return {"checked": True}

    report = solve_session(session, tmp_path / "o2", fit_dir=out / "fit", time_series=False, evaluate=evaluate)
    assert report["truth"] == {"checked": True}
    assert calls == [(list(session.shapes), (300, 8), list(session.face_markers),
                      ["correction_radius", "fits", "node_offsets", "offsets", "show_progress"])]
    assert json.loads((tmp_path / "o2" / "solve" / "report.json").read_text())["truth"] == {"checked": True}
