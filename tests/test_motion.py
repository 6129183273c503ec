"""dstdata.motion on plain arrays: hand-computed frames, both criteria, an independent
per-instance loop, scale invariance, the bad cases, and the static-scene depth factor checked
by triangulating two views."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dstdata.errors import InvalidValueError, ShapeError, UsageError
from dstdata.motion import (
    FrameMotion,
    MaskParams,
    apparent_depth_factor,
    deviates,
    road_normalise,
)
from dstdata.motion import motion_mask as _motion_mask

H, W = 10, 12
CAR, PERSON = 13, 11


def motion_mask(*args: Any, **kw: Any) -> tuple[np.ndarray, FrameMotion]:
    """:func:`dstdata.motion.motion_mask` with the small test scenes' thresholds (1 road
    pixel, 1 vehicle pixel) unless a test sets them."""
    kw.setdefault("min_road_px", 1)
    kw.setdefault("min_vehicle_px", 1)
    return _motion_mask(*args, **kw)


def scene() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Road on rows 5-9 (60 px), car 1 on rows 1-3 x 0-4 (15 px), car 2 on rows 1-4 x 6-9
    (16 px), a person (instance 3) at rows 0-1 x 10-11; d_sup: road 10 m, cars 8 m."""
    sem = np.full((H, W), 2, np.uint8)  # building
    sem[5:] = 0
    inst = np.zeros((H, W), np.uint16)
    inst[1:4, 0:5], inst[1:5, 6:10], inst[0:2, 10:12] = 1, 2, 3
    sem[inst > 0] = CAR
    sem[inst == 3] = PERSON
    d_sup = np.full((H, W), 30.0)
    d_sup[5:] = 10.0
    d_sup[inst > 0] = 8.0
    return d_sup, sem, inst


def test_hand_computed_frame() -> None:
    d_sup, sem, inst = scene()
    d_un = 0.25 * d_sup  # self-supervision: up to scale (road median 2.5 instead of 10)
    car1 = np.argwhere(inst == 1)
    for y, x in car1[:3]:  # 3 of 15 px (20 %) twice as far
        d_un[y, x] *= 2.0
    y, x = np.argwhere(inst == 2)[0]  # 1 of 16 px (6.25 %) far off
    d_un[y, x] *= 3.0
    d_un[inst == 3] *= 5.0  # the person deviates everywhere, but is not a vehicle
    mask, res = motion_mask(d_un, d_sup, sem, inst, min_road_px=60, min_vehicle_px=1)
    assert (res.road_px, res.enough_road) == (60, True)
    assert (res.median_unsup, res.median_sup) == (2.5, 10.0)
    assert [(i.id, i.pixels, i.evaluated, i.deviating, i.flagged) for i in res.instances] == [
        (1, 15, 15, 3, True), (2, 16, 16, 1, False)]
    assert res.instances[0].percent == pytest.approx(20.0)
    assert res.instances[1].percent == pytest.approx(6.25)
    assert res.flagged == (1,)
    assert mask.dtype == np.uint8 and np.array_equal(mask, (inst == 1).astype(np.uint8))
    # R = 6.25 % exactly: "at least R %" flags car 2 too; R = 20.01 % flags neither
    assert motion_mask(d_un, d_sup, sem, inst, R=6.25, min_vehicle_px=1)[1].flagged == (1, 2)
    assert motion_mask(d_un, d_sup, sem, inst, R=20.01, min_vehicle_px=1)[1].flagged == ()
    # relative deviation of the 2x pixels is 1.0: C = 2.0 is not past it, C = 1.99 is
    assert motion_mask(d_un, d_sup, sem, inst, C=2.0, R=5.0)[1].flagged == (2,)
    assert motion_mask(d_un, d_sup, sem, inst, C=1.99, R=5.0)[1].flagged == (1, 2)


def test_road_normalise_and_deviates_by_hand() -> None:
    d = np.array([[2.0, 4.0, 6.0], [8.0, 100.0, 0.0]])
    road = np.array([[1, 1, 1], [1, 0, 0]])
    out, m = road_normalise(d, road)
    assert m == 5.0 and np.allclose(out, d / 5.0)  # median of 2, 4, 6, 8
    with pytest.raises(InvalidValueError, match="selects no pixel"):
        road_normalise(d, np.zeros_like(road))
    with pytest.raises(ShapeError):
        road_normalise(d, road[:1])
    u, s = np.array([0.49, 0.51, 1.5, 1.51, 4.0]), np.ones(5)
    assert deviates(u, s, C=1.5).tolist() == [True, False, False, True, True]
    assert deviates(u, s, C=1.5, criterion="absdiff").tolist() == [False] * 4 + [True]
    # relative is measured against the supervised depth: twice as far deviates by 100 %,
    # half as far by exactly 50 %, which is not *more* than 50 %
    assert deviates(np.array([2.0, 1.0]), np.array([1.0, 2.0]), C=1.5).tolist() == [True, False]


