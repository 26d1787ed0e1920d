"""Marker files: the MarkerData container, C3D / TRC / CSV round trips, units, gaps and bad input."""

from __future__ import annotations

import json

import ezc3d
import numpy as np
import pytest

from facevis import FacevisError, FileFormatError, InputError
from facevis import markers as fm
from facevis.markers import MarkerData, markers_info, read_markers, write_markers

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
    with pytest.raises(FileFormatError, match="declares 200 frames"):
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
    real = fm._read_c3d

    def corrupt(path):
        data = real(path)
        return MarkerData(data.positions + 1.0, data.names, data.rate_hz)

    monkeypatch.setattr(fm, "_read_c3d", corrupt)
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


def _patch_int_parameter(raw: bytearray, name: bytes, words: tuple[int, ...]) -> None:
    """Turn a float parameter written by ezc3d into the int16 parameter other software writes."""
    at = raw.index(name) + len(name) + 2          # after the name and the offset field: type, ndims, dims, data
    raw[at] = 2
    data = at + 2 + raw[at + 1]
    raw[data:data + 2 * len(words)] = np.array(words, dtype="<u2").tobytes()


def test_c3d_declaring_more_frames_in_trial_fields_than_it_holds_is_refused(tmp_path):
    """Counts above 65535 live in TRIAL:ACTUAL_START/END_FIELD; ezc3d ignores them, facevis does not."""
    c = ezc3d.c3d()
    c["parameters"]["POINT"]["RATE"]["value"] = [60.0]
    c["parameters"]["POINT"]["LABELS"]["value"] = ("a",)
    c["data"]["points"] = np.ones((4, 1, 10))
    c.add_parameter("TRIAL", "ACTUAL_START_FIELD", [1, 0])
    c.add_parameter("TRIAL", "ACTUAL_END_FIELD", [0, 0])
    c.write(str(tmp_path / "ok.c3d"))
    raw = bytearray((tmp_path / "ok.c3d").read_bytes())
    _patch_int_parameter(raw, b"ACTUAL_START_FIELD", (1, 0))
    _patch_int_parameter(raw, b"ACTUAL_END_FIELD", (70000 & 0xFFFF, 70000 >> 16))
    path = tmp_path / "long.c3d"
    path.write_bytes(bytes(raw))
    with pytest.raises(FileFormatError, match="declares 70000 frames, the data hold at most 32"):
        read_markers(path)


def test_c3d_writer_refuses_more_frames_than_ezc3d_can_store(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    data = MarkerData(np.zeros((fm.C3D_MAX_FRAMES + 1, 1, 3)), ("a",), 1000.0)
    with pytest.raises(InputError, match="at most 65535 frames"):
        write_markers(data, out / "long.c3d")
    _assert_empty(out)
