"""Derived domains: a domain's frames adjusted onto a canvas camera (``dstdata adjust``).

The canvas is either given explicitly or taken from a target domain: the median, over the
target's frames, of each frame's K resized to the canvas size.  The target's own frames go
through the same :func:`dstdata.fov.adjust_frame` into the same canvas (run ``adjust`` with
the target as ``source``).  Work is split by whole shards over worker processes (one writer
per shard), committed shards are skipped on a rerun, and the domain is committed last.
"""

from __future__ import annotations

import hashlib
import json
import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from dstdata.camera import check_aspect, check_principal_point, resize_intrinsics
from dstdata.errors import UsageError
from dstdata.fov import METHODS, adjust_frame
from dstdata.scheduler import process_pool
from dstdata.store import Domain, DomainSpec, DomainWriter, Store, open_store
from dstdata.store.codecs import DEFAULT_CODECS, resolve_image_codec
from dstdata.store.rows import row_frame, row_intrinsics
from dstdata.store.writer import ShardPipeline
from dstdata.types import Frame, Intrinsics

__all__ = ["AdjustResult", "adjust_domain", "canvas_from_domain", "explicit_canvas"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class AdjustResult:
    domain: str
    frames: int
    canvas: Intrinsics
    written: int
    unchanged: bool = False


def explicit_canvas(fx: float, fy: float, cx: float, cy: float, width: int, height: int, *,
                    strict_aspect: bool = False, what: str = "--size") -> Intrinsics:
    """The canvas camera given by hand (``--fx --fy --cx --cy`` at ``width × height``); with
    ``strict_aspect`` (``dstdata adjust`` unless ``--force-aspect``) a principal point that
    fits the swapped size far better is a :class:`UsageError`
    (:func:`dstdata.camera.check_principal_point`)."""
    check_principal_point((width, height), cx, cy, what=what, force=not strict_aspect)
    return Intrinsics(fx, fy, cx, cy, width, height)


def canvas_from_domain(domain: Domain, width: int, height: int, *,
                       strict_aspect: bool = False, what: str = "--size") -> Intrinsics:
    """The reference camera of ``domain`` on a ``width × height`` canvas: the median of
    every frame's intrinsics resized to that size.  With ``strict_aspect`` (``dstdata
    adjust`` unless ``--force-aspect``) a canvas whose aspect contradicts the domain's frames
    (the other orientation, or pixels stretched by more than 25 %:
    :func:`dstdata.camera.check_aspect`) is a :class:`UsageError` naming ``what`` (the option
    that gave the size)."""
    rows = domain.frames.select(["fx", "fy", "cx", "cy", "width", "height"]).to_pylist()
    if strict_aspect:
        ref = (int(np.median([r["width"] for r in rows])),
               int(np.median([r["height"] for r in rows])))
        check_aspect((width, height), ref, what=what,
                     reference_what=f"the target domain {domain.name!r}")
    ks = np.array(
        [
            [k.fx, k.fy, k.cx, k.cy]
            for k in (resize_intrinsics(row_intrinsics(r), width, height) for r in rows)
        ]
    )
    fx, fy, cx, cy = (float(v) for v in np.median(ks, axis=0))
    return Intrinsics(fx, fy, cx, cy, width, height)


def _selected(domain: Domain, split: str | None) -> list[int]:
    if split is None:
        return list(range(len(domain)))
    splits = domain.frames.column("split").to_pylist()
    picked = [i for i, s in enumerate(splits) if s == split]
    if not picked:
        raise UsageError(
            f"domain {domain.name!r} has no frames of split {split!r}; it has {sorted(set(splits))}"
        )
    return picked


def _spec(
    source: Domain, indices: Sequence[int], canvas: Intrinsics, method: str, target: str | None,
    image_codec: str | None = None,
) -> DomainSpec:
    arrays = tuple(sorted({*source.array_names, "valid"}))
    plan = {
        "source": source.name,
        "table": source.entry["table_sha256"],
        "frames": list(indices),
        "canvas": canvas.to_dict(),
        "method": method,
    }
    codecs = {}
    if image_codec is not None and image_codec != DEFAULT_CODECS["image"]:
        plan["image_codec"] = codecs["image"] = image_codec
    attrs: dict[str, Any] = {
        **{k: source.attrs[k] for k in ("dataset", "camera", "depth_cap_m") if k in source.attrs},
        "kind": "derived",
        "method": method,
        "source_domain": source.name,
        "target_domain": target,
        "canvas_K": {"fx": canvas.fx, "fy": canvas.fy, "cx": canvas.cx, "cy": canvas.cy},
        "plan_sha256": hashlib.sha256(json.dumps(plan, sort_keys=True).encode()).hexdigest(),
    }
    return DomainSpec(
        n_frames=len(indices),
        canvas_width=canvas.width,
        canvas_height=canvas.height,
        arrays=arrays,
        shard_frames=int(source.entry["shard_frames"]),
        codecs=codecs,
        attrs=attrs,
    )


def _read_frames(source: Domain, indices: Sequence[int]) -> list[Frame]:
    """``source.read_frame(i)`` for each of ``indices``, every array of the run read in one
    :meth:`Domain.read_batch` (straight from the shard files on a local store: one decode
    pass per shard, not one per frame and array).  Damage raises the
    :class:`CorruptStoreError` that names the frame."""
    ids = [int(i) for i in indices]
    if not ids:
        return []
    planes = source.read_batch({n: ids for n in source.array_names}).planes
    table = source.frames
    rows = (table.slice(ids[0], len(ids)) if ids == list(range(ids[0], ids[0] + len(ids)))
            else table.take(ids)).to_pylist()
    return [row_frame(row, {n: b[j] for n, b in planes.items()}) for j, row in enumerate(rows)]


def _adjusted(
    source: Domain, indices: Sequence[int], canvas: Intrinsics, method: str
) -> tuple[list[Frame], list[dict[str, Any]]]:
    frames, extra = [], []
    for i, frame in zip(indices, _read_frames(source, indices), strict=True):
        adj = adjust_frame(frame, canvas, method=method)
        frames.append(adj.frame)
        extra.append(
            {"source_domain": source.name, "source_frame": i,
             "affine": adj.affine.ravel().tolist()}
        )
    return frames, extra


def _write_shard(args: tuple[str, str, str, DomainSpec, int, list[int], Intrinsics, str]) -> int:
    """Adjust and write one whole shard."""
    url, source_name, out, spec, shard, indices, canvas, method = args
    return _write_shards((url, source_name, out, spec, [(shard, indices)], canvas, method))


def _write_shards(
    args: tuple[str, str, str, DomainSpec, list[tuple[int, list[int]]], Intrinsics, str],
    progress: Callable[[int], None] | None = None,
) -> int:
    """Adjust and write a run of whole shards (in a worker process, or in-process for one
    worker): each shard is read and adjusted while the previous one is encoded and written
    in the writer thread."""
    url, source_name, out, spec, shards, canvas, method = args
    store = open_store(url)
    source = store.domain(source_name)
    with ShardPipeline(DomainWriter(store, out, spec)) as pipeline:
        for shard, indices in shards:
            frames, extra = _adjusted(source, indices, canvas, method)
            pipeline.submit(shard, frames, extra)
            if progress is not None:
                progress(len(indices))
    return sum(len(ix) for _, ix in shards)


def adjust_domain(
    store: Store,
    source: str,
    out: str,
    canvas: Intrinsics,
    *,
    method: str = "fov",
    target: str | None = None,
    split: str | None = None,
    workers: int = 1,
    overwrite: bool = False,
    progress: Callable[[int], None] | None = None,
    scheduler: Any = None,
    image_codec: str = "lossless",
) -> AdjustResult:
    """Write domain ``out``: every (``split``) frame of ``source`` adjusted onto ``canvas``.

    ``image_codec``: ``lossless`` (the default lossless RGB codec) or ``jpeg:<Q>`` (each
    adjusted frame stored as a JPEG of quality Q, 4:4:4; see ``docs/store-format.md``).

    ``scheduler`` (``local:N``, ``tcp://HOST:PORT`` or a ``distributed.Client``): one Dask
    task per shard (:mod:`dstdata.scheduler`) instead of local worker processes."""
    if method not in METHODS:
        raise UsageError(f"method {method!r} unknown; expected one of {METHODS}")
    src = store.domain(source)
    indices = _selected(src, split)
    codec = resolve_image_codec(image_codec, allowed=("lossless", "jpeg"))
    spec = _spec(src, indices, canvas, method, target, codec)
    if store.holds_plan(out, spec, overwrite=overwrite):
        return AdjustResult(out, len(indices), canvas, 0, unchanged=True)
    if scheduler is not None:  # a bad flag or a missing Dask fails before the store changes
        from dstdata.scheduler import resolve

        if workers > 1:
            raise UsageError("give workers (--workers) or a scheduler (--scheduler), not both")
        scheduler = resolve(scheduler)
    writer = store.domain_writer(out, spec, overwrite=overwrite)
    shards = [(k, [indices[i] for i in spec.shard_range(k)]) for k in writer.pending_shards()]
    if scheduler is not None:
        from dstdata.scheduler import map_tasks

        tasks = [(store.url, source, out, spec, [shard], canvas, method) for shard in shards]
        for _ in map_tasks(scheduler, _write_shards, tasks, progress=progress,
                           count=lambda n: n, name=f"adjust-{out}"):
            pass
    elif workers > 1 and len(shards) > 1:
        # runs of up to 4 shards a task: long enough to overlap reading and writing inside
        # each worker, short enough to keep the workers evenly busy
        size = max(1, min(4, -(-len(shards) // workers)))
        tasks = [(store.url, source, out, spec, shards[i : i + size], canvas, method)
                 for i in range(0, len(shards), size)]
        with process_pool(min(workers, len(tasks))) as pool:
            for n in pool.imap_unordered(_write_shards, tasks):
                if progress is not None:
                    progress(n)
            pool.close()  # a clean shutdown, so no semaphore outlives the workers
            pool.join()
    elif shards:
        _write_shards((store.url, source, out, spec, shards, canvas, method), progress)
    writer.commit()
    return AdjustResult(out, len(indices), canvas, len(shards))
