"""World check of lens distortion (issue 21): a synthetic camera with radial-tangential
distortion — a 90° lens with k1 = -0.28, so straight lines bow by several pixels.

* LiDAR points projected through the lens model land where the world renders them: the
  rendered inverse depth, interpolated at the projected sub-pixel position, matches the
  point's; the mismatch divided by the local inverse-depth gradient is the position error in
  pixels (≤ 0.5 px; projecting with the pinhole part alone is off by pixels, the control).
* ``adjust`` onto a pinhole canvas makes the world's straight edges straight (a wall's top
  and foot across the whole view, from the labels): residuals of a line fit ≤ 0.6 px RMS
  (the labels' nearest-sampling steps), where the distorted image bows them by pixels, and
  the line lies where the canvas camera puts the world's edge (< 0.3 px).
* its depth matches the world's rendered straight through the canvas camera within 1 %.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from scipy.spatial import cKDTree

from dstdata.camera import project
from dstdata.fov import adjust_frame
from dstdata.lens import undistort
from dstdata.lidar import rasterize_depth
from dstdata.synth.drive import camera_mount, ego_pose
from dstdata.synth.recording import CameraSpec, LidarSpec
from dstdata.synth.world import BUILDING, ROAD, SKY, Box, Road, World
from dstdata.types import Distortion, Frame, Intrinsics, Pose

LENS = Distortion("radtan", (-0.28, 0.07, 0.0015, -0.001, 0.0))
K = Intrinsics(120.0, 120.0, 119.2, 80.3, 240, 160, LENS)
CANVAS = Intrinsics(110.0, 110.0, 111.5, 71.5, 224, 144)  # pinhole, a little narrower


def _frame(k: Intrinsics, render: tuple[np.ndarray, ...], kind: str = "dense") -> Frame:
    image, depth, semantic, instance = render
    return Frame(image=image, intrinsics=k, dataset="s", sequence="s", frame_key="0",
                 camera="c", timestamp_us=0, depth=depth, depth_kind=kind, semantic=semantic,
                 instance=instance)


def _render(world: World, k: Intrinsics, pose: Pose) -> tuple[np.ndarray, ...]:
    return world.render(CameraSpec("c", k, Pose.identity()), pose, 0.0)


@pytest.fixture(scope="module")
def street() -> tuple[World, Pose, Pose]:
    world = World.generate(7)
    ego = ego_pose(3.0, start_x_m=20.0, speed_mps=10.0, lane_y_m=world.ego_lane_y)
    return world, ego, ego @ camera_mount(height_m=1.6)


def _bilinear(a: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    u0, v0 = np.floor(u).astype(int), np.floor(v).astype(int)
    fu, fv = u - u0, v - v0
    return (a[v0, u0] * (1 - fu) * (1 - fv) + a[v0, u0 + 1] * fu * (1 - fv)
            + a[v0 + 1, u0] * (1 - fu) * fv + a[v0 + 1, u0 + 1] * fu * fv)


def _position_error_px(k: Intrinsics, render: tuple[np.ndarray, ...], points_cam: np.ndarray,
                       uv: np.ndarray) -> np.ndarray:
    """Pixels between where ``uv`` puts each point and where the render shows it, measured
    along the inverse-depth gradient on smooth surfaces (2×2 neighbourhood of one label and
    instance, not sky, closer than 60 m, gradient ≥ 0.2 % per px)."""
    _, depth, sem, inst = render
    inv = np.where(depth > 0, 1.0 / np.maximum(depth, 1e-9), 0.0)
    u, v = uv[:, 0], uv[:, 1]
    ok = np.isfinite(uv).all(1) & (u > 1) & (u < k.width - 2) & (v > 1) & (v < k.height - 2)
    u, v, z = u[ok], v[ok], points_cam[ok, 2]
    u0, v0 = np.floor(u).astype(int), np.floor(v).astype(int)
    corners = [(v0, u0), (v0, u0 + 1), (v0 + 1, u0), (v0 + 1, u0 + 1)]
    s4 = np.stack([sem[c] for c in corners], 1)
    i4 = np.stack([inst[c] for c in corners], 1)
    grad = np.hypot(inv[v0, u0 + 1] - inv[v0, u0], inv[v0 + 1, u0] - inv[v0, u0])
    at = _bilinear(inv, u, v)
    smooth = ((s4 == s4[:, :1]).all(1) & (s4[:, 0] != SKY) & (i4 == i4[:, :1]).all(1)
              & (grad > 0.002 * at) & (z < 60.0))
    return np.abs(1.0 / z - at)[smooth] / grad[smooth]


def _lidar_in_camera(street: tuple[World, Pose, Pose], *, beams: int, lowest_deg: float,
                     step_deg: float) -> np.ndarray:
    """A LiDAR scan of the street (up to +2°, 1.9 m over the vehicle origin, at the camera's
    instant) as (N, 3) camera-frame points, metres."""
    world, ego, cam_pose = street
    lidar = LidarSpec(vehicle_T_lidar=Pose.from_rt(np.eye(3), [1.0, 0.0, 1.9]),
                      elevations_deg=tuple(np.linspace(lowest_deg, 2.0, beams)),
                      azimuth_step_deg=step_deg, min_range_m=1.0, max_range_m=120.0)
    w_T_l = ego @ lidar.vehicle_T_lidar
    pts, _ = world.scan(lidar, w_T_l, 0.0, rng_seed=0)
    return cam_pose.inverse().apply(w_T_l.apply(pts[:, :3].astype(np.float64)))


def test_lidar_points_project_where_the_world_renders_them(
        street: tuple[World, Pose, Pose], capsys: pytest.CaptureFixture[str]) -> None:
    world, _, cam_pose = street
    p_cam = _lidar_in_camera(street, beams=48, lowest_deg=-24.0, step_deg=0.15)
    render = _render(world, K, cam_pose)
    err = _position_error_px(K, render, p_cam, project(K, p_cam)[0])
    pinhole = _position_error_px(K, render, p_cam, project(K.pinhole(), p_cam)[0])
    with capsys.disabled():
        print(f"\n  LiDAR → distorted camera: {len(err)} points, median {np.median(err):.4f} px,"
              f" 99th percentile {np.percentile(err, 99):.3f} px; pinhole part only: median "
              f"{np.median(pinhole):.2f} px")
    assert len(err) > 20000
    assert np.median(err) < 0.01 and np.percentile(err, 99) <= 0.5
    assert np.median(pinhole) > 1.0  # the control: ignoring the lens misplaces points


def _edge_points(sem: np.ndarray, above: int, below: int, axis: int,
                 cols: slice) -> np.ndarray:
    """Sub-pixel boundary points (x, y) between label ``above`` and ``below`` along ``axis``
    (0: a label change down a column, 1: along a row), inside the column range ``cols``."""
    a, b = (sem[:-1], sem[1:]) if axis == 0 else (sem[:, :-1], sem[:, 1:])
    r, c = np.nonzero((a == above) & (b == below))
    pts = np.stack([c, r + 0.5], 1) if axis == 0 else np.stack([c + 0.5, r], 1)
    keep = (pts[:, 0] >= cols.start) & (pts[:, 0] < cols.stop)
    return pts[keep].astype(np.float64)


def _plain_rms(pts: np.ndarray) -> float:
    """RMS perpendicular residual (px) of ``pts`` to their total-least-squares line."""
    c = pts - pts.mean(0)
    return float(np.sqrt(np.mean((c @ np.linalg.svd(c)[2][1]) ** 2)))


def _line_fit(pts: np.ndarray) -> tuple[float, float, np.ndarray, np.ndarray]:
    """Total-least-squares line through ``pts`` (N, 2) px, refitted once without the points
    more than 2 px off (stray label pixels where the pole meets the ground): ``(rms,
    outliers, centre, normal)`` — RMS perpendicular residual (px) of the kept points, the
    fraction dropped, and the line."""
    def fit(p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        c = p.mean(0)
        return c, np.linalg.svd(p - c)[2][1]
    centre, normal = fit(pts)
    keep = np.abs((pts - centre) @ normal) <= 2.0
    centre, normal = fit(pts[keep])
    rms = float(np.sqrt(np.mean(((pts[keep] - centre) @ normal) ** 2)))
    return rms, float(1 - keep.mean()), centre, normal


_WALL_X, _WALL_TOP, _MOUNT = 8.0, 5.0, (1.5, 0.0, 1.6)
# Where the canvas camera sees the wall's two horizontal edges (a point on each line, px):
# row cy + fy·(z_edge - h)/(x_wall - x_cam)·(-1) for the top (z = 5 m) and the foot (z = 0).
_TRUE_LINES = {
    edge: np.array([CANVAS.cx, CANVAS.cy - CANVAS.fy * (z - _MOUNT[2]) / (_WALL_X - _MOUNT[0])])
    for edge, z in (("top", _WALL_TOP), ("foot", 0.0))
}


@pytest.fixture(scope="module")
def edges() -> tuple[World, Pose]:
    """A long wall across the road: its top (against the sky) and its foot (on the road) are
    straight horizontal world lines across the whole view, above and below the centre."""
    wall = Box(lo=(_WALL_X, -60.0, 0.0), hi=(_WALL_X + 1.0, 60.0, _WALL_TOP))
    return (World(boxes=(wall,), road=Road(), seed=1),
            camera_mount(height_m=_MOUNT[2], x_m=_MOUNT[0], y_m=_MOUNT[1]))


def test_adjust_makes_straight_world_lines_straight(
        edges: tuple[World, Pose], capsys: pytest.CaptureFixture[str]) -> None:
    world, pose = edges
    native = _frame(K, _render(world, K, pose))
    adjusted = adjust_frame(native, CANVAS).frame
    direct = _render(world, CANVAS, pose)[2]
    fits = {}
    for name, sem, wk in (("distorted", native.semantic, K),
                          ("adjusted", adjusted.semantic, CANVAS),
                          ("direct pinhole", direct, CANVAS)):
        top = _edge_points(sem, SKY, BUILDING, 0, slice(2, wk.width - 2))
        foot = _edge_points(sem, BUILDING, ROAD, 0, slice(2, wk.width - 2))
        fits[name] = {"top": (len(top), *_line_fit(top)), "foot": (len(foot), *_line_fit(foot))}
        if name == "distorted":
            bowed_pts = {"top": top, "foot": foot}
    with capsys.disabled():
        for name, f in fits.items():
            bow = (f" (plain RMS: top {_plain_rms(bowed_pts['top']):.2f} px, foot "
                   f"{_plain_rms(bowed_pts['foot']):.2f} px)") if name == "distorted" else ""
            print(f"\n  {name}{bow}: " + "; ".join(
                f"{edge} {n} px, RMS {rms:.3f} px ({100 * out:.0f} % dropped)"
                for edge, (n, rms, out, _, _) in f.items()), end="")
        print()
    for edge, least in (("top", 180), ("foot", 180)):
        n, rms, out, centre, normal = fits["adjusted"][edge]
        bowed = _plain_rms(bowed_pts[edge])
        assert n > least and out < 0.05
        assert rms <= 0.6  # straight, to the labels' nearest-sampling steps
        assert fits["direct pinhole"][edge][2] <= 0.5  # the measurement sees straight lines
        assert bowed > 3 * rms  # the lens bows them
        # and it is the world's line, where the canvas camera puts it
        assert abs(float((centre - _TRUE_LINES[edge]) @ normal)) < 0.3


def _sparse(frame: Frame) -> Frame:
    keep = np.random.default_rng(0).random(frame.depth.shape) < 0.25
    return replace(frame, depth=np.where(keep, frame.depth, 0).astype(np.float32),
                   depth_kind="lidar")


@pytest.mark.parametrize("kind", ["dense", "sparse"])
def test_adjusted_depth_matches_the_world_within_1_percent(
        street: tuple[World, Pose, Pose], kind: str,
        capsys: pytest.CaptureFixture[str]) -> None:
    """Each adjusted depth value against the direct render through the canvas camera,
    interpolated (in inverse depth) at the exact canvas position of the source pixel it came
    from; and, coarser, at the canvas pixel centre it was rounded to."""
    world, _, pose = street
    src = _frame(K, _render(world, K, pose))
    if kind == "sparse":
        src = _sparse(src)
    adj = adjust_frame(src, CANVAS)
    assert adj.frame.intrinsics == CANVAS and adj.valid.mean() > 0.95
    direct_depth = _render(world, CANVAS, pose)[1]
    # exact positions: undistort every source pixel centre, map it by the canvas K
    v, u = np.nonzero(src.depth)
    n = undistort(K, np.stack([u, v], 1).astype(np.float64))
    cu, cv = CANVAS.fx * n[:, 0] + CANVAS.cx, CANVAS.fy * n[:, 1] + CANVAS.cy
    inside = (cu > 0) & (cu < CANVAS.width - 1) & (cv > 0) & (cv < CANVAS.height - 1)
    z = src.depth[v, u][inside].astype(np.float64)
    cu, cv = cu[inside], cv[inside]
    u0, v0 = np.floor(cu).astype(int), np.floor(cv).astype(int)
    near = np.stack([direct_depth[v0 + a, u0 + b] for a in (0, 1) for b in (0, 1)], 1)
    ok = (near > 0).all(1) & (z < 80.0)
    ok[ok] = near[ok].max(1) / near[ok].min(1) < 1.1  # not across a depth edge
    inv = np.where(direct_depth > 0, 1.0 / np.maximum(direct_depth, 1e-9), 0.0)
    rel_exact = np.abs(z[ok] * _bilinear(inv, cu[ok], cv[ok]) - 1.0)
    # rounded positions, as stored
    d = adj.frame.depth
    both = (adj.valid == 1) & (d > 0) & (direct_depth > 0) & (d < 80) & (direct_depth < 80)
    rel_px = np.abs(d[both] - direct_depth[both]) / direct_depth[both]
    with capsys.disabled():
        print(f"\n  {kind}: at exact positions median {100 * np.median(rel_exact):.3f} %, "
              f"within 1 % {100 * np.mean(rel_exact < 0.01):.2f} % of {len(rel_exact)}; at pixel"
              f" centres median {100 * np.median(rel_px):.2f} %, within 2 % "
              f"{100 * np.mean(rel_px < 0.02):.1f} %")
    assert len(rel_exact) > (3000 if kind == "sparse" else 15000)
    assert np.median(rel_exact) < 0.001 and np.mean(rel_exact < 0.01) >= 0.99
    assert np.median(rel_px) < 0.01 and np.mean(rel_px < 0.02) >= 0.9


def test_lidar_rasterised_through_the_lens_then_adjusted(street: tuple[World, Pose, Pose]
                                                         ) -> None:
    """The reader's path: LiDAR rasterised into the distorted native image, then adjusted —
    the same points as rasterising them straight into the canvas, to within one canvas pixel
    of position (re-rasterisation starts from the native pixel centre)."""
    world, _, pose = street
    p_cam = _lidar_in_camera(street, beams=24, lowest_deg=-20.0, step_deg=0.3)
    native = _frame(K, _render(world, K, pose))
    native = replace(native, depth=rasterize_depth(p_cam, K), depth_kind="lidar")
    adjusted = adjust_frame(native, CANVAS).frame.depth
    direct = rasterize_depth(p_cam, CANVAS)
    assert np.count_nonzero(adjusted) > 0.8 * np.count_nonzero(direct)
    # every adjusted value is the z of a point that projects straight into the canvas within
    # 1.6 px of that pixel (half a native pixel diagonal, stretched up to 1.6× towards the
    # corners, plus half a canvas pixel diagonal)
    uv, z = project(CANVAS, p_cam)
    seen = np.isfinite(uv).all(1) & (z > 0)
    tree = cKDTree(uv[seen])
    rows, cols = np.nonzero(adjusted)
    near = tree.query_ball_point(np.stack([cols, rows], 1).astype(np.float64), r=1.6)
    zs = z[seen]
    match = [bool(np.any(np.abs(zs[ix] - adjusted[r, c]) <= 1e-5 * adjusted[r, c]))
             for ix, r, c in zip(near, rows, cols, strict=True)]
    assert np.mean(match) > 0.999
