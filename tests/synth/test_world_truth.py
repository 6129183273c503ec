"""The world options of ``dstdata synth`` (traffic, lead car, speed) and the ground truth they
store in the vKITTI2 layout, checked against the world's own geometry: moving flags by ray
cast, static-scene depth against a render of the world without its traffic, optical flow
against the depth map moved by each vehicle's velocity."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from dstdata.errors import InvalidValueError, UsageError
from dstdata.sources import open_source
from dstdata.synth import SynthConfig, record
from dstdata.synth.drive import camera_mount, record_drive
from dstdata.synth.recording import CameraSpec, LidarSpec, Recording
from dstdata.synth.variants import VARIANTS, get_variant, road_cue_ratio
from dstdata.synth.world import CAR, Box, World
from dstdata.synth.writers import vkitti2
from dstdata.types import Intrinsics, Pose

SIZE = (96, 32)
CFG = SynthConfig(frames=3, seed=4, size=SIZE, moving=36, oncoming_share=0.5, lead_gap_m=9.0,
                  truth=True)


def _world(cfg: SynthConfig, sequence: int = 0) -> World:
    """The world :func:`dstdata.synth.record` drives for ``cfg``'s sequence."""
    rig = vkitti2.rig(size=cfg.size)
    speed = rig.speed_mps if cfg.speed_mps is None else cfg.speed_mps
    lead = None
    if cfg.lead_gap_m is not None:
        lead = (float(rig.cameras[0].vehicle_T_camera.translation[0]) + cfg.lead_gap_m, speed)
    return World.generate(cfg.seed * 1000 + sequence, n_moving=cfg.moving or 12,
                          oncoming_share=cfg.oncoming_share, lead=lead)


@pytest.fixture(scope="module")
def written(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Recording]:
    rec = record("vkitti2", CFG)[0]
    out = tmp_path_factory.mktemp("vk_truth")
    vkitti2.write([rec], out)
    return out, rec


def _pixel_rays(k: Intrinsics, pose: Pose) -> np.ndarray:
    u, v = np.meshgrid(np.arange(k.width, dtype=float), np.arange(k.height, dtype=float))
    rays = np.stack([(u.ravel() - k.cx) / k.fx, (v.ravel() - k.cy) / k.fy,
                     np.ones(u.size)], axis=1)
    return rays @ pose.rotation.T


# ----------------------------------------------------------------------------- the options
def test_traffic_options_place_vehicles_as_asked() -> None:
    def lanes(world: World) -> dict[int, tuple[float, float]]:
        """instance → (lateral centre y, x velocity) of the moving vehicles."""
        out: dict[int, tuple[float, float]] = {}
        for b in world.boxes:
            if b.instance and b.velocity[0] != 0.0:
                out[b.instance] = (0.5 * (b.lo[1] + b.hi[1]), b.velocity[0])
        return out

    for share, n_oncoming in ((0.0, 0), (0.5, 18), (1.0, 36)):
        moving = lanes(World.generate(3, n_moving=36, oncoming_share=share))
        assert len(moving) == 36
        oncoming = [y for y, vx in moving.values() if vx < 0]
        assert len(oncoming) == n_oncoming
        assert all(y > 0 for y in oncoming)  # oncoming lanes are left of the centre line
        assert all(y < -3.5 and vx > 0 for y, vx in moving.values() if vx > 0)
    # the round robin of the default world: a third same-direction
    default = lanes(World.generate(3, n_moving=12))
    assert sum(vx > 0 for _, vx in default.values()) == 4


def test_lead_car_rides_in_the_ego_lane_without_changing_the_street() -> None:
    plain = World.generate(5)
    led = World.generate(5, lead=(14.0, 8.0))
    assert led.boxes[:len(plain.boxes)] == plain.boxes  # drawn after everything else
    lead = led.boxes[len(plain.boxes):]
    assert lead and {b.instance for b in lead} == {max(b.instance for b in plain.boxes) + 1}
    assert min(b.lo[0] for b in lead) == pytest.approx(14.0)
    assert all(b.velocity == (8.0, 0.0, 0.0) for b in lead)
    y = 0.5 * (lead[0].lo[1] + lead[0].hi[1])
    assert y == pytest.approx(led.ego_lane_y, abs=0.01)
    for bad in ({"oncoming_share": 1.5}, {"lead": (1.0, -2.0)}, {"lead": (math.nan, 1.0)}):
        with pytest.raises(InvalidValueError):
            World.generate(5, **bad)  # type: ignore[arg-type]


