"""Files in and out, safely: regular-file checks on inputs, atomic writes and staged folders of outputs.

An input is opened only when it is an existing regular file (a named pipe or
a device would block or feed a reader without end).  A write either lands
whole or leaves nothing behind, and never replaces one of the inputs of the
same call (docs: the error contract).  The same rule for a whole folder of
outputs: :func:`staged_folder`.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import stat
import tempfile
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import BinaryIO

from facevis.errors import FileFormatError, InputError

__all__ = ["AtomicFile", "StagedFolder", "atomic_path", "check_not_input", "check_output_file", "check_output_folder",
           "json_ready", "open_regular_file", "read_regular_file", "require_regular_file", "staged_folder",
           "temporary_folder", "write_json"]

# --------------------------------------------------------------------------------------------- input files
_FILE_KINDS = ((stat.S_ISFIFO, "a named pipe (FIFO)"), (stat.S_ISSOCK, "a socket"),
               (stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"))


def _not_regular(path, mode: int, expected: str) -> FileFormatError:
    if stat.S_ISDIR(mode):
        return FileFormatError(path, f"is a directory, expected {expected}")
    kind = next((name for test, name in _FILE_KINDS if test(mode)), "not a regular file")
    return FileFormatError(path, f"is {kind}, not a regular file; expected {expected}")


def require_regular_file(path: str | os.PathLike, expected: str, *, missing: str = "no such file") -> os.stat_result:
    """Refuse, before anything opens it, what is not an existing regular file.

    For readers that hand a path to a library (OpenImageIO, FFmpeg): a named
    pipe would block them forever, a device could feed them without end.

    Parameters
    ----------
    path : str or os.PathLike
    expected : str
        What the file should be, for the message (``"an echo file"``).
    missing : str
        The message for a path that does not exist.

    Returns
    -------
    os.stat_result
        The file's status (``st_size`` is its size in bytes).

    Raises
    ------
    FileFormatError
        The path does not exist, cannot be examined, or is a directory, a
        named pipe, a socket or a device.

    Examples
    --------
    >>> require_regular_file("/", "an echo file")
    Traceback (most recent call last):
    ...
    facevis.errors.FileFormatError: /: is a directory, expected an echo file
    """
    try:
        st = os.stat(path)
    except (FileNotFoundError, NotADirectoryError):
        raise FileFormatError(path, missing) from None
    except OSError as exc:
        raise FileFormatError(path, f"cannot read the file ({exc.strerror or exc})") from None
    except ValueError as exc:               # a NUL byte in the name
        raise FileFormatError(os.fsdecode(path).replace("\0", "\\0"), f"not a valid file name ({exc})") from None
    if not stat.S_ISREG(st.st_mode):
        raise _not_regular(path, st.st_mode, expected)
    return st


def open_regular_file(path: str | os.PathLike, expected: str, *, missing: str = "no such file") -> BinaryIO:
    """Open a regular file for binary reading, refusing anything else without blocking.

    Like :func:`require_regular_file`, but the check is made on the opened
    file itself (opened non-blocking, so that a named pipe put in the
    file's place in between cannot block either).

    Returns
    -------
    BinaryIO
        The open file (the caller closes it).

    Raises
    ------
    FileFormatError
        As :func:`require_regular_file`, or the file cannot be opened.
    """
    require_regular_file(path, expected, missing=missing)
    flags = os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_CLOEXEC", 0) | getattr(os, "O_BINARY", 0)
    try:
        fd = os.open(path, flags)
    except (FileNotFoundError, NotADirectoryError):
        raise FileFormatError(path, missing) from None
    except OSError as exc:
        raise FileFormatError(path, f"cannot open the file ({exc.strerror or exc})") from None
    try:
        mode = os.fstat(fd).st_mode
        if not stat.S_ISREG(mode):
            raise _not_regular(path, mode, expected)
        if hasattr(os, "set_blocking"):
            os.set_blocking(fd, True)
        return os.fdopen(fd, "rb")
    except BaseException:
        os.close(fd)
        raise


def read_regular_file(path: str | os.PathLike, expected: str, *, missing: str = "no such file",
                      limit: int | None = None) -> bytes:
    """The bytes of a regular file (:func:`open_regular_file`), of at most ``limit`` bytes.

    Parameters
    ----------
    path : str or os.PathLike
    expected : str
        What the file should be, for the messages (``"a camera file"``).
    missing : str
        The message for a path that does not exist.
    limit : int, optional
        The largest file accepted, in bytes (checked on the open file before
        it is read, and again on what is read, should it grow meanwhile).

    Returns
    -------
    bytes

    Raises
    ------
    FileFormatError
        As :func:`open_regular_file`; the read fails; or the file is larger
        than ``limit``.

    Examples
    --------
    >>> import tempfile, pathlib
    >>> path = pathlib.Path(tempfile.mkdtemp()) / "big.json"
    >>> _ = path.write_bytes(b"[]" * 100)
    >>> read_regular_file(path, "a camera file", limit=64)    # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    facevis.errors.FileFormatError: .../big.json: 200 bytes, larger than the 64 bytes accepted for a camera file
    """
    with open_regular_file(path, expected, missing=missing) as fh:
        try:
            size = os.fstat(fh.fileno()).st_size
            if limit is None:
                return fh.read()
            data = fh.read(limit + 1) if size <= limit else b""
        except OSError as exc:
            raise FileFormatError(path, f"cannot read the file ({exc.strerror or exc})") from None
    if size > limit or len(data) > limit:
        raise FileFormatError(path, f"{max(size, len(data))} bytes, larger than the {limit} bytes accepted for "
                                    f"{expected}")
    return data


# --------------------------------------------------------------------------------------------- outputs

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
    (outputs would mix with, and could replace, the inputs of the run) or
    lies inside an input folder, a link to nothing or a loop, and a folder
    (or its nearest existing parent) that is not writable.
    """
    out = Path(out)
    if "\0" in os.fspath(out):
        raise InputError(f"{out!r}: an output folder path cannot contain NUL")
    try:
        resolved = out.resolve()
    except (OSError, RuntimeError) as exc:
        raise InputError(f"{out}: cannot be used as an output folder ({exc})") from None
    if out.is_symlink() and not out.exists():
        raise InputError(f"{out}: a link to nothing ({os.readlink(out)}); expected a folder or a new path")
    existing = resolved
    while not existing.exists():
        existing = existing.parent
    if not existing.is_dir():
        raise InputError(f"{out}: {existing} exists and is not a folder; the output folder must be a folder")
    for src in inputs:
        src = Path(src).resolve()
        if _holds(resolved, src):
            raise InputError(f"{out}: the output folder holds an input of the run ({src}); choose another folder")
        if src.is_dir() and _holds(src, resolved):
            raise InputError(f"{out}: the output folder lies inside an input folder of the run ({src}); choose "
                             f"another folder")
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


@contextlib.contextmanager
def _signals_held() -> Iterator[None]:
    """Hold SIGINT and SIGTERM (delivered when the block ends): a commit or a clean-up is not cut in the middle."""
    import signal

    held = {signal.SIGINT, signal.SIGTERM}
    previous = signal.pthread_sigmask(signal.SIG_BLOCK, held)
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, previous)


