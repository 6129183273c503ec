"""The Cityscapes adapter and writer on synthetic packages: snippets, disparity depth against
the world, the hood option, options, bad input, and cityscapesScripts.

One tree (two 21-frame snippets at 256×128, train ``aachen`` and val ``frankfurt``, the
annotated frame the 20th) is recorded once per module; tests that damage it work on a copy.
cityscapesScripts (a dev dependency) parses the same file names and, given the extrinsics the
reader builds from the camera JSON, projects vehicle-frame points to the same pixels.
"""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest

from dstdata.errors import CalibrationError, CorruptFileError, MissingFileError, UsageError
from dstdata.ingest import ingest
from dstdata.sources import SourceOptions, open_source
from dstdata.sources.cityscapes import (
    FPS,
    CityscapesSource,
    camera_extrinsics,
    depth_from_disparity,
    parse_name,
)
from dstdata.store import Domain, create_store
from dstdata.synth import SynthConfig, record
from dstdata.synth.recording import Recording
from dstdata.synth.writers import cityscapes as writer
from dstdata.types import Pose
from dstdata.validate import validate_store

CONFIG = SynthConfig(frames=21, sequences=2, seed=2, size=(256, 128))
SNIPPETS = ("aachen_000000_000019", "frankfurt_000000_000019")
W, H = 256, 128
CROP_H = H * 3 // 4


@pytest.fixture(scope="module")
def tree(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[Recording]]:
    recs = record("cityscapes", CONFIG)
    out = tmp_path_factory.mktemp("cityscapes")
    writer.write(recs, out)
    return out, recs


@pytest.fixture(scope="module")
def ingested(tree: tuple[Path, list[Recording]],
             tmp_path_factory: pytest.TempPathFactory) -> Domain:
    store = create_store(tmp_path_factory.mktemp("store") / "s")
    ingest(open_source("cityscapes", tree[0]), store, "cs", shard_frames=8)
    return store.domain("cs")


def rows(d: Domain) -> list[dict[str, Any]]:
    return [d.row(i) for i in range(len(d))]


# -- the writer's packages -------------------------------------------------------------------


def test_packages(tree: tuple[Path, list[Recording]]) -> None:
    root, _recs = tree
    seq = sorted((root / "leftImg8bit_sequence" / "train" / "aachen").iterdir())
    assert [p.name for p in seq[:2]] == ["aachen_000000_000000_leftImg8bit.png",
                                         "aachen_000000_000001_leftImg8bit.png"]
    assert len(seq) == 21
    for package, name in (("leftImg8bit", "leftImg8bit.png"), ("disparity", "disparity.png"),
                          ("camera", "camera.json"), ("vehicle", "vehicle.json")):
        files = sorted((root / package).glob("*/*/*"))
        assert [f.name for f in files] == [f"{s}_{name}" for s in SNIPPETS], package
    cam = json.loads((root / "camera" / "train" / "aachen" / f"{SNIPPETS[0]}_camera.json")
                     .read_text())
    assert cam["extrinsic"] == writer.EXTRINSIC
    assert sorted(cam["intrinsic"]) == ["fx", "fy", "u0", "v0"]
    disp = cv2.imread(str(root / "disparity" / "train" / "aachen" /
                          f"{SNIPPETS[0]}_disparity.png"), cv2.IMREAD_UNCHANGED)
    assert disp.dtype == np.uint16 and disp.shape == (H, W)
    assert (disp[writer.hood_mask(W, H)] == 0).all()
    ts = [int((root / "timestamp_sequence" / "train" / "aachen" /
               f"aachen_000000_{i:06d}_timestamp.txt").read_text()) for i in (0, 1, 17)]
    assert ts == [0, round(1e6 / 17) * 1000, 1_000_000_000]


# -- frames table ----------------------------------------------------------------------------


