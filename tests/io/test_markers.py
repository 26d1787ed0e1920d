"""Marker files: the MarkerData container, C3D / TRC / CSV round trips, units, gaps and bad input."""

from __future__ import annotations

import json
import math
import os
import re
import struct
import threading
from pathlib import Path

import ezc3d
import numpy as np
import pytest

from facevis import FacevisError, FileFormatError, InputError
from facevis.io import markers as fm
from facevis.io.markers import MarkerData, markers_info, read_markers, write_markers

NAMES = ("ULIP", "LLIP", "LCORNER", "JAW")
#: (marker index, first frame, length) of the NaN runs of the fixture.
GAPS = [(0, 0, 3), (1, 10, 5), (1, 30, 1), (3, 37, 3)]


def _sample(n_frames=40, *, rate=60.0, start=0.0, seed=0) -> MarkerData:
    rng = np.random.default_rng(seed)
    pos = rng.uniform(-150.0, 150.0, size=(n_frames, len(NAMES), 3))
    for j, first, length in GAPS:
        pos[first:first + length, j] = np.nan
    return MarkerData(pos, NAMES, rate, start_time_s=start)


def _trc_text(*, units="mm", rows=None, n_markers=2, names=("A", "B"), num_frames=None, rate="100.00"):
    rows = rows if rows is not None else ["1\t0.00\t1\t2\t3\t4\t5\t6", "2\t0.01\t1.5\t2.5\t3.5\t\t\t"]
    num_frames = len(rows) if num_frames is None else num_frames
    return "\n".join([
        "PathFileType\t4\t(X/Y/Z)\ttest.trc",
        "DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\tOrigDataRate\tOrigDataStartFrame\tOrigNumFrames",
        f"{rate}\t{rate}\t{num_frames}\t{n_markers}\t{units}\t{rate}\t1\t{num_frames}",
        "Frame#\tTime\t" + "\t\t\t".join(names) + "\t\t",
        "\t\t" + "\t".join(f"X{i}\tY{i}\tZ{i}" for i in range(1, len(names) + 1)),
        "",
        *rows,
    ]) + "\n"


def _ezc3d_file(path, points_xyz, labels, *, units="mm", rate=100.0, residuals=None):
    """A C3D written by ezc3d directly (not by facevis); points_xyz (n_frames, n_markers, 3) in ``units``."""
    c = ezc3d.c3d()
    c["parameters"]["POINT"]["RATE"]["value"] = [rate]
    c["parameters"]["POINT"]["LABELS"]["value"] = tuple(labels)
    c.add_parameter("POINT", "UNITS", units)
    n, m, _ = points_xyz.shape
    pts = np.ones((4, m, n))
    pts[:3] = np.transpose(points_xyz, (2, 1, 0))
    c["data"]["points"] = pts
    if residuals is not None:
        c["data"]["meta_points"] = {"residuals": np.asarray(residuals, dtype=float).T[None],
                                    "camera_masks": np.zeros((7, m, n), dtype=bool)}
    c.write(str(path))
    return path


# --- the container -----------------------------------------------------------------------------

def test_times_and_duration_follow_the_documented_convention():
    data = _sample(30, rate=60.0, start=2.0)
    assert data.n_frames == 30 and data.n_markers == 4
    np.testing.assert_allclose(data.times, 2.0 + np.arange(30) / 60.0, rtol=0, atol=1e-15)
    assert data.duration_s == pytest.approx(0.5, abs=1e-15)
    assert data.times[-1] == pytest.approx(data.start_time_s + data.duration_s - 1 / data.rate_hz)


def test_gaps_reports_every_nan_run_with_start_and_length():
    data = _sample()
    assert data.gaps() == {"ULIP": [(0, 3)], "LLIP": [(10, 5), (30, 1)], "LCORNER": [], "JAW": [(37, 3)]}


def test_gaps_of_a_marker_missing_in_every_frame_is_one_run():
    pos = np.zeros((5, 2, 3))
    pos[:, 1] = np.nan
    assert MarkerData(pos, ("a", "b"), 10.0).gaps() == {"a": [], "b": [(0, 5)]}


def test_a_partly_nan_marker_is_missing_in_all_three_coordinates():
    pos = np.ones((3, 1, 3))
    pos[1, 0, 2] = np.nan
    data = MarkerData(pos, ("m",), 10.0)
    assert np.isnan(data.positions[1, 0]).all()
    assert data.gaps() == {"m": [(1, 1)]}


def test_container_copies_its_input_and_is_read_only():
    pos = np.ones((3, 1, 3))
    pos[1, 0, 2] = np.nan
    before = pos.copy()
    data = MarkerData(pos, ["m"], 10)
    np.testing.assert_array_equal(pos, before)          # the caller's array is untouched
    pos[0] = 99.0
    assert data.positions[0, 0, 0] == 1.0
    with pytest.raises(ValueError):
        data.positions[0, 0, 0] = 5.0
    assert data.names == ("m",) and isinstance(data.rate_hz, float)


@pytest.mark.parametrize("kwargs, match", [
    ({"positions": np.zeros((3, 2))}, "shape"),
    ({"positions": np.zeros((0, 1, 3))}, "at least one frame"),
    ({"names": ("a", "a")}, "unique"),
    ({"names": ("a",)}, "1 marker names for 2"),
    ({"names": ("a", "b\tc")}, "tabs"),
    ({"rate_hz": 0.0}, "positive"),
    ({"units": "inch"}, "units"),
    ({"positions": np.full((2, 2, 3), np.inf)}, "infinite"),
])
def test_container_rejects_bad_arguments(kwargs, match):
    args = {"positions": np.zeros((2, 2, 3)), "names": ("a", "b"), "rate_hz": 60.0} | kwargs
    with pytest.raises(InputError, match=match):
        MarkerData(**args)


def test_select_keeps_the_given_order_and_data():
    data = _sample()
    sub = data.select(["JAW", "ULIP"])
    assert sub.names == ("JAW", "ULIP")
    np.testing.assert_array_equal(sub.positions, data.positions[:, [3, 0]])
    assert sub.rate_hz == data.rate_hz and sub.start_time_s == data.start_time_s
    assert data.select("LLIP").names == ("LLIP",)


def test_select_names_every_missing_marker():
    with pytest.raises(InputError, match="'NOSE', 'CHIN'"):
        _sample().select(["ULIP", "NOSE", "CHIN"])


def test_markers_info_has_the_documented_keys_and_is_json_ready():
    info = markers_info(_sample(rate=100.0, start=0.5))
    assert {"markers", "n_markers", "n_frames", "rate_hz", "duration_s", "units", "gaps", "start_time_s",
            "source"} <= set(info)
    assert info["markers"] == list(NAMES)
    assert info["gaps"]["LLIP"] == {"n_missing": 6, "runs": [[10, 5], [30, 1]]}
    assert info["gaps"]["LCORNER"] == {"n_missing": 0, "runs": []}
    assert info["duration_s"] == pytest.approx(0.4)
    assert json.loads(json.dumps(info)) == info


# --- round trips -------------------------------------------------------------------------------

@pytest.mark.parametrize("ext", ["trc", "csv"])
def test_text_round_trip_is_exact_to_a_micrometre_and_keeps_gaps(tmp_path, ext):
    data = _sample(rate=60.0, start=1.5)
    back = read_markers(write_markers(data, tmp_path / f"m.{ext}"))
    assert back.names == data.names
    assert back.rate_hz == pytest.approx(60.0, rel=1e-12)
    assert back.start_time_s == pytest.approx(1.5, abs=1e-9)
    np.testing.assert_array_equal(back.missing, data.missing)
    np.testing.assert_allclose(back.positions, data.positions, rtol=0, atol=1e-6)
    assert back.units == "mm" and back.source == str(tmp_path / f"m.{ext}")


def test_c3d_round_trip_is_exact_to_float32_and_keeps_gaps(tmp_path):
    data = _sample(rate=120.0, start=0.25)
    back = read_markers(write_markers(data, tmp_path / "m.c3d"))
    assert back.names == data.names
    assert back.rate_hz == 120.0 and back.start_time_s == pytest.approx(0.25)
    np.testing.assert_array_equal(back.missing, data.missing)
    expected = data.positions.astype(np.float32).astype(np.float64)
    np.testing.assert_array_equal(back.positions, expected)


