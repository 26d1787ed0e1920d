"""Cyberware echo files: the cylindrical range scans of the paper (docs: formats/echo).

An echo file is an ASCII header followed at once by the radius table::

    Cyberware Digitizer Data
    NAME=...
    NLG=512
    LGINCR=12272          (microradians between longitudes)
    NLT=512
    LTINCR=800            (micrometres between latitudes)
    RSHIFT=3
    ...                   (more KEY=VALUE lines, kept verbatim)
    DATA=
    <NLG * NLT signed 16-bit big-endian integers>

The table is longitude-major: the value of sample ``(lg, lt)`` is at
``offset = lg * NLT + lt``.  ``value << RSHIFT`` is the radius in
micrometres; ``-32768`` marks a void sample (NaN in memory).  The colour map
(``COLOR=SGI``) is a separate image on the same grid, read with
:func:`facevis.io.texture.read_texture`.

Reading keeps every header field verbatim, in file order, in
:attr:`CylindricalScan.header`, and :func:`write_echo` reproduces a file it
read byte for byte.  Old files with the binary (non-portable) header are
recognized and refused.  The format and what is refused are described in
``docs/formats/echo.rst``.
"""

from __future__ import annotations

import logging
import math
import os
import re
from pathlib import Path

import numpy as np

from facevis.errors import FileFormatError, InputError
from facevis.files import atomic_path, open_regular_file
from facevis.io.scan import CylindricalScan, grid_problem, radius_problem

__all__ = [
    "ECHO_SIGNATURE",
    "ECHO_VOID",
    "MAX_HEADER_BYTES",
    "decode_radius",
    "echo_header",
    "encode_radius",
    "parse_echo_header",
    "read_echo",
    "read_echo_shape",
    "write_echo",
]

log = logging.getLogger(__name__)

#: The first line of every ASCII echo file.
ECHO_SIGNATURE = "Cyberware Digitizer Data"
#: The stored value of a void sample.
ECHO_VOID = -32768
#: The ``DATA=`` line must end within this many bytes (as in Cyberware's own reader).
MAX_HEADER_BYTES = 4096

_HEADER_END = b"\nDATA=\n"
_MANDATORY = ("NLG", "NLT", "LGINCR", "LTINCR", "RSHIFT")
_INTEGER_FIELDS = _MANDATORY + ("LGMIN", "LGMAX", "LTMIN", "LTMAX", "RMIN", "RMAX", "LGSHIFT")
# Offsets to the data that old binary headers carry, as a big-endian int32 at bytes 4..8.
_BINARY_HEADER_OFFSETS = (122, 114, 128)
# Order of the fields write_echo adds when the scan's header lacks them (Fran's order).
_CANONICAL_ORDER = ("NAME", "SPACE", "NLG", "LGINCR", "LGMIN", "LGMAX", "NLT", "LTINCR", "LTMIN", "LTMAX",
                    "RMIN", "RMAX", "RSHIFT", "LGSHIFT")
_INT16_MAX = 32767
# Header integers: optional sign and up to 10 decimal digits (Cyberware's are C ints), blanks around.
_INTEGER = re.compile(r"[ \t]*[+-]?[0-9]{1,10}[ \t\r]*")
_DECIMAL = re.compile(r"\s*[+-]?([0-9]+\.?[0-9]*|\.[0-9]+)([eE][+-]?[0-9]{1,3})?\s*")
#: Decimal fields facevis does not use but checks for damage: present, they must be in (0, 10000].
_SCALE_FIELDS = ("SCALE", "RPROP")
_MAX_SCALE = 10_000.0


# --------------------------------------------------------------------------------------------- kernels

def decode_radius(values: np.ndarray, rshift: int) -> np.ndarray:
    """Radii in mm from stored echo values (kernel).

    Parameters
    ----------
    values : ndarray of int16
        Stored values, any shape.
    rshift : int
        The header's RSHIFT: ``value << rshift`` is the radius in micrometres.

    Returns
    -------
    ndarray of float64
        ``(value << rshift) / 1000`` mm, NaN where ``value == -32768``.

    Examples
    --------
    >>> decode_radius(np.array([6439, -32768], dtype=np.int16), 3)
    array([51.512,    nan])
    """
    values = np.asarray(values)
    radius = values.astype(np.float64)
    radius *= float(1 << int(rshift))       # exact: small integers times a power of two
    radius /= 1000.0
    radius[values == ECHO_VOID] = np.nan
    return radius


