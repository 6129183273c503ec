"""The synthetic DDAD (DGP) writer: layout, field names vs the real sample, geometry, determinism.

The geometry tests read the written JSON back with plain ``json`` and compose the poses with
their own code (no dstdata pose helpers), so a convention slip in the writer shows up.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest

from dstdata.errors import PoseError, UsageError
from dstdata.synth.recording import (
    CameraRender,
    LidarScan,
    LidarSpec,
    RecordedFrame,
    Recording,
)
from dstdata.synth.writers import ddad, get_writer
from dstdata.types import Pose

REAL = Path(__file__).resolve().parents[3] / "shared" / "realdata" / "ddad_dgp"
WALL_X = 40.0  # the hand-made world: ground z = 0 and a wall x = WALL_X (world frame)


# --------------------------------------------------------------------------------------------
# A hand-made recording over an analytic world (ground plane + wall)


def world_T_vehicle(t_s: float) -> Pose:
    yaw = 0.04 * t_s
    c, s = math.cos(yaw), math.sin(yaw)
    return Pose.from_rt([[c, -s, 0], [s, c, 0], [0, 0, 1]], [3.0 + 10.0 * t_s, 0.3 * t_s, 0.0])


def hit_world(origins: np.ndarray, dirs: np.ndarray) -> np.ndarray:
    """Ray parameter to the nearest of ground z=0 and wall x=WALL_X along each direction."""
    with np.errstate(divide="ignore", invalid="ignore"):
        t_ground = np.where(dirs[:, 2] < 0, -origins[:, 2] / dirs[:, 2], np.inf)
        t_wall = np.where(dirs[:, 0] > 0, (WALL_X - origins[:, 0]) / dirs[:, 0], np.inf)
    return np.minimum(t_ground, t_wall)


def make_recording(seed: int, n_frames: int = 3, name: str = "drive0") -> Recording:
    preset = ddad.rig(size=(242, 152), cameras=["CAMERA_01", "CAMERA_05"])
    lidar = LidarSpec(
        vehicle_T_lidar=preset.lidar.vehicle_T_lidar,
        elevations_deg=tuple(np.linspace(-20.0, 2.0, 12)),
        azimuth_step_deg=3.0,
        min_range_m=1.0,
        max_range_m=200.0,
        time_offset_us=preset.lidar.time_offset_us,
    )
    rng = np.random.default_rng(seed)
    t0 = 15_616_458_249_936_530
    frames = []
    el = np.radians(np.array(lidar.elevations_deg))
    az = np.radians(np.arange(0.0, 360.0, lidar.azimuth_step_deg))
    e, a = np.meshgrid(el, az, indexing="ij")
    d_lidar = np.stack([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)], -1).reshape(-1, 3)
    ring = np.repeat(np.arange(len(el), dtype=np.uint8), len(az))
    for i in range(n_frames):
        t_cam = t0 + round(i * 1e6 / preset.fps)
        t_lid = t_cam + lidar.time_offset_us
        wv_c, wv_l = world_T_vehicle((t_cam - t0) / 1e6), world_T_vehicle((t_lid - t0) / 1e6)
        w_l = wv_l @ lidar.vehicle_T_lidar
        o = np.broadcast_to(w_l.translation, d_lidar.shape)
        dist = hit_world(o, d_lidar @ w_l.rotation.T)
        keep = np.isfinite(dist) & (dist < lidar.max_range_m)
        pts = np.zeros((int(keep.sum()), 4), np.float32)
        pts[:, :3] = d_lidar[keep] * dist[keep, None]
        pts[:, 3] = rng.integers(0, 256, len(pts)) / 255.0
        cams = {}
        for spec in preset.cameras:
            k = spec.intrinsics
            cams[spec.name] = CameraRender(
                spec.name,
                t_cam,
                wv_c @ spec.vehicle_T_camera,
                rng.integers(0, 256, (k.height, k.width, 3), dtype=np.uint8),
                np.zeros((k.height, k.width), np.float32),
                np.zeros((k.height, k.width), np.uint8),
                np.zeros((k.height, k.width), np.uint16),
            )
        frames.append(RecordedFrame(i, cams, LidarScan(t_lid, w_l, pts, ring[keep]), wv_c, wv_l))
    return Recording(
        name, seed, preset.fps, preset.cameras, lidar, tuple(frames), preset.camera_height_m, t0
    )


# --------------------------------------------------------------------------------------------
# Independent reading helpers


def pose_matrix(p: dict[str, Any]) -> np.ndarray:
    """4x4 from a DGP pose {rotation {qw,qx,qy,qz}, translation {x,y,z}}, own quaternion maths."""
    q = p["rotation"]
    w, x, y, z = q["qw"], q["qx"], q["qy"], q["qz"]
    n = math.sqrt(w * w + x * x + y * y + z * z)
    w, x, y, z = w / n, x / n, y / n, z / n
    m = np.eye(4)
    m[:3, :3] = [
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ]
    t = p["translation"]
    m[:3, 3] = [t["x"], t["y"], t["z"]]
    return m


def load(out: Path) -> tuple[dict[str, Any], Path, dict[str, Any], dict[str, Any]]:
    ds = json.loads((out / ddad.DATASET_JSON).read_text())
    scene_path = out / ds["scene_splits"]["0"]["filenames"][0]
    scene = json.loads(scene_path.read_text())
    calib_key = scene["samples"][0]["calibration_key"]
    calib = json.loads((scene_path.parent / "calibration" / f"{calib_key}.json").read_text())
    return ds, scene_path, scene, calib


def key_sets(obj: Any, prefix: str = "") -> set[str]:
    """Every key path of a JSON object (list items merged), e.g. ``datum.image.pose``."""
    out: set[str] = set()
    if isinstance(obj, dict):
        for k, v in obj.items():
            if prefix.rstrip(".").endswith(("annotations", "ontologies", "scene_splits")):
                k = "<id>"
            out.add(prefix + k)
            out |= key_sets(v, prefix + k + ".")
    elif isinstance(obj, list):
        for v in obj:
            out |= key_sets(v, prefix)
    return out


@pytest.fixture(scope="module")
def written(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Recording]:
    out = tmp_path_factory.mktemp("ddad")
    rec = make_recording(seed=1)
    files = ddad.write([rec], out, image_format="png")
    assert all(f.is_file() for f in files)
    return out, rec


# --------------------------------------------------------------------------------------------


def test_registry_and_native_rig() -> None:
    assert get_writer("ddad") is ddad
    preset = ddad.rig()
    assert [c.name for c in preset.cameras] == list(ddad.CAMERA_NAMES)
    front = preset.cameras[0]
    assert (front.intrinsics.width, front.intrinsics.height) == (1936, 1216)
    assert front.intrinsics.fx == pytest.approx(2181.53, abs=0.01)
    assert 47.5 < front.intrinsics.fov_x_deg < 48.3  # the paper's DDAD front range
    assert preset.fps == 10.0
    assert preset.lidar.time_offset_us == 90_000
    # Camera axes: CAMERA_01 looks along vehicle +x, CAMERA_09 along -x, both level.
    z01 = front.vehicle_T_camera.rotation[:, 2]
    z09 = preset.cameras[-1].vehicle_T_camera.rotation[:, 2]
    np.testing.assert_allclose(z01, [1, 0, 0], atol=1e-12)
    np.testing.assert_allclose(z09, [-1, 0, 0], atol=1e-12)
    assert front.vehicle_T_camera.translation[2] == pytest.approx(preset.camera_height_m)
    # Overrides.
    small = ddad.rig(size=(640, 384), fov_deg=60.0, camera_height_m=1.4, cameras=["CAMERA_01"])
    k = small.cameras[0].intrinsics
    assert (k.width, k.height) == (640, 384)
    assert k.fov_x_deg == pytest.approx(60.0)
    assert small.cameras[0].vehicle_T_camera.translation[2] == pytest.approx(1.4)
    assert ddad.rig(fx=1000.0).cameras[0].intrinsics.fx == 1000.0
    with pytest.raises(UsageError):
        ddad.rig(fov_deg=60.0, fx=1000.0)
    with pytest.raises(UsageError):
        ddad.rig(cameras=["CAM_FRONT"])


def test_layout(written: tuple[Path, Recording]) -> None:
    out, rec = written
    ds, scene_path, scene, calib = load(out)
    assert list(ds["scene_splits"]) == ["0"]
    assert scene_path.parent.name == "000000"
    assert scene_path.name == f"scene_{hashlib.sha1(scene_path.read_bytes()).hexdigest()}.json"
    calib_key = scene["samples"][0]["calibration_key"]
    calib_file = scene_path.parent / "calibration" / f"{calib_key}.json"
    assert hashlib.sha1(calib_file.read_bytes()).hexdigest() == calib_key
    assert calib["names"] == ["LIDAR", "CAMERA_01", "CAMERA_05"]
    assert calib["intrinsics"][0] == {"cx": 0.0, "cy": 0.0, "fx": 0.0, "fy": 0.0, "skew": 0.0}
    assert pose_matrix(calib["extrinsics"][0]) == pytest.approx(np.eye(4))

    by_key = {d["key"]: d for d in scene["data"]}
    assert len(by_key) == len(scene["data"]) == 3 * len(rec.frames)
    assert len(scene["samples"]) == len(rec.frames)
    for i, (s, f) in enumerate(zip(scene["samples"], rec.frames, strict=True)):
        datums = [by_key[k] for k in s["datum_keys"]]
        assert [d["id"]["name"] for d in datums] == calib["names"]
        assert (
            s["id"]["timestamp"]
            == datums[0]["id"]["timestamp"]
            == ddad.rfc3339(f.lidar.timestamp_us)
        )
        assert s["id"]["index"] == str(i)
        pc = datums[0]["datum"]["point_cloud"]
        assert pc["filename"] == f"point_cloud/LIDAR/{f.lidar.timestamp_us}.npz"
        arr = np.load(scene_path.parent / pc["filename"])
        assert arr.files == ["data"]
        assert arr["data"].dtype == np.float64
        assert arr["data"].shape == f.lidar.points.shape
        for d in datums[1:]:
            img = d["datum"]["image"]
            r = f.cameras[d["id"]["name"]]
            assert img["filename"] == f"rgb/{d['id']['name']}/{r.timestamp_us}.png"
            assert (img["width"], img["height"], img["channels"]) == (242, 152, 3)
            back = cv2.imread(str(scene_path.parent / img["filename"]), cv2.IMREAD_UNCHANGED)
            np.testing.assert_array_equal(back[:, :, ::-1], r.image)  # lossless, RGB order
        # Cameras fire 90 ms before the LiDAR of the same sample.
        assert f.lidar.timestamp_us - f.cameras["CAMERA_01"].timestamp_us == 90_000
    # prev/next chains run per sensor, in time order.
    for name in calib["names"]:
        chain = [d for d in scene["data"] if d["id"]["name"] == name]
        assert chain[0]["prev_key"] == ""
        assert chain[-1]["next_key"] == ""
        for a, b in itertools.pairwise(chain):
            assert a["next_key"] == b["key"]
            assert b["prev_key"] == a["key"]


def test_rfc3339() -> None:
    # The real DDAD pair from formats.md: 2464-11-12T01:04:09.936530Z <-> 15616458249936530.
    assert ddad.rfc3339(15616458249936530) == "2464-11-12T01:04:09.936530Z"
    assert ddad.rfc3339(0) == "1970-01-01T00:00:00Z"
    assert ddad.rfc3339(1_500_000) == "1970-01-01T00:00:01.500Z"


@pytest.mark.skipif(not REAL.is_dir(), reason=(
    "shared/realdata/ddad_dgp is absent: the synthetic DDAD writer's JSON field names go "
    "unchecked against the real DGP sample"
))
def test_field_names_match_real_sample(written: tuple[Path, Recording]) -> None:
    out, _ = written
    real_ds = json.loads((REAL / "scene_dataset_v1.0.json").read_text())
    real_scene = json.loads(next((REAL / "scene_01").glob("scene_*.json")).read_text())
    real_calib = json.loads(next((REAL / "scene_01" / "calibration").glob("*.json")).read_text())
    ds, _, scene, calib = load(out)
    assert key_sets(ds) == key_sets(real_ds)
    assert key_sets(calib) == key_sets(real_calib)
    # Our scene has no annotations, so it has a subset of the real keys, and lacks only those.
    assert key_sets(scene) <= key_sets(real_scene)
    missing = {k for k in key_sets(real_scene) - key_sets(scene) if not k.endswith("<id>")}
    assert missing == set()

    # Value types as protobuf JSON writes them.
    def types(obj: Any, prefix: str = "") -> dict[str, type]:
        if isinstance(obj, dict):
            out: dict[str, type] = {}
            for k, v in obj.items():
                out |= types(v, prefix + k + ".")
            return out
        if isinstance(obj, list):
            return types(obj[0], prefix) if obj else {}
        return {prefix: type(obj)}

    real_t, our_t = types(real_scene), types(scene)
    for k, t in our_t.items():
        assert real_t.get(k, t) is t, k
    real_pc = np.load(next((REAL / "scene_01" / "point_cloud" / "LIDAR").glob("*.npz")))
    ours = scene["data"][0]["datum"]["point_cloud"]["filename"]
    our_pc = np.load(next(out.glob("000000")) / ours)
    assert our_pc.files == real_pc.files == ["data"]
    assert our_pc["data"].dtype == real_pc["data"].dtype
    assert our_pc["data"].shape[1] == real_pc["data"].shape[1] == 4


def test_geometry_is_exact(written: tuple[Path, Recording]) -> None:
    """Project each LiDAR point with the written calibration and per-datum poses; the camera ray
    through the sub-pixel position must hit the (static) world at the point's camera z, ±1 mm."""
    out, _ = written
    _, scene_path, scene, calib = load(out)
    by_key = {d["key"]: d for d in scene["data"]}
    checked = 0
    for s in scene["samples"]:
        datums = [by_key[k] for k in s["datum_keys"]]
        pc = datums[0]["datum"]["point_cloud"]
        pts = np.load(scene_path.parent / pc["filename"])["data"][:, :3]
        world = pts @ pose_matrix(pc["pose"])[:3, :3].T + pose_matrix(pc["pose"])[:3, 3]
        for d in datums[1:]:
            img = d["datum"]["image"]
            k = calib["intrinsics"][calib["names"].index(d["id"]["name"])]
            w_c = pose_matrix(img["pose"])
            cam = (world - w_c[:3, 3]) @ w_c[:3, :3]  # world -> camera
            z = cam[:, 2]
            u = k["fx"] * cam[:, 0] / np.where(z > 0, z, 1) + k["cx"]
            v = k["fy"] * cam[:, 1] / np.where(z > 0, z, 1) + k["cy"]
            inside = (
                (z > 0.5)
                & (u >= -0.5)
                & (u < img["width"] - 0.5)
                & (v >= -0.5)
                & (v < img["height"] - 0.5)
            )
            assert inside.sum() > 20
            ray_cam = np.stack(
                [(u - k["cx"]) / k["fx"], (v - k["cy"]) / k["fy"], np.ones_like(u)], 1
            )
            ray_w = ray_cam[inside] @ w_c[:3, :3].T
            t = hit_world(np.broadcast_to(w_c[:3, 3], ray_w.shape), ray_w)
            np.testing.assert_allclose(t, z[inside], atol=1e-3)  # ray_cam has z = 1: t is depth
            checked += int(inside.sum())
    assert checked > 100


