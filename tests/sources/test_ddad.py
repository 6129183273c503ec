"""The DDAD (DGP) adapter on synthetic scenes: frames table, exact depth against the world,
pitfalls of formats.md (quaternion order, 90 ms camera/LiDAR offset, case-insensitive datum
names, split keys, µs timestamps), options, and one test per kind of damaged input.

The tree (two scenes of three samples, CAMERA_01 only, 160×100, a sparse 24-beam LiDAR) is
recorded once per module through the procedural world and copied per test.  The checks read
the written JSON with plain ``json`` and their own quaternion maths.
"""

from __future__ import annotations

import json
import math
import pickle
import shutil
import zipfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from dstdata.errors import (
    CalibrationError,
    CorruptFileError,
    DstDataError,
    IntrinsicsError,
    MissingFileError,
    PathEscapeError,
    PoseError,
    UsageError,
)
from dstdata.ingest import ingest
from dstdata.sources import SourceOptions, open_source
from dstdata.sources.ddad import DEPTH_CAP_M, DdadSource, rfc3339_to_us
from dstdata.store import create_store
from dstdata.synth.drive import record_drive
from dstdata.synth.recording import LidarSpec, Recording
from dstdata.synth.world import World
from dstdata.synth.writers import ddad as writer
from dstdata.validate import validate_store

SIZE = (160, 100)
T0 = 15_616_458_249_936_530  # DDAD's shifted-epoch µs (scene 000150's first CAMERA_01 file)
SEEDS = (3, 4)


# --------------------------------------------------------------------------------------------
# The synthetic tree


def _record(world: World, seed: int, start_us: int) -> Recording:
    preset = writer.rig(size=SIZE, cameras=["CAMERA_01"])
    lidar = LidarSpec(preset.lidar.vehicle_T_lidar, tuple(np.linspace(-25.0, 5.0, 24)), 1.0,
                      preset.lidar.min_range_m, preset.lidar.max_range_m,
                      preset.lidar.time_offset_us)
    return record_drive(world, name=f"s{seed}", seed=seed, cameras=preset.cameras, lidar=lidar,
                        n_frames=3, fps=preset.fps, speed_mps=preset.speed_mps,
                        camera_height_m=preset.camera_height_m, start_timestamp_us=start_us,
                        start_x_m=60.0)


@pytest.fixture(scope="module")
def tree(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[World], list[Recording]]:
    """``(root, worlds, recordings)``: scene 000000 is train, 000001 val."""
    root = tmp_path_factory.mktemp("ddad") / "ddad"
    worlds = [World.generate(s) for s in SEEDS]
    recs = [_record(w, s, T0 + i * 100_000_000) for i, (w, s) in enumerate(zip(worlds, SEEDS,
                                                                                strict=True))]
    writer.write(recs, root)
    return root, worlds, recs


@pytest.fixture
def copy(tree: tuple[Path, list[World], list[Recording]], tmp_path: Path) -> Path:
    """A private copy of the tree, to damage."""
    return Path(shutil.copytree(tree[0], tmp_path / "ddad"))


def scene_path(root: Path, scene: str = "000000") -> Path:
    (p,) = (root / scene).glob("scene_*.json")
    return p


def read(p: Path) -> Any:
    return json.loads(p.read_text())


def write(p: Path, obj: Any) -> None:
    p.write_text(json.dumps(obj, indent=1))  # NaN written as the NaN literal


def camera_datums(scene: dict[str, Any], name: str = "CAMERA_01") -> list[dict[str, Any]]:
    return sorted((d for d in scene["data"] if d["id"]["name"].upper() == name),
                  key=lambda d: d["datum"]["image"]["filename"])


def calib_path(root: Path, scene: str = "000000") -> Path:
    key = read(scene_path(root, scene))["samples"][0]["calibration_key"]
    return root / scene / "calibration" / f"{key}.json"


def pose_matrix(p: dict[str, Any]) -> np.ndarray:
    """4×4 from a DGP pose, own quaternion maths (w, x, y, z order)."""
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


