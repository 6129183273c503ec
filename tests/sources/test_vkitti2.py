"""The Virtual KITTI 2 adapter on a synthetic vKITTI2 tree: exact depth (cm quantisation, sky
invalid), labels by colour, instance ids, stereo poses, both root conventions, the 8-bit
pitfall, and every bad input."""

from __future__ import annotations

import dataclasses
import shutil
from pathlib import Path

import cv2
import numpy as np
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
from dstdata.sources.vkitti2 import CAMERA_HEIGHT_M, CLASS_TO_TRAINID, VKitti2Source
from dstdata.store import Store, create_store
from dstdata.synth import SynthConfig, record
from dstdata.synth.recording import Recording
from dstdata.synth.writers import vkitti2 as writer
from dstdata.validate import validate_store

SIZE = (160, 48)
N = 3
SEQS = ("Scene01/clone", "Scene02/clone")
BASELINE_M = 0.532725
SKY_M = 655.35
# per-modality roots as the release's tarballs unpack (formats.md §2.1)
TARBALLS = {"rgb": "vkitti_2.0.3_rgb", "depth": "vkitti_2.0.3_depth",
            "classSegmentation": "vkitti_2.0.3_classSegmentation",
            "instanceSegmentation": "vkitti_2.0.3_instanceSegmentation"}


@dataclasses.dataclass
class Tree:
    root: Path
    recs: dict[str, Recording]  # by sequence
    store: Store  # both cameras of the merged tree, ingested once


@pytest.fixture(scope="module")
def tree(tmp_path_factory: pytest.TempPathFactory) -> Tree:
    recs = record("vkitti2", SynthConfig(frames=N, sequences=2, size=SIZE, seed=3))
    root = tmp_path_factory.mktemp("vkitti2")
    writer.write(recs, root)
    store = create_store(tmp_path_factory.mktemp("vk_store") / "s")
    ingest(src(root, camera="both"), store, "vk", shard_frames=4)
    return Tree(root, dict(zip(SEQS, recs, strict=True)), store)


@pytest.fixture
def damaged(tree: Tree, tmp_path: Path) -> Path:
    """A private copy of the tree to break one thing in."""
    out = tmp_path / "vk"
    shutil.copytree(tree.root, out)
    return out


def src(root: Path, **options: object) -> VKitti2Source:
    return VKitti2Source(root, SourceOptions(**options))  # type: ignore[arg-type]


def load(root: Path, seq: str, index: int, camera: str = "Camera_0"):
    s = src(root, camera=camera)
    (ref,) = [r for r in s.plan() if r.sequence == seq and int(r.frame_key) == index]
    return s.load(ref)


def name(seq: str, index: int, camera: str = "Camera_0") -> str:
    return f"frame vkitti2/{seq}/{index:05d} {camera}"


def split_by_modality(merged: Path, out: Path, names: dict[str, str], textgt: str) -> None:
    """Rebuild ``merged`` as one root per modality under ``out`` (moving folders)."""
    for scene_dir in sorted(merged.glob("Scene*/*")):
        seq = scene_dir.relative_to(merged)
        for modality, folder in names.items():
            dst = out / folder / seq / "frames" / modality
            dst.parent.mkdir(parents=True, exist_ok=True)
            shutil.move(scene_dir / "frames" / modality, dst)
        (out / textgt / seq).mkdir(parents=True)
        for txt in scene_dir.glob("*.txt"):
            shutil.move(txt, out / textgt / seq / txt.name)


# --------------------------------------------------------------------------------- plan


