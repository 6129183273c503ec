"""Does the self-supervised network learn at a budget?  One training, scored as it goes.

Builds (or reuses) a synthetic world variant's store — source and target in the vKITTI2
layout, the last sequence the ``test`` split, both adjusted onto the target's canvas — then
trains ``dsttrain train --mode self`` on the adjusted domains (mixed batches, as the recipe's
``train-self``; ``--domains target`` trains on the target alone) and scores the target's test
split with **per-image median scaling** (AbsRel_norm, cap 80 m) for the untrained network
(the same seed's initial weights) and for every checkpoint.  The photometric loss curve comes
from the run's ``log.csv``.  Appends one JSON line per probe to ``OUT/probes.jsonl`` and prints
a Markdown row; docs/experiments.md ("Budget") records the probes behind the experiment's
budget.

    python bench/budget_probe.py --out /tmp/probe --variant wide-narrow --steps 300 \
        [--size 128x64] [--canvas 128x64] [--batch 4] [--lr 5e-4] [--lr-drop-at 0.75] \
        [--frames 24] [--sequences 3] [--speed 8] [--pose-encoder mobilenetv2] [--seed 0] \
        [--domains mixed|target] [--every 50] [--threads 1] [--tag NAME]

Wall and CPU time (this process's, all threads) are measured around the training alone.
"""

from __future__ import annotations

import argparse
import csv
import hashlib
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np


def _world_key(args: argparse.Namespace) -> str:
    from dstdata.synth.variants import VARIANTS

    parts = [repr(VARIANTS[args.variant]), args.frames, args.sequences, args.canvas, args.speed,
             args.world_seed, args.moving, args.lead_gap]
    return hashlib.sha1(json.dumps([str(p) for p in parts]).encode()).hexdigest()[:10]


def build_store(args: argparse.Namespace) -> Path:
    """The variant's store under ``OUT/worlds/<key>`` (built once; a lock file marks it done)."""
    from dataclasses import replace

    from dstdata.adjust import adjust_domain, canvas_from_domain
    from dstdata.store import create_store, open_store
    from dstdata.synth import synthesize
    from dstdata.synth.variants import VARIANTS
    from dsttrain.demo import ingest_split_by_sequence

    root = args.out / "worlds" / _world_key(args)
    done = root / "DONE"
    if done.is_file():
        return root / "store"
    if root.exists():
        import shutil

        shutil.rmtree(root)
    root.mkdir(parents=True)
    v = VARIANTS[args.variant]
    over: dict[str, Any] = {"frames": args.frames, "sequences": args.sequences}
    if args.speed is not None:
        over["speed_mps"] = args.speed
    if args.moving is not None:
        over["moving"] = args.moving
    if args.lead_gap is not None:
        over["lead_gap_m"] = args.lead_gap if args.lead_gap > 0 else None
    store = create_store(root / "store")
    for name, cfg in (("source", v.source), ("target", v.target)):
        cfg = replace(cfg, seed=cfg.seed + 100 * args.world_seed, **over)
        synthesize("vkitti2", root / "raw" / name, cfg)
        ingest_split_by_sequence(store.url, root / "raw" / name, name)
    store = open_store(root / "store")
    w, h = args.canvas
    canvas = canvas_from_domain(store.domain("target"), w, h)
    for src in ("source", "target"):
        adjust_domain(store, src, f"{src}_adj", canvas, method="fov", target="target")
        store.reload()
    (root / "world.json").write_text(json.dumps({
        "variant": args.variant, "frames": args.frames, "sequences": args.sequences,
        "canvas": list(args.canvas), "overrides": over, "world_seed": args.world_seed,
        "canvas_K": canvas.to_dict()}, indent=2) + "\n")
    done.write_text("ok\n")
    return root / "store"


def abs_rel_norm(net: Any, store: Path, domain: str, size: tuple[int, int]) -> float:
    """Median-scaled AbsRel (cap 80 m) of ``net`` on the test split of ``domain``."""
    import torch

    from dstdata.store import open_store
    from dsttrain.metrics import evaluate_depth
    from dsttrain.predict import predict_images
    from dsttrain.store_eval import DomainImages, select_frames

    dom = open_store(store).domain(domain)
    idx = select_frames(dom, "test")
    images = np.stack([np.asarray(dom.read("image", i)) for i in idx])
    preds = predict_images(net.eval(), images, size, device=torch.device("cpu"))
    valid = [np.asarray(dom.read("valid", i)) > 0 for i in idx]
    preds = [np.where(v, p, 0.0) for p, v in zip(preds, valid, strict=True)]
    m = evaluate_depth(preds, DomainImages(dom, idx, "gt"), median_scaling=True, cap=80.0)
    return float(m.abs_rel)


