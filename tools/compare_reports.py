"""Compare the numbers of a run's report.json with a stored reference (docs: architecture).

    python tools/compare_reports.py out/demo/report.json [--reference tests/data/demo_report_before_redesign.json]

Every number of the report (timings aside) is compared by its JSON path; the tool prints how many
were compared, the largest difference, and every path that is missing, new or differs by more than
``--tol`` (absolute, and relative to the reference value; default 1e-9).  Exit status 1 when any does.
"""

from __future__ import annotations

import argparse
import fnmatch
import json
import math
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
REFERENCE = ROOT / "tests" / "data" / "demo_report_before_redesign.json"
IGNORED = ("/timing", "/facevis_version")


def report_numbers(report) -> dict[str, float]:
    """Every number of a report by its JSON path (``/solve/marker_rms_mm``), timings left out."""
    out: dict[str, float] = {}

    def walk(x, path):
        if isinstance(x, dict):
            for k, v in x.items():
                walk(v, f"{path}/{k}")
        elif isinstance(x, list):
            for i, v in enumerate(x):
                walk(v, f"{path}/{i}")
        elif isinstance(x, int | float) and not isinstance(x, bool) and not path.startswith(IGNORED):
            out[path] = float(x)

    walk(report, "")
    return out


#: Keys renamed since the reference was stored: (part of a path now, the same part then).
RENAMED = (("/crosscheck/libigl/", "/crosscheck/vtk/"),)   # the fit report's main distance is libigl's (issue 13)


def compare(reference: dict[str, float], numbers: dict[str, float], tol: float = 1e-9, *,
            allow_new: tuple[str, ...] = (), renamed: tuple[tuple[str, str], ...] = RENAMED) -> dict:
    """The comparison of two path -> number maps: counts, the largest difference and what fails.

    Paths that start with one of ``allow_new`` may be new (numbers that later work added to the report);
    a prefix may hold ``*`` wildcards (``/fit/scans/*/low_confidence/``).
    ``renamed``: ``(now, then)`` parts of paths, so a renamed key compares with its old name.
    """
    for now, then in renamed:
        numbers = {p.replace(now, then): v for p, v in numbers.items()}
    def allowed(p):
        return any(fnmatch.fnmatchcase(p, prefix + "*") for prefix in allow_new)

    common = sorted(set(reference) & set(numbers))
    worst, worst_path, bad = 0.0, None, []
    for p in common:
        a, b = reference[p], numbers[p]
        if math.isnan(a) and math.isnan(b):
            continue
        d = abs(a - b)
        if not math.isfinite(d) and a != b:
            d = math.inf
        elif a == b:
            d = 0.0
        if d > worst:
            worst, worst_path = d, p
        if d > tol * max(1.0, abs(a)):
            bad.append((p, a, b))
    return {"compared": len(common), "max_abs_difference": worst, "max_at": worst_path,
            "missing": sorted(set(reference) - set(numbers)),
            "new": sorted(p for p in set(numbers) - set(reference) if not allowed(p)),
            "allowed_new": sorted(p for p in set(numbers) - set(reference) if allowed(p)),
            "differ": bad, "tolerance": tol}


def main(argv=None) -> int:
    """Compare a report with the reference; exit status 1 when any number differs, is missing or is new."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("report", type=Path, help="a run's report.json")
    ap.add_argument("--reference", type=Path, default=REFERENCE, help="stored numbers (default: %(default)s)")
    ap.add_argument("--tol", type=float, default=1e-9, help="absolute and relative tolerance (default: 1e-9)")
    ap.add_argument("--allow-new", action="append", default=[], metavar="PREFIX",
                    help="numbers under this JSON path may be new (repeatable), e.g. /outputs/animation/view")
    args = ap.parse_args(argv)
    ref = json.loads(args.reference.read_text())
    res = compare(ref["numbers"], report_numbers(json.loads(args.report.read_text())), args.tol,
                  allow_new=tuple(args.allow_new))
    print(f"reference: {args.reference.name} (commit {ref.get('commit', '?')}, {ref.get('command', '')})")
    print(f"compared {res['compared']} numbers: largest difference {res['max_abs_difference']:.3g}"
          + (f" at {res['max_at']}" if res["max_at"] else ""))
    for p in res["missing"]:
        print(f"missing: {p}")
    for p in res["new"]:
        print(f"new: {p}")
    if res["allowed_new"]:
        print(f"{len(res['allowed_new'])} new numbers under {', '.join(args.allow_new)} (allowed)")
    for p, a, b in res["differ"]:
        print(f"differs: {p}: {a!r} -> {b!r}")
    ok = not (res["missing"] or res["new"] or res["differ"])
    print("same numbers" if ok else "the numbers changed")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
