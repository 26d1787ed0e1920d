"""Shared fixtures: paths found relative to the repository."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")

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
