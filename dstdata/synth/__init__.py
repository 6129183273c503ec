"""The synthetic driving world, and drives written in each dataset's native layout.

:func:`synthesize` is what ``dstdata synth`` runs: build a world per sequence, drive the
format's native rig (with the user's overrides) through it, and hand the recordings to the
format's writer (:mod:`dstdata.synth.writers`).
"""

from __future__ import annotations

import inspect
import logging
import math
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
    ``DEFAULT_CAMERAS`` if it names some, else all).

    World and drive options (None: the world's and rig's defaults, so a config without them
    draws today's worlds): ``speed_mps`` the ego's speed; ``moving`` moving vehicles per
    world (default 12), ``oncoming_share`` the share of them in the oncoming lanes (default
    round robin over the three lanes: two thirds); ``lead_gap_m`` a car ahead in the ego's
    lane, its rear that many metres ahead of the first camera at the start, driving
    ``lead_faster_mps`` faster than the ego (0: it keeps its distance, a moving car that
    looks static; > 0: it pulls away, looking farther than it is); ``truth`` also records
    and writes the static-scene depth and forward optical flow
    (:func:`dstdata.synth.drive.record_drive`; written by the writers that carry them,
    vKITTI2's).  See :meth:`World.generate`."""

    frames: int = 20
    sequences: int = 1
    seed: int = 0
    size: tuple[int, int] | None = None
    fov_deg: float | None = None
    fx: float | None = None
    camera_height_m: float | None = None
    cameras: tuple[str, ...] | None = None
    speed_mps: float | None = None
    moving: int | None = None
    oncoming_share: float | None = None
    lead_gap_m: float | None = None
    lead_faster_mps: float = 0.0
    truth: bool = False
    #: First timestamp (µs since the Unix epoch): 2011-09-26 13:00 UTC, a KITTI-like date, so
    #: date-named layouts (KITTI's ``<date>/`` folders) look like the real ones.
    start_time_us: int = 1_317_042_000_000_000

    def __post_init__(self) -> None:
        if self.frames < 1 or self.sequences < 1:
            raise UsageError(f"frames={self.frames}, sequences={self.sequences}: expected ≥ 1")
        if self.fov_deg is not None and self.fx is not None:
            raise UsageError("give --fov-deg or --fx, not both")
        if self.speed_mps is not None and not (math.isfinite(self.speed_mps)
                                               and self.speed_mps >= 0):
            raise UsageError(f"speed_mps={self.speed_mps} (--speed): expected m/s >= 0")
        if self.moving is not None and self.moving < 0:
            raise UsageError(f"moving={self.moving} (--moving): expected a count >= 0")
        if self.oncoming_share is not None and not 0.0 <= self.oncoming_share <= 1.0:
            raise UsageError(f"oncoming_share={self.oncoming_share} (--oncoming-share): "
                             "expected a share in [0, 1]")
        if self.lead_gap_m is not None and not (math.isfinite(self.lead_gap_m)
                                                and self.lead_gap_m > 0):
            raise UsageError(f"lead_gap_m={self.lead_gap_m} (--lead-gap): expected metres > 0")
        if not (math.isfinite(self.lead_faster_mps) and self.lead_faster_mps >= 0):
            raise UsageError(f"lead_faster_mps={self.lead_faster_mps} (--lead-faster): "
                             "expected m/s >= 0 (a slower lead car would meet the ego)")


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
    speed = rig.speed_mps if config.speed_mps is None else config.speed_mps
    lead = None
    if config.lead_gap_m is not None:  # the ego starts at x = 0
        cam_x = float(rig.cameras[0].vehicle_T_camera.translation[0])
        lead = (cam_x + config.lead_gap_m, speed + config.lead_faster_mps)

    def world(seed: int) -> World:
        if config.moving is None:
            return World.generate(seed, oncoming_share=config.oncoming_share, lead=lead)
        return World.generate(seed, n_moving=config.moving,
                              oncoming_share=config.oncoming_share, lead=lead)

    recordings = []
    for s in range(config.sequences):
        world_seed = config.seed * 1000 + s
        recordings.append(
            record_drive(
                world(world_seed),
                name=f"seq{s:02d}",
                seed=world_seed,
                cameras=rig.cameras,
                lidar=rig.lidar,
                n_frames=config.frames,
                fps=rig.fps,
                speed_mps=speed,
                camera_height_m=rig.camera_height_m,
                start_timestamp_us=config.start_time_us + s * 100_000_000,
                progress=None if progress is None else (lambda _k: progress(1)),
                truth=config.truth,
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
