"""fit_scale: G_dscale, I_dscale, Pearson, the AbsRel_norm filter, streaming and subsampling."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from dstdata.errors import InvalidValueError, ShapeError
from dsttrain.scale import (
    ScaleFit,
    fit_scale,
    image_points,
    theil_sen_slope,
    through_origin_slope,
)


def _split(n_images: int = 12, seed: int = 0, scale: float = 30.0
           ) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Sparse GT (H, W) and predictions ``gt / scale`` with noise and 10 % ×3 outliers."""
    r = np.random.default_rng(seed)
    preds, gts = [], []
    for i in range(n_images):
        shape = (30 + i, 50)
        gt = r.uniform(2, 75, shape)
        gt[r.random(shape) < 0.6] = 0
        pred = gt / scale * (1 + r.normal(0, 0.02, shape))
        pred[r.random(shape) < 0.1] *= 3
        pred[gt == 0] = r.uniform(0.01, 3, int((gt == 0).sum()))  # junk where GT is missing
        preds.append(pred)
        gts.append(gt)
    return preds, gts


def test_fit_recovers_the_scale_and_pools_every_valid_pixel() -> None:
    preds, gts = _split()
    fit = fit_scale(preds, gts)
    xs = np.concatenate([p[(g > 1e-3) & (g < 80)] for p, g in zip(preds, gts, strict=True)])
    ys = np.concatenate([g[(g > 1e-3) & (g < 80)] for g in gts])
    assert fit.n_points == fit.n_points_fitted == xs.size
    assert fit.G_dscale == theil_sen_slope(xs, ys)
    assert fit.G_dscale == pytest.approx(30, rel=0.03)
    assert fit.pearson == pytest.approx(np.corrcoef(xs, ys)[0, 1], rel=1e-9)
    assert fit.remaining_fraction == 1.0 and fit.quantile_error_bound == 0.0
    assert fit.n_images == 12 and fit.n_images_empty == 0


def test_per_image_slopes_are_the_same_fit_per_image() -> None:
    preds, gts = _split(n_images=4)
    fit = fit_scale(preds, gts)
    singles = [fit_scale([p], [g]).G_dscale for p, g in zip(preds, gts, strict=True)]
    assert list(fit.I_dscale) == singles
    assert fit.I_dscale_mean == pytest.approx(np.mean(singles))
    assert fit.I_dscale_std == pytest.approx(np.std(singles))
    assert math.isnan(fit_scale(preds, gts, per_image=False).I_dscale_mean)


def test_filter_keeps_pixels_below_abs_rel_norm_and_raises_pearson() -> None:
    preds, gts = _split()
    fit = fit_scale(preds, gts)
    filtered = fit_scale(preds, gts, max_abs_rel_norm=0.15)
    kept = 0
    for p, g in zip(preds, gts, strict=True):
        valid = (g > 1e-3) & (g < 80)
        alpha = np.median(g[valid]) / np.median(p[valid])
        kept += int((np.abs(alpha * p[valid] - g[valid]) / g[valid] < 0.15).sum())
    assert filtered.n_points == kept
    assert filtered.remaining_fraction == pytest.approx(kept / fit.n_points)
    assert 0.85 < filtered.remaining_fraction < 0.95  # the 10 % outliers go
    assert filtered.pearson > 0.99 > fit.pearson
    assert filtered.G_dscale == pytest.approx(30, rel=0.01)


def test_origin_method_is_the_pooled_median_ratio() -> None:
    preds, gts = _split(n_images=3)
    fit = fit_scale(preds, gts, method="origin")
    x, y, _ = zip(*(image_points(p, g) for p, g in zip(preds, gts, strict=True)), strict=True)
    assert fit.G_dscale == through_origin_slope(np.concatenate(x), np.concatenate(y))
    with pytest.raises(InvalidValueError, match="method"):
        fit_scale(preds, gts, method="ols")  # type: ignore[arg-type]


def test_generator_streams_like_a_list() -> None:
    preds, gts = _split(n_images=5)
    assert fit_scale(iter(preds), (g for g in gts)) == fit_scale(preds, gts)


def test_subsample_beyond_max_points_is_uniform_deterministic_and_bounded() -> None:
    preds, gts = _split()
    full = fit_scale(preds, gts)
    sub = fit_scale(preds, gts, max_points=2000, seed=3)
    assert sub.n_points == full.n_points and sub.n_points_fitted == 2000
    assert sub == fit_scale(iter(preds), iter(gts), max_points=2000, seed=3)
    assert sub.pearson == full.pearson  # computed on every pixel, not the subsample
    assert sub.quantile_error_bound == pytest.approx(math.sqrt(math.log(2e3) / 2000))
    assert sub.G_dscale == pytest.approx(full.G_dscale, rel=0.02)
    assert fit_scale(preds, gts, max_points=2000, seed=4).G_dscale != sub.G_dscale


def test_empty_images_are_counted_and_get_no_per_image_slope() -> None:
    preds, gts = _split(n_images=3)
    gts[1] = np.zeros_like(gts[1])
    fit = fit_scale(preds, gts)
    assert fit.n_images == 3 and fit.n_images_empty == 1
    assert math.isnan(fit.I_dscale[1]) and math.isfinite(fit.I_dscale[0])
    assert fit.I_dscale_mean == pytest.approx(np.mean([fit.I_dscale[0], fit.I_dscale[2]]))