def test_plan_cameras_variations_timestamps_and_options(tree: Tree) -> None:
    refs = open_source("vkitti2", tree.root).plan()
    assert [(r.sequence, r.frame_key, r.camera) for r in refs] == [
        (s, f"{i:05d}", "Camera_0") for s in SEQS for i in range(N)]
    assert [r.timestamp_us for r in refs[:N]] == [0, 100_000, 200_000]  # 10 Hz, documented
    assert {(r.width, r.height, r.split) for r in refs} == {(*SIZE, "")}
    both = src(tree.root, camera="both").plan()
    assert [r.camera for r in both[: 2 * N]] == ["Camera_0"] * N + ["Camera_1"] * N
    assert {r.camera for r in src(tree.root, camera="1").plan()} == {"Camera_1"}
    clone = src(tree.root, split="clone").plan()
    assert len(clone) == len(refs) and {r.split for r in clone} == {"clone"}
    for bad in ({"camera": "Camera_2"}, {"depth": "lidar"}, {"split_file": Path("x.txt")}):
        with pytest.raises(UsageError):
            src(tree.root, **bad)
    with pytest.raises(UsageError, match=r"variations \['fog'\] are not under"):
        src(tree.root, split="clone,fog").plan()
    s = src(tree.root)
    assert s.arrays == ("depth", "image", "instance", "motion", "semantic")
    attrs = s.domain_attrs()
    assert (attrs["layout"], attrs["depth_cap_m"], attrs["camera_height_m"]) == (
        "merged", SKY_M, CAMERA_HEIGHT_M)


# ------------------------------------------------------------------- ingest vs the world


def test_ingest_validates_and_fills_the_frames_table(tree: Tree) -> None:
    assert validate_store(tree.store.url) == []
    d = tree.store.domain("vk")
    rows = d.frames.to_pylist()
    assert len(rows) == 2 * 2 * N
    for row in rows:
        rec = tree.recs[row["sequence"]]
        i, cam = int(row["frame_key"]), row["camera"]
        k = rec.camera(cam).intrinsics
        assert (row["width"], row["height"]) == SIZE
        for f in ("fx", "fy", "cx", "cy"):
            assert row[f] == pytest.approx(getattr(k, f), rel=1e-9)
        assert row["fov_x_deg"] == pytest.approx(k.fov_x_deg, rel=1e-9)
        assert row["camera_height_m"] == CAMERA_HEIGHT_M
        assert row["timestamp_us"] == i * 100_000
        assert (row["dataset"], row["split"], row["depth_kind"]) == ("vkitti2", "", "dense")
        exact = rec.frames[i].cameras[cam].depth
        assert row["depth_valid_count"] == int(((exact > 0) & (exact < SKY_M - 0.005)).sum())
        assert row["source_files"][0] == f"{row['sequence']}/frames/rgb/{cam}/rgb_{i:05d}.jpg"
        assert f"{row['sequence']}/extrinsic.txt" in row["source_files"]
        assert len(row["checksum"]) == 64
        prev = rows[row["prev"]] if row["prev"] >= 0 else None
        assert (prev is None) == (i == 0)
        if prev is not None:
            assert (prev["sequence"], prev["camera"], int(prev["frame_key"])) == (
                row["sequence"], cam, i - 1)
        assert (row["next"] == -1) == (i == N - 1)


