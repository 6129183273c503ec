"""A 2-process ``torchrun`` run (gloo, CPU) at tiny size: it trains, the ranks stay in sync,
only rank 0 writes the run folder."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from dstdata.store import create_store, spec_for_frames, write_frames
from dstdata.testing import make_frames
from dsttrain.train import read_log
from dsttrain.train.checkpoint import load_checkpoint

ROOT = Path(__file__).resolve().parents[2]

def _script(tmp: Path) -> Path:
    path = tmp / "ddp_child.py"
    path.write_text(
        "import json, os, sys\n"
        "import torch\n"
        "torch.set_num_threads(1)\n"
        "from dsttrain.train.config import TrainConfig\n"
        "from dsttrain.train import loop as T\n"
        "seen = []\n"
        "orig = T.DepthPoseModel.forward\n"
        "def spy(self, batch):\n"
        "    ids = zip(batch['domain'], batch['index'])\n"
        "    seen.append([d + ':' + str(int(i)) for d, i in ids])\n"
        "    return orig(self, batch)\n"
        "T.DepthPoseModel.forward = spy\n"
        "captured = {}\n"
        "orig_build = T.build_model\n"
        "def build(config, **kw):\n"
        "    captured['model'] = orig_build(config, **kw)\n"
        "    return captured['model']\n"
        "T.build_model = build\n"
        "config = TrainConfig(store=sys.argv[1], domains=('a', 'b'), mode='self',\n"
        "                     out=sys.argv[2], steps=3, batch=1, pose_encoder='mobilenetv2')\n"
        "result = T.train(config, progress=False)\n"
        "rank = int(os.environ['RANK'])\n"
        "params = {k: float(v.detach().double().sum()) for k, v in\n"
        "          captured['model'].named_parameters()}\n"
        "with open(os.path.join(sys.argv[3], f'rank{rank}.json'), 'w') as f:\n"
        "    json.dump({'params': params, 'seen': seen, 'step': result.step,\n"
        "               'checkpoint': None if result.checkpoint is None\n"
        "               else str(result.checkpoint)}, f)\n"
    )
    return path


@pytest.mark.slow
def test_two_process_torchrun_trains_and_checkpoints(tmp_path: Path) -> None:
    store = create_store(tmp_path / "store")
    for name, n, seed in (("a", 6, 0), ("b", 5, 1)):
        frames = make_frames(n, size=(64, 64), seed=seed)
        write_frames(store, name, frames, spec=spec_for_frames(frames, shard_frames=4))
    run, report = tmp_path / "run", tmp_path / "report"
    report.mkdir()
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(ROOT)}
    proc = subprocess.run(
        [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node",
         "2", str(_script(tmp_path)), store.url, str(run), str(report)],
        env=env, capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-4000:]
    r0, r1 = (json.loads((report / f"rank{r}.json").read_text()) for r in (0, 1))
    assert r0["step"] == r1["step"] == 3
    # only rank 0 reports (and writes) a checkpoint
    assert r0["checkpoint"] is not None and r1["checkpoint"] is None
    # DDP kept the replicas' parameters identical (gradients all-reduced; BatchNorm running
    # statistics are broadcast from rank 0 before each forward, then updated locally)
    assert r0["params"].keys() == r1["params"].keys()
    for k in r0["params"]:
        assert r0["params"][k] == pytest.approx(r1["params"][k], rel=1e-6, abs=1e-9), k
    # the ranks saw disjoint samples (3 batches of 1 each, 6 of the 7 samples)
    seen0 = {s for b in r0["seen"] for s in b}
    seen1 = {s for b in r1["seen"] for s in b}
    assert len(seen0) == len(seen1) == 3 and not seen0 & seen1
    ckpt = load_checkpoint(run / "checkpoints" / "last.pt")
    assert ckpt["step"] == 3 and ckpt["world_size"] == 2 and len(ckpt["rng"]) == 2
    assert ckpt["sampler"]["rank"] == 0 and ckpt["sampler"]["world_size"] == 2
    sd = ckpt["models"]["depth"]
    for k, v in sd.items():
        if f"depth.{k}" in r0["params"]:
            assert float(v.double().sum()) == pytest.approx(r0["params"][f"depth.{k}"],
                                                            rel=1e-9, abs=1e-12)
    rows = read_log(run)  # one writer: exactly one row per step, in order
    assert [r["step"] for r in rows] == [1, 2, 3]
    assert sorted(p.name for p in (run / "checkpoints").iterdir()) == ["last.pt",
                                                                       "step_000003.pt"]
    assert not list(run.rglob("*.tmp"))
    assert torch.isfinite(torch.tensor([r["loss"] for r in rows])).all()
