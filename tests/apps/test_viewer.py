"""The browser viewer, end to end in headless Chromium (Playwright driving Debian's chromium)."""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
ARGS = ["--no-sandbox", "--disable-gpu", "--disable-background-networking", "--disable-component-update",
        "--disable-sync", "--no-first-run"]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_marks_survive_the_round_trip_through_the_editor_points(speaker_dir):
    from facevis.io.session import load_session
    from facevis_apps.viewer import editor_image, marks_to_points, points_to_marks

    session = load_session(speaker_dir)
    from facevis.fit.marks import read_marks

    marks = read_marks(session.scans["a"].marks)
    url, mapping = editor_image(session.read_scan("a"), marks)
    assert url.startswith("data:image/png;base64,") and mapping["width"] > 0 and mapping["height"] > 0
    pts = marks_to_points(marks, mapping)
    back = points_to_marks(pts, mapping, marks)
    for k in marks.contours:
        np.testing.assert_allclose(back.contours[k], marks.contours[k], atol=1e-9)
    for k in marks.markers:
        np.testing.assert_allclose(back.markers[k], marks.markers[k], atol=1e-9)
    assert all(0 <= p["x"] <= mapping["width"] and 0 <= p["y"] <= mapping["height"] for p in pts)


def test_the_editor_draws_low_confidence_points_and_a_dragged_point_gets_confidence_one(speaker_dir, tmp_path):
    from facevis.fit.marks import LOW_CONFIDENCE, Marks, read_marks, write_marks
    from facevis.io.session import load_session
    from facevis_apps.viewer import dropped_point, editor_image, low_confidence_count, marks_to_points, points_to_marks

    session = load_session(speaker_dir)
    hand = read_marks(session.scans["a"].marks)
    conf = {k: np.full(len(v), 0.8) for k, v in hand.contours.items()}
    conf["jaw"][[2, 5]] = 0.3
    auto = read_marks(write_marks(Marks(hand.contours, hand.markers, scan=hand.scan, contour_confidence=conf,
                                        marker_confidence={"CHN": 0.1}, marked_by="model"), tmp_path / "a.json"))
    _, mapping = editor_image(session.read_scan("a"), auto)
    pts = marks_to_points(auto, mapping)
    low = [(p["name"], p["index"]) for p in pts if p["low"]]
    assert low == [("jaw", 2), ("jaw", 5), ("CHN", 0)] and low_confidence_count(pts) == 3
    assert all(p["low"] == (p["confidence"] < LOW_CONFIDENCE) for p in pts)
    assert {p["confidence"] for p in pts if p["kind"] == "contour" and not p["low"]} == {0.8}
    assert marks_to_points(hand, mapping)[0]["confidence"] == 1.0 and low_confidence_count(
        marks_to_points(hand, mapping)) == 0
    # the editor's round trip keeps every confidence
    same = points_to_marks(pts, mapping, auto)
    assert same.to_json()["confidence"] == auto.to_json()["confidence"] and same.marked_by == "model"
    # drag the jaw's point 2 by (4, 3) mm in the image: it is a person's mark now
    i = next(k for k, p in enumerate(pts) if (p["name"], p["index"]) == ("jaw", 2))
    pts[i] = dropped_point(pts[i], pts[i]["x"] + 4, pts[i]["y"] + 3, mapping)
    assert pts[i]["confidence"] == 1.0 and not pts[i]["low"] and low_confidence_count(pts) == 2
    edited = points_to_marks(pts, mapping, auto)
    np.testing.assert_allclose(edited.contours["jaw"][2], auto.contours["jaw"][2] + [-4 / mapping["sx"], -3],
                               atol=1e-9)
    assert edited.confidence(contour="jaw", index=2) == 1.0 and edited.confidence(contour="jaw", index=5) == 0.3
    saved = read_marks(write_marks(edited, tmp_path / "saved.json"))        # what "Save marks" writes
    d = json.loads((tmp_path / "saved.json").read_text())
    assert d["marked_by"] == "model" and d["confidence"]["markers"] == {"CHN": 0.1}
    assert d["confidence"]["contours"]["jaw"][2] == 1.0 and d["confidence"]["contours"]["jaw"][5] == 0.3
    assert [(p.get("contour") or p["marker"], p.get("index")) for p in saved.low_confidence()] == [
        ("jaw", 5), ("CHN", None)]
    # a point moved on the page without a confidence of its own (an older page) also becomes 1
    j = next(k for k, p in enumerate(pts) if p["name"] == "CHN")
    pts[j] = {k: v for k, v in pts[j].items() if k not in ("confidence", "low")}
    pts[j]["y"] -= 2
    assert points_to_marks(pts, mapping, auto).confidence(marker="CHN") == 1.0


