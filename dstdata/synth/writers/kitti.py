"""Synthetic KITTI raw + depth-benchmark writer (layout of ``formats.md`` §1).

Layout written under ``out`` (``<date>`` from each recording's ``start_timestamp_us``, UTC,
e.g. ``2011_09_26``; drives numbered ``0001, 0002, …`` per date in the order given)::

    <date>/calib_cam_to_cam.txt  calib_velo_to_cam.txt  calib_imu_to_velo.txt
    <date>/<date>_drive_<NNNN>_sync/
        image_02/timestamps.txt  image_02/data/<10-digit>.png      (rectified colour left, RGB)
        image_03/timestamps.txt  image_03/data/<10-digit>.png      (rectified colour right)
        oxts/dataformat.txt  oxts/timestamps.txt  oxts/data/<10-digit>.txt    (30 fields)
        velodyne_points/timestamps{,_start,_end}.txt  velodyne_points/data/<10-digit>.bin
    <train|val>/<date>_drive_<NNNN>_sync/proj_depth/groundtruth/image_0{2,3}/<10-digit>.png
    <train|val>/<date>_drive_<NNNN>_sync/proj_depth/velodyne_raw/image_0{2,3}/<10-digit>.png
    splits/eigen/test_files.txt            "<date>/<drive> 0000000069 l"   (10-digit padded)
    splits/eigen_benchmark/test_files.txt  "<date>/<drive> 69 l"           (unpadded)
    splits/eigen_zhou/{train,val}_files.txt "<date>/<drive> 473 r"         (unpadded)

The grey cameras ``image_00``/``image_01`` are described in the calibration (as in every real
date folder) but their images are not written.

**Calibration chain.**  The rendered ``image_02``/``image_03`` are the *rectified* cameras.
Rectified cam 0 sits at the real 2011_09_26 offset from cam 2 (``p_cam2 = p_rect0 + t_02``,
``t_02 ≈ (0.0598, −0.0004, 0.0027) m``), so ``P_rect_0x = K_x · [I | t_0x]`` carries the same
small fourth-column terms as real KITTI.  Unrectified cam 0 is rectified cam 0 rotated by a
fixed, exactly orthonormal ``R_rect_00`` (the real 2011_09_26 one, re-orthonormalised), and
``calib_velo_to_cam.txt`` holds ``cam0unrect_T_velo = R_rect_00ᵀ · rect0_T_velo``.  Hence
``P_rect_02 · R_rect_00 · [R|T]`` maps a homogeneous Velodyne point to exactly the pixel (and,
in its third coordinate, the camera-2 z) the renderer used, up to the 7 significant digits of
the ``%e`` syntax (< 1e-4 px).  Note pykitti's ``T_cam2_velo`` keeps only the x term
``P[0,3]/P[0,0]`` of that offset (as for real KITTI), so it is off by ≤ 3 mm; readers should
compose with ``P_rect`` as monodepth2 does.

The IMU (oxts) frame is the Recording's vehicle frame (x forward, y left, z up, on the road
under the rear axle), so ``calib_imu_to_velo.txt`` is ``lidar_T_vehicle`` and the oxts poses are
the ego poses at the ``image_02`` exposure times, written in an ENU frame equal to the world
frame (x east, y north) through pykitti's Mercator scale about a reference point near
Karlsruhe: ``pykitti.raw(...).oxts[i].T_w_imu`` is ``world_T_vehicle[i]`` with the first
frame's position subtracted.  Velocities, accelerations (specific force, gravity included)
and angular rates are finite differences of the poses.

**Annotated depth** (``proj_depth/groundtruth``, uint16 PNG, metres × 256, 0 = invalid): the
pixels hit by the LiDAR sweeps of this frame and its ±5 neighbours (each projected with the
exact poses of its own instant) take the renderer's *exact* z-depth at that pixel, so the
map is denser than one sweep (as the real accumulated maps are) and exact even on moving
objects.  ``velodyne_raw`` is the single sweep projected with a z-buffer (nearest wins).

**Rotating sweeps.**  The rig's HDL-64E turns once in 100 ms (``LidarSpec.sweep_us``),
clockwise seen from above, facing backwards at ``timestamps_start.txt``/``timestamps_end.txt``
and forward at ``timestamps.txt`` (= the camera trigger); each return is measured from the ego
pose of its own instant and stored in the LiDAR frame of that instant, as the real ``.bin``
files are.  Both depth maps are built from the returns' exact world positions (KITTI builds
them from ego-motion-compensated sweeps).  Both
use the points in front of the Velodyne (x > 0, monodepth2's filter) rounded to the nearest
pixel centre, with camera z > 0.1 m.  As
in the benchmark, maps skip the first and last 5 frames of a drive — except for drives shorter
than 11 frames, which get a map for every frame so tiny fixtures still carry ground truth.

**Splits.**  With several recordings the last one is the test drive (eigen, eigen_benchmark,
depth-benchmark ``val``) and the others are training drives (eigen_zhou, benchmark ``train``);
a single recording serves as both.  eigen_zhou lists frames ``1 … n−2`` of each training drive
(temporal neighbours exist), both sides, every 10th one (from the first) going to ``val``.
"""

