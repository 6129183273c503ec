"""Summaries of a store's domains, for ``dstdata info``."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from dstdata.store.store import Store

__all__ = ["DomainSummary", "format_table", "summarize"]


@dataclass(frozen=True)
class DomainSummary:
    """One line of ``dstdata info``: sizes in px, FOV in degrees, coverage as a fraction."""

    name: str
    kind: str
    frames: int
    splits: dict[str, int]
    canvas: str
    fov_x_range: tuple[float, float]
    fov_y_range: tuple[float, float]
    k_median: tuple[float, float, float, float]
    k_distinct: int
    depth_kinds: dict[str, int]
    depth_coverage: float
    bytes_on_disk: int
    layers: dict[str, dict[str, Any]] = field(default_factory=dict)
    """Layer name → ``dtype``, ``shape``, ``codec``, ``attrs`` (the manifest entry)."""


def summarize(store: Store) -> list[DomainSummary]:
    out = []
    for d in store:
        t = d.frames
        col = {c: t.column(c).to_numpy(zero_copy_only=False) for c in t.column_names}
        k = np.stack([col["fx"], col["fy"], col["cx"], col["cy"]], axis=1)
        pixels = (col["width"].astype(np.int64) * col["height"]).sum()
        with_depth = col["depth_kind"] != "none"
        coverage = float(col["depth_valid_count"][with_depth].sum() / max(pixels, 1))
        w, h = d.canvas_size
        out.append(
            DomainSummary(
                name=d.name,
                kind=str(d.attrs.get("kind", "native")),
                frames=len(d),
                splits=_counts(col["split"]),
                canvas=f"{w}x{h}",
                fov_x_range=(float(col["fov_x_deg"].min()), float(col["fov_x_deg"].max())),
                fov_y_range=(float(col["fov_y_deg"].min()), float(col["fov_y_deg"].max())),
                k_median=tuple(float(v) for v in np.median(k, axis=0)),  # type: ignore[arg-type]
                k_distinct=len(np.unique(k, axis=0)),
                depth_kinds=_counts(col["depth_kind"]),
                depth_coverage=coverage,
                bytes_on_disk=store.location.size_on_disk("arrays.zarr", d.name)
                + store.location.size_on_disk("tables", f"{d.name}.parquet"),
                layers={
                    n: {k: d.layer_info(n)[k] for k in ("dtype", "shape", "codec", "attrs")}
                    for n in d.layers
                },
            )
        )
    return out


def _counts(values: np.ndarray) -> dict[str, int]:
    names, counts = np.unique(values.astype(str), return_counts=True)
    return {str(n) or "(none)": int(c) for n, c in zip(names, counts, strict=True)}


def _human(n: int) -> str:
    size = float(n)
    for unit in ("B", "KiB", "MiB", "GiB"):
        if size < 1024 or unit == "GiB":
            return f"{size:.0f} {unit}" if unit == "B" else f"{size:.1f} {unit}"
        size /= 1024
    return f"{size:.1f} TiB"


def format_table(rows: list[DomainSummary]) -> str:
    """A plain-text table, one domain per line."""
    head = [
        "domain",
        "kind",
        "frames",
        "splits",
        "canvas",
        "FOV x°",
        "FOV y°",
        "K median (fx fy cx cy)",
        "K#",
        "depth",
        "coverage",
        "size",
    ]
    lines = [head]
    for r in rows:
        lines.append(
            [
                r.name,
                r.kind,
                str(r.frames),
                " ".join(f"{k}:{v}" for k, v in r.splits.items()),
                r.canvas,
                f"{r.fov_x_range[0]:.2f}-{r.fov_x_range[1]:.2f}",
                f"{r.fov_y_range[0]:.2f}-{r.fov_y_range[1]:.2f}",
                " ".join(f"{v:.1f}" for v in r.k_median),
                str(r.k_distinct),
                " ".join(f"{k}:{v}" for k, v in r.depth_kinds.items()),
                f"{r.depth_coverage:.1%}",
                _human(r.bytes_on_disk),
            ]
        )
    widths = [max(len(row[i]) for row in lines) for i in range(len(head))]
    text = "\n".join(
        "  ".join(c.ljust(w) for c, w in zip(row, widths, strict=True)).rstrip() for row in lines
    )
    layer_lines = [
        f"  {r.name}  {n}  {e['dtype']}  {_attrs_line(e['attrs'])}"
        for r in rows
        for n, e in r.layers.items()
    ]
    return text + ("\n\nlayers:\n" + "\n".join(layer_lines) if layer_lines else "")


def _attrs_line(attrs: dict[str, Any]) -> str:
    """``producer run`` and the first 12 hex digits of a checkpoint's sha256, when given."""
    parts = [str(attrs[k]) for k in ("producer", "run") if attrs.get(k)]
    sha = attrs.get("checkpoint_sha256")
    if sha:
        parts.append(f"sha256 {str(sha)[:12]}")
    return " ".join(parts)
