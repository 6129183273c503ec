"""``dsttrain fit-scale`` and ``dsttrain evaluate`` on npz files."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from dsttrain.cli import NpzImages, main
from dsttrain.metrics import evaluate_depth
from dsttrain.scale import fit_scale


@pytest.fixture
def split(tmp_path: Path) -> tuple[Path, Path, list[np.ndarray], list[np.ndarray]]:
    """P.npz / G.npz with 12 images of two sizes, stored as arr_0 … arr_11."""
    r = np.random.default_rng(0)
    preds, gts = [], []
    for i in range(12):
        gt = r.uniform(2, 78, (40, 90) if i % 2 else (45, 80))
        gt[r.random(gt.shape) < 0.5] = 0
        pred = gt / 25 * (1 + r.normal(0, 0.03, gt.shape))
        pred[r.random(gt.shape) < 0.1] *= 3
        preds.append(pred)
        gts.append(gt)
    np.savez(tmp_path / "P.npz", *preds)
    np.savez(tmp_path / "G.npz", *gts)
    return tmp_path / "P.npz", tmp_path / "G.npz", preds, gts


def test_images_come_in_natural_key_order(split: tuple[Path, Path, list, list]) -> None:
    images = NpzImages(split[0])
    assert images.keys[:3] == ["arr_0", "arr_1", "arr_2"] and images.keys[-1] == "arr_11"
    assert np.array_equal(images[10], split[2][10])
    images.close()


def test_fit_scale_writes_fit_and_plot(split: tuple[Path, Path, list, list], tmp_path: Path,
                                       capsys: pytest.CaptureFixture[str]) -> None:
    p, g, preds, gts = split
    out, plot = tmp_path / "fit.json", tmp_path / "scatter.png"
    assert main(["fit-scale", "--pred", str(p), "--gt", str(g), "--filter", "0.15",
                 "--out", str(out), "--plot", str(plot)]) == 0
    data = json.loads(out.read_text())
    filtered = fit_scale(preds, gts, max_abs_rel_norm=0.15)
    assert data["G_dscale"] == filtered.G_dscale == data["filtered"]["G_dscale"]
    assert data["all"]["G_dscale"] == fit_scale(preds, gts).G_dscale
    assert data["method"] == "pairwise" and len(data["all"]["I_dscale"]) == 12
    assert plot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "G_dscale =" in capsys.readouterr().out


def test_fit_scale_origin_without_filter(split: tuple[Path, Path, list, list],
                                         tmp_path: Path) -> None:
    p, g, preds, gts = split
    out = tmp_path / "fit.json"
    assert main(["fit-scale", "--pred", str(p), "--gt", str(g), "--method", "origin",
                 "--filter", "none", "--out", str(out)]) == 0
    data = json.loads(out.read_text())
    assert data["filtered"] is None
    assert data["G_dscale"] == fit_scale(preds, gts, method="origin").G_dscale
    # the default is the paper's filter, as dsttrain run's: G_dscale is the filtered fit
    assert main(["fit-scale", "--pred", str(p), "--gt", str(g), "--method", "origin",
                 "--out", str(out)]) == 0
    data = json.loads(out.read_text())
    assert data["filtered"]["remaining_fraction"] < 1
    assert data["G_dscale"] == data["filtered"]["G_dscale"] == fit_scale(
        preds, gts, method="origin", max_abs_rel_norm=0.15).G_dscale


def test_evaluate_with_fit_json_and_median_scaling(split: tuple[Path, Path, list, list],
                                                   tmp_path: Path) -> None:
    p, g, preds, gts = split
    fit = tmp_path / "fit.json"
    fit.write_text(json.dumps({"G_dscale": 25.0}))
    out = tmp_path / "metrics.json"
    assert main(["evaluate", "--pred", str(p), "--gt", str(g), "--scale", str(fit),
                 "--crop", "garg", "--cap", "70", "--out", str(out)]) == 0
    data = json.loads(out.read_text())
    ref = evaluate_depth(preds, gts, scale=25.0, crop="garg", cap=70.0)
    assert data["abs_rel"] == ref.abs_rel and data["scale"] == 25.0 and data["cap"] == 70.0
    assert main(["evaluate", "--pred", str(p), "--gt", str(g), "--median-scaling",
                 "--out", str(out)]) == 0
    data = json.loads(out.read_text())
    assert data["scaling"] == "median"
    assert data["abs_rel"] == evaluate_depth(preds, gts, median_scaling=True).abs_rel


def test_scale_and_median_scaling_exclude_each_other(split: tuple[Path, Path, list, list],
                                                    tmp_path: Path) -> None:
    p, g, _, _ = split
    with pytest.raises(SystemExit) as exc:
        main(["evaluate", "--pred", str(p), "--gt", str(g), "--scale", "f.json",
              "--median-scaling", "--out", str(tmp_path / "m.json")])
    assert exc.value.code == 2


def test_errors_print_type_and_message(split: tuple[Path, Path, list, list], tmp_path: Path,
                                       capsys: pytest.CaptureFixture[str]) -> None:
    p, g, preds, _ = split
    np.savez(tmp_path / "few.npz", *preds[:3])
    out = str(tmp_path / "m.json")
    assert main(["evaluate", "--pred", str(tmp_path / "few.npz"), "--gt", str(g),
                 "--out", out]) == 2  # a usage error
    assert capsys.readouterr().err.startswith("UsageError: ")
    assert main(["evaluate", "--pred", str(tmp_path / "nope.npz"), "--gt", str(g),
                 "--out", out]) == 1
    assert capsys.readouterr().err.startswith("MissingFileError: ")
    with pytest.raises(SystemExit) as exc:  # refused by argparse: tests/test_cli_args.py
        main(["fit-scale", "--pred", str(p), "--gt", str(g), "--filter", "-1", "--out", out])
    assert exc.value.code == 2 and "--filter" in capsys.readouterr().err
    bad = tmp_path / "bad.json"
    bad.write_text('{"scale": 3}')
    assert main(["evaluate", "--pred", str(p), "--gt", str(g), "--scale", str(bad),
                 "--out", out]) == 1
    assert capsys.readouterr().err.startswith("InvalidValueError: ")
    np.savez(tmp_path / "zeros.npz", *[np.zeros_like(x) for x in preds])
    assert main(["evaluate", "--pred", str(p), "--gt", str(tmp_path / "zeros.npz"),
                 "--out", out]) == 1
    assert "none of the 12 image(s)" in capsys.readouterr().err
