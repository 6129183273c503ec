"""``dsttrain`` command line: a thin shell — parse, call one library function, print.

Subcommands (one small ``_cmd_*`` function each, registered in :data:`COMMANDS`; a new one adds
a parser builder and a function there):

* ``dsttrain fit-scale --pred P.npz --gt G.npz [--method pairwise|origin] [--filter 0.15]
  --out fit.json [--plot scatter.png]``
* ``dsttrain fit-scale STORE --domain SRC --pred pred/NAME [--split test] [...same options]
  [--max-points N]`` (see :mod:`dsttrain.store_eval`)
* ``dsttrain evaluate --pred P.npz --gt G.npz [--scale fit.json | --median-scaling]
  [--crop garg|eigen|none] [--cap 80] --out metrics.json``
* ``dsttrain evaluate STORE --domain TGT --pred pred/NAME (--scale fit.json | --median-scaling)
  [--split test] [--crop ...] [--cap 80] [--native] --out metrics.json [--per-frame f.csv]``
  → the Table-1 row as JSON (naming what was scored) and as Markdown (``metrics.md`` beside)
* ``dsttrain run CONFIG.toml --out RUN [--from STAGE] [--until STAGE]`` — the whole recipe as
  named stages, resumable (see :mod:`dsttrain.pipeline`, ``docs/pipeline.md``); exit 130 when
  a stage was interrupted
* ``dsttrain demo --out DIR [--steps N] [--overwrite]`` — the recipe on the synthetic world
  (see :mod:`dsttrain.demo`)
* ``dsttrain train STORE --domains A,B --mode self|sup --out RUN [--split S] [--steps N |
  --epochs E] [--size HxW] [--batch 4] [--lr 1e-4] [--lr-drop-epoch 15 --lr-drop 0.1]
  [--motion-layer NAME] [--encoder-weights FILE] [--pose-encoder resnet18|mobilenetv2]
  [--device cpu|cuda] [--workers N] [--seed S] [--resume]`` (see :mod:`dsttrain.train`;
  also under ``torchrun``); exit status 130 when stopped by Ctrl-C (after a checkpoint)
* ``dsttrain predict RUN STORE --domain D --into NAME [--checkpoint last|FILE] [--batch B]
  [--device cpu|cuda] [--size HxW]`` → layer ``pred/NAME`` (see :mod:`dsttrain.predict`)
* ``dsttrain train-seg STORE --domains A,B --out RUN [--size HxW] [--steps N] [--batch B]
  [--lr LR] [--device cpu|cuda] [--seed S]`` and ``dsttrain export-onnx RUN --out DIR``
  (``model.onnx`` + ``card.json`` for ``dstdata segment``; see :mod:`dsttrain.segnet`)

Without ``STORE``, the input format is an ``.npz`` with one 2-D array per image —
predicted up-to-scale depth in ``P.npz``, GT depth in metres (``0`` = no measurement) in
``G.npz`` — under the same keys in both files.  Images are taken in natural key order (digit
runs compared as numbers), so ``0000, 0001, …`` and numpy's ``arr_0 … arr_10`` both work;
images may differ in size, but each prediction must match its GT's size.

``fit.json`` holds ``G_dscale`` (the one ``evaluate --scale`` applies: the filtered fit when
``--filter`` was given, else the fit on all predictions), ``method``, and the full fits under
``all`` and ``filtered`` (null without ``--filter``).

Errors of this project (:class:`dstdata.errors.DstDataError`) are printed as
``TypeName: message`` on stderr with exit status 1; a bad argument (refused by the validators
of :mod:`dstdata.cli_args`) as one ``UsageError: …`` line with exit status 2.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from dstdata.cli_args import (
    DEVICES,
    ArgParser,
    add_scheduler,
    byte_size,
    existing_file,
    factor,
    non_negative_int,
    output_dir,
    output_file,
    positive_float,
    positive_int,
    size_hxw32,
)
from dstdata.errors import DstDataError, InvalidValueError, MissingFileError, UsageError
from dsttrain._version import __version__
from dsttrain.metrics import CROPS, evaluate_depth
from dsttrain.pipeline.cli import build_demo, build_run, cmd_demo, cmd_run
from dsttrain.scale import fit_scale

__all__ = ["COMMANDS", "NpzImages", "build_parser", "main"]


def _natural_key(name: str) -> list[Any]:
    return [int(part) if part.isdigit() else part for part in re.split(r"(\d+)", name)]


class NpzImages(Sequence[NDArray[Any]]):
    """The per-image arrays of one ``.npz`` file, in natural key order, read lazily."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        if not self.path.is_file():
            raise MissingFileError(f"{self.path}: no such file (expected an .npz of per-image "
                                   "depth arrays)")
        try:
            self._npz = np.load(self.path, allow_pickle=False)
        except (OSError, ValueError) as exc:
            raise UsageError(f"{self.path}: not a readable .npz file ({exc})") from exc
        self.keys = sorted(self._npz.files, key=_natural_key)

    def __len__(self) -> int:
        return len(self.keys)

    def __getitem__(self, index: int) -> NDArray[Any]:  # type: ignore[override]
        return np.asarray(self._npz[self.keys[index]])

    def __iter__(self) -> Iterator[NDArray[Any]]:
        return (self[i] for i in range(len(self)))

    def close(self) -> None:
        self._npz.close()


