"""``facevis scan``: inspect and convert scan files (echo, range images)."""

from __future__ import annotations

import argparse
import json
import logging
import math
from pathlib import Path

from facevis import InputError
from facevis.files import check_not_input
from facevis.io.rangeimage import RANGE_IMAGE_EXTENSIONS
from facevis.io.scans import (
    MESH_EXTENSIONS,
    read_scan,
    scan_summary,
    scan_to_mesh,
    write_mesh,
    write_scan,
)

from ._common import add_subverbs

log = logging.getLogger("facevis")

_OUT_EXTENSIONS = MESH_EXTENSIONS + RANGE_IMAGE_EXTENSIONS + (".echo",)


def register(subparsers) -> None:
    """Add the ``scan`` verb and its sub-verbs ``info`` and ``convert``."""
    sub = add_subverbs(subparsers,
        "scan", help="inspect and convert scan files (Cyberware echo, float range images)",
        description="Inspect and convert cylindrical scan files: Cyberware echo (.echo) and float range "
                    "images with a JSON sidecar (.exr, .tif, .tiff).")

    info = sub.add_parser("info", help="print the header, grid, valid window, void fraction and radius range",
                          description="Print a scan's header, grid, data window, valid samples, void fraction "
                                      "and radius range.")
    info.add_argument("file", type=Path, metavar="FILE", help="scan file (.echo, .exr, .tif, .tiff)")
    info.add_argument("--texture", type=Path, metavar="IMG", help="colour map of the scan (checked against the grid)")
    info.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    info.set_defaults(func=run_info)

    convert = sub.add_parser(
        "convert", help="convert a scan to a mesh (.vtp .vtk .ply .obj), a range image (.exr .tif .tiff) or echo",
        description="Convert a scan: to a textured triangle mesh of its valid samples (.vtp, .vtk, .ply, .obj), "
                    "to a float range image with a JSON sidecar (.exr, .tif, .tiff) or to a Cyberware echo file "
                    "(.echo), chosen by the extension of OUT. The output is written atomically and never "
                    "replaces an input.")
    convert.add_argument("file", type=Path, metavar="FILE", help="scan file (.echo, .exr, .tif, .tiff)")
    convert.add_argument("out", type=Path, metavar="OUT", help="output file; its extension chooses the format")
    convert.add_argument("--texture", type=Path, metavar="IMG",
                         help="colour map of the scan: becomes the mesh's rgb colours")
    convert.set_defaults(func=run_convert)


def _fmt_range(values, fmt: str, unit: str = "") -> str:
    return "none" if values is None else f"{values[0]:{fmt}} .. {values[1]:{fmt}}{unit}"


def run_info(args: argparse.Namespace) -> int:
    scan = read_scan(args.file, texture=args.texture)
    s = scan_summary(scan)
    s = {"file": str(args.file), **s, "texture_file": str(args.texture) if args.texture else None}
    if args.json:
        print(json.dumps(s, indent=2))
        return 0
    coverage = math.degrees(s["nlg"] * s["lgincr_rad"])
    rows = [
        ("file", s["file"]),
        ("name", s["name"]),
        ("grid", f"{s['nlg']} x {s['nlt']} (NLG longitudes x NLT latitudes)"),
        ("longitude step", f"{math.degrees(s['lgincr_rad']):.4f} deg ({s['lgincr_rad'] * 1e6:.0f} urad), "
                           f"grid covers {coverage:.2f} deg" + (", closed" if s["covers_full_circle"] else "")),
        ("latitude step", f"{s['ltincr_mm']:.3f} mm, grid height {s['nlt'] * s['ltincr_mm']:.1f} mm"),
        ("radius step", f"{2 ** s['rshift']} um (RSHIFT={s['rshift']})"),
        ("data window", f"lg {s['lg_window'][0]}..{s['lg_window'][1]}, lt {s['lt_window'][0]}..{s['lt_window'][1]}"),
        ("valid samples", f"{s['n_valid']:,} of {s['n_samples']:,} (void {100 * s['void_fraction']:.1f} %)"),
        ("valid extent", "none" if s["valid_lg_range"] is None else
         f"lg {s['valid_lg_range'][0]}..{s['valid_lg_range'][1]}, lt {s['valid_lt_range'][0]}.."
         f"{s['valid_lt_range'][1]}"),
        ("theta", _fmt_range(s["theta_range_deg"], ".2f", " deg")),
        ("height", _fmt_range(s["height_range_mm"], ".1f", " mm")),
        ("radius", _fmt_range(None if s["r_min_mm"] is None else (s["r_min_mm"], s["r_max_mm"]), ".3f", " mm")),
        ("texture", "none" if s["texture"] is None else f"{s['texture_file']} ({s['texture'][1]} x "
                                                         f"{s['texture'][0]} RGB)"),
    ]
    width = max(len(k) for k, _ in rows)
    for key, value in rows:
        print(f"{key:<{width}}  {value}")
    print(f"{'header':<{width}}  {len(s['header'])} fields" + (":" if s["header"] else ""))
    for key, value in s["header"].items():
        print(f"  {key}={value}")
    return 0


def run_convert(args: argparse.Namespace) -> int:
    out: Path = args.out
    ext = out.suffix.lower()
    if ext not in _OUT_EXTENSIONS:
        raise InputError(f"{out}: unknown output extension {out.suffix!r}; expected a mesh "
                         f"({', '.join(MESH_EXTENSIONS)}), a range image ({', '.join(RANGE_IMAGE_EXTENSIONS)}) "
                         f"or .echo")
    check_not_input(out, [args.file] + ([args.texture] if args.texture else []))
    scan = read_scan(args.file, texture=args.texture)
    if ext in MESH_EXTENSIONS:
        mesh = scan_to_mesh(scan)
        write_mesh(mesh, out)
        log.info("wrote %s: %d points, %d triangles%s", out, mesh.n_points, mesh.n_cells,
                 ", with rgb colours" if scan.texture is not None else "")
    else:
        if scan.texture is not None:
            log.warning("%s: the texture is not stored in a %s file; keep %s beside it", out, ext, args.texture)
        write_scan(scan, out)
        log.info("wrote %s: %d x %d grid, %d valid samples", out, scan.nlg, scan.nlt, scan.n_valid)
    return 0
