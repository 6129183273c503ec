"""Local-motion masks end to end: networks trained by ``dsttrain train`` on the synthetic world.

    python bench/experiment_masks_e2e.py [--frames 40] [--seed 5] [--size 320x96]
        [--self-steps 180] [--sup-steps 120] [--batch 2] [--pose-encoder mobilenetv2]
        [--out DIR]

Every stage is the project's own CLI, run as a subprocess (each command is printed):

1. ``dstdata synth --format vkitti2`` writes one drive of the synthetic world in the vKITTI2
   layout (dense depth, exact semantic/instance, ``bbox.txt`` with ``isMoving``); seed 5 has
   cars in the oncoming lanes at ~13.4 m/s and one lane moving with the ego (~12.8 m/s vs the
   ego's 8 m/s), see ``tests/test_masks_cli.py``;
2. ``dstdata ingest vkitti2`` (the reader fills the domain's ``motion`` array from
   ``isMoving``);
3. ``dsttrain train --mode self`` and ``--mode sup`` on all frames of the domain, with the
   budget given here; ``dsttrain predict`` into ``pred/self`` and ``pred/sup``;
4. ``dstdata segment --from-labels`` (``seg/semantic``, ``seg/instance`` = the exact labels);
5. ``dstdata masks`` with the default relative criterion (C = 1.5, R = 10, min 20 vehicle px)
   in three settings:

   * ``networks``: ``--unsup pred/self --sup pred/sup`` (the paper's setting);
   * ``oracle-sup``: ``--unsup pred/self --sup depth`` (d_sup = the world's GT depth): what
     the self-supervised network alone allows;
   * ``oracle-both``: ``--unsup pred/ideal --sup depth``, where ``pred/ideal`` is the GT depth
     with every moving vehicle at its static-scene depth (``dstdata.motion.static_scene_depth``
     with ``apparent_depth_factor`` from the world's speeds, imported with ``dstdata layers
     import``): what the segmentation and mask logic allow with perfect networks.

Scored against the domain's own ``motion`` array and instance ids, over all frames: per
vehicle instance sighting (frame, instance), precision and recall of the flagged instances
against the moving ones (also recall over the moving sightings big enough to be judged,
≥ ``min_vehicle_px`` evaluated pixels), the static sightings flagged, and pixel IoU of
``masks/…`` with ``motion`` (summed over frames).  Also the depth quality of the two
networks (AbsRel vs GT, median-scaled for ``self``; ``sup`` both ways).

Budget: the defaults took 26.5 min on the dev machine's 2 cores under a load average of ~14
(self-supervised steps ~6.8 s at batch 2, supervised ~2.1 s); the networks are therefore
far from converged.  The figures (``docs/experiments.md``) are a record for the issue
note, not a benchmark.
"""

from __future__ import annotations

import argparse
import shlex
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from dstdata.motion import VEHICLE_TRAINIDS, MaskParams, apparent_depth_factor, static_scene_depth
from dstdata.store import Domain, open_store
from dstdata.synth.world import World
from dstdata.synth.writers import vkitti2 as vk_writer
from dsttrain.metrics import evaluate_depth

DOMAIN = "vk"


def run(tool: str, *argv: str, log: list[str]) -> None:
    """Run ``dstdata``/``dsttrain`` ``argv`` as a subprocess; stop the experiment if it fails."""
    cmd = [sys.executable, "-m", f"{tool}.cli", *argv]
    shown = " ".join([tool, *(shlex.quote(a) for a in argv)])
    log.append(shown)
    print(f"\n$ {shown}", flush=True)
    t0 = time.perf_counter()
    rc = subprocess.run(cmd, check=False).returncode
    print(f"  ({time.perf_counter() - t0:.0f} s, exit {rc})", flush=True)
    if rc != 0:
        raise SystemExit(f"{shown}: exit status {rc}")