@contextmanager
def _pair(pred_path: str, gt_path: str) -> Iterator[tuple[NpzImages, NpzImages]]:
    """Both files, checked to hold the same keys; closed on exit."""
    pred = NpzImages(pred_path)
    try:
        gt = NpzImages(gt_path)
    except DstDataError:
        pred.close()
        raise
    try:
        _check_pair(pred, gt)
        yield pred, gt
    finally:
        pred.close()
        gt.close()


def _check_pair(pred: NpzImages, gt: NpzImages) -> None:
    if pred.keys != gt.keys:
        only_p = sorted(set(pred.keys) - set(gt.keys))[:5]
        only_g = sorted(set(gt.keys) - set(pred.keys))[:5]
        raise UsageError(f"{pred.path} and {gt.path} must hold the same image keys; only in "
                         f"pred: {only_p}, only in gt: {only_g}")
    if not pred.keys:
        raise UsageError(f"{pred.path} holds no image")


def _write_json(path: str, data: dict[str, Any]) -> None:
    Path(path).write_text(json.dumps(data, indent=2, allow_nan=False) + "\n")


def _add_store_args(p: argparse.ArgumentParser, what: str) -> None:
    """The store form's positional STORE, --domain and --split (absent: the .npz form)."""
    p.add_argument("store", nargs="?", default=None,
                   help="store path or URL (leave out for the --pred/--gt .npz form)")
    p.add_argument("--domain", default=None, help=f"store form: the domain to {what}")
    p.add_argument("--split", default=None, help="store form: only frames of this split "
                   "(default: every frame)")


def _check_form(args: argparse.Namespace) -> bool:
    """True for the store form; a UsageError when the arguments mix the two forms."""
    if args.store is not None:
        if args.gt is not None:
            raise UsageError("--gt is for the .npz form; with STORE the GT is the domain's "
                             "depth (give --domain and --pred pred/NAME)")
        if args.domain is None:
            raise UsageError("STORE needs --domain (the domain to read)")
        return True
    if args.gt is None:
        raise UsageError("give STORE --domain D --pred pred/NAME, or --pred P.npz --gt G.npz")
    for flag in ("domain", "split"):
        if getattr(args, flag) is not None:
            raise UsageError(f"--{flag} needs STORE (the .npz form has no domains)")
    return False


def _build_fit_scale(p: argparse.ArgumentParser) -> None:
    _add_store_args(p, "fit on (its GT where valid and > 0)")
    p.add_argument("--pred", required=True,
                   help="npz of predicted up-to-scale depth, or the store form's layer pred/NAME")
    p.add_argument("--gt", default=None, help="npz of GT depth (m), same keys (.npz form)")
    p.add_argument("--method", choices=["pairwise", "origin"], default="pairwise",
                   help="pairwise Theil–Sen (the paper) or median of gt/pred")
    p.add_argument("--filter", type=positive_float, default=None, metavar="MAX_ABS_REL_NORM",
                   help="also fit on pixels with AbsRel_norm below this (paper: 0.15)")
    p.add_argument("--cap", type=positive_float, default=80.0, help="valid GT below this (m)")
    p.add_argument("--max-points", type=positive_int, default=None, metavar="N",
                   help="pooled pixels for an exact fit; more are subsampled uniformly")
    p.add_argument("--out", required=True, type=output_file, help="fit.json to write")
    p.add_argument("--plot", default=None, type=output_file,
                   help="scatter PNG (Figure 4) to write")