from __future__ import annotations

import datetime as dt
import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from dstdata.errors import UsageError
from dstdata.synth.recording import CameraSpec, LidarSpec, RecordedFrame, Recording
from dstdata.synth.writers import RigPreset
from dstdata.synth.writers._checks import rig_overrides

__all__ = [
    "CAMERAS",
    "R_RECT_00",
    "SIDES",
    "date_of",
    "drive_names",
    "gt_margin",
    "rig",
    "timestamp_str",
    "write",
    "write_listed",
]

log = logging.getLogger(__name__)

#: Camera names of the rig (the rendered, rectified colour cameras).
CAMERAS = ("image_02", "image_03")
#: Split-file side letter of each camera.
SIDES = {"image_02": "l", "image_03": "r"}

_NATIVE_SIZE = (1242, 375)
_FX = 721.5377  # P_rect_02 of 2011_09_26
_CX = 609.5593
_CY = 172.8540
_CAMERA_HEIGHT_M = 1.65
_LIDAR_ABOVE_CAMERA_M = 0.08  # 1.73 m Velodyne over 1.65 m cameras (formats.md 1.5)
_LIDAR_X_M = 0.81  # Velodyne ahead of the IMU (real calib_imu_to_velo T ≈ −0.81)
_CAM0_AHEAD_OF_LIDAR_M = 0.27  # rectified cam 0 in front of the Velodyne (−Rᵀ·T ≈ 0.273)
_FPS = 10.0
_SPEED_MPS = 10.0

# Offsets of the rectified cameras from rectified cam 0, p_rect_xx = p_rect_00 + t_xx (metres),
# DERIVED from the real 2011_09_26 P_rect_0x fourth columns: t = K⁻¹ · P[:, 3].
_T_RECT: dict[int, tuple[float, float, float]] = {
    0: (0.0, 0.0, 0.0),
    1: (-0.53715059, 0.0, 0.0),
    2: (0.05984926, -0.00035793, 0.002745884),
    3: (-0.47286266, 0.00239497, 0.002729905),
}


def _orthonormal(m: NDArray[np.float64]) -> NDArray[np.float64]:
    u, _, vt = np.linalg.svd(m)
    r: NDArray[np.float64] = u @ vt
    return r


def _rotvec(v: tuple[float, float, float]) -> NDArray[np.float64]:
    r, _ = cv2.Rodrigues(np.asarray(v, dtype=np.float64).reshape(3, 1))
    return np.asarray(r, dtype=np.float64)


#: Rectifying rotation of cam 0 (unrectified → rectified), the real 2011_09_26 value made
#: exactly orthonormal.
R_RECT_00: NDArray[np.float64] = _orthonormal(
    np.array(
        [
            [9.999239e-01, 9.837760e-03, -7.445048e-03],
            [-9.869795e-03, 9.999421e-01, -4.278459e-03],
            [7.402527e-03, 4.351614e-03, 9.999631e-01],
        ]
    )
)
# Rectifying rotations of cams 1-3 (only written, never used by the geometry of cams 2/3).
_R_RECT: dict[int, NDArray[np.float64]] = {
    0: R_RECT_00,
    1: _rotvec((0.0049, -0.0031, 0.0102)),
    2: _rotvec((-0.0061, 0.0098, 0.0008)),
    3: _rotvec((-0.0026, 0.0174, 0.0005)),
}

# vehicle_R_camera of the rectified rig: camera x → −y_vehicle, y → −z_vehicle, z → x_vehicle.
_VEHICLE_R_CAMERA = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])

# HDL-64E: upper block of 32 beams +2.0° … −8.33°, lower block −8.83° … −24.33°.
_HDL64_ELEVATIONS = tuple(
    round(float(e), 4)
    for e in np.concatenate([np.linspace(2.0, -8.33, 32), np.linspace(-8.83, -24.33, 32)])
)
#: One HDL-64E turn at 10 Hz: returns are measured over 100 ms (the ego moves ~1 m meanwhile).
_SWEEP_US = 100_000
_HDL64_AZIMUTH_STEP_DEG = 0.18  # ≈ 2000 columns → ~120k points a sweep at 10 Hz, like KITTI

# Reference point of the oxts ENU frame (the world origin's first pose lands here).
_LAT0_DEG, _LON0_DEG, _ALT0_M = 49.011212804408, 8.4228850417969, 112.83492279053
_EARTH_RADIUS_M = 6378137.0
_GRAVITY = 9.80665

