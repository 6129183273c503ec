"""Synthetic Argoverse 2 Sensor Dataset logs, from recordings.

Layout written under ``out`` (the sensor dataset root; one log per recording)::

    <split>/<log_id>/                          split: train | val (the last quarter of the logs)
      calibration/intrinsics.feather           sensor_name, fx_px, fy_px, cx_px, cy_px,
                                               k1, k2, k3, height_px, width_px (one row a camera)
      calibration/egovehicle_SE3_sensor.feather  sensor_name, qw, qx, qy, qz, tx_m, ty_m, tz_m
      city_SE3_egovehicle.feather              timestamp_ns, qw, qx, qy, qz, tx_m, ty_m, tz_m
      sensors/cameras/<camera>/<timestamp_ns>.jpg   JPEG (quality 95)
      sensors/lidar/<timestamp_ns>.feather     x, y, z (float16, m, egovehicle frame),
                                               intensity (uint8), laser_number (uint8),
                                               offset_ns (uint32)

as the av2 devkit reads them (``av2.utils.io``, ``PinholeCamera.from_feather``,
``Sweep.from_feather``; the tables and their columns are those of the Argoverse 2 user guide,
``guide/src/datasets/sensor.md`` of argoverse/av2-api).  ``annotations.feather`` and ``map/``
are not written (the recordings carry no boxes or lanes; the projection needs neither).

Conventions, as the real data has them:

* cameras fire at 20 Hz, the LiDAR sweeps at 10 Hz: every other recorded scan is written (the
  one after camera frames 0, 2, 4, …), ``LidarSpec.time_offset_us`` (10 ms) after its camera
  frame, so an odd frame's nearest sweep is 40 ms old and the ego moves in between;
* LiDAR returns are in the **egovehicle** frame at the sweep's timestamp (the real sweeps are
  motion-compensated to it and aggregated from both VLP-32C), stored as float16 as in the
  release (the user guide's printed values sit on the float16 grid); ``laser_number`` is the
  beam index, ``offset_ns`` 0 (the recording's sweeps are instantaneous);
* the egovehicle origin is the rear-axle centre :data:`EGO_ABOVE_GROUND_M` above the ground
  (the Argoverse maintainers' statement for Argoverse 1, argoverse-api#286), so every
  ``tz_m`` is the recording's vehicle-frame height minus that;
* ``city_SE3_egovehicle`` holds one row per sensor timestamp: the LiDAR's (whole µs) and each
  of the nine cameras' (a few ns apart from each other, as in the real tables, whether or not
  that camera is rendered), so two rows may be 1 ns apart.  The city frame is the world turned
  by :data:`CITY_YAW_DEG` and moved by :data:`CITY_OFFSET_M` (real logs sit far from the city
  origin);
* ``intrinsics.feather`` lists ``k1 k2 k3`` though the images are pinhole (the release's images
  are undistorted and its coefficients describe the raw lens; see docs/sources/av2.md): the
  writer writes the recording's pinhole renders with the guide's coefficients.

Values that the guide prints in full (every ``egovehicle_SE3_sensor`` row, ``fx_px``,
``cx_px``, ``k2``, ``k3``, the image sizes) are the guide's; ``cy_px`` and ``k1`` are cut from
its printout and are illustrative.  Log ids are uuid-shaped sha1 digests of (name, seed).
"""

from __future__ import annotations

import hashlib
import logging
import math
import re
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pyarrow as pa
import pyarrow.feather as feather
from numpy.typing import NDArray

from dstdata.camera import focal_from_fov, resize_intrinsics
from dstdata.errors import UsageError
from dstdata.synth.recording import CameraSpec, LidarSpec, Recording
from dstdata.synth.writers import RigPreset
from dstdata.synth.writers._checks import check_recording
from dstdata.types import Intrinsics, Pose

__all__ = [
    "ALL_CAMERAS",
    "CITY_OFFSET_M",
    "CITY_YAW_DEG",
    "EGO_ABOVE_GROUND_M",
    "RING_CAMERAS",
    "city_T_world",
    "rig",
    "write",
]

log = logging.getLogger(__name__)