def test_frames_table(tree: tuple[Path, list[Recording]], ingested: Domain) -> None:
    root, recs = tree
    got = rows(ingested)
    assert len(got) == 42
    assert validate_store(ingested.store.url, deep=True) == []
    assert ingested.attrs["hood"] == "crop"
    for s, (rec, snippet) in enumerate(zip(recs, SNIPPETS, strict=True)):
        mine = got[21 * s: 21 * s + 21]
        city = snippet.split("_")[0]
        k = rec.camera(writer.CAMERA).intrinsics
        for j, r in enumerate(mine):
            assert (r["sequence"], r["frame_key"]) == (snippet, f"{city}_000000_{j:06d}")
            assert r["split"] == ("train", "val")[s]
            assert r["timestamp_us"] == round(j * 1e6 / 17)  # from the timestamp files
            assert r["prev"] == (r["index"] - 1 if j else -1)
            assert [r["fx"], r["fy"], r["cx"], r["cy"]] == [k.fx, k.fy, k.cx, k.cy]
            assert (r["width"], r["height"]) == (W, CROP_H)
            assert r["camera_height_m"] == 1.22 and r["world_T_camera"] is None
            annotated = j == 19
            assert r["depth_kind"] == ("dense" if annotated else "none")
            files = [f"leftImg8bit_sequence/{('train', 'val')[s]}/{city}/"
                     f"{r['frame_key']}_leftImg8bit.png"]
            if annotated:
                files.append(f"disparity/{('train', 'val')[s]}/{city}/{snippet}_disparity.png")
            files.append(f"camera/{('train', 'val')[s]}/{city}/{snippet}_camera.json")
            assert r["source_files"] == files
            img = cv2.imread(str(root / files[0]), cv2.IMREAD_COLOR)[:CROP_H, :, ::-1]
            np.testing.assert_array_equal(ingested.read("image", r["index"]), img)


def test_depth_is_the_worlds(tree: tuple[Path, list[Recording]], ingested: Domain) -> None:
    """Annotated frames: depth = baseline·fx/((p − 1)/256) is the world's z-depth to within the
    disparity's 1/512 px rounding wherever the world has a surface closer than the 16-bit range
    allows and no hood covers it; 0 elsewhere."""
    _root, recs = tree
    for s, rec in enumerate(recs):
        r = rec.frames[19].cameras[writer.CAMERA]
        k = rec.camera(writer.CAMERA).intrinsics
        got = ingested.read("depth", 21 * s + 19)
        z = r.depth.astype(np.float64)[:CROP_H]
        bf = writer.BASELINE_M * k.fx
        d = np.where(z > 0, bf / np.where(z > 0, z, 1), 0)
        valid = (z > 0) & (np.round(d * 256) + 1 > 1) & (np.round(d * 256) + 1 <= 65535)
        np.testing.assert_array_equal(got > 0, valid)
        bound = z[valid] / (512 * d[valid] - 1) * 1.0001  # |Δd| ≤ 1/512 px
        assert np.all(np.abs(got[valid] - z[valid]) <= bound)
        near = valid & (z < 30)
        assert near.sum() > 1000
        assert np.median(np.abs(got[near] - z[near]) / z[near]) < 0.002


def test_hood_crop_and_keep(tree: tuple[Path, list[Recording]], ingested: Domain,
                            tmp_path: Path) -> None:
    """``keep`` stores the whole frame with the hood (no depth on it); ``crop`` (default) is
    its top H·3//4 rows — no hood pixel left — with the same K; the CLI takes ``--hood``."""
    from dstdata.cli import main

    root, _recs = tree
    store = tmp_path / "s"
    assert main(["ingest", "cityscapes", str(root), str(store), "--hood", "keep",
                 "--split", "train"]) == 0
    from dstdata.store import open_store

    kept = open_store(str(store)).domain("cityscapes")
    assert kept.attrs["hood"] == "keep" and len(kept) == 21
    r = kept.row(19)
    assert (r["width"], r["height"], r["cx"], r["cy"]) == (W, H, ingested.row(19)["cx"],
                                                            ingested.row(19)["cy"])
    image, depth = kept.read("image", 19), kept.read("depth", 19)
    hood = writer.hood_mask(W, H)
    assert (image[hood] == writer._HOOD_RGB).all() and (depth[hood] == 0).all()
    assert not hood[:CROP_H].any()
    np.testing.assert_array_equal(ingested.read("image", 19), image[:CROP_H])
    np.testing.assert_array_equal(ingested.read("depth", 19), depth[:CROP_H])
    with pytest.raises(SystemExit) as exit_:
        main(["ingest", "cityscapes", str(root), str(store), "--hood", "no"])
    assert exit_.value.code == 2
    with pytest.raises(UsageError, match=r"hood='no'"):
        CityscapesSource(root, SourceOptions(hood="no"))


def test_depth_from_disparity_definition() -> None:
    """The README's definition by hand: p = 0 invalid; d = (p − 1)/256; z = b·f/d; p = 1 is
    d = 0 (no finite depth)."""
    p = np.array([[0, 1, 2, 257, 2561, 65535]], np.uint16)
    z = depth_from_disparity(p, 0.209313, 2262.52)
    bf = 0.209313 * 2262.52
    np.testing.assert_allclose(z, [[0, 0, bf * 256, bf, bf / 10, bf / (65534 / 256)]],
                               rtol=1e-6)
    assert z.dtype == np.float32


