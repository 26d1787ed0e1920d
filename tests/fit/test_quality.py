"""Fit quality measures against analytic truths (cylinders, holes, known displacements) and the digital speaker."""

from __future__ import annotations

import copy
import json

import numpy as np
import pytest
import pyvista as pv
from _meshes import (
    D_THETA,
    HEIGHT_RANGE,
    LGINCR,
    LT_WIN,
    N_HEIGHT,
    N_THETA,
    NLG,
    THETA_RANGE,
    cylinder_scan,
    grid_fitted_mesh,
    region_points,
)

from facevis import CylindricalScan
from facevis.errors import FacevisError, InputError
from facevis.fit.quality import (
    DISTANCE_METHODS,
    distance_statistics,
    face_region,
    fit_report,
    format_report_table,
    hausdorff_pymeshlab,
    scan_to_mesh_distance,
    subsampled_scan_mesh,
    triangle_quality,
    triangles_cover_grid,
)
from facevis.io.scans import read_scan


def chordal_tolerance(r: float) -> float:
    """How far a flat triangle between nodes on a cylinder of radius r sags below it."""
    return r * (1.0 - np.cos(D_THETA / 2)) + 1e-9


@pytest.fixture(scope="module")
def scan100():
    return cylinder_scan(100.0)


@pytest.fixture(scope="module")
def mesh995():
    return grid_fitted_mesh(THETA_RANGE, HEIGHT_RANGE, N_THETA, N_HEIGHT, 99.5)


def snapshot(mesh):
    return (mesh.points.copy(), mesh.regular_faces.copy(), {k: np.array(mesh.point_data[k]) for k in mesh.point_data},
            {k: np.array(mesh.field_data[k]) for k in mesh.field_data})


def assert_unchanged(mesh, snap):
    pts, faces, pdata, fdata = snap
    np.testing.assert_array_equal(mesh.points, pts)
    np.testing.assert_array_equal(mesh.regular_faces, faces)
    assert set(mesh.point_data.keys()) == set(pdata)
    for k, v in pdata.items():
        np.testing.assert_array_equal(mesh.point_data[k], v)
    assert set(mesh.field_data.keys()) == set(fdata)


# ---------------------------------------------------------------------------------------------
# distances


def test_cylinder_inside_scan_gives_plus_half_millimetre_everywhere(scan100, mesh995):
    region = face_region(scan100, mesh995)
    d = scan_to_mesh_distance(region_points(scan100, region), mesh995)
    assert d.size == region.sum() == 90 * 101        # theta 2.6..3.7 rad over 0.01227 rad, height -40..40 mm over 0.8
    # positive: the scan (r = 100) lies outside the mesh (r = 99.5); the chords of the mesh sag inward by at most
    # 99.5 (1 - cos(dtheta / 2)) = 1.24e-3 mm, which only makes the scan farther
    assert d.min() >= 0.5 - 1e-6
    assert d.max() <= 0.5 + chordal_tolerance(99.5)


def test_cylinder_outside_scan_gives_minus_half_millimetre(scan100):
    mesh = grid_fitted_mesh(THETA_RANGE, HEIGHT_RANGE, N_THETA, N_HEIGHT, 100.5)
    d = scan_to_mesh_distance(region_points(scan100, face_region(scan100, mesh)), mesh)
    assert d.max() <= -0.5 + chordal_tolerance(100.5)
    assert d.min() >= -0.5 - 1e-6


def test_sign_does_not_depend_on_the_winding(scan100, mesh995):
    reversed_ = pv.PolyData.from_regular_faces(mesh995.points.copy(), mesh995.regular_faces[:, [0, 2, 1]])
    pts = region_points(scan100, face_region(scan100, mesh995))[::7]
    np.testing.assert_allclose(scan_to_mesh_distance(pts, reversed_), scan_to_mesh_distance(pts, mesh995), atol=1e-12)


def test_unsigned_is_the_absolute_value_and_threads_change_nothing(scan100):
    mesh = grid_fitted_mesh(THETA_RANGE, HEIGHT_RANGE, N_THETA, N_HEIGHT, 100.5)
    pts = region_points(scan100, face_region(scan100, mesh))
    signed = scan_to_mesh_distance(pts, mesh)
    np.testing.assert_array_equal(scan_to_mesh_distance(pts, mesh, signed=False), np.abs(signed))
    np.testing.assert_array_equal(scan_to_mesh_distance(pts, mesh, threads=False), signed)


