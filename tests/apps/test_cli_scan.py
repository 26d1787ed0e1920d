"""``facevis scan info`` and ``facevis scan convert``, run in-process."""

from __future__ import annotations

import json
import shutil
import time

import numpy as np
import pytest
import pyvista as pv
from _damage import fifo as _fifo

from facevis.io.echo import read_echo
from facevis.io.rangeimage import sidecar_path
from facevis_apps.cli import main


@pytest.fixture()
def fran_copy(fran_dir, speaker_dir, tmp_path):
    """Fran's echo and texture copied into an input folder of their own (and a PNG texture beside it)."""
    src = tmp_path / "in"
    src.mkdir()
    for name in ("fran_cut.echo", "fran_cut.ppm"):
        shutil.copy(fran_dir / name, src / name)
    shutil.copy(speaker_dir / "scans" / "a.png", tmp_path / "a.png")
    return src


def test_info_prints_a_table(fran_dir, capsys):
    assert main(["scan", "info", str(fran_dir / "fran_cut.echo"), "--texture", str(fran_dir / "fran_cut.ppm")]) == 0
    out = capsys.readouterr().out
    for text in ("512 x 512", "115,164 of 262,144", "void 56.1 %", "51.512 .. 141.160 mm", "lg 180..314, lt 119..314",
                 "RSHIFT=3", "DATE=Wed Dec 31 19:00:00 1969", "fran_cut.ppm (512 x 512 RGB)"):
        assert text in out


