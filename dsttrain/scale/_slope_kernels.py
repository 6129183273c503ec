"""Compiled kernels behind :mod:`dsttrain.scale`: inversions of a permutation, by radix levels.

An *inversion* of a permutation ``perm`` of ``0..n-1`` is a pair of array indices ``q1 < q2``
with ``perm[q1] > perm[q2]``.  The kernels visit them most-significant bit first: after level
``b`` the array is stably partitioned by the value bits above ``b``, so the values sharing those
bits form one contiguous group (the values of a permutation make the group boundaries known in
advance), and every inversion is counted exactly once, at the first bit where its two values
differ, as "an element with bit 1 earlier in the group than an element with bit 0".  Each level
is one sequential pass: O(n log n) time, two int32 buffers, no comparison branches.

The inversions are visited in one fixed order (level by level, group by group, element by
element), so "the t-th inversion" is well defined and :func:`visit_inversions` can report the
inversions at given indices of that order (a uniform random sample when the indices are uniform)
or write the slope of every one.  :mod:`dsttrain.scale` explains why inversions are slopes.

These functions are private: they check nothing, and the caller passes consistent arrays.
"""

from __future__ import annotations

import numba as nb
import numpy as np

MODE_SAMPLE = 1
MODE_SLOPES = 2


@nb.njit(cache=True, nogil=True)
def _levels(n: int) -> int:  # pragma: no cover - compiled
    bits = 0
    while (1 << bits) < n:
        bits += 1
    return bits


@nb.njit(cache=True, nogil=True)
def count_inversions(perm: np.ndarray) -> int:  # pragma: no cover - compiled
    """Number of inversions of ``perm`` (n,) int32, a permutation of ``0..n-1``."""
    n = perm.size
    a = perm.copy()
    b = np.empty_like(a)
    total = 0
    for lev in range(_levels(n) - 1, -1, -1):
        size = 1 << (lev + 1)
        half = 1 << lev
        for start in range(0, n, size):
            end = min(start + size, n)
            one_start = min(start + half, n)
            p0 = start
            p1 = one_start
            for q in range(start, end):
                v = a[q]
                bit = (v >> lev) & 1
                b[p0 + (p1 - p0) * bit] = v
                total += (1 - bit) * (p1 - one_start)
                p1 += bit
                p0 += 1 - bit
        a, b = b, a
    return total


@nb.njit(cache=True, nogil=True)
def visit_inversions(
    mode: int, perm: np.ndarray, targets: np.ndarray, out_a: np.ndarray, out_b: np.ndarray,
    ids: np.ndarray, xs: np.ndarray, ys: np.ndarray, out_s: np.ndarray,
) -> tuple[int, int]:  # pragma: no cover - compiled
    """Visit the inversions of ``perm`` in their fixed order; returns ``(inversions, written)``.

    An inversion is reported as the two values ``v < w`` of ``perm`` (``w`` stood earlier),
    mapped through ``ids`` (n,) int32.  ``MODE_SAMPLE``: for each index in the sorted int64
    ``targets`` write ``ids[v]``, ``ids[w]`` to ``out_a``, ``out_b``; ``written`` = targets
    filled.  ``MODE_SLOPES``: for every inversion whose points differ in ``xs`` write the slope
    ``(ys[i]-ys[j])/(xs[i]-xs[j])`` to ``out_s`` while it has room; ``written`` = slopes written.
    """
    n = perm.size
    a = perm.copy()
    b = np.empty_like(a)
    total = 0
    t = 0
    n_targets = targets.size
    never = np.iinfo(np.int64).max
    nxt = targets[0] if n_targets > 0 else never
    if mode != MODE_SAMPLE:
        nxt = -1  # every inversion is visited
    for lev in range(_levels(n) - 1, -1, -1):
        size = 1 << (lev + 1)
        half = 1 << lev
        for start in range(0, n, size):
            end = min(start + size, n)
            one_start = min(start + half, n)
            p0 = start
            p1 = one_start
            for q in range(start, end):
                v = a[q]
                bit = (v >> lev) & 1
                ones = (1 - bit) * (p1 - one_start)
                b[p0 + (p1 - p0) * bit] = v
                if nxt < total + ones:  # rare for sampling: branch-predictable
                    if mode == MODE_SAMPLE:
                        while nxt < total + ones:
                            out_a[t] = ids[v]
                            out_b[t] = ids[b[one_start + (nxt - total)]]
                            t += 1
                            nxt = targets[t] if t < n_targets else never
                    else:
                        i = ids[v]
                        for r in range(one_start, one_start + ones):
                            j = ids[b[r]]
                            dx = xs[i] - xs[j]
                            if dx != 0.0 and t < out_s.size:
                                out_s[t] = (ys[i] - ys[j]) / dx
                                t += 1
                total += ones
                p1 += bit
                p0 += 1 - bit
        a, b = b, a
    return total, t


