"""``dstdata segment``: layers ``seg/semantic`` and ``seg/instance`` of a domain.

Sources of the semantic layer (uint8 Cityscapes trainIds, 255 = ignore):

* ``model`` — a semantic card (``--model CARD.json``) run through ONNX Runtime;
* ``labels`` — the domain's own exact ``semantic`` array copied (``--from-labels``; the
  synthetic world and vKITTI2 have one).

Sources of the instance layer (uint16 ids, 0 = none): an instance card
(``--instance-model``), ``components`` (:mod:`dstdata.segment.components` on the semantic
result), or, with ``--from-labels`` and neither given, the domain's ``instance`` array when it
has one.  Without any of these only ``seg/semantic`` is written.

Each frame runs at its real size (the canvas is cropped to the row's width × height), is
resized as the card says (:mod:`dstdata.segment.preprocess`) and decoded back to that size
(:mod:`dstdata.segment.decode`); canvas padding and pixels outside the domain's ``valid`` mask
are 255 / 0.  Both layers are written shard by shard through the store's layer writers
(resumable; a rerun with the same cards does nothing; other cards need ``overwrite``).  The
instance layer's report holds, per frame, each id's trainId (``train_ids``: a list of
``{id: trainId}``), so the classes survive a resumed run: each shard's list is staged beside
the shard before the shard is written.

``workers > 1`` runs that many spawned processes, each with its own ONNX Runtime session
(``intra_op_num_threads = cpu_count // workers``); the parent writes the shards in order.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable, Iterator
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from dstdata.errors import ModelCardError, StoreError, UsageError
from dstdata.scheduler import process_pool
from dstdata.segment.card import IGNORE, Card, file_sha256, load_card
from dstdata.segment.components import vehicle_components
from dstdata.segment.decode import decode_instances, decode_semantic, paint_instances
from dstdata.segment.preprocess import preprocess
from dstdata.segment.session import Segmenter, as_input, open_session, providers_for
from dstdata.store import Domain, open_store
from dstdata.store.layers import LAYER_STAGING
from dstdata.store.lock import release_lease

__all__ = ["INSTANCE", "PRODUCER", "SEMANTIC", "SegmentResult", "segment_domain"]

PRODUCER = "dstdata segment"
SEMANTIC = "seg/semantic"
INSTANCE = "seg/instance"
INSTANCE_SOURCES = ("model", "components", "labels")


@dataclass(frozen=True)
class SegmentResult:
    """``domain`` (fresh), the layers written now (``written``) and those already holding
    this content (``unchanged``), and the number of instances over all frames."""

    domain: Domain
    written: tuple[str, ...]
    unchanged: tuple[str, ...]
    instances: int | None


@dataclass(frozen=True)
class _Job:
    """Everything a (spawned) worker needs to compute shards; picklable."""

    url: str
    domain: str
    model: str | None
    instance_model: str | None
    instances: str | None
    batch: int
    device: str
    threads: int = 0


class _Engine:
    """Computes the blocks of frame ranges of one domain (one session per card)."""

    def __init__(self, job: _Job, domain: Domain | None = None) -> None:
        self.job = job
        self.domain = domain if domain is not None else open_store(job.url).domain(job.domain)
        self.sem: Segmenter | None = None
        self.inst: Segmenter | None = None
        if job.model is not None:
            self.sem = open_session(load_card(job.model), job.device, threads=job.threads)
        if job.instance_model is not None:
            self.inst = open_session(load_card(job.instance_model), job.device,
                                     threads=job.threads)

    def compute(self, rng: range) -> tuple[NDArray[np.uint8], NDArray[np.uint16] | None,
                                           list[dict[str, int]]]:
        """``(semantic (n, H, W), instance (n, H, W) or None, per frame {id: trainId})``."""
        d = self.domain
        w_c, h_c = d.canvas_size
        n = len(rng)
        sem = np.full((n, h_c, w_c), IGNORE, np.uint8)
        inst = np.zeros((n, h_c, w_c), np.uint16) if self.job.instances else None
        classes: list[dict[str, int]] = [{} for _ in range(n)]
        sizes, valid = [], []
        for i in rng:
            k = d.intrinsics(i)
            sizes.append((k.height, k.width))
            v = (d.read("valid", i)[: k.height, : k.width] > 0 if d.has("valid")
                 else np.ones((k.height, k.width), bool))
            valid.append(v)
        images = ([d.read("image", i)[:h, :w] for i, (h, w) in zip(rng, sizes, strict=True)]
                  if self.sem is not None or self.inst is not None else [])
        if self.sem is not None:
            labels = _run_semantic(self.sem, images, self.job.batch)
        else:
            labels = [d.read("semantic", i)[:h, :w] for i, (h, w) in zip(rng, sizes, strict=True)]
        for j, (h, w) in enumerate(sizes):
            sem[j, :h, :w] = np.where(valid[j], labels[j], IGNORE)
        if inst is None:
            return sem, None, classes
        if self.job.instances == "model":
            assert self.inst is not None
            for j, (ids, tids) in enumerate(_run_instances(self.inst, images, valid,
                                                           self.job.batch)):
                h, w = sizes[j]
                inst[j, :h, :w] = ids
                classes[j] = {str(k + 1): t for k, t in enumerate(tids)}
        elif self.job.instances == "components":
            for j, (h, w) in enumerate(sizes):
                ids, tids = vehicle_components(sem[j, :h, :w])
                inst[j, :h, :w] = ids
                classes[j] = {str(k + 1): t for k, t in enumerate(tids)}
        else:  # labels
            for j, i in enumerate(rng):
                h, w = sizes[j]
                ids = np.where(valid[j], d.read("instance", i)[:h, :w], 0).astype(np.uint16)
                inst[j, :h, :w] = ids
                classes[j] = _label_classes(ids, sem[j, :h, :w])
        return sem, inst, classes


def _label_classes(ids: NDArray[np.uint16], sem: NDArray[np.uint8]) -> dict[str, int]:
    """Each id's most frequent trainId under it (ties: the smaller trainId)."""
    m = ids > 0
    if not m.any():
        return {}
    key = ids[m].astype(np.int64) * 256 + sem[m]
    uniq, counts = np.unique(key, return_counts=True)
    out: dict[str, int] = {}
    best: dict[int, int] = {}
    for kv, c in zip(uniq.tolist(), counts.tolist(), strict=True):
        i, t = divmod(kv, 256)
        if c > best.get(i, 0):
            best[i], out[str(i)] = c, t
    return out


