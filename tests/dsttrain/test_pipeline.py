"""``dsttrain run``: the runner's rules on the recipe's real stage graph with cheap stage
functions (skip, resume after SIGKILL, redo what changed and everything below), the config
parser, and the real stages end to end on a tiny synthetic store (slow)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from dstdata.errors import InvalidValueError, MissingFileError, UsageError
from dsttrain.pipeline.config import load_config, parse_config
from dsttrain.pipeline.runner import STAGES_FILE, load_state
from dsttrain.pipeline.stages import STAGE_NAMES

sys.path.insert(0, str(Path(__file__).parent))
import pipeline_fakes as fakes

ORDER = ["adjust", "train-self", "predict-self", "train-sup", "predict-sup", "segment", "masks",
         "train-self-masked", "predict", "fit-scale", "evaluate", "report"]


@pytest.fixture(autouse=True)
def _calls() -> None:
    fakes.CALLS.clear()


def test_every_stage_runs_once_and_a_second_run_does_nothing(tmp_path: Path) -> None:
    assert list(STAGE_NAMES) == ORDER
    summary = fakes.run(tmp_path)
    assert summary.ran == ORDER and not summary.skipped
    assert fakes.CALLS == [(n, False) for n in ORDER]
    state = json.loads((tmp_path / STAGES_FILE).read_text())
    assert list(state["stages"]) == ORDER
    for name, rec in state["stages"].items():
        assert rec["status"] == "done" and rec["attempts"] == 1, name
        assert rec["seconds"] >= 0 and rec["finished"] >= rec["started"]
        assert len(rec["input_hash"]) == 64 and rec["outputs"]
    assert set(state["stages"]["masks"]["inputs"]["deps"]) == {"predict-self", "predict-sup",
                                                               "segment"}
    before = (tmp_path / STAGES_FILE).read_text()
    fakes.CALLS.clear()
    again = fakes.run(tmp_path)
    assert again.ran == [] and again.skipped == ORDER and fakes.CALLS == []
    assert (tmp_path / STAGES_FILE).read_text() == before


def test_changing_the_masks_parameters_redoes_masks_and_everything_after(tmp_path: Path
                                                                         ) -> None:
    fakes.run(tmp_path)
    old = load_state(tmp_path)["stages"]
    fakes.CALLS.clear()
    summary = fakes.run(tmp_path, fakes.config(masks={"C": 1.7}))
    after = ORDER[ORDER.index("masks"):]
    assert summary.ran == after and summary.skipped == ORDER[: ORDER.index("masks")]
    new = load_state(tmp_path)["stages"]
    for name in ORDER[: ORDER.index("masks")]:
        assert new[name] == old[name], name  # untouched
    for name in after:
        assert new[name]["input_hash"] != old[name]["input_hash"], name
    # execution-only keys (device, workers) redo nothing
    fakes.CALLS.clear()
    assert fakes.run(tmp_path, fakes.config(masks={"C": 1.7}, run={"device": "cuda"},
                                            train={"workers": 3})).ran == []
    # an upstream table reaches every stage below it, and only those
    summary = fakes.run(tmp_path, fakes.config(masks={"C": 1.7}, train_sup={"steps": 9}))
    assert summary.ran == ["train-sup", "predict-sup", "masks", "train-self-masked",
                           "predict", "fit-scale", "evaluate", "report"]


def test_a_run_killed_during_train_self_resumes_from_its_checkpoint(tmp_path: Path) -> None:
    child = subprocess.run([sys.executable, fakes.__file__, str(tmp_path / "run"), "3"],
                           capture_output=True, text=True, timeout=120)
    assert child.returncode == -9, child.stderr  # SIGKILL at step 3 of train-self
    state = load_state(tmp_path / "run")["stages"]
    assert state["adjust"]["status"] == "done"
    assert state["train-self"]["status"] == "running"
    assert "predict-self" not in state
    summary = fakes.run(tmp_path / "run")
    assert summary.skipped == ["adjust"] and summary.ran == ORDER[1:]
    assert fakes.CALLS[0] == ("train-self", True)  # resumed, not restarted
    rec = load_state(tmp_path / "run")["stages"]["train-self"]
    assert rec["attempts"] == 2 and rec["outputs"]["resumed_from"] == 3
    steps = (tmp_path / "run" / "train-self" / "steps.log").read_text().split()
    assert steps == [str(i) for i in range(1, fakes.TRAIN_STEPS + 1)]  # each step once
    fakes.CALLS.clear()
    clean = fakes.run(tmp_path / "clean")
    assert load_state(tmp_path / "clean")["stages"]["train-self"]["outputs"]["acc"] == \
        rec["outputs"]["acc"]
    assert clean.ran == ORDER


def test_from_and_until(tmp_path: Path) -> None:
    assert fakes.run(tmp_path, until="predict-self").ran == ORDER[:3]
    with pytest.raises(UsageError, match="earlier stage 'train-sup' is not done"):
        fakes.run(tmp_path, start="masks")
    fakes.run(tmp_path)
    fakes.CALLS.clear()
    summary = fakes.run(tmp_path, start="fit-scale", until="evaluate")
    assert summary.ran == ["fit-scale", "evaluate"] and fakes.CALLS == [
        ("fit-scale", False), ("evaluate", False)]  # redone, not resumed; report left
    assert fakes.run(tmp_path).ran == []  # same inputs → same outputs: report still current
    with pytest.raises(UsageError, match="no such stage"):
        fakes.run(tmp_path, start="nope")
    with pytest.raises(UsageError, match="comes after"):
        fakes.run(tmp_path, start="report", until="adjust")


def test_config_errors_name_the_key(tmp_path: Path) -> None:
    with pytest.raises(InvalidValueError, match=r"\[masks\]: unknown key\(s\) \['c'\]"):
        parse_config({"run": {"store": "s", "source": "a", "target": "b"}, "masks": {"c": 1}})
    with pytest.raises(InvalidValueError, match=r"\[masks\]\.R = 'ten'; expected float"):
        parse_config({"run": {"store": "s", "source": "a", "target": "b"},
                      "masks": {"R": "ten"}})
    with pytest.raises(InvalidValueError, match="unknown table"):
        parse_config({"run": {"store": "s", "source": "a", "target": "b"}, "mask": {}})
    with pytest.raises(InvalidValueError, match="'naive'"):
        parse_config({"run": {"store": "s", "source": "a", "target": "b"},
                      "adjust": {"method": "naive"}})
    with pytest.raises(InvalidValueError, match="target"):
        parse_config({"run": {"store": "s", "source": "a"}})
    run = {"store": "s", "source": "a", "target": "b"}
    with pytest.raises(InvalidValueError, match=r"\[train_self_masked\].*init = 'predict'"):
        parse_config({"run": run, "train_self_masked": {"init": "predict"}})
    with pytest.raises(InvalidValueError, match=r"\[train_sup\] init = 'train-self'; only"):
        parse_config({"run": run, "train_sup": {"init": "train-self"}})
    assert parse_config({"run": run, "train_self_masked": {"init": "train-sup"}}
                        ).train_self_masked.init == "train-sup"
    with pytest.raises(MissingFileError):
        load_config(tmp_path / "none.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[run\n")
    with pytest.raises(InvalidValueError, match="not TOML"):
        load_config(bad)


def test_shipped_configs_parse() -> None:
    root = Path(__file__).resolve().parents[2] / "configs"
    found = sorted(p.name for p in root.glob("*.toml"))
    assert found == ["ddad9_to_kitti.toml", "kitti_to_ddad1.toml", "synthetic.toml",
                     "vkitti2_to_nuscenes.toml"]
    for path in root.glob("*.toml"):
        cfg = load_config(path)
        assert cfg.run.source and cfg.run.target, path


def test_synthetic_config_is_the_demos() -> None:
    from dsttrain.demo import demo_config

    root = Path(__file__).resolve().parents[2] / "configs"
    shipped = load_config(root / "synthetic.toml").sections()
    demo = parse_config(__import__("tomllib").loads(demo_config("demo-run/store"))).sections()
    assert shipped == demo


@pytest.mark.slow
def test_the_recipe_end_to_end_on_the_synthetic_world(tmp_path: Path) -> None:
    """Every real stage on a tiny synthetic store; train-self SIGKILLed after a checkpoint
    resumes from it; a second run does nothing; new masks parameters redo masks onward."""
    import os
    import signal
    import time
    import tomllib

    from dsttrain.demo import demo_config, write_demo_store
    from dsttrain.pipeline import run_pipeline

    store = write_demo_store(tmp_path, frames=4)
    data = tomllib.loads(demo_config(store, steps=6))
    data["run"]["progress"] = False
    # the smallest nets that exercise every stage (CI time): 64×96 input, MobileNetV2 pose
    data["train"].update(batch=2, checkpoint_every=1, size=[64, 96], pose_encoder="mobilenetv2")
    data["fit_scale"].update(method="origin")  # a 6-step net is too flat for pairwise slopes
    data["masks"].update(min_road_px=20)

    def write(path: Path) -> Path:
        lines = []
        for table, values in data.items():
            lines.append(f"[{table}]")
            lines += [f"{k} = {json.dumps(v)}" for k, v in values.items()]
        path.write_text("\n".join(lines) + "\n")
        return path

    cfg = write(tmp_path / "c.toml")
    run = tmp_path / "run"
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    child = subprocess.Popen([sys.executable, "-m", "dsttrain.cli", "run", str(cfg), "--out",
                              str(run), "--until", "train-self"], env=env,
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    log = run / "train-self" / "log.csv"
    deadline = time.monotonic() + 300
    while time.monotonic() < deadline and child.poll() is None:
        if log.is_file() and len(log.read_text().splitlines()) >= 3:  # header + 2 steps
            time.sleep(0.2)  # the step-2 checkpoint is written right after its log row
            break
        time.sleep(0.1)
    child.send_signal(signal.SIGKILL)
    child.wait()
    assert load_state(run)["stages"]["train-self"]["status"] == "running"

    summary = run_pipeline(load_config(cfg), str(run))
    assert summary.ran == ORDER[1:] and summary.skipped == ["adjust"]
    state = load_state(run)["stages"]
    rec = state["train-self"]
    assert rec["attempts"] == 2 and rec["outputs"]["resumed_from"] >= 1
    assert rec["outputs"]["step"] == 6
    steps = [int(r.split(",")[0]) for r in log.read_text().splitlines()[1:]]
    assert steps == list(range(1, 7))
    # the masked training is a fine-tune of train-self's final networks (the demo's config)
    init = state["train-self-masked"]["outputs"]["init"]
    assert init["sha256"] == rec["outputs"]["checkpoint_sha256"]
    assert Path(init["checkpoint"]) == run / "train-self" / "checkpoints" / "last.pt"
    report = (run / "report.md").read_text()
    g = state["fit-scale"]["outputs"]["G_dscale"]
    assert f"{g:.4g}" in report and "| target_on_target |" in report
    metrics = json.loads((run / "evaluate" / "transfer.json").read_text())
    assert metrics["G_dscale"] == g and metrics["domain"] == "target_on_target"
    assert metrics["metrics"]["n_pixels"] > 0

    assert run_pipeline(load_config(cfg), str(run)).ran == []
    data["masks"].update(R=20.0)
    again = run_pipeline(load_config(write(tmp_path / "c.toml")), str(run))
    assert again.ran == ORDER[ORDER.index("masks"):]


def test_an_interrupted_stage_stays_running_and_resumes(tmp_path: Path) -> None:
    from dataclasses import replace

    from dsttrain.pipeline.runner import StageContext, StageInterrupted, run_stages
    from dsttrain.pipeline.stages import Names

    def stop(ctx: StageContext) -> dict[str, object]:
        raise StageInterrupted("stopped after a checkpoint")

    stages = tuple(replace(s, fn=stop) if s.name == "segment" else s
                   for s in fakes.FAKE_STAGES)
    cfg = fakes.config()
    with pytest.raises(StageInterrupted):
        run_stages(stages, cfg.sections(), tmp_path, config=cfg, log=lambda _m: None)
    rec = load_state(tmp_path)["stages"]["segment"]
    assert rec["status"] == "running" and rec["outputs"] is None and rec["seconds"] >= 0
    fakes.CALLS.clear()
    assert fakes.run(tmp_path).ran == ORDER[ORDER.index("segment"):]
    assert fakes.CALLS[0] == ("segment", True)
    with pytest.raises(UsageError, match="set \\[run\\] tag"):
        Names(cfg, tmp_path / "my run")
