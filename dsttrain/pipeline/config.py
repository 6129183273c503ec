"""The recipe's configuration: frozen dataclasses read from TOML (``dsttrain run CONFIG.toml``).

One dataclass per TOML table; every key is documented in ``docs/pipeline.md``.  Unknown tables
or keys, and values of the wrong type, are :class:`~dstdata.errors.InvalidValueError` naming
the file, the key, the value and what was expected.  Relative paths (``run.store``, segmenter
cards, encoder weights) are taken from the current directory, like command-line paths.

:meth:`PipelineConfig.sections` gives each table as a plain dict without the keys that only
say *how* a stage runs (:data:`EXECUTION_KEYS`: device, worker counts, progress bars), which
is what the runner hashes: changing the device does not redo a stage, changing a parameter does.
"""

from __future__ import annotations

import math
import re
import tomllib
import types
import typing
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any, Union

from dstdata.errors import InvalidValueError, MissingFileError, UsageError

__all__ = [
    "EXECUTION_KEYS",
    "SIZE_KEYS",
    "TABLES",
    "AdjustSection",
    "EvaluateSection",
    "FitScaleSection",
    "LengthSection",
    "MasksSection",
    "PipelineConfig",
    "PredictSection",
    "RunSection",
    "SegmentSection",
    "SplitsSection",
    "TrainSection",
    "load_config",
    "parse_size_value",
]

#: ``[run] tables``: what each switches on (docs/pipeline.md, "Tables").
TABLES = ("table1", "table2", "table3")

#: Keys that change how a stage runs but not what it computes (left out of the input hashes):
#: ``(table, key)``, ``"*"`` for every table.
EXECUTION_KEYS = frozenset({("*", "device"), ("*", "workers"), ("*", "progress"),
                            ("predict", "batch"), ("segment", "batch")})


@dataclass(frozen=True)
class RunSection:
    """``[run]``: the store and its two native domains."""

    store: str
    source: str
    target: str
    tag: str | None = None
    seed: int = 0
    device: str = "cpu"
    progress: bool = True
    tables: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        bad = [t for t in self.tables if t not in TABLES]
        if bad or len(set(self.tables)) != len(self.tables):
            raise InvalidValueError(f"[run] tables = {list(self.tables)}; expected some of "
                                    f"{list(TABLES)}, each once")


@dataclass(frozen=True)
class SplitsSection:
    """``[splits]``: the split each role takes from each domain (the ``split`` column, or a
    KITTI split list's name); None: the dataset's protocol
    (:mod:`dstdata.sources.protocols`)."""

    source_train: str | None = None
    source_test: str | None = None
    target_train: str | None = None
    target_test: str | None = None


@dataclass(frozen=True)
class AdjustSection:
    """``[adjust]``: source → target canvas (the method or its naive ablations); ``canvas``
    is ``(W, H)``, written ``canvas = "960x608"``, ``{width = 960, height = 608}`` or, as it
    always meant W, H here, ``[960, 608]``."""

    method: str = "fov"
    canvas: tuple[int, int] | None = None
    source_out: str | None = None
    target_out: str | None = None
    workers: int = 1

    def __post_init__(self) -> None:
        if self.method not in ("fov", "naive-crop", "naive-resize"):
            raise InvalidValueError(f"[adjust] method = {self.method!r}; expected 'fov', "
                                    "'naive-crop' or 'naive-resize'")
        if self.canvas is not None and (len(self.canvas) != 2 or min(self.canvas) <= 0):
            raise InvalidValueError(f"[adjust] canvas = {list(self.canvas)}; expected [W, H] "
                                    "in pixels, both positive")


@dataclass(frozen=True)
class TrainSection:
    """``[train]``: what the three trainings share (see
    :class:`dsttrain.train.config.TrainConfig`); ``size`` is ``(H, W)`` as there, written
    ``size = "960x608"`` (WxH, the one convention of docs/cli.md) or ``{width = 960,
    height = 608}``; a bare pair is refused (this key was ``[H, W]`` before)."""

    size: tuple[int, int] | None = None
    batch: int = 4
    lr: float = 1e-4
    lr_drop_epoch: int = 15
    lr_drop: float = 0.1
    encoder: str = "mobilenetv2"
    encoder_weights: str | None = None
    pose_encoder: str = "resnet18"
    pose_weights: str | None = None
    max_depth: float = 80.0
    augment: bool = True
    deterministic: bool = False
    checkpoint_every: int | None = None
    workers: int = 0