def _groups(sizes: list[tuple[int, int]], batch: int) -> Iterator[list[int]]:
    """Runs of consecutive indices of equal size, at most ``batch`` long."""
    group: list[int] = []
    for j, s in enumerate(sizes):
        if group and (sizes[group[0]] != s or len(group) >= batch):
            yield group
            group = []
        group.append(j)
    if group:
        yield group


def _batch_for(seg: Segmenter, batch: int) -> int:
    return batch if seg.max_batch is None else min(batch, seg.max_batch)


def _inputs(seg: Segmenter, images: list[NDArray[np.uint8]], batch: int
            ) -> Iterator[tuple[list[int], Any, list[Any]]]:
    card = seg.card
    sizes = [im.shape[:2] if card.size is None else card.size for im in images]
    for group in _groups([tuple(s) for s in sizes], _batch_for(seg, batch)):
        x, geoms = preprocess([images[j] for j in group], card)
        x = as_input(x, card.dtype)
        yield group, (x[0] if card.layout == "CHW" else x), geoms


def _run_semantic(seg: Segmenter, images: list[NDArray[np.uint8]], batch: int
                  ) -> list[NDArray[np.uint8]]:
    out: list[NDArray[np.uint8]] = [np.empty(0, np.uint8)] * len(images)
    for group, x, geoms in _inputs(seg, images, batch):
        for j, lab in zip(group, decode_semantic(seg.card, seg.run(x), geoms), strict=True):
            out[j] = lab
    return out


def _run_instances(seg: Segmenter, images: list[NDArray[np.uint8]],
                   valid: list[NDArray[np.bool_]], batch: int
                   ) -> list[tuple[NDArray[np.uint16], list[int]]]:
    out: list[tuple[NDArray[np.uint16], list[int]]] = [(np.empty(0, np.uint16), [])] * len(images)
    for group, x, geoms in _inputs(seg, images, batch):
        dets = decode_instances(seg.card, seg.run(x), len(group))
        for j, det, g in zip(group, dets, geoms, strict=True):
            out[j] = paint_instances(seg.card, det, g, allowed=valid[j])
    return out


# -- worker processes ----------------------------------------------------------------------
_ENGINE: _Engine | None = None


def _init_worker(job: _Job) -> None:
    global _ENGINE
    _ENGINE = _Engine(job)


def _work(rng: range) -> tuple[range, Any, Any, list[dict[str, int]]]:
    assert _ENGINE is not None
    return (rng, *_ENGINE.compute(rng))


# -- the command ---------------------------------------------------------------------------
def _card_attrs(card: Card) -> dict[str, Any]:
    return {
        "card": str(card.path), "card_sha256": card.sha256, "model": str(card.model_path),
        "model_sha256": file_sha256(card.model_path), "family": card.family,
        "size": None if card.size is None else list(card.size), "resize": card.resize,
    }


def _classes_parts(domain: str, shard: int) -> tuple[str, ...]:
    return (LAYER_STAGING, domain, "seg", "instance", "classes", f"{shard:06d}.json")


