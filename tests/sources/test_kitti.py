"""The KITTI raw adapter on a synthetic KITTI tree: pykitti agreement, exact depth, splits,
both annotated layouts, per-date sizes, every bad input, SIGKILL-and-rerun."""

from __future__ import annotations

import dataclasses
import datetime as dt
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pykitti
import pytest

from dstdata.errors import (
    CalibrationError,
    CorruptFileError,
    IntrinsicsError,
    MissingFileError,
    PathEscapeError,
    UsageError,
)
from dstdata.ingest import ingest
from dstdata.sources import SourceOptions, open_source
from dstdata.sources.kitti import CAMERA_HEIGHT_M, KittiSource
from dstdata.store import Store, create_store, open_store
from dstdata.synth.drive import record_drive
from dstdata.synth.recording import Recording
from dstdata.synth.world import World
from dstdata.synth.writers import kitti as writer
from dstdata.validate import validate_store

A, B = "2011_09_26", "2011_09_28"  # two dates with different rectified sizes
SIZE_A, SIZE_B = (160, 48), (152, 46)
N_A, N_B = 6, 3
TRAIN, TEST, OTHER = f"{A}_drive_0001_sync", f"{A}_drive_0002_sync", f"{B}_drive_0001_sync"
FAST = 0.5  # degrees azimuth: a coarser sweep than the HDL-64E keeps the fixture quick


def _start(day: str, s: int) -> int:
    t = dt.datetime.strptime(day, "%Y_%m_%d").replace(hour=13, tzinfo=dt.UTC) + dt.timedelta(
        seconds=100 * s)
    return int((t - dt.datetime(1970, 1, 1, tzinfo=dt.UTC)) / dt.timedelta(microseconds=1))


@dataclasses.dataclass
class Tree:
    root: Path
    recs: dict[str, Recording]  # by drive folder
    worlds: dict[str, World]


@pytest.fixture(scope="module")
def tree(tmp_path_factory: pytest.TempPathFactory) -> Tree:
    """3 drives: two on 2011_09_26 at 160×48 (train, test), one on 2011_09_28 at 152×46."""
    recs, worlds = [], []
    for s, (day, size, n) in enumerate(((A, SIZE_A, N_A), (B, SIZE_B, N_B), (A, SIZE_A, N_A))):
        preset = writer.rig(size=size)
        world = World.generate(10 + s)
        recs.append(record_drive(
            world, name=f"s{s}", seed=10 + s, cameras=preset.cameras,
            lidar=dataclasses.replace(preset.lidar, azimuth_step_deg=FAST), n_frames=n,
            fps=preset.fps, speed_mps=preset.speed_mps, camera_height_m=preset.camera_height_m,
            start_timestamp_us=_start(day, s), start_x_m=40.0))
        worlds.append(world)
    root = tmp_path_factory.mktemp("kitti_raw")
    writer.write(recs, root)
    names = [d for _, d in writer.drive_names(recs)]
    assert names == [TRAIN, OTHER, TEST]
    return Tree(root, dict(zip(names, recs, strict=True)), dict(zip(names, worlds, strict=True)))


@pytest.fixture
def damaged(tree: Tree, tmp_path: Path) -> Path:
    """A private copy of the tree to break one thing in."""
    out = tmp_path / "raw"
    shutil.copytree(tree.root, out)
    return out


def src(root: Path, **options: object) -> KittiSource:
    return KittiSource(root, SourceOptions(**options))  # type: ignore[arg-type]


def load(root: Path, drive: str, index: int, camera: str = "image_02", **options: object):
    s = src(root, camera=camera, **options)
    (ref,) = [r for r in s.plan() if r.sequence == drive and int(r.frame_key) == index]
    return s, s.load(ref)


def drive_num(drive: str) -> str:
    return drive.split("_drive_")[1][:4]


