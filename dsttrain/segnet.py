"""A segmenter users can make themselves: ``dsttrain train-seg`` and ``dsttrain export-onnx``.

:class:`SegNet` is the MobileNetV2 encoder of :mod:`dsttrain.nets` (input RGB in [0, 1],
ImageNet normalisation inside) and a light decoder: from the stride-32 features, three
blocks of ×2 bilinear upsampling, concatenation with the encoder skip of that stride
(96, 32, 24 channels) and a 3×3 conv + BN + ReLU (96, 64, 48 channels), a 1×1 conv to the 19
Cityscapes trainId logits at stride 4, and ×4 bilinear upsampling to the input size.

:func:`train_seg` trains it with cross-entropy (255 = ignore) on frames of store domains that
have a ``semantic`` array: frames drawn uniformly from the union (seeded), cropped to their
real size, resized to the training size (image bilinear, labels nearest), pixels outside
``valid`` ignored, random horizontal flips.  The run folder holds ``segnet.pt`` (weights,
config, step, loss) and ``seg_config.json``.

:func:`export_onnx` writes ``model.onnx`` (``torch.onnx.export``, TorchScript exporter, opset
17, free batch axis) and ``card.json`` (``semantic-logits``, size = the training size,
``scale = 1/255``, mean 0 / std 1 since the network normalises itself, classes = the 19
trainIds mapped to themselves), then opens it as ``dstdata segment`` would to prove the card
fits.
"""

from __future__ import annotations

import json
import os
import warnings
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch
import torch.nn.functional as F
from numpy.typing import NDArray
from torch import Tensor, nn

from dstdata.camera import check_aspect
from dstdata.errors import MissingFileError, UsageError
from dstdata.segment.card import IGNORE, TRAIN_IDS
from dstdata.store import Domain, open_store
from dsttrain.nets import MobileNetV2Encoder

__all__ = ["SegNet", "SegTrainConfig", "SegTrainResult", "export_onnx", "load_segnet",
           "train_seg"]

CHECKPOINT = "segnet.pt"
N_CLASSES = len(TRAIN_IDS)


class _Block(nn.Sequential):
    def __init__(self, cin: int, cout: int) -> None:
        super().__init__(nn.Conv2d(cin, cout, 3, padding=1, bias=False), nn.BatchNorm2d(cout),
                         nn.ReLU(inplace=True))


class SegNet(nn.Module):
    """``forward(x)``: ``x`` ``(B, 3, H, W)`` RGB in [0, 1], H and W multiples of 32 →
    logits ``(B, n_classes, H, W)``."""

    def __init__(self, n_classes: int = N_CLASSES) -> None:
        super().__init__()
        self.encoder = MobileNetV2Encoder()
        c = self.encoder.num_ch_enc  # (16, 24, 32, 96, 320) at strides 2..32
        self.up16 = _Block(c[4] + c[3], 96)
        self.up8 = _Block(96 + c[2], 64)
        self.up4 = _Block(64 + c[1], 48)
        self.head = nn.Conv2d(48, n_classes, 1)

    def forward(self, x: Tensor) -> Tensor:
        f = self.encoder(x)
        y = f[4]
        for block, skip in ((self.up16, f[3]), (self.up8, f[2]), (self.up4, f[1])):
            y = F.interpolate(y, size=skip.shape[-2:], mode="bilinear", align_corners=False)
            y = block(torch.cat([y, skip], dim=1))
        return F.interpolate(self.head(y), size=x.shape[-2:], mode="bilinear",
                             align_corners=False)


@dataclass(frozen=True)
class SegTrainConfig:
    """``size`` ``(H, W)`` multiples of 32 (None: the first domain's canvas rounded down)."""

    store: str
    domains: tuple[str, ...]
    out: str
    size: tuple[int, int] | None = None
    steps: int = 500
    batch: int = 4
    lr: float = 1e-3
    device: str = "cpu"
    seed: int = 0


@dataclass(frozen=True)
class SegTrainResult:
    checkpoint: Path
    step: int
    loss: float
    size: tuple[int, int]


