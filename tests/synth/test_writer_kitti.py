"""The synthetic KITTI raw / depth-benchmark writer: syntax, pykitti, exact geometry."""

from __future__ import annotations

import dataclasses
import datetime as dt
import re
import time
from pathlib import Path

import cv2
import numpy as np
import pykitti
import pytest
from kitti_fake_world import START_US, raycast, record

from dstdata.errors import UsageError
from dstdata.synth.recording import CameraSpec, Recording
from dstdata.synth.writers import get_writer, kitti
from dstdata.types import Pose

SIZE = (160, 48)
DATE = "2011_09_26"
TRAIN, TEST = f"{DATE}_drive_0001_sync", f"{DATE}_drive_0002_sync"
N_TRAIN, N_TEST = 12, 4
FAST_AZ = 0.72  # degrees: a 4× coarser sweep than the HDL-64E preset keeps tests fast


def read_calib_strict(path: Path) -> dict[str, np.ndarray]:
    """monodepth2's ``read_calib_file``: split on the first ':', cast only all-numeric values."""
    float_chars = set("0123456789.e+- ")
    data: dict[str, np.ndarray] = {}
    for line in path.read_text().splitlines():
        key, value = line.split(":", 1)
        value = value.strip()
        if float_chars.issuperset(value):
            data[key] = np.array([float(x) for x in value.split(" ")])
    return data


@pytest.fixture(scope="module")
def written(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[Recording], list[Path]]:
    preset = kitti.rig(size=SIZE)
    recs = [
        record(preset, seed=1, n_frames=N_TRAIN, name="a", azimuth_step_deg=FAST_AZ),
        record(preset, seed=2, n_frames=N_TEST, name="b", azimuth_step_deg=FAST_AZ),
    ]
    out = tmp_path_factory.mktemp("kitti")
    return out, recs, kitti.write(recs, out)


# ----------------------------------------------------------------------------------- rig


def test_rig_is_the_native_kitti_rig() -> None:
    preset = kitti.rig()
    c2, c3 = preset.cameras
    assert (c2.name, c3.name) == ("image_02", "image_03")
    k = c2.intrinsics
    assert (k.fx, k.fy, k.width, k.height) == (721.5377, 721.5377, 1242, 375)
    assert k.cx == pytest.approx(609.5593)
    assert k.cy == pytest.approx(172.854)
    offset = c2.vehicle_T_camera.inverse() @ c3.vehicle_T_camera
    assert np.allclose(offset.rotation, np.eye(3))
    assert offset.translation[0] == pytest.approx(0.5327, abs=1e-3)  # cam 3 right of cam 2
    assert c2.vehicle_T_camera.translation[2] == pytest.approx(1.65)
    assert preset.lidar.vehicle_T_lidar.translation[2] == pytest.approx(1.73)
    assert len(preset.lidar.elevations_deg) == 64
    assert preset.fps == 10.0
    assert preset.camera_height_m == 1.65
    assert get_writer("kitti") is kitti


def test_rig_overrides() -> None:
    small = kitti.rig(size=(621, 188)).cameras[0].intrinsics
    assert small.fov_x_deg == pytest.approx(kitti.rig().cameras[0].intrinsics.fov_x_deg)
    assert kitti.rig(fov_deg=90.0).cameras[0].intrinsics.fov_x_deg == pytest.approx(90.0)
    assert kitti.rig(fx=500.0).cameras[1].intrinsics.fx == 500.0
    high = kitti.rig(camera_height_m=2.0)
    assert high.cameras[0].vehicle_T_camera.translation[2] == pytest.approx(2.0)
    assert high.lidar.vehicle_T_lidar.translation[2] == pytest.approx(2.08)
    for bad in ({"fov_deg": 80.0, "fx": 700.0}, {"fov_deg": 190.0}, {"fx": -1.0},
                {"size": (0, 10)}, {"camera_height_m": -1.0}):
        with pytest.raises(UsageError):
            kitti.rig(**bad)  # type: ignore[arg-type]


# -------------------------------------------------------------------------------- syntax


CAM_KEYS = ["calib_time", "corner_dist"] + [
    f"{key}_{i:02d}"
    for i in range(4)
    for key in ("S", "K", "D", "R", "T", "S_rect", "R_rect", "P_rect")
]
NUMBER = r"-?\d\.\d{6}e[+-]\d\d"


