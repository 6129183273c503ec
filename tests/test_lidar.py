import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from dstdata.lidar import pixel_of, points_to_camera, rasterize_depth
from dstdata.types import Intrinsics, Pose


def test_rounding_rule_by_hand() -> None:
    uv = np.array([[0.49, 0.5], [-0.5, -0.51], [2.5, 3.49999]])
    np.testing.assert_array_equal(pixel_of(uv), [[0, 1], [0, -1], [3, 3]])


def test_closest_point_wins_and_bounds() -> None:
    k = Intrinsics(10.0, 10.0, 1.5, 1.5, 4, 4)
    pts = np.array([
        [0.0, 0.0, 5.0],      # → (1.5, 1.5) → pixel (2, 2)
        [0.0, 0.0, 2.0],      # same pixel, closer: wins
        [0.0, 0.0, 9.0],      # same pixel, farther
        [-0.3, -0.3, 2.0],    # → (0, 0)
        [5.0, 0.0, 1.0],      # → u = 51.5: outside
        [0.0, 0.0, -3.0],     # behind the camera
    ])
    d = rasterize_depth(pts, k)
    expected = np.zeros((4, 4), np.float32)
    expected[2, 2] = 2.0
    expected[0, 0] = 2.0
    np.testing.assert_array_equal(d, expected)


@given(st.integers(0, 10_000))
def test_matches_a_per_point_loop(seed: int) -> None:
    rng = np.random.default_rng(seed)
    k = Intrinsics(20.0, 18.0, 7.3, 4.1, 16, 9)
    pts = np.column_stack(
        [rng.uniform(-8, 8, 300), rng.uniform(-5, 5, 300), rng.uniform(-1, 20, 300)]
    )
    ref = np.zeros((9, 16), np.float32)
    for x, y, z in pts:
        if z <= 1e-3:
            continue
        c, r = int(np.floor(k.fx * x / z + k.cx + 0.5)), int(np.floor(k.fy * y / z + k.cy + 0.5))
        if 0 <= c < 16 and 0 <= r < 9 and (ref[r, c] == 0 or z < ref[r, c]):
            ref[r, c] = z
    np.testing.assert_array_equal(rasterize_depth(pts, k), ref)


def test_points_to_camera_uses_the_pose() -> None:
    cam_T_lidar = Pose.from_rt(np.eye(3), [0.0, 0.0, -1.0])
    np.testing.assert_allclose(points_to_camera([[1.0, 2.0, 3.0, 0.7]], cam_T_lidar), [[1, 2, 2]])
