"""Layers: arrays added to a committed domain (predictions, segmentations, computed masks).

A layer is named ``pred/<name>``, ``seg/semantic``, ``seg/instance`` or ``masks/<name>`` and
stored as the Zarr array ``arrays.zarr/<domain>/<layer>`` with the domain's first axis N and
canvas ``H × W``, one frame per chunk and the domain's ``shard_frames`` per shard.

Writing follows the domain writer's protocol (see ``docs/store-format.md``, "Layers"):

1. :meth:`LayerWriter.begin` creates the array at full size and writes the plan
   ``layer-staging/<domain>/<layer>/plan.json``; rerunning with the same plan resumes, a
   different plan is refused unless overwriting.
2. :meth:`LayerWriter.write_shard` writes one shard's block in one call, then the shard's
   commit marker ``layer-staging/<domain>/<layer>/shards/<i>.json`` (its per-frame checksums)
   through a temporary name.  One writer per shard.
3. :meth:`LayerWriter.commit` joins the checksums into the sidecar
   ``layers/<domain>/<layer>.json`` (checksums + report), then records the layer in the
   manifest under the domain's ``layers`` — last.  A layer exists once the manifest lists it.
"""

from __future__ import annotations

import json
import logging
import re
from collections.abc import Callable, Mapping
from typing import TYPE_CHECKING, Any

import numpy as np
import zarr
from numpy.typing import DTypeLike, NDArray

from dstdata.errors import (
    InvalidValueError,
    ShapeError,
    StoreError,
    StoreExistsError,
    UsageError,
)
from dstdata.store._fs import sha256_hex
from dstdata.store.codecs import check_codec, zarr_compressors
from dstdata.store.lock import (
    acquire_lease,
    check_lease_ours,
    check_staging_free,
    clear_staging,
    lease_parts,
    release_lease,
)
from dstdata.store.rows import frame_checksum

if TYPE_CHECKING:
    from dstdata.store.store import Domain, Store

__all__ = [
    "ALLOWED_DTYPE_KINDS",
    "LAYER_NAME",
    "LAYER_STAGING",
    "LayerWriter",
    "check_layer_name",
    "default_layer_dtype",
    "incomplete_layers",
    "layer_kind",
    "read_sidecar",
    "remove_layer",
    "write_layer",
]

log = logging.getLogger(__name__)

LAYER_STAGING = "layer-staging"
LAYER_SIDECARS = "layers"

LAYER_NAME = re.compile(r"^(pred|masks)/[A-Za-z0-9][A-Za-z0-9_.-]*$|^seg/(semantic|instance)$")

_DEFAULT_DTYPE = {
    "pred": "float16",
    "masks": "uint8",
    "seg/semantic": "uint8",
    "seg/instance": "uint16",
}
ALLOWED_DTYPE_KINDS = {"pred": "fiu", "masks": "ub", "seg": "u"}


def check_layer_name(name: str) -> str:
    """``name`` when it is a valid layer name, else :class:`UsageError`."""
    if not isinstance(name, str) or not LAYER_NAME.match(name):
        raise UsageError(
            f"layer name {name!r}: expected pred/<name>, seg/semantic, seg/instance or "
            "masks/<name> (<name>: letters, digits, '_', '.', '-')"
        )
    return name


def layer_kind(name: str) -> str:
    """``pred``, ``seg`` or ``masks``."""
    return check_layer_name(name).split("/", 1)[0]


def default_layer_dtype(name: str) -> np.dtype:
    """float16 for ``pred/``, uint8 for ``masks/`` and ``seg/semantic``, uint16 for
    ``seg/instance``."""
    if check_layer_name(name) in _DEFAULT_DTYPE:
        return np.dtype(_DEFAULT_DTYPE[name])
    return np.dtype(_DEFAULT_DTYPE[layer_kind(name)])


def _check_dtype(name: str, dtype: DTypeLike) -> np.dtype:
    dt = np.dtype(dtype)
    kind = layer_kind(name)
    if dt.kind not in ALLOWED_DTYPE_KINDS[kind] or dt.itemsize > 8 or dt.kind == "b":
        raise UsageError(
            f"layer {name!r}: dtype {dt.name} not allowed; {kind}/ layers hold "
            + {
                "pred": "floats or integers",
                "masks": "unsigned integers",
                "seg": "unsigned integers",
            }[kind]
        )
    return dt


