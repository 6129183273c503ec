"""The main job on the embedded synthetic default: ``dstdata demo``.

Drives the synthetic world with a KITTI-like rig, writes the frames into a store as a domain,
validates the store and returns its summary.  Later stages (ingest of the native layouts,
FOV adjustment, training) extend this same pipeline.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from pathlib import Path

from dstdata.info import DomainSummary, summarize
from dstdata.store import create_store, spec_for_frames, write_frames
from dstdata.synth import SynthConfig, record
from dstdata.synth.frames import recording_frames
from dstdata.validate import Finding, validate_store

__all__ = ["run_demo"]

log = logging.getLogger(__name__)

#: Far limit of the demo's dense depth (metres); farther pixels are stored invalid.
DEPTH_CAP_M = 120.0


def run_demo(
    out: str | Path,
    *,
    frames: int = 12,
    size: tuple[int, int] = (621, 188),
    seed: int = 0,
    overwrite: bool = False,
    progress: Callable[[int], None] | None = None,
) -> tuple[list[DomainSummary], list[Finding]]:
    """Build the demo store at ``out``; return its summary and validation findings."""
    config = SynthConfig(frames=frames, sequences=2, seed=seed, size=size)
    recordings = record("kitti", config, progress=progress)
    store = create_store(out, overwrite=overwrite)
    frs = recording_frames(
        recordings, camera="image_02", dataset="synth-kitti", max_depth_m=DEPTH_CAP_M
    )
    spec = spec_for_frames(
        frs,
        shard_frames=8,
        attrs={"dataset": "synth-kitti", "camera": "image_02", "depth_cap_m": DEPTH_CAP_M},
    )
    write_frames(store, "synth_kitti", frs, spec=spec, overwrite=overwrite)
    return summarize(store), validate_store(store.url, deep=True)