def read_calib_strict(path: Path) -> dict[str, np.ndarray]:
    """monodepth2's ``read_calib_file``."""
    out = {}
    for line in path.read_text().splitlines():
        key, value = line.split(":", 1)
        if set("0123456789.e+- ").issuperset(value.strip()):
            out[key] = np.array([float(x) for x in value.split()])
    return out


# --------------------------------------------------------------------------------- plan


def test_plan_every_frame_of_every_drive_sizes_and_timestamps(tree: Tree) -> None:
    s = open_source("kitti", tree.root)
    refs = s.plan()
    assert [(r.sequence, int(r.frame_key)) for r in refs] == (
        [(TRAIN, i) for i in range(N_A)] + [(TEST, i) for i in range(N_A)]
        + [(OTHER, i) for i in range(N_B)])
    assert {r.camera for r in refs} == {"image_02"}
    assert {r.split for r in refs} == {""}
    for r in refs:
        assert (r.width, r.height) == (SIZE_B if r.sequence == OTHER else SIZE_A)
        rec = tree.recs[r.sequence]
        assert r.timestamp_us == rec.frames[int(r.frame_key)].cameras["image_02"].timestamp_us
    assert src(tree.root, camera="both").plan()[N_A].camera == "image_03"
    assert {r.camera for r in src(tree.root, camera="r").plan()} == {"image_03"}
    attrs = s.domain_attrs()
    assert attrs["depth_source"] == "annotated"  # every synthetic drive has an annotated tree
    assert attrs["camera_height_m"] == CAMERA_HEIGHT_M
    assert src(tree.root, depth="velodyne").domain_attrs()["depth_source"] == "velodyne"
    for bad in ({"camera": "image_00"}, {"depth": "lidar"}, {"split": "zhou"}):
        with pytest.raises(UsageError):
            src(tree.root, **bad)


def test_split_files_in_all_three_syntaxes(tree: Tree, tmp_path: Path) -> None:
    eigen = src(tree.root, split="eigen").plan()  # 10-digit padded
    assert [(r.sequence, int(r.frame_key), r.split) for r in eigen] == [
        (TEST, i, "test") for i in range(N_A)]
    bench = src(tree.root, split="eigen_benchmark").plan()  # unpadded
    assert [r.name for r in bench] == [r.name for r in eigen]
    zhou = src(tree.root, split="eigen_zhou").plan()  # unpadded, l and r
    assert {(r.split, r.camera) for r in zhou} == {
        (s, c) for s in ("train", "val") for c in ("image_02", "image_03")}
    assert {(r.sequence, int(r.frame_key)) for r in zhou} == (
        {(TRAIN, i) for i in range(1, N_A - 1)} | {(OTHER, 1)})
    val = [r for r in zhou if r.split == "val"]
    assert sorted((r.sequence, r.frame_key, r.camera) for r in val) == [
        (TRAIN, "0000000001", "image_02"), (TRAIN, "0000000001", "image_03")]
    # --camera replaces each line's side; the duplicate (frame, camera) pairs are kept once
    only_left = src(tree.root, split="eigen_zhou", camera="l").plan()
    assert {r.camera for r in only_left} == {"image_02"}
    assert len(only_left) == len(zhou) // 2
    custom = tmp_path / "mine_files.txt"
    custom.write_text(f"{A}/{TEST} 0000000003 r\n\n{B}/{OTHER} 2 l\n")
    refs = src(tree.root, split_file=custom).plan()
    assert [(r.sequence, r.frame_key, r.camera, r.split) for r in refs] == [
        (TEST, "0000000003", "image_03", "mine"), (OTHER, "0000000002", "image_02", "mine")]
    (tmp_path / "bad_files.txt").write_text(f"{A}/{TEST} 3 x\n")
    with pytest.raises(CorruptFileError, match=r"bad_files\.txt \(field line 1\)"):
        src(tree.root, split_file=tmp_path / "bad_files.txt").plan()


# ------------------------------------------------------------------------------ pykitti


