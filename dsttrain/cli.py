"""``dsttrain`` command line: a thin shell — parse, call one library function, print.

Subcommands (one small ``_cmd_*`` function each, registered in :data:`COMMANDS`; a new one adds
a parser builder and a function there):

* ``dsttrain fit-scale --pred P.npz --gt G.npz [--method pairwise|origin] [--filter 0.15|none]
  --out fit.json [--plot scatter.png]``
* ``dsttrain fit-scale STORE --domain SRC --layer pred/NAME [--split test] [...same options]
  [--max-points N]`` (see :mod:`dsttrain.store_eval`)
* ``dsttrain evaluate --pred P.npz --gt G.npz [--scale fit.json | --median-scaling]
  [--crop garg|eigen|none] [--cap 80] --out metrics.json``
* ``dsttrain evaluate STORE --domain TGT --layer pred/NAME (--scale fit.json |
  --median-scaling) [--split test] [--crop ...] [--cap 80] [--native] --out metrics.json
  [--per-frame f.csv]``; both forms write the metrics as JSON and as Markdown
  (``metrics.md`` beside), the store form naming what was scored
* ``dsttrain run CONFIG.toml --out RUN [--from STAGE] [--until STAGE]`` — the whole recipe as
  named stages, resumable (see :mod:`dsttrain.pipeline`, ``docs/pipeline.md``); exit 130 when
  a stage was interrupted
* ``dsttrain demo --out DIR [--steps N] [--overwrite]`` — the recipe on the synthetic world
  (see :mod:`dsttrain.demo`)
* ``dsttrain train STORE --domains A,B --mode self|sup --out RUN [--split S] [--steps N |
  --epochs E] [--size WxH] [--batch 4] [--lr 1e-4] [--lr-drop-epoch 15 --lr-drop 0.1]
  [--layer masks/NAME] [--encoder-weights FILE] [--pose-encoder resnet18|mobilenetv2]
  [--device cpu|cuda] [--workers N] [--seed S] [--resume]`` (see :mod:`dsttrain.train`;
  also under ``torchrun``); exit status 130 when stopped by Ctrl-C (after a checkpoint)
* ``dsttrain predict RUN STORE --domain D --into NAME [--checkpoint last|FILE] [--batch B]
  [--device cpu|cuda] [--size WxH]`` → layer ``pred/NAME`` (see :mod:`dsttrain.predict`)
* ``dsttrain train-seg STORE --domains A,B --out RUN [--size WxH] [--steps N] [--batch B]
  [--lr LR] [--device cpu|cuda] [--seed S]`` and ``dsttrain export-onnx RUN --out DIR``
  (``model.onnx`` + ``card.json`` for ``dstdata segment``; see :mod:`dsttrain.segnet`)

Without ``STORE``, the input format is an ``.npz`` with one 2-D array per image —
predicted up-to-scale depth in ``P.npz``, GT depth in metres (``0`` = no measurement) in
``G.npz`` — under the same keys in both files.  Images are taken in natural key order (digit
runs compared as numbers), so ``0000, 0001, …`` and numpy's ``arr_0 … arr_10`` both work;
images may differ in size, but each prediction must match its GT's size.

``fit.json`` holds ``G_dscale`` (the one ``evaluate --scale`` applies: the filtered fit, by
default on pixels with AbsRel_norm < 0.15 as in the paper and ``dsttrain run``; with
``--filter none`` the fit on all predictions), ``method``, and the full fits under ``all`` and
``filtered`` (null with ``--filter none``).

The grammar (docs/cli.md) is ``dstdata``'s: sizes ``WxH``, ``--layer`` the layer a command
reads, ``--into`` the layer it writes, ``--out`` a file or folder outside the store.  Errors of
this project (:class:`dstdata.errors.DstDataError`) are printed as ``TypeName: message`` on
stderr with exit status 1; a usage error (a bad argument refused by the validators of
:mod:`dstdata.cli_args`, or a :class:`~dstdata.errors.UsageError`) as one line with exit
status 2; Ctrl-C as one ``interrupted: …`` line with exit status 130.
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
    EXIT_INTERRUPTED,
    ArgParser,
    Renamed,
    add_scheduler,
    add_size,
    byte_size,
    deprecated,
    existing_file,
    factor,
    finish_parser,
    non_negative_int,
    output_dir,
    output_file,
    positive_float,
    positive_float_or_none,
    positive_int,
    run_command,
    show_progress,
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
    """The store form's positional STORE, --domain, --split and --layer (absent: the .npz
    form, --pred P.npz --gt G.npz)."""
    p.add_argument("store", nargs="?", default=None,
                   help="store path or URL (leave out for the --pred/--gt .npz form)")
    p.add_argument("--domain", default=None,
                   help=f"store form: the domain to {what} (default: none, required with "
                   "STORE)")
    p.add_argument("--split", default=None, help="store form: only frames of this split "
                   "(default: every frame)")
    p.add_argument("--layer", default=None, metavar="pred/NAME",
                   help="store form: the prediction layer to read (--pred pred/NAME, its old "
                   "spelling, still works; default: none, required with STORE)")
    p.add_argument("--pred", default=None, metavar="P.npz",
                   help=".npz form: the predictions, one 2-D array per image (default: none, "
                   "required without STORE)")
    p.add_argument("--gt", default=None, metavar="G.npz",
                   help=".npz form: GT depth (m), the same keys (default: none, required "
                   "without STORE)")


def _check_form(args: argparse.Namespace) -> bool:
    """True for the store form (``args.layer`` set: ``--layer``, or ``--pred`` in its old
    meaning); a UsageError when the arguments mix the two forms."""
    if args.store is not None:
        if args.gt is not None:
            raise UsageError("--gt is for the .npz form; with STORE the GT is the domain's "
                             "depth (give --domain and --layer pred/NAME)")
        if args.domain is None:
            raise UsageError("STORE needs --domain (the domain to read)")
        if args.layer is not None and args.pred is not None:
            raise UsageError("STORE form: give the prediction layer once, as --layer pred/NAME")
        if args.layer is None:
            if args.pred is None:
                raise UsageError("STORE needs --layer pred/NAME (the predictions to read)")
            deprecated(f"{args.prog}: --pred in the store form is now spelled --layer "
                       "(docs/cli.md); the old spelling still works")
            args.layer = args.pred
        return True
    if args.layer is not None:
        raise UsageError("--layer needs STORE (the .npz form reads --pred P.npz --gt G.npz)")
    if args.gt is None or args.pred is None:
        raise UsageError("give STORE --domain D --layer pred/NAME, or --pred P.npz --gt G.npz")
    for flag in ("domain", "split"):
        if getattr(args, flag) is not None:
            raise UsageError(f"--{flag} needs STORE (the .npz form has no domains)")
    return False


def _build_fit_scale(p: argparse.ArgumentParser) -> None:
    _add_store_args(p, "fit on (its GT where valid and > 0)")
    p.add_argument("--method", choices=["pairwise", "origin"], default="pairwise",
                   help="pairwise Theil–Sen (the paper) or median of gt/pred")
    p.add_argument("--filter", type=positive_float_or_none, default=0.15,
                   metavar="MAX_ABS_REL_NORM|none",
                   help="G_dscale is the fit on pixels with AbsRel_norm below this (the "
                   "paper's 0.15, as dsttrain run); none: the fit on every pixel")
    p.add_argument("--cap", type=positive_float, default=80.0, help="valid GT below this (m)")
    p.add_argument("--max-points", type=positive_int, default=None, metavar="N",
                   help="pooled pixels for an exact fit; more are subsampled uniformly "
                   "(default: 16000000)")
    p.add_argument("--out", required=True, type=output_file, help="fit.json to write")
    p.add_argument("--plot", default=None, type=output_file,
                   help="scatter PNG (Figure 4) to write (default: none)")


def _cmd_fit_scale_store(args: argparse.Namespace) -> int:
    from dsttrain.scale import DEFAULT_MAX_POINTS
    from dsttrain.store_eval import fit_scale_store

    result = fit_scale_store(args.store, args.domain, args.layer, split=args.split,
                             method=args.method, filter=args.filter, cap=args.cap,
                             max_points=args.max_points or DEFAULT_MAX_POINTS, plot=args.plot)
    _write_json(args.out, result.to_dict())
    fit, filtered = result.fit, result.filtered
    print(f"{args.domain} / {args.layer} ({result.frames} frames, split "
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
    how = p.add_mutually_exclusive_group()
    how.add_argument("--scale", default=None, type=existing_file, metavar="FIT_JSON",
                     help="multiply predictions by G_dscale from this fit.json (default: none; "
                     "the store form needs it or --median-scaling)")
    how.add_argument("--median-scaling", action="store_true",
                     help="scale each image by median(gt)/median(pred)")
    p.add_argument("--crop", choices=CROPS, default="none", help="evaluation crop")
    p.add_argument("--cap", type=positive_float, default=80.0,
                   help="max GT depth and prediction (m)")
    p.add_argument("--native", action="store_true",
                   help="store form, derived domain: score on the source frames' own pixels")
    p.add_argument("--per-frame", default=None, type=output_file, metavar="CSV",
                   help="store form: also write one row of metrics per frame (default: none)")
    p.add_argument("--out", required=True, type=output_file,
                   help="metrics.json to write (and the Markdown table beside it, as .md)")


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
    result = evaluate_store(args.store, args.domain, args.layer, scale_file=args.scale,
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
    md = Path(args.out).with_suffix(".md")
    md.write_text(_npz_markdown(args, m))
    _print_metrics(m)
    if m.skipped_images:
        print(f"left out (no valid GT pixel): images {list(m.skipped_images)}")
    print(f"wrote {md}")
    print(f"wrote {args.out}")
    return 0


def _npz_markdown(args: argparse.Namespace, m: Any) -> str:
    """The .npz form's metrics as the store form writes them: the Table-1 row (extended
    columns) and how it was scaled and scored."""
    from dsttrain.report import MetricsRow, metrics_table  # local: matplotlib is slow to import

    how = ("per-image median scaling" if args.median_scaling else
           f"G_dscale = {_read_scale(args.scale):.6g} from {args.scale}" if args.scale else
           "scale 1")
    table = metrics_table([MetricsRow(Path(args.gt).name, Path(args.pred).name, m)],
                          extended=True)
    return (f"{table}\n{how}; crop {m.crop}, cap {m.cap:g} m, {m.n_images_evaluated} of "
            f"{m.n_images} images, predictions {args.pred}, GT {args.gt}\n")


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
    length.add_argument("--steps", type=positive_int, default=None,
                        help="optimiser steps in all (default: --epochs)")
    length.add_argument("--epochs", type=positive_int, default=None, help="epochs (default 20)")
    add_size(p, "training size", default="the canvas", example="640x192", multiple=32,
             reference="the domains' canvas")
    p.add_argument("--batch", type=positive_int, default=4, help="samples per batch per process")
    p.add_argument("--lr", type=positive_float, default=1e-4, help="Adam learning rate")
    p.add_argument("--lr-drop-epoch", type=non_negative_int, default=15,
                   help="epoch where lr drops")
    p.add_argument("--lr-drop", type=factor, default=0.1, help="lr factor from then on")
    p.add_argument("--layer", "--motion-layer", dest="layer", default=None, action=Renamed,
                   old=("--motion-layer",), metavar="NAME",
                   help="the motion-mask array or layer to read: its non-zero pixels leave the "
                   "losses (default: none, every pixel counts)")
    p.add_argument("--encoder", choices=["mobilenetv2", "resnet18"], default="mobilenetv2",
                   help="depth encoder")
    p.add_argument("--encoder-weights", default=None, type=existing_file, metavar="FILE",
                   help="torchvision ImageNet .pth for the depth encoder (default: none, "
                   "random initialisation)")
    p.add_argument("--pose-encoder", choices=["resnet18", "mobilenetv2"], default="resnet18",
                   help="pose encoder")
    p.add_argument("--pose-weights", default=None, type=existing_file, metavar="FILE",
                   help="torchvision ImageNet .pth for the pose encoder (default: none, random "
                   "initialisation)")
    p.add_argument("--domain-weights", default=None, metavar="W1,W2",
                   help="sampling proportions per domain (default: the shuffled union)")
    p.add_argument("--max-depth", type=positive_float, default=80.0,
                   help="sup mode: metres at sigmoid 1")
    p.add_argument("--no-augment", action="store_true", help="no colour jitter / flips")
    p.add_argument("--device", default="cpu", choices=DEVICES, help="cpu or cuda")
    p.add_argument("--workers", type=non_negative_int, default=0,
                   help="DataLoader worker processes")
    p.add_argument("--seed", type=non_negative_int, default=0,
                   help="seed of the networks, the sampler and the augmentation")
    p.add_argument("--deterministic", action="store_true",
                   help="torch.use_deterministic_algorithms(True)")
    p.add_argument("--checkpoint-every", type=positive_int, default=None, metavar="N",
                   help="also checkpoint every N steps (default: each epoch and the end)")
    p.add_argument("--init", default=None, type=existing_file, metavar="CHECKPOINT",
                   help="start from this checkpoint's networks (a fine-tune; fresh Adam; "
                   "default: none)")
    p.add_argument("--cache", default=None, metavar="DIR",
                   help="read a remote store (s3://…) through this local folder (whole files; "
                   "default: none, read directly)")
    p.add_argument("--cache-max-bytes", type=byte_size, default=None, metavar="SIZE",
                   help="bound the --cache folder (e.g. 50G, 800M); least recently used files "
                   "are evicted (default: unbounded)")
    p.add_argument("--resume", action="store_true", help="continue RUN from its last.pt")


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
        size=None if args.size is None else (args.size[1], args.size[0]), batch=args.batch,
        lr=args.lr, lr_drop_epoch=args.lr_drop_epoch, lr_drop=args.lr_drop,
        motion_layer=args.layer, encoder=args.encoder,
        encoder_weights=args.encoder_weights, pose_encoder=args.pose_encoder,
        pose_weights=args.pose_weights, max_depth=args.max_depth, domain_weights=weights,
        augment=not args.no_augment, seed=args.seed, deterministic=args.deterministic,
        device=args.device, workers=args.workers, checkpoint_every=args.checkpoint_every,
        init=args.init, cache=args.cache, cache_max_bytes=args.cache_max_bytes,
    )
    result = train(config, resume=args.resume, progress=show_progress(args),
                   strict_aspect=not args.force_aspect)
    if result.checkpoint is not None:  # rank 0
        loss = result.last.get("loss")
        print(f"{'interrupted' if result.interrupted else 'finished'} at step {result.step} "
              f"(epoch {result.epoch})" + ("" if loss is None else f", loss {loss:.4f}"))
        print(f"wrote {result.checkpoint}")
    if result.interrupted:
        print(f"interrupted: {args.prog} stopped at step {result.step} after writing its "
              "checkpoint; rerun the same command with --resume to continue", file=sys.stderr)
        return EXIT_INTERRUPTED
    return 0


def _build_predict(p: argparse.ArgumentParser) -> None:
    p.add_argument("run", help="run folder written by dsttrain train")
    p.add_argument("store", help="store path or URL")
    p.add_argument("--domain", required=True, help="domain to predict")
    p.add_argument("--into", required=True, metavar="NAME",
                   help="the layer to write: pred/NAME (NAME alone means the same)")
    p.add_argument("--checkpoint", default="last", help="last, or a checkpoint file")
    p.add_argument("--batch", type=positive_int, default=8, help="frames per forward pass")
    p.add_argument("--device", default="cpu", choices=DEVICES, help="cpu or cuda")
    add_size(p, "network input size", default="the run's training size", example="640x192",
             multiple=32, reference="the domain's canvas")
    p.add_argument("--overwrite", action="store_true", help="replace an existing layer")
    add_scheduler(p)


def _cmd_predict(args: argparse.Namespace) -> int:
    from dsttrain.predict import predict  # local: torch is slow to import

    size = None if args.size is None else (args.size[1], args.size[0])  # (H, W)
    result = predict(args.run, args.store, args.domain, args.into, checkpoint=args.checkpoint,
                     batch=args.batch, device=args.device,
                     size=size, overwrite=args.overwrite, progress=show_progress(args),
                     scheduler=args.scheduler, strict_aspect=not args.force_aspect)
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
    add_size(p, "training size", default="the canvas rounded down", example="480x160",
             multiple=32, reference="the first domain's canvas")
    p.add_argument("--steps", type=positive_int, default=500, help="optimiser steps")
    p.add_argument("--batch", type=positive_int, default=4, help="frames per step")
    p.add_argument("--lr", type=positive_float, default=1e-3, help="Adam learning rate")
    p.add_argument("--device", default="cpu", choices=DEVICES, help="cpu or cuda")
    p.add_argument("--seed", type=non_negative_int, default=0,
                   help="seed of the network and the sampling")


def _cmd_train_seg(args: argparse.Namespace) -> int:
    from dsttrain.segnet import SegTrainConfig, train_seg  # local: torch is slow to import

    config = SegTrainConfig(
        store=args.store, domains=tuple(_csv_list(args.domains, "--domains")), out=args.out,
        size=None if args.size is None else (args.size[1], args.size[0]), steps=args.steps,
        batch=args.batch, lr=args.lr, device=args.device, seed=args.seed)
    res = train_seg(config, progress=show_progress(args), strict_aspect=not args.force_aspect)
    print(f"trained {res.step} steps at {res.size[1]}x{res.size[0]}, loss {res.loss:.4f}; "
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

RESUME = "rerun the same command to resume"

COMMANDS: dict[str, tuple[str, Builder, Command, tuple[str, ...], str | None]] = {
    "fit-scale": (
        "fit G_dscale (GT on predicted depth) over a split", _build_fit_scale, _cmd_fit_scale,
        ("dsttrain fit-scale store --domain kitti_on_ddad --layer pred/final --split test "
         "--out fit.json --plot scatter.png",
         "dsttrain fit-scale --pred pred.npz --gt gt.npz --filter none --out fit.json"), None),
    "evaluate": (
        "depth metrics of predictions against GT (JSON and a Markdown table)",
        _build_evaluate, _cmd_evaluate,
        ("dsttrain evaluate store --domain ddad_on_ddad --layer pred/final --scale fit.json "
         "--split test --out metrics.json",
         "dsttrain evaluate --pred pred.npz --gt gt.npz --median-scaling --crop garg "
         "--out metrics.json"), None),
    "run": ("run the recipe's stages from a config (resumable)", build_run, cmd_run,
            ("dsttrain run configs/synthetic.toml --out my-run --plan",
             "dsttrain run configs/kitti_to_ddad1.toml --out runs/k2d --until train-self"),
            RESUME),
    "demo": ("the whole recipe on a synthetic source and target, at a small size",
             build_demo, cmd_demo, ("dsttrain demo --out demo-run --overwrite",), RESUME),
    "train": ("train depth (and pose) networks on mixed store domains", _build_train,
              _cmd_train,
              ("dsttrain train store --domains kitti_on_ddad,ddad_on_ddad --mode self --out "
               "runs/self --size 960x608 --epochs 20",
               "dsttrain train store --domains kitti_on_ddad --mode sup --out runs/sup "
               "--steps 5000 --layer masks/motion --resume"), None),
    "predict": ("write a run's depth predictions into the store as layer pred/NAME",
                _build_predict, _cmd_predict,
                ("dsttrain predict runs/self store --domain ddad_on_ddad --into self",), RESUME),
    "train-seg": ("train a small semantic segmenter on domains with semantic labels",
                  _build_train_seg, _cmd_train_seg,
                  ("dsttrain train-seg store --domains vkitti2 --out runs/seg --size 480x160 "
                   "--steps 500",), None),
    "export-onnx": ("export a train-seg run as model.onnx + card.json for dstdata segment",
                    _build_export_onnx, _cmd_export_onnx,
                    ("dsttrain export-onnx runs/seg --out seg",), None),
}
"""name → (help, argument builder, handler, examples, what Ctrl-C says to do next)."""


def build_parser() -> argparse.ArgumentParser:
    """The ``dsttrain`` parser: one subparser per :data:`COMMANDS` entry, the shared options
    (``-v``/``-q``/``--no-progress``) on each (:func:`dstdata.cli_args.finish_parser`)."""
    parser = ArgParser(prog="dsttrain", description=__doc__.split("\n")[0],
                       epilog="the grammar of both commands: docs/cli.md")
    parser.add_argument("--version", action="version", version=f"dsttrain {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, (text, build, handler, examples, interrupted) in COMMANDS.items():
        p = sub.add_parser(name, help=text, description=text,
                           epilog="example" + ("s" if len(examples) > 1 else "") + ":\n"
                           + "\n".join(f"  {e}" for e in examples))
        build(p)
        p.set_defaults(handler=handler, interrupted=interrupted)
    return finish_parser(parser)


def main(argv: Sequence[str] | None = None) -> int:
    """Run one subcommand; returns the exit status (0 ok, 1 a project error, 2 a usage
    error, 130 Ctrl-C), each failure one line on stderr."""
    return run_command(build_parser(), argv)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
