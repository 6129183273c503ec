"""Scale fit and evaluation on store domains: ``dsttrain fit-scale STORE`` / ``evaluate STORE``.

The arrays of a domain are read frame by frame (one frame in memory at a time, besides the
pixels the fit pools) and handed to the plain-array cores :func:`dsttrain.scale.fit_scale`
and :func:`dsttrain.metrics.evaluate_depth`, so a store fit equals the ``.npz`` fit of the same
arrays exactly.  Per frame ``i`` of the selected split:

* GT is the domain's ``depth`` where its ``valid`` array (when the domain has one) is non-zero
  and the depth is > 0, cropped to the frame's real size ``[:height, :width]`` (0 elsewhere);
* the prediction is the layer (``pred/NAME``) at frame ``i``, cropped the same way, float64.

**Native scoring** (:func:`native_pairs`): a derived domain's frames carry ``source_domain``,
``source_frame`` and the 2×3 ``affine`` that maps source pixels to canvas pixels.  Each native
pixel ``(u, v)`` of the source frame is sent through that affine to the canvas position
``(x, y)`` and the prediction is sampled there **bilinearly** (pixel centres at integers).  A
native pixel is scored only when it is *covered*: ``(x, y)`` lies inside the canvas pixel-centre
hull ``[0, W−1] × [0, H−1]`` and every bilinear tap with a non-zero weight is a real canvas pixel
(``valid``, inside the frame's size) with a positive prediction; elsewhere (the part of the
source the adjustment cropped away, the one-pixel rim) the native GT is treated as missing.
Bilinear sampling reproduces any function that is affine in pixel coordinates exactly, so a
prediction built from the native GT through the affine scores exactly as the native frames do.
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from dstdata.errors import InvalidValueError, MissingFileError, ShapeError, UsageError
from dstdata.store import Domain, Store, open_store
from dsttrain.metrics import Crop, DepthMetrics, evaluate_depth
from dsttrain.scale import DEFAULT_MAX_POINTS, Method, ScaleFit, fit_scale

__all__ = [
    "DomainImages",
    "EvalResult",
    "FitResult",
    "NativePairs",
    "evaluate_store",
    "fit_scale_store",
    "map_to_native",
    "native_pairs",
    "read_scale",
    "select_frames",
]

F64 = NDArray[np.float64]


def select_frames(domain: Domain, split: str | None) -> list[int]:
    """Indices of ``domain``'s frames in ``split`` (all frames when None), in store order."""
    if split is None:
        return list(range(len(domain)))
    splits = domain.frames.column("split").to_pylist()
    picked = [i for i, s in enumerate(splits) if s == split]
    if not picked:
        raise UsageError(f"domain {domain.name!r} has no frame of split {split!r}; it has "
                         f"splits {sorted(set(splits))} (pass one of them to --split, or "
                         "leave --split out for every frame)")
    return picked


def _check_layer(domain: Domain, layer: str) -> None:
    if layer not in domain.layers:
        raise UsageError(f"domain {domain.name!r} has no layer {layer!r}; it has layers "
                         f"{list(domain.layers)} (write one with dsttrain predict)")


def _check_depth(domain: Domain) -> None:
    if "depth" not in domain.array_names:
        raise UsageError(f"domain {domain.name!r} has no depth array (arrays "
                         f"{list(domain.array_names)}): there is no GT to fit or score on")


