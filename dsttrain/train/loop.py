"""Training the paper's networks on mixed store domains: ``dsttrain train``.

:func:`train` runs one :class:`~dsttrain.train.config.TrainConfig`:

* **Data.** One :class:`~dsttrain.data.TripletDataset` per domain (offsets −1, 0, +1;
  ``split`` filter; Monodepth2 augmentation seeded per sample and epoch), batches of
  ``batch`` drawn by :class:`~dsttrain.sampler.MixedBatchSampler` from their shuffled union
  (``ConcatDataset`` order = ``domains`` order), a ``DataLoader`` with ``workers`` processes
  (persistent, Ctrl-C ignored in them: the main process decides).  The augmented images feed
  the networks *and* the losses (the dataset returns one jittered copy, the same jitter on the
  three frames, so the photometric comparison is unaffected; Monodepth2 keeps an un-jittered
  copy for the losses).
* **Model.** ``self``: :class:`~dsttrain.nets.DepthNet` + :class:`~dsttrain.nets.PoseNet`
  trained with :func:`~dsttrain.train.losses.self_supervised_loss` (pose of ``(t−1, t)`` inverted
  and of ``(t, t+1)``, as Monodepth2, giving ``source_T_target``; full-resolution ``K``);
  ``sup``: the depth net alone with :func:`~dsttrain.train.losses.supervised_loss`
  (``max_depth · sigmoid`` against GT).  Adam, learning rate ``lr · lr_factor(epoch)``
  (``LambdaLR`` stepped at each epoch end).
* **Processes.** Launched by ``torchrun`` (``WORLD_SIZE`` > 1 in the environment) the run is
  DDP: ``gloo`` on CPU, ``nccl`` on CUDA (device ``cuda:LOCAL_RANK``); the sampler gives each
  rank its disjoint share of the global batch order; ``batch`` is per process.  Only rank 0
  writes files or shows progress; losses in the log are averaged over ranks.
* **Files** (``RUN`` = ``out``): ``config.json``; ``checkpoints/step_XXXXXX.pt`` and
  ``last.pt`` (:mod:`dsttrain.train.checkpoint`; at each epoch end in epoch mode, every
  ``checkpoint_every`` steps when set, at the end and on interruption); ``log.csv`` (one row
  per step: step, epoch, loss terms, lr, samples/s over all ranks); ``loss.png``; TensorBoard
  events under ``RUN/tb`` when ``tensorboard`` imports.
* **Interruption.** SIGINT (Ctrl-C) or SIGTERM sets a flag; the step in flight finishes, every
  rank agrees to stop at the same step, rank 0 writes a checkpoint, :func:`train` returns with
  ``interrupted=True`` (the CLI then exits 130).  A second Ctrl-C aborts at once.
* **Resume.** ``resume=True`` loads ``last.pt``: weights, Adam moments, scheduler, sampler
  position (batches consumed, not the ones the loader had prefetched), every rank's RNG
  states and the loss-noise generator; rows of ``log.csv`` after that step are dropped.  The
  continued run sees the same batches with the same augmentation as an uninterrupted one; on
  CPU with ``workers=0`` and ``deterministic=True`` the weights are bit-identical (tested).
"""

from __future__ import annotations

import csv
import logging
import math
import os
import signal
import time
import warnings
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from types import FrameType
from typing import Any

import torch
import torch.distributed as dist
from torch import Tensor, nn

from dstdata.camera import check_aspect
from dstdata.errors import UsageError
from dstdata.store import open_store
from dsttrain.data import TripletDataset
from dsttrain.nets import DepthNet, PoseNet
from dsttrain.sampler import MixedBatchSampler, mixed_dataset
from dsttrain.train.checkpoint import (
    load_checkpoint,
    resolve_checkpoint,
    rng_state,
    save_checkpoint,
    set_rng_state,
)
from dsttrain.train.config import CONFIG_NAME, TrainConfig
from dsttrain.train.losses import self_supervised_loss, supervised_loss
from dsttrain.train.warp import pose_vec_to_matrix

__all__ = [
    "LOG_NAME",
    "PLOT_NAME",
    "DepthPoseModel",
    "DistInfo",
    "TrainResult",
    "build_model",
    "resolve_device",
    "train",
]

log = logging.getLogger(__name__)

