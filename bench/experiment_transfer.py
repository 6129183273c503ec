"""The mechanism, measured: does FOV adjustment let one G_dscale serve source and target?

Runs the whole recipe (``dsttrain.pipeline``) on a synthetic world variant
(:mod:`dstdata.synth.variants`: ``wide-narrow`` by default — a KITTI-like source, a 47°
DDAD-front-like target, equal camera heights, traffic both ways) once per arm, at one budget:

* ``fov`` — the method; ``naive-crop`` / ``naive-resize`` — the paper's ablations A / B
  (only the source's adjustment changes; everything else is the same recipe);
* ``oracle`` — the target's own G (fitted on the target test split's GT, for analysis only),
  read from the ``fov`` arm.

Per arm: G fitted on the source test split, the target's oracle G, their ratio, and on the
target test split AbsRel with the transferred G, AbsRel_norm and scale_ratio.  The paper's
supplement reports target AbsRel 0.423 (A) and 0.847 (B) against 0.084 for the method.

    python bench/experiment_transfer.py --out /tmp/transfer [--quick] [--variant wide-narrow] \
        [--steps N] [--sup-steps N] [--masked-steps N] [--frames N] \
        [--arms fov,naive-crop,naive-resize] [--fit pairwise|origin] [--seed 0]

The budget (:data:`BUDGETS`; ``--quick`` the small one, docs/experiments.md "Budget" says
why): frames, network size, steps, learning rate and its drop; ``--steps`` etc. override it.
Writes ``OUT/results.json`` and prints the Markdown table (``docs/experiments.md``).  Reruns
skip what is done (each arm is a resumable ``dsttrain run``).
"""

from __future__ import annotations

import argparse
import json
import time
import tomllib
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

from dstdata.synth.variants import get_variant
from dsttrain.demo import SEQUENCES, demo_config, write_demo_store
from dsttrain.pipeline import run_pipeline
from dsttrain.pipeline.config import parse_config

ARMS = ("fov", "naive-crop", "naive-resize")


@dataclass(frozen=True)
class Budget:
    """What one arm trains: ``frames`` per sequence (``SEQUENCES`` of them, the last one the
    test split), the network input ``size`` ``(H, W)`` (None: the variant's canvas), steps of
    ``train-self`` / ``train-sup`` / ``train-self-masked`` (a fine-tune of ``train-self``),
    ``batch``, Adam ``lr``, dropped 10× after ``lr_drop_at`` of each training's steps (rounded
    to whole epochs; None: never), the pose encoder, and ``canvas`` ``(W, H)`` (None: the
    variant's)."""

    frames: int
    self_steps: int
    sup_steps: int
    masked_steps: int
    batch: int = 4
    lr: float = 2e-4
    lr_drop_at: float | None = None
    pose_encoder: str = "mobilenetv2"
    size: tuple[int, int] | None = None
    canvas: tuple[int, int] | None = None


#: The experiment's budgets (docs/experiments.md, "Budget": the probes behind them).
BUDGETS: dict[str, Budget] = {
    "full": Budget(frames=24, self_steps=300, sup_steps=100, masked_steps=200),
    "quick": Budget(frames=8, self_steps=20, sup_steps=10, masked_steps=20),
}


