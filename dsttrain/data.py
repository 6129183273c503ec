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

Resizing (only when ``size`` differs from the canvas): RGB on uint8 by OpenCV, area averaging
when shrinking (antialiased) and bilinear when enlarging, pixel centres aligned; ``valid`` and
``motion`` nearest (``nearest-exact``: the pixel whose centre is closest); sparse depth
(``depth_kind == "lidar"``) is *re-rasterised*: each valid pixel centre is moved to its
resized position and lands in the nearest pixel, the closest depth wins (``dstdata.lidar``'s
rule), so no value is ever interpolated; dense depth
is sampled nearest like the masks.

Augmentation (``augment=True``, Monodepth2's): with p = 0.5 a colour jitter (brightness,
contrast, saturation factors uniform in [0.8, 1.2], hue shift uniform in [−0.1, 0.1]) whose
one parameter draw is applied to every frame of the triplet, the four operations in a random
order as torchvision's ``ColorJitter`` does (:func:`color_jitter` re-implements its
definitions: blends with black / the frame's mean grey / its greyscale, hue rotation in HSV);
with p = 0.5 a horizontal flip.  The draws for item ``i`` in epoch ``e`` come from
``numpy.random.default_rng([seed, e, index, crc32(domain)])`` (:meth:`augmentation`), so a
resumed run sees identical samples whatever the worker count or order (``index`` is the
target's array index, so a frame's draw does not depend on the split filter).  Unlike
Monodepth2, which feeds jittered ``color_aug`` to the networks but computes the losses on the
un-jittered ``color``, ``image`` holds only the augmented frames (the jitter is one draw for
the triplet, so photometric consistency between the frames holds).  The contrast mean is
taken over the whole canvas, padding included.  The epoch lives in a
shared-memory tensor, so :meth:`set_epoch` reaches persistent DataLoader workers too (call it
before iterating the loader; :class:`~dsttrain.sampler.MixedBatchSampler.set_epoch` does).

Reading: the planes of one sample (the frames' RGB, ``valid``, motion, depth) come from one
``Domain.read_batch`` — the store's one read path (straight from the shard files on a local
store or a local cache, one round trip of Zarr's event loop on an object store; damage is a
``CorruptStoreError`` naming the frame).  A domain whose ``image`` keeps JPEG files (codec
``source`` or ``jpeg:Q``) is decoded at a reduced size when the sample size is at most half
the canvas in both axes: libjpeg's DCT scaling at the largest of 1/2, 1/4, 1/8 that keeps
the canvas at least ``size`` and divides it exactly, then the bilinear resize below, so the
K pyramid is the one resizing rule from the canvas either way.  The float conversion, flip
and jitter run frame by frame through one interleaved work plane (``cv2.LUT`` for
``v / 255``, the jitter in place, ``cv2.split`` into the channel-first output), so the item
is built in about three passes over the RGB.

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

import cv2
import numpy as np
import torch
import torch.nn.functional as F
from numpy.typing import NDArray

from dstdata.errors import FrameIndexError, UsageError
from dstdata.store import Domain, open_store
from dstdata.store.rows import row_distortion
from dsttrain.sampler import MixedBatchSampler, mixed_dataset

__all__ = [
    "Augmentation",
    "MixedBatchSampler",
    "TripletDataset",
    "color_jitter",
    "intrinsics_pyramid",
    "mixed_dataset",
    "rerasterize_depth",
    "resize_rgb",
]

#: Monodepth2's jitter ranges (datasets/mono_dataset.py).
BRIGHTNESS = CONTRAST = SATURATION = 0.2
HUE = 0.1
N_SCALES = 4


# ----------------------------------------------------------------------------- colour jitter


_LUMA = np.array([[0.2989, 0.587, 0.114]], dtype=np.float32)  # torchvision's rgb_to_grayscale


_TO_FLOAT = (np.arange(256, dtype=np.float32) / np.float32(255.0)).reshape(256, 1)  # v / 255


