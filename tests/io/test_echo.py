"""Cyberware echo read/write: Fran's facts, exact round trip, quantization, damaged files."""

from __future__ import annotations

import dataclasses
import logging
import os
import time

import numpy as np
import pytest
from _damage import damaged_bytes as _damaged_bytes
from _damage import fifo as _fifo

from facevis import CylindricalScan, FacevisError, FileFormatError, InputError
from facevis.io.echo import (
    ECHO_VOID,
    decode_radius,
    echo_header,
    encode_radius,
    parse_echo_header,
    read_echo,
    write_echo,
)

FRAN_HEADER = {
    "NAME": "Unnamed", "DATE": "Wed Dec 31 19:00:00 1969", "SPACE": "CYLINDRICAL", "COLOR": "SGI",
    "NLG": "512", "LGINCR": "12272", "LGMIN": "180", "LGMAX": "314", "NLT": "512", "LTINCR": "800",
    "LTMIN": "119", "LTMAX": "314", "RMIN": "0", "RMAX": "262136", "RSHIFT": "3", "LGSHIFT": "0",
    "SCALE": "100.00", "RPROP": "100.00", "FILLED": "1",
}


@pytest.fixture(scope="module")
def fran_bytes(fran_dir):
    return (fran_dir / "fran_cut.echo").read_bytes()


@pytest.fixture(scope="module")
def fran(fran_dir):
    return read_echo(fran_dir / "fran_cut.echo")


def synthetic_scan(nlg=48, nlt=30, rshift=3, seed=0, **kw):
    rng = np.random.default_rng(seed)
    radius = rng.uniform(40.0, 200.0, (nlg, nlt))
    radius[rng.random((nlg, nlt)) < 0.3] = np.nan
    return CylindricalScan(radius=radius, lgincr=2 * np.pi / nlg, ltincr=0.8, rshift=rshift, name="synthetic", **kw)


# ------------------------------------------------------------------------------------------ Fran

def test_fran_write_reproduces_the_file_byte_for_byte(fran, fran_bytes, tmp_path):
    out = write_echo(fran, tmp_path / "copy.echo")
    assert out.read_bytes() == fran_bytes


def test_fran_facts(fran):
    assert fran.radius.shape == (512, 512)
    assert fran.radius.dtype == np.float64
    assert fran.n_valid == 115_164
    assert np.nanmin(fran.radius) == pytest.approx(51.5, abs=0.1)
    assert np.nanmax(fran.radius) == pytest.approx(141.2, abs=0.1)
    assert fran.lg_window == (180, 314) and fran.lt_window == (119, 314)
    assert fran.rshift == 3
    assert fran.lgincr == pytest.approx(12272e-6, rel=1e-15)
    assert fran.ltincr == pytest.approx(0.8, rel=1e-15)
    assert fran.name == "fran_cut"
    assert fran.texture is None


def test_fran_header_is_kept_verbatim_in_file_order(fran):
    assert list(fran.header.items()) == list(FRAN_HEADER.items())


def test_fran_radii_are_multiples_of_the_rshift_step(fran, fran_bytes):
    values = np.frombuffer(fran_bytes, ">i2", offset=255).reshape(512, 512)
    valid = values != ECHO_VOID
    np.testing.assert_array_equal(fran.valid, valid)
    microns = fran.radius[valid] * 1000
    np.testing.assert_allclose(microns, values[valid].astype(np.int64) * 8, rtol=0, atol=1e-9)


def test_read_echo_attaches_a_texture(fran_dir):
    scan = read_echo(fran_dir / "fran_cut.echo", texture=fran_dir / "fran_cut.ppm")
    assert scan.texture.shape == (512, 512, 3) and scan.texture.dtype == np.uint8


def test_reading_a_512_grid_is_fast(fran_dir):
    path = fran_dir / "fran_cut.echo"
    read_echo(path)
    times = []
    for _ in range(7):
        t0 = time.perf_counter()
        read_echo(path)
        times.append(time.perf_counter() - t0)
    assert np.median(times) < 0.010


# ------------------------------------------------------------------------------------------ writing

def test_synthetic_round_trip_within_the_quantization_step(tmp_path):
    scan = synthetic_scan(rshift=3, lg_window=(3, 40), lt_window=(2, 27))
    back = read_echo(write_echo(scan, tmp_path / "s.echo"))
    np.testing.assert_array_equal(back.valid, scan.valid)
    err_um = np.abs(back.radius - scan.radius)[scan.valid] * 1000
    assert err_um.max() <= 2 ** 3 + 1e-6
    assert back.lg_window == (3, 40) and back.lt_window == (2, 27)
    assert back.rshift == 3
    assert back.lgincr == pytest.approx(scan.lgincr, abs=0.5e-6)
    assert back.ltincr == scan.ltincr


