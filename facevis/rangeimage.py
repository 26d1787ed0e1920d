"""Float range images: a scan's radius grid as an EXR or TIFF image plus a JSON sidecar.

The image holds one float32 channel, the radius in mm of every sample, NaN
where void, in the layout of textures (:mod:`facevis.texture`): sample
``(lg, lt)`` is pixel row ``NLG - 1 - lg`` (from the top), column ``lt``; the
image is NLT wide and NLG high.  Unlike the echo format it keeps the radius
unquantized (to float32).

The sidecar ``<image>.json`` (e.g. ``neutral.exr.json``) holds the grid::

    {"format": "facevis-range-image", "version": 1,
     "nlg": 512, "nlt": 512, "lgincr_rad": 0.012272, "ltincr_mm": 0.8,
     "lg_window": [180, 314], "lt_window": [119, 314], "rshift": 3,
     "name": "fran_cut", "header": {...every echo header field...},
     "units": {"radius": "mm", "lgincr": "rad", "ltincr": "mm"},
     "layout": "..."}
"""

from __future__ import annotations

import contextlib
import json
import logging
import math
import os
from pathlib import Path

import numpy as np
import OpenImageIO as oiio

from ._atomic import atomic_path
from .errors import FileFormatError, InputError
from .scan import CylindricalScan

__all__ = [
    "RANGE_IMAGE_EXTENSIONS",
    "RANGE_IMAGE_FORMAT",
    "RANGE_IMAGE_VERSION",
    "read_range_image",
    "sidecar_path",
    "write_range_image",
]

log = logging.getLogger(__name__)

#: Image extensions of range images.
RANGE_IMAGE_EXTENSIONS = (".exr", ".tif", ".tiff")
#: The sidecar's ``format`` value and the version this module writes and reads.
RANGE_IMAGE_FORMAT = "facevis-range-image"
RANGE_IMAGE_VERSION = 1

_UNITS = {"radius": "mm", "lgincr": "rad", "ltincr": "mm"}
_LAYOUT = ("one float32 channel, radius in mm, NaN = void sample; image NLT pixels wide and NLG high; "
           "sample (lg, lt) is pixel row NLG-1-lg (from the top), column lt; "
           "theta = lg * lgincr_rad, height = (lt - NLT // 2) * ltincr_mm; "
           "x = r sin(theta), y = height, z = -r cos(theta)")
_REQUIRED = {"format": str, "version": int, "nlg": int, "nlt": int, "lgincr_rad": (int, float),
             "ltincr_mm": (int, float), "lg_window": list, "lt_window": list, "rshift": int, "name": str,
             "header": dict, "units": dict}


def sidecar_path(path: str | os.PathLike) -> Path:
    """The JSON sidecar of a range image: the image's name with ``.json`` appended."""
    path = Path(path)
    return path.with_name(path.name + ".json")


def _check_extension(path: Path) -> None:
    if path.suffix.lower() not in RANGE_IMAGE_EXTENSIONS:
        raise InputError(f"{path}: unknown range image extension {path.suffix!r}; expected one of "
                         f"{', '.join(RANGE_IMAGE_EXTENSIONS)}")


