"""The recipe's stages, one plain function each (``fn(ctx) -> outputs``), and their graph.

Names in the store (``tag`` = ``[run] tag``, default the run folder's name):

* derived domains ``<source>_on_<target>`` (``_naive-crop``/``_naive-resize`` appended for
  the ablations) and ``<target>_on_<target>`` (the target resized onto its own canvas), unless
  ``[adjust] source_out``/``target_out`` name them;
* layers ``pred/<tag>.self``, ``pred/<tag>.sup``, ``pred/<tag>.final`` (the masked run),
  ``masks/<tag>.motion`` on both derived domains, and ``seg/semantic``/``seg/instance``;
* with ``[run] tables`` (:data:`TABLE_STAGES`): ``pred/<tag>.target-sup`` and
  ``pred/<tag>.target-self`` on the adjusted target, ``pred/<tag>.source-self`` on the native
  source, ``pred/<tag>.source-self-fov`` on the adjusted source.

Every stage takes its frames from the roles (``[splits]``, resolved to split labels by
:mod:`dsttrain.pipeline.plan` before the run starts): trainings from each domain's train split
(its test split is left out of every sample), fits and scores from the test splits.

Stage → what it calls: ``adjust`` :func:`dstdata.adjust.adjust_domain`; ``train-*``
:func:`dsttrain.train.train` (the run folder is ``RUN/<stage>``; a resumed stage continues from its
``checkpoints/last.pt``);
``predict-*`` :func:`dsttrain.predict.predict`; ``segment``
:func:`dstdata.segment.run.segment_domain` (``from_labels`` where the domain has ``semantic``,
else the configured cards); ``masks`` :func:`dstdata.motion.motion_masks`; ``fit-scale`` /
``evaluate`` :mod:`dsttrain.store_eval`; ``evaluate-target`` / ``fit-networks`` the same on
the tables' networks; ``tables`` :mod:`dsttrain.pipeline.tables`; ``report``
:mod:`dsttrain.pipeline.report`.
"""

from __future__ import annotations

import math
import re
import shutil
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from dstdata.errors import InvalidValueError, StoreExistsError, UsageError
from dstdata.store import Domain, open_store
from dsttrain.pipeline.config import PipelineConfig
from dsttrain.pipeline.runner import Stage, StageContext, StageInterrupted, write_json

__all__ = ["ALL_STAGES", "NETWORKS", "STAGES", "STAGE_NAMES", "TABLE_STAGES", "Names",
           "Network", "names", "stages_for"]


class Names:
    """The store names a run writes (see the module docstring)."""

    def __init__(self, config: PipelineConfig, run: Path) -> None:
        r, a = config.run, config.adjust
        self.tag = r.tag or run.resolve().name
        if not re.fullmatch(r"[A-Za-z0-9][A-Za-z0-9_.-]*", self.tag):
            raise UsageError(f"[run] tag = {self.tag!r} (default: the RUN folder's name): layer "
                             "names need letters, digits, '_', '.', '-'; set [run] tag")
        suffix = "" if a.method == "fov" else f"_{a.method}"
        self.source = r.source
        self.target = r.target
        self.source_adj = a.source_out or f"{r.source}_on_{r.target}{suffix}"
        self.target_adj = a.target_out or f"{r.target}_on_{r.target}"
        self.pred_self = f"pred/{self.tag}.self"
        self.pred_sup = f"pred/{self.tag}.sup"
        self.pred_final = f"pred/{self.tag}.final"
        self.motion = f"masks/{self.tag}.motion"

    @property
    def domains(self) -> tuple[str, str]:
        return self.source_adj, self.target_adj

    def pred(self, network: str) -> str:
        """The layer of a :data:`NETWORKS` entry (``self``, ``final``, ``target-sup`` …)."""
        return f"pred/{self.tag}.{network}"


@dataclass(frozen=True)
class Network:
    """A trained network of the run: its ``name`` (the layer is ``pred/<tag>.<name>``), the
    training stage, its prediction stage, its mode, and the domains it predicts on (keys of
    :meth:`Network.domains`: ``source``, ``source_adj``, ``target_adj``)."""

    name: str
    train: str
    predict: str
    mode: str
    on: tuple[str, ...]

    def domains(self, n: Names) -> list[tuple[str, str]]:
        """``(domain, role)`` pairs it predicts on; role ``source`` or ``target``."""
        where = {"source": (n.source, "source"), "source_adj": (n.source_adj, "source"),
                 "target_adj": (n.target_adj, "target")}
        return [where[k] for k in self.on]


