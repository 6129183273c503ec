"""The depth-scale factor ``G_dscale``: exact pairwise Theil–Sen and the through-origin slope
(:mod:`~dsttrain.scale.fit`), the slope selection by randomized interval contraction behind
them (``_theil_sen``) and its numba inversion-counting kernels (``_slope_kernels``)."""

from dsttrain.scale.fit import (
    DEFAULT_MAX_POINTS,
    SUBSAMPLE_DELTA,
    Method,
    ScaleFit,
    TheilSenResult,
    fit_scale,
    fit_slope,
    image_points,
    quantile_error_bound,
    theil_sen,
    theil_sen_slope,
    through_origin_slope,
)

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