def segment_domain(
    domain: Domain,
    *,
    model: str | os.PathLike[str] | None = None,
    from_labels: bool = False,
    instance_model: str | os.PathLike[str] | None = None,
    instances: str | None = None,
    batch: int = 4,
    device: str = "cpu",
    workers: int = 0,
    overwrite: bool = False,
    progress: Callable[[int], None] | None = None,
    scheduler: Any = None,
) -> SegmentResult:
    """Write ``seg/semantic`` (and ``seg/instance`` when it has a source) of ``domain``.

    ``model``: semantic card; or ``from_labels``: copy the domain's ``semantic`` (and
    ``instance``) arrays.  ``instance_model``: instance card; ``instances="components"``:
    connected components of the vehicle classes.  ``scheduler`` (``local:N``,
    ``tcp://HOST:PORT`` or a ``distributed.Client``): one Dask task per shard, each worker
    process keeping one ONNX session per card; this process takes the leases and commits.
    See the module docstring."""
    if (model is None) == (not from_labels):
        raise UsageError("pass exactly one of --model CARD.json and --from-labels")
    if instance_model is not None and instances is not None:
        raise UsageError("pass at most one of --instance-model CARD.json and --instances")
    if instances not in (None, "components"):
        raise UsageError(f"--instances {instances!r}: expected 'components'")
    if batch < 1:
        raise UsageError(f"--batch {batch}: expected an integer >= 1")
    if workers < 0:
        raise UsageError(f"--workers {workers}: expected an integer >= 0")
    if scheduler is not None:  # a bad flag or a missing Dask fails before the store changes
        from dstdata.scheduler import resolve

        if workers > 1:
            raise UsageError("give workers (--workers) or a scheduler (--scheduler), not both")
        scheduler = resolve(scheduler)
    providers_for(device)  # a clear error before anything else when cuda is not offered
    if from_labels and "semantic" not in domain.array_names:
        raise UsageError(f"domain {domain.name!r} has no semantic array to copy (arrays "
                         f"{list(domain.array_names)}); pass --model CARD.json instead")
    if "image" not in domain.array_names and (model is not None or instance_model is not None):
        raise UsageError(f"domain {domain.name!r} has no image array to segment")
    source = "components" if instances else "model" if instance_model is not None else None
    if source is None and from_labels and "instance" in domain.array_names:
        source = "labels"
    job = _Job(domain.store.url, domain.name, None if model is None else str(model),
               None if instance_model is None else str(instance_model), source, batch, device)
    for path, want, flag in ((job.model, "semantic", "--model"),
                             (job.instance_model, "instance", "--instance-model")):
        card = None if path is None else load_card(path)
        if card is not None and card.kind != want:
            raise ModelCardError(f"{card.path}: field /kind: {card.kind!r}, but {flag} takes "
                                 f"a {want} card")
    engine = _Engine(job, domain)  # cards and sessions checked before any write
    sem_attrs: dict[str, Any] = {"producer": PRODUCER, "source": "model" if model else "labels",
                                 "outside_valid": IGNORE}
    if engine.sem is not None:
        sem_attrs.update(_card_attrs(engine.sem.card), to_frame="nearest")
    writers = [domain.layer_writer(SEMANTIC, np.uint8, attrs=sem_attrs, overwrite=overwrite)]
    if source is not None:
        inst_attrs: dict[str, Any] = {"producer": PRODUCER, "source": source, "ids": "1..K"}
        if engine.inst is not None:
            inst_attrs.update(_card_attrs(engine.inst.card), masks="bilinear, > mask_threshold")
        if source == "components":
            inst_attrs.update(connectivity=8, classes="vehicles 13..18", semantic=sem_attrs)
        try:
            writers.append(domain.layer_writer(INSTANCE, np.uint16, attrs=inst_attrs,
                                               overwrite=overwrite))
        except BaseException:
            if not writers[0].done:
                release_lease(domain.store.location, LAYER_STAGING, domain.name, "seg",
                              "semantic")
            raise
    return _write(engine, job, writers, workers, progress, scheduler)


