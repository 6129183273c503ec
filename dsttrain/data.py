"""Training samples streamed from a store domain: temporal triplets with K, GT and masks.

:class:`TripletDataset` is a map-style ``torch.utils.data.Dataset`` over the frames of one
domain that have every temporal neighbour ``offsets`` asks for.  Item ``i`` (see
:meth:`TripletDataset.__getitem__`) is a dict of float32 tensors at ``size = (H, W)``:

=========  =================  ==========================================================
key        shape              meaning
=========  =================  ==========================================================
image      (F, 3, H, W)       RGB in [0, 1], frames in ``offsets`` order (F = len(offsets))
K          (4, 4, 4)          the target's own 4×4 intrinsics at pyramid scales 0..3
inv_K      (4, 4, 4)          their inverses
depth      (1, H, W)          target GT z-depth, metres, 0 = none (``gt`` and depth stored)
valid      (F, 1, H, W)       1 = real pixel, 0 = canvas padding
motion     (1, H, W)          1 = excluded from the losses (``motion_layer``), else zeros
index      int                the target's array index in the domain
domain     str                the domain's name
=========  =================  ==========================================================

Geometry conventions (``docs/architecture.md``): pixel centres at integers, so resizing the
canvas ``W×H`` to ``W'×H'`` gives ``f' = s·f``, ``c' = s·(c + 0.5) − 0.5`` per axis with
``s = W'/W`` (``H'/H``); pyramid scale ``k`` is that rule again with ``s = 2^-k`` (sizes
should be divisible by 8).  A horizontal flip maps ``u → W − 1 − u``, so ``cx' = W − 1 − cx``
at every scale; images, depth, valid and motion are flipped with it.

Resizing (only when ``size`` differs from the canvas): RGB bilinear (``align_corners=False``,
antialiased when shrinking); ``valid`` and ``motion`` nearest (``nearest-exact``: the pixel
whose centre is closest); sparse depth (``depth_kind == "lidar"``) is *re-rasterised*: each
valid pixel centre is moved to its resized position and lands in the nearest pixel, the
closest depth wins (``dstdata.lidar``'s rule), so no value is ever interpolated; dense depth
is sampled nearest like the masks.

Augmentation (``augment=True``, Monodepth2's): with p = 0.5 a colour jitter (brightness,
contrast, saturation factors uniform in [0.8, 1.2], hue shift uniform in [−0.1, 0.1]) whose
one parameter draw is applied to every frame of the triplet, the four operations in a random
order as torchvision's ``ColorJitter`` does (:func:`color_jitter` re-implements its
definitions: blends with black / the frame's mean grey / its greyscale, hue rotation in HSV);
with p = 0.5 a horizontal flip.  The draws for item ``i`` in epoch ``e`` come from
``numpy.random.default_rng([seed, e, index, crc32(domain)])`` (:meth:`augmentation`), so a
resumed run sees identical samples whatever the worker count or order.  The epoch lives in a
shared-memory tensor, so :meth:`set_epoch` reaches persistent DataLoader workers too (call it
before iterating the loader; :class:`~dsttrain.sampler.MixedBatchSampler.set_epoch` does).

Processes: the dataset pickles as ``(store url, domain name)`` plus its frame list; each
worker opens the store on first use and re-opens after a fork (Zarr handles are never
shared across processes), so the ``fork``, ``forkserver`` and ``spawn`` DataLoader contexts
all work, with or without ``persistent_workers``.
"""

from __future__ import annotations

import os
import zlib
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from numpy.typing import NDArray

from dstdata.errors import UsageError
from dstdata.store import Domain, open_store
from dsttrain.sampler import MixedBatchSampler, mixed_dataset

__all__ = [
    "Augmentation",
    "MixedBatchSampler",
    "TripletDataset",
    "color_jitter",
    "intrinsics_pyramid",
    "mixed_dataset",
    "rerasterize_depth",
]

#: Monodepth2's jitter ranges (datasets/mono_dataset.py).
BRIGHTNESS = CONTRAST = SATURATION = 0.2
HUE = 0.1
N_SCALES = 4


# ----------------------------------------------------------------------------- colour jitter