def write_range_image(scan: CylindricalScan, path: str | os.PathLike) -> Path:
    """Write a scan's radius grid as a float32 range image with its JSON sidecar.

    Both files are written to temporary names first and renamed only when
    both are complete; a failure leaves neither (the image is removed when
    the sidecar cannot be put in place).  The texture is not stored: write
    it with :func:`facevis.texture.write_texture`.

    Parameters
    ----------
    scan : CylindricalScan
    path : str or os.PathLike
        ``.exr`` (zip-compressed float32) or ``.tif``/``.tiff`` (float32,
        zip); the sidecar is :func:`sidecar_path` of it.

    Returns
    -------
    pathlib.Path
        ``path``.

    Examples
    --------
    >>> import numpy as np, tempfile, pathlib
    >>> from facevis import CylindricalScan
    >>> scan = CylindricalScan(np.full((8, 4), 100.25), lgincr=2 * np.pi / 8, ltincr=0.8)
    >>> out = write_range_image(scan, pathlib.Path(tempfile.mkdtemp()) / "demo.exr")
    >>> float(read_range_image(out).radius[3, 2]), sidecar_path(out).name
    (100.25, 'demo.exr.json')
    """
    path = Path(path)
    _check_extension(path)
    radius = np.asarray(scan.radius)
    finite = radius[~np.isnan(radius)]
    if finite.size and not np.all(np.isfinite(finite)):
        raise InputError(f"{path}: scan {scan.name!r} holds infinite radii; void samples must be NaN")
    sidecar = sidecar_path(path)
    meta = {
        "format": RANGE_IMAGE_FORMAT,
        "version": RANGE_IMAGE_VERSION,
        "nlg": int(scan.nlg),
        "nlt": int(scan.nlt),
        "lgincr_rad": float(scan.lgincr),
        "ltincr_mm": float(scan.ltincr),
        "lg_window": [int(v) for v in scan.lg_window],
        "lt_window": [int(v) for v in scan.lt_window],
        "rshift": int(scan.rshift),
        "name": str(scan.name),
        "header": {str(k): str(v) for k, v in scan.header.items()},
        "units": dict(_UNITS),
        "layout": _LAYOUT,
    }
    text = json.dumps(meta, indent=2) + "\n"
    pixels = np.ascontiguousarray(radius[::-1], dtype=np.float32)
    image_committed = False
    try:
        with atomic_path(sidecar, suffix=".json") as tmp_json:
            with atomic_path(path) as tmp_img:
                _write_float_image(pixels, tmp_img, path)
                tmp_json.write_text(text, encoding="utf-8")
            image_committed = True
    except BaseException:
        if image_committed:
            with contextlib.suppress(FileNotFoundError):
                path.unlink()
        raise
    log.debug("wrote range image %s (+ %s)", path, sidecar.name)
    return path


def _write_float_image(pixels: np.ndarray, tmp: Path, path: Path) -> None:
    out = oiio.ImageOutput.create(str(tmp))
    if out is None:
        raise FileFormatError(path, f"cannot create an image writer: {oiio.geterror()}")
    nlg, nlt = pixels.shape
    spec = oiio.ImageSpec(nlt, nlg, 1, "float")
    spec.channelnames = ("Y",)
    spec.attribute("compression", "zip")
    spec.attribute("ImageDescription", f"facevis range image: radius in mm, NaN = void; grid in {path.name}.json")
    # OpenImageIO wants (height, width, channels): a 2-D array would be misread
    ok = out.open(str(tmp), spec) and out.write_image(pixels.reshape(nlg, nlt, 1))
    err = "" if ok else out.geterror()
    out.close()
    if not ok:
        raise FileFormatError(path, f"cannot write the image: {err}")


