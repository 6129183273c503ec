"""The folder adapter (a new camera): intrinsics in JSON and YAML, per sequence and per frame,
depth PNGs with a declared scale, timestamps, camera height, and every bad input."""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
import yaml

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
from dstdata.sources.folder import FolderSource, read_camera_file
from dstdata.store import Store
from dstdata.validate import validate_store

# seqA: 4 PNG frames 40×24 with the default camera, one frame with its own record, timestamps.txt
# in ms; seqB: 3 JPEG frames 32×20 with a per-sequence camera and height, times from fps
SIZE_A, SIZE_B = (40, 24), (32, 20)
STEMS_A = ("2", "10", "11", "000020")  # natural order: 2 < 10 < 11 < 20
STEMS_B = ("b000", "b001", "b002")
DEFAULT = {"fx": 30.0, "fy": 30.5, "cx": 19.5, "cy": 11.5, "width": 40, "height": 24}
FRAME_10 = {"fx": 31.0, "fy": 31.0, "cx": 19.0, "cy": 11.0, "width": 40, "height": 24}
SEQ_B = {"fx": 25.0, "fy": 25.0, "cx": 15.5, "cy": 9.5, "width": 32, "height": 20}
TIMES_MS_A = (0.0, 99.9, 200.25, 300.0)


def doc(scale: float, **top: Any) -> dict[str, Any]:
    return {
        "format": "dst-intrinsics", "version": 1, "camera": "mycam", "fps": 5,
        "camera_height_m": 1.4, "default": dict(DEFAULT),
        "depth": {"folder": "gt", "scale": scale, "kind": "lidar"},
        "timestamps": {"unit": "ms"},
        "sequences": {"seqA": {"frames": {"10": dict(FRAME_10)}},
                      "seqB": {**SEQ_B, "camera_height_m": 1.2}},
        **top,
    }  # fmt: skip


def write_doc(root: Path, d: dict[str, Any], fmt: str) -> Path:
    for old in root.glob("intrinsics.*"):
        old.unlink()
    path = root / f"intrinsics.{fmt}"
    path.write_text(json.dumps(d, indent=1) if fmt == "json" else yaml.safe_dump(d))
    return path


def make_tree(root: Path, fmt: str, scale: float) -> dict[tuple[str, str], np.ndarray]:
    """Write the tree; returns the metric depth each PNG encodes (exactly representable)."""
    rng = np.random.default_rng(7)
    depths = {}
    for seq, stems, (w, h), ext in (("seqA", STEMS_A, SIZE_A, "png"),
                                    ("seqB", STEMS_B, SIZE_B, "jpg")):
        (root / seq).mkdir(parents=True)
        (root / "gt" / seq).mkdir(parents=True)
        for stem in stems:
            cv2.imwrite(str(root / seq / f"{stem}.{ext}"),
                        rng.integers(0, 256, (h, w, 3), dtype=np.uint8))
            raw = rng.integers(1, 60_000, (h, w)).astype(np.uint16)
            raw[rng.random((h, w)) < 0.6] = 0  # sparse, 0 = invalid
            cv2.imwrite(str(root / "gt" / seq / f"{stem}.png"), raw)
            depths[seq, stem] = raw.astype(np.float32) / np.float32(scale)
    (root / "seqA" / "timestamps.txt").write_text(
        "# frame time_ms\n" + "".join(f"{s} {t}\n" for s, t in zip(STEMS_A, TIMES_MS_A,
                                                                    strict=True)))
    write_doc(root, doc(scale), fmt)
    return depths


