"""facevis.render.scene.write_png: every OpenImageIO call checked, a failed write leaves nothing behind."""

from __future__ import annotations

import subprocess
import sys
import textwrap
import types

import numpy as np
import pytest

import facevis.io.texture
from facevis.render.scene import write_png


def _image(h=40, w=30):
    return np.random.default_rng(0).integers(0, 256, (h, w, 3)).astype(np.uint8)


def test_write_png_round_trip(tmp_path):
    import OpenImageIO as oiio

    img = _image()
    out = write_png(img, tmp_path / "a.png")
    assert out == tmp_path / "a.png"
    np.testing.assert_array_equal(oiio.ImageBuf(str(out)).get_pixels(oiio.UINT8), img)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.png"]


class _FailingOutput:
    """An ImageOutput whose ``fail`` call fails: by its return value, or (as OpenImageIO's PNG writer does on a
    short write) by returning True with an error pending."""

    def __init__(self, fail: str, pending_only: bool):
        self.fail, self.pending_only, self.error = fail, pending_only, ""
        self.closed = False

    def _call(self, name):
        if name == self.fail:
            self.error = f"Write error at position 8192, could only write 10/8192 bytes ({name})"
            return self.pending_only
        return True

    def open(self, path, spec):
        self.path = path
        with open(path, "wb") as f:                 # a real writer has made the file by now
            f.write(b"\x89PNG partial")
        return self._call("open")

    def write_image(self, image):
        return self._call("write_image")

    def close(self):
        self.closed = True
        return self._call("close")

    @property
    def has_error(self):
        return bool(self.error)

    def geterror(self):
        text, self.error = self.error, ""
        return text


@pytest.mark.parametrize("pending_only", [False, True])
@pytest.mark.parametrize("fail", ["open", "write_image", "close"])
def test_a_failing_write_raises_naming_the_file_and_leaves_nothing(tmp_path, monkeypatch, fail, pending_only):
    import OpenImageIO as oiio

    made = []

    def create(path):
        made.append(_FailingOutput(fail, pending_only))
        return made[-1]

    fake = types.SimpleNamespace(ImageOutput=types.SimpleNamespace(create=create), ImageSpec=oiio.ImageSpec,
                                 geterror=oiio.geterror)
    monkeypatch.setattr(facevis.io.texture, "oiio", fake)         # the checked writer every image write goes through
    target = tmp_path / "out" / "heatmaps.png"
    with pytest.raises(OSError) as e:
        write_png(_image(), target)
    assert e.value.filename == str(target)
    assert "cannot write the PNG image" in e.value.strerror and "could only write" in e.value.strerror
    assert "\n" not in str(e.value)
    assert made[0].closed                          # the file is released even after a failure
    assert list((tmp_path / "out").iterdir()) == []


def test_no_writer_for_the_file_is_an_error(tmp_path, monkeypatch):
    import OpenImageIO as oiio

    fake = types.SimpleNamespace(ImageOutput=types.SimpleNamespace(create=lambda path: None), ImageSpec=oiio.ImageSpec,
                                 geterror=oiio.geterror)
    monkeypatch.setattr(facevis.io.texture, "oiio", fake)
    with pytest.raises(OSError, match="cannot create an image writer") as e:
        write_png(_image(), tmp_path / "x.png")
    assert e.value.filename == str(tmp_path / "x.png") and list(tmp_path.iterdir()) == []


def test_not_an_rgb_image_is_refused(tmp_path):
    from facevis import InputError

    with pytest.raises(InputError, match="uint8"):
        write_png(np.zeros((4, 4, 3)), tmp_path / "x.png")
    with pytest.raises(InputError, match="height, width, 3"):
        write_png(np.zeros((4, 4), np.uint8), tmp_path / "x.png")
    assert list(tmp_path.iterdir()) == []


def test_a_file_size_limit_fails_the_write_instead_of_truncating_it(tmp_path):
    """Under ``ulimit -f`` OpenImageIO's PNG writer reports short writes but returns True: still an error."""
    script = textwrap.dedent(f"""
        import resource
        import numpy as np
        from facevis.render.scene import write_png
        resource.setrlimit(resource.RLIMIT_FSIZE, (100_000, resource.RLIM_INFINITY))
        img = np.random.default_rng(0).integers(0, 256, (400, 400, 3)).astype(np.uint8)
        try:
            write_png(img, {str(tmp_path / "big.png")!r})
        except OSError as exc:
            print("OSError", exc.filename, exc.strerror)
        else:
            print("written")
    """)
    r = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.startswith(f"OSError {tmp_path / 'big.png'} cannot write the PNG image (Write error"), r.stdout
    assert r.stderr == ""                         # OpenImageIO's messages are in the error, not on stderr
    assert list(tmp_path.iterdir()) == []