@pytest.mark.parametrize("rshift", [0, 1, 5])
def test_quantization_error_is_bounded_by_two_to_the_rshift(rshift):
    r = np.linspace(10.0, 30.0, 10001)
    back = decode_radius(encode_radius(r, rshift), rshift)
    err_um = (r - back) * 1000
    assert err_um.min() >= -0.5 - 1e-9 and err_um.max() <= 2 ** rshift


def test_new_scan_header_is_derived_from_the_scan(tmp_path):
    scan = synthetic_scan(nlg=48, nlt=30, rshift=4)
    header = echo_header(scan)
    assert list(header) == ["NAME", "SPACE", "NLG", "LGINCR", "LGMIN", "LGMAX", "NLT", "LTINCR", "LTMIN",
                            "LTMAX", "RMIN", "RMAX", "RSHIFT", "LGSHIFT"]
    assert header["NAME"] == "synthetic" and header["SPACE"] == "CYLINDRICAL"
    assert (header["NLG"], header["NLT"], header["RSHIFT"]) == ("48", "30", "4")
    assert header["LGINCR"] == str(round(2 * np.pi / 48 * 1e6)) and header["LTINCR"] == "800"
    assert (header["LGMIN"], header["LGMAX"], header["LTMIN"], header["LTMAX"]) == ("0", "47", "0", "29")
    stored = encode_radius(scan.radius, 4)
    um = stored[scan.valid].astype(np.int64) << 4
    assert (int(header["RMIN"]), int(header["RMAX"])) == (um.min(), um.max())
    back = read_echo(write_echo(scan, tmp_path / "s.echo"))
    assert back.header == header


def test_changed_grid_updates_derived_fields_and_keeps_the_others(fran, tmp_path):
    half = dataclasses.replace(fran, radius=fran.radius[:300], lg_window=(180, 299))
    back = read_echo(write_echo(half, tmp_path / "half.echo"))
    assert list(back.header) == list(FRAN_HEADER)
    assert back.header["NLG"] == "300" and back.header["LGMAX"] == "299"
    for key in ("DATE", "COLOR", "SCALE", "RPROP", "FILLED", "NLT", "LTINCR", "RMIN", "RMAX"):
        assert back.header[key] == FRAN_HEADER[key]
    np.testing.assert_array_equal(back.radius, fran.radius[:300])


def test_rmax_is_recomputed_when_it_no_longer_bounds_the_data(fran, tmp_path):
    bigger = dataclasses.replace(fran, radius=fran.radius * 1.0, rshift=4, header={**fran.header, "RMAX": "100000"})
    header = echo_header(bigger)
    assert int(header["RMAX"]) == round(np.nanmax(fran.radius) * 1000) >> 4 << 4
    assert header["RSHIFT"] == "4" and header["RMIN"] == "0"


def test_write_echo_never_mutates_the_scan(tmp_path):
    scan = synthetic_scan()
    before = scan.radius.copy(), dict(scan.header)
    write_echo(scan, tmp_path / "s.echo")
    np.testing.assert_array_equal(scan.radius, before[0])
    assert scan.header == before[1]


def test_kernels_never_mutate_their_inputs():
    r = np.array([[50.0, np.nan], [60.0, 70.0]])
    r0 = r.copy()
    stored = encode_radius(r, 3)
    s0 = stored.copy()
    decode_radius(stored, 3)
    np.testing.assert_array_equal(r, r0)
    np.testing.assert_array_equal(stored, s0)


@pytest.mark.parametrize("bad", [262.2, -262.2, np.inf])
def test_radius_that_does_not_fit_16_bits_is_refused_and_nothing_written(bad, tmp_path):
    scan = synthetic_scan(rshift=3)
    radius = scan.radius.copy()
    radius[5, 5] = bad
    with pytest.raises(InputError, match="bad.echo"):
        write_echo(dataclasses.replace(scan, radius=radius), tmp_path / "bad.echo")
    assert list(tmp_path.iterdir()) == []


def test_largest_radius_that_fits_is_accepted(tmp_path):
    scan = synthetic_scan(rshift=3)
    radius = scan.radius.copy()
    radius[0, 0] = 32767 * 8 / 1000
    back = read_echo(write_echo(dataclasses.replace(scan, radius=radius), tmp_path / "max.echo"))
    assert back.radius[0, 0] == pytest.approx(262.136)


def test_unwritable_header_field_is_refused(tmp_path):
    scan = synthetic_scan(header={"NOTE": "two\nlines"})
    with pytest.raises(InputError, match="NOTE"):
        write_echo(scan, tmp_path / "s.echo")
    assert list(tmp_path.iterdir()) == []


# ------------------------------------------------------------------------------------------ bad files

