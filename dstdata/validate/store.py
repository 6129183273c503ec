"""Store and intrinsics checks behind ``dstdata validate``.

Every problem becomes a :class:`Finding` naming the domain, the frame index, the dataset's own
frame id, the field, the value found and what was expected.  ``errors`` make validation fail;
``warnings`` (such as ``fx/fy`` far from 1) are reported but do not.
"""

from __future__ import annotations

import json
import logging
import math
from collections.abc import Callable, Iterator, Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import pyarrow as pa
import zarr

from dstdata.errors import DstDataError
from dstdata.lens import monotonic_radii
from dstdata.store import StoreLocation, sha256_hex
from dstdata.store.arrowio import read_parquet
from dstdata.store.layers import incomplete_layers
from dstdata.store.layout import ARRAYS
from dstdata.store.reading import file_problem, fix_text, quiet_zarr, shard_file
from dstdata.store.rows import frame_checksum
from dstdata.store.schema import (
    frames_columns,
    frames_schema,
    parse_format_version,
    validate_manifest,
)
from dstdata.store.store import MANIFEST, Domain, Store
from dstdata.types import DISTORTION_MODELS, Distortion
from dstdata.validate.geometry import check_geometry
from dstdata.validate.layers import check_layers

__all__ = ["Finding", "validate_store"]

log = logging.getLogger(__name__)

FOV_TOL_DEG = 0.01
ASPECT_WARN = 0.05  # |fx/fy − 1| above this is unusual for real cameras
K_CONST_RTOL = 1e-6


@dataclass(frozen=True)
class Finding:
    """One problem: ``severity`` error|warning (or info: a summary, not a problem), ``check``
    (short id), where, what, expected."""

    severity: str
    check: str
    domain: str
    index: int | None
    frame_key: str | None
    field: str
    value: Any
    expected: str
    fix: str = ""

    def __str__(self) -> str:
        where = self.domain or "(store)"
        if self.index is not None:
            where += f"[{self.index}]"
        if self.frame_key:
            where += f" {self.frame_key}"
        text = (
            f"{self.severity.upper():7s} {self.check}: {where} {self.field} = {self.value!r}, "
            f"expected {self.expected}"
        )
        return text + (f" (fix: {self.fix})" if self.fix else "")

    def to_json(self) -> dict[str, Any]:
        d = asdict(self)
        d["value"] = _jsonable(self.value)
        return d


def _jsonable(v: Any) -> Any:
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, float) and not math.isfinite(v):
        return str(v)
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    return v


class _Ctx:
    """Collects findings for one domain; ``frame_key`` names frames the dataset's way."""

    def __init__(self, domain: str, table: pa.Table | None) -> None:
        self.domain = domain
        self.findings: list[Finding] = []
        self.keys: list[str] = []
        if table is not None and {"dataset", "sequence", "frame_key"} <= set(table.column_names):
            self.keys = [
                f"{d}/{s}/{k}"
                for d, s, k in zip(
                    table.column("dataset").to_pylist(),
                    table.column("sequence").to_pylist(),
                    table.column("frame_key").to_pylist(),
                    strict=True,
                )
            ]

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
    ) -> None:
        key = self.keys[index] if index is not None and index < len(self.keys) else None
        self.findings.append(
            Finding(severity, check, self.domain, index, key, field, value, expected, fix)
        )


