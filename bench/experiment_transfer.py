"""The paper's claims on the synthetic world: Tables 1 and 3, ablations A/B, masks vs none.

Every arm is one ``dsttrain run`` (a subprocess of the command a user runs, unchanged) on a
copy of one world's store (:mod:`dstdata.synth.variants`: two cameras in the vKITTI2 layout,
moving vehicles both ways, the static-scene depth stored); only the config differs:

* ``fov+tables`` — the method (FOV adjustment, mixed batches, masks, G on the source's test
  split) with ``[run] tables = ["table1", "table2", "table3"]``: Table 1's columns (*DST*,
  *Full-sup.*, *Self-sup.*, *Target-to-Target DST*) and Table 3 (G of separate trainings on
  the native / FOV-adjusted source and of the joint one);
* ``fov`` — the method alone;
* ``fov-nomasks`` — the method with nothing masked: the same fine-tune with ``[masks] C`` so
  large no vehicle deviates (the masks' control at equal steps);
* ``naive-crop`` / ``naive-resize`` — the paper's ablations A / B (only the adjustment
  differs).

Each arm runs with every seed of ``--seeds`` (the trainings' seed; the world is fixed), and
every table prints mean ± std over them (n = seeds).  Beside each run's own metrics the
experiment scores what the recipe does not: the untrained network's median-scaled AbsRel on
the target's test split (is the budget enough to learn?), the motion masks per vehicle
sighting against the world's moving flags (precision, recall), and the road-plane cue
``fy·h`` of the adjusted source over the target's (:func:`dstdata.synth.variants.road_cue_ratio`).

    python bench/experiment_transfer.py --out DIR [--quick] [--resume] [--jobs 2] \
        [--seeds 0,1,2] [--plan "wide-narrow=fov+tables,fov-nomasks,naive-crop,naive-resize;
        wide-narrow-unequal=fov,naive-crop"]

``--quick`` is the small budget (:data:`BUDGETS`): the tables' shape in minutes, not their
numbers.  ``--resume`` keeps what ``DIR`` holds: finished arms are read back, an interrupted
one resumes (each is a resumable ``dsttrain run``).  Writes ``DIR/results.json`` (every
number the tables print, and each run's own files under ``DIR/<variant>/<arm>/seed<k>/``) and
``DIR/tables.md``; docs/experiments.md is written from the full run's file.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import subprocess
import sys
import time
import tomllib
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from dstdata.synth.variants import get_variant, road_cue_ratio
from dsttrain.demo import SEQUENCES, demo_config, write_demo_store

TAG = "transfer"
ARMS = ("fov+tables", "fov", "fov-nomasks", "naive-crop", "naive-resize")
DEFAULT_PLAN = ("wide-narrow=fov+tables,fov-nomasks,naive-crop,naive-resize;"
                "wide-narrow-unequal=fov,naive-crop")
#: a run "learned" when its network's median-scaled AbsRel on the target's test split is below
#: this share of the untrained network's (same seed): well below, not within noise
LEARNED = 0.8
#: ``[masks] C`` of the ``fov-nomasks`` control: no depth ratio is that far from 1
NO_MASKS_C = 1e9


@dataclass(frozen=True)
class Budget:
    """What each arm trains: ``frames`` per sequence (``SEQUENCES`` of them, the last one the
    test split), steps of ``train-self`` (also each separate self-supervised training of the
    tables), ``train-sup`` (the masks' supervised network), ``train-self-masked`` (a
    fine-tune of ``train-self``) and ``train-target-sup`` (Full-sup.), ``batch``, Adam ``lr``
    (no drop), the pose encoder, and ``[fit_scale] method`` (``origin`` for the quick budget:
    a few steps leave the predictions too flat for pairwise slopes); the networks train at
    the variant's canvas size."""

    frames: int
    self_steps: int
    sup_steps: int
    masked_steps: int
    target_sup_steps: int
    batch: int = 4
    lr: float = 2e-4
    pose_encoder: str = "mobilenetv2"
    fit: str = "pairwise"


#: docs/experiments.md ("Budget") says why: the probes in docs/budget-probes.jsonl
BUDGETS: dict[str, Budget] = {
    "full": Budget(frames=24, self_steps=300, sup_steps=100, masked_steps=200,
                   target_sup_steps=200),
    "quick": Budget(frames=8, self_steps=6, sup_steps=4, masked_steps=4, target_sup_steps=4,
                    fit="origin"),
}


