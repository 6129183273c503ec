"""Does training learn? Self-supervised and supervised runs on the synthetic world.

    python bench/experiment_train_synth.py [--frames 24] [--steps 300] [--sup-steps 200]
        [--size 64x96] [--batch 4] [--pose-encoder mobilenetv2] [--out DIR]

Builds a two-domain store the way the paper's pipeline does, on one small canvas: a
KITTI-like drive (414×125, the source) FOV-adjusted onto the DDAD-like front camera's canvas
(320×192, the target), and the DDAD-like drive adjusted onto the same canvas.  Each domain has
two sequences: ``seq00`` is split ``train``, ``seq01`` split ``val``.  Then, in one run:

1. the untrained network (same seed and initial weights as the runs) is evaluated;
2. ``mode=self`` (depth + pose, Monodepth2 loss) trains ``--steps`` steps on the mixed
   ``train`` frames of both domains;
3. ``mode=sup`` (depth on GT, L1 on ``80·sigmoid``) trains ``--sup-steps`` steps on the same;

and prints, on the target domain's ``val`` frames: the photometric loss (no augmentation,
eval mode) before and after self-supervised training, the mean logged loss over the first and
last 10 % of steps, and median-scaled AbsRel (``dsttrain.metrics.evaluate_depth``,
``median_scaling=True``, cap 80 m) of the untrained, self-supervised and supervised nets
(plain AbsRel for the metric sup run too).  The self run's predictions are also written with
``dsttrain predict`` and the store validated.

Budget: the defaults are sized for ≤ 15 min on 2 quiet CPU cores (64×96, batch 4, MobileNetV2
pose encoder: about 1 s per self-supervised step when the cores are shared 4 ways); larger
``--size`` or ``--pose-encoder resnet18`` cost proportionally more.  The figures are for the
record in the issue note, not a benchmark.
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from dstdata.adjust import adjust_domain, canvas_from_domain
from dstdata.store import create_store, open_store, spec_for_frames, write_frames
from dstdata.synth import SynthConfig, record
from dstdata.synth.frames import recording_frames
from dstdata.validate import validate_store
from dsttrain.data import TripletDataset
from dsttrain.metrics import evaluate_depth
from dsttrain.predict import load_depth_net, predict, predict_images
from dsttrain.train import build_model, read_log, train
from dsttrain.train.config import TrainConfig, parse_size

CANVAS = (320, 192)  # W×H of the DDAD-like target canvas


def build_store(root: Path, frames: int) -> str:
    """The two-domain store under ``root/store`` (reused when a previous run built it)."""
    if (root / "store" / "dst.json").is_file():
        store = open_store(root / "store")
        if {"kitti_on_ddad", "ddad_on_ddad"} <= set(store.domains):
            return store.url
    store = create_store(root / "store", overwrite=True)
    for fmt, size, camera, seed in (("kitti", (414, 125), "image_02", 0),
                                    ("ddad", CANVAS, "CAMERA_01", 1)):
        recs = record(fmt, SynthConfig(frames=frames, sequences=2, seed=seed, size=size))
        out = []
        for rec, split in zip(recs, ("train", "val"), strict=True):
            out += recording_frames([rec], camera=camera, dataset=fmt, split=split,
                                    max_depth_m=80.0)
        write_frames(store, fmt, out, spec=spec_for_frames(out, shard_frames=8))
    canvas = canvas_from_domain(store.domain("ddad"), *CANVAS)
    adjust_domain(store, "kitti", "kitti_on_ddad", canvas, target="ddad")
    adjust_domain(store, "ddad", "ddad_on_ddad", canvas, target="ddad")
    return store.url


def val_frames(url: str, domain: str) -> list[int]:
    splits = open_store(url).domain(domain).frames.column("split").to_pylist()
    return [i for i, s in enumerate(splits) if s == "val"]


def abs_rel(net: torch.nn.Module, url: str, domain: str, size: tuple[int, int],
            max_depth: float | None, *, median: bool = True) -> float:
    dom = open_store(url).domain(domain)
    preds, gts = [], []
    for i in val_frames(url, domain):
        d = predict_images(net, dom.read("image", i)[None], size, device=torch.device("cpu"),
                           max_depth=max_depth)[0]
        valid = dom.read("valid", i) > 0
        gt = np.where(valid, dom.read("depth", i), 0.0)
        preds.append(np.maximum(d, 1e-6))
        gts.append(gt)
    return evaluate_depth(preds, gts, median_scaling=median, cap=80.0).abs_rel


def val_photometric(model: torch.nn.Module, url: str, domain: str,
                    size: tuple[int, int]) -> float:
    """Mean photometric term over the domain's val triplets (eval mode, no augmentation)."""
    ds = TripletDataset(open_store(url).domain(domain), split="val", size=size, augment=False,
                        gt=False)
    model.eval()
    values = []
    with torch.no_grad():
        for start in range(0, len(ds), 4):
            items = [ds[i] for i in range(start, min(start + 4, len(ds)))]
            batch = torch.utils.data.default_collate(items)
            values.append(float(model(batch)["photometric"]) * len(items))
    model.train()
    return sum(values) / len(ds)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--frames", type=int, default=24, help="frames per sequence")
    p.add_argument("--steps", type=int, default=300, help="self-supervised steps")
    p.add_argument("--sup-steps", type=int, default=200, help="supervised steps")
    p.add_argument("--size", default="64x96", help="training size HxW")
    p.add_argument("--batch", type=int, default=4)
    p.add_argument("--pose-encoder", default="mobilenetv2", choices=["mobilenetv2", "resnet18"])
    p.add_argument("--out", default=None, help="folder for the store and runs (default: temp)")
    args = p.parse_args()
    size = parse_size(args.size)
    root = Path(args.out or tempfile.mkdtemp(prefix="dst-train-synth-"))
    root.mkdir(parents=True, exist_ok=True)
    print(f"torch threads {torch.get_num_threads()}; output under {root}")

    t0 = time.perf_counter()
    url = build_store(root, args.frames)
    print(f"store: {time.perf_counter() - t0:.0f} s, domains kitti_on_ddad + ddad_on_ddad on "
          f"the {CANVAS[0]}x{CANVAS[1]} canvas, {args.frames} frames per sequence")
    target = "ddad_on_ddad"
    for name in ("run_self", "run_sup"):  # this script's own runs of an earlier invocation
        shutil.rmtree(root / name, ignore_errors=True)
    common = dict(store=url, domains=("kitti_on_ddad", target), split="train", size=size,
                  batch=args.batch, seed=0, pose_encoder=args.pose_encoder)

    self_cfg = TrainConfig(mode="self", out=str(root / "run_self"), steps=args.steps,
                           **common)  # type: ignore[arg-type]
    torch.manual_seed(self_cfg.seed)  # the runs' initial weights (train() seeds the same way)
    untrained = build_model(self_cfg)
    photo_before = val_photometric(untrained, url, target, size)
    untrained.depth.eval()
    rel_untrained = abs_rel(untrained.depth, url, target, size, None)

    t0 = time.perf_counter()
    train(self_cfg)
    t_self = time.perf_counter() - t0
    net_self, *_ = load_depth_net(self_cfg.out)
    trained = build_model(self_cfg)
    state = torch.load(Path(self_cfg.out) / "checkpoints" / "last.pt", weights_only=True)
    trained.depth.load_state_dict(state["models"]["depth"])
    assert trained.pose is not None
    trained.pose.load_state_dict(state["models"]["pose"])
    photo_after = val_photometric(trained, url, target, size)
    rel_self = abs_rel(net_self, url, target, size, None)
    rows = read_log(self_cfg.out)
    k = max(1, len(rows) // 10)
    first = float(np.mean([r["photometric"] for r in rows[:k]]))
    last = float(np.mean([r["photometric"] for r in rows[-k:]]))

    sup_cfg = TrainConfig(mode="sup", out=str(root / "run_sup"), steps=args.sup_steps,
                          **common)  # type: ignore[arg-type]
    t0 = time.perf_counter()
    train(sup_cfg)
    t_sup = time.perf_counter() - t0
    net_sup, *_ = load_depth_net(sup_cfg.out)
    rel_sup = abs_rel(net_sup, url, target, size, sup_cfg.max_depth)
    rel_sup_metric = abs_rel(net_sup, url, target, size, sup_cfg.max_depth, median=False)

    predict(self_cfg.out, url, target, "self", progress=False)
    findings = validate_store(url, deep=True)

    print(f"\nself-supervised, {args.steps} steps ({t_self:.0f} s, "
          f"{args.steps / t_self:.2f} steps/s, batch {args.batch} at {size[0]}x{size[1]}, "
          f"pose {args.pose_encoder}):")
    print(f"  photometric loss on {target} val: untrained {photo_before:.4f} → trained "
          f"{photo_after:.4f} ({photo_after / photo_before:.2f}x)")
    print(f"  logged training photometric, first {k} steps {first:.4f} → last {k} {last:.4f}")
    print(f"supervised, {args.sup_steps} steps ({t_sup:.0f} s)")
    print(f"median-scaled AbsRel on {target} val ({len(val_frames(url, target))} frames): "
          f"untrained {rel_untrained:.3f}, self {rel_self:.3f}, sup {rel_sup:.3f} "
          f"(sup without median scaling {rel_sup_metric:.3f})")
    print(f"dsttrain predict → pred/self; validate: {len(findings)} findings")


if __name__ == "__main__":
    main()