@pytest.mark.parametrize("method", DISTANCE_METHODS)
def test_distance_matches_the_closest_point_of_a_static_cell_locator(speaker_scan, speaker_mesh, method):
    pts = region_points(speaker_scan, face_region(speaker_scan, speaker_mesh))[::97]
    _, closest = speaker_mesh.find_closest_cell(pts, return_closest_point=True)   # vtkStaticCellLocator, one by one
    np.testing.assert_allclose(scan_to_mesh_distance(pts, speaker_mesh, signed=False, method=method),
                               np.linalg.norm(pts - closest, axis=1), atol=1e-9)


def _jittered_plane(z0: float = 100.0, n: int = 15, size: float = 60.0):
    """An irregular triangulation of the square |x|, |y| <= size / 2 in the plane z = z0 (normal +z, away from y)."""
    from scipy.spatial import Delaunay

    g = np.linspace(-size / 2, size / 2, n)
    xy = np.stack(np.meshgrid(g, g, indexing="ij"), axis=-1).reshape(-1, 2)
    inner = np.all(np.abs(xy) < size / 2 - 1e-9, axis=1)
    xy[inner] += np.random.default_rng(3).uniform(-0.3, 0.3, (int(inner.sum()), 2)) * (g[1] - g[0])
    return pv.PolyData.from_regular_faces(np.c_[xy, np.full(len(xy), z0)], Delaunay(xy).simplices)


@pytest.mark.parametrize("method", DISTANCE_METHODS)
def test_points_above_and_below_a_plane_are_at_their_height(method):
    plane = _jittered_plane()
    rng = np.random.default_rng(4)
    xy = rng.uniform(-29.0, 29.0, (500, 2))
    dz = rng.uniform(-5.0, 5.0, 500)
    pts = np.c_[xy, 100.0 + dz]
    # over the square the closest point is straight below (or above): the distance is the height, signed by it
    d = scan_to_mesh_distance(pts, plane, method=method)
    np.testing.assert_allclose(d, dz, atol=1e-12)
    # beside the square the closest point is on its border: sqrt(out^2 + dz^2), still signed by the side
    out = rng.uniform(0.5, 10.0, 500)
    beside = np.c_[30.0 + out, xy[:, 1], 100.0 + dz]
    np.testing.assert_allclose(scan_to_mesh_distance(beside, plane, method=method), np.sign(dz) * np.hypot(out, dz),
                               atol=1e-12)


@pytest.mark.parametrize("method", DISTANCE_METHODS)
def test_points_inside_and_outside_a_sphere_lie_between_its_inradius_and_radius(method):
    sphere = pv.Sphere(radius=100.0, theta_resolution=48, phi_resolution=48)
    pts = np.asarray(sphere.points)
    tris = sphere.regular_faces
    n = np.cross(pts[tris[:, 1]] - pts[tris[:, 0]], pts[tris[:, 2]] - pts[tris[:, 0]])
    inradius = float(np.min(np.abs(np.einsum("ij,ij->i", n / np.linalg.norm(n, axis=1)[:, None], pts[tris[:, 0]]))))
    assert 99.5 < inradius < 100.0
    u = np.random.default_rng(5).normal(size=(400, 3))
    u /= np.linalg.norm(u, axis=1)[:, None]
    rho = np.r_[np.full(200, 103.0), np.full(200, 95.0)]
    d = scan_to_mesh_distance(u * rho[:, None], sphere, method=method)
    # outside (103 mm): 103 - 100 <= d <= 103 - inradius; inside (95 mm): -(100 - 95) <= d <= -(inradius - 95)
    assert np.all(d[:200] >= 3.0 - 1e-9) and np.all(d[:200] <= 103.0 - inradius + 1e-9)
    assert np.all(d[200:] >= -5.0 - 1e-9) and np.all(d[200:] <= -(inradius - 95.0) + 1e-9)