class DomainImages(Sequence[F64]):
    """Per-frame planes of a domain, cropped to each frame's real size, read lazily.

    ``kind="gt"``: the ``depth`` array, 0 where ``valid`` is 0 (when the domain has a
    ``valid`` array); ``kind="pred"``: the layer ``name``.  Both float64 ``(height, width)``.
    A :class:`Sequence`, so plots may read it several times.
    """

    def __init__(self, domain: Domain, indices: Sequence[int], kind: str,
                 name: str = "depth") -> None:
        if kind not in ("gt", "pred"):
            raise UsageError(f"kind must be 'gt' or 'pred', got {kind!r}")
        self.domain = domain
        self.indices = list(indices)
        self.kind = kind
        self.name = name
        table = domain.frames
        self._w = table.column("width").to_pylist()
        self._h = table.column("height").to_pylist()
        self._has_valid = "valid" in domain.array_names

    def __len__(self) -> int:
        return len(self.indices)

    def size(self, position: int) -> tuple[int, int]:
        """``(width, height)`` of the ``position``-th selected frame."""
        i = self.indices[position]
        return int(self._w[i]), int(self._h[i])

    def __getitem__(self, position: int) -> F64:  # type: ignore[override]
        i = self.indices[position]
        w, h = self.size(position)
        if self.kind == "pred":
            return np.asarray(self.domain.read(self.name, i)[:h, :w], dtype=np.float64)
        depth = np.asarray(self.domain.read("depth", i)[:h, :w], dtype=np.float64)
        if self._has_valid:
            depth = np.where(self.domain.read("valid", i)[:h, :w] != 0, depth, 0.0)
        return np.where(depth > 0, depth, 0.0)

    def __iter__(self) -> Iterator[F64]:
        return (self[k] for k in range(len(self)))


# --------------------------------------------------------------------------------------------
# native scoring


def map_to_native(pred: NDArray[Any], canvas_ok: NDArray[np.bool_], affine: NDArray[Any],
                  native_size: tuple[int, int]) -> tuple[F64, NDArray[np.bool_]]:
    """Sample a canvas prediction at every native pixel through ``affine``.

    Args:
        pred: (H, W) prediction on the canvas.
        canvas_ok: (H, W) bool, the canvas pixels holding a real prediction.
        affine: (2, 3) (or 6 row-major values) map from native pixels to canvas pixels.
        native_size: ``(width, height)`` of the native frame.

    Returns:
        ``(values, covered)``: (h, w) float64 bilinear samples (0 where not covered) and the
        (h, w) bool coverage (see the module docstring).
    """
    a = np.asarray(affine, dtype=np.float64).reshape(2, 3)
    hc, wc = pred.shape
    if canvas_ok.shape != pred.shape:
        raise ShapeError(f"canvas mask {canvas_ok.shape} and prediction {pred.shape} differ",
                         actual=canvas_ok.shape, expected=pred.shape)
    w, h = native_size
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    x = a[0, 0] * u + a[0, 1] * v + a[0, 2]
    y = a[1, 0] * u + a[1, 1] * v + a[1, 2]
    inside = (x >= 0) & (x <= wc - 1) & (y >= 0) & (y <= hc - 1)
    xc, yc = np.clip(x, 0, wc - 1), np.clip(y, 0, hc - 1)
    x0 = np.minimum(np.floor(xc).astype(np.int64), max(wc - 2, 0))
    y0 = np.minimum(np.floor(yc).astype(np.int64), max(hc - 2, 0))
    x1, y1 = np.minimum(x0 + 1, wc - 1), np.minimum(y0 + 1, hc - 1)
    fx, fy = xc - x0, yc - y0
    ok = canvas_ok & (pred > 0)
    p = np.asarray(pred, dtype=np.float64)
    values = np.zeros((h, w))
    covered = inside.copy()
    for xi, yi, wt in ((x0, y0, (1 - fx) * (1 - fy)), (x1, y0, fx * (1 - fy)),
                       (x0, y1, (1 - fx) * fy), (x1, y1, fx * fy)):
        covered &= (wt == 0) | ok[yi, xi]
        values += wt * p[yi, xi]
    return np.where(covered, values, 0.0), covered


