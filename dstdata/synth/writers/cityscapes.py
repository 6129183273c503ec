"""Synthetic Cityscapes (the packages the depth community downloads), from recordings.

Layout written under ``out`` (one 17 Hz snippet per recording, in its own sequence)::

    leftImg8bit/<split>/<city>/<city>_<seq>_<frame>_leftImg8bit.png          annotated frame
    leftImg8bit_sequence/<split>/<city>/<city>_<seq>_<frame>_leftImg8bit.png every frame
    disparity/<split>/<city>/<city>_<seq>_<frame>_disparity.png      uint16, annotated frame
    camera/<split>/<city>/<city>_<seq>_<frame>_camera.json           annotated frame
    vehicle/<split>/<city>/<city>_<seq>_<frame>_vehicle.json         annotated frame
    timestamp_sequence/<split>/<city>/<city>_<seq>_<frame>_timestamp.txt  every frame (ns)

with ``<seq>`` and ``<frame>`` six digits.  As in the release, a snippet's frames are numbered
from 0 and its annotated frame is the 20th (frame 19; the last one in snippets shorter than
20 frames), the other packages hold only that frame, cities are the real ones of each split
(train: aachen, bochum, …; val: frankfurt, lindau, munster) and the last quarter of the
recordings is ``val``.  The definitions the writer follows are those of the cityscapesScripts
README:

* **disparity**: ``p = round(256·d) + 1`` with ``d = baseline·fx / z`` px (``z`` the world's
  exact z-depth); ``p = 0`` (invalid) where the world has no surface (sky), on the hood, and
  where ``p`` would pass 65535 (closer than ``baseline·fx·256/65534``);
* **timestamp**: the time of recording in ns, the first frame of each sequence at 0;
* **camera**: ``{"extrinsic": {baseline, pitch, roll, x, y, yaw, z}, "intrinsic": {fx, fy, u0,
  v0}}`` — the real files' values (the widely copied Stuttgart-rig calibration: baseline
  0.209313 m, fx 2262.52, fy 2265.30, u0 1096.98, v0 513.137, camera at x 1.7, y 0.1,
  z 1.22 m, yaw −0.0195, pitch 0.038, roll 0 rad), angles in radians, the vehicle frame ISO
  8855 (x forward, y left, z up, origin on the ground below the rear axle), the camera's
  rotation ``Rz(yaw)·Ry(pitch)·Rx(roll)`` (checked against the published ``sensor_T_ISO_8855``
  of that rig in the cityscapesScripts README);
* **vehicle**: ``gpsHeading, gpsLatitude, gpsLongitude, outsideTemperature, speed, yawRate``
  (illustrative GPS and temperature; the reader does not read this file).

The recordings have no ego car, so the writer paints one: a dark hood over the bottom rows
(its top edge a parabola from :data:`HOOD_TOP` of the height at the centre to
:data:`HOOD_EDGE` at the sides), with invalid disparity there — the pixels the depth
community crops away.  PNGs are lossless, so a reader gets the rendered pixels back exactly.
"""

from __future__ import annotations

import json
import logging
import math
import re
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from dstdata.camera import resize_intrinsics
from dstdata.errors import UsageError
from dstdata.synth.drive import camera_mount
from dstdata.synth.recording import CameraSpec, LidarSpec, Recording
from dstdata.synth.writers import RigPreset
from dstdata.synth.writers._checks import check_recording, rig_overrides
from dstdata.types import Intrinsics, Pose

__all__ = ["BASELINE_M", "CAMERA", "CITIES", "EXTRINSIC", "HOOD_EDGE", "HOOD_TOP", "hood_mask",
           "rig", "write"]

log = logging.getLogger(__name__)

CAMERA = "leftImg8bit"
#: Real cities of each split (Cityscapes fine annotations).
CITIES = {
    "train": ("aachen", "bochum", "bremen", "cologne", "darmstadt", "dusseldorf", "erfurt",
              "hamburg", "hanover", "jena", "krefeld", "monchengladbach", "strasbourg",
              "stuttgart", "tubingen", "ulm", "weimar", "zurich"),
    "val": ("frankfurt", "lindau", "munster"),
}
BASELINE_M = 0.209313
_K = (2262.52, 2265.3017905988554, 1096.98, 513.137)
_SIZE = (2048, 1024)
#: The camera JSON ``extrinsic`` (m, rad) of the real files.
EXTRINSIC = {"baseline": BASELINE_M, "pitch": 0.038, "roll": 0.0, "x": 1.7, "y": 0.1,
             "yaw": -0.0195, "z": 1.22}
