"""``dsttrain train``: config and checkpoint round trips, exact resume, Ctrl-C, CLI errors.

Runs at 64×64 with the MobileNetV2 pose encoder and one thread to stay a few seconds each.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from dstdata.errors import InvalidValueError, UsageError
from dstdata.store import Store, create_store, spec_for_frames, write_frames
from dstdata.testing import make_frames
from dsttrain.cli import main
from dsttrain.train import build_model, read_log, train
from dsttrain.train.checkpoint import load_checkpoint, rng_state, save_checkpoint, set_rng_state
from dsttrain.train.config import TrainConfig, parse_size

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(autouse=True)
def _one_thread() -> None:
    torch.set_num_threads(1)


def tiny_store(path: Path) -> Store:
    """Domains ``a`` (6 frames, one sequence: 4 samples) and ``b`` (5 frames: 3 samples),
    64×64; 7 samples = 3 batches of 2 per epoch."""
    s = create_store(path)
    for name, n, seed in (("a", 6, 0), ("b", 5, 1)):
        frames = make_frames(n, size=(64, 64), seed=seed)
        write_frames(s, name, frames, spec=spec_for_frames(frames, shard_frames=4))
    return s


def tiny_config(store: Store, out: Path, **kw: object) -> TrainConfig:
    base = dict(store=store.url, domains=("a", "b"), mode="self", out=str(out), steps=5,
                batch=2, pose_encoder="mobilenetv2", lr_drop_epoch=1, deterministic=True)
    base.update(kw)
    return TrainConfig(**base)  # type: ignore[arg-type]


# ----------------------------------------------------------------------------- config


def test_config_round_trips_through_json(tmp_path: Path) -> None:
    c = TrainConfig(store="s", domains=("a", "b"), mode="sup", out=str(tmp_path), epochs=3,
                    size=(192, 640), domain_weights=(1.0, 2.0), motion_layer="masks/m")
    c.save(tmp_path)
    data = json.loads((tmp_path / "config.json").read_text())
    assert data["size"] == [192, 640] and data["domains"] == ["a", "b"]
    assert TrainConfig.load(tmp_path) == c
    with pytest.raises(InvalidValueError, match="unknown train config fields"):
        TrainConfig.from_dict({**data, "colour": 1})


def test_config_schedule_is_15_then_5_epochs() -> None:
    c = TrainConfig(store="s", domains=("a",), mode="self", out="r")
    assert [c.lr * c.lr_factor(e) for e in (0, 14, 15, 19)] == pytest.approx(
        [1e-4, 1e-4, 1e-5, 1e-5])
    assert c.total_steps(7) == 20 * 7
    assert replace(c, steps=9).total_steps(7) == 9


@pytest.mark.parametrize(("text", "ok"), [("192x640", (192, 640)), ("64X96", (64, 96)),
                                          ("100x640", None), ("192", None), ("axb", None)])
def test_parse_size(text: str, ok: tuple[int, int] | None) -> None:
    if ok is None:
        with pytest.raises(UsageError):
            parse_size(text)
    else:
        assert parse_size(text) == ok


def test_resume_may_raise_steps_but_nothing_else() -> None:
    c = TrainConfig(store="s", domains=("a",), mode="self", out="r", steps=10)
    assert c.resumed_as(replace(c, steps=20, workers=2)).steps == 20
    assert c.resumed_as(replace(c, steps=None)).steps == 10
    with pytest.raises(UsageError, match="not lower"):
        c.resumed_as(replace(c, steps=5))
    with pytest.raises(UsageError, match=r"lr: run has 0\.0001, asked 0\.001"):
        c.resumed_as(replace(c, lr=1e-3))
    with pytest.raises(UsageError, match="steps"):
        c.resumed_as(replace(c, steps=None, epochs=3))


# ----------------------------------------------------------------------------- checkpoints


def test_rng_state_round_trip_through_a_weights_only_checkpoint(tmp_path: Path) -> None:
    import random

    state = rng_state()
    expected = (random.random(), np.random.rand(), torch.rand(3))
    path = save_checkpoint(tmp_path, {"step": 7, "rng": state})
    assert path.name == "step_000007.pt"
    loaded = torch.load(tmp_path / "checkpoints" / "last.pt", weights_only=True)
    set_rng_state(loaded["rng"])
    got = (random.random(), np.random.rand(), torch.rand(3))
    assert got[:2] == expected[:2] and torch.equal(got[2], expected[2])


def test_training_writes_the_run_folder(tmp_path: Path) -> None:
    store = tiny_store(tmp_path / "store")
    config = tiny_config(store, tmp_path / "run", mode="sup", steps=3, batch=3)
    result = train(config, progress=False)
    run = tmp_path / "run"
    assert result.step == 3 and not result.interrupted
    assert TrainConfig.load(run) == config
    ckpt = torch.load(run / "checkpoints" / "last.pt", weights_only=True)  # plain containers
    assert ckpt["step"] == 3 and ckpt["epoch"] == 1 and ckpt["consumed"] == 1  # 2 per epoch
    assert set(ckpt["models"]) == {"depth"}  # sup: no pose net
    assert ckpt["sampler"]["batches"] == 1 and ckpt["sampler"]["epoch"] == 1
    assert ckpt["config"] == config.to_dict()
    assert (run / "checkpoints" / "step_000003.pt").read_bytes() == (
        run / "checkpoints" / "last.pt").read_bytes()
    rows = read_log(run)
    assert [r["step"] for r in rows] == [1, 2, 3]
    assert [r["epoch"] for r in rows] == [0, 0, 1]
    # lr drops after epoch 0 (lr_drop_epoch=1)
    assert [r["lr"] for r in rows] == pytest.approx([1e-4, 1e-4, 1e-5])
    assert all(r["samples_per_s"] > 0 and np.isfinite(r["loss"]) for r in rows)
    assert (run / "loss.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with pytest.raises(UsageError, match="already holds a run"):
        train(config, progress=False)


def _params(run: Path) -> dict[str, torch.Tensor]:
    models = load_checkpoint(run / "checkpoints" / "last.pt")["models"]
    return {f"{net}.{k}": v for net, sd in models.items() for k, v in sd.items()}


def test_resume_continues_exactly(tmp_path: Path) -> None:
    """4 steps straight == 2 steps, stop, resume to 4: same weights and losses, bit for bit
    (CPU, deterministic; straight with workers=0, the other with 2).  Crosses an epoch end
    (3 steps per epoch) and an lr drop."""
    store = tiny_store(tmp_path / "store")
    straight = tiny_config(store, tmp_path / "straight", steps=4)
    train(straight, progress=False)
    # the interrupted run loads with 2 worker processes: their prefetching must not move the
    # resumed position (the sampler state counts consumed batches)
    split = tiny_config(store, tmp_path / "split", steps=2, workers=2)
    train(split, progress=False)
    assert load_checkpoint(tmp_path / "split" / "checkpoints" / "last.pt")["step"] == 2
    resumed = train(replace(split, steps=4), resume=True, progress=False)
    assert resumed.step == 4 and resumed.epoch == 1
    a, b = _params(tmp_path / "straight"), _params(tmp_path / "split")
    assert a.keys() == b.keys() and any(k.startswith("pose.") for k in a)
    assert all(torch.equal(a[k], b[k]) for k in a), [k for k in a if not torch.equal(a[k], b[k])]
    la, lb = read_log(tmp_path / "straight"), read_log(tmp_path / "split")
    drop = ("samples_per_s",)
    assert [{k: v for k, v in r.items() if k not in drop} for r in la] == [
        {k: v for k, v in r.items() if k not in drop} for r in lb]
    assert [r["lr"] for r in la] == pytest.approx([1e-4, 1e-4, 1e-4, 1e-5])
    # the weights did change (a trainer that never steps would also resume "exactly")
    torch.manual_seed(straight.seed)
    init = build_model(straight).depth.state_dict()
    changed = [k for k, v in init.items() if k.endswith("weight")
               and not torch.equal(v, a[f"depth.{k}"])]
    assert len(changed) > len(init) // 4


def test_resume_refuses_another_config(tmp_path: Path) -> None:
    store = tiny_store(tmp_path / "store")
    config = tiny_config(store, tmp_path / "run", mode="sup", steps=1)
    train(config, progress=False)
    with pytest.raises(UsageError, match="batch: run has 2, asked 1"):
        train(replace(config, batch=1, steps=2), resume=True, progress=False)
    with pytest.raises(UsageError, match="holds no run"):
        train(replace(config, out=str(tmp_path / "nothing")), resume=True, progress=False)


def test_init_starts_from_another_runs_networks(tmp_path: Path) -> None:
    """``init``: a run starts from a checkpoint's networks (at lr 1e-12 its weights stay the
    checkpoint's, not a fresh draw); a ``sup`` checkpoint starts a ``self`` run's depth net
    only; another encoder is refused by name."""
    store = tiny_store(tmp_path / "store")
    train(tiny_config(store, tmp_path / "a", steps=1), progress=False)
    a = _params(tmp_path / "a")
    ckpt = str(tmp_path / "a" / "checkpoints" / "last.pt")
    tuned = tiny_config(store, tmp_path / "b", steps=1, lr=1e-12, init=ckpt)
    train(tuned, progress=False)
    assert TrainConfig.load(tmp_path / "b").init == ckpt
    b = _params(tmp_path / "b")
    torch.manual_seed(tuned.seed)
    drawn = build_model(tuned)  # the weights a run with this seed starts from
    assert drawn.pose is not None
    fresh = {f"{n}.{k}": v for n, sd in
             (("depth", drawn.depth.state_dict()), ("pose", drawn.pose.state_dict()))
             for k, v in sd.items()}
    weights = [k for k in a if k.endswith(".weight")]
    assert any(k.startswith("pose.") for k in weights)
    assert all(torch.allclose(a[k], b[k], rtol=0, atol=1e-8) for k in weights)
    # Adam's first step at 1e-4 moves every weight with a gradient by 1e-4: not a fresh draw
    assert sum(not torch.allclose(a[k], fresh[k], rtol=0, atol=1e-6) for k in weights) \
        > len(weights) // 2

    train(tiny_config(store, tmp_path / "sup", mode="sup", steps=1), progress=False)
    sup = _params(tmp_path / "sup")
    train(tiny_config(store, tmp_path / "c", steps=1, lr=1e-12,
                      init=str(tmp_path / "sup" / "checkpoints" / "last.pt")), progress=False)
    c = _params(tmp_path / "c")
    assert all(torch.allclose(sup[k], c[k], rtol=0, atol=1e-8) for k in weights
               if k.startswith("depth."))
    assert all(torch.allclose(fresh[k], c[k], rtol=0, atol=1e-8) for k in weights
               if k.startswith("pose."))  # the sup checkpoint has no pose net: a fresh one

    with pytest.raises(UsageError, match=r"init .*last\.pt: its networks do not fit"):
        train(tiny_config(store, tmp_path / "d", steps=1, encoder="resnet18", init=ckpt),
              progress=False)


# ----------------------------------------------------------------------------- CLI


def _train_args(store: Store | str, out: Path, *extra: str) -> list[str]:
    url = store if isinstance(store, str) else store.url
    return ["train", url, "--domains", "a,b", "--mode", "sup", "--out", str(out),
            "--batch", "2", "--no-progress", *extra]


def test_cli_trains_and_resumes(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    store = tiny_store(tmp_path / "store")
    # 3 steps = one epoch: the resumed run starts exactly at an epoch end
    assert main(_train_args(store, tmp_path / "run", "--steps", "3")) == 0
    assert "finished at step 3 (epoch 0)" in capsys.readouterr().out
    # the same store and run spelled relative (and with a trailing slash) are the same run
    moved = os.path.relpath(store.url) + "/"
    assert main(_train_args(moved, Path(os.path.relpath(tmp_path / "run")), "--steps", "4",
                            "--resume")) == 0, capsys.readouterr().err
    assert "finished at step 4 (epoch 1)" in capsys.readouterr().out
    ckpt = load_checkpoint(tmp_path / "run" / "checkpoints" / "last.pt")
    assert ckpt["step"] == 4 and ckpt["epoch"] == 1 and ckpt["sampler"]["batches"] == 1
    assert [r["epoch"] for r in read_log(tmp_path / "run")] == [0, 0, 0, 1]


@pytest.mark.parametrize(("extra", "message"), [
    # bad --size / --batch values are refused by argparse (exit 2): tests/test_cli_args.py
    (("--domains", "a,,b"), "UsageError: --domains 'a,,b'"),
    (("--domain-weights", "1,x"), "UsageError: --domain-weights '1,x'"),
    (("--domains", "a,zz"), "DomainNotFoundError: "),
])
def test_cli_errors_are_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                 extra: tuple[str, ...], message: str) -> None:
    store = tiny_store(tmp_path / "store")
    usage = message.startswith("UsageError")  # usage errors exit 2 in both commands
    assert main(_train_args(store, tmp_path / "run", "--steps", "1", *extra)) == (2 if usage else 1)
    err = capsys.readouterr().err.strip()
    assert err.startswith(message) and "\n" not in err


def test_cli_steps_and_epochs_exclude_each_other(tmp_path: Path) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["train", "s", "--domains", "a", "--mode", "self", "--out", "r", "--steps", "1",
              "--epochs", "1"])
    assert exc.value.code == 2


@pytest.mark.skipif(torch.cuda.is_available(), reason="this machine has CUDA")
def test_cuda_without_cuda_is_a_clear_error(tmp_path: Path,
                                            capsys: pytest.CaptureFixture[str]) -> None:
    store = tiny_store(tmp_path / "store")
    # a usage error: exit 2
    assert main(_train_args(store, tmp_path / "run", "--steps", "1", "--device", "cuda")) == 2
    err = capsys.readouterr().err
    assert err.startswith("UsageError: --device cuda: CUDA is not available")
    assert "use --device cpu" in err and not (tmp_path / "run").exists()


def test_ctrl_c_writes_a_checkpoint_and_exits_130(tmp_path: Path) -> None:
    store = tiny_store(tmp_path / "store")
    run = tmp_path / "run"
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen(
        [sys.executable, "-m", "dsttrain.cli", *_train_args(store, run, "--steps", "100000")],
        env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and proc.poll() is None:
            if (run / "log.csv").is_file() and len((run / "log.csv").read_text().splitlines()) > 1:
                break
            time.sleep(0.1)
        assert proc.poll() is None, proc.communicate()
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, err
    assert "Traceback" not in err and "interrupted at step" in out
    (line,) = err.splitlines()  # exactly one line on stderr, saying how to go on
    assert line.startswith("interrupted: dsttrain train stopped at step ") and "--resume" in line
    ckpt = load_checkpoint(run / "checkpoints" / "last.pt")
    rows = read_log(run)
    assert ckpt["step"] == len(rows) >= 1 and rows[-1]["step"] == ckpt["step"]


# ----------------------------------------------------------------------------- learning


@pytest.mark.slow
def test_training_on_the_synthetic_world_lowers_the_losses(tmp_path: Path) -> None:
    """30 self-supervised steps on a rendered drive lower the photometric loss; 15 supervised
    steps lower the L1 (the full check with AbsRel is bench/experiment_train_synth.py)."""
    from dstdata.synth import SynthConfig, record
    from dstdata.synth.frames import recording_frames

    store = create_store(tmp_path / "store")
    frames = recording_frames(record("kitti", SynthConfig(frames=8, size=(128, 64))),
                              camera="image_02", max_depth_m=80.0)
    write_frames(store, "w", frames, spec=spec_for_frames(frames, shard_frames=8))
    base = dict(store=store.url, domains=("w",), batch=2, pose_encoder="mobilenetv2")
    train(TrainConfig(mode="self", out=str(tmp_path / "self"), steps=30, **base),  # type: ignore[arg-type]
          progress=False)
    photo = [r["photometric"] for r in read_log(tmp_path / "self")]
    assert np.mean(photo[-10:]) < 0.95 * np.mean(photo[:5]), photo
    train(TrainConfig(mode="sup", out=str(tmp_path / "sup"), steps=15, **base),  # type: ignore[arg-type]
          progress=False)
    l1 = [r["loss"] for r in read_log(tmp_path / "sup")]
    assert np.mean(l1[-5:]) < 0.8 * np.mean(l1[:3]), l1
