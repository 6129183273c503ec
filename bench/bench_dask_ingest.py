"""KITTI ingest frames/s on a Dask ``LocalCluster`` of 1, 2 and 4 worker processes next to
the single-process path, in one run.

Run: ``python bench/bench_dask_ingest.py [--frames N] [--unique U] [--shard-frames S]
[--dask-workers 1 2 4] [--tree DIR]``.

Writes a synthetic KITTI raw tree at the native 1242×375 (``bench_ingest_kitti.build_tree``:
``U`` rendered frames repeated to ``N``), then ingests ``image_02`` with velodyne depth:

* **single process**: ``ingest(..., workers=1)`` (decode in this process, shard writes in the
  writer thread — the default path);
* **dask, W workers**: ``ingest(..., scheduler=client)`` on a running ``LocalCluster`` of W
  single-threaded worker processes, one task per shard (the cluster's start-up is printed
  separately and not in the frames/s; each cluster first ingests a few untimed frames so
  imports are not charged, as the single-process path does).

Every dask store is checked against the single-process one (same table sha256, same image
and depth bytes; exit 1 otherwise).  The machine's core count and load average are printed
before and after: on a shared machine only ratios measured in the same run compare.
"""

from __future__ import annotations

import argparse
import logging
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from dstdata.ingest import ingest
from dstdata.sources import SourceOptions
from dstdata.sources.kitti import KittiSource
from dstdata.store import create_store

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_ingest_kitti import build_tree


def load() -> str:
    one, five, _ = os.getloadavg()
    return f"load {one:.1f} (5 min {five:.1f})"


def timed_ingest(source: KittiSource, url: Path, n: int, shard: int, **kw: object) -> float:
    store = create_store(url, overwrite=True)
    t = time.perf_counter()
    res = ingest(source, store, "kitti", limit=n, shard_frames=shard, **kw)
    dt = time.perf_counter() - t
    assert res.frames == n, res
    return dt


def same(a: Path, b: Path) -> bool:
    from dstdata.store import open_store

    da, db = open_store(a).domain("kitti"), open_store(b).domain("kitti")
    if da.entry["table_sha256"] != db.entry["table_sha256"]:
        return False
    return all(np.array_equal(da.array(n)[:], db.array(n)[:]) for n in ("image", "depth"))


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--frames", type=int, default=64)
    p.add_argument("--unique", type=int, default=4)
    p.add_argument("--shard-frames", type=int, default=8)
    p.add_argument("--dask-workers", type=int, nargs="+", default=[1, 2, 4])
    p.add_argument("--tree", type=Path, help="reuse/keep the KITTI tree here")
    args = p.parse_args()
    import distributed

    tmp = Path(tempfile.mkdtemp(prefix="bench-dask-"))
    tree = args.tree or tmp / "kitti"
    if not (tree / ".built").exists():
        build_tree(tree, args.frames, args.unique)
        (tree / ".built").write_text("ok")
    source = KittiSource(tree, SourceOptions())
    n = min(args.frames, len(source.plan()))
    print(f"{os.cpu_count()} cores, {load()}; {n} KITTI frames 1242x375 (velodyne), "
          f"shards of {args.shard_frames}")
    try:
        timed_ingest(source, tmp / "warm", 2, args.shard_frames)  # imports, first Zarr write
        base = timed_ingest(source, tmp / "single", n, args.shard_frames)
        print(f"single process      {n / base:6.2f} frames/s  ({base:.1f} s)")
        ok = True
        for w in args.dask_workers:
            t = time.perf_counter()
            with distributed.LocalCluster(n_workers=w, threads_per_worker=1, processes=True,
                                          dashboard_address=None,
                                          silence_logs=logging.ERROR) as cluster, \
                    distributed.Client(cluster) as client:
                start = time.perf_counter() - t
                timed_ingest(source, tmp / "warm", min(n, args.shard_frames * w),
                             args.shard_frames, scheduler=client)
                dt = timed_ingest(source, tmp / f"dask{w}", n, args.shard_frames,
                                  scheduler=client)
            eq = same(tmp / "single", tmp / f"dask{w}")
            ok &= eq
            print(f"dask, {w} worker{'s' if w > 1 else ' '}    {n / dt:6.2f} frames/s  "
                  f"({dt:.1f} s; {base / dt:.2f}x single; cluster start {start:.1f} s; "
                  f"content {'equal' if eq else 'DIFFERS'})")
        print(load())
        return 0 if ok else 1
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main())
