"""Writers of each dataset's native on-disk layout, fed by a ``Recording``.

Every writer module exposes the same two functions:

``rig(*, size: tuple[int, int] | None, fov_deg: float | None, fx: float | None,
camera_height_m: float | None) -> RigPreset``
    The dataset's native sensor rig (camera names, sizes, mountings, LiDAR, frame rate),
    with the user's overrides applied.

``write(recordings: Sequence[Recording], out: Path) -> list[Path]``
    Write the recordings (one per drive/scene) in the native layout under ``out`` and return
    the files written.

The registry maps the ``--format`` names of ``dstdata synth`` to module paths; modules are
imported on first use.
"""

from __future__ import annotations

import importlib
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType
from typing import Protocol

from dstdata.errors import UsageError
from dstdata.synth.recording import CameraSpec, LidarSpec, Recording

__all__ = ["WRITERS", "RigPreset", "Writer", "get_writer"]


@dataclass(frozen=True)
class RigPreset:
    """A native rig: cameras, LiDAR, frame rate (Hz), ego speed (m/s), camera height (m)."""

    cameras: tuple[CameraSpec, ...]
    lidar: LidarSpec
    fps: float
    speed_mps: float
    camera_height_m: float


class Writer(Protocol):
    def rig(
        self,
        *,
        size: tuple[int, int] | None = None,
        fov_deg: float | None = None,
        fx: float | None = None,
        camera_height_m: float | None = None,
    ) -> RigPreset: ...

    def write(self, recordings: Sequence[Recording], out: Path) -> list[Path]: ...


WRITERS: dict[str, str] = {
    "kitti": "dstdata.synth.writers.kitti",
    "vkitti2": "dstdata.synth.writers.vkitti2",
    "ddad": "dstdata.synth.writers.ddad",
    "nuscenes": "dstdata.synth.writers.nuscenes",
    "av2": "dstdata.synth.writers.av2",
    "cityscapes": "dstdata.synth.writers.cityscapes",
    "waymo": "dstdata.synth.writers.waymo",
}


def get_writer(fmt: str) -> ModuleType:
    """The writer module for ``fmt`` (one of :data:`WRITERS`)."""
    try:
        return importlib.import_module(WRITERS[fmt])
    except KeyError:
        raise UsageError(
            f"unknown synthetic format {fmt!r}; expected one of {sorted(WRITERS)}"
        ) from None
