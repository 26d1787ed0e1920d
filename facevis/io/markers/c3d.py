"""C3D marker files, the biomechanics standard, read and written through `ezc3d <https://github.com/pyomeca/ezc3d>`_.

POINT:UNITS (``mm``, ``cm`` or ``m``) is converted to mm; a sample is missing when its residual
is negative or its coordinates are NaN.  A C3D file is checked byte by byte as ezc3d 1.7 will
read it before ezc3d sees it (:func:`read_c3d`): ezc3d decides what the file holds, facevis
refuses what would make it hang, crash or read short.  Described in ``docs/formats/markers.rst``;
:func:`facevis.io.markers.read_markers` and :func:`~facevis.io.markers.write_markers` choose this
module for ``.c3d``.
"""

from __future__ import annotations

import logging
import math
import mmap
import os
import struct
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from facevis.errors import FileFormatError, InputError
from facevis.io.markers.core import (
    MAX_MARKERS,
    MM_PER_UNIT,
    POSITION_EXPECTED,
    MarkerData,
    canonical_units,
    check_extent,
    check_rate,
    check_time,
    implausible,
    open_marker_file,
)

__all__ = ["C3D_MAX_ANALOG_SAMPLES", "C3D_MAX_FRAMES", "C3D_MAX_POINT_SAMPLES", "read_c3d", "write_c3d"]

log = logging.getLogger(__name__)

#: The most point samples (frames x points) of a C3D file: ezc3d keeps about 200 bytes per point
#: sample in memory, so 5e7 samples are about 10 GB (763 points for 65535 frames).
C3D_MAX_POINT_SAMPLES = 50_000_000
#: The most analog samples (frames x analog subframes x channels, at least one channel counted)
#: of a C3D file: ezc3d keeps about 20 bytes per analog sample, so 5e8 are about 10 GB.
C3D_MAX_ANALOG_SAMPLES = 500_000_000
#: The most frames facevis writes to a C3D file (the 16-bit frame count of the C3D header).
C3D_MAX_FRAMES = 65535

#: POINT parameters that list points which are model outputs, not markers (Vicon Nexus, Plug-in Gait).
_NON_MARKER_POINT_GROUPS = ("ANGLES", "FORCES", "MOMENTS", "POWERS", "SCALARS", "REACTIONS")

_C3D_PROCESSORS = {84: "Intel", 85: "DEC", 86: "MIPS"}
_C3D_TYPES = {-1: "char", 1: "byte", 2: "int", 4: "float"}
#: ezc3d walks a parameter with a zero dimension through the dimensions before it: refuse more
#: steps than this (real files have a few hundred at most).
_C3D_MAX_EMPTY_WALK = 1 << 20


@dataclass(frozen=True)
class _C3DLayout:
    """What ezc3d 1.7 will read from a C3D file, worked out from its bytes before ezc3d reads it."""

    n_frames: int        # the frames ezc3d reads
    n_points: int        # POINT:USED
    rate_hz: float       # the point rate ezc3d reports
    to_end: bool         # frames are read to the end of the file (header count 65535, Vicon convention)
    processor: str


def _int8(byte: int) -> int:
    return byte - 256 if byte > 127 else byte


