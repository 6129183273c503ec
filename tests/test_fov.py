"""FOV adjustment: hand-computed cases and properties."""

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from dstdata.camera import apply_affine, project
from dstdata.errors import UsageError
from dstdata.fov import adjust_frame, frame_affine, valid_mask
from dstdata.testing import make_frame
from dstdata.types import Frame, Intrinsics


def _frame(k: Intrinsics, *, dense: bool = False, seed: int = 0) -> Frame:
    f = make_frame(0, size=(k.width, k.height), intrinsics=k, seed=seed, semantic=True)
    if dense:
        from dataclasses import replace

        rng = np.random.default_rng(seed)
        f = replace(f, depth=rng.uniform(1, 50, (k.height, k.width)).astype(np.float32),
                    depth_kind="dense")
    return f


def test_source_narrower_than_target_is_padded() -> None:
    # source FOV 53° (fx 100 over 100 px), canvas FOV 90° (fx 50): the source fills the middle half
    src = Intrinsics(100, 100, 49.5, 49.5, 100, 100)
    canvas = Intrinsics(50, 50, 49.5, 49.5, 100, 100)
    a, k = frame_affine(src, canvas)
    np.testing.assert_allclose(a, [[0.5, 0, 24.75], [0, 0.5, 24.75]])
    assert k == canvas
    valid = valid_mask(a, (100, 100), (100, 100))
    # source extent [-0.5, 99.5] → canvas [24.5, 74.5]: columns 25..74 are real pixels
    assert valid[50].nonzero()[0].tolist() == list(range(25, 75))
    adj = adjust_frame(_frame(src), canvas)
    assert adj.frame.intrinsics == canvas
    assert not adj.frame.depth[valid == 0].any()
    assert (adj.frame.semantic[valid == 0] == 255).all()


def test_source_wider_is_cropped_by_the_paper_width() -> None:
    src = Intrinsics(50, 50, 99.5, 49.5, 200, 100)  # FOV 127°
    canvas = Intrinsics(200, 200, 63.5, 31.5, 128, 64)
    a, _ = frame_affine(src, canvas)
    # canvas extent [-0.5, 127.5] maps back to a source window of width w_T·f_S/f_T = 32 px
    lo, hi = (np.array([-0.5, 127.5]) - a[0, 2]) / a[0, 0]
    assert hi - lo == pytest.approx(128 * 50 / 200)
    lo_y, hi_y = (np.array([-0.5, 63.5]) - a[1, 2]) / a[1, 1]
    assert hi_y - lo_y == pytest.approx(64 * 50 / 200)
    # centred on the principal point
    assert (lo + hi) / 2 == pytest.approx(src.cx)
    assert valid_mask(a, (200, 100), (128, 64)).all()


def test_off_centre_principal_point_and_anisotropic_focal() -> None:
    src = Intrinsics(300, 240, 100.0, 30.0, 320, 120)
    canvas = Intrinsics(150, 150, 80.0, 60.0, 160, 120)
    a, k = frame_affine(src, canvas)
    np.testing.assert_allclose(a, [[0.5, 0, 80 - 0.5 * 100], [0, 150 / 240, 60 - 150 / 240 * 30]])
    # the principal point goes to the principal point
    np.testing.assert_allclose(apply_affine(a, [[src.cx, src.cy]]), [[canvas.cx, canvas.cy]])
    assert k == canvas


@given(
    st.floats(100, 2000), st.floats(0.8, 1.2), st.floats(0.3, 0.7), st.floats(0.3, 0.7),
    st.floats(100, 2000), st.floats(0.8, 1.2), st.floats(0.3, 0.7), st.floats(0.3, 0.7),
    st.lists(st.tuples(st.floats(-20, 20), st.floats(-10, 10), st.floats(1, 100)), min_size=1,
             max_size=10),
)
def test_affine_maps_source_projections_to_canvas_projections(
    fs: float, ars: float, pxs: float, pys: float, fc: float, arc: float, pxc: float, pyc: float,
    pts: list,
) -> None:
    src = Intrinsics(fs, fs * ars, pxs * 1241, pys * 374, 1242, 375)
    canvas = Intrinsics(fc, fc * arc, pxc * 959, pyc * 607, 960, 608)
    a, k = frame_affine(src, canvas)
    assert k == canvas
    p = np.asarray(pts)
    np.testing.assert_allclose(apply_affine(a, project(src, p)[0]), project(canvas, p)[0],
                               rtol=1e-9, atol=1e-6)


def test_depth_values_are_never_changed_or_interpolated() -> None:
    src = Intrinsics(120, 110, 60.3, 20.7, 128, 48)
    canvas = Intrinsics(90, 90, 40.0, 30.0, 96, 64)
    for dense in (False, True):
        f = _frame(src, dense=dense, seed=3)
        adj = adjust_frame(f, canvas)
        out = adj.frame.depth[adj.frame.depth > 0]
        assert np.isin(out, f.depth[f.depth > 0]).all()
        assert np.isin(adj.frame.semantic[adj.valid == 1], f.semantic).all()


def test_sparse_depth_moves_each_point_to_its_canvas_pixel() -> None:
    src = Intrinsics(100, 100, 15.5, 7.5, 32, 16)
    canvas = Intrinsics(200, 200, 31.5, 15.5, 64, 32)  # 2× upscale, same FOV
    f = _frame(src)
    adj = adjust_frame(f, canvas)
    v, u = np.nonzero(f.depth)
    # u → 2u + 0.5 → pixel floor(2u + 1) = 2u + 1 ; same for v
    np.testing.assert_array_equal(adj.frame.depth[2 * v + 1, 2 * u + 1], f.depth[v, u])
    assert np.count_nonzero(adj.frame.depth) == len(v)


def test_naive_methods_record_their_true_intrinsics() -> None:
    src = Intrinsics(721.5, 721.5, 609.6, 172.9, 1242, 375)
    canvas = Intrinsics(1081.7, 1081.7, 479.5, 303.5, 960, 608)
    a, k = frame_affine(src, canvas, "naive-crop")
    assert (a[0, 0], k.fx, k.width, k.height) == (1.0, 721.5, 960, 608)
    assert k.cx == pytest.approx(609.6 - (1242 - 960) / 2)
    a, k = frame_affine(src, canvas, "naive-resize")
    assert a[0, 0] == pytest.approx(960 / 1242)
    assert k.fx == pytest.approx(721.5 * 960 / 1242)
    # whatever the method, the recorded K is the K of the result: projection agrees
    p = np.array([[1.0, 0.5, 10.0], [-3.0, 1.0, 20.0]])
    np.testing.assert_allclose(apply_affine(a, project(src, p)[0]), project(k, p)[0], atol=1e-9)
    with pytest.raises(UsageError, match="method 'zoom' unknown"):
        frame_affine(src, canvas, "zoom")


def test_strong_shrink_uses_area_prefilter_and_keeps_geometry() -> None:
    # a checkerboard shrunk 8×: area averaging gives mid-grey, plain bilinear would alias
    src = Intrinsics(800, 800, 399.5, 199.5, 800, 400)
    canvas = Intrinsics(100, 100, 49.5, 24.5, 100, 50)
    img = ((np.indices((400, 800)).sum(axis=0) % 2) * 255).astype(np.uint8)
    f = _frame(src)
    from dataclasses import replace

    f = replace(f, image=np.repeat(img[:, :, None], 3, axis=2))
    out = adjust_frame(f, canvas).frame.image
    assert abs(float(out.mean()) - 127.5) < 2
    assert float(out.std()) < 5