def ideal_unsup(root: Path, domain: Domain, seed: int, out: Path) -> int:
    """``pred/ideal`` as an npz keyed by frame_key: GT depth, every moving vehicle at its
    static-scene depth (the world's x velocity = along the camera's optical axis, the rig's
    ego speed).  Returns the number of moving tracks."""
    rows = (root / "Scene01" / "clone" / "info.txt").read_text().splitlines()[1:]
    track_to_world = {int(r.split()[0]): int(r.split()[2][len("Synthetic"):]) for r in rows}
    vx = {b.instance: b.velocity[0] for b in World.generate(seed * 1000).boxes if b.instance}
    ego = vk_writer.rig().speed_mps
    factors = {t + 1: apparent_depth_factor(ego, vx[w])  # store instance id = trackID + 1
               for t, w in track_to_world.items() if vx.get(w, 0.0) != 0.0}
    keys = domain.frames.column("frame_key").to_pylist()
    planes = {}
    for i, key in enumerate(keys):
        depth = domain.read("depth", i).astype(np.float32)
        planes[str(key)] = static_scene_depth(depth, domain.read("instance", i), factors
                                              ).astype(np.float32)
    np.savez(out, **planes)  # type: ignore[arg-type]
    return len(factors)


def score(domain: Domain, mask_layer: str, unsup: str, sup: str,
          min_vehicle_px: int) -> dict[str, Any]:
    """Per-sighting precision/recall of ``mask_layer``'s flagged instances against the domain's
    ``motion`` array; pixel IoU of the mask with ``motion``."""
    rep = domain.layer_sidecar(mask_layer)["report"]
    tp = fp = fn = fn_judged = moving_n = judged_moving = static_n = 0
    inter = union = 0
    for i in range(len(domain)):
        inst = domain.read("seg/instance", i)
        sem = domain.read("seg/semantic", i)
        motion = domain.read("motion", i) > 0
        evaluated = (domain.read(unsup, i) > 0) & (domain.read(sup, i) > 0)
        flagged = {int(v) for v in rep["flagged_ids"][i]}
        moving, judged = set(), set()
        for v in np.unique(inst):
            if v == 0:
                continue
            px = inst == v
            if np.mean(np.isin(sem[px], VEHICLE_TRAINIDS)) <= 0.5:
                continue
            if np.mean(motion[px]) > 0.5:
                moving.add(int(v))
                if int(np.count_nonzero(px & evaluated)) >= min_vehicle_px:
                    judged.add(int(v))
            else:
                static_n += 1
        tp += len(flagged & moving)
        fp += len(flagged - moving)
        fn += len(moving - flagged)
        fn_judged += len(judged - flagged)
        moving_n += len(moving)
        judged_moving += len(judged)
        m = domain.read(mask_layer, i) > 0
        inter += int(np.count_nonzero(m & motion))
        union += int(np.count_nonzero(m | motion))
    return {
        "flagged": tp + fp, "tp": tp, "fp": fp, "moving": moving_n, "static": static_n,
        "precision": tp / (tp + fp) if tp + fp else float("nan"),
        "recall": tp / moving_n if moving_n else float("nan"),
        "judged_moving": judged_moving,
        "recall_judged": ((judged_moving - fn_judged) / judged_moving
                          if judged_moving else float("nan")),
        "static_flagged": fp,
        "iou": inter / union if union else float("nan"),
        "no_road": rep["no_road_count"],
    }