def _domains(config: SegTrainConfig) -> list[Domain]:
    store = open_store(config.store)
    out = []
    for name in config.domains:
        d = store.domain(name)
        if "semantic" not in d.array_names:
            raise UsageError(f"domain {name!r} has no semantic array to train on (arrays "
                             f"{list(d.array_names)}); pass domains with labels (the synthetic "
                             "world, vKITTI2)")
        if len(d) == 0:
            raise UsageError(f"domain {name!r} has no frames")
        out.append(d)
    return out


def _training_size(config: SegTrainConfig, domains: Sequence[Domain],
                   strict_aspect: bool = False) -> tuple[int, int]:
    if config.size is not None:
        h, w = config.size
        if strict_aspect:
            check_aspect((w, h), domains[0].canvas_size, what="--size",
                         reference_what=f"the canvas of domain {domains[0].name!r}")
    else:
        w0, h0 = domains[0].canvas_size
        h, w = h0 // 32 * 32, w0 // 32 * 32
    if h < 32 or w < 32 or h % 32 or w % 32:
        raise UsageError(f"--size {w}x{h} (WxH): expected multiples of 32 of at least 32")
    return h, w


def load_sample(d: Domain, i: int, size: tuple[int, int]
                ) -> tuple[NDArray[np.uint8], NDArray[np.uint8]]:
    """Frame ``i`` of ``d`` at ``size`` ``(H, W)``: RGB ``(H, W, 3)`` (bilinear) and trainIds
    ``(H, W)`` (nearest; 255 outside ``valid``)."""
    k = d.intrinsics(i)
    img = d.read("image", i)[: k.height, : k.width]
    lab = d.read("semantic", i)[: k.height, : k.width].copy()
    if d.has("valid"):
        lab[d.read("valid", i)[: k.height, : k.width] == 0] = IGNORE
    h, w = size
    img = cv2.resize(img, (w, h), interpolation=cv2.INTER_LINEAR)
    lab = cv2.resize(lab, (w, h), interpolation=cv2.INTER_NEAREST)
    return np.asarray(img, np.uint8), np.asarray(lab, np.uint8)


def _loss(logits: Tensor, target: Tensor) -> Tensor:
    """Mean cross-entropy over the non-ignored pixels (0 when every pixel is ignored)."""
    per = F.cross_entropy(logits, target, ignore_index=IGNORE, reduction="sum")
    return per / (target != IGNORE).sum().clamp(min=1)


def _device(name: str) -> torch.device:
    from dsttrain.train import resolve_device

    return resolve_device(name)


def train_seg(config: SegTrainConfig, *, progress: bool = True,
              strict_aspect: bool = False) -> SegTrainResult:
    """Train :class:`SegNet` for ``config.steps`` steps; write ``RUN/segnet.pt``.  With
    ``strict_aspect`` (``dsttrain train-seg`` unless ``--force-aspect``) a ``config.size``
    whose aspect contradicts the first domain's canvas is refused."""
    if config.steps < 1 or config.batch < 1:
        raise UsageError(f"--steps {config.steps} --batch {config.batch}: expected >= 1")
    domains = _domains(config)
    size = _training_size(config, domains, strict_aspect)
    device = _device(config.device)
    torch.manual_seed(config.seed)
    rng = np.random.default_rng(config.seed)
    net = SegNet().to(device).train()
    opt = torch.optim.Adam(net.parameters(), lr=config.lr)
    pool = [(j, i) for j, d in enumerate(domains) for i in range(len(d))]
    from tqdm import tqdm

    bar = tqdm(total=config.steps, desc="train-seg", unit="step", disable=not progress or None,
               leave=False)
    loss_value = float("nan")
    for _ in range(config.steps):
        picks = rng.integers(0, len(pool), config.batch)
        flips = rng.random(config.batch) < 0.5
        imgs, labs = [], []
        for p, flip in zip(picks, flips, strict=True):
            j, i = pool[int(p)]
            img, lab = load_sample(domains[j], i, size)
            if flip:
                img, lab = img[:, ::-1], lab[:, ::-1]
            imgs.append(img)
            labs.append(lab)
        x = torch.from_numpy(np.stack(imgs).transpose(0, 3, 1, 2).astype(np.float32) / 255)
        y = torch.from_numpy(np.stack(labs).astype(np.int64))
        loss = _loss(net(x.to(device)), y.to(device))
        opt.zero_grad()
        loss.backward()
        opt.step()
        loss_value = float(loss.detach())
        bar.update(1)
        bar.set_postfix(loss=f"{loss_value:.3f}")
    bar.close()
    _recalibrate_bn(net, domains, pool, size, device, config.batch)
    out = Path(config.out)
    out.mkdir(parents=True, exist_ok=True)
    cfg = {**asdict(config), "size": list(size)}
    state = {"model": net.state_dict(), "config": cfg, "step": config.steps,
             "loss": loss_value, "classes": [TRAIN_IDS[i] for i in range(N_CLASSES)]}
    tmp = out / f".{CHECKPOINT}.{os.getpid()}.tmp"
    torch.save(state, tmp)
    os.replace(tmp, out / CHECKPOINT)
    (out / "seg_config.json").write_text(json.dumps(cfg, indent=1) + "\n")
    return SegTrainResult(out / CHECKPOINT, config.steps, loss_value, size)