def validate_store(
    url: str,
    *,
    domain: str | None = None,
    deep: bool = False,
    progress: Callable[[int], None] | None = None,
    geometry: bool = False,
) -> list[Finding]:
    """Check the store at ``url`` (one ``domain`` or all); ``deep`` recomputes checksums;
    ``geometry`` adds the road-plane checks of :mod:`dstdata.validate.geometry` (findings of
    severity ``info`` summarise each domain's median and spread)."""
    loc = StoreLocation.parse(url)
    store_ctx = _Ctx("", None)
    if not loc.exists(MANIFEST):
        store_ctx.add(
            "manifest",
            None,
            MANIFEST,
            "missing",
            "a committed store manifest",
            fix="the store was never committed; recreate it",
        )
        return store_ctx.findings
    try:
        manifest = json.loads(loc.read_bytes(MANIFEST))
        parse_format_version(manifest, f"{url}/{MANIFEST}")
    except (json.JSONDecodeError, DstDataError) as e:
        store_ctx.add("manifest", None, MANIFEST, str(e), "a valid dst.json")
        return store_ctx.findings
    for msg in validate_manifest(manifest):
        store_ctx.add("manifest-schema", None, MANIFEST, msg, "conformance to manifest-v1.json")
    if store_ctx.findings:
        return store_ctx.findings
    store = Store(loc, manifest)
    names = store.domains if domain is None else (domain,)
    out = store_ctx.findings
    for name in store.pending_domains():
        if domain is None or name == domain:
            out.extend(_incomplete(store, name, committed=name in manifest["domains"]))
    for name, layer, done, total in incomplete_layers(store):
        if domain is None or name == domain:
            lctx = _Ctx(name, None)
            lctx.add(
                "layer-incomplete",
                None,
                layer,
                f"{done} of {total} shards committed",
                "a committed layer (the manifest does not list it yet)",
                fix="the layer write was interrupted; rerun the command that writes it",
                severity="warning",
            )
            out.extend(lctx.findings)
    for name in names:
        if name not in manifest["domains"]:
            if name not in store.pending_domains():
                store_ctx.add("domain", None, "domain", name, f"one of {list(store.domains)}")
            continue
        out.extend(
            _validate_domain(store.domain(name), deep=deep, progress=progress, geometry=geometry)
        )
    return out


