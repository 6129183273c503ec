"""Depth-scale fitting: exact Theil–Sen slopes at millions of points, and ``G_dscale``.

The paper models ``depth_GT ≅ G_dscale · depth_pred`` and fits ``G_dscale`` with "the
Theil–Sen regressor [...] the median of the slopes of all lines that are defined by each two
points" over the whole source test split (x = predicted up-to-scale depth, y = GT depth).

Two estimators, both zero-intercept in use:

* :func:`theil_sen_slope` — the *pairwise* slope: the median of ``(y_j−y_i)/(x_j−x_i)`` over all
  pairs with ``x_i ≠ x_j``, exactly the number ``scipy.stats.theilslopes(y, x)`` returns (mean
  of the two middle slopes for an even count).  This is what the paper's wording describes.  It
  ignores any intercept of the data (the slope is the same with or without an offset).
* :func:`through_origin_slope` — ``median(y_i/x_i)``, what scikit-learn's ``TheilSenRegressor``
  with ``fit_intercept=False`` computes on one feature.  It forces the line through the origin,
  so an offset in the data pulls the slope; it is the relative-L1 fit of ``y`` by ``G·x``.

How :func:`theil_sen_slope` avoids the n² pairs: sort the points by x (ties by y).  For a slope
``s`` let ``r_i = y_i − s·x_i``.  A pair ``i < j`` with ``x_i < x_j`` has slope below ``s``
exactly when ``r_i > r_j`` (and equal to ``s`` when ``r_i = r_j``); pairs with equal x never
invert because ``r`` then follows y.  So "how many slopes are below s" is the number of
inversions of ``r`` — an argsort plus one radix pass, O(n log n) — and the pairs with slopes in
``[lo, hi)`` are the pairs whose order differs between ``r(lo)`` and ``r(hi)``: the inversions
of ``r(hi)`` in the sequence sorted by ``r(lo)``.  The selection is randomized interval
contraction (Matoušek 1991; Dillencourt, Mount & Netanyahu 1992): draw a uniform sample of the
slopes inside the current interval (random inversion indices), take sample order statistics a
few standard deviations either side of the target rank as the new interval, count exactly at the
two new ends, repeat; once the interval holds a few slopes per point, write them all out and
select.  Expected O(n log n) time, O(n) memory; deterministic for a ``seed`` (the result does not
depend on it, only the running time).  Interval ends may be open or closed, so a run of equal
slopes never stalls the contraction.

Floating point: slopes are compared through ``y − s·x`` in float64, so a slope within about
``1e-16·(|y| + |s·x|)/|x_j − x_i|`` of an interval end can be counted on the wrong side of it.
The selected value is still exact whenever the target is not that close to an end, which the
random ends make overwhelmingly likely; the only realistic exception is points whose x differ in
the last bits, where the two estimates can differ at that relative level.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from dstdata.errors import InvalidValueError, ShapeError
from dsttrain.scale._theil_sen import Pool, select

__all__ = [
    "DEFAULT_MAX_POINTS",
    "SUBSAMPLE_DELTA",
    "Method",
    "ScaleFit",
    "TheilSenResult",
    "fit_scale",
    "fit_slope",
    "image_points",
    "quantile_error_bound",
    "theil_sen",
    "theil_sen_slope",
    "through_origin_slope",
]

log = logging.getLogger(__name__)

Method = Literal["pairwise", "origin"]
F64 = NDArray[np.float64]

DEFAULT_MAX_POINTS = 16_000_000
"""Pooled points :func:`fit_scale` holds for an exact fit; more are uniformly subsampled."""

SUBSAMPLE_DELTA = 1e-3
"""Failure probability behind :attr:`ScaleFit.quantile_error_bound`."""


# --------------------------------------------------------------------------------------------
# inputs


def _points(x: ArrayLike, y: ArrayLike) -> tuple[F64, F64]:
    """Both arrays as flat float64, same size, all finite; raises ShapeError / InvalidValueError."""
    xa = np.asarray(x, dtype=np.float64)
    ya = np.asarray(y, dtype=np.float64)
    if xa.shape != ya.shape:
        raise ShapeError(
            f"x and y must have the same shape, got x {xa.shape} and y {ya.shape}",
            actual=ya.shape, expected=xa.shape,
        )
    xa, ya = xa.ravel(), ya.ravel()
    for name, arr in (("x", xa), ("y", ya)):
        bad = np.flatnonzero(~np.isfinite(arr))
        if bad.size:
            raise InvalidValueError(
                f"{name} has {bad.size} non-finite value(s), first {arr[bad[0]]!r} at index "
                f"{bad[0]}; drop invalid pixels before fitting"
            )
    return xa, ya


# --------------------------------------------------------------------------------------------
# public estimators


@dataclass(frozen=True)
class TheilSenResult:
    """Pairwise Theil–Sen slope and Sen's (1968) confidence interval, as scipy computes them.

    ``low_slope``/``high_slope`` are NaN where scipy returns NaN (too few pairs).
    """

    slope: float
    low_slope: float
    high_slope: float
    confidence: float
    n_points: int
    n_pairs: int


def _pool(x: ArrayLike, y: ArrayLike) -> Pool:
    xa, ya = _points(x, y)
    pool = Pool(xa, ya)
    if pool.n_pairs == 0:
        raise InvalidValueError(
            f"no pair of points with different x among {pool.n} point(s): the pairwise slope "
            "is undefined (all x equal, or fewer than 2 points)"
        )
    return pool


def _median_of(pool: Pool, seed: int) -> float:
    n_pairs = pool.n_pairs
    if n_pairs % 2:
        return select(pool, [n_pairs // 2], seed)[0]
    a, b = select(pool, [n_pairs // 2 - 1, n_pairs // 2], seed)
    return float(np.mean([a, b]))


def theil_sen_slope(x: ArrayLike, y: ArrayLike, *, seed: int = 0) -> float:
    """Exact pairwise Theil–Sen slope of ``y`` on ``x``: median of all ``(y_j−y_i)/(x_j−x_i)``.

    Args:
        x: (n,) or any shape, abscissae (for ``G_dscale``: predicted up-to-scale depth).
        y: same shape as ``x``, ordinates (GT depth, metres).
        seed: seeds the random interval ends; the result does not depend on it.

    Returns:
        The median slope over all pairs with ``x_i ≠ x_j`` (mean of the two middle slopes when
        their number is even) — ``scipy.stats.theilslopes(y, x).slope`` without its n² memory.

    Raises:
        ShapeError: ``x`` and ``y`` differ in shape.
        InvalidValueError: a non-finite value, or no pair with different x (n < 2, all x equal).
    """
    return _median_of(_pool(x, y), seed)


def theil_sen(x: ArrayLike, y: ArrayLike, *, confidence: float = 0.95, seed: int = 0
              ) -> TheilSenResult:
    """:func:`theil_sen_slope` plus scipy's confidence interval (Sen 1968, eq. 2.6, with ties).

    The interval ends are two more exact order statistics, so this costs about three times
    :func:`theil_sen_slope`.  ``confidence`` is scipy's ``alpha`` (0.95 or 0.05 both mean 95 %).
    """
    pool = _pool(x, y)
    slope = _median_of(pool, seed)
    alpha = 1.0 - confidence if confidence > 0.5 else confidence
    from scipy.stats import norm  # local: scipy.stats is slow to import

    z = float(norm.ppf(alpha / 2.0))
    ny = pool.n
    xreps = [int(k) for k in pool.x_groups if k > 1]
    _, ycounts = np.unique(pool.ys, return_counts=True)
    yreps = [int(k) for k in ycounts if k > 1]
    sigsq = 1 / 18.0 * (ny * (ny - 1) * (2 * ny + 5)
                        - sum(k * (k - 1) * (2 * k + 5) for k in xreps)
                        - sum(k * (k - 1) * (2 * k + 5) for k in yreps))
    low = high = math.nan
    if sigsq >= 0:
        sigma = math.sqrt(sigsq)
        nt = pool.n_pairs
        upper_rank = min(int(np.round((nt - z * sigma) / 2.0)), nt - 1)
        lower_rank = max(int(np.round((nt + z * sigma) / 2.0)) - 1, 0)
        if lower_rank <= nt - 1:
            low = select(pool, [lower_rank], seed)[0]
            high = select(pool, [upper_rank], seed)[0]
    return TheilSenResult(slope=slope, low_slope=low, high_slope=high, confidence=confidence,
                          n_points=pool.n, n_pairs=pool.n_pairs)


def through_origin_slope(x: ArrayLike, y: ArrayLike) -> float:
    """Median of the ratios ``y_i / x_i``: the line through the origin, robustly.

    This is what ``sklearn.linear_model.TheilSenRegressor(fit_intercept=False)`` computes on
    one feature (over at most 10⁴ random draws when n > 10⁴; here over all points).  It is *not*
    the pairwise Theil–Sen slope the paper describes (:func:`theil_sen_slope`): it assumes the
    relation passes through the origin and is the minimiser of ``Σ|y_i − G·x_i| / |x_i|``.

    Args:
        x: (n,) predicted depth, no zeros.
        y: same shape, GT depth.

    Raises:
        ShapeError, InvalidValueError: shapes differ, non-finite values, a zero x, or no points.
    """
    xa, ya = _points(x, y)
    if xa.size == 0:
        raise InvalidValueError("through_origin_slope needs at least one point, got none")
    zero = np.flatnonzero(xa == 0)
    if zero.size:
        raise InvalidValueError(
            f"x is 0 at {zero.size} point(s), first index {zero[0]}: y/x is undefined; "
            "predicted depths must be positive"
        )
    return float(np.median(ya / xa))


# --------------------------------------------------------------------------------------------
# G_dscale / I_dscale over a split


def image_points(
    pred: ArrayLike, gt: ArrayLike, *, min_depth: float = 1e-3, cap: float = 80.0,
    max_abs_rel_norm: float | None = None,
) -> tuple[F64, F64, int]:
    """The (pred, gt) pixel pairs of one image that a scale fit uses.

    Args:
        pred: (H, W) (any shape) predicted up-to-scale depth.
        gt: same shape, GT depth in metres; ``0``/NaN = no measurement.
        min_depth, cap: valid GT is ``min_depth < gt < cap`` (metres).
        max_abs_rel_norm: if given, keep only pixels with ``|α·pred − gt| / gt`` below it, where
            ``α = median(gt) / median(pred)`` over the image's valid pixels (the paper's
            ``AbsRel_norm < 15 %`` filter is ``0.15``).

    Returns:
        ``(x, y, n_valid)``: flat float64 predictions and GT of the kept pixels, and the number
        of valid pixels before the filter.

    Raises:
        ShapeError: shapes differ.  InvalidValueError: a prediction at a valid pixel is not
        finite and positive.
    """
    p = np.asarray(pred, dtype=np.float64)
    g = np.asarray(gt, dtype=np.float64)
    if p.shape != g.shape:
        raise ShapeError(f"prediction {p.shape} and GT {g.shape} differ in shape; resize the "
                         "prediction to the GT size first", actual=p.shape, expected=g.shape)
    with np.errstate(invalid="ignore"):
        valid = (g > min_depth) & (g < cap)
    x, y = p[valid], g[valid]
    bad = ~(np.isfinite(x) & (x > 0))
    if bad.any():
        raise InvalidValueError(f"{int(bad.sum())} prediction(s) at valid GT pixels are not "
                                f"finite and positive (first {x[bad][0]!r})")
    n_valid = int(x.size)
    if max_abs_rel_norm is not None and n_valid:
        alpha = np.median(y) / np.median(x)
        keep = np.abs(alpha * x - y) / y < max_abs_rel_norm
        x, y = x[keep], y[keep]
    return x, y, n_valid


@dataclass(frozen=True)
class ScaleFit:
    """``G_dscale`` and its companions over a split (the columns of the paper's Table 2).

    Attributes:
        method: ``"pairwise"`` (Theil–Sen, the paper's wording) or ``"origin"`` (median ratio).
        G_dscale: slope fitted on all pooled pixels of all images (metres per predicted unit).
        I_dscale: the same fit per image, in input order; NaN for an image it cannot be fitted
            on (no kept pixel, or all predictions equal for ``pairwise``).
        I_dscale_mean, I_dscale_std: mean and population std (ddof 0) of the finite I_dscale.
        pearson: Pearson coefficient of the pooled (pred, GT) pixels (all of them).
        n_points: pooled pixels after the filters.  n_points_fitted: pixels the G_dscale fit
            used (smaller only when subsampled).
        n_images: images read.  n_images_empty: images without a kept pixel.
        remaining_fraction: kept / valid pixels (1 without ``max_abs_rel_norm``).
        quantile_error_bound: 0 for an exact fit; after subsampling, with probability at least
            ``1 − SUBSAMPLE_DELTA`` G_dscale lies between the ``0.5 ± bound`` quantiles of the
            full split's slopes (pairwise) or ratios (origin).
    """

    method: Method
    G_dscale: float
    I_dscale: tuple[float, ...]
    I_dscale_mean: float
    I_dscale_std: float
    pearson: float
    n_points: int
    n_points_fitted: int
    n_images: int
    n_images_empty: int
    remaining_fraction: float
    max_abs_rel_norm: float | None
    quantile_error_bound: float
    min_depth: float
    cap: float

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (NaN as None)."""
        out: dict[str, Any] = {}
        for name in self.__dataclass_fields__:
            value = getattr(self, name)
            if isinstance(value, tuple):
                value = [None if math.isnan(v) else v for v in value]
            elif isinstance(value, float) and math.isnan(value):
                value = None
            out[name] = value
        return out

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> ScaleFit:
        """Inverse of :meth:`to_dict`; raises InvalidValueError on missing or unknown keys."""
        names = set(cls.__dataclass_fields__)
        if set(data) != names:
            raise InvalidValueError(f"a scale fit needs exactly the keys {sorted(names)}; "
                                    f"missing {sorted(names - set(data))}, unknown "
                                    f"{sorted(set(data) - names)}")
        values = dict(data)
        values["I_dscale"] = tuple(math.nan if v is None else float(v) for v in data["I_dscale"])
        for name in ("I_dscale_mean", "I_dscale_std", "pearson", "G_dscale"):
            values[name] = math.nan if data[name] is None else float(data[name])
        return cls(**values)


def fit_slope(x: ArrayLike, y: ArrayLike, method: Method = "pairwise", *, seed: int = 0
              ) -> float:
    """The zero-intercept slope of ``y`` on ``x`` by ``method`` (see the module docstring)."""
    if method == "pairwise":
        return theil_sen_slope(x, y, seed=seed)
    if method == "origin":
        return through_origin_slope(x, y)
    raise InvalidValueError(f"method must be 'pairwise' or 'origin', got {method!r}")


@dataclass
class _Moments:
    """Streaming first and second moments of (x, y), merged per image (Chan et al.)."""

    n: int = 0
    mx: float = 0.0
    my: float = 0.0
    sxx: float = 0.0
    syy: float = 0.0
    sxy: float = 0.0

    def add(self, x: F64, y: F64) -> None:
        k = x.size
        if k == 0:
            return
        mx, my = float(x.mean()), float(y.mean())
        dx, dy = x - mx, y - my
        total = self.n + k
        ex, ey = mx - self.mx, my - self.my
        self.sxx += float(dx @ dx) + ex * ex * self.n * k / total
        self.syy += float(dy @ dy) + ey * ey * self.n * k / total
        self.sxy += float(dx @ dy) + ex * ey * self.n * k / total
        self.mx += ex * k / total
        self.my += ey * k / total
        self.n = total

    def pearson(self) -> float:
        den = math.sqrt(self.sxx * self.syy)
        return self.sxy / den if den > 0 else math.nan


@dataclass
class _Pooled:
    """Pooled points, reduced to a uniform random subset of ``limit`` once there are more.

    Every point gets a uniform key; the subset is the ``limit`` smallest keys (a bottom-k
    sample: uniform without replacement, and the same for a given seed however the stream is
    cut into images).
    """

    limit: int
    rng: np.random.Generator
    xs: list[F64] = field(default_factory=list)
    ys: list[F64] = field(default_factory=list)
    us: list[F64] = field(default_factory=list)
    held: int = 0
    seen: int = 0

    def add(self, x: F64, y: F64) -> None:
        self.xs.append(x)
        self.ys.append(y)
        self.us.append(self.rng.random(x.size))
        self.held += x.size
        self.seen += x.size
        if self.held > 2 * self.limit:
            self._shrink()

    def _shrink(self) -> None:
        x, y, u = (np.concatenate(a) for a in (self.xs, self.ys, self.us))
        if x.size > self.limit:
            keep = np.argpartition(u, self.limit - 1)[: self.limit]
            x, y, u = x[keep], y[keep], u[keep]
        self.xs, self.ys, self.us = [x], [y], [u]
        self.held = x.size

    def points(self) -> tuple[F64, F64]:
        self._shrink()
        return self.xs[0], self.ys[0]


def quantile_error_bound(method: Method, fitted: int, seen: int) -> float:
    """Hoeffding (U-statistic, pairwise) or DKW (origin) bound on the median's quantile error."""
    if fitted >= seen:
        return 0.0
    effective = fitted // 2 if method == "pairwise" else fitted
    return math.sqrt(math.log(2 / SUBSAMPLE_DELTA) / (2 * max(effective, 1)))


def _images(data: Iterable[ArrayLike] | NDArray[Any]) -> Iterable[ArrayLike]:
    return [data] if isinstance(data, np.ndarray) else data


def fit_scale(
    pred: Iterable[ArrayLike], gt: Iterable[ArrayLike], *, per_image: bool = True,
    max_abs_rel_norm: float | None = None, method: Method = "pairwise",
    min_depth: float = 1e-3, cap: float = 80.0, max_points: int = DEFAULT_MAX_POINTS,
    seed: int = 0,
) -> ScaleFit:
    """Fit ``G_dscale`` (GT on prediction, zero intercept) over a split, and ``I_dscale``.

    Args:
        pred: per-image predicted up-to-scale depth maps, any iterable (a generator streams the
            split: one image is in memory at a time besides the pooled pixels); a single
            ndarray is one image.
        gt: the matching GT depth maps (metres), same order and shapes.
        per_image: also fit each image (``I_dscale``); otherwise those fields are NaN/empty.
        max_abs_rel_norm: the optional per-pixel ``AbsRel_norm`` filter (``0.15`` in the paper),
            see :func:`image_points`.
        method: ``"pairwise"`` or ``"origin"``.
        min_depth, cap: valid GT range (metres).
        max_points: pooled pixels kept for an exact fit; beyond that, G_dscale is fitted on a
            uniform subsample of this size and ``quantile_error_bound`` says how far off it can
            be.  Pearson, counts and I_dscale always use every pixel.
        seed: seeds the subsample and the Theil–Sen interval ends.

    Raises:
        ShapeError: the two iterables differ in length, or an image pair in shape.
        InvalidValueError: no valid pixel at all, bad predictions, or an unknown method.
    """
    if method not in ("pairwise", "origin"):
        raise InvalidValueError(f"method must be 'pairwise' or 'origin', got {method!r}")
    rng = np.random.default_rng(seed)
    pooled = _Pooled(max_points, rng)
    moments = _Moments()
    per: list[float] = []
    n_images = n_empty = n_valid = 0
    sentinel = object()
    pred_it, gt_it = iter(_images(pred)), iter(_images(gt))
    while True:
        p, g = next(pred_it, sentinel), next(gt_it, sentinel)
        if p is sentinel or g is sentinel:
            if p is not g:
                raise ShapeError(f"pred and gt hold different numbers of images (one ended "
                                 f"after {n_images})")
            break
        x, y, valid = image_points(p, g, min_depth=min_depth, cap=cap,  # type: ignore[arg-type]
                                   max_abs_rel_norm=max_abs_rel_norm)
        n_images += 1
        n_valid += valid
        n_empty += x.size == 0
        if per_image:
            per.append(_image_slope(x, y, method, n_images - 1, seed))
        pooled.add(x, y)
        moments.add(x, y)
    if pooled.seen == 0:
        raise InvalidValueError(f"no valid pixel in {n_images} image(s) (GT in "
                                f"({min_depth}, {cap}) m{' after the filter' * bool(n_valid)})")
    x, y = pooled.points()
    finite = np.asarray([v for v in per if math.isfinite(v)])
    return ScaleFit(
        method=method, G_dscale=fit_slope(x, y, method, seed=seed), I_dscale=tuple(per),
        I_dscale_mean=float(finite.mean()) if finite.size else math.nan,
        I_dscale_std=float(finite.std()) if finite.size else math.nan,
        pearson=moments.pearson(), n_points=pooled.seen, n_points_fitted=int(x.size),
        n_images=n_images, n_images_empty=n_empty,
        remaining_fraction=pooled.seen / n_valid, max_abs_rel_norm=max_abs_rel_norm,
        quantile_error_bound=quantile_error_bound(method, int(x.size), pooled.seen),
        min_depth=min_depth, cap=cap,
    )


def _image_slope(x: F64, y: F64, method: Method, index: int, seed: int) -> float:
    """I_dscale of one image, NaN (logged) where the method has nothing to fit."""
    if x.size == 0 or (method == "pairwise" and np.all(x == x[0])):
        log.info("image %d: no I_dscale (%d kept pixel(s), all predictions equal or none)",
                 index, x.size)
        return math.nan
    return fit_slope(x, y, method, seed=seed)