NETWORKS: tuple[Network, ...] = (
    Network("self", "train-self", "predict-self", "self", ("source_adj", "target_adj")),
    Network("sup", "train-sup", "predict-sup", "sup", ("source_adj", "target_adj")),
    Network("final", "train-self-masked", "predict", "self", ("source_adj", "target_adj")),
    Network("target-sup", "train-target-sup", "predict-target-sup", "sup", ("target_adj",)),
    Network("target-self", "train-target-self", "predict-target-self", "self", ("target_adj",)),
    Network("source-self", "train-source-self", "predict-source-self", "self", ("source",)),
    Network("source-self-fov", "train-source-self-fov", "predict-source-self-fov", "self",
            ("source_adj",)),
)
"""Every network a run can train (the method's three and the tables' four)."""


def names(ctx: StageContext) -> Names:
    return Names(ctx.config, ctx.run)


def _bar(ctx: StageContext, total: int, desc: str) -> Any:
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit="frame", dynamic_ncols=True,
                disable=not ctx.config.run.progress)


def _layer_fingerprints(domain: Domain, layers: list[str]) -> dict[str, str]:
    return {name: str(domain.layer_info(name)["sidecar_sha256"]) for name in layers}


def _file_sha(path: Path) -> str:
    from dsttrain.train.checkpoint import file_sha256

    return file_sha256(path)


def _retry_overwrite(call: Callable[[bool], Any]) -> Any:
    """``call(False)``; if the store holds other content under that name, ``call(True)``."""
    try:
        return call(False)
    except StoreExistsError:
        return call(True)


# ----------------------------------------------------------------------------- adjust


def adjust(ctx: StageContext) -> dict[str, Any]:
    """Source and target onto the target's canvas (every split; the split column is kept)."""
    from dstdata.adjust import adjust_domain, canvas_from_domain

    cfg: PipelineConfig = ctx.config
    n = names(ctx)
    store = open_store(cfg.run.store)
    target = store.domain(n.target)
    store.domain(n.source)  # DomainNotFoundError naming the store's domains
    w, h = cfg.adjust.canvas or target.canvas_size
    canvas = canvas_from_domain(target, w, h)
    out: dict[str, Any] = {"canvas": canvas.to_dict(), "method": cfg.adjust.method}
    for src, dst, method in ((n.source, n.source_adj, cfg.adjust.method),
                             (n.target, n.target_adj, "fov")):
        bar = _bar(ctx, len(store.domain(src)), f"adjust {src}")
        with bar:
            def call(ow: bool, src: str = src, dst: str = dst, method: str = method,
                     bar: Any = bar) -> Any:
                return adjust_domain(store, src, dst, canvas, method=method, target=n.target,
                                     workers=cfg.adjust.workers, overwrite=ow,
                                     progress=bar.update)

            res = _retry_overwrite(call)
        store.reload()
        out[dst] = {"frames": res.frames, "table_sha256": store.domain(dst).entry["table_sha256"]}
    return out


# ----------------------------------------------------------------------------- training


