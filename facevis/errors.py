"""The one exception hierarchy of facevis (docs: errors).

Every error a user can cause with a wrong or damaged input is a subclass of
:class:`FacevisError`; its message is one line that names the file, what is
wrong and what was expected.  The CLI turns it into exit status 2.
"""

from __future__ import annotations

import os

__all__ = ["FacevisError", "FileFormatError", "InputError"]


class FacevisError(Exception):
    """Base class of every error facevis raises on bad input."""


class InputError(FacevisError, ValueError):
    """An argument or a combination of arguments is invalid."""


class FileFormatError(FacevisError):
    """A file is missing, unreadable, damaged or not in the expected format.

    Parameters
    ----------
    path : str or os.PathLike
        The offending file.
    problem : str
        What is wrong and, where it helps, what was expected.
    """

    def __init__(self, path: str | os.PathLike, problem: str):
        self.path = os.fspath(path)
        self.problem = problem
        super().__init__(f"{self.path}: {problem}")
