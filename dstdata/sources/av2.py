"""Argoverse 2 Sensor Dataset logs → native domain: one camera's images with LiDAR depth
projected as the av2 devkit projects it (ego motion between sweep and image included).

``root`` is the sensor dataset root holding ``train/``, ``val/``, ``test/`` folders of logs, or
one such folder (the devkit's ``AV2SensorDataloader(data_dir)``), or a single log.  A log is a
folder ``<log_id>/`` with::

    calibration/intrinsics.feather            sensor_name, fx_px, fy_px, cx_px, cy_px,
                                              k1, k2, k3, height_px, width_px
    calibration/egovehicle_SE3_sensor.feather sensor_name, qw, qx, qy, qz, tx_m, ty_m, tz_m
    city_SE3_egovehicle.feather               timestamp_ns, qw, qx, qy, qz, tx_m, ty_m, tz_m
    sensors/cameras/<camera>/<timestamp_ns>.jpg
    sensors/lidar/<timestamp_ns>.feather      x, y, z (egovehicle frame), intensity, …

Frames (one per image of the chosen camera, default ``ring_front_center``; any camera of
``intrinsics.feather`` works):

* ``sequence`` = the log id, ``frame_key`` = the image's nanosecond timestamp (its file stem),
  ``timestamp_us`` = that // 1000; ``split`` = the split folder (or the ``split_file`` stem).
* Intrinsics: the camera's ``intrinsics.feather`` row, **pinhole**.  The table also lists
  ``k1 k2 k3``, but the released images are already undistorted (the user guide: "All camera
  imagery is provided in an undistorted format"; av2-api#219, #226) and the devkit's
  ``PinholeCamera`` reads only ``fx_px fy_px cx_px cy_px width_px height_px``; the reader
  records the coefficients (domain attrs ``lens_k1_k2_k3`` per log) and applies none.
* Depth (``depth_kind "lidar"``): the sweep nearest in time to the image (the devkit's
  ``SynchronizationDB.get_closest_lidar_timestamp``: smallest ``|Δt|``, none beyond
  :data:`MAX_LIDAR_GAP_NS` = 51 ms) projected as ``project_ego_to_img_motion_compensated``:
  ego at the sweep's time → city (``city_SE3_egovehicle`` at the sweep's timestamp) → ego at
  the image's time (its timestamp's row, inverted) → camera (``egovehicle_SE3_sensor``
  inverted) → K, keeping the devkit's frustum test ``0 ≤ u < W−1``, ``0 ≤ v < H−1``, ``z > 0``;
  then :func:`dstdata.lidar.rasterize_depth` (nearest pixel centre, closest point wins — the
  devkit's own depth map rounds with ``np.round`` and lets the last point win).
* Poses are looked up by **exact** timestamp, as the devkit does (``get_city_SE3_ego`` selects
  ``timestamp_ns == t``): the table holds one row per sensor timestamp, the nine cameras' a
  few ns apart, so a nearest-row lookup could pick another camera's row; a missing timestamp
  is an error naming the nearest row, never an interpolation.
* ``world_T_camera`` = ``city_SE3_egovehicle(t_image) · egovehicle_SE3_sensor(camera)``.
  ``camera_height_m`` is left empty: the egovehicle origin is the rear-axle centre, above the
  ground by an amount the AV2 docs do not give (≈ 0.33 m for Argoverse 1, argoverse-api#286).

Errors: a missing or unreadable table, or a camera absent from ``intrinsics.feather``, stops
the plan; per-frame damage raises from :meth:`Av2Source.load`: a non-finite or malformed
calibration or pose value, a missing pose row (:class:`CalibrationError`), a non-unit
quaternion (:class:`PoseError`), bad intrinsics (:class:`IntrinsicsError`), a missing file
(:class:`MissingFileError`), an unreadable sweep or image, or an image not ``width × height``
(:class:`CorruptFileError`).  Each names the file, the frame (``av2/<log_id>/<ns>``) and the
field.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, ClassVar, NamedTuple

import numpy as np
import pyarrow as pa
import pyarrow.feather as feather
from numpy.typing import ArrayLike, NDArray

from dstdata.camera import project
from dstdata.errors import (
    CalibrationError,
    CorruptFileError,
    IntrinsicsError,
    MissingFileError,
    PoseError,
    UsageError,
)
from dstdata.lidar import points_to_camera, rasterize_depth
from dstdata.sources._common import read_image, resolve_inside, where
from dstdata.sources.base import FrameRef, SourceOptions
from dstdata.types import Frame, Intrinsics, Pose

__all__ = [
    "DEFAULT_CAMERA",
    "MAX_LIDAR_GAP_NS",
    "SPLITS",
    "Av2Source",
    "LidarProjection",
    "project_sweep",
    "read_table",
]

log = logging.getLogger(__name__)

DEFAULT_CAMERA = "ring_front_center"
#: The split folders of the sensor dataset.
SPLITS = ("train", "val", "test")
#: The devkit's ``SynchronizationDB.MAX_LIDAR_ANYCAM_TIMESTAMP_DIFF``: half of a 10 Hz sweep
#: interval plus 2 ms (51 ms, in ns); an image with no sweep this close gets no depth.
MAX_LIDAR_GAP_NS = 51_000_000
_INTRINSIC_COLS = ("sensor_name", "fx_px", "fy_px", "cx_px", "cy_px", "k1", "k2", "k3",
                   "height_px", "width_px")
_POSE_COLS = ("qw", "qx", "qy", "qz", "tx_m", "ty_m", "tz_m")
_SENSOR_TABLE = "calibration/egovehicle_SE3_sensor.feather"
_INTRINSICS_TABLE = "calibration/intrinsics.feather"
_CITY_TABLE = "city_SE3_egovehicle.feather"


class LidarProjection(NamedTuple):
    """Sweep points kept by the devkit's frustum test: ``uv`` ``(N, 2)`` px, ``depth`` ``(N,)``
    camera z (m), ``points`` ``(N, 3)`` camera-frame points (m)."""

    uv: NDArray[np.float64]
    depth: NDArray[np.float64]
    points: NDArray[np.float64]


def project_sweep(points_ego: ArrayLike, camera_T_ego_lidar: Pose,
                  k: Intrinsics) -> LidarProjection:
    """The devkit's ``project_ego_to_img_motion_compensated`` on ``(N, ≥3)`` egovehicle-frame
    points at the sweep's time, with ``camera_T_ego_lidar`` = ``camera ← ego(t_img) ← city ←
    ego(t_sweep)``: keep ``0 ≤ u < W−1``, ``0 ≤ v < H−1``, ``z > 0``, in input order."""
    p = points_to_camera(points_ego, camera_T_ego_lidar)
    uv, z = project(k, p)
    with np.errstate(invalid="ignore"):
        keep = ((uv[:, 0] >= 0) & (uv[:, 0] < k.width - 1) & (uv[:, 1] >= 0)
                & (uv[:, 1] < k.height - 1) & (z > 0))
    return LidarProjection(uv[keep], z[keep], p[keep])


def read_table(path: Path, columns: Sequence[str], *, frame: str | None = None,
               what: str = "table") -> dict[str, NDArray[Any]]:
    """The named columns of a Feather file as numpy arrays (strings as object arrays)."""
    if not path.is_file():
        raise MissingFileError(f"{where(path, frame, what)}: file is missing; an Argoverse 2 log "
                               f"holds {_INTRINSICS_TABLE}, {_SENSOR_TABLE}, {_CITY_TABLE} and "
                               "sensors/")
    try:
        table = feather.read_table(str(path))
    except (pa.ArrowException, OSError) as e:
        raise CorruptFileError(f"{where(path, frame, what)}: cannot be read as Feather ({e}); "
                               "expected an Arrow IPC file") from None
    missing = [c for c in columns if c not in table.column_names]
    if missing:
        raise CalibrationError(f"{where(path, frame, what)}: columns {missing} are missing (it "
                               f"has {table.column_names}); expected {list(columns)}")
    return {c: table.column(c).to_numpy(zero_copy_only=False) for c in columns}


def _stamps(folder: Path, suffix: str) -> list[tuple[int, Path]]:
    """``(timestamp_ns, file)`` of the ``<ns><suffix>`` files of ``folder``, in time order."""
    out = []
    if folder.is_dir():
        for f in folder.iterdir():
            stem = f.name[: -len(suffix)] if f.name.endswith(suffix) else ""
            if stem.isdigit():
                out.append((int(stem), f))
            elif f.is_file():
                log.warning("%s: not named <timestamp_ns>%s; ignored", f, suffix)
    return sorted(out)


def _pose_row(values: Sequence[Any], table: Path, frame: str, fld: str) -> Pose:
    """``a_T_b`` of a ``qw qx qy qz tx_m ty_m tz_m`` row (quaternion ``w, x, y, z``)."""
    try:
        v = [float(x) for x in values]
    except (TypeError, ValueError):
        raise CalibrationError(f"{where(table, frame, fld)}: {list(values)!r}, expected 7 "
                               "numbers qw qx qy qz tx_m ty_m tz_m") from None
    if not all(math.isfinite(x) for x in v):
        raise CalibrationError(f"{where(table, frame, fld)}: {v!r} holds NaN/inf; expected a "
                               "unit quaternion and metres")
    try:
        return Pose.from_quat_wxyz(v[:4], v[4:])
    except PoseError as e:
        raise PoseError(f"{where(table, frame, fld + '.qw..qz')}: {e}") from None


class _LogIndex(NamedTuple):
    """What planning reads from one log's tables."""

    intrinsics: dict[str, dict[str, Any]]
    sensors: dict[str, list[float]]
    poses: dict[int, list[float]]
    pose_times: NDArray[np.int64]