def test_libigl_vtk_and_pymeshlab_give_the_same_distances(speaker_scan, speaker_mesh):
    pts = region_points(speaker_scan, face_region(speaker_scan, speaker_mesh))
    d_igl = scan_to_mesh_distance(pts, speaker_mesh)
    d_vtk = scan_to_mesh_distance(pts, speaker_mesh, method="vtk")
    # the same exact closest-point distance in double precision: round-off only (the scan is ~100 mm out)
    np.testing.assert_allclose(d_igl, d_vtk, rtol=0.0, atol=1e-10)
    off = np.abs(d_vtk) > 1e-9                  # on the mesh itself the sign of a ~1e-14 mm distance is noise
    np.testing.assert_array_equal(np.sign(d_igl[off]), np.sign(d_vtk[off]))
    assert np.count_nonzero(d_igl < -1e-3) > 100 and np.count_nonzero(d_igl > 1e-3) > 100   # both signs occur
    res = hausdorff_pymeshlab(pts, speaker_mesh)
    np.testing.assert_allclose(res["distances"], np.abs(d_igl), rtol=0.0, atol=1e-6)    # pymeshlab works in floats


def test_unknown_distance_method_is_refused(mesh995):
    with pytest.raises(InputError, match="unknown method 'embree'"):
        scan_to_mesh_distance(np.zeros((1, 3)), mesh995, method="embree")


def test_pymeshlab_agrees_on_the_cylinder(scan100, mesh995):
    pts = region_points(scan100, face_region(scan100, mesh995))
    res = hausdorff_pymeshlab(pts, mesh995)
    vtk_d = scan_to_mesh_distance(pts, mesh995, signed=False)
    assert res["n_samples"] == len(pts)
    assert res["distances"] is not None and res["distances"].shape == (len(pts),)
    np.testing.assert_allclose(res["distances"], vtk_d, atol=1e-6)
    assert abs(res["rms"] - np.sqrt(np.mean(vtk_d**2))) < 1e-6
    assert 0.5 - 1e-6 <= res["min"] <= res["max"] <= 0.5 + chordal_tolerance(99.5) + 1e-6


def test_distance_statistics_of_known_values():
    s = distance_statistics([0.5, -1.0, 0.5, 2.0])
    assert s["n_samples"] == 4
    assert s["rms"] == pytest.approx(np.sqrt((0.25 + 1 + 0.25 + 4) / 4))
    assert s["mean"] == pytest.approx(0.5)
    assert s["mean_abs"] == pytest.approx(1.0)
    assert (s["max"], s["min_signed"], s["max_signed"]) == (2.0, -1.0, 2.0)
    assert s["p95"] == pytest.approx(np.percentile([0.5, 1.0, 0.5, 2.0], 95))


# ---------------------------------------------------------------------------------------------
# face region


def test_face_region_excludes_a_hole_and_what_lies_outside_the_mesh():
    scan = cylinder_scan(100.0)
    hole_t, hole_h = (3.0, 3.3), (-10.0, 0.0)

    def in_hole(t, h):
        return (t > hole_t[0]) & (t < hole_t[1]) & (h > hole_h[0]) & (h < hole_h[1])

    mesh = grid_fitted_mesh(THETA_RANGE, HEIGHT_RANGE, N_THETA, N_HEIGHT, 99.5, drop=in_hole)
    region = face_region(scan, mesh)
    theta, height = np.meshgrid(scan.theta, scan.height, indexing="ij")
    # triangles were dropped where their centre lies in the hole, so the hole's rim is jagged by one mesh cell:
    # samples a mesh cell inside the hole are out, samples a cell outside it are in
    margin_t, margin_h = D_THETA * 1.01, (HEIGHT_RANGE[1] - HEIGHT_RANGE[0]) / (N_HEIGHT - 1) * 1.01
    deep_in_hole = ((theta > hole_t[0] + margin_t) & (theta < hole_t[1] - margin_t)
                    & (height > hole_h[0] + margin_h) & (height < hole_h[1] - margin_h))
    in_mesh_box = ((theta >= THETA_RANGE[0]) & (theta <= THETA_RANGE[1])
                   & (height >= HEIGHT_RANGE[0]) & (height <= HEIGHT_RANGE[1]))
    far_from_hole = ((theta < hole_t[0] - margin_t) | (theta > hole_t[1] + margin_t)
                     | (height < hole_h[0] - margin_h) | (height > hole_h[1] + margin_h))
    assert deep_in_hole.sum() > 100
    assert not region[deep_in_hole].any()
    assert region[in_mesh_box & far_from_hole & scan.valid].all()
    assert not region[~in_mesh_box].any()
    assert not region[~scan.valid].any()


