"""The digital speaker's model: head, articulation, scanner, timeline, voice, generic mesh (analytic truths)."""

from __future__ import annotations

import numpy as np
import pytest
from matplotlib.path import Path as MplPath

from facevis.conventions import BILABIALS, cartesian_to_cylindrical, cylindrical_to_cartesian
from facevis.speaker.articulation import (
    HINGE,
    POSTURES,
    Articulation,
    deform,
    jaw_angle,
    rotate_about_hinge,
    side_of,
    smoothstep,
)
from facevis.speaker.generic import build_generic_mesh, min_angles_deg
from facevis.speaker.head import ARC_RADIUS, MOUTH_HALF_WIDTH, mouth_profile, radius0, slit_height
from facevis.speaker.layout import CONTOURS, FACE_MARKERS, HEAD_MARKERS, marker_points
from facevis.speaker.scanner import occlusion_mask, rasterize_max_radius
from facevis.speaker.surface import skin_sheet
from facevis.speaker.timeline import RECORDING_S, articulation_at, head_pose_at, phoneme_segments
from facevis.speaker.voice import synthesize


def _neutral_points(s, h):
    return cylindrical_to_cartesian(np.pi + s / ARC_RADIUS, h, radius0(s, h))


def test_rest_articulation_leaves_the_neutral_skin_in_place():
    rng = np.random.default_rng(0)
    s = rng.uniform(-120, 120, 500)
    h = rng.uniform(-120, 110, 500)
    np.testing.assert_allclose(deform(s, h, side_of(s, h), Articulation()), _neutral_points(s, h), atol=1e-12)


def test_nose_tip_is_20_to_30_mm_in_front_of_the_cheeks():
    tip = _neutral_points(np.array([0.0]), np.linspace(-10, 5, 61))[:, 2].max()
    cheeks = _neutral_points(np.array([-35.0, 35.0]), np.array([0.0, 0.0]))[:, 2]
    assert 20.0 <= tip - cheeks.max() <= 30.0


@pytest.mark.parametrize("aperture", [0.0, 3.0, 14.0, -1.2])
@pytest.mark.parametrize("jaw", [0.0, 5.0, 17.0])
def test_lip_gap_along_the_slit_is_aperture_times_the_mouth_profile(aperture, jaw):
    s = np.linspace(-24.0, 24.0, 13)
    hs = slit_height(s)
    art = Articulation(jaw=jaw, aperture=aperture)
    up = deform(s, hs, np.ones_like(s), art)
    lo = deform(s, hs, -np.ones_like(s), art)
    np.testing.assert_allclose(up[:, 1] - lo[:, 1], aperture * mouth_profile(s), atol=1e-9)


def test_jaw_moves_the_chin_by_the_jaw_opening():
    chin_s, chin_h = FACE_MARKERS["CHN"][0], -61.0
    p0 = deform([chin_s], [chin_h], [0], Articulation())[0]
    p1 = deform([chin_s], [chin_h], [0], Articulation(jaw=18.0))[0]
    d = np.linalg.norm(p1 - p0)
    alpha = jaw_angle(18.0)
    assert d == pytest.approx(2 * 18.0 / alpha * np.sin(alpha / 2), rel=1e-6)  # chord of the 18 mm arc
    assert p0[1] - p1[1] > 0.75 * 18.0  # mostly down (and somewhat back: a rotation about the hinge)


def test_the_hinge_rotation_and_the_smoothstep():
    p = HINGE + np.array([[5.0, 10.0, 0.0], [0.0, 0.0, 20.0]])
    q = rotate_about_hinge(p, np.array([np.pi / 2, 0.3]))
    np.testing.assert_allclose(np.linalg.norm(q - HINGE, axis=1), np.linalg.norm(p - HINGE, axis=1))
    np.testing.assert_allclose(q[0] - HINGE, [5.0, 0.0, 10.0], atol=1e-12)      # a quarter turn about x
    assert q[1, 0] == p[1, 0]
    x = np.linspace(-1.0, 2.0, 31)
    y = smoothstep(x)
    assert y[0] == 0.0 and y[-1] == 1.0 and np.all(np.diff(y) >= 0) and smoothstep(0.5) == 0.5


def test_displacement_is_continuous_away_from_the_slit():
    # a horizontal line just beside the mouth corner, and a vertical line through the cheek
    for s, h in ((np.full(200, MOUTH_HALF_WIDTH + 0.01), np.linspace(-60, 0, 200)),
                 (np.linspace(-80, 80, 400), np.full(400, -10.0))):
        p = deform(s, h, side_of(s, h), POSTURES["a"])
        step = np.linalg.norm(np.diff(p, axis=0), axis=1)
        assert step.max() < 1.5  # grid spacing here is at most 0.4 mm: no tear


