"""Generalized fitting on the digital speaker: targets, exactness, pipeline behaviour, bad input."""

from __future__ import annotations

import json

import numpy as np
import pytest

from facevis import CylindricalScan, FacevisError
from facevis.fit.filters import FeatureMorphFilter
from facevis.fit.generic import read_generic
from facevis.fit.marks import Marks, match_marks, read_marks, write_marks
from facevis.fit.morph import flipped_triangles
from facevis.fit.stage import fit_generic_mesh
from facevis.io.session import load_session


@pytest.fixture(scope="module")
def session(speaker_dir):
    return load_session(speaker_dir)


@pytest.fixture(scope="module")
def generic(session):
    return read_generic(session.generic_mesh, session.generic_contours)


@pytest.fixture(scope="module")
def fits(session, generic):
    return {name: fit_generic_mesh(session.read_scan(name), session.scans[name].marks, generic=generic)
            for name in session.shapes}


def _generic_marks(generic, transform=lambda th: th):
    """Marks that put every feature where the generic mesh has it (after ``transform``)."""
    pts = transform(np.asarray(generic.mesh.points)[:, :2])
    contours = {k: pts[list(nodes)] for k, (nodes, _closed) in generic.contours.contours.items()}
    markers = {k: pts[i] for k, i in generic.contours.markers.items()}
    return Marks(contours=contours, markers=markers, scan="generic")


def test_shipped_marks_match_the_generic_contours(session, generic):
    for name in session.shapes:
        corr = match_marks(generic.contours, read_marks(session.scans[name].marks))
        assert len(corr.nodes) == int((generic.mesh.point_data["feature_id"] >= 0).sum())
        assert len(corr.points) == 18


def test_every_basis_mesh_has_the_generic_topology_and_no_flips(fits, generic):
    faces = generic.mesh.regular_faces
    for name, f in fits.items():
        np.testing.assert_array_equal(f.regular_faces, faces)
        th = np.column_stack([f.point_data["theta"] * 90.0, f.point_data["height"]])
        assert not flipped_triangles(th, faces).any(), name
        for key in ("feature_id", "marker", "radius", "in_void", "rgb"):
            assert key in f.point_data, key
        assert list(f.field_data["marker_names"]) == list(generic.mesh.field_data["marker_names"])
        tc = np.asarray(f.active_texture_coordinates)
        assert tc.min() >= 0.0 and tc.max() <= 1.0


def test_feature_nodes_sit_exactly_on_their_marks(session, fits, generic):
    for name, f in fits.items():
        corr = match_marks(generic.contours, read_marks(session.scans[name].marks))
        th = np.column_stack([f.point_data["theta"], f.point_data["height"]])
        np.testing.assert_array_equal(th[corr.nodes], corr.target)


def test_marker_nodes_are_within_target_of_the_true_markers(session, fits):
    truth = json.loads((session.truth / "scans.json").read_text())
    errs = []
    for name, f in fits.items():
        names = list(f.field_data["marker_names"])
        for i in np.nonzero(f.point_data["marker"] >= 0)[0]:
            true = truth[name]["markers"][names[f.point_data["marker"][i]]]["xyz"]
            errs.append(np.linalg.norm(f.points[i] - true))
    rms = float(np.sqrt(np.mean(np.square(errs))))
    assert rms <= 1.0, rms  # issue 3 target


@pytest.mark.parametrize("method", ["beier-neely", "tps"])
def test_identity_marks_leave_the_generic_mesh_in_place(generic, method):
    morph = FeatureMorphFilter()
    morph.SetInputDataObject(0, generic.mesh)
    morph.SetContours(generic.contours)
    morph.SetMarks(_generic_marks(generic))
    morph.SetMethod(method)
    morph.update()
    import pyvista as pv

    out = pv.wrap(morph.GetOutputDataObject(0))
    np.testing.assert_allclose(out.points, generic.mesh.points, atol=1e-9)


@pytest.mark.parametrize("method", ["beier-neely", "tps"])
def test_known_translation_rotation_and_scale_of_the_marks_are_recovered(generic, method):
    import pyvista as pv

    centre = np.array([np.pi, 0.0])
    scale = np.array([90.0, 1.0])
    angle, k, shift = 0.1, 1.08, np.array([0.05, 3.0])
    c, s = np.cos(angle), np.sin(angle)
    R = k * np.array([[c, -s], [s, c]])

    def transform(th):  # a similarity in millimetres of the (theta*90, height) plane
        return ((th - centre) * scale @ R.T) / scale + centre + shift

    morph = FeatureMorphFilter()
    morph.SetInputDataObject(0, generic.mesh)
    morph.SetContours(generic.contours)
    morph.SetMarks(_generic_marks(generic, transform))
    morph.SetMethod(method)
    morph.update()
    out = pv.wrap(morph.GetOutputDataObject(0))
    np.testing.assert_allclose(np.asarray(out.points)[:, :2], transform(np.asarray(generic.mesh.points)[:, :2]),
                               atol=1e-8)