def test_calibration_and_poses_agree(written: tuple[Path, Recording]) -> None:
    """world_T_camera == world_T_vehicle(camera time) · extrinsic; the LiDAR pose is the ego's."""
    _, _, scene, calib = load(written[0])
    rec = written[1]
    by_key = {d["key"]: d for d in scene["data"]}
    for s, f in zip(scene["samples"], rec.frames, strict=True):
        for key in s["datum_keys"][1:]:
            d = by_key[key]
            ext = pose_matrix(calib["extrinsics"][calib["names"].index(d["id"]["name"])])
            expect = f.world_T_vehicle_camera_time.matrix @ ext
            np.testing.assert_allclose(pose_matrix(d["datum"]["image"]["pose"]), expect, atol=1e-12)
        lid = pose_matrix(by_key[s["datum_keys"][0]]["datum"]["point_cloud"]["pose"])
        np.testing.assert_allclose(lid, f.world_T_vehicle_lidar_time.matrix, atol=1e-12)


def test_deterministic_and_seeded(tmp_path: Path, written: tuple[Path, Recording]) -> None:
    out1, _rec = written
    out2, out3 = tmp_path / "a", tmp_path / "b"
    ddad.write([make_recording(seed=1)], out2, image_format="png")
    ddad.write([make_recording(seed=2)], out3, image_format="png")

    def digest(root: Path) -> dict[str, str]:
        return {
            p.relative_to(root).as_posix(): hashlib.sha1(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*"))
            if p.is_file()
        }

    assert digest(out1) == digest(out2)
    d3 = digest(out3)
    assert d3 != digest(out1)
    assert set(d3) != set(digest(out1))  # keys (hence scene file names) depend on the seed


def test_splits_and_errors(tmp_path: Path) -> None:
    recs = [make_recording(seed=s, n_frames=1, name=f"d{s}") for s in range(4)]
    ddad.write(recs, tmp_path / "four")  # JPEG by default
    ds = json.loads((tmp_path / "four" / ddad.DATASET_JSON).read_text())
    assert {k: len(v["filenames"]) for k, v in ds["scene_splits"].items()} == {"0": 3, "1": 1}
    assert ds["scene_splits"]["1"]["filenames"][0].startswith("000003/scene_")
    assert list((tmp_path / "four" / "000000" / "rgb" / "CAMERA_01").glob("*.jpg"))
    with pytest.raises(UsageError):
        ddad.write([], tmp_path / "none")
    with pytest.raises(UsageError):
        ddad.write(recs[:1], tmp_path / "x", image_format="bmp")
    with pytest.raises(UsageError):
        ddad.write(recs[:1], tmp_path / "x", splits={"d0": "holdout"})
    bad = recs[0]
    f = bad.frames[0]
    broken = RecordedFrame(
        f.index, f.cameras, f.lidar, f.world_T_vehicle_camera_time, world_T_vehicle(5.0)
    )
    with pytest.raises(PoseError):
        ddad.write(
            [
                Recording(
                    bad.name,
                    bad.seed,
                    bad.fps,
                    bad.cameras,
                    bad.lidar,
                    (broken,),
                    bad.camera_height_m,
                )
            ],
            tmp_path / "y",
        )


# --------------------------------------------------------------------------------------------
# End to end: World -> record_drive -> write -> read back -> World.raycast


def test_world_end_to_end(tmp_path: Path) -> None:
    """Each LiDAR point, projected with the written calibration and per-datum poses, lands where
    the camera ray hits the world at the point's camera z (±1 mm), for points on static
    geometry that the camera sees (the LiDAR fires 90 ms after the camera; the ego moves)."""
    from dstdata.synth.drive import record_drive
    from dstdata.synth.world import World

    world = World.generate(5)
    preset = ddad.rig(size=(484, 304), cameras=["CAMERA_01", "CAMERA_09"])
    lidar = LidarSpec(
        preset.lidar.vehicle_T_lidar,
        tuple(np.linspace(-25.0, 5.0, 16)),
        1.0,
        preset.lidar.min_range_m,
        preset.lidar.max_range_m,
        preset.lidar.time_offset_us,
    )
    t0 = 15_616_458_249_936_530
    rec = record_drive(
        world,
        name="e2e",
        seed=5,
        cameras=preset.cameras,
        lidar=lidar,
        n_frames=2,
        fps=preset.fps,
        speed_mps=preset.speed_mps,
        camera_height_m=preset.camera_height_m,
        start_timestamp_us=t0,
        start_x_m=60.0,
    )
    out = tmp_path / "ddad"
    ddad.write([rec], out)
    _, scene_path, scene, calib = load(out)
    by_key = {d["key"]: d for d in scene["data"]}
    moving = {i for i, m in world.moving_flags().items() if m}
    n_static = n_match = 0
    for s in scene["samples"]:
        datums = [by_key[k] for k in s["datum_keys"]]
        pc = datums[0]["datum"]["point_cloud"]
        t_lidar = (int(Path(pc["filename"]).stem) - t0) / 1e6
        w_v = pose_matrix(pc["pose"])
        world_pts = np.load(scene_path.parent / pc["filename"])["data"][:, :3] @ w_v[:3, :3].T
        world_pts += w_v[:3, 3]
        # The points lie on the world's surfaces at the LiDAR's time (its origin from the rig).
        origin = (w_v @ lidar.vehicle_T_lidar.matrix)[:3, 3]
        seg = world_pts - origin
        rng = np.linalg.norm(seg, axis=1)
        hits = world.raycast(origin, seg, t_lidar)
        np.testing.assert_allclose(hits.distance, rng, atol=1e-3)
        lidar_moving = np.isin(hits.instance, list(moving))
        for d in datums[1:]:
            img = d["datum"]["image"]
            k = calib["intrinsics"][calib["names"].index(d["id"]["name"])]
            w_c = pose_matrix(img["pose"])
            t_cam = (int(Path(img["filename"]).stem) - t0) / 1e6
            cam = (world_pts - w_c[:3, 3]) @ w_c[:3, :3]
            z = cam[:, 2]
            zs = np.where(z > 0, z, 1)
            u, v = k["fx"] * cam[:, 0] / zs + k["cx"], k["fy"] * cam[:, 1] / zs + k["cy"]
            inside = (
                (z > 0.5)
                & (u > -0.5)
                & (u < img["width"] - 0.5)
                & (v > -0.5)
                & (v < img["height"] - 0.5)
                & ~lidar_moving
            )
            ray = np.stack([(u - k["cx"]) / k["fx"], (v - k["cy"]) / k["fy"], np.ones_like(u)], 1)
            ray_w = ray[inside] @ w_c[:3, :3].T
            h = world.raycast(w_c[:3, 3], ray_w, t_cam)
            static = ~np.isin(h.instance, list(moving))
            z_hit = h.distance / np.linalg.norm(ray_w, axis=1)  # ray has camera z = 1
            zi = z[inside]
            # Never behind the surface; equal to 1 mm unless something nearer occludes it.
            assert np.all(z_hit[static] <= zi[static] + 1e-3)
            n_static += int(static.sum())
            n_match += int((np.abs(z_hit - zi) <= 1e-3)[static].sum())
    assert n_static > 300
    assert n_match > 0.8 * n_static
