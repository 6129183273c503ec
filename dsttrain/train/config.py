"""The frozen configuration of one training run, written as ``RUN/config.json``.

:class:`TrainConfig` holds every choice that shapes the trained weights (data, schedule, nets,
seed); how the run is executed (``device``, ``workers``) is recorded too but may change on
``--resume``, as may the length (``steps`` / ``epochs``, which may only grow).  Everything else
must equal the saved configuration, so a resumed run is the run that was started.

Schedule: Adam at ``lr`` for epochs ``[0, lr_drop_epoch)``, then ``lr · lr_drop`` (the paper's
and Monodepth2's 15 epochs at 1e-4 then 5 at 1e-5; Monodepth2's code drops one epoch early,
this does not).  The length is ``steps`` optimiser steps when given, else ``epochs`` epochs of
the mixed sampler (default 20).

``init`` names a checkpoint file whose networks start the run (a fine-tune: Adam, schedule and
step count start afresh); the depth net must match, the pose net is taken when both have one.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import asdict, dataclass, fields, replace
from pathlib import Path
from typing import Any, Literal

from dstdata.errors import InvalidValueError, MissingFileError, UsageError

__all__ = ["CONFIG_NAME", "DEFAULT_EPOCHS", "Mode", "TrainConfig", "parse_size"]

CONFIG_NAME = "config.json"
DEFAULT_EPOCHS = 20
Mode = Literal["self", "sup"]

_ENCODERS = ("mobilenetv2", "resnet18")
#: Fields that may differ between the saved config and a ``--resume`` request.
_RESUMABLE = ("steps", "epochs", "device", "workers", "checkpoint_every", "cache",
              "cache_max_bytes")


#: Fields naming files or folders: a resume compares them resolved (the same store spelled
#: relative or absolute, through a symlink, or with a trailing slash, is the same store).
_PATHS = ("store", "out", "encoder_weights", "pose_weights", "init", "cache")


def _same_path(a: object, b: object) -> bool:
    """True when ``a`` and ``b`` name the same local file or folder (URLs: the same text
    without a trailing slash)."""
    if not isinstance(a, str) or not isinstance(b, str):
        return a == b
    if "://" in a or "://" in b:
        return a.rstrip("/") == b.rstrip("/")
    return os.path.realpath(a) == os.path.realpath(b)


def parse_size(text: str) -> tuple[int, int]:
    """``"192x640"`` → ``(192, 640)`` (height, width); both positive multiples of 32.  The
    Python API's ``(H, W)`` order, for scripts; the commands take ``WxH``
    (:func:`dstdata.cli_args.size_wxh32`, docs/cli.md)."""
    parts = text.lower().replace("×", "x").split("x")
    try:
        h, w = (int(p) for p in parts)
    except ValueError:
        raise UsageError(
            f"--size {text!r}: expected HxW in pixels, e.g. 192x640"
        ) from None
    _check_size((h, w))
    return h, w


def _check_size(size: tuple[int, int]) -> None:
    h, w = size
    if h <= 0 or w <= 0 or h % 32 or w % 32:
        raise UsageError(
            f"size {w}x{h} (WxH): both must be positive multiples of 32 (the encoders "
            "downsample 32×), e.g. 640x192"
        )


@dataclass(frozen=True)
class TrainConfig:
    """One training run.  ``size`` is ``(H, W)`` (None: each domain's canvas, which must
    then be the same for all domains); ``batch`` is per process; ``domain_weights`` gives
    the mixed sampler proportions (None: the shuffled union, as in the paper)."""

    store: str
    domains: tuple[str, ...]
    mode: Mode
    out: str
    split: str | None = None
    steps: int | None = None
    epochs: int | None = None
    size: tuple[int, int] | None = None
    batch: int = 4
    lr: float = 1e-4
    lr_drop_epoch: int = 15
    lr_drop: float = 0.1
    motion_layer: str | None = None
    encoder: str = "mobilenetv2"
    encoder_weights: str | None = None
    pose_encoder: str = "resnet18"
    pose_weights: str | None = None
    max_depth: float = 80.0
    domain_weights: tuple[float, ...] | None = None
    augment: bool = True
    seed: int = 0
    deterministic: bool = False
    device: str = "cpu"
    workers: int = 0
    checkpoint_every: int | None = None
    init: str | None = None
    #: the split of each domain to train on (in ``domains`` order; overrides ``split``)
    domain_splits: tuple[str | None, ...] | None = None
    #: frames of these splits are never part of a sample, as target or as neighbour (a
    #: test set stays unseen even where it follows a training frame in time)
    exclude_splits: tuple[str, ...] = ()
    #: remote stores: read through this local folder, at most ``cache_max_bytes`` (LRU)
    cache: str | None = None
    cache_max_bytes: int | None = None

    def __post_init__(self) -> None:
        def bad(field: str, value: object, expected: str) -> InvalidValueError:
            return InvalidValueError(f"train config: {field} = {value!r}; expected {expected}")

        if not self.domains:
            raise bad("domains", self.domains, "at least one domain name (--domains A,B)")
        if len(set(self.domains)) != len(self.domains):
            raise bad("domains", self.domains, "each domain once")
        if self.mode not in ("self", "sup"):
            raise bad("mode", self.mode, "'self' or 'sup'")
        if self.steps is not None and self.epochs is not None:
            raise UsageError("give --steps or --epochs, not both")
        for name in ("steps", "epochs", "checkpoint_every"):
            value = getattr(self, name)
            if value is not None and (not isinstance(value, int) or value <= 0):
                raise bad(name, value, "a positive integer")
        if self.size is not None:
            _check_size(self.size)
        if self.batch <= 0:
            raise bad("batch", self.batch, "a positive integer (per process)")
        for name in ("lr", "max_depth"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise bad(name, value, "a finite positive number")
        if not (math.isfinite(self.lr_drop) and 0 < self.lr_drop <= 1):
            raise bad("lr_drop", self.lr_drop, "a factor in (0, 1]")
        if self.lr_drop_epoch < 0:
            raise bad("lr_drop_epoch", self.lr_drop_epoch, "an epoch number >= 0")
        if self.encoder not in _ENCODERS:
            raise bad("encoder", self.encoder, f"one of {_ENCODERS}")
        if self.pose_encoder not in _ENCODERS:
            raise bad("pose_encoder", self.pose_encoder, f"one of {_ENCODERS}")
        if self.domain_weights is not None and (
            len(self.domain_weights) != len(self.domains)
            or not all(math.isfinite(w) and w >= 0 for w in self.domain_weights)
            or not sum(self.domain_weights) > 0
        ):
            raise bad("domain_weights", self.domain_weights,
                      f"{len(self.domains)} non-negative numbers, not all 0 (one per domain)")
        if self.domain_splits is not None and len(self.domain_splits) != len(self.domains):
            raise bad("domain_splits", self.domain_splits,
                      f"{len(self.domains)} split names, one per domain")
        if self.workers < 0:
            raise bad("workers", self.workers, "0 (load in the main process) or more")
        if self.cache_max_bytes is not None and (
                not isinstance(self.cache_max_bytes, int) or self.cache_max_bytes < 1):
            raise bad("cache_max_bytes", self.cache_max_bytes, "a positive number of bytes")
        if self.cache_max_bytes is not None and self.cache is None:
            raise UsageError("--cache-max-bytes bounds a read cache: give --cache DIR too")
        if self.device not in ("cpu", "cuda") and not self.device.startswith("cuda:"):
            raise bad("device", self.device, "'cpu' or 'cuda'")

    # -- derived -----------------------------------------------------------------------
    def split_of(self, k: int) -> str | None:
        """The split domain ``k`` trains on (``domain_splits[k]``, else ``split``)."""
        return self.split if self.domain_splits is None else self.domain_splits[k]

    def lr_factor(self, epoch: int) -> float:
        """The learning-rate multiplier in ``epoch`` (0-based)."""
        return 1.0 if epoch < self.lr_drop_epoch else self.lr_drop

    def total_steps(self, steps_per_epoch: int) -> int:
        """Optimiser steps the run makes in all (per process)."""
        if self.steps is not None:
            return self.steps
        return (self.epochs or DEFAULT_EPOCHS) * steps_per_epoch

    # -- JSON --------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        for key in ("domains", "size", "domain_weights", "domain_splits", "exclude_splits"):
            if d[key] is not None:
                d[key] = list(d[key])
        return d

    @classmethod
    def from_dict(cls, data: dict[str, Any], *, source: str = "config") -> TrainConfig:
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise InvalidValueError(
                f"{source}: unknown train config fields {unknown}; known: {sorted(known)}"
            )
        d = dict(data)
        for key in ("domains", "size", "domain_weights", "domain_splits", "exclude_splits"):
            if d.get(key) is not None:
                d[key] = tuple(d[key])
        try:
            return cls(**d)
        except TypeError as exc:
            raise InvalidValueError(f"{source}: {exc}") from None

    def save(self, run: str | os.PathLike[str]) -> Path:
        """Write ``RUN/config.json`` atomically; returns its path."""
        path = Path(run) / CONFIG_NAME
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".{CONFIG_NAME}.{os.getpid()}.tmp")
        tmp.write_text(json.dumps(self.to_dict(), indent=2, sort_keys=True) + "\n")
        os.replace(tmp, path)
        return path

    @classmethod
    def load(cls, run: str | os.PathLike[str]) -> TrainConfig:
        path = Path(run) / CONFIG_NAME
        if not path.is_file():
            raise MissingFileError(
                f"{path}: no such file; {run} is not a training run (dsttrain train --out RUN "
                "writes it)"
            )
        try:
            data = json.loads(path.read_text())
        except json.JSONDecodeError as exc:
            raise InvalidValueError(f"{path}: not JSON ({exc})") from None
        if not isinstance(data, dict):
            raise InvalidValueError(f"{path}: expected a JSON object, got {type(data).__name__}")
        return cls.from_dict(data, source=str(path))

    # -- resuming ----------------------------------------------------------------------
    def resumed_as(self, request: TrainConfig) -> TrainConfig:
        """The config a ``--resume`` with ``request`` continues: this one with the request's
        length, device and workers.  Any other difference, or a shorter length, is a
        :class:`UsageError` naming the fields."""
        mine, theirs = self.to_dict(), request.to_dict()
        differ = [k for k in mine if k not in _RESUMABLE and mine[k] != theirs[k]
                  and not (k in _PATHS and _same_path(mine[k], theirs[k]))]
        if differ:
            pairs = ", ".join(f"{k}: run has {mine[k]!r}, asked {theirs[k]!r}" for k in differ)
            raise UsageError(
                f"--resume of {self.out}: the request differs from its {CONFIG_NAME} in "
                f"{pairs}; only --steps/--epochs (raised), --device and --workers may change"
            )
        if (request.steps is None) != (self.steps is None) and (
            request.steps is not None or request.epochs is not None
        ):
            raise UsageError(
                f"--resume of {self.out}: the run counts its length in "
                f"{'steps' if self.steps is not None else 'epochs'}; raise that one"
            )
        steps = request.steps if request.steps is not None else self.steps
        epochs = request.epochs if request.epochs is not None else self.epochs
        if self.steps is not None and steps is not None and steps < self.steps:
            raise UsageError(f"--resume may raise --steps, not lower it ({self.steps} → {steps})")
        if (self.epochs or DEFAULT_EPOCHS) > (epochs or DEFAULT_EPOCHS) and self.steps is None:
            raise UsageError(
                f"--resume may raise --epochs, not lower it ({self.epochs or DEFAULT_EPOCHS} → "
                f"{epochs})"
            )
        return replace(self, steps=steps, epochs=epochs, device=request.device,
                       workers=request.workers, checkpoint_every=request.checkpoint_every,
                       cache=request.cache, cache_max_bytes=request.cache_max_bytes)
