"""The main job on the embedded synthetic default: ``dstdata demo``.

1. Write two synthetic drives in KITTI raw's layout and one in DDAD's (DGP) layout;
2. ingest both, as a data engineer would ingest the real datasets;
3. adjust KITTI (the labelled source) onto the DDAD camera's canvas (the target), and DDAD's
   own frames onto the same canvas;
4. validate the store (deep) and summarize it, and save a preview of one adjusted frame.
"""

from __future__ import annotations

import logging
import shutil
from collections.abc import Callable
from pathlib import Path

from dstdata.adjust import adjust_domain, canvas_from_domain
from dstdata.ingest import ingest
from dstdata.sources import SourceOptions, open_source
from dstdata.store import create_store
from dstdata.synth import SynthConfig, synthesize
from dstdata.validate import Finding, validate_store
from dstdata.view.info import DomainSummary, summarize
from dstdata.view.preview import save_preview

__all__ = ["CANVAS_SIZE", "run_demo"]

log = logging.getLogger(__name__)

#: The demo's target canvas ``(W, H)``: DDAD's front camera at a quarter of its resolution.
CANVAS_SIZE = (484, 304)


def run_demo(
    out: str | Path,
    *,
    frames: int = 12,
    seed: int = 0,
    overwrite: bool = False,
    progress: Callable[[int], None] | None = None,
) -> tuple[list[DomainSummary], list[Finding], Path]:
    """Build the demo store at ``out`` (raw layouts under ``<out>-raw``); return its summary,
    its validation findings and the path of the preview PNG."""
    out = Path(out)
    raw = out.parent / f"{out.name}-raw"
    if overwrite and raw.exists():
        shutil.rmtree(raw)
    store = create_store(out, overwrite=overwrite)  # first: a bad --out fails before rendering
    layouts = {
        "kitti": SynthConfig(frames=frames, sequences=2, seed=seed, size=(621, 188)),
        "ddad": SynthConfig(frames=frames, seed=seed + 1, size=CANVAS_SIZE),
    }
    for fmt, config in layouts.items():
        if not (raw / fmt).exists():  # a rerun reuses what it wrote, like a real dataset
            synthesize(fmt, raw / fmt, config, progress=progress)
    # Velodyne depth on every frame (the annotated maps skip 5 frames at each end of a drive)
    kitti = open_source("kitti", raw / "kitti", SourceOptions(depth="velodyne"))
    ingest(kitti, store, "kitti", shard_frames=8)
    ingest(open_source("ddad", raw / "ddad"), store, "ddad", shard_frames=8)
    canvas = canvas_from_domain(store.domain("ddad"), *CANVAS_SIZE)
    adjust_domain(store, "kitti", "kitti_on_ddad", canvas, target="ddad")
    adjust_domain(store, "ddad", "ddad_on_ddad", canvas, target="ddad")
    preview = out.parent / f"{out.name}-preview.png"
    save_preview(store.domain("kitti_on_ddad"), frames // 2, preview)
    return summarize(store), validate_store(store.url, deep=True), preview