def test_the_two_criteria_differ_on_near_and_far_vehicles() -> None:
    """A near car seen at 40 % of its depth deviates relatively (60 %) but by only 0.48 road
    medians; a far car 10 % off deviates by 0.6 road medians but relatively only 10 %: absdiff
    with C = 0.5 flags the far one only, relative with C = 1.5 the near one only."""
    d_sup, sem, inst = scene()
    d_sup[inst == 2] = 60.0  # car 2 far (6 road medians)
    d_un = d_sup.copy()
    d_un[inst == 1] *= 0.4
    d_un[inst == 2] *= 1.1
    assert motion_mask(d_un, d_sup, sem, inst, min_road_px=1)[1].flagged == (1,)
    assert motion_mask(d_un, d_sup, sem, inst, min_road_px=1, criterion="absdiff",
                       C=0.5)[1].flagged == (2,)
    # as printed (absdiff, C = 1.5) neither: 1.5 road medians is a large error up close
    assert motion_mask(d_un, d_sup, sem, inst, min_road_px=1, criterion="absdiff")[1].flagged == ()


def test_too_little_road_gives_no_mask() -> None:
    d_sup, sem, inst = scene()
    d_un = d_sup * 3.0
    d_un[inst == 1] = 0.01
    mask, res = motion_mask(d_un, d_sup, sem, inst, min_road_px=61)
    assert not res.enough_road and res.road_px == 60 and not mask.any()
    assert res.instances == () and res.median_sup is None
    none = np.where(sem == 0, 1, sem).astype(np.uint8)  # an image with no road at all
    mask, res = motion_mask(d_un, d_sup, none, inst, min_road_px=0)
    assert res.road_px == 0 and not res.enough_road and not mask.any()
    mask, res = motion_mask(d_un, d_sup, sem, inst, min_road_px=60)
    assert res.enough_road and res.flagged == (1,)


def test_road_is_valid_pixels_with_both_depths() -> None:
    """Padding (valid 0) and pixels without a prediction are no road: putting huge values or
    zeros there changes neither the medians nor the mask."""
    d_sup, sem, inst = scene()
    d_un = 2.0 * d_sup
    d_un[inst == 1] *= 3.0
    valid = np.ones((H, W), bool)
    valid[:, 11] = False
    d_sup2, d_un2 = d_sup.copy(), d_un.copy()
    d_sup2[5:, 11] = 1e4  # under the padding
    d_un2[9, :4] = 0.0  # no prediction on 4 road pixels
    d_sup2[8, 0] = 0.0  # no supervised depth on one more
    d_sup2[9, 4:11], d_un2[9, 4:11] = 1e3, 1.0  # tip the medians if these were zeros
    a, ra = motion_mask(d_un, d_sup, sem, inst, valid, min_road_px=1)
    b, rb = motion_mask(d_un2, d_sup2, sem, inst, valid, min_road_px=1)
    assert ra.road_px == 55 and rb.road_px == 55 - 4 - 1
    assert (rb.median_sup, rb.median_unsup) == (10.0, 20.0)
    assert np.array_equal(a, b) and b[:, 11].sum() == 0
    assert ra.flagged == rb.flagged == (1,)


def test_min_vehicle_px_and_non_vehicles() -> None:
    d_sup, sem, inst = scene()
    d_un = d_sup.copy()
    d_un[inst > 0] *= 4.0  # everything deviates
    _, res = motion_mask(d_un, d_sup, sem, inst, min_road_px=1, min_vehicle_px=16)
    assert [(i.id, i.judged, i.flagged) for i in res.instances] == [
        (1, False, False), (2, True, True)]
    # an instance mostly of vehicle pixels counts; mostly person pixels does not
    sem2 = sem.copy()
    sem2[1, 0:7] = PERSON  # 5 of car 1's 15 pixels → still a vehicle
    sem2[0, 10] = CAR  # 1 of the person's 4 pixels → still a person
    _, res = motion_mask(d_un, d_sup, sem2, inst, min_road_px=1, min_vehicle_px=1)
    assert res.flagged == (1, 2)
    # the evaluated pixels of an instance are its valid pixels with both depths
    d_un[1, 0:5] = 0.0
    _, res = motion_mask(d_un, d_sup, sem, inst, min_road_px=1, min_vehicle_px=1)
    assert (res.instances[0].pixels, res.instances[0].evaluated) == (15, 10)