def _lr_drop_epoch(budget: Budget, steps: int, train_frames: int, domains: int) -> int:
    if budget.lr_drop_at is None:
        return 1000
    per_epoch = max(1, train_frames * domains // budget.batch)
    return max(1, round(budget.lr_drop_at * steps / per_epoch))


def run_arm(out: Path, store: Path, method: str, budget: Budget, canvas: tuple[int, int],
            fit: str, seed: int = 0) -> dict[str, Any]:
    data = tomllib.loads(demo_config(store, steps=budget.self_steps,
                                     sup_steps=budget.sup_steps))
    data["run"]["seed"] = seed
    data["fit_scale"]["method"] = fit
    data["run"]["tag"] = f"transfer-{method}"
    data["run"]["progress"] = False
    data["adjust"]["method"] = method
    data["adjust"]["canvas"] = list(canvas)
    w, h = canvas
    size = budget.size or (h, w)
    train_frames = (SEQUENCES - 1) * (budget.frames - 2)  # triplets per domain
    data["train"].update(size=list(size), batch=budget.batch, lr=budget.lr,
                         pose_encoder=budget.pose_encoder,
                         lr_drop_epoch=_lr_drop_epoch(budget, budget.self_steps, train_frames, 2))
    data["train_self_masked"]["steps"] = budget.masked_steps
    # the demo's 200 road pixels on its 160×96 canvas, as the same share of this canvas
    data["masks"]["min_road_px"] = max(20, round(200 * w * h / (160 * 96)))
    config = parse_config(data, path=f"<{method}>")
    t0, c0 = time.perf_counter(), time.process_time()
    run_pipeline(config, str(out / method))
    rows = json.loads((out / method / "evaluate" / "metrics.json").read_text())
    return {"seconds": time.perf_counter() - t0, "cpu_seconds": time.process_time() - c0,
            "rows": rows}


def table(results: dict[str, Any]) -> str:
    head = ["arm", "G (source test)", "oracle G (target)", "G / oracle", "target AbsRel",
            "target AbsRel_norm", "target scale_ratio"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for arm, res in results.items():
        rows = res["rows"]
        t, o = rows["transfer"], rows.get("oracle")
        g, go = t["G_dscale"], (o or {}).get("G_dscale")
        lines.append("| " + " | ".join([
            arm, f"{g:.3f}", "–" if go is None else f"{go:.3f}",
            "–" if go is None else f"{g / go:.3f}", f"{t['AbsRel']:.3f}",
            f"{t['AbsRel_norm']:.3f}", f"{t['scale_ratio']:.3f}"]) + " |")
    fov = results.get("fov", {}).get("rows", {})
    if "oracle" in fov:
        o = fov["oracle"]
        lines.append(f"| target oracle | {o['G_dscale']:.3f} | {o['G_dscale']:.3f} | 1.000 | "
                     f"{o['AbsRel']:.3f} | {o['AbsRel_norm']:.3f} | {o['scale_ratio']:.3f} |")
    return "\n".join(lines) + "\n"


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--out", required=True, type=Path)
    p.add_argument("--quick", action="store_true",
                   help="the small budget: the table's shape in minutes, not its numbers")
    p.add_argument("--variant", default="wide-narrow",
                   help="world variant (dstdata.synth.variants.VARIANTS)")
    p.add_argument("--steps", type=int, default=None,
                   help="steps of train-self (default: the budget's)")
    p.add_argument("--masked-steps", type=int, default=None,
                   help="steps of train-self-masked, a fine-tune of train-self")
    p.add_argument("--sup-steps", type=int, default=None,
                   help="steps of train-sup (only the masks use it)")
    p.add_argument("--frames", type=int, default=None,
                   help=f"frames per sequence ({SEQUENCES} sequences)")
    p.add_argument("--arms", default=",".join(ARMS))
    p.add_argument("--seed", type=int, default=0, help="the trainings' seed (the world's is 0)")
    p.add_argument("--fit", choices=["pairwise", "origin"], default=None,
                   help="G_dscale estimator (default pairwise; origin with --quick)")
    args = p.parse_args()
    budget = BUDGETS["quick" if args.quick else "full"]
    for key, field in (("steps", "self_steps"), ("masked_steps", "masked_steps"),
                       ("sup_steps", "sup_steps"), ("frames", "frames")):
        if getattr(args, key) is not None:
            budget = replace(budget, **{field: getattr(args, key)})
    fit = args.fit or ("origin" if args.quick else "pairwise")
    variant = get_variant(args.variant)
    canvas = budget.canvas or variant.canvas
    args.out.mkdir(parents=True, exist_ok=True)
    stamp = args.out / "world.json"
    want = {"variant": args.variant, "frames": budget.frames}
    if stamp.is_file() and json.loads(stamp.read_text()) != want:
        raise SystemExit(f"{args.out} holds the world {stamp.read_text().strip()}, not {want}: "
                         "use another --out")
    stamp.write_text(json.dumps(want) + "\n")
    t0, c0 = time.perf_counter(), time.process_time()
    store = write_demo_store(args.out, frames=budget.frames, variant=args.variant)
    world = {"seconds": time.perf_counter() - t0, "cpu_seconds": time.process_time() - c0}
    results = {}
    for arm in args.arms.split(","):
        results[arm] = run_arm(args.out, store, arm, budget, canvas, fit, args.seed)
        print(f"{arm}: {results[arm]['seconds']:.0f} s wall, "
              f"{results[arm]['cpu_seconds']:.0f} s CPU", flush=True)
    (args.out / "results.json").write_text(json.dumps(
        {"variant": args.variant, "canvas": list(canvas), "budget": asdict(budget),
         "quick": args.quick, "seed": args.seed, "fit": fit, "world": world,
         "arms": results}, indent=2) + "\n")
    print(table(results))


if __name__ == "__main__":
    main()
