"""Waymo Open Dataset v2 reader (``dstdata ingest waymo ROOT``): Parquet components per
segment, read with pyarrow only (never TensorFlow).  See docs/sources/waymo.md.

``ROOT`` is a split folder holding the component folders (``ROOT/camera_image/<segment>.parquet``
…), or a folder of split folders (``training/``, ``validation/``, ``testing/`` …).  Components
read: ``camera_image``, ``camera_calibration``, ``lidar``, ``lidar_calibration``,
``lidar_pose`` (the TOP laser's per-pixel poses), ``vehicle_pose`` and, for ``--depth
projection``, ``lidar_camera_projection``.

A frame is one camera image of one frame of a segment: ``sequence`` = the segment
(``key.segment_context_name``), ``frame_key`` = ``key.frame_timestamp_micros`` (the frame's
key, the start of its TOP sweep), ``timestamp_us`` = the camera's ``pose_timestamp`` (s → µs,
rounded), ``camera`` = the ``CameraName`` (FRONT …).  Conversions, stated once here:

* intrinsics: ``fx, fy = f_u, f_v``; ``cx, cy = c_u - 0.5, c_v - 0.5`` (Waymo puts pixel 0 at
  the left edge of the first pixel, the store at its centre); distortion ``radtan`` with
  ``k1 k2 p1 p2 k3`` as given (OpenCV's definition, the format says so);
* ``world_T_camera = camera_image.pose · camera_calibration.extrinsic · W``, ``W`` the axes
  change from OpenCV (x right, y down, z forward) to Waymo's camera frame (x forward, y left,
  z up);
* LiDAR: each range image return 1 becomes points as the devkit defines it (row ``i`` at the
  inclination ``values[H-1-i]`` — or uniform between ``min`` and ``max`` — column ``c`` at
  azimuth ``((W - c - 0.5)/W·2 - 1)·π − atan2(E10, E00)``, ``range > 0``), then vehicle ←
  LiDAR by the extrinsic ``E``; the TOP laser's points go to the world with their own
  per-pixel pose (``lidar_pose``: roll, pitch, yaw, x, y, z, ``R = Rz·Ry·Rx``), the other
  lasers' with the frame's ``vehicle_pose``;
* depth is camera **z** (metres along the optical axis); the devkit's
  ``build_camera_depth_image`` stores Euclidean range ``|p|`` instead (convert with
  ``z = range · z/|p|`` per point; we never store range).  ``--depth lidar`` (default)
  projects the points through the lens model at the camera's pose (global shutter);
  ``--depth projection`` takes the pixels Waymo computed (``lidar_camera_projection``, with
  its rolling-shutter model: integer pixels, 0 at the left edge = our pixel index) and the z
  of each point in the camera at its pose.
"""

from __future__ import annotations

import functools
import logging
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from numpy.typing import NDArray

from dstdata import imagefile
from dstdata.errors import (
    CalibrationError,
    CorruptFileError,
    DstDataError,
    MissingFileError,
    PoseError,
    UsageError,
)
from dstdata.lidar import rasterize_depth, zbuffer
from dstdata.sources._common import where
from dstdata.sources.base import FrameRef, SourceOptions
from dstdata.types import Distortion, EncodedImage, Frame, Intrinsics, Pose

__all__ = ["CAMERAS", "DEPTHS", "WaymoSource", "range_image_points"]

log = logging.getLogger(__name__)

#: ``CameraName`` enum of the format.
CAMERAS = {"FRONT": 1, "FRONT_LEFT": 2, "FRONT_RIGHT": 3, "SIDE_LEFT": 4, "SIDE_RIGHT": 5}
LASER_TOP = 1
DEPTHS = ("lidar", "projection")
_COMPONENTS = ("camera_image", "camera_calibration", "lidar", "lidar_calibration", "lidar_pose",
               "vehicle_pose", "lidar_camera_projection")