def _cross_dilate(m: np.ndarray) -> np.ndarray:
    out = m.copy()
    out[1:] |= m[:-1]
    out[:-1] |= m[1:]
    out[:, 1:] |= m[:, :-1]
    out[:, :-1] |= m[:, 1:]
    return out


def test_dilate_grows_by_a_disc_inside_valid() -> None:
    d_sup, sem, inst = scene()
    d_un = d_sup.copy()
    d_un[inst == 1] *= 3.0
    valid = np.ones((H, W), bool)
    valid[0] = False
    m0, _ = motion_mask(d_un, d_sup, sem, inst, valid, min_road_px=1)
    m1, _ = motion_mask(d_un, d_sup, sem, inst, valid, min_road_px=1, dilate=1)
    want = _cross_dilate(inst == 1) & valid  # radius 1 disc = the 4-neighbourhood
    assert np.array_equal(m1.astype(bool), want) and m1.sum() > m0.sum()
    m3, _ = motion_mask(d_un, d_sup, sem, inst, valid, min_road_px=1, dilate=3)
    yy, xx = np.mgrid[:H, :W]
    ys, xs = np.nonzero(inst == 1)
    dist2 = ((yy[..., None] - ys) ** 2 + (xx[..., None] - xs) ** 2).min(axis=-1)
    assert np.array_equal(m3.astype(bool), (dist2 <= 9) & valid)


def _reference(d_un: np.ndarray, d_sup: np.ndarray, sem: np.ndarray, inst: np.ndarray,
               valid: np.ndarray, *, C: float, R: float, criterion: str, min_road_px: int,
               min_vehicle_px: int) -> np.ndarray:
    """The method written out per instance with plain loops, from the issue's text."""
    both = valid & (d_un > 0) & (d_sup > 0)
    road = both & (sem == 0)
    if road.sum() < max(min_road_px, 1):
        return np.zeros(d_un.shape, np.uint8)
    u = d_un / np.median(d_un[road])
    s = d_sup / np.median(d_sup[road])
    out = np.zeros(d_un.shape, np.uint8)
    for i in np.unique(inst):
        if i == 0:
            continue
        px = inst == i
        if np.isin(sem[px], list(range(13, 19))).mean() <= 0.5:
            continue
        ev = px & both
        if ev.sum() < max(min_vehicle_px, 1):
            continue
        if criterion == "relative":
            dev = np.abs(u[ev] - s[ev]) / s[ev] > C - 1
        else:
            dev = np.abs(u[ev] - s[ev]) > C
        if 100 * dev.sum() >= R * ev.sum():
            out[px & valid] = 1
    return out


@settings(max_examples=60, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    C=st.floats(1.05, 3.0),
    R=st.floats(1.0, 100.0),
    criterion=st.sampled_from(["relative", "absdiff"]),
    scale_u=st.floats(1e-3, 1e3),
    scale_s=st.floats(1e-2, 1e2),
)
def test_matches_the_per_instance_loop_and_is_scale_free(
    seed: int, C: float, R: float, criterion: str, scale_u: float, scale_s: float
) -> None:
    rng = np.random.default_rng(seed)
    h, w = 16, 20
    inst = rng.integers(0, 6, (h, w)).astype(np.uint16)
    sem = np.where(inst > 0, rng.choice([13, 14, 18, 11], size=(h, w)), 0).astype(np.uint8)
    sem[rng.random((h, w)) < 0.1] = 2
    d_sup = rng.uniform(2.0, 60.0, (h, w))
    d_un = d_sup * np.exp(rng.normal(0.0, 0.4, (h, w)))
    d_un[rng.random((h, w)) < 0.05] = 0.0
    valid = rng.random((h, w)) > 0.1
    kw: dict[str, Any] = dict(C=C, R=R, criterion=criterion, min_road_px=5, min_vehicle_px=3)
    mask, res = motion_mask(d_un, d_sup, sem, inst, valid, **kw)
    assert np.array_equal(mask, _reference(d_un, d_sup, sem, inst, valid, **kw))
    scaled, res2 = motion_mask(scale_u * d_un, scale_s * d_sup, sem, inst, valid, **kw)
    assert res2.road_px == res.road_px
    if criterion == "relative":  # each depth divided by its own road median: scale drops out
        agree = [abs(a.percent - b.percent) < 1e-6 for a, b in zip(res.instances,
                                                                     res2.instances, strict=True)]
        borderline = [abs(a.percent - R) < 1e-6 for a in res.instances]
        if all(agree) and not any(borderline):
            assert np.array_equal(mask, scaled)


