"""Synthetic Waymo Open Dataset v2 (Parquet components per segment), from recordings.

Layout written under ``out`` (one recording = one segment; the last of several goes to
``validation/``, the others to ``training/``)::

    training/camera_image/<segment>.parquet            one row per (frame, camera)
    training/camera_calibration/<segment>.parquet      one row per camera
    training/lidar/<segment>.parquet                   one row per (frame, laser): range images
    training/lidar_calibration/<segment>.parquet       one row per laser
    training/lidar_pose/<segment>.parquet              per-pixel vehicle poses of the TOP laser
    training/vehicle_pose/<segment>.parquet            one row per frame
    training/lidar_camera_projection/<segment>.parquet per-pixel camera projections

Columns and Arrow types are the published component definitions
(``waymo_open_dataset/v2/perception/{camera_image,context,lidar,pose}.py``, the column names
``key.<field>`` and ``[<Component>].<field path>`` of ``v2/component.py``; see
docs/sources/waymo.md).  Conventions written as the format defines them:

* transforms are row-major 4×4 ``float64[16]``: ``camera_calibration.extrinsic`` is
  vehicle ← camera, ``lidar_calibration.extrinsic`` vehicle ← LiDAR,
  ``camera_image.pose`` and ``vehicle_pose.world_from_vehicle`` world ← vehicle;
* the camera frame is Waymo's: x forward, y left, z up (``u_n = -y/x``, ``v_n = -z/x``);
  ``intrinsic`` is ``f_u f_v c_u c_v k1 k2 p1 p2 k3`` with **pixel 0 at the left edge of the
  first pixel**, so ``c_u`` = the recording's ``cx + 0.5``; lens distortion is OpenCV's
  radial-tangential model;
* a range image is ``[H, W, 4]`` float32 (``W`` = 2650 at the native 1920 px, scaled down
  with the cameras for small synthetic images) (range m, intensity, elongation, no-label-zone),
  row 0 the highest beam (``beam_inclination.values`` ascending, radians), column ``c`` at
  vehicle azimuth ``((W - c - 0.5)/W·2 - 1)·π`` less the extrinsic's yaw; no return = -1.
  Columns and rows are assigned as the devkit's ``build_range_image_from_point_cloud``
  does (nearest inclination, ``round(W - 0.5 - (az + π)/2π·W)``).  The TOP laser's beams
  are mounted half a column off the x axis so every synthetic beam lies on a column centre
  and the range image holds the exact returns;
* ``lidar_pose`` is ``[H, W, 6]`` float32 ``roll pitch yaw x y z`` (world ← vehicle at each
  return's own time, rotation ``Rz(yaw)·Ry(pitch)·Rx(roll)``); the TOP laser sweeps in
  100 ms (:meth:`World.scan_sweep`) and ``key.frame_timestamp_micros`` is the start of its
  sweep, as in the real data; ``vehicle_pose`` is the pose at the middle of the sweep;
* ``lidar_camera_projection`` is ``[H, W, 6]`` (camera, x, y, camera, x, y) per the format's
  definition (float32 values, the first two cameras in the order FRONT, FRONT_LEFT,
  FRONT_RIGHT, SIDE_LEFT, SIDE_RIGHT), x, y the integer pixel with 0 at the left edge,
  computed here with the camera model's own definition (Waymo's ``DirectionToImage``: the
  radial factor must lie in [0.8, 1.2], ``0 ≤ u < W``) at the camera's pose;
* images are JPEG (quality 95) in ``[CameraImageComponent].image``; the synthetic cameras are
  global-shutter (``rolling_shutter_direction = 5``, trigger = readout time = pose time).
"""

from __future__ import annotations

import hashlib
import logging
import math
import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from numpy.typing import NDArray

from dstdata.errors import UsageError
from dstdata.synth.drive import camera_mount
from dstdata.synth.recording import CameraSpec, LidarSpec, Recording
from dstdata.synth.writers import RigPreset
from dstdata.synth.writers._checks import check_recording, rig_overrides
from dstdata.types import Distortion, Intrinsics, Pose

