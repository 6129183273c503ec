"""The KITTI split lists dst ships (monodepth2's eigen and eigen_benchmark test lists), how a
split name finds its files (the user's ROOT/splits/ first), several lists in one ingest, and
the message when a list (eigen_zhou's) is neither there nor shipped."""

from __future__ import annotations

import hashlib
import re
from pathlib import Path

import pytest

from dstdata.errors import MissingFileError, UsageError
from dstdata.sources import SourceOptions
from dstdata.sources.kitti import SHIPPED_SPLITS, KittiSource, split_files
from dstdata.synth.writers.kitti import write_listed

LINE = re.compile(r"(\d{4}_\d\d_\d\d)/(\1_drive_\d{4}_sync) (\d+) ([lr])")
SHIPPED = {  # file: (lines, bytes, sha256) of monodepth2 @ bd03a9ec, splits/<file>
    "eigen/test_files.txt": (697, 35547, "e226d4ca16e0e6e9695435014347dcf9"
                                         "73588531330536fd8a68d298ef091a6b"),
    "eigen_benchmark/test_files.txt": (652, 28471, "d56e5e509e6960a01fb93795f85028ac"
                                                   "6e4a82ad40e64b6e968988e4db95b9be"),
}
ZHOU_DRIVE = "2011_09_26/2011_09_26_drive_0001_sync"  # a drive of no Eigen test list


def _lines(rel: str) -> list[str]:
    return (SHIPPED_SPLITS / rel).read_text().splitlines()


def test_the_shipped_lists_are_monodepth2s() -> None:
    for rel, (n, size, sha) in SHIPPED.items():
        data = (SHIPPED_SPLITS / rel).read_bytes()
        assert (data.count(b"\n"), len(data), hashlib.sha256(data).hexdigest()) == (n, size, sha)
        assert data.endswith(b"\n") and b"\r" not in data
        for line in data.decode().splitlines():
            m = LINE.fullmatch(line)
            assert m is not None and m.group(4) == "l", line
            assert (len(m.group(3)) == 10) == rel.startswith("eigen/"), line  # padded or not
    eigen = [(d, int(f)) for d, f, _ in (x.split() for x in _lines("eigen/test_files.txt"))]
    bench = [(d, int(f)) for d, f, _ in (x.split() for x in
                                        _lines("eigen_benchmark/test_files.txt"))]
    assert len(set(eigen)) == 697 and len({d for d, _ in eigen}) == 28
    # the benchmark is the Eigen list in its order, less the 45 frames without annotated maps
    it = iter(eigen)
    assert all(x in it for x in bench)
    assert len(set(eigen) - set(bench)) == 45
    assert {d for d, _ in bench} == {d for d, _ in eigen}
    readme = (SHIPPED_SPLITS / "README.md").read_text()
    assert "bd03a9ec1305082e80199bc2753ef5adb252e405" in readme
    assert all(sha in readme for _, _, sha in SHIPPED.values())


def _listed_root(tmp: Path, bench: list[str], zhou_train: list[str], zhou_val: list[str]
                 ) -> Path:
    root = tmp / "kitti_raw"
    write_listed(bench + zhou_train + zhou_val, root,
                 splits={"eigen_zhou": {"train": zhou_train, "val": zhou_val}})
    return root