_CI, _CC = "[CameraImageComponent]", "[CameraCalibrationComponent]"
_LC, _LD = "[LiDARCalibrationComponent]", "[LiDARComponent]"
_LP, _VP = "[LiDARPoseComponent]", "[VehiclePoseComponent]"
_PJ = "[LiDARCameraProjectionComponent]"
_INTRINSIC = ("f_u", "f_v", "c_u", "c_v", "k1", "k2", "p1", "p2", "k3")
#: OpenCV camera axes in Waymo's camera frame: an OpenCV point (x, y, z) is (z, -x, -y) there.
WAYMO_CAM_T_OPENCV = Pose.from_rt(
    np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]]), [0.0, 0.0, 0.0])


# ------------------------------------------------------------------------------ geometry


def _rpy_matrix(roll: NDArray[np.float64], pitch: NDArray[np.float64],
                yaw: NDArray[np.float64]) -> NDArray[np.float64]:
    """(N, 3, 3) ``Rz(yaw)·Ry(pitch)·Rx(roll)`` (the format's 3-2-1 Euler angles, radians)."""
    cr, sr, cp, sp, cy, sy = (np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch),
                              np.cos(yaw), np.sin(yaw))
    return np.stack([
        np.stack([cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr], -1),
        np.stack([sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr], -1),
        np.stack([-sp, cp * sr, cp * cr], -1),
    ], -2)


def range_image_points(
    range_image: NDArray[np.float32],
    extrinsic: NDArray[np.float64],
    inclinations: NDArray[np.float64],
) -> tuple[NDArray[np.float64], NDArray[np.int64], NDArray[np.int64]]:
    """Points of a range image in the vehicle frame, by the format's definition.

    ``range_image`` ``(H, W, C)`` (channel 0 range, metres; ``≤ 0`` = no return),
    ``extrinsic`` ``(4, 4)`` vehicle ← LiDAR, ``inclinations`` ``(H,)`` radians in the
    calibration's ascending order (row 0 of the image is the highest beam, the last value).
    Returns ``(points (N, 3) metres, rows (N,), cols (N,))`` of the returns.

    Column ``c`` of ``W`` looks at azimuth ``((W - c - 0.5)/W·2 - 1)·π`` (column 0 just left
    of straight back, azimuth decreasing to the right); of 4 columns, column 1 looks 45° left:

    >>> ri = np.full((2, 4, 1), -1.0, dtype=np.float32); ri[1, 1, 0] = 10.0
    >>> p, r, c = range_image_points(ri, np.eye(4), np.radians([0.0, 5.0]))
    >>> p.round(3).tolist(), r.tolist(), c.tolist()
    ([[7.071, 7.071, 0.0]], [1], [1])
    """
    w = range_image.shape[1]
    incl = np.asarray(inclinations, dtype=np.float64)[::-1]
    az_corr = math.atan2(extrinsic[1, 0], extrinsic[0, 0])
    ratios = (w - np.arange(w, dtype=np.float64) - 0.5) / w
    azimuth = (ratios * 2.0 - 1.0) * math.pi - az_corr
    rows, cols = np.nonzero(range_image[..., 0] > 0)
    rng = range_image[rows, cols, 0].astype(np.float64)
    ce = np.cos(incl[rows])
    pts = np.stack([np.cos(azimuth[cols]) * ce * rng, np.sin(azimuth[cols]) * ce * rng,
                    np.sin(incl[rows]) * rng], axis=1)
    return pts @ extrinsic[:3, :3].T + extrinsic[:3, 3], rows.astype(np.int64), cols


def uniform_inclinations(lo: float, hi: float, height: int) -> NDArray[np.float64]:
    """The devkit's ``compute_inclination``: ``lo + (i + 0.5)/H·(hi - lo)``, ascending."""
    return lo + (np.arange(height, dtype=np.float64) + 0.5) / height * (hi - lo)


# ------------------------------------------------------------------------------- reading


@functools.lru_cache(maxsize=64)
def _schema_names(path: str) -> tuple[str, ...]:
    return tuple(pq.read_schema(path).names)


