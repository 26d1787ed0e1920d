"""Colour maps (textures) of cylindrical scans, through OpenImageIO.

A texture lives on the scan's grid.  In memory it is an array
``texture[lg, lt]`` of RGB, shape ``(nlg, nlt, 3)``, uint8.  In an image
file, sample ``(lg, lt)`` is the pixel at row ``NLG - 1 - lg`` (from the top)
and column ``lt``: the image is NLT pixels wide and NLG pixels high, in the
bottom-up SGI layout of the Cyberware colour map and of Fran's
``fran_cut.ppm`` (see :mod:`facevis.conventions`).  Because rows run along
longitude, a face appears rotated by 90 degrees in an image viewer.
"""

from __future__ import annotations

import logging
import os
from pathlib import Path

import numpy as np
import OpenImageIO as oiio

from ._atomic import atomic_path
from .errors import FileFormatError, InputError

__all__ = ["TEXTURE_EXTENSIONS", "read_texture", "texture_from_image", "texture_to_image", "write_texture"]

log = logging.getLogger(__name__)

#: Extensions :func:`write_texture` writes (reading takes anything OpenImageIO reads).
TEXTURE_EXTENSIONS = (".png", ".ppm", ".tif", ".tiff")


def texture_from_image(image: np.ndarray) -> np.ndarray:
    """Grid texture ``[lg, lt]`` from an image array in file layout (kernel).

    Parameters
    ----------
    image : ndarray, shape (nlg, nlt, 3)
        Pixel rows from the top of the image.

    Returns
    -------
    ndarray, shape (nlg, nlt, 3)
        A new array with ``texture[lg, lt] = image[nlg - 1 - lg, lt]``.

    Examples
    --------
    >>> img = np.zeros((2, 1, 3), np.uint8); img[0] = 255      # top row white
    >>> texture_from_image(img)[:, 0, 0]                        # is the last longitude
    array([  0, 255], dtype=uint8)
    """
    return np.ascontiguousarray(np.asarray(image)[::-1])


def texture_to_image(texture: np.ndarray) -> np.ndarray:
    """Image array in file layout from a grid texture (kernel); the inverse of :func:`texture_from_image`."""
    return np.ascontiguousarray(np.asarray(texture)[::-1])


def read_texture(path: str | os.PathLike, *, shape: tuple[int, int] | None = None) -> np.ndarray:
    """Read a scan's colour map onto the scan grid.

    Parameters
    ----------
    path : str or os.PathLike
        Any image OpenImageIO reads (PPM, PNG, TIFF, SGI, ...), NLT pixels
        wide and NLG pixels high, in the file layout of this module.
    shape : tuple of int, optional
        The expected grid ``(nlg, nlt)``; a different image size is an error.

    Returns
    -------
    ndarray, shape (nlg, nlt, 3), uint8
        ``texture[lg, lt]``.  Grey images are replicated to RGB, an alpha
        channel is dropped, 16-bit or float pixels are scaled to 0..255.

    Raises
    ------
    FileFormatError
        Missing or unreadable file, wrong size against ``shape``, or a
        channel count other than 1 to 4; the message names the file.

    Examples
    --------
    >>> from pathlib import Path
    >>> import facevis
    >>> ppm = Path(facevis.__file__).parents[1] / "sample_data" / "fran" / "fran_cut.ppm"
    >>> read_texture(ppm, shape=(512, 512)).shape
    (512, 512, 3)
    """
    path = Path(path)
    if not path.is_file():
        raise FileFormatError(path, "no such image file" if not path.exists() else "not a file, expected an image")
    config = oiio.ImageSpec()
    config.attribute("oiio:UnassociatedAlpha", 1)     # colours as stored, not multiplied by alpha
    inp = oiio.ImageInput.open(str(path), config)
    if inp is None:
        raise FileFormatError(path, f"cannot read the image: {oiio.geterror() or 'unknown format'}")
    try:
        spec = inp.spec()
        width, height, nch = spec.width, spec.height, spec.nchannels
        if shape is not None and (height, width) != tuple(shape):
            raise FileFormatError(
                path, f"image is {width} x {height} pixels, but the scan grid NLG x NLT = {shape[0]} x {shape[1]} "
                      f"needs an image {shape[1]} wide and {shape[0]} high")
        if not 1 <= nch <= 4:
            raise FileFormatError(path, f"image has {nch} channels, expected RGB (or grey, grey+alpha, RGBA)")
        pixels = inp.read_image(0, 0, 0, nch, "uint8")
        if pixels is None:
            raise FileFormatError(path, f"cannot read the pixels: {inp.geterror() or oiio.geterror()}")
    finally:
        inp.close()
    pixels = np.asarray(pixels, dtype=np.uint8).reshape(height, width, nch)
    if nch <= 2:            # grey or grey + alpha
        pixels = np.repeat(pixels[:, :, :1], 3, axis=2)
    else:                   # RGB or RGBA
        pixels = pixels[:, :, :3]
    log.debug("read texture %s: %d x %d, %d channels", path, width, height, nch)
    return texture_from_image(pixels)


def write_texture(texture: np.ndarray, path: str | os.PathLike) -> Path:
    """Write a grid texture as an image (atomically), format by extension.

    Parameters
    ----------
    texture : ndarray, shape (nlg, nlt, 3), uint8
        ``texture[lg, lt]``, as :func:`read_texture` returns it.
    path : str or os.PathLike
        ``.png``, ``.ppm`` or ``.tif``/``.tiff``; written in the file
        layout of this module (pixel row ``NLG - 1 - lg``, column ``lt``).

    Returns
    -------
    pathlib.Path
        ``path``.

    Raises
    ------
    InputError
        Unknown extension, or not a ``(nlg, nlt, 3)`` uint8 array.
    FileFormatError
        OpenImageIO fails to write; nothing is left behind.

    Examples
    --------
    >>> import tempfile, pathlib
    >>> tex = np.zeros((4, 6, 3), np.uint8); tex[0, :, 0] = 255
    >>> out = write_texture(tex, pathlib.Path(tempfile.mkdtemp()) / "tex.png")
    >>> bool((read_texture(out) == tex).all())
    True
    """
    path = Path(path)
    if path.suffix.lower() not in TEXTURE_EXTENSIONS:
        raise InputError(f"{path}: unknown texture extension {path.suffix!r}; expected one of "
                         f"{', '.join(TEXTURE_EXTENSIONS)}")
    texture = np.asarray(texture)
    if texture.ndim != 3 or texture.shape[2] != 3 or texture.dtype != np.uint8:
        raise InputError(f"{path}: a texture must be a (nlg, nlt, 3) uint8 array, got {texture.shape} "
                         f"{texture.dtype}")
    nlg, nlt = texture.shape[:2]
    with atomic_path(path) as tmp:
        out = oiio.ImageOutput.create(str(tmp))
        if out is None:
            raise FileFormatError(path, f"cannot create an image writer: {oiio.geterror()}")
        spec = oiio.ImageSpec(nlt, nlg, 3, "uint8")
        if path.suffix.lower() in (".tif", ".tiff"):
            spec.attribute("compression", "zip")
        ok = out.open(str(tmp), spec) and out.write_image(texture_to_image(texture))
        err = "" if ok else out.geterror()
        out.close()
        if not ok:
            raise FileFormatError(path, f"cannot write the image: {err}")
    log.debug("wrote texture %s: %d x %d", path, nlt, nlg)
    return path
