"""Float range images: a scan's radius grid as an EXR or TIFF image plus a JSON sidecar.

The image holds one float32 channel, the radius in mm of every sample, NaN
where void, in the layout of textures (:mod:`facevis.io.texture`): sample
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

The format and what is refused are described in ``docs/formats/range_image.rst``.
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

from facevis.errors import FacevisError, FileFormatError, InputError
from facevis.files import atomic_path, open_regular_file, require_regular_file
from facevis.io.scan import CylindricalScan, grid_problem, radius_problem
from facevis.io.texture import OIIO_DAMAGE_ERRORS, CapturedStderrFd, oiio_error_text

__all__ = [
    "RANGE_IMAGE_EXTENSIONS",
    "RANGE_IMAGE_FORMAT",
    "RANGE_IMAGE_VERSION",
    "MAX_SIDECAR_BYTES",
    "read_range_image",
    "read_range_image_shape",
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
#: The largest sidecar read (an echo header is at most 4 KiB; the rest is a few hundred bytes).
MAX_SIDECAR_BYTES = 1 << 20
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
    it with :func:`facevis.io.texture.write_texture`.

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
    >>> read_range_image_shape(out)
    (8, 4, 0.7853981633974483, 0.8)
    """
    path = Path(path)
    _check_extension(path)
    radius = np.asarray(scan.radius)
    finite = radius[~np.isnan(radius)]
    if finite.size and not np.all(np.isfinite(finite)):
        raise InputError(f"{path}: scan {scan.name!r} holds infinite radii; void samples must be NaN")
    problem = grid_problem(scan.nlg, scan.nlt, float(scan.lgincr), float(scan.ltincr), _labels(
        scan.nlg, scan.nlt, scan.lgincr, scan.ltincr)) or radius_problem(radius)
    if problem:
        raise InputError(f"{path}: scan {scan.name!r} cannot be written, since read_range_image would refuse it: "
                         f"{problem}")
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
    from facevis.io.texture import write_image_checked

    nlg, nlt = pixels.shape
    spec = oiio.ImageSpec(nlt, nlg, 1, "float")
    spec.channelnames = ("Y",)
    spec.attribute("compression", "zip")
    spec.attribute("ImageDescription", f"facevis range image: radius in mm, NaN = void; grid in {path.name}.json")
    # OpenImageIO wants (height, width, channels): a 2-D array would be misread
    write_image_checked(pixels.reshape(nlg, nlt, 1), tmp, path, spec, what="range image")


def _labels(nlg, nlt, lgincr, ltincr) -> dict[str, str]:
    """How the sidecar calls the grid values, for :func:`facevis.io.scan.grid_problem`."""
    return {"nlg": f"nlg = {_short(nlg)}", "nlt": f"nlt = {_short(nlt)}", "lgincr": f"lgincr_rad = {_short(lgincr)}",
            "ltincr": f"ltincr_mm = {_short(ltincr)}"}


