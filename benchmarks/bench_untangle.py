"""Benchmark: the foldover-free untangler where it has work (issue 13).

(a) Every digital-speaker variant's scans: each is fitted with the session's
    generic mesh (adapted to its markers where the fit adapts it,
    :func:`facevis.fit.adapt.session_generic`); per scan the triangles the
    Beier-Neely warp flips before untangling, the L-BFGS iterations (the
    fitted mesh's field data ``untangle_iterations``), the untangler's time
    and the whole fit's.  The variants are built with ``facevis sample build
    --no-video`` into a temporary folder (the default is the shipped
    ``sample_data/digital_speaker``); the benchmark goes through the command
    line because only it may import :mod:`facevis.speaker`.
(b) The random consistent warps toward real proportions of
    ``tools/fold_free_fraction.py`` (its :class:`RealProportionsWarp`, drawn as
    its :func:`measure` draws them, same seed): every fit that needed
    untangling, its untangler's time (worst, median) beside the old
    neighbour-averaging relaxation's (``relax_before``, the baseline) on the
    very same warped nodes, and how many each leaves folded.
(c) :func:`facevis.fit.adapt.adapt_generic`: the markers24 variant's
    adaptation (24 markers of other names from the first scan's marks) and a
    ``replace=True`` adaptation of the default.

The untangler's L-BFGS-B (scipy >= 1.15) calls OpenBLAS, whose threads cost
far more than the solve on a loaded 2-core machine (scipy issues 22438,
23191).  Unless ``OPENBLAS_NUM_THREADS=1`` is set already, parts (a) and (b)
are repeated in a child process with it set, in the same run.

Run as ``python benchmarks/bench_untangle.py [--warps N] [--variants DIR]
[--parts abc] [--no-child]`` (``DIR``: reuse variants built there, build
missing ones there and keep them).
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import re
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from facevis.errors import InputError
from facevis.fit import filters
from facevis.fit.adapt import adapt_generic, session_generic
from facevis.fit.marks import read_marks
from facevis.fit.morph import FoldError, flipped_triangles
from facevis.fit.stage import fit_generic_mesh
from facevis.io.session import load_session

__all__ = ["main"]

REPO = Path(__file__).resolve().parents[1]
SESSION = REPO / "sample_data" / "digital_speaker"
#: Random warps of part (b) (tools/fold_free_fraction.py draws 40 by default; fewer keep the run short).
N_WARPS = 40
SEED = 13
#: Fits per scan in part (a) (their median; the first call of a process also imports scipy.optimize).
REPEATS = 3


def _tool():
    spec = importlib.util.spec_from_file_location("fold_free_fraction", REPO / "tools" / "fold_free_fraction.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _facevis() -> list[str]:
    exe = Path(sys.executable).with_name("facevis")
    return [str(exe)] if exe.exists() else [sys.executable, "-m", "facevis_apps"]


def variant_names() -> list[str]:
    """The variant names, from ``facevis sample build --help`` (its epilog lists them)."""
    text = subprocess.run([*_facevis(), "sample", "build", "--help"], check=True, capture_output=True,
                          text=True).stdout
    names = re.findall(r"^  ([a-z0-9][a-z0-9-]*) {2,}\S", text.split("variants (", 1)[-1], flags=re.M)
    if "default" not in names:
        raise RuntimeError(f"no variant list in `facevis sample build --help`:\n{text}")
    return names


def build_variant(name: str, folder: Path) -> tuple[Path, float]:
    """The variant's session folder (built with the command line unless there already) and the build's seconds."""
    if name == "default":
        return SESSION, 0.0
    out = folder / name
    if (out / "session.toml").exists():
        return out, 0.0
    t0 = time.perf_counter()
    env = dict(os.environ, VTK_DEFAULT_OPENGL_WINDOW=os.environ.get("VTK_DEFAULT_OPENGL_WINDOW",
                                                                     "vtkEGLRenderWindow"))
    subprocess.run([*_facevis(), "sample", "build", "--variant", name, "--no-video", "--out", str(out)],
                   check=True, capture_output=True, text=True, env=env)
    return out, time.perf_counter() - t0


@contextmanager
def recording_untangle(log: list):
    """Let the fit's untangler append ``{flipped, seconds, iterations, ok, args}`` for every call to ``log``."""
    real = filters.untangle

    def timed(points, triangles, fixed, *, reference=None, **kw):
        entry = {"flipped": int(flipped_triangles(points, triangles).sum()), "ok": False,
                 "args": (np.array(points), np.asarray(triangles), np.array(fixed), np.array(reference))}
        log.append(entry)
        t0 = time.perf_counter()
        try:
            out, it = real(points, triangles, fixed, reference=reference, **kw)
        finally:
            entry["seconds"] = time.perf_counter() - t0
        entry["ok"], entry["iterations"] = True, it
        return out, it

    filters.untangle = timed
    try:
        yield
    finally:
        filters.untangle = real