_GT_ACCUMULATE = 5  # ± frames of LiDAR accumulated into the annotated map
_MONTHS = ("Jan", "Feb", "Mar", "Apr", "May", "Jun", "Jul", "Aug", "Sep", "Oct", "Nov", "Dec")
_EPOCH = dt.datetime(1970, 1, 1, tzinfo=dt.UTC)

_DATAFORMAT = """\
lat:   latitude of the oxts-unit (deg)
lon:   longitude of the oxts-unit (deg)
alt:   altitude of the oxts-unit (m)
roll:  roll angle (rad),    0 = level, positive = left side up,      range: -pi   .. +pi
pitch: pitch angle (rad),   0 = level, positive = front down,        range: -pi/2 .. +pi/2
yaw:   heading (rad),       0 = east,  positive = counter clockwise, range: -pi   .. +pi
vn:    velocity towards north (m/s)
ve:    velocity towards east (m/s)
vf:    forward velocity, i.e. parallel to earth-surface (m/s)
vl:    leftward velocity, i.e. parallel to earth-surface (m/s)
vu:    upward velocity, i.e. perpendicular to earth-surface (m/s)
ax:    acceleration in x, i.e. in direction of vehicle front (m/s^2)
ay:    acceleration in y, i.e. in direction of vehicle left (m/s^2)
az:    acceleration in z, i.e. in direction of vehicle top (m/s^2)
af:    forward acceleration (m/s^2)
al:    leftward acceleration (m/s^2)
au:    upward acceleration (m/s^2)
wx:    angular rate around x (rad/s)
wy:    angular rate around y (rad/s)
wz:    angular rate around z (rad/s)
wf:    angular rate around forward axis (rad/s)
wl:    angular rate around leftward axis (rad/s)
wu:    angular rate around upward axis (rad/s)
pos_accuracy:  velocity accuracy (north/east in m)
vel_accuracy:  velocity accuracy (north/east in m/s)
navstat:       navigation status (see navstat_to_string)
numsats:       number of satellites tracked by primary GPS receiver
posmode:       position mode of primary GPS receiver (see gps_mode_to_string)
velmode:       velocity mode of primary GPS receiver (see gps_mode_to_string)
orimode:       orientation mode of primary GPS receiver (see gps_mode_to_string)
"""


# --------------------------------------------------------------------------------------- rig


def _pose(r: NDArray[np.float64], t: Sequence[float] | NDArray[np.float64]) -> NDArray[np.float64]:
    m = np.eye(4)
    m[:3, :3] = r
    m[:3, 3] = np.asarray(t, dtype=np.float64)
    return m


def rig(
    *,
    size: tuple[int, int] | None = None,
    fov_deg: float | None = None,
    fx: float | None = None,
    camera_height_m: float | None = None,
) -> RigPreset:
    """The KITTI raw rig: rectified colour cameras ``image_02``/``image_03`` and an HDL-64E.

    Defaults: 1242×375 px, ``fx = fy = 721.5377`` px, ``(cx, cy) = (609.5593, 172.854)`` px
    (2011_09_26), cam 2 at 1.65 m, the Velodyne 1.73 m up and 0.27 m behind rectified cam 0,
    the real stereo offsets (cam 2–cam 3 baseline 0.5327 m), 10 Hz, 10 m/s.
    ``size`` ``(W, H)`` rescales the principal point (and the focal, keeping the horizontal FOV,
    unless ``fov_deg`` (degrees) or ``fx`` (px) is given); ``camera_height_m`` (metres) moves
    the whole rig up or down.  Raises :class:`UsageError` for impossible overrides.
    """
    w, h, f, height = rig_overrides(
        "KITTI", size=size, fov_deg=fov_deg, fx=fx, camera_height_m=camera_height_m,
        native_size=_NATIVE_SIZE, native_fx=_FX, native_height_m=_CAMERA_HEIGHT_M,
    )
    sx, sy = w / _NATIVE_SIZE[0], h / _NATIVE_SIZE[1]

    from dstdata.types import Intrinsics, Pose

    k = Intrinsics(f, f, sx * (_CX + 0.5) - 0.5, sy * (_CY + 0.5) - 0.5, w, h)
    r = _VEHICLE_R_CAMERA
    # rectified cam 0 origin, placed so that cam 2's origin is exactly `height` above the road
    cam2_in_r0 = -np.asarray(_T_RECT[2])
    lidar_xyz = np.array([_LIDAR_X_M, 0.0, height + _LIDAR_ABOVE_CAMERA_M])
    r0 = np.array([_LIDAR_X_M + _CAM0_AHEAD_OF_LIDAR_M, 0.0, height - (r @ cam2_in_r0)[2]])
    cams = []
    for name, idx in (("image_02", 2), ("image_03", 3)):
        centre = r0 + r @ (-np.asarray(_T_RECT[idx]))
        cams.append(CameraSpec(name, k, Pose(_pose(r, centre))))
    lidar = LidarSpec(
        vehicle_T_lidar=Pose(_pose(np.eye(3), lidar_xyz)),
        elevations_deg=_HDL64_ELEVATIONS,
        azimuth_step_deg=_HDL64_AZIMUTH_STEP_DEG,
        min_range_m=2.0,
        max_range_m=120.0,
        time_offset_us=0,
        sweep_us=_SWEEP_US,
    )
    return RigPreset(
        cameras=tuple(cams), lidar=lidar, fps=_FPS, speed_mps=_SPEED_MPS, camera_height_m=height
    )


