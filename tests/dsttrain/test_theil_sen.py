"""theil_sen_slope / theil_sen against scipy.stats.theilslopes, and the through-origin variant."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
import scipy.stats
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from dstdata.errors import InvalidValueError, ShapeError
from dsttrain.scale import _theil_sen, theil_sen, theil_sen_slope, through_origin_slope


def _case(seed: int, n_max: int = 600) -> tuple[np.ndarray, np.ndarray]:
    """Random data of one of several kinds: ties in x, ties in y, outliers, heavy tails."""
    r = np.random.default_rng(seed)
    n = int(r.integers(2, n_max))
    kind = seed % 6
    if kind == 0:  # proportional with 10 % gross outliers
        x = r.uniform(0.1, 1.0, n)
        y = 30 * x * (1 + r.normal(0, 0.05, n))
        y[r.random(n) < 0.1] *= 4
    elif kind == 1:  # small integers: many tied x, tied y and tied slopes
        x = r.integers(0, 10, n).astype(float)
        y = r.integers(0, 5, n).astype(float)
    elif kind == 2:  # three x values only
        x = r.integers(0, 3, n).astype(float)
        y = r.random(n)
    elif kind == 3:  # most y equal
        x = r.random(n)
        y = np.full(n, 3.0)
        y[: n // 3] = r.random(n // 3) * 100
    elif kind == 4:  # exact line with a few points off it
        x = r.integers(0, 4, n).astype(float)
        y = 2 * x
        y[::7] += 1
    else:  # Cauchy on both axes
        x = r.standard_cauchy(n)
        y = r.standard_cauchy(n)
    if np.unique(x).size < 2:
        x[0] = x[-1] + 1.0
    return x, y


def _scipy(x: np.ndarray, y: np.ndarray) -> Any:
    """scipy's result; its interval takes a sqrt of a negative variance on tiny tied inputs."""
    with np.errstate(invalid="ignore"):
        return scipy.stats.theilslopes(y, x)


def _close(a: float, b: float) -> bool:
    return bool(np.isclose(a, b, rtol=1e-12, atol=0.0)) or (math.isnan(a) and math.isnan(b))


@pytest.mark.parametrize("seed", range(240))
def test_slope_and_interval_equal_scipy(seed: int) -> None:
    x, y = _case(seed)
    ref = _scipy(x, y)
    got = theil_sen(x, y)
    assert _close(got.slope, ref.slope)
    assert _close(got.low_slope, ref.low_slope)
    assert _close(got.high_slope, ref.high_slope)
    assert got.n_pairs == int((x[:, None] - x[None, :] > 0).sum())


@pytest.mark.parametrize("seed", [1000, 1001, 1003, 1005])
def test_slope_equals_scipy_at_3000_points(seed: int) -> None:
    r = np.random.default_rng(seed)
    x, y = _case(seed, n_max=3001)
    x, y = np.resize(x, 3000), np.resize(y, 3000) + r.normal(0, 1e-3, 3000) * (seed % 2)
    assert _close(theil_sen_slope(x, y), _scipy(x, y).slope)


@pytest.fixture
def tiny_rounds(monkeypatch: pytest.MonkeyPatch) -> None:
    """Force many contraction rounds with tiny samples, so small inputs exercise every path."""
    monkeypatch.setattr(_theil_sen, "_MIN_ENUMERATION", 0)
    monkeypatch.setattr(_theil_sen, "_SLOPES_PER_POINT", 1)
    monkeypatch.setattr(_theil_sen, "_MIN_SAMPLE", 8)
    monkeypatch.setattr(_theil_sen, "_MAX_SAMPLE", 24)


@pytest.mark.usefixtures("tiny_rounds")
@pytest.mark.parametrize("seed", range(60))
def test_contraction_with_tiny_samples_equals_scipy(seed: int) -> None:
    x, y = _case(seed)
    assert _close(theil_sen_slope(x, y, seed=seed), _scipy(x, y).slope)


finite = st.floats(-1e3, 1e3, allow_nan=False, allow_infinity=False, width=32)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.tuples(st.one_of(finite, st.sampled_from([0.0, 1.0, 2.5])),
                          st.one_of(finite, st.sampled_from([0.0, -4.0, 1e6]))),
                min_size=2, max_size=200),
       st.integers(0, 3))
def test_hypothesis_equals_scipy(points: list[tuple[float, float]], seed: int) -> None:
    x = np.array([p[0] for p in points])
    y = np.array([p[1] for p in points])
    if np.unique(x).size < 2:
        with pytest.raises(InvalidValueError, match="no pair of points with different x"):
            theil_sen_slope(x, y)
        return
    assert _close(theil_sen_slope(x, y, seed=seed), _scipy(x, y).slope)


def test_two_points_give_their_slope() -> None:
    assert theil_sen_slope([1.0, 3.0], [2.0, 8.0]) == 3.0


def test_even_count_takes_mean_of_middle_slopes() -> None:
    # four slopes with distinct x (the two tied-x pairs are dropped): the median is 2.5,
    # which is none of them
    x = np.array([0.0, 1.0, 0.0, 1.0])
    y = np.array([0.0, 1.0, 10.0, 14.0])
    pairs = [(y[j] - y[i]) / (x[j] - x[i]) for i in range(4) for j in range(4) if x[j] > x[i]]
    assert sorted(pairs) == [-9.0, 1.0, 4.0, 14.0]
    assert theil_sen_slope(x, y) == 2.5


def test_heavy_outliers_do_not_move_the_slope() -> None:
    r = np.random.default_rng(3)
    x = r.uniform(0.1, 1, 2000)
    y = 25 * x
    y[:600] = r.uniform(0, 1e6, 600)  # 30 % garbage
    assert theil_sen_slope(x, y) == pytest.approx(25, rel=0.02)


def test_result_does_not_depend_on_seed() -> None:
    x, y = _case(7, n_max=3000)
    assert theil_sen_slope(x, y, seed=1) == theil_sen_slope(x, y, seed=2)


@pytest.mark.parametrize(("x", "y"), [([2.0, 2.0, 2.0], [1.0, 2.0, 3.0]), ([1.0], [1.0]),
                                      ([], [])])
def test_no_pair_with_distinct_x_is_a_clear_error(x: list[float], y: list[float]) -> None:
    with pytest.raises(InvalidValueError, match="no pair of points with different x"):
        theil_sen_slope(x, y)


def test_bad_inputs() -> None:
    with pytest.raises(ShapeError, match="same shape"):
        theil_sen_slope([1.0, 2.0], [1.0, 2.0, 3.0])
    with pytest.raises(InvalidValueError, match="non-finite"):
        theil_sen_slope([1.0, np.nan], [1.0, 2.0])
    with pytest.raises(InvalidValueError, match="non-finite"):
        through_origin_slope([1.0, 2.0], [np.inf, 2.0])


def test_through_origin_is_the_median_ratio() -> None:
    r = np.random.default_rng(5)
    x = r.uniform(0.5, 2, 501)
    y = r.uniform(1, 9, 501)
    assert through_origin_slope(x, y) == np.median(y / x)
    with pytest.raises(InvalidValueError, match="x is 0"):
        through_origin_slope([0.0, 1.0], [1.0, 1.0])
    with pytest.raises(InvalidValueError, match="at least one point"):
        through_origin_slope([], [])


def test_pairwise_ignores_an_offset_and_through_origin_does_not() -> None:
    x = np.linspace(1, 10, 200)
    y = 3 * x + 5  # a true intercept
    assert theil_sen_slope(x, y) == pytest.approx(3.0, rel=1e-12)
    assert through_origin_slope(x, y) > 3.5
