"""A session held against its reference: the reference-surface protocol, the evaluation, the error frames."""

from __future__ import annotations

import sys
import textwrap
from types import SimpleNamespace

import numpy as np
import pytest
import pyvista as pv

from facevis import FacevisError
from facevis.errors import InputError
from facevis.evaluation.fields import field_correlation
from facevis.evaluation.reference import (
    REFERENCE_PROTOCOL,
    SURFACE_FRAME_STEP,
    evaluate_solution,
    lip_gaps,
    load_reference,
    reference_error_frames,
    reference_vertex_error,
)
from facevis.io.session import load_session

# --------------------------------------------------------------------------------------------
# A tiny analytic reference: a sphere of radius 50 mm, turned and moved in the lab
# --------------------------------------------------------------------------------------------

RADIUS = 50.0
ANGLE = np.radians(30.0)
POSE_R = np.array([[np.cos(ANGLE), -np.sin(ANGLE), 0.0], [np.sin(ANGLE), np.cos(ANGLE), 0.0], [0.0, 0.0, 1.0]])
POSE_T = np.array([10.0, 20.0, 30.0])

SPHERE_MODULE = textwrap.dedent(f'''
    """A reference surface for the tests: a sphere of radius {RADIUS} mm, posed in the lab."""
    import numpy as np
    import pyvista as pv

    R = np.array({POSE_R.tolist()})
    T = np.array({POSE_T.tolist()})


    def lab_from_head(t):
        n = np.atleast_1d(np.asarray(t, dtype=float)).size
        return np.repeat(R[None], n, axis=0), np.repeat(T[None], n, axis=0)


    def reference_surface(t, frame="lab", resolution=1.0):
        n = int(round(360 / resolution))
        s = pv.Sphere(radius={RADIUS}, theta_resolution=n, phi_resolution=n)
        if frame == "lab":
            s.points = s.points @ R.T + T
        return s
''')


@pytest.fixture()
def sphere(tmp_path, monkeypatch):
    """The name of an importable module that gives the sphere as reference surface."""
    name = "facevis_test_sphere_reference"
    (tmp_path / f"{name}.py").write_text(SPHERE_MODULE)
    monkeypatch.syspath_prepend(str(tmp_path))
    yield name
    sys.modules.pop(name, None)


def _session(tmp_path, surface, *, lips=("UL", "LL"), phonemes=True):
    csv = None
    if phonemes:
        csv = tmp_path / "phonemes.csv"
        csv.write_text("phoneme,start_s,end_s\nsil,0.0,0.05\nb,0.05,0.12\na,0.12,0.2\n")
    return SimpleNamespace(manifest=tmp_path / "session.toml", truth_surface=surface, lip_markers=tuple(lips),
                           phonemes=csv)


def _directions(n=200, seed=3):
    d = np.random.default_rng(seed).normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return d[np.abs(d[:, 1]) < 0.6]          # away from the y axis, where the sign is defined


def test_the_protocol_on_an_analytic_sphere_gives_the_analytic_distance(sphere, tmp_path):
    ref = load_reference(_session(tmp_path, sphere))
    assert all(callable(getattr(ref, f)) for f in REFERENCE_PROTOCOL)
    d = _directions()
    radii = np.linspace(40.0, 60.0, len(d))
    head = d * radii[:, None]
    lab = head @ POSE_R.T + POSE_T
    got = reference_vertex_error(ref, lab, 0.5)
    np.testing.assert_allclose(got, np.abs(radii - RADIUS), atol=0.02)
    signed = reference_vertex_error(ref, lab, 0.5, signed=True)
    np.testing.assert_allclose(signed, radii - RADIUS, atol=0.02)     # positive outside the skin
    # the same surface handed in, in the head frame
    surface = ref.reference_surface(0.5, frame="head", resolution=2.0)
    np.testing.assert_allclose(reference_vertex_error(ref, lab, 0.5, surface=surface), got, atol=1e-9)
    with pytest.raises(InputError, match=r"points have shape \(3,\)"):
        reference_vertex_error(ref, [1.0, 2.0, 3.0], 0.5)