def test_face_region_matches_matplotlib_trifinder():
    from matplotlib.tri import Triangulation

    scan = cylinder_scan(100.0)
    rng = np.random.default_rng(3)
    mesh = grid_fitted_mesh(THETA_RANGE, HEIGHT_RANGE, 23, 17, 99.5, drop=lambda t, h: (t > 3.0) & (t < 3.3) & (h < 0))
    jitter = mesh.copy()
    jitter.point_data["theta"] = mesh.point_data["theta"] + rng.uniform(-0.01, 0.01, mesh.n_points)
    jitter.point_data["height"] = mesh.point_data["height"] + rng.uniform(-0.7, 0.7, mesh.n_points)
    region = face_region(scan, jitter)
    tri = Triangulation(jitter.point_data["theta"], jitter.point_data["height"], jitter.regular_faces)
    theta, height = np.meshgrid(scan.theta, scan.height, indexing="ij")
    found = tri.get_trifinder()(theta, height) >= 0
    # the two may differ only on triangle edges; there are none of the grid's samples on them here but allow a few
    assert np.count_nonzero(region != (found & scan.valid)) <= 3
    assert region.sum() > 5000


def test_face_region_wraps_across_theta_zero():
    r = np.full((NLG, 64), 100.0)
    scan = CylindricalScan(r, lgincr=LGINCR, ltincr=1.0)
    mesh = grid_fitted_mesh((-0.2, 0.2), (-10, 10), 21, 5, 99.0)
    region = face_region(scan, mesh)
    lg = np.nonzero(region.any(axis=1))[0]
    step = 0.2 / LGINCR
    expected = set(range(0, int(np.floor(step + 1e-9)) + 1)) | set(range(NLG - int(np.floor(step + 1e-9)), NLG))
    assert set(lg.tolist()) == expected


def test_cover_kernel_counts_the_samples_of_a_right_triangle():
    covered = triangles_cover_grid(np.array([1.0, 5.0, 1.0]), np.array([1.0, 1.0, 5.0]), np.array([[0, 1, 2]]),
                                   (8, 8))
    assert covered.sum() == 15            # 5 + 4 + 3 + 2 + 1
    flipped = triangles_cover_grid(np.array([1.0, 5.0, 1.0]), np.array([1.0, 1.0, 5.0]), np.array([[0, 2, 1]]),
                                   (8, 8))
    np.testing.assert_array_equal(flipped, covered)


@pytest.mark.parametrize("snap", [None, 1.0, 0.5])
def test_cover_kernel_matches_a_barycentric_test_of_every_node(snap):
    # random triangles, some with corners on grid nodes and edges along grid columns (snap), folded or not,
    # some beyond the grid and across the wrap: the scanline kernel against the plain point-in-triangle test
    rng = np.random.default_rng(11)
    nu, nv = 30, 20
    ii, jj = np.meshgrid(np.arange(nu), np.arange(nv), indexing="ij")
    for _ in range(40):
        u, v = rng.uniform(-4, nu + 4, 12), rng.uniform(-4, nv + 4, 12)
        if snap is not None:
            u, v = np.round(u / snap) * snap, np.round(v / snap) * snap
        tris = rng.integers(0, 12, (8, 3))
        for wrap in (False, True):
            expect = np.zeros((nu, nv), dtype=bool)
            for t in tris:
                (a_u, b_u, c_u), (a_v, b_v, c_v) = u[t], v[t]
                area = (b_u - a_u) * (c_v - a_v) - (c_u - a_u) * (b_v - a_v)
                if abs(area) <= 1e-9 * max(np.ptp(u[t]) * np.ptp(v[t]), 1e-300):
                    continue                                             # degenerate: covers nothing
                for shift in ((-nu, 0, nu) if wrap else (0,)):
                    pu, pv = ii + shift, jj
                    w0 = ((b_u - pu) * (c_v - pv) - (c_u - pu) * (b_v - pv)) / area
                    w1 = ((c_u - pu) * (a_v - pv) - (a_u - pu) * (c_v - pv)) / area
                    expect |= (w0 >= -1e-9) & (w1 >= -1e-9) & (1.0 - w0 - w1 >= -1e-9)
            got = triangles_cover_grid(u, v, tris, (nu, nv), wrap_u=wrap)
            np.testing.assert_array_equal(got, expect)