def encode_radius(radius: np.ndarray, rshift: int, *, name: str = "scan") -> np.ndarray:
    """Stored echo values from radii in mm (kernel), the inverse of :func:`decode_radius`.

    The quantization is ``round(r_mm * 1000) >> rshift``: the radius is
    rounded to whole micrometres, then its low ``rshift`` bits are dropped (a
    floor), as Cyberware's ``PUTR`` does.  Decoding gives back the radius to
    within ``2**rshift`` micrometres, and exactly when it was decoded from an
    echo file with the same ``rshift``.

    Parameters
    ----------
    radius : ndarray of float
        Radii in mm, NaN for void samples.
    rshift : int
        Quantization shift, 0..15.
    name : str
        What to call the data in error messages (the target file).

    Returns
    -------
    ndarray of int16
        Stored values, ``-32768`` where the radius is NaN.

    Raises
    ------
    InputError
        When a radius is infinite or does not fit a signed 16-bit value
        after the shift (``|r| > 32767 << rshift`` micrometres).

    Examples
    --------
    >>> encode_radius(np.array([51.512, np.nan]), 3)
    array([  6439, -32768], dtype=int16)
    """
    radius = np.asarray(radius, dtype=np.float64)
    rshift = int(rshift)
    if not 0 <= rshift <= 15:
        raise InputError(f"{name}: rshift must be 0..15, got {rshift}")
    valid = ~np.isnan(radius)
    r = radius[valid]
    out = np.full(radius.shape, ECHO_VOID, dtype=np.int16)
    if r.size == 0:
        return out
    if not np.all(np.isfinite(r)):
        raise InputError(f"{name}: radius holds infinite values; void samples must be NaN")
    limit_um = _INT16_MAX << rshift
    microns = np.rint(r * 1000.0)
    lo, hi = float(microns.min()), float(microns.max())
    if hi >= limit_um + (1 << rshift) or lo < -limit_um:
        bad = hi / 1000.0 if hi >= limit_um + (1 << rshift) else lo / 1000.0
        raise InputError(
            f"{name}: radius {bad:.3f} mm does not fit the echo format's signed 16-bit values with "
            f"RSHIFT={rshift} (|r| at most {limit_um / 1000.0:.3f} mm); use a larger rshift")
    out[valid] = (microns.astype(np.int64) >> rshift).astype(np.int16)
    return out


# --------------------------------------------------------------------------------------------- header

def _int_field(header: dict, key: str, path) -> int:
    value = header[key]
    if not _INTEGER.fullmatch(value):
        raise FileFormatError(path, f"header field {key}={_short(value)} is not an integer (of at most 10 digits)")
    return int(value.strip(" \t\r"))


def _short(value: str, limit: int = 40) -> str:
    text = repr(value)
    return text if len(text) <= limit else text[:limit - 4] + "...'"


def parse_echo_header(buf: bytes, path: str | os.PathLike = "<bytes>") -> tuple[dict, int]:
    r"""Parse the ASCII header at the start of an echo file.

    Parameters
    ----------
    buf : bytes
        The start of the file (at least the header; more is fine).
    path : str or os.PathLike
        The file's name, for error messages.

    Returns
    -------
    header : dict of str to str
        Every ``KEY=VALUE`` field, verbatim, in file order.
    data_offset : int
        Where the radius table starts (just after ``DATA=\n``).

    Raises
    ------
    FileFormatError
        When the signature is missing (with a specific message for old
        binary-header files), no ``DATA=`` line ends within the first
        4096 bytes, or a line is not ``KEY=VALUE``.

    Examples
    --------
    >>> parse_echo_header(b"Cyberware Digitizer Data\nNLG=2\nDATA=\n\x80\x00")
    ({'NLG': '2'}, 37)
    """
    sig = ECHO_SIGNATURE.encode("ascii") + b"\n"
    if not buf.startswith(sig):
        if len(buf) >= 8 and int.from_bytes(buf[4:8], "big", signed=True) in _BINARY_HEADER_OFFSETS:
            offset = int.from_bytes(buf[4:8], "big", signed=True)
            raise FileFormatError(
                path, f"old Cyberware file with a binary header (data offset {offset} at bytes 4-8); binary "
                      f"headers are not supported: convert it to the ASCII echo format "
                      f"(first line {ECHO_SIGNATURE!r})")
        raise FileFormatError(path, f"not a Cyberware echo file: the first line is not {ECHO_SIGNATURE!r}")
    end = buf.find(_HEADER_END, 0, MAX_HEADER_BYTES)
    if end < 0:
        raise FileFormatError(path, f"damaged echo header: no 'DATA=' line within the first {MAX_HEADER_BYTES} "
                                    f"bytes (the file may be truncated)")
    text = buf[len(sig):end].decode("latin-1")
    header: dict[str, str] = {}
    for n, line in enumerate(text.split("\n") if text else [], start=2):
        key, eq, value = line.partition("=")
        if not eq or not key:
            raise FileFormatError(path, f"damaged echo header: line {n} {line!r} is not KEY=VALUE")
        if key in header:
            raise FileFormatError(path, f"damaged echo header: field {key} appears twice (line {n})")
        header[key] = value
    return header, end + len(_HEADER_END)