def test_calibration_files_have_the_real_syntax(written) -> None:
    out, _, _ = written
    date = out / DATE
    expected = {
        "calib_cam_to_cam.txt": CAM_KEYS,
        "calib_velo_to_cam.txt": ["calib_time", "R", "T", "delta_f", "delta_c"],
        "calib_imu_to_velo.txt": ["calib_time", "R", "T"],
    }
    for name, keys in expected.items():
        text = (date / name).read_text()
        assert text.endswith("\n")
        assert "\n\n" not in text
        assert "\t" not in text
        lines = text.splitlines()
        assert [line.split(":", 1)[0] for line in lines] == keys
        assert re.fullmatch(r"calib_time: \d\d-[A-Z][a-z]{2}-\d{4} \d\d:\d\d:\d\d", lines[0])
        for line in lines[1:]:
            assert re.fullmatch(rf"\w+: {NUMBER}( {NUMBER})*", line), line
    cam = read_calib_strict(date / "calib_cam_to_cam.txt")
    assert cam["S_rect_02"].tolist() == list(SIZE)
    assert len(cam["P_rect_02"]) == 12
    assert len(cam["K_03"]) == 9
    assert len(cam["D_01"]) == 5
    r_rect = cam["R_rect_00"].reshape(3, 3)
    assert np.abs(r_rect @ r_rect.T - np.eye(3)).max() < 1e-6
    assert np.abs(r_rect - np.eye(3)).max() > 1e-3  # a real rectifying rotation, not I
    p2 = cam["P_rect_02"].reshape(3, 4)
    assert p2[2, 3] == pytest.approx(2.745884e-03)
    assert p2[1, 3] != 0


def test_drive_layout_timestamps_and_oxts(written) -> None:
    out, _recs, files = written
    assert all(f.is_file() for f in files)
    assert len(set(files)) == len(files)
    drive = out / DATE / TEST
    stamp = re.compile(r"\d{4}-\d\d-\d\d \d\d:\d\d:\d\d\.\d{9}")
    for rel in ("image_02", "image_03", "oxts", "velodyne_points"):
        lines = (drive / rel / "timestamps.txt").read_text().splitlines()
        assert len(lines) == N_TEST
        assert all(stamp.fullmatch(s) for s in lines)
    for rel in ("timestamps_start.txt", "timestamps_end.txt"):
        assert (drive / "velodyne_points" / rel).is_file()
    names = sorted(p.name for p in (drive / "image_02" / "data").iterdir())
    assert names == [f"{i:010d}.png" for i in range(N_TEST)]
    assert sorted(p.name for p in (drive / "velodyne_points" / "data").iterdir()) == [
        f"{i:010d}.bin" for i in range(N_TEST)
    ]
    fields = (drive / "oxts" / "data" / "0000000002.txt").read_text().split()
    assert len(fields) == 30
    assert all(f == str(int(f)) for f in fields[-5:])
    assert len((drive / "oxts" / "dataformat.txt").read_text().splitlines()) == 30
    assert kitti.timestamp_str(START_US) == "2011-09-26 13:02:25.000000000"


# ------------------------------------------------------------------------------- pykitti


