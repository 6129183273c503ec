"""Synthetic nuScenes (devkit 1.2.0 schema), from recordings.

Layout written under ``out`` (the devkit's ``dataroot``)::

    v1.0-mini/                      the 13 tables, each a JSON list of records with ``token``:
      attribute.json calibrated_sensor.json category.json ego_pose.json instance.json log.json
      map.json sample.json sample_annotation.json sample_data.json scene.json sensor.json
      visibility.json
    maps/<map token>.png            a small placeholder mask (the constructor asserts it exists)
    samples/CAM_FRONT/<logfile>__CAM_FRONT__<timestamp_us>.jpg     keyframes (2 Hz)
    sweeps/CAM_FRONT/<logfile>__CAM_FRONT__<timestamp_us>.jpg      the frames in between
    samples/LIDAR_TOP/<logfile>__LIDAR_TOP__<timestamp_us>.pcd.bin keyframe scans
    sweeps/LIDAR_TOP/<logfile>__LIDAR_TOP__<timestamp_us>.pcd.bin  the others

Conventions (as the devkit reads them):

* quaternions are ``[w, x, y, z]``; ``calibrated_sensor`` is **sensor → ego**
  (``vehicle_T_sensor``), ``camera_intrinsic`` the 3×3 K (``[]`` for the LiDAR);
* ``ego_pose`` is **ego → global** (``world_T_vehicle``) at each sample_data's own timestamp,
  one record per sample_data with ``token == sample_data.token`` (as in the real data).  The
  LiDAR fires ``LidarSpec.time_offset_us`` after the cameras, so projecting a scan goes
  LiDAR → ego(t_lidar) → global → ego(t_cam) → camera, exactly as
  ``NuScenesExplorer.map_pointcloud_to_image`` does;
* ``.pcd.bin`` is float32 × 5 per point: x, y, z (m, LiDAR frame), intensity, ring index;
* images are 8-bit JPEG (quality 95, 4:2:0), written from RGB;
* one recording is one scene and one log; every ``keyframe_every``-th camera frame (12 Hz / 2 Hz
  = 6) is a keyframe (``sample``, timestamp = its LiDAR's), the rest are sweeps whose
  ``sample_token`` names the nearest sample.  Real nuScenes spins its LiDAR at 20 Hz; the
  recording has one scan per camera frame, so here the LiDAR runs at the camera rate (12 Hz);
* scenes take the real v1.0-mini scene names (train ones first, the last quarter val), so split
  helpers such as ``nuscenes.utils.splits.mini_train`` find them;
* ``sample_annotation`` and ``instance`` are empty (the recording carries no boxes).

Tokens are the first 32 hex digits of the sha1 of a seeded id, so the same recordings give
byte-identical files and a different seed gives different tokens.
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import re
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from dstdata.camera import focal_from_fov, resize_intrinsics
from dstdata.errors import UsageError
from dstdata.synth.recording import CameraSpec, LidarSpec, Recording
from dstdata.synth.writers import RigPreset
from dstdata.synth.writers._checks import check_recording
from dstdata.types import Intrinsics, Pose

__all__ = ["LIDAR_CHANNEL", "TABLES", "VERSION", "rig", "write"]

log = logging.getLogger(__name__)

VERSION = "v1.0-mini"
LIDAR_CHANNEL = "LIDAR_TOP"
#: The 13 tables ``NuScenes(...)`` opens.
TABLES = (
    "attribute",
    "calibrated_sensor",
    "category",
    "ego_pose",
    "instance",
    "log",
    "map",
    "sample",
    "sample_annotation",
    "sample_data",
    "scene",
    "sensor",
    "visibility",
)

# The widely copied n015 calibration (formats.md 4.1): CAM_FRONT K (px of 1600x900), sensor->ego.
_CAM_FRONT_K = (1266.417203046554, 1266.417203046554, 816.2670197447984, 491.50706579294757)
_CAM_FRONT_T = (1.70079118954, 0.0159456324149, 1.51095763913)
_CAM_FRONT_Q = (0.4998015430569128, -0.5030316162024876, 0.4997798114386805, -0.49737083824542755)
_LIDAR_T = (0.943713, 0.0, 1.84023)
_LIDAR_Q = (0.7077955119163518, -0.006492242056004365, 0.010646214713995808, -0.7063073142877817)
_WIDTH, _HEIGHT = 1600, 900
_FPS = 12.0
_KEYFRAME_HZ = 2.0
_SPEED_MPS = 6.0
# The LiDAR stamp of a sample trails the CAM_FRONT exposure by some tens of ms in the real data;
# the value is illustrative (not a sourced constant) and makes projections go through two poses.
_LIDAR_AFTER_CAMERA_US = 30_000
_JPEG_QUALITY = 95

# v1.0-mini scene names (nuscenes.utils.splits): mini_train, then mini_val.
_MINI_TRAIN = (
    "scene-0061",
    "scene-0553",
    "scene-0655",
    "scene-0757",
    "scene-0796",
    "scene-1077",
    "scene-1094",
    "scene-1100",
)
_MINI_VAL = ("scene-0103", "scene-0916")
# Real static tables (names and levels as in nuScenes v1.0).
_VISIBILITY = (
    ("1", "v0-40", "visibility of whole object is between 0 and 40%"),
    ("2", "v40-60", "visibility of whole object is between 40 and 60%"),
    ("3", "v60-80", "visibility of whole object is between 60 and 80%"),
    ("4", "v80-100", "visibility of whole object is between 80 and 100%"),
)
_CATEGORIES = (
    ("vehicle.car", "Vehicle designed primarily for personal use."),
    ("human.pedestrian.adult", "Adult subcategory."),
    ("movable_object.barrier", "Temporary road barrier placed in the scene."),
)
_ATTRIBUTES = (
    ("vehicle.moving", "Vehicle is moving."),
    (
        "vehicle.stopped",
        "Vehicle, with a driver/rider in/on it, is currently stationary but has an intent to move.",
    ),
    (
        "vehicle.parked",
        "Vehicle is stationary (usually for longer duration) with no immediate intent to move.",
    ),
)
_NAME_RE = re.compile(r"[A-Z0-9_]+")
# 8x8 all-zero placeholder for the map mask (MapMask opens it lazily, only for map queries).
_MAP_SIZE = 8


def rig(
    *,
    size: tuple[int, int] | None = None,
    fov_deg: float | None = None,
    fx: float | None = None,
    camera_height_m: float | None = None,
) -> RigPreset:
    """nuScenes' native rig: ``CAM_FRONT`` 1600×900 (fx ≈ 1266.4 px, the n015 calibration) and
    the 32-beam ``LIDAR_TOP`` (HDL-32E: −30.67…+10.67°, mounted with its x axis to the right),
    12 Hz, the LiDAR 30 ms after the camera.

    ``size`` ``(W, H)`` px resizes the camera (intrinsics scaled per axis); ``fov_deg``
    (horizontal, degrees) or ``fx`` (px, at the final size) sets its focal length (``fy = fx``);
    ``camera_height_m`` is the camera's height above the ground (m, the ego origin being on the
    ground), the LiDAR keeps its native offset from it.
    """
    if fov_deg is not None and fx is not None:
        raise UsageError(f"give fov_deg={fov_deg!r} or fx={fx!r}, not both")
    height = _CAM_FRONT_T[2] if camera_height_m is None else float(camera_height_m)
    if not (math.isfinite(height) and height > 0):
        raise UsageError(f"camera_height_m={camera_height_m!r}, expected metres > 0")
    dz = height - _CAM_FRONT_T[2]
    k = Intrinsics(*_CAM_FRONT_K, _WIDTH, _HEIGHT)
    if size is not None:
        k = resize_intrinsics(k, int(size[0]), int(size[1]))
    if fov_deg is not None or fx is not None:
        f = focal_from_fov(fov_deg, k.width) if fov_deg is not None else float(fx or 0)
        k = Intrinsics(f, f * k.fy / k.fx, k.cx, k.cy, k.width, k.height)
    x, y, _ = _CAM_FRONT_T
    cam = CameraSpec("CAM_FRONT", k, Pose.from_quat_wxyz(_unit(_CAM_FRONT_Q), [x, y, height]))
    lx, ly, lz = _LIDAR_T
    lidar = LidarSpec(
        vehicle_T_lidar=Pose.from_quat_wxyz(_unit(_LIDAR_Q), [lx, ly, lz + dz]),
        elevations_deg=tuple(float(e) for e in np.linspace(-30.67, 10.67, 32)),
        azimuth_step_deg=1 / 3,
        min_range_m=1.0,
        max_range_m=70.0,
        time_offset_us=_LIDAR_AFTER_CAMERA_US,
    )
    return RigPreset((cam,), lidar, _FPS, _SPEED_MPS, height)


def _unit(q: Sequence[float]) -> list[float]:
    n = math.sqrt(sum(v * v for v in q))
    return [v / n for v in q]


# --------------------------------------------------------------------------------------------


def _token(*parts: object) -> str:
    return hashlib.sha1("/".join(str(p) for p in parts).encode()).hexdigest()[:32]


def _quat(p: Pose) -> list[float]:
    return [float(v) for v in p.quat_wxyz()]


def _vec(p: Pose) -> list[float]:
    return [float(v) for v in p.translation]


def _dumps(table: list[dict[str, Any]]) -> bytes:
    return (json.dumps(table, indent=0, allow_nan=False) + "\n").encode()


def _utc(timestamp_us: int) -> datetime:
    try:
        return datetime(1970, 1, 1, tzinfo=UTC) + timedelta(microseconds=int(timestamp_us))
    except OverflowError:
        raise UsageError(f"timestamp {timestamp_us} µs is outside years 1-9999") from None


def _check_recording(rec: Recording) -> None:
    check_recording(rec, dataset="nuScenes", lidar_name=LIDAR_CHANNEL, name_pattern=_NAME_RE)


def _write_jpeg(path: Path, rgb: NDArray[np.uint8]) -> None:
    ok, buf = cv2.imencode(
        ".jpg", np.ascontiguousarray(rgb[:, :, ::-1]), [cv2.IMWRITE_JPEG_QUALITY, _JPEG_QUALITY]
    )
    if not ok:
        raise UsageError(f"OpenCV could not encode {path}")
    path.write_bytes(buf.tobytes())


def _pcd_bin(points: NDArray[np.float32], ring: NDArray[np.uint8]) -> bytes:
    arr = np.empty((points.shape[0], 5), dtype="<f4")
    arr[:, :4] = points
    arr[:, 4] = ring
    return arr.tobytes()


class _Tables:
    """The 13 tables under construction (lists of records, in insertion order)."""

    def __init__(self) -> None:
        self.t: dict[str, list[dict[str, Any]]] = {name: [] for name in TABLES}

    def add(self, table: str, record: dict[str, Any]) -> dict[str, Any]:
        self.t[table].append(record)
        return record


def _scene_names(n: int) -> list[tuple[str, str]]:
    """(scene name, split) per recording: mini_train names first, the last quarter mini_val."""
    n_val = 0 if n < 2 else max(1, n // 4)
    n_train = n - n_val
    out = []
    for i in range(n):
        split = "train" if i < n_train else "val"
        pool, j = (_MINI_TRAIN, i) if split == "train" else (_MINI_VAL, i - n_train)
        if j < len(pool):
            out.append((pool[j], split))
        else:
            out.append((f"scene-{9000 + i:04d}", split))
    if n_train > len(_MINI_TRAIN) or n_val > len(_MINI_VAL):
        log.warning(
            "%d scenes exceed the v1.0-mini names (8 train, 2 val); the rest are "
            "named scene-9xxx and are in no devkit split",
            n,
        )
    return out


def _write_scene(
    rec: Recording,
    i: int,
    name: str,
    split: str,
    tabs: _Tables,
    out: Path,
    keyframe_every: int,
    pool: ThreadPoolExecutor,
) -> list[Path]:
    """Add one recording's records to ``tabs`` and write its sensor files; return the files."""
    seed_id = (rec.name, rec.seed)
    first = rec.frames[0]
    start = _utc(min([first.lidar.timestamp_us] + [r.timestamp_us for r in first.cameras.values()]))
    logfile = f"s{i:03d}-{start:%Y-%m-%d-%H-%M-%S}+0000"
    log_tok = _token("log", *seed_id)
    tabs.add(
        "log",
        {
            "token": log_tok,
            "logfile": logfile,
            "vehicle": f"s{i:03d}",
            "date_captured": f"{start:%Y-%m-%d}",
            "location": "synth-procedural",
        },
    )
    scene_tok = _token("scene", *seed_id)
    cs_tok = {}
    for c in rec.cameras:
        k = c.intrinsics
        cs_tok[c.name] = _token("calibrated_sensor", *seed_id, c.name)
        tabs.add(
            "calibrated_sensor",
            {
                "token": cs_tok[c.name],
                "sensor_token": _token("sensor", c.name),
                "translation": _vec(c.vehicle_T_camera),
                "rotation": _quat(c.vehicle_T_camera),
                "camera_intrinsic": [[k.fx, 0.0, k.cx], [0.0, k.fy, k.cy], [0.0, 0.0, 1.0]],
            },
        )
    cs_tok[LIDAR_CHANNEL] = _token("calibrated_sensor", *seed_id, LIDAR_CHANNEL)
    v_l = rec.lidar.vehicle_T_lidar
    tabs.add(
        "calibrated_sensor",
        {
            "token": cs_tok[LIDAR_CHANNEL],
            "sensor_token": _token("sensor", LIDAR_CHANNEL),
            "translation": _vec(v_l),
            "rotation": _quat(v_l),
            "camera_intrinsic": [],
        },
    )

    n = len(rec.frames)
    keys = list(range(0, n, keyframe_every))
    sample_tok = [_token("sample", *seed_id, j) for j in keys]
    for s, j in enumerate(keys):
        tabs.add(
            "sample",
            {
                "token": sample_tok[s],
                "timestamp": int(rec.frames[j].lidar.timestamp_us),
                "scene_token": scene_tok,
                "prev": sample_tok[s - 1] if s > 0 else "",
                "next": sample_tok[s + 1] if s + 1 < len(keys) else "",
            },
        )
    tabs.add(
        "scene",
        {
            "token": scene_tok,
            "name": name,
            "log_token": log_tok,
            "nbr_samples": len(keys),
            "first_sample_token": sample_tok[0],
            "last_sample_token": sample_tok[-1],
            "description": f"dstdata synthetic drive {rec.name!r}, seed {rec.seed} ({split})",
        },
    )

    def nearest_sample(j: int) -> str:
        return sample_tok[min(range(len(keys)), key=lambda s: (abs(keys[s] - j), keys[s]))]

    files: list[Path] = []
    jobs = []
    for channel in [c.name for c in rec.cameras] + [LIDAR_CHANNEL]:
        is_lidar = channel == LIDAR_CHANNEL
        for sub in ("samples", "sweeps"):
            (out / sub / channel).mkdir(parents=True, exist_ok=True)
        toks = [_token("sample_data", *seed_id, channel, j) for j in range(n)]
        for j, f in enumerate(rec.frames):
            key = j % keyframe_every == 0
            if is_lidar:
                ts, ego = int(f.lidar.timestamp_us), f.world_T_vehicle_lidar_time
                ext, w, h, fmt = "pcd.bin", 0, 0, "pcd"
            else:
                ts, ego = int(f.cameras[channel].timestamp_us), f.world_T_vehicle_camera_time
                k = rec.camera(channel).intrinsics
                ext, w, h, fmt = "jpg", k.width, k.height, "jpg"
            rel = f"{'samples' if key else 'sweeps'}/{channel}/{logfile}__{channel}__{ts}.{ext}"
            if is_lidar:
                (out / rel).write_bytes(_pcd_bin(f.lidar.points, f.lidar.ring))
            else:
                jobs.append(pool.submit(_write_jpeg, out / rel, f.cameras[channel].image))
            files.append(out / rel)
            tabs.add(
                "ego_pose",
                {
                    "token": toks[j],
                    "timestamp": ts,
                    "rotation": _quat(ego),
                    "translation": _vec(ego),
                },
            )
            tabs.add(
                "sample_data",
                {
                    "token": toks[j],
                    "sample_token": nearest_sample(j),
                    "ego_pose_token": toks[j],
                    "calibrated_sensor_token": cs_tok[channel],
                    "timestamp": ts,
                    "fileformat": fmt,
                    "is_key_frame": key,
                    "height": h,
                    "width": w,
                    "filename": rel,
                    "prev": toks[j - 1] if j > 0 else "",
                    "next": toks[j + 1] if j + 1 < n else "",
                },
            )
    for job in jobs:
        job.result()
    return files


