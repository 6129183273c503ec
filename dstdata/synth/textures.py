"""Procedural, deterministic, high-frequency textures and the material shader of the world.

Textures are periodic greyscale tiles (``TILE × TILE`` float32) generated from a seed and
mip-mapped; a surface is textured by sampling its tile at the hit point's *surface*
coordinates in metres (``uv`` from :mod:`dstdata.synth.raycast`), so a surface point has the
same colour in every frame: what a photometric loss needs.  Sampling is trilinear (bilinear in
two mip levels chosen from the pixel's footprint on the surface), which keeps distant surfaces
free of aliasing shimmer between frames.

Colours are float RGB in ``[0, 1]`` until :func:`to_uint8`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum

import cv2
import numpy as np
from numpy.typing import NDArray

__all__ = [
    "TILE",
    "Material",
    "MipTile",
    "TextureBank",
    "lambert",
    "shade",
    "sky_colour",
    "to_uint8",
]

#: Texels per tile side (a power of two, so the mip pyramid halves down to 1×1).
TILE = 256

F32 = NDArray[np.float32]
F64 = NDArray[np.float64]

#: Unit vector towards the sun (world frame, z up) and the ambient share of the lighting.
SUN = np.array([-0.35, 0.45, 0.82]) / np.linalg.norm([-0.35, 0.45, 0.82])
AMBIENT = 0.55


class Material(IntEnum):
    """What a surface is made of; picks the texture recipe in :func:`shade`."""

    ASPHALT = 0
    SIDEWALK = 1
    BRICK = 2
    PLASTER = 3
    PANEL = 4
    ROOF = 5
    CAR_PAINT = 6
    GLASS = 7
    TYRE = 8
    CARGO = 9
    METAL = 10


_REMAP_COLS = 1024


def _remap(atlas: F32, mx: F32, my: F32, n: int) -> F32:
    """Bilinear lookups of ``atlas`` at texel coordinates ``(mx, my)``, flat arrays padded to a
    multiple of 1024 (cv2.remap needs 2-D maps under 32767 per side); the first ``n``."""
    rows = mx.shape[0] // _REMAP_COLS
    out = cv2.remap(atlas, mx.reshape(rows, _REMAP_COLS), my.reshape(rows, _REMAP_COLS),
                    cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    flat: F32 = np.asarray(out, dtype=np.float32).reshape(rows * _REMAP_COLS, -1)[:n]
    return flat[:, 0] if flat.shape[1] == 1 else flat


@dataclass(frozen=True, eq=False)
class MipTile:
    """A periodic tile (1 to 4 channels) and its mip pyramid, packed into one atlas.

    Level ``l`` (``TILE >> l`` texels square) sits at columns ``x0[l] … x0[l] + n_l - 1`` with a
    one-texel border on each side holding the wrapped-around texels, so bilinear lookups near
    the tile's edge blend with the opposite edge, as a periodic tile should.
    ``period_m`` is the metres one tile spans along the surface's ``s`` and ``t``.
    """

    atlas: F32
    x0: F32
    scale: F32
    period_m: tuple[float, float]
    size: int

    @classmethod
    def from_tile(cls, tile: NDArray[np.floating], period_m: tuple[float, float]) -> MipTile:
        """Build from a ``(S, S)`` or ``(S, S, C)`` tile, ``S`` a power of two."""
        level = np.asarray(tile, dtype=np.float64)
        if level.ndim == 2:
            level = level[..., None]
        size = level.shape[0]
        levels = [level]
        while level.shape[0] > 1:
            level = 0.25 * (level[0::2, 0::2] + level[1::2, 0::2] + level[0::2, 1::2]
                            + level[1::2, 1::2])
            levels.append(level)
        width = sum(lv.shape[0] + 2 for lv in levels)
        atlas = np.zeros((size + 2, width, levels[0].shape[2]), dtype=np.float32)
        x0 = []
        col = 0
        for lv in levels:
            n = lv.shape[0]
            atlas[: n + 2, col : col + n + 2] = np.pad(lv, ((1, 1), (1, 1), (0, 0)), mode="wrap")
            x0.append(col + 1)
            col += n + 2
        if atlas.shape[2] == 1:
            atlas = atlas[..., 0]
        scale = 0.5 ** np.arange(len(levels))
        return cls(np.ascontiguousarray(atlas), np.array(x0, dtype=np.float32),
                   scale.astype(np.float32), (float(period_m[0]), float(period_m[1])), size)

    def sample(self, s: F32, t: F32, log2_fp: F32) -> F32:
        """Trilinear sample at surface coordinates ``s, t`` (N,) metres for pixels whose
        footprint on the surface is ``2**log2_fp`` (N,) metres; (N,) or (N, C) float32."""
        n = s.shape[0]
        n0 = np.float32(self.size)
        texel = math.sqrt(self.period_m[0] * self.period_m[1]) / self.size
        top = len(self.x0) - 1
        lod = np.clip(log2_fp - np.float32(math.log2(texel)), np.float32(0), np.float32(top))
        l0 = lod.astype(np.int32)
        w = lod - l0
        l1 = np.minimum(l0 + 1, top)
        us = s * np.float32(self.size / self.period_m[0])
        u = us - n0 * np.floor(us * (np.float32(1) / n0))
        vs = t * np.float32(self.size / self.period_m[1])
        v = vs - n0 * np.floor(vs * (np.float32(1) / n0))
        pad = -(-max(n, 1) // _REMAP_COLS) * _REMAP_COLS
        mx = np.zeros(pad, dtype=np.float32)
        my = np.zeros(pad, dtype=np.float32)
        res = []
        for lv in (l0, l1):
            sc = self.scale[lv]
            np.multiply(u, sc, out=mx[:n])
            mx[:n] += self.x0[lv] - np.float32(0.5)
            np.multiply(v, sc, out=my[:n])
            my[:n] += np.float32(0.5)
            res.append(_remap(self.atlas, mx, my, n))
        a, b = res
        if a.ndim == 2:
            w = w[:, None]
        out: F32 = a + (b - a) * w
        return out


def fractal_noise(rng: np.random.Generator, size: int = TILE, beta: float = 1.0) -> F64:
    """Periodic ``1/f^beta`` noise tile ``(size, size)``, zero mean, unit standard deviation."""
    white = rng.standard_normal((size, size))
    spec = np.fft.rfft2(white)
    fy = np.fft.fftfreq(size)[:, None] * size
    fx = np.fft.rfftfreq(size)[None, :] * size
    f = np.hypot(fx, fy)
    f[0, 0] = 1.0
    amp = f**-beta
    amp[0, 0] = 0.0
    out = np.fft.irfft2(spec * amp, s=(size, size))
    out -= out.mean()
    return np.asarray(out / max(float(out.std()), 1e-12))


def _grid(size: int) -> tuple[F64, F64]:
    c = (np.arange(size) + 0.5) / size
    return np.meshgrid(c, c)  # (x, y) in [0, 1), x along s (columns), y along t (rows)


def _windows(
    size: int, s0: float, s1: float, t0: float, t1: float, frame: float
) -> tuple[F64, F64]:
    """Window mask (1 = glass) and frame mask of one window per tile, tile-relative extents."""
    x, y = _grid(size)
    glass = ((x > s0) & (x < s1) & (y > t0) & (y < t1)).astype(np.float64)
    outer = ((x > s0 - frame) & (x < s1 + frame) & (y > t0 - frame) & (y < t1 + frame))
    return glass, outer.astype(np.float64) - glass


def _brick(rng: np.random.Generator, size: int, nx: int, ny: int) -> F64:
    x, y = _grid(size)
    row = np.floor(y * ny).astype(np.int64)
    xs = x * nx + 0.5 * (row % 2)
    col = np.floor(xs).astype(np.int64) % nx
    shade_per = rng.uniform(-0.18, 0.18, size=(ny, nx))[row, col]
    fx, fy = xs - np.floor(xs), y * ny - row
    mortar = (fx < 0.06) | (fy < 0.12)
    out = 0.75 + shade_per + 0.08 * fractal_noise(rng, size, 0.6)
    return np.where(mortar, 0.45 + 0.05 * fractal_noise(rng, size, 0.5), out)


@dataclass(frozen=True, eq=False)
class TextureBank:
    """All tiles of one world, generated from its seed."""

    tiles: dict[str, MipTile]

    @classmethod
    def generate(cls, seed: int) -> TextureBank:
        """Deterministic for ``seed`` (independent of the world layout's random stream)."""
        rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x7E7]))
        n = TILE
        t: dict[str, MipTile] = {}
        # Ground: asphalt grain (4 m tile, 1.6 cm texels) with sparse light chips.
        grain = 0.7 * fractal_noise(rng, n, 0.75) + 0.5 * (rng.random((n, n)) > 0.93)
        t["asphalt"] = MipTile.from_tile(grain, (4.0, 4.0))
        # Paving slabs 0.5 m with joints, per-slab brightness, grain.
        x, y = _grid(n)
        slab = rng.uniform(-0.6, 0.6, size=(4, 4))[np.floor(y * 4).astype(int),
                                                    np.floor(x * 4).astype(int)]
        joint = ((x * 4) % 1 < 0.04) | ((y * 4) % 1 < 0.04)
        pav = np.where(joint, -2.0, slab + 0.5 * fractal_noise(rng, n, 0.8))
        t["paving"] = MipTile.from_tile(pav, (2.0, 2.0))
        # Facades: one window per tile (window pitch × floor height).
        glass, frame = _windows(n, 0.28, 0.72, 0.3, 0.78, 0.03)
        wall = _brick(rng, n, 12, 40)
        t["brick"] = MipTile.from_tile(np.dstack([np.where(frame > 0, 0.35, wall), glass]),
                                       (3.0, 3.2))
        glass, frame = _windows(n, 0.2, 0.8, 0.25, 0.8, 0.025)
        plaster = 0.8 + 0.07 * fractal_noise(rng, n, 1.1) + 0.04 * fractal_noise(rng, n, 0.4)
        t["plaster"] = MipTile.from_tile(np.dstack([np.where(frame > 0, 0.95, plaster), glass]),
                                         (3.6, 3.0))
        glass, frame = _windows(n, 0.06, 0.94, 0.15, 0.85, 0.02)
        seams = ((x * 2) % 1 < 0.015) | ((y * 3) % 1 < 0.02)
        panel = np.where(seams, 0.45, 0.72 + 0.06 * fractal_noise(rng, n, 0.9))
        t["panel"] = MipTile.from_tile(np.dstack([np.where(frame > 0, 0.3, panel), glass]),
                                       (2.4, 3.6))
        # Generic noise at several scales, glass reflections, cargo ribs, clouds.
        t["fine"] = MipTile.from_tile(fractal_noise(rng, n, 0.9), (2.0, 2.0))
        t["coarse"] = MipTile.from_tile(fractal_noise(rng, n, 1.3), (24.0, 24.0))
        ribs = np.where((x * 12) % 1 < 0.2, -1.5, 0.4) + 0.4 * fractal_noise(rng, n, 0.8)
        t["ribs"] = MipTile.from_tile(ribs, (3.6, 3.6))
        t["clouds"] = MipTile.from_tile(fractal_noise(rng, n, 1.6), (1.0, 1.0))
        return cls(t)


