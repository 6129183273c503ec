"""FOV adjustment: map a frame onto a canvas camera (the heart of the method).

Source and canvas cameras share the optical centre, so a source pixel ``p_S`` maps to the
canvas pixel ``p_C = K_C · K_S⁻¹ · p_S`` — a per-axis scale and shift (:func:`frame_affine`).
One warp with that affine crops (the source is wider), pads (narrower, or the crop leaves the
image) and resizes, all at once; the adjusted frame's intrinsics are the canvas intrinsics
exactly, by construction.  This is the paper's crop of ``w_T·f_S/f_T`` × ``h_T·f_S/f_T``
around the principal point, then resize (Sec. 3.2 and supplement).

Methods (the paper's ablation, same function):

* ``fov`` — the method: affine ``K_canvas · K_frame⁻¹``; result K = canvas K.
* ``naive-crop`` (ablation A) — centre the source on the canvas and crop/pad to its size, no
  scaling; result K = the source K shifted.
* ``naive-resize`` (ablation B) — scale the source (both axes) so its width equals the
  canvas width, then centre-crop/pad the height; result K = the scaled, shifted source K.

Sampling: RGB bilinear (area pre-filter when shrinking by more than 2×) with reflect padding;
sparse LiDAR depth is re-rasterised (each valid pixel moves to its new position, closest
wins); dense depth, semantic, instance and motion are sampled nearest; depth values never
change (same optical centre, same z) and are never interpolated.  ``valid`` marks canvas
pixels whose source position lies inside the source image ``[-0.5, W-0.5] × [-0.5, H-0.5]``.

Lens distortion: a source frame with a distortion model (:mod:`dstdata.lens`) is undistorted
onto the pinhole result camera in the same single resampling — OpenCV's undistortion map
(``cv2.initUndistortRectifyMap``) with the affine's result K as the new camera matrix, one
``cv2.remap`` for RGB; sparse depth re-rasterised from OpenCV-undistorted pixel positions;
dense depth and labels nearest through the same map.  The result is always pinhole.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from dstdata.camera import affine_between, resize_intrinsics
from dstdata.errors import UsageError
from dstdata.lens import undistort, undistort_map
from dstdata.lidar import pixel_of
from dstdata.types import Frame, Intrinsics

__all__ = ["METHODS", "Adjusted", "adjust_frame", "frame_affine", "valid_mask"]

METHODS = ("fov", "naive-crop", "naive-resize")

#: Shrinking by more than this factor pre-filters RGB with area averaging before the warp.
AREA_SHRINK = 2.0


@dataclass(frozen=True, eq=False)
class Adjusted:
    """An adjusted frame (its intrinsics are the result K), its ``valid`` mask ``(H, W)``
    uint8 (1 = real pixel, 0 = padding) and the 2×3 ``affine`` from source to canvas px."""

    frame: Frame
    valid: NDArray[np.uint8]
    affine: NDArray[np.float64]


def frame_affine(
    k: Intrinsics, canvas: Intrinsics, method: str = "fov"
) -> tuple[NDArray[np.float64], Intrinsics]:
    """The 2×3 map from ``k``'s pixels to canvas pixels under ``method``, and the K of the
    result (the canvas K exactly under ``fov``)."""
    if method == "fov":
        return affine_between(k, canvas), canvas
    if method == "naive-crop":
        s = 1.0
    elif method == "naive-resize":
        s = canvas.width / k.width
    else:
        raise UsageError(f"method {method!r} unknown; expected one of {METHODS}")
    # scale about the pixel-centre convention (u' = s(u + 0.5) − 0.5), then centre on canvas
    tx = (canvas.width - s * k.width) / 2
    ty = (canvas.height - s * k.height) / 2
    a = np.array([[s, 0.0, 0.5 * s - 0.5 + tx], [0.0, s, 0.5 * s - 0.5 + ty]])
    result = Intrinsics(
        fx=s * k.fx,
        fy=s * k.fy,
        cx=s * k.cx + a[0, 2],
        cy=s * k.cy + a[1, 2],
        width=canvas.width,
        height=canvas.height,
    )
    return a, result


def _source_coords(
    a: NDArray[np.float64], width: int, height: int
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Source x for each canvas column and source y for each canvas row (inverse map)."""
    xs = (np.arange(width) - a[0, 2]) / a[0, 0]
    ys = (np.arange(height) - a[1, 2]) / a[1, 1]
    return xs, ys


def valid_mask(
    a: NDArray[np.float64], src: tuple[int, int], dst: tuple[int, int]
) -> NDArray[np.uint8]:
    """``(H_dst, W_dst)`` uint8: 1 where the canvas pixel centre maps inside the source image
    ``src = (W, H)`` (its extent ``[-0.5, W-0.5]``), 0 in padding."""
    xs, ys = _source_coords(a, *dst)
    vx = (xs >= -0.5) & (xs <= src[0] - 0.5)
    vy = (ys >= -0.5) & (ys <= src[1] - 0.5)
    return (vy[:, None] & vx[None, :]).astype(np.uint8)


