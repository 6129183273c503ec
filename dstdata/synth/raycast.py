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

__all__ = [
    "KIND_BOX",
    "KIND_CYLINDER",
    "KIND_GROUND",
    "KIND_MISS",
    "Hits",
    "Scene",
    "cast",
    "cast_camera",
    "cast_pinhole",
]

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
    """Per-ray results, all (N,) or (N, 3).

    ``distance`` float64 metres along the unit direction (``inf`` = miss); ``kind`` int8
    (``KIND_*``); ``index`` int32 primitive index within its kind (-1 for ground/miss);
    ``face`` int8: the axis (0, 1, 2) of the box face hit, 2 for ground and caps, 3 for a
    cylinder side, -1 on a miss; ``point`` (N, 3) world hit points (NaN on a miss);
    ``direction`` (N, 3) unit ray directions; ``scene`` the primitives hit.
    Normals and surface coordinates are computed on demand for a subset of rays
    (:meth:`normal`, :meth:`uv`, :meth:`cos_incidence`).
    """

    distance: F64
    kind: NDArray[np.int8]
    index: NDArray[np.int32]
    face: NDArray[np.int8]
    point: F64
    direction: F64
    scene: Scene

    def normal(self, sel: NDArray[np.integer]) -> F64:
        """Unit world normals (len(sel), 3) facing the rays ``sel`` (0 on a miss)."""
        kind, face = self.kind[sel], self.face[sel]
        d = self.direction[sel]
        out = np.zeros((len(sel), 3))
        for a in range(3):
            on = (kind == KIND_BOX) & (face == a)
            out[:, a] = np.where(on, -np.sign(d[:, a]), 0.0)
        out[:, 2] = np.where((kind == KIND_GROUND) | ((kind == KIND_CYLINDER) & (face == 2)),
                             1.0, out[:, 2])
        side = np.flatnonzero((kind == KIND_CYLINDER) & (face == 3))
        if side.size:
            cyl = self.scene.cylinders[self.index[sel][side]]
            p = self.point[sel[side]]
            out[side, 0] = (p[:, 0] - cyl[:, 0]) / cyl[:, 2]
            out[side, 1] = (p[:, 1] - cyl[:, 1]) / cyl[:, 2]
        return out

    def cos_incidence(self, sel: NDArray[np.integer]) -> F64:
        """``|direction · normal|`` (len(sel),) of rays ``sel``."""
        return np.abs(np.einsum("ij,ij->i", self.direction[sel], self.normal(sel)))

    def uv(self, sel: NDArray[np.integer]) -> tuple[F64, F64]:
        """Surface coordinates ``(s, t)`` in metres of rays ``sel`` — ground: world ``x, y``;
        box faces: the two in-face axes measured from the box's low corner (x-faces ``y, z``,
        y-faces ``x, z``, z-faces ``x, y``); cylinder side: arc length and height above
        ``z0``; cylinder cap: ``x, y`` from the axis."""
        kind, face, index = self.kind[sel], self.face[sel], self.index[sel]
        p = self.point[sel]
        s, t = p[:, 0].copy(), p[:, 1].copy()
        b = np.flatnonzero(kind == KIND_BOX)
        if b.size:
            local = p[b] - self.scene.box_lo[index[b]]
            ax = face[b]
            s[b] = np.where(ax == 0, local[:, 1], local[:, 0])
            t[b] = np.where(ax == 2, local[:, 1], local[:, 2])
        c = np.flatnonzero(kind == KIND_CYLINDER)
        if c.size:
            cyl = self.scene.cylinders[index[c]]
            rx, ry = p[c, 0] - cyl[:, 0], p[c, 1] - cyl[:, 1]
            side = face[c] == 3
            s[c] = np.where(side, np.arctan2(ry, rx) * cyl[:, 2], rx)
            t[c] = np.where(side, p[c, 2] - cyl[:, 3], ry)
        return s, t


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


#: Largest spread (metres) of per-ray origins still culled as if from their mean.
_CULL_SPREAD_M = 5.0


def _box_dist2(o: F64, lo: F64, hi: F64) -> float:
    c = np.clip(o, lo, hi)
    return float(((c - o) ** 2).sum())