def _train(ctx: StageContext, mode: str, domains: tuple[str, ...], length: Any,
           motion_layer: str | None = None, *, roles: tuple[str, ...] | None = None,
           size: tuple[int, int] | None = None) -> dict[str, Any]:
    """``roles``: ``source``/``target`` of each domain (default: source, target, in order):
    each trains on its role's train split, its test split left out of every sample."""
    from dsttrain.train import plot_losses, train
    from dsttrain.train.checkpoint import resolve_checkpoint
    from dsttrain.train.config import TrainConfig

    cfg: PipelineConfig = ctx.config
    t = cfg.train
    folder = ctx.folder
    last = folder / "checkpoints" / "last.pt"
    resume = ctx.resume and last.is_file()
    if not resume and folder.exists():
        shutil.rmtree(folder)  # another configuration's run, or one killed before a checkpoint
    sp = cfg.splits
    roles = roles or ("source", "target")[: len(domains)]
    config = TrainConfig(
        store=cfg.run.store, domains=domains, mode=mode,  # type: ignore[arg-type]
        out=str(folder), steps=length.steps, epochs=length.epochs,
        domain_splits=tuple(getattr(sp, f"{r}_train") for r in roles),
        exclude_splits=tuple(sorted({getattr(sp, f"{r}_test") for r in roles} - {None})),
        size=size or t.size, batch=t.batch, lr=t.lr, lr_drop_epoch=t.lr_drop_epoch,
        lr_drop=t.lr_drop,
        motion_layer=motion_layer, encoder=t.encoder, encoder_weights=t.encoder_weights,
        pose_encoder=t.pose_encoder, pose_weights=t.pose_weights, max_depth=t.max_depth,
        augment=t.augment, seed=cfg.run.seed, deterministic=t.deterministic,
        device=cfg.run.device, workers=t.workers, checkpoint_every=t.checkpoint_every,
        init=None if length.init is None else str(resolve_checkpoint(ctx.run / length.init)),
    )
    resumed_from = None
    if resume:
        from dsttrain.train.checkpoint import load_checkpoint

        resumed_from = int(load_checkpoint(last)["step"])
        ctx.log(f"[{ctx.name}] resuming training from step {resumed_from}")
    result = train(config, resume=resume, progress=cfg.run.progress)
    if result.interrupted:
        raise StageInterrupted(f"stage {ctx.name!r} stopped at step {result.step} after a "
                               "checkpoint; run again to resume it")
    plot_losses(folder)
    path = resolve_checkpoint(folder, "last")
    return {"run": str(folder), "step": result.step, "checkpoint_sha256": _file_sha(path),
            "resumed_from": resumed_from, "loss": result.last.get("loss"),
            "init": None if config.init is None else {
                "checkpoint": config.init, "sha256": _file_sha(Path(config.init))}}


def train_self(ctx: StageContext) -> dict[str, Any]:
    """Self-supervised depth + pose on mixed batches of the adjusted source and target."""
    return _train(ctx, "self", names(ctx).domains, ctx.config.train_self)


def train_sup(ctx: StageContext) -> dict[str, Any]:
    """Supervised depth on the adjusted source's GT."""
    return _train(ctx, "sup", (names(ctx).source_adj,), ctx.config.train_sup)


def train_self_masked(ctx: StageContext) -> dict[str, Any]:
    """Self-supervised again, with the local-motion masks left out of the losses."""
    n = names(ctx)
    return _train(ctx, "self", n.domains, ctx.config.train_self_masked, motion_layer=n.motion)


def train_target_sup(ctx: StageContext) -> dict[str, Any]:
    """Table 1's Full-sup.: supervised on the target's own train split (the upper bound)."""
    return _train(ctx, "sup", (names(ctx).target_adj,), ctx.config.train_target_sup,
                  roles=("target",))


def train_target_self(ctx: StageContext) -> dict[str, Any]:
    """Table 1's Self-sup. (and Target-to-Target DST), Tables 2 and 3: self-supervised on
    the target alone."""
    return _train(ctx, "self", (names(ctx).target_adj,), ctx.config.train_target_self,
                  roles=("target",))


def native_size(train_size: tuple[int, int], canvas: tuple[int, int]) -> tuple[int, int]:
    """``(H, W)`` for a network on a native domain of canvas ``(W, H)``: the training width,
    the domain's aspect, the height rounded to a multiple of 32 (at least 64: the encoders'
    deepest features need two rows).

    >>> native_size((320, 1024), (1242, 375)), native_size((64, 96), (416, 128))
    ((320, 1024), (64, 96))
    >>> native_size((608, 960), (1242, 375))
    (288, 960)
    """
    w = train_size[1]
    h = max(64, round(w * canvas[1] / canvas[0] / 32.0) * 32)
    return h, w


def train_source_self(ctx: StageContext) -> dict[str, Any]:
    """Tables 2 and 3 (separate trainings): self-supervised on the native source alone, at
    the training width and the source's own aspect (:func:`native_size`)."""
    cfg: PipelineConfig = ctx.config
    n = names(ctx)
    source = open_store(cfg.run.store).domain(n.source)
    base = cfg.train.size or tuple(reversed(open_store(cfg.run.store).domain(
        n.target_adj).canvas_size))
    size = native_size((int(base[0]), int(base[1])), source.canvas_size)
    return _train(ctx, "self", (n.source,), cfg.train_source_self, roles=("source",),
                  size=size)


def train_source_self_fov(ctx: StageContext) -> dict[str, Any]:
    """Table 3 (separate trainings, S → FOV T): self-supervised on the adjusted source
    alone."""
    return _train(ctx, "self", (names(ctx).source_adj,), ctx.config.train_source_self_fov,
                  roles=("source",))