def test_rounding_narrows_the_mouth_by_about_30_percent_and_spreading_widens_it():
    s = np.array([MOUTH_HALF_WIDTH, -MOUTH_HALF_WIDTH])
    h = slit_height(s)

    def width(art):
        p = deform(s, h, [0, 0], art)
        return abs(p[0, 0] - p[1, 0])

    w0 = width(POSTURES["neutral"])
    assert width(POSTURES["u"]) / w0 == pytest.approx(0.70, abs=0.04)
    assert width(POSTURES["i"]) > 1.08 * w0


def test_postures_have_plausible_magnitudes():
    assert 15.0 <= POSTURES["a"].jaw <= 20.0 and 15.0 <= POSTURES["open"].jaw <= 20.0
    assert POSTURES["close"].aperture < 0  # sealed and pressed
    assert POSTURES["u"].rounding == 1.0 and POSTURES["i"].spread == 1.0


def test_markers_sit_on_their_sides_and_head_markers_do_not_move():
    s, h, side = marker_points(list(HEAD_MARKERS))
    rest = deform(s, h, side, Articulation())
    for art in POSTURES.values():
        np.testing.assert_allclose(deform(s, h, side, art), rest, atol=1e-9)


def test_skin_sheet_duplicates_the_slit_between_the_corners_only():
    sheet = skin_sheet(ds=1.0, dh=0.8)
    on_slit = np.isclose(sheet.h, slit_height(sheet.s), atol=1e-9) & (np.abs(sheet.s) < MOUTH_HALF_WIDTH)
    upper = on_slit & (sheet.side == 1)
    lower = on_slit & (sheet.side == -1)
    assert upper.sum() == lower.sum() > 40
    # no triangle uses vertices of both copies
    tri_sides = sheet.side[sheet.triangles]
    assert not np.any((tri_sides == 1).any(axis=1) & (tri_sides == -1).any(axis=1))
    # outward normals: the face (theta = pi) must point toward +z
    pts = sheet.positions(Articulation())
    a, b, c = (pts[sheet.triangles[:, k]] for k in range(3))
    n = np.cross(b - a, c - a)
    front = np.abs(cartesian_to_cylindrical(a)[0] - np.pi) < 0.3
    assert np.mean(n[front, 2] > 0) > 0.99


def test_rasterizer_recovers_an_analytic_surface_exactly():
    # a surface whose radius is linear in (theta, height) is reproduced exactly by linear triangles
    th = np.linspace(2.0, 4.0, 60)
    hh = np.linspace(-50.0, 50.0, 80)
    T, H = np.meshgrid(th, hh, indexing="ij")
    R = 100.0 + 3.0 * (T - 3.0) + 0.2 * H
    pts = cylindrical_to_cartesian(T, H, R).reshape(-1, 3)
    idx = np.arange(T.size).reshape(T.shape)
    a, b, c, d = idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]
    tris = np.concatenate([np.stack([a, b, d], -1).reshape(-1, 3), np.stack([b, c, d], -1).reshape(-1, 3)])
    lgincr, ltincr, nlg, nlt = 2 * np.pi / 512, 0.8, 512, 256
    r, attrs = rasterize_max_radius(pts, tris, np.column_stack([T.ravel(), H.ravel()]), nlg=nlg, nlt=nlt,
                                    lgincr=lgincr, ltincr=ltincr)
    hit = np.isfinite(r)
    lg, lt = np.nonzero(hit)
    theta = lg * lgincr
    height = (lt - nlt // 2) * ltincr
    assert hit.sum() > 0.9 * ((4.0 - 2.0) / lgincr) * (100.0 / ltincr)
    np.testing.assert_allclose(r[hit], 100.0 + 3.0 * (theta - 3.0) + 0.2 * height, atol=1e-9)
    np.testing.assert_allclose(attrs[hit][:, 0], theta, atol=1e-9)
    np.testing.assert_allclose(attrs[hit][:, 1], height, atol=1e-9)


def test_rasterizer_keeps_the_outermost_of_two_layers():
    th = np.linspace(2.5, 3.5, 30)
    hh = np.linspace(-20, 20, 30)
    T, H = np.meshgrid(th, hh, indexing="ij")
    idx = np.arange(T.size).reshape(T.shape)
    a, b, c, d = idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]
    tris = np.concatenate([np.stack([a, b, d], -1).reshape(-1, 3), np.stack([b, c, d], -1).reshape(-1, 3)])
    inner = cylindrical_to_cartesian(T, H, 80.0).reshape(-1, 3)
    outer = cylindrical_to_cartesian(T, H, 90.0).reshape(-1, 3)
    pts = np.concatenate([inner, outer])
    all_tris = np.concatenate([tris, tris + T.size])
    r, _ = rasterize_max_radius(pts, all_tris, np.zeros((len(pts), 1)), nlg=512, nlt=128, lgincr=2 * np.pi / 512,
                                ltincr=0.8)
    assert np.nanmin(r) == pytest.approx(90.0) and np.nanmax(r) == pytest.approx(90.0)