@dataclass
class NativePairs:
    """(prediction, GT) pairs of a derived domain's frames at their native frames' pixels.

    :meth:`pair` maps one frame (the last one is cached).  ``native`` is the source domain,
    ``native_index`` the source frame of each selected frame.
    """

    domain: Domain
    layer: str
    indices: list[int]
    native: Domain
    native_index: list[int]

    def __post_init__(self) -> None:
        self._gt = DomainImages(self.native, self.native_index, "gt")
        table = self.domain.frames
        self._affine = table.column("affine").to_pylist()
        self._w = table.column("width").to_pylist()
        self._h = table.column("height").to_pylist()
        self._has_valid = "valid" in self.domain.array_names
        self._cache: tuple[int, F64, F64] | None = None

    def __len__(self) -> int:
        return len(self.indices)

    def pair(self, position: int) -> tuple[F64, F64]:
        """The mapped prediction and the native GT (0 where not covered) of one frame."""
        if self._cache is not None and self._cache[0] == position:
            return self._cache[1], self._cache[2]
        i = self.indices[position]
        w, h = int(self._w[i]), int(self._h[i])
        pred = np.asarray(self.domain.read(self.layer, i), dtype=np.float64)
        ok = np.zeros(pred.shape, dtype=bool)
        ok[:h, :w] = True
        if self._has_valid:
            ok &= self.domain.read("valid", i) != 0
        gt = self._gt[position]
        values, covered = map_to_native(pred, ok, np.asarray(self._affine[i]),
                                        self._gt.size(position))
        gt = np.where(covered, gt, 0.0)
        self._cache = (position, values, gt)
        return values, gt



def native_pairs(domain: Domain, layer: str, indices: Sequence[int]) -> NativePairs:
    """The :class:`NativePairs` of a derived ``domain``; :class:`UsageError` when it is not
    derived or its frames come from more than one source domain."""
    names = set(domain.frames.column("source_domain").to_pylist()) \
        if "source_domain" in domain.frames.column_names else set()
    if not names or None in names:
        raise UsageError(f"domain {domain.name!r} is not a derived domain (its frames have no "
                         "source_domain / source_frame / affine): --native needs one written "
                         "by dstdata adjust")
    if len(names) != 1:
        raise UsageError(f"domain {domain.name!r}: frames come from several source domains "
                         f"{sorted(names)}; --native needs one")
    native = domain.store.domain(names.pop())
    _check_depth(native)
    models = (set(native.frames.column("distortion_model").to_pylist())
              if "distortion_model" in native.frames.column_names else set())
    if models - {"none"}:
        raise UsageError(f"domain {native.name!r} has lens distortion: --native maps canvas "
                         "predictions back through the stored affine, which holds only for "
                         "pinhole source frames; evaluate on the derived domain instead")
    source_frame = domain.frames.column("source_frame").to_pylist()
    return NativePairs(domain, layer, list(indices), native,
                       [int(source_frame[i]) for i in indices])


# --------------------------------------------------------------------------------------------
# fit-scale


@dataclass(frozen=True)
class FitResult:
    """A scale fit on a store domain: the fit on all predictions, the filtered one (when
    ``--filter`` was given), and what was fitted (:meth:`to_dict` is ``fit.json``)."""

    fit: ScaleFit
    filtered: ScaleFit | None
    store: str
    domain: str
    split: str | None
    layer: str
    frames: int
    plot: str | None

    @property
    def G_dscale(self) -> float:
        """The one ``evaluate --scale`` applies: the filtered fit when there is one."""
        return (self.filtered or self.fit).G_dscale

    def to_dict(self) -> dict[str, Any]:
        return {"G_dscale": self.G_dscale, "method": self.fit.method, "all": self.fit.to_dict(),
                "filtered": None if self.filtered is None else self.filtered.to_dict(),
                "store": self.store, "domain": self.domain, "split": self.split,
                "layer": self.layer, "frames": self.frames}


def _open(store: str | Store) -> Store:
    return store if isinstance(store, Store) else open_store(store)


