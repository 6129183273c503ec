"""A tiny analytic world for writer tests: flat ground, two walls, two boxes, sky.

It records a :class:`Recording` for any :class:`RigPreset` with exact ray casting (ray–plane and
ray–box), so depth, LiDAR points and camera geometry agree exactly — a hand-made stand-in for
``dstdata.synth.world`` that the KITTI and vKITTI2 writer tests share.

World frame: z up, x along the road, y left.  Ground z = 0 (road for |y| < 4, sidewalk
beyond), walls at y = ±7 (0 ≤ z ≤ 6, building), a moving car (instance ``CAR_ID``) in the left
lane and a parked truck (instance ``TRUCK_ID``) on the right; everything else is sky.
"""

from __future__ import annotations

import dataclasses
import datetime as dt
import math

import numpy as np
from numpy.typing import NDArray

from dstdata.synth.recording import CameraRender, LidarScan, RecordedFrame, Recording
from dstdata.synth.writers import RigPreset
from dstdata.types import Pose

CAR_ID = 7
X0 = 40.0  # where the ego starts along the road (m): the first pose is not the origin
TRUCK_ID = 300
ROAD, SIDEWALK, BUILDING, SKY, CAR, TRUCK = 0, 1, 2, 10, 13, 14
START_US = int(
    (dt.datetime(2011, 9, 26, 13, 2, 25, tzinfo=dt.UTC) - dt.datetime(1970, 1, 1, tzinfo=dt.UTC))
    / dt.timedelta(microseconds=1)
)
_COLOURS = {ROAD: (90, 90, 95), SIDEWALK: (170, 160, 150), BUILDING: (150, 110, 90),
            SKY: (120, 170, 240), CAR: (200, 30, 30), TRUCK: (30, 60, 200)}


def boxes(t_s: float) -> list[tuple[NDArray[np.float64], NDArray[np.float64], int, int]]:
    """``(lo, hi, semantic, instance)`` axis-aligned boxes at time ``t_s`` (seconds)."""
    car_x = X0 + 12.0 + 3.0 * t_s
    return [
        (np.array([car_x, 1.8, 0.0]), np.array([car_x + 4.2, 3.6, 1.5]), CAR, CAR_ID),
        (np.array([X0 + 22.0, -3.9, 0.0]), np.array([X0 + 30.0, -1.6, 3.2]), TRUCK, TRUCK_ID),
    ]


def raycast(
    origins: NDArray[np.float64], dirs: NDArray[np.float64], t_s: float
) -> tuple[NDArray[np.float64], NDArray[np.uint8], NDArray[np.uint16]]:
    """Ray parameter of the first hit (inf = sky), semantic trainId, instance id."""
    n = len(dirs)
    o = np.broadcast_to(origins, (n, 3))
    best = np.full(n, np.inf)
    sem = np.full(n, SKY, dtype=np.uint8)
    inst = np.zeros(n, dtype=np.uint16)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = -o[:, 2] / dirs[:, 2]
        ok = (t > 1e-9) & (dirs[:, 2] < 0)
        y = o[:, 1] + t * dirs[:, 1]
        upd = ok & (t < best)
        best[upd] = t[upd]
        sem[upd] = np.where(np.abs(y[upd]) < 4.0, ROAD, SIDEWALK)
        for wall_y in (7.0, -7.0):
            t = (wall_y - o[:, 1]) / dirs[:, 1]
            z = o[:, 2] + t * dirs[:, 2]
            upd = (t > 1e-9) & (z >= 0) & (z <= 6.0) & (t < best)
            best[upd] = t[upd]
            sem[upd] = BUILDING
        for lo, hi, s, i in boxes(t_s):
            t1, t2 = (lo - o) / dirs, (hi - o) / dirs
            tmin = np.nanmax(np.minimum(t1, t2), axis=1)
            tmax = np.nanmin(np.maximum(t1, t2), axis=1)
            upd = (tmax >= tmin) & (tmin > 1e-9) & (tmin < best)
            best[upd] = tmin[upd]
            sem[upd] = s
            inst[upd] = i
    return best, sem, inst


