"""The paper's networks: MobileNetV2 / ResNet-18 encoders with torchvision state-dict keys,
Monodepth2's depth decoder with a sigmoid up-to-scale depth output, and Monodepth2's pose net.

>>> import torch
>>> net = DepthNet("mobilenetv2")
>>> [tuple(d.shape) for d in net(torch.rand(1, 3, 64, 96))]
[(1, 1, 64, 96), (1, 1, 32, 48), (1, 1, 16, 24), (1, 1, 8, 12)]
"""

from __future__ import annotations

from dsttrain.nets.depth import NUM_CH_DEC, DepthDecoder, DepthNet
from dsttrain.nets.encoders import ENCODERS, EncoderName, build_encoder
from dsttrain.nets.mobilenet import MobileNetV2Encoder
from dsttrain.nets.pose import POSE_SCALE, PoseDecoder, PoseNet
from dsttrain.nets.resnet import ResNetEncoder
from dsttrain.nets.weights import Arch, load_torchvision_weights, read_state_dict

__all__ = [
    "ENCODERS",
    "NUM_CH_DEC",
    "POSE_SCALE",
    "Arch",
    "DepthDecoder",
    "DepthNet",
    "EncoderName",
    "MobileNetV2Encoder",
    "PoseDecoder",
    "PoseNet",
    "ResNetEncoder",
    "build_encoder",
    "load_torchvision_weights",
    "read_state_dict",
]

