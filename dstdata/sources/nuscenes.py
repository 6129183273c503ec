"""nuScenes (devkit 1.2.0 schema) → native domain: one camera's keyframes with LiDAR depth,
its sweeps as temporal neighbours (with ``sweeps``: with depth from the nearest LiDAR sweep),
scene-based splits.

``root`` is the devkit's ``dataroot``: ``v1.0-*/`` table folders (JSON lists of records),
``samples/``, ``sweeps/``, ``maps/``.  The version folder is the only ``v1.0-*`` folder under
the root; with several, a named split picks one (``mini_*`` → ``v1.0-mini``, ``train``/``val``
→ ``v1.0-trainval``, ``test`` → ``v1.0-test``), otherwise the choice is a :class:`UsageError`.

Frames (one per ``sample_data`` of the chosen camera channel, default ``CAM_FRONT``):

* ``sequence`` = the scene name (``scene-0061``), ``frame_key`` = the ``sample_data`` token
  (the id every devkit call takes; the file name is in ``source_files``), ``timestamp_us`` as
  stored; frames are in (scene name, timestamp) order.  The scene of a ``sample_data`` is that
  of its ``sample_token``'s sample (sweeps name a sample too).
* Keyframes (``is_key_frame``) carry LiDAR depth (``depth_kind "lidar"``) from the
  ``LIDAR_TOP`` keyframe of the same sample, exactly as ``NuScenesExplorer.
  map_pointcloud_to_image`` computes it: LiDAR → ego at LiDAR time (calibrated_sensor) →
  global (the LiDAR sample_data's ego_pose) → ego at camera time (the camera sample_data's
  ego_pose) → camera (its calibrated_sensor), then the devkit's own filters: camera
  ``z > min_dist = 1.0 m`` (strict; the devkit's default, not ours) and the 1-pixel margin
  ``1 < u < W−1``, ``1 < v < H−1``.  Those points are rasterised by
  :func:`dstdata.lidar.rasterize_depth` (nearest pixel centre ``floor(uv + 0.5)``, closest point
  wins).  Sweeps (2 Hz keyframes, 12 Hz camera) carry no depth (``"none"``) by default: they
  are there as temporal neighbours for self-supervision; the store links prev/next by
  timestamp.  With ``options.sweeps`` each camera sweep gets depth from the ``LIDAR_TOP``
  sample_data (keyframe or sweep, 20 Hz in the real data) of its scene nearest in time (ties:
  the earlier), at most :data:`MAX_SWEEP_GAP_US` away (else it stays without depth), projected
  the same way: LiDAR → ego at the sweep's time → global → ego at the image's time → camera.
  Keyframes keep their sample's LiDAR keyframe (the devkit's ``sample['data']``).
* Intrinsics: ``camera_intrinsic`` of the camera's calibrated_sensor; image size from the
  sample_data ``width``/``height``, checked against the decoded JPEG.  ``world_T_camera`` =
  ``global_T_ego(t_cam) · ego_T_camera`` (quaternions ``[w, x, y, z]``).  ``camera_height_m`` is
  the calibrated_sensor translation z in the ego frame; that equals the height above the road
  only if the ego origin is on the ground, which no devkit text confirms (formats.md 4.1).
* Splits are scene lists: ``mini_train``/``mini_val``/``train``/``val``/``test`` as in
  ``nuscenes/utils/splits.py`` of devkit 1.2.0 (embedded below as scene-number ranges,
  checked against the devkit by a ``devkit`` test), or ``split_file`` (one scene name per
  line, ``#`` comments; the label is the file's stem).  With no split every scene is taken and
  labelled with the split of its version that lists it (``mini_train``/``mini_val`` in
  v1.0-mini, ``train``/``val`` in v1.0-trainval, ``test`` in v1.0-test), else ``""``.
* ``depth_cap_m`` is ``None``: LiDAR returns are kept at any range, as the devkit keeps them.

Errors: damage found while planning (a missing or unparsable table, a record without token,
an unknown camera, a sample_data whose sample is missing) stops the plan; damage in one
frame's records or files raises from :meth:`NuScenesSource.load` (so ``--on-error skip``
reports it): a missing calibrated_sensor/ego_pose record or a malformed field
(:class:`CalibrationError`), a non-unit quaternion (:class:`PoseError`), NaN or off-image
intrinsics (:class:`IntrinsicsError`), a missing file (:class:`MissingFileError`), a path
escaping the root (:class:`PathEscapeError`), a truncated ``.pcd.bin`` or an undecodable or
wrongly sized image (:class:`CorruptFileError`).  Each names the file, the frame
(``nuscenes/<scene>/<token>``) and the field (``table[token].field``).
"""

