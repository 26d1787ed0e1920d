"""Textures on the scan grid: file layout, formats, channel handling, bad images."""

from __future__ import annotations

import numpy as np
import OpenImageIO as oiio
import pytest

from facevis import FileFormatError, InputError
from facevis.echo import read_echo
from facevis.texture import (
    read_texture,
    texture_from_image,
    texture_to_image,
    write_texture,
)


def raw_pixels(path) -> np.ndarray:
    """Pixels of an image file, top row first, as OpenImageIO gives them."""
    inp = oiio.ImageInput.open(str(path))
    try:
        return np.asarray(inp.read_image(0, 0, 0, inp.spec().nchannels, "uint8"))
    finally:
        inp.close()


def write_raw(path, pixels: np.ndarray) -> None:
    out = oiio.ImageOutput.create(str(path))
    h, w, c = pixels.shape
    spec = oiio.ImageSpec(w, h, c, "uint8")
    spec.attribute("oiio:UnassociatedAlpha", 1)
    assert out.open(str(path), spec)
    assert out.write_image(np.ascontiguousarray(pixels))
    out.close()


@pytest.fixture()
def random_texture():
    rng = np.random.default_rng(1)
    return rng.integers(0, 256, (6, 9, 3), dtype=np.uint8)     # nlg=6, nlt=9: not square


def test_fran_texture_sample_lg_lt_is_pixel_row_nlg_minus_1_minus_lg(fran_dir):
    tex = read_texture(fran_dir / "fran_cut.ppm", shape=(512, 512))
    raw = raw_pixels(fran_dir / "fran_cut.ppm")
    assert tex.shape == (512, 512, 3) and tex.dtype == np.uint8
    for lg, lt in [(0, 0), (200, 250), (511, 17), (256, 256)]:
        np.testing.assert_array_equal(tex[lg, lt], raw[511 - lg, lt])


@pytest.mark.parametrize("ext", [".png", ".ppm", ".tif", ".tiff"])
def test_write_then_read_is_exact(ext, random_texture, tmp_path):
    out = write_texture(random_texture, tmp_path / f"tex{ext}")
    np.testing.assert_array_equal(read_texture(out, shape=(6, 9)), random_texture)


def test_written_file_uses_the_bottom_up_layout(random_texture, tmp_path):
    raw = raw_pixels(write_texture(random_texture, tmp_path / "tex.png"))
    assert raw.shape == (6, 9, 3)                   # NLG rows, NLT columns
    np.testing.assert_array_equal(raw[0], random_texture[-1])
    np.testing.assert_array_equal(raw, random_texture[::-1])


def test_layout_kernels_are_inverse_and_copy(random_texture):
    img = texture_to_image(random_texture)
    assert not np.shares_memory(img, random_texture)
    np.testing.assert_array_equal(texture_from_image(img), random_texture)


def test_grey_is_replicated_and_alpha_dropped(tmp_path, random_texture):
    grey = random_texture[:, :, :1]
    write_raw(tmp_path / "grey.png", grey[::-1])
    tex = read_texture(tmp_path / "grey.png")
    np.testing.assert_array_equal(tex, np.repeat(grey, 3, axis=2))
    rgba = np.concatenate([random_texture, np.full((6, 9, 1), 7, np.uint8)], axis=2)
    write_raw(tmp_path / "rgba.png", rgba[::-1])
    np.testing.assert_array_equal(read_texture(tmp_path / "rgba.png"), random_texture)


def test_wrong_size_names_the_file_and_the_grid(random_texture, tmp_path):
    path = write_texture(random_texture, tmp_path / "tex.png")
    with pytest.raises(FileFormatError) as info:
        read_texture(path, shape=(9, 6))
    assert str(path) in str(info.value) and "9 x 6" in str(info.value)


def test_too_many_channels_is_refused(tmp_path):
    write_raw(tmp_path / "five.tif", np.zeros((4, 4, 5), np.uint8))
    with pytest.raises(FileFormatError, match="5 channels"):
        read_texture(tmp_path / "five.tif")


def test_unreadable_and_missing_files_are_refused(tmp_path):
    bad = tmp_path / "junk.png"
    bad.write_bytes(b"this is not a png")
    with pytest.raises(FileFormatError, match="junk.png"):
        read_texture(bad)
    with pytest.raises(FileFormatError, match="no such image file"):
        read_texture(tmp_path / "missing.ppm")


def test_echo_with_texture_of_the_wrong_size_is_refused(fran_dir, random_texture, tmp_path):
    small = write_texture(random_texture, tmp_path / "small.png")
    with pytest.raises(FileFormatError, match="small.png"):
        read_echo(fran_dir / "fran_cut.echo", texture=small)


@pytest.mark.parametrize("bad", [np.zeros((4, 4, 3), np.float32), np.zeros((4, 4), np.uint8),
                                 np.zeros((4, 4, 4), np.uint8)])
def test_write_refuses_non_rgb8_arrays_and_writes_nothing(bad, tmp_path):
    with pytest.raises(InputError):
        write_texture(bad, tmp_path / "t.png")
    assert list(tmp_path.iterdir()) == []


def test_write_refuses_unknown_extension(random_texture, tmp_path):
    with pytest.raises(InputError, match=r"\.bmp"):
        write_texture(random_texture, tmp_path / "t.bmp")
    assert list(tmp_path.iterdir()) == []


def test_write_does_not_mutate_the_texture(random_texture, tmp_path):
    before = random_texture.copy()
    write_texture(random_texture, tmp_path / "t.ppm")
    np.testing.assert_array_equal(random_texture, before)
