"""Error heatmaps: non-blank pictures, grey where there is no evidence, colour bars, a front view, the comparison."""

from __future__ import annotations

import matplotlib as mpl
import numpy as np
import pytest
import pyvista as pv

from facevis.errors import InputError
from facevis.evaluation.camera import Camera
from facevis.figures.errors import plot_error_scatter
from facevis.render.errors import render_error_comparison, render_error_heatmap


@pytest.fixture(scope="module")
def face():
    """A plane facing the front (-y) of the lab frame: x to the speaker's left, z up."""
    plane = pv.Plane(center=(0, 0, 0), direction=(0, -1, 0), i_size=100, j_size=120, i_resolution=40,
                     j_resolution=40).triangulate()
    p = np.asarray(plane.points)
    # the speaker's left half (+x) has no evidence; the error grows upward (+z) from 0 to 2.5 mm
    field = np.where(p[:, 0] > 2.0, np.nan, (p[:, 2] + 50.0) / 40.0)
    return plane, field


def _greyish(img):
    f = img.astype(int)
    return (np.abs(f[..., 0] - f[..., 1]) < 14) & (np.abs(f[..., 1] - f[..., 2]) < 14) & (f[..., 0] > 140) & \
        (f[..., 0] < 240)


def _near(img, rgb, tol=40):
    return np.abs(img.astype(int) - np.asarray(rgb, dtype=int)).sum(axis=-1) < tol


def test_heatmap_is_grey_without_evidence_and_seen_from_the_front(face):
    plane, field = face
    img = render_error_heatmap(plane, field, vmax=2.0, window_size=(480, 600))
    assert img.shape == (600, 480, 3) and img.dtype == np.uint8
    assert img.std() > 20                                           # not blank
    h, w = img.shape[:2]
    body = img[int(0.2 * h):int(0.7 * h)]
    right, left = body[:, int(0.6 * w):int(0.9 * w)], body[:, int(0.1 * w):int(0.4 * w)]
    assert _greyish(right).mean() > 0.9                              # the speaker's left: on the picture's right
    assert _greyish(left).mean() < 0.05
    blue = (right[..., 2].astype(int) - right[..., 0]) > 40
    assert blue.mean() < 0.01                                        # no evidence is grey, not blue
    # up is up: the error grows with z, so the top of the field is yellow or above-range magenta, the bottom dark
    col = left[:, left.shape[1] // 2].astype(int)
    assert col[: len(col) // 4].sum(axis=1).mean() > col[-len(col) // 4:].sum(axis=1).mean() + 150


def test_heatmap_has_a_colour_bar_and_out_of_range_colour(face):
    plane, field = face
    img = render_error_heatmap(plane, field, vmax=2.0, window_size=(480, 600))
    strip = img[int(0.85 * img.shape[0]):]
    lut = mpl.colormaps["viridis"]
    lo, hi = (np.array(lut(0.02)[:3]) * 255).round(), (np.array(lut(0.98)[:3]) * 255).round()
    assert _near(strip, lo).sum() > 50 and _near(strip, hi).sum() > 50     # the bar spans the map
    assert _near(img, (255, 0, 255), 60).sum() > 100                         # above 2 mm: magenta


def test_markers_vectors_and_labels_are_drawn(face):
    plane, field = face
    mk = np.array([[-30.0, -2, -30], [-30, -2, 10], [30, -2, 0], [np.nan, np.nan, np.nan]])
    plain = render_error_heatmap(plane, field, vmax=2.0)
    img = render_error_heatmap(plane, field, vmax=2.0, markers_measured=mk, markers_synth=mk + [6.0, 0, 0],
                               labels=["A", "B", "C", "D"], title="t = 1.17 s")
    assert _near(img, (0, 0, 0), 30).sum() > _near(plain, (0, 0, 0), 30).sum() + 100   # black nodes and vectors
    h, w = img.shape[:2]

    def whitish(a):
        return (a[int(0.15 * h):int(0.75 * h), int(0.05 * w):int(0.45 * w)].min(axis=-1) > 190).sum()

    assert whitish(img) > whitish(plain) + 50                          # white measured markers on the field


def test_signed_field_uses_a_diverging_map(face):
    plane, field = face
    img = render_error_heatmap(plane, field - 1.25, vmax=1.0, signed=True)
    assert (img[..., 2].astype(int) - img[..., 0] > 60).sum() > 500     # cool (negative) values are blue
    assert (img[..., 0].astype(int) - img[..., 2] > 60).sum() > 500     # warm (positive) ones red


def test_heatmap_renders_from_a_camera(face):
    plane, field = face
    # a camera 400 mm in front of the plane (at -y), looking along +y, image x right = +x, image y down = -z
    R = np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])
    cam = Camera(width=320, height=240, fx=400.0, fy=400.0, cx=160.0, cy=120.0, R=R, t=-R @ [0.0, -400.0, 0.0])
    img = render_error_heatmap(plane, field, vmax=2.0, camera=cam)
    assert img.shape == (240, 320, 3)
    assert _greyish(img[80:150, 175:215]).mean() > 0.9 and _greyish(img[80:150, 105:150]).mean() < 0.05


