"""The shipped digital-speaker session: its contents, its ground truth, and that the generator rebuilds it."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest
from scipy.ndimage import map_coordinates

from facevis.conventions import BASIS_SHAPES
from facevis.evaluation.camera import read_camera
from facevis.io.audio import read_wav
from facevis.io.echo import read_echo
from facevis.io.markers import read_markers
from facevis.io.session import load_session
from facevis.io.video import probe_video, read_video_frames
from facevis.speaker.layout import FACE_MARKERS, HEAD_MARKERS, MARKERS
from facevis.speaker.truth import lab_from_head, true_markers, true_surface


@pytest.fixture(scope="module")
def session(speaker_dir):
    return load_session(speaker_dir)


@pytest.fixture(scope="module")
def truth_scans(session):
    return json.loads((session.truth / "scans.json").read_text())


def test_session_holds_the_eight_postures_and_the_recording(session):
    assert session.shapes == BASIS_SHAPES
    assert session.face_markers == tuple(FACE_MARKERS) and len(session.face_markers) == 18
    assert session.head_markers == tuple(HEAD_MARKERS) and len(session.head_markers) == 5
    for entry in session.scans.values():
        assert entry.file.is_file() and entry.texture.is_file() and entry.marks.is_file()
    assert session.video_start_s == pytest.approx(-0.1)


def test_scans_have_frans_grid_voids_noise_and_quantization(session):
    for name in session.shapes:
        scan = read_echo(session.scans[name].file)
        assert scan.radius.shape == (512, 512)
        assert scan.header["LGINCR"] == "12272" and scan.header["LTINCR"] == "800" and scan.rshift == 3
        microns = scan.radius[scan.valid] * 1000.0
        np.testing.assert_allclose(microns / 8, np.round(microns / 8), atol=1e-6)  # RSHIFT=3 quantization
        assert 0.6 < scan.void_fraction < 0.9  # a face-region cut
        lg0, lg1 = scan.lg_window
        outside = np.ones(512, bool)
        outside[lg0:lg1 + 1] = False
        assert not scan.valid[outside].any()


def test_occlusion_voids_under_the_chin(session, truth_scans):
    for name in session.shapes:
        assert truth_scans[name]["voids"]["occluded"] > 100
        scan = read_echo(session.scans[name].file)
        # straight under the chin, at the middle longitudes, a band of void with the chin above and the neck below
        mid = np.abs(scan.theta - np.pi) < 0.05
        rows = (scan.height > -110.0) & (scan.height < -55.0)
        seen = scan.valid[np.ix_(mid, rows)].any(axis=0)
        void_rows = np.nonzero(~seen)[0]
        assert void_rows.size >= 3, name
        assert seen[: void_rows[0]].any() and seen[void_rows[-1] + 1:].any(), name  # neck below, chin above
        # while the cheeks, seen face-on, are fully sampled
        cheek_lg = (np.abs(scan.theta - np.pi) > 0.3) & (np.abs(scan.theta - np.pi) < 0.45)
        cheek_lt = (scan.height > -20) & (scan.height < 0)
        assert scan.valid[np.ix_(cheek_lg, cheek_lt)].all()


def _bilinear(scan, theta, height):
    u = theta / scan.lgincr
    w = height / scan.ltincr + scan.nlt // 2
    return map_coordinates(scan.radius, [[u], [w]], order=1, mode="nearest")[0]


def test_scan_radius_at_the_true_markers_matches_the_truth(session, truth_scans):
    """Each scan's radius at its true marker positions is the true radius, within noise and interpolation."""
    for name in session.shapes:
        scan = read_echo(session.scans[name].file)
        errors = []
        for marker in FACE_MARKERS:
            t = truth_scans[name]["markers"][marker]
            r = _bilinear(scan, t["theta"], t["height"])
            if np.isfinite(r):
                errors.append(r - t["r"])
        errors = np.asarray(errors)
        assert errors.size >= 15, f"{name}: too many markers in void"
        assert np.abs(errors).max() < 0.6 and np.sqrt(np.mean(errors**2)) < 0.3, (name, errors)


def test_true_markers_lie_on_the_true_surface():
    for t in (0.0, 0.55, 1.17, 2.43, 3.20):
        surface = true_surface(t, frame="head", resolution=1.0)
        markers = true_markers([t], frame="head")[0]
        _, closest = surface.find_closest_cell(markers, return_closest_point=True)
        assert np.linalg.norm(closest - markers, axis=1).max() < 0.05


