"""Writing a domain by whole shards, resumably.

Protocol (see ``docs/store-format.md``):

1. :meth:`DomainWriter.begin` creates the Zarr arrays at full size and a plan
   ``staging/<domain>/plan.json``; rerunning with the same plan resumes, a different plan is
   refused.
2. :meth:`DomainWriter.write_shard` writes every array's slice of one shard in one call, then
   its table fragment ``staging/<domain>/shards/<i>.parquet`` through a temporary name: the
   fragment is the shard's commit marker.  Shards can be written by different processes
   (one writer per shard — two writers in one Zarr shard silently lose data).
3. :meth:`DomainWriter.commit` joins the fragments into ``tables/<domain>.parquet``, links
   ``prev``/``next``, and records the domain in ``dst.json`` last.

A writer killed at any point leaves the store valid: the domain is simply not committed, and
``validate`` reports it as incomplete with the shards still to write.
"""

from __future__ import annotations

import asyncio
import io
import json
import logging
import os
import threading
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import zarr
from numpy.typing import NDArray
from zarr.core.dtype import VariableLengthBytes
from zarr.core.sync import sync as _zarr_sync

from dstdata import imagefile
from dstdata.errors import ShapeError, StoreError, StoreExistsError, UsageError
from dstdata.store import _shardenc
from dstdata.store._crashpoints import crashpoint
from dstdata.store._fs import sha256_hex
from dstdata.store.arrowio import read_parquet, write_parquet
from dstdata.store.codecs import (
    DEFAULT_CODECS,
    check_codec,
    image_file_codec,
    jpeg_quality,
    zarr_compressors,
)
from dstdata.store.layout import ARRAYS
from dstdata.store.lock import acquire_lease, check_lease_ours, lease_parts, release_lease
from dstdata.store.reading import quiet_zarr
from dstdata.store.rows import frame_checksum, frame_row, link_neighbours
from dstdata.store.schema import frames_schema
from dstdata.types import Frame

if TYPE_CHECKING:
    from dstdata.store.store import Domain, Store

