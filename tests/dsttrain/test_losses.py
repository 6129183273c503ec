"""Losses on small tensors against hand-computed values and an independent numpy SSIM."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import pytest
import torch

from dstdata.errors import ShapeError
from dsttrain.train.losses import (
    SSIM_C1,
    SSIM_C2,
    auto_masked_min,
    min_reprojection,
    photometric_error,
    self_supervised_loss,
    smoothness,
    ssim,
    supervised_loss,
)
from dsttrain.train.warp import pose_vec_to_matrix


def _ssim_numpy(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """SSIM loss map from the formula, float64, one (H, W) channel: reflection-pad by one
    pixel, 3×3 window means, (1 − SSIM)/2 clamped to [0, 1]."""
    xp, yp = np.pad(x, 1, mode="reflect"), np.pad(y, 1, mode="reflect")
    h, w = x.shape
    out = np.zeros((h, w))
    for i in range(h):
        for j in range(w):
            a, b = xp[i:i + 3, j:j + 3], yp[i:i + 3, j:j + 3]
            mx, my = a.mean(), b.mean()
            vx, vy = (a * a).mean() - mx**2, (b * b).mean() - my**2
            cxy = (a * b).mean() - mx * my
            s = ((2 * mx * my + SSIM_C1) * (2 * cxy + SSIM_C2)) / (
                (mx**2 + my**2 + SSIM_C1) * (vx + vy + SSIM_C2))
            out[i, j] = min(max((1 - s) / 2, 0.0), 1.0)
    return out


def _t(a: np.ndarray) -> torch.Tensor:
    return torch.tensor(a, dtype=torch.float32)


def test_ssim_of_identical_images_is_exactly_zero() -> None:
    x = torch.rand(2, 3, 7, 9, generator=torch.Generator().manual_seed(0))
    assert torch.equal(ssim(x, x), torch.zeros_like(x))
    assert torch.equal(photometric_error(x, x), torch.zeros(2, 1, 7, 9))


def test_ssim_of_a_one_pixel_shift_matches_the_numpy_formula() -> None:
    img = (np.arange(6 * 8).reshape(6, 8) % 7 / 7.0 + np.eye(6, 8) * 0.3) / 1.3
    shifted = np.concatenate([img[:, 1:], img[:, -1:]], axis=1)  # one pixel to the left
    expected = _ssim_numpy(img, shifted)
    got = ssim(_t(img)[None, None], _t(shifted)[None, None])[0, 0].numpy()
    assert expected.max() > 0.05  # the shift is visible
    np.testing.assert_allclose(got, expected, atol=2e-6)
    # a hand check of one interior pixel of a tiny image, from the window sums
    a = np.array([[0, 0, 1], [0, 0, 1], [0, 0, 1]], float)
    b = np.array([[0, 1, 1], [0, 1, 1], [0, 1, 1]], float)
    # μa = 1/3, μb = 2/3, σa² = σb² = 1/3 − 1/9 = 2/9, σab = 1/3 − 2/9 = 1/9
    s = ((2 * 2 / 9 + SSIM_C1) * (2 / 9 + SSIM_C2)) / ((5 / 9 + SSIM_C1) * (4 / 9 + SSIM_C2))
    got1 = ssim(_t(a)[None, None], _t(b)[None, None])[0, 0, 1, 1].item()
    assert got1 == pytest.approx((1 - s) / 2, abs=1e-6)
    assert got1 == pytest.approx(_ssim_numpy(a, b)[1, 1], abs=1e-6)


def test_photometric_weights_on_a_constant_offset() -> None:
    # constant images a and a + c: σ = 0, so SSIM-loss = c² / (2(a² + (a + c)² + C1))
    a, c = 0.4, 0.1
    target = torch.full((1, 3, 5, 5), a)
    pred = target + c
    ssim_loss = c**2 / (2 * (a**2 + (a + c) ** 2 + SSIM_C1))
    assert ssim_loss == pytest.approx(0.01 / 0.8202)
    pe = photometric_error(pred, target)
    torch.testing.assert_close(pe, torch.full((1, 1, 5, 5), 0.85 * ssim_loss + 0.15 * c))
    # a textured image plus an offset: the L1 part is exactly 0.15·c everywhere
    tex = torch.rand(1, 3, 6, 6, generator=torch.Generator().manual_seed(1)) * 0.5
    pe = photometric_error(tex + c, tex)
    torch.testing.assert_close(pe, 0.85 * ssim(tex + c, tex).mean(1, keepdim=True) + 0.15 * c)


def test_min_reprojection_picks_the_smaller_error_per_pixel() -> None:
    e1 = _t(np.array([[0.1, 0.9], [0.5, 0.2]]))[None, None]
    e2 = _t(np.array([[0.3, 0.4], [0.6, 0.1]]))[None, None]
    values, argmin = min_reprojection([e1, e2])
    torch.testing.assert_close(values[0, 0], _t(np.array([[0.1, 0.4], [0.5, 0.1]])))
    assert argmin[0, 0].tolist() == [[0, 1], [0, 1]]
    with pytest.raises(ShapeError):
        min_reprojection([])


def test_auto_mask_keeps_pixels_where_a_warp_beats_identity() -> None:
    warped = [_t(np.array([[0.2, 0.5, 0.30]]))[None, None],
              _t(np.array([[0.4, 0.6, 0.05]]))[None, None]]
    identity = [_t(np.array([[0.3, 0.1, 0.20]]))[None, None],
                _t(np.array([[0.9, 0.9, 0.90]]))[None, None]]
    values, mask, argmin = auto_masked_min(warped, identity, noise=0.0)
    torch.testing.assert_close(values[0, 0], _t(np.array([[0.2, 0.1, 0.05]])))
    assert mask[0, 0].tolist() == [[True, False, True]]  # pixel 1: identity wins → masked out
    assert argmin[0, 0].tolist() == [[2, 0, 3]]  # indices into [*identity, *warped]
    # Monodepth2's tie-breaking noise: seeded, it is reproducible and tiny
    v1, m1, _ = auto_masked_min(warped, identity, generator=torch.Generator().manual_seed(3))
    v2, m2, _ = auto_masked_min(warped, identity, generator=torch.Generator().manual_seed(3))
    assert torch.equal(v1, v2) and torch.equal(m1, mask) and torch.equal(m2, mask)
    assert (v1 - values).abs().max() < 1e-4 and not torch.equal(v1, values)
    # an exact tie goes to identity (it comes first), as in Monodepth2 without noise
    _, tie, _ = auto_masked_min([identity[0]], [identity[0]], noise=0.0)
    assert not tie.any()


def test_smoothness_of_constant_and_ramp_depth() -> None:
    flat = torch.ones(1, 3, 2, 4)
    assert smoothness(torch.full((1, 1, 2, 4), 0.3), flat).item() == 0.0
    # disparity 1, 2, 3, 4 along x (depth 1/(1 + u)): mean 2.5, so |∂x d*| = 0.4, ∂y = 0
    depth = (1 / (1 + torch.arange(4.0))).expand(1, 1, 2, 4).contiguous()
    assert smoothness(depth, flat).item() == pytest.approx(0.4, rel=1e-6)
    # an image edge of 1 between columns 1 and 2 weighs that pair by exp(-1)
    edge = flat.clone()
    edge[..., 2:] = 2.0
    assert smoothness(depth, edge).item() == pytest.approx(0.4 * (2 + math.exp(-1)) / 3, rel=1e-6)
    # masked: column 3 left out → mean disparity 2, pairs (0,1) and (1,2) only: 0.5
    mask = torch.ones(1, 1, 2, 4)
    mask[..., 3] = 0
    assert smoothness(depth, flat, mask).item() == pytest.approx(0.5, rel=1e-6)


def test_supervised_l1_on_valid_ground_truth() -> None:
    gt = torch.zeros(1, 1, 4, 4)
    gt[..., :2] = 50.0  # GT on the left half only
    gt[..., 0, 0] = 7.0  # a GT pixel under padding: ignored
    valid = torch.ones(1, 1, 4, 4)
    valid[..., 0, 0] = 0
    full = torch.full((1, 1, 4, 4), 0.5)  # 40 m
    assert supervised_loss(full, gt, valid).item() == pytest.approx(10.0)
    low = torch.full((1, 1, 2, 2), 0.25)  # 20 m, upsampled to 4×4
    assert supervised_loss([full, low], gt, valid).item() == pytest.approx((10 + 30) / 2)
    assert supervised_loss(full, gt, valid, max_depth=100.0).item() == pytest.approx(0.0)


@dataclass(frozen=True)
class Scene:
    depths: list[torch.Tensor]
    images: torch.Tensor
    K: torch.Tensor
    inv_K: torch.Tensor
    poses: dict[int, torch.Tensor]
    valid: torch.Tensor | None
    motion: torch.Tensor | None

    def loss(self, **kw: Any) -> dict[str, torch.Tensor]:
        return self_supervised_loss(self.depths, self.images, self.K, self.inv_K, self.poses,
                                    self.valid, self.motion, **{"identity_noise": 0.0, **kw})


def _scene(seed: int = 0, b: int = 2, h: int = 16, w: int = 24) -> Scene:
    g = torch.Generator().manual_seed(seed)
    k = torch.eye(4).repeat(b, 1, 1)
    k[:, 0, 0], k[:, 1, 1], k[:, 0, 2], k[:, 1, 2] = 20.0, 20.0, (w - 1) / 2, (h - 1) / 2
    poses = {}
    for o in (-1, 1):
        t = torch.tensor([[0.0, 0.0, 0.1 * o]]).repeat(b, 1) + 0.01 * torch.randn(b, 3, generator=g)
        poses[o] = pose_vec_to_matrix(0.02 * torch.randn(b, 3, generator=g), t, invert=o < 0)
    depths = [torch.rand(b, 1, h >> s, w >> s, generator=g) * 0.5 + 0.3 for s in range(4)]
    valid = torch.ones(b, 3, 1, h, w)
    valid[:, :, :, :, :3] = 0  # left padding on every frame
    valid[:, 2, :, :2, :] = 0  # top padding on the t+1 source
    motion = torch.zeros(b, 1, h, w)
    motion[:, :, 5:9, 10:15] = 1
    return Scene(depths, torch.rand(b, 3, 3, h, w, generator=g), k, torch.linalg.inv(k), poses,
                 valid, motion)


def test_masked_pixels_contribute_exactly_nothing() -> None:
    sc = _scene()
    assert sc.valid is not None and sc.motion is not None
    depths = [d.clone().requires_grad_(True) for d in sc.depths]
    images = sc.images.clone().requires_grad_(True)
    base = replace(sc, depths=depths, images=images).loss()
    base["loss"].backward()
    assert 0 < base["included"].item() < 1 and base["loss"].item() > 0

    excluded_t = (sc.valid[:, 1] == 0) | (sc.motion == 1)  # (B, 1, H, W) target pixels left out
    under = torch.zeros_like(sc.valid, dtype=torch.bool)  # image pixels that must not count
    under[:, 1] = excluded_t
    under[:, [0, 2]] = sc.valid[:, [0, 2]] == 0
    under = under.expand_as(images)
    assert images.grad is not None and depths[0].grad is not None
    assert torch.count_nonzero(images.grad[under]) == 0
    assert torch.count_nonzero(images.grad[~under]) > 0.5 * (~under).sum()
    assert torch.count_nonzero(depths[0].grad[excluded_t]) == 0
    assert torch.count_nonzero(depths[0].grad[~excluded_t]) > 0

    g = torch.Generator().manual_seed(9)
    changed_images = torch.where(under, torch.rand(images.shape, generator=g) * 5, sc.images)
    changed_depth = torch.where(excluded_t, torch.rand(sc.depths[0].shape, generator=g),
                                sc.depths[0])
    other = replace(sc, images=changed_images, depths=[changed_depth, *sc.depths[1:]]).loss()
    assert set(other) == set(base)
    for key in base:
        assert torch.equal(other[key], base[key].detach()), key
    # the same kind of change outside the masks does change the loss (the test can fail)
    moved = replace(sc, images=torch.where(~under, changed_images.flip(-1), sc.images)).loss()
    assert not torch.equal(moved["photometric"], base["photometric"].detach())


def test_loss_terms_and_scales() -> None:
    sc = _scene(seed=1)
    out = sc.loss()
    assert set(out) == {"loss", "photometric", "smoothness", "automask", "included",
                        *(f"{k}/{s}" for k in ("loss", "photometric", "smoothness")
                          for s in range(4))}
    per = torch.stack([out[f"photometric/{s}"] for s in range(4)])
    sm = torch.stack([out[f"smoothness/{s}"] for s in range(4)])
    torch.testing.assert_close(out["photometric"], per.mean())
    torch.testing.assert_close(out["loss"], per.mean() + sm.mean())
    # a (B, 1, H, W) valid mask is every frame's mask
    assert sc.valid is not None
    one = replace(sc, valid=sc.valid[:, 1]).loss()
    every = replace(sc, valid=sc.valid[:, 1:2].expand(2, 3, 1, 16, 24)).loss()
    assert torch.equal(one["loss"], every["loss"])
    # smoothness weighted 1e-3 / 2^s on that scale's own depth (no padding, no image edges)
    plain = replace(sc, images=torch.ones_like(sc.images), valid=None, motion=None).loss()
    for s, d in enumerate(sc.depths):
        raw = smoothness(d, torch.ones(2, 3, *d.shape[-2:]))
        torch.testing.assert_close(plain[f"smoothness/{s}"], 1e-3 / 2**s * raw)
    # every scale's depth is upsampled to full resolution before warping: a constant field
    # gives the same photometric term at every scale
    flat = replace(sc, depths=[torch.full_like(d, 0.5) for d in sc.depths]).loss()
    for s in (1, 2, 3):
        torch.testing.assert_close(flat[f"photometric/{s}"], flat["photometric/0"])
    assert not torch.allclose(out["photometric/1"], out["photometric/0"])


def test_static_scene_is_auto_masked() -> None:
    # sources identical to the target (the camera did not move) while the pose says it did:
    # the identity errors (0) win everywhere, the loss is 0 and gives depth no gradient
    sc = _scene(seed=2)
    img = torch.rand(2, 1, 3, 16, 24, generator=torch.Generator().manual_seed(4))
    depths = [d.clone().requires_grad_(True) for d in sc.depths]
    static = replace(sc, images=img.expand(2, 3, 3, 16, 24), depths=depths, valid=None,
                     motion=None)
    out = static.loss(smoothness_weight=0.0)
    assert out["automask"].item() == 0.0 and out["loss"].item() == 0.0
    out["loss"].backward()
    assert all(d.grad is None or torch.count_nonzero(d.grad) == 0 for d in depths)
    # without auto-masking the warped errors are minimised and depth gets a gradient
    assert static.loss(automask=False, smoothness_weight=0.0)["loss"].item() > 0.01


def test_bad_shapes_are_refused() -> None:
    sc = _scene()
    with pytest.raises(ShapeError, match="valid has shape"):
        replace(sc, valid=torch.ones(2, 2, 1, 16, 24)).loss()
    with pytest.raises(ShapeError, match="poses has keys"):
        replace(sc, poses={1: sc.poses[1]}).loss()
    with pytest.raises(ShapeError, match="ssim"):
        ssim(torch.zeros(1, 3, 4, 4), torch.zeros(1, 3, 4, 5))


def test_samples_on_source_padding_are_not_candidates() -> None:
    # identity poses: each source is sampled at the target's own pixels.  Source t+1 equals the
    # target but is padding in block P1; both sources are padding in block P2; t−1 is the target
    # plus a constant offset.  P1 is explained by t−1 only, P2 by nothing (left out).
    g = torch.Generator().manual_seed(5)
    b, h, w = 1, 12, 16
    target = torch.rand(b, 3, h, w, generator=g) * 0.8
    images = torch.stack([target + 0.1, target, target], dim=1)
    valid = torch.ones(b, 3, 1, h, w)
    valid[:, 2, :, 2:5, 3:7] = 0  # P1
    valid[:, [0, 2], :, 7:10, 9:14] = 0  # P2
    k = torch.eye(4)[None].clone()
    k[0, 0, 0], k[0, 1, 1], k[0, 0, 2], k[0, 1, 2] = 10.0, 10.0, 7.5, 5.5
    eye = torch.eye(4)[None]
    out = self_supervised_loss([torch.full((b, 1, h, w), 0.5)], images, k, torch.linalg.inv(k),
                               {-1: eye, 1: eye}, valid, automask=False, smoothness_weight=0.0)
    n, p2 = h * w, 3 * 5
    assert out["included"].item() == pytest.approx((n - p2) / n, abs=1e-7)
    pe_prev = photometric_error(images[:, 0], target)[0, 0, 2:5, 3:7]
    torch.testing.assert_close(out["photometric"], pe_prev.sum() / (n - p2))