def _cmd_fit_scale_store(args: argparse.Namespace) -> int:
    from dsttrain.scale import DEFAULT_MAX_POINTS
    from dsttrain.store_eval import fit_scale_store

    result = fit_scale_store(args.store, args.domain, args.pred, split=args.split,
                             method=args.method, filter=args.filter, cap=args.cap,
                             max_points=args.max_points or DEFAULT_MAX_POINTS, plot=args.plot)
    _write_json(args.out, result.to_dict())
    fit, filtered = result.fit, result.filtered
    print(f"{args.domain} / {args.pred} ({result.frames} frames, split "
          f"{args.split or 'all'}): G_dscale = {fit.G_dscale:.6g} ({args.method}, "
          f"{fit.n_points} pixels, Pearson {fit.pearson:.3f}); I_dscale = "
          f"{fit.I_dscale_mean:.4g} ± {fit.I_dscale_std:.3g}")
    if filtered is not None:
        print(f"AbsRel_norm < {args.filter:g}: G_dscale = {filtered.G_dscale:.6g}, "
              f"{100 * filtered.remaining_fraction:.1f} % of pixels kept, Pearson "
              f"{filtered.pearson:.3f}")
    if args.plot:
        print(f"wrote {args.plot}")
    print(f"wrote {args.out}")
    return 0


def _cmd_fit_scale(args: argparse.Namespace) -> int:
    if args.max_points is not None and args.max_points < 2:
        raise UsageError(f"--max-points must be at least 2, got {args.max_points}")
    if _check_form(args):
        return _cmd_fit_scale_store(args)
    if args.filter is not None and not args.filter > 0:
        raise UsageError(f"--filter must be positive, got {args.filter}")
    limit = {} if args.max_points is None else {"max_points": args.max_points}
    with _pair(args.pred, args.gt) as (pred, gt):
        fit = fit_scale(pred, gt, method=args.method, cap=args.cap, **limit)
        filtered = None
        if args.filter is not None:
            filtered = fit_scale(pred, gt, method=args.method, cap=args.cap,
                                 max_abs_rel_norm=args.filter, **limit)
        if args.plot:
            from dsttrain.report import plot_scale_fit  # local: matplotlib is slow to import

            plot_scale_fit(pred, gt, fit, args.plot, filtered=filtered)
    chosen = filtered or fit
    _write_json(args.out, {"G_dscale": chosen.G_dscale, "method": args.method,
                           "all": fit.to_dict(),
                           "filtered": None if filtered is None else filtered.to_dict()})
    print(f"G_dscale = {fit.G_dscale:.6g} ({args.method}, {fit.n_points} pixels, "
          f"{fit.n_images} images, Pearson {fit.pearson:.3f}); I_dscale = "
          f"{fit.I_dscale_mean:.4g} ± {fit.I_dscale_std:.3g}")
    if filtered is not None:
        print(f"AbsRel_norm < {args.filter:g}: G_dscale = {filtered.G_dscale:.6g}, "
              f"{100 * filtered.remaining_fraction:.1f} % of pixels kept, Pearson "
              f"{filtered.pearson:.3f}")
    if args.plot:
        print(f"wrote {args.plot}")
    print(f"wrote {args.out}")
    return 0


def _build_evaluate(p: argparse.ArgumentParser) -> None:
    _add_store_args(p, "score")
    p.add_argument("--pred", required=True,
                   help="npz of predicted depth, or the store form's layer pred/NAME")
    p.add_argument("--gt", default=None, help="npz of GT depth (m), same keys (.npz form)")
    how = p.add_mutually_exclusive_group()
    how.add_argument("--scale", default=None, type=existing_file, metavar="FIT_JSON",
                     help="multiply predictions by G_dscale from this fit.json")
    how.add_argument("--median-scaling", action="store_true",
                     help="scale each image by median(gt)/median(pred)")
    p.add_argument("--crop", choices=CROPS, default="none", help="evaluation crop")
    p.add_argument("--cap", type=positive_float, default=80.0,
                   help="max GT depth and prediction (m)")
    p.add_argument("--native", action="store_true",
                   help="store form, derived domain: score on the source frames' own pixels")
    p.add_argument("--per-frame", default=None, type=output_file, metavar="CSV",
                   help="store form: also write one row of metrics per frame")
    p.add_argument("--out", required=True, type=output_file, help="metrics.json to write")


