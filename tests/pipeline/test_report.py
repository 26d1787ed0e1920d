"""The run's report: JSON-ready numbers and one self-contained HTML page that needs nothing else."""

from __future__ import annotations

import base64
import json
import math
import subprocess
import sys
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest

from facevis import __version__
from facevis.errors import FileFormatError, InputError
from facevis.figures.timeseries import plot_weights
from facevis.pipeline.report import json_ready, report_numbers, write_report_html

MARKERS = ["ULC", "LLC", "CUR"]


def fit_report():
    scan = {"face_region": {"n_samples": 1000}, "distance": {"rms": 0.36, "mean": 0.13, "p95": 0.7, "max": 2.9},
            "triangles": {"n_flipped": 0, "min_angle_3d_deg": 12.6}, "void": {"n_nodes": 2},
            "markers": {"rms_mm": 0.46, "max_mm": 0.73}}
    return {"session": "digital_speaker", "method": "beier-neely",
            "summary": {"rms_mm_max": 0.41, "n_flipped_total": 0, "marker_rms_mm": np.float64(0.62)},
            "scans": {"neutral": scan, "a": {**scan, "distance": {**scan["distance"], "rms": float("nan")}}}}


def solve_report():
    return {"session": "digital_speaker", "method": "lstsq", "settings": {"ridge": 0.0, "smooth": 0.0},
            "n_frames": 300, "frames_solved": 300, "condition_number": 11709.3,
            "registration": {"shapes": {"neutral": {"rms_mm": 0.34, "max_used_mm": 0.38, "rotation_deg": 90.8,
                                                    "used": ["CUR"], "converged": True}}},
            "excluded_markers": ["ULC", "LLC"],
            "marker_rms_mm": 0.70, "marker_rms_per_marker_mm": {m: 0.5 + 0.1 * i for i, m in enumerate(MARKERS)},
            "marker_rms_per_frame_mm": np.array([0.3, np.nan, 0.4]),
            "held_out": {"rms": 0.87, "rms_per_marker": [1.18, 0.9, np.nan], "n_per_marker": [300, 300, 0]},
            "truth": {"surface": {"rms_mm": 0.70, "mean_mm": 0.41, "p95_mm": 1.46, "max_mm": 7.5, "n_frames": 50},
                      "closures": [{"phoneme": "b", "time_s": 0.53, "measured_gap_mm": 6.79}],
                      "closure_max_abs_difference_mm": {"blend": 2.58}}}


class Page(HTMLParser):
    """Collects tags and attributes; fails on nothing (html.parser is lenient) but lets us count."""

    def __init__(self):
        super().__init__()
        self.tags: list[tuple[str, dict]] = []
        self.text: list[str] = []

    def handle_starttag(self, tag, attrs):
        self.tags.append((tag, dict(attrs)))

    def handle_data(self, data):
        self.text.append(data)


def parse(path: Path) -> Page:
    page = Page()
    page.feed(path.read_text(encoding="utf-8"))
    page.close()
    return page


@pytest.fixture()
def figures(tmp_path):
    t = np.arange(60) / 60.0
    path = plot_weights(t, np.c_[np.sin(t), np.cos(t)], ["a", "i"], tmp_path / "weights.png", dpi=60)
    return {"Weights <over> time & more": path}


def test_report_numbers_merges_the_stages_and_survives_strict_json():
    numbers = report_numbers(fit_report(), solve_report(), extra={"sentence": "obaasan wa", "evaluate": {"x": np.inf}})
    assert numbers["facevis_version"] == __version__
    assert numbers["session"] == "digital_speaker"
    text = json.dumps(numbers, allow_nan=False)
    back = json.loads(text)
    assert back == numbers
    assert back["fit"]["scans"]["a"]["distance"]["rms"] is None
    assert back["fit"]["summary"]["marker_rms_mm"] == 0.62
    assert back["solve"]["marker_rms_per_frame_mm"] == [0.3, None, 0.4]
    assert back["solve"]["held_out"]["rms_per_marker"][2] is None
    assert back["evaluate"] == {"x": None}
    assert back["sentence"] == "obaasan wa"


def test_report_numbers_keeps_every_finite_number():
    def leaves(d):
        if isinstance(d, dict):
            return [x for v in d.values() for x in leaves(v)]
        if isinstance(d, list | tuple | np.ndarray):
            return [x for v in d for x in leaves(v)]
        return [d]

    src = solve_report()
    numbers = report_numbers(None, src)
    want = [float(x) for x in leaves(src) if isinstance(x, float | int) and not isinstance(x, bool)
            and math.isfinite(x)]
    got = [float(x) for x in leaves(numbers["solve"]) if isinstance(x, float | int) and not isinstance(x, bool)]
    assert got == want
    assert numbers["fit"] is None


