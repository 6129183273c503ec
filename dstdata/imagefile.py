"""Image files as bytes: recognise, decode (optionally at a reduced DCT scale), encode JPEG.

One decoder for every path that turns an image file into pixels — an adapter reading a
dataset (:func:`dstdata.sources._common.read_image`) and a store reading a domain kept in the
``source`` or ``jpeg:Q`` image codec — so a domain's pixels are the same whichever codec
holds them.

* **JPEG** is decoded by libjpeg-turbo through ``simplejpeg`` (its wheel bundles the
  library): straight into an ``(H, W, 3)`` RGB array, accurate integer IDCT and fancy
  upsampling — the settings Pillow uses, so the pixels equal ``numpy.asarray(PIL.Image.open
  (file).convert("RGB"))`` bit for bit (``tests/test_imagefile.py`` checks it on the real DDAD
  images and on synthetic ones, full size and every reduced scale).  ``scale`` 2, 4 or 8 asks
  libjpeg for its DCT-domain downscaling (``scale_denom``): output pixel ``(u, v)`` covers
  input pixels ``[s·u, s·u + s)``, centre ``s·(u + 0.5) − 0.5`` — this project's resizing
  convention — at a fraction of the full decode.  JPEGs that libjpeg-turbo cannot turn into
  RGB itself (CMYK) go through Pillow.
* **PNG** (and anything else OpenCV reads) is decoded by OpenCV at full size only (PNG is
  lossless: every decoder gives the same 8-bit RGB).

Why ``simplejpeg`` and not Pillow's ``Image.draft`` (no new dependency) or PyTurboJPEG:
Pillow keeps RGB as 4 bytes a pixel internally, so every decode pays a further conversion
copy into numpy (≈ 40 % of the decode at 1936×1216 here); PyTurboJPEG needs the system
``libturbojpeg``.  Figures: ``bench/bench_jpeg_decode.py``, ``docs/benchmarks.md``.
"""

from __future__ import annotations

import io
from collections.abc import Sequence
from typing import Any

import cv2
import numpy as np
import simplejpeg
from numpy.typing import NDArray
from PIL import Image

__all__ = ["DCT_SCALES", "dct_scale", "decode", "encode_jpeg", "sniff"]

#: libjpeg's DCT-domain reductions (1 = full size).
DCT_SCALES = (1, 2, 4, 8)


def sniff(data: bytes) -> str | None:
    """``"jpeg"``, ``"png"`` or None, from the file's first bytes."""
    if data[:3] == b"\xff\xd8\xff":
        return "jpeg"
    if data[:8] == b"\x89PNG\r\n\x1a\n":
        return "png"
    return None


def decode(data: bytes, *, scale: int = 1) -> NDArray[np.uint8]:
    """The ``(H, W, 3)`` uint8 RGB pixels of image file ``data``; with ``scale`` 2, 4 or 8
    (JPEG only) libjpeg's DCT-reduced decode, ``(ceil(H/s), ceil(W/s), 3)``.

    Raises ``ValueError`` for bytes that do not decode."""
    if scale not in DCT_SCALES:
        raise ValueError(f"scale {scale}: expected one of {DCT_SCALES}")
    kind = sniff(data)
    if kind == "jpeg":
        try:
            h, w, _, _ = simplejpeg.decode_jpeg_header(data)
            out: NDArray[np.uint8] = simplejpeg.decode_jpeg(
                data, colorspace="RGB", fastdct=False, fastupsample=False, strict=False,
                min_height=-(-h // scale), min_width=-(-w // scale),
            )
        except ValueError:  # a colour space libjpeg-turbo does not convert (CMYK …)
            out = _pillow(data, scale)
        return out
    if scale != 1:
        raise ValueError(f"only JPEG files decode at a reduced scale, this is {kind or 'unknown'}")
    try:
        img: Any = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    except cv2.error:  # an empty buffer
        img = None
    if img is None:
        raise ValueError(f"{len(data)} bytes that are not an image OpenCV decodes")
    rgb: NDArray[np.uint8] = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    return rgb


def _pillow(data: bytes, scale: int) -> NDArray[np.uint8]:
    try:
        with Image.open(io.BytesIO(data)) as im:
            if scale > 1:
                im.draft("RGB", (max(1, im.size[0] // scale), max(1, im.size[1] // scale)))
            return np.asarray(im.convert("RGB"))
    except (OSError, SyntaxError) as e:  # Pillow's errors for damaged files
        raise ValueError(str(e)) from None


def encode_jpeg(pixels: NDArray[np.uint8], quality: int) -> bytes:
    """``(H, W, 3)`` uint8 RGB as a baseline JPEG at ``quality`` (1–100) without chroma
    subsampling (4:4:4: depth networks see full-resolution colour edges).  Deterministic: the
    same pixels give the same bytes with the same libjpeg-turbo."""
    data: bytes = simplejpeg.encode_jpeg(
        np.ascontiguousarray(pixels), quality=int(quality), colorspace="RGB",
        colorsubsampling="444", fastdct=False,
    )
    return data


def dct_scale(sizes: Sequence[tuple[int, int]], canvas: tuple[int, int],
              target: tuple[int, int]) -> int:
    """The largest DCT reduction ``s`` (8, 4, 2, else 1) that keeps a canvas of ``canvas``
    ``(W, H)`` at least ``target`` ``(W, H)`` in both axes and divides the canvas and every
    frame size in ``sizes`` ``(W, H)`` exactly — so a reduced frame is exactly the full one's
    pixel grid scaled by ``1/s`` (no partial block at the edge) and intrinsics scale by the
    one rule ``f' = f/s``, ``c' = (c + 0.5)/s − 0.5``.

    >>> dct_scale([(1936, 1216)], (1936, 1216), (480, 304))
    4
    >>> dct_scale([(1936, 1216)], (1936, 1216), (960, 608))
    2
    >>> dct_scale([(1600, 900)], (1600, 900), (200, 112))   # 900 / 8 is not whole
    4
    >>> dct_scale([(1936, 1216)], (1936, 1216), (1000, 608))
    1
    """
    cw, ch = canvas
    tw, th = target
    for s in sorted(DCT_SCALES, reverse=True):
        if s == 1:
            return 1
        whole = all(w % s == 0 and h % s == 0 for w, h in (*sizes, canvas))
        if whole and cw // s >= tw and ch // s >= th:
            return s
    return 1