def _grid_from_header(header: dict, path) -> dict:
    """Validated numeric grid parameters of a parsed header."""
    missing = [k for k in _MANDATORY if k not in header]
    if missing:
        raise FileFormatError(path, f"damaged echo header: mandatory field(s) {', '.join(missing)} missing "
                                    f"(expected {', '.join(_MANDATORY)})")
    v = {k: _int_field(header, k, path) for k in _INTEGER_FIELDS if k in header}
    for key in ("NLG", "NLT", "LGINCR", "LTINCR"):
        if v[key] <= 0:
            raise FileFormatError(path, f"damaged echo header: {key}={header[key]!r} must be positive")
    labels = {"nlg": f"NLG={v['NLG']}", "nlt": f"NLT={v['NLT']}", "lgincr": f"LGINCR={v['LGINCR']} urad",
              "ltincr": f"LTINCR={v['LTINCR']} um"}
    problem = grid_problem(v["NLG"], v["NLT"], v["LGINCR"] * 1e-6, v["LTINCR"] / 1000.0, labels)
    if problem:
        raise FileFormatError(path, f"implausible echo header: {problem}")
    if not 0 <= v["RSHIFT"] <= 15:
        raise FileFormatError(path, f"damaged echo header: RSHIFT={header['RSHIFT']!r} must be 0..15")
    for key in _SCALE_FIELDS:
        if key in header:
            text = header[key]
            value = float(text) if _DECIMAL.fullmatch(text) else math.nan
            if not 0.0 < value <= _MAX_SCALE:
                raise FileFormatError(path, f"damaged echo header: {key}={_short(text)} must be a number above 0 and "
                                            f"at most {_MAX_SCALE:g} (100.00 in Cyberware's files)")
    space = header.get("SPACE", "CYLINDRICAL").strip()
    if space != "CYLINDRICAL":
        raise FileFormatError(path, f"SPACE={space!r}: only CYLINDRICAL echo scans are supported")
    windows = {}
    for axis, n in (("LG", v["NLG"]), ("LT", v["NLT"])):
        lo, hi = v.get(f"{axis}MIN", 0), v.get(f"{axis}MAX", n - 1)
        if not 0 <= lo <= hi <= n - 1:
            raise FileFormatError(path, f"damaged echo header: window {axis}MIN..{axis}MAX = {lo}..{hi} "
                                        f"is not inside the grid 0..{n - 1}")
        windows[axis.lower()] = (lo, hi)
    return {"nlg": v["NLG"], "nlt": v["NLT"], "lgincr": v["LGINCR"] * 1e-6, "ltincr": v["LTINCR"] / 1000.0,
            "rshift": v["RSHIFT"], "lg_window": windows["lg"], "lt_window": windows["lt"]}


# --------------------------------------------------------------------------------------------- read

def _read_head(fh, path: Path) -> tuple[dict, int, dict]:
    """``(header, data offset, grid)`` of an open echo file, from its first bytes."""
    head = fh.read(MAX_HEADER_BYTES + len(_HEADER_END))
    header, offset = parse_echo_header(head, path)
    return header, offset, _grid_from_header(header, path)


