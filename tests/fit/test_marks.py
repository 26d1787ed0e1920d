"""Feature marks with a per-point confidence (facevis.fit.marks; docs: formats/feature_marks)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from facevis.errors import FileFormatError, InputError
from facevis.fit.marks import LOW_CONFIDENCE, Marks, read_marks, write_marks


@pytest.fixture(scope="module")
def hand(speaker_dir):
    """The digital speaker's hand marks of the neutral scan (no confidence in the file)."""
    return read_marks(speaker_dir / "marks" / "neutral.json")


def _auto(hand: Marks) -> Marks:
    """The hand marks as a model would give them: every contour point 0.9, the jaw's ends and two markers low."""
    conf = {k: np.full(len(v), 0.9) for k, v in hand.contours.items()}
    conf["jaw"][[0, -1]] = [0.3, 0.45]
    return Marks(contours=hand.contours, markers=hand.markers, scan=hand.scan, source=hand.source,
                 contour_confidence=conf, marker_confidence={"CHN": 0.2, "ULC": 0.7}, marked_by="test-model 1.0")


def _write(tmp_path, d, name="m.json"):
    path = tmp_path / name
    path.write_text(json.dumps(d), encoding="utf-8")
    return path


def test_old_files_read_as_hand_marks_and_write_back_unchanged(speaker_dir, fran_dir, hand, tmp_path):
    for src in (speaker_dir / "marks" / "neutral.json", fran_dir / "fran_marks.json"):
        raw = json.loads(src.read_text(encoding="utf-8"))
        assert "confidence" not in raw
        marks = read_marks(src)
        assert marks.all_confident and marks.low_confidence() == [] and marks.marked_by == ""
        assert all(np.array_equal(marks.contour_confidence[k], np.ones(len(v))) for k, v in marks.contours.items())
        assert set(marks.marker_confidence.values()) <= {1.0} and marks.marker_confidence.keys() == marks.markers.keys()
        out = marks.to_json()
        assert "confidence" not in out and "marked_by" not in out   # written as before
        assert out == {k: raw[k] for k in out}                      # the same numbers, exactly
        back = read_marks(write_marks(marks, tmp_path / src.name))
        for k in marks.contours:
            np.testing.assert_array_equal(back.contours[k], marks.contours[k])


def test_confidences_round_trip_and_only_low_ones_are_written(hand, tmp_path):
    auto = _auto(hand)
    d = auto.to_json()
    assert d["marked_by"] == "test-model 1.0" and d["version"] == 2
    assert set(d["confidence"]["contours"]) == set(hand.contours)            # every one has 0.9 < 1
    assert d["confidence"]["markers"] == {"CHN": 0.2, "ULC": 0.7}            # the others are 1: not written
    back = read_marks(write_marks(auto, tmp_path / "auto.json"))
    assert back.marked_by == "test-model 1.0"
    for k in hand.contours:
        np.testing.assert_array_equal(back.contour_confidence[k], auto.contour_confidence[k])
    assert back.marker_confidence == auto.marker_confidence
    assert back.marker_confidence["LLC"] == 1.0
    low = back.low_confidence()
    assert [(p.get("contour") or p["marker"], p.get("index"), p["confidence"]) for p in low] == [
        ("jaw", 0, 0.3), ("jaw", len(hand.contours["jaw"]) - 1, 0.45), ("CHN", None, 0.2)]
    np.testing.assert_allclose(low[2]["at"], hand.markers["CHN"], atol=0)
    assert LOW_CONFIDENCE == 0.5 and len(back.low_confidence(0.95)) == sum(map(len, hand.contours.values())) + 2


def test_only_some_contours_may_carry_confidences(hand, tmp_path):
    d = {**hand.to_json(), "version": 2}
    d["confidence"] = {"contours": {"nose_bridge": [1, 0.25, 1, 1]}}
    m = read_marks(_write(tmp_path, d))
    np.testing.assert_array_equal(m.contour_confidence["nose_bridge"], [1, 0.25, 1, 1])
    np.testing.assert_array_equal(m.contour_confidence["jaw"], np.ones(len(hand.contours["jaw"])))
    assert m.to_json()["confidence"] == {"contours": {"nose_bridge": [1.0, 0.25, 1.0, 1.0]}, "markers": {}}


def test_moved_sets_the_point_s_confidence_to_one_and_keeps_the_rest(hand):
    auto = _auto(hand)
    m = auto.moved(contour="jaw", index=0, to=[3.0, -70.0])
    assert m.confidence(contour="jaw", index=0) == 1.0
    assert m.confidence(contour="jaw", index=len(hand.contours["jaw"]) - 1) == 0.45
    assert auto.confidence(contour="jaw", index=0) == 0.3                  # the original is unchanged
    np.testing.assert_array_equal(auto.contours["jaw"][0], hand.contours["jaw"][0])
    m = m.moved(marker="CHN", to=[3.15, -69.0])
    assert m.confidence(marker="CHN") == 1.0 and m.confidence(marker="ULC") == 0.7
    assert [p.get("contour") or p["marker"] for p in m.low_confidence()] == ["jaw"]
    assert m.marked_by == auto.marked_by


def test_confidences_are_read_only(hand):
    auto = _auto(hand)
    with pytest.raises(ValueError):
        auto.contour_confidence["jaw"][1] = 0.0


