"""``dsttrain run CONFIG --plan``: each shipped real-data config against a store ingested from
its datasets' native layouts (KITTI drives and frames exactly as the Eigen benchmark lists
them, DDAD train/val scenes, nuScenes v1.0-trainval scenes, vKITTI2 with the paper's 90/10),
the checks a run starts with (exit 2 naming the key, nothing written), and the runner's view
of which stages are done."""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

from dstdata.cli import main as dstdata_main
from dstdata.sources.kitti import SHIPPED_SPLITS
from dstdata.synth import SynthConfig, record, synthesize
from dstdata.synth.writers import nuscenes as nuscenes_writer
from dstdata.synth.writers.kitti import write_listed
from dsttrain.cli import main
from dsttrain.pipeline.config import load_config
from dsttrain.pipeline.plan import PlanError, build_plan
from dsttrain.pipeline.runner import plan_stages

sys.path.insert(0, str(Path(__file__).parent))
import pipeline_fakes as fakes

CONFIGS = Path(__file__).resolve().parents[2] / "configs"
ZHOU = "2011_09_26/2011_09_26_drive_0001_sync"  # a drive of no Eigen test list
BENCH = (SHIPPED_SPLITS / "eigen_benchmark" / "test_files.txt").read_text().splitlines()


def _ingest(*argv: str) -> None:
    assert dstdata_main(["ingest", *argv]) == 0, argv


def _kitti(raw: Path, bench: list[str]) -> Path:
    """A KITTI root with ``bench`` and 12 + 2 eigen_zhou frames, the user's own eigen_zhou
    lists under ROOT/splits/ (dst does not ship them)."""
    train = [f"{ZHOU} {i} l" for i in range(1, 13)]
    val = [f"{ZHOU} {i} r" for i in (5, 6)]
    write_listed(bench + train + val, raw, splits={"eigen_zhou": {"train": train, "val": val}})
    return raw