@pytest.fixture(scope="module")
def base(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("folder") / "cam"
    make_tree(root, "json", 256.0)
    return root


@pytest.fixture
def tree(base: Path, tmp_path: Path) -> Path:
    """A private copy of the tree to change."""
    out = tmp_path / "cam"
    shutil.copytree(base, out, symlinks=True)
    return out


def problems(url: str) -> list[Any]:
    """validate's findings, less the one warning the per-frame record of seqA/10 earns (its K
    differs from the rest of its sequence, which validate flags for a human to confirm)."""
    return [f for f in validate_store(url) if not (
        f.severity == "warning" and f.check == "intrinsics-constant"
        and f.frame_key == "folder/seqA/10")]


def src(root: Path, **options: object) -> FolderSource:
    return FolderSource(root, SourceOptions(**options))  # type: ignore[arg-type]


def fov(f: float, size: int) -> float:
    return math.degrees(2 * math.atan(size / (2 * f)))


# ------------------------------------------------------------------------------ good input


@pytest.mark.parametrize(("fmt", "scale"), [("json", 256.0), ("yaml", 1000.0)])
def test_ingest_json_and_yaml_fills_the_frames_table(tmp_path: Path, store: Store, fmt: str,
                                                     scale: float) -> None:
    root = tmp_path / "cam"
    depths = make_tree(root, fmt, scale)
    s = open_source("folder", root)
    assert s.arrays == ("depth", "image")
    res = ingest(s, store, "cam", shard_frames=2)
    assert res.frames == len(STEMS_A) + len(STEMS_B)
    assert problems(store.url) == []
    assert len(validate_store(store.url)) == 1  # the per-frame K warning
    d = store.domain("cam")
    rows = d.frames.to_pylist()
    assert [(r["sequence"], r["frame_key"]) for r in rows] == (
        [("seqA", k) for k in STEMS_A] + [("seqB", k) for k in STEMS_B])
    for row in rows:
        k = (FRAME_10 if row["frame_key"] == "10" else DEFAULT) if row["sequence"] == "seqA" \
            else SEQ_B
        assert {f: row[f] for f in k} == k
        assert row["fov_x_deg"] == pytest.approx(fov(k["fx"], k["width"]), abs=1e-9)
        assert row["fov_y_deg"] == pytest.approx(fov(k["fy"], k["height"]), abs=1e-9)
        assert row["camera_height_m"] == (1.4 if row["sequence"] == "seqA" else 1.2)
        assert (row["camera"], row["dataset"], row["depth_kind"]) == ("mycam", "folder", "lidar")
        assert row["world_T_camera"] is None
        depth = d.read("depth", row["index"])[: k["height"], : k["width"]]
        want = depths[row["sequence"], row["frame_key"]]
        assert np.array_equal(depth, want)  # value / scale exactly; 0 stays invalid
        assert row["depth_valid_count"] == int((want > 0).sum())
        assert row["source_files"][:2] == [
            f"{row['sequence']}/{row['frame_key']}.{'png' if row['sequence'] == 'seqA' else 'jpg'}",
            f"gt/{row['sequence']}/{row['frame_key']}.png"]
        assert f"intrinsics.{fmt}" in row["source_files"]
    a = [r for r in rows if r["sequence"] == "seqA"]
    assert [r["timestamp_us"] for r in a] == [0, 99_900, 200_250, 300_000]  # ms, exact
    assert "seqA/timestamps.txt" in a[0]["source_files"]
    b = [r for r in rows if r["sequence"] == "seqB"]
    assert [r["timestamp_us"] for r in b] == [0, 200_000, 400_000]  # fps 5
    assert [r["prev"] for r in a] == [-1, 0, 1, 2] and [r["next"] for r in a] == [1, 2, 3, -1]
    assert b[0]["prev"] == -1 and b[-1]["next"] == -1
    assert d.attrs["depth_cap_m"] == pytest.approx(65535 / scale)
    f = s.load(s.plan()[0])
    assert f.image.shape == (24, 40, 3) and f.image.dtype == np.uint8


def test_options_and_defaults(tree: Path) -> None:
    assert {r.split for r in src(tree, split="test").plan()} == {"test"}
    s = src(tree, depth="none")
    assert s.arrays == ("image",) and s.load(s.plan()[0]).depth is None
    with pytest.raises(UsageError, match="names the camera 'mycam'"):
        src(tree, camera="other").plan()
    for bad in ({"split_file": Path("x")}, {"depth": "dense"}):
        with pytest.raises(UsageError):
            src(tree, **bad)
    d = doc(256.0)
    del d["camera"], d["depth"]
    write_doc(tree, d, "yml")
    assert {r.camera for r in src(tree).plan()} == {"camera"}
    assert {r.camera for r in src(tree, camera="front").plan()} == {"front"}
    assert src(tree).sequences() == ["seqA", "seqB"]  # gt/ holds folders, not images
    d["depth"] = {"scale": 1.0, "kind": "dense", "required": False}  # folder "depth": absent
    write_doc(tree, d, "yml")
    s = src(tree)
    frame = s.load(s.plan()[0])
    assert (frame.depth, frame.depth_kind) == (None, "none")


def test_no_or_two_intrinsics_files_and_missing_fps(tree: Path) -> None:
    (tree / "intrinsics.yaml").write_text("format: dst-intrinsics\nversion: 1\n")
    with pytest.raises(MissingFileError, match=r"exactly one intrinsics file.*found "
                                               r"\['intrinsics.json', 'intrinsics.yaml'\]"):
        src(tree).plan()
    (tree / "intrinsics.yaml").unlink()
    (tree / "intrinsics.json").unlink()
    with pytest.raises(MissingFileError, match="found none"):
        src(tree).plan()
    d = doc(256.0)
    del d["fps"]
    write_doc(tree, d, "json")
    with pytest.raises(CalibrationError, match=r"fps is missing and .*seqB/timestamps.txt"):
        src(tree).plan()


# ------------------------------------------------------------------------------ the file


def _broken(d: dict[str, Any], change: str) -> dict[str, Any]:
    if change == "missing fx":
        del d["default"]["fx"]
    elif change == "negative fx":
        d["sequences"]["seqB"]["fx"] = -3.0
    elif change == "NaN":
        d["sequences"]["seqA"]["frames"]["10"]["cy"] = float("nan")
    elif change == "unknown key":
        d["sequences"]["seqB"]["fxx"] = 3.0
    elif change == "partial sequence":
        d["sequences"]["seqA"]["fx"] = 3.0
    elif change == "wrong type":
        d["default"]["width"] = 40.5
    elif change == "wrong format":
        d["format"] = "intrinsics"
    elif change == "wrong version":
        d["version"] = 2
    elif change == "depth kind":
        d["depth"]["kind"] = "radar"
    elif change == "sequence name":
        d["sequences"]["../seqA"] = {}
    return d


@pytest.mark.parametrize(("change", "error", "says"), [
    ("missing fx", CalibrationError, "default: missing fx; expected fx, fy, cx, cy, width, "
     "height"),
    ("negative fx", IntrinsicsError, "sequences/seqB/fx = -3.0: expected a finite value > 0"),
    ("NaN", IntrinsicsError, "sequences/seqA/frames/10/cy = nan: expected a finite value"),
    ("unknown key", CalibrationError, "sequences/seqB/fxx = 3.0: unknown key; expected one of "
     "camera_height_m, cx, cy, frames, fx, fy, height, width"),
    ("partial sequence", CalibrationError, "sequences/seqA: missing fy, cx, cy, width, height;"
     " expected fx, fy, cx, cy, width, height (all six, or none)"),
    ("wrong type", CalibrationError, "default/width = 40.5: expected a value of type integer"),
    ("wrong format", CalibrationError, "format = 'intrinsics': expected 'dst-intrinsics'"),
    ("wrong version", CalibrationError, "version = 2: expected 1"),
    ("depth kind", CalibrationError, "depth/kind = 'radar': expected one of 'lidar', 'dense'"),
    ("sequence name", CalibrationError, "sequences: name '../seqA': expected letters"),
])
@pytest.mark.parametrize("fmt", ["json", "yaml"])
def test_schema_violations_name_file_path_and_value(tree: Path, change: str, error: type,
                                                    says: str, fmt: str) -> None:
    path = write_doc(tree, _broken(doc(256.0), change), fmt)
    with pytest.raises(error) as e:
        src(tree).plan()
    assert f"{path}: {says}" in str(e.value)


def test_yaml_pitfalls_and_syntax_errors(tree: Path) -> None:
    d = doc(256.0)
    path = write_doc(tree, d, "yaml")
    text = path.read_text().replace("'10':", "10:")  # unquoted: YAML reads an integer
    path.write_text(text)
    with pytest.raises(CalibrationError, match=r"sequences/seqA/frames: key 10 is not a string"):
        read_camera_file(path)
    path.write_text("format: dst-intrinsics\nversion: [1\n")
    with pytest.raises(CalibrationError, match=r"intrinsics.yaml: not valid YAML at line 3"):
        read_camera_file(path)
    path.unlink()
    (tree / "intrinsics.json").write_text('{"format": "dst-intrinsics",}')
    with pytest.raises(CalibrationError, match=r"not valid JSON at line 1 column 29"):
        src(tree).plan()
    (tree / "intrinsics.json").write_text("[1, 2]")
    with pytest.raises(CalibrationError, match=r"\(top level\) = \[1, 2\]: expected a mapping"):
        src(tree).plan()


# ---------------------------------------------------------------------- bad frames


def _skip(root: Path, store: Store):
    res = ingest(src(root), store, "cam", shard_frames=2, on_error="skip")
    assert problems(store.url) == []
    return res


def test_image_size_not_matching_the_intrinsics(tree: Path, store: Store) -> None:
    png = tree / "seqA" / "11.png"
    cv2.imwrite(str(png), np.zeros((24, 41, 3), np.uint8))
    s = src(tree)
    with pytest.raises(CorruptFileError) as e:
        s.load(s.plan()[2])
    msg = str(e.value)
    assert f"{png} (frame folder/seqA/11, field image): image is 41x24, expected 40x24" in msg
    assert "(intrinsics.json: default)" in msg
    res = _skip(tree, store)
    assert [(x["frame"], x["error"]) for x in res.skipped] == [
        ("folder/seqA/11", "CorruptFileError")]
    assert res.frames == len(STEMS_A) + len(STEMS_B) - 1


def test_frames_named_in_the_file_missing_on_disk(tree: Path, store: Store) -> None:
    (tree / "gt" / "seqA" / "10.png").unlink()  # depth of the frame with its own record
    d = doc(256.0)
    d["sequences"]["seqB"]["frames"] = {"b003": dict(SEQ_B)}  # no such image
    write_doc(tree, d, "yaml")
    s = src(tree)
    refs = {r.name: r for r in s.plan()}
    with pytest.raises(MissingFileError) as e:
        s.load(refs["seqA/10"])
    assert f"{tree / 'gt' / 'seqA' / '10.png'} (frame folder/seqA/10, field depth): depth PNG " \
           "is missing" in str(e.value)
    with pytest.raises(MissingFileError, match=r"frame folder/seqB/b003, field image\): no image"
                                               r" b003.png\|jpg, but intrinsics.yaml names it "
                                               r"at sequences/seqB/frames/b003"):
        s.load(refs["seqB/b003"])
    res = _skip(tree, store)
    assert [(x["frame"], x["error"]) for x in res.skipped] == [
        ("folder/seqA/10", "MissingFileError"), ("folder/seqB/b003", "MissingFileError")]
    d["sequences"]["seqC"] = {}
    write_doc(tree, d, "json")
    with pytest.raises(MissingFileError, match=r"intrinsics.json: sequences/seqC names a "
                                               r"sequence with no image folder"):
        src(tree).plan()


def test_paths_escaping_the_root(tree: Path, tmp_path: Path, store: Store) -> None:
    outside = tmp_path / "outside.png"
    cv2.imwrite(str(outside), np.zeros((24, 40, 3), np.uint8))
    (tree / "seqA" / "000020.png").unlink()
    (tree / "seqA" / "000020.png").symlink_to(outside)
    s = src(tree)
    with pytest.raises(PathEscapeError) as e:
        s.load(s.plan()[3])
    assert "frame folder/seqA/000020, field image" in str(e.value)
    assert "outside the dataset root" in str(e.value)
    res = _skip(tree, store)
    assert [(x["frame"], x["error"]) for x in res.skipped] == [
        ("folder/seqA/000020", "PathEscapeError")]
    d = doc(256.0)
    d["depth"]["folder"] = "../gt"
    path = write_doc(tree, d, "json")
    with pytest.raises(PathEscapeError, match=rf"{path}: depth/folder = '../gt': .*outside the "
                                              "dataset root"):
        src(tree).plan()


def test_bad_depth_png_and_timestamps(tree: Path, store: Store) -> None:
    png = tree / "gt" / "seqB" / "b001.png"
    cv2.imwrite(str(png), np.zeros((20, 32), np.uint8))  # 8-bit: not the declared uint16
    stamps = tree / "seqA" / "timestamps.txt"
    lines = stamps.read_text().splitlines()
    stamps.write_text("\n".join([*lines[:2], "10 soon", lines[3], "000020 200.25"]) + "\n")
    s = src(tree)
    refs = {r.name: r for r in s.plan()}
    with pytest.raises(CorruptFileError, match=r"frame folder/seqB/b001, field depth\): PNG is "
                                               "uint8"):
        s.load(refs["seqB/b001"])
    with pytest.raises(CalibrationError, match=r"timestamps.txt \(frame folder/seqA/10, field "
                                               r"timestamp\): line 3 is '10 soon'"):
        s.load(refs["seqA/10"])
    with pytest.raises(CalibrationError, match=r"field timestamp\): time 200250 µs equals frame "
                                               "11's"):
        s.load(refs["seqA/000020"])
    res = _skip(tree, store)
    assert [x["frame"] for x in res.skipped] == ["folder/seqA/10", "folder/seqA/000020",
                                                 "folder/seqB/b001"]
    stamps.write_text("nope 1\n")
    with pytest.raises(CalibrationError, match="names no frame of sequence seqA"):
        src(tree).plan()
