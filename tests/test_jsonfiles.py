"""facevis.files.json_ready and write_json: the one strict-JSON writer of the stage reports and via points."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from facevis.errors import InputError
from facevis.files import json_ready, write_json


def test_json_ready_makes_plain_strict_json():
    value = {"p": Path("a/b"), "b": np.bool_(True), "a": np.arange(3), "s": np.float32(np.nan),
             "t": (np.int64(2), -np.inf, 0.5), 3: {"x": np.array(1.25)}}
    assert json_ready(value) == {"p": "a/b", "b": True, "a": [0, 1, 2], "s": None, "t": [2, None, 0.5],
                                 "3": {"x": 1.25}}
    with pytest.raises(InputError, match=r"report\.scans\.a: a object cannot go into a JSON report"):
        json_ready({"scans": {"a": object()}})


def test_write_json_keeps_the_layout_of_the_reports(tmp_path):
    report = {"session": "s", "rms": 0.25, "per": {"a": [1.0, float("nan")]}, "n": np.int64(3)}
    path = write_json(tmp_path / "report.json", report)
    plain = {"session": "s", "rms": 0.25, "per": {"a": [1.0, None]}, "n": 3}
    assert path.read_text() == json.dumps(plain, indent=1) + "\n"
    assert json.loads(path.read_text()) == plain
    assert [p.name for p in tmp_path.iterdir()] == ["report.json"]


def test_a_failed_write_leaves_the_old_file(tmp_path):
    path = write_json(tmp_path / "r.json", {"a": 1})
    with pytest.raises(InputError, match=r"r\.json\.b"):
        write_json(path, {"b": object()})
    assert json.loads(path.read_text()) == {"a": 1}
    assert [p.name for p in tmp_path.iterdir()] == ["r.json"]