class _Accum:
    """Nearest-hit buffers (any shape, updated through views) and the ray arrays."""

    def __init__(self, shape: tuple[int, ...]) -> None:
        self.best = np.full(shape, math.inf)
        self.kind = np.full(shape, KIND_MISS, dtype=np.int8)
        self.index = np.full(shape, -1, dtype=np.int32)
        self.face = np.full(shape, -1, dtype=np.int8)


def _slab(
    lo: F64, hi: F64, o: tuple[F64 | float, ...], inv: tuple[F64, F64, F64],
    best: F64,
) -> tuple[NDArray[np.bool_], F64, NDArray[np.int8]] | None:
    """Slab test of the box ``[lo, hi]``: the mask of rays whose nearest hit so far it beats,
    the hit distances and face axes (for the masked rays).  Works on 1-D arrays or 2-D views."""
    tmins = []
    tf: F64 | None = None
    for a in range(3):
        t0 = (lo[a] - o[a]) * inv[a]
        t1 = (hi[a] - o[a]) * inv[a]
        tmins.append(np.minimum(t0, t1))
        tmax = np.maximum(t0, t1)
        tf = tmax if tf is None else np.minimum(tf, tmax)
    tn = np.maximum(np.maximum(tmins[0], tmins[1]), tmins[2])
    ok = (tn <= tf) & (tn > T_MIN) & (tn < best)
    if not ok.any():
        return None
    tx, ty, tz = tmins[0][ok], tmins[1][ok], tmins[2][ok]
    axis = np.where((tx >= ty) & (tx >= tz), 0, np.where(ty >= tz, 1, 2)).astype(np.int8)
    return ok, tn[ok], axis


def _cylinder(
    cyl: F64, o: tuple[F64 | float, ...], d: tuple[F64, F64, F64], best: F64
) -> tuple[NDArray[np.bool_], F64, NDArray[np.int8]] | None:
    """Vertical cylinder ``cx, cy, r, z0, z1`` with its top cap; as :func:`_slab`."""
    cx, cy, r, z0, z1 = (float(v) for v in cyl)
    dx, dy, dz = d
    px, py = o[0] - cx, o[1] - cy
    a = dx * dx + dy * dy
    b = px * dx + py * dy
    c = px * px + py * py - r * r
    disc = b * b - a * c
    with np.errstate(divide="ignore", invalid="ignore"):
        ts = np.where((disc >= 0) & (a > 0) & (c > 0), (-b - np.sqrt(disc)) / a, math.inf)
        zs = o[2] + ts * dz
        ts = np.where((zs >= z0) & (zs <= z1), ts, math.inf)
        tc = np.where((dz < 0) & (np.asarray(o[2]) > z1), (z1 - o[2]) / dz, math.inf)
        xc, yc = px + tc * dx, py + tc * dy
        tc = np.where(xc * xc + yc * yc <= r * r, tc, math.inf)
    cap = tc < ts
    t = np.where(cap, tc, ts)
    ok = (t > T_MIN) & (t < best)
    if not ok.any():
        return None
    return ok, t[ok], np.where(cap[ok], 2, 3).astype(np.int8)


def _store(acc_views: tuple[F64, NDArray[np.int8], NDArray[np.int32], NDArray[np.int8]],
           res: tuple[NDArray[np.bool_], F64, NDArray[np.int8]], kind: int, i: int) -> None:
    best, kd, index, face = acc_views
    ok, t, ax = res
    best[ok] = t
    kd[ok] = kind
    index[ok] = i
    face[ok] = ax


