"""The session manifest, ``session.toml``: what a recording session holds and where (docs: session.toml).

A session folder holds the basis scans of one speaker, their feature marks,
the generic mesh, and one recording (markers, audio, video).  Every stage
reads the session through :func:`load_session`; paths in the manifest are
relative to the manifest's folder.
"""

from __future__ import annotations

import math
import os
import re
import stat
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from facevis.conventions import axis_vector
from facevis.errors import FileFormatError, InputError
from facevis.files import read_regular_file

#: The largest manifest read, in bytes (a real one is a few kilobytes).
MAX_MANIFEST_BYTES = 1 << 20

__all__ = ["MAX_CLOCK_OFFSET_S", "SAFE_NAME", "ScanEntry", "Session", "check_times", "is_safe_name", "load_session"]

#: A name that facevis turns into a file or folder name (a shape, the session): letters, digits and
#: ``_ - . +``, starting with a letter, digit or underscore, at most 64 characters.  No path
#: separator, no ``..``, no NUL, no leading dot: such a name can never leave its output folder.
SAFE_NAME = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.+-]{0,63}")

#: The largest clock offset (``start_time_s``) accepted, in seconds: one day.
MAX_CLOCK_OFFSET_S = 86400.0

#: A dotted Python module name (``[truth] surface``).
MODULE_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]*(\.[A-Za-z_][A-Za-z0-9_]*)*")


def is_safe_name(name) -> bool:
    """Whether ``name`` may be used as a file name inside an output folder (see :data:`SAFE_NAME`)."""
    return isinstance(name, str) and SAFE_NAME.fullmatch(name) is not None and ".." not in name


@dataclass(frozen=True)
class ScanEntry:
    """One basis scan: its range file, colour map and feature marks."""

    name: str
    file: Path
    texture: Path | None
    marks: Path | None