def arm_config(store: Path, arm: str, budget: Budget, canvas: tuple[int, int], seed: int
               ) -> str:
    """The TOML of one arm: the demo's recipe at ``budget`` on ``canvas`` ``(W, H)``."""
    if arm not in ARMS:
        raise SystemExit(f"unknown arm {arm!r}; expected one of {ARMS}")
    data = tomllib.loads(demo_config(store, steps=budget.self_steps,
                                     sup_steps=budget.sup_steps))
    w, h = canvas
    data["run"].update(seed=seed, tag=TAG, progress=False)
    if arm == "fov+tables":
        data["run"]["tables"] = ["table1", "table2", "table3"]
        for name in ("train_target_self", "train_source_self", "train_source_self_fov"):
            data[name] = {"steps": budget.self_steps}
        data["train_target_sup"] = {"steps": budget.target_sup_steps}
    data["adjust"].update(method=arm if arm.startswith("naive") else "fov", canvas=f"{w}x{h}")
    data["train"].update(size=f"{w}x{h}", batch=budget.batch, lr=budget.lr,
                         pose_encoder=budget.pose_encoder, checkpoint_every=100)
    data["train_self_masked"]["steps"] = budget.masked_steps
    data["fit_scale"]["method"] = budget.fit
    # the demo's 200 road pixels on its 160×96 canvas, as the same share of this canvas
    data["masks"]["min_road_px"] = max(20, round(200 * w * h / (160 * 96)))
    data["masks"]["criterion"] = "symmetric"  # flags oncoming cars (the paper's Figure 5)
    if arm == "fov-nomasks":
        data["masks"]["C"] = NO_MASKS_C
    return _toml(data)


def _toml(data: dict[str, Any]) -> str:
    """A two-level dict as TOML (the configs need no more)."""
    def value(v: Any) -> str:
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, str):
            return json.dumps(v)
        if isinstance(v, list):
            return "[" + ", ".join(value(x) for x in v) + "]"
        return repr(v)

    out = []
    for table, keys in data.items():
        out.append(f"[{table}]")
        out += [f"{k} = {value(v)}" for k, v in keys.items()]
        out.append("")
    return "\n".join(out)


# ----------------------------------------------------------------------------- one arm


def run_arm(world_store: Path, folder: Path, arm: str, budget: Budget,
            canvas: tuple[int, int], seed: int, threads: int) -> dict[str, Any]:
    """``dsttrain run`` of one arm in ``folder`` (its own copy of the world's store); returns
    its wall and CPU seconds (this call's, a resumed run's earlier part not counted)."""
    done = folder / "arm.json"
    if done.is_file():
        return json.loads(done.read_text())
    store = folder / "store"
    if not store.exists():  # copied whole or not at all (a full disk leaves no half store)
        part = folder / "store.partial"
        shutil.rmtree(part, ignore_errors=True)
        try:
            shutil.copytree(world_store, part)
        except (OSError, shutil.Error) as exc:
            raise SystemExit(f"copying the world's store into {folder}: {exc}") from None
        part.rename(store)
    config = folder / "config.toml"
    config.write_text(arm_config(store, arm, budget, canvas, seed))
    env = {**os.environ, "OMP_NUM_THREADS": str(threads), "MKL_NUM_THREADS": str(threads)}
    cmd = [sys.executable, "-m", "dsttrain.cli", "run", str(config), "--out",
           str(folder / "run"), "-q"]
    t0 = time.perf_counter()
    with open(folder / "run.log", "a") as log:
        proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=env)
        _, status, usage = os.wait4(proc.pid, 0)
    rc = os.waitstatus_to_exitcode(status)
    if rc != 0:
        raise SystemExit(f"{' '.join(cmd)}: exit {rc} (log: {folder / 'run.log'})")
    rec = {"arm": arm, "seed": seed, "seconds": time.perf_counter() - t0,
           "cpu_seconds": usage.ru_utime + usage.ru_stime}
    done.write_text(json.dumps(rec, indent=2) + "\n")
    return rec