def test_pipeline_reexecutes_when_a_mark_changes_and_only_then(generic):
    import pyvista as pv

    morph = FeatureMorphFilter()
    morph.SetInputDataObject(0, generic.mesh)
    morph.SetContours(generic.contours)
    marks = _generic_marks(generic)
    morph.SetMarks(marks)
    morph.update()
    t0 = morph.GetMTime()
    before = np.array(pv.wrap(morph.GetOutputDataObject(0)).points)
    morph.SetMarks(_generic_marks(generic))  # equal marks: nothing to do
    assert morph.GetMTime() == t0
    node = generic.contours.contours["eye_right"][0][3]
    moved = marks.moved(contour="eye_right", index=3, to=marks.contours["eye_right"][3] + [0.01, 1.0])
    morph.SetMarks(moved)
    assert morph.GetMTime() > t0
    morph.update()
    after = np.asarray(pv.wrap(morph.GetOutputDataObject(0)).points)
    np.testing.assert_allclose(after[node, :2], moved.contours["eye_right"][3])
    assert np.abs(after - before).max() > 0.5


def test_fitting_never_modifies_its_inputs(session, generic):
    scan = session.read_scan("a")
    radius = scan.radius.copy()
    pts = np.array(generic.mesh.points)
    marks = read_marks(session.scans["a"].marks)
    contour = marks.contours["jaw"].copy()
    fit_generic_mesh(scan, marks, generic=generic)
    np.testing.assert_array_equal(scan.radius, radius)
    np.testing.assert_array_equal(generic.mesh.points, pts)
    np.testing.assert_array_equal(marks.contours["jaw"], contour)


def test_marks_that_do_not_match_the_generic_contours(session, generic, tmp_path):
    marks = read_marks(session.scans["a"].marks)
    short = Marks(contours={**marks.contours, "eye_left": marks.contours["eye_left"][:-1]}, markers=marks.markers,
                  source=str(tmp_path / "bad.json"))
    with pytest.raises(FacevisError, match="eye_left.* 11 points.* 12"):
        fit_generic_mesh(session.read_scan("a"), short, generic=generic)
    missing = Marks(contours={k: v for k, v in marks.contours.items() if k != "jaw"}, markers=marks.markers)
    with pytest.raises(FacevisError, match="missing \\['jaw'\\]"):
        fit_generic_mesh(session.read_scan("a"), missing, generic=generic)
    corner = marks.moved(contour="lips_inner_upper", index=0, to=marks.contours["lips_inner_upper"][0] + 0.01)
    with pytest.raises(FacevisError, match="another contour marks it"):
        fit_generic_mesh(session.read_scan("a"), corner, generic=generic)


def test_marks_outside_the_scan_are_refused(session, generic):
    marks = read_marks(session.scans["a"].marks)
    # all marks turned 86 degrees: on the side of the head, where the face-region cut left no samples
    off = Marks(contours={k: v + [1.5, 0.0] for k, v in marks.contours.items()},
                markers={k: v + [1.5, 0.0] for k, v in marks.markers.items()})
    with pytest.raises(FacevisError, match="the mark of .* from the nearest valid sample: outside the scan"):
        fit_generic_mesh(session.read_scan("a"), off, generic=generic)


def test_a_scan_without_valid_samples_under_the_face_is_refused(session, generic):
    scan = session.read_scan("a")
    empty = CylindricalScan(radius=np.where(np.abs(scan.theta - np.pi)[:, None] > 1.2, scan.radius, np.nan),
                            lgincr=scan.lgincr, ltincr=scan.ltincr, name="empty")
    with pytest.raises(FacevisError, match="outside the scan|no valid samples under the face"):
        fit_generic_mesh(empty, session.scans["a"].marks, generic=generic)


def test_marks_round_trip(session, tmp_path):
    marks = read_marks(session.scans["o"].marks)
    back = read_marks(write_marks(marks, tmp_path / "o.json"))
    for k in marks.contours:
        np.testing.assert_array_equal(back.contours[k], marks.contours[k])
    for k in marks.markers:
        np.testing.assert_array_equal(back.markers[k], marks.markers[k])


@pytest.mark.parametrize("text, message", [
    ("{not json", "not valid JSON"),
    ('{"a": ' + "9" * 5000 + "}", "not valid JSON"),             # an integer of more digits than int() takes
    ('{"format": "something-else"}', "not a feature-marks file"),
    ('{"format": "facevis-feature-marks", "contours": {"jaw": [[1, "x"]]}}', "jaw"),
])
def test_damaged_marks_files_name_the_file(tmp_path, text, message):
    p = tmp_path / "m.json"
    p.write_text(text)
    with pytest.raises(FacevisError, match=message) as err:
        read_marks(p)
    assert "m.json" in str(err.value)


def test_a_refined_generic_mesh_fits_without_folds_and_agrees_with_the_coarse_fit(session, generic, fits):
    from facevis.fit.generic import refine_generic

    fine = refine_generic(generic, max_edge_mm=2.0)
    assert fine.mesh.n_points > 5 * generic.mesh.n_points
    n0 = generic.mesh.n_points
    np.testing.assert_array_equal(fine.mesh.points[:n0], generic.mesh.points)
    f = fit_generic_mesh(session.read_scan("open"), session.scans["open"].marks, generic=fine)
    th = np.column_stack([f.point_data["theta"] * 90.0, f.point_data["height"]])
    assert not flipped_triangles(th, fine.mesh.regular_faces).any()
    coarse = fits["open"]
    np.testing.assert_allclose(th[:n0] / [90.0, 1.0], np.column_stack([coarse.point_data["theta"],
                                                                       coarse.point_data["height"]]), atol=1e-12)
