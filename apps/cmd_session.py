"""``facevis session``: inspect a session manifest."""

from __future__ import annotations

import json
from pathlib import Path

from ._common import add_subverbs


def register(subparsers) -> None:
    sub = add_subverbs(subparsers, "session", help="inspect a session (session.toml)",
                                   description="Inspect a session: its manifest and the files it names.")
    info = sub.add_parser("info", help="print the session's shapes, scans, markers, audio and video",
                          description="Read and validate a session manifest and every file it names, as a run "
                                      "would before its first stage (scans, marks against the generic mesh, markers "
                                      "and their names, audio samples, the video covering the recording, the "
                                      "camera's size), and summarize it: the basis scans (grid, valid samples), the "
                                      "markers (names, rate, frames), audio and video. A problem exits with status "
                                      "2 and one line naming its file.")
    info.add_argument("session", type=Path, metavar="SESSION", help="a session folder or its session.toml")
    info.add_argument("--json", action="store_true", help="print one JSON object instead of text")
    info.set_defaults(func=run_info)


def describe(session) -> dict:
    """The manifest summary plus facts read from the files, every input checked as a run would check it."""
    from facevis.pipeline.validate import check_session, session_stages

    return check_session(session, stages=session_stages(session))


def format_text(d: dict) -> str:
    lines = [f"session {d['name']}: {d['speaker']}", f"  root      {d['root']}"]
    if d["sentence"]:
        lines.append(f"  sentence  \"{d['sentence']}\"")
    lines.append(f"  scans     {len(d['scans'])}: " + ", ".join(d["shapes"]))
    for name, s in d["scans"].items():
        lines.append(f"    {name:<8} {s['file']:<24} {s.get('nlg', '?')} x {s.get('nlt', '?')}, "
                     f"{s.get('n_valid', 0):,} valid ({100 * s.get('void_fraction', 0):.0f} % void), "
                     f"r {s.get('r_min_mm', 0):.1f}-{s.get('r_max_mm', 0):.1f} mm, marks: {s['marks'] or 'none'}")
    m = d["markers"]
    if m["file"]:
        excluded = ", ".join(m["registration_exclude"]) or "none"
        lines.append(f"  markers   {m['file']}: {m.get('n_markers', '?')} markers ({len(m['face'])} face, "
                     f"{len(m['head'])} head), {m.get('n_frames', '?')} frames at {m.get('rate_hz', 0):g} Hz "
                     f"({m.get('duration_s', 0):.2f} s); registration excludes {excluded}")
        lips = " / ".join(m.get("lips", [])) or "not named"
        lines.append(f"  lab       up {_direction(m['up'])}, face looks {_direction(m['front'])}; lip markers {lips}")
    a = d["audio"]
    if a["file"]:
        lines.append(f"  audio     {a['file']}: {a.get('rate_hz', 0):g} Hz, {a.get('duration_s', 0):.2f} s, "
                     f"starts at {a['start_time_s']:+.3f} s")
    v = d["video"]
    if v["file"]:
        lines.append(f"  video     {v['file']}: {v.get('width')} x {v.get('height')}, {v.get('fps', 0):g} fps, "
                     f"{v.get('n_frames')} frames ({v.get('duration_s', 0):.2f} s), first frame at "
                     f"{v['start_time_s']:+.3f} s, camera {v['camera'] or 'none'}")
    if d["generic"]["mesh"]:
        lines.append(f"  generic   {d['generic']['mesh']} ({d['generic']['contours']})")
    phonemes = d.get("annotations", {}).get("phonemes")
    if phonemes:
        lines.append(f"  phonemes  {phonemes}")
    if d["truth"] or d.get("truth_scan_markers") or d.get("truth_surface"):
        parts = [f"{d['truth']}/" if d["truth"] else None,
                 f"scan markers {d['truth_scan_markers']}" if d.get("truth_scan_markers") else None,
                 f"reference surface from {d['truth_surface']}" if d.get("truth_surface") else None]
        lines.append("  truth     " + ", ".join(p for p in parts if p))
    return "\n".join(lines)


def _direction(v) -> str:
    """A lab direction as text: ``+z`` for an axis, else its three components; "not given" for None."""
    if v is None:
        return "not given (the views use the face's own frame)"
    for i, axis in enumerate("xyz"):
        for sign in (1, -1):
            if all(abs(c - (sign if j == i else 0)) < 1e-9 for j, c in enumerate(v)):
                return f"{'+' if sign > 0 else '-'}{axis}"
    return "(" + ", ".join(f"{c:.3f}" for c in v) + ")"


def run_info(args) -> int:
    from facevis.io.session import load_session

    d = describe(load_session(args.session))
    print(json.dumps(d, indent=2) if args.json else format_text(d))
    return 0
