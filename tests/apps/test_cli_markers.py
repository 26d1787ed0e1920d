"""``facevis markers info``: the table, the JSON keys and bad input (exit 2, one line)."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest

from facevis.io.markers import MarkerData, write_markers
from facevis_apps.cli import main

VICON = Path(__file__).resolve().parents[2] / "sample_data" / "vicon" / "Vicon.c3d"
TRC_AT_1E300_HZ = ("PathFileType\t4\t(X/Y/Z)\tx.trc\nDataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\n"
                   "1e300\t1e300\t1\t1\tmm\nFrame#\tTime\tA\t\t\n\t\tX1\tY1\tZ1\n\n1\t0\t1\t2\t3\n")


@pytest.fixture()
def marker_file(tmp_path):
    pos = np.zeros((120, 3, 3))
    pos[10:15, 1] = np.nan
    pos[50, 1] = np.nan
    pos[100:, 2] = np.nan
    return write_markers(MarkerData(pos, ("ULIP", "LLIP", "JAW"), 60.0), tmp_path / "rec.c3d", units="m")


def test_info_prints_a_readable_table(marker_file, capsys):
    assert main(["markers", "info", str(marker_file)]) == 0
    out = capsys.readouterr().out
    assert "rate:      60 Hz" in out
    assert "frames:    120" in out
    assert "duration:  2.000 s" in out
    assert "units:     m in the file" in out
    lines = {line.split()[0]: line for line in out.splitlines() if line.split()}
    assert lines["ULIP"].split()[1:] == ["0", "0.0%", "-"]
    assert lines["LLIP"].split()[1:] == ["6", "5.0%", "10-14,", "50"]
    assert lines["JAW"].split()[1:] == ["20", "16.7%", "100-119"]


def test_info_json_has_the_documented_keys(marker_file, capsys):
    assert main(["markers", "info", str(marker_file), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert {"markers", "n_markers", "n_frames", "rate_hz", "duration_s", "units", "gaps"} <= set(info)
    assert info["markers"] == ["ULIP", "LLIP", "JAW"]
    assert (info["n_markers"], info["n_frames"], info["rate_hz"], info["units"]) == (3, 120, 60.0, "m")
    assert info["duration_s"] == pytest.approx(2.0)
    assert info["gaps"]["LLIP"] == {"n_missing": 6, "runs": [[10, 5], [50, 1]]}
    assert info["gaps"]["ULIP"]["runs"] == []


@pytest.mark.parametrize("name, content, says", [
    ("bad.trc", "not a trc\n", "not a TRC file"),
    ("bad.xyz", "x", "unknown marker file extension"),
    ("none.c3d", None, "no such file"),
    ("fast.trc", TRC_AT_1E300_HZ, "TRC header DataRate is 1e+300 Hz; expected a marker frame rate from 0.01 to "
                                  "100000 Hz"),
    ("cut.c3d", "vicon-cut", "truncated C3D file: ezc3d would read 580 frames"),
    ("params.c3d", "vicon-params-cut", "truncated C3D file"),
    ("pipe.c3d", "fifo", "is a named pipe (FIFO), not a regular file; expected a marker file"),
])
def test_bad_input_exits_2_with_one_line_naming_the_file(tmp_path, capsys, name, content, says):
    path = tmp_path / name
    if content == "fifo":
        if not hasattr(os, "mkfifo"):
            pytest.skip("no FIFOs on this system")
        os.mkfifo(path)
    elif content == "vicon-cut":
        path.write_bytes(VICON.read_bytes()[:1_000_000])
    elif content == "vicon-params-cut":
        path.write_bytes(VICON.read_bytes()[:904])          # ezc3d 1.7.2 alone loops forever on this one
    elif content is not None:
        path.write_text(content)
    assert main(["markers", "info", str(path)]) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    err = captured.err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"facevis markers: error: {path}: ") and says in err[0]


def test_info_of_the_real_vicon_file(capsys):
    assert main(["markers", "info", str(VICON), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert (info["n_markers"], info["n_frames"], info["rate_hz"], info["units"]) == (51, 580, 100.0, "mm")
    assert info["gaps"]["boite:droite_int"] == {"n_missing": 10, "runs": [[211, 2], [215, 3], [221, 1], [224, 4]]}


def test_markers_without_a_subverb_is_a_usage_error(capsys):
    with pytest.raises(SystemExit) as info:
        main(["markers"])
    assert info.value.code == 2
