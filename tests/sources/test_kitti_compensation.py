"""KITTI LiDAR motion compensation (``--lidar-compensation none|ego``).

The synthetic KITTI writer records rotating sweeps (100 ms, clockwise from backwards, facing
forward when the cameras fire, every return measured from the ego pose of its own instant), so
the compensated sweep can be compared with the world's exact geometry: each return's exact
position seen from the camera at its trigger time.  Pure functions against hand values; the
real KITTI sample, when present, against ``proj_depth/velodyne_raw``."""

from __future__ import annotations

import math
import shutil
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest

from dstdata.cli import main
from dstdata.errors import MissingFileError, UsageError
from dstdata.lidar import rasterize_depth
from dstdata.sources import SourceOptions
from dstdata.sources.kitti import (
    KittiSource,
    compensate_sweep,
    interpolate_poses,
    sweep_times_us,
)
from dstdata.store import Store
from dstdata.synth import SynthConfig, record
from dstdata.synth.recording import Recording
from dstdata.synth.world import World
from dstdata.synth.writers import kitti as writer

REAL_KITTI = Path(__file__).resolve().parents[2].parent / "shared" / "realdata" / "kitti_raw"


def _rot_z(deg: float) -> np.ndarray:
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    m = np.eye(4)
    m[:2, :2] = [[c, -s], [s, c]]
    return m


# ---------------------------------------------------------------------------- pure functions


def test_sweep_times_turn_clockwise_from_the_back() -> None:
    # left (+y) is a quarter turn after the back, forward half, right three quarters
    pts = np.array([[-5.0, -1e-12, 0], [0, 3.0, 0], [2.0, 0, 0], [0, -1.0, 0], [1, 1, 0]])
    t = sweep_times_us(pts, 1000.0, 1100.0)
    np.testing.assert_allclose(t, [1100.0, 1025.0, 1050.0, 1075.0, 1037.5], atol=1e-9)


def test_interpolate_poses_geodesic_and_linear() -> None:
    a = np.eye(4)
    b = _rot_z(90.0)
    b[:3, 3] = [4.0, -2.0, 0.0]
    got = interpolate_poses(np.array([0.0, 100.0]), np.stack([a, b]),
                            np.array([0.0, 50.0, 100.0, 150.0, -50.0]))
    np.testing.assert_allclose(got[1][:3, :3], _rot_z(45.0)[:3, :3], atol=1e-12)
    np.testing.assert_allclose(got[3][:3, :3], _rot_z(135.0)[:3, :3], atol=1e-12)  # extrapolated
    np.testing.assert_allclose(got[4][:3, :3], _rot_z(-45.0)[:3, :3], atol=1e-12)
    np.testing.assert_allclose(got[:, :3, 3], [[0, 0, 0], [2, -1, 0], [4, -2, 0], [6, -3, 0],
                                               [-2, 1, 0]], atol=1e-12)
    np.testing.assert_allclose(got[0], a, atol=1e-12)
    np.testing.assert_allclose(got[2], b, atol=1e-12)
    with pytest.raises(UsageError):
        interpolate_poses(np.array([0.0]), a[None], np.array([0.0]))


def test_compensation_applies_the_interpolated_poses() -> None:
    """``compensate_sweep`` (Rodrigues on the vectors, per record interval) equals moving
    each point by its own 4×4 from :func:`interpolate_poses`."""
    rng = np.random.default_rng(2)
    times = np.array([0.0, 1e5, 2e5, 3e5])
    poses = np.stack([_rot_z(3.0 * j + 0.7 * j * j) for j in range(4)])
    poses[:, :3, 3] = rng.normal(size=(4, 3))
    p = rng.normal(size=(500, 3)) * 20
    t = rng.uniform(-5e4, 3.5e5, 500)
    mount = _rot_z(-20.0)
    mount[:3, 3] = [0.3, 0.1, -0.8]
    got = compensate_sweep(p, t, 1.3e5, times, poses, mount)
    at_p = interpolate_poses(times, poses, t)
    at_c = np.linalg.inv(interpolate_poses(times, poses, np.array([1.3e5]))[0])
    hom = np.c_[p, np.ones(len(p))]
    want = np.einsum("ij,njk,kl,nl->ni", mount @ at_c, at_p, np.linalg.inv(mount), hom)[:, :3]
    np.testing.assert_allclose(got, want, atol=1e-9)


