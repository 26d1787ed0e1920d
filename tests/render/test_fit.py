"""Fit-quality figures: heatmaps that show the right colours on the right side, one colour bar, histograms on disk,
and the fit figures step that draws them from a fit folder."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from _meshes import HEIGHT_RANGE, cylinder_scan, grid_fitted_mesh, region_points

from facevis.errors import FacevisError, InputError
from facevis.figures.fit import plot_fit_histograms
from facevis.fit.quality import face_region, scan_to_mesh_distance
from facevis.render.colors import distance_colormap, nice_ceil
from facevis.render.fit import fit_heatmap_mesh, render_fit_heatmaps

TILE = (200, 240)
BAR = 130
NARROW = (2.8, 3.5)                 # theta range of the meshes: 70 mm wide, 80 mm high, so the tiles hold them whole


@pytest.fixture(scope="module")
def items():
    """Three tiles: the scan 0.5 mm outside its mesh, 0.5 mm inside, and a bump on the speaker's left."""
    scan = cylinder_scan(100.0)
    bumped = scan.radius.copy()
    theta = np.arange(scan.nlg) * scan.lgincr
    bumped[(theta > 2.85) & (theta < 3.05), :] += 1.0             # theta < pi: x > 0, the speaker's left
    bumped_scan = dataclasses.replace(scan, radius=bumped, name="bump")
    return [
        ("outside", scan, grid_fitted_mesh(NARROW, HEIGHT_RANGE, 36, 21, 99.5)),
        ("inside", scan, grid_fitted_mesh(NARROW, HEIGHT_RANGE, 36, 21, 100.5)),
        ("bump", bumped_scan, grid_fitted_mesh(NARROW, HEIGHT_RANGE, 36, 21, 100.0)),
    ]


@pytest.fixture(scope="module")
def heatmap(items, tmp_path_factory):
    path = tmp_path_factory.mktemp("heat") / "heatmaps.png"
    image = render_fit_heatmaps(items, path, vmax=2.0, tolerance=0.2, ncols=3, tile_size=TILE, bar_height=BAR,
                                title="analytic cylinders")
    return image, path


def tile(image, k, ncols=3):
    r, c = divmod(k, ncols)
    return image[r * TILE[1]:(r + 1) * TILE[1], c * TILE[0]:(c + 1) * TILE[0]].astype(int)


def warm(px):
    return (px[..., 0] > px[..., 2] + 25) & (px[..., 0] > 120)


def cool(px):
    return (px[..., 2] > px[..., 0] + 25) & (px[..., 2] > 120)


def test_heatmap_size_and_file(heatmap):
    from OpenImageIO import ImageInput

    image, path = heatmap
    assert image.shape == (TILE[1] + BAR, 3 * TILE[0], 3) and image.dtype == np.uint8
    inp = ImageInput.open(str(path))
    saved = inp.read_image("uint8")
    inp.close()
    np.testing.assert_array_equal(saved[:, :, :3], image)
    assert not [p for p in path.parent.iterdir() if p.name.startswith(".")]          # no temporary left


def test_heatmap_tiles_show_their_sign(heatmap):
    image, _ = heatmap
    outside, inside = tile(image, 0), tile(image, 1)
    assert image.std() > 10                                                          # not blank
    # +0.5 mm everywhere: warm; -0.5 mm everywhere: cool; the tiles differ
    assert warm(outside).mean() > 0.15 and cool(outside).mean() < 0.01
    assert cool(inside).mean() > 0.15 and warm(inside).mean() < 0.01
    assert np.abs(outside - inside).mean() > 10