def test_c3d_start_time_that_is_not_a_whole_frame_survives(tmp_path):
    data = _sample(rate=60.0, start=0.123)
    back = read_markers(write_markers(data, tmp_path / "m.c3d"))
    assert back.start_time_s == pytest.approx(0.123, rel=1e-6)


@pytest.mark.parametrize("ext, units", [("trc", "m"), ("trc", "cm"), ("c3d", "m"), ("c3d", "cm")])
def test_writing_in_other_units_reads_back_in_mm(tmp_path, ext, units):
    data = _sample()
    back = read_markers(write_markers(data, tmp_path / f"m.{ext}", units=units))
    assert back.units == units
    tol = 1e-6 if ext == "trc" else 2e-5
    np.testing.assert_allclose(back.positions, data.positions, rtol=0, atol=tol)
    np.testing.assert_array_equal(back.missing, data.missing)


def test_c3d_round_trip_of_more_than_255_markers(tmp_path):
    names = tuple(f"m{i:03d}" for i in range(300))
    data = MarkerData(np.arange(2 * 300 * 3, dtype=float).reshape(2, 300, 3), names, 50.0)
    back = read_markers(write_markers(data, tmp_path / "many.c3d"))
    assert back.names == names
    np.testing.assert_array_equal(back.positions, data.positions)


def test_writing_never_mutates_the_data(tmp_path):
    data = _sample()
    before = data.positions.copy()
    for ext in ("trc", "csv", "c3d"):
        write_markers(data, tmp_path / f"m.{ext}", units="mm")
    np.testing.assert_array_equal(data.positions, before)


# --- C3D files written by others (ezc3d directly) ---------------------------------------------

@pytest.mark.parametrize("units, factor", [("m", 1000.0), ("cm", 10.0), ("mm", 1.0)])
def test_c3d_units_are_converted_to_mm(tmp_path, units, factor):
    xyz = np.array([[[0.1, 0.2, 0.3], [1.0, -2.0, 0.5]], [[0.15, 0.25, 0.35], [1.5, -2.5, 0.75]]])
    path = _ezc3d_file(tmp_path / "lab.c3d", xyz, ["NOSE", "CHIN"], units=units)
    data = read_markers(path)
    assert data.units == units
    np.testing.assert_allclose(data.positions, xyz * factor, rtol=1e-6)


def test_c3d_negative_residual_marks_a_missing_sample(tmp_path):
    xyz = np.ones((4, 2, 3))
    xyz[2, 1] = 0.0
    residuals = np.zeros((4, 2))
    residuals[2, 1] = -1.0
    path = _ezc3d_file(tmp_path / "gap.c3d", xyz, ["a", "b"], residuals=residuals)
    data = read_markers(path)
    assert data.gaps() == {"a": [], "b": [(2, 1)]}


def test_c3d_nan_points_are_missing(tmp_path):
    xyz = np.ones((4, 2, 3))
    xyz[1:3, 0] = np.nan
    data = read_markers(_ezc3d_file(tmp_path / "nan.c3d", xyz, ["a", "b"]))
    assert data.gaps() == {"a": [(1, 2)], "b": []}


def test_c3d_unknown_units_is_an_error_naming_the_file(tmp_path):
    path = _ezc3d_file(tmp_path / "inch.c3d", np.ones((2, 1, 3)), ["a"], units="in")
    with pytest.raises(FileFormatError, match=r"inch\.c3d.*UNITS 'in'"):
        read_markers(path)


# --- TRC and CSV as others write them ----------------------------------------------------------

def test_trc_in_metres_reads_in_mm(tmp_path):
    path = tmp_path / "m.trc"
    path.write_text(_trc_text(units="m", rows=["1\t0.0\t0.1\t0.2\t0.3\t1\t2\t3"]))
    data = read_markers(path)
    assert data.units == "m" and data.rate_hz == 100.0
    np.testing.assert_allclose(data.positions[0], [[100.0, 200.0, 300.0], [1000.0, 2000.0, 3000.0]])


def test_trc_empty_fields_and_short_rows_are_missing(tmp_path):
    path = tmp_path / "m.trc"
    path.write_text(_trc_text(rows=["1\t0.50\t1\t2\t3\t4\t5\t6", "2\t0.51\t\t\t\t7\t8\t9", "3\t0.52\t1\t2\t3"]))
    data = read_markers(path)
    assert data.start_time_s == 0.5
    assert data.gaps() == {"A": [(1, 1)], "B": [(2, 1)]}
    np.testing.assert_array_equal(data.positions[1, 1], [7, 8, 9])


def test_trc_without_the_blank_line_and_with_crlf_reads(tmp_path):
    text = _trc_text().replace("\n\n", "\n").replace("\n", "\r\n")
    path = tmp_path / "m.trc"
    path.write_bytes(text.encode())
    assert read_markers(path).n_frames == 2


def test_csv_rate_is_inferred_from_uniform_times(tmp_path):
    path = tmp_path / "m.csv"
    times = 1.25 + np.arange(5) / 250.0
    rows = "\n".join(f"{float(t)!r},1,2,3" for t in times)
    path.write_text("time_s,nose_x,nose_y,nose_z\n" + rows + "\n")
    data = read_markers(path)
    assert data.rate_hz == 250.0 and data.start_time_s == 1.25 and data.names == ("nose",)


def test_csv_nan_and_empty_fields_are_missing(tmp_path):
    path = tmp_path / "m.csv"
    path.write_text("time_s,a_x,a_y,a_z\n0.0,1,2,3\n0.5,NaN,nan,NaN\n1.0,,,\n")
    assert read_markers(path).gaps() == {"a": [(1, 2)]}


# --- bad input -----------------------------------------------------------------------------------

BAD_TEXT = {
    "unknown_units.trc": _trc_text(units="furlong"),
    "count_mismatch.trc": _trc_text(n_markers=3),
    "too_many_columns.trc": _trc_text(rows=["1\t0.0\t1\t2\t3\t4\t5\t6\t7\t8\t9"]),
    "too_few_columns.trc": _trc_text(rows=["1\t0.0\t1\t2\t3"]),
    "frame_mismatch.trc": _trc_text(num_frames=5),
    "non_numeric.trc": _trc_text(rows=["1\t0.0\t1\t2\tabc\t4\t5\t6"]),
    "zero_frames.trc": _trc_text(rows=[]),
    "not_trc.trc": "hello world\n",
    "not_numeric.csv": "time_s,a_x,a_y,a_z\n0,1,2,3\n0.1,1,two,3\n",
    "zero_frames.csv": "time_s,a_x,a_y,a_z\n",
    "one_frame.csv": "time_s,a_x,a_y,a_z\n0,1,2,3\n",
    "non_uniform.csv": "time_s,a_x,a_y,a_z\n0,1,2,3\n0.1,1,2,3\n0.2001,1,2,3\n",
    "decreasing.csv": "time_s,a_x,a_y,a_z\n0,1,2,3\n0.1,1,2,3\n0.05,1,2,3\n",
    "bad_header.csv": "t,a_x,a_y,a_z\n0,1,2,3\n0.1,1,2,3\n",
    "bad_columns.csv": "time_s,a_x,a_y,b_z\n0,1,2,3\n0.1,1,2,3\n",
    "ragged.csv": "time_s,a_x,a_y,a_z\n0,1,2,3\n0.1,1,2\n",
    "missing_time.csv": "time_s,a_x,a_y,a_z\n0,1,2,3\n,1,2,3\n",
    "empty.csv": "",
}
BAD_MATCH = {
    "unknown_units": "units 'furlong'", "count_mismatch": "NumMarkers=3", "too_many_columns": "columns",
    "too_few_columns": "at most 1", "frame_mismatch": "NumFrames=5", "non_numeric": "non-numeric value 'abc'",
    "zero_frames": "zero frames", "not_trc": "not a TRC file", "not_numeric": "non-numeric value 'two'",
    "one_frame": "one frame", "non_uniform": "not uniformly spaced", "decreasing": "does not increase",
    "bad_header": "time_s", "bad_columns": "expected <name>_x", "ragged": "3 fields",
    "missing_time": "time_s is missing", "empty": "empty",
}