# ----------------------------------------------------------------------------- predict


def _predict(ctx: StageContext, train_stage: str, layer: str,
             domains: tuple[str, ...] | None = None) -> dict[str, Any]:
    from dsttrain.predict import predict

    cfg: PipelineConfig = ctx.config
    run = ctx.deps[train_stage]["run"]
    out: dict[str, Any] = {}
    for dom in domains or names(ctx).domains:
        def call(ow: bool, dom: str = dom) -> Any:
            return predict(run, cfg.run.store, dom, layer, batch=cfg.predict.batch,
                           device=cfg.run.device, overwrite=ow, progress=cfg.run.progress)

        res = _retry_overwrite(call)
        out[dom] = _layer_fingerprints(res.domain, [layer])
    return out


def predict_self(ctx: StageContext) -> dict[str, Any]:
    return _predict(ctx, "train-self", names(ctx).pred_self)


def predict_sup(ctx: StageContext) -> dict[str, Any]:
    return _predict(ctx, "train-sup", names(ctx).pred_sup)


def predict_final(ctx: StageContext) -> dict[str, Any]:
    return _predict(ctx, "train-self-masked", names(ctx).pred_final)


def _predict_network(name: str) -> Callable[[StageContext], dict[str, Any]]:
    net = next(x for x in NETWORKS if x.name == name)

    def fn(ctx: StageContext) -> dict[str, Any]:
        n = names(ctx)
        return _predict(ctx, net.train, n.pred(net.name),
                        tuple(d for d, _ in net.domains(n)))

    fn.__name__ = fn.__qualname__ = f"predict_{name.replace('-', '_')}"
    fn.__doc__ = f"Layer ``pred/<tag>.{name}`` from ``{net.train}`` on {', '.join(net.on)}."
    return fn


# ----------------------------------------------------------------------------- segment, masks


def segment(ctx: StageContext) -> dict[str, Any]:
    """``seg/semantic`` + ``seg/instance``: a domain's own labels where it has them (and
    ``[segment] labels`` is true), else the configured ONNX cards."""
    from dstdata.segment.run import segment_domain

    cfg: PipelineConfig = ctx.config
    sc = cfg.segment
    store = open_store(cfg.run.store)
    out: dict[str, Any] = {}
    for name in names(ctx).domains:
        dom = store.domain(name)
        labels = sc.labels and "semantic" in dom.array_names
        if not labels and sc.model is None:
            raise UsageError(f"domain {name!r} has no semantic labels (arrays "
                             f"{list(dom.array_names)}) and [segment] names no model card; set "
                             "[segment] model = \"CARD.json\" (docs/segmentation.md)")
        bar = _bar(ctx, len(dom), f"segment {name}")
        with bar:
            def call(ow: bool, dom: Domain = dom, labels: bool = labels, bar: Any = bar) -> Any:
                return segment_domain(
                    dom, model=None if labels else sc.model, from_labels=labels,
                    instance_model=None if labels else sc.instance_model,
                    instances=None if labels else sc.instances, batch=sc.batch,
                    device=cfg.run.device, workers=sc.workers, overwrite=ow,
                    progress=bar.update)

            res = _retry_overwrite(call)
        fresh = res.domain
        out[name] = {"source": "labels" if labels else "model",
                     **_layer_fingerprints(fresh, [x for x in ("seg/semantic", "seg/instance")
                                                   if x in fresh.layers])}
    return out


def masks(ctx: StageContext) -> dict[str, Any]:
    """``masks/<tag>.motion`` on both domains from the self and sup predictions."""
    from dstdata.motion import MaskParams, motion_masks

    cfg: PipelineConfig = ctx.config
    m = cfg.masks
    params = MaskParams(C=m.C, R=m.R, criterion=m.criterion, min_road_px=m.min_road_px,
                        min_vehicle_px=m.min_vehicle_px, dilate=m.dilate)
    n = names(ctx)
    store = open_store(cfg.run.store)
    out: dict[str, Any] = {}
    for name in n.domains:
        dom = store.domain(name)
        bar = _bar(ctx, len(dom), f"masks {name}")
        with bar:
            def call(ow: bool, dom: Domain = dom, bar: Any = bar) -> Any:
                return motion_masks(dom, unsup=n.pred_self, sup=n.pred_sup, params=params,
                                    out=n.motion, overwrite=ow, progress=bar.update)

            res = _retry_overwrite(call)
        rep = res.report or {}
        out[name] = {**_layer_fingerprints(res.domain, [n.motion]),
                     "summary": {k: v for k, v in rep.items()
                                 if isinstance(v, int | float) and not isinstance(v, bool)}}
    return out


