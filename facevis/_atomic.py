"""Atomic file writes: a temporary file beside the target, then a rename.

A write either lands whole or leaves nothing behind, and never replaces one
of the inputs of the same call (docs: the error contract).  The same rule for
a whole folder of outputs: :func:`staged_folder`.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from collections.abc import Iterable, Iterator
from pathlib import Path

from .errors import InputError

__all__ = ["AtomicFile", "StagedFolder", "atomic_path", "check_not_input", "check_output_file", "check_output_folder",
           "confined",
           "staged_folder", "temporary_folder"]

_UMASK = os.umask(0)
os.umask(_UMASK)


def check_not_input(out: str | os.PathLike, inputs: Iterable[str | os.PathLike]) -> None:
    """Refuse to write ``out`` when it is the same file as one of ``inputs``."""
    out = Path(out)
    for src in inputs:
        src = Path(src)
        same = out.resolve() == src.resolve()
        if not same and out.exists() and src.exists():
            same = os.path.samefile(out, src)
        if same:
            raise InputError(f"{out}: output would overwrite the input {src}")


def temporary_folder(parent: str | os.PathLike, *, prefix: str = ".facevis-", suffix: str = ".part") -> Path:
    """A new hidden folder in ``parent`` with the usual permissions (``mkdtemp`` makes it private, 0700)."""
    path = Path(tempfile.mkdtemp(prefix=prefix, suffix=suffix, dir=parent))
    os.chmod(path, 0o777 & ~_UMASK)
    return path


def _holds(folder: Path, path: Path) -> bool:
    """Whether ``path`` is ``folder`` or lies inside it (both resolved)."""
    return path == folder or folder in path.parents


def check_output_folder(out: str | os.PathLike, inputs: Iterable[str | os.PathLike] = ()) -> Path:
    """Check that ``out`` can be an output folder, before any work; returns it resolved.

    Refused, with one line naming the folder: an existing file that is not a
    folder (or a path through one), a folder that holds one of ``inputs``
    (outputs would mix with, and could replace, the inputs of the run), and
    a folder (or its nearest existing parent) that is not writable.
    """
    out = Path(out)
    if "\0" in os.fspath(out):
        raise InputError(f"{out!r}: an output folder path cannot contain NUL")
    resolved = out.resolve()
    existing = resolved
    while not existing.exists():
        existing = existing.parent
    if not existing.is_dir():
        raise InputError(f"{out}: {existing} exists and is not a folder; the output folder must be a folder")
    for src in inputs:
        src = Path(src).resolve()
        if _holds(resolved, src):
            raise InputError(f"{out}: the output folder holds an input of the run ({src}); choose another folder")
    if not os.access(existing, os.W_OK | os.X_OK):
        raise InputError(f"{out}: the output folder is not writable ({existing})")
    return resolved


def check_output_file(path: str | os.PathLike, option: str = "output") -> Path:
    """Refuse, before any work, an output file path that cannot be written.

    A folder, an existing path that is not a regular file, or a path below a
    file; ``option`` names it in the message (e.g. ``--out``).
    """
    path = Path(path)
    if path.is_dir():
        raise InputError(f"{option} {path}: is a folder; expected the path of a file to write")
    if path.exists() and not path.is_file():
        raise InputError(f"{option} {path}: not a regular file; expected the path of a file to write")
    for parent in path.absolute().parents:
        if parent.exists():
            if not parent.is_dir():
                raise InputError(f"{option} {path}: {parent} is a file, not a folder")
            break
    return path


def confined(folder: str | os.PathLike, *parts: str) -> Path:
    """``folder / part / ...``, refused unless it stays inside ``folder`` (a name such as ``../x`` or ``/x``)."""
    folder = Path(folder)
    path = folder.joinpath(*parts)
    if any(os.path.isabs(p) or "\0" in p for p in parts) or not _holds(folder.resolve(), path.resolve()):
        raise InputError(f"{'/'.join(parts)!r}: a name that would write outside the output folder {folder}")
    return path


class StagedFolder:
    """The outputs of one call, written into a hidden staging folder inside ``out`` and moved into place at the end.

    :meth:`commit` moves every entry of :attr:`path` into ``out``, each
    replacing the entry of that name (a folder as a whole: no old file is
    left inside a new ``fit/``); :meth:`discard` removes the staging folder
    and every folder this call created, so a failed call leaves ``out`` as it
    was (and no empty folder where there was none).
    """

    def __init__(self, out: str | os.PathLike, *, inputs: Iterable[str | os.PathLike] = ()):
        self.out = Path(out)
        check_output_folder(self.out, inputs)
        created = self.out.resolve()
        self._created = None
        while not created.exists():
            self._created, created = created, created.parent
        self.out.mkdir(parents=True, exist_ok=True)
        self.path = temporary_folder(self.out)

    def commit(self) -> Path:
        """Move the staged entries into ``out``; returns ``out``."""
        trash = temporary_folder(self.out, suffix=".old")
        try:
            for entry in sorted(self.path.iterdir()):
                target = self.out / entry.name
                if target.is_symlink() or target.exists():
                    os.replace(target, trash / entry.name)
                os.replace(entry, target)
        finally:
            shutil.rmtree(trash, ignore_errors=True)
            shutil.rmtree(self.path, ignore_errors=True)
        self._created = None
        return self.out

    def discard(self) -> None:
        """Remove what this call wrote (and the folders it created); ``out`` is left as it was."""
        shutil.rmtree(self.path, ignore_errors=True)
        if self._created is not None:
            shutil.rmtree(self._created, ignore_errors=True)
            self._created = None


@contextlib.contextmanager
def staged_folder(out: str | os.PathLike, *, inputs: Iterable[str | os.PathLike] = ()) -> Iterator[Path]:
    """Yield a staging folder for the outputs of a call into ``out``; commit on success, discard on any exception.

    Examples
    --------
    >>> import tempfile, pathlib
    >>> out = pathlib.Path(tempfile.mkdtemp()) / "run"
    >>> with staged_folder(out) as stage:
    ...     _ = (stage / "report.json").write_text("{}")
    >>> sorted(p.name for p in out.iterdir())
    ['report.json']
    """
    stage = StagedFolder(out, inputs=inputs)
    try:
        yield stage.path
    except BaseException:
        stage.discard()
        raise
    stage.commit()


class AtomicFile:
    """A temporary file beside ``path`` that becomes ``path`` on :meth:`commit`.

    For writers that outlive one ``with`` block (streamed video, say).  The
    temporary file keeps the target's extension unless ``suffix`` is given,
    since writers such as VTK's or OpenImageIO's choose the format by it.
    """

    def __init__(self, path: str | os.PathLike, *, suffix: str | None = None):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        suffix = self.path.suffix if suffix is None else suffix
        try:
            fd, tmp = tempfile.mkstemp(prefix=f".{self.path.stem}.", suffix=f".part{suffix}", dir=self.path.parent)
        except OSError as exc:              # name the file being written and its folder, not a temporary name
            raise type(exc)(exc.errno, f"cannot write here ({exc.strerror})", os.fspath(self.path)) from None
        os.close(fd)
        self.tmp = Path(tmp)

    def commit(self) -> Path:
        """Move the finished temporary file into place (atomic on one file system)."""
        os.chmod(self.tmp, 0o666 & ~_UMASK)  # mkstemp makes 0600; give the file the usual permissions
        os.replace(self.tmp, self.path)
        return self.path

    def discard(self) -> None:
        """Remove the temporary file; the target is left untouched."""
        with contextlib.suppress(FileNotFoundError):
            self.tmp.unlink()


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike, *, suffix: str | None = None) -> Iterator[Path]:
    """Yield a temporary path to write to; rename it to ``path`` on success.

    The temporary file lives in the target's folder (so the rename is atomic)
    and keeps the target's extension unless ``suffix`` is given.  On any
    exception the temporary file is removed and ``path`` is left untouched.
    """
    f = AtomicFile(path, suffix=suffix)
    try:
        yield f.tmp
        f.commit()
    except BaseException:
        f.discard()
        raise