def write(
    recordings: Sequence[Recording],
    out: Path,
    *,
    version: str = VERSION,
    keyframe_hz: float = _KEYFRAME_HZ,
) -> list[Path]:
    """Write ``recordings`` (one scene and log each) as a nuScenes ``dataroot`` under ``out``.

    ``version`` names the table folder (``NuScenes(version=..., dataroot=out)``);
    ``keyframe_hz`` the sample rate: every ``round(fps / keyframe_hz)``-th frame is a keyframe.
    Returns the files written.  Existing files of the same names are replaced.
    """
    if not recordings:
        raise UsageError("no recordings to write; expected at least one")
    if not re.fullmatch(r"[A-Za-z0-9._-]+", version):
        raise UsageError(f"version={version!r}, expected a folder name like 'v1.0-mini'")
    if not (math.isfinite(keyframe_hz) and keyframe_hz > 0):
        raise UsageError(f"keyframe_hz={keyframe_hz!r}, expected Hz > 0")
    fps = {r.fps for r in recordings}
    if len(fps) != 1:
        raise UsageError(f"recordings have frame rates {sorted(fps)} Hz, expected one rate")
    keyframe_every = max(1, round(fps.pop() / keyframe_hz))
    seen = {(r.name, r.seed) for r in recordings}
    if len(seen) != len(recordings):
        raise UsageError("recordings must differ in (name, seed): tokens derive from them")
    for r in recordings:
        _check_recording(r)

    out = Path(out)
    (out / version).mkdir(parents=True, exist_ok=True)
    (out / "maps").mkdir(exist_ok=True)
    tabs = _Tables()
    files: list[Path] = []
    with ThreadPoolExecutor(max_workers=4) as pool:
        for i, (rec, (name, split)) in enumerate(
            zip(recordings, _scene_names(len(recordings)), strict=True)
        ):
            files += _write_scene(rec, i, name, split, tabs, out, keyframe_every, pool)
            log.info("nuScenes %s (%s, %s): %d frames", name, rec.name, split, len(rec.frames))

    channels: dict[str, str] = {}
    for r in recordings:
        channels.update({c.name: "camera" for c in r.cameras})
    channels[LIDAR_CHANNEL] = "lidar"
    for ch in sorted(channels):
        tabs.add("sensor", {"token": _token("sensor", ch), "channel": ch, "modality": channels[ch]})
    for tok, level, desc in _VISIBILITY:
        tabs.add("visibility", {"token": tok, "level": level, "description": desc})
    for cname, desc in _CATEGORIES:
        tabs.add(
            "category", {"token": _token("category", cname), "name": cname, "description": desc}
        )
    for aname, desc in _ATTRIBUTES:
        tabs.add(
            "attribute", {"token": _token("attribute", aname), "name": aname, "description": desc}
        )
    map_tok = _token("map", *sorted(seen))
    map_rel = f"maps/{map_tok}.png"
    ok, png = cv2.imencode(".png", np.zeros((_MAP_SIZE, _MAP_SIZE), np.uint8))
    if not ok:
        raise UsageError("OpenCV could not encode the map mask")
    (out / map_rel).write_bytes(png.tobytes())
    files.append(out / map_rel)
    tabs.add(
        "map",
        {
            "token": map_tok,
            "category": "semantic_prior",
            "filename": map_rel,
            "log_tokens": [r["token"] for r in tabs.t["log"]],
        },
    )
    for table, records in tabs.t.items():
        path = out / version / f"{table}.json"
        path.write_bytes(_dumps(records))
        files.append(path)
    return sorted(files)
