#!/usr/bin/env python3
"""The error-contract campaign of facevis (``make fuzz``; docs/errors.rst, project issue 11).

Damaged inputs of every kind (the session manifest, echo scans, textures,
marker files, audio, video, camera, feature marks, generic contours, via
points, 2-D points, absurd options, awkward output folders, signals) are
made in a private sandbox per case, from copies of ``sample_data``; the
verb that reads them runs in a subprocess with a timeout, and the outcome is
classified against the contract: exit status 2 and one line on standard
error, ``facevis VERB: error: <file>: <problem>``, naming the damaged file or
option; no traceback, hang or crash; nothing written outside ``--out``; no
input changed; nothing left in ``--out`` after a failure.

Usage::

    .venv/bin/python tools/fuzz.py                      # the whole campaign, about 25 minutes on 2 cores
    .venv/bin/python tools/fuzz.py --budget 600 --report out/fuzz.json --keep out/fuzz-cases
    .venv/bin/python tools/fuzz.py --kinds echo,trc --cases 40 --seed 7
    .venv/bin/python tools/fuzz.py --list               # print the cases, run nothing

The case list is a function of ``--seed`` and ``--kinds`` alone: a fixed
catalogue (cheap verbs first), then seeded random byte-level damage. The
time budget only decides how far down the list the campaign gets.
"""

from __future__ import annotations

import argparse
import concurrent.futures
import contextlib
import dataclasses
import datetime
import hashlib
import json
import os
import random
import re
import shlex
import shutil
import signal
import stat
import struct
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SAMPLE = ROOT / "sample_data"

#: Outcomes, most severe first: the primary outcome of a case is the first of its flags in this order.
OUTCOMES = ("crash", "hang", "escape", "input-changed", "traceback", "partial-output", "empty-folder",
            "wrong-status", "usage", "noisy", "wrong-file", "accepted-bad", "harness-error", "accepted-ok", "clean")
#: The columns of the table: the fine outcomes, then the defects by severity.
TABLE_ORDER = ("clean", "accepted-ok", *(o for o in OUTCOMES if o not in ("clean", "accepted-ok")))
#: Outcomes that are not defects of facevis.
FINE = frozenset({"clean", "accepted-ok"})
#: What each outcome means (printed under the table and in the docs).
OUTCOME_HELP = {
    "clean": "exit 2, one line 'facevis VERB: error: ...' naming the damaged file or option",
    "accepted-ok": "exit 0 on a mutation that may be harmless",
    "accepted-bad": "exit 0 on a plainly bad input",
    "traceback": "a Python traceback on stderr",
    "hang": "still running at the timeout (killed)",
    "crash": "killed by a signal (segfault, abort, out of memory)",
    "wrong-status": "failed with an exit status other than 2",
    "usage": "exit 2 with argparse's usage text before the error line (more than one line)",
    "noisy": "more than one line on stderr, or a line not in the facevis error format",
    "wrong-file": "the error line names another file, a temporary file, or none",
    "escape": "a file written outside --out (or left in TMPDIR)",
    "input-changed": "an input file changed, vanished or was replaced",
    "partial-output": "a failed call left files in --out, changed an existing --out, or left temporary files",
    "empty-folder": "a failed call left an empty --out folder that did not exist before",
    "harness-error": "the campaign could not prepare or run the case (not a facevis defect)",
}

#: The order in which verbs run (cheap ones first) and the multiple of --timeout each gets.
TIERS = {"session info": 0, "scan info": 0, "markers info": 0, "video info": 0, "decompress": 0,
         "camera calibrate": 0, "compress": 0, "scan convert": 0, "fit": 1, "solve": 2, "figures": 2,
         "sample build": 3, "view": 3, "run": 3}
TIMEOUT_FACTOR = {"fit": 3.0, "solve": 4.0, "figures": 2.0, "run": 0.7, "view": 0.5, "sample build": 1.0}
#: Kinds of input, in the order of the table.
KINDS = ("manifest", "echo", "texture", "c3d", "trc", "csv", "wav", "mp4", "camera", "marks", "contours", "mesh",
         "via", "points2d", "options", "out", "signal")

ERROR_LINE = re.compile(r"^facevis [a-z][a-z0-9 -]*: error: (?P<msg>.+)$")
TRACEBACK = "Traceback (most recent call last)"
#: Address space and file size limits of every call (prlimit): a reader that slurps /dev/zero fails, not the machine.
MEMORY_LIMIT = 4 << 30
FILE_LIMIT = 4 << 30
#: Files larger than this are compared by size and time, not hashed (the campaign's sparse giants).
HASH_LIMIT = 256 << 20
#: A temporary file's name: hidden, or with a .part / .tmp / tmp prefix.
TEMP_NAME = re.compile(r"^\.|\.part\b|\.tmp$|^tmp")
#: A hidden path component (not . or ..) or a .part file in an error message.
TEMP_IN_MESSAGE = re.compile(r"/\.(?!\.?(?:/|$))[^/\s:'\"]+|\.part\b")


# --------------------------------------------------------------------------------------------
# Cases
# --------------------------------------------------------------------------------------------

@dataclasses.dataclass
class Case:
    """One damaged input and the call that reads it.

    Paths in ``argv``, ``ops``, ``out`` and ``expect`` may hold placeholders,
    filled per case: ``{CASE}`` the sandbox, ``{D}`` its data folder, ``{S}``
    the digital speaker's session, ``{F}`` Fran's, ``{X}`` the extra inputs,
    ``{W}`` the folder of the outputs, ``{OUT}`` the case's output folder
    (``{W}/out-<id>``), ``{RO}`` a read-only folder, ``{FILE}`` a plain file,
    ``{CWD}`` the working directory of the call.
    """

    id: str
    kind: str
    mutation: str
    argv: list[str]
    bad: bool = True
    expect: list[str] = dataclasses.field(default_factory=list)
    ops: list[list] = dataclasses.field(default_factory=list)
    pre: str | None = None
    out: str | None = None
    holds_inputs: bool = False
    signal: list | None = None
    needs: list[str] = dataclasses.field(default_factory=list)

    @property
    def verb(self) -> str:
        """The verb, with its sub-verb (``scan info``)."""
        if self.argv and self.argv[0] in ("session", "scan", "markers", "video", "camera", "sample"):
            return " ".join(self.argv[:2])
        return self.argv[0] if self.argv else ""

    @property
    def tier(self) -> int:
        """Cheap verbs run first."""
        return 4 if self.signal else TIERS.get(self.verb, 1)

    def to_json(self) -> dict:
        """The case as plain data (the report, --list)."""
        d = dataclasses.asdict(self)
        d["verb"] = self.verb
        return d


class _Builder:
    """Collects the cases of one kind, numbering them."""

    def __init__(self, kind: str, cases: list[Case]):
        self.kind, self.cases, self.n = kind, cases, 0

    def add(self, mutation: str, argv: list[str], **kw) -> Case:
        self.n += 1
        case = Case(id=f"{self.kind}-{self.n:03d}", kind=self.kind, mutation=mutation, argv=list(argv), **kw)
        if case.pre in ("fit", "solved", "ro-fit") and "solved" not in case.needs:
            case.needs.append("solved")
        self.cases.append(case)
        return case


# paths of the pristine inputs, relative to the case's data folder
M = "digital_speaker/session.toml"
ECHO = "digital_speaker/scans/a.echo"
PNG = "digital_speaker/scans/a.png"
PPM = "fran/fran_cut.ppm"
C3D = "digital_speaker/recording/markers.c3d"
TRC = "digital_speaker/recording/markers.trc"
CSV = "extra/markers.csv"
WAV = "digital_speaker/recording/audio.wav"
MP4 = "digital_speaker/recording/video.mp4"
CAM = "digital_speaker/recording/camera.json"
MARKS = "digital_speaker/marks/a.json"
CONTOURS = "digital_speaker/generic/contours.json"
MESH = "digital_speaker/generic/generic_mesh.vtp"
VIA = "extra/via_points.json"
P2D = "extra/points2d.csv"

SESSION_INFO = ["session", "info", "{S}"]
FIT = ["fit", "{S}", "--out", "{OUT}", "--no-crosscheck"]
SOLVE = ["solve", "{S}", "--out", "{OUT}"]
FIGURES = ["figures", "{S}", "--out", "{OUT}"]
RUN = ["run", "{S}", "--out", "{OUT}", "--no-crosscheck"]
CALIBRATE = ["camera", "calibrate", "{S}", "--points2d", "{D}/" + P2D, "--out", "{OUT}.json"]
DECOMPRESS = ["decompress", "{D}/" + VIA, "--rate", "60", "--out", "{OUT}.trc"]


def _d(rel: str) -> str:
    return "{D}/" + rel


def _hex(text: str) -> str:
    """Bytes (Latin-1 text) as hex, for the byte-level operations."""
    return text.encode("latin-1").hex()


def _nan(x: str = "nan") -> dict:
    """A non-finite float in a JSON edit (written as NaN / Infinity)."""
    return {"$float": x}


