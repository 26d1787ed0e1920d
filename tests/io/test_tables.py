"""The CSV tables of a solve (facevis.io.tables): one writer and one reader under weights and head poses."""

from __future__ import annotations

import os

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from facevis.errors import FileFormatError, InputError
from facevis.io.tables import (
    HEAD_POSE_COLUMNS,
    read_head_poses,
    read_table,
    read_weights_csv,
    weights_to_csv,
    write_head_poses,
    write_table,
)


def test_a_table_round_trips_with_empty_fields_for_nan(tmp_path):
    path = write_table(tmp_path / "t.csv", ["time_s", "a", "b"], [[0.0, 1.5, np.nan], [1 / 3, -0.0, 2e-12]])
    assert path.read_bytes() == b"time_s,a,b\n0,1.5,\n0.333333333,-0,2e-12\n"
    header, values = read_table(path, "a table")
    assert header == ("time_s", "a", "b")
    np.testing.assert_allclose(values, [[0.0, 1.5, np.nan], [0.333333333, 0.0, 2e-12]], equal_nan=True)
    with pytest.raises(InputError, match="a table of 3 columns"):
        write_table(tmp_path / "u.csv", ["time_s", "a", "b"], [[0.0, 1.0]])


@pytest.mark.parametrize(("text", "message"), [
    ("", "the file is empty; expected a table"),
    ("time_s,a\n0,1,2\n", "line 2 has 3 fields, the header has 2"),
    ("time_s,a\n\n0,x\n", "line 3: a field is not a number"),
    ("time_s,a\n,1\n", "line 2: time_s is missing or not finite"),
    ("time_s,a\n0,inf\n", "line 2: an infinite value"),
    (b"time_s,a\n0,\xff\n", "not a text file; expected a table"),
])
def test_a_damaged_table_is_refused_naming_file_and_line(tmp_path, text, message):
    path = tmp_path / "t.csv"
    path.write_bytes(text if isinstance(text, bytes) else text.encode())
    with pytest.raises(FileFormatError, match=message) as err:
        read_table(path, "a table")
    assert str(err.value).startswith(str(path))


def test_what_is_not_a_regular_file_is_refused_without_blocking(tmp_path):
    with pytest.raises(FileFormatError, match="cannot read the file"):
        read_table(tmp_path / "missing.csv", "a table")
    with pytest.raises(FileFormatError, match="is a directory"):
        read_table(tmp_path, "a table")
    fifo = tmp_path / "fifo.csv"
    os.mkfifo(fifo)
    with pytest.raises(FileFormatError, match="named pipe"):
        read_table(fifo, "a table")


def test_a_required_header_is_checked(tmp_path):
    path = write_table(tmp_path / "t.csv", ["time_s", "x"], [[0.0, 1.0]])
    with pytest.raises(FileFormatError, match="not a head-pose CSV: header 'time_s,x', expected time_s,rx,"):
        read_table(path, "a head-pose CSV", columns=HEAD_POSE_COLUMNS)


def test_head_poses_round_trip_and_keep_frames_without_a_pose(tmp_path):
    n = 6
    R = Rotation.random(n, random_state=0).as_matrix()
    R[2] = np.nan
    t = np.random.default_rng(1).normal(size=(n, 3)) * 50
    times = np.arange(n) / 60.0
    path = write_head_poses(tmp_path / "head_pose.csv", times, R, t)
    lines = path.read_text().splitlines()
    assert lines[0] == "time_s,rx,ry,rz,tx_mm,ty_mm,tz_mm" and lines[3].startswith("0.0333333333,,,,")
    t2, R2, tt2 = read_head_poses(path)
    np.testing.assert_allclose(t2, times, rtol=5e-9)
    np.testing.assert_allclose(R2, R, atol=1e-8, equal_nan=True)
    assert np.isnan(tt2[2]).all()
    np.testing.assert_allclose(np.delete(tt2, 2, 0), np.delete(t, 2, 0), rtol=1e-8)


def test_weights_and_head_poses_share_the_table_layout(tmp_path):
    w = weights_to_csv(tmp_path / "w.csv", [0.0, 0.5], [[1.0, np.nan], [0.25, 0.75]], ["a", "b"])
    assert w.read_bytes() == b"time_s,a,b\n0,1,\n0.5,0.25,0.75\n"
    times, weights, names = read_weights_csv(w)
    assert names == ("a", "b") and times.tolist() == [0.0, 0.5]
    with pytest.raises(FileFormatError, match="not a head-pose CSV"):
        read_head_poses(w)