__all__ = ["CAMERA_NAMES", "COMPONENTS", "DEFAULT_CAMERAS", "LASER_NAMES", "rig", "write"]

log = logging.getLogger(__name__)

#: ``CameraName`` and ``LaserName`` enums of the format (``v2/perception``).
CAMERA_NAMES = {"FRONT": 1, "FRONT_LEFT": 2, "FRONT_RIGHT": 3, "SIDE_LEFT": 4, "SIDE_RIGHT": 5}
LASER_NAMES = {"TOP": 1, "FRONT": 2, "SIDE_LEFT": 3, "SIDE_RIGHT": 4, "REAR": 5}
COMPONENTS = ("camera_image", "camera_calibration", "lidar", "lidar_calibration", "lidar_pose",
              "vehicle_pose", "lidar_camera_projection")
DEFAULT_CAMERAS = ("FRONT",)
GLOBAL_SHUTTER = 5

# The native rig.  Sizes are the real ones (front cameras 1920×1280, side 1920×886); focal
# length, lens coefficients and mountings are illustrative values of the size real Waymo
# calibrations show (about 50° horizontal FOV, mild barrel distortion), not a sourced
# calibration.  (yaw° left of forward, width, height)
_CAMERAS = {
    "FRONT": (0.0, 1920, 1280),
    "FRONT_LEFT": (45.0, 1920, 1280),
    "FRONT_RIGHT": (-45.0, 1920, 1280),
    "SIDE_LEFT": (90.0, 1920, 886),
    "SIDE_RIGHT": (-90.0, 1920, 886),
}
_FX = 2055.0
_LENS = (0.04, -0.32, 0.0007, -0.0003, 0.0)
_CAM_HEIGHT_M = 2.1
_CAM_X_M = 1.5
# TOP laser: 64 beams over -17.6…+2.4° (about the real inclination range), 2650 columns as
# in the real range images, 10 Hz sweep; the cameras expose 10 ms before it faces forward.
_TOP_T = (1.43, 0.0, 2.18)
_TOP_BEAMS = 64
_TOP_INCL_DEG = (-17.6, 2.4)
_TOP_COLUMNS = 2650
_SWEEP_US = 100_000
_LIDAR_AFTER_CAMERA_US = 10_000
_FPS = 10.0
_SPEED_MPS = 8.0
_JPEG_QUALITY = 95
_NAME_RE = re.compile("|".join(CAMERA_NAMES))
# Waymo's camera model refuses a radial factor outside these bounds (camera_model.cc).
_MIN_RADIAL, _MAX_RADIAL = 0.8, 1.2

#: vehicle/camera axes: an OpenCV camera point (x right, y down, z forward) in Waymo's camera
#: frame (x forward, y left, z up) is (z, -x, -y).
WAYMO_CAM_T_OPENCV = Pose.from_rt(
    np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]]), [0.0, 0.0, 0.0])


