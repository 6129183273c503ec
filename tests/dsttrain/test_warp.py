"""Warp geometry: Rodrigues against scipy, the grid_sample pixel convention, and view synthesis
on the synthetic world with exact depth and pose (natively and through an adjusted domain)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from dstdata.adjust import adjust_domain
from dstdata.store import Store, spec_for_frames, write_frames
from dstdata.synth.drive import record_drive
from dstdata.synth.frames import recording_frames
from dstdata.synth.world import World
from dstdata.synth.writers import vkitti2
from dstdata.types import Frame, Intrinsics
from dsttrain.train.losses import self_supervised_loss
from dsttrain.train.warp import backproject, pose_vec_to_matrix, project, reproject, to_grid


def _k(fx: float, fy: float, cx: float, cy: float, b: int = 1) -> torch.Tensor:
    k = torch.eye(4, dtype=torch.float64)
    k[0, 0], k[1, 1], k[0, 2], k[1, 2] = fx, fy, cx, cy
    return k.repeat(b, 1, 1)


def test_pose_vec_to_matrix_is_rodrigues_and_inverts() -> None:
    rng = np.random.default_rng(0)
    rotvecs = np.concatenate([rng.normal(size=(6, 3)), [[0, 0, 0], [1e-6, -2e-6, 5e-7],
                                                        [0, 0, np.pi - 1e-3]]])
    trans = rng.normal(size=(len(rotvecs), 3))
    aa, t = torch.tensor(rotvecs), torch.tensor(trans)
    m = pose_vec_to_matrix(aa, t).numpy()
    np.testing.assert_allclose(m[:, :3, :3], Rotation.from_rotvec(rotvecs).as_matrix(), atol=1e-12)
    np.testing.assert_allclose(m[:, :3, 3], trans, atol=1e-15)
    np.testing.assert_array_equal(m[:, 3], np.tile([0.0, 0, 0, 1], (len(rotvecs), 1)))
    inv = pose_vec_to_matrix(aa, t, invert=True).numpy()
    np.testing.assert_allclose(inv, np.linalg.inv(m), atol=1e-12)
    # gradients are finite at the zero rotation (the Taylor branch)
    z = torch.zeros(1, 3, dtype=torch.float64, requires_grad=True)
    pose_vec_to_matrix(z, torch.zeros(1, 3, dtype=torch.float64))[:, :3, :3].sum().backward()
    assert z.grad is not None and torch.isfinite(z.grad).all()


def test_backproject_and_project_round_trip() -> None:
    k = _k(50.0, 40.0, 3.2, 2.1)
    depth = torch.arange(1.0, 13.0, dtype=torch.float64).reshape(1, 1, 3, 4)
    pts = backproject(depth, torch.linalg.inv(k))
    assert pts.shape == (1, 4, 12)
    # pixel (row 2, column 1) has its centre at x = 1, y = 2: X = d·((1 − cx)/fx, (2 − cy)/fy, 1)
    d = 10.0
    np.testing.assert_allclose(pts[0, :, 9].numpy(), [d * (1 - 3.2) / 50, d * (2 - 2.1) / 40, d, 1])
    grid = project(pts, k, torch.eye(4, dtype=torch.float64)[None], 3, 4)
    xs = (2 * torch.arange(4.0, dtype=torch.float64) + 1) / 4 - 1
    ys = (2 * torch.arange(3.0, dtype=torch.float64) + 1) / 3 - 1
    torch.testing.assert_close(grid[0, :, :, 0], xs.expand(3, 4))
    torch.testing.assert_close(grid[0, :, :, 1], ys[:, None].expand(3, 4))
    # the outer edges −0.5 and W − 0.5 of a 2×1 image are −1 and +1 (y: −0.5 and 0.5)
    edges = to_grid(torch.tensor([[[-0.5, 1.5], [-0.5, 0.5]]], dtype=torch.float64), 1, 2)
    assert edges.flatten().tolist() == [-1.0, -1.0, 1.0, 1.0]


def test_pixel_centres_sample_exactly_and_half_pixels_blend() -> None:
    h, w, f = 5, 7, 4.0
    src = torch.rand(1, 2, h, w, generator=torch.Generator().manual_seed(0))
    k = _k(f, f, 3.0, 2.0).float()
    depth = torch.ones(1, 1, h, w)
    same, inside = reproject(src, depth, k, torch.linalg.inv(k), torch.eye(4)[None])
    torch.testing.assert_close(same, src, atol=1e-6, rtol=0)
    assert inside.all()
    # move the camera so every point lands half a pixel to the right: x' = x + 0.5
    shift = torch.eye(4)[None].clone()
    shift[0, 0, 3] = 0.5 / f
    half, inside = reproject(src, depth, k, torch.linalg.inv(k), shift)
    torch.testing.assert_close(half[..., :-1], (src[..., :-1] + src[..., 1:]) / 2, atol=1e-6,
                               rtol=0)
    # the last column lands at x = W − 0.5, the image's edge: border padding repeats it
    torch.testing.assert_close(half[..., -1], src[..., -1], atol=1e-6, rtol=0)
    assert inside[..., :-1].all()  # (the last column sits on the edge itself)
    shift[0, 0, 3] = 0.6 / f  # now the last column falls off the image
    _, inside = reproject(src, depth, k, torch.linalg.inv(k), shift)
    assert inside[..., :-1].all() and not inside[..., -1].any()
    behind = torch.diag(torch.tensor([1.0, 1.0, -1.0, 1.0]))[None]  # points behind the camera
    assert not reproject(src, depth, k, torch.linalg.inv(k), behind)[1].any()


# -- the synthetic world: exact depth and pose ------------------------------------------------

SIZE = (192, 64)


@pytest.fixture(scope="module")
def drive() -> list[Frame]:
    """Three frames of a vKITTI2-like camera (192×64) driving at 8 m/s, 10 Hz, exact depth."""
    r = vkitti2.rig(size=SIZE)
    rec = record_drive(World.generate(3), name="seq00", seed=3, cameras=r.cameras[:1],
                       lidar=r.lidar, n_frames=3, fps=r.fps, speed_mps=r.speed_mps,
                       camera_height_m=r.camera_height_m, start_x_m=20.0)
    return recording_frames([rec], camera=r.cameras[0].name)


def _batch(frames: list[Frame], valid: list[np.ndarray] | None = None) -> dict[str, torch.Tensor]:
    """A one-sample batch of the triplet: images, K, exact depth, exact poses, masks."""
    k = frames[1].intrinsics
    kk = _k(k.fx, k.fy, k.cx, k.cy).float()
    images = torch.tensor(np.stack([f.image for f in frames]), dtype=torch.float32)
    tgt = frames[1]
    assert tgt.depth is not None and tgt.motion is not None and tgt.world_T_camera is not None
    poses = {}
    for o, f in ((-1, frames[0]), (1, frames[2])):
        assert f.world_T_camera is not None
        src_T_tgt = np.linalg.inv(f.world_T_camera.matrix) @ tgt.world_T_camera.matrix
        poses[o] = torch.tensor(src_T_tgt, dtype=torch.float32)[None]
    # left out: moving vehicles, and pixels without depth (sky: nothing to back-project)
    excluded = (tgt.motion == 1) | (tgt.depth <= 0)
    out = {
        "images": images.permute(0, 3, 1, 2)[None] / 255.0,
        "K": kk, "inv_K": torch.linalg.inv(kk), "depth": torch.tensor(tgt.depth)[None, None],
        "motion": torch.tensor(excluded, dtype=torch.float32)[None, None], "-1": poses[-1],
        "1": poses[1],
    }
    if valid is not None:
        out["valid"] = torch.tensor(np.stack(valid), dtype=torch.float32)[None, :, None]
    return out


def _photometric(b: dict[str, torch.Tensor], *, exact: bool) -> dict[str, torch.Tensor]:
    eye = torch.eye(4)[None]
    poses = {-1: b["-1"], 1: b["1"]} if exact else {-1: eye, 1: eye}
    return self_supervised_loss([b["depth"]], b["images"], b["K"], b["inv_K"], poses,
                                b.get("valid"), b["motion"], automask=False,
                                smoothness_weight=0.0)


def _check(b: dict[str, torch.Tensor], what: str, capsys: pytest.CaptureFixture[str]) -> None:
    exact, identity = _photometric(b, exact=True), _photometric(b, exact=False)
    pe_w, pe_i = exact["photometric"].item(), identity["photometric"].item()
    # the wrong direction (target_T_source) must not work: the test can fail
    wrong = {**b, "-1": torch.linalg.inv(b["-1"]), "1": torch.linalg.inv(b["1"])}
    pe_x = _photometric(wrong, exact=True)["photometric"].item()
    # depth 10 % off either way explains the views worse than the exact depth
    pe_s = [_photometric({**b, "depth": b["depth"] * s}, exact=True)["photometric"].item()
            for s in (0.9, 1.1)]
    with capsys.disabled():
        print(f"\n  {what}: photometric error, exact depth+pose warp {pe_w:.4f}, identity "
              f"{pe_i:.4f} (ratio {pe_w / pe_i:.3f}), inverted poses {pe_x:.4f}, depth ×0.9 / "
              f"×1.1 {pe_s[0]:.4f} / {pe_s[1]:.4f}; {100 * exact['included'].item():.1f} % "
              "of pixels included")
    assert exact["included"].item() > 0.55
    assert pe_w < 0.5 * pe_i
    assert pe_x > 2 * pe_w
    assert min(pe_s) > 1.03 * pe_w


def test_exact_depth_and_pose_explain_the_drive(
        drive: list[Frame], capsys: pytest.CaptureFixture[str]) -> None:
    _check(_batch(drive), f"synthetic drive {SIZE[0]}x{SIZE[1]}", capsys)


def test_exact_warp_through_an_adjusted_domain(
        drive: list[Frame], store: Store, capsys: pytest.CaptureFixture[str]) -> None:
    write_frames(store, "native", drive, spec=spec_for_frames(drive, shard_frames=3))
    k = drive[0].intrinsics
    # a wider, off-centre canvas: the adjusted frames have padding (valid = 0) on two sides
    canvas = Intrinsics(0.8 * k.fx, 0.8 * k.fy, k.cx - 6.0, k.cy + 3.0, k.width, k.height)
    adjust_domain(store, "native", "adjusted", canvas)
    dom = store.domain("adjusted")
    frames = [dom.read_frame(i) for i in range(3)]
    assert all(f.intrinsics == canvas for f in frames)
    valid = [f.extra["valid"] for f in frames]
    assert 0.05 < 1 - np.mean(valid[1]) < 0.5  # there is padding, and it is masked
    _check(_batch(frames, valid), "adjusted domain (wider canvas, padding masked)", capsys)
