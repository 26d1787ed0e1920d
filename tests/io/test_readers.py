"""The VTK layer of scan reading: CylindricalScanReader, the grid functions and the pyvista.read entry point."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import pyvista as pv
from _damage import damaged_bytes as _damaged_bytes
from _damage import fifo as _fifo
from vtkmodules.vtkFiltersCore import vtkThreshold
from vtkmodules.vtkFiltersGeometry import vtkImageDataGeometryFilter

from facevis import CylindricalScan, FacevisError, FileFormatError, InputError
from facevis.io.readers import (
    CylindricalScanReader,
    _run,
    grid_to_scan,
    pyvista_read_scan,
    read_scan_grid,
    scan_to_grid,
)
from facevis.io.scans import read_scan, scan_to_mesh, write_scan

FRAN = Path(__file__).resolve().parents[2] / "sample_data" / "fran"
ECHO = FRAN / "fran_cut.echo"
PPM = FRAN / "fran_cut.ppm"


@pytest.fixture(scope="module")
def fran():
    return read_scan(ECHO, texture=PPM)


@pytest.fixture(scope="module")
def fran_grid():
    return read_scan_grid(ECHO, texture=PPM)


class CountingReader(CylindricalScanReader):
    def __init__(self):
        super().__init__()
        self.n_data = 0

    def RequestData(self, request, inInfo, outInfo):  # noqa: N802, N803
        self.n_data += 1
        return super().RequestData(request, inInfo, outInfo)


def _grid_array(grid, name, nlg, nlt):
    """A point array of the grid back in the (nlg, nlt[, k]) numpy layout."""
    a = np.asarray(grid.point_data[name])
    return a.reshape((nlt, nlg) + a.shape[1:]).swapaxes(0, 1)


# --------------------------------------------------------------------------------------------- port 0: the grid

def test_grid_holds_the_arrays_of_read_scan(fran, fran_grid):
    g = fran_grid
    assert isinstance(g, pv.ImageData)
    assert g.dimensions == (512, 512, 1)
    assert g.spacing == pytest.approx((fran.lgincr, fran.ltincr, 1.0), abs=0)
    assert g.origin == pytest.approx((0.0, -256 * 0.8, 0.0))
    radius = _grid_array(g, "radius", 512, 512)
    assert radius.dtype == np.float64
    np.testing.assert_array_equal(radius, fran.radius)          # NaN where void, on both sides
    valid = _grid_array(g, "valid", 512, 512)
    assert valid.dtype == np.uint8
    assert int(valid.sum()) == 115_164
    np.testing.assert_array_equal(valid.astype(bool), fran.valid)
    np.testing.assert_array_equal(_grid_array(g, "rgb", 512, 512), fran.texture)
    assert g.point_data.active_scalars_name == "radius"


def test_grid_points_are_theta_and_height(fran, fran_grid):
    pts = fran_grid.points.reshape(512, 512, 3).swapaxes(0, 1)       # [lg, lt]
    np.testing.assert_allclose(pts[:, 0, 0], fran.theta, atol=1e-12)
    np.testing.assert_allclose(pts[0, :, 1], fran.height, atol=1e-9)


def test_grid_texture_coordinates_are_the_mesh_convention(fran_grid):
    tc = _grid_array(fran_grid, fran_grid.point_data.active_texture_coordinates_name, 512, 512)
    lg, lt = 100, 300
    np.testing.assert_allclose(tc[lg, lt], [lt / 511, lg / 511], rtol=1e-6)
    assert fran_grid.active_texture_coordinates.shape == (512 * 512, 2)


def test_grid_field_data_keep_the_grid_and_the_header(fran, fran_grid):
    fd = fran_grid.field_data
    assert list(fd["name"]) == ["fran_cut"]
    assert float(fd["lgincr"][0]) == fran.lgincr
    assert float(fd["ltincr"][0]) == fran.ltincr
    assert int(fd["rshift"][0]) == 3
    assert list(fd["lg_window"]) == [180, 314]
    assert list(fd["lt_window"]) == [119, 314]
    assert list(fd["header"]) == [f"{k}={v}" for k, v in fran.header.items()]


def test_grid_without_texture_has_no_rgb():
    g = read_scan_grid(ECHO)
    assert "rgb" not in g.point_data
    assert "radius" in g.point_data


def test_range_image_is_read_like_the_echo(tmp_path, fran):
    exr = write_scan(fran, tmp_path / "fran.exr")
    g = read_scan_grid(exr)
    np.testing.assert_array_equal(_grid_array(g, "radius", 512, 512), read_scan(exr).radius)
    np.testing.assert_allclose(_grid_array(g, "radius", 512, 512), fran.radius, rtol=1e-7)
    assert list(g.field_data["lg_window"]) == [180, 314]


# --------------------------------------------------------------------------------------------- port 1: the surface

def test_surface_is_scan_to_mesh(fran):
    reader = CylindricalScanReader()
    reader.SetFileName(ECHO)
    reader.SetTextureFileName(PPM)
    reader.Update()
    reader.raise_error()
    surface = pv.wrap(reader.GetOutputDataObject(1))
    mesh = scan_to_mesh(fran)
    assert surface.n_points == mesh.n_points == 115_164
    assert surface.n_cells == mesh.n_cells
    np.testing.assert_array_equal(surface.points, mesh.points)
    np.testing.assert_array_equal(surface.regular_faces, mesh.regular_faces)
    assert set(surface.point_data.keys()) == set(mesh.point_data.keys())
    for name in mesh.point_data.keys():
        np.testing.assert_array_equal(surface.point_data[name], mesh.point_data[name])
    np.testing.assert_array_equal(surface.active_texture_coordinates, mesh.active_texture_coordinates)
    np.testing.assert_array_equal(surface.active_normals, mesh.active_normals)


def test_pyvista_read_goes_through_the_entry_point():
    mesh = pv.read(ECHO)
    assert isinstance(mesh, pv.PolyData)
    assert mesh.n_points == 115_164
    assert "rgb" not in mesh.point_data
    regs = {r.extension: r.source for r in pv.registered_readers()}
    assert regs[".echo"] == "facevis.io.readers:pyvista_read_scan"


def test_pyvista_read_passes_the_texture_on(fran):
    mesh = pv.read(str(ECHO), texture=PPM)
    np.testing.assert_array_equal(mesh.point_data["rgb"], scan_to_mesh(fran).point_data["rgb"])


def test_pyvista_read_scan_returns_an_independent_mesh():
    a = pyvista_read_scan(ECHO)
    b = pyvista_read_scan(ECHO)
    a.points[:] = 0.0
    assert np.abs(b.points).max() > 50.0


# --------------------------------------------------------------------------------------------- pipeline behaviour

def test_pipeline_executes_once_and_again_when_the_file_changes(tmp_path, fran):
    other = write_scan(CylindricalScan(fran.radius[:, ::-1].copy(), lgincr=fran.lgincr, ltincr=fran.ltincr,
                                       rshift=3, name="flipped"), tmp_path / "flipped.echo")
    reader = CountingReader()
    reader.SetFileName(ECHO)
    reader.Update()
    assert reader.n_data == 1
    reader.Update()
    assert reader.n_data == 1
    mtime = reader.GetMTime()
    reader.SetFileName(str(ECHO))            # the same file, as str instead of Path
    reader.SetTextureFileName(None)          # unchanged
    assert reader.GetMTime() == mtime
    reader.Update()
    assert reader.n_data == 1
    reader.SetFileName(other)
    assert reader.GetMTime() > mtime
    assert reader.GetFileName() == str(other)
    reader.Update()
    assert reader.n_data == 2
    radius = np.asarray(pv.wrap(reader.GetOutputDataObject(0)).point_data["radius"]).reshape(512, 512).T
    np.testing.assert_array_equal(radius, fran.radius[:, ::-1])
    reader.SetTextureFileName(PPM)
    assert reader.GetTextureFileName() == str(PPM)
    reader.Update()
    assert reader.n_data == 3


def test_reader_chains_with_vtk_filters_on_port_0(fran):
    reader = CylindricalScanReader()
    reader.SetFileName(ECHO)
    threshold = vtkThreshold()
    threshold.SetInputConnection(reader.GetOutputPort(0))
    threshold.SetInputArrayToProcess(0, 0, 0, 0, "valid")
    threshold.SetUpperThreshold(0.5)
    threshold.SetThresholdFunction(vtkThreshold.THRESHOLD_UPPER)     # keep valid >= 0.5
    threshold.SetAllScalars(True)
    threshold.Update()
    cells = threshold.GetOutput().GetNumberOfCells()
    v = fran.valid
    assert cells == int(np.count_nonzero(v[:-1, :-1] & v[1:, :-1] & v[:-1, 1:] & v[1:, 1:]))

    geometry = vtkImageDataGeometryFilter()
    geometry.SetInputConnection(reader.GetOutputPort(0))
    geometry.Update()
    assert geometry.GetOutput().GetNumberOfPoints() == 512 * 512


def test_reader_chains_with_the_shift_operator():
    reader = CylindricalScanReader()
    reader.SetFileName(ECHO)
    geometry = vtkImageDataGeometryFilter()
    out = (reader >> geometry).update().output
    assert out.GetNumberOfPoints() == 512 * 512


def test_whole_extent_is_known_before_the_data(fran):
    from vtkmodules.vtkCommonExecutionModel import vtkStreamingDemandDrivenPipeline as SDDP

    reader = CountingReader()
    reader.SetFileName(ECHO)
    reader.UpdateInformation()
    info = reader.GetOutputInformation(0)
    assert info.Get(SDDP.WHOLE_EXTENT()) == (0, 511, 0, 511, 0, 0)
    assert reader.n_data == 0


# --------------------------------------------------------------------------------------------- errors

def _damaged(tmp_path, how):
    data = bytearray(ECHO.read_bytes())
    path = tmp_path / f"{how}.echo"
    if how == "truncated":
        path.write_bytes(bytes(data[: len(data) // 2]))
    elif how == "no_signature":
        path.write_bytes(b"Not a scan\n" + bytes(data[25:]))
    elif how == "bad_field":
        path.write_bytes(bytes(data).replace(b"NLG=512", b"NLG=5x2", 1))
    return path


@pytest.mark.parametrize("how", ["truncated", "no_signature", "bad_field"])
def test_damaged_echo_raises_a_facevis_error_naming_the_file(tmp_path, how, capfd):
    path = _damaged(tmp_path, how)
    with pytest.raises(FileFormatError) as exc:
        read_scan_grid(path)
    assert str(path) in str(exc.value)
    with pytest.raises(FacevisError, match=str(path.name)):
        pv.read(path)
    err = capfd.readouterr().err
    assert "Traceback" not in err and "ERROR" not in err


def test_damaged_echo_gives_empty_outputs_in_a_pipeline(tmp_path):
    reader = CylindricalScanReader()
    reader.SetFileName(ECHO)
    reader.Update()
    assert reader.GetOutputDataObject(1).GetNumberOfPoints() == 115_164
    reader.SetFileName(_damaged(tmp_path, "truncated"))
    reader.Update()
    assert isinstance(reader.error, FileFormatError)
    assert reader.GetOutputDataObject(0).GetNumberOfPoints() == 0
    assert reader.GetOutputDataObject(1).GetNumberOfPoints() == 0
    reader.SetFileName(ECHO)                 # and it recovers
    reader.Update()
    assert reader.error is None
    assert reader.GetOutputDataObject(1).GetNumberOfPoints() == 115_164



@pytest.mark.parametrize("name", ["pipe.echo", "pipe.exr", "pipe.tif"])
def test_a_named_pipe_is_refused_before_the_pipeline_opens_it(name, tmp_path):
    path = _fifo(tmp_path / name)
    with pytest.raises(FileFormatError, match=f"{name}: is a named pipe"):
        read_scan_grid(path)
    reader = CylindricalScanReader()
    reader.SetFileName(path)
    reader.UpdateInformation()                 # RequestInformation reads the header: it must not block either
    assert isinstance(reader.error, FileFormatError) and "named pipe" in str(reader.error)
    (tmp_path / "dir.echo").mkdir()
    with pytest.raises(FileFormatError, match="dir.echo: is a directory, expected an echo file"):
        pyvista_read_scan(tmp_path / "dir.echo")


@pytest.mark.parametrize("old, new, expected", [
    (b"LGINCR=12272\n", b"LGINCR=2000000000\n", "covers at most one turn"),
    (b"NLT=512\n", b"NLT=999999\n", "NLT=999999 must be 1..16384"),
])
def test_implausible_header_is_refused_when_the_pipeline_asks_for_the_extent(old, new, expected, tmp_path, capfd):
    path = tmp_path / "bad.echo"
    path.write_bytes(ECHO.read_bytes().replace(old, new, 1))
    reader = CylindricalScanReader()
    reader.SetFileName(path)
    reader.UpdateInformation()
    assert isinstance(reader.error, FileFormatError) and expected in str(reader.error)
    with pytest.raises(FacevisError, match=expected):
        pv.read(path)
    assert capfd.readouterr().err == ""


def test_missing_files_and_unknown_extensions(tmp_path):
    with pytest.raises(FileFormatError, match="no such file"):
        read_scan_grid(tmp_path / "missing.echo")
    with pytest.raises(FileFormatError, match="unknown scan file extension"):
        read_scan_grid(tmp_path / "scan.xyz")
    with pytest.raises(FileFormatError, match="missing.ppm"):
        read_scan_grid(ECHO, texture=tmp_path / "missing.ppm")
    reader = CylindricalScanReader()
    reader.Update()
    with pytest.raises(InputError, match="no file name"):
        reader.raise_error()


# --------------------------------------------------------------------------------------------- scan <-> grid

def test_grid_round_trip_is_exact(fran):
    back = grid_to_scan(scan_to_grid(fran))
    np.testing.assert_array_equal(back.radius, fran.radius)
    assert back.radius.dtype == np.float64
    np.testing.assert_array_equal(back.texture, fran.texture)
    assert back.texture.dtype == np.uint8
    assert (back.lgincr, back.ltincr, back.rshift, back.name) == (fran.lgincr, fran.ltincr, 3, "fran_cut")
    assert (back.lg_window, back.lt_window) == ((180, 314), (119, 314))
    assert back.header == fran.header
    assert list(back.header) == list(fran.header)


def test_grid_round_trip_of_a_small_odd_scan():
    rng = np.random.default_rng(7)
    r = rng.uniform(50, 150, (7, 5))
    r[2, 3] = np.nan
    tex = rng.integers(0, 256, (7, 5, 3), dtype=np.uint8)
    scan = CylindricalScan(r, lgincr=0.123456789, ltincr=0.7, lg_window=(1, 5), lt_window=(0, 3),
                           header={"NAME": "odd", "NOTE": "a=b"}, texture=tex, name="odd", rshift=2)
    grid = scan_to_grid(scan)
    assert grid.origin[1] == pytest.approx(-2 * 0.7)
    back = grid_to_scan(grid)
    np.testing.assert_array_equal(back.radius, r)
    np.testing.assert_array_equal(back.texture, tex)
    assert back.header == {"NAME": "odd", "NOTE": "a=b"}
    assert (back.lg_window, back.lt_window, back.lgincr, back.rshift) == ((1, 5), (0, 3), 0.123456789, 2)


def test_scan_to_grid_does_not_modify_or_share_the_scan(fran):
    before = fran.radius.copy()
    grid = scan_to_grid(fran)
    grid.point_data["radius"][:] = 0.0
    np.testing.assert_array_equal(fran.radius, before)


def test_grid_to_scan_without_field_data_uses_the_spacing():
    image = pv.ImageData(dimensions=(4, 3, 1), spacing=(0.5, 2.0, 1.0))
    image.point_data["radius"] = np.arange(12.0)
    scan = grid_to_scan(image)
    assert scan.radius.shape == (4, 3)
    assert scan.radius[1, 2] == 1 + 2 * 4
    assert (scan.lgincr, scan.ltincr, scan.header, scan.texture) == (0.5, 2.0, {}, None)


def test_grid_to_scan_refuses_what_is_not_a_scan_grid():
    with pytest.raises(InputError, match="radius"):
        grid_to_scan(pv.ImageData(dimensions=(4, 3, 1)))
    with pytest.raises(InputError, match="dimensions"):
        grid_to_scan(pv.ImageData(dimensions=(4, 3, 2)))
    with pytest.raises(InputError, match="vtkImageData"):
        grid_to_scan(pv.Sphere())
    with pytest.raises(InputError, match="CylindricalScan"):
        scan_to_grid(np.zeros((4, 4)))


def test_grid_to_scan_without_copy_views_the_image_arrays():
    rng = np.random.default_rng(5)
    radius = rng.uniform(80, 120, (12, 7))
    radius[3, 4] = np.nan
    texture = rng.integers(0, 256, (12, 7, 3), dtype=np.uint8)
    grid = scan_to_grid(CylindricalScan(radius, lgincr=0.1, ltincr=0.7, texture=texture, name="v"))
    copied = grid_to_scan(grid)
    viewed = grid_to_scan(grid, copy=False)
    for scan in (copied, viewed):
        np.testing.assert_array_equal(scan.radius, radius)
        np.testing.assert_array_equal(scan.texture, texture)
    assert np.shares_memory(viewed.radius, grid.point_data["radius"])
    assert np.shares_memory(viewed.texture, grid.point_data["rgb"])
    assert not np.shares_memory(copied.radius, grid.point_data["radius"])
    # the texture coordinates of every grid point: s along the height, t along the longitude
    tc = np.asarray(grid.active_texture_coordinates).reshape(7, 12, 2)
    np.testing.assert_allclose(tc[:, :, 0], np.arange(7)[:, None] / 6 + 0 * tc[:, :, 0], atol=1e-7)
    np.testing.assert_allclose(tc[:, :, 1], np.arange(12)[None, :] / 11 + 0 * tc[:, :, 1], atol=1e-7)


def test_grid_to_scan_copies_are_c_ordered():
    scan = CylindricalScan(np.arange(12.0).reshape(4, 3), lgincr=0.5, ltincr=1.0,
                           texture=np.zeros((4, 3, 3), np.uint8))
    back = grid_to_scan(scan_to_grid(scan))
    assert back.radius.flags["C_CONTIGUOUS"] and back.texture.flags["C_CONTIGUOUS"]



def test_damaged_bytes_give_a_grid_or_one_clear_error(tmp_path, capfd):
    hypothesis = pytest.importorskip("hypothesis")
    data = ECHO.read_bytes()
    path = tmp_path / "damaged.echo"
    reader = CylindricalScanReader()            # one reader for all: it must recover after each bad file
    reader.SetFileName(path)

    @hypothesis.settings(max_examples=40, deadline=None, database=None)
    @hypothesis.given(_damaged_bytes(hypothesis.strategies, data, hot=255))
    def check(damaged):
        path.write_bytes(damaged)
        reader.Modified()
        try:
            grid = _run(reader, 0)
        except FileFormatError as exc:
            assert str(exc).startswith(f"{path}: ") and "\n" not in str(exc)
            assert reader.GetOutputDataObject(0).GetNumberOfPoints() == 0
        else:
            nlg, nlt, _ = grid.dimensions
            assert grid.n_points == nlg * nlt and np.nanmax(grid.point_data["radius"]) > 0

    check()
    assert capfd.readouterr().err == ""