def test_pykitti_reads_calibration_scans_images_and_poses(written) -> None:
    out, recs, _ = written
    rec = recs[1]
    data = pykitti.raw(str(out), DATE, TEST[len(DATE) + 7 : len(DATE) + 11])
    assert len(data) == N_TEST
    c2, c3 = rec.camera("image_02"), rec.camera("image_03")
    v_T_l = rec.lidar.vehicle_T_lidar
    cal = data.calib
    assert np.allclose(cal.K_cam2, c2.intrinsics.matrix(), rtol=1e-6)
    assert np.allclose(cal.K_cam3, c3.intrinsics.matrix(), rtol=1e-6)
    for cam, p_rect in ((c2, cal.P_rect_20), (c3, cal.P_rect_30)):
        cam_T_l = (cam.vehicle_T_camera.inverse() @ v_T_l).matrix
        truth = cam.intrinsics.matrix() @ cam_T_l[:3]
        written_p = p_rect @ cal.R_rect_00 @ cal.T_cam0_velo_unrect
        assert np.allclose(written_p, truth, rtol=1e-6, atol=1e-5)
    true_c2_T_l = (c2.vehicle_T_camera.inverse() @ v_T_l).matrix
    assert np.allclose(cal.T_cam2_velo[:3, :3], true_c2_T_l[:3, :3], atol=1e-6)
    # pykitti keeps only the x term of P's offset column: ≤ 3 mm off, as for real KITTI
    assert np.allclose(cal.T_cam2_velo[:3, 3], true_c2_T_l[:3, 3], atol=5e-3)
    assert cal.b_rgb == pytest.approx(0.5327, abs=2e-3)
    assert np.allclose(cal.T_velo_imu, v_T_l.inverse().matrix, atol=1e-6)
    p0 = rec.frames[0].world_T_vehicle_camera_time.translation
    for i, frame in enumerate(rec.frames):
        assert np.array_equal(data.get_velo(i), frame.lidar.points)
        assert np.array_equal(np.asarray(data.get_cam2(i)), frame.cameras["image_02"].image)
        assert np.array_equal(np.asarray(data.get_cam3(i)), frame.cameras["image_03"].image)
        pose = frame.world_T_vehicle_camera_time
        t_w_imu = data.oxts[i].T_w_imu
        assert np.allclose(t_w_imu[:3, 3], pose.translation - p0, atol=1e-3)
        assert np.allclose(t_w_imu[:3, :3], pose.rotation, atol=1e-6)
        us = frame.cameras["image_02"].timestamp_us
        expect = dt.datetime(1970, 1, 1) + dt.timedelta(microseconds=us)
        assert data.timestamps[i] == expect
    vf = data.oxts[1].packet.vf
    assert vf == pytest.approx(8.0, abs=0.1)  # the fake ego drives at ~8 m/s


# ------------------------------------------------------------------------------ geometry


def _project_monodepth2(date_dir: Path, points: np.ndarray, cam: int) -> np.ndarray:
    cam2cam = read_calib_strict(date_dir / "calib_cam_to_cam.txt")
    velo2cam = read_calib_strict(date_dir / "calib_velo_to_cam.txt")
    m = np.eye(4)
    m[:3, :3] = velo2cam["R"].reshape(3, 3)
    m[:3, 3] = velo2cam["T"]
    r_rect = np.eye(4)
    r_rect[:3, :3] = cam2cam["R_rect_00"].reshape(3, 3)
    p = cam2cam[f"P_rect_0{cam}"].reshape(3, 4) @ r_rect @ m
    hom = np.concatenate([points[:, :3], np.ones((len(points), 1))], axis=1)
    return hom @ p.T  # (u·w, v·w, w)


@pytest.mark.parametrize("camera", ["image_02", "image_03"])
def test_lidar_projects_exactly_onto_the_rendered_ray(written, camera: str) -> None:
    out, recs, _ = written
    rec = recs[1]
    spec = rec.camera(camera)
    k = spec.intrinsics
    checked = 0
    for frame in rec.frames:
        q = _project_monodepth2(out / DATE, frame.lidar.points.astype(float), int(camera[-1]))
        w = q[:, 2]
        uv = q[:, :2] / w[:, None]
        inside = (w > 0.5) & (uv[:, 0] > -0.5) & (uv[:, 0] < k.width - 0.5)
        inside &= (uv[:, 1] > -0.5) & (uv[:, 1] < k.height - 0.5)
        # the same points through the Recording's own poses
        render = frame.cameras[camera]
        cam_T_l = render.world_T_camera.inverse() @ frame.lidar.world_T_lidar
        p_cam = cam_T_l.apply(frame.lidar.points[:, :3].astype(float))
        assert np.abs(w[inside] - p_cam[inside, 2]).max() < 1e-4  # third coord = camera z
        uv_true = p_cam[:, :2] / p_cam[:, 2:] * [k.fx, k.fy] + [k.cx, k.cy]
        assert np.abs(uv[inside] - uv_true[inside]).max() < 1e-3
        # cast the written pixel's ray into the world: it must hit at the point's camera z
        d_cam = np.stack([(uv[inside, 0] - k.cx) / k.fx, (uv[inside, 1] - k.cy) / k.fy,
                          np.ones(int(inside.sum()))], axis=1)
        w_T_c = render.world_T_camera
        t_s = (render.timestamp_us - START_US) * 1e-6
        z_hit, _, _ = raycast(w_T_c.translation[None], d_cam @ w_T_c.rotation.T, t_s)
        err = np.abs(z_hit - w[inside])
        # occlusion (LiDAR–camera parallax) hides a few points behind nearer surfaces
        assert np.mean(err < 1e-3) > 0.97
        assert np.median(err) < 1e-4
        checked += int(inside.sum())
    assert checked > 1000