@pytest.mark.parametrize("name", sorted(BAD_TEXT))
def test_bad_text_file_is_one_clear_error_naming_the_file(tmp_path, name):
    path = tmp_path / name
    path.write_text(BAD_TEXT[name])
    with pytest.raises(FileFormatError) as info:
        read_markers(path)
    message = str(info.value)
    assert message.startswith(str(path)) and "\n" not in message
    assert BAD_MATCH[path.stem] in message


def test_unknown_extension_and_missing_file_are_errors(tmp_path):
    with pytest.raises(FileFormatError, match=r"x\.mat.*extension '\.mat'"):
        read_markers(tmp_path / "x.mat")
    with pytest.raises(FileFormatError, match=r"nothere\.trc: no such file"):
        read_markers(tmp_path / "nothere.trc")


def test_binary_data_in_a_text_format_is_refused(tmp_path):
    path = tmp_path / "bin.csv"
    path.write_bytes(b"\x00\x01\x02garbage")
    with pytest.raises(FileFormatError, match="binary"):
        read_markers(path)


@pytest.fixture()
def good_c3d(tmp_path):
    return write_markers(_sample(), tmp_path / "good.c3d").read_bytes()


@pytest.mark.parametrize("damage", ["random", "short", "params_cut", "data_cut", "overlap"])
def test_damaged_c3d_is_an_error_not_a_crash(tmp_path, good_c3d, damage):
    raw = bytearray(good_c3d)
    if damage == "random":
        raw = np.random.default_rng(1).integers(0, 256, 3000, dtype=np.uint8).tobytes()
    elif damage == "short":
        raw = raw[:100]
    elif damage == "params_cut":        # ezc3d alone loops forever on this one
        raw = raw[:700]
    elif damage == "data_cut":
        raw = raw[:len(raw) - 600]
    elif damage == "overlap":           # a description running into the next record: ezc3d alone hangs
        start = (raw[0] - 1) * 512 + 4
        n_chars = abs(int(np.int8(raw[start])))
        body = start + 2 + n_chars + 2  # first record (a group): description length byte
        raw[body] = 200
    path = tmp_path / f"{damage}.c3d"
    path.write_bytes(bytes(raw))
    with pytest.raises(FileFormatError, match=rf"{damage}\.c3d: "):
        read_markers(path)


def test_truncated_c3d_data_reports_the_frame_counts(tmp_path):
    data = MarkerData(np.ones((200, 3, 3)), ("a", "b", "c"), 100.0)
    raw = write_markers(data, tmp_path / "full.c3d").read_bytes()
    path = tmp_path / "cut.c3d"
    path.write_bytes(raw[:len(raw) - 1024])
    with pytest.raises(FileFormatError, match=r"truncated C3D file: ezc3d would read 200 frames .*holds at most 181$"):
        read_markers(path)


# --- writing: atomic, never over an input ---------------------------------------------------------

def _assert_empty(folder):
    assert sorted(p.name for p in folder.iterdir()) == []


@pytest.mark.parametrize("target, kwargs, error", [
    ("m.xyz", {}, FileFormatError),
    ("m.csv", {"units": "m"}, InputError),
    ("m.trc", {"units": "inch"}, InputError),
])
def test_refused_writes_leave_the_folder_empty(tmp_path, target, kwargs, error):
    out = tmp_path / "out"
    out.mkdir()
    with pytest.raises(error, match=target.replace(".", r"\.")):
        write_markers(_sample(), out / target, **kwargs)
    _assert_empty(out)


