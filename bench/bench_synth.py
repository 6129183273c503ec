"""Frames per second of the procedural world's renderer and LiDAR.

Run: ``python bench/bench_synth.py [--frames N]``.  Renders ``N`` consecutive frames of a drive
(RGB, depth, semantic, instance) at KITTI (1242×375), DDAD (1936×1216) and nuScenes (1600×900)
sizes, then LiDAR sweeps (64 beams × 0.2°, ~115 k rays), and prints wall-clock and CPU rates.
The figures go into the "Synthetic world" section of ``docs/benchmarks.md``.
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import numpy as np

from dstdata.synth.drive import camera_mount, ego_pose
from dstdata.synth.recording import CameraSpec, LidarSpec
from dstdata.synth.world import World
from dstdata.types import Intrinsics, Pose

SIZES = {
    "kitti 1242x375": Intrinsics(721.5, 721.5, 609.6, 172.9, 1242, 375),
    "ddad 1936x1216": Intrinsics(2181.0, 2181.0, 967.5, 607.5, 1936, 1216),
    "nuscenes 1600x900": Intrinsics(1266.4, 1266.4, 816.3, 491.5, 1600, 900),
}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=5)
    args = ap.parse_args()
    n = args.frames
    print(f"python {platform.python_version()}, numpy {np.__version__}, "
          f"{os.cpu_count()} CPUs, load {os.getloadavg()[0]:.1f}")
    t0 = time.perf_counter()
    world = World.generate(0)
    print(f"World.generate: {time.perf_counter() - t0:.3f} s "
          f"({len(world.boxes)} boxes, {len(world.poles)} poles)")
    for name, k in SIZES.items():
        spec = CameraSpec("cam", k, camera_mount(height_m=1.65, pitch_deg=1.0))
        poses = [ego_pose(i / 10, start_x_m=40.0, speed_mps=10.0, lane_y_m=world.ego_lane_y)
                 @ spec.vehicle_T_camera for i in range(n)]
        world.render(spec, poses[0], 0.0)  # warm-up
        w0, c0 = time.perf_counter(), time.process_time()
        for i, p in enumerate(poses):
            world.render(spec, p, i / 10)
        wall, cpu = time.perf_counter() - w0, time.process_time() - c0
        print(f"render {name:18s}: {n / wall:6.2f} frames/s wall ({wall / n * 1e3:7.1f} ms/frame)"
              f", {n / cpu:6.2f} frames/s CPU")
    lidar = LidarSpec(Pose.from_rt(np.eye(3), [1.2, 0.0, 1.8]),
                      tuple(np.linspace(-24.8, 2.0, 64).tolist()), 0.2, 1.0, 120.0)
    poses_l = [ego_pose(i / 10, start_x_m=40.0, speed_mps=10.0, lane_y_m=world.ego_lane_y)
               @ lidar.vehicle_T_lidar for i in range(n)]
    world.scan(lidar, poses_l[0], 0.0, rng_seed=0)
    w0, c0 = time.perf_counter(), time.process_time()
    pts = 0
    for i, p in enumerate(poses_l):
        pts += world.scan(lidar, p, i / 10, rng_seed=i)[0].shape[0]
    wall, cpu = time.perf_counter() - w0, time.process_time() - c0
    print(f"scan 64 beams x 0.2 deg   : {n / wall:6.2f} scans/s wall ({wall / n * 1e3:7.1f} "
          f"ms/scan, {pts // n} points), {n / cpu:6.2f} scans/s CPU")


if __name__ == "__main__":
    main()