# ----------------------------------------------------------------------------- scale, metrics


def _fit(ctx: StageContext, store: Any, domain: str, layer: str, split: str | None,
         plot: Path | None = None) -> Any:
    """``fit_scale_store`` of ``layer`` on ``domain``'s ``split`` with ``[fit_scale]``'s
    method, filter, cap and point budget (every fit of the run is made the same way)."""
    from dsttrain.store_eval import fit_scale_store

    f = ctx.config.fit_scale
    method: Any = f.method
    return fit_scale_store(store, domain, layer, split=split, method=method, filter=f.filter,
                           cap=f.cap, max_points=f.max_points, plot=plot)


def _check_scale(g: float, what: str, method: str) -> None:
    if not (math.isfinite(g) and g > 0):
        raise InvalidValueError(
            f"{what}: G_dscale = {g} ({method}); the predictions carry no depth signal on this "
            "split (all about equal): train longer, or fit with [fit_scale] method = 'origin'")


def fit_scale(ctx: StageContext) -> dict[str, Any]:
    """G_dscale on the adjusted source's split → ``RUN/fit-scale/fit.json`` + scatter."""

    cfg: PipelineConfig = ctx.config
    f = cfg.fit_scale
    n = names(ctx)
    res = _fit(ctx, cfg.run.store, n.source_adj, n.pred_final, cfg.splits.source_test,
               plot=ctx.folder / "scatter.png")
    path = ctx.folder / "fit.json"
    write_json(path, res.to_dict())
    _check_scale(res.G_dscale, f"{n.source_adj} / {n.pred_final}", f.method)
    return {"fit": str(path), "sha256": _file_sha(path), "G_dscale": res.G_dscale,
            "scatter": str(ctx.folder / "scatter.png")}


def evaluate(ctx: StageContext) -> dict[str, Any]:
    """The target's split with the transferred G, median-scaled, and with its own oracle G
    (when it has GT); the source's split with G too (``[evaluate] source``)."""

    cfg: PipelineConfig = ctx.config
    e, f = cfg.evaluate, cfg.fit_scale
    n = names(ctx)
    store = open_store(cfg.run.store)
    fit = ctx.deps["fit-scale"]["fit"]
    results: dict[str, Any] = {}

    def score(key: str, domain: str, role: str, **how: Any) -> None:
        results[key] = _score(ctx, store, key, domain, n.pred_final, role, **how)

    score("transfer", n.target_adj, "target", scale_file=fit)
    score("median", n.target_adj, "target", median_scaling=True)
    target = store.domain(n.target_adj)
    if e.oracle and "depth" in target.array_names:
        oracle = _fit(ctx, store, n.target_adj, n.pred_final, cfg.splits.target_test)
        opath = ctx.folder / "oracle_fit.json"
        write_json(opath, oracle.to_dict())
        _check_scale(oracle.G_dscale, f"{n.target_adj} / {n.pred_final} (oracle)", f.method)
        score("oracle", n.target_adj, "target", scale_file=opath)
    if e.source:
        score("source", n.source_adj, "source", scale_file=fit)
    summary = ctx.folder / "metrics.json"
    write_json(summary, results)
    return {"metrics": str(summary), "sha256": _file_sha(summary), "rows": results}


def _score(ctx: StageContext, store: Any, key: str, domain: str, layer: str, role: str,
           **how: Any) -> dict[str, Any]:
    """Score ``layer`` of ``domain`` on ``role``'s test split as ``[evaluate]`` says (crop,
    cap; ``native``: on the native frames, for the adjusted target) → ``<key>.json`` /
    ``.md`` / ``.csv`` in the stage folder; returns the row (with the file and what was
    scored)."""
    from dsttrain.store_eval import evaluate_store

    cfg: PipelineConfig = ctx.config
    e = cfg.evaluate
    native = e.native and role == "target"
    path = ctx.folder / f"{key}.json"
    crop: Any = e.crop or "none"
    r = evaluate_store(store, domain, layer, per_frame=ctx.folder / f"{key}.csv",
                       split=getattr(cfg.splits, f"{role}_test"), crop=crop, cap=e.cap,
                       native=native, **how)
    write_json(path, r.to_dict())
    path.with_suffix(".md").write_text(r.markdown())
    return {"file": str(path), "domain": domain, "layer": layer, "split": r.split,
            "native_domain": r.native_domain, "frames": r.frames, "crop": r.metrics.crop,
            **r.row()}