class _C3DParameters:
    """The parameter records of a C3D file, walked as ezc3d 1.7 walks them (``Parameters::Parameters``).

    ezc3d reads records back to back from byte 4 of the parameter section: it stops at a record
    whose name length is 0 or whose offset to the next record is 0, and otherwise requires the
    offset to point just past the record (else it raises "The format is not standard").  Here every
    record is also checked to lie inside the file, and every count ezc3d would act on to be sane,
    because ezc3d itself loops forever, crashes or allocates gigabytes on a record that runs past the
    end of the file, a negative description length, a negative or missing dimension, or a zero
    dimension behind huge ones.
    """

    def __init__(self, path: Path, raw, start: int, dec: bool):
        self.path, self.raw, self.dec = path, raw, dec
        self.groups: dict[int, str] = {}                                   # group id -> name
        self.params: dict[tuple[int, str], tuple[int, tuple[int, ...], int]] = {}  # -> (type, dims, data offset)
        size = len(raw)
        pos = start + 4

        def need(end: int, what: str) -> None:
            if end > size:
                raise FileFormatError(path, f"truncated C3D file: {what} at byte {pos} runs past the end of the "
                                            f"{size}-byte file")

        while True:
            if pos >= size:
                raise FileFormatError(path, f"truncated C3D file: the parameter section is cut at byte {pos}, the end "
                                            "of the file (expected another record or the end of the section)")
            n_chars = _int8(raw[pos])
            if n_chars == 0:
                self.end = pos + 1
                break
            need(pos + 2, "a parameter record")
            gid = _int8(raw[pos + 1])
            if gid == 0:
                raise FileFormatError(path, f"damaged C3D parameter record at byte {pos}: group id 0")
            name_end = pos + 2 + abs(n_chars)
            need(name_end + 2, "a parameter record")
            name = bytes(raw[pos + 2:name_end]).split(b"\0", 1)[0].decode("latin-1")
            (offset,) = struct.unpack_from("<H", raw, name_end)
            body = name_end + 2
            if gid < 0:
                desc = body
            else:
                need(body + 2, f"the parameter record {name!r}")
                ptype, ndims = _int8(raw[body]), _int8(raw[body + 1])
                if ptype not in _C3D_TYPES:
                    raise FileFormatError(path, f"damaged C3D parameter {name!r} at byte {pos}: type {ptype}, "
                                                "expected -1 (char), 1 (byte), 2 (int) or 4 (float)")
                if ndims < 0 or (ndims == 0 and ptype == -1):
                    raise FileFormatError(path, f"damaged C3D parameter {name!r} at byte {pos}: {ndims} dimensions "
                                                f"for a {_C3D_TYPES[ptype]} parameter (ezc3d cannot read it)")
                need(body + 2 + ndims, f"the parameter record {name!r}")
                dims = tuple(raw[body + 2:body + 2 + ndims]) or (1,)
                if 0 in dims and math.prod(dims[:dims.index(0)]) > _C3D_MAX_EMPTY_WALK:
                    raise FileFormatError(path, f"damaged C3D parameter {name!r} at byte {pos}: dimensions {dims}")
                data = body + 2 + ndims
                desc = data + abs(ptype) * math.prod(dims)
                need(desc, f"the parameter record {name!r}")
            need(desc + 1, f"the record {name!r}")
            n_desc = _int8(raw[desc])
            if n_desc < 0:
                raise FileFormatError(path, f"C3D parameter record {name!r} at byte {pos} declares a description of "
                                            f"{n_desc + 256} characters; ezc3d reads at most 127")
            record_end = desc + 1 + n_desc
            need(record_end, f"the record {name!r}")
            if gid < 0:
                self.groups[-gid] = name
            else:
                self.params[(gid, name)] = (ptype, dims, data)
            if offset == 0:
                self.end = record_end
                break
            if name_end + offset != record_end:
                raise FileFormatError(path, f"damaged C3D parameter section: the record {name!r} at byte {pos} ends "
                                            f"at byte {record_end} but points to the next one at byte "
                                            f"{name_end + offset} (ezc3d reads records only back to back)")
            pos = record_end

    def has_group(self, group: str) -> bool:
        return group in self.groups.values()

    def _entry(self, group: str, name: str):
        ids = [gid for gid, g in self.groups.items() if g == group]
        return self.params.get((min(ids), name)) if ids else None

    def values(self, group: str, name: str, kinds: tuple[int, ...]) -> list | None:
        """The values of a numeric parameter, None when absent; refused when of another type."""
        entry = self._entry(group, name)
        if entry is None:
            return None
        ptype, dims, data = entry
        n = math.prod(dims)
        if n and ptype not in kinds:
            raise FileFormatError(self.path, f"the C3D parameter {group}:{name} is of type {_C3D_TYPES[ptype]}; "
                                             f"ezc3d reads it as {' or '.join(_C3D_TYPES[k] for k in kinds)}")
        if ptype == 4:
            return [self._float(data + 4 * k) for k in range(n)]
        if ptype == 2:
            return list(struct.unpack_from(f"<{n}h", self.raw, data))
        return [_int8(b) for b in self.raw[data:data + n]]

    def first(self, group: str, name: str, kinds: tuple[int, ...], default):
        """The first value of a parameter ezc3d reads as a single number (absent: ezc3d's default)."""
        values = self.values(group, name, kinds)
        if values is None:
            return default
        if not values:
            raise FileFormatError(self.path, f"the C3D parameter {group}:{name} holds no value (ezc3d needs one)")
        return values[0]

    def series(self, group: str, name: str, kinds: tuple[int, ...], default: list) -> list:
        """``NAME`` (``default`` when absent), ``NAME2``, ``NAME3``, ... concatenated.

        As ezc3d reads POINT:SCALE or ANALOG:OFFSET.
        """
        first = self.values(group, name, kinds)
        out = list(default if first is None else first)
        k = 2
        while (more := self.values(group, f"{name}{k}", kinds)) is not None:
            out += more
            k += 1
        return out

    def _float(self, at: int) -> float:
        return _c3d_float(self.raw, at, self.dec)


