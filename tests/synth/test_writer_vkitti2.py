"""The synthetic Virtual KITTI 2 writer: layout, headers, depth/segmentation encodings, poses."""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
from kitti_fake_world import CAR_ID, START_US, TRUCK_ID, record
from PIL import Image

from dstdata.errors import UsageError
from dstdata.synth.recording import Recording
from dstdata.synth.writers import get_writer, vkitti2

SIZE = (160, 48)
N = 3
SCENE = "Scene01/clone"
# formats.md §2.3, copied literally (not imported) so a typo in the writer fails here
HEADERS = {
    "intrinsic.txt": "frame cameraID K[0,0] K[1,1] K[0,2] K[1,2]",
    "extrinsic.txt": "frame cameraID r1,1 r1,2 r1,3 t1 r2,1 r2,2 r2,3 t2 r3,1 r3,2 r3,3 t3 0 0 0 1",
    "bbox.txt": "frame cameraID trackID left right top bottom number_pixels truncation_ratio "
    "occupancy_ratio isMoving",
    "info.txt": "trackID label model color",
    "colors.txt": "Category r g b",
}
COLOURS = {  # formats.md §2.4
    "Terrain": (210, 0, 200), "Sky": (90, 200, 255), "Tree": (0, 199, 0),
    "Vegetation": (90, 240, 0), "Building": (140, 140, 140), "Road": (100, 60, 100),
    "GuardRail": (250, 100, 255), "TrafficSign": (255, 255, 0), "TrafficLight": (200, 200, 0),
    "Pole": (255, 130, 0), "Misc": (80, 80, 80), "Truck": (160, 60, 60),
    "Car": (255, 127, 80), "Van": (0, 139, 139), "Undefined": (0, 0, 0),
}  # fmt: skip
MAP4D_TO_Z_UP = np.array([[1, 0, 0, 0], [0, 0, 1, 0], [0, -1, 0, 0], [0, 0, 0, 1]], float)


@pytest.fixture(scope="module")
def written(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Recording, list[Path]]:
    rec = record(vkitti2.rig(size=SIZE), seed=1, n_frames=N, azimuth_step_deg=10.0)
    out = tmp_path_factory.mktemp("vkitti2")
    return out, rec, vkitti2.write([rec], out)


def _rows(path: Path) -> tuple[str, list[list[str]]]:
    lines = path.read_text().splitlines()
    return lines[0], [line.split(" ") for line in lines[1:]]


def test_rig_is_the_native_vkitti2_rig() -> None:
    preset = vkitti2.rig()
    c0, c1 = preset.cameras
    assert (c0.name, c1.name) == ("Camera_0", "Camera_1")
    k = c0.intrinsics
    assert (k.fx, k.fy, k.cx, k.cy, k.width, k.height) == (725.0087, 725.0087, 620.5, 187.0,
                                                           1242, 375)
    assert k.fov_x_deg == pytest.approx(81.16, abs=0.01)
    offset = c0.vehicle_T_camera.inverse() @ c1.vehicle_T_camera
    assert np.allclose(offset.rotation, np.eye(3))
    assert np.allclose(offset.translation, [0.532725, 0, 0])  # Camera_1 to the right
    assert c0.vehicle_T_camera.translation[2] == pytest.approx(1.58)
    assert get_writer("vkitti2") is vkitti2
    small = vkitti2.rig(size=(621, 188), camera_height_m=1.4).cameras[0]
    assert small.intrinsics.fov_x_deg == pytest.approx(k.fov_x_deg)
    assert (small.intrinsics.cx, small.intrinsics.cy) == (310.0, 93.5)
    assert small.vehicle_T_camera.translation[2] == pytest.approx(1.4)
    assert vkitti2.rig(fov_deg=60.0).cameras[1].intrinsics.fov_x_deg == pytest.approx(60.0)
    assert vkitti2.rig(fx=300.0).cameras[0].intrinsics.fx == 300.0
    for bad in ({"fov_deg": 80.0, "fx": 700.0}, {"fov_deg": 0.0}, {"fx": float("nan")},
                {"size": (10, -1)}, {"camera_height_m": 0.0}):
        with pytest.raises(UsageError):
            vkitti2.rig(**bad)  # type: ignore[arg-type]
    assert vkitti2.scene_names(7) == ["Scene01", "Scene02", "Scene06", "Scene18", "Scene20",
                                      "Scene21", "Scene22"]