def test_report_numbers_rejects_bad_input():
    with pytest.raises(InputError, match="different sessions"):
        report_numbers({"session": "a"}, {"session": "b"})
    with pytest.raises(InputError, match="reserved"):
        report_numbers(None, None, extra={"fit": {}})
    with pytest.raises(InputError, match="dict"):
        report_numbers([1, 2], None)
    with pytest.raises(InputError, match="cannot go into a JSON report"):
        report_numbers({"mesh": object()}, None)


def test_json_ready_converts_numpy_and_paths():
    assert json_ready({"p": Path("a/b"), "b": np.bool_(True), "a": np.arange(3), "s": np.float32(np.nan)}) == \
        {"p": "a/b", "b": True, "a": [0, 1, 2], "s": None}


def test_the_html_page_parses_and_embeds_its_figures_as_data_uris(tmp_path, figures):
    numbers = report_numbers(fit_report(), solve_report(), extra={"sentence": "obaasan <wa> kawa"})
    path = write_report_html(numbers, figures, tmp_path / "report.html", title="Run <1> & co",
                             date="2026-12-12")
    page = parse(path)
    images = [a for tag, a in page.tags if tag == "img"]
    assert len(images) == 1
    assert images[0]["src"].startswith("data:image/png;base64,")
    png = Path(figures["Weights <over> time & more"]).read_bytes()
    assert base64.b64decode(images[0]["src"].split(",", 1)[1]) == png
    assert images[0]["alt"] == "Weights <over> time & more"
    text = "".join(page.text)
    assert "Run <1> & co" in text and "obaasan <wa> kawa" in text and "digital_speaker" in text
    assert "2026-12-12" in text and __version__ in text


def test_the_html_page_has_the_tables_of_the_key_numbers(tmp_path, figures):
    path = write_report_html(report_numbers(fit_report(), solve_report()), figures, tmp_path / "r.html", title="t")
    page = parse(path)
    assert sum(tag == "table" for tag, _ in page.tags) >= 5
    text = "".join(page.text)
    for needle in ("Fit per scan", "Per marker", "Registration per shape", "Against the truth", "neutral",
                   "lstsq", "1.171e+04", "held-out RMS (mm)", "0.87", "ULC", "CUR", "7.5"):
        assert needle in text, needle


def test_the_html_page_refers_to_nothing_outside_itself(tmp_path, figures):
    path = write_report_html(report_numbers(fit_report(), solve_report()), figures, tmp_path / "r.html", title="t")
    raw = path.read_text(encoding="utf-8")
    page = parse(path)
    assert "http://" not in raw and "https://" not in raw
    for tag, attrs in page.tags:
        assert tag not in ("script", "link", "iframe", "object", "embed"), tag
        for name in ("src", "href"):
            if name in attrs:
                assert attrs[name].startswith("data:"), (tag, attrs[name][:40])
    assert "weights.png" not in raw and str(tmp_path) not in raw


def test_an_empty_report_still_makes_a_page(tmp_path):
    path = write_report_html(report_numbers(None, None), {}, tmp_path / "r.html", title="nothing yet")
    assert "<h1>nothing yet</h1>" in path.read_text(encoding="utf-8")


def test_bad_figures_raise_and_write_nothing(tmp_path, figures):
    numbers = report_numbers(fit_report(), None)
    out = tmp_path / "out"
    out.mkdir()
    fake = tmp_path / "fake.png"
    fake.write_bytes(b"not a png")
    with pytest.raises(FileFormatError, match="not a PNG"):
        write_report_html(numbers, {"x": fake}, out / "r.html", title="t")
    with pytest.raises(FileFormatError, match="cannot read"):
        write_report_html(numbers, {"x": tmp_path / "missing.png"}, out / "r.html", title="t")
    with pytest.raises(InputError, match="not a PNG"):
        write_report_html(numbers, {"x": tmp_path / "w.pdf"}, out / "r.html", title="t")
    with pytest.raises(InputError, match=".html"):
        write_report_html(numbers, figures, out / "r.txt", title="t")
    with pytest.raises(InputError, match="dict"):
        write_report_html([], figures, out / "r.html", title="t")
    assert list(out.iterdir()) == []


def test_importing_the_report_does_not_import_matplotlib():
    code = "import sys, facevis.pipeline.report; print('matplotlib' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"