def _warp_rgb(
    image: NDArray[Any], a: NDArray[np.float64], dst: tuple[int, int]
) -> NDArray[np.uint8]:
    shrink = 1.0 / min(a[0, 0], a[1, 1])
    if shrink > AREA_SHRINK:
        # area-average down to ~2× the target density, then compose the remaining affine
        f = AREA_SHRINK / shrink
        h, w = image.shape[:2]
        w2, h2 = max(1, round(w * f)), max(1, round(h * f))
        image = cv2.resize(image, (w2, h2), interpolation=cv2.INTER_AREA)
        sx, sy = w2 / w, h2 / h
        # source px u maps to resized px sx(u + 0.5) − 0.5; invert that into ``a``
        a = np.array(
            [
                [a[0, 0] / sx, 0.0, a[0, 2] + a[0, 0] * (0.5 / sx - 0.5)],
                [0.0, a[1, 1] / sy, a[1, 2] + a[1, 1] * (0.5 / sy - 0.5)],
            ]
        )
    out = cv2.warpAffine(image, a, dst, flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT_101)
    return np.asarray(out, dtype=np.uint8)


def _nearest(
    plane: NDArray[Any], a: NDArray[np.float64], dst: tuple[int, int], fill: int | float
) -> NDArray[Any]:
    """Nearest sampling: each canvas pixel takes the source pixel whose centre is nearest
    to its inverse-mapped position (``floor(x + 0.5)``); padding gets ``fill``.  The map is
    separable, so rows and columns are gathered one axis at a time."""
    xs, ys = _source_coords(a, *dst)
    h, w = plane.shape[:2]
    ix = np.clip(np.floor(xs + 0.5).astype(np.int64), 0, w - 1)
    iy = np.clip(np.floor(ys + 0.5).astype(np.int64), 0, h - 1)
    out = plane.take(iy, axis=0).take(ix, axis=1)
    out[~((ys >= -0.5) & (ys <= h - 0.5))] = fill
    out[:, ~((xs >= -0.5) & (xs <= w - 0.5))] = fill
    return out


def _rerasterize(
    depth: NDArray[np.float32], a: NDArray[np.float64], dst: tuple[int, int]
) -> NDArray[np.float32]:
    """Move every valid depth pixel to its canvas position; closest point wins."""
    v, u = np.nonzero(depth)
    z = depth[v, u]
    uv = np.stack([a[0, 0] * u + a[0, 2], a[1, 1] * v + a[1, 2]], axis=1)
    col, row = pixel_of(uv).T
    inside = (col >= 0) & (col < dst[0]) & (row >= 0) & (row < dst[1])
    col, row, z = col[inside], row[inside], z[inside]
    out = np.zeros((dst[1], dst[0]), dtype=np.float32)
    order = np.argsort(-z, kind="stable")
    out[row[order], col[order]] = z[order]
    return out


def _warp_rgb_distorted(
    image: NDArray[Any], k: Intrinsics, k_out: Intrinsics
) -> NDArray[np.uint8]:
    """RGB of the distorted camera ``k`` resampled onto the pinhole ``k_out``: one
    ``cv2.remap`` through OpenCV's undistortion map composed with the FOV affine (bilinear,
    reflect padding), after an area pre-filter when shrinking by more than
    :data:`AREA_SHRINK` (the lens coefficients act on normalised coordinates, so the
    pre-shrunk image has the same model with its K resized)."""
    shrink = 1.0 / min(k_out.fx / k.fx, k_out.fy / k.fy)
    if shrink > AREA_SHRINK:
        f = AREA_SHRINK / shrink
        w2, h2 = max(1, round(k.width * f)), max(1, round(k.height * f))
        image = cv2.resize(image, (w2, h2), interpolation=cv2.INTER_AREA)
        k = resize_intrinsics(k, w2, h2)
    map_x, map_y, _ = undistort_map(k, k_out)
    out = cv2.remap(image, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT_101)
    return np.asarray(out, dtype=np.uint8)


def _distorted_plan(
    k: Intrinsics, k_out: Intrinsics
) -> tuple[NDArray[np.float32], NDArray[np.float32], NDArray[np.bool_]]:
    """Where each canvas pixel's ray lies in the distorted source (``map_x, map_y``, px) and
    which canvas pixels are real: the ray is inside the lens model's monotonic range and
    lands inside the source image ``[-0.5, W-0.5] × [-0.5, H-0.5]``."""
    map_x, map_y, inside = undistort_map(k, k_out)
    real = (inside & (map_x >= -0.5) & (map_x <= k.width - 0.5)
            & (map_y >= -0.5) & (map_y <= k.height - 0.5))
    return map_x, map_y, real