def rig(
    *,
    size: tuple[int, int] | None = None,
    fov_deg: float | None = None,
    fx: float | None = None,
    camera_height_m: float | None = None,
    cameras: tuple[str, ...] = DEFAULT_CAMERAS,
) -> RigPreset:
    """Waymo's native rig: the five cameras (``cameras`` picks some; FRONT by default) with
    radial-tangential distortion, the 64-beam TOP laser sweeping at 10 Hz, 10 Hz frames.

    ``size`` ``(W, H)`` px applies to every camera (the side cameras keep their aspect when
    only the front size is native); ``fov_deg``/``fx`` set the focal length (``fy = fx``);
    ``camera_height_m`` moves the cameras (the laser keeps its height above them).
    """
    unknown = [c for c in cameras if c not in _CAMERAS]
    if unknown or not cameras or len(set(cameras)) != len(cameras):
        raise UsageError(f"waymo cameras {list(cameras)}: expected unique names of "
                         f"{list(_CAMERAS)}")
    specs = []
    height = _CAM_HEIGHT_M
    for name in cameras:
        yaw, w0, h0 = _CAMERAS[name]
        native = (w0, h0)
        wanted = None if size is None else (size[0], round(size[0] * h0 / w0)
                                            if h0 != 1280 else size[1])
        w, h, f, height = rig_overrides("waymo", size=wanted, fov_deg=fov_deg, fx=fx,
                                        camera_height_m=camera_height_m, native_size=native,
                                        native_fx=_FX, native_height_m=_CAM_HEIGHT_M)
        k = Intrinsics(f, f, (w - 1) / 2 + 0.25, (h - 1) / 2 - 0.25, w, h,
                       Distortion("radtan", _LENS))
        specs.append(CameraSpec(name, k, camera_mount(height_m=height, x_m=_CAM_X_M,
                                                      yaw_deg=yaw)))
    # the laser's horizontal resolution follows the cameras' (the real 2650 columns at the
    # native 1920 px, fewer for small synthetic images; an even count, ≥ 256)
    widest = max(sp.intrinsics.width for sp in specs)
    columns = max(256, 2 * round(_TOP_COLUMNS * widest / 1920 / 2))
    step = 360.0 / columns
    half = math.radians(-step / 2)  # beams on column centres (module docstring)
    rot = np.array([[math.cos(half), -math.sin(half), 0.0], [math.sin(half), math.cos(half), 0.0],
                    [0.0, 0.0, 1.0]])
    lx, ly, lz = _TOP_T
    lidar = LidarSpec(
        vehicle_T_lidar=Pose.from_rt(rot, [lx, ly, lz + height - _CAM_HEIGHT_M]),
        elevations_deg=tuple(float(e) for e in np.linspace(*_TOP_INCL_DEG, _TOP_BEAMS)),
        azimuth_step_deg=step,
        min_range_m=0.8,
        max_range_m=75.0,
        time_offset_us=_LIDAR_AFTER_CAMERA_US,
        sweep_us=_SWEEP_US,
    )
    return RigPreset(tuple(specs), lidar, _FPS, _SPEED_MPS, height)


# -------------------------------------------------------------------------------- columns

_T16 = pa.list_(pa.float64(), 16)
_SHAPE = pa.list_(pa.int32(), 3)
_F32S = pa.list_(pa.float32())


def _key(prefix: str) -> str:
    return f"[{prefix}]"


def _flat(p: Pose) -> list[float]:
    return [float(v) for v in p.matrix.ravel()]


