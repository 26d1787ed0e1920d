"""Paper figures: written, not blank, in every format; bad input raises and writes nothing."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from matplotlib.image import imread

from facevis.errors import FacevisError, InputError
from facevis.figures.style import FIGURE_EXTENSIONS, OKABE_ITO, STYLE, figure_style, new_figure, save_figure
from facevis.figures.timeseries import (
    PAPER_TIMES_S,
    default_frame_times,
    frame_grid,
    plot_lip_gap,
    plot_marker_errors,
    plot_waveform,
    plot_weights,
)
from facevis.io.annotations import read_phonemes
from facevis.io.audio import read_wav

RATE = 60.0
T = np.arange(180) / RATE
NAMES = ["neutral", "a", "i", "u", "e", "o", "open", "close"]
MARKERS = ["ULC", "LLC", "CUR", "CUL", "JWR"]
PHONEMES = [("sil", 0.0, 0.4), ("o", 0.4, 0.9), ("b", 0.9, 1.1), ("a", 1.1, 2.0), ("m", 2.0, 2.5), ("sil", 2.5, 3.0)]


def weights():
    k = np.arange(len(NAMES))
    return np.sin(2 * np.pi * (T[:, None] * (0.5 + 0.2 * k) + 0.1 * k)) * 0.5


def errors(scale=1.0):
    rng = np.random.default_rng(3)
    e = np.abs(rng.normal(0.6, 0.3, (T.size, len(MARKERS)))) * scale
    e[20:30, 1] = np.nan
    return e


def pixel_std(path) -> float:
    image = imread(path)[:, :, :3]
    return float(image.std())


def dpi_of(path) -> float:
    from PIL import Image

    with Image.open(path) as im:
        return float(im.info["dpi"][0])


def make(kind, path, **kw):
    if kind == "waveform":
        x = np.sin(2 * np.pi * 150 * np.arange(30000) / 10000.0) * np.hanning(30000)
        return plot_waveform(x, 10000, path, phonemes=PHONEMES, title="a sentence", **kw)
    if kind == "weights":
        return plot_weights(T, weights(), NAMES, path, phonemes=PHONEMES, **kw)
    if kind == "marker_errors":
        return plot_marker_errors(T, errors(), MARKERS, path, held_out=errors(1.4), phonemes=PHONEMES, **kw)
    if kind == "lip_gap":
        gap = 5 + 4 * np.sin(2 * np.pi * T)
        return plot_lip_gap(T, gap, gap + 0.5, path, markers=("ULC", "LLC"), phonemes=PHONEMES,
                            extra={"corrected": gap + 0.1}, **kw)
    if kind == "frame_grid":
        rng = np.random.default_rng(0)
        ims = [rng.integers(0, 256, (60, 80, 3), dtype=np.uint8) for _ in PAPER_TIMES_S]
        syn = [np.full((60, 80, 3), 0.25 * k) for k in range(len(PAPER_TIMES_S))]
        return frame_grid(ims, syn, PAPER_TIMES_S, path, **kw)
    raise AssertionError(kind)


KINDS = ["waveform", "weights", "marker_errors", "lip_gap", "frame_grid"]


@pytest.mark.parametrize("kind", KINDS)
def test_every_figure_is_written_as_a_300_dpi_png_that_is_not_blank(kind, tmp_path):
    path = make(kind, tmp_path / f"{kind}.png")
    assert path == tmp_path / f"{kind}.png" and path.is_file()
    assert pixel_std(path) > 0.05
    assert dpi_of(path) == pytest.approx(300, abs=1)
    assert [p.name for p in tmp_path.iterdir()] == [path.name]        # no temporary file left


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("ext", [".pdf", ".svg"])
def test_every_figure_writes_pdf_and_svg_by_extension(kind, ext, tmp_path):
    path = make(kind, tmp_path / f"{kind}{ext}")
    data = path.read_bytes()
    if ext == ".pdf":
        assert data.startswith(b"%PDF")
    else:
        assert b"<svg" in data[:2000]
    assert len(data) > 2000


def test_the_dpi_option_sets_the_png_resolution(tmp_path):
    path = make("weights", tmp_path / "w.png", dpi=100)
    assert dpi_of(path) == pytest.approx(100, abs=1)
    assert imread(path).shape[1] == pytest.approx(700, abs=2)        # 7 inches


def test_figures_use_the_house_style_and_leave_the_global_rc_alone():
    import matplotlib as mpl

    before = mpl.rcParams["font.size"]
    with figure_style():
        assert mpl.rcParams["font.size"] == STYLE["font.size"]
        colors = [c["color"] for c in mpl.rcParams["axes.prop_cycle"]]
        assert colors[: len(OKABE_ITO)] == list(OKABE_ITO)
        assert len(set(zip(colors, [c["linestyle"] for c in mpl.rcParams["axes.prop_cycle"]]))) == 16
    assert mpl.rcParams["font.size"] == before


def test_the_real_recording_and_phonemes_make_a_waveform(speaker_dir, tmp_path):
    x, rate = read_wav(speaker_dir / "recording" / "audio.wav")
    phonemes = read_phonemes(speaker_dir / "recording" / "phonemes.csv")
    assert phonemes[0][0] == "sil" and all(s <= e for _, s, e in phonemes)
    path = plot_waveform(x, rate, tmp_path / "wave.png", phonemes=phonemes)
    assert pixel_std(path) > 0.05


def test_blank_heat_strip_pixels_differ_where_errors_differ(tmp_path):
    """A strip of zeros and a strip of large errors do not make the same picture."""
    low = np.zeros((T.size, 3))
    high = np.full((T.size, 3), 5.0)
    a = imread(plot_marker_errors(T, low, ["x", "y", "z"], tmp_path / "a.png", vmax=5.0, dpi=80))
    b = imread(plot_marker_errors(T, high, ["x", "y", "z"], tmp_path / "b.png", vmax=5.0, dpi=80))
    assert a.shape == b.shape and np.abs(a - b).mean() > 0.01


def test_importing_the_modules_does_not_import_matplotlib():
    code = "import sys, facevis, facevis.figures.timeseries; print('matplotlib' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


BAD = [
    ("unknown extension", lambda p: plot_weights(T, weights(), NAMES, p.with_suffix(".jpg"))),
    ("weights rows", lambda p: plot_weights(T[:-1], weights(), NAMES, p)),
    ("names count", lambda p: plot_weights(T, weights(), NAMES[:-1], p)),
    ("names string", lambda p: plot_weights(T, weights()[:, :1], "a", p)),
    ("times decrease", lambda p: plot_weights(T[::-1], weights(), NAMES, p)),
    ("bad phoneme", lambda p: plot_weights(T, weights(), NAMES, p, phonemes=[("a", 2.0, 1.0)])),
    ("phoneme not a triple", lambda p: plot_weights(T, weights(), NAMES, p, phonemes=["a"])),
    ("waveform NaN", lambda p: plot_waveform(np.array([0.0, np.nan, 0.1]), 100, p)),
    ("waveform rate", lambda p: plot_waveform(np.zeros(10), 0, p)),
    ("waveform 3-D", lambda p: plot_waveform(np.zeros((4, 2, 2)), 10, p)),
    ("errors shape", lambda p: plot_marker_errors(T, errors()[:, :-1], MARKERS, p)),
    ("held-out shape", lambda p: plot_marker_errors(T, errors(), MARKERS, p, held_out=errors()[:-1])),
    ("negative error", lambda p: plot_marker_errors(T, -errors(), MARKERS, p)),
    ("all NaN", lambda p: plot_marker_errors(T, np.full((T.size, 2), np.nan), ["a", "b"], p)),
    ("uneven times", lambda p: plot_marker_errors(T ** 2 + T, errors(), MARKERS, p)),
    ("vmax", lambda p: plot_marker_errors(T, errors(), MARKERS, p, vmax=0)),
    ("lip gap length", lambda p: plot_lip_gap(T, T, T[:-1], p)),
    ("lip gap extra", lambda p: plot_lip_gap(T, T, T, p, extra={"c": T[:3]})),
    ("lip gap inf", lambda p: plot_lip_gap(T, T, np.full(T.size, np.inf), p)),
    ("lip gap markers", lambda p: plot_lip_gap(T, T, T, p, markers=("ULC",))),
    ("grid counts", lambda p: frame_grid([np.zeros((4, 4, 3))], [], [0.0], p)),
    ("grid times", lambda p: frame_grid([np.zeros((4, 4, 3))] * 2, [np.zeros((4, 4, 3))] * 2, [0.0], p)),
    ("grid empty", lambda p: frame_grid([], [], [], p)),
    ("grid channels", lambda p: frame_grid([np.zeros((4, 4, 2))], [np.zeros((4, 4, 3))], [0.0], p)),
    ("grid float range", lambda p: frame_grid([np.full((4, 4, 3), 2.0)], [np.zeros((4, 4, 3))], [0.0], p)),
    ("grid labels", lambda p: frame_grid([np.zeros((4, 4, 3))], [np.zeros((4, 4, 3))], [0.0], p, labels="ab")),
    ("dpi", lambda p: plot_weights(T, weights(), NAMES, p, dpi=10)),
]


@pytest.mark.parametrize("case", BAD, ids=[c[0] for c in BAD])
def test_bad_input_raises_one_line_input_error_and_writes_nothing(case, tmp_path):
    _, call = case
    out = tmp_path / "out"
    out.mkdir()
    with pytest.raises(InputError) as info:
        call(out / "figure.png")
    assert isinstance(info.value, FacevisError)
    assert "\n" not in str(info.value)
    assert list(out.iterdir()) == []


def test_a_failing_save_leaves_no_file_and_keeps_an_existing_one(tmp_path, monkeypatch):
    from matplotlib.figure import Figure

    path = tmp_path / "w.png"
    path.write_bytes(b"old")

    def boom(self, *args, **kwargs):
        raise RuntimeError("disk full")

    monkeypatch.setattr(Figure, "savefig", boom)
    with pytest.raises(RuntimeError):
        plot_weights(T, weights(), NAMES, path)
    assert path.read_bytes() == b"old"
    assert [p.name for p in tmp_path.iterdir()] == ["w.png"]


def test_figure_extensions_are_png_pdf_svg():
    assert FIGURE_EXTENSIONS == (".png", ".pdf", ".svg")


def test_default_frame_times_are_the_papers_when_the_recording_spans_them():
    assert default_frame_times(np.arange(301) / 60.0) == list(PAPER_TIMES_S)          # 5 s: the paper's times
    short = np.arange(121) / 60.0                                                   # 2 s: shorter than 3.2 s
    times = default_frame_times(short)
    assert times == [0.0, short[40], short[80], 2.0] and all(0.0 <= t <= 2.0 for t in times)
    assert default_frame_times(short + 10.0, n=3) == [10.0, short[60] + 10.0, 12.0]  # a clock that starts late
    with pytest.raises(InputError):
        default_frame_times([])


def test_lip_gap_names_its_markers_and_needs_none(tmp_path):
    gap = 5 + 4 * np.sin(2 * np.pi * T)
    assert plot_lip_gap(T, gap, gap, tmp_path / "a.svg", markers=("UL", "LL")).read_text().count("UL\u2013LL") == 1
    assert "lip gap (mm)" in plot_lip_gap(T, gap, gap, tmp_path / "b.svg").read_text()


def test_save_figure_checks_the_path_and_dpi_before_writing(tmp_path):
    fig = new_figure((2.0, 1.0))
    with pytest.raises(InputError, match="unknown figure extension"):
        save_figure(fig, tmp_path / "f.jpg", 300)
    with pytest.raises(InputError, match="dpi"):
        save_figure(fig, tmp_path / "f.png", 10)
    assert list(tmp_path.iterdir()) == []
    assert save_figure(fig, tmp_path / "f.png", 100).read_bytes()[:4] == b"\x89PNG"