def abs_rel(domain: Domain, layer: str, *, median: bool) -> float:
    preds = [np.maximum(domain.read(layer, i).astype(np.float32), 1e-6)
             for i in range(len(domain))]
    gts = [domain.read("depth", i) for i in range(len(domain))]
    return evaluate_depth(preds, gts, median_scaling=median, cap=80.0).abs_rel


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--frames", type=int, default=40, help="frames of the drive")
    p.add_argument("--seed", type=int, default=5, help="world seed (5: moving cars in view)")
    p.add_argument("--size", default="320x96", help="canvas and training size WxH")
    p.add_argument("--self-steps", type=int, default=180)
    p.add_argument("--sup-steps", type=int, default=120)
    p.add_argument("--batch", type=int, default=2)
    p.add_argument("--pose-encoder", default="mobilenetv2", choices=["mobilenetv2", "resnet18"])
    p.add_argument("--out", default=None, help="folder for everything (default: temp)")
    args = p.parse_args()
    w, h = (int(v) for v in args.size.split("x"))
    root = Path(args.out or tempfile.mkdtemp(prefix="dst-masks-e2e-"))
    root.mkdir(parents=True, exist_ok=True)
    for sub in ("vk", "store", "run_self", "run_sup"):
        if (root / sub).exists():
            raise SystemExit(f"{root / sub} exists: pass an empty --out")
    store = str(root / "store")
    mp = MaskParams()
    print(f"budget: {args.frames} frames at {w}x{h} (canvas = training size), self "
          f"{args.self_steps} steps, sup {args.sup_steps} steps, batch {args.batch}, pose "
          f"{args.pose_encoder}; masks C={mp.C:g} R={mp.R:g} {mp.criterion} min_vehicle_px="
          f"{mp.min_vehicle_px}; output under {root}")
    log: list[str] = []
    t_start = time.perf_counter()
    timings: dict[str, float] = {}

    def stage(name: str, tool: str, *argv: str) -> None:
        t0 = time.perf_counter()
        run(tool, *argv, log=log)
        timings[name] = timings.get(name, 0.0) + time.perf_counter() - t0

    stage("synth", "dstdata", "synth", "--format", "vkitti2", "--out", str(root / "vk"),
          "--frames", str(args.frames), "--seed", str(args.seed), "--size", f"{w}x{h}")
    stage("ingest", "dstdata", "ingest", "vkitti2", str(root / "vk"), store,
          "--domain", DOMAIN)
    for mode, steps in (("self", args.self_steps), ("sup", args.sup_steps)):
        stage(f"train {mode}", "dsttrain", "train", store, "--domains", DOMAIN, "--mode", mode,
              "--out", str(root / f"run_{mode}"), "--steps", str(steps), "--size", f"{w}x{h}",
              "--batch", str(args.batch), "--pose-encoder", args.pose_encoder, "--seed", "0",
              "--no-progress")
        stage("predict", "dsttrain", "predict", str(root / f"run_{mode}"), store, "--domain",
              DOMAIN, "--into", mode)
    stage("segment", "dstdata", "segment", store, "--domain", DOMAIN, "--from-labels")
    domain = open_store(store).domain(DOMAIN)
    n_moving_tracks = ideal_unsup(root / "vk", domain, args.seed, root / "ideal.npz")
    stage("import", "dstdata", "layers", "import", store, "--domain", DOMAIN, "--into",
          "pred/ideal", "--from", str(root / "ideal.npz"))
    settings = {  # name: (unsup, sup, mask layer)
        "networks": ("pred/self", "pred/sup", "masks/motion"),
        "oracle-sup": ("pred/self", "depth", "masks/oracle_sup"),
        "oracle-both": ("pred/ideal", "depth", "masks/oracle_both"),
    }
    for unsup, sup, out in settings.values():
        stage("masks", "dstdata", "masks", store, "--domain", DOMAIN, "--unsup", unsup,
              "--sup", sup, "--into", out)

    domain = open_store(store).domain(DOMAIN)
    results = {name: score(domain, out, unsup, sup, mp.min_vehicle_px)
               for name, (unsup, sup, out) in settings.items()}
    quality = {
        "self (median-scaled)": abs_rel(domain, "pred/self", median=True),
        "sup (median-scaled)": abs_rel(domain, "pred/sup", median=True),
        "sup (metric)": abs_rel(domain, "pred/sup", median=False),
    }
    total = time.perf_counter() - t_start

    print(f"\n{len(domain)} frames, {n_moving_tracks} moving tracks in the world; "
          f"{results['networks']['moving']} moving and {results['networks']['static']} static "
          f"vehicle sightings (frame, instance), {results['networks']['judged_moving']} moving "
          f"ones with ≥ {mp.min_vehicle_px} px")
    head = (f"{'setting':<12} {'unsup':<11} {'sup':<9} {'flagged':>7} {'TP':>4} {'FP':>4} "
            f"{'precision':>9} {'recall':>7} {'recall≥px':>9} {'pixel IoU':>9} {'no road':>7}")
    print(head)
    print("-" * len(head))
    for name, (unsup, sup, _) in settings.items():
        r = results[name]
        print(f"{name:<12} {unsup:<11} {sup:<9} {r['flagged']:>7} {r['tp']:>4} {r['fp']:>4} "
              f"{r['precision']:>9.3f} {r['recall']:>7.3f} {r['recall_judged']:>9.3f} "
              f"{r['iou']:>9.3f} {r['no_road']:>7}")
    print("AbsRel vs GT over all frames (cap 80 m): "
          + ", ".join(f"{k} {v:.3f}" for k, v in quality.items()))
    print("time: " + ", ".join(f"{k} {v:.0f} s" for k, v in timings.items())
          + f"; total {total:.0f} s")
    print("commands:\n  " + "\n  ".join(log))


if __name__ == "__main__":
    main()
