"""The lens model (dstdata.lens): the convention against a closed form written here, OpenCV's
inverse to convergence, the monotonic range, projection dropping folded points, and the
distortion's trip through Intrinsics, the frames table and adjust."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dstdata.camera import backproject, project, resize_intrinsics
from dstdata.errors import IntrinsicsError, UsageError
from dstdata.fov import adjust_frame
from dstdata.lens import distort, monotonic_radii, radial_limit, undistort
from dstdata.lidar import rasterize_depth
from dstdata.store.rows import frame_row, row_intrinsics
from dstdata.synth.drive import camera_mount
from dstdata.synth.recording import CameraSpec
from dstdata.synth.world import Box, World
from dstdata.testing import make_frame
from dstdata.types import Distortion, Frame, Intrinsics, Pose

BARREL = Distortion("radtan", (-0.28, 0.07, 0.0015, -0.001, 0.0))
K = Intrinsics(120.0, 121.0, 119.2, 80.3, 240, 160, BARREL)


def _radtan(c: tuple[float, ...], x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, ...]:
    """The radial-tangential model as OpenCV documents it, written out independently."""
    k1, k2, p1, p2, k3 = c
    r2 = x * x + y * y
    radial = 1 + k1 * r2 + k2 * r2**2 + k3 * r2**3
    return (x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x),
            y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y)


@settings(max_examples=30, deadline=None)
@given(st.lists(st.floats(-0.6, 0.6), min_size=2, max_size=2),
       st.floats(-0.3, 0.1), st.floats(-0.05, 0.1), st.floats(-0.003, 0.003))
def test_distort_is_the_documented_polynomial(xy: list[float], k1: float, k2: float,
                                              p: float) -> None:
    c = (k1, k2, p, -p / 2, 0.01)
    got = distort(Distortion("radtan", c), [xy])[0]
    want = _radtan(c, np.array(xy[0]), np.array(xy[1]))
    np.testing.assert_allclose(got, want, atol=1e-12)


def test_pixels_project_through_k_with_integer_centres() -> None:
    p = np.array([[0.3, -0.2, 1.0], [0.0, 0.0, 4.0]]) * 5.0
    uv, z = project(K, p)
    xd, yd = _radtan(BARREL.coeffs, p[:, 0] / p[:, 2], p[:, 1] / p[:, 2])
    np.testing.assert_allclose(uv, np.stack([K.fx * xd + K.cx, K.fy * yd + K.cy], 1), atol=1e-9)
    assert uv[1].tolist() == [K.cx, K.cy] and z.tolist() == [5.0, 20.0]


def test_undistort_inverts_over_the_whole_image() -> None:
    u, v = np.meshgrid(np.arange(K.width, dtype=float), np.arange(K.height, dtype=float))
    uv = np.stack([u.ravel(), v.ravel()], 1)
    n = undistort(K, uv)
    xd, yd = _radtan(BARREL.coeffs, n[:, 0], n[:, 1])
    back = np.stack([K.fx * xd + K.cx, K.fy * yd + K.cy], 1)
    assert np.abs(back - uv).max() < 1e-9  # OpenCV, iterated to convergence
    pts = backproject(K, uv, np.full(len(uv), 7.0))
    np.testing.assert_allclose(project(K, pts)[0], uv, atol=1e-9)


def test_radial_limit_and_monotonic_range_by_hand() -> None:
    # 1 + 3·k1·s = 0  →  s = 1/(0.6)  for k1 = -0.2;  distorted radius there r(1 + k1 r²)
    d = Distortion("radtan", (-0.2, 0.0, 0.0, 0.0, 0.0))
    r = math.sqrt(1 / 0.6)
    assert radial_limit(d) == pytest.approx(r, rel=1e-12)
    corner, limit = monotonic_radii(d, 50.0, 50.0, 49.5, 49.5, 100, 100)
    assert corner == pytest.approx(math.sqrt(2)) and limit == pytest.approx(r * (1 - 0.2 * r * r))
    # k2 > 0 with a negative discriminant never turns
    assert radial_limit(Distortion("radtan", (-0.3, 0.1, 0.0, 0.0, 0.0))) == math.inf
    # a cubic-only lens: 1 + 7·k3·s³ = 0
    k3 = Distortion("radtan", (0.0, 0.0, 0.0, 0.0, -0.05))
    assert radial_limit(k3) == pytest.approx((1 / 0.35) ** (1 / 6), rel=1e-9)


def test_a_lens_that_folds_inside_its_image_is_rejected() -> None:
    with pytest.raises(IntrinsicsError, match="folds over inside the 100x100 image"):
        Intrinsics(50.0, 50.0, 49.5, 49.5, 100, 100,
                   Distortion("radtan", (-0.2, 0.0, 0.0, 0.0, 0.0)))
    Intrinsics(200.0, 200.0, 49.5, 49.5, 100, 100,  # the same lens, narrow: fine
               Distortion("radtan", (-0.2, 0.0, 0.0, 0.0, 0.0)))


@pytest.mark.parametrize(("model", "coeffs", "text"), [
    ("fisheye", (0.1,), "not known"),
    ("radtan", (0.1, 0.0), "takes 5 coefficients"),
    ("radtan", (0.1, math.nan, 0.0, 0.0, 0.0), "k2=nan"),
])
def test_bad_distortion_records(model: str, coeffs: tuple[float, ...], text: str) -> None:
    with pytest.raises(IntrinsicsError, match=text):
        Distortion(model, coeffs)


def test_points_beyond_the_turning_radius_are_dropped_not_folded_back() -> None:
    d = Distortion("radtan", (-0.2, 0.0, 0.0, 0.0, 0.0))
    k = Intrinsics(200.0, 200.0, 49.5, 49.5, 100, 100, d)
    # far outside the 28° field of view (x/z = 2.15 > r_lim = 1.29) ...
    p = np.array([[2.15, 0.0, 1.0], [0.1, 0.0, 1.0]])
    folded = _radtan(d.coeffs, p[:, 0], p[:, 1])[0] * k.fx + k.cx
    assert 0 <= folded[0] < k.width  # ... the bare polynomial puts it inside the image
    uv, _ = project(k, p)
    assert np.isnan(uv[0]).all() and np.isfinite(uv[1]).all()
    depth = rasterize_depth(p * 10.0, k)
    assert np.count_nonzero(depth) == 1  # only the real point


def test_distortion_survives_resize_dict_and_table_row() -> None:
    small = resize_intrinsics(K, 120, 80)
    assert small.distortion == BARREL
    assert Intrinsics.from_dict(K.to_dict()) == K
    assert Intrinsics.from_dict(K.pinhole().to_dict()) == K.pinhole()
    frame = make_frame(0, size=(240, 160), intrinsics=K)
    row = frame_row(frame, index=0, checksum="x")
    assert (row["distortion_model"], row["distortion"]) == ("radtan", list(BARREL.coeffs))
    assert row_intrinsics(row) == K
    old = {k: v for k, v in row.items() if not k.startswith("distortion")}
    assert row_intrinsics(old) == K.pinhole()  # tables written before the columns: pinhole
    assert "distortion" in repr(K) and "distortion" not in repr(K.pinhole())


def _wall_frame(k: Intrinsics, kind: str) -> Frame:
    world = World(boxes=(Box(lo=(30.0, -100.0, -5.0), hi=(31.0, 100.0, 15.0)),), road=None)
    image, depth, _, _ = world.render(CameraSpec("c", k, Pose.identity()),
                                      camera_mount(height_m=1.65), 0.0)
    if kind == "lidar":
        keep = np.random.default_rng(0).random(depth.shape) < 0.25
        depth = np.where(keep, depth, 0).astype(np.float32)
    return Frame(image=image, intrinsics=k, dataset="s", sequence="s", frame_key="0",
                 camera="c", timestamp_us=0, depth=depth, depth_kind=kind)


@pytest.mark.parametrize("kind", ["dense", "lidar"])
def test_adjust_undistorts_a_fronto_parallel_wall_exactly(kind: str) -> None:
    """z is the same for every pixel of a wall facing the camera: the undistorted frame
    holds exactly the direct pinhole render's depth, and is pinhole."""
    canvas = Intrinsics(100.0, 100.0, 79.5, 59.5, 160, 120)
    src = _wall_frame(K, kind)
    adj = adjust_frame(src, canvas)
    direct = _wall_frame(canvas, "dense")
    assert adj.frame.intrinsics == canvas and adj.frame.intrinsics.is_pinhole
    both = (adj.valid == 1) & (adj.frame.depth > 0) & (direct.depth > 0)
    assert both.sum() > (1500 if kind == "lidar" else 10000)
    np.testing.assert_allclose(adj.frame.depth[both], direct.depth[both], rtol=1e-6)


def test_training_and_native_scoring_refuse_a_distorted_domain(tmp_path: Path) -> None:
    """The trainer's warps and --native's affine are pinhole maths: a distorted native domain
    must go through adjust first, and says so."""
    from dstdata.adjust import adjust_domain
    from dstdata.store import create_store, spec_for_frames, write_frames
    from dsttrain.data import TripletDataset
    from dsttrain.store_eval import native_pairs

    k = Intrinsics(40.0, 40.0, 23.5, 11.5, 48, 24, BARREL)
    frames = [make_frame(i, intrinsics=k) for i in range(4)]
    store = create_store(tmp_path / "s")
    write_frames(store, "lens", frames, spec=spec_for_frames(frames, shard_frames=4))
    with pytest.raises(UsageError, match="lens distortion"):
        TripletDataset(store.domain("lens"))
    adjust_domain(store, "lens", "flat", k.pinhole())
    assert len(TripletDataset(store.domain("flat"))) == 2  # the undistorted domain trains
    with pytest.raises(UsageError, match="lens distortion"):
        native_pairs(store.domain("flat"), "pred/x", [0])