def loss_curve(run: Path) -> list[float]:
    """Mean photometric loss over each tenth of the steps."""
    with open(run / "log.csv") as fh:
        rows = [float(r["photometric"]) for r in csv.DictReader(fh)]
    n = len(rows)
    return [float(np.mean(rows[k * n // 10:max(k * n // 10 + 1, (k + 1) * n // 10)]))
            for k in range(10)]


def main() -> None:
    from dstdata.cli_args import size_wxh32

    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--out", required=True, type=Path)
    p.add_argument("--variant", default="demo")
    p.add_argument("--frames", type=int, default=24)
    p.add_argument("--sequences", type=int, default=3)
    p.add_argument("--canvas", default=None, help="WxH (default: the variant's canvas)")
    p.add_argument("--size", default=None, help="network WxH, multiples of 32 (default: canvas)")
    p.add_argument("--speed", type=float, default=None, help="ego speed m/s (rig default 8)")
    p.add_argument("--moving", type=int, default=None)
    p.add_argument("--lead-gap", type=float, default=None)
    p.add_argument("--world-seed", type=int, default=0)
    p.add_argument("--steps", type=int, default=200)
    p.add_argument("--batch", type=int, default=4)
    p.add_argument("--lr", type=float, default=2e-4)
    p.add_argument("--lr-drop-at", type=float, default=None,
                   help="fraction of the steps after which lr drops 10× (epoch-rounded)")
    p.add_argument("--pose-encoder", default="mobilenetv2")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--domains", choices=["mixed", "target"], default="mixed")
    p.add_argument("--every", type=int, default=50, help="score a checkpoint every N steps")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--no-augment", action="store_true")
    p.add_argument("--tag", default=None)
    args = p.parse_args()
    from dstdata.synth.variants import get_variant

    if args.canvas is None:
        w, h = get_variant(args.variant).canvas
    else:
        w, h = (int(v) for v in args.canvas.lower().split("x"))
    args.canvas = (w, h)
    size = size_wxh32(args.size)[::-1] if args.size else (h, w)
    import torch

    torch.set_num_threads(args.threads)
    from dstdata.store import open_store
    from dsttrain.nets import DepthNet
    from dsttrain.predict import load_depth_net
    from dsttrain.train import TrainConfig, train

    args.out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    store = build_store(args)
    world_s = time.perf_counter() - t0
    domains = ("source_adj", "target_adj") if args.domains == "mixed" else ("target_adj",)
    tag = args.tag or f"{args.variant}-s{args.steps}-b{args.batch}-lr{args.lr:g}-{size[0]}x" \
                      f"{size[1]}-{args.domains}-seed{args.seed}"
    run = args.out / "runs" / tag
    torch.manual_seed(args.seed)
    untrained = abs_rel_norm(DepthNet("mobilenetv2"), store, "target_adj", size)
    dom = open_store(store).domain("source_adj")
    n_train = sum(s == "train" for s in dom.frames.column("split").to_pylist())
    steps_per_epoch = max(1, (n_train * len(domains)) // args.batch)
    drop = (10**6 if args.lr_drop_at is None
            else max(1, round(args.lr_drop_at * args.steps / steps_per_epoch)))
    cfg = TrainConfig(store=str(store), domains=domains, mode="self", out=str(run),
                      split="train", steps=args.steps, size=size, batch=args.batch, lr=args.lr,
                      lr_drop_epoch=drop, pose_encoder=args.pose_encoder, seed=args.seed,
                      checkpoint_every=args.every, augment=not args.no_augment)
    if run.exists():
        import shutil

        shutil.rmtree(run)
    c0, t1 = time.process_time(), time.perf_counter()
    train(cfg, progress=False)
    wall, cpu = time.perf_counter() - t1, time.process_time() - c0
    curve: dict[int, float] = {}
    for ck in sorted((run / "checkpoints").glob("step_*.pt")):
        step = int(ck.stem.split("_")[1])
        net, *_ = load_depth_net(run, str(ck))
        curve[step] = abs_rel_norm(net, store, "target_adj", size)
    net, *_ = load_depth_net(run, "last")
    trained = abs_rel_norm(net, store, "target_adj", size)
    src_trained = abs_rel_norm(net, store, "source_adj", size)
    row = {"tag": tag, "variant": args.variant, "frames": args.frames,
           "sequences": args.sequences, "canvas": list(args.canvas), "size": list(size),
           "speed": args.speed, "moving": args.moving, "lead_gap": args.lead_gap,
           "steps": args.steps, "batch": args.batch, "lr": args.lr, "lr_drop_epoch": drop,
           "pose_encoder": args.pose_encoder, "seed": args.seed, "domains": args.domains,
           "augment": not args.no_augment, "threads": args.threads,
           "world_s": round(world_s, 1), "train_wall_s": round(wall, 1),
           "train_cpu_s": round(cpu, 1), "s_per_step": round(wall / args.steps, 3),
           "untrained_absrel_norm": round(untrained, 4), "trained_absrel_norm": round(trained, 4),
           "source_trained_absrel_norm": round(src_trained, 4),
           "curve": {k: round(v, 4) for k, v in curve.items()},
           "photometric_tenths": [round(x, 4) for x in loss_curve(run)],
           "load": os.getloadavg()[0], "argv": sys.argv[1:]}
    with open(args.out / "probes.jsonl", "a") as fh:
        fh.write(json.dumps(row) + "\n")
    print(f"| {tag} | {untrained:.3f} | {trained:.3f} | {wall:.0f} | {cpu:.0f} | "
          f"{row['photometric_tenths'][0]:.4f} → {row['photometric_tenths'][-1]:.4f} |")
    print(json.dumps(row["curve"]))


if __name__ == "__main__":
    main()
