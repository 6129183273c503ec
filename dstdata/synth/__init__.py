"""The synthetic driving world, and drives written in each dataset's native layout.

:func:`synthesize` is what ``dstdata synth`` runs: build a world per sequence, drive the
format's native rig (with the user's overrides) through it, and hand the recordings to the
format's writer (:mod:`dstdata.synth.writers`).
"""

from __future__ import annotations

import inspect
import logging
import shutil
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from dstdata.errors import StoreExistsError, UsageError
from dstdata.synth.drive import record_drive
from dstdata.synth.recording import Recording
from dstdata.synth.world import World
from dstdata.synth.writers import WRITERS, get_writer

__all__ = ["WRITERS", "SynthConfig", "record", "synthesize"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class SynthConfig:
    """What to synthesize: ``frames`` per sequence, ``sequences`` drives, ``seed``;
    ``size`` ``(W, H)``, ``fov_deg`` (horizontal) or ``fx`` and ``camera_height_m`` override
    the format's native rig; ``cameras`` picks a subset of its cameras (default: the writer's
    ``DEFAULT_CAMERAS`` if it names some, else all)."""

    frames: int = 20
    sequences: int = 1
    seed: int = 0
    size: tuple[int, int] | None = None
    fov_deg: float | None = None
    fx: float | None = None
    camera_height_m: float | None = None
    cameras: tuple[str, ...] | None = None
    #: First timestamp (µs since the Unix epoch): 2011-09-26 13:00 UTC, a KITTI-like date, so
    #: date-named layouts (KITTI's ``<date>/`` folders) look like the real ones.
    start_time_us: int = 1_317_042_000_000_000

    def __post_init__(self) -> None:
        if self.frames < 1 or self.sequences < 1:
            raise UsageError(f"frames={self.frames}, sequences={self.sequences}: expected ≥ 1")
        if self.fov_deg is not None and self.fx is not None:
            raise UsageError("give --fov-deg or --fx, not both")


def record(
    fmt: str, config: SynthConfig, *, progress: Callable[[int], None] | None = None
) -> list[Recording]:
    """Record ``config.sequences`` drives through the native rig of format ``fmt``.

    Sequence ``s`` drives through its own world, seeded ``seed·1000 + s``; its timestamps start
    at ``start_time_us + s·10⁸`` µs so that sequences never overlap in time.
    """
    writer = get_writer(fmt)
    overrides: dict[str, object] = {
        "size": config.size,
        "fov_deg": config.fov_deg,
        "fx": config.fx,
        "camera_height_m": config.camera_height_m,
    }
    cameras = config.cameras or getattr(writer, "DEFAULT_CAMERAS", None)
    if cameras is not None:
        if "cameras" not in inspect.signature(writer.rig).parameters:
            raise UsageError(f"the {fmt} rig has a fixed set of cameras; drop --cameras")
        overrides["cameras"] = tuple(cameras)
    rig = writer.rig(**overrides)
    recordings = []
    for s in range(config.sequences):
        world_seed = config.seed * 1000 + s
        recordings.append(
            record_drive(
                World.generate(world_seed),
                name=f"seq{s:02d}",
                seed=world_seed,
                cameras=rig.cameras,
                lidar=rig.lidar,
                n_frames=config.frames,
                fps=rig.fps,
                speed_mps=rig.speed_mps,
                camera_height_m=rig.camera_height_m,
                start_timestamp_us=config.start_time_us + s * 100_000_000,
                progress=None if progress is None else (lambda _k: progress(1)),
            )
        )
    return recordings


def synthesize(
    fmt: str,
    out: str | Path,
    config: SynthConfig | None = None,
    *,
    overwrite: bool = False,
    progress: Callable[[int], None] | None = None,
) -> list[Path]:
    """Write a synthetic dataset in format ``fmt`` (one of :data:`WRITERS`) under ``out``.

    Refuses a non-empty ``out`` unless ``overwrite``; returns the files written.
    """
    config = config or SynthConfig()
    out = Path(out)
    if fmt not in WRITERS:
        raise UsageError(f"unknown format {fmt!r}; expected one of {sorted(WRITERS)}")
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out {out}: is a file; expected a folder (empty or absent)")
    if out.exists() and any(out.iterdir()):
        if not overwrite:
            raise StoreExistsError(f"{out} is not empty; pass --overwrite to replace its contents")
        shutil.rmtree(out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:  # a file on the path, no permission
        raise UsageError(f"--out {out}: cannot create the folder ({exc})") from exc
    recordings = record(fmt, config, progress=progress)
    files: list[Path] = get_writer(fmt).write(recordings, out)
    log.info("wrote %d files of %s under %s", len(files), fmt, out)
    return files
