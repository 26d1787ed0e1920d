"""Error fields: exactness at the markers, locality and the animation helpers (against a reference: test_reference)."""

from __future__ import annotations

import numpy as np
import pytest

from facevis.errors import InputError
from facevis.evaluation.fields import (
    error_field_sequence,
    field_correlation,
    frame_marker_residuals,
    marker_error_field,
)
from facevis.evaluation.geodesics import GEODESIC_METHODS, geodesic_distances
from facevis.render.colors import fixed_scale

RNG = np.random.default_rng(7)


def _scene(n=400, m=12):
    markers = RNG.uniform(-40, 40, size=(m, 3)) * [1, 0.2, 1]
    vertices = np.concatenate([RNG.uniform(-60, 60, size=(n, 3)) * [1, 0.2, 1], markers])
    return vertices, markers


@pytest.mark.parametrize("radius", [5.0, 20.0, 60.0])
def test_the_field_is_exact_at_the_markers(radius):
    vertices, markers = _scene()
    e = RNG.uniform(0, 3, size=len(markers))
    field, evidence = marker_error_field(vertices, markers, e, radius=radius)
    np.testing.assert_allclose(field[-len(markers):], e, atol=1e-9, rtol=0)
    assert np.all(evidence[-len(markers):] >= 1.0)  # a marker's own window weight is 1


def test_vector_residuals_are_exact_at_the_markers_too():
    vertices, markers = _scene()
    e = RNG.normal(size=(len(markers), 3))
    field, _ = marker_error_field(vertices, markers, e)
    assert field.shape == (len(vertices), 3)
    np.testing.assert_allclose(field[-len(markers):], e, atol=1e-9, rtol=0)


def test_a_vertex_near_a_marker_converges_to_its_residual():
    markers = np.array([[0.0, 0, 0], [12.0, 0, 0]])
    field, _ = marker_error_field([[1e-7, 0, 0]], markers, [2.0, 5.0], radius=20.0)
    assert abs(field[0] - 2.0) < 1e-9


def test_zero_error_gives_a_zero_field():
    vertices, markers = _scene()
    field, _ = marker_error_field(vertices, markers, np.zeros(len(markers)))
    ok = np.isfinite(field)
    assert ok.sum() > len(markers)
    assert np.all(field[ok] == 0.0)


@pytest.mark.parametrize("method", ["shepard", "gaussian"])
def test_magnitudes_give_a_non_negative_field_within_the_residual_range(method):
    vertices, markers = _scene()
    e = RNG.uniform(0.5, 3, size=len(markers))
    field, _ = marker_error_field(vertices, markers, e, method=method)
    f = field[np.isfinite(field)]
    assert f.min() >= e.min() - 1e-12 and f.max() <= e.max() + 1e-12


def test_the_plain_gaussian_average_is_not_exact_at_the_markers():
    markers = np.array([[0.0, 0, 0], [10.0, 0, 0]])
    field, _ = marker_error_field(markers, markers, [0.0, 1.0], method="gaussian", radius=20.0)
    assert field[0] > 0.3  # the neighbour leaks in: why "shepard" is the default


def test_no_evidence_beyond_reach():
    markers = np.array([[0.0, 0, 0]])
    verts = np.array([[39.9, 0, 0], [40.1, 0, 0], [0, 0, 500.0]])
    field, evidence = marker_error_field(verts, markers, [1.5], radius=20.0, reach=2.0)
    assert field[0] == pytest.approx(1.5)
    assert np.isnan(field[1:]).all()
    np.testing.assert_array_equal(evidence[1:], 0.0)
    assert evidence[0] == pytest.approx(np.exp(-0.5 * (39.9 / 20) ** 2))


def test_missing_markers_are_left_out():
    markers = np.array([[0.0, 0, 0], [10.0, 0, 0], [np.nan, np.nan, np.nan]])
    a, _ = marker_error_field(markers[:2], markers, [1.0, np.nan, 7.0])
    np.testing.assert_allclose(a, [1.0, 1.0])


def test_precomputed_distances_stop_leakage_across_the_mouth():
    upper, lower = np.array([[0.0, 0, 5]]), np.array([[0.0, 0, -5]])
    markers = np.concatenate([upper, lower])
    verts = np.array([[0.0, 0, 2], [0.0, 0, -2]])              # upper and lower lip next to the slit
    e = [4.0, 0.0]
    eu, _ = marker_error_field(verts, markers, e, radius=10.0)
    assert eu[1] > 0.1                                          # Euclidean: the upper-lip error leaks down
    geodesic = np.array([[3.0, 60.0], [60.0, 3.0]])             # around the mouth corner
    eg, _ = marker_error_field(verts, markers, e, radius=10.0, distances=geodesic)
    np.testing.assert_allclose(eg, [4.0, 0.0], atol=1e-9)


@pytest.mark.parametrize("method", GEODESIC_METHODS)
def test_geodesics_of_every_method_keep_the_field_exact_and_on_its_side_of_a_slit(method):
    import pyvista as pv

    arms = [pv.Plane(center=(0, y, 0), i_size=40, j_size=10, i_resolution=20, j_resolution=5).triangulate()
            for y in (6, -6)]
    bridge = pv.Plane(center=(-22, 0, 0), i_size=4, j_size=22, i_resolution=2, j_resolution=11).triangulate()
    mesh = (arms[0] + arms[1] + bridge).clean(tolerance=1e-6)
    pts = np.asarray(mesh.points)
    nodes = [int(np.argmin(np.linalg.norm(pts - q, axis=1))) for q in ([18, 1, 0], [18, -1, 0])]
    d = geodesic_distances(pts, mesh.regular_faces, nodes, limit=10.0, method=method)
    field, _ = marker_error_field(pts, pts[nodes], [4.0, 0.0], radius=5.0, distances=d)
    np.testing.assert_allclose(field[nodes], [4.0, 0.0], atol=1e-12)          # exact at the markers
    lower = (pts[:, 1] < 0) & np.isfinite(field)
    assert lower.sum() > 10 and np.all(field[lower] == 0.0)                 # nothing leaks onto the lower arm


