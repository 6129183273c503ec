"""Depth metrics against a Monodepth2-style reference, masks, crops and averaging."""

from __future__ import annotations

import math
from fractions import Fraction

import numpy as np
import pytest

from dstdata.errors import InvalidValueError, ShapeError
from dsttrain.metrics import crop_mask, eigen_crop, evaluate_depth, garg_crop, image_errors


def _reference_errors(gt: np.ndarray, pred: np.ndarray) -> list[float]:
    """Monodepth2 ``compute_errors`` as methods.md §1.6 writes it, plus KITTI's SILog."""
    thresh = np.maximum(gt / pred, pred / gt)
    a1 = (thresh < 1.25).mean()
    a2 = (thresh < 1.25**2).mean()
    a3 = (thresh < 1.25**3).mean()
    rmse = np.sqrt(((gt - pred) ** 2).mean())
    rmse_log = np.sqrt(((np.log(gt) - np.log(pred)) ** 2).mean())
    abs_rel = np.mean(np.abs(gt - pred) / gt)
    sq_rel = np.mean(((gt - pred) ** 2) / gt)
    e = np.log(pred) - np.log(gt)
    silog = np.sqrt(np.mean(e**2) - np.mean(e) ** 2) * 100
    return [abs_rel, sq_rel, rmse, rmse_log, a1, a2, a3, silog]


def _reference_evaluate(preds: list[np.ndarray], gts: list[np.ndarray], *, median: bool,
                        crop: str) -> np.ndarray:
    """Monodepth2's evaluate loop: mask, crop, median scaling, clamp, per image then mean."""
    errors = []
    for pred, gt in zip(preds, gts, strict=True):
        h, w = gt.shape
        mask = (gt > 1e-3) & (gt < 80)
        if crop == "garg":
            c = np.array([0.40810811 * h, 0.99189189 * h, 0.03594771 * w,
                          0.96405229 * w]).astype(np.int32)
            crop_m = np.zeros(mask.shape)
            crop_m[c[0]:c[1], c[2]:c[3]] = 1
            mask = np.logical_and(mask, crop_m)
        p, g = pred[mask], gt[mask]
        if median:
            p = p * (np.median(g) / np.median(p))
        p = np.clip(p, 1e-3, 80)
        errors.append(_reference_errors(g, p))
    return np.array(errors).mean(0)


def _images(seed: int, n: int = 4) -> tuple[list[np.ndarray], list[np.ndarray]]:
    r = np.random.default_rng(seed)
    preds, gts = [], []
    for i in range(n):
        shape = (60 + 7 * i, 200 - 9 * i)
        gt = r.uniform(0.5, 95, shape)  # some above the 80 m cap
        gt[r.random(shape) < 0.5] = 0
        pred = gt * r.uniform(0.7, 1.3, shape) + r.normal(0, 2, shape)
        pred[0, :5] = [-1.0, 0.0, 200.0, 1e-6, 90.0]  # exercises the clamp
        preds.append(pred)
        gts.append(gt)
    return preds, gts


@pytest.mark.parametrize("seed", range(8))
def test_image_errors_match_the_reference(seed: int) -> None:
    r = np.random.default_rng(seed)
    gt = r.uniform(1, 80, 500)
    pred = gt * r.lognormal(0, 0.3, 500)
    np.testing.assert_allclose(image_errors(gt, pred), _reference_errors(gt, pred), rtol=1e-12)


@pytest.mark.parametrize(("median", "crop"), [(False, "none"), (True, "none"), (True, "garg"),
                                              (False, "garg")])
@pytest.mark.parametrize("seed", range(3))
def test_evaluate_matches_the_reference_loop(seed: int, median: bool, crop: str) -> None:
    preds, gts = _images(seed)
    m = evaluate_depth(preds, gts, median_scaling=median, crop=crop)  # type: ignore[arg-type]
    got = [m.abs_rel, m.sq_rel, m.rmse, m.rmse_log, m.delta1, m.delta2, m.delta3, m.silog]
    np.testing.assert_allclose(got, _reference_evaluate(preds, gts, median=median, crop=crop),
                               rtol=1e-10)
    assert m.n_images == m.n_images_evaluated == 4 and not m.skipped_images