def read_echo_shape(path: str | os.PathLike) -> tuple[int, int, float, float]:
    """The grid of an echo file from its header alone (the radius table is not read).

    Parameters
    ----------
    path : str or os.PathLike

    Returns
    -------
    tuple of (int, int, float, float)
        ``(nlg, nlt, lgincr, ltincr)``: samples in longitude and latitude,
        and the steps in radians and mm, as :func:`read_echo` gives them.

    Raises
    ------
    FileFormatError
        As :func:`read_echo` for the header (missing file, not a regular
        file, binary or damaged header, an implausible grid).

    Examples
    --------
    >>> from pathlib import Path
    >>> import facevis
    >>> read_echo_shape(Path(facevis.__file__).parents[1] / "sample_data" / "fran" / "fran_cut.echo")
    (512, 512, 0.012272, 0.8)
    """
    path = Path(path)
    with open_regular_file(path, "an echo file") as fh:
        try:
            _, _, grid = _read_head(fh, path)
        except OSError as exc:
            raise FileFormatError(path, f"cannot read the file ({exc.strerror or exc})") from None
    return grid["nlg"], grid["nlt"], grid["lgincr"], grid["ltincr"]


def read_echo(path: str | os.PathLike, *, texture: str | os.PathLike | None = None,
              trailing: str = "error") -> CylindricalScan:
    """Read a Cyberware echo file.

    Parameters
    ----------
    path : str or os.PathLike
        The echo file (ASCII header).
    texture : str or os.PathLike, optional
        The scan's colour map (any image OpenImageIO reads, in the file
        layout of :mod:`facevis.io.texture`), attached as ``scan.texture``.
    trailing : {'error', 'warn'}
        What to do with bytes after the ``NLG * NLT`` values: ``'error'``
        (the default) refuses the file, since extra data usually means a
        damaged header; ``'warn'`` logs a warning and ignores them.

    Returns
    -------
    CylindricalScan
        Radius in mm (NaN for void), ``lgincr = LGINCR * 1e-6`` rad,
        ``ltincr = LTINCR / 1000`` mm, windows from LGMIN..LGMAX and
        LTMIN..LTMAX (the whole grid when absent), ``rshift`` from RSHIFT,
        ``header`` with every field verbatim, ``name`` the file stem.

    Raises
    ------
    FileFormatError
        Missing file, binary header, damaged header (missing NLG, NLT,
        LGINCR, LTINCR or RSHIFT, a non-integer value, no ``DATA=`` line
        within 4096 bytes), data shorter than the header says, or trailing
        bytes with ``trailing='error'``; the message names the file.

    Examples
    --------
    >>> from pathlib import Path
    >>> import facevis
    >>> fran = Path(facevis.__file__).parents[1] / "sample_data" / "fran" / "fran_cut.echo"
    >>> scan = read_echo(fran)
    >>> scan.radius.shape, scan.n_valid
    ((512, 512), 115164)
    """
    if trailing not in ("error", "warn"):
        raise InputError(f"trailing must be 'error' or 'warn', got {trailing!r}")
    path = Path(path)
    with open_regular_file(path, "an echo file") as fh:
        try:
            size = os.fstat(fh.fileno()).st_size
            header, offset, grid = _read_head(fh, path)
            nlg, nlt = grid["nlg"], grid["nlt"]
            need = nlg * nlt * 2
            have = size - offset
            if have < need:
                raise FileFormatError(path, f"truncated echo data: {have} bytes after the header, NLG={nlg} x "
                                            f"NLT={nlt} needs {need}")
            if have > need:
                msg = (f"{have - need} bytes after the {need} data bytes that NLG={nlg} x NLT={nlt} ask for "
                       f"(damaged header or foreign data)")
                if trailing == "error":
                    raise FileFormatError(path, msg + "; pass trailing='warn' to read the grid anyway")
                log.warning("%s: %s; ignored", path, msg)
            fh.seek(offset)
            data = fh.read(need)
        except OSError as exc:
            raise FileFormatError(path, f"cannot read the file ({exc.strerror or exc})") from None
    if len(data) < need:
        raise FileFormatError(path, f"truncated echo data: {len(data)} bytes after the header (the file shrank while "
                                    f"it was read), NLG={nlg} x NLT={nlt} needs {need}")
    values = np.frombuffer(data, dtype=">i2", count=nlg * nlt).reshape(nlg, nlt)
    radius = decode_radius(values, grid["rshift"])
    problem = radius_problem(radius)
    if problem:
        raise FileFormatError(path, f"implausible echo data: {problem}")
    tex = None
    if texture is not None:
        from facevis.io.texture import read_texture

        tex = read_texture(texture, shape=(nlg, nlt))
    log.debug("read %s: %d x %d, header %d bytes", path, nlg, nlt, offset)
    return CylindricalScan(radius=radius, lgincr=grid["lgincr"], ltincr=grid["ltincr"],
                           lg_window=grid["lg_window"], lt_window=grid["lt_window"], header=header,
                           texture=tex, name=path.stem, rshift=grid["rshift"])