# ------------------------------------------------------------------------------- calibration


def _e(values: ArrayLike) -> str:
    """C ``%e`` with single spaces, lower-case e, and no negative zero (the real syntax)."""
    flat = np.asarray(values, dtype=np.float64).ravel()
    flat = np.where(np.abs(flat) < 1e-12, 0.0, flat)  # round-off (and -0.0) → 0.000000e+00
    return " ".join(f"{float(v):e}" for v in flat)


def _calib_time(day: dt.date) -> str:
    return f"{day.day:02d}-{_MONTHS[day.month - 1]}-{day.year} 12:00:00"


@dataclass(frozen=True)
class _Calib:
    """The KITTI calibration of one rig, as matrices and as the three files' text."""

    p_rect: dict[int, NDArray[np.float64]]  # 3×4 per camera index 0..3
    c0u_T_velo: NDArray[np.float64]  # 4×4 velo → unrectified cam 0
    velo_T_imu: NDArray[np.float64]  # 4×4 vehicle (IMU) → velo
    cam_to_cam: str
    velo_to_cam: str
    imu_to_velo: str


def _calibration(rec: Recording, day: dt.date) -> _Calib:
    cams = {c.name: c for c in rec.cameras}
    if "image_02" not in cams:
        raise UsageError(
            f"recording {rec.name!r} has cameras {sorted(cams)}; the KITTI writer needs "
            "'image_02' (and 'image_03'): record it with kitti.rig()"
        )
    c2 = cams["image_02"]
    v_T_c2 = c2.vehicle_T_camera.matrix
    v_T_r0 = v_T_c2 @ _pose(np.eye(3), _T_RECT[2])  # p_cam2 = p_rect0 + t_02
    r0_T_v = np.linalg.inv(v_T_r0)
    t_rect = {i: np.asarray(_T_RECT[i], dtype=np.float64) for i in range(4)}
    k = {0: c2.intrinsics, 1: c2.intrinsics, 2: c2.intrinsics, 3: c2.intrinsics}
    if "image_03" in cams:
        c3 = cams["image_03"]
        c3_T_r0 = np.linalg.inv(c3.vehicle_T_camera.matrix) @ v_T_r0
        err = float(np.abs(c3_T_r0[:3, :3] - np.eye(3)).max())
        if err > 1e-9:
            raise UsageError(
                f"recording {rec.name!r}: image_03 is rotated against image_02 "
                f"(max |ΔR| = {err:.3g}); KITTI's rectified calibration needs both cameras to "
                "share one orientation (use kitti.rig())"
            )
        t_rect[3] = c3_T_r0[:3, 3]
        k[3] = c3.intrinsics
    p_rect = {i: k[i].matrix() @ np.hstack([np.eye(3), t_rect[i][:, None]]) for i in range(4)}
    r0_T_velo = r0_T_v @ rec.lidar.vehicle_T_lidar.matrix
    c0u_T_velo = _pose(R_RECT_00.T, np.zeros(3)) @ r0_T_velo
    velo_T_imu = rec.lidar.vehicle_T_lidar.inverse().matrix

    lines = [f"calib_time: {_calib_time(day)}", f"corner_dist: {_e([9.95e-2])}"]
    for i in range(4):
        ki, w, h = k[i].matrix(), k[i].width, k[i].height
        pad_w, pad_h = 150, 137  # unrectified 1392×512 around the native 1242×375
        k_unrect = ki.copy()
        k_unrect[0, 2] += pad_w / 2
        k_unrect[1, 2] += pad_h / 2
        r_i = _R_RECT[i].T @ R_RECT_00  # unrectified cam 0 → unrectified cam i
        t_i = _R_RECT[i].T @ t_rect[i]
        lines += [
            f"S_{i:02d}: {_e([w + pad_w, h + pad_h])}",
            f"K_{i:02d}: {_e(k_unrect)}",
            f"D_{i:02d}: {_e(np.zeros(5))}",
            f"R_{i:02d}: {_e(r_i)}",
            f"T_{i:02d}: {_e(t_i)}",
            f"S_rect_{i:02d}: {_e([w, h])}",
            f"R_rect_{i:02d}: {_e(_R_RECT[i])}",
            f"P_rect_{i:02d}: {_e(p_rect[i])}",
        ]
    cam_to_cam = "\n".join(lines) + "\n"
    velo_to_cam = (
        f"calib_time: {_calib_time(day)}\n"
        f"R: {_e(c0u_T_velo[:3, :3])}\n"
        f"T: {_e(c0u_T_velo[:3, 3])}\n"
        f"delta_f: {_e([0, 0])}\n"
        f"delta_c: {_e([0, 0])}\n"
    )
    imu_to_velo = (
        f"calib_time: {_calib_time(day)}\n"
        f"R: {_e(velo_T_imu[:3, :3])}\n"
        f"T: {_e(velo_T_imu[:3, 3])}\n"
    )
    return _Calib(p_rect, c0u_T_velo, velo_T_imu, cam_to_cam, velo_to_cam, imu_to_velo)


