"""Monodepth2's depth decoder with a sigmoid that outputs up-to-scale depth, and ``DepthNet``.

:class:`DepthDecoder` (Godard et al. 2019, methods.md §1.3), for ``i = 4 … 0``:
``upconv_i_0`` = ConvBlock(enc[4] if i = 4 else dec[i+1] → dec[i]); nearest ×2 upsampling;
concatenation with skip ``enc[i−1]`` when ``i > 0``; ``upconv_i_1`` = ConvBlock(dec[i] (+ enc[i−1])
→ dec[i]); at the requested scales a head ``sigmoid(conv3x3(dec[i] → 1))``.  ConvBlock is a
reflection-padded 3×3 conv + ELU; ``dec = (16, 32, 64, 128, 256)``.

**The head's sigmoid is the prediction**: up-to-scale depth in (0, 1), as the paper's
supplement states ("directly predicting up-to-scale depths. The predicted up-to-scale depth
range is between 0 and 1, as determined by the last sigmoid activation") — not Monodepth2's
inverse depth, and no rescaling to [0.1, 100].  A supervised run maps it to metres outside this
module (``max_depth · σ``).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from dstdata.errors import InvalidValueError
from dsttrain.nets._layers import ConvBlock, check_image, reflect_conv3x3
from dsttrain.nets.encoders import ENCODERS, build_encoder

__all__ = ["NUM_CH_DEC", "DepthDecoder", "DepthNet"]

#: Decoder channels at strides 1, 2, 4, 8, 16 (Monodepth2's ``num_ch_dec``).
NUM_CH_DEC: tuple[int, ...] = (16, 32, 64, 128, 256)


class DepthDecoder(nn.Module):
    """Monodepth2's U-Net decoder ending in sigmoid depth heads.

    Parameters
    ----------
    num_ch_enc:
        The encoder's 5 channel counts at strides 2, 4, 8, 16, 32.
    scales:
        Output scales ``s`` (image at ``1/2^s``), each in 0…3.

    ``forward(features)``: the encoder's 5 tensors ``(B, num_ch_enc[i], H/2^(i+1), W/2^(i+1))``
    → list with one tensor per entry of ``scales`` (in that order), ``(B, 1, H/2^s, W/2^s)``,
    values in (0, 1).
    """

    def __init__(self, num_ch_enc: Sequence[int], scales: Sequence[int] = (0, 1, 2, 3)) -> None:
        super().__init__()
        enc = tuple(int(c) for c in num_ch_enc)
        if len(enc) != 5:
            raise InvalidValueError(
                f"num_ch_enc={enc}: expected 5 channel counts (strides 2, 4, 8, 16, 32)"
            )
        sc = tuple(int(s) for s in scales)
        if not sc or any(s not in range(4) for s in sc) or len(set(sc)) != len(sc):
            raise InvalidValueError(
                f"scales={sc}: expected distinct values in 0..3, e.g. (0, 1, 2, 3)"
            )
        self.num_ch_enc = enc
        self.scales = sc
        self.upconvs = nn.ModuleDict()
        for i in range(4, -1, -1):
            cin = enc[4] if i == 4 else NUM_CH_DEC[i + 1]
            self.upconvs[f"{i}_0"] = ConvBlock(cin, NUM_CH_DEC[i])
            cin = NUM_CH_DEC[i] + (enc[i - 1] if i > 0 else 0)
            self.upconvs[f"{i}_1"] = ConvBlock(cin, NUM_CH_DEC[i])
        self.heads = nn.ModuleDict({str(s): reflect_conv3x3(NUM_CH_DEC[s], 1) for s in sc})

    def forward(self, features: list[Tensor]) -> list[Tensor]:
        x = features[4]
        out: dict[int, Tensor] = {}
        for i in range(4, -1, -1):  # static loop: unrolled by torch.compile
            x = self.upconvs[f"{i}_0"](x)
            x = F.interpolate(x, scale_factor=2.0, mode="nearest")
            if i > 0:
                x = torch.cat([x, features[i - 1]], dim=1)
            x = self.upconvs[f"{i}_1"](x)
            if i in self.scales:
                out[i] = torch.sigmoid(self.heads[str(i)](x))
        return [out[s] for s in self.scales]


class DepthNet(nn.Module):
    """Encoder + :class:`DepthDecoder`: one image → up-to-scale depth at 4 scales.

    Parameters
    ----------
    encoder:
        ``"mobilenetv2"`` (the paper's; skips 16, 24, 32, 96, 320) or ``"resnet18"``
        (Monodepth2's).
    encoder_weights:
        A torchvision ImageNet state-dict file for that encoder (``mobilenet_v2`` or
        ``resnet18``), or ``None``.
    scales:
        Output scales, default ``(0, 1, 2, 3)``.

    ``forward(image)``: ``(B, 3, H, W)`` float RGB in [0, 1], H and W multiples of 32 →
    list of ``len(scales)`` tensors; element ``k`` is ``(B, 1, H/2^s, W/2^s)`` for
    ``s = scales[k]``, up-to-scale depth in (0, 1).
    """

    def __init__(self, encoder: str = "mobilenetv2", encoder_weights: str | Path | None = None,
                 *, scales: Sequence[int] = (0, 1, 2, 3)) -> None:
        super().__init__()
        if encoder not in ENCODERS:
            raise InvalidValueError(
                f"depth encoder {encoder!r} is not one of {', '.join(ENCODERS)}; pass one of them"
            )
        self.encoder_name = encoder
        self.encoder = build_encoder(encoder, encoder_weights)
        self.decoder = DepthDecoder(self.encoder.num_ch_enc, scales)

    @property
    def scales(self) -> tuple[int, ...]:
        return self.decoder.scales

    def forward(self, image: Tensor) -> list[Tensor]:
        check_image(image, channels=3, multiple=32)
        return self.decoder(self.encoder(image))
