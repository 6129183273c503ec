"""KITTI ingest throughput next to the cost of only decoding the same files, in one run.

Run: ``python bench/bench_ingest_kitti.py [--frames N] [--unique U] [--workers W ...]
[--codecs] [--tree DIR] [--profile] [--reps R] [--ddad]``.

``--reps R`` times decode-only and every ingest row R times, interleaved (one of each per
round), and prints the medians: on a shared machine only figures of one round compare.
``--ddad`` (issue 19) runs the same comparison on a JPEG dataset: a synthetic DDAD drive
(front camera, 1936×1216 JPEGs, LiDAR ``.npz``) ingested with the ``source`` image codec
(the JPEG files kept, no re-encode) against decoding its files (the JPEG to RGB with the
store's decoder, the point cloud with ``np.load``).

Writes a synthetic KITTI raw tree at the native 1242×375 (``U`` rendered frames repeated and
re-timed to ``N`` frames of one drive, so the tree is quick to build; decoding cost does not
depend on the repetition), then times, on ``image_02``:

* **decode only**: ``cv2.imread`` of every image PNG plus ``np.fromfile`` of every Velodyne
  ``.bin`` (for the annotated row: the image PNG plus the 16-bit ground-truth PNG) — the floor
  any reader pays;
* **ingest**: ``dstdata.ingest.ingest`` of the same frames through ``KittiSource`` into a fresh
  store (calibration, projection + z-buffer, poses, checksums, Zarr shards, table), for each
  ``--workers`` count (``workers > 1`` includes starting the spawn pool, ~1–2 s).

Each row gives wall time and CPU time (this process's threads plus the worker processes), the
ratio decode/ingest (wall), and the store's size against the source files the same frames
were read from (every file in each frame's ``FrameRef.files``; the image array alone against
the image PNGs).  ``--codecs`` adds ingests with other image/depth codecs (zstd-1,
blosc-lz4-5, raw for RGB; zstd-1, blosc-zstd-3 for depth), ``--profile`` prints a cProfile
summary of one 1-worker ingest.  The machine's load average is printed before and after: on
a shared machine the wall figures are only comparable within one run.  The figures go into
the "Write path" section of ``docs/benchmarks.md``.
"""

from __future__ import annotations

import argparse
import cProfile
import dataclasses
import os
import platform
import pstats
import resource
import shutil
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from dstdata.ingest import ingest
from dstdata.sources import SourceOptions
from dstdata.sources.kitti import KittiSource
from dstdata.store import DomainWriter, create_store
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


def cpu_now() -> float:
    """CPU seconds of this process (all threads) plus its reaped children."""
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    return time.process_time() + kids.ru_utime + kids.ru_stime


def load() -> str:
    one, five, _ = os.getloadavg()
    return f"load {one:.1f} (5 min {five:.1f})"


def decode_only(source: KittiSource) -> tuple[float, float]:
    """Wall and CPU seconds to read every planned frame's image PNG and its depth file."""
    refs = source.plan()
    t0, c0 = time.perf_counter(), cpu_now()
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
    return time.perf_counter() - t0, cpu_now() - c0


def du(path: Path) -> int:
    return sum(p.stat().st_size for p in path.rglob("*") if p.is_file())


def source_bytes(source: KittiSource) -> tuple[int, int]:
    """Bytes of every file the planned frames are read from, and of their image PNGs."""
    files: set[str] = set()
    images = 0
    for ref in source.plan():
        files.update(ref.files)
        images += (source.root / ref.payload["image"]).stat().st_size
    return sum((source.root / f).stat().st_size for f in files), images


def timed_ingest(source: Any, url: Path, workers: int,
                 codecs: dict[str, str] | None = None) -> tuple[float, float]:
    shutil.rmtree(url, ignore_errors=True)
    store = create_store(url)
    t0, c0 = time.perf_counter(), cpu_now()
    kw = {"codecs": codecs} if codecs else {}  # (older engines take no codecs)
    ingest(source, store, "kitti", workers=workers, **kw)
    return time.perf_counter() - t0, cpu_now() - c0


def _median(xs: list[float]) -> float:
    return statistics.median(xs)