@dataclass(frozen=True)
class LengthSection:
    """``[train_self]``, ``[train_sup]``, ``[train_self_masked]`` and the tables' trainings
    (``[train_target_sup]``, ``[train_target_self]``, ``[train_source_self]``,
    ``[train_source_self_fov]``): each training's length; ``init`` (``[train_self_masked]``
    only): ``"train-self"`` or ``"train-sup"`` starts it from that stage's final networks (a
    fine-tune) instead of from scratch."""

    steps: int | None = None
    epochs: int | None = None
    init: str | None = None

    def __post_init__(self) -> None:
        if self.steps is not None and self.epochs is not None:
            raise InvalidValueError(f"steps = {self.steps} and epochs = {self.epochs}: give one")
        if self.init not in (None, *INIT_STAGES):
            raise InvalidValueError(f"init = {self.init!r}; expected one of {INIT_STAGES} "
                                    "(or leave it out: from scratch)")


#: the trainings ``[train_self_masked] init`` may start from (both run before it)
INIT_STAGES = ("train-self", "train-sup")


@dataclass(frozen=True)
class PredictSection:
    """``[predict]``: the three prediction stages."""

    batch: int = 8


@dataclass(frozen=True)
class SegmentSection:
    """``[segment]``: domains with their own ``semantic`` labels copy them; the others run
    the ONNX cards named here."""

    model: str | None = None
    instance_model: str | None = None
    instances: str | None = None
    labels: bool = True
    batch: int = 4
    workers: int = 0


@dataclass(frozen=True)
class MasksSection:
    """``[masks]``: :class:`dstdata.motion.MaskParams`."""

    C: float = 1.5
    R: float = 10.0
    criterion: str = "relative"
    min_road_px: int = 500
    min_vehicle_px: int = 20
    dilate: int = 0

    def __post_init__(self) -> None:
        from dstdata.motion import MaskParams

        try:
            MaskParams(C=self.C, R=self.R, criterion=self.criterion,
                       min_road_px=self.min_road_px, min_vehicle_px=self.min_vehicle_px,
                       dilate=self.dilate)
        except UsageError as exc:  # the CLI's flag names → this table's keys
            raise InvalidValueError(re.sub(r"--([A-Za-z][A-Za-z-]*)",
                                           lambda m: m.group(1).replace("-", "_"),
                                           str(exc))) from None


@dataclass(frozen=True)
class FitScaleSection:
    """``[fit_scale]``: G_dscale on the (adjusted) source's test split (and every other fit
    of the run: the oracle, Target-to-Target, the tables)."""

    method: str = "pairwise"
    filter: float | None = 0.15
    cap: float = 80.0
    max_points: int = 16_000_000

    def __post_init__(self) -> None:
        if self.method not in ("pairwise", "origin"):
            raise InvalidValueError(f"[fit_scale] method = {self.method!r}; expected "
                                    "'pairwise' or 'origin'")


@dataclass(frozen=True)
class EvaluateSection:
    """``[evaluate]``: the target's test split, scored with the transferred G (and for
    comparison median-scaled and with its own oracle G when it has GT); ``crop`` None: the
    target dataset's protocol crop; ``native``: score each target frame at its own resolution
    (through the inverse of the adjustment's affine) instead of on the canvas."""

    crop: str | None = None
    cap: float = 80.0
    oracle: bool = True
    source: bool = True
    native: bool = False

    def __post_init__(self) -> None:
        if self.crop not in (None, "garg", "eigen", "none"):
            raise InvalidValueError(f"[evaluate] crop = {self.crop!r}; expected 'garg', "
                                    "'eigen' or 'none'")