def _segment_name(rec: Recording) -> str:
    """A segment name of the real form ``<19-20 digits>_<start>_000_<end>_000``."""
    digits = int(hashlib.sha1(f"{rec.name}/{rec.seed}".encode()).hexdigest()[:15], 16)
    start = (rec.start_timestamp_us // 1_000_000) % 10_000
    return f"{digits:019d}_{start:04d}_000_{start + 20:04d}_000"


def _jpeg(rgb: NDArray[np.uint8]) -> bytes:
    ok, buf = cv2.imencode(".jpg", np.ascontiguousarray(rgb[:, :, ::-1]),
                           [cv2.IMWRITE_JPEG_QUALITY, _JPEG_QUALITY])
    if not ok:
        raise UsageError("OpenCV could not encode a JPEG")
    return bytes(buf.tobytes())


def _write(path: Path, columns: dict[str, pa.Array]) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(pa.table(columns), path)
    return path


def _euler_rpy(r: NDArray[np.float64]) -> tuple[float, float, float]:
    """roll, pitch, yaw of ``R = Rz(yaw)·Ry(pitch)·Rx(roll)``."""
    pitch = math.asin(max(-1.0, min(1.0, -float(r[2, 0]))))
    return math.atan2(r[2, 1], r[2, 2]), pitch, math.atan2(r[1, 0], r[0, 0])


# ------------------------------------------------------------------------ range images


def _inclinations(lidar: LidarSpec) -> NDArray[np.float64]:
    """``beam_inclination.values``: radians, ascending (row 0 of the image is the last)."""
    return np.sort(np.radians(np.asarray(lidar.elevations_deg, dtype=np.float64)))


def _columns(lidar: LidarSpec) -> int:
    return round(360.0 / lidar.azimuth_step_deg)


def _range_image_index(points_l: NDArray[np.float64], lidar: LidarSpec
                       ) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """(row, col) of LiDAR-frame points, as ``build_range_image_from_point_cloud`` assigns
    them (rows by nearest inclination, highest first; columns by vehicle azimuth)."""
    incl_desc = _inclinations(lidar)[::-1]
    e = lidar.vehicle_T_lidar.matrix
    pitch = np.arctan2(points_l[:, 2], np.hypot(points_l[:, 0], points_l[:, 1]))
    row = np.argmin(np.abs(pitch[:, None] - incl_desc[None, :]), axis=1)
    az = np.arctan2(points_l[:, 1], points_l[:, 0]) + math.atan2(e[1, 0], e[0, 0])
    az = np.where(az > math.pi, az - 2 * math.pi, np.where(az < -math.pi, az + 2 * math.pi, az))
    w = _columns(lidar)
    col = np.round(w - 1.0 + 0.5 - (az + math.pi) / (2 * math.pi) * w).astype(np.int64) % w
    return row.astype(np.int64), col


def _vehicle_pose_at(rec: Recording, t_us: NDArray[np.float64]) -> NDArray[np.float64]:
    """world ← vehicle (M, 4, 4) at times ``t_us``: the drive is straight at constant speed
    (:mod:`dstdata.synth.drive`), so the translation is linear in time between the recorded
    LiDAR-time poses (extrapolated past the last one)."""
    ts = np.array([f.lidar.timestamp_us for f in rec.frames], dtype=np.float64)
    xyz = np.array([f.world_T_vehicle_lidar_time.translation for f in rec.frames])
    rot = rec.frames[0].world_T_vehicle_lidar_time.rotation
    if len(ts) > 1:
        vel = (xyz[-1] - xyz[0]) / (ts[-1] - ts[0])
    else:
        vel = np.zeros(3)
    out = np.broadcast_to(np.eye(4), (len(t_us), 4, 4)).copy()
    out[:, :3, :3] = rot
    out[:, :3, 3] = xyz[0] + (np.asarray(t_us) - ts[0])[:, None] * vel
    return out


def _camera_pixel(points_world: NDArray[np.float64], spec: CameraSpec, world_T_vehicle: Pose
                  ) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.bool_]]:
    """Waymo's own projection (``CameraToImage``/``DirectionToImage`` of camera_model.cc):
    the integer pixel (0 = left/top edge) and whether the point is seen."""
    k = spec.intrinsics
    f_u, f_v, c_u, c_v = k.fx, k.fy, k.cx + 0.5, k.cy + 0.5
    k1, k2, p1, p2, k3 = k.distortion.coeffs if k.distortion.model == "radtan" else (0.0,) * 5
    vehicle_T_wcam = spec.vehicle_T_camera @ WAYMO_CAM_T_OPENCV.inverse()
    p = (world_T_vehicle @ vehicle_T_wcam).inverse().apply(points_world)
    x = p[:, 0]
    with np.errstate(divide="ignore", invalid="ignore"):
        u_n, v_n = -p[:, 1] / x, -p[:, 2] / x
    r2 = u_n * u_n + v_n * v_n
    r_d = 1.0 + k1 * r2 + k2 * r2 * r2 + k3 * r2 * r2 * r2
    u_nd = u_n * r_d + 2.0 * p1 * u_n * v_n + p2 * (r2 + 2.0 * u_n * u_n)
    v_nd = v_n * r_d + p1 * (r2 + 2.0 * v_n * v_n) + 2.0 * p2 * u_n * v_n
    u_d, v_d = u_nd * f_u + c_u, v_nd * f_v + c_v
    seen = ((x > 0) & (r_d >= _MIN_RADIAL) & (r_d <= _MAX_RADIAL) & (u_d >= 0) & (u_d < k.width)
            & (v_d >= 0) & (v_d < k.height))
    u_i = np.where(seen, np.floor(np.where(seen, u_d, 0)), 0).astype(np.int64)
    v_i = np.where(seen, np.floor(np.where(seen, v_d, 0)), 0).astype(np.int64)
    return u_i, v_i, seen