def test_lead_gap_is_measured_from_the_camera_at_the_ego_speed() -> None:
    rec = record("vkitti2", dataclasses.replace(CFG, truth=False, speed_mps=11.0))[0]
    xs = [fr.cameras["Camera_0"].world_T_camera.translation[0] for fr in rec.frames]
    assert np.allclose(np.diff(xs), 1.1)  # 11 m/s at 10 Hz
    for fr in rec.frames:
        cam = fr.cameras["Camera_0"]
        k = rec.camera("Camera_0").intrinsics
        ahead = int(cam.instance[int(k.cy) + 2, int(k.cx)])  # just below the horizon
        assert ahead > 0 and fr.moving[ahead]
        # its rear face is 9 m ahead of the camera in every frame (it keeps the ego's speed)
        assert cam.depth[cam.instance == ahead].min() == pytest.approx(9.0, abs=1e-4)
    away = record("vkitti2", dataclasses.replace(CFG, truth=False, lead_faster_mps=2.0))[0]
    for i, fr in enumerate(away.frames):  # pulling away: 0.2 m more per frame at 10 Hz
        cam = fr.cameras["Camera_0"]
        ahead = int(cam.instance[int(k.cy) + 2, int(k.cx)])
        assert cam.depth[cam.instance == ahead].min() == pytest.approx(9.0 + 0.2 * i, abs=1e-4)
    for bad in ({"speed_mps": -1.0}, {"moving": -1}, {"oncoming_share": 2.0},
                {"lead_gap_m": 0.0}, {"lead_faster_mps": -1.0}):
        with pytest.raises(UsageError):
            dataclasses.replace(CFG, **bad)


# ----------------------------------------------------------------------------- stored truth
def test_stored_moving_flags_are_the_pixels_that_see_moving_vehicles(written) -> None:
    out, rec = written
    world = _world(CFG)
    moving_ids = [i for i, m in world.moving_flags().items() if m]
    src = open_source("vkitti2", out)
    frames = [src.load(r) for r in src.plan()]
    assert len(frames) == CFG.frames
    seen_moving = 0
    for frame, fr in zip(frames, rec.frames, strict=True):
        cam = fr.cameras["Camera_0"]
        k = rec.camera("Camera_0").intrinsics
        t = (cam.timestamp_us - rec.start_timestamp_us) / 1e6
        hits = world.raycast(cam.world_T_camera.translation, _pixel_rays(k, cam.world_T_camera),
                             t)
        expected = np.isin(hits.instance, moving_ids).reshape(k.height, k.width)
        assert frame.motion is not None
        assert np.array_equal(frame.motion.astype(bool), expected)
        seen_moving += int(expected.sum())
    assert seen_moving > 0.05 * CFG.frames * SIZE[0] * SIZE[1]  # the lead car at least


def test_static_depth_is_the_world_rendered_without_its_traffic(written) -> None:
    out, rec = written
    world = _world(CFG)
    parked_only = World(boxes=tuple(b for b in world.boxes if b.velocity == (0.0, 0.0, 0.0)),
                        poles=world.poles, road=world.road, seed=world.seed,
                        wrap_x=world.wrap_x, ego_lane_y=world.ego_lane_y)
    spec = rec.camera("Camera_1")
    covered = 0
    for i, fr in enumerate(rec.frames):
        cam = fr.cameras["Camera_1"]
        t = (cam.timestamp_us - rec.start_timestamp_us) / 1e6
        _, want, _, _ = parked_only.render(spec, cam.world_T_camera, t)
        path = out / "Scene01/clone/frames/staticDepth/Camera_1" / f"staticDepth_{i:05d}.png"
        got = vkitti2.read_static_depth(path)
        assert np.array_equal(got > 0, want > 0)
        assert np.abs(got - want).max() <= 0.005 + 1e-6  # centimetre encoding
        # where a moving vehicle is seen, the scene behind it is farther (or sky); elsewhere
        # the static scene is the scene
        behind = np.isin(cam.instance, [j for j, m in fr.moving.items() if m])
        assert np.all((got[behind] > cam.depth[behind]) | (got[behind] == 0))
        assert np.abs(got[~behind] - cam.depth[~behind]).max() <= 0.005 + 1e-6
        covered += int(behind.sum())
    assert covered > 0