def test_stored_depth_labels_and_instances_equal_the_world(tree: Tree) -> None:
    d = tree.store.domain("vk")
    one_to_one = [t for t, c in writer.TRAINID_TO_CLASS.items() if CLASS_TO_TRAINID[c] == t]
    assert sorted(one_to_one) == [0, 2, 4, 5, 6, 7, 8, 9, 10, 13, 14]
    sky_seen = checked = 0
    for row in d.frames.to_pylist():
        rec = tree.recs[row["sequence"]]
        cr = rec.frames[int(row["frame_key"])].cameras[row["camera"]]
        depth = d.read("depth", row["index"])
        far = (cr.depth <= 0) | (cr.depth >= SKY_M - 0.005)  # written as the 65535 clip
        assert np.all(depth[far] == 0)
        assert np.abs(depth[~far] - cr.depth[~far]).max() <= 0.005 + 1e-4  # cm rounding
        sky_seen += int((cr.semantic == 10).sum())
        semantic = d.read("semantic", row["index"])
        want = np.array([CLASS_TO_TRAINID[writer.TRAINID_TO_CLASS.get(t, "Undefined")]
                         for t in range(256)], np.uint8)[cr.semantic]
        assert np.array_equal(semantic, want)
        exact = np.isin(cr.semantic, one_to_one)
        assert np.array_equal(semantic[exact], cr.semantic[exact])
        checked += int(exact.sum())
        # instance = trackID + 1; info.txt's model "Synthetic<id>" names the world's id
        info = (tree.root / row["sequence"] / "info.txt").read_text().splitlines()[1:]
        track_to_id = {int(ln.split()[0]): int(ln.split()[2][len("Synthetic"):]) for ln in info}
        lut = np.zeros(max(track_to_id) + 2, np.int64)
        for t, inst in track_to_id.items():
            lut[t + 1] = inst
        inst = d.read("instance", row["index"])
        assert inst.dtype == np.uint16
        assert np.array_equal(lut[inst], cr.instance)
    assert sky_seen > 0 and checked > 0.9 * len(d) * SIZE[0] * SIZE[1]


def test_stereo_poses_and_the_y_down_world(tree: Tree) -> None:
    d = tree.store.domain("vk")
    rows = {(r["sequence"], r["frame_key"], r["camera"]): r for r in d.frames.to_pylist()}
    for (seq, key, cam), row in rows.items():
        pose = d.row(row["index"])["world_T_camera"]
        w_T_c = np.asarray(pose).reshape(4, 4)
        rec = tree.recs[seq].frames[int(key)].cameras[cam]
        # the vKITTI2 world as given: y down = writer.VK_T_WORLD · our z-up world
        assert np.allclose(w_T_c, writer.VK_T_WORLD @ rec.world_T_camera.matrix, atol=1e-6)
        if cam == "Camera_0":
            w_T_c1 = np.asarray(rows[seq, key, "Camera_1"]["world_T_camera"]).reshape(4, 4)
            c0_T_c1 = np.linalg.inv(w_T_c) @ w_T_c1
            assert np.allclose(c0_T_c1[:3, :3], np.eye(3), atol=1e-9)
            assert np.allclose(c0_T_c1[:3, 3], [BASELINE_M, 0, 0], atol=1e-6)


def test_stored_motion_marks_exactly_the_objects_that_move(tree: Tree) -> None:
    """``motion`` = bbox.txt's isMoving on the instance pixels = the world's moving vehicles
    (checked against the recording's own instance ids and moving flags, not the reader's)."""
    d = tree.store.domain("vk")
    moving_px = static_px = 0
    for row in d.frames.to_pylist():
        fr = tree.recs[row["sequence"]].frames[int(row["frame_key"])]
        cr = fr.cameras[row["camera"]]
        ids = [i for i, m in fr.moving.items() if m]
        want = np.isin(cr.instance, ids).astype(np.uint8)
        got = d.read("motion", row["index"])
        assert got.dtype == np.uint8 and np.array_equal(got, want)
        moving_px += int(want.sum())
        static_px += int(((cr.instance > 0) & (want == 0)).sum())
    assert moving_px > 0 and static_px > 0  # both kinds are seen, so the test can fail
    assert "bbox.txt" in d.frames.to_pylist()[0]["source_files"][-1]


def _bbox_rows(root: Path, seq: str) -> tuple[Path, list[str]]:
    path = root / seq / "bbox.txt"
    return path, path.read_text().splitlines()


