"""Figure 4 scatter and the Markdown tables."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from dsttrain.metrics import evaluate_depth
from dsttrain.report import (
    MetricsRow,
    ScaleRow,
    default_x_max,
    metrics_table,
    plot_scale_fit,
    scale_fit_histogram,
    scale_fit_table,
)
from dsttrain.scale import fit_scale, image_points


def _linear_with_outliers(seed: int = 0) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """GT = 30 · pred for 85 % of pixels, the rest predicted 1.5–4× too far."""
    r = np.random.default_rng(seed)
    preds, gts = [], []
    for _ in range(10):
        gt = r.uniform(2, 78, (60, 160))
        gt[r.random(gt.shape) < 0.6] = 0
        pred = gt / 30 * (1 + r.normal(0, 0.02, gt.shape))
        out = r.random(gt.shape) < 0.15
        pred[out] *= r.uniform(1.5, 4, int(out.sum()))
        preds.append(pred)
        gts.append(gt)
    return preds, gts


def test_scatter_png_shows_the_fit_through_the_bulk(tmp_path: Path) -> None:
    preds, gts = _linear_with_outliers()
    fit = fit_scale(preds, gts)
    filtered = fit_scale(preds, gts, max_abs_rel_norm=0.15)
    assert fit.G_dscale == pytest.approx(30, rel=0.02)  # robust to 15 % outliers
    assert filtered.G_dscale == pytest.approx(30, rel=0.005)
    path = plot_scale_fit(preds, gts, fit, tmp_path / "scatter.png", filtered=filtered)
    with Image.open(path) as img:
        assert img.format == "PNG"
        assert img.size[0] > 2 * img.size[1]  # three panels side by side
        pixels = np.asarray(img.convert("RGB")).astype(int)
    red = (pixels[..., 0] > 200) & (pixels[..., 1] < 60) & (pixels[..., 2] < 60)
    assert red.sum() > 1000  # the fitted lines are drawn


def test_scatter_axis_follows_the_applied_fit() -> None:
    """The default prediction axis ends where the filtered (applied) fit's line meets the
    cap, not the all-pixel fit's (a poor one would stretch the axis far past the data)."""
    preds, gts = _linear_with_outliers()
    fit = fit_scale(preds, gts)
    filtered = fit_scale(preds, gts, max_abs_rel_norm=0.15)
    assert default_x_max(filtered) == pytest.approx(1.25 * 80 / filtered.G_dscale)
    assert default_x_max(replace(fit, G_dscale=0.0)) == pytest.approx(100.0)
    assert default_x_max(replace(fit, G_dscale=-3.0)) == pytest.approx(100.0)



def test_scatter_uses_the_applied_fits_axis(tmp_path: Path,
                                            monkeypatch: pytest.MonkeyPatch) -> None:
    """plot_scale_fit asks :func:`default_x_max` for the filtered fit, not the all-pixel one."""
    import dsttrain.report as report

    preds, gts = _linear_with_outliers()
    fit = fit_scale(preds, gts)
    filtered = fit_scale(preds, gts, max_abs_rel_norm=0.15)
    asked: list[object] = []
    monkeypatch.setattr(report, "default_x_max", lambda f: asked.append(f) or 3.0)
    plot_scale_fit(preds, gts, fit, tmp_path / "a.png", filtered=filtered)
    plot_scale_fit(preds, gts, fit, tmp_path / "b.png")
    assert asked == [filtered, fit]


def test_histogram_counts_exactly_the_kept_pixels() -> None:
    preds, gts = _linear_with_outliers(1)
    counts = scale_fit_histogram(preds, gts, x_max=100.0, y_max=80.0, bins=50,
                                 max_abs_rel_norm=0.15)
    kept = sum(image_points(p, g, max_abs_rel_norm=0.15)[0].size
               for p, g in zip(preds, gts, strict=True))
    assert counts.shape == (50, 50) and counts.sum() == kept


def test_metrics_table_has_the_table_1_layout() -> None:
    preds, gts = _linear_with_outliers(2)
    m = evaluate_depth(preds, gts, scale=30.0)
    table = metrics_table([MetricsRow("KITTI", "DDAD9", m), MetricsRow("KITTI", "vKITTI2", m)])
    lines = table.splitlines()
    assert lines[0] == "| Target | Source | ↓AbsRel | ↓AbsRel_norm | scale_ratio |"
    assert lines[2] == (f"| KITTI | DDAD9 | {m.abs_rel:.3f} | {m.abs_rel_norm:.3f} | "
                        f"{m.scale_ratio:.2f}±{m.scale_ratio_std:.2f} |")
    assert lines[3].startswith("|  | vKITTI2 |")  # target written once per group
    wide = metrics_table([MetricsRow("KITTI", "DDAD9", m)], extended=True)
    assert "↑δ<1.25³" in wide.splitlines()[0] and f"{m.rmse:.3f}" in wide


def test_scale_fit_table_has_the_table_2_layout() -> None:
    preds, gts = _linear_with_outliers(3)
    fit = fit_scale(preds, gts)
    filtered = fit_scale(preds, gts, max_abs_rel_norm=0.15)
    row = scale_fit_table([ScaleRow("KITTI", fit, filtered)]).splitlines()[2]
    cells = [c.strip() for c in row.strip("|").split("|")]
    assert cells[0] == "KITTI"
    assert cells[2] == f"{fit.G_dscale:.1f}" and cells[6] == f"{filtered.G_dscale:.1f}"
    assert cells[4] == f"{100 * filtered.remaining_fraction:.1f}%"
