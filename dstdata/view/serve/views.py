"""What the store browser shows, computed from the public reading API (no HTTP here).

Every function takes an opened :class:`~dstdata.store.Store` or :class:`~dstdata.store.Domain`
and returns JSON-ready dicts or encoded bytes; :mod:`dstdata.view.serve.server` only routes
requests to them.  Nothing here writes: the store is read through ``Store.domains``,
``Domain.frames``, ``Domain.read`` and the manifest entries.

Planes (``plane_png``) are drawn as the page overlays them:

==================================  ======================================================
array or layer                      PNG
==================================  ======================================================
``image``                           RGB exactly as ``Domain.read`` returns it (whole canvas)
``depth``, float ``pred/…``         RGBA, inverse depth through turbo (``colorize_depth``),
                                    invalid (0) transparent
``valid``                           RGBA, padding (0) dark grey, real pixels transparent
``semantic``, ``seg/semantic``      RGBA, Cityscapes trainId colours, ignore (255) transparent
``instance``, ``seg/instance``,     RGBA, one colour per id, 0 transparent
other integer layers
``motion``, ``masks/…``             RGBA, red where non-zero, transparent elsewhere
==================================  ======================================================

Sparse depth (``points_bin``) goes to the page as a compact binary list of the non-zero
pixels, nearest drawn last: little-endian ``uint32 n, float32 near, float32 far``, then
``float32 z[n]`` (metres), ``uint16 u[n]``, ``uint16 v[n]`` (pixel column, row) and
``uint8 rgb[3n]`` (the colour ``colorize_depth`` gives that pixel).
"""

from __future__ import annotations

import hashlib
import json
import math
import struct
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from dstdata.store import Domain, Store
from dstdata.view.preview import colorize_depth, depth_range, instance_rgba, semantic_rgba

__all__ = [
    "THUMB_WIDTH",
    "depth_legend",
    "domain_summary",
    "frame_detail",
    "frames_page",
    "pixel_values",
    "plane_kind",
    "plane_png",
    "plane_version",
    "points_bin",
    "render_plane",
    "store_summary",
    "thumbnail_png",
    "turbo_stops",
]

#: Width of the frame grid's thumbnails in pixels (never enlarged).
THUMB_WIDTH = 192

#: The frames-table columns a grid cell shows.
_GRID_COLUMNS = ("index", "sequence", "frame_key", "split", "camera", "depth_kind")


def _jsonable(value: Any) -> Any:
    """Arrow/numpy values → plain JSON values (NaN and inf → None)."""
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def turbo_stops(n: int = 16) -> list[str]:
    """``n`` ``#rrggbb`` colours of OpenCV's turbo map from 0 (far) to 255 (near), for the
    page's depth legend (the map ``colorize_depth`` applies to normalised inverse depth)."""
    levels = np.linspace(0, 255, n).round().astype(np.uint8).reshape(-1, 1)
    bgr = cv2.applyColorMap(levels, cv2.COLORMAP_TURBO).reshape(-1, 3)
    return [f"#{r:02x}{g:02x}{b:02x}" for b, g, r in bgr.tolist()]


# ----------------------------------------------------------------------------- metadata


def plane_kind(domain: Domain, name: str) -> str:
    """How plane ``name`` of ``domain`` is drawn: ``rgb``, ``depth``, ``valid``, ``semantic``,
    ``labels`` or ``mask`` (see the module docstring)."""
    if name == "image":
        return "rgb"
    if name == "valid":
        return "valid"
    if name in ("semantic", "seg/semantic"):
        return "semantic"
    if name == "motion" or name.startswith("masks/"):
        return "mask"
    if name == "depth":
        return "depth"
    if name in ("instance", "seg/instance") or name.startswith("seg/"):
        return "labels"
    dtype = np.dtype(domain.layer_info(name)["dtype"]) if name in domain.layers else None
    return "depth" if dtype is None or dtype.kind == "f" else "labels"


def plane_version(domain: Domain, name: str) -> str:
    """A short tag that changes whenever plane ``name``'s committed content may change (the
    frames table for arrays, the manifest entry for layers): the HTTP ETag's basis."""
    entry = domain.layer_info(name) if name in domain.layers else {
        "table_sha256": domain.entry.get("table_sha256"),
        "array": domain.entry["arrays"].get(name),
    }
    blob = json.dumps([domain.store.url, domain.name, name, entry], sort_keys=True, default=str)
    return hashlib.sha256(blob.encode()).hexdigest()[:20]