def test_metrics_are_averaged_per_image_not_pooled() -> None:
    gt_a, gt_b = np.full((1, 10), 10.0), np.full((1, 1000), 10.0)
    m = evaluate_depth([gt_a * 1.5, gt_b], [gt_a, gt_b])
    assert m.abs_rel == pytest.approx(0.25)  # (0.5 + 0) / 2; pooling would give ~0.005
    assert m.n_pixels == 1010


def test_global_scale_median_scaling_and_scale_ratio() -> None:
    preds, gts = _images(1)
    up_to_scale = [p / 40.0 for p in preds]
    scaled = evaluate_depth(up_to_scale, gts, scale=40.0)
    metric = evaluate_depth(preds, gts)
    assert scaled.abs_rel == pytest.approx(metric.abs_rel, rel=1e-12)
    assert scaled.scaling == "global" and scaled.scale == 40.0
    # AbsRel_norm does not depend on the scale; with median scaling AbsRel is AbsRel_norm
    assert scaled.abs_rel_norm == pytest.approx(metric.abs_rel_norm, rel=1e-12)
    med = evaluate_depth(up_to_scale, gts, median_scaling=True)
    assert med.abs_rel == pytest.approx(med.abs_rel_norm, rel=1e-12)
    # scale_ratio: mean over images of median(pred / gt)
    exact = [g * 1.1 for g in gts]
    ratio = evaluate_depth(exact, gts)
    assert ratio.scale_ratio == pytest.approx(1.1) and ratio.scale_ratio_std < 1e-12
    expected = [np.median(p[(g > 1e-3) & (g < 80)] / g[(g > 1e-3) & (g < 80)])
                for p, g in zip(preds, gts, strict=True)]
    assert metric.scale_ratio == pytest.approx(np.mean(expected))
    assert metric.scale_ratio_std == pytest.approx(np.std(expected))


def test_image_without_valid_pixel_is_excluded_and_counted() -> None:
    preds, gts = _images(2, n=3)
    full = evaluate_depth([preds[0], preds[2]], [gts[0], gts[2]])
    gts_empty = [gts[0], np.zeros_like(gts[1]), gts[2]]
    m = evaluate_depth(preds, gts_empty)
    assert m.skipped_images == (1,) and m.n_images == 3 and m.n_images_evaluated == 2
    assert m.abs_rel == pytest.approx(full.abs_rel, rel=1e-12)  # not averaged in as a zero
    # a GT image entirely outside the crop counts as empty too
    only_top = np.zeros((100, 100))
    only_top[:10] = 5.0
    m2 = evaluate_depth([np.ones((100, 100)), preds[0]], [only_top, gts[0]], crop="garg")
    assert m2.skipped_images == (0,)


def test_all_invalid_is_a_clear_error() -> None:
    with pytest.raises(InvalidValueError, match="none of the 2 image"):
        evaluate_depth([np.ones((5, 5))] * 2, [np.zeros((5, 5)), np.full((5, 5), 100.0)])


def test_bad_inputs() -> None:
    preds, gts = _images(3, n=2)
    with pytest.raises(ShapeError, match="differ"):
        evaluate_depth([preds[0]], [gts[1]])
    with pytest.raises(ShapeError, match="fewer images"):
        evaluate_depth(preds[:1], gts)
    with pytest.raises(ShapeError, match="more images"):
        evaluate_depth(preds, gts[:1])
    nan_pred = preds[0].copy()
    nan_pred[gts[0] > 1] = np.nan
    with pytest.raises(InvalidValueError, match="non-finite"):
        evaluate_depth([nan_pred], [gts[0]])
    with pytest.raises(InvalidValueError, match="scale"):
        evaluate_depth(preds, gts, scale=0.0)
    with pytest.raises(InvalidValueError, match="crop"):
        crop_mask((4, 4), "center")  # type: ignore[arg-type]


# formats.md §1.5: the five KITTI raw rectified sizes and their Garg crops (rows, cols)
KITTI_GARG = {
    (375, 1242): (153, 371, 44, 1197),
    (370, 1224): (151, 366, 43, 1180),
    (374, 1238): (152, 370, 44, 1193),
    (370, 1226): (151, 366, 44, 1181),
    (376, 1241): (153, 372, 44, 1196),
}