@dataclass(frozen=True)
class PipelineConfig:
    """The whole recipe; ``path``/``text``: the TOML it came from (``RUN/config.toml``)."""

    run: RunSection
    splits: SplitsSection = field(default_factory=SplitsSection)
    adjust: AdjustSection = field(default_factory=AdjustSection)
    train: TrainSection = field(default_factory=TrainSection)
    train_self: LengthSection = field(default_factory=LengthSection)
    train_sup: LengthSection = field(default_factory=LengthSection)
    train_self_masked: LengthSection = field(default_factory=LengthSection)
    train_target_sup: LengthSection = field(default_factory=LengthSection)
    train_target_self: LengthSection = field(default_factory=LengthSection)
    train_source_self: LengthSection = field(default_factory=LengthSection)
    train_source_self_fov: LengthSection = field(default_factory=LengthSection)
    predict: PredictSection = field(default_factory=PredictSection)
    segment: SegmentSection = field(default_factory=SegmentSection)
    masks: MasksSection = field(default_factory=MasksSection)
    fit_scale: FitScaleSection = field(default_factory=FitScaleSection)
    evaluate: EvaluateSection = field(default_factory=EvaluateSection)
    path: str = ""
    text: str = ""

    def __post_init__(self) -> None:
        for name in ("train_self", "train_sup", "train_target_sup", "train_target_self",
                     "train_source_self", "train_source_self_fov"):
            if getattr(self, name).init is not None:
                raise InvalidValueError(f"{self.path or '<config>'}: [{name}] init = "
                                        f"{getattr(self, name).init!r}; only "
                                        "[train_self_masked] may start from another training")

    def sections(self) -> dict[str, dict[str, Any]]:
        """Every table as a dict, without :data:`EXECUTION_KEYS` (what the runner hashes)."""
        out: dict[str, dict[str, Any]] = {}
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name in ("path", "text"):
                continue
            out[f.name] = {k: (list(v) if isinstance(v, tuple) else v)
                           for k, v in asdict(value).items()
                           if ("*", k) not in EXECUTION_KEYS
                           and (f.name, k) not in EXECUTION_KEYS}
        return out


_TABLES = {f.name: f for f in fields(PipelineConfig) if f.name not in ("path", "text")}


def _type_name(hint: Any) -> str:
    return getattr(hint, "__name__", None) or str(hint).replace("typing.", "")


def _coerce(value: Any, hint: Any, where: str) -> Any:
    """``value`` checked against the annotation ``hint`` (None, bool, int, float, str,
    tuple[int, int] and their unions)."""
    origin = typing.get_origin(hint)
    if origin in (Union, types.UnionType):
        args = typing.get_args(hint)
        errors = []
        for arg in args:
            try:
                return _coerce(value, arg, where)
            except InvalidValueError as exc:
                errors.append(exc)
        raise errors[-1]
    if hint is type(None):
        # TOML has no null: an optional key is left out; "" is accepted as "not set"
        if value == "":
            return None
    elif hint is bool:
        if isinstance(value, bool):
            return value
    elif hint is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
    elif hint is float:
        if isinstance(value, int | float) and not isinstance(value, bool) \
                and math.isfinite(value):
            return float(value)
    elif hint is str:
        if isinstance(value, str):
            return value
    elif origin is tuple:
        args = typing.get_args(hint)
        if len(args) == 2 and args[1] is Ellipsis and isinstance(value, list):
            return tuple(_coerce(v, args[0], where) for v in value)
        if isinstance(value, list) and len(value) == len(args):
            return tuple(_coerce(v, a, where) for v, a in zip(value, args, strict=True))
    raise InvalidValueError(f"{where} = {value!r}; expected {_type_name(hint)}")


#: keys that became roles: ``(table, key)`` → where the value goes now.
_MOVED = {("train", "split"): "[splits] source_train / target_train",
          ("fit_scale", "split"): "[splits] source_test",
          ("evaluate", "split"): "[splits] target_test"}


#: the size keys ``(table, key)`` → whether a bare ``[a, b]`` pair is accepted (as ``[W, H]``:
#: ``[adjust] canvas`` always meant that; ``[train] size`` meant ``[H, W]``, so a bare pair
#: there would silently flip: refused, naming the two spellings that cannot)
SIZE_KEYS = {("adjust", "canvas"): True, ("train", "size"): False}