def _read_scale(path: str) -> float:
    try:
        data = json.loads(Path(path).read_text())
    except FileNotFoundError as exc:
        raise MissingFileError(f"{path}: no such scale file (write one with fit-scale)") from exc
    except json.JSONDecodeError as exc:
        raise UsageError(f"{path}: not JSON ({exc})") from exc
    scale = data.get("G_dscale") if isinstance(data, dict) else None
    if not isinstance(scale, int | float):
        raise InvalidValueError(f"{path}: no numeric 'G_dscale' (got {scale!r})")
    return float(scale)


def _print_metrics(m: Any) -> None:
    print(f"AbsRel {m.abs_rel:.4f}  SqRel {m.sq_rel:.4f}  RMSE {m.rmse:.3f}  RMSE_log "
          f"{m.rmse_log:.4f}  δ1 {m.delta1:.3f}  δ2 {m.delta2:.3f}  δ3 {m.delta3:.3f}")
    print(f"AbsRel_norm {m.abs_rel_norm:.4f}  scale_ratio {m.scale_ratio:.3f} ± "
          f"{m.scale_ratio_std:.3f}  ({m.n_images_evaluated} of {m.n_images} images, "
          f"{m.n_pixels} pixels)")


def _cmd_evaluate_store(args: argparse.Namespace) -> int:
    from dsttrain.store_eval import evaluate_store

    if args.scale is None and not args.median_scaling:
        raise UsageError("STORE form: give --scale FIT_JSON or --median-scaling")
    result = evaluate_store(args.store, args.domain, args.pred, scale_file=args.scale,
                            median_scaling=args.median_scaling, split=args.split,
                            crop=args.crop, cap=args.cap, native=args.native,
                            per_frame=args.per_frame)
    _write_json(args.out, result.to_dict())
    md = Path(args.out).with_suffix(".md")
    md.write_text(result.markdown())
    _print_metrics(result.metrics)
    print(result.markdown(), end="")
    for path in (args.per_frame, str(md), args.out):
        if path:
            print(f"wrote {path}")
    return 0


def _cmd_evaluate(args: argparse.Namespace) -> int:
    if _check_form(args):
        return _cmd_evaluate_store(args)
    for flag in ("native", "per_frame"):
        if getattr(args, flag):
            raise UsageError(f"--{flag.replace('_', '-')} needs STORE (the store form)")
    scale = 1.0 if args.scale is None else _read_scale(args.scale)
    with _pair(args.pred, args.gt) as (pred, gt):
        m = evaluate_depth(pred, gt, scale=scale, median_scaling=args.median_scaling,
                           crop=args.crop, cap=args.cap)
    _write_json(args.out, m.to_dict())
    _print_metrics(m)
    if m.skipped_images:
        print(f"left out (no valid GT pixel): images {list(m.skipped_images)}")
    print(f"wrote {args.out}")
    return 0


def _build_train(p: argparse.ArgumentParser) -> None:
    p.add_argument("store", help="store path or URL")
    p.add_argument("--domains", required=True, help="comma-separated domains to mix, e.g. A,B")
    p.add_argument("--mode", choices=["self", "sup"], required=True,
                   help="self-supervised (depth + pose) or supervised (depth on GT)")
    p.add_argument("--out", required=True, type=output_dir, metavar="RUN",
                   help="run folder to write")
    p.add_argument("--split", default=None, help="keep target frames of this split (default: "
                   "every frame with both neighbours)")
    length = p.add_mutually_exclusive_group()
    length.add_argument("--steps", type=positive_int, default=None, help="optimiser steps in all")
    length.add_argument("--epochs", type=positive_int, default=None, help="epochs (default 20)")
    p.add_argument("--size", default=None, type=size_hxw32, metavar="HxW",
                   help="training size, multiples of 32 (default: the canvas)")
    p.add_argument("--batch", type=positive_int, default=4, help="samples per batch per process")
    p.add_argument("--lr", type=positive_float, default=1e-4, help="Adam learning rate")
    p.add_argument("--lr-drop-epoch", type=non_negative_int, default=15,
                   help="epoch where lr drops")
    p.add_argument("--lr-drop", type=factor, default=0.1, help="lr factor from then on")
    p.add_argument("--motion-layer", default=None, metavar="NAME",
                   help="array or layer whose non-zero pixels leave the losses")
    p.add_argument("--encoder", choices=["mobilenetv2", "resnet18"], default="mobilenetv2",
                   help="depth encoder")
    p.add_argument("--encoder-weights", default=None, type=existing_file, metavar="FILE",
                   help="torchvision ImageNet .pth for the depth encoder")
    p.add_argument("--pose-encoder", choices=["resnet18", "mobilenetv2"], default="resnet18")
    p.add_argument("--pose-weights", default=None, type=existing_file, metavar="FILE",
                   help="torchvision ImageNet .pth for the pose encoder")
    p.add_argument("--domain-weights", default=None, metavar="W1,W2",
                   help="sampling proportions per domain (default: the shuffled union)")
    p.add_argument("--max-depth", type=positive_float, default=80.0,
                   help="sup mode: metres at sigmoid 1")
    p.add_argument("--no-augment", action="store_true", help="no colour jitter / flips")
    p.add_argument("--device", default="cpu", choices=DEVICES, help="cpu or cuda")
    p.add_argument("--workers", type=non_negative_int, default=0,
                   help="DataLoader worker processes")
    p.add_argument("--seed", type=non_negative_int, default=0)
    p.add_argument("--deterministic", action="store_true",
                   help="torch.use_deterministic_algorithms(True)")
    p.add_argument("--checkpoint-every", type=positive_int, default=None, metavar="N",
                   help="also checkpoint every N steps")
    p.add_argument("--init", default=None, type=existing_file, metavar="CHECKPOINT",
                   help="start from this checkpoint's networks (a fine-tune; fresh Adam)")
    p.add_argument("--cache", default=None, metavar="DIR",
                   help="read a remote store (s3://…) through this local folder (whole files)")
    p.add_argument("--cache-max-bytes", type=byte_size, default=None, metavar="SIZE",
                   help="bound the --cache folder (e.g. 50G, 800M); least recently used files "
                   "are evicted (default: unbounded)")
    p.add_argument("--resume", action="store_true", help="continue RUN from its last.pt")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def _csv_list(text: str, flag: str) -> list[str]:
    items = [t.strip() for t in text.split(",")]
    if not all(items):
        raise UsageError(f"{flag} {text!r}: expected comma-separated names without blanks")
    return items


