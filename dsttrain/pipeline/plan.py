"""``dsttrain run CONFIG --plan``: what a run would do, checked before anything is written.

:func:`build_plan` opens the store read-only and

* resolves each **role** (``[splits] source_train`` … ``target_test``; left out: the domain's
  dataset protocol, :mod:`dstdata.sources.protocols`) to the split label its frames carry — a
  value is a ``split`` of the domain, or (KITTI) the name of a split list the domain was
  ingested with (``eigen_benchmark`` → the label its ``test_files.txt`` gave);
* counts the frames of every domain and role (and their GT), the triplets of every training
  (a training leaves its domains' test frames out of every sample) and its total steps;
* lists every stage of :func:`~dsttrain.pipeline.stages.stages_for` with what it reads and
  writes and whether it is done (``RUN/stages.json``, read only).

Problems are :class:`PlanError` naming the config key: a domain missing from the store, a role
whose split has no frame, GT a stage needs but the frames do not carry (no depth; a KITTI
benchmark frame without an annotated map), a training without one full batch.  A run does the
same check first (:func:`dsttrain.pipeline.run_pipeline`), so a wrong config fails in seconds
and writes nothing.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from dstdata.errors import DomainNotFoundError, StoreError, UsageError
from dstdata.sources.protocols import protocol
from dstdata.store import Domain, Store, open_store
from dsttrain.pipeline.config import PipelineConfig, SplitsSection
from dsttrain.pipeline.runner import StagePlan, plan_stages

__all__ = ["Plan", "PlanError", "Role", "Training", "build_plan", "resolve_config"]

ROLE_KEYS = ("source_train", "source_test", "target_train", "target_test")


class PlanError(UsageError):
    """A configuration the run cannot carry out; ``key`` names the config key
    (``dsttrain run`` exits with status 2)."""

    def __init__(self, key: str, message: str) -> None:
        super().__init__(f"{key}: {message}")
        self.key = key


@dataclass(frozen=True)
class Role:
    """One role of one domain: the config ``key``, the value asked for (``origin``: the config
    or the dataset's protocol), the ``label`` its frames carry, how many ``frames`` and how
    many of them have GT (``with_gt``); ``list_file`` when the value named a split list."""

    key: str
    domain: str
    dataset: str
    value: str
    origin: str
    label: str
    frames: int
    with_gt: int
    list_file: str | None = None


@dataclass(frozen=True)
class Training:
    """One training of the plan: its stage, mode, domains with their split label and
    triplet count, steps per epoch and in all."""

    stage: str
    mode: str
    domains: tuple[tuple[str, str, int], ...]
    batch: int
    steps_per_epoch: int
    steps: int
    epochs: int | None
    size: tuple[int, int] | None


@dataclass
class Plan:
    """What :func:`build_plan` found (:meth:`text` prints it)."""

    config: PipelineConfig
    run: Path
    roles: dict[str, Role]
    crop: str
    domains: dict[str, dict[str, Any]]
    trainings: list[Training]
    stages: list[StagePlan]
    io: dict[str, tuple[str, str]]

    def text(self) -> str:
        c = self.config
        lines = [f"plan for {c.path or '(config)'} → {self.run} (nothing was written)",
                 f"store {c.run.store}: source {c.run.source!r}, target {c.run.target!r}, "
                 f"tables {list(c.run.tables) or 'none'}", "", "domains and roles:"]
        for name, info in self.domains.items():
            lines.append(f"  {name} (dataset {info['dataset']}): {info['frames']} frames, "
                         f"splits {info['splits']}")
        for r in self.roles.values():
            via = f" (list {r.list_file})" if r.list_file else ""
            lines.append(f"  [splits] {r.key} = {r.value!r} ({r.origin}) → split {r.label!r}"
                         f"{via}: {_n(r.frames, 'frame')} of {r.domain}, {r.with_gt} with GT")
        lines += [f"  scoring: crop {self.crop!r}, cap {c.evaluate.cap:g} m, "
                  f"{'native resolution' if c.evaluate.native else 'the canvas'}", "",
                  "trainings:"]
        for t in self.trainings:
            doms = " + ".join(f"{d}[{label}] {n} triplets" for d, label, n in t.domains)
            length = (_n(t.steps, "step") if t.epochs is None else
                      f"{_n(t.epochs, 'epoch')} × {_n(t.steps_per_epoch, 'step')} = "
                      f"{_n(t.steps, 'step')}")
            size = "" if t.size is None else f" at {t.size[1]}x{t.size[0]}"  # WxH
            lines.append(f"  {t.stage} ({t.mode}){size}: {doms}; batch {t.batch}: "
                         f"{_n(t.steps_per_epoch, 'step')}/epoch, {length}")
        lines += ["", "stages:"]
        width = max(len(s.name) for s in self.stages)
        for s in self.stages:
            reads, writes = self.io.get(s.name, ("", ""))
            lines.append(f"  {s.name:<{width}}  {s.status:<12}  reads {reads} → {writes}")
        return "\n".join(lines) + "\n"


def _n(count: int, what: str) -> str:
    return f"{count} {what}{'' if count == 1 else 's'}"


def _open(config: PipelineConfig) -> Store:
    try:
        return open_store(config.run.store)
    except (StoreError, OSError) as exc:
        raise PlanError("[run] store", f"{config.run.store!r}: {exc}") from None


def _domain(store: Store, key: str, name: str) -> Domain:
    try:
        return store.domain(name)
    except DomainNotFoundError:
        raise PlanError(key, f"{name!r}: the store {store.url} has no such domain; it has "
                             f"{list(store.domains)}") from None


def _role(dom: Domain, key: str, value: str | None, role: str) -> Role:
    """Resolve ``value`` (None: the protocol's) to the split label of ``dom``'s frames."""
    dataset = str(dom.attrs.get("dataset") or "")
    proto = protocol(dataset)
    origin = "config"
    if value is None:
        value = proto.train if role == "train" else proto.test
        origin = f"the {dataset or 'default'} protocol"
    table = dom.frames
    splits = table.column("split").to_pylist()
    counts = Counter(splits)
    lists: dict[str, dict[str, str]] = dom.attrs.get("split_lists") or {}
    label, list_file = value, None
    if value not in counts and value in lists:
        labels = lists[value]
        pick = role if role in labels else next(iter(labels)) if len(labels) == 1 else None
        if pick is None:
            raise PlanError(f"[splits] {key}", f"{value!r} ({origin}): split list {value} of "
                            f"domain {dom.name!r} labels {sorted(labels)}, none of them "
                            f"{role!r}; name the label to use")
        label, list_file = pick, labels[pick]
    frames = counts.get(label, 0)
    if frames == 0:
        have = dict(sorted((str(k), v) for k, v in counts.items()))
        known = f"; it was ingested with split lists {sorted(lists)}" if lists else ""
        hint = f" (the protocol ingests it with: {proto.ingest})" if proto.ingest else ""
        raise PlanError(f"[splits] {key}",
                        f"{value!r} ({origin}): domain {dom.name!r} has no frame of that "
                        f"split; its splits are {have}{known}{hint}")
    valid = table.column("depth_valid_count").to_pylist() \
        if "depth_valid_count" in table.column_names else [0] * len(splits)
    with_gt = sum(1 for s, v in zip(splits, valid, strict=True) if s == label and v)
    if "depth" not in dom.array_names:
        with_gt = 0
    return Role(key, dom.name, dataset, value, origin, label, frames, with_gt, list_file)


def _need_gt(r: Role, why: str) -> None:
    if r.with_gt == 0:
        raise PlanError(f"[splits] {r.key}", f"{r.value!r} → split {r.label!r} of domain "
                        f"{r.domain!r}: none of its {r.frames} frames has depth GT, which "
                        f"{why} needs")


def _check_test_gt(dom: Domain, r: Role) -> None:
    """Every test frame has GT of the kind the protocol scores (KITTI: annotated maps)."""
    proto = protocol(r.dataset)
    t = dom.frames
    splits = t.column("split").to_pylist()
    files = t.column("source_files").to_pylist()
    valid = t.column("depth_valid_count").to_pylist()
    names = [f"{a}/{b}/{c}" for a, b, c in zip(t.column("dataset").to_pylist(),
                                               t.column("sequence").to_pylist(),
                                               t.column("frame_key").to_pylist(), strict=True)]
    if proto.test_depth_files is None:  # any GT will do; _need_gt asked for some
        return
    missing = [i for i, s in enumerate(splits) if s == r.label and not valid[i]]
    wrong = [i for i, s in enumerate(splits) if s == r.label and valid[i]
             and not any(proto.test_depth_files in str(f) for f in files[i] or ())]
    bad = missing + wrong
    if bad:
        what = (f"no GT ({len(missing)})" if missing else "") + (
            f"{', ' if missing else ''}GT not from {proto.test_depth_files} ({len(wrong)})"
            if wrong else "")
        hint = f": {proto.test_depth_hint}" if proto.test_depth_hint else ""
        raise PlanError(f"[splits] {r.key}",
                        f"{r.value!r} → split {r.label!r} of domain {dom.name!r}: {len(bad)} of "
                        f"its {r.frames} test frames lack the GT they are scored on — {what}; "
                        f"e.g. {names[bad[0]]}{hint}")


def _check_files(c: PipelineConfig, natives: tuple[Domain, ...]) -> None:
    """The files the stages open exist: encoder weights, and the segmenter cards of the
    domains that ship no labels."""
    for key, value, what in (("[train] encoder_weights", c.train.encoder_weights,
                              "torchvision ImageNet weights of the depth encoder"),
                             ("[train] pose_weights", c.train.pose_weights,
                              "torchvision ImageNet weights of the pose encoder")):
        if value and not Path(value).is_file():
            raise PlanError(key, f"{value!r}: no such file ({what}; paths are relative to "
                                 "the current folder)")
    sc = c.segment
    unlabelled = [d.name for d in natives if not (sc.labels and "semantic" in d.array_names)]
    if unlabelled and sc.model is None:
        raise PlanError("[segment] model", f"domains {unlabelled} have no semantic labels; "
                        "name a segmenter card (docs/segmentation.md)")
    for key, value in (("[segment] model", sc.model), ("[segment] instance_model",
                                                       sc.instance_model)):
        if unlabelled and value and not Path(value).is_file():
            raise PlanError(key, f"{value!r}: no such card file (needed for {unlabelled}; "
                                 "docs/segmentation.md)")


def _check_sizes(c: PipelineConfig, target: Domain, canvas: tuple[int, int]) -> None:
    """``[adjust] canvas`` against the target's frames and ``[train] size`` against the
    canvas: an aspect that contradicts (the other orientation, or pixels stretched by more
    than 25 %: a size written H×W where W×H is meant) is a :class:`PlanError`."""
    from dstdata.camera import check_aspect

    frames = target.frames.select(["width", "height"]).to_pydict()
    ref = (int(np.median(frames["width"])), int(np.median(frames["height"])))
    checks = []
    if c.adjust.canvas is not None:
        checks.append(("[adjust] canvas", c.adjust.canvas, ref, f"target {target.name!r}"))
    if c.train.size is not None:
        checks.append(("[train] size", (c.train.size[1], c.train.size[0]), canvas,
                       "the canvas"))
    for key, size, reference, what in checks:
        try:
            check_aspect(size, reference, what=key, reference_what=what, force_flag=None)
        except UsageError as exc:
            raise PlanError(key, str(exc).removeprefix(f"{key} ")) from None


def resolve_config(config: PipelineConfig, plan: Plan) -> PipelineConfig:
    """``config`` with the roles resolved to split labels and the crop to the protocol's
    (what the stages read and the runner hashes)."""
    return replace(config,
                   splits=SplitsSection(**{k: plan.roles[k].label for k in ROLE_KEYS}),
                   evaluate=replace(config.evaluate, crop=plan.crop))


def _triplets(dom: Domain, label: str, exclude: tuple[str, ...]) -> int:
    from dsttrain.data import TripletDataset

    try:
        return len(TripletDataset(dom, split=label, augment=False, gt=False,
                                  exclude_splits=exclude))
    except UsageError:
        return 0


def build_plan(config: PipelineConfig, run: str | Path, *, start: str | None = None,
               until: str | None = None) -> Plan:
    """The :class:`Plan` of ``config`` in ``run``; :class:`PlanError` naming the key when the
    run cannot be carried out.  Reads the store and ``RUN/stages.json``; writes nothing."""
    from dsttrain.pipeline.stages import Names, native_size, stages_for
    from dsttrain.train.config import DEFAULT_EPOCHS

    c = config
    run = Path(run)
    try:
        n = Names(c, run)
    except UsageError as exc:
        raise PlanError("[run] tag", str(exc)) from None
    store = _open(c)
    source = _domain(store, "[run] source", c.run.source)
    target = _domain(store, "[run] target", c.run.target)
    if n.source_adj in (c.run.source, c.run.target) or n.target_adj in (c.run.source,
                                                                          c.run.target):
        raise PlanError("[adjust] source_out", f"the adjusted domains {n.domains} must not be "
                        "the native ones")
    sp = c.splits
    roles = {"source_train": _role(source, "source_train", sp.source_train, "train"),
             "source_test": _role(source, "source_test", sp.source_test, "test"),
             "target_train": _role(target, "target_train", sp.target_train, "train"),
             "target_test": _role(target, "target_test", sp.target_test, "test")}
    for side in ("source", "target"):
        a, b = roles[f"{side}_train"], roles[f"{side}_test"]
        if a.label == b.label:
            raise PlanError(f"[splits] {side}_test", f"{b.value!r} is split {b.label!r}, the "
                            f"same frames as {side}_train: a test split must be held out")
    tables = set(c.run.tables)
    _need_gt(roles["source_train"], "the supervised training on the source (train-sup)")
    _need_gt(roles["source_test"], "the scale fit (fit-scale)")
    _need_gt(roles["target_test"], "scoring the target (evaluate)")
    _check_test_gt(target, roles["target_test"])
    if "table1" in tables:
        _need_gt(roles["target_train"], "table1's Full-sup. training and Target-to-Target fit")
    crop = c.evaluate.crop or protocol(roles["target_test"].dataset).crop
    _check_files(c, (source, target))

    stages = stages_for(c)
    made = {s.name for s in stages}
    t = c.train
    size = t.size
    canvas = c.adjust.canvas or target.canvas_size
    _check_sizes(c, target, canvas)
    # what each training reads: (domain the triplets are counted on, its adjusted name, role)
    both = ((source, n.source_adj, "source"), (target, n.target_adj, "target"))
    specs = {"train-self": ("self", both, c.train_self),
             "train-sup": ("sup", both[:1], c.train_sup),
             "train-self-masked": ("self", both, c.train_self_masked),
             "train-target-sup": ("sup", both[1:], c.train_target_sup),
             "train-target-self": ("self", both[1:], c.train_target_self),
             "train-source-self": ("self", ((source, n.source, "source"),), c.train_source_self),
             "train-source-self-fov": ("self", both[:1], c.train_source_self_fov)}
    from dsttrain.sampler import MixedBatchSampler  # torch: only once the roles are sound

    counted: dict[tuple[str, str], int] = {}
    trainings = []
    for stage, (mode, doms, length) in specs.items():
        if stage not in made:
            continue
        rows = []
        for dom, shown, role in doms:
            label, held = roles[f"{role}_train"].label, roles[f"{role}_test"].label
            if (dom.name, label) not in counted:
                counted[dom.name, label] = _triplets(dom, label, (held,))
            rows.append((shown, label, counted[dom.name, label]))
            if counted[dom.name, label] == 0:
                raise PlanError(f"[splits] {role}_train",
                                f"split {label!r} of domain {dom.name!r} has no frame with both "
                                "temporal neighbours (prev and next, none of them a test frame)"
                                f": {stage} has nothing to train on")
        steps_per_epoch = len(MixedBatchSampler([range(k) for _, _, k in rows], t.batch,
                                                seed=0, drop_last=True))
        if steps_per_epoch == 0:
            raise PlanError("[train] batch", f"{t.batch}: {stage} has "
                            f"{sum(k for _, _, k in rows)} triplets, not one full batch")
        epochs: int | None = None
        if length.steps is not None:
            total = length.steps
        else:
            epochs = length.epochs or DEFAULT_EPOCHS
            total = epochs * steps_per_epoch
        tsize = size
        if stage == "train-source-self":
            base = size or (canvas[1], canvas[0])
            tsize = native_size((int(base[0]), int(base[1])), source.canvas_size)
        trainings.append(Training(stage, mode, tuple(rows), t.batch, steps_per_epoch,
                                  int(total), epochs, tsize))

    plan = Plan(c, run, roles, crop, {
        d.name: {"dataset": d.attrs.get("dataset"), "frames": len(d),
                 "splits": dict(sorted(Counter(str(s) for s in
                                               d.frames.column("split").to_pylist()).items()))}
        for d in (source, target)}, trainings, [], {})
    resolved = resolve_config(c, plan)
    plan.stages = plan_stages(stages, resolved.sections(), run, start=start, until=until)
    plan.io = _io(resolved, n, made)
    return plan


def _io(c: PipelineConfig, n: Any, made: set[str]) -> dict[str, tuple[str, str]]:
    """What each stage reads and writes, for the plan's listing."""
    from dsttrain.pipeline.stages import NETWORKS

    sp = c.splits
    src, tgt = f"{n.source_adj}[{sp.source_train}]", f"{n.target_adj}[{sp.target_train}]"
    io = {"adjust": (f"{n.source}, {n.target}", f"domains {n.source_adj}, {n.target_adj}"),
          "train-self": (f"{src} + {tgt}", "RUN/train-self/"),
          "train-sup": (f"{src} (GT)", "RUN/train-sup/"),
          "segment": (f"{n.source_adj}, {n.target_adj}", "seg/semantic, seg/instance"),
          "masks": (f"{n.pred_self}, {n.pred_sup}, seg/*", f"{n.motion} on both"),
          "train-self-masked": (f"{src} + {tgt}, {n.motion}", "RUN/train-self-masked/"),
          "train-target-sup": (f"{tgt} (GT)", "RUN/train-target-sup/"),
          "train-target-self": (tgt, "RUN/train-target-self/"),
          "train-source-self": (f"{n.source}[{sp.source_train}]", "RUN/train-source-self/"),
          "train-source-self-fov": (src, "RUN/train-source-self-fov/"),
          "fit-scale": (f"{n.pred_final} on {n.source_adj}[{sp.source_test}]",
                        "RUN/fit-scale/fit.json, scatter.png"),
          "evaluate": (f"{n.pred_final} on {n.target_adj}[{sp.target_test}]"
                       f"{' (native frames)' if c.evaluate.native else ''}, fit.json",
                       "RUN/evaluate/*.json"),
          "evaluate-target": (f"{n.pred('target-sup')}, {n.pred('target-self')} on "
                              f"{n.target_adj}[{sp.target_test}]; G on [{sp.target_train}]",
                              "RUN/evaluate-target/*.json"),
          "fit-networks": ("every pred/ layer on its domains' test splits",
                           "RUN/fit-networks/<network>@<domain>.json, .png"),
          "tables": ("the evaluations and fits", "RUN/tables/table{1,2,3}.json, figure4.json"),
          "report": ("every stage's outputs", "RUN/report.md")}
    for net in NETWORKS:
        if net.predict in made:
            io[net.predict] = (f"RUN/{net.train}/", f"{n.pred(net.name)} on " + ", ".join(
                d for d, _ in net.domains(n)))
    return io