def test_heatmap_is_seen_from_the_front_not_mirrored(heatmap):
    image, _ = heatmap
    bump = tile(image, 2)
    ys, xs = np.nonzero(warm(bump))
    assert len(xs) > 200
    # the bump is at theta < pi, x > 0: the speaker's left, the viewer's right
    assert np.mean(xs > TILE[0] / 2) > 0.95
    # elsewhere the scan lies on its mesh: within the tolerance, drawn grey (neither warm nor cool)
    left = bump[:, : TILE[0] // 2 - 10]
    assert cool(left).mean() < 0.01 and warm(left).mean() < 0.01


def test_heatmap_has_one_colour_bar_with_out_of_range_swatches(heatmap):
    import matplotlib as mpl

    image, _ = heatmap
    strip = image[TILE[1]:].astype(int)
    tiles = image[: TILE[1]].astype(int)

    def has(px, rgb, tol=12):
        return np.any(np.all(np.abs(px - np.array(rgb)) <= tol, axis=-1))

    lo, hi = ((np.array(mpl.colormaps["coolwarm"](x)[:3]) * 255).round() for x in (0.01, 0.99))
    assert has(strip, lo) and has(strip, hi)                                         # both ends of the scale
    assert has(strip, (0, 0, 139)) and has(strip, (139, 0, 0))                       # below / above colours
    assert has(strip, (211, 211, 211))                                               # the tolerance band
    # the bar runs from cool (left) to warm (right) in one row
    rows = np.nonzero(cool(strip).sum(axis=1) > 50)[0]
    assert len(rows) > 5
    row = strip[rows[len(rows) // 2]]
    xs_cool, xs_warm = np.nonzero(cool(row))[0], np.nonzero(warm(row))[0]
    assert xs_cool.mean() < image.shape[1] / 2 < xs_warm.mean()
    assert not has(tiles, (0, 0, 139), tol=3)                                        # no bar inside the tiles


def test_heatmap_default_scale_and_inputs_untouched(items):
    before = [(s.radius.copy(), m.points.copy(), {k: np.array(m.point_data[k]) for k in m.point_data})
              for _, s, m in items[:2]]
    image = render_fit_heatmaps(items[:2], tile_size=(160, 200), bar_height=80)
    assert image.shape == (280, 320, 3)
    for (_, s, m), (radius, points, pdata) in zip(items[:2], before):
        np.testing.assert_array_equal(s.radius, radius)
        np.testing.assert_array_equal(m.points, points)
        assert set(m.point_data.keys()) == set(pdata)
        assert "signed_distance" not in m.point_data


def test_heatmap_bad_input(items):
    scan, mesh = items[0][1], items[0][2]
    with pytest.raises(InputError, match="nothing to render"):
        render_fit_heatmaps([])
    bare = mesh.copy()
    del bare.point_data["theta"]
    with pytest.raises(FacevisError, match="'theta' is missing"):
        render_fit_heatmaps([("x", scan, bare)])
    with pytest.raises(InputError, match="tolerance"):
        render_fit_heatmaps(items[:1], vmax=0.5, tolerance=0.5)
    far = cylinder_scan(100.0, lg=(10, 40))
    with pytest.raises(InputError, match="empty face region"):
        render_fit_heatmaps([("far", far, mesh)])


def test_nice_ceil_and_colormap():
    assert [nice_ceil(v) for v in (0.012, 0.1, 0.26, 0.9, 3.3, 6)] == [0.02, 0.1, 0.5, 1.0, 5.0, 10.0]
    with pytest.raises(InputError):
        nice_ceil(0.0)
    lut = distance_colormap("coolwarm", vmax=1.0, tolerance=0.25, n_colors=8)
    colors = lut(np.arange(8))
    grey = np.all(np.isclose(colors[:, :3], 211 / 255, atol=1e-6), axis=1)
    np.testing.assert_array_equal(grey, [False, False, False, True, True, False, False, False])


def test_histograms_written_in_every_format(items, tmp_path):
    d = {label: scan_to_mesh_distance(region_points(s, face_region(s, m)), m) for label, s, m in items}
    png = plot_fit_histograms(d, tmp_path / "hist.png", tolerance=0.2, title="cylinders")
    assert png == tmp_path / "hist.png" and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    from OpenImageIO import ImageInput

    inp = ImageInput.open(str(png))
    spec = inp.spec()
    inp.close()
    assert spec.width >= 3 * 3.1 * 150 and spec.height >= 2.5 * 150                # dpi >= 150
    assert plot_fit_histograms(d, tmp_path / "hist.pdf").read_bytes()[:5] == b"%PDF-"
    assert b"<svg" in plot_fit_histograms(d, tmp_path / "hist.svg").read_bytes()[:2000]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["hist.pdf", "hist.png", "hist.svg"]   # nothing else left


def test_heatmap_mesh_is_the_face_region_with_its_distances(items):
    label, scan, fitted = items[0]
    mesh, d = fit_heatmap_mesh(scan, fitted)
    region = face_region(scan, fitted)
    assert mesh.n_points == region.sum() == d.size and "rgb" not in mesh.point_data
    np.testing.assert_array_equal(mesh.point_data["signed_distance"], d)
    np.testing.assert_allclose(d, 0.5, atol=0.05)                            # the scan 0.5 mm outside its mesh


def test_histograms_bad_input(tmp_path):
    with pytest.raises(InputError, match="extension"):
        plot_fit_histograms({"a": [0.1]}, tmp_path / "hist.jpg")
    with pytest.raises(InputError, match="no distances"):
        plot_fit_histograms({}, tmp_path / "hist.png")
    with pytest.raises(InputError, match="no finite distances"):
        plot_fit_histograms({"a": [np.nan]}, tmp_path / "hist.png")
    assert not list(tmp_path.iterdir())
