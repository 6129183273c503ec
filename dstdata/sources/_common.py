"""Helpers shared by the adapters: safe paths, image reading, errors that name the frame."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray
from PIL import Image

from dstdata import imagefile
from dstdata.errors import CorruptFileError, MissingFileError, PathEscapeError
from dstdata.types import EncodedImage

__all__ = [
    "image_size", "read_image", "read_png_uint16", "read_rgb", "resolve_inside", "where",
]


def where(path: Path | str, frame: str | None = None, field: str | None = None) -> str:
    """``file (frame …, field …)`` — how adapter errors name their place."""
    bits = [str(path)]
    if frame:
        bits.append(f"frame {frame}")
    if field:
        bits.append(f"field {field}")
    return bits[0] + (f" ({', '.join(bits[1:])})" if len(bits) > 1 else "")


def resolve_inside(root: Path, relative: str | os.PathLike[str], *, frame: str | None = None,
                   field: str | None = None, must_exist: bool = True) -> Path:
    """``root / relative``, refusing paths that escape ``root`` (``..``, absolute paths,
    symlinks pointing outside) and, with ``must_exist``, files that are missing."""
    rel = Path(relative)
    base = root.resolve()
    target = (base / rel).resolve()
    if rel.is_absolute() or (target != base and base not in target.parents):
        raise PathEscapeError(
            f"{where(root, frame, field)}: path {str(relative)!r} resolves to {target}, outside "
            f"the dataset root {base}; expected a path inside the root"
        )
    if must_exist and not target.exists():
        raise MissingFileError(
            f"{where(target, frame, field)}: file is missing; the dataset layout or a record "
            "names it"
        )
    return target


def read_image(path: Path, *, frame: str | None = None,
               size: tuple[int, int] | None = None) -> EncodedImage:
    """An 8-bit colour image file: its bytes, unchanged, and their ``(H, W, 3)`` RGB decode
    (``.decoded``, :func:`dstdata.imagefile.decode`: JPEG equal to Pillow's).  ``size``
    ``(W, H)`` is checked if given.  Adapters pass ``.decoded`` as ``Frame.image`` and the
    whole object as ``Frame.image_file``, so a store can keep the file's own bytes (image
    codec ``source``) with no dataset-specific code."""
    if not path.exists():
        raise MissingFileError(f"{where(path, frame, 'image')}: image file is missing")
    data = path.read_bytes()
    kind = imagefile.sniff(data)
    if kind == "jpeg" and b"\xff\xd9" not in data[-4096:]:
        # libjpeg decodes a cut-off file with a warning, grey below
        raise CorruptFileError(
            f"{where(path, frame, 'image')}: JPEG is truncated (no end-of-image marker in its "
            "last 4 KiB); expected a whole file, copy it again from the dataset"
        )
    try:
        rgb = imagefile.decode(data)
    except ValueError:
        raise CorruptFileError(
            f"{where(path, frame, 'image')}: cannot be decoded as an image"
        ) from None
    if size is not None and (rgb.shape[1], rgb.shape[0]) != tuple(size):
        raise CorruptFileError(
            f"{where(path, frame, 'image')}: image is {rgb.shape[1]}x{rgb.shape[0]}, expected "
            f"{size[0]}x{size[1]} from the calibration"
        )
    return EncodedImage(data, kind or "other", rgb)


def read_rgb(path: Path, *, frame: str | None = None,
             size: tuple[int, int] | None = None) -> NDArray[np.uint8]:
    """An 8-bit colour image as ``(H, W, 3)`` RGB (:func:`read_image`'s pixels)."""
    return read_image(path, frame=frame, size=size).decoded


def read_png_uint16(path: Path, *, frame: str | None = None, field: str = "depth",
                    size: tuple[int, int] | None = None) -> NDArray[np.uint16]:
    """A 16-bit single-channel PNG, read without the 8-bit truncation of cv2's defaults."""
    if not path.exists():
        raise MissingFileError(f"{where(path, frame, field)}: file is missing")
    img: Any = cv2.imread(str(path), cv2.IMREAD_ANYDEPTH | cv2.IMREAD_UNCHANGED)
    if img is None:
        raise CorruptFileError(f"{where(path, frame, field)}: cannot be decoded as a PNG")
    if img.dtype != np.uint16 or img.ndim != 2:
        raise CorruptFileError(
            f"{where(path, frame, field)}: PNG is {img.dtype} with shape {img.shape}, expected a "
            "16-bit single-channel image"
        )
    if size is not None and (img.shape[1], img.shape[0]) != tuple(size):
        raise CorruptFileError(
            f"{where(path, frame, field)}: PNG is {img.shape[1]}x{img.shape[0]}, expected "
            f"{size[0]}x{size[1]}"
        )
    out: NDArray[np.uint16] = img
    return out


def image_size(path: Path) -> tuple[int, int] | None:
    """``(W, H)`` of an image read from its header (no decode), or None if unreadable."""
    try:
        with Image.open(path) as img:
            w, h = img.size
    except (OSError, SyntaxError, ValueError):
        return None
    return (int(w), int(h)) if w > 0 and h > 0 else None
