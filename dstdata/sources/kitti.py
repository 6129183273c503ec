"""KITTI raw (synced + rectified) with optional depth-benchmark ground truth.

Reads a KITTI raw root as it ships (``formats.md`` §1)::

    ROOT/<date>/calib_cam_to_cam.txt  calib_velo_to_cam.txt  calib_imu_to_velo.txt
    ROOT/<date>/<date>_drive_<NNNN>_sync/image_0{2,3}/{timestamps.txt,data/<10d>.png}
                                        velodyne_points/data/<10d>.bin  oxts/data/<10d>.txt
    ROOT/<date>/<drive>/proj_depth/groundtruth/image_0x/<10d>.png   (annotated, merged), or
    ROOT/{train,val}/<drive>/proj_depth/groundtruth/image_0x/<10d>.png  (annotated, zip layout)
    ROOT/splits/{eigen,eigen_zhou,eigen_benchmark}/<label>_files.txt   (monodepth2 layout)

Geometry, per date, for camera ``x`` (2 or 3):

* intrinsics ``K = P_rect_0x[:, :3]`` at the rectified size ``S_rect_0x`` (checked against
  every PNG);
* ``camx_T_velo = [I | K⁻¹·P_rect_0x[:, 3]] · R_rect_00 · cam0unrect_T_velo``: exactly the
  projection ``P_rect_0x · R_rect_00 · [R|T]`` of monodepth2, split into pinhole ``K`` and a
  rigid transform (pykitti's ``T_camx_velo`` keeps only the x term of the offset column, a
  ≤ 3 mm difference on real KITTI);
* Velodyne depth is camera **z** (not Velodyne x, the Eigen-GT pitfall) of every finite point
  with ``z > 1 mm``, rasterised by :func:`dstdata.lidar.rasterize_depth` (pixel
  ``floor(u + 0.5), floor(v + 0.5)``, closest point wins).  monodepth2's extra Velodyne
  ``x ≥ 0`` filter is not applied: the cameras sit 0.27 m ahead of the LiDAR, so a point behind
  the LiDAR has camera z < 0 wherever it could reach the image;
* annotated depth is the uint16 PNG / 256 (0 = invalid);
* ``world_T_camera = world_T_imu · (camx_T_velo · velo_T_imu)⁻¹`` with ``world_T_imu`` from
  OXTS by pykitti's Mercator method (scale and origin from the drive's first OXTS record);
* timestamps from ``image_0x/timestamps.txt`` (nanoseconds, truncated to µs, read as UTC);
* LiDAR motion compensation (``--lidar-compensation ego``, the default): the HDL-64E turns
  clockwise seen from above over ~100 ms, from backwards (``velodyne_points/timestamps_start``)
  through forward (``timestamps.txt``, when the cameras fire) to backwards (``timestamps_end``);
  each return's capture time is interpolated from its azimuth, and the return is moved by the
  ego motion between that time and the camera trigger (``image_0x/timestamps.txt``): OXTS poses
  (pykitti's method) interpolated at both times (translation linearly, rotation along the
  geodesic), through the IMU–Velodyne calibration.  ``none`` projects the raw sweep;
* camera height 1.65 m (the paper's KITTI value).

Problems that belong to one frame (damaged files, a split line naming a frame that does not
exist or a path outside the root) are found while planning but raised when that frame is
loaded, so ``--on-error skip`` reports them and keeps going.  See ``docs/sources/kitti.md``.
"""

from __future__ import annotations

import calendar
import logging
import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
from numpy.typing import NDArray

from dstdata import errors
from dstdata.errors import (
    CalibrationError,
    CorruptFileError,
    IntrinsicsError,
    MissingFileError,
    SourceError,
    UsageError,
)
from dstdata.lidar import rasterize_depth
from dstdata.sources._common import (
    image_size,
    read_image,
    read_png_uint16,
    resolve_inside,
    where,
)
from dstdata.sources.base import FrameRef, SourceOptions
from dstdata.types import Frame, Intrinsics, Pose

__all__ = ["CAMERAS", "CAMERA_HEIGHT_M", "COMPENSATIONS", "DEPTH_SOURCES", "SPLITS",
           "CameraCalib", "KittiSource", "camera_calib", "compensate_sweep", "interpolate_poses",
           "read_calib", "read_scan", "sweep_times_us", "velodyne_depth", "world_T_imu"]

log = logging.getLogger(__name__)

#: The paper's KITTI camera height above the road (metres).
CAMERA_HEIGHT_M = 1.65
#: Colour cameras read (left, right).
CAMERAS = ("image_02", "image_03")
#: Named splits (``ROOT/splits/<name>/*_files.txt``, monodepth2's layout).
SPLITS = ("eigen", "eigen_zhou", "eigen_benchmark")
#: The split lists shipped with dst (used when ``ROOT/splits/<name>/`` is absent):
#: monodepth2's ``splits/{eigen,eigen_benchmark}/test_files.txt`` (see its README.md).
SHIPPED_SPLITS = Path(__file__).with_name("kitti_splits")
#: Where the shipped lists come from.
SHIPPED_FROM = "nianticlabs/monodepth2 @ bd03a9ec1305082e80199bc2753ef5adb252e405, splits/"
#: Ground truth choices for ``--depth``.
DEPTH_SOURCES = ("velodyne", "annotated")
#: ``--lidar-compensation`` choices; the first is KITTI raw's default.
COMPENSATIONS = ("ego", "none")

_CAMERA_ALIASES = {
    "image_02": ("image_02",), "02": ("image_02",), "2": ("image_02",), "l": ("image_02",),
    "image_03": ("image_03",), "03": ("image_03",), "3": ("image_03",), "r": ("image_03",),
    "both": CAMERAS,
}
_SIDES = {"l": "image_02", "r": "image_03", "2": "image_02", "3": "image_03"}
_DATE_RE = re.compile(r"\d{4}_\d\d_\d\d")
_DRIVE_RE = re.compile(r"(\d{4}_\d\d_\d\d)_drive_\d{4}_sync")
_STAMP_RE = re.compile(r"(\d{4})-(\d\d)-(\d\d) (\d\d):(\d\d):(\d\d)(?:\.(\d{1,9}))?")
_EARTH_RADIUS_M = 6378137.0
_MIN_Z_M = 1e-3
_ROT_REPAIR_TOL = 1e-4  # calibration rotations are printed with 7 digits: re-orthonormalise