# ------------------------------------------------------------------------------- write


def _check(rec: Recording) -> None:
    check_recording(rec, dataset="Waymo", lidar_name="TOP", name_pattern=_NAME_RE)
    w = _columns(rec.lidar)
    if rec.lidar.sweep_us <= 0 or w % 2 or abs(w * rec.lidar.azimuth_step_deg - 360.0) > 1e-9:
        raise UsageError(f"recording {rec.name!r}: the Waymo writer needs the rig's rotating "
                         "TOP laser (sweep_us > 0, an even number of columns of 360°)")


def write(recordings: Sequence[Recording], out: Path) -> list[Path]:
    """Write ``recordings`` (one segment each) as Waymo Open Dataset v2 components."""
    for rec in recordings:
        _check(rec)
    files: list[Path] = []
    for i, rec in enumerate(recordings):
        split = "validation" if len(recordings) > 1 and i == len(recordings) - 1 else "training"
        files += _write_segment(rec, Path(out) / split)
    log.info("wrote %d Waymo v2 segments under %s", len(recordings), out)
    return files


def _write_segment(rec: Recording, root: Path) -> list[Path]:
    seg = _segment_name(rec)
    name = f"{seg}.parquet"
    lid = rec.lidar
    h, w = len(lid.elevations_deg), _columns(lid)
    files = [_write(root / "camera_calibration" / name, _calibration_columns(rec, seg)),
             _write(root / "lidar_calibration" / name, {
                 "key.segment_context_name": pa.array([seg]),
                 "key.laser_name": pa.array([LASER_NAMES["TOP"]], pa.int8()),
                 "[LiDARCalibrationComponent].extrinsic.transform":
                     pa.array([_flat(lid.vehicle_T_lidar)], _T16),
                 "[LiDARCalibrationComponent].beam_inclination.min":
                     pa.array([float(_inclinations(lid)[0])], pa.float64()),
                 "[LiDARCalibrationComponent].beam_inclination.max":
                     pa.array([float(_inclinations(lid)[-1])], pa.float64()),
                 "[LiDARCalibrationComponent].beam_inclination.values":
                     pa.array([_inclinations(lid).tolist()], pa.list_(pa.float64())),
             })]
    cam_rows: dict[str, list[Any]] = {c: [] for c in (
        "key.segment_context_name", "key.frame_timestamp_micros", "key.camera_name", "image",
        "pose", "vx", "vy", "vz", "pose_timestamp")}
    frame_keys: list[int] = []
    lidar_vals, pose_vals, proj_vals, vehicle = [], [], [], []
    order = sorted(rec.cameras, key=lambda c: CAMERA_NAMES[c.name])
    for fr in rec.frames:
        scan = fr.lidar
        key = int(scan.start_us if scan.start_us is not None else scan.timestamp_us)
        frame_keys.append(key)
        vehicle.append(_flat(fr.world_T_vehicle_lidar_time))
        vel = _velocity(rec, fr.index)
        for spec in order:
            r = fr.cameras[spec.name]
            cam_rows["key.segment_context_name"].append(seg)
            cam_rows["key.frame_timestamp_micros"].append(key)
            cam_rows["key.camera_name"].append(CAMERA_NAMES[spec.name])
            cam_rows["image"].append(_jpeg(r.image))
            cam_rows["pose"].append(_flat(fr.world_T_vehicle_camera_time))
            cam_rows["vx"].append(vel[0])
            cam_rows["vy"].append(vel[1])
            cam_rows["vz"].append(vel[2])
            cam_rows["pose_timestamp"].append(r.timestamp_us / 1e6)
        # the TOP range image, its per-pixel poses and camera projections
        pts = scan.points[:, :3].astype(np.float64)
        row, col = _range_image_index(pts, lid)
        ri = np.zeros((h, w, 4), dtype=np.float32)
        ri[..., 0] = -1.0
        ri[row, col, 0] = np.linalg.norm(pts, axis=1)
        ri[row, col, 1] = scan.points[:, 3]
        t_pts = (scan.point_time_us if scan.point_time_us is not None
                 else np.full(len(pts), float(scan.timestamp_us)))
        poses = _vehicle_pose_at(rec, t_pts)
        pp = np.zeros((h, w, 6), dtype=np.float32)
        pixel_pose = np.broadcast_to(fr.world_T_vehicle_lidar_time.matrix, (h, w, 4, 4))
        pixel_pose = pixel_pose.copy()
        pixel_pose[row, col] = poses
        rpy = _euler_rpy(rec.frames[0].world_T_vehicle_lidar_time.rotation)
        pp[..., 0], pp[..., 1], pp[..., 2] = rpy
        pp[..., 3:] = pixel_pose[..., :3, 3]
        world = scan.world_points()
        proj = np.zeros((h, w, 6), dtype=np.float32)
        slot = np.zeros(len(pts), dtype=np.int64)
        for spec in order:
            u, v, seen = _camera_pixel(world, spec, fr.world_T_vehicle_camera_time)
            for s in (0, 1):
                take = seen & (slot == s)
                proj[row[take], col[take], 3 * s] = CAMERA_NAMES[spec.name]
                proj[row[take], col[take], 3 * s + 1] = u[take]
                proj[row[take], col[take], 3 * s + 2] = v[take]
                slot[take] += 1
        lidar_vals.append(ri)
        pose_vals.append(pp)
        proj_vals.append(proj)
    n_cam = len(cam_rows["image"])
    c = "[CameraImageComponent]"
    files.append(_write(root / "camera_image" / name, {
        "key.segment_context_name": pa.array(cam_rows["key.segment_context_name"]),
        "key.frame_timestamp_micros": pa.array(cam_rows["key.frame_timestamp_micros"],
                                               pa.int64()),
        "key.camera_name": pa.array(cam_rows["key.camera_name"], pa.int8()),
        f"{c}.image": pa.array(cam_rows["image"], pa.binary()),
        f"{c}.pose.transform": pa.array(cam_rows["pose"], _T16),
        f"{c}.velocity.linear_velocity.x": pa.array(cam_rows["vx"], pa.float32()),
        f"{c}.velocity.linear_velocity.y": pa.array(cam_rows["vy"], pa.float32()),
        f"{c}.velocity.linear_velocity.z": pa.array(cam_rows["vz"], pa.float32()),
        f"{c}.velocity.angular_velocity.x": pa.array([0.0] * n_cam, pa.float64()),
        f"{c}.velocity.angular_velocity.y": pa.array([0.0] * n_cam, pa.float64()),
        f"{c}.velocity.angular_velocity.z": pa.array([0.0] * n_cam, pa.float64()),
        f"{c}.pose_timestamp": pa.array(cam_rows["pose_timestamp"], pa.float64()),
        f"{c}.rolling_shutter_params.shutter": pa.array([0.0] * n_cam, pa.float64()),
        f"{c}.rolling_shutter_params.camera_trigger_time":
            pa.array(cam_rows["pose_timestamp"], pa.float64()),
        f"{c}.rolling_shutter_params.camera_readout_done_time":
            pa.array(cam_rows["pose_timestamp"], pa.float64()),
    }))
    n = len(frame_keys)
    keys = {"key.segment_context_name": pa.array([seg] * n),
            "key.frame_timestamp_micros": pa.array(frame_keys, pa.int64())}
    laser = {**keys, "key.laser_name": pa.array([LASER_NAMES["TOP"]] * n, pa.int8())}
    no_return = np.zeros((h, w, 4), dtype=np.float32)
    no_return[..., 0] = -1.0

    def images(prefix: str, values: list[NDArray[np.float32]], ret: int) -> dict[str, pa.Array]:
        return {f"{prefix}.range_image_return{ret}.values":
                    pa.array([v.ravel() for v in values], _F32S),
                f"{prefix}.range_image_return{ret}.shape":
                    pa.array([list(v.shape) for v in values], _SHAPE)}

    files.append(_write(root / "lidar" / name, {
        **laser, **images("[LiDARComponent]", lidar_vals, 1),
        **images("[LiDARComponent]", [no_return] * n, 2)}))
    files.append(_write(root / "lidar_pose" / name, {
        **laser, **images("[LiDARPoseComponent]", pose_vals, 1)}))
    empty = np.zeros((h, w, 6), dtype=np.float32)
    files.append(_write(root / "lidar_camera_projection" / name, {
        **laser, **images("[LiDARCameraProjectionComponent]", proj_vals, 1),
        **images("[LiDARCameraProjectionComponent]", [empty] * n, 2)}))
    files.append(_write(root / "vehicle_pose" / name, {
        **keys, "[VehiclePoseComponent].world_from_vehicle.transform": pa.array(vehicle, _T16)}))
    return files