#: The seven ring cameras, in the order of the real calibration tables.
RING_CAMERAS = ("ring_front_center", "ring_front_left", "ring_front_right", "ring_rear_left",
                "ring_rear_right", "ring_side_left", "ring_side_right")
#: Every camera of the rig (the pose table holds all their timestamps).
ALL_CAMERAS = (*RING_CAMERAS, "stereo_front_left", "stereo_front_right")
#: Rear-axle centre above the ground (m): "around 33 cm" (argoverse-api#286, Argoverse 1).
EGO_ABOVE_GROUND_M = 0.33
#: The city frame: the world turned by this yaw (degrees) about z, then moved by this (m).
CITY_YAW_DEG = 63.0
CITY_OFFSET_M = (2148.5, 1275.25, -24.25)

# The user guide's egovehicle_SE3_sensor rows (qw, qx, qy, qz, tx, ty, tz; log 54bc6dbc…).
_EGO_SE3: dict[str, tuple[float, ...]] = {
    "ring_front_center": (0.502809, -0.499689, 0.500147, -0.497340, 1.631216, -0.000779, 1.432780),
    "ring_front_left": (0.635526, -0.671957, 0.275463, -0.262107, 1.550015, 0.197539, 1.431329),
    "ring_front_right": (0.264354, -0.278344, 0.671740, -0.633567, 1.554057, -0.194171, 1.430575),
    "ring_rear_left": (0.600598, -0.603227, -0.371096, 0.371061, 1.104117, 0.124369, 1.446070),
    "ring_rear_right": (-0.368149, 0.369885, 0.603626, -0.602733, 1.103432, -0.128317, 1.428135),
    "ring_side_left": (0.684152, -0.724938, -0.058345, 0.054735, 1.310427, 0.267904, 1.433233),
    "ring_side_right": (-0.053810, 0.056105, 0.727113, -0.682103, 1.310236, -0.273345, 1.435529),
    "stereo_front_left": (0.500421, -0.499934, 0.501241, -0.498399, 1.625085, 0.248148, 1.222831),
    "stereo_front_right": (0.500885, -0.503584, 0.498793, -0.496713, 1.633076, -0.250872,
                           1.222173),
    "up_lidar": (0.999996, 0.000000, 0.000000, -0.002848, 1.350180, 0.000000, 1.640420),
    "down_lidar": (-0.000089, -0.994497, 0.104767, 0.000243, 1.355162, 0.000133, 1.565252),
}
# The guide's intrinsics: fx (= fy), cx, k2, k3, (W, H); cy and k1 illustrative (cut there).
_INTRINSICS: dict[str, tuple[float, float, float, float, float, float, tuple[int, int]]] = {
    "ring_front_center": (1773.504272, 775.826693, 1023.2, -0.245, -0.212167, 0.328694,
                          (1550, 2048)),
    "ring_front_left": (1682.010713, 1025.068254, 777.4, -0.181, -0.136984, 0.209330,
                        (2048, 1550)),
    "ring_front_right": (1684.834479, 1024.373455, 776.1, -0.180, -0.133341, 0.208709,
                         (2048, 1550)),
    "ring_rear_left": (1686.494558, 1025.655905, 775.9, -0.179, -0.129761, 0.202326, (2048, 1550)),
    "ring_rear_right": (1683.375120, 1024.381124, 774.8, -0.178, -0.129331, 0.201599,
                        (2048, 1550)),
    "ring_side_left": (1684.902403, 1027.822264, 776.3, -0.176, -0.124561, 0.196519, (2048, 1550)),
    "ring_side_right": (1682.936559, 1024.948976, 775.6, -0.172, -0.109515, 0.179383,
                        (2048, 1550)),
}
# Nanoseconds each camera's timestamp sits past the whole µs of its frame (the real tables show
# camera stamps ending …927217, …927219: a few ns apart per camera, not µs-aligned).
_CAMERA_NS = {name: 217 + 2 * i for i, name in enumerate(ALL_CAMERAS)}
_FPS = 20.0
_LIDAR_EVERY = 2  # 10 Hz sweeps against 20 Hz cameras
_LIDAR_AFTER_CAMERA_US = 10_000
_SPEED_MPS = 8.0
_JPEG_QUALITY = 95
_NAME_RE = re.compile(r"(ring|stereo)_[a-z_]+")