@pytest.mark.parametrize("camera", ["image_02", "image_03"])
def test_calibration_images_and_poses_agree_with_pykitti(tree: Tree, camera: str) -> None:
    data = pykitti.raw(str(tree.root), A, drive_num(TEST))
    cal = data.calib
    x = camera[-1]
    s = src(tree.root, camera=camera)
    calib = s._calib(A, camera, None)
    assert np.array_equal(calib.intrinsics.matrix(), getattr(cal, f"K_cam{x}"))
    p_rect = getattr(cal, f"P_rect_{x}0")
    assert np.array_equal(calib.p_rect, p_rect)
    # pykitti's T_camx_velo offsets by P[0,3]/fx alone; ours by K⁻¹·P[:, 3] (so that
    # K · camx_T_velo is exactly P_rect · R_rect_00 · [R|T], monodepth2's projection): the
    # rotations are identical, the translations differ by ≤ 3 mm (cx·t_z/fx, t_y, t_z)
    t_pk = getattr(cal, f"T_cam{x}_velo")
    assert np.allclose(calib.cam_T_velo[:3, :3], t_pk[:3, :3], rtol=0, atol=1e-12)
    full = np.eye(4)
    full[:3, 3] = np.linalg.solve(p_rect[:, :3], p_rect[:, 3])
    assert np.allclose(calib.cam_T_velo, full @ cal.R_rect_00 @ cal.T_cam0_velo_unrect,
                       rtol=0, atol=1e-12)
    assert np.allclose(calib.intrinsics.matrix() @ calib.cam_T_velo[:3],
                       p_rect @ cal.R_rect_00 @ cal.T_cam0_velo_unrect, rtol=1e-12, atol=1e-9)
    assert np.abs(calib.cam_T_velo[:3, 3] - t_pk[:3, 3]).max() < 5e-3
    cam_T_imu_pk = full @ cal.R_rect_00 @ cal.T_cam0_velo_unrect @ cal.T_velo_imu
    rec = tree.recs[TEST]
    p0 = rec.frames[0].world_T_vehicle_camera_time.translation
    refs = [r for r in s.plan() if r.sequence == TEST]
    for i, ref in enumerate(refs):
        frame = s.load(ref)
        image = np.asarray(getattr(data, f"get_cam{x}")(i))
        assert np.array_equal(frame.image, image)
        pose_pk = data.oxts[i].T_w_imu @ np.linalg.inv(cam_T_imu_pk)
        assert np.allclose(frame.world_T_camera.matrix, pose_pk, atol=1e-6)
        truth = rec.frames[i].cameras[camera].world_T_camera.matrix.copy()
        truth[:3, 3] -= p0  # KITTI's world origin is the drive's first OXTS position
        assert np.allclose(frame.world_T_camera.matrix, truth, atol=1e-5)
        assert frame.timestamp_us == int(
            (data.timestamps[i] - dt.datetime(1970, 1, 1)) / dt.timedelta(microseconds=1))


# ------------------------------------------------------------------------------- depth


def independent_depth(root: Path, date: str, drive: str, i: int, camera: str) -> np.ndarray:
    """monodepth2's projection (P_rect · R_rect_00 · [R|T], Velodyne x ≥ 0, divide by the
    third coordinate) with the documented rounding floor(u + 0.5) and a brute-force z-buffer."""
    c2c = read_calib_strict(root / date / "calib_cam_to_cam.txt")
    v2c = read_calib_strict(root / date / "calib_velo_to_cam.txt")
    w, h = (int(v) for v in c2c[f"S_rect_0{camera[-1]}"])
    m = np.eye(4)
    m[:3, :3], m[:3, 3] = v2c["R"].reshape(3, 3), v2c["T"]
    r = np.eye(4)
    r[:3, :3] = c2c["R_rect_00"].reshape(3, 3)
    p = c2c[f"P_rect_0{camera[-1]}"].reshape(3, 4) @ r @ m
    velo = np.fromfile(root / date / drive / "velodyne_points" / "data" / f"{i:010d}.bin",
                       dtype=np.float32).reshape(-1, 4)
    velo = velo[velo[:, 0] >= 0].astype(np.float64)
    velo[:, 3] = 1.0
    q = velo @ p.T
    q = q[q[:, 2] > 1e-3]
    col = np.floor(q[:, 0] / q[:, 2] + 0.5).astype(int)
    row = np.floor(q[:, 1] / q[:, 2] + 0.5).astype(int)
    ok = (col >= 0) & (col < w) & (row >= 0) & (row < h)
    out = np.full((h, w), np.inf)
    np.minimum.at(out, (row[ok], col[ok]), q[ok, 2])
    out[np.isinf(out)] = 0.0
    return out