# ------------------------------------------------------------------------------------- oxts


def _oxts_lines(rec: Recording) -> list[str]:
    """One 30-field oxts line per frame, from the ego poses at the image_02 exposure times."""
    n = len(rec.frames)
    poses = np.stack([f.world_T_vehicle_camera_time.matrix for f in rec.frames])
    t_s = np.array([_cam_time(f, "image_02") for f in rec.frames], dtype=np.float64) * 1e-6
    pos = poses[:, :3, 3]
    if n >= 2:
        vel = np.gradient(pos, t_s, axis=0)
        acc = np.gradient(vel, t_s, axis=0)
    else:
        vel = np.zeros_like(pos)
        acc = np.zeros_like(pos)
    omega = np.zeros((n, 3))  # body angular rate (rad/s)
    for i in range(n):
        a, b = max(i - 1, 0), min(i + 1, n - 1)
        if b > a:
            rvec, _ = cv2.Rodrigues(poses[a, :3, :3].T @ poses[b, :3, :3])
            omega[i] = rvec.ravel() / (t_s[b] - t_s[a])
    scale = math.cos(math.radians(_LAT0_DEG))
    mx0 = scale * _LON0_DEG * math.pi * _EARTH_RADIUS_M / 180.0
    my0 = scale * _EARTH_RADIUS_M * math.log(math.tan((90.0 + _LAT0_DEG) * math.pi / 360.0))
    lines = []
    for i in range(n):
        r = poses[i, :3, :3]
        d = pos[i] - pos[0]
        lon = (mx0 + d[0]) * 180.0 / (scale * math.pi * _EARTH_RADIUS_M)
        lat = 360.0 / math.pi * math.atan(math.exp((my0 + d[1]) / (scale * _EARTH_RADIUS_M))) - 90
        alt = _ALT0_M + d[2]
        pitch = -math.asin(max(-1.0, min(1.0, float(r[2, 0]))))
        roll = math.atan2(float(r[2, 1]), float(r[2, 2]))
        yaw = math.atan2(float(r[1, 0]), float(r[0, 0]))
        c, s = math.cos(yaw), math.sin(yaw)
        level_r_world = np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])  # Rz(yaw)ᵀ
        v_level = level_r_world @ vel[i]
        f_world = acc[i] + np.array([0.0, 0.0, _GRAVITY])  # specific force
        a_body, a_level = r.T @ f_world, level_r_world @ f_world
        w_level = level_r_world @ (r @ omega[i])
        vals = [lat, lon, alt, roll, pitch, yaw, vel[i, 1], vel[i, 0], *v_level]
        vals += [*a_body, *a_level, *omega[i], *w_level, 0.05, 0.02]
        text = " ".join(f"{0.0 if v == 0 else float(v):.14g}" for v in vals)
        lines.append(text + " 4 10 4 4 0")
    return lines


# --------------------------------------------------------------------------------- helpers


def date_of(rec: Recording) -> dt.date:
    """The recording day (UTC) of ``rec.start_timestamp_us``: names its date folder."""
    return (_EPOCH + dt.timedelta(microseconds=int(rec.start_timestamp_us))).date()


def timestamp_str(us: int) -> str:
    """KITTI timestamp syntax ``YYYY-MM-DD HH:MM:SS.fffffffff`` (UTC; µs padded to ns)."""
    t = _EPOCH + dt.timedelta(microseconds=int(us))
    return t.strftime("%Y-%m-%d %H:%M:%S.") + f"{t.microsecond:06d}000"


def drive_names(recordings: Sequence[Recording]) -> list[tuple[str, str]]:
    """``(date, drive folder)`` per recording, e.g. ``("2011_09_26", "2011_09_26_drive_0001_sync")``
    (drives numbered from 1 within each date, in the order given)."""
    counts: dict[str, int] = {}
    out = []
    for rec in recordings:
        date = date_of(rec).strftime("%Y_%m_%d")
        counts[date] = counts.get(date, 0) + 1
        out.append((date, f"{date}_drive_{counts[date]:04d}_sync"))
    return out


def gt_margin(n_frames: int) -> int:
    """Frames skipped at each end of a drive by the annotated depth (5, or 0 below 11 frames)."""
    return _GT_ACCUMULATE if n_frames >= 2 * _GT_ACCUMULATE + 1 else 0