#: Cameras ``dstdata synth --format av2`` renders unless ``--cameras`` names others (each
#: 1550×2048 render costs about a second; ``rig(cameras=RING_CAMERAS)`` gives the full ring).
DEFAULT_CAMERAS: tuple[str, ...] = ("ring_front_center",)


def _unit(q: Sequence[float]) -> list[float]:
    n = math.sqrt(sum(v * v for v in q))
    return [v / n for v in q]


def _vehicle_T(name: str) -> Pose:
    """A sensor's mounting in our vehicle frame (origin on the ground): the guide's
    ``egovehicle_SE3_sensor`` raised by :data:`EGO_ABOVE_GROUND_M`."""
    qw, qx, qy, qz, tx, ty, tz = _EGO_SE3[name]
    return Pose.from_quat_wxyz(_unit([qw, qx, qy, qz]), [tx, ty, tz + EGO_ABOVE_GROUND_M])


def city_T_world() -> Pose:
    """The city frame of every synthetic log, from the world frame (z up)."""
    a = math.radians(CITY_YAW_DEG)
    rz = [[math.cos(a), -math.sin(a), 0.0], [math.sin(a), math.cos(a), 0.0], [0.0, 0.0, 1.0]]
    return Pose.from_rt(rz, CITY_OFFSET_M)


_VEHICLE_T_EGO = Pose.from_rt(np.eye(3), [0.0, 0.0, EGO_ABOVE_GROUND_M])


def rig(
    *,
    size: tuple[int, int] | None = None,
    fov_deg: float | None = None,
    fx: float | None = None,
    camera_height_m: float | None = None,
    cameras: Sequence[str] | None = None,
) -> RigPreset:
    """Argoverse 2's ring: seven cameras (``ring_front_center`` 1550×2048 portrait, the others
    2048×1550) mounted as the user guide's calibration, and one 64-beam LiDAR where the two
    stacked VLP-32C sit (−25…+15°, 0.4° azimuth steps: coarser than the real 0.2°, to keep
    tests fast), 20 Hz cameras, the LiDAR 10 ms after its camera frame.

    ``size`` ``(W, H)`` px resizes every camera (intrinsics scaled per axis); ``fov_deg`` or
    ``fx`` sets ``ring_front_center``'s focal (``fy = fx``); ``camera_height_m`` is that
    camera's height above the ground (m; the guide's mounting gives 1.43 + 0.33), the other
    sensors keep their offsets from it; ``cameras`` picks a subset of :data:`RING_CAMERAS`.
    """
    if fov_deg is not None and fx is not None:
        raise UsageError(f"give fov_deg={fov_deg!r} or fx={fx!r}, not both")
    names = tuple(RING_CAMERAS if cameras is None else cameras)
    unknown = [n for n in names if n not in _INTRINSICS]
    if unknown or not names:
        raise UsageError(f"Argoverse 2 cameras {unknown or names!r} unknown; expected some of "
                         f"{RING_CAMERAS}")
    native = float(_vehicle_T(RING_CAMERAS[0]).translation[2])
    height = native if camera_height_m is None else float(camera_height_m)
    if not (math.isfinite(height) and height > 0):
        raise UsageError(f"camera_height_m={camera_height_m!r}, expected metres > 0")
    lift = Pose.from_rt(np.eye(3), [0.0, 0.0, height - native])
    specs = []
    for name in names:
        f, cx, cy, *_k, (w, h) = _INTRINSICS[name]
        k = Intrinsics(f, f, cx, cy, w, h)
        if size is not None:
            k = resize_intrinsics(k, int(size[0]), int(size[1]))
        if name == RING_CAMERAS[0] and (fov_deg is not None or fx is not None):
            new = focal_from_fov(fov_deg, k.width) if fov_deg is not None else float(fx or 0)
            k = Intrinsics(new, new * k.fy / k.fx, k.cx, k.cy, k.width, k.height)
        specs.append(CameraSpec(name, k, lift @ _vehicle_T(name)))
    lidar = LidarSpec(
        vehicle_T_lidar=lift @ _vehicle_T("up_lidar"),
        elevations_deg=tuple(float(e) for e in np.linspace(-25.0, 15.0, 64)),
        azimuth_step_deg=0.4,
        min_range_m=1.0,
        max_range_m=200.0,
        time_offset_us=_LIDAR_AFTER_CAMERA_US,
    )
    return RigPreset(tuple(specs), lidar, _FPS, _SPEED_MPS, height)


