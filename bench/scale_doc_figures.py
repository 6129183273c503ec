"""The figures quoted in ``docs/scale-and-metrics.md``, recomputed.

    python bench/scale_doc_figures.py           # estimators, ε, crops, memory at n = 2·10⁶
    python bench/scale_doc_figures.py --full    # and the peak memory of a 16 M-point fit

Prints, each with what the docs say:

* pairwise Theil–Sen vs the through-origin ratio on proportional data (true slope 30) with
  7 % of the points ×3 (gross outliers) and 5 % noise, n = 10⁵, seed 0;
* ``quantile_error_bound`` for a fit subsampled to the default 16 M points;
* the Garg and Eigen crops at the five KITTI raw sizes;
* the peak resident memory of ``fit_scale`` (child process: ``ru_maxrss``, and that minus the
  RSS before the call) at 2·10⁶ pooled points; with ``--full`` also at the default 16 M
  (about 2 GB of memory and a few minutes of one core).  Memory per point falls with n (the
  Theil–Sen sample is capped at 2²³ slopes), so small runs do not extrapolate linearly.

Exits 1 when a figure disagrees with the text it backs (the pairwise estimate must be the
closer one to 30; the measured 16 M peak must be the docs' "≈ 2.1 GB", within 1.7–2.5 GB).
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time
from typing import Any

import numpy as np

KITTI_SIZES = ((375, 1242), (370, 1224), (374, 1238), (370, 1226), (376, 1241))


def _rss_bytes() -> int:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) * 1024
    return 0  # pragma: no cover - Linux only


def estimators() -> tuple[float, float]:
    from dsttrain.scale import theil_sen_slope, through_origin_slope

    r = np.random.default_rng(0)
    n = 100_000
    x = r.uniform(0.05, 2.5, n)
    y = 30.0 * x * (1 + r.normal(0, 0.05, n))
    y[r.random(n) < 0.07] *= 3
    return theil_sen_slope(x, y), through_origin_slope(x, y)


def _child_memory(n: int) -> dict[str, Any]:
    """Peak memory of one ``fit_scale`` over ``n`` pooled points (8 images)."""
    from dsttrain.scale import fit_scale

    fit_scale([np.array([[1.0, 2.0, 3.0]])], [np.array([[2.0, 4.0, 6.5]])])  # compile kernels
    r = np.random.default_rng(1)
    per = n // 8
    gts = [r.uniform(1, 79, (1, per)) for _ in range(8)]
    preds = [g / 30 * (1 + r.normal(0, 0.05, g.shape)) for g in gts]
    before = _rss_bytes()
    t0 = time.perf_counter()
    fit = fit_scale(preds, gts, per_image=False, max_points=n)
    seconds = time.perf_counter() - t0
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    return {"n": fit.n_points_fitted, "peak_rss": peak, "over_start": peak - before,
            "data_bytes": sum(g.nbytes + p.nbytes for g, p in zip(gts, preds, strict=True)),
            "seconds": seconds}


def _memory(n: int) -> dict[str, Any]:
    out = subprocess.run([sys.executable, __file__, "--child", str(n)], capture_output=True,
                         text=True, check=True)
    result: dict[str, Any] = json.loads(out.stdout.strip().splitlines()[-1])
    return result


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--full", action="store_true", help="also measure a 16 M-point fit")
    parser.add_argument("--child", type=int, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.child:
        print(json.dumps(_child_memory(args.child)))
        return 0
    from dsttrain.metrics import eigen_crop, garg_crop
    from dsttrain.scale import DEFAULT_MAX_POINTS, quantile_error_bound

    ok = True
    pairwise, origin = estimators()
    print(f"true slope 30, 7 % ×3 outliers: pairwise {pairwise:.2f}, origin {origin:.2f}")
    ok &= abs(pairwise - 30) < abs(origin - 30)

    m = DEFAULT_MAX_POINTS
    bound = {k: quantile_error_bound(k, m, m + 1) for k in ("pairwise", "origin")}
    print(f"quantile_error_bound at m = {m:,}: pairwise {bound['pairwise']:.2e}"
          f", origin {bound['origin']:.2e}")

    for h, w in KITTI_SIZES:
        (gr, gc), (er, ec) = garg_crop(h, w), eigen_crop(h, w)
        print(f"{w}×{h}: garg {gr.start}:{gr.stop} / {gc.start}:{gc.stop}, "
              f"eigen {er.start}:{er.stop} / {ec.start}:{ec.stop}")

    sizes = [2_000_000] + ([m] if args.full else [])
    for n in sizes:
        r = _memory(n)
        print(f"fit_scale at {r['n']:,} points: {r['seconds']:.1f} s, peak RSS "
              f"{r['peak_rss'] / 1e9:.2f} GB, {r['over_start'] / 1e9:.2f} GB over the start "
              f"(inputs {r['data_bytes'] / 1e9:.2f} GB, allocated before the start)")
        if r["n"] == m:  # the docs: "≈ 2.1 GB peak" — not extrapolated, the memory per point
            ok &= 1.7e9 < r["peak_rss"] < 2.5e9  # falls with n (the sample is capped at 2²³)
    if not ok:
        print("FAIL: a figure disagrees with docs/scale-and-metrics.md", file=sys.stderr)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
