"""Checks every writer runs on a recording before it writes anything."""

from __future__ import annotations

import math
import re

import numpy as np

from dstdata.camera import focal_from_fov
from dstdata.errors import IntrinsicsError, PoseError, ShapeError, UsageError
from dstdata.synth.recording import Recording
from dstdata.types import Pose

__all__ = ["check_pose", "check_recording", "rig_overrides"]


def check_pose(a: Pose, b: Pose, what: str) -> None:
    """Raise :class:`PoseError` unless the two poses agree to 1e-9."""
    err = float(np.abs(a.matrix - b.matrix).max())
    if err > 1e-9:
        raise PoseError(
            f"{what}: the recording's poses disagree by {err:.3g} (expected equal); "
            "world_T_sensor must equal world_T_vehicle · vehicle_T_sensor"
        )


def check_recording(rec: Recording, *, dataset: str, lidar_name: str,
                    name_pattern: re.Pattern[str]) -> None:
    """Camera names valid for ``dataset`` (``name_pattern``, unique, not ``lidar_name``),
    frames present, every camera rendered at its size, sensor poses consistent with the ego
    poses and mountings, LiDAR points ``(N, 4)`` with a ring per point."""
    names = [c.name for c in rec.cameras]
    bad = [n for n in names if not name_pattern.fullmatch(n) or n == lidar_name]
    if not names or bad or len(set(names)) != len(names):
        raise UsageError(
            f"recording {rec.name!r}: {dataset} cameras {names} must be one or more unique "
            f"names matching {name_pattern.pattern} other than {lidar_name!r}"
        )
    if not rec.frames:
        raise UsageError(f"recording {rec.name!r} has no frames")
    for f in rec.frames:
        where = f"recording {rec.name!r} frame {f.index}"
        missing = sorted(set(names) - set(f.cameras))
        if missing:
            raise UsageError(f"{where} lacks renders of {missing}")
        for spec in rec.cameras:
            r = f.cameras[spec.name]
            shape = (spec.intrinsics.height, spec.intrinsics.width, 3)
            if r.image.shape != shape or r.image.dtype != np.uint8:
                raise ShapeError(
                    f"{where} {spec.name}: image {r.image.shape} {r.image.dtype}, "
                    f"expected {shape} uint8 RGB",
                    actual=r.image.shape,
                    expected=shape,
                )
            check_pose(r.world_T_camera, f.world_T_vehicle_camera_time @ spec.vehicle_T_camera,
                       f"{where} {spec.name}")
        check_pose(f.lidar.world_T_lidar, f.world_T_vehicle_lidar_time @ rec.lidar.vehicle_T_lidar,
                   f"{where} LiDAR")
        pts = f.lidar.points
        if pts.ndim != 2 or pts.shape[1] != 4 or f.lidar.ring.shape != (pts.shape[0],):
            raise ShapeError(
                f"{where}: LiDAR points {pts.shape} / ring {f.lidar.ring.shape}, "
                "expected (N, 4) x, y, z, intensity and (N,)",
                actual=pts.shape,
            )


def rig_overrides(
    dataset: str,
    *,
    size: tuple[int, int] | None,
    fov_deg: float | None,
    fx: float | None,
    camera_height_m: float | None,
    native_size: tuple[int, int],
    native_fx: float,
    native_height_m: float,
) -> tuple[int, int, float, float]:
    """The user's rig overrides, checked: ``(W, H, fx, camera height)``.

    Without ``fx``/``fov_deg`` the native focal is scaled with the width (same horizontal
    FOV).  Raises :class:`UsageError` naming ``dataset`` and the bad value."""
    w, h = native_size if size is None else size
    if int(w) != w or int(h) != h or w <= 0 or h <= 0:
        raise UsageError(f"{dataset} rig size={size!r}, expected positive integer pixels (W, H)")
    w, h = int(w), int(h)
    if fov_deg is not None and fx is not None:
        raise UsageError(f"{dataset} rig: give fov_deg={fov_deg!r} or fx={fx!r}, not both")
    if fx is not None:
        if not (math.isfinite(fx) and fx > 0):
            raise UsageError(f"{dataset} rig fx={fx!r} px, expected a finite focal > 0")
        f = float(fx)
    elif fov_deg is not None:
        try:
            f = focal_from_fov(fov_deg, w)
        except IntrinsicsError as e:
            raise UsageError(f"{dataset} rig fov_deg={fov_deg!r}: {e}") from None
    else:
        f = native_fx * w / native_size[0]
    height = native_height_m if camera_height_m is None else float(camera_height_m)
    if not (math.isfinite(height) and height > 0):
        raise UsageError(f"{dataset} rig camera_height_m={camera_height_m!r}, expected metres > 0")
    return w, h, f, height