def test_stored_flow_is_the_depth_map_moved_by_the_vehicles(written) -> None:
    out, rec = written
    world = _world(CFG)
    vel = {b.instance: np.array(b.velocity) for b in world.boxes if b.instance}
    k = rec.camera("Camera_0").intrinsics
    flow_dir = out / "Scene01/clone/frames/forwardFlow/Camera_0"
    assert sorted(p.name for p in flow_dir.iterdir()) == ["flow_00000.png", "flow_00001.png"]
    for i in range(CFG.frames - 1):
        cam, nxt = rec.frames[i].cameras["Camera_0"], rec.frames[i + 1].cameras["Camera_0"]
        dt = (nxt.timestamp_us - cam.timestamp_us) / 1e6
        flow, valid = vkitti2.read_flow(flow_dir / f"flow_{i:05d}.png")
        assert np.array_equal(valid, cam.depth > 0)
        # independent path: back-project the depth map, move each vehicle pixel, re-project
        u, v = np.meshgrid(np.arange(k.width, dtype=float), np.arange(k.height, dtype=float))
        z = cam.depth.astype(np.float64)
        pc = np.stack([(u - k.cx) / k.fx * z, (v - k.cy) / k.fy * z, z], axis=-1).reshape(-1, 3)
        pw = cam.world_T_camera.apply(pc)
        inst = cam.instance.ravel()
        for j in np.unique(inst[inst > 0]):
            pw[inst == j] += vel[int(j)] * dt
        p1 = nxt.world_T_camera.inverse().apply(pw)
        du = (k.fx * p1[:, 0] / p1[:, 2] + k.cx).reshape(z.shape) - u
        dv = (k.fy * p1[:, 1] / p1[:, 2] + k.cy).reshape(z.shape) - v
        tol = 2.0 / 65535 * (k.width - 1) + 1e-3  # the PNG's quantisation (+ float32 depth)
        assert np.abs(flow[..., 0] - du)[valid].max() < tol
        assert np.abs(flow[..., 1] - dv)[valid].max() < tol


def test_flow_of_oncoming_lead_and_parked_cars() -> None:
    """Hand-made street: a camera driving +x at 10 m/s past a parked car, an oncoming car
    (−10 m/s) in the next lane and a lead car ahead at the ego's speed."""
    def car(inst: int, x: float, y: float, vx: float) -> Box:
        return Box(lo=(x, y - 0.9, 0.0), hi=(x + 4.0, y + 0.9, 1.5), semantic=CAR,
                   instance=inst, velocity=(vx, 0.0, 0.0))

    def drive(*cars: Box) -> Recording:
        world = World(boxes=cars, road=None)  # the ego drives at y = -1.75
        k = Intrinsics(fx=40.0, fy=40.0, cx=31.5, cy=11.5, width=64, height=24)
        spec = CameraSpec("Camera_0", k, camera_mount(height_m=1.2, x_m=0.0))
        lidar = LidarSpec(Pose.identity(), (0.0,), 45.0, 1.0, 50.0)
        return record_drive(world, name="hand", seed=0, cameras=(spec,), lidar=lidar,
                            n_frames=2, fps=10.0, speed_mps=10.0, camera_height_m=1.2,
                            truth=True)

    rec = drive(car(1, 20.0, 3.5, 0.0), car(2, 20.0, 7.0, -10.0), car(3, 10.0, -1.75, 10.0))
    still = drive(car(1, 20.0, 3.5, 0.0), car(2, 20.0, 7.0, 0.0), car(3, 10.0, -1.75, 0.0))
    r, s = rec.frames[0].cameras["Camera_0"], still.frames[0].cameras["Camera_0"]
    assert r.flow is not None and r.flow_valid is not None and r.static_depth is not None
    assert s.flow is not None
    assert rec.frames[1].cameras["Camera_0"].flow is None  # no next frame
    parked, oncoming, lead = (r.instance == i for i in (1, 2, 3))
    assert parked.any() and oncoming.any() and lead.any()
    assert np.array_equal(r.instance, s.instance)  # same scene at t = 0
    du, du_still = r.flow[..., 0], s.flow[..., 0]
    # on the left of the image, everything the ego approaches flows left; the parked car as
    # it does in the still world, the oncoming car about twice as fast (closing at 20 m/s,
    # not 10), the lead car (at the ego's speed) not at all
    assert np.all(du[parked | oncoming] < 0)
    assert np.array_equal(r.flow[parked], s.flow[parked])
    ratio = np.median(du[oncoming] / du_still[oncoming])
    assert 1.9 < ratio < 2.4
    assert np.abs(r.flow[lead]).max() < 1e-4 < np.abs(s.flow[lead]).max()
    # static depth: the lead and oncoming cars vanish (nothing behind them: sky), the parked
    # car stays
    assert np.all(r.static_depth[lead | oncoming] == 0)
    assert np.array_equal(r.static_depth[parked], r.depth[parked])