def _ground(acc: _Accum, oz: F64 | float, dz: F64) -> None:
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where((dz < 0) & (np.asarray(oz) > 0), -oz / dz, math.inf)
    hit = (t > T_MIN) & (t < acc.best)
    acc.best[hit] = t[hit]
    acc.kind[hit] = KIND_GROUND
    acc.face[hit] = 2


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
        common: F64 | None = o_in
    elif o_in.shape == (n, 3):
        common = o_in[0] if n and bool(np.all(o_in == o_in[0])) else None
    else:
        raise ShapeError(f"origins have shape {o_in.shape}, expected (3,) or ({n}, 3)",
                         actual=o_in.shape)
    o_all = np.broadcast_to(o_in, (n, 3)) if o_in.ndim == 1 else o_in
    dc = (np.ascontiguousarray(d[:, 0]), np.ascontiguousarray(d[:, 1]),
          np.ascontiguousarray(d[:, 2]))
    inv = tuple(1.0 / np.where(c == 0.0, 1e-300, c) for c in dc)
    acc = _Accum((n,))
    oc = tuple(o_all[:, a] for a in range(3))
    if scene.ground:
        _ground(acc, oc[2], dc[2])

    # Culling from one origin; rays from origins within cull_r of cull_o (a LiDAR moving during
    # its sweep) are culled against each primitive grown by cull_r, which keeps every ray that
    # can hit it (its hit p seen from cull_o lies at p − δ, inside the grown box).
    cull_o, cull_r = common, 0.0
    if common is None and n > 4096:
        mean = o_all.mean(axis=0)
        spread = float(np.sqrt(((o_all - mean) ** 2).sum(axis=1).max()))
        if spread <= _CULL_SPREAD_M:
            cull_o, cull_r = mean, spread
    culler = _AngularCuller(d) if cull_o is not None and n > 4096 else None
    lim2 = max_distance**2

    def rays_for(lo: F64, hi: F64) -> NDArray[np.int64] | None:
        if cull_o is not None:
            if cull_r:
                lo, hi = lo - cull_r, hi + cull_r
            if _box_dist2(cull_o, lo, hi) > lim2:
                return None
            if culler is not None:
                return culler.candidates(cull_o, lo, hi)
        return None if n == 0 else np.arange(n)

    def run(i: int, idx: NDArray[np.int64], kind: int, cyl: F64 | None,
            lo: F64, hi: F64) -> None:
        oi = tuple(common) if common is not None else tuple(c[idx] for c in oc)
        if cyl is None:
            res = _slab(lo, hi, oi, (inv[0][idx], inv[1][idx], inv[2][idx]),
                        acc.best[idx])
        else:
            res = _cylinder(cyl, oi, (dc[0][idx], dc[1][idx], dc[2][idx]), acc.best[idx])
        if res is not None:
            ok = res[0]
            sel = idx[ok]
            acc.best[sel] = res[1]
            acc.kind[sel] = kind
            acc.index[sel] = i
            acc.face[sel] = res[2]

    for i in range(scene.box_lo.shape[0]):
        lo, hi = scene.box_lo[i], scene.box_hi[i]
        idx = rays_for(lo, hi)
        if idx is not None and idx.size:
            run(i, idx, KIND_BOX, None, lo, hi)
    for i in range(scene.cylinders.shape[0]):
        cyl = scene.cylinders[i]
        lo, hi = _cyl_bounds(cyl)
        idx = rays_for(lo, hi)
        if idx is not None and idx.size:
            run(i, idx, KIND_CYLINDER, cyl, lo, hi)
    return _finish(oc, dc, acc, scene, max_distance, d)


def _cyl_bounds(cyl: F64) -> tuple[F64, F64]:
    cx, cy, r, z0, z1 = (float(v) for v in cyl)
    return np.array([cx - r, cy - r, z0]), np.array([cx + r, cy + r, z1])


_EDGES = np.array([(0, 1), (2, 3), (4, 5), (6, 7), (0, 2), (1, 3), (4, 6), (5, 7),
                   (0, 4), (1, 5), (2, 6), (3, 7)])
_NEAR = 1e-6


def _span(lo: F64, hi: F64, cmin: F64, cmax: F64) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """For M intervals ``[lo, hi]`` (M,) and N grid lines whose coordinate ranges over
    ``[cmin, cmax]`` (N,), the first and last line (inclusive, −1 = none) that meet each
    interval, widened by one line each side (clipped)."""
    n = cmin.shape[0]
    hit = (cmax[None, :] >= lo[:, None]) & (cmin[None, :] <= hi[:, None])
    anyhit = hit.any(axis=1)
    first = np.maximum(np.argmax(hit, axis=1) - 1, 0)
    last = np.minimum(n - np.argmax(hit[:, ::-1], axis=1), n - 1)
    return np.where(anyhit, first, -1), np.where(anyhit, last, -1)


