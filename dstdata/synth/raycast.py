"""Vectorised ray–primitive intersection for the synthetic world.

Primitives (world frame, metres, z up): the ground plane ``z = 0``, axis-aligned boxes and
vertical cylinders with a top cap.  :func:`cast` returns, per ray, the distance to the nearest
hit along the unit direction, which primitive it is, the hit point, the surface normal and the
surface coordinates ``uv`` (metres) used for texturing.

Culling: when all rays share one origin (a camera or a LiDAR), rays are bucketed by azimuth
once, and each primitive only tests the rays whose azimuth falls in the primitive's azimuth
span as seen from the origin and whose elevation lies within conservative elevation bounds —
so the work is proportional to the primitives' angular area, not ``rays × primitives``.
Primitives farther than ``max_distance`` are skipped.  Rays with different origins fall back to
testing every primitive.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from dstdata.errors import ShapeError

__all__ = ["KIND_BOX", "KIND_CYLINDER", "KIND_GROUND", "KIND_MISS", "Hits", "Scene", "cast"]

KIND_MISS, KIND_GROUND, KIND_BOX, KIND_CYLINDER = -1, 0, 1, 2

#: Hits nearer than this along a ray (metres) are ignored (no self-intersection at the origin).
T_MIN = 1e-6
_AZ_BINS = 4096
_ANGLE_MARGIN = 1e-7

F64 = NDArray[np.float64]


@dataclass(frozen=True, eq=False)
class Scene:
    """Primitives at one instant.

    ``box_lo``, ``box_hi`` (M, 3) float64 corners; ``cylinders`` (C, 5) float64 rows
    ``cx, cy, radius, z0, z1``; ``ground``: whether the plane ``z = 0`` exists.
    """

    box_lo: F64
    box_hi: F64
    cylinders: F64
    ground: bool = True


@dataclass(frozen=True, eq=False)
class Hits:
    """Per-ray results, all (N,) or (N, k).

    ``distance`` float64 metres along the unit direction (``inf`` = miss); ``kind`` int8
    (``KIND_*``); ``index`` int32 primitive index within its kind (-1 for ground/miss);
    ``point`` (N, 3) world hit points (NaN on a miss); ``normal`` (N, 3) unit normals facing the
    ray (0 on a miss); ``uv`` (N, 2) surface coordinates in metres — ground: world ``x, y``;
    box faces: the two in-face axes measured from the box's low corner (x-faces ``y, z``,
    y-faces ``x, z``, z-faces ``x, y``); cylinder side: arc length and height above ``z0``.
    ``face`` int8: the axis (0, 1, 2) of the box face hit, 2 for ground and caps, 3 for a
    cylinder side, -1 on a miss.
    """

    distance: F64
    kind: NDArray[np.int8]
    index: NDArray[np.int32]
    point: F64
    normal: F64
    uv: F64
    face: NDArray[np.int8]


class _AngularCuller:
    """Buckets rays from one origin by azimuth to find the candidates of a primitive."""

    def __init__(self, d: F64) -> None:
        az = np.arctan2(d[:, 1], d[:, 0])
        self.el = np.arctan2(d[:, 2], np.hypot(d[:, 0], d[:, 1]))
        b = np.clip(((az + math.pi) * (_AZ_BINS / (2 * math.pi))).astype(np.int64), 0,
                    _AZ_BINS - 1).astype(np.int16)
        self.order = np.argsort(b, kind="stable")
        counts = np.bincount(b, minlength=_AZ_BINS)
        self.starts = np.concatenate([[0], np.cumsum(counts)])

    def _bin(self, a: float) -> int:
        return math.floor((a + math.pi) * (_AZ_BINS / (2 * math.pi)))

    def candidates(self, o: F64, lo: F64, hi: F64) -> NDArray[np.int64]:
        """Rays that may hit the box ``[lo, hi]`` (used as a bound for cylinders too)."""
        x0, y0 = lo[0] - o[0], lo[1] - o[1]
        x1, y1 = hi[0] - o[0], hi[1] - o[1]
        cx = min(max(0.0, x0), x1)
        cy = min(max(0.0, y0), y1)
        dmin = math.hypot(cx, cy)
        dmax = max(math.hypot(x, y) for x in (x0, x1) for y in (y0, y1))
        zl, zh = lo[2] - o[2], hi[2] - o[2]
        el_hi = math.atan2(zh, dmin if zh >= 0 else dmax) + _ANGLE_MARGIN
        el_lo = math.atan2(zl, dmax if zl >= 0 else dmin) - _ANGLE_MARGIN
        if dmin == 0.0:  # the origin is above/below/inside the footprint: every azimuth
            sel = self.order
        else:
            ac = math.atan2(0.5 * (y0 + y1), 0.5 * (x0 + x1))
            rel = [math.remainder(math.atan2(y, x) - ac, 2 * math.pi)
                   for x in (x0, x1) for y in (y0, y1)]
            b0 = self._bin(ac + min(rel) - _ANGLE_MARGIN)
            b1 = self._bin(ac + max(rel) + _ANGLE_MARGIN)
            n = b1 - b0 + 1
            if n >= _AZ_BINS:
                sel = self.order
            else:
                s = b0 % _AZ_BINS
                e = s + n
                st = self.starts
                if e <= _AZ_BINS:
                    sel = self.order[st[s]:st[e]]
                else:
                    sel = np.concatenate([self.order[st[s]:], self.order[:st[e - _AZ_BINS]]])
        el = self.el[sel]
        return sel[(el >= el_lo) & (el <= el_hi)]


def _box_dist2(o: F64, lo: F64, hi: F64) -> float:
    c = np.clip(o, lo, hi)
    return float(((c - o) ** 2).sum())


def cast(
    origins: NDArray[np.floating],
    directions: NDArray[np.floating],
    scene: Scene,
    *,
    max_distance: float = math.inf,
) -> Hits:
    """Intersect rays with the scene.

    ``origins`` (N, 3) or (3,) world metres; ``directions`` (N, 3), any non-zero length
    (normalised here).  Hits beyond ``max_distance`` metres are reported as misses.
    A box or cylinder that contains a ray's origin is invisible to that ray.
    """
    d = np.asarray(directions, dtype=np.float64)
    if d.ndim != 2 or d.shape[1] != 3:
        raise ShapeError(f"directions have shape {d.shape}, expected (N, 3)", actual=d.shape)
    norm = np.linalg.norm(d, axis=1)
    if d.shape[0] and not bool(np.all(norm > 0)):
        raise ShapeError("directions hold zero-length vectors; expected non-zero directions")
    d = d / norm[:, None]
    n = d.shape[0]
    o_in = np.asarray(origins, dtype=np.float64)
    if o_in.shape == (3,):
        o_all = np.broadcast_to(o_in, (n, 3))
        common: F64 | None = o_in
    elif o_in.shape == (n, 3):
        o_all = o_in
        common = o_in[0] if n and bool(np.all(o_in == o_in[0])) else None
    else:
        raise ShapeError(f"origins have shape {o_in.shape}, expected (3,) or ({n}, 3)",
                         actual=o_in.shape)

    best = np.full(n, math.inf)
    kind = np.full(n, KIND_MISS, dtype=np.int8)
    index = np.full(n, -1, dtype=np.int32)
    face = np.full(n, -1, dtype=np.int8)
    inv = 1.0 / np.where(d == 0.0, 1e-300, d)

    if scene.ground:
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.where((d[:, 2] < 0) & (o_all[:, 2] > 0), -o_all[:, 2] * inv[:, 2], math.inf)
        hit = (t > T_MIN) & (t < best)
        best[hit] = t[hit]
        kind[hit] = KIND_GROUND
        face[hit] = 2

    culler = _AngularCuller(d) if common is not None and n > 4096 else None
    lim2 = max_distance**2
    all_rays = np.arange(n)

    def rays_for(lo: F64, hi: F64) -> NDArray[np.int64] | None:
        if common is not None:
            if _box_dist2(common, lo, hi) > lim2:
                return None
            return culler.candidates(common, lo, hi) if culler is not None else all_rays
        return all_rays

    for i in range(scene.box_lo.shape[0]):
        lo, hi = scene.box_lo[i], scene.box_hi[i]
        idx = rays_for(lo, hi)
        if idx is None or idx.size == 0:
            continue
        oi = o_all[idx] if common is None else common
        t0 = (lo - oi) * inv[idx]
        t1 = (hi - oi) * inv[idx]
        tmin = np.minimum(t0, t1)
        tn = tmin.max(axis=1)
        tf = np.maximum(t0, t1).min(axis=1)
        ok = (tn <= tf) & (tn > T_MIN) & (tn < best[idx])
        if not ok.any():
            continue
        sel = idx[ok]
        best[sel] = tn[ok]
        kind[sel] = KIND_BOX
        index[sel] = i
        face[sel] = tmin[ok].argmax(axis=1).astype(np.int8)

    for i in range(scene.cylinders.shape[0]):
        cx, cy, r, z0, z1 = (float(v) for v in scene.cylinders[i])
        lo = np.array([cx - r, cy - r, z0])
        hi = np.array([cx + r, cy + r, z1])
        idx = rays_for(lo, hi)
        if idx is None or idx.size == 0:
            continue
        oi = o_all[idx] if common is None else np.broadcast_to(common, (idx.size, 3))
        di = d[idx]
        px, py = oi[:, 0] - cx, oi[:, 1] - cy
        a = di[:, 0] ** 2 + di[:, 1] ** 2
        b = px * di[:, 0] + py * di[:, 1]
        c = px * px + py * py - r * r
        disc = b * b - a * c
        with np.errstate(divide="ignore", invalid="ignore"):
            ts = np.where((disc >= 0) & (a > 0) & (c > 0), (-b - np.sqrt(disc)) / a, math.inf)
            zs = oi[:, 2] + ts * di[:, 2]
            ts = np.where((zs >= z0) & (zs <= z1), ts, math.inf)
            tc = np.where((di[:, 2] < 0) & (oi[:, 2] > z1), (z1 - oi[:, 2]) * inv[idx, 2],
                          math.inf)
            xc, yc = px + tc * di[:, 0], py + tc * di[:, 1]
            tc = np.where(xc * xc + yc * yc <= r * r, tc, math.inf)
        cap = tc < ts
        t = np.where(cap, tc, ts)
        ok = (t > T_MIN) & (t < best[idx])
        if not ok.any():
            continue
        sel = idx[ok]
        best[sel] = t[ok]
        kind[sel] = KIND_CYLINDER
        index[sel] = i
        face[sel] = np.where(cap[ok], 2, 3).astype(np.int8)

    far = best > max_distance
    best[far] = math.inf
    kind[far] = KIND_MISS
    index[far] = -1
    face[far] = -1
    return _finish(o_all, d, best, kind, index, face, scene)


def _finish(
    o: F64,
    d: F64,
    best: F64,
    kind: NDArray[np.int8],
    index: NDArray[np.int32],
    face: NDArray[np.int8],
    scene: Scene,
) -> Hits:
    n = d.shape[0]
    hit = kind != KIND_MISS
    point = np.full((n, 3), np.nan)
    point[hit] = o[hit] + d[hit] * best[hit, None]
    normal = np.zeros((n, 3))
    uv = np.zeros((n, 2))

    g = np.flatnonzero(kind == KIND_GROUND)
    normal[g, 2] = 1.0
    uv[g] = point[g, :2]

    b = np.flatnonzero(kind == KIND_BOX)
    if b.size:
        ax = face[b].astype(np.int64)
        local = point[b] - scene.box_lo[index[b]]
        normal[b, ax] = -np.sign(d[b, ax])
        s_axis = np.where(ax == 0, 1, 0)
        t_axis = np.where(ax == 2, 1, 2)
        rows = np.arange(b.size)
        uv[b, 0] = local[rows, s_axis]
        uv[b, 1] = local[rows, t_axis]

    c = np.flatnonzero(kind == KIND_CYLINDER)
    if c.size:
        cyl = scene.cylinders[index[c]]
        rx, ry = point[c, 0] - cyl[:, 0], point[c, 1] - cyl[:, 1]
        side = face[c] == 3
        rr = np.where(side, cyl[:, 2], 1.0)
        normal[c, 0] = np.where(side, rx / rr, 0.0)
        normal[c, 1] = np.where(side, ry / rr, 0.0)
        normal[c, 2] = np.where(side, 0.0, 1.0)
        uv[c, 0] = np.where(side, np.arctan2(ry, rx) * cyl[:, 2], rx)
        uv[c, 1] = np.where(side, point[c, 2] - cyl[:, 3], ry)
    return Hits(best, kind, index, point, normal, uv, face)