def parse_size_value(value: Any, where: str, *, bare_pair: bool) -> tuple[int, int]:
    """A TOML size → ``(W, H)``: ``"WxH"``, ``{width = W, height = H}``, or (``bare_pair``)
    ``[W, H]``; :class:`InvalidValueError` naming ``where`` and the convention otherwise."""
    expected = ('"WxH" (width x height in pixels, e.g. "960x608") or {width = 960, height = '
                '608} (docs/cli.md)')
    w = h = None
    if isinstance(value, str):
        m = re.fullmatch(r"\s*(\d+)\s*[x×]\s*(\d+)\s*", value.lower())
        if m:
            w, h = int(m.group(1)), int(m.group(2))
    elif isinstance(value, dict):
        if set(value) == {"width", "height"} and all(
                isinstance(v, int) and not isinstance(v, bool) for v in value.values()):
            w, h = value["width"], value["height"]
    elif isinstance(value, list) and len(value) == 2 and all(
            isinstance(v, int) and not isinstance(v, bool) for v in value):
        if not bare_pair:
            a, b = value
            raise InvalidValueError(
                f"{where} = {value}: a bare pair is ambiguous here (this key was [H, W] before "
                f"sizes became WxH everywhere); write \"{b}x{a}\" (WxH) or {{width = {b}, "
                f"height = {a}}} if that is what [{a}, {b}] meant")
        w, h = value
    if w is None or h is None or w <= 0 or h <= 0:
        raise InvalidValueError(f"{where} = {value!r}; expected {expected}"
                                + (", or [W, H]" if bare_pair else ""))
    return w, h


def _section(cls: type, data: Any, where: str) -> Any:
    if not isinstance(data, dict):
        raise InvalidValueError(f"{where}: expected a table, got {data!r}")
    hints = typing.get_type_hints(cls)
    known = {f.name for f in fields(cls)}
    table = where.rsplit("[", 1)[-1].rstrip("]")
    for key in data:
        if (table, key) in _MOVED:
            raise InvalidValueError(
                f"{where}.{key}: the splits are roles now: give the split as "
                f"{_MOVED[table, key]} (docs/pipeline.md, \"Roles\"), or leave it out for the "
                "dataset's protocol")
    unknown = sorted(set(data) - known)
    if unknown:
        raise InvalidValueError(f"{where}: unknown key(s) {unknown}; known keys: "
                                f"{sorted(known)} (docs/pipeline.md)")
    values = {}
    for k, v in data.items():
        if (table, k) in SIZE_KEYS:
            w, h = parse_size_value(v, f"{where}.{k}", bare_pair=SIZE_KEYS[table, k])
            values[k] = (w, h) if table == "adjust" else (h, w)  # TrainSection.size: (H, W)
        else:
            values[k] = _coerce(v, hints[k], f"{where}.{k}")
    try:
        return cls(**values)
    except TypeError as exc:  # a required key missing
        raise InvalidValueError(f"{where}: {exc}") from None
    except InvalidValueError as exc:
        raise InvalidValueError(f"{where}: {exc}") from None


def parse_config(data: dict[str, Any], *, path: str = "<config>", text: str = ""
                 ) -> PipelineConfig:
    """A :class:`PipelineConfig` from parsed TOML ``data`` (``path`` names it in errors)."""
    unknown = sorted(set(data) - set(_TABLES))
    if unknown:
        raise InvalidValueError(f"{path}: unknown table(s) {unknown}; known tables: "
                                f"{sorted(_TABLES)} (docs/pipeline.md)")
    if "run" not in data:
        raise InvalidValueError(f"{path}: no [run] table (store, source, target are required)")
    hints = typing.get_type_hints(PipelineConfig)
    tables = {name: _section(hints[name], data[name], f"{path}: [{name}]")
              for name in _TABLES if name in data}
    return PipelineConfig(**tables, path=path, text=text)


def load_config(path: str | Path) -> PipelineConfig:
    """Read ``CONFIG.toml``; errors name the file and the key."""
    p = Path(path)
    try:
        text = p.read_text()
    except FileNotFoundError:
        raise MissingFileError(f"{p}: no such config file") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise InvalidValueError(f"{p}: not TOML ({exc})") from None
    return parse_config(data, path=str(p), text=text)