def _solved_sphere(n_frames=12):
    """Two basis shapes (spheres of 51 and 53 mm), blended half and half: a face 2 mm outside the reference."""
    base = pv.Sphere(radius=1.0, theta_resolution=40, phi_resolution=40)
    nodes = [int(np.argmin(np.linalg.norm(base.points - p, axis=1))) for p in ([0, 0.3, 1], [0, -0.3, 1], [1, 0, 0])]
    registered = {}
    for name, r in (("a", 51.0), ("b", 53.0)):
        m = base.copy(deep=True)
        m.points = np.asarray(base.points, dtype=np.float64) * r
        marker = -np.ones(m.n_points, dtype=np.int64)
        marker[nodes] = [0, 1, 2]
        m.point_data["marker"] = marker
        m.field_data["marker_names"] = np.array(["UL", "LL", "X"])
        registered[name] = m
    points = 0.5 * (registered["a"].points + registered["b"].points)
    times = np.arange(n_frames) / 60.0
    measured = np.repeat(points[nodes][None], n_frames, axis=0)
    closing = np.where(np.arange(n_frames) == 5, 0.5, 0.0)                       # frame 5 only (not sampled)
    measured[:, 1] += closing[:, None] * (points[nodes[0]] - points[nodes[1]])       # the lower lip rises
    head_motion = SimpleNamespace(markers=SimpleNamespace(times=times, positions=measured),
                                  valid=np.ones(n_frames, bool), R=np.repeat(POSE_R[None], n_frames, axis=0),
                                  t=np.repeat(POSE_T[None], n_frames, axis=0))
    weights = np.full((n_frames, 2), 0.5)
    gap = float(np.linalg.norm(points[nodes[0]] - points[nodes[1]]))
    return registered, weights, head_motion, ["UL", "LL", "X"], gap


def test_the_evaluation_on_the_sphere_measures_the_analytic_surface_distance_and_the_closure(sphere, tmp_path):
    registered, weights, hm, names, gap = _solved_sphere()
    e = evaluate_solution(_session(tmp_path, sphere), registered, weights, hm, names, correction_radius=20.0)
    for key in ("surface", "surface_corrected"):
        s = e[key]
        assert s["rms_mm"] == pytest.approx(2.0, abs=0.02) and s["max_mm"] == pytest.approx(2.0, abs=0.02)
        assert s["frame_step"] == SURFACE_FRAME_STEP and s["n_frames"] == 2
        assert [f["time_s"] for f in s["per_frame"]] == [0.0, pytest.approx(0.1)]
    assert e["correction_radius_mm"] == 20.0
    (c,) = e["closures"]                        # the one /b/: its frame of the smallest measured lip gap
    assert c["phoneme"] == "b" and c["time_s"] == pytest.approx(5 / 60)
    assert c["measured_gap_mm"] == pytest.approx(0.5 * gap) and c["blend_gap_mm"] == pytest.approx(gap)
    assert c["blend_difference_mm"] == pytest.approx(0.5 * gap)
    assert abs(c["corrected_difference_mm"]) < 1e-6 and np.isfinite(c["corrected_held_out_difference_mm"])
    assert e["closure_max_abs_difference_mm"]["blend"] == pytest.approx(0.5 * gap)


@pytest.mark.parametrize("lips, phonemes", [((), True), (("UL", "LL"), False), (("UL", "NOPE"), True)])
def test_without_lip_markers_or_phonemes_there_are_no_closures(sphere, tmp_path, lips, phonemes):
    registered, weights, hm, names, _ = _solved_sphere()
    e = evaluate_solution(_session(tmp_path, sphere, lips=lips, phonemes=phonemes), registered, weights, hm, names)
    assert e["closures"] == [] and set(e["closure_max_abs_difference_mm"].values()) == {None}
    assert e["surface"]["rms_mm"] == pytest.approx(2.0, abs=0.02)


def test_no_reference_surface_no_evaluation(tmp_path):
    session = _session(tmp_path, None)
    assert load_reference(session) is None
    registered, weights, hm, names, _ = _solved_sphere()
    with pytest.raises(InputError, match=r"names no reference surface \(\[truth\] surface\)"):
        evaluate_solution(session, registered, weights, hm, names)


@pytest.mark.parametrize("source, match", [(None, "no such module can be imported"),
                                           ("def reference_surface(t):\n    pass\n", "lacks lab_from_head"),
                                           ("lab_from_head = reference_surface = 3\n",
                                            "lacks reference_surface and lab_from_head"),
                                           ("raise RuntimeError('broken')\n", "fails to import.*broken")])
def test_a_module_that_is_no_reference_surface_is_named_with_the_manifest(tmp_path, monkeypatch, source, match):
    name = "facevis_test_not_a_reference"
    if source is not None:
        (tmp_path / f"{name}.py").write_text(source)
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.delitem(sys.modules, name, raising=False)
    session = _session(tmp_path, name)
    try:
        with pytest.raises(FacevisError, match=match) as err:
            load_reference(session)
    finally:
        sys.modules.pop(name, None)
    assert str(err.value).startswith(f"{session.manifest}: [truth] surface = '{name}'")


def test_lip_gaps_per_frame():
    pts = np.zeros((2, 3, 3))
    pts[:, 2] = [[0, 0, 3.0], [4.0, 0, 3.0]]
    np.testing.assert_allclose(lip_gaps(pts, 0, 2), [3.0, 5.0])