def ddad_main(args: argparse.Namespace, work: Path) -> None:
    """The ``--ddad`` comparison (module docstring): decode-only against ingest with the
    ``source`` image codec, interleaved rounds, medians."""
    from dstdata import imagefile
    from dstdata.sources.ddad import DdadSource
    from dstdata.synth import synthesize

    raw = args.tree or work / "ddad"
    if not (raw / "done").exists():
        t0 = time.perf_counter()
        synthesize("ddad", raw, SynthConfig(frames=args.frames, sequences=1, seed=0))
        (raw / "done").write_text(str(args.frames))
        print(f"tree: {args.frames} DDAD frames at 1936x1216 written in "
              f"{time.perf_counter() - t0:.1f} s")
    source = DdadSource(raw, SourceOptions())
    refs = source.plan()
    n = len(refs)
    ingest(source, create_store(work / "warm"), "ddad", limit=1)

    def decode() -> tuple[float, float]:
        t0, c0 = time.perf_counter(), cpu_now()
        for ref in refs:
            imagefile.decode((raw / ref.files[0]).read_bytes())
            np.load(raw / ref.files[1])["data"]
        return time.perf_counter() - t0, cpu_now() - c0

    decode()  # page cache warm
    jpeg_bytes = sum((raw / r.files[0]).stat().st_size for r in refs)
    rows: dict[str, list[tuple[float, float]]] = {"decode only": [], "ingest source": [],
                                                  "ingest lossless": []}
    for rnd in range(args.reps):
        rows["decode only"].append(decode())
        for name, codec in (("ingest source", "source"), ("ingest lossless", "zstd-1")):
            url = work / "store"
            rows[name].append(timed_ingest(source, url, 1, {"image": codec}))
            if rnd == 0:
                img = du(url / "arrays.zarr" / "kitti" / "image")
                print(f"  {name}: image array {img / 1e6:.2f} MB = {img / jpeg_bytes:.3f}x "
                      f"the {jpeg_bytes / 1e6:.2f} MB of JPEG files")
        print(f"  round {rnd + 1}: " + ", ".join(
            f"{k} {n / v[-1][0]:.2f} frames/s" for k, v in rows.items()) + f"  {load()}")
    dec = _median([w for w, _ in rows["decode only"]])
    dec_cpu = _median([c for _, c in rows["decode only"]])
    print(f"[ddad {n} frames 1936x1216, medians of {args.reps} interleaved rounds]")
    for name, v in rows.items():
        w, c = _median([x for x, _ in v]), _median([y for _, y in v])
        extra = "" if name == "decode only" else (
            f", ingest/decode = {dec / w:.2f} wall, {dec_cpu / c:.2f} CPU")
        print(f"  {name:16s}: {n / w:7.2f} frames/s ({w / n * 1e3:6.1f} ms wall, "
              f"{c / n * 1e3:6.1f} ms CPU){extra}")
    if args.profile:
        profile_ingest(source, work / "prof", n, name="ddad")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=40)
    ap.add_argument("--unique", type=int, default=4, help="rendered frames (repeated)")
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--codecs", action="store_true", help="also ingest with other codecs")
    ap.add_argument("--profile", action="store_true", help="cProfile one 1-worker ingest")
    ap.add_argument("--tree", type=Path, help="reuse (or build once) the KITTI tree here")
    ap.add_argument("--reps", type=int, default=1, help="interleaved rounds (medians printed)")
    ap.add_argument("--ddad", action="store_true", help="a DDAD JPEG drive with --image-codec "
                    "source instead of KITTI (see the module docstring)")
    ap.add_argument("--compensation", choices=("ego", "none"), default="ego",
                    help="KITTI --lidar-compensation of the velodyne rows (default ego)")
    args = ap.parse_args()
    print(f"python {platform.python_version()}, numpy {np.__version__}, opencv {cv2.__version__}"
          f", {os.cpu_count()} CPUs, {load()}")
    with tempfile.TemporaryDirectory(prefix="bench-kitti-") as tmp:
        work = Path(tmp)
        if args.ddad:
            ddad_main(args, work)
            return
        raw = args.tree or work / "raw"
        if not (raw / "done").exists():
            t0 = time.perf_counter()
            build_tree(raw, args.frames, min(args.unique, args.frames))
            (raw / "done").write_text(str(args.frames))
            print(f"tree: {args.frames} frames at 1242x375 written in "
                  f"{time.perf_counter() - t0:.1f} s")
        n = args.frames
        # one untimed frame first: the store's one-time imports (pyarrow, pandas) are not
        # charged to the first timed row
        ingest(KittiSource(raw, SourceOptions()), create_store(work / "warm"), "kitti",
               limit=1)
        for depth in ("velodyne", "annotated"):
            opts = SourceOptions(depth=depth, lidar_compensation=args.compensation
                                 if depth == "velodyne" else None)
            source = KittiSource(raw, opts)
            if len(source.plan()) != n:
                raise SystemExit(f"planned {len(source.plan())} frames, expected {n}")
            src_all, src_img = source_bytes(source)
            decode_only(source)  # warm the page cache so both sides read from memory
            runs: list[tuple[int, dict[str, str] | None]] = [
                (w, None) for w in (args.workers if depth == "velodyne" else args.workers[:1])]
            if args.codecs and depth == "velodyne":
                runs += [(1, {"image": c}) for c in ("blosc-lz4-5", "raw")]
                runs += [(1, {"depth": "blosc-zstd-3"})]
            decs: list[tuple[float, float]] = []
            ings: dict[int, list[tuple[float, float]]] = {k: [] for k in range(len(runs))}
            sizes: dict[int, tuple[int, int]] = {}
            for rnd in range(args.reps):
                decs.append(decode_only(source))
                for k, (w, codecs) in enumerate(runs):
                    url = work / "store"
                    ings[k].append(timed_ingest(source, url, w, codecs))
                    if rnd == 0:
                        sizes[k] = du(url), du(url / "arrays.zarr" / "kitti" / "image")
            dec, dec_cpu = _median([x for x, _ in decs]), _median([c for _, c in decs])
            label0 = f"[{depth}" + (f", compensation {args.compensation}]" if depth == "velodyne"
                                    else "]")
            print(f"{label0} decode only        : {n / dec:7.2f} frames/s "
                  f"({dec / n * 1e3:6.1f} ms wall, {dec_cpu / n * 1e3:6.1f} ms CPU)  "
                  f"median of {args.reps}  {load()}")
            for k, (w, codecs) in enumerate(runs):
                ing = _median([x for x, _ in ings[k]])
                ing_cpu = _median([c for _, c in ings[k]])
                size, img_size = sizes[k]
                label = f"workers={w}" + (f" {codecs}" if codecs else "")
                print(f"{label0} ingest {label:9s}: {n / ing:7.2f} frames/s "
                      f"({ing / n * 1e3:6.1f} ms wall, {ing_cpu / n * 1e3:6.1f} ms CPU), "
                      f"ingest/decode = {dec / ing:.2f} wall, {dec_cpu / ing_cpu:.2f} CPU; "
                      f"store {size / 1e6:.1f} MB = "
                      f"{size / src_all:.2f}x the {src_all / 1e6:.1f} MB of source files, "
                      f"image array {img_size / src_img:.2f}x the PNGs  {load()}")
            if args.profile and depth == "velodyne":
                profile_ingest(source, work / "prof", n)