def fit_scale_store(
    store: str | Store, domain: str, layer: str, *, split: str | None = None,
    method: Method = "pairwise", filter: float | None = None, cap: float = 80.0,
    max_points: int = DEFAULT_MAX_POINTS, plot: str | Path | None = None,
) -> FitResult:
    """Fit ``G_dscale`` of layer ``layer`` on ``domain``'s GT over ``split`` (see the module
    docstring); ``filter`` adds the fit on pixels with AbsRel_norm below it; ``plot`` writes
    the Figure-4 scatter there."""
    if filter is not None and not filter > 0:
        raise UsageError(f"--filter must be positive, got {filter}")
    s = _open(store)
    dom = s.domain(domain)
    _check_depth(dom)
    _check_layer(dom, layer)
    indices = select_frames(dom, split)
    pred = DomainImages(dom, indices, "pred", layer)
    gt = DomainImages(dom, indices, "gt")
    fit = fit_scale(pred, gt, method=method, cap=cap, max_points=max_points)
    filtered = None
    if filter is not None:
        filtered = fit_scale(pred, gt, method=method, cap=cap, max_points=max_points,
                             max_abs_rel_norm=filter)
    if plot is not None:
        from dsttrain.report import plot_scale_fit  # local: matplotlib is slow to import

        x_max = None
        if not (math.isfinite(fit.G_dscale) and fit.G_dscale > 0):  # no depth signal yet
            x_max = max(float(p.max()) for p in pred) or 1.0
        plot_scale_fit(pred, gt, fit, plot, filtered=filtered, x_max=x_max)
    return FitResult(fit, filtered, s.url, domain, split, layer, len(indices),
                     None if plot is None else str(plot))


# --------------------------------------------------------------------------------------------
# evaluate

_FRAME_COLUMNS = ("abs_rel", "sq_rel", "rmse", "rmse_log", "delta1", "delta2", "delta3",
                  "silog", "abs_rel_norm", "scale_ratio", "n_pixels")


@dataclass(frozen=True)
class EvalResult:
    """Metrics of one layer on one domain's split, and what was scored."""

    metrics: DepthMetrics
    store: str
    domain: str
    split: str | None
    layer: str
    scale_file: str | None
    G_dscale: float | None
    native_domain: str | None
    frames: int

    def row(self) -> dict[str, Any]:
        """The Table-1 row: AbsRel, AbsRel_norm, scale_ratio (± std), G_dscale, δ's."""
        m = self.metrics
        return {"AbsRel": m.abs_rel, "AbsRel_norm": m.abs_rel_norm,
                "scale_ratio": m.scale_ratio, "scale_ratio_std": m.scale_ratio_std,
                "G_dscale": self.G_dscale, "delta1": m.delta1, "delta2": m.delta2,
                "delta3": m.delta3}

    def to_dict(self) -> dict[str, Any]:
        m = self.metrics
        return {"row": self.row(), "metrics": m.to_dict(), "store": self.store,
                "domain": self.domain, "split": self.split, "layer": self.layer,
                "scale_file": self.scale_file, "G_dscale": self.G_dscale,
                "scaling": m.scaling, "crop": m.crop, "cap": m.cap,
                "native": self.native_domain is not None, "native_domain": self.native_domain,
                "frames": self.frames}

    def markdown(self) -> str:
        """The row as a Markdown table (the paper's Table 1, extended columns) plus G."""
        from dsttrain.report import MetricsRow, metrics_table  # local: matplotlib import

        scored = self.domain if self.native_domain is None else \
            f"{self.domain} (native: {self.native_domain})"
        how = (f"G_dscale = {self.G_dscale:.6g}"
               + (f" from {self.scale_file}" if self.scale_file else " (given)")
               if self.G_dscale is not None else
               "per-image median scaling" if self.metrics.scaling == "median" else "scale 1")
        table = metrics_table([MetricsRow(scored, self.layer, self.metrics)], extended=True)
        return (f"{table}\n{how}; split {self.split or 'all'}, crop {self.metrics.crop}, cap "
                f"{self.metrics.cap:g} m, {self.metrics.n_images_evaluated} of {self.frames} "
                f"frames, store {self.store}\n")


def _frame_names(domain: Domain, indices: Sequence[int]) -> list[str]:
    t = domain.frames.select(["dataset", "sequence", "frame_key"]).to_pydict()
    return [f"{t['dataset'][i]}/{t['sequence'][i]}/{t['frame_key'][i]}" for i in indices]


def _per_frame_row(p: F64, g: F64, *, scale: float, median_scaling: bool, crop: Crop,
                   cap: float) -> list[float]:
    try:
        m = evaluate_depth([p], [g], scale=scale, median_scaling=median_scaling, crop=crop,
                           cap=cap)
    except InvalidValueError as exc:
        if "has a valid GT pixel" not in str(exc):
            raise
        return [math.nan] * (len(_FRAME_COLUMNS) - 1) + [0]
    return [float(getattr(m, c)) for c in _FRAME_COLUMNS[:-1]] + [m.n_pixels]