# --------------------------------------------------------------------------------------------
# The digital speaker, whose reference is facevis.speaker.truth
# --------------------------------------------------------------------------------------------

def test_the_digital_speaker_names_its_truth_module(speaker_dir):
    import facevis.speaker.truth

    assert load_reference(load_session(speaker_dir)) is facevis.speaker.truth


def test_true_markers_lie_on_the_true_surface():
    import facevis.speaker.truth as ref

    for t in (0.0, 1.17, 3.2):
        d = reference_vertex_error(ref, ref.true_markers([t], frame="lab")[0], t)
        assert np.max(d) < 0.1
    shifted = reference_vertex_error(ref, ref.true_markers([1.17], frame="lab")[0] + [0.0, -3.0, 0.0], 1.17,
                                     signed=True)
    assert np.median(shifted) > 1.0  # moved toward the camera (-y, in front of the face): outside the skin


@pytest.fixture(scope="module")
def speaker_solve(speaker_dir, tmp_path_factory):
    from facevis.fit.stage import fit_session
    from facevis.kinematics.solve import solve_session

    out = tmp_path_factory.mktemp("reference")
    session = load_session(speaker_dir)
    fit_session(session, out, crosscheck=False, show_progress=False)
    # the paper's procedure: its errors are the large, structured ones the error fields are there to show
    solve_session(session, out, time_series=False, show_progress=False, method="lstsq", registration="lstsq",
                  prior_sd=None, offsets=False, robust=False)
    return out


@pytest.fixture(scope="module")
def speaker_frames(speaker_dir, speaker_solve):
    return reference_error_frames(load_session(speaker_dir), speaker_solve / "solve")


def test_on_the_digital_speaker_the_estimate_follows_the_true_error(speaker_frames):
    est = np.array([f["estimate"] for f in speaker_frames])
    held = np.array([f["held_out"] for f in speaker_frames])
    truth = np.array([f["truth"] for f in speaker_frames])
    assert len(speaker_frames) == 50 and np.isfinite(truth).all()
    r = field_correlation(est, truth)
    r_held = field_correlation(held, truth)
    # pooled over 50 frames (every 6th), radius 20 mm: Pearson 0.62 both, Spearman 0.42 / 0.41
    assert r["pearson"] > 0.5 and r_held["pearson"] > 0.5
    assert r["spearman"] > 0.3 and r_held["spearman"] > 0.3
    # the held-out residuals are the larger, honest ones
    assert np.nanmean(held) > np.nanmean(est)
    for f in speaker_frames:   # exact at the synthesized marker nodes
        nodes = np.asarray(f["mesh"].point_data["marker"]) >= 0
        assert nodes.sum() >= len(f["names"])
        assert np.all(np.isfinite(f["estimate"][nodes]))


def test_a_session_without_a_reference_surface_is_solved_without_a_truth_section(session_copy, speaker_solve,
                                                                                 tmp_path):
    from facevis.kinematics.solve import solve_session
    from facevis.pipeline.validate import check_session

    session_copy.edit('surface = "facevis.speaker.truth"  # the module that rebuilds the true surface at any time\n',
                      "")
    session = load_session(session_copy.path)
    assert session.truth_surface is None and load_reference(session) is None
    check_session(session, stages=("solve",))
    report = solve_session(session, tmp_path, fit_dir=speaker_solve / "fit", time_series=False,
                           evaluate=evaluate_solution, show_progress=False)
    assert report["truth"] is None and report["truth_note"] is None
    with pytest.raises(InputError, match="names no reference surface"):
        reference_error_frames(session, tmp_path / "solve", frames=[0])


def test_a_missing_reference_module_fails_before_the_first_stage(session_copy, tmp_path, capsys):
    from facevis_apps.cli import main

    session_copy.edit('surface = "facevis.speaker.truth"', 'surface = "no_such_reference_module"')
    for command in ("run", "solve"):
        out = tmp_path / command
        assert main([command, str(session_copy.path), "--out", str(out)]) != 0
        err = capsys.readouterr().err
        assert "session.toml" in err and "[truth] surface = 'no_such_reference_module'" in err
        assert not out.exists()


def test_error_frames_of_another_recording_or_an_unsolved_frame_are_refused(speaker_dir, speaker_solve):
    session = load_session(speaker_dir)
    with pytest.raises(InputError, match="is not a solved frame"):
        reference_error_frames(session, speaker_solve / "solve", frames=[10_000])
    with pytest.raises(InputError, match="unknown distance"):
        reference_error_frames(session, speaker_solve / "solve", frames=[0], distance="manhattan")
