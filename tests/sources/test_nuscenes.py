"""The nuScenes adapter on synthetic trees: frames table, exact depth, splits, bad input, devkit.

One tree (two scenes, 7 frames each: keyframes at 0 and 6, the rest sweeps) is recorded in the
procedural world once per module; tests that damage it work on a copy.  The ``devkit`` tests
run ``nuscenes_devkit_points.py`` in the separate devkit environment (``.devkit-venv``, built
by ``bash .ci/devkit-env.sh``) and compare its ``map_pointcloud_to_image`` with the adapter.
"""

from __future__ import annotations

import dataclasses
import json
import pickle
import shutil
import subprocess
from collections.abc import Callable
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest

from dstdata.errors import (
    CalibrationError,
    CorruptFileError,
    IntrinsicsError,
    MissingFileError,
    PathEscapeError,
    PoseError,
    SourceError,
    UsageError,
)
from dstdata.ingest import ingest
from dstdata.sources import Source, SourceOptions, open_source
from dstdata.sources.nuscenes import NuScenesSource, split_scenes
from dstdata.store import Domain, create_store, open_store
from dstdata.synth import SynthConfig, record
from dstdata.synth.drive import record_drive
from dstdata.synth.recording import CameraSpec, Recording
from dstdata.synth.world import World
from dstdata.synth.writers import nuscenes as writer
from dstdata.types import Intrinsics, Pose
from dstdata.validate import validate_store

ROOT = Path(__file__).resolve().parents[2]
DEVKIT_PY = ROOT / ".devkit-venv" / "bin" / "python"
DEVKIT_SCRIPT = Path(__file__).with_name("nuscenes_devkit_points.py")
CONFIG = SynthConfig(frames=7, sequences=2, seed=0, size=(320, 180))
VERSION = writer.VERSION
SCENES = ("scene-0061", "scene-0103")  # the writer's names: mini_train first, then mini_val


@pytest.fixture(scope="module")
def tree(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[Recording]]:
    recs = record("nuscenes", CONFIG)
    out = tmp_path_factory.mktemp("nuscenes")
    writer.write(recs, out)
    return out, recs


@pytest.fixture(scope="module")
def ingested(tree: tuple[Path, list[Recording]],
             tmp_path_factory: pytest.TempPathFactory) -> Domain:
    store = create_store(tmp_path_factory.mktemp("store") / "s")
    ingest(open_source("nuscenes", tree[0]), store, "nus", shard_frames=4)
    return store.domain("nus")


def tables(root: Path) -> dict[str, list[dict[str, Any]]]:
    return {t: json.loads((root / VERSION / f"{t}.json").read_text()) for t in writer.TABLES}


def save(root: Path, name: str, records: list[dict[str, Any]]) -> None:
    (root / VERSION / f"{name}.json").write_text(json.dumps(records))  # NaN written as NaN


def rows(d: Domain) -> list[dict[str, Any]]:
    return [d.row(i) for i in range(len(d))]


# -- frames table --------------------------------------------------------------------------


def test_frames_table(tree: tuple[Path, list[Recording]], ingested: Domain) -> None:
    root, recs = tree
    t = tables(root)
    cams = {r["token"]: r for r in t["sample_data"] if r["fileformat"] == "jpg"}
    lidar = {r["sample_token"]: r for r in t["sample_data"]
             if r["fileformat"] == "pcd" and r["is_key_frame"]}
    cs = {r["token"]: r for r in t["calibrated_sensor"]}
    got = rows(ingested)
    assert len(got) == len(cams) == 14
    assert validate_store(ingested.store.url, deep=True) == []
    assert ingested.attrs["dataset"] == "nuscenes"
    assert ingested.attrs["camera"] == "CAM_FRONT"
    for s, scene in enumerate(SCENES):
        mine = [r for r in got if r["sequence"] == scene]
        assert [r["index"] for r in mine] == list(range(7 * s, 7 * s + 7))
        assert {r["split"] for r in mine} == {("mini_train", "mini_val")[s]}
        for j, r in enumerate(mine):
            sd = cams[r["frame_key"]]  # frame_key is the sample_data token
            rf = recs[s].frames[j]
            assert r["timestamp_us"] == sd["timestamp"] == rf.cameras["CAM_FRONT"].timestamp_us
            assert r["prev"] == (r["index"] - 1 if j else -1)
            assert r["next"] == (r["index"] + 1 if j < 6 else -1)
            k = np.array(cs[sd["calibrated_sensor_token"]]["camera_intrinsic"])
            assert [r["fx"], r["fy"], r["cx"], r["cy"]] == [k[0, 0], k[1, 1], k[0, 2], k[1, 2]]
            assert (r["width"], r["height"]) == (320, 180)
            assert r["fov_x_deg"] == pytest.approx(2 * np.degrees(np.arctan(160 / k[0, 0])))
            assert r["camera_height_m"] == pytest.approx(1.51095763913)
            np.testing.assert_allclose(np.reshape(r["world_T_camera"], (4, 4)),
                                       rf.cameras["CAM_FRONT"].world_T_camera.matrix, atol=1e-9)
            key = j in (0, 6)
            assert sd["is_key_frame"] == key
            assert r["depth_kind"] == ("lidar" if key else "none")
            assert (r["depth_valid_count"] > 500) if key else r["depth_valid_count"] == 0
            files = [sd["filename"]] + ([lidar[sd["sample_token"]]["filename"]] if key else [])
            assert r["source_files"] == files
            assert len(r["checksum"]) == 64
            img = cv2.imread(str(root / sd["filename"]), cv2.IMREAD_COLOR)[:, :, ::-1]
            np.testing.assert_array_equal(ingested.read("image", r["index"]), img)  # RGB