def test_no_valid_pixel_anywhere_is_a_clear_error() -> None:
    with pytest.raises(InvalidValueError, match="no valid pixel in 2 image"):
        fit_scale([np.ones((4, 4))] * 2, [np.zeros((4, 4)), np.full((4, 4), 120.0)])


def test_mismatched_inputs() -> None:
    preds, gts = _split(n_images=3)
    with pytest.raises(ShapeError, match="different numbers of images"):
        fit_scale(preds, gts[:2])
    with pytest.raises(ShapeError, match="differ in shape"):
        fit_scale([preds[0]], [gts[1]])
    bad = preds[0].copy()
    bad[gts[0] > 0] = -1.0
    with pytest.raises(InvalidValueError, match="finite and positive"):
        fit_scale([bad], [gts[0]])


def test_scale_fit_round_trips_through_json() -> None:
    preds, gts = _split(n_images=3)
    gts[2] = np.zeros_like(gts[2])
    fit = fit_scale(preds, gts, max_abs_rel_norm=0.15)
    data = json.loads(json.dumps(fit.to_dict(), allow_nan=False))
    back = ScaleFit.from_dict(data)
    assert back.G_dscale == fit.G_dscale and back.I_dscale[:2] == fit.I_dscale[:2]
    assert math.isnan(back.I_dscale[2])
    with pytest.raises(InvalidValueError, match="missing"):
        ScaleFit.from_dict({"G_dscale": 1.0})


# -- quantile_error_bound against the truth, not its own formula ------------------------------


def _population(n: int, seed: int = 11) -> tuple[np.ndarray, np.ndarray]:
    """One 1×n "image": pred in [0.5, 2.5], GT ≈ 30·pred with 5 % noise, all valid."""
    r = np.random.default_rng(seed)
    x = r.uniform(0.5, 2.5, n)
    y = np.clip(30 * x * (1 + r.normal(0, 0.05, n)), 1.0, 79.0)
    return x[None, :], y[None, :]


def test_origin_bound_holds_at_the_stated_probability_exactly() -> None:
    """The median ratio of a uniform m-subsample has population rank R with
    P(R ≤ r) = P(Hypergeom(N, r, m) ≥ (m+1)/2) — an exact, independent computation of how
    often G_dscale leaves the 0.5 ± bound quantiles; it must be ≤ SUBSAMPLE_DELTA.  A
    simulation through fit_scale (many seeds) must follow that same law."""
    from scipy.stats import hypergeom

    from dsttrain.scale import SUBSAMPLE_DELTA

    n, m = 3000, 201
    pred, gt = _population(n)
    ratios = np.sort(gt[0] / pred[0])
    fit = fit_scale(pred, gt, method="origin", max_points=m, seed=0, per_image=False)
    b = fit.quantile_error_bound
    assert fit.n_points_fitted == m and 0 < b < 0.5

    k = (m + 1) // 2  # the sample median is the k-th smallest of the m drawn

    def p_rank_at_most(r: int) -> float:
        return float(hypergeom.sf(k - 1, n, r, m))

    def p_outside(bound: float) -> float:
        lo = math.ceil(n * (0.5 - bound)) - 1  # R ≤ lo  ⇔  R/N < 0.5 − bound
        hi = math.floor(n * (0.5 + bound))  # R > hi  ⇔  R/N > 0.5 + bound
        return p_rank_at_most(lo) + (1 - p_rank_at_most(hi))

    assert p_outside(b) <= SUBSAMPLE_DELTA
    # and not vacuous: twice the true miss rate is reached within 1.5× of the exact bound
    assert p_outside(b / 1.5) > SUBSAMPLE_DELTA

    # simulation: fit_scale's subsample is uniform, so its ranks follow the hypergeometric law
    ranks = []
    for seed in range(300):
        g = fit_scale(pred, gt, method="origin", max_points=m, seed=seed, per_image=False)
        ranks.append(int(np.searchsorted(ratios, g.G_dscale, side="right")))
    q = np.array(ranks) / n
    assert np.abs(q - 0.5).max() <= b
    b_mid = 0.02  # where the exact miss rate is a sizeable fraction
    want = p_outside(b_mid)
    assert 0.2 < want < 0.8
    assert np.mean(np.abs(q - 0.5) > b_mid) == pytest.approx(want, abs=0.1)


def test_pairwise_bound_holds_in_simulation() -> None:
    """Pairwise: the quantile of G_dscale among all N(N−1)/2 slopes of the full split, over
    many subsample seeds, stays within the bound (the U-statistic Hoeffding bound is loose, so
    none may leave it at 200 seeds)."""
    n, m = 1500, 201
    pred, gt = _population(n, seed=12)
    x, y = pred[0], gt[0]
    i, j = np.triu_indices(n, 1)
    slopes = np.sort((y[j] - y[i]) / (x[j] - x[i]))
    q = []
    bound = math.nan
    for seed in range(200):
        fit = fit_scale(pred, gt, max_points=m, seed=seed, per_image=False)
        bound = fit.quantile_error_bound
        q.append(np.searchsorted(slopes, fit.G_dscale) / slopes.size)
    dev = np.abs(np.array(q) - 0.5)
    assert 0 < bound < 0.5
    assert dev.max() <= bound
    assert dev.std() > 0  # the seeds did draw different subsamples