def _default_codec(dt: np.dtype) -> str:
    return "blosc-zstd-3" if dt.kind == "f" else "zstd-3"


def _jsonable(obj: Any) -> Any:
    return json.loads(json.dumps(obj, sort_keys=True, default=_default))


def _default(o: Any) -> Any:
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"attrs value {o!r} is not JSON-serialisable")


class LayerWriter:
    """Writes one layer of a committed domain; get one from :meth:`Domain.layer_writer`.

    ``done`` is True when the layer is already committed with the same plan (same dtype,
    codec and attrs): :meth:`pending_shards` is then empty and :meth:`commit` does nothing.
    """

    def __init__(self, domain: Domain, name: str, plan: dict[str, Any], *, done: bool) -> None:
        self.domain = domain
        self.name = name
        self.plan = plan
        self.dtype = np.dtype(plan["dtype"])
        self.done = done
        self._array: Any = None

    # -- setup -------------------------------------------------------------------------
    @classmethod
    def begin(
        cls,
        domain: Domain,
        name: str,
        dtype: DTypeLike,
        *,
        attrs: Mapping[str, Any],
        codec: str | None = None,
        overwrite: bool = False,
    ) -> LayerWriter:
        check_layer_name(name)
        dt = _check_dtype(name, dtype)
        store, loc = domain.store, domain.store.location
        staging = (LAYER_STAGING, domain.name, *name.split("/"))
        what = f"layer {name!r} of domain {domain.name!r}"
        store.reload()  # what other processes committed since
        domain = store.domain(domain.name)
        acquire_lease(loc, lease_parts(domain.name, name), what=what)  # one writer per layer
        try:
            return cls._begin(domain, name, dt, attrs, codec, overwrite, staging)
        except BaseException:
            release_lease(loc, *staging)  # refused: leave no trace (a resumable write stays)
            _prune_empty(loc, *staging[:-1])
            raise

    @classmethod
    def _begin(
        cls,
        domain: Domain,
        name: str,
        dt: np.dtype,
        attrs: Mapping[str, Any],
        codec: str | None,
        overwrite: bool,
        staging: tuple[str, ...],
    ) -> LayerWriter:
        store, loc = domain.store, domain.store.location
        store.reload()  # what writers that held the lease before us committed
        domain = store.domain(domain.name)
        w, h = domain.canvas_size
        plan = {
            "layer": name,
            "domain": domain.name,
            "dtype": dt.name,
            "codec": check_codec(codec or _default_codec(dt)),
            "n_frames": len(domain),
            "shard_frames": int(domain.entry["shard_frames"]),
            "canvas_width": w,
            "canvas_height": h,
            "attrs": _jsonable(dict(attrs)),
        }
        if name in domain.layers:
            if _same_plan(domain.layer_info(name), plan) and not overwrite:
                # nothing to do; staging left by a writer killed right after its commit goes
                clear_staging(loc, *staging)
                release_lease(loc, *staging)
                _prune_empty(loc, *staging[:-1])
                return cls(domain, name, plan, done=True)
            if not overwrite:
                raise StoreExistsError(
                    f"{store.url}: domain {domain.name!r} already has layer {name!r} with other "
                    "content (attrs, dtype or codec differ); pass --overwrite "
                    "(overwrite=True) to replace it"
                )
            domain = remove_layer(domain, name)
        plan_path = (*staging, "plan.json")
        if loc.exists(*plan_path):
            old = json.loads(loc.read_bytes(*plan_path))
            if old != plan:
                if not overwrite:
                    diff = sorted(k for k in plan if old.get(k) != plan[k])
                    raise StoreExistsError(
                        f"{store.url}: an interrupted write of layer {name!r} of domain "
                        f"{domain.name!r} used a different plan (differs in {diff}); pass "
                        "--overwrite (overwrite=True) to start it again"
                    )
                clear_staging(loc, *staging)  # keeps our lease
        writer = cls(domain, name, plan, done=False)
        if not loc.exists(*plan_path):
            writer._create_array()
            loc.write_atomic(json.dumps(plan, sort_keys=True).encode(), *plan_path)
        else:
            log.info(
                "resuming layer %s of %s: %d of %d shards done",
                name,
                domain.name,
                writer.n_shards - len(writer.pending_shards()),
                writer.n_shards,
            )
        return writer

    def _create_array(self) -> None:
        p = self.plan
        n, h, w = p["n_frames"], p["canvas_height"], p["canvas_width"]
        group: Any = zarr.open_group(self.domain.store.location.zarr_url(), mode="a")[
            self.domain.name
        ]
        if self.name in group:
            del group[self.name]
        group.create_array(
            self.name,
            shape=(n, h, w),
            chunks=(1, h, w),
            shards=(min(p["shard_frames"], n), h, w),
            dtype=self.dtype,
            compressors=zarr_compressors(p["codec"], self.dtype),
            fill_value=0,
            attributes={"layer": self.name, "codec": p["codec"], "attrs": p["attrs"]},
        )

    def _zarr(self) -> Any:
        if self._array is None:
            root = zarr.open_group(self.domain.store.location.zarr_url(), mode="r+")
            self._array = root[f"{self.domain.name}/{self.name}"]
        return self._array

    @property
    def _staging(self) -> tuple[str, ...]:
        return (LAYER_STAGING, self.domain.name, *self.name.split("/"))

    # -- shards ------------------------------------------------------------------------
    @property
    def n_shards(self) -> int:
        return -(-int(self.plan["n_frames"]) // int(self.plan["shard_frames"]))

    @property
    def shape(self) -> tuple[int, int, int]:
        """``(N, H, W)`` of the layer."""
        p = self.plan
        return int(p["n_frames"]), int(p["canvas_height"]), int(p["canvas_width"])

    def shard_range(self, shard: int) -> range:
        """Frame indices of ``shard``."""
        if not 0 <= shard < self.n_shards:
            raise UsageError(
                f"layer {self.name!r} of {self.domain.name!r}: shard {shard} outside "
                f"[0, {self.n_shards})"
            )
        step = int(self.plan["shard_frames"])
        return range(shard * step, min((shard + 1) * step, int(self.plan["n_frames"])))

    def committed_shards(self) -> list[int]:
        if self.done:
            return list(range(self.n_shards))
        names = self.domain.store.location.listdir(*self._staging, "shards")
        return sorted(int(n.split(".")[0]) for n in names if n.endswith(".json"))

    def pending_shards(self) -> list[int]:
        """Shards not yet committed, in order (empty when :attr:`done`)."""
        done = set(self.committed_shards())
        return [i for i in range(self.n_shards) if i not in done]

    def write_shard(self, shard: int, block: NDArray[Any]) -> None:
        """Write frames ``shard_range(shard)`` of the layer: ``block`` is ``(len(range), H, W)``
        at the canvas size.  Integer blocks must fit the layer's dtype; float layers refuse
        NaN/inf (also after casting, e.g. float32 overflowing float16)."""
        if self.done:
            raise StoreError(
                f"layer {self.name!r} of domain {self.domain.name!r} is already committed"
            )
        rng = self.shard_range(shard)
        _, h, w = self.shape
        block = np.asarray(block)
        if block.shape != (len(rng), h, w):
            raise ShapeError(
                f"layer {self.name!r} of domain {self.domain.name!r}: shard {shard} (frames "
                f"{rng.start}..{rng.stop - 1}) needs a block of shape {(len(rng), h, w)} "
                f"(frames, canvas H, W), got {block.shape}",
                actual=block.shape,
                expected=(len(rng), h, w),
            )
        block = self._cast(block, rng)
        self._zarr()[rng.start : rng.stop] = block
        sums = [frame_checksum({self.name: block[j]}) for j in range(len(rng))]
        self.domain.store.location.write_atomic(
            json.dumps({"start": rng.start, "checksums": sums}).encode(),
            *self._staging,
            "shards",
            f"{shard:06d}.json",
        )

    def _cast(self, block: NDArray[Any], rng: range) -> NDArray[Any]:
        dt = self.dtype
        src = block.dtype
        if src.kind == "b":
            block, src = block.astype(np.uint8), np.dtype(np.uint8)
        if dt.kind in "iu":
            if src.kind == "f":
                raise ShapeError(
                    f"layer {self.name!r}: got a {src.name} block for a {dt.name} layer; round "
                    "and cast it yourself",
                    actual=src.name,
                    expected=dt.name,
                )
            if src != dt and block.size:
                info = np.iinfo(dt)
                lo, hi = int(block.min()), int(block.max())
                if lo < info.min or hi > info.max:
                    raise InvalidValueError(
                        f"layer {self.name!r} of domain {self.domain.name!r}: frames "
                        f"{rng.start}..{rng.stop - 1} hold values {lo}..{hi}, outside "
                        f"{dt.name} [{info.min}, {info.max}]"
                    )
        elif src.kind not in "fiu":
            raise ShapeError(
                f"layer {self.name!r}: dtype {src.name} cannot be stored as {dt.name}",
                actual=src.name,
                expected=dt.name,
            )
        with np.errstate(over="ignore", invalid="ignore"):  # overflow → inf, refused below
            out = np.ascontiguousarray(block, dtype=dt)
        if dt.kind == "f":
            bad = ~np.isfinite(out).reshape(len(rng), -1).all(axis=1)
            if bad.any():
                j = int(np.flatnonzero(bad)[0])
                i = rng.start + j
                raise InvalidValueError(
                    f"layer {self.name!r} of domain {self.domain.name!r}: frame {i} "
                    f"({_frame_name(self.domain, i)}) holds "
                    f"{int((~np.isfinite(out[j])).sum())} NaN/inf values (as {dt.name}); "
                    "layers must be finite (use 0 for 'no value')"
                )
        return out

    # -- commit ------------------------------------------------------------------------
    def commit(self, report: Mapping[str, Any] | None = None) -> Domain:
        """Record the layer in the manifest (last) and return a fresh :class:`Domain`.

        ``report`` (JSON) is stored in the sidecar with the checksums, e.g. frames missing
        from an import or per-frame counts."""
        if self.done:
            return self.domain.store.domain(self.domain.name)
        pending = self.pending_shards()
        if pending:
            raise StoreError(
                f"layer {self.name!r} of domain {self.domain.name!r}: cannot commit, shards "
                f"{pending[:10]} ({len(pending)} of {self.n_shards}) are not written yet"
            )
        loc = self.domain.store.location
        check_lease_ours(
            loc,
            lease_parts(self.domain.name, self.name),
            what=f"layer {self.name!r} of domain {self.domain.name!r}",
        )
        checksums: list[str] = []
        for shard in range(self.n_shards):
            part = json.loads(loc.read_bytes(*self._staging, "shards", f"{shard:06d}.json"))
            if part["start"] != len(checksums):
                raise StoreError(
                    f"layer {self.name!r}: staged shard {shard} starts at {part['start']}, "
                    f"expected {len(checksums)}"
                )
            checksums.extend(part["checksums"])
        sidecar = {
            "layer": self.name,
            "domain": self.domain.name,
            "checksums": checksums,
            "report": None if report is None else _jsonable(dict(report)),
        }
        data = (json.dumps(sidecar, indent=1, sort_keys=True) + "\n").encode()
        path = sidecar_path(self.domain.name, self.name)
        loc.write_atomic(data, path)
        p = self.plan
        entry = {
            "dtype": p["dtype"],
            "shape": list(self.shape),
            "codec": p["codec"],
            "attrs": p["attrs"],
            "sidecar": path,
            "sidecar_sha256": sha256_hex(data),
        }
        self.domain.store.update_manifest(self.domain.name, entry, layer=self.name)
        loc.remove(*self._staging)
        _prune_empty(loc, LAYER_STAGING, self.domain.name, self.name.split("/")[0])
        log.info("committed layer %s of domain %s", self.name, self.domain.name)
        self.done = True
        return self.domain.store.domain(self.domain.name)


def _same_plan(entry: Mapping[str, Any], plan: Mapping[str, Any]) -> bool:
    return bool(
        entry.get("dtype") == plan["dtype"]
        and entry.get("codec") == plan["codec"]
        and entry.get("attrs") == plan["attrs"]
        and list(entry.get("shape", []))
        == [
            plan["n_frames"],
            plan["canvas_height"],
            plan["canvas_width"],
        ]
    )


def read_sidecar(domain: Domain, name: str) -> dict[str, Any]:
    """The sidecar of committed layer ``name``, checked against the manifest's sha256."""
    info = domain.layer_info(name)
    try:
        data = domain.store.location.read_bytes(info["sidecar"])
    except FileNotFoundError:
        raise StoreError(
            f"{domain.store.url}: layer {name!r} of domain {domain.name!r}: sidecar "
            f"{info['sidecar']} is missing; rewrite the layer (--overwrite)"
        ) from None
    if sha256_hex(data) != info["sidecar_sha256"]:
        raise StoreError(
            f"{domain.store.url}: layer {name!r} of domain {domain.name!r}: sidecar "
            f"{info['sidecar']} does not match the sha256 in the manifest; the store was "
            "modified outside dstdata"
        )
    out: dict[str, Any] = json.loads(data)
    return out


def incomplete_layers(store: Store) -> list[tuple[str, str, int, int | None]]:
    """Layer writes in progress: ``(domain, layer, shards committed, shards planned)``.

    Staging left by a writer killed between its commit and the removal of its staging is not
    listed: the layer is complete, and the next writer of it removes that staging."""
    loc = store.location
    out: list[tuple[str, str, int, int | None]] = []
    for dom in loc.listdir(LAYER_STAGING):
        committed = store.manifest["domains"].get(dom, {}).get("layers", {})
        for kind in loc.listdir(LAYER_STAGING, dom):
            for leaf in loc.listdir(LAYER_STAGING, dom, kind):
                if f"{kind}/{leaf}" in committed:
                    continue
                parts = (LAYER_STAGING, dom, kind, leaf)
                done = len([n for n in loc.listdir(*parts, "shards") if n.endswith(".json")])
                total: int | None = None
                if loc.exists(*parts, "plan.json"):
                    plan = json.loads(loc.read_bytes(*parts, "plan.json"))
                    total = -(-int(plan["n_frames"]) // int(plan["shard_frames"]))
                out.append((dom, f"{kind}/{leaf}", done, total))
    return out


def sidecar_path(domain: str, layer: str) -> str:
    """Path (relative to the store) of a layer's sidecar: checksums and report."""
    return f"{LAYER_SIDECARS}/{domain}/{layer}.json"


def _frame_name(domain: Domain, index: int) -> str:
    try:
        row = domain.row(index)
        return f"{row['dataset']}/{row['sequence']}/{row['frame_key']}"
    except Exception:  # naming the frame must not hide the real error
        return f"index {index}"


def _prune_empty(loc: Any, *parts: str) -> None:
    """Remove the folder ``parts`` and its parents while they are empty."""
    for depth in range(len(parts), 0, -1):
        if loc.exists(*parts[:depth]) and not loc.listdir(*parts[:depth]):
            loc.remove(*parts[:depth])


def remove_layer(domain: Domain, name: str) -> Domain:
    """Uncommit layer ``name`` (manifest first), then delete its array, sidecar and staging;
    return a fresh :class:`Domain`.  A layer that is not committed but staged is cleaned up;
    an unknown name is a :class:`KeyError`-like :class:`UsageError`."""
    check_layer_name(name)
    store, loc = domain.store, domain.store.location
    staged = loc.exists(LAYER_STAGING, domain.name, *name.split("/"))
    if name not in domain.layers and not staged:
        raise UsageError(
            f"domain {domain.name!r} has no layer {name!r}; it has {list(domain.layers)}"
        )
    staging = (LAYER_STAGING, domain.name, *name.split("/"))
    check_staging_free(loc, *staging)  # another live writer's files are not ours to remove
    if name in domain.layers:
        store.update_manifest(domain.name, None, layer=name)
    loc.remove("arrays.zarr", domain.name, *name.split("/"))
    loc.remove(sidecar_path(domain.name, name))
    clear_staging(loc, *staging)  # a writer replacing the layer keeps its lease
    _prune_empty(loc, LAYER_STAGING, domain.name, name.split("/")[0])
    _prune_empty(loc, LAYER_SIDECARS, domain.name, name.split("/")[0])
    return store.domain(domain.name)


def write_layer(
    domain: Domain,
    name: str,
    dtype: DTypeLike,
    compute: Callable[[range], NDArray[Any]],
    *,
    attrs: Mapping[str, Any],
    overwrite: bool = False,
    progress: Callable[[int], None] | None = None,
    report: Mapping[str, Any] | Callable[[], Mapping[str, Any] | None] | None = None,
) -> Domain:
    """Write layer ``name`` shard by shard: ``compute(range)`` returns the block
    ``(len(range), H, W)`` for those frame indices.  Resumes an interrupted write with the
    same attrs; does nothing when the layer is already committed with them.  ``report`` (or
    a callable returning it, called at commit) is stored with the layer; ``progress`` is
    called with the number of frames written after each shard."""
    writer = domain.layer_writer(name, dtype, attrs=attrs, overwrite=overwrite)
    for shard in writer.pending_shards():
        rng = writer.shard_range(shard)
        writer.write_shard(shard, compute(rng))
        if progress is not None:
            progress(len(rng))
    if writer.done:
        return writer.commit()
    rep = report() if callable(report) else report
    return writer.commit(rep)
