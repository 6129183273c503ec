"""Network outputs → frame-size trainIds and instance ids, one function per output family.

* ``semantic-logits`` ``(N, C, h, w)`` → argmax over C; ``semantic-labels`` ``(N, h, w)``
  (or ``(N, 1, h, w)``) class indices.  Class index → trainId through the card's ``map``
  (unmapped → 255), then to the frame size **nearest**.
* ``maskrcnn`` (torchvision's Mask R-CNN export, one image per run): ``boxes`` ``(K, 4)``
  x1, y1, x2, y2 in input pixels, ``labels`` ``(K,)``, ``scores`` ``(K,)``, ``masks``
  ``(K, 1, H, W)`` probabilities at the input size (already pasted into the image).
* ``yolo-seg`` (Ultralytics' export): ``output0`` ``(N, 4 + nc + nm, A)`` — cx, cy, w, h in
  input pixels, nc class scores, nm mask coefficients per anchor — and ``output1``
  ``(N, nm, mh, mw)`` prototypes.  Score = best class score; per-class greedy NMS at
  ``nms_iou``; mask = sigmoid(coefficients · prototypes), sampled at the frame's pixels, kept
  inside the box (input coordinate of the pixel centre in ``[x1, x2) × [y1, y2)``).

Instances keep detections with score ≥ ``score_threshold`` whose class maps to a trainId,
in decreasing score (ties: model order), at most ``max_detections``.  Their masks (bilinear
to the frame, then ``> mask_threshold``) are painted in that order onto pixels still free, so a
later (lower-score) detection never overwrites an earlier one; ids ``1..K`` go to the
detections that keep at least one pixel, in that order (0 = none).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from dstdata.segment.card import IGNORE, Card
from dstdata.segment.preprocess import Geometry, sample_bilinear, sample_nearest

__all__ = [
    "Detections",
    "decode_instances",
    "decode_semantic",
    "nms",
    "paint_instances",
]


@dataclass(frozen=True)
class Detections:
    """Kept detections of one image, best first: ``boxes`` ``(K, 4)`` xyxy in input pixels,
    ``classes`` ``(K,)`` class indices, ``scores`` ``(K,)``, ``masks`` ``(K, mh, mw)``
    probabilities over the whole input plane, ``crop`` whether to keep masks inside boxes."""

    boxes: NDArray[np.float64]
    classes: NDArray[np.int64]
    scores: NDArray[np.float64]
    masks: NDArray[np.float32]
    crop: bool

    def __len__(self) -> int:
        return len(self.scores)


def _lut(card: Card) -> NDArray[np.uint8]:
    return np.asarray(card.train_ids, dtype=np.uint8)


def _check_class_range(card: Card, cls: NDArray[Any], what: str) -> None:
    if cls.size and (int(cls.min()) < 0 or int(cls.max()) >= card.n_classes):
        raise card.error("/classes", f"the model's {what} holds class index "
                         f"{int(cls.max()) if int(cls.max()) >= card.n_classes else int(cls.min())}"
                         f" but the card lists {card.n_classes} classes (0..{card.n_classes - 1});"
                         " the card is for another model")


def decode_semantic(card: Card, outputs: list[NDArray[Any]], geoms: list[Geometry]
                    ) -> list[NDArray[np.uint8]]:
    """Per image, trainIds ``(frame_h, frame_w)`` uint8 (255 = ignore)."""
    out = np.asarray(outputs[0])
    if card.family == "semantic-logits":
        if out.ndim != 4 or out.shape[1] != card.n_classes or out.shape[0] != len(geoms):
            raise card.error("/output/names/0", f"logits of shape {out.shape}, expected "
                             f"({len(geoms)}, {card.n_classes}, h, w)")
        cls = np.argmax(out, axis=1)
    else:
        if out.ndim == 4 and out.shape[1] == 1:  # (N, 1, h, w), as mmdeploy exports
            out = out[:, 0]
        if out.ndim != 3 or out.shape[0] != len(geoms):
            raise card.error("/output/names/0", f"labels of shape {out.shape}, expected "
                             f"({len(geoms)}, h, w)")
        cls = out.astype(np.int64)
        _check_class_range(card, cls, f"labels output {card.outputs[0]!r}")
    lut = _lut(card)
    return [sample_nearest(lut[cls[i]], g) for i, g in enumerate(geoms)]


def nms(boxes: NDArray[Any], scores: NDArray[Any], iou: float) -> NDArray[np.intp]:
    """Greedy non-maximum suppression: indices of the kept boxes ``(K, 4)`` xyxy, by
    decreasing score (ties: lower index first); a box is dropped when its IoU with a kept
    one exceeds ``iou``."""
    boxes = np.asarray(boxes, np.float64)
    order = np.argsort(-np.asarray(scores, np.float64), kind="stable")
    area = np.clip(boxes[:, 2] - boxes[:, 0], 0, None) * np.clip(boxes[:, 3] - boxes[:, 1], 0,
                                                                 None)
    keep: list[int] = []
    while order.size:
        i = int(order[0])
        keep.append(i)
        rest = order[1:]
        xx1 = np.maximum(boxes[i, 0], boxes[rest, 0])
        yy1 = np.maximum(boxes[i, 1], boxes[rest, 1])
        xx2 = np.minimum(boxes[i, 2], boxes[rest, 2])
        yy2 = np.minimum(boxes[i, 3], boxes[rest, 3])
        inter = np.clip(xx2 - xx1, 0, None) * np.clip(yy2 - yy1, 0, None)
        union = area[i] + area[rest] - inter
        ratio = np.divide(inter, union, out=np.zeros_like(inter), where=union > 0)
        order = rest[ratio <= iou]
    return np.asarray(keep, dtype=np.intp)


def _select(card: Card, scores: NDArray[Any], classes: NDArray[Any]) -> NDArray[np.intp]:
    """Indices with score ≥ threshold and a mapped class, best first (stable)."""
    lut = _lut(card)
    ok = (scores >= card.score_threshold) & (lut[classes] != IGNORE)
    idx = np.flatnonzero(ok)
    return idx[np.argsort(-scores[idx], kind="stable")]


def _maskrcnn(card: Card, outputs: list[NDArray[Any]]) -> Detections:
    boxes, labels, scores, masks = (np.asarray(o) for o in outputs)
    k = len(scores)
    if boxes.shape != (k, 4) or labels.shape != (k,) or masks.ndim != 4 or len(masks) != k:
        raise card.error("/output/names", f"maskrcnn outputs of shapes boxes {boxes.shape}, "
                         f"labels {labels.shape}, scores {scores.shape}, masks {masks.shape}; "
                         "expected (K, 4), (K,), (K,), (K, 1, H, W)")
    labels = labels.astype(np.int64)
    _check_class_range(card, labels, f"labels output {card.outputs[1]!r}")
    idx = _select(card, scores.astype(np.float64), labels)[: card.max_detections]
    return Detections(boxes[idx].astype(np.float64), labels[idx],
                      scores[idx].astype(np.float64),
                      masks[idx, 0].astype(np.float32), crop=False)


def _yolo(card: Card, pred: NDArray[Any], protos: NDArray[Any]) -> Detections:
    nm = protos.shape[0]
    nc = pred.shape[0] - 4 - nm
    if nc != card.n_classes:
        raise card.error("/classes", f"{card.n_classes} classes but the model's "
                         f"{card.outputs[0]!r} has {pred.shape[0]} rows = 4 + {nc} classes + "
                         f"{nm} mask coefficients")
    p = pred.T.astype(np.float64)  # (A, 4 + nc + nm)
    cls_scores = p[:, 4:4 + nc]
    classes = np.argmax(cls_scores, axis=1).astype(np.int64) if nc else np.zeros(len(p), np.int64)
    scores = cls_scores[np.arange(len(p)), classes]
    idx = _select(card, scores, classes)
    cx, cy, w, h = p[idx, 0], p[idx, 1], p[idx, 2], p[idx, 3]
    boxes = np.stack([cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2], axis=1)
    # per-class NMS: shift each class's boxes apart so boxes of different classes never overlap
    shift = (classes[idx] * (4.0 * (np.abs(boxes).max() + 1.0) if len(idx) else 0.0))[:, None]
    kept = nms(boxes + shift, scores[idx], card.nms_iou)[: card.max_detections]
    sel = idx[kept]
    coeffs = p[sel, 4 + nc:]
    logits = coeffs @ protos.reshape(nm, -1).astype(np.float64)
    masks = (1.0 / (1.0 + np.exp(-logits))).reshape(len(sel), *protos.shape[1:])
    return Detections(boxes[kept], classes[sel], scores[sel], masks.astype(np.float32),
                      crop=True)


def decode_instances(card: Card, outputs: list[NDArray[Any]], n_images: int) -> list[Detections]:
    """Per image, its kept :class:`Detections` (maskrcnn: one image per run)."""
    if card.family == "maskrcnn":
        if n_images != 1:
            raise card.error("/input/layout", "maskrcnn runs one image at a time (layout CHW)")
        return [_maskrcnn(card, outputs)]
    pred, protos = (np.asarray(o) for o in outputs)
    if pred.ndim != 3 or protos.ndim != 4 or len(pred) != n_images or len(protos) != n_images:
        raise card.error("/output/names", f"yolo-seg outputs of shapes {pred.shape} and "
                         f"{protos.shape}; expected ({n_images}, 4 + nc + nm, A) and "
                         f"({n_images}, nm, mh, mw)")
    return [_yolo(card, pred[i], protos[i]) for i in range(n_images)]


def paint_instances(card: Card, dets: Detections, geom: Geometry,
                    allowed: NDArray[np.bool_] | None = None
                    ) -> tuple[NDArray[np.uint16], list[int]]:
    """Instance ids ``(frame_h, frame_w)`` uint16 and the trainId of each id ``1..K``;
    pixels outside ``allowed`` (e.g. the frame's valid mask) stay 0."""
    ids = np.zeros((geom.frame_h, geom.frame_w), np.uint16)
    free = np.ones_like(ids, bool) if allowed is None else np.asarray(allowed, bool).copy()
    lut = _lut(card)
    train_ids: list[int] = []
    if len(dets) and dets.crop:
        v, u = geom.input_coords()
    for j in range(len(dets)):
        m = sample_bilinear(dets.masks[j], geom) > card.mask_threshold
        if dets.crop:
            x1, y1, x2, y2 = dets.boxes[j]
            m &= ((v >= y1) & (v < y2))[:, None] & ((u >= x1) & (u < x2))[None, :]
        m &= free
        if m.any():
            if len(train_ids) >= np.iinfo(np.uint16).max:
                break
            train_ids.append(int(lut[dets.classes[j]]))
            ids[m] = len(train_ids)
            free &= ~m
    return ids, train_ids
