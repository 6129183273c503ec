"""FOV adjustment throughput next to a bare ``cv2.warpAffine`` of the same frames.

    python bench/bench_adjust.py [--frames N] [--workers W] [--reps R]

Renders one KITTI-like drive (1242×375, dense depth, semantic, instance, motion) into a store,
then in one run times (a) a bare ``cv2.warpAffine`` of each frame's RGB onto a DDAD-front
canvas (960×608), (b) ``adjust_frame`` alone (RGB + depth + masks, no I/O) and (c) the full
``adjust_domain`` (read from the store, adjust, write the derived domain, commit), and prints
frames/s and the ratios to (a).  It also times the two halves of (c) on their own: reading the
source frames (``_read_frames``: one pass per array and shard) and writing the adjusted
frames (``write_frames`` into a scratch domain).  ``--workers 1 2`` runs (c) for each count;
CPU time (threads and worker processes) and the load average are printed beside the walls,
because on a shared machine only figures of one run compare.  ``--reps R`` repeats every row
R times, interleaved (one of each per round), and prints the medians; the full path also
runs with ``--image-codec jpeg:95`` (derived RGB stored as JPEG, issue 19).
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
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
    ap.add_argument("--reps", type=int, default=1, help="interleaved rounds (medians printed)")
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
        try:
            from dstdata.adjust import _read_frames
        except ImportError:  # an engine from before reading by shard
            def _read_frames(d: Any, ix: list[int]) -> list[Any]:
                return [d.read_frame(i) for i in ix]

        def bare_warp() -> None:
            for f in loaded:
                cv2.warpAffine(f.image, a, dst, flags=cv2.INTER_LINEAR,
                               borderMode=cv2.BORDER_REFLECT_101)

        adjusted: list[Any] = []

        def adjust_only() -> None:
            adjusted[:] = [adjust_frame(f, CANVAS) for f in loaded]

        def read_only() -> None:
            for lo in range(0, n, 8):
                _read_frames(domain, list(range(lo, min(lo + 8, n))))

        def write_only() -> None:
            out = [x.frame for x in adjusted]
            write_frames(store, "scratch", out, spec=spec_for_frames(out, shard_frames=8),
                         overwrite=True)

        steps: list[tuple[str, Any]] = [
            ("bare cv2.warpAffine (RGB)", bare_warp),
            ("adjust_frame (RGB+depth+masks)", adjust_only),
            ("  read source frames (by shard)", read_only),
            ("  write adjusted frames + commit", write_only),
        ]
        for w in args.workers:
            steps.append((f"adjust_domain workers={w} (read+adjust+write)",
                          lambda w=w: adjust_domain(store, "kitti", "kitti_on_ddad", CANVAS,
                                                    workers=w, overwrite=True)))
        steps.append(("adjust_domain workers=1 --image-codec jpeg:95",
                      lambda: adjust_domain(store, "kitti", "kitti_on_ddad_q95", CANVAS,
                                            overwrite=True, image_codec="jpeg:95")))
        got: dict[str, list[tuple[float, float]]] = {name: [] for name, _ in steps}
        for rnd in range(args.reps):
            for name, fn in steps:
                t0, c0 = time.perf_counter(), cpu_now()
                fn()
                got[name].append((time.perf_counter() - t0, cpu_now() - c0))
            print(f"  round {rnd + 1} done, load {os.getloadavg()[0]:.1f}")
        rows = [(name, statistics.median(w for w, _ in v), statistics.median(c for _, c in v))
                for name, v in got.items()]
        bare, bare_cpu = rows[0][1], rows[0][2]

    print(f"{n} frames 1242x375 -> {CANVAS.width}x{CANVAS.height}, medians of {args.reps} "
          f"interleaved rounds, load {os.getloadavg()[0]:.1f} after the run")
    for name, t, cpu in rows:
        print(f"  {name:46s} {n / t:8.1f} frames/s  {1000 * t / n:7.1f} ms/frame wall  "
              f"{1000 * cpu / n:7.1f} ms/frame CPU  x{t / bare:5.2f} of bare (wall), "
              f"x{cpu / bare_cpu:5.2f} (CPU)")


if __name__ == "__main__":
    main()