def _cam_time(frame: RecordedFrame, camera: str) -> int:
    return int(frame.cameras[camera].timestamp_us)


def _write_text(path: Path, text: str, files: list[Path]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text, encoding="ascii", newline="\n")
    files.append(path)


def _write_png(
    path: Path, array: NDArray[np.uint8] | NDArray[np.uint16], files: list[Path]
) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), array):
        raise OSError(f"cv2.imwrite could not write {path}")
    files.append(path)


def _transform(m: NDArray[np.float64], points: NDArray[np.float64]) -> NDArray[np.float64]:
    """Apply the 4×4 ``m`` to ``(3, N)`` points (einsum: no BLAS thread start-up per call)."""
    out: NDArray[np.float64] = np.einsum("ij,jn->in", m[:3, :3], points) + m[:3, 3:4]
    return out


def _project(
    p_cam: NDArray[np.float64], k: NDArray[np.float64], w: int, h: int
) -> tuple[NDArray[np.intp], NDArray[np.float64]]:
    """Flat index of the nearest pixel (integer pixel centres) and z of ``(3, N)`` camera-frame
    points that are in front of the camera and inside the image."""
    keep = p_cam[2] > 0.1
    x, y, z = p_cam[0, keep], p_cam[1, keep], p_cam[2, keep]
    u = np.rint(k[0, 0] * x / z + k[0, 2]).astype(np.intp)
    v = np.rint(k[1, 1] * y / z + k[1, 2]).astype(np.intp)
    inside = (u >= 0) & (u < w) & (v >= 0) & (v < h)
    return v[inside] * w + u[inside], z[inside]


def _depth_maps(
    rec: Recording, camera: CameraSpec, i: int, world_points: list[NDArray[np.float64]]
) -> tuple[NDArray[np.uint16], NDArray[np.uint16]]:
    """``(groundtruth, velodyne_raw)`` uint16 maps (metres × 256) of ``camera`` at frame ``i``
    from the ``(3, N)`` world-frame sweep points."""
    render = rec.frames[i].cameras[camera.name]
    k, w, h = camera.intrinsics.matrix(), camera.intrinsics.width, camera.intrinsics.height
    cam_T_world = render.world_T_camera.inverse().matrix
    lo, hi = max(0, i - _GT_ACCUMULATE), min(len(rec.frames), i + _GT_ACCUMULATE + 1)
    hit = np.zeros(h * w, dtype=bool)
    raw = np.zeros(h * w)
    for j in range(lo, hi):
        idx, z = _project(_transform(cam_T_world, world_points[j]), k, w, h)
        hit[idx] = True
        if j == i:  # z-buffer: the nearest point of the sweep wins its pixel
            order = np.lexsort((z, idx))
            idx, z = idx[order], z[order]
            first = np.ones(len(idx), dtype=bool)
            first[1:] = idx[1:] != idx[:-1]
            raw[idx[first]] = z[first]
    gt = np.where(hit, render.depth.ravel().astype(np.float64), 0.0)
    return _encode256(gt.reshape(h, w)), _encode256(raw.reshape(h, w))


def _encode256(depth_m: NDArray[np.float64]) -> NDArray[np.uint16]:
    q = np.rint(depth_m * 256.0)
    q[(q > 65535) | (q < 0)] = 0  # beyond 256 m: invalid rather than saturated
    return q.astype(np.uint16)


# ----------------------------------------------------------------------------------- write


def write(recordings: Sequence[Recording], out: Path) -> list[Path]:
    """Write ``recordings`` (one per drive) as KITTI raw + depth benchmark + splits under ``out``.

    Returns the files written, in write order.  Raises :class:`UsageError` when a recording
    lacks ``image_02``, when its two cameras are not a rectified pair, when two recordings of
    one date have different rigs (a date folder holds one calibration), or when no
    recordings are given.
    """
    if not recordings:
        raise UsageError("KITTI writer: no recordings to write")
    out = Path(out)
    files: list[Path] = []
    names = drive_names(recordings)
    calibs: dict[str, tuple[str, _Calib]] = {}
    for rec, (date, _drive) in zip(recordings, names, strict=True):
        calib = _calibration(rec, date_of(rec))
        if date in calibs:
            first, known = calibs[date]
            if (known.cam_to_cam, known.velo_to_cam, known.imu_to_velo) != (
                calib.cam_to_cam,
                calib.velo_to_cam,
                calib.imu_to_velo,
            ):
                raise UsageError(
                    f"recordings {first!r} and {rec.name!r} share date {date} but not their "
                    "rig; a KITTI date folder holds one calibration: give them different "
                    "start_timestamp_us days or the same rig"
                )
        else:
            calibs[date] = (rec.name, calib)
            _write_text(out / date / "calib_cam_to_cam.txt", calib.cam_to_cam, files)
            _write_text(out / date / "calib_velo_to_cam.txt", calib.velo_to_cam, files)
            _write_text(out / date / "calib_imu_to_velo.txt", calib.imu_to_velo, files)
        if rec.lidar.time_offset_us != 0:
            log.warning(
                "recording %s: LiDAR fires %d µs after the cameras; KITTI's static calibration "
                "assumes they coincide, so projected sweeps will be off by the ego motion",
                rec.name, rec.lidar.time_offset_us,
            )

    test_idx = {len(recordings) - 1}
    train_idx = set(range(len(recordings) - 1)) or test_idx
    for r, (rec, (date, drive)) in enumerate(zip(recordings, names, strict=True)):
        bench_split = "val" if r in test_idx else "train"
        _write_drive(rec, out / date / drive, out / bench_split / drive, files)
        log.info("KITTI: wrote %s/%s (%d frames)", date, drive, len(rec.frames))
    _write_splits(recordings, names, test_idx, train_idx, out / "splits", files)
    return files