def _blend_(img: NDArray[np.float32], other: float, ratio: float) -> None:
    """In place: ``clamp(ratio·img + (1 − ratio)·other, 0, 1)`` for a scalar ``other``."""
    cv2.addWeighted(img, ratio, img, 0.0, (1.0 - ratio) * other, dst=img)
    np.clip(img, 0.0, 1.0, out=img)


def _jitter_one_(img: NDArray[np.float32], order: Sequence[int], factors: Sequence[float]) -> None:
    for op in order:
        f = float(factors[op])
        if op == 0:
            _blend_(img, 0.0, f)
        elif op == 1:  # mean of the greyscale = the luma of the channel means
            means = np.array(cv2.mean(img)[:3])  # per-channel means, double accumulation
            mean = float(_LUMA[0].astype(np.float64) @ means)
            _blend_(img, mean, f)
        elif op == 2:  # f·rgb + (1 − f)·luma(rgb)·[1, 1, 1]: one 3×3 colour matrix
            m = f * np.eye(3) + (1.0 - f) * np.ones((3, 1)) @ _LUMA.astype(np.float64)
            cv2.transform(img, m, dst=img)
            np.clip(img, 0.0, 1.0, out=img)
        elif op == 3:  # H in degrees; OpenCV's HSV→RGB takes H modulo 360 itself
            hsv = cv2.cvtColor(img, cv2.COLOR_RGB2HSV)
            shift = 360.0 * f if f >= 0 else 360.0 * f + 360.0  # H + shift ≥ 0
            cv2.add(hsv, (shift, 0.0, 0.0, 0.0), dst=hsv)
            cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB, dst=img)
        else:
            raise UsageError(f"jitter order {list(order)}: expected a permutation of 0..3")


def color_jitter(
    img: NDArray[Any],
    order: Sequence[int],
    brightness: float,
    contrast: float,
    saturation: float,
    hue: float,
) -> NDArray[np.float32]:
    """torchvision ``ColorJitter``'s operations on float RGB ``(..., H, W, 3)`` in [0, 1]
    (returns a new float32 array; every leading index is one image).

    ``order`` is a permutation of ``0..3`` = brightness, contrast, saturation, hue (as
    ``ColorJitter.get_params``'s ``fn_idx``).  Brightness blends with black, contrast with the
    mean of the image's greyscale (one mean per image), saturation with its greyscale, each
    ``clamp(f·img + (1 − f)·other, 0, 1)``; hue adds ``hue`` turns to H in HSV, modulo 1
    (OpenCV's float HSV, the same definition as torchvision's ``_rgb2hsv``/``_hsv2rgb``).
    """
    if sorted(order) != [0, 1, 2, 3]:
        raise UsageError(f"jitter order {list(order)}: expected a permutation of 0..3")
    out = np.array(img, dtype=np.float32, order="C", copy=True)
    flat = out.reshape(-1, *out.shape[-3:])
    factors = (brightness, contrast, saturation, hue)
    for k in range(flat.shape[0]):
        _jitter_one_(flat[k], order, factors)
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