def _load_sidecar(sidecar: Path, image: Path) -> dict:
    if not os.path.lexists(sidecar):
        raise FileFormatError(image, f"its JSON sidecar {sidecar.name} is missing; a range image needs it for the "
                                     f"grid (nlg, nlt, lgincr_rad, ltincr_mm, ...)")
    with open_regular_file(sidecar, "the JSON sidecar of a range image") as fh:
        try:
            raw = fh.read(MAX_SIDECAR_BYTES + 1)
        except OSError as exc:
            raise FileFormatError(sidecar, f"cannot read the file ({exc.strerror or exc})") from None
    if len(raw) > MAX_SIDECAR_BYTES:
        raise FileFormatError(sidecar, f"more than {MAX_SIDECAR_BYTES} bytes; a range image sidecar is a small "
                                       f"JSON object")
    try:
        meta = json.loads(raw.decode("utf-8"))
    except UnicodeDecodeError as exc:
        raise FileFormatError(sidecar, f"not valid JSON: not UTF-8 text ({exc.reason} at byte {exc.start})") from None
    except RecursionError:
        raise FileFormatError(sidecar, "not valid JSON: nested too deeply") from None
    except ValueError as exc:                       # json.JSONDecodeError, or an integer of too many digits
        raise FileFormatError(sidecar, f"not valid JSON: {' '.join(str(exc).split())}") from None
    if not isinstance(meta, dict):
        raise FileFormatError(sidecar, "expected a JSON object")
    missing = [k for k in _REQUIRED if k not in meta]
    if missing:
        raise FileFormatError(sidecar, f"missing key(s) {', '.join(missing)}; a range image sidecar holds "
                                       f"{', '.join(_REQUIRED)}")
    for key, kind in _REQUIRED.items():
        value = meta[key]
        if not isinstance(value, kind) or isinstance(value, bool):
            raise FileFormatError(sidecar, f"key {key!r} is {_short(value)}, expected a {_kind_name(kind)}")
    if meta["format"] != RANGE_IMAGE_FORMAT:
        raise FileFormatError(sidecar, f"format is {_short(meta['format'])}, expected {RANGE_IMAGE_FORMAT!r}")
    if meta["version"] != RANGE_IMAGE_VERSION:
        raise FileFormatError(sidecar, f"version {_short(meta['version'])} is not supported (this facevis reads "
                                       f"version {RANGE_IMAGE_VERSION})")
    if meta["units"] != _UNITS:
        raise FileFormatError(sidecar, f"units are {_short(meta['units'])}, expected {_UNITS}")
    nlg, nlt = meta["nlg"], meta["nlt"]
    lgincr, ltincr = (_as_float(meta[key]) for key in ("lgincr_rad", "ltincr_mm"))
    problem = grid_problem(nlg, nlt, lgincr, ltincr, _labels(nlg, nlt, meta["lgincr_rad"], meta["ltincr_mm"]))
    if problem:
        raise FileFormatError(sidecar, problem)
    if not 0 <= meta["rshift"] <= 15:
        raise FileFormatError(sidecar, f"rshift = {_short(meta['rshift'])} must be 0..15")
    for key, n in (("lg_window", nlg), ("lt_window", nlt)):
        w = meta[key]
        if len(w) != 2 or not all(isinstance(v, int) and not isinstance(v, bool) for v in w) \
                or not 0 <= w[0] <= w[1] <= n - 1:
            raise FileFormatError(sidecar, f"{key} = {_short(w)} must be two integers lo <= hi inside 0..{n - 1}")
    if not all(isinstance(k, str) and isinstance(v, str) for k, v in meta["header"].items()):
        raise FileFormatError(sidecar, "header must map strings to strings")
    return meta


def _as_float(value) -> float:
    try:
        return float(value)
    except OverflowError:                           # an integer too large for a float
        return math.inf


def _short(value, limit: int = 60) -> str:
    """``repr(value)``, shortened for a message."""
    try:
        text = repr(value)
    except ValueError:                              # an int with more digits than Python will print
        text = f"an integer of about {int(value.bit_length() * 0.30103)} digits"
    return text if len(text) <= limit else text[:limit - 3] + "..."


def _read_float_image(path: Path, sidecar: Path, nlg: int, nlt: int, noise) -> np.ndarray:
    """The float32 pixels of a one-channel image of ``nlt x nlg`` pixels."""
    oiio_error_text()                               # forget any stale message
    inp = oiio.ImageInput.open(str(path))
    if inp is None:
        raise FileFormatError(path, f"cannot read the image: {oiio_error_text(noise=noise, default='unknown format')}")
    try:
        spec = inp.spec()
        if (spec.height, spec.width, spec.depth) != (nlg, nlt, 1):
            raise FileFormatError(path, f"image is {spec.width} x {spec.height} pixels"
                                        f"{f' x {spec.depth} slices' if spec.depth != 1 else ''}, but its sidecar "
                                        f"{sidecar.name} gives the grid NLG x NLT = {nlg} x {nlt} (needs an image "
                                        f"{nlt} wide and {nlg} high)")
        if spec.nchannels != 1:
            raise FileFormatError(path, f"image has {spec.nchannels} channels, a range image has one (radius)")
        if spec.format.basetype not in (oiio.FLOAT, oiio.HALF):
            raise FileFormatError(path, f"pixels are {spec.format}, a range image holds float32 radii in mm")
        pixels = inp.read_image(0, 0, 0, 1, "float")
        if pixels is None:
            problem = oiio_error_text(inp, noise=noise, default="the pixel data are damaged or truncated")
            raise FileFormatError(path, f"cannot read the pixels: {problem}")
        pixels = np.asarray(pixels, dtype=np.float32)
        if pixels.size != nlg * nlt:
            raise FileFormatError(path, f"OpenImageIO gave {pixels.size} values for a {nlt} x {nlg} image")
        return pixels
    finally:
        inp.close()
        oiio_error_text(inp)                        # a message left behind would be printed at exit


