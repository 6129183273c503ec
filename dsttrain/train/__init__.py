"""Training: the run's configuration (:mod:`~dsttrain.train.config`), the loop with DDP and
exact resume (:mod:`~dsttrain.train.loop`), its checkpoints (:mod:`~dsttrain.train.checkpoint`),
the Monodepth2 losses (:mod:`~dsttrain.train.losses`) and the view synthesis they use
(:mod:`~dsttrain.train.warp`)."""

from dsttrain.train.config import TrainConfig
from dsttrain.train.loop import (
    LOG_NAME,
    PLOT_NAME,
    DepthPoseModel,
    DistInfo,
    TrainResult,
    build_model,
    plot_losses,
    read_log,
    resolve_device,
    train,
)

__all__ = [
    "LOG_NAME",
    "PLOT_NAME",
    "DepthPoseModel",
    "DistInfo",
    "TrainConfig",
    "TrainResult",
    "build_model",
    "plot_losses",
    "read_log",
    "resolve_device",
    "train",
]
