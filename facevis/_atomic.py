"""Atomic file writes: a temporary file beside the target, then a rename.

A write either lands whole or leaves nothing behind, and never replaces one
of the inputs of the same call (DESIGN section 7).
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Iterable, Iterator
from pathlib import Path

from .errors import InputError

__all__ = ["AtomicFile", "atomic_path", "check_not_input"]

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
        fd, tmp = tempfile.mkstemp(prefix=f".{self.path.stem}.", suffix=f".part{suffix}", dir=self.path.parent)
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
