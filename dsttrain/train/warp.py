"""View synthesis geometry: pose vectors, back-projection, projection, reprojection.

Pure functions on torch tensors (batch first), differentiable in depth and pose, usable on any
device.  Conventions (``docs/architecture.md``):

* **Pixels.** Pixel centres sit at integer coordinates: pixel ``(row v, column u)`` has its
  centre at ``x = u, y = v`` and an image ``W×H`` spans ``[-0.5, W-0.5] × [-0.5, H-0.5]``.
  Back-projection uses the centres ``u ∈ 0…W-1``, ``v ∈ 0…H-1``.
* **grid_sample.** Every sampling here uses ``F.grid_sample(..., align_corners=False)``, whose
  normalised coordinates put ``-1`` and ``+1`` on the image's outer *edges*; the matching
  normalisation of a pixel coordinate is ``x_n = (2x + 1)/W − 1`` (``y_n = (2y + 1)/H − 1``),
  so a point projected onto the centre of pixel ``(v, u)`` samples exactly that pixel and a
  half-pixel offset blends two neighbours 50/50 (tested).  Monodepth2 normalises with
  ``x/(W−1)`` (the ``align_corners=True`` convention) but samples with PyTorch's default
  ``align_corners=False``, a half-pixel inconsistency that this module does not reproduce.
* **Padding.** Images are sampled with ``padding_mode="border"``, as Monodepth2 does; whether a
  sample is real is reported separately (``inside``; padding masks are handled in
  :mod:`dsttrain.train.losses`).
* **Poses.** ``T`` is a 4×4 rigid transform ``source_T_target``: it maps points in the target
  camera's frame (the frame whose depth is back-projected) to the source camera's frame (the
  image that is sampled), OpenCV axes (x right, y down, z forward).
* **Depth.** z-depth along the optical axis, in any consistent unit.  The trainer's network
  predicts up-to-scale depth in (0, 1) (a sigmoid, paper supplement) and it is used here
  directly: the pose network's translation absorbs the unknown scale, so metric depth with a
  metric pose and sigmoid depth with a learned pose go through the same code.
* ``K`` and ``inv_K`` are 4×4 (``[[fx, 0, cx, 0], [0, fy, cy, 0], [0, 0, 1, 0], [0, 0, 0, 1]]``)
  in pixels of the image being warped, as Monodepth2 carries them.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor

from dstdata.errors import ShapeError

__all__ = [
    "backproject",
    "pixel_grid",
    "pose_vec_to_matrix",
    "project",
    "project_pixels",
    "reproject",
    "sample",
    "to_grid",
]

#: Added to the projected z before dividing (Monodepth2's Project3D eps).
Z_EPS = 1e-7


def _check(name: str, t: Tensor, ndim: int, what: str) -> None:
    if t.ndim != ndim:
        raise ShapeError(f"{name} has shape {tuple(t.shape)}, expected {what}")


def _skew(v: Tensor) -> Tensor:
    """``[v]×`` of ``v`` ``(B, 3)`` → ``(B, 3, 3)``."""
    z = torch.zeros_like(v[:, 0])
    x, y, w = v[:, 0], v[:, 1], v[:, 2]
    return torch.stack(
        [torch.stack([z, -w, y], -1), torch.stack([w, z, -x], -1), torch.stack([-y, x, z], -1)],
        dim=1,
    )


def rotation_from_axisangle(axisangle: Tensor) -> Tensor:
    """Rodrigues: rotation matrices ``(B, 3, 3)`` of axis-angle vectors ``(B, 3)`` (radians,
    axis × angle).  ``R = I + (sin θ/θ)[v]× + ((1 − cos θ)/θ²)[v]×²``, with Taylor terms for
    θ < 1e-4 so the zero vector gives ``I`` and finite gradients."""
    _check("axisangle", axisangle, 2, "(B, 3)")
    theta2 = (axisangle * axisangle).sum(-1)
    small = theta2 < 1e-8
    theta2_safe = torch.where(small, torch.ones_like(theta2), theta2)
    theta = theta2_safe.sqrt()
    a = torch.where(small, 1 - theta2 / 6, torch.sin(theta) / theta)
    b = torch.where(small, 0.5 - theta2 / 24, (1 - torch.cos(theta)) / theta2_safe)
    k = _skew(axisangle)
    eye = torch.eye(3, dtype=axisangle.dtype, device=axisangle.device).expand_as(k)
    return eye + a[:, None, None] * k + b[:, None, None] * (k @ k)


def pose_vec_to_matrix(axisangle: Tensor, translation: Tensor, invert: bool = False) -> Tensor:
    """4×4 transforms ``(B, 4, 4)`` from axis-angle ``(B, 3)`` and translation ``(B, 3)``
    (Monodepth2's ``transformation_from_parameters``).

    ``T = [R | t]`` (rotate, then translate); ``invert=True`` gives its inverse
    ``[Rᵀ | −Rᵀ t]``.  As the trainer uses it, the result is ``source_T_target`` (maps
    target-camera points to source-camera points): the pose network sees the two frames in
    temporal order, so for a source before the target (offset −1) its output is inverted,
    as in Monodepth2.
    """
    _check("translation", translation, 2, "(B, 3)")
    r = rotation_from_axisangle(axisangle)
    t = translation[:, :, None]
    if invert:
        r = r.transpose(1, 2)
        t = -(r @ t)
    top = torch.cat([r, t], dim=2)
    bottom = torch.zeros_like(top[:, :1, :])
    bottom[:, 0, 3] = 1
    return torch.cat([top, bottom], dim=1)


def pixel_grid(height: int, width: int, *, dtype: torch.dtype = torch.float32,
               device: torch.device | str | None = None) -> Tensor:
    """Homogeneous pixel centres ``(3, H·W)``: rows ``u, v, 1`` in row-major order."""
    v, u = torch.meshgrid(
        torch.arange(height, dtype=dtype, device=device),
        torch.arange(width, dtype=dtype, device=device),
        indexing="ij",
    )
    return torch.stack([u.reshape(-1), v.reshape(-1), torch.ones_like(u).reshape(-1)])


def backproject(depth: Tensor, inv_K: Tensor) -> Tensor:
    """Camera points ``(B, 4, H·W)`` (homogeneous, last row 1) of every pixel centre:
    ``X = depth(u, v) · K⁻¹ [u, v, 1]ᵀ``.  ``depth`` ``(B, 1, H, W)``, ``inv_K`` ``(B, 4, 4)``."""
    _check("depth", depth, 4, "(B, 1, H, W)")
    b, _, h, w = depth.shape
    pix = pixel_grid(h, w, dtype=depth.dtype, device=depth.device)
    rays = inv_K[:, :3, :3] @ pix
    pts = rays * depth.reshape(b, 1, h * w)
    return torch.cat([pts, torch.ones_like(pts[:, :1])], dim=1)


def project_pixels(points: Tensor, K: Tensor, T: Tensor) -> tuple[Tensor, Tensor]:
    """Pixel coordinates ``(B, 2, N)`` (x, y) and z-depths ``(B, 1, N)`` of camera points
    ``(B, 4, N)`` moved by ``T`` ``(B, 4, 4)`` and projected by ``K``: ``p = (K·T)[:3] X``,
    ``(x, y) = p_xy / (p_z + 1e-7)``."""
    _check("points", points, 3, "(B, 4, N)")
    p = (K @ T)[:, :3, :] @ points
    z = p[:, 2:3]
    return p[:, :2] / (z + Z_EPS), z


def to_grid(xy: Tensor, height: int, width: int) -> Tensor:
    """Pixel coordinates ``(B, 2, H·W)`` → ``grid_sample`` grid ``(B, H, W, 2)`` for
    ``align_corners=False``: ``x_n = (2x + 1)/W − 1``, ``y_n = (2y + 1)/H − 1``."""
    b = xy.shape[0]
    size = torch.tensor([width, height], dtype=xy.dtype, device=xy.device)[None, :, None]
    n = (2 * xy + 1) / size - 1
    return n.reshape(b, 2, height, width).permute(0, 2, 3, 1)


def project(points: Tensor, K: Tensor, T: Tensor, height: int, width: int) -> Tensor:
    """``grid_sample`` grid ``(B, H, W, 2)`` (``align_corners=False``) of camera points
    ``(B, 4, H·W)`` seen from the camera ``T`` maps them into, with intrinsics ``K``."""
    xy, _ = project_pixels(points, K, T)
    return to_grid(xy, height, width)


def sample(image: Tensor, grid: Tensor, *, mode: str = "bilinear",
           padding_mode: str = "border") -> Tensor:
    """``F.grid_sample`` with this module's convention (``align_corners=False``)."""
    return F.grid_sample(image, grid, mode=mode, padding_mode=padding_mode, align_corners=False)


def reproject(
    source_image: Tensor, depth: Tensor, K: Tensor, inv_K: Tensor, T: Tensor
) -> tuple[Tensor, Tensor]:
    """Synthesize the target view from ``source_image`` ``(B, C, H, W)``.

    Every target pixel is back-projected with ``depth`` ``(B, 1, H, W)`` (target camera),
    moved by ``T = source_T_target`` and projected into the source with ``K``; the source is
    sampled there (bilinear, border padding).  Returns ``(warped (B, C, H, W), inside)``,
    ``inside`` ``(B, 1, H, W)`` float 1/0: the point lies in front of the source camera
    (z > 0) and projects into the source image ``[-0.5, W-0.5] × [-0.5, H-0.5]``.
    """
    _check("source_image", source_image, 4, "(B, C, H, W)")
    b, _, h, w = depth.shape
    if source_image.shape[0] != b or source_image.shape[-2:] != depth.shape[-2:]:
        raise ShapeError(
            f"source_image {tuple(source_image.shape)} and depth {tuple(depth.shape)}: "
            "expected the same batch size and H×W (upsample depth to the image size first)"
        )
    xy, z = project_pixels(backproject(depth, inv_K), K, T)
    warped = sample(source_image, to_grid(xy, h, w))
    x, y = xy[:, 0:1], xy[:, 1:2]
    inside = (z > Z_EPS) & (x >= -0.5) & (x <= w - 0.5) & (y >= -0.5) & (y <= h - 0.5)
    return warped, inside.to(source_image.dtype).reshape(b, 1, h, w)
