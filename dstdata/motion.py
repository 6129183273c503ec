"""Local-motion masks: the paper's supplement, "Local motion filtering" (``docs/motion-masks.md``).

A self-supervised depth ``d_unsup`` and a supervised depth ``d_sup`` of the same image are
each divided by their median over the road; on a static scene they then agree up to noise,
while a vehicle that moves is triangulated at a wrong depth by self-supervision (the static-
scene assumption), so the two disagree on its pixels.  Every vehicle instance with at least
``R`` % of its pixels deviating by more than the cutoff is masked whole.

Pure functions first (:func:`road_normalise`, :func:`deviates`, :func:`motion_mask`,
:func:`apparent_depth_factor`), on plain arrays; then :func:`motion_masks`, which runs
:func:`motion_mask` over a domain's layers and writes the layer ``masks/motion``
(``dstdata masks``).

Shapes: every plane is ``(H, W)``; depths in any unit (they are normalised), 0 = no value;
``semantic`` Cityscapes trainIds (road 0, vehicles 13–18), ``instance`` ids (0 = none),
``valid`` bool/uint8 (1 = a real image pixel).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass, field
from typing import TYPE_CHECKING, Any

import cv2
import numpy as np
from numpy.typing import NDArray

from dstdata.errors import InvalidValueError, ShapeError, UsageError

if TYPE_CHECKING:
    from dstdata.store import Domain

__all__ = [
    "CRITERIA",
    "ROAD_TRAINID",
    "VEHICLE_TRAINIDS",
    "FrameMotion",
    "InstanceMotion",
    "MaskParams",
    "MasksResult",
    "apparent_depth_factor",
    "deviates",
    "motion_mask",
    "motion_masks",
    "road_normalise",
    "static_scene_depth",
]

log = logging.getLogger(__name__)

#: Cityscapes trainId of road.
ROAD_TRAINID = 0
#: Cityscapes trainIds of vehicles: car, truck, bus, train, motorcycle, bicycle.
VEHICLE_TRAINIDS = (13, 14, 15, 16, 17, 18)
#: ``relative``: ``|u − s| / s > C − 1`` (default); ``absdiff``: ``|u − s| > C`` (as printed);
#: ``symmetric``: ``max(u / s, s / u) > C`` (over- and under-estimates alike).
CRITERIA = ("relative", "absdiff", "symmetric")
_C_MEANS = {"relative": " (C − 1 is the relative deviation)",
            "symmetric": " (C is a ratio of depths)"}

F = NDArray[np.floating[Any]]


@dataclass(frozen=True)
class MaskParams:
    """Parameters of :func:`motion_mask` (defaults: the paper's C = 1.5, R = 10 %).

    ``C`` the cutoff (``relative``: a pixel deviates when the normalised depths differ by more
    than ``C − 1`` of the supervised one, i.e. 50 % for 1.5; ``absdiff``: by more than ``C``
    road medians; ``symmetric``: when one is more than ``C`` times the other); ``R`` percent
    of an instance's pixels that must deviate; ``min_road_px`` road pixels a frame needs to
    be normalised at all (fewer: no mask, reported);
    ``min_vehicle_px`` pixels with both depths an instance needs to be judged; ``dilate``
    pixels to grow the mask by (0 = exactly the flagged instances' pixels)."""

    C: float = 1.5
    R: float = 10.0
    criterion: str = "relative"
    min_road_px: int = 500
    min_vehicle_px: int = 20
    dilate: int = 0

    def __post_init__(self) -> None:
        if self.criterion not in CRITERIA:
            raise UsageError(f"--criterion {self.criterion!r}: expected one of {list(CRITERIA)}")
        low = 0.0 if self.criterion == "absdiff" else 1.0
        if not (math.isfinite(self.C) and self.C > low):
            raise UsageError(
                f"--C {self.C!r}: expected a finite cutoff > {low:g} for criterion "
                f"{self.criterion!r}" + _C_MEANS.get(self.criterion, "")
            )
        if not (math.isfinite(self.R) and 0.0 < self.R <= 100.0):
            raise UsageError(f"--R {self.R!r}: expected a percentage in (0, 100]")
        for name in ("min_road_px", "min_vehicle_px", "dilate"):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v < 0:
                raise UsageError(f"--{name.replace('_', '-')} {v!r}: expected an integer ≥ 0")

    def to_attrs(self) -> dict[str, Any]:
        return asdict(self)


@dataclass(frozen=True)
class InstanceMotion:
    """One vehicle instance of a frame: ``pixels`` (all of its pixels), ``evaluated`` (those
    valid with both depths > 0), ``deviating`` (evaluated pixels past the cutoff),
    ``percent`` = 100 · deviating / evaluated (0 when none evaluated), ``flagged``;
    ``judged`` is False when ``evaluated < min_vehicle_px``."""

    id: int
    pixels: int
    evaluated: int
    deviating: int
    percent: float
    judged: bool
    flagged: bool


@dataclass(frozen=True)
class FrameMotion:
    """What :func:`motion_mask` found in one frame: ``road_px`` road pixels with both depths,
    ``enough_road`` (≥ ``min_road_px``; else no mask), the road medians ``median_unsup`` /
    ``median_sup`` (None without enough road), the vehicle ``instances``."""

    road_px: int
    enough_road: bool
    median_unsup: float | None = None
    median_sup: float | None = None
    instances: tuple[InstanceMotion, ...] = field(default_factory=tuple)

    @property
    def flagged(self) -> tuple[int, ...]:
        """Ids of the instances masked, in increasing order."""
        return tuple(i.id for i in self.instances if i.flagged)


def _plane(name: str, a: NDArray[Any], shape: tuple[int, ...] | None) -> NDArray[Any]:
    a = np.asarray(a)
    if a.ndim != 2 or (shape is not None and a.shape != shape):
        raise ShapeError(
            f"motion_mask: {name} has shape {a.shape}, expected {shape or '(H, W)'}",
            actual=a.shape,
            expected=shape,
        )
    return a


def road_normalise(depth: F, road_mask: NDArray[Any]) -> tuple[NDArray[np.float64], float]:
    """``(depth / m, m)`` with ``m`` the median of ``depth`` over ``road_mask`` (``(H, W)``).

    >>> d = np.array([[2.0, 4.0], [6.0, 50.0]])
    >>> road_normalise(d, np.array([[1, 1], [1, 0]]))
    (array([[ 0.5,  1. ],
           [ 1.5, 12.5]]), 4.0)

    Raises :class:`InvalidValueError` when the mask selects no pixel or the median is not a
    positive finite number."""
    d = np.asarray(depth, dtype=np.float64)
    road = np.asarray(road_mask).astype(bool)
    if road.shape != d.shape:
        raise ShapeError(
            f"road_normalise: road mask {road.shape} and depth {d.shape} differ",
            actual=road.shape,
            expected=d.shape,
        )
    if not road.any():
        raise InvalidValueError("road_normalise: the road mask selects no pixel; expected ≥ 1")
    m = float(np.median(d[road]))
    if not (math.isfinite(m) and m > 0):
        raise InvalidValueError(f"road_normalise: median road depth {m!r}, expected > 0")
    return d / m, m


def deviates(
    d_unsup_s: F, d_sup_s: F, *, C: float, criterion: str = "relative"
) -> NDArray[np.bool_]:
    """Pixels whose normalised depths disagree: ``relative`` ``|u − s| / s > C − 1`` (needs
    ``s > 0``), ``absdiff`` ``|u − s| > C``, ``symmetric`` ``max(u / s, s / u) > C`` (needs
    ``u, s > 0``).

    >>> deviates(np.array([1.0, 1.0, 2.0]), np.array([1.0, 0.6, 1.0]), C=1.5)
    array([False,  True,  True])
    >>> deviates(np.array([1.0, 1.0, 2.0]), np.array([1.0, 0.6, 1.0]), C=1.5, criterion="absdiff")
    array([False, False, False])

    Half the depth (an oncoming car at the ego's speed) deviates only under ``symmetric``:

    >>> u, s = np.array([0.5, 0.6, 0.7]), np.array([1.0, 1.0, 1.0])
    >>> deviates(u, s, C=1.5), deviates(u, s, C=1.5, criterion="symmetric")
    (array([False, False, False]), array([ True,  True, False]))
    """
    u = np.asarray(d_unsup_s, dtype=np.float64)
    s = np.asarray(d_sup_s, dtype=np.float64)
    diff = np.abs(u - s)
    if criterion == "relative":
        with np.errstate(divide="ignore", invalid="ignore"):
            out: NDArray[np.bool_] = diff > (C - 1.0) * s
        return out
    if criterion == "absdiff":
        return diff > C
    if criterion == "symmetric":
        with np.errstate(divide="ignore", invalid="ignore"):
            sym: NDArray[np.bool_] = np.maximum(u / s, s / u) > C
        return sym
    raise UsageError(f"criterion {criterion!r}: expected one of {list(CRITERIA)}")


def motion_mask(
    d_unsup: F,
    d_sup: F,
    semantic: NDArray[np.integer[Any]],
    instance: NDArray[np.integer[Any]],
    valid: NDArray[Any] | None = None,
    *,
    C: float = 1.5,
    R: float = 10.0,
    criterion: str = "relative",
    min_road_px: int = 500,
    min_vehicle_px: int = 20,
    dilate: int = 0,
) -> tuple[NDArray[np.uint8], FrameMotion]:
    """The local-motion mask of one frame and what was found (all planes ``(H, W)``).

    Road = ``semantic == 0`` ∩ ``valid`` ∩ both depths > 0; with fewer than ``min_road_px``
    road pixels the mask is empty and ``enough_road`` False.  Else each depth is divided by
    its road median (:func:`road_normalise`); a vehicle instance (an id > 0 most of whose
    pixels have a vehicle trainId 13–18) with at least ``min_vehicle_px`` evaluated pixels
    (valid, both depths > 0) is flagged when ``deviating · 100 ≥ R · evaluated``
    (:func:`deviates`).  The mask is 1 on every pixel of the flagged instances, grown by a
    disc of radius ``dilate`` px, and 0 outside ``valid``."""
    params = MaskParams(C, R, criterion, min_road_px, min_vehicle_px, dilate)
    du = _plane("d_unsup", d_unsup, None)
    shape = du.shape
    ds = _plane("d_sup", d_sup, shape)
    sem = _plane("semantic", semantic, shape)
    inst = _plane("instance", instance, shape)
    ok = np.ones(shape, bool) if valid is None else _plane("valid", valid, shape).astype(bool)
    du = du.astype(np.float32 if du.dtype.itemsize <= 4 else np.float64)  # float16 is slow
    ds = ds.astype(np.float32 if ds.dtype.itemsize <= 4 else np.float64)
    both = ok & (du > 0) & (ds > 0) & np.isfinite(du) & np.isfinite(ds)
    flat_both = both.ravel()  # the pixels with both depths: everything below works on them
    u_b = du.ravel()[flat_both].astype(np.float64)
    s_b = ds.ravel()[flat_both].astype(np.float64)
    road_b = sem.ravel()[flat_both] == ROAD_TRAINID
    road_px = int(road_b.sum())
    mask = np.zeros(shape, np.uint8)
    if road_px < max(params.min_road_px, 1):
        return mask, FrameMotion(road_px, False)
    m_u = float(np.median(u_b[road_b]))  # = road_normalise's median, on these pixels only
    m_s = float(np.median(s_b[road_b]))
    dev = deviates(u_b / m_u, s_b / m_s, C=params.C, criterion=params.criterion)
    ids = inst.ravel().astype(np.intp)  # instance ids index the per-instance counts directly
    if ids.size and int(ids.min()) < 0:
        raise InvalidValueError(f"motion_mask: instance ids down to {int(ids.min())}, expected ≥ 0")
    n = int(ids.max()) + 1 if ids.size else 1
    lo, hi = VEHICLE_TRAINIDS[0], VEHICLE_TRAINIDS[-1]  # 13..18, contiguous
    is_vehicle = ((sem >= lo) & (sem <= hi)).ravel()
    pixels = np.bincount(ids, minlength=n)
    vehicle = np.bincount(ids[is_vehicle], minlength=n)
    ids_b = ids[flat_both]
    evaluated = np.bincount(ids_b, minlength=n)
    deviating = np.bincount(ids_b[dev], minlength=n)
    found: list[InstanceMotion] = []
    flagged = np.zeros(n, bool)
    for k in np.flatnonzero(pixels[1:]) + 1:
        if 2 * vehicle[k] <= pixels[k]:  # not a vehicle: most of its pixels are another class
            continue
        e, d = int(evaluated[k]), int(deviating[k])
        judged = e >= max(params.min_vehicle_px, 1)
        flag = judged and d * 100.0 >= params.R * e
        flagged[k] = flag
        found.append(
            InstanceMotion(int(k), int(pixels[k]), e, d, 100.0 * d / e if e else 0.0, judged,
                           flag)
        )
    if flagged.any():
        mask = flagged[inst].astype(np.uint8)
        if params.dilate > 0:
            r = params.dilate
            yy, xx = np.mgrid[-r : r + 1, -r : r + 1]
            disc = (yy * yy + xx * xx <= r * r).astype(np.uint8)  # pixels within r px
            mask = np.asarray(cv2.dilate(mask, disc), dtype=np.uint8)
        mask &= ok.astype(np.uint8)
    return mask, FrameMotion(road_px, True, m_u, m_s, tuple(found))


def apparent_depth_factor(ego_speed: float, object_speed: float) -> float:
    """Depth a static-scene triangulation assigns to a point moving along the optical axis,
    divided by its true depth: ``u / (u − v_z)`` for a camera moving forward at ``ego_speed``
    ``u`` (m/s) and an object moving at ``object_speed`` ``v_z`` (m/s, ground frame, + =
    the camera's direction).  ``inf`` when ``v_z ≥ u`` (no static point in front of the
    camera explains it); see ``docs/motion-masks.md`` for the derivation.

    >>> apparent_depth_factor(8.0, 0.0), apparent_depth_factor(8.0, -8.0)
    (1.0, 0.5)
    >>> apparent_depth_factor(8.0, 6.0), apparent_depth_factor(8.0, 8.0)
    (4.0, inf)
    """
    u, v = float(ego_speed), float(object_speed)
    if not (math.isfinite(u) and u > 0 and math.isfinite(v)):
        raise InvalidValueError(
            f"apparent_depth_factor(ego_speed={ego_speed!r}, object_speed={object_speed!r}): "
            "expected a finite ego speed > 0 and a finite object speed"
        )
    return math.inf if v >= u else u / (u - v)


def static_scene_depth(
    depth: F,
    instance: NDArray[np.integer[Any]],
    factors: Mapping[int, float],
    *,
    far_m: float = 1000.0,
) -> NDArray[np.float32]:
    """What an ideal self-supervised network would predict under the static-scene
    assumption: ``depth`` ``(H, W)`` (metres, 0 = none) with the pixels of each instance id
    in ``factors`` multiplied by its :func:`apparent_depth_factor`, capped at ``far_m`` (the
    network's far limit; an infinite factor gives ``far_m``).  Pixels without depth stay 0.
    Used to test and benchmark :func:`motion_mask` on worlds whose motion is known."""
    d = np.asarray(depth, dtype=np.float64)
    out = d.copy()
    inst = np.asarray(instance)
    for i, f in factors.items():
        px = (inst == i) & (d > 0)
        if f <= 0 or math.isnan(f):
            raise InvalidValueError(f"static_scene_depth: factor {f!r} of instance {i}, "
                                    "expected > 0 (inf allowed)")
        out[px] = far_m if math.isinf(f) else np.minimum(d[px] * f, far_m)
    return out.astype(np.float32)


# ------------------------------------------------------------------------ on a domain


@dataclass(frozen=True)
class MasksResult:
    """What :func:`motion_masks` did: the fresh ``domain``, the layer ``name``, ``frames``,
    ``unchanged`` (already committed with these inputs and parameters) and the layer's
    ``report`` (see :func:`motion_masks`)."""

    domain: Domain
    name: str
    frames: int
    unchanged: bool
    report: dict[str, Any]


_DEFAULTS = {"semantic": ("seg/semantic", "semantic"), "instance": ("seg/instance", "instance")}


def _available(domain: Domain) -> str:
    return f"layers {list(domain.layers)} and arrays {list(domain.array_names)}"


def _resolve(domain: Domain, role: str, name: str | None) -> str:
    if name is not None:
        return name
    for candidate in _DEFAULTS[role]:
        if domain.has(candidate):
            return candidate
    raise UsageError(
        f"domain {domain.name!r} has no {' or '.join(_DEFAULTS[role])} for --{role}; it has "
        f"{_available(domain)}: run dstdata segment first, or pass --{role} LAYER"
    )


def _check_input(domain: Domain, role: str, name: str) -> str:
    """The input ``name`` exists, has the domain's shape ``(N, H, W)`` and a usable dtype;
    returns its fingerprint for the attrs (a layer's sidecar sha256)."""
    if not domain.has(name):
        raise UsageError(
            f"domain {domain.name!r} has no layer or array {name!r} (--{role}); it has "
            f"{_available(domain)}"
        )
    w, h = domain.canvas_size
    want = (len(domain), h, w)
    arr = domain.array(name)
    # an image kept as files is a 1-D array of encoded frames; its planes are RGB canvases
    shapes = [(len(domain), h, w, 3) if domain.holds_files(name)
              else tuple(int(v) for v in arr.shape)]
    if name in domain.layers:
        shapes.append(tuple(int(v) for v in domain.layer_info(name).get("shape", want)))
    for got in shapes:
        if got != want:
            raise ShapeError(
                f"domain {domain.name!r}: {name!r} (--{role}) has shape {got}, the domain is "
                f"{want} (frames, canvas H, W); recompute {name!r} for this domain",
                actual=got,
                expected=want,
            )
    kinds = "fiu" if role in ("unsup", "sup") else "iu"
    if np.dtype(arr.dtype).kind not in kinds:
        raise ShapeError(
            f"domain {domain.name!r}: {name!r} (--{role}) holds {arr.dtype}, expected "
            + ("numbers (depth)" if kinds == "fiu" else "integer labels"),
            actual=str(arr.dtype),
            expected=kinds,
        )
    if name in domain.layers:
        return str(domain.layer_info(name)["sidecar_sha256"])
    return "domain array"


def _read_block(domain: Domain, name: str, rng: range) -> NDArray[Any]:
    """Frames ``rng`` of ``name`` in one read (one shard); a frame that does not decode, or
    reads as all fill (a missing shard file?), is read again through :meth:`Domain.read`,
    which names it (:class:`CorruptStoreError`) or confirms it."""
    arr = domain.array(name)
    block, bad = domain.read_block(name, rng.start, rng.stop)
    fill = arr.fill_value
    for j, i in enumerate(rng):
        if i in bad or not np.any(block[j] != fill):
            block[j] = domain.read(name, i)
    return block


def motion_masks(
    domain: Domain,
    *,
    unsup: str,
    sup: str,
    semantic: str | None = None,
    instance: str | None = None,
    params: MaskParams | None = None,
    out: str = "masks/motion",
    overwrite: bool = False,
    progress: Callable[[int], None] | None = None,
    scheduler: Any = None,
) -> MasksResult:
    """Write layer ``out`` (uint8, 1 = masked) of ``domain``: :func:`motion_mask` of every
    frame from layers (or arrays) ``unsup`` and ``sup`` (depths), ``semantic`` and
    ``instance`` (default: ``seg/semantic``/``seg/instance`` when the domain has them, else
    its own ``semantic``/``instance`` arrays); ``valid`` is the domain's ``valid`` array, else
    each frame's real size on the canvas.

    Every input is checked before anything is written (a missing one is a
    :class:`UsageError` listing the domain's layers and arrays; another shape a
    :class:`ShapeError` naming both), so no partial layer appears.  The layer's attrs record
    the parameters and the input names with their fingerprints; its report holds
    ``no_road`` (frames without ``min_road_px`` road, no mask), ``flagged_per_frame``,
    ``flagged_ids`` (per frame) and totals.  Resumes an interrupted write; does nothing when
    already committed with the same inputs and parameters.

    ``scheduler`` (``local:N``, ``tcp://HOST:PORT`` or a ``distributed.Client``): one Dask
    task per shard (:mod:`dstdata.scheduler`); this process takes the lease and commits."""
    from dstdata.store.layers import check_layer_name, layer_kind, write_layer

    params = params or MaskParams()
    if layer_kind(check_layer_name(out)) != "masks":
        raise UsageError(f"--out {out!r}: expected a masks/<name> layer")
    names = {
        "unsup": unsup,
        "sup": sup,
        "semantic": _resolve(domain, "semantic", semantic),
        "instance": _resolve(domain, "instance", instance),
    }
    if out in names.values():
        raise UsageError(f"--out {out!r} is also an input; write the mask to another layer")
    inputs = {role: _check_input(domain, role, name) for role, name in names.items()}
    rows = domain.frames
    heights = rows.column("height").to_pylist()
    widths = rows.column("width").to_pylist()
    frame_names = [
        f"{d}/{s}/{k}"
        for d, s, k in zip(
            rows.column("dataset").to_pylist(),
            rows.column("sequence").to_pylist(),
            rows.column("frame_key").to_pylist(),
            strict=True,
        )
    ]
    has_valid = "valid" in domain.array_names
    cw, ch = domain.canvas_size
    results: dict[int, FrameMotion] = {}

    planes = [names["unsup"], names["sup"], names["semantic"], names["instance"]]
    if has_valid:
        planes.append("valid")

    def frame(i: int, got: list[NDArray[Any]]) -> NDArray[np.uint8]:
        if has_valid:
            valid = got[4].astype(bool)
        else:
            valid = np.zeros((ch, cw), bool)
            valid[: int(heights[i]), : int(widths[i])] = True
        mask, res = motion_mask(got[0], got[1], got[2], got[3], valid, **params.to_attrs())
        results[i] = res
        return mask

    def compute(rng: range) -> NDArray[np.uint8]:
        blocks = [_read_block(domain, name, rng) for name in planes]
        out = np.zeros((len(rng), ch, cw), np.uint8)
        for j, i in enumerate(rng):
            out[j] = frame(i, [b[j] for b in blocks])
        return out

    def report() -> dict[str, Any]:
        for i in range(len(domain)):  # frames of shards committed by an interrupted run
            if i not in results:
                frame(i, [domain.read(name, i) for name in planes])
        per = [results[i] for i in range(len(domain))]
        no_road = [frame_names[i] for i, r in enumerate(per) if not r.enough_road]
        judged = sum(1 for r in per for v in r.instances if v.judged)
        return {
            "frames": len(per),
            "no_road": no_road,
            "no_road_count": len(no_road),
            "flagged_per_frame": [len(r.flagged) for r in per],
            "flagged_ids": [list(r.flagged) for r in per],
            "flagged_total": sum(len(r.flagged) for r in per),
            "vehicles_judged": judged,
            "vehicles_too_small": sum(1 for r in per for v in r.instances if not v.judged),
        }

    attrs = {
        "producer": "dstdata masks",
        "method": "paper supplement, local motion filtering (docs/motion-masks.md)",
        "inputs": names,
        "input_fingerprints": inputs,
        "valid": "domain array valid" if has_valid else "frame size on the canvas",
        **params.to_attrs(),
    }
    if scheduler is not None:  # a bad flag or a missing Dask fails before the store changes
        from dstdata.scheduler import resolve

        scheduler = resolve(scheduler)
    writer = domain.layer_writer(out, np.uint8, attrs=attrs, overwrite=overwrite)
    unchanged = writer.done
    if scheduler is not None:
        from dstdata.scheduler import map_tasks

        tasks = [_MaskTask(domain.store.url, domain.name, out, writer.plan, k, tuple(planes),
                           has_valid, params) for k in writer.pending_shards()]
        for _, (k, got) in map_tasks(scheduler, _mask_shard, tasks, progress=progress,
                                     count=lambda r: len(r[1]), name=f"masks-{domain.name}"):
            results.update(zip(writer.shard_range(k), got, strict=True))
        fresh = writer.commit() if writer.done else writer.commit(report())
    else:
        fresh = write_layer(
            domain, out, np.uint8, compute, attrs=attrs, overwrite=overwrite,
            progress=progress, report=report,
        )
    rep = fresh.layer_sidecar(out)["report"] or {}
    if rep.get("no_road_count"):
        log.warning("%s: %d frame(s) without %d road pixels got no mask", domain.name,
                    rep["no_road_count"], params.min_road_px)
    return MasksResult(fresh, out, len(domain), unchanged, rep)


# ------------------------------------------------------------------------ on Dask workers


@dataclass(frozen=True)
class _MaskTask:
    """One shard of a ``--scheduler`` run (picklable): the store, the layer's plan, the
    input planes (unsup, sup, semantic, instance[, valid])."""

    url: str
    domain: str
    out: str
    plan: dict[str, Any]
    shard: int
    planes: tuple[str, ...]
    has_valid: bool
    params: MaskParams


def _mask_shard(task: _MaskTask) -> tuple[int, list[FrameMotion]]:
    """On a worker: compute and write shard ``task.shard`` (no lease: the driver holds it);
    returns the shard and its frames' :class:`FrameMotion` for the driver's report."""
    from dstdata.store import open_store
    from dstdata.store.layers import LayerWriter

    domain = open_store(task.url).domain(task.domain)
    writer = LayerWriter(domain, task.out, task.plan, done=False)
    rng = writer.shard_range(task.shard)
    cw, ch = domain.canvas_size
    blocks = [_read_block(domain, name, rng) for name in task.planes]
    block = np.zeros((len(rng), ch, cw), np.uint8)
    got: list[FrameMotion] = []
    for j, i in enumerate(rng):
        if task.has_valid:
            valid = blocks[4][j].astype(bool)
        else:
            row = domain.row(i)
            valid = np.zeros((ch, cw), bool)
            valid[: int(row["height"]), : int(row["width"])] = True
        mask, res = motion_mask(blocks[0][j], blocks[1][j], blocks[2][j], blocks[3][j], valid,
                                **task.params.to_attrs())
        block[j] = mask
        got.append(res)
    writer.write_shard(task.shard, block)
    return task.shard, got