LOG_NAME = "log.csv"
PLOT_NAME = "loss.png"
_SELF_TERMS = ("loss", "photometric", "smoothness", "automask", "included")
_SUP_TERMS = ("loss",)


# ----------------------------------------------------------------------------- model


class DepthPoseModel(nn.Module):
    """The trained networks and their loss in one module (what DDP wraps).

    ``forward(batch)`` takes a collated :class:`~dsttrain.data.TripletDataset` batch
    (``image`` ``(B, 3, 3, H, W)``, ``K``/``inv_K`` ``(B, 4, 4, 4)``, ``valid``
    ``(B, 3, 1, H, W)``, ``motion`` ``(B, 1, H, W)``, ``depth`` ``(B, 1, H, W)`` in sup mode)
    and returns the loss dict: ``loss`` (to minimise) plus the logged terms.
    """

    def __init__(self, mode: str, depth: DepthNet, pose: PoseNet | None, *,
                 max_depth: float = 80.0, use_motion: bool = False,
                 noise: torch.Generator | None = None) -> None:
        super().__init__()
        if mode == "self" and pose is None:
            raise UsageError("self-supervised training needs a pose network")
        self.mode = mode
        self.depth = depth
        self.pose = pose if mode == "self" else None
        self.max_depth = max_depth
        self.use_motion = use_motion
        self.noise = noise

    def forward(self, batch: dict[str, Tensor]) -> dict[str, Tensor]:
        images = batch["image"]
        depths = self.depth(images[:, 1])
        if self.mode == "sup":
            loss = supervised_loss(depths, batch["depth"], batch["valid"][:, 1],
                                   max_depth=self.max_depth)
            return {"loss": loss}
        assert self.pose is not None
        aa, t = self.pose(images[:, 0], images[:, 1])
        before = pose_vec_to_matrix(aa, t, invert=True)  # (t-1, t) in temporal order, inverted
        aa, t = self.pose(images[:, 1], images[:, 2])
        after = pose_vec_to_matrix(aa, t, invert=False)
        return self_supervised_loss(
            depths, images, batch["K"][:, 0], batch["inv_K"][:, 0], {-1: before, 1: after},
            batch["valid"], batch["motion"] if self.use_motion else None,
            generator=self.noise,
        )


def build_model(config: TrainConfig, *, load_weights: bool = True) -> DepthPoseModel:
    """The networks of ``config`` (ImageNet files loaded when ``load_weights``)."""
    depth = DepthNet(config.encoder, config.encoder_weights if load_weights else None)
    pose = None
    if config.mode == "self":
        pose = PoseNet(config.pose_encoder, config.pose_weights if load_weights else None)
    return DepthPoseModel(config.mode, depth, pose, max_depth=config.max_depth,
                          use_motion=config.motion_layer is not None)


def model_state(model: DepthPoseModel) -> dict[str, dict[str, Tensor]]:
    """``{"depth": …, "pose": …}`` state dicts (pose only in self mode)."""
    out = {"depth": model.depth.state_dict()}
    if model.pose is not None:
        out["pose"] = model.pose.state_dict()
    return out


def load_model_state(model: DepthPoseModel, models: dict[str, Any], source: str) -> None:
    want = {"depth"} | ({"pose"} if model.pose is not None else set())
    if not want <= set(models):
        raise UsageError(f"{source}: holds networks {sorted(models)}, this run needs "
                         f"{sorted(want)}")
    model.depth.load_state_dict(models["depth"])
    if model.pose is not None:
        model.pose.load_state_dict(models["pose"])


def init_networks(model: DepthPoseModel, path: str | os.PathLike[str]) -> None:
    """Load the networks of checkpoint ``path`` into ``model`` (``TrainConfig.init``): the
    depth net always (same encoder), the pose net when both have one (a ``sup`` checkpoint
    starts a ``self`` run's depth only).  A mismatch is a :class:`UsageError` naming the
    file."""
    models = load_checkpoint(path)["models"]
    try:
        model.depth.load_state_dict(models["depth"])
        if model.pose is not None and "pose" in models:
            model.pose.load_state_dict(models["pose"])
    except (KeyError, RuntimeError) as exc:
        first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise UsageError(f"init {path}: its networks do not fit this run's ({first}); use the "
                         "same --encoder / --pose-encoder") from None


# ----------------------------------------------------------------------------- processes