# ---------------------------------------------------------------------------------------------
# triangles


def test_one_flipped_triangle_is_counted(mesh995):
    faces = mesh995.regular_faces.copy()
    faces[1234] = faces[1234, [0, 2, 1]]
    bad = pv.PolyData.from_regular_faces(mesh995.points.copy(), faces)
    for k in ("theta", "height"):
        bad.point_data[k] = mesh995.point_data[k]
    q = triangle_quality(bad)
    assert q["n_flipped"] == 1 and q["flipped_ids"] == [1234]
    assert triangle_quality(mesh995)["n_flipped"] == 0


def test_a_node_pushed_past_its_neighbour_flips_its_triangles(mesh995):
    bad = mesh995.copy()
    theta = bad.point_data["theta"].copy()
    node = 50 * N_HEIGHT + 20                                         # an interior node
    theta[node] += 1.5 * D_THETA                                      # past the next column
    bad.point_data["theta"] = theta
    q = triangle_quality(bad)
    faces = bad.regular_faces
    around = np.nonzero((faces == node).any(axis=1))[0]
    assert q["n_flipped"] > 0
    assert set(q["flipped_ids"]) <= set(around.tolist())


def test_min_angles_of_a_right_isosceles_grid():
    # a grid with theta step * 90 mm == height step: right isosceles triangles in the (theta * 90, height) plane
    mesh = grid_fitted_mesh((3.0, 3.1), (0.0, 9.0), 11, 11, 90.0)
    q = triangle_quality(mesh)
    assert q["min_angle_plane_deg"] == pytest.approx(45.0, abs=1e-9)
    assert q["min_angle_3d_deg"] == pytest.approx(45.0, abs=0.01)        # chords of the cylinder: nearly the same
    assert q["n_degenerate"] == 0 and q["n_flipped"] == 0


def test_degenerate_triangles_are_counted():
    pts = np.array([[0, 0, 100.0], [-1, 0, 100], [-2, 0, 100], [0, 1, 100]])
    mesh = pv.PolyData.from_regular_faces(pts, [[0, 1, 3], [0, 1, 2]])
    mesh.point_data["theta"] = np.pi + np.array([0.0, 0.01, 0.02, 0.0])
    mesh.point_data["height"] = [0.0, 0.0, 0.0, 1.0]
    q = triangle_quality(mesh)
    assert q["degenerate_ids"] == [1]
    assert q["flipped_ids"] == [1]                                    # zero area counts as not counter-clockwise


# ---------------------------------------------------------------------------------------------
# markers and the report


def test_marker_error_is_exact_for_a_displaced_marker_node(scan100):
    mesh = grid_fitted_mesh(THETA_RANGE, HEIGHT_RANGE, N_THETA, N_HEIGHT, 100.0)
    ulc, llc = 55 * N_HEIGHT + 25, 55 * N_HEIGHT + 15
    marker = mesh.point_data["marker"].copy()
    marker[ulc], marker[llc] = 0, 1
    mesh.point_data["marker"] = marker
    truth = {"ULC": mesh.points[ulc].copy(), "LLC": mesh.points[llc].copy(), "CHN": [0.0, -60.0, 100.0]}
    pts = mesh.points.copy()
    pts[ulc] += [0.3, -0.4, 1.2]                                      # |offset| = 1.3 mm
    mesh.points = pts
    report = fit_report(scan100, mesh, true_markers=truth, crosscheck=False)
    m = report["markers"]
    assert m["per_marker"]["ULC"]["error_mm"] == pytest.approx(1.3, abs=1e-12)
    np.testing.assert_allclose(m["per_marker"]["ULC"]["offset_mm"], [0.3, -0.4, 1.2], atol=1e-12)
    assert m["per_marker"]["ULC"]["node"] == ulc
    assert m["per_marker"]["LLC"]["error_mm"] == 0.0
    assert m["rms_mm"] == pytest.approx(np.sqrt(1.3**2 / 2), abs=1e-12)
    assert m["max_mm"] == pytest.approx(1.3, abs=1e-12)
    assert m["not_on_mesh"] == ["CHN"]


