"""Synthetic DDAD in the DGP layout (TRI-ML/dgp ``SceneDataset`` JSON), from recordings.

Layout written under ``out`` (one scene folder per recording, numbered in input order)::

    scene_dataset_v1.0.json               SceneDataset: metadata, scene_splits {"0", "1"}
    000000/
      scene_<sha1 of its JSON>.json       Scene: samples + data (datums, by key)
      calibration/<sha1 of its JSON>.json names, intrinsics, extrinsics (parallel)
      rgb/CAMERA_01/<timestamp_us>.jpg    one image per camera and sample (JPEG q95, or PNG)
      point_cloud/LIDAR/<timestamp_us>.npz  key ``data``: float64 (N, 4) X, Y, Z, INTENSITY
    000001/ ...

Every JSON field name is a DGP proto field name, checked against the real DDAD sample of the
dgp unit-test data (``scene_01``): timestamps are RFC 3339 strings, ``id.index`` is a uint64
written as a string, rotations are ``{qw, qx, qy, qz}``, split keys are string integers.

Frames and poses, as real DDAD has them:

* calibration ``extrinsics[i]`` is **sensor → vehicle** (``vehicle_T_sensor``); the LiDAR's is
  the identity, because DDAD stores its point clouds in the vehicle frame (x forward, y left, z up,
  origin on the ground under the rear axle).  The recording's LiDAR scans are taken in the
  LiDAR frame and mapped to the vehicle frame here (``vehicle_T_lidar · p``, float64);
* ``datum.image.pose`` is ``world_T_camera`` at the image's own timestamp and
  ``datum.point_cloud.pose`` is ``world_T_vehicle`` (= ``world_T_lidar`` in DGP's sense) at the
  LiDAR's timestamp.  DDAD's cameras fire ~90 ms before the LiDAR of the same sample, so depth
  maps must be built through the two world poses, not the two extrinsics;
* ``sample.id.timestamp`` is the LiDAR datum's timestamp (as in the real sample).

Datum keys are the sha1 of ``<recording name>/<seed>/<sensor>/<timestamp>``, so the same
recordings give byte-identical files, and a different seed gives different keys.
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import re
from collections.abc import Mapping, Sequence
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

__all__ = ["CAMERA_NAMES", "DATASET_JSON", "LIDAR_NAME", "rig", "write"]

log = logging.getLogger(__name__)

#: The dataset JSON's name (the dgp fixture's; the DDAD release calls the same file ``ddad.json``).
DATASET_JSON = "scene_dataset_v1.0.json"
#: DDAD's six cameras, front first, in the order of the real calibration files.
CAMERA_NAMES = ("CAMERA_01", "CAMERA_05", "CAMERA_06", "CAMERA_07", "CAMERA_08", "CAMERA_09")
LIDAR_NAME = "LIDAR"

_WIDTH, _HEIGHT = 1936, 1216
# Native intrinsics (fx, fy, cx, cy in px of 1936x1216) and mounting (x, y, z in m in the vehicle
# frame; yaw in degrees, left positive) of DDAD scene 000150 (= dgp fixture scene_02).  Yaws are
# the nominal 60-degree ring (the real CAMERA_05/06 of fixture scene_01 point at +54/-51 deg).
_NATIVE: dict[str, tuple[tuple[float, float, float, float], tuple[float, float, float], float]] = {
    "CAMERA_01": ((2181.5303, 2181.6035, 928.02191, 615.95679), (1.486, 0.286, 1.562), 0.0),
    "CAMERA_05": ((1057.069, 1055.975, 964.683, 588.661), (1.521, 0.457, 1.575), 60.0),
    "CAMERA_06": ((1060.756, 1059.255, 946.558, 611.407), (1.533, -0.413, 1.533), -60.0),
    "CAMERA_07": ((1058.949, 1056.778, 966.026, 615.202), (1.105, 0.427, 1.563), 120.0),
    "CAMERA_08": ((1057.291, 1060.150, 966.416, 619.270), (1.095, -0.461, 1.555), -120.0),
    "CAMERA_09": ((1063.458, 1065.222, 944.666, 612.698), (0.147, 0.133, 1.530), 180.0),
}
_NATIVE_FRONT_Z = 1.562
_DEFAULT_CAMERA_HEIGHT_M = 1.52  # the paper's DDAD camera height is 1.49-1.54 m
_LIDAR_ABOVE_CAMERA_M = 0.45  # roof LiDAR mount, above the front camera
_LIDAR_AFTER_CAMERA_US = 90_000  # DDAD cameras fire ~90 ms before the LiDAR of a sample
_FPS = 10.0
_SPEED_MPS = 10.0

# A camera's optical axes (OpenCV: x right, y down, z forward) in the vehicle frame (x forward,
# y left, z up) at yaw 0: columns are the images of cam x, y, z.
_VEHICLE_R_CAMERA0 = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
_NAME_RE = re.compile(r"[A-Za-z0-9_]+")


def _mount(x_m: float, y_m: float, z_m: float, yaw_deg: float) -> Pose:
    """``vehicle_T_camera`` of a level camera at ``(x, y, z)`` m, looking ``yaw_deg`` left."""
    a = math.radians(yaw_deg)
    rz = np.array([[math.cos(a), -math.sin(a), 0.0], [math.sin(a), math.cos(a), 0.0], [0, 0, 1.0]])
    return Pose.from_rt(rz @ _VEHICLE_R_CAMERA0, [x_m, y_m, z_m])


#: Cameras ``dstdata synth --format ddad`` renders unless ``--cameras`` names others: the
#: front camera only, since each 1936×1216 render costs about a second and all six would put
#: a 20-frame drive past a minute.  ``rig(cameras=CAMERA_NAMES)`` gives the full rig.
DEFAULT_CAMERAS: tuple[str, ...] = ("CAMERA_01",)


def rig(
    *,
    size: tuple[int, int] | None = None,
    fov_deg: float | None = None,
    fx: float | None = None,
    camera_height_m: float | None = None,
    cameras: Sequence[str] | None = None,
) -> RigPreset:
    """DDAD's native rig: six 1936×1216 cameras (``CAMERA_01`` front, 05/06 front-left/right,
    07/08 rear-left/right, 09 rear) and the roof ``LIDAR``, 10 Hz, LiDAR 90 ms after the cameras.

    ``size`` ``(W, H)`` px resizes every camera (intrinsics scaled per axis); ``fov_deg``
    (horizontal, degrees) or ``fx`` (px, at the final size) sets the front camera's focal length
    (``fy`` keeps its native ratio to ``fx``); ``camera_height_m`` is the front camera's height
    above the ground (m), the other sensors keep their native offsets from it; ``cameras``
    picks a subset of :data:`CAMERA_NAMES` (tests use fewer cameras).
    """
    if fov_deg is not None and fx is not None:
        raise UsageError(f"give fov_deg={fov_deg!r} or fx={fx!r}, not both")
    names = tuple(CAMERA_NAMES if cameras is None else cameras)
    unknown = [n for n in names if n not in _NATIVE]
    if unknown or not names:
        raise UsageError(
            f"DDAD cameras {unknown or names!r} unknown; expected some of {CAMERA_NAMES}"
        )
    height = _DEFAULT_CAMERA_HEIGHT_M if camera_height_m is None else float(camera_height_m)
    if not (math.isfinite(height) and height > 0):
        raise UsageError(f"camera_height_m={camera_height_m!r}, expected metres > 0")
    dz = height - _NATIVE_FRONT_Z
    specs = []
    for name in names:
        (kfx, kfy, kcx, kcy), (x, y, z), yaw = _NATIVE[name]
        k = Intrinsics(kfx, kfy, kcx, kcy, _WIDTH, _HEIGHT)
        if size is not None:
            k = resize_intrinsics(k, int(size[0]), int(size[1]))
        if name == CAMERA_NAMES[0] and (fov_deg is not None or fx is not None):
            new_fx = focal_from_fov(fov_deg, k.width) if fov_deg is not None else float(fx or 0)
            k = Intrinsics(new_fx, new_fx * k.fy / k.fx, k.cx, k.cy, k.width, k.height)
        specs.append(CameraSpec(name, k, _mount(x, y, z + dz, yaw)))
    lidar = LidarSpec(
        vehicle_T_lidar=Pose.from_rt(np.eye(3), [0.8, 0.0, height + _LIDAR_ABOVE_CAMERA_M]),
        elevations_deg=tuple(float(e) for e in np.linspace(-25.0, 5.0, 64)),
        azimuth_step_deg=0.4,
        min_range_m=1.0,
        max_range_m=200.0,
        time_offset_us=_LIDAR_AFTER_CAMERA_US,
    )
    return RigPreset(tuple(specs), lidar, _FPS, _SPEED_MPS, height)


# --------------------------------------------------------------------------------------------
# JSON pieces (DGP proto field names only)


def rfc3339(timestamp_us: int) -> str:
    """A ``google.protobuf.Timestamp`` as protobuf's JSON writes it: UTC, ``Z``, and 0, 3 or 6
    fractional digits.  DDAD's microsecond timestamps sit in a shifted epoch (year ~2463);
    the conversion is plain arithmetic from 1970-01-01."""
    ts = int(timestamp_us)
    try:
        t = datetime(1970, 1, 1, tzinfo=UTC) + timedelta(microseconds=ts)
    except OverflowError:
        raise UsageError(f"timestamp {ts} µs is outside years 1-9999") from None
    frac = ts % 1_000_000
    base = t.strftime("%Y-%m-%dT%H:%M:%S")
    if frac == 0:
        return base + "Z"
    if frac % 1000 == 0:
        return f"{base}.{frac // 1000:03d}Z"
    return f"{base}.{frac:06d}Z"


def _pose_json(p: Pose) -> dict[str, Any]:
    w, x, y, z = (float(v) for v in p.quat_wxyz())
    tx, ty, tz = (float(v) for v in p.translation)
    return {
        "rotation": {"qw": w, "qx": x, "qy": y, "qz": z},
        "translation": {"x": tx, "y": ty, "z": tz},
    }


def _dumps(obj: Any) -> bytes:
    return (json.dumps(obj, indent=2, sort_keys=True, allow_nan=False) + "\n").encode()


def _sha1(data: bytes | str) -> str:
    return hashlib.sha1(data.encode() if isinstance(data, str) else data).hexdigest()


def _check_recording(rec: Recording) -> None:
    check_recording(rec, dataset="DDAD", lidar_name=LIDAR_NAME, name_pattern=_NAME_RE)


def _calibration(rec: Recording) -> dict[str, Any]:
    names = [LIDAR_NAME] + [c.name for c in rec.cameras]
    zero = {"cx": 0.0, "cy": 0.0, "fx": 0.0, "fy": 0.0, "skew": 0.0}
    intr = [zero] + [
        {
            "cx": c.intrinsics.cx,
            "cy": c.intrinsics.cy,
            "fx": c.intrinsics.fx,
            "fy": c.intrinsics.fy,
            "skew": 0.0,
        }
        for c in rec.cameras
    ]
    extr = [_pose_json(Pose.identity())] + [_pose_json(c.vehicle_T_camera) for c in rec.cameras]
    return {"extrinsics": extr, "intrinsics": intr, "names": names}


def _datum_id(log_name: str, name: str, ts: int, index: int) -> dict[str, str]:
    return {"index": str(index), "log": log_name, "name": name, "timestamp": rfc3339(ts)}


# --------------------------------------------------------------------------------------------
# Writing


def _write_image(path: Path, rgb: NDArray[np.uint8], ext: str) -> None:
    params = [cv2.IMWRITE_PNG_COMPRESSION, 1] if ext == "png" else [cv2.IMWRITE_JPEG_QUALITY, 95]
    ok, buf = cv2.imencode("." + ext, np.ascontiguousarray(rgb[:, :, ::-1]), params)
    if not ok:
        raise UsageError(f"OpenCV could not encode {path}")
    path.write_bytes(buf.tobytes())


def _write_npz(path: Path, data: NDArray[np.float64]) -> None:
    # np.savez stores a fixed zip timestamp, so the bytes depend only on the array.
    with path.open("wb") as fh:
        np.savez(fh, data=data)


def _write_scene(
    rec: Recording,
    folder: Path,
    log_name: str,
    description: str,
    ext: str,
    pool: ThreadPoolExecutor,
) -> tuple[Path, list[Path]]:
    """Write one scene folder; returns (scene JSON path, every file written)."""
    files: list[Path] = []
    calib_bytes = _dumps(_calibration(rec))
    calib_key = _sha1(calib_bytes)
    calib_path = folder / "calibration" / f"{calib_key}.json"
    calib_path.parent.mkdir(parents=True, exist_ok=True)
    calib_path.write_bytes(calib_bytes)
    files.append(calib_path)

    sensors = [LIDAR_NAME] + [c.name for c in rec.cameras]
    for s in sensors:
        (folder / ("point_cloud" if s == LIDAR_NAME else "rgb") / s).mkdir(
            parents=True, exist_ok=True
        )

    def key(sensor: str, ts: int) -> str:
        return _sha1(f"{rec.name}/{rec.seed}/{sensor}/{ts}")

    # Per-sensor chains of (timestamp, key) so each datum can name its neighbours.
    stamps: dict[str, list[int]] = {s: [] for s in sensors}
    for f in rec.frames:
        stamps[LIDAR_NAME].append(int(f.lidar.timestamp_us))
        for c in rec.cameras:
            stamps[c.name].append(int(f.cameras[c.name].timestamp_us))
    keys = {s: [key(s, t) for t in ts] for s, ts in stamps.items()}
    for s, ks in keys.items():
        if len(set(ks)) != len(ks):
            raise UsageError(f"recording {rec.name!r}: {s} has repeated timestamps")

    def links(sensor: str, i: int) -> dict[str, str]:
        ks = keys[sensor]
        return {
            "key": ks[i],
            "prev_key": ks[i - 1] if i > 0 else "",
            "next_key": ks[i + 1] if i + 1 < len(ks) else "",
        }

    samples: list[dict[str, Any]] = []
    data: list[dict[str, Any]] = []
    jobs = []
    for i, f in enumerate(rec.frames):
        t_lidar = stamps[LIDAR_NAME][i]
        rel = f"point_cloud/{LIDAR_NAME}/{t_lidar}.npz"
        xyz = f.lidar.points[:, :3].astype(np.float64)
        v = rec.lidar.vehicle_T_lidar
        pts = np.empty((xyz.shape[0], 4), dtype=np.float64)
        pts[:, :3] = xyz @ v.rotation.T + v.translation
        pts[:, 3] = f.lidar.points[:, 3]
        jobs.append(pool.submit(_write_npz, folder / rel, pts))
        files.append(folder / rel)
        data.append(
            {
                "datum": {
                    "point_cloud": {
                        "annotations": {},
                        "filename": rel,
                        "metadata": {},
                        "point_fields": [],
                        "point_format": ["X", "Y", "Z", "INTENSITY"],
                        "pose": _pose_json(f.world_T_vehicle_lidar_time),
                    }
                },
                "id": _datum_id(log_name, LIDAR_NAME, t_lidar, i),
                **links(LIDAR_NAME, i),
            }
        )
        for c in rec.cameras:
            r = f.cameras[c.name]
            t = stamps[c.name][i]
            rel = f"rgb/{c.name}/{t}.{ext}"
            jobs.append(pool.submit(_write_image, folder / rel, r.image, ext))
            files.append(folder / rel)
            data.append(
                {
                    "datum": {
                        "image": {
                            "annotations": {},
                            "channels": 3,
                            "filename": rel,
                            "height": c.intrinsics.height,
                            "metadata": {},
                            "pose": _pose_json(r.world_T_camera),
                            "width": c.intrinsics.width,
                        }
                    },
                    "id": _datum_id(log_name, c.name, t, i),
                    **links(c.name, i),
                }
            )
        samples.append(
            {
                "calibration_key": calib_key,
                "datum_keys": [keys[s][i] for s in sensors],
                "id": _datum_id(log_name, "", t_lidar, i),
                "metadata": {},
            }
        )
    scene = {
        "data": data,
        "description": description,
        "log": log_name,
        "metadata": {},
        "name": folder.name,
        "ontologies": {},
        "samples": samples,
    }
    scene_bytes = _dumps(scene)
    scene_path = folder / f"scene_{_sha1(scene_bytes)}.json"
    scene_path.write_bytes(scene_bytes)
    files.append(scene_path)
    for j in jobs:
        j.result()
    return scene_path, files


def _default_splits(n: int) -> list[str]:
    """Train/val per scene: the last quarter (at least one when there are two or more) is val."""
    n_val = 0 if n < 2 else max(1, n // 4)
    return ["train"] * (n - n_val) + ["val"] * n_val


_SPLIT_IDS = {"train": "0", "val": "1", "test": "2", "train_overfit": "3"}


def write(
    recordings: Sequence[Recording],
    out: Path,
    *,
    splits: Mapping[str, str] | None = None,
    image_format: str = "jpg",
) -> list[Path]:
    """Write ``recordings`` (one scene each) as a DGP dataset under ``out``; return the files.

    ``splits`` maps recording names to ``train | val | test | train_overfit`` (default: the last
    quarter of the scenes is val, the rest train); ``image_format`` is ``jpg`` (quality 95, as
    the real dgp sample ships; fast) or ``png`` (lossless, as the DDAD release ships; ~0.2 s of
    CPU per 1936×1216 image, so 20 frames of six cameras take ~25 s of CPU).  Existing files of
    the same names are replaced.
    """
    if not recordings:
        raise UsageError("no recordings to write; expected at least one")
    ext = {"png": "png", "jpg": "jpg", "jpeg": "jpg"}.get(image_format.lower())
    if ext is None:
        raise UsageError(f"image_format={image_format!r}, expected 'png' or 'jpg'")
    names = [r.name for r in recordings]
    if len(set(names)) != len(names):
        raise UsageError(f"recording names {names} must be unique")
    default = _default_splits(len(recordings))
    split_of = [
        default[i] if splits is None else splits.get(r.name, "train")
        for i, r in enumerate(recordings)
    ]
    bad = sorted({s for s in split_of if s not in _SPLIT_IDS})
    if bad:
        raise UsageError(f"splits {bad} unknown; expected one of {sorted(_SPLIT_IDS)}")
    for r in recordings:
        _check_recording(r)

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    files: list[Path] = []
    scene_splits: dict[str, dict[str, list[str]]] = {}
    with ThreadPoolExecutor(max_workers=4) as pool:
        for i, (rec, split) in enumerate(zip(recordings, split_of, strict=True)):
            folder = out / f"{i:06d}"
            scene_path, scene_files = _write_scene(
                rec, folder, f"synth_{rec.name}_{rec.seed}", f"ddad_{split}", ext, pool
            )
            files += scene_files
            scene_splits.setdefault(_SPLIT_IDS[split], {"filenames": []})["filenames"].append(
                scene_path.relative_to(out).as_posix()
            )
            log.info(
                "DDAD scene %s (%s, %s): %d samples", folder.name, rec.name, split, len(rec.frames)
            )
    dataset = {
        "metadata": {
            "available_annotation_types": [],
            "bucket_path": {"value": ""},
            "creation_date": "2021-05-11",
            "creator": "dstdata.synth",
            "description": "Synthetic DDAD-like scenes written by dstdata.synth (procedural world)",
            "name": "dstdata_synth_ddad",
            "origin": "PUBLIC",
            "raw_path": {"value": ""},
            "version": "1",
        },
        "scene_splits": scene_splits,
    }
    ds_path = out / DATASET_JSON
    ds_path.write_bytes(_dumps(dataset))
    files.append(ds_path)
    return sorted(files)