def _pristine_facts() -> dict:
    """Facts about the pristine sample files that the catalogue needs (offsets, sizes, a row to cut)."""
    facts = {}
    echo = (SAMPLE / "digital_speaker/scans/a.echo").read_bytes()
    facts["echo_header"] = echo.index(b"DATA=\n") + len(b"DATA=\n")
    facts["echo_size"] = len(echo)
    for key, rel in (("c3d", C3D), ("trc", TRC), ("wav", WAV), ("mp4", MP4), ("png", PNG), ("ppm", "fran/fran_cut.ppm"),
                     ("marks", MARKS), ("contours", CONTOURS), ("camera", CAM), ("manifest", M), ("mesh", MESH)):
        facts[key + "_size"] = (SAMPLE / rel).stat().st_size
    c3d = (SAMPLE / C3D).read_bytes()
    points, first, last = (struct.unpack("<H", c3d[o:o + 2])[0] for o in (2, 6, 8))
    scale, start = struct.unpack("<f", c3d[12:16])[0], struct.unpack("<H", c3d[16:18])[0]
    # where the last frame ends (4 bytes per coordinate and residual for float data, 2 for integers)
    facts["c3d_data_end"] = (start - 1) * 512 + (last - first + 1) * points * 4 * (4 if scale < 0 else 2)
    trc = (SAMPLE / TRC).read_bytes()
    body = trc.rstrip(b"\n")
    last = body.rindex(b"\n") + 1
    # the end of the file cut in the middle of the 3rd number of the last row
    fields = body[last:].split(b"\t")
    cut = last + len(b"\t".join(fields[:4])) + 1 + max(1, len(fields[4]) // 2)
    facts["trc_cut_last"] = cut
    facts["trc_last_row"] = body[last:last + 40].decode()
    return facts


def build_catalogue(facts: dict) -> list[Case]:
    """The fixed cases, every kind (deterministic; no randomness)."""
    cases: list[Case] = []
    _manifest_cases(_Builder("manifest", cases))
    _echo_cases(_Builder("echo", cases), facts)
    _texture_cases(_Builder("texture", cases), facts)
    _c3d_cases(_Builder("c3d", cases), facts)
    _trc_cases(_Builder("trc", cases), facts)
    _csv_cases(_Builder("csv", cases))
    _wav_cases(_Builder("wav", cases))
    _mp4_cases(_Builder("mp4", cases), facts)
    _camera_cases(_Builder("camera", cases))
    _marks_cases(_Builder("marks", cases), facts)
    _contours_cases(_Builder("contours", cases), facts)
    _mesh_cases(_Builder("mesh", cases), facts)
    _via_cases(_Builder("via", cases))
    _points2d_cases(_Builder("points2d", cases))
    _option_cases(_Builder("options", cases))
    _out_cases(_Builder("out", cases))
    _signal_cases(_Builder("signal", cases))
    return cases


def _sub(rel, pattern, repl, count=1):
    return ["sub", rel, pattern, repl, count]


def _manifest_cases(b: _Builder) -> None:
    exp = ["session.toml"]

    def info(mutation, ops, *, bad=True, expect=exp, also=()):
        b.add(mutation, SESSION_INFO, bad=bad, expect=list(expect), ops=ops)
        for verb in also:
            argv = {"fit": FIT, "run": RUN, "solve": SOLVE}[verb]
            b.add(mutation, argv, bad=bad, expect=list(expect), ops=ops, out="{OUT}")

    b.add("none (control)", SESSION_INFO, bad=False)
    info("missing [session] table", [_sub(M, r"\[session\]\n(?:(?!\[).*\n)*", "")])
    info("missing [scans.*] tables", [_sub(M, r"\[scans\.[^\]]+\]\n(?:(?!\[).*\n)*", "", 0)])
    info("[scans] an empty table", [_sub(M, r"\[scans\.[^\]]+\]\n(?:(?!\[).*\n)*", "", 0),
                                    _sub(M, r"shapes = .*\n", ""), ["append", M, "\n[scans]\n"]])
    info("[scans.a] without file", [_sub(M, r'file = "scans/a\.echo"\n', "")], also=("run",))
    info("[scans.a] file = 3 (not a string)", [_sub(M, r'"scans/a\.echo"', "3")])
    info("[scans.a] file = '' (empty)", [_sub(M, r'"scans/a\.echo"', '""')])
    info("[scans.a] file is a folder", [_sub(M, r'"scans/a\.echo"', '"scans"')])
    info("[scans.a] file with a NUL", [_sub(M, r'"scans/a\.echo"', r'"scans/a\u0000.echo"')], also=("fit",))
    info("[scans.a] file outside the session (../../../../etc/passwd)",
         [_sub(M, r'"scans/a\.echo"', '"' + "../" * 16 + 'etc/passwd"')], expect=["passwd", "session.toml"])
    info("[scans.a] file an absolute path (to the same scan)", [_sub(M, r'"scans/a\.echo"', '"{S}/scans/a.echo"')],
         bad=False)
    for label, name in (("../../escape", "../../escape"), ("an absolute path", "{CASE}/abs-escape"),
                        ("with a NUL", "a\\u0000b"), ("empty", ""), ("with a slash (sub/a)", "sub/a"),
                        ("'..'", "..")):
        ops = [_sub(M, r"\[scans\.a\]", f'[scans."{name}"]'), _sub(M, r'"a", "i"', f'"{name}", "i"')]
        info(f"scan name {label}", ops, also=("fit",) if label in ("../../escape", "an absolute path", "'..'")
             else ())
    b.add("scan name ../../escape", RUN, ops=[_sub(M, r"\[scans\.a\]", '[scans."../../escape"]'),
                                              _sub(M, r'"a", "i"', '"../../escape", "i"')],
          expect=exp, out="{OUT}")
    for label, name in (("../../X", "../../X"), ("an absolute path", "{CASE}/abs-name"), ("with a NUL", "X\\u0000Y"),
                        ("'..'", ".."), ("5000 characters", "n" * 5000)):
        ops = [_sub(M, r'name = "digital_speaker"', f'name = "{name}"')]
        b.add(f"session name {label} (default --out)", ["fit", "{S}", "--no-crosscheck"], expect=exp, ops=ops,
              out="{CWD}/out")
    b.add("session name ../../X (default --out)", ["solve", "{S}"], expect=exp, out="{CWD}/out",
          ops=[_sub(M, r'name = "digital_speaker"', 'name = "../../X"')])
    b.add("session name = 3 (a number)", SESSION_INFO, bad=False,
          ops=[_sub(M, r'name = "digital_speaker"', "name = 3")])
    for table, value, bad in (("audio", "nan", True), ("audio", "inf", True), ("video", "-inf", True),
                              ("video", "1e300", True), ("audio", "-1e300", True), ("audio", "1e-300", False),
                              ("audio", '"0.1"', True), ("video", "true", True), ("video", "1" + "0" * 30, True),
                              ("audio", "1e400", True), ("video", "3600.0", True)):
        pattern = r"start_time_s = 0\.0" if table == "audio" else r"start_time_s = -0\.1"
        info(f"[{table}] start_time_s = {value if len(value) < 12 else value[:6] + '...'}",
             [_sub(M, pattern, f"start_time_s = {value}")], bad=bad,
             also=("run",) if value in ("nan", "1e300") else ())
    info("deeply nested array (100000 levels)", [["deep_toml", M, "array", 100000]], bad=False)
    info("deeply nested inline tables (20000 levels)", [["deep_toml", M, "table", 20000]], bad=False)
    info("deeply nested table headers (5000 dotted keys)", [["deep_toml", M, "dotted", 5000]], bad=False)
    info("truncated to half", [["truncate", M, 0.5]])
    info("not UTF-8 (a 0xff byte)", [["sub_bytes", M, _hex("# facevis"), "ff"]])
    info("empty file", [["write", M, ""]])
    info("binary garbage", [["random_bytes", M, 2048, 1]])
    info("UTF-8 byte-order mark", [["prepend_bytes", M, "efbbbf"]], bad=False)
    info("CRLF line ends", [["crlf", M]], bad=False)
    info("shapes do not match the scans", [_sub(M, r'"a", "i"', '"x", "i"')])
    info("shapes holds a number", [_sub(M, r'"a", "i"', '1, "i"')])
    info("[markers] face is a string", [_sub(M, r"face = \[[^\]]*\]", 'face = "ULC"')])
    info("[markers] face repeats a name", [_sub(M, r'face = \["ULC"', 'face = ["ULC", "ULC"')])
    info("[markers] a marker both face and head", [_sub(M, r'head = \["HFC"', 'head = ["ULC", "HFC"')])
    info("[markers] registration_exclude names no face marker",
         [_sub(M, r'registration_exclude = \["ULC"', 'registration_exclude = ["XYZ", "ULC"')])
    info("[markers] file is a folder", [_sub(M, r'"recording/markers\.c3d"', '"recording"')])
    info("[markers] file is the audio", [_sub(M, r'"recording/markers\.c3d"', '"recording/audio.wav"')],
         expect=["audio.wav", "session.toml"])
    info("[audio] file is the video", [_sub(M, r'"recording/audio\.wav"', '"recording/video.mp4"')],
         expect=["video.mp4", "session.toml"])
    info("[video] file is the audio", [_sub(M, r'"recording/video\.mp4"', '"recording/audio.wav"')],
         expect=["audio.wav", "session.toml"])
    b.add("[video] camera is the video", FIGURES, pre="solved", out="{OUT}", expect=["video.mp4", "session.toml"],
          ops=[_sub(M, r'"recording/camera\.json"', '"recording/video.mp4"')])
    info("[audio] is a string, not a table", [_sub(M, r"\[audio\]\n(?:(?!\[).*\n)*", ""),
                                               ["prepend_bytes", M, _hex('audio = "recording/audio.wav"\n')]])
    info("unknown table [extra]", [["append", M, '\n[extra]\nkey = "value"\n']], bad=False)
    info("unknown key in [session]", [_sub(M, r"\[session\]\n", "[session]\ncolour = 'blue'\n")], bad=False)
    info("[markers] face names a marker the file lacks", [_sub(M, r'face = \["ULC"', 'face = ["NOPE", "ULC"')],
         expect=["markers.c3d", "session.toml"], also=("solve",))
    info("manifest is a FIFO", [["fifo", M]])
    info("manifest is a link to /dev/zero", [["symlink", M, "/dev/zero"]])
    info("manifest grown to 1 GB (sparse NUL bytes)", [["grow", M, 1 << 30]])
    info("manifest is a folder", [["rm", M], ["mkdir", M]])
    b.add("[scans.a] marks is the texture", FIT, out="{OUT}", expect=["a.png", "session.toml"],
          ops=[_sub(M, r'"marks/a\.json"', '"scans/a.png"')])
    b.add("[generic] contours is a marks file", FIT, out="{OUT}", expect=["a.json", "session.toml"],
          ops=[_sub(M, r'"generic/contours\.json"', '"marks/a.json"')])
    b.add("[generic] mesh is an echo scan", FIT, out="{OUT}", expect=["a.echo", "session.toml"],
          ops=[_sub(M, r'"generic/generic_mesh\.vtp"', '"scans/a.echo"')])
    b.add("[truth] dir is a file", FIT, out="{OUT}", expect=["README.md", "session.toml"],
          ops=[_sub(M, r'dir = "truth"', 'dir = "README.md"')])


def _echo_cases(b: _Builder, facts: dict) -> None:
    head, size = facts["echo_header"], facts["echo_size"]
    exp = ["a.echo"]
    info = ["scan", "info", _d(ECHO)]

    def both(mutation, ops, *, bad=True, fit=False, scan_bad=None, session=False):
        b.add(mutation, info, bad=bad if scan_bad is None else scan_bad, expect=exp, ops=ops)
        if session:     # the same reader through the manifest: the line must still name the scan
            b.add(mutation, SESSION_INFO, bad=bad if scan_bad is None else scan_bad, expect=exp, ops=ops)
        if fit:
            b.add(mutation, FIT, bad=bad, expect=exp, ops=ops, out="{OUT}")

    b.add("none (control)", info, bad=False)
    both("empty file", [["truncate", ECHO, 0]], session=True)
    both("truncated in the header (100 bytes)", [["truncate", ECHO, 100]])
    both("truncated right after DATA=", [["truncate", ECHO, head]])
    both("truncated in the data (half)", [["truncate", ECHO, head + (size - head) // 2]], fit=True, session=True)
    both("one byte short", [["truncate", ECHO, size - 1]])
    both("one trailing byte", [["append_bytes", ECHO, "00"]])
    for key, value, fit in (("LGINCR", "1e21", False), ("LGINCR", "1" + "0" * 21, True), ("LGINCR", "0", False),
                            ("LGINCR", "-12272", False), ("LTINCR", "1" + "0" * 21, True), ("LTINCR", "0", False),
                            ("NLG", "99999999999", False), ("NLG", "1" + "0" * 30, False), ("NLG", "0", False),
                            ("NLT", "-512", False), ("RSHIFT", "16", False), ("RSHIFT", "-1", False),
                            ("RSHIFT", "9" * 20, False), ("SPACE", "CARTESIAN", False), ("LGMIN", "400", False),
                            ("LTMAX", "9999", False), ("NLG", "512.0", False), ("LTINCR", "nan", False)):
        both(f"{key}={value if len(value) < 12 else value[:4] + '...' + f' ({len(value)} digits)'}",
             [["echo_field", ECHO, key, value]], fit=fit, session=fit)
    sliver = [["echo_field", ECHO, "NLG", "1"], ["echo_field", ECHO, "NLT", "262144"]]
    sliver += [["echo_field", ECHO, key, None] for key in ("LGMIN", "LGMAX", "LTMIN", "LTMAX")]
    both("NLG=1, NLT=262144 (same byte count)", sliver,
         bad=True, scan_bad=False, fit=True)
    both("LGINCR=1 (a 0.03 degree sliver)", [["echo_field", ECHO, "LGINCR", "1"]], bad=True, scan_bad=False, fit=True)
    both("all radii 0", [["echo_fill", ECHO, 0]], bad=True, fit=True, session=True)
    both("all radii negative", [["echo_fill", ECHO, -100]], bad=True, fit=True)
    both("all samples void", [["echo_fill", ECHO, -32768]], bad=True, scan_bad=False, fit=True)
    both("binary header (data offset 122)", [["write_bytes", ECHO, "00000000" + "0000007a" + "00" * 1024]],
         session=True)
    both("no DATA= within 4096 bytes",
         [["sub_bytes", ECHO, _hex("\nDATA=\n"), _hex("\nPAD=" + "x" * 5000 + "\nDATA=\n")]])
    both("a header line that is not KEY=VALUE", [["echo_insert", ECHO, "this is not a field"]])
    both("a field given twice", [["echo_insert", ECHO, "NLG=512"]])
    both("NUL byte in NAME", [["echo_field", ECHO, "NAME", "digital\x00speaker"]], bad=False)
    both("0xff byte in NAME", [["echo_field", ECHO, "NAME", "digital\xffspeaker"]], bad=False)
    both("RMIN above RMAX", [["echo_field", ECHO, "RMIN", "999999"]], bad=False)
    both("signature line damaged", [["flip", ECHO, [0], [0x20]]])
    both("a PNG renamed .echo", [["copy", PNG, ECHO]])
    b.add("a FIFO named x.echo", ["scan", "info", _d("digital_speaker/scans/x.echo")], expect=["x.echo"],
          ops=[["fifo", "digital_speaker/scans/x.echo"]])
    b.add("a FIFO named x.echo", SESSION_INFO, expect=["x.echo"],
          ops=[["fifo", "digital_speaker/scans/x.echo"], _sub(M, r'"scans/a\.echo"', '"scans/x.echo"')])
    both("a link to /dev/zero", [["symlink", ECHO, "/dev/zero"]], session=True)
    both("a link to /dev/urandom", [["symlink", ECHO, "/dev/urandom"]])
    both("grown to 3 GB (sparse zeros after the data)", [["grow", ECHO, 3 << 30]])
    b.add("a folder named x.echo", ["scan", "info", _d("digital_speaker/scans/x.echo")], expect=["x.echo"],
          ops=[["mkdir", "digital_speaker/scans/x.echo"]])
    b.add("fran: truncated in the data", ["session", "info", "{F}"], expect=["fran_cut.echo"],
          ops=[["truncate", "fran/fran_cut.echo", 300000]])
    b.add("truncated in the data, scan convert to .vtp", ["scan", "convert", _d(ECHO), "{OUT}.vtp"], expect=exp,
          ops=[["truncate", ECHO, head + 1000]], out="{OUT}.vtp")
    b.add("LGINCR=10**21, scan convert to .vtp", ["scan", "convert", _d(ECHO), "{OUT}.vtp"], expect=exp,
          ops=[["echo_field", ECHO, "LGINCR", "1" + "0" * 21]], out="{OUT}.vtp")


def _texture_cases(b: _Builder, facts: dict) -> None:
    fran = ["scan", "info", "{F}/fran_cut.echo", "--texture", _d(PPM)]
    speaker = ["scan", "info", _d(ECHO), "--texture", _d(PNG)]

    def ppm(mutation, ops, bad=True, session=False):
        b.add(mutation, fran, bad=bad, expect=["fran_cut.ppm"], ops=ops)
        if session:
            b.add(mutation, ["session", "info", "{F}"], bad=bad, expect=["fran_cut.ppm"], ops=ops)

    def png(mutation, ops, bad=True, fit=False, session=False):
        b.add(mutation, speaker, bad=bad, expect=["a.png"], ops=ops)
        if session or fit:
            b.add(mutation, SESSION_INFO, bad=bad, expect=["a.png"], ops=ops)
        if fit:
            b.add(mutation, FIT, bad=bad, expect=["a.png"], ops=ops, out="{OUT}")

    b.add("none (control)", fran, bad=False)
    ppm("PPM maxval 0", [["sub_bytes", PPM, _hex("\n255\n"), _hex("\n0\n")]], session=True)
    ppm("PPM maxval 65536", [["sub_bytes", PPM, _hex("\n255\n"), _hex("\n65536\n")]])
    ppm("PPM maxval 65535 (16-bit data too short)", [["sub_bytes", PPM, _hex("\n255\n"), _hex("\n65535\n")]])
    ppm("PPM 511 x 512 (not the scan's grid)", [["sub_bytes", PPM, _hex("512 512\n"), _hex("511 512\n")]])
    ppm("PPM 99999 x 99999", [["sub_bytes", PPM, _hex("512 512\n"), _hex("99999 99999\n")]])
    ppm("PPM truncated to half", [["truncate", PPM, facts["ppm_size"] // 2]])
    ppm("PPM magic P9", [["sub_bytes", PPM, _hex("P6\n"), _hex("P9\n")]])
    ppm("PPM empty", [["truncate", PPM, 0]])
    png("PNG truncated to half", [["truncate", PNG, facts["png_size"] // 2]], fit=True)
    png("PNG only the signature", [["truncate", PNG, 8]])
    png("PNG IHDR width 0", [["patch", PNG, 16, "00000000"]])
    png("PNG IHDR 100000 x 100000", [["patch", PNG, 16, "000186a0000186a0"]], session=True)
    png("PNG flipped bytes in the image data", [["flip", PNG, [200, 1000, 5000, 9000], [0xff, 0x55, 0xaa, 0x0f]]],
        fit=True)
    png("PNG signature damaged", [["flip", PNG, [1], [0x01]]])
    png("texture is a folder", [["rm", PNG], ["mkdir", PNG]])
    png("texture is garbage", [["random_bytes", PNG, 4096, 2]])
    png("Fran's PPM renamed a.png (same grid)", [["copy", PPM, PNG]], bad=False)
    png("texture is an echo scan", [["copy", ECHO, PNG]])
    png("texture is a link to /dev/urandom", [["symlink", PNG, "/dev/urandom"]])
    ppm("PPM grown to 2 GB (sparse; PNM allows more images after the first)", [["grow", PPM, 2 << 30]], bad=False)


def _c3d_cases(b: _Builder, facts: dict) -> None:
    size = facts["c3d_size"]
    info = ["markers", "info", _d(C3D)]

    def c3d(mutation, ops, bad=True, solve=False, session=False):
        b.add(mutation, info, bad=bad, expect=["markers.c3d"], ops=ops)
        if session:
            b.add(mutation, SESSION_INFO, bad=bad, expect=["markers.c3d"], ops=ops)
        if solve:
            b.add(mutation, SOLVE, bad=bad, expect=["markers.c3d"], ops=ops, pre="fit", out="{OUT}")

    b.add("none (control)", info, bad=False)
    c3d("empty file", [["truncate", C3D, 0]], session=True)
    c3d("truncated to 256 bytes (in the header)", [["truncate", C3D, 256]])
    c3d("truncated to 1 KB (in the parameters)", [["truncate", C3D, 1024]])
    c3d("truncated to half (in the data)", [["truncate", C3D, size // 2]], solve=True, session=True)
    c3d("4 bytes short of the last frame", [["truncate", C3D, facts["c3d_data_end"] - 4]])
    c3d("4 bytes short of the file (in the padding of the last block)", [["truncate", C3D, size - 4]], bad=False)
    for value, solve in (("1e30", True), ("1e-30", False), ("-60", False), ("nan", True), ("inf", False)):
        c3d(f"POINT:RATE {value}", [["c3d_param", C3D, "POINT", "RATE", float(value)]], solve=solve,
            session=value == "1e30")
    # what ezc3d reads (and facevis with it): POINT:RATE 0 means the header's rate, POINT:FRAMES and
    # POINT:USED rule over the header's counts
    c3d("POINT:RATE 0 (ezc3d: the header's rate)", [["c3d_param", C3D, "POINT", "RATE", 0.0]], bad=False)
    c3d("POINT:RATE 0 and header rate 0", [["c3d_param", C3D, "POINT", "RATE", 0.0], ["patch", C3D, 20, "00000000"]])
    c3d("POINT:UNITS 'in' (inches: not mm, cm or m)", [["c3d_param", C3D, "POINT", "UNITS", "in"]])
    c3d("POINT:LABELS repeat a name", [["c3d_labels", C3D, "repeat"]], solve=True)
    c3d("POINT:LABELS all empty", [["c3d_labels", C3D, "empty"]], bad=False)
    c3d("POINT:USED 10000", [["c3d_param", C3D, "POINT", "USED", 10000]])
    c3d("POINT:SCALE 0", [["c3d_param", C3D, "POINT", "SCALE", 0.0]], bad=False)
    c3d("header: parameter block 0", [["patch", C3D, 0, "00"]])
    c3d("header: parameter block 200 (beyond the file)", [["patch", C3D, 0, "c8"]])
    c3d("header: last frame 65535 (POINT:FRAMES rules)", [["patch", C3D, 8, "ffff"]], bad=False)
    c3d("header: 30000 points (POINT:USED rules)", [["patch", C3D, 2, "3075"]], bad=False)
    c3d("POINT:FRAMES 30000 (more than the data holds)", [["c3d_param", C3D, "POINT", "FRAMES", 30000]])
    c3d("header: frame rate inf", [["patch", C3D, 20, "0000807f"]], bad=False)
    c3d("a WAV renamed .c3d", [["copy", WAV, C3D]])
    c3d("a link to /dev/zero", [["symlink", C3D, "/dev/zero"]], session=True)
    c3d("grown to 3 GB (sparse zeros after the last data block)", [["grow", C3D, 3 << 30]], bad=False)
    c3d("parameter section: a record pointing past its end", [["c3d_bad_record", C3D]])


def _trc_cases(b: _Builder, facts: dict) -> None:
    info = ["markers", "info", _d(TRC)]
    use_trc = _sub(M, r'"recording/markers\.c3d"', '"recording/markers.trc"')
    line3 = r"60\.0\t60\.0\t300\t23\tmm"

    def trc(mutation, ops, bad=True, solve=False, compress=False):
        b.add(mutation, info, bad=bad, expect=["markers.trc"], ops=ops)
        if solve:
            b.add(mutation, SOLVE, bad=bad, expect=["markers.trc"], ops=[use_trc, *ops], pre="fit", out="{OUT}")
        if compress:
            b.add(mutation, ["compress", _d(TRC), "--out", "{OUT}"], bad=bad, expect=["markers.trc"], ops=ops,
                  out="{OUT}")

    b.add("none (control)", info, bad=False)
    for value, solve in (("1e300", True), ("1e-300", True), ("0", False), ("-60", False), ("nan", False),
                         ("inf", False), ("abc", False)):
        trc(f"DataRate {value}", [_sub(TRC, line3, f"{value}\t{value}\t300\t23\tmm")], solve=solve,
            compress=value == "1e-300")
    trc("DataRate empty, CameraRate 1e300", [_sub(TRC, line3, "\t1e300\t300\t23\tmm")])
    trc("Units furlong", [_sub(TRC, line3, "60.0\t60.0\t300\t23\tfurlong")])
    trc("NumMarkers 24", [_sub(TRC, line3, "60.0\t60.0\t300\t24\tmm")])
    trc("NumFrames 299", [_sub(TRC, line3, "60.0\t60.0\t299\t23\tmm")])
    trc("NumFrames 10**20", [_sub(TRC, line3, "60.0\t60.0\t100000000000000000000\t23\tmm")])
    trc("the last row cut in a number (end of file)", [["truncate", TRC, facts["trc_cut_last"]]], solve=True,
        compress=True)
    trc("a row cut in a number (frame 150)", [["cut_row", TRC, 155, 60]])
    trc("a cell 1.2.3", [_sub(TRC, r"\t1397\.753312\t", "\t1.2.3\t")])
    trc("a cell inf", [_sub(TRC, r"\t1397\.753312\t", "\tinf\t")])
    trc("a cell 1e400", [_sub(TRC, r"\t1397\.753312\t", "\t1e400\t")])
    trc("a cell nan", [_sub(TRC, r"\t1397\.753312\t", "\tnan\t")], bad=False)
    trc("a row with too many columns", [["cut_row", TRC, 100, None, "\t1.0\t2.0\t3.0\t4.0"]])
    trc("two markers named ULC", [_sub(TRC, r"\tULR\t", "\tULC\t")], solve=True)
    trc("CRLF line ends", [["crlf", TRC]], bad=False)
    trc("empty file", [["truncate", TRC, 0]])
    trc("header only", [["keep_lines", TRC, 5]])
    trc("a link to /dev/zero", [["symlink", TRC, "/dev/zero"]])
    trc("grown to 2 GB (sparse NUL bytes)", [["grow", TRC, 2 << 30]])
    trc("truncated to half", [["truncate", TRC, facts["trc_size"] // 2]])
    trc("first time nan", [_sub(TRC, r"\n1\t0\.000000000\t", "\n1\tnan\t")])
    trc("first time 1e300", [_sub(TRC, r"\n1\t0\.000000000\t", "\n1\t1e300\t")], solve=True)
    trc("0xff byte in a marker name", [["sub_bytes", TRC, _hex("\tULC\t"), _hex("\tUL\xff\t")]], bad=False)


def _csv_cases(b: _Builder) -> None:
    info = ["markers", "info", _d(CSV)]
    use_csv = [["copy", CSV, "digital_speaker/recording/markers.csv"],
               _sub(M, r'"recording/markers\.c3d"', '"recording/markers.csv"')]

    def csv(mutation, ops, bad=True, solve=False):
        b.add(mutation, info, bad=bad, expect=["markers.csv"], ops=ops)
        if solve:
            ops2 = [op if op[1] != CSV else [op[0], "digital_speaker/recording/markers.csv", *op[2:]] for op in ops]
            b.add(mutation, SOLVE, bad=bad, expect=["markers.csv"], ops=[*use_csv, *ops2], pre="fit", out="{OUT}")

    b.add("none (control)", info, bad=False)
    csv("empty file", [["truncate", CSV, 0]])
    csv("header only", [["keep_lines", CSV, 1]])
    csv("truncated in a number (end of file)", [["truncate_in_number", CSV]], solve=True)
    csv("a time nan", [["csv_cell", CSV, 10, 0, "nan"]])
    csv("times decrease", [["csv_cell", CSV, 10, 0, "0.01"]])
    csv("a time repeated", [["csv_cell", CSV, 11, 0, "CELL:10:0"]])
    csv("times 1e300 apart (rate 1e-300 Hz)", [["csv_times", CSV, 1e300]], solve=True)
    csv("times 1e-30 apart (rate 1e30 Hz)", [["csv_times", CSV, 1e-30]])
    csv("a column without _x/_y/_z", [["csv_cell", CSV, 0, 1, "ULC"]])
    csv("two columns named ULC_x", [["csv_cell", CSV, 0, 4, "ULC_x"]])
    csv("a cell inf", [["csv_cell", CSV, 20, 5, "inf"]])
    csv("a cell abc", [["csv_cell", CSV, 20, 5, "abc"]])
    csv("a row with an extra field", [["csv_cell", CSV, 20, None, "1.0"]])
    csv("UTF-8 byte-order mark", [["prepend_bytes", CSV, "efbbbf"]], bad=False)
    csv("CRLF line ends", [["crlf", CSV]], bad=False)
    csv("a quoted field", [["csv_cell", CSV, 0, 1, '"ULC_x"']])


def _wav_cases(b: _Builder) -> None:
    def wav(mutation, ops, bad=True, figures=False):
        b.add(mutation, SESSION_INFO, bad=bad, expect=["audio.wav"], ops=ops)
        if figures:
            b.add(mutation, FIGURES, bad=bad, expect=["audio.wav"], ops=ops, pre="solved", out="{OUT}")

    b.add("none (control)", SESSION_INFO, bad=False)
    wav("empty file", [["truncate", WAV, 0]], figures=True)
    wav("header only (no samples)", [["truncate", WAV, 44], ["wav_field", WAV, "data_size", 0]], figures=True)
    wav("truncated mid-sample (odd bytes)", [["truncate", WAV, 50001]])
    wav("RIFF size wrong (huge)", [["wav_field", WAV, "riff_size", 0xFFFFFFF0]], bad=False)
    wav("data chunk size beyond the file", [["wav_field", WAV, "data_size", 0x7FFFFFF0]])
    wav("fmt chunk size 0xffffff", [["wav_field", WAV, "fmt_size", 0xFFFFFF]])
    wav("sample rate 4 GHz", [["wav_field", WAV, "rate", 0xFFFFFFFF]], figures=True)
    wav("sample rate 0", [["wav_field", WAV, "rate", 0]], figures=True)
    wav("0 channels", [["wav_field", WAV, "channels", 0]])
    wav("7 bits per sample", [["wav_field", WAV, "bits", 7]])
    wav("format tag 0x55 (MP3)", [["wav_field", WAV, "format", 0x55]])
    wav("block align 0", [["wav_field", WAV, "block_align", 0]])
    wav("WAVE tag damaged", [["patch", WAV, 8, "57415658"]])
    wav("no data chunk (renamed)", [["patch", WAV, 36, "64617421"]])
    wav("an MP4 renamed .wav", [["copy", MP4, WAV]])
    wav("a link to /dev/zero", [["symlink", WAV, "/dev/zero"]])
    wav("grown to 3 GB (sparse zeros after the data)", [["grow", WAV, 3 << 30]], bad=False)


def _mp4_cases(b: _Builder, facts: dict) -> None:
    size = facts["mp4_size"]
    info = ["video", "info", _d(MP4)]

    def mp4(mutation, ops, bad=True, session=True, figures=False):
        b.add(mutation, info, bad=bad, expect=["video.mp4"], ops=ops)
        if session:
            b.add(mutation, SESSION_INFO, bad=bad, expect=["video.mp4"], ops=ops)
        if figures:
            b.add(mutation, FIGURES, bad=bad, expect=["video.mp4"], ops=ops, pre="solved", out="{OUT}")

    b.add("none (control)", info, bad=False)
    mp4("empty file", [["truncate", MP4, 0]], figures=True)
    mp4("truncated to 1 KB", [["truncate", MP4, 1024]])
    mp4("truncated to half", [["truncate", MP4, size // 2]], figures=True)
    mp4("ftyp box type damaged (FFmpeg may skip the box)", [["flip", MP4, [4, 5, 6, 7], [0xff, 0xff, 0xff, 0xff]]],
        bad=False)
    mp4("moov box type damaged", [["mp4_box", MP4, "moov", "mxxv"]])
    mp4("first box size 0xffffffff", [["patch", MP4, 0, "ffffffff"]])
    mp4("random garbage", [["random_bytes", MP4, 65536, 3]])
    mp4("a WAV renamed .mp4", [["copy", WAV, MP4]])
    mp4("a link to /dev/zero", [["symlink", MP4, "/dev/zero"]])
    b.add("a video shorter than the markers (1 s of 5 s)", FIGURES, expect=["video.mp4"],
          ops=[["copy", "extra/short.mp4", MP4]], pre="solved", out="{OUT}", needs=["short"])
    b.add("a video shorter than the markers (1 s of 5 s)", SESSION_INFO, bad=False,
          ops=[["copy", "extra/short.mp4", MP4]], needs=["short"])
    b.add("a video shorter than the markers (1 s of 5 s)", RUN, expect=["video.mp4"],
          ops=[["copy", "extra/short.mp4", MP4]], out="{OUT}", needs=["short"])


def _camera_cases(b: _Builder) -> None:
    def cam(mutation, ops, bad=True, run=False):
        b.add(mutation, FIGURES, bad=bad, expect=["camera.json"], ops=ops, pre="solved", out="{OUT}")
        if run:
            b.add(mutation, RUN, bad=bad, expect=["camera.json"], ops=ops, out="{OUT}")

    b.add("none (control)", FIGURES, bad=False, pre="solved", out="{OUT}")
    cam("fx NaN", [["json_set", CAM, ["K", 0, 0], _nan()]], run=True)
    cam("t holds NaN", [["json_set", CAM, ["t", 1], _nan()]])
    cam("fx Infinity", [["json_set", CAM, ["K", 0, 0], _nan("inf")]])
    cam("fx 0", [["json_set", CAM, ["K", 0, 0], 0.0]])
    cam("width 0", [["json_set", CAM, ["width"], 0]], run=True)
    cam("height 0", [["json_set", CAM, ["height"], 0]])
    cam("width -640", [["json_set", CAM, ["width"], -640]])
    cam("width 1e9", [["json_set", CAM, ["width"], 1000000000]])
    cam("width 640.5", [["json_set", CAM, ["width"], 640.5]], bad=False)
    cam("width '640' (a string)", [["json_set", CAM, ["width"], "640"]], bad=False)
    cam("K missing", [["json_del", CAM, ["K"]]])
    cam("K 2 x 2", [["json_set", CAM, ["K"], [[1.0, 0.0], [0.0, 1.0]]]])
    cam("R not a rotation (scaled by 2)", [["json_set", CAM, ["R"], [[2.0, 0, 0], [0, 0, -2.0], [0, 2.0, 0]]]])
    cam("distortion not zero", [["json_set", CAM, ["distortion", 0], 0.1]])
    cam("truncated JSON", [["truncate", CAM, 200]])
    cam("empty file", [["truncate", CAM, 0]])
    cam("a JSON list", [["write", CAM, "[1, 2, 3]\n"]])
    cam("deeply nested JSON (100000 levels)", [["deep_json", CAM, 100000]])
    cam("a link to /dev/zero", [["symlink", CAM, "/dev/zero"]])
    cam("width and height swapped (480 x 640, not the video's size)",
        [["json_set", CAM, ["width"], 480], ["json_set", CAM, ["height"], 640]])


def _marks_cases(b: _Builder, facts: dict) -> None:
    def marks(mutation, ops, bad=True):
        b.add(mutation, FIT, bad=bad, expect=["a.json"], ops=ops, out="{OUT}")

    marks("truncated to half", [["truncate", MARKS, facts["marks_size"] // 2]])
    marks("empty file", [["truncate", MARKS, 0]])
    marks("not JSON", [["write", MARKS, "marks: none\n"]])
    marks("NaN in a contour point", [["json_set", MARKS, ["contours", "jaw", 2, 0], _nan()]])
    marks("Infinity in a marker", [["json_set", MARKS, ["markers", "ULC", 1], _nan("inf")]])
    marks("theta 1e300", [["json_set", MARKS, ["contours", "jaw", 2, 0], 1e300]])
    marks("height -1e300", [["json_set", MARKS, ["markers", "MNT", 1], -1e300]])
    marks("contour jaw missing", [["json_del", MARKS, ["contours", "jaw"]]])
    marks("one point too few on eye_right", [["json_del", MARKS, ["contours", "eye_right", 0]]])
    marks("format tag wrong", [["json_set", MARKS, ["format"], "facevis-something-else"]])
    marks("version 99", [["json_set", MARKS, ["version"], 99]])
    marks("contours a list", [["json_set", MARKS, ["contours"], [1, 2, 3]]])
    marks("a point with 3 numbers", [["json_set", MARKS, ["contours", "jaw", 0], [3.1, -60.0, 1.0]]])
    marks("a point as a string", [["json_set", MARKS, ["contours", "jaw", 0], "3.1,-60"]])
    # by design: a marker node the marks do not place is placed by the morph like any other node
    marks("marker ULC missing", [["json_del", MARKS, ["markers", "ULC"]]], bad=False)
    marks("scan field names another scan", [["json_set", MARKS, ["scan"], "i"]], bad=False)
    marks("every point of every contour the same", [["marks_collapse", MARKS]])
    marks("a folder", [["rm", MARKS], ["mkdir", MARKS]])
    marks("deeply nested JSON (100000 levels)", [["deep_json", MARKS, 100000]])
    marks("a link to /dev/urandom", [["symlink", MARKS, "/dev/urandom"]])


def _contours_cases(b: _Builder, facts: dict) -> None:
    def contours(mutation, ops, bad=True, expect=("contours.json",)):
        b.add(mutation, FIT, bad=bad, expect=list(expect), ops=ops, out="{OUT}")

    contours("truncated to half", [["truncate", CONTOURS, facts["contours_size"] // 2]])
    contours("empty file", [["truncate", CONTOURS, 0]])
    contours("a node index 99999", [["json_set", CONTOURS, ["contours", "jaw", "nodes", 1], 99999]])
    contours("a node index -1", [["json_set", CONTOURS, ["contours", "jaw", "nodes", 1], -1]])
    contours("a node index NaN", [["json_set", CONTOURS, ["contours", "jaw", "nodes", 1], _nan()]])
    contours("a node index 1.5", [["json_set", CONTOURS, ["contours", "jaw", "nodes", 1], 1.5]])
    contours("n_nodes 10", [["json_set", CONTOURS, ["n_nodes"], 10]])
    contours("marker node ULC missing", [["json_del", CONTOURS, ["markers", "ULC"]]])
    contours("marker node ULC 99999", [["json_set", CONTOURS, ["markers", "ULC"], 99999]])
    contours("contour jaw removed", [["json_del", CONTOURS, ["contours", "jaw"]]],
             expect=("contours.json", "a.json"))
    contours("one node too many on eye_right", [["json_append", CONTOURS, ["contours", "eye_right", "nodes"], 40]],
             expect=("contours.json", "a.json"))
    # mouth_slit is the generator's note of the open mouth's edges; no stage reads it
    contours("mouth_slit missing", [["json_del", CONTOURS, ["mouth_slit"]]], bad=False)
    contours("format tag wrong", [["json_set", CONTOURS, ["format"], "facevis-feature-marks"]])
    contours("nodes as strings", [["json_set", CONTOURS, ["contours", "jaw", "nodes"], ["1", "2", "3"]]])
    contours("deeply nested JSON (100000 levels)", [["deep_json", CONTOURS, 100000]])
    contours("a node repeated in a contour", [["json_set", CONTOURS, ["contours", "jaw", "nodes", 1], "COPY:0"]])


def _mesh_cases(b: _Builder, facts: dict) -> None:
    def mesh(mutation, ops, bad=True):
        b.add(mutation, FIT, bad=bad, expect=["generic_mesh.vtp"], ops=ops, out="{OUT}")

    mesh("truncated to half", [["truncate", MESH, facts["mesh_size"] // 2]])
    mesh("empty file", [["truncate", MESH, 0]])
    mesh("not XML", [["random_bytes", MESH, 4096, 4]])
    mesh("flipped bytes in the XML header", [["flip", MESH, [1, 10, 30], [0x20, 0x20, 0x20]]])
    mesh("an echo scan renamed .vtp", [["copy", ECHO, MESH]])


def _via_cases(b: _Builder) -> None:
    def via(mutation, ops, bad=True, argv=DECOMPRESS, expect=("via_points.json",), **kw):
        kw.setdefault("out", "{OUT}.trc")
        b.add(mutation, argv, bad=bad, expect=list(expect), ops=ops, needs=["via"], **kw)

    via("none (control)", [], bad=False)
    via("rate_hz NaN", [["json_set", VIA, ["rate_hz"], _nan()]])
    via("rate_hz 1e300", [["json_set", VIA, ["rate_hz"], 1e300]])
    via("a via time NaN", [["json_set", VIA, ["tracks", 0, "times_s", 3], _nan()]])
    via("a via position NaN", [["json_set", VIA, ["tracks", 0, "positions_mm", 2, 0, 1], _nan()]])
    via("model 'cubic spline' (unknown)", [["json_set", VIA, ["model"], "cubic spline"]])
    via("mode unknown", [["json_set", VIA, ["mode"], "sideways"]])
    via("ends unknown", [["json_set", VIA, ["ends"], "clamped"]])
    via("criterion unknown", [["json_set", VIA, ["criterion"], "median"]])
    via("n_frames 10**12", [["json_set", VIA, ["n_frames"], 10 ** 12]])
    via("start_time_s Infinity", [["json_set", VIA, ["start_time_s"], _nan("inf")]])
    via("tolerance_mm NaN", [["json_set", VIA, ["tolerance_mm"], _nan()]], bad=False)
    via("truncated", [["truncate", VIA, 3000]])
    via("format tag wrong", [["json_set", VIA, ["format"], "facevis-camera"]])
    via("version 2", [["json_set", VIA, ["version"], 2]])
    via("no tracks", [["json_set", VIA, ["tracks"], []]])
    via("empty file", [["truncate", VIA, 0]])
    via("deeply nested JSON (100000 levels)", [["deep_json", VIA, 100000]])
    via("a link to /dev/zero", [["symlink", VIA, "/dev/zero"]])
    opt = ["--rate"]
    for rate, bad in (("1e7", True), ("1e-300", True), ("inf", True), ("1e-3", True), ("nan", True),
                      ("120", False)):
        argv = ["decompress", _d(VIA), "--rate", rate, "--out", "{OUT}.trc"]
        via(f"decompress --rate {rate}", [], bad=bad, argv=argv, expect=opt)
    via("decompress --out an existing folder", [], argv=["decompress", _d(VIA), "--rate", "60", "--out", "{OUT}"],
        expect=["{OUT}"], pre="empty", out="{OUT}")
    via("decompress --out in a read-only folder", [], argv=["decompress", _d(VIA), "--rate", "60", "--out",
                                                            "{RO}/x.trc"], expect=["{RO}", "x.trc"], pre="ro-parent",
        out="{RO}/x.trc")
    b.add("decompress --out the via file itself", ["decompress", _d(VIA), "--rate", "60", "--out", _d(VIA)],
          expect=["via_points.json"], needs=["via"], out=None)


def _points2d_cases(b: _Builder) -> None:
    def p2d(mutation, ops, bad=True, argv=CALIBRATE, expect=("points2d.csv",), **kw):
        kw.setdefault("out", "{OUT}.json")
        b.add(mutation, argv, bad=bad, expect=list(expect), ops=ops, needs=["points2d"], **kw)

    p2d("none (control)", [], bad=False)
    p2d("every point at the same pixel", [["p2d_same_uv", P2D]])
    p2d("every row the same frame and marker", [["p2d_same_row", P2D]])
    p2d("every u NaN", [["p2d_col", P2D, "u", "nan"]])
    p2d("every u inf", [["p2d_col", P2D, "u", "inf"]])
    p2d("every v 1e300", [["p2d_col", P2D, "v", "1e300"]])
    p2d("only 5 points", [["keep_lines", P2D, 6]])
    p2d("frames outside the video (99999)", [["p2d_col", P2D, "frame", "99999"]])
    p2d("frame -1", [["p2d_col", P2D, "frame", "-1"]])
    p2d("unknown marker names", [["p2d_col", P2D, "marker", "NOPE"]])
    p2d("header lacks u", [_sub(P2D, r"frame,marker,u,v", "frame,marker,x,v")])
    p2d("empty file", [["truncate", P2D, 0]])
    p2d("a video file instead", [["copy", MP4, P2D]])
    p2d("a link to /dev/zero", [["symlink", P2D, "/dev/zero"]])
    base = ["camera", "calibrate", "{S}", "--points2d", _d(P2D), "--out", "{OUT}.json"]
    for value in ("nan", "1e300", "inf", "-100"):
        p2d(f"--video-start {value}", [], argv=[*base, "--video-start", value], expect=["--video-start"])
    p2d("--frames 99999", [], argv=[*base, "--frames", "99999"], expect=["--frames", "points2d.csv"])
    p2d("--out an existing folder", [], argv=[*base[:-1], "{OUT}"], expect=["{OUT}"], pre="empty", out="{OUT}")
    p2d("--out the session's camera.json", [], argv=[*base[:-1], _d(CAM)], expect=["camera.json"], out=None)
    p2d("--out in a read-only folder", [], argv=[*base[:-1], "{RO}/camera.json"], expect=["{RO}", "camera.json"],
        pre="ro-parent", out="{RO}/camera.json")


def _option_cases(b: _Builder) -> None:
    def opt(mutation, argv, expect, bad=True, **kw):
        b.add(mutation, argv, bad=bad, expect=list(expect), out=kw.pop("out", "{OUT}"), **kw)

    times = ["--times", "times"]
    for value in ("99", "nan", "inf", "-5", "1e300"):
        opt(f"figures --times {value}", [*FIGURES, "--times", value], times, pre="solved")
    opt("run --times 99", [*RUN, "--times", "99"], times)
    bounded = [*SOLVE, "--method", "bounded", "--bounds"]
    opt("solve --bounds 1 0", [*bounded, "1", "0"], ["--bounds", "bounds"], pre="fit")
    opt("solve --bounds nan 1", [*bounded, "nan", "1"], ["--bounds", "bounds"], pre="fit")
    opt("solve --bounds -inf inf", [*bounded, "-inf", "inf"], ["--bounds"], bad=False, pre="fit")
    opt("run --bounds 1 0", [*RUN, "--method", "bounded", "--bounds", "1", "0"], ["--bounds", "bounds"])
    for flag, value in (("--ridge", "nan"), ("--ridge", "-1"), ("--ridge", "inf"), ("--smooth", "-5"),
                        ("--smooth", "nan"), ("--fill-gaps", "-1")):
        opt(f"solve {flag} {value}", [*SOLVE, flag, value], [flag, flag.strip("-")], pre="fit")
    for flag, value in (("--ridge", "nan"), ("--smooth", "-5")):
        opt(f"run {flag} {value}", [*RUN, flag, value], [flag, flag.strip("-")])
    opt("run --compress inf", [*RUN, "--compress", "inf"], ["--compress"])
    opt("fit --tolerance nan", [*FIT, "--tolerance", "nan"], ["--tolerance", "tolerance"])
    opt("fit --tolerance -1", [*FIT, "--tolerance", "-1"], ["--tolerance", "tolerance"])
    opt("compress --tol inf", ["compress", _d(TRC), "--tol", "inf", "--out", "{OUT}"], ["--tol"])
    opt("compress --tol 1e-300", ["compress", _d(TRC), "--tol", "1e-300", "--no-figures"], ["--tol"], bad=False,
        out=None)
    opt("compress --marker NOPE", ["compress", _d(TRC), "--marker", "NOPE", "--out", "{OUT}"], ["--marker", "NOPE"])
    opt("scan convert to .xyz", ["scan", "convert", _d(ECHO), "{OUT}.xyz"], [".xyz", "{OUT}.xyz"], out="{OUT}.xyz")
    opt("scan convert onto its input", ["scan", "convert", _d(ECHO), _d(ECHO)], ["a.echo"], out=None)
    opt("view --port 99999", ["view", "{S}", "--port", "99999", "--out", "{OUT}"], ["--port"])
    opt("view a session with start_time_s = nan", ["view", "{S}", "--port", "0", "--out", "{OUT}"], ["session.toml"],
        ops=[_sub(M, r"start_time_s = 0\.0", "start_time_s = nan")])
    opt("sample build --out an existing non-empty folder", ["sample", "build", "--out", "{OUT}", "--no-video"],
        ["{OUT}"], pre="old")
    opt("sample build --out an existing file", ["sample", "build", "--out", "{OUT}", "--no-video"], ["{OUT}"],
        pre="file")


def _out_cases(b: _Builder) -> None:
    out = ["{OUT}"]
    b.add("--out is an existing file", FIT, expect=out, pre="file", out="{OUT}")
    b.add("--out is an existing file", SOLVE, expect=out, pre="file", out="{OUT}")
    b.add("--out is an existing file", RUN, expect=out, pre="file", out="{OUT}")
    b.add("--out is an existing file", ["compress", _d(TRC), "--out", "{OUT}"], expect=out, pre="file", out="{OUT}")
    b.add("--out below an existing file", ["fit", "{S}", "--out", "{FILE}/out", "--no-crosscheck"],
          expect=["afile"], pre="file-parent", out="{FILE}/out")
    b.add("--out equal to the session folder", ["fit", "{S}", "--out", "{S}", "--no-crosscheck"],
          expect=["digital_speaker"], out="{S}", holds_inputs=True)
    b.add("--out equal to the session folder", ["run", "{S}", "--out", "{S}", "--no-crosscheck"],
          expect=["digital_speaker"], out="{S}", holds_inputs=True)
    b.add("--out inside the session (scans/)", ["fit", "{S}", "--out", "{S}/scans", "--no-crosscheck"],
          expect=["scans", "digital_speaker"], out="{S}/scans", holds_inputs=True)
    b.add("--out equal to the recording folder", ["compress", _d(TRC), "--out", "{S}/recording", "--no-figures"],
          expect=["recording"], out="{S}/recording", holds_inputs=True)
    ro = ["{OUT}"]
    b.add("--out read-only (empty)", FIT, expect=ro, pre="ro", out="{OUT}")
    b.add("--out read-only (with an earlier run)", FIT, expect=ro, pre="ro-old", out="{OUT}")
    b.add("--out read-only (with a fit)", SOLVE, expect=ro, pre="ro-fit", out="{OUT}")
    b.add("--out read-only (with a solved run)", FIGURES, expect=ro, pre="ro-solved", out="{OUT}", needs=["solved"])
    b.add("--out read-only (empty)", ["compress", _d(TRC), "--out", "{OUT}"], expect=ro, pre="ro", out="{OUT}")
    b.add("--out read-only (empty)", RUN, expect=ro, pre="ro", out="{OUT}")
    b.add("--out read-only (empty)", ["scan", "convert", _d(ECHO), "{OUT}/a.vtp"], expect=ro, pre="ro",
          out="{OUT}/a.vtp")
    b.add("--out in a read-only folder", ["fit", "{S}", "--out", "{RO}/out", "--no-crosscheck"],
          expect=["{RO}"], pre="ro-parent", out="{RO}/out")
    b.add("--out name 300 characters", ["fit", "{S}", "--out", "{W}/" + "o" * 300, "--no-crosscheck"],
          expect=["o" * 300], out="{W}/" + "o" * 300)
    b.add("--out existing with an earlier run, damaged marks", FIT, expect=["a.json"], pre="old", out="{OUT}",
          ops=[["truncate", MARKS, 100]])
    b.add("--out existing with a fit, damaged markers", SOLVE, expect=["markers.c3d"], pre="fit", out="{OUT}",
          ops=[["truncate", C3D, 1024]])


def _signal_cases(b: _Builder) -> None:
    for sig, delay, argv, pre, label in (
            ("SIGTERM", 2.5, ["fit", "{S}", "--out", "{OUT}"], None, "fit"),
            ("SIGTERM", 4.0, ["fit", "{S}", "--out", "{OUT}"], None, "fit"),
            ("SIGTERM", 3.5, ["fit", "{S}", "--out", "{OUT}", "--no-crosscheck"], None, "fit --no-crosscheck"),
            ("SIGTERM", 6.5, ["fit", "{S}", "--out", "{OUT}"], None, "fit"),
            ("SIGINT", 5.0, ["fit", "{S}", "--out", "{OUT}"], None, "fit"),
            ("SIGTERM", 5.0, ["fit", "{S}", "--out", "{OUT}"], "old", "fit into an existing --out"),
            ("SIGTERM", 8.0, SOLVE, "fit", "solve"),
            ("SIGTERM", 14.0, SOLVE, "fit", "solve"),
            ("SIGTERM", 20.0, SOLVE, "fit", "solve"),
            ("SIGTERM", 12.0, RUN, None, "run"),
            ("SIGINT", 25.0, RUN, None, "run"),
            ("SIGTERM", 4.0, FIGURES, "solved", "figures"),
            ("SIGTERM", 1.5, ["compress", _d(TRC), "--out", "{OUT}"], None, "compress"),
            ("SIGTERM", 1.0, ["scan", "convert", _d(ECHO), "{OUT}.vtp"], None, "scan convert"),
            ("SIGTERM", 3.0, ["sample", "build", "--out", "{OUT}", "--no-video"], None, "sample build")):
        out = "{OUT}.vtp" if argv[-1] == "{OUT}.vtp" else "{OUT}"
        b.add(f"{sig} after {delay:g} s of {label}", argv, pre=pre, out=out, signal=[sig, delay])


# --------------------------------------------------------------------------------------------
# Random byte-level damage (seeded)
# --------------------------------------------------------------------------------------------

#: (kind, file, argv, weight, text file?, expected name)
RANDOM_TARGETS = (
    ("echo", ECHO, ["scan", "info", _d(ECHO)], 3, False, "a.echo"),
    ("echo", "fran/fran_cut.echo", ["scan", "info", "{F}/fran_cut.echo"], 1, False, "fran_cut.echo"),
    ("texture", PNG, ["scan", "info", _d(ECHO), "--texture", _d(PNG)], 2, False, "a.png"),
    ("texture", PPM, ["scan", "info", "{F}/fran_cut.echo", "--texture", _d(PPM)], 1, False, "fran_cut.ppm"),
    ("c3d", C3D, ["markers", "info", _d(C3D)], 3, False, "markers.c3d"),
    ("trc", TRC, ["markers", "info", _d(TRC)], 3, True, "markers.trc"),
    ("csv", CSV, ["markers", "info", _d(CSV)], 2, True, "markers.csv"),
    ("wav", WAV, SESSION_INFO, 2, False, "audio.wav"),
    ("mp4", MP4, ["video", "info", _d(MP4)], 2, False, "video.mp4"),
    ("manifest", M, SESSION_INFO, 3, True, "session.toml"),
    ("via", VIA, DECOMPRESS, 2, True, "via_points.json"),
    ("points2d", P2D, CALIBRATE, 1, True, "points2d.csv"),
    ("camera", CAM, FIGURES, 1, True, "camera.json"),
    ("marks", MARKS, FIT, 1, True, "a.json"),
    ("contours", CONTOURS, FIT, 1, True, "contours.json"),
)


def random_case(seed: int, n: int, facts: dict) -> Case:
    """The ``n``-th random case of ``seed``: one target file damaged at random bytes or lines."""
    rng = random.Random(f"{seed}:random:{n}")
    weights = [t[3] for t in RANDOM_TARGETS]
    kind, rel, argv, _, text, name = rng.choices(RANDOM_TARGETS, weights=weights)[0]
    size = (SAMPLE / rel).stat().st_size if (SAMPLE / rel).exists() else {CSV: facts["trc_size"], VIA: 60000,
                                                                             P2D: 2500}.get(rel, 4096)
    header = min(size, 4096)
    choice = rng.choice(("flip", "flip", "truncate", "zero", "insert") + (("delete_line", "duplicate_line")
                                                                          if text else ()))
    bad = False
    if choice == "flip":
        k = rng.randint(1, 8)
        region = header if rng.random() < 0.6 else size
        offsets = sorted(rng.randrange(region) for _ in range(k))
        ops = [["flip", rel, offsets, [rng.randrange(1, 256) for _ in offsets]]]
        what = f"{k} flipped byte(s) at {offsets[0]}" + ("..." if k > 1 else "")
    elif choice == "truncate":
        at = rng.randrange(size if rng.random() < 0.5 else header)
        ops = [["truncate", rel, at]]
        what = f"truncated at byte {at}"
        bad = kind != "manifest"
    elif choice == "zero":
        at, length = rng.randrange(header), rng.choice((4, 16, 64, 512))
        ops = [["zero", rel, at, length]]
        what = f"{length} zero bytes at {at}"
    elif choice == "insert":
        at, length = rng.randrange(header), rng.choice((1, 7, 100))
        ops = [["insert", rel, at, length, rng.randrange(1 << 30)]]
        what = f"{length} random byte(s) inserted at {at}"
    else:
        line = rng.randrange(200)
        ops = [[choice, rel, line]]
        what = f"{choice.replace('_', ' ')} {line}"
    extra: dict = {}
    if kind == "camera":
        extra = {"pre": "solved", "out": "{OUT}"}
    elif argv in (FIT,):
        extra = {"out": "{OUT}"}
    elif kind == "via":
        extra = {"out": "{OUT}.trc", "needs": ["via"]}
    elif kind == "points2d":
        extra = {"out": "{OUT}.json", "needs": ["points2d"]}
    case = Case(id=f"{kind}-r{n:04d}", kind=kind, mutation=f"random: {what}", argv=list(argv), bad=bad,
                expect=[name], ops=ops, **extra)
    if case.pre == "solved":
        case.needs.append("solved")
    return case


def build_cases(seed: int, kinds=None, n_cases: int | None = None, n_random: int = 3000) -> list[Case]:
    """Every case of a campaign, in the order they run: the catalogue by tier, then random damage."""
    facts = _pristine_facts()
    fixed = [c for c in build_catalogue(facts) if kinds is None or c.kind in kinds]
    order = {c.id: i for i, c in enumerate(fixed)}
    fixed.sort(key=lambda c: (c.tier, order[c.id]))
    cases = list(fixed)
    n = 0
    while len(cases) < (n_cases if n_cases is not None else len(fixed) + n_random) and n < 20 * n_random:
        c = random_case(seed, n, facts)
        n += 1
        if kinds is None or c.kind in kinds:
            cases.append(c)
    for c in cases:
        # a seeded share of the calls find an --out that exists (a failed call must keep its content), and
        # the signals come at seeded moments around their nominal delay
        rng = random.Random(f"{seed}:pre:{c.id}")
        if c.signal:
            c.signal = [c.signal[0], round(c.signal[1] * rng.uniform(0.7, 1.3), 1)]
            c.mutation = re.sub(r"after [0-9.]+ s", f"after {c.signal[1]:g} s", c.mutation)
        if c.pre is None and c.out == "{OUT}" and c.signal is None and rng.random() < 0.25:
            c.pre = rng.choice(("empty", "old"))
    return cases[:n_cases] if n_cases is not None else cases


# --------------------------------------------------------------------------------------------
# Damage operations (applied to a case's copy of the inputs)
# --------------------------------------------------------------------------------------------

def _rw(path: Path, fn) -> None:
    path.write_bytes(fn(path.read_bytes()))


def _json_load(path: Path):
    return json.loads(path.read_text())


def _json_value(v):
    if isinstance(v, dict) and "$float" in v:
        return float(v["$float"])
    return v


def _walk(doc, pointer):
    for key in pointer[:-1]:
        doc = doc[key]
    return doc


def apply_op(op: list, data: Path, paths: dict) -> bool:
    """Apply one damage operation ``op`` (``[name, file, *args]``) to the data folder ``data``.

    Returns False when the operation could change nothing (a cut past the end of the file).
    """
    name, rel, *args = op
    path = data / _expand(rel, paths)
    if name == "truncate":
        size = args[0]
        n = int(path.stat().st_size * size) if isinstance(size, float) else min(size, path.stat().st_size)
        if n >= path.stat().st_size:
            return False                    # at or past the end: nothing cut
        with open(path, "r+b") as f:
            f.truncate(n)
    elif name == "flip":
        def flip(b):
            b = bytearray(b)
            for off, mask in zip(*args):
                if off < len(b):
                    b[off] ^= mask
            return bytes(b)
        _rw(path, flip)
    elif name == "patch":
        off, hexdata = args
        _rw(path, lambda b: b[:off] + bytes.fromhex(hexdata) + b[off + len(bytes.fromhex(hexdata)):])
    elif name == "zero":
        off, length = args
        _rw(path, lambda b: b[:off] + bytes(min(length, max(0, len(b) - off))) + b[off + length:])
    elif name == "insert":
        off, length, s = args
        junk = random.Random(s).randbytes(length)
        _rw(path, lambda b: b[:off] + junk + b[off:])
    elif name == "sub":
        pattern, repl, count = args
        text = path.read_text(encoding="utf-8", errors="surrogateescape")
        literal = _expand(repl, paths)
        new, n = re.subn(pattern, lambda m: literal, text, count=count)
        if n == 0:
            raise RuntimeError(f"sub: {pattern!r} not found in {rel}")
        path.write_text(new, encoding="utf-8", errors="surrogateescape")
    elif name == "sub_bytes":
        old_b, new_b = (bytes.fromhex(a) for a in args)
        data_b = path.read_bytes()
        if old_b not in data_b:
            raise RuntimeError(f"sub_bytes: {old_b[:40]!r} not found in {rel}")
        path.write_bytes(data_b.replace(old_b, new_b, 1))
    elif name == "append":
        with open(path, "a", encoding="utf-8") as f:
            f.write(args[0])
    elif name == "append_bytes":
        with open(path, "ab") as f:
            f.write(bytes.fromhex(args[0]))
    elif name == "prepend_bytes":
        _rw(path, lambda b: bytes.fromhex(args[0]) + b)
    elif name == "write":
        path.write_text(args[0])
    elif name == "write_bytes":
        path.write_bytes(bytes.fromhex(args[0]))
    elif name == "random_bytes":
        n, s = args
        path.write_bytes(random.Random(s).randbytes(n))
    elif name == "crlf":
        _rw(path, lambda b: b.replace(b"\r\n", b"\n").replace(b"\n", b"\r\n"))
    elif name == "keep_lines":
        _rw(path, lambda b: b"".join(b.splitlines(keepends=True)[:args[0]]))
    elif name in ("delete_line", "duplicate_line"):
        def lines(b):
            ls = b.splitlines(keepends=True)
            if not ls:
                return b
            i = args[0] % len(ls)
            ls[i:i + 1] = [] if name == "delete_line" else [ls[i], ls[i]]
            return b"".join(ls)
        _rw(path, lines)
    elif name == "cut_row":
        line, keep, *tail = args

        def cut(b):
            ls = b.split(b"\n")
            row = ls[line]
            ls[line] = (row if keep is None else row[:keep]) + (tail[0].encode() if tail else b"")
            return b"\n".join(ls)
        _rw(path, cut)
    elif name == "symlink":
        if path.exists() or path.is_symlink():
            path.unlink()
        os.symlink(args[0], path)
    elif name == "grow":
        with open(path, "r+b") as f:
            f.truncate(args[0])            # sparse: no disk space, reads as zeros
    elif name == "deep_json":
        path.write_text("[" * args[0] + "]" * args[0])
    elif name == "fifo":
        if path.exists() or path.is_symlink():
            path.unlink()
        os.mkfifo(path)
    elif name == "mkdir":
        path.mkdir(parents=True, exist_ok=True)
    elif name == "rm":
        if path.is_dir() and not path.is_symlink():
            shutil.rmtree(path)
        else:
            path.unlink()
    elif name == "copy":
        dst = data / _expand(args[0], paths)
        shutil.copyfile(path, dst)
    elif name == "deep_toml":
        style, depth = args
        if style == "array":
            text = "deep = " + "[" * depth + "]" * depth + "\n"
        elif style == "table":
            text = "deep = " + "{a = " * depth + "1" + " }" * depth + "\n"
        else:
            text = "[" + ".".join(["a"] * depth) + "]\nx = 1\n"
        with open(path, "a", encoding="utf-8") as f:
            f.write("\n" + text)
    elif name == "echo_field":
        _echo_field(path, *args)
    elif name == "echo_insert":
        _rw(path, lambda b: b.replace(b"\nDATA=\n", b"\n" + args[0].encode("latin-1") + b"\nDATA=\n", 1))
    elif name == "echo_fill":
        def fill(b):
            head = b.index(b"DATA=\n") + 6
            n = (len(b) - head) // 2
            return b[:head] + struct.pack(">h", args[0]) * n + b[head + 2 * n:]
        _rw(path, fill)
    elif name in ("json_set", "json_del", "json_append"):
        doc = _json_load(path)
        pointer = args[0]
        parent = _walk(doc, pointer)
        if name == "json_del":
            del parent[pointer[-1]]
        elif name == "json_append":
            parent[pointer[-1]].append(_json_value(args[1]))
        else:
            value = _json_value(args[1])
            if isinstance(value, str) and value.startswith("COPY:"):
                value = parent[int(value[5:])]
            parent[pointer[-1]] = value
        path.write_text(json.dumps(doc, indent=1, allow_nan=True))
    elif name == "marks_collapse":
        doc = _json_load(path)
        for pts in doc["contours"].values():
            for p in pts:
                p[0], p[1] = 3.14, 0.0
        path.write_text(json.dumps(doc, indent=1))
    elif name == "c3d_param":
        _c3d_param(path, *args)
    elif name == "c3d_labels":
        _c3d_labels(path, args[0])
    elif name == "c3d_bad_record":
        _c3d_bad_record(path)
    elif name == "mp4_box":
        old, new = (s.encode() for s in args)
        b = path.read_bytes()
        at = b.find(old)
        if at < 4:
            raise RuntimeError(f"mp4_box: no {args[0]!r} box in {rel}")
        path.write_bytes(b[:at] + new + b[at + len(new):])
    elif name == "wav_field":
        _wav_field(path, *args)
    elif name == "truncate_in_number":
        b = path.read_bytes().rstrip(b"\n")
        last = b.rindex(b",")
        path.write_bytes(b[:last + 3])
    elif name == "csv_cell":
        _csv_cell(path, *args)
    elif name == "csv_times":
        step = args[0]
        lines = path.read_text().splitlines()
        out = [lines[0]] + [f"{i * step!r}," + ln.split(",", 1)[1] for i, ln in enumerate(lines[1:])]
        path.write_text("\n".join(out) + "\n")
    elif name == "p2d_same_uv":
        lines = path.read_text().splitlines()
        path.write_text("\n".join([lines[0]] + [",".join(ln.split(",")[:2] + ["320.0", "240.0"])
                                                for ln in lines[1:]]) + "\n")
    elif name == "p2d_same_row":
        lines = path.read_text().splitlines()
        path.write_text("\n".join([lines[0]] + [lines[1]] * (len(lines) - 1)) + "\n")
    elif name == "p2d_col":
        col, value = args
        lines = path.read_text().splitlines()
        i = lines[0].split(",").index(col)
        rows = [ln.split(",") for ln in lines[1:]]
        for r in rows:
            r[i] = value
        path.write_text("\n".join([lines[0]] + [",".join(r) for r in rows]) + "\n")
    else:
        raise ValueError(f"unknown damage operation {name!r}")


def _echo_field(path: Path, key: str, value: str | None) -> None:
    b = path.read_bytes()
    head = b.index(b"DATA=\n")
    lines = b[:head].split(b"\n")
    k = key.encode()
    found = [i for i, ln in enumerate(lines) if ln.startswith(k + b"=")]
    new = None if value is None else k + b"=" + value.encode("latin-1")
    if found:
        if new is None:
            del lines[found[0]]
        else:
            lines[found[0]] = new
    elif new is not None:
        lines.insert(len(lines) - 1, new)
    path.write_bytes(b"\n".join(lines) + b[head:])


def _c3d_records(b: bytes):
    """The parameter section of a C3D file: (byte order, group names by id, parameters).

    A parameter is ``(group id, name, type, dims, data offset, record offset)``.
    Parsed here rather than with ezc3d, which aborts the process on some of the
    values the campaign writes.
    """
    start = (b[0] - 1) * 512
    order = ">" if b[start + 3] == 86 else "<"
    groups, params = {}, []
    p = start + 4
    while p + 4 <= len(b):
        nlen = struct.unpack("b", b[p:p + 1])[0]
        if nlen == 0:
            break
        gid = struct.unpack("b", b[p + 1:p + 2])[0]
        name = b[p + 2:p + 2 + abs(nlen)].decode("latin-1")
        q = p + 2 + abs(nlen)
        off = struct.unpack(order + "h", b[q:q + 2])[0]
        if gid < 0:
            groups[-gid] = name
        else:
            kind, nd = struct.unpack("b", b[q + 2:q + 3])[0], b[q + 3]
            params.append((gid, name, kind, list(b[q + 4:q + 4 + nd]), q + 4 + nd, q))
        if off <= 0:
            break
        p = q + off
    return order, groups, params


def _c3d_find(b: bytes, group: str, name: str):
    order, groups, params = _c3d_records(b)
    for gid, pname, kind, dims, data, rec in params:
        if groups.get(gid) == group and pname == name:
            return order, kind, dims, data, rec
    raise RuntimeError(f"no parameter {group}:{name}")


def _c3d_param(path: Path, group: str, name: str, value) -> None:
    """Overwrite the first value of parameter ``group:name`` in place (same type and size)."""
    b = bytearray(path.read_bytes())
    order, kind, dims, data, _ = _c3d_find(b, group, name)
    if kind == 4:
        struct.pack_into(order + "f", b, data, float(value))
    elif kind == 2:
        struct.pack_into(order + "h", b, data, int(value))
    elif kind == -1:
        width = dims[0] if dims else 1
        b[data:data + width] = str(value).encode("latin-1")[:width].ljust(width)
    else:
        raise RuntimeError(f"{group}:{name}: parameter type {kind} not handled")
    path.write_bytes(bytes(b))


def _c3d_labels(path: Path, how: str) -> None:
    """POINT:LABELS with the second label equal to the first (``repeat``), or all blank (``empty``)."""
    b = bytearray(path.read_bytes())
    _, kind, dims, data, _ = _c3d_find(b, "POINT", "LABELS")
    width, n = dims[0], dims[1] if len(dims) > 1 else 1
    if how == "repeat":
        b[data + width:data + 2 * width] = b[data:data + width]
    else:
        b[data:data + width * n] = b" " * (width * n)
    path.write_bytes(bytes(b))


def _c3d_bad_record(path: Path) -> None:
    """Make the POINT:RATE record's offset-to-next point far past the parameter section."""
    b = bytearray(path.read_bytes())
    order, _, _, _, rec = _c3d_find(b, "POINT", "RATE")
    struct.pack_into(order + "h", b, rec, 32000)
    path.write_bytes(bytes(b))


_WAV_FIELDS = {"riff_size": (4, "<I"), "fmt_size": (16, "<I"), "format": (20, "<H"), "channels": (22, "<H"),
               "rate": (24, "<I"), "byte_rate": (28, "<I"), "block_align": (32, "<H"), "bits": (34, "<H"),
               "data_size": (40, "<I")}


def _wav_field(path: Path, field: str, value: int) -> None:
    b = bytearray(path.read_bytes())
    if b[12:16] != b"fmt " or b[36:40] != b"data":
        raise RuntimeError(f"{path}: not the plain 44-byte WAV header this operation expects")
    off, fmt = _WAV_FIELDS[field]
    struct.pack_into(fmt, b, off, value)
    path.write_bytes(bytes(b))


def _csv_cell(path: Path, row: int, col: int | None, value: str) -> None:
    lines = path.read_text().splitlines()
    cells = lines[row].split(",")
    if col is None:
        cells.append(value)
    else:
        if value.startswith("CELL:"):
            r, c = (int(x) for x in value[5:].split(":"))
            value = lines[r].split(",")[c]
        cells[col] = value
    lines[row] = ",".join(cells)
    path.write_text("\n".join(lines) + "\n")


# --------------------------------------------------------------------------------------------
# Sandbox: snapshots, diffs
# --------------------------------------------------------------------------------------------

def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def snapshot(root: Path) -> dict[str, tuple]:
    """Every entry under ``root`` (relative POSIX path -> type, and size and hash for files); FIFOs are not opened."""
    entries: dict[str, tuple] = {}
    for dirpath, dirnames, filenames in os.walk(root):
        for name in dirnames + filenames:
            p = os.path.join(dirpath, name)
            rel = os.path.relpath(p, root).replace(os.sep, "/")
            try:
                st = os.lstat(p)
            except FileNotFoundError:
                continue
            if stat.S_ISDIR(st.st_mode):
                entries[rel] = ("dir",)
            elif stat.S_ISREG(st.st_mode) and st.st_size > HASH_LIMIT:
                entries[rel] = ("file", st.st_size, f"mtime {st.st_mtime_ns}")     # a sparse giant of the campaign
            elif stat.S_ISREG(st.st_mode):
                try:
                    entries[rel] = ("file", st.st_size, _sha256(Path(p)))
                except OSError as exc:
                    entries[rel] = ("file", st.st_size, f"unreadable: {exc.strerror}")
            elif stat.S_ISLNK(st.st_mode):
                entries[rel] = ("link", os.readlink(p))
            elif stat.S_ISFIFO(st.st_mode):
                entries[rel] = ("fifo",)
            else:
                entries[rel] = ("other", stat.S_IFMT(st.st_mode))
    return entries


def _under(p: str, top: str | None) -> bool:
    return top is not None and (p == top or p.startswith(top + "/"))


def diff_snapshots(before: dict, after: dict, *, out: str | None, holds_inputs: bool = False,
                   tmp: str = "tmp") -> dict:
    """What a call changed in its sandbox.

    ``out`` is the relative path of the output (folder or file) the call may
    write, or None; ``holds_inputs`` says that it held inputs before the call
    (``--out`` equal to the session folder).  Entries that existed before
    the call outside ``out`` (or anywhere, with ``holds_inputs``) are inputs.
    """
    created = sorted(set(after) - set(before))
    deleted = sorted(set(before) - set(after))
    modified = sorted(p for p in set(before) & set(after) if before[p] != after[p])
    inputs = {p for p in before if holds_inputs or not _under(p, out)}
    old_out = {p for p in before if p not in inputs}
    tmp_left = [p for p in created if _under(p, tmp)]
    temp_files = [p for p in created if not _under(p, tmp) and TEMP_NAME.search(p.rsplit("/", 1)[-1])]
    escapes = [p for p in created if not _under(p, out) and not _under(p, tmp) and p not in temp_files]
    # a folder created on the way to an escaped file is part of that escape, not a second one
    return {
        "created": created, "deleted": deleted, "modified": modified,
        "inputs_changed": sorted(p for p in inputs if p in deleted or p in modified),
        "old_out_changed": sorted(p for p in old_out if p in deleted or p in modified),
        "out_new": [p for p in created if _under(p, out)],
        "out_existed": out is not None and out in before,
        "out_files_new": [p for p in created if _under(p, out) and after[p][0] != "dir"],
        "escapes": escapes, "tmp_left": tmp_left, "temp_files": temp_files,
    }


# --------------------------------------------------------------------------------------------
# Classification
# --------------------------------------------------------------------------------------------

def names_any(line: str, expect) -> str | None:
    """The first of ``expect`` (file names, option names, words) that ``line`` names, or None."""
    for token in expect:
        if not token:
            continue
        base = token.rstrip("/").rsplit("/", 1)[-1] if "/" in token and not token.startswith("-") else token
        pattern = rf"(?<![\w.-]){re.escape(base)}(?![\w-])(?!\.\w)"
        if re.search(pattern, line):
            return token
    return None


def classify(case: dict, run: dict, diff: dict | None) -> tuple[str, list[str], list[str]]:
    """The outcome of one case: (primary outcome, every flag, reasons).

    ``case`` needs ``bad``, ``expect`` (already expanded) and ``signal``;
    ``run`` holds ``returncode``, ``timed_out`` and ``stderr``; ``diff`` is
    from :func:`diff_snapshots` (None: not checked).
    """
    flags: list[str] = []
    reasons: list[str] = []
    rc, err = run.get("returncode"), run.get("stderr") or ""
    lines = [ln for ln in err.splitlines() if ln.strip()]
    interrupted = bool(case.get("signal"))
    if run.get("harness_error"):
        return "harness-error", ["harness-error"], [run["harness_error"]]
    failed = bool(run.get("timed_out")) or rc != 0
    if run.get("timed_out"):
        flags.append("hang")
        reasons.append(f"still running after {run.get('timeout_s', '?')} s")
    elif rc is not None and rc < 0:
        sent = case.get("signal")[0] if interrupted else None
        try:
            got = signal.Signals(-rc).name
        except ValueError:
            got = f"signal {-rc}"
        if got != sent:
            flags.append("crash")
            reasons.append(f"killed by {got}")
    if TRACEBACK in err:
        flags.append("traceback")
        last = next((ln for ln in reversed(lines) if ln and not ln.startswith(" ")), "")
        reasons.append(f"traceback: {last[:200]}")
    if failed and not interrupted and not run.get("timed_out") and (rc is None or rc >= 0):
        if rc != 2 and "traceback" not in flags:
            flags.append("wrong-status")
            reasons.append(f"exit status {rc}")
        error_lines = [ln for ln in lines if ERROR_LINE.match(ln)]
        if lines and lines[0].startswith("usage:") and error_lines:
            flags.append("usage")
            reasons.append(f"argparse usage text, {len(lines)} lines")
        elif len(lines) != 1 or not error_lines:
            if "traceback" not in flags:
                flags.append("noisy")
                reasons.append(f"{len(lines)} lines on stderr" if len(lines) != 1 else "not 'facevis VERB: error: ...'")
        msg = error_lines[-1] if error_lines else (lines[-1] if lines else "")
        if "traceback" not in flags:
            if TEMP_IN_MESSAGE.search(msg):
                flags.append("wrong-file")
                reasons.append("names a temporary file")
            elif case.get("expect") and not names_any(msg, case["expect"]):
                flags.append("wrong-file")
                reasons.append(f"does not name {' or '.join(case['expect'])}")
    if not failed:
        if interrupted:
            reasons.append("finished before the signal")
        elif case.get("bad"):
            flags.append("accepted-bad")
    # killed by the signal's default action: it came before facevis installed its handler (start-up) or after
    # the verb returned (shut-down); outputs committed by then are whole, only temporary files count
    default_death = interrupted and rc is not None and rc < 0
    if default_death:
        reasons.append("killed by the default action of the signal (start-up or shut-down)")
    if diff is not None:
        if diff["escapes"]:
            flags.append("escape")
            reasons.append(f"wrote {diff['escapes'][0]}" + (f" (+{len(diff['escapes']) - 1})"
                                                            if len(diff["escapes"]) > 1 else ""))
        if diff["tmp_left"]:
            flags.append("escape")
            reasons.append(f"left {diff['tmp_left'][0]} in TMPDIR")
        if diff["inputs_changed"]:
            flags.append("input-changed")
            reasons.append(f"changed {diff['inputs_changed'][0]}")
        if diff["temp_files"]:
            flags.append("partial-output")
            reasons.append(f"left {diff['temp_files'][0]}")
        if failed and not default_death:
            if diff["old_out_changed"]:
                flags.append("partial-output")
                reasons.append(f"changed the earlier {diff['old_out_changed'][0]}")
            if diff["out_files_new"]:
                flags.append("partial-output")
                reasons.append(f"left {diff['out_files_new'][0]}"
                               + (f" (+{len(diff['out_files_new']) - 1})" if len(diff["out_files_new"]) > 1 else ""))
            elif diff["out_new"] and not diff["out_existed"]:
                flags.append("empty-folder")
                reasons.append(f"left the folder {diff['out_new'][0]}")
    if not failed and not flags:
        flags.append("accepted-ok")
    flags = sorted(set(flags), key=OUTCOMES.index)
    return (flags[0] if flags else "clean"), flags, reasons


# --------------------------------------------------------------------------------------------
# Running a case
# --------------------------------------------------------------------------------------------

def _expand(s, paths: dict):
    if isinstance(s, str):
        for key, value in paths.items():
            s = s.replace("{" + key + "}", value)
    return s


def _copytree(src: Path, dst: Path) -> None:
    """Copy a tree, recreating FIFOs and links instead of opening them (a sparse giant stays sparse)."""
    dst.mkdir(parents=True, exist_ok=True)
    for entry in os.scandir(src):
        s, d = Path(entry.path), dst / entry.name
        st = entry.stat(follow_symlinks=False)
        if entry.is_symlink():
            os.symlink(os.readlink(s), d)
        elif entry.is_dir(follow_symlinks=False):
            _copytree(s, d)
        elif stat.S_ISFIFO(st.st_mode):
            os.mkfifo(d)
        elif stat.S_ISREG(st.st_mode) and st.st_size > HASH_LIMIT:
            with open(s, "rb") as f_in, open(d, "wb") as f_out:
                f_out.write(f_in.read(HASH_LIMIT // 4))
                f_out.truncate(st.st_size)
        elif stat.S_ISREG(st.st_mode):
            shutil.copy2(s, d)


def _rmtree(path: Path) -> None:
    if not path.exists():
        return
    for dirpath, dirnames, _ in os.walk(path):
        for d in dirnames:
            with contextlib.suppress(OSError):
                os.chmod(os.path.join(dirpath, d), 0o755)
    with contextlib.suppress(OSError):
        os.chmod(path, 0o755)
    shutil.rmtree(path, ignore_errors=True)


@dataclasses.dataclass
class Context:
    """What every case of a campaign shares."""

    work: Path
    base: Path
    facevis: list[str]
    timeout: float
    ro_mode: str
    have: set
    procs: set = dataclasses.field(default_factory=set)
    lock: threading.Lock = dataclasses.field(default_factory=threading.Lock)
    stop: threading.Event = dataclasses.field(default_factory=threading.Event)


def case_paths(case: Case, root: Path) -> dict[str, str]:
    """The placeholders of a case's sandbox."""
    data = root / "data"
    p = {"CASE": root, "D": data, "S": data / "digital_speaker", "F": data / "fran", "X": data / "extra",
         "W": root / "w", "OUT": root / "w" / f"out-{case.id}", "RO": root / "w" / "readonly",
         "FILE": root / "w" / "afile", "CWD": root / "a" / "b" / "cwd"}
    return {k: str(v) for k, v in p.items()}


def _child_env(ctx: Context, root: Path) -> dict:
    env = dict(os.environ)
    env.pop("DISPLAY", None)
    env.update({"VTK_DEFAULT_OPENGL_WINDOW": "vtkEGLRenderWindow", "OMP_NUM_THREADS": "1",
                "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "NUMEXPR_NUM_THREADS": "1",
                "MPLCONFIGDIR": str(ctx.work / "cache" / "mpl"), "XDG_CACHE_HOME": str(ctx.work / "cache" / "xdg"),
                "TMPDIR": str(root / "tmp"), "PYTHONDONTWRITEBYTECODE": "1", "COLUMNS": "120"})
    return env


def prepare(case: Case, root: Path, ctx: Context) -> dict[str, str]:
    """Make the case's sandbox: a copy of the inputs, the damage, the state of --out before the call."""
    _rmtree(root)
    paths = case_paths(case, root)
    for sub in ("w", "tmp", "a/b/cwd"):
        (root / sub).mkdir(parents=True, exist_ok=True)
    _copytree(ctx.base / "data", root / "data")
    changed = [apply_op(op, root / "data", paths) is not False for op in case.ops]
    if case.ops and not any(changed) and case.bad:
        case.bad = False                    # a cut past the end: the input is the pristine one
        case.mutation += " (past the end: no change)"
    out = Path(paths["OUT"])
    old = "result of an earlier run: must survive a failed call\n"
    if case.pre in ("empty", "ro"):
        out.mkdir()
    elif case.pre in ("old", "ro-old"):
        (out / "fit").mkdir(parents=True)
        (out / "notes.txt").write_text(old)
        (out / "fit" / "report.json").write_text('{"earlier": true}\n')
    elif case.pre in ("fit", "ro-fit"):
        _copytree(ctx.base / "runs" / "solved" / "fit", out / "fit")
        (out / "notes.txt").write_text(old)
    elif case.pre in ("solved", "ro-solved"):
        _copytree(ctx.base / "runs" / "solved", out)
    elif case.pre == "file":
        out.write_text("a file, not a folder\n")
    elif case.pre == "file-parent":
        Path(paths["FILE"]).write_text("a file, not a folder\n")
    elif case.pre == "ro-parent":
        Path(paths["RO"]).mkdir()
    if case.pre and case.pre.startswith("ro") and ctx.ro_mode == "chmod":
        target = Path(paths["RO"] if case.pre == "ro-parent" else paths["OUT"])
        for dirpath, _, _ in os.walk(target):
            os.chmod(dirpath, 0o555)
    return paths


def _command(case: Case, paths: dict, ctx: Context) -> list[str]:
    cmd = [*ctx.facevis, *(_expand(a, paths) for a in case.argv)]
    if case.pre and case.pre.startswith("ro") and ctx.ro_mode == "namespace":
        target = paths["RO"] if case.pre == "ro-parent" else paths["OUT"]
        script = 'mount --bind "$1" "$1" && mount -o remount,bind,ro "$1" "$1" && shift && exec "$@"'
        cmd = ["unshare", "-m", "sh", "-c", script, "sh", target, *cmd]
    if not shutil.which("prlimit"):
        return cmd
    return ["prlimit", f"--as={MEMORY_LIMIT}", "--core=0", f"--fsize={FILE_LIMIT}", "--", *cmd]


def _run(cmd: list[str], *, cwd: str, env: dict, timeout: float, sig: list | None, ctx: Context) -> dict:
    t0 = time.monotonic()
    proc = subprocess.Popen(cmd, cwd=cwd, env=env, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, start_new_session=True)
    with ctx.lock:
        ctx.procs.add(proc)
    timer = None
    if sig:
        def send():
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, getattr(signal, sig[0]))
        timer = threading.Timer(sig[1], send)
        timer.start()
    timed_out = False
    try:
        out, err = proc.communicate(timeout=timeout + (sig[1] if sig else 0))
    except subprocess.TimeoutExpired:
        timed_out = True
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGTERM)
        try:
            out, err = proc.communicate(timeout=10)
        except subprocess.TimeoutExpired:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, signal.SIGKILL)
            out, err = proc.communicate()
    finally:
        if timer is not None:
            timer.cancel()
        with ctx.lock:
            ctx.procs.discard(proc)
    # the process group may hold children that outlived the verb
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(proc.pid, signal.SIGKILL)
    return {"returncode": proc.returncode, "timed_out": timed_out, "timeout_s": timeout,
            "stderr": err.decode("utf-8", "replace"), "stdout_tail": out.decode("utf-8", "replace")[-400:],
            "duration_s": round(time.monotonic() - t0, 2)}


def case_timeout(case: Case, base: float) -> float:
    """The timeout of one case: --timeout times the verb's factor (signals: after the signal)."""
    if case.signal:
        return base
    return base * TIMEOUT_FACTOR.get(case.verb, 1.0)


def _display(s: str, root: Path) -> str:
    return s.replace(str(root), "$CASE")


def execute(case: Case, ctx: Context, keep: Path | None = None) -> dict:
    """Prepare, run and classify one case; returns its record for the report."""
    root = ctx.work / "cases" / case.id
    paths = case_paths(case, root)
    argv = [_expand(a, paths) for a in case.argv]
    record = {"id": case.id, "kind": case.kind, "mutation": case.mutation, "verb": case.verb,
              "plainly_bad": case.bad, "command": _display(shlex.join(["facevis", *argv]), root),
              "ops": case.ops, "pre": case.pre}
    missing = [n for n in case.needs if n not in ctx.have]
    diff = None
    if missing:
        run = {"harness_error": f"the campaign could not make {', '.join(missing)}"}
    else:
        try:
            prepare(case, root, ctx)
            before = snapshot(root)
            run = _run(_command(case, paths, ctx), cwd=paths["CWD"], env=_child_env(ctx, root),
                       timeout=case_timeout(case, ctx.timeout), sig=case.signal, ctx=ctx)
            after = snapshot(root)
            out = _expand(case.out, paths)
            out_rel = None if out is None else os.path.relpath(out, root).replace(os.sep, "/")
            diff = diff_snapshots(before, after, out=out_rel, holds_inputs=case.holds_inputs)
        except Exception as exc:  # noqa: BLE001 - a harness problem is reported, never fatal to the campaign
            run = {"harness_error": f"{type(exc).__name__}: {exc}"}
    expect = [_expand(e, paths) for e in case.expect]
    outcome, flags, reasons = classify({"bad": case.bad, "expect": expect, "signal": case.signal}, run, diff)
    record.update(outcome=outcome, flags=flags, reasons=[_display(r, root) for r in reasons],
                  returncode=run.get("returncode"), timed_out=run.get("timed_out", False),
                  stderr=_display(run.get("stderr", ""), root)[-4000:], duration_s=run.get("duration_s", 0.0))
    if diff is not None:
        record["sandbox"] = {k: v[:20] for k, v in diff.items() if isinstance(v, list) and v and k in
                             ("escapes", "tmp_left", "inputs_changed", "temp_files", "old_out_changed", "out_new")}
    if keep is not None and outcome not in FINE and root.exists():
        dst = keep / case.id
        _rmtree(dst)
        _copytree(root, dst)
        (dst / "case.json").write_text(json.dumps({**record, "case": case.to_json()}, indent=2) + "\n")
        (dst / "repro.sh").write_text(f"#!/bin/sh\n# {case.kind}: {case.mutation}\n"
                                      f"cd {shlex.quote(paths['CWD'])} && exec {shlex.join([*ctx.facevis, *argv])}\n")
    _rmtree(root)
    return record


# --------------------------------------------------------------------------------------------
# The campaign's inputs: copies of sample_data and what is made from them
# --------------------------------------------------------------------------------------------

def _facevis_command(explicit: str | None) -> list[str]:
    if explicit:
        return shlex.split(explicit)
    exe = Path(sys.executable).parent / "facevis"
    return [str(exe)] if exe.exists() else [sys.executable, "-m", "facevis_apps.cli"]


def _ro_mode() -> str:
    """How to make a folder read-only for a call: chmod (not root), a private mount namespace (root), or not."""
    if os.geteuid() != 0:
        return "chmod"
    with tempfile.TemporaryDirectory() as d:
        script = 'mount --bind "$1" "$1" && mount -o remount,bind,ro "$1" "$1" && ! touch "$1/x" 2>/dev/null'
        try:
            r = subprocess.run(["unshare", "-m", "sh", "-c", script, "sh", d], capture_output=True, timeout=20)
        except (OSError, subprocess.TimeoutExpired):
            return "none"
        return "namespace" if r.returncode == 0 and not os.path.exists(os.path.join(d, "x")) else "none"


def _trc_rows(path: Path):
    lines = path.read_text().splitlines()
    names = [n for n in lines[3].split("\t")[2:] if n]
    rows = [ln.split("\t") for ln in lines[5:] if ln.strip()]
    return names, rows


def make_csv(trc: Path, dst: Path) -> None:
    """The facevis CSV of a TRC file in mm (the documented layout)."""
    names, rows = _trc_rows(trc)
    header = ["time_s"] + [f"{n}_{c}" for n in names for c in "xyz"]
    out = [",".join(header)]
    for r in rows:
        vals = (r[2:] + [""] * (3 * len(names)))[:3 * len(names)]
        out.append(",".join([r[1], *vals]))
    dst.write_text("\n".join(out) + "\n")


def make_points2d(session: Path, dst: Path, frames=(10, 40, 70, 100, 130)) -> None:
    """2-D positions of the face markers in video frames, projected with the session's camera (exact)."""
    import tomllib

    man = tomllib.loads((session / "session.toml").read_text())
    cam = json.loads((session / man["video"]["camera"]).read_text())
    start = float(man["video"].get("start_time_s", 0.0))
    names, rows = _trc_rows(session / "recording" / "markers.trc")
    face = man["markers"]["face"]
    t0, rate = float(rows[0][1]), 1.0 / (float(rows[1][1]) - float(rows[0][1]))
    K, R, t = cam["K"], cam["R"], cam["t"]
    out = ["frame,marker,u,v"]
    for k in frames:
        i = round((start + k / 30.0 - t0) * rate)
        for name in face:
            j = names.index(name)
            cells = rows[i][2 + 3 * j:5 + 3 * j]
            if len(cells) < 3 or "" in cells:
                continue  # the marker is missing in this frame
            X = [float(v) for v in cells]
            xc = [sum(R[a][b] * X[b] for b in range(3)) + t[a] for a in range(3)]
            u = K[0][0] * xc[0] / xc[2] + K[0][2]
            v = K[1][1] * xc[1] / xc[2] + K[1][2]
            out.append(f"{k},{name},{u:.4f},{v:.4f}")
    dst.write_text("\n".join(out) + "\n")


def make_short_video(src: Path, dst: Path, frames: int = 30) -> None:
    """The first ``frames`` frames of ``src``, re-encoded at its frame rate (H.264, no audio)."""
    import av

    with av.open(str(src)) as inp, av.open(str(dst), "w") as out:
        iv = inp.streams.video[0]
        vs = out.add_stream("libx264" if "libx264" in av.codecs_available else "h264", rate=iv.average_rate)
        vs.width, vs.height, vs.pix_fmt = iv.width, iv.height, "yuv420p"
        for i, frame in enumerate(inp.decode(iv)):
            if i >= frames:
                break
            for p in vs.encode(frame.reformat(format="yuv420p")):
                out.mux(p)
        for p in vs.encode():
            out.mux(p)


def setup_base(work: Path, facevis: list[str], needs: set, log=print, timeout: float = 900) -> set:
    """Copy the sample data and make the derived inputs and runs the cases need; returns what could be made."""
    base = work / "base"
    data = base / "data"
    _rmtree(base)
    (data / "extra").mkdir(parents=True)
    for name in ("digital_speaker", "fran"):
        _copytree(SAMPLE / name, data / name)
    for sub in ("cache/mpl", "cache/xdg"):
        (work / sub).mkdir(parents=True, exist_ok=True)
    have = {"data"}
    make_csv(data / TRC, data / CSV)
    env = dict(os.environ, VTK_DEFAULT_OPENGL_WINDOW="vtkEGLRenderWindow", MPLCONFIGDIR=str(work / "cache" / "mpl"),
               XDG_CACHE_HOME=str(work / "cache" / "xdg"))
    r = subprocess.run([*facevis, "session", "info", str(data / "digital_speaker")], capture_output=True, text=True,
                       env=env, timeout=300)
    if r.returncode != 0:
        raise SystemExit(f"fuzz: facevis does not work on the pristine sample (exit {r.returncode}): "
                         f"{(r.stderr.strip().splitlines() or ['?'])[-1]}")
    for name, fn in (("points2d", lambda: make_points2d(data / "digital_speaker", data / P2D)),
                     ("short", lambda: make_short_video(data / MP4, data / "extra" / "short.mp4"))):
        if name in needs:
            try:
                fn()
                have.add(name)
            except Exception as exc:  # noqa: BLE001
                log(f"fuzz: could not make {name} ({type(exc).__name__}: {exc}); its cases are skipped")
    steps = {"via": [*facevis, "compress", str(data / TRC), "--out", str(base / "compress"), "--no-figures"],
             "solved": [*facevis, "solve", str(data / "digital_speaker"), "--out", str(base / "runs" / "solved")]}
    for name, cmd in steps.items():
        if name not in needs:
            continue
        log(f"fuzz: making the {name} baseline: {shlex.join(cmd[len(facevis) - 1:])}")
        try:
            r = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=timeout)
        except subprocess.TimeoutExpired:
            r = None
        if r is None or r.returncode != 0:
            why = "timed out" if r is None else (r.stderr.strip().splitlines() or ["?"])[-1]
            log(f"fuzz: the {name} baseline failed ({why}); its cases are skipped")
            continue
        if name == "via":
            shutil.copyfile(base / "compress" / "via_points.json", data / VIA)
        have.add(name)
    return have


def tree_changes(before: dict, after: dict) -> list[str]:
    """The paths that differ between two snapshots of one tree (created, deleted or changed)."""
    return sorted(p for p in set(before) | set(after) if before.get(p) != after.get(p))


# --------------------------------------------------------------------------------------------
# Report
# --------------------------------------------------------------------------------------------

def tally(records: list[dict]) -> dict[str, dict[str, int]]:
    """Counts per input kind and outcome."""
    table: dict[str, dict[str, int]] = {}
    for r in records:
        table.setdefault(r["kind"], {}).setdefault(r["outcome"], 0)
        table[r["kind"]][r["outcome"]] += 1
    return table


def format_table(table: dict[str, dict[str, int]], *, rst: bool = False) -> str:
    """The kind x outcome table as aligned text, or as an RST simple table."""
    kinds = [k for k in KINDS if k in table] + sorted(k for k in table if k not in KINDS)
    present = {o for row in table.values() for o in row}
    cols = [o for o in TABLE_ORDER if o in present or o == "clean"]
    header = ["kind", "cases", *cols, "defects"]

    def row_of(name, counts):
        return [name, str(sum(counts.values())), *(str(counts.get(o, "")) for o in cols),
                str(sum(v for o, v in counts.items() if o not in FINE))]

    rows = [row_of(k, table[k]) for k in kinds]
    totals: dict[str, int] = {}
    for k in kinds:
        for o, v in table[k].items():
            totals[o] = totals.get(o, 0) + v
    rows.append(row_of("total", totals))
    widths = [max(len(h), *(len(r[i]) for r in rows)) for i, h in enumerate(header)]

    def line(cells):
        return "  ".join(c.ljust(w) if i == 0 else c.rjust(w) for i, (c, w) in enumerate(zip(cells, widths))).rstrip()

    if rst:
        rule = "  ".join("=" * w for w in widths)
        return "\n".join([rule, line(header), rule, *(line(r) for r in rows), rule])
    rule = "  ".join("-" * w for w in widths)
    return "\n".join([line(header), rule, *(line(r) for r in rows[:-1]), rule, line(rows[-1])])


def format_defects(records: list[dict], per_class: int = 3) -> str:
    """The defects grouped by outcome, with a few example commands each."""
    out = []
    for o in OUTCOMES:
        if o in FINE:
            continue
        rs = [r for r in records if r["outcome"] == o]
        if not rs:
            continue
        out.append(f"{o} ({len(rs)}): {OUTCOME_HELP[o]}")
        for r in rs[:per_class]:
            last = (r["stderr"].strip().splitlines() or [""])[-1][:160]
            out.append(f"  {r['id']}  [{r['kind']}] {r['mutation']}: {r['command']}")
            out.append(f"      -> exit {r['returncode']}; {'; '.join(r['reasons'])[:200]}"
                       + (f"; stderr: {last}" if last else ""))
    return "\n".join(out)


# --------------------------------------------------------------------------------------------
# Main
# --------------------------------------------------------------------------------------------

def parse_args(argv=None) -> argparse.Namespace:
    """The options of the campaign."""
    p = argparse.ArgumentParser(prog="tools/fuzz.py", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--cases", type=int, default=None, metavar="N",
                   help="run the first N cases of the list (default: as many as the budget allows)")
    p.add_argument("--budget", type=float, default=1500, metavar="S",
                   help="stop starting cases after S seconds, set-up included (default 1500: about 25 minutes)")
    p.add_argument("--seed", type=int, default=1998, help="seed of the random damage (default 1998)")
    p.add_argument("--kinds", default=None, metavar="LIST",
                   help=f"comma-separated input kinds (default all: {','.join(KINDS)})")
    p.add_argument("--match", default=None, metavar="REGEX", help="only the cases whose id or mutation matches")
    p.add_argument("--timeout", type=float, default=30, metavar="S",
                   help="timeout of a cheap verb; fit gets 3x, solve 4x, figures 2x, run 0.7x (default 30)")
    p.add_argument("--jobs", type=int, default=2, metavar="N", help="cases run at the same time (default 2)")
    p.add_argument("--report", type=Path, default=None, metavar="FILE.json", help="write the JSON report here")
    p.add_argument("--keep", type=Path, default=None, metavar="DIR",
                   help="keep the sandbox of every defective case here, with case.json and repro.sh")
    p.add_argument("--work", type=Path, default=None, metavar="DIR",
                   help="scratch folder (default: a new temporary folder, removed at the end)")
    p.add_argument("--facevis", default=None, metavar="CMD", help="the facevis command (default: the venv's)")
    p.add_argument("--rst", type=Path, default=None, metavar="FILE", help="also write the table as RST")
    p.add_argument("--list", action="store_true", help="print the cases as JSON lines and exit")
    args = p.parse_args(argv)
    if args.kinds:
        args.kinds = [k.strip() for k in args.kinds.split(",") if k.strip()]
        unknown = set(args.kinds) - set(KINDS)
        if unknown:
            p.error(f"--kinds: unknown kind(s) {', '.join(sorted(unknown))}; choose from {', '.join(KINDS)}")
    return args


def select_cases(args) -> list[Case]:
    """The cases of a campaign from its options."""
    cases = build_cases(args.seed, args.kinds, None if args.match else args.cases)
    if args.match:
        rx = re.compile(args.match)
        cases = [c for c in cases if rx.search(c.id) or rx.search(c.mutation)][:args.cases]
    return cases


def run_campaign(cases: list[Case], ctx: Context, *, jobs: int, deadline: float, keep: Path | None,
                 log=print) -> tuple[list[dict], int]:
    """Run the cases on ``jobs`` workers until done or ``deadline`` (monotonic); returns (records, not started)."""
    records: dict[str, dict] = {}
    order = {c.id: i for i, c in enumerate(cases)}
    todo = iter(cases)
    started = 0
    t0 = time.monotonic()
    with concurrent.futures.ThreadPoolExecutor(max_workers=jobs) as pool:
        pending: set = set()

        def submit() -> None:
            nonlocal started
            if ctx.stop.is_set() or time.monotonic() > deadline:
                return
            case = next(todo, None)
            if case is not None:
                started += 1
                pending.add(pool.submit(execute, case, ctx, keep))

        for _ in range(jobs):
            submit()
        while pending:
            done, pending = concurrent.futures.wait(pending, return_when=concurrent.futures.FIRST_COMPLETED)
            for f in done:
                r = f.result()
                records[r["id"]] = r
                el = int(time.monotonic() - t0)
                log(f"[{len(records):4d}/{len(cases)} {el // 60:3d}:{el % 60:02d}] {r['id']:<14} {r['verb']:<16} "
                    f"{r['outcome']:<14} {r['duration_s']:6.1f} s  {r['mutation'][:60]}")
                submit()
    return sorted(records.values(), key=lambda r: order[r["id"]]), len(cases) - started


def main(argv=None) -> int:
    """Run the campaign; exit status 0 (the table tells the defects), 2 for bad options, 3 if facevis is broken."""
    args = parse_args(argv)
    cases = select_cases(args)
    if args.list:
        for c in cases:
            print(json.dumps(c.to_json()))
        return 0
    t_start = time.monotonic()
    deadline = t_start + args.budget
    work = args.work or Path(tempfile.mkdtemp(prefix="facevis-fuzz-"))
    work.mkdir(parents=True, exist_ok=True)
    facevis = _facevis_command(args.facevis)
    needs = {n for c in cases for n in c.needs}
    sample_before = snapshot(SAMPLE)
    print(f"fuzz: {len(cases)} cases (seed {args.seed}), {args.jobs} jobs, budget {args.budget:g} s, work {work}")
    ctx = Context(work=work, base=work / "base", facevis=facevis, timeout=args.timeout, ro_mode=_ro_mode(),
                  have=set())
    try:
        ctx.have = setup_base(work, facevis, needs)
        if ctx.ro_mode == "none":
            print("fuzz: cannot make a folder read-only here; the read-only cases are skipped")
            cases = [c for c in cases if not (c.pre or "").startswith("ro")]
        print(f"fuzz: set-up done in {time.monotonic() - t_start:.0f} s (read-only folders: {ctx.ro_mode})")

        def on_signal(signum, frame):  # noqa: ARG001
            ctx.stop.set()
            with ctx.lock:
                for p in list(ctx.procs):
                    with contextlib.suppress(ProcessLookupError):
                        os.killpg(p.pid, signal.SIGTERM)

        previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
        try:
            records, not_run = run_campaign(cases, ctx, jobs=args.jobs, deadline=deadline, keep=args.keep)
        finally:
            for s, handler in previous.items():
                signal.signal(s, handler)
    finally:
        if args.work is None:
            _rmtree(work)
    sample_changed = tree_changes(sample_before, snapshot(SAMPLE))
    table = tally(records)
    print()
    print(format_table(table))
    print()
    print(format_defects(records))
    if not_run:
        print(f"\nfuzz: {not_run} case(s) not run (budget or interrupted)")
    if sample_changed:
        print(f"\nfuzz: WARNING: sample_data changed during the campaign (the cases work on copies, so another "
              f"process did it?): {', '.join(sample_changed[:8])}" + (" ..." if len(sample_changed) > 8 else ""))
    meta = {"date": datetime.date.today().isoformat(), "seed": args.seed, "jobs": args.jobs, "budget_s": args.budget,
            "timeout_s": args.timeout, "kinds": args.kinds, "cases_listed": len(cases), "cases_run": len(records),
            "not_run": not_run, "duration_s": round(time.monotonic() - t_start, 1), "facevis": facevis,
            "git": _git_rev(), "ro_mode": ctx.ro_mode, "sample_data_changed": sample_changed,
            "outcomes": OUTCOME_HELP}
    if args.report:
        args.report.parent.mkdir(parents=True, exist_ok=True)
        args.report.write_text(json.dumps({"meta": meta, "table": table, "cases": records}, indent=1) + "\n")
        print(f"fuzz: report written to {args.report}")
    if args.rst:
        args.rst.parent.mkdir(parents=True, exist_ok=True)
        args.rst.write_text(format_table(table, rst=True) + "\n")
    return 0


def _git_rev() -> str | None:
    try:
        r = subprocess.run(["git", "-C", str(ROOT), "describe", "--always", "--dirty"], capture_output=True, text=True,
                           timeout=10)
        return r.stdout.strip() or None
    except (OSError, subprocess.TimeoutExpired):
        return None


if __name__ == "__main__":
    sys.exit(main())