def ego_pose(t_s: float) -> Pose:
    """world_T_vehicle at ``t_s``: a gentle S-curve along x with small roll and pitch."""
    x, y = X0 + 8.0 * t_s, 0.3 * math.sin(0.5 * t_s)
    yaw = math.atan2(0.15 * math.cos(0.5 * t_s), 8.0)
    roll, pitch = 0.01 * math.sin(t_s), 0.005 * math.cos(t_s)
    cr, sr, cp, sp, cy, sy = (math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch),
                              math.cos(yaw), math.sin(yaw))
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    return Pose.from_rt(rz @ ry @ rx, [x, y, 0.0])


def record(
    rig: RigPreset, *, seed: int, n_frames: int, name: str = "fake", azimuth_step_deg: float = 0.0
) -> Recording:
    """Record ``n_frames`` of the fake world with ``rig``; ``seed`` drives the image noise.
    ``azimuth_step_deg`` > 0 replaces the LiDAR's azimuth step (a coarser, faster sweep)."""
    rng = np.random.default_rng(seed)
    if azimuth_step_deg > 0:
        rig = dataclasses.replace(
            rig, lidar=dataclasses.replace(rig.lidar, azimuth_step_deg=azimuth_step_deg)
        )
    frames = []
    lidar = rig.lidar
    el = np.radians(np.asarray(lidar.elevations_deg))
    az = np.radians(np.arange(0.0, 360.0, lidar.azimuth_step_deg))
    e, a = np.meshgrid(el, az, indexing="ij")
    ring = np.broadcast_to(np.arange(len(el), dtype=np.uint8)[:, None], e.shape).ravel()
    dirs_l = np.stack([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)], -1).reshape(-1, 3)
    for i in range(n_frames):
        t_us = START_US + round(i * 1e6 / rig.fps)
        t_s = (t_us - START_US) * 1e-6
        w_T_v = ego_pose(t_s)
        renders = {}
        for cam in rig.cameras:
            k = cam.intrinsics
            w_T_c = w_T_v @ cam.vehicle_T_camera
            u, v = np.meshgrid(np.arange(k.width), np.arange(k.height))
            d_cam = np.stack([(u - k.cx) / k.fx, (v - k.cy) / k.fy, np.ones_like(u, float)], -1)
            d_world = np.einsum("ij,nj->ni", w_T_c.rotation, d_cam.reshape(-1, 3))
            z, sem, inst = raycast(w_T_c.translation[None], d_world, t_s)
            depth = np.where(np.isfinite(z), z, 0.0).astype(np.float32).reshape(k.height, k.width)
            lut = np.zeros((256, 3), np.int16)
            lut[list(_COLOURS)] = list(_COLOURS.values())
            img = lut[sem].reshape(k.height, k.width, 3)
            img = img + rng.integers(-20, 21, img.shape)
            renders[cam.name] = CameraRender(
                camera=cam.name, timestamp_us=t_us, world_T_camera=w_T_c,
                image=np.clip(img, 0, 255).astype(np.uint8), depth=depth,
                semantic=sem.reshape(k.height, k.width),
                instance=inst.reshape(k.height, k.width),
            )
        w_T_l = w_T_v @ lidar.vehicle_T_lidar
        dirs_w = np.einsum("ij,nj->ni", w_T_l.rotation, dirs_l)
        rng_m, _, _ = raycast(w_T_l.translation[None], dirs_w, t_s)
        keep = np.isfinite(rng_m) & (rng_m >= lidar.min_range_m) & (rng_m <= lidar.max_range_m)
        xyz = dirs_l[keep] * rng_m[keep, None]
        intensity = (0.2 + 0.6 * rng.random(int(keep.sum()))).astype(np.float32)
        pts = np.concatenate([xyz.astype(np.float32), intensity[:, None]], axis=1)
        scan = LidarScan(timestamp_us=t_us, world_T_lidar=w_T_l, points=pts, ring=ring[keep])
        moving = {CAR_ID: True, TRUCK_ID: False}
        frames.append(RecordedFrame(i, renders, scan, w_T_v, w_T_v, moving))
    return Recording(name=name, seed=seed, fps=rig.fps, cameras=rig.cameras, lidar=lidar,
                     frames=tuple(frames), camera_height_m=rig.camera_height_m,
                     start_timestamp_us=START_US)