@dataclass(frozen=True)
class Session:
    """A parsed, validated ``session.toml`` (all paths absolute)."""

    root: Path
    manifest: Path
    name: str
    speaker: str
    sentence: str
    scans: dict[str, ScanEntry]
    generic_mesh: Path | None
    generic_contours: Path | None
    markers: Path | None
    face_markers: tuple[str, ...]
    head_markers: tuple[str, ...]
    registration_exclude: tuple[str, ...]
    audio: Path | None
    audio_start_s: float
    video: Path | None
    camera: Path | None
    video_start_s: float
    truth: Path | None
    truth_recordings: tuple[Path, ...] = ()
    #: The lab's up direction and the direction the face looks in the lab (unit 3-vectors, lab frame), or
    #: None where the manifest does not say (the views then come from the face's own frame).
    lab_up: tuple[float, float, float] | None = None
    lab_front: tuple[float, float, float] | None = None
    #: The upper and lower lip midline markers (``[markers] lips``), or () when the session does not name them.
    lip_markers: tuple[str, ...] = ()
    #: The phoneme intervals of the recording (``[annotations] phonemes``, a CSV), or None.
    phonemes: Path | None = None
    #: Reference marker positions on each scan (``[truth] scan_markers``, JSON), or None.
    truth_scan_markers: Path | None = None
    #: The Python module that gives the reference surface at any time (``[truth] surface``), or None.
    truth_surface: str | None = None
    #: The basis shape of the rest posture (``[session] neutral``; by default the first shape).
    neutral_shape: str | None = None
    raw: dict = field(repr=False, default_factory=dict)

    @property
    def neutral(self) -> str:
        """The rest posture's shape: the one the weight prior pulls toward (``[session] neutral``, else the first)."""
        return self.neutral_shape if self.neutral_shape is not None else self.shapes[0]

    @property
    def shapes(self) -> tuple[str, ...]:
        """Basis shape names, in manifest order."""
        return tuple(self.scans)

    def truth_applies(self, markers: str | os.PathLike | None = None) -> bool:
        """Whether the session's truth describes the recording ``markers`` (default: the session's own).

        A truth belongs to the recording it was made for: the marker files listed
        as ``[truth] recordings`` (by default the session's ``[markers] file``).
        A solve of any other marker file is not evaluated against it.
        """
        if not self.truth_recordings:
            return False
        path = self.markers if markers is None else Path(markers)
        if path is None:
            return False
        path = Path(path).resolve()
        return any(path == r or (path.exists() and r.exists() and os.path.samefile(path, r))
                   for r in self.truth_recordings)

    def inputs(self) -> list[Path]:
        """Every file and folder the session reads: the manifest and each path it names."""
        paths = [self.manifest]
        for e in self.scans.values():
            paths += [p for p in (e.file, e.texture, e.marks) if p is not None]
        paths += [p for p in (self.generic_mesh, self.generic_contours, self.markers, self.audio, self.video,
                              self.camera, self.truth, self.phonemes, self.truth_scan_markers) if p is not None]
        return paths + [p for p in self.truth_recordings if p not in paths]

    def with_marks(self, folder: str | os.PathLike) -> Session:
        """The session with the marks of ``folder/<scan>.json`` for every scan that has such a file.

        The marks the manifest names are replaced for those scans (``facevis
        fit --marks DIR``, ``facevis run --marks DIR``: the folder of
        ``facevis marks auto``); the manifest itself is not changed.

        Raises
        ------
        InputError
            ``folder`` is not a folder, holds no scan's marks, or a scan is
            left without marks.
        """
        import dataclasses

        folder = Path(folder)
        if not folder.is_dir():
            raise InputError(f"{folder}: --marks must be a folder of <scan>.json marks files")
        scans = {}
        for name, e in self.scans.items():
            p = folder / f"{name}.json"
            scans[name] = dataclasses.replace(e, marks=p.resolve()) if p.is_file() else e
        if all(scans[n].marks == self.scans[n].marks for n in scans):
            raise InputError(f"{folder}: holds the marks of none of the scans {list(self.shapes)} (<scan>.json)")
        unmarked = [n for n, e in scans.items() if e.marks is None]
        if unmarked:
            raise InputError(f"{folder}: no marks for scans {unmarked}, and the manifest gives none")
        return dataclasses.replace(self, scans=scans)

    def read_scan(self, name: str):
        """Read basis scan ``name`` with its texture (a :class:`~facevis.io.scan.CylindricalScan`)."""
        from facevis.io.scans import read_scan

        e = self.scans[name]
        return read_scan(e.file, texture=e.texture)

    def summary(self) -> dict:
        """A JSON-ready overview (paths relative to the session folder)."""

        def rel(p):
            return None if p is None else os.path.relpath(p, self.root)

        return {
            "name": self.name, "speaker": self.speaker, "sentence": self.sentence, "root": str(self.root),
            "shapes": list(self.shapes),
            "scans": {k: {"file": rel(v.file), "texture": rel(v.texture), "marks": rel(v.marks)}
                      for k, v in self.scans.items()},
            "generic": {"mesh": rel(self.generic_mesh), "contours": rel(self.generic_contours)},
            "markers": {"file": rel(self.markers), "face": list(self.face_markers), "head": list(self.head_markers),
                        "registration_exclude": list(self.registration_exclude), "lips": list(self.lip_markers),
                        "up": None if self.lab_up is None else list(self.lab_up),
                        "front": None if self.lab_front is None else list(self.lab_front)},
            "audio": {"file": rel(self.audio), "start_time_s": self.audio_start_s},
            "video": {"file": rel(self.video), "camera": rel(self.camera), "start_time_s": self.video_start_s},
            "truth": rel(self.truth),
            "truth_recordings": [rel(p) for p in self.truth_recordings],
            "truth_scan_markers": rel(self.truth_scan_markers), "truth_surface": self.truth_surface,
            "annotations": {"phonemes": rel(self.phonemes)},
        }


def _table(d: dict, key: str, manifest: Path, *, required: bool = False) -> dict:
    v = d.get(key)
    if v is None:
        if required:
            raise FileFormatError(manifest, f"missing table [{key}]")
        return {}
    if not isinstance(v, dict):
        raise FileFormatError(manifest, f"[{key}] must be a table")
    return v


def _path(root: Path, manifest: Path, table: str, tbl: dict, key: str, *, required: bool = False,
          kind: str = "file", value=None) -> Path | None:
    """The path of ``tbl[key]`` (or ``value``), relative to the manifest; it must exist and be a ``kind``."""
    v = tbl.get(key) if value is None else value
    if v is None:
        if required:
            raise FileFormatError(manifest, f"[{table}] needs '{key}'")
        return None
    if not isinstance(v, str) or not v or "\0" in v:
        raise FileFormatError(manifest, f"[{table}] {key} must be a path string, got {v!r}")
    try:
        p = (root / v).resolve()
        mode = os.stat(p).st_mode
    except FileNotFoundError:
        raise FileFormatError(manifest, f"[{table}] {key} = {v!r}: no such {kind} ({(root / v)})") from None
    except (OSError, RuntimeError, ValueError) as exc:
        raise FileFormatError(manifest, f"[{table}] {key} = {v!r}: cannot be used ({exc})") from None
    if kind == "folder" and not stat.S_ISDIR(mode):
        raise FileFormatError(manifest, f"[{table}] {key} = {v!r}: not a folder ({p})")
    if kind == "file" and not stat.S_ISREG(mode):
        raise FileFormatError(manifest, f"[{table}] {key} = {v!r}: not a regular file ({p})")
    return p


