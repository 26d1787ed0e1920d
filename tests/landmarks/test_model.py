"""The face-landmark runtime: MediaPipe's detector and face mesh in LiteRT, with MediaPipe's pre- and post-processing.

The crop and its inverse are checked analytically; the networks on a frontal render of the digital speaker,
whose eyes, nose and mouth are where its truth says.
"""

from __future__ import annotations

import numpy as np
import pytest

from facevis.errors import InputError
from facevis.landmarks import model as M


def test_the_detector_has_896_anchors_on_its_two_grids():
    a = M.ssd_anchors()
    assert a.shape == (896, 2)
    assert np.all((a > 0) & (a < 1))
    # 16 x 16 cells of 2 anchors, then 8 x 8 cells of 6, in row order
    assert np.allclose(a[0], [0.5 / 16, 0.5 / 16]) and np.allclose(a[1], a[0])
    assert np.allclose(a[512], [0.5 / 8, 0.5 / 8]) and np.allclose(a[512:518], a[512])


@pytest.mark.parametrize("angle", [0.0, 0.3, -1.1, np.pi / 2])
def test_a_point_seen_in_the_crop_maps_back_to_where_it_is_in_the_image(angle):
    """A bright pixel's centre, found in the turned and scaled crop, returns to its place (bilinear: 0.5 px)."""
    img = np.zeros((240, 320, 3), np.uint8)
    v, u = 131, 187
    img[v - 1:v + 2, u - 1:u + 2] = 255
    centre, side = (170.0, 120.0), 150.0
    crop = M.crop_square(img, centre, side, angle, 192, fill="zero")
    w = crop[:, :, 0]
    rows, cols = np.nonzero(w > 0.5 * w.max())
    wt = w[rows, cols]
    # the centroid of the crop's pixel centres
    found = np.array([[(cols + 0.5) @ wt / wt.sum(), (rows + 0.5) @ wt / wt.sum()]])
    back = M.from_crop(found, centre, side, angle, 192)[0]
    assert np.hypot(back[0] - (u + 0.5), back[1] - (v + 0.5)) < 0.5


def test_a_region_from_landmarks_is_level_and_holds_them():
    pts = np.zeros((M.N_LANDMARKS, 2))
    rng = np.random.default_rng(0)
    pts[:] = rng.uniform([100, 80], [200, 220], size=(M.N_LANDMARKS, 2))
    t = 0.4
    R = np.array([[np.cos(t), -np.sin(t)], [np.sin(t), np.cos(t)]])
    pts[M.EYE_CORNERS[0]] = [120, 120]
    pts[M.EYE_CORNERS[1]] = [180, 120]
    turned = (pts - 150) @ R.T + 150
    centre, side, angle = M.FaceLandmarker.roi_from_landmarks(turned)
    assert angle == pytest.approx(t)
    # every landmark lies inside the square, which is 1.5 times their extent in the face's own axes
    local = (turned - centre) @ R
    assert np.abs(local).max() <= side / 2 + 1e-9
    assert side == pytest.approx(M.ROI_SCALE * max(np.ptp(local, axis=0)))


@pytest.fixture(scope="module")
def landmarker():
    return M.FaceLandmarker()


def test_no_face_in_a_blank_picture(landmarker):
    assert landmarker(np.zeros((240, 320, 3), np.uint8)) is None
    assert landmarker.detect(np.full((240, 320, 3), 128, np.uint8)) is None


def test_a_picture_that_is_not_rgb_is_refused(landmarker):
    with pytest.raises(InputError, match="RGB"):
        landmarker(np.zeros((240, 320), np.uint8))


def test_the_digital_speakers_face_in_a_frontal_render(landmarker, speaker_dir):
    """The landmarks of the eyes, nose tip and mouth land on the digital speaker's true features."""
    import json

    from facevis.conventions import cylindrical_to_cartesian
    from facevis.fit.autorefine import TexturePlane
    from facevis.fit.sampler import ARC_RADIUS
    from facevis.io.scans import read_scan, scan_to_mesh
    from facevis.render.landmarks import front_camera_for, render_for_landmarks

    scan = read_scan(speaker_dir / "scans" / "neutral.echo", texture=speaker_dir / "scans" / "neutral.png")
    mesh = scan_to_mesh(scan)
    camera = front_camera_for(mesh)
    image, depth = render_for_landmarks(mesh, scan.texture, camera)
    assert np.isfinite(depth).mean() > 0.3
    found = landmarker(image)
    assert found is not None and found.score > 0.9
    assert found.points.shape == (M.N_LANDMARKS, 3)
    truth = json.loads((speaker_dir / "truth" / "scans.json").read_text())["neutral"]["marks"]

    plane = TexturePlane(scan)

    def seen(contour):
        th_h = np.asarray(truth[contour], float)
        r = plane.radius_at(th_h * [ARC_RADIUS, 1.0])
        return camera.project(cylindrical_to_cartesian(th_h[:, 0], th_h[:, 1], r))

    px_per_mm = camera.fx / (camera.center[2] - 100.0)
    for contour, idx in (("eye_right", [33, 133]), ("eye_left", [263, 362]), ("lips_outer", [61, 291])):
        corners = seen(contour)
        corners = corners[[np.argmin(corners[:, 0]), np.argmax(corners[:, 0])]]
        model = found.uv[idx][np.argsort(found.uv[idx][:, 0])]
        # within 4 mm: the raw network, before any refinement on the texture
        assert np.abs(model - corners).max() < 4.0 * px_per_mm, contour
    # the speaker's right eye is on the picture's left: not mirrored
    assert found.uv[33, 0] < found.uv[263, 0]


def test_without_the_runtime_the_error_says_how_to_install_it(monkeypatch):
    import builtins

    real = builtins.__import__

    def no_litert(name, *args, **kwargs):
        if name.startswith("ai_edge_litert"):
            raise ImportError(name)
        return real(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_litert)
    with pytest.raises(M.MissingExtraError, match=r'pip install "facevis\[marks\]"'):
        M.FaceLandmarker()