@nb.njit(cache=True, nogil=True)
def order_ties_by_position(order: np.ndarray, sorted_keys: np.ndarray,
                           descending: bool) -> int:  # pragma: no cover - compiled
    """Sort each run of equal ``sorted_keys`` in ``order`` by position; returns tied pairs.

    ``order`` (n,) is an argsort of some keys and ``sorted_keys`` those keys in that order.
    Runs of equal keys get their positions ascending (ties are then no inversion of ``order``)
    or descending (every tie is one).  The return value is the number of tied pairs.
    """
    n = order.size
    tied = 0
    start = 0
    while start < n:
        end = start + 1
        while end < n and sorted_keys[end] == sorted_keys[start]:
            end += 1
        run = end - start
        if run > 1:
            tied += run * (run - 1) // 2
            seg = np.sort(order[start:end])
            for p in range(run):
                order[start + p] = seg[run - 1 - p] if descending else seg[p]
        start = end
    return tied


@nb.njit(cache=True, nogil=True)
def order_ties_by(order: np.ndarray, sorted_keys: np.ndarray, secondary: np.ndarray,
                  descending: bool) -> None:  # pragma: no cover - compiled
    """Sort each run of equal ``sorted_keys`` in ``order`` by ``secondary[order]``, in place."""
    n = order.size
    start = 0
    while start < n:
        end = start + 1
        while end < n and sorted_keys[end] == sorted_keys[start]:
            end += 1
        if end - start > 1:
            seg = order[start:end].copy()
            vals = secondary[seg]
            sub = np.argsort(-vals if descending else vals, kind="mergesort")
            for p in range(end - start):
                order[start + p] = seg[sub[p]]
        start = end


@nb.njit(cache=True, nogil=True)
def tied_x_equal_key_pairs(xs: np.ndarray, keys: np.ndarray) -> int:  # pragma: no cover
    """Pairs with equal ``xs`` and equal ``keys``; both (n,) in x-sorted order."""
    n = xs.size
    total = 0
    run = 1
    for p in range(1, n):
        if xs[p] == xs[p - 1] and keys[p] == keys[p - 1]:
            run += 1
        else:
            total += run * (run - 1) // 2
            run = 1
    total += run * (run - 1) // 2
    return total


@nb.njit(cache=True, nogil=True, inline="always")
def _key(x: float, y: float, s: float) -> float:  # pragma: no cover - compiled
    return y - s * x


@nb.njit(cache=True, nogil=True)
def keys_along(xs: np.ndarray, ys: np.ndarray, seq: np.ndarray,
               s: float) -> np.ndarray:  # pragma: no cover - compiled
    """``ys[seq] − s·xs[seq]`` (n,) float64, without the temporaries numpy would make."""
    out = np.empty(seq.size, dtype=np.float64)
    for i in range(seq.size):
        j = seq[i]
        out[i] = _key(xs[j], ys[j], s)
    return out


@nb.njit(cache=True, nogil=True)
def tied_x_pairs_at(xs: np.ndarray, ys: np.ndarray, s: float) -> int:  # pragma: no cover
    """Pairs with equal ``xs`` and equal key ``ys − s·xs``; both (n,) in (x, y)-sorted order."""
    n = xs.size
    total = 0
    run = 1
    for p in range(1, n):
        if xs[p] == xs[p - 1] and _key(xs[p], ys[p], s) == _key(xs[p - 1], ys[p - 1], s):
            run += 1
        else:
            total += run * (run - 1) // 2
            run = 1
    total += run * (run - 1) // 2
    return total