def _intrinsics_summary(domain: Domain) -> dict[str, Any]:
    t = domain.frames
    out: dict[str, Any] = {}
    for c in ("fx", "fy", "cx", "cy", "fov_x_deg", "fov_y_deg", "width", "height"):
        v = t.column(c).to_numpy(zero_copy_only=False).astype(np.float64)
        out[c] = {"median": float(np.median(v)), "min": float(v.min()), "max": float(v.max())}
    k = np.stack([t.column(c).to_numpy(zero_copy_only=False) for c in ("fx", "fy", "cx", "cy")],
                 axis=1)
    out["distinct"] = len(np.unique(k, axis=0))
    return out


def _counts(domain: Domain, column: str) -> dict[str, int]:
    names, counts = np.unique(
        np.asarray(domain.frames.column(column).to_pylist(), dtype=str), return_counts=True)
    return {str(n): int(c) for n, c in zip(names, counts, strict=True)}


def domain_summary(domain: Domain) -> dict[str, Any]:
    """Name, frame count, canvas, attrs, arrays, layers, splits, depth kinds and the
    intrinsics (median, min and max of each frames-table column) of ``domain``."""
    w, h = domain.canvas_size
    return _jsonable({
        "name": domain.name,
        "frames": len(domain),
        "canvas": {"width": w, "height": h},
        "kind": domain.attrs.get("kind", "native"),
        "attrs": domain.attrs,
        "arrays": list(domain.array_names),
        "layers": [
            {"name": n, "dtype": domain.layer_info(n)["dtype"],
             "producer": domain.layer_info(n).get("attrs", {}).get("producer")}
            for n in domain.layers
        ],
        "splits": _counts(domain, "split"),
        "depth_kinds": _counts(domain, "depth_kind"),
        "sequences": len(set(domain.frames.column("sequence").to_pylist())),
        "intrinsics": _intrinsics_summary(domain),
    })


def store_summary(store: Store) -> dict[str, Any]:
    """The store's URL, format version and every committed domain's :func:`domain_summary`."""
    return {
        "url": store.url,
        "format_version": store.manifest.get("format_version"),
        "created_by": store.manifest.get("created_by"),
        "domains": [domain_summary(store.domain(n)) for n in store.domains],
        "turbo": turbo_stops(),
    }


def frames_page(domain: Domain, offset: int, limit: int) -> dict[str, Any]:
    """Rows ``offset .. offset + limit`` of the frames table (the grid's columns) and the
    total."""
    n = len(domain)
    lo = max(0, min(offset, n))
    rows = domain.frames.slice(lo, max(0, min(limit, n - lo))).select(list(_GRID_COLUMNS))
    return {"domain": domain.name, "total": n, "offset": lo,
            "frames": _jsonable(rows.to_pylist())}


def frame_detail(domain: Domain, index: int) -> dict[str, Any]:
    """Frame ``index``'s table row, its planes (arrays and layers, each with how it is drawn)
    and whether its depth is offered as points (``depth_kind == "lidar"``)."""
    row = domain.row(index)  # FrameIndexError outside 0..N-1
    planes = []
    for n in (*domain.array_names, *domain.layers):
        if n == "image":
            continue
        kind = plane_kind(domain, n)
        planes.append({"name": n, "kind": kind, "layer": n in domain.layers,
                       "legend": depth_legend(domain, n, index) if kind == "depth" else None})
    w, h = domain.canvas_size
    return _jsonable({
        "domain": domain.name,
        "index": index,
        "frames": len(domain),
        "name": f"{row['dataset']}/{row['sequence']}/{row['frame_key']}",
        "canvas": {"width": w, "height": h},
        "row": row,
        "planes": planes,
        "points": "depth" in domain.array_names and row.get("depth_kind") == "lidar",
    })


# ----------------------------------------------------------------------------- pictures


