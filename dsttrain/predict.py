"""Depth predictions of a trained run written into the store: ``dsttrain predict``.

:func:`predict` runs the depth network of a run's checkpoint over every frame of a domain and
writes the layer ``pred/<into>`` (float16, ``(N, H, W)`` at the domain's canvas size) through
:func:`dstdata.store.layers.write_layer` (shard by shard, resumable, idempotent):

* each canvas image is resized to the run's training size ``(H, W)`` exactly as
  :class:`~dsttrain.data.TripletDataset` resizes training samples
  (:func:`~dsttrain.data.resize_rgb`: OpenCV on uint8, area averaging when shrinking,
  bilinear when enlarging, pixel centres aligned), the network (eval mode) gives its
  full-resolution output, which is resized back to the canvas **bilinearly**
  (``align_corners=False``);
* a ``self`` run stores that output as is: up-to-scale depth in (0, 1) (scale it with
  ``G_dscale``); a ``sup`` run stores metres, ``max_depth · sigmoid``;
* pixels outside the frame's ``valid`` mask (canvas padding), or outside its real size when
  the domain has no ``valid`` array, are 0 ("no value").

The layer's attrs record ``producer`` (``dsttrain predict``), ``run`` (the run folder),
``checkpoint`` and ``checkpoint_sha256``, ``step``, ``mode``, ``unit``, ``size`` (the network
input ``[H, W]``), ``resize``, ``encoder``, ``max_depth`` and the run's ``domains``.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from numpy.typing import NDArray

from dstdata.camera import check_aspect
from dstdata.errors import UsageError
from dstdata.store import Domain, open_store
from dstdata.store.layers import check_layer_name, write_layer
from dsttrain.data import resize_rgb
from dsttrain.nets import DepthNet
from dsttrain.train import resolve_device
from dsttrain.train.checkpoint import file_sha256, load_checkpoint, resolve_checkpoint
from dsttrain.train.config import TrainConfig

__all__ = ["PRODUCER", "PredictResult", "load_depth_net", "predict", "predict_images"]

PRODUCER = "dsttrain predict"
RESIZE_NOTE = ("network at the training size; its output resized to the canvas bilinearly "
               "(align_corners=False); 0 outside valid")


@dataclass(frozen=True)
class PredictResult:
    """The written layer's ``name`` on ``domain`` (a fresh :class:`Domain`) and its attrs."""

    domain: Domain
    name: str
    attrs: dict[str, Any]


def load_depth_net(run: str | os.PathLike[str], checkpoint: str = "last",
                   ) -> tuple[DepthNet, TrainConfig, Path, dict[str, Any]]:
    """The run's depth network (eval mode, CPU) with the checkpoint's weights; also returns
    the run's config, the checkpoint path and the checkpoint dict."""
    config = TrainConfig.load(run)
    path = resolve_checkpoint(run, checkpoint)
    state = load_checkpoint(path)
    net = DepthNet(config.encoder)
    models = state.get("models", {})
    if "depth" not in models:
        raise UsageError(f"{path}: holds no depth network (networks {sorted(models)})")
    net.load_state_dict(models["depth"])
    return net.eval(), config, path, state


def predict_images(net: DepthNet, images: NDArray[np.uint8], size: tuple[int, int], *,
                   device: torch.device, max_depth: float | None = None) -> NDArray[np.float32]:
    """Depth of ``images`` ``(B, Hc, Wc, 3)`` uint8 at their own size ``(B, Hc, Wc)``:
    network at ``size`` ``(H, W)``, output resized back bilinearly; times ``max_depth``
    when given (a ``sup`` run's metres)."""
    hc, wc = images.shape[1:3]
    if (hc, wc) != tuple(size):  # as TripletDataset resizes the training samples
        images = np.stack([resize_rgb(im, (size[1], size[0])) for im in images])
    x = torch.from_numpy(np.ascontiguousarray(images)).permute(0, 3, 1, 2).float().div_(255.0)
    with torch.inference_mode():
        d = net(x.to(device))[0]
        if d.shape[-2:] != (hc, wc):
            d = F.interpolate(d, size=(hc, wc), mode="bilinear", align_corners=False)
        if max_depth is not None:
            d = d * max_depth
    out: NDArray[np.float32] = d[:, 0].float().cpu().numpy()
    return out


def _valid(domain: Domain, index: int) -> NDArray[np.bool_]:
    wc, hc = domain.canvas_size
    if "valid" in domain.array_names:
        return np.asarray(domain.read("valid", index)) > 0
    row = domain.row(index)
    mask = np.zeros((hc, wc), dtype=bool)
    mask[: int(row["height"]), : int(row["width"])] = True
    return mask


