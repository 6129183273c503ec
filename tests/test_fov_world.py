"""World check: a KITTI-like render adjusted onto a DDAD-front-like canvas agrees with the
direct render through that camera at the same pose; the naive methods do not.

"Valid" depth is the project's evaluation range, ``0 < d < 80 m`` (the paper caps every target
at 80 m).  Beyond it lies the far road at grazing incidence, where nearest sampling of dense
depth errs by up to half a source pixel of a plane whose depth changes by several percent per
row: with no cap, 98.8 % of pixels are within 2 % (measured; rows just below the horizon).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from dstdata.camera import resize_intrinsics
from dstdata.fov import adjust_frame
from dstdata.synth.drive import camera_mount, ego_pose
from dstdata.synth.recording import CameraSpec
from dstdata.synth.world import Box, World
from dstdata.types import Frame, Intrinsics, Pose

# KITTI 2011_09_26 image_02 at its native size, and DDAD CAMERA_01 on the 960×608 canvas the
# paper trains DDAD-target networks at
KITTI = Intrinsics(721.5377, 721.5377, 609.5593, 172.854, 1242, 375)
DDAD = resize_intrinsics(Intrinsics(2181.53, 2181.53, 928.0, 615.0, 1936, 1216), 960, 608)


def _render(world: World, k: Intrinsics, pose: Pose) -> Frame:
    image, depth, semantic, _ = world.render(CameraSpec("cam", k, Pose.identity()), pose, 0.0)
    return Frame(image=image, intrinsics=k, dataset="synth", sequence="s", frame_key="0",
                 camera="cam", timestamp_us=0, depth=depth, depth_kind="dense",
                 semantic=semantic)


def _sparse(frame: Frame, seed: int = 0) -> Frame:
    keep = np.random.default_rng(seed).random(frame.depth.shape) < 0.25
    return replace(frame, depth=np.where(keep, frame.depth, 0).astype(np.float32),
                   depth_kind="lidar")


CAP_M = 80.0


def _compare(adj: Frame, valid: np.ndarray, direct: Frame) -> dict[str, float]:
    both = ((valid == 1) & (adj.depth > 0) & (direct.depth > 0) & (adj.depth < CAP_M)
            & (direct.depth < CAP_M))
    rel = np.abs(adj.depth[both] - direct.depth[both]) / direct.depth[both]
    err = adj.image[valid == 1].astype(np.float64) - direct.image[valid == 1]
    psnr = 10 * np.log10(255.0**2 / max(float(np.mean(err**2)), 1e-12))
    return {"median_rel": float(np.median(rel)), "within_2pct": float(np.mean(rel < 0.02)),
            "psnr_db": psnr, "pixels": int(both.sum())}


def _fmt(m: dict[str, float]) -> str:
    return (f"median |Δd|/d {100 * m['median_rel']:.2f} %, within 2 % "
            f"{100 * m['within_2pct']:.1f} %, RGB PSNR {m['psnr_db']:.1f} dB, {m['pixels']} px")


@pytest.fixture(scope="module")
def scene() -> tuple[Frame, Frame]:
    world = World.generate(7)
    pose = ego_pose(3.0, start_x_m=20.0, speed_mps=10.0, lane_y_m=world.ego_lane_y) @ camera_mount(
        height_m=1.65)
    return _render(world, KITTI, pose), _render(world, DDAD, pose)


def test_fronto_parallel_wall_is_exact() -> None:
    wall = Box(lo=(30.0, -100.0, -5.0), hi=(31.0, 100.0, 15.0))
    world = World(boxes=(wall,), poles=(), road=None, seed=0)
    pose = camera_mount(height_m=1.65)
    src, direct = _render(world, KITTI, pose), _render(world, DDAD, pose)
    for frame in (src, _sparse(src)):
        adj = adjust_frame(frame, DDAD)
        both = (adj.valid == 1) & (adj.frame.depth > 0) & (direct.depth > 0)
        assert both.sum() > 1000
        np.testing.assert_array_equal(adj.frame.depth[both], direct.depth[both])


@pytest.mark.parametrize("kind", ["dense", "sparse"])
def test_adjusted_matches_direct_render(scene: tuple[Frame, Frame], kind: str,
                                        capsys: pytest.CaptureFixture[str]) -> None:
    src, direct = scene
    if kind == "sparse":
        src = _sparse(src)
    adj = adjust_frame(src, DDAD)
    assert adj.frame.intrinsics == DDAD
    m = _compare(adj.frame, adj.valid, direct)
    with capsys.disabled():
        print(f"\n  fov/{kind}: {_fmt(m)}")
    assert m["pixels"] > 5000
    assert m["median_rel"] < 0.005
    assert m["within_2pct"] > 0.99
    assert m["psnr_db"] >= 30.0


@pytest.mark.parametrize("method", ["naive-crop", "naive-resize"])
def test_naive_methods_fail_the_check(scene: tuple[Frame, Frame], method: str,
                                      capsys: pytest.CaptureFixture[str]) -> None:
    src, direct = scene
    adj = adjust_frame(src, DDAD, method=method)
    m = _compare(adj.frame, adj.valid, direct)
    with capsys.disabled():
        print(f"\n  {method} (expected to fail the check): {_fmt(m)}")
    assert m["median_rel"] > 0.05 or m["within_2pct"] < 0.5
    assert m["psnr_db"] < 30.0