from __future__ import annotations

import json
import logging
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any, ClassVar, NamedTuple

import numpy as np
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
from dstdata.types import EncodedImage, Frame, Intrinsics, Pose

__all__ = [
    "CAMERAS",
    "LIDAR_CHANNEL",
    "MAX_SWEEP_GAP_US",
    "MIN_DIST_M",
    "SPLITS",
    "LidarProjection",
    "NuScenesSource",
    "project_lidar",
    "read_pcd_bin",
    "split_scenes",
]

log = logging.getLogger(__name__)

#: The six camera channels of the nuScenes rig (any camera channel of the sensor table works).
CAMERAS = ("CAM_FRONT", "CAM_FRONT_LEFT", "CAM_FRONT_RIGHT", "CAM_BACK", "CAM_BACK_LEFT",
           "CAM_BACK_RIGHT")
LIDAR_CHANNEL = "LIDAR_TOP"
#: ``map_pointcloud_to_image``'s default ``min_dist`` (m, camera z, strict ``>``): the devkit's.
MIN_DIST_M = 1.0
#: ``map_pointcloud_to_image``'s margin: keep ``MARGIN_PX < u < W − MARGIN_PX`` (same for v).
MARGIN_PX = 1.0
#: ``sweeps``: a camera sweep farther than this (µs) from every LiDAR sample_data of its scene
#: gets no depth.  The real LiDAR spins at 20 Hz, so the nearest sweep is ≤ 25 ms away; 100 ms
#: only guards against gaps in a log.
MAX_SWEEP_GAP_US = 100_000
_PCD_FLOATS = 5  # x, y, z, intensity, ring index (float32 each)
_SD_FIELDS = ("token", "filename", "sample_token", "calibrated_sensor_token", "ego_pose_token")
_TABLES = ("sensor", "calibrated_sensor", "ego_pose", "sample", "sample_data", "scene")

# nuscenes-devkit 1.2.0 nuscenes/utils/splits.py, as ranges of scene numbers (scene-NNNN);
# test_nuscenes_devkit checks them against create_splits_scenes().
_SPLIT_RANGES = {
    "train": (
        "1-2,4-11,19-34,41-76,120-135,138-139,149-152,154-155,157-168,170-185,187-188,190-196,"
        "199-200,202-204,206-214,218-220,222,224-264,283-306,315-318,321,323-324,328,347-386,"
        "388-403,405-408,410-459,461-465,467-469,471-472,474-480,499-502,504-515,517-518,"
        "525-539,541-546,566,568,570-578,580,582-600,639-679,681,683-689,695-698,700-701,"
        "703-719,726-728,730-731,733-741,744,746-747,749-752,757-765,767-769,786-787,789-792,"
        "803-806,808-813,815-817,819-822,847-856,858,860-866,868-873,875-878,880,882-903,945,"
        "947,949,952-953,955-961,975-984,988-992,994-1025,1044-1058,1074-1102,1104-1110"
    ),
    "val": (
        "3,12-18,35-36,38-39,92-110,221,268-278,329-332,344-346,519-524,552-565,625-627,"
        "629-630,632-638,770-771,775,777-778,780-784,794-800,802,904-917,919-931,962-963,"
        "966-969,971-972,1059-1073"
    ),
    "test": (
        "77-91,111-119,140,142-148,265-266,279-282,307-314,333-343,481-498,547-551,601-604,"
        "606-624,827-831,833-842,844-846,932-933,935-943,1026-1043"
    ),
    "mini_train": "61,553,655,757,796,1077,1094,1100",
    "mini_val": "103,916",
}
#: Named scene-based splits and the version folder each belongs to.
SPLITS: dict[str, str] = {
    "train": "v1.0-trainval",
    "val": "v1.0-trainval",
    "test": "v1.0-test",
    "mini_train": "v1.0-mini",
    "mini_val": "v1.0-mini",
}


