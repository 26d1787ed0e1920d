"""The animation MP4 and the side-by-side comparison: streams, frame counts, audio on the same clock, geometry."""

from __future__ import annotations

import numpy as np
import pytest

from facevis import FacevisError
from facevis.io.session import load_session
from facevis.io.video import probe_video, read_video_frames
from facevis.render.animation import render_animation, render_compare
from facevis_apps.cli import main


@pytest.fixture(scope="module")
def run(speaker_dir, tmp_path_factory):
    out = tmp_path_factory.mktemp("anim")
    assert main(["solve", str(speaker_dir), "--out", str(out)]) == 0
    return load_session(speaker_dir), out


def test_animation_has_video_and_audio_on_one_clock(run, tmp_path):
    session, out = run
    info = render_animation(session, out / "solve", tmp_path / "animation.mp4")
    p = probe_video(tmp_path / "animation.mp4")
    assert p["has_audio"] and p["codec"] == "h264" and p["fps"] == pytest.approx(60.0)
    assert abs(p["n_frames"] - 5.0 * 60) <= 1 and info["n_frames"] == p["n_frames"]
    assert abs(p["audio_duration_s"] - p["duration_s"]) <= 1 / 60 + 1e-3  # within one frame (AAC pads a little)
    _, frame = next(read_video_frames(tmp_path / "animation.mp4", [70]))
    centre = frame[140:340, 220:420].astype(int)
    assert centre.std() > 20 and (centre[..., 0] > centre[..., 2] + 30).mean() > 0.3  # a skin-coloured face


def test_compare_lays_video_synthesis_and_error_side_by_side(run, tmp_path):
    session, out = run
    info = render_compare(session, out / "solve", tmp_path / "compare.mp4")
    p = probe_video(tmp_path / "compare.mp4")
    assert (p["width"], p["height"]) == (3 * 640, 480) and p["has_audio"]
    assert p["n_frames"] == info["n_frames"] and abs(p["audio_duration_s"] - p["duration_s"]) <= 1 / 30 + 1e-3
    _, frame = next(read_video_frames(tmp_path / "compare.mp4", [40]))
    video_panel = frame[:, :640].astype(int)
    _, original = next(read_video_frames(session.video, [43]))
    # the first panel is the original frame (labels aside): compare the face region
    assert np.abs(video_panel[60:420, 120:520] - original[60:420, 120:520].astype(int)).mean() < 8
    for k in (1, 2):
        assert frame[:, 640 * k:640 * (k + 1)].std() > 15  # the synthesized face and the heatmap are drawn


def test_compare_needs_a_video_and_a_camera(run, tmp_path):
    session, out = run
    from dataclasses import replace

    with pytest.raises(FacevisError, match="needs a file and a camera"):
        render_compare(replace(session, video=None), out / "solve", tmp_path / "c.mp4")
    assert not (tmp_path / "c.mp4").exists()


def test_missing_solve_output_is_named(run, tmp_path):
    session, _ = run
    with pytest.raises(FacevisError, match="report.json: missing from the solve folder"):
        render_animation(session, tmp_path, tmp_path / "a.mp4")


def test_compare_panels_choose_layout_and_order(run, tmp_path):
    session, out = run
    info = render_compare(session, out / "solve", tmp_path / "two.mp4", panels=("video", "error"), max_frames=12)
    p = probe_video(tmp_path / "two.mp4")
    assert (p["width"], p["height"]) == (1280, 480) and info["size"] == [1280, 480] and p["n_frames"] == 12
    _, frame = next(read_video_frames(tmp_path / "two.mp4", [5]))
    heat = frame[:, 640:].astype(int)
    assert heat.std() > 15
    # the colour bar's magenta out-of-range patch is on the heatmap panel, nowhere on the video panel
    magenta = (frame[..., 0] > 200) & (frame[..., 1] < 60) & (frame[..., 2] > 200)
    assert magenta[:, 640:].sum() > 20 and magenta[:, :640].sum() == 0
    info = render_compare(session, out / "solve", tmp_path / "face.mp4", panels=("face",), max_frames=3)
    assert info["size"] == [640, 480] and probe_video(tmp_path / "face.mp4")["n_frames"] == 3


@pytest.mark.parametrize("panels", [(), ("video", "video"), ("video", "heatmap")])
def test_compare_rejects_bad_panels(run, tmp_path, panels):
    session, out = run
    with pytest.raises(FacevisError, match="choose distinct panels"):
        render_compare(session, out / "solve", tmp_path / "c.mp4", panels=panels)
    assert not (tmp_path / "c.mp4").exists()