def test_is_moving_is_read_per_track_and_frame(tree: Tree, damaged: Path) -> None:
    path, lines = _bbox_rows(damaged, SEQS[0])
    # a track that stands still in frame 1 (camera 0), marked moving in that frame only
    (i, row) = next((j, ln) for j, ln in enumerate(lines[1:], 1)
                    if ln.startswith("1 0 ") and ln.endswith("False"))
    track = int(row.split()[2])
    lines[i] = row[: -len("False")] + "True"
    path.write_text("\n".join(lines) + "\n")
    f1, f0 = load(damaged, SEQS[0], 1), load(damaged, SEQS[0], 0)
    before = load(tree.root, SEQS[0], 1)
    assert f1.motion is not None and before.motion is not None and f0.motion is not None
    assert np.array_equal(f1.motion, before.motion | (f1.instance == track + 1))
    assert int((f1.motion - before.motion).sum()) == int((f1.instance == track + 1).sum()) > 0
    assert np.array_equal(f0.motion, load(tree.root, SEQS[0], 0).motion)  # other frames kept
    if (f0.instance == track + 1).any():
        assert not f0.motion[f0.instance == track + 1].any()


@pytest.mark.parametrize("damage", ["row missing", "bad isMoving", "conflicting rows",
                                    "no bbox.txt"])
def test_bad_bbox(damaged: Path, store: Store, damage: str) -> None:
    path, lines = _bbox_rows(damaged, SEQS[1])
    rows = [j for j, ln in enumerate(lines) if ln.startswith("2 0 ")]
    assert rows, "frame 2 camera 0 shows vehicles"
    error: type = CorruptFileError
    if damage == "row missing":
        track = int(lines[rows[0]].split()[2])
        del lines[rows[0]]
        says = f"instancegt shows track {track} ("
    elif damage == "bad isMoving":
        lines[rows[0]] = lines[rows[0]].rsplit(" ", 1)[0] + " maybe"
        says = "is malformed; expected 11 columns"
    elif damage == "conflicting rows":
        flag = lines[rows[0]].rsplit(" ", 1)[1]
        lines.append(lines[rows[0]].rsplit(" ", 1)[0] + (" True" if flag == "False" else " False"))
        says = "has rows with isMoving True and False"
    if damage == "no bbox.txt":
        path.unlink()
        error, says = MissingFileError, "file is missing"
    else:
        path.write_text("\n".join(lines) + "\n")
    with pytest.raises(error) as e:
        load(damaged, SEQS[1], 2)
    msg = str(e.value)
    assert str(path) in msg and f"{name(SEQS[1], 2)}, field motion" in msg and says in msg
    res = _skip(damaged, store)
    skipped = [s["frame"] for s in res.skipped]
    if damage == "no bbox.txt":  # every frame of that sequence needs it
        assert skipped == [f"vkitti2/{SEQS[1]}/{i:05d}" for i in range(N)]
    else:
        assert skipped == [f"vkitti2/{SEQS[1]}/00002"]


def test_bbox_header_checked(damaged: Path) -> None:
    path, lines = _bbox_rows(damaged, SEQS[0])
    path.write_text("\n".join(lines[1:]) + "\n")
    with pytest.raises(CorruptFileError, match=r"field motion\): line 1 \(header\) is '0 0 "):
        load(damaged, SEQS[0], 0)


def test_default_cv2_flags_would_truncate_depth_but_the_reader_does_not(tree: Tree) -> None:
    png = tree.root / SEQS[0] / "frames" / "depth" / "Camera_0" / "depth_00001.png"
    naive = cv2.imread(str(png))  # default flags: 8-bit BGR
    assert naive.dtype == np.uint8 and naive.ndim == 3
    exact = tree.recs[SEQS[0]].frames[1].cameras["Camera_0"].depth
    ok = (exact > 0) & (exact < 600)
    assert np.abs(naive[..., 0][ok] / 100.0 - exact[ok]).max() > 1.0  # metres wrong
    f = load(tree.root, SEQS[0], 1)
    assert np.abs(f.depth[ok] - exact[ok]).max() <= 0.005 + 1e-4


