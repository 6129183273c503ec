"""Geometric checks of stored depth against stored intrinsics: the road plane.

Pure functions on arrays (no store access; :mod:`dstdata.validate` drives them per domain).

Back-projecting the road pixels of a frame (semantic road where the domain has labels, else the
lower image region) with its ``K`` and its z-depth gives 3-D points in the camera frame
(OpenCV: x right, y down, z forward, metres).  A plane fitted to them by RANSAC (seeded) and
least squares gives

* the **camera height** above the road (the plane's distance from the optical centre), to be
  compared with the frame's declared ``camera_height_m``;
* the **pitch** (optical axis below the road plane, degrees, positive = looking down) and
  **roll**;
* with the frame's pose and its temporal neighbour's, the angle between the road plane and the
  camera's **direction of travel** (a car drives on its road: ≈ 0°).

Why two witnesses: depth from an independent sensor (LiDAR projected with the true K) read
back with a wrong ``K'`` gives the points ``P' = K'⁻¹·K·P`` — a *linear* map, so the road stays
a plane and no amount of internal consistency (left vs right half, near vs far rows) can see
it.  Only metric references can: the declared mount height (``fy`` off by ``s`` scales the
height by ``≈ 1/s``; a ``K`` from an image twice the size halves it) and the ego motion from the
poses (a principal point from another resolution tilts the fitted plane by
``atan((cy' − cy)/fy')`` against the direction of travel).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from dstdata.camera import backproject
from dstdata.types import Intrinsics

__all__ = [
    "ROAD_TRAIN_ID",
    "RoadPlane",
    "diagnose_height_ratio",
    "estimate_road_plane",
    "fit_plane",
    "ransac_plane",
    "road_points",
    "travel_angle_deg",
]

#: Cityscapes trainId of ``road``.
ROAD_TRAIN_ID = 0


@dataclass(frozen=True)
class RoadPlane:
    """A road plane in the camera frame: points ``P`` on it satisfy ``normal · P = height_m``.

    ``normal`` (3,) is the unit normal pointing *down* (from the camera to the road, camera y is
    down), ``height_m`` the camera's distance to the plane (metres, > 0), ``pitch_deg`` the
    optical axis's angle below the plane (positive = looking down), ``roll_deg`` the rotation of
    the image's down axis about the optical axis away from the plane normal (positive = the
    normal has a +x component), ``inliers`` the number of points within the RANSAC threshold
    of it, ``rms_m`` the RMS distance of the inliers to the plane (metres).
    """

    normal: NDArray[np.float64]
    height_m: float
    pitch_deg: float
    roll_deg: float
    inliers: int
    rms_m: float


def fit_plane(points: NDArray[np.float64]) -> tuple[NDArray[np.float64], float]:
    """Least-squares (total, orthogonal) plane through ``(N, 3)`` points, ``N ≥ 3``.

    Returns ``(normal, offset)`` with ``normal · P = offset`` on the plane, ``|normal| = 1``,
    oriented so that ``offset ≥ 0`` (the origin on the normal's negative side).

    >>> n, d = fit_plane(np.array([[0., 2, 1], [1, 2, 3], [-1, 2, 5], [2, 2, 7]]))
    >>> np.round(n, 12).tolist(), round(d, 12)
    ([0.0, 1.0, 0.0], 2.0)
    """
    p = np.asarray(points, dtype=np.float64)
    centroid = p.mean(axis=0)
    _, _, vt = np.linalg.svd(p - centroid, full_matrices=False)
    normal = vt[-1]
    offset = float(normal @ centroid)
    if offset < 0:
        normal, offset = -normal, -offset
    return normal + 0.0, offset


def _plane_through(p: NDArray[np.float64]) -> tuple[NDArray[np.float64], float] | None:
    n = np.cross(p[1] - p[0], p[2] - p[0])
    norm = float(np.linalg.norm(n))
    if norm < 1e-9:
        return None
    n = n / norm
    d = float(n @ p[0])
    return (-n, -d) if d < 0 else (n, d)


def ransac_plane(
    points: NDArray[np.float64],
    *,
    rng: np.random.Generator,
    iterations: int = 200,
    threshold_m: float = 0.08,
    max_below: float = 0.05,
    min_down: float = 0.5,
) -> NDArray[np.bool_]:
    """Inlier mask ``(N,)`` of the plane through 3 of ``points`` ``(N, 3)`` with the most points
    within ``threshold_m`` metres (``iterations`` draws from ``rng``; ties keep the first).

    A road is the *lowest* dominant surface: a candidate with more than ``max_below`` of the
    points further than ``3·threshold_m`` on its far side (below a road, seen from a camera
    above it) is a car roof, a hood or a kerb top, and is not taken; nor is a candidate whose
    normal (oriented away from the camera) has a y (down) component under ``min_down``."""
    p = np.asarray(points, dtype=np.float64)
    best = np.zeros(len(p), dtype=bool)
    if len(p) < 3:
        return best
    draws = rng.integers(0, len(p), size=(iterations, 3))
    limit = max_below * len(p)
    for idx in draws:
        plane = _plane_through(p[idx])
        if plane is None:
            continue
        n, d = plane
        if n[1] < min_down:  # not a surface below the camera
            continue
        dist = p @ n - d
        inl = np.abs(dist) <= threshold_m
        if inl.sum() > best.sum() and np.count_nonzero(dist > 3 * threshold_m) <= limit:
            best = inl
    return best


def road_points(
    depth: NDArray[np.floating],
    k: Intrinsics,
    *,
    semantic: NDArray[np.uint8] | None = None,
    lower_frac: float = 0.5,
    max_depth_m: float = 40.0,
    max_points: int = 8000,
    rng: np.random.Generator | None = None,
    min_road_pixels: int = 200,
) -> NDArray[np.float64]:
    """Camera-frame points ``(N, 3)`` (metres) of the likely road pixels of one frame.

    ``depth`` ``(H, W)`` z-depth (0 = invalid) with ``H, W ≥ k.height, k.width`` (a canvas is
    cropped to the frame).  Road pixels: ``semantic == ROAD_TRAIN_ID`` when labels are given and
    at least ``min_road_pixels`` of them have depth; else the pixels in the lowest
    ``lower_frac`` of the rows (not "below the principal point": that row is what a wrong K
    gets wrong).  Depths beyond ``max_depth_m``
    are dropped; at most ``max_points`` are kept (drawn by ``rng``, else evenly strided).
    """
    d = np.asarray(depth)[: k.height, : k.width]
    valid = (d > 0) & (d <= max_depth_m)
    mask = None
    if semantic is not None:
        road = valid & (np.asarray(semantic)[: k.height, : k.width] == ROAD_TRAIN_ID)
        if int(road.sum()) >= min_road_pixels:
            mask = road
    if mask is None:
        first = math.ceil(k.height * (1.0 - lower_frac))
        mask = valid.copy()
        mask[:first] = False
    rows, cols = np.nonzero(mask)
    if len(rows) > max_points:
        if rng is not None:
            pick = np.sort(rng.choice(len(rows), size=max_points, replace=False))
        else:
            pick = np.linspace(0, len(rows) - 1, max_points).astype(np.intp)
        rows, cols = rows[pick], cols[pick]
    uv = np.stack([cols, rows], axis=1).astype(np.float64)
    return backproject(k, uv, d[rows, cols].astype(np.float64))


def estimate_road_plane(
    points: NDArray[np.float64],
    *,
    seed: int = 0,
    iterations: int = 200,
    threshold_m: float = 0.08,
    min_points: int = 50,
) -> RoadPlane | None:
    """The road plane through camera-frame ``points`` ``(N, 3)``: RANSAC (``seed``-ed) then a
    least-squares refit on the inliers (twice).  None when fewer than ``min_points`` points or
    inliers, or when the plane does not lie below the camera (normal not mostly along +y)."""
    p = np.asarray(points, dtype=np.float64)
    if len(p) < min_points:
        return None
    inl = ransac_plane(p, rng=np.random.default_rng(seed), iterations=iterations,
                       threshold_m=threshold_m)
    for _ in range(2):
        if inl.sum() < min_points:
            return None
        n, d = fit_plane(p[inl])
        inl = np.abs(p @ n - d) <= threshold_m
    if inl.sum() < min_points:
        return None
    n, d = fit_plane(p[inl])
    if n[1] < 0.5:  # a wall or a vehicle side, not a road below the camera (as in RANSAC)
        return None
    rms = float(np.sqrt(np.mean((p[inl] @ n - d) ** 2)))
    return RoadPlane(
        normal=n,
        height_m=d,
        pitch_deg=math.degrees(math.asin(max(-1.0, min(1.0, float(n[2]))))),
        roll_deg=math.degrees(math.atan2(float(n[0]), float(n[1]))),
        inliers=int(inl.sum()),
        rms_m=rms,
    )


def travel_angle_deg(plane: RoadPlane, displacement: NDArray[np.float64]) -> float:
    """Angle (degrees, ≥ 0) between the road plane and a camera-frame ``displacement`` (3,)
    — the camera's motion to its next frame; 0 when the camera moves along its road.

    >>> p = RoadPlane(np.array([0.0, 1.0, 0.0]), 1.65, 0.0, 0.0, 100, 0.01)
    >>> round(travel_angle_deg(p, np.array([0.0, 0.0, 1.0])), 9)
    0.0
    >>> round(travel_angle_deg(p, np.array([0.0, -1.0, 1.0])), 9)
    45.0
    """
    t = np.asarray(displacement, dtype=np.float64)
    s = abs(float(plane.normal @ t)) / float(np.linalg.norm(t))
    return math.degrees(math.asin(min(1.0, s)))


def diagnose_height_ratio(ratio: float, fx: float, fy: float, tol: float) -> str:
    """What an estimated/declared height ``ratio`` suggests (a sentence for a finding's fix).

    Road points back-projected with a ``fy`` that is ``s`` times the true one lie ``1/s`` as far
    below the camera, so ``ratio ≈ 1/s``; a K from an image twice as large gives ``ratio ≈ ½``.

    >>> diagnose_height_ratio(0.5, 721.0, 721.0, 0.06).startswith("K looks 2x too large")
    True
    """
    for factor in (2.0, 4.0):
        if abs(ratio * factor - 1.0) <= tol:
            return (f"K looks {factor:g}x too large (intrinsics of an image {factor:g}x the "
                    "stored size?): rescale K to the stored image size")
        if abs(ratio / factor - 1.0) <= tol:
            return (f"K looks {factor:g}x too small (intrinsics of an image 1/{factor:g} the "
                    "stored size?): rescale K to the stored image size")
    if abs(fy / fx - 1.0) > tol and abs(ratio * fx / fy - 1.0) <= tol:
        return f"fx and fy look swapped (fy/fx = {fy / fx:.3f}): swap them in the calibration"
    return (f"either camera_height_m is wrong (the road says {ratio:.3f}x it) or fy is off by "
            f"{1.0 / ratio:.3f}x: check the mount height and the calibration's fy")