# -- options ---------------------------------------------------------------------------------


def test_options(tree: tuple[Path, list[Recording]], tmp_path: Path) -> None:
    root, _recs = tree

    def plan(where: Path = root, **kw: Any) -> list[tuple[str, str, int]]:
        refs = CityscapesSource(where, SourceOptions(**kw)).plan()
        return sorted({(r.sequence, r.split, sum(x.sequence == r.sequence for x in refs))
                       for r in refs})

    assert plan() == [(SNIPPETS[0], "train", 21), (SNIPPETS[1], "val", 21)]
    assert plan(split="val") == [(SNIPPETS[1], "val", 21)]
    f = tmp_path / "test_files.txt"
    f.write_text("# ManyDepth-style lines: city and frame\nfrankfurt frankfurt_000000_000005\n")
    assert plan(split_file=f) == [(SNIPPETS[1], "test_files", 21)]
    # only the annotated frames (no leftImg8bit_sequence), no timestamp files: 17 Hz by number
    bare = tmp_path / "bare"
    for package in ("leftImg8bit", "disparity", "camera"):
        shutil.copytree(root / package, bare / package)
    refs = CityscapesSource(bare, SourceOptions()).plan()
    assert [(r.sequence, r.timestamp_us) for r in refs] == [
        (s, round(19 * 1e6 / FPS)) for s in SNIPPETS]
    assert all(r.payload["disparity"] for r in refs)
    with pytest.raises(UsageError, match="unknown Cityscapes split 'trainval'"):
        CityscapesSource(root, SourceOptions(split="trainval"))
    with pytest.raises(UsageError, match="left camera"):
        CityscapesSource(root, SourceOptions(camera="rightImg8bit"))
    with pytest.raises(UsageError, match=r"hood \(--hood\) is not read .*'cityscapes'"):
        open_source("nuscenes", root, SourceOptions(hood="keep"))
    with pytest.raises(UsageError, match="no leftImg8bit"):
        CityscapesSource(tmp_path, SourceOptions()).plan()
    with pytest.raises(MissingFileError, match="split file is missing"):
        CityscapesSource(root, SourceOptions(split_file=tmp_path / "nope.txt")).plan()


# -- bad input -------------------------------------------------------------------------------


def _camera_file(root: Path) -> Path:
    return root / "camera" / "val" / "frankfurt" / f"{SNIPPETS[1]}_camera.json"


def d_camera_field(root: Path) -> tuple[str, str, int]:
    path = _camera_file(root)
    doc = json.loads(path.read_text())
    doc["extrinsic"]["baseline"] = float("nan")
    path.write_text(json.dumps(doc))
    return str(path), "extrinsic.baseline", 21


def d_camera_missing(root: Path) -> tuple[str, str, int]:
    _camera_file(root).unlink()
    return "camera/val/frankfurt", "camera", 21


def d_disparity_size(root: Path) -> tuple[str, str, int]:
    path = root / "disparity" / "val" / "frankfurt" / f"{SNIPPETS[1]}_disparity.png"
    cv2.imwrite(str(path), np.zeros((10, 10), np.uint16))
    return str(path), "disparity", 1


def d_disparity_8bit(root: Path) -> tuple[str, str, int]:
    path = root / "disparity" / "val" / "frankfurt" / f"{SNIPPETS[1]}_disparity.png"
    cv2.imwrite(str(path), np.zeros((H, W), np.uint8))
    return str(path), "disparity", 1


def d_timestamp(root: Path) -> tuple[str, str, int]:
    path = root / "timestamp_sequence" / "val" / "frankfurt" / f"{SNIPPETS[1]}_timestamp.txt"
    path.write_text("soon\n")
    return str(path), "timestamp", 1


BAD = [(d_camera_field, CalibrationError), (d_camera_missing, CalibrationError),
       (d_disparity_size, CorruptFileError), (d_disparity_8bit, CorruptFileError),
       (d_timestamp, CorruptFileError)]


@pytest.mark.parametrize(("damage", "error"), BAD, ids=[b[0].__name__ for b in BAD])
def test_bad_input(tree: tuple[Path, list[Recording]], tmp_path: Path, damage: Any,
                   error: type[Exception]) -> None:
    root = tmp_path / "root"
    shutil.copytree(tree[0], root)
    file, fld, n_bad = damage(root)
    # the damaged snippet's split alone, unless that leaves no good frame to ingest
    split = "val" if n_bad < 21 else None
    source = CityscapesSource(root, SourceOptions(split=split))
    ref = next(r for r in source.plan() if r.frame_key == SNIPPETS[1])
    with pytest.raises(error) as info:
        source.load(ref)
    msg = str(info.value)
    for part in (file, f"frame cityscapes/{ref.name}", f"field {fld}"):
        assert part in msg, (part, msg)
    res = ingest(source, create_store(tmp_path / "s"), "cs", on_error="skip", shard_frames=8)
    assert len(res.skipped) == n_bad and res.frames == (21 if split else 42) - n_bad
    assert {s["error"] for s in res.skipped} == {error.__name__}