def lambert(normal: F64) -> F32:
    """Diffuse lighting factor of unit world normals (N, 3): ambient plus the sun's share."""
    return (AMBIENT + (1.0 - AMBIENT) * np.maximum(normal @ SUN, 0.0)).astype(np.float32)


def shade(
    bank: TextureBank,
    material: int,
    s: F32,
    t: F32,
    log2_fp: F32,
    tint: F32,
    light: F32,
    paint: F32 | None = None,
) -> F32:
    """Lit colour of hits on one ``material``: ``(N, 3)`` float32 RGB in ``[0, 1]``.

    ``s, t`` (N,) float32 surface coordinates (metres); ``log2_fp`` (N,) log2 of the pixel
    footprint on the surface (metres); ``tint`` (N, 3) or (1, 3) base colour; ``light`` (N,)
    lighting factor (:func:`lambert`); ``paint`` (N,) lane-marking coverage in ``[0, 1]``
    (asphalt only).
    """
    tiles = bank.tiles
    lf = log2_fp
    m = Material(int(material))
    one = np.float32(1.0)
    if m is Material.ASPHALT:
        g = tiles["asphalt"].sample(s, t, lf)
        c = tiles["coarse"].sample(s, t, lf)
        lum = one + np.float32(0.16) * g + np.float32(0.06) * c
        col = tint * (lum * light)[:, None]
        if paint is not None:
            p = paint[:, None]
            white = (np.float32(0.86) * light * (one + np.float32(0.04) * g))[:, None]
            col = col + (white - col) * p
        return col
    if m in (Material.BRICK, Material.PLASTER, Material.PANEL):
        wg = tiles[m.name.lower()].sample(s, t, lf)
        wall, gl = wg[:, 0], wg[:, 1]
        three = np.float32(3.0)
        refl = np.float32(0.16) + np.float32(0.07) * tiles["coarse"].sample(
            s * three, t * three, lf + np.float32(math.log2(3.0)))
        glass = np.array([0.55, 0.7, 0.95], dtype=np.float32)
        col = tint * (wall * (one - gl) * light)[:, None] + glass * (refl * gl * light)[:, None]
        return col
    if m is Material.SIDEWALK:
        lum = one + np.float32(0.07) * tiles["paving"].sample(s, t, lf)
    elif m is Material.ROOF:
        lum = np.float32(0.8) + np.float32(0.12) * tiles["fine"].sample(s, t, lf)
    elif m is Material.CAR_PAINT:
        e = np.float32(8.0)
        lum = (one + np.float32(0.07) * tiles["fine"].sample(s, t, lf)
               + np.float32(0.05) * tiles["coarse"].sample(s * e, t * e, lf + np.float32(3.0)))
    elif m is Material.GLASS:
        e = np.float32(6.0)
        lum = one + np.float32(0.35) * tiles["coarse"].sample(s * e, t * e,
                                                              lf + np.float32(math.log2(6.0)))
    elif m is Material.TYRE:
        lum = one + np.float32(0.3) * tiles["fine"].sample(s, t, lf)
    elif m is Material.CARGO:
        lum = one + np.float32(0.1) * tiles["ribs"].sample(s, t, lf)
    else:  # METAL
        lum = one + np.float32(0.12) * tiles["fine"].sample(s * np.float32(2.0), t,
                                                            lf + np.float32(1.0))
    out: F32 = tint * (lum * light)[:, None]
    return out