def split_scenes(name: str) -> tuple[str, ...]:
    """Scene names of the devkit split ``name`` (one of :data:`SPLITS`), sorted."""
    if name not in _SPLIT_RANGES:
        raise UsageError(f"unknown nuScenes split {name!r}; expected one of {sorted(SPLITS)} "
                         "or a --split-file with one scene name per line")
    out: list[str] = []
    for part in _SPLIT_RANGES[name].split(","):
        lo, _, hi = part.partition("-")
        out += [f"scene-{n:04d}" for n in range(int(lo), int(hi or lo) + 1)]
    return tuple(out)


class LidarProjection(NamedTuple):
    """LiDAR points kept by ``map_pointcloud_to_image``: ``uv`` ``(N, 2)`` sub-pixel positions
    (px), ``depth`` ``(N,)`` camera z (m), ``points`` ``(N, 3)`` camera-frame points (m)."""

    uv: NDArray[np.float64]
    depth: NDArray[np.float64]
    points: NDArray[np.float64]


def project_lidar(points_lidar: ArrayLike, camera_T_lidar: Pose, k: Intrinsics, *,
                  min_dist_m: float = MIN_DIST_M) -> LidarProjection:
    """The devkit's ``map_pointcloud_to_image`` on ``(N, ≥3)`` LiDAR-frame points (m): map to
    the camera (float64; the devkit rounds each step to float32), project with ``k``, keep
    camera ``z > min_dist_m`` and ``1 < u < W−1``, ``1 < v < H−1`` (strict), in input order."""
    p = points_to_camera(points_lidar, camera_T_lidar)
    uv, z = project(k, p)
    with np.errstate(invalid="ignore"):
        keep = ((z > min_dist_m) & (uv[:, 0] > MARGIN_PX) & (uv[:, 0] < k.width - MARGIN_PX)
                & (uv[:, 1] > MARGIN_PX) & (uv[:, 1] < k.height - MARGIN_PX))
    return LidarProjection(uv[keep], z[keep], p[keep])


def read_pcd_bin(path: Path, *, frame: str | None = None) -> NDArray[np.float32]:
    """A nuScenes ``.pcd.bin`` scan as ``(N, 5)`` float32: x, y, z (m, LiDAR frame), intensity,
    ring index.  A size that is not a multiple of 20 bytes is a truncated file."""
    if not path.is_file():
        raise MissingFileError(f"{where(path, frame, 'LIDAR_TOP points')}: scan file is missing")
    size = path.stat().st_size
    row = 4 * _PCD_FLOATS
    if size % row:
        raise CorruptFileError(
            f"{where(path, frame, 'LIDAR_TOP points')}: {size} bytes is not a multiple of {row} "
            f"(float32 x {_PCD_FLOATS} per point); the scan is truncated or not a .pcd.bin"
        )
    return np.fromfile(path, dtype="<f4").reshape(-1, _PCD_FLOATS)


# -- table reading ---------------------------------------------------------------------------