@pytest.mark.parametrize(("confidence", "message"), [
    ({"contours": {"jaw": [0.5] * 3}}, "confidence of contour 'jaw': 3 values for its 11 points"),
    ({"contours": {"jaw": "high"}}, "confidence of contour 'jaw': not a list of values for its 11 points"),
    ({"contours": {"jaw": [0.5] * 10 + [1.5]}}, "confidence of contour 'jaw' point 10: 1.5 is not a number in [0, 1]"),
    ({"contours": {"jaw": [0.5] * 5 + [-0.1] + [1] * 5}}, "contour 'jaw' point 5: -0.1 is not"),
    ({"contours": {"jaw": [0.5] * 4 + [None] + [1] * 6}}, "contour 'jaw' point 4: None is not"),
    ({"contours": {"jaw": [0.5] * 4 + [True] + [1] * 6}}, "contour 'jaw' point 4: True is not"),
    ({"contours": {"chin": [1.0]}}, "confidence of contour 'chin', which the marks do not have"),
    ({"markers": {"XYZ": 0.5}}, "confidence of marker 'XYZ', which the marks do not have"),
    ({"markers": {"ULC": 2}}, "confidence of marker 'ULC': 2 is not a number in [0, 1]"),
    ({"markers": {"ULC": "0.4"}}, "confidence of marker 'ULC': '0.4' is not"),
    ({"markers": [0.4]}, "contours and markers must be JSON objects"),
    ({"points": {}}, "confidence must be"),
    ([0.5], "confidence must be"),
])
def test_a_bad_confidence_is_one_line_naming_the_file_and_the_point(hand, tmp_path, confidence, message):
    d = {**hand.to_json(), "version": 2}
    d["confidence"] = confidence
    path = _write(tmp_path, d)
    with pytest.raises(FileFormatError) as exc:
        read_marks(path)
    text = str(exc.value)
    assert message in text and str(path) in text and "\n" not in text


def test_nan_and_infinite_confidences_are_refused(hand, tmp_path):
    d = {**hand.to_json(), "version": 2}
    text = json.dumps({**d, "confidence": {"markers": {"ULC": 0.5}}}).replace('"ULC": 0.5}}', '"ULC": NaN}}')
    path = tmp_path / "nan.json"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(FileFormatError, match="marker 'ULC': nan is not a number"):
        read_marks(path)
    path.write_text(text.replace("NaN", "Infinity"), encoding="utf-8")
    with pytest.raises(FileFormatError, match="marker 'ULC': inf is not a number"):
        read_marks(path)


def test_marked_by_must_be_text(hand, tmp_path):
    with pytest.raises(FileFormatError, match="marked_by must be a string"):
        read_marks(_write(tmp_path, {**hand.to_json(), "marked_by": 3}))


def test_marks_made_in_memory_are_checked_too(hand):
    with pytest.raises(InputError, match="contour 'jaw' has 11 points but 2 confidences"):
        Marks(hand.contours, hand.markers, contour_confidence={"jaw": [1, 1]})
    with pytest.raises(InputError, match=r"contour 'jaw' point 1 is nan, not in \[0, 1\]"):
        Marks(hand.contours, hand.markers, contour_confidence={"jaw": [1, np.nan] + [1] * 9})
    with pytest.raises(InputError, match=r"markers \['XYZ'\] that the marks do not have"):
        Marks(hand.contours, hand.markers, marker_confidence={"XYZ": 1.0})
    with pytest.raises(InputError, match="marker 'ULC' is 1.2"):
        Marks(hand.contours, hand.markers, marker_confidence={"ULC": 1.2})


def test_confidences_make_version_2_so_that_older_readers_refuse_them(hand, tmp_path):
    assert hand.to_json()["version"] == 1 and _auto(hand).to_json()["version"] == 2
    assert _auto(hand).moved(marker="CHN", to=[3.15, -69.0]).to_json()["version"] == 2
    all_moved = Marks(hand.contours, hand.markers, marker_confidence={"CHN": 0.2}).moved(marker="CHN", to=[3, -69])
    assert all_moved.to_json()["version"] == 1 and "confidence" not in all_moved.to_json()  # a hand mark again
    # a version-1 reader would take these points for hand marks: version 1 may not carry them
    d = {**hand.to_json(), "confidence": {"markers": {"CHN": 0.2}}}
    with pytest.raises(FileFormatError, match=r'confidence must say "version": 2 \(a version-1 reader'):
        read_marks(_write(tmp_path, d))
    assert read_marks(_write(tmp_path, {**d, "version": 2})).confidence(marker="CHN") == 0.2
    assert read_marks(_write(tmp_path, {**hand.to_json(), "version": 2})).all_confident     # 2 without: all 1
    with pytest.raises(FileFormatError, match="format version 3; this facevis reads version 1, 2"):
        read_marks(_write(tmp_path, {**hand.to_json(), "version": 3}))


def test_the_fit_does_not_use_the_confidence_and_its_report_lists_the_low_points(speaker_dir, hand):
    from facevis.fit.adapt import session_generic
    from facevis.fit.quality import fit_report
    from facevis.fit.stage import fit_generic_mesh
    from facevis.io.session import load_session

    session = load_session(speaker_dir)
    scan = session.read_scan("neutral")
    generic, _ = session_generic(session)
    auto = _auto(hand)
    a = fit_generic_mesh(scan, hand, generic=generic)
    b = fit_generic_mesh(scan, auto, generic=generic)
    np.testing.assert_array_equal(np.asarray(a.points), np.asarray(b.points))    # confidence changes nothing
    rep = fit_report(scan, b, crosscheck=False, marks=auto)
    low = rep["low_confidence"]
    assert low["threshold"] == LOW_CONFIDENCE and low["n_points"] == 3
    assert [p.get("contour") or p["marker"] for p in low["points"]] == ["jaw", "jaw", "CHN"]
    json.dumps(rep)                                                             # JSON-ready
    assert fit_report(scan, a, crosscheck=False, marks=hand)["low_confidence"] == {
        "threshold": LOW_CONFIDENCE, "n_points": 0, "points": []}
    assert fit_report(scan, a, crosscheck=False)["low_confidence"] is None