def test_one_frame_csv_is_refused_and_nothing_written(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    with pytest.raises(InputError, match="two frames"):
        write_markers(MarkerData(np.zeros((1, 1, 3)), ("a",), 60.0), out / "one.csv")
    _assert_empty(out)


def test_failed_c3d_verification_writes_nothing(tmp_path, monkeypatch):
    out = tmp_path / "out"
    out.mkdir()
    real = fm.c3d.read_c3d

    def corrupt(path):
        data = real(path)
        return MarkerData(data.positions + 1.0, data.names, data.rate_hz)

    monkeypatch.setattr(fm.c3d, "read_c3d", corrupt)       # the read-back check of the C3D writer
    with pytest.raises(FileFormatError, match="does not read back the same"):
        write_markers(_sample(), out / "m.c3d")
    _assert_empty(out)


def test_writing_over_the_input_is_refused(tmp_path):
    path = write_markers(_sample(), tmp_path / "m.trc")
    before = path.read_bytes()
    with pytest.raises(FacevisError, match="overwrite the input"):
        write_markers(read_markers(path), path)
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.trc"]


def test_c3d_writer_refuses_more_than_65535_frames(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    data = MarkerData(np.zeros((fm.C3D_MAX_FRAMES + 1, 1, 3)), ("a",), 1000.0)
    with pytest.raises(InputError, match="at most 65535 frames"):
        write_markers(data, out / "long.c3d")
    _assert_empty(out)


# --- C3D: facevis reads what ezc3d reads ------------------------------------------------------------
#
# The reference is ezc3d itself: every file below is read by ezc3d directly and by read_markers, and the
# two must agree exactly (names, frame count, rate, positions in mm with NaN where missing).

VICON = Path(__file__).resolve().parents[2] / "sample_data" / "vicon" / "Vicon.c3d"
_MM = {"mm": 1.0, "cm": 10.0, "m": 1000.0}


def _ezc3d_reading(path):
    """What ezc3d 1.7 reads: (labels, rate, positions (n_frames, n_points, 3) in mm, NaN where missing, c3d)."""
    c = ezc3d.c3d(str(path))
    point = c["parameters"]["POINT"]
    labels, k = list(point["LABELS"]["value"]), 2
    while f"LABELS{k}" in point:
        labels += list(point[f"LABELS{k}"]["value"])
        k += 1
    units = point["UNITS"]["value"][0].strip() if len(point["UNITS"]["value"]) else "mm"
    pts = c["data"]["points"]
    xyz = pts[:3].transpose(2, 1, 0) * _MM[units]
    missing = np.isnan(xyz).any(axis=2) | (c["data"]["meta_points"]["residuals"][0].T < 0)
    xyz[missing] = np.nan
    return tuple(s.strip() for s in labels[:pts.shape[1]]), float(point["RATE"]["value"][0]), xyz, c


def _assert_reads_like_ezc3d(path) -> MarkerData:
    data = read_markers(path)
    names, rate, xyz, _ = _ezc3d_reading(path)
    assert data.names == names
    assert data.rate_hz == rate
    assert data.positions.shape == xyz.shape
    np.testing.assert_array_equal(data.positions, xyz)          # NaN in the same places
    return data


def _i8(byte: int) -> int:
    return byte - 256 if byte > 127 else byte


def _c3d_params(raw) -> dict:
    """{(group, name): (type, dims, data offset)} of an Intel C3D, following the records' offsets (C3D spec)."""
    pos = (raw[0] - 1) * 512 + 4
    groups, params = {}, {}
    while True:
        n = abs(_i8(raw[pos]))
        if n == 0:
            break
        gid, name = _i8(raw[pos + 1]), bytes(raw[pos + 2:pos + 2 + n]).decode()
        (offset,) = struct.unpack_from("<H", raw, pos + 2 + n)
        body = pos + 4 + n
        if gid < 0:
            groups[-gid] = name
        else:
            ptype, ndims = _i8(raw[body]), raw[body + 1]
            params[(gid, name)] = (ptype, tuple(raw[body + 2:body + 2 + ndims]), body + 2 + ndims)
        if offset == 0:
            break
        pos += 2 + n + offset
    return {(groups[g], name): v for (g, name), v in params.items()}


def _patch(path, group, name, fmt, *values):
    """Overwrite the values of a parameter in place (same type and size)."""
    raw = bytearray(path.read_bytes())
    struct.pack_into(fmt, raw, _c3d_params(raw)[(group, name)][2], *values)
    path.write_bytes(bytes(raw))
    return path


def _header(raw):
    """(n_points, analog values per frame, first, last, data start byte) of an Intel or DEC header."""
    n_points, n_analog, first, last = struct.unpack_from("<4H", raw, 2)
    return n_points, n_analog, first, last, (struct.unpack_from("<H", raw, 16)[0] - 1) * 512


def _recording(path, *, n_markers=54, n_frames=29, rate=30.0, analog=None, trial=None, long_frames=None,
               names=None, seed=3):
    """A C3D written by ezc3d: random positions with gaps; ``analog`` = (channels, samples per frame);
    ``trial`` = (start, end) written as the int16 pairs of TRIAL:ACTUAL_START_FIELD / ACTUAL_END_FIELD."""
    rng = np.random.default_rng(seed)
    names = names or tuple(f"M{k:02d}" for k in range(1, n_markers + 1))
    c = ezc3d.c3d()
    c["parameters"]["POINT"]["RATE"]["value"] = [rate]
    c["parameters"]["POINT"]["LABELS"]["value"] = names
    c.add_parameter("POINT", "UNITS", "mm")
    pts = np.ones((4, len(names), n_frames))
    pts[:3] = rng.uniform(-200, 200, size=(3, len(names), n_frames)).astype(np.float32)
    residuals = np.zeros((1, len(names), n_frames))
    residuals[0, min(1, len(names) - 1), 3:7] = -1              # a gap in marker 2, frames 3-6
    residuals[0, -1, -2:] = -1                                  # and in the last marker, last two frames
    c["data"]["points"] = pts
    c["data"]["meta_points"] = {"residuals": residuals,
                                "camera_masks": np.zeros((7, len(names), n_frames), dtype=bool)}
    if analog:
        n_channels, per_frame = analog
        c["parameters"]["ANALOG"]["RATE"]["value"] = [rate * per_frame]
        c["parameters"]["ANALOG"]["LABELS"]["value"] = tuple(f"EMG{k}" for k in range(n_channels))
        c["data"]["analogs"] = rng.integers(-1000, 1000, size=(1, n_channels, n_frames * per_frame)).astype(float)
    if trial:
        for key, field in zip(("ACTUAL_START_FIELD", "ACTUAL_END_FIELD"), trial):
            c.add_parameter("TRIAL", key, [field & 0xFFFF, field >> 16])
            c["parameters"]["TRIAL"][key]["type"] = 2           # int16, as capture software writes them
            c["parameters"]["TRIAL"][key]["value"] = np.array([field & 0xFFFF, field >> 16])
    if long_frames is not None:
        c.add_parameter("POINT", "LONG_FRAMES", [float(long_frames)])
    c.write(str(path))
    return path


def test_real_vicon_file_reads_as_ezc3d_reads_it():
    data = _assert_reads_like_ezc3d(VICON)
    assert (data.n_frames, data.n_markers, data.rate_hz, data.units) == (580, 51, 100.0, "mm")
    assert data.names[0] == "boite:gauche_ext" and data.names[-1].startswith("Daphnee:")
    assert data.start_time_s == 0.0
    assert data.gaps()["boite:droite_int"] == [(211, 2), (215, 3), (221, 1), (224, 4)]
    assert sum(1 for runs in data.gaps().values() if runs) == 13
    assert ezc3d.c3d(str(VICON))["data"]["analogs"].shape == (1, 38, 11600)    # analog channels beside the points


def test_real_vicon_file_cut_by_one_byte_is_refused_while_ezc3d_reads_it_short(tmp_path):
    raw = VICON.read_bytes()
    n_points, n_analog, _, _, start = _header(raw)
    frame_bytes = 4 * 4 * n_points + 4 * n_analog                # float points and float analog samples
    assert frame_bytes == 816 + 3040
    path = tmp_path / "cut.c3d"
    path.write_bytes(raw[:start + 580 * frame_bytes - 1])
    assert ezc3d.c3d(str(path))["data"]["points"].shape[2] == 579          # ezc3d alone: silently short
    with pytest.raises(FileFormatError, match=r"cut\.c3d: truncated C3D file: ezc3d would read 580 frames "
                                              r"\(POINT:FRAMES = 580\).*holds at most 579$"):
        read_markers(path)
    path.write_bytes(raw[:start + 580 * frame_bytes])                       # exactly the data: read
    assert read_markers(path).n_frames == 580


def test_optotrak_style_trial_fields_claiming_more_frames_are_ignored_as_ezc3d_ignores_them(tmp_path):
    """The OPTOTRAK export of issue 11: 54 markers, 30 Hz, 29 frames, TRIAL fields claiming 1149 frames."""
    path = _recording(tmp_path / "optotrak.c3d", trial=(1, 1149))
    _, _, _, c = _ezc3d_reading(path)
    trial = c["parameters"]["TRIAL"]
    assert trial["ACTUAL_START_FIELD"]["type"] == 2 and list(trial["ACTUAL_END_FIELD"]["value"]) == [1149, 0]
    assert (c["header"]["points"]["first_frame"], c["header"]["points"]["last_frame"]) == (0, 28)
    assert list(c["parameters"]["POINT"]["FRAMES"]["value"]) == [29]
    data = _assert_reads_like_ezc3d(path)
    assert (data.n_frames, data.n_markers, data.rate_hz) == (29, 54, 30.0)
    assert data.gaps()["M02"] == [(3, 4)] and data.gaps()["M54"] == [(27, 2)]


def test_trial_fields_above_65535_frames_are_ignored_too(tmp_path):
    path = _recording(tmp_path / "long.c3d", n_markers=1, n_frames=10, rate=60.0, trial=(1, 70000))
    assert _assert_reads_like_ezc3d(path).n_frames == 10


@pytest.mark.parametrize("long_frames", [5000.0, 3.0, 1e9])
def test_point_long_frames_disagreeing_is_ignored_as_ezc3d_ignores_it(tmp_path, long_frames):
    path = _recording(tmp_path / "lf.c3d", long_frames=long_frames)
    assert list(_ezc3d_reading(path)[3]["parameters"]["POINT"]["LONG_FRAMES"]["value"]) == [long_frames]
    assert _assert_reads_like_ezc3d(path).n_frames == 29


def test_point_frames_below_the_header_count_is_what_ezc3d_reads(tmp_path):
    path = _patch(_recording(tmp_path / "f20.c3d"), "POINT", "FRAMES", "<h", 20)
    data = _assert_reads_like_ezc3d(path)
    assert data.n_frames == 20                                   # POINT:FRAMES wins over the header's 29


def test_point_frames_above_what_the_data_hold_is_refused(tmp_path):
    path = _patch(_recording(tmp_path / "f40.c3d"), "POINT", "FRAMES", "<h", 40)
    assert ezc3d.c3d(str(path))["data"]["points"].shape[2] == 29            # ezc3d alone: silently short
    with pytest.raises(FileFormatError, match=r"f40\.c3d: truncated C3D file: ezc3d would read 40 frames "
                                              r"\(POINT:FRAMES = 40\).*holds at most 29$"):
        read_markers(path)


def test_point_frames_zero_falls_back_to_the_header_count(tmp_path):
    path = _patch(_recording(tmp_path / "f0.c3d"), "POINT", "FRAMES", "<h", 0)
    assert _assert_reads_like_ezc3d(path).n_frames == 29


def test_zero_based_header_frames_are_read_as_ezc3d_reads_them(tmp_path):
    """Some writers number frames from 0: header first 0, last 28 means 29 frames to ezc3d."""
    path = _patch(_recording(tmp_path / "zero.c3d"), "POINT", "FRAMES", "<h", 0)
    raw = bytearray(path.read_bytes())
    struct.pack_into("<2H", raw, 6, 0, 28)
    path.write_bytes(bytes(raw))
    assert _assert_reads_like_ezc3d(path).n_frames == 29


def test_absurd_point_frames_is_refused_before_reading(tmp_path):
    path = _patch(_recording(tmp_path / "huge.c3d", n_markers=2, n_frames=5), "POINT", "FRAMES", "<H", 65000)
    with pytest.raises(FileFormatError, match=r"huge\.c3d: truncated C3D file: ezc3d would read 65000 frames"):
        read_markers(path)


def test_absurd_point_count_is_refused_before_reading(tmp_path):
    path = _patch(_recording(tmp_path / "used.c3d", n_markers=2, n_frames=5), "POINT", "USED", "<h", 30000)
    with pytest.raises(FileFormatError, match=r"used\.c3d: truncated C3D file: ezc3d would read 5 frames"):
        read_markers(path)
    _patch(path, "POINT", "USED", "<h", -3)
    with pytest.raises(FileFormatError, match=r"used\.c3d: the C3D file holds -3 3-D points \(POINT:USED\); "
                                              r"expected 1 to 65535"):
        read_markers(path)


def test_header_count_65535_reads_to_the_end_of_the_file_as_ezc3d_does(tmp_path):
    """Vicon's convention for long trials: 65535 frames in the header and POINT:FRAMES (-1 as int16), the
    real count elsewhere; ezc3d then reads whole frames up to the end of the file (when there is no
    ROTATION group, which ezc3d itself always writes: here it is renamed)."""
    path = _recording(tmp_path / "long.c3d", n_markers=2, n_frames=10, rate=100.0)
    raw = bytearray(path.read_bytes())
    at = raw.index(b"ROTATION")
    raw[at:at + 8] = b"ROTATIOX"
    struct.pack_into("<2H", raw, 6, 1, 65535)
    data_start = _header(raw)[4]
    path.write_bytes(bytes(raw[:data_start + 10 * 32]))
    _patch(path, "POINT", "FRAMES", "<h", -1)
    c = ezc3d.c3d(str(path))
    assert "ROTATION" not in c["parameters"]
    assert c["data"]["points"].shape == (4, 2, 10)
    assert _assert_reads_like_ezc3d(path).n_frames == 10
    path.write_bytes(path.read_bytes() + bytes(32 * 3 + 5))      # zero padding: three more (zero) frames
    assert _assert_reads_like_ezc3d(path).n_frames == 13


@pytest.mark.parametrize("ratio", [-32768, 30000])
def test_absurd_rotation_ratio_is_refused_before_ezc3d_reads_it(tmp_path, ratio):
    """ezc3d writes an empty ROTATION group in every file; its Python binding sizes an array by
    frames x ROTATION:RATIO even when no rotation is read, and crashes on -32768."""
    path = _patch(_recording(tmp_path / "rot.c3d", n_markers=2, n_frames=2000), "ROTATION", "RATIO", "<h", ratio)
    with pytest.raises(FileFormatError, match=r"rot\.c3d: (damaged C3D ROTATION group: -32768 subframes per frame; "
                                              r"expected 0 to 65535|the C3D file holds 60000000 rotation samples)"):
        read_markers(path)


def _trimmed(path, frame_bytes, n_frames, cut=0):
    """The file without padding after its data (and ``cut`` more bytes fewer)."""
    raw = path.read_bytes()
    start = _header(raw)[4]
    assert len(raw) >= start + n_frames * frame_bytes
    path.write_bytes(raw[:start + n_frames * frame_bytes - cut])
    return path


def test_analog_channels_beside_the_points_count_in_the_frame_size(tmp_path):
    # 3 float points (16 bytes each) + 10 analog samples per frame of 2 float channels (4 bytes each).
    frame_bytes = 3 * 16 + 10 * 2 * 4
    path = _trimmed(_recording(tmp_path / "emg.c3d", n_markers=3, n_frames=20, rate=100.0, analog=(2, 10)),
                    frame_bytes, 20)
    assert ezc3d.c3d(str(path))["data"]["analogs"].shape == (1, 2, 200)
    assert _assert_reads_like_ezc3d(path).n_frames == 20
    _trimmed(path, frame_bytes, 20, cut=1)
    assert ezc3d.c3d(str(path))["data"]["points"].shape[2] == 19
    with pytest.raises(FileFormatError, match=r"emg\.c3d: truncated .*128 bytes a frame\) holds at most 19$"):
        read_markers(path)


# Re-encoding an Intel C3D written by ezc3d (which writes only Intel float files) for the other
# processors and for 16-bit integer data, by the C3D specification.

def _dec_float(value: float) -> bytes:
    """A float in DEC (VAX F) format: the IEEE bits with the 16-bit halves swapped and the exponent + 2."""
    if value == 0:
        return bytes(4)
    b = struct.pack("<f", value)
    return bytes((b[2], b[3] + 1, b[0], b[1]))


def _reencode(raw: bytes, processor: str) -> bytes:
    """The same Intel float C3D for processor ``'dec'`` (85: little-endian integers, DEC floats) or ``'mips'``
    (86: big-endian integers and IEEE floats)."""
    out = bytearray(raw)
    order = {"dec": "<", "mips": ">"}[processor]

    def word(at):
        out[at:at + 2] = struct.pack(order + "h", *struct.unpack_from("<h", raw, at))

    def real(at):
        (value,) = struct.unpack_from("<f", raw, at)
        out[at:at + 4] = _dec_float(value) if processor == "dec" else struct.pack(">f", value)

    floats = {12, 14, 20, 22}
    for at in range(2, 512, 2):
        if at not in floats:
            word(at)                                             # (event times and labels are zero)
    real(12)
    real(20)
    start = (raw[0] - 1) * 512
    out[start + 3] = {"dec": 85, "mips": 86}[processor]
    pos = start + 4
    while (n := abs(_i8(raw[pos]))) != 0:
        gid = _i8(raw[pos + 1])
        word(pos + 2 + n)                                        # offset to the next record
        (offset,) = struct.unpack_from("<H", raw, pos + 2 + n)
        if gid > 0:
            body = pos + 4 + n
            ptype, ndims = _i8(raw[body]), raw[body + 1]
            data = body + 2 + ndims
            for k in range(math.prod(raw[body + 2:data]) if ndims else 1):
                if ptype == 2:
                    word(data + 2 * k)
                elif ptype == 4:
                    real(data + 4 * k)
        if offset == 0:
            break
        pos += 2 + n + offset
    n_points, n_analog, first, last, data_start = _header(raw)
    for k in range((last - first + 1) * (4 * n_points + n_analog)):
        real(data_start + 4 * k)
    return bytes(out)


def _to_integer(raw: bytes, scale: float) -> bytes:
    """The same Intel C3D with 16-bit integer data: points at POINT:SCALE ``scale``, analogs unscaled."""
    out = bytearray(raw)
    struct.pack_into("<f", out, 12, scale)                      # header scale > 0: integer analog data
    struct.pack_into("<f", out, _c3d_params(raw)[("POINT", "SCALE")][2], scale)   # integer point data
    n_points, n_analog, first, last, data_start = _header(raw)
    n_frames = last - first + 1
    values = np.frombuffer(raw, "<f4", n_frames * (4 * n_points + n_analog), data_start).reshape(n_frames, -1)
    points = values[:, :4 * n_points].reshape(n_frames, n_points, 4)
    ints = np.zeros((n_frames, 4 * n_points + n_analog), "<i2")
    xyzw = ints[:, :4 * n_points].reshape(n_frames, n_points, 4)
    xyzw[..., :3] = np.round(points[..., :3] / scale)
    xyzw[..., 3] = np.where(points[..., 3] < 0, -256, 0)        # high byte: residual -1 (missing), low: cameras
    ints[:, 4 * n_points:] = np.round(values[:, 4 * n_points:])
    return bytes(out[:data_start]) + ints.tobytes()


@pytest.mark.parametrize("rate", [120.0, 90000.0])      # (90 kHz: a DEC float misread is 4x, out of range)
def test_dec_processor_file_reads_as_ezc3d_reads_it_and_as_the_intel_original(tmp_path, rate):
    intel = _recording(tmp_path / "intel.c3d", n_markers=5, n_frames=12, rate=rate, analog=(3, 4))
    dec = tmp_path / "dec.c3d"
    dec.write_bytes(_reencode(intel.read_bytes(), "dec"))
    assert dec.read_bytes()[(dec.read_bytes()[0] - 1) * 512 + 3] == 85
    np.testing.assert_array_equal(ezc3d.c3d(str(dec))["data"]["analogs"], ezc3d.c3d(str(intel))["data"]["analogs"])
    data = _assert_reads_like_ezc3d(dec)
    original = read_markers(intel)
    assert data.names == original.names and data.rate_hz == rate
    np.testing.assert_array_equal(data.positions, original.positions)


def test_mips_processor_file_is_refused_as_ezc3d_refuses_it(tmp_path):
    mips = tmp_path / "mips.c3d"
    mips.write_bytes(_reencode(_recording(tmp_path / "intel.c3d", n_markers=5, n_frames=12).read_bytes(), "mips"))
    with pytest.raises(RuntimeError, match="MIPS processor type not supported"):
        ezc3d.c3d(str(mips))
    with pytest.raises(FileFormatError, match=r"mips\.c3d: MIPS \(big-endian\) C3D file: ezc3d 1\.7 does not read"):
        read_markers(mips)


def test_integer_c3d_reads_as_ezc3d_reads_it_and_its_frames_are_half_the_size(tmp_path):
    intel = _recording(tmp_path / "float.c3d", n_markers=3, n_frames=20, rate=100.0, analog=(2, 10))
    path = tmp_path / "int16.c3d"
    path.write_bytes(_to_integer(intel.read_bytes(), 0.05))
    frame_bytes = 3 * 8 + 10 * 2 * 2
    assert len(path.read_bytes()) == _header(path.read_bytes())[4] + 20 * frame_bytes   # no padding at all
    data = _assert_reads_like_ezc3d(path)
    np.testing.assert_allclose(data.positions, read_markers(intel).positions, atol=0.025 + 1e-4, rtol=0)
    assert data.gaps()["M02"] == [(3, 4)]
    _trimmed(path, frame_bytes, 20, cut=1)
    with pytest.raises(FileFormatError, match=r"int16\.c3d: truncated .*64 bytes a frame\) holds at most 19$"):
        read_markers(path)


def test_dec_integer_c3d_reads_as_ezc3d_reads_it(tmp_path):
    intel = _recording(tmp_path / "float.c3d", n_markers=4, n_frames=9, rate=50.0)
    integer = tmp_path / "int.c3d"
    integer.write_bytes(_to_integer(intel.read_bytes(), 0.1))
    raw = bytearray(integer.read_bytes())
    raw[12:16] = _dec_float(0.1)                                 # DEC: only the floats change
    raw[20:24] = _dec_float(50.0)
    for name in ("SCALE", "RATE"):
        at = _c3d_params(raw)[("POINT", name)][2]
        raw[at:at + 4] = _dec_float(struct.unpack_from("<f", raw, at)[0])
    raw[(raw[0] - 1) * 512 + 3] = 85
    path = tmp_path / "dec_int.c3d"
    path.write_bytes(bytes(raw))
    assert _assert_reads_like_ezc3d(path).n_frames == 9


def test_c3d_zero_point_rate_takes_the_header_rate_as_ezc3d_does(tmp_path):
    path = _patch(_recording(tmp_path / "r0.c3d", n_frames=10), "POINT", "RATE", "<f", 0.0)
    assert _ezc3d_reading(path)[1] == 30.0
    assert _assert_reads_like_ezc3d(path).rate_hz == 30.0
    raw = bytearray(path.read_bytes())
    struct.pack_into("<f", raw, 20, 0.0)                        # and no header rate either
    path.write_bytes(bytes(raw))
    with pytest.raises(FileFormatError, match=r"r0\.c3d: the C3D point rate \(POINT:RATE, else the header's "
                                              r"rate\) is 0\.0 Hz; expected a marker frame rate from 0\.01 to "
                                              r"100000 Hz$"):
        read_markers(path)


@pytest.mark.parametrize("rate", [1e30, float("nan"), float("inf"), -30.0, 1e-6, 2e5])
def test_c3d_implausible_point_rate_is_refused_before_ezc3d_reads_it(tmp_path, rate, monkeypatch):
    path = _patch(_recording(tmp_path / "rate.c3d", n_frames=10), "POINT", "RATE", "<f", rate)
    monkeypatch.setattr(ezc3d, "c3d", None)                      # never reached
    with pytest.raises(FileFormatError, match=r"rate\.c3d: the C3D point rate .* Hz; expected a marker frame "
                                              r"rate from 0\.01 to 100000 Hz$"):
        read_markers(path)


@pytest.mark.parametrize("value, shown", [(np.inf, "inf"), (-2.0**100, repr(-2.0**100))])
def test_c3d_non_finite_or_absurd_coordinate_of_a_valid_sample_is_refused(tmp_path, value, shown):
    xyz = np.ones((4, 2, 3))
    xyz[2, 1, 0] = value
    path = _ezc3d_file(tmp_path / "inf.c3d", xyz, ["a", "b"], units="m")
    with pytest.raises(FileFormatError, match=rf"inf\.c3d: point 'b', frame 2: x = {re.escape(shown)} m; "
                                              r"expected a finite coordinate within \+-1e\+09 mm"):
        read_markers(path)


def test_c3d_garbage_under_a_missing_sample_is_not_looked_at(tmp_path):
    xyz = np.ones((4, 2, 3))
    xyz[2, 1] = 1e30
    residuals = np.zeros((4, 2))
    residuals[2, 1] = -1.0
    path = _ezc3d_file(tmp_path / "masked.c3d", xyz, ["a", "b"], residuals=residuals)
    assert read_markers(path).gaps() == {"a": [], "b": [(2, 1)]}


def test_c3d_labels_in_latin1_are_decoded(tmp_path):
    path = _ezc3d_file(tmp_path / "latin.c3d", np.ones((2, 2, 3)), ["levre", "nez"])
    raw = bytearray(path.read_bytes())
    raw[raw.index(b"levre") + 1] = 0xE8                           # 'lèvre' written in Latin-1
    path.write_bytes(bytes(raw))
    assert read_markers(path).names == ("lèvre", "nez")


# --- plausible numbers in TRC and CSV files -----------------------------------------------------------

@pytest.mark.parametrize("rate", ["1e300", "1e-300", "nan", "inf", "0", "-60", "0.001", "200000"])
def test_trc_implausible_data_rate_is_refused_with_the_range(tmp_path, rate):
    path = tmp_path / "rate.trc"
    path.write_text(_trc_text(rate=rate))
    with pytest.raises(FileFormatError, match=r"rate\.trc: TRC header DataRate is .* Hz; expected a marker frame "
                                              r"rate from 0\.01 to 100000 Hz$"):
        read_markers(path)


def test_trc_zero_data_rate_does_not_fall_back_to_the_camera_rate(tmp_path):
    path = tmp_path / "m.trc"
    path.write_text(_trc_text().replace("100.00\t100.00\t2", "0\t100.00\t2"))
    with pytest.raises(FileFormatError, match="DataRate is 0.0 Hz"):
        read_markers(path)


@pytest.mark.parametrize("value", ["1e400", "2.5", "-1", "nan", "many"])
def test_trc_num_frames_must_be_a_whole_number(tmp_path, value):
    path = tmp_path / "n.trc"
    path.write_text(_trc_text(num_frames=value))
    with pytest.raises(FileFormatError, match=rf"n\.trc: TRC header NumFrames is '{re.escape(value)}'; expected a "
                                              r"whole number from 0 to 100000000$"):
        read_markers(path)


@pytest.mark.parametrize("num_frames, rate, match", [
    (60_000_000, "100.00", r"declares 60000000 frames of 2 markers \(120000000 samples\); expected at most 1e\+08"),
    (200_000, "0.1", r"declares 200000 frames at 0.1 Hz, 2e\+06 s; expected a recording of at most 1e\+06 s"),
])
def test_trc_absurd_declared_size_is_refused_before_reading_rows(tmp_path, num_frames, rate, match):
    path = tmp_path / "big.trc"
    path.write_text(_trc_text(num_frames=num_frames, rate=rate))
    with pytest.raises(FileFormatError, match=match):
        read_markers(path)


@pytest.mark.parametrize("cut", ["1\t0.00\t1\t2\t3\t4\t5\t6\n2\t0.01\t1.5\t2.",      # in a number
                                 "1\t0.00\t1\t2\t3\t4\t5\t6\n2\t0.01\t1.5\t"])       # after a tab
def test_trc_cut_in_the_middle_of_a_row_is_refused(tmp_path, cut):
    text = _trc_text(rows=["1\t0.00\t1\t2\t3\t4\t5\t6", "2\t0.01\t1.5\t2.5\t3.5\t4\t5\t6"])
    head = text[:text.index("1\t0.00")]
    path = tmp_path / "cut.trc"
    path.write_text(head + cut)
    with pytest.raises(FileFormatError, match=r"cut\.trc: line 8, the last data line, has no line end: the file is "
                                              r"truncated \(if it is complete, end its last line\)$"):
        read_markers(path)
    head = head.replace("100.00\t100.00\t2\t", "100.00\t100.00\t3\t")      # NumFrames 3
    path.write_text(head + cut + "\n" + "3\t0.02\t1\t2\t3\t4\t5\t6\n")    # the cut row in the middle
    with pytest.raises(FileFormatError, match=r"cut\.trc: line 8 stops inside the coordinates of marker 'A' "
                                              r"\(\d of 8 columns\): the row is cut"):
        read_markers(path)


def test_trc_row_ending_after_a_whole_marker_is_missing_its_last_markers(tmp_path):
    path = tmp_path / "short.trc"
    path.write_text(_trc_text(rows=["1\t0.00\t1\t2\t3\t4\t5\t6", "2\t0.01\t1.5\t2.5\t3.5\t", "3\t0.02"]))
    data = read_markers(path)
    assert data.gaps() == {"A": [(2, 1)], "B": [(1, 2)]}
    np.testing.assert_array_equal(data.positions[1, 0], [1.5, 2.5, 3.5])
    path.write_text(_trc_text(rows=["1\t0.00\t1\t2\t3\t4\t5\t6", "2\t0.01\t1.5\t2.5\t3.5"]).rstrip("\n"))
    with pytest.raises(FileFormatError, match="line 8, the last data line, has no line end: the file is truncated"):
        read_markers(path)


@pytest.mark.parametrize("field, shown", [("inf", "inf"), ("-Infinity", "-inf"), ("1e300", "1e+300")])
def test_trc_infinite_or_absurd_coordinate_is_refused_with_its_place(tmp_path, field, shown):
    path = tmp_path / "m.trc"
    path.write_text(_trc_text(units="m", rows=["1\t0.00\t1\t2\t3\t4\t5\t6", f"2\t0.01\t1\t2\t3\t4\t{field}\t6"]))
    with pytest.raises(FileFormatError, match=rf"m\.trc: line 8, column 7: coordinate {re.escape(shown)} m; expected "
                                              r"a finite coordinate within \+-1e\+09 mm"):
        read_markers(path)


def test_trc_largest_plausible_coordinate_in_metres_reads(tmp_path):
    path = tmp_path / "m.trc"
    path.write_text(_trc_text(units="m", rows=["1\t0.00\t1e6\t2\t3\t4\t5\t-1e6"]))
    assert read_markers(path).positions[0, 1, 2] == -1e9


@pytest.mark.parametrize("time", ["1e300", "inf", "-2e10"])
def test_trc_implausible_start_time_is_refused(tmp_path, time):
    path = tmp_path / "t.trc"
    path.write_text(_trc_text(rows=[f"1\t{time}\t1\t2\t3\t4\t5\t6"]))
    with pytest.raises(FileFormatError, match=r"t\.trc: line 7, column 2 \(the Time of the first frame\): time .* s; "
                                              r"expected a finite time within \+-1e\+10 s$"):
        read_markers(path)


@pytest.mark.parametrize("times, match", [
    ("0,1e300,2e300", r"line 3, column 1 \(time_s\): time 1e\+300 s; expected a finite time within \+-1e\+10 s"),
    ("0,inf,1", r"line 3, column 1 \(time_s\): time inf s"),
    ("0,1e-300,2e-300", r"the frame rate implied by time_s \(mean step 1e-300 s\) is 9\.9+e\+299 Hz; expected a "
                        r"marker frame rate from 0\.01 to 100000 Hz$"),
    ("0,1000,2000", r"the frame rate implied by time_s \(mean step 1000.0 s\) is 0.001 Hz"),
    ("0,1e-6,2e-6", r"the frame rate implied by time_s \(mean step 1e-06 s\) is 1000000\.0 Hz"),
])
def test_csv_implausible_times_are_refused_naming_the_field(tmp_path, times, match):
    path = tmp_path / "t.csv"
    path.write_text("time_s,a_x,a_y,a_z\n" + "".join(f"{t},1,2,3\n" for t in times.split(",")))
    with pytest.raises(FileFormatError, match=rf"t\.csv: {match}"):
        read_markers(path)


def test_csv_unix_times_are_plausible(tmp_path):
    path = tmp_path / "unix.csv"
    path.write_text("time_s,a_x,a_y,a_z\n1700000000.0,1,2,3\n1700000000.5,1,2,3\n1700000001.0,1,2,3\n")
    data = read_markers(path)
    assert data.rate_hz == 2.0 and data.start_time_s == 1.7e9


def test_csv_long_recording_is_refused_by_its_duration(tmp_path):
    path = tmp_path / "slow.csv"
    path.write_text("time_s,a_x,a_y,a_z\n" + "".join(f"{k * 100},1,2,3\n" for k in range(10_002)))
    with pytest.raises(FileFormatError, match=r"slow\.csv: the CSV file holds 10002 frames at 0\.01 Hz, "
                                              r"1\.0002e\+06 s; expected a recording of at most 1e\+06 s$"):
        read_markers(path)


def test_csv_infinite_coordinate_is_refused_and_nan_is_missing(tmp_path):
    path = tmp_path / "m.csv"
    path.write_text("time_s,a_x,a_y,a_z\n0,1,2,3\n0.5,NaN,nan,\n1.0,1,-inf,3\n")
    with pytest.raises(FileFormatError, match=r"m\.csv: line 4, column 3: coordinate -inf mm; expected a finite"):
        read_markers(path)


@pytest.mark.parametrize("ext, text", [
    ("csv", "time_s,a_x,a_y,a_z\n0,1,2,3\n0.5,1,2,3.1"),                 # cut inside the last number
    ("trc", _trc_text(rows=["1\t0.00\t1\t2\t3\t4\t5\t6", "2\t0.01\t1.5\t2.5\t3.5\t4\t5\t6.2"]).rstrip("\n")),
])
def test_text_file_cut_in_its_last_number_is_refused(tmp_path, ext, text):
    path = tmp_path / f"cut.{ext}"
    path.write_text(text)
    with pytest.raises(FileFormatError, match=rf"cut\.{ext}: line \d, the last data line, has no line end: the file "
                                              r"is truncated \(if it is complete, end its last line\)$"):
        read_markers(path)
    path.write_text(text + "\n\n")
    assert read_markers(path).n_frames == 2


def test_large_text_file_is_converted_in_blocks(tmp_path):
    data = MarkerData(np.arange(3 * 10_000 * 3, dtype=float).reshape(10_000, 3, 3), ("a", "b", "c"), 250.0)
    for ext in ("trc", "csv"):
        back = read_markers(write_markers(data, tmp_path / f"big.{ext}"))
        np.testing.assert_array_equal(back.positions, data.positions)
    path = tmp_path / "bad.csv"
    lines = (tmp_path / "big.csv").read_text().splitlines()
    lines[9000] = lines[9000].replace(",", ",x", 1)              # in the third block of 4096 rows
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(FileFormatError, match=r"bad\.csv: line 9001, column 2: non-numeric value 'x"):
        read_markers(path)


@pytest.mark.parametrize("kwargs, match", [
    ({"rate_hz": 1e6}, r"rate_hz 1000000.0 Hz is outside the plausible 0.01 to 100000 Hz"),
    ({"positions": np.full((2, 1, 3), 2e9)}, r"a position is beyond \+-1e\+09 mm"),
    ({"start_time_s": 1e11}, r"start_time_s 100000000000\.0 s is outside \+-1e\+10 s"),
])
@pytest.mark.parametrize("ext", ["trc", "csv", "c3d"])
def test_writers_refuse_what_the_readers_would_refuse(tmp_path, kwargs, match, ext):
    args = {"positions": np.zeros((2, 1, 3)), "names": ("a",), "rate_hz": 60.0} | kwargs
    out = tmp_path / "out"
    out.mkdir()
    with pytest.raises(InputError, match=rf"m\.{ext}: {match}"):
        write_markers(MarkerData(**args), out / f"m.{ext}")
    _assert_empty(out)


# --- paths that are not regular files --------------------------------------------------------------

@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="no FIFOs on this system")
@pytest.mark.parametrize("name", ["x.c3d", "x.trc", "x.csv"])
def test_a_fifo_is_refused_without_blocking(tmp_path, name):
    path = tmp_path / name
    os.mkfifo(path)
    result = {}

    def read():
        try:
            read_markers(path)
        except FileFormatError as exc:
            result["error"] = str(exc)

    worker = threading.Thread(target=read, daemon=True)
    worker.start()
    worker.join(10)
    if worker.is_alive():                                       # unblock it before failing
        os.close(os.open(path, os.O_WRONLY | os.O_NONBLOCK))
    assert not worker.is_alive(), "read_markers blocked on a FIFO"
    assert result["error"] == f"{path}: is a named pipe (FIFO), not a regular file; expected a marker file"


def test_a_directory_is_refused(tmp_path):
    (tmp_path / "rec.c3d").mkdir()
    with pytest.raises(FileFormatError, match=r"rec\.c3d: is a directory, expected a marker file"):
        read_markers(tmp_path / "rec.c3d")


# --- damaged bytes never raise anything but FileFormatError (property test) ---------------------

def _good_files(folder) -> list:
    data = _sample(12)
    files = [write_markers(data, folder / f"good.{ext}") for ext in ("trc", "csv", "c3d")]
    files.append(_recording(folder / "emg.c3d", n_markers=3, n_frames=6, rate=100.0, analog=(2, 4)))
    return files


def test_damaged_bytes_give_marker_data_or_a_file_format_error(tmp_path_factory):
    hypothesis = pytest.importorskip("hypothesis")
    st = hypothesis.strategies
    folder = tmp_path_factory.mktemp("good")
    sources = [(p.suffix, p.read_bytes()) for p in _good_files(folder)]
    out = tmp_path_factory.mktemp("damaged")

    @hypothesis.settings(max_examples=50, deadline=None, database=None,
                         suppress_health_check=[hypothesis.HealthCheck.too_slow])
    @hypothesis.given(source=st.sampled_from(sources), keep=st.one_of(st.none(), st.floats(0, 1)),
                      flips=st.lists(st.tuples(st.floats(0, 1), st.integers(1, 255)), max_size=8))
    def check(source, keep, flips):
        """Keep the first ``keep`` fraction of the bytes (all if None), then XOR bytes with the masks."""
        ext, raw = source
        raw = bytearray(raw if keep is None else raw[:int(len(raw) * keep)])
        for where, mask in flips:
            if raw:
                raw[min(int(where * len(raw)), len(raw) - 1)] ^= mask
        path = out / f"damaged{ext}"
        path.write_bytes(bytes(raw))
        try:
            data = read_markers(path)
        except FileFormatError as exc:
            assert str(exc).startswith(f"{path}: ") and "\n" not in str(exc)
        else:
            assert isinstance(data, MarkerData) and data.n_frames >= 1
            assert not np.isinf(data.positions).any()

    check()


# --- the package: one module per format, the shared checks ----------------------------------------

def test_every_extension_has_one_format_module_and_the_package_reexports_its_names():
    from facevis.io.markers import c3d, core, csv, trc

    assert fm.MARKER_EXTENSIONS == (".c3d", ".trc", ".csv")
    assert {ext: (f.read, f.write) for ext, f in fm.MARKER_FORMATS.items()} == {
        ".c3d": (c3d.read_c3d, c3d.write_c3d), ".trc": (trc.read_trc, trc.write_trc),
        ".csv": (csv.read_csv, csv.write_csv)}
    assert fm.MarkerData is core.MarkerData and fm.C3D_MAX_FRAMES == c3d.C3D_MAX_FRAMES
    assert all(hasattr(fm, name) for name in fm.__all__)
    import csv as stdlib_csv  # the format module facevis.io.markers.csv does not shadow the stdlib's

    assert stdlib_csv is not csv and hasattr(stdlib_csv, "reader") and "facevis" not in stdlib_csv.__file__


def test_a_format_module_reads_what_write_markers_wrote(tmp_path):
    from facevis.io.markers import csv, trc

    data = _sample()
    back = trc.read_trc(write_markers(data, tmp_path / "m.trc"))
    np.testing.assert_allclose(back.positions, data.positions, atol=1e-6)
    assert csv.read_csv(write_markers(data, tmp_path / "m.csv")).names == NAMES


def test_the_shared_checks_refuse_what_no_recording_holds():
    from facevis.io.markers import core

    path = Path("m.trc")
    assert core.canonical_units(" Metres ") == "m" and core.canonical_units("inch") is None
    assert core.check_rate(path, 60.0, "DataRate") == 60.0
    with pytest.raises(FileFormatError, match="m.trc: DataRate is inf Hz"):
        core.check_rate(path, math.inf, "DataRate")
    with pytest.raises(FileFormatError, match="70000 markers; expected at most 65535"):
        core.check_extent(path, 1, 70_000, 60.0, "the file holds")
    with pytest.raises(FileFormatError, match="expected a recording of at most"):
        core.check_extent(path, 10**7, 1, 0.01, "the file holds")
    with pytest.raises(FileFormatError, match="line 3: time nan s"):
        core.check_time(path, math.nan, "line 3")
    mask = core.implausible(np.array([0.0, np.nan, -np.inf, 2e6, 9e8]), core.MM_PER_UNIT["m"])
    assert mask.tolist() == [False, False, True, True, True]


def test_the_text_helpers_convert_blocks_and_name_the_bad_field(tmp_path):
    from facevis.io.markers import text

    table = text.NumericTable(2, tmp_path / "t.csv", first_col=2)
    for k in range(5000):                                       # more than one block
        table.add(k + 2, [str(k), ""])
    values = table.array()
    assert values.shape == (5000, 2) and np.isnan(values[:, 1]).all() and table.line_numbers[-1] == 5001
    bad = text.NumericTable(2, tmp_path / "t.csv", first_col=2)
    bad.add(7, ["1", "x"])
    with pytest.raises(FileFormatError, match="line 7, column 3: non-numeric value 'x'"):
        bad.array()
    with pytest.raises(FileFormatError, match="line 4, column 5: coordinate inf mm"):
        text.check_coordinates(tmp_path / "t.csv", np.array([[0.0, np.inf]]), 1.0, "mm", [4], first_col=4)
    with pytest.raises(FileFormatError, match="line 2, the last data line, has no line end"):
        text.check_last_line_end(tmp_path / "t.csv", "a\n1", 2, 2)
    assert text.format_rows(np.array([[1.0]]), np.array([[np.nan, 2.0]]), head="%d", decimals=1, sep="\t") \
        == "1\t\t2.0\n"
    (tmp_path / "empty.trc").write_bytes(b"  \n")
    with pytest.raises(FileFormatError, match="the file is empty"):
        text.read_text(tmp_path / "empty.trc")
    with pytest.raises(FileFormatError, match="is a directory, expected a marker file"):
        text.read_text(tmp_path)