def _c3d_float(raw, at: int, dec: bool) -> float:
    """A 32-bit float of a C3D file: IEEE little-endian, or DEC converted as ezc3d's ``c3d::readFloat`` does."""
    b = bytes(raw[at:at + 4])
    if dec:
        b = bytes((b[2], b[3], b[0], (b[1] - 1) & 0xFF if b[1] else 0))
    return struct.unpack("<f", b)[0]


def _c3d_layout(path: Path, raw) -> _C3DLayout:
    """What ezc3d 1.7 will read from a C3D file; refuse what would hang or crash it, or be read short.

    Also refuses what is implausible (the point rate, the frame and sample counts).

    Mirrors ezc3d 1.7.2: ``Header::read`` (header words, 1-based frame numbers), ``Parameters::
    Parameters`` and ``setMandatoryParameters`` (record walk, defaults, POINT:FRAMES read as 16-bit
    unsigned), ``c3d::updateHeader`` (POINT:FRAMES overrides the header's frame count when not 0;
    POINT:RATE overrides the header's rate unless 0; analog samples per frame from ANALOG:RATE /
    POINT:RATE; POINT:USED and ANALOG:USED override the header's counts) and ``DataNS::Data::Data``
    (data read from the header's data block, ``(first, last)`` frames, or to the end of the file when
    the count is 65535 and there is no ROTATION group; point values are float when their POINT:SCALE
    is negative, analog values when the header's scale factor is).  TRIAL:ACTUAL_START_FIELD /
    ACTUAL_END_FIELD and POINT:LONG_FRAMES are not used by ezc3d, and not here.
    """
    size = len(raw)
    if size == 0:
        raise FileFormatError(path, "the file is empty")
    if size < 512 or raw[1] != 0x50 or raw[0] == 0:
        raise FileFormatError(path, "not a C3D file (no C3D header: byte 1 should give the parameter block and "
                                    "byte 2 be 0x50)")
    if raw[0] < 2:
        raise FileFormatError(path, f"damaged C3D header: the parameter section is at block {raw[0]}, inside the "
                                    "header (expected block 2 or later)")
    start = (raw[0] - 1) * 512
    if size < start + 4:
        raise FileFormatError(path, f"truncated C3D file: the parameter section (block {raw[0]}, byte {start}) lies "
                                    f"outside the {size}-byte file")
    processor = raw[start + 3]
    if processor == 86:
        raise FileFormatError(path, "MIPS (big-endian) C3D file: ezc3d 1.7 does not read this processor type; "
                                    "expected an Intel or DEC C3D file (convert it with the capture software)")
    if processor not in _C3D_PROCESSORS:
        raise FileFormatError(path, f"damaged C3D file: unknown processor type {processor} in the parameter "
                                    "section (expected 84 Intel, 85 DEC or 86 MIPS)")
    dec = processor == 85
    params = _C3DParameters(path, raw, start, dec)

    header_first, header_last, data_block, header_apf = (struct.unpack_from("<H", raw, k)[0] for k in (6, 8, 16, 18))
    header_scale, header_rate = _c3d_float(raw, 12, dec), _c3d_float(raw, 20, dec)
    integer, real = (1, 2), (4,)

    n_points = params.first("POINT", "USED", integer, 0)
    if not 1 <= n_points <= MAX_MARKERS:
        raise FileFormatError(path, f"the C3D file holds {n_points} 3-D points (POINT:USED); expected 1 to "
                                    f"{MAX_MARKERS} markers")
    frames_param = params.values("POINT", "FRAMES", integer)
    frames = params.first("POINT", "FRAMES", integer, 0)
    if frames < 0 or (frames_param is not None and len(frames_param) > 1):
        frames &= 0xFFFF                                  # setMandatoryParameters: a 16-bit unsigned count

    point_rate = params.first("POINT", "RATE", real, 0.0)
    rate = header_rate if point_rate == 0 else point_rate
    check_rate(path, rate, "the C3D point rate (POINT:RATE, else the header's rate)")

    # Analog samples per point frame and channels, as c3d::updateHeader settles them.
    analog_per_frame = header_apf
    if point_rate >= 1:
        analog_rate = params.first("ANALOG", "RATE", real, 0.0)
        ratio = analog_rate / point_rate
        if not (math.isfinite(ratio) and 0 <= ratio <= 65535):
            raise FileFormatError(path, f"ANALOG:RATE {analog_rate!r} Hz is {ratio!r} times POINT:RATE; expected "
                                        "0 to 65535 analog samples per point frame")
        if int(ratio) != header_apf and not (header_apf == 1 and params.has_group("SHADOW")):
            analog_per_frame = int(ratio)
    analog_used = params.first("ANALOG", "USED", integer, 0)
    if analog_used < 0:
        raise FileFormatError(path, f"ANALOG:USED is {analog_used}; expected a number of analog channels >= 0")
    n_channels = analog_used if analog_per_frame else 0
    params.first("ANALOG", "GEN_SCALE", real, 1.0)
    params.series("ANALOG", "OFFSET", integer, [])
    rotations = params.has_group("ROTATION")

    # The frames ezc3d reads: POINT:FRAMES if not 0, else the header's (1-based) first..last.
    if frames:
        n_frames, source = frames, f"POINT:FRAMES = {frames}"
    else:
        first = header_first - 1 if header_first else 0
        last = header_last - 1 if header_last and header_first else header_last
        n_frames, source = last - first + 1, f"the header's frames {header_first} to {header_last}"
        if n_frames <= 0:
            raise FileFormatError(path, f"damaged C3D header: first frame {header_first} after last frame "
                                        f"{header_last}, and POINT:FRAMES is 0")
    to_end = n_frames == 0xFFFF and not rotations

    scales = params.series("POINT", "SCALE", real, [-1.0])
    if not scales:
        raise FileFormatError(path, "the C3D parameter POINT:SCALE holds no value (ezc3d needs one)")
    point_bytes = sum(16 if (scales[k] if k < len(scales) else scales[0]) < 0 else 8 for k in range(n_points))
    analog_bytes = analog_per_frame * n_channels * (4 if header_scale < 0 else 2)
    frame_bytes = point_bytes + analog_bytes

    if data_block < 2:
        raise FileFormatError(path, f"damaged C3D header: the data start at block {data_block} (expected block 3 "
                                    "or later, after the parameter section)")
    data_start = (data_block - 1) * 512
    available = max(size - data_start, 0) // frame_bytes
    if to_end:
        n_frames = available
    data_end = data_start + n_frames * frame_bytes
    if data_start < params.end and data_end > start:
        raise FileFormatError(path, f"damaged C3D file: the data section (block {data_block}, byte {data_start}) "
                                    f"overlaps the parameter section (bytes {start}-{params.end})")
    if n_frames == 0:
        raise FileFormatError(path, "the C3D file holds zero frames")
    if available < n_frames:
        raise FileFormatError(path, f"truncated C3D file: ezc3d would read {n_frames} frames ({source}); the data "
                                    f"section (from byte {data_start}, {frame_bytes} bytes a frame) holds at most "
                                    f"{available}")
    check_extent(path, n_frames, n_points, rate, "the C3D file holds", C3D_MAX_POINT_SAMPLES)
    analog_samples = n_frames * analog_per_frame * max(n_channels, 1)
    if analog_samples > C3D_MAX_ANALOG_SAMPLES:
        raise FileFormatError(path, f"the C3D file holds {analog_samples} analog samples ({analog_per_frame} per "
                                    f"frame); expected at most {C3D_MAX_ANALOG_SAMPLES:.3g}")
    if n_channels:                      # ezc3d indexes one scale and one offset per channel
        shadow = params.has_group("SHADOW")
        for name, kinds in (("SCALE", real), ("OFFSET", integer)):
            held = len(params.series("ANALOG", name, kinds, []))
            if held < n_channels and not (shadow and held == 0):
                raise FileFormatError(path, f"the C3D parameter ANALOG:{name} holds {held} values for {n_channels} "
                                            "analog channels (ANALOG:USED); expected one per channel")
    if rotations:
        _check_c3d_rotations(path, params, n_frames, rate, size)
    return _C3DLayout(n_frames, n_points, rate, to_end, _C3D_PROCESSORS[processor])


