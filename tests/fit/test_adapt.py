"""The generic mesh adapted to a session's own markers (facevis.fit.adapt), on the digital speaker's truth."""

from __future__ import annotations

import json

import numpy as np
import pytest

from facevis.errors import InputError
from facevis.fit.adapt import adapt_generic, missing_markers, session_generic, write_generic
from facevis.fit.generic import marker_nodes, read_generic
from facevis.fit.marks import Marks, read_marks
from facevis.fit.morph import flipped_triangles
from facevis.fit.sampler import ARC_RADIUS
from facevis.fit.stage import fit_generic_mesh
from facevis.io.session import load_session

HEAD = ("HFC", "HFR", "HFL", "HTR", "HTL")


@pytest.fixture(scope="module")
def speaker(speaker_dir):
    session = load_session(speaker_dir)
    generic = read_generic(session.generic_mesh, session.generic_contours)
    truth = json.loads((speaker_dir / "truth" / "scans.json").read_text())
    return session, generic, truth


def _renamed(marks: Marks, rename: dict, extra: dict | None = None) -> Marks:
    markers = {rename.get(k, k): v for k, v in marks.markers.items()}
    markers.update(extra or {})
    return Marks(contours=marks.contours, markers=markers, scan=marks.scan, source=marks.source)


def _plane(mesh):
    return np.asarray(mesh.points, dtype=np.float64)[:, :2] * [ARC_RADIUS, 1.0]


def test_a_layout_of_other_names_and_more_markers_gets_nodes_and_fits_every_scan(speaker):
    """18 markers renamed plus the 5 head markers as face markers (23, none of the generic's names): each gets a
    node; the contours do not move; every scan fits without a fold and each marker node lands on its mark."""
    session, generic, truth = speaker
    rename = {m: f"M{k:02d}" for k, m in enumerate(generic.contours.markers, start=1)}
    names = [*rename.values(), *HEAD]

    def marks_of(shape):
        m = read_marks(session.scans[shape].marks)
        extra = {h: np.array([truth[shape]["markers"][h]["theta"], truth[shape]["markers"][h]["height"]])
                 for h in HEAD}
        return _renamed(m, rename, extra)

    neutral = marks_of("neutral")
    assert missing_markers(generic, names) == names
    adapted, report = adapt_generic(generic, neutral, names, reference_scan="neutral")
    assert list(report.added) == names and not report.kept
    assert sorted(report.dropped) == sorted(generic.contours.markers)
    gc = adapted.contours
    assert list(gc.markers) == names and len(set(gc.markers.values())) == len(names)
    # the contours are the generic mesh's, node for node and in place
    assert gc.contours == generic.contours.contours
    contour_nodes = sorted({i for nodes, _ in gc.contours.values() for i in nodes})
    np.testing.assert_array_equal(_plane(adapted.mesh)[contour_nodes], _plane(generic.mesh)[contour_nodes])
    assert not flipped_triangles(_plane(adapted.mesh), adapted.mesh.regular_faces).any()
    nodes = marker_nodes(adapted.mesh, names)
    np.testing.assert_array_equal(nodes, [gc.markers[n] for n in names])
    assert report.max_neighbour_shift_mm < 5.0           # a local change, not a new mesh
    for shape in session.shapes:
        marks = marks_of(shape)
        fitted = fit_generic_mesh(session.read_scan(shape), marks, generic=adapted)
        th_h = np.column_stack([fitted.point_data["theta"], fitted.point_data["height"]])
        assert not flipped_triangles(th_h * [ARC_RADIUS, 1.0], fitted.regular_faces).any(), shape
        np.testing.assert_allclose(th_h[nodes], [marks.markers[n] for n in names], atol=1e-9)
        # on the scan, the head markers' nodes are where the truth puts those markers, within the marks' error
        xyz = np.asarray(fitted.points)[nodes[-len(HEAD):]]
        true = np.array([truth[shape]["markers"][h]["xyz"] for h in HEAD])
        assert np.linalg.norm(xyz - true, axis=1).max() < 1.0, shape


def test_the_generic_layout_is_kept_when_the_session_uses_it(speaker):
    session, generic, _ = speaker
    same, report = session_generic(session)
    assert report is None
    np.testing.assert_array_equal(same.mesh.points, generic.mesh.points)