def _read_table(path: Path) -> dict[str, dict[str, Any]]:
    """``{token: record}`` of one table file (a JSON list of records with string tokens)."""
    if not path.is_file():
        raise MissingFileError(f"{where(path, field=path.stem)}: table is missing; a nuScenes "
                               "version folder holds the 13 devkit tables "
                               f"({', '.join(_TABLES)} …)")
    try:
        data = json.loads(path.read_bytes())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise CorruptFileError(f"{where(path)}: not valid JSON ({e}); expected a list of "
                               "records") from None
    if not isinstance(data, list):
        raise CorruptFileError(f"{where(path)}: holds a {type(data).__name__}, expected a JSON "
                               "list of records")
    out: dict[str, dict[str, Any]] = {}
    for i, rec in enumerate(data):
        if not isinstance(rec, dict) or not isinstance(rec.get("token"), str):
            raise CalibrationError(f"{where(path, field=f'[{i}].token')}: record {i} has no "
                                   "string token; expected every record to carry one")
        out[rec["token"]] = rec
    return out


def _numbers(value: Any, n: int) -> bool:
    return (isinstance(value, list) and len(value) == n
            and all(isinstance(v, int | float) and not isinstance(v, bool) for v in value))


def record_pose(rec: Mapping[str, Any], table: Path, frame: str) -> Pose:
    """``a_T_b`` of a calibrated_sensor (sensor → ego) or ego_pose (ego → global) record:
    ``translation`` [3] m and ``rotation`` [4] as ``w, x, y, z`` (a unit quaternion)."""
    name = f"{table.stem}[{rec.get('token')}]"
    for fld, n in (("translation", 3), ("rotation", 4)):
        if not _numbers(rec.get(fld), n):
            raise CalibrationError(f"{where(table, frame, f'{name}.{fld}')}: "
                                   f"{rec.get(fld)!r}, expected a list of {n} numbers")
    t = rec["translation"]
    if not all(math.isfinite(v) for v in t):
        raise PoseError(f"{where(table, frame, f'{name}.translation')}: {t!r}, expected 3 "
                        "finite numbers (metres)")
    try:
        return Pose.from_quat_wxyz(rec["rotation"], t)
    except PoseError as e:
        raise PoseError(f"{where(table, frame, f'{name}.rotation')}: {e}") from None


def _slim(sd: Mapping[str, Any]) -> dict[str, Any]:
    """The sample_data fields :meth:`NuScenesSource.load` reads (kept small: refs pickle)."""
    return {k: sd.get(k) for k in _SD_FIELDS}


def _channel(sd: Mapping[str, Any], cs: Mapping[str, Any], sensors: Mapping[str, Any]) -> str:
    """The sensor channel of a sample_data: calibrated_sensor → sensor, else the filename's
    ``samples|sweeps/<CHANNEL>/`` folder (so a record with a dangling calibration token is
    still attributed, and its frame fails to load with a message naming the token)."""
    rec = cs.get(sd.get("calibrated_sensor_token"))  # type: ignore[arg-type]
    if rec is not None:
        sensor = sensors.get(rec.get("sensor_token"))
        if sensor is not None and isinstance(sensor.get("channel"), str):
            return str(sensor["channel"])
    parts = str(sd.get("filename", "")).split("/")
    return parts[1] if len(parts) >= 3 and parts[0] in ("samples", "sweeps") else ""


class _NearestLidar:
    """The LiDAR sample_data of one scene nearest in time to a query (µs): the smallest
    ``|Δt|``, ties to the earlier one; None beyond :data:`MAX_SWEEP_GAP_US`."""

    def __init__(self, records: list[tuple[int, str, dict[str, Any]]]) -> None:
        self.records = sorted(records, key=lambda r: (r[0], r[1]))
        self.times = np.array([r[0] for r in self.records], dtype=np.int64)

    def at(self, t_us: int) -> dict[str, Any] | None:
        if not self.records:
            return None
        i = int(np.searchsorted(self.times, t_us))
        cands = [j for j in (i - 1, i) if 0 <= j < len(self.records)]
        j = min(cands, key=lambda c: (abs(int(self.times[c]) - t_us), int(self.times[c])))
        return self.records[j][2] if abs(int(self.times[j]) - t_us) <= MAX_SWEEP_GAP_US else None