def test_a_dragged_mouth_corner_moves_in_all_three_contours_and_still_fits(speaker_dir):
    from facevis.fit.marks import match_marks, read_generic_contours, read_marks
    from facevis.io.session import load_session
    from facevis_apps.viewer import drop_point, editor_image, marks_to_points, points_to_marks

    session = load_session(speaker_dir)
    marks = read_marks(session.scans["a"].marks)
    _, mapping = editor_image(session.read_scan("a"), marks)
    pts = marks_to_points(marks, mapping)
    i = next(k for k, p in enumerate(pts) if (p["name"], p["index"]) == ("lips_outer", 0))
    moved = drop_point(pts, i, pts[i]["x"] + 1.5, pts[i]["y"] - 1.0, mapping)
    copies = [(p["name"], p["index"]) for p, q in zip(moved, pts) if (p["x"], p["y"]) != (q["x"], q["y"])]
    assert copies == [("lips_outer", 0), ("lips_inner_upper", 0), ("lips_inner_lower", 0)]
    edited = points_to_marks(moved, mapping, marks)
    want = marks.contours["lips_outer"][0] + [-1.5 / mapping["sx"], 1.0]
    for name in ("lips_outer", "lips_inner_upper", "lips_inner_lower"):
        np.testing.assert_allclose(edited.contours[name][0], want, atol=1e-9)
    match_marks(read_generic_contours(session.generic_contours), edited)     # consistent: the refit can run
    # only one copy moved (a page that moved one circle): the others follow in the marks
    one = list(pts)
    one[i] = {**pts[i], "x": pts[i]["x"] + 1.5, "y": pts[i]["y"] - 1.0}
    edited = points_to_marks(one, mapping, marks)
    np.testing.assert_allclose(edited.contours["lips_inner_lower"][0], want, atol=1e-9)
    assert edited.confidence(contour="lips_inner_lower", index=0) == 1.0


def test_images_reach_the_page_as_data_urls_and_a_damaged_image_is_named(tmp_path):
    import base64
    import io

    from PIL import Image

    from facevis import InputError
    from facevis_apps.viewer.data import jpeg_data_url, png_data_url, read_image

    rgb = np.random.default_rng(0).integers(0, 256, (12, 20, 3), dtype=np.uint8)
    url = png_data_url(rgb)
    assert url.startswith("data:image/png;base64,")
    back = np.asarray(Image.open(io.BytesIO(base64.b64decode(url.split(",", 1)[1]))))
    np.testing.assert_array_equal(back, rgb)
    jpeg = jpeg_data_url(rgb)
    assert jpeg.startswith("data:image/jpeg;base64,")
    assert Image.open(io.BytesIO(base64.b64decode(jpeg.split(",", 1)[1]))).size == (20, 12)
    rgba = np.dstack([rgb, np.full(rgb.shape[:2], 255, np.uint8)])
    Image.fromarray(rgba).save(tmp_path / "x.png")
    np.testing.assert_array_equal(read_image(tmp_path / "x.png"), rgb)  # alpha dropped
    (tmp_path / "bad.png").write_bytes(b"not a png")
    with pytest.raises(InputError, match="bad.png"):
        read_image(tmp_path / "bad.png")


