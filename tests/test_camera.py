import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from dstdata.camera import (
    affine_between,
    apply_affine,
    backproject,
    crop_intrinsics,
    equal_fov_crop_size,
    fov_deg,
    invert_affine,
    project,
    resize_intrinsics,
)
from dstdata.types import Intrinsics


def test_identity_projection() -> None:
    k = Intrinsics(1.0, 1.0, 0.0, 0.0, 4, 4)
    uv, z = project(k, [[0.5, -0.25, 2.0], [1.0, 1.0, -1.0]])
    np.testing.assert_allclose(uv[0], [0.25, -0.125])
    assert np.isnan(uv[1]).all()
    np.testing.assert_allclose(z, [2.0, -1.0])


def test_resize_2x_by_hand() -> None:
    # Pixel 0 spans [-0.5, 0.5]; doubling puts the old centre 0 at new 0.5 - hence c' = 2c + 0.5.
    k = Intrinsics(100.0, 80.0, 10.0, 20.0, 64, 48)
    r = resize_intrinsics(k, 128, 96)
    assert (r.fx, r.fy, r.cx, r.cy) == (200.0, 160.0, 20.5, 40.5)
    # centred principal point stays centred
    c = Intrinsics(100.0, 100.0, 31.5, 23.5, 64, 48)
    assert resize_intrinsics(c, 32, 24).cx == pytest.approx(15.5)


def test_crop_centred_and_off_centre() -> None:
    k = Intrinsics(100.0, 100.0, 31.5, 23.5, 64, 48)
    c = crop_intrinsics(k, 16, 12, 32, 24)
    assert (c.cx, c.cy, c.width, c.height) == (15.5, 11.5, 32, 24)  # still centred
    o = crop_intrinsics(k, 0, 20, 40, 20)
    assert (o.cx, o.cy) == (31.5, 3.5)
    assert o.fx == k.fx


def test_fov_by_hand() -> None:
    assert fov_deg(50.0, 100.0) == pytest.approx(90.0)
    assert fov_deg(721.5377, 1242) == pytest.approx(81.4, abs=0.05)


intr = st.builds(
    lambda fx, a, w, h, px, py: Intrinsics(fx, fx * a, px * (w - 1), py * (h - 1), w, h),
    st.floats(50, 3000), st.floats(0.8, 1.25), st.integers(16, 4000), st.integers(16, 3000),
    st.floats(0.2, 0.8), st.floats(0.2, 0.8),
)
points = st.lists(
    st.tuples(st.floats(-50, 50), st.floats(-20, 20), st.floats(0.5, 200)), min_size=1, max_size=20
)


@given(intr, st.integers(16, 4000), st.integers(16, 3000))
def test_resize_then_inverse_is_identity(k: Intrinsics, w: int, h: int) -> None:
    back = resize_intrinsics(resize_intrinsics(k, w, h), k.width, k.height)
    np.testing.assert_allclose(
        [back.fx, back.fy, back.cx, back.cy], [k.fx, k.fy, k.cx, k.cy], rtol=1e-9, atol=1e-9
    )


@given(intr, st.integers(16, 4000), st.integers(16, 3000), points)
def test_projection_commutes_with_resize(k: Intrinsics, w: int, h: int, pts: list) -> None:
    p = np.asarray(pts)
    uv, _ = project(k, p)
    uv_r, _ = project(resize_intrinsics(k, w, h), p)
    sx, sy = w / k.width, h / k.height
    expected = np.stack([sx * (uv[:, 0] + 0.5) - 0.5, sy * (uv[:, 1] + 0.5) - 0.5], axis=1)
    np.testing.assert_allclose(uv_r, expected, rtol=1e-9, atol=1e-6)


@given(intr, points)
def test_backproject_inverts_project(k: Intrinsics, pts: list) -> None:
    p = np.asarray(pts)
    uv, z = project(k, p)
    np.testing.assert_allclose(backproject(k, uv, z), p, rtol=1e-9, atol=1e-9)


@given(intr, intr, points)
def test_affine_maps_projections_between_cameras(s: Intrinsics, t: Intrinsics, pts: list) -> None:
    p = np.asarray(pts)
    a = affine_between(s, t)
    np.testing.assert_allclose(apply_affine(a, project(s, p)[0]), project(t, p)[0],
                               rtol=1e-9, atol=1e-6)
    np.testing.assert_allclose(apply_affine(invert_affine(a), project(t, p)[0]),
                               project(s, p)[0], rtol=1e-9, atol=1e-6)


@given(intr, intr)
def test_paper_crop_width_gives_equal_fov(s: Intrinsics, t: Intrinsics) -> None:
    w, h = equal_fov_crop_size(s, t)
    # the window w_T·f_S/f_T of the source spans the same angle as the whole target
    assert 2 * math.degrees(math.atan(w / (2 * s.fx))) == pytest.approx(t.fov_x_deg, rel=1e-9)
    assert 2 * math.degrees(math.atan(h / (2 * s.fy))) == pytest.approx(t.fov_y_deg, rel=1e-9)