# -- cityscapesScripts -----------------------------------------------------------------------

# The cityscapesScripts README's sample gtBbox3d "sensor" block (the rig whose camera JSON is
# writer.EXTRINSIC): sensor_T_ISO_8855, the vehicle → camera (ISO-aligned axes) transform.
_PUBLISHED_SENSOR_T_ISO = [
    [0.9990881051503779, -0.01948468779721943, -0.03799085532693703, -1.6501524664770573],
    [0.019498764210995674, 0.9998098810245096, 0.0, -0.1331288872611436],
    [0.03798363254444427, -0.0007407747301939942, 0.9992780868764849, -1.2836173638418473],
]
# OpenCV camera axes (x right, y down, z forward) in the ISO-aligned camera frame.
_ISO_R_OPENCV = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def _sensor_T_iso(vehicle_T_cam: Pose) -> np.ndarray:
    iso = vehicle_T_cam @ Pose.from_rt(_ISO_R_OPENCV.T, [0.0, 0.0, 0.0])
    return iso.inverse().matrix[:3]


def test_extrinsics_reproduce_the_published_sensor_transform() -> None:
    """The camera JSON's yaw/pitch/roll and position give the dataset's own published
    ``sensor_T_ISO_8855`` of that rig (1e-12)."""
    np.testing.assert_allclose(_sensor_T_iso(camera_extrinsics(writer.EXTRINSIC)),
                               _PUBLISHED_SENSOR_T_ISO, atol=1e-12, rtol=0)
    flipped = camera_extrinsics({**writer.EXTRINSIC, "pitch": -writer.EXTRINSIC["pitch"]})
    assert np.abs(_sensor_T_iso(flipped) - _PUBLISHED_SENSOR_T_ISO).max() > 0.05


def test_cityscapesscripts_agrees(tree: tuple[Path, list[Recording]]) -> None:
    """cityscapesScripts parses every planned file name as the reader does, and its
    ``Box3dImageTransform`` — given the K and ``sensor_T_ISO_8855`` from the reader's reading of
    the camera JSON — puts a vehicle-frame box at the same camera-frame points and pixels as
    the reader's intrinsics and ``vehicle_T_camera`` (1e-9)."""
    pytest.importorskip("cityscapesscripts")
    from cityscapesscripts.helpers.box3dImageTransform import (
        CRS_S,
        CRS_V,
        Box3dImageTransform,
        Camera,
    )
    from cityscapesscripts.helpers.csHelpers import getCsFileInfo

    root, _recs = tree
    source = CityscapesSource(root, SourceOptions())
    refs = source.plan()
    for ref in refs:
        info = getCsFileInfo(Path(ref.files[0]).name)
        assert (info.city, int(info.sequenceNb), int(info.frameNb), info.type) == (
            *(parse_name(ref.frame_key) or ()), "leftImg8bit")
    ref = next(r for r in refs if r.frame_key == SNIPPETS[0])
    k, vehicle_T_cam, _b = source._calibration(ref, "t")
    frame = source.load(ref)
    assert frame.intrinsics.matrix().tolist() == k.matrix().tolist()  # crop keeps K
    cam = Camera(fx=k.fx, fy=k.fy, u0=k.cx, v0=k.cy,
                 sensor_T_ISO_8855=_sensor_T_iso(vehicle_T_cam).tolist())
    box = Box3dImageTransform(camera=cam)
    yaw = math.radians(20.0)
    box.initialize_box([4.0, 1.8, 1.5], [math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)],
                       [15.0, 2.5, 0.75], coordinate_system=CRS_V)
    vehicle_pts = np.array(list(box.get_vertices(CRS_V).values()))
    theirs_cam = np.array(list(box.get_vertices(CRS_S).values()))
    theirs_uv = np.array(list(box.get_vertices_2d().values()))
    ours_cam = vehicle_T_cam.inverse().apply(vehicle_pts)
    np.testing.assert_allclose(ours_cam, theirs_cam, atol=1e-9)
    ours_uv = (k.matrix() @ ours_cam.T).T
    np.testing.assert_allclose(ours_uv[:, :2] / ours_uv[:, 2:], theirs_uv, atol=1e-9)
