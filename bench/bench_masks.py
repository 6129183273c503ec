"""Frames/s of ``dstdata masks`` at the demo canvas (484×304), next to reading its inputs.

    python bench/bench_masks.py [--frames N] [--repeat K]

Renders a vKITTI2-rig drive of the synthetic world at 484×304 into a store (dense depth,
exact semantic/instance, motion), writes ``pred/sup`` (the dense depth) and ``pred/unsup``
(the static-scene distortion of the moving vehicles, ``docs/motion-masks.md``) as float16
layers, then in one run times

(a) reading the inputs alone: the four arrays :func:`motion_masks` reads (pred/unsup,
    pred/sup, semantic, instance; the native domain has no ``valid`` array), one read per
    array and shard as the command does — the I/O floor;
(b) :func:`dstdata.motion.motion_mask` alone on planes already in memory;
(c) the whole command, ``dstdata masks … --overwrite`` through the CLI (check inputs, read,
    compute, write the ``masks/motion`` layer shard by shard, report, commit),

and prints frames/s of each, the ratio (c)/(a), CPU time and the load average (a shared
machine: only figures of one run compare), plus the per-instance precision/recall of the
written masks against the world's moving vehicles.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from dstdata.cli import main as dstdata_main
from dstdata.motion import apparent_depth_factor, motion_mask, static_scene_depth
from dstdata.store import Domain, create_store, open_store, spec_for_frames, write_frames
from dstdata.store.layers import write_layer
from dstdata.synth import SynthConfig, record
from dstdata.synth.frames import recording_frames
from dstdata.synth.world import World
from dstdata.synth.writers import vkitti2

SIZE = (484, 304)  # dstdata.demo.CANVAS_SIZE
SEED = 5
SHARD = 16


def _layer(domain: Domain, name: str, planes: list[np.ndarray]) -> Domain:
    def compute(rng: range) -> np.ndarray:
        return np.stack([planes[i] for i in rng])

    return write_layer(domain, name, np.float16, compute, attrs={"bench": name})


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=48)
    ap.add_argument("--repeat", type=int, default=3, help="timed runs of each, best kept")
    args = ap.parse_args()
    print(f"{os.cpu_count()} CPUs, load {os.getloadavg()[0]:.1f}; canvas {SIZE[0]}x{SIZE[1]}, "
          f"{args.frames} frames")
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        recs = record("vkitti2", SynthConfig(frames=args.frames, size=SIZE, seed=SEED))
        frames = recording_frames(recs, camera="Camera_0", dataset="vkitti2")
        store = create_store(Path(tmp) / "s")
        write_frames(store, "vk", frames, spec=spec_for_frames(frames, shard_frames=SHARD))
        d = store.domain("vk")
        vx = {b.instance: b.velocity[0] for b in World.generate(SEED * 1000).boxes if b.instance}
        ego = vkitti2.rig().speed_mps
        factors = {i: apparent_depth_factor(ego, v) for i, v in vx.items() if v != 0.0}
        rng = np.random.default_rng(0)
        sup, unsup = [], []
        for f in frames:
            assert f.depth is not None and f.instance is not None
            sup.append(f.depth.astype(np.float16))
            noisy = static_scene_depth(f.depth, f.instance, factors)
            unsup.append((0.04 * noisy * rng.uniform(0.95, 1.05, noisy.shape)).astype(np.float16))
        d = _layer(_layer(d, "pred/sup", sup), "pred/unsup", unsup)
        print(f"setup (render, store, layers): {time.perf_counter() - t0:.1f} s")
        names = ("pred/unsup", "pred/sup", "semantic", "instance")
        n = len(d)

        def best(fn: Callable[[], None]) -> tuple[float, float]:
            walls, cpus = [], []
            for _ in range(args.repeat):
                c, w = time.process_time(), time.perf_counter()
                fn()
                walls.append(time.perf_counter() - w)
                cpus.append(time.process_time() - c)
            return min(walls), min(cpus)

        def read_all() -> None:  # one read per array and shard, as the command reads
            fresh = open_store(store.url).domain("vk")
            for lo in range(0, n, SHARD):
                for name in names:
                    fresh.array(name)[lo : min(lo + SHARD, n)]

        planes = [[d.read(name, i) for name in names] for i in range(n)]

        def compute_all() -> None:
            for p in planes:
                motion_mask(*p, min_vehicle_px=1)

        def command() -> None:
            rc = dstdata_main(["masks", store.url, "--domain", "vk", "--unsup", "pred/unsup",
                               "--sup", "pred/sup", "--min-vehicle-px", "1", "--overwrite"])
            assert rc == 0

        (wa, ca), (wb, cb), (wc, cc) = best(read_all), best(compute_all), best(command)
        for label, w, c in (("(a) read the inputs", wa, ca), ("(b) motion_mask only", wb, cb),
                            ("(c) dstdata masks (whole command)", wc, cc)):
            print(f"{label:36s} {n / w:7.1f} frames/s wall ({1000 * w / n:6.2f} ms/frame), "
                  f"{n / c:7.1f} frames/s CPU")
        print(f"ratio (c)/(a) wall: {wc / wa:.2f}x the time of reading the inputs alone")
        d = open_store(store.url).domain("vk")
        flagged = d.layer_sidecar("masks/motion")["report"]["flagged_ids"]
        tp = fp = fn = 0
        for i, f in enumerate(frames):
            assert f.instance is not None and f.motion is not None
            seen = {int(v) for v in np.unique(f.instance) if v}
            moving = {v for v in seen if v in factors}
            got = set(flagged[i])
            tp, fp, fn = tp + len(got & moving), fp + len(got - moving), fn + len(moving - got)
            assert np.array_equal(d.read("masks/motion", i), f.motion)
        print(f"per instance: precision {tp / max(tp + fp, 1):.3f}, recall "
              f"{tp / max(tp + fn, 1):.3f} ({tp + fn} moving sightings); masks = the world's "
              "moving pixels in every frame")
        print(f"load average after: {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
