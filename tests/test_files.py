"""Atomic outputs: a folder of results lands whole or not at all, never among the inputs, never outside --out."""

from __future__ import annotations

import os

import pytest

from facevis.errors import InputError
from facevis.files import AtomicFile, StagedFolder, atomic_path, check_output_folder, staged_folder, temporary_folder


def test_a_staged_folder_replaces_entries_only_on_success(tmp_path):
    out = tmp_path / "run"
    (out / "fit").mkdir(parents=True)
    (out / "fit" / "old.vtp").write_text("old")
    (out / "keep.txt").write_text("keep")
    with staged_folder(out) as stage:
        (stage / "fit").mkdir()
        (stage / "fit" / "new.vtp").write_text("new")
        (stage / "report.json").write_text("{}")
        assert not (out / "report.json").exists()          # nothing lands before the end
    assert sorted(p.name for p in out.iterdir()) == ["fit", "keep.txt", "report.json"]
    assert [p.name for p in (out / "fit").iterdir()] == ["new.vtp"]   # the folder replaced as a whole


def test_a_failed_call_leaves_the_folder_as_it_was(tmp_path):
    out = tmp_path / "run"
    out.mkdir()
    (out / "keep.txt").write_text("keep")
    with pytest.raises(RuntimeError), staged_folder(out) as stage:
        (stage / "fit").mkdir()
        raise RuntimeError("a stage failed")
    assert [p.name for p in out.iterdir()] == ["keep.txt"]


@pytest.mark.parametrize("exc", [RuntimeError, KeyboardInterrupt])
def test_a_failed_call_creates_no_folder(tmp_path, exc):
    out = tmp_path / "a" / "b" / "run"
    with pytest.raises(exc), staged_folder(out) as stage:
        (stage / "x").write_text("x")
        raise exc()
    assert list(tmp_path.iterdir()) == []


def test_an_output_folder_holding_an_input_is_refused(tmp_path):
    (tmp_path / "session").mkdir()
    video = tmp_path / "session" / "compare.mp4"
    video.write_bytes(b"video")
    for out in (tmp_path / "session", tmp_path):
        with pytest.raises(InputError, match="holds an input of the run"):
            check_output_folder(out, [video])
    check_output_folder(tmp_path / "session" / "out", [video])   # a new folder beside the inputs is fine
    truth = tmp_path / "session" / "truth"
    truth.mkdir()
    with pytest.raises(InputError, match="lies inside an input folder"):
        check_output_folder(truth / "sub", [video, truth])
    assert video.read_bytes() == b"video"


def test_a_file_where_the_folder_goes(tmp_path):
    (tmp_path / "file").write_text("x")
    for out in (tmp_path / "file", tmp_path / "file" / "below"):
        with pytest.raises(InputError, match="exists and is not a folder"):
            check_output_folder(out)


def test_a_read_only_folder_is_named(tmp_path, monkeypatch):
    monkeypatch.setattr(os, "access", lambda path, mode: False)
    with pytest.raises(InputError, match=f"{tmp_path / 'run'}: the output folder is not writable"):
        check_output_folder(tmp_path / "run")


def test_temporary_folders_and_files_have_the_usual_permissions(tmp_path):
    umask = os.umask(0o022)
    os.umask(umask)
    assert temporary_folder(tmp_path).stat().st_mode & 0o777 == 0o777 & ~umask
    f = AtomicFile(tmp_path / "x.txt")
    f.tmp.write_text("x")
    assert f.commit().stat().st_mode & 0o777 == 0o666 & ~umask


def test_an_unwritable_target_names_the_target_not_the_temporary_file(tmp_path, monkeypatch):
    import tempfile

    def refuse(*a, **k):
        raise PermissionError(13, "Permission denied", str(tmp_path / ".x.abc.part.txt"))

    monkeypatch.setattr(tempfile, "mkstemp", refuse)
    with pytest.raises(PermissionError) as err:
        AtomicFile(tmp_path / "x.txt")
    assert err.value.filename == str(tmp_path / "x.txt")