def test_compensate_a_point_by_hand() -> None:
    """The ego drives +x at 10 m/s (IMU = Velodyne, 1 µs = 10 µm): a point measured 25 ms
    before the trigger is 0.25 m further behind at the trigger; a yaw rate turns it back."""
    times = np.array([0.0, 100_000.0])
    poses = np.stack([np.eye(4), np.eye(4)])
    poses[1, 0, 3] = 1.0
    p = np.array([[10.0, 2.0, -1.0]])
    got = compensate_sweep(p, np.array([25_000.0]), 50_000.0, times, poses, np.eye(4))
    np.testing.assert_allclose(got, [[9.75, 2.0, -1.0]], atol=1e-12)
    # the same through a non-trivial IMU–Velodyne mount: the result is mount-independent
    m = _rot_z(30.0)
    m[:3, 3] = [0.5, -0.2, 0.9]
    q = p @ m[:3, :3].T + m[:3, 3]  # the point in a "Velodyne" frame rotated against the IMU
    got_m = compensate_sweep(q, np.array([25_000.0]), 50_000.0, times, poses, m)
    back = (got_m - m[:3, 3]) @ m[:3, :3]
    np.testing.assert_allclose(back, [[9.75, 2.0, -1.0]], atol=1e-12)
    # turning 90°/s left: at the trigger 25 ms later the point sits 2.25° clockwise of itself
    poses[1] = _rot_z(9.0)
    got = compensate_sweep(p, np.array([25_000.0]), 50_000.0, times, np.stack([np.eye(4),
                           poses[1]]), np.eye(4))
    np.testing.assert_allclose(got[0], (_rot_z(-2.25)[:3, :3] @ p[0]), atol=1e-12)


def test_near_common_origins_cull_exactly() -> None:
    """Rays from origins a few decimetres apart (a LiDAR moving during its sweep) are culled
    against grown boxes: the same hits as casting them in chunks too small to cull."""
    world = World.generate(3)
    rng = np.random.default_rng(0)
    d = rng.normal(size=(9000, 3))
    d[:, 2] = -np.abs(d[:, 2]) * 0.3
    o = np.array([5.0, 1.0, 1.7]) + rng.uniform(-0.5, 0.5, (9000, 3))
    whole = world.raycast(o, d, 0.0, max_distance=80.0)
    chunks = np.concatenate([world.raycast(o[i:i + 3000], d[i:i + 3000], 0.0,
                                           max_distance=80.0).distance
                             for i in range(0, 9000, 3000)])
    assert np.array_equal(whole.distance, chunks)
    assert np.isfinite(whole.distance).mean() > 0.9


# ---------------------------------------------------------------------- the synthetic world


@pytest.fixture(scope="module")
def drive(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Recording]:
    recs = record("kitti", SynthConfig(frames=3, size=(416, 128)))
    root = tmp_path_factory.mktemp("kitti_sweep")
    writer.write(recs, root)
    return root, recs[0]


def _errors(root: Path, rec: Recording, mode: str) -> tuple[np.ndarray, np.ndarray]:
    """Relative z error of every return in view (vs its exact position seen from the camera
    at the trigger) and of every hit pixel (vs the exact returns rasterised the same way)."""
    s = KittiSource(root, SourceOptions(camera="both", depth="velodyne",
                                        lidar_compensation=mode))
    points, pixels = [], []
    for ref in s.plan():
        frame = s.load(ref)
        assert frame.depth is not None
        k = frame.intrinsics
        rf = rec.frames[int(ref.frame_key)]
        exact = rf.cameras[ref.camera].world_T_camera.inverse().apply(rf.lidar.world_points())
        calib = s._calib(ref.payload["date"], ref.camera, frame.name)
        p = s.sweep_points(ref)[:, :3].astype(np.float64)
        cam = p @ calib.cam_T_velo[:3, :3].T + calib.cam_T_velo[:3, 3]
        z = np.where(exact[:, 2] > 0.5, exact[:, 2], 1.0)
        u, v = k.fx * exact[:, 0] / z + k.cx, k.fy * exact[:, 1] / z + k.cy
        seen = (exact[:, 2] > 0.5) & (u > -0.5) & (u < k.width - 0.5) & (v > -0.5) & (
            v < k.height - 0.5)
        points.append(np.abs(cam[seen, 2] - exact[seen, 2]) / exact[seen, 2])
        truth = rasterize_depth(exact[exact[:, 2] > 1e-3], k, min_depth_m=1e-3)
        hit = frame.depth > 0
        t = truth[hit]
        pixels.append(np.where(t > 0, np.abs(frame.depth[hit] - t) / np.where(t > 0, t, 1.0),
                               np.inf))
    return np.concatenate(points), np.concatenate(pixels)