def test_planes_and_parameters_are_checked() -> None:
    d_sup, sem, inst = scene()
    with pytest.raises(ShapeError, match=r"d_sup has shape \(10, 11\), expected \(10, 12\)"):
        motion_mask(d_sup, d_sup[:, :11], sem, inst)
    with pytest.raises(ShapeError, match="instance"):
        motion_mask(d_sup, d_sup, sem, inst[None])
    for bad in ({"criterion": "ratio"}, {"C": 1.0}, {"C": float("nan")}, {"R": 0.0},
                {"R": 101.0}, {"dilate": -1}, {"min_road_px": 1.5}):
        with pytest.raises(UsageError):
            MaskParams(**bad)
    assert MaskParams(C=0.5, criterion="absdiff").C == 0.5  # absdiff needs only C > 0


def _triangulate(c1: np.ndarray, r1: np.ndarray, c2: np.ndarray, r2: np.ndarray) -> np.ndarray:
    """Midpoint of the closest points of rays ``c1 + a r1`` and ``c2 + b r2``."""
    a = np.array([[r1 @ r1, -r1 @ r2], [r1 @ r2, -r2 @ r2]])
    t = np.linalg.solve(a, np.array([(c2 - c1) @ r1, (c2 - c1) @ r2]))
    return 0.5 * ((c1 + t[0] * r1) + (c2 + t[1] * r2))


@settings(max_examples=50, deadline=None)
@given(
    x=st.floats(-8, 8), y=st.floats(-2, 2), z=st.floats(5, 80), u=st.floats(2, 30),
    v=st.floats(-30, 30), dt=st.sampled_from([-0.1, 0.1, 0.05]),
)
def test_depth_factor_is_the_static_triangulation_of_a_moving_point(
    x: float, y: float, z: float, u: float, v: float, dt: float
) -> None:
    """Two views dt apart of a camera moving forward at u; the point moves at v along the
    optical axis.  Triangulating its two rays as if it stood still gives depth factor · z."""
    if abs(u - v) < 0.5 or abs(x) + abs(y) < 1.0:  # near-parallel rays: ill-conditioned
        return
    p0 = np.array([x, y, z])
    c2 = np.array([0.0, 0.0, u * dt])
    p1 = p0 + np.array([0.0, 0.0, v * dt])
    q = _triangulate(np.zeros(3), p0, c2, p1 - c2)
    f = apparent_depth_factor(u, v)
    if v < u:
        assert q[2] == pytest.approx(f * z, rel=1e-4)
        assert np.allclose(q[:2] / q[2], p0[:2] / z, rtol=1e-6, atol=1e-9)  # on the pixel's own ray
    else:  # the rays meet behind the camera: no static point in front explains them
        assert q[2] < 0 and f == float("inf")
    with pytest.raises(InvalidValueError):
        apparent_depth_factor(0.0, v)


def skewed_scene() -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """4×10 frame: row 3 road whose depths are far from symmetric about their centre
    (d_sup 2…60 m, median 15 ≠ mean 22; d_unsup 1…80, median 4.5 ≠ mean 16.5); car 1 rows 0-1
    x 0-4 (10 px), car 2 rows 0-1 x 5-9 (10 px), row 2 building."""
    sem = np.full((4, 10), 2, np.uint8)
    sem[3] = 0
    inst = np.zeros((4, 10), np.uint16)
    inst[0:2, 0:5], inst[0:2, 5:10] = 1, 2
    sem[inst > 0] = CAR
    d_sup = np.full((4, 10), 50.0)
    d_un = np.full((4, 10), 9.0)
    d_sup[3] = [2, 3, 4, 5, 10, 20, 30, 40, 50, 60]
    d_un[3] = [1, 1, 2, 3, 4, 5, 9, 20, 40, 80]
    d_sup[inst == 1], d_un[inst == 1] = 15.0, 4.5  # both at 1 road median
    d_sup[inst == 2], d_un[inst == 2] = 30.0, 9.0  # both at 2 road medians
    return d_sup, d_un, sem, inst