def run(root: Path, tmp: Path, name: str = "s", **kw: Any) -> Any:
    store = create_store(tmp / name)
    opts = kw.pop("options", SourceOptions())
    res = ingest(DdadSource(root, opts), store, "ddad", shard_frames=2, **kw)
    return store, res


# --------------------------------------------------------------------------------------------
# The frames table


def test_ingest_fills_the_frames_table(tree: tuple[Path, list[World], list[Recording]],
                                       tmp_path: Path) -> None:
    root, _, recs = tree
    store, res = run(root, tmp_path)
    assert res.frames == 6 and res.skipped == []
    assert validate_store(store.url, deep=True) == []
    d = store.domain("ddad")
    assert d.attrs["depth_cap_m"] == DEPTH_CAP_M and d.attrs["camera"] == "CAMERA_01"
    t = d.frames.to_pylist()
    assert [r["split"] for r in t] == ["train"] * 3 + ["val"] * 3
    assert [r["sequence"] for r in t] == ["000000"] * 3 + ["000001"] * 3
    assert [r["prev"] for r in t] == [-1, 0, 1, -1, 3, 4]
    assert [r["next"] for r in t] == [1, 2, -1, 4, 5, -1]
    spec = recs[0].cameras[0]
    calib = read(calib_path(root))
    for row, f in zip(t, [f for rec in recs for f in rec.frames], strict=True):
        cam = f.cameras["CAMERA_01"]
        assert row["timestamp_us"] == cam.timestamp_us
        assert row["frame_key"] == str(cam.timestamp_us)  # = the image file's stem
        assert Path(row["source_files"][0]).stem == row["frame_key"]
        assert all((root / p).is_file() for p in row["source_files"])
        assert (row["width"], row["height"]) == SIZE
        assert (row["fx"], row["fy"], row["cx"], row["cy"]) == (
            calib["intrinsics"][1]["fx"], calib["intrinsics"][1]["fy"],
            calib["intrinsics"][1]["cx"], calib["intrinsics"][1]["cy"])
        assert row["fov_x_deg"] == pytest.approx(2 * math.degrees(math.atan(80 / row["fx"])))
        assert row["camera_height_m"] == pytest.approx(spec.vehicle_T_camera.translation[2])
        np.testing.assert_allclose(np.reshape(row["world_T_camera"], (4, 4)),
                                   cam.world_T_camera.matrix, atol=1e-9)
        assert row["depth_kind"] == "lidar" and row["depth_valid_count"] > 100
        img = d.read("image", row["index"])
        jpeg = cv2.imread(str(root / row["source_files"][0]))[:, :, ::-1]
        np.testing.assert_array_equal(img, jpeg)  # RGB, exactly the decoded file