# --------------------------------------------------------------------------------------------


def log_id(rec: Recording) -> str:
    """The uuid-shaped log id of a recording (sha1 of its name and seed)."""
    h = hashlib.sha1(f"av2/{rec.name}/{rec.seed}".encode()).hexdigest()
    return f"{h[:8]}-{h[8:12]}-{h[12:16]}-{h[16:20]}-{h[20:32]}"


def _pose_row(p: Pose) -> list[float]:
    return [*(float(v) for v in p.quat_wxyz()), *(float(v) for v in p.translation)]


_POSE_COLS = ("qw", "qx", "qy", "qz", "tx_m", "ty_m", "tz_m")


def _write_feather(path: Path, columns: dict[str, Any]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    feather.write_feather(pa.table(columns), str(path))


def _write_jpeg(path: Path, rgb: NDArray[np.uint8]) -> None:
    ok, buf = cv2.imencode(".jpg", np.ascontiguousarray(rgb[:, :, ::-1]),
                           [cv2.IMWRITE_JPEG_QUALITY, _JPEG_QUALITY])
    if not ok:
        raise UsageError(f"OpenCV could not encode {path}")
    path.write_bytes(buf.tobytes())


def _default_splits(n: int) -> list[str]:
    n_val = 0 if n < 2 else max(1, n // 4)
    return ["train"] * (n - n_val) + ["val"] * n_val


def _write_log(rec: Recording, root: Path, pool: ThreadPoolExecutor) -> list[Path]:
    files: list[Path] = []
    cams = list(rec.cameras)
    city_T_vehicle = [city_T_world() @ f.world_T_vehicle_camera_time for f in rec.frames]
    ego_T_vehicle = _VEHICLE_T_EGO.inverse()

    # calibration: the rendered cameras' intrinsics; every sensor's mounting
    rows = []
    for c in cams:
        k = c.intrinsics
        _f, _cx, _cy, k1, k2, k3, _size = _INTRINSICS[c.name]
        rows.append((c.name, k.fx, k.fy, k.cx, k.cy, k1, k2, k3, k.height, k.width))
    names, fxs, fys, cxs, cys, k1s, k2s, k3s, hs, ws = zip(*rows, strict=True)
    path = root / "calibration" / "intrinsics.feather"
    _write_feather(path, {
        "sensor_name": pa.array(names, pa.string()),
        "fx_px": pa.array(fxs, pa.float64()), "fy_px": pa.array(fys, pa.float64()),
        "cx_px": pa.array(cxs, pa.float64()), "cy_px": pa.array(cys, pa.float64()),
        "k1": pa.array(k1s, pa.float64()), "k2": pa.array(k2s, pa.float64()),
        "k3": pa.array(k3s, pa.float64()),
        "height_px": pa.array(hs, pa.int64()), "width_px": pa.array(ws, pa.int64()),
    })
    files.append(path)
    mounts = {c.name: ego_T_vehicle @ c.vehicle_T_camera for c in cams}
    mounts["up_lidar"] = ego_T_vehicle @ rec.lidar.vehicle_T_lidar
    mounts["down_lidar"] = ego_T_vehicle @ (rec.lidar.vehicle_T_lidar @ _vehicle_T(
        "up_lidar").inverse() @ _vehicle_T("down_lidar"))
    path = root / "calibration" / "egovehicle_SE3_sensor.feather"
    cols: dict[str, Any] = {"sensor_name": pa.array(list(mounts), pa.string())}
    for i, col in enumerate(_POSE_COLS):
        cols[col] = pa.array([_pose_row(p)[i] for p in mounts.values()], pa.float64())
    _write_feather(path, cols)
    files.append(path)

    # sensors and the pose of every sensor timestamp
    poses: dict[int, Pose] = {}
    jobs = []
    for j, f in enumerate(rec.frames):
        ts_us = int(f.cameras[cams[0].name].timestamp_us)
        for name in ALL_CAMERAS:
            poses[ts_us * 1000 + _CAMERA_NS[name]] = city_T_vehicle[j] @ _VEHICLE_T_EGO
        for c in cams:
            ns = int(f.cameras[c.name].timestamp_us) * 1000 + _CAMERA_NS[c.name]
            path = root / "sensors" / "cameras" / c.name / f"{ns}.jpg"
            path.parent.mkdir(parents=True, exist_ok=True)
            jobs.append(pool.submit(_write_jpeg, path, f.cameras[c.name].image))
            files.append(path)
        if j % _LIDAR_EVERY:
            continue
        ns = int(f.lidar.timestamp_us) * 1000
        city_T_ego = city_T_world() @ f.world_T_vehicle_lidar_time @ _VEHICLE_T_EGO
        poses[ns] = city_T_ego
        pts = (ego_T_vehicle @ rec.lidar.vehicle_T_lidar).apply(
            f.lidar.points[:, :3].astype(np.float64))
        n = len(pts)
        path = root / "sensors" / "lidar" / f"{ns}.feather"
        _write_feather(path, {
            "x": pa.array(pts[:, 0].astype(np.float16)),
            "y": pa.array(pts[:, 1].astype(np.float16)),
            "z": pa.array(pts[:, 2].astype(np.float16)),
            "intensity": pa.array(np.clip(np.round(f.lidar.points[:, 3] * 255), 0, 255)
                                  .astype(np.uint8)),
            "laser_number": pa.array(f.lidar.ring.astype(np.uint8)),
            "offset_ns": pa.array(np.zeros(n, np.uint32)),
        })
        files.append(path)
    stamps = sorted(poses)
    path = root / "city_SE3_egovehicle.feather"
    cols = {"timestamp_ns": pa.array(stamps, pa.int64())}
    rowsp = [_pose_row(poses[t]) for t in stamps]
    for i, col in enumerate(_POSE_COLS):
        cols[col] = pa.array([r[i] for r in rowsp], pa.float64())
    _write_feather(path, cols)
    files.append(path)
    for job in jobs:
        job.result()
    return files


def write(recordings: Sequence[Recording], out: Path, *,
          splits: Sequence[str] | None = None) -> list[Path]:
    """Write ``recordings`` (one log each) as Argoverse 2 sensor logs under ``out/<split>/``.

    ``splits`` gives each recording's split folder (default: the last quarter ``val``, the rest
    ``train``).  Returns the files written; existing files of the same names are replaced."""
    if not recordings:
        raise UsageError("no recordings to write; expected at least one")
    ids = [log_id(r) for r in recordings]
    if len(set(ids)) != len(ids):
        raise UsageError("recordings must differ in (name, seed): log ids derive from them")
    split_of = list(splits) if splits is not None else _default_splits(len(recordings))
    if len(split_of) != len(recordings) or not all(re.fullmatch(r"[a-z_]+", s)
                                                   for s in split_of):
        raise UsageError(f"splits={splits!r}, expected one folder name per recording")
    for r in recordings:
        check_recording(r, dataset="Argoverse 2", lidar_name="lidar", name_pattern=_NAME_RE)
        unknown = [c.name for c in r.cameras if c.name not in _INTRINSICS]
        if unknown:
            raise UsageError(f"recording {r.name!r}: cameras {unknown} are not ring cameras "
                             f"{RING_CAMERAS}")
        if round(r.fps) != _FPS:
            log.warning("recording %s runs at %.3g Hz; Argoverse 2 cameras run at 20 Hz",
                        r.name, r.fps)
    files: list[Path] = []
    with ThreadPoolExecutor(max_workers=4) as pool:
        for rec, lid, split in zip(recordings, ids, split_of, strict=True):
            files += _write_log(rec, Path(out) / split / lid, pool)
            log.info("Argoverse 2 %s/%s (%s): %d frames", split, lid, rec.name, len(rec.frames))
    return sorted(files)
