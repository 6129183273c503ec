"""The layer checks behind ``dstdata validate``: each committed layer's manifest entry, Zarr
array (shape ``(N, H, W)``, dtype), sidecar (sha256, one checksum per frame), finite values
of float layers, and with ``deep`` the per-frame checksums.  Every finding names the domain,
the layer (as its field), and where it concerns one frame, the index and the frame id."""

from __future__ import annotations

import json
from typing import Any, Protocol

import numpy as np
import zarr

from dstdata.store import sha256_hex
from dstdata.store.layers import ALLOWED_DTYPE_KINDS, LAYER_NAME, layer_kind
from dstdata.store.reading import shard_file
from dstdata.store.rows import frame_checksum
from dstdata.store.store import MANIFEST, Domain

__all__ = ["FindingSink", "check_layers"]

_REQUIRED = ("dtype", "shape", "codec", "attrs", "sidecar", "sidecar_sha256")


class FindingSink(Protocol):
    """What the checks add findings to (``validate``'s context; see ``Finding``)."""

    def add(
        self,
        check: str,
        index: int | None,
        field: str,
        value: Any,
        expected: str,
        *,
        fix: str = "",
        severity: str = "error",
    ) -> None: ...


def check_layers(ctx: FindingSink, d: Domain, *, deep: bool) -> None:
    """Add a finding to ``ctx`` for each problem of each layer of ``d``."""
    for name in d.layers:
        _check_layer(ctx, d, name, deep=deep)


def _check_layer(ctx: FindingSink, d: Domain, name: str, *, deep: bool) -> None:
    entry = d.entry["layers"][name]
    fix = (
        f"rewrite it (the command that made it, with --overwrite) or remove it (dstdata "
        f"layers remove --domain {d.name} --layer {name})"
    )
    if not LAYER_NAME.match(name):
        ctx.add("layer", None, name, "bad name", "pred/<name>, seg/semantic|instance, masks/<name>")
        return
    missing = [k for k in _REQUIRED if k not in entry]
    if missing:
        ctx.add("layer", None, name, f"manifest entry lacks {missing}", f"keys {list(_REQUIRED)}")
        return
    w, h = d.canvas_size
    want_shape = [len(d), h, w]
    try:
        dt = np.dtype(entry["dtype"])
    except TypeError:
        ctx.add("layer", None, f"{name}.dtype", entry["dtype"], "a numpy dtype name")
        return
    if dt.kind not in ALLOWED_DTYPE_KINDS[layer_kind(name)] or dt.kind == "b":
        ctx.add("layer", None, f"{name}.dtype", dt.name, f"a dtype allowed for {layer_kind(name)}/")
    if list(entry["shape"]) != want_shape:
        ctx.add(
            "layer",
            None,
            f"{name}.shape",
            entry["shape"],
            f"{want_shape} (the domain's N, canvas H, W) in {MANIFEST}",
            fix=fix,
        )
        return
    group = zarr.open_group(d.store.location.zarr_url(), mode="r")
    key = f"{d.name}/{name}"
    if key not in group:
        ctx.add("layer", None, name, "missing", f"a Zarr array at arrays.zarr/{key}", fix=fix)
        return
    arr: Any = group[key]
    if list(arr.shape) != want_shape or arr.dtype != dt:
        ctx.add(
            "layer",
            None,
            name,
            f"{tuple(arr.shape)} {arr.dtype}",
            f"{tuple(want_shape)} {dt.name} as in {MANIFEST}",
            fix=fix,
        )
        return
    sums = _sidecar_checksums(ctx, d, name, entry)
    if dt.kind != "f" and not (deep and sums is not None):
        return
    step = int(d.entry["shard_frames"])
    for lo in range(0, len(d), step):
        block, broken = d.read_block(name, lo, min(lo + step, len(d)))
        for j in range(block.shape[0]):
            i = lo + j
            if i in broken:  # a chunk that does not decode: named, and nothing more to check
                ctx.add(
                    "corrupt",
                    i,
                    name,
                    broken[i],
                    f"a chunk that decodes (shard file {shard_file(d, name, i, arr)})",
                    fix=fix,
                )
                continue
            if dt.kind == "f":
                bad = int((~np.isfinite(block[j])).sum())
                if bad:
                    ctx.add("layer", i, name, f"{bad} NaN/inf pixels", "finite values", fix=fix)
            if deep and sums is not None:
                got = frame_checksum({name: block[j]})
                if got != sums[i]:
                    ctx.add(
                        "layer-checksum",
                        i,
                        name,
                        got[:16] + "…",
                        f"{sums[i][:16]}… recorded at write time (content changed)",
                        fix=fix,
                    )


def _sidecar_checksums(
    ctx: FindingSink, d: Domain, name: str, entry: dict[str, Any]
) -> list[str] | None:
    loc = d.store.location
    path = entry["sidecar"]
    if not loc.exists(path):
        ctx.add("layer", None, f"{name}.sidecar", path, "an existing sidecar file")
        return None
    data = loc.read_bytes(path)
    if sha256_hex(data) != entry["sidecar_sha256"]:
        ctx.add(
            "layer",
            None,
            f"{name}.sidecar_sha256",
            sha256_hex(data)[:16] + "…",
            f"{entry['sidecar_sha256'][:16]}… as recorded in {MANIFEST}",
        )
        return None
    try:
        sums = json.loads(data)["checksums"]
    except (json.JSONDecodeError, KeyError, TypeError):
        ctx.add("layer", None, f"{name}.sidecar", path, "JSON with a checksums list")
        return None
    if not isinstance(sums, list) or len(sums) != len(d):
        ctx.add(
            "layer",
            None,
            f"{name}.checksums",
            f"{len(sums) if isinstance(sums, list) else type(sums).__name__} entries",
            f"{len(d)} (one per frame)",
        )
        return None
    return [str(s) for s in sums]
