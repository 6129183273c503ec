import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from dstdata.errors import IntrinsicsError, PoseError, ShapeError
from dstdata.testing import make_frame
from dstdata.types import Frame, Intrinsics, Pose


def test_intrinsics_fov_and_matrix() -> None:
    k = Intrinsics(fx=500, fy=400, cx=319.5, cy=239.5, width=640, height=480)
    assert k.fov_x_deg == pytest.approx(math.degrees(2 * math.atan(640 / 1000)))
    assert k.fov_y_deg == pytest.approx(math.degrees(2 * math.atan(480 / 800)))
    np.testing.assert_array_equal(k.matrix(), [[500, 0, 319.5], [0, 400, 239.5], [0, 0, 1]])
    assert Intrinsics.from_matrix(k.matrix(), 640, 480) == k


def test_intrinsics_from_fov_is_centred() -> None:
    k = Intrinsics.from_fov(90.0, 200, 100)
    assert k.fx == pytest.approx(100.0)
    assert (k.cx, k.cy) == (99.5, 49.5)
    assert k.fov_x_deg == pytest.approx(90.0)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"fx": 0.0}, r"fx=0.0, expected a finite value > 0"),
        ({"fy": -3.0}, r"fy=-3.0"),
        ({"fx": float("nan")}, r"fx=nan"),
        ({"cx": 1e4}, r"cx=10000.0 is far outside the 640x480 image"),
        ({"cy": float("nan")}, r"cy=nan"),
        ({"width": 0}, r"width=0, expected a positive integer"),
        ({"height": 2.5}, r"height=2.5"),
    ],
)
def test_intrinsics_rejects_bad_values(kwargs: dict, match: str) -> None:
    base = {"fx": 500.0, "fy": 500.0, "cx": 319.5, "cy": 239.5, "width": 640, "height": 480}
    with pytest.raises(IntrinsicsError, match=match):
        Intrinsics(**{**base, **kwargs})


def test_intrinsics_dict_round_trip_and_missing_field() -> None:
    k = Intrinsics(1, 2, 3, 4, 10, 8)
    assert Intrinsics.from_dict(k.to_dict()) == k
    with pytest.raises(IntrinsicsError, match="lacks field 'cy'"):
        Intrinsics.from_dict({"fx": 1, "fy": 1, "cx": 1, "width": 4, "height": 4})


def test_pose_quaternion_orders_agree() -> None:
    # 90° about z: w = cos45, z = sin45
    c = math.sqrt(0.5)
    a = Pose.from_quat_wxyz([c, 0, 0, c], [1, 2, 3])
    b = Pose.from_quat_xyzw([0, 0, c, c], [1, 2, 3])
    assert a == b
    np.testing.assert_allclose(a.apply([[1.0, 0.0, 0.0]]), [[1.0, 3.0, 3.0]], atol=1e-12)


def test_pose_rejects_non_unit_quaternion_and_non_rigid_matrix() -> None:
    with pytest.raises(PoseError, match=r"norm 2, expected a unit quaternion"):
        Pose.from_quat_wxyz([2, 0, 0, 0], [0, 0, 0])
    m = np.eye(4)
    m[0, 0] = 2
    with pytest.raises(PoseError, match="not orthonormal"):
        Pose(m)
    with pytest.raises(ShapeError, match=r"\(3, 3\), expected \(4, 4\)"):
        Pose(np.eye(3))


unit_quat = st.lists(st.floats(-1, 1), min_size=4, max_size=4).filter(
    lambda q: np.linalg.norm(q) > 0.1
)
vec3 = st.lists(st.floats(-100, 100), min_size=3, max_size=3)


@given(unit_quat, vec3, unit_quat, vec3)
def test_pose_inverse_and_composition(q1: list, t1: list, q2: list, t2: list) -> None:
    a = Pose.from_quat_wxyz(np.asarray(q1) / np.linalg.norm(q1), t1)
    b = Pose.from_quat_wxyz(np.asarray(q2) / np.linalg.norm(q2), t2)
    np.testing.assert_allclose((a @ a.inverse()).matrix, np.eye(4), atol=1e-9)
    p = np.array([[1.0, -2.0, 3.0]])
    np.testing.assert_allclose((a @ b).apply(p), a.apply(b.apply(p)), atol=1e-9)
    # quaternion round trip (sign fixed to w >= 0)
    q = a.quat_wxyz()
    np.testing.assert_allclose(Pose.from_quat_wxyz(q, t1).matrix, a.matrix, atol=1e-9)


def test_frame_checks_shapes_and_depth() -> None:
    f = make_frame(0, size=(8, 4))
    assert f.name == "fake/seq0/0000000000"
    with pytest.raises(ShapeError, match=r"image has shape \(4, 7, 3\).*expected \(4, 8, 3\)"):
        Frame(image=np.zeros((4, 7, 3), np.uint8), intrinsics=f.intrinsics, dataset="d",
              sequence="s", frame_key="k", camera="c", timestamp_us=0)
    bad = f.depth.copy()
    bad[0, 0] = np.nan
    with pytest.raises(ShapeError, match=r"frame d/s/k .*NaN"):
        Frame(image=f.image, intrinsics=f.intrinsics, dataset="d", sequence="s", frame_key="k",
              camera="c", timestamp_us=0, depth=bad, depth_kind="lidar")
    with pytest.raises(ShapeError, match="depth_kind='lidar' but no depth"):
        Frame(image=f.image, intrinsics=f.intrinsics, dataset="d", sequence="s", frame_key="k",
              camera="c", timestamp_us=0, depth_kind="lidar")
