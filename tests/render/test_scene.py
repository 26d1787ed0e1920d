"""The shared scene (facevis.render.scene) and colour scales (facevis.render.colors) on analytic meshes.

The front camera looks at a face from its front, not mirrored, up up, in the scan frame and in a lab frame;
a grab is a fresh render of the window's size; the actors draw what they are given.
"""

from __future__ import annotations

import numpy as np
import pytest
import pyvista as pv

from facevis.conventions import SCAN_FRONT, SCAN_UP
from facevis.errors import InputError
from facevis.render.colors import fixed_scale, nice_ceil
from facevis.render.scene import (
    face_actor,
    fill_void_texture,
    front_camera,
    grab,
    heat_actor,
    plotter,
    set_points,
)

SIZE = (320, 240)


def _face(front, up):
    """A white 'face' plate looking along ``front``, a red ball on the speaker's left, a blue one on top.

    The speaker's left is ``up x front`` (for the scan frame, +y x +z = +x: theta < pi).
    """
    f, u = np.asarray(front, float), np.asarray(up, float)
    left = np.cross(u, f)
    plate = pv.Plane(center=(0, 0, 0), direction=f, i_size=120, j_size=120).triangulate()
    red = pv.Sphere(radius=12, center=40 * left + 10 * f)
    blue = pv.Sphere(radius=12, center=40 * u + 10 * f)
    return plate, red, blue


def _render(front, up, *, camera_front=None, camera_up=None):
    plate, red, blue = _face(front, up)
    p = plotter(SIZE)
    try:
        p.set_background("black")
        p.add_mesh(plate, color="white", ambient=1.0, diffuse=0.0)
        p.add_mesh(red, color="red", ambient=1.0, diffuse=0.0)
        p.add_mesh(blue, color="blue", ambient=1.0, diffuse=0.0)
        bounds = plate.merge(red).merge(blue).bounds
        front_camera(p, bounds, SIZE, front=front if camera_front is None else camera_front,
                     up=up if camera_up is None else camera_up)
        position = np.array(p.camera_position[0])
        return grab(p).copy(), position, np.array(bounds)
    finally:
        p.close()


def _centroid(mask):
    ys, xs = np.nonzero(mask)
    assert len(xs) > 30, "the ball is not in the picture"
    return xs.mean() / mask.shape[1], ys.mean() / mask.shape[0]


def _balls(img):
    f = img.astype(int)
    red = (f[..., 0] > 150) & (f[..., 1] < 80) & (f[..., 2] < 80)
    blue = (f[..., 2] > 150) & (f[..., 0] < 80) & (f[..., 1] < 80)
    return _centroid(red), _centroid(blue)


@pytest.mark.parametrize("front, up", [(SCAN_FRONT, SCAN_UP), ((0.0, -1.0, 0.0), (0.0, 0.0, 1.0)),
                                       ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0))])
def test_the_front_camera_sees_the_face_from_its_front_not_mirrored(front, up):
    img, position, bounds = _render(front, up)
    centre = bounds.reshape(3, 2).mean(axis=1)
    away = position - centre
    assert np.allclose(away / np.linalg.norm(away), front)          # in front of the face, on its axis
    (rx, ry), (bx, by) = _balls(img)
    assert rx > 0.6 and 0.35 < ry < 0.65                            # the speaker's left on the picture's right
    assert by < 0.4 and 0.4 < bx < 0.6                              # up is up
    white = img.min(axis=-1) > 200
    assert 0.25 < white.mean() < 0.9                                 # the face fills the window, whole


def test_the_front_camera_fits_the_box_in_the_window():
    img, _, _ = _render(SCAN_FRONT, SCAN_UP)
    lit = img.max(axis=-1) > 30
    rows, cols = np.nonzero(lit.any(axis=1))[0], np.nonzero(lit.any(axis=0))[0]
    # the box is taller than the window's aspect: its height fills the view (margin 5 %), nothing is cut
    assert rows.min() > 0 and rows.max() < SIZE[1] - 1 and cols.min() > 0 and cols.max() < SIZE[0] - 1
    assert (rows.max() - rows.min()) / SIZE[1] > 0.75


def test_a_wrong_front_sees_the_face_edge_on():
    plain, _, _ = _render(SCAN_FRONT, SCAN_UP)
    wrong, _, _ = _render(SCAN_FRONT, SCAN_UP, camera_front=(0.0, -1.0, 0.0), camera_up=(0.0, 0.0, 1.0))
    assert (wrong.min(axis=-1) > 200).mean() < 0.5 * (plain.min(axis=-1) > 200).mean()