def _load_sidecar(sidecar: Path, image: Path) -> dict:
    if not sidecar.is_file():
        raise FileFormatError(image, f"its JSON sidecar {sidecar.name} is missing; a range image needs it for the "
                                     f"grid (nlg, nlt, lgincr_rad, ltincr_mm, ...)")
    try:
        meta = json.loads(sidecar.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise FileFormatError(sidecar, f"not valid JSON: {exc}") from None
    if not isinstance(meta, dict):
        raise FileFormatError(sidecar, "expected a JSON object")
    missing = [k for k in _REQUIRED if k not in meta]
    if missing:
        raise FileFormatError(sidecar, f"missing key(s) {', '.join(missing)}; a range image sidecar holds "
                                       f"{', '.join(_REQUIRED)}")
    for key, kind in _REQUIRED.items():
        value = meta[key]
        if not isinstance(value, kind) or isinstance(value, bool):
            raise FileFormatError(sidecar, f"key {key!r} is {value!r}, expected a {_kind_name(kind)}")
    if meta["format"] != RANGE_IMAGE_FORMAT:
        raise FileFormatError(sidecar, f"format is {meta['format']!r}, expected {RANGE_IMAGE_FORMAT!r}")
    if meta["version"] != RANGE_IMAGE_VERSION:
        raise FileFormatError(sidecar, f"version {meta['version']} is not supported (this facevis reads version "
                                       f"{RANGE_IMAGE_VERSION})")
    if meta["units"] != _UNITS:
        raise FileFormatError(sidecar, f"units are {meta['units']}, expected {_UNITS}")
    for key in ("nlg", "nlt"):
        if meta[key] <= 0:
            raise FileFormatError(sidecar, f"{key} = {meta[key]} must be positive")
    for key in ("lgincr_rad", "ltincr_mm"):
        if not (math.isfinite(meta[key]) and meta[key] > 0):
            raise FileFormatError(sidecar, f"{key} = {meta[key]} must be a positive number")
    if not 0 <= meta["rshift"] <= 15:
        raise FileFormatError(sidecar, f"rshift = {meta['rshift']} must be 0..15")
    for key, n in (("lg_window", meta["nlg"]), ("lt_window", meta["nlt"])):
        w = meta[key]
        if len(w) != 2 or not all(isinstance(v, int) and not isinstance(v, bool) for v in w) \
                or not 0 <= w[0] <= w[1] <= n - 1:
            raise FileFormatError(sidecar, f"{key} = {w} must be two integers lo <= hi inside 0..{n - 1}")
    if not all(isinstance(k, str) and isinstance(v, str) for k, v in meta["header"].items()):
        raise FileFormatError(sidecar, "header must map strings to strings")
    return meta


def _kind_name(kind) -> str:
    names = {str: "string", int: "integer", list: "list", dict: "object"}
    return "number" if isinstance(kind, tuple) else names[kind]


def read_range_image(path: str | os.PathLike, *, texture: str | os.PathLike | None = None) -> CylindricalScan:
    """Read a float range image and its JSON sidecar.

    Parameters
    ----------
    path : str or os.PathLike
        The ``.exr``/``.tif``/``.tiff`` image; its sidecar is
        :func:`sidecar_path` of it.
    texture : str or os.PathLike, optional
        A colour map to attach (see :func:`facevis.texture.read_texture`).

    Returns
    -------
    CylindricalScan
        Radius as float64 (the stored float32 values exactly).

    Raises
    ------
    FileFormatError
        Missing image or sidecar, a sidecar with missing or wrong keys, an
        image whose size or channel count does not match the sidecar's
        grid, or pixels that are not float; the message names the file.

    Examples
    --------
    See :func:`write_range_image`.
    """
    path = Path(path)
    _check_extension(path)
    if not path.is_file():
        raise FileFormatError(path, "no such range image file" if not path.exists() else "not a file")
    sidecar = sidecar_path(path)
    meta = _load_sidecar(sidecar, path)
    nlg, nlt = meta["nlg"], meta["nlt"]
    inp = oiio.ImageInput.open(str(path))
    if inp is None:
        raise FileFormatError(path, f"cannot read the image: {oiio.geterror() or 'unknown format'}")
    try:
        spec = inp.spec()
        if (spec.height, spec.width) != (nlg, nlt):
            raise FileFormatError(path, f"image is {spec.width} x {spec.height} pixels, but its sidecar "
                                        f"{sidecar.name} gives the grid NLG x NLT = {nlg} x {nlt} (needs an image "
                                        f"{nlt} wide and {nlg} high)")
        if spec.nchannels != 1:
            raise FileFormatError(path, f"image has {spec.nchannels} channels, a range image has one (radius)")
        if spec.format.basetype not in (oiio.FLOAT, oiio.HALF):
            raise FileFormatError(path, f"pixels are {spec.format}, a range image holds float32 radii in mm")
        pixels = inp.read_image(0, 0, 0, 1, "float")
        if pixels is None:
            raise FileFormatError(path, f"cannot read the pixels: {inp.geterror() or oiio.geterror()}")
    finally:
        inp.close()
    radius = np.asarray(pixels, dtype=np.float32).reshape(nlg, nlt)[::-1].astype(np.float64)
    tex = None
    if texture is not None:
        from .texture import read_texture

        tex = read_texture(texture, shape=(nlg, nlt))
    log.debug("read range image %s: %d x %d", path, nlg, nlt)
    return CylindricalScan(radius=radius, lgincr=float(meta["lgincr_rad"]), ltincr=float(meta["ltincr_mm"]),
                           lg_window=tuple(meta["lg_window"]), lt_window=tuple(meta["lt_window"]),
                           header=dict(meta["header"]), texture=tex, name=meta["name"], rshift=meta["rshift"])
