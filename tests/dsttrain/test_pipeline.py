"""``dsttrain run``: the runner's rules on the recipe's real stage graph with cheap stage
functions (skip, resume after SIGKILL, redo what changed and everything below), the config
parser, and the real stages end to end on a tiny synthetic store (slow)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from dstdata.errors import InvalidValueError, MissingFileError, StoreError, UsageError
from dsttrain.pipeline.config import load_config, parse_config
from dsttrain.pipeline.runner import STAGES_FILE, StageInterrupted, load_state
from dsttrain.pipeline.stages import STAGE_NAMES, STAGES

sys.path.insert(0, str(Path(__file__).parent))
import pipeline_fakes as fakes

ORDER = ["adjust", "train-self", "predict-self", "train-sup", "predict-sup", "segment", "masks",
         "train-self-masked", "predict", "fit-scale", "evaluate", "report"]


@pytest.fixture(autouse=True)
def _calls() -> None:
    fakes.CALLS.clear()


def test_every_stage_runs_once_and_a_second_run_does_nothing(tmp_path: Path) -> None:
    assert [s.name for s in STAGES] == ORDER  # the method's stages; the tables' come after
    assert list(STAGE_NAMES[: len(ORDER) - 1]) == ORDER[:-1] and STAGE_NAMES[-1] == "report"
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


TABLE_TRAININGS = ("train_target_sup", "train_target_self", "train_source_self",
                   "train_source_self_fov")


@pytest.mark.slow
def test_the_recipe_end_to_end_on_the_synthetic_world(tmp_path: Path) -> None:
    """Every real stage on a tiny synthetic store, the tables' stages included (one step per
    extra training); train-self SIGKILLed after a checkpoint resumes from it; a second run does
    nothing; new masks parameters redo masks onward; every figure recomputes from the stored
    layers and the splits it names."""
    import os
    import signal
    import time
    import tomllib

    from dsttrain.demo import demo_config, write_demo_store
    from dsttrain.pipeline import run_pipeline
    from dsttrain.pipeline.stages import stages_for

    store = write_demo_store(tmp_path, frames=4)
    data = tomllib.loads(demo_config(store, steps=6))
    data["run"]["progress"] = False
    data["run"]["tables"] = ["table1", "table2", "table3"]
    for name in TABLE_TRAININGS:  # the tables' trainings: one step each (CI time)
        data[name] = {"steps": 1}
    # the smallest nets that exercise every stage (CI time): 64×96 input, MobileNetV2 pose
    data["train"].update(batch=2, checkpoint_every=2, size="96x64", pose_encoder="mobilenetv2")
    data["train_sup"] = {"steps": 2}
    data["train_self_masked"].update(steps=2)  # a fine-tune: trained twice (masks rerun below)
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
    last = run / "train-self" / "checkpoints" / "last.pt"  # step 2's, renamed into place
    deadline = time.monotonic() + 300
    while time.monotonic() < deadline and child.poll() is None and not last.is_file():
        time.sleep(0.05)
    child.send_signal(signal.SIGKILL)
    child.wait()
    assert load_state(run)["stages"]["train-self"]["status"] == "running"

    every = [st.name for st in stages_for(load_config(cfg))]
    assert every == list(STAGE_NAMES)
    summary = run_pipeline(load_config(cfg), str(run))
    assert summary.ran == every[1:] and summary.skipped == ["adjust"]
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

    _check_tables(run, state, store)

    assert run_pipeline(load_config(cfg), str(run)).ran == []
    data["masks"].update(R=20.0)
    again = run_pipeline(load_config(write(tmp_path / "c.toml")), str(run))
    assert again.ran == [*ORDER[ORDER.index("masks"):-1], "fit-networks", "tables", "report"]


def _check_tables(run: Path, state: dict[str, Any], store: Path) -> None:
    """Tables 1-3 and Figure 4 of the run above: every column there, each recomputed from
    the layer, domain and split its JSON names."""
    from dsttrain.store_eval import evaluate_store, fit_scale_store

    def fit_g(cell: dict[str, Any]) -> float:
        return fit_scale_store(store, cell["domain"], cell["layer"], split=cell["split"],
                               method="origin", filter=0.15, max_points=2_000_000).G_dscale

    t1 = json.loads((run / "tables" / "table1.json").read_text())
    (row,) = t1["rows"]
    assert (row["target"], row["source"]) == ("target", "source")
    assert all(row[k] is not None for k in ("dst", "full_sup", "self_sup", "t2t"))
    for key, how in (("dst", "G"), ("full_sup", 1.0), ("self_sup", "median"), ("t2t", "G")):
        cell, sc = row[key], row[key]["scored"]
        assert (sc["domain"], sc["split"], sc["frames"]) == ("target_on_target", "test", 4)
        kw: dict[str, Any] = ({"median_scaling": True} if how == "median" else
                              {"scale": cell["G_dscale"] if how == "G" else how})
        got = evaluate_store(store, sc["domain"], sc["layer"], split=sc["split"],
                             crop=sc["crop"], **kw).row()
        assert got["AbsRel"] == pytest.approx(cell["AbsRel"], rel=1e-12), key
        assert got["AbsRel_norm"] == pytest.approx(cell["AbsRel_norm"], rel=1e-12), key
    assert row["full_sup"]["scored"]["layer"] == "pred/demo.target-sup"
    fit = row["t2t"]["fit"]  # Target-to-Target: G fitted on the target's *train* split
    assert (fit["split"], fit["layer"]) == ("train", "pred/demo.target-self")
    assert fit_g(fit) == pytest.approx(row["t2t"]["G_dscale"], rel=1e-12)
    assert row["dst"]["G_dscale"] == state["fit-scale"]["outputs"]["G_dscale"]

    t2 = json.loads((run / "tables" / "table2.json").read_text())
    pairs = {(r["network"], r["domain"]) for r in t2["rows"]}
    assert pairs == {(x, d) for x in ("self", "sup", "final") for d in ("source_on_target",
                                                                         "target_on_target")} | {
        ("target-sup", "target_on_target"), ("target-self", "target_on_target"),
        ("source-self", "source"), ("source-self-fov", "source_on_target")}
    for r in t2["rows"]:
        assert r["split"] == "test" and r["frames"] == 4
    r = next(r for r in t2["rows"] if r["network"] == "source-self")
    refit = fit_scale_store(store, r["domain"], r["layer"], split=r["split"], method="origin",
                            filter=0.15, max_points=2_000_000)
    assert refit.fit.G_dscale == pytest.approx(r["all"]["G_dscale"], rel=1e-12)
    assert refit.fit.pearson == pytest.approx(r["all"]["pearson"], rel=1e-12)
    assert refit.filtered is not None
    assert refit.filtered.remaining_fraction == pytest.approx(
        r["filtered"]["remaining_fraction"], rel=1e-12)
    assert refit.filtered.I_dscale_mean == pytest.approx(r["filtered"]["I_dscale_mean"],
                                                         rel=1e-12)

    t3 = json.loads((run / "tables" / "table3.json").read_text())
    assert [(x["test_domain"], x["type"]) for x in t3["rows"]] == [("target", "T"),
                                                                     ("source", "S")]
    cells = [x[c] for x in t3["rows"] for c in ("separate", "separate_fov", "joint")]
    assert all(c is not None for c in cells)
    assert t3["rows"][1]["separate"]["domain"] == "source"  # the native source
    assert t3["rows"][1]["separate_fov"]["domain"] == "source_on_target"
    for c in cells:
        assert fit_g(c) == pytest.approx(c["G_dscale"], rel=1e-12)

    fig = json.loads((run / "tables" / "figure4.json").read_text())
    # the method's fit, the three separate trainings' (the paper's Figure 4), Target-to-Target
    assert [(p["network"], p["domain"]) for p in fig["panels"]] == [
        ("final", "source_on_target"), ("target-self", "target_on_target"),
        ("source-self", "source"), ("source-self-fov", "source_on_target"),
        ("target-self (target train split)", "target_on_target")]
    for panel in fig["panels"]:
        assert Path(panel["png"]).is_file() and panel["frames"] > 0
    assert fit_g(fig["panels"][0]) == pytest.approx(fig["panels"][0]["G_dscale"], rel=1e-12)

    # the separate source training sees the source at its own aspect, every training leaves
    # the test frames out of its samples
    tc = json.loads((run / "train-source-self" / "config.json").read_text())
    assert tc["size"] == [64, 96] and tc["domains"] == ["source"]
    tc = json.loads((run / "train-self" / "config.json").read_text())
    assert tc["domain_splits"] == ["train", "train"] and tc["exclude_splits"] == ["test"]
    report = (run / "report.md").read_text()
    for text in ("Target-to-Target DST ↓AbsRel", "## Table 2", "## Table 3",
                 "Separate trainings (S →FOV T)", "`source-self` on `source`"):
        assert text in report, text


@pytest.mark.parametrize(("raised", "status"), [
    (StageInterrupted("stopped after a checkpoint"), "interrupted"),
    (KeyboardInterrupt(), "interrupted"),
    (StoreError("disk full"), "failed"),
    (RuntimeError("a bug"), "failed"),
])
def test_a_stage_stopped_by_ctrl_c_or_an_error_is_never_left_running_and_resumes(
        tmp_path: Path, raised: BaseException, status: str) -> None:
    """No stage stays ``running`` once its process is back: Ctrl-C marks it
    ``interrupted``, an error ``failed`` with the error's one line; either resumes."""
    from dataclasses import replace

    from dsttrain.pipeline.runner import StageContext, run_stages
    from dsttrain.pipeline.stages import Names

    def stop(ctx: StageContext) -> dict[str, object]:
        raise raised

    stages = tuple(replace(s, fn=stop) if s.name == "segment" else s
                   for s in fakes.FAKE_STAGES)
    cfg = fakes.config()
    with pytest.raises(type(raised)):
        run_stages(stages, cfg.sections(), tmp_path, config=cfg, log=lambda _m: None)
    rec = load_state(tmp_path)["stages"]["segment"]
    assert rec["status"] == status and rec["outputs"] is None and rec["seconds"] >= 0
    if status == "failed":
        assert rec["error"] == f"{type(raised).__name__}: {raised}"
    assert all(r["status"] == "done" for n, r in load_state(tmp_path)["stages"].items()
               if n != "segment")
    fakes.CALLS.clear()
    assert fakes.run(tmp_path).ran == ORDER[ORDER.index("segment"):]
    assert fakes.CALLS[0] == ("segment", True)
    assert "error" not in load_state(tmp_path)["stages"]["segment"]
    with pytest.raises(UsageError, match="set \\[run\\] tag"):
        Names(cfg, tmp_path / "my run")
