"""Shared fixtures: paths found relative to the repository."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")

try:        # property tests: the same examples on every run of make test; FACEVIS_HYPOTHESIS=explore for new ones
    from hypothesis import settings as _settings

    _settings.register_profile("facevis", derandomize=True, database=None, deadline=None)
    _settings.register_profile("explore", derandomize=False, database=None, deadline=None)
    _settings.load_profile(os.environ.get("FACEVIS_HYPOTHESIS", "facevis"))
except ImportError:  # pragma: no cover - hypothesis is in the dev extra
    pass

REPO = Path(__file__).resolve().parents[1]
SAMPLE = REPO / "sample_data"
SPEAKER = SAMPLE / "digital_speaker"
FRAN = SAMPLE / "fran"


@pytest.fixture(scope="session")
def repo() -> Path:
    return REPO


@pytest.fixture(scope="session")
def speaker_dir() -> Path:
    return SPEAKER


@pytest.fixture(scope="session")
def fran_dir() -> Path:
    return FRAN


@pytest.fixture(scope="session")
def speaker_variant(tmp_path_factory):
    """Variant name -> the folder of that digital-speaker variant (``facevis sample build --variant``), no video.

    Built on first use, once per test run, and shared by every test module.
    """
    from facevis.speaker.build import build_session

    cache = {}

    def get(name):
        if name not in cache:
            cache[name] = build_session(tmp_path_factory.mktemp(name) / "session", video=False, variant=name)
        return cache[name]

    return get


@pytest.fixture()
def session_copy(tmp_path):
    """A copy of the digital speaker's manifest beside links to its real files, to damage at will.

    ``session_copy.own(rel)`` replaces the link of one file by a real copy (to
    damage it), so the shipped files are never touched.
    """
    import shutil

    root = tmp_path / "session"
    root.mkdir()
    for sub in ("scans", "marks", "generic", "recording", "truth"):
        (root / sub).mkdir()
        for f in (SPEAKER / sub).iterdir():
            (root / sub / f.name).symlink_to(f)
    shutil.copy(SPEAKER / "session.toml", root / "session.toml")

    class Copy:
        path = root
        manifest = root / "session.toml"

        @staticmethod
        def own(rel: str) -> Path:
            p = root / rel
            p.unlink()
            shutil.copy(SPEAKER / rel, p)
            return p

        @staticmethod
        def edit(old: str, new: str) -> None:
            text = (root / "session.toml").read_text()
            assert old in text, old
            (root / "session.toml").write_text(text.replace(old, new))

    return Copy