def _finite(x: Any) -> Any:
    """``x`` with every NaN float None (results.json stays strict JSON)."""
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, dict):
        return {k: _finite(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_finite(v) for v in x]
    return x


def _load(path: Path) -> Any:
    return json.loads(path.read_text()) if path.is_file() else None


def untrained_abs_rel_norm(store: Path, canvas: tuple[int, int], seed: int) -> float:
    """Median-scaled AbsRel (cap 80 m) of a randomly initialised depth network (the
    trainings' architecture, ``torch.manual_seed(seed)``) on the target's test split (the
    native target is rendered at the canvas size: what ``target_on_target`` holds)."""
    import torch

    from dstdata.store import open_store
    from dsttrain.metrics import evaluate_depth
    from dsttrain.nets import DepthNet
    from dsttrain.predict import predict_images
    from dsttrain.store_eval import DomainImages, select_frames

    torch.manual_seed(seed)
    net = DepthNet().eval()  # the [train] default encoder, as the runs
    dom = open_store(store).domain("target")
    idx = select_frames(dom, "test")
    images = np.stack([np.asarray(dom.read("image", i)) for i in idx])
    preds = predict_images(net, images, (canvas[1], canvas[0]), device=torch.device("cpu"))
    return float(evaluate_depth(list(preds), DomainImages(dom, idx, "gt"), median_scaling=True,
                                cap=80.0).abs_rel)


def mask_scores(folder: Path) -> dict[str, Any]:
    """Per vehicle sighting, the run's motion masks against the world's moving flags on each
    adjusted domain (:func:`experiment_masks_e2e.score`)."""
    from experiment_masks_e2e import score

    from dstdata.store import open_store

    store = open_store(folder / "store")
    out = {}
    for name in store.domains:
        if "_on_" not in name:
            continue
        dom = store.domain(name)
        out[name] = score(dom, f"masks/{TAG}.motion", f"pred/{TAG}.self", f"pred/{TAG}.sup",
                          min_vehicle_px=20)
    return out


def collect(folder: Path, arm: str) -> dict[str, Any]:
    """What one finished arm's run recorded (evaluate's rows, Tables 1 and 3) and the mask
    scores."""
    run = folder / "run"
    rec: dict[str, Any] = {"metrics": _load(run / "evaluate" / "metrics.json"),
                           "run_dir": str(run)}
    if arm == "fov+tables":
        rec["table1"] = _load(run / "tables" / "table1.json")
        rec["table3"] = _load(run / "tables" / "table3.json")
    rec["masks"] = mask_scores(folder)
    return rec


# ----------------------------------------------------------------------------- the tables


def mean_std(values: list[float | None]) -> dict[str, Any]:
    """Mean, sample std (ddof 1; None under 2 values) and n of the finite ``values``."""
    v = [float(x) for x in values if x is not None and math.isfinite(float(x))]
    if not v:
        return {"mean": None, "std": None, "n": 0, "values": values}
    return {"mean": float(np.mean(v)), "std": float(np.std(v, ddof=1)) if len(v) > 1 else None,
            "n": len(v), "values": values}


def fmt(cell: dict[str, Any] | None, spec: str = ".3f") -> str:
    if cell is None or cell["mean"] is None:
        return "–"
    s = format(cell["mean"], spec)
    return s if cell["std"] is None else f"{s} ± {format(cell['std'], spec)}"


def _md(head: list[str], rows: list[list[str]]) -> str:
    return "\n".join(["| " + " | ".join(head) + " |", "|" + "---|" * len(head),
                      *("| " + " | ".join(r) + " |" for r in rows)]) + "\n"


def _get(d: Any, *keys: str) -> Any:
    for k in keys:
        if d is None:
            return None
        d = d.get(k)
    return d


def aggregate(runs: dict[str, dict[str, dict[int, Any]]],
              untrained: dict[str, dict[int, float]],
              cues: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """Every table's cells (mean ± std over seeds) from the runs
    (``runs[variant][arm][seed]``)."""
    tables: dict[str, Any] = {"table1": [], "transfer": [], "table3": [], "masks": [],
                              "per_seed": []}
    for variant, arms in runs.items():
        for arm, seeds in arms.items():
            recs = [seeds[s] for s in sorted(seeds)]
            m = [r["metrics"] for r in recs]
            for seed, x in zip(sorted(seeds), m, strict=True):
                t, o = x.get("transfer") or {}, x.get("oracle") or {}
                norm = t.get("AbsRel_norm")
                tables["per_seed"].append({
                    "variant": variant, "arm": arm, "seed": seed, "AbsRel": t.get("AbsRel"),
                    "AbsRel_norm": norm, "G_over_oracle": (t["G_dscale"] / o["G_dscale"]
                                                           if o.get("G_dscale") else None),
                    "untrained_AbsRel_norm": untrained[variant].get(seed),
                    "learned": norm is not None
                    and norm < LEARNED * untrained[variant].get(seed, 0.0)})
            g = [_get(x, "transfer", "G_dscale") for x in m]
            go = [_get(x, "oracle", "G_dscale") for x in m]
            ratio = [a / b if a and b else None for a, b in zip(g, go, strict=True)]
            method = "fov" if arm.startswith("fov") else arm
            tables["transfer"].append({
                "variant": variant, "arm": arm, "seeds": sorted(seeds),
                "road_cue_ratio": cues[variant][method]["ratio"],
                "G": mean_std(g), "oracle_G": mean_std(go), "G_over_oracle": mean_std(ratio),
                "abs_log_G_over_oracle": mean_std([abs(math.log(x)) if x else None
                                                   for x in ratio]),
                "AbsRel": mean_std([_get(x, "transfer", "AbsRel") for x in m]),
                "AbsRel_norm": mean_std([_get(x, "transfer", "AbsRel_norm") for x in m]),
                "scale_ratio": mean_std([_get(x, "transfer", "scale_ratio") for x in m]),
                "oracle_AbsRel": mean_std([_get(x, "oracle", "AbsRel") for x in m])})
            if arm == "fov+tables":
                rows = [_get(r, "table1", "rows") or [{}] for r in recs]
                t1 = [x[0] for x in rows]
                tables["table1"].append({
                    "variant": variant, "seeds": sorted(seeds),
                    "untrained_AbsRel_norm": mean_std(list(untrained[variant].values())),
                    "dst_AbsRel": mean_std([_get(x, "dst", "AbsRel") for x in t1]),
                    "dst_AbsRel_norm": mean_std([_get(x, "dst", "AbsRel_norm") for x in t1]),
                    "dst_scale_ratio": mean_std([_get(x, "dst", "scale_ratio") for x in t1]),
                    "full_sup_AbsRel": mean_std([_get(x, "full_sup", "AbsRel") for x in t1]),
                    "self_sup_AbsRel_norm": mean_std([_get(x, "self_sup", "AbsRel_norm")
                                                      for x in t1]),
                    "t2t_AbsRel": mean_std([_get(x, "t2t", "AbsRel") for x in t1])})
                t3 = [_get(r, "table3", "rows") or [{}, {}] for r in recs]
                for col in ("separate", "separate_fov", "joint"):
                    gt = [_get(x[0], col, "G_dscale") for x in t3]
                    gs = [_get(x[1], col, "G_dscale") for x in t3]
                    tables["table3"].append({
                        "variant": variant, "training": col, "seeds": sorted(seeds),
                        "G_target": mean_std(gt), "G_source": mean_std(gs),
                        "source_over_target": mean_std(
                            [a / b if a and b else None for a, b in zip(gs, gt, strict=True)])})
            if arm in ("fov", "fov+tables", "fov-nomasks"):
                row: dict[str, Any] = {"variant": variant, "arm": arm, "seeds": sorted(seeds),
                                       "masked": arm != "fov-nomasks"}
                for role in ("target", "source"):
                    sc = [next((v for k, v in r["masks"].items()
                                if k.startswith(f"{role}_on_")), None) for r in recs]
                    for key in ("precision", "recall", "recall_judged", "flagged", "moving",
                                "judged_moving", "static_flagged", "iou"):
                        row[f"{role}_{key}"] = mean_std([_get(s, key) for s in sc])
                row["AbsRel"] = mean_std([_get(x, "transfer", "AbsRel") for x in m])
                row["AbsRel_norm"] = mean_std([_get(x, "transfer", "AbsRel_norm") for x in m])
                row["G_over_oracle"] = mean_std(ratio)
                tables["masks"].append(row)
    return tables


def markdown(tables: dict[str, Any]) -> str:
    """The four tables as Markdown (mean ± std over the seeds, n in the seeds column)."""
    parts = ["### Table 1 analogue (target test split)\n",
             _md(["variant", "seeds", "untrained ↓AbsRel_norm", "DST ↓AbsRel",
                  "DST ↓AbsRel_norm", "DST scale_ratio", "Full-sup. ↓AbsRel",
                  "Self-sup. ↓AbsRel_norm", "Target-to-Target DST ↓AbsRel"],
                 [[r["variant"], str(len(r["seeds"])), fmt(r["untrained_AbsRel_norm"]),
                   fmt(r["dst_AbsRel"]), fmt(r["dst_AbsRel_norm"]), fmt(r["dst_scale_ratio"]),
                   fmt(r["full_sup_AbsRel"]), fmt(r["self_sup_AbsRel_norm"]),
                   fmt(r["t2t_AbsRel"])] for r in tables["table1"]]),
             "\n### One G for both domains: the method and ablations A (naive-crop), "
             "B (naive-resize)\n",
             _md(["variant", "arm", "seeds", "road cue fy·h ratio", "G (source test)",
                  "oracle G (target test)", "G / oracle", "↓abs ln(G / oracle)",
                  "target ↓AbsRel", "target ↓AbsRel_norm", "target scale_ratio"],
                 [[r["variant"], r["arm"], str(len(r["seeds"])), f"{r['road_cue_ratio']:.3f}",
                   fmt(r["G"], ".2f"), fmt(r["oracle_G"], ".2f"), fmt(r["G_over_oracle"]),
                   fmt(r["abs_log_G_over_oracle"]),
                   fmt(r["AbsRel"]), fmt(r["AbsRel_norm"]), fmt(r["scale_ratio"])]
                  for r in tables["transfer"]]),
             "\n### Table 3 analogue: G_dscale on each domain's test split\n",
             _md(["variant", "training", "seeds", "G target (T)", "G source (S)",
                  "S / T"],
                 [[r["variant"], r["training"], str(len(r["seeds"])), fmt(r["G_target"], ".2f"),
                   fmt(r["G_source"], ".2f"), fmt(r["source_over_target"])]
                  for r in tables["table3"]]),
             "\n### Local-motion masks: per vehicle sighting, and the target with / without\n",
             _md(["variant", "arm", "seeds", "masked", "target precision", "target recall",
                  "target recall ≥ 20 px", "source precision", "source recall",
                  "source recall ≥ 20 px", "target ↓AbsRel", "target ↓AbsRel_norm",
                  "G / oracle"],
                 [[r["variant"], r["arm"], str(len(r["seeds"])), "yes" if r["masked"] else "no",
                   fmt(r["target_precision"], ".2f"), fmt(r["target_recall"], ".2f"),
                   fmt(r["target_recall_judged"], ".2f"),
                   fmt(r["source_precision"], ".2f"), fmt(r["source_recall"], ".2f"),
                   fmt(r["source_recall_judged"], ".2f"),
                   fmt(r["AbsRel"]), fmt(r["AbsRel_norm"]), fmt(r["G_over_oracle"])]
                  for r in tables["masks"]])]
    parts += ["\n### Per seed: the target test split (did the method's network learn?)\n",
              _md(["variant", "arm", "seed", "untrained ↓AbsRel_norm", "↓AbsRel_norm",
                   "learned", "G / oracle", "↓AbsRel"],
                  [[r["variant"], r["arm"], str(r["seed"]),
                    _num(r["untrained_AbsRel_norm"]), _num(r["AbsRel_norm"]),
                    "yes" if r["learned"] else "no", _num(r["G_over_oracle"]),
                    _num(r["AbsRel"])] for r in tables["per_seed"]])]
    return "".join(parts)


def _num(x: float | None, spec: str = ".3f") -> str:
    return "–" if x is None else format(x, spec)


# ----------------------------------------------------------------------------- main


def parse_plan(text: str) -> dict[str, list[str]]:
    """``"variant=arm,arm;variant=arm"`` → ``{variant: [arms]}`` (both checked)."""
    plan: dict[str, list[str]] = {}
    for part in filter(None, (p.strip() for p in text.split(";"))):
        variant, _, arms = part.partition("=")
        get_variant(variant.strip())
        plan[variant.strip()] = [a.strip() for a in arms.split(",") if a.strip()]
        for a in plan[variant.strip()]:
            if a not in ARMS:
                raise SystemExit(f"--plan: unknown arm {a!r}; expected one of {ARMS}")
    return plan


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--out", required=True, type=Path, help="the experiment's folder")
    p.add_argument("--quick", action="store_true",
                   help="the small budget: the tables' shape in minutes, not their numbers")
    p.add_argument("--resume", action="store_true",
                   help="keep what --out holds: read finished arms back, resume the others")
    p.add_argument("--seeds", default="0,1,2", help="training seeds (default 0,1,2)")
    p.add_argument("--plan", default=DEFAULT_PLAN,
                   help=f"variant=arm,…;variant=arm,… (default {DEFAULT_PLAN!r})")
    p.add_argument("--jobs", type=int, default=2,
                   help="arms run at once, each on --threads threads (default 2)")
    p.add_argument("--threads", type=int, default=1, help="threads per arm (default 1)")
    args = p.parse_args()
    sys.path.insert(0, str(Path(__file__).resolve().parent))  # experiment_masks_e2e
    budget = BUDGETS["quick" if args.quick else "full"]
    seeds = [int(s) for s in args.seeds.split(",")]
    plan = parse_plan(args.plan)
    stamp = {"quick": args.quick, "budget": asdict(budget), "sequences": SEQUENCES}
    if args.out.exists() and any(args.out.iterdir()):
        old = _load(args.out / "experiment.json")
        if not args.resume:
            raise SystemExit(f"--out {args.out} is not empty: pass --resume to keep it, or "
                             "another folder")
        if old is not None and old != stamp:
            raise SystemExit(f"--out {args.out} holds another budget {old}; use another "
                             "folder")
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "experiment.json").write_text(json.dumps(stamp, indent=2) + "\n")
    t0, c0 = time.perf_counter(), time.process_time()
    worlds, cues, untrained = {}, {}, {}
    for variant in plan:
        v = get_variant(variant)
        worlds[variant] = write_demo_store(args.out / variant / "world", frames=budget.frames,
                                           variant=variant)
        cues[variant] = {m: road_cue_ratio(v, m) for m in ("fov", "naive-crop", "naive-resize")}
        untrained[variant] = {s: untrained_abs_rel_norm(worlds[variant], v.canvas, s)
                              for s in seeds}
        print(f"world {variant}: ready; untrained AbsRel_norm {untrained[variant]}", flush=True)
    work = [(variant, arm, seed) for seed in seeds for variant, arms in plan.items()
            for arm in arms]
    runs: dict[str, dict[str, dict[int, Any]]] = {v: {a: {} for a in arms}
                                                  for v, arms in plan.items()}

    failed: list[str] = []

    def one(job: tuple[str, str, int]) -> None:
        variant, arm, seed = job
        folder = args.out / variant / arm / f"seed{seed}"
        folder.mkdir(parents=True, exist_ok=True)
        try:
            rec = run_arm(worlds[variant], folder, arm, budget, get_variant(variant).canvas,
                          seed, args.threads)
        except SystemExit as exc:  # the others go on; the tables leave this seed out
            failed.append(f"{variant} {arm} seed {seed}: {exc}")
            print(f"FAILED {failed[-1]}", flush=True)
            return
        try:
            runs[variant][arm][seed] = {**rec, **collect(folder, arm)}
        except Exception as exc:  # a scoring bug: say it now, not after every other arm
            failed.append(f"{variant} {arm} seed {seed}: scoring: {exc!r}")
            print(f"FAILED {failed[-1]}", flush=True)
            return
        print(f"{variant} {arm} seed {seed}: {rec['seconds']:.0f} s wall, "
              f"{rec['cpu_seconds']:.0f} s CPU", flush=True)

    with ThreadPoolExecutor(max_workers=max(1, args.jobs)) as pool:
        for f in [pool.submit(one, job) for job in work]:
            f.result()
    tables = aggregate(runs, untrained, cues)
    wall = time.perf_counter() - t0
    cpu = time.process_time() - c0 + sum(r["cpu_seconds"] for a in runs.values()
                                         for s in a.values() for r in s.values())
    results = {"budget": asdict(budget), "quick": args.quick, "seeds": seeds, "plan": plan,
               "jobs": args.jobs, "threads": args.threads,
               "variants": {v: {"description": get_variant(v).description,
                                "canvas": list(get_variant(v).canvas), "road_cue": cues[v],
                                "untrained_AbsRel_norm": {str(s): x for s, x in
                                                          untrained[v].items()}}
                         for v in plan},
               "wall_seconds": wall, "cpu_seconds": cpu,
               "runs": {v: {a: {str(s): r for s, r in sorted(x.items())} for a, x in arms.items()}
                        for v, arms in runs.items()},
               "failed": failed, "tables": tables}
    (args.out / "results.json").write_text(json.dumps(_finite(results), indent=2,
                                                      allow_nan=False) + "\n")
    text = markdown(tables)
    (args.out / "tables.md").write_text(text)
    print(text)
    print(f"{wall:.0f} s wall, {cpu:.0f} s CPU (this process and its runs; a resumed arm's "
          "earlier part not counted)")
    if failed:
        raise SystemExit(f"{len(failed)} run(s) failed (left out of the tables): " +
                         "; ".join(failed))


if __name__ == "__main__":
    main()