def _check_c3d_rotations(path: Path, params: _C3DParameters, n_frames: int, rate: float, size: int) -> None:
    """The ROTATION section ezc3d reads after the points (``RotationNS::Info``, ``DataNS::Data::Data``).

    ezc3d 1.7 writes an empty ROTATION group (USED 0) into every file.  When the section starts past the
    end of the file ezc3d reads none; otherwise, per frame, RATIO subframes of USED rotations of 17
    floats each.  Rotation samples are bounded like point samples (:data:`C3D_MAX_POINT_SAMPLES`).
    """
    integer = (1, 2)
    block = params.first("ROTATION", "DATA_START", integer, None)
    used = params.first("ROTATION", "USED", integer, None)
    if params.values("ROTATION", "RATIO", integer) is not None:
        ratio = params.first("ROTATION", "RATIO", integer, None)
    else:
        ratio_rate = params.first("ROTATION", "RATE", (4,), None)
        ratio = None if ratio_rate is None else ratio_rate / rate
    if block is None or used is None or ratio is None:
        return                          # ezc3d raises a clear error itself
    # ezc3d's Python binding sizes its rotation array from these even when no rotation is read.
    if not (math.isfinite(ratio) and 0 <= ratio <= 65535):
        raise FileFormatError(path, f"damaged C3D ROTATION group: {ratio!r} subframes per frame; expected 0 to 65535")
    ratio = int(ratio)
    if ratio and not 0 <= used <= MAX_MARKERS:
        raise FileFormatError(path, f"damaged C3D ROTATION group: USED {used}; expected 0 to {MAX_MARKERS} rotations")
    samples = n_frames * ratio * max(used, 1)
    if samples > C3D_MAX_POINT_SAMPLES:
        raise FileFormatError(path, f"the C3D file holds {samples} rotation samples ({ratio} subframes of {used} "
                                    f"rotations a frame); expected at most {C3D_MAX_POINT_SAMPLES:.3g}")
    start = (block - 1) * 512
    if start <= size and ratio and used:
        need = start + n_frames * ratio * used * 68
        if block < 2 or need > size:
            raise FileFormatError(path, f"truncated C3D file: the rotations of {n_frames} frames (ROTATION:"
                                        f"DATA_START {block}) need bytes {start} to {need}, the file has {size}")


