"""Textures on the scan grid: file layout, formats, channel handling, bad images."""

from __future__ import annotations

import os
import struct
import zlib

import numpy as np
import OpenImageIO as oiio
import pytest
from _damage import damaged_bytes as _damaged_bytes
from _damage import fifo as _fifo

from facevis import FileFormatError, InputError
from facevis.io.echo import read_echo
from facevis.io.texture import (
    CapturedStderrFd,
    oiio_error_text,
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


# ------------------------------------------------------------------------------------------ damaged files

def _ppm(width, height, maxval, body=b""):
    return f"P6\n{width} {height}\n{maxval}\n".encode() + body


@pytest.mark.parametrize("head, expected", [
    (_ppm(512, 512, 0), "maxval 0; expected 1..65535"),
    (_ppm(512, 512, 70000), "maxval 70000; expected 1..65535"),
    (_ppm(0, 512, 255), "0 x 512 pixels; a texture is 1 to 16384 pixels wide and high"),
    (_ppm(512, 100000, 255), "512 x 100000 pixels"),
    (_ppm(2000000000, 2000000000, 255), "2000000000 x 2000000000 pixels"),
    (b"P6\n-5 512\n255\n", "no plausible width"),
    (b"P5\n512 512 # a comment\n", "no plausible maxval after 512 512"),
    (_ppm(512, 512, 255, b"\x00" * 1000), "truncated P6 (PNM) image: 1015 bytes, a 512 x 512 image with maxval 255 "
                                          "needs 786447"),
    (_ppm(512, 512, 65535, b"\x00" * 786432), "with maxval 65535 needs 1572881"),
])
def test_implausible_pnm_header_is_refused_before_reading(head, expected, tmp_path):
    path = tmp_path / "bad.ppm"
    path.write_bytes(head)
    with pytest.raises(FileFormatError) as info:
        read_texture(path)
    assert str(info.value).startswith(f"{path}: ") and expected in str(info.value)


def _png_with_size(data: bytes, width: int, height: int) -> bytes:
    """A PNG whose IHDR declares another size (with a valid CRC, so that only the size is wrong)."""
    b = bytearray(data)
    b[16:24] = struct.pack(">II", width, height)
    b[29:33] = struct.pack(">I", zlib.crc32(bytes(b[12:29])))
    return bytes(b)


@pytest.mark.parametrize("width, height, expected", [
    (16000, 16000, "at most 67108864 pixels"),                  # OpenImageIO would allocate 768 MB first
    (20000, 20000, "1144 MB image from a 19036 byte file"),     # OpenImageIO's own check, kept in the message
    (0, 10, "Invalid IHDR data"),
])
def test_png_of_an_absurd_size_is_refused(width, height, expected, speaker_dir, tmp_path):
    path = tmp_path / "big.png"
    path.write_bytes(_png_with_size((speaker_dir / "scans" / "a.png").read_bytes(), width, height))
    with pytest.raises(FileFormatError, match=expected):
        read_texture(path)


def _damaged_png(name, data: bytes) -> bytes:
    b = bytearray(data)
    if name == "bad_chunk_header":
        b[40:60] = bytes(20)                            # libpng prints "libpng error: ..." to fd 2
    elif name == "flipped_pixels":
        for i in range(200, len(b), 997):
            b[i] ^= 0x55
    else:                                               # truncated: OpenImageIO gives three lines of messages
        b = b[: len(b) // 2]
    return bytes(b)


@pytest.mark.parametrize("name, expected", [
    ("bad_chunk_header", "cannot read the image: PNG read error: sRG[00]: bad header (invalid type)"),
    ("flipped_pixels", "cannot read the pixels: PNG read error: IDAT: invalid literal/lengths set"),
    ("truncated", "cannot read the pixels: Read error: hit end of file in png reader; PNG read error"),
])
def test_library_messages_go_into_one_line_and_nothing_reaches_stderr(name, expected, speaker_dir, tmp_path, capfd):
    path = tmp_path / f"{name}.png"
    path.write_bytes(_damaged_png(name, (speaker_dir / "scans" / "a.png").read_bytes()))
    with pytest.raises(FileFormatError) as info:
        read_texture(path)
    message = str(info.value)
    assert message.startswith(f"{path}: ") and expected in message and "\n" not in message
    assert capfd.readouterr().err == ""
    assert oiio.geterror() == ""                        # nothing left for OpenImageIO to print at exit


def test_captured_stderr_fd_restores_the_descriptor_and_logs_at_debug(capfd, caplog):
    import logging

    with caplog.at_level(logging.DEBUG, logger="facevis.io.texture"):
        with CapturedStderrFd() as outer:
            os.write(2, b"libfoo error: one\n")
            with CapturedStderrFd() as inner:
                os.write(2, b"libbar error: two\n")
            assert inner.text() == "libbar error: two\n"
            assert outer.text() == "libfoo error: one\n"
    os.write(2, b"after\n")
    assert capfd.readouterr().err == "after\n"
    assert "libfoo error: one" in caplog.text and "libbar error: two" in caplog.text


def test_oiio_error_text_is_one_printable_line():
    class Source:
        def __init__(self, text):
            self.text = text

        def geterror(self):
            return self.text

    class Undecodable:
        def geterror(self):
            raise UnicodeDecodeError("utf-8", b"bad \xae name\x13", 4, 5, "invalid start byte")

    text = oiio_error_text(Source("first\nsecond\nfirst"), Undecodable())
    assert text == "first; second; bad \ufffd name\\x13"
    assert oiio_error_text(Source(""), default="none") == "none"



def test_what_is_not_a_regular_file_is_refused(fran_dir, tmp_path):
    with pytest.raises(FileFormatError, match="is a named pipe"):
        read_texture(_fifo(tmp_path / "pipe.ppm"))
    (tmp_path / "dir.png").mkdir()
    with pytest.raises(FileFormatError, match="is a directory, expected an image"):
        read_texture(tmp_path / "dir.png")
    with pytest.raises(FileFormatError, match="pipe.ppm: is a named pipe"):
        read_echo(fran_dir / "fran_cut.echo", texture=tmp_path / "pipe.ppm")



@pytest.mark.parametrize("sample", ["digital_speaker/scans/a.png", "fran/fran_cut.ppm"])
def test_damaged_bytes_give_a_texture_or_one_clear_error(sample, repo, tmp_path, capfd):
    hypothesis = pytest.importorskip("hypothesis")
    data = (repo / "sample_data" / sample).read_bytes()
    path = tmp_path / f"damaged{os.path.splitext(sample)[1]}"

    @hypothesis.settings(max_examples=40, deadline=None, database=None)
    @hypothesis.given(_damaged_bytes(hypothesis.strategies, data, hot=64))
    def check(damaged):
        path.write_bytes(damaged)
        try:
            tex = read_texture(path)
        except FileFormatError as exc:
            assert str(exc).startswith(f"{path}: ") and "\n" not in str(exc)
        else:
            assert tex.ndim == 3 and tex.shape[2] == 3 and tex.dtype == np.uint8

    check()
    assert capfd.readouterr().err == ""
