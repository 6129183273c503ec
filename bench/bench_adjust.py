"""FOV adjustment throughput next to a bare ``cv2.warpAffine`` of the same frames.

    python bench/bench_adjust.py [--frames N] [--workers W]

Renders one KITTI-like drive (1242×375, dense depth, semantic, instance, motion) into a store,
then in one run times (a) a bare ``cv2.warpAffine`` of each frame's RGB onto a DDAD-front
canvas (960×608), (b) ``adjust_frame`` alone (RGB + depth + masks, no I/O) and (c) the full
``adjust_domain`` (read from the store, adjust, write the derived domain, commit), and prints
frames/s and the ratios to (a).  It also times the two halves of (c) on their own: reading the
source frames (``_read_frames``: one pass per array and shard) and writing the adjusted
frames (``write_frames`` into a scratch domain).  ``--workers 1 2`` runs (c) for each count;
CPU time (threads and worker processes) and the load average are printed beside the walls,
because on a shared machine only figures of one run compare.
"""

from __future__ import annotations

import argparse
import os
import resource
import tempfile
import time
from pathlib import Path
from typing import Any

import cv2

from dstdata.adjust import adjust_domain
from dstdata.camera import resize_intrinsics
from dstdata.fov import adjust_frame, frame_affine
from dstdata.store import create_store, spec_for_frames, write_frames
from dstdata.synth import SynthConfig, record
from dstdata.synth.frames import recording_frames
from dstdata.types import Intrinsics

CANVAS = resize_intrinsics(Intrinsics(2181.53, 2181.53, 928.0, 615.0, 1936, 1216), 960, 608)


def cpu_now() -> float:
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    return time.process_time() + kids.ru_utime + kids.ru_stime


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=24)
    ap.add_argument("--workers", type=int, nargs="+", default=[1])
    ap.add_argument("--store", type=Path, help="reuse (or render once) the source store here")
    args = ap.parse_args()
    print(f"{os.cpu_count()} CPUs, load {os.getloadavg()[0]:.1f}")
    with tempfile.TemporaryDirectory() as tmp:
        url = args.store or Path(tmp) / "s"
        store = create_store(url)
        if "kitti" not in store.domains:
            recs = record("kitti", SynthConfig(frames=args.frames, cameras=None))
            frames = recording_frames(recs, camera="image_02", max_depth_m=120.0)
            write_frames(store, "kitti", frames, spec=spec_for_frames(frames, shard_frames=8))
        domain = store.domain("kitti")
        loaded = [domain.read_frame(i) for i in range(len(domain))]  # warm the page cache
        a, _ = frame_affine(loaded[0].intrinsics, CANVAS)
        dst = (CANVAS.width, CANVAS.height)
        n = len(loaded)
        rows: list[tuple[str, float, float]] = []

        t0, c0 = time.perf_counter(), cpu_now()
        for f in loaded:
            cv2.warpAffine(f.image, a, dst, flags=cv2.INTER_LINEAR,
                           borderMode=cv2.BORDER_REFLECT_101)
        bare = time.perf_counter() - t0
        rows.append(("bare cv2.warpAffine (RGB)", bare, cpu_now() - c0))

        t0, c0 = time.perf_counter(), cpu_now()
        adjusted = [adjust_frame(f, CANVAS) for f in loaded]
        rows.append(("adjust_frame (RGB+depth+masks)", time.perf_counter() - t0, cpu_now() - c0))

        try:
            from dstdata.adjust import _read_frames
        except ImportError:  # an engine from before reading by shard
            def _read_frames(d: Any, ix: list[int]) -> list[Any]:
                return [d.read_frame(i) for i in ix]
        t0, c0 = time.perf_counter(), cpu_now()
        for lo in range(0, n, 8):
            _read_frames(domain, list(range(lo, min(lo + 8, n))))
        rows.append(("  read source frames (by shard)", time.perf_counter() - t0, cpu_now() - c0))

        t0, c0 = time.perf_counter(), cpu_now()
        out = [x.frame for x in adjusted]
        write_frames(store, "scratch", out, spec=spec_for_frames(out, shard_frames=8),
                     overwrite=True)
        rows.append(("  write adjusted frames + commit", time.perf_counter() - t0,
                     cpu_now() - c0))

        for w in args.workers:
            t0, c0 = time.perf_counter(), cpu_now()
            adjust_domain(store, "kitti", "kitti_on_ddad", CANVAS, workers=w, overwrite=True)
            rows.append((f"adjust_domain workers={w} (read+adjust+write)",
                         time.perf_counter() - t0, cpu_now() - c0))

    print(f"{n} frames 1242x375 -> {CANVAS.width}x{CANVAS.height}, load "
          f"{os.getloadavg()[0]:.1f} after the run")
    for name, t, cpu in rows:
        print(f"  {name:44s} {n / t:8.1f} frames/s  {1000 * t / n:7.1f} ms/frame wall  "
              f"{1000 * cpu / n:7.1f} ms/frame CPU  x{t / bare:5.2f} of bare")


if __name__ == "__main__":
    main()