def test_occlusion_hides_the_samples_under_an_overhang():
    height = np.arange(10) * 1.0
    r = np.full((1, 10), 50.0)
    r[0, 6] = 70.0  # a ledge at height 6
    hidden = occlusion_mask(r, height, elevation=np.deg2rad(45.0))[0]
    # line of sight from (50, h) at 45 degrees reaches r = 50 + (6 - h) at the ledge height: blocked if < 70
    assert list(np.nonzero(hidden)[0]) == [0, 1, 2, 3, 4, 5]
    assert not occlusion_mask(np.full((1, 10), 50.0), height, elevation=0.5).any()


def test_timeline_closes_the_lips_for_bilabials_and_lasts_the_recording():
    segs = phoneme_segments()
    assert segs[-1][2] == pytest.approx(RECORDING_S)
    for ph, a, b in segs:
        if ph in BILABIALS:
            assert articulation_at(np.linspace(a, b, 50))[:, 1].min() <= 0.0
    arts = articulation_at(np.linspace(0, RECORDING_S, 1000))
    assert 12.0 < arts[:, 0].max() <= 20.0


def test_head_motion_is_a_few_degrees_and_millimetres():
    from scipy.spatial.transform import Rotation

    R, t = head_pose_at(np.linspace(0, RECORDING_S, 300))
    angles = np.degrees(np.linalg.norm(Rotation.from_matrix(R).as_rotvec(), axis=1))
    assert 1.0 < angles.max() < 6.0
    np.testing.assert_allclose(np.einsum("nij,nkj->nik", R, R), np.broadcast_to(np.eye(3), R.shape), atol=1e-12)


def test_voice_is_silent_before_speech_and_loud_in_vowels():
    rate = 10_000
    y = synthesize(rate, duration_s=RECORDING_S)
    assert y.shape == (int(RECORDING_S * rate),) and np.abs(y).max() <= 1.0
    segs = phoneme_segments()
    rms = lambda a, b: np.sqrt(np.mean(y[int(a * rate):int(b * rate)] ** 2))  # noqa: E731
    silence = rms(0.0, segs[0][2] - 0.05)
    vowels = [rms(a, b) for ph, a, b in segs if ph == "a"]
    assert silence < 0.01 and min(vowels) > 10 * silence


def test_generic_mesh_is_the_papers_size_with_a_mouth_slit():
    g = build_generic_mesh()
    assert len(g.nodes) == 544
    assert 940 <= len(g.triangles) <= 1050
    assert 100 <= g.n_features <= 130
    assert set(g.marker_names) == set(FACE_MARKERS)
    assert np.array_equal(np.unique(g.triangles), np.arange(len(g.nodes)))  # every node in a triangle
    # counter-clockwise (positive area in theta-height), decent angles
    P = g.nodes[g.triangles] * [ARC_RADIUS, 1.0]
    e1, e2 = P[:, 1] - P[:, 0], P[:, 2] - P[:, 0]
    area = 0.5 * (e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])
    assert (area > 0).all()
    assert min_angles_deg(g.nodes * [ARC_RADIUS, 1.0], g.triangles).min() > 10.0
    # the inner lips share only the corners, and no triangle spans the slit
    up = g.contours["lips_inner_upper"]["nodes"]
    lo = g.contours["lips_inner_lower"]["nodes"]
    assert set(up) & set(lo) == {up[0], up[-1]} == {lo[0], lo[-1]}
    slit = MplPath(g.nodes[up + lo[::-1][1:-1]])
    assert not slit.contains_points(g.nodes[g.triangles].mean(axis=1)).any()
    for name, (pts, _closed) in CONTOURS.items():
        n_expected = len(pts) + (2 if name.startswith("lips_inner") else 0)
        assert len(g.contours[name]["nodes"]) == n_expected
