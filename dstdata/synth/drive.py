"""Ego motion through a :class:`~dstdata.synth.world.World` and recording of a drive.

The ego vehicle drives straight along +x in the world's ego lane at constant speed; its frame
(x forward, y left, z up, origin on the road under the rear axle) at time ``t`` seconds after
the drive's first timestamp is ``world_T_vehicle = translate(start_x + speed·t, lane_y, 0)``.
Camera ``i`` fires at ``start + round(i·1e6/fps)`` µs, the LiDAR ``lidar.time_offset_us``
later; the ego and the traffic keep moving in between, so each sensor sees the world at its
own time.  A rotating LiDAR (``LidarSpec.sweep_us > 0``, KITTI's) measures each return from
the pose of its own instant during the sweep (:meth:`World.scan_sweep`).  The world clock is
the time since ``start_timestamp_us``.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Sequence

import numpy as np

from dstdata.errors import InvalidValueError
from dstdata.synth.recording import (
    CameraRender,
    CameraSpec,
    LidarScan,
    LidarSpec,
    RecordedFrame,
    Recording,
)
from dstdata.synth.world import World
from dstdata.types import Pose

__all__ = ["camera_mount", "ego_pose", "frame_timestamps_us", "record_drive"]

log = logging.getLogger(__name__)

# Camera axes (OpenCV x right, y down, z forward) expressed in the vehicle frame.
_VEHICLE_R_CAMERA = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def _rot_z(deg: float) -> np.ndarray:
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _rot_y(deg: float) -> np.ndarray:
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def camera_mount(
    *,
    height_m: float,
    pitch_deg: float = 0.0,
    x_m: float = 1.5,
    y_m: float = 0.0,
    yaw_deg: float = 0.0,
) -> Pose:
    """``vehicle_T_camera`` of an OpenCV camera mounted at ``(x_m, y_m, height_m)`` in the
    vehicle frame.

    With zero angles the optical axis is the vehicle's +x, image right is −y, image down −z.
    ``yaw_deg`` turns the camera left (about +z; 90 = looking left), then ``pitch_deg`` tilts
    it down (about the camera's left axis; positive = looking down at the road).
    """
    if not (math.isfinite(height_m) and height_m > 0):
        raise InvalidValueError(f"camera_mount height_m={height_m!r}, expected metres > 0")
    r = _rot_z(yaw_deg) @ _rot_y(pitch_deg) @ _VEHICLE_R_CAMERA
    return Pose.from_rt(r, [x_m, y_m, height_m])


def ego_pose(t_s: float, *, start_x_m: float, speed_mps: float, lane_y_m: float) -> Pose:
    """``world_T_vehicle`` at ``t_s`` seconds after the start of the drive."""
    return Pose.from_rt(np.eye(3), [start_x_m + speed_mps * t_s, lane_y_m, 0.0])


def frame_timestamps_us(n_frames: int, fps: float, start_timestamp_us: int = 0) -> list[int]:
    """Camera timestamps ``start + round(i·1e6/fps)`` (int µs) of frames ``0 … n_frames-1``."""
    return [int(start_timestamp_us) + round(i * 1e6 / fps) for i in range(n_frames)]


def record_drive(
    world: World,
    *,
    name: str,
    seed: int,
    cameras: Sequence[CameraSpec],
    lidar: LidarSpec,
    n_frames: int,
    fps: float,
    speed_mps: float,
    camera_height_m: float,
    start_timestamp_us: int = 0,
    start_x_m: float = 0.0,
    progress: Callable[[int], None] | None = None,
    truth: bool = False,
) -> Recording:
    """Drive through ``world`` and render every camera and the LiDAR at each frame.

    ``seed`` is recorded and seeds the LiDAR intensity noise; ``camera_height_m`` is recorded
    as the rig's nominal camera height (the mountings in ``cameras`` are what is rendered).
    ``progress(k)`` is called after each frame with the number of frames done.  ``truth``
    also records each render's static-scene depth and forward optical flow to the next
    frame (:class:`CameraRender`; two more ray casts per camera and frame).
    """
    if n_frames < 1 or not (math.isfinite(fps) and fps > 0):
        raise InvalidValueError(
            f"record_drive {name!r}: n_frames={n_frames}, fps={fps}; expected n_frames ≥ 1 "
            "and fps > 0"
        )
    if not math.isfinite(speed_mps) or speed_mps < 0:
        raise InvalidValueError(f"record_drive {name!r}: speed_mps={speed_mps}, expected ≥ 0")
    if not cameras:
        raise InvalidValueError(f"record_drive {name!r}: no cameras, expected at least one")
    names = [c.name for c in cameras]
    if len(set(names)) != len(names):
        raise InvalidValueError(f"record_drive {name!r}: duplicate camera names {names}")

    def pose_at(ts_us: int) -> Pose:
        return ego_pose((ts_us - start_timestamp_us) / 1e6, start_x_m=start_x_m,
                        speed_mps=speed_mps, lane_y_m=world.ego_lane_y)

    def lidar_poses(t_s: np.ndarray) -> np.ndarray:
        """``world_T_lidar`` (M, 4, 4) at drive times ``t_s`` (M,) seconds: the ego drives
        straight at constant speed, so only the translation changes."""
        out = np.broadcast_to(lidar.vehicle_T_lidar.matrix, (len(t_s), 4, 4)).copy()
        out[:, 0, 3] += start_x_m + speed_mps * np.asarray(t_s, dtype=np.float64)
        out[:, 1, 3] += world.ego_lane_y
        return out

    moving = world.moving_flags()
    frames: list[RecordedFrame] = []
    stamps = frame_timestamps_us(n_frames, fps, start_timestamp_us)
    for i, ts in enumerate(stamps):
        t_cam = (ts - start_timestamp_us) / 1e6
        ts_lidar = ts + int(lidar.time_offset_us)
        wv_cam = pose_at(ts)
        wv_lidar = pose_at(ts_lidar)
        renders: dict[str, CameraRender] = {}
        for cam in cameras:
            w_T_c = wv_cam @ cam.vehicle_T_camera
            image, depth, semantic, instance = world.render(cam, w_T_c, t_cam)
            static = flow = flow_valid = None
            if truth:
                static = world.static_depth(cam, w_T_c, t_cam)
                if i + 1 < len(stamps):
                    nxt = stamps[i + 1]
                    flow, flow_valid = world.optical_flow(
                        cam, w_T_c, t_cam, pose_at(nxt) @ cam.vehicle_T_camera,
                        (nxt - start_timestamp_us) / 1e6)
            renders[cam.name] = CameraRender(cam.name, ts, w_T_c, image, depth, semantic, instance,
                                             static_depth=static, flow=flow,
                                             flow_valid=flow_valid)
        w_T_l = wv_lidar @ lidar.vehicle_T_lidar
        t_lidar = (ts_lidar - start_timestamp_us) / 1e6
        lidar_seed = int(np.random.SeedSequence([seed, i]).generate_state(1)[0])
        if lidar.sweep_us > 0:  # rotating: every return from the ego pose of its own time
            pts, ring, t_pts, p_world = world.scan_sweep(
                lidar, lidar_poses, t_lidar, rng_seed=lidar_seed)
            half = lidar.sweep_us // 2
            scan = LidarScan(ts_lidar, w_T_l, pts, ring, start_us=ts_lidar - half,
                             end_us=ts_lidar - half + lidar.sweep_us,
                             point_time_us=start_timestamp_us + t_pts * 1e6,
                             points_world=p_world)
        else:
            pts, ring = world.scan(lidar, w_T_l, t_lidar, rng_seed=lidar_seed)
            scan = LidarScan(ts_lidar, w_T_l, pts, ring)
        frames.append(RecordedFrame(
            index=i,
            cameras=renders,
            lidar=scan,
            world_T_vehicle_camera_time=wv_cam,
            world_T_vehicle_lidar_time=wv_lidar,
            moving=dict(moving),
        ))
        if progress is not None:
            progress(i + 1)
    log.debug("recorded %s: %d frames, %d cameras", name, n_frames, len(cameras))
    return Recording(
        name=name,
        seed=seed,
        fps=fps,
        cameras=tuple(cameras),
        lidar=lidar,
        frames=tuple(frames),
        camera_height_m=camera_height_m,
        start_timestamp_us=start_timestamp_us,
    )
