"""Encoding one whole Zarr shard straight from per-frame planes.

The store's arrays are sharded with one frame per inner chunk.  Writing a shard through
``array[lo:hi] = block`` costs, beside the compression itself: stacking the frames into one
block (a full copy), zarr comparing every chunk with the fill value, reading back the shard it
replaces, and an event-loop round trip per chunk.  Here each frame's plane is encoded by the
array's own inner codecs (zarr's codec objects, so the bytes are exactly those zarr would
write), the chunks of every array run in one thread pool (the codecs release the GIL), and
the shard is assembled by zarr's own sharding codec (its index and CRC32C) and stored with
one ``set``.  ``tests/store/test_shardenc.py`` checks that the bytes equal a zarr
``setitem`` of the same block.

Zarr's codec objects are used through their synchronous ``_encode_sync`` methods and the
sharding codec's ``_encode_shard_dict``; :func:`supported` says whether the installed zarr
and the array's codec chain are the ones this was written for, otherwise the writer falls
back to ``setitem``.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Callable, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Any

import numpy as np
from numpy.typing import NDArray
from zarr.abc.codec import BytesBytesCodec
from zarr.codecs import BytesCodec, ShardingCodec
from zarr.codecs.vlen_utf8 import VLenBytesCodec
from zarr.core.array_spec import ArrayConfig
from zarr.core.buffer import default_buffer_prototype
from zarr.core.sync import sync

__all__ = ["encode_shard", "pool", "supported"]

_POOL: ThreadPoolExecutor | None = None
_POOL_PID = -1


def pool() -> ThreadPoolExecutor:
    """One thread pool per process for the codecs and checksums (two threads a core)."""
    global _POOL, _POOL_PID
    if _POOL is None or _POOL_PID != os.getpid():
        _POOL = ThreadPoolExecutor(max_workers=2 * (os.cpu_count() or 1),
                                   thread_name_prefix="dst-encode")
        _POOL_PID = os.getpid()
    return _POOL


def codec_chain(
    arr: Any, sync_method: str = "_encode_sync"
) -> tuple[ShardingCodec, Any, tuple[Any, ...]] | None:
    """``(sharding, array→bytes codec, bytes→bytes codecs)`` of a sharded array whose inner
    chain this module (``_encode_sync``) or the direct reader (``_decode_sync``) can run —
    the array→bytes codec is ``bytes`` (pixel planes) or ``vlen-bytes`` (image files);
    ``None`` for any other layout (the callers then go through zarr)."""
    codecs = arr.metadata.codecs
    if len(codecs) != 1 or not isinstance(codecs[0], ShardingCodec):
        return None
    sharding = codecs[0]
    inner = tuple(sharding.codecs)
    if not inner or not isinstance(inner[0], BytesCodec | VLenBytesCodec):
        return None
    rest = inner[1:]
    if not all(isinstance(c, BytesBytesCodec) and hasattr(c, sync_method) for c in rest):
        return None
    return sharding, inner[0], tuple(rest)


def supported(arr: Any) -> bool:
    """True when ``arr`` is sharded with one frame per chunk and the codecs this handles."""
    chain = codec_chain(arr)
    if chain is None or not hasattr(chain[0], "_encode_shard_dict"):
        return False
    inner_chunk = tuple(chain[0].chunk_shape)
    return inner_chunk == (1, *arr.shape[1:]) and sys.byteorder == "little"


def encode_shard(
    arr: Any, shard: int, planes: Sequence[NDArray[Any]], run: Callable[..., Future[Any]]
) -> Callable[[], Any]:
    """Start encoding ``planes`` (frames ``shard·S …`` of ``arr``, each one full chunk) as
    shard ``shard``; returns a function that waits for the chunks and gives the shard's
    bytes as a zarr ``Buffer``.  ``run`` submits a call to the thread pool."""
    chain = codec_chain(arr)
    if chain is None:
        raise TypeError(f"array {arr.path}: codec chain not supported")
    sharding, to_bytes, compressors = chain
    meta = arr.metadata
    proto = default_buffer_prototype()
    shard_shape = tuple(meta.chunk_grid.chunk_shape)
    chunks_per_shard = (shard_shape[0], *([1] * (len(shard_shape) - 1)))
    coords = (shard, *([0] * (len(shard_shape) - 1)))
    shard_spec = meta.get_chunk_spec(coords, ArrayConfig.from_dict({}), proto)
    chunk_spec = sharding._get_chunk_spec(shard_spec)
    dtype = meta.dtype.to_native_dtype()

    def one(plane: Any) -> Any:
        if dtype.kind == "O":  # an image file: a 1-element array of bytes
            a = np.empty(1, dtype=object)
            a[0] = plane
        else:
            a = np.ascontiguousarray(plane, dtype=dtype)[None]
        buf = to_bytes._encode_sync(proto.nd_buffer.from_numpy_array(a), chunk_spec)
        for c in compressors:
            buf = c._encode_sync(buf, chunk_spec)
        return buf

    futures = [run(one, p) for p in planes]

    def finish() -> Any:
        chunks = {(j, *([0] * (len(shard_shape) - 1))): f.result() for j, f in enumerate(futures)}
        # on zarr's own event-loop thread, so this works under a running loop (Jupyter) too
        return sync(
            sharding._encode_shard_dict(chunks, chunks_per_shard=chunks_per_shard,
                                        buffer_prototype=proto)
        )

    return finish
