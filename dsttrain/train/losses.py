"""Training losses: Monodepth2's self-supervised photometric loss (methods.md §1.5) with the
paper's changes, and the supervised L1 of the ``sup`` mode.

Pure functions on torch tensors, batch first.  Images are float in [0, 1]; masks are float
1/0 (1 = the pixel takes part).  Depth is the depth network's sigmoid output, up-to-scale in
(0, 1) (paper supplement: no inverse depth, no [0.1, 100] rescaling), used directly in the
back-projection of :mod:`dsttrain.train.warp` (whose docstring states the pixel and ``grid_sample``
conventions); the pose network's translation absorbs the scale.

What :func:`self_supervised_loss` computes, per scale ``s ∈ 0…3``:

1. the scale's depth is upsampled to full resolution (bilinear, ``align_corners=False``) and
   each source frame (t−1, t+1) is warped into the target t with it;
2. per-pixel photometric error ``pe = 0.85·SSIM-loss + 0.15·L1`` (channel means) of each warped
   source and, for auto-masking, of each *un-warped* source (identity reprojection, plus
   Monodepth2's 1e-5 Gaussian noise to break ties);
3. per-pixel minimum over the (identity and) warped errors; the mean of that minimum over the
   included pixels is the photometric term (pixels where an identity error wins stay in the
   mean, with no gradient to depth or pose — Monodepth2's behaviour);
4. edge-aware smoothness of the mean-normalised inverse depth ``(1/d)/mean(1/d)`` at the
   scale's own resolution, weighted ``smoothness_weight / 2^s`` (default 1e-3 / 2^s).

The total is the mean over scales of (photometric + weighted smoothness).

**Exclusion.** A target pixel takes part only where the target is real (``valid`` = 1), not
motion-masked (``motion`` = 1 excludes) and at least one warped source lands on real source
pixels.  Excluded pixels contribute *exactly nothing* to any term — the loss does not depend
on image or depth values there and their gradients are exactly 0:

* SSIM's 3×3 window statistics are averaged over included pixels only
  (``μ = pool(x·m)/pool(m)``; identical to Monodepth2's where a whole window is included);
* source padding is zeroed before sampling, and a warped sample counts only where the
  source's ``valid`` mask, sampled bilinearly by the same grid, is ≥ 0.999 (all of its
  bilinear taps lie on real source pixels) and the point is ``inside`` the source image and
  in front of its camera (:func:`dsttrain.train.warp.reproject`); a source that fails this at a
  pixel is not a candidate in the minimum there (nor is its identity error where the source
  pixel itself is padding).  Monodepth2 keeps border-clamped samples off the image; they are
  not real pixels, so they are excluded here;
* smoothness uses only neighbour pairs whose two pixels are included, and the mean that
  normalises inverse depth is taken over included pixels; at scale ``s`` the mask is the
  area-downsampled mask ≥ 0.999 (every full-res pixel under it included) and the image is the
  mask-weighted area average.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import torch
import torch.nn.functional as F
from torch import Tensor

from dstdata.errors import ShapeError
from dsttrain.train.warp import reproject

__all__ = [
    "SSIM_C1",
    "SSIM_C2",
    "SSIM_WEIGHT",
    "auto_masked_min",
    "min_reprojection",
    "photometric_error",
    "self_supervised_loss",
    "smoothness",
    "ssim",
    "supervised_loss",
]

SSIM_C1 = 0.01**2
SSIM_C2 = 0.03**2
#: Weight of the SSIM term in the photometric error (the L1 term gets 1 − this).
SSIM_WEIGHT = 0.85
#: A warped sample is real where the sampled source ``valid`` mask reaches this.
SAMPLE_VALID_MIN = 0.999
_EPS = 1e-7


def _pool3(x: Tensor) -> Tensor:
    """3×3 mean, stride 1, reflection padding (Monodepth2's SSIM window)."""
    return F.avg_pool2d(F.pad(x, (1, 1, 1, 1), mode="reflect"), 3, 1)


def ssim(x: Tensor, y: Tensor, mask: Tensor | None = None) -> Tensor:
    """SSIM loss map ``clamp((1 − SSIM)/2, 0, 1)`` ``(B, C, H, W)`` of images ``x, y``
    ``(B, C, H, W)`` (Monodepth2's: 3×3 average pooling after reflection padding by 1,
    C1 = 0.01², C2 = 0.03²).

    With ``mask`` ``(B, 1, H, W)`` (1 = included) the window statistics average over included
    pixels only, so values under ``mask = 0`` never enter; where a window is fully included the
    result is the unmasked one.  Pixels whose whole window is excluded get 0.
    """
    if x.shape != y.shape or x.ndim != 4:
        raise ShapeError(
            f"ssim: x {tuple(x.shape)}, y {tuple(y.shape)}; expected equal (B, C, H, W)"
        )
    if mask is None:
        mu_x, mu_y = _pool3(x), _pool3(y)
        sxx = _pool3(x * x) - mu_x**2
        syy = _pool3(y * y) - mu_y**2
        sxy = _pool3(x * y) - mu_x * mu_y
    else:
        x, y = x * mask, y * mask
        n = _pool3(mask)
        has = n > 0
        n = torch.where(has, n, torch.ones_like(n))
        mu_x, mu_y = _pool3(x) / n, _pool3(y) / n
        sxx = _pool3(x * x) / n - mu_x**2
        syy = _pool3(y * y) / n - mu_y**2
        sxy = _pool3(x * y) / n - mu_x * mu_y
    num = (2 * mu_x * mu_y + SSIM_C1) * (2 * sxy + SSIM_C2)
    den = (mu_x**2 + mu_y**2 + SSIM_C1) * (sxx + syy + SSIM_C2)
    out = torch.clamp((1 - num / den) / 2, 0, 1)
    if mask is not None:
        out = out * has
    return out


def photometric_error(pred: Tensor, target: Tensor, mask: Tensor | None = None) -> Tensor:
    """Per-pixel ``0.85·mean_c SSIM-loss + 0.15·mean_c |pred − target|`` ``(B, 1, H, W)``.

    ``mask`` ``(B, 1, H, W)``: see :func:`ssim`; the result is 0 where ``mask`` is 0."""
    l1 = (pred - target).abs().mean(1, keepdim=True)
    s = ssim(pred, target, mask).mean(1, keepdim=True)
    err = SSIM_WEIGHT * s + (1 - SSIM_WEIGHT) * l1
    return err if mask is None else err * mask


def min_reprojection(errors: Sequence[Tensor]) -> tuple[Tensor, Tensor]:
    """Per-pixel minimum over reprojection errors, each ``(B, 1, H, W)``: ``(values (B, 1, H,
    W), argmin (B, 1, H, W) int64 index into errors)``."""
    if not errors:
        raise ShapeError("min_reprojection: no errors given, expected at least one (B, 1, H, W)")
    values, argmin = torch.min(torch.cat(list(errors), dim=1), dim=1, keepdim=True)
    return values, argmin


def auto_masked_min(
    reprojection: Sequence[Tensor],
    identity: Sequence[Tensor],
    *,
    noise: float = 1e-5,
    generator: torch.Generator | None = None,
) -> tuple[Tensor, Tensor, Tensor]:
    """Monodepth2's auto-masking: the per-pixel minimum over the identity errors (un-warped
    sources against the target) and the warped errors, in that order.

    ``noise`` is the standard deviation of the Gaussian added to the identity errors to break
    ties (Monodepth2: 1e-5; 0 = none, for exact tests), drawn from ``generator``.
    Returns ``(values, automask, argmin)``: ``automask`` ``(B, 1, H, W)`` bool is True where a
    warped error wins (the pixel is explained by the motion), ``argmin`` indexes
    ``[*identity, *reprojection]``.
    """
    ident = list(identity)
    if noise:
        ident = [
            e + noise * torch.randn(e.shape, generator=generator, dtype=e.dtype,
                                    device=e.device if generator is None else generator.device
                                    ).to(e.device)
            for e in ident
        ]
    values, argmin = min_reprojection([*ident, *reprojection])
    return values, argmin >= len(ident), argmin


def _masked_mean(x: Tensor, w: Tensor) -> Tensor:
    """``Σ x·w / Σ w`` (0 where nothing is included); ``x`` must be finite where ``w`` > 0."""
    x = torch.where(w > 0, x, torch.zeros_like(x))
    return (x * w).sum() / w.sum().clamp_min(1.0)


def smoothness(depth: Tensor, image: Tensor, mask: Tensor | None = None) -> Tensor:
    """Edge-aware smoothness (Monodepth2's ``get_smooth_loss``) of the mean-normalised inverse
    depth: ``d* = (1/depth) / mean_hw(1/depth)`` per image, then
    ``mean(|∂x d*|·exp(−mean_c|∂x I|)) + mean(|∂y d*|·exp(−mean_c|∂y I|))``.  Unweighted
    (the caller applies 1e-3 / 2^s).

    ``depth`` ``(B, 1, h, w)`` in (0, 1] (clamped at 1e-6), ``image`` ``(B, 3, h, w)`` at the same
    size, ``mask`` ``(B, 1, h, w)``: the normalising mean is over included pixels and only
    neighbour pairs with both pixels included count.  Returns a scalar.
    """
    if depth.ndim != 4 or depth.shape[1] != 1 or image.shape[-2:] != depth.shape[-2:]:
        raise ShapeError(
            f"smoothness: depth {tuple(depth.shape)}, image {tuple(image.shape)}; expected "
            "(B, 1, h, w) and (B, C, h, w) at the same size"
        )
    disp = 1.0 / depth.clamp_min(1e-6)
    if mask is None:
        mask = torch.ones_like(depth)
    mean = (disp * mask).sum((2, 3), keepdim=True) / mask.sum((2, 3), keepdim=True).clamp_min(1)
    d = disp * mask / (mean + _EPS)
    img = image * mask
    dx = (d[..., :, :-1] - d[..., :, 1:]).abs()
    dy = (d[..., :-1, :] - d[..., 1:, :]).abs()
    ix = (img[..., :, :-1] - img[..., :, 1:]).abs().mean(1, keepdim=True)
    iy = (img[..., :-1, :] - img[..., 1:, :]).abs().mean(1, keepdim=True)
    mx = mask[..., :, :-1] * mask[..., :, 1:]
    my = mask[..., :-1, :] * mask[..., 1:, :]
    return _masked_mean(dx * torch.exp(-ix), mx) + _masked_mean(dy * torch.exp(-iy), my)


def _upsample(x: Tensor, size: tuple[int, int]) -> Tensor:
    if tuple(x.shape[-2:]) == size:
        return x
    return F.interpolate(x, size=size, mode="bilinear", align_corners=False)


def _frame_valid(valid: Tensor | None, images: Tensor) -> Tensor:
    """Per-frame valid masks ``(B, F, 1, H, W)`` from ``(B, F, 1, H, W)``, ``(B, 1, H, W)``
    (the same canvas mask for every frame) or None (all real)."""
    b, f, _, h, w = images.shape
    if valid is None:
        return images.new_ones((b, f, 1, h, w))
    v = valid.to(images.dtype)
    if v.ndim == 4:
        v = v[:, None].expand(b, f, 1, h, w)
    if tuple(v.shape) != (b, f, 1, h, w):
        raise ShapeError(
            f"valid has shape {tuple(valid.shape)}, expected ({b}, {f}, 1, {h}, {w}) or "
            f"({b}, 1, {h}, {w})"
        )
    return v


def self_supervised_loss(
    depths: Sequence[Tensor],
    images: Tensor,
    K: Tensor,
    inv_K: Tensor,
    poses: Mapping[int, Tensor],
    valid: Tensor | None = None,
    motion: Tensor | None = None,
    *,
    smoothness_weight: float = 1e-3,
    automask: bool = True,
    identity_noise: float = 1e-5,
    generator: torch.Generator | None = None,
) -> dict[str, Tensor]:
    """Monodepth2's self-supervised loss with the exclusions described in the module docstring.

    ``depths``: the depth network's outputs at scales ``s = 0…S-1`` (``(B, 1, H/2^s, W/2^s)``,
    up-to-scale in (0, 1)); ``images`` ``(B, 3, 3, H, W)`` frames t−1, t, t+1 (index 1 = the
    target), un-augmented, in [0, 1]; ``K``/``inv_K`` ``(B, 4, 4)`` at full resolution;
    ``poses`` ``{-1: T, +1: T}`` ``(B, 4, 4)`` ``source_T_target`` (target-camera points → that
    source's camera); ``valid`` ``(B, 3, 1, H, W)`` per frame or ``(B, 1, H, W)`` for all three
    (1 = real pixel, None = all real); ``motion`` ``(B, 1, H, W)`` of the target (1 = excluded)
    or None.

    Returns ``loss`` (the total to minimise), ``photometric`` and ``smoothness`` (their
    means over scales; ``loss = photometric + smoothness``, smoothness already weighted
    ``smoothness_weight / 2^s``), per scale ``loss/s``, ``photometric/s``, ``smoothness/s``
    (weighted), and detached diagnostics ``automask`` (fraction of included pixels where a
    warped error wins, at scale 0) and ``included`` (fraction of target pixels included).
    """
    if images.ndim != 5 or images.shape[1] != 3:
        raise ShapeError(f"images has shape {tuple(images.shape)}, expected (B, 3 frames, C, H, W)")
    if set(poses) != {-1, 1}:
        raise ShapeError(f"poses has keys {sorted(poses)}, expected {{-1, 1}}")
    b, _, _, h, w = images.shape
    fvalid = _frame_valid(valid, images)
    target = images[:, 1]
    keep = fvalid[:, 1]
    if motion is not None:
        if tuple(motion.shape) != (b, 1, h, w):
            raise ShapeError(f"motion has shape {tuple(motion.shape)}, expected ({b}, 1, {h}, {w})")
        keep = keep * (1 - motion.to(images.dtype))
    sources = {-1: 0, 1: 2}
    # source padding zeroed, so its contents can never enter a warped sample
    masked_src = {o: images[:, i] * fvalid[:, i] for o, i in sources.items()}
    identity: list[Tensor] = []
    if automask:
        for o, i in sources.items():
            m = keep * fvalid[:, i]
            e = photometric_error(masked_src[o], target, m)
            identity.append(torch.where(m > 0, e, torch.full_like(e, float("inf"))))

    out: dict[str, Tensor] = {}
    photo_terms, smooth_terms = [], []
    for s, depth in enumerate(depths):
        if depth.ndim != 4 or depth.shape[0] != b or depth.shape[1] != 1:
            raise ShapeError(f"depths[{s}] has shape {tuple(depth.shape)}, expected ({b}, 1, h, w)")
        full = _upsample(depth, (h, w))
        warped_err: list[Tensor] = []
        any_ok = torch.zeros_like(keep)
        for o, i in sources.items():
            stacked = torch.cat([masked_src[o], fvalid[:, i]], dim=1)
            warped, inside = reproject(stacked, full, K, inv_K, poses[o])
            ok = inside * (warped[:, -1:] >= SAMPLE_VALID_MIN).to(keep.dtype)
            m = keep * ok
            e = photometric_error(warped[:, :-1], target, m)
            warped_err.append(torch.where(m > 0, e, torch.full_like(e, float("inf"))))
            any_ok = torch.maximum(any_ok, ok)
        weight = keep * any_ok
        if automask:
            values, won, _ = auto_masked_min(warped_err, identity, noise=identity_noise,
                                             generator=generator)
        else:
            values, _ = min_reprojection(warped_err)
            won = torch.ones_like(values, dtype=torch.bool)
        photo = _masked_mean(values, weight)
        hs, ws = depth.shape[-2:]
        if (hs, ws) == (h, w):
            mask_s, img_s = weight, target * weight
        else:
            area = F.interpolate(weight, size=(hs, ws), mode="area")
            img_s = F.interpolate(target * weight, size=(hs, ws), mode="area")
            img_s = img_s / area.clamp_min(_EPS)
            mask_s = (area >= SAMPLE_VALID_MIN).to(weight.dtype)
        smooth = smoothness_weight / 2**s * smoothness(depth, img_s, mask_s)
        out[f"photometric/{s}"] = photo
        out[f"smoothness/{s}"] = smooth
        out[f"loss/{s}"] = photo + smooth
        photo_terms.append(photo)
        smooth_terms.append(smooth)
        if s == 0:
            with torch.no_grad():
                out["automask"] = _masked_mean(won.to(weight.dtype), weight)
                out["included"] = weight.mean()
    if not photo_terms:
        raise ShapeError("depths is empty, expected one (B, 1, h, w) tensor per scale")
    out["photometric"] = torch.stack(photo_terms).mean()
    out["smoothness"] = torch.stack(smooth_terms).mean()
    out["loss"] = out["photometric"] + out["smoothness"]
    return out


def supervised_loss(
    depths_sigmoid: Tensor | Sequence[Tensor],
    gt: Tensor,
    valid: Tensor | None = None,
    *,
    max_depth: float = 80.0,
) -> Tensor:
    """The ``sup`` mode: mean L1 (metres) between ``max_depth · sigmoid`` and the ground truth
    ``gt`` ``(B, 1, H, W)`` (0 = none) where ``gt > 0`` and ``valid`` (``(B, 1, H, W)``, 1 =
    real pixel; None = all).  ``depths_sigmoid``: one ``(B, 1, h, w)`` sigmoid output or one
    per scale; each is upsampled to full resolution (bilinear, ``align_corners=False``) and
    the per-scale L1s are averaged."""
    if gt.ndim != 4 or gt.shape[1] != 1:
        raise ShapeError(f"gt has shape {tuple(gt.shape)}, expected (B, 1, H, W)")
    preds = [depths_sigmoid] if isinstance(depths_sigmoid, Tensor) else list(depths_sigmoid)
    if not preds:
        raise ShapeError("depths_sigmoid is empty, expected at least one (B, 1, h, w) tensor")
    h, w = gt.shape[-2:]
    m = (gt > 0).to(gt.dtype)
    if valid is not None:
        m = m * valid.to(gt.dtype)
    terms = [_masked_mean((max_depth * _upsample(p, (h, w)) - gt).abs(), m) for p in preds]
    return torch.stack(terms).mean()