def test_each_step_of_the_decision_by_hand_on_a_skewed_road() -> None:
    """Road normalisation (the *median*, not a mean or midrange), the per-pixel deviation of
    each criterion and the R share, each against values computed by hand.  Car 1 comes
    towards the ego: 3 of its 10 px are seen at 0.6 of their depth; car 2 drives away: 1 of
    its 10 px is seen 1.6 times as far."""
    d_sup, d_un, sem, inst = skewed_scene()
    c1, c2 = np.argwhere(inst == 1), np.argwhere(inst == 2)
    for y, x in c1[:3]:
        d_un[y, x] = 0.6 * 4.5
    y, x = c2[0]
    d_un[y, x] = 1.6 * 9.0
    # 1. road normalisation: medians of the 10 road pixels, by hand
    assert road_normalise(d_sup, sem == 0)[1] == 15.0  # (10 + 20) / 2
    assert road_normalise(d_un, sem == 0)[1] == 4.5  # (4 + 5) / 2
    u, s = d_un / 4.5, d_sup / 15.0
    # 2. per-pixel deviation on the cars: normalised car 1 = 0.6 | 1 against 1; car 2 = 3.2 |
    # 2 against 2.  relative |u − s|/s: 0.4 (not > 0.5) and 0.6 (> 0.5); symmetric
    # max(u/s, s/u): 1/0.6 = 1.667 (> 1.5) and 1.6 (> 1.5); absdiff |u − s|: 0.4 and 1.2 (< 1.5)
    cars = inst > 0
    expect_rel = np.zeros((4, 10), bool)
    expect_rel[tuple(c2[0])] = True
    expect_sym = expect_rel.copy()
    expect_sym[tuple(c1[:3].T)] = True
    assert np.array_equal(deviates(u, s, C=1.5) & cars, expect_rel)
    assert np.array_equal(deviates(u, s, C=1.5, criterion="symmetric") & cars, expect_sym)
    assert not (deviates(u, s, C=1.5, criterion="absdiff") & cars).any()
    # 3. the R share: car 1 3/10 = 30 % (symmetric only), car 2 1/10 = 10 % (both)
    for criterion, counts, flagged in (("symmetric", (3, 1), (1, 2)),
                                       ("relative", (0, 1), (2,)), ("absdiff", (0, 0), ())):
        mask, res = motion_mask(d_un, d_sup, sem, inst, criterion=criterion)
        assert (res.road_px, res.median_unsup, res.median_sup) == (10, 4.5, 15.0)
        assert [(i.id, i.evaluated, i.deviating) for i in res.instances] == [
            (1, 10, counts[0]), (2, 10, counts[1])], criterion
        assert [i.percent for i in res.instances] == [10.0 * counts[0], 10.0 * counts[1]]
        assert res.flagged == flagged, criterion
        assert np.array_equal(mask, np.isin(inst, flagged).astype(np.uint8))
    # car 2's 10 % is exactly R = 10: "at least"; R = 10.01 leaves it; R = 30 keeps car 1
    assert motion_mask(d_un, d_sup, sem, inst, criterion="symmetric", R=10.01)[1].flagged == (1,)
    assert motion_mask(d_un, d_sup, sem, inst, criterion="symmetric", R=30.0)[1].flagged == (1,)
    assert motion_mask(d_un, d_sup, sem, inst, criterion="symmetric", R=30.01)[1].flagged == ()


def test_symmetric_flags_under_and_over_estimated_vehicles_relative_only_the_far_one() -> None:
    """An oncoming car at the ego's speed is seen at half its depth (factor 0.5), a car ahead
    slower than the ego at twice (factor 2): ``symmetric`` (C = 1.5) flags both, ``relative``
    only the one seen too far (half as far is exactly 50 %, not more)."""
    d_sup, d_un, sem, inst = skewed_scene()
    d_un[inst == 1] *= apparent_depth_factor(8.0, -8.0)  # 0.5
    d_un[inst == 2] *= apparent_depth_factor(8.0, 4.0)  # 2.0
    assert motion_mask(d_un, d_sup, sem, inst, criterion="symmetric")[1].flagged == (1, 2)
    assert motion_mask(d_un, d_sup, sem, inst)[1].flagged == (2,)  # relative, the default
    with pytest.raises(UsageError, match="ratio of depths"):
        MaskParams(C=1.0, criterion="symmetric")
    assert MaskParams(C=1.01, criterion="symmetric").C == 1.01
