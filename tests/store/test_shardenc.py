"""The direct shard encoder writes exactly the bytes zarr's own ``setitem`` writes, and the
writer's fast path gives the same store content as the generic ``setitem`` path."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import zarr
from zarr.core.sync import sync

from dstdata.store import _shardenc, create_store, spec_for_frames, write_frames
from dstdata.store.codecs import zarr_compressors
from dstdata.store.writer import DomainWriter
from dstdata.testing import make_frames

CODECS = ["raw", "zstd-1", "zstd-5", "blosc-zstd-3", "blosc-lz4-5"]


def _array(root: Path, name: str, dtype: str, plane: tuple[int, ...], codec: str) -> zarr.Array:
    g = zarr.open_group(root, mode="a")
    return g.create_array(
        name, shape=(7, *plane), chunks=(1, *plane), shards=(3, *plane), dtype=dtype,
        compressors=zarr_compressors(codec, np.dtype(dtype)), fill_value=0,
    )


@pytest.mark.parametrize("codec", CODECS)
@pytest.mark.parametrize(("dtype", "plane"), [("uint8", (6, 5, 3)), ("float32", (6, 5)),
                                              ("uint16", (4, 9))])
def test_shard_bytes_equal_zarr_setitem(tmp_path: Path, codec: str, dtype: str,
                                        plane: tuple[int, ...]) -> None:
    rng = np.random.default_rng(0)
    data = (rng.random((7, *plane)) * 200).astype(dtype)
    data[1] = 0  # an all-fill frame is stored too (write_empty_chunks)
    ref = _array(tmp_path / "ref", "a", dtype, plane, codec).with_config(
        {"write_empty_chunks": True})
    ours = _array(tmp_path / "ours", "a", dtype, plane, codec)
    assert _shardenc.supported(ours)
    for shard, (lo, hi) in enumerate(((0, 3), (3, 6), (6, 7))):  # the last shard is short
        ref[lo:hi] = data[lo:hi]
        buf = _shardenc.encode_shard(ours, shard, list(data[lo:hi]), _shardenc.pool().submit)()
        key = ours.metadata.encode_chunk_key((shard,) + (0,) * len(plane))
        sync((ours.async_array.store_path / key).set(buf))
        a = (tmp_path / "ref" / "a" / key).read_bytes()
        b = (tmp_path / "ours" / "a" / key).read_bytes()
        assert a == b, (shard, len(a), len(b))
    np.testing.assert_array_equal(zarr.open_array(tmp_path / "ours" / "a", mode="r")[:], data)


def test_fast_path_and_setitem_path_store_the_same(tmp_path: Path,
                                                   monkeypatch: pytest.MonkeyPatch) -> None:
    frames = make_frames(7, sequences=2, size=(40, 24), semantic=True)
    spec = spec_for_frames(frames, shard_frames=3)
    fast = write_frames(create_store(tmp_path / "fast"), "d", frames, spec=spec)
    monkeypatch.setattr(_shardenc, "supported", lambda arr: False)
    calls: list[int] = []
    orig = DomainWriter._write_blocks

    def spy(self: DomainWriter, shard: int, *a: object) -> list[str]:
        calls.append(shard)
        return orig(self, shard, *a)  # type: ignore[arg-type]

    monkeypatch.setattr(DomainWriter, "_write_blocks", spy)
    slow = write_frames(create_store(tmp_path / "slow"), "d", frames, spec=spec)
    assert calls == [0, 1, 2]
    assert fast.frames.column("checksum").to_pylist() == slow.frames.column(
        "checksum").to_pylist()
    for name in fast.array_names:
        np.testing.assert_array_equal(fast.array(name)[:], slow.array(name)[:])


def test_writing_under_a_running_event_loop(tmp_path: Path) -> None:
    """As in a notebook: the caller's thread runs an asyncio loop while it writes."""
    import asyncio

    frames = make_frames(5, size=(32, 20))

    async def main() -> int:
        d = write_frames(create_store(tmp_path / "s"), "d", frames,
                         spec=spec_for_frames(frames, shard_frames=2))
        return len(d)

    assert asyncio.run(main()) == 5


def test_writing_a_shard_never_reads_a_shard_file(tmp_path: Path,
                                                  monkeypatch: pytest.MonkeyPatch) -> None:
    """A shard is replaced whole: no read-modify-write of the file it replaces (zarr's
    ``setitem`` of a sharded array loads the existing shard first)."""
    from zarr.storage import LocalStore

    frames = make_frames(6, size=(32, 20), semantic=True)
    spec = spec_for_frames(frames, shard_frames=3)
    store = create_store(tmp_path / "s")
    writer = store.domain_writer("d", spec)
    writer.write_shard(0, frames[:3])  # the file exists now: a rewrite could read it back
    reads: list[str] = []
    orig = LocalStore.get

    async def spy(self: LocalStore, key: str, *a: object, **k: object) -> object:
        reads.append(key)
        return await orig(self, key, *a, **k)  # type: ignore[arg-type]

    monkeypatch.setattr(LocalStore, "get", spy)
    writer.write_shard(0, frames[:3])
    writer.write_shard(1, frames[3:])
    assert [k for k in reads if "/c/" in k] == []
    monkeypatch.setattr(_shardenc, "supported", lambda arr: False)  # the generic path does read
    writer._writable = None
    writer.write_shard(1, frames[3:])
    assert [k for k in reads if "/c/" in k]
