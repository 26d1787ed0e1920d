"""Headless OpenGL set-up for off-screen rendering (imported by the rendering modules only)."""

from __future__ import annotations

import os

__all__ = ["ensure_offscreen"]


def ensure_offscreen() -> None:
    """Choose VTK's EGL render window when there is no display and the user chose none.

    Must run before the first render window is created.  With a display (or
    an explicit ``VTK_DEFAULT_OPENGL_WINDOW``) nothing changes.
    """
    if not os.environ.get("DISPLAY") and not os.environ.get("WAYLAND_DISPLAY"):
        os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")
