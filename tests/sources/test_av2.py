"""The Argoverse 2 adapter and writer on synthetic logs: tables, exact-timestamp poses, depth
against the world, options, bad input, and the official av2 devkit.

One tree (two logs, train and val, five 20 Hz frames of ``ring_front_center`` and
``ring_side_left``; sweeps at 10 Hz) is recorded once per module; tests that damage it work on
a copy.  The ``av2`` test runs ``av2_devkit.py`` in the separate environment ``.av2-venv``
(``bash .ci/av2-env.sh``) and compares the devkit's intrinsics, poses and projected points
with the adapter's.
"""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.feather as feather
import pytest

from dstdata.errors import (
    CalibrationError,
    CorruptFileError,
    IntrinsicsError,
    MissingFileError,
    PoseError,
    UsageError,
)
from dstdata.ingest import ingest
from dstdata.sources import SourceOptions, open_source
from dstdata.sources.av2 import MAX_LIDAR_GAP_NS, Av2Source
from dstdata.store import Domain, create_store
from dstdata.synth import SynthConfig, record
from dstdata.synth.recording import Recording
from dstdata.synth.world import World
from dstdata.synth.writers import av2 as writer
from dstdata.types import Pose
from dstdata.validate import validate_store

ROOT = Path(__file__).resolve().parents[2]
AV2_PY = ROOT / ".av2-venv" / "bin" / "python"
AV2_SCRIPT = Path(__file__).with_name("av2_devkit.py")
CONFIG = SynthConfig(frames=5, sequences=2, seed=3, size=(155, 205),  # the portrait aspect
                     cameras=("ring_front_center", "ring_side_left"))
CAMERA = "ring_front_center"


@pytest.fixture(scope="module")
def tree(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[Recording]]:
    recs = record("av2", CONFIG)
    out = tmp_path_factory.mktemp("av2")
    writer.write(recs, out)
    return out, recs


@pytest.fixture(scope="module")
def ingested(tree: tuple[Path, list[Recording]],
             tmp_path_factory: pytest.TempPathFactory) -> Domain:
    store = create_store(tmp_path_factory.mktemp("store") / "s")
    ingest(open_source("av2", tree[0]), store, "av2", shard_frames=4)
    return store.domain("av2")


def logs(root: Path) -> list[Path]:
    return sorted((p for p in root.glob("*/*") if (p / "sensors").is_dir()),
                  key=lambda p: p.name)


def table(path: Path) -> dict[str, list[Any]]:
    return feather.read_table(str(path)).to_pydict()


def save(path: Path, cols: dict[str, list[Any]]) -> None:
    old = feather.read_table(str(path))
    feather.write_feather(pa.table({c: pa.array(v, old.schema.field(c).type)
                                    for c, v in cols.items()}), str(path))


# -- the writer's layout ---------------------------------------------------------------------


def test_layout_and_tables(tree: tuple[Path, list[Recording]]) -> None:
    """The real log layout and column types; sweeps at 10 Hz in the ego frame (float16); one
    pose row per sensor timestamp, the nine cameras' a few ns apart."""
    root, recs = tree
    assert {p.parent.name for p in logs(root)} == {"train", "val"}
    d = root / "train" / writer.log_id(recs[0])
    intr = feather.read_table(str(d / "calibration" / "intrinsics.feather"))
    assert intr.column_names == ["sensor_name", "fx_px", "fy_px", "cx_px", "cy_px", "k1", "k2",
                                 "k3", "height_px", "width_px"]
    assert str(intr.schema.field("width_px").type) == "int64"
    lidar = sorted((d / "sensors" / "lidar").iterdir())
    assert len(lidar) == 3  # frames 0, 2, 4 of 5
    sweep = feather.read_table(str(lidar[0]))
    assert [str(sweep.schema.field(c).type) for c in sweep.column_names] == [
        "halffloat", "halffloat", "halffloat", "uint8", "uint8", "uint32"]
    # ego frame: the returns sit around the ego origin 0.33 m above the road, so the road is
    # at z ≈ −0.33 in the sweep
    z = sweep.column("z").to_numpy().astype(np.float64)
    assert abs(np.median(z[z < 0]) + writer.EGO_ABOVE_GROUND_M) < 0.05
    poses = table(d / "city_SE3_egovehicle.feather")
    ts = poses["timestamp_ns"]
    assert ts == sorted(ts) and len(ts) == 5 * len(writer.ALL_CAMERAS) + 3
    assert min(np.diff(ts)) == 2  # two cameras' stamps 2 ns apart
    cams = sorted(int(p.stem) for p in (d / "sensors" / "cameras" / CAMERA).iterdir())
    assert set(cams) <= set(ts) and all(t % 1000 == 217 for t in cams)


