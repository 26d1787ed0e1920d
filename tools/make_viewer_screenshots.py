"""Screenshots of the browser viewer for the docs (docs/_static/viewer_*.png).

Run from the repository root:  .venv/bin/python tools/make_viewer_screenshots.py [RUN_DIR]
It serves RUN_DIR (default: a fresh run of the digital speaker under out/viewer-shots) and drives
Debian's chromium with Playwright.
"""

from __future__ import annotations

import io
import shutil
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
STATIC = ROOT / "docs" / "_static"
ARGS = ["--no-sandbox", "--disable-gpu", "--disable-background-networking", "--disable-component-update",
        "--disable-sync", "--no-first-run"]


def _save(png: bytes, path: Path, width: int = 1200) -> None:
    from PIL import Image

    img = Image.open(io.BytesIO(png)).convert("RGB")
    img = img.resize((width, round(img.height * width / img.width)), Image.LANCZOS)
    img.save(path, optimize=True)
    print("wrote", path)


def main():
    """Serve a run and take the three screenshots of the docs."""
    from playwright.sync_api import sync_playwright

    target = sys.argv[1] if len(sys.argv) > 1 else str(ROOT / "sample_data" / "digital_speaker")
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    cmd = [sys.executable, "-m", "facevis_apps.cli", "view", target, "--port", str(port)]
    if len(sys.argv) <= 1:
        cmd += ["--out", str(ROOT / "out" / "viewer-shots")]
    proc = subprocess.Popen(cmd)
    try:
        for _ in range(300):
            try:
                urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=2)
                break
            except OSError:
                time.sleep(1)
        with sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=shutil.which("chromium"), args=ARGS)
            page = browser.new_page(viewport={"width": 1560, "height": 1000})
            page.goto(f"http://127.0.0.1:{port}/")
            page.wait_for_selector("#face-view img", timeout=60000)
            page.fill("#time-field", "1.17")
            page.click("#jump")
            page.click("#mode", force=True)
            page.get_by_role("option", name="error heatmap").click()
            page.click("#show-vectors")
            page.evaluate("window.scrollTo(0, 0)")
            time.sleep(4)
            _save(page.screenshot(), STATIC / "viewer_animation.png")
            page.click("#tab-scans")
            time.sleep(4)
            _save(page.screenshot(), STATIC / "viewer_scans.png")
            page.click("#tab-marks")
            page.wait_for_selector("circle.contour", timeout=20000)
            time.sleep(2)
            _save(page.screenshot(), STATIC / "viewer_marks.png")
            browser.close()
    finally:
        proc.terminate()
        proc.wait(timeout=30)


if __name__ == "__main__":
    main()
