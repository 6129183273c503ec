"""The procedural world: exact geometry, labels, LiDAR/camera consistency, determinism."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dstdata.errors import InvalidValueError
from dstdata.synth.drive import camera_mount, ego_pose, record_drive
from dstdata.synth.recording import CameraSpec, LidarSpec, Recording
from dstdata.synth.world import (
    BUILDING,
    CAR,
    POLE,
    ROAD,
    SIDEWALK,
    SKY,
    TRUCK,
    Box,
    Pole,
    Road,
    World,
)
from dstdata.types import Intrinsics, Pose

# Camera axes in the vehicle/world frame when looking along +x (OpenCV convention).
R_FWD = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
SMALL = Intrinsics(fx=100.0, fy=100.0, cx=79.5, cy=23.5, width=160, height=48)


def _camera(k: Intrinsics = SMALL, *, height: float = 1.65, pitch: float = 0.0) -> CameraSpec:
    return CameraSpec("cam", k, camera_mount(height_m=height, pitch_deg=pitch))


def _lidar(offset_us: int = 0, *, step: float = 1.0, beams: int = 16) -> LidarSpec:
    return LidarSpec(
        vehicle_T_lidar=Pose.from_rt(np.eye(3), [1.3, 0.05, 1.85]),
        elevations_deg=tuple(np.linspace(-15.0, 3.0, beams).tolist()),
        azimuth_step_deg=step,
        min_range_m=1.0,
        max_range_m=80.0,
        time_offset_us=offset_us,
    )


def _cam_z_of_pixels(world: World, w_T_c: Pose, k: Intrinsics, uv: np.ndarray, t_s: float):
    """Camera z where the rays through sub-pixel positions ``uv`` hit the world."""
    rays = np.stack([(uv[:, 0] - k.cx) / k.fx, (uv[:, 1] - k.cy) / k.fy, np.ones(len(uv))], 1)
    hits = world.raycast(w_T_c.translation, rays @ w_T_c.rotation.T, t_s)
    return hits.distance / np.linalg.norm(rays, axis=1), hits


# ----------------------------------------------------------------------------- exact geometry
def test_fronto_parallel_wall_depth_is_exact() -> None:
    wall = Box(lo=(7.3, -40.0, -40.0), hi=(9.0, 40.0, 40.0), semantic=BUILDING)
    world = World(boxes=(wall,), road=None)
    pose = Pose.from_rt(R_FWD, [0.0, 0.0, 1.5])
    image, depth, sem, inst = world.render(_camera(), pose, 0.0)
    assert depth.dtype == np.float32 and depth.shape == (48, 160)
    np.testing.assert_allclose(depth, np.float32(7.3), rtol=0, atol=1e-6)
    assert np.all(sem == BUILDING) and np.all(inst == 0)
    assert image.shape == (48, 160, 3) and image.dtype == np.uint8


def test_ground_depth_matches_hand_formula() -> None:
    world = World(road=Road())
    h = 1.65
    pose = Pose.from_rt(R_FWD, [0.0, 0.0, h])
    _, depth, sem, _ = world.render(_camera(), pose, 0.0)
    rows = np.arange(48)
    below = rows > SMALL.cy
    # A level camera h above the plane: z = h·fy / (v − cy) for rows below the horizon.
    expect = h * SMALL.fy / (rows[below] - SMALL.cy)
    np.testing.assert_allclose(depth[below, 37], expect, rtol=1e-6)
    assert np.all(depth[~below] == 0) and np.all(sem[~below] == SKY)
    # Lateral position of each ground pixel: world y = −x_cam = −(u − cx)/fx · z.
    y = -(np.arange(160)[None, :] - SMALL.cx) / SMALL.fx * depth[below]
    expect_sem = np.where(np.abs(y) < Road().half_width, ROAD, SIDEWALK)
    inner = np.abs(np.abs(y) - Road().half_width) > 1e-6
    np.testing.assert_array_equal(sem[below][inner], expect_sem[inner])


def test_box_depth_under_pitch_and_yaw() -> None:
    """A point on a box face, projected with an arbitrary camera, has the rendered depth."""
    world = World(boxes=(Box(lo=(12.0, -3.0, 0.0), hi=(15.0, 4.0, 6.0)),), road=None)
    spec = CameraSpec("c", SMALL, camera_mount(height_m=1.4, pitch_deg=-5.0, yaw_deg=8.0))
    pose = Pose.from_rt(np.eye(3), [0.5, 0.2, 0.0]) @ spec.vehicle_T_camera
    _, depth, _, _ = world.render(spec, pose, 0.0)
    p_world = np.array([[12.0, 0.7, 2.9]])
    p_cam = pose.inverse().apply(p_world)[0]
    u = SMALL.fx * p_cam[0] / p_cam[2] + SMALL.cx
    v = SMALL.fy * p_cam[1] / p_cam[2] + SMALL.cy
    # Every pixel on the front face has z = (R^T (p − o))_z for its own hit point; check the
    # pixel nearest the projected point against the plane x = 12 analytically.
    ui, vi = round(u), round(v)
    ray = pose.rotation @ np.array([(ui - SMALL.cx) / SMALL.fx, (vi - SMALL.cy) / SMALL.fy, 1.0])
    t = (12.0 - pose.translation[0]) / ray[0]  # ray parameter with unit camera z
    assert depth[vi, ui] == pytest.approx(t, rel=1e-6)


def test_render_agrees_with_generic_raycast() -> None:
    world = World.generate(3, length_m=120.0)
    spec = _camera(pitch=3.0)
    pose = ego_pose(0.4, start_x_m=20.0, speed_mps=10.0, lane_y_m=world.ego_lane_y)
    w_T_c = pose @ spec.vehicle_T_camera
    _, depth, sem, inst = world.render(spec, w_T_c, 0.4)
    vv, uu = np.mgrid[0:48, 0:160]
    uv = np.stack([uu.ravel(), vv.ravel()], 1).astype(np.float64)
    z, hits = _cam_z_of_pixels(world, w_T_c, SMALL, uv, 0.4)
    z = np.where(np.isfinite(z), z, 0.0)
    np.testing.assert_allclose(depth.ravel(), z, rtol=1e-6, atol=0)
    np.testing.assert_array_equal(sem.ravel(), hits.semantic)
    np.testing.assert_array_equal(inst.ravel(), hits.instance)


def test_raycast_with_distinct_origins_matches_single_origin() -> None:
    world = World.generate(5, length_m=100.0)
    rng = np.random.default_rng(0)
    dirs = rng.normal(size=(300, 3))
    a = np.array([30.0, -1.75, 1.6])
    b = np.array([55.0, 1.0, 2.5])
    origins = np.where((np.arange(300) % 2 == 0)[:, None], a, b)
    both = world.raycast(origins, dirs, 1.0)
    ha = world.raycast(a, dirs[0::2], 1.0)
    hb = world.raycast(b, dirs[1::2], 1.0)
    np.testing.assert_array_equal(both.distance[0::2], ha.distance)
    np.testing.assert_array_equal(both.distance[1::2], hb.distance)
    np.testing.assert_array_equal(both.semantic[1::2], hb.semantic)


def test_pole_cylinder_distance() -> None:
    world = World(poles=(Pole(x=10.0, y=0.0, radius=0.5, height=5.0),), road=None)
    hits = world.raycast(np.array([0.0, 0.0, 1.0]), np.array([[2.0, 0.0, 0.0],
                                                             [1.0, 0.0, 2.0]]), 0.0)
    assert hits.distance[0] == pytest.approx(9.5, abs=1e-12)
    assert hits.semantic[0] == POLE
    assert math.isinf(hits.distance[1]) and hits.semantic[1] == SKY


# ----------------------------------------------------------------------------- labels
def test_semantic_down_is_road_up_is_sky() -> None:
    world = World.generate(0)
    o = np.array([[40.0, world.ego_lane_y, 1.65], [40.0, world.ego_lane_y, 1.65],
                  [40.0, 11.0, 1.65]])
    d = np.array([[0.0, 0.0, -1.0], [0.0, 0.0, 1.0], [0.0, 0.0, -1.0]])
    hits = world.raycast(o, d, 0.0)
    assert hits.semantic.tolist() == [ROAD, SKY, SIDEWALK]
    assert hits.distance[0] == pytest.approx(1.65, abs=1e-12)
    assert math.isinf(hits.distance[1])
    assert hits.instance.tolist() == [0, 0, 0]
    np.testing.assert_allclose(hits.point_world[0], [40.0, world.ego_lane_y, 0.0], atol=1e-12)


def test_generated_world_has_every_class_and_unique_instances() -> None:
    world = World.generate(1)
    spec = CameraSpec("c", Intrinsics.from_fov(80.0, 320, 120), camera_mount(height_m=1.65))
    pose = ego_pose(0.0, start_x_m=60.0, speed_mps=0.0, lane_y_m=world.ego_lane_y)
    _, depth, sem, inst = world.render(spec, pose @ spec.vehicle_T_camera, 0.0)
    present = set(np.unique(sem).tolist())
    assert {ROAD, SIDEWALK, BUILDING, POLE, SKY, CAR} <= present
    assert present <= {ROAD, SIDEWALK, BUILDING, POLE, SKY, CAR, TRUCK}
    assert np.all((depth == 0) == (sem == SKY))
    vehicles = np.isin(sem, [CAR, TRUCK])
    assert np.all(inst[vehicles] > 0) and np.all(inst[~vehicles] == 0)
    flags = world.moving_flags()
    assert list(flags) == sorted(flags) and list(flags) == list(range(1, len(flags) + 1))
    assert any(flags.values()) and not all(flags.values())
    assert TRUCK in {b.semantic for b in world.boxes if flags.get(b.instance, False)}


def test_box_validation() -> None:
    with pytest.raises(InvalidValueError, match="lo < hi"):
        Box(lo=(0.0, 0.0, 0.0), hi=(1.0, -1.0, 1.0))


# ----------------------------------------------------------------------------- LiDAR ↔ camera
def _reproject_check(world: World, rec: Recording, *, static_only: bool) -> tuple[int, int]:
    """Project every LiDAR point of frame 0 into the camera (via the two world poses) and
    compare with the camera ray's hit.  Returns (#points checked, #agreeing to 1 mm)."""
    f = rec.frames[0]
    spec = rec.cameras[0]
    k = spec.intrinsics
    cam = f.cameras[spec.name]
    t_cam = (cam.timestamp_us - rec.start_timestamp_us) / 1e6
    t_lid = (f.lidar.timestamp_us - rec.start_timestamp_us) / 1e6
    pts_l = f.lidar.points[:, :3].astype(np.float64)
    # What each LiDAR ray hit at the LiDAR time: is it static?
    lid_hits = world.raycast(f.lidar.world_T_lidar.translation,
                             pts_l @ f.lidar.world_T_lidar.rotation.T, t_lid)
    moving = world.moving_flags()
    dyn = np.array([moving.get(int(i), False) for i in lid_hits.instance])
    p_world = f.lidar.world_T_lidar.apply(pts_l)
    p_cam = cam.world_T_camera.inverse().apply(p_world)
    z = p_cam[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = np.stack([k.fx * p_cam[:, 0] / z + k.cx, k.fy * p_cam[:, 1] / z + k.cy], 1)
    inside = (z > 0.5) & (uv[:, 0] > -0.5) & (uv[:, 0] < k.width - 0.5) & (uv[:, 1] > -0.5) & (
        uv[:, 1] < k.height - 0.5)
    sel = inside & ~dyn if static_only else inside
    z_hit, _ = _cam_z_of_pixels(world, cam.world_T_camera, k, uv[sel], t_cam)
    err = z_hit - z[sel]
    # The camera never sees through a static surface point ...
    assert np.all(err <= 1e-3), f"camera ray passes behind LiDAR points: max {err.max():.4g} m"
    # ... and sees the point itself unless something nearer occludes it from the camera.
    agree = int(np.sum(np.abs(err) <= 1e-3))
    return int(sel.sum()), agree


def test_lidar_points_reproject_exactly_into_camera() -> None:
    world = World.generate(2, length_m=150.0)
    rec = record_drive(world, name="s", seed=2, cameras=[_camera(Intrinsics.from_fov(
        90.0, 320, 96))], lidar=_lidar(0), n_frames=1, fps=10.0, speed_mps=8.0,
        camera_height_m=1.65, start_x_m=30.0)
    checked, agree = _reproject_check(world, rec, static_only=False)
    assert checked > 500
    assert agree / checked > 0.95


def test_ddad_style_lidar_after_camera() -> None:
    """LiDAR 90 ms after the camera: static points still map exactly via the world poses,
    points on moving vehicles do not."""
    world = World.generate(4, length_m=150.0, n_moving=40)
    spec = _camera(Intrinsics.from_fov(90.0, 320, 96))
    rec = record_drive(world, name="s", seed=4, cameras=[spec], lidar=_lidar(90_000),
                       n_frames=1, fps=10.0, speed_mps=12.0, camera_height_m=1.65,
                       start_x_m=40.0, start_timestamp_us=1_000_000_000)
    f = rec.frames[0]
    assert f.lidar.timestamp_us - f.cameras["cam"].timestamp_us == 90_000
    dx = f.world_T_vehicle_lidar_time.translation - f.world_T_vehicle_camera_time.translation
    np.testing.assert_allclose(dx, [12.0 * 0.09, 0.0, 0.0], atol=1e-9)
    checked, agree = _reproject_check(world, rec, static_only=True)
    # (the LiDAR is 1 m ahead of where it was at the camera time: more parallax occlusion)
    assert checked > 500 and agree / checked > 0.9
    # Moving vehicles moved during those 90 ms: their points do not land on the camera's hit.
    all_checked, all_agree = _reproject_check_moving(world, rec)
    assert all_checked > 20
    assert all_agree / all_checked < 0.5


def _reproject_check_moving(world: World, rec: Recording) -> tuple[int, int]:
    f = rec.frames[0]
    k = rec.cameras[0].intrinsics
    cam = f.cameras["cam"]
    t_lid = (f.lidar.timestamp_us - rec.start_timestamp_us) / 1e6
    t_cam = (cam.timestamp_us - rec.start_timestamp_us) / 1e6
    pts_l = f.lidar.points[:, :3].astype(np.float64)
    hits = world.raycast(f.lidar.world_T_lidar.translation,
                         pts_l @ f.lidar.world_T_lidar.rotation.T, t_lid)
    moving = world.moving_flags()
    dyn = np.array([moving.get(int(i), False) for i in hits.instance])
    p_cam = cam.world_T_camera.inverse().apply(f.lidar.world_T_lidar.apply(pts_l[dyn]))
    z = p_cam[:, 2]
    ok = z > 0.5
    uv = np.stack([k.fx * p_cam[ok, 0] / z[ok] + k.cx, k.fy * p_cam[ok, 1] / z[ok] + k.cy], 1)
    inside = (uv[:, 0] > 0) & (uv[:, 0] < k.width - 1) & (uv[:, 1] > 0) & (uv[:, 1] < k.height - 1)
    z_hit, _ = _cam_z_of_pixels(world, cam.world_T_camera, k, uv[inside], t_cam)
    return int(inside.sum()), int(np.sum(np.abs(z_hit - z[ok][inside]) <= 1e-3))


def test_lidar_scan_format_and_ranges() -> None:
    world = World.generate(0, length_m=100.0)
    lid = _lidar(0, step=2.0)
    pose = ego_pose(0.0, start_x_m=20.0, speed_mps=0.0, lane_y_m=world.ego_lane_y)
    pts, ring = world.scan(lid, pose @ lid.vehicle_T_lidar, 0.0, rng_seed=1)
    assert pts.dtype == np.float32 and pts.shape[1] == 4 and ring.dtype == np.uint8
    r = np.linalg.norm(pts[:, :3].astype(np.float64), axis=1)
    assert r.min() >= lid.min_range_m - 1e-4 and r.max() <= lid.max_range_m + 1e-4
    assert np.all((pts[:, 3] >= 0) & (pts[:, 3] <= 1))
    assert np.all(np.diff(ring.astype(int)) >= 0) and set(ring.tolist()) <= set(range(16))
    # Points of one ring lie on that beam's elevation cone.
    el = np.degrees(np.arcsin(pts[:, 2] / r))
    np.testing.assert_allclose(el, np.asarray(lid.elevations_deg)[ring], atol=1e-3)
    pts2, ring2 = world.scan(lid, pose @ lid.vehicle_T_lidar, 0.0, rng_seed=1)
    assert pts.tobytes() == pts2.tobytes() and ring.tobytes() == ring2.tobytes()
