"""ResNet-18/34 encoder with torchvision's ``resnet18``/``resnet34`` state-dict keys and shapes.

Layout (He et al. 2016, torchvision ``ResNet`` with ``BasicBlock``): ``conv1`` (7×7, stride 2,
pad 3, no bias), ``bn1``, ReLU, 3×3 stride-2 max-pool, then ``layer1`` … ``layer4`` of
``BasicBlock`` s (``conv1``/``bn1``/``conv2``/``bn2``, 3×3 convs without bias; the first block
of ``layer2``–``layer4`` halves the resolution and carries ``downsample.0`` (1×1 conv, stride
2) + ``downsample.1`` (BN)).  Blocks per layer: 2,2,2,2 (resnet18) or 3,4,6,3 (resnet34).
torchvision's ``fc`` is not built; loading a torchvision file skips exactly ``fc.*``.

Outputs as Monodepth2's ``ResnetEncoder``: ``relu(bn1(conv1(x)))``, ``layer1(maxpool(·))``,
``layer2``, ``layer3``, ``layer4`` → ``num_ch_enc = (64, 64, 128, 256, 512)`` at strides 2, 4,
8, 16, 32.

Input normalisation: **Monodepth2's** ``(x − 0.45) / 0.225`` by default (what its depth and pose
ResNets use, methods.md §1.2); ``normalisation="imagenet"`` switches to ImageNet mean/std.

``num_input_images = k > 1`` gives Monodepth2's multi-image input: ``conv1`` takes ``3k``
channels and loading ImageNet weights sets it to ``cat([w] · k, dim=1) / k``.
"""

from __future__ import annotations

from pathlib import Path

from torch import Tensor, nn

from dstdata.errors import InvalidValueError
from dsttrain.nets._layers import Normalisation, Normalise

__all__ = ["BLOCKS", "ResNetEncoder"]

#: Basic blocks per stage for the depths built here.
BLOCKS: dict[int, tuple[int, int, int, int]] = {18: (2, 2, 2, 2), 34: (3, 4, 6, 3)}


class _BasicBlock(nn.Module):
    """torchvision ``BasicBlock``: ``(B, cin, H, W) → (B, cout, H/stride, W/stride)``."""

    def __init__(self, cin: int, cout: int, stride: int) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(cin, cout, 3, stride, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(cout)
        self.relu = nn.ReLU(inplace=True)
        self.conv2 = nn.Conv2d(cout, cout, 3, 1, 1, bias=False)
        self.bn2 = nn.BatchNorm2d(cout)
        self.downsample: nn.Module | None = None
        if stride != 1 or cin != cout:
            self.downsample = nn.Sequential(
                nn.Conv2d(cin, cout, 1, stride, bias=False), nn.BatchNorm2d(cout)
            )

    def forward(self, x: Tensor) -> Tensor:
        identity = x if self.downsample is None else self.downsample(x)
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.bn2(self.conv2(out))
        return self.relu(out + identity)


class ResNetEncoder(nn.Module):
    """ResNet-18/34 feature pyramid.

    Parameters
    ----------
    num_layers:
        18 or 34.
    num_input_images:
        Images stacked along channels (2 for Monodepth2's pose encoder).
    pretrained_path:
        A torchvision ``resnet18``/``resnet34`` state-dict file to load, or ``None`` for
        torchvision's random initialisation.
    normalisation:
        ``"monodepth2"`` (default) or ``"imagenet"``, applied inside :meth:`forward`.

    ``forward(x)``: ``(B, 3·num_input_images, H, W)`` float RGB in [0, 1], H and W multiples of
    32 → list of 5 tensors ``(B, num_ch_enc[i], H/2^(i+1), W/2^(i+1))``.
    """

    num_ch_enc: tuple[int, ...] = (64, 64, 128, 256, 512)

    def __init__(self, num_layers: int = 18, num_input_images: int = 1, *,
                 pretrained_path: str | Path | None = None,
                 normalisation: Normalisation = "monodepth2") -> None:
        super().__init__()
        if num_layers not in BLOCKS:
            raise InvalidValueError(
                f"num_layers={num_layers} is not supported; expected one of {sorted(BLOCKS)}"
            )
        if num_input_images < 1:
            raise InvalidValueError(
                f"num_input_images={num_input_images}; expected an integer >= 1"
            )
        self.num_layers = num_layers
        self.num_input_images = num_input_images
        self.normalise = Normalise(normalisation, num_input_images)
        self.conv1 = nn.Conv2d(3 * num_input_images, 64, 7, 2, 3, bias=False)
        self.bn1 = nn.BatchNorm2d(64)
        self.relu = nn.ReLU(inplace=True)
        self.maxpool = nn.MaxPool2d(3, 2, 1)
        cin = 64
        stages: list[nn.Sequential] = []
        for i, (cout, n) in enumerate(zip((64, 128, 256, 512), BLOCKS[num_layers], strict=True)):
            blocks = [_BasicBlock(cin if j == 0 else cout, cout, 1 if (i == 0 or j) else 2)
                      for j in range(n)]
            stages.append(nn.Sequential(*blocks))
            cin = cout
        self.layer1, self.layer2, self.layer3, self.layer4 = stages
        for m in self.modules():  # torchvision's (and Monodepth2's) initialisation
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")
            elif isinstance(m, nn.BatchNorm2d):
                nn.init.ones_(m.weight)
                nn.init.zeros_(m.bias)
        if pretrained_path is not None:
            from dsttrain.nets.weights import Arch, load_torchvision_weights

            arch: Arch = "resnet18" if num_layers == 18 else "resnet34"
            load_torchvision_weights(self, pretrained_path, arch=arch)

    def forward(self, x: Tensor) -> list[Tensor]:
        x = self.normalise(x)
        f0 = self.relu(self.bn1(self.conv1(x)))
        f1 = self.layer1(self.maxpool(f0))
        f2 = self.layer2(f1)
        f3 = self.layer3(f2)
        f4 = self.layer4(f3)
        return [f0, f1, f2, f3, f4]
