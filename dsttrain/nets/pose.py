"""Monodepth2's pose decoder and ``PoseNet`` (two frames stacked on channels → 6-DoF motion).

:class:`PoseDecoder` (methods.md §1.3, Monodepth2 ``PoseDecoder``): the encoder's last feature
map → ReLU(1×1 "squeeze" conv → 256) → ReLU(3×3 conv 256) → ReLU(3×3 conv 256) → 1×1 conv to
``6·num_frames_to_predict`` → mean over H, W → ×0.01 → axis-angle ``[..., :3]`` and translation
``[..., 3:]``.  The 3×3 convs zero-pad (as Monodepth2's).  The ×0.01 keeps the initial motion
near identity.

:class:`PoseNet` stacks ``(img_a, img_b)`` along channels into a 6-channel encoder (ResNet-18
as Monodepth2's ``separate_resnet``, or MobileNetV2), whose first conv, when ImageNet weights are
loaded, is ``cat(w, w)/2`` of the 3-channel one.  It predicts one transform
(``num_frames_to_predict = 1``; Monodepth2 builds 2 outputs and uses only the first).

Convention (Monodepth2's use): frames go in temporal order, ``(I_{t−1}, I_t)`` or
``(I_t, I_{t+1})``; the output parameterises ``x_b = R(axisangle)·x_a + translation``, the
rigid motion taking points in the earlier frame's camera to the later one's (``b_T_a``); a
caller that needs ``a_T_b`` inverts it.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import torch
from torch import Tensor, nn

from dstdata.errors import InvalidValueError
from dsttrain.nets._layers import check_image
from dsttrain.nets.encoders import ENCODERS, build_encoder

__all__ = ["POSE_SCALE", "PoseDecoder", "PoseNet"]

#: Monodepth2's output scaling of the pose head.
POSE_SCALE = 0.01


class PoseDecoder(nn.Module):
    """Monodepth2's pose head.

    Parameters
    ----------
    num_ch_enc:
        The encoder's channel counts (only the last is used).
    num_input_features:
        Feature maps concatenated after squeezing (1 for a stacked-pair encoder).
    num_frames_to_predict:
        Transforms predicted.

    ``forward(features)``: list of ``num_input_features`` lists of encoder tensors (the last of
    each, ``(B, num_ch_enc[-1], h, w)``, is used) → ``(axisangle, translation)``, each
    ``(B, num_frames_to_predict, 3)``.
    """

    def __init__(self, num_ch_enc: Sequence[int], num_input_features: int = 1,
                 num_frames_to_predict: int = 1) -> None:
        super().__init__()
        if num_input_features < 1 or num_frames_to_predict < 1:
            raise InvalidValueError(
                f"num_input_features={num_input_features}, num_frames_to_predict="
                f"{num_frames_to_predict}: both must be >= 1"
            )
        self.num_ch_enc = tuple(int(c) for c in num_ch_enc)
        self.num_input_features = num_input_features
        self.num_frames_to_predict = num_frames_to_predict
        self.squeeze = nn.Conv2d(self.num_ch_enc[-1], 256, 1)
        self.pose0 = nn.Conv2d(num_input_features * 256, 256, 3, 1, 1)
        self.pose1 = nn.Conv2d(256, 256, 3, 1, 1)
        self.pose2 = nn.Conv2d(256, 6 * num_frames_to_predict, 1)
        self.relu = nn.ReLU()

    def forward(self, features: list[list[Tensor]]) -> tuple[Tensor, Tensor]:
        x = torch.cat([self.relu(self.squeeze(f[-1])) for f in features], dim=1)
        x = self.relu(self.pose0(x))
        x = self.relu(self.pose1(x))
        x = self.pose2(x)
        x = POSE_SCALE * x.mean(dim=(2, 3)).view(-1, self.num_frames_to_predict, 6)
        return x[..., :3], x[..., 3:]


class PoseNet(nn.Module):
    """Two frames → axis-angle and translation of the motion between them.

    Parameters
    ----------
    encoder:
        ``"resnet18"`` (Monodepth2's default) or ``"mobilenetv2"``, built for 2 stacked images.
    encoder_weights:
        A torchvision ImageNet file for that encoder (``resnet18`` or ``mobilenet_v2``); its
        first conv is widened to 6 channels as ``cat(w, w)/2``.

    ``forward(img_a, img_b)``: each ``(B, 3, H, W)`` float RGB in [0, 1], H, W multiples of 32
    → ``(axisangle (B, 3) radians, translation (B, 3) up-to-scale)``.
    """

    def __init__(self, encoder: str = "resnet18",
                 encoder_weights: str | Path | None = None) -> None:
        super().__init__()
        if encoder not in ENCODERS:
            raise InvalidValueError(
                f"pose encoder {encoder!r} is not one of {', '.join(ENCODERS)}; pass one of them"
            )
        self.encoder_name = encoder
        self.encoder = build_encoder(encoder, encoder_weights, num_input_images=2)
        self.decoder = PoseDecoder(self.encoder.num_ch_enc, 1, 1)

    def forward(self, img_a: Tensor, img_b: Tensor) -> tuple[Tensor, Tensor]:
        check_image(img_a, channels=3, multiple=32, name="img_a")
        check_image(img_b, channels=3, multiple=32, name="img_b")
        if img_a.shape != img_b.shape:
            raise InvalidValueError(
                f"img_a {tuple(img_a.shape)} and img_b {tuple(img_b.shape)} differ in shape; "
                "give two frames of the same size"
            )
        axisangle, translation = self.decoder([self.encoder(torch.cat([img_a, img_b], dim=1))])
        return axisangle[:, 0], translation[:, 0]
