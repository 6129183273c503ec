from pathlib import Path

import cv2
import pytest

from dstdata.cli import main
from dstdata.demo import CANVAS_SIZE, run_demo
from dstdata.store import open_store


def test_demo_runs_the_pipeline_into_a_valid_store(tmp_path: Path) -> None:
    rows, findings, preview = run_demo(tmp_path / "demo", frames=3)
    assert findings == []
    assert {r.name: r.frames for r in rows} == {
        "ddad": 3, "ddad_on_ddad": 3, "kitti": 6, "kitti_on_ddad": 6}
    store = open_store(tmp_path / "demo")
    adj = store.domain("kitti_on_ddad")
    canvas_k = adj.attrs["canvas_K"]
    assert adj.canvas_size == CANVAS_SIZE
    assert store.domain("ddad_on_ddad").attrs["canvas_K"] == canvas_k
    # KITTI is wider than DDAD's front camera: cropped sideways, so real pixels span the width
    assert adj.read("valid", 1)[CANVAS_SIZE[1] // 2].all()
    assert cv2.imread(str(preview), cv2.IMREAD_UNCHANGED).shape[2] == 4
    # a rerun reuses the raw layouts, and the ingests and adjustments find nothing to do
    table = adj.frames
    rows2, findings2, _ = run_demo(tmp_path / "demo", frames=3)
    assert findings2 == []
    assert [r.frames for r in rows2] == [r.frames for r in rows]
    assert open_store(tmp_path / "demo").domain("kitti_on_ddad").frames.equals(table)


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