def resize_rgb(img: NDArray[np.uint8], size: tuple[int, int]) -> NDArray[np.uint8]:
    """``(h, w, 3)`` uint8 RGB → ``size`` ``(W, H)``: area averaging when shrinking in both
    axes (antialiased; an exact box filter at integer factors, as the DCT-reduced decode),
    else bilinear; both with pixel centres aligned (``c' = s·(c + 0.5) − 0.5``).  The samples
    are resized this way, so ``dsttrain.predict`` resizes its inputs with it too."""
    if (img.shape[1], img.shape[0]) == tuple(size):
        return img
    shrink = size[0] <= img.shape[1] and size[1] <= img.shape[0]
    out: NDArray[np.uint8] = np.asarray(cv2.resize(
        img, size, interpolation=cv2.INTER_AREA if shrink else cv2.INTER_LINEAR), np.uint8)
    return out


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
    ``Domain.read`` whose non-zero pixels become ``motion`` = 1; ``seed``: augmentation seed;
    ``exclude_splits``: frames of these splits are never in a sample (not as targets, and a
    target whose neighbour is one counts as missing that neighbour).
    ``reduced_decode``: decode JPEG-file images at a DCT scale when ``size`` is at most half
    the canvas (see the module docstring; False: always full size, then resize).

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
        exclude_splits: Sequence[str] = (),
        reduced_decode: bool = True,
    ) -> None:
        dom = _open(domain)
        self.url, self.name = dom.store.url, dom.name
        # workers read through the same local cache, within the same bound
        self.cache, self.cache_max_bytes = dom.store.cache, dom.store.cache_max_bytes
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
        self.reduced_decode = bool(reduced_decode)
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
        lens = ("distortion_model", "distortion")
        if set(lens) <= set(t.column_names) and set(t.column(lens[0]).to_pylist()) - {"none"} \
                and any(not row_distortion(r).is_identity for r in t.select(lens).to_pylist()):
            # the warps below are pinhole maths
            raise UsageError(f"domain {self.name!r} holds frames with lens distortion; train on "
                             "its undistorted derived domain (dstdata adjust onto a canvas)")
        col = {c: t.column(c).to_numpy() for c in ("prev", "next", "fx", "fy", "cx", "cy",
                                                   "width", "height")}
        self._k = np.stack([col["fx"], col["fy"], col["cx"], col["cy"]], axis=1).astype(float)
        self._wh = np.stack([col["width"], col["height"]], axis=1).astype(np.int64)
        self._sparse = np.array([k == "lidar" for k in t.column("depth_kind").to_pylist()])
        splits = t.column("split").to_pylist()
        prev, nxt = col["prev"].astype(np.int64), col["next"].astype(np.int64)
        if exclude_splits:  # cut the chains at excluded frames: they are never neighbours
            out = np.isin(np.asarray(splits, dtype=object), list(exclude_splits))
            prev = np.where((prev >= 0) & out[np.maximum(prev, 0)], -1, prev)
            nxt = np.where((nxt >= 0) & out[np.maximum(nxt, 0)], -1, nxt)
        reasons: Counter[str] = Counter({"no_prev": 0, "no_next": 0, "split": 0})
        rows: list[list[int]] = []
        for i in range(len(dom)):
            if (split is not None and splits[i] != split) or splits[i] in exclude_splits:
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
            store = open_store(self.url, cache=self.cache,
                               cache_max_bytes=getattr(self, "cache_max_bytes", None))
            self._domain, self._pid = store.domain(self.name), os.getpid()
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

    def _valid_from_size(self, ids: NDArray[np.int64]) -> NDArray[np.uint8]:
        ch, cw = self.canvas
        out = np.zeros((len(ids), ch, cw), dtype=np.uint8)
        for f, j in enumerate(ids):
            w, h = self._wh[j]
            out[f, :h, :w] = 1
        return out

    @staticmethod
    def _image_chw(
        img: NDArray[Any],
        jitter: tuple[tuple[int, ...], float, float, float, float] | None,
        *,
        flip: bool,
    ) -> NDArray[np.float32]:
        """``(F, H, W, 3)`` RGB (uint8, or float in [0, 1]) → ``(F, 3, H, W)`` float32 in
        [0, 1], flipped (``flip``, uint8 input only) and jittered (:func:`color_jitter`'s
        operations) frame by frame through one interleaved scratch plane: uint8 → float by a
        table of ``v / 255`` (the same float32 values as dividing), the jitter in place, then
        ``cv2.split`` straight into the planes of the output (no transposing copy)."""
        n, h, w, _ = img.shape
        out = np.empty((n, 3, h, w), dtype=np.float32)
        scratch = np.empty((h, w, 3), dtype=np.float32)
        for f in range(n):
            src = img[f]
            if src.dtype == np.uint8:
                src = cv2.flip(src, 1) if flip else np.ascontiguousarray(src)
                cv2.LUT(src, _TO_FLOAT, dst=scratch)
            else:
                np.copyto(scratch, src)
            if jitter is not None:
                order, *factors = jitter
                if sorted(order) != [0, 1, 2, 3]:
                    raise UsageError(
                        f"jitter order {list(order)}: expected a permutation of 0..3")
                _jitter_one_(scratch, order, factors)
            cv2.split(scratch, [out[f, 0], out[f, 1], out[f, 2]])
        return out

    def __getitem__(self, i: int) -> dict[str, Any]:
        if not -len(self) <= i < len(self):
            raise FrameIndexError(
                f"TripletDataset({self.name!r}): item {i} outside [0, {len(self)})"
            )
        i = int(i) % len(self)
        ids, target = self.frame_ids[i], int(self.indices[i])
        aug = self.augmentation(i)
        resize = self.size != self.canvas
        h, w = self.size

        requests: dict[str, list[int]] = {"image": ids.tolist()}
        if self.has_valid:
            requests["valid"] = ids.tolist()
        if self.motion_layer is not None:
            requests[self.motion_layer] = [target]
        if self.has_depth:
            requests["depth"] = [target]
        # one batched read; a JPEG-file image decodes at the largest DCT scale that stays
        # at least the training size (the resize below does the rest; K is unchanged: the
        # scale divides the canvas exactly)
        batch = self.domain.read_batch(
            requests, image_min_size=(w, h) if resize and self.reduced_decode else None)
        planes = [batch.planes[n] for n in requests]
        rgb = planes.pop(0)  # (F, H/s, W/s, 3) uint8
        valid_u8 = planes.pop(0) if self.has_valid else self._valid_from_size(ids)
        valid_v = valid_u8[:, None, :, ::-1] if aug.flip and not resize else valid_u8[:, None]
        valid = np.array(valid_v, dtype=np.float32)  # (F, 1, H, W): flip + convert, one pass
        rest = [p[0] for p in planes]
        motion = np.zeros((1, h, w), np.float32)
        if self.motion_layer is not None:
            m = rest.pop(0)
            m = np.any(m > 0, axis=-1) if m.ndim == 3 else m > 0
            motion = m[None].astype(np.float32)
            if resize:
                motion = _resize_nearest(torch.from_numpy(motion)[None], self.size)[0].numpy()
        depth = None
        if self.has_depth:
            d = np.asarray(rest.pop(0), dtype=np.float32)
            if resize and self._sparse[target]:
                d = rerasterize_depth(d, h, w)
            elif resize:
                d = _resize_nearest(torch.from_numpy(d)[None, None], self.size)[0, 0].numpy()
            depth = d[None]

        if resize:  # uint8 frames resized by OpenCV, then the one float pass below
            img = np.stack([resize_rgb(f, (w, h)) for f in rgb])  # (F, h, w, 3) uint8
            valid = _resize_nearest(torch.from_numpy(valid), self.size).numpy()
            if aug.flip:
                valid = valid[..., ::-1]
        else:
            img = rgb
        if aug.flip:
            motion = motion[..., ::-1]
            depth = None if depth is None else depth[..., ::-1]
        image = self._image_chw(img, aug.jitter, flip=aug.flip)

        k, inv_k = intrinsics_pyramid(*self.intrinsics(i, flip=aug.flip))
        item: dict[str, Any] = {
            "image": torch.from_numpy(image),
            "K": k,
            "inv_K": inv_k,
            "valid": torch.from_numpy(np.ascontiguousarray(valid)),
            "motion": torch.from_numpy(np.ascontiguousarray(motion)),
            "index": target,
            "domain": self.name,
        }
        if depth is not None:
            item["depth"] = torch.from_numpy(np.ascontiguousarray(depth))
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
