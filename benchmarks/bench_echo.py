"""Benchmark: reading a 512 x 512 Cyberware echo file (Fran).

Times :func:`facevis.io.echo.read_echo` beside a naive reader that unpacks one
sample at a time with ``struct.unpack`` in pure Python, in the same run, and
prints the medians in milliseconds with the target (under 10 ms).

Run it as ``python benchmarks/bench_echo.py``; ``benchmarks/run.py`` calls
:func:`main`.
"""

from __future__ import annotations

import statistics
import struct
import sys
import time
from pathlib import Path

import numpy as np

from facevis.io.echo import parse_echo_header, read_echo

REPO = Path(__file__).resolve().parents[1]
FRAN = REPO / "sample_data" / "fran" / "fran_cut.echo"
TARGET_MS = 10.0


def naive_read(path: Path) -> list[list[float]]:
    """Per-sample pure-Python reader: one ``struct.unpack`` per radius value."""
    data = path.read_bytes()
    header, offset = parse_echo_header(data, path)
    nlg, nlt, rshift = int(header["NLG"]), int(header["NLT"]), int(header["RSHIFT"])
    grid = []
    for lg in range(nlg):
        row = []
        for lt in range(nlt):
            (value,) = struct.unpack(">h", data[offset + 2 * (lg * nlt + lt): offset + 2 * (lg * nlt + lt) + 2])
            row.append(float("nan") if value == -32768 else (value << rshift) / 1000.0)
        grid.append(row)
    return grid


def _median_ms(func, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        func()
        times.append(time.perf_counter() - t0)
    return 1000.0 * statistics.median(times)


def main(path: str | Path | None = None, *, repeats: int = 30, naive_repeats: int = 3) -> dict:
    """Run the benchmark, print the result, and return it as a dict (times in ms)."""
    path = Path(path) if path is not None else FRAN
    scan = read_echo(path)                     # warm up (imports, page cache)
    if not np.array_equal(np.array(naive_read(path)), scan.radius, equal_nan=True):
        raise AssertionError("the naive reader and read_echo disagree")
    fast = _median_ms(lambda: read_echo(path), repeats)
    naive = _median_ms(lambda: naive_read(path), naive_repeats)
    result = {"benchmark": "read_echo", "file": str(path), "grid": f"{scan.nlg} x {scan.nlt}",
              "read_echo_ms": fast, "naive_ms": naive, "speedup": naive / fast, "target_ms": TARGET_MS,
              "ok": fast < TARGET_MS}
    print(f"read_echo {path.name} ({result['grid']}): {fast:.2f} ms median of {repeats}  "
          f"| naive struct.unpack per sample: {naive:.1f} ms median of {naive_repeats}  "
          f"| {result['speedup']:.0f}x faster  | target < {TARGET_MS:.0f} ms: {'ok' if result['ok'] else 'MISSED'}")
    return result


if __name__ == "__main__":
    sys.exit(0 if main(*sys.argv[1:2])["ok"] else 1)