def test_inputs_are_not_modified():
    vertices, markers = _scene()
    e = RNG.uniform(0, 3, size=(5, len(markers)))
    e[1, 2] = np.nan
    copies = [a.copy() for a in (vertices, markers, e)]
    marker_error_field(vertices, markers, e[0])
    error_field_sequence(vertices, markers, e)
    error_field_sequence(np.stack([vertices] * 5), np.stack([markers] * 5), e)
    for a, b in zip((vertices, markers, e), copies):
        np.testing.assert_array_equal(a, b)


def test_the_sequence_matches_frame_by_frame_fields():
    vertices, markers = _scene(n=200, m=8)
    n_frames = 7
    e = RNG.uniform(0, 2, size=(n_frames, len(markers)))
    e[2, 3] = np.nan
    e[4] = np.nan
    moving_v = vertices + RNG.normal(scale=0.5, size=(n_frames, 1, 3))
    moving_m = markers + RNG.normal(scale=0.5, size=(n_frames, len(markers), 3))
    fixed, ev_fixed = error_field_sequence(vertices, markers, e, radius=15.0)
    moving, _ = error_field_sequence(moving_v, moving_m, e, radius=15.0)
    for f in range(n_frames):
        a, ev = marker_error_field(vertices, markers, e[f], radius=15.0)
        np.testing.assert_allclose(fixed[f], a, atol=1e-12, equal_nan=True)
        np.testing.assert_allclose(ev_fixed[f], ev, atol=1e-12)
        b, _ = marker_error_field(moving_v[f], moving_m[f], e[f], radius=15.0)
        np.testing.assert_allclose(moving[f], b, atol=1e-12, equal_nan=True)
    assert np.isnan(fixed[4]).all()
    np.testing.assert_allclose(fixed[:, -len(markers):][np.isfinite(e)], e[np.isfinite(e)], atol=1e-9)


def test_the_sequence_works_in_chunks(monkeypatch):
    import facevis.evaluation.fields as ef

    vertices, markers = _scene(n=50, m=6)
    e = RNG.uniform(0, 2, size=(9, len(markers)))
    whole, _ = error_field_sequence(vertices + np.zeros((9, 1, 3)), markers, e)
    monkeypatch.setattr(ef, "_CHUNK_VALUES", 1)                  # one frame per chunk
    chunked, _ = error_field_sequence(vertices + np.zeros((9, 1, 3)), markers, e)
    np.testing.assert_array_equal(whole, chunked)


def test_frame_marker_residuals():
    synth = np.zeros((2, 3, 3))
    measured = np.array([[[3.0, 4, 0], [0, 0, 1], [np.nan] * 3], [[0, 0, 0], [1, 1, 1], [0, 0, 2]]])
    d = frame_marker_residuals(synth, measured)
    np.testing.assert_allclose(d, [[5, 1, np.nan], [0, np.sqrt(3), 2]])
    np.testing.assert_array_equal(frame_marker_residuals(synth, measured, vectors=True)[1], measured[1])
    with pytest.raises(InputError):
        frame_marker_residuals(synth, measured[:, :2])


def test_fixed_scale_is_one_value_for_the_whole_animation():
    fields = np.concatenate([np.linspace(0, 1, 999), [50.0], [np.nan]])
    assert fixed_scale(fields, percentile=100) == 50.0
    assert fixed_scale(fields) == 1.0                     # 99th percentile (0.99) rounded up
    assert fixed_scale(fields, nice=False) == pytest.approx(np.nanpercentile(np.abs(fields), 99))
    assert fixed_scale(-fields, percentile=100) == 50.0   # signed: |values|
    assert fixed_scale(fields, vmax=2.7) == 2.7
    for bad in ({"vmax": 0.0}, {"percentile": 0.0}, {"percentile": 101}):
        with pytest.raises(InputError):
            fixed_scale(fields, **bad)
    with pytest.raises(InputError):
        fixed_scale([np.nan])


@pytest.mark.parametrize("kwargs", [{"radius": 0.0}, {"reach": -1.0}, {"method": "idw"}, {"power": 0.0}])
def test_bad_options_are_refused(kwargs):
    vertices, markers = _scene()
    with pytest.raises(InputError):
        marker_error_field(vertices, markers, np.ones(len(markers)), **kwargs)


def test_bad_shapes_are_refused():
    vertices, markers = _scene()
    with pytest.raises(InputError, match="residuals"):
        marker_error_field(vertices, markers, np.ones(len(markers) + 1))
    with pytest.raises(InputError, match="distances"):
        marker_error_field(vertices, markers, np.ones(len(markers)), distances=np.ones((3, 3)))
    with pytest.raises(InputError, match="vertices"):
        error_field_sequence(vertices[None].repeat(2, 0), markers, np.ones((3, len(markers))))


def test_field_correlation():
    truth = RNG.random(300)
    r = field_correlation(np.concatenate([2 * truth + 1, [np.nan]]), np.concatenate([truth, [1.0]]))
    assert r["pearson"] == pytest.approx(1.0) and r["spearman"] == pytest.approx(1.0) and r["n"] == 300
    with pytest.raises(InputError):
        field_correlation([1.0, 1.0, 1.0], [1.0, 2.0, 3.0])
