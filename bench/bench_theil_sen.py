"""Benchmark: exact pairwise Theil–Sen (dsttrain.scale.theil_sen_slope) against scipy.

Each measurement runs in its own child process pinned to one CPU core, so its peak resident
memory (``ru_maxrss``) is its own; the figures printed are wall time of the call, the process's
peak RSS, and that peak minus the RSS just before the call (data and interpreter already
loaded).  The data look like a depth split: x = predicted up-to-scale depth (uniform 0.05–1),
y = 80·x with 5 % noise and 10 % of points ×3 (gross outliers).

    python bench/bench_theil_sen.py            # n = 1e4, 1e5, 1e6, 1e7 and scipy at 1e4
    python bench/bench_theil_sen.py --quick    # n = 1e4, 1e5 and scipy at 1e4

Exits 1 when the slope at n = 1e4 is not bit-identical to scipy's (what the docs claim).

scipy.stats.theilslopes builds all n² pairs; its memory at the n where it passes 4 GB is
estimated from its measured bytes per n² at 1e4 (running it would need that memory).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import resource
import subprocess
import sys
import time
from typing import Any

SCIPY_N = 10_000
GB = 1e9


def _rss_bytes() -> int:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) * 1024
    return 0  # pragma: no cover - Linux only


def _data(n: int) -> tuple[Any, Any]:
    import numpy as np

    r = np.random.default_rng(0)
    x = r.uniform(0.05, 1.0, n)
    y = 80.0 * x * (1 + r.normal(0, 0.05, n))
    y[: n // 10] *= 3
    return x, y


def _child(which: str, n: int) -> dict[str, Any]:
    """Measure one call in this process; returns the figures."""
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    t0 = time.perf_counter()
    if which == "ours":
        from dsttrain.scale import theil_sen_slope

        theil_sen_slope([1.0, 2.0, 3.0], [1.0, 2.0, 4.0])  # load the compiled kernels
        fn = theil_sen_slope
    else:
        from scipy.stats import theilslopes

        def fn(x: Any, y: Any) -> float:
            return float(theilslopes(y, x).slope)
    warm = time.perf_counter() - t0
    x, y = _data(n)
    before = _rss_bytes()
    t0 = time.perf_counter()
    slope = fn(x, y)
    seconds = time.perf_counter() - t0
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    return {"which": which, "n": n, "seconds": seconds, "peak_rss": peak,
            "peak_over_start": max(peak - before, 0), "slope": slope, "warm_up": warm}


def _run(which: str, n: int) -> dict[str, Any]:
    out = subprocess.run([sys.executable, __file__, "--child", which, str(n)],
                         capture_output=True, text=True, check=True)
    result: dict[str, Any] = json.loads(out.stdout.strip().splitlines()[-1])
    return result


def _row(r: dict[str, Any]) -> str:
    return (f"| {r['which']:5s} | {r['n']:>10,d} | {r['seconds']:8.3f} s | "
            f"{r['peak_rss'] / GB:6.2f} GB | {r['peak_over_start'] / GB:6.2f} GB | "
            f"{r['slope']:.12g} |")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="small sizes only")
    parser.add_argument("--child", nargs=2, metavar=("WHICH", "N"), help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.child:
        print(json.dumps(_child(args.child[0], int(args.child[1]))))
        return 0
    sizes = [10**4, 10**5] if args.quick else [10**4, 10**5, 10**6, 10**7]
    print("| impl  |          n |       time | peak RSS | peak − start | slope |")
    print("|---|---|---|---|---|---|")
    ours = {}
    for n in sizes:
        ours[n] = _run("ours", n)
        print(_row(ours[n]), flush=True)
    ref = _run("scipy", SCIPY_N)
    print(_row(ref), flush=True)
    per_n2 = ref["peak_over_start"] / SCIPY_N**2
    n_4gb = math.sqrt(4 * GB / per_n2)
    t_4gb = ref["seconds"] * (n_4gb / SCIPY_N) ** 2 * math.log(n_4gb) / math.log(SCIPY_N)
    mine = ours[SCIPY_N]
    same = mine["slope"] == ref["slope"]
    print()
    print(f"same slope at n = {SCIPY_N}: {same} "
          f"(relative difference {abs(mine['slope'] - ref['slope']) / abs(ref['slope']):.1e})")
    print(f"scipy / ours at n = {SCIPY_N}: time × {ref['seconds'] / mine['seconds']:.1f}, "
          f"extra memory × {ref['peak_over_start'] / max(mine['peak_over_start'], 1):.0f}")
    print(f"scipy: {per_n2:.1f} bytes per n² → passes 4 GB at n ≈ {n_4gb:,.0f} "
          f"(estimated time there ≈ {t_4gb:.0f} s); at n = 1e7 it would need "
          f"≈ {per_n2 * 1e14 / 1e12:,.0f} TB")
    if not same:  # the claim this benchmark backs: the exact slope, bit for bit
        print(f"FAIL: slope {mine['slope']!r} differs from scipy's {ref['slope']!r}",
              file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
