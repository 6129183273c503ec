from pathlib import Path

import pytest

from dstdata.cli import main
from dstdata.demo import DEPTH_CAP_M, run_demo
from dstdata.store import open_store


def test_demo_builds_a_valid_store(tmp_path: Path) -> None:
    rows, findings = run_demo(tmp_path / "demo", frames=2, size=(160, 48))
    assert findings == []
    (row,) = rows
    assert (row.name, row.frames, row.canvas) == ("synth_kitti", 4, "160x48")
    d = open_store(tmp_path / "demo").domain("synth_kitti")
    assert set(d.array_names) == {"depth", "image", "instance", "motion", "semantic"}
    depth = d.read("depth", 0)
    assert 0 < depth.max() <= DEPTH_CAP_M
    # sky (trainId 10) carries no depth; road (0) does
    sem = d.read("semantic", 0)
    assert not depth[sem == 10].any() and (depth[sem == 0] > 0).mean() > 0.9
    # two sequences, linked within each
    assert d.frames.column("prev").to_pylist() == [-1, 0, -1, 2]


def test_synth_refuses_non_empty_out(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "x"
    out.mkdir()
    (out / "keep.txt").write_text("precious")
    assert main(["synth", "--format", "nuscenes", "--out", str(out), "--frames", "1"]) == 1
    assert "is not empty; pass --overwrite" in capsys.readouterr().err
    assert (out / "keep.txt").read_text() == "precious"
    with pytest.raises(SystemExit) as e:  # --fov-deg and --fx exclude each other
        main(["synth", "--format", "kitti", "--out", str(out), "--fov-deg", "80", "--fx", "5"])
    assert e.value.code == 2