def _grey(img: torch.Tensor) -> torch.Tensor:
    """ITU-R 601 luma (torchvision's ``rgb_to_grayscale``): ``(…, 3, H, W)`` → ``(…, 1, H, W)``."""
    r, g, b = img.unbind(dim=-3)
    return (0.2989 * r + 0.587 * g + 0.114 * b).unsqueeze(-3)


def _blend(img: torch.Tensor, other: torch.Tensor, ratio: float) -> torch.Tensor:
    return (ratio * img + (1.0 - ratio) * other).clamp_(0.0, 1.0)


def _rgb_to_hsv(img: torch.Tensor) -> torch.Tensor:
    r, g, b = img.unbind(dim=-3)
    maxc = img.max(dim=-3).values
    minc = img.min(dim=-3).values
    eqc = maxc == minc
    cr = maxc - minc
    ones = torch.ones_like(maxc)
    s = cr / torch.where(eqc, ones, maxc)
    div = torch.where(eqc, ones, cr)
    rc, gc, bc = (maxc - r) / div, (maxc - g) / div, (maxc - b) / div
    is_r = maxc == r
    is_g = (maxc == g) & ~is_r
    h = torch.where(is_r, bc - gc, torch.where(is_g, 2.0 + rc - bc, 4.0 + gc - rc))
    h = torch.fmod(h / 6.0 + 1.0, 1.0)
    return torch.stack((h, s, maxc), dim=-3)


def _hsv_to_rgb(img: torch.Tensor) -> torch.Tensor:
    h, s, v = img.unbind(dim=-3)
    i = torch.floor(h * 6.0)
    f = h * 6.0 - i
    i = i.to(torch.int64) % 6
    p = (v * (1.0 - s)).clamp(0.0, 1.0)
    q = (v * (1.0 - s * f)).clamp(0.0, 1.0)
    t = (v * (1.0 - s * (1.0 - f))).clamp(0.0, 1.0)
    # sector i: (r, g, b) = table[i]
    table_r = torch.stack((v, q, p, p, t, v), dim=0)
    table_g = torch.stack((t, v, v, q, p, p), dim=0)
    table_b = torch.stack((p, p, t, v, v, q), dim=0)
    idx = i.unsqueeze(0)
    return torch.stack(
        [tab.gather(0, idx).squeeze(0) for tab in (table_r, table_g, table_b)], dim=-3
    )


def color_jitter(
    img: torch.Tensor,
    order: Sequence[int],
    brightness: float,
    contrast: float,
    saturation: float,
    hue: float,
) -> torch.Tensor:
    """torchvision ``ColorJitter``'s operations on float RGB ``(..., 3, H, W)`` in [0, 1].

    ``order`` is a permutation of ``0..3`` = brightness, contrast, saturation, hue (as
    ``ColorJitter.get_params``'s ``fn_idx``).  Brightness blends with black, contrast with the
    mean of the frame's greyscale (one mean per ``(3, H, W)`` image), saturation with its
    greyscale, each ``clamp(f·img + (1 − f)·other, 0, 1)``; hue adds ``hue`` (turns) to H in
    HSV, modulo 1.
    """
    out = img
    for op in order:
        if op == 0:
            out = _blend(out, torch.zeros_like(out), brightness)
        elif op == 1:
            mean = _grey(out).mean(dim=(-3, -2, -1), keepdim=True)
            out = _blend(out, mean, contrast)
        elif op == 2:
            out = _blend(out, _grey(out), saturation)
        elif op == 3:
            hsv = _rgb_to_hsv(out)
            h, s, v = hsv.unbind(dim=-3)
            out = _hsv_to_rgb(torch.stack(((h + hue) % 1.0, s, v), dim=-3))
        else:
            raise UsageError(f"jitter order {list(order)}: expected a permutation of 0..3")
    return out


@dataclass(frozen=True)
class Augmentation:
    """One sample's augmentation draw: ``flip``; ``jitter`` (``None`` when not applied, else
    ``(order, brightness, contrast, saturation, hue)`` for :func:`color_jitter`)."""

    flip: bool
    jitter: tuple[tuple[int, ...], float, float, float, float] | None


# ----------------------------------------------------------------------------- geometry


