"""Drives through the procedural world: mounting, timestamps, motion, determinism, texture."""

from __future__ import annotations

import numpy as np
import pytest

from dstdata.errors import InvalidValueError
from dstdata.synth.drive import camera_mount, ego_pose, frame_timestamps_us, record_drive
from dstdata.synth.recording import CameraSpec, LidarSpec, Recording
from dstdata.synth.world import BUILDING, CAR, ROAD, TRUCK, World
from dstdata.types import Intrinsics, Pose

K = Intrinsics.from_fov(80.0, 192, 64)
LIDAR = LidarSpec(
    vehicle_T_lidar=Pose.from_rt(np.eye(3), [1.2, 0.0, 1.8]),
    elevations_deg=tuple(np.linspace(-20.0, 2.0, 8).tolist()),
    azimuth_step_deg=2.0,
    min_range_m=1.0,
    max_range_m=60.0,
    time_offset_us=50_000,
)


def _drive(seed: int, n_frames: int = 3, **kw: object) -> Recording:
    world = World.generate(seed, length_m=150.0)
    cams = [CameraSpec("front", K, camera_mount(height_m=1.6, pitch_deg=1.0)),
            CameraSpec("left", K, camera_mount(height_m=1.6, yaw_deg=60.0))]
    args: dict = dict(name=f"d{seed}", seed=seed, cameras=cams, lidar=LIDAR, n_frames=n_frames,
                      fps=10.0, speed_mps=9.0, camera_height_m=1.6, start_x_m=20.0)
    args.update(kw)
    return record_drive(world, **args)


def _arrays(rec: Recording) -> list[bytes]:
    out = []
    for f in rec.frames:
        for c in f.cameras.values():
            out += [c.image.tobytes(), c.depth.tobytes(), c.semantic.tobytes(),
                    c.instance.tobytes(), c.world_T_camera.matrix.tobytes()]
        out += [f.lidar.points.tobytes(), f.lidar.ring.tobytes()]
    return out


def test_camera_mount_conventions() -> None:
    m = camera_mount(height_m=1.65)
    np.testing.assert_allclose(m.translation, [1.5, 0.0, 1.65])
    r = m.rotation
    np.testing.assert_allclose(r[:, 2], [1, 0, 0], atol=1e-12)  # optical axis = forward
    np.testing.assert_allclose(r[:, 0], [0, -1, 0], atol=1e-12)  # image right = −y
    np.testing.assert_allclose(r[:, 1], [0, 0, -1], atol=1e-12)  # image down = −z
    down = camera_mount(height_m=1.65, pitch_deg=10.0).rotation[:, 2]
    assert down[2] < 0 and down[0] > 0
    np.testing.assert_allclose(camera_mount(height_m=1.0, yaw_deg=90.0).rotation[:, 2],
                               [0, 1, 0], atol=1e-12)
    with pytest.raises(InvalidValueError):
        camera_mount(height_m=0.0)


def test_timestamps_and_poses() -> None:
    rec = _drive(0, n_frames=4, fps=15.0, start_timestamp_us=1_700_000_000_000_000)
    expect = frame_timestamps_us(4, 15.0, 1_700_000_000_000_000)
    assert expect[:3] == [1_700_000_000_000_000, 1_700_000_000_066_667, 1_700_000_000_133_333]
    for i, f in enumerate(rec.frames):
        assert f.index == i
        for c in f.cameras.values():
            assert c.timestamp_us == expect[i]
        assert f.lidar.timestamp_us == expect[i] + 50_000
        t = (expect[i] - expect[0]) / 1e6
        np.testing.assert_allclose(f.world_T_vehicle_camera_time.translation,
                                   [20.0 + 9.0 * t, -1.75, 0.0], atol=1e-9)
        t_l = t + 0.05
        np.testing.assert_allclose(f.world_T_vehicle_lidar_time.translation,
                                   [20.0 + 9.0 * t_l, -1.75, 0.0], atol=1e-9)
        cam = f.cameras["front"]
        np.testing.assert_allclose(cam.world_T_camera.matrix,
                                   (f.world_T_vehicle_camera_time
                                    @ rec.camera("front").vehicle_T_camera).matrix)
        np.testing.assert_allclose(f.lidar.world_T_lidar.matrix,
                                   (f.world_T_vehicle_lidar_time @ LIDAR.vehicle_T_lidar).matrix)
        assert f.moving == World.generate(0, length_m=150.0).moving_flags()
    assert rec.start_timestamp_us == 1_700_000_000_000_000 and rec.fps == 15.0


def test_progress_and_validation() -> None:
    seen: list[int] = []
    _drive(1, n_frames=2, progress=seen.append)
    assert seen == [1, 2]
    with pytest.raises(InvalidValueError):
        _drive(1, n_frames=0)
    with pytest.raises(InvalidValueError):
        _drive(1, fps=0.0)


def test_same_seed_is_byte_identical_and_seeds_differ() -> None:
    a, b, c = _drive(7, n_frames=2), _drive(7, n_frames=2), _drive(8, n_frames=2)
    assert _arrays(a) == _arrays(b)
    ac = _arrays(a)
    cc = _arrays(c)
    # Different seeds: every image differs.
    assert all(x != y for x, y in zip(ac[0::5], cc[0::5], strict=False))
    w1, w2 = World.generate(7), World.generate(7)
    assert [bx.lo for bx in w1.boxes] == [bx.lo for bx in w2.boxes]
    assert [bx.lo for bx in w1.boxes] != [bx.lo for bx in World.generate(8).boxes]