def test_colours_are_decoded_by_colour_not_by_row_order(tree: Tree, damaged: Path) -> None:
    colours = damaged / SEQS[0] / "colors.txt"
    lines = colours.read_text().splitlines()
    colours.write_text("\n".join([lines[0], *reversed(lines[1:])]) + "\n")
    assert np.array_equal(load(damaged, SEQS[0], 0).semantic, load(tree.root, SEQS[0], 0).semantic)
    # a colour colors.txt does not list
    png = damaged / SEQS[0] / "frames" / "classSegmentation" / "Camera_0" / "classgt_00002.png"
    img = cv2.imread(str(png))
    img[3, 7] = (1, 2, 3)  # BGR
    cv2.imwrite(str(png), img)
    with pytest.raises(CorruptFileError) as e:
        load(damaged, SEQS[0], 2)
    msg = str(e.value)
    assert str(png) in msg and f"{name(SEQS[0], 2)}, field semantic" in msg
    assert "RGB (3, 2, 1) at x=7, y=3" in msg


# ------------------------------------------------------------------- both root conventions


@pytest.mark.parametrize("style", ["release tarballs", "vidar"])
def test_one_root_per_modality_equals_the_merged_tree(tree: Tree, tmp_path: Path,
                                                      style: str) -> None:
    merged = tmp_path / "merged"
    shutil.copytree(tree.root, merged)
    if style == "vidar":  # rgb/, depth/, …, and a root path holding "rgb" (vidar's pitfall)
        root, names, textgt = tmp_path / "rgb_data" / "vkitti", {m: m for m in TARBALLS}, "textgt"
    else:
        root, names, textgt = tmp_path / "vkitti", TARBALLS, "vkitti_2.0.3_textgt"
    split_by_modality(merged, root, names, textgt)
    s = src(root, camera="both")
    assert s.layout.convention == "per-modality"
    store = create_store(tmp_path / "store")
    ingest(s, store, "vk", shard_frames=4)
    assert validate_store(store.url) == []
    got, want = store.domain("vk").frames.to_pylist(), tree.store.domain("vk").frames.to_pylist()
    assert [r["checksum"] for r in got] == [r["checksum"] for r in want]
    assert [r["world_T_camera"] for r in got] == [r["world_T_camera"] for r in want]
    files = got[0]["source_files"]
    assert files[0] == f"{names['rgb']}/Scene01/clone/frames/rgb/Camera_0/rgb_00000.jpg"
    assert files[1].startswith(f"{names['depth']}/Scene01/clone/frames/depth/")
    assert f"{textgt}/Scene01/clone/intrinsic.txt" in files
    # without the segmentation roots: image and depth only
    for m in ("classSegmentation", "instanceSegmentation"):
        shutil.rmtree(root / names[m])
    assert src(root).arrays == ("depth", "image")
    assert src(root).load(src(root).plan()[0]).semantic is None


def test_no_vkitti2_tree(tmp_path: Path) -> None:
    with pytest.raises(MissingFileError, match="no Scene"):
        src(tmp_path).plan()
    with pytest.raises(MissingFileError, match="root folder is missing"):
        src(tmp_path / "nope")


# ------------------------------------------------------------------------------ bad input


def _skip(root: Path, store: Store, **options: object):
    res = ingest(src(root, **options), store, "vk", shard_frames=4, on_error="skip")
    assert validate_store(store.url) == []
    return res


def _edit_line(path: Path, prefix: str, new: str | None) -> None:
    lines = path.read_text().splitlines()
    (i,) = [j for j, ln in enumerate(lines) if ln.startswith(prefix)]
    if new is None:
        del lines[i]
    else:
        lines[i] = new
    path.write_text("\n".join(lines) + "\n")


