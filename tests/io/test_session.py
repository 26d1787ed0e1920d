"""session.toml: reading the shipped manifest, and clear errors for damaged ones."""

from __future__ import annotations

import shutil

import pytest

from facevis import FacevisError
from facevis.io.session import is_safe_name, load_session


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


@pytest.mark.parametrize("name", ["../../escape", "/abs/path", "a/b", "x\\u0000y", ".hidden", "", "a..b"])
def test_shape_names_that_cannot_name_a_file_are_refused(copy, name):
    text = copy.read_text().replace("[scans.a]", f'[scans."{name}"]').replace('"a", "i"', f'"{name}", "i"')
    copy.write_text(text)
    with pytest.raises(FacevisError, match="cannot name a file") as err:
        load_session(copy.parent)
    assert str(err.value).startswith(str(copy))


@pytest.mark.parametrize("name", ["../../X", "/tmp/X", "a\\u0000b"])
def test_a_session_name_that_would_move_the_output_is_refused(copy, name):
    copy.write_text(copy.read_text().replace('name = "digital_speaker"', f'name = "{name}"'))
    with pytest.raises(FacevisError, match=r"\[session\] name .* cannot name a file"):
        load_session(copy.parent)


def test_an_unsafe_folder_name_gives_a_safe_default_name(tmp_path, speaker_dir):
    root = tmp_path / "my session (2)"
    root.mkdir()
    for sub in ("scans", "marks", "generic", "recording", "truth"):
        (root / sub).symlink_to(speaker_dir / sub)
    text = (speaker_dir / "session.toml").read_text().replace('name = "digital_speaker"\n', "")
    (root / "session.toml").write_text(text)
    assert load_session(root).name == "my_session__2_"


@pytest.mark.parametrize("value", ["nan", "inf", "-inf", "1e300"])
def test_clock_offsets_must_be_finite_and_plausible(copy, value):
    copy.write_text(copy.read_text().replace("start_time_s = 0.0", f"start_time_s = {value}"))
    with pytest.raises(FacevisError, match=r"\[audio\] start_time_s .* finite number of seconds"):
        load_session(copy.parent)


def test_deeply_nested_toml_is_refused_in_one_line(copy):
    copy.write_text(copy.read_text() + "\nx = " + "[" * 100_000 + "]" * 100_000 + "\n")
    with pytest.raises(FacevisError, match="nested too deeply|not valid TOML"):
        load_session(copy.parent)


def test_a_fifo_is_not_a_manifest_or_a_scan(tmp_path, copy):
    import os

    fifo = tmp_path / "session.toml"
    os.mkfifo(fifo)
    with pytest.raises(FacevisError, match="not a regular file"):
        load_session(fifo)
    os.mkfifo(copy.parent / "x.echo")
    copy.write_text(copy.read_text().replace('file = "scans/a.echo"', 'file = "x.echo"'))
    with pytest.raises(FacevisError, match="not a regular file"):
        load_session(copy.parent)


def test_a_truth_applies_only_to_the_recordings_it_names(speaker_dir, tmp_path, copy):
    s = load_session(speaker_dir)
    assert s.truth_applies() and s.truth_applies(speaker_dir / "recording" / "markers.trc")
    other = tmp_path / "other.trc"
    other.write_bytes((speaker_dir / "recording" / "markers.trc").read_bytes())
    assert not s.truth_applies(other)
    # without [truth] recordings, the truth is the session's own marker file's
    copy.write_text(copy.read_text().replace('recordings = ["recording/markers.c3d", "recording/markers.trc"]', ""))
    s2 = load_session(copy.parent)
    assert s2.truth_applies() and not s2.truth_applies(speaker_dir / "recording" / "markers.trc")


def test_inputs_lists_every_file_the_session_reads(speaker_dir):
    s = load_session(speaker_dir)
    inputs = s.inputs()
    assert s.manifest in inputs and s.video in inputs and s.truth in inputs
    assert all(e.file in inputs and e.marks in inputs for e in s.scans.values())


def test_the_shipped_session_names_its_lips_lab_axes_annotations_and_reference(speaker_dir):
    s = load_session(speaker_dir)
    assert s.lip_markers == ("ULC", "LLC") and set(s.lip_markers) <= set(s.face_markers)
    assert s.lab_up == (0.0, 0.0, 1.0) and s.lab_front == (0.0, -1.0, 0.0)
    assert s.phonemes == (speaker_dir / "recording" / "phonemes.csv").resolve()
    assert s.truth_scan_markers == (speaker_dir / "truth" / "scans.json").resolve()
    assert s.truth_surface == "facevis.speaker.truth"
    assert s.phonemes in s.inputs() and s.truth_scan_markers in s.inputs()
    d = s.summary()
    assert d["annotations"]["phonemes"] == "recording/phonemes.csv" and d["markers"]["lips"] == ["ULC", "LLC"]