def test_compensated_depth_is_the_worlds(drive: tuple[Path, Recording]) -> None:
    root, rec = drive
    figures = {}
    for mode in ("none", "ego"):
        pts, pix = _errors(root, rec, mode)
        figures[mode] = (float((pts < 0.01).mean()), float((pix < 0.01).mean()), len(pix))
        print(f"lidar-compensation {mode}: {figures[mode][0]:.2%} of {len(pts)} returns and "
              f"{figures[mode][1]:.2%} of {len(pix)} hit pixels within 1 % of the world's depth")
    assert figures["ego"][0] >= 0.99 and figures["ego"][1] >= 0.99
    assert figures["none"][1] < 0.95 and figures["none"][0] < 0.97  # the error shows
    assert figures["none"][2] > 30_000


def test_cli_option_and_domain_attrs(drive: tuple[Path, Recording], tmp_path: Path) -> None:
    root, _ = drive
    store = tmp_path / "s"
    for mode in ("none", "ego"):
        assert main(["ingest", "kitti", str(root), str(store), "--domain", mode,
                     "--depth", "velodyne", "--lidar-compensation", mode]) == 0
    s = Store.open(store)
    assert s.domain("none").attrs["lidar_compensation"] == "none"
    assert s.domain("ego").attrs["lidar_compensation"] == "ego"
    assert KittiSource(root).domain_attrs()["lidar_compensation"] == "ego"  # the default
    a, b = s.domain("none").read("depth", 1), s.domain("ego").read("depth", 1)
    assert (a > 0).sum() > 1000 and not np.array_equal(a, b)
    row = s.domain("ego").row(1)
    assert any(f.endswith("velodyne_points/timestamps_start.txt") for f in row["source_files"])
    with pytest.raises(SystemExit):
        main(["ingest", "kitti", str(root), str(store), "--lidar-compensation", "x"])
    with pytest.raises(UsageError):
        KittiSource(root, SourceOptions(lidar_compensation="imu"))


def test_missing_sweep_timestamps_name_the_file(drive: tuple[Path, Recording],
                                                tmp_path: Path) -> None:
    root, _ = drive
    copy = tmp_path / "raw"
    shutil.copytree(root, copy)
    (start,) = copy.glob("*/*_sync/velodyne_points/timestamps_start.txt")
    start.unlink()
    s = KittiSource(copy, SourceOptions(depth="velodyne"))
    with pytest.raises(MissingFileError, match=r"timestamps_start\.txt.*--lidar-compensation none"):
        s.load(s.plan()[0])
    s = KittiSource(copy, SourceOptions(depth="velodyne", lidar_compensation="none"))
    assert s.load(s.plan()[0]).depth is not None


# ---------------------------------------------------------------------------- real KITTI


def _real_drive() -> Path | None:
    if not REAL_KITTI.is_dir():
        return None
    return next(iter(sorted(REAL_KITTI.glob("*/*_drive_*_sync"))), None)


@pytest.mark.skipif(_real_drive() is None, reason=(
    f"real KITTI raw sample absent ({REAL_KITTI}): the compensation goes unchecked against "
    "KITTI's own proj_depth/velodyne_raw (issue: ~85 % of points within 1 px uncompensated, "
    "~100 % compensated)"))
def test_real_kitti_agrees_with_velodyne_raw() -> None:
    drive_dir = _real_drive()
    assert drive_dir is not None
    maps = sorted(REAL_KITTI.glob(f"*/{drive_dir.name}/proj_depth/velodyne_raw/image_02/*.png"))
    assert maps, "the sample holds no proj_depth/velodyne_raw maps"
    png = maps[0]
    figures: dict[str, float] = {}
    for mode in ("none", "ego"):
        s = KittiSource(REAL_KITTI, SourceOptions(depth="velodyne", lidar_compensation=mode))
        (ref,) = [r for r in s.plan() if r.sequence == drive_dir.name and r.frame_key == png.stem]
        calib = s._calib(ref.payload["date"], ref.camera, "real")
        figures[mode] = _agreement(s.sweep_points(ref), calib, png)
        print(f"real KITTI {png.stem} {mode}: {figures[mode]:.1%} of points within 1 px of "
              "velodyne_raw")
    assert figures["ego"] > 0.97 and figures["ego"] > figures["none"] + 0.05


