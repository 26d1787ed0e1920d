"""Float range images with a JSON sidecar: exact round trip, layout, validation, atomic pairs."""

from __future__ import annotations

import dataclasses
import json
import os

import numpy as np
import OpenImageIO as oiio
import pytest
from _damage import damaged_bytes as _damaged_bytes
from _damage import fifo as _fifo

from facevis import CylindricalScan, FileFormatError, InputError
from facevis.io.echo import read_echo
from facevis.io.rangeimage import (
    MAX_SIDECAR_BYTES,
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
    "grid_not_matching_image": (lambda m: m.update(nlt=26), "sidecar r.exr.json gives the grid"),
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
    import facevis.io.rangeimage as ri

    def boom(*args):
        raise FileFormatError(tmp_path / "r.exr", "disk full")

    monkeypatch.setattr(ri, "_write_float_image", boom)
    with pytest.raises(FileFormatError, match="disk full"):
        write_range_image(scan, tmp_path / "r.exr")
    assert list(tmp_path.iterdir()) == []


def test_failed_sidecar_rename_removes_the_image_too(scan, tmp_path, monkeypatch):
    import facevis.files as atomic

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


# ------------------------------------------------------------------------------------------ implausible and damaged

def _edit_sidecar_text(path, old: str, new: str):
    side = sidecar_path(path)
    text = side.read_text()
    assert old in text
    side.write_text(text.replace(old, new, 1))


IMPLAUSIBLE_SIDECARS = {
    "nan_increment": (lambda m: m.update(lgincr_rad=float("nan")), "lgincr_rad = nan must be a positive step"),
    "infinite_increment": (lambda m: m.update(ltincr_mm=float("inf")), "ltincr_mm = inf must be a positive step"),
    "negative_increment": (lambda m: m.update(ltincr_mm=-0.8), "ltincr_mm = -0.8 must be a positive step"),
    "zero_increment": (lambda m: m.update(lgincr_rad=0), "lgincr_rad = 0 must be a positive step"),
    "more_than_one_turn": (lambda m: m.update(lgincr_rad=1e21), "cover 2.29183e+24 degrees"),
    "just_over_one_turn": (lambda m: m.update(lgincr_rad=2 * np.pi / 40 + 1e-6), "covers at most one turn"),
    "taller_than_10_m": (lambda m: m.update(ltincr_mm=800.0), "20 m high"),
    "huge_grid_before_allocating": (lambda m: m.update(nlg=10**9, lg_window=[0, 1]),
                                    "nlg = 1000000000 must be 1..16384"),
    "too_many_samples": (lambda m: m.update(nlg=16384, nlt=16384, lg_window=[0, 1], lt_window=[0, 1],
                                            lgincr_rad=1e-4), "more than the 67108864"),
    "integer_too_large_for_a_float": (lambda m: m.update(ltincr_mm=10**400), "ltincr_mm = 1000000"),
}


@pytest.mark.parametrize("case", sorted(IMPLAUSIBLE_SIDECARS))
def test_implausible_sidecar_numbers_are_refused(case, scan, tmp_path):
    edit, expected = IMPLAUSIBLE_SIDECARS[case]
    path = write_range_image(scan, tmp_path / "r.exr")
    _edit_sidecar(path, edit)
    with pytest.raises(FileFormatError) as info:
        read_range_image(path)
    message = str(info.value)
    assert message.startswith(f"{sidecar_path(path)}: ") and expected in message and "\n" not in message


@pytest.mark.parametrize("content, expected", [
    ("[" * 100_000 + "]" * 100_000, "nested too deeply"),
    ('{"nlg": ' + "9" * 5000 + "}", "not valid JSON: Exceeds the limit"),
    (b"\xff\xfe{}", "not UTF-8 text"),
    ("{" + " " * MAX_SIDECAR_BYTES + "}", "more than 1048576 bytes"),
])
def test_damaged_sidecar_text_is_refused(content, expected, scan, tmp_path):
    path = write_range_image(scan, tmp_path / "r.exr")
    side = sidecar_path(path)
    side.write_bytes(content if isinstance(content, bytes) else content.encode())
    with pytest.raises(FileFormatError, match=expected) as info:
        read_range_image(path)
    assert str(info.value).startswith(f"{side}: ")


def _write_pixels(path, pixels: np.ndarray):
    """Overwrite a range image's pixels with float32 values, bit for bit."""
    out = oiio.ImageOutput.create(str(path))
    h, w = pixels.shape
    spec = oiio.ImageSpec(w, h, 1, "float")
    spec.attribute("compression", "zip")
    assert out.open(str(path), spec)
    assert out.write_image(np.ascontiguousarray(pixels, dtype=np.float32).reshape(h, w, 1))
    out.close()


@pytest.mark.parametrize("ext", [".exr", ".tif"])
def test_signalling_nan_pixels_are_void_samples_without_a_warning(ext, scan, tmp_path):
    path = write_range_image(scan, tmp_path / f"r{ext}")
    pixels = scan.radius[::-1].astype(np.float32)
    pixels.view(np.uint32)[3, 4] = 0x7F800001          # a signalling NaN, as damaged bits give: numpy would warn
    _write_pixels(path, pixels)
    back = read_range_image(path)                       # filterwarnings=error: a RuntimeWarning would fail here
    void = np.isnan(scan.radius)
    void[scan.nlg - 1 - 3, 4] = True                    # pixel row 3 from the top is longitude nlg - 1 - 3
    np.testing.assert_array_equal(np.isnan(back.radius), void)
    np.testing.assert_array_equal(back.radius[~void], scan.radius[~void])


@pytest.mark.parametrize("change, expected", [
    (lambda r: np.where(np.isnan(r), r, np.inf), "holds infinite radii"),
    (lambda r: -np.abs(r), "no positive radius among its"),
    (lambda r: np.zeros_like(r), "the largest is 0 mm"),
    (lambda r: np.full_like(r, np.nan), "every sample is void"),
    (lambda r: r * 1000.0, "more than 10000 mm"),
])
def test_implausible_radii_in_the_image_are_refused(change, expected, scan, tmp_path):
    path = write_range_image(scan, tmp_path / "r.tif")
    with np.errstate(invalid="ignore"):
        _write_pixels(path, change(scan.radius[::-1]))
    with pytest.raises(FileFormatError, match=expected) as info:
        read_range_image(path)
    assert str(info.value).startswith(f"{path}: ")


@pytest.mark.parametrize("change, expected", [
    (lambda s: dataclasses.replace(s, lgincr=0.2), "cover"),
    (lambda s: dataclasses.replace(s, ltincr=1000.0), "high"),
    (lambda s: dataclasses.replace(s, radius=np.full_like(s.radius, np.nan)), "every sample is void"),
])
def test_a_scan_read_range_image_would_refuse_is_not_written(change, expected, scan, tmp_path):
    with pytest.raises(InputError, match=expected):
        write_range_image(change(scan), tmp_path / "r.exr")
    assert list(tmp_path.iterdir()) == []


def test_undecodable_library_message_is_one_printable_line(scan, tmp_path, capfd):
    path = write_range_image(scan, tmp_path / "r.exr")
    data = bytearray(path.read_bytes())
    data[data.index(b"\0", 8)] = 0xAE                 # the first attribute name runs on: OpenEXR quotes it, not UTF-8
    path.write_bytes(bytes(data))
    with pytest.raises(FileFormatError) as info:        # was UnicodeDecodeError from oiio.geterror()
        read_range_image(path)
    message = str(info.value)
    assert message.startswith(f"{path}: cannot read the image: ") and "\ufffd" in message
    assert message.isprintable()
    assert capfd.readouterr().err == "" and oiio.geterror() == ""


def test_damaged_tiff_messages_become_one_line(scan, tmp_path):
    path = write_range_image(scan, tmp_path / "r.tif")
    data = bytearray(path.read_bytes())
    for i in range(300, len(data) - 300, 37):           # the zip-compressed strips
        data[i] ^= 0xFF
    path.write_bytes(bytes(data))
    with pytest.raises(FileFormatError) as info:
        read_range_image(path)
    assert str(info.value).startswith(f"{path}: ") and "\n" not in str(info.value)



def test_what_is_not_a_regular_file_is_refused(scan, tmp_path):
    with pytest.raises(FileFormatError, match="pipe.exr: is a named pipe"):
        read_range_image(_fifo(tmp_path / "pipe.exr"))
    (tmp_path / "dir.tif").mkdir()
    with pytest.raises(FileFormatError, match="dir.tif: is a directory, expected a range image"):
        read_range_image(tmp_path / "dir.tif")
    path = write_range_image(scan, tmp_path / "r.exr")
    sidecar_path(path).unlink()
    _fifo(sidecar_path(path))
    with pytest.raises(FileFormatError, match="r.exr.json: is a named pipe"):
        read_range_image(path)
    sidecar_path(path).unlink()
    sidecar_path(path).mkdir()
    with pytest.raises(FileFormatError, match="r.exr.json: is a directory"):
        read_range_image(path)



@pytest.mark.parametrize("target", ["image.exr", "image.tif", "sidecar"])
def test_damaged_bytes_give_a_scan_or_one_clear_error(target, fran_dir, tmp_path, capfd):
    hypothesis = pytest.importorskip("hypothesis")
    ext = ".tif" if target == "image.tif" else ".exr"
    path = write_range_image(read_echo(fran_dir / "fran_cut.echo"), tmp_path / f"fran{ext}")
    damaged_file = sidecar_path(path) if target == "sidecar" else path
    data = damaged_file.read_bytes()

    @hypothesis.settings(max_examples=40, deadline=None, database=None)
    @hypothesis.given(_damaged_bytes(hypothesis.strategies, data, hot=400))
    def check(damaged):
        damaged_file.write_bytes(damaged)
        try:
            scan = read_range_image(path)
        except FileFormatError as exc:
            assert str(exc).startswith((f"{path}: ", f"{sidecar_path(path)}: ")) and "\n" not in str(exc)
        else:
            assert scan.radius.shape == (scan.nlg, scan.nlt) and np.nanmax(scan.radius) > 0

    check()
    assert capfd.readouterr().err == ""