def _write_drive(rec: Recording, drive_dir: Path, bench_dir: Path, files: list[Path]) -> None:
    n = len(rec.frames)
    cams = [c for c in rec.cameras if c.name in CAMERAS]
    for cam in cams:
        stamps = "".join(timestamp_str(_cam_time(f, cam.name)) + "\n" for f in rec.frames)
        _write_text(drive_dir / cam.name / "timestamps.txt", stamps, files)
        for i, frame in enumerate(rec.frames):
            rgb = frame.cameras[cam.name].image
            _write_png(drive_dir / cam.name / "data" / f"{i:010d}.png", rgb[:, :, ::-1], files)
    velo = drive_dir / "velodyne_points"
    # timestamps.txt: the scanner faces forward (the cameras fire); start/end: it faces
    # backwards (a rotating sweep), or all three equal for an instantaneous one
    for name, stamp in (
        ("timestamps.txt", lambda s: s.timestamp_us),
        ("timestamps_start.txt", lambda s: s.timestamp_us if s.start_us is None else s.start_us),
        ("timestamps_end.txt", lambda s: s.timestamp_us if s.end_us is None else s.end_us),
    ):
        text = "".join(timestamp_str(stamp(f.lidar)) + "\n" for f in rec.frames)
        _write_text(velo / name, text, files)
    world_points = []
    for i, frame in enumerate(rec.frames):
        pts = np.ascontiguousarray(frame.lidar.points, dtype=np.float32).reshape(-1, 4)
        path = velo / "data" / f"{i:010d}.bin"
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(pts.tobytes())
        files.append(path)
        # Velodyne x > 0, as monodepth2; the exact world position of each return, which is
        # what KITTI's proj_depth maps are made of (ego-motion-compensated sweeps)
        front = pts[:, 0] > 0
        world_points.append(np.ascontiguousarray(frame.lidar.world_points()[front].T))
    oxts = drive_dir / "oxts"
    _write_text(oxts / "dataformat.txt", _DATAFORMAT, files)
    oxts_stamps = "".join(timestamp_str(_cam_time(f, "image_02")) + "\n" for f in rec.frames)
    _write_text(oxts / "timestamps.txt", oxts_stamps, files)
    for i, line in enumerate(_oxts_lines(rec)):
        _write_text(oxts / "data" / f"{i:010d}.txt", line + "\n", files)
    margin = gt_margin(n)
    for cam in cams:
        for i in range(margin, n - margin):
            gt, raw = _depth_maps(rec, cam, i, world_points)
            proj = bench_dir / "proj_depth"
            _write_png(proj / "groundtruth" / cam.name / f"{i:010d}.png", gt, files)
            _write_png(proj / "velodyne_raw" / cam.name / f"{i:010d}.png", raw, files)


def _write_splits(
    recordings: Sequence[Recording],
    names: list[tuple[str, str]],
    test_idx: set[int],
    train_idx: set[int],
    splits: Path,
    files: list[Path],
) -> None:
    eigen: list[str] = []
    bench: list[str] = []
    train: list[str] = []
    val: list[str] = []
    for r, (rec, (date, drive)) in enumerate(zip(recordings, names, strict=True)):
        n = len(rec.frames)
        folder = f"{date}/{drive}"
        if r in test_idx:
            eigen += [f"{folder} {i:010d} l" for i in range(n)]
            margin = gt_margin(n)
            bench += [f"{folder} {i} l" for i in range(margin, n - margin)]
        if r in train_idx:
            for pos, i in enumerate(range(1, n - 1)):
                target = val if pos % 10 == 0 and n > 3 else train
                target += [f"{folder} {i} {side}" for side in ("l", "r")]
    for rel, lines in (
        ("eigen/test_files.txt", eigen),
        ("eigen_benchmark/test_files.txt", bench),
        ("eigen_zhou/train_files.txt", train),
        ("eigen_zhou/val_files.txt", val),
    ):
        _write_text(splits / rel, "".join(line + "\n" for line in lines), files)


