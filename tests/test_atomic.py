"""Atomic outputs: a folder of results lands whole or not at all, never among the inputs, never outside --out."""

from __future__ import annotations

import os

import pytest

from facevis._atomic import AtomicFile, check_output_folder, confined, staged_folder, temporary_folder
from facevis.errors import InputError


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


@pytest.mark.parametrize("name", ["../escape", "/etc/passwd", "a/../../b", "x\0y"])
def test_names_that_leave_the_folder_are_refused(tmp_path, name):
    with pytest.raises(InputError, match="outside the output folder"):
        confined(tmp_path, name)
    assert confined(tmp_path, "fit", "neutral.vtp") == tmp_path / "fit" / "neutral.vtp"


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
