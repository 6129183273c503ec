"""The ingest engine behind ``dstdata ingest``: adapter → native domain, resumably.

1. The adapter plans every selected frame (cheap; no decoding).
2. Frames are decoded in parallel (``workers`` processes), in bounded windows, in order.
3. Decoded frames fill shards in order; each full shard is written whole, with a cursor
   saying which planned frame comes next and which frames were skipped so far.
4. The domain is committed (table, then manifest) once every frame is in.

Rerunning after a crash resumes from the last committed shard and produces the same content
as an uninterrupted run; rerunning a finished ingest with the same plan does nothing.  Under
``on_error="skip"`` a frame that fails to decode is left out and listed in the domain's
report; under ``"raise"`` the error (naming file, frame and field) stops the ingest, and
every shard already committed stays.
"""

from __future__ import annotations

import hashlib
import json
import logging
from collections import deque
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from dstdata.errors import DstDataError, SourceError, UsageError
from dstdata.ingest.frames import load_frame, skip_entry, skip_report
from dstdata.ingest.provenance import source_provenance
from dstdata.scheduler import process_pool
from dstdata.sources.base import FrameRef, Source
from dstdata.store import DomainSpec, Store
from dstdata.store.codecs import resolve_image_codec
from dstdata.store.writer import ShardPipeline
from dstdata.types import Frame

__all__ = ["ON_ERROR", "IngestResult", "ingest", "plan_spec"]

log = logging.getLogger(__name__)

ON_ERROR = ("raise", "skip")


@dataclass(frozen=True)
class IngestResult:
    """``frames`` committed, ``skipped`` report entries, shards ``written`` in this run and
    ``resumed`` from an earlier one; ``unchanged`` when the domain already held this plan."""

    domain: str
    frames: int
    skipped: list[dict[str, str]] = field(default_factory=list)
    written: int = 0
    resumed: int = 0
    unchanged: bool = False


def plan_spec(source: Source, refs: Sequence[FrameRef], *, shard_frames: int,
              codecs: Mapping[str, str] | None = None) -> DomainSpec:
    """The domain spec for ``refs``: canvas = largest frame, attrs from the adapter plus a
    hash of the plan (to recognise a rerun of the same ingest; codecs other than the
    defaults are part of it)."""
    digest = hashlib.sha256()
    for r in refs:
        digest.update(json.dumps([r.sequence, r.frame_key, r.camera, list(r.files)]).encode())
    if codecs:
        digest.update(json.dumps(dict(codecs), sort_keys=True).encode())
    attrs = {**source.domain_attrs(), "source": source.name, "plan_sha256": digest.hexdigest(),
             **source_provenance(source)}  # root + options: what `dstdata repair` reopens
    return DomainSpec(
        n_frames=len(refs),
        canvas_width=max(r.width for r in refs),
        canvas_height=max(r.height for r in refs),
        arrays=tuple(source.arrays),
        shard_frames=shard_frames,
        codecs=dict(codecs or {}),
        attrs=attrs,
    )


