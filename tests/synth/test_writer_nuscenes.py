"""The synthetic nuScenes writer: tables and fields, geometry through ego poses, the real devkit.

The geometry tests read the written tables back with plain ``json`` and compose the poses with
their own quaternion code.  The ``devkit`` test runs ``devkit_check.py`` in the separate
devkit environment (``.devkit-venv``, built by ``.ci/devkit-env.sh``) and compares
``map_pointcloud_to_image`` with a projection computed here from the recording itself.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
import subprocess
import sys
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest

from dstdata.errors import UsageError
from dstdata.synth.recording import (
    CameraRender,
    LidarScan,
    LidarSpec,
    RecordedFrame,
    Recording,
)
from dstdata.synth.writers import get_writer, nuscenes
from dstdata.types import Pose

ROOT = Path(__file__).resolve().parents[2]
DEVKIT_PY = ROOT / ".devkit-venv" / "bin" / "python"
CHECK = Path(__file__).with_name("devkit_check.py")
WALL_X = 35.0  # the hand-made world: ground z = 0 and a wall x = WALL_X (world frame)
N_FRAMES = 13  # keyframes at 0, 6, 12


def world_T_vehicle(t_s: float) -> Pose:
    yaw = 0.05 * t_s
    c, s = math.cos(yaw), math.sin(yaw)
    return Pose.from_rt([[c, -s, 0], [s, c, 0], [0, 0, 1]], [2.0 + 6.0 * t_s, -0.4 * t_s, 0.0])


def hit_world(origins: np.ndarray, dirs: np.ndarray) -> np.ndarray:
    """Ray parameter to the nearest of ground z=0 and wall x=WALL_X along each direction."""
    with np.errstate(divide="ignore", invalid="ignore"):
        t_ground = np.where(dirs[:, 2] < 0, -origins[:, 2] / dirs[:, 2], np.inf)
        t_wall = np.where(dirs[:, 0] > 0, (WALL_X - origins[:, 0]) / dirs[:, 0], np.inf)
    return np.minimum(t_ground, t_wall)


def make_recording(seed: int, n_frames: int = N_FRAMES, name: str = "drive0") -> Recording:
    preset = nuscenes.rig(size=(400, 225))
    lidar = LidarSpec(
        vehicle_T_lidar=preset.lidar.vehicle_T_lidar,
        elevations_deg=tuple(np.linspace(-30.67, 10.67, 16)),
        azimuth_step_deg=2.0,
        min_range_m=1.0,
        max_range_m=70.0,
        time_offset_us=preset.lidar.time_offset_us,
    )
    rng = np.random.default_rng(seed)
    t0 = 1_532_402_927_612_404
    el = np.radians(np.array(lidar.elevations_deg))
    az = np.radians(np.arange(0.0, 360.0, lidar.azimuth_step_deg))
    e, a = np.meshgrid(el, az, indexing="ij")
    d_lidar = np.stack([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)], -1).reshape(-1, 3)
    ring = np.repeat(np.arange(len(el), dtype=np.uint8), len(az))
    frames = []
    for i in range(n_frames):
        t_cam = t0 + round(i * 1e6 / preset.fps)
        t_lid = t_cam + lidar.time_offset_us
        wv_c, wv_l = world_T_vehicle((t_cam - t0) / 1e6), world_T_vehicle((t_lid - t0) / 1e6)
        w_l = wv_l @ lidar.vehicle_T_lidar
        dist = hit_world(np.broadcast_to(w_l.translation, d_lidar.shape), d_lidar @ w_l.rotation.T)
        keep = np.isfinite(dist) & (dist < lidar.max_range_m)
        pts = np.zeros((int(keep.sum()), 4), np.float32)
        pts[:, :3] = d_lidar[keep] * dist[keep, None]
        pts[:, 3] = rng.integers(0, 256, len(pts))
        cams = {}
        for spec in preset.cameras:
            k = spec.intrinsics
            img = np.zeros((k.height, k.width, 3), np.uint8)
            img[..., 0] = rng.integers(0, 256)  # flat colours survive JPEG: check RGB order
            img[..., 1] = 40
            img[..., 2] = 200
            z = np.zeros((k.height, k.width), np.float32)
            cams[spec.name] = CameraRender(
                spec.name,
                t_cam,
                wv_c @ spec.vehicle_T_camera,
                img,
                z,
                z.astype(np.uint8),
                z.astype(np.uint16),
            )
        frames.append(RecordedFrame(i, cams, LidarScan(t_lid, w_l, pts, ring[keep]), wv_c, wv_l))
    return Recording(
        name, seed, preset.fps, preset.cameras, lidar, tuple(frames), preset.camera_height_m, t0
    )


def quat_wxyz(q: list[float]) -> np.ndarray:
    w, x, y, z = (v / math.sqrt(sum(c * c for c in q)) for v in q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def rt(record: dict[str, Any]) -> np.ndarray:
    m = np.eye(4)
    m[:3, :3] = quat_wxyz(record["rotation"])
    m[:3, 3] = record["translation"]
    return m


def tables(out: Path) -> dict[str, list[dict[str, Any]]]:
    return {
        t: json.loads((out / nuscenes.VERSION / f"{t}.json").read_text()) for t in nuscenes.TABLES
    }


def expected_projection(rec: Recording, j: int, camera: str = "CAM_FRONT") -> tuple[Any, Any]:
    """uv (N, 2) and camera z (N,) of frame j's scan, from the recording's own poses, with
    map_pointcloud_to_image's filters (z > 1 m, 1 < u < W-1, 1 < v < H-1)."""
    f = rec.frames[j]
    w_l, w_c = f.lidar.world_T_lidar.matrix, f.cameras[camera].world_T_camera.matrix
    c_l = np.linalg.inv(w_c) @ w_l
    p = f.lidar.points[:, :3].astype(np.float64) @ c_l[:3, :3].T + c_l[:3, 3]
    k = rec.camera(camera).intrinsics
    z = p[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = np.stack([k.fx * p[:, 0] / z + k.cx, k.fy * p[:, 1] / z + k.cy], 1)
    keep = (
        (z > 1.0)
        & (uv[:, 0] > 1)
        & (uv[:, 0] < k.width - 1)
        & (uv[:, 1] > 1)
        & (uv[:, 1] < k.height - 1)
    )
    return uv[keep], z[keep]


@pytest.fixture(scope="module")
def written(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Recording]:
    out = tmp_path_factory.mktemp("nuscenes")
    rec = make_recording(seed=3)
    files = nuscenes.write([rec], out)
    assert all(f.is_file() for f in files)
    return out, rec


# --------------------------------------------------------------------------------------------


def test_registry_and_native_rig() -> None:
    assert get_writer("nuscenes") is nuscenes
    preset = nuscenes.rig()
    (cam,) = preset.cameras
    assert cam.name == "CAM_FRONT"
    assert (cam.intrinsics.width, cam.intrinsics.height) == (1600, 900)
    assert cam.intrinsics.fx == pytest.approx(1266.417, abs=1e-3)
    assert cam.intrinsics.fov_x_deg == pytest.approx(64.56, abs=0.01)
    np.testing.assert_allclose(cam.vehicle_T_camera.rotation[:, 2], [1, 0, 0], atol=0.02)
    assert len(preset.lidar.elevations_deg) == 32
    assert preset.fps == 12.0
    assert preset.lidar.time_offset_us > 0
    # LIDAR_TOP's x axis points to the ego's right (yaw -90 deg), as in the real calibration.
    np.testing.assert_allclose(preset.lidar.vehicle_T_lidar.rotation[:, 0], [0, -1, 0], atol=0.03)
    small = nuscenes.rig(size=(800, 450), fov_deg=70.0, camera_height_m=1.6)
    k = small.cameras[0].intrinsics
    assert (k.width, k.height) == (800, 450)
    assert k.fov_x_deg == pytest.approx(70.0)
    assert small.cameras[0].vehicle_T_camera.translation[2] == pytest.approx(1.6)
    with pytest.raises(UsageError):
        nuscenes.rig(fov_deg=60.0, fx=900.0)


def test_tables_and_files(written: tuple[Path, Recording]) -> None:
    out, rec = written
    t = tables(out)
    assert sorted(p.stem for p in (out / nuscenes.VERSION).glob("*.json")) == sorted(
        nuscenes.TABLES
    )
    for name, records in t.items():
        for r in records:
            assert isinstance(r["token"], str), name
    fields = {
        "sensor": {"token", "channel", "modality"},
        "calibrated_sensor": {
            "token",
            "sensor_token",
            "translation",
            "rotation",
            "camera_intrinsic",
        },
        "ego_pose": {"token", "translation", "rotation", "timestamp"},
        "sample": {"token", "timestamp", "scene_token", "next", "prev"},
        "sample_data": {
            "token",
            "sample_token",
            "ego_pose_token",
            "calibrated_sensor_token",
            "filename",
            "fileformat",
            "width",
            "height",
            "timestamp",
            "is_key_frame",
            "next",
            "prev",
        },
        "scene": {
            "token",
            "name",
            "description",
            "log_token",
            "nbr_samples",
            "first_sample_token",
            "last_sample_token",
        },
        "log": {"token", "logfile", "vehicle", "date_captured", "location"},
        "map": {"token", "log_tokens", "category", "filename"},
        "category": {"token", "name", "description"},
        "attribute": {"token", "name", "description"},
        "visibility": {"token", "level", "description"},
    }
    for name, keys in fields.items():
        assert t[name], name
        for r in t[name]:
            assert set(r) == keys, name
    assert t["instance"] == []
    assert t["sample_annotation"] == []
    hexdigits = set("0123456789abcdef")
    for r in t["sample_data"] + t["sample"] + t["scene"] + t["log"]:
        assert len(r["token"]) == 32
        assert set(r["token"]) <= hexdigits
    assert t["map"][0]["log_tokens"] == [r["token"] for r in t["log"]]
    assert (out / t["map"][0]["filename"]).is_file()
    (scene,) = t["scene"]
    assert scene["name"] == "scene-0061"  # a v1.0-mini train name
    assert scene["nbr_samples"] == 3
    # Keyframes every 6th frame (12 Hz -> 2 Hz); samples at the LiDAR keyframe time.
    cams = [r for r in t["sample_data"] if r["fileformat"] == "jpg"]
    lids = [r for r in t["sample_data"] if r["fileformat"] == "pcd"]
    assert len(cams) == len(lids) == N_FRAMES
    assert [r["is_key_frame"] for r in cams] == [j % 6 == 0 for j in range(N_FRAMES)]
    assert [s["timestamp"] for s in t["sample"]] == [
        rec.frames[j].lidar.timestamp_us for j in (0, 6, 12)
    ]
    for r in cams:
        sub = "samples" if r["is_key_frame"] else "sweeps"
        assert r["filename"].startswith(
            f"{sub}/CAM_FRONT/s000-2018-07-24-03-28-47+0000__CAM_FRONT__"
        )
        assert r["filename"].endswith(f"__{r['timestamp']}.jpg")
        assert (r["width"], r["height"]) == (400, 225)
        img = cv2.imread(str(out / r["filename"]))[:, :, ::-1]
        j = cams.index(r)
        np.testing.assert_allclose(
            img.mean((0, 1)), rec.frames[j].cameras["CAM_FRONT"].image[0, 0], atol=2
        )  # RGB, not BGR
    for j, r in enumerate(lids):
        assert r["filename"].endswith(".pcd.bin")
        assert (r["width"], r["height"]) == (0, 0)
        arr = np.fromfile(out / r["filename"], dtype="<f4").reshape(-1, 5)
        np.testing.assert_array_equal(arr[:, :4], rec.frames[j].lidar.points)
        np.testing.assert_array_equal(arr[:, 4], rec.frames[j].lidar.ring)
    # Linked lists per channel, ego pose per sample_data, sweeps point at the nearest sample.
    sample_tok = [s["token"] for s in t["sample"]]
    for chain in (cams, lids):
        assert chain[0]["prev"] == ""
        assert chain[-1]["next"] == ""
        for a, b in itertools.pairwise(chain):
            assert a["next"] == b["token"]
            assert b["prev"] == a["token"]
        assert [r["sample_token"] for r in chain] == [
            sample_tok[min(2, (j + 2) // 6)] for j in range(N_FRAMES)
        ]
    ego = {r["token"]: r for r in t["ego_pose"]}
    for r in t["sample_data"]:
        assert r["ego_pose_token"] == r["token"]
        assert ego[r["token"]]["timestamp"] == r["timestamp"]
    (cs_cam,) = [c for c in t["calibrated_sensor"] if c["camera_intrinsic"]]
    k = rec.cameras[0].intrinsics
    assert cs_cam["camera_intrinsic"] == [[k.fx, 0.0, k.cx], [0.0, k.fy, k.cy], [0.0, 0.0, 1.0]]


def test_geometry_is_exact(written: tuple[Path, Recording]) -> None:
    """LiDAR -> ego(t_lidar) -> global -> ego(t_cam) -> camera from the tables alone: the camera
    ray through each projected point hits the (static) world at the point's camera z, ±1 mm."""
    out, _ = written
    t = tables(out)
    sd = {r["token"]: r for r in t["sample_data"]}
    cs = {r["token"]: r for r in t["calibrated_sensor"]}
    ego = {r["token"]: r for r in t["ego_pose"]}
    lid = [r for r in t["sample_data"] if r["fileformat"] == "pcd"]
    checked = 0
    for r_l in lid:
        r_c = sd[
            next(
                r["token"]
                for r in t["sample_data"]
                if r["fileformat"] == "jpg"
                and r["sample_token"] == r_l["sample_token"]
                and r["is_key_frame"] == r_l["is_key_frame"]
                and abs(r["timestamp"] - r_l["timestamp"]) < 40_000
            )
        ]
        assert r_c["timestamp"] != r_l["timestamp"]
        g_l = rt(ego[r_l["ego_pose_token"]]) @ rt(cs[r_l["calibrated_sensor_token"]])
        g_c = rt(ego[r_c["ego_pose_token"]]) @ rt(cs[r_c["calibrated_sensor_token"]])
        pts = np.fromfile(out / r_l["filename"], dtype="<f4").reshape(-1, 5)[:, :3]
        c_l = np.linalg.inv(g_c) @ g_l
        p = pts.astype(np.float64) @ c_l[:3, :3].T + c_l[:3, 3]
        k = np.array(cs[r_c["calibrated_sensor_token"]]["camera_intrinsic"])
        z = p[:, 2]
        uvw = p @ k.T
        u, v = uvw[:, 0] / np.where(z > 0, z, 1), uvw[:, 1] / np.where(z > 0, z, 1)
        inside = (
            (z > 0.5)
            & (u > -0.5)
            & (u < r_c["width"] - 0.5)
            & (v > -0.5)
            & (v < r_c["height"] - 0.5)
        )
        assert inside.sum() > 20
        ray_cam = np.linalg.solve(k, np.stack([u, v, np.ones_like(u)])[:, inside]).T
        ray_w = ray_cam @ g_c[:3, :3].T
        hit = hit_world(np.broadcast_to(g_c[:3, 3], ray_w.shape), ray_w)
        np.testing.assert_allclose(hit, z[inside], atol=1e-3)  # ray_cam has z = 1
        checked += int(inside.sum())
    assert checked > 200


def test_deterministic_and_seeded(tmp_path: Path, written: tuple[Path, Recording]) -> None:
    def digest(root: Path) -> dict[str, str]:
        return {
            p.relative_to(root).as_posix(): hashlib.sha1(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*"))
            if p.is_file()
        }

    nuscenes.write([make_recording(seed=3)], tmp_path / "a")
    nuscenes.write([make_recording(seed=4)], tmp_path / "b")
    assert digest(written[0]) == digest(tmp_path / "a")
    d_b, d_a = digest(tmp_path / "b"), digest(tmp_path / "a")
    assert d_b != d_a
    assert d_b["v1.0-mini/sample.json"] != d_a["v1.0-mini/sample.json"]  # tokens are seeded


def test_scenes_splits_and_errors(tmp_path: Path) -> None:
    recs = [make_recording(seed=s, n_frames=2, name=f"d{s}") for s in range(4)]
    nuscenes.write(recs, tmp_path / "four", version="v1.0-synth")
    scenes = json.loads((tmp_path / "four" / "v1.0-synth" / "scene.json").read_text())
    assert [s["name"] for s in scenes] == ["scene-0061", "scene-0553", "scene-0655", "scene-0103"]
    logs = json.loads((tmp_path / "four" / "v1.0-synth" / "log.json").read_text())
    maps = json.loads((tmp_path / "four" / "v1.0-synth" / "map.json").read_text())
    assert sorted(maps[0]["log_tokens"]) == sorted(r["token"] for r in logs)
    with pytest.raises(UsageError):
        nuscenes.write([], tmp_path / "none")
    with pytest.raises(UsageError):
        nuscenes.write(recs[:1], tmp_path / "x", version="../up")
    with pytest.raises(UsageError):
        nuscenes.write([recs[0], recs[0]], tmp_path / "x")


# --------------------------------------------------------------------------------------------


@pytest.mark.devkit
def test_devkit_map_pointcloud_to_image(written: tuple[Path, Recording]) -> None:
    """The real devkit loads the tables and projects each keyframe's LIDAR_TOP into CAM_FRONT
    where the recording's own poses put it (1e-3 px)."""
    if not DEVKIT_PY.exists():
        pytest.skip(f"{DEVKIT_PY} is absent; build it with `bash .ci/devkit-env.sh`")
    out, rec = written
    proc = subprocess.run(
        [str(DEVKIT_PY), str(CHECK), str(out), nuscenes.VERSION],
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )
    if proc.returncode != 0:
        sys.stderr.write(proc.stderr)
    assert proc.returncode == 0, proc.stderr[-3000:]
    res = json.loads(proc.stdout.strip().splitlines()[-1])
    assert res["n_scenes"] == 1
    assert res["n_samples"] == 3
    assert res["n_sample_data"] == 2 * N_FRAMES
    assert res["mini_split_scenes"] == ["scene-0061"]
    k = rec.cameras[0].intrinsics
    for s, j in zip(res["samples"], (0, 6, 12), strict=True):
        assert s["im_size"] == [k.width, k.height]
        assert s["timestamp"] == rec.frames[j].lidar.timestamp_us
        np.testing.assert_allclose(s["cam_intrinsic"], k.matrix(), atol=0)
        uv, z = expected_projection(rec, j)
        assert len(uv) > 50
        got_uv, got_z = np.array(s["uv"]), np.array(s["depth"])
        assert got_uv.shape == uv.shape
        np.testing.assert_allclose(got_uv, uv, atol=1e-3, rtol=0)
        np.testing.assert_allclose(got_z, z, atol=1e-4, rtol=0)
        # from_file_multisweep walks the sweeps before the keyframe (none before the first).
        n_scan = len(rec.frames[j].lidar.points)
        assert s["n_multisweep"] > n_scan if j else s["n_multisweep"] <= n_scan


# --------------------------------------------------------------------------------------------
# End to end: World -> record_drive -> write -> read back -> World.raycast (and the devkit)

T0 = 1_532_402_927_612_404


@pytest.fixture(scope="module")
def world_written(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Recording, Any]:
    from dstdata.synth.drive import record_drive
    from dstdata.synth.world import World

    world = World.generate(11)
    preset = nuscenes.rig(size=(400, 225))
    lidar = LidarSpec(
        preset.lidar.vehicle_T_lidar,
        preset.lidar.elevations_deg,
        1.0,
        preset.lidar.min_range_m,
        preset.lidar.max_range_m,
        preset.lidar.time_offset_us,
    )
    rec = record_drive(
        world,
        name="e2e",
        seed=11,
        cameras=preset.cameras,
        lidar=lidar,
        n_frames=7,
        fps=preset.fps,
        speed_mps=preset.speed_mps,
        camera_height_m=preset.camera_height_m,
        start_timestamp_us=T0,
        start_x_m=40.0,
    )
    out = tmp_path_factory.mktemp("nuscenes_world")
    nuscenes.write([rec], out)
    return out, rec, world


def test_world_end_to_end(world_written: tuple[Path, Recording, Any]) -> None:
    """Through the tables alone (LiDAR -> ego(t_lidar) -> global -> ego(t_cam) -> camera), each
    projected point's camera ray hits the world at the point's camera z (±1 mm), for points on
    static geometry that the camera sees."""
    out, _, world = world_written
    t = tables(out)
    cs = {r["token"]: r for r in t["calibrated_sensor"]}
    ego = {r["token"]: r for r in t["ego_pose"]}
    sd = t["sample_data"]
    cams = [r for r in sd if r["fileformat"] == "jpg"]
    lids = [r for r in sd if r["fileformat"] == "pcd"]
    moving = [i for i, m in world.moving_flags().items() if m]
    n_static = n_match = 0
    for r_c, r_l in zip(cams, lids, strict=True):
        g_l = rt(ego[r_l["ego_pose_token"]]) @ rt(cs[r_l["calibrated_sensor_token"]])
        g_c = rt(ego[r_c["ego_pose_token"]]) @ rt(cs[r_c["calibrated_sensor_token"]])
        assert r_l["timestamp"] - r_c["timestamp"] == nuscenes.rig().lidar.time_offset_us
        pts = np.fromfile(out / r_l["filename"], dtype="<f4").reshape(-1, 5)[:, :3]
        world_pts = pts.astype(np.float64) @ g_l[:3, :3].T + g_l[:3, 3]
        seg = world_pts - g_l[:3, 3]
        hits = world.raycast(g_l[:3, 3], seg, (r_l["timestamp"] - T0) / 1e6)
        np.testing.assert_allclose(hits.distance, np.linalg.norm(seg, axis=1), atol=1e-3)
        c_w = np.linalg.inv(g_c)
        p = world_pts @ c_w[:3, :3].T + c_w[:3, 3]
        k = np.array(cs[r_c["calibrated_sensor_token"]]["camera_intrinsic"])
        z = p[:, 2]
        zs = np.where(z > 0, z, 1)
        u, v = (p @ k.T)[:, 0] / zs, (p @ k.T)[:, 1] / zs
        inside = (
            (z > 0.5)
            & (u > -0.5)
            & (u < r_c["width"] - 0.5)
            & (v > -0.5)
            & (v < r_c["height"] - 0.5)
            & ~np.isin(hits.instance, moving)
        )
        ray = np.linalg.solve(k, np.stack([u, v, np.ones_like(u)])[:, inside]).T
        ray_w = ray @ g_c[:3, :3].T
        h = world.raycast(g_c[:3, 3], ray_w, (r_c["timestamp"] - T0) / 1e6)
        static = ~np.isin(h.instance, moving)
        z_hit = h.distance / np.linalg.norm(ray_w, axis=1)
        zi = z[inside]
        assert np.all(z_hit[static] <= zi[static] + 1e-3)  # never behind the surface
        n_static += int(static.sum())
        n_match += int((np.abs(z_hit - zi) <= 1e-3)[static].sum())
    assert n_static > 300
    assert n_match > 0.8 * n_static


@pytest.mark.devkit
def test_devkit_on_world_recording(world_written: tuple[Path, Recording, Any]) -> None:
    """The devkit on a tree recorded in the procedural world: same projections as the
    recording's own poses give (1e-3 px)."""
    if not DEVKIT_PY.exists():
        pytest.skip(f"{DEVKIT_PY} is absent; build it with `bash .ci/devkit-env.sh`")
    out, rec, _ = world_written
    proc = subprocess.run(
        [str(DEVKIT_PY), str(CHECK), str(out), nuscenes.VERSION],
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    res = json.loads(proc.stdout.strip().splitlines()[-1])
    assert res["n_samples"] == 2
    for s, j in zip(res["samples"], (0, 6), strict=True):
        uv, z = expected_projection(rec, j)
        assert len(uv) > 100
        np.testing.assert_allclose(np.array(s["uv"]), uv, atol=1e-3, rtol=0)
        np.testing.assert_allclose(np.array(s["depth"]), z, atol=1e-4, rtol=0)
