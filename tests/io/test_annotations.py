"""The readers of a session's annotations (phonemes) and reference files (markers on the scans)."""

from __future__ import annotations

import os

import numpy as np
import pytest

from facevis.errors import FileFormatError
from facevis.io.annotations import read_phonemes, recording_phonemes
from facevis.io.reference import read_scan_markers
from facevis.io.session import load_session


def test_the_sample_phonemes_are_the_sentence(speaker_dir):
    ph = read_phonemes(speaker_dir / "recording" / "phonemes.csv")
    assert ph[0][0] == "sil" and ph[-1] == ("sil", 3.864, 5.0)
    assert all(a <= b for _, a, b in ph) and all(p[2] == q[1] for p, q in zip(ph, ph[1:]))
    assert [p for p, _, _ in ph if p in ("p", "b", "m")] == ["b", "m"]


@pytest.mark.parametrize("text, match", [("label,from,to\na,0,1\n", "phoneme, start_s, end_s"),
                                         ("phoneme,start_s,end_s\nb,0.1,x\n", "line 2: start_s and end_s"),
                                         ("phoneme,start_s,end_s\nb,0.1\n", "line 2: start_s and end_s"),
                                         (b"phoneme,start_s,end_s\n\xff,0,1\n", "not a UTF-8 text file")])
def test_a_damaged_phoneme_csv_is_named(tmp_path, text, match):
    bad = tmp_path / "p.csv"
    bad.write_bytes(text if isinstance(text, bytes) else text.encode())
    with pytest.raises(FileFormatError, match=match) as err:
        read_phonemes(bad)
    assert str(err.value).startswith(str(bad))


def test_a_missing_file_a_folder_or_a_fifo_is_no_phoneme_csv(tmp_path):
    with pytest.raises(FileFormatError, match="no such file"):
        read_phonemes(tmp_path / "missing.csv")
    with pytest.raises(FileFormatError, match="is a directory"):
        read_phonemes(tmp_path)
    os.mkfifo(tmp_path / "fifo.csv")
    with pytest.raises(FileFormatError, match="named pipe"):
        read_phonemes(tmp_path / "fifo.csv")


def test_the_phonemes_belong_to_the_session_recording_only(speaker_dir, tmp_path, session_copy):
    s = load_session(speaker_dir)
    own = recording_phonemes(s)
    assert own == read_phonemes(s.phonemes)
    assert recording_phonemes(s, s.markers) == own
    assert recording_phonemes(s, speaker_dir / "recording" / "markers.trc") == own    # the same recording
    other = tmp_path / "other.trc"
    other.write_bytes((speaker_dir / "recording" / "markers.trc").read_bytes())
    assert recording_phonemes(s, other) is None
    session_copy.edit('phonemes = "recording/phonemes.csv"', "")
    assert recording_phonemes(load_session(session_copy.path)) is None
    # without [truth] recordings, the phonemes annotate the session's own marker file
    session_copy.edit('recordings = ["recording/markers.c3d", "recording/markers.trc"]', "")
    session_copy.edit("[annotations]\n", '[annotations]\nphonemes = "recording/phonemes.csv"\n')
    s2 = load_session(session_copy.path)
    assert recording_phonemes(s2, s2.markers) == own and recording_phonemes(s2, other) is None


def test_the_reference_markers_on_the_scans(speaker_dir):
    s = load_session(speaker_dir)
    m = read_scan_markers(s.truth_scan_markers, [*s.shapes, "not_a_shape"])
    assert list(m) == list(s.shapes)
    assert set(m["neutral"]) == set(s.face_markers) | set(s.head_markers)
    assert all(v.shape == (3,) and v.dtype == np.float64 for v in m["a"].values())


@pytest.mark.parametrize("text", ['{"neutral": ', '{"neutral": {"markers": {"ULC": {"xyz": "x"}}}}',
                                  '{"neutral": {"markers": {"ULC": {"xyz": [1, 2]}}}}', '{"neutral": 3}', "[]",
                                  "\xff"])
def test_damaged_reference_markers_are_named(tmp_path, text):
    bad = tmp_path / "scans.json"
    bad.write_bytes(text.encode("latin-1"))
    with pytest.raises(FileFormatError, match="not the reference markers of the scans") as err:
        read_scan_markers(bad, ["neutral"])
    assert str(err.value).startswith(str(bad))
    with pytest.raises(FileFormatError, match="no such file"):
        read_scan_markers(tmp_path / "missing.json", ["neutral"])