def _velocity(rec: Recording, i: int) -> tuple[float, float, float]:
    """Ego velocity in the world frame (m/s) from the neighbouring camera-time poses."""
    frames = rec.frames
    if len(frames) < 2:
        return (0.0, 0.0, 0.0)
    a, b = (i, i + 1) if i + 1 < len(frames) else (i - 1, i)
    dt = (frames[b].lidar.timestamp_us - frames[a].lidar.timestamp_us) / 1e6
    d = (frames[b].world_T_vehicle_camera_time.translation
         - frames[a].world_T_vehicle_camera_time.translation) / dt
    return float(d[0]), float(d[1]), float(d[2])


def _calibration_columns(rec: Recording, seg: str) -> dict[str, pa.Array]:
    specs = sorted(rec.cameras, key=lambda c: CAMERA_NAMES[c.name])
    c = "[CameraCalibrationComponent]"
    cols: dict[str, list[Any]] = {n: [] for n in (
        "f_u", "f_v", "c_u", "c_v", "k1", "k2", "p1", "p2", "k3")}
    for s in specs:
        k = s.intrinsics
        coeffs = k.distortion.coeffs if k.distortion.model == "radtan" else (0.0,) * 5
        values = (k.fx, k.fy, k.cx + 0.5, k.cy + 0.5, *coeffs)  # pixel 0 = left edge
        for n, v in zip(cols, values, strict=True):
            cols[n].append(float(v))
    return {
        "key.segment_context_name": pa.array([seg] * len(specs)),
        "key.camera_name": pa.array([CAMERA_NAMES[s.name] for s in specs], pa.int8()),
        **{f"{c}.intrinsic.{n}": pa.array(v, pa.float64()) for n, v in cols.items()},
        f"{c}.extrinsic.transform": pa.array(
            [_flat(s.vehicle_T_camera @ WAYMO_CAM_T_OPENCV.inverse()) for s in specs], _T16),
        f"{c}.width": pa.array([s.intrinsics.width for s in specs], pa.int32()),
        f"{c}.height": pa.array([s.intrinsics.height for s in specs], pa.int32()),
        f"{c}.rolling_shutter_direction": pa.array([GLOBAL_SHUTTER] * len(specs), pa.int8()),
    }
