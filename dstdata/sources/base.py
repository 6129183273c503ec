"""The contract every dataset adapter implements, and the record of a planned frame."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar, Protocol, runtime_checkable

from dstdata.types import Frame

__all__ = ["FrameRef", "Source", "SourceOptions"]


@dataclass(frozen=True)
class SourceOptions:
    """What the user asked for: ``camera`` (the dataset's own name; None = the adapter's
    default), ``split`` (a named split) or ``split_file`` (a file in the dataset's split
    syntax), ``depth`` (which ground truth when a dataset has several, e.g. KITTI
    ``velodyne`` or ``annotated``; None = the adapter's default), ``lidar_compensation``
    (``none`` | ``ego``: move each LiDAR return by the ego motion between its capture time and
    the camera trigger; None = the adapter's default, ``ego`` for KITTI raw), ``sweeps``
    (nuScenes: give the camera's non-keyframe images depth from the LiDAR sweep nearest in
    time), ``hood`` (Cityscapes: ``crop`` | ``keep`` the bottom rows showing the ego car's hood;
    None = the adapter's default, ``crop``), ``test_fraction`` (vKITTI2: the last this fraction
    of each sequence's frames is split ``test``, the rest ``train``; None = no such split)."""

    camera: str | None = None
    split: str | None = None
    split_file: Path | None = None
    depth: str | None = None
    lidar_compensation: str | None = None
    test_fraction: float | None = None
    sweeps: bool = False
    hood: str | None = None


@dataclass(frozen=True)
class FrameRef:
    """A frame found while planning, before anything is decoded.

    ``width, height`` are the frame's image size in pixels (the domain canvas is the largest);
    ``files`` the dataset files it will be read from (relative to the root, for provenance and
    errors); ``payload`` whatever else the adapter needs to load it (must pickle).
    """

    sequence: str
    frame_key: str
    camera: str
    timestamp_us: int
    width: int
    height: int
    split: str = ""
    files: tuple[str, ...] = ()
    payload: Mapping[str, Any] = field(default_factory=dict)

    @property
    def name(self) -> str:
        return f"{self.sequence}/{self.frame_key}"


@runtime_checkable
class Source(Protocol):
    """A dataset on disk, read exactly as it ships.

    Construct with ``Adapter(root, options)``; it must pickle (worker processes load frames).
    """

    #: The ``dstdata ingest`` name (``kitti``, ``ddad`` …).
    name: ClassVar[str]
    root: Path

    @property
    def arrays(self) -> Sequence[str]:
        """Store arrays its frames carry (``image`` plus any of depth, semantic, instance …)."""
        ...

    def plan(self) -> list[FrameRef]:
        """Every selected frame, in (sequence, camera, time) order; cheap (no image decode)."""
        ...

    def load(self, ref: FrameRef) -> Frame:
        """Decode one planned frame: image, depth, labels, intrinsics, pose, provenance."""
        ...

    def domain_attrs(self) -> dict[str, Any]:
        """Attributes recorded on the domain (``dataset``, ``camera``, ``depth_cap_m`` …)."""
        ...