def _kind_name(kind) -> str:
    names = {str: "string", int: "integer", list: "list", dict: "object"}
    return "number" if isinstance(kind, tuple) else names[kind]


def _read_meta(path: Path) -> tuple[Path, dict]:
    """``(sidecar, its checked content)`` of a range image that is a regular file."""
    _check_extension(path)
    require_regular_file(path, "a range image", missing="no such range image file")
    sidecar = sidecar_path(path)
    return sidecar, _load_sidecar(sidecar, path)


def read_range_image_shape(path: str | os.PathLike) -> tuple[int, int, float, float]:
    """The grid of a range image from its JSON sidecar alone (no pixel is read).

    Parameters
    ----------
    path : str or os.PathLike
        The ``.exr``/``.tif``/``.tiff`` image.

    Returns
    -------
    tuple of (int, int, float, float)
        ``(nlg, nlt, lgincr, ltincr)``: samples in longitude and latitude,
        and the steps in radians and mm, as :func:`read_range_image` gives them.

    Raises
    ------
    FileFormatError
        As :func:`read_range_image` for the image path and the sidecar.

    Examples
    --------
    See :func:`write_range_image`.
    """
    _, meta = _read_meta(Path(path))
    return meta["nlg"], meta["nlt"], float(meta["lgincr_rad"]), float(meta["ltincr_mm"])


def read_range_image(path: str | os.PathLike, *, texture: str | os.PathLike | None = None) -> CylindricalScan:
    """Read a float range image and its JSON sidecar.

    Parameters
    ----------
    path : str or os.PathLike
        The ``.exr``/``.tif``/``.tiff`` image; its sidecar is
        :func:`sidecar_path` of it.
    texture : str or os.PathLike, optional
        A colour map to attach (see :func:`facevis.io.texture.read_texture`).

    Returns
    -------
    CylindricalScan
        Radius as float64 (the stored float32 values exactly).

    Raises
    ------
    FileFormatError
        Missing image or sidecar, or one that is not a regular file; a
        sidecar that is not a JSON object of at most 1 MiB, with missing or
        wrong keys, or an implausible grid (see
        :func:`facevis.io.scan.grid_problem`: NaN, infinite, zero or negative
        steps, more than one turn of longitude, more than 10 m of height,
        more than 16384 samples a side); an image OpenImageIO cannot read
        or decode, whose size or channel count does not match the sidecar's
        grid, or whose pixels are not float; radii that are infinite, above
        10 m, or none of them positive (:func:`facevis.io.scan.radius_problem`).
        The message names the file.

    Examples
    --------
    See :func:`write_range_image`.
    """
    path = Path(path)
    sidecar, meta = _read_meta(path)
    nlg, nlt = meta["nlg"], meta["nlt"]
    try:
        with CapturedStderrFd() as noise:
            pixels = _read_float_image(path, sidecar, nlg, nlt, noise)
    except FacevisError:
        raise
    except OIIO_DAMAGE_ERRORS as exc:
        raise FileFormatError(path, f"cannot read the image ({type(exc).__name__}: "
                                    f"{oiio_error_text(default=str(exc))})") from None
    with np.errstate(invalid="ignore"):             # damaged bits may be signalling NaNs: void samples all the same
        radius = pixels.reshape(nlg, nlt)[::-1].astype(np.float64)
    problem = radius_problem(radius)
    if problem:
        raise FileFormatError(path, problem)
    tex = None
    if texture is not None:
        from facevis.io.texture import read_texture

        tex = read_texture(texture, shape=(nlg, nlt))
    log.debug("read range image %s: %d x %d", path, nlg, nlt)
    return CylindricalScan(radius=radius, lgincr=float(meta["lgincr_rad"]), ltincr=float(meta["ltincr_mm"]),
                           lg_window=tuple(meta["lg_window"]), lt_window=tuple(meta["lt_window"]),
                           header=dict(meta["header"]), texture=tex, name=meta["name"], rshift=meta["rshift"])