def ingest(
    source: Source,
    store: Store,
    domain: str,
    *,
    workers: int = 1,
    limit: int | None = None,
    on_error: str = "raise",
    overwrite: bool = False,
    shard_frames: int = 16,
    progress: Callable[[int], None] | None = None,
    refs: Sequence[FrameRef] | None = None,
    codecs: Mapping[str, str] | None = None,
    scheduler: Any = None,
    image_codec: str | None = None,
) -> IngestResult:
    """Ingest every planned frame of ``source`` into domain ``domain`` of ``store``.

    ``refs`` is ``source.plan()`` when the caller already has it (planning reads the
    dataset's indexes, so it is done once).  ``codecs`` maps array names to codec names
    (:mod:`dstdata.store.codecs`) replacing the defaults.  ``scheduler`` (``local:N``,
    ``tcp://HOST:PORT`` or a ``distributed.Client``) writes one shard per Dask task instead
    of decoding here (:mod:`dstdata.ingest.cluster`; same content).

    ``image_codec``: ``source`` keeps each frame's image file as the dataset ships it (the
    JPEG/PNG bytes, decoded on read), ``lossless`` stores the decoded pixels (``zstd-1``), or
    any codec name; None chooses by the dataset: ``source`` when its first frame's image is a
    JPEG (storing pixels would take ~15× the JPEG's size), else ``lossless`` (decoding PNG is
    slower than zstd; see ``docs/store-format.md``)."""
    if on_error not in ON_ERROR:
        raise UsageError(f"on_error={on_error!r}, expected one of {ON_ERROR}")
    if workers < 1:
        raise UsageError(f"workers={workers}, expected ≥ 1")
    if scheduler is not None and workers > 1:
        raise UsageError("give workers (--workers) or a scheduler (--scheduler), not both: "
                         "with a scheduler the cluster's workers decode")
    if limit is not None and (not isinstance(limit, int) or limit < 1):
        raise UsageError(f"limit={limit!r} (--limit), expected an integer ≥ 1 (None: every frame)")
    refs = list(source.plan() if refs is None else refs)
    if limit is not None:
        refs = refs[:limit]
    if not refs:
        raise SourceError(f"{source.root}: no frames found for the {source.name} reader with "
                          "these options (camera/split)")
    codecs = dict(codecs or {})
    if image_codec is not None:
        codecs["image"] = resolve_image_codec(image_codec, allowed=("lossless", "source"))
    elif "image" not in codecs and _first_image_format(source, refs) == "jpeg":
        codecs["image"] = "source"
    spec = plan_spec(source, refs, shard_frames=shard_frames, codecs=codecs)
    if store.holds_plan(domain, spec, overwrite=overwrite):
        existing = store.domain(domain)
        log.info("domain %s already holds this ingest; nothing to do", domain)
        return IngestResult(domain, len(existing), _skipped(existing.report()), unchanged=True)
    if scheduler is not None:  # one Dask task per shard; this process plans and commits
        from dstdata.ingest.cluster import ingest_on_cluster

        n, skips, done, again = ingest_on_cluster(
            source, store, domain, spec, refs, scheduler=scheduler, on_error=on_error,
            overwrite=overwrite, progress=progress)
        return IngestResult(domain, n, skips, written=done, resumed=again)
    writer = store.domain_writer(domain, spec, overwrite=overwrite)
    shard, cursor = writer.resume_cursor()
    start = 0 if cursor is None else int(cursor["next_ref"])
    skipped: list[dict[str, str]] = [] if cursor is None else list(cursor["skipped"])
    resumed, written, count = shard, 0, shard * shard_frames
    if progress is not None and start:
        progress(start)
    buffer: list[Frame] = []
    # each full shard is encoded and written in a writer thread while the next one decodes
    with ShardPipeline(writer) as pipeline:
        for i, frame in _decoded(source, refs, start, workers, on_error, skipped, progress):
            if frame is not None:
                buffer.append(frame)
            if len(buffer) == shard_frames:
                pipeline.submit(shard, buffer,
                                cursor={"next_ref": i + 1, "skipped": list(skipped)})
                count, shard, written, buffer = count + len(buffer), shard + 1, written + 1, []
        if buffer:
            pipeline.submit(shard, buffer,
                            cursor={"next_ref": len(refs), "skipped": list(skipped)}, final=True)
            count, written = count + len(buffer), written + 1
    if count == 0:
        raise SourceError(f"{source.root}: every planned frame failed; see the errors above")
    writer.commit(report=skip_report(skipped, len(refs)), n_frames=count)
    return IngestResult(domain, count, skipped, written=written, resumed=resumed)


def _first_image_format(source: Source, refs: Sequence[FrameRef]) -> str | None:
    """The image file format (``jpeg``, ``png``) of the first planned frame that loads (the
    same frame on every rerun, so a resumed ingest chooses the same codec); None when the
    adapter gives no file or nothing loads."""
    for ref in refs[:8]:
        frame = load_frame(source, ref)
        if not isinstance(frame, DstDataError):
            return None if frame.image_file is None else frame.image_file.format
    return None


def _skipped(report: dict[str, Any] | None) -> list[dict[str, str]]:
    return [] if report is None else list(report.get("skipped", []))


def _decoded(
    source: Source, refs: Sequence[FrameRef], start: int, workers: int, on_error: str,
    skipped: list[dict[str, str]], progress: Callable[[int], None] | None,
) -> Iterator[tuple[int, Frame | None]]:
    """``(ref index, frame or None if skipped)`` for refs from ``start``, in order."""
    window = max(1, workers) * 4  # frames decoded ahead of the one the caller takes
    pool = process_pool(workers) if workers > 1 else None
    try:
        results: Iterator[Frame | DstDataError]
        if pool is None:
            results = (load_frame(source, r) for r in refs[start:])
        else:
            results = _ahead(pool, source, refs[start:], window)
        for i, res in enumerate(results, start):
            if progress is not None:
                progress(1)
            if isinstance(res, DstDataError):
                if on_error == "raise":
                    raise res
                log.warning("skipping %s: %s", refs[i].name, res)
                skipped.append(skip_entry(source, refs[i], res))
                yield i, None
            else:
                yield i, res
        if pool is not None:
            pool.close()  # a clean shutdown, so no semaphore outlives the workers
            pool.join()
    finally:
        if pool is not None:
            pool.terminate()


def _ahead(pool: Any, source: Source, refs: Sequence[FrameRef],
           window: int) -> Iterator[Frame | DstDataError]:
    """:func:`~dstdata.ingest.frames.load_frame` of each ref on ``pool``, in order, keeping
    ``window`` frames in flight (the workers never wait for the caller to take a whole batch;
    memory stays bounded)."""
    pending: deque[Any] = deque()
    todo = iter(refs)
    for ref in todo:
        pending.append(pool.apply_async(load_frame, (source, ref)))
        if len(pending) >= window:
            break
    while pending:
        res: Frame | DstDataError = pending.popleft().get()
        nxt = next(todo, None)
        if nxt is not None:
            pending.append(pool.apply_async(load_frame, (source, nxt)))
        yield res