def test_up_along_front_is_refused():
    p = plotter(SIZE)
    try:
        with pytest.raises(InputError, match="lies along front"):
            front_camera(p, (0, 1, 0, 1, 0, 1), SIZE, front="+z", up="-z")
        with pytest.raises(InputError, match="direction"):
            front_camera(p, (0, 1, 0, 1, 0, 1), SIZE, front="+w")
    finally:
        p.close()


def test_grab_renders_every_time_at_the_window_size():
    sphere = pv.Sphere(radius=30)
    p = plotter(SIZE)
    try:
        p.set_background("black")
        mesh, actor = face_actor(p, sphere)
        front_camera(p, sphere.bounds, SIZE)
        a = grab(p).copy()
        assert a.shape == (SIZE[1], SIZE[0], 3) and a.dtype == np.uint8 and a.std() > 10   # not blank
        set_points(mesh, np.asarray(mesh.points) + [25.0, 0.0, 0.0])                   # the face moves right
        b = grab(p)
        assert np.abs(a.astype(int) - b).mean() > 1
        assert _centroid(b.max(axis=-1) > 30)[0] > _centroid(a.max(axis=-1) > 30)[0] + 0.05
        assert actor.GetVisibility() and mesh is not sphere and sphere.points[:, 0].max() == pytest.approx(30, 0.01)
    finally:
        p.close()


def test_set_points_recomputes_the_normals():
    plate = pv.Plane(direction=(0, 0, 1), i_size=10, j_size=10).triangulate()
    plate.compute_normals(inplace=True)
    turn = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])     # +z -> +x
    set_points(plate, np.asarray(plate.points) @ turn.T)
    np.testing.assert_allclose(np.abs(np.asarray(plate.point_data["Normals"])), [[1.0, 0.0, 0.0]] * plate.n_points,
                               atol=1e-6)


def test_heat_actor_draws_nan_grey_and_the_scale_top_magenta():
    plate = pv.Plane(direction=(0, 0, 1), i_size=100, j_size=100, i_resolution=20, j_resolution=20).triangulate()
    p = plotter(SIZE)
    try:
        p.set_background("black")
        heat, _ = heat_actor(p, plate, 1.0)
        x = np.asarray(heat.points)[:, 0]
        heat.point_data["error_mm"][:] = np.where(x < 0, np.nan, 5.0)           # left grey, right above the scale
        front_camera(p, plate.bounds, SIZE, margin=1.3)
        img = grab(p).astype(int)
    finally:
        p.close()
    body = img[60:180]
    r, g, b = body[..., 0], body[..., 1], body[..., 2]
    grey = (np.abs(r - g) < 12) & (np.abs(g - b) < 12) & (r > 120)
    magenta = (r > 150) & (b > 150) & (g < 90)
    assert grey[:, 60:130].mean() > 0.8 and magenta[:, 170:240].mean() > 0.8


def test_textured_face_actor_shows_the_texture():
    plate = pv.Plane(direction=(0, 0, 1), i_size=100, j_size=100).triangulate()
    plate.texture_map_to_plane(inplace=True)
    texture = np.zeros((8, 8, 3), np.uint8)
    texture[..., 1] = 220                                                       # all green
    p = plotter(SIZE)
    try:
        face_actor(p, plate, texture)
        front_camera(p, plate.bounds, SIZE)
        img = grab(p).astype(int)
    finally:
        p.close()
    centre = img[80:160, 120:200]
    assert (centre[..., 1] > centre[..., 0] + 60).mean() > 0.9


def test_fill_void_texture_gives_voids_the_nearest_colour():
    tex = np.zeros((5, 6, 3), np.uint8)
    tex[:, :3] = (200, 0, 0)
    tex[:, 3:] = (0, 0, 200)
    valid = np.ones((5, 6), bool)
    valid[:, 2] = valid[:, 3] = False
    tex[~valid] = 0
    filled = fill_void_texture(tex, valid)
    assert (filled[:, 2] == (200, 0, 0)).all() and (filled[:, 3] == (0, 0, 200)).all()
    assert fill_void_texture(tex, np.ones((5, 6), bool)) is tex


def test_one_nice_scale_for_heatmaps_and_plots():
    assert [nice_ceil(v) for v in (0.012, 0.1, 0.26, 0.9, 3.3, 6, 9.99)] == [0.02, 0.1, 0.5, 1.0, 5.0, 10.0, 10.0]
    fields = np.concatenate([np.full(990, 0.5), np.full(10, 50.0)])
    assert fixed_scale(fields, percentile=100) == 50.0 and fixed_scale(fields, percentile=50) == 0.5
    import facevis.figures.timeseries

    assert not hasattr(facevis.figures.timeseries, "_nice_ceil")