def _table(path: Path, columns: Sequence[str], filters: Sequence[tuple[str, str, Any]],
           frame: str | None) -> pa.Table:
    """Rows of a component file, the named columns only; errors name file, frame, column."""
    if not path.is_file():
        raise MissingFileError(f"{where(path, frame)}: component file is missing; expected "
                               "<split>/<component>/<segment>.parquet as Waymo v2 ships")
    try:
        names = _schema_names(str(path))
    except (pa.ArrowException, OSError) as e:
        raise CorruptFileError(f"{where(path, frame)}: not a Parquet file ({e})") from None
    missing = [c for c in columns if c not in names]
    if missing:
        raise CorruptFileError(f"{where(path, frame, missing[0])}: column is missing; this "
                               "component should have it (Waymo v2 column names)")
    try:
        return pq.read_table(path, columns=list(columns), filters=list(filters) or None)
    except (pa.ArrowException, OSError, ValueError) as e:
        raise CorruptFileError(f"{where(path, frame)}: cannot be read ({e})") from None


def _one(t: pa.Table, path: Path, frame: str | None, what: str) -> dict[str, Any]:
    if t.num_rows != 1:
        raise CalibrationError(f"{where(path, frame)}: {t.num_rows} rows for {what}, expected "
                               "exactly one")
    return {k: v[0] for k, v in t.to_pydict().items()}


def _pose16(value: Any, path: Path, frame: str | None, field: str) -> Pose:
    m = np.asarray(value if value is not None else [], dtype=np.float64)
    if m.shape != (16,) or not np.isfinite(m).all():
        raise CalibrationError(f"{where(path, frame, field)}: transform {m.tolist()[:16]} is not "
                               "16 finite numbers (a row-major 4x4)")
    try:
        return Pose(m.reshape(4, 4))
    except PoseError as e:
        raise PoseError(f"{where(path, frame, field)}: {e}") from None


def _image_array(t: pa.Table, i: int, key: str, path: Path, frame: str,
                 dtype: Any = np.float32) -> NDArray[Any]:
    """Row ``i``'s range-image-like column pair ``<key>.values`` / ``<key>.shape`` as an
    array of that shape (through Arrow's buffers, not Python lists)."""
    values, shape = t.column(f"{key}.values")[i], t.column(f"{key}.shape")[i]
    if not values.is_valid or not shape.is_valid:
        raise CorruptFileError(f"{where(path, frame, key)}: range image is empty")
    arr = values.values.to_numpy(zero_copy_only=False).astype(dtype, copy=False)
    dims = [int(s) for s in shape.as_py()]
    if len(dims) != 3 or arr.size != int(np.prod(dims)):
        raise CorruptFileError(f"{where(path, frame, key)}: {arr.size} values for shape "
                               f"{dims}; expected their product")
    return arr.reshape(dims)


def _decode_jpeg(data: bytes | None, path: Path, frame: str) -> EncodedImage:
    """The camera image's bytes as shipped and their RGB decode (the project's one decoder,
    :mod:`dstdata.imagefile`), so the ``source`` image codec can keep Waymo's JPEG."""
    field = f"{_CI}.image"
    if not data:
        raise CorruptFileError(f"{where(path, frame, field)}: no image bytes")
    kind = imagefile.sniff(data)
    if kind == "jpeg" and b"\xff\xd9" not in data[-4096:]:
        raise CorruptFileError(f"{where(path, frame, field)}: JPEG is truncated (no "
                               "end-of-image marker); expected a whole image")
    try:
        rgb = imagefile.decode(data)
    except ValueError:
        raise CorruptFileError(f"{where(path, frame, field)}: cannot be decoded as an "
                               "image") from None
    return EncodedImage(bytes(data), kind or "other", rgb)


