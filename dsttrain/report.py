"""Figures and tables in the paper's layout: the GT-vs-prediction scatter (Figure 4) and
Markdown tables of metrics (Table 1 and its supplementary extension) and of scale fits (Table 2).

The scatter has millions of points, so it is a 2-D histogram with a logarithmic colour scale,
accumulated image by image (the data are streamed, never pooled), with the fitted lines on top.
Figures are drawn on a bare :class:`matplotlib.figure.Figure` (Agg rendering, no pyplot and no
global backend state), so plotting works on headless machines and in threads.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.colors import LogNorm
from matplotlib.figure import Figure
from numpy.typing import ArrayLike, NDArray

from dsttrain.metrics import DepthMetrics
from dsttrain.scale import ScaleFit, image_points

__all__ = [
    "MetricsRow",
    "ScaleRow",
    "default_x_max",
    "metrics_table",
    "plot_scale_fit",
    "scale_fit_histogram",
    "scale_fit_table",
]


def scale_fit_histogram(
    pred: Iterable[ArrayLike], gt: Iterable[ArrayLike], *, x_max: float, y_max: float,
    bins: int = 300, min_depth: float = 1e-3, cap: float = 80.0,
    max_abs_rel_norm: float | None = None,
) -> NDArray[np.float64]:
    """Counts (bins, bins) of the fit's (pred, GT) pixels on ``[0, x_max] × [0, y_max]``.

    Row index is the prediction bin, column the GT bin (``np.histogram2d`` layout); pixels are
    the ones :func:`dsttrain.scale.image_points` keeps, so the filter matches the fit.
    """
    counts = np.zeros((bins, bins))
    ranges = [[0.0, x_max], [0.0, y_max]]
    for p, g in zip(pred, gt, strict=True):
        x, y, _ = image_points(p, g, min_depth=min_depth, cap=cap,
                               max_abs_rel_norm=max_abs_rel_norm)
        counts += np.histogram2d(x, y, bins=bins, range=ranges)[0]
    return counts


def _panel(ax: Any, counts: NDArray[np.float64], x_max: float, y_max: float,
           title: str) -> None:
    shown = np.where(counts > 0, counts, np.nan).T
    vmax = max(float(counts.max()), 2.0)
    ax.imshow(shown, origin="lower", extent=(0, x_max, 0, y_max), aspect="auto",
              cmap="viridis", norm=LogNorm(vmin=1, vmax=vmax), interpolation="nearest")
    ax.set_xlim(0, x_max)
    ax.set_ylim(0, y_max)
    ax.set_xlabel("predicted up-to-scale depth")
    ax.set_ylabel("GT depth [m]")
    ax.set_title(title, fontsize=9)


def default_x_max(fit: ScaleFit) -> float:
    """The scatter's prediction-axis end: ``1.25 · cap / G_dscale``, where the line of the
    applied fit (the filtered one when there is one) meets the GT cap, so a few far outliers
    do not squash the plot — and a poor all-pixel fit (its G far below the filtered one's, as
    under a naive FOV) does not stretch the axis to ten times the data.  ``1.25 · cap`` when
    ``G_dscale <= 0`` (no real relation: still show the data)."""
    x_end = 1.25 * fit.cap / fit.G_dscale if fit.G_dscale > 0 else math.inf
    return x_end if math.isfinite(x_end) else 1.25 * fit.cap


def plot_scale_fit(
    pred: Sequence[ArrayLike], gt: Sequence[ArrayLike], fit: ScaleFit, path: str | Path, *,
    filtered: ScaleFit | None = None, bins: int = 300, x_max: float | None = None,
) -> Path:
    """Save the paper's Figure 4 for one split as a PNG; returns the path.

    Panels: (A) all pixels with the fitted line ``GT = G_dscale·pred`` (red); (B) the pixels
    kept by the ``AbsRel_norm`` filter of ``filtered`` with its line (only when given); (C) the
    per-image lines ``GT = I_dscale·pred`` (green) over the data of the last panel's fit.

    Args:
        pred, gt: the per-image arrays the fits were made from (read once per panel).
        fit: the fit on all predictions.  filtered: the fit with ``max_abs_rel_norm`` set.
        x_max: prediction axis end; default :func:`default_x_max`.
    """
    fits = [fit] if filtered is None else [fit, filtered]
    y_max = fit.cap
    x_end = x_max if x_max is not None else default_x_max(fits[-1])
    fig = Figure(figsize=(4.6 * (len(fits) + 1), 4.2))
    axes = fig.subplots(1, len(fits) + 1, squeeze=False)
    line_x = np.array([0.0, x_end])
    counts = np.zeros((bins, bins))
    for ax, f, letter in zip(axes[0], fits, "AB", strict=False):
        counts = scale_fit_histogram(pred, gt, x_max=x_end, y_max=y_max, bins=bins,
                                     min_depth=f.min_depth, cap=f.cap,
                                     max_abs_rel_norm=f.max_abs_rel_norm)
        kept = "all pixels" if f.max_abs_rel_norm is None else (
            f"AbsRel_norm < {f.max_abs_rel_norm:g}: {100 * f.remaining_fraction:.1f} % kept")
        _panel(ax, counts, x_end, y_max, f"({letter}) {kept}\nG_dscale = {f.G_dscale:.4g} "
               f"({f.method}), Pearson {f.pearson:.3f}")
        ax.plot(line_x, f.G_dscale * line_x, color="red", lw=1.5, label="G_dscale fit")
        ax.legend(loc="upper left", fontsize=8)
    last = fits[-1]
    ax = axes[0][len(fits)]
    _panel(ax, counts, x_end, y_max, f"(C) per-image fits: I_dscale = {last.I_dscale_mean:.4g}"
           f" ± {last.I_dscale_std:.3g} ({sum(map(math.isfinite, last.I_dscale))} images)")
    for slope in last.I_dscale:
        if math.isfinite(slope):
            ax.plot(line_x, slope * line_x, color="limegreen", lw=0.6, alpha=0.5)
    ax.plot(line_x, last.G_dscale * line_x, color="red", lw=1.2)
    fig.tight_layout()
    out = Path(path)
    fig.savefig(out, dpi=120)
    return out


@dataclass(frozen=True)
class MetricsRow:
    """One row of a metrics table: target and source dataset names and their metrics."""

    target: str
    source: str
    metrics: DepthMetrics


@dataclass(frozen=True)
class ScaleRow:
    """One row of Table 2: a split's fit on all predictions and on the filtered ones."""

    target: str
    fit: ScaleFit
    filtered: ScaleFit


