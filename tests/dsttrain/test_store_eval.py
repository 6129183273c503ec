"""``dsttrain fit-scale`` / ``evaluate`` on store domains equal the ``.npz`` path on the same
arrays, and ``--native`` scores a derived domain exactly as its native frames."""

from __future__ import annotations

import csv
import json
from dataclasses import replace
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest

from dstdata.adjust import adjust_domain
from dstdata.store import Store, create_store, spec_for_frames, write_frames
from dstdata.store.layers import write_layer
from dstdata.testing import make_frame
from dstdata.types import Frame, Intrinsics
from dsttrain.cli import main
from dsttrain.metrics import evaluate_depth
from dsttrain.store_eval import evaluate_store, map_to_native

CANVAS = (96, 64)  # W, H
SMALL = (80, 48)  # frames 1 and 4 are this real size
G_TRUE = 23.0


def _frames() -> list[Frame]:
    """Six frames of two splits; a ``valid`` array with a zero band over real depth."""
    out = []
    for i in range(6):
        size = SMALL if i in (1, 4) else CANVAS
        f = make_frame(i, size=size, seed=7, split="test" if i >= 2 else "train")
        valid = np.ones((size[1], size[0]), dtype=np.uint8)
        valid[:, : 10 + i] = 0  # depth stays > 0 there: only the valid mask excludes it
        out.append(replace(f, extra={"valid": valid}))
    return out


def _prediction(frame: Frame, i: int) -> np.ndarray:
    """Up-to-scale prediction at the frame's real size: GT / G with per-pixel noise, and a
    positive value everywhere (also where there is no GT)."""
    rng = np.random.default_rng(100 + i)
    h, w = frame.image.shape[:2]
    depth = frame.depth if frame.depth is not None else np.zeros((h, w), np.float32)
    base = np.where(depth > 0, depth, rng.uniform(1, 60, (h, w))) / G_TRUE
    return (base * rng.lognormal(0, 0.1, (h, w))).astype(np.float32)


@pytest.fixture(scope="module")
def store(tmp_path_factory: pytest.TempPathFactory) -> tuple[Store, list[Frame]]:
    s = create_store(tmp_path_factory.mktemp("se") / "store")
    frames = _frames()
    dom = write_frames(s, "src", frames, spec=spec_for_frames(frames, shard_frames=4))
    preds = [_prediction(f, i) for i, f in enumerate(frames)]

    def compute(rng: range) -> np.ndarray:
        block = np.zeros((len(rng), CANVAS[1], CANVAS[0]), np.float32)
        for j, i in enumerate(rng):
            h, w = preds[i].shape
            block[j, :h, :w] = preds[i]
        return block

    write_layer(dom, "pred/a", "float32", compute, attrs={"test": 1})
    return s, frames


def _npz(tmp: Path, frames: list[Frame], indices: list[int]) -> tuple[str, str]:
    """The same data as ``.npz``, built from the in-memory frames (not from the store)."""
    pred = {f"{k:04d}": _prediction(frames[i], i) for k, i in enumerate(indices)}
    gt = {}
    for k, i in enumerate(indices):
        f = frames[i]
        assert f.depth is not None
        gt[f"{k:04d}"] = np.where(f.extra["valid"] != 0, f.depth, 0).astype(np.float32)
    np.savez(tmp / "p.npz", **pred)
    np.savez(tmp / "g.npz", **gt)
    return str(tmp / "p.npz"), str(tmp / "g.npz")


def _json(path: Path) -> Any:
    return json.loads(path.read_text())


def test_fit_scale_on_a_store_equals_the_npz_form(store: tuple[Store, list[Frame]],
                                                  tmp_path: Path) -> None:
    s, frames = store
    p, g = _npz(tmp_path, frames, [2, 3, 4, 5])
    assert main(["fit-scale", "--pred", p, "--gt", g, "--filter", "0.15",
                 "--out", str(tmp_path / "npz.json")]) == 0
    assert main(["fit-scale", s.url, "--domain", "src", "--layer", "pred/a", "--split", "test",
                 "--filter", "0.15", "--out", str(tmp_path / "store.json"),
                 "--plot", str(tmp_path / "scatter.png")]) == 0
    a, b = _json(tmp_path / "npz.json"), _json(tmp_path / "store.json")
    for key in ("G_dscale", "method", "all", "filtered"):
        assert a[key] == b[key], key
    assert b["layer"] == "pred/a" and b["domain"] == "src" and b["split"] == "test"
    assert b["frames"] == 4 and b["all"]["n_images"] == 4
    assert abs(b["G_dscale"] - G_TRUE) / G_TRUE < 0.05  # the planted scale is recovered
    assert (tmp_path / "scatter.png").stat().st_size > 1000


