"""session.toml: reading the shipped manifest, and clear errors for damaged ones."""

from __future__ import annotations

import shutil

import pytest

from facevis import FacevisError
from facevis.session import load_session


def test_shipped_session_loads_with_absolute_paths(speaker_dir):
    s = load_session(speaker_dir / "session.toml")
    assert s.root == speaker_dir.resolve()
    assert s.markers.name == "markers.c3d" and s.markers.is_absolute()
    assert s.registration_exclude[-2:] == ("MNT", "CHN") and "CMR" not in s.registration_exclude
    summary = s.summary()
    assert summary["scans"]["a"]["file"] == "scans/a.echo"


@pytest.fixture()
def copy(tmp_path, speaker_dir):
    """A copy of the manifest beside links to the real files, to damage at will."""
    root = tmp_path / "s"
    root.mkdir()
    for sub in ("scans", "marks", "generic", "recording", "truth"):
        (root / sub).symlink_to(speaker_dir / sub)
    shutil.copy(speaker_dir / "session.toml", root / "session.toml")
    return root / "session.toml"


@pytest.mark.parametrize("edit, message", [
    (lambda t: t.replace('file = "scans/a.echo"', 'file = "scans/missing.echo"'), "no such file"),
    (lambda t: t.replace("[session]", "[sesion]"), "missing table \\[session\\]"),
    (lambda t: t + "\n[broken\n", "not valid TOML"),
    (lambda t: t.replace('start_time_s = -0.1', 'start_time_s = "soon"'), "must be a number"),
    (lambda t: t.replace('registration_exclude = [', 'registration_exclude = ["HFC", '), "not face markers"),
    (lambda t: t.replace('shapes = ["neutral", "a", "i", "u", "e", "o", "open", "close"]',
                         'shapes = ["neutral", "a"]'), "do not match"),
])
def test_damaged_manifest_names_the_file_and_the_problem(copy, edit, message):
    copy.write_text(edit(copy.read_text()))
    with pytest.raises(FacevisError, match=message) as err:
        load_session(copy.parent)
    assert "session.toml" in str(err.value)


def test_folder_without_manifest(tmp_path):
    with pytest.raises(FacevisError, match="no session manifest"):
        load_session(tmp_path)
