"""Point clouds → sparse z-depth images (z-buffer), and frame compositions for LiDAR.

Pixel rounding rule (documented, used by every reader): pixel centres sit at integer
coordinates, so a point projecting to sub-pixel ``(u, v)`` lands in pixel
``(col, row) = (floor(u + 0.5), floor(v + 0.5))`` — the nearest pixel centre, halves rounded
up.  Points with camera ``z ≤ min_depth_m`` or outside the image are dropped, and when several
points land in one pixel the closest (smallest z) wins.  This differs on purpose from
monodepth2's ``round(u) − 1`` (a one-pixel shift kept "to match MATLAB") and from DGP's
truncation with last-write-wins.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from dstdata.camera import project
from dstdata.errors import ShapeError
from dstdata.types import Intrinsics, Pose

__all__ = ["pixel_of", "points_to_camera", "rasterize_depth", "zbuffer"]


def pixel_of(uv: NDArray[np.float64]) -> NDArray[np.int64]:
    """Nearest pixel ``(col, row)`` of ``(N, 2)`` sub-pixel positions: ``floor(x + 0.5)``."""
    return np.floor(uv + 0.5).astype(np.int64)


def points_to_camera(points: ArrayLike, camera_T_sensor: Pose) -> NDArray[np.float64]:
    """``(N, ≥3)`` sensor-frame points (extra columns such as intensity ignored) → ``(N, 3)``
    camera-frame points (metres)."""
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] < 3:
        raise ShapeError(f"points have shape {p.shape}, expected (N, ≥3)", actual=p.shape)
    return camera_T_sensor.apply(p[:, :3])


def rasterize_depth(
    points_cam: ArrayLike, k: Intrinsics, *, min_depth_m: float = 1e-3
) -> NDArray[np.float32]:
    """Sparse depth ``(H, W)`` float32 metres (0 = no return) from ``(N, 3)`` camera-frame
    points, with the module's rounding rule and a z-buffer (closest point wins)."""
    p = np.asarray(points_cam, dtype=np.float64)
    depth = np.zeros((k.height, k.width), dtype=np.float32)
    if p.size == 0:
        return depth
    keep = p[:, 2] > min_depth_m
    p = p[keep]
    uv, z = project(k, p)
    seen = np.isfinite(uv).all(axis=1)  # a distorted lens drops points it would fold back
    uv, z = uv[seen], z[seen]
    col, row = pixel_of(uv).T
    return zbuffer(col, row, z, k.width, k.height)


def zbuffer(col: ArrayLike, row: ArrayLike, z: ArrayLike, width: int,
            height: int) -> NDArray[np.float32]:
    """Sparse depth ``(height, width)`` float32 from points already assigned to pixels
    ``col, row`` (N,) int with depths ``z`` (N,) metres: pixels outside the image are dropped,
    the closest point of each pixel wins, 0 = no point."""
    c, r = np.asarray(col, dtype=np.int64), np.asarray(row, dtype=np.int64)
    zz = np.asarray(z, dtype=np.float64)
    depth = np.zeros((height, width), dtype=np.float32)
    inside = (c >= 0) & (c < width) & (r >= 0) & (r < height)
    c, r, zz = c[inside], r[inside], zz[inside]
    # Write farthest first so the closest point of each pixel is written last and wins.
    order = np.argsort(-zz, kind="stable")
    depth[r[order], c[order]] = zz[order].astype(np.float32)
    return depth