def _plane_fit(generic, marks) -> int:
    """The feature morph in the plane alone (what the fit untangles); its ``untangle_iterations``."""
    import pyvista as pv

    morph = filters.FeatureMorphFilter()
    morph.SetInputDataObject(0, generic.mesh)
    morph.SetContours(generic.contours)
    morph.SetMarks(marks)
    morph.update()
    return int(pv.wrap(morph.GetOutputDataObject(0)).field_data["untangle_iterations"][0])


def bench_variants(folder: Path) -> tuple[list[dict], float]:
    """Part (a): one row per variant and scan; and the seconds spent building."""
    rows, build_s = [], 0.0
    for name in variant_names():
        root, seconds = build_variant(name, folder)
        build_s += seconds
        session = load_session(root)
        generic, adaptation = session_generic(session)
        for scan_name in session.shapes:
            scan = session.read_scan(scan_name)
            marks = read_marks(session.scans[scan_name].marks)
            log: list = []
            fit_s, iterations, error = [], -1, ""
            with recording_untangle(log):
                for _ in range(REPEATS):
                    t0 = time.perf_counter()
                    try:
                        fitted = fit_generic_mesh(scan, marks, generic=generic)
                        iterations = int(fitted.field_data["untangle_iterations"][0])
                    except InputError as exc:
                        error = str(exc).splitlines()[0]
                    fit_s.append(time.perf_counter() - t0)
            rows.append({"variant": name, "scan": scan_name, "nodes": generic.mesh.n_points,
                         "adapted": adaptation is not None, "flipped": log[0]["flipped"] if log else 0,
                         "iterations": iterations, "error": error,
                         "untangle_s": statistics.median(e["seconds"] for e in log) if log else 0.0,
                         "fit_s": statistics.median(fit_s)})
    return rows, build_s


def _median_s(f, repeats):
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        f()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def bench_warps(n_warps: int, seed: int = SEED) -> dict:
    """Part (b): the untangler and the old relaxation on the same folded warps (see the module docstring)."""
    fff = _tool()
    generic, marks, warps = fff.draw_warps(SESSION, n_warps=n_warps, seed=seed)   # as fold_free_fraction.measure
    log: list = []
    refused = 0
    t0 = time.perf_counter()
    with recording_untangle(log):
        for w in warps:
            for m in marks.values():
                try:
                    _plane_fit(generic, fff.warp_marks(m, w))
                except InputError:
                    refused += 1
    sweep_s = time.perf_counter() - t0
    folded = [e for e in log if e["flipped"] > 0]
    now, before = [], []
    for e in folded:
        X, tri, fixed, ref = e["args"]
        for func, out in ((filters.untangle, now), (fff.relax_before, before)):
            t1 = time.perf_counter()
            try:
                Y, it = func(X, tri, fixed, reference=ref)
                left = int(flipped_triangles(Y, tri).sum())
            except FoldError as exc:
                it, left = -1, int(exc.triangles.size)
            out.append({"seconds": time.perf_counter() - t1, "left": left, "iterations": it})
    return {"warps": n_warps, "fits": len(warps) * len(marks), "refused": refused, "calls": len(log),
            "folded": folded, "now": now, "before": before, "sweep_s": sweep_s}


