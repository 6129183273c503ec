"""Codec names: the blosc-lz4 family, level bounds, and what each name builds."""

from __future__ import annotations

import numpy as np
import pytest
from zarr.codecs import BloscCodec, BloscShuffle, ZstdCodec

from dstdata.errors import UsageError
from dstdata.store.codecs import DEFAULT_CODECS, check_codec, zarr_compressors


@pytest.mark.parametrize("name", ["raw", "zstd-0", "zstd-22", "blosc-zstd-9", "blosc-lz4-0",
                                  "blosc-lz4-9"])
def test_valid_names(name: str) -> None:
    assert check_codec(name) == name


@pytest.mark.parametrize("name", ["lz4", "blosc-lz4", "blosc-lz4-10", "blosc-zstd-12",
                                  "zstd-23", "blosc-snappy-1", "zstd--1"])
def test_invalid_names_are_refused(name: str) -> None:
    with pytest.raises(UsageError, match=name.replace("-", r"\-")):
        check_codec(name)


def test_names_build_the_codecs_they_say() -> None:
    (lz4,) = zarr_compressors("blosc-lz4-5", np.dtype("uint8"))
    assert isinstance(lz4, BloscCodec)
    assert (lz4.cname.value, lz4.clevel, lz4.shuffle, lz4.typesize) == (
        "lz4", 5, BloscShuffle.shuffle, 1)
    (zs,) = zarr_compressors("blosc-zstd-3", np.dtype("float32"))
    assert isinstance(zs, BloscCodec)
    assert (zs.cname.value, zs.shuffle, zs.typesize) == ("zstd", BloscShuffle.bitshuffle, 4)
    (z,) = zarr_compressors(DEFAULT_CODECS["depth"], np.dtype("float32"))
    assert isinstance(z, ZstdCodec) and z.level == 1
    assert zarr_compressors("raw", np.dtype("uint16")) == []