def test_the_page_script_is_package_data_and_valid_javascript(tmp_path):
    import importlib.resources

    from facevis_apps.viewer import ui

    js = importlib.resources.files("facevis_apps.viewer").joinpath("playback.js")
    assert js.is_file() and ui._page_script() == js.read_text(encoding="utf-8")
    assert "play_cmd" in ui._page_script() and "fv-audio" in ui._page_script()
    node = shutil.which("node") or shutil.which("nodejs")
    if node is not None:  # the browser tests run it; node, when there, checks its syntax on its own
        (tmp_path / "playback.js").write_text(ui._page_script())
        subprocess.run([node, "--check", str(tmp_path / "playback.js")], check=True, capture_output=True)


def _complete_run(run, session):
    """A run folder with every file the viewer needs (contents do not matter to resolve_run)."""
    from facevis.kinematics.solve import SOLVE_FILES

    for rel in ["fit/report.json", *(f"solve/{n}" for n in SOLVE_FILES),
                *(f"solve/basis/{s}.vtp" for s in session.shapes)]:
        (run / rel).parent.mkdir(parents=True, exist_ok=True)
        (run / rel).write_text(f"old {rel}")


def _tree(folder):
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.fixture()
def pipeline_calls(monkeypatch):
    """facevis.pipeline.run.run_pipeline replaced by a recorder that writes a small complete run."""
    import facevis.pipeline.run

    calls = []

    def fake(session, out, **kwargs):
        calls.append((Path(out), kwargs))
        _complete_run(Path(out), session)
        (Path(out) / "solve" / "held_out.csv").write_text("new")
        return {}

    monkeypatch.setattr(facevis.pipeline.run, "run_pipeline", fake)
    return calls


def test_a_complete_run_is_viewed_as_it_is(speaker_dir, tmp_path, pipeline_calls):
    from facevis.io.session import load_session
    from facevis_apps.viewer import resolve_run

    session = load_session(speaker_dir)
    run = tmp_path / "run"
    _complete_run(run, session)
    before = _tree(run)
    got, folder = resolve_run(speaker_dir, out=run)
    assert folder == run and got.name == session.name
    assert pipeline_calls == [] and _tree(run) == before


def test_an_older_run_without_held_out_is_run_again_staged(speaker_dir, tmp_path, pipeline_calls, caplog):
    import logging

    from facevis.io.session import load_session
    from facevis_apps.viewer import missing_run_files, resolve_run

    session = load_session(speaker_dir)
    run = tmp_path / "run"
    _complete_run(run, session)
    (run / "solve" / "held_out.csv").unlink()                  # a run from before held_out.csv existed
    (run / "keep.txt").write_text("mine")
    assert missing_run_files(session, run) == ["solve/held_out.csv"]
    with caplog.at_level(logging.INFO, logger="facevis"):
        resolve_run(speaker_dir, out=run)
    (stage, kwargs), = pipeline_calls
    assert stage.parent == run.resolve() and stage.name.startswith(".facevis-")   # staged, not into RUN
    assert kwargs["check"] is False and kwargs["video"] is False
    assert "incomplete or older run (no solve/held_out.csv)" in caplog.text
    assert (run / "solve" / "held_out.csv").read_text() == "new" and (run / "keep.txt").read_text() == "mine"
    assert not [p for p in run.iterdir() if p.name.startswith(".facevis-")]
    assert missing_run_files(session, run) == []
    got, folder = resolve_run(run)               # the run alone names its session (session.json), as a 'facevis run'
    assert folder == run.resolve() and got.root == session.root