def _c3d_value(group: dict, key: str, default=None):
    entry = group.get(key)
    if not isinstance(entry, dict):
        return default
    value = entry.get("value")
    if value is None or len(value) == 0:
        return default
    return value


def _c3d_text(value) -> str:
    """A C3D string as ezc3d gives it (undecodable bytes as surrogates): UTF-8 if it is, else Latin-1."""
    raw = str(value).encode("utf-8", "surrogateescape")
    try:
        return raw.decode("utf-8").strip()
    except UnicodeDecodeError:
        return raw.decode("latin-1").strip()


def read_c3d(path: Path) -> MarkerData:
    """Read a C3D file through ezc3d, after checking its structure (:func:`facevis.io.markers.read_markers`).

    The bytes are first walked as ezc3d 1.7 will read them (header, parameter records, data and
    rotation sections); what would make ezc3d hang, crash, allocate without bound or read short
    is refused before ezc3d sees the file.  Model outputs (POINT:ANGLES, FORCES, ...) are left
    out; a sample is missing when its residual is negative or its coordinates are NaN.

    Parameters
    ----------
    path : pathlib.Path

    Returns
    -------
    MarkerData
        Positions in mm (POINT:UNITS converted); start time from FACEVIS:START_TIME, else the
        header's first frame.

    Raises
    ------
    FileFormatError
        Not a C3D file, a damaged, truncated or inconsistent one, a MIPS (big-endian) file, unknown
        POINT:UNITS, repeated labels, only model outputs, or a number outside its plausible range
        (:mod:`facevis.io.markers.core`, :data:`C3D_MAX_POINT_SAMPLES`, :data:`C3D_MAX_ANALOG_SAMPLES`);
        any ezc3d error.  The message names the file.
    """
    import ezc3d

    with open_marker_file(path) as fh:
        try:
            fd = fh.fileno()
            try:                        # mapped, not read: the check touches only the header and parameters
                mapped = mmap.mmap(fd, 0, access=mmap.ACCESS_READ) if os.fstat(fd).st_size >= 512 else None
            except (OSError, ValueError):
                mapped = None
            if mapped is None:
                layout = _c3d_layout(path, fh.read())
            else:
                with mapped:
                    layout = _c3d_layout(path, mapped)
        except OSError as exc:
            raise FileFormatError(path, f"cannot read the file ({exc.strerror or exc})") from None
    try:
        c = ezc3d.c3d(str(path))
        params = c["parameters"]
        points = np.asarray(c["data"]["points"], dtype=np.float64)
        residuals = c["data"].get("meta_points", {}).get("residuals")
        hdr = c["header"]["points"]
    except MemoryError:
        raise FileFormatError(path, "the C3D file is too large for ezc3d to read into memory") from None
    except Exception as exc:            # ezc3d's C++ errors come as OSError, RuntimeError, ValueError, IndexError...
        raise FileFormatError(path, f"damaged or unreadable C3D file (ezc3d: {type(exc).__name__}: "
                                    f"{' '.join(str(exc).split())[:200]})") from None
    point = params.get("POINT", {})
    if points.ndim != 3 or points.shape[:2] != (4, layout.n_points) or points.shape[2] != layout.n_frames:
        raise FileFormatError(path, f"ezc3d read {points.shape[1:]} points x frames where the file declares "
                                    f"{layout.n_points} x {layout.n_frames}; the file is inconsistent")
    n_markers, n_frames = layout.n_points, layout.n_frames
    log.debug("%s: %s C3D, %d points x %d frames at %g Hz", path, layout.processor, n_markers, n_frames,
              layout.rate_hz)
    if layout.to_end:
        log.info("%s: the header counts 65535 frames, so ezc3d read the %d frames up to the end of the file",
                 path, n_frames)

    rate = _c3d_value(point, "RATE")
    rate = float(rate[0]) if rate is not None else float(hdr["frame_rate"])
    check_rate(path, rate, "the C3D point rate (POINT:RATE)")

    units_value = _c3d_value(point, "UNITS")
    units_text = _c3d_text(units_value[0]) if units_value is not None else ""
    if not units_text:
        log.info("%s: no POINT:UNITS, assuming mm (the C3D default)", path)
        units_text = "mm"
    units = canonical_units(units_text)
    if units is None:
        raise FileFormatError(path, f"unknown C3D POINT:UNITS {units_text[:40]!r}; expected mm, cm or m")

    labels: list[str] = []
    for key in ["LABELS"] + [f"LABELS{k}" for k in range(2, 100)]:
        value = _c3d_value(point, key)
        if value is None:
            if key != "LABELS":
                break
            continue
        labels.extend(_c3d_text(s) for s in value)
    if len(labels) < n_markers:
        log.warning("%s: %d point labels for %d points; naming the rest point_<index>", path, len(labels), n_markers)
        labels += [f"point_{k + 1}" for k in range(len(labels), n_markers)]
    labels = labels[:n_markers]
    for k, label in enumerate(labels):
        if not label:
            labels[k] = f"point_{k + 1}"
        elif any(c in label for c in "\t\r\n"):
            labels[k] = " ".join(label.split())

    missing = np.isnan(points[:3]).any(axis=0)
    if residuals is not None and np.shape(residuals) == (1, n_markers, n_frames):
        missing |= np.asarray(residuals)[0] < 0
    xyz = points[:3].transpose(2, 1, 0)
    xyz[missing.T] = np.nan

    model = set()
    for key in _NON_MARKER_POINT_GROUPS:
        value = _c3d_value(point, key)
        if value is not None:
            model.update(_c3d_text(s) for s in value)
    keep = [k for k, label in enumerate(labels) if label not in model]
    if not keep:
        raise FileFormatError(path, "the C3D file holds only model outputs (angles, forces, ...), no markers")
    if len(keep) < n_markers:
        log.debug("%s: leaving out %d model-output points", path, n_markers - len(keep))
    labels = [labels[k] for k in keep]
    xyz = xyz[:, keep]
    bad = implausible(xyz, MM_PER_UNIT[units])
    if bad.any():
        frame, marker, axis = (int(i) for i in np.argwhere(bad)[0])
        raise FileFormatError(path, f"point {labels[marker]!r}, frame {frame}: {'xyz'[axis]} = "
                                    f"{float(xyz[frame, marker, axis])!r} {units}; {POSITION_EXPECTED}")
    xyz = xyz * MM_PER_UNIT[units]
    dupes = sorted({n for n in labels if labels.count(n) > 1})
    if dupes:
        raise FileFormatError(path, f"repeated C3D point labels: {', '.join(dupes)}")

    start_value = _c3d_value(params.get("FACEVIS", {}), "START_TIME")
    try:
        start = float(start_value[0]) if start_value is not None else int(hdr["first_frame"]) / rate
    except (TypeError, ValueError):
        raise FileFormatError(path, f"the C3D parameter FACEVIS:START_TIME is {start_value!r}, expected a "
                                    "number") from None
    check_time(path, start, "the start time (FACEVIS:START_TIME, else the header's first frame)")
    try:
        return MarkerData(xyz, tuple(labels), rate, start_time_s=start, units=units, source=str(path))
    except InputError as exc:
        raise FileFormatError(path, str(exc)) from None