def test_layout_and_headers(written) -> None:
    out, _, files = written
    root = out / SCENE
    expected = []
    for kind, stem, ext in (("rgb", "rgb", "jpg"), ("depth", "depth", "png"),
                            ("classSegmentation", "classgt", "png"),
                            ("instanceSegmentation", "instancegt", "png")):
        for cam in ("Camera_0", "Camera_1"):
            d = root / "frames" / kind / cam
            names = sorted(p.name for p in d.iterdir())
            assert names == [f"{stem}_{i:05d}.{ext}" for i in range(N)]
            expected += [d / n for n in names]
    for name, header in HEADERS.items():
        text = (root / name).read_text()
        assert text.splitlines()[0] == header
        assert text.endswith("\n")
        assert "\n\n" not in text
        expected.append(root / name)
    assert sorted(files) == sorted(expected)
    _, colours = _rows(root / "colors.txt")
    assert {r[0]: tuple(int(v) for v in r[1:]) for r in colours} == COLOURS


def test_intrinsic_and_extrinsic_rows_interleave_cameras(written) -> None:
    out, rec, _ = written
    _, intr = _rows(out / SCENE / "intrinsic.txt")
    _, extr = _rows(out / SCENE / "extrinsic.txt")
    assert len(intr) == len(extr) == 2 * N
    for frame in range(N):
        for cam in (0, 1):
            row = frame * 2 + cam  # vidar's lines[number*2 + camera]
            assert [int(v) for v in intr[row][:2]] == [frame, cam]
            assert [int(v) for v in extr[row][:2]] == [frame, cam]
            name = f"Camera_{cam}"
            k = rec.camera(name).intrinsics
            assert np.allclose([float(v) for v in intr[row][2:]], [k.fx, k.fy, k.cx, k.cy])
            w2c = np.array([float(v) for v in extr[row][2:]]).reshape(4, 4)
            assert np.array_equal(w2c[3], [0, 0, 0, 1])
            c2w_z_up = MAP4D_TO_Z_UP @ np.linalg.inv(w2c)  # map4d: c2w = inv(w2c), then z-up
            truth = rec.frames[frame].cameras[name].world_T_camera.matrix
            assert np.allclose(c2w_z_up, truth, atol=1e-6)
    # the two cameras' rows really differ (by the 0.53 m baseline), so a swap would fail
    a, b = (np.array([float(v) for v in extr[j][2:]]) for j in (0, 1))
    assert np.abs(a - b).max() > 0.5
    assert "-0 " not in (out / SCENE / "extrinsic.txt").read_text()


def test_depth_is_centimetres_with_sky_at_65535(written) -> None:
    out, rec, _ = written
    for i in range(N):
        for cam in ("Camera_0", "Camera_1"):
            path = out / SCENE / "frames" / "depth" / cam / f"depth_{i:05d}.png"
            raw = cv2.imread(str(path), cv2.IMREAD_ANYCOLOR | cv2.IMREAD_ANYDEPTH)
            assert raw.dtype == np.uint16
            assert raw.shape == (SIZE[1], SIZE[0])
            depth = rec.frames[i].cameras[cam].depth
            sky = depth == 0
            far = depth >= 655.35
            assert sky.any()
            assert np.all(raw[sky | far] == 65535)  # sky and far: the clip value
            near = ~sky & ~far
            assert np.abs(raw[near] / 100.0 - depth[near]).max() <= 0.005 + 1e-6
            assert raw[near].max() < 65535