def test_recorded_markers_are_the_truth_plus_noise_with_dropouts(session):
    rec = read_markers(session.markers)
    clean = read_markers(session.truth / "markers_lab.trc")
    assert rec.names == tuple(MARKERS) and rec.rate_hz == 60.0 and rec.n_frames == 300
    np.testing.assert_allclose(clean.positions, true_markers(clean.times, frame="lab"), atol=2e-6)
    diff = rec.positions - clean.positions
    assert 0.08 < np.nanstd(diff) < 0.12
    gaps = rec.gaps()
    assert gaps["LCL"] == [(130, 12)] and gaps["HTL"] == [(40, 7)] and gaps["ULC"] == []
    head = read_markers(session.truth / "markers_head.trc")
    np.testing.assert_allclose(head.positions, true_markers(head.times, frame="head"), atol=2e-6)


def test_head_markers_are_rigid_and_face_markers_move(session):
    head = read_markers(session.truth / "markers_head.trc")
    hp = head.select(list(HEAD_MARKERS)).positions
    assert np.abs(hp - hp[0]).max() < 1e-5
    fp = head.select(["LLC", "CHN"]).positions
    assert np.ptp(fp[:, :, 1], axis=0).min() > 8.0  # the lower lip and chin move by centimetres


def test_marks_are_close_to_the_truth_like_a_careful_human(session, truth_scans):
    errs = []
    for name in session.shapes:
        marks = json.loads(session.scans[name].marks.read_text())
        truth = truth_scans[name]["marks"]
        assert marks["contours"].keys() == truth.keys()
        for c in truth:
            m = np.asarray(marks["contours"][c])
            t = np.asarray(truth[c])
            errs.append(np.column_stack([(m[:, 0] - t[:, 0]) * 90.0, m[:, 1] - t[:, 1]]))
    e = np.linalg.norm(np.concatenate(errs), axis=1)
    assert 0.45 < np.sqrt(np.mean(e**2)) < 0.7  # 0.4 mm per axis: 0.57 mm in the plane


def test_generic_contours_and_marks_have_the_same_layout(session):
    gen = json.loads(session.generic_contours.read_text())
    marks = json.loads(session.scans["neutral"].marks.read_text())
    assert {k: len(v["nodes"]) for k, v in gen["contours"].items()} == {k: len(v) for k, v in
                                                                         marks["contours"].items()}
    assert set(gen["markers"]) == set(marks["markers"]) == set(FACE_MARKERS)


def test_textures_show_lips_skin_and_marker_dots(session, truth_scans):
    from facevis.io.texture import read_texture

    tex = read_texture(session.scans["neutral"].texture, shape=(512, 512)).astype(int)
    scan = read_echo(session.scans["neutral"].file)

    def colour_at(theta, height):
        return tex[int(round(theta / scan.lgincr)), int(round(height / scan.ltincr)) + 256]

    ulc = truth_scans["neutral"]["markers"]["ULC"]
    r, g, b = colour_at(ulc["theta"], ulc["height"])
    assert b > r and b > g  # a blue marker dot
    hfc = truth_scans["neutral"]["markers"]["HFC"]
    r, g, b = colour_at(hfc["theta"], hfc["height"] - 8.0)  # forehead skin
    assert r > g > b and r > 150
    ull = truth_scans["neutral"]["markers"]["ULL"]
    r, g, b = colour_at(ull["theta"] + 5.0 / 90.0, ull["height"])  # on the upper lip, away from the dots
    assert r > 140 and r > 1.6 * g


def test_audio_is_ten_kilohertz_speech_over_the_recording(session):
    samples, rate = read_wav(session.audio)
    assert rate == 10_000 and samples.shape == (50_000,)
    assert np.abs(samples).max() > 0.5


def test_video_is_frontal_with_visible_markers_where_the_camera_projects_them(session):
    info = probe_video(session.video)
    assert (info["width"], info["height"]) == (640, 480) and info["fps"] == pytest.approx(30.0)
    assert info["n_frames"] == 156 and info["has_audio"]
    camera = read_camera(session.camera)
    k = 40
    t = session.video_start_s + k / info["fps"]
    _, frame = next(read_video_frames(session.video, [k]))
    uv = camera.project(true_markers([t], frame="lab")[0])
    frame = frame.astype(int)
    hits = 0
    for u, v in uv[: len(FACE_MARKERS) + len(HEAD_MARKERS)]:
        patch = frame[int(v) - 2:int(v) + 3, int(u) - 2:int(u) + 3]
        blue = (patch[..., 2] > patch[..., 0] + 40).any()
        hits += bool(blue)
    assert hits >= 20  # a few markers can hide (lip corners in a smile, temples at the side)