# -- frames table ----------------------------------------------------------------------------


def test_frames_table(tree: tuple[Path, list[Recording]], ingested: Domain) -> None:
    recs = tree[1]
    got = [ingested.row(i) for i in range(len(ingested))]
    assert len(got) == 10
    assert validate_store(ingested.store.url, deep=True) == []
    by_log = {writer.log_id(r): (r, "train" if i == 0 else "val") for i, r in enumerate(recs)}
    city = writer.city_T_world()
    for r in got:
        rec, split = by_log[r["sequence"]]
        mine = [x for x in got if x["sequence"] == r["sequence"]]
        j = mine.index(r)
        cam = rec.frames[j].cameras[CAMERA]
        ns = cam.timestamp_us * 1000 + 217
        assert (r["frame_key"], r["timestamp_us"], r["split"]) == (str(ns), cam.timestamp_us,
                                                                    split)
        k = rec.camera(CAMERA).intrinsics
        assert [r["fx"], r["fy"], r["cx"], r["cy"], r["width"], r["height"]] == [
            k.fx, k.fy, k.cx, k.cy, 155, 205]
        np.testing.assert_allclose(np.reshape(r["world_T_camera"], (4, 4)),
                                   (city @ cam.world_T_camera).matrix, atol=1e-9)
        assert r["camera_height_m"] is None
        assert r["depth_kind"] == "lidar" and r["depth_valid_count"] > 1000
        lj = j - j % 2  # the nearest sweep: this frame's, or the previous frame's (40 ms)
        sweep = f"{rec.frames[lj].lidar.timestamp_us * 1000}.feather"
        assert r["source_files"] == [
            f"{split}/{r['sequence']}/sensors/cameras/{CAMERA}/{ns}.jpg",
            f"{split}/{r['sequence']}/sensors/lidar/{sweep}"]
        assert r["prev"] == (r["index"] - 1 if j else -1)
    attrs = ingested.attrs
    assert attrs["lens_model"].startswith("pinhole")
    assert attrs["lens_k1_k2_k3"] == {lid: [-0.245, -0.212167, 0.328694] for lid in by_log}


#: Semantic classes the street repeats unchanged along the road (road, sidewalk, building, wall,
#: fence, terrain, sky): an ego-motion error along the road shows only on the other ones.
_ALONG_ROAD = (0, 1, 2, 3, 4, 9, 10)