# ------------------------------------------------------------------------ depth benchmark


def _nearest_point_map(rec: Recording, i: int, camera: str) -> np.ndarray:
    """velodyne_raw by brute force: each pixel keeps the nearest forward point's camera z."""
    frame, spec = rec.frames[i], rec.camera(camera)
    k = spec.intrinsics
    pts = frame.lidar.points[frame.lidar.points[:, 0] > 0, :3].astype(float)
    cam_T_l = frame.cameras[camera].world_T_camera.inverse() @ frame.lidar.world_T_lidar
    p = cam_T_l.apply(pts)
    p = p[p[:, 2] > 0.1]
    u = np.rint(k.fx * p[:, 0] / p[:, 2] + k.cx).astype(int)
    v = np.rint(k.fy * p[:, 1] / p[:, 2] + k.cy).astype(int)
    out = np.full((k.height, k.width), np.inf)
    for uu, vv, z in zip(u, v, p[:, 2], strict=True):
        if 0 <= uu < k.width and 0 <= vv < k.height:
            out[vv, uu] = min(out[vv, uu], z)
    out[np.isinf(out)] = 0
    return out


def test_annotated_depth_benchmark_layout_and_values(written) -> None:
    out, recs, _ = written
    for rec, split, drive, frames in (
        (recs[0], "train", TRAIN, range(5, N_TRAIN - 5)),  # benchmark skips 5 at each end
        (recs[1], "val", TEST, range(N_TEST)),  # short drive: every frame
    ):
        for camera in ("image_02", "image_03"):
            gt_dir = out / split / drive / "proj_depth" / "groundtruth" / camera
            raw_dir = out / split / drive / "proj_depth" / "velodyne_raw" / camera
            assert sorted(p.name for p in gt_dir.iterdir()) == [f"{i:010d}.png" for i in frames]
            for i in frames:
                gt = cv2.imread(str(gt_dir / f"{i:010d}.png"), cv2.IMREAD_UNCHANGED)
                raw = cv2.imread(str(raw_dir / f"{i:010d}.png"), cv2.IMREAD_UNCHANGED)
                assert gt.dtype == np.uint16
                assert gt.shape == (SIZE[1], SIZE[0])
                exact = rec.frames[i].cameras[camera].depth
                valid = gt > 0
                assert np.abs(gt[valid] / 256.0 - exact[valid]).max() <= 1 / 512 + 1e-6
                assert valid.sum() > (raw > 0).sum() > 0.05 * raw.size  # denser than one sweep
                assert not (gt[exact == 0] > 0).any()  # no depth in the sky
                expect = _nearest_point_map(rec, i, camera)
                assert np.array_equal(raw > 0, expect > 0)
                assert np.abs(raw / 256.0 - expect).max() <= 1 / 512 + 1e-6
    assert not (out / "train" / TEST).exists()
    assert not (out / DATE / "proj_depth").exists()


def test_split_files(written) -> None:
    out, _, _ = written
    splits = out / "splits"
    eigen = (splits / "eigen" / "test_files.txt").read_text().splitlines()
    assert eigen == [f"{DATE}/{TEST} {i:010d} l" for i in range(N_TEST)]
    bench = (splits / "eigen_benchmark" / "test_files.txt").read_text().splitlines()
    assert bench == [f"{DATE}/{TEST} {i} l" for i in range(N_TEST)]
    train = (splits / "eigen_zhou" / "train_files.txt").read_text().splitlines()
    val = (splits / "eigen_zhou" / "val_files.txt").read_text().splitlines()
    assert val == [f"{DATE}/{TRAIN} 1 l", f"{DATE}/{TRAIN} 1 r"]
    assert train[:2] == [f"{DATE}/{TRAIN} 2 l", f"{DATE}/{TRAIN} 2 r"]
    frames = {int(line.split()[1]) for line in train + val}
    assert frames == set(range(1, N_TRAIN - 1))  # every line has both temporal neighbours
    for line in train + val + bench:
        folder, frame, side = line.split(" ")
        assert re.fullmatch(r"[1-9]\d*|0", frame)
        assert side in "lr"
        cam = "image_02" if side == "l" else "image_03"
        assert (out / folder / cam / "data" / f"{int(frame):010d}.png").is_file()