def _ratio(m: DepthMetrics) -> str:
    return f"{m.scale_ratio:.2f}±{m.scale_ratio_std:.2f}"


def metrics_table(rows: Sequence[MetricsRow], *, extended: bool = False) -> str:
    """Markdown table in the layout of the paper's Table 1 (Target, Source, AbsRel,
    AbsRel_norm, scale_ratio); ``extended`` adds SqRel, RMSE, RMSE_log and the δ columns as in
    the supplementary tables."""
    head = ["Target", "Source", "↓AbsRel", "↓AbsRel_norm"]
    if extended:
        head += ["↓SqRel", "↓RMSE", "↓RMSE_log", "↑δ<1.25", "↑δ<1.25²", "↑δ<1.25³"]
    head.append("scale_ratio")
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    previous = None
    for row in rows:
        m = row.metrics
        cells = [row.target if row.target != previous else "", row.source,
                 f"{m.abs_rel:.3f}", f"{m.abs_rel_norm:.3f}"]
        if extended:
            cells += [f"{m.sq_rel:.3f}", f"{m.rmse:.3f}", f"{m.rmse_log:.3f}",
                      f"{m.delta1:.3f}", f"{m.delta2:.3f}", f"{m.delta3:.3f}"]
        cells.append(_ratio(m))
        lines.append("| " + " | ".join(cells) + " |")
        previous = row.target
    return "\n".join(lines) + "\n"


def scale_fit_table(rows: Sequence[ScaleRow]) -> str:
    """Markdown table in the layout of the paper's Table 2 (all predictions | filtered)."""
    head = ["Target", "I_dscale", "G_dscale", "↑Pearson", "Remaining pixels",
            "I_dscale (filtered)", "G_dscale (filtered)", "↑Pearson (filtered)"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for row in rows:
        a, b = row.fit, row.filtered
        lines.append("| " + " | ".join([
            row.target, f"{a.I_dscale_mean:.1f}±{a.I_dscale_std:.1f}", f"{a.G_dscale:.1f}",
            f"{a.pearson:.2f}", f"{100 * b.remaining_fraction:.1f}%",
            f"{b.I_dscale_mean:.1f}±{b.I_dscale_std:.1f}", f"{b.G_dscale:.1f}",
            f"{b.pearson:.2f}",
        ]) + " |")
    return "\n".join(lines) + "\n"
