"""Regenerate the figures of the docs and the README from the shipped sample session.

Run from the repository root:  .venv/bin/python tools/make_doc_figures.py
The figures are committed (docs/_static/); rerun this when the generator changes.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
STATIC = ROOT / "docs" / "_static"
SESSION = ROOT / "sample_data" / "digital_speaker"
sys.path.insert(0, str(ROOT))

from facevis.render import render_scan_grid, write_png  # noqa: E402
from facevis.scanio import scan_to_mesh  # noqa: E402
from facevis.session import load_session  # noqa: E402
from facevis.videoio import probe_video, read_video_frames  # noqa: E402


def scans_grid(session):
    """The eight basis scans in one grid (README and docs)."""
    items = [(name, scan_to_mesh(session.read_scan(name))) for name in session.shapes]
    img = render_scan_grid(items, tile_size=(270, 330))
    write_png(img, STATIC / "digital_speaker_scans.png")


def video_frames(session, times=(0.0, 1.17, 2.43, 3.20)):
    """Frames of the frontal video at the paper's Fig. 11 times."""
    fps = probe_video(session.video)["fps"]
    idx = [int(round((t - session.video_start_s) * fps)) for t in times]
    frames = dict(read_video_frames(session.video, idx))
    fig, axes = plt.subplots(1, len(times), figsize=(3.2 * len(times), 2.7), dpi=110)
    for ax, t, k in zip(axes, times, idx):
        ax.imshow(frames[k][40:440, 120:520])
        ax.set_title(f"t = {t:.2f} s (frame {k})", fontsize=9)
        ax.axis("off")
    fig.tight_layout()
    fig.savefig(STATIC / "digital_speaker_video.png")
    plt.close(fig)


def generic_and_marks(session):
    """The generic mesh in (theta, height) beside the feature marks on scan /a/."""
    import pyvista as pv

    g = pv.read(session.generic_mesh)
    contours = json.loads(session.generic_contours.read_text())
    pts = np.asarray(g.points)[:, :2]
    tri = g.regular_faces
    fig, axes = plt.subplots(1, 2, figsize=(11, 6.2), dpi=100)
    ax = axes[0]
    ax.triplot(pts[:, 0], pts[:, 1], tri, lw=0.4, color="0.55")
    for c in contours["contours"].values():
        p = pts[c["nodes"] + ([c["nodes"][0]] if c["closed"] else [])]
        ax.plot(p[:, 0], p[:, 1], "-", lw=1.6, color="tab:red")
    m = np.array([pts[i] for i in contours["markers"].values()])
    ax.plot(m[:, 0], m[:, 1], "o", ms=5, color="black", label="marker nodes")
    ax.plot([], [], "-", color="tab:red", lw=1.6, label="feature contours")
    ax.set_title(f"generic mesh: {g.n_points} nodes, {g.n_cells} triangles, "
                 f"{int((g.point_data['feature_id'] >= 0).sum())} feature nodes", fontsize=10)
    ax.set_xlabel("theta (rad)")
    ax.set_ylabel("height (mm)")
    ax.invert_xaxis()  # the speaker's right on the viewer's left, as in a frontal view
    ax.set_aspect(1 / 90)
    ax.legend(loc="lower right", fontsize=8)

    ax = axes[1]
    scan = session.read_scan("a")
    lg0, lg1 = scan.lg_window
    lt0, lt1 = scan.lt_window
    img = scan.texture[lg0:lg1 + 1, lt0:lt1 + 1].transpose(1, 0, 2)[::-1]
    ax.imshow(img, extent=[scan.theta[lg0], scan.theta[lg1], scan.height[lt0], scan.height[lt1]], aspect=1 / 90)
    marks = json.loads(session.scans["a"].marks.read_text())
    for c in marks["contours"].values():
        p = np.asarray(c)
        ax.plot(p[:, 0], p[:, 1], "-o", ms=2, lw=0.9, color="yellow")
    mk = np.array(list(marks["markers"].values()))
    ax.plot(mk[:, 0], mk[:, 1], "+", ms=8, color="cyan")
    ax.set_xlim(np.pi + 0.9, np.pi - 0.9)
    ax.set_ylim(-92, 98)
    ax.set_title("feature marks on scan /a/ (texture unwrapped, void black)", fontsize=10)
    ax.set_xlabel("theta (rad)")
    fig.tight_layout()
    fig.savefig(STATIC / "generic_mesh.png")
    plt.close(fig)


def main():
    """Write every figure into docs/_static/."""
    session = load_session(SESSION)
    scans_grid(session)
    video_frames(session)
    generic_and_marks(session)


if __name__ == "__main__":
    main()