def _names(manifest: Path, table: str, tbl: dict, key: str) -> tuple[str, ...]:
    v = tbl.get(key, [])
    if not isinstance(v, list) or not all(isinstance(x, str) for x in v):
        raise FileFormatError(manifest, f"[{table}] {key} must be a list of names")
    if len(set(v)) != len(v):
        raise FileFormatError(manifest, f"[{table}] {key} has duplicate names")
    return tuple(v)


def _float(manifest: Path, table: str, tbl: dict, key: str) -> float:
    v = tbl.get(key, 0.0)
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise FileFormatError(manifest, f"[{table}] {key} must be a number (seconds), got {v!r}")
    if not math.isfinite(v) or abs(v) > MAX_CLOCK_OFFSET_S:
        raise FileFormatError(manifest, f"[{table}] {key} = {v!r}: a clock offset must be a finite number of "
                                        f"seconds within +-{MAX_CLOCK_OFFSET_S:g}")
    return float(v)


def _direction(manifest: Path, tbl: dict, key: str) -> np.ndarray | None:
    if key not in tbl:
        return None
    try:
        return axis_vector(tbl[key])
    except ValueError as exc:
        raise FileFormatError(manifest, f"[markers] {key}: {exc}") from None


def _name(manifest: Path, where: str, name) -> str:
    if not is_safe_name(name):
        raise FileFormatError(manifest, f"{where} {name!r} cannot name a file: use letters, digits and _ - . + "
                                        f"(at most 64, starting with a letter, digit or _; no '/', '..' or NUL)")
    return name