def _frame_name(drive: str, index: int) -> str:
    return f"kitti/{drive}/{index:010d}"


# ------------------------------------------------------------------------------ calibration


def read_calib(path: Path, *, frame: str | None = None) -> dict[str, tuple[int, str]]:
    """``KEY: values`` lines of a KITTI calibration file → ``{key: (line number, text)}``.

    Whitespace-tolerant like pykitti (tabs, double spaces, blank lines); values stay text
    until :func:`_matrix` parses the keys that are used.
    """
    if not path.is_file():
        raise MissingFileError(f"{where(path, frame, 'calibration')}: calibration file is missing")
    try:
        text = path.read_text(encoding="ascii", errors="replace")
    except OSError as e:
        raise CorruptFileError(f"{where(path, frame, 'calibration')}: cannot be read: {e}") from e
    out: dict[str, tuple[int, str]] = {}
    for n, line in enumerate(text.splitlines(), start=1):
        if not line.strip():
            continue
        key, sep, value = line.partition(":")
        if not sep:
            raise CalibrationError(
                f"{where(path, frame, f'line {n}')}: {line.strip()[:40]!r} is not a "
                "'KEY: values' line"
            )
        out[key.strip()] = (n, value.strip())
    return out


def _matrix(path: Path, kv: dict[str, tuple[int, str]], key: str, shape: tuple[int, ...],
            frame: str | None) -> NDArray[np.float64]:
    """The numbers of line ``key`` as a float64 array of ``shape``; CalibrationError when the
    line is missing, not numeric, the wrong length or not finite."""
    if key not in kv:
        raise CalibrationError(
            f"{where(path, frame, key)}: line {key!r} is missing; expected '{key}: "
            f"{int(np.prod(shape))} numbers' (the KITTI calibration syntax)"
        )
    n, text = kv[key]
    try:
        values = np.array([float(v) for v in text.split()], dtype=np.float64)
    except ValueError:
        raise CalibrationError(
            f"{where(path, frame, key)}: line {n} {text[:60]!r} is not numeric"
        ) from None
    if values.size != int(np.prod(shape)):
        raise CalibrationError(
            f"{where(path, frame, key)}: line {n} has {values.size} numbers, expected "
            f"{int(np.prod(shape))} ({'×'.join(map(str, shape))} row-major)"
        )
    if not np.all(np.isfinite(values)):
        cls = IntrinsicsError if key.startswith("P_rect") else CalibrationError
        raise cls(f"{where(path, frame, key)}: line {n} holds non-finite values {text[:80]!r}; "
                  "expected finite numbers")
    return values.reshape(shape)


def _rigid(path: Path, frame: str | None) -> NDArray[np.float64]:
    """4×4 ``[R|T]`` of ``calib_velo_to_cam.txt`` / ``calib_imu_to_velo.txt``."""
    kv = read_calib(path, frame=frame)
    m = np.eye(4)
    m[:3, :3] = _matrix(path, kv, "R", (3, 3), frame)
    m[:3, 3] = _matrix(path, kv, "T", (3,), frame)
    return m


@dataclass(frozen=True)
class CameraCalib:
    """One rectified colour camera of one date.

    ``intrinsics`` at the rectified size ``S_rect_0x``; ``p_rect`` the 3×4 ``P_rect_0x``;
    ``cam_T_velo`` and ``cam_T_imu`` 4×4 float64 (metres) consistent with ``P_rect_0x``.
    """

    camera: str
    intrinsics: Intrinsics
    p_rect: NDArray[np.float64]
    cam_T_velo: NDArray[np.float64]
    cam_T_imu: NDArray[np.float64]


def camera_calib(date_dir: Path, camera: str, frame: str | None = None) -> CameraCalib:
    """Parse the three calibration files of ``date_dir`` for ``camera`` (``image_0x``)."""
    idx = camera[-2:]
    c2c = date_dir / "calib_cam_to_cam.txt"
    kv = read_calib(c2c, frame=frame)
    size = _matrix(c2c, kv, f"S_rect_{idx}", (2,), frame)
    p = _matrix(c2c, kv, f"P_rect_{idx}", (3, 4), frame)
    r_rect = np.eye(4)
    r_rect[:3, :3] = _matrix(c2c, kv, "R_rect_00", (3, 3), frame)
    w, h = size
    if w != round(w) or h != round(h) or w < 1 or h < 1:
        raise CalibrationError(f"{where(c2c, frame, f'S_rect_{idx}')}: size {w:g} {h:g}, "
                               "expected positive integer pixels 'W H'")
    try:
        k = Intrinsics.from_matrix(p[:, :3], int(w), int(h))
        if not np.allclose(p[2, :3], [0.0, 0.0, 1.0]) or p[1, 0] != 0:
            raise IntrinsicsError(f"P_rect_{idx}[:, :3] = {p[:, :3].tolist()} is not a pinhole K")
    except errors.InvalidValueError as e:
        raise IntrinsicsError(f"{where(c2c, frame, f'P_rect_{idx}')}: {e}") from None
    offset = np.eye(4)
    offset[:3, 3] = np.linalg.solve(p[:, :3], p[:, 3])  # rectified cam 0 → cam x
    c0u_T_velo = _rigid(date_dir / "calib_velo_to_cam.txt", frame)
    velo_T_imu = _rigid(date_dir / "calib_imu_to_velo.txt", frame)
    cam_T_velo = offset @ r_rect @ c0u_T_velo
    return CameraCalib(camera, k, p, cam_T_velo, cam_T_velo @ velo_T_imu)