@pytest.mark.parametrize("camera", ["image_02", "image_03"])
def test_velodyne_depth_equals_an_independent_projection(tree: Tree, camera: str) -> None:
    """The raw sweep (``--lidar-compensation none``) projects exactly as monodepth2 does; the
    compensated one (the default) is the writer's own single-sweep map, which it builds from
    the exact world position of each return, as KITTI builds velodyne_raw from compensated
    sweeps."""
    for drive, date, n in ((TEST, A, N_A), (OTHER, B, N_B)):
        s = src(tree.root, camera=camera, depth="velodyne", lidar_compensation="none")
        ego = src(tree.root, camera=camera, depth="velodyne")
        for ref, ref_ego in ((r, e) for r, e in zip(s.plan(), ego.plan(), strict=True)
                             if r.sequence == drive):
            i = int(ref.frame_key)
            depth = s.load(ref).depth
            expect = independent_depth(tree.root, date, drive, i, camera)
            assert np.array_equal(depth > 0, expect > 0)
            np.testing.assert_allclose(depth, expect, rtol=1e-6, atol=0)
            # and the writer's own single-sweep map (rounded to 1/256 m)
            bench = "val" if drive == TEST else "train"
            raw = cv2.imread(str(tree.root / bench / drive / "proj_depth" / "velodyne_raw" /
                                 camera / f"{i:010d}.png"), cv2.IMREAD_UNCHANGED)
            comp = ego.load(ref_ego).depth
            assert comp is not None
            assert np.array_equal(raw > 0, comp > 0)
            assert np.abs(raw / 256.0 - comp).max() <= 1 / 512 + 1e-4
            assert not np.array_equal(comp, depth)  # the sweep rotated while the ego moved
        assert n > 0