def _write(engine: _Engine, job: _Job, writers: list[Any], workers: int,
           progress: Callable[[int], None] | None, scheduler: Any = None) -> SegmentResult:
    domain = engine.domain
    loc = domain.store.location
    pending = [set(w.pending_shards()) for w in writers]
    shards = sorted(set().union(*pending))
    ranges = [writers[0].shard_range(s) for s in shards]
    total = 0

    def handle(shard: int, sem: Any, inst: Any, classes: list[dict[str, int]]) -> None:
        if shard in pending[0]:
            writers[0].write_shard(shard, sem)
        if len(writers) > 1 and shard in pending[1]:
            loc.write_atomic(json.dumps(classes).encode(), *_classes_parts(domain.name, shard))
            writers[1].write_shard(shard, inst)
        if progress is not None:
            progress(len(writers[0].shard_range(shard)))

    if scheduler is not None:
        from dstdata.scheduler import map_tasks

        engine.sem = engine.inst = None  # the workers open their own sessions
        plans = [None if w.done else w.plan for w in writers]
        tasks = [_SegTask(replace(job, threads=1), shard, tuple(
            plan if plan is not None and shard in pend else None
            for plan, pend in zip(plans, pending, strict=True))) for shard in shards]
        for _ in map_tasks(scheduler, _segment_shard, tasks, progress=progress,
                           count=lambda n: n, name=f"segment-{domain.name}"):
            pass
    elif workers > 1 and len(ranges) > 1:
        threads = max(1, (os.cpu_count() or 1) // workers)
        wjob = replace(job, threads=threads)
        engine.sem = engine.inst = None  # the parent's sessions are not needed any more
        with process_pool(workers, _init_worker, (wjob,)) as pool:
            for shard, (_, sem, inst, classes) in zip(shards, pool.imap(_work, ranges),
                                                      strict=True):
                handle(shard, sem, inst, classes)
            pool.close()
            pool.join()
    else:
        for shard, rng in zip(shards, ranges, strict=True):
            handle(shard, *engine.compute(rng))
    fresh = writers[0].commit({"frames": len(domain)})
    written = [SEMANTIC] if pending[0] else []
    unchanged = [] if pending[0] else [SEMANTIC]
    instances_total: int | None = None
    if len(writers) > 1:
        w = writers[1]
        if w.done:
            report = fresh.layer_sidecar(INSTANCE)["report"]
            fresh = fresh.store.domain(domain.name)
        else:
            per_frame: list[dict[str, int]] = []
            for s in range(w.n_shards):
                parts = _classes_parts(domain.name, s)
                if not loc.exists(*parts):
                    raise StoreError(f"{domain.store.url}: layer {INSTANCE} of domain "
                                     f"{domain.name!r}: shard {s} has no staged class list; "
                                     "rerun with --overwrite")
                per_frame.extend(json.loads(loc.read_bytes(*parts)))
            total = sum(len(c) for c in per_frame)
            report = {"frames": len(domain), "instances": total, "train_ids": per_frame}
            fresh = w.commit(report)
        instances_total = int(report["instances"]) if report else None
        (written if pending[1] else unchanged).append(INSTANCE)
    return SegmentResult(fresh, tuple(written), tuple(unchanged), instances_total)


# -- on Dask workers -----------------------------------------------------------------------
@dataclass(frozen=True)
class _SegTask:
    """One shard of a ``--scheduler`` run (picklable): the job, the shard, and the plan of
    each layer (semantic, instance) that still needs this shard (None: already written)."""

    job: _Job
    shard: int
    plans: tuple[dict[str, Any] | None, ...]


#: per worker process: (card path, card sha256, model mtime and size, device, threads) →
#: its ONNX Runtime session, opened by the first task that needs it
_SESSIONS: dict[tuple[str, str, int, int, str, int], Segmenter] = {}


def _session(path: str, device: str, threads: int) -> Segmenter:
    card = load_card(path)
    st = os.stat(card.model_path)
    key = (str(card.path), card.sha256, st.st_mtime_ns, st.st_size, device, threads)
    if key not in _SESSIONS:
        _SESSIONS[key] = open_session(card, device, threads=threads)
    return _SESSIONS[key]


def _segment_shard(task: _SegTask) -> int:
    """On a worker: compute one shard and write it into each layer that needs it (for
    ``seg/instance`` its class list is staged first, as in-process); no lease (the driver
    holds them).  Returns the shard's number of frames."""
    from dstdata.store.layers import LayerWriter

    job = task.job
    domain = open_store(job.url).domain(job.domain)
    engine = _Engine(replace(job, model=None, instance_model=None), domain)  # opens none
    engine.job = job  # the sessions: this process's cached ones
    if job.model is not None:
        engine.sem = _session(job.model, job.device, job.threads)
    if job.instance_model is not None:
        engine.inst = _session(job.instance_model, job.device, job.threads)
    names = (SEMANTIC, INSTANCE)[: len(task.plans)]
    writers = {name: LayerWriter(domain, name, plan, done=False)
               for name, plan in zip(names, task.plans, strict=True) if plan is not None}
    rng = next(iter(writers.values())).shard_range(task.shard)
    sem, inst, classes = engine.compute(rng)
    if SEMANTIC in writers:
        writers[SEMANTIC].write_shard(task.shard, sem)
    if INSTANCE in writers and inst is not None:
        domain.store.location.write_atomic(json.dumps(classes).encode(),
                                           *_classes_parts(domain.name, task.shard))
        writers[INSTANCE].write_shard(task.shard, inst)
    return len(rng)