def _rigid_pose(m: NDArray[np.float64], what: str) -> Pose:
    """A :class:`Pose` of a 4×4 whose rotation came from 7-digit text: projected onto SO(3)
    when within ``_ROT_REPAIR_TOL`` of it, else CalibrationError."""
    r = m[:3, :3]
    err = float(np.abs(r @ r.T - np.eye(3)).max())
    if err > _ROT_REPAIR_TOL or np.linalg.det(r) <= 0:
        raise CalibrationError(f"{what}: rotation is not orthonormal (max |R·Rᵀ − I| = "
                               f"{err:.3g}); expected a rigid transform")
    u, _, vt = np.linalg.svd(r)
    out = m.copy()
    out[:3, :3] = u @ vt
    out[3] = [0.0, 0.0, 0.0, 1.0]
    return Pose(out)


# ------------------------------------------------------------------------------ scans, oxts


def read_scan(path: Path, *, frame: str | None = None) -> NDArray[np.float32]:
    """A Velodyne ``.bin``: ``(N, 4)`` float32 ``x, y, z, reflectance`` (metres, LiDAR frame)."""
    if not path.is_file():
        raise MissingFileError(f"{where(path, frame, 'velodyne')}: LiDAR scan is missing")
    size = path.stat().st_size
    if size % 16:
        raise CorruptFileError(
            f"{where(path, frame, 'velodyne')}: {size} bytes is not a multiple of 16 (float32 "
            "x, y, z, reflectance per point): the scan is truncated"
        )
    pts: NDArray[np.float32] = np.fromfile(path, dtype="<f4").reshape(-1, 4)
    return pts


def velodyne_depth(points: NDArray[np.floating[Any]], cam_T_velo: NDArray[np.float64],
                   k: Intrinsics) -> NDArray[np.float32]:
    """Sparse z-depth ``(H, W)`` float32 metres of ``(N, ≥3)`` Velodyne points seen by the
    camera ``cam_T_velo`` (4×4), with the rasteriser's rounding and z-buffer."""
    r, t = cam_T_velo[:3, :3], cam_T_velo[:3, 3]
    x0, y0, z0 = (np.asarray(points[:, j], dtype=np.float64) for j in range(3))
    # z first, so only the part of the sweep in front of the camera is transformed (column
    # arithmetic: several times faster than an (N, 3) @ (3, 3) product); NaN z fails the
    # test, NaN x or y is dropped by the finiteness check
    z = r[2, 0] * x0 + r[2, 1] * y0 + r[2, 2] * z0 + t[2]
    keep = z > _MIN_Z_M
    x0, y0, z0, z = x0[keep], y0[keep], z0[keep], z[keep]
    x = r[0, 0] * x0 + r[0, 1] * y0 + r[0, 2] * z0 + t[0]
    y = r[1, 0] * x0 + r[1, 1] * y0 + r[1, 2] * z0 + t[1]
    p_cam = np.stack([x, y, z], axis=1)
    p_cam = p_cam[np.isfinite(p_cam).all(axis=1)]
    return rasterize_depth(p_cam, k, min_depth_m=_MIN_Z_M)


def _oxts(path: Path, frame: str) -> NDArray[np.float64]:
    """The 30 numbers of one OXTS record."""
    if not path.is_file():
        raise MissingFileError(f"{where(path, frame, 'oxts')}: OXTS record is missing")
    try:
        v = np.array([float(x) for x in path.read_text().split()], dtype=np.float64)
    except (ValueError, OSError):
        v = np.zeros(0)
    if v.size != 30 or not np.all(np.isfinite(v[:6])):
        raise CorruptFileError(f"{where(path, frame, 'oxts')}: expected 30 numbers (lat, lon, "
                               f"alt, roll, pitch, yaw, …), got {v.size}")
    return v


def world_T_imu(packet: NDArray[np.float64], ref: NDArray[np.float64]) -> NDArray[np.float64]:
    """pykitti's ``T_w_imu``: Mercator position (scale = cos(ref latitude)) minus the reference
    record's, rotation ``Rz(yaw)·Ry(pitch)·Rx(roll)``.  4×4 float64, metres."""
    scale = math.cos(math.radians(ref[0]))

    def mercator(p: NDArray[np.float64]) -> NDArray[np.float64]:
        tx = scale * p[1] * math.pi * _EARTH_RADIUS_M / 180.0
        ty = scale * _EARTH_RADIUS_M * math.log(math.tan((90.0 + p[0]) * math.pi / 360.0))
        return np.array([tx, ty, p[2]])

    roll, pitch, yaw = packet[3:6]
    cr, sr, cp, sp, cy, sy = (math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch),
                              math.cos(yaw), math.sin(yaw))
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    m = np.eye(4)
    m[:3, :3] = rz @ ry @ rx
    m[:3, 3] = mercator(packet) - mercator(ref)
    return m


def sweep_times_us(points: NDArray[np.floating[Any]], start_us: float,
                   end_us: float) -> NDArray[np.float64]:
    """Capture time (µs, float) of each ``(N, ≥2)`` Velodyne point from its azimuth.

    The head turns clockwise seen from above (azimuth ``φ = atan2(y, x)`` decreasing), facing
    backwards (φ = ±180°) at ``start_us`` and ``end_us`` and forward (φ = 0) halfway:
    ``t = start + (π − φ)/(2π)·(end − start)``.

    >>> sweep_times_us(np.array([[-1.0, 0.0], [0.0, 1.0], [1.0, 0.0], [0.0, -1.0]]), 0, 100)
    array([ 0., 25., 50., 75.])
    """
    phi = np.arctan2(np.asarray(points[:, 1], dtype=np.float64),
                     np.asarray(points[:, 0], dtype=np.float64))
    out: NDArray[np.float64] = start_us + (math.pi - phi) / (2 * math.pi) * (end_us - start_us)
    return out