class NuScenesSource:
    """The nuScenes adapter (see the module docstring).  Options: ``camera`` (a camera channel,
    default ``CAM_FRONT``), ``split`` (one of :data:`SPLITS`) or ``split_file``, ``sweeps``
    (depth on the camera's non-keyframe images too)."""

    name: ClassVar[str] = "nuscenes"
    EXTRA_OPTIONS: ClassVar[tuple[str, ...]] = ("sweeps",)

    def __init__(self, root: Path, options: SourceOptions) -> None:
        self.root = Path(root)
        self.options = options
        self.camera = options.camera or "CAM_FRONT"
        if options.split is not None and options.split_file is not None:
            raise UsageError("give a nuScenes --split or a --split-file, not both")
        if options.split is not None:
            split_scenes(options.split)  # validates the name
        if options.depth not in (None, "lidar"):
            raise UsageError(f"depth={options.depth!r}: nuScenes has only 'lidar' ground truth")
        self.version = self._find_version()

    @property
    def table_dir(self) -> Path:
        return self.root / self.version

    @property
    def arrays(self) -> tuple[str, ...]:
        return ("depth", "image")

    def domain_attrs(self) -> dict[str, Any]:
        return {"dataset": self.name, "camera": self.camera, "version": self.version,
                "depth_source": LIDAR_CHANNEL, "depth_min_m": MIN_DIST_M, "depth_cap_m": None,
                "sweeps_depth": bool(self.options.sweeps),
                "sweep_max_gap_us": MAX_SWEEP_GAP_US if self.options.sweeps else None}

    def _find_version(self) -> str:
        if not self.root.is_dir():
            raise MissingFileError(f"{self.root}: dataset root is missing; expected the nuScenes "
                                   "dataroot holding v1.0-*/, samples/, sweeps/")
        found = sorted(p.name for p in self.root.iterdir()
                       if p.is_dir() and p.name.startswith("v1.0-"))
        if len(found) == 1:
            return found[0]
        if not found:
            raise MissingFileError(f"{self.root}: no v1.0-* table folder; expected the nuScenes "
                                   "dataroot (e.g. holding v1.0-mini/)")
        want = SPLITS.get(self.options.split or "")
        if want in found:
            return str(want)
        raise UsageError(f"{self.root}: several version folders {found}; choose one with a named "
                         "--split (mini_* → v1.0-mini, train/val → v1.0-trainval, test → "
                         "v1.0-test) or point ROOT at a dataroot holding only one")

    # -- planning ----------------------------------------------------------------------------

    def _scene_labels(self, present: list[str]) -> dict[str, str]:
        """``{scene name: split label}`` of the selected scenes among ``present``."""
        opts = self.options
        if opts.split is not None:
            wanted, label = set(split_scenes(opts.split)), opts.split
        elif opts.split_file is not None:
            wanted, label = self._read_split_file(Path(opts.split_file)), Path(opts.split_file).stem
        else:
            own = [s for s, v in SPLITS.items() if v == self.version]
            member = {n: s for s in own for n in split_scenes(s)}
            return {n: member.get(n, "") for n in present}
        missing = sorted(wanted - set(present))
        if missing:
            log.info("%d scenes of split %s are not in %s (e.g. %s)", len(missing), label,
                     self.table_dir, missing[0])
        return {n: label for n in present if n in wanted}

    def _read_split_file(self, path: Path) -> set[str]:
        if not path.is_file():
            raise MissingFileError(f"{where(path, field='split_file')}: split file is missing")
        names = {ln.split("#")[0].strip() for ln in path.read_text().splitlines()} - {""}
        if not names:
            raise UsageError(f"{where(path, field='split_file')}: no scene names; expected one "
                             "scene name (e.g. scene-0061) per line")
        return names

    def _load_tables(self) -> dict[str, dict[str, dict[str, Any]]]:
        return {t: _read_table(self.table_dir / f"{t}.json") for t in _TABLES}

    def _scene_of(self, sd: Mapping[str, Any], t: Mapping[str, Any]) -> str:
        path = self.table_dir / "sample_data.json"
        sample = t["sample"].get(sd.get("sample_token"))
        scene = None if sample is None else t["scene"].get(sample.get("scene_token"))
        if scene is None or not isinstance(scene.get("name"), str):
            what = "sample" if sample is None else "scene of sample"
            tok = sd["token"]
            at = where(path, f"{self.name}/?/{tok}", f"sample_data[{tok}].sample_token")
            raise CalibrationError(
                f"{at}: {sd.get('sample_token')!r} names no {what} record in "
                "sample.json/scene.json; expected every sample_data to belong to a scene")
        return str(scene["name"])

    def plan(self) -> list[FrameRef]:
        """Every sample_data of the camera in the selected scenes, keyframes and sweeps, in
        (scene name, timestamp) order; reads the tables, decodes nothing."""
        t = self._load_tables()
        cs, sensors = t["calibrated_sensor"], t["sensor"]
        cams = sorted(str(s.get("channel")) for s in sensors.values()
                      if s.get("modality") == "camera")
        if self.camera not in cams:
            raise UsageError(f"camera {self.camera!r} is not a camera channel of "
                             f"{self.table_dir / 'sensor.json'}; expected one of {cams}")
        lidar_of: dict[Any, dict[str, Any]] = {}
        by_scene: dict[str, list[dict[str, Any]]] = {}
        lidar_by_scene: dict[str, list[dict[str, Any]]] = {}
        for sd in t["sample_data"].values():
            ch = _channel(sd, cs, sensors)
            if ch == LIDAR_CHANNEL:
                if sd.get("is_key_frame") is True:
                    lidar_of[sd.get("sample_token")] = sd  # the devkit's sample['data']: last wins
                if self.options.sweeps:
                    lidar_by_scene.setdefault(self._scene_of(sd, t), []).append(sd)
            elif ch == self.camera:
                by_scene.setdefault(self._scene_of(sd, t), []).append(sd)
        labels = self._scene_labels(sorted(by_scene))
        refs = []
        for scene in sorted(labels):
            frames = [(self._timestamp(sd, scene), sd["token"], sd) for sd in by_scene[scene]]
            nearest = _NearestLidar([(self._timestamp(sd, scene), sd["token"], sd)
                                     for sd in lidar_by_scene.get(scene, [])])
            for _ts, _tok, sd in sorted(frames, key=lambda f: (f[0], f[1])):
                refs.append(self._ref(sd, scene, labels[scene], t, lidar_of, nearest))
        log.info("nuScenes %s %s: %d frames (%d keyframes, %d with depth) in %d scenes",
                 self.version, self.camera, len(refs), sum(bool(r.payload["key"]) for r in refs),
                 sum("lidar" in r.payload for r in refs), len(labels))
        return refs

    def _timestamp(self, sd: Mapping[str, Any], scene: str) -> int:
        ts = sd.get("timestamp")
        if not isinstance(ts, int) or isinstance(ts, bool):
            tok = sd["token"]
            at = where(self.table_dir / "sample_data.json", f"{self.name}/{scene}/{tok}",
                       f"sample_data[{tok}].timestamp")
            raise CalibrationError(f"{at}: {ts!r}, expected integer µs")
        return ts

    def _ref(self, sd: dict[str, Any], scene: str, split: str, t: Mapping[str, Any],
             lidar_of: Mapping[Any, dict[str, Any]], nearest: _NearestLidar) -> FrameRef:
        tok = sd["token"]
        frame = f"{self.name}/{scene}/{tok}"
        w: Any = sd.get("width")
        h: Any = sd.get("height")
        if not (_numbers([w, h], 2) and float(w).is_integer() and float(h).is_integer()
                and w > 0 and h > 0):
            at = where(self.table_dir / "sample_data.json", frame,
                       f"sample_data[{tok}].width/height")
            raise CalibrationError(f"{at}: {w!r}x{h!r}, expected the image size in pixels (> 0)")
        key = sd.get("is_key_frame") is True
        cs, ego = t["calibrated_sensor"], t["ego_pose"]
        payload: dict[str, Any] = {"key": key, "cam": _slim(sd),
                                   "cam_cs": cs.get(sd.get("calibrated_sensor_token")),
                                   "cam_ego": ego.get(sd.get("ego_pose_token"))}
        files = [str(sd.get("filename"))]
        if key:  # the sample's LiDAR keyframe, as the devkit pairs them
            lid = lidar_of.get(sd.get("sample_token"))
        else:  # a sweep: the LiDAR sample_data nearest in time, with `sweeps`
            lid = nearest.at(int(sd["timestamp"])) if self.options.sweeps else None
        if key or lid is not None:
            payload["lidar"] = None if lid is None else _slim(lid)
            if lid is not None:
                payload["lidar_cs"] = cs.get(lid.get("calibrated_sensor_token"))
                payload["lidar_ego"] = ego.get(lid.get("ego_pose_token"))
                files.append(str(lid.get("filename")))
        return FrameRef(sequence=scene, frame_key=tok, camera=self.camera,
                        timestamp_us=int(sd["timestamp"]), width=int(w), height=int(h),
                        split=split, files=tuple(files), payload=payload)

    # -- loading -----------------------------------------------------------------------------

    def _record(self, p: Mapping[str, Any], slot: str, sd: Mapping[str, Any], table: str,
                fld: str, frame: str) -> dict[str, Any]:
        rec = p.get(slot)
        if rec is None:
            at = where(self.table_dir / f"{table}.json", frame,
                       f"sample_data[{sd.get('token')}].{fld}")
            raise CalibrationError(f"{at}: no {table} record with token {sd.get(fld)!r} (named "
                                   "in sample_data.json); expected the record the sample_data "
                                   "names")
        return dict(rec)

    def _intrinsics(self, cs: Mapping[str, Any], ref: FrameRef, frame: str) -> Intrinsics:
        path = self.table_dir / "calibrated_sensor.json"
        fld = f"calibrated_sensor[{cs.get('token')}].camera_intrinsic"
        raw = cs.get("camera_intrinsic")
        ok = isinstance(raw, list) and len(raw) == 3 and all(_numbers(r, 3) for r in raw)
        if not ok:
            raise CalibrationError(f"{where(path, frame, fld)}: {raw!r}, expected a 3x3 matrix "
                                   "[[fx, 0, cx], [0, fy, cy], [0, 0, 1]] (a camera's K)")
        m = np.asarray(raw, dtype=np.float64)
        if not np.all(np.isfinite(m)):
            raise IntrinsicsError(f"{where(path, frame, fld)}: {raw!r} holds NaN/inf; expected "
                                  "finite pixels")
        if m[1, 0] != 0 or not np.array_equal(m[2], [0.0, 0.0, 1.0]):
            raise CalibrationError(f"{where(path, frame, fld)}: {raw!r}, expected rows "
                                   "[0, fy, cy] and [0, 0, 1] (a pinhole K)")
        try:
            return Intrinsics.from_matrix(m, ref.width, ref.height)
        except IntrinsicsError as e:
            raise IntrinsicsError(f"{where(path, frame, fld)}: {e}") from None

    def _file(self, sd: Mapping[str, Any], frame: str) -> Path:
        name = sd.get("filename")
        fld = f"sample_data[{sd.get('token')}].filename"
        if not isinstance(name, str) or not name:
            raise CalibrationError(f"{where(self.table_dir / 'sample_data.json', frame, fld)}: "
                                   f"{name!r}, expected a path relative to the dataroot")
        return resolve_inside(self.root, name, frame=frame, field=fld)

    def _image(self, ref: FrameRef, frame: str) -> EncodedImage:
        path = self._file(ref.payload["cam"], frame)
        image_file = read_image(path, frame=frame)
        rgb = image_file.decoded
        if (rgb.shape[1], rgb.shape[0]) != (ref.width, ref.height):
            raise CorruptFileError(
                f"{where(path, frame, 'image')}: image is {rgb.shape[1]}x{rgb.shape[0]}, expected "
                f"{ref.width}x{ref.height} from sample_data[{ref.frame_key}].width/height")
        return image_file

    def _camera(self, ref: FrameRef, frame: str) -> tuple[Intrinsics, Pose, Pose]:
        """``(K, world_T_camera, ego_T_camera)`` of a planned frame."""
        p, sd = ref.payload, ref.payload["cam"]
        cs = self._record(p, "cam_cs", sd, "calibrated_sensor", "calibrated_sensor_token", frame)
        ego = self._record(p, "cam_ego", sd, "ego_pose", "ego_pose_token", frame)
        k = self._intrinsics(cs, ref, frame)
        ego_T_cam = record_pose(cs, self.table_dir / "calibrated_sensor.json", frame)
        world_T_ego = record_pose(ego, self.table_dir / "ego_pose.json", frame)
        return k, world_T_ego @ ego_T_cam, ego_T_cam

    def project(self, ref: FrameRef) -> LidarProjection:
        """The LIDAR_TOP keyframe of ``ref``'s sample (a sweep with ``sweeps``: the LiDAR
        sample_data nearest in time) projected into its camera image as the devkit's
        ``map_pointcloud_to_image(lidar_token, camera_token)`` does (see :func:`project_lidar`);
        what :meth:`load` rasterises."""
        frame = f"{self.name}/{ref.name}"
        if "lidar" not in ref.payload:
            why = ("ingest with sweeps=True (--sweeps) to pair sweeps with the nearest LiDAR "
                   "sweep" if not self.options.sweeps else
                   f"no {LIDAR_CHANNEL} sample_data within {MAX_SWEEP_GAP_US} µs")
            raise UsageError(f"frame {frame} is a sweep without a {LIDAR_CHANNEL} scan: {why}")
        k, world_T_cam, _ = self._camera(ref, frame)
        return self._project(ref, frame, k, world_T_cam)

    def _project(self, ref: FrameRef, frame: str, k: Intrinsics,
                 world_T_cam: Pose) -> LidarProjection:
        p = ref.payload
        lid = p.get("lidar")
        if lid is None:
            at = where(self.table_dir / "sample_data.json", frame,
                       f"sample[{p['cam'].get('sample_token')}].data.{LIDAR_CHANNEL}")
            raise CalibrationError(f"{at}: the keyframe's sample has no {LIDAR_CHANNEL} keyframe "
                                   "sample_data; expected one per sample")
        cs = self._record(p, "lidar_cs", lid, "calibrated_sensor", "calibrated_sensor_token", frame)
        ego = self._record(p, "lidar_ego", lid, "ego_pose", "ego_pose_token", frame)
        world_T_lidar = (record_pose(ego, self.table_dir / "ego_pose.json", frame)
                         @ record_pose(cs, self.table_dir / "calibrated_sensor.json", frame))
        scan = read_pcd_bin(self._file(lid, frame), frame=frame)
        return project_lidar(scan, world_T_cam.inverse() @ world_T_lidar, k)

    def load(self, ref: FrameRef) -> Frame:
        """Image, intrinsics, pose and (keyframes; sweeps with ``sweeps``) LiDAR depth of one
        planned frame."""
        frame = f"{self.name}/{ref.name}"
        k, world_T_cam, ego_T_cam = self._camera(ref, frame)
        image_file = self._image(ref, frame)
        depth = None
        if "lidar" in ref.payload:
            proj = self._project(ref, frame, k, world_T_cam)
            depth = rasterize_depth(proj.points, k, min_depth_m=MIN_DIST_M)
        height = float(ego_T_cam.translation[2])
        return Frame(
            image=image_file.decoded, intrinsics=k, dataset=self.name, sequence=ref.sequence,
            frame_key=ref.frame_key, camera=self.camera, timestamp_us=ref.timestamp_us,
            depth=depth, depth_kind="none" if depth is None else "lidar",
            world_T_camera=world_T_cam, camera_height_m=height if height > 0 else None,
            split=ref.split, source_files=ref.files, image_file=image_file,
        )