# --------------------------------------------------------------------------------------------- write

def _keep_or(header: dict, key: str, value: int) -> str:
    """The header's verbatim string when it already holds ``value``, else ``str(value)``."""
    old = header.get(key)
    if old is not None:
        try:
            if int(old) == value:
                return old
        except ValueError:
            pass
    return str(value)


def echo_header(scan: CylindricalScan, *, stored: np.ndarray | None = None) -> dict:
    """The header :func:`write_echo` writes for ``scan``.

    Fields that describe the grid are derived from the scan: NLG, NLT,
    LGINCR (``round(lgincr * 1e6)``), LTINCR (``round(ltincr * 1000)``),
    RSHIFT, LGMIN/LGMAX/LTMIN/LTMAX (the windows), SPACE (CYLINDRICAL).
    RMIN/RMAX (micrometres) are kept when they still bound the stored
    radii, otherwise they become the data's minimum and maximum (what
    Cyberware's ``rminmax`` wrote).  A field whose value is unchanged keeps
    its verbatim text.  Every other field is kept as it is, in order;
    fields missing from ``scan.header`` are appended in the order of Fran's
    header (NAME from ``scan.name``, and ``LGSHIFT=0``, which Cyberware's
    own reader requires).

    Parameters
    ----------
    scan : CylindricalScan
    stored : ndarray of int16, optional
        The values :func:`encode_radius` gives for the scan (computed when
        not given).

    Returns
    -------
    dict of str to str

    Examples
    --------
    >>> import numpy as np
    >>> from facevis import CylindricalScan
    >>> scan = CylindricalScan(np.full((4, 3), 100.0), lgincr=np.pi / 2, ltincr=1.0, name="demo", rshift=2)
    >>> echo_header(scan)["LGINCR"], echo_header(scan)["RMAX"]
    ('1570796', '100000')
    """
    if stored is None:
        stored = encode_radius(scan.radius, scan.rshift, name=scan.name or "scan")
    old = dict(scan.header)
    for key, value in old.items():
        if not isinstance(key, str) or not isinstance(value, str):
            raise InputError(f"scan {scan.name!r}: header fields must be str=str, got {key!r}={value!r}")
        if not key or "=" in key or "\n" in key or "\n" in value or key == "DATA":
            raise InputError(f"scan {scan.name!r}: header field {key!r}={value!r} cannot be written "
                             f"(keys need no '=' and no newline, values no newline, DATA is reserved)")
    lgincr_urad = round(scan.lgincr * 1e6)
    ltincr_um = round(scan.ltincr * 1000.0)
    if lgincr_urad <= 0 or ltincr_um <= 0:
        raise InputError(f"scan {scan.name!r}: lgincr {scan.lgincr} rad and ltincr {scan.ltincr} mm must be at "
                         f"least 1 microradian and 1 micrometre")
    if abs(lgincr_urad * 1e-6 - scan.lgincr) > 1e-9 or abs(ltincr_um / 1000.0 - scan.ltincr) > 1e-9:
        log.warning("scan %r: lgincr %.9g rad / ltincr %.9g mm rounded to LGINCR=%d urad / LTINCR=%d um",
                    scan.name, scan.lgincr, scan.ltincr, lgincr_urad, ltincr_um)
    valid = stored != ECHO_VOID
    if np.any(valid):
        um = stored[valid].astype(np.int64) << scan.rshift
        dmin, dmax = int(um.min()), int(um.max())
    else:
        dmin = dmax = 0
    new = {
        "NAME": old.get("NAME", scan.name or "Unnamed"),
        "SPACE": old["SPACE"] if old.get("SPACE", "").strip() == "CYLINDRICAL" else "CYLINDRICAL",
        "NLG": _keep_or(old, "NLG", scan.nlg),
        "LGINCR": _keep_or(old, "LGINCR", lgincr_urad),
        "LGMIN": _keep_or(old, "LGMIN", int(scan.lg_window[0])),
        "LGMAX": _keep_or(old, "LGMAX", int(scan.lg_window[1])),
        "NLT": _keep_or(old, "NLT", scan.nlt),
        "LTINCR": _keep_or(old, "LTINCR", ltincr_um),
        "LTMIN": _keep_or(old, "LTMIN", int(scan.lt_window[0])),
        "LTMAX": _keep_or(old, "LTMAX", int(scan.lt_window[1])),
        "RSHIFT": _keep_or(old, "RSHIFT", int(scan.rshift)),
        "LGSHIFT": old.get("LGSHIFT", "0"),
    }
    for key, lo_ok in (("RMIN", True), ("RMAX", False)):
        try:
            value = int(old[key])
            bounds = value <= dmin if lo_ok else dmax <= value <= (_INT16_MAX << scan.rshift)
        except (KeyError, ValueError):
            bounds = False
        new[key] = old[key] if bounds else str(dmin if lo_ok else dmax)
    header = {key: new.get(key, value) for key, value in old.items()}
    for key in _CANONICAL_ORDER:
        header.setdefault(key, new[key])
    return header