@pytest.fixture(scope="module")
def work(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The folder the shipped configs' relative paths point into: stores/kitti_ddad,
    stores/ddad_kitti, stores/vkitti2_nuscenes, weights/, cards/."""
    base = tmp_path_factory.mktemp("plan")
    raw = base / "raw"
    kitti = _kitti(raw / "kitti", BENCH)
    synthesize("ddad", raw / "ddad", SynthConfig(frames=6, sequences=2, size=(64, 40),
                                                 cameras=("CAMERA_01", "CAMERA_09")))
    synthesize("vkitti2", raw / "vkitti2", SynthConfig(frames=10, sequences=1, size=(64, 20)))
    nu = record("nuscenes", SynthConfig(frames=7, sequences=2, size=(64, 36)))
    nuscenes_writer.write(nu, raw / "nuscenes", version="v1.0-trainval")
    work = base / "work"
    stores = work / "stores"
    _ingest("kitti", str(kitti), str(stores / "kitti_ddad"), "--domain", "kitti",
            "--split", "eigen_zhou,eigen_benchmark")
    shutil.copytree(stores / "kitti_ddad", stores / "ddad_kitti")
    _ingest("ddad", str(raw / "ddad"), str(stores / "kitti_ddad"), "--domain",
            "ddad1", "--camera", "CAMERA_01")
    _ingest("ddad", str(raw / "ddad"), str(stores / "ddad_kitti"), "--domain",
            "ddad9", "--camera", "CAMERA_09")
    _ingest("vkitti2", str(raw / "vkitti2"), str(stores / "vkitti2_nuscenes"),
            "--domain", "vkitti2", "--split", "clone", "--test-fraction", "0.1")
    _ingest("nuscenes", str(raw / "nuscenes"), str(stores / "vkitti2_nuscenes"),
            "--domain", "nuscenes", "--camera", "CAM_FRONT")
    for rel in ("weights/mobilenet_v2-b0353104.pth", "weights/resnet18-f37072fd.pth",
                "cards/cityscapes-semantic.json", "cards/maskrcnn-coco.json"):
        (work / rel).parent.mkdir(parents=True, exist_ok=True)
        (work / rel).write_bytes(b"")  # the plan checks they exist; nothing opens them
    return work


def _tree(folder: Path) -> str:
    """A digest of every file's path and bytes under ``folder``."""
    h = hashlib.sha256()
    for p in sorted(folder.rglob("*")):
        h.update(str(p.relative_to(folder)).encode())
        if p.is_file():
            h.update(p.read_bytes())
    return h.hexdigest()


#: per config: lines its plan must print (the paper's test splits at their sizes where the
#: store holds the whole split: KITTI's Eigen benchmark, 652)
EXPECT = {
    "kitti_to_ddad1.toml": [
        "[splits] source_train = 'eigen_zhou' (config) → split 'train' (list "
        "ROOT/splits/eigen_zhou/train_files.txt): 12 frames of kitti, 12 with GT",
        "[splits] source_test = 'eigen_benchmark' (config) → split 'test' (list "
        "dst:kitti_splits/eigen_benchmark/test_files.txt): 652 frames of kitti, 652 with GT",
        "[splits] target_train = 'train' (config) → split 'train': 6 frames of ddad1, 6 with GT",
        "[splits] target_test = 'val' (config) → split 'val': 6 frames of ddad1, 6 with GT",
        "scoring: crop 'none', cap 80 m, native resolution",
        # frames 2-11 of the 12 eigen_zhou ones: 1 and 12 lack a neighbour in the store
        "train-self (self) at 960x608: kitti_on_ddad1[train] 10 triplets + ddad1_on_ddad1[train]"
        " 4 triplets; batch 4: 3 steps/epoch, 20 epochs × 3 steps = 60 steps",
        # KITTI alone at its own aspect (the fixture's 64×24), the training width
        "train-source-self (self) at 960x352: kitti[train] 10 triplets; batch 4: 2 steps/epoch",
    ],
    "ddad9_to_kitti.toml": [
        "[splits] source_test = 'val' (config) → split 'val': 6 frames of ddad9, 6 with GT",
        "[splits] target_test = 'eigen_benchmark' (config) → split 'test' (list "
        "dst:kitti_splits/eigen_benchmark/test_files.txt): 652 frames of kitti, 652 with GT",
        "scoring: crop 'garg', cap 80 m, native resolution",
        "train-target-sup (sup) at 1024x320: kitti_on_kitti[train] 10 triplets; batch 4: "
        "2 steps/epoch, 20 epochs × 2 steps = 40 steps",
    ],
    "vkitti2_to_nuscenes.toml": [
        "[splits] source_train = 'train' (config) → split 'train': 9 frames of vkitti2, 9 with GT",
        "[splits] source_test = 'test' (config) → split 'test': 1 frame of vkitti2, 1 with GT",
        "[splits] target_test = 'val' (config) → split 'val': 7 frames of nuscenes, 2 with GT",
        "scoring: crop 'garg', cap 80 m, native resolution",
        # vKITTI2's frame 8 is no target: its next frame is a test frame
        "train-self (self) at 800x480: vkitti2_on_nuscenes[train] 7 triplets + "
        "nuscenes_on_nuscenes[train] 5 triplets",
    ],
}


@pytest.mark.parametrize("name", sorted(EXPECT))
def test_each_shipped_config_plans_against_its_native_layouts(
        work: Path, name: str, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.chdir(work)
    before = _tree(work)
    assert main(["run", str(CONFIGS / name), "--out", "run", "--plan"]) == 0
    out = capsys.readouterr().out
    for line in EXPECT[name]:
        assert line in out, f"{line!r} not in\n{out}"
    stages = [ln.split()[0] for ln in out.split("stages:\n")[1].splitlines() if ln.strip()]
    assert stages[0] == "adjust" and stages[-1] == "report" and "fit-networks" in stages
    assert "reads pred/" in out and "(nothing was written)" in out
    assert all(f" {s} " in out and " run " in out for s in ("evaluate-target", "tables"))
    assert _tree(work) == before and not (work / "run").exists()


def _config(tmp: Path, name: str, **changes: str) -> Path:
    """A copy of shipped config ``name`` with ``key = value`` lines replaced."""
    text = (CONFIGS / name).read_text()
    lines = []
    for line in text.splitlines():
        key = line.split("=")[0].strip()
        lines.append(f'{key} = "{changes.pop(key)}"' if key in changes else line)
    assert not changes, changes
    path = tmp / name
    path.write_text("\n".join(lines) + "\n")
    return path


def test_a_role_pointing_at_a_missing_split_exits_2_naming_it_in_seconds(
        work: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """KITTI ingested without the 697-frame Eigen list: pointing the test role at it fails
    before any stage, as a run (not only --plan), with the key named and nothing written."""
    cfg = _config(tmp_path, "kitti_to_ddad1.toml", source_test="eigen")
    before = _tree(work)
    t0 = time.perf_counter()
    child = subprocess.run([sys.executable, "-m", "dsttrain.cli", "run", str(cfg), "--out",
                            "run"], cwd=work, capture_output=True, text=True, timeout=120,
                           env={**os.environ, "OMP_NUM_THREADS": "1"})
    seconds = time.perf_counter() - t0
    print(f"refused in {seconds:.1f} s (wall, a shared machine)")
    assert child.returncode == 2, child.stderr
    err = child.stderr
    assert err.startswith("PlanError: [splits] source_test: 'eigen' (config): domain 'kitti' "
                          "has no frame of that split; its splits are {'test': 652, 'train': "
                          "12, 'val': 2}; it was ingested with split lists ['eigen_benchmark', "
                          "'eigen_zhou']"), err
    assert seconds < 10.0  # the bound; ~1.5 s of CPU (imports), no stage ran
    assert _tree(work) == before and not (work / "run").exists()


@pytest.mark.parametrize(("changes", "key", "text"), [
    ({"target": "ddad5"}, "[run] target", "stores/kitti_ddad has no such domain; it has "
     "['ddad1', 'kitti']"),
    ({"target_train": "val", "target_test": "val"}, "[splits] target_test",
     "the same frames as target_train"),
    ({"source_train": "eigen_benchmark"}, "[splits] source_test", "the same frames"),
    ({"encoder_weights": "weights/none.pth"}, "[train] encoder_weights", "no such file"),
    ({"model": "cards/none.json"}, "[segment] model", "no such card file"),
])
def test_what_a_run_cannot_do_exits_2_naming_the_key(
        work: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str], changes: dict[str, str], key: str,
        text: str) -> None:
    monkeypatch.chdir(work)
    cfg = _config(tmp_path, "kitti_to_ddad1.toml", **changes)
    for extra in (["--plan"], []):
        assert main(["run", str(cfg), "--out", "run", *extra]) == 2
        err = capsys.readouterr().err
        assert err.startswith(f"PlanError: {key}: ") and text in err, err
    assert not (work / "run").exists()


def test_benchmark_frames_without_annotated_maps_are_refused(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str]) -> None:
    """The Eigen benchmark is scored on KITTI's annotated maps: a test frame whose map is
    missing (ingested without GT) stops the run before it starts."""
    drive = [x for x in BENCH if "2011_09_26_drive_0002_sync" in x]  # 21 frames
    raw = _kitti(tmp_path / "kitti", drive)
    own = raw / "splits" / "eigen_benchmark"  # a user's own list (the one drive) wins
    own.mkdir()
    (own / "test_files.txt").write_text("".join(f"{x}\n" for x in drive))
    maps = raw / "2011_09_26" / "2011_09_26_drive_0002_sync" / "proj_depth" / "groundtruth"
    for frame in (9, 63):
        (maps / "image_02" / f"{frame:010d}.png").unlink()
    work = tmp_path / "work"
    _ingest("kitti", str(raw), str(work / "stores" / "ddad_kitti"), "--domain",
            "kitti", "--split", "eigen_zhou,eigen_benchmark")
    _ingest("kitti", str(raw), str(work / "stores" / "ddad_kitti"), "--domain",
            "ddad9", "--split", "eigen_zhou,eigen_benchmark")  # any labelled source will do
    monkeypatch.chdir(work)
    cfg = _config(tmp_path, "ddad9_to_kitti.toml", source_train="eigen_zhou",
                  source_test="eigen_benchmark", encoder_weights="", pose_weights="",
                  model="", instance_model="")
    assert main(["run", str(cfg), "--out", "run", "--plan"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("PlanError: [splits] target_test: 'eigen_benchmark' → split 'test' "
                          "of domain 'kitti': 2 of its 21 test frames lack the GT they are "
                          "scored on — no GT (2); e.g. kitti/2011_09_26_drive_0002_sync/"
                          "0000000009: the Eigen benchmark is scored on KITTI's annotated "
                          "depth maps"), err


def test_the_plan_knows_done_resumable_and_changed_stages(tmp_path: Path) -> None:
    """plan_stages on the runner's records: every stage done after a run; a changed table
    marks its stage and everything below it redo; an interrupted stage resume."""
    cfg = fakes.config()
    stages = fakes.FAKE_STAGES
    assert {p.status for p in plan_stages(stages, cfg.sections(), tmp_path)} == {"run"}
    fakes.run(tmp_path)
    assert {p.status for p in plan_stages(stages, cfg.sections(), tmp_path)} == {"done"}
    changed = fakes.config(masks={"C": 1.7})
    got = {p.name: p.status for p in plan_stages(stages, changed.sections(), tmp_path)}
    after = ["masks", "train-self-masked", "predict", "fit-scale", "evaluate", "report"]
    assert [n for n, s in got.items() if s == "redo"] == after
    assert all(s == "done" for n, s in got.items() if n not in after)
    assert fakes.run(tmp_path, changed).ran == after  # what the plan said
    state = tmp_path / "stages.json"
    state.write_text(state.read_text().replace('"status": "done"', '"status": "running"', 1))
    got = {p.name: p.status for p in plan_stages(stages, changed.sections(), tmp_path)}
    assert got["adjust"] == "resume" and set(list(got.values())[1:]) == {"redo"}
    sel = {p.name: p.status for p in plan_stages(stages, changed.sections(), tmp_path,
                                                 until="train-self")}
    assert sel["predict-self"] == "not selected"


def test_roles_default_to_each_datasets_protocol(work: Path, tmp_path: Path,
                                                 monkeypatch: pytest.MonkeyPatch) -> None:
    """With [splits] left out, KITTI's roles are eigen_zhou / eigen_benchmark, DDAD's
    train / val (the protocols of dstdata.sources.protocols), and the crop is the target's."""
    monkeypatch.chdir(work)
    text = (CONFIGS / "ddad9_to_kitti.toml").read_text()
    head, rest = text.split("[splits]", 1)
    cfg = tmp_path / "c.toml"
    cfg.write_text(head + rest.split("\n\n", 1)[1].replace('crop = "garg"', "#"))
    plan = build_plan(load_config(cfg), tmp_path / "run")
    got = {k: (r.value, r.label, r.frames, r.origin) for k, r in plan.roles.items()}
    assert got == {"source_train": ("train", "train", 6, "the ddad protocol"),
                   "source_test": ("val", "val", 6, "the ddad protocol"),
                   "target_train": ("eigen_zhou", "train", 12, "the kitti protocol"),
                   "target_test": ("eigen_benchmark", "test", 652, "the kitti protocol")}
    assert plan.crop == "garg"
    with pytest.raises(PlanError, match=r"\[run\] store"):
        build_plan(load_config(_config(tmp_path, "ddad9_to_kitti.toml", store="nowhere")),
                   tmp_path / "run")