def test_video_panel_labels_are_drawn_and_time_stamped():
    from facevis.render.animation import _TextStamp

    text = _TextStamp()
    a, b = text.rgba("t = 1.000 s"), text.rgba("t = 1.017 s")
    assert a.shape[2] == 4 and a[..., 3].max() == 255 and not np.array_equal(a, b)
    img = np.zeros((480, 640, 3), np.uint8)
    text.draw(img, "original video")
    text.draw(img, "t = 1.000 s", corner="lower_left")
    assert img[:40, :200].max() > 200 and img[-40:, :200].max() > 200 and img[100:380].max() == 0


def test_without_a_camera_the_face_is_seen_from_its_own_front_whatever_the_session_says(run):
    from dataclasses import replace

    from facevis.render.animation import render_frames

    session, out = run
    front = render_frames(replace(session, camera=None), out / "solve", [1.0], size=(320, 240))[0]
    centre = front[60:180, 110:210].astype(int)
    assert front.shape == (240, 320, 3)
    assert (centre[..., 0] > centre[..., 2] + 30).mean() > 0.5              # the textured face fills the middle
    # the view comes from the registration (the scans' own front and up), not from the manifest's lab axes
    other = render_frames(replace(session, camera=None, lab_front=(0.0, 1.0, 0.0), lab_up=(1.0, 0.0, 0.0)),
                          out / "solve", [1.0], size=(320, 240))[0]
    assert np.array_equal(front, other)


def _angle_deg(a, b) -> float:
    a, b = np.asarray(a, float), np.asarray(b, float)
    return float(np.degrees(np.arccos(np.clip(a @ b / np.linalg.norm(a) / np.linalg.norm(b), -1.0, 1.0))))


def test_a_lab_with_other_axes_still_shows_the_face_frontal_and_upright(session_copy, tmp_path):
    """A lab whose y is up, turned about it: no camera, no [markers] up/front; the truth says where the face looks."""
    from scipy.spatial.transform import Rotation

    from facevis.io.markers import MarkerData, read_markers, write_markers
    from facevis.render.animation import load_animation
    from facevis.speaker.model import LAB_ROTATION

    Q = Rotation.from_euler("xyz", [-90.0, 35.0, 8.0], degrees=True).as_matrix()     # z up becomes y up, turned
    m = read_markers(session_copy.path / "recording" / "markers.c3d")
    turned = MarkerData(np.asarray(m.positions) @ Q.T + [310.0, -95.0, 42.0], m.names, m.rate_hz,
                        start_time_s=m.start_time_s)
    write_markers(turned, session_copy.path / "recording" / "lab_y_up.c3d")
    text = session_copy.manifest.read_text()
    text = text.replace('file = "recording/markers.c3d"', 'file = "recording/lab_y_up.c3d"')
    text = "\n".join(ln for ln in text.splitlines() if not ln.startswith(("up = ", "front = ")))
    text = text[:text.index("[video]")] + text[text.index("[truth]"):]                 # no video, no camera
    session_copy.manifest.write_text(text)
    session = load_session(session_copy.path)
    assert session.camera is None and session.lab_up is None                          # nothing said about the lab
    out = tmp_path / "run"
    assert main(["solve", str(session_copy.path), "--out", str(out)]) == 0
    true_front, true_up = Q @ LAB_ROTATION @ [0.0, 0.0, 1.0], Q @ LAB_ROTATION @ [0.0, 1.0, 0.0]
    assert _angle_deg([0.0, -1.0, 0.0], true_front) > 45                # what the usual Z-up lab's view would do
    data = load_animation(session, out / "solve")
    assert data.view_source == "registration"
    assert _angle_deg(data.front, true_front) < 10 and _angle_deg(data.up, true_up) < 10
    info = render_animation(session, out / "solve", tmp_path / "a.mp4", fps=4.0, audio=False, size=(320, 240))
    view = info["view"]
    assert view["frame"] == "head" and view["source"] == "registration"
    looking = np.subtract(view["focal_point_mm"], view["position_mm"])
    assert _angle_deg(-looking, true_front) < 10 and _angle_deg(view["view_up"], true_up) < 10
    _, frame = next(read_video_frames(tmp_path / "a.mp4", [10]))
    centre = frame[60:180, 110:210].astype(int)
    assert (centre[..., 0] > centre[..., 2] + 30).mean() > 0.5                      # the face, not its back or a chin