def _recalibrate_bn(net: SegNet, domains: Sequence[Domain], pool: list[tuple[int, int]],
                    size: tuple[int, int], device: torch.device, batch: int,
                    max_frames: int = 64) -> None:
    """Replace the BatchNorm running statistics by their plain average over (up to
    ``max_frames``) training frames under the final weights: after a short run the running
    averages (momentum 0.1) still remember the random initial weights, and the exported
    network runs in eval mode on them."""
    bns = [m for m in net.modules() if isinstance(m, nn.BatchNorm2d)]
    for m in bns:
        m.reset_running_stats()
        m.momentum = None  # cumulative moving average
    frames = pool[:: max(1, len(pool) // max_frames)][:max_frames]
    net.train()
    with torch.no_grad():
        for k in range(0, len(frames), batch):
            imgs = [load_sample(domains[j], i, size)[0] for j, i in frames[k:k + batch]]
            x = torch.from_numpy(np.stack(imgs).transpose(0, 3, 1, 2).astype(np.float32) / 255)
            net(x.to(device))
    for m in bns:
        m.momentum = 0.1
    net.eval()


def load_segnet(run: str | os.PathLike[str]) -> tuple[SegNet, dict[str, Any]]:
    """The run's :class:`SegNet` (eval mode, CPU) and its checkpoint dict."""
    path = Path(run) / CHECKPOINT
    if not path.is_file():
        raise MissingFileError(f"{path}: no segmenter checkpoint; train one with "
                               "dsttrain train-seg STORE --domains … --out RUN")
    state: dict[str, Any] = torch.load(path, map_location="cpu", weights_only=True)
    net = SegNet()
    net.load_state_dict(state["model"])
    return net.eval(), state


def export_onnx(run: str | os.PathLike[str], out: str | os.PathLike[str]) -> Path:
    """Write ``OUT/model.onnx`` and ``OUT/card.json`` for the run; return the card path."""
    net, state = load_segnet(run)
    h, w = state["config"]["size"]
    out_dir = Path(out)
    out_dir.mkdir(parents=True, exist_ok=True)
    model_path = out_dir / "model.onnx"
    dummy = torch.zeros(1, 3, h, w)
    with warnings.catch_warnings():  # the TorchScript exporter announces its deprecation
        warnings.simplefilter("ignore")
        torch.onnx.export(net, (dummy,), str(model_path), input_names=["image"],
                          output_names=["logits"], opset_version=17,
                          dynamic_axes={"image": {0: "N"}, "logits": {0: "N"}}, dynamo=False)
    card = {
        "format": "dst-segmenter-v1",
        "description": f"dsttrain train-seg run {Path(run).resolve()} (step {state['step']}, "
                       f"domains {state['config']['domains']})",
        "kind": "semantic",
        "model": "model.onnx",
        "input": {"name": "image", "layout": "NCHW", "color": "RGB", "size": [h, w],
                  "resize": "stretch", "scale": 1 / 255, "mean": [0.0, 0.0, 0.0],
                  "std": [1.0, 1.0, 1.0], "dtype": "float32"},
        "output": {"family": "semantic-logits", "names": ["logits"]},
        "classes": list(state["classes"]),
        "map": {name: i for i, name in enumerate(state["classes"])},
    }
    card_path = out_dir / "card.json"
    card_path.write_text(json.dumps(card, indent=1) + "\n")
    from dstdata.segment import load_card, open_session

    open_session(load_card(card_path))  # the card fits the model, as dstdata segment checks
    return card_path
