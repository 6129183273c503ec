"""The contract between the synthetic world and the dataset-layout writers.

The world (:mod:`dstdata.synth.world`) records a drive into a :class:`Recording`; each writer in
:mod:`dstdata.synth.writers` turns a list of recordings (one per sequence / drive / scene) into a
dataset's native on-disk layout.  Writers only read these plain records, so they can be tested
with hand-made recordings too.

Frames (all ``a_T_b`` poses map points from b to a):

* **world**: z up, fixed to the road (x along the road, y to the left);
* **vehicle** (ego / body / IMU): x forward, y left, z up, origin on the road surface under the
  rear axle — the DGP, nuScenes and KITTI-IMU convention;
* **camera**: OpenCV (x right, y down, z forward);
* **lidar**: x forward, y left, z up (Velodyne / DDAD / nuScenes LIDAR_TOP convention).

Units: metres, pixels; timestamps int64 microseconds.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from dstdata.types import Intrinsics, Pose

__all__ = ["CameraRender", "CameraSpec", "LidarScan", "LidarSpec", "RecordedFrame", "Recording"]


@dataclass(frozen=True)
class CameraSpec:
    """A pinhole camera on the rig: its name (e.g. ``image_02``, ``CAMERA_01``, ``CAM_FRONT``),
    intrinsics and mounting ``vehicle_T_camera``."""

    name: str
    intrinsics: Intrinsics
    vehicle_T_camera: Pose


@dataclass(frozen=True)
class LidarSpec:
    """A multi-beam spinning LiDAR: mounting, beam elevations (degrees, up positive),
    azimuth step (degrees), range limits (metres), and how long after the camera exposure of
    the same sample it fires (``time_offset_us``; DDAD's LiDAR fires ~90 ms after its cameras).

    ``sweep_us``: 0 takes the whole sweep at one instant; > 0 is a rotating sweep of that
    duration (KITTI's HDL-64E: 100 ms) that turns clockwise seen from above, starts and ends
    facing backwards and faces forward (+x) at the scan's timestamp, each return measured
    from the ego pose at its own time."""

    vehicle_T_lidar: Pose
    elevations_deg: tuple[float, ...]
    azimuth_step_deg: float
    min_range_m: float
    max_range_m: float
    time_offset_us: int = 0
    sweep_us: int = 0


@dataclass(frozen=True, eq=False)
class CameraRender:
    """What one camera saw at one instant.

    ``image`` (H, W, 3) uint8 RGB; ``depth`` (H, W) float32 exact z-depth in metres (0 where
    the ray hits nothing, i.e. sky); ``semantic`` (H, W) uint8 Cityscapes trainIds;
    ``instance`` (H, W) uint16 vehicle instance ids (0 = none); ``world_T_camera`` at
    ``timestamp_us``.

    Extra ground truth (recorded with ``record_drive(truth=True)``, else None):
    ``static_depth`` (H, W) float32 z-depth of the scene with the moving vehicles removed
    (:meth:`World.static_depth`); ``flow`` (H, W, 2) float32 forward optical flow to the
    same camera at the next frame, pixels, with ``flow_valid`` (H, W) bool
    (:meth:`World.optical_flow`; None on a drive's last frame).
    """

    camera: str
    timestamp_us: int
    world_T_camera: Pose
    image: NDArray[np.uint8]
    depth: NDArray[np.float32]
    semantic: NDArray[np.uint8]
    instance: NDArray[np.uint16]
    static_depth: NDArray[np.float32] | None = None
    flow: NDArray[np.float32] | None = None
    flow_valid: NDArray[np.bool_] | None = None


@dataclass(frozen=True, eq=False)
class LidarScan:
    """One LiDAR sweep: ``points`` (N, 4) float32 ``x, y, z, intensity`` in the LiDAR frame,
    ``ring`` (N,) uint8 beam index, pose ``world_T_lidar`` at ``timestamp_us``.

    An instantaneous sweep (``LidarSpec.sweep_us == 0``) is taken at ``timestamp_us``; a
    rotating one from ``start_us`` to ``end_us`` (facing forward at ``timestamp_us``), each point
    in the LiDAR frame *at its own capture time* (``point_time_us`` (N,) float64), as a real
    scanner reports it, and ``points_world`` (N, 3) float64 the exact world position of each
    return.  Instantaneous sweeps leave these None (start = end = ``timestamp_us``)."""

    timestamp_us: int
    world_T_lidar: Pose
    points: NDArray[np.float32]
    ring: NDArray[np.uint8]
    start_us: int | None = None
    end_us: int | None = None
    point_time_us: NDArray[np.float64] | None = None
    points_world: NDArray[np.float64] | None = None

    def world_points(self) -> NDArray[np.float64]:
        """(N, 3) world positions of the returns: exact for a rotating sweep, else the points
        through ``world_T_lidar``."""
        if self.points_world is not None:
            return self.points_world
        return self.world_T_lidar.apply(self.points[:, :3].astype(np.float64))


@dataclass(frozen=True, eq=False)
class RecordedFrame:
    """One sample of the drive: renders of every camera, one LiDAR scan, the ego poses at the
    camera and LiDAR times, and which vehicle instances move (``moving[id] = True``)."""

    index: int
    cameras: dict[str, CameraRender]
    lidar: LidarScan
    world_T_vehicle_camera_time: Pose
    world_T_vehicle_lidar_time: Pose
    moving: dict[int, bool] = field(default_factory=dict)


@dataclass(frozen=True, eq=False)
class Recording:
    """A whole drive (one sequence): the rig, frame rate, seed and recorded frames."""

    name: str
    seed: int
    fps: float
    cameras: tuple[CameraSpec, ...]
    lidar: LidarSpec
    frames: tuple[RecordedFrame, ...]
    camera_height_m: float
    start_timestamp_us: int = 0

    def camera(self, name: str) -> CameraSpec:
        for c in self.cameras:
            if c.name == name:
                return c
        raise KeyError(
            f"recording {self.name!r} has no camera {name!r}; "
            f"it has {[c.name for c in self.cameras]}"
        )
