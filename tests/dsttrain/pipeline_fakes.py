"""Cheap stand-ins for the recipe's stage functions (same names, deps and config tables as
:data:`dsttrain.pipeline.stages.STAGES`), for the runner tests; also a child script:
``python pipeline_fakes.py RUN KILL_AT`` runs them and SIGKILLs itself at step KILL_AT of the
fake ``train-self``."""

from __future__ import annotations

import hashlib
import json
import os
import signal
import sys
from dataclasses import replace
from typing import Any

from dsttrain.pipeline.config import PipelineConfig, parse_config
from dsttrain.pipeline.runner import Stage, StageContext, run_stages
from dsttrain.pipeline.stages import STAGES

CALLS: list[tuple[str, bool]] = []
TRAIN_STEPS = 5

CONFIG = {
    "run": {"store": "unused", "source": "s", "target": "t"},
    "train_self": {"steps": TRAIN_STEPS},
    "masks": {"C": 1.5},
}


def config(**tables: dict[str, Any]) -> PipelineConfig:
    data = {k: dict(v) for k, v in CONFIG.items()}
    for name, values in tables.items():
        data.setdefault(name, {}).update(values)
    return parse_config(data)


def _digest(obj: Any) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True).encode()).hexdigest()[:16]


def fake(ctx: StageContext) -> dict[str, Any]:
    """Output = a digest of what the stage read (its tables and its deps' outputs)."""
    CALLS.append((ctx.name, ctx.resume))
    stage = next(s for s in STAGES if s.name == ctx.name)
    sections = ctx.config.sections()
    return {"digest": _digest({"tables": {t: sections[t] for t in stage.sections},
                               "deps": ctx.deps})}


def fake_train(ctx: StageContext) -> dict[str, Any]:
    """Steps with a checkpoint after each; resumes from the checkpoint; SIGKILLs itself at
    step ``$FAKE_KILL_AT``.  The result depends on every step having run exactly once."""
    CALLS.append((ctx.name, ctx.resume))
    ckpt = ctx.folder / "ckpt.json"
    step, acc = 0, 0
    if ctx.resume and ckpt.is_file():
        state = json.loads(ckpt.read_text())
        step, acc = state["step"], state["acc"]
    elif ckpt.exists():
        ckpt.unlink()
    resumed_from = step if ctx.resume else None
    kill_at = int(os.environ.get("FAKE_KILL_AT", "0"))
    while step < ctx.config.train_self.steps:
        step += 1
        acc = acc * 31 + step
        with open(ctx.folder / "steps.log", "a") as fh:
            fh.write(f"{step}\n")
        ckpt.write_text(json.dumps({"step": step, "acc": acc}))
        if step == kill_at:
            os.kill(os.getpid(), signal.SIGKILL)
    return {"acc": acc, "step": step, "resumed_from": resumed_from,
            "digest": _digest(ctx.deps)}


FAKE_STAGES: tuple[Stage, ...] = tuple(
    replace(s, fn=fake_train if s.name == "train-self" else fake) for s in STAGES)


def run(out: Any, cfg: PipelineConfig | None = None, **kw: Any) -> Any:
    cfg = cfg or config()
    return run_stages(FAKE_STAGES, cfg.sections(), out, config=cfg, log=lambda _m: None, **kw)


if __name__ == "__main__":
    os.environ["FAKE_KILL_AT"] = sys.argv[2]
    run(sys.argv[1])