# --------------------------------------------------------------------- determinism, errors


def _bytes(root: Path) -> dict[str, bytes]:
    files = sorted(p for p in root.rglob("*") if p.is_file())
    return {str(p.relative_to(root)): p.read_bytes() for p in files}


def test_same_seed_same_bytes_two_seeds_differ(tmp_path: Path) -> None:
    preset = kitti.rig(size=(64, 24))
    outs = []
    for run, seed in enumerate((5, 5, 6)):
        out = tmp_path / str(run)
        kitti.write([record(preset, seed=seed, n_frames=3, azimuth_step_deg=2.0)], out)
        outs.append(_bytes(out))
    assert outs[0] == outs[1]
    assert outs[0].keys() == outs[2].keys()
    differ = [k for k in outs[0] if outs[0][k] != outs[2][k]]
    assert any(k.endswith(".png") for k in differ)
    assert any(k.endswith(".bin") for k in differ)


def test_bad_recordings_raise_usage_error(tmp_path: Path) -> None:
    preset = kitti.rig(size=(32, 16))
    rec = record(preset, seed=0, n_frames=1, azimuth_step_deg=5.0)
    with pytest.raises(UsageError, match="no recordings"):
        kitti.write([], tmp_path)
    renamed = dataclasses.replace(
        rec, cameras=tuple(dataclasses.replace(c, name=c.name + "x") for c in rec.cameras)
    )
    with pytest.raises(UsageError, match="image_02"):
        kitti.write([renamed], tmp_path)
    c2, c3 = rec.cameras
    tilt = Pose.from_rt(cv2.Rodrigues(np.array([0.0, 0.01, 0.0]))[0], [0, 0, 0])
    rotated = dataclasses.replace(
        rec, cameras=(c2, CameraSpec(c3.name, c3.intrinsics, c3.vehicle_T_camera @ tilt))
    )
    with pytest.raises(UsageError, match="rotated"):
        kitti.write([rotated], tmp_path)
    other = record(kitti.rig(size=(32, 16), camera_height_m=1.5), seed=0, n_frames=1,
                   azimuth_step_deg=5.0)
    with pytest.raises(UsageError, match="share date"):
        kitti.write([rec, other], tmp_path)


def test_native_size_twenty_frames_timing(tmp_path: Path, record_property) -> None:
    """20 frames at 1242×375 (two rendered frames repeated, re-timed); time is reported only."""
    base = record(kitti.rig(), seed=3, n_frames=2)
    frames = []
    for i in range(20):
        src = base.frames[i % 2]
        us = START_US + i * 100_000
        cams = {n: dataclasses.replace(c, timestamp_us=us) for n, c in src.cameras.items()}
        lidar = dataclasses.replace(src.lidar, timestamp_us=us)
        frames.append(dataclasses.replace(src, index=i, cameras=cams, lidar=lidar))
    rec = dataclasses.replace(base, frames=tuple(frames))
    t0 = time.perf_counter()
    files = kitti.write([rec], tmp_path)
    seconds = time.perf_counter() - t0
    record_property("kitti_write_20_native_frames_s", round(seconds, 2))
    print(f"KITTI: 20 native frames written in {seconds:.1f} s")
    assert len(list((tmp_path / "val" / TRAIN / "proj_depth" / "groundtruth").rglob("*.png"))) == 20
    assert len(files) > 100


# ------------------------------------------------------------- end to end, procedural world


