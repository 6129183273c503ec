"""Small in-memory frames for tests and examples (no dataset on disk needed)."""

from __future__ import annotations

import numpy as np

from dstdata.types import Frame, Intrinsics, Pose

__all__ = ["make_frame", "make_frames"]


def make_frame(
    index: int,
    *,
    sequence: str = "seq0",
    size: tuple[int, int] = (48, 24),
    seed: int = 0,
    intrinsics: Intrinsics | None = None,
    dataset: str = "fake",
    camera: str = "cam0",
    split: str = "train",
    semantic: bool = False,
) -> Frame:
    """One deterministic frame: random RGB, sparse depth (about 30 % valid, 1–60 m), a pose
    moving 1 m per frame along z, timestamps 100 ms apart.  ``size`` is ``(W, H)``."""
    w, h = size
    rng = np.random.default_rng([seed, index])
    k = intrinsics or Intrinsics(0.9 * w, 0.9 * w, (w - 1) / 2, (h - 1) / 2, w, h)
    depth = rng.uniform(1.0, 60.0, (h, w)).astype(np.float32)
    depth[rng.random((h, w)) > 0.3] = 0.0
    pose = Pose.from_rt(np.eye(3), [0.0, 0.0, float(index)])
    return Frame(
        image=rng.integers(0, 256, (h, w, 3), dtype=np.uint8),
        intrinsics=k,
        dataset=dataset,
        sequence=sequence,
        frame_key=f"{index:010d}",
        camera=camera,
        timestamp_us=index * 100_000,
        depth=depth,
        depth_kind="lidar",
        semantic=rng.integers(0, 19, (h, w), dtype=np.uint8) if semantic else None,
        world_T_camera=pose,
        camera_height_m=1.65,
        split=split,
        source_files=(f"{sequence}/{index:010d}.png",),
    )


def make_frames(
    n: int,
    *,
    sequences: int = 1,
    size: tuple[int, int] = (48, 24),
    seed: int = 0,
    semantic: bool = False,
) -> list[Frame]:
    """``n`` frames split evenly over ``sequences`` sequences, in sequence then time order."""
    per = -(-n // sequences)
    return [
        make_frame(i, sequence=f"seq{i // per}", size=size, seed=seed, semantic=semantic)
        for i in range(n)
    ]
