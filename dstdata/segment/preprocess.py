"""Frame → network input as a card says, and the map back from network planes to the frame.

Pixel centres are at integer coordinates (docs/architecture.md).  A frame ``(h, w)`` resized to
``(h', w')`` and placed at ``(pad_x, pad_y)`` in the network input puts frame pixel ``x`` at
input coordinate ``u = (x + 0.5)·w'/w − 0.5 + pad_x`` (OpenCV's bilinear resize uses the same
half-pixel convention).  A network plane of width ``ow`` spanning an input of width ``W`` puts
``u`` at ``(u + 0.5)·ow/W − 0.5``.  :func:`plane_coords` composes the two; labels go back
**nearest** (:func:`sample_nearest`), probabilities **bilinear** (:func:`sample_bilinear`,
then thresholded by the caller).

``resize`` (card ``input.resize``): ``stretch`` resizes to the card's ``size`` bilinearly;
``letterbox`` keeps the aspect ratio (scale ``min(H/h, W/w)``), resizes bilinearly and pads
with ``pad_value`` centred as Ultralytics does (``round(d − 0.1)`` before, the rest after).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from dstdata.segment.card import Card

__all__ = ["Geometry", "plane_coords", "preprocess", "sample_bilinear", "sample_nearest"]


@dataclass(frozen=True)
class Geometry:
    """Where a frame ``(frame_h, frame_w)`` sits in the network input ``(in_h, in_w)``:
    resized to ``(new_h, new_w)`` with its top-left at ``(pad_y, pad_x)``."""

    frame_h: int
    frame_w: int
    in_h: int
    in_w: int
    new_h: int
    new_w: int
    pad_y: int
    pad_x: int

    def input_coords(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Input coordinates ``(v, u)`` of the frame's pixel rows ``(frame_h,)`` and columns
        ``(frame_w,)``."""
        y = np.arange(self.frame_h, dtype=np.float64)
        x = np.arange(self.frame_w, dtype=np.float64)
        v = (y + 0.5) * self.new_h / self.frame_h - 0.5 + self.pad_y
        u = (x + 0.5) * self.new_w / self.frame_w - 0.5 + self.pad_x
        return v, u


def plane_coords(geom: Geometry, plane_h: int, plane_w: int
                 ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Coordinates ``(rows (frame_h,), cols (frame_w,))`` in a network plane
    ``(plane_h, plane_w)`` spanning the whole input, of the frame's pixel centres."""
    v, u = geom.input_coords()
    return ((v + 0.5) * plane_h / geom.in_h - 0.5, (u + 0.5) * plane_w / geom.in_w - 0.5)


def sample_nearest(plane: NDArray[Any], geom: Geometry) -> NDArray[Any]:
    """``plane`` ``(ph, pw)`` at the frame's size ``(frame_h, frame_w)``, nearest
    (``floor(c + 0.5)``, clamped to the plane)."""
    ph, pw = plane.shape
    r, c = plane_coords(geom, ph, pw)
    ri = np.clip(np.floor(r + 0.5).astype(np.intp), 0, ph - 1)
    ci = np.clip(np.floor(c + 0.5).astype(np.intp), 0, pw - 1)
    out: NDArray[Any] = plane[np.ix_(ri, ci)]
    return out


def sample_bilinear(plane: NDArray[Any], geom: Geometry) -> NDArray[np.float32]:
    """``plane`` ``(ph, pw)`` (float) at the frame's size, bilinear, edges replicated."""
    ph, pw = plane.shape
    r, c = plane_coords(geom, ph, pw)
    map_x = np.broadcast_to(c.astype(np.float32)[None, :], (geom.frame_h, geom.frame_w))
    map_y = np.broadcast_to(r.astype(np.float32)[:, None], (geom.frame_h, geom.frame_w))
    out = cv2.remap(np.ascontiguousarray(plane, dtype=np.float32),
                    np.ascontiguousarray(map_x), np.ascontiguousarray(map_y),
                    interpolation=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    return np.asarray(out, dtype=np.float32).reshape(geom.frame_h, geom.frame_w)


def _place(image: NDArray[np.uint8], card: Card) -> tuple[NDArray[np.uint8], Geometry]:
    h, w = image.shape[:2]
    if card.size is None:
        return image, Geometry(h, w, h, w, h, w, 0, 0)
    H, W = card.size
    if card.resize == "stretch":
        out = image if (h, w) == (H, W) else cv2.resize(image, (W, H),
                                                        interpolation=cv2.INTER_LINEAR)
        return np.asarray(out, dtype=np.uint8), Geometry(h, w, H, W, H, W, 0, 0)
    r = min(H / h, W / w)
    nw, nh = round(w * r), round(h * r)
    resized = image if (nh, nw) == (h, w) else cv2.resize(image, (nw, nh),
                                                          interpolation=cv2.INTER_LINEAR)
    top, left = round((H - nh) / 2 - 0.1), round((W - nw) / 2 - 0.1)
    pad = round(card.pad_value)
    canvas = np.full((H, W, 3), pad, dtype=np.uint8)
    canvas[top:top + nh, left:left + nw] = resized
    return canvas, Geometry(h, w, H, W, nh, nw, top, left)


def preprocess(images: Sequence[NDArray[np.uint8]], card: Card
               ) -> tuple[NDArray[np.float32], list[Geometry]]:
    """RGB uint8 frames ``(h, w, 3)`` → the float batch ``(N, 3, H, W)`` the network sees,
    ``(pixel·scale − mean)/std`` in ``card.color`` order, and each frame's :class:`Geometry`.
    With ``size`` null every frame must have the same size (the caller groups them)."""
    placed = [_place(np.asarray(im, dtype=np.uint8), card) for im in images]
    x = np.stack([p[0] for p in placed]).astype(np.float32)  # (N, H, W, 3) RGB
    if card.color == "BGR":
        x = x[..., ::-1]
    mean = np.asarray(card.mean, np.float32)
    std = np.asarray(card.std, np.float32)
    x = ((x * np.float32(card.scale) - mean) / std).astype(np.float32, copy=False)
    return np.ascontiguousarray(x.transpose(0, 3, 1, 2)), [p[1] for p in placed]