def test_re_placing_the_markers_it_has_keeps_the_fit(speaker):
    """``replace``: the 18 markers re-placed from the neutral marks fit as well as the generic mesh's own nodes."""
    from facevis.fit.quality import fit_report

    session, generic, _ = speaker
    adapted, report = session_generic(session, replace=True)
    assert list(report.added) == list(session.face_markers)
    for shape in ("neutral", "o"):
        scan = session.read_scan(shape)
        a = fit_report(scan, fit_generic_mesh(scan, session.scans[shape].marks, generic=adapted), crosscheck=False)
        b = fit_report(scan, fit_generic_mesh(scan, session.scans[shape].marks, generic=generic), crosscheck=False)
        assert a["triangles"]["n_flipped"] == 0
        assert a["distance"]["rms"] < b["distance"]["rms"] + 0.05, shape


def test_a_marker_without_marks_or_off_the_mesh_is_refused_by_name(speaker):
    session, generic, _ = speaker
    neutral = read_marks(session.scans["neutral"].marks)
    with pytest.raises(InputError, match=r"neutral\.json: marks no position for markers \['EXTRA'\]"):
        adapt_generic(generic, neutral, [*session.face_markers, "EXTRA"])
    far = _renamed(neutral, {}, {"EAR": np.array([neutral.markers["CHN"][0] + 1.6, 0.0])})   # 90 deg to the side
    with pytest.raises(InputError, match="marker EAR falls outside the generic mesh"):
        adapt_generic(generic, far, [*session.face_markers, "EAR"])


def test_the_adapted_mesh_reads_back(speaker, tmp_path):
    session, generic, _ = speaker
    adapted, _ = session_generic(session, replace=True)
    write_generic(adapted, tmp_path / "g.vtp", tmp_path / "c.json")
    back = read_generic(tmp_path / "g.vtp", tmp_path / "c.json")
    assert back.contours.markers == adapted.contours.markers
    np.testing.assert_allclose(back.mesh.points, adapted.mesh.points)
    np.testing.assert_array_equal(back.mesh.regular_faces, adapted.mesh.regular_faces)


def test_facevis_generic_adapt_writes_the_mesh_its_report_and_picture(speaker_dir, tmp_path):
    import subprocess
    import sys

    out = tmp_path / "adapted"
    r = subprocess.run([sys.executable, "-m", "facevis_apps.cli", "generic", "adapt", str(speaker_dir), "--out",
                        str(out), "--replace"], capture_output=True, text=True, cwd=speaker_dir.parents[1])
    assert r.returncode == 0, r.stderr
    assert sorted(p.name for p in out.iterdir()) == ["adaptation.json", "adaptation.png", "contours.json",
                                                      "generic_mesh.vtp"]
    report = json.loads((out / "adaptation.json").read_text())
    assert report["reference_scan"] == "neutral" and len(report["added"]) == 18
    back = read_generic(out / "generic_mesh.vtp", out / "contours.json")
    assert sorted(back.contours.markers) == sorted(report["added"])
    bad = subprocess.run([sys.executable, "-m", "facevis_apps.cli", "generic", "adapt", str(speaker_dir), "--out",
                          str(tmp_path / "x"), "--reference-scan", "nope"], capture_output=True, text=True,
                         cwd=speaker_dir.parents[1])
    assert bad.returncode == 2 and "no scan 'nope'" in bad.stderr and not (tmp_path / "x").exists()


def test_crossings_name_what_is_out_of_order(speaker):
    from facevis.fit.adapt import crossings

    session, _, _ = speaker
    neutral = read_marks(session.scans["neutral"].marks)
    o = read_marks(session.scans["o"].marks)
    assert crossings(o, neutral, markers=list(session.face_markers)) == []          # consistent marks: nothing
    swapped = _renamed(o, {"ULC": "LLC", "LLC": "ULC"})
    found = crossings(swapped, neutral, markers=["ULC", "LLC"])
    assert "marker ULC lies below contour lips_inner_lower here, above it on scan neutral" in found
    assert any(f.startswith("marker LLC lies above contour lips_inner_upper here") for f in found)
    # a brow pulled down through the eye: two contours cross
    brow = {k: v.copy() for k, v in o.contours.items()}
    eye = brow["eye_right"]
    brow["brow_right"][2] = [eye[:, 0].mean(), eye[:, 1].min() - 2.0]
    crossed = Marks(contours=brow, markers=o.markers, scan="o")
    assert "contours eye_right and brow_right cross here" in crossings(crossed, neutral)


def test_markers_marked_on_a_contour_or_on_each_other_are_refused_by_name(speaker):
    session, generic, _ = speaker
    neutral = read_marks(session.scans["neutral"].marks)
    on = _renamed(neutral, {}, {"X1": np.asarray(neutral.contours["lips_outer"][3], dtype=float)})
    with pytest.raises(InputError, match="marker X1 is marked on contour lips_outer"):
        adapt_generic(generic, on, [*session.face_markers, "X1"])
    twin = _renamed(neutral, {}, {"X1": neutral.markers["CMR"] + [0.0005, 0.0]})
    with pytest.raises(InputError, match="markers X1 and CMR are marked at one place"):
        adapt_generic(generic, twin, [*session.face_markers, "X1"])