def test_the_front_view_follows_the_lab_directions_it_is_given(face):
    """The same face in another lab (y up, looking toward +x): the same picture when the view is told so."""
    plane, field = face
    R = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, 1.0], [-1.0, 0.0, 0.0]])     # a rotation (det 1)
    turned = plane.copy()
    turned.points = np.asarray(plane.points) @ R.T           # -y -> +x (front), +z -> +y (up), +x -> -z
    assert np.allclose(R @ [0, -1, 0], [1, 0, 0]) and np.allclose(R @ [0, 0, 1], [0, 1, 0])
    assert np.linalg.det(R) == pytest.approx(1.0)
    a = render_error_heatmap(plane, field, vmax=2.0)
    b = render_error_heatmap(turned, field, vmax=2.0, front="+x", up="+y")
    assert np.abs(a.astype(int) - b).mean() < 2.0
    c = render_error_heatmap(turned, field, vmax=2.0)        # the default lab directions: the face seen edge-on
    assert np.abs(a.astype(int) - c).mean() > 10


def test_bad_field_is_refused(face):
    plane, field = face
    with pytest.raises(InputError, match="field"):
        render_error_heatmap(plane, field[:-1], vmax=1.0)
    with pytest.raises(InputError, match="labels"):
        render_error_heatmap(plane, field, vmax=1.0, labels=["A"])


def test_comparison_shares_one_scale_and_writes_the_scatter(face, tmp_path):
    plane, field = face
    truth = np.nan_to_num(field, nan=0.5) * 1.1
    img = render_error_comparison(plane, field, field * 1.2, truth, vmax=2.0, tile_size=(300, 360), bar_height=100,
                                  path=tmp_path / "c.png")
    plot_error_scatter(field, truth, tmp_path / "s.png", held_out=field * 1.2)
    assert img.shape == (460, 900, 3)
    assert (tmp_path / "c.png").stat().st_size > 1000
    tiles = [img[70:300, k * 300 + 30:(k + 1) * 300 - 30] for k in range(3)]
    assert _greyish(tiles[0]).mean() > 0.3 and _greyish(tiles[2]).mean() < 0.05   # truth is everywhere
    scatter = mpl.image.imread(tmp_path / "s.png")
    assert scatter.shape[1] >= 2 * 3.3 * 300 - 2                     # 300 dpi


def test_scatter_states_the_correlation(tmp_path):
    rng = np.random.default_rng(3)
    truth = rng.random(2000)
    r = plot_error_scatter(truth + 0.05 * rng.normal(size=2000), truth, tmp_path / "s.svg")
    assert r["estimate"]["pearson"] > 0.95 and (tmp_path / "s.svg").stat().st_size > 1000
    with pytest.raises(InputError):
        plot_error_scatter(truth, truth, tmp_path / "s.gif")


def test_horizontal_colorbar_title_is_a_text_of_its_own_above_the_bar():
    """vtkScalarBarActor draws a horizontal bar's title over its labels: the helper moves the title out."""
    import pyvista as pv

    from facevis.render.scene import add_horizontal_colorbar, plotter

    mesh = pv.Sphere()
    mesh["d"] = mesh.points[:, 2]
    plotter = plotter((600, 400), shape=(1, 2))
    try:
        bars = []
        for col in range(2):
            plotter.subplot(0, col)
            actor = plotter.add_mesh(mesh, scalars="d", show_scalar_bar=False)
            bars.append(add_horizontal_colorbar(plotter, actor.mapper, title="d (mm)", position_y=0.1, height_px=40))
        assert bars[0] is bars[1]                         # one bar per title, as pyvista shares it
        assert bars[0].GetTitle() == ""
        plotter.subplot(0, 0)
        texts = [p for p in plotter.renderer.GetViewProps() if p.IsA("vtkTextActor") and p.GetInput() == "d (mm)"]
        assert len(texts) == 1
        # the title sits on the top of the bar's box, which is 40 px high in a 400 px viewport
        assert texts[0].GetPositionCoordinate().GetValue()[1] == pytest.approx(0.1 + 40 / 400)
        image = np.asarray(plotter.screenshot(return_img=True))
        assert image.std() > 0
    finally:
        plotter.close()


def test_heatmap_texts_grow_with_the_render_width():
    from facevis.render.errors import _text_scale

    assert _text_scale((480, 600)) == 1.0
    assert _text_scale((320, 400)) == 1.0                 # never smaller than the default
    assert _text_scale((1200, 1500)) == pytest.approx(2.5)
    assert _text_scale((4800, 6000)) == 4.0
