"""Colour maps (textures) of cylindrical scans, through OpenImageIO.

A texture lives on the scan's grid.  In memory it is an array
``texture[lg, lt]`` of RGB, shape ``(nlg, nlt, 3)``, uint8.  In an image
file, sample ``(lg, lt)`` is the pixel at row ``NLG - 1 - lg`` (from the top)
and column ``lt``: the image is NLT pixels wide and NLG pixels high, in the
bottom-up SGI layout of the Cyberware colour map and of Fran's
``fran_cut.ppm`` (see :mod:`facevis.conventions`).  Because rows run along
longitude, a face appears rotated by 90 degrees in an image viewer.

Read: any image OpenImageIO reads (PPM, PNG, TIFF, SGI, ...); written: PNG, PPM
and TIFF (:data:`TEXTURE_EXTENSIONS`).  Described in ``docs/formats/texture.rst``.
"""

from __future__ import annotations

import logging
import os
import re
import sys
import tempfile
import threading
from pathlib import Path

import numpy as np
import OpenImageIO as oiio

from facevis.errors import FacevisError, FileFormatError, InputError
from facevis.files import atomic_path, open_regular_file
from facevis.io.scan import MAX_GRID_SAMPLES, MAX_GRID_SIDE

__all__ = [
    "TEXTURE_EXTENSIONS",
    "CapturedStderrFd",
    "oiio_error_text",
    "read_texture",
    "texture_from_image",
    "texture_to_image",
    "write_texture",
]

log = logging.getLogger(__name__)

#: Extensions :func:`write_texture` writes (reading takes anything OpenImageIO reads).
TEXTURE_EXTENSIONS = (".png", ".ppm", ".tif", ".tiff")

#: What a damaged image can make OpenImageIO's Python binding raise (besides returning None).
OIIO_DAMAGE_ERRORS = (RuntimeError, ValueError, UnicodeDecodeError, OverflowError, MemoryError, SystemError)

_MAX_MESSAGE = 400
_DAMAGED = "the pixel data are damaged or truncated"
_STDERR_LOCK = threading.RLock()


# --------------------------------------------------------------------------------------------- library noise

class CapturedStderrFd:
    r"""Redirect file descriptor 2 to a temporary file for the duration of a ``with`` block.

    Some C libraries under OpenImageIO print their errors straight to file
    descriptor 2 (libpng prints ``libpng error: ...`` for a damaged PNG,
    besides reporting it to OpenImageIO), where no Python-level redirection
    reaches.  Inside the block that output lands in a temporary file:
    :meth:`text` gives what was written so far, and at the end it is logged
    at DEBUG level (logger ``facevis.io.texture``), never printed.

    The redirection is process-wide: keep the block to the library call.
    Blocks are serialized by a lock (and may nest in one thread).

    Examples
    --------
    >>> with CapturedStderrFd() as noise:
    ...     _ = os.write(2, b"libfoo: oops\n")
    >>> noise.text()
    'libfoo: oops\n'
    """

    def __init__(self):
        self._tmp = None
        self._saved: int | None = None
        self._text = ""

    def __enter__(self) -> CapturedStderrFd:
        _STDERR_LOCK.acquire()
        try:
            if sys.stderr is not None:
                sys.stderr.flush()
            self._tmp = tempfile.TemporaryFile()
            self._saved = os.dup(2)
            os.dup2(self._tmp.fileno(), 2)
        except BaseException:
            self._close()
            _STDERR_LOCK.release()
            raise
        return self

    def text(self) -> str:
        """What was written to file descriptor 2 so far (all of it once the block has ended)."""
        if self._tmp is None:
            return self._text
        fd = self._tmp.fileno()
        end = os.lseek(fd, 0, os.SEEK_END)           # fd 2 shares this offset: leave it at the end
        os.lseek(fd, 0, os.SEEK_SET)
        data = os.read(fd, min(max(end, 1), 1 << 16))      # the start of it is enough for a message
        os.lseek(fd, 0, os.SEEK_END)
        return data.decode("utf-8", "replace")

    def _close(self) -> None:
        if self._saved is not None:
            os.dup2(self._saved, 2)
            os.close(self._saved)
            self._saved = None
        if self._tmp is not None:
            self._text = self.text()
            self._tmp.close()
            self._tmp = None

    def __exit__(self, exc_type, exc, tb):
        try:
            if sys.stderr is not None:
                sys.stderr.flush()
            self._close()
        finally:
            _STDERR_LOCK.release()
        if self._text.strip():
            log.debug("library output on stderr (not shown): %s", self._text.strip())
        return False