def write_echo(scan: CylindricalScan, path: str | os.PathLike) -> Path:
    """Write a scan as a Cyberware echo file (atomically).

    The header is :func:`echo_header` of the scan, so a scan read with
    :func:`read_echo` is written back byte for byte.  Radii are quantized
    as ``round(r_mm * 1000) >> rshift`` (see :func:`encode_radius`); void
    samples (NaN) are stored as -32768.  The texture is not part of the
    echo file: write it with :func:`facevis.io.texture.write_texture`.

    Parameters
    ----------
    scan : CylindricalScan
    path : str or os.PathLike
        The file to write; its folder is created if needed.

    Returns
    -------
    pathlib.Path
        ``path``.

    Raises
    ------
    InputError
        A radius that does not fit 16 bits with the scan's ``rshift``, a
        header field that cannot be written, a header longer than
        4096 bytes, or a scan :func:`read_echo` would refuse (an
        implausible grid, no positive radius: see
        :func:`facevis.io.scan.grid_problem` and
        :func:`facevis.io.scan.radius_problem`).  Nothing is written.

    Examples
    --------
    >>> import numpy as np, tempfile, pathlib
    >>> from facevis import CylindricalScan
    >>> scan = CylindricalScan(np.full((8, 4), 100.0), lgincr=2 * np.pi / 8, ltincr=0.8, rshift=3)
    >>> out = write_echo(scan, pathlib.Path(tempfile.mkdtemp()) / "demo.echo")
    >>> float(read_echo(out).radius[0, 0])
    100.0
    """
    path = Path(path)
    name = str(path)
    stored = encode_radius(scan.radius, scan.rshift, name=name)
    header = echo_header(scan, stored=stored)
    try:                                    # what facevis writes, it reads back: the reader's checks, first
        _grid_from_header(header, name)
        problem = radius_problem(decode_radius(stored, scan.rshift))
    except FileFormatError as exc:
        problem = exc.problem
    if problem:
        raise InputError(f"{name}: scan {scan.name!r} cannot be written, since read_echo would refuse it: {problem}")
    lines = [ECHO_SIGNATURE] + [f"{k}={v}" for k, v in header.items()] + ["DATA=", ""]
    try:
        head = "\n".join(lines).encode("latin-1")
    except UnicodeEncodeError as exc:
        raise InputError(f"{name}: header text is not Latin-1 ({exc.reason} at {exc.start})") from None
    if len(head) > MAX_HEADER_BYTES:
        raise InputError(f"{name}: the header would be {len(head)} bytes; echo readers stop looking for DATA= "
                         f"after {MAX_HEADER_BYTES}")
    data = stored.astype(">i2", copy=False).tobytes()
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        fh.write(head)
        fh.write(data)
    log.debug("wrote %s: %d x %d", path, scan.nlg, scan.nlt)
    return path