@pytest.mark.parametrize(("file", "prefix", "new", "error", "field", "says"), [
    ("intrinsic.txt", "1 0 ", "1 0 93.4 93.4 oops 23.5", CalibrationError, "intrinsic",
     "line 4 '1 0 93.4 93.4 oops 23.5' is malformed"),
    ("intrinsic.txt", "1 0 ", "1 0 93.4 93.4 79.5", CalibrationError, "intrinsic",
     "3 numbers after 'frame cameraID'"),
    ("intrinsic.txt", "1 0 ", "garbage", CalibrationError, "intrinsic",
     "does not start with 'frame cameraID' integers"),
    ("intrinsic.txt", "1 0 ", "1 0 nan 93.4 79.5 23.5", IntrinsicsError, "K[0,0]",
     "K[0,0] = nan; expected a finite number"),
    ("extrinsic.txt", "1 0 ", None, CalibrationError, "extrinsic", "no row for frame 1 camera 0"),
])
def test_bad_calibration_line(damaged: Path, store: Store, file: str, prefix: str,
                              new: str | None, error: type, field: str, says: str) -> None:
    path = damaged / SEQS[1] / file
    _edit_line(path, prefix, new)
    with pytest.raises(error) as e:
        load(damaged, SEQS[1], 1)
    msg = str(e.value)
    assert str(path) in msg and f"{name(SEQS[1], 1)}, field {field}" in msg and says in msg
    assert load(damaged, SEQS[1], 1, "Camera_1").intrinsics.fx > 0  # the other row is fine
    res = _skip(damaged, store, camera="both")
    assert [(s["frame"], s["error"]) for s in res.skipped] == [
        (f"vkitti2/{SEQS[1]}/00001", error.__name__)]
    assert res.frames == 4 * N - 1


def test_missing_or_headerless_textgt(damaged: Path) -> None:
    (damaged / SEQS[0] / "extrinsic.txt").unlink()
    with pytest.raises(MissingFileError, match=rf"extrinsic.txt \({name(SEQS[0], 0)}, field "
                                               r"extrinsic\): file is missing"):
        load(damaged, SEQS[0], 0)
    path = damaged / SEQS[1] / "intrinsic.txt"
    path.write_text("\n".join(path.read_text().splitlines()[1:]) + "\n")
    with pytest.raises(CalibrationError, match=r"field line 1\): header is '0 0 "):
        load(damaged, SEQS[1], 0)


@pytest.mark.parametrize("damage", ["wrong size depth", "8-bit depth", "unreadable rgb",
                                    "wrong size instance"])
def test_bad_image(damaged: Path, store: Store, damage: str) -> None:
    folder = damaged / SEQS[0] / "frames"
    field = damage.split()[-1]
    if damage == "wrong size depth":
        path = folder / "depth" / "Camera_0" / "depth_00002.png"
        cv2.imwrite(str(path), np.full((40, 100), 500, np.uint16))
    elif damage == "8-bit depth":
        path = folder / "depth" / "Camera_0" / "depth_00002.png"
        cv2.imwrite(str(path), np.full(SIZE[::-1], 5, np.uint8))
    elif damage == "unreadable rgb":
        path, field = folder / "rgb" / "Camera_0" / "rgb_00002.jpg", "image"
        path.write_bytes(b"\xff\xd8 not a jpeg")
    else:
        path = folder / "instanceSegmentation" / "Camera_0" / "instancegt_00002.png"
        cv2.imwrite(str(path), np.zeros((4, 4), np.uint8))
    with pytest.raises(CorruptFileError) as e:
        load(damaged, SEQS[0], 2)
    msg = str(e.value)
    assert str(path) in msg and f"{name(SEQS[0], 2)}, field {field}" in msg
    if "wrong size" in damage:
        assert f"expected {SIZE[0]}x{SIZE[1]}" in msg
    res = _skip(damaged, store)
    assert [s["frame"] for s in res.skipped] == [f"vkitti2/{SEQS[0]}/00002"]
    assert res.frames == 2 * N - 1