def read_scale(path: str | Path) -> float:
    """``G_dscale`` of a ``fit.json`` (written by ``dsttrain fit-scale``)."""
    try:
        data = json.loads(Path(path).read_text())
    except FileNotFoundError as exc:
        raise MissingFileError(f"{path}: no such scale file (write one with dsttrain "
                               "fit-scale)") from exc
    except json.JSONDecodeError as exc:
        raise UsageError(f"{path}: not JSON ({exc})") from exc
    scale = data.get("G_dscale") if isinstance(data, dict) else None
    if not isinstance(scale, int | float) or isinstance(scale, bool):
        raise InvalidValueError(f"{path}: field 'G_dscale' = {scale!r}; expected a number "
                                "(a fit.json written by dsttrain fit-scale)")
    return float(scale)


class _DomainPairs:
    """(prediction, GT) of the selected frames of one domain, the last pair cached."""

    def __init__(self, domain: Domain, layer: str, indices: Sequence[int]) -> None:
        self._pred = DomainImages(domain, indices, "pred", layer)
        self._gt = DomainImages(domain, indices, "gt")
        self._cache: tuple[int, F64, F64] | None = None

    def __len__(self) -> int:
        return len(self._pred)

    def pair(self, position: int) -> tuple[F64, F64]:
        if self._cache is None or self._cache[0] != position:
            self._cache = (position, self._pred[position], self._gt[position])
        return self._cache[1], self._cache[2]


def evaluate_store(
    store: str | Store, domain: str, layer: str, *, scale_file: str | Path | None = None,
    median_scaling: bool = False, split: str | None = None, crop: Crop = "none",
    cap: float = 80.0, native: bool = False, per_frame: str | Path | None = None,
    scale: float | None = None,
) -> EvalResult:
    """Score layer ``layer`` of ``domain`` (split ``split``) against GT.

    The scale is ``G_dscale`` from ``scale_file`` (a ``fit.json``), or ``scale`` given as a
    number, or per-image median scaling (``median_scaling``) — exactly one.  ``native`` scores
    a derived domain on its source frames' pixels (module docstring); ``per_frame`` writes a
    CSV with one row of metrics per frame."""
    given = (scale_file is not None) + (scale is not None) + bool(median_scaling)
    if given != 1:
        raise UsageError("give --scale FIT_JSON or --median-scaling (exactly one)")
    if scale_file is not None:
        scale = read_scale(scale_file)
    g_scale = 1.0 if scale is None else float(scale)
    s = _open(store)
    dom = s.domain(domain)
    _check_layer(dom, layer)
    indices = select_frames(dom, split)
    names = _frame_names(dom, indices)
    native_name: str | None = None
    pairs: NativePairs | _DomainPairs
    if native:
        pairs = native_pairs(dom, layer, indices)
        native_name = pairs.native.name
    else:
        _check_depth(dom)
        pairs = _DomainPairs(dom, layer, indices)
    rows: list[list[Any]] = []

    def gts() -> Iterator[F64]:
        for k in range(len(pairs)):
            p_k, g_k = pairs.pair(k)
            if per_frame is not None:
                rows.append([indices[k], names[k], *_per_frame_row(
                    p_k, g_k, scale=g_scale, median_scaling=median_scaling, crop=crop,
                    cap=cap)])
            yield g_k

    preds = (pairs.pair(k)[0] for k in range(len(pairs)))
    m = evaluate_depth(preds, gts(), scale=g_scale, median_scaling=median_scaling, crop=crop,
                       cap=cap)
    if per_frame is not None:
        with open(per_frame, "w", newline="") as fh:
            out = csv.writer(fh)
            out.writerow(["index", "frame", *_FRAME_COLUMNS])
            out.writerows(rows)
    return EvalResult(m, s.url, domain, split, layer,
                      None if scale_file is None else str(scale_file),
                      None if median_scaling else g_scale, native_name, len(indices))