def _world_error(rec: Recording, world: World, j: int, proj: Any,
                 depth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Relative error against the world of the depth stored at each pixel of frame ``j``: the
    winning point's z against the z where the camera's ray through its exact sub-pixel
    position hits the world at the image's time; static geometry only.  Returns (errors,
    semantic class hit)."""
    moving = [i for i, m in world.moving_flags().items() if m]
    k = rec.camera(CAMERA).intrinsics
    r = rec.frames[j].cameras[CAMERA]
    w_c = r.world_T_camera.matrix
    col, row = np.floor(proj.uv + 0.5).astype(int).T
    win = np.flatnonzero(np.abs(depth[row, col] - proj.depth) < 1e-4)
    ray = np.linalg.solve(k.matrix(), np.c_[proj.uv[win], np.ones(len(win))].T).T
    ray_w = ray @ w_c[:3, :3].T
    hit = world.raycast(w_c[:3, 3], ray_w, (r.timestamp_us - rec.start_timestamp_us) / 1e6)
    zw = hit.distance / np.linalg.norm(ray_w, axis=1)
    ok = ~np.isin(hit.instance, moving) & np.isfinite(zw)
    return np.abs(proj.depth[win] - zw)[ok] / zw[ok], hit.semantic[ok]


def _shares(errs: list[tuple[np.ndarray, np.ndarray]]) -> tuple[float, float, int]:
    """(share within 1 %, share of object pixels within 1 %, object pixels)."""
    e = np.concatenate([x for x, _ in errs])
    obj = ~np.isin(np.concatenate([c for _, c in errs]), _ALONG_ROAD)
    return float(np.mean(e <= 0.01)), float(np.mean(e[obj] <= 0.01)), int(obj.sum())


def test_depth_matches_the_world(tree: tuple[Path, list[Recording]], ingested: Domain) -> None:
    """Stored depth is the world's (:func:`_world_error`) to within 1 % on ≥ 97 % of the
    static pixels and ≥ 85 % of those on objects — through the 40 ms of ego motion on odd
    frames and the float16 coordinates; without that motion (mounting extrinsics only) the
    object pixels miss."""
    from dstdata.lidar import rasterize_depth
    from dstdata.sources.av2 import project_sweep

    root, recs = tree
    source = Av2Source(root, SourceOptions())
    refs = source.plan()
    right: list[tuple[np.ndarray, np.ndarray]] = []
    wrong: list[tuple[np.ndarray, np.ndarray]] = []
    ego = writer._VEHICLE_T_EGO
    for s, rec in enumerate(recs):
        world = World.generate(CONFIG.seed * 1000 + s)
        spec = rec.camera(CAMERA)
        for j in (1, 3):  # odd frames: their sweep is the previous frame's
            right.append(_world_error(rec, world, j, source.project(refs[5 * s + j]),
                                      ingested.read("depth", 5 * s + j)))
            pts = rec.frames[j - 1].lidar.points[:, :3].astype(np.float64)
            pts_ego = (ego.inverse() @ rec.lidar.vehicle_T_lidar).apply(pts)
            bad = project_sweep(pts_ego, (ego.inverse() @ spec.vehicle_T_camera).inverse(),
                                spec.intrinsics)
            wrong.append(_world_error(rec, world, j, bad,
                                      rasterize_depth(bad.points, spec.intrinsics)))
    share, share_obj, n_obj = _shares(right)
    assert n_obj > 300 and share >= 0.97 and share_obj >= 0.85, (share, share_obj, n_obj)
    _share, wrong_obj, _n = _shares(wrong)
    assert wrong_obj < 0.6, wrong_obj


# -- poses: exact timestamps -----------------------------------------------------------------


def test_poses_are_looked_up_by_exact_timestamp(tree: tuple[Path, list[Recording]],
                                                tmp_path: Path) -> None:
    """The row 2 ns away (another camera's) is never used: moving it changes nothing; removing
    the image's own row is an error naming the nearest row and its offset."""
    root = tmp_path / "root"
    shutil.copytree(tree[0], root)
    ref = Av2Source(root, SourceOptions()).plan()[2]
    path = root / ref.payload["log"] / "city_SE3_egovehicle.feather"
    before = Av2Source(root, SourceOptions()).load(ref).world_T_camera
    cols = table(path)
    i = cols["timestamp_ns"].index(ref.payload["cam_ns"])
    assert cols["timestamp_ns"][i + 1] - cols["timestamp_ns"][i] == 2
    cols["tx_m"][i + 1] += 100.0
    cols["tx_m"][i - 1] += 100.0
    save(path, cols)
    fresh = Av2Source(root, SourceOptions())
    after = fresh.load(fresh.plan()[2]).world_T_camera
    assert after is not None and before is not None and after == before
    save(path, {c: v[:i] + v[i + 1:] for c, v in cols.items()})
    fresh = Av2Source(root, SourceOptions())
    with pytest.raises(CalibrationError, match=rf"timestamp_ns={ref.payload['cam_ns']}\].*no "
                       r"pose row at the image's timestamp \(the nearest row is "
                       rf"timestamp_ns={ref.payload['cam_ns'] + 2} \(\+2 ns\)"):
        fresh.load(fresh.plan()[2])


# -- options ---------------------------------------------------------------------------------


def test_options(tree: tuple[Path, list[Recording]], tmp_path: Path) -> None:
    root, recs = tree
    ids = [writer.log_id(r) for r in recs]

    def plan(where: Path = root, **kw: Any) -> list[tuple[str, str, str]]:
        return sorted({(r.sequence, r.split, r.camera)
                       for r in Av2Source(where, SourceOptions(**kw)).plan()})

    assert plan() == sorted([(ids[0], "train", CAMERA), (ids[1], "val", CAMERA)])
    assert plan(split="val") == [(ids[1], "val", CAMERA)]
    assert plan(camera="ring_side_left") == sorted([(ids[0], "train", "ring_side_left"),
                                                    (ids[1], "val", "ring_side_left")])
    assert plan(root / "train") == [(ids[0], "", CAMERA)]  # a folder of logs
    assert plan(root / "val" / ids[1]) == [(ids[1], "", CAMERA)]  # one log
    f = tmp_path / "mine.txt"
    f.write_text(f"# logs\n{ids[1]}\n")
    assert plan(split_file=f) == [(ids[1], "mine", CAMERA)]
    with pytest.raises(UsageError, match="unknown Argoverse 2 split 'bogus'"):
        Av2Source(root, SourceOptions(split="bogus"))
    with pytest.raises(UsageError, match=r"'ring_rear_left' is not in .*intrinsics.feather"):
        Av2Source(root, SourceOptions(camera="ring_rear_left")).plan()
    with pytest.raises(UsageError, match="only 'lidar'"):
        Av2Source(root, SourceOptions(depth="dense"))
    with pytest.raises(UsageError, match=r"hood \(--hood\) is not read"):
        open_source("av2", root, SourceOptions(hood="crop"))
    with pytest.raises(MissingFileError, match="no Argoverse 2 log folders"):
        Av2Source(tmp_path, SourceOptions()).plan()


def test_lidar_pairing_gap(tree: tuple[Path, list[Recording]], tmp_path: Path) -> None:
    """A sweep farther than 51 ms (the devkit's limit) from an image gives it no depth."""
    root = tmp_path / "root"
    shutil.copytree(tree[0], root)
    d = logs(root)[0]
    sweeps = sorted((d / "sensors" / "lidar").iterdir())
    sweeps[1].unlink()  # frames 2 and 3 lose theirs: the others are 90 / 140 ms away
    refs = [r for r in Av2Source(root, SourceOptions()).plan() if r.sequence == d.name]
    assert [r.payload["lidar_ns"] is not None for r in refs] == [True, True, False, False, True]
    assert MAX_LIDAR_GAP_NS == 51_000_000
    frame = Av2Source(root, SourceOptions()).load(refs[2])
    assert frame.depth is None and frame.depth_kind == "none"


# -- bad input -------------------------------------------------------------------------------


def _edit_intrinsics(d: Path, col: str, value: Any, fld: str) -> tuple[str, str]:
    path = d / "calibration" / "intrinsics.feather"
    cols = table(path)
    cols[col][cols["sensor_name"].index(CAMERA)] = value
    save(path, cols)
    return "calibration/intrinsics.feather", f"{CAMERA}.{fld}"


def _edit_sensor(d: Path) -> tuple[str, str]:
    path = d / "calibration" / "egovehicle_SE3_sensor.feather"
    cols = table(path)
    cols["qw"][cols["sensor_name"].index(CAMERA)] = 3.0
    save(path, cols)
    return "calibration/egovehicle_SE3_sensor.feather", f"{CAMERA}.qw..qz"


def _truncate_sweep(d: Path) -> tuple[str, str]:
    path = sorted((d / "sensors" / "lidar").iterdir())[0]
    path.write_bytes(path.read_bytes()[:100])
    return f"sensors/lidar/{path.name}", "sweep"


BAD = [  # (damage, error, frames of the first log it breaks)
    (lambda d: _edit_intrinsics(d, "fx_px", float("nan"), "fx_px"), IntrinsicsError, 5),
    (lambda d: _edit_intrinsics(d, "cx_px", -500.0, "fx_px..cy_px"), IntrinsicsError, 5),
    (_edit_sensor, PoseError, 5),
    (_truncate_sweep, CorruptFileError, 2),
]


@pytest.mark.parametrize(("damage", "error", "n_bad"), BAD,
                         ids=["nan fx", "cx off image", "non-unit quaternion", "cut sweep"])
def test_bad_input(tree: tuple[Path, list[Recording]], tmp_path: Path, damage: Any,
                   error: type[Exception], n_bad: int) -> None:
    root = tmp_path / "root"
    shutil.copytree(tree[0], root)
    d = logs(root)[0]
    file, fld = damage(d)
    source = Av2Source(root, SourceOptions())
    refs = source.plan()
    with pytest.raises(error) as info:
        source.load(refs[0])
    msg = str(info.value)
    for part in (file, f"frame av2/{refs[0].name}", f"field {fld}"):
        assert part in msg, (part, msg)
    res = ingest(source, create_store(tmp_path / "s"), "av2", on_error="skip", shard_frames=4)
    assert len(res.skipped) == n_bad and res.frames == 10 - n_bad
    assert {s["error"] for s in res.skipped} == {error.__name__}


def test_bad_tables(tree: tuple[Path, list[Recording]], tmp_path: Path) -> None:
    root = tmp_path / "root"
    shutil.copytree(tree[0], root)
    d = logs(root)[0]
    (d / "city_SE3_egovehicle.feather").write_bytes(b"not arrow")
    with pytest.raises(CorruptFileError, match=r"city_SE3_egovehicle.feather \(field city_SE3\)"
                                               r": cannot be read as Feather"):
        Av2Source(root, SourceOptions()).plan()
    (d / "city_SE3_egovehicle.feather").unlink()
    with pytest.raises(MissingFileError, match=r"city_SE3_egovehicle\.feather"):
        Av2Source(root, SourceOptions()).plan()
    path = d / "calibration" / "intrinsics.feather"
    feather.write_feather(pa.table({"sensor_name": ["x"]}), str(path))
    with pytest.raises(CalibrationError, match=r"columns \['fx_px'"):
        Av2Source(root, SourceOptions()).plan()


def test_cli_synth_and_ingest(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """``dstdata synth --format av2`` then ``dstdata ingest av2`` and ``validate``."""
    from dstdata.cli import main

    out, store = tmp_path / "av2", str(tmp_path / "s")
    assert main(["synth", "--format", "av2", "--out", str(out), "--frames", "2",
                 "--size", "48x64"]) == 0
    assert main(["ingest", "av2", str(out), store, "--camera", CAMERA]) == 0
    assert "domain av2: 2 frames" in capsys.readouterr().out
    assert main(["validate", store]) == 0


# -- the official devkit ---------------------------------------------------------------------


@pytest.mark.av2
def test_av2_devkit_agrees(tree: tuple[Path, list[Recording]], ingested: Domain) -> None:
    """av2's ``AV2SensorDataLoader`` reads the same K and image size, the same exact-timestamp
    ``city_SE3_ego`` and ``ego_SE3_cam`` (1e-12), pairs each image with the same sweep, and
    ``project_ego_to_img_motion_compensated`` keeps the same points at the same pixels as the
    adapter (1e-6 px, 1e-9 m; both float64); the stored depth is the least of them per pixel."""
    if not AV2_PY.exists():
        pytest.skip(f"{AV2_PY} is absent; build it with `bash .ci/av2-env.sh`")
    root = tree[0]
    source = Av2Source(root, SourceOptions())
    refs = {(r.sequence, int(r.frame_key)): r for r in source.plan()}
    index = {(ingested.row(i)["sequence"], ingested.row(i)["frame_key"]): i
             for i in range(len(ingested))}
    n = 0
    proc = subprocess.run([str(AV2_PY), str(AV2_SCRIPT), CAMERA, str(root / "train"),
                           str(root / "val")], capture_output=True, text=True, timeout=300,
                          check=False)
    assert proc.returncode == 0, proc.stderr[-3000:]
    res = json.loads(proc.stdout.strip().splitlines()[-1])["logs"]
    for log_id, d in res.items():
        for fr in d["frames"]:
            ref = refs[(log_id, fr["cam_ns"])]
            frame = source.load(ref)
            assert frame.world_T_camera is not None
            np.testing.assert_allclose(fr["K"], frame.intrinsics.matrix(), atol=1e-12)
            assert fr["size"] == [ref.width, ref.height]
            assert fr["lidar_ns"] == ref.payload["lidar_ns"]
            city_T_cam = Pose(np.asarray(fr["city_SE3_ego"]) @ np.asarray(fr["ego_SE3_cam"]))
            np.testing.assert_allclose(city_T_cam.matrix, frame.world_T_camera.matrix,
                                       atol=1e-12)
            uv, z = np.asarray(fr["uv"]).reshape(-1, 2), np.asarray(fr["z"])
            proj = source.project(ref)
            assert len(z) > 1000 and uv.shape == proj.uv.shape
            np.testing.assert_allclose(proj.uv, uv, atol=1e-6, rtol=0)
            np.testing.assert_allclose(proj.depth, z, atol=1e-9, rtol=0)
            col, row = np.floor(uv + 0.5).astype(int).T
            want = np.full((ref.height, ref.width), np.inf)
            np.minimum.at(want, (row, col), z)
            got = ingested.read("depth", index[(log_id, str(fr["cam_ns"]))])
            assert int((got > 0).sum()) == int(np.isfinite(want).sum())
            np.testing.assert_allclose(got[row, col], want[row, col], atol=1e-5, rtol=0)
            n += 1
    assert n == 10
