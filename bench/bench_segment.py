"""``dstdata segment`` throughput (ONNX Runtime, CPU) next to the bare model run.

    python bench/bench_segment.py [--frames N] [--size HxW] [--batch B] [--workers W ...]

Writes a domain of N frames at the demo canvas (484×304, ``dstdata.demo.CANVAS_SIZE``),
trains ``dsttrain train-seg`` for one step (the weights do not change the cost) and exports it
(``model.onnx`` + card, network input ``--size``, default 320×480), then in one run times

(a) the bare ``InferenceSession.run`` on preprocessed batches held in memory (the baseline);
(b) ``segment_domain`` semantic only: read the frames from the store, resize, normalise, run,
    argmax, nearest back to 484×304, write ``seg/semantic``, commit;
(c) the same with ``--instances components`` (``seg/instance`` too);

and prints frames/s, ms/frame wall and CPU, and the ratio to (a).  CPU time and the load
average are printed because on a shared machine only figures of one run compare.
"""

from __future__ import annotations

import argparse
import os
import resource
import tempfile
import time
from pathlib import Path

import numpy as np

from dstdata.demo import CANVAS_SIZE
from dstdata.segment import load_card, open_session, preprocess, segment_domain
from dstdata.store import create_store, spec_for_frames, write_frames
from dstdata.testing import make_frames
from dsttrain.segnet import SegTrainConfig, export_onnx, train_seg
from dsttrain.train.config import parse_size


def cpu_now() -> float:
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    return time.process_time() + kids.ru_utime + kids.ru_stime


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=32)
    ap.add_argument("--size", default="320x480", help="network input HxW (multiples of 32)")
    ap.add_argument("--batch", type=int, default=4)
    ap.add_argument("--workers", type=int, nargs="+", default=[0])
    args = ap.parse_args()
    size = parse_size(args.size)
    print(f"{os.cpu_count()} CPUs, load {os.getloadavg()[0]:.1f}")
    with tempfile.TemporaryDirectory() as tmp:
        store = create_store(Path(tmp) / "s")
        frames = make_frames(args.frames, size=CANVAS_SIZE, semantic=True)
        write_frames(store, "d", frames, spec=spec_for_frames(frames, shard_frames=8))
        train_seg(SegTrainConfig(store.url, ("d",), f"{tmp}/run", size, steps=1, batch=1),
                  progress=False)
        card_path = export_onnx(f"{tmp}/run", f"{tmp}/export")
        d = store.domain("d")
        n = len(d)
        rows: list[tuple[str, float, float]] = []

        seg = open_session(load_card(card_path))
        images = [d.read("image", i) for i in range(n)]
        batches = [preprocess(images[i:i + args.batch], seg.card)[0]
                   for i in range(0, n, args.batch)]
        seg.run(batches[0])  # warm-up
        t0, c0 = time.perf_counter(), cpu_now()
        for x in batches:
            seg.run(x)
        bare = time.perf_counter() - t0
        rows.append(("bare InferenceSession.run", bare, cpu_now() - c0))

        for w in args.workers:
            t0, c0 = time.perf_counter(), cpu_now()
            segment_domain(d, model=card_path, batch=args.batch, workers=w, overwrite=True)
            rows.append((f"segment semantic, workers={w}", time.perf_counter() - t0,
                         cpu_now() - c0))
            d = store.domain("d").remove_layer("seg/semantic")
            t0, c0 = time.perf_counter(), cpu_now()
            res = segment_domain(d, model=card_path, instances="components",
                                 batch=args.batch, workers=w, overwrite=True)
            rows.append((f"segment + components, workers={w}", time.perf_counter() - t0,
                         cpu_now() - c0))
            d = res.domain.remove_layer("seg/semantic").remove_layer("seg/instance")
        assert np.isfinite(bare)

    w_c, h_c = CANVAS_SIZE
    print(f"{n} frames {w_c}x{h_c}, network {size[1]}x{size[0]} (W×H), batch {args.batch}, "
          f"load {os.getloadavg()[0]:.1f} after the run")
    for name, t, cpu in rows:
        print(f"  {name:36s} {n / t:7.1f} frames/s  {1000 * t / n:7.1f} ms/frame wall  "
              f"{1000 * cpu / n:7.1f} ms/frame CPU  x{t / bare:5.2f} of bare")


if __name__ == "__main__":
    main()
