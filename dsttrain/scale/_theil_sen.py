"""Exact selection among all pairwise slopes: the machinery behind :mod:`dsttrain.scale`.

:mod:`dsttrain.scale` explains the method (slopes as inversions, randomized interval
contraction).  This module holds the point set in (x, y) order (:class:`Pool`) and
:func:`select`, which returns the slopes of given ranks; :mod:`dsttrain._slope_kernels` holds the
compiled passes.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from dstdata.errors import InvalidValueError
from dsttrain.scale import _slope_kernels as _k

log = logging.getLogger("dsttrain.scale")

F64 = NDArray[np.float64]

_SIGMAS = 3.0  # half-width of the new interval, in sample standard deviations
_SLOPES_PER_POINT = 6  # write out the interval's slopes once it holds at most this many per point
_MIN_ENUMERATION = 100_000
_MAX_SAMPLE = 1 << 23
_MIN_SAMPLE = 1024
_MAX_ROUNDS = 60
MAX_POINTS = 90_000_000  # int32 positions, and exact float64 rank keys (n² < 2⁵³)


@dataclass(frozen=True)
class _Bound:
    """One end of the slope interval: ``value``, whether slopes equal to it are inside, and
    ``rank``: for the lower end the number of slopes below the interval, for the upper end the
    number of slopes up to its top."""

    value: float
    closed: bool
    rank: int


class Pool:
    """Points sorted by (x, y), with the pieces the selection needs."""

    def __init__(self, x: F64, y: F64) -> None:
        if x.size > MAX_POINTS:
            raise InvalidValueError(f"{x.size} points is more than the {MAX_POINTS} an exact "
                                    "Theil–Sen fit supports here; subsample uniformly first "
                                    "(fit_scale does with max_points)")
        order = np.argsort(x)
        _k.order_ties_by(order, x[order], y, False)
        self.xs = np.ascontiguousarray(x[order])
        self.ys = np.ascontiguousarray(y[order])
        self.n = int(x.size)
        new_x = np.empty(self.n, dtype=bool)
        new_x[:1] = True
        np.not_equal(self.xs[1:], self.xs[:-1], out=new_x[1:])
        self.x_groups = np.diff(np.append(np.flatnonzero(new_x), self.n))
        self.n_pairs = self.n * (self.n - 1) // 2 - int(
            (self.x_groups * (self.x_groups - 1) // 2).sum()
        )
        self._new_x = new_x
        self._key_plus: F64 | None = None

    def keys_along(self, seq: NDArray[np.int32], s: float) -> F64:
        """Keys ``y − s·x`` of the points ``seq``; at ``s = +inf`` a rank key of that limit."""
        if math.isfinite(s):
            return _k.keys_along(self.xs, self.ys, seq, s)
        return self._limit_key()[seq]

    def tied_x_pairs(self, s: float) -> int:
        """Pairs with equal x whose keys at ``s`` are equal too (identical points, rounding)."""
        if math.isfinite(s):
            return int(_k.tied_x_pairs_at(self.xs, self.ys, s))
        return int(_k.tied_x_equal_key_pairs(self.xs, self._limit_key()))

    def _limit_key(self) -> F64:
        """Rank key of the order as s → +inf: x descending, then y ascending."""
        if self._key_plus is None:
            new_xy = self._new_x.copy()
            new_xy[1:] |= self.ys[1:] != self.ys[:-1]
            dense_xy = np.cumsum(new_xy) - 1
            group = np.cumsum(self._new_x) - 1
            self._key_plus = ((group[-1] - group) * self.n + dense_xy).astype(np.float64)
        return self._key_plus


@dataclass(frozen=True)
class _Sorted:
    """Argsort of one end's keys along the current sequence (ties in arbitrary order)."""

    order: NDArray[np.int32]  # (n,) argsort of the keys along seq
    sorted: F64  # (n,) the keys in that order
    tied_x: int  # pairs with equal x and equal key (see Pool.tied_x_pairs)


def _sort_along(pool: Pool, seq: NDArray[np.int32], s: float) -> _Sorted:
    kseq = pool.keys_along(seq, s)
    order = np.argsort(kseq).astype(np.int32)
    return _Sorted(order, kseq[order], pool.tied_x_pairs(s))


def _perm(ks: _Sorted, strict: bool) -> tuple[NDArray[np.int32], int]:
    """A permutation whose inversions are the key inversions (strict or not), and tied pairs."""
    order = ks.order.copy()
    tied = _k.order_ties_by_position(order, ks.sorted, not strict)
    return order, int(tied)


