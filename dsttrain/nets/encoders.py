"""Build an encoder by name: ``"mobilenetv2"`` or ``"resnet18"``.

Every encoder has ``num_ch_enc`` (5 channel counts at strides 2, 4, 8, 16, 32) and
``forward((B, 3·num_input_images, H, W) in [0, 1]) -> list of 5 tensors``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from dstdata.errors import InvalidValueError
from dsttrain.nets.mobilenet import MobileNetV2Encoder
from dsttrain.nets.resnet import ResNetEncoder

__all__ = ["ENCODERS", "EncoderName", "build_encoder"]

EncoderName = Literal["mobilenetv2", "resnet18"]
#: Encoder names accepted by :class:`~dsttrain.nets.DepthNet` and :class:`~dsttrain.nets.PoseNet`.
ENCODERS: tuple[str, ...] = ("mobilenetv2", "resnet18")


def build_encoder(name: str, weights: str | Path | None = None, *,
                  num_input_images: int = 1) -> MobileNetV2Encoder | ResNetEncoder:
    """The encoder ``name`` for ``num_input_images`` stacked images, with torchvision ImageNet
    ``weights`` loaded from a file when given (MobileNetV2: ImageNet normalisation; ResNet:
    Monodepth2's ``(x − 0.45)/0.225``)."""
    enc: MobileNetV2Encoder | ResNetEncoder
    if name == "mobilenetv2":
        enc = MobileNetV2Encoder(weights, num_input_images=num_input_images)
    elif name == "resnet18":
        enc = ResNetEncoder(18, num_input_images, pretrained_path=weights)
    else:
        raise InvalidValueError(
            f"encoder {name!r} is not one of {', '.join(ENCODERS)}; pass one of them"
        )
    return enc

