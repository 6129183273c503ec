"""``dstdata repair STORE --domain D``: re-derive exactly the frames ``validate --deep`` finds
corrupt, shard by shard, and leave everything else untouched.

1. ``validate --deep`` on the domain lists the damaged frames: chunks that do not decode
   (``corrupt``), content that no longer matches its checksum (``checksum``, which also
   catches deleted shard files), and depth findings of those frames.  Any other error (an
   edited frames table or manifest, wrong intrinsics in the table) is not frame damage:
   repair refuses with :class:`CorruptStoreError` and says to rewrite the domain.
2. A shard is the unit of writing, so each shard holding a damaged frame is rebuilt whole:
   every frame of it is derived again — a **native** domain from the dataset root and
   adapter options recorded at ingest (attrs ``source``, ``source_root``,
   ``source_options``; frames found by ``sequence/frame_key/camera``), a **derived** domain
   from its source domain through :func:`dstdata.fov.adjust_frame` with the stored canvas
   and method.  Every re-derived frame must reproduce the checksum recorded when it was
   first written; otherwise nothing is written (the dataset changed: re-ingest it).
3. The shard's old file is deleted and the shard written again, for every array.  Other
   shards, the table and the manifest are not touched.  Repair holds the domain's write
   lease meanwhile, so it never runs beside an ingest/adjust of the same domain.

**Layers** are not re-derived: they come from producers (networks, imports) outside the
store, so a damaged layer is reported with the producer named in its attrs, to be removed
(``dstdata layers remove``) and recomputed by it.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from dstdata.errors import CorruptStoreError, DstDataError, SourceError
from dstdata.ingest.provenance import open_recorded_source
from dstdata.store import Domain, Store
from dstdata.store.layout import ARRAYS
from dstdata.store.lock import acquire_lease, lease_parts, release_lease
from dstdata.store.reading import quiet_zarr, shard_file
from dstdata.store.rows import frame_checksum
from dstdata.store.writer import stored_image
from dstdata.types import Frame, Intrinsics
from dstdata.validate import Finding, validate_store

__all__ = ["FRAME_CHECKS", "RepairResult", "repair_domain"]

log = logging.getLogger(__name__)

#: Findings that mean "this frame's stored planes are damaged" (what repair fixes).
FRAME_CHECKS = ("corrupt", "checksum", "depth")
_LAYER_CHECKS = ("corrupt", "layer-checksum", "layer")


@dataclass(frozen=True)
class RepairResult:
    """``frames`` found damaged and re-derived, ``shards`` rewritten (every array of each),
    ``layers`` damaged layers (name → producer) left for their producer to recompute,
    ``remaining`` the error findings ``validate --deep`` still reports afterwards."""

    domain: str
    frames: list[int] = field(default_factory=list)
    shards: list[int] = field(default_factory=list)
    layers: dict[str, str] = field(default_factory=dict)
    remaining: list[Finding] = field(default_factory=list)


def repair_domain(
    store: Store,
    name: str,
    *,
    source: Any = None,
    root: str | Path | None = None,
    progress: Callable[[int], None] | None = None,
) -> RepairResult:
    """Re-derive the frames of domain ``name`` that ``validate --deep`` finds damaged.

    ``source`` (an adapter object) or ``root`` (the dataset moved) override what the domain
    recorded at ingest; both only matter for native domains."""
    d = store.domain(name)
    findings = [f for f in validate_store(store.url, domain=name, deep=True) if f.domain == name]
    errors = [f for f in findings if f.severity == "error"]
    layer_errors: list[Finding] = []
    frame_errors: list[Finding] = []
    other: list[Finding] = []
    for f in errors:
        if f.field in d.layers and f.check in _LAYER_CHECKS:
            layer_errors.append(f)
        elif f.check in FRAME_CHECKS and f.index is not None:
            frame_errors.append(f)
        else:
            other.append(f)
    if other:
        raise CorruptStoreError(
            f"{store.url}: domain {name!r} has damage that repair cannot re-derive frame by "
            f"frame ({len(other)} finding(s), first: {other[0]}); rerun the command that "
            "wrote the domain with --overwrite",
            store=store.url,
            domain=name,
        )
    layers = {
        f.field: str(d.layer_info(f.field).get("attrs", {}).get("producer", "unknown producer"))
        for f in layer_errors
    }
    for layer, producer in layers.items():
        log.warning(
            "%s: layer %s of domain %s is damaged; layers are not re-derived by repair: "
            "remove it (dstdata layers remove %s --domain %s --layer %s) and recompute it "
            "with its producer (%s)", store.url, layer, name, store.url, name, layer, producer
        )
    bad = sorted({int(f.index) for f in frame_errors if f.index is not None})
    step = int(d.entry["shard_frames"])
    shards = sorted({i // step for i in bad})
    if not shards:
        return RepairResult(name, layers=layers, remaining=errors)
    derive = _deriver(store, d, source=source, root=root)
    acquire_lease(store.location, lease_parts(name), what=f"domain {name!r} (repair)")
    try:
        for k in shards:
            rng = range(k * step, min((k + 1) * step, len(d)))
            _rewrite_shard(d, k, rng, derive(rng))
            if progress is not None:
                progress(len(rng))
    finally:
        release_lease(store.location, "staging", name)
    after = [
        f
        for f in validate_store(store.url, domain=name, deep=True)
        if f.severity == "error" and f.domain == name
    ]
    return RepairResult(name, frames=bad, shards=shards, layers=layers, remaining=after)


def _deriver(
    store: Store, d: Domain, *, source: Any, root: str | Path | None
) -> Callable[[range], list[Frame]]:
    attrs = d.attrs
    if attrs.get("kind") == "derived":
        return _derived(store, d)
    if source is None:
        source = open_recorded_source(attrs, root, where=f"{store.url}: domain {d.name!r}")
    refs = {(r.sequence, r.frame_key, r.camera): r for r in source.plan()}
    table = d.frames.select(["sequence", "frame_key", "camera"]).to_pylist()

    def derive(rng: range) -> list[Frame]:
        out = []
        for i in rng:
            row = table[i]
            ref = refs.get((row["sequence"], row["frame_key"], row["camera"]))
            if ref is None:
                raise SourceError(
                    f"{source.root}: frame {row['sequence']}/{row['frame_key']} (camera "
                    f"{row['camera']}, index {i} of domain {d.name!r}) is no longer in the "
                    "dataset's plan; re-ingest the domain with --overwrite"
                )
            out.append(source.load(ref))
        return out

    return derive


def _derived(store: Store, d: Domain) -> Callable[[range], list[Frame]]:
    from dstdata.fov import adjust_frame

    attrs = d.attrs
    src = store.domain(str(attrs["source_domain"]))
    ck = attrs["canvas_K"]
    w, h = d.canvas_size
    canvas = Intrinsics(ck["fx"], ck["fy"], ck["cx"], ck["cy"], w, h)
    method = str(attrs["method"])
    origin = d.frames.column("source_frame").to_pylist()

    def derive(rng: range) -> list[Frame]:
        try:
            return [adjust_frame(src.read_frame(int(origin[i])), canvas, method=method).frame
                    for i in rng]
        except CorruptStoreError as e:
            raise CorruptStoreError(
                f"{e} — the source domain {src.name!r} of {d.name!r} is damaged too: repair it "
                f"first (dstdata repair {store.url} --domain {src.name})",
                store=e.store, domain=e.domain, array=e.array, index=e.index, frame=e.frame,
                path=e.path,
            ) from None

    return derive


def _plane(frame: Frame, name: str) -> NDArray[Any] | None:
    if name in ("image", "depth", "semantic", "instance", "motion"):
        value: NDArray[Any] | None = getattr(frame, name)
        return value
    extra = frame.extra.get(name)
    return None if extra is None else np.asarray(extra)


def _blocks(d: Domain, frames: Sequence[Frame]) -> dict[str, NDArray[Any]]:
    """Each array's block for ``frames`` as the writer stores it: planes at the canvas size,
    or for an image-file codec the files (:func:`~dstdata.store.writer.stored_image`: the
    dataset's bytes again, or the same deterministic JPEG encode)."""
    w, h = d.canvas_size
    out = {}
    for name in d.array_names:
        if d.holds_files(name):
            files = np.empty(len(frames), dtype=object)
            files[:] = [stored_image(f, d.codec(name), (w, h)) for f in frames]
            out[name] = files
            continue
        lay = ARRAYS[name]
        block = np.full((len(frames), *lay.frame_shape(h, w)), lay.fill, dtype=lay.dtype)
        for j, f in enumerate(frames):
            plane = _plane(f, name)
            if plane is not None:
                block[j, : plane.shape[0], : plane.shape[1]] = plane
        out[name] = block
    return out


def _rewrite_shard(d: Domain, shard: int, rng: range, frames: list[Frame]) -> None:
    blocks = _blocks(d, frames)
    recorded = d.frames.column("checksum").to_pylist()
    for j, i in enumerate(rng):
        got = frame_checksum({n: b[j] for n, b in blocks.items()})
        if got != recorded[i]:
            raise CorruptStoreError(
                f"{d.store.url}: domain {d.name!r}, frame {i} ({frames[j].name}) derived again "
                f"does not reproduce the checksum recorded when it was written ({got[:16]}… ≠ "
                f"{recorded[i][:16]}…): its source changed since; nothing was written. Rerun "
                "the command that wrote the domain with --overwrite",
                store=d.store.url,
                domain=d.name,
                index=i,
                frame=frames[j].name,
            )
    loc = d.store.location
    for name, block in blocks.items():
        arr = d.array(name)
        path = shard_file(d, name, rng.start, arr)
        try:
            loc.remove(path)  # the damaged file goes whole; nothing of it is read back
        except (OSError, DstDataError):
            pass
        writable = _writable(d, name)
        writable[rng.start : rng.stop] = block
    log.info("repaired shard %d of domain %s (frames %d..%d)", shard, d.name, rng.start,
             rng.stop - 1)


def _writable(d: Domain, name: str) -> Any:
    import zarr

    with quiet_zarr():
        return zarr.open_group(d.store.location.zarr_url(), mode="r+")[f"{d.name}/{name}"]