class WaymoSource:
    """The Waymo Open Dataset v2 adapter (module docstring).  Options: ``camera`` (a
    ``CameraName``: FRONT, FRONT_LEFT, FRONT_RIGHT, SIDE_LEFT, SIDE_RIGHT or its number;
    default FRONT), ``split`` (a split folder's name) or ``split_file`` (one segment name per
    line), ``depth`` (``lidar`` | ``projection``), ``lidar_compensation`` (``ego``, the
    default: the TOP laser's per-pixel poses; ``none``: every point at the frame's pose)."""

    name: ClassVar[str] = "waymo"

    def __init__(self, root: Path, options: SourceOptions) -> None:
        self.root = Path(root)
        self.options = options
        self.camera = self._camera_name(options.camera)
        self.camera_id = CAMERAS[self.camera]
        self.depth = options.depth or "lidar"
        if self.depth not in DEPTHS:
            raise UsageError(f"depth={options.depth!r}: Waymo depth is one of {DEPTHS}")
        if options.lidar_compensation not in (None, "ego", "none"):
            raise UsageError(f"lidar_compensation={options.lidar_compensation!r}: expected "
                             "ego or none")
        self.compensate = options.lidar_compensation != "none"
        if options.split is not None and options.split_file is not None:
            raise UsageError("give a Waymo --split or a --split-file, not both")

    @staticmethod
    def _camera_name(camera: str | None) -> str:
        if camera is None:
            return "FRONT"
        text = str(camera).strip().upper()
        by_id = {str(v): k for k, v in CAMERAS.items()}
        if text in CAMERAS:
            return text
        if text in by_id:
            return by_id[text]
        raise UsageError(f"camera {camera!r}: Waymo cameras are {list(CAMERAS)} (or 1-5)")

    @property
    def arrays(self) -> tuple[str, ...]:
        return ("depth", "image")

    def domain_attrs(self) -> dict[str, Any]:
        return {"dataset": self.name, "camera": self.camera, "depth_source": self.depth,
                "depth_cap_m": None}

    # -- planning --------------------------------------------------------------------
    def _splits(self) -> list[tuple[Path, str]]:
        if not self.root.is_dir():
            raise MissingFileError(f"{self.root}: dataset root is missing; expected a Waymo v2 "
                                   "split folder (holding camera_image/ …) or a folder of them")
        if (self.root / "camera_image").is_dir():
            found = [(self.root, self.root.name)]
        else:
            found = sorted((p, p.name) for p in self.root.iterdir()
                           if (p / "camera_image").is_dir())
        if not found:
            raise MissingFileError(f"{self.root}: no camera_image/ folder here or in a split "
                                   "folder; expected Waymo v2 components (camera_image/, lidar/ …)")
        if self.options.split is not None:
            found = [(p, s) for p, s in found if s == self.options.split]
            if not found:
                raise UsageError(f"split {self.options.split!r} is not a folder of {self.root}")
        return found

    def _segments_wanted(self) -> set[str] | None:
        path = self.options.split_file
        if path is None:
            return None
        lines = [ln.split("#")[0].strip() for ln in Path(path).read_text().splitlines()]
        names = {ln.removesuffix(".parquet") for ln in lines if ln}
        if not names:
            raise UsageError(f"{path}: the split file names no segment")
        return names

    def plan(self) -> list[FrameRef]:
        wanted = self._segments_wanted()
        refs: list[FrameRef] = []
        seen: set[str] = set()
        for split_dir, split in self._splits():
            for path in sorted((split_dir / "camera_image").glob("*.parquet")):
                seg = path.stem
                if wanted is not None and seg not in wanted:
                    continue
                seen.add(seg)
                refs += self._plan_segment(split_dir, split, seg)
        if wanted is not None and wanted - seen:
            raise UsageError(f"{self.options.split_file}: segments {sorted(wanted - seen)} are "
                             "not in the dataset")
        refs.sort(key=lambda r: (r.sequence, r.camera, r.timestamp_us))
        return refs

    def _plan_segment(self, split_dir: Path, split: str, seg: str) -> list[FrameRef]:
        rel = split_dir.relative_to(self.root)
        cal_path = split_dir / "camera_calibration" / f"{seg}.parquet"
        cal = _table(cal_path, ["key.camera_name", f"{_CC}.width", f"{_CC}.height"],
                     [("key.camera_name", "=", self.camera_id)], None)
        if cal.num_rows == 0:
            return []  # this segment has no such camera
        row = _one(cal, cal_path, None, f"camera {self.camera}")
        w, h = row[f"{_CC}.width"], row[f"{_CC}.height"]
        if not (isinstance(w, int) and isinstance(h, int) and w > 0 and h > 0):
            raise CorruptFileError(f"{where(cal_path, None, _CC + '.width')}: image size "
                                   f"{w}x{h}, expected positive integers")
        img_path = split_dir / "camera_image" / f"{seg}.parquet"
        t = _table(img_path, ["key.frame_timestamp_micros", "key.camera_name",
                              f"{_CI}.pose_timestamp"],
                   [("key.camera_name", "=", self.camera_id)], None)
        files = tuple(str(rel / c / f"{seg}.parquet") for c in _COMPONENTS
                      if c != "lidar_camera_projection" or self.depth == "projection")
        refs = []
        for key, ts in zip(t.column("key.frame_timestamp_micros").to_pylist(),
                           t.column(f"{_CI}.pose_timestamp").to_pylist(), strict=True):
            if ts is None or not math.isfinite(ts):
                raise CorruptFileError(f"{where(img_path, f'{self.name}/{seg}/{key}', _CI)}"
                                       f".pose_timestamp: {ts!r}, expected seconds")
            refs.append(FrameRef(sequence=seg, frame_key=str(key), camera=self.camera,
                                 timestamp_us=round(ts * 1e6), width=w, height=h, split=split,
                                 files=files, payload={"dir": str(rel), "segment": seg,
                                                       "frame_us": int(key)}))
        return refs

    # -- loading ---------------------------------------------------------------------
    def _path(self, ref: FrameRef, component: str) -> Path:
        return self.root / ref.payload["dir"] / component / f"{ref.payload['segment']}.parquet"

    def _frame_filter(self, ref: FrameRef) -> list[tuple[str, str, Any]]:
        return [("key.frame_timestamp_micros", "=", int(ref.payload["frame_us"]))]

    def calibration(self, ref: FrameRef) -> tuple[Intrinsics, Pose]:
        """The camera's intrinsics (store conventions) and ``vehicle_T_camera`` (OpenCV)."""
        name = f"{self.name}/{ref.name}"
        path = self._path(ref, "camera_calibration")
        cols = [f"{_CC}.intrinsic.{n}" for n in _INTRINSIC]
        t = _table(path, [*cols, f"{_CC}.extrinsic.transform", f"{_CC}.width", f"{_CC}.height"],
                   [("key.camera_name", "=", self.camera_id)], name)
        row = _one(t, path, name, f"camera {self.camera}")
        values = {n: row[f"{_CC}.intrinsic.{n}"] for n in _INTRINSIC}
        bad = [n for n, v in values.items() if v is None or not math.isfinite(v)]
        if bad:
            raise CalibrationError(f"{where(path, name, f'{_CC}.intrinsic.{bad[0]}')}: "
                                   f"{values[bad[0]]!r}, expected a finite number")
        dist = Distortion("radtan", tuple(values[n] for n in ("k1", "k2", "p1", "p2", "k3")))
        k = Intrinsics(values["f_u"], values["f_v"], values["c_u"] - 0.5, values["c_v"] - 0.5,
                       row[f"{_CC}.width"], row[f"{_CC}.height"], dist)
        ext = _pose16(row[f"{_CC}.extrinsic.transform"], path, name, f"{_CC}.extrinsic")
        return k, ext @ WAYMO_CAM_T_OPENCV

    def world_points(self, ref: FrameRef) -> tuple[NDArray[np.float64], list[dict[str, Any]]]:
        """Every laser's first-return points of the frame in the world frame (N, 3) metres,
        and per laser its ``laser_name``, ``rows``, ``cols`` (range image pixels) and count."""
        name = f"{self.name}/{ref.name}"
        lidar_path = self._path(ref, "lidar")
        cal_path = self._path(ref, "lidar_calibration")
        t = _table(lidar_path, ["key.laser_name", f"{_LD}.range_image_return1.values",
                                f"{_LD}.range_image_return1.shape"], self._frame_filter(ref),
                   name)
        cal = _table(cal_path, ["key.laser_name", f"{_LC}.extrinsic.transform",
                                f"{_LC}.beam_inclination.min", f"{_LC}.beam_inclination.max",
                                f"{_LC}.beam_inclination.values"], [], name)
        cals = {r["key.laser_name"]: r for r in cal.to_pylist()}
        vp_path = self._path(ref, "vehicle_pose")
        vp = _one(_table(vp_path, [f"{_VP}.world_from_vehicle.transform"],
                         self._frame_filter(ref), name), vp_path, name, "the frame")
        world_T_vehicle = _pose16(vp[f"{_VP}.world_from_vehicle.transform"], vp_path, name,
                                  f"{_VP}.world_from_vehicle")
        out, info = [], []
        lasers = t.column("key.laser_name").to_pylist()
        for i in sorted(range(t.num_rows), key=lambda j: lasers[j]):
            laser = int(lasers[i])
            if laser not in cals:
                raise CalibrationError(f"{where(cal_path, name, 'key.laser_name')}: no record for "
                                       f"laser {laser}")
            c = cals[laser]
            ext = _pose16(c[f"{_LC}.extrinsic.transform"], cal_path, name,
                          f"{_LC}.extrinsic").matrix
            ri = _image_array(t, i, f"{_LD}.range_image_return1", lidar_path, name)
            incl = c[f"{_LC}.beam_inclination.values"]
            if incl:
                incl = np.asarray(incl, dtype=np.float64)
            else:
                lo, hi = c[f"{_LC}.beam_inclination.min"], c[f"{_LC}.beam_inclination.max"]
                incl = uniform_inclinations(float(lo), float(hi), ri.shape[0])
            if incl.shape != (ri.shape[0],) or not np.isfinite(incl).all():
                raise CalibrationError(f"{where(cal_path, name, f'{_LC}.beam_inclination')}: "
                                       f"{incl.size} inclinations for a range image of "
                                       f"{ri.shape[0]} rows")
            pts, rows, cols = range_image_points(ri, ext, incl)
            if laser == LASER_TOP and self.compensate:
                pts = self._per_pixel_world(ref, pts, rows, cols, ri.shape[:2], name)
            else:
                pts = world_T_vehicle.apply(pts)
            out.append(pts)
            info.append({"laser_name": laser, "rows": rows, "cols": cols, "count": len(pts)})
        return (np.concatenate(out) if out else np.zeros((0, 3))), info

    def _per_pixel_world(self, ref: FrameRef, pts: NDArray[np.float64], rows: NDArray[np.int64],
                         cols: NDArray[np.int64], shape: tuple[int, int], name: str
                         ) -> NDArray[np.float64]:
        path = self._path(ref, "lidar_pose")
        t = _table(path, ["key.laser_name", f"{_LP}.range_image_return1.values",
                          f"{_LP}.range_image_return1.shape"],
                   [*self._frame_filter(ref), ("key.laser_name", "=", LASER_TOP)], name)
        if t.num_rows != 1:
            raise CalibrationError(f"{where(path, name)}: {t.num_rows} rows for the TOP laser, "
                                   "expected exactly one")
        pose = _image_array(t, 0, f"{_LP}.range_image_return1", path, name, dtype=np.float64)
        if pose.shape != (*shape, 6):
            raise CorruptFileError(f"{where(path, name, _LP)}: pose image {pose.shape}, expected "
                                   f"{(*shape, 6)} (the range image's)")
        p = pose[rows, cols]
        rot = _rpy_matrix(p[:, 0], p[:, 1], p[:, 2])
        return np.einsum("nij,nj->ni", rot, pts) + p[:, 3:]

    def load(self, ref: FrameRef) -> Frame:
        name = f"{self.name}/{ref.name}"
        img_path = self._path(ref, "camera_image")
        t = _table(img_path, [f"{_CI}.image", f"{_CI}.pose.transform"],
                   [*self._frame_filter(ref), ("key.camera_name", "=", self.camera_id)], name)
        row = _one(t, img_path, name, f"camera {self.camera}")
        k, vehicle_T_camera = self.calibration(ref)
        encoded = _decode_jpeg(row[f"{_CI}.image"], img_path, name)
        image = encoded.decoded
        if (image.shape[1], image.shape[0]) != (k.width, k.height):
            raise CorruptFileError(f"{where(img_path, name, _CI + '.image')}: image is "
                                   f"{image.shape[1]}x{image.shape[0]}, expected "
                                   f"{k.width}x{k.height} from camera_calibration")
        world_T_vehicle = _pose16(row[f"{_CI}.pose.transform"], img_path, name, f"{_CI}.pose")
        world_T_camera = world_T_vehicle @ vehicle_T_camera
        depth = self._depth(ref, k, world_T_camera, name)
        return Frame(
            image=image, intrinsics=k, dataset=self.name, sequence=ref.sequence,
            frame_key=ref.frame_key, camera=self.camera, timestamp_us=ref.timestamp_us,
            depth=depth, depth_kind="lidar", world_T_camera=world_T_camera,
            camera_height_m=float(vehicle_T_camera.translation[2]), split=ref.split,
            source_files=ref.files, image_file=encoded,
        )

    def _depth(self, ref: FrameRef, k: Intrinsics, world_T_camera: Pose,
               name: str) -> NDArray[np.float32]:
        try:
            world, info = self.world_points(ref)
        except DstDataError:
            raise
        cam = world_T_camera.inverse().apply(world)
        if self.depth == "lidar":
            return rasterize_depth(cam, k)
        col, row = self.projection_pixels(ref, info, name)
        seen = (col >= 0) & (cam[:, 2] > 0)
        return zbuffer(col[seen], row[seen], cam[seen, 2], k.width, k.height)

    def projection_pixels(self, ref: FrameRef, info: list[dict[str, Any]], name: str
                          ) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
        """Waymo's own pixel of each point of :meth:`world_points` in this camera (-1 where
        neither of its two projections is this camera), from ``lidar_camera_projection``
        (return 1); the integers put 0 at the first pixel's left edge, i.e. they are the
        store's pixel indices ``floor(u + 0.5)``."""
        path = self._path(ref, "lidar_camera_projection")
        t = _table(path, ["key.laser_name", f"{_PJ}.range_image_return1.values",
                          f"{_PJ}.range_image_return1.shape"], self._frame_filter(ref), name)
        by_laser = {int(v): i for i, v in enumerate(t.column("key.laser_name").to_pylist())}
        cols, rows = [], []
        for part in info:
            n = part["count"]
            c_out, r_out = np.full(n, -1, dtype=np.int64), np.full(n, -1, dtype=np.int64)
            i = by_laser.get(part["laser_name"])
            if i is not None:
                proj = _image_array(t, i, f"{_PJ}.range_image_return1", path, name,
                                    dtype=np.float64)
                p = proj[part["rows"], part["cols"]]
                for slot in (1, 0):  # the first projection wins where both name this camera
                    hit = np.round(p[:, 3 * slot]).astype(np.int64) == self.camera_id
                    c_out[hit] = np.round(p[hit, 3 * slot + 1]).astype(np.int64)
                    r_out[hit] = np.round(p[hit, 3 * slot + 2]).astype(np.int64)
            cols.append(c_out)
            rows.append(r_out)
        if not cols:
            return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
        return np.concatenate(cols), np.concatenate(rows)
