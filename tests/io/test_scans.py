"""Scans as meshes: every valid sample, exact geometry, outward triangles, mesh files, a front render."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import pyvista as pv
from _damage import fifo as _fifo

from facevis import CylindricalScan, FileFormatError, InputError
from facevis.io.echo import read_echo
from facevis.io.rangeimage import write_range_image
from facevis.io.scans import (
    SCAN_EXTENSIONS,
    SCAN_FORMATS,
    covers_full_circle,
    grid_triangles,
    read_scan,
    read_scan_shape,
    scan_summary,
    scan_to_mesh,
    write_mesh,
    write_scan,
)


@pytest.fixture(scope="module")
def fran(fran_dir):
    return read_echo(fran_dir / "fran_cut.echo", texture=fran_dir / "fran_cut.ppm")


@pytest.fixture(scope="module")
def fran_mesh(fran):
    return scan_to_mesh(fran)


def naive_triangles(valid: np.ndarray, wrap: bool) -> set:
    """The triangulation rule, written out loop by loop over grid samples."""
    nlg, nlt = valid.shape
    index = {}
    for lg, lt in zip(*np.nonzero(valid)):
        index[(int(lg), int(lt))] = len(index)
    tris = set()
    for lg in range(nlg if wrap else nlg - 1):
        for lt in range(nlt - 1):
            n = (lg + 1) % nlg
            a, b, c, d = (lg, lt), (n, lt), (n, lt + 1), (lg, lt + 1)
            ok = [q in index for q in (a, b, c, d)]
            if all(ok):
                found = [(a, d, c), (a, c, b)]
            elif sum(ok) == 3:
                found = [tuple(q for q in (a, d, c, b) if q in index)]
            else:
                found = []
            tris.update(tuple(index[q] for q in t) for t in found)
    return tris


def canonical(tris) -> set:
    """Triangles up to rotation of their corners (the winding is kept)."""
    out = set()
    for t in tris:
        t = tuple(int(v) for v in t)
        k = t.index(min(t))
        out.add(t[k:] + t[:k])
    return out


# ------------------------------------------------------------------------------------------ triangulation

@pytest.mark.parametrize("wrap", [False, True])
def test_triangles_match_the_written_rule(wrap):
    valid = np.random.default_rng(3).random((9, 7)) < 0.7
    tris = grid_triangles(valid, wrap=wrap)
    assert len(tris) == len(canonical(tris))
    assert canonical(tris) == canonical(naive_triangles(valid, wrap))


def test_quads_with_three_valid_corners_give_one_triangle():
    for missing in itertools.product(range(2), range(2)):
        valid = np.ones((2, 2), bool)
        valid[missing] = False
        assert grid_triangles(valid).shape == (1, 3)
    assert grid_triangles(np.eye(2, dtype=bool)).shape == (0, 3)


def cylinder(nlg=64, nlt=20, radius=100.0, lgincr=None, **kw):
    lgincr = 2 * np.pi / nlg if lgincr is None else lgincr
    return CylindricalScan(np.full((nlg, nlt), radius), lgincr=lgincr, ltincr=1.0, **kw)


def triangle_normals(mesh):
    tri = mesh.regular_faces
    p = mesh.points
    return np.cross(p[tri[:, 1]] - p[tri[:, 0]], p[tri[:, 2]] - p[tri[:, 0]]), p[tri].mean(axis=1)


def test_full_circle_is_closed_and_every_normal_points_outward():
    scan = cylinder()
    mesh = scan_to_mesh(scan)
    assert mesh.n_cells == 2 * 64 * 19                  # the seam lg 63 -> 0 is stitched
    normals, centres = triangle_normals(mesh)
    radial = centres * [1.0, 0.0, 1.0]
    assert np.all(np.einsum("ij,ij->i", normals, radial) > 0)
    pn = mesh.point_data["Normals"]
    assert np.all(np.einsum("ij,ij->i", pn, mesh.points * [1.0, 0.0, 1.0]) > 0)
    assert mesh.n_open_edges == 2 * 64                  # only the top and bottom rims are open


def test_partial_circle_is_not_wrapped():
    scan = cylinder(nlg=30, lgincr=0.05)
    assert not covers_full_circle(30, 0.05)
    assert scan_to_mesh(scan).n_cells == 2 * 29 * 19


def test_fran_covers_the_full_circle(fran):
    assert covers_full_circle(fran.nlg, fran.lgincr)


def test_isolated_samples_are_points_without_triangles():
    r = np.full((5, 5), np.nan)
    r[1, 1] = 90.0
    r[3, 4] = 95.0
    mesh = scan_to_mesh(CylindricalScan(r, lgincr=0.1, ltincr=1.0))
    assert mesh.n_points == 2 and mesh.n_cells == 0
    np.testing.assert_allclose(np.hypot(mesh.points[:, 0], mesh.points[:, 2]), [90.0, 95.0])


def test_theta_beyond_pi_is_on_the_viewers_left():
    r = np.full((8, 3), 100.0)
    mesh = scan_to_mesh(CylindricalScan(r, lgincr=2 * np.pi / 8, ltincr=1.0))
    lg = mesh.point_data["lg"]
    assert np.all(mesh.points[lg == 4, 2] > 99.9)         # theta = pi faces +z
    assert np.all(mesh.points[lg == 5, 0] < 0)            # theta > pi: x < 0, the viewer's left


# ------------------------------------------------------------------------------------------ Fran mesh

def test_fran_mesh_reproduces_every_valid_sample(fran, fran_mesh):
    mesh = fran_mesh
    assert mesh.n_points == fran.n_valid == 115_164
    assert mesh.points.dtype == np.float64
    lg, lt = mesh.point_data["lg"], mesh.point_data["lt"]
    assert lg.dtype == np.int32 and lt.dtype == np.int32
    x, y, z = mesh.points.T
    np.testing.assert_allclose(np.hypot(x, z), fran.radius[lg, lt], rtol=0, atol=1e-3 * 1e-3)
    np.testing.assert_allclose(y, fran.height[lt], rtol=0, atol=1e-6)
    np.testing.assert_array_equal(mesh.point_data["radius"], fran.radius[lg, lt])
    assert np.all(fran.valid[lg, lt])
    assert len(set(zip(lg.tolist(), lt.tolist()))) == mesh.n_points


def test_fran_texture_coordinates_and_colours(fran, fran_mesh):
    tc = fran_mesh.active_texture_coordinates
    assert tc.shape == (fran.n_valid, 2)
    assert tc.min() >= 0.0 and tc.max() <= 1.0
    lg, lt = fran_mesh.point_data["lg"], fran_mesh.point_data["lt"]
    np.testing.assert_allclose(tc[:, 0], lt / 511, atol=1e-6)
    np.testing.assert_allclose(tc[:, 1], lg / 511, atol=1e-6)
    rgb = fran_mesh.point_data["rgb"]
    assert rgb.dtype == np.uint8 and rgb.shape == (fran.n_valid, 3)
    np.testing.assert_array_equal(rgb, fran.texture[lg, lt])


def test_fran_triangles_mostly_face_away_from_the_axis(fran_mesh):
    normals, centres = triangle_normals(fran_mesh)
    outward = np.einsum("ij,ij->i", normals, centres * [1.0, 0.0, 1.0]) > 0
    assert outward.mean() > 0.95


def test_scan_to_mesh_does_not_mutate_the_scan(fran):
    before = fran.radius.copy(), fran.texture.copy()
    scan_to_mesh(fran)
    np.testing.assert_array_equal(fran.radius, before[0])
    np.testing.assert_array_equal(fran.texture, before[1])


# ------------------------------------------------------------------------------------------ files

@pytest.mark.parametrize("ext", [".vtp", ".vtk", ".ply", ".obj"])
def test_mesh_files_keep_the_points(ext, tmp_path):
    scan = cylinder(nlg=16, nlt=5, texture=np.full((16, 5, 3), 200, np.uint8))
    mesh = scan_to_mesh(scan)
    n_arrays = len(mesh.point_data)
    back = pv.read(write_mesh(mesh, tmp_path / f"m{ext}"))
    assert back.n_points == mesh.n_points and back.n_cells == mesh.n_cells
    np.testing.assert_allclose(back.points, mesh.points, atol=1e-4)
    assert len(mesh.point_data) == n_arrays                # the mesh is not modified
    if ext in (".vtp", ".vtk"):
        np.testing.assert_array_equal(back.point_data["lg"], mesh.point_data["lg"])
        np.testing.assert_array_equal(back.point_data["rgb"], mesh.point_data["rgb"])
    if ext == ".ply":
        assert "RGB" in back.point_data and np.all(back.point_data["RGB"] == 200)
    if ext in (".vtp", ".obj"):
        np.testing.assert_allclose(back.active_texture_coordinates, mesh.active_texture_coordinates, atol=1e-6)
    assert [p.name for p in tmp_path.iterdir()] == [f"m{ext}"]


def test_write_mesh_refuses_unknown_extension(tmp_path):
    with pytest.raises(InputError, match=r"\.stl"):
        write_mesh(pv.Sphere(), tmp_path / "m.stl")
    assert list(tmp_path.iterdir()) == []


def test_read_scan_dispatches_on_extension(fran_dir, tmp_path):
    echo = read_scan(fran_dir / "fran_cut.echo")
    assert echo.n_valid == 115_164
    path = write_range_image(echo, tmp_path / "fran.tiff")
    tif = read_scan(path, texture=fran_dir / "fran_cut.ppm")
    assert tif.n_valid == 115_164 and tif.texture.shape == (512, 512, 3)
    with pytest.raises(FileFormatError, match="unknown scan file extension"):
        read_scan(tmp_path / "fran.xyz")


def test_one_table_of_formats_reads_writes_and_reads_the_shape(fran_dir, tmp_path):
    echo = read_scan(fran_dir / "fran_cut.echo")
    assert set(SCAN_FORMATS) == set(SCAN_EXTENSIONS) == {".echo", ".exr", ".tif", ".tiff"}
    for ext in SCAN_EXTENSIONS:
        path = write_scan(echo, tmp_path / f"fran{ext}")
        assert read_scan_shape(path) == (echo.nlg, echo.nlt, echo.lgincr, echo.ltincr)
        assert SCAN_FORMATS[ext].read_shape(path) == read_scan_shape(path)
    with pytest.raises(FileFormatError, match=r"fran\.xyz: unknown scan file extension '\.xyz'; expected one of"):
        read_scan_shape(tmp_path / "fran.xyz")
    with pytest.raises(InputError, match=r"fran\.xyz: unknown scan file extension '\.xyz'; expected one of"):
        write_scan(echo, tmp_path / "fran.xyz")
    with pytest.raises(FileFormatError, match="pipe.echo: is a named pipe"):
        read_scan_shape(_fifo(tmp_path / "pipe.echo"))
    (tmp_path / "fran.exr.json").unlink()
    with pytest.raises(FileFormatError, match="fran.exr: its JSON sidecar fran.exr.json is missing"):
        read_scan_shape(tmp_path / "fran.exr")


@pytest.mark.parametrize("ext", [".echo", ".exr", ".tif", ".tiff"])
def test_read_scan_refuses_what_is_not_a_regular_file_of_every_kind(ext, fran_dir, tmp_path):
    with pytest.raises(FileFormatError, match=f"pipe{ext}: is a named pipe"):
        read_scan(_fifo(tmp_path / f"pipe{ext}"))
    (tmp_path / f"dir{ext}").mkdir()
    with pytest.raises(FileFormatError, match=f"dir{ext}: is a directory"):
        read_scan(tmp_path / f"dir{ext}")
    with pytest.raises(FileFormatError, match=f"texture{ext}.ppm: is a named pipe"):
        read_scan(fran_dir / "fran_cut.echo", texture=_fifo(tmp_path / f"texture{ext}.ppm"))


def test_summary_of_fran(fran):
    s = scan_summary(fran)
    assert (s["nlg"], s["nlt"], s["n_valid"]) == (512, 512, 115_164)
    assert s["r_min_mm"] == pytest.approx(51.5, abs=0.1) and s["r_max_mm"] == pytest.approx(141.2, abs=0.1)
    assert s["lg_window"] == [180, 314] and s["lt_window"] == [119, 314]
    assert s["void_fraction"] == pytest.approx(1 - 115_164 / 512**2)


# ------------------------------------------------------------------------------------------ rendering

def test_fran_renders_as_a_textured_face_from_the_front(fran, fran_mesh, tmp_path):
    from facevis.render.scans import render_front

    size = (240, 300)
    textured = render_front(fran_mesh, texture=fran.texture, window_size=size, path=tmp_path / "front.png")
    coloured = render_front(fran_mesh, window_size=size)
    assert textured.shape == (300, 240, 3) and (tmp_path / "front.png").is_file()
    background = np.all(textured > 250, axis=2)
    assert 0.3 < 1 - background.mean() < 0.95                  # the face fills much of the view
    face = textured[~background].astype(float)
    assert face.std() > 20                                     # not one flat colour
    # Skin in the middle of the picture: reddish, bright enough.
    mid = textured[120:180, 90:150].reshape(-1, 3).astype(float).mean(axis=0)
    assert mid[0] > mid[2] and mid[0] > 80
    # Texture coordinates and per-point colours put the same colour on the same place.
    assert np.abs(textured.astype(float) - coloured).mean() < 6