def test_report_on_the_cylinder_is_json_and_carries_every_key(scan100, mesh995):
    in_void = mesh995.point_data["in_void"].copy()
    in_void[[3, 7]] = 1
    mesh = mesh995.copy()
    mesh.point_data["in_void"] = in_void
    report = fit_report(scan100, mesh)
    text = json.dumps(report)                                         # plain floats, ints and lists only
    assert json.loads(text) == report
    d = report["distance"]
    assert set(d) == {"n_samples", "rms", "mean", "mean_abs", "p95", "max", "min_signed", "max_signed"}
    assert d["rms"] == pytest.approx(0.5, abs=chordal_tolerance(99.5))
    assert d["min_signed"] > 0
    assert report["triangles"]["n_flipped"] == 0
    assert report["void"] == {"n_nodes": 2, "node_ids": [3, 7]}
    assert report["markers"] is None
    cc = report["crosscheck"]
    assert set(cc) == {"pymeshlab", "libigl", "rms_diff", "mean_diff", "max_diff", "max_abs_point_diff"}
    assert cc["libigl"]["rms"] == pytest.approx(d["rms"], abs=1e-12)             # d > 0 here: |d| is d
    assert abs(cc["rms_diff"]) < 1e-6 and abs(cc["max_diff"]) < 1e-6 and cc["max_abs_point_diff"] < 1e-6
    assert cc["pymeshlab"]["n_samples"] == d["n_samples"] == report["face_region"]["n_samples"]


def test_format_report_table_has_one_row_per_scan(scan100, mesh995):
    report = fit_report(scan100, mesh995, crosscheck=False)
    table = format_report_table({"neutral": report, "a": report})
    lines = table.splitlines()
    assert lines[0].split()[:3] == ["scan", "rms", "mm"]
    assert lines[2].startswith("neutral") and lines[3].startswith("a ")
    assert "0.50" in lines[2] and lines[2].split()[-1] == "-"          # no marker truth given


def test_functions_never_modify_their_inputs(scan100, mesh995):
    mesh = mesh995.copy()
    marker = mesh.point_data["marker"].copy()
    marker[100] = 0
    mesh.point_data["marker"] = marker
    snap = snapshot(mesh)
    radius = scan100.radius.copy()
    truth = {"ULC": np.array(mesh.points[100])}
    truth_copy = copy.deepcopy(truth)
    pts = region_points(scan100, face_region(scan100, mesh))
    pts_copy = pts.copy()
    scan_to_mesh_distance(pts, mesh)
    hausdorff_pymeshlab(pts, mesh)
    triangle_quality(mesh)
    fit_report(scan100, mesh, true_markers=truth)
    assert_unchanged(mesh, snap)
    np.testing.assert_array_equal(scan100.radius, radius)
    np.testing.assert_array_equal(pts, pts_copy)
    np.testing.assert_array_equal(truth["ULC"], truth_copy["ULC"])


# ---------------------------------------------------------------------------------------------
# bad input


@pytest.mark.parametrize("missing", ["theta", "height"])
def test_mesh_without_theta_or_height_is_refused_by_name(scan100, mesh995, missing):
    mesh = mesh995.copy()
    del mesh.point_data[missing]
    with pytest.raises(FacevisError, match=f"'{missing}' is missing"):
        face_region(scan100, mesh)
    with pytest.raises(FacevisError, match=f"'{missing}' is missing"):
        fit_report(scan100, mesh)
    with pytest.raises(FacevisError, match=f"'{missing}' is missing"):
        triangle_quality(mesh)


def test_empty_face_region_is_refused(mesh995):
    scan = cylinder_scan(100.0, lg=(10, 40), lt=LT_WIN)              # valid far from the mesh
    with pytest.raises(InputError, match="empty face region"):
        fit_report(scan, mesh995)


