"""Codec names for store arrays and the Zarr v3 codecs they stand for.

Names: ``raw`` (no compression), ``zstd-<level>``, ``blosc-zstd-<level>`` and
``blosc-lz4-<level>`` (byte shuffle for integers, bit shuffle for floats).  All are lossless
and part of the Zarr v3 core codecs, so any Zarr v3 reader decodes them.  Defaults follow the
measurements in ``docs/benchmarks.md`` ("Write path"): RGB ``zstd-1`` (general compressors
gain little on natural images; 1.1× the PNG it came from), depth ``zstd-1`` (sparse LiDAR
depth 35× smaller than raw at 3 ms a KITTI frame, where ``blosc-zstd-3`` with bit shuffle gave
14× at 22 ms; plain zstd wins on dense rendered depth as well), masks ``zstd-3``.
"""

from __future__ import annotations

import re

import numpy as np
from zarr.abc.codec import BytesBytesCodec
from zarr.codecs import BloscCname, BloscCodec, BloscShuffle, ZstdCodec

from dstdata.errors import UsageError

__all__ = ["DEFAULT_CODECS", "check_codec", "zarr_compressors"]

DEFAULT_CODECS: dict[str, str] = {
    "image": "zstd-1",
    "depth": "zstd-1",
    "valid": "zstd-3",
    "semantic": "zstd-3",
    "instance": "zstd-3",
    "motion": "zstd-3",
}

_PATTERN = re.compile(r"^(raw|zstd-(\d+)|blosc-(zstd|lz4)-(\d+))$")


def check_codec(name: str) -> str:
    m = _PATTERN.match(name)
    if not m:
        raise UsageError(
            f"codec {name!r} unknown; expected raw, zstd-<level>, blosc-zstd-<level> or "
            "blosc-lz4-<level>"
        )
    level = int(m.group(2) or m.group(4) or 0)
    top = 9 if m.group(3) is not None else 22  # blosc levels are 0..9
    if not 0 <= level <= top:
        raise UsageError(f"codec {name!r}: level {level} outside 0..{top}")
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
        BloscCodec(
            cname=BloscCname(m.group(3)), clevel=int(m.group(4)), shuffle=shuffle,
            typesize=dtype.itemsize,
        )
    ]