def _own_depth(root: Path, scene: str, j: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Independent depth of sample ``j``: ``(depth, uv of each pixel's winner, world points of
    the winners)``; z-buffer with the documented rule (nearest pixel centre, closest wins)."""
    sp = scene_path(root, scene)
    sc = read(sp)
    by_key = {d["key"]: d for d in sc["data"]}
    sample = sc["samples"][j]
    datums = [by_key[k] for k in sample["datum_keys"]]
    pc = next(d for d in datums if d["id"]["name"] == "LIDAR")["datum"]["point_cloud"]
    img = next(d for d in datums if d["id"]["name"] == "CAMERA_01")["datum"]["image"]
    calib = read(calib_path(root, scene))
    k = calib["intrinsics"][calib["names"].index("CAMERA_01")]
    w_l, w_c = pose_matrix(pc["pose"]), pose_matrix(img["pose"])
    pts = np.load(sp.parent / pc["filename"])["data"][:, :3]
    world = pts @ w_l[:3, :3].T + w_l[:3, 3]
    cam = (world - w_c[:3, 3]) @ w_c[:3, :3]
    keep = (cam[:, 2] > 1e-3) & (cam[:, 2] <= DEPTH_CAP_M)
    cam, world = cam[keep], world[keep]
    u = k["fx"] * cam[:, 0] / cam[:, 2] + k["cx"]
    v = k["fy"] * cam[:, 1] / cam[:, 2] + k["cy"]
    col, row = np.floor(u + 0.5).astype(int), np.floor(v + 0.5).astype(int)
    w, h = img["width"], img["height"]
    inside = (col >= 0) & (col < w) & (row >= 0) & (row < h)
    depth = np.zeros((h, w), np.float32)
    uv = np.full((h, w, 2), np.nan)
    wp = np.full((h, w, 3), np.nan)
    for i in np.flatnonzero(inside)[np.argsort(-cam[inside, 2], kind="stable")]:
        depth[row[i], col[i]] = cam[i, 2]
        uv[row[i], col[i]] = u[i], v[i]
        wp[row[i], col[i]] = world[i]
    return depth, uv, wp


def test_depth_equals_world_where_the_lidar_hit(
    tree: tuple[Path, list[World], list[Recording]], tmp_path: Path
) -> None:
    """Stored depth equals an independent projection through the two datum poses, and the
    camera ray through each winning point's sub-pixel position hits the (static) world at the
    stored depth, ±1 mm, unless something nearer occludes it (the LiDAR sees from elsewhere)."""
    root, worlds, recs = tree
    store, _ = run(root, tmp_path)
    d = store.domain("ddad")
    n_static = n_match = 0
    for idx in range(len(d)):
        s, j = divmod(idx, 3)
        stored = d.read("depth", idx)
        own, uv, wp = _own_depth(root, f"{s:06d}", j)
        np.testing.assert_allclose(stored, own, rtol=1e-6, atol=0)
        world, f = worlds[s], recs[s].frames[j]
        moving = [i for i, m in f.moving.items() if m]
        rows, cols = np.nonzero(stored)
        # LiDAR points on moving traffic moved during the 90 ms: leave them out.
        o_l = f.lidar.world_T_lidar.translation
        t_l = (f.lidar.timestamp_us - recs[s].start_timestamp_us) / 1e6
        on_moving = np.isin(world.raycast(o_l, wp[rows, cols] - o_l, t_l).instance, moving)
        cam = f.cameras["CAMERA_01"]
        k = recs[s].cameras[0].intrinsics
        ray = np.stack([(uv[rows, cols, 0] - k.cx) / k.fx, (uv[rows, cols, 1] - k.cy) / k.fy,
                        np.ones(len(rows))], 1) @ cam.world_T_camera.rotation.T
        t_c = (cam.timestamp_us - recs[s].start_timestamp_us) / 1e6
        hit = world.raycast(cam.world_T_camera.translation, ray, t_c)
        static = ~on_moving & ~np.isin(hit.instance, moving)
        z_hit = hit.distance / np.linalg.norm(ray, axis=1)
        z = stored[rows, cols].astype(np.float64)
        assert np.all(z_hit[static] <= z[static] + 1e-3)  # never behind the surface
        n_static += int(static.sum())
        n_match += int((np.abs(z_hit - z) <= 1e-3)[static].sum())
    assert n_static > 500
    assert n_match > 0.8 * n_static


def test_datum_poses_not_extrinsics(copy: Path) -> None:
    """Pitfall 12: projecting through the two extrinsics (ignoring the 90 ms between camera
    and LiDAR) puts the front camera's points ~0.9 m too close at 10 m/s."""
    src = DdadSource(copy, SourceOptions())
    ref = src.plan()[1]
    stored = src.load(ref).depth
    sc = read(scene_path(copy))
    calib = read(calib_path(copy))
    v_c = pose_matrix(calib["extrinsics"][calib["names"].index("CAMERA_01")])
    pc = next(d for d in sc["data"] if d["id"]["name"] == "LIDAR"
              and Path(d["datum"]["point_cloud"]["filename"]).stem == Path(ref.files[1]).stem)
    pts = np.load(copy / ref.files[1])["data"][:, :3]
    naive_z = ((pts - v_c[:3, 3]) @ v_c[:3, :3])[:, 2]
    w_c = pose_matrix(camera_datums(sc)[1]["datum"]["image"]["pose"])
    w_l = pose_matrix(pc["datum"]["point_cloud"]["pose"])
    right_z = ((pts @ w_l[:3, :3].T + w_l[:3, 3] - w_c[:3, 3]) @ w_c[:3, :3])[:, 2]
    ahead = right_z > 2
    assert np.median((right_z - naive_z)[ahead]) == pytest.approx(0.9, abs=0.05)
    assert stored.max() > 0 and np.isin(stored[stored > 0], right_z.astype(np.float32)).all()


# --------------------------------------------------------------------------------------------
# Names, splits, roots, timestamps


def test_datum_names_match_case_insensitively(copy: Path, tmp_path: Path) -> None:
    base = DdadSource(copy, SourceOptions(camera="camera_01"))
    assert base.camera == "CAMERA_01"
    want = [base.load(r).depth for r in base.plan()]
    for scene in ("000000", "000001"):
        sp = scene_path(copy, scene)
        sc = read(sp)
        for d in sc["data"]:
            d["id"]["name"] = d["id"]["name"].lower()
        write(sp, sc)
        cp = calib_path(copy, scene)
        cal = read(cp)
        cal["names"] = [n.capitalize() for n in cal["names"]]
        write(cp, cal)
    src = DdadSource(copy, SourceOptions(camera="Camera_01"))
    got = [src.load(r) for r in src.plan()]
    assert [f.camera for f in got] == ["CAMERA_01"] * 6
    for f, w in zip(got, want, strict=True):
        np.testing.assert_array_equal(f.depth, w)


def test_splits_and_split_files(copy: Path, tmp_path: Path) -> None:
    def seqs(**kw: Any) -> list[tuple[str, str]]:
        return sorted({(r.split, r.sequence) for r in DdadSource(copy, SourceOptions(**kw)).plan()})

    assert seqs() == [("train", "000000"), ("val", "000001")]
    assert seqs(split="train") == seqs(split="0") == [("train", "000000")]
    assert seqs(split="VAL") == seqs(split="1") == [("val", "000001")]
    with pytest.raises(UsageError, match="expected one of train, val, test"):
        DdadSource(copy, SourceOptions(split="holdout"))
    with pytest.raises(UsageError, match=r"split 'test' is not in scene_splits.*train \(0\)"):
        DdadSource(copy, SourceOptions(split="test")).plan()
    sf = tmp_path / "scenes.txt"
    sf.write_text("# one scene per line\n\n./000001/\n")
    assert seqs(split_file=sf) == [("val", "000001")]
    rel = scene_path(copy, "000000").relative_to(copy).as_posix()
    sf.write_text(f"{rel}\n000001  # a folder\n")
    assert seqs(split_file=sf) == [("train", "000000"), ("val", "000001")]
    with pytest.raises(UsageError, match="match no scene of the selected splits"):
        seqs(split_file=sf, split="val")  # 000000 is a train scene
    sf.write_text("000009\n")
    with pytest.raises(UsageError, match=r"match no scene.*000009"):
        DdadSource(copy, SourceOptions(split_file=sf)).plan()


def test_scene_in_two_splits_is_ingested_once(copy: Path) -> None:
    ds_path = copy / writer.DATASET_JSON
    ds = read(ds_path)
    ds["scene_splits"]["1"]["filenames"].insert(0, ds["scene_splits"]["0"]["filenames"][0])
    write(ds_path, ds)
    refs = DdadSource(copy, SourceOptions()).plan()
    assert [(r.split, r.sequence) for r in refs] == [("train", "000000")] * 3 + [
        ("val", "000001")] * 3
    val = DdadSource(copy, SourceOptions(split="val")).plan()
    assert [(r.split, r.sequence) for r in val] == [("val", "000000")] * 3 + [
        ("val", "000001")] * 3


def test_root_forms(copy: Path) -> None:
    by_dir = DdadSource(copy, SourceOptions()).plan()
    by_json = open_source("ddad", copy / writer.DATASET_JSON).plan()
    assert by_dir == by_json
    shutil.copy(copy / writer.DATASET_JSON, copy / "ddad.json")
    with pytest.raises(UsageError, match="several SceneDataset JSONs"):
        DdadSource(copy, SourceOptions())
    assert DdadSource(copy / "ddad.json", SourceOptions()).plan() == by_dir
    (copy / "ddad.json").unlink()
    with pytest.raises(MissingFileError, match="no DGP SceneDataset JSON"):
        DdadSource(copy / "000000", SourceOptions())
    with pytest.raises(UsageError, match="CAMERA_01, CAMERA_05"):
        DdadSource(copy, SourceOptions(camera="CAM_FRONT"))
    with pytest.raises(UsageError, match="'lidar'"):
        DdadSource(copy, SourceOptions(depth="dense"))
    with pytest.raises(DstDataError, match=r"no sample .* CAMERA_05"):
        DdadSource(copy, SourceOptions(camera="camera_05")).plan()


def test_rfc3339_timestamps() -> None:
    assert rfc3339_to_us("2464-11-12T01:04:09.936530Z") == 15616458249936530  # formats.md 3.1
    assert rfc3339_to_us("2463-05-15T00:38:58.415230Z") == 15569195938415230  # real sample
    assert rfc3339_to_us("1970-01-01T00:00:01.5Z") == 1_500_000
    assert rfc3339_to_us("1970-01-01T01:00:00.000000999+01:00") == 0  # sub-µs truncated
    for bad in ("15616458249936530", "2464-11-12 01:04:09", ""):
        with pytest.raises(ValueError, match="RFC 3339"):
            rfc3339_to_us(bad)


@given(st.integers(min_value=0, max_value=200_000_000_000_000_000))
def test_rfc3339_round_trips_the_writer(ts: int) -> None:
    assert rfc3339_to_us(writer.rfc3339(ts)) == ts


def test_point_cloud_columns_follow_point_format(copy: Path) -> None:
    """Columns are found by ``point_format`` (here permuted), or by field name in a structured
    array; both give the depth of the plain ``X, Y, Z, INTENSITY`` file."""
    src = DdadSource(copy, SourceOptions())
    refs = src.plan()
    want = [src.load(r).depth for r in refs[:2]]
    sp = scene_path(copy)
    sc = read(sp)
    for ref, layout in zip(refs[:2], ("permuted", "structured"), strict=True):
        npz = copy / ref.files[1]
        a = np.load(npz)["data"]
        pc = next(d["datum"]["point_cloud"] for d in sc["data"] if "point_cloud" in d["datum"]
                  and d["datum"]["point_cloud"]["filename"].endswith(npz.name))
        if layout == "permuted":
            np.savez(npz, data=a[:, [3, 2, 0, 1]])
            pc["point_format"] = ["INTENSITY", "Z", "X", "Y"]
        else:
            rec = np.zeros(len(a), dtype=[(c, "f8") for c in ("X", "Y", "Z", "INTENSITY")])
            for i, c in enumerate(("X", "Y", "Z", "INTENSITY")):
                rec[c] = a[:, i]
            np.savez(npz, data=rec)
    write(sp, sc)
    src = DdadSource(copy, SourceOptions())
    for r, w in zip(src.plan()[:2], want, strict=True):
        np.testing.assert_array_equal(src.load(r).depth, w)


def test_pickles_and_cli(copy: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from dstdata.cli import main

    src = DdadSource(copy, SourceOptions())
    ref = src.plan()[0]
    src.load(ref)  # fills the calibration cache, which does not travel
    clone = pickle.loads(pickle.dumps(src))
    np.testing.assert_array_equal(clone.load(ref).depth, src.load(ref).depth)
    assert main(["ingest", "ddad", str(copy), str(tmp_path / "s"), "--split",
                 "val", "--camera", "camera_01"]) == 0
    assert "domain ddad: 3 frames" in capsys.readouterr().out


# --------------------------------------------------------------------------------------------
# Damaged input: each names the file, the frame and the field


def _frame(root: Path, j: int, scene: str = "000000") -> str:
    d = camera_datums(read(scene_path(root, scene)))[j]
    return f"ddad/{scene}/{Path(d['datum']['image']['filename']).stem}"


def _edit_scene(root: Path, fn: Callable[[dict[str, Any]], None]) -> str:
    sp = scene_path(root)
    sc = read(sp)
    fn(camera_datums(sc)[1])
    write(sp, sc)
    return sp.name


def _edit_calib(root: Path, fn: Callable[[dict[str, Any]], None]) -> str:
    cp = calib_path(root)
    cal = read(cp)
    fn(cal)
    write(cp, cal)
    return cp.name


def _file_of(root: Path, j: int, kind: str) -> Path:
    sc = read(scene_path(root))
    d = camera_datums(sc)[j] if kind == "image" else sorted(
        (d for d in sc["data"] if d["id"]["name"] == "LIDAR"),
        key=lambda d: d["datum"]["point_cloud"]["filename"])[j]
    return root / "000000" / d["datum"][kind]["filename"]


def _set(obj: dict[str, Any], path: str, value: Any) -> None:
    *head, last = path.split(".")
    for k in head:
        obj = obj[k]
    obj[last] = value


def _damage_quat(r: Path) -> str:
    return _edit_scene(r, lambda d: _set(d, "datum.image.pose.rotation.qw",
                                         1.5 * d["datum"]["image"]["pose"]["rotation"]["qw"]))


def _damage_missing_pose(r: Path) -> str:
    return _edit_scene(r, lambda d: d["datum"]["image"].pop("pose"))


def _damage_missing_image(r: Path) -> str:
    _edit_scene(r, lambda d: _set(d, "datum.image.filename", "rgb/CAMERA_01/gone.jpg"))
    return "gone.jpg"


def _damage_escape(r: Path) -> str:
    return _edit_scene(r, lambda d: _set(d, "datum.image.filename", "../../x.png"))


def _damage_truncated_npz(r: Path) -> str:
    p = _file_of(r, 1, "point_cloud")
    p.write_bytes(p.read_bytes()[: p.stat().st_size // 2])
    return p.name


def _damage_missing_npz(r: Path) -> str:
    p = _file_of(r, 1, "point_cloud")
    p.unlink()
    return p.name


def _damage_garbage_jpeg(r: Path) -> str:
    p = _file_of(r, 1, "image")
    p.write_bytes(np.random.default_rng(0).integers(0, 256, 5000, dtype=np.uint8).tobytes())
    return p.name


def _damage_wrong_size(r: Path) -> str:
    p = _file_of(r, 1, "image")
    cv2.imwrite(str(p), np.zeros((50, 80, 3), np.uint8))
    return p.name


def _damage_nan_fx(r: Path) -> str:
    return _edit_calib(r, lambda c: _set(c["intrinsics"][1], "fx", float("nan")))


def _damage_skew(r: Path) -> str:
    return _edit_calib(r, lambda c: _set(c["intrinsics"][1], "skew", 0.5))


def _damage_no_record(r: Path) -> str:
    def drop(c: dict[str, Any]) -> None:
        for k in ("names", "intrinsics", "extrinsics"):
            del c[k][1]

    return _edit_calib(r, drop)


def _damage_extrinsic_quat(r: Path) -> str:
    return _edit_calib(r, lambda c: _set(c["extrinsics"][1]["rotation"], "qx", 3.0))


def _damage_calib_truncated(r: Path) -> str:
    p = calib_path(r)
    p.write_text(p.read_text()[:100])
    return p.name


def _damage_calib_gone(r: Path) -> str:
    p = calib_path(r)
    p.unlink()
    return p.name


# (damage, error, field named, which frames fail: one = sample 1 of scene 0, scene = scene 0)
DAMAGES = [
    (_damage_quat, PoseError, "datum.image.pose.rotation", "one"),
    (_damage_missing_pose, CorruptFileError, "datum.image.pose.rotation", "one"),
    (_damage_missing_image, MissingFileError, "datum.image.filename", "one"),
    (_damage_escape, PathEscapeError, "datum.image.filename", "one"),
    (_damage_truncated_npz, CorruptFileError, "field data", "one"),
    (_damage_missing_npz, MissingFileError, "datum.point_cloud.filename", "one"),
    (_damage_garbage_jpeg, CorruptFileError, "field image", "one"),
    (_damage_wrong_size, CorruptFileError, "expected 160x100", "one"),
    (_damage_nan_fx, IntrinsicsError, "intrinsics[1]", "scene"),
    (_damage_skew, CalibrationError, "intrinsics[1]", "scene"),
    (_damage_no_record, CalibrationError, "field names", "scene"),
    (_damage_extrinsic_quat, PoseError, "extrinsics[1].rotation", "scene"),
    (_damage_calib_truncated, CalibrationError, "not valid JSON", "scene"),
    (_damage_calib_gone, MissingFileError, "calibration_key", "scene"),
]


@pytest.mark.parametrize(("damage", "error", "field", "scope"), DAMAGES,
                         ids=[d[0].__name__[8:] for d in DAMAGES])
def test_damaged_input(copy: Path, tmp_path: Path, damage: Callable[[Path], str],
                       error: type[Exception], field: str, scope: str) -> None:
    failed = [_frame(copy, 1)] if scope == "one" else [_frame(copy, j) for j in range(3)]
    frame = failed[0]
    named = damage(copy)
    with pytest.raises(error) as e:
        run(copy, tmp_path, "raise")
    msg = str(e.value)
    assert named in msg and f"frame {frame}" in msg and field in msg, msg
    store, res = run(copy, tmp_path, "skip", on_error="skip")
    assert [s["frame"] for s in res.skipped] == failed
    assert {s["error"] for s in res.skipped} == {error.__name__}
    assert res.frames == 6 - len(failed)
    assert store.domain("ddad").report()["skipped"] == res.skipped
    assert validate_store(store.url, deep=True) == []


def _plan_bad_json(r: Path) -> str:
    sp = scene_path(r)
    sp.write_text(sp.read_text()[:-200])
    return sp.name


def _plan_bad_key(r: Path) -> str:
    sp = scene_path(r)
    sc = read(sp)
    sc["samples"][1]["datum_keys"][0] = "0" * 40
    write(sp, sc)
    return sp.name


def _plan_bad_width(r: Path) -> str:
    return _edit_scene(r, lambda d: _set(d, "datum.image.width", "wide"))


def _plan_escaping_scene(r: Path) -> str:
    ds = read(r / writer.DATASET_JSON)
    ds["scene_splits"]["1"]["filenames"] = ["../elsewhere/scene.json"]
    write(r / writer.DATASET_JSON, ds)
    return writer.DATASET_JSON


@pytest.mark.parametrize(("damage", "error", "field"), [
    (_plan_bad_json, CorruptFileError, "not valid JSON"),
    (_plan_bad_key, CorruptFileError, "samples[1].datum_keys"),
    (_plan_bad_width, CorruptFileError, "datum.image.width"),
    (_plan_escaping_scene, PathEscapeError, "scene_splits.1.filenames[0]"),
])
def test_damaged_scene_records_stop_the_plan(copy: Path, tmp_path: Path,
                                             damage: Callable[[Path], str],
                                             error: type[Exception], field: str) -> None:
    """Records the plan needs (the scene's structure) fail before anything is written, even
    under ``skip``: the frames they describe cannot be enumerated."""
    named = damage(copy)
    with pytest.raises(error) as e:
        run(copy, tmp_path, on_error="skip")
    assert named in str(e.value) and field in str(e.value), str(e.value)


def test_raise_keeps_committed_shards_and_resumes(copy: Path, tree: tuple[Path, Any, Any],
                                                  tmp_path: Path) -> None:
    npz = sorted((copy / "000001" / "point_cloud" / "LIDAR").glob("*.npz"))[-1]
    good = npz.read_bytes()
    with zipfile.ZipFile(npz, "w") as z:
        z.writestr("other.npy", b"")
    with pytest.raises(CorruptFileError, match="no array 'data'"):
        run(copy, tmp_path)
    assert [f.check for f in validate_store(str(tmp_path / "s"))] == ["incomplete"]
    npz.write_bytes(good)
    store = create_store(tmp_path / "s")
    res = ingest(DdadSource(copy, SourceOptions()), store, "ddad", shard_frames=2)
    assert (res.resumed, res.written, res.frames) == (2, 1, 6)
    assert validate_store(store.url, deep=True) == []
