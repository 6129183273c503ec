"""The direct shard reader (``Domain.read_many``) gives exactly ``Domain.read``'s planes, and
every kind of damage still ends as a ``CorruptStoreError``."""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

import numpy as np
import pytest

from dstdata.errors import CorruptStoreError
from dstdata.store import (
    Domain,
    _shardread,
    create_store,
    reading,
    spec_for_frames,
    write_frames,
)
from dstdata.testing import make_frames

CODECS = ["raw", "zstd-1", "blosc-zstd-3", "blosc-lz4-5"]


def _domain(root: Path, codec: str = "zstd-1", n: int = 7) -> Domain:
    frames = make_frames(n, sequences=2, size=(40, 24), semantic=True)
    codecs = {a: codec for a in ("image", "depth", "valid", "semantic")}
    spec = spec_for_frames(frames, shard_frames=3, codecs=codecs)  # the last shard is short
    return write_frames(create_store(root), "d", frames, spec=spec)


def _count_zarr_reads(monkeypatch: pytest.MonkeyPatch) -> list[int]:
    calls: list[int] = []
    orig = reading.read_plane

    def counting(domain: Domain, name: str, index: int) -> np.ndarray:
        calls.append(index)
        return orig(domain, name, index)

    monkeypatch.setattr("dstdata.store.reading.read_plane", counting)
    return calls


@pytest.mark.parametrize("codec", CODECS)
def test_read_many_equals_read_bit_for_bit(tmp_path: Path, codec: str,
                                           monkeypatch: pytest.MonkeyPatch) -> None:
    dom = _domain(tmp_path / "s", codec)
    calls = _count_zarr_reads(monkeypatch)
    for name in dom.array_names:
        assert _shardread.supported(dom.array(name)), name
        for ids in ([0, 1, 2], [5, 6], [6, 2, 4, 4], [3]):  # one shard, the short one, across
            got = dom.read_many(name, ids)
            expect = np.stack([dom.read(name, i) for i in ids])
            assert got.dtype == expect.dtype and got.shape == expect.shape
            np.testing.assert_array_equal(got, expect)
    # the fast path served every read_many: only the reference reads went through zarr
    assert len(calls) == len(dom.array_names) * 10


def test_rewritten_shard_is_not_read_with_a_stale_index(tmp_path: Path) -> None:
    dom = _domain(tmp_path / "a")
    reader = _shardread.ShardReader(str(Path(dom.store.url) / "arrays.zarr" / "d"))
    arr = dom.array("image")
    before = reader.read("image", arr, [0, 1])  # shard 0's index is now cached
    np.testing.assert_array_equal(before, np.stack([dom.read("image", i) for i in (0, 1)]))
    frames = [dataclasses.replace(f, image=np.full_like(f.image, 7 * k))  # other chunk sizes
              for k, f in enumerate(make_frames(7, sequences=2, size=(40, 24), semantic=True))]
    other = write_frames(create_store(tmp_path / "b"), "d", frames,
                         spec=spec_for_frames(frames, shard_frames=3))
    rel = reading.shard_file(dom, "image", 0)
    (Path(dom.store.url) / rel).write_bytes((Path(other.store.url) / rel).read_bytes())
    after = reader.read("image", arr, [0, 1])  # a stale index would point elsewhere
    np.testing.assert_array_equal(after, np.stack([other.read("image", i) for i in (0, 1)]))
    assert not np.array_equal(after, before)


def _corrupt_index(p: Path) -> None:
    data = bytearray(p.read_bytes())
    data[-10] ^= 0xFF  # inside the index, before its CRC32C
    p.write_bytes(bytes(data))


def _corrupt_chunk(p: Path) -> None:
    data = bytearray(p.read_bytes())
    data[5:40] = b"\0" * 35  # the first chunk's zstd frame
    p.write_bytes(bytes(data))


def _truncate(p: Path) -> None:
    p.write_bytes(p.read_bytes()[: os.path.getsize(p) // 2])


@pytest.mark.parametrize("how", ["delete", "garbage", "index", "chunk", "truncate"])
def test_damage_is_a_corrupt_store_error(tmp_path: Path, how: str) -> None:
    dom = _domain(tmp_path / "s")
    dom.read_many("image", [0, 1, 2])  # the index of shard 0 is now cached
    p = Path(dom.store.url) / reading.shard_file(dom, "image", 1)
    if how == "delete":
        p.unlink()
    elif how == "garbage":
        p.write_bytes(b"not a shard")
    elif how == "index":
        _corrupt_index(p)
    elif how == "chunk":
        _corrupt_chunk(p)
    else:
        _truncate(p)
    with pytest.raises(CorruptStoreError, match=r"array 'image', frame 0"):
        dom.read_many("image", [0, 1, 2])
    # the other shards still read, and exactly
    np.testing.assert_array_equal(dom.read_many("image", [3, 4]),
                                  np.stack([dom.read("image", 3), dom.read("image", 4)]))


def test_the_reader_itself_refuses_what_it_cannot_read_exactly(tmp_path: Path) -> None:
    dom = _domain(tmp_path / "s")
    arr = dom.array("image")
    reader = _shardread.ShardReader(str(Path(dom.store.url) / "arrays.zarr" / "d"))
    np.testing.assert_array_equal(reader.read("image", arr, [1]), dom.read("image", 1)[None])
    p = Path(dom.store.url) / reading.shard_file(dom, "image", 1)
    _corrupt_index(p)
    with pytest.raises(_shardread.ShardReadError, match="checksum"):
        reader.read("image", arr, [1])
    p.unlink()
    with pytest.raises(FileNotFoundError):
        reader.read("image", arr, [1])
    with pytest.raises(_shardread.ShardReadError, match="outside"):
        reader.read("image", arr, [7])