_FPS = 17.0
_SPEED_MPS = 8.0
_ANNOTATED = 19  # the 20th frame of a snippet
#: Hood top edge, as a fraction of the image height: at the centre column, and at the sides.
HOOD_TOP, HOOD_EDGE = 0.80, 0.88
_HOOD_RGB = (38, 40, 44)
_PNG = [cv2.IMWRITE_PNG_COMPRESSION, 1]


def rig(
    *,
    size: tuple[int, int] | None = None,
    fov_deg: float | None = None,
    fx: float | None = None,
    camera_height_m: float | None = None,
) -> RigPreset:
    """Cityscapes' left camera: 2048×1024, fx 2262.52 / fy 2265.30 px, mounted as the real
    camera JSON (1.22 m up, pitched 0.038 rad down, yawed −0.0195 rad), 17 Hz.  The rig's LiDAR
    is a coarse stub the writer ignores (Cityscapes has stereo depth, no scans).

    ``size`` ``(W, H)`` px resizes the camera (intrinsics scaled per axis), ``fov_deg`` or
    ``fx`` set its focal length (``fy`` keeps its ratio), ``camera_height_m`` its height (m).
    """
    w, h, f, height = rig_overrides(
        "cityscapes", size=size, fov_deg=fov_deg, fx=fx, camera_height_m=camera_height_m,
        native_size=_SIZE, native_fx=_K[0], native_height_m=EXTRINSIC["z"])
    k = resize_intrinsics(Intrinsics(*_K, *_SIZE), w, h)
    if fov_deg is not None or fx is not None:
        k = Intrinsics(f, f * k.fy / k.fx, k.cx, k.cy, w, h)
    mount = camera_mount(height_m=height, pitch_deg=math.degrees(EXTRINSIC["pitch"]),
                         x_m=EXTRINSIC["x"], y_m=EXTRINSIC["y"],
                         yaw_deg=math.degrees(EXTRINSIC["yaw"]))
    lidar = LidarSpec(
        vehicle_T_lidar=Pose.from_rt(np.eye(3), [1.0, 0.0, height + 0.3]),
        elevations_deg=(-10.0, -5.0),
        azimuth_step_deg=10.0,
        min_range_m=1.0,
        max_range_m=50.0,
    )
    return RigPreset((CameraSpec(CAMERA, k, mount),), lidar, _FPS, _SPEED_MPS, height)


def hood_mask(width: int, height: int) -> NDArray[np.bool_]:
    """``(H, W)`` True on the painted hood: rows at or below a parabola from ``HOOD_TOP·H``
    at the centre column to ``HOOD_EDGE·H`` at the image sides."""
    x = (np.arange(width) + 0.5) / width * 2.0 - 1.0
    top = (HOOD_TOP + (HOOD_EDGE - HOOD_TOP) * x * x) * height
    rows = np.arange(height)[:, None] + 0.5
    return rows >= top[None, :]


def _disparity(depth: NDArray[np.float32], k: Intrinsics, hood: NDArray[np.bool_]
               ) -> NDArray[np.uint16]:
    z = depth.astype(np.float64)
    with np.errstate(divide="ignore"):
        d = np.where(z > 0, BASELINE_M * k.fx / z, 0.0)
    p = np.round(d * 256.0) + 1.0
    p[(z <= 0) | hood | (p > 65535)] = 0
    return p.astype(np.uint16)