# ---------------------------------------------------------------- trees at a split's scale


def write_listed(lines: Sequence[str], out: Path, *, size: tuple[int, int] = (64, 24),
                 annotated: bool = True,
                 splits: dict[str, dict[str, Sequence[str]]] | None = None) -> list[Path]:
    """A KITTI raw tree holding exactly the frames that split-file ``lines`` name
    (``<date>/<drive> <frame> <l|r>``, as in ``eigen_benchmark/test_files.txt``): every named
    drive under its date with the real KITTI calibration syntax of :func:`rig` at ``size``,
    ``timestamps.txt`` and ``oxts/timestamps.txt`` covering frames ``0 … max`` (10 Hz, as a
    whole drive's do), and for each named frame and side its image, its OXTS record and — with
    ``annotated`` — its depth-benchmark map (``<date>/<drive>/proj_depth/groundtruth/
    image_0x/<frame>.png``, monodepth2's merged layout).

    Nothing is rendered: images are a flat grey ramp, maps a ground plane seen by the
    camera's lower half, the ego stands still; it checks split handling and run plans at the
    official lists' scale (hundreds of frames in seconds), not geometry — :func:`write` is for
    that.  ``splits`` ``{name: {label: lines}}`` also writes ``ROOT/splits/<name>/
    <label>_files.txt`` (a user's own lists; their frames must be among ``lines``).  Returns
    the files written."""
    from dstdata.synth.recording import Recording

    preset = rig(size=size)
    w, h = size
    frames: dict[tuple[str, str], set[int]] = {}
    for n, line in enumerate(lines, start=1):
        parts = line.split()
        if len(parts) != 3 or "/" not in parts[0] or not parts[1].isdigit() or \
                parts[2] not in ("l", "r"):
            raise UsageError(f"line {n}: {line!r}, expected '<date>/<drive> <frame> <l|r>'")
        frames.setdefault((parts[0], parts[2]), set()).add(int(parts[1]))
    out = Path(out)
    files: list[Path] = []
    calib = _calibration(Recording("listed", 0, _FPS, preset.cameras, preset.lidar, (),
                                   preset.camera_height_m), dt.date(2011, 9, 26))
    dates = sorted({folder.split("/")[0] for folder, _ in frames})
    for date in dates:
        _write_text(out / date / "calib_cam_to_cam.txt", calib.cam_to_cam, files)
        _write_text(out / date / "calib_velo_to_cam.txt", calib.velo_to_cam, files)
        _write_text(out / date / "calib_imu_to_velo.txt", calib.imu_to_velo, files)
    k = preset.cameras[0].intrinsics
    ramp = np.tile(np.linspace(40, 200, w, dtype=np.uint8), (h, 1))
    image = np.stack([ramp, ramp, ramp], axis=2)
    v = np.arange(h, dtype=np.float64)[:, None] - k.cy
    ground = np.where(v > 0.5, preset.camera_height_m * k.fy / np.maximum(v, 1e-9), 0.0)
    gt = _encode256(np.broadcast_to(ground, (h, w)).copy())
    by_drive: dict[str, dict[str, set[int]]] = {}
    for (folder, side), numbers in frames.items():
        by_drive.setdefault(folder, {})[side] = numbers
    for d, (folder, sides) in enumerate(sorted(by_drive.items())):
        last = max(max(v) for v in sides.values())
        year, month, day = (int(x) for x in folder[:10].split("_"))
        start = int((dt.datetime(year, month, day, 12, tzinfo=dt.UTC) - _EPOCH)
                    .total_seconds() * 1e6) + d * 10_000_000
        stamps = "".join(timestamp_str(start + i * 100_000) + "\n" for i in range(last + 1))
        drive = out / folder
        _write_text(drive / "oxts" / "dataformat.txt", _DATAFORMAT, files)
        _write_text(drive / "oxts" / "timestamps.txt", stamps, files)
        wanted = set().union(*sides.values())
        for i in sorted(wanted):
            vals = [_LAT0_DEG, _LON0_DEG, _ALT0_M] + [0.0] * 20 + [0.05, 0.02]
            _write_text(drive / "oxts" / "data" / f"{i:010d}.txt",
                        " ".join(f"{x:.14g}" for x in vals) + " 4 10 4 4 0\n", files)
        for side, numbers in sorted(sides.items()):
            cam = "image_02" if side == "l" else "image_03"
            _write_text(drive / cam / "timestamps.txt", stamps, files)
            for i in sorted(numbers):
                _write_png(drive / cam / "data" / f"{i:010d}.png", image, files)
                if annotated:
                    _write_png(drive / "proj_depth" / "groundtruth" / cam / f"{i:010d}.png", gt,
                               files)
    for name, files_of in (splits or {}).items():
        for label, listed in files_of.items():
            _write_text(out / "splits" / name / f"{label}_files.txt",
                        "".join(f"{x}\n" for x in listed), files)
    return files
