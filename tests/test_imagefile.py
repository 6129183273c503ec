"""``dstdata.imagefile``: the one decoder gives Pillow's pixels bit for bit (full size and at
every DCT scale: Pillow's ``draft``), on the real DDAD JPEGs when ``../shared`` has them and
on synthetic files of every common kind; PNG likewise; encoding is deterministic."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from dstdata import imagefile

REAL = Path(__file__).resolve().parents[1].parent / "shared" / "realdata" / "ddad_dgp"


def _pillow(data: bytes, scale: int = 1) -> np.ndarray:
    with Image.open(io.BytesIO(data)) as im:
        if scale > 1:
            im.draft("RGB", (max(1, im.size[0] // scale), max(1, im.size[1] // scale)))
        return np.asarray(im.convert("RGB"))


def _scene(w: int = 96, h: int = 64) -> np.ndarray:
    """A smooth picture with edges (what a camera sees), not noise."""
    y, x = np.mgrid[0:h, 0:w].astype(np.float32)
    img = np.stack([128 + 100 * np.sin(x / 7.0), 128 + 90 * np.cos(y / 5.0),
                    (x + y) % 255], axis=-1)
    img[h // 3 : h // 2, w // 4 : w // 2] = (250, 20, 30)
    return np.clip(img, 0, 255).astype(np.uint8)


def _jpeg(img: np.ndarray, **kw: object) -> bytes:
    buf = io.BytesIO()
    Image.fromarray(img).save(buf, format="JPEG", **kw)
    return buf.getvalue()


@pytest.mark.skipif(not REAL.is_dir(), reason="real DDAD sample absent (../shared)")
@pytest.mark.parametrize("scale", [1, 2, 4, 8])
def test_real_ddad_jpegs_decode_to_pillow_pixels(scale: int) -> None:
    files = sorted(REAL.glob("scene_01/rgb/*/*.jpg"))
    assert len(files) == 9
    for f in files:
        data = f.read_bytes()
        got = imagefile.decode(data, scale=scale)
        want = _pillow(data, scale)
        assert got.shape == (1216 // scale, 1936 // scale, 3)
        np.testing.assert_array_equal(got, want, err_msg=f"{f.name} at 1/{scale}")


@pytest.mark.parametrize("kind", ["420", "444", "422", "progressive", "grey", "odd-size"])
@pytest.mark.parametrize("scale", [1, 2, 4, 8])
def test_synthetic_jpegs_decode_to_pillow_pixels(kind: str, scale: int) -> None:
    img = _scene(97, 61) if kind == "odd-size" else _scene()
    if kind == "grey":
        buf = io.BytesIO()
        Image.fromarray(img).convert("L").save(buf, format="JPEG", quality=85)
        data = buf.getvalue()
    else:
        sub = {"420": 2, "444": 0, "422": 1}.get(kind, 2)
        data = _jpeg(img, quality=88, subsampling=sub, progressive=kind == "progressive")
    got = imagefile.decode(data, scale=scale)
    np.testing.assert_array_equal(got, _pillow(data, scale))
    assert got.shape[:2] == (-(-img.shape[0] // scale), -(-img.shape[1] // scale))


@pytest.mark.parametrize("mode", ["RGB", "RGBA", "L", "P"])
def test_png_decodes_to_pillow_pixels(mode: str) -> None:
    img = Image.fromarray(_scene()).convert(mode)
    buf = io.BytesIO()
    img.save(buf, format="PNG")
    data = buf.getvalue()
    assert imagefile.sniff(data) == "png"
    np.testing.assert_array_equal(imagefile.decode(data), _pillow(data))
    with pytest.raises(ValueError, match="only JPEG"):
        imagefile.decode(data, scale=2)


def test_reduced_decode_keeps_the_pixel_grid() -> None:
    """At 1/s an output pixel covers input pixels [s·u, s·u + s): a bright block at
    columns 32..47 comes back at 32/s..47/s (the edge within one reduced pixel)."""
    img = np.full((64, 96, 3), 40, np.uint8)
    img[16:40, 32:48] = 230
    data = _jpeg(img, quality=95, subsampling=0)
    for s in (2, 4, 8):
        got = imagefile.decode(data, scale=s).astype(float).mean(axis=2)
        cols = np.flatnonzero(got[24 // s] > 135)
        rows = np.flatnonzero(got[:, 40 // s] > 135)
        assert (cols[0], cols[-1] + 1) == (32 // s, 48 // s), (s, cols)
        assert (rows[0], rows[-1] + 1) == (16 // s, 40 // s), (s, rows)


def test_encode_is_deterministic_and_close() -> None:
    img = _scene()
    a, b = imagefile.encode_jpeg(img, 95), imagefile.encode_jpeg(img.copy(), 95)
    assert a == b and imagefile.sniff(a) == "jpeg"
    back = imagefile.decode(a).astype(float)
    psnr = 10 * np.log10(255**2 / np.mean((back - img) ** 2))
    assert psnr > 35, psnr
    assert len(imagefile.encode_jpeg(img, 50)) < len(a)


def test_garbage_is_a_value_error() -> None:
    data = _jpeg(_scene())
    with pytest.raises(ValueError, match=r"(?i)truncat"):
        imagefile.decode(data[:200])
    with pytest.raises(ValueError, match="not an image"):
        imagefile.decode(b"not an image at all")
    with pytest.raises(ValueError, match="scale"):
        imagefile.decode(data, scale=3)