def _with_header_line(data: bytes, old: bytes, new: bytes) -> bytes:
    assert old in data[:255]
    return data.replace(old, new, 1)


BAD_ECHO = {
    "truncated": (lambda b: b[: len(b) // 2], "truncated echo data"),
    "truncated_in_header": (lambda b: b[:100], "no 'DATA=' line"),
    "missing_nlt": (lambda b: _with_header_line(b, b"NLT=512\n", b""), "NLT missing"),
    "garbage_value": (lambda b: _with_header_line(b, b"NLG=512\n", b"NLG=5x2\n"), "NLG='5x2' is not an integer"),
    "not_key_value": (lambda b: _with_header_line(b, b"FILLED=1\n", b"FILLED 1\n"), "not KEY=VALUE"),
    "data_shorter_than_header": (lambda b: _with_header_line(b, b"NLT=512\n", b"NLT=513\n"), "needs 525312"),
    "window_outside_grid": (lambda b: _with_header_line(b, b"LGMAX=314\n", b"LGMAX=999\n"), "not inside the grid"),
    "no_data_line_in_4096_bytes": (lambda b: b.replace(b"NAME=Unnamed", b"NAME=" + b"x" * 5000, 1),
                                   "within the first 4096 bytes"),
    "binary_header": (lambda b: b"\x00\x00\x00\x00" + (122).to_bytes(4, "big") + bytes(200) + b[255:],
                      "binary headers are not supported"),
    "not_an_echo": (lambda b: b"\x89PNG\r\n\x1a\n" + bytes(100), "not a Cyberware echo file"),
    "trailing_garbage": (lambda b: b + b"\x00" * 10, "10 bytes after"),
}


def _radii(data: bytes, change) -> bytes:
    """Fran's bytes with every non-void stored value replaced by ``change(values)``."""
    values = np.frombuffer(data, ">i2", offset=255).copy()
    valid = values != ECHO_VOID
    values[valid] = change(values[valid])
    return data[:255] + values.astype(">i2").tobytes()


# Numbers that parse but cannot be a scan: each is a class of damage, not one case.
IMPLAUSIBLE_ECHO = {
    "lgincr_beyond_one_turn": (lambda b: _with_header_line(b, b"LGINCR=12272\n", b"LGINCR=12300\n"),
                               "cover 360.8"),
    "lgincr_of_10_to_the_21_degrees": (
        lambda b: _with_header_line(b, b"LGINCR=12272\n", b"LGINCR=" + b"9" * 22 + b"\n"), "not an integer"),
    "lgincr_of_a_million_turns": (lambda b: _with_header_line(b, b"LGINCR=12272\n", b"LGINCR=2000000000\n"),
                                  "covers at most one turn"),
    "ltincr_40_m_high": (lambda b: _with_header_line(b, b"LTINCR=800\n", b"LTINCR=80000\n"), "40.96 m high"),
    "negative_ltincr": (lambda b: _with_header_line(b, b"LTINCR=800\n", b"LTINCR=-800\n"), "must be positive"),
    "nlg_zero": (lambda b: _with_header_line(b, b"NLG=512\n", b"NLG=0\n"), "NLG='0' must be positive"),
    "nlg_before_allocating": (lambda b: _with_header_line(b, b"NLG=512\n", b"NLG=999999999\n"),
                              "NLG=999999999 must be 1..16384"),
    "nlt_huge": (lambda b: _with_header_line(b, b"NLT=512\n", b"NLT=2147483647\n"), "must be 1..16384"),
    "underscored_integer": (lambda b: _with_header_line(b, b"NLG=512\n", b"NLG=5_12\n"), "not an integer"),
    "rshift_absurd": (lambda b: _with_header_line(b, b"RSHIFT=3\n", b"RSHIFT=40\n"), "must be 0..15"),
    "radius_beyond_10_m": (lambda b: _with_header_line(b, b"RSHIFT=3\n", b"RSHIFT=15\n"), "not a plausible scan"),
    "scale_absurd": (lambda b: _with_header_line(b, b"SCALE=100.00\n", b"SCALE=1e300\n"), "SCALE='1e300'"),
    "scale_nan": (lambda b: _with_header_line(b, b"SCALE=100.00\n", b"SCALE=nan\n"), "SCALE='nan'"),
    "scale_zero": (lambda b: _with_header_line(b, b"SCALE=100.00\n", b"SCALE=0\n"), "must be a number above 0"),
    "rprop_garbage": (lambda b: _with_header_line(b, b"RPROP=100.00\n", b"RPROP=10x\n"), "RPROP='10x'"),
    "all_radii_negative": (lambda b: _radii(b, lambda v: -v), "no positive radius among its 115164 valid"),
    "all_radii_zero": (lambda b: _radii(b, lambda v: 0 * v), "the largest is 0 mm"),
    "every_sample_void": (lambda b: _radii(b, lambda v: np.full_like(v, ECHO_VOID)), "every sample is void"),
}


@pytest.mark.parametrize("case", sorted(BAD_ECHO) + sorted(IMPLAUSIBLE_ECHO))
def test_damaged_echo_gives_a_clear_error_naming_the_file(case, fran_bytes, tmp_path):
    damage, expected = BAD_ECHO.get(case) or IMPLAUSIBLE_ECHO[case]
    path = tmp_path / f"{case}.echo"
    path.write_bytes(damage(fran_bytes))
    with pytest.raises(FileFormatError) as info:
        read_echo(path)
    assert isinstance(info.value, FacevisError)
    message = str(info.value)
    assert str(path) in message and expected in message
    assert "\n" not in message


def test_missing_file_is_a_file_format_error(tmp_path):
    with pytest.raises(FileFormatError, match="no such file"):
        read_echo(tmp_path / "nothing.echo")



@pytest.mark.parametrize("kind, expected", [
    ("fifo", "is a named pipe (FIFO), not a regular file; expected an echo file"),
    ("directory", "is a directory, expected an echo file"),
    ("device", "is a character device, not a regular file; expected an echo file"),
])
def test_what_is_not_a_regular_file_is_refused_without_opening_it(kind, expected, tmp_path):
    path = tmp_path / "x.echo"
    if kind == "fifo":
        _fifo(path)
    elif kind == "directory":
        path.mkdir()
    else:
        path.symlink_to(os.devnull)         # /dev/null: a read would find an empty file; /dev/zero, no end
    t0 = time.monotonic()
    with pytest.raises(FileFormatError) as info:
        read_echo(path)
    assert str(info.value) == f"{path}: {expected}"
    assert time.monotonic() - t0 < 5.0


@pytest.mark.parametrize("change, expected", [
    (lambda s: dataclasses.replace(s, lgincr=2 * np.pi / 40), "cover"),                   # 48 steps of 1/40 turn
    (lambda s: dataclasses.replace(s, radius=np.full_like(s.radius, np.nan)), "every sample is void"),
    (lambda s: dataclasses.replace(s, radius=-np.abs(s.radius)), "no positive radius"),
    (lambda s: dataclasses.replace(s, header={"SCALE": "0"}), "SCALE='0' must be a number above 0"),
])
def test_a_scan_read_echo_would_refuse_is_not_written(change, expected, tmp_path):
    with pytest.raises(InputError, match=expected):
        write_echo(change(synthetic_scan()), tmp_path / "s.echo")
    assert list(tmp_path.iterdir()) == []



def test_damaged_bytes_give_a_scan_or_one_clear_error(fran_bytes, tmp_path, capfd):
    hypothesis = pytest.importorskip("hypothesis")
    path = tmp_path / "damaged.echo"

    @hypothesis.settings(max_examples=40, deadline=None, database=None)
    @hypothesis.given(_damaged_bytes(hypothesis.strategies, fran_bytes, hot=255))
    def check(data):
        path.write_bytes(data)
        try:
            scan = read_echo(path)
        except FileFormatError as exc:
            assert str(exc).startswith(f"{path}: ") and "\n" not in str(exc)
        else:
            assert scan.radius.shape == (scan.nlg, scan.nlt) and np.nanmax(scan.radius) > 0

    check()
    assert capfd.readouterr().err == ""


def test_trailing_bytes_can_be_accepted_with_a_logged_warning(fran_bytes, tmp_path, caplog):
    path = tmp_path / "padded.echo"
    path.write_bytes(fran_bytes + b"\x00" * 10)
    with caplog.at_level(logging.WARNING, logger="facevis.io.echo"):
        scan = read_echo(path, trailing="warn")
    assert scan.n_valid == 115_164
    assert "10 bytes after" in caplog.text and "padded.echo" in caplog.text


def test_parse_header_returns_fields_and_data_offset(fran_bytes):
    header, offset = parse_echo_header(fran_bytes)
    assert offset == 255 and header == FRAN_HEADER


@pytest.mark.parametrize("value", ["\x1d512", "512\x0b", "5\x1c12", "\u2003512"])
def test_a_header_integer_with_control_characters_is_refused(tmp_path, fran_bytes, value):
    """Python's int() and regex \\s take some control characters for space; the header's integers may not."""
    path = tmp_path / "x.echo"
    path.write_bytes(fran_bytes.replace(b"\nNLG=512\n", b"\nNLG=" + value.encode("utf-8") + b"\n", 1))
    with pytest.raises(FileFormatError, match="NLG=.* is not an integer"):
        read_echo(path)