def _counts(pool: Pool, ks: _Sorted) -> tuple[int, int]:
    """Slopes inside the interval that starts at the sequence's lower end: ``(< s, <= s)``."""
    perm, tied = _perm(ks, strict=True)
    below = int(_k.count_inversions(perm))
    return below, below + tied - ks.tied_x


def _direct_sample(pool: Pool, m: int, rng: np.random.Generator) -> F64 | None:
    """Sorted slopes of about ``m`` uniform random pairs of all points (first round only).

    Returns None when most pairs share their x, where rejection would waste the draws.
    """
    all_pairs = pool.n * (pool.n - 1) // 2
    if 2 * pool.n_pairs < all_pairs:
        return None
    draws = math.ceil(1.05 * m * all_pairs / pool.n_pairs)
    i = rng.integers(0, pool.n, size=draws)
    j = rng.integers(0, pool.n - 1, size=draws)
    j += j >= i
    dx = pool.xs[i] - pool.xs[j]
    keep = dx != 0
    slopes = (pool.ys[i][keep] - pool.ys[j][keep]) / dx[keep]
    slopes.sort()
    return slopes


def _pass_sample(pool: Pool, seq: NDArray[np.int32], hi: _Sorted, upper: _Bound, count: int,
                 m: int, rng: np.random.Generator) -> F64:
    """Sorted slopes of ``m`` uniform draws (with replacement) from the interval's pairs."""
    perm, _ = _perm(hi, strict=not upper.closed)
    extra = hi.tied_x if upper.closed else 0
    targets = np.sort(rng.integers(0, count + extra, size=m, dtype=np.int64))
    out_a = np.full(m, -1, dtype=np.int32)
    out_b = np.full(m, -1, dtype=np.int32)
    nothing = np.empty(0, np.float64)
    _k.visit_inversions(_k.MODE_SAMPLE, perm, targets, out_a, out_b, seq, nothing, nothing,
                        nothing)
    ok = out_a >= 0
    a, b = out_a[ok], out_b[ok]
    dx = pool.xs[a] - pool.xs[b]
    keep = dx != 0
    slopes = (pool.ys[a][keep] - pool.ys[b][keep]) / dx[keep]
    slopes.sort()
    return slopes


def _written(pool: Pool, seq: NDArray[np.int32], hi: _Sorted, upper: _Bound, capacity: int
             ) -> F64:
    """Every slope of the interval, unordered."""
    perm, _ = _perm(hi, strict=not upper.closed)
    out = np.empty(capacity, dtype=np.float64)
    no_i = np.empty(0, np.int32)
    _, written = _k.visit_inversions(_k.MODE_SLOPES, perm, np.empty(0, np.int64), no_i, no_i,
                                     seq, pool.xs, pool.ys, out)
    return out[:written]


def _lower_from(lower: _Bound, v: float, lt: int, le: int, first: int) -> _Bound:
    """The tightest lower end at ``v`` that keeps rank ``first`` inside, else ``lower``."""
    if lower.rank + le <= first:
        return _Bound(v, False, lower.rank + le)
    if lower.rank + lt <= first and v > lower.value:
        return _Bound(v, True, lower.rank + lt)
    return lower


def _upper_from(lower: _Bound, upper: _Bound, v: float, lt: int, le: int, last: int) -> _Bound:
    """The tightest upper end at ``v`` that keeps rank ``last`` inside, else ``upper``."""
    if lower.rank + lt > last:
        return _Bound(v, False, lower.rank + lt)
    if lower.rank + le > last and v < upper.value:
        return _Bound(v, True, lower.rank + le)
    return upper


def _fix_lower_ties(pool: Pool, seq: NDArray[np.int32], sorted_keys: F64, tie_value: float,
                    closed: bool) -> NDArray[np.int32]:
    """Order runs of equal lower keys in ``seq`` by the key at ``tie_value`` (desc if closed)."""
    if not np.any(sorted_keys[1:] == sorted_keys[:-1]):
        return seq
    idx = np.arange(seq.size)
    _k.order_ties_by(idx, sorted_keys, pool.keys_along(seq, tie_value), closed)
    return seq[idx]


@dataclass
class _State:
    """The slope interval being contracted and the sequence sorted by its lower end's key."""

    lower: _Bound
    upper: _Bound
    seq: NDArray[np.int32]
    hi: _Sorted | None  # argsort of the upper end's keys along seq, when known


