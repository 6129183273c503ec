"""Edges of the camera and LiDAR maths that mutation testing found unguarded (issue 14).

Each test here kills surviving mutants of ``bench/run_mutation.py`` (docs/testing.md): the
boundary of each guard (z = 0, focal = 0, z = min_depth, exactly three columns), the errors'
messages and shapes, the dtypes promised in the docstrings, and the empty input.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from dstdata.camera import (
    apply_affine,
    backproject,
    focal_from_fov,
    fov_deg,
    project,
)
from dstdata.errors import IntrinsicsError, ShapeError
from dstdata.lidar import points_to_camera, rasterize_depth
from dstdata.types import Intrinsics, Pose

K = Intrinsics(100.0, 100.0, 49.5, 24.5, 100, 50)


def test_fov_and_focal_by_hand_and_their_bounds() -> None:
    assert fov_deg(50.0, 100) == pytest.approx(90.0)
    assert fov_deg(0.5, 1) == pytest.approx(90.0)  # a focal below 1 px is still a focal
    assert focal_from_fov(90.0, 100) == pytest.approx(50.0)
    assert focal_from_fov(60.0, 100) == pytest.approx(50 / math.tan(math.radians(30)))
    assert fov_deg(focal_from_fov(1e-3, 100), 100) == pytest.approx(1e-3)
    with pytest.raises(IntrinsicsError, match=r"focal=0\.0 px, expected > 0"):
        fov_deg(0.0, 100)
    with pytest.raises(IntrinsicsError, match="focal=-1"):
        fov_deg(-1.0, 100)
    for bad in (0.0, 180.0, -5.0, 200.0):
        with pytest.raises(IntrinsicsError, match=rf"fov={bad!r}°, expected 0 < fov < 180"):
            focal_from_fov(bad, 100)


def test_project_a_point_in_the_camera_plane_is_nan_without_warnings() -> None:
    # z = 0 divides by zero (and 0/0 for the centre): no RuntimeWarning, uv = NaN
    uv, z = project(K, [[1.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, -2.0], [0.0, 0.0, 2.0]])
    assert np.isnan(uv[:3]).all()
    assert uv[3].tolist() == [49.5, 24.5]
    assert z.tolist() == [0.0, 0.0, -2.0, 2.0]


def test_project_and_backproject_compute_in_float64() -> None:
    p32 = np.array([[0.1, -0.3, 7.0]], dtype=np.float32)
    uv, z = project(K, p32)
    assert uv.dtype == np.float64 and z.dtype == np.float64
    want = 100.0 * np.float64(p32[0, 0]) / np.float64(p32[0, 2]) + 49.5
    assert uv[0, 0] == want  # float32 arithmetic would round differently
    q = backproject(K, np.array([[59.5, 24.5]], dtype=np.float32), np.array([3.3], np.float32))
    assert q.dtype == np.float64
    assert q[0, 2] == np.float64(np.float32(3.3))
    assert q[0, 0] == (59.5 - 49.5) / 100.0 * np.float64(np.float32(3.3))


@pytest.mark.parametrize("shape", [(4,), (4, 2), (4, 4), (2, 3, 1)])
def test_project_rejects_other_shapes_naming_them(shape: tuple[int, ...]) -> None:
    with pytest.raises(ShapeError, match=r"expected \(N, 3\)") as e:
        project(K, np.ones(shape))
    assert e.value.actual == shape
    assert str(shape) in str(e.value)


@pytest.mark.parametrize(("uv", "z"), [((3, 3), (3,)), ((3,), (3,)), ((3, 2), (2,)),
                                       ((3, 2), (3, 1))])
def test_backproject_rejects_other_shapes_naming_them(
    uv: tuple[int, ...], z: tuple[int, ...]
) -> None:
    with pytest.raises(ShapeError, match=r"expected \(N, 2\) and \(N,\)") as e:
        backproject(K, np.ones(uv), np.ones(z))
    assert e.value.actual == (uv, z)
    assert f"uv {uv} and depth {z}" in str(e.value)


def test_apply_affine_rejects_other_shapes_naming_them() -> None:
    with pytest.raises(ShapeError, match=r"affine has shape \(3, 3\), expected \(2, 3\)") as e:
        apply_affine(np.eye(3), [[1.0, 2.0]])
    assert e.value.actual == (3, 3)


def test_points_to_camera_takes_three_or_more_columns() -> None:
    pose = Pose.from_rt(np.eye(3), [1.0, 2.0, 3.0])
    np.testing.assert_array_equal(points_to_camera([[0.0, 0.0, 0.0]], pose), [[1.0, 2.0, 3.0]])
    np.testing.assert_array_equal(points_to_camera([[1.0, 1.0, 1.0, 0.7]], pose),
                                  [[2.0, 3.0, 4.0]])  # intensity column ignored
    for shape in ((4, 2), (3,), (2, 3, 1)):
        with pytest.raises(ShapeError, match=r"expected \(N, ≥3\)") as e:
            points_to_camera(np.ones(shape), pose)
        assert e.value.actual == shape and str(shape) in str(e.value)


def test_rasterize_depth_edges() -> None:
    k = Intrinsics(10.0, 10.0, 1.5, 1.5, 4, 4)
    # empty input, as a plain list: an all-zero float32 image
    for empty in ([], np.zeros((0, 3))):
        d = rasterize_depth(empty, k)
        assert d.dtype == np.float32 and d.shape == (4, 4) and not d.any()
    # a point exactly at min_depth is dropped (z > min_depth), one just beyond is kept
    pts = np.array([[0.0, 0.0, 0.5], [0.075, 0.0, 0.5 + 1e-9]])  # columns 2 and 3 of row 2
    d = rasterize_depth(pts, k, min_depth_m=0.5)
    assert d.dtype == np.float32
    assert np.flatnonzero(d).tolist() == [2 * 4 + 3]


def test_rasterize_depth_projects_in_float64() -> None:
    # (rasterize_depth's own float64 conversion is redundant — project() converts again — so
    # its mutants are equivalent; this pins the behaviour, not the line)
    # KITTI's K; a float32 point (found by search) whose u = fx·x/z + cx is 529.49995 in
    # float64 — pixel 529 — but rounds to 529.5 — pixel 530 — in float32 arithmetic
    k = Intrinsics(721.5377, 721.5377, 609.5593, 172.854, 1242, 375)
    p = np.array([[-6.0488567, 0.0, 54.515533]], dtype=np.float32)
    u64 = 721.5377 * np.float64(p[0, 0]) / np.float64(p[0, 2]) + 609.5593
    assert 529.4999 < u64 < 529.5  # the premise of the test
    d = rasterize_depth(p, k)
    row = int(np.floor(172.854 + 0.5))
    assert d[row, 529] == p[0, 2] and d[row, 530] == 0.0