def load_session(path: str | os.PathLike) -> Session:
    """Read and validate a session manifest.

    Parameters
    ----------
    path : path-like
        The ``session.toml`` file or the folder that holds it.

    Returns
    -------
    Session

    Raises
    ------
    FileFormatError
        When the manifest is missing, is not valid TOML, lacks a required
        entry, or names a file that does not exist.

    Examples
    --------
    >>> from pathlib import Path
    >>> import facevis
    >>> root = Path(facevis.__file__).resolve().parents[1] / "sample_data" / "digital_speaker"
    >>> load_session(root).shapes
    ('neutral', 'a', 'i', 'u', 'e', 'o', 'open', 'close')
    """
    p = Path(path)
    manifest = p / "session.toml" if p.is_dir() else p
    data = read_regular_file(manifest, "a session.toml or its folder", limit=MAX_MANIFEST_BYTES,
                             missing="no session manifest here (expected a session.toml or its folder)")
    try:
        raw = tomllib.loads(data.decode("utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise FileFormatError(manifest, f"not valid TOML ({exc})") from None
    except UnicodeDecodeError:
        raise FileFormatError(manifest, "not a UTF-8 text file") from None
    except RecursionError:
        raise FileFormatError(manifest, "not a session manifest: its tables or arrays are nested too deeply") from None
    root = manifest.parent.resolve()
    sess = _table(raw, "session", manifest, required=True)
    scans_t = _table(raw, "scans", manifest, required=True)
    if not scans_t:
        raise FileFormatError(manifest, "[scans] lists no scans")
    scans = {}
    for name, entry in scans_t.items():
        _name(manifest, "scan name", name)
        if not isinstance(entry, dict):
            raise FileFormatError(manifest, f"[scans.{name}] must be a table")
        scans[name] = ScanEntry(
            name=name,
            file=_path(root, manifest, f"scans.{name}", entry, "file", required=True),
            texture=_path(root, manifest, f"scans.{name}", entry, "texture"),
            marks=_path(root, manifest, f"scans.{name}", entry, "marks"),
        )
    order = sess.get("shapes")
    if order is not None:
        order = _names(manifest, "session", sess, "shapes")
        if set(order) != set(scans):
            raise FileFormatError(manifest, f"[session] shapes {list(order)} do not match the [scans] tables "
                                            f"{list(scans)}")
        scans = {k: scans[k] for k in order}
    neutral = sess.get("neutral")
    if neutral is not None and (not isinstance(neutral, str) or neutral not in scans):
        raise FileFormatError(manifest, f"[session] neutral must name one of the shapes {list(scans)}, got {neutral!r}")
    gen = _table(raw, "generic", manifest)
    mk = _table(raw, "markers", manifest)
    face = _names(manifest, "markers", mk, "face")
    head = _names(manifest, "markers", mk, "head")
    excl = _names(manifest, "markers", mk, "registration_exclude")
    if set(face) & set(head):
        raise FileFormatError(manifest, f"[markers] {sorted(set(face) & set(head))} listed as both face and head")
    unknown = set(excl) - set(face)
    if unknown:
        raise FileFormatError(manifest, f"[markers] registration_exclude names {sorted(unknown)}, not face markers")
    lips = _names(manifest, "markers", mk, "lips")
    if lips and (len(lips) != 2 or set(lips) - set(face)):
        raise FileFormatError(manifest, f"[markers] lips must name two face markers (upper, lower lip midline), got "
                                        f"{list(lips)}")
    up, front = _direction(manifest, mk, "up"), _direction(manifest, mk, "front")
    if up is not None and front is not None and abs(float(np.dot(up, front))) > 1e-6:
        raise FileFormatError(manifest, f"[markers] up {list(up)} and front {list(front)} must be perpendicular")
    au = _table(raw, "audio", manifest)
    vi = _table(raw, "video", manifest)
    tr = _table(raw, "truth", manifest)
    an = _table(raw, "annotations", manifest)
    name = sess.get("name", root.name)
    if "name" in sess or is_safe_name(name):
        _name(manifest, "[session] name", name)
    else:                                   # a folder name that cannot name a file: a safe stand-in
        name = re.sub(r"[^A-Za-z0-9_.+-]", "_", name).replace("..", "_")
        name = (name if re.match(r"[A-Za-z0-9_]", name) else "_" + name)[:64]
    for key in ("speaker", "sentence"):
        if not isinstance(sess.get(key, ""), str):
            raise FileFormatError(manifest, f"[session] {key} must be a string, got {sess[key]!r}")
    markers = _path(root, manifest, "markers", mk, "file")
    truth = _path(root, manifest, "truth", tr, "dir", kind="folder")
    recordings = tr.get("recordings")
    if recordings is None:
        has_truth = truth is not None or "scan_markers" in tr or "surface" in tr
        truth_recordings = (markers,) if has_truth and markers is not None else ()
    else:
        if not isinstance(recordings, list):
            raise FileFormatError(manifest, f"[truth] recordings must be a list of marker-file paths, got "
                                            f"{recordings!r}")
        truth_recordings = tuple(_path(root, manifest, "truth", tr, "recordings", value=v) for v in recordings)
    surface = tr.get("surface")
    if surface is not None and not (isinstance(surface, str) and MODULE_NAME.fullmatch(surface)):
        raise FileFormatError(manifest, f"[truth] surface must name a Python module (such as "
                                        f"'package.module'), got {surface!r}")
    return Session(
        root=root, manifest=manifest.resolve(),
        name=name, speaker=sess.get("speaker", ""),
        sentence=sess.get("sentence", ""), scans=scans,
        generic_mesh=_path(root, manifest, "generic", gen, "mesh"),
        generic_contours=_path(root, manifest, "generic", gen, "contours"),
        markers=markers, face_markers=face, head_markers=head,
        registration_exclude=excl,
        audio=_path(root, manifest, "audio", au, "file"), audio_start_s=_float(manifest, "audio", au, "start_time_s"),
        video=_path(root, manifest, "video", vi, "file"), camera=_path(root, manifest, "video", vi, "camera"),
        video_start_s=_float(manifest, "video", vi, "start_time_s"),
        truth=truth, truth_recordings=truth_recordings,
        lab_up=None if up is None else tuple(float(x) for x in up),
        lab_front=None if front is None else tuple(float(x) for x in front), lip_markers=lips,
        phonemes=_path(root, manifest, "annotations", an, "phonemes"),
        truth_scan_markers=_path(root, manifest, "truth", tr, "scan_markers"), truth_surface=surface,
        neutral_shape=neutral, raw=raw,
    )


def check_times(times, t0: float, t1: float, *, what: str = "--times") -> list[float] | None:
    """``times`` as floats, each finite and within the recording ``[t0, t1]`` (half a millisecond of slack)."""
    if times is None:
        return None
    out = []
    for t in np.atleast_1d(np.asarray(times, dtype=object)).tolist():
        if isinstance(t, bool) or not isinstance(t, int | float) or not math.isfinite(t):
            raise InputError(f"{what}: {t!r} is not a finite time in seconds")
        if not t0 - 5e-4 <= t <= t1 + 5e-4:
            raise InputError(f"{what}: {t:g} s lies outside the recording ({t0:.3f} .. {t1:.3f} s on the marker "
                             f"clock)")
        out.append(float(t))
    if not out:
        raise InputError(f"{what}: give at least one time")
    return out