def check_depth(rec: Recording, world: World, j: int, camera: str,
                depth: np.ndarray, lidar_j: int | None = None) -> tuple[int, int]:
    """Assert ``depth`` (stored for frame ``j`` of ``rec``) equals an independent projection of
    the frame's scan from the recording's own poses (the devkit's filters, nearest pixel centre,
    closest point wins), and that the LiDAR point behind each pixel lies on the world surface
    (1 mm).  Returns (static points behind pixels, those the camera's exact sub-pixel ray also
    hits at their depth ±1 mm); the others must be occluded from the camera (hit in front)."""
    moving = [i for i, m in world.moving_flags().items() if m]
    k = rec.camera(camera).intrinsics
    f = rec.frames[j]
    fl = rec.frames[j if lidar_j is None else lidar_j]  # the frame whose scan was projected
    w_c = f.cameras[camera].world_T_camera.matrix
    w_l = fl.lidar.world_T_lidar.matrix
    pw = fl.lidar.points[:, :3].astype(np.float64) @ w_l[:3, :3].T + w_l[:3, 3]
    c_w = np.linalg.inv(w_c)
    p = pw @ c_w[:3, :3].T + c_w[:3, 3]
    z = p[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = np.stack([k.fx * p[:, 0] / z + k.cx, k.fy * p[:, 1] / z + k.cy], 1)
        keep = ((z > 1) & (uv[:, 0] > 1) & (uv[:, 0] < k.width - 1) & (uv[:, 1] > 1)
                & (uv[:, 1] < k.height - 1))
    uv, z, pw = uv[keep], z[keep], pw[keep]
    col, row = np.floor(uv + 0.5).astype(int).T
    want = np.full((k.height, k.width), np.inf)
    np.minimum.at(want, (row, col), z)
    want[np.isinf(want)] = 0
    np.testing.assert_array_equal(depth > 0, want > 0)
    np.testing.assert_allclose(depth, want, atol=1e-5, rtol=0)
    win = np.flatnonzero(z == want[row, col])
    t_l = (fl.lidar.timestamp_us - rec.start_timestamp_us) / 1e6
    seg = pw[win] - w_l[:3, 3]
    hl = world.raycast(w_l[:3, 3], seg, t_l)
    static = ~np.isin(hl.instance, moving)
    np.testing.assert_allclose(hl.distance[static], np.linalg.norm(seg, axis=1)[static],
                               atol=1e-3)
    ray = np.linalg.solve(k.matrix(), np.c_[uv[win], np.ones(len(win))].T).T  # z = 1
    ray_w = ray @ w_c[:3, :3].T
    t_c = (f.cameras[camera].timestamp_us - rec.start_timestamp_us) / 1e6
    hc = world.raycast(w_c[:3, 3], ray_w, t_c)
    static &= ~np.isin(hc.instance, moving)
    z_hit = hc.distance / np.linalg.norm(ray_w, axis=1)
    assert np.all(z_hit[static] <= z[win][static] + 1e-3)
    return int(static.sum()), int((np.abs(z_hit - z[win]) <= 1e-3)[static].sum())


def test_depth_is_exact(tree: tuple[Path, list[Recording]], ingested: Domain) -> None:
    """Stored keyframe depth is the independent projection, and the world's depth where the
    LiDAR hit static geometry (see :func:`check_depth`)."""
    n_static = n_match = 0
    for s, rec in enumerate(tree[1]):
        world = World.generate(CONFIG.seed * 1000 + s)
        for j in (0, 6):
            a, b = check_depth(rec, world, j, "CAM_FRONT", ingested.read("depth", 7 * s + j))
            n_static, n_match = n_static + a, n_match + b
    assert n_static > 1000
    assert n_match > 0.9 * n_static


@pytest.fixture(scope="module")
def back_tree(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Recording, World]:
    """One scene with CAM_FRONT and a wide CAM_BACK (fx as CAM_BACK's 809 px at 1600 wide)."""
    preset = writer.rig(size=(320, 180))
    front = preset.cameras[0]
    yaw = Pose.from_rt([[-1, 0, 0], [0, -1, 0], [0, 0, 1]], [-1.0, 0.0, 0.0])
    f = 809.22 * 320 / 1600
    back = CameraSpec("CAM_BACK", Intrinsics(f, f, 159.5, 89.5, 320, 180),
                      yaw @ front.vehicle_T_camera)
    world = World.generate(5)
    rec = record_drive(world, name="back", seed=5, cameras=(front, back), lidar=preset.lidar,
                       n_frames=7, fps=preset.fps, speed_mps=preset.speed_mps,
                       camera_height_m=preset.camera_height_m, start_x_m=60.0)
    out = tmp_path_factory.mktemp("nuscenes_back")
    writer.write([rec], out)
    return out, rec, world


def test_other_camera(back_tree: tuple[Path, Recording, World], tmp_path: Path) -> None:
    root, rec, world = back_tree
    store = create_store(tmp_path / "s")
    ingest(open_source("nuscenes", root, SourceOptions(camera="CAM_BACK")), store, "back")
    d = store.domain("back")
    assert d.attrs["camera"] == "CAM_BACK"
    r = d.row(0)
    assert (r["camera"], r["fx"], r["cx"]) == ("CAM_BACK", 809.22 * 320 / 1600, 159.5)
    assert r["fov_x_deg"] == pytest.approx(89.3, abs=0.05)
    np.testing.assert_allclose(np.reshape(r["world_T_camera"], (4, 4)),
                               rec.frames[0].cameras["CAM_BACK"].world_T_camera.matrix, atol=1e-9)
    n_static, n_match = check_depth(rec, world, 0, "CAM_BACK", d.read("depth", 0))
    assert n_static > 200
    assert n_match > 0.9 * n_static
    assert validate_store(store.url, deep=True) == []


# -- options: splits, versions, cameras ----------------------------------------------------


def test_split_lists() -> None:
    sizes = {n: len(split_scenes(n)) for n in ("train", "val", "test", "mini_train", "mini_val")}
    assert sizes == {"train": 700, "val": 150, "test": 150, "mini_train": 8, "mini_val": 2}
    full = [set(split_scenes(n)) for n in ("train", "val", "test")]
    assert len(set.union(*full)) == 1000
    # v1.0-mini draws from trainval: two mini_train scenes (0553, 0796) are in val.
    assert set(split_scenes("mini_train")) | set(split_scenes("mini_val")) <= full[0] | full[1]
    assert {"scene-0553", "scene-0796"} <= full[1]
    assert split_scenes("mini_val") == ("scene-0103", "scene-0916")
    with pytest.raises(UsageError, match="--split-file"):
        split_scenes("trainval")


def test_splits_select_scenes(tree: tuple[Path, list[Recording]], tmp_path: Path) -> None:
    root = tree[0]

    def plan(**kw: Any) -> list[tuple[str, str]]:
        refs = NuScenesSource(root, SourceOptions(**kw)).plan()
        return sorted({(r.sequence, r.split) for r in refs})

    assert plan() == [("scene-0061", "mini_train"), ("scene-0103", "mini_val")]
    assert plan(split="mini_val") == [("scene-0103", "mini_val")]
    assert plan(split="train") == [("scene-0061", "train")]  # a mini scene is in train too
    assert plan(split="test") == []
    f = tmp_path / "my_split.txt"
    f.write_text("# scenes\nscene-0103\n\nscene-0999  # not in this tree\n")
    assert plan(split_file=f) == [("scene-0103", "my_split")]
    with pytest.raises(UsageError, match="not both"):
        NuScenesSource(root, SourceOptions(split="mini_val", split_file=f))
    with pytest.raises(UsageError, match="unknown nuScenes split 'bogus'"):
        NuScenesSource(root, SourceOptions(split="bogus"))
    with pytest.raises(MissingFileError, match=r"nope\.txt"):
        NuScenesSource(root, SourceOptions(split_file=tmp_path / "nope.txt")).plan()


def test_versions_and_cameras(tree: tuple[Path, list[Recording]], tmp_path: Path) -> None:
    root = tmp_path / "root"
    shutil.copytree(tree[0] / VERSION, root / VERSION)
    shutil.copytree(tree[0] / VERSION, root / "v1.0-trainval")
    with pytest.raises(UsageError, match=r"several version folders \['v1.0-mini', 'v1.0-trainval'"):
        NuScenesSource(root, SourceOptions())
    assert NuScenesSource(root, SourceOptions(split="mini_train")).version == "v1.0-mini"
    assert NuScenesSource(root, SourceOptions(split="val")).version == "v1.0-trainval"
    src = NuScenesSource(tree[0], SourceOptions(camera="CAM_FRONT"))
    assert isinstance(src, Source)
    assert pickle.loads(pickle.dumps(src)).plan() == src.plan()  # workers get it pickled
    with pytest.raises(MissingFileError, match=r"no v1\.0-"):
        NuScenesSource(tmp_path / "root" / VERSION, SourceOptions())
    with pytest.raises(UsageError, match=r"'CAM_BACK' is not a camera channel .*\['CAM_FRONT'\]"):
        NuScenesSource(tree[0], SourceOptions(camera="CAM_BACK")).plan()


# -- bad input -----------------------------------------------------------------------------

Damage = Callable[[Path, dict[str, Any]], tuple[str, str]]


def _first(t: dict[str, list[dict[str, Any]]], scene: int = 0, key: bool = True) -> dict[str, Any]:
    """The first CAM_FRONT keyframe (or sweep) sample_data of scene ``scene``."""
    cams = [r for r in t["sample_data"] if r["fileformat"] == "jpg" and r["is_key_frame"] == key]
    per = len(cams) // 2
    return cams[scene * per]


def _lidar_of(t: dict[str, list[dict[str, Any]]], cam: dict[str, Any]) -> dict[str, Any]:
    return next(r for r in t["sample_data"] if r["fileformat"] == "pcd" and r["is_key_frame"]
                and r["sample_token"] == cam["sample_token"])


def _edit(root: Path, table: str, token: str, fn: Callable[[dict[str, Any]], None]) -> None:
    records = tables(root)[table]
    fn(next(r for r in records if r["token"] == token))
    save(root, table, records)


def _cam_cs(root: Path, cam: dict[str, Any]) -> str:
    return str(cam["calibrated_sensor_token"])


def d_cs_rotation(root: Path, cam: dict[str, Any]) -> tuple[str, str]:
    tok = _cam_cs(root, cam)
    _edit(root, "calibrated_sensor", tok, lambda r: r.update(rotation=[1.1, 0, 0, 0.2]))
    return "calibrated_sensor.json", f"calibrated_sensor[{tok}].rotation"


def d_ego_rotation(root: Path, cam: dict[str, Any]) -> tuple[str, str]:
    tok = cam["ego_pose_token"]
    _edit(root, "ego_pose", tok, lambda r: r.update(rotation=[0.5, 0.5, 0.5, 0.6]))
    return "ego_pose.json", f"ego_pose[{tok}].rotation"


def d_lidar_ego_rotation(root: Path, cam: dict[str, Any]) -> tuple[str, str]:
    tok = _lidar_of(tables(root), cam)["ego_pose_token"]
    _edit(root, "ego_pose", tok, lambda r: r.update(rotation=[0.0, 0.0, 0.0, 0.0]))
    return "ego_pose.json", f"ego_pose[{tok}].rotation"


def d_nan_intrinsic(root: Path, cam: dict[str, Any]) -> tuple[str, str]:
    tok = _cam_cs(root, cam)
    _edit(root, "calibrated_sensor", tok, lambda r: r["camera_intrinsic"][0].__setitem__(0, np.nan))
    return "calibrated_sensor.json", f"calibrated_sensor[{tok}].camera_intrinsic"


def d_malformed_intrinsic(root: Path, cam: dict[str, Any]) -> tuple[str, str]:
    tok = _cam_cs(root, cam)
    _edit(root, "calibrated_sensor", tok, lambda r: r.update(camera_intrinsic=[]))
    return "calibrated_sensor.json", f"calibrated_sensor[{tok}].camera_intrinsic"


def d_malformed_translation(root: Path, cam: dict[str, Any]) -> tuple[str, str]:
    tok = _cam_cs(root, cam)
    _edit(root, "calibrated_sensor", tok, lambda r: r.update(translation=[1.0, "x"]))
    return "calibrated_sensor.json", f"calibrated_sensor[{tok}].translation"


def d_missing_cs(root: Path, cam: dict[str, Any]) -> tuple[str, str]:
    tok = _cam_cs(root, cam)
    save(root, "calibrated_sensor", [r for r in tables(root)["calibrated_sensor"]
                                     if r["token"] != tok])
    return "calibrated_sensor.json", f"sample_data[{cam['token']}].calibrated_sensor_token"


def d_missing_file(root: Path, cam: dict[str, Any]) -> tuple[str, str]:
    _edit(root, "sample_data", cam["token"], lambda r: r.update(filename="samples/CAM_FRONT/x.jpg"))
    return "samples/CAM_FRONT/x.jpg", f"sample_data[{cam['token']}].filename"


def d_escape(root: Path, cam: dict[str, Any]) -> tuple[str, str]:
    _edit(root, "sample_data", cam["token"], lambda r: r.update(filename="../../x.jpg"))
    return "../../x.jpg", f"sample_data[{cam['token']}].filename"


def d_truncated_pcd(root: Path, cam: dict[str, Any]) -> tuple[str, str]:
    name = _lidar_of(tables(root), cam)["filename"]
    data = (root / name).read_bytes()
    (root / name).write_bytes(data[: len(data) - 7])
    return name, "LIDAR_TOP points"


def d_garbage_jpeg(root: Path, cam: dict[str, Any]) -> tuple[str, str]:
    (root / cam["filename"]).write_bytes(b"not a jpeg at all" * 10)
    return cam["filename"], "image"


def d_wrong_size_jpeg(root: Path, cam: dict[str, Any]) -> tuple[str, str]:
    _, buf = cv2.imencode(".jpg", np.zeros((90, 160, 3), np.uint8))
    (root / cam["filename"]).write_bytes(buf.tobytes())
    return cam["filename"], "image"


BAD = [  # (damage, error, frames of the tree it breaks)
    (d_cs_rotation, PoseError, 7),
    (d_ego_rotation, PoseError, 1),
    (d_lidar_ego_rotation, PoseError, 1),
    (d_nan_intrinsic, IntrinsicsError, 7),
    (d_malformed_intrinsic, CalibrationError, 7),
    (d_malformed_translation, CalibrationError, 7),
    (d_missing_cs, CalibrationError, 7),
    (d_missing_file, MissingFileError, 1),
    (d_escape, PathEscapeError, 1),
    (d_truncated_pcd, CorruptFileError, 1),
    (d_garbage_jpeg, CorruptFileError, 1),
    (d_wrong_size_jpeg, CorruptFileError, 1),
]


@pytest.mark.parametrize(("damage", "error", "n_bad"), BAD, ids=[b[0].__name__ for b in BAD])
def test_bad_input(tree: tuple[Path, list[Recording]], tmp_path: Path, damage: Damage,
                   error: type[Exception], n_bad: int) -> None:
    """Each damage raises its error naming the file, the frame and the field; under skip the
    frames it breaks are reported and the rest make a valid store."""
    root = tmp_path / "root"
    shutil.copytree(tree[0], root)
    cam = _first(tables(root), scene=1)  # the second scene: the first one's shards get written
    file, fld = damage(root, cam)
    frame = f"nuscenes/scene-0103/{cam['token']}"
    source = open_source("nuscenes", root)
    store = create_store(tmp_path / "store")
    with pytest.raises(error) as info:
        ingest(source, store, "nus", shard_frames=4)
    msg = str(info.value)
    for part in (file, f"frame {frame}", f"field {fld}"):
        assert part in msg, (part, msg)
    res = ingest(source, store, "nus2", shard_frames=4, on_error="skip")
    assert res.frames == 14 - n_bad
    assert res.skipped[0]["frame"] == frame
    assert res.skipped[0]["error"] == error.__name__
    assert len(res.skipped) == n_bad
    assert store.domain("nus2").report()["skipped"] == res.skipped
    assert validate_store(store.url, domain="nus2", deep=True) == []


def test_raise_keeps_what_was_written(tree: tuple[Path, list[Recording]], tmp_path: Path) -> None:
    """A truncated scan in the last keyframe stops the ingest; the shards before it stay, and
    the rerun after the file is repaired resumes from them."""
    root = tmp_path / "root"
    shutil.copytree(tree[0], root)
    cam = _first(tables(root), scene=1, key=True)
    pcd = root / _lidar_of(tables(root), cam)["filename"]
    good = pcd.read_bytes()
    d_truncated_pcd(root, cam)
    store = create_store(tmp_path / "store")
    with pytest.raises(CorruptFileError, match="is not a multiple of 20"):
        ingest(open_source("nuscenes", root), store, "nus", shard_frames=4)
    pcd.write_bytes(good)
    res = ingest(open_source("nuscenes", root), store, "nus", shard_frames=4)
    assert (res.resumed, res.frames) == (1, 14)
    assert validate_store(store.url, deep=True) == []


def test_bad_tables(tree: tuple[Path, list[Recording]], tmp_path: Path) -> None:
    root = tmp_path / "root"
    shutil.copytree(tree[0], root)
    (root / VERSION / "ego_pose.json").unlink()
    with pytest.raises(MissingFileError, match=r"ego_pose.json \(field ego_pose\): table is miss"):
        open_source("nuscenes", root).plan()
    (root / VERSION / "ego_pose.json").write_text("[{")
    with pytest.raises(CorruptFileError, match=r"ego_pose.json: not valid JSON"):
        open_source("nuscenes", root).plan()
    (root / VERSION / "ego_pose.json").write_text('[{"translation": [0, 0, 0]}]')
    with pytest.raises(CalibrationError, match=r"ego_pose.json \(field \[0\].token\)"):
        open_source("nuscenes", root).plan()
    shutil.copy(tree[0] / VERSION / "ego_pose.json", root / VERSION / "ego_pose.json")
    t = tables(root)
    cam = _first(t, scene=0, key=False)
    _edit(root, "sample_data", cam["token"], lambda r: r.update(sample_token="nope"))
    with pytest.raises(CalibrationError, match=rf"sample_data\[{cam['token']}\].sample_token"):
        open_source("nuscenes", root).plan()
    assert isinstance(CalibrationError("x"), SourceError)


def test_cli(tree: tuple[Path, list[Recording]], tmp_path: Path,
             capsys: pytest.CaptureFixture[str]) -> None:
    """``dstdata ingest nuscenes ROOT --store S``: a split file, and a damaged frame that
    ``--on-error skip`` reports while ``raise`` exits 1 naming it."""
    from dstdata.cli import main

    root = tmp_path / "root"
    shutil.copytree(tree[0], root)
    cam = _first(tables(root), scene=1, key=False)
    d_garbage_jpeg(root, cam)
    split = tmp_path / "val_scenes.txt"
    split.write_text("scene-0103\n")
    store = str(tmp_path / "store")
    args = ["ingest", "nuscenes", str(root), store, "--split-file", str(split)]
    assert main(args) == 1
    assert f"frame nuscenes/scene-0103/{cam['token']}, field image" in capsys.readouterr().err
    assert main([*args, "--on-error", "skip", "--overwrite"]) == 0
    d = open_store(store).domain("nuscenes")
    assert len(d) == 6
    assert set(d.frames.column("split").to_pylist()) == {"val_scenes"}
    assert d.report()["skipped"][0]["frame"] == f"nuscenes/scene-0103/{cam['token']}"
    assert main(["validate", store, "--deep"]) == 0


# -- the official devkit -------------------------------------------------------------------


def _match_points(ours: Any, theirs: Any) -> None:
    """Same points, same order (both keep the scan's order), to 1e-3 px / 1e-4 m."""
    (uv_a, z_a), (uv_b, z_b) = ours, theirs
    assert uv_a.shape == uv_b.shape, (uv_a.shape, uv_b.shape)
    np.testing.assert_allclose(uv_a, uv_b, atol=1e-3, rtol=0)
    np.testing.assert_allclose(z_a, z_b, atol=1e-4, rtol=0)


@pytest.mark.devkit
def test_devkit_points_behind_stored_depth(tree: tuple[Path, list[Recording]],
                                           ingested: Domain) -> None:
    """``map_pointcloud_to_image`` of the devkit gives the adapter's points (1e-3 px, 1e-4 m;
    the devkit rounds each transform step to float32), and the stored depth at each point's
    pixel ``floor(uv + 0.5)`` is the least devkit depth there, with no other pixel set."""
    if not DEVKIT_PY.exists():
        pytest.skip(f"{DEVKIT_PY} is absent; build it with `bash .ci/devkit-env.sh`")
    root = tree[0]
    proc = subprocess.run([str(DEVKIT_PY), str(DEVKIT_SCRIPT), str(root), VERSION, "CAM_FRONT"],
                          capture_output=True, text=True, timeout=300, check=False)
    assert proc.returncode == 0, proc.stderr[-3000:]
    res = json.loads(proc.stdout.strip().splitlines()[-1])
    for name in ("train", "val", "test", "mini_train", "mini_val"):
        assert sorted(res["splits"][name]) == sorted(split_scenes(name)), name
    source = NuScenesSource(root, SourceOptions())
    refs = {r.frame_key: r for r in source.plan()}
    index = {r["frame_key"]: r["index"] for r in rows(ingested)}
    assert len(res["samples"]) == 4
    for s in res["samples"]:
        ref = refs[s["cam_token"]]
        assert ref.payload["lidar"]["token"] == s["lidar_token"]
        assert s["im_size"] == [ref.width, ref.height]
        uv, z = np.array(s["uv"]).reshape(-1, 2), np.array(s["depth"])
        assert len(z) > 500
        proj = source.project(ref)
        _match_points((proj.uv, proj.depth), (uv, z))
        col, row = np.floor(uv + 0.5).astype(int).T
        want = np.full((ref.height, ref.width), np.inf)
        np.minimum.at(want, (row, col), z)
        got = ingested.read("depth", index[s["cam_token"]])
        assert int((got > 0).sum()) == int(np.isfinite(want).sum())
        np.testing.assert_allclose(got[row, col], want[row, col], atol=1e-4, rtol=0)


@pytest.mark.devkit
def test_devkit_other_camera(back_tree: tuple[Path, Recording, World]) -> None:
    """The same agreement for CAM_BACK (wide lens, looking backwards)."""
    if not DEVKIT_PY.exists():
        pytest.skip(f"{DEVKIT_PY} is absent; build it with `bash .ci/devkit-env.sh`")
    root = back_tree[0]
    proc = subprocess.run([str(DEVKIT_PY), str(DEVKIT_SCRIPT), str(root), VERSION, "CAM_BACK"],
                          capture_output=True, text=True, timeout=300, check=False)
    assert proc.returncode == 0, proc.stderr[-3000:]
    samples = json.loads(proc.stdout.strip().splitlines()[-1])["samples"]
    source = NuScenesSource(root, SourceOptions(camera="CAM_BACK"))
    refs = {r.frame_key: r for r in source.plan()}
    assert len(samples) == 2
    for s in samples:
        uv, z = np.array(s["uv"]).reshape(-1, 2), np.array(s["depth"])
        assert len(z) > 300
        proj = source.project(refs[s["cam_token"]])
        _match_points((proj.uv, proj.depth), (uv, z))


# -- sweeps: depth on the non-keyframe images ------------------------------------------------

FAST_SPEED_MPS = 15.0
FAST_LIDAR_AFTER_US = 45_000
#: Semantic classes the street repeats unchanged along the road (road, sidewalk, building, wall,
#: fence, terrain, sky): an ego-motion error along the road does not show on them, only on
#: objects (poles, vehicles, …).
_ALONG_ROAD = (0, 1, 2, 3, 4, 9, 10)


@pytest.fixture(scope="module")
def fast_tree(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Recording, World]:
    """One scene driven at 15 m/s with each scan 45 ms after its camera frame: a camera sweep's
    nearest scan is then the previous frame's, 38 ms earlier (0.57 m of ego motion)."""
    preset = writer.rig(size=(320, 180))
    lidar = dataclasses.replace(preset.lidar, time_offset_us=FAST_LIDAR_AFTER_US)
    world = World.generate(7)
    rec = record_drive(world, name="fast", seed=7, cameras=preset.cameras, lidar=lidar,
                       n_frames=7, fps=preset.fps, speed_mps=FAST_SPEED_MPS,
                       camera_height_m=preset.camera_height_m, start_x_m=20.0)
    out = tmp_path_factory.mktemp("nuscenes_fast")
    writer.write([rec], out)
    return out, rec, world


@pytest.fixture(scope="module")
def fast_swept(fast_tree: tuple[Path, Recording, World],
               tmp_path_factory: pytest.TempPathFactory) -> Domain:
    """``dstdata ingest nuscenes ROOT --store S --sweeps`` on the fast tree."""
    from dstdata.cli import main

    store = tmp_path_factory.mktemp("store_sweeps") / "s"
    assert main(["ingest", "nuscenes", str(fast_tree[0]), str(store), "--sweeps",
                 "--shard-frames", "4"]) == 0
    return open_store(str(store)).domain("nuscenes")


def _world_error(rec: Recording, world: World, j: int, proj: Any,
                 depth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Relative error, against the world, of the depth stored at each pixel: the winning
    point's z against the z at which the camera's ray through that point's exact sub-pixel
    position hits the world at the image's time (sub-pixel, so the rasteriser's pixel-centre
    rounding is not counted); static geometry only (moving vehicles moved between the sweep
    and the image).  Returns (errors, semantic class hit)."""
    moving = [i for i, m in world.moving_flags().items() if m]
    k = rec.camera("CAM_FRONT").intrinsics
    r = rec.frames[j].cameras["CAM_FRONT"]
    col, row = np.floor(proj.uv + 0.5).astype(int).T
    win = np.flatnonzero(np.abs(depth[row, col] - proj.depth) < 1e-4)
    ray = np.linalg.solve(k.matrix(), np.c_[proj.uv[win], np.ones(len(win))].T).T  # z = 1
    w_c = r.world_T_camera.matrix
    ray_w = ray @ w_c[:3, :3].T
    hit = world.raycast(w_c[:3, 3], ray_w, (r.timestamp_us - rec.start_timestamp_us) / 1e6)
    z_world = hit.distance / np.linalg.norm(ray_w, axis=1)
    static = ~np.isin(hit.instance, moving) & np.isfinite(z_world)
    err = np.abs(proj.depth[win] - z_world)[static] / z_world[static]
    return err, hit.semantic[static]


def _within_1pct(errors: list[tuple[np.ndarray, np.ndarray]]) -> tuple[float, float, int]:
    """(share of all pixels within 1 %, share of object pixels within 1 %, object pixels)."""
    err = np.concatenate([e for e, _ in errors])
    obj = ~np.isin(np.concatenate([c for _, c in errors]), _ALONG_ROAD)
    return float(np.mean(err <= 0.01)), float(np.mean(err[obj] <= 0.01)), int(obj.sum())


def test_sweeps_get_depth_within_1pct_of_the_world(fast_tree: tuple[Path, Recording, World],
                                                   fast_swept: Domain) -> None:
    """``--sweeps``: every camera sweep carries depth from the LiDAR sample_data nearest in
    time (the previous frame's scan, 38 ms and 0.57 m of ego motion before the image, not the
    next one 45 ms after), equal to an independent projection through the recording's poses,
    and within 1 % of the world's depth (:func:`_world_error`) on ≥ 97 % of the static pixels
    and ≥ 85 % of those on objects (poles, parked cars: LiDAR points the camera sees past are
    the rest); keyframes keep their sample's scan."""
    root, rec, world = fast_tree
    t = tables(root)
    lidar = {r["filename"]: r for r in t["sample_data"] if r["fileformat"] == "pcd"}
    source = NuScenesSource(root, SourceOptions(sweeps=True))
    refs = source.plan()
    got = rows(fast_swept)
    assert fast_swept.attrs["sweeps_depth"] is True
    assert validate_store(fast_swept.store.url, deep=True) == []
    errors = []
    for j in range(7):
        r = got[j]
        key = j in (0, 6)
        assert r["depth_kind"] == "lidar" and r["depth_valid_count"] > 500
        scan_file = r["source_files"][1]
        lj = j if key else j - 1
        assert scan_file.startswith("samples/" if lj in (0, 6) else "sweeps/LIDAR_TOP/")
        assert lidar[scan_file]["timestamp"] == rec.frames[lj].lidar.timestamp_us
        depth = fast_swept.read("depth", j)
        check_depth(rec, world, j, "CAM_FRONT", depth, lidar_j=lj)  # the independent projection
        if not key:
            errors.append(_world_error(rec, world, j, source.project(refs[j]), depth))
    share, share_obj, n_obj = _within_1pct(errors)
    assert sum(len(e) for e, _ in errors) > 5000 and n_obj > 500
    assert share >= 0.97 and share_obj >= 0.85, (share, share_obj)


def test_sweep_depth_needs_the_ego_motion(fast_tree: tuple[Path, Recording, World]) -> None:
    """The 1 % check can fail: the same scans moved into the camera without the ego motion
    between the two timestamps (the mounting extrinsics only) miss both thresholds."""
    from dstdata.lidar import rasterize_depth
    from dstdata.sources.nuscenes import project_lidar

    _root, rec, world = fast_tree
    cam = rec.camera("CAM_FRONT")
    camera_T_lidar = cam.vehicle_T_camera.inverse() @ rec.lidar.vehicle_T_lidar
    errors = []
    for j in range(1, 6):
        proj = project_lidar(rec.frames[j - 1].lidar.points, camera_T_lidar, cam.intrinsics)
        wrong = rasterize_depth(proj.points, cam.intrinsics, min_depth_m=1.0)
        errors.append(_world_error(rec, world, j, proj, wrong))
    share, share_obj, _n = _within_1pct(errors)
    assert share < 0.95 and share_obj < 0.6, (share, share_obj)


def test_sweep_pairing_limits(tree: tuple[Path, list[Recording]], tmp_path: Path) -> None:
    """Without LiDAR sweeps in the tables, a camera sweep pairs with a LiDAR keyframe only
    within MAX_SWEEP_GAP_US (frame 1: 53 ms; frames 2–5: ≥ 113 ms, no depth); the option is
    refused by readers that do not read it; ``project`` of an unpaired sweep says why."""
    from dstdata.sources.nuscenes import MAX_SWEEP_GAP_US

    root = tmp_path / "root"
    shutil.copytree(tree[0], root)
    t = tables(root)
    save(root, "sample_data", [r for r in t["sample_data"]
                               if not (r["fileformat"] == "pcd" and not r["is_key_frame"])])
    source = NuScenesSource(root, SourceOptions(sweeps=True))
    refs = [r for r in source.plan() if r.sequence == SCENES[0]]
    assert [("lidar" in r.payload) for r in refs] == [True, True, False, False, False, False,
                                                      True]
    assert MAX_SWEEP_GAP_US == 100_000
    with pytest.raises(UsageError, match=r"sweep without a LIDAR_TOP scan: no LIDAR_TOP "
                                         r"sample_data within 100000 µs"):
        source.project(refs[3])
    with pytest.raises(UsageError, match="--sweeps"):
        NuScenesSource(root, SourceOptions()).project(refs[3])
    with pytest.raises(UsageError, match=r"option sweeps \(--sweeps\) is not read .*'nuscenes'"):
        open_source("ddad", root, SourceOptions(sweeps=True))


@pytest.mark.devkit
def test_devkit_points_on_sweeps(fast_tree: tuple[Path, Recording, World],
                                 tmp_path: Path) -> None:
    """The devkit's ``map_pointcloud_to_image`` on each (LiDAR sweep, camera sweep) pair the
    adapter chose gives the adapter's points (1e-3 px, 1e-4 m)."""
    if not DEVKIT_PY.exists():
        pytest.skip(f"{DEVKIT_PY} is absent; build it with `bash .ci/devkit-env.sh`")
    root = fast_tree[0]
    source = NuScenesSource(root, SourceOptions(sweeps=True))
    refs = [r for r in source.plan() if not r.payload["key"]]
    pairs = tmp_path / "pairs.json"
    pairs.write_text(json.dumps([[r.payload["lidar"]["token"], r.frame_key] for r in refs]))
    proc = subprocess.run([str(DEVKIT_PY), str(DEVKIT_SCRIPT), str(root), VERSION, "CAM_FRONT",
                           str(pairs)], capture_output=True, text=True, timeout=300, check=False)
    assert proc.returncode == 0, proc.stderr[-3000:]
    res = json.loads(proc.stdout.strip().splitlines()[-1])["pairs"]
    assert len(res) == len(refs) == 5
    for ref, p in zip(refs, res, strict=True):
        uv, z = np.array(p["uv"]).reshape(-1, 2), np.array(p["depth"])
        assert len(z) > 500
        proj = source.project(ref)
        _match_points((proj.uv, proj.depth), (uv, z))
