"""The facevis marker CSV: a ``time_s`` column, then ``<name>_x,<name>_y,<name>_z`` per marker, in mm.

One header line, then one row a frame; an empty field is a missing sample.  The frame rate is
not stored: it is read from the times, which must be evenly spaced (:data:`CSV_RATE_TOLERANCE`),
so a file holds at least two frames.  Described in ``docs/formats/markers.rst``;
:func:`facevis.io.markers.read_markers` and :func:`~facevis.io.markers.write_markers` choose this
module for ``.csv``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from facevis.errors import FileFormatError, InputError
from facevis.io.markers.core import (
    MAX_ABS_TIME_S,
    MAX_MARKERS,
    MAX_SAMPLES,
    WRITE_DECIMALS,
    MarkerData,
    check_extent,
    check_rate,
    check_time,
)
from facevis.io.markers.text import NumericTable, check_coordinates, check_last_line_end, format_rows, read_text

__all__ = ["CSV_RATE_TOLERANCE", "read_csv", "write_csv"]

#: Relative tolerance on the frame spacing of a CSV file.
CSV_RATE_TOLERANCE = 1e-6


def read_csv(path: Path) -> MarkerData:
    """Read a facevis marker CSV; the frame rate comes from the ``time_s`` column (:data:`CSV_RATE_TOLERANCE`).

    Returns
    -------
    MarkerData
        In mm (the format's only unit); the start time is the first ``time_s``.

    Raises
    ------
    FileFormatError
        A first column other than ``time_s``, columns not in ``<name>_x,<name>_y,<name>_z``
        triples, fewer than two frames, times that do not increase evenly, a row of another
        width, a non-numeric field (by line and column), or a number outside the bounds of
        :mod:`facevis.io.markers.core`.
    """
    text = read_text(path)
    lines = text.splitlines()
    header = [h.strip() for h in lines[0].split(",")]
    if header[0] != "time_s":
        raise FileFormatError(path, f"not a facevis marker CSV: the first column is {header[0][:40]!r}, "
                                    "expected 'time_s'")
    cols = header[1:]
    if not cols or len(cols) % 3:
        raise FileFormatError(path, f"the CSV header has {len(cols)} columns after time_s, expected 3 per marker "
                                    "(<name>_x,<name>_y,<name>_z)")
    names = []
    for k in range(0, len(cols), 3):
        triple = cols[k:k + 3]
        name = triple[0][:-2]
        if not name or [c[-2:] for c in triple] != ["_x", "_y", "_z"] or {c[:-2] for c in triple} != {name}:
            raise FileFormatError(path, f"CSV columns {k + 2}-{k + 4} are {','.join(triple)[:120]}; expected "
                                        "<name>_x,<name>_y,<name>_z")
        names.append(name)
    if len(set(names)) != len(names):
        dupes = sorted({n for n in names if names.count(n) > 1})
        raise FileFormatError(path, f"repeated marker names in the CSV header: {', '.join(dupes)}")
    if len(names) > MAX_MARKERS:
        raise FileFormatError(path, f"the CSV header names {len(names)} markers; expected at most {MAX_MARKERS}")

    data_lines = [(number, line) for number, line in enumerate(lines[1:], start=2) if line.strip()]
    if not data_lines:
        raise FileFormatError(path, "the CSV file holds zero frames")
    if len(data_lines) < 2:
        raise FileFormatError(path, "the CSV file holds one frame; at least two are needed to infer the rate")
    if len(data_lines) * len(names) > MAX_SAMPLES:
        raise FileFormatError(path, f"the CSV file holds {len(data_lines)} frames of {len(names)} markers; "
                                    f"expected at most {MAX_SAMPLES:.3g} samples")
    check_last_line_end(path, text, data_lines[-1][0], len(lines))
    width = len(header)
    table = NumericTable(width, path)
    for number, line in data_lines:
        row = line.split(",")
        if len(row) != width:
            raise FileFormatError(path, f"line {number} has {len(row)} fields, the header has {width}")
        table.add(number, row)
    values = table.array()
    line_numbers = table.line_numbers
    times = values[:, 0]
    missing = np.flatnonzero(np.isnan(times))
    if missing.size:
        raise FileFormatError(path, f"line {line_numbers[missing[0]]}: time_s is missing")
    bad = np.flatnonzero(~(np.abs(times) <= MAX_ABS_TIME_S))
    if bad.size:
        check_time(path, float(times[bad[0]]), f"line {line_numbers[bad[0]]}, column 1 (time_s)")
    rate = _infer_rate(times, path, line_numbers)
    check_extent(path, len(times), len(names), rate, "the CSV file holds")
    coords = values[:, 1:]
    check_coordinates(path, coords, 1.0, "mm", line_numbers, first_col=2)
    positions = coords.reshape(-1, len(names), 3)
    try:
        return MarkerData(positions, tuple(names), rate, start_time_s=float(times[0]), units="mm", source=str(path))
    except InputError as exc:
        raise FileFormatError(path, str(exc)) from None


def _infer_rate(times: np.ndarray, path: Path, line_numbers: list[int]) -> float:
    """Rate of uniformly spaced times, ``(n - 1) / (t[-1] - t[0])`` rounded to 9 significant digits.

    The times are finite and within +-:data:`MAX_ABS_TIME_S`, so no difference overflows.
    """
    dt = np.diff(times)
    if (dt <= 0).any():
        k = int(np.flatnonzero(dt <= 0)[0])
        raise FileFormatError(path, f"line {line_numbers[k + 1]}: time_s {float(times[k + 1])!r} does not increase "
                                    f"(previous {float(times[k])!r})")
    mean = float(times[-1] - times[0]) / (len(times) - 1)
    check_rate(path, 1.0 / mean, f"the frame rate implied by time_s (mean step {mean!r} s)")
    dev = np.abs(dt - mean)
    k = int(np.argmax(dev))
    if dev[k] > CSV_RATE_TOLERANCE * mean:
        raise FileFormatError(path, f"time_s is not uniformly spaced: step {float(dt[k])!r} s at line "
                                    f"{line_numbers[k + 1]} against the mean {mean!r} s; expected a constant "
                                    f"rate within {CSV_RATE_TOLERANCE:g} relative (write times with enough digits)")
    return float(f"{1.0 / mean:.9g}")


def write_csv(data: MarkerData, tmp: Path, units: str, target: Path) -> None:
    """Write ``data`` as a facevis CSV at ``tmp``, the temporary file of ``target`` (named in messages).

    Always mm (``units`` is ``'mm'``: :func:`facevis.io.markers.write_markers` refuses others, checks
    ``data`` against the bounds and makes the write atomic); times with 12 decimals, so the rate
    reads back within :data:`CSV_RATE_TOLERANCE`.

    Raises
    ------
    InputError
        Fewer than two frames (the rate could not be read back), or a marker name with a comma or
        a quote.
    """
    if data.n_frames < 2:
        raise InputError(f"{target}: a facevis CSV needs at least two frames to carry the rate "
                         f"({data.n_frames} given); use TRC or C3D")
    bad = [n for n in data.names if "," in n or '"' in n]
    if bad:
        raise InputError(f"{target}: marker names with commas or quotes cannot go to CSV: {', '.join(bad)}")
    header = ",".join(["time_s"] + [f"{n}_{axis}" for n in data.names for axis in "xyz"])
    values = data.positions.reshape(data.n_frames, 3 * data.n_markers)
    body = format_rows(data.times[:, None], values, head="%.12f", decimals=WRITE_DECIMALS["mm"], sep=",")
    tmp.write_text(header + "\n" + body, encoding="utf-8", newline="\n")