def _pixel_rects(
    lo: F64, hi: F64, o: F64, r: F64, grid: tuple[F64, F64, F64, F64],
) -> NDArray[np.int64]:
    """Pixel rectangles ``(c0, c1, r0, r1)`` (inclusive, −1 = not visible) (M, 4) that
    contain every pixel whose ray can meet boxes ``lo, hi`` (M, 3): the box is clipped at the
    camera's near plane and its clipped vertices projected to normalised coordinates (the
    projection of a convex box is the hull of those, inside their bounding box); a pixel
    column can meet it only if its rays' ``x/z`` range (``grid`` = per-column min, max of
    ``x/z`` (W,), per-row min, max of ``y/z`` (H,)) meets the box's, and likewise for rows
    — which holds for any lens, not only a pinhole — plus a one-pixel margin."""
    m = lo.shape[0]
    out = np.full((m, 4), -1, dtype=np.int64)
    if m == 0:
        return out
    bits = np.array([[(k >> a) & 1 for a in range(3)] for k in range(8)], dtype=bool)
    corners = np.where(bits[None], hi[:, None, :], lo[:, None, :])  # (M, 8, 3)
    pc = (corners - o) @ r  # camera frame: R^T (p - o)
    za, zb = pc[:, _EDGES[:, 0], 2], pc[:, _EDGES[:, 1], 2]
    cross = (za - _NEAR) * (zb - _NEAR) < 0
    with np.errstate(divide="ignore", invalid="ignore"):
        f = np.where(cross, (_NEAR - za) / (zb - za), 0.0)
    pe = pc[:, _EDGES[:, 0]] + f[..., None] * (pc[:, _EDGES[:, 1]] - pc[:, _EDGES[:, 0]])
    pts = np.concatenate([pc, pe], axis=1)  # (M, 20, 3)
    valid = np.concatenate([pc[..., 2] > _NEAR, cross], axis=1)
    z = np.where(valid, np.maximum(pts[..., 2], _NEAR), 1.0)
    x = np.where(valid, pts[..., 0] / z, np.nan)
    y = np.where(valid, pts[..., 1] / z, np.nan)
    anyv: NDArray[np.bool_] = np.asarray(valid.any(axis=1))
    with np.errstate(invalid="ignore"):
        xmin = np.nanmin(np.where(anyv[:, None], x, 0.0), axis=1)
        xmax = np.nanmax(np.where(anyv[:, None], x, 0.0), axis=1)
        ymin = np.nanmin(np.where(anyv[:, None], y, 0.0), axis=1)
        ymax = np.nanmax(np.where(anyv[:, None], y, 0.0), axis=1)
    c0, c1 = _span(xmin, xmax, grid[0], grid[1])
    r0, r1 = _span(ymin, ymax, grid[2], grid[3])
    vis = anyv & (c0 >= 0) & (r0 >= 0)
    inside = np.all((o >= lo) & (o <= hi), axis=1)
    vis &= ~inside
    out[vis] = np.stack([c0, c1, r0, r1], axis=1)[vis]
    return out


def cast_pinhole(
    origin: F64,
    world_R_camera: F64,
    intrinsics: tuple[float, float, float, float, int, int],
    scene: Scene,
    *,
    max_distance: float = math.inf,
) -> tuple[Hits, F64, F64]:
    """Cast one ray per pixel centre of a pinhole camera: ray ``(u, v)`` is
    ``world_R_camera · K⁻¹ [u, v, 1]`` from ``origin`` (3,), for integer ``u, v``.

    ``intrinsics`` = ``(fx, fy, cx, cy, width, height)``.  Returns what
    :func:`cast_camera` returns for the rays ``x/z = (u - cx)/fx``, ``y/z = (v - cy)/fy``.
    """
    fx, fy, cx, cy, w, h = intrinsics
    xs = (np.arange(w, dtype=np.float64) - cx) / fx
    ys = (np.arange(h, dtype=np.float64) - cy) / fy
    return cast_camera(origin, world_R_camera, np.broadcast_to(xs[None, :], (h, w)),
                       np.broadcast_to(ys[:, None], (h, w)), scene, max_distance=max_distance)