def write_c3d(data: MarkerData, tmp: Path, units: str, target: Path) -> None:
    """Write ``data`` as a C3D file at ``tmp`` (the temporary file of ``target``) and verify it.

    Missing samples are written as zeros with residual -1; the file is read back with
    :func:`read_c3d` and must give the same names, frames, rate, gaps and positions (float32).

    Parameters
    ----------
    data : MarkerData
    tmp : pathlib.Path
        Where to write.
    units : {'mm', 'cm', 'm'}
        POINT:UNITS (canonical).
    target : pathlib.Path
        The file ``tmp`` becomes, named in messages.

    Raises
    ------
    InputError
        More than :data:`C3D_MAX_FRAMES` frames.
    FileFormatError
        ezc3d could not write the file, or it does not read back the same.
    """
    import ezc3d

    if data.n_frames > C3D_MAX_FRAMES:
        raise InputError(f"{target}: {data.n_frames} frames; C3D files through ezc3d hold at most "
                         f"{C3D_MAX_FRAMES} frames (use TRC or CSV)")

    scale = MM_PER_UNIT[units]
    missing = data.missing.T                                   # (n_markers, n_frames)
    points = np.ones((4, data.n_markers, data.n_frames))
    points[:3] = data.positions.transpose(2, 1, 0) / scale
    points[:3, missing] = 0.0
    residuals = np.where(missing, -1.0, 0.0)[None]

    c = ezc3d.c3d()
    c["parameters"]["POINT"]["RATE"]["value"] = [data.rate_hz]
    c["parameters"]["POINT"]["LABELS"]["value"] = tuple(data.names)
    c.add_parameter("POINT", "UNITS", units)
    c["data"]["points"] = points
    c["data"]["meta_points"] = {"residuals": residuals,
                                "camera_masks": np.zeros((7, data.n_markers, data.n_frames), dtype=bool)}
    first = data.start_time_s * data.rate_hz
    if 0 <= round(first) <= 65535 and abs(first - round(first)) <= 1e-6:
        c["header"]["points"]["first_frame"] = int(round(first))
    else:
        c.add_parameter("FACEVIS", "START_TIME", [data.start_time_s])
    try:
        c.write(str(tmp))
    except (OSError, RuntimeError, ValueError) as exc:
        raise FileFormatError(target, f"ezc3d could not write the C3D file ({exc})") from None

    back = read_c3d(tmp)
    same = (back.names == data.names and back.n_frames == data.n_frames
            and math.isclose(back.rate_hz, data.rate_hz, rel_tol=1e-6)
            and np.array_equal(back.missing, data.missing)
            and np.allclose(back.positions, data.positions, rtol=1e-6, atol=1e-9 * scale, equal_nan=True))
    if not same:
        raise FileFormatError(target, "the C3D file written by ezc3d does not read back the same; nothing written")
