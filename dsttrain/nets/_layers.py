"""Small building blocks shared by the encoders and decoders (no state-dict keys of their own).

* :class:`Normalise` — ``(x − mean) / std`` with the constants as *non-persistent* buffers, so
  they move with ``.to(device)`` but never appear in ``state_dict()`` (the encoders' keys stay
  exactly torchvision's).
* :class:`ConvBlock` — Monodepth2's ``ConvBlock``: reflection-padded 3×3 convolution + ELU.
* :func:`reflect_conv3x3` — reflection padding 1 then a 3×3 convolution with bias.
"""

from __future__ import annotations

from typing import Literal

import torch
from torch import Tensor, nn

from dstdata.errors import InvalidValueError, ShapeError

__all__ = [
    "IMAGENET_MEAN",
    "IMAGENET_STD",
    "MONODEPTH2_MEAN",
    "MONODEPTH2_STD",
    "ConvBlock",
    "Normalisation",
    "Normalise",
    "check_image",
    "reflect_conv3x3",
]

Normalisation = Literal["imagenet", "monodepth2"]

#: ImageNet statistics torchvision's pretrained weights were trained with (RGB, [0, 1] input).
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
#: Monodepth2's encoder normalisation: ``(x − 0.45) / 0.225`` on every channel.
MONODEPTH2_MEAN = (0.45, 0.45, 0.45)
MONODEPTH2_STD = (0.225, 0.225, 0.225)


class Normalise(nn.Module):
    """``(x − mean) / std`` per channel for ``num_input_images`` RGB images stacked on channels.

    Input ``(B, 3·num_input_images, H, W)`` float in [0, 1]; output the same shape.
    """

    mean: Tensor
    std: Tensor

    def __init__(self, kind: Normalisation, num_input_images: int = 1) -> None:
        super().__init__()
        if kind == "imagenet":
            mean, std = IMAGENET_MEAN, IMAGENET_STD
        elif kind == "monodepth2":
            mean, std = MONODEPTH2_MEAN, MONODEPTH2_STD
        else:
            raise InvalidValueError(
                f"normalisation {kind!r} is not one of 'imagenet', 'monodepth2'; pass one of them"
            )
        self.kind = kind
        m = torch.tensor(mean * num_input_images, dtype=torch.float32).view(1, -1, 1, 1)
        s = torch.tensor(std * num_input_images, dtype=torch.float32).view(1, -1, 1, 1)
        self.register_buffer("mean", m, persistent=False)
        self.register_buffer("std", s, persistent=False)

    def forward(self, x: Tensor) -> Tensor:
        return (x - self.mean) / self.std

    def extra_repr(self) -> str:
        return f"kind={self.kind!r}, channels={self.mean.shape[1]}"


def reflect_conv3x3(in_channels: int, out_channels: int) -> nn.Sequential:
    """ReflectionPad2d(1) then Conv2d 3×3 (stride 1, with bias): same spatial size."""
    return nn.Sequential(nn.ReflectionPad2d(1), nn.Conv2d(in_channels, out_channels, 3))


class ConvBlock(nn.Module):
    """Monodepth2's decoder block: reflection-padded 3×3 conv + ELU; ``(B, C_in, H, W) →
    (B, C_out, H, W)``."""

    def __init__(self, in_channels: int, out_channels: int) -> None:
        super().__init__()
        self.conv = reflect_conv3x3(in_channels, out_channels)
        self.act = nn.ELU(inplace=True)

    def forward(self, x: Tensor) -> Tensor:
        return self.act(self.conv(x))


def check_image(x: Tensor, *, channels: int, multiple: int, name: str = "image") -> None:
    """Raise :class:`ShapeError` unless ``x`` is ``(B, channels, H, W)`` with H, W multiples of
    ``multiple``.  Shape-only (no data-dependent branch), so ``torch.compile`` traces it."""
    if x.dim() != 4 or x.shape[1] != channels:
        raise ShapeError(
            f"{name} has shape {tuple(x.shape)}; expected (B, {channels}, H, W) float in [0, 1]",
            actual=tuple(x.shape), expected=("B", channels, "H", "W"),
        )
    h, w = int(x.shape[2]), int(x.shape[3])
    if h % multiple or w % multiple:
        raise ShapeError(
            f"{name} is {h}×{w} (H×W); both must be multiples of {multiple} (the encoder's "
            f"output stride); resize or pad it, e.g. to {_round_up(h, multiple)}×"
            f"{_round_up(w, multiple)}",
            actual=(h, w), expected=f"multiples of {multiple}",
        )


def _round_up(v: int, m: int) -> int:
    return max(m, (v + m - 1) // m * m)