def test_a_session_without_the_new_keys_gets_the_defaults(copy):
    text = copy.read_text()
    for line in text.splitlines():
        if line.startswith(("lips =", "up =", "front =", "phonemes =", "scan_markers =", "surface =")):
            text = text.replace(line + "\n", "")
    copy.write_text(text.replace("[annotations]\n", ""))
    s = load_session(copy.parent)
    assert s.lip_markers == () and s.phonemes is None and s.truth_scan_markers is None and s.truth_surface is None
    assert s.lab_up is None and s.lab_front is None        # not said: the views come from the face's own frame
    assert s.summary()["markers"]["up"] is None


@pytest.mark.parametrize("old, new, message", [
    ('lips = ["ULC", "LLC"]', 'lips = ["ULC", "HFC"]', r"\[markers\] lips must name two face markers"),
    ('lips = ["ULC", "LLC"]', 'lips = ["ULC", "NOPE"]', r"\[markers\] lips must name two face markers"),
    ('lips = ["ULC", "LLC"]', 'lips = ["ULC", "LLC", "MNT"]', r"\[markers\] lips must name two face markers"),
    ('lips = ["ULC", "LLC"]', 'lips = "ULC"', r"\[markers\] lips must be a list of names"),
    ('lips = ["ULC", "LLC"]', 'lips = ["ULC", "ULC"]', r"\[markers\] lips has duplicate names"),
    ('front = "-y"', 'front = "+z"', r"\[markers\] up .* and front .* must be perpendicular"),
    ('front = "-y"', 'front = [0, 1, 1]', r"must be perpendicular"),
    ('up = "+z"', 'up = "z+"', r"\[markers\] up: a direction is"),
    ('up = "+z"', 'up = "upward"', r"\[markers\] up: a direction is"),
    ('front = "-y"', 'front = "-w"', r"\[markers\] front: a direction is"),
    ('up = "+z"', 'up = [0, 0, 0]', r"\[markers\] up: a direction must be a finite, non-zero vector"),
    ('up = "+z"', 'up = [0, 0]', r"\[markers\] up: a direction is"),
    ('phonemes = "recording/phonemes.csv"', 'phonemes = "recording/missing.csv"',
     r"\[annotations\] phonemes = 'recording/missing.csv': no such file"),
    ('phonemes = "recording/phonemes.csv"', 'phonemes = "recording"',
     r"\[annotations\] phonemes .* not a regular file"),
    ('scan_markers = "truth/scans.json"', 'scan_markers = "truth/nothing.json"',
     r"\[truth\] scan_markers = 'truth/nothing.json': no such file"),
    ('surface = "facevis.speaker.truth"', 'surface = "facevis/speaker/truth.py"', r"\[truth\] surface must name a "
                                                                                  r"Python module"),
    ('surface = "facevis.speaker.truth"', "surface = 3", r"\[truth\] surface must name a Python module"),
])
def test_bad_lips_lab_axes_annotations_and_reference_are_named(copy, old, new, message):
    text = copy.read_text()
    assert old in text, old
    copy.write_text(text.replace(old, new))
    with pytest.raises(FacevisError, match=message) as err:
        load_session(copy.parent)
    assert str(err.value).startswith(str(copy))


def _manifest_mutations():
    from hypothesis import strategies as st

    values = st.one_of(st.just("nan"), st.just("inf"), st.just("-1e300"), st.just('"../../x"'), st.just("[]"),
                       st.just("{}"), st.just("true"), st.just('"/etc/passwd"'), st.just('"\\u0000"'),
                       st.integers(-10, 10).map(str), st.text(max_size=8).map(lambda t: '"' + t.replace('"', "")
                                                                                  .replace("\\", "") + '"'))
    return st.tuples(st.integers(0, 10_000), st.integers(0, 200), st.text(max_size=20), values, st.booleans())


def test_damaged_manifests_give_a_session_or_one_clear_error(copy):
    """Property: whatever is cut, inserted or replaced, load_session returns a Session or a FacevisError naming the
    manifest; never another exception, never a write."""
    hypothesis = pytest.importorskip("hypothesis")

    good = copy.read_text()
    before = {p: p.stat().st_mtime_ns for p in copy.parent.rglob("*")}

    @hypothesis.settings(max_examples=150, deadline=None, derandomize=True,
                         suppress_health_check=[hypothesis.HealthCheck.function_scoped_fixture])
    @hypothesis.given(_manifest_mutations())
    def check(mutation):
        at, cut, insert, value, replace_value = mutation
        at = at % (len(good) + 1)
        if replace_value and "=" in good[at:]:
            eq = good.index("=", at)
            end = good.index("\n", eq)
            text = good[:eq + 1] + " " + value + good[end:]
        else:
            text = good[:at] + insert + good[at + cut:]
        copy.write_text(text, encoding="utf-8", errors="surrogatepass")
        try:
            s = load_session(copy.parent)
        except FacevisError as exc:
            assert str(exc).startswith(str(copy)) and "\n" not in str(exc)
        else:
            assert all(is_safe_name(n) for n in s.shapes) and is_safe_name(s.name)

    check()
    assert {p: p.stat().st_mtime_ns for p in copy.parent.rglob("*") if p.name != "session.toml"} == {
        p: t for p, t in before.items() if p.name != "session.toml"}
