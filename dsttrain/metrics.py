"""Depth metrics: one implementation of the Eigen / Monodepth2 suite, AbsRel_norm and scale_ratio.

Per image, over the pixels with valid GT (``min_depth < gt < cap``, inside the crop), with
predictions clipped to ``[min_depth, cap]`` after scaling (Monodepth2 ``evaluate_depth.py``):

* ``AbsRel = mean(|gt − pred| / gt)``, ``SqRel = mean((gt − pred)² / gt)``
* ``RMSE = sqrt(mean((gt − pred)²))``, ``RMSE_log = sqrt(mean((ln gt − ln pred)²))``
* ``δ<1.25^k = mean(max(gt/pred, pred/gt) < 1.25^k)`` for k = 1, 2, 3
* ``SILog = 100·sqrt(mean(d²) − mean(d)²)``, ``d = ln pred − ln gt`` (KITTI benchmark)
* ``AbsRel_norm``: AbsRel after per-image median scaling ``α = median(gt) / median(pred)``
  (the scaling is computed before clipping, as in Monodepth2)
* ``scale_ratio = median(pred / gt)`` with the evaluated (scaled, unclipped) prediction

then each is averaged over images (``scale_ratio`` also gets its std over images).  An image
without a valid pixel is left out of every average and listed in ``skipped_images``; packnet-sfm
instead divides by all images, which counts such an image as zero error.

Crops are functions of the image size: :func:`garg_crop` (Garg et al. 2016; what Monodepth2
applies on the ``eigen`` split) and :func:`eigen_crop` (Eigen et al. 2014, as in monodepth and
BTS), both truncating fractions of H and W to int.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Iterable
from dataclasses import asdict, dataclass
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from dstdata.errors import InvalidValueError, ShapeError

__all__ = [
    "CROPS",
    "Crop",
    "DepthMetrics",
    "crop_mask",
    "eigen_crop",
    "evaluate_depth",
    "garg_crop",
    "image_errors",
]

log = logging.getLogger(__name__)

Crop = Literal["garg", "eigen", "none"]
CROPS: tuple[Crop, ...] = ("garg", "eigen", "none")
F64 = NDArray[np.float64]

_ERROR_NAMES = ("abs_rel", "sq_rel", "rmse", "rmse_log", "delta1", "delta2", "delta3", "silog")


def _fraction_crop(height: int, width: int, rows: tuple[float, float],
                   cols: tuple[float, float]) -> tuple[slice, slice]:
    if height <= 0 or width <= 0:
        raise InvalidValueError(f"image size must be positive, got {height}x{width} (HxW)")
    return (slice(int(rows[0] * height), int(rows[1] * height)),
            slice(int(cols[0] * width), int(cols[1] * width)))


def garg_crop(height: int, width: int) -> tuple[slice, slice]:
    """Garg crop ``(rows, cols)`` of an H×W image: rows [0.408·H, 0.992·H), cols [0.036·W, 0.964·W).

    For 375×1242 this is rows 153:371, cols 44:1197 (Monodepth2's hard-coded crop).
    """
    return _fraction_crop(height, width, (0.40810811, 0.99189189), (0.03594771, 0.96405229))


def eigen_crop(height: int, width: int) -> tuple[slice, slice]:
    """Eigen NIPS'14 crop ``(rows, cols)``: rows [0.332·H, 0.914·H), cols [0.036·W, 0.964·W)."""
    return _fraction_crop(height, width, (0.3324324, 0.91351351), (0.0359477, 0.96405229))


def crop_mask(shape: tuple[int, ...], crop: Crop) -> NDArray[np.bool_]:
    """Boolean (H, W) mask of ``crop`` (``"garg"``, ``"eigen"`` or ``"none"``) for ``shape``."""
    if len(shape) != 2:
        raise ShapeError(f"a crop needs an (H, W) image, got shape {shape}", actual=shape,
                         expected="(H, W)")
    if crop == "none":
        return np.ones(shape, dtype=bool)
    if crop not in CROPS:
        raise InvalidValueError(f"crop must be one of {CROPS}, got {crop!r}")
    rows, cols = (garg_crop if crop == "garg" else eigen_crop)(shape[0], shape[1])
    mask = np.zeros(shape, dtype=bool)
    mask[rows, cols] = True
    return mask


def image_errors(gt: ArrayLike, pred: ArrayLike) -> F64:
    """Monodepth2's ``compute_errors`` plus SILog on matched valid pixels.

    Args:
        gt: (N,) GT depth (metres), all valid and positive.
        pred: (N,) prediction, already scaled and clipped, positive.

    Returns:
        (8,) float64: AbsRel, SqRel, RMSE, RMSE_log, δ<1.25, δ<1.25², δ<1.25³, SILog.
    """
    g = np.asarray(gt, dtype=np.float64)
    p = np.asarray(pred, dtype=np.float64)
    thresh = np.maximum(g / p, p / g)
    diff = g - p
    log_diff = np.log(p) - np.log(g)
    silog_sq = max(float(np.mean(log_diff**2) - np.mean(log_diff) ** 2), 0.0)
    return np.array([
        np.mean(np.abs(diff) / g),
        np.mean(diff**2 / g),
        np.sqrt(np.mean(diff**2)),
        np.sqrt(np.mean(log_diff**2)),
        np.mean(thresh < 1.25),
        np.mean(thresh < 1.25**2),
        np.mean(thresh < 1.25**3),
        100.0 * math.sqrt(silog_sq),
    ])


@dataclass(frozen=True)
class DepthMetrics:
    """Metrics averaged over the evaluated images (each first computed per image).

    ``scaling`` is ``"global"`` (predictions multiplied by ``scale``, e.g. G_dscale; 1 for
    metric predictions) or ``"median"`` (per-image median scaling, where AbsRel = AbsRel_norm).
    """

    abs_rel: float
    sq_rel: float
    rmse: float
    rmse_log: float
    delta1: float
    delta2: float
    delta3: float
    silog: float
    abs_rel_norm: float
    scale_ratio: float
    scale_ratio_std: float
    n_images: int
    n_images_evaluated: int
    skipped_images: tuple[int, ...]
    n_pixels: int
    scaling: Literal["global", "median"]
    scale: float
    crop: Crop
    min_depth: float
    cap: float

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict."""
        out = asdict(self)
        out["skipped_images"] = list(self.skipped_images)
        return out


def _image_row(pred: NDArray[Any], gt: NDArray[Any], index: int, *, scale: float,
               median_scaling: bool, crop: Crop, min_depth: float, cap: float) -> F64 | None:
    """[8 errors, AbsRel_norm, scale_ratio, n_pixels] of one image, None if nothing is valid."""
    if pred.shape != gt.shape:
        raise ShapeError(f"image {index}: prediction {pred.shape} and GT {gt.shape} differ; "
                         "resize the prediction to the GT size first",
                         actual=pred.shape, expected=gt.shape)
    with np.errstate(invalid="ignore"):
        valid = (gt > min_depth) & (gt < cap)
    if crop != "none":
        valid &= crop_mask(gt.shape, crop)
    if not valid.any():
        return None
    g = gt[valid].astype(np.float64)
    p = pred[valid].astype(np.float64)
    if not np.all(np.isfinite(p)):
        raise InvalidValueError(f"image {index}: {int((~np.isfinite(p)).sum())} non-finite "
                                "prediction(s) at valid GT pixels")
    median_p = float(np.median(p))
    if median_p <= 0:
        raise InvalidValueError(f"image {index}: median prediction {median_p} is not positive; "
                                "median scaling is undefined")
    alpha = float(np.median(g)) / median_p
    p_eval = p * (alpha if median_scaling else scale)
    row = np.empty(11)
    row[:8] = image_errors(g, np.clip(p_eval, min_depth, cap))
    row[8] = np.mean(np.abs(np.clip(alpha * p, min_depth, cap) - g) / g)
    row[9] = np.median(p_eval / g)
    row[10] = g.size
    return row


def evaluate_depth(
    pred: Iterable[ArrayLike], gt: Iterable[ArrayLike], *, scale: float = 1.0,
    median_scaling: bool = False, crop: Crop = "none", min_depth: float = 1e-3,
    cap: float = 80.0,
) -> DepthMetrics:
    """Evaluate per-image predictions against GT; per image, then averaged over images.

    Args:
        pred: per-image predicted depth maps (H, W), same order and sizes as ``gt``; any
            iterable (streams), a single ndarray is one image.
        gt: GT depth maps (metres), ``0``/NaN = no measurement.
        scale: multiplies every prediction (``G_dscale`` for up-to-scale predictions, 1 for
            metric ones); ignored with ``median_scaling``.
        median_scaling: scale each image by ``median(gt) / median(pred)`` instead.
        crop: ``"garg"``, ``"eigen"`` or ``"none"``, cut from each image's own size.
        min_depth, cap: valid GT range and prediction clip range (metres).

    Raises:
        InvalidValueError: no image has a valid pixel, bad predictions or parameters.
        ShapeError: the two iterables differ in length, or an image pair in shape.
    """
    if not (0 <= min_depth < cap) or not math.isfinite(cap):
        raise InvalidValueError(f"need 0 <= min_depth < cap < inf, got {min_depth}, {cap}")
    if not (math.isfinite(scale) and scale > 0):
        raise InvalidValueError(f"scale must be finite and positive, got {scale}")
    rows: list[F64] = []
    skipped: list[int] = []
    preds = iter([pred] if isinstance(pred, np.ndarray) else pred)
    gts = iter([gt] if isinstance(gt, np.ndarray) else gt)
    for index, g in enumerate(gts):
        p = next(preds, None)
        if p is None:
            raise ShapeError(f"pred holds fewer images than gt (ran out at image {index})")
        row = _image_row(np.asarray(p), np.asarray(g), index, scale=scale,
                         median_scaling=median_scaling, crop=crop, min_depth=min_depth,
                         cap=cap)
        if row is None:
            log.info("image %d has no valid GT pixel: left out of the averages", index)
            skipped.append(index)
        else:
            rows.append(row)
    n_images = len(rows) + len(skipped)
    if next(preds, None) is not None:
        raise ShapeError(f"pred holds more images than gt ({n_images})")
    if not rows:
        raise InvalidValueError(f"none of the {n_images} image(s) has a valid GT pixel "
                                f"({min_depth} < gt < {cap}, crop {crop!r})")
    table = np.stack(rows)
    means = table.mean(axis=0)
    return DepthMetrics(
        **{name: float(means[i]) for i, name in enumerate(_ERROR_NAMES)},
        abs_rel_norm=float(means[8]), scale_ratio=float(means[9]),
        scale_ratio_std=float(table[:, 9].std()), n_images=n_images,
        n_images_evaluated=len(rows), skipped_images=tuple(skipped),
        n_pixels=int(table[:, 10].sum()), scaling="median" if median_scaling else "global",
        scale=1.0 if median_scaling else scale, crop=crop, min_depth=min_depth, cap=cap,
    )
