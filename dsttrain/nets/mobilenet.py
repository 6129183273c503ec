"""MobileNetV2 encoder whose ``state_dict`` keys and shapes are torchvision's ``mobilenet_v2``.

Architecture (Sandler et al. 2018, torchvision ``MobileNetV2`` with width 1.0): ``features.0``
is a 3×3 stride-2 conv + BN + ReLU6 (3 → 32); then inverted-residual blocks for the settings
``(t, c, n, s)`` = (1,16,1,1), (6,24,2,2), (6,32,3,2), (6,64,4,2), (6,96,3,1), (6,160,3,2),
(6,320,1,1) as ``features.1`` … ``features.17``.  A block with expansion ``t ≠ 1`` is
``conv.0`` (1×1 expand + BN + ReLU6), ``conv.1`` (3×3 depthwise + BN + ReLU6), ``conv.2`` (1×1
project, no bias), ``conv.3`` (BN); with ``t = 1`` the expand step is absent (``conv.0`` is
the depthwise one, ``conv.1``/``conv.2`` the projection and its BN).  A block adds its input when
its stride is 1 and its channels do not change.

torchvision's ``features.18`` (1×1 conv 320 → 1280) and ``classifier`` are **not built**: the
depth decoder taps ``features.17`` (320 channels), and the 1280-channel head would cost 0.4 M
encoder parameters plus ~2.9 M in the first decoder conv for nothing.  Loading a torchvision
file therefore skips exactly ``features.18.*`` and ``classifier.*`` (see
:func:`dsttrain.nets.weights.load_torchvision_weights`).

Skips (the encoder's outputs) are taken after ``features`` 1, 3, 6, 13, 17:
``num_ch_enc = (16, 24, 32, 96, 320)`` at strides 2, 4, 8, 16, 32 — the taps timm's
``features_only`` MobileNetV2 uses (methods.md §1.7).

Input normalisation: ImageNet mean/std, ``(x − (0.485, 0.456, 0.406)) / (0.229, 0.224, 0.225)``,
inside :meth:`MobileNetV2Encoder.forward` — the statistics the ImageNet weights were trained
with.  (Monodepth2 forks keep ``(x − 0.45)/0.225``; pass ``normalisation="monodepth2"`` for it.)
"""

from __future__ import annotations

from pathlib import Path

from torch import Tensor, nn

from dstdata.errors import InvalidValueError
from dsttrain.nets._layers import Normalisation, Normalise

__all__ = ["INVERTED_RESIDUAL_SETTING", "SKIP_INDICES", "MobileNetV2Encoder"]

#: torchvision's ``(t, c, n, s)``: expansion, output channels, repeats, first stride.
INVERTED_RESIDUAL_SETTING: tuple[tuple[int, int, int, int], ...] = (
    (1, 16, 1, 1),
    (6, 24, 2, 2),
    (6, 32, 3, 2),
    (6, 64, 4, 2),
    (6, 96, 3, 1),
    (6, 160, 3, 2),
    (6, 320, 1, 1),
)
#: ``features`` indices whose outputs are the encoder's five skips.
SKIP_INDICES: tuple[int, ...] = (1, 3, 6, 13, 17)


class _ConvBNReLU6(nn.Sequential):
    """torchvision ``ConvNormActivation``: keys ``0`` (conv, no bias) and ``1`` (BN); ``2`` is
    ReLU6 (no parameters)."""

    def __init__(self, cin: int, cout: int, kernel: int = 3, stride: int = 1,
                 groups: int = 1) -> None:
        super().__init__(
            nn.Conv2d(cin, cout, kernel, stride, (kernel - 1) // 2, groups=groups, bias=False),
            nn.BatchNorm2d(cout),
            nn.ReLU6(inplace=True),
        )


class _InvertedResidual(nn.Module):
    """torchvision ``InvertedResidual``: ``(B, cin, H, W) → (B, cout, H/stride, W/stride)``."""

    def __init__(self, cin: int, cout: int, stride: int, expand_ratio: int) -> None:
        super().__init__()
        hidden = round(cin * expand_ratio)
        self.use_res_connect = stride == 1 and cin == cout
        layers: list[nn.Module] = []
        if expand_ratio != 1:
            layers.append(_ConvBNReLU6(cin, hidden, kernel=1))
        layers += [
            _ConvBNReLU6(hidden, hidden, stride=stride, groups=hidden),
            nn.Conv2d(hidden, cout, 1, 1, 0, bias=False),
            nn.BatchNorm2d(cout),
        ]
        self.conv = nn.Sequential(*layers)

    def forward(self, x: Tensor) -> Tensor:
        if self.use_res_connect:  # fixed at construction: not a data-dependent branch
            return x + self.conv(x)
        return self.conv(x)


class MobileNetV2Encoder(nn.Module):
    """MobileNetV2 ``features[0..17]`` returning five skips.

    Parameters
    ----------
    pretrained_path:
        A torchvision ``mobilenet_v2`` state-dict file (``.pth``) to load, or ``None`` for
        torchvision's random initialisation (Kaiming-normal fan-out convs, BN weight 1 bias 0).
    num_input_images:
        Images stacked along channels (2 for a pose encoder): the first conv takes
        ``3·num_input_images`` channels; loading ImageNet weights concatenates the 3-channel
        kernel ``num_input_images`` times and divides by ``num_input_images`` (Monodepth2).
    normalisation:
        ``"imagenet"`` (default) or ``"monodepth2"``, applied inside :meth:`forward`.

    ``forward(x)``: ``x`` ``(B, 3·num_input_images, H, W)`` float RGB in [0, 1] with H, W
    multiples of 32 → list of 5 tensors ``(B, num_ch_enc[i], H/2^(i+1), W/2^(i+1))``.
    """

    num_ch_enc: tuple[int, ...] = (16, 24, 32, 96, 320)

    def __init__(self, pretrained_path: str | Path | None = None, *, num_input_images: int = 1,
                 normalisation: Normalisation = "imagenet") -> None:
        super().__init__()
        if num_input_images < 1:
            raise InvalidValueError(
                f"num_input_images={num_input_images}; expected an integer >= 1"
            )
        self.num_input_images = num_input_images
        self.normalise = Normalise(normalisation, num_input_images)
        cin = 32
        layers: list[nn.Module] = [_ConvBNReLU6(3 * num_input_images, cin, stride=2)]
        for t, c, n, s in INVERTED_RESIDUAL_SETTING:
            for i in range(n):
                layers.append(_InvertedResidual(cin, c, s if i == 0 else 1, t))
                cin = c
        self.features = nn.Sequential(*layers)
        self._skips = frozenset(SKIP_INDICES)
        for m in self.modules():  # torchvision's initialisation
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out")
                if m.bias is not None:
                    nn.init.zeros_(m.bias)
            elif isinstance(m, nn.BatchNorm2d):
                nn.init.ones_(m.weight)
                nn.init.zeros_(m.bias)
        if pretrained_path is not None:
            from dsttrain.nets.weights import load_torchvision_weights

            load_torchvision_weights(self, pretrained_path, arch="mobilenet_v2")

    def forward(self, x: Tensor) -> list[Tensor]:
        x = self.normalise(x)
        out: list[Tensor] = []
        for i, layer in enumerate(self.features):
            x = layer(x)
            if i in self._skips:  # static indices
                out.append(x)
        return out
