"""FOV adjustment checked from the definitions, one test per plausible bug (issue 14).

Each expected value here comes from the geometry (pixel centres at integers, an image
``W × H`` covers ``[-0.5, W-0.5] × [-0.5, H-0.5]``), from ``numpy.pad`` or from a brute-force
loop — never from the constants inside :mod:`dstdata.fov`.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from dstdata.camera import apply_affine
from dstdata.errors import UsageError
from dstdata.fov import adjust_frame, frame_affine
from dstdata.testing import make_frame
from dstdata.types import Frame, Intrinsics


def _frame(k: Intrinsics, **planes: object) -> Frame:
    f = make_frame(0, size=(k.width, k.height), intrinsics=k)
    return replace(f, **planes)  # type: ignore[arg-type]


# -- naive methods: the recorded K, by hand, for a scale ≠ 1 ---------------------------------


def test_naive_resize_k_by_hand() -> None:
    # 200×100 source resized to the 100-px canvas width: s = 1/2.  Pixel edges map to pixel
    # edges: x = −0.5 → −0.5 and x = 199.5 → 99.5; the resized height 50 is centred in 80 rows,
    # so y = −0.5 → 14.5 and y = 99.5 → 64.5.
    src = Intrinsics(100.0, 100.0, 60.0, 30.0, 200, 100)
    canvas = Intrinsics(70.0, 70.0, 49.5, 39.5, 100, 80)
    a, k = frame_affine(src, canvas, "naive-resize")
    edges = apply_affine(a, [[-0.5, -0.5], [199.5, 99.5]])
    np.testing.assert_allclose(edges, [[-0.5, 14.5], [99.5, 64.5]], atol=1e-12)
    # K by hand: f' = f/2; c' = (c + 0.5)/2 − 0.5 (+ 15 rows of padding for y)
    assert k.fx == pytest.approx(50.0) and k.fy == pytest.approx(50.0)
    assert k.cx == pytest.approx((60.0 + 0.5) / 2 - 0.5)  # 29.75
    assert k.cy == pytest.approx((30.0 + 0.5) / 2 - 0.5 + 15)  # 29.75
    assert (k.width, k.height) == (100, 80)


def test_naive_resize_upscale_k_by_hand() -> None:
    # 40×30 → canvas 120 wide: s = 3; the 90 rows are cropped to 60 (15 off each side).
    src = Intrinsics(50.0, 50.0, 19.5, 14.5, 40, 30)
    canvas = Intrinsics(50.0, 50.0, 59.5, 29.5, 120, 60)
    a, k = frame_affine(src, canvas, "naive-resize")
    np.testing.assert_allclose(apply_affine(a, [[-0.5, -0.5]]), [[-0.5, -15.5]], atol=1e-12)
    assert (k.fx, k.cx, k.cy) == pytest.approx((150.0, 3 * 20.0 - 0.5, 3 * 15.0 - 0.5 - 15))


def test_naive_crop_k_by_hand() -> None:
    # no scaling: the 30×20 source is centred on the 40×10 canvas (5 px pad, 5 rows cropped)
    src = Intrinsics(50.0, 50.0, 10.0, 7.0, 30, 20)
    canvas = Intrinsics(50.0, 50.0, 19.5, 4.5, 40, 10)
    a, k = frame_affine(src, canvas, "naive-crop")
    np.testing.assert_allclose(a, [[1, 0, 5], [0, 1, -5]], atol=1e-12)
    assert (k.fx, k.cx, k.cy) == pytest.approx((50.0, 15.0, 2.0))


# -- RGB padding: reflect (BORDER_REFLECT_101 = numpy "reflect") -----------------------------


@pytest.mark.parametrize("method", ["naive-crop", "fov"])
def test_rgb_padding_is_numpy_reflect_pixel_by_pixel(method: str) -> None:
    # a 6×4 source centred on a 12×8 canvas with the same focal length: a whole-pixel shift of
    # (3, 2), so every canvas pixel samples one source pixel exactly and the padding is
    # numpy.pad(mode="reflect") (edge pixel not repeated).
    src = Intrinsics(50.0, 50.0, 2.5, 1.5, 6, 4)
    canvas = Intrinsics(50.0, 50.0, 5.5, 3.5, 12, 8)
    img = np.arange(6 * 4 * 3, dtype=np.uint8).reshape(4, 6, 3) * 2 + 10
    adj = adjust_frame(_frame(src, image=img), canvas, method=method)
    want = np.pad(img, ((2, 2), (3, 3), (0, 0)), mode="reflect")
    np.testing.assert_array_equal(adj.frame.image, want)
    assert adj.valid.sum() == 6 * 4


# -- sparse depth: re-rasterisation, closest point wins -------------------------------------


def _rerasterize_oracle(depth: np.ndarray, a: np.ndarray, w: int, h: int) -> np.ndarray:
    """Brute force: each valid pixel's centre goes through the affine to the nearest canvas
    pixel centre (halves up); of several, the smallest depth stays."""
    out = np.zeros((h, w), dtype=np.float32)
    for v, u in zip(*np.nonzero(depth), strict=True):
        x = a[0, 0] * u + a[0, 2]
        y = a[1, 1] * v + a[1, 2]
        col, row = int(np.floor(x + 0.5)), int(np.floor(y + 0.5))
        if 0 <= col < w and 0 <= row < h:
            z = depth[v, u]
            if out[row, col] == 0 or z < out[row, col]:
                out[row, col] = z
    return out


@pytest.mark.parametrize("near_first", [True, False])
def test_two_points_on_one_canvas_pixel_the_closest_wins(near_first: bool) -> None:
    # 8×8 → 4×4, same FOV: u ↦ u/2 − 0.25, so source columns 0 and 1 both land in column 0
    src = Intrinsics(100.0, 100.0, 3.5, 3.5, 8, 8)
    canvas = Intrinsics(50.0, 50.0, 1.5, 1.5, 4, 4)
    depth = np.zeros((8, 8), dtype=np.float32)
    depth[0, 0], depth[0, 1] = (5.0, 10.0) if near_first else (10.0, 5.0)
    depth[7, 7] = 3.0  # alone in canvas pixel (3, 3)
    adj = adjust_frame(_frame(src, depth=depth, depth_kind="lidar"), canvas)
    want = np.zeros((4, 4), dtype=np.float32)
    want[0, 0], want[3, 3] = 5.0, 3.0
    np.testing.assert_array_equal(adj.frame.depth, want)


def test_rerasterize_matches_a_brute_force_z_buffer() -> None:
    # a 3× shrink with an off-centre canvas: many collisions, some points pushed off-canvas
    src = Intrinsics(300.0, 300.0, 47.3, 20.1, 96, 48)
    canvas = Intrinsics(100.0, 100.0, 14.0, 9.0, 32, 20)
    rng = np.random.default_rng(7)
    depth = rng.uniform(1, 80, (48, 96)).astype(np.float32)
    depth[rng.random((48, 96)) > 0.5] = 0
    adj = adjust_frame(_frame(src, depth=depth, depth_kind="lidar"), canvas)
    want = _rerasterize_oracle(depth, adj.affine, 32, 20)
    assert np.count_nonzero(want) > 100
    np.testing.assert_array_equal(adj.frame.depth, want)


# -- RGB area pre-filter path (shrink > 2×): positions, not statistics -----------------------


def _blob(w: int, h: int, x0: float, y0: float, sigma: float) -> np.ndarray:
    y, x = np.mgrid[0:h, 0:w].astype(np.float64)
    g = np.exp(-((x - x0) ** 2 + (y - y0) ** 2) / (2 * sigma**2))
    return np.repeat((g * 250).round().astype(np.uint8)[:, :, None], 3, axis=2)


def _centroid(img: np.ndarray) -> tuple[float, float]:
    g = img[:, :, 0].astype(np.float64)
    y, x = np.mgrid[0 : g.shape[0], 0 : g.shape[1]]
    return float((g * x).sum() / g.sum()), float((g * y).sum() / g.sum())


@pytest.mark.parametrize("dx", [0.0, 0.25, 0.5, 0.75, 1.0])
def test_area_path_moves_a_dot_to_its_projected_position(dx: float) -> None:
    # 8× shrink, same FOV.  A blob centred at source (x0, y0) must come out centred at the
    # canvas position of that ray: K_C·K_S⁻¹·(x0, y0) = ((x0 − 399.5)/8 + 49.5, …).
    src = Intrinsics(800.0, 800.0, 399.5, 199.5, 800, 400)
    canvas = Intrinsics(100.0, 100.0, 49.5, 24.5, 100, 50)
    x0, y0 = 401.0 + 8 * dx, 203.0 + 8 * dx
    adj = adjust_frame(_frame(src, image=_blob(800, 400, x0, y0, 24.0)), canvas)
    cx, cy = _centroid(adj.frame.image)
    assert cx == pytest.approx((x0 - 399.5) / 8 + 49.5, abs=0.05)
    assert cy == pytest.approx((y0 - 199.5) / 8 + 24.5, abs=0.05)


def _crossing(profile: np.ndarray, level: float) -> float:
    """Sub-pixel position where a rising ``profile`` first crosses ``level``."""
    i = int(np.flatnonzero(profile >= level)[0])
    lo, hi = float(profile[i - 1]), float(profile[i])
    return i - 1 + (level - lo) / (hi - lo)


def _ramp(n: int, at: float, sigma: float) -> np.ndarray:
    """20 → 220 along ``n`` pixels, half-way at ``at`` (a smooth step: erf of width sigma)."""
    from scipy.special import erf

    x = np.arange(n, dtype=np.float64)
    return 20 + 200 * 0.5 * (1 + erf((x - at) / (np.sqrt(2) * sigma)))


@pytest.mark.parametrize(("shrink", "edge"), [(5, 251.5), (8, 399.5), (8, 403.5), (3, 150.2)])
def test_area_path_keeps_an_edge_where_the_geometry_puts_it(shrink: int, edge: float) -> None:
    # a vertical and a horizontal edge (half-way at source x = ``edge``, smooth over ~2 canvas
    # px): half-way up the edge sits at the canvas position (edge − c_S)/s + c_C.
    w, h = 100 * shrink, 60 * shrink
    src = Intrinsics(100.0 * shrink, 100.0 * shrink, (w - 1) / 2, (h - 1) / 2, w, h)
    canvas = Intrinsics(100.0, 100.0, 49.5, 29.5, 100, 60)
    prof = _ramp(w, edge, 1.5 * shrink)
    img = np.repeat(np.broadcast_to(prof, (h, w))[:, :, None], 3, axis=2).round()
    adj = adjust_frame(_frame(src, image=img.astype(np.uint8)), canvas)
    row = adj.frame.image[30, :, 0].astype(np.float64)
    assert _crossing(row, 120.0) == pytest.approx((edge - src.cx) / shrink + canvas.cx, abs=0.05)
    prof = _ramp(h, edge - 100, 1.5 * shrink)
    img = np.repeat(np.broadcast_to(prof[:, None], (h, w))[:, :, None], 3, axis=2).round()
    adj = adjust_frame(_frame(src, image=img.astype(np.uint8)), canvas)
    col = adj.frame.image[:, 50, 0].astype(np.float64)
    want = (edge - 100 - src.cy) / shrink + canvas.cy
    assert _crossing(col, 120.0) == pytest.approx(want, abs=0.05)


# -- found by the mutation check (bench/run_mutation.py fov; docs/testing.md) ----------------


def _shift_frame() -> tuple[Frame, Intrinsics]:
    """A 6×4 source on a 12×8 canvas, same focal length, shifted by (2.5, 1.5): canvas pixel
    x samples source x − 2.5, so canvas columns 2 and 8 map exactly onto the source edges
    −0.5 and 5.5 (inside, by the convention), column 1 and 9 outside."""
    src = Intrinsics(50.0, 50.0, 2.5, 1.5, 6, 4)
    canvas = Intrinsics(50.0, 50.0, 5.0, 3.0, 12, 8)
    rng = np.random.default_rng(3)
    f = _frame(
        src,
        depth=rng.uniform(1, 50, (4, 6)).astype(np.float32),
        depth_kind="dense",
        semantic=rng.integers(0, 19, (4, 6)).astype(np.uint8),
        instance=rng.integers(1, 1000, (4, 6)).astype(np.int32),
        motion=rng.integers(1, 2, (4, 6)).astype(np.uint8),
        extra={"note": 1},
    )
    return f, canvas


def test_nearest_planes_and_valid_at_the_exact_image_edges() -> None:
    f, canvas = _shift_frame()
    adj = adjust_frame(f, canvas)
    # columns 2..8 and rows 1..5 are real: x − 2.5 ∈ [−0.5, 5.5], y − 1.5 ∈ [−0.5, 3.5]
    cols, rows = np.arange(2, 9), np.arange(1, 6)
    want_valid = np.zeros((8, 12), dtype=np.uint8)
    want_valid[np.ix_(rows, cols)] = 1
    np.testing.assert_array_equal(adj.valid, want_valid)
    assert adj.valid.dtype == np.uint8  # (H, W) uint8, as documented
    np.testing.assert_array_equal(adj.frame.extra["valid"], want_valid)
    assert adj.frame.extra["note"] == 1
    # nearest source pixel: floor(x − 2.5 + 0.5) = x − 2, the right/bottom edge clipped in
    ix = np.clip(cols - 2, 0, 5)
    iy = np.clip(rows - 1, 0, 3)
    for name, fill in (("depth", 0), ("semantic", 255), ("instance", 0), ("motion", 0)):
        got, src = getattr(adj.frame, name), getattr(f, name)
        want = np.full((8, 12), fill, dtype=src.dtype)
        want[np.ix_(rows, cols)] = src[np.ix_(iy, ix)]
        np.testing.assert_array_equal(got, want, err_msg=name)
        assert got.dtype == src.dtype, name


def test_frame_without_optional_planes_stays_without_them() -> None:
    f, canvas = _shift_frame()
    f = replace(f, depth=None, depth_kind="none", semantic=None, instance=None, motion=None)
    adj = adjust_frame(f, canvas)
    assert (adj.frame.depth, adj.frame.semantic, adj.frame.instance, adj.frame.motion) == (
        None, None, None, None)


@pytest.mark.parametrize("method", ["naive-crop", "naive-resize"])
def test_adjust_frame_applies_the_method_it_is_given(method: str) -> None:
    src = Intrinsics(100.0, 100.0, 31.5, 15.5, 64, 32)
    canvas = Intrinsics(40.0, 40.0, 15.5, 11.5, 32, 24)
    f = _frame(src)
    a, k = frame_affine(src, canvas, method)
    adj = adjust_frame(f, canvas, method=method)
    np.testing.assert_array_equal(adj.affine, a)
    assert adj.frame.intrinsics == k and k != canvas


def test_sparse_points_past_the_right_and_bottom_edges_are_dropped() -> None:
    # scale 1, shift (+1, +1): source column 3 / row 3 land on canvas column / row 4 = W, H
    src = Intrinsics(50.0, 50.0, 1.5, 1.5, 4, 4)
    canvas = Intrinsics(50.0, 50.0, 2.5, 2.5, 4, 4)
    depth = np.zeros((4, 4), dtype=np.float32)
    depth[0, 3], depth[3, 0], depth[1, 1] = 7.0, 8.0, 9.0
    adj = adjust_frame(_frame(src, depth=depth, depth_kind="lidar"), canvas)
    want = np.zeros((4, 4), dtype=np.float32)
    want[2, 2] = 9.0
    np.testing.assert_array_equal(adj.frame.depth, want)
    assert adj.frame.depth.dtype == np.float32


def test_area_path_is_the_block_mean_for_an_integer_shrink() -> None:
    # 8× shrink on aligned grids: each canvas pixel is exactly an 8×8 source block, and an
    # area-weighted resampling gives that block's mean (plain bilinear would average 2×2)
    src = Intrinsics(800.0, 800.0, 399.5, 199.5, 800, 400)
    canvas = Intrinsics(100.0, 100.0, 49.5, 24.5, 100, 50)
    img = np.random.default_rng(5).integers(0, 256, (400, 800, 3)).astype(np.uint8)
    out = adjust_frame(_frame(src, image=img), canvas).frame.image.astype(np.float64)
    want = img.reshape(50, 8, 100, 8, 3).mean(axis=(1, 3))
    assert np.abs(out - want).max() <= 1.5


def test_area_path_moves_a_dot_off_centre_in_x_and_y_differently() -> None:
    # the x and y offsets of the affine differ (canvas principal point off-centre)
    src = Intrinsics(800.0, 800.0, 399.5, 199.5, 800, 400)
    canvas = Intrinsics(100.0, 100.0, 40.25, 30.75, 100, 50)
    x0, y0 = 430.0, 180.0
    adj = adjust_frame(_frame(src, image=_blob(800, 400, x0, y0, 24.0)), canvas)
    cx, cy = _centroid(adj.frame.image)
    assert cx == pytest.approx((x0 - 399.5) / 8 + 40.25, abs=0.05)
    assert cy == pytest.approx((y0 - 199.5) / 8 + 30.75, abs=0.05)


@pytest.mark.parametrize(
    ("src_f", "canvas_f"),
    [((1e-200, 1.0), (1e200, 1.0)),  # fx ratio overflows to inf
     ((1e200, 1.0), (1e-200, 1.0)),  # fx ratio underflows to 0
     ((1.0, 1e200), (1.0, 1e-200))],  # fy ratio underflows to 0
)
def test_degenerate_affine_is_refused(src_f: tuple[float, float],
                                      canvas_f: tuple[float, float]) -> None:
    src = Intrinsics(src_f[0], src_f[1], 3.5, 3.5, 8, 8)
    canvas = Intrinsics(canvas_f[0], canvas_f[1], 3.5, 3.5, 8, 8)
    with pytest.raises(UsageError, match="degenerate affine"):
        adjust_frame(_frame(src), canvas)
