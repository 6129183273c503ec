"""Named synthetic worlds for the transfer experiments: a source and a target camera, both in
the vKITTI2 layout, and the canvas the recipe adjusts them onto.

Each :class:`WorldVariant` fixes what the paper's argument depends on — the two cameras'
fields of view (which way the FOV adjustment goes), their heights (the paper assumes similar
ones) and the traffic (moving vehicles in both directions, big enough at the canvas for the
local-motion masks to matter) — and leaves the length (``frames``, ``sequences``) and the
seed to the caller (``dataclasses.replace`` on :attr:`source` / :attr:`target`).

:func:`road_cue_ratio` computes the road-plane cue the paper's height argument rests on: a
road point at depth ``Z`` appears ``y − cy = fy·h/Z`` rows below the principal point, so a
network that reads depth from the image row maps the source's rows to depths ``fy_S·h_S``
over the target's ``fy_T·h_T``; with ``fy`` the adjusted source's (and the canvas') focal
after the adjustment method, the ratio is the source-to-target scale that cue alone implies
(1 under FOV adjustment with equal heights).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

from dstdata.errors import UsageError
from dstdata.fov import METHODS, frame_affine
from dstdata.synth import SynthConfig
from dstdata.synth.writers import get_writer
from dstdata.types import Intrinsics

__all__ = ["DENSE_TRAFFIC", "VARIANTS", "WorldVariant", "get_variant", "rig_intrinsics",
           "road_cue_ratio"]

#: The experiments' traffic (:class:`SynthConfig` fields): 30 moving vehicles per world over
#: the 700 m loop, 60 % of them oncoming (9 per oncoming lane, 12 in the same-direction one),
#: and a car ahead in the ego's lane, 10 m ahead at the start, pulling away at 3 m/s (a
#: static-scene reading puts it 8/5 as far as it is); the static-scene depth and flow are
#: written too.
DENSE_TRAFFIC = SynthConfig(moving=30, oncoming_share=0.6, lead_gap_m=10.0,
                            lead_faster_mps=3.0, truth=True)


@dataclass(frozen=True)
class WorldVariant:
    """A source and a target :class:`SynthConfig` (vKITTI2 layout) and the ``canvas``
    ``(W, H)`` both are adjusted onto (the target's field of view); ``description`` says what
    the variant tests."""

    name: str
    description: str
    source: SynthConfig
    target: SynthConfig
    canvas: tuple[int, int]

    def sized(self, *, frames: int, sequences: int, seed: int = 0) -> WorldVariant:
        """The variant with ``frames`` per sequence, ``sequences`` drives and both domains'
        seeds offset by ``seed`` (the demo's rule: source ``seed``, target ``seed + 1``)."""
        return replace(self, source=replace(self.source, frames=frames, sequences=sequences,
                                            seed=self.source.seed + seed),
                       target=replace(self.target, frames=frames, sequences=sequences,
                                      seed=self.target.seed + seed))


def _dense(cfg: SynthConfig) -> SynthConfig:
    t = DENSE_TRAFFIC
    return replace(cfg, moving=t.moving, oncoming_share=t.oncoming_share,
                   lead_gap_m=t.lead_gap_m, lead_faster_mps=t.lead_faster_mps, truth=t.truth)


# KITTI-like: vKITTI2's own camera (81.2° horizontal) at a third of its width; DDAD-front-like:
# 47°, DDAD's 1.59 aspect at an eighth of its size.  The experiments' targets are rendered at
# the canvas size itself, so that naive-crop is the paper's ablation A exactly (the source
# cropped to the target's image size, its focal unscaled) and no resize changes the target.
_KITTI_LIKE = SynthConfig(size=(416, 128))
_DDAD_LIKE = SynthConfig(size=(256, 160), fov_deg=47.0)

VARIANTS: dict[str, WorldVariant] = {
    "demo": WorldVariant(
        "demo",
        "the README demo's world: KITTI-like source (81°, 1.58 m) → DDAD-front-like target "
        "(47°, 1.9 m): unequal heights, wide → narrow, default traffic",
        replace(_KITTI_LIKE, seed=0),
        replace(_DDAD_LIKE, seed=1, camera_height_m=1.9),
        (160, 96),
    ),
    "wide-narrow": WorldVariant(
        "wide-narrow",
        "KITTI-like source (81°, 416×128) → DDAD-front-like target (47°, 96×64), both cameras "
        "1.58 m high (the paper's assumption), dense traffic both ways and a lead car pulling "
        "away",
        _dense(replace(_KITTI_LIKE, seed=0)),
        _dense(replace(_DDAD_LIKE, seed=1, size=(96, 64), camera_height_m=1.58)),
        (96, 64),
    ),
    "wide-narrow-unequal": WorldVariant(
        "wide-narrow-unequal",
        "as wide-narrow with the demo's heights (source 1.58 m, target 1.9 m)",
        _dense(replace(_KITTI_LIKE, seed=0)),
        _dense(replace(_DDAD_LIKE, seed=1, size=(96, 64), camera_height_m=1.9)),
        (96, 64),
    ),
    "narrow-wide": WorldVariant(
        "narrow-wide",
        "DDAD-front-like source (47°, 256×160) → KITTI-like target (81°, 192×64), both 1.58 m "
        "high, dense traffic: the paper's DDAD1 → KITTI direction (FOV adjustment pads the "
        "source; naive-resize crops its height, as the paper's ablation B)",
        _dense(replace(_DDAD_LIKE, seed=0, camera_height_m=1.58)),
        _dense(replace(_KITTI_LIKE, seed=1, size=(192, 64))),
        (192, 64),
    ),
}


def get_variant(name: str) -> WorldVariant:
    """The variant called ``name`` (a :class:`UsageError` listing them otherwise)."""
    try:
        return VARIANTS[name]
    except KeyError:
        raise UsageError(f"unknown world variant {name!r}; expected one of "
                         f"{sorted(VARIANTS)}") from None


def rig_intrinsics(cfg: SynthConfig, fmt: str = "vkitti2") -> tuple[Intrinsics, float]:
    """The first camera's intrinsics and its mounting height (m) for ``cfg``'s rig."""
    rig = get_writer(fmt).rig(size=cfg.size, fov_deg=cfg.fov_deg, fx=cfg.fx,
                              camera_height_m=cfg.camera_height_m)
    cam = rig.cameras[0]
    return cam.intrinsics, float(cam.vehicle_T_camera.translation[2])


def road_cue_ratio(variant: WorldVariant, method: str = "fov") -> dict[str, float]:
    """The road-plane cue ``fy·h`` of the adjusted source over the target's on the canvas.

    Returns ``fy_source`` (the adjusted source's fy on the canvas under ``method``),
    ``fy_target`` (the canvas fy: the target resized onto the canvas), ``h_source``,
    ``h_target`` and ``ratio = fy_source·h_source / (fy_target·h_target)``.
    """
    if method not in METHODS:
        raise UsageError(f"method {method!r}: expected one of {METHODS}")
    ks, hs = rig_intrinsics(variant.source)
    kt, ht = rig_intrinsics(variant.target)
    from dstdata.camera import resize_intrinsics

    w, h = variant.canvas
    canvas = resize_intrinsics(kt, w, h)
    _, k_adj = frame_affine(ks, canvas, method)
    return {"fy_source": k_adj.fy, "fy_target": canvas.fy, "h_source": hs, "h_target": ht,
            "ratio": k_adj.fy * hs / (canvas.fy * ht)}
