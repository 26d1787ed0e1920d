"""The error-contract campaign's own logic (tools/fuzz.py): classification, sandbox diffs, determinism, a real run."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

REPO = Path(__file__).resolve().parents[1]


def _load():
    spec = importlib.util.spec_from_file_location("facevis_fuzz_tool", REPO / "tools" / "fuzz.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


fz = _load()

CASE = {"bad": True, "expect": ["/tmp/x/data/digital_speaker/scans/a.echo"], "signal": None}
LINE = "facevis scan: error: /tmp/x/data/digital_speaker/scans/a.echo: truncated echo data"
NO_DIFF = {"created": [], "deleted": [], "modified": [], "inputs_changed": [], "old_out_changed": [], "out_new": [],
           "out_existed": False, "out_files_new": [], "escapes": [], "tmp_left": [], "temp_files": []}


def run(rc=2, stderr=LINE + "\n", timed_out=False):
    return {"returncode": rc, "stderr": stderr, "timed_out": timed_out, "timeout_s": 30}


def outcome(case=CASE, result=None, diff=NO_DIFF):
    return fz.classify(case, result if result is not None else run(), diff)[0]


# ---- classification of synthetic results ------------------------------------------------------

def test_clean():
    assert outcome() == "clean"


@pytest.mark.parametrize(("bad", "expected"), [(True, "accepted-bad"), (False, "accepted-ok")])
def test_accepted(bad, expected):
    assert outcome({**CASE, "bad": bad}, run(0, "")) == expected


def test_traceback():
    tb = "Traceback (most recent call last):\n  File \"x.py\", line 1\nValueError: boom\n"
    o, flags, reasons = fz.classify(CASE, run(1, tb), NO_DIFF)
    assert o == "traceback" and "ValueError: boom" in reasons[0]


def test_hang_and_crash():
    assert outcome(result=run(None, "", timed_out=True)) == "hang"
    assert outcome(result=run(-11, "")) == "crash"
    assert outcome(result=run(-9, "")) == "crash"


def test_signal_cases():
    case = {**CASE, "signal": ["SIGTERM", 3.0], "expect": []}
    assert outcome(case, run(-15, "")) == "clean"          # the default action of SIGTERM
    assert outcome(case, run(143, "terminated\n")) == "clean"
    assert outcome(case, run(-11, "")) == "crash"
    assert outcome(case, run(0, "")) == "accepted-ok"      # finished before the signal
    left = {**NO_DIFF, "temp_files": ["w/out/fit/.a.x1.part.vtp"], "created": ["w/out/fit/.a.x1.part.vtp"]}
    assert outcome(case, run(-15, ""), left) == "partial-output"
    done = {**NO_DIFF, "out_new": ["w/out.vtp"], "out_files_new": ["w/out.vtp"], "created": ["w/out.vtp"]}
    assert outcome(case, run(143, "terminated\n"), done) == "partial-output"   # the handler ran: nothing may stay
    assert outcome(case, run(-15, ""), done) == "clean"     # default action: at shut-down, the output was whole


def test_wrong_status_noisy_usage_wrong_file():
    assert outcome(result=run(1, LINE)) == "wrong-status"
    assert outcome(result=run(2, "Warning: something\n" + LINE)) == "noisy"
    assert outcome(result=run(2, "ERROR: vtkXMLReader: bad\n")) == "noisy"
    usage = "usage: facevis solve [-h] ...\nfacevis solve: error: argument --ridge: 'nan' is not finite\n"
    assert outcome({**CASE, "expect": ["--ridge"]}, run(2, usage)) == "usage"
    other = "facevis fit: error: /tmp/x/data/digital_speaker/marks/a.json: damaged\n"
    assert outcome({**CASE, "expect": ["/tmp/x/generic/contours.json"]}, run(2, other)) == "wrong-file"
    temp = "facevis fit: error: /tmp/x/w/out/fit/.a.3kx9.part.vtp: Read-only file system\n"
    assert outcome({**CASE, "expect": ["/tmp/x/w/out"]}, run(2, temp)) == "wrong-file"


def test_names_any():
    assert fz.names_any(LINE, ["scans/a.echo"]) == "scans/a.echo"
    assert fz.names_any("facevis x: error: /p/fa.echo: bad", ["a.echo"]) is None
    assert fz.names_any("facevis x: error: /p/a.echo.part: bad", ["a.echo"]) is None
    assert fz.names_any("facevis x: error: --ridge nan: not finite", ["--ridge"]) == "--ridge"
    assert fz.names_any("facevis x: error: --ridge-max 1: no", ["--ridge"]) is None
    assert fz.names_any("facevis x: error: times [9.0] s lie outside", ["--times", "times"]) == "times"
    assert fz.names_any("facevis fit: error: /c/w/out-x/fit: read-only", ["/c/w/out-x"]) == "/c/w/out-x"


def test_severity_picks_the_worst_flag():
    diff = {**NO_DIFF, "escapes": ["escape.vtp"], "created": ["escape.vtp"]}
    o, flags, _ = fz.classify(CASE, run(0, ""), diff)
    assert o == "escape" and flags == ["escape", "accepted-bad"]


@settings(max_examples=200, deadline=None)
@given(rc=st.one_of(st.none(), st.integers(-64, 255)), stderr=st.text(max_size=300), timed_out=st.booleans(),
       bad=st.booleans(), sig=st.sampled_from([None, ["SIGTERM", 1.0], ["SIGINT", 2.0]]))
def test_classify_is_total(rc, stderr, timed_out, bad, sig):
    o, flags, reasons = fz.classify({"bad": bad, "expect": ["a.echo"], "signal": sig},
                                    {"returncode": rc, "stderr": stderr, "timed_out": timed_out}, NO_DIFF)
    assert o in fz.OUTCOMES and all(f in fz.OUTCOMES for f in flags)
    assert o == (flags[0] if flags else "clean")


# ---- the sandbox diff --------------------------------------------------------------------------

def _sandbox(tmp_path):
    (tmp_path / "data" / "scans").mkdir(parents=True)
    (tmp_path / "data" / "scans" / "a.echo").write_bytes(b"scan")
    (tmp_path / "data" / "session.toml").write_text("[session]\n")
    (tmp_path / "w").mkdir()
    (tmp_path / "tmp").mkdir()
    return tmp_path


def test_diff_finds_an_escape_and_a_changed_input(tmp_path):
    root = _sandbox(tmp_path)
    before = fz.snapshot(root)
    (root / "w" / "out").mkdir()
    (root / "w" / "out" / "fit.vtp").write_text("ok")        # inside --out: fine
    (root / "w" / "escape.vtp").write_text("outside")          # ../escape
    (root / "data" / "scans" / "a.echo").write_bytes(b"SCAN")  # same size, other content
    (root / "tmp" / "leftover").write_text("x")
    d = fz.diff_snapshots(before, fz.snapshot(root), out="w/out")
    assert d["escapes"] == ["w/escape.vtp"]
    assert d["inputs_changed"] == ["data/scans/a.echo"]
    assert d["tmp_left"] == ["tmp/leftover"]
    assert d["out_files_new"] == ["w/out/fit.vtp"] and not d["out_existed"]
    o, flags, _ = fz.classify(CASE, run(0, ""), d)
    assert o == "escape" and "input-changed" in flags


def test_diff_of_a_failed_call(tmp_path):
    root = _sandbox(tmp_path)
    (root / "w" / "out").mkdir()
    (root / "w" / "out" / "notes.txt").write_text("earlier")
    before = fz.snapshot(root)
    (root / "w" / "out" / "notes.txt").write_text("changed")
    (root / "w" / "out" / ".stage.part").write_text("x")
    d = fz.diff_snapshots(before, fz.snapshot(root), out="w/out")
    assert d["out_existed"] and d["old_out_changed"] == ["w/out/notes.txt"] and d["temp_files"] == ["w/out/.stage.part"]
    assert d["inputs_changed"] == [] and d["escapes"] == []
    assert outcome(diff=d) == "partial-output"


def test_diff_of_an_empty_folder_left_behind(tmp_path):
    root = _sandbox(tmp_path)
    before = fz.snapshot(root)
    (root / "w" / "out" / "fit").mkdir(parents=True)
    d = fz.diff_snapshots(before, fz.snapshot(root), out="w/out")
    assert outcome(diff=d) == "empty-folder"


def test_diff_when_out_holds_the_inputs(tmp_path):
    root = _sandbox(tmp_path)
    before = fz.snapshot(root)
    (root / "data" / "session.toml").unlink()
    (root / "data" / "fit").mkdir()
    d = fz.diff_snapshots(before, fz.snapshot(root), out="data", holds_inputs=True)
    assert d["inputs_changed"] == ["data/session.toml"] and d["out_new"] == ["data/fit"]


def test_snapshot_does_not_open_a_fifo(tmp_path):
    import os

    os.mkfifo(tmp_path / "x.echo")
    assert fz.snapshot(tmp_path) == {"x.echo": ("fifo",)}


# ---- determinism, the catalogue, the damage ---------------------------------------------------

def test_cases_are_deterministic_for_a_seed():
    a = [json.dumps(c.to_json(), sort_keys=True) for c in fz.build_cases(7, n_cases=700)]
    b = [json.dumps(c.to_json(), sort_keys=True) for c in fz.build_cases(7, n_cases=700)]
    c = [json.dumps(c.to_json(), sort_keys=True) for c in fz.build_cases(8, n_cases=700)]
    assert a == b and a != c
    assert len({json.loads(x)["id"] for x in a}) == len(a)


def test_kind_filter_keeps_the_cases_of_that_kind():
    full = {c.id: c.to_json() for c in fz.build_cases(3, n_cases=800)}
    echo = fz.build_cases(3, ["echo"], n_cases=200)
    assert {c.kind for c in echo} == {"echo"}
    assert all(full[c.id] == c.to_json() for c in echo if c.id in full)


def test_catalogue_covers_every_kind_and_cheap_verbs_come_first():
    cases = fz.build_cases(1, n_cases=None, n_random=0)
    assert {c.kind for c in cases} == set(fz.KINDS)
    tiers = [c.tier for c in cases]
    assert tiers == sorted(tiers)
    assert cases[0].verb in ("session info", "scan info", "markers info", "video info")
    assert all(c.bad in (True, False) for c in cases)


def test_every_catalogue_damage_applies(tmp_path):
    """Every operation of the catalogue finds what it damages in a copy of the sample (no harness error)."""
    data = tmp_path / "data"
    for name in ("digital_speaker", "fran"):
        fz._copytree(fz.SAMPLE / name, data / name)
    (data / "extra").mkdir()
    fz.make_csv(data / fz.TRC, data / fz.CSV)
    fz.make_points2d(data / "digital_speaker", data / fz.P2D)
    pristine = {rel: (data / rel).read_bytes() for rel in (fz.M, fz.ECHO, fz.C3D, fz.TRC, fz.CAM, fz.CSV, fz.P2D)}
    paths = {"CASE": str(tmp_path), "S": str(data / "digital_speaker")}
    for case in fz.build_cases(1, n_cases=None, n_random=0):
        ops = [op for op in case.ops if op[1] in pristine
               and op[0] not in ("fifo", "rm", "mkdir", "copy", "symlink", "grow")]
        for op in ops:
            fz.apply_op(op, data, paths)
            assert (data / op[1]).read_bytes() != pristine[op[1]], (case.id, op)
        for rel in {op[1] for op in ops}:
            (data / rel).write_bytes(pristine[rel])


def test_points2d_projects_the_markers(tmp_path):
    fz.make_points2d(fz.SAMPLE / "digital_speaker", tmp_path / "p.csv")
    rows = [ln.split(",") for ln in (tmp_path / "p.csv").read_text().splitlines()[1:]]
    assert len(rows) > 50 and all(0 < float(u) < 640 and 0 < float(v) < 480 for _, _, u, v in rows)


def test_table_and_defect_list():
    records = [{"id": "echo-001", "kind": "echo", "outcome": "clean", "mutation": "m", "command": "facevis x",
                "returncode": 2, "reasons": [], "stderr": LINE},
               {"id": "echo-002", "kind": "echo", "outcome": "traceback", "mutation": "m2", "command": "facevis y",
                "returncode": 1, "reasons": ["traceback: ValueError"], "stderr": "ValueError"},
               {"id": "trc-001", "kind": "trc", "outcome": "accepted-ok", "mutation": "m3", "command": "facevis z",
                "returncode": 0, "reasons": [], "stderr": ""}]
    table = fz.tally(records)
    assert table == {"echo": {"clean": 1, "traceback": 1}, "trc": {"accepted-ok": 1}}
    text = fz.format_table(table)
    assert text.splitlines()[0].split() == ["kind", "cases", "clean", "accepted-ok", "traceback", "defects"]
    assert text.splitlines()[-1].split() == ["total", "3", "1", "1", "1", "1"]
    rst = fz.format_table(table, rst=True)
    assert rst.startswith("====") and rst.splitlines()[-1].startswith("====") and rst.count("\n=") == 2
    assert rst.splitlines()[-2].split() == ["total", "3", "1", "1", "1", "1"]
    assert "echo-002" in fz.format_defects(records) and "echo-001" not in fz.format_defects(records)


# ---- one small real run through the CLI --------------------------------------------------------

def test_a_small_real_campaign(tmp_path):
    """A handful of cheap cases through the real CLI: the control is accepted, the damage caught cleanly."""
    report = tmp_path / "report.json"
    args = ["--match", r"^(echo-00[12]|trc-00[12]|manifest-00[12])$", "--work", str(tmp_path / "work"),
            "--report", str(report), "--jobs", "2", "--timeout", "60"]
    assert fz.main(args) == 0
    doc = json.loads(report.read_text())
    got = {r["id"]: r for r in doc["cases"]}
    assert set(got) == {"echo-001", "echo-002", "trc-001", "trc-002", "manifest-001", "manifest-002"}
    for cid in ("echo-001", "trc-001", "manifest-001"):        # the controls: pristine inputs
        assert got[cid]["outcome"] == "accepted-ok", got[cid]
    for r in got.values():
        assert r["outcome"] != "harness-error", r
        assert r["command"].startswith("facevis ") and "$CASE" in r["command"]
    # echo-002, an empty echo file, is refused; the record says how (whatever the state of the readers)
    assert got["echo-002"]["returncode"] != 0 and got["echo-002"]["outcome"] not in ("accepted-ok", "accepted-bad")
    assert all(r["outcome"] in fz.OUTCOMES and r["duration_s"] > 0 for r in got.values())
    assert isinstance(doc["meta"]["sample_data_changed"], list)
    assert sum(sum(v.values()) for v in doc["table"].values()) == 6
    assert not (tmp_path / "work" / "cases").exists() or not any((tmp_path / "work" / "cases").iterdir())