def test_missing_depth_and_a_symlink_escaping_the_root(damaged: Path, tmp_path: Path,
                                                       store: Store) -> None:
    (damaged / SEQS[0] / "frames" / "depth" / "Camera_0" / "depth_00000.png").unlink()
    with pytest.raises(MissingFileError, match=rf"{name(SEQS[0], 0)}, field depth"):
        load(damaged, SEQS[0], 0)
    rgb = damaged / SEQS[0] / "frames" / "rgb" / "Camera_0" / "rgb_00001.jpg"
    outside = tmp_path / "elsewhere.jpg"
    shutil.move(rgb, outside)
    rgb.symlink_to(outside)
    with pytest.raises(PathEscapeError) as e:
        load(damaged, SEQS[0], 1)
    assert f"{name(SEQS[0], 1)}, field image" in str(e.value)
    assert "outside the dataset root" in str(e.value)
    res = _skip(damaged, store)
    assert [(s["frame"], s["error"]) for s in res.skipped] == [
        (f"vkitti2/{SEQS[0]}/00000", "MissingFileError"),
        (f"vkitti2/{SEQS[0]}/00001", "PathEscapeError")]


def test_raise_keeps_what_was_written_and_rerun_resumes(damaged: Path, store: Store) -> None:
    path = damaged / SEQS[1] / "frames" / "rgb" / "Camera_0" / "rgb_00002.jpg"
    good = path.read_bytes()
    path.write_bytes(good[:50])
    with pytest.raises(CorruptFileError, match=f"vkitti2/{SEQS[1]}/00002"):
        ingest(src(damaged), store, "vk", shard_frames=2)
    assert [f.check for f in validate_store(store.url)] == ["incomplete"]
    path.write_bytes(good)
    res = ingest(src(damaged), store, "vk", shard_frames=2)
    assert (res.resumed, res.frames) == (2, 2 * N)
    assert validate_store(store.url) == []


def test_test_fraction_splits_each_sequence_and_no_triplet_crosses_it(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """The paper's 90/10 of each sequence (consecutive frames), whatever variations are
    selected; a training leaves the test frames out of its samples, so the last train frame
    (whose next frame is a test frame) is no target either."""
    from dstdata.cli import main
    from dsttrain.data import TripletDataset

    recs = record("vkitti2", SynthConfig(frames=10, sequences=2, size=(32, 16), seed=4))
    root = tmp_path / "vk"
    writer.write(recs, root)
    for options in ({"test_fraction": 0.1}, {"test_fraction": 0.1, "split": "clone"}):
        refs = src(root, **options).plan()
        assert [(r.sequence, int(r.frame_key), r.split) for r in refs] == [
            (seq, i, "train" if i < 9 else "test") for seq in SEQS for i in range(10)]
    assert src(root, test_fraction=0.25).plan()[7].split == "train"  # ⌊7.5 + ½⌋ = 8 train
    assert src(root, test_fraction=0.25).plan()[8].split == "test"
    store = tmp_path / "s"
    assert main(["ingest", "vkitti2", str(root), str(store), "--split", "clone",
                 "--test-fraction", "0.1"]) == 0
    dom = Store.open(store).domain("vkitti2")
    assert dom.attrs["test_fraction"] == 0.1
    crossing = TripletDataset(dom, split="train", augment=False, gt=False)
    held = TripletDataset(dom, split="train", augment=False, gt=False, exclude_splits=("test",))
    keys = dom.frames.column("frame_key").to_pylist()
    assert sorted({int(keys[i]) for i in crossing.indices}) == list(range(1, 9))
    assert sorted({int(keys[i]) for i in held.indices}) == list(range(1, 8))
    splits = dom.frames.column("split").to_pylist()
    assert all(splits[j] == "train" for j in held.frame_ids.ravel())
    assert any(splits[j] == "test" for j in crossing.frame_ids.ravel())
    for bad in (0.0, 1.0, -0.1):
        with pytest.raises(UsageError, match="test_fraction"):
            src(root, test_fraction=bad)
    assert main(["ingest", "kitti", str(root), str(store), "--test-fraction",
                 "0.1"]) == 2  # a usage error
    assert "option test_fraction (--test-fraction) is not read by this dataset's reader; it " \
        "applies to ['vkitti2']" in capsys.readouterr().err