# ----------------------------------------------------------------------------- the tables


def evaluate_target(ctx: StageContext) -> dict[str, Any]:
    """Table 1's last three columns on the target's test split: Full-sup. (``target-sup``,
    metres as predicted), Self-sup. (``target-self``, median-scaled: its AbsRel_norm) and
    Target-to-Target DST (``target-self`` times a G fitted on the target's **train** split)."""

    cfg: PipelineConfig = ctx.config
    f = cfg.fit_scale
    n = names(ctx)
    store = open_store(cfg.run.store)
    sup, own = n.pred("target-sup"), n.pred("target-self")
    rows = {"full_sup": _score(ctx, store, "full_sup", n.target_adj, sup, "target", scale=1.0),
            "self_sup": _score(ctx, store, "self_sup", n.target_adj, own, "target",
                               median_scaling=True)}
    fit = _fit(ctx, store, n.target_adj, own, cfg.splits.target_train,
               plot=ctx.folder / "t2t_scatter.png")
    path = ctx.folder / "t2t_fit.json"
    write_json(path, fit.to_dict())
    _check_scale(fit.G_dscale, f"{n.target_adj} / {own} (target train split)", f.method)
    rows["t2t"] = _score(ctx, store, "t2t", n.target_adj, own, "target", scale_file=path)
    rows["t2t"]["fit"] = {"file": str(path), "domain": n.target_adj,
                          "split": cfg.splits.target_train, "layer": own,
                          "frames": fit.frames, "scatter": str(ctx.folder / "t2t_scatter.png")}
    summary = ctx.folder / "metrics.json"
    write_json(summary, rows)
    return {"metrics": str(summary), "sha256": _file_sha(summary), "rows": rows}


#: the networks whose fits Figure 4 shows (the paper's: separate single-domain trainings)
FIGURE4_NETWORKS = ("target-self", "source-self", "source-self-fov")


def fit_networks(ctx: StageContext) -> dict[str, Any]:
    """Tables 2 and 3, Figure 4: every network the run trained, fitted (``[fit_scale]``) on
    the test split of each domain it predicts on → ``<network>@<domain>.json`` (and the
    scatter ``.png`` of the :data:`FIGURE4_NETWORKS`)."""

    cfg: PipelineConfig = ctx.config
    n = names(ctx)
    store = open_store(cfg.run.store)
    fits: list[dict[str, Any]] = []
    for net in NETWORKS:
        if net.predict not in ctx.deps:
            continue
        for domain, role in net.domains(n):
            stem = f"{net.name}@{domain}"
            split = getattr(cfg.splits, f"{role}_test")
            png = ctx.folder / f"{stem}.png" if net.name in FIGURE4_NETWORKS else None
            res = _fit(ctx, store, domain, n.pred(net.name), split, plot=png)
            path = ctx.folder / f"{stem}.json"
            write_json(path, {**res.to_dict(), "network": net.name, "mode": net.mode,
                               "train_stage": net.train})
            fits.append({"network": net.name, "mode": net.mode, "domain": domain,
                         "role": role, "split": split, "layer": n.pred(net.name),
                         "frames": res.frames, "G_dscale": res.G_dscale,
                         "file": str(path), "scatter": None if png is None else str(png)})
    summary = ctx.folder / "fits.json"
    write_json(summary, fits)
    return {"fits": str(summary), "sha256": _file_sha(summary)}


def tables(ctx: StageContext) -> dict[str, Any]:
    """``RUN/tables/table{1,2,3}.json`` (+ ``.md``) and ``figure4.json``
    (:mod:`dsttrain.pipeline.tables`)."""
    from dsttrain.pipeline.tables import write_tables

    written = write_tables(ctx, names(ctx))
    return {name: {"file": str(path), "sha256": _file_sha(path)}
            for name, path in written.items()}


def report(ctx: StageContext) -> dict[str, Any]:
    """``RUN/report.md``."""
    from dsttrain.pipeline.report import write_report

    path = write_report(ctx)
    return {"report": str(path), "sha256": _file_sha(path)}


