"""Pictures of stored frames for a person to look at (``dstdata show``)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from dstdata.errors import UsageError
from dstdata.store import Domain

__all__ = [
    "colorize_depth",
    "depth_range",
    "frame_panels",
    "instance_rgba",
    "layer_panels",
    "save_preview",
    "semantic_rgba",
]

# Cityscapes trainId colours (RGB), 0..18; 255 (ignore) is black.
_CITYSCAPES = np.array(
    [
        (128, 64, 128),
        (244, 35, 232),
        (70, 70, 70),
        (102, 102, 156),
        (190, 153, 153),
        (153, 153, 153),
        (250, 170, 30),
        (220, 220, 0),
        (107, 142, 35),
        (152, 251, 152),
        (70, 130, 180),
        (220, 20, 60),
        (255, 0, 0),
        (0, 0, 142),
        (0, 0, 70),
        (0, 60, 100),
        (0, 80, 100),
        (0, 0, 230),
        (119, 11, 32),
    ],
    dtype=np.uint8,
)


def depth_range(
    depth: NDArray[Any], *, max_m: float | None = None
) -> tuple[float, float] | None:
    """``(near, far)`` in metres that :func:`colorize_depth` maps to the ends of its colour
    map: the smallest valid depth (at least 1 mm) and ``max_m`` or the 99th percentile of
    valid depth; None when no pixel is valid (> 0)."""
    valid = depth > 0
    if not valid.any():
        return None
    far = max_m or float(np.percentile(depth[valid], 99))
    return max(float(depth[valid].min()), 1e-3), far


def colorize_depth(depth: NDArray[np.float32], *, max_m: float | None = None) -> NDArray[np.uint8]:
    """``(H, W, 4)`` RGBA: inverse depth through the turbo map (near = red), alpha 0 where
    depth is invalid (0).  ``max_m`` defaults to the 99th percentile of valid depth."""
    valid = depth > 0
    rgba = np.zeros((*depth.shape, 4), dtype=np.uint8)
    span = depth_range(depth, max_m=max_m)
    if span is None:
        return rgba
    near, far = span
    inv = np.zeros(depth.shape, dtype=np.float64)
    inv[valid] = (1 / np.clip(depth[valid], near, far) - 1 / far) / (1 / near - 1 / far)
    bgr = cv2.applyColorMap((inv * 255).astype(np.uint8), cv2.COLORMAP_TURBO)
    rgba[..., :3] = bgr[..., ::-1]
    rgba[..., 3] = np.where(valid, 255, 0)
    if np.count_nonzero(valid) < 0.3 * valid.size:  # sparse LiDAR: fatten points to be seen
        grown = cv2.dilate(rgba, np.ones((3, 3), np.uint8))
        rgba = np.where(rgba[..., 3:] > 0, rgba, grown)
    return rgba


def _rgba(img: NDArray[Any]) -> NDArray[np.uint8]:
    if img.ndim == 2:
        img = np.repeat(img[:, :, None], 3, axis=2)
    if img.shape[2] == 3:
        img = np.concatenate([img, np.full((*img.shape[:2], 1), 255, np.uint8)], axis=2)
    return img.astype(np.uint8)


def frame_panels(domain: Domain, index: int) -> dict[str, NDArray[np.uint8]]:
    """Named RGBA panels of frame ``index``: rgb, depth and every mask the domain holds."""
    names = domain.array_names
    panels = {"rgb": _rgba(domain.read("image", index))}
    if "depth" in names:
        panels["depth"] = colorize_depth(domain.read("depth", index))
    if "valid" in names:
        panels["valid"] = _rgba(domain.read("valid", index) * 255)
    if "semantic" in names:
        panels["semantic"] = semantic_rgba(domain.read("semantic", index))
    if "instance" in names:
        panels["instance"] = instance_rgba(domain.read("instance", index))
    if "motion" in names:
        panels["motion"] = _rgba(domain.read("motion", index) * 255)
    return panels


def semantic_rgba(sem: NDArray[Any]) -> NDArray[np.uint8]:
    """Cityscapes trainId colours; ids outside 0..18 (255 = ignore) black."""
    sem = sem.astype(np.int64)
    inside = (sem >= 0) & (sem < len(_CITYSCAPES))
    return _rgba(np.where(inside[..., None], _CITYSCAPES[np.clip(sem, 0, 18)], 0))


def instance_rgba(inst: NDArray[Any]) -> NDArray[np.uint8]:
    """A fixed random colour per instance id; 0 (none) black."""
    ids = inst.astype(np.int64)
    rng = np.random.default_rng(0).integers(64, 256, (int(ids.max()) + 1, 3), dtype=np.uint8)
    rng[0] = 0
    return _rgba(rng[np.maximum(ids, 0)])


def layer_panels(domain: Domain, index: int, name: str) -> dict[str, NDArray[np.uint8]]:
    """RGB and layer ``name`` of frame ``index``: float (``pred/``) layers colour-mapped like
    depth with 0 transparent; ``seg/semantic`` in Cityscapes colours, other label layers with
    a palette; ``masks/`` as a red overlay on the RGB image."""
    from dstdata.store.layers import layer_kind

    if name not in domain.layers:
        raise UsageError(
            f"domain {domain.name!r} has no layer {name!r}; it has {list(domain.layers)}"
        )
    rgb = domain.read("image", index)
    values = domain.read(name, index)
    panels = {"rgb": _rgba(rgb)}
    kind = layer_kind(name)
    if kind == "masks":
        on = values > 0
        over = rgb.astype(np.float32)
        over[on] = 0.45 * over[on] + 0.55 * np.array([255.0, 0.0, 0.0])
        panels[name] = _rgba(over.round().astype(np.uint8))
    elif name == "seg/semantic":
        panels[name] = semantic_rgba(values)
    elif kind == "seg" or values.dtype.kind in "iu":
        panels[name] = instance_rgba(values)
    else:
        panels[name] = colorize_depth(values.astype(np.float32))
    return panels


def save_preview(
    domain: Domain, index: int, out: str | Path, *, layer: str | None = None
) -> list[str]:
    """Write the panels of frame ``index`` (or, with ``layer``, the RGB and that layer) as one
    PNG, two per row with their names; return the panel names."""
    panels = frame_panels(domain, index) if layer is None else layer_panels(domain, index, layer)
    h, w = next(iter(panels.values())).shape[:2]
    label = 22
    cells = []
    for name, p in panels.items():
        cell = np.zeros((h + label, w, 4), np.uint8)
        cell[:label, :, 3] = 255
        cv2.putText(cell, name, (4, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255, 255), 1)
        cell[label:] = p
        cells.append(cell)
    if len(cells) % 2:  # an opaque grey filler, so it is not mistaken for a white panel
        filler = np.zeros_like(cells[0])
        filler[..., :3], filler[..., 3] = 64, 255
        cells.append(filler)
    rows = [np.hstack(cells[i : i + 2]) for i in range(0, len(cells), 2)]
    grid = np.vstack(rows)
    row = domain.row(index)
    title = f"{domain.name}[{index}] {row['dataset']}/{row['sequence']}/{row['frame_key']}"
    banner = np.zeros((label, grid.shape[1], 4), np.uint8)
    banner[..., 3] = 255
    cv2.putText(banner, title, (4, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255, 255), 1)
    rgba = np.vstack([banner, grid])
    bgra = rgba[..., [2, 1, 0, 3]]
    ok, png = cv2.imencode(".png", bgra)
    if not ok:  # pragma: no cover - encoding an RGBA uint8 image does not fail
        raise UsageError(f"{out}: the preview could not be encoded as PNG")
    try:
        Path(out).write_bytes(png.tobytes())
    except OSError as exc:  # cv2.imwrite would only return False
        raise UsageError(f"{out}: cannot write the preview PNG ({exc})") from exc
    return list(panels)