def cast_camera(
    origin: F64,
    world_R_camera: F64,
    x_over_z: F64,
    y_over_z: F64,
    scene: Scene,
    *,
    max_distance: float = math.inf,
) -> tuple[Hits, F64, F64]:
    """Cast one ray per pixel of a camera of any lens: pixel ``(row, col)`` looks along
    ``world_R_camera · [x_over_z, y_over_z, 1]`` (camera frame: OpenCV) from ``origin`` (3,).

    ``x_over_z``, ``y_over_z``: ``(H, W)`` normalised ray coordinates of each pixel (for a
    pinhole ``(u - cx)/fx`` and ``(v - cy)/fy``; for a distorted lens its undistorted pixel
    centres).  Returns the hits (N = H·W rays in row-major pixel order), the unit world
    directions (N, 3) and ``1 / |[x/z, y/z, 1]|`` (N,), the factor that turns a distance
    along the ray into z-depth.  Each primitive only tests the pixels of a rectangle that
    holds every ray that can meet it, nearest primitive first, and is skipped where
    everything in that rectangle is already nearer.
    """
    xn = np.asarray(x_over_z, dtype=np.float64)
    yn = np.asarray(y_over_z, dtype=np.float64)
    if xn.ndim != 2 or xn.shape != yn.shape:
        raise ShapeError(f"ray grids {xn.shape} and {yn.shape}, expected two equal (H, W)",
                         actual=(xn.shape, yn.shape))
    h, w = xn.shape
    rmat = np.asarray(world_R_camera, dtype=np.float64)
    o = np.asarray(origin, dtype=np.float64)
    inv_norm = 1.0 / np.sqrt(xn**2 + yn**2 + 1.0)
    d = tuple((rmat[a, 0] * xn + rmat[a, 1] * yn + rmat[a, 2]) * inv_norm for a in range(3))
    inv = tuple(1.0 / np.where(c == 0.0, 1e-300, c) for c in d)
    acc = _Accum((h, w))
    if scene.ground:
        _ground(acc, float(o[2]), d[2])
    oc = (float(o[0]), float(o[1]), float(o[2]))
    cyl_lo = np.array([_cyl_bounds(c)[0] for c in scene.cylinders]).reshape(-1, 3)
    cyl_hi = np.array([_cyl_bounds(c)[1] for c in scene.cylinders]).reshape(-1, 3)
    all_lo = np.concatenate([scene.box_lo, cyl_lo])
    all_hi = np.concatenate([scene.box_hi, cyl_hi])
    grid = (xn.min(axis=0), xn.max(axis=0), yn.min(axis=1), yn.max(axis=1))
    rects = _pixel_rects(all_lo, all_hi, o, rmat, grid)
    dist = np.sqrt(((np.clip(o, all_lo, all_hi) - o) ** 2).sum(axis=1))
    n_box = scene.box_lo.shape[0]
    for j in np.argsort(dist, kind="stable"):
        c0, c1, r0, r1 = (int(v) for v in rects[j])
        if c0 < 0 or dist[j] > max_distance:
            continue
        win = (slice(r0, r1 + 1), slice(c0, c1 + 1))
        best = acc.best[win]
        if float(best.max()) < dist[j]:
            continue  # occluded everywhere in its rectangle
        views = (best, acc.kind[win], acc.index[win], acc.face[win])
        if j < n_box:
            res = _slab(all_lo[j], all_hi[j], oc,
                        (inv[0][win], inv[1][win], inv[2][win]), best)
            if res is not None:
                _store(views, res, KIND_BOX, int(j))
        else:
            k = int(j) - n_box
            res = _cylinder(scene.cylinders[k], oc, (d[0][win], d[1][win], d[2][win]), best)
            if res is not None:
                _store(views, res, KIND_CYLINDER, k)
    flat = _Accum((0,))
    flat.best, flat.kind = acc.best.ravel(), acc.kind.ravel()
    flat.index, flat.face = acc.index.ravel(), acc.face.ravel()
    dflat = (d[0].ravel(), d[1].ravel(), d[2].ravel())
    hits = _finish(oc, dflat, flat, scene, max_distance)
    return hits, hits.direction, inv_norm.ravel()


def _finish(
    o: tuple[F64 | float, ...],
    d: tuple[F64, F64, F64],
    acc: _Accum,
    scene: Scene,
    max_distance: float,
    direction: F64 | None = None,
) -> Hits:
    best, kind, index, face = acc.best, acc.kind, acc.index, acc.face
    far = best > max_distance
    if far.any():
        best[far] = math.inf
        kind[far] = KIND_MISS
        index[far] = -1
        face[far] = -1
    n = best.shape[0]
    miss = kind == KIND_MISS
    point = np.empty((n, 3))
    tt = np.where(miss, 0.0, best)
    for a in range(3):
        point[:, a] = o[a] + d[a] * tt
    point[miss] = np.nan
    if direction is None:
        direction = np.stack(d, axis=1)
    return Hits(best, kind, index, face, point, direction, scene)
