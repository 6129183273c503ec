"""The procedural driving world: analytic primitives, exact ground truth, any pinhole camera.

World frame: z up, the road runs along +x, y to the left, the road surface is ``z = 0``.
A world is a list of primitives — the ground plane (road between ``|y| < road half width``
with lane markings, sidewalk outside), axis-aligned boxes (buildings, vehicle parts) and
vertical cylinders (poles) — plus a texture bank; the sky is what no ray hits.
Vehicles (boxes sharing an instance id) may move at a constant velocity; with ``wrap_x`` set
they wrap around the world's x range, so traffic density stays constant over long drives.

:meth:`World.generate` lays out a street deterministically from a seed;
:meth:`World.render` gives RGB, exact z-depth, Cityscapes trainIds and instance ids of a
camera; :meth:`World.scan` gives a multi-beam LiDAR sweep.  Everything is a pure function of
the world, the pose and the time ``t_s`` (seconds on the world's clock).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from dstdata.errors import InvalidValueError
from dstdata.lens import project_distorted, undistort
from dstdata.synth import raycast as rc
from dstdata.synth.recording import CameraSpec, LidarSpec
from dstdata.synth.textures import (
    AMBIENT,
    SUN,
    Material,
    TextureBank,
    lambert,
    shade,
    sky_colour,
    to_uint8,
)
from dstdata.types import Pose

__all__ = [
    "BUILDING",
    "CAR",
    "POLE",
    "ROAD",
    "SIDEWALK",
    "SKY",
    "TRUCK",
    "Box",
    "LaneLine",
    "Pole",
    "RayHits",
    "Road",
    "World",
]

log = logging.getLogger(__name__)

# Cityscapes trainIds.
ROAD, SIDEWALK, BUILDING, POLE, SKY, CAR, TRUCK = 0, 1, 2, 5, 10, 13, 14

F64 = NDArray[np.float64]
_LIDAR_INTENSITY = {ROAD: 0.12, SIDEWALK: 0.22, BUILDING: 0.35, POLE: 0.55, CAR: 0.45,
                    TRUCK: 0.5}


@dataclass(frozen=True)
class Box:
    """An axis-aligned box from ``lo`` to ``hi`` (world metres at ``t = 0``).

    ``semantic`` trainId; ``material`` a :class:`~dstdata.synth.textures.Material`;
    ``colour`` base RGB in ``[0, 1]``; ``instance`` vehicle id (0 = none); ``velocity``
    m/s (boxes of one instance must share it); ``roof`` the material of its top face
    (``None`` = same as the sides).
    """

    lo: tuple[float, float, float]
    hi: tuple[float, float, float]
    semantic: int = BUILDING
    material: int = Material.PLASTER
    colour: tuple[float, float, float] = (0.7, 0.65, 0.6)
    instance: int = 0
    velocity: tuple[float, float, float] = (0.0, 0.0, 0.0)
    roof: int | None = None

    def __post_init__(self) -> None:
        lo, hi = self.lo, self.hi
        if len(lo) != 3 or len(hi) != 3 or not all(
            math.isfinite(a) and math.isfinite(b) and a < b for a, b in zip(lo, hi, strict=True)
        ):
            raise InvalidValueError(
                f"Box lo={self.lo} hi={self.hi}: expected finite 3-vectors with lo < hi on "
                "every axis"
            )


@dataclass(frozen=True)
class Pole:
    """A vertical cylinder of ``radius`` metres standing on the road plane at ``(x, y)``."""

    x: float
    y: float
    radius: float = 0.12
    height: float = 6.0
    colour: tuple[float, float, float] = (0.5, 0.5, 0.52)


@dataclass(frozen=True)
class LaneLine:
    """A painted line along x at lateral position ``y`` (m), ``width`` (m); dashed with
    ``dash`` metres of paint every ``period`` metres (``period = 0``: solid)."""

    y: float
    width: float = 0.15
    dash: float = 3.0
    period: float = 0.0


@dataclass(frozen=True)
class Road:
    """The ground: road where ``|y| < half_width`` (trainId 0, lane markings count as road),
    sidewalk elsewhere (trainId 1)."""

    half_width: float = 9.5
    lines: tuple[LaneLine, ...] = ()
    asphalt: tuple[float, float, float] = (0.3, 0.3, 0.31)
    sidewalk: tuple[float, float, float] = (0.62, 0.6, 0.57)


@dataclass(frozen=True, eq=False)
class RayHits:
    """What rays hit: ``distance`` (N,) float64 metres along the unit direction (inf = miss);
    ``semantic`` (N,) uint8 trainId (10 = sky/miss); ``instance`` (N,) uint16 (0 = none);
    ``point_world`` (N, 3) float64 (NaN on a miss); plus the raw :class:`raycast.Hits`
    (``raw``: primitive kind/index, normals, surface coordinates) for shading."""

    distance: F64
    semantic: NDArray[np.uint8]
    instance: NDArray[np.uint16]
    point_world: F64
    raw: rc.Hits


@dataclass(frozen=True, eq=False)
class World:
    """A scene: ground (``road``; ``None`` = no ground plane), ``boxes``, ``poles``.

    ``seed`` seeds the textures; ``wrap_x`` ``(x_min, x_max)`` makes moving vehicles wrap
    around that x range; ``ego_lane_y`` is where :func:`dstdata.synth.drive.record_drive`
    drives.  Construct directly for hand-made test scenes, or with :meth:`generate`.
    """

    boxes: tuple[Box, ...] = ()
    poles: tuple[Pole, ...] = ()
    road: Road | None = field(default_factory=Road)
    seed: int = 0
    wrap_x: tuple[float, float] | None = None
    ego_lane_y: float = -1.75
    textures: TextureBank = field(init=False, repr=False)
    _lo: F64 = field(init=False, repr=False)
    _hi: F64 = field(init=False, repr=False)
    _vel: F64 = field(init=False, repr=False)
    _anchor: F64 = field(init=False, repr=False)
    _cyl: F64 = field(init=False, repr=False)
    _sem: NDArray[np.uint8] = field(init=False, repr=False)
    _inst: NDArray[np.uint16] = field(init=False, repr=False)
    _mat: NDArray[np.int16] = field(init=False, repr=False)
    _roof: NDArray[np.int16] = field(init=False, repr=False)
    _col: NDArray[np.float32] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        boxes = tuple(self.boxes)
        poles = tuple(self.poles)
        object.__setattr__(self, "boxes", boxes)
        object.__setattr__(self, "poles", poles)
        set_ = object.__setattr__
        set_(self, "textures", TextureBank.generate(self.seed))
        set_(self, "_lo", np.array([b.lo for b in boxes], dtype=np.float64).reshape(-1, 3))
        set_(self, "_hi", np.array([b.hi for b in boxes], dtype=np.float64).reshape(-1, 3))
        set_(self, "_vel", np.array([b.velocity for b in boxes], dtype=np.float64).reshape(-1, 3))
        set_(self, "_sem", np.array([b.semantic for b in boxes], dtype=np.uint8))
        set_(self, "_inst", np.array([b.instance for b in boxes], dtype=np.uint16))
        set_(self, "_mat", np.array([b.material for b in boxes], dtype=np.int16))
        set_(self, "_roof", np.array([b.material if b.roof is None else b.roof for b in boxes],
                                     dtype=np.int16))
        set_(self, "_col", np.array([b.colour for b in boxes], dtype=np.float32).reshape(-1, 3))
        # Each instance moves (and wraps) as one: anchor = its lowest x at t = 0.
        anchor = self._lo[:, 0].copy()
        for inst in np.unique(self._inst[self._inst > 0]):
            m = self._inst == inst
            if not np.all(self._vel[m] == self._vel[m][0]):
                raise InvalidValueError(
                    f"vehicle instance {int(inst)}: its boxes have different velocities "
                    f"{self._vel[m].tolist()}; expected one velocity per instance"
                )
            anchor[m] = self._lo[m, 0].min()
        set_(self, "_anchor", anchor)
        set_(self, "_cyl", np.array([[p.x, p.y, p.radius, 0.0, p.height] for p in poles],
                                    dtype=np.float64).reshape(-1, 5))
        if self.wrap_x is not None and not self.wrap_x[0] < self.wrap_x[1]:
            raise InvalidValueError(f"World wrap_x={self.wrap_x}, expected (x_min, x_max) with "
                                    "x_min < x_max")

    # ------------------------------------------------------------------ construction
    @classmethod
    def generate(
        cls,
        seed: int,
        *,
        length_m: float = 400.0,
        n_parked: int = 30,
        n_moving: int = 12,
        oncoming_share: float | None = None,
        lead: tuple[float, float] | None = None,
    ) -> World:
        """A straight street ``length_m`` long (x from 0), deterministic for ``seed``.

        Four lanes (ego's lane centred at y = -1.75 m, a second same-direction lane at
        -5.25 m, oncoming lanes at +1.75 and +5.25 m), parking strips, sidewalks, building
        blocks and poles on both sides from 150 m before to 150 m after the street;
        ``n_parked`` parked cars and ``n_moving`` moving cars and trucks (in every lane but
        the ego's, so the ego never drives into one).  ``oncoming_share`` in ``[0, 1]`` puts
        that share of the moving vehicles in the oncoming lanes (split between them, the
        rest in the same-direction lane; None: round robin over the three lanes, a third
        same-direction).  ``lead = (x_m, speed_mps)`` adds one car in the ego's lane, its
        rear at ``x = x_m`` at ``t = 0``, driving ``+x`` at ``speed_mps`` (at the ego's speed
        it keeps its distance: the self-supervised loss's classic failure, a moving car that
        looks static).  The layout drawn without these options is unchanged by them.
        """
        if length_m <= 0 or n_parked < 0 or n_moving < 0:
            raise InvalidValueError(
                f"World.generate(length_m={length_m}, n_parked={n_parked}, n_moving={n_moving}):"
                " expected length_m > 0 and non-negative counts"
            )
        if oncoming_share is not None and not 0.0 <= oncoming_share <= 1.0:
            raise InvalidValueError(
                f"World.generate(oncoming_share={oncoming_share}): expected a share in [0, 1]")
        if lead is not None and not (math.isfinite(lead[0]) and math.isfinite(lead[1])
                                     and lead[1] >= 0):
            raise InvalidValueError(
                f"World.generate(lead={lead}): expected (x metres, speed m/s >= 0), finite")
        rng = np.random.default_rng(seed)
        margin = 150.0
        x0, x1 = -margin, length_m + margin
        boxes = _buildings(rng, x0, x1)
        poles = _poles(rng, x0, x1)
        boxes += _vehicles(rng, x0, x1, length_m, n_parked, n_moving, oncoming_share)
        if lead is not None:
            inst = 1 + max((b.instance for b in boxes), default=0)
            boxes += _vehicle(rng, inst, float(lead[0]), -0.5 * _LANE, 1.0, False,
                              (float(lead[1]), 0.0, 0.0))
        return cls(boxes=tuple(boxes), poles=tuple(poles), road=_street(), seed=seed,
                   wrap_x=(x0, x1), ego_lane_y=-0.5 * _LANE)

    # ------------------------------------------------------------------ queries
    def moving_flags(self) -> dict[int, bool]:
        """``{instance id: moves}`` for every vehicle instance, in increasing id order."""
        out: dict[int, bool] = {}
        for inst in np.unique(self._inst[self._inst > 0]):
            m = self._inst == inst
            out[int(inst)] = bool(np.any(self._vel[m] != 0.0))
        return out

    def instance_positions(self, t_s: float) -> dict[int, tuple[float, float, float]]:
        """Centre of each vehicle instance's boxes at time ``t_s`` (world metres)."""
        lo, hi = self._boxes_at(t_s)
        out: dict[int, tuple[float, float, float]] = {}
        for inst in np.unique(self._inst[self._inst > 0]):
            m = self._inst == inst
            c = 0.5 * (lo[m].min(axis=0) + hi[m].max(axis=0))
            out[int(inst)] = (float(c[0]), float(c[1]), float(c[2]))
        return out

    def _boxes_at(self, t_s: float) -> tuple[F64, F64]:
        shift = self._vel * float(t_s)
        if self.wrap_x is not None and shift.size:
            x0, x1 = self.wrap_x
            a = self._anchor
            moved = np.any(self._vel != 0, axis=1)
            new = x0 + np.mod(a + shift[:, 0] - x0, x1 - x0)
            shift[:, 0] = np.where(moved, new - a, 0.0)
        return self._lo + shift, self._hi + shift

    def _scene(self, t_s: float, *, static_only: bool = False) -> rc.Scene:
        lo, hi = self._boxes_at(t_s)
        if static_only:
            keep = ~np.any(self._vel != 0.0, axis=1)
            lo, hi = lo[keep], hi[keep]
        return rc.Scene(lo, hi, self._cyl, ground=self.road is not None)

    def raycast(
        self,
        origins_world: NDArray[np.floating],
        directions_world: NDArray[np.floating],
        t_s: float,
        *,
        max_distance: float = math.inf,
    ) -> RayHits:
        """Cast rays at time ``t_s``: origins (N, 3) or (3,), directions (N, 3) (any length).

        ``distance`` is measured along the unit direction; see :class:`RayHits`.
        """
        raw = rc.cast(origins_world, directions_world, self._scene(t_s),
                      max_distance=max_distance)
        return self._label(raw)

    def _label(self, raw: rc.Hits) -> RayHits:
        n = raw.distance.shape[0]
        sem = np.full(n, SKY, dtype=np.uint8)
        inst = np.zeros(n, dtype=np.uint16)
        g = raw.kind == rc.KIND_GROUND
        if self.road is not None:
            on_road = np.abs(raw.point[g, 1]) < self.road.half_width
            sem[g] = np.where(on_road, ROAD, SIDEWALK)
        b = np.flatnonzero(raw.kind == rc.KIND_BOX)
        sem[b] = self._sem[raw.index[b]]
        inst[b] = self._inst[raw.index[b]]
        sem[raw.kind == rc.KIND_CYLINDER] = POLE
        return RayHits(raw.distance, sem, inst, raw.point, raw)

    def lane_paint(self, x: F64, y: F64, footprint_m: F64) -> NDArray[np.float32]:
        """Lane-marking coverage in ``[0, 1]`` at road points ``(x, y)`` (N,), box-filtered
        over the pixel ``footprint_m`` (N,) so thin lines do not alias."""
        paint = np.zeros(x.shape, dtype=np.float32)
        if self.road is None or not self.road.lines:
            return paint
        fp = np.maximum(footprint_m, 1e-4)
        lines = sorted(self.road.lines, key=lambda ln: ln.y)
        ys = np.array([ln.y for ln in lines])
        reach = max(0.5 * ln.width for ln in lines) + fp
        # Candidates: points within reach of their nearest line (one pass over all points).
        j = np.clip(np.searchsorted(ys, y), 1, len(ys) - 1) if len(ys) > 1 else None
        if j is None:
            near_any = np.abs(y - ys[0]) < reach
        else:
            near_any = np.minimum(np.abs(y - ys[j - 1]), np.abs(y - ys[j])) < reach
        cand = np.flatnonzero(near_any)
        if cand.size == 0:
            return paint
        xc, yc, fc = x[cand], y[cand], fp[cand]
        pc = np.zeros(cand.size, dtype=np.float32)
        for ln in lines:
            dy = np.abs(yc - ln.y)
            near = np.flatnonzero(dy < 0.5 * ln.width + fc)
            if near.size == 0:
                continue
            f = fc[near]
            across = np.clip((0.5 * ln.width - dy[near]) / f + 0.5, 0.0, 1.0)
            if ln.period > 0:
                ph = np.mod(xc[near], ln.period)
                along = np.clip(np.minimum(ph, ln.dash - ph) / f + 0.5, 0.0, 1.0)
                across = across * np.where(ph < ln.dash, along, 0.0)
            pc[near] = np.maximum(pc[near], across.astype(np.float32))
        paint[cand] = pc
        return paint

    def _colour(self, hits: RayHits, pixel_angle: float) -> NDArray[np.float32]:
        """RGB (N, 3) float32 of camera rays with their ``hits``."""
        raw = hits.raw
        n = raw.distance.shape[0]
        kind, index, face = raw.kind, raw.index, raw.face
        # One code per ray: kind · 16 + material (rays of one code share kind and material);
        # the sky gets code -1.
        code = np.full(n, -1, dtype=np.int16)
        if self.road is not None:
            g = kind == rc.KIND_GROUND
            code[g] = np.where(hits.semantic[g] == ROAD, Material.ASPHALT, Material.SIDEWALK)
        b = np.flatnonzero(kind == rc.KIND_BOX)
        if b.size:
            ib = index[b]
            code[b] = 16 * rc.KIND_BOX + np.where(face[b] == 2, self._roof[ib], self._mat[ib])
        code[kind == rc.KIND_CYLINDER] = 16 * rc.KIND_CYLINDER + Material.METAL
        rgb = np.empty((n, 3), dtype=np.float32)
        counts = np.bincount(code + 1, minlength=1)
        log2_pa = math.log2(pixel_angle)
        pole_colours = np.array([p.colour for p in self.poles], dtype=np.float32).reshape(-1, 3)
        for c in np.flatnonzero(counts):
            idx = np.flatnonzero(code == int(c) - 1)
            mat = (int(c) - 1) % 16
            if c == 0:
                rgb[idx] = sky_colour(self.textures, raw.direction[idx], pixel_angle)
                continue
            k = kind[idx[0]]
            if k == rc.KIND_CYLINDER:
                nrm = raw.normal(idx)
                cos_inc = np.abs(np.einsum("ij,ij->i", raw.direction[idx], nrm))
                light = lambert(nrm)
                s_, t_ = raw.uv(idx)
            else:  # axis-aligned faces: normal = −sign(d_a)·e_a for face axis a
                ax = face[idx].astype(np.int64)
                d_a = raw.direction.ravel()[idx * 3 + ax]
                cos_inc = np.abs(d_a)
                n_sun = np.where(d_a < 0, SUN[ax], -SUN[ax])
                light = (AMBIENT + (1.0 - AMBIENT) * np.maximum(n_sun, 0.0)).astype(np.float32)
                pf = raw.point.ravel()
                if k == rc.KIND_GROUND:
                    s_, t_ = pf[idx * 3], pf[idx * 3 + 1]
                else:
                    lo = raw.scene.box_lo.ravel()
                    ib3 = index[idx].astype(np.int64) * 3
                    sa = np.where(ax == 0, 1, 0)
                    ta = np.where(ax == 2, 1, 2)
                    s_ = pf[idx * 3 + sa] - lo[ib3 + sa]
                    t_ = pf[idx * 3 + ta] - lo[ib3 + ta]
            # log2 of the footprint: distance · pixel angle / sqrt(cos incidence).
            f32 = np.float32
            lf = (np.log2(raw.distance[idx].astype(f32)) + f32(log2_pa)
                  - f32(0.5) * np.log2(np.maximum(cos_inc, 0.02).astype(f32)))
            paint = None
            if k == rc.KIND_GROUND and self.road is not None:
                road = mat == Material.ASPHALT
                tint = np.array([self.road.asphalt if road else self.road.sidewalk],
                                dtype=np.float32)
                if road:
                    paint = self.lane_paint(s_, t_, np.exp2(lf.astype(np.float64)))
            elif k == rc.KIND_BOX:
                tint = self._col[index[idx]]
            else:
                tint = pole_colours[index[idx]]
            rgb[idx] = shade(self.textures, mat, s_.astype(np.float32), t_.astype(np.float32),
                             lf, tint, light, paint)
        return rgb

    # ------------------------------------------------------------------ sensors
    def render(
        self, camera: CameraSpec, world_T_camera: Pose, t_s: float
    ) -> tuple[NDArray[np.uint8], NDArray[np.float32], NDArray[np.uint8], NDArray[np.uint16]]:
        """Render ``camera`` at pose ``world_T_camera`` and time ``t_s``.

        Returns ``image`` (H, W, 3) uint8 RGB, ``depth`` (H, W) float32 z-depth in metres
        (0 = sky), ``semantic`` (H, W) uint8 trainIds, ``instance`` (H, W) uint16.  One ray per
        pixel centre ``K⁻¹ [u, v, 1]`` (integer ``u, v``), so depth is exact at pixel centres.
        A camera with lens distortion casts the ray of each *undistorted* pixel centre (the
        same lens model, through OpenCV: :func:`dstdata.lens.undistort`), so the image is
        what that lens records and a point projected through the model lands where the world
        shows it.
        """
        k = camera.intrinsics
        w, h = k.width, k.height
        raw, inv_norm = self._cast_pixels(camera, world_T_camera, self._scene(t_s))
        hits = self._label(raw)
        z = np.where(np.isfinite(hits.distance), hits.distance * inv_norm, 0.0)
        depth = z.astype(np.float32).reshape(h, w)
        rgb = self._colour(hits, 1.0 / math.sqrt(k.fx * k.fy))
        image = to_uint8(rgb).reshape(h, w, 3)
        return image, depth, hits.semantic.reshape(h, w), hits.instance.reshape(h, w)

    @staticmethod
    def _cast_pixels(camera: CameraSpec, world_T_camera: Pose,
                     scene: rc.Scene) -> tuple[rc.Hits, F64]:
        """The ray of every pixel centre of ``camera`` (undistorted first for a lens with
        distortion) cast into ``scene``: hits and ``1/|ray|`` (N = H·W, row-major)."""
        k = camera.intrinsics
        w, h = k.width, k.height
        if k.is_pinhole:
            raw, _, inv_norm = rc.cast_pinhole(
                world_T_camera.translation, world_T_camera.rotation,
                (k.fx, k.fy, k.cx, k.cy, w, h), scene)
        else:
            uu, vv = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
            n = undistort(k, np.stack([uu.ravel(), vv.ravel()], axis=1))
            raw, _, inv_norm = rc.cast_camera(
                world_T_camera.translation, world_T_camera.rotation,
                n[:, 0].reshape(h, w), n[:, 1].reshape(h, w), scene)
        return raw, inv_norm

    def static_depth(self, camera: CameraSpec, world_T_camera: Pose,
                     t_s: float) -> NDArray[np.float32]:
        """``(H, W)`` float32 z-depth (m, 0 = sky) of the scene with every moving vehicle
        removed: what :meth:`render` would give if the traffic were not there (the road,
        parked cars and facades behind each moving vehicle); the same rays as the render,
        any lens."""
        k = camera.intrinsics
        raw, inv_norm = self._cast_pixels(camera, world_T_camera,
                                          self._scene(t_s, static_only=True))
        z = np.where(np.isfinite(raw.distance), raw.distance * inv_norm, 0.0)
        return z.astype(np.float32).reshape(k.height, k.width)

    def optical_flow(
        self, camera: CameraSpec, world_T_camera: Pose, t_s: float,
        world_T_camera_next: Pose, t_next_s: float,
    ) -> tuple[NDArray[np.float32], NDArray[np.bool_]]:
        """Forward optical flow of ``camera`` from ``(world_T_camera, t_s)`` to
        ``(world_T_camera_next, t_next_s)``: ``flow`` ``(H, W, 2)`` float32 pixels ``(du, dv)``
        and ``valid`` ``(H, W)``.

        The surface point seen at pixel centre ``(u, v)`` at ``t_s`` moves with its
        primitive (a vehicle at its velocity, for ``t_next_s − t_s``; everything else stays)
        and is projected into the camera at its next pose: ``flow = (u', v') − (u, v)``,
        ego-motion and object motion together, as optical flow ground truth is (through the
        lens model when the camera has distortion: the render's rays, then
        :func:`dstdata.lens.project_distorted`).  Invalid
        where the pixel sees the sky or the point is not in front of the next camera.
        Occlusion at the next instant is not checked (the point may be hidden there).
        """
        k = camera.intrinsics
        w, h = k.width, k.height
        raw, _ = self._cast_pixels(camera, world_T_camera, self._scene(t_s))
        hit = np.isfinite(raw.distance)
        vel = np.zeros((raw.distance.shape[0], 3))
        box = raw.kind == rc.KIND_BOX
        vel[box] = self._vel[raw.index[box]]
        moved = np.where(hit[:, None], raw.point, 0.0) + vel * float(t_next_s - t_s)
        pc = (moved - world_T_camera_next.translation) @ world_T_camera_next.rotation
        z = pc[:, 2]
        front = hit & (z > 1e-6)
        if k.is_pinhole:
            zs = np.where(front, z, 1.0)
            u1 = k.fx * pc[:, 0] / zs + k.cx
            v1 = k.fy * pc[:, 1] / zs + k.cy
        else:  # through the lens model (NaN where it cannot project)
            uv1 = project_distorted(k, np.where(front[:, None], pc, 0.0))
            front &= np.isfinite(uv1).all(axis=1)
            u1, v1 = uv1[:, 0], uv1[:, 1]
        uu, vv = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
        flow = np.stack([u1 - uu.ravel(), v1 - vv.ravel()], axis=1)
        flow[~front] = 0.0
        return flow.astype(np.float32).reshape(h, w, 2), front.reshape(h, w)

    def scan(
        self, lidar: LidarSpec, world_T_lidar: Pose, t_s: float, *, rng_seed: int
    ) -> tuple[NDArray[np.float32], NDArray[np.uint8]]:
        """One LiDAR sweep at time ``t_s`` (the whole sweep at one instant).

        Beams at ``lidar.elevations_deg``, azimuths ``0, step, 2·step, …`` degrees (counter-
        clockwise from +x of the LiDAR frame).  Returns ``points`` (N, 4) float32 ``x, y, z,
        intensity`` in the LiDAR frame (x forward, y left, z up) for returns within
        ``[min_range_m, max_range_m]`` — exact geometry, no noise — and ``ring`` (N,) uint8
        beam index (position in ``elevations_deg``).  Points are ordered by ring, then azimuth.
        ``rng_seed`` seeds only the intensity texture noise.
        """
        dl, ring = self._beams(lidar)
        dw = dl @ world_T_lidar.rotation.T
        hits = self.raycast(world_T_lidar.translation.copy(), dw, t_s,
                            max_distance=lidar.max_range_m)
        out, ring_kept, _ = self._returns(lidar, dl, ring, hits.distance, hits.semantic,
                                          hits.point_world, rng_seed)
        return out, ring_kept

    def scan_sweep(
        self,
        lidar: LidarSpec,
        world_T_lidar_at: Callable[[NDArray[np.float64]], NDArray[np.float64]],
        t_s: float,
        *,
        rng_seed: int,
        groups: int = 8,
    ) -> tuple[NDArray[np.float32], NDArray[np.uint8], NDArray[np.float64], NDArray[np.float64]]:
        """A rotating sweep of ``lidar.sweep_us`` facing forward (+x) at ``t_s``.

        The head turns clockwise seen from above, from backwards (azimuth ±180°) through
        forward (0°) to backwards: the ray at azimuth ``φ = atan2(y, x)`` fires at
        ``t_s + ((π − φ)/2π − ½)·sweep``, from the LiDAR pose of that instant
        (``world_T_lidar_at(times (M,)) → (M, 4, 4)``), into the world as it is then (traffic
        at the mid time of its ``groups``-th of the turn).  Returns ``points`` (N, 4) in the
        LiDAR frame *at each point's own time*, ``ring`` (N,), ``time_s`` (N,) capture times
        and ``points_world`` (N, 3) exact world positions; same beams, order and intensity
        model as :meth:`scan`.
        """
        sweep = lidar.sweep_us / 1e6
        dl, ring = self._beams(lidar)
        frac = (math.pi - np.arctan2(dl[:, 1], dl[:, 0])) / (2 * math.pi)
        t_ray = t_s + (frac - 0.5) * sweep
        n = len(dl)
        dist = np.full(n, np.inf)
        sem = np.zeros(n, dtype=np.uint8)
        pw = np.zeros((n, 3))
        group = np.minimum((frac * groups).astype(np.intp), groups - 1)
        for g in range(groups):
            idx = np.flatnonzero(group == g)
            if not len(idx):
                continue
            poses = world_T_lidar_at(t_ray[idx])
            origins = np.ascontiguousarray(poses[:, :3, 3])
            dw = np.einsum("nij,nj->ni", poses[:, :3, :3], dl[idx])
            t_mid = t_s + ((g + 0.5) / groups - 0.5) * sweep
            hits = self.raycast(origins, dw, t_mid, max_distance=lidar.max_range_m)
            dist[idx], sem[idx], pw[idx] = hits.distance, hits.semantic, hits.point_world
        out, ring_kept, keep = self._returns(lidar, dl, ring, dist, sem, pw, rng_seed)
        return out, ring_kept, t_ray[keep], pw[keep]

    @staticmethod
    def _beams(lidar: LidarSpec) -> tuple[NDArray[np.float64], NDArray[np.uint8]]:
        """Unit ray directions (N, 3) in the LiDAR frame, by ring then azimuth, and rings."""
        n_el = len(lidar.elevations_deg)
        if not 0 < n_el <= 256:
            raise InvalidValueError(f"LiDAR has {n_el} beams, expected 1 to 256")
        if not lidar.azimuth_step_deg > 0 or not 0 <= lidar.min_range_m < lidar.max_range_m:
            raise InvalidValueError(
                f"LiDAR azimuth_step_deg={lidar.azimuth_step_deg}, range "
                f"[{lidar.min_range_m}, {lidar.max_range_m}]: expected step > 0 and "
                "0 ≤ min < max"
            )
        n_az = max(1, round(360.0 / lidar.azimuth_step_deg))
        el = np.radians(np.asarray(lidar.elevations_deg, dtype=np.float64))
        az = np.radians(np.arange(n_az, dtype=np.float64) * lidar.azimuth_step_deg)
        ee, aa = np.meshgrid(el, az, indexing="ij")
        dl = np.stack([np.cos(ee) * np.cos(aa), np.cos(ee) * np.sin(aa), np.sin(ee)],
                      axis=-1).reshape(-1, 3)
        ring = np.repeat(np.arange(n_el, dtype=np.uint8), n_az)
        return dl, ring

    def _returns(
        self,
        lidar: LidarSpec,
        dl: NDArray[np.float64],
        ring: NDArray[np.uint8],
        distance: NDArray[np.float64],
        semantic: NDArray[np.uint8],
        point_world: NDArray[np.float64],
        rng_seed: int,
    ) -> tuple[NDArray[np.float32], NDArray[np.uint8], NDArray[np.bool_]]:
        """Points (N, 4) and rings of the rays that returned in range, and the ray mask."""
        keep = np.isfinite(distance) & (distance >= lidar.min_range_m)
        dist = distance[keep]
        pts = dl[keep] * dist[:, None]
        sem = semantic[keep]
        lut = np.zeros(256, dtype=np.float32)
        for k_, v in _LIDAR_INTENSITY.items():
            lut[k_] = v
        inten = lut[sem]
        if self.road is not None:
            p = point_world[keep]
            paint = self.lane_paint(p[:, 0], p[:, 1], np.zeros(len(p)))
            inten = np.where(sem == ROAD, inten + 0.6 * paint, inten)
        rng = np.random.default_rng(rng_seed)
        inten = np.clip(inten + rng.normal(0.0, 0.03, size=inten.shape), 0.0, 1.0)
        out = np.empty((pts.shape[0], 4), dtype=np.float32)
        out[:, :3] = pts
        out[:, 3] = inten
        return out, ring[keep], keep


# ---------------------------------------------------------------------- street layout
_LANE = 3.5  # lane width (m); four lanes, |y| < 7
_PARK_Y = 8.25  # parking strip centre (|y|), strips between 7 and 9.5 m
_CURB = 9.5  # road half width
_FACADE = 13.0  # nearest facade line (|y|); sidewalk in between
_MOVING_LANES = ((-1.5 * _LANE, 1.0), (0.5 * _LANE, -1.0), (1.5 * _LANE, -1.0))
_PALETTE = np.array([[0.72, 0.42, 0.32], [0.78, 0.72, 0.6], [0.6, 0.62, 0.66], [0.85, 0.8, 0.7],
                     [0.55, 0.45, 0.38], [0.7, 0.7, 0.72], [0.8, 0.6, 0.45]])
_CAR_COLOURS = np.array([[0.75, 0.1, 0.1], [0.1, 0.2, 0.6], [0.85, 0.85, 0.85], [0.1, 0.1, 0.1],
                         [0.5, 0.5, 0.52], [0.2, 0.45, 0.25], [0.9, 0.75, 0.2], [0.6, 0.6, 0.7]])


def _street() -> Road:
    lines = (
        LaneLine(y=0.12, width=0.12), LaneLine(y=-0.12, width=0.12),
        LaneLine(y=_LANE, width=0.12, dash=3.0, period=9.0),
        LaneLine(y=-_LANE, width=0.12, dash=3.0, period=9.0),
        LaneLine(y=2 * _LANE, width=0.15), LaneLine(y=-2 * _LANE, width=0.15),
    )
    return Road(half_width=_CURB, lines=lines)


def _tup(a: NDArray[np.floating]) -> tuple[float, float, float]:
    return (float(a[0]), float(a[1]), float(a[2]))


def _buildings(rng: np.random.Generator, x0: float, x1: float) -> list[Box]:
    out: list[Box] = []
    styles = (Material.BRICK, Material.PLASTER, Material.PANEL)
    for side in (-1.0, 1.0):
        x = x0
        while x < x1:
            width = float(rng.uniform(8.0, 30.0))
            front = _FACADE + float(rng.uniform(0.0, 3.0))
            deep = float(rng.uniform(8.0, 20.0))
            height = float(rng.uniform(6.0, 28.0))
            style = styles[int(rng.integers(len(styles)))]
            colour = np.clip(_PALETTE[int(rng.integers(len(_PALETTE)))]
                             * rng.uniform(0.85, 1.15, 3), 0.05, 1.0)
            ys = sorted((side * front, side * (front + deep)))
            out.append(Box(lo=(x, ys[0], 0.0), hi=(x + width, ys[1], height), semantic=BUILDING,
                           material=style, colour=_tup(colour), roof=Material.ROOF))
            gap = 0.0 if rng.random() < 0.6 else float(rng.uniform(2.0, 8.0))
            x += width + gap
    return out


def _poles(rng: np.random.Generator, x0: float, x1: float) -> list[Pole]:
    out: list[Pole] = []
    for side in (-1.0, 1.0):
        x = x0 + float(rng.uniform(0.0, 20.0))
        while x < x1:
            out.append(Pole(x=x, y=side * (_CURB + 0.6), radius=float(rng.uniform(0.08, 0.16)),
                            height=float(rng.uniform(4.5, 8.0))))
            x += float(rng.uniform(18.0, 32.0))
    return out


def _vehicle(rng: np.random.Generator, inst: int, x: float, y: float, heading: float,
             truck: bool, velocity: tuple[float, float, float]) -> list[Box]:
    """Boxes of one vehicle (undercarriage/wheels band, body or cab + cargo, glass cabin)
    spanning x from ``x`` forwards, centred laterally on ``y``; ``heading`` ±1 puts the
    bonnet/cab at the high-x (+1) or low-x (−1) end."""
    colour = _tup(np.clip(_CAR_COLOURS[int(rng.integers(len(_CAR_COLOURS)))]
                          * rng.uniform(0.85, 1.1, 3), 0.03, 1.0))
    sem = TRUCK if truck else CAR
    if truck:
        length, width = float(rng.uniform(7.0, 10.0)), 2.5
        cab = 2.2
        h_cargo, h_cab = float(rng.uniform(3.0, 3.6)), 2.8
    else:
        length, width = float(rng.uniform(3.9, 4.8)), float(rng.uniform(1.7, 1.9))
        h_body, h_top = float(rng.uniform(0.95, 1.1)), float(rng.uniform(1.4, 1.6))
    hw = 0.5 * width
    parts: list[tuple[tuple[float, float, float], tuple[float, float, float], int,
                      tuple[float, float, float]]] = [
        # wheels / undercarriage band
        ((x + 0.3, y - hw + 0.05, 0.0), (x + length - 0.3, y + hw - 0.05, 0.35),
         Material.TYRE, (0.07, 0.07, 0.075)),
    ]
    front_lo = heading > 0  # the cab/bonnet is at the high-x end when heading +x
    if truck:
        cab_x = (x + length - cab, x + length) if front_lo else (x, x + cab)
        cargo_x = (x, x + length - cab - 0.2) if front_lo else (x + cab + 0.2, x + length)
        parts.append(((cargo_x[0], y - hw, 0.35), (cargo_x[1], y + hw, h_cargo),
                      Material.CARGO, _tup(np.clip(np.array(colour) + 0.3, 0, 1))))
        parts.append(((cab_x[0], y - hw, 0.35), (cab_x[1], y + hw, h_cab - 0.8),
                      Material.CAR_PAINT, colour))
        parts.append(((cab_x[0] + 0.1, y - hw + 0.05, h_cab - 0.8), (cab_x[1] - 0.1,
                       y + hw - 0.05, h_cab), Material.GLASS, (0.1, 0.12, 0.15)))
    else:
        parts.append(((x, y - hw, 0.3), (x + length, y + hw, h_body), Material.CAR_PAINT,
                      colour))
        c0 = x + 0.25 * length if front_lo else x + 0.2 * length
        c1 = x + 0.8 * length if front_lo else x + 0.75 * length
        parts.append(((c0, y - hw + 0.08, h_body), (c1, y + hw - 0.08, h_top), Material.GLASS,
                      (0.1, 0.12, 0.15)))
    return [Box(lo=lo, hi=hi, semantic=sem, material=m, colour=c, instance=inst,
                velocity=velocity, roof=Material.CAR_PAINT if m is Material.GLASS else None)
            for lo, hi, m, c in parts]


def _vehicles(rng: np.random.Generator, x0: float, x1: float, length_m: float,
              n_parked: int, n_moving: int, oncoming_share: float | None = None) -> list[Box]:
    out: list[Box] = []
    inst = 1
    # Parked: slots of 6.5 m along both parking strips over the street (and a bit beyond).
    slots = [(side, sx) for side in (-1.0, 1.0)
             for sx in np.arange(-40.0, length_m + 40.0, 6.5)]
    n_parked = min(n_parked, len(slots))
    for k in sorted(rng.choice(len(slots), size=n_parked, replace=False).tolist()):
        side, sx = slots[k]
        y = side * _PARK_Y + float(rng.uniform(-0.2, 0.2))
        out += _vehicle(rng, inst, float(sx) + float(rng.uniform(0.0, 1.0)), y, -side, False,
                        (0.0, 0.0, 0.0))
        inst += 1
    # Moving: round robin over the three non-ego lanes (or the oncoming share split between
    # the two oncoming lanes, the rest in the same-direction one); one speed per lane (no
    # overtaking).
    period = x1 - x0
    if oncoming_share is None:
        per_lane = [n_moving // 3 + (1 if i < n_moving % 3 else 0) for i in range(3)]
    else:
        n_on = round(oncoming_share * n_moving)
        per_lane = [n_moving - n_on, n_on - n_on // 2, n_on // 2]
    for (lane_y, heading), count in zip(_MOVING_LANES, per_lane, strict=True):
        if count == 0:
            continue
        speed = float(rng.uniform(7.0, 14.0))
        spacing = period / count
        for j in range(count):
            truck = bool(rng.random() < 0.25)
            x = x0 + j * spacing + float(rng.uniform(0.0, max(0.0, spacing - 25.0)))
            out += _vehicle(rng, inst, x, lane_y + float(rng.uniform(-0.2, 0.2)), heading, truck,
                            (heading * speed, 0.0, 0.0))
            inst += 1
    if inst > np.iinfo(np.uint16).max:
        raise InvalidValueError(f"{inst - 1} vehicles do not fit uint16 instance ids")
    return out