def test_non_triangle_meshes_are_refused(scan100):
    quads = pv.Plane()                                               # quads
    quads.point_data["theta"] = np.zeros(quads.n_points)
    quads.point_data["height"] = np.zeros(quads.n_points)
    with pytest.raises(InputError, match="triangles only"):
        face_region(scan100, quads)
    with pytest.raises(InputError, match="expected a pyvista.PolyData"):
        scan_to_mesh_distance(np.zeros((1, 3)), "mesh.vtp")
    with pytest.raises(InputError, match=r"\(n, 3\)"):
        scan_to_mesh_distance(np.zeros((4, 2)), pv.Sphere())


def test_true_markers_need_marker_names(scan100, mesh995):
    mesh = mesh995.copy()
    mesh.field_data.clear()
    with pytest.raises(InputError, match="marker_names"):
        fit_report(scan100, mesh, true_markers={"ULC": [0, 0, 0]}, crosscheck=False)
    marker = mesh995.point_data["marker"].copy()
    marker[10] = 0
    named = mesh995.copy()
    named.point_data["marker"] = marker
    with pytest.raises(InputError, match="matches a true marker"):
        fit_report(scan100, named, true_markers={"XYZ": [0, 0, 0]}, crosscheck=False)


# ---------------------------------------------------------------------------------------------
# the digital speaker


@pytest.fixture(scope="module")
def speaker_scan(speaker_dir):
    return read_scan(speaker_dir / "scans" / "neutral.echo")


@pytest.fixture(scope="module")
def speaker_mesh(speaker_scan):
    return subsampled_scan_mesh(speaker_scan, step=4)


def test_speaker_scan_against_its_own_coarse_resampling(speaker_scan, speaker_mesh):
    report = fit_report(speaker_scan, speaker_mesh)
    d = report["distance"]
    # nodes sit on scan samples, so what is left is the scanner's noise and the chordal error of a 4-sample grid
    assert 0.02 < d["rms"] < 0.4 and d["p95"] < 1.0
    assert report["face_region"]["n_samples"] > 0.9 * speaker_scan.n_valid
    assert report["triangles"]["n_flipped"] == 0 and report["triangles"]["n_degenerate"] == 0
    assert report["void"]["n_nodes"] == 0
    cc = report["crosscheck"]
    assert abs(cc["rms_diff"]) < 1e-5 and abs(cc["max_diff"]) < 1e-5 and cc["max_abs_point_diff"] < 1e-5
    # the nodes themselves are scan samples: distance 0 there
    region = face_region(speaker_scan, speaker_mesh)
    lg = np.rint(speaker_mesh.point_data["theta"] / speaker_scan.lgincr).astype(int)
    lt = np.rint(speaker_mesh.point_data["height"] / speaker_scan.ltincr).astype(int) + speaker_scan.nlt // 2
    assert region[lg, lt].all()
    assert np.abs(scan_to_mesh_distance(speaker_mesh.points, speaker_mesh)).max() < 1e-9


def test_speaker_marker_nodes_against_the_truth(speaker_dir, speaker_scan):
    truth = json.loads((speaker_dir / "truth" / "scans.json").read_text())["neutral"]["markers"]
    names = sorted(truth)
    mesh = subsampled_scan_mesh(speaker_scan, step=2)
    # mark the node nearest to each true marker in (theta, height): its error is the scan's own error there,
    # at most the grid's half diagonal in the surface plus the scan noise
    theta, height = mesh.point_data["theta"], mesh.point_data["height"]
    marker = np.full(mesh.n_points, -1, np.int32)
    for k, name in enumerate(names):
        t = truth[name]
        marker[np.argmin(((theta - t["theta"]) * 100) ** 2 + (height - t["height"]) ** 2)] = k
    mesh.point_data["marker"] = marker
    mesh.field_data["marker_names"] = np.array(names)
    report = fit_report(speaker_scan, mesh, true_markers={n: truth[n]["xyz"] for n in names}, crosscheck=False)
    m = report["markers"]
    assert m["n_markers"] == len(names)
    assert m["rms_mm"] < 2.0
