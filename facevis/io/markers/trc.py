"""TRC marker files: the tab-separated text format of Motion Analysis and OpenSim.

Five header lines (``PathFileType``; the keys ``DataRate``, ``CameraRate``, ``NumFrames``,
``NumMarkers``, ``Units``, ...; their values; ``Frame#``, ``Time`` and the marker names; the
``X1 Y1 Z1 ...`` labels), then one row a frame: frame number, time, then x, y, z per marker in
the file's unit, an empty field where a marker is missing.  Described in
``docs/formats/markers.rst``; :func:`facevis.io.markers.read_markers` and
:func:`~facevis.io.markers.write_markers` choose this module for ``.trc``.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from facevis.errors import FileFormatError, InputError
from facevis.io.markers.core import (
    MAX_MARKERS,
    MAX_SAMPLES,
    MM_PER_UNIT,
    WRITE_DECIMALS,
    MarkerData,
    canonical_units,
    check_extent,
    check_rate,
    check_time,
)
from facevis.io.markers.text import NumericTable, check_coordinates, check_last_line_end, format_rows, read_text

__all__ = ["read_trc", "write_trc"]


def read_trc(path: Path) -> MarkerData:
    """Read a TRC file; rows may end early after a marker's Z (writers drop trailing empty fields).

    Returns
    -------
    MarkerData
        Converted from the header's ``Units`` to mm; the rate is ``DataRate`` (else
        ``CameraRate``), the start time the ``Time`` of the first row.

    Raises
    ------
    FileFormatError
        No ``PathFileType`` line, a header with fewer than 5 lines or disagreeing with the rows
        (``NumMarkers``, ``NumFrames``, the names and X/Y/Z labels), repeated names, a row cut
        inside a marker, a non-numeric field (by line and column), or a number outside the
        bounds of :mod:`facevis.io.markers.core`.
    """
    text = read_text(path)
    lines = text.splitlines()
    if not lines[0].startswith("PathFileType"):
        raise FileFormatError(path, "not a TRC file: the first line should start with 'PathFileType'")
    if len(lines) < 5:
        raise FileFormatError(path, f"truncated TRC header: {len(lines)} lines, expected at least 5 "
                                    "(PathFileType, keys, values, marker names, X/Y/Z labels)")
    keys = [k.strip() for k in lines[1].split("\t")]
    values = [v.strip() for v in lines[2].split("\t")]
    if len(keys) == 1:
        keys, values = lines[1].split(), lines[2].split()
    header = dict(zip(keys, values, strict=False))

    def count(key: str, limit: int) -> int:
        text = header.get(key, "")
        if not text:
            raise FileFormatError(path, f"TRC header lacks {key} (line 3)")
        try:
            value = float(text)
        except ValueError:
            value = math.nan
        if not (value.is_integer() and 0 <= value <= limit):
            raise FileFormatError(path, f"TRC header {key} is {text[:40]!r}; expected a whole number from 0 to "
                                        f"{limit}")
        return int(value)

    rate_key = "DataRate" if header.get("DataRate") else "CameraRate"
    rate_text = header.get(rate_key, "")
    if not rate_text:
        raise FileFormatError(path, "TRC header gives neither DataRate nor CameraRate (line 3)")
    try:
        rate = float(rate_text)
    except ValueError:
        raise FileFormatError(path, f"TRC header {rate_key} is {rate_text[:40]!r}, expected a number") from None
    check_rate(path, rate, f"TRC header {rate_key}")
    n_markers = count("NumMarkers", MAX_MARKERS)
    n_frames_header = count("NumFrames", MAX_SAMPLES)
    check_extent(path, n_frames_header, n_markers, rate, "the TRC header declares")
    units_text = header.get("Units", "")
    units = canonical_units(units_text)
    if units is None:
        raise FileFormatError(path, f"unknown TRC units {units_text[:40]!r}; expected mm, cm or m")

    name_fields = lines[3].split("\t")
    if len(name_fields) == 1:
        name_fields = lines[3].split()
    names = [n.strip() for n in name_fields[2:] if n.strip()]
    n_xyz = len([f for f in lines[4].replace("\t", " ").split() if f])
    if len(names) != n_markers:
        raise FileFormatError(path, f"the TRC header declares NumMarkers={n_markers} but line 4 names "
                                    f"{len(names)} markers")
    if n_xyz != 3 * n_markers:
        raise FileFormatError(path, f"the TRC header declares NumMarkers={n_markers} but line 5 has {n_xyz} "
                                    f"coordinate labels, expected {3 * n_markers}")
    if len(set(names)) != len(names):
        dupes = sorted({n for n in names if names.count(n) > 1})
        raise FileFormatError(path, f"repeated marker names in the TRC header: {', '.join(dupes)}")

    data_lines = [(number, line) for number, line in enumerate(lines[5:], start=6) if line.strip()]
    if not data_lines:
        raise FileFormatError(path, "the TRC file holds zero frames")
    if len(data_lines) != n_frames_header:
        raise FileFormatError(path, f"the TRC header declares NumFrames={n_frames_header} but the file has "
                                    f"{len(data_lines)} data rows")
    check_last_line_end(path, text, data_lines[-1][0], len(lines))
    width = 2 + 3 * n_markers
    table = NumericTable(width, path)
    widest = 0
    for number, line in data_lines:
        row = line.split("\t") if "\t" in line else line.split()
        while len(row) > width and not row[-1].strip():
            row.pop()
        if len(row) > width:
            raise FileFormatError(path, f"line {number} has {len(row)} columns, but the TRC header declares "
                                        f"{n_markers} markers ({width} columns)")
        widest = max(widest, len(row))
        if len(row) < width:
            _check_short_trc_row(path, row, width, names, number)
        table.add(number, row + [""] * (width - len(row)))
    if widest < width:
        raise FileFormatError(path, f"the TRC header declares {n_markers} markers but the data rows hold at most "
                                    f"{(widest - 2) // 3} ({widest} columns, expected {width})")
    values_ = table.array()
    line_numbers = table.line_numbers
    start = float(values_[0, 1])
    if math.isnan(start):
        raise FileFormatError(path, f"line {line_numbers[0]}: the Time of the first frame is missing")
    check_time(path, start, f"line {line_numbers[0]}, column 2 (the Time of the first frame)")
    coords = values_[:, 2:]
    check_coordinates(path, coords, MM_PER_UNIT[units], units, line_numbers, first_col=3)
    positions = coords.reshape(-1, n_markers, 3) * MM_PER_UNIT[units]
    try:
        return MarkerData(positions, tuple(names), rate, start_time_s=start, units=units, source=str(path))
    except InputError as exc:
        raise FileFormatError(path, str(exc)) from None


def _check_short_trc_row(path: Path, row: list[str], width: int, names: list[str], number: int) -> None:
    """A data row with fewer columns than the header may only have dropped whole markers at its end.

    Writers that drop trailing empty fields end a row after a marker's Z; a row that stops inside a
    marker's coordinates was cut.
    """
    k = len(row)
    while k > 2 and not row[k - 1].strip():
        k -= 1
    if k < 2 or (k - 2) % 3:
        where = "before its Time" if k < 2 else f"inside the coordinates of marker {names[(k - 2) // 3]!r}"
        raise FileFormatError(path, f"line {number} stops {where} ({k} of {width} columns): the row is cut; "
                                    "expected whole markers (a row may end early only after a marker's Z)")


def write_trc(data: MarkerData, tmp: Path, units: str, target: Path) -> None:
    """Write ``data`` as a TRC file at ``tmp`` (the temporary file of ``target``, whose name goes in line 1).

    Coordinates in ``units`` (``'mm'``, ``'cm'`` or ``'m'``) with :data:`~facevis.io.markers.core.WRITE_DECIMALS`
    decimals, times with 9; a missing sample is three empty fields.  :func:`facevis.io.markers.write_markers`
    checks ``data`` against the bounds and makes the write atomic.
    """
    m = data.n_markers
    rate = repr(data.rate_hz)
    head = [
        f"PathFileType\t4\t(X/Y/Z)\t{target.name}",
        "DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\tOrigDataRate\tOrigDataStartFrame\tOrigNumFrames",
        f"{rate}\t{rate}\t{data.n_frames}\t{m}\t{units}\t{rate}\t1\t{data.n_frames}",
        "Frame#\tTime\t" + "".join(f"{name}\t\t\t" for name in data.names),
        "\t\t" + "\t".join(f"X{i}\tY{i}\tZ{i}" for i in range(1, m + 1)),
        "",
    ]
    frames = np.arange(1, data.n_frames + 1, dtype=np.float64)[:, None]
    first = np.concatenate([frames, data.times[:, None]], axis=1)
    values = data.positions.reshape(data.n_frames, 3 * m) / MM_PER_UNIT[units]
    body = format_rows(first, values, head="%d\t%.9f", decimals=WRITE_DECIMALS[units], sep="\t")
    tmp.write_text("\n".join(head) + "\n" + body, encoding="utf-8", newline="\n")