def test_head_pose_file_matches_the_motion_model(session):
    from scipy.spatial.transform import Rotation

    data = np.loadtxt(session.truth / "head_pose.csv", delimiter=",", skiprows=1)
    R, t = lab_from_head(data[:, 0])
    np.testing.assert_allclose(Rotation.from_rotvec(data[:, 1:4]).as_matrix(), R, atol=1e-6)
    np.testing.assert_allclose(data[:, 4:7], t, atol=1e-5)


@pytest.fixture(scope="module")
def rebuilt(tmp_path_factory):
    from facevis.speaker.build import build_session

    return build_session(tmp_path_factory.mktemp("rebuild") / "digital_speaker")


def _files(root):
    return sorted(p.relative_to(root) for p in root.rglob("*") if p.is_file())


# A number as the generator writes it in a text file (JSON, CSV, TRC, TOML): sign, digits, fraction, exponent.
_NUMBER = re.compile(rb"[-+]?(?:\d+\.\d*|\.\d+|\d+)(?:[eE][-+]?\d+)?")


def _last_place(token: bytes) -> float:
    """One unit in the last written decimal place of a printed fraction (``b"0.4816"`` -> 1e-4).

    Only numbers printed with a precision (three or more decimals) can sit at
    a rounding boundary that the last bits of float64 decide; anything written
    more coarsely (``1e3``, ``2.5``) must match to 1e-9 relative.
    """
    mant, _, exp = token.lower().partition(b"e")
    decimals = len(mant.partition(b".")[2])
    return 10.0 ** (int(exp or 0) - decimals) if decimals >= 3 else 0.0


def _assert_same_text(a: bytes, b: bytes, rel) -> None:
    """Text files agree: the same words and punctuation, and every number within what its rounding allows.

    The generator computes in float64; another CPU or libm may differ in the
    last bits of a transcendental function, which moves a printed number by at
    most one unit in its last written place (when the value sits at a rounding
    boundary) and a full-precision ``repr`` by a few ulps (1e-9 relative is far
    above that and far below any real change).
    """
    assert _NUMBER.split(a) == _NUMBER.split(b), f"{rel}: the text around the numbers differs"
    na, nb = _NUMBER.findall(a), _NUMBER.findall(b)
    assert len(na) == len(nb), rel
    integers = [t for t in na if b"." not in t and b"e" not in t.lower()]
    assert integers == [t for t in nb if b"." not in t and b"e" not in t.lower()], \
        f"{rel}: the integers differ (counts, seeds, versions, indices are exact)"
    x = np.array([float(t) for t in na])
    y = np.array([float(t) for t in nb])
    tol = np.array([_last_place(t) for t in na]) * 1.000001 + 1e-9 * np.maximum(np.abs(x), 1.0)
    bad = np.abs(x - y) > tol
    assert not bad.any(), f"{rel}: {int(bad.sum())} numbers differ beyond rounding, first {na[np.argmax(bad)]!r} " \
                          f"vs {nb[np.argmax(bad)]!r}"


def _assert_same_echo(a: bytes, b: bytes, rel) -> None:
    """Echo scans agree: the same header fields, the same void samples, radii within one stored quantum."""
    from facevis.io.echo import parse_echo_header

    ha, oa = parse_echo_header(a, rel)
    hb, ob = parse_echo_header(b, rel)
    quantum = 1 << int(ha["RSHIFT"])
    assert list(ha) == list(hb), rel
    for key in ha:
        if key in ("RMIN", "RMAX"):             # the radius range: as the radii, within one quantum
            assert abs(int(ha[key]) - int(hb[key])) <= quantum, (rel, key)
        else:
            assert ha[key] == hb[key], (rel, key)
    va = np.frombuffer(a[oa:], ">i2").astype(np.int64)
    vb = np.frombuffer(b[ob:], ">i2").astype(np.int64)
    assert va.shape == vb.shape, rel
    void = -32768
    np.testing.assert_array_equal(va == void, vb == void, err_msg=f"{rel}: void samples differ")
    assert np.abs(va - vb).max() <= 1, f"{rel}: radii differ by more than one stored unit"


