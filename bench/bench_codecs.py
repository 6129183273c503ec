"""Codec speed and ratio on the store's arrays: RGB, sparse LiDAR depth, dense depth.

Run: ``python bench/bench_codecs.py [--tree DIR]``.

Ingests 16 frames of a synthetic KITTI drive at 1242×375 (``bench_ingest_kitti.build_tree``;
velodyne depth, 4 % of pixels valid) and renders one frame's dense depth, then encodes and
decodes each frame with the numcodecs codecs behind the store's codec names (``zstd-N``,
``blosc-zstd-N``, ``blosc-lz4-N``: byte shuffle for integers, bit shuffle for floats) and a
few alternatives, printing ms per frame (best of 3) and the ratio raw / stored.  The figures
go into the "Write path" section of ``docs/benchmarks.md``.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
from bench_ingest_kitti import build_tree
from numcodecs import Blosc, Zstd

from dstdata.ingest import ingest
from dstdata.sources import SourceOptions
from dstdata.sources.kitti import KittiSource
from dstdata.store import create_store
from dstdata.synth import SynthConfig, record
from dstdata.synth.frames import recording_frames


def row(name: str, codec: Any, frames: np.ndarray) -> None:
    best = float("inf")
    out: list[bytes] = []
    for _ in range(3):
        t0 = time.perf_counter()
        out = [codec.encode(np.ascontiguousarray(f)) for f in frames]
        best = min(best, time.perf_counter() - t0)
    t0 = time.perf_counter()
    for o in out:
        codec.decode(o)
    dec = time.perf_counter() - t0
    ratio = frames.nbytes / sum(len(o) for o in out)
    print(f"  {name:34s} encode {best / len(frames) * 1e3:6.2f} ms  decode "
          f"{dec / len(frames) * 1e3:6.2f} ms  ratio {ratio:6.2f}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tree", type=Path, help="reuse (or build once) the KITTI tree here")
    args = ap.parse_args()
    print(f"{os.cpu_count()} CPUs, load {os.getloadavg()[0]:.1f}")
    with tempfile.TemporaryDirectory() as tmp:
        raw = args.tree or Path(tmp) / "raw"
        if not (raw / "done").exists():
            build_tree(raw, 16, 4)
            (raw / "done").write_text("16")
        store = create_store(Path(tmp) / "s")
        ingest(KittiSource(raw, SourceOptions(depth="velodyne")), store, "k", limit=16)
        d = store.domain("k")
        rgb = np.stack([d.read("image", i) for i in range(len(d))])
        depth = np.stack([d.read("depth", i) for i in range(len(d))])
    (rec,) = record("kitti", SynthConfig(frames=1, cameras=None))
    dense = np.stack([recording_frames([rec], camera="image_02")[0].depth])
    print(f"RGB {rgb.shape}, sparse depth {(depth > 0).mean():.1%} valid, dense depth "
          f"{(dense > 0).mean():.1%} valid")
    rgb_codecs = [("zstd-1", Zstd(1)), ("zstd-3", Zstd(3)),
                  ("blosc-zstd-1 (shuffle)", Blosc("zstd", 1, Blosc.SHUFFLE)),
                  ("blosc-lz4-5 (shuffle)", Blosc("lz4", 5, Blosc.SHUFFLE))]
    depth_codecs = [("zstd-1", Zstd(1)), ("zstd-3", Zstd(3)),
                    ("blosc-zstd-3 (bitshuffle)", Blosc("zstd", 3, Blosc.BITSHUFFLE)),
                    ("blosc-zstd-1 (bitshuffle)", Blosc("zstd", 1, Blosc.BITSHUFFLE)),
                    ("blosc-lz4-5 (bitshuffle)", Blosc("lz4", 5, Blosc.BITSHUFFLE)),
                    ("blosc-lz4-5 (byte shuffle)", Blosc("lz4", 5, Blosc.SHUFFLE))]
    for title, data, codecs in (("RGB", rgb, rgb_codecs), ("sparse LiDAR depth", depth,
                                depth_codecs), ("dense rendered depth", dense, depth_codecs)):
        print(title)
        for name, codec in codecs:
            row(name, codec, data)
    print(f"load {os.getloadavg()[0]:.1f} after the run")


if __name__ == "__main__":
    main()
