"""Float range images with a JSON sidecar: exact round trip, layout, validation, atomic pairs."""

from __future__ import annotations

import json
import os

import numpy as np
import OpenImageIO as oiio
import pytest

from facevis import CylindricalScan, FileFormatError, InputError
from facevis.echo import read_echo
from facevis.rangeimage import (
    RANGE_IMAGE_FORMAT,
    read_range_image,
    sidecar_path,
    write_range_image,
)


@pytest.fixture()
def scan():
    rng = np.random.default_rng(2)
    radius = rng.uniform(40.0, 160.0, (40, 25)).astype(np.float32).astype(np.float64)
    radius[rng.random(radius.shape) < 0.25] = np.nan
    return CylindricalScan(radius=radius, lgincr=2 * np.pi / 40, ltincr=0.8, lg_window=(2, 30), lt_window=(1, 20),
                           header={"NAME": "demo", "FILLED": "1"}, name="demo", rshift=2)


@pytest.mark.parametrize("ext", [".exr", ".tif", ".tiff"])
def test_round_trip_is_exact_in_float32(ext, scan, tmp_path):
    back = read_range_image(write_range_image(scan, tmp_path / f"r{ext}"))
    np.testing.assert_array_equal(back.radius, scan.radius)          # NaN == NaN for assert_array_equal
    assert back.radius.dtype == np.float64
    assert back.lgincr == scan.lgincr and back.ltincr == scan.ltincr
    assert back.lg_window == (2, 30) and back.lt_window == (1, 20)
    assert back.header == scan.header and back.name == "demo" and back.rshift == 2


def test_fran_round_trip_keeps_float32_radii(fran_dir, tmp_path):
    fran = read_echo(fran_dir / "fran_cut.echo")
    back = read_range_image(write_range_image(fran, tmp_path / "fran.exr"))
    np.testing.assert_array_equal(back.radius, fran.radius.astype(np.float32))
    assert np.nanmax(np.abs(back.radius - fran.radius)) < 1e-5
    assert back.header == fran.header


def test_image_layout_is_row_nlg_minus_1_minus_lg(scan, tmp_path):
    path = write_range_image(scan, tmp_path / "r.exr")
    inp = oiio.ImageInput.open(str(path))
    spec = inp.spec()
    pixels = np.asarray(inp.read_image(0, 0, 0, 1, "float"))[:, :, 0]
    inp.close()
    assert (spec.width, spec.height, spec.nchannels) == (25, 40, 1)
    assert spec.format == oiio.TypeDesc("float")
    np.testing.assert_array_equal(pixels, scan.radius[::-1].astype(np.float32))


def test_sidecar_holds_the_grid(scan, tmp_path):
    path = write_range_image(scan, tmp_path / "r.tif")
    meta = json.loads(sidecar_path(path).read_text())
    assert sidecar_path(path).name == "r.tif.json"
    assert meta["format"] == RANGE_IMAGE_FORMAT and meta["version"] == 1
    assert (meta["nlg"], meta["nlt"], meta["rshift"], meta["name"]) == (40, 25, 2, "demo")
    assert meta["lgincr_rad"] == scan.lgincr and meta["ltincr_mm"] == 0.8
    assert meta["lg_window"] == [2, 30] and meta["lt_window"] == [1, 20]
    assert meta["units"] == {"radius": "mm", "lgincr": "rad", "ltincr": "mm"}
    assert "NLG-1-lg" in meta["layout"] and meta["header"] == scan.header


def _edit_sidecar(path, edit):
    side = sidecar_path(path)
    meta = json.loads(side.read_text())
    edit(meta)
    side.write_text(json.dumps(meta))


BAD_SIDECARS = {
    "missing_key": (lambda m: m.pop("nlg"), "missing key(s) nlg"),
    "grid_not_matching_image": (lambda m: m.update(nlg=41), "sidecar r.exr.json gives the grid"),
    "wrong_format": (lambda m: m.update(format="something-else"), "expected 'facevis-range-image'"),
    "wrong_version": (lambda m: m.update(version=99), "version 99"),
    "wrong_type": (lambda m: m.update(ltincr_mm="0.8"), "expected a number"),
    "wrong_units": (lambda m: m.update(units={"radius": "m", "lgincr": "rad", "ltincr": "mm"}), "units"),
    "window_outside_grid": (lambda m: m.update(lt_window=[0, 25]), "lt_window"),
}


@pytest.mark.parametrize("case", sorted(BAD_SIDECARS))
def test_wrong_sidecar_is_refused_naming_the_file(case, scan, tmp_path):
    edit, expected = BAD_SIDECARS[case]
    path = write_range_image(scan, tmp_path / "r.exr")
    _edit_sidecar(path, edit)
    with pytest.raises(FileFormatError) as info:
        read_range_image(path)
    message = str(info.value)
    assert "r.exr" in message and expected in message


def test_missing_sidecar_is_refused(scan, tmp_path):
    path = write_range_image(scan, tmp_path / "r.exr")
    sidecar_path(path).unlink()
    with pytest.raises(FileFormatError, match=r"r\.exr: its JSON sidecar r\.exr\.json is missing"):
        read_range_image(path)


def test_sidecar_that_is_not_json_is_refused(scan, tmp_path):
    path = write_range_image(scan, tmp_path / "r.exr")
    sidecar_path(path).write_text("{nlg: 40")
    with pytest.raises(FileFormatError, match=r"r\.exr\.json: not valid JSON"):
        read_range_image(path)


def test_non_float_image_is_refused(scan, tmp_path):
    path = tmp_path / "r.tif"
    write_range_image(scan, path)
    out = oiio.ImageOutput.create(str(path))
    out.open(str(path), oiio.ImageSpec(25, 40, 1, "uint16"))
    out.write_image(np.zeros((40, 25, 1), np.uint16))
    out.close()
    with pytest.raises(FileFormatError, match="float32"):
        read_range_image(path)


def test_failed_image_write_leaves_nothing(scan, tmp_path, monkeypatch):
    import facevis.rangeimage as ri

    def boom(*args):
        raise FileFormatError(tmp_path / "r.exr", "disk full")

    monkeypatch.setattr(ri, "_write_float_image", boom)
    with pytest.raises(FileFormatError, match="disk full"):
        write_range_image(scan, tmp_path / "r.exr")
    assert list(tmp_path.iterdir()) == []


def test_failed_sidecar_rename_removes_the_image_too(scan, tmp_path, monkeypatch):
    import facevis._atomic as atomic

    real_replace = os.replace

    def replace(src, dst):
        if str(dst).endswith(".json"):
            raise OSError(28, "No space left on device")
        return real_replace(src, dst)

    monkeypatch.setattr(atomic.os, "replace", replace)
    with pytest.raises(OSError):
        write_range_image(scan, tmp_path / "r.exr")
    assert list(tmp_path.iterdir()) == []


def test_unknown_extension_is_refused(scan, tmp_path):
    with pytest.raises(InputError, match=r"\.png"):
        write_range_image(scan, tmp_path / "r.png")
    assert list(tmp_path.iterdir()) == []


def test_missing_image_is_refused(tmp_path):
    with pytest.raises(FileFormatError, match="no such range image file"):
        read_range_image(tmp_path / "none.exr")


def test_write_does_not_mutate_the_scan(scan, tmp_path):
    before = scan.radius.copy()
    write_range_image(scan, tmp_path / "r.exr")
    np.testing.assert_array_equal(scan.radius, before)