def test_flow_png_round_trip_and_bad_files(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    flow = rng.uniform(-30, 30, (12, 40, 2)).astype(np.float32)
    flow[0, 0] = (80.0, -40.0)  # beyond ±(W−1), ±(H−1): clipped
    valid = rng.random((12, 40)) > 0.2
    path = tmp_path / "flow_00000.png"
    import cv2

    assert cv2.imwrite(str(path), vkitti2._encode_flow(flow, valid))
    got, got_valid = vkitti2.read_flow(path)
    assert np.array_equal(got_valid, valid)
    want = np.stack([np.clip(flow[..., 0], -39, 39), np.clip(flow[..., 1], -11, 11)], -1)
    want[~valid] = 0
    assert tuple(want[0, 0]) == (39.0, -11.0)
    assert np.abs(got - want).max() < 40.0 / 65535 + 1e-5
    cv2.imwrite(str(tmp_path / "grey.png"), np.zeros((4, 4), np.uint16))
    with pytest.raises(UsageError, match=r"grey\.png"):
        vkitti2.read_flow(tmp_path / "grey.png")
    with pytest.raises(UsageError, match=r"flow_00000\.png"):
        vkitti2.read_static_depth(path)


# ----------------------------------------------------------------------------- variants
def test_variants_and_the_road_plane_cue() -> None:
    demo = get_variant("demo")
    # the demo's world as dsttrain demo built it before the variants existed
    assert demo.source == SynthConfig(size=(416, 128), seed=0)
    assert demo.target == SynthConfig(size=(256, 160), fov_deg=47.0, camera_height_m=1.9,
                                      seed=1)
    sized = demo.sized(frames=5, sequences=2, seed=3)
    assert (sized.source.seed, sized.target.seed, sized.target.frames) == (3, 4, 5)
    with pytest.raises(UsageError, match="wide-narrow"):
        get_variant("nope")
    # fy of the demo's canvas: 256×160 at 47° resized to 160×96 → fy = 294.4·0.6 = 176.6
    fx_t = 128.0 / math.tan(math.radians(23.5))
    fy_c = fx_t * 96 / 160
    fy_crop = 725.0087 * 416 / 1242  # naive-crop keeps the source's own focal
    cue = road_cue_ratio(demo, "fov")
    assert cue["fy_target"] == pytest.approx(fy_c)
    assert cue["ratio"] == pytest.approx(1.58 / 1.9)
    assert road_cue_ratio(demo, "naive-crop")["ratio"] == pytest.approx(
        fy_crop * 1.58 / (fy_c * 1.9))
    assert road_cue_ratio(demo, "naive-resize")["ratio"] == pytest.approx(
        fy_crop * 160 / 416 * 1.58 / (fy_c * 1.9))
    for name, v in VARIANTS.items():
        equal = v.source.camera_height_m == v.target.camera_height_m or (
            name != "demo" and "unequal" not in name)
        assert equal == (road_cue_ratio(v, "fov")["ratio"] == pytest.approx(1.0)), name
    # the paper's ablation B direction: narrow → wide resizes the source to the canvas width
    # and crops its height (the demo's direction pads)
    nw = get_variant("narrow-wide")
    ks = vkitti2.rig(size=nw.source.size, fov_deg=nw.source.fov_deg).cameras[0].intrinsics
    assert ks.height * nw.canvas[0] / ks.width > nw.canvas[1]
    assert ks.fov_x_deg < vkitti2.rig(size=nw.target.size).cameras[0].intrinsics.fov_x_deg


def test_synth_cli_world_options(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from dstdata.cli import main

    out = tmp_path / "vk"
    assert main(["synth", "--format", "vkitti2", "--out", str(out), "--frames", "2",
                 "--size", "64x24", "--moving", "6", "--oncoming-share", "1", "--lead-gap", "8",
                 "--speed", "5", "--truth"]) == 0
    frames = out / "Scene01/clone/frames"
    assert (frames / "forwardFlow/Camera_1/flow_00000.png").is_file()
    assert not (frames / "forwardFlow/Camera_1/flow_00001.png").exists()
    assert (frames / "staticDepth/Camera_0/staticDepth_00001.png").is_file()
    src = open_source("vkitti2", out)
    first, second = (src.load(r) for r in src.plan())
    assert first.world_T_camera is not None and second.world_T_camera is not None
    step = second.world_T_camera.translation - first.world_T_camera.translation
    assert np.linalg.norm(step) == pytest.approx(0.5)  # 5 m/s at 10 Hz
    assert first.motion is not None and first.motion.any()  # the lead car
    plain = tmp_path / "plain"
    assert main(["synth", "--format", "vkitti2", "--out", str(plain), "--frames", "1",
                 "--size", "64x24"]) == 0
    assert not (plain / "Scene01/clone/frames/forwardFlow").exists()
    capsys.readouterr()
    for bad in (["--oncoming-share", "1.5"], ["--lead-gap", "0"], ["--speed", "-1"]):
        with pytest.raises(SystemExit):
            main(["synth", "--format", "vkitti2", "--out", str(tmp_path / "x"), *bad])


def test_truth_of_a_distorted_camera_follows_its_lens() -> None:
    """A barrel lens: static depth and flow cast the same undistorted rays as the render, and
    flow projects through the lens (zero for a still camera over a still street; moving
    forward, the pixel lands where the next frame's render sees the same depth)."""
    from dstdata.types import Distortion

    lens = Distortion("radtan", (-0.28, 0.07, 0.0015, -0.001, 0.0))
    k = Intrinsics(fx=40.0, fy=40.0, cx=31.5, cy=11.5, width=64, height=24, distortion=lens)
    world = World.generate(2, n_moving=0, n_parked=10)
    spec = CameraSpec("cam", k, camera_mount(height_m=1.6))
    pose0 = Pose.from_rt(np.eye(3), [5.0, world.ego_lane_y, 0.0]) @ spec.vehicle_T_camera
    _, depth, _, _ = world.render(spec, pose0, 0.0)
    assert np.array_equal(world.static_depth(spec, pose0, 0.0), depth)  # nothing moves
    flow, valid = world.optical_flow(spec, pose0, 0.0, pose0, 0.1)
    assert valid.any() and np.abs(flow[valid]).max() < 1e-6
    pose1 = Pose.from_rt(np.eye(3), [0.5, 0.0, 0.0]) @ pose0  # 0.5 m forward
    flow, valid = world.optical_flow(spec, pose0, 0.0, pose1, 0.1)
    _, depth1, _, _ = world.render(spec, pose1, 0.1)
    road = valid & (np.arange(24)[:, None] > 16)  # near road: flows down and out
    u = np.rint(np.arange(64)[None, :] + flow[..., 0]).astype(int)
    v = np.rint(np.arange(24)[:, None] + flow[..., 1]).astype(int)
    inside = road & (u >= 0) & (u < 64) & (v >= 0) & (v < 24)
    assert inside.sum() > 50
    z1 = depth1[v[inside], u[inside]]
    z0 = depth[inside] - 0.5  # the camera moved 0.5 m along its axis (level camera)
    assert np.median(np.abs(z1 - z0) / z0) < 0.05  # within a pixel's rounding on the road
