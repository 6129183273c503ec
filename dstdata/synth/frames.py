"""Recordings as store frames: the synthetic world straight into a domain, no files between.

Used by ``dstdata demo`` and by tests that need realistic frames without a dataset layout.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from dstdata.synth.recording import Recording
from dstdata.types import Frame

__all__ = ["recording_frames"]


def recording_frames(
    recordings: Sequence[Recording],
    *,
    camera: str,
    dataset: str = "synth",
    split: str = "train",
    max_depth_m: float | None = None,
) -> list[Frame]:
    """One :class:`Frame` per recorded frame of ``camera``: RGB, exact dense depth, semantic,
    instance and motion (pixels of moving vehicles) with the camera's world pose.

    Depth beyond ``max_depth_m`` (the far road near the horizon) is stored as invalid (0),
    as datasets clip their far range."""
    out = []
    for rec in recordings:
        spec = rec.camera(camera)
        for fr in rec.frames:
            r = fr.cameras[camera]
            moving_ids = np.array([i for i, m in sorted(fr.moving.items()) if m], dtype=np.uint16)
            motion = np.isin(r.instance, moving_ids).astype(np.uint8)
            depth = r.depth
            if max_depth_m is not None:
                depth = np.where(depth <= max_depth_m, depth, np.float32(0)).astype(np.float32)
            out.append(
                Frame(
                    image=r.image,
                    intrinsics=spec.intrinsics,
                    dataset=dataset,
                    sequence=rec.name,
                    frame_key=f"{fr.index:06d}",
                    camera=camera,
                    timestamp_us=r.timestamp_us,
                    depth=depth,
                    depth_kind="dense",
                    semantic=r.semantic,
                    instance=r.instance,
                    motion=motion,
                    world_T_camera=r.world_T_camera,
                    camera_height_m=rec.camera_height_m,
                    split=split,
                )
            )
    return out