def intrinsics_pyramid(
    fx: float, fy: float, cx: float, cy: float, n_scales: int = N_SCALES
) -> tuple[torch.Tensor, torch.Tensor]:
    """``K`` and ``inv_K``, float32 ``(n_scales, 4, 4)``: scale ``k`` halves the image ``k``
    times (``f/2^k``, ``(c + 0.5)/2^k − 0.5``); inverses computed in float64."""
    k = np.zeros((n_scales, 4, 4))
    for s in range(n_scales):
        a = 2.0**-s
        k[s] = [
            [a * fx, 0.0, a * (cx + 0.5) - 0.5, 0.0],
            [0.0, a * fy, a * (cy + 0.5) - 0.5, 0.0],
            [0.0, 0.0, 1.0, 0.0],
            [0.0, 0.0, 0.0, 1.0],
        ]
    inv = np.linalg.inv(k)
    return torch.from_numpy(k.astype(np.float32)), torch.from_numpy(inv.astype(np.float32))


def rerasterize_depth(depth: NDArray[np.float32], height: int, width: int) -> NDArray[np.float32]:
    """Sparse depth ``(h, w)`` → ``(height, width)`` without interpolating: each valid pixel
    centre ``(u, v)`` moves to ``(s_x(u + 0.5) − 0.5, s_y(v + 0.5) − 0.5)`` and lands in the
    nearest pixel (``floor(x + 0.5)``); where several land in one pixel the closest wins."""
    h, w = depth.shape
    v, u = np.nonzero(depth > 0)
    z = depth[v, u]
    col = np.floor(width / w * (u + 0.5)).astype(np.int64)  # floor(s(u+0.5) - 0.5 + 0.5)
    row = np.floor(height / h * (v + 0.5)).astype(np.int64)
    out = np.zeros((height, width), dtype=np.float32)
    order = np.argsort(-z, kind="stable")  # farthest first: the closest is written last
    out[row[order], col[order]] = z[order]
    return out