def test_ingested_depth_is_the_worlds_depth_where_the_lidar_hit(tree: Tree, store: Store) -> None:
    s = src(tree.root, camera="both", depth="velodyne")
    ingest(s, store, "kitti", shard_frames=4)
    assert validate_store(store.url) == []
    d = store.domain("kitti")
    rows = d.frames.to_pylist()
    checked = matched = 0
    for row in (r for r in rows if r["sequence"] == TEST):
        i, cam = int(row["frame_key"]), row["camera"]
        frame, rec_cam = tree.recs[TEST].frames[i], tree.recs[TEST].camera(cam)
        k = rec_cam.intrinsics
        depth = d.read("depth", row["index"])[: k.height, : k.width]
        # the same returns, from their exact world positions (the sweep rotates while the ego
        # moves; ingest compensates by default) into the camera at its trigger time
        w_T_c = frame.cameras[cam].world_T_camera
        pts = w_T_c.inverse().apply(frame.lidar.world_points())
        pts = pts[pts[:, 2] > 1e-3]
        u, v = k.fx * pts[:, 0] / pts[:, 2] + k.cx, k.fy * pts[:, 1] / pts[:, 2] + k.cy
        col, rr = np.floor(u + 0.5).astype(int), np.floor(v + 0.5).astype(int)
        ok = (col >= 0) & (col < k.width) & (rr >= 0) & (rr < k.height)
        order = np.lexsort((pts[ok, 2], rr[ok] * k.width + col[ok]))  # nearest first per pixel
        pix = (rr[ok] * k.width + col[ok])[order]
        first = np.r_[True, pix[1:] != pix[:-1]]
        z_true = pts[ok, 2][order][first]
        z_stored = depth.ravel()[pix[first]]
        assert np.abs(z_stored - z_true).max() < 1e-3  # 1 mm: calibration's 7 digits only
        # cast the ray through each winning point's exact sub-pixel position into the world
        uu, vv = u[ok][order][first], v[ok][order][first]
        ray_c = np.stack([(uu - k.cx) / k.fx, (vv - k.cy) / k.fy, np.ones(len(uu))], axis=1)
        ray_w = ray_c @ w_T_c.rotation.T
        t_s = (frame.cameras[cam].timestamp_us - tree.recs[TEST].start_timestamp_us) / 1e6
        hit = tree.worlds[TEST].raycast(w_T_c.translation, ray_w, t_s)
        z_hit = hit.distance / np.linalg.norm(ray_w, axis=1)
        # nothing is stored behind a surface, but for a return on a moving car: the sweep
        # measured it up to ~11 ms (inside the view) from the trigger, and ego-motion
        # compensation cannot move what moved by itself (measured: 1 of ~4.4k in one frame)
        assert int((z_hit > z_stored + 1e-3).sum()) <= max(2, len(z_hit) // 1000)
        checked += len(z_hit)
        matched += int((np.abs(z_hit - z_stored) < 1e-3).sum())
    assert checked > 2000
    assert matched > 0.97 * checked  # the rest is LiDAR–camera parallax occlusion


def test_annotated_depth_in_both_layouts_equals_the_render(tree: Tree, damaged: Path) -> None:
    rec = tree.recs[TEST]
    s = src(tree.root, camera="both")  # default: annotated, zip layout val/<drive>/
    zip_maps = {}
    for ref in (r for r in s.plan() if r.sequence == TEST):
        f = s.load(ref)
        exact = rec.frames[int(ref.frame_key)].cameras[ref.camera].depth
        valid = f.depth > 0
        assert f.depth_kind == "lidar"
        assert valid.mean() > 0.05
        assert np.abs(f.depth[valid] - exact[valid]).max() <= 1 / 512 + 1e-6
        assert "proj_depth/groundtruth" in f.source_files[1]
        zip_maps[ref.name, ref.camera] = f.depth
    # merged layout: <date>/<drive>/proj_depth, as monodepth2 expects
    shutil.move(damaged / "val" / TEST / "proj_depth", damaged / A / TEST / "proj_depth")
    shutil.rmtree(damaged / "val")
    (damaged / A / TEST / "proj_depth" / "groundtruth" / "image_02" / "0000000002.png").unlink()
    s = src(damaged, camera="both", depth="annotated")
    got = {(r.name, r.camera): (r, s.load(r)) for r in s.plan() if r.sequence == TEST}
    for key, depth in zip_maps.items():
        ref, f = got[key]
        if key == (f"{TEST}/0000000002", "image_02"):  # no map: kept, without depth
            assert (f.depth_kind, f.depth) == ("none", None)
        else:
            assert np.array_equal(f.depth, depth)
            assert ref.files[1].startswith(f"{A}/{TEST}/proj_depth/groundtruth/")
    shutil.rmtree(damaged / "train")  # now TRAIN and OTHER have no annotated tree
    auto = src(damaged)
    assert auto.domain_attrs()["depth_source"] == "mixed"
    assert auto.domain_attrs()["depth_sources"] == {
        OTHER: "velodyne", TEST: "annotated", TRAIN: "velodyne"}
    strict = src(damaged, depth="annotated")
    with pytest.raises(MissingFileError, match=r"no proj_depth/groundtruth/image_02"):
        strict.load(strict.plan()[0])


def test_ingest_fills_the_frames_table_and_validates_clean(tree: Tree, store: Store) -> None:
    s = src(tree.root, split="eigen_zhou")
    res = ingest(s, store, "zhou", shard_frames=4, workers=2)
    assert validate_store(store.url) == []
    d = store.domain("zhou")
    assert res.frames == len(d) == len(s.plan())
    assert d.canvas_size == SIZE_A  # the largest of the two dates' sizes
    rows = d.frames.to_pylist()
    for row in rows:
        rec = tree.recs[row["sequence"]]
        k = rec.camera(row["camera"]).intrinsics
        assert (row["width"], row["height"]) == k.size
        assert row["fx"] == pytest.approx(k.fx, rel=1e-6)
        assert row["fov_x_deg"] == pytest.approx(k.fov_x_deg, rel=1e-6)
        assert row["camera_height_m"] == CAMERA_HEIGHT_M
        assert row["split"] in ("train", "val")
        assert row["depth_kind"] == "lidar" and row["depth_valid_count"] > 0
        assert len(row["world_T_camera"]) == 16 and len(row["checksum"]) == 64
        assert row["source_files"][0].endswith(f"{row['camera']}/data/{row['frame_key']}.png")
        for nb in ("prev", "next"):
            if row[nb] >= 0:
                other = rows[row[nb]]
                assert (other["sequence"], other["camera"]) == (row["sequence"], row["camera"])
    assert sum(r["prev"] == -1 for r in rows) == 4  # 2 drives × 2 cameras
    assert d.attrs["depth_source"] == "annotated"


# ------------------------------------------------------------------------------ bad input


def _ingest_skip(root: Path, store: Store, **options: object):
    res = ingest(src(root, **options), store, "k", shard_frames=4, on_error="skip")
    assert validate_store(store.url) == []
    return res


def test_truncated_scan(damaged: Path, store: Store) -> None:
    scan = damaged / A / TEST / "velodyne_points" / "data" / "0000000002.bin"
    scan.write_bytes(scan.read_bytes()[:1001])
    with pytest.raises(CorruptFileError) as e:
        load(damaged, TEST, 2, depth="velodyne")
    assert str(scan) in str(e.value)
    assert f"frame kitti/{TEST}/0000000002, field velodyne" in str(e.value)
    res = _ingest_skip(damaged, store, depth="velodyne")
    assert [s["frame"] for s in res.skipped] == [f"kitti/{TEST}/0000000002"]
    assert res.frames == 2 * N_A + N_B - 1


@pytest.mark.parametrize(("key", "line", "error", "field"), [
    ("P_rect_02", None, CalibrationError, "P_rect_02"),  # line deleted
    ("R_rect_00", "R_rect_00: 1.0 0.0 oops", CalibrationError, "R_rect_00"),  # malformed
    ("S_rect_02", "S_rect_02: 1.600000e+02", CalibrationError, "S_rect_02"),  # too short
    ("P_rect_02", "P_rect_02: nan 0 8.0e+01 0 0 9.0e+01 2.0e+01 0 0 0 1 0", IntrinsicsError,
     "P_rect_02"),
])
def test_bad_calibration_line(damaged: Path, store: Store, key: str, line: str | None,
                              error: type, field: str) -> None:
    path = damaged / A / "calib_cam_to_cam.txt"
    lines = [ln for ln in path.read_text().splitlines() if not ln.startswith(f"{key}:")]
    path.write_text("\n".join(lines + ([line] if line else [])) + "\n")
    with pytest.raises(error) as e:
        load(damaged, TRAIN, 1)
    assert str(path) in str(e.value)
    assert f"frame kitti/{TRAIN}/0000000001, field {field}" in str(e.value)
    res = _ingest_skip(damaged, store)  # every 2011_09_26 frame is reported, 09_28 is kept
    assert len(res.skipped) == 2 * N_A
    assert {s["error"] for s in res.skipped} == {error.__name__}
    assert res.frames == N_B


def test_bad_velo_to_cam_line(damaged: Path) -> None:
    path = damaged / B / "calib_velo_to_cam.txt"
    path.write_text(path.read_text().replace("T:", "T_missing:"))
    with pytest.raises(CalibrationError, match=rf"calib_velo_to_cam.txt \(frame kitti/{OTHER}/"
                                               r"0000000000, field T\): line 'T' is missing"):
        load(damaged, OTHER, 0)


@pytest.mark.parametrize("damage", ["garbage", "wrong size"])
def test_bad_image(damaged: Path, store: Store, damage: str) -> None:
    png = damaged / B / OTHER / "image_02" / "data" / "0000000001.png"
    if damage == "garbage":
        png.write_bytes(b"\x89PNG not really an image")
    else:
        cv2.imwrite(str(png), np.zeros((40, 100, 3), np.uint8))
    with pytest.raises(CorruptFileError) as e:
        load(damaged, OTHER, 1)
    assert str(png) in str(e.value)
    assert f"frame kitti/{OTHER}/0000000001, field image" in str(e.value)
    if damage == "wrong size":
        assert "expected 152x46" in str(e.value)
    res = _ingest_skip(damaged, store)
    assert [s["frame"] for s in res.skipped] == [f"kitti/{OTHER}/0000000001"]


def test_bad_annotated_png(damaged: Path) -> None:
    png = damaged / "val" / TEST / "proj_depth" / "groundtruth" / "image_02" / "0000000004.png"
    cv2.imwrite(str(png), np.zeros((48, 160), np.uint8))  # 8-bit: not the benchmark encoding
    with pytest.raises(CorruptFileError, match=rf"frame kitti/{TEST}/0000000004, field depth"):
        load(damaged, TEST, 4)


def test_split_line_naming_a_missing_frame(tree: Tree, tmp_path: Path, store: Store) -> None:
    split = tmp_path / "test_files.txt"
    split.write_text(f"{A}/{TEST} 1 l\n{A}/{TEST} 9999 l\n{A}/{TEST} 2 l\n")
    s = src(tree.root, split_file=split)
    bad = [r for r in s.plan() if r.frame_key == "0000009999"]
    with pytest.raises(MissingFileError) as e:
        s.load(bad[0])
    msg = str(e.value)
    assert f"{split}:2" in msg  # the split file and its line number
    assert f"frame kitti/{TEST}/0000009999, field image" in msg
    res = _ingest_skip(tree.root, store, split_file=split)
    assert [(x["frame"], x["error"]) for x in res.skipped] == [
        (f"kitti/{TEST}/0000009999", "MissingFileError")]
    assert res.frames == 2


def test_split_line_escaping_the_root(tree: Tree, tmp_path: Path, store: Store) -> None:
    split = tmp_path / "test_files.txt"
    split.write_text(f"{A}/{TEST} 1 l\n../../etc 5 l\n")
    s = src(tree.root, split_file=split)
    bad = [r for r in s.plan() if r.sequence == "etc"]
    with pytest.raises(PathEscapeError) as e:
        s.load(bad[0])
    assert f"{split}:2" in str(e.value)
    assert "frame kitti/etc/0000000005, field image" in str(e.value)
    assert "outside the dataset root" in str(e.value)
    res = _ingest_skip(tree.root, store, split_file=split)
    assert [x["error"] for x in res.skipped] == ["PathEscapeError"]


def test_bad_timestamp_line(damaged: Path, store: Store) -> None:
    stamps = damaged / A / TEST / "image_02" / "timestamps.txt"
    lines = stamps.read_text().splitlines()
    lines[3] = "2011-09-26 25:61"
    stamps.write_text("\n".join(lines) + "\n")
    with pytest.raises(CorruptFileError) as e:
        load(damaged, TEST, 3)
    assert f"{stamps} (frame kitti/{TEST}/0000000003, field timestamp): line 4" in str(e.value)
    res = _ingest_skip(damaged, store)
    assert [x["frame"] for x in res.skipped] == [f"kitti/{TEST}/0000000003"]


def test_raise_keeps_what_was_written_and_rerun_resumes(damaged: Path, store: Store) -> None:
    scan = damaged / A / TEST / "velodyne_points" / "data" / "0000000005.bin"
    good = scan.read_bytes()
    scan.write_bytes(good[:-3])
    with pytest.raises(CorruptFileError, match=f"kitti/{TEST}/0000000005"):
        ingest(src(damaged, depth="velodyne"), store, "k", shard_frames=4)
    assert [f.check for f in validate_store(store.url)] == ["incomplete"]
    scan.write_bytes(good)  # repaired
    res = ingest(src(damaged, depth="velodyne"), store, "k", shard_frames=4)
    assert (res.resumed, res.frames) == (2, 2 * N_A + N_B)  # frames 0-7 were kept
    assert validate_store(store.url) == []


# ---------------------------------------------------------------------------- SIGKILL

CHILD = Path(__file__).with_name("kitti_ingest_child.py")


def test_sigkill_and_rerun_equals_uninterrupted(tree: Tree, tmp_path: Path) -> None:
    ref, url = str(tmp_path / "ref"), str(tmp_path / "killed")
    split = tmp_path / "both_files.txt"  # both cameras, and one line naming a missing frame
    lines = [f"{A}/{d} {i} {side}" for d in (TRAIN, TEST) for i in range(N_A) for side in "lr"]
    split.write_text("\n".join([*lines, f"{B}/{OTHER} 7 l"]) + "\n")
    args = [sys.executable, str(CHILD), str(tree.root)]
    subprocess.run([*args, ref, str(split)], check=True, capture_output=True)
    with subprocess.Popen([*args, url, str(split)], stdout=subprocess.PIPE, text=True) as proc:
        assert proc.stdout is not None
        for line in proc.stdout:
            if line.strip() == "progress 7":
                proc.send_signal(signal.SIGKILL)
                break
        proc.wait()
    assert [f.check for f in validate_store(url)] == ["incomplete"]
    subprocess.run([*args, url, str(split)], check=True, capture_output=True)
    assert validate_store(url, deep=True) == []
    a, b = open_store(ref).domain("kitti"), open_store(url).domain("kitti")
    assert a.frames.equals(b.frames)  # checksums included
    assert a.report() == b.report()
    assert [x["frame"] for x in a.report()["skipped"]] == [f"kitti/{OTHER}/0000000007"]
    assert len(a) == 4 * N_A
    for i in range(len(a)):
        for name in ("image", "depth"):
            np.testing.assert_array_equal(a.read(name, i), b.read(name, i))


def test_cli_ingest(tree: Tree, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from dstdata.cli import main

    url = str(tmp_path / "cli-store")
    assert main(["ingest", "kitti", str(tree.root), url, "--split", "eigen",
                 "--camera", "r"]) == 0
    d = open_store(url).domain("kitti")
    assert len(d) == N_A
    assert set(d.frames.column("camera").to_pylist()) == {"image_03"}
    assert validate_store(url) == []


def test_synthesize_output_ingests_and_validates(tmp_path: Path) -> None:
    """What ``dstdata synth kitti`` writes today, straight into ``dstdata ingest kitti``."""
    from dstdata.synth import SynthConfig, synthesize

    synthesize("kitti", tmp_path / "raw", SynthConfig(frames=3, sequences=1, size=(96, 32)))
    store = create_store(tmp_path / "store")
    res = ingest(open_source("kitti", tmp_path / "raw", SourceOptions(camera="both")), store,
                 "kitti")
    assert res.frames == 6
    assert validate_store(store.url) == []