def _nearest_map(
    plane: NDArray[Any], map_x: NDArray[np.float32], map_y: NDArray[np.float32],
    real: NDArray[np.bool_], fill: int | float,
) -> NDArray[Any]:
    """Nearest sampling through a per-pixel map: each canvas pixel takes the source pixel
    whose centre is nearest to its mapped position (``floor(x + 0.5)``); padding ``fill``."""
    h, w = plane.shape[:2]
    ix = np.clip(np.floor(map_x.astype(np.float64) + 0.5).astype(np.int64), 0, w - 1)
    iy = np.clip(np.floor(map_y.astype(np.float64) + 0.5).astype(np.int64), 0, h - 1)
    out = plane[iy, ix]
    out[~real] = fill
    return out


def _rerasterize_distorted(
    depth: NDArray[np.float32], k: Intrinsics, k_out: Intrinsics
) -> NDArray[np.float32]:
    """Sparse depth of the distorted camera ``k`` re-rasterised on the pinhole ``k_out``:
    every valid pixel centre is undistorted (OpenCV), mapped by ``k_out`` and z-buffered with
    the project's rounding rule (closest wins) — today's re-rasterisation, from undistorted
    positions.  Depth values (z) are unchanged."""
    v, u = np.nonzero(depth)
    z = depth[v, u]
    n = undistort(k, np.stack([u, v], axis=1).astype(np.float64))
    ok = np.isfinite(n).all(axis=1)
    uv = np.stack([k_out.fx * n[ok, 0] + k_out.cx, k_out.fy * n[ok, 1] + k_out.cy], axis=1)
    col, row = pixel_of(uv).T
    z = z[ok]
    inside = (col >= 0) & (col < k_out.width) & (row >= 0) & (row < k_out.height)
    col, row, z = col[inside], row[inside], z[inside]
    out = np.zeros((k_out.height, k_out.width), dtype=np.float32)
    order = np.argsort(-z, kind="stable")
    out[row[order], col[order]] = z[order]
    return out


def _adjust_distorted(
    frame: Frame, a: NDArray[np.float64], k_out: Intrinsics
) -> Adjusted:
    """:func:`adjust_frame` for a frame whose lens has distortion: undistort onto the
    pinhole ``k_out`` (RGB bilinear, sparse depth re-rasterised from undistorted positions,
    dense depth and labels nearest) in one resampling; the result is pinhole."""
    k = frame.intrinsics
    map_x, map_y, real = _distorted_plan(k, k_out)
    valid = real.astype(np.uint8)
    depth = None
    if frame.depth is not None:
        depth = (
            _rerasterize_distorted(frame.depth, k, k_out)
            if frame.depth_kind == "lidar"
            else _nearest_map(frame.depth, map_x, map_y, real, 0.0)
        )

    def labels(plane: NDArray[Any] | None, fill: int) -> NDArray[Any] | None:
        return None if plane is None else _nearest_map(plane, map_x, map_y, real, fill)

    adjusted = replace(
        frame,
        image=_warp_rgb_distorted(frame.image, k, k_out),
        intrinsics=k_out,
        depth=depth,
        semantic=labels(frame.semantic, 255),
        instance=labels(frame.instance, 0),
        motion=labels(frame.motion, 0),
        extra={**frame.extra, "valid": valid},
    )
    return Adjusted(adjusted, valid, a)


def adjust_frame(frame: Frame, canvas: Intrinsics, *, method: str = "fov") -> Adjusted:
    """Map ``frame`` onto the ``canvas`` camera (size ``canvas.width × canvas.height``).

    Returns the adjusted frame (intrinsics = the result K, ``extra['valid']`` = the mask),
    the valid mask and the affine applied.  Depth values are unchanged; padding is 0 for
    depth, 255 (ignore) for semantic, 0 for instance and motion, reflected for RGB.

    A frame whose lens has distortion is undistorted onto the (pinhole) result camera in the
    same resampling: the affine is then the map from its *undistorted* pixels (same K, no
    distortion) to the canvas, the result is pinhole, and ``valid`` also excludes canvas
    pixels whose rays lie outside the lens model's monotonic range.
    """
    k = frame.intrinsics
    a, k_out = frame_affine(k.pinhole(), canvas.pinhole(), method)
    if not (math.isfinite(a[0, 0]) and a[0, 0] > 0 and a[1, 1] > 0):
        raise UsageError(f"frame {frame.name}: degenerate affine {a.tolist()}")
    if not k.is_pinhole:
        return _adjust_distorted(frame, a, k_out)
    dst = (canvas.width, canvas.height)
    valid = valid_mask(a, (k.width, k.height), dst)
    depth = None
    if frame.depth is not None:
        depth = (
            _rerasterize(frame.depth, a, dst)
            if frame.depth_kind == "lidar"
            else _nearest(frame.depth, a, dst, 0.0)
        )
    adjusted = replace(
        frame,
        image=_warp_rgb(frame.image, a, dst),
        intrinsics=k_out,
        depth=depth,
        semantic=None if frame.semantic is None else _nearest(frame.semantic, a, dst, 255),
        instance=None if frame.instance is None else _nearest(frame.instance, a, dst, 0),
        motion=None if frame.motion is None else _nearest(frame.motion, a, dst, 0),
        extra={**frame.extra, "valid": valid},
    )
    return Adjusted(adjusted, valid, a)
