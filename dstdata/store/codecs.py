"""Codec names for store arrays and the Zarr v3 codecs they stand for.

Names: ``raw`` (no compression), ``zstd-<level>``, ``blosc-zstd-<level>`` (byte shuffle for
integers, bit shuffle for floats).  All are lossless and part of the Zarr v3 core codecs, so
any Zarr v3 reader decodes them.  Defaults follow the measurements in ``docs/store-format.md``:
RGB ``zstd-1`` (general compressors gain little on natural images), depth ``blosc-zstd-3``
(sparse LiDAR depth compresses 5–9×), masks ``zstd-3``.
"""

from __future__ import annotations

import re

import numpy as np
from zarr.abc.codec import BytesBytesCodec
from zarr.codecs import BloscCodec, BloscShuffle, ZstdCodec

from dstdata.errors import UsageError

__all__ = ["DEFAULT_CODECS", "check_codec", "zarr_compressors"]

DEFAULT_CODECS: dict[str, str] = {
    "image": "zstd-1",
    "depth": "blosc-zstd-3",
    "valid": "zstd-3",
    "semantic": "zstd-3",
    "instance": "zstd-3",
    "motion": "zstd-3",
}

_PATTERN = re.compile(r"^(raw|zstd-(\d+)|blosc-zstd-(\d+))$")


def check_codec(name: str) -> str:
    m = _PATTERN.match(name)
    if not m:
        raise UsageError(
            f"codec {name!r} unknown; expected raw, zstd-<level> or blosc-zstd-<level>"
        )
    level = int(m.group(2) or m.group(3) or 0)
    if not 0 <= level <= 22:
        raise UsageError(f"codec {name!r}: level {level} outside 0..22")
    return name


def zarr_compressors(name: str, dtype: np.dtype) -> list[BytesBytesCodec]:
    """The Zarr v3 bytes→bytes codecs for codec ``name`` on arrays of ``dtype``."""
    m = _PATTERN.match(check_codec(name))
    if m is None or name == "raw":
        return []
    if m.group(2) is not None:
        return [ZstdCodec(level=int(m.group(2)))]
    shuffle = BloscShuffle.bitshuffle if dtype.kind == "f" else BloscShuffle.shuffle
    return [
        BloscCodec(cname="zstd", clevel=int(m.group(3)), shuffle=shuffle, typesize=dtype.itemsize)
    ]