def _log_so3(r: NDArray[np.float64]) -> NDArray[np.float64]:
    """Rotation vectors (M, 3) of rotation matrices (M, 3, 3) (angles below π)."""
    cos = np.clip((np.trace(r, axis1=1, axis2=2) - 1.0) / 2.0, -1.0, 1.0)
    theta = np.arccos(cos)
    w = np.stack([r[:, 2, 1] - r[:, 1, 2], r[:, 0, 2] - r[:, 2, 0], r[:, 1, 0] - r[:, 0, 1]], 1)
    sin = np.sin(theta)
    scale = np.where(sin > 1e-12, theta / (2.0 * np.where(sin > 1e-12, sin, 1.0)), 0.5)
    out: NDArray[np.float64] = w * scale[:, None]
    return out


def _exp_so3(w: NDArray[np.float64]) -> NDArray[np.float64]:
    """Rotation matrices (N, 3, 3) of rotation vectors (N, 3) (Rodrigues)."""
    theta = np.linalg.norm(w, axis=1)
    k = w / np.where(theta > 0, theta, 1.0)[:, None]
    kx = np.zeros((len(w), 3, 3))
    kx[:, 0, 1], kx[:, 0, 2], kx[:, 1, 2] = -k[:, 2], k[:, 1], -k[:, 0]
    kx[:, 1, 0], kx[:, 2, 0], kx[:, 2, 1] = k[:, 2], -k[:, 1], k[:, 0]
    s, c = np.sin(theta)[:, None, None], np.cos(theta)[:, None, None]
    out: NDArray[np.float64] = np.eye(3) + s * kx + (1.0 - c) * (kx @ kx)
    return out


def interpolate_poses(times_us: NDArray[np.float64], poses: NDArray[np.float64],
                      at_us: NDArray[np.float64]) -> NDArray[np.float64]:
    """Poses (N, 4, 4) at ``at_us`` (N,) between the ``poses`` (M ≥ 2, 4, 4) recorded at
    increasing ``times_us`` (M,): translation linear, rotation along the geodesic (constant
    angular rate) between the two records around each time; extrapolated from the first or
    last pair outside them.

    >>> a, b = np.eye(4), np.eye(4)
    >>> b[:3, 3] = [2.0, 0.0, 0.0]
    >>> interpolate_poses(np.array([0.0, 100.0]), np.stack([a, b]), np.array([25.0, 150.0]))[
    ...     :, 0, 3].tolist()
    [0.5, 3.0]
    """
    t = np.asarray(times_us, dtype=np.float64)
    m = np.asarray(poses, dtype=np.float64)
    q = np.asarray(at_us, dtype=np.float64)
    if len(t) < 2 or np.any(np.diff(t) <= 0):
        raise UsageError(f"interpolate_poses: {len(t)} record times, expected ≥ 2 increasing")
    i = np.clip(np.searchsorted(t, q, side="right") - 1, 0, len(t) - 2)
    alpha = (q - t[i]) / (t[i + 1] - t[i])
    rel = np.einsum("mji,mjk->mik", m[:-1, :3, :3], m[1:, :3, :3])  # R_iᵀ·R_{i+1}
    w = _log_so3(rel)
    out = np.zeros((len(q), 4, 4))
    out[:, :3, :3] = m[i, :3, :3] @ _exp_so3(w[i] * alpha[:, None])
    out[:, :3, 3] = m[i, :3, 3] + alpha[:, None] * (m[i + 1, :3, 3] - m[i, :3, 3])
    out[:, 3, 3] = 1.0
    return out


def _apply_interpolated(times_us: NDArray[np.float64], poses: NDArray[np.float64],
                        at_us: NDArray[np.float64], q: NDArray[np.float64]) -> NDArray[np.float64]:
    """``interpolate_poses(times_us, poses, at_us)[n] · q[n]`` for (N, 3) points, without
    building N matrices: per record interval, Rodrigues' formula on the vectors."""
    t, m = np.asarray(times_us, dtype=np.float64), np.asarray(poses, dtype=np.float64)
    if len(t) < 2 or np.any(np.diff(t) <= 0):
        raise UsageError(f"interpolate_poses: {len(t)} record times, expected ≥ 2 increasing")
    i = np.clip(np.searchsorted(t, at_us, side="right") - 1, 0, len(t) - 2)
    rel = np.einsum("mji,mjk->mik", m[:-1, :3, :3], m[1:, :3, :3])
    w = _log_so3(rel)
    out = np.empty_like(q)
    for j in np.unique(i):
        sel = np.flatnonzero(i == j)
        alpha = (at_us[sel] - t[j]) / (t[j + 1] - t[j])
        v = q[sel]
        theta = float(np.linalg.norm(w[j]))
        if theta > 0:
            k = w[j] / theta
            ang = alpha * theta
            c, sn = np.cos(ang)[:, None], np.sin(ang)[:, None]
            kv = np.einsum("j,nj->n", k, v)
            kxv = np.stack([k[1] * v[:, 2] - k[2] * v[:, 1], k[2] * v[:, 0] - k[0] * v[:, 2],
                            k[0] * v[:, 1] - k[1] * v[:, 0]], axis=1)
            v = v * c + kxv * sn + kv[:, None] * k * (1.0 - c)
        out[sel] = _rigid_apply(m[j], v) + alpha[:, None] * (m[j + 1, :3, 3] - m[j, :3, 3])
    return out


def compensate_sweep(points: NDArray[np.floating[Any]], point_times_us: NDArray[np.float64],
                     target_us: float, imu_times_us: NDArray[np.float64],
                     world_T_imus: NDArray[np.float64],
                     velo_T_imu: NDArray[np.float64]) -> NDArray[np.float64]:
    """``(N, 3)`` Velodyne points, each measured at its own time, moved to where the LiDAR
    frame at ``target_us`` sees them (a static world):
    ``p' = velo_T_imu · world_T_imu(target)⁻¹ · world_T_imu(t_p) · imu_T_velo · p``, with the
    IMU poses interpolated (:func:`interpolate_poses`) at ``point_times_us`` and ``target_us``.
    """
    p = np.asarray(points[:, :3], dtype=np.float64)
    origin = world_T_imus[0, :3, 3].copy()  # work near the drive: no float cancellation
    local = np.asarray(world_T_imus, dtype=np.float64).copy()
    local[:, :3, 3] -= origin
    at_c = interpolate_poses(imu_times_us, local, np.array([float(target_us)]))[0]
    imu_T_velo = np.asarray(np.linalg.inv(velo_T_imu), dtype=np.float64)
    q = _rigid_apply(imu_T_velo, p)
    w = _apply_interpolated(imu_times_us, local, np.asarray(point_times_us, np.float64), q)
    c_imu = np.einsum("ji,nj->ni", at_c[:3, :3], w - at_c[:3, 3])  # world → IMU at target
    return _rigid_apply(velo_T_imu, c_imu)