def _adapt_row(label, session, replace):
    from facevis.fit.generic import read_generic

    generic = read_generic(session.generic_mesh, session.generic_contours)
    first = session.shapes[0]
    marks = read_marks(session.scans[first].marks)
    face = list(session.face_markers)
    out = {}

    def run():
        out["mesh"], out["report"] = adapt_generic(generic, marks, face, replace=replace, reference_scan=first)

    seconds = _median_s(run, 3)
    rep = out["report"]
    return {"what": label, "nodes": f"{generic.mesh.n_points} -> {out['mesh'].mesh.n_points}", "seconds": seconds,
            "added": len(rep.added), "inserted": len(rep.inserted), "split": rep.split_edges}


def _table(header, rows):
    widths = [max(len(str(h)), *(len(str(r[i])) for r in rows)) for i, h in enumerate(header)]
    line = "  ".join(f"{h:>{w}}" for h, w in zip(header, widths))
    print("   " + line)
    for r in rows:
        print("   " + "  ".join(f"{str(c):>{w}}" for c, w in zip(r, widths)))


def main(argv=None) -> int:
    """Run parts (a), (b) and (c) and print their tables (see the module docstring)."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--warps", type=int, default=N_WARPS, help="random warps of part (b) (default %(default)s)")
    ap.add_argument("--variants", type=Path, default=None, metavar="DIR",
                    help="folder to build the variants in and keep them (default: a temporary one, removed)")
    ap.add_argument("--parts", default="abc", help="which parts to run (default %(default)s)")
    ap.add_argument("--no-child", action="store_true",
                    help="do not repeat parts (a) and (b) in a child process with OPENBLAS_NUM_THREADS=1")
    args = ap.parse_args([] if argv is None and __name__ != "__main__" else argv)
    t_all = time.perf_counter()
    folder = args.variants or Path(tempfile.mkdtemp(prefix="facevis-bench-untangle-"))
    try:
        folder.mkdir(parents=True, exist_ok=True)
        _run(args, folder, t_all)
    finally:
        if args.variants is None:
            shutil.rmtree(folder, ignore_errors=True)
    return 0


def _conditions() -> str:
    load = ", ".join(f"{x:.1f}" for x in os.getloadavg())
    return (f"[{os.cpu_count()} cores, load average {load}; OPENBLAS_NUM_THREADS="
            f"{os.environ.get('OPENBLAS_NUM_THREADS', 'unset')} (the untangler's L-BFGS-B calls OpenBLAS)]")


def _run(args, folder: Path, t_all: float) -> None:
    print(_conditions())
    build_s = 0.0
    if "a" in args.parts:
        build_s = _part_a(folder)
    if "b" in args.parts:
        _part_b(args.warps)
    if "c" in args.parts:
        _part_c(folder)
    if not args.no_child and os.environ.get("OPENBLAS_NUM_THREADS") != "1" and set("ab") & set(args.parts):
        # the same in a process whose OpenBLAS runs one thread (it reads the variable when it loads)
        env = dict(os.environ, OPENBLAS_NUM_THREADS="1")
        child = subprocess.run([sys.executable, __file__, "--variants", str(folder), "--warps", str(args.warps),
                                "--parts", "".join(p for p in "ab" if p in args.parts), "--no-child"],
                               env=env, capture_output=True, text=True, check=True)
        print("\n(a), (b) again in a child process with OPENBLAS_NUM_THREADS=1:")
        print("\n".join(line for line in child.stdout.splitlines()
                        if not line.startswith(("[", "   (whole"))).rstrip())
    print(f"\n   (whole benchmark {time.perf_counter() - t_all:.0f} s, {build_s:.0f} s of it building variants)")


def _part_a(folder: Path) -> float:
    """Part (a)'s table; the seconds spent building variants."""
    rows, build_s = bench_variants(folder)
    n_var = len({r["variant"] for r in rows})
    print(f"(a) the {len(rows)} scans of the {n_var} digital-speaker variants (variants built in {build_s:.0f} s, "
          "not counted below)")
    by_variant = {}
    for r in rows:
        by_variant.setdefault(r["variant"], []).append(r)
    table = []
    for name, rs in by_variant.items():
        fold = [r for r in rs if r["flipped"] > 0]
        worst = max(rs, key=lambda r: r["untangle_s"])
        table.append((name, rs[0]["nodes"], "yes" if rs[0]["adapted"] else "no", f"{len(fold)}/{len(rs)}",
                      ", ".join(f"{r['scan']} {r['flipped']}" for r in fold) or "-",
                      max(r["iterations"] for r in rs), f"{1000 * worst['untangle_s']:.1f} ({worst['scan']})",
                      f"{1000 * statistics.median(r['fit_s'] for r in rs):.1f}",
                      f"{1000 * max(r['fit_s'] for r in rs):.1f}"))
    _table(["variant", "nodes", "adapted", "scans folding", "flipped before untangling (scan n)", "max iterations",
            "worst untangle ms (scan)", "fit ms median", "fit ms max"], table)
    for r in rows:
        if r["error"]:
            print(f"   fit refused: {r['variant']}/{r['scan']}: {r['error']}")
    worst = max(rows, key=lambda r: r["untangle_s"])
    if worst["flipped"]:
        print(f"   worst: {worst['variant']}/{worst['scan']}: {worst['flipped']} flipped triangles before "
              f"untangling, {worst['iterations']} L-BFGS iterations, untangler {1000 * worst['untangle_s']:.1f} ms, "
              f"whole fit {1000 * worst['fit_s']:.1f} ms (medians of {REPEATS})")
    else:
        print("   no variant's scan folds under the warp: the untangler returns at once (0 iterations)")
    return build_s


