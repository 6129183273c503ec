"""Reading frames straight from the shard files of a local store.

The read-side mirror of :mod:`dstdata.store._shardenc`.  A Zarr read of one frame costs,
beside the decompression itself (≈ 0.6 ms for a 640×192 RGB plane with ``zstd-1``), a trip
through zarr's event loop, a read and CRC check of the shard index, and its per-chunk
selection machinery — about 3 ms of CPU per request on this project's machines.  Here the
shard index is read once per shard file and kept (keyed by the file's inode, size and
modification time, so a rewritten shard is never read with a stale index), each chunk is
range-read with ``os.pread`` and decoded by the array's own codec objects (zarr's
``_decode_sync``, the same objects the writer encodes with), so the values are exactly
zarr's.

Scope: local stores, arrays sharded with one frame per inner chunk, the shard index at the
end (little-endian offsets/lengths + CRC32C) and bytes→bytes codecs with ``_decode_sync``
(:func:`supported`).  :meth:`ShardReader.read` raises :class:`ShardReadError` for anything
it cannot read exactly — a missing shard file, an empty chunk entry (both read as fill values
in zarr, which :func:`dstdata.store.reading.read_plane` must judge against the checksums), a
bad index checksum, a truncated file, a codec failure, a plane of the wrong size — and the
caller reads those frames through ``Domain.read``, which names the damage
(:class:`~dstdata.errors.CorruptStoreError`).
"""

from __future__ import annotations

import os
import sys
from collections import OrderedDict
from collections.abc import Sequence
from typing import Any

import google_crc32c
import numpy as np
from numpy.typing import NDArray
from zarr.codecs import BytesCodec, Crc32cCodec, ShardingCodec
from zarr.codecs.sharding import ShardingCodecIndexLocation
from zarr.core.array_spec import ArrayConfig
from zarr.core.buffer import default_buffer_prototype

from dstdata.store._shardenc import codec_chain

__all__ = ["ShardReadError", "ShardReader", "supported"]

_EMPTY = 2**64 - 1
#: shard indexes kept per array reader (one shard of 8 frames: 132 bytes)
INDEX_CACHE = 256


class ShardReadError(Exception):
    """A frame the direct reader cannot read exactly (the caller falls back to zarr)."""


def _chain(arr: Any) -> tuple[ShardingCodec, Any, tuple[Any, ...]] | None:
    chain = codec_chain(arr, "_decode_sync")
    if chain is None:
        return None
    sharding = chain[0]
    index = tuple(sharding.index_codecs)
    if (
        len(index) != 2
        or not isinstance(index[0], BytesCodec)
        or getattr(index[0].endian, "value", None) != "little"
        or not isinstance(index[1], Crc32cCodec)
        or sharding.index_location != ShardingCodecIndexLocation.end
    ):
        return None
    return chain


def supported(arr: Any) -> bool:
    """True when ``arr`` is sharded with one frame per chunk, its index at the end of the
    shard (little-endian, CRC32C) and codecs this reads."""
    chain = _chain(arr)
    if chain is None or sys.byteorder != "little":
        return False
    return tuple(chain[0].chunk_shape) == (1, *arr.shape[1:])