def test_class_and_instance_segmentation_round_trip(written) -> None:
    out, rec, _ = written
    _, colours = _rows(out / SCENE / "colors.txt")
    by_colour = {tuple(int(v) for v in r[1:]): r[0] for r in colours}
    _, info = _rows(out / SCENE / "info.txt")
    tracks = {int(r[0]): r for r in info}
    assert tracks[0][1:3] == ["Car", f"Synthetic{CAR_ID}"]  # trackIDs number ids in order
    assert tracks[1][1:3] == ["Truck", f"Synthetic{TRUCK_ID}"]
    _, bbox = _rows(out / SCENE / "bbox.txt")
    boxes = {(int(r[0]), int(r[1]), int(r[2])): r[3:] for r in bbox}
    seen = set()
    for i in range(N):
        for c, cam in enumerate(("Camera_0", "Camera_1")):
            r = rec.frames[i].cameras[cam]
            bgr = cv2.imread(str(out / SCENE / "frames" / "classSegmentation" / cam /
                                 f"classgt_{i:05d}.png"))
            rgb = bgr[:, :, ::-1]
            names = np.array([[by_colour[tuple(int(v) for v in px)] for px in row] for row in rgb])
            decoded = np.vectorize(vkitti2.CLASS_TO_TRAINID.get)(names)
            expect = np.where(r.semantic == 1, 0, r.semantic)  # no sidewalk class: Road
            assert np.array_equal(decoded, expect)
            img = Image.open(out / SCENE / "frames" / "instanceSegmentation" / cam /
                             f"instancegt_{i:05d}.png")
            assert img.mode == "P"
            pix = np.asarray(img)
            ids = {0: 0, CAR_ID: 1, TRUCK_ID: 2}  # pixel = trackID + 1
            assert np.array_equal(pix, np.vectorize(ids.get)(r.instance))
            for track, inst_id in ((0, CAR_ID), (1, TRUCK_ID)):
                mask = r.instance == inst_id
                key = (i, c, track)
                if not mask.any():
                    assert key not in boxes
                    continue
                seen.add(track)
                ys, xs = np.nonzero(mask)
                left, right, top, bottom, n, _trunc, occ, moving = boxes[key]
                assert [int(left), int(right), int(top), int(bottom)] == [
                    xs.min(), xs.max(), ys.min(), ys.max()]
                assert int(n) == mask.sum()
                assert float(occ) == pytest.approx(
                    mask.sum() / ((np.ptp(xs) + 1) * (np.ptp(ys) + 1)), rel=1e-6)
                assert moving == ("True" if inst_id == CAR_ID else "False")
    assert seen == {0, 1}


def test_rgb_jpeg_is_rgb_not_bgr(written) -> None:
    out, rec, _ = written
    r = rec.frames[0].cameras["Camera_0"]
    bgr = cv2.imread(str(out / SCENE / "frames" / "rgb" / "Camera_0" / "rgb_00000.jpg"))
    rgb = bgr[:, :, ::-1].astype(float)
    assert np.abs(rgb - r.image).mean() < 12
    car = r.instance == CAR_ID
    assert rgb[car, 0].mean() > rgb[car, 2].mean() + 80  # the fake car is red


def test_same_seed_same_bytes_two_seeds_differ(tmp_path: Path) -> None:
    preset = vkitti2.rig(size=(64, 24))
    outs = []
    for run, seed in enumerate((4, 4, 9)):
        out = tmp_path / str(run)
        vkitti2.write([record(preset, seed=seed, n_frames=2, azimuth_step_deg=20.0)], out)
        outs.append({str(p.relative_to(out)): p.read_bytes()
                     for p in sorted(out.rglob("*")) if p.is_file()})
    assert outs[0] == outs[1]
    assert outs[0].keys() == outs[2].keys()
    assert any(outs[0][k] != outs[2][k] for k in outs[0] if k.endswith(".jpg"))


def test_bad_recordings_raise_usage_error(tmp_path: Path) -> None:
    rec = record(vkitti2.rig(size=(32, 16)), seed=0, n_frames=1, azimuth_step_deg=20.0)
    with pytest.raises(UsageError, match="no recordings"):
        vkitti2.write([], tmp_path)
    one_cam = dataclasses.replace(rec, cameras=rec.cameras[:1])
    with pytest.raises(UsageError, match="Camera_1"):
        vkitti2.write([one_cam], tmp_path)
    frame = rec.frames[0]
    many = np.arange(1, 32 * 16 + 1, dtype=np.uint16).reshape(16, 32)  # 512 instances
    cams = dict(frame.cameras)
    cams["Camera_0"] = dataclasses.replace(cams["Camera_0"], instance=many)
    crowded = dataclasses.replace(rec, frames=(dataclasses.replace(frame, cameras=cams),))
    with pytest.raises(UsageError, match="255"):
        vkitti2.write([crowded], tmp_path)