def predict(
    run: str | os.PathLike[str],
    store: str | os.PathLike[str],
    domain: str,
    into: str,
    *,
    checkpoint: str = "last",
    batch: int = 8,
    device: str = "cpu",
    size: tuple[int, int] | None = None,
    overwrite: bool = False,
    progress: bool = True,
    on_frames: Callable[[int], None] | None = None,
    scheduler: Any = None,
    strict_aspect: bool = False,
) -> PredictResult:
    """Write layer ``pred/<into>`` of ``domain`` from the run's checkpoint (see the module
    docstring); ``size`` ``(H, W)`` overrides the network input size (default: the run's);
    with ``strict_aspect`` (``dsttrain predict`` unless ``--force-aspect``) one whose aspect
    contradicts the domain's canvas is refused.

    ``scheduler`` (``local:N``, ``tcp://HOST:PORT`` or a ``distributed.Client``): one Dask
    task per shard; each worker process loads the checkpoint once and runs on ``device``
    (the run folder must be readable there); this process takes the lease and commits."""
    if batch < 1:
        raise UsageError(f"--batch {batch}: expected a positive number of frames")
    if scheduler is not None:  # a bad flag or a missing Dask fails before the store changes
        from dstdata.scheduler import resolve

        scheduler = resolve(scheduler)
    name = check_layer_name(into if into.startswith("pred/") else f"pred/{into}")
    dev = resolve_device(device)
    net, config, path, state = load_depth_net(run, checkpoint)
    net.to(dev)
    dom = open_store(store).domain(domain)
    wc, hc = dom.canvas_size
    if strict_aspect and size is not None:
        check_aspect((size[1], size[0]), (wc, hc), what="--size",
                     reference_what=f"the canvas of domain {domain!r}")
    net_size = size or config.size or (hc, wc)
    if net_size[0] % 32 or net_size[1] % 32:
        raise UsageError(f"network input {net_size[1]}x{net_size[0]} (WxH): both must be "
                         "multiples of 32; pass --size WxH")
    max_depth = config.max_depth if config.mode == "sup" else None
    attrs = {
        "producer": PRODUCER,
        "run": str(Path(run).resolve()),
        "checkpoint": path.name,
        "checkpoint_sha256": file_sha256(path),
        "step": int(state["step"]),
        "mode": config.mode,
        "unit": "metres" if config.mode == "sup" else "up-to-scale depth in (0, 1)",
        "size": [int(net_size[0]), int(net_size[1])],
        "resize": RESIZE_NOTE,
        "encoder": config.encoder,
        "max_depth": config.max_depth if config.mode == "sup" else None,
        "domains": list(config.domains),
    }

    def compute(rng: range) -> NDArray[np.float16]:
        return _predict_block(net, dom, rng, batch, net_size, dev, max_depth)

    bar: Any = None
    tick = on_frames
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(dom), desc=f"predict {domain} → {name}", unit="frame",
                   dynamic_ncols=True)

        def tick(n: int) -> None:
            bar.update(n)
            if on_frames is not None:
                on_frames(n)

    try:
        if scheduler is None:
            out = write_layer(dom, name, np.float16, compute, attrs=attrs,
                              overwrite=overwrite, progress=tick)
        else:
            out = _predict_on_dask(scheduler, dom, name, attrs, overwrite, tick, _PredictTask(
                str(run), checkpoint, device, dom.store.url, dom.name, name, {}, 0, batch,
                (int(net_size[0]), int(net_size[1])), max_depth))
    finally:
        if bar is not None:
            bar.close()
    return PredictResult(out, name, out.layer_info(name)["attrs"])


def _predict_block(net: DepthNet, dom: Domain, rng: range, batch: int,
                   net_size: tuple[int, int], dev: torch.device, max_depth: float | None,
                   ) -> NDArray[np.float16]:
    """The layer's frames ``rng`` ``(len(rng), Hc, Wc)`` float16, in runs of ``batch``."""
    wc, hc = dom.canvas_size
    block = np.zeros((len(rng), hc, wc), dtype=np.float16)
    for start in range(0, len(rng), batch):
        ids = list(rng)[start : start + batch]
        images = np.stack([np.asarray(dom.read("image", i)) for i in ids])
        depth = predict_images(net, images, net_size, device=dev, max_depth=max_depth)
        for j, i in enumerate(ids):
            depth[j][~_valid(dom, i)] = 0.0
        block[start : start + len(ids)] = depth.astype(np.float16)
    return block


# -- on Dask workers -----------------------------------------------------------------------
@dataclass(frozen=True)
class _PredictTask:
    """One shard of a ``--scheduler`` run (picklable)."""

    run: str
    checkpoint: str
    device: str
    url: str
    domain: str
    name: str
    plan: dict[str, Any]
    shard: int
    batch: int
    size: tuple[int, int]
    max_depth: float | None


#: per worker process: (run, checkpoint file, its mtime and size, device) → network
_NETS: dict[tuple[str, str, int, int, str], DepthNet] = {}


def _worker_net(task: _PredictTask) -> tuple[DepthNet, torch.device]:
    dev = resolve_device(task.device)
    path = resolve_checkpoint(task.run, task.checkpoint)
    st = os.stat(path)
    key = (str(Path(task.run).resolve()), str(path), st.st_mtime_ns, st.st_size, str(dev))
    if key not in _NETS:
        _NETS.clear()  # one network per worker process at a time
        net, _, _, _ = load_depth_net(task.run, task.checkpoint)
        _NETS[key] = net.to(dev)
    return _NETS[key], dev


def _predict_shard(task: _PredictTask) -> int:
    """On a worker: compute and write shard ``task.shard`` (no lease: the driver holds it);
    returns its number of frames."""
    from dstdata.store.layers import LayerWriter

    net, dev = _worker_net(task)
    dom = open_store(task.url).domain(task.domain)
    writer = LayerWriter(dom, task.name, task.plan, done=False)
    rng = writer.shard_range(task.shard)
    writer.write_shard(task.shard,
                       _predict_block(net, dom, rng, task.batch, task.size, dev, task.max_depth))
    return len(rng)


def _predict_on_dask(scheduler: Any, dom: Domain, name: str, attrs: dict[str, Any],
                     overwrite: bool, tick: Callable[[int], None] | None,
                     template: _PredictTask) -> Domain:
    from dataclasses import replace

    from dstdata.scheduler import map_tasks

    writer = dom.layer_writer(name, np.float16, attrs=attrs, overwrite=overwrite)
    tasks = [replace(template, plan=writer.plan, shard=k) for k in writer.pending_shards()]
    for _ in map_tasks(scheduler, _predict_shard, tasks, progress=tick, count=lambda n: n,
                       name=f"predict-{dom.name}"):
        pass
    return writer.commit()