def _cmd_train(args: argparse.Namespace) -> int:
    from dsttrain.train import train
    from dsttrain.train.config import TrainConfig  # local: torch is slow to import

    weights = None
    if args.domain_weights is not None:
        try:
            weights = tuple(float(w) for w in _csv_list(args.domain_weights, "--domain-weights"))
        except ValueError:
            raise UsageError(f"--domain-weights {args.domain_weights!r}: expected numbers, "
                             "e.g. 1,1") from None
    config = TrainConfig(
        store=args.store, domains=tuple(_csv_list(args.domains, "--domains")), mode=args.mode,
        out=args.out, split=args.split, steps=args.steps, epochs=args.epochs,
        size=args.size, batch=args.batch,
        lr=args.lr, lr_drop_epoch=args.lr_drop_epoch, lr_drop=args.lr_drop,
        motion_layer=args.motion_layer, encoder=args.encoder,
        encoder_weights=args.encoder_weights, pose_encoder=args.pose_encoder,
        pose_weights=args.pose_weights, max_depth=args.max_depth, domain_weights=weights,
        augment=not args.no_augment, seed=args.seed, deterministic=args.deterministic,
        device=args.device, workers=args.workers, checkpoint_every=args.checkpoint_every,
        init=args.init, cache=args.cache, cache_max_bytes=args.cache_max_bytes,
    )
    result = train(config, resume=args.resume, progress=not args.no_progress)
    if result.checkpoint is not None:  # rank 0
        loss = result.last.get("loss")
        print(f"{'interrupted' if result.interrupted else 'finished'} at step {result.step} "
              f"(epoch {result.epoch})" + ("" if loss is None else f", loss {loss:.4f}"))
        print(f"wrote {result.checkpoint}")
    return 130 if result.interrupted else 0


def _build_predict(p: argparse.ArgumentParser) -> None:
    p.add_argument("run", help="run folder written by dsttrain train")
    p.add_argument("store", help="store path or URL")
    p.add_argument("--domain", required=True, help="domain to predict")
    p.add_argument("--into", required=True, metavar="NAME", help="writes layer pred/NAME")
    p.add_argument("--checkpoint", default="last", help="last, or a checkpoint file")
    p.add_argument("--batch", type=positive_int, default=8, help="frames per forward pass")
    p.add_argument("--device", default="cpu", choices=DEVICES, help="cpu or cuda")
    p.add_argument("--size", default=None, type=size_hxw32, metavar="HxW",
                   help="network input size (default: the run's training size)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing layer")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_scheduler(p)