def test_a_failed_run_leaves_the_folder_as_it_was(speaker_dir, tmp_path, monkeypatch):
    import facevis.pipeline.run
    from facevis.io.session import load_session
    from facevis_apps.viewer import resolve_run

    session = load_session(speaker_dir)

    def failing(session, out, **kwargs):
        _complete_run(Path(out), session)
        raise RuntimeError("stage failed")

    monkeypatch.setattr(facevis.pipeline.run, "run_pipeline", failing)
    run = tmp_path / "run"
    _complete_run(run, session)
    (run / "solve" / "held_out.csv").unlink()
    before = _tree(run)
    with pytest.raises(RuntimeError, match="stage failed"):
        resolve_run(speaker_dir, out=run)
    assert _tree(run) == before and sorted(p.name for p in run.iterdir()) == ["fit", "solve"]
    with pytest.raises(RuntimeError):
        resolve_run(speaker_dir, out=tmp_path / "new" / "run")
    assert not (tmp_path / "new").exists()                     # no folder where there was none


def test_an_output_that_cannot_be_a_folder_is_refused_before_any_work(speaker_dir, tmp_path, monkeypatch):
    import facevis.pipeline.run
    from facevis import InputError
    from facevis_apps.viewer import resolve_run

    pipeline_calls = []
    monkeypatch.setattr(facevis.pipeline.run, "run_pipeline", lambda *a, **k: pipeline_calls.append(a))
    (tmp_path / "file").write_text("x")
    with pytest.raises(InputError, match="not a folder"):
        resolve_run(speaker_dir, out=tmp_path / "file")
    with pytest.raises(InputError, match="holds an input"):
        resolve_run(speaker_dir, out=speaker_dir.parent)
    assert pipeline_calls == []