def _resize_nearest(x: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    """``(N, C, h, w)`` → ``(N, C, *size)``, the nearest pixel centre (``nearest-exact``)."""
    return F.interpolate(x, size=size, mode="nearest-exact")


def _resize_rgb(x: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    shrink = size[0] < x.shape[-2] or size[1] < x.shape[-1]
    out = F.interpolate(x, size=size, mode="bilinear", align_corners=False, antialias=shrink)
    return out.clamp_(0.0, 1.0)


# ----------------------------------------------------------------------------- dataset


DomainLike = Domain | tuple[str, str]


class TripletDataset(torch.utils.data.Dataset[dict[str, Any]]):
    """Temporal triplets of one store domain (see the module docstring for the item).

    ``domain``: a :class:`dstdata.Domain` or ``(store_url, name)``; ``split``: keep targets
    whose ``split`` column equals it (neighbours may be of any split); ``offsets``: temporal
    offsets of the frames, ``0`` (the target) among them, others reached by following the
    ``prev``/``next`` chain; ``size``: ``(H, W)`` of the samples (default: the canvas);
    ``augment``: Monodepth2's jitter + flip; ``gt``: include ``depth`` when the domain stores
    depth; ``motion_layer``: the array or layer (``masks/motion``) read with
    ``Domain.read`` whose non-zero pixels become ``motion`` = 1; ``seed``: augmentation seed.

    After construction ``indices`` holds the targets' array indices, ``excluded`` the number
    of frames of the selected split left out for a missing neighbour, and
    ``excluded_by_reason`` ``{"no_prev": …, "no_next": …, "split": …}`` (a frame missing
    both neighbours counts under the first offset, in ``offsets`` order, it fails).
    """

    def __init__(
        self,
        domain: DomainLike,
        *,
        split: str | None = None,
        offsets: Sequence[int] = (-1, 0, 1),
        size: tuple[int, int] | None = None,
        augment: bool = True,
        gt: bool = True,
        motion_layer: str | None = None,
        seed: int = 0,
    ) -> None:
        dom = _open(domain)
        self.url, self.name = dom.store.url, dom.name
        self.offsets = tuple(int(o) for o in offsets)
        if 0 not in self.offsets or len(set(self.offsets)) != len(self.offsets):
            raise UsageError(
                f"offsets {list(offsets)}: expected distinct integers including 0 (the target)"
            )
        self.target_slot = self.offsets.index(0)
        cw, ch = dom.canvas_size
        self.canvas = (ch, cw)
        self.size = self.canvas if size is None else (int(size[0]), int(size[1]))
        if self.size[0] < 1 or self.size[1] < 1:
            raise UsageError(f"size {size}: expected (H, W) with positive integers")
        self.augment, self.seed = bool(augment), int(seed)
        self.has_depth = bool(gt) and "depth" in dom.array_names
        self.has_valid = "valid" in dom.array_names
        self.motion_layer = motion_layer
        if motion_layer is not None:
            known = set(dom.array_names) | set(getattr(dom, "layers", ()) or ())
            if known and motion_layer not in known:
                raise UsageError(
                    f"domain {self.name!r} has no array or layer {motion_layer!r} for "
                    f"motion_layer; it has {sorted(known)}"
                )
        self._crc = zlib.crc32(self.name.encode())

        t = dom.frames
        col = {c: t.column(c).to_numpy() for c in ("prev", "next", "fx", "fy", "cx", "cy",
                                                   "width", "height")}
        self._k = np.stack([col["fx"], col["fy"], col["cx"], col["cy"]], axis=1).astype(float)
        self._wh = np.stack([col["width"], col["height"]], axis=1).astype(np.int64)
        self._sparse = np.array([k == "lidar" for k in t.column("depth_kind").to_pylist()])
        splits = t.column("split").to_pylist()
        prev, nxt = col["prev"].astype(np.int64), col["next"].astype(np.int64)
        reasons: Counter[str] = Counter({"no_prev": 0, "no_next": 0, "split": 0})
        rows: list[list[int]] = []
        for i in range(len(dom)):
            if split is not None and splits[i] != split:
                reasons["split"] += 1
                continue
            chain, missing = self._chain(i, prev, nxt)
            if missing:
                reasons[missing] += 1
            else:
                rows.append(chain)
        if not rows:
            raise UsageError(
                f"domain {self.name!r}: no frame of split {split!r} has neighbours at offsets "
                f"{list(self.offsets)} ({dict(reasons)} excluded); choose another split or "
                "offsets"
            )
        self.frame_ids = np.array(rows, dtype=np.int64)  # (n, F) array indices per sample
        self.indices = self.frame_ids[:, self.target_slot].copy()
        self.excluded_by_reason = dict(reasons)
        self.excluded = reasons["no_prev"] + reasons["no_next"]
        self._epoch = torch.zeros(1, dtype=torch.int64).share_memory_()
        self._domain: Domain | None = dom
        self._pid = os.getpid()

    def _chain(
        self, i: int, prev: NDArray[np.int64], nxt: NDArray[np.int64]
    ) -> tuple[list[int], str | None]:
        out = []
        for o in self.offsets:
            j = i
            for _ in range(abs(o)):
                j = int(prev[j] if o < 0 else nxt[j])
                if j < 0:
                    return [], "no_prev" if o < 0 else "no_next"
            out.append(j)
        return out, None

    # -- processes ----------------------------------------------------------------------
    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        state["_domain"] = None  # reopened lazily in the worker
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self._pid = os.getpid()

    @property
    def domain(self) -> Domain:
        """The domain, opened once per process (re-opened after a fork)."""
        if self._domain is None or self._pid != os.getpid():
            self._domain, self._pid = open_store(self.url).domain(self.name), os.getpid()
        return self._domain

    # -- epoch and augmentation ---------------------------------------------------------
    @property
    def epoch(self) -> int:
        return int(self._epoch[0])

    def set_epoch(self, epoch: int) -> None:
        """Draw augmentations for ``epoch`` (seen by every worker, persistent ones too)."""
        self._epoch[0] = int(epoch)

    def augmentation(self, i: int, epoch: int | None = None) -> Augmentation:
        """Item ``i``'s draw in ``epoch`` (default: the current one); identity when
        ``augment`` is off."""
        if not self.augment:
            return Augmentation(False, None)
        e = self.epoch if epoch is None else int(epoch)
        rng = np.random.default_rng([self.seed, e, int(self.indices[i]), self._crc])
        jitter_on = bool(rng.random() < 0.5)
        flip = bool(rng.random() < 0.5)
        order = tuple(int(x) for x in rng.permutation(4))
        b = float(rng.uniform(1 - BRIGHTNESS, 1 + BRIGHTNESS))
        c = float(rng.uniform(1 - CONTRAST, 1 + CONTRAST))
        s = float(rng.uniform(1 - SATURATION, 1 + SATURATION))
        h = float(rng.uniform(-HUE, HUE))
        return Augmentation(flip, (order, b, c, s, h) if jitter_on else None)

    # -- items --------------------------------------------------------------------------
    def __len__(self) -> int:
        return len(self.indices)

    def intrinsics(self, i: int, *, flip: bool = False) -> tuple[float, float, float, float]:
        """The target's ``(fx, fy, cx, cy)`` at ``size`` (flipped: ``cx' = W − 1 − cx``)."""
        fx, fy, cx, cy = self._k[self.indices[i]]
        (ch, cw), (h, w) = self.canvas, self.size
        sx, sy = w / cw, h / ch
        fx, cx = sx * fx, sx * (cx + 0.5) - 0.5
        fy, cy = sy * fy, sy * (cy + 0.5) - 0.5
        if flip:
            cx = w - 1 - cx
        return float(fx), float(fy), float(cx), float(cy)

    def _valid(self, j: int) -> NDArray[np.uint8]:
        if self.has_valid:
            return np.asarray(self.domain.read("valid", j), dtype=np.uint8)
        ch, cw = self.canvas
        out = np.zeros((ch, cw), dtype=np.uint8)
        w, h = self._wh[j]
        out[:h, :w] = 1
        return out

    def __getitem__(self, i: int) -> dict[str, Any]:
        if not -len(self) <= i < len(self):
            raise IndexError(f"TripletDataset({self.name!r}): item {i} outside [0, {len(self)})")
        i = int(i) % len(self)
        dom, ids, target = self.domain, self.frame_ids[i], int(self.indices[i])
        aug = self.augmentation(i)
        resize = self.size != self.canvas

        rgb = np.stack([dom.read("image", int(j)) for j in ids])  # (F, H, W, 3) uint8
        image = torch.from_numpy(rgb).permute(0, 3, 1, 2).float().div_(255.0)
        valid = torch.from_numpy(np.stack([self._valid(int(j)) for j in ids])[:, None]).float()
        if self.motion_layer is not None:
            m = np.asarray(dom.read(self.motion_layer, target))
            motion = torch.from_numpy((m.reshape(m.shape[0], m.shape[1], -1) > 0).any(-1))
            motion = motion[None, None].float()
        else:
            motion = None
        depth = None
        if self.has_depth:
            d = np.asarray(dom.read("depth", target), dtype=np.float32)
            if resize and self._sparse[target]:
                d = rerasterize_depth(d, *self.size)
            depth = torch.from_numpy(np.ascontiguousarray(d))[None, None]
            if resize and not self._sparse[target]:
                depth = _resize_nearest(depth, self.size)

        if resize:
            image = _resize_rgb(image, self.size)
            valid = _resize_nearest(valid, self.size)
            if motion is not None:
                motion = _resize_nearest(motion, self.size)
        if aug.flip:
            image, valid = image.flip(-1), valid.flip(-1)
            motion = None if motion is None else motion.flip(-1)
            depth = None if depth is None else depth.flip(-1)
        if aug.jitter is not None:
            image = color_jitter(image, *aug.jitter)

        k, inv_k = intrinsics_pyramid(*self.intrinsics(i, flip=aug.flip))
        h, w = self.size
        item: dict[str, Any] = {
            "image": image.contiguous(),
            "K": k,
            "inv_K": inv_k,
            "valid": valid.contiguous(),
            "motion": (torch.zeros(1, h, w) if motion is None else motion[0].contiguous()),
            "index": target,
            "domain": self.name,
        }
        if depth is not None:
            item["depth"] = depth[0].contiguous()
        return item

    def __repr__(self) -> str:
        return (
            f"TripletDataset({self.name!r}, samples={len(self)}, size={self.size}, "
            f"offsets={self.offsets}, excluded={self.excluded_by_reason})"
        )


def _open(domain: DomainLike) -> Domain:
    if isinstance(domain, Domain):
        return domain
    if isinstance(domain, tuple) and len(domain) == 2:
        url, name = domain
        return open_store(url).domain(name)
    raise UsageError(
        f"domain {domain!r}: expected a dstdata Domain or a (store_url, name) tuple"
    )