def _incomplete(store: Store, name: str, *, committed: bool = False) -> list[Finding]:
    ctx = _Ctx(name, None)
    loc = store.location
    if committed:  # a writer killed between the manifest and the removal of its staging
        ctx.add(
            "staging",
            None,
            "staging",
            f"staging/{name} left over",
            "no staging folder for a committed domain",
            severity="warning",
            fix=(
                "the domain is complete; rerun the command that wrote it (it removes the "
                f"leftover) or delete {loc.path('staging', name)}"
            ),
        )
        return ctx.findings
    done = len(loc.listdir("staging", name, "shards"))
    total: Any = "?"
    if loc.exists("staging", name, "plan.json"):
        plan = json.loads(loc.read_bytes("staging", name, "plan.json"))
        total = -(-plan["n_frames"] // plan["shard_frames"])
    ctx.add(
        "incomplete",
        None,
        "shards",
        f"{done} of {total} committed",
        "a committed domain",
        fix=(
            "the write was interrupted or failed (the committed domains are not affected); "
            "rerun the same command to resume it, or drop it with: dstdata domains remove "
            f"{store.url} {name}"
        ),
        severity="warning",
    )
    return ctx.findings


def _validate_domain(
    d: Domain, *, deep: bool, progress: Callable[[int], None] | None, geometry: bool = False
) -> list[Finding]:
    try:
        data = d.store.location.read_bytes(d.entry["table"])
    except FileNotFoundError:
        ctx = _Ctx(d.name, None)
        ctx.add("table", None, "table", d.entry["table"], "an existing frames table")
        return ctx.findings
    try:
        table = read_parquet(data)
    except (pa.ArrowException, OSError, ValueError) as e:
        ctx = _Ctx(d.name, None)
        ctx.add(
            "table",
            None,
            "table",
            f"{d.entry['table']}: {type(e).__name__}: {e}",
            "a Parquet frames table",
            fix=fix_text(d.store.url, d.name),
        )
        return ctx.findings
    ctx = _Ctx(d.name, table)
    if sha256_hex(data) != d.entry["table_sha256"]:
        ctx.add(
            "table",
            None,
            "table_sha256",
            sha256_hex(data)[:16] + "…",
            f"{d.entry['table_sha256'][:16]}… as recorded in {MANIFEST}",
        )
    if not _check_schema(ctx, table):
        return ctx.findings
    cols = {c: table.column(c).to_numpy(zero_copy_only=False) for c in table.column_names}
    n = table.num_rows
    if n != len(d):
        ctx.add("table", None, "rows", n, f"{len(d)} (n_frames in {MANIFEST})")
        return ctx.findings
    bad = np.flatnonzero(cols["index"] != np.arange(n))
    for i in bad[:20]:
        ctx.add("table", int(i), "index", int(cols["index"][i]), f"{i} (the row number)")
    if not _check_arrays(ctx, d):
        return ctx.findings
    _check_intrinsics(ctx, d, cols)
    _check_neighbours(ctx, cols)
    _check_planes(ctx, d, cols, deep=deep, progress=progress)
    check_layers(ctx, d, deep=deep)
    if geometry:
        check_geometry(ctx, d, cols)
    return ctx.findings


def _check_schema(ctx: _Ctx, table: pa.Table) -> bool:
    want = frames_schema()
    optional = {c.name for c in frames_columns() if c.optional}
    ok = True
    for f in want:
        if f.name not in table.column_names:
            if f.name in optional:  # a table written before the column existed
                continue
            ctx.add("schema", None, f.name, "missing", f"column {f.name} of type {f.type}")
            ok = False
        elif not table.schema.field(f.name).type.equals(f.type):
            ctx.add("schema", None, f.name, str(table.schema.field(f.name).type), str(f.type))
            ok = False
        elif not f.nullable and table.column(f.name).null_count:
            ctx.add(
                "schema",
                None,
                f.name,
                f"{table.column(f.name).null_count} nulls",
                "no nulls (column is not nullable)",
            )
            ok = False
    for extra in set(table.column_names) - set(want.names):
        ctx.add(
            "schema",
            None,
            extra,
            "unexpected column",
            "only the columns of frames-v1.json",
            severity="warning",
        )
    return ok


def _check_arrays(ctx: _Ctx, d: Domain) -> bool:
    with quiet_zarr():
        group = zarr.open_group(d.store.location.zarr_url(), mode="r")
    ok = True
    for name, spec in d.entry["arrays"].items():
        key = f"{d.name}/{name}"
        if key not in group:
            ctx.add("arrays", None, name, "missing", f"a Zarr array at arrays.zarr/{key}")
            ok = False
            continue
        with quiet_zarr():
            arr: Any = group[key]
        lay = ARRAYS.get(name)
        if d.holds_files(name):  # one image file (bytes) per frame
            if list(arr.shape) != list(spec["shape"][:1]) or arr.ndim != 1:
                ctx.add("arrays", None, name, f"{tuple(arr.shape)} {arr.dtype}",
                        f"({spec['shape'][0]},) image files (codec {spec['codec']}) as in "
                        f"{MANIFEST}")
                ok = False
            continue
        if list(arr.shape) != list(spec["shape"]) or str(arr.dtype) != spec["dtype"]:
            ctx.add(
                "arrays",
                None,
                name,
                f"{tuple(arr.shape)} {arr.dtype}",
                f"{tuple(spec['shape'])} {spec['dtype']} as in {MANIFEST}",
            )
            ok = False
        elif lay is not None and str(arr.dtype) != lay.dtype.name:
            ctx.add("arrays", None, name, str(arr.dtype), f"{lay.dtype.name} for {name}")
            ok = False
    return ok


def _check_intrinsics(ctx: _Ctx, d: Domain, c: dict[str, np.ndarray]) -> None:
    fx, fy, cx, cy = c["fx"], c["fy"], c["cx"], c["cy"]
    w, h = c["width"].astype(np.float64), c["height"].astype(np.float64)
    cw, ch = d.canvas_size
    for i in np.flatnonzero((w > cw) | (h > ch) | (w < 1) | (h < 1)):
        ctx.add(
            "size",
            int(i),
            "width×height",
            f"{int(w[i])}x{int(h[i])}",
            f"a size within the canvas {cw}x{ch}",
        )
    for name, f in (("fx", fx), ("fy", fy)):
        for i in np.flatnonzero(~(f > 0) | ~np.isfinite(f)):
            ctx.add(
                "intrinsics",
                int(i),
                name,
                float(f[i]),
                "a finite focal length > 0 px",
                fix="re-ingest with the calibration of this frame",
            )
    for name, p, size in (("cx", cx, w), ("cy", cy, h)):
        for i in np.flatnonzero(~((p >= -0.5) & (p <= size - 0.5))):
            ctx.add(
                "intrinsics",
                int(i),
                name,
                float(p[i]),
                f"inside the image [-0.5, {size[i] - 0.5:g}] (pixel centres at integers)",
                fix="check the calibration's image size and principal point",
            )
    with np.errstate(divide="ignore", invalid="ignore"):
        aspect = fx / fy
        fovx = np.degrees(2 * np.arctan(w / (2 * fx)))
        fovy = np.degrees(2 * np.arctan(h / (2 * fy)))
    for i in np.flatnonzero(np.abs(aspect - 1) > ASPECT_WARN):
        ctx.add(
            "intrinsics",
            int(i),
            "fx/fy",
            float(aspect[i]),
            f"within {ASPECT_WARN:.0%} of 1 for square pixels",
            severity="warning",
        )
    for name, stored, calc in (
        ("fov_x_deg", c["fov_x_deg"], fovx),
        ("fov_y_deg", c["fov_y_deg"], fovy),
    ):
        for i in np.flatnonzero(~(np.abs(stored - calc) <= FOV_TOL_DEG)):
            ctx.add(
                "fov",
                int(i),
                name,
                float(stored[i]),
                f"{calc[i]:.4f}° recomputed from K and size (±{FOV_TOL_DEG}°)",
            )
    _check_constant_k(ctx, c)
    _check_distortion(ctx, d, c)
    if d.attrs.get("kind") == "derived" and d.attrs.get("method") == "fov":
        _check_canvas_k(ctx, d, c)


def _check_distortion(ctx: _Ctx, d: Domain, c: dict[str, np.ndarray]) -> None:
    """The lens model of each frame: a known model with its number of finite coefficients,
    whose radial map is monotonic over the whole image (dstdata.lens); derived domains are
    pinhole (``adjust`` undistorts).  Tables without the columns are pinhole."""
    if "distortion_model" not in c:
        return
    models, coeffs = c["distortion_model"], c["distortion"]
    fix = "re-ingest with the calibration of this frame (coefficients in the model's order)"
    for i in range(len(models)):
        model, values = str(models[i]), [float(v) for v in coeffs[i]]
        names = DISTORTION_MODELS.get(model)
        if names is None:
            ctx.add("distortion", i, "distortion_model", model,
                    f"one of {sorted(DISTORTION_MODELS)}", fix=fix)
            continue
        if len(values) != len(names):
            ctx.add("distortion", i, "distortion", values,
                    f"{len(names)} coefficients {list(names)} for model {model}", fix=fix)
            continue
        bad = [f"{n}={v!r}" for n, v in zip(names, values, strict=True) if not math.isfinite(v)]
        if bad:
            ctx.add("distortion", i, "distortion", ", ".join(bad), "finite coefficients",
                    fix=fix)
            continue
        lens = Distortion(model, tuple(values))
        if lens.is_identity:
            continue
        if d.attrs.get("kind") == "derived":
            ctx.add("distortion", i, "distortion_model", model,
                    "none in a derived domain (adjust undistorts onto the pinhole canvas)",
                    fix=f"rerun dstdata adjust for {d.name} with --overwrite")
            continue
        fx, fy, cx, cy = (float(c[n][i]) for n in ("fx", "fy", "cx", "cy"))
        if not (fx > 0 and fy > 0 and math.isfinite(fx + fy + cx + cy)):
            continue  # reported by the K checks
        corner, limit = monotonic_radii(lens, fx, fy, cx, cy, int(c["width"][i]),
                                        int(c["height"][i]))
        if not corner < limit:
            ctx.add("distortion", i, "distortion", lens.as_dict(),
                    f"a radial map monotonic over the whole image: it turns at distorted "
                    f"radius {limit:.4g} but the image corners reach {corner:.4g} "
                    "(normalised)", fix=fix)


def _groups(c: dict[str, np.ndarray]) -> Iterator[np.ndarray]:
    keys = np.char.add(np.char.add(c["sequence"].astype(str), "\0"), c["camera"].astype(str))
    _, inverse = np.unique(keys, return_inverse=True)
    for g in range(int(inverse.max()) + 1 if len(inverse) else 0):
        yield np.flatnonzero(inverse == g)


def _check_constant_k(ctx: _Ctx, c: dict[str, np.ndarray]) -> None:
    k = np.stack([c["fx"], c["fy"], c["cx"], c["cy"]], axis=1)
    for idx in _groups(c):
        ref = np.median(k[idx], axis=0)
        off = np.abs(k[idx] - ref) > K_CONST_RTOL * np.maximum(np.abs(ref), 1.0)
        for j in np.flatnonzero(off.any(axis=1)):
            i = int(idx[j])
            ctx.add(
                "intrinsics-constant",
                i,
                "K",
                k[i].round(6).tolist(),
                f"the sequence/camera's K {ref.round(6).tolist()} (intrinsics should not change "
                "within a sequence)",
                severity="warning",
            )


def _check_canvas_k(ctx: _Ctx, d: Domain, c: dict[str, np.ndarray]) -> None:
    ck = d.attrs.get("canvas_K") or {}
    for name in ("fx", "fy", "cx", "cy"):
        want = ck.get(name)
        if want is None:
            ctx.add("canvas", None, f"canvas_K.{name}", None, "the canvas K in the domain attrs")
            continue
        for i in np.flatnonzero(c[name] != want):
            ctx.add(
                "canvas",
                int(i),
                name,
                float(c[name][i]),
                f"{want!r} exactly (the canvas K of a derived domain under method fov)",
            )


def _check_neighbours(ctx: _Ctx, c: dict[str, np.ndarray]) -> None:
    """prev/next: in range, same sequence and camera, time moving the right way, reciprocal.
    Vectorised; only the frames that fail are looked at one by one."""
    n = len(c["index"])
    seq, cam, ts = c["sequence"], c["camera"], c["timestamp_us"]
    for name, other, later in (("prev", "next", False), ("next", "prev", True)):
        nb, back = c[name].astype(np.int64), c[other].astype(np.int64)
        linked = np.flatnonzero(nb != -1)
        j = nb[linked]
        out_of_range = (j < 0) | (j >= n)
        jj = np.where(out_of_range, 0, j)
        other_seq = (seq[jj] != seq[linked]) | (cam[jj] != cam[linked])
        wrong_time = (ts[jj] <= ts[linked]) if later else (ts[jj] >= ts[linked])
        not_mutual = back[jj] != linked
        bad = out_of_range | other_seq | wrong_time | not_mutual
        for k in np.flatnonzero(bad):
            i, t = int(linked[k]), int(j[k])
            if out_of_range[k]:
                want = f"-1 or an index in [0, {n})"
            elif other_seq[k]:
                want = (
                    f"a frame of sequence {seq[i]!r} camera {cam[i]!r}, got {seq[t]!r}/{cam[t]!r}"
                )
            elif wrong_time[k]:
                want = (
                    f"a {'later' if later else 'earlier'} timestamp than {int(ts[i])} µs, "
                    f"got {int(ts[t])} µs"
                )
            else:
                want = f"a frame whose {other} is {i}"
            ctx.add("neighbours", i, name, t, want)


def _check_planes(
    ctx: _Ctx,
    d: Domain,
    c: dict[str, np.ndarray],
    *,
    deep: bool,
    progress: Callable[[int], None] | None,
) -> None:
    cap = d.attrs.get("depth_cap_m")
    names = d.array_names if deep else tuple(n for n in d.array_names if n == "depth")
    if not names:
        return
    arrays = {n: d.array(n) for n in names}
    step = int(d.entry["shard_frames"])
    for lo in range(0, len(d), step):
        hi = min(lo + step, len(d))
        blocks, broken = _read_blocks(ctx, d, names, lo, hi)
        for j in range(hi - lo):
            i = lo + j
            if i in broken:  # already reported as corrupt; its checksum says nothing more
                continue
            if "depth" in blocks:
                _check_depth(ctx, i, blocks["depth"][j], cap, int(c["depth_valid_count"][i]))
            if deep:
                got = frame_checksum({n: b[j] for n, b in blocks.items()})
                if got != c["checksum"][i]:
                    missing = [
                        p for p in (shard_file(d, n, i, a) for n, a in arrays.items())
                        if not d.store.location.exists(p)
                    ]
                    ctx.add(
                        "checksum",
                        i,
                        "checksum",
                        got[:16] + "…" + (f" (shard file {missing} missing)" if missing else ""),
                        f"{c['checksum'][i][:16]}… recorded at write time (content changed)",
                        fix=fix_text(d.store.url, d.name),
                    )
        if progress is not None:
            progress(hi - lo)


def _read_blocks(
    ctx: _Ctx, d: Domain, names: Sequence[str], lo: int, hi: int
) -> tuple[dict[str, Any], set[int]]:
    """Frames ``lo:hi`` of every array (one shard) as stored — planes, or image files'
    bytes, which is what the checksums cover — and the frames that did not decode.

    A shard that fails as a whole is read again frame by frame, so every bad frame is
    reported once per array (finding ``corrupt``) and the good ones are still checked.  An
    image file must also decode to its frame's size (a stored file is checked by its
    chunk's CRC32C and by the frame checksum; this catches files that were bad when
    written)."""
    blocks: dict[str, Any] = {}
    broken: set[int] = set()
    for name in names:
        blocks[name], bad = d.read_block(name, lo, hi, decode=False)
        if d.holds_files(name):
            for i, data in enumerate(blocks[name], lo):
                # an empty file (deleted shard, chunk never written) is a checksum finding
                problem = None if i in bad or not data else file_problem(d, i, data)
                if problem is not None:
                    bad[i] = problem
        arr = d.array(name)
        for i, error in bad.items():
            broken.add(i)
            ctx.add(
                "corrupt",
                i,
                name,
                error,
                f"a chunk that decodes (shard file {shard_file(d, name, i, arr)})",
                fix=fix_text(d.store.url, d.name),
            )
    return blocks, broken


def _check_depth(ctx: _Ctx, i: int, depth: np.ndarray, cap: float | None, count: int) -> None:
    finite = np.isfinite(depth)
    if not finite.all():
        ctx.add(
            "depth",
            i,
            "depth",
            f"{int((~finite).sum())} NaN/inf pixels",
            "finite values (0 = invalid)",
        )
    neg = int((depth < 0).sum())
    if neg:
        ctx.add(
            "depth",
            i,
            "depth",
            f"{neg} negative pixels (min {float(np.nanmin(depth)):.3g})",
            "values ≥ 0",
        )
    if cap is not None and finite.all() and float(depth.max()) > cap:
        ctx.add("depth", i, "depth", float(depth.max()), f"≤ the domain cap {cap} m")
    valid = int(np.count_nonzero(depth > 0))
    if valid != count:
        ctx.add("depth", i, "depth_valid_count", count, f"{valid} (pixels with depth > 0)")