def test_view_on_a_file_out_exits_2_with_one_line(speaker_dir, tmp_path, capsys):
    from facevis_apps.cli import main

    (tmp_path / "file").write_text("x")
    assert main(["view", str(speaker_dir), "--out", str(tmp_path / "file")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "file" in err and (tmp_path / "file").read_text() == "x"


def test_exported_figures_use_the_default_times_of_make_figures(tmp_path, monkeypatch):
    """The viewer does not choose its own frame-grid times: make_figures' default (times=None) decides."""
    import types

    import facevis.pipeline.figures
    from facevis_apps.viewer import FaceViewer

    seen = {}

    def fake(session, out, *, times=None, **kwargs):
        seen["times"] = times
        png = Path(out) / "figures" / "frames.png"
        png.parent.mkdir(parents=True)
        png.write_bytes(b"png")
        return {"frames": png}

    monkeypatch.setattr(facevis.pipeline.figures, "make_figures", fake)
    run = tmp_path / "run"
    for part in ("fit", "solve"):
        (run / part).mkdir(parents=True)
    links = []
    me = types.SimpleNamespace(session=None, run=run, times=np.array([0.0, 1.0]),
                               _media_path=lambda *parts: run.joinpath("view", *parts),
                               _add_exports=links.extend)
    dest = FaceViewer.export_figures(me)
    assert seen == {"times": None}
    assert (dest / "frames.png").read_bytes() == b"png" and links[0]["name"] == "figures/frames.png"


@pytest.fixture(scope="module")
def viewer(speaker_dir, tmp_path_factory):
    if CHROMIUM is None:
        pytest.skip("no chromium binary (make test installs Debian's chromium when run as root)")
    pytest.importorskip("playwright")
    run = tmp_path_factory.mktemp("viewer") / "run"
    port = _free_port()
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    log = open(run.parent / "server.log", "w")
    proc = subprocess.Popen([sys.executable, "-m", "facevis_apps.cli", "view", str(speaker_dir), "--out", str(run),
                             "--port", str(port)], stdout=log, stderr=subprocess.STDOUT, env=env)
    url = f"http://127.0.0.1:{port}/"
    deadline = time.time() + 240
    while time.time() < deadline:
        if proc.poll() is not None:
            pytest.fail(f"the viewer exited: {(run.parent / 'server.log').read_text()[-2000:]}")
        try:
            urllib.request.urlopen(url, timeout=2)
            break
        except OSError:
            time.sleep(1)
    else:
        proc.kill()
        pytest.fail("the viewer did not come up within 240 s")
    yield {"url": url, "run": run, "proc": proc, "port": port, "log": run.parent / "server.log"}
    if proc.poll() is None:
        proc.kill()
        proc.wait(timeout=10)
    log.close()


@pytest.fixture(scope="module")
def page(viewer):
    from playwright.sync_api import sync_playwright

    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=ARGS)
        pg = browser.new_page(viewport={"width": 1600, "height": 1200})
        pg.goto(viewer["url"])
        pg.wait_for_selector("#face-view img", timeout=60000)
        yield pg
        browser.close()


def _png(page, selector):
    import io

    from PIL import Image

    return np.asarray(Image.open(io.BytesIO(page.locator(selector).screenshot())).convert("RGB")).astype(int)


def _wait(predicate, timeout=20.0):
    t0 = time.time()
    while time.time() - t0 < timeout:
        if predicate():
            return True
        time.sleep(0.25)
    return False


def test_the_page_loads_and_the_3d_view_is_drawn(page):
    assert "facevis" in page.title() or page.locator("text=facevis: digital_speaker").count() == 1
    assert _wait(lambda: _png(page, "#face-view").std() > 20)
    img = _png(page, "#face-view")
    skin = (img[..., 0] > img[..., 2] + 30) & (img[..., 0] > 120)
    assert skin.mean() > 0.05  # a face, not a blank or uniform view
    assert page.locator("#error").count() == 0
    assert page.locator("#video-frame").get_attribute("src").startswith("data:image/jpeg")
    assert page.locator("#weights-plot img").count() == 1 and page.locator("#waveform-plot img").count() == 1


def test_moving_the_timeline_changes_the_face_and_the_video_frame(page):
    before_face = _png(page, "#face-view")
    before_src = page.locator("#video-frame").get_attribute("src")
    slider = page.locator("#timeline").locator("xpath=ancestor-or-self::*[contains(@class,'v-slider')]").first
    box = slider.bounding_box()
    page.mouse.click(box["x"] + 0.55 * box["width"], box["y"] + box["height"] / 2)
    assert _wait(lambda: "frame 0 /" not in page.inner_text("#frame-label"))
    frame = int(page.inner_text("#frame-label").split()[1])
    assert 100 < frame < 250
    assert _wait(lambda: page.locator("#video-frame").get_attribute("src") != before_src)
    assert _wait(lambda: np.abs(_png(page, "#face-view") - before_face).mean() > 0.5)
    cursor = page.locator(".weights-cursor").get_attribute("style")
    assert "left" in cursor and "0%" not in cursor.split("left:")[1][:4]
    page.click("#step-fwd")
    assert _wait(lambda: int(page.inner_text("#frame-label").split()[1]) == frame + 1)
    page.fill("#time-field", "1.17")
    page.click("#jump")
    assert _wait(lambda: int(page.inner_text("#frame-label").split()[1]) == 70)


def test_heatmap_mode_draws_the_error_with_its_colour_bar(page):
    page.click("#mode", force=True)
    page.get_by_role("option", name="error heatmap").click()
    assert _wait(lambda: (lambda im: ((im[..., 2] > im[..., 0] + 20) & (im[..., 1] > 40)).mean() > 0.03)(
        _png(page, "#face-view")))


def test_a_mark_edit_saves_a_valid_marks_file(page, viewer, speaker_dir):
    from facevis.fit.marks import read_marks
    from facevis.io.session import load_session

    page.click("#tab-marks")
    page.wait_for_selector("circle.contour", timeout=20000)
    c = page.locator("circle.contour").nth(3)
    box = c.bounding_box()
    x, y = box["x"] + box["width"] / 2, box["y"] + box["height"] / 2
    page.mouse.move(x, y)
    page.mouse.down()
    page.mouse.move(x + 4, y + 3, steps=4)
    page.mouse.up()
    page.click("#save-marks")
    path = viewer["run"] / "view" / "marks" / "neutral.json"
    assert _wait(path.is_file)
    saved = read_marks(path)
    original = read_marks(load_session(speaker_dir).scans["neutral"].marks)
    moved = [(k, i) for k in original.contours for i in range(len(original.contours[k]))
             if not np.allclose(saved.contours[k][i], original.contours[k][i], atol=1e-9)]
    assert len(moved) == 1 and saved.markers.keys() == original.markers.keys()
    assert json.loads(path.read_text())["format"] == "facevis-feature-marks"
    page.click("#refit")
    assert _wait(lambda: "refitted neutral" in page.inner_text("#edit-note"), timeout=60)
    assert page.locator("#edit-heatmap").count() == 1


def test_low_confidence_points_are_hollow_and_a_dragged_one_is_saved_with_confidence_one(page, viewer):
    from facevis.fit.marks import read_marks

    page.click("#tab-marks")
    page.wait_for_selector("circle.contour", timeout=20000)
    assert "low confidence" in page.inner_text("#edit-legend")
    assert page.locator("circle.low").count() == 0                          # hand marks: none
    # two jaw points as a model would give them (the page's state, as the server loaded it for auto marks)
    page.evaluate("""() => { const s = window.trame.state; const pts = s.get('edit_points').map((p) =>
        (p.name === 'jaw' && (p.index === 1 || p.index === 6)) ? {...p, confidence: 0.2, low: true} : p);
        s.set('edit_points', pts); }""")
    assert _wait(lambda: page.locator("circle.low").count() == 2)
    assert _wait(lambda: page.inner_text("#edit-legend").rstrip().endswith(": 2"))
    ring = page.locator("circle.low").first
    assert ring.get_attribute("fill") == "rgba(0,0,0,0)" and ring.get_attribute("stroke") != "black"
    box = ring.bounding_box()
    x, y = box["x"] + box["width"] / 2, box["y"] + box["height"] / 2
    page.mouse.move(x, y)
    page.mouse.down()
    page.mouse.move(x - 3, y + 4, steps=4)
    page.mouse.up()
    assert _wait(lambda: page.locator("circle.low").count() == 1)            # the server set it to 1
    assert _wait(lambda: page.inner_text("#edit-legend").rstrip().endswith(": 1"))
    page.click("#save-marks")
    path = viewer["run"] / "view" / "marks" / "neutral.json"
    assert _wait(lambda: "points of low confidence left" in page.inner_text("#edit-note"))
    saved = read_marks(path)
    assert [(p["contour"], p["index"], p["confidence"]) for p in saved.low_confidence()] == [("jaw", 6, 0.2)]
    assert saved.confidence(contour="jaw", index=1) == 1.0


def test_the_scan_browser_shows_the_fit_heatmap_and_the_fitted_mesh(page):
    page.click("#tab-scans")
    assert _wait(lambda: "face samples" in page.inner_text("#scan-note"))

    def diverging():  # a diverging map: scan in front of (warm) and behind (cool) the mesh
        im = _png(page, "#scan-view")
        return (im[..., 0] > im[..., 2] + 40).mean() > 0.002 and (im[..., 2] > im[..., 0] + 40).mean() > 0.002

    assert _wait(diverging)
    heat = _png(page, "#scan-view")
    assert page.locator("#fit-grid").count() == 1
    page.click("#show-fitted")
    assert _wait(lambda: np.abs(_png(page, "#scan-view") - heat).mean() > 0.5)


def test_a_damaged_file_shows_an_error_and_the_server_stays_up(page, viewer):
    (viewer["run"] / "fit" / "e.vtp").write_bytes(b"<VTKFile> damaged")
    page.click("#tab-scans")
    page.click("#scan-select", force=True)
    page.get_by_role("option", name="e", exact=True).click()
    assert _wait(lambda: page.locator("#error").count() == 1)
    assert "e.vtp" in page.inner_text("#error")
    page.click("#scan-select", force=True)
    page.get_by_role("option", name="neutral", exact=True).click()
    assert _wait(lambda: page.locator("#error").count() == 0)
    assert viewer["proc"].poll() is None


def test_export_writes_the_view_as_png(page, viewer):
    page.click("#tab-animation")
    page.click("#export-png")
    assert _wait(lambda: any((viewer["run"] / "view" / "exports").glob("view_*.png")))
    assert _wait(lambda: page.locator("#exports a").count() >= 1)  # the link follows the file


def test_the_server_serves_nothing_outside_its_media_folder(viewer):
    import urllib.error

    for rel in ("fv/../session.json", "fv/%2e%2e/session.json", "fv/../../README.md"):
        try:
            with urllib.request.urlopen(viewer["url"] + rel, timeout=5) as r:
                body = r.read()
                assert b"digital_speaker" not in body or b"<html" in body[:200].lower()
        except urllib.error.HTTPError as exc:
            assert exc.code in (403, 404)
    # it listens on 127.0.0.1 only: the kernel's table of listening sockets says so
    port_hex = f"{viewer['port']:04X}"
    rows = [line.split() for line in Path("/proc/net/tcp").read_text().splitlines()[1:]]
    local = [r[1] for r in rows if r[1].endswith(":" + port_hex) and r[3] == "0A"]  # 0A: LISTEN
    assert local and all(a.split(":")[0] == "0100007F" for a in local), local
    six = Path("/proc/net/tcp6")
    if six.is_file():
        rows6 = [line.split() for line in six.read_text().splitlines()[1:]]
        assert not [r for r in rows6 if r[1].endswith(":" + port_hex) and r[3] == "0A"
                    and r[1].split(":")[0] != "00000000000000000000000001000000"]


def test_names_from_the_page_cannot_reach_outside(page, viewer):
    outside = viewer["run"].parent / "escaped"
    page.click("#tab-marks")
    page.evaluate("window.trame.state.set('edit_scan', '../../escaped')")
    assert _wait(lambda: page.locator("#error").count() == 1)
    assert "no scan named" in page.inner_text("#error")
    page.click("#save-marks")
    time.sleep(1)
    page.evaluate("window.trame.state.set('scan', '../../escaped2')")
    page.click("#tab-scans")
    page.click("#export-png")
    time.sleep(1)
    assert not list(viewer["run"].parent.glob("escaped*")) and not outside.exists()
    assert not [p for p in viewer["run"].parent.rglob("*.json") if "escaped" in p.name]
    page.evaluate("window.trame.state.set('edit_scan', 'neutral')")
    page.evaluate("window.trame.state.set('scan', 'neutral')")
    assert _wait(lambda: page.locator("#error").count() == 0)


def test_play_runs_the_frames_on_the_audio_clock_and_pause_stops(page):
    page.click("#tab-animation")
    page.fill("#time-field", "0")
    page.click("#jump")
    assert _wait(lambda: int(page.inner_text("#frame-label").split()[1]) == 0)
    page.click("#play")
    assert _wait(lambda: page.evaluate("document.getElementById('fv-audio').currentTime") > 1.0, timeout=10)
    audio_t = page.evaluate("document.getElementById('fv-audio').currentTime")
    frame_t = int(page.inner_text("#frame-label").split()[1]) / 60.0
    assert frame_t > 0.5 and abs(frame_t - audio_t) < 0.5  # the frames follow the audio (a round trip behind)
    page.click("#play")
    assert _wait(lambda: page.evaluate("document.getElementById('fv-audio').paused"))
    time.sleep(0.5)
    held = page.inner_text("#frame-label")
    time.sleep(0.8)
    assert page.inner_text("#frame-label") == held


def test_the_server_stops_cleanly(viewer, page):
    proc = viewer["proc"]
    proc.send_signal(signal.SIGINT)
    try:
        code = proc.wait(timeout=20)
    except subprocess.TimeoutExpired:
        proc.kill()
        pytest.fail("the viewer did not stop within 20 s of SIGINT")
    assert code in (0, -signal.SIGINT, 130)
    with pytest.raises(OSError):
        socket.create_connection(("127.0.0.1", viewer["port"]), timeout=2).close()
    assert "Traceback" not in Path(viewer["log"]).read_text()