#: Staging folders are named ``.facevis-<pid>-<random>.part``: the process that owns one can be told.
_STAGE_PREFIX = ".facevis-"


def _remove_stale_stages(out: Path) -> None:
    """Remove staging folders left in ``out`` by a process that no longer runs (killed, crashed)."""
    for entry in out.glob(f"{_STAGE_PREFIX}*"):
        parts = entry.name[len(_STAGE_PREFIX):].split("-", 1)
        if not entry.is_dir() or not parts[0].isdigit() or not entry.name.endswith((".part", ".old")):
            continue
        pid = int(parts[0])
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            shutil.rmtree(entry, ignore_errors=True)
        except OSError:              # it runs, as another user
            pass


class StagedFolder:
    """The outputs of one call, written into a hidden staging folder inside ``out`` and moved into place at the end.

    :meth:`commit` moves every entry of :attr:`path` into ``out``, each
    replacing the entry of that name (a folder as a whole: no old file is
    left inside a new ``fit/``); it moves every old entry aside first and
    puts them all back if any move fails, with SIGINT and SIGTERM held, so
    ``out`` ends with all the new entries or all the old ones.
    :meth:`discard` removes the staging folder and every folder this call
    created, so a failed call leaves ``out`` as it was (and no empty folder
    where there was none).  Staging folders of processes that no longer run
    (a crash, SIGKILL) are removed when the next one is made.
    """

    def __init__(self, out: str | os.PathLike, *, inputs: Iterable[str | os.PathLike] = ()):
        self.out = Path(out)
        check_output_folder(self.out, inputs)
        created = self.out.resolve()
        self._created = None
        while not created.exists():
            self._created, created = created, created.parent
        self.out.mkdir(parents=True, exist_ok=True)
        _remove_stale_stages(self.out)
        self.path = temporary_folder(self.out, prefix=f"{_STAGE_PREFIX}{os.getpid()}-")

    def commit(self) -> Path:
        """Move the staged entries into ``out`` (all of them, or none); returns ``out``."""
        with _signals_held():
            trash = temporary_folder(self.out, prefix=f"{_STAGE_PREFIX}{os.getpid()}-", suffix=".old")
            entries = sorted(p.name for p in self.path.iterdir())
            aside, landed = [], []
            try:
                for name in entries:
                    target = self.out / name
                    if target.is_symlink() or target.exists():
                        os.replace(target, trash / name)
                        aside.append(name)
                for name in entries:
                    os.replace(self.path / name, self.out / name)
                    landed.append(name)
            except BaseException:
                for name in reversed(landed):
                    os.replace(self.out / name, self.path / name)
                for name in reversed(aside):
                    os.replace(trash / name, self.out / name)
                shutil.rmtree(trash, ignore_errors=True)
                raise
            shutil.rmtree(trash, ignore_errors=True)
            shutil.rmtree(self.path, ignore_errors=True)
            self._created = None
        return self.out

    def discard(self) -> None:
        """Remove what this call wrote (and the folders it created); ``out`` is left as it was."""
        with _signals_held():
            shutil.rmtree(self.path, ignore_errors=True)
            if self._created is not None:
                shutil.rmtree(self._created, ignore_errors=True)
                self._created = None

    def unstage(self, exc: BaseException) -> BaseException:
        """``exc`` with every path inside the staging folder replaced by the path it would have had in ``out``."""
        stage, out = os.fspath(self.path), os.fspath(self.out)
        if isinstance(exc, OSError):
            for attr in ("filename", "filename2"):
                name = getattr(exc, attr, None)
                if isinstance(name, str) and name.startswith(stage):
                    setattr(exc, attr, out + name[len(stage):])
        if exc.args and isinstance(exc.args[0], str) and stage in exc.args[0]:
            exc.args = (exc.args[0].replace(stage, out), *exc.args[1:])
            if hasattr(exc, "path") and isinstance(exc.path, str):
                exc.path = exc.path.replace(stage, out)
        return exc


