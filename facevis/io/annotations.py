"""Annotations of a recording: its phoneme intervals (docs: session.toml, ``[annotations]``).

An annotation says what happened when in a recording, on the marker clock;
it is not a measurement and not a truth.  The one kind facevis reads is the
phoneme intervals of the speech (``[annotations] phonemes``): a CSV with the
columns ``phoneme, start_s, end_s``, one interval a row, in time order.  The
figures label their time axes with them, and the evaluation against a
reference (:mod:`facevis.evaluation.reference`) measures the lip gap at the
lip closures (:data:`facevis.conventions.BILABIALS`) they mark.

Examples
--------
>>> from pathlib import Path
>>> import facevis
>>> from facevis.io.session import load_session
>>> s = load_session(Path(facevis.__file__).resolve().parents[1] / "sample_data" / "digital_speaker")
>>> [p for p in recording_phonemes(s) if p[0] == "m"]
[('m', 3.2256, 3.3264)]
"""

from __future__ import annotations

import csv
import io
import os
from pathlib import Path

from facevis.errors import FileFormatError
from facevis.files import open_regular_file

__all__ = ["read_phonemes", "recording_phonemes"]


def read_phonemes(path: str | os.PathLike) -> list[tuple[str, float, float]]:
    """Read phoneme intervals from a CSV with columns ``phoneme, start_s, end_s``.

    Parameters
    ----------
    path : str or os.PathLike
        A CSV such as ``sample_data/digital_speaker/recording/phonemes.csv``.

    Returns
    -------
    list of (str, float, float)
        ``(label, start_s, end_s)`` in file order.

    Raises
    ------
    FileFormatError
        Missing file (or not a regular file), not UTF-8 text, missing
        columns or a value that is not a number.
    """
    path = Path(path)
    with open_regular_file(path, "a phoneme CSV") as fh:
        try:
            data = fh.read()
        except OSError as exc:
            raise FileFormatError(path, f"cannot read the phoneme CSV ({exc.strerror or exc})") from None
    try:
        rows = list(csv.DictReader(io.StringIO(data.decode("utf-8"), newline="")))
    except UnicodeDecodeError:
        raise FileFormatError(path, "not a UTF-8 text file (expected the phoneme CSV)") from None
    except csv.Error as exc:
        raise FileFormatError(path, f"not a CSV file ({exc})") from None
    out = []
    for k, row in enumerate(rows, start=2):
        try:
            out.append((row["phoneme"], float(row["start_s"]), float(row["end_s"])))
        except KeyError:
            raise FileFormatError(path, "expected the columns phoneme, start_s, end_s") from None
        except (TypeError, ValueError):
            raise FileFormatError(path, f"line {k}: start_s and end_s must be numbers") from None
    return out


def recording_phonemes(session, recording: str | os.PathLike | None = None) -> list[tuple[str, float, float]] | None:
    """The phoneme intervals of a session's recording, or None when there are none for ``recording``.

    The phonemes annotate the session's recording: its ``[markers] file``
    and the other files of the same recording listed as ``[truth]
    recordings`` (:meth:`~facevis.io.session.Session.truth_applies`).  A
    solve of any other marker file gets none.

    Parameters
    ----------
    session : Session
    recording : path-like, optional
        The marker file a solve describes (``SolveResult.recording``);
        default the session's own.

    Returns
    -------
    list of (str, float, float) or None
        :func:`read_phonemes` of ``[annotations] phonemes``; None when the
        session names no phonemes or ``recording`` is another recording.
    """
    if session.phonemes is None:
        return None
    if recording is not None and not session.truth_applies(recording):
        own = session.markers
        p = Path(recording)
        if own is None or not (p.resolve() == own or (p.exists() and own.exists() and os.path.samefile(p, own))):
            return None
    return read_phonemes(session.phonemes)