def _agreement(points: Any, calib: Any, png: Path) -> float:
    """Share of projected points with a velodyne_raw pixel within 1 px holding their z ±1 %."""
    img = cv2.imread(str(png), cv2.IMREAD_UNCHANGED)
    assert img is not None, png
    raw = img.astype(np.float64) / 256.0
    k = calib.intrinsics
    p = np.asarray(points[:, :3], dtype=np.float64)
    c = p @ calib.cam_T_velo[:3, :3].T + calib.cam_T_velo[:3, 3]
    c = c[c[:, 2] > 1e-3]
    col = np.floor(k.fx * c[:, 0] / c[:, 2] + k.cx + 0.5).astype(int)
    row = np.floor(k.fy * c[:, 1] / c[:, 2] + k.cy + 0.5).astype(int)
    inside = (col >= 1) & (col < k.width - 1) & (row >= 1) & (row < k.height - 1)
    col, row, z = col[inside], row[inside], c[inside, 2]
    ok = np.zeros(len(z), dtype=bool)
    for dr in (-1, 0, 1):
        for dc in (-1, 0, 1):
            r = raw[row + dr, col + dc]
            ok |= (r > 0) & (np.abs(r - z) <= 0.01 * z)
    return float(ok.mean())


# ------------------------------------------------------------- a drive of frames 4–6 only


@pytest.fixture(scope="module")
def partial(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Recording]:
    """A 7-frame drive with the per-frame files of frames 0–3 removed (as KITTI subsets and
    samples are shared: frames 4–6, the drive's timestamps files whole)."""
    import dataclasses

    from dstdata.synth.drive import record_drive

    preset = writer.rig(size=(208, 64))
    rec = record_drive(World.generate(7), name="p", seed=7, cameras=preset.cameras,
                       lidar=dataclasses.replace(preset.lidar, azimuth_step_deg=0.5),
                       n_frames=7, fps=preset.fps, speed_mps=preset.speed_mps,
                       camera_height_m=preset.camera_height_m,
                       start_timestamp_us=SynthConfig().start_time_us)
    root = tmp_path_factory.mktemp("kitti_partial")
    writer.write([rec], root)
    for f in [*root.glob("*/*_sync/*/data/*"), *root.glob("*/*/proj_depth/*/*/*.png")]:
        if int(f.name.split(".")[0]) < 4:
            f.unlink()
    assert sorted(p.stem for p in root.glob("*/*_sync/oxts/data/*.txt")) == [
        "0000000004", "0000000005", "0000000006"]
    return root, rec


def test_a_drive_of_frames_4_to_6_is_compensated_from_the_records_it_has(
        partial: tuple[Path, Recording], tmp_path: Path) -> None:
    root, rec = partial
    s = KittiSource(root, SourceOptions(camera="both", depth="velodyne"))
    assert sorted({int(r.frame_key) for r in s.plan()}) == [4, 5, 6]
    pts, pix = _errors(root, rec, "ego")  # against the world's exact geometry
    assert (pts < 0.01).mean() >= 0.99 and (pix < 0.01).mean() >= 0.99
    none, _ = _errors(root, rec, "none")
    assert (none < 0.01).mean() < 0.97  # the motion it corrects is there
    store = tmp_path / "s"
    assert main(["ingest", "kitti", str(root), str(store), "--depth", "velodyne"]) == 0
    dom = Store.open(store).domain("kitti")
    assert len(dom) == 3 and dom.attrs["lidar_compensation"] == "ego"
    assert all(int(v) > 1000 for v in dom.frames.column("depth_valid_count").to_pylist())


def test_one_oxts_record_says_what_exists_and_what_is_needed(
        partial: tuple[Path, Recording], tmp_path: Path) -> None:
    root, _ = partial
    copy = tmp_path / "raw"
    shutil.copytree(root, copy)
    for f in copy.glob("*/*_sync/oxts/data/000000000[56].txt"):
        f.unlink()
    s = KittiSource(copy, SourceOptions(depth="velodyne"))
    ref = next(r for r in s.plan() if r.frame_key == "0000000004")
    with pytest.raises(MissingFileError) as e:
        s.load(ref)
    msg = str(e.value)
    assert "needs two or more OXTS records" in msg and "kitti/" in msg and "field oxts" in msg
    assert "the drive has 1 record(s) (0000000004), 1 with a timestamp" in msg
    assert "--lidar-compensation none" in msg
    s = KittiSource(copy, SourceOptions(depth="velodyne", lidar_compensation="none"))
    assert s.load(next(r for r in s.plan() if r.frame_key == "0000000004")).depth is not None