@dataclass(frozen=True)
class DistInfo:
    """This process's place in a ``torchrun`` launch (rank 0 of 1 when launched plainly)."""

    rank: int = 0
    world_size: int = 1
    local_rank: int = 0

    @property
    def distributed(self) -> bool:
        return self.world_size > 1

    @property
    def main(self) -> bool:
        return self.rank == 0

    @classmethod
    def from_env(cls) -> DistInfo:
        def num(name: str, default: int) -> int:
            raw = os.environ.get(name)
            if raw is None:
                return default
            try:
                return int(raw)
            except ValueError:
                raise UsageError(f"environment {name}={raw!r}: expected an integer "
                                 "(set by torchrun)") from None

        world = num("WORLD_SIZE", 1)
        return cls(num("RANK", 0), world, num("LOCAL_RANK", 0))


def resolve_device(name: str, local_rank: int = 0) -> torch.device:
    """``cpu`` or ``cuda`` (``cuda:LOCAL_RANK`` under torchrun); a clear error without CUDA."""
    if name == "cpu":
        return torch.device("cpu")
    if name == "cuda" or name.startswith("cuda:"):
        if not torch.cuda.is_available():
            why = ("this torch build has no CUDA support" if torch.version.cuda is None
                   else "no CUDA device is visible")
            raise UsageError(f"--device {name}: CUDA is not available ({why}, torch "
                             f"{torch.__version__}); use --device cpu")
        if name == "cuda":
            return torch.device("cuda", local_rank % torch.cuda.device_count())
        return torch.device(name)
    raise UsageError(f"--device {name!r}: expected cpu or cuda")


def _reduce_mean(values: Tensor, info: DistInfo) -> Tensor:
    if info.distributed:
        dist.all_reduce(values, op=dist.ReduceOp.SUM)
        values = values / info.world_size
    return values


def _gather(obj: Any, info: DistInfo) -> list[Any]:
    if not info.distributed:
        return [obj]
    out: list[Any] = [None] * info.world_size
    dist.all_gather_object(out, obj)
    return out


class _StopFlag:
    """Set by SIGINT/SIGTERM; a second SIGINT raises :class:`KeyboardInterrupt`."""

    def __init__(self) -> None:
        self.requested = False

    def __call__(self, signum: int, frame: FrameType | None) -> None:
        if self.requested and signum == signal.SIGINT:
            raise KeyboardInterrupt
        self.requested = True
        log.info("signal %d: stopping after this step (checkpoint follows)", signum)


@contextmanager
def _stop_on_signals() -> Iterator[_StopFlag]:
    flag = _StopFlag()
    old = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    for s in old:
        signal.signal(s, flag)
    try:
        yield flag
    finally:
        for s, h in old.items():
            signal.signal(s, h)


def _scheduler_step(scheduler: torch.optim.lr_scheduler.LRScheduler) -> None:
    """``scheduler.step()``; a run resumed exactly at an epoch end steps it before this
    process's first ``optimizer.step()``, which torch would warn about needlessly."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=r"Detected call of `lr_scheduler\.step\(\)`")
        scheduler.step()


def _ignore_sigint(_worker_id: int) -> None:
    """DataLoader workers leave Ctrl-C to the training process."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


# ----------------------------------------------------------------------------- data


def build_datasets(config: TrainConfig) -> list[TripletDataset]:
    """One :class:`TripletDataset` per domain of ``config``, checked to agree in size."""
    store = open_store(config.store, cache=config.cache, cache_max_bytes=config.cache_max_bytes)
    datasets = []
    for k, name in enumerate(config.domains):
        domain = store.domain(name)
        if config.mode == "sup" and "depth" not in domain.array_names:
            raise UsageError(f"domain {name!r} stores no depth; --mode sup needs GT depth in "
                             "every domain (train it self-supervised, or drop it)")
        datasets.append(TripletDataset(
            domain, split=config.split_of(k), size=config.size, augment=config.augment,
            gt=config.mode == "sup", motion_layer=config.motion_layer, seed=config.seed,
            exclude_splits=config.exclude_splits,
        ))
    sizes = {d.name: f"{d.size[1]}x{d.size[0]}" for d in datasets}
    if len(set(sizes.values())) > 1:
        raise UsageError(f"domains have different canvas sizes (WxH) {sizes}; pass --size WxH "
                         "to train on one size")
    h, w = datasets[0].size
    if h % 32 or w % 32:
        raise UsageError(f"training size {w}x{h} (WxH, the canvas): both must be multiples of "
                         f"32 for the encoders; pass --size, e.g. {w // 32 * 32 or 32}x"
                         f"{h // 32 * 32 or 32}")
    return datasets