def _rigid_apply(m: NDArray[np.float64], p: NDArray[np.float64]) -> NDArray[np.float64]:
    """``m`` (4×4) applied to (N, 3) points (einsum: no BLAS thread start-up per call)."""
    out: NDArray[np.float64] = np.einsum("ij,nj->ni", m[:3, :3], p) + m[:3, 3]
    return out


def _timestamps(path: Path) -> list[int | None]:
    """µs (UTC) per line of a KITTI ``timestamps.txt``; None for a malformed line."""
    out: list[int | None] = []
    for line in path.read_text(encoding="ascii", errors="replace").splitlines():
        m = _STAMP_RE.fullmatch(line.strip())
        if m is None:
            out.append(None)
            continue
        y, mo, d, hh, mm, ss = (int(g) for g in m.groups()[:6])
        frac = (m.group(7) or "").ljust(9, "0")
        out.append(calendar.timegm((y, mo, d, hh, mm, ss)) * 1_000_000 + int(frac) // 1000)
    return out


# ----------------------------------------------------------------------------------- plan


@dataclass(frozen=True)
class _Pick:
    """One selected frame: drive folder (relative to the root), frame number, camera, split
    label, and where it was asked for (``split file:line``) if from a split file."""

    folder: str
    index: int
    camera: str
    split: str = ""
    origin: str | None = None


def _split_names(split: str | None) -> tuple[str, ...]:
    """``--split eigen_zhou,eigen_benchmark`` → the names, each one of :data:`SPLITS`."""
    if split is None:
        return ()
    names = tuple(n.strip() for n in str(split).split(",") if n.strip())
    bad = [n for n in names if n not in SPLITS]
    if bad or not names or len(set(names)) != len(names):
        raise UsageError(f"kitti: split {split!r}, expected one or more of {SPLITS} separated "
                         "by commas, each once (or --split-file FILE)")
    return names


def split_files(root: Path, name: str) -> list[Path]:
    """The ``*_files.txt`` of split ``name``: the user's ``ROOT/splits/<name>/`` when it holds
    any, else the list shipped with dst (:data:`SHIPPED_SPLITS`); MissingFileError saying
    which file to put where when neither has it (dst does not ship ``eigen_zhou``)."""
    own = sorted((Path(root) / "splits" / name).glob("*_files.txt"))
    if own:
        return own
    shipped = sorted((SHIPPED_SPLITS / name).glob("*_files.txt"))
    if shipped:
        return shipped
    folder = Path(root) / "splits" / name
    files = ("train_files.txt and val_files.txt" if name == "eigen_zhou"
             else "test_files.txt" if name in ("eigen", "eigen_benchmark") else "*_files.txt")
    have = sorted(p.name for p in SHIPPED_SPLITS.iterdir() if p.is_dir())
    raise MissingFileError(
        f"{folder}: --split {name} needs monodepth2's splits/{name}/ {files}, which are not "
        f"there and which dst does not ship (it ships {', '.join(have)} from {SHIPPED_FROM}): "
        f"copy {files} from monodepth2's splits/{name}/ into {folder}/")


def _label_of(path: Path) -> str:
    """``train_files.txt`` → ``train`` (any other name: its stem)."""
    return path.stem[: -len("_files")] if path.stem.endswith("_files") else path.stem


def _shown(root: Path, path: Path) -> str:
    """A split file as the domain attrs record it: ``ROOT/…`` or ``dst:kitti_splits/…``."""
    try:
        return f"ROOT/{path.relative_to(root).as_posix()}"
    except ValueError:
        try:
            return f"dst:kitti_splits/{path.relative_to(SHIPPED_SPLITS).as_posix()}"
        except ValueError:
            return str(path)


def _check_one_label(picks: list[_Pick]) -> None:
    """A frame named by two lists with different labels has no single split: UsageError."""
    first: dict[tuple[str, int, str], _Pick] = {}
    for p in picks:
        key = (p.folder.rstrip("/"), p.index, p.camera)
        seen = first.setdefault(key, p)
        if seen.split != p.split:
            raise UsageError(f"kitti: {p.folder} frame {p.index} ({p.camera}) is labelled "
                             f"{seen.split!r} by {seen.origin} and {p.split!r} by {p.origin}; "
                             "a frame has one split: ingest the lists into separate domains")


def _parse_split(path: Path, cameras: tuple[str, ...] | None) -> list[_Pick]:
    """Lines ``<date>/<drive> <frame> [l|r]`` (frame padded or not) → picks labelled with the
    file's ``<label>_files.txt`` label; ``cameras`` overrides each line's side."""
    if not path.is_file():
        raise MissingFileError(f"{where(path, None, 'split')}: split file is missing")
    label = _label_of(path)
    picks = []
    for n, line in enumerate(path.read_text().splitlines(), start=1):
        fields = line.split()
        if not fields:
            continue
        side = fields[2] if len(fields) > 2 else "l"
        if len(fields) not in (2, 3) or not fields[1].isdigit() or side not in _SIDES:
            raise CorruptFileError(
                f"{where(path, None, f'line {n}')}: {line.strip()[:80]!r}, expected "
                "'<date>/<drive> <frame number> <l|r>'"
            )
        for cam in cameras or (_SIDES[side],):
            picks.append(_Pick(fields[0], int(fields[1]), cam, label, f"{path}:{n}"))
    return picks


class KittiSource:
    """The KITTI raw adapter (see the module docstring for what is read and how).

    ``options.camera``: ``image_02`` (default; also ``2``, ``l``), ``image_03`` (``3``,
    ``r``) or ``both``.  With a split, each line's side picks the camera unless ``camera`` is
    given, which then replaces the side.  ``options.depth``: ``velodyne`` or ``annotated``;
    by default ``annotated`` for drives that have an annotated tree, ``velodyne`` otherwise.
    """

    name: ClassVar[str] = "kitti"

    def __init__(self, root: Path, options: SourceOptions | None = None) -> None:
        self.root = Path(root)
        self.options = options or SourceOptions()
        o = self.options
        self._cameras: tuple[str, ...] | None = None
        if o.camera is not None:
            key = str(o.camera).strip().lower()
            if key not in _CAMERA_ALIASES:
                raise UsageError(f"kitti: camera {o.camera!r}, expected one of "
                                 f"{sorted(_CAMERA_ALIASES)}")
            self._cameras = _CAMERA_ALIASES[key]
        if o.depth is not None and o.depth not in DEPTH_SOURCES:
            raise UsageError(f"kitti: depth {o.depth!r}, expected one of {DEPTH_SOURCES}")
        self.compensation = o.lidar_compensation or COMPENSATIONS[0]
        if self.compensation not in COMPENSATIONS:
            raise UsageError(f"kitti: lidar_compensation {o.lidar_compensation!r}, expected "
                             f"one of {COMPENSATIONS}")
        self._splits = _split_names(o.split)
        if not self.root.is_dir():
            raise MissingFileError(f"{self.root}: KITTI root folder is missing")
        self._refs: list[FrameRef] | None = None
        self._split_lists: dict[str, dict[str, str]] = {}
        self._depth_by_drive: dict[str, str] = {}
        self._cache: dict[Any, Any] = {}

    def __getstate__(self) -> dict[str, Any]:
        state = dict(self.__dict__)
        state["_cache"] = {}  # per-process parse caches are not shipped to workers
        return state

    @property
    def arrays(self) -> tuple[str, ...]:
        return ("depth", "image")

    # -- planning ---------------------------------------------------------------------
    def plan(self) -> list[FrameRef]:
        """Every selected frame in (drive, camera, frame number) order; cached."""
        if self._refs is None:
            refs = [self._ref(p) for p in self._picks()]
            refs.sort(key=lambda r: (r.sequence, r.camera, r.frame_key))
            self._refs = refs
            log.info("kitti: planned %d frames from %s", len(refs), self.root)
        return list(self._refs)

    def _picks(self) -> list[_Pick]:
        o = self.options
        if o.split_file is not None:
            picks = _parse_split(Path(o.split_file), self._cameras)
        elif self._splits:
            picks = []
            labels: dict[str, str] = {}  # label → the list that gave it
            for name in self._splits:
                files = split_files(self.root, name)
                self._split_lists[name] = {}
                for f in files:
                    got = _parse_split(f, self._cameras)
                    label = _label_of(f)
                    if label in labels:
                        raise UsageError(
                            f"kitti: --split {o.split}: {labels[label]} and {name} both label "
                            f"frames {label!r}; a frame has one split: ingest them into separate "
                            "domains")
                    labels[label] = name
                    self._split_lists[name][label] = _shown(self.root, f)
                    picks += got
            _check_one_label(picks)
        else:
            picks = [_Pick(f"{d.parent.name}/{d.name}", int(png.stem), cam)
                     for d in self._drives() for cam in self._cameras or CAMERAS[:1]
                     for png in sorted((d / cam / "data").glob("*.png")) if png.stem.isdigit()]
        seen: set[tuple[str, int, str]] = set()
        unique = []
        for p in picks:
            key = (p.folder.rstrip("/"), p.index, p.camera)
            if key in seen:
                log.warning("kitti: %s asks again for %s frame %d (%s); kept once", p.origin,
                            p.folder, p.index, p.camera)
                continue
            seen.add(key)
            unique.append(p)
        return unique

    def _drives(self) -> list[Path]:
        drives = [d for date in sorted(self.root.iterdir())
                  if date.is_dir() and _DATE_RE.fullmatch(date.name)
                  for d in sorted(date.iterdir())
                  if d.is_dir() and (m := _DRIVE_RE.fullmatch(d.name)) and m.group(1) == date.name]
        if not drives:
            raise MissingFileError(f"{self.root}: no <date>/<date>_drive_<NNNN>_sync folders; "
                                   "expected a KITTI raw root")
        return drives

    def _ref(self, pick: _Pick) -> FrameRef:
        parts = Path(pick.folder).parts
        drive = parts[-1] if parts else pick.folder
        date = parts[0] if len(parts) > 1 else drive[:10]
        name = _frame_name(drive, pick.index)
        base = dict(sequence=drive, frame_key=f"{pick.index:010d}", camera=pick.camera,
                    split=pick.split)
        image_rel = f"{pick.folder}/{pick.camera}/data/{pick.index:010d}.png"
        try:
            ref = self._plan_frame(pick, date, drive, name, image_rel, base)
        except SourceError as e:
            w, h = self._plan_size(date, pick.camera, None)
            msg = f"split file {pick.origin}: {e}" if pick.origin else str(e)
            return FrameRef(**base, timestamp_us=0, width=w, height=h, files=(image_rel,),
                            payload={"error": [type(e).__name__, msg]})
        return ref

    def _plan_frame(self, pick: _Pick, date: str, drive: str, name: str, image_rel: str,
                    base: dict[str, Any]) -> FrameRef:
        image = resolve_inside(self.root, image_rel, frame=name, field="image", must_exist=False)
        if not image.is_file():
            raise MissingFileError(f"{where(image, name, 'image')}: the frame does not exist "
                                   f"(no {pick.camera} image of drive {pick.folder})")
        stamps_path = image.parent.parent / "timestamps.txt"
        if not stamps_path.is_file():
            raise MissingFileError(f"{where(stamps_path, name, 'timestamp')}: timestamps file "
                                   "is missing")
        stamps = self._cached(("stamps", stamps_path), lambda: _timestamps(stamps_path))
        ts = stamps[pick.index] if pick.index < len(stamps) else None
        if ts is None:
            raise CorruptFileError(f"{where(stamps_path, name, 'timestamp')}: line "
                                   f"{pick.index + 1} is missing or not 'YYYY-MM-DD HH:MM:SS.f'")
        depth, depth_rel = self._depth_file(pick, date, drive, name)
        oxts_dir = self.root / pick.folder / "oxts" / "data"
        oxts_files = self._cached(("oxts", oxts_dir), lambda: sorted(oxts_dir.glob("*.txt")))
        oxts_rel = f"{pick.folder}/oxts/data/{pick.index:010d}.txt"
        oxts_ref = (str(oxts_files[0].relative_to(self.root)) if oxts_files
                    else f"{pick.folder}/oxts/data/{0:010d}.txt")
        files = [image_rel, depth_rel, oxts_rel]
        files += [f"{date}/calib_{n}.txt" for n in ("cam_to_cam", "velo_to_cam", "imu_to_velo")]
        compensate = depth == "velodyne" and self.compensation == "ego"
        if compensate:
            files += [f"{pick.folder}/velodyne_points/timestamps_start.txt",
                      f"{pick.folder}/velodyne_points/timestamps_end.txt",
                      f"{pick.folder}/oxts/timestamps.txt"]
        w, h = self._plan_size(date, pick.camera, image)
        payload = {"date": date, "image": image_rel, "depth": depth, "depth_file": depth_rel,
                   "oxts": oxts_rel, "oxts_ref": oxts_ref, "error": None,
                   "compensate": compensate, "folder": pick.folder, "index": pick.index}
        return FrameRef(**base, timestamp_us=int(ts), width=w, height=h,
                        files=tuple(f for f in files if f), payload=payload)

    def _depth_file(self, pick: _Pick, date: str, drive: str, name: str) -> tuple[str, str]:
        """(``velodyne`` | ``annotated`` | ``none``, file relative to the root or "")."""
        tree = self._annotated_dir(date, drive, pick.camera)
        want = self.options.depth or ("annotated" if tree is not None else "velodyne")
        self._depth_by_drive[drive] = want
        key = f"{pick.index:010d}"
        if want == "velodyne":
            return "velodyne", f"{pick.folder}/velodyne_points/data/{key}.bin"
        if tree is None:
            raise MissingFileError(
                f"{where(self.root / date / drive / 'proj_depth', name, 'depth')}: --depth "
                f"annotated, but drive {drive} has no proj_depth/groundtruth/{pick.camera} "
                f"(looked under {date}/{drive}/ and train|val/{drive}/)")
        png = tree / f"{key}.png"
        if not png.is_file():  # the benchmark skips the first and last 5 frames of a drive
            return "none", ""
        return "annotated", str(png.relative_to(self.root))

    def _annotated_dir(self, date: str, drive: str, camera: str) -> Path | None:
        tail = Path(drive) / "proj_depth" / "groundtruth" / camera
        for base in (self.root / date, self.root / "train", self.root / "val"):
            if (base / tail).is_dir():
                return base / tail
        return None

    def _plan_size(self, date: str, camera: str, image: Path | None) -> tuple[int, int]:
        """``S_rect_0x`` of the date; the PNG's own size if the calibration cannot be read
        (the error is raised when the frame is loaded); 1×1 when neither can."""
        try:
            return self._calib(date, camera, None).intrinsics.size
        except (SourceError, errors.InvalidValueError):
            return (image is not None and image_size(image)) or (1, 1)

    def _cached(self, key: Any, make: Any) -> Any:
        if key not in self._cache:
            self._cache[key] = make()
        return self._cache[key]

    def _calib(self, date: str, camera: str, frame: str | None) -> CameraCalib:
        key = ("calib", date, camera)
        if key not in self._cache:  # failures are not cached: each frame names itself
            date_dir = resolve_inside(self.root, date, frame=frame, field="calibration")
            self._cache[key] = camera_calib(date_dir, camera, frame)
        calib: CameraCalib = self._cache[key]
        return calib

    # -- loading ----------------------------------------------------------------------
    def load(self, ref: FrameRef) -> Frame:
        """Decode one planned frame (image, depth, pose) or raise the error that names it."""
        p = ref.payload
        if p.get("error"):
            cls = getattr(errors, p["error"][0], SourceError)
            raise cls(p["error"][1])
        name = f"kitti/{ref.sequence}/{ref.frame_key}"
        calib = self._calib(p["date"], ref.camera, name)
        k = calib.intrinsics
        image_file = read_image(self.root / p["image"], frame=name, size=k.size)
        depth: NDArray[np.float32] | None = None
        if p["depth"] == "velodyne":
            depth = velodyne_depth(self.sweep_points(ref), calib.cam_T_velo, k)
        elif p["depth"] == "annotated":
            raw = read_png_uint16(self.root / p["depth_file"], frame=name, field="depth",
                                  size=k.size)
            depth = raw.astype(np.float32) / np.float32(256.0)
        oxts_file = self.root / p["oxts"]
        w_T_imu = world_T_imu(_oxts(oxts_file, name), self._oxts_ref(p["oxts_ref"], name))
        cam_T_imu = _rigid_pose(calib.cam_T_imu, where(self.root / p["date"], name,
                                                       "calib_imu_to_velo/velo_to_cam"))
        pose = _rigid_pose(w_T_imu, where(oxts_file, name, "oxts")) @ cam_T_imu.inverse()
        return Frame(
            image=image_file.decoded, intrinsics=k, dataset="kitti", sequence=ref.sequence,
            frame_key=ref.frame_key, camera=ref.camera, timestamp_us=ref.timestamp_us,
            depth=depth, depth_kind="none" if depth is None else "lidar", world_T_camera=pose,
            camera_height_m=CAMERA_HEIGHT_M, split=ref.split, source_files=ref.files,
            image_file=image_file,
        )

    def sweep_points(self, ref: FrameRef) -> NDArray[Any]:
        """The Velodyne sweep of a planned frame (depth ``velodyne``): ``(N, ≥3)`` points in the
        Velodyne frame, moved to the camera trigger when compensating (``ego``), else as stored
        (``none``)."""
        p = ref.payload
        name = f"kitti/{ref.sequence}/{ref.frame_key}"
        points: NDArray[Any] = read_scan(self.root / p["depth_file"], frame=name)
        if p.get("compensate"):
            calib = self._calib(p["date"], ref.camera, name)
            points = self._compensated(points, ref, calib, name)
        return points

    def _stamp(self, rel: str, index: int, frame: str, field: str) -> int:
        """Line ``index`` of the timestamps file ``rel`` (µs), or the error naming it."""
        path = self.root / rel
        if not path.is_file():
            raise MissingFileError(
                f"{where(path, frame, field)}: timestamps file is missing; LiDAR motion "
                "compensation needs it (or ingest with --lidar-compensation none)")
        stamps = self._cached(("stamps", path), lambda: _timestamps(path))
        ts = stamps[index] if index < len(stamps) else None
        if ts is None:
            raise CorruptFileError(f"{where(path, frame, field)}: line {index + 1} is missing "
                                   "or not 'YYYY-MM-DD HH:MM:SS.f'")
        return int(ts)

    def _compensated(self, points: NDArray[Any], ref: FrameRef, calib: CameraCalib,
                     name: str) -> NDArray[np.float64]:
        """The sweep moved to the camera trigger by the OXTS ego motion (module docstring)."""
        p = ref.payload
        folder, i = p["folder"], int(p["index"])
        velo = f"{folder}/velodyne_points"
        start = self._stamp(f"{velo}/timestamps_start.txt", i, name, "lidar timestamp_start")
        end = self._stamp(f"{velo}/timestamps_end.txt", i, name, "lidar timestamp_end")
        window, times = self._oxts_window(folder, min(start, ref.timestamp_us),
                                          max(end, ref.timestamp_us), name)
        ref_packet = self._oxts_ref(p["oxts_ref"], name)
        poses = np.stack([world_T_imu(self._oxts_ref(f"{folder}/oxts/data/{j:010d}.txt", name),
                                      ref_packet) for j in window])
        velo_T_imu = np.linalg.inv(calib.cam_T_velo) @ calib.cam_T_imu
        t_points = sweep_times_us(points, start, end)
        return compensate_sweep(points, t_points, ref.timestamp_us, times, poses, velo_T_imu)

    def _oxts_window(self, folder: str, lo_us: int, hi_us: int, name: str
                     ) -> tuple[list[int], NDArray[np.float64]]:
        """The OXTS records that exist around the capture times ``[lo_us, hi_us]`` of a sweep:
        every record inside, the nearest one before and the nearest one after (the two nearest
        on one side at the ends of what exists), whatever the drive's frame numbering.
        Returns their numbers and times (µs), in time order."""
        oxts_dir = self.root / folder / "oxts" / "data"
        stamps_rel = f"{folder}/oxts/timestamps.txt"
        stamps_path = self.root / stamps_rel
        if not stamps_path.is_file():
            raise MissingFileError(
                f"{where(stamps_path, name, 'oxts timestamp')}: timestamps file is missing; LiDAR "
                "motion compensation needs it (or ingest with --lidar-compensation none)")
        have = self._cached(("oxts_records", oxts_dir), lambda: sorted(
            int(f.stem) for f in oxts_dir.glob("*.txt") if f.stem.isdigit()))
        stamps = self._cached(("stamps", stamps_path), lambda: _timestamps(stamps_path))
        records = sorted((int(ts), j) for j in have
                         if j < len(stamps) and (ts := stamps[j]) is not None)
        before = [r for r in records if r[0] < lo_us]
        inside = [r for r in records if lo_us <= r[0] <= hi_us]
        after = [r for r in records if r[0] > hi_us]
        window = before[-1:] + inside + after[:1]
        if len(window) < 2:  # at an end of what exists: extrapolate from two on one side
            near = before[-2:] + inside + after[:2]
            window = near[:2] if not before else near[-2:]
        if len(window) < 2:
            shown = ", ".join(f"{j:010d}" for j in have[:5]) + (", …" if len(have) > 5 else "")
            raise MissingFileError(
                f"{where(oxts_dir, name, 'oxts')}: LiDAR motion compensation needs two or more "
                f"OXTS records (oxts/data/<frame>.txt with a line in {stamps_rel}) around the "
                f"sweep; the drive has {len(have)} record(s) ({shown or 'none'}), "
                f"{len(records)} with a timestamp: add the drive's neighbouring oxts records, "
                "or ingest with --lidar-compensation none")
        return [j for _, j in window], np.array([t for t, _ in window], dtype=np.float64)

    def _oxts_ref(self, rel: str, frame: str) -> NDArray[np.float64]:
        key = ("oxts_ref", rel)
        if key not in self._cache:
            self._cache[key] = _oxts(self.root / rel, frame)
        ref: NDArray[np.float64] = self._cache[key]
        return ref

    def domain_attrs(self) -> dict[str, Any]:
        """``dataset``, ``camera``, ``depth_source`` (``velodyne`` | ``annotated`` | ``mixed``
        when drives differ; per drive in ``depth_sources``), split, camera height, rounding."""
        refs = self.plan()
        cams = sorted({r.camera for r in refs})
        kinds = sorted(set(self._depth_by_drive.values()))
        o = self.options
        return {
            "dataset": "kitti",
            "camera": cams[0] if len(cams) == 1 else ",".join(cams),
            "depth_source": kinds[0] if len(kinds) == 1 else ("mixed" if kinds else "none"),
            "depth_sources": dict(sorted(self._depth_by_drive.items())),
            "depth_cap_m": None,
            "split": o.split or (Path(o.split_file).name if o.split_file else ""),
            "split_lists": {k: dict(v) for k, v in self._split_lists.items()},
            "camera_height_m": CAMERA_HEIGHT_M,
            "pixel_rounding": "floor(u + 0.5), floor(v + 0.5); closest point wins",
            "lidar_compensation": self.compensation,
        }