def sky_colour(bank: TextureBank, dirs: F64, pixel_angle: float) -> F32:
    """Sky seen along unit world directions ``dirs`` (N, 3): a gradient from a pale horizon to
    a blue zenith with clouds that depend on direction only (the sky is at infinity)."""
    el = np.arcsin(np.clip(dirs[:, 2], -1.0, 1.0))
    az = np.arctan2(dirs[:, 1], dirs[:, 0])
    h = np.clip(el / (0.5 * np.pi), 0.0, 1.0).astype(np.float32)[:, None] ** 0.5
    horizon = np.array([0.78, 0.84, 0.9], dtype=np.float32)
    zenith = np.array([0.32, 0.5, 0.82], dtype=np.float32)
    col = horizon * (1 - h) + zenith * h
    # Clouds on a pseudo dome: s along azimuth, t along the tangent of the elevation.
    scale = 0.6
    s = az * scale
    t = np.tan(np.clip(el, 0.02, 1.4)) * scale
    fp = np.full(len(dirs), pixel_angle * scale)
    c = bank.tiles["clouds"].sample(s.astype(np.float32), t.astype(np.float32),
                                    np.log2(fp).astype(np.float32))
    cover = np.clip((c - 0.3) * 0.6, 0.0, 0.75).astype(np.float32)[:, None]
    return col * (1 - cover) + np.float32(0.96) * cover


def to_uint8(rgb: F32) -> NDArray[np.uint8]:
    """Float RGB in ``[0, 1]`` → uint8 (rounded, clipped)."""
    return np.clip(rgb * 255.0 + 0.5, 0.0, 255.0).astype(np.uint8)
