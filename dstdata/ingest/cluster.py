"""Ingest on a Dask cluster: one task per shard, the driver plans and commits.

The single-process engine (:mod:`dstdata.ingest.engine`) fills shards from the decoded stream, so a
frame skipped under ``--on-error skip`` shifts every later frame one row up.  A task per
shard cannot see the stream, so the cluster run works in two rounds (``docs/scale-out.md``):

1. **Planned shards.**  Task *k* decodes planned frames ``k·S … (k+1)·S − 1`` (S frames a
   shard).  If all of them load it writes them as shard *k* — exactly the shard the
   single-process run writes when no frame before it was skipped.  Either way it records
   its outcome (the frames it skipped, with their report entries) in
   ``staging/<domain>/dask/<k>.json``.  Under ``--on-error raise`` a frame that fails
   stops the run with that frame's error; the shards already written stay.
2. **Dense shards.**  Once every outcome is known the driver has the dense layout: row *i*
   is the *i*-th planned frame that loads.  Shards before the first skipped frame are
   already right; each later shard is decoded and written again by one task from the
   frames it now holds (skips are rare: damaged files).  A shard is known to be right when
   its cursor's ``refs`` (the planned frames it holds) equal the layout's; the others are
   unmarked (their table fragment removed) before round 2 starts, so every marked shard is
   right at any moment a driver may be killed.

The content (arrays, table, report, checksums) equals the single-process run byte for byte:
the same frames go through the same :meth:`DomainWriter.write_shard` call in the same
shards.  The cursors keep the single-process meaning (``next_ref``, ``skipped``), so a
run without skips can be resumed without ``--scheduler`` too.  Worker tasks write without
the lease; the driver holds it from :meth:`DomainWriter.begin` to the commit.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from dstdata.errors import DstDataError, SourceError
from dstdata.ingest.frames import load_frame, skip_entry, skip_report
from dstdata.sources.base import FrameRef, Source
from dstdata.store import DomainSpec, DomainWriter, Store, open_store

__all__ = ["ShardTask", "ingest_on_cluster", "ingest_shards"]

log = logging.getLogger(__name__)

_OUTCOMES = "dask"  # staging/<domain>/dask/<shard>.json


@dataclass(frozen=True)
class ShardTask:
    """One shard for a worker: the planned frames ``refs`` (their indices in the plan in
    ``ref_index``) become shard ``shard`` of domain ``domain`` in the store at ``url``.

    ``dense``: the layout is final (round 2: every frame is known to load); otherwise the
    frames are the planned chunk ``shard`` and the task records its outcome (round 1)."""

    url: str
    domain: str
    spec: DomainSpec
    source: Source
    shard: int
    refs: tuple[FrameRef, ...]
    ref_index: tuple[int, ...]
    on_error: str
    dense: bool = False
    cursor: dict[str, Any] | None = None
    final: bool = False


@dataclass(frozen=True)
class ShardOutcome:
    """What a task did: ``written`` its shard, ``skipped`` ``[[ref index, report entry]]``,
    ``error`` the first load error under ``on_error='raise'``."""

    shard: int
    frames: int
    written: bool
    skipped: list[list[Any]]
    error: DstDataError | None = None


def run_shard_task(task: ShardTask) -> ShardOutcome:
    """Decode, write (and, in round 1, record the outcome of) one shard — on a worker."""
    frames, skipped = [], []
    for i, ref in zip(task.ref_index, task.refs, strict=True):
        res = load_frame(task.source, ref)  # the one decoding path, errors included
        if isinstance(res, DstDataError):
            if task.dense:
                raise SourceError(
                    f"{ref.files[0] if ref.files else task.source.root} (frame {ref.name}): "
                    f"loaded in the first pass but not now ({type(res).__name__}: {res}); the "
                    "dataset changed during the ingest: rerun it"
                )
            if task.on_error == "raise":
                return ShardOutcome(task.shard, 0, False, [], error=res)
            log.warning("skipping %s: %s", ref.name, res)
            skipped.append([i, skip_entry(task.source, ref, res)])
        else:
            frames.append(res)
    store = open_store(task.url)
    written = False
    if task.dense or not skipped:
        cursor = task.cursor
        if cursor is None:  # a planned shard: the single-process cursor when nothing skipped
            cursor = {"next_ref": task.ref_index[-1] + 1, "skipped": [],
                      "refs": list(task.ref_index)}
        # the driver holds the lease; the shard is written whole, so a rerun is idempotent
        DomainWriter(store, task.domain, task.spec).write_shard(
            task.shard, frames, cursor=cursor, final=task.final)
        written = True
    if not task.dense:
        store.location.write_atomic(
            json.dumps({"skipped": skipped}, sort_keys=True).encode(),
            "staging", task.domain, _OUTCOMES, f"{task.shard:06d}.json",
        )
    return ShardOutcome(task.shard, len(task.refs), written, skipped)


def _outcomes(writer: DomainWriter) -> dict[int, list[list[Any]]]:
    """Round-1 outcomes recorded so far: ``{planned shard: skipped}``."""
    loc, name = writer.store.location, writer.name
    out = {}
    for f in loc.listdir("staging", name, _OUTCOMES):
        if f.endswith(".json") and ".partial" not in f:
            data = json.loads(loc.read_bytes("staging", name, _OUTCOMES, f))
            out[int(f.split(".")[0])] = list(data["skipped"])
    return out


def _cursor_refs(writer: DomainWriter, shard: int) -> list[int] | None:
    loc = writer.store.location
    try:
        cur = json.loads(loc.read_bytes("staging", writer.name, "cursors", f"{shard:06d}.json"))
    except FileNotFoundError:
        return None
    refs = cur.get("refs")
    return None if refs is None else [int(r) for r in refs]


def ingest_on_cluster(
    source: Source,
    store: Store,
    domain: str,
    spec: DomainSpec,
    refs: Sequence[FrameRef],
    *,
    scheduler: Any,
    on_error: str,
    overwrite: bool = False,
    progress: Callable[[int], None] | None = None,
) -> tuple[int, list[dict[str, str]], int, int]:
    """Begin (lease), write every shard on ``scheduler`` (connected once, before the store
    is touched) and commit domain ``domain``.  Returns what :func:`ingest_shards` does."""
    from dstdata.scheduler import connect, resolve

    with connect(resolve(scheduler)) as client:
        writer = store.domain_writer(domain, spec, overwrite=overwrite)
        n, skips, written, resumed = ingest_shards(
            source, writer, refs, scheduler=client, on_error=on_error, progress=progress)
    writer.commit(report=skip_report(skips, len(refs)), n_frames=n)
    return n, skips, written, resumed


def ingest_shards(
    source: Source,
    writer: DomainWriter,
    refs: Sequence[FrameRef],
    *,
    scheduler: Any,
    on_error: str,
    progress: Callable[[int], None] | None = None,
) -> tuple[int, list[dict[str, str]], int, int]:
    """Write every shard of ``writer``'s domain on ``scheduler``; the caller commits.

    Returns ``(frames, skipped report entries, shards written, shards resumed)``."""
    from dstdata.scheduler import map_tasks

    spec, sf = writer.spec, writer.spec.shard_frames
    url, name = writer.store.url, writer.name
    known = _outcomes(writer)
    resumed = len(known)
    if progress is not None and known:
        progress(sum(len(spec.shard_range(k)) for k in known))
    # -- round 1: planned shards -------------------------------------------------------
    todo = [k for k in range(spec.n_shards) if k not in known]
    tasks = [
        ShardTask(url, name, spec, source, k, tuple(refs[i] for i in spec.shard_range(k)),
                  tuple(spec.shard_range(k)), on_error)
        for k in todo
    ]
    written = 0
    for _, res in map_tasks(scheduler, run_shard_task, tasks, progress=progress,
                            count=lambda r: r.frames, name=f"ingest-{name}"):
        if res.error is not None:
            raise res.error  # the shards already written stay; a rerun resumes
        known[res.shard] = res.skipped
        written += int(res.written)
    # -- round 2: dense shards after the first skipped frame ---------------------------
    skipped_at = sorted(((int(i), e) for s in known.values() for i, e in s), key=lambda t: t[0])
    gone = {i for i, _ in skipped_at}
    survivors = [i for i in range(len(refs)) if i not in gone]
    count = len(survivors)
    if count == 0:
        raise SourceError(f"{source.root}: every planned frame failed; see the errors above")
    if gone:
        n_dense = -(-count // sf)
        first = min(gone) // sf  # shards before it hold the planned frames already
        committed = set(writer.committed_shards())
        loc = writer.store.location
        # unmark the planned shards that do not hold the layout's frames first: every marked
        # shard is then right, for this engine and for the single-host one resuming
        for s in sorted(committed):
            dense = survivors[s * sf : (s + 1) * sf]
            if s >= first and (s >= n_dense or _cursor_refs(writer, s) != dense):
                loc.remove("staging", name, "shards", f"{s:06d}.parquet")
                committed.discard(s)
        tasks = []
        for s in range(first, n_dense):
            ix = survivors[s * sf : (s + 1) * sf]
            if s in committed:
                continue  # already dense (an earlier, killed driver rewrote it)
            last = s == n_dense - 1
            short = last and len(ix) < sf
            nxt = len(refs) if short else ix[-1] + 1
            cursor = {"next_ref": nxt, "skipped": [e for i, e in skipped_at if i < nxt],
                      "refs": ix}
            tasks.append(ShardTask(url, name, spec, source, s, tuple(refs[i] for i in ix),
                                   tuple(ix), on_error, dense=True, cursor=cursor,
                                   final=short))
        if tasks:
            log.info("domain %s: %d frames skipped; rewriting %d shards densely", name,
                     len(gone), len(tasks))
        for _, res in map_tasks(scheduler, run_shard_task, tasks, name=f"ingest-{name}-dense"):
            written += int(res.written)
    return count, [e for _, e in skipped_at], written, resumed