def test_a_commit_that_fails_midway_puts_every_old_entry_back(tmp_path, monkeypatch):
    out = tmp_path / "run"
    for name in ("fit", "solve"):
        (out / name).mkdir(parents=True)
        (out / name / "old.txt").write_text(f"old {name}")
    stage = StagedFolder(out)
    for name in ("fit", "solve"):
        (stage.path / name).mkdir()
        (stage.path / name / "new.txt").write_text(f"new {name}")
    real, calls = os.replace, []

    def flaky(src, dst):
        calls.append((src, dst))
        if len(calls) == 4:                       # the second new entry moving in
            raise OSError(28, "No space left on device", str(dst))
        return real(src, dst)

    monkeypatch.setattr(os, "replace", flaky)
    with pytest.raises(OSError):
        stage.commit()
    monkeypatch.setattr(os, "replace", real)
    assert {p.name: (p / "old.txt").read_text() for p in out.iterdir() if not p.name.startswith(".")} == {
        "fit": "old fit", "solve": "old solve"}
    stage.discard()
    assert sorted(p.name for p in out.iterdir()) == ["fit", "solve"]


def test_errors_name_the_output_path_not_the_staging_folder(tmp_path):
    out = tmp_path / "run"
    with pytest.raises(OSError) as err, staged_folder(out) as stage:
        raise OSError(28, "No space left on device", str(stage / "figures"))
    assert err.value.filename == str(out / "figures")
    with pytest.raises(InputError, match=f"^{out / 'solve' / 'x.csv'}: bad$"), staged_folder(out) as stage:
        raise InputError(f"{stage / 'solve' / 'x.csv'}: bad")


def test_a_failed_write_without_a_file_name_names_the_target(tmp_path):
    with pytest.raises(OSError) as err, atomic_path(tmp_path / "big.png"):
        raise OSError(27, "File too large")
    assert err.value.filename == str(tmp_path / "big.png") and not list(tmp_path.iterdir())


def test_stale_stages_of_dead_processes_are_removed(tmp_path):
    import subprocess
    import sys

    out = tmp_path / "run"
    out.mkdir()
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    stale = out / f".facevis-{int(dead.stdout)}-abc.part"
    (stale / "fit").mkdir(parents=True)
    mine = out / f".facevis-{os.getpid()}-xyz.part"     # a stage of a process that still runs stays
    mine.mkdir()
    with staged_folder(out) as stage:
        (stage / "x").write_text("x")
    assert not stale.exists() and mine.exists() and (out / "x").is_file()


def test_a_symlink_loop_or_a_dangling_link_as_output_folder(tmp_path):
    loop = tmp_path / "loop"
    loop.symlink_to(loop)
    with pytest.raises(InputError, match="loop"):
        check_output_folder(loop / "out")
    dangling = tmp_path / "dangling"
    dangling.symlink_to(tmp_path / "nowhere")
    with pytest.raises(InputError, match="a link to nothing"):
        check_output_folder(dangling)


# --- inputs: the one regular-file check of every reader -------------------------------------------

def test_the_regular_file_checks_name_the_file_what_it_is_and_what_was_expected(tmp_path):
    from _damage import fifo

    from facevis.errors import FileFormatError
    from facevis.files import open_regular_file, read_regular_file, require_regular_file

    for check in (require_regular_file, open_regular_file, read_regular_file):
        with pytest.raises(FileFormatError, match=r"none\.c3d: no such marker file"):
            check(tmp_path / "none.c3d", "a marker file", missing="no such marker file")
        with pytest.raises(FileFormatError, match=f"^{tmp_path}: is a directory, expected a marker file$"):
            check(tmp_path, "a marker file")
        pipe = fifo(tmp_path / f"pipe-{check.__name__}.c3d")
        with pytest.raises(FileFormatError, match=r"\.c3d: is a named pipe \(FIFO\), not a regular file; expected a "
                                                  r"marker file$"):
            check(pipe, "a marker file")
    if os.path.exists("/dev/zero"):
        with pytest.raises(FileFormatError, match="/dev/zero: is a character device, not a regular file"):
            read_regular_file("/dev/zero", "a camera file", limit=10)
    path = tmp_path / "cam.json"
    path.write_bytes(b"{}" * 8)
    assert require_regular_file(path, "a camera file").st_size == 16
    with open_regular_file(path, "a camera file") as fh:
        assert fh.read() == b"{}" * 8
    assert read_regular_file(path, "a camera file", limit=16) == b"{}" * 8
    with pytest.raises(FileFormatError, match="cam.json: 16 bytes, larger than the 15 bytes accepted for a camera "
                                              "file"):
        read_regular_file(path, "a camera file", limit=15)