@contextlib.contextmanager
def staged_folder(out: str | os.PathLike, *, inputs: Iterable[str | os.PathLike] = ()) -> Iterator[Path]:
    """Yield a staging folder for the outputs of a call into ``out``; commit on success, discard on any exception.

    An error raised inside names the paths the outputs would have had in
    ``out``, not the hidden staging folder.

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
        stage.commit()
    except BaseException as exc:
        stage.discard()
        stage.unstage(exc)
        raise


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
    except OSError as exc:
        f.discard()
        if exc.filename is None or os.fspath(exc.filename) == os.fspath(f.tmp):   # a write that failed: the target
            exc.filename = os.fspath(path)
        raise
    except BaseException:
        f.discard()
        raise


# --------------------------------------------------------------------------------------------- JSON outputs


def json_ready(value, *, where: str = "report"):
    """A copy of ``value`` made of dicts, lists, str, int, float, bool and None only (strict JSON).

    Parameters
    ----------
    value : object
        Nested dicts, lists, tuples, numpy arrays and scalars, paths.
    where : str
        Where ``value`` sits, for the error message.

    Returns
    -------
    object
        The same structure; NaN and infinite floats become ``None``, numpy
        scalars Python numbers, tuples and arrays lists, paths strings, dict
        keys strings.

    Raises
    ------
    InputError
        A value of any other type (say an open file or a mesh).

    Examples
    --------
    >>> import numpy as np
    >>> json_ready({"a": np.array([1.0, np.nan]), "b": (np.int64(2), np.inf)})
    {'a': [1.0, None], 'b': [2, None]}
    """
    import math
    from collections.abc import Mapping

    import numpy as np

    if value is None or isinstance(value, (bool, str)):
        return value
    if isinstance(value, np.bool_):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        v = float(value)
        return v if math.isfinite(v) else None
    if isinstance(value, os.PathLike):
        return os.fspath(value)
    if isinstance(value, Mapping):
        return {str(k): json_ready(v, where=f"{where}.{k}") for k, v in value.items()}
    if isinstance(value, np.ndarray):
        return [json_ready(v, where=f"{where}[]") for v in value.tolist()] if value.ndim else \
            json_ready(value.item(), where=where)
    if isinstance(value, (list, tuple)):
        return [json_ready(v, where=f"{where}[{k}]") for k, v in enumerate(value)]
    raise InputError(f"{where}: a {type(value).__name__} cannot go into a JSON report")


def write_json(path: str | os.PathLike, value, *, indent: int = 1) -> Path:
    """Write ``value`` as strict JSON (:func:`json_ready`, NaN as ``null``), atomically.

    The layout of every JSON file facevis writes: ``indent`` spaces per
    level, the default separators, ASCII only, one newline at the end.

    Parameters
    ----------
    path : str or os.PathLike
        The file; its folder must exist.
    value : object
        Anything :func:`json_ready` takes.
    indent : int
        Spaces per nesting level.

    Returns
    -------
    pathlib.Path
        ``path``.

    Raises
    ------
    InputError
        A value JSON cannot hold (the message says where it sits).

    Examples
    --------
    >>> import tempfile, pathlib
    >>> out = write_json(pathlib.Path(tempfile.mkdtemp()) / "r.json", {"rms": float("nan"), "n": (1, 2)})
    >>> print(out.read_text(), end="")
    {
     "rms": null,
     "n": [
      1,
      2
     ]
    }
    """
    import json

    text = json.dumps(json_ready(value, where=Path(path).name), indent=indent, allow_nan=False) + "\n"
    with atomic_path(path) as tmp:
        tmp.write_text(text, encoding="utf-8", newline="\n")
    return Path(path)