def test_info_json_has_the_documented_keys(fran_dir, capsys):
    assert main(["scan", "info", str(fran_dir / "fran_cut.echo"), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert (info["nlg"], info["nlt"], info["n_valid"]) == (512, 512, 115_164)
    assert info["void_fraction"] == pytest.approx(1 - 115_164 / 512**2)
    assert info["r_min_mm"] == pytest.approx(51.5, abs=0.1) and info["r_max_mm"] == pytest.approx(141.2, abs=0.1)
    assert info["lg_window"] == [180, 314] and info["lt_window"] == [119, 314]
    assert info["lgincr_rad"] == pytest.approx(0.012272) and info["ltincr_mm"] == pytest.approx(0.8)
    assert info["rshift"] == 3
    assert info["theta_range_deg"][0] >= 0 and info["theta_range_deg"][1] < 360
    assert info["height_range_mm"] == pytest.approx([(60 - 256) * 0.8, (373 - 256) * 0.8])
    assert len(info["header"]) == 19 and info["header"]["RMAX"] == "262136"
    assert list(info["header"])[:4] == ["NAME", "DATE", "SPACE", "COLOR"]


@pytest.mark.parametrize("ext", [".vtp", ".vtk", ".ply", ".obj"])
def test_convert_to_a_mesh(ext, fran_copy, tmp_path):
    out = tmp_path / "out" / f"fran{ext}"
    args = ["scan", "convert", str(fran_copy / "fran_cut.echo"), str(out), "--texture", str(fran_copy / "fran_cut.ppm")]
    assert main(args) == 0
    mesh = pv.read(out)
    assert mesh.n_points == 115_164
    if ext == ".vtp":
        lg, lt = mesh.point_data["lg"], mesh.point_data["lt"]
        scan = read_echo(fran_copy / "fran_cut.echo")
        np.testing.assert_allclose(np.hypot(mesh.points[:, 0], mesh.points[:, 2]), scan.radius[lg, lt], atol=1e-6)
        assert mesh.point_data["rgb"].dtype == np.uint8
    assert sorted(p.name for p in out.parent.iterdir()) == [out.name]


def test_echo_to_range_image_and_back_is_byte_exact(fran_copy, tmp_path):
    exr = tmp_path / "out" / "fran.exr"
    echo = tmp_path / "out" / "fran_again.echo"
    assert main(["scan", "convert", str(fran_copy / "fran_cut.echo"), str(exr)]) == 0
    assert sidecar_path(exr).is_file()
    assert main(["scan", "convert", str(exr), str(echo)]) == 0
    assert echo.read_bytes() == (fran_copy / "fran_cut.echo").read_bytes()


def test_convert_refuses_to_overwrite_its_input(fran_copy, capsys):
    src = fran_copy / "fran_cut.echo"
    before = src.read_bytes()
    for target in (src, fran_copy / "." / "fran_cut.echo"):
        assert main(["scan", "convert", str(src), str(target)]) == 2
        assert "would overwrite the input" in capsys.readouterr().err
    texture = fran_copy / "fran_cut.ppm"
    assert main(["scan", "convert", str(src), str(texture), "--texture", str(texture)]) == 2
    assert src.read_bytes() == before
    assert sorted(p.name for p in fran_copy.iterdir()) == ["fran_cut.echo", "fran_cut.ppm"]


def test_convert_refuses_an_unknown_extension(fran_copy, tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["scan", "convert", str(fran_copy / "fran_cut.echo"), str(out / "fran.stl")]) == 2
    err = capsys.readouterr().err
    assert "fran.stl" in err and "unknown output extension '.stl'" in err and "Traceback" not in err
    assert not out.exists()


def _damage(name, fran_copy):
    """Write one damaged input into fran_copy; return (path to convert, extra args, expected text)."""
    data = (fran_copy / "fran_cut.echo").read_bytes()
    bad = fran_copy / f"{name}.echo"
    if name == "truncated":
        bad.write_bytes(data[:100_000])
        return bad, [], "truncated echo data"
    if name == "missing_nlt":
        bad.write_bytes(data.replace(b"NLT=512\n", b"", 1))
        return bad, [], "NLT missing"
    if name == "garbage_value":
        bad.write_bytes(data.replace(b"LGINCR=12272\n", b"LGINCR=12z72\n", 1))
        return bad, [], "not an integer"
    if name == "data_shorter_than_header":
        bad.write_bytes(data.replace(b"NLT=512\n", b"NLT=600\n", 1))
        return bad, [], "truncated echo data"
    if name == "binary_header":
        bad.write_bytes(b"\x00\x00\x00\x00" + (128).to_bytes(4, "big") + bytes(120) + data[255:])
        return bad, [], "binary headers are not supported"
    if name == "texture_wrong_size":
        small = fran_copy / "small.ppm"
        small.write_bytes(b"P6\n4 4\n255\n" + bytes(48))
        return fran_copy / "fran_cut.echo", ["--texture", str(small)], "small.ppm"
    exr = fran_copy / f"{name}.exr"
    assert main(["scan", "convert", str(fran_copy / "fran_cut.echo"), str(exr)]) == 0
    side = sidecar_path(exr)
    if name == "missing_sidecar":
        side.unlink()
        return exr, [], "sidecar"
    meta = json.loads(side.read_text())
    meta["nlt"] = 400
    side.write_text(json.dumps(meta))
    return exr, [], "gives the grid"


@pytest.mark.parametrize("name", ["truncated", "missing_nlt", "garbage_value", "data_shorter_than_header",
                                  "binary_header", "texture_wrong_size", "missing_sidecar", "wrong_sidecar"])
@pytest.mark.parametrize("verb", ["info", "convert"])
def test_bad_input_exits_2_naming_the_file_and_writes_nothing(name, verb, fran_copy, tmp_path, capsys):
    path, extra, expected = _damage(name, fran_copy)
    capsys.readouterr()
    out = tmp_path / "out"
    out.mkdir()
    args = ["scan", "info", str(path)] if verb == "info" else ["scan", "convert", str(path), str(out / "x.vtp")]
    assert main(args + extra) == 2
    captured = capsys.readouterr()
    err = captured.err.strip()
    assert err.startswith("facevis scan: error: ") and len(err.splitlines()) == 1
    assert expected in err
    named = path.name if name != "texture_wrong_size" else "small.ppm"
    assert named in err
    assert list(out.iterdir()) == []



def _bad_input(name, fran_copy):
    """(path, extra args, expected text, named file) of one bad input of the classes of issue 11."""
    data = (fran_copy / "fran_cut.echo").read_bytes()
    bad = fran_copy / f"{name}.echo"
    if name == "fifo":
        return _fifo(fran_copy / "x.echo"), [], "x.echo: is a named pipe (FIFO), not a regular file", "x.echo"
    if name == "directory":
        (fran_copy / "d.echo").mkdir()
        return fran_copy / "d.echo", [], "d.echo: is a directory, expected an echo file", "d.echo"
    if name == "lgincr_beyond_one_turn":
        bad.write_bytes(data.replace(b"LGINCR=12272\n", b"LGINCR=2000000000\n", 1))
        return bad, [], "covers at most one turn", bad.name
    if name == "no_positive_radius":
        values = np.frombuffer(data, ">i2", offset=255).copy()
        values[values != -32768] = 0
        bad.write_bytes(data[:255] + values.astype(">i2").tobytes())
        return bad, [], "no positive radius", bad.name
    if name == "texture_fifo":
        return fran_copy / "fran_cut.echo", ["--texture", str(_fifo(fran_copy / "t.ppm"))], "is a named pipe", "t.ppm"
    if name == "texture_maxval_0":
        tex = fran_copy / "zero.ppm"
        tex.write_bytes(b"P6\n512 512\n0\n" + (fran_copy / "fran_cut.ppm").read_bytes()[15:])
        return fran_copy / "fran_cut.echo", ["--texture", str(tex)], "maxval 0; expected 1..65535", "zero.ppm"
    if name == "texture_damaged_png":           # libpng prints to fd 2 by itself
        tex = fran_copy / "damaged.png"
        png = bytearray((fran_copy.parent / "a.png").read_bytes())
        png[40:60] = bytes(20)
        tex.write_bytes(bytes(png))
        return fran_copy / "fran_cut.echo", ["--texture", str(tex)], "bad header (invalid type)", "damaged.png"
    raise AssertionError(name)


@pytest.mark.parametrize("name", ["fifo", "directory", "lgincr_beyond_one_turn", "no_positive_radius", "texture_fifo",
                                  "texture_maxval_0", "texture_damaged_png"])
@pytest.mark.parametrize("verb", ["info", "convert"])
def test_bad_input_is_one_line_on_stderr_and_nothing_else(name, verb, fran_copy, tmp_path, capfd):
    path, extra, expected, named = _bad_input(name, fran_copy)
    out = tmp_path / "out"
    out.mkdir()
    args = ["scan", "info", str(path)] if verb == "info" else ["scan", "convert", str(path), str(out / "x.vtp")]
    t0 = time.monotonic()
    assert main(args + extra) == 2
    assert time.monotonic() - t0 < 5.0
    captured = capfd.readouterr()               # file descriptor 2 itself: C libraries' output too
    assert captured.out == ""
    lines = captured.err.splitlines()
    assert len(lines) == 1 and lines[0].startswith("facevis scan: error: ")
    assert expected in lines[0] and named in lines[0]
    assert list(out.iterdir()) == []


def test_scan_verb_is_listed(capsys):
    with pytest.raises(SystemExit) as info:
        main(["--help"])
    assert info.value.code == 0
    assert "scan" in capsys.readouterr().out
