"""KITTI ingest throughput next to the cost of only decoding the same files, in one run.

Run: ``python bench/bench_ingest_kitti.py [--frames N] [--unique U] [--workers W ...]``.

Writes a synthetic KITTI raw tree at the native 1242×375 (``U`` rendered frames repeated and
re-timed to ``N`` frames of one drive, so the tree is quick to build; decoding cost does not
depend on the repetition), then times, on ``image_02``:

* **decode only**: ``cv2.imread`` of every image PNG plus ``np.fromfile`` of every Velodyne
  ``.bin`` (for the annotated row: the image PNG plus the 16-bit ground-truth PNG) — the floor
  any reader pays;
* **ingest**: ``dstdata.ingest.ingest`` of the same frames through ``KittiSource`` into a fresh
  store (calibration, projection + z-buffer, poses, checksums, Zarr shards, table), for each
  ``--workers`` count (``workers > 1`` includes starting the spawn pool, ~1–2 s).

Prints frames/s for each and the ratio ingest/decode.  The figures go into the "KITTI ingest"
section of ``docs/benchmarks.md``.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import platform
import shutil
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from dstdata.ingest import ingest
from dstdata.sources import SourceOptions
from dstdata.sources.kitti import KittiSource
from dstdata.store import create_store
from dstdata.synth import SynthConfig, record
from dstdata.synth.writers import kitti


def build_tree(out: Path, frames: int, unique: int) -> None:
    """``frames`` native-size frames of one drive, ``unique`` of them rendered."""
    (rec,) = record("kitti", SynthConfig(frames=unique, sequences=1, seed=0))
    start = rec.frames[0].cameras["image_02"].timestamp_us
    out_frames = []
    for i in range(frames):
        src = rec.frames[i % unique]
        us = start + i * 100_000
        cams = {n: dataclasses.replace(c, timestamp_us=us) for n, c in src.cameras.items()}
        lidar = dataclasses.replace(src.lidar, timestamp_us=us)
        out_frames.append(dataclasses.replace(src, index=i, cameras=cams, lidar=lidar))
    kitti.write([dataclasses.replace(rec, frames=tuple(out_frames))], out)


def decode_only(source: KittiSource) -> float:
    """Seconds to read every planned frame's image PNG and its depth file."""
    refs = source.plan()
    t0 = time.perf_counter()
    for ref in refs:
        img = cv2.imread(str(source.root / ref.payload["image"]), cv2.IMREAD_COLOR)
        depth_file = source.root / ref.payload["depth_file"]
        pts: np.ndarray | None = np.zeros(0)
        if ref.payload["depth"] == "velodyne":
            pts = np.fromfile(depth_file, dtype=np.float32).reshape(-1, 4)
        elif ref.payload["depth"] == "annotated":  # "none": frames the benchmark leaves out
            pts = cv2.imread(str(depth_file), cv2.IMREAD_UNCHANGED)
        if img is None or pts is None:
            raise SystemExit(f"cannot decode {ref.name}")
    return time.perf_counter() - t0


def timed_ingest(source: KittiSource, workdir: Path, workers: int) -> float:
    url = workdir / f"store-{workers}"
    shutil.rmtree(url, ignore_errors=True)
    t0 = time.perf_counter()
    ingest(source, create_store(url), "kitti", workers=workers)
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=40)
    ap.add_argument("--unique", type=int, default=4, help="rendered frames (repeated)")
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    args = ap.parse_args()
    print(f"python {platform.python_version()}, numpy {np.__version__}, opencv {cv2.__version__}"
          f", {os.cpu_count()} CPUs, load {os.getloadavg()[0]:.1f}")
    with tempfile.TemporaryDirectory(prefix="bench-kitti-") as tmp:
        work = Path(tmp)
        t0 = time.perf_counter()
        build_tree(work / "raw", args.frames, min(args.unique, args.frames))
        print(f"tree: {args.frames} frames at 1242x375 written in {time.perf_counter() - t0:.1f} s")
        n = args.frames
        # one untimed frame first: the store's one-time imports (pyarrow, pandas) are not
        # charged to the first timed row
        ingest(KittiSource(work / "raw", SourceOptions()), create_store(work / "warm"), "kitti",
               limit=1)
        for depth in ("velodyne", "annotated"):
            source = KittiSource(work / "raw", SourceOptions(depth=depth))
            if len(source.plan()) != n:
                raise SystemExit(f"planned {len(source.plan())} frames, expected {n}")
            decode_only(source)  # warm the page cache so both sides read from memory
            dec = decode_only(source)
            print(f"[{depth}] decode only       : {n / dec:7.2f} frames/s "
                  f"({dec / n * 1e3:6.1f} ms)")
            for w in args.workers if depth == "velodyne" else args.workers[:1]:
                ing = timed_ingest(source, work, w)
                print(f"[{depth}] ingest workers={w} : {n / ing:7.2f} frames/s "
                      f"({ing / n * 1e3:6.1f} ms), ingest/decode = {dec / ing:.2f}")


if __name__ == "__main__":
    main()
