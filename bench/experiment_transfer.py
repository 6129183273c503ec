"""The mechanism, measured: does FOV adjustment let one G_dscale serve source and target?

Runs the whole recipe (``dsttrain.pipeline``) on the demo's synthetic world (a KITTI-like
source, a 47° DDAD-front-like target; ``dsttrain.demo``) once per arm, at one budget:

* ``fov`` — the method; ``naive-crop`` / ``naive-resize`` — the paper's ablations A / B
  (only the source's adjustment changes; everything else is the same recipe);
* ``oracle`` — the target's own G (fitted on the target test split's GT, for analysis only),
  read from the ``fov`` arm.

Per arm: G fitted on the source test split, the target's oracle G, their ratio, and on the
target test split AbsRel with the transferred G, AbsRel_norm and scale_ratio.  The paper's
supplement reports target AbsRel 0.423 (A) and 0.847 (B) against 0.084 for the method.

    python bench/experiment_transfer.py --out /tmp/transfer [--steps 200] [--sup-steps N] \
        [--frames 16] [--arms fov,naive-crop,naive-resize] [--fit pairwise|origin] [--seed 0]

Writes ``OUT/results.json`` and prints the Markdown table (``docs/experiments.md``).  Reruns
skip what is done (each arm is a resumable ``dsttrain run``).
"""

from __future__ import annotations

import argparse
import json
import time
import tomllib
from pathlib import Path
from typing import Any

from dsttrain.demo import demo_config, write_demo_store
from dsttrain.pipeline import run_pipeline
from dsttrain.pipeline.config import parse_config

ARMS = ("fov", "naive-crop", "naive-resize")


def run_arm(out: Path, store: Path, method: str, steps: int, sup_steps: int | None,
            fit: str, seed: int = 0) -> dict[str, Any]:
    data = tomllib.loads(demo_config(store, steps=steps, sup_steps=sup_steps))
    data["run"]["seed"] = seed
    data["fit_scale"]["method"] = fit
    data["run"]["tag"] = f"transfer-{method}"
    data["run"]["progress"] = False
    data["adjust"]["method"] = method
    config = parse_config(data, path=f"<{method}>")
    t0 = time.perf_counter()
    run_pipeline(config, str(out / method))
    rows = json.loads((out / method / "evaluate" / "metrics.json").read_text())
    return {"seconds": time.perf_counter() - t0, "rows": rows}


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
    p.add_argument("--steps", type=int, default=200,
                   help="steps of train-self and of train-self-masked (a fine-tune of it)")
    p.add_argument("--sup-steps", type=int, default=None,
                   help="steps of train-sup (default: half of --steps; only the masks use it)")
    p.add_argument("--frames", type=int, default=16, help="frames per sequence (3 sequences)")
    p.add_argument("--arms", default=",".join(ARMS))
    p.add_argument("--seed", type=int, default=0, help="the trainings' seed (the world's is 0)")
    p.add_argument("--fit", choices=["pairwise", "origin"], default="pairwise",
                   help="G_dscale estimator (origin for smoke runs of a few steps)")
    args = p.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    store = write_demo_store(args.out, frames=args.frames)
    results = {}
    for arm in args.arms.split(","):
        results[arm] = run_arm(args.out, store, arm, args.steps, args.sup_steps, args.fit,
                               args.seed)
        print(f"{arm}: {results[arm]['seconds']:.0f} s", flush=True)
    (args.out / "results.json").write_text(json.dumps(
        {"steps": args.steps, "sup_steps": args.sup_steps, "frames": args.frames,
         "seed": args.seed,
         "fit": args.fit, "arms": results},
        indent=2) + "\n")
    print(table(results))


if __name__ == "__main__":
    main()