def _write_png(path: Path, img: NDArray[Any]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    arr = img[:, :, ::-1] if img.ndim == 3 else img
    if not cv2.imwrite(str(path), np.ascontiguousarray(arr), _PNG):
        raise UsageError(f"OpenCV could not write {path}")


def _write_text(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)


def _names(n: int) -> list[tuple[str, str, int]]:
    """(split, city, sequence number) per recording: the last quarter val, cities in order,
    sequence numbers counting per city."""
    n_val = 0 if n < 2 else max(1, n // 4)
    out: list[tuple[str, str, int]] = []
    used: dict[str, int] = {}
    for i in range(n):
        split = "train" if i < n - n_val else "val"
        j = i if split == "train" else i - (n - n_val)
        pool = CITIES[split]
        city = pool[j % len(pool)]
        out.append((split, city, used.get(city, 0)))
        used[city] = used.get(city, 0) + 1
    return out


def _write_snippet(rec: Recording, split: str, city: str, seq: int, out: Path,
                   pool: ThreadPoolExecutor) -> list[Path]:
    spec = rec.camera(CAMERA)
    k = spec.intrinsics
    hood = hood_mask(k.width, k.height)
    ann = min(_ANNOTATED, len(rec.frames) - 1)
    files: list[Path] = []
    jobs = []

    def at(package: str, frame: int, kind: str, ext: str) -> Path:
        path = out / package / split / city / f"{city}_{seq:06d}_{frame:06d}_{kind}.{ext}"
        files.append(path)
        return path

    t0 = rec.frames[0].cameras[CAMERA].timestamp_us
    for j, f in enumerate(rec.frames):
        r = f.cameras[CAMERA]
        image = r.image.copy()
        image[hood] = _HOOD_RGB
        jobs.append(pool.submit(_write_png, at("leftImg8bit_sequence", j, "leftImg8bit", "png"),
                                image))
        _write_text(at("timestamp_sequence", j, "timestamp", "txt"),
                    f"{(r.timestamp_us - t0) * 1000}\n")
        if j != ann:
            continue
        jobs.append(pool.submit(_write_png, at("leftImg8bit", j, "leftImg8bit", "png"), image))
        jobs.append(pool.submit(_write_png, at("disparity", j, "disparity", "png"),
                                _disparity(r.depth, k, hood)))
        ext = {**EXTRINSIC, "z": float(spec.vehicle_T_camera.translation[2])}
        camera = {"extrinsic": ext, "intrinsic": {"fx": k.fx, "fy": k.fy, "u0": k.cx,
                                                  "v0": k.cy}}
        _write_text(at("camera", j, "camera", "json"), json.dumps(camera, indent=4) + "\n")
        vehicle = {"gpsHeading": 90.0, "gpsLatitude": 50.7753, "gpsLongitude": 6.0839,
                   "outsideTemperature": 14.5, "speed": _speed(rec), "yawRate": 0.0}
        _write_text(at("vehicle", j, "vehicle", "json"), json.dumps(vehicle, indent=4) + "\n")
    for job in jobs:
        job.result()
    return files


def _speed(rec: Recording) -> float:
    if len(rec.frames) < 2:
        return 0.0
    a, b = rec.frames[0], rec.frames[1]
    dt = (b.cameras[CAMERA].timestamp_us - a.cameras[CAMERA].timestamp_us) / 1e6
    moved = np.linalg.norm(b.world_T_vehicle_camera_time.translation
                           - a.world_T_vehicle_camera_time.translation)
    return float(moved / dt) if dt > 0 else 0.0


def write(recordings: Sequence[Recording], out: Path) -> list[Path]:
    """Write ``recordings`` (one snippet each) as Cityscapes packages under ``out``; return the
    files written (existing files of the same names are replaced)."""
    if not recordings:
        raise UsageError("no recordings to write; expected at least one")
    for r in recordings:
        check_recording(r, dataset="Cityscapes", lidar_name="lidar",
                        name_pattern=re.compile(CAMERA))
        cam = r.camera(CAMERA).vehicle_T_camera
        want = camera_mount(height_m=float(cam.translation[2]),
                            pitch_deg=math.degrees(EXTRINSIC["pitch"]), x_m=EXTRINSIC["x"],
                            y_m=EXTRINSIC["y"], yaw_deg=math.degrees(EXTRINSIC["yaw"]))
        if float(np.abs(cam.matrix - want.matrix).max()) > 1e-9:
            raise UsageError(f"recording {r.name!r}: the camera is not mounted as the camera "
                             "JSON says (x 1.7, y 0.1 m, yaw −0.0195, pitch 0.038 rad); record "
                             "it with cityscapes.rig()")
    files: list[Path] = []
    with ThreadPoolExecutor(max_workers=4) as pool:
        for rec, (split, city, seq) in zip(recordings, _names(len(recordings)), strict=True):
            files += _write_snippet(rec, split, city, seq, Path(out), pool)
            log.info("Cityscapes %s/%s_%06d (%s): %d frames", split, city, seq, rec.name,
                     len(rec.frames))
    return sorted(files)
