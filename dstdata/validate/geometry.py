"""The geometry checks behind ``dstdata validate --geometry`` (see ``docs/store-format.md``,
"Geometry checks"): per domain, the road plane of a sample of frames with depth
(:mod:`dstdata.validate.road_plane`), compared with the declared ``camera_height_m`` and with the
camera's direction of travel from the poses.

Findings: ``geometry`` (info, one per quantity: median and spread over the domain),
``geometry-height`` (error: the road lies more than :data:`HEIGHT_RTOL` off the declared height;
warning when none is declared and the frame is that far off the domain's median),
``geometry-travel`` (error: the road plane and the camera's motion to its next frame differ by
more than :data:`TRAVEL_TOL_DEG`), ``geometry-fit`` (warning: no road plane found).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from dstdata.store.store import Domain
from dstdata.types import Intrinsics
from dstdata.validate.layers import FindingSink
from dstdata.validate.road_plane import (
    RoadPlane,
    diagnose_height_ratio,
    estimate_road_plane,
    road_points,
    travel_angle_deg,
)

__all__ = ["HEIGHT_RTOL", "MAX_FRAMES", "MIN_TRAVEL_M", "TRAVEL_TOL_DEG", "check_geometry"]

#: Relative tolerance of the road-plane height against ``camera_height_m`` (a 10 % wrong fy
#: gives 9 %; the real DDAD front camera measures 1.8 %).
HEIGHT_RTOL = 0.06
#: Largest angle (degrees) between the road plane and the camera's motion to its next frame.
TRAVEL_TOL_DEG = 2.0
#: Shorter moves (metres) between neighbours say nothing about the road's direction.
MIN_TRAVEL_M = 0.3
#: Frames checked per domain (evenly spaced over the frames with depth).
MAX_FRAMES = 64




def _pose(value: Any) -> np.ndarray | None:
    if value is None:
        return None
    m = np.asarray(value, dtype=np.float64)
    if m.size != 16 or not np.all(np.isfinite(m)):
        return None
    return m.reshape(4, 4)


def _intrinsics(c: dict[str, np.ndarray], i: int) -> Intrinsics:
    return Intrinsics(float(c["fx"][i]), float(c["fy"][i]), float(c["cx"][i]),
                      float(c["cy"][i]), int(c["width"][i]), int(c["height"][i]))


def _spread(x: np.ndarray) -> float:
    """Median absolute deviation ×1.4826 (σ of a normal sample)."""
    return float(1.4826 * np.median(np.abs(x - np.median(x)))) if len(x) else float("nan")


def check_geometry(
    ctx: FindingSink,
    d: Domain,
    c: dict[str, np.ndarray],
    *,
    max_frames: int = MAX_FRAMES,
    height_rtol: float = HEIGHT_RTOL,
    travel_tol_deg: float = TRAVEL_TOL_DEG,
) -> None:
    """Add the geometry findings of domain ``d`` (frames-table columns ``c``) to ``ctx``."""
    if "depth" not in d.array_names:
        return
    with_depth = np.flatnonzero((c["depth_kind"] != "none") & (c["depth_valid_count"] > 0))
    if len(with_depth) == 0:
        return
    pick = with_depth[np.unique(np.linspace(0, len(with_depth) - 1,
                                            min(max_frames, len(with_depth))).astype(np.intp))]
    has_sem = "semantic" in d.array_names
    poses = c.get("world_T_camera")
    declared = c["camera_height_m"].astype(np.float64)
    heights: dict[int, float] = {}
    planes: dict[int, RoadPlane] = {}
    travel: dict[int, float] = {}
    for i in (int(x) for x in pick):
        k = _intrinsics(c, i)
        depth = d.read("depth", i)
        sem = d.read("semantic", i) if has_sem else None
        pts = road_points(depth, k, semantic=sem, rng=np.random.default_rng(i))
        plane = estimate_road_plane(pts, seed=i)
        if plane is None:
            ctx.add("geometry-fit", i, "depth", f"{len(pts)} road points",
                    "a road plane below the camera (≥ 50 RANSAC inliers)",
                    fix="too little road with depth in this frame; nothing to check",
                    severity="warning")
            continue
        planes[i], heights[i] = plane, plane.height_m
        j = int(c["next"][i]) if int(c["next"][i]) >= 0 else int(c["prev"][i])
        if poses is not None and j >= 0:
            a, b = _pose(poses[i]), _pose(poses[j])
            if a is not None and b is not None:
                disp = a[:3, :3].T @ (b[:3, 3] - a[:3, 3])
                if np.linalg.norm(disp) >= MIN_TRAVEL_M:
                    travel[i] = travel_angle_deg(plane, disp)
                    if travel[i] > travel_tol_deg:
                        ctx.add(
                            "geometry-travel", i, "K", [k.fx, k.fy, k.cx, k.cy],
                            f"a road plane within {travel_tol_deg:g}° of the camera's motion to "
                            f"frame {j} (it is {travel[i]:.2f}° off; pitch from the road "
                            f"{plane.pitch_deg:.2f}°)",
                            fix="K and the depth disagree: a principal point or focal length "
                            "from another image size tilts the back-projected road; check K "
                            "against the stored image size (or the poses are wrong)",
                        )
    if not heights:
        return
    idx = np.array(sorted(heights))
    h = np.array([heights[i] for i in idx])
    decl = declared[idx]
    ratio = h / decl
    med = float(np.median(h))
    for i, hi, di, r in zip(idx, h, decl, ratio, strict=True):
        i = int(i)
        k = _intrinsics(c, i)
        if np.isfinite(di):
            if abs(r - 1.0) > height_rtol:
                ctx.add(
                    "geometry-height", i, "camera_height_m", round(float(hi), 4),
                    f"{float(di):g} m as declared ±{height_rtol:.0%} (the road plane from depth "
                    f"and K is {float(r):.3f}x it)",
                    fix=diagnose_height_ratio(float(r), k.fx, k.fy, height_rtol),
                )
        elif abs(hi / med - 1.0) > height_rtol:
            ctx.add(
                "geometry-height", i, "camera_height_m", round(float(hi), 4),
                f"the domain's median road height {med:.3f} m ±{height_rtol:.0%} "
                "(no camera_height_m declared)",
                fix="this frame's K or depth differs from the rest of the domain",
                severity="warning",
            )
    pitch = np.array([planes[i].pitch_deg for i in idx])
    summary: list[tuple[str, np.ndarray, str]] = [
        ("road_height_m", h, "m"),
        ("road_pitch_deg", pitch, "°"),
    ]
    if np.isfinite(ratio).any():
        summary.append(("height_ratio", ratio[np.isfinite(ratio)], "x declared"))
    if travel:
        summary.append(("travel_angle_deg", np.array(list(travel.values())), "°"))
    for name, x, unit in summary:
        ctx.add("geometry", None, name,
                f"median {float(np.median(x)):.4g} {unit}, spread {_spread(x):.3g} over "
                f"{len(x)} frames", "a summary (not a problem)", severity="info")