def _to_device(batch: dict[str, Any], device: torch.device) -> dict[str, Any]:
    return {k: v.to(device, non_blocking=True) if isinstance(v, Tensor) else v
            for k, v in batch.items()}


# ----------------------------------------------------------------------------- run files


@dataclass
class TrainResult:
    """What :func:`train` did: final ``step`` and ``epoch``, ``interrupted``, the checkpoint
    written last (rank 0; None elsewhere) and the last logged terms."""

    run: Path
    step: int
    epoch: int
    interrupted: bool
    checkpoint: Path | None
    last: dict[str, float] = field(default_factory=dict)


class _RunLog:
    """``log.csv`` (+ TensorBoard when it imports) of rank 0."""

    def __init__(self, run: Path, terms: tuple[str, ...], resume_step: int | None) -> None:
        self.path = run / LOG_NAME
        self.columns = ["step", "epoch", *terms, "lr", "samples_per_s"]
        rows: list[list[str]] = []
        if resume_step is not None and self.path.is_file():
            with open(self.path, newline="") as f:
                reader = csv.reader(f)
                header = next(reader, None)
                if header == self.columns:
                    rows = [r for r in reader if r and int(r[0]) <= resume_step]
        self._file = open(self.path, "w", newline="")  # closed in close()
        self._csv = csv.writer(self._file)
        self._csv.writerow(self.columns)
        self._csv.writerows(rows)
        self._file.flush()
        self._tb: Any = None
        try:
            from torch.utils.tensorboard import SummaryWriter
        except ImportError:
            pass
        else:
            self._tb = SummaryWriter(str(run / "tb"))

    def write(self, values: dict[str, float]) -> None:
        self._csv.writerow([_fmt(values[c]) for c in self.columns])
        self._file.flush()
        if self._tb is not None:
            for c in self.columns[2:]:
                self._tb.add_scalar(c, values[c], int(values["step"]))

    def close(self) -> None:
        self._file.close()
        if self._tb is not None:
            self._tb.close()


def _fmt(v: float) -> str:
    return str(int(v)) if float(v).is_integer() and abs(v) < 2**53 else f"{v:.7g}"


def read_log(run: str | os.PathLike[str]) -> list[dict[str, float]]:
    """The rows of ``RUN/log.csv`` as dicts of floats."""
    with open(Path(run) / LOG_NAME, newline="") as f:
        return [{k: float(v) for k, v in row.items()} for row in csv.DictReader(f)]