_REPORT_READS = ("train-self", "train-sup", "segment", "masks", "train-self-masked",
                 "fit-scale", "evaluate")

STAGES: tuple[Stage, ...] = (
    Stage("adjust", (), ("run", "adjust"), adjust),
    Stage("train-self", ("adjust",), ("run", "splits", "train", "train_self"), train_self),
    Stage("predict-self", ("train-self",), ("predict",), predict_self),
    Stage("train-sup", ("adjust",), ("run", "splits", "train", "train_sup"), train_sup),
    Stage("predict-sup", ("train-sup",), ("predict",), predict_sup),
    Stage("segment", ("adjust",), ("segment",), segment),
    Stage("masks", ("predict-self", "predict-sup", "segment"), ("masks",), masks),
    Stage("train-self-masked", ("masks",), ("run", "splits", "train", "train_self_masked"),
          train_self_masked),
    Stage("predict", ("train-self-masked",), ("predict",), predict_final),
    Stage("fit-scale", ("predict",), ("splits", "fit_scale"), fit_scale),
    Stage("evaluate", ("fit-scale",), ("splits", "evaluate", "fit_scale"), evaluate),
    Stage("report", _REPORT_READS, (), report),
)
"""The method's recipe in order (the runner's graph when ``[run] tables`` is empty)."""


def _trained(network: str, fn: Callable[[StageContext], dict[str, Any]]
             ) -> tuple[Stage, Stage]:
    """A table network's training stage (``fn``) and its prediction stage."""
    net = next(x for x in NETWORKS if x.name == network)
    return (Stage(net.train, ("adjust",), ("run", "splits", "train",
                                           net.train.replace("-", "_")), fn),
            Stage(net.predict, (net.train,), ("predict",), _predict_network(network)))


TABLE_STAGES: tuple[Stage, ...] = (
    *_trained("target-sup", train_target_sup),
    *_trained("target-self", train_target_self),
    *_trained("source-self", train_source_self),
    *_trained("source-self-fov", train_source_self_fov),
    Stage("evaluate-target", ("predict-target-sup", "predict-target-self"),
          ("splits", "evaluate", "fit_scale"), evaluate_target),
    Stage("fit-networks", tuple(x.predict for x in NETWORKS), ("splits", "fit_scale"),
          fit_networks),
)
"""The stages ``[run] tables`` adds after ``evaluate`` (then ``tables`` and ``report``)."""

#: what each entry of ``[run] tables`` switches on
TABLE_NEEDS: dict[str, tuple[str, ...]] = {
    "table1": ("train-target-sup", "predict-target-sup", "train-target-self",
               "predict-target-self", "evaluate-target"),
    "table2": ("train-target-self", "predict-target-self", "train-source-self",
               "predict-source-self", "fit-networks"),
    "table3": ("train-target-self", "predict-target-self", "train-source-self",
               "predict-source-self", "train-source-self-fov", "predict-source-self-fov",
               "fit-networks"),
}


def _assemble(wanted: tuple[str, ...]) -> tuple[Stage, ...]:
    if not wanted:
        return STAGES
    on = {name for t in wanted for name in TABLE_NEEDS[t]}
    out = list(STAGES[:-1])
    made = {st.name for st in out} | on
    for st in TABLE_STAGES:
        if st.name not in on:
            continue
        if st.name == "fit-networks":  # every network the run trains
            st = replace(st, deps=tuple(x.predict for x in NETWORKS if x.predict in made))
        out.append(st)
    names_ = [st.name for st in out]
    out.append(Stage("tables", tuple(d for d in ("fit-scale", "evaluate", "evaluate-target",
                                                 "fit-networks") if d in names_),
                     ("run", "splits", "fit_scale", "evaluate"), tables))
    reads = _REPORT_READS + tuple(x.train for x in NETWORKS[3:] if x.train in names_)
    out.append(Stage("report", (*reads, "tables"), (), report))
    return tuple(out)


def stages_for(config: PipelineConfig) -> tuple[Stage, ...]:
    """The graph a run of ``config`` follows: :data:`STAGES`, plus what ``[run] tables``
    switches on (:data:`TABLE_NEEDS`), ``tables`` and a ``report`` that reads them."""
    return _assemble(tuple(config.run.tables))


ALL_STAGES: tuple[Stage, ...] = _assemble(("table1", "table2", "table3"))
"""Every stage, in order (every table on)."""

STAGE_NAMES = tuple(s.name for s in ALL_STAGES)