def test_world_end_to_end_read_back_with_pykitti(tmp_path: Path) -> None:
    """World → record_drive → write → pykitti; every camera pose is rebuilt from the written
    oxts + calibration alone (plus the first pose, which KITTI does not store), each LiDAR point
    projected with ``P_rect_02 · R_rect_00 · [R|T]`` is cast back into the world along its
    pixel ray and must hit at the point's camera z (±1 mm) unless something nearer occludes
    it, and the annotated depth equals the world's depth at its pixels."""
    from dstdata.synth.drive import record_drive
    from dstdata.synth.world import World

    world = World.generate(5)
    preset = kitti.rig(size=(310, 94))
    rec = record_drive(
        world, name="e2e", seed=5, cameras=preset.cameras,
        # an instantaneous sweep: the raw scans, read back by pykitti, lie on the world as it is
        # at the frame time (rotating sweeps: tests/sources/test_kitti_compensation.py)
        lidar=dataclasses.replace(preset.lidar, azimuth_step_deg=0.72, sweep_us=0), n_frames=3,
        fps=preset.fps, speed_mps=preset.speed_mps, camera_height_m=preset.camera_height_m,
        start_timestamp_us=START_US, start_x_m=60.0,
    )
    kitti.write([rec], tmp_path)
    data = pykitti.raw(str(tmp_path), DATE, "0001")
    cal = data.calib
    p2 = cal.P_rect_20
    k = p2[:, :3]
    t2 = np.linalg.solve(k, p2[:, 3])  # the full rectified offset of cam 2 (not pykitti's x)
    cam2_T_velo = np.eye(4)
    cam2_T_velo[:3, 3] = t2
    cam2_T_velo = cam2_T_velo @ cal.R_rect_00 @ cal.T_cam0_velo_unrect
    cam2_T_imu = cam2_T_velo @ cal.T_velo_imu
    origin = rec.frames[0].world_T_vehicle_camera_time.translation
    w, h = preset.cameras[0].intrinsics.size
    n_in = n_match = 0
    for i in range(len(rec.frames)):
        t_s = i / preset.fps
        w_T_imu = data.oxts[i].T_w_imu.copy()
        w_T_imu[:3, 3] += origin
        w_T_c2 = w_T_imu @ np.linalg.inv(cam2_T_imu)
        assert np.allclose(w_T_c2, rec.frames[i].cameras["image_02"].world_T_camera.matrix,
                           atol=1e-5)
        velo = data.get_velo(i)
        # the scan lies on the world's surfaces
        w_T_velo = w_T_imu @ np.linalg.inv(cal.T_velo_imu)
        pts_w = velo[:, :3].astype(float) @ w_T_velo[:3, :3].T + w_T_velo[:3, 3]
        seg = pts_w - w_T_velo[:3, 3]
        hits = world.raycast(w_T_velo[:3, 3], seg, t_s)
        np.testing.assert_allclose(hits.distance, np.linalg.norm(seg, axis=1), atol=1e-3)
        # project with the written calibration, cast the pixel ray back
        q = _project_monodepth2(tmp_path / DATE, velo.astype(float), 2)
        z = q[:, 2]
        zs = np.where(z > 0, z, 1.0)
        u, v = q[:, 0] / zs, q[:, 1] / zs
        inside = (z > 0.5) & (u > -0.5) & (u < w - 0.5) & (v > -0.5) & (v < h - 0.5)
        ray_c = np.stack([(u - k[0, 2]) / k[0, 0], (v - k[1, 2]) / k[1, 1], np.ones_like(u)], 1)
        ray_w = ray_c[inside] @ w_T_c2[:3, :3].T
        hit = world.raycast(w_T_c2[:3, 3], ray_w, t_s)
        z_hit = hit.distance / np.linalg.norm(ray_w, axis=1)
        assert np.all(z_hit <= z[inside] + 1e-3)  # never behind the point
        n_in += int(inside.sum())
        n_match += int((np.abs(z_hit - z[inside]) <= 1e-3).sum())
        # annotated depth = the world's z at the pixel centre
        gt = cv2.imread(str(tmp_path / "val" / f"{DATE}_drive_0001_sync" / "proj_depth" /
                            "groundtruth" / "image_02" / f"{i:010d}.png"), cv2.IMREAD_UNCHANGED)
        vv, uu = np.nonzero(gt)
        assert len(vv) > 0.05 * gt.size
        pix = np.stack([(uu - k[0, 2]) / k[0, 0], (vv - k[1, 2]) / k[1, 1],
                        np.ones(len(uu))], 1) @ w_T_c2[:3, :3].T
        exact = world.raycast(w_T_c2[:3, 3], pix, t_s).distance / np.linalg.norm(pix, axis=1)
        assert np.abs(gt[vv, uu] / 256.0 - exact).max() <= 1 / 512 + 1e-4
    assert n_in > 1000
    assert n_match > 0.97 * n_in  # occlusion by LiDAR–camera parallax is rare