__all__ = [
    "DomainSpec",
    "DomainWriter",
    "ShardPipeline",
    "spec_for_frames",
    "stored_image",
    "write_frames",
]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class DomainSpec:
    """What a domain will hold.

    ``n_frames`` rows; every array plane is ``canvas_height × canvas_width``; ``arrays`` names
    from :data:`dstdata.store.layout.ARRAYS` (``image`` always); shards of ``shard_frames``
    consecutive frames; ``codecs`` per array (see :mod:`dstdata.store.codecs`); ``attrs``
    recorded in the manifest and mirrored on the Zarr group (``kind`` = native|derived, …).
    """

    n_frames: int
    canvas_width: int
    canvas_height: int
    arrays: tuple[str, ...] = ("image", "depth")
    shard_frames: int = 16
    codecs: Mapping[str, str] = field(default_factory=dict)
    attrs: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.n_frames < 1:
            raise UsageError(f"a domain needs at least one frame, got n_frames={self.n_frames}")
        if self.canvas_width < 1 or self.canvas_height < 1:
            raise UsageError(f"canvas {self.canvas_width}x{self.canvas_height} must be positive")
        if self.shard_frames < 1:
            raise UsageError(f"shard_frames={self.shard_frames}, expected ≥ 1")
        unknown = set(self.arrays) - set(ARRAYS)
        if unknown or "image" not in self.arrays:
            raise UsageError(
                f"arrays {list(self.arrays)}: expected 'image' plus any of {sorted(ARRAYS)}"
            )
        object.__setattr__(self, "arrays", tuple(sorted(set(self.arrays))))
        codecs = {n: check_codec(self.codecs.get(n, DEFAULT_CODECS[n]), n) for n in self.arrays}
        object.__setattr__(self, "codecs", codecs)
        attrs = {"kind": "native", "depth_cap_m": None, **dict(self.attrs)}
        attrs.update(canvas_width=self.canvas_width, canvas_height=self.canvas_height)
        object.__setattr__(self, "attrs", attrs)

    @property
    def n_shards(self) -> int:
        return -(-self.n_frames // self.shard_frames)

    def shard_range(self, shard: int) -> range:
        """Frame indices of ``shard``."""
        lo = shard * self.shard_frames
        return range(lo, min(lo + self.shard_frames, self.n_frames))

    def to_json(self) -> dict[str, Any]:
        d = asdict(self)
        d["arrays"] = list(self.arrays)
        return json.loads(json.dumps(d, sort_keys=True))


class DomainWriter:
    """Writes one domain; get one from :meth:`Store.domain_writer`."""

    def __init__(self, store: Store, name: str, spec: DomainSpec) -> None:
        self.store = store
        self.name = name
        self.spec = spec
        self._schema = frames_schema()
        self._group: Any = None
        self._writable: dict[str, Any] | None = None

    # -- setup -------------------------------------------------------------------------
    @classmethod
    def begin(
        cls, store: Store, name: str, spec: DomainSpec, *, overwrite: bool = False
    ) -> DomainWriter:
        loc = store.location
        if not name or "/" in name or name.startswith("."):
            raise UsageError(f"domain name {name!r}: expected a non-empty name without '/'")
        acquire_lease(loc, lease_parts(name), what=f"domain {name!r}")  # one writer per domain
        store.reload()  # what writers that held the lease before us committed
        if name in store.domains and not overwrite:
            release_lease(loc, "staging", name)  # refused below: leave no trace
        if name in store.domains:
            if not overwrite:
                raise StoreExistsError(
                    f"{store.url}: domain {name!r} exists; pass overwrite (--overwrite) to "
                    "replace it"
                )
            store.remove_domain(name)
        plan_path = ("staging", name, "plan.json")
        if loc.exists(*plan_path):
            old = json.loads(loc.read_bytes(*plan_path))
            if old != spec.to_json():
                if not overwrite:
                    diff = sorted(k for k in old if old[k] != spec.to_json().get(k))
                    raise StoreExistsError(
                        f"{store.url}: an interrupted write of domain {name!r} used a different "
                        f"plan (differs in {diff}); pass overwrite to start it again"
                    )
                store.remove_domain(name)
        writer = cls(store, name, spec)
        if not loc.exists(*plan_path):
            writer._create_arrays()
            loc.write_atomic(json.dumps(spec.to_json(), sort_keys=True).encode(), *plan_path)
        else:
            log.info(
                "resuming domain %s: %d of %d shards done",
                name,
                spec.n_shards - len(writer.pending_shards()),
                spec.n_shards,
            )
        return writer

    def _create_arrays(self) -> None:
        s = self.spec
        root = zarr.open_group(self.store.location.zarr_url(), mode="a")
        if self.name in root:
            del root[self.name]
        group = root.create_group(self.name, attributes=dict(s.attrs))
        for name in s.arrays:
            lay = ARRAYS[name]
            plane = lay.frame_shape(s.canvas_height, s.canvas_width)
            if image_file_codec(s.codecs[name]):  # one image file (bytes) per frame
                with quiet_zarr():
                    group.create_array(
                        name, shape=(s.n_frames,), chunks=(1,),
                        shards=(min(s.shard_frames, s.n_frames),), dtype=VariableLengthBytes(),
                        compressors=zarr_compressors(s.codecs[name], lay.dtype), fill_value=b"",
                        attributes={"unit": "image file (JPEG/PNG bytes) per frame, "
                                    f"decoding to {lay.unit}", "codec": s.codecs[name],
                                    "frame_shape": list(plane)},
                    )
                continue
            group.create_array(
                name,
                shape=(s.n_frames, *plane),
                chunks=(1, *plane),
                shards=(min(s.shard_frames, s.n_frames), *plane),
                dtype=lay.dtype,
                compressors=zarr_compressors(s.codecs[name], lay.dtype),
                fill_value=lay.fill,
                attributes={"unit": lay.unit, "codec": s.codecs[name]},
            )

    def _arrays(self) -> Any:
        if self._group is None:
            with quiet_zarr():
                root = zarr.open_group(self.store.location.zarr_url(), mode="r+")
                self._group = root[self.name]
        return self._group

    # -- shards ------------------------------------------------------------------------
    def pending_shards(self) -> list[int]:
        """Shards not yet committed, in order."""
        done = set(self.store.location.listdir("staging", self.name, "shards"))
        return [i for i in range(self.spec.n_shards) if f"{i:06d}.parquet" not in done]

    def write_shard(
        self,
        shard: int,
        frames: Sequence[Frame],
        extra: Sequence[Mapping[str, Any]] | None = None,
        *,
        cursor: Mapping[str, Any] | None = None,
        final: bool = False,
    ) -> None:
        """Write every frame of ``shard`` (all of them, in index order) and commit the shard.

        ``extra`` gives per-frame values for extra table columns (derived domains:
        ``source_domain``, ``source_frame``, ``affine``).  ``cursor`` is a small JSON record
        stored with the shard (an ingest's position in its input, read back by
        :meth:`resume_cursor`).  ``final`` allows a shorter last shard when the domain ends
        up with fewer frames than planned (frames skipped at ingest).
        """
        s = self.spec
        rng = s.shard_range(shard) if 0 <= shard < s.n_shards else range(0)
        if not rng:
            raise UsageError(f"domain {self.name!r}: shard {shard} outside [0, {s.n_shards})")
        if final and 0 < len(frames) < len(rng):
            rng = range(rng.start, rng.start + len(frames))
        if len(frames) != len(rng) or (extra is not None and len(extra) != len(rng)):
            raise ShapeError(
                f"domain {self.name!r}: shard {shard} holds frames {rng.start}..{rng.stop - 1} "
                f"({len(rng)} frames), got {len(frames)}"
            )
        checksums = self._write_arrays_of(shard, rng, frames)
        rows = []
        for j, (i, frame) in enumerate(zip(rng, frames, strict=True)):
            checksum = checksums[j]
            rows.append(
                frame_row(
                    frame, index=i, checksum=checksum, extra=None if extra is None else extra[j]
                )
            )
        loc = self.store.location
        if cursor is not None:
            loc.write_atomic(
                json.dumps(cursor, sort_keys=True).encode(),
                "staging",
                self.name,
                "cursors",
                f"{shard:06d}.json",
            )
        buf = io.BytesIO()
        pq.write_table(pa.Table.from_pylist(rows, schema=self._schema), buf)
        crashpoint("before-fragment")
        loc.write_atomic(buf.getvalue(), "staging", self.name, "shards", f"{shard:06d}.parquet")
        crashpoint("after-fragment")

    def committed_shards(self) -> list[int]:
        """Shards whose table fragment exists, in order."""
        names = self.store.location.listdir("staging", self.name, "shards")
        return sorted(int(n.split(".")[0]) for n in names if n.endswith(".parquet"))

    def resume_cursor(self) -> tuple[int, dict[str, Any] | None]:
        """For writers that fill shards in order: the next shard to write and the cursor
        stored with the last committed one (``None`` when nothing is committed)."""
        done = self.committed_shards()
        if done != list(range(len(done))):
            raise StoreError(
                f"domain {self.name!r}: committed shards {done[:10]} are not a prefix; this "
                "domain was not written in order and cannot resume that way"
            )
        if not done:
            return 0, None
        data = self.store.location.read_bytes(
            "staging", self.name, "cursors", f"{done[-1]:06d}.json"
        )
        cursor: dict[str, Any] = json.loads(data)
        return len(done), cursor

    def _write_arrays_of(self, shard: int, rng: range, frames: Sequence[Frame]) -> list[str]:
        """Write every array's part of ``shard`` and return the frames' checksums.

        Each shard file is encoded whole from the frames' planes (:mod:`._shardenc`: no
        stacking copy, no read-back of the shard it replaces, every chunk of every array in
        one thread pool, the checksums hashed beside them) and replaces the old file in one
        write; arrays whose codecs that does not handle go through :meth:`_write_blocks`.
        On a local store the shard files are fsynced before returning: the table fragment
        written next is the shard's commit marker, so the arrays must be durable first.
        """
        arrays = self._write_arrays()
        if not all(_shardenc.supported(a) for a in arrays.values()):
            blocks = {n: self._block(n, frames) for n in self.spec.arrays}
            return self._write_blocks(shard, rng, blocks)
        planes = {n: [self._plane(n, f) for f in frames] for n in self.spec.arrays}
        run = _shardenc.pool().submit
        sums = run(_checksums, planes, len(rng))
        started = {n: _shardenc.encode_shard(arrays[n], shard, planes[n], run) for n in planes}
        for name, finish in started.items():
            arr = arrays[name]
            key = arr.metadata.encode_chunk_key((shard,) + (0,) * (arr.ndim - 1))
            _zarr_sync((arr.async_array.store_path / key).set(finish()))
            if self.store.location.is_local:
                _fsync_file(self._shard_file(name, shard))
            crashpoint(f"after-array:{name}")
        checksums: list[str] = sums.result()
        return checksums

    def _plane(self, name: str, frame: Frame) -> Any:
        """What ``frame`` stores in array ``name``: its plane on the whole canvas (the
        frame's own array when it fills the canvas, else a padded copy; the fill value where
        it has none), or for an image-file codec the file's bytes (:func:`stored_image`)."""
        s, lay = self.spec, ARRAYS[name]
        if image_file_codec(s.codecs[name]):
            return stored_image(frame, s.codecs[name], (s.canvas_width, s.canvas_height))
        shape = lay.frame_shape(s.canvas_height, s.canvas_width)
        data = _frame_plane(frame, name)
        if data is not None and data.shape == shape:
            return np.asarray(data, dtype=lay.dtype)
        out = np.full(shape, lay.fill, dtype=lay.dtype)
        if data is not None:
            h, w = data.shape[:2]
            if h > s.canvas_height or w > s.canvas_width or data.shape[2:] != shape[2:]:
                raise ShapeError(
                    f"frame {frame.name}: {name} is {w}x{h}, larger than the domain canvas "
                    f"{s.canvas_width}x{s.canvas_height}",
                    actual=data.shape,
                    expected=shape,
                )
            out[:h, :w] = data
        return out

    def _write_blocks(
        self, shard: int, rng: range, blocks: Mapping[str, NDArray[Any]]
    ) -> list[str]:
        """The generic path: every array's block of ``shard`` through zarr's ``setitem``,
        encoded concurrently in one pass of zarr's event loop, checksums hashed beside.
        Each block covers whole shards."""
        arrays = self._write_arrays()
        sel = slice(rng.start, rng.stop)

        async def put(name: str) -> None:
            await arrays[name].async_array.setitem(sel, blocks[name])
            crashpoint(f"after-array:{name}")

        async def write_all() -> list[str]:
            sums = asyncio.create_task(asyncio.to_thread(_checksums, blocks, len(rng)))
            await asyncio.gather(*(put(n) for n in blocks))
            return await sums

        checksums = _zarr_sync(write_all())
        if self.store.location.is_local:
            for name in blocks:
                _fsync_file(self._shard_file(name, shard))
        return checksums

    def _shard_file(self, name: str, shard: int) -> str:
        """Local path of ``shard``'s file of array ``name``."""
        arr = self._write_arrays()[name]
        key = arr.metadata.encode_chunk_key((shard,) + (0,) * (arr.ndim - 1))
        return self.store.location.path("arrays.zarr", self.name, name, key)

    def _write_arrays(self) -> dict[str, Any]:
        """The domain's arrays opened for writing whole shards: empty chunks are written
        rather than compared against the fill value first (a full pass over every block
        that costs more than compressing it, and never pays for camera data)."""
        if self._writable is None:
            group = self._arrays()
            self._writable = {
                n: group[n].with_config({"write_empty_chunks": True}) for n in self.spec.arrays
            }
        return self._writable

    def _block(self, name: str, frames: Sequence[Frame]) -> NDArray[Any]:
        s, lay = self.spec, ARRAYS[name]
        if image_file_codec(s.codecs[name]):
            out = np.empty(len(frames), dtype=object)
            out[:] = [self._plane(name, f) for f in frames]
            return out
        plane = lay.frame_shape(s.canvas_height, s.canvas_width)
        planes = [_frame_plane(f, name) for f in frames]
        whole = [p for p in planes if p is not None and p.shape == plane]
        if len(whole) == len(frames):  # every frame fills the canvas: one copy, no fill pass
            return np.stack(whole).astype(lay.dtype, copy=False)
        block = np.full((len(frames), *plane), lay.fill, dtype=lay.dtype)
        for j, f in enumerate(frames):
            data = _frame_plane(f, name)
            if data is None:
                continue
            h, w = data.shape[:2]
            if h > s.canvas_height or w > s.canvas_width:
                raise ShapeError(
                    f"frame {f.name}: {name} is {w}x{h}, larger than the domain canvas "
                    f"{s.canvas_width}x{s.canvas_height}",
                    actual=(h, w),
                    expected=(s.canvas_height, s.canvas_width),
                )
            block[j, :h, :w] = data
        return block

    # -- commit ------------------------------------------------------------------------
    def commit(
        self, *, report: Mapping[str, Any] | None = None, n_frames: int | None = None
    ) -> Domain:
        """Join the shard fragments into the table and record the domain in the manifest.

        ``n_frames`` (≤ the planned count) commits a domain that ended shorter than planned:
        the arrays are cut to that length.
        """
        count = self.spec.n_frames if n_frames is None else n_frames
        if not 1 <= count <= self.spec.n_frames:
            raise UsageError(
                f"domain {self.name!r}: n_frames={count} outside [1, {self.spec.n_frames}]"
            )
        n_shards = -(-count // self.spec.shard_frames)
        pending = [i for i in self.pending_shards() if i < n_shards]
        if pending:
            raise StoreError(
                f"domain {self.name!r}: cannot commit, shards {pending[:10]} "
                f"({len(pending)} of {n_shards}) are not written yet"
            )
        if count < self.spec.n_frames:
            group = self._arrays()
            for name in self.spec.arrays:
                arr = group[name]
                with quiet_zarr():
                    arr.resize((count, *arr.shape[1:]))
        loc = self.store.location
        check_lease_ours(loc, lease_parts(self.name), what=f"domain {self.name!r}")
        parts = [
            read_parquet(loc.read_bytes("staging", self.name, "shards", f"{i:06d}.parquet"))
            for i in range(n_shards)
        ]
        table = link_neighbours(pa.concat_tables(parts).cast(self._schema))
        index = table.column("index").to_numpy()
        if not np.array_equal(index, np.arange(count)):
            raise StoreError(f"domain {self.name!r}: staged rows do not cover 0..n-1 in order")
        data = write_parquet(table)
        table_path = f"tables/{self.name}.parquet"
        loc.write_atomic(data, table_path)
        report_path = None
        if report is not None:
            report_path = f"reports/{self.name}.json"
            loc.write_atomic(json.dumps(report, indent=2, sort_keys=True).encode(), report_path)
        entry = {
            "n_frames": count,
            "shard_frames": self.spec.shard_frames,
            "table": table_path,
            "table_sha256": sha256_hex(data),
            "arrays": {
                n: {
                    "dtype": ARRAYS[n].dtype.name,
                    "shape": [
                        count,
                        *ARRAYS[n].frame_shape(self.spec.canvas_height, self.spec.canvas_width),
                    ],
                    "codec": self.spec.codecs[n],
                }
                for n in self.spec.arrays
            },
            "attrs": dict(self.spec.attrs),
            "report": report_path,
        }
        crashpoint("before-manifest")
        self.store.update_manifest(self.name, entry)
        crashpoint("after-manifest")
        loc.remove("staging", self.name)
        log.info("committed domain %s (%d frames)", self.name, count)
        return self.store.domain(self.name)


class ShardPipeline:
    """Writes the shards handed to it in a background thread, in the order given, while the
    caller prepares the next one (decoding and encoding overlap; both release the GIL).

    Use as a context manager around a loop of :meth:`submit` calls.  At most one shard is
    being written while the caller builds the next: :meth:`submit` waits until the previous
    write is done, so memory stays at two shards.  Every shard is still written whole by
    :meth:`DomainWriter.write_shard` (arrays, then its table fragment), one at a time and in
    submission order, so the committed shards are always a prefix of those submitted.  On
    leaving the block — normally or by an exception — the shard in flight is finished (a
    shard already handed over is committed, as in a sequential write); an error raised by a
    write is re-raised in the caller at the next :meth:`submit` or on leaving the block, and
    later shards are not written.
    """

    def __init__(self, writer: DomainWriter) -> None:
        self.writer = writer
        self._free = threading.Semaphore(1)
        self._thread: threading.Thread | None = None
        self._error: BaseException | None = None

    def __enter__(self) -> ShardPipeline:
        return self

    def __exit__(self, exc_type: object, exc: object, tb: object) -> None:
        if exc_type is None:
            self.join()
            return
        try:  # the caller's error wins; the shard in flight still finishes
            self.join()
        except Exception:
            log.exception("domain %s: the shard being written failed too", self.writer.name)

    def submit(
        self,
        shard: int,
        frames: Sequence[Frame],
        extra: Sequence[Mapping[str, Any]] | None = None,
        *,
        cursor: Mapping[str, Any] | None = None,
        final: bool = False,
    ) -> None:
        """Hand ``shard`` to the writer thread (arguments as :meth:`DomainWriter.write_shard`)."""
        self._free.acquire()  # the previous shard is written (or failed)
        if self._thread is not None:
            self._thread.join()
        if self._error is not None:
            self._free.release()
            raise self._error
        args = (shard, list(frames), None if extra is None else list(extra), cursor, final)
        self._thread = threading.Thread(
            target=self._run, args=args, name=f"dst-shard-{self.writer.name}-{shard}", daemon=True
        )
        self._thread.start()

    def _run(
        self,
        shard: int,
        frames: list[Frame],
        extra: list[Mapping[str, Any]] | None,
        cursor: Mapping[str, Any] | None,
        final: bool,
    ) -> None:
        try:
            self.writer.write_shard(shard, frames, extra, cursor=cursor, final=final)
        except BaseException as e:  # handed to the caller's thread
            self._error = e
        finally:
            self._free.release()

    def join(self) -> None:
        """Wait for the shard in flight; re-raise its error, if any."""
        if self._thread is not None:
            self._thread.join()
            self._thread = None
        if self._error is not None:
            err, self._error = self._error, None
            raise err


def _checksums(blocks: Mapping[str, Any], n: int) -> list[str]:
    """:func:`frame_checksum` of each of the ``n`` frames of a shard's blocks (or lists of
    planes)."""
    return [frame_checksum({name: b[j] for name, b in blocks.items()}) for j in range(n)]


def _fsync_file(path: str) -> None:
    """Flush a local file and its folder entry to disk (zarr's writes do not fsync)."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)
    dfd = os.open(os.path.dirname(path), os.O_RDONLY)
    try:
        os.fsync(dfd)
    finally:
        os.close(dfd)


def stored_image(frame: Frame, codec: str, canvas: tuple[int, int]) -> bytes:
    """The image file ``frame`` stores under image codec ``codec``: ``source`` — the bytes
    of the file the adapter decoded ``frame.image`` from (``frame.image_file``), unchanged;
    ``jpeg:<Q>`` — ``frame.image`` encoded as a JPEG of quality Q
    (:func:`dstdata.imagefile.encode_jpeg`, deterministic).  ``canvas`` ``(W, H)`` bounds
    the frame's size."""
    h, w = frame.image.shape[:2]
    if w > canvas[0] or h > canvas[1]:
        raise ShapeError(
            f"frame {frame.name}: image is {w}x{h}, larger than the domain canvas "
            f"{canvas[0]}x{canvas[1]}", actual=(h, w), expected=(canvas[1], canvas[0]))
    q = jpeg_quality(codec)
    if q is not None:
        return imagefile.encode_jpeg(frame.image, q)
    if frame.image_file is None:
        raise UsageError(
            f"frame {frame.name}: image codec 'source' keeps the dataset's image file, but "
            "this frame carries only decoded pixels (its reader gives no file, or the pixels "
            "were changed after reading); use the lossless codec (--image-codec lossless)"
        )
    return frame.image_file.data


def _frame_plane(frame: Frame, name: str) -> NDArray[Any] | None:
    if name == "image":
        return frame.image
    if name in ("depth", "semantic", "instance", "motion"):
        arr: NDArray[Any] | None = getattr(frame, name)
        return arr
    value = frame.extra.get(name)
    return None if value is None else np.asarray(value)


def spec_for_frames(
    frames: Sequence[Frame],
    *,
    shard_frames: int = 16,
    codecs: Mapping[str, str] | None = None,
    attrs: Mapping[str, Any] | None = None,
) -> DomainSpec:
    """A :class:`DomainSpec` that fits ``frames``: the canvas is the largest frame size and
    the arrays are those any frame carries."""
    if not frames:
        raise UsageError("cannot plan a domain without frames")
    arrays = {"image"}
    for f in frames:
        arrays |= {
            n for n in ("depth", "semantic", "instance", "motion") if getattr(f, n) is not None
        }
        arrays |= {n for n in f.extra if n in ARRAYS}
    return DomainSpec(
        n_frames=len(frames),
        canvas_width=max(f.intrinsics.width for f in frames),
        canvas_height=max(f.intrinsics.height for f in frames),
        arrays=tuple(sorted(arrays)),
        shard_frames=shard_frames,
        codecs=dict(codecs or {}),
        attrs=dict(attrs or {}),
    )


def write_frames(
    store: Store,
    name: str,
    frames: Sequence[Frame],
    *,
    spec: DomainSpec | None = None,
    extra: Sequence[Mapping[str, Any]] | None = None,
    overwrite: bool = False,
    progress: Callable[[int], None] | None = None,
) -> Domain:
    """Write in-memory ``frames`` as domain ``name`` shard by shard and commit it.

    Resumes an interrupted write of the same plan; ``progress`` is called with the number of
    frames written after each shard.
    """
    spec = spec or spec_for_frames(frames)
    writer = DomainWriter.begin(store, name, spec, overwrite=overwrite)
    for shard in writer.pending_shards():
        rng = spec.shard_range(shard)
        writer.write_shard(
            shard,
            [frames[i] for i in rng],
            None if extra is None else [extra[i] for i in rng],
        )
        if progress is not None:
            progress(len(rng))
    return writer.commit()