def _cmd_predict(args: argparse.Namespace) -> int:
    from dsttrain.predict import predict  # local: torch is slow to import

    result = predict(args.run, args.store, args.domain, args.into, checkpoint=args.checkpoint,
                     batch=args.batch, device=args.device,
                     size=args.size, overwrite=args.overwrite, progress=not args.no_progress,
                     scheduler=args.scheduler)
    a = result.attrs
    print(f"wrote layer {result.name} of {args.domain} ({len(result.domain)} frames, "
          f"{a['unit']}, checkpoint {a['checkpoint']} step {a['step']})")
    return 0


def _build_train_seg(p: argparse.ArgumentParser) -> None:
    p.add_argument("store", help="store path or URL")
    p.add_argument("--domains", required=True, help="comma-separated domains with a semantic "
                   "array, e.g. A,B")
    p.add_argument("--out", required=True, type=output_dir, metavar="RUN",
                   help="run folder to write")
    p.add_argument("--size", default=None, type=size_hxw32, metavar="HxW",
                   help="training size, multiples of 32 (default: the canvas rounded down)")
    p.add_argument("--steps", type=positive_int, default=500, help="optimiser steps (default 500)")
    p.add_argument("--batch", type=positive_int, default=4, help="frames per step")
    p.add_argument("--lr", type=positive_float, default=1e-3, help="Adam learning rate")
    p.add_argument("--device", default="cpu", choices=DEVICES, help="cpu or cuda")
    p.add_argument("--seed", type=non_negative_int, default=0)
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def _cmd_train_seg(args: argparse.Namespace) -> int:
    from dsttrain.segnet import SegTrainConfig, train_seg  # local: torch is slow to import

    config = SegTrainConfig(
        store=args.store, domains=tuple(_csv_list(args.domains, "--domains")), out=args.out,
        size=args.size, steps=args.steps,
        batch=args.batch, lr=args.lr, device=args.device, seed=args.seed)
    res = train_seg(config, progress=not args.no_progress)
    print(f"trained {res.step} steps at {res.size[0]}x{res.size[1]}, loss {res.loss:.4f}; "
          f"wrote {res.checkpoint}")
    return 0


def _build_export_onnx(p: argparse.ArgumentParser) -> None:
    p.add_argument("run", help="run folder written by dsttrain train-seg")
    p.add_argument("--out", required=True, type=output_dir, metavar="DIR",
                   help="writes model.onnx + card.json")


def _cmd_export_onnx(args: argparse.Namespace) -> int:
    from dsttrain.segnet import export_onnx

    card = export_onnx(args.run, args.out)
    print(f"wrote {card.parent / 'model.onnx'} and {card} (dstdata segment --model {card})")
    return 0


Builder = Callable[[argparse.ArgumentParser], None]
Command = Callable[[argparse.Namespace], int]

COMMANDS: dict[str, tuple[str, Builder, Command]] = {
    "fit-scale": ("fit G_dscale (GT on predicted depth) over a split", _build_fit_scale,
                  _cmd_fit_scale),
    "evaluate": ("depth metrics of predictions against GT", _build_evaluate, _cmd_evaluate),
    "run": ("run the recipe's stages from a config (resumable)", build_run, cmd_run),
    "demo": ("the whole recipe on a synthetic source and target, at a small size",
             build_demo, cmd_demo),
    "train": ("train depth (and pose) networks on mixed store domains", _build_train,
              _cmd_train),
    "predict": ("write a run's depth predictions into the store as layer pred/NAME",
                _build_predict, _cmd_predict),
    "train-seg": ("train a small semantic segmenter on domains with semantic labels",
                  _build_train_seg, _cmd_train_seg),
    "export-onnx": ("export a train-seg run as model.onnx + card.json for dstdata segment",
                    _build_export_onnx, _cmd_export_onnx),
}
"""name → (help, argument builder, handler)."""


def build_parser() -> argparse.ArgumentParser:
    """The ``dsttrain`` parser: one subparser per :data:`COMMANDS` entry."""
    parser = ArgParser(prog="dsttrain", description=__doc__.split("\n")[0])
    parser.add_argument("--version", action="version", version=f"dsttrain {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)
    for name, (text, build, handler) in COMMANDS.items():
        p = sub.add_parser(name, help=text, description=text)
        build(p)
        p.set_defaults(handler=handler)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run one subcommand; returns the exit status (1 on a project error)."""
    args = build_parser().parse_args(argv)
    try:
        status: int = args.handler(args)
    except DstDataError as exc:
        print(f"{type(exc).__name__}: {exc}", file=sys.stderr)
        return 1
    return status


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
