"""Codec names for store arrays and the Zarr v3 codecs they stand for.

Names: ``raw`` (no compression), ``zstd-<level>``, ``blosc-zstd-<level>`` and
``blosc-lz4-<level>`` (byte shuffle for integers, bit shuffle for floats).  All are lossless
and part of the Zarr v3 core codecs, so any Zarr v3 reader decodes them.

The ``image`` array may instead hold each frame as an image *file* (:data:`IMAGE_FILE_CODECS`):
``source`` keeps the bytes of the file the dataset shipped (JPEG or PNG, unchanged), ``jpeg:<Q>``
encodes the pixels as a JPEG of quality Q (derived domains, whose pixels are new).  Such an
array is a Zarr ``variable_length_bytes`` array of shape ``(N,)`` — one file per chunk, a
CRC32C per chunk — decoded on read (:mod:`dstdata.imagefile`); see ``docs/store-format.md``.
``lossless`` is the spelling of the command line (``--image-codec``) for the default lossless
codec of ``image`` (``zstd-1``).  Defaults follow the
measurements in ``docs/benchmarks.md`` ("Write path"): RGB ``zstd-1`` (general compressors
gain little on natural images; 1.1× the PNG it came from), depth ``zstd-1`` (sparse LiDAR
depth 35× smaller than raw at 3 ms a KITTI frame, where ``blosc-zstd-3`` with bit shuffle gave
14× at 22 ms; plain zstd wins on dense rendered depth as well), masks ``zstd-3``.
"""

from __future__ import annotations

import re

import numpy as np
from zarr.abc.codec import BytesBytesCodec
from zarr.codecs import BloscCname, BloscCodec, BloscShuffle, Crc32cCodec, ZstdCodec

from dstdata.errors import UsageError

__all__ = [
    "DEFAULT_CODECS",
    "IMAGE_FILE_CODECS",
    "check_codec",
    "image_file_codec",
    "jpeg_quality",
    "resolve_image_codec",
    "zarr_compressors",
]

DEFAULT_CODECS: dict[str, str] = {
    "image": "zstd-1",
    "depth": "zstd-1",
    "valid": "zstd-3",
    "semantic": "zstd-3",
    "instance": "zstd-3",
    "motion": "zstd-3",
}

_PATTERN = re.compile(r"^(raw|zstd-(\d+)|blosc-(zstd|lz4)-(\d+))$")
_JPEG = re.compile(r"^jpeg:(\d+)$")

#: Codecs that store the ``image`` array as one image file per frame.
IMAGE_FILE_CODECS = ("source", "jpeg:<Q>")


def image_file_codec(name: str) -> bool:
    """True for ``source`` and ``jpeg:<Q>``: the array holds image files, not pixels."""
    return name == "source" or _JPEG.match(name) is not None


def jpeg_quality(name: str) -> int | None:
    """Q of ``jpeg:<Q>``, else None."""
    m = _JPEG.match(name)
    return None if m is None else int(m.group(1))


def resolve_image_codec(choice: str, *, allowed: tuple[str, ...] = ("lossless", "source",
                                                                    "jpeg")) -> str:
    """The ``image`` codec for a command-line choice: ``lossless`` → ``zstd-1`` (the default
    lossless codec), ``source``, ``jpeg:<Q>``, or any lossless codec name; ``allowed`` names
    the families the command accepts (``lossless``, ``source``, ``jpeg``)."""
    family = "jpeg" if choice.startswith("jpeg") else (
        "source" if choice == "source" else "lossless")
    if family not in allowed:
        spelled = " | ".join("jpeg:Q" if a == "jpeg" else a for a in allowed)
        raise UsageError(f"image codec {choice!r} is not available here; expected {spelled}")
    if choice == "lossless":
        return DEFAULT_CODECS["image"]
    return check_codec(choice, "image")


def check_codec(name: str, array: str | None = None) -> str:
    """``name`` if it is a codec of array ``array`` (any array when None and ``name`` is
    a lossless codec), else :class:`UsageError`."""
    if image_file_codec(name) or name.startswith("jpeg"):
        q = jpeg_quality(name)
        if name != "source" and (q is None or not 1 <= q <= 100):
            raise UsageError(f"codec {name!r}: expected jpeg:Q with a quality Q in 1..100")
        if array != "image":
            raise UsageError(
                f"codec {name!r} stores image files; only the image array takes it"
                + ("" if array is None else f", not {array!r}")
            )
        return name
    m = _PATTERN.match(name)
    if not m:
        raise UsageError(
            f"codec {name!r} unknown; expected raw, zstd-<level>, blosc-zstd-<level> or "
            "blosc-lz4-<level> (and for the image array: source or jpeg:<Q>)"
        )
    level = int(m.group(2) or m.group(4) or 0)
    top = 9 if m.group(3) is not None else 22  # blosc levels are 0..9
    if not 0 <= level <= top:
        raise UsageError(f"codec {name!r}: level {level} outside 0..{top}")
    return name


def zarr_compressors(name: str, dtype: np.dtype) -> list[BytesBytesCodec]:
    """The Zarr v3 bytes→bytes codecs for codec ``name`` on arrays of ``dtype`` (for an
    image-file codec: the CRC32C that detects any changed byte of a stored file)."""
    if image_file_codec(name):
        return [Crc32cCodec()]
    m = _PATTERN.match(check_codec(name))
    if m is None or name == "raw":
        return []
    if m.group(2) is not None:
        return [ZstdCodec(level=int(m.group(2)))]
    shuffle = BloscShuffle.bitshuffle if dtype.kind == "f" else BloscShuffle.shuffle
    return [
        BloscCodec(
            cname=BloscCname(m.group(3)), clevel=int(m.group(4)), shuffle=shuffle,
            typesize=dtype.itemsize,
        )
    ]