def _part_b(n_warps: int) -> None:
    """Part (b)'s table."""
    w = bench_warps(n_warps)
    folded, now, before = w["folded"], w["now"], w["before"]
    print(f"\n(b) {w['warps']} random consistent warps toward real proportions (tools/fold_free_fraction.py, "
          f"seed {SEED}) x 8 scans = {w['fits']} fits in the plane ({w['sweep_s']:.1f} s); "
          f"{len(folded)} needed untangling, {w['refused']} refused")
    if folded:
        flips = [e["flipped"] for e in folded]
        rows_b = []
        for label, res in (("untangle (now)", now), ("relax_before (baseline)", before)):
            secs = [r["seconds"] for r in res]
            its = [r["iterations"] for r in res if r["iterations"] >= 0]
            rows_b.append((label, f"{1000 * statistics.median(secs):.1f}", f"{1000 * max(secs):.1f}",
                           f"{statistics.median(its):.0f} / {max(its)}" if its else "-",
                           f"{sum(r['left'] > 0 for r in res)}/{len(res)}", sum(r["left"] for r in res)))
        _table(["on the same folded warps", "median ms", "worst ms", "iterations median / max",
                "fits left folded", "triangles left flipped"], rows_b)
        k = int(np.argmax([r["seconds"] for r in now]))
        print(f"   flipped before untangling: median {statistics.median(flips):.0f}, max {max(flips)}; the "
              f"untangler's worst: {folded[k]['flipped']} flipped, {now[k]['iterations']} iterations, "
              f"{1000 * now[k]['seconds']:.1f} ms")


def _part_c(folder: Path) -> None:
    """Part (c)'s table (the markers24 row when that variant was built into ``folder``)."""
    m24 = load_session(folder / "markers24") if (folder / "markers24" / "session.toml").exists() else None
    print("\n(c) adapt_generic (median of 3)")
    rows_c = []
    if m24 is not None:
        rows_c.append(_adapt_row("markers24 (other names)", m24, False))
    rows_c.append(_adapt_row("default, replace=True", load_session(SESSION), True))
    _table(["adaptation", "nodes", "markers placed", "inserted", "edges split", "ms"],
           [(r["what"], r["nodes"], r["added"], r["inserted"], r["split"], f"{1000 * r['seconds']:.0f}")
            for r in rows_c])


if __name__ == "__main__":
    sys.exit(main())