def profile_ingest(source: Any, url: Path, n: int, name: str = "kitti") -> None:
    """cProfile of the main thread (decoding, handing shards over) plus the wall time of
    the writer thread's steps, measured by wrapping them."""
    spent: dict[str, float] = {}

    def timed(name: str, fn: Any) -> Any:
        def wrapper(*a: Any, **k: Any) -> Any:
            t0 = time.perf_counter()
            try:
                return fn(*a, **k)
            finally:
                spent[name] = spent.get(name, 0.0) + time.perf_counter() - t0
        return wrapper

    steps = {"write_shard (writer thread, all)": "write_shard",
             "  arrays: encode + write + fsync, checksums beside": "_write_arrays_of",
             "    planes padded to the canvas (copies only if smaller)": "_plane"}
    saved = {attr: getattr(DomainWriter, attr) for attr in steps.values()}
    for name, attr in steps.items():
        setattr(DomainWriter, attr, timed(name, saved[attr]))
    prof = cProfile.Profile()
    shutil.rmtree(url, ignore_errors=True)
    store = create_store(url)
    t0 = time.perf_counter()
    try:
        prof.enable()
        ingest(source, store, name, workers=1)
        prof.disable()
    finally:
        for attr, fn in saved.items():
            setattr(DomainWriter, attr, fn)
    wall = time.perf_counter() - t0
    print(f"profile: {n} frames in {wall:.2f} s ({wall / n * 1e3:.1f} ms/frame)  {load()}")
    for name, t in spent.items():
        print(f"  {name:50s} {t / n * 1e3:6.1f} ms/frame")
    pstats.Stats(prof).sort_stats("tottime").print_stats(14)


if __name__ == "__main__":
    main()