def test_native_size_twenty_frames_timing(tmp_path: Path, record_property) -> None:
    """20 frames at 1242×375 (two rendered frames repeated, re-timed); time is reported only."""
    base = record(vkitti2.rig(), seed=3, n_frames=2, azimuth_step_deg=20.0)
    frames = []
    for i in range(20):
        src = base.frames[i % 2]
        us = START_US + i * 100_000
        cams = {n: dataclasses.replace(c, timestamp_us=us) for n, c in src.cameras.items()}
        frames.append(dataclasses.replace(src, index=i, cameras=cams))
    rec = dataclasses.replace(base, frames=tuple(frames))
    t0 = time.perf_counter()
    files = vkitti2.write([rec], tmp_path)
    seconds = time.perf_counter() - t0
    record_property("vkitti2_write_20_native_frames_s", round(seconds, 2))
    print(f"vKITTI2: 20 native frames written in {seconds:.1f} s")
    assert len(files) == 20 * 2 * 4 + 5


def test_world_end_to_end_depth_and_poses_hit_the_world(tmp_path: Path) -> None:
    """World → record_drive → write → read back: every depth pixel, lifted with the written
    intrinsics and extrinsics (map4d's conventions), lies on the world's surface along that
    pixel's ray (±0.5 cm, the centimetre quantisation); sky pixels are 65535 and see nothing."""
    from dstdata.synth.drive import record_drive
    from dstdata.synth.world import World

    world = World.generate(11)
    preset = vkitti2.rig(size=(310, 94))
    lidar = dataclasses.replace(preset.lidar, azimuth_step_deg=30.0)
    rec = record_drive(
        world, name="e2e", seed=11, cameras=preset.cameras, lidar=lidar, n_frames=2,
        fps=preset.fps, speed_mps=preset.speed_mps, camera_height_m=preset.camera_height_m,
        start_timestamp_us=START_US, start_x_m=80.0,
    )
    vkitti2.write([rec], tmp_path)
    _, intr = _rows(tmp_path / SCENE / "intrinsic.txt")
    _, extr = _rows(tmp_path / SCENE / "extrinsic.txt")
    for row, (i_row, e_row) in enumerate(zip(intr, extr, strict=True)):
        frame, cam = int(i_row[0]), int(i_row[1])
        assert row == frame * 2 + cam
        fx, fy, cx, cy = (float(v) for v in i_row[2:])
        c2w = MAP4D_TO_Z_UP @ np.linalg.inv(np.array([float(v) for v in e_row[2:]]).reshape(4, 4))
        raw = cv2.imread(str(tmp_path / SCENE / "frames" / "depth" / f"Camera_{cam}" /
                             f"depth_{frame:05d}.png"), cv2.IMREAD_ANYCOLOR | cv2.IMREAD_ANYDEPTH)
        h, w = raw.shape
        v, u = np.mgrid[0:h, 0:w]
        ray = np.stack([(u - cx) / fx, (v - cy) / fy, np.ones_like(u, float)], -1).reshape(-1, 3)
        ray_w = ray @ c2w[:3, :3].T
        hits = world.raycast(c2w[:3, 3], ray_w, frame / preset.fps)
        z_world = hits.distance / np.linalg.norm(ray_w, axis=1)
        d = raw.ravel()
        near = d < 65535
        assert near.mean() > 0.3
        assert np.abs(d[near] / 100.0 - z_world[near]).max() <= 0.005 + 1e-6
        assert np.all((~np.isfinite(z_world) | (z_world >= 655.345))[~near])
        assert (~np.isfinite(z_world)).any()  # the drive sees some sky
