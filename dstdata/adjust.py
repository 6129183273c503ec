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
import multiprocessing as mp
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from dstdata.camera import resize_intrinsics
from dstdata.errors import UsageError
from dstdata.fov import METHODS, adjust_frame
from dstdata.store import Domain, DomainSpec, DomainWriter, Store, open_store
from dstdata.store.rows import row_intrinsics
from dstdata.types import Intrinsics

__all__ = ["AdjustResult", "adjust_domain", "canvas_from_domain"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class AdjustResult:
    domain: str
    frames: int
    canvas: Intrinsics
    written: int
    unchanged: bool = False


def canvas_from_domain(domain: Domain, width: int, height: int) -> Intrinsics:
    """The reference camera of ``domain`` on a ``width × height`` canvas: the median of
    every frame's intrinsics resized to that size."""
    rows = domain.frames.select(["fx", "fy", "cx", "cy", "width", "height"]).to_pylist()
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
    source: Domain, indices: Sequence[int], canvas: Intrinsics, method: str, target: str | None
) -> DomainSpec:
    arrays = tuple(sorted({*source.array_names, "valid"}))
    plan = {
        "source": source.name,
        "table": source.entry["table_sha256"],
        "frames": list(indices),
        "canvas": canvas.to_dict(),
        "method": method,
    }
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
        attrs=attrs,
    )


def _write_shard(args: tuple[str, str, str, DomainSpec, int, list[int], Intrinsics, str]) -> int:
    """Adjust and write one whole shard (runs in a worker process)."""
    url, source_name, out, spec, shard, indices, canvas, method = args
    store = open_store(url)
    source = store.domain(source_name)
    frames, extra = [], []
    for i in indices:
        adj = adjust_frame(source.read_frame(i), canvas, method=method)
        frames.append(adj.frame)
        extra.append(
            {"source_domain": source_name, "source_frame": i, "affine": adj.affine.ravel().tolist()}
        )
    DomainWriter(store, out, spec).write_shard(shard, frames, extra)
    return len(indices)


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
) -> AdjustResult:
    """Write domain ``out``: every (``split``) frame of ``source`` adjusted onto ``canvas``."""
    if method not in METHODS:
        raise UsageError(f"method {method!r} unknown; expected one of {METHODS}")
    src = store.domain(source)
    indices = _selected(src, split)
    spec = _spec(src, indices, canvas, method, target)
    if store.holds_plan(out, spec, overwrite=overwrite):
        return AdjustResult(out, len(indices), canvas, 0, unchanged=True)
    writer = store.domain_writer(out, spec, overwrite=overwrite)
    tasks: list[Any] = [
        (store.url, source, out, spec, k, [indices[i] for i in spec.shard_range(k)], canvas, method)
        for k in writer.pending_shards()
    ]
    if workers > 1 and len(tasks) > 1:
        with mp.get_context("spawn").Pool(workers) as pool:
            for n in pool.imap_unordered(_write_shard, tasks):
                if progress is not None:
                    progress(n)
            pool.close()  # a clean shutdown, so no semaphore outlives the workers
            pool.join()
    else:
        for task in tasks:
            n = _write_shard(task)
            if progress is not None:
                progress(n)
    writer.commit()
    return AdjustResult(out, len(indices), canvas, len(tasks))