def _contract(pool: Pool, st: _State, sample: F64, first: int, last: int) -> _State:
    """New interval ends from sample order statistics, each counted exactly.

    A closed end means its rank lies in a run of slopes equal to the end's value; when every
    wanted rank lies in that run the interval collapses to the single value.
    """
    count = st.upper.rank - st.lower.rank
    half = _SIGMAS * math.sqrt(sample.size) / 2
    lo_at = min(math.floor((first - st.lower.rank) * sample.size / count - half),
                sample.size - 1)
    hi_at = math.ceil((last - st.lower.rank) * sample.size / count + half)
    v_hi = float(sample[hi_at]) if hi_at < sample.size else None
    lower, upper, seq = st.lower, st.upper, st.seq
    if lo_at >= 0 and (sample[lo_at] > lower.value or lower.closed):
        v_lo = float(sample[lo_at])
        lk = _sort_along(pool, seq, v_lo)
        lt, le = _counts(pool, lk)
        lower = _lower_from(st.lower, v_lo, lt, le, first)
        if lower.closed and lower != st.lower and st.lower.rank + le > last:
            return _State(lower, _Bound(v_lo, True, st.lower.rank + le), seq, None)
        if lower != st.lower:
            seq = seq[lk.order]
            tie = v_hi if v_hi is not None and v_hi > v_lo else st.upper.value
            seq = _fix_lower_ties(pool, seq, lk.sorted, tie, lower.closed)
    hi = st.hi if seq is st.seq else None
    if v_hi is not None and (v_hi > lower.value or (v_hi == lower.value and lower.closed)):
        hk = _sort_along(pool, seq, v_hi)
        lt, le = _counts(pool, hk)
        upper = _upper_from(lower, st.upper, v_hi, lt, le, last)
        if upper.closed and upper != st.upper and lower.rank + lt <= first:
            return _State(_Bound(v_hi, True, lower.rank + lt), upper, seq, None)
        if upper != st.upper:
            hi = hk
    return _State(lower, upper, seq, hi)


def select(pool: Pool, ranks: Sequence[int], seed: int) -> list[float]:
    """The slopes of the given 0-based ranks (sorted, close together) among all pairs."""
    rng = np.random.default_rng(seed)
    first, last = ranks[0], ranks[-1]
    st = _State(_Bound(-math.inf, False, 0), _Bound(math.inf, False, pool.n_pairs),
                np.arange(pool.n, dtype=np.int32), None)
    m = int(min(max(pool.n, _MIN_SAMPLE), _MAX_SAMPLE))
    limit = max(_SLOPES_PER_POINT * pool.n, _MIN_ENUMERATION)
    for round_ in range(_MAX_ROUNDS):
        count = st.upper.rank - st.lower.rank
        if st.lower.closed and st.upper.closed and st.lower.value == st.upper.value:
            return [st.lower.value] * len(ranks)
        if count <= limit:
            return _select_written(pool, st, ranks)
        sample = _direct_sample(pool, min(m, count), rng) if round_ == 0 else None
        if sample is None:
            hi = st.hi or _sort_along(pool, st.seq, st.upper.value)
            st.hi = None  # free it: the contraction below replaces it
            sample = _pass_sample(pool, st.seq, hi, st.upper, count, min(m, count), rng)
            del hi
        if sample.size == 0:  # every draw hit a pair of identical points
            m = min(2 * m, 4 * _MAX_SAMPLE)
            continue
        st = _contract(pool, st, sample, first, last)
        shrunk = (st.upper.rank - st.lower.rank) / count
        log.debug("theil-sen round %d: %d slopes -> %.3g of them (sample %d)", round_, count,
                  shrunk, sample.size)
        if shrunk > 0.9:  # unlucky or tiny sample: sample more, and write out sooner
            m = min(2 * m, 4 * _MAX_SAMPLE)
            limit *= 2
    raise InvalidValueError(  # pragma: no cover - the contraction shrinks geometrically
        f"Theil–Sen selection did not converge in {_MAX_ROUNDS} rounds; please report the data"
    )


def _select_written(pool: Pool, st: _State, ranks: Sequence[int]) -> list[float]:
    count = st.upper.rank - st.lower.rank
    hi = st.hi or _sort_along(pool, st.seq, st.upper.value)
    st.hi = None
    slopes = _written(pool, st.seq, hi, st.upper, count + 1024)
    del hi
    if slopes.size != count:
        log.warning("theil-sen: %d slopes written where the counts said %d (rounding at an "
                    "interval end); the result may be off in the last digits",
                    slopes.size, count)
    rel = np.clip(np.asarray(ranks, dtype=np.int64) - st.lower.rank, 0, max(slopes.size - 1, 0))
    slopes.partition(np.unique(rel))  # in place: the slopes may be a large share of memory
    return [float(slopes[r]) for r in rel]