def test_fit_scale_subsampled_equals_the_npz_form(store: tuple[Store, list[Frame]],
                                                  tmp_path: Path) -> None:
    s, frames = store
    p, g = _npz(tmp_path, frames, list(range(6)))
    args = ["--method", "origin", "--max-points", "500", "--cap", "50"]
    assert main(["fit-scale", "--pred", p, "--gt", g, *args,
                 "--out", str(tmp_path / "npz.json")]) == 0
    assert main(["fit-scale", s.url, "--domain", "src", "--layer", "pred/a", *args,
                 "--out", str(tmp_path / "store.json")]) == 0
    a, b = _json(tmp_path / "npz.json"), _json(tmp_path / "store.json")
    assert a["all"] == b["all"] and b["split"] is None
    assert b["all"]["n_points_fitted"] == 500 and b["all"]["quantile_error_bound"] > 0


@pytest.mark.parametrize("how", [["--median-scaling"], ["--scale", "FIT"]])
def test_evaluate_on_a_store_equals_the_npz_form(store: tuple[Store, list[Frame]],
                                                 tmp_path: Path, how: list[str]) -> None:
    s, frames = store
    fit = tmp_path / "fit.json"
    fit.write_text(json.dumps({"G_dscale": 21.5}))
    how = [str(fit) if a == "FIT" else a for a in how]
    p, g = _npz(tmp_path, frames, [2, 3, 4, 5])
    common = [*how, "--crop", "garg", "--cap", "60"]
    assert main(["evaluate", "--pred", p, "--gt", g, *common,
                 "--out", str(tmp_path / "npz.json")]) == 0
    out = tmp_path / "store.json"
    assert main(["evaluate", s.url, "--domain", "src", "--layer", "pred/a", "--split", "test",
                 *common, "--out", str(out), "--per-frame", str(tmp_path / "f.csv")]) == 0
    a, b = _json(tmp_path / "npz.json"), _json(out)
    assert b["metrics"] == a
    assert b["row"]["AbsRel"] == a["abs_rel"] and b["row"]["AbsRel_norm"] == a["abs_rel_norm"]
    assert b["crop"] == "garg" and b["cap"] == 60 and b["layer"] == "pred/a"
    assert b["G_dscale"] == (None if how == ["--median-scaling"] else 21.5)
    assert b["scale_file"] == (None if how == ["--median-scaling"] else str(fit))
    md = out.with_suffix(".md").read_text()
    assert f"{a['abs_rel']:.3f}" in md and "| src | pred/a |" in md
    with open(tmp_path / "f.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert [int(r["index"]) for r in rows] == [2, 3, 4, 5]
    assert rows[0]["frame"] == "fake/seq0/0000000002"
    assert np.mean([float(r["abs_rel"]) for r in rows]) == pytest.approx(a["abs_rel"], rel=1e-12)
    assert sum(int(r["n_pixels"]) for r in rows) == a["n_pixels"]


def test_a_given_scale_is_named_as_given_not_as_a_file(store: tuple[Store, list[Frame]]
                                                       ) -> None:
    from dsttrain.store_eval import evaluate_store

    s, _ = store
    md = evaluate_store(s, "src", "pred/a", split="test", scale=21.5).markdown()
    assert "G_dscale = 21.5 (given)" in md and "from None" not in md


def test_cli_errors_name_the_problem(store: tuple[Store, list[Frame]], tmp_path: Path,
                                     capsys: pytest.CaptureFixture[str]) -> None:
    s, _ = store
    out = str(tmp_path / "x.json")  # every case is a usage error: exit 2
    assert main(["fit-scale", s.url, "--domain", "src", "--layer", "pred/nope",
                 "--out", out]) == 2
    err = capsys.readouterr().err
    assert err.startswith("UsageError:") and "pred/nope" in err and "pred/a" in err
    assert main(["fit-scale", s.url, "--domain", "src", "--layer", "pred/a", "--gt", "g.npz",
                 "--out", out]) == 2
    assert "--gt is for the .npz form" in capsys.readouterr().err
    assert main(["evaluate", s.url, "--domain", "src", "--layer", "pred/a", "--split", "val",
                 "--median-scaling", "--out", out]) == 2
    assert "'val'" in capsys.readouterr().err
    assert main(["evaluate", s.url, "--domain", "src", "--layer", "pred/a", "--out", out]) == 2
    assert "--median-scaling" in capsys.readouterr().err
    assert main(["evaluate", s.url, "--domain", "src", "--layer", "pred/a", "--native",
                 "--median-scaling", "--out", out]) == 2
    assert "not a derived domain" in capsys.readouterr().err
    assert main(["fit-scale", "--pred", "p.npz", "--out", out]) == 2
    assert "STORE" in capsys.readouterr().err
    assert not Path(out).exists()


# --------------------------------------------------------------------------------------------
# --native

NATIVE = (60, 40)  # W, H; fx = 54: wider than the canvas in x (cropped), narrower in y (padded)


def _f(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Native GT: affine in pixel coordinates (metres)."""
    return 8.0 + 0.2 * u + 0.3 * v


def _g(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """An inexact up-to-scale prediction, also affine (so bilinear sampling reproduces it)."""
    return 0.05 * (9.0 + 0.25 * u + 0.2 * v)


@pytest.fixture(scope="module")
def derived(tmp_path_factory: pytest.TempPathFactory) -> tuple[Store, list[np.ndarray]]:
    """Native domain ``nat`` (dense GT = f), derived ``der`` on a 64×64 canvas (fov), and
    ``der``'s layer ``pred/exact`` = g at each canvas pixel's native position."""
    s = create_store(tmp_path_factory.mktemp("native") / "store")
    w, h = NATIVE
    k = Intrinsics(54.0, 54.0, 29.5, 19.5, w, h)
    canvas = Intrinsics(72.0, 72.0, 31.5, 31.5, 64, 64)
    s_x, t_x = 72 / 54, 31.5 - 72 / 54 * 29.5
    s_y, t_y = 72 / 54, 31.5 - 72 / 54 * 19.5
    u, v = np.meshgrid(np.arange(w, dtype=float), np.arange(h, dtype=float))
    x, y = s_x * u + t_x, s_y * v + t_y  # each native pixel's canvas position
    # canvas pixels whose centre maps inside the native image, less a 2 px rim: native GT
    # only where the nearest canvas pixel is in there (the rim is where coverage is decided)
    xc1 = (np.arange(64) - t_x) / s_x
    yc1 = (np.arange(64) - t_y) / s_y
    inside = ((yc1 >= -0.5) & (yc1 <= h - 0.5))[:, None] & ((xc1 >= -0.5) & (xc1 <= w - 0.5))
    inner = cv2.erode(inside.astype(np.uint8), np.ones((5, 5), np.uint8),
                      borderType=cv2.BORDER_CONSTANT, borderValue=0)
    rx, ry = np.floor(x + 0.5).astype(int), np.floor(y + 0.5).astype(int)
    keep = (rx >= 0) & (rx < 64) & (ry >= 0) & (ry < 64)
    keep[keep] = inner[ry[keep], rx[keep]] == 1
    natives = []
    frames = []
    for i in range(3):
        gt = np.where(keep, _f(u, v) + i, 0.0).astype(np.float32)
        gt[::7, ::5] = 0  # holes, as in real GT
        natives.append(gt)
        f = make_frame(i, size=NATIVE, intrinsics=k, split="test")
        frames.append(replace(f, depth=gt, depth_kind="dense"))
    write_frames(s, "nat", frames, spec=spec_for_frames(frames, shard_frames=2))
    adjust_domain(s, "nat", "der", canvas, method="fov")
    der = s.domain("der")
    xc, yc = np.meshgrid(np.arange(64, dtype=float), np.arange(64, dtype=float))

    def compute(rng: range) -> np.ndarray:
        block = np.zeros((len(rng), 64, 64), np.float32)
        for j, i in enumerate(rng):
            a = np.asarray(der.row(i)["affine"]).reshape(2, 3)
            un, vn = (xc - a[0, 2]) / a[0, 0], (yc - a[1, 2]) / a[1, 1]
            block[j] = np.where(der.read("valid", i) != 0, _g(un, vn), 0)
        return block

    write_layer(der, "pred/exact", "float32", compute, attrs={"exact": True})
    return s, natives


@pytest.mark.parametrize("crop", ["none", "garg"])
def test_native_equals_scoring_the_native_frames(derived: tuple[Store, list[np.ndarray]],
                                                 crop: Any) -> None:
    s, natives = derived
    u, v = np.meshgrid(np.arange(NATIVE[0], dtype=float), np.arange(NATIVE[1], dtype=float))
    direct = evaluate_depth([_g(u, v)] * 3, natives, median_scaling=True, crop=crop)
    result = evaluate_store(s.url, "der", "pred/exact", median_scaling=True, native=True,
                            crop=crop)
    assert result.native_domain == "nat"
    got, want = result.metrics.to_dict(), direct.to_dict()
    assert got["n_pixels"] == want["n_pixels"]
    if crop == "none":  # every native GT pixel is scored
        assert got["n_pixels"] == sum(int((n > 0).sum()) for n in natives)
    for key, value in want.items():
        if isinstance(value, float):
            assert got[key] == pytest.approx(value, rel=1e-5, abs=1e-7), key
        else:
            assert got[key] == value, key
    # on the canvas the same prediction scores differently (other pixels, other crop)
    canvas = evaluate_store(s.url, "der", "pred/exact", median_scaling=True, crop=crop)
    assert canvas.metrics.n_pixels != want["n_pixels"]


def test_map_to_native_samples_exactly_and_covers_only_real_canvas_pixels() -> None:
    a = np.array([[1.5, 0.0, -7.25], [0.0, 0.75, 3.0]])
    hc, wc = 30, 40
    xc, yc = np.meshgrid(np.arange(wc, dtype=float), np.arange(hc, dtype=float))
    pred = 1.0 + 0.1 * (xc + 7.25) / 1.5 + 0.05 * (yc - 3.0) / 0.75  # = 1 + 0.1u + 0.05v
    ok = np.ones((hc, wc), bool)
    ok[:, 35:] = False  # padding on the canvas
    values, covered = map_to_native(pred, ok, a, (32, 40))
    u, v = np.meshgrid(np.arange(32, dtype=float), np.arange(40, dtype=float))
    x, y = 1.5 * u - 7.25, 0.75 * v + 3.0
    np.testing.assert_allclose(values[covered], (1 + 0.1 * u + 0.05 * v)[covered], rtol=1e-12)
    assert not covered[(x < 0) | (y > hc - 1)].any()  # cropped away: no prediction
    assert not covered[x > 34].any()  # a tap in canvas padding
    assert covered[(x >= 0) & (x <= 34) & (y <= hc - 1)].all()
    assert (values[~covered] == 0).all()
    # a zero prediction (no value) is not covered either
    pred[10, 10] = 0
    _, cov2 = map_to_native(pred, ok, a, (32, 40))
    near = (np.abs(x - 10) < 1) & (np.abs(y - 10) < 1)
    assert near.any() and not cov2[near].any() and cov2[~near & covered].all()


def test_the_pipelines_evaluate_stage_scores_native_frames_the_same_way(
        derived: tuple[Store, list[np.ndarray]], tmp_path: Path) -> None:
    """``[evaluate] native = true``: the ``evaluate`` stage scores the adjusted target on its
    native frames through this module's ``--native`` path — for an exact prediction, exactly
    what scoring the native frames directly gives (Garg crop, the transferred G)."""
    import json

    from dsttrain.pipeline.config import parse_config
    from dsttrain.pipeline.runner import StageContext
    from dsttrain.pipeline.stages import evaluate

    s, natives = derived
    der = s.domain("der")
    write_layer(der, "pred/t.final", "float32",
                lambda rng: np.stack([der.read("pred/exact", i) for i in rng]),
                attrs={"copy of": "pred/exact"}, overwrite=True)
    fit = tmp_path / "fit.json"
    fit.write_text(json.dumps({"G_dscale": 2.5}))
    data: dict[str, Any] = {
        "run": {"store": s.url, "source": "nat", "target": "nat", "tag": "t"},
        "adjust": {"target_out": "der"}, "splits": {"target_test": "test"},
        "evaluate": {"native": True, "crop": "garg", "source": False, "oracle": False}}
    cfg = parse_config(data)
    folder = tmp_path / "evaluate"
    folder.mkdir()
    out = evaluate(StageContext("evaluate", cfg, tmp_path, folder, False,
                                {"fit-scale": {"fit": str(fit)}}, lambda _m: None))
    row = out["rows"]["transfer"]
    assert (row["domain"], row["native_domain"], row["crop"]) == ("der", "nat", "garg")
    u, v = np.meshgrid(np.arange(NATIVE[0], dtype=float), np.arange(NATIVE[1], dtype=float))
    direct = evaluate_depth([_g(u, v)] * 3, natives, scale=2.5, crop="garg").to_dict()
    got = json.loads((folder / "transfer.json").read_text())["metrics"]
    assert got["n_pixels"] == direct["n_pixels"]
    for key in ("abs_rel", "sq_rel", "rmse", "rmse_log", "delta1", "abs_rel_norm",
                "scale_ratio"):
        assert got[key] == pytest.approx(direct[key], rel=1e-5, abs=1e-7), key
    # native = false: the same stage scores the canvas (other pixels)
    on_canvas = parse_config({**data, "evaluate": {**data["evaluate"], "native": False}})
    canvas = evaluate(StageContext("evaluate", on_canvas, tmp_path, folder, False,
                                   {"fit-scale": {"fit": str(fit)}}, lambda _m: None))
    assert canvas["rows"]["transfer"]["native_domain"] is None
    got = json.loads((folder / "transfer.json").read_text())["metrics"]
    assert got["n_pixels"] != direct["n_pixels"]
