"""Dataset adapters, one module per dataset, all behind :class:`Source`.

This folder is the only place that knows dataset names, layouts and constants.  The registry
maps ``dstdata ingest`` names to ``module:Class``; adapters are imported on first use.
"""

from __future__ import annotations

import importlib
from pathlib import Path

from dstdata.errors import UsageError
from dstdata.sources.base import FrameRef, Source, SourceOptions

__all__ = ["SOURCES", "FrameRef", "Source", "SourceOptions", "open_source"]

SOURCES: dict[str, str] = {
    "kitti": "dstdata.sources.kitti:KittiSource",
    "vkitti2": "dstdata.sources.vkitti2:VKitti2Source",
    "ddad": "dstdata.sources.ddad:DdadSource",
    "nuscenes": "dstdata.sources.nuscenes:NuScenesSource",
    "folder": "dstdata.sources.folder:FolderSource",
    "av2": "dstdata.sources.av2:Av2Source",
    "cityscapes": "dstdata.sources.cityscapes:CityscapesSource",
    "waymo": "dstdata.sources.waymo:WaymoSource",
}


def open_source(name: str, root: str | Path, options: SourceOptions | None = None) -> Source:
    """The adapter ``name`` (one of :data:`SOURCES`) over the dataset at ``root``."""
    try:
        module, cls = SOURCES[name].split(":")
    except KeyError:
        raise UsageError(f"unknown dataset {name!r}; expected one of {sorted(SOURCES)}") from None
    adapter = getattr(importlib.import_module(module), cls)
    options = options or SourceOptions()
    # Options only some adapters read (their EXTRA_OPTIONS) are refused elsewhere, not ignored.
    for opt, unset in (("sweeps", False), ("hood", None), ("test_fraction", None)):
        if getattr(options, opt) != unset and opt not in getattr(adapter, "EXTRA_OPTIONS", ()):
            users = sorted(n for n, ref in SOURCES.items() if opt in _extra_options(ref))
            raise UsageError(f"{name}: option {opt} (--{opt.replace('_', '-')}) is not read by "
                             f"this dataset's reader; it applies to {users}")
    source: Source = adapter(Path(root), options)
    return source


def _extra_options(ref: str) -> tuple[str, ...]:
    module, cls = ref.split(":")
    return tuple(getattr(getattr(importlib.import_module(module), cls), "EXTRA_OPTIONS", ()))