@pytest.mark.parametrize(("size", "expected"), list(KITTI_GARG.items()))
def test_garg_crop_at_the_five_kitti_sizes(size: tuple[int, int],
                                           expected: tuple[int, int, int, int]) -> None:
    rows, cols = garg_crop(*size)
    assert (rows.start, rows.stop, cols.start, cols.stop) == expected
    mask = crop_mask(size, "garg")
    assert mask.sum() == (expected[1] - expected[0]) * (expected[3] - expected[2])
    assert mask[expected[0], expected[2]] and not mask[expected[0] - 1, expected[2]]


# The published crops, as decimal strings: Garg (monodepth2 evaluate_depth.py, after Garg et
# al. 2016) and Eigen ("found by trial and error to reproduce Eigen NIPS14", monodepth's
# evaluate_kitti.py); both cast ``fraction × size`` to int.  They are the pixel crops of a
# 370×1224 frame — rows 151:367 / 123:338, cols 44:1180 — rounded to 8 decimals.
PUBLISHED = {
    "garg": (("0.40810811", "0.99189189"), ("0.03594771", "0.96405229")),
    "eigen": (("0.3324324", "0.91351351"), ("0.0359477", "0.96405229")),
}


def _published_crop(crop: str, h: int, w: int) -> tuple[int, int, int, int]:
    """floor(fraction × size) in exact rational arithmetic (no float in the oracle)."""
    (r0, r1), (c0, c1) = PUBLISHED[crop]
    return (
        math.floor(Fraction(r0) * h), math.floor(Fraction(r1) * h),
        math.floor(Fraction(c0) * w), math.floor(Fraction(c1) * w),
    )


def test_published_fractions_are_the_370x1224_pixel_crops() -> None:
    for (a, b), size in ((PUBLISHED["garg"][0], 370), (PUBLISHED["eigen"][0], 370),
                         (PUBLISHED["garg"][1], 1224)):
        assert abs(Fraction(a) * size - round(Fraction(a) * size)) < Fraction(1, 10**4)
        assert abs(Fraction(b) * size - round(Fraction(b) * size)) < Fraction(1, 10**4)
    assert [round(Fraction(f) * 370) for f in PUBLISHED["garg"][0]] == [151, 367]
    assert [round(Fraction(f) * 370) for f in PUBLISHED["eigen"][0]] == [123, 338]
    assert [round(Fraction(f) * 1224) for f in PUBLISHED["garg"][1]] == [44, 1180]


@pytest.mark.parametrize("size", list(KITTI_GARG))
def test_eigen_crop_at_the_five_kitti_sizes(size: tuple[int, int]) -> None:
    h, w = size
    rows, cols = eigen_crop(h, w)
    assert (rows.start, rows.stop, cols.start, cols.stop) == _published_crop("eigen", h, w)
    assert (rows.start, rows.stop, cols.start, cols.stop) != _published_crop("garg", h, w)
    assert rows.start < garg_crop(h, w)[0].start  # Eigen keeps more sky than Garg
    assert crop_mask(size, "none").all()


@pytest.mark.parametrize("crop", ["garg", "eigen"])
def test_crops_match_the_published_fractions_at_every_size(crop: str) -> None:
    fn = garg_crop if crop == "garg" else eigen_crop
    for h in range(1, 1300, 7):
        for w in (1, 2, 100, 370, 1224, 1226, 1242, 1920, 2000 + h):
            rows, cols = fn(h, w)
            assert (rows.start, rows.stop, cols.start, cols.stop) == _published_crop(crop, h, w)
    h, w = 376, 1241
    mask = np.zeros((h, w), dtype=bool)
    r0, r1, c0, c1 = _published_crop(crop, h, w)
    mask[r0:r1, c0:c1] = True
    np.testing.assert_array_equal(crop_mask((h, w), crop), mask)  # type: ignore[arg-type]