def test_moving_vehicles_move_parked_ones_do_not() -> None:
    world = World.generate(3)
    flags = world.moving_flags()
    p0, p1 = world.instance_positions(0.0), world.instance_positions(0.5)
    for inst, moving in flags.items():
        dx = np.subtract(p1[inst], p0[inst])
        if moving:
            assert 3.0 < abs(dx[0]) < 8.0 and dx[1] == 0 and dx[2] == 0
        else:
            assert np.all(dx == 0)
    # Both directions of traffic.
    vx = {b.velocity[0] for b in world.boxes if b.instance and flags[b.instance]}
    assert min(vx) < 0 < max(vx)
    # Seen from a parked camera, moving instances change pixels, parked ones do not.
    spec = CameraSpec("c", Intrinsics.from_fov(100.0, 256, 96), camera_mount(height_m=1.6))
    for x in np.arange(0.0, 400.0, 10.0):
        pose = ego_pose(0.0, start_x_m=float(x), speed_mps=0.0, lane_y_m=world.ego_lane_y)
        w_T_c = pose @ spec.vehicle_T_camera
        _, _, _, i0 = world.render(spec, w_T_c, 0.0)
        _, _, _, i1 = world.render(spec, w_T_c, 0.2)
        ids = set(np.unique(i0).tolist()) - {0}
        if any(flags[i] and (i0 == i).sum() >= 30 for i in ids) and any(
                not flags[i] for i in ids):
            break
    else:
        pytest.fail("no view with both parked and moving vehicles")
    movers = [i for i, m in flags.items() if m]
    for i in ids:
        m0, m1 = i0 == i, i1 == i
        if flags[i]:
            if m0.sum() >= 30:  # big enough to shift by whole pixels in 0.2 s
                assert not np.array_equal(m0, m1)
        else:  # a parked car only changes where a moving one passes in front of it
            other = np.where(m0, i1, i0)[m0 != m1]
            assert np.all(np.isin(other, movers))


def _gradient_energy(img: np.ndarray, mask: np.ndarray) -> float:
    g = img.astype(np.float64).mean(axis=2)
    gx = np.abs(np.diff(g, axis=1))[:-1]
    gy = np.abs(np.diff(g, axis=0))[:, :-1]
    m = mask[:-1, :-1] & mask[1:, :-1] & mask[:-1, 1:]
    return float(((gx + gy)[m]).mean())


def test_textures_are_not_flat() -> None:
    world = World.generate(0)
    spec = CameraSpec("c", Intrinsics.from_fov(70.0, 480, 160), camera_mount(height_m=1.65,
                                                                           pitch_deg=2.0))
    pose = ego_pose(0.0, start_x_m=50.0, speed_mps=0.0, lane_y_m=world.ego_lane_y)
    img, depth, sem, _ = world.render(spec, pose @ spec.vehicle_T_camera, 0.0)
    near = (depth > 0) & (depth < 25.0)
    for cls in (ROAD, BUILDING):
        energy = _gradient_energy(img, (sem == cls) & near)
        assert energy > 1.5, f"class {cls}: mean |∇I| = {energy:.2f} grey levels per pixel"
    veh = np.isin(sem, [CAR, TRUCK])
    if veh.sum() > 200:
        assert _gradient_energy(img, veh) > 0.5


def test_textures_are_consistent_between_frames() -> None:
    """A static surface point has (nearly) the same colour seen from two nearby poses."""
    world = World.generate(0)
    spec = CameraSpec("c", Intrinsics.from_fov(70.0, 320, 120), camera_mount(height_m=1.65))
    k = spec.intrinsics
    p0 = ego_pose(0.0, start_x_m=50.0, speed_mps=0.0, lane_y_m=world.ego_lane_y)
    p1 = ego_pose(0.0, start_x_m=50.5, speed_mps=0.0, lane_y_m=world.ego_lane_y)
    c0, c1 = p0 @ spec.vehicle_T_camera, p1 @ spec.vehicle_T_camera
    img0, d0, s0, _ = world.render(spec, c0, 0.0)
    img1, _, _, _ = world.render(spec, c1, 0.0)
    vv, uu = np.mgrid[0:k.height, 0:k.width]
    ok = (d0 > 0) & (d0 < 30) & (s0 != CAR)
    uv = np.stack([uu[ok], vv[ok]], 1).astype(np.float64)
    from dstdata.camera import backproject, project

    pts = c1.inverse().apply(c0.apply(backproject(k, uv, d0[ok].astype(np.float64))))
    uv1, _ = project(k, pts)
    inside = (uv1[:, 0] > 1) & (uv1[:, 0] < k.width - 2) & (uv1[:, 1] > 1) & (
        uv1[:, 1] < k.height - 2)
    a = img0[ok][inside].astype(float)
    iu, iv = np.round(uv1[inside, 0]).astype(int), np.round(uv1[inside, 1]).astype(int)
    b = img1[iv, iu].astype(float)
    err = np.median(np.abs(a - b).mean(axis=1))
    shuffled = np.median(np.abs(a - np.roll(b, 97, axis=0)).mean(axis=1))
    assert err < 0.5 * shuffled