class _ArrayReader:
    """Direct reads of one Zarr array whose shard files lie under ``root``."""

    def __init__(self, arr: Any, root: str) -> None:
        chain = _chain(arr)
        if chain is None or not supported(arr):
            raise ShardReadError(f"array {arr.path}: layout or codecs not supported")
        self.sharding, self.to_bytes, self.compressors = chain
        meta = arr.metadata
        self.meta, self.root = meta, root
        self.shape = tuple(int(s) for s in arr.shape)
        self.per_shard = int(meta.chunk_grid.chunk_shape[0])
        self.dtype = meta.dtype.to_native_dtype()
        proto = default_buffer_prototype()
        self.proto = proto
        shard_spec = meta.get_chunk_spec((0,) * len(self.shape), ArrayConfig.from_dict({}), proto)
        self.chunk_spec = self.sharding._get_chunk_spec(shard_spec)
        self.index_bytes = 16 * self.per_shard + 4
        self._index: OrderedDict[tuple[int, tuple[int, int, int]], NDArray[np.uint64]] = (
            OrderedDict()
        )

    def path(self, shard: int) -> str:
        key = self.meta.encode_chunk_key((shard, *([0] * (len(self.shape) - 1))))
        return os.path.join(self.root, key)

    def _shard_index(self, shard: int, fd: int) -> NDArray[np.uint64]:
        st = os.fstat(fd)
        key = (shard, (st.st_ino, st.st_size, st.st_mtime_ns))
        index = self._index.get(key)
        if index is not None:
            self._index.move_to_end(key)
            return index
        if st.st_size < self.index_bytes:
            raise ShardReadError(f"shard {shard}: {st.st_size} bytes, shorter than its index")
        raw = os.pread(fd, self.index_bytes, st.st_size - self.index_bytes)
        body, crc = raw[:-4], raw[-4:]
        if np.uint32(google_crc32c.value(body)).tobytes() != crc:
            raise ShardReadError(f"shard {shard}: index checksum mismatch")
        index = np.frombuffer(body, dtype="<u8").reshape(self.per_shard, 2)
        ends = index[:, 0] + index[:, 1]
        full = index[:, 0] != _EMPTY
        if np.any(ends[full] > st.st_size - self.index_bytes):
            raise ShardReadError(f"shard {shard}: index points past the chunk data")
        self._index[key] = index
        while len(self._index) > INDEX_CACHE:
            self._index.popitem(last=False)
        return index

    def _decode(self, data: bytes) -> NDArray[Any]:
        buf: Any = self.proto.buffer.from_bytes(data)
        for c in reversed(self.compressors):
            buf = c._decode_sync(buf, self.chunk_spec)
        nd = self.to_bytes._decode_sync(buf, self.chunk_spec)
        plane: NDArray[Any] = nd.as_numpy_array()
        if plane.shape != (1, *self.shape[1:]) or plane.dtype != self.dtype:
            raise ShardReadError(f"chunk decodes to {plane.shape} {plane.dtype}")
        return plane[0]

    def read_into(self, ids: Sequence[int], out: NDArray[Any]) -> None:
        """Frames ``ids`` into ``out[k]``; :class:`ShardReadError` (or an ``OSError`` /
        codec error) when any of them cannot be read exactly."""
        by_shard: dict[int, list[int]] = {}
        for k, i in enumerate(ids):
            if not 0 <= i < self.shape[0]:
                raise ShardReadError(f"frame {i} outside 0..{self.shape[0] - 1}")
            by_shard.setdefault(i // self.per_shard, []).append(k)
        for shard, ks in by_shard.items():
            fd = os.open(self.path(shard), os.O_RDONLY)  # FileNotFoundError: a deleted shard
            try:
                index = self._shard_index(shard, fd)
                for k in ks:
                    off, n = (int(x) for x in index[ids[k] % self.per_shard])
                    if off == _EMPTY:
                        raise ShardReadError(f"frame {ids[k]}: empty chunk (fill value)")
                    data = os.pread(fd, n, off)
                    if len(data) != n:
                        raise ShardReadError(f"frame {ids[k]}: chunk truncated")
                    out[k] = self._decode(data)
            finally:
                os.close(fd)


class ShardReader:
    """Direct frame reads of a local domain's arrays (one per process; not fork-safe by
    itself: :class:`dstdata.store.Domain` re-creates it after a fork).

    ``root`` is the folder holding the domain's arrays (``<store>/arrays.zarr/<domain>``).
    """

    def __init__(self, root: str) -> None:
        self.root = root
        self._readers: dict[str, _ArrayReader | None] = {}

    def reader(self, name: str, arr: Any) -> _ArrayReader | None:
        """The reader for array ``name`` (the Zarr array ``arr``), None when unsupported."""
        if name not in self._readers:
            self._readers[name] = (
                _ArrayReader(arr, os.path.join(self.root, name)) if supported(arr) else None
            )
        return self._readers[name]

    def read(self, name: str, arr: Any, ids: Sequence[int]) -> NDArray[Any]:
        """Frames ``ids`` of array ``name`` as ``(len(ids), *plane)``.  Raises
        :class:`ShardReadError` (or the underlying ``OSError`` / codec error) for anything
        not read exactly; the caller falls back to zarr."""
        r = self.reader(name, arr)
        if r is None:
            raise ShardReadError(f"array {name}: layout or codecs not supported")
        out = np.empty((len(ids), *r.shape[1:]), dtype=r.dtype)
        r.read_into([int(i) for i in ids], out)
        return out