def oiio_error_text(*sources, noise: CapturedStderrFd | None = None, default: str = "unknown error") -> str:
    """The error messages of OpenImageIO objects (and its global one) as one line.

    Every source's message is retrieved (which also clears it, so that
    OpenImageIO does not print a pending message at exit), split into
    lines, deduplicated and joined with ``"; "``; a message that is not
    valid UTF-8 is decoded with replacement characters, and control
    characters (bytes of the damaged file) are escaped.  Text a C library
    printed to file descriptor 2 (``noise``) is added when OpenImageIO gave
    no message of its own.

    Parameters
    ----------
    *sources
        Objects with a ``geterror()`` method (``ImageInput``, ``ImageBuf``);
        the ``OpenImageIO`` module's own message is always retrieved too.
    noise : CapturedStderrFd, optional
    default : str
        The text when there is no message at all.

    Returns
    -------
    str
        One line, at most 400 characters.
    """
    parts: list[str] = []
    for src in (*sources, oiio):
        if src is None:
            continue
        try:
            parts.append(src.geterror())
        except UnicodeDecodeError as exc:
            parts.append(bytes(exc.object).decode("utf-8", "replace"))
        except Exception:  # noqa: BLE001 -- a message we cannot get is no message
            continue
    if not any(p.strip() for p in parts) and noise is not None:
        parts.append(re.sub(r"(?m)^lib\w+ (error|warning): ", "", noise.text()))
    lines: list[str] = []
    for part in parts:
        for line in str(part).splitlines():
            line = "".join(c if c.isprintable() else c.encode("unicode_escape").decode("ascii")
                           for c in " ".join(line.split()))      # bytes from the file: no control characters
            if line and line not in lines:
                lines.append(line)
    text = "; ".join(lines) or default
    return text if len(text) <= _MAX_MESSAGE else text[:_MAX_MESSAGE - 3] + "..."


# --------------------------------------------------------------------------------------------- kernels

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


_PNM_TOKEN = re.compile(rb"(?:\s|#[^\n\r]*)*([0-9]+)")
_PNM_HEADER_BYTES = 1 << 16


def _check_pnm_header(path: Path, head: bytes, size: int) -> None:
    """Refuse a PNM (PBM/PGM/PPM) whose header is absurd, before OpenImageIO sees it.

    OpenImageIO reads a maxval of 0 as if it were 255, and allocates the
    declared size before it finds the data missing.
    """
    magic = head[:2]
    if len(head) < 3 or magic[:1] != b"P" or magic[1:] not in b"123456":
        return
    kind = int(magic[1:])
    names = ("width", "height") if kind in (1, 4) else ("width", "height", "maxval")
    values, pos = [], 2
    for name in names:
        m = _PNM_TOKEN.match(head, pos)
        if m is None or len(m.group(1)) > 20:
            raise FileFormatError(path, f"damaged P{kind} (PNM) header: no plausible {name} after "
                                        f"{' '.join(str(v) for v in values) or 'the magic number'}")
        values.append(int(m.group(1)))
        pos = m.end()
    width, height = values[0], values[1]
    maxval = values[2] if len(values) > 2 else 1
    if not (1 <= width <= MAX_GRID_SIDE and 1 <= height <= MAX_GRID_SIDE):
        raise FileFormatError(path, f"damaged P{kind} (PNM) header: {width} x {height} pixels; a texture is 1 to "
                                    f"{MAX_GRID_SIDE} pixels wide and high")
    if not 1 <= maxval <= 65535:
        raise FileFormatError(path, f"damaged P{kind} (PNM) header: maxval {maxval}; expected 1..65535")
    if kind >= 4:                               # binary: the size is known
        sample_bytes = 1 if maxval < 256 else 2
        row = (width + 7) // 8 if kind == 4 else width * (1 if kind == 5 else 3) * sample_bytes
        need = pos + 1 + row * height
        if size < need:
            raise FileFormatError(path, f"truncated P{kind} (PNM) image: {size} bytes, a {width} x {height} image "
                                        f"with maxval {maxval} needs {need}")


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
        Missing file, or not a regular file; an image OpenImageIO cannot
        read or decode (its messages, and those its C libraries print, go
        into the one-line message instead of standard error); wrong size
        against ``shape``; a size beyond a scan grid (1..16384 pixels a
        side, at most 2**26 pixels); a volume image; a channel count other
        than 1 to 4; a PNM file with maxval 0 or above 65535, or shorter
        than its header says.  The message names the file.

    Examples
    --------
    >>> from pathlib import Path
    >>> import facevis
    >>> ppm = Path(facevis.__file__).parents[1] / "sample_data" / "fran" / "fran_cut.ppm"
    >>> read_texture(ppm, shape=(512, 512)).shape
    (512, 512, 3)
    """
    path = Path(path)
    with open_regular_file(path, "an image", missing="no such image file") as fh:
        size = os.fstat(fh.fileno()).st_size
        try:
            head = fh.read(_PNM_HEADER_BYTES)
        except OSError as exc:
            raise FileFormatError(path, f"cannot read the file ({exc.strerror or exc})") from None
    _check_pnm_header(path, head, size)
    try:
        with CapturedStderrFd() as noise:
            pixels, (width, height, nch) = _read_image_uint8(path, shape, noise)
    except FacevisError:
        raise
    except OIIO_DAMAGE_ERRORS as exc:
        raise FileFormatError(path, f"cannot read the image ({type(exc).__name__}: "
                                    f"{oiio_error_text(default=str(exc))})") from None
    if nch <= 2:            # grey or grey + alpha
        pixels = np.repeat(pixels[:, :, :1], 3, axis=2)
    else:                   # RGB or RGBA
        pixels = pixels[:, :, :3]
    log.debug("read texture %s: %d x %d, %d channels", path, width, height, nch)
    return texture_from_image(pixels)


def _read_image_uint8(path: Path, shape, noise: CapturedStderrFd):
    """The pixels ``(height, width, nch)`` uint8 of an image, and its ``(width, height, nch)``."""
    oiio_error_text()                                 # forget any stale message
    config = oiio.ImageSpec()
    config.attribute("oiio:UnassociatedAlpha", 1)     # colours as stored, not multiplied by alpha
    inp = oiio.ImageInput.open(str(path), config)
    if inp is None:
        raise FileFormatError(path, f"cannot read the image: {oiio_error_text(noise=noise, default='unknown format')}")
    try:
        spec = inp.spec()
        width, height, depth, nch = spec.width, spec.height, spec.depth, spec.nchannels
        if not (1 <= width <= MAX_GRID_SIDE and 1 <= height <= MAX_GRID_SIDE and width * height <= MAX_GRID_SAMPLES):
            raise FileFormatError(path, f"image is {width} x {height} pixels; a texture is 1 to {MAX_GRID_SIDE} pixels "
                                        f"wide and high, at most {MAX_GRID_SAMPLES} pixels (a damaged header?)")
        if depth != 1:
            raise FileFormatError(path, f"image is a volume of {depth} slices; a texture is a 2-D image")
        if shape is not None and (height, width) != tuple(shape):
            raise FileFormatError(
                path, f"image is {width} x {height} pixels, but the scan grid NLG x NLT = {shape[0]} x {shape[1]} "
                      f"needs an image {shape[1]} wide and {shape[0]} high")
        if not 1 <= nch <= 4:
            raise FileFormatError(path, f"image has {nch} channels, expected RGB (or grey, grey+alpha, RGBA)")
        pixels = inp.read_image(0, 0, 0, nch, "uint8")
        if pixels is None:
            problem = oiio_error_text(inp, noise=noise, default=_DAMAGED)
            raise FileFormatError(path, f"cannot read the pixels: {problem}")
        pixels = np.asarray(pixels, dtype=np.uint8)
        if pixels.size != height * width * nch:
            raise FileFormatError(path, f"OpenImageIO gave {pixels.size} values for a {width} x {height} image with "
                                        f"{nch} channels")
        return pixels.reshape(height, width, nch), (width, height, nch)
    finally:
        inp.close()
        oiio_error_text(inp)                          # a message left behind would be printed at exit


def _write_error(path, what: str, detail: str) -> OSError:
    """The OSError of a failed image write: ``path``, what failed and OpenImageIO's (first) message."""
    import errno

    first, *more = detail.split("; ")  # a short write gives one message per buffer: the first says what happened
    return OSError(errno.EIO, f"{what} ({first}{'; ...' if more else ''})", os.fspath(path))


