"""The session manifest, ``session.toml``: what a recording session holds and where (docs: session.toml).

A session folder holds the basis scans of one speaker, their feature marks,
the generic mesh, and one recording (markers, audio, video).  Every stage
reads the session through :func:`load_session`; paths in the manifest are
relative to the manifest's folder.
"""

from __future__ import annotations

import os
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from .errors import FileFormatError

__all__ = ["ScanEntry", "Session", "load_session"]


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
    raw: dict = field(repr=False, default_factory=dict)

    @property
    def shapes(self) -> tuple[str, ...]:
        """Basis shape names, in manifest order."""
        return tuple(self.scans)

    def read_scan(self, name: str):
        """Read basis scan ``name`` with its texture (a :class:`~facevis.scan.CylindricalScan`)."""
        from .scanio import read_scan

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
                        "registration_exclude": list(self.registration_exclude)},
            "audio": {"file": rel(self.audio), "start_time_s": self.audio_start_s},
            "video": {"file": rel(self.video), "camera": rel(self.camera), "start_time_s": self.video_start_s},
            "truth": rel(self.truth),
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
          must_exist: bool = True) -> Path | None:
    v = tbl.get(key)
    if v is None:
        if required:
            raise FileFormatError(manifest, f"[{table}] needs '{key}'")
        return None
    if not isinstance(v, str) or not v:
        raise FileFormatError(manifest, f"[{table}] {key} must be a path string, got {v!r}")
    p = (root / v).resolve()
    if must_exist and not p.exists():
        raise FileFormatError(manifest, f"[{table}] {key} = {v!r}: no such file ({p})")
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
    return float(v)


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
    if not manifest.is_file():
        raise FileFormatError(manifest, "no session manifest here (expected a session.toml or its folder)")
    try:
        raw = tomllib.loads(manifest.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise FileFormatError(manifest, f"not valid TOML ({exc})") from None
    except UnicodeDecodeError:
        raise FileFormatError(manifest, "not a UTF-8 text file") from None
    root = manifest.parent.resolve()
    sess = _table(raw, "session", manifest, required=True)
    scans_t = _table(raw, "scans", manifest, required=True)
    if not scans_t:
        raise FileFormatError(manifest, "[scans] lists no scans")
    scans = {}
    for name, entry in scans_t.items():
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
    au = _table(raw, "audio", manifest)
    vi = _table(raw, "video", manifest)
    tr = _table(raw, "truth", manifest)
    return Session(
        root=root, manifest=manifest.resolve(),
        name=str(sess.get("name", root.name)), speaker=str(sess.get("speaker", "")),
        sentence=str(sess.get("sentence", "")), scans=scans,
        generic_mesh=_path(root, manifest, "generic", gen, "mesh"),
        generic_contours=_path(root, manifest, "generic", gen, "contours"),
        markers=_path(root, manifest, "markers", mk, "file"), face_markers=face, head_markers=head,
        registration_exclude=excl,
        audio=_path(root, manifest, "audio", au, "file"), audio_start_s=_float(manifest, "audio", au, "start_time_s"),
        video=_path(root, manifest, "video", vi, "file"), camera=_path(root, manifest, "video", vi, "camera"),
        video_start_s=_float(manifest, "video", vi, "start_time_s"),
        truth=_path(root, manifest, "truth", tr, "dir"), raw=raw,
    )