def _assert_same_file(a, b, rel) -> None:
    """``a`` and ``b`` hold the same data, compared decoded with the tolerance of each format."""
    import pyvista as pv

    from facevis.io.texture import read_texture

    suffix = rel.suffix.lower()
    if suffix in (".json", ".csv", ".trc", ".toml", ".md", ".txt"):
        _assert_same_text(a.read_bytes(), b.read_bytes(), rel)
    elif suffix == ".echo":
        _assert_same_echo(a.read_bytes(), b.read_bytes(), rel)
    elif suffix == ".png":                       # 8-bit colour: one grey level of rounding
        ta, tb = read_texture(a), read_texture(b)
        assert ta.shape == tb.shape and ta.dtype == tb.dtype, rel
        assert np.abs(ta.astype(np.int64) - tb.astype(np.int64)).max() <= 1, rel
    elif suffix == ".wav":                       # 16-bit PCM: one least significant bit
        (sa, ra), (sb, rb) = read_wav(a), read_wav(b)
        assert ra == rb and sa.shape == sb.shape, rel
        assert np.abs(sa - sb).max() <= 1.0 / 32768 + 1e-12, rel
    elif suffix == ".c3d":                       # float32 coordinates: a few ulps at the lab's 1.5 m
        ma, mb = read_markers(a), read_markers(b)
        assert ma.names == mb.names and ma.rate_hz == mb.rate_hz and ma.units == mb.units, rel
        pa, pb = np.asarray(ma.positions), np.asarray(mb.positions)
        np.testing.assert_array_equal(np.isnan(pa), np.isnan(pb), err_msg=str(rel))
        np.testing.assert_allclose(pa, pb, rtol=0, atol=4 * np.spacing(np.float32(2000.0)), err_msg=str(rel))
    elif suffix == ".vtp":                       # the generic mesh: float points, integer topology and ids
        ma, mb = pv.read(a), pv.read(b)
        np.testing.assert_allclose(ma.points, mb.points, rtol=1e-9, atol=1e-9, err_msg=str(rel))
        np.testing.assert_array_equal(ma.faces, mb.faces, err_msg=str(rel))
        assert sorted(ma.point_data) == sorted(mb.point_data) and sorted(ma.field_data) == sorted(mb.field_data)
        for key in ma.point_data:
            np.testing.assert_allclose(ma.point_data[key], mb.point_data[key], rtol=1e-9, atol=1e-9,
                                       err_msg=f"{rel} {key}")
        for key in ma.field_data:
            va, vb = np.asarray(ma.field_data[key]), np.asarray(mb.field_data[key])
            if va.dtype.kind in "fc":
                np.testing.assert_allclose(va, vb, rtol=1e-9, atol=1e-9, err_msg=f"{rel} {key}")
            else:
                np.testing.assert_array_equal(va, vb, err_msg=f"{rel} {key}")
    elif suffix == ".mp4":                       # H.264 of Mesa renders: within one grey level on average
        assert probe_video(a) == probe_video(b), rel
        n = probe_video(a)["n_frames"]
        for (_, fa), (_, fb) in zip(read_video_frames(a, range(0, n, 25)), read_video_frames(b, range(0, n, 25))):
            assert np.abs(fa.astype(int) - fb.astype(int)).mean() < 1.0, rel
    else:
        raise AssertionError(f"{rel}: no comparison for {suffix} files; add one (never compare floats as bytes)")


def test_generator_rebuilds_the_shipped_session(rebuilt, speaker_dir):
    """The same files holding the same data, compared decoded: never floats as text, never pixels byte for byte.

    Another CPU or libm may round the last bit of a float64 differently, which
    moves a printed number by one unit in its last written place, an echo
    radius or an 8-bit colour by one unit, and H.264 of a Mesa render by less
    than a grey level on average; each format is compared within exactly that
    (documented in docs/digital_speaker.rst).
    """
    assert _files(rebuilt) == _files(speaker_dir)
    for rel in _files(speaker_dir):
        _assert_same_file(rebuilt / rel, speaker_dir / rel, rel)


def test_rebuild_comparison_catches_a_real_change(tmp_path):
    """The tolerant comparison still fails on a change that rounding cannot explain."""
    _assert_same_text(b'{"x": 0.481600, "n": 3}', b'{"x": 0.481601, "n": 3}', "a.json")   # one last place
    _assert_same_text(b"[3.6555533404008513]", b"[3.6555533404008517]", "b.json")        # a few ulps
    for a, b in ((b'{"x": 0.481600}', b'{"x": 0.481603}'), (b'{"x": 1.5}', b'{"y": 1.5}'),
                 (b"[3.6555533404008513]", b"[3.6555533504008513]"), (b"1,2,3", b"1,2"),
                 (b'"n_frames": 300', b'"n_frames": 301'), (b"seed 1998, generator v1", b"seed 1999, generator v1"),
                 (b"x = 1e3", b"x = 2e3")):
        with pytest.raises(AssertionError):
            _assert_same_text(a, b, "c.json")