def plot_losses(run: str | os.PathLike[str]) -> Path:
    """Draw ``RUN/loss.png`` from ``RUN/log.csv`` (loss terms against step, log scale)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = read_log(run)
    path = Path(run) / PLOT_NAME
    fig, ax = plt.subplots(figsize=(7, 4), dpi=100)
    steps = [r["step"] for r in rows]
    for term in ("loss", "photometric"):
        if rows and term in rows[0]:
            ax.plot(steps, [r[term] for r in rows], label=term, lw=1)
    ax.set_xlabel("step")
    ax.set_ylabel("loss")
    if rows and min(r["loss"] for r in rows) > 0:
        ax.set_yscale("log")
    ax.legend()
    ax.set_title(Path(run).name)
    fig.tight_layout()
    tmp = path.with_name(f".{PLOT_NAME}.{os.getpid()}.png")
    fig.savefig(tmp)
    plt.close(fig)
    os.replace(tmp, path)
    return path


# ----------------------------------------------------------------------------- train


def _prepare_run(config: TrainConfig, resume: bool, info: DistInfo,
                 strict_aspect: bool = False) -> TrainConfig:
    run = Path(config.out)
    has_run = (run / CONFIG_NAME).is_file()
    if resume:
        if not has_run:
            raise UsageError(f"--resume: {run} holds no run ({CONFIG_NAME} missing); start it "
                             "without --resume")
        config = TrainConfig.load(run).resumed_as(config)
    elif has_run:
        raise UsageError(f"{run} already holds a run; pass --resume to continue it or choose "
                         "another --out")
    store = open_store(config.store)  # a wrong store or domain fails before RUN is written
    for name in config.domains:
        domain = store.domain(name)
        if strict_aspect and config.size is not None and not resume:  # (H, W)
            check_aspect((config.size[1], config.size[0]), domain.canvas_size, what="--size",
                         reference_what=f"the canvas of domain {name!r}")
    if info.main:
        config.save(run)
    return config


def train(config: TrainConfig, *, resume: bool = False, progress: bool = True,
          strict_aspect: bool = False) -> TrainResult:
    """Run (or continue, with ``resume``) the training ``config`` describes; see the module
    docstring.  Call it in every process of a ``torchrun`` launch.  ``strict_aspect`` (what
    ``dsttrain train`` does unless ``--force-aspect``): a ``config.size`` whose aspect
    contradicts a domain's canvas (:func:`dstdata.camera.check_aspect`) is refused before the
    run folder is written."""
    info = DistInfo.from_env()
    device = resolve_device(config.device, info.local_rank)
    if config.workers > 0 and config.deterministic:
        log.info("workers > 0: sample order and augmentation stay exact, loading is parallel")
    initialised_here = False
    if info.distributed and not dist.is_initialized():
        if device.type == "cuda":
            torch.cuda.set_device(device)
        dist.init_process_group("nccl" if device.type == "cuda" else "gloo")
        initialised_here = True
    deterministic = torch.are_deterministic_algorithms_enabled()
    try:
        return _train(config, resume=resume, progress=progress, info=info, device=device,
                      strict_aspect=strict_aspect)
    finally:
        torch.use_deterministic_algorithms(deterministic)
        if initialised_here:
            dist.destroy_process_group()


def _train(config: TrainConfig, *, resume: bool, progress: bool, info: DistInfo,
           device: torch.device, strict_aspect: bool = False) -> TrainResult:
    if info.distributed:
        # every rank must see the run folder rank 0 checked and wrote
        state: list[Any] = [config, None]
        if info.main:
            try:
                state = [_prepare_run(config, resume, info, strict_aspect), None]
            except Exception as exc:
                state = [None, exc]
        dist.broadcast_object_list(state, src=0)
        if state[1] is not None:
            raise state[1]
        config = state[0]
    else:
        config = _prepare_run(config, resume, info, strict_aspect)
    run = Path(config.out)
    if config.deterministic:
        torch.use_deterministic_algorithms(True)

    datasets = build_datasets(config)
    sampler = MixedBatchSampler(datasets, config.batch, weights=config.domain_weights,
                                seed=config.seed, rank=info.rank, world_size=info.world_size,
                                drop_last=True)
    steps_per_epoch = len(sampler)
    if steps_per_epoch == 0:
        raise UsageError(
            f"{sum(len(d) for d in datasets)} samples in {list(config.domains)} make no full "
            f"batch of {config.batch} per process × {info.world_size} processes; lower --batch"
        )
    total = config.total_steps(steps_per_epoch)
    loader = torch.utils.data.DataLoader(
        mixed_dataset(datasets), batch_sampler=sampler, num_workers=config.workers,
        pin_memory=device.type == "cuda", worker_init_fn=_ignore_sigint,
        persistent_workers=config.workers > 0,
        generator=torch.Generator().manual_seed(config.seed),  # keeps the global RNG untouched
    )

    torch.manual_seed(config.seed)  # same initial weights on every rank (DDP also broadcasts)
    model = build_model(config).to(device)
    noise = torch.Generator(device=device)
    noise.manual_seed(config.seed * 1000 + info.rank)
    model.noise = noise
    optimizer = torch.optim.Adam([p for p in model.parameters() if p.requires_grad],
                                 lr=config.lr)
    scheduler = torch.optim.lr_scheduler.LambdaLR(optimizer, config.lr_factor)
    torch.manual_seed(config.seed + 1 + info.rank)

    step, epoch, consumed = 0, 0, 0
    if resume:
        path = resolve_checkpoint(run, "last")
        ckpt = load_checkpoint(path)
        load_model_state(model, ckpt["models"], str(path))
        optimizer.load_state_dict(ckpt["optimizer"])
        scheduler.load_state_dict(ckpt["scheduler"])
        sampler.load_state_dict(ckpt["sampler"])
        if len(ckpt["rng"]) != info.world_size:
            raise UsageError(f"{path}: saved by {len(ckpt['rng'])} processes, resumed with "
                             f"{info.world_size}; resume with the same process count")
        set_rng_state(ckpt["rng"][info.rank])
        noise.set_state(ckpt["noise_rng"][info.rank])
        step, epoch, consumed = int(ckpt["step"]), int(ckpt["epoch"]), int(ckpt["consumed"])
        if info.main:
            log.info("resumed %s at step %d (epoch %d, batch %d)", run, step, epoch, consumed)
    else:
        sampler.set_epoch(0)
        if config.init is not None:
            init_networks(model, config.init)
            if info.main:
                log.info("%s starts from the networks of %s", run, config.init)

    net: nn.Module = model
    if info.distributed:
        net = nn.parallel.DistributedDataParallel(
            model, device_ids=[device.index] if device.type == "cuda" else None)

    terms = _SELF_TERMS if config.mode == "self" else _SUP_TERMS
    runlog = _RunLog(run, terms, step if resume else None) if info.main else None
    bar: Any = None
    if info.main and progress:
        from tqdm import tqdm

        bar = tqdm(total=total, initial=step, desc=f"train {run.name}", unit="step",
                   dynamic_ncols=True)

    def checkpoint() -> Path | None:
        states = _gather(rng_state(), info)
        noises = _gather(noise.get_state(), info)
        if not info.main:
            return None
        return save_checkpoint(run, {
            "step": step, "epoch": epoch, "consumed": consumed,
            "models": model_state(model), "optimizer": optimizer.state_dict(),
            "scheduler": scheduler.state_dict(), "sampler": sampler.state_dict(consumed),
            "rng": states, "noise_rng": noises, "config": config.to_dict(),
            "world_size": info.world_size,
        })

    last_ckpt: Path | None = None
    saved_at = step if resume else -1
    last: dict[str, float] = {}
    interrupted = False
    rate = math.nan
    model.train()
    try:
        with _stop_on_signals() as stop:
            t_prev = time.perf_counter()
            while step < total and not interrupted:
                sampler.set_epoch(epoch)
                for batch in loader:
                    out = net(_to_device(batch, device))
                    optimizer.zero_grad(set_to_none=True)
                    out["loss"].backward()
                    optimizer.step()
                    step += 1
                    consumed += 1
                    logged = torch.stack([out[t].detach().float() for t in terms]
                                         + [torch.tensor(float(stop.requested), device=device)])
                    logged = _reduce_mean(logged.to(device), info).cpu()
                    now = time.perf_counter()
                    rate = config.batch * info.world_size / max(now - t_prev, 1e-9)
                    t_prev = now
                    values = dict(zip(terms, logged[:-1].tolist(), strict=True))
                    last = {"step": step, "epoch": epoch, **values,
                            "lr": optimizer.param_groups[0]["lr"], "samples_per_s": rate}
                    if runlog is not None:
                        runlog.write(last)
                    if bar is not None:
                        bar.update(1)
                        bar.set_postfix(loss=f"{values['loss']:.4f}", samples_s=f"{rate:.2f}",
                                        epoch=epoch)
                    interrupted = bool(logged[-1] > 0)  # any rank asked to stop
                    if interrupted or step >= total:
                        break
                    if config.checkpoint_every and step % config.checkpoint_every == 0:
                        last_ckpt = checkpoint() or last_ckpt
                        saved_at = step
                else:  # the epoch ran out
                    epoch += 1
                    consumed = 0
                    _scheduler_step(scheduler)
                    sampler.set_epoch(epoch)
                    if config.steps is None and step < total:
                        last_ckpt = checkpoint() or last_ckpt
                        saved_at = step
            if saved_at != step or last_ckpt is None:
                last_ckpt = checkpoint() or last_ckpt
    finally:
        if bar is not None:
            bar.close()
        if runlog is not None:
            runlog.close()
    if runlog is not None and last:
        plot_losses(run)
    if info.main:
        what = "interrupted" if interrupted else "finished"
        log.info("%s at step %d of %d; checkpoint %s", what, step, total, last_ckpt)
    return TrainResult(run, step, epoch, interrupted, last_ckpt if info.main else None, last)