def test_a_refined_generic_mesh_is_adapted_before_refining_not_after(speaker):
    from facevis.fit.generic import refine_generic

    session, generic, _ = speaker
    neutral = read_marks(session.scans["neutral"].marks)
    with pytest.raises(InputError, match="adapt the coarse generic mesh, then refine"):
        adapt_generic(refine_generic(generic, max_edge_mm=4.0), neutral, list(session.face_markers), replace=True)


def test_marks_of_markers_the_adaptation_dropped_are_left_out_not_refused(speaker, session_copy, tmp_path):
    """The session lists the generic layout minus CHN plus a new marker: the marks still place CHN (they were
    made for the generic layout); the fit leaves CHN out instead of refusing every scan."""
    import tomllib

    from facevis.fit.stage import ADAPTED_CONTOURS, ADAPTED_MESH, fit_session, fitted_generic

    session, _, truth = speaker
    face = [m for m in session.face_markers if m != "CHN"] + ["HFC"]
    text = session_copy.manifest.read_text()
    raw = tomllib.loads(text)
    old = "face = [" + ", ".join(f'"{m}"' for m in raw["markers"]["face"]) + "]"
    session_copy.edit(old, "face = [" + ", ".join(f'"{m}"' for m in face) + "]")
    session_copy.edit('head = ["HFC", ', "head = [")
    session_copy.edit(', "CHN"]\nlips', "]\nlips")                        # out of registration_exclude too
    for shape in session.shapes:
        p = session_copy.own(f"marks/{shape}.json")
        d = json.loads(p.read_text())
        d["markers"]["HFC"] = [truth[shape]["markers"]["HFC"]["theta"], truth[shape]["markers"]["HFC"]["height"]]
        p.write_text(json.dumps(d))
    s = load_session(session_copy.path)
    report = fit_session(s, tmp_path, crosscheck=False)
    adapted = report["generic"]["adapted"]
    assert adapted["dropped"] == ["CHN"] and "HFC" in adapted["added"] and report["summary"]["n_flipped_total"] == 0
    back = fitted_generic(s, tmp_path / "fit")                # what the viewer's refit uses: the fit's own mesh
    assert (tmp_path / "fit" / ADAPTED_MESH).is_file() and (tmp_path / "fit" / ADAPTED_CONTOURS).is_file()
    assert back.contours.dropped == ("CHN",) and "HFC" in back.contours.markers


def test_crossings_see_a_marker_inside_a_closed_contour(speaker):
    from facevis.fit.adapt import crossings

    session, _, _ = speaker
    neutral = read_marks(session.scans["neutral"].marks)
    o = read_marks(session.scans["o"].marks)
    closed = {k for k, (_, c) in read_generic(session.generic_mesh, session.generic_contours).contours.contours.items()
              if c}
    assert "lips_outer" in closed
    inside = _renamed(o, {}, {"LCR": np.asarray(o.markers["ULC"]) + [0.0, -1.0]})
    found = crossings(inside, neutral, markers=["LCR"], closed=closed)
    assert "marker LCR lies inside contour lips_outer here, outside it on scan neutral" in found


def test_a_fold_the_re_placement_cannot_help_is_still_told_as_the_fold(speaker, session_copy, tmp_path):
    """LCR marked inside the lips on scan o (outside on the others), and ULC left out of the first scan's marks,
    so the marker nodes cannot be placed again: the error is the fold on o, what crosses, and why no re-placement."""
    from facevis.fit.morph import FoldError
    from facevis.fit.stage import fit_session

    p = session_copy.own("marks/o.json")
    d = json.loads(p.read_text())
    d["markers"]["LCR"] = [d["markers"]["ULC"][0], d["markers"]["ULC"][1] - 1.0]
    p.write_text(json.dumps(d))
    p = session_copy.own("marks/neutral.json")
    d = json.loads(p.read_text())
    del d["markers"]["ULC"]
    p.write_text(json.dumps(d))
    with pytest.raises(FoldError) as err:
        fit_session(load_session(session_copy.path), tmp_path, crosscheck=False)
    msg = str(err.value)
    assert "marks/o.json: the marks fold the mesh" in msg and "(scan o, o.echo)" in msg
    assert "marker LCR lies inside contour lips_outer here, outside it on scan neutral" in msg
    assert "placing the marker nodes again was not possible" in msg and err.value.conflict.scan == "o"