def _png(img: NDArray[np.uint8]) -> bytes:
    """RGB ``(H, W, 3)`` or RGBA ``(H, W, 4)`` uint8 → PNG bytes (lossless)."""
    bgr = img[..., [2, 1, 0, 3]] if img.shape[-1] == 4 else img[..., ::-1]
    ok, buf = cv2.imencode(".png", np.ascontiguousarray(bgr), [cv2.IMWRITE_PNG_COMPRESSION, 1])
    if not ok:  # pragma: no cover - encoding a uint8 image does not fail
        raise RuntimeError("PNG encoding failed")
    return buf.tobytes()


def _where(on: NDArray[np.bool_], rgb: tuple[int, int, int], alpha: int) -> NDArray[np.uint8]:
    out = np.zeros((*on.shape, 4), dtype=np.uint8)
    out[on] = (*rgb, alpha)
    return out


def render_plane(domain: Domain, name: str, index: int) -> NDArray[np.uint8]:
    """Plane ``name`` of frame ``index`` as the page draws it: RGB for ``image``, else RGBA
    (see the module docstring)."""
    values = domain.read(name, index)
    kind = plane_kind(domain, name)
    if kind == "rgb":
        return np.ascontiguousarray(values, dtype=np.uint8)
    if values.ndim == 3:  # a multi-channel layer: any channel set counts
        values = values.max(axis=-1)
    if kind == "depth":
        return colorize_depth(values.astype(np.float32))
    if kind == "valid":
        return _where(values == 0, (32, 32, 32), 200)
    if kind == "mask":
        return _where(values > 0, (255, 0, 0), 255)
    if kind == "semantic":
        rgba = semantic_rgba(values)
        rgba[..., 3] = np.where((values >= 0) & (values < 19), 255, 0)
        return rgba
    rgba = instance_rgba(values)
    rgba[..., 3] = np.where(values != 0, 255, 0)
    return rgba


def plane_png(domain: Domain, name: str, index: int) -> bytes:
    """:func:`render_plane` as PNG bytes."""
    return _png(render_plane(domain, name, index))


def thumbnail_png(domain: Domain, index: int, width: int = THUMB_WIDTH) -> bytes:
    """Frame ``index``'s RGB, its real size cropped from the canvas, shrunk to ``width``
    pixels wide (area filter; never enlarged)."""
    row = domain.row(index)
    rgb = domain.read("image", index)[: int(row["height"]), : int(row["width"])]
    h, w = rgb.shape[:2]
    if w > width:
        size = (width, max(1, round(h * width / w)))
        rgb = cv2.resize(rgb, size, interpolation=cv2.INTER_AREA)
    return _png(rgb)


def points_bin(domain: Domain, index: int, name: str = "depth") -> bytes:
    """The non-zero pixels of plane ``name`` at frame ``index`` as the binary list the page
    draws (module docstring), ordered far to near so the nearest return is drawn on top."""
    depth = np.asarray(domain.read(name, index), dtype=np.float32)
    v, u = np.nonzero(depth > 0)
    z = depth[v, u]
    order = np.argsort(-z, kind="stable")
    u, v, z = u[order], v[order], z[order]
    span = depth_range(depth)
    near, far = span if span is not None else (0.0, 0.0)
    rgb = colorize_depth(depth)[v, u, :3] if len(z) else np.zeros((0, 3), np.uint8)
    return b"".join([
        struct.pack("<Iff", len(z), near, far),
        z.astype("<f4").tobytes(),
        u.astype("<u2").tobytes(),
        v.astype("<u2").tobytes(),
        np.ascontiguousarray(rgb, dtype=np.uint8).tobytes(),
    ])


def depth_legend(domain: Domain, name: str, index: int) -> dict[str, float] | None:
    """``{"near", "far"}`` metres that the colours of depth-like plane ``name`` span at frame
    ``index``; None when it has no valid pixel."""
    span = depth_range(np.asarray(domain.read(name, index), dtype=np.float32))
    return None if span is None else {"near": span[0], "far": span[1]}


def pixel_values(domain: Domain, index: int, x: int, y: int) -> dict[str, Any]:
    """Every array and layer of frame ``index`` at canvas pixel column ``x``, row ``y``
    (``image`` as ``[r, g, b]``)."""
    values = {n: domain.read(n, index)[y, x].tolist()
              for n in (*domain.array_names, *domain.layers)}
    return _jsonable({"domain": domain.name, "index": index, "x": x, "y": y, "values": values})