class Av2Source:
    """The Argoverse 2 Sensor adapter (see the module docstring).  Options: ``camera`` (a
    camera of ``intrinsics.feather``, default ``ring_front_center``), ``split`` (a split folder:
    ``train``/``val``/``test``) or ``split_file`` (one log id per line, ``#`` comments)."""

    name: ClassVar[str] = "av2"

    def __init__(self, root: Path, options: SourceOptions) -> None:
        self.root = Path(root)
        self.options = options
        self.camera = options.camera or DEFAULT_CAMERA
        if options.split is not None and options.split_file is not None:
            raise UsageError("give an Argoverse 2 --split or a --split-file, not both")
        if options.split is not None and options.split not in SPLITS:
            raise UsageError(f"unknown Argoverse 2 split {options.split!r}; expected one of "
                             f"{list(SPLITS)} (a folder of the sensor dataset) or a --split-file "
                             "of log ids")
        if options.depth not in (None, "lidar"):
            raise UsageError(f"depth={options.depth!r}: Argoverse 2 has only 'lidar' depth")

    @property
    def arrays(self) -> tuple[str, ...]:
        return ("depth", "image")

    def domain_attrs(self) -> dict[str, Any]:
        lens = {}
        for _split, d in self._logs():
            intr = self._read_intrinsics(d)
            row = intr.get(self.camera)
            if row is not None:
                lens[d.name] = [float(row[c]) for c in ("k1", "k2", "k3")]
        return {"dataset": self.name, "camera": self.camera, "depth_cap_m": None,
                "depth_source": "sensors/lidar (egovehicle frame, both VLP-32C)",
                "lidar_pairing_max_gap_ns": MAX_LIDAR_GAP_NS,
                "lens_model": "pinhole: released images are undistorted; k1 k2 k3 not applied",
                "lens_k1_k2_k3": lens}

    # -- finding logs ------------------------------------------------------------------------

    @staticmethod
    def _is_log(d: Path) -> bool:
        return d.is_dir() and ((d / "sensors").is_dir() or (d / "calibration").is_dir())

    def _logs(self) -> list[tuple[str, Path]]:
        """``(split label, log folder)`` of the selected logs, in log id order."""
        root = self.root
        if not root.is_dir():
            raise MissingFileError(f"{root}: dataset root is missing; expected the Argoverse 2 "
                                   "sensor folder (train/, val/, test/) or a folder of logs")
        opts = self.options
        if self._is_log(root):
            found = [("", root)]
        elif any((root / s).is_dir() for s in SPLITS):
            splits = [opts.split] if opts.split else [s for s in SPLITS if (root / s).is_dir()]
            if not (root / splits[0]).is_dir():
                raise UsageError(f"{root}: no split folder {splits[0]!r}; it has "
                                 f"{[s for s in SPLITS if (root / s).is_dir()]}")
            found = [(s, d) for s in splits for d in sorted((root / s).iterdir())
                     if self._is_log(d)]
        else:
            if opts.split:
                raise UsageError(f"{root}: --split {opts.split} needs the sensor dataset root "
                                 "(holding train/, val/, test/); this folder holds logs")
            found = [("", d) for d in sorted(root.iterdir()) if self._is_log(d)]
        if not found:
            raise MissingFileError(f"{root}: no Argoverse 2 log folders (<log_id>/ with "
                                   "sensors/ and calibration/)")
        if opts.split_file is not None:
            path = Path(opts.split_file)
            if not path.is_file():
                raise MissingFileError(f"{where(path, field='split_file')}: split file is missing")
            ids = {ln.split("#")[0].strip() for ln in path.read_text().splitlines()} - {""}
            if not ids:
                raise UsageError(f"{where(path, field='split_file')}: no log ids; expected one "
                                 "log id per line")
            found = [(path.stem, d) for _s, d in found if d.name in ids]
        return sorted(found, key=lambda f: (f[1].name, f[0]))  # frames in (log id, time) order

    # -- planning ----------------------------------------------------------------------------

    def _read_intrinsics(self, d: Path) -> dict[str, dict[str, Any]]:
        t = read_table(d / _INTRINSICS_TABLE, _INTRINSIC_COLS, what="intrinsics")
        names = [str(n) for n in t["sensor_name"]]
        return {n: {c: t[c][i].item() if hasattr(t[c][i], "item") else t[c][i]
                    for c in _INTRINSIC_COLS[1:]} for i, n in enumerate(names)}

    def _index(self, d: Path) -> _LogIndex:
        intr = self._read_intrinsics(d)
        st = read_table(d / _SENSOR_TABLE, ("sensor_name", *_POSE_COLS), what="egovehicle_SE3")
        sensors = {str(n): [float(st[c][i]) for c in _POSE_COLS]
                   for i, n in enumerate(st["sensor_name"])}
        pt = read_table(d / _CITY_TABLE, ("timestamp_ns", *_POSE_COLS), what="city_SE3")
        times = np.asarray(pt["timestamp_ns"], dtype=np.int64)
        poses = {int(ts): [float(pt[c][i]) for c in _POSE_COLS] for i, ts in enumerate(times)}
        return _LogIndex(intr, sensors, poses, np.unique(times))

    def plan(self) -> list[FrameRef]:
        """Every image of the camera in the selected logs, in (log, time) order; reads the
        Feather tables and lists the files, decodes no image or sweep."""
        refs: list[FrameRef] = []
        for split, d in self._logs():
            idx = self._index(d)
            if self.camera not in idx.intrinsics:
                raise UsageError(f"camera {self.camera!r} is not in {d / _INTRINSICS_TABLE}; "
                                 f"expected one of {sorted(idx.intrinsics)}")
            row = idx.intrinsics[self.camera]
            w, h = row["width_px"], row["height_px"]
            if not all(isinstance(v, int | np.integer) and v > 0 for v in (w, h)):
                at = where(d / _INTRINSICS_TABLE, field=f"{self.camera}.width_px/height_px")
                raise CalibrationError(f"{at}: {w!r}x{h!r}, expected the image size in pixels")
            sweeps = _stamps(d / "sensors" / "lidar", ".feather")
            lidar_t = np.array([t for t, _ in sweeps], dtype=np.int64)
            images = _stamps(d / "sensors" / "cameras" / self.camera, ".jpg")
            for ts, img in images:
                refs.append(self._ref(d, split, ts, img, idx, row, sweeps, lidar_t))
        log.info("Argoverse 2 %s: %d frames (%d with a sweep) in %d logs", self.camera,
                 len(refs), sum(r.payload["lidar_ns"] is not None for r in refs),
                 len({r.sequence for r in refs}))
        return refs

    def _ref(self, d: Path, split: str, ts: int, img: Path, idx: _LogIndex,
             intr: Mapping[str, Any], sweeps: list[tuple[int, Path]],
             lidar_t: NDArray[np.int64]) -> FrameRef:
        lidar_ns = None
        if len(lidar_t):
            i = int(np.argmin(np.abs(lidar_t - ts)))  # first of equals: the earlier
            if abs(int(lidar_t[i]) - ts) <= MAX_LIDAR_GAP_NS:
                lidar_ns = int(lidar_t[i])
        rel = d.relative_to(self.root) if d != self.root else Path(".")
        files = [(rel / "sensors" / "cameras" / self.camera / img.name).as_posix()]
        if lidar_ns is not None:
            files.append((rel / "sensors" / "lidar" / f"{lidar_ns}.feather").as_posix())
        payload = {
            "log": rel.as_posix(), "cam_ns": ts, "lidar_ns": lidar_ns,
            "intrinsics": dict(intr), "ego_cam": idx.sensors.get(self.camera),
            "city_cam": idx.poses.get(ts), "city_cam_near": _nearest(idx, ts),
            "city_lidar": None if lidar_ns is None else idx.poses.get(lidar_ns),
            "city_lidar_near": None if lidar_ns is None else _nearest(idx, lidar_ns),
        }
        return FrameRef(sequence=d.name, frame_key=str(ts), camera=self.camera,
                        timestamp_us=ts // 1000, width=int(intr["width_px"]),
                        height=int(intr["height_px"]), split=split, files=tuple(files),
                        payload=payload)

    # -- loading -----------------------------------------------------------------------------

    def _log_dir(self, ref: FrameRef, frame: str) -> Path:
        return resolve_inside(self.root, ref.payload["log"], frame=frame, field="log")

    def _intrinsics(self, ref: FrameRef, d: Path, frame: str) -> Intrinsics:
        row = ref.payload["intrinsics"]
        table = d / _INTRINSICS_TABLE
        vals = {}
        for c in ("fx_px", "fy_px", "cx_px", "cy_px"):
            v = row.get(c)
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                raise IntrinsicsError(f"{where(table, frame, f'{self.camera}.{c}')}: {v!r}, "
                                      "expected finite pixels")
            vals[c] = float(v)
        try:
            return Intrinsics(vals["fx_px"], vals["fy_px"], vals["cx_px"], vals["cy_px"],
                              ref.width, ref.height)
        except IntrinsicsError as e:
            raise IntrinsicsError(f"{where(table, frame, f'{self.camera}.fx_px..cy_px')}: "
                                  f"{e}") from None

    def _city_pose(self, ref: FrameRef, d: Path, frame: str, which: str) -> Pose:
        p = ref.payload
        ts = p["cam_ns"] if which == "cam" else p["lidar_ns"]
        table = d / _CITY_TABLE
        fld = f"city_SE3_egovehicle[timestamp_ns={ts}]"
        row = p[f"city_{which}"]
        if row is None:
            near = p[f"city_{which}_near"]
            hint = ("the table is empty" if near is None else
                    f"the nearest row is timestamp_ns={near} ({near - ts:+d} ns)")
            sensor = "image" if which == "cam" else "sweep"
            raise CalibrationError(
                f"{where(table, frame, fld)}: no pose row at the {sensor}'s timestamp ({hint}); "
                "the devkit looks poses up by exact timestamp, one row per sensor timestamp")
        return _pose_row(row, table, frame, fld)

    def _camera(self, ref: FrameRef, frame: str) -> tuple[Path, Intrinsics, Pose]:
        """``(log folder, K, city_T_camera)`` of a planned frame."""
        d = self._log_dir(ref, frame)
        k = self._intrinsics(ref, d, frame)
        ego = ref.payload["ego_cam"]
        if ego is None:
            raise CalibrationError(f"{where(d / _SENSOR_TABLE, frame, self.camera)}: no row for "
                                   f"{self.camera!r}; expected every camera's mounting")
        ego_T_cam = _pose_row(ego, d / _SENSOR_TABLE, frame, f"{self.camera}")
        return d, k, self._city_pose(ref, d, frame, "cam") @ ego_T_cam

    def project(self, ref: FrameRef) -> LidarProjection:
        """The sweep paired with ``ref`` projected into its image as the devkit's
        ``project_ego_to_img_motion_compensated`` does (see :func:`project_sweep`)."""
        frame = f"{self.name}/{ref.name}"
        if ref.payload["lidar_ns"] is None:
            raise UsageError(f"frame {frame} has no sweep within {MAX_LIDAR_GAP_NS} ns")
        d, k, city_T_cam = self._camera(ref, frame)
        return self._project(ref, frame, d, k, city_T_cam)

    def _project(self, ref: FrameRef, frame: str, d: Path, k: Intrinsics,
                 city_T_cam: Pose) -> LidarProjection:
        city_T_ego_l = self._city_pose(ref, d, frame, "lidar")
        path = resolve_inside(self.root, ref.files[1], frame=frame, field="sweep")
        t = read_table(path, ("x", "y", "z"), frame=frame, what="sweep")
        pts = np.stack([np.asarray(t[c], dtype=np.float64) for c in ("x", "y", "z")], axis=1)
        if not np.isfinite(pts).all():
            raise CorruptFileError(f"{where(path, frame, 'sweep.x/y/z')}: holds NaN/inf; "
                                   "expected metres")
        return project_sweep(pts, city_T_cam.inverse() @ city_T_ego_l, k)

    def load(self, ref: FrameRef) -> Frame:
        """Image, intrinsics, pose and LiDAR depth (when a sweep is near) of one frame."""
        frame = f"{self.name}/{ref.name}"
        d, k, city_T_cam = self._camera(ref, frame)
        path = resolve_inside(self.root, ref.files[0], frame=frame, field="image")
        image_file = read_image(path, frame=frame, size=(ref.width, ref.height))
        depth = None
        if ref.payload["lidar_ns"] is not None:
            proj = self._project(ref, frame, d, k, city_T_cam)
            depth = rasterize_depth(proj.points, k, min_depth_m=0.0)
        return Frame(
            image=image_file.decoded, intrinsics=k, dataset=self.name,
            sequence=ref.sequence, frame_key=ref.frame_key, camera=self.camera,
            timestamp_us=ref.timestamp_us, depth=depth,
            depth_kind="none" if depth is None else "lidar", world_T_camera=city_T_cam,
            camera_height_m=None, split=ref.split, source_files=ref.files,
            image_file=image_file,
        )


def _nearest(idx: _LogIndex, ts: int) -> int | None:
    """The pose timestamp nearest to ``ts`` when the table lacks ``ts`` (for the error)."""
    if ts in idx.poses or not len(idx.pose_times):
        return None
    return int(idx.pose_times[int(np.argmin(np.abs(idx.pose_times - ts)))])