def test_eigen_crop_at_the_common_size() -> None:
    rows, cols = eigen_crop(375, 1242)
    assert (rows.start, rows.stop, cols.start, cols.stop) == (124, 342, 44, 1197)


# -- found by the mutation check (bench/run_mutation.py metrics; docs/testing.md) ------------


def _pair(seed: int = 4) -> tuple[np.ndarray, np.ndarray]:
    r = np.random.default_rng(seed)
    gt = r.uniform(1, 70, (20, 30))
    return gt * r.uniform(0.8, 1.25, gt.shape), gt


def test_valid_gt_is_strictly_between_min_depth_and_cap() -> None:
    pred, gt = _pair()
    ref = evaluate_depth([pred], [gt], min_depth=1e-3, cap=80.0)
    # GT exactly at min_depth or at cap is not valid: adding such pixels changes nothing
    gt2, pred2 = gt.copy(), pred.copy()
    gt2[0, :5], gt2[1, :5] = 1e-3, 80.0
    pred2[0, :5] = pred2[1, :5] = 1000.0  # would be huge errors if counted
    m = evaluate_depth([pred2], [gt2], min_depth=1e-3, cap=80.0)
    assert m.n_pixels == ref.n_pixels - 10
    keep = np.ones(gt.shape, dtype=bool)
    keep[0, :5] = keep[1, :5] = False
    clipped = np.clip(pred, 1e-3, 80.0)  # predictions are clipped to [min_depth, cap]
    assert m.abs_rel == pytest.approx(float(np.mean(np.abs(gt - clipped)[keep] / gt[keep])),
                                      rel=1e-12)


def test_float32_inputs_are_evaluated_in_float64() -> None:
    pred, gt = _pair()
    p32, g32 = pred.astype(np.float32), gt.astype(np.float32)
    m32 = evaluate_depth([p32], [g32])
    m64 = evaluate_depth([p32.astype(np.float64)], [g32.astype(np.float64)])
    assert m32.to_dict() == m64.to_dict()


def test_a_single_array_is_one_image() -> None:
    pred, gt = _pair()
    assert evaluate_depth(pred, gt) == evaluate_depth([pred], [gt])
    assert evaluate_depth(pred, gt).n_images == 1


def test_depth_range_bounds() -> None:
    pred, gt = _pair()
    assert evaluate_depth([pred], [gt], min_depth=0.0).n_pixels == gt.size  # 0 is allowed
    for lo, hi in ((5.0, 5.0), (-1.0, 80.0), (1e-3, math.inf)):
        with pytest.raises(InvalidValueError,
                           match=rf"need 0 <= min_depth < cap < inf, got {lo}, {hi}"):
            evaluate_depth([pred], [gt], min_depth=lo, cap=hi)


def test_errors_name_the_image_and_what_is_wrong() -> None:
    pred, gt = _pair()
    with pytest.raises(ShapeError, match=r"image 1: .*resize the prediction to the GT size") as e:
        evaluate_depth([pred, pred[:, :10]], [gt, gt])
    assert (e.value.actual, e.value.expected) == ((20, 10), (20, 30))
    bad = pred.copy()
    bad[3, 3] = np.nan
    with pytest.raises(InvalidValueError,
                       match=r"image 1: 1 non-finite prediction\(s\) at valid GT pixels"):
        evaluate_depth([pred, bad], [gt, gt])
    with pytest.raises(InvalidValueError,
                       match=r"image 0: median prediction 0\.0 is not positive; median scaling"):
        evaluate_depth([np.zeros_like(pred)], [gt], median_scaling=True)


def test_empty_image_is_logged_and_to_dict_is_json(caplog: pytest.LogCaptureFixture) -> None:
    import json
    import logging

    pred, gt = _pair()
    with caplog.at_level(logging.INFO, logger="dsttrain.metrics"):
        m = evaluate_depth([pred, pred], [np.zeros_like(gt), gt])
    assert "image 0 has no valid GT pixel: left out of the averages" in caplog.text
    d = m.to_dict()
    assert d["skipped_images"] == [0] and isinstance(d["skipped_images"], list)
    assert json.loads(json.dumps(d)) == d
    assert d["abs_rel"] == m.abs_rel and d["n_images"] == 2