@pytest.fixture(scope="module")
def listed(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Every eigen_benchmark frame (drives and frame numbers as listed) and 8 + 2 eigen_zhou
    frames of another drive, with the user's own eigen_zhou lists under ROOT/splits/."""
    return _listed_root(tmp_path_factory.mktemp("listed"),
                        _lines("eigen_benchmark/test_files.txt"),
                        [f"{ZHOU_DRIVE} {i} l" for i in range(1, 9)],
                        [f"{ZHOU_DRIVE} {i} r" for i in (3, 4)])


def test_several_lists_in_one_ingest_each_frame_labelled_by_its_list(listed: Path) -> None:
    s = KittiSource(listed, SourceOptions(split="eigen_zhou,eigen_benchmark"))
    refs = s.plan()
    assert not [r for r in refs if r.payload.get("error")]
    labels: dict[str, int] = {}
    for r in refs:
        labels[r.split] = labels.get(r.split, 0) + 1
    assert labels == {"test": 652, "train": 8, "val": 2}
    bench = {(line.split()[0].split("/")[1], int(line.split()[1]))
             for line in _lines("eigen_benchmark/test_files.txt")}
    assert {(r.sequence, int(r.frame_key)) for r in refs if r.split == "test"} == bench
    assert {(r.camera, int(r.frame_key)) for r in refs if r.split == "val"} == {
        ("image_03", 3), ("image_03", 4)}
    attrs = s.domain_attrs()
    assert attrs["split"] == "eigen_zhou,eigen_benchmark"
    assert attrs["split_lists"] == {
        "eigen_zhou": {"train": "ROOT/splits/eigen_zhou/train_files.txt",
                       "val": "ROOT/splits/eigen_zhou/val_files.txt"},
        "eigen_benchmark": {"test": "dst:kitti_splits/eigen_benchmark/test_files.txt"}}
    assert attrs["depth_source"] == "annotated"  # every listed frame has its map


def test_a_users_own_list_wins_and_the_shipped_one_fills_in(listed: Path, tmp_path: Path
                                                            ) -> None:
    assert split_files(listed, "eigen_benchmark") == [
        SHIPPED_SPLITS / "eigen_benchmark" / "test_files.txt"]
    assert split_files(listed, "eigen_zhou") == [
        listed / "splits" / "eigen_zhou" / "train_files.txt",
        listed / "splits" / "eigen_zhou" / "val_files.txt"]
    own = listed / "splits" / "eigen_benchmark"
    own.mkdir()
    try:
        first = _lines("eigen_benchmark/test_files.txt")[:3]
        (own / "test_files.txt").write_text("\n".join(first) + "\n")
        refs = KittiSource(listed, SourceOptions(split="eigen_benchmark")).plan()
        assert [(r.sequence, int(r.frame_key)) for r in refs] == sorted(
            (x.split()[0].split("/")[1], int(x.split()[1])) for x in first)
    finally:
        (own / "test_files.txt").unlink()
        own.rmdir()


def test_a_list_neither_there_nor_shipped_says_which_file_goes_where(tmp_path: Path) -> None:
    root = tmp_path / "raw"
    write_listed([f"{ZHOU_DRIVE} 1 l"], root)
    with pytest.raises(MissingFileError) as e:
        KittiSource(root, SourceOptions(split="eigen_zhou,eigen_benchmark")).plan()
    msg = str(e.value)
    assert f"{root / 'splits' / 'eigen_zhou'}/" in msg
    assert "train_files.txt and val_files.txt" in msg and "monodepth2" in msg
    assert "eigen, eigen_benchmark" in msg  # what dst does ship


def test_lists_that_disagree_on_a_frame_or_share_a_label_are_refused(tmp_path: Path) -> None:
    bench = _lines("eigen_benchmark/test_files.txt")[:2]
    root = _listed_root(tmp_path, bench, [f"{ZHOU_DRIVE} 1 l", bench[0]], [])
    with pytest.raises(UsageError, match=r"labelled 'train' by .*train_files\.txt:2 and 'test'"):
        KittiSource(root, SourceOptions(split="eigen_zhou,eigen_benchmark")).plan()
    with pytest.raises(UsageError, match="eigen and eigen_benchmark both label frames 'test'"):
        KittiSource(root, SourceOptions(split="eigen,eigen_benchmark")).plan()
    for bad in ("eigen_zhou,zhou", "eigen,eigen", ","):
        with pytest.raises(UsageError, match="one or more of"):
            KittiSource(root, SourceOptions(split=bad))


def test_write_listed_names_drives_and_frames_as_the_list_does(listed: Path) -> None:
    drive = listed / "2011_09_26" / "2011_09_26_drive_0002_sync"
    want = sorted(int(x.split()[1]) for x in _lines("eigen_benchmark/test_files.txt")
                  if "2011_09_26_drive_0002_sync" in x)
    assert sorted(int(p.stem) for p in (drive / "image_02" / "data").glob("*.png")) == want
    maps = drive / "proj_depth" / "groundtruth" / "image_02"
    assert sorted(int(p.stem) for p in maps.glob("*.png")) == want
    stamps = (drive / "image_02" / "timestamps.txt").read_text().splitlines()
    assert len(stamps) == max(want) + 1  # the whole drive's timestamps, line = frame
    assert not (drive / "image_03").exists()
    for date in ("2011_09_26", "2011_09_28", "2011_09_29", "2011_09_30", "2011_10_03"):
        assert (listed / date / "calib_cam_to_cam.txt").is_file()