def write_image_checked(pixels: np.ndarray, tmp, path, spec, *, what: str = "image") -> None:
    """Write ``pixels`` ``(height, width, channels)`` to ``tmp`` with OpenImageIO, every call checked.

    OpenImageIO's PNG writer reports success after a short write (a full
    disk, a file-size limit) and keeps the failure in its error state; each
    call's result (and for PNG the error state) is checked, ``close`` runs
    even after a failure, and an ``OSError`` naming ``path`` (the file being
    made, of which ``tmp`` is the temporary) with OpenImageIO's message is
    raised.
    """
    # PNG's writer reports short writes only through its error state; TIFF's error state also holds notes
    # that do not make the file bad (libtiff's "failed TIFFWriteCustomDirectory() of the Exif data")
    state = Path(path).suffix.lower() == ".png"
    with CapturedStderrFd() as noise:
        oiio_error_text()                                    # forget any stale message
        out = oiio.ImageOutput.create(str(tmp))
        if out is None:
            raise _write_error(path, "cannot create an image writer", oiio_error_text(noise=noise))
        try:
            ok = bool(out.open(str(tmp), spec)) and not (state and out.has_error)
            ok = ok and bool(out.write_image(pixels)) and not (state and out.has_error)
        finally:
            closed = bool(out.close()) and not (state and out.has_error)  # also after a failure: released
        if not (ok and closed):
            raise _write_error(path, f"cannot write the {what}", oiio_error_text(out, noise=noise))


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
    spec = oiio.ImageSpec(nlt, nlg, 3, "uint8")
    if path.suffix.lower() in (".tif", ".tiff"):
        spec.attribute("compression", "zip")
    with atomic_path(path) as tmp:
        write_image_checked(texture_to_image(texture), tmp, path, spec)
    log.debug("wrote texture %s: %d x %d", path, nlt, nlg)
    return path
