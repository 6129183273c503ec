"""FOV adjustment throughput next to a bare ``cv2.warpAffine`` of the same frames.

    python bench/bench_adjust.py [--frames N] [--workers W]

Renders one KITTI-like drive (1242×375, dense depth, semantic, instance, motion) into a store,
then in one run times (a) a bare ``cv2.warpAffine`` of each frame's RGB onto a DDAD-front
canvas (960×608), (b) ``adjust_frame`` alone (RGB + depth + masks, no I/O) and (c) the full
``adjust_domain`` (read from the store, adjust, write the derived domain, commit), and prints
frames/s and the ratios to (a).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import cv2

from dstdata.adjust import adjust_domain
from dstdata.camera import resize_intrinsics
from dstdata.fov import adjust_frame, frame_affine
from dstdata.store import create_store, spec_for_frames, write_frames
from dstdata.synth import SynthConfig, record
from dstdata.synth.frames import recording_frames
from dstdata.types import Intrinsics

CANVAS = resize_intrinsics(Intrinsics(2181.53, 2181.53, 928.0, 615.0, 1936, 1216), 960, 608)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=24)
    ap.add_argument("--workers", type=int, default=1)
    args = ap.parse_args()
    recs = record("kitti", SynthConfig(frames=args.frames, cameras=None))
    frames = recording_frames(recs, camera="image_02", max_depth_m=120.0)
    with tempfile.TemporaryDirectory() as tmp:
        store = create_store(Path(tmp) / "s")
        write_frames(store, "kitti", frames, spec=spec_for_frames(frames, shard_frames=8))
        domain = store.domain("kitti")
        loaded = [domain.read_frame(i) for i in range(len(domain))]  # warm the page cache
        a, _ = frame_affine(loaded[0].intrinsics, CANVAS)
        dst = (CANVAS.width, CANVAS.height)

        t0 = time.perf_counter()
        for f in loaded:
            cv2.warpAffine(f.image, a, dst, flags=cv2.INTER_LINEAR,
                           borderMode=cv2.BORDER_REFLECT_101)
        bare = time.perf_counter() - t0

        t0 = time.perf_counter()
        for f in loaded:
            adjust_frame(f, CANVAS)
        warp_only = time.perf_counter() - t0

        t0 = time.perf_counter()
        adjust_domain(store, "kitti", "kitti_on_ddad", CANVAS, workers=args.workers)
        full = time.perf_counter() - t0

    n = len(loaded)
    print(f"{n} frames 1242x375 -> {CANVAS.width}x{CANVAS.height}, workers={args.workers}")
    for name, t in (("bare cv2.warpAffine (RGB)", bare), ("adjust_frame (RGB+depth+masks)",
                    warp_only), ("adjust_domain (read+adjust+write)", full)):
        print(f"  {name:36s} {n / t:8.1f} frames/s  {1000 * t / n:7.1f} ms/frame  "
              f"x{t / bare:5.2f} of bare")


if __name__ == "__main__":
    main()
