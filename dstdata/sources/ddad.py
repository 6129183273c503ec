"""DDAD in the DGP layout (TRI-ML/dgp ``SceneDataset`` JSON), read exactly as it ships.

What is read (``docs/sources/ddad.md`` has the long form; ``formats.md`` §3 the format):

* ``ROOT/<dataset>.json`` — the one ``*.json`` at the root that is a DGP ``SceneDataset``
  (``ddad.json`` in the release, ``scene_dataset_v1.0.json`` in the dgp sample), or the path
  of that JSON itself.  ``scene_splits`` maps string ids ``"0"/"1"/"2"/"3"`` (train, val, test,
  train_overfit) to scene JSON paths relative to the dataset JSON's folder.
* each scene JSON: ``samples`` link to ``data`` **by key** (``datum_keys``); datum sensor names
  (``id.name``) are matched **case-insensitively** (``camera_01`` == ``CAMERA_01``, as dgp
  lower-cases them); ``id.timestamp`` is an RFC 3339 string, kept as int64 µs (DDAD's epoch
  is shifted to the year ~2463; the value equals the file name's stem).
* ``<scene>/calibration/<calibration_key>.json``: parallel ``names``/``intrinsics``/
  ``extrinsics``; intrinsics ``fx, fy, cx, cy`` in pixels of the full image (``skew`` must be
  0); extrinsics ``{rotation {qw,qx,qy,qz}, translation {x,y,z}}`` are ``vehicle_T_sensor``.
* images ``datum.image.filename`` (size from ``datum.image.width/height``, checked against the
  decoded image) and point clouds ``datum.point_cloud.filename`` (``.npz``, key ``data``, columns
  named by ``point_format``; float64 ``(N, 4)`` X, Y, Z, INTENSITY in real DDAD).

A frame is one camera datum of one sample: ``sequence`` = the scene's folder relative to the
root (``000150``; real scene JSONs often have an empty ``name``), ``frame_key`` = the camera
datum's timestamp in µs as a decimal string (= its file name's stem).

Poses: ``datum.image.pose`` is ``world_T_camera`` and ``datum.point_cloud.pose`` is
``world_T_lidar``, each **at the datum's own time** (dgp ``pose_WC`` / ``pose_WS``).  The
LiDAR points are in the LiDAR sensor frame (in DDAD the vehicle frame: the LiDAR extrinsic is
the identity), so depth is ``camera_T_world(t_cam) · world_T_lidar(t_lidar) · p``: the ~90 ms
between camera and LiDAR is compensated through the two world poses, never through the two
extrinsics.  Points are rasterised with :func:`dstdata.lidar.rasterize_depth` (nearest pixel
centre, closest point wins); points farther than :data:`DEPTH_CAP_M` (DDAD's 200 m evaluation
range) are dropped.  ``camera_height_m`` is the camera extrinsic's z (metres above the vehicle
origin, which DDAD puts on the ground under the rear axle).
"""

from __future__ import annotations

import json
import logging
import math
import posixpath
import re
import zipfile
import zlib
from collections.abc import Mapping
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
from numpy.typing import NDArray

from dstdata.errors import (
    CalibrationError,
    CorruptFileError,
    DstDataError,
    IntrinsicsError,
    MissingFileError,
    PathEscapeError,
    PoseError,
    SourceError,
    UsageError,
)
from dstdata.lidar import points_to_camera, rasterize_depth
from dstdata.sources._common import read_image, resolve_inside, where
from dstdata.sources.base import FrameRef, SourceOptions
from dstdata.types import Frame, Intrinsics, Pose

__all__ = ["CAMERAS", "DEPTH_CAP_M", "SPLITS", "DdadSource", "rfc3339_to_us"]

log = logging.getLogger(__name__)

DATASET = "ddad"
#: DDAD's six cameras (front first); ``--camera`` takes any of them, in any letter case.
CAMERAS = ("CAMERA_01", "CAMERA_05", "CAMERA_06", "CAMERA_07", "CAMERA_08", "CAMERA_09")
LIDAR = "LIDAR"
#: DGP ``DatasetSplit`` names and their ``scene_splits`` ids (dgp/proto/dataset.proto).
SPLITS = {"train": "0", "val": "1", "test": "2", "train_overfit": "3"}
#: DDAD's evaluation range (TRI-ML/DDAD evaluation: valid ``0 < gt < 200``), metres.
DEPTH_CAP_M = 200.0
# Lens-model fields of DGP CameraIntrinsics that a pinhole reader cannot honour when non-zero.
_DISTORTION = ("k1", "k2", "k3", "k4", "k5", "k6", "p1", "p2", "s1", "s2", "s3", "s4",
               "taux", "tauy", "alpha", "beta", "xi")
_RFC3339 = re.compile(
    r"(\d{4})-(\d{2})-(\d{2})[Tt ](\d{2}):(\d{2}):(\d{2})(?:\.(\d{1,9}))?([Zz]|[+-]\d{2}:\d{2})"
)
_EPOCH = datetime(1970, 1, 1, tzinfo=UTC)
_US = timedelta(microseconds=1)


def rfc3339_to_us(text: str) -> int:
    """A protobuf-JSON ``Timestamp`` (RFC 3339, e.g. ``2464-11-12T01:04:09.936530Z``) → int64
    µs since 1970-01-01 UTC, by integer arithmetic (digits below 1 µs are truncated).

    Raises ``ValueError`` on anything else."""
    m = _RFC3339.fullmatch(text.strip()) if isinstance(text, str) else None
    if m is None:
        raise ValueError(f"{text!r} is not an RFC 3339 timestamp like 2464-11-12T01:04:09.936530Z")
    y, mo, d, h, mi, s = (int(g) for g in m.groups()[:6])
    t = datetime(y, mo, d, h, mi, s, tzinfo=UTC)
    zone = m.group(8)
    if zone not in ("Z", "z"):
        sign = 1 if zone[0] == "+" else -1
        t -= sign * timedelta(hours=int(zone[1:3]), minutes=int(zone[4:6]))
    frac = ((m.group(7) or "") + "000000")[:6]
    return (t - _EPOCH) // _US + int(frac)


# --------------------------------------------------------------------------------------------
# Small JSON helpers: every failure names the file, the frame and the field.


def _read_json(path: Path, error: type[SourceError], frame: str | None = None,
               field: str | None = None) -> Any:
    """Parse the JSON file ``path``; a missing file is :class:`MissingFileError`, an unreadable
    or malformed one ``error``.  (``NaN`` literals are accepted, so bad values reach the value
    checks, which name them.)"""
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise MissingFileError(f"{where(path, frame, field)}: file is missing") from None
    except (OSError, UnicodeDecodeError) as e:
        raise error(f"{where(path, frame, field)}: cannot be read ({e})") from None
    try:
        return json.loads(text)
    except json.JSONDecodeError as e:
        raise error(f"{where(path, frame, field)}: not valid JSON ({e}); the file may be "
                    "truncated") from None


def _get(obj: Any, key: str, kind: type | tuple[type, ...], path: Path, frame: str | None,
         field: str, error: type[SourceError]) -> Any:
    """``obj[key]``, which must exist and be of ``kind``."""
    value = obj.get(key) if isinstance(obj, dict) else None
    if not isinstance(value, kind) or isinstance(value, bool):
        names = kind.__name__ if isinstance(kind, type) else "/".join(k.__name__ for k in kind)
        found = "missing" if value is None else f"{value!r}"
        raise error(f"{where(path, frame, field)}: {found}, expected a {names} (DGP field "
                    f"{key!r})")
    return value


def _number(obj: Any, key: str, path: Path, frame: str | None, field: str,
            error: type[SourceError]) -> float:
    """A numeric field; protobuf JSON also writes doubles as strings (``"NaN"``, ``"1.5"``)."""
    value = _get(obj, key, (int, float, str), path, frame, field, error)
    try:
        return float(value)
    except ValueError:
        raise error(f"{where(path, frame, field)}: {value!r} is not a number") from None


def _pose(rec: Any, path: Path, frame: str | None, field: str,
          error: type[SourceError]) -> Pose:
    """A DGP ``Pose`` ``{rotation {qw,qx,qy,qz}, translation {x,y,z}}`` (quaternion in
    ``w, x, y, z`` order, as dgp builds its pyquaternion) → :class:`Pose` ``a_T_b``."""
    rot = _get(rec, "rotation", dict, path, frame, f"{field}.rotation", error)
    tr = _get(rec, "translation", dict, path, frame, f"{field}.translation", error)
    q = [_number(rot, k, path, frame, f"{field}.rotation.{k}", error)
         for k in ("qw", "qx", "qy", "qz")]
    t = [_number(tr, k, path, frame, f"{field}.translation.{k}", error) for k in "xyz"]
    if not all(math.isfinite(v) for v in t):
        raise PoseError(f"{where(path, frame, field + '.translation')}: {t}, expected finite "
                        "metres")
    try:
        return Pose.from_quat_wxyz(q, t)
    except PoseError as e:
        raise PoseError(f"{where(path, frame, field + '.rotation')}: {e}") from None


# --------------------------------------------------------------------------------------------


class DdadSource:
    """DDAD (DGP format) → frames of one camera with LiDAR depth; see the module docstring.

    ``options.camera``: one of :data:`CAMERAS`, any case (default ``CAMERA_01``);
    ``options.split``: ``train | val | test | train_overfit`` or the DGP ids ``0..3`` (default:
    every split, each frame labelled with its split's name); ``options.split_file``: a text file
    of scenes, one per line (a scene's JSON path relative to the root, its folder such as
    ``000150``, or its ``name``; blank lines and ``#`` comments ignored); ``options.depth``:
    only ``lidar``.
    """

    name: ClassVar[str] = DATASET

    def __init__(self, root: Path, options: SourceOptions | None = None) -> None:
        self.options = options or SourceOptions()
        root = Path(root)
        self.dataset_json = _find_dataset_json(root)
        self.root = self.dataset_json.parent
        camera = (self.options.camera or CAMERAS[0]).upper()
        if camera not in CAMERAS:
            raise UsageError(f"DDAD camera {self.options.camera!r} unknown; expected one of "
                             f"{', '.join(CAMERAS)} (any letter case)")
        self.camera = camera
        self._split_ids = _split_ids(self.options.split)
        if self.options.depth not in (None, "lidar"):
            raise UsageError(f"DDAD depth {self.options.depth!r} unknown; expected 'lidar' "
                             "(the only ground truth DDAD ships)")
        self._calib_cache: dict[str, Any] = {}
        self._plan: list[FrameRef] | None = None

    def __getstate__(self) -> dict[str, Any]:
        state = dict(self.__dict__)
        state["_calib_cache"], state["_plan"] = {}, None  # workers re-read what they need
        return state

    @property
    def arrays(self) -> tuple[str, ...]:
        return ("depth", "image")

    def domain_attrs(self) -> dict[str, Any]:
        return {
            "dataset": DATASET,
            "camera": self.camera,
            "depth_cap_m": DEPTH_CAP_M,
            "depth_source": "lidar",
            "depth_projection": "camera_T_world(t_camera) · world_T_lidar(t_lidar); nearest "
                                "pixel centre, closest point wins; camera z ≤ depth_cap_m",
            "dataset_json": self.dataset_json.name,
        }

    # ---------------------------------------------------------------------------- planning

    def plan(self) -> list[FrameRef]:
        """Every selected camera datum, scene by scene (split order, then the dataset JSON's
        order), in time order within a scene.  Reads only JSON, once per source object."""
        if self._plan is None:
            self._plan = self._make_plan()
        return list(self._plan)

    def _make_plan(self) -> list[FrameRef]:
        ds_path = self.dataset_json
        dataset = _read_json(ds_path, CorruptFileError)
        splits = _get(dataset, "scene_splits", dict, ds_path, None, "scene_splits",
                      CorruptFileError)
        wanted = self._split_ids or sorted(splits, key=_split_order)
        missing = [s for s in wanted if s not in splits]
        if missing:
            have = [f"{_split_name(s)} ({s})" for s in sorted(splits, key=_split_order)]
            raise UsageError(f"{ds_path}: split {self.options.split!r} is not in scene_splits; "
                             f"the dataset has {', '.join(have) or 'none'}")
        entries = _read_split_file(self.options.split_file)
        matched: set[str] = set()
        seen: dict[Path, str] = {}
        refs: list[FrameRef] = []
        for sid in wanted:
            field = f"scene_splits.{sid}.filenames"
            block = _get(splits, sid, dict, ds_path, None, f"scene_splits.{sid}",
                         CorruptFileError)
            names = _get(block, "filenames", list, ds_path, None, field, CorruptFileError)
            for j, rel in enumerate(names):
                if not isinstance(rel, str):
                    raise CorruptFileError(f"{where(ds_path, None, f'{field}[{j}]')}: {rel!r}, "
                                           "expected a scene JSON path")
                try:
                    path = resolve_inside(self.root, rel, field=f"{field}[{j}]")
                except PathEscapeError as e:
                    raise PathEscapeError(f"{ds_path}: {e}") from None
                except MissingFileError as e:
                    raise MissingFileError(f"{e} (listed in {ds_path})") from None
                if path in seen:
                    log.warning("%s: scene %s is listed in split %s and %s; ingested once, "
                                "labelled %s", ds_path, rel, seen[path], _split_name(sid),
                                seen[path])
                    continue
                seen[path] = _split_name(sid)
                refs += self._plan_scene(path, _split_name(sid), entries, matched)
        unmatched = [e for e in entries if e not in matched]
        if unmatched:
            raise UsageError(f"{self.options.split_file}: {len(unmatched)} entries match no "
                             f"scene of the selected splits, e.g. {unmatched[:3]}; expected "
                             "scene JSON paths, scene folders or scene names")
        if not refs:
            raise SourceError(f"{ds_path}: no sample of the selected scenes has both a "
                              f"{self.camera} and a {LIDAR} datum")
        log.info("DDAD %s: %d frames of %s in %d scenes", ds_path, len(refs), self.camera,
                 len(seen))
        return refs

    def _plan_scene(self, path: Path, split: str, entries: list[str],
                    matched: set[str]) -> list[FrameRef]:
        """The frames of one scene JSON (none if a split file leaves the scene out)."""
        rel = path.relative_to(self.root.resolve()).as_posix()
        scene_dir = posixpath.dirname(rel)
        scene = _read_json(path, CorruptFileError)
        name = scene.get("name") if isinstance(scene, dict) else None
        name = name if isinstance(name, str) else ""
        sequence = scene_dir or name or Path(rel).stem
        if entries:
            hits = {rel, scene_dir, sequence, name}.intersection(entries)
            if not hits:
                return []
            matched |= hits
        data = _get(scene, "data", list, path, None, "data", CorruptFileError)
        samples = _get(scene, "samples", list, path, None, "samples", CorruptFileError)
        index: dict[str, int] = {}
        for i, d in enumerate(data):
            index[_get(d, "key", str, path, None, f"data[{i}].key", CorruptFileError)] = i
        refs: list[FrameRef] = []
        no_lidar = 0
        for s, sample in enumerate(samples):
            at = f"samples[{s}]"
            cam = lidar = None
            keys_ = _get(sample, "datum_keys", list, path, None, f"{at}.datum_keys",
                         CorruptFileError)
            for key in keys_:
                if key not in index:
                    place = where(path, f"{DATASET}/{sequence} sample {s}", f"{at}.datum_keys")
                    raise CorruptFileError(f"{place}: key {key!r} names no datum in data[*].key")
                i = index[key]
                ident = _get(data[i], "id", dict, path, None, f"data[{i}].id", CorruptFileError)
                sensor = _get(ident, "name", str, path, None, f"data[{i}].id.name",
                              CorruptFileError).lower()
                if sensor == self.camera.lower():
                    cam = i
                elif sensor == LIDAR.lower():
                    lidar = i
            if cam is None:
                continue
            if lidar is None:
                no_lidar += 1
                continue
            refs.append(self._ref(path, rel, scene_dir, sequence, split, sample, s,
                                  data, cam, lidar))
        if no_lidar:
            log.warning("%s: %d samples have a %s datum but no %s datum; left out (no depth)",
                        path, no_lidar, self.camera, LIDAR)
        refs.sort(key=lambda r: r.timestamp_us)
        return refs

    def _ref(self, path: Path, rel: str, scene_dir: str, sequence: str, split: str,
             sample: Mapping[str, Any], s: int, data: list[Any], cam: int,
             lidar: int) -> FrameRef:
        """The :class:`FrameRef` of camera datum ``data[cam]`` with LiDAR datum ``data[lidar]``
        of ``samples[s]``; checks the fields the plan needs (timestamp, size, file names)."""
        err = CorruptFileError
        ts_text = _get(data[cam]["id"], "timestamp", str, path, None,
                       f"data[{cam}].id.timestamp", err)
        try:
            ts = rfc3339_to_us(ts_text)
        except ValueError as e:
            raise err(f"{where(path, f'{DATASET}/{sequence}', f'data[{cam}].id.timestamp')}: "
                      f"{e}") from None
        frame = f"{DATASET}/{sequence}/{ts}"
        img_at, pc_at = f"data[{cam}].datum.image", f"data[{lidar}].datum.point_cloud"
        datum = _get(data[cam], "datum", dict, path, frame, f"data[{cam}].datum", err)
        img = _get(datum, "image", dict, path, frame, img_at, err)
        pdatum = _get(data[lidar], "datum", dict, path, frame, f"data[{lidar}].datum", err)
        pc = _get(pdatum, "point_cloud", dict, path, frame, pc_at, err)
        size = [_get(img, k, int, path, frame, f"{img_at}.{k}", err) for k in ("width", "height")]
        if min(size) <= 0:
            raise err(f"{where(path, frame, img_at + '.width/height')}: {size[0]}x{size[1]}, "
                      "expected a positive image size")
        img_file = _get(img, "filename", str, path, frame, f"{img_at}.filename", err)
        pc_file = _get(pc, "filename", str, path, frame, f"{pc_at}.filename", err)
        calib_key = _get(sample, "calibration_key", str, path, frame,
                         f"samples[{s}].calibration_key", CalibrationError)
        calib_rel = posixpath.join(scene_dir, "calibration", f"{calib_key}.json")
        files = (posixpath.join(scene_dir, img_file), posixpath.join(scene_dir, pc_file),
                 calib_rel, rel)
        return FrameRef(
            sequence=sequence, frame_key=str(ts), camera=self.camera, timestamp_us=ts,
            width=size[0], height=size[1], split=split, files=files,
            payload={
                "scene_json": rel, "calibration": calib_rel, "image_at": img_at,
                "pc_at": pc_at, "image_pose": img.get("pose"), "pc_pose": pc.get("pose"),
                "point_format": pc.get("point_format"),
            },
        )

    # ---------------------------------------------------------------------------- loading

    def load(self, ref: FrameRef) -> Frame:
        """Decode one frame: image, LiDAR depth through the two datum poses, K, pose, height."""
        p = ref.payload
        frame = f"{DATASET}/{ref.name}"
        scene_json = self.root / p["scene_json"]
        world_T_camera = _pose(p["image_pose"], scene_json, frame, f"{p['image_at']}.pose",
                               CorruptFileError)
        world_T_lidar = _pose(p["pc_pose"], scene_json, frame, f"{p['pc_at']}.pose",
                              CorruptFileError)
        k, vehicle_T_camera = self._calibration(ref, frame)
        img_path = self._resolve(ref.files[0], scene_json, frame, f"{p['image_at']}.filename")
        image_file = read_image(img_path, frame=frame)
        image = image_file.decoded
        if (image.shape[1], image.shape[0]) != (k.width, k.height):
            raise CorruptFileError(
                f"{where(img_path, frame, 'image')}: image is {image.shape[1]}x{image.shape[0]}, "
                f"expected {k.width}x{k.height} from {p['image_at']}.width/height in "
                f"{scene_json}")
        pc_path = self._resolve(ref.files[1], scene_json, frame, f"{p['pc_at']}.filename")
        xyz = _read_points(pc_path, frame, p["point_format"], scene_json, p["pc_at"])
        camera_T_lidar = world_T_camera.inverse() @ world_T_lidar
        cam = points_to_camera(xyz, camera_T_lidar)
        depth = rasterize_depth(cam[cam[:, 2] <= DEPTH_CAP_M], k)
        height = float(vehicle_T_camera.translation[2])
        if not (math.isfinite(height) and height > 0):
            log.warning("%s: camera extrinsic z = %g m is not above the ground; camera height "
                        "left unknown", frame, height)
        return Frame(
            image=image, intrinsics=k, dataset=DATASET, sequence=ref.sequence,
            frame_key=ref.frame_key, camera=ref.camera, timestamp_us=ref.timestamp_us,
            depth=depth, depth_kind="lidar", world_T_camera=world_T_camera,
            camera_height_m=height if math.isfinite(height) and height > 0 else None,
            split=ref.split, source_files=ref.files, image_file=image_file,
        )

    def _resolve(self, rel: str, record: Path, frame: str, field: str) -> Path:
        """``root/rel`` (a path a JSON record names), safe and existing; errors name the
        record's file as well as the target."""
        try:
            return resolve_inside(self.root, rel, frame=frame, field=field)
        except PathEscapeError as e:
            raise PathEscapeError(f"{record}: {e}") from None
        except MissingFileError as e:
            raise MissingFileError(f"{e} (named in {record})") from None

    def _calibration(self, ref: FrameRef, frame: str) -> tuple[Intrinsics, Pose]:
        """The camera's intrinsics (at the datum's image size) and ``vehicle_T_camera``."""
        rel = ref.payload["calibration"]
        path = self._resolve(rel, self.root / ref.payload["scene_json"], frame,
                             "calibration_key")
        if rel not in self._calib_cache:
            self._calib_cache[rel] = _read_json(path, CalibrationError, frame)
        calib = self._calib_cache[rel]
        err = CalibrationError
        names = _get(calib, "names", list, path, frame, "names", err)
        intr = _get(calib, "intrinsics", list, path, frame, "intrinsics", err)
        extr = _get(calib, "extrinsics", list, path, frame, "extrinsics", err)
        if not len(names) == len(intr) == len(extr):
            raise err(f"{where(path, frame, 'names/intrinsics/extrinsics')}: lists of lengths "
                      f"{len(names)}, {len(intr)}, {len(extr)}; expected parallel lists")
        hits = [i for i, n in enumerate(names) if isinstance(n, str) and n.upper() == ref.camera]
        if not hits:
            raise err(f"{where(path, frame, 'names')}: no record for {ref.camera} "
                      f"(names {names}); expected one per sensor of the sample")
        i = hits[0]
        rec = intr[i]
        at = f"intrinsics[{i}]"
        fx, fy, cx, cy = (_number(rec, n, path, frame, f"{at}.{n}", err)
                          for n in ("fx", "fy", "cx", "cy"))
        lens = {n: _number(rec, n, path, frame, f"{at}.{n}", err)
                for n in ("skew", *_DISTORTION) if isinstance(rec, dict) and n in rec}
        bad = {n: v for n, v in lens.items() if v != 0}
        if bad or (isinstance(rec, dict) and rec.get("fisheye")):
            raise err(f"{where(path, frame, at)}: {bad or 'fisheye'}; expected a pinhole camera "
                      "with skew 0 and no distortion (DDAD's cameras are undistorted pinholes)")
        try:
            k = Intrinsics(fx, fy, cx, cy, ref.width, ref.height)
        except IntrinsicsError as e:
            raise IntrinsicsError(f"{where(path, frame, at)}: {e}") from None
        return k, _pose(extr[i], path, frame, f"extrinsics[{i}]", err)


# --------------------------------------------------------------------------------------------


def _read_points(path: Path, frame: str, point_format: Any, record: Path,
                 at: str) -> NDArray[np.float64]:
    """``(N, 3)`` float64 X, Y, Z (LiDAR frame, metres) of a DGP ``.npz`` point cloud (key
    ``data``: an ``(N, C)`` array whose columns ``point_format`` names, or a structured array
    with fields ``X, Y, Z``).  Rows with NaN/inf coordinates are dropped (logged)."""
    try:
        # Open the file here: np.load leaks its own handle when the zip is unreadable.
        with path.open("rb") as fh:
            z = np.load(fh, allow_pickle=False)
            if not isinstance(z, np.lib.npyio.NpzFile) or "data" not in z.files:
                found = z.files if isinstance(z, np.lib.npyio.NpzFile) else "a bare .npy array"
                raise CorruptFileError(f"{where(path, frame, 'data')}: no array 'data' (has "
                                       f"{found}); DGP point clouds are .npz with key 'data'")
            with z:
                arr = z["data"]
    except DstDataError:
        raise
    except (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile, zlib.error) as e:
        raise CorruptFileError(f"{where(path, frame, 'data')}: cannot be read as a DGP point "
                               f"cloud .npz ({type(e).__name__}: {e}); the file may be "
                               "truncated") from None
    if arr.dtype.names is not None:
        if not {"X", "Y", "Z"} <= set(arr.dtype.names):
            raise CorruptFileError(f"{where(path, frame, 'data')}: fields {arr.dtype.names}, "
                                   "expected X, Y, Z")
        xyz = np.stack([arr[c].astype(np.float64) for c in "XYZ"], axis=1)
    else:
        if arr.ndim != 2 or arr.shape[1] < 3 or arr.dtype.kind not in "fiu":
            raise CorruptFileError(f"{where(path, frame, 'data')}: {arr.dtype} array of shape "
                                   f"{arr.shape}, expected numbers of shape (N, ≥3)")
        cols = _xyz_columns(point_format, arr.shape[1], record, frame, f"{at}.point_format")
        xyz = arr[:, cols].astype(np.float64)
    finite = np.isfinite(xyz).all(axis=1)
    if not finite.all():
        log.warning("%s: %d of %d points have NaN/inf coordinates; dropped",
                    where(path, frame), int((~finite).sum()), len(xyz))
        xyz = xyz[finite]
    return xyz


def _xyz_columns(point_format: Any, n_cols: int, record: Path, frame: str,
                 field: str) -> list[int]:
    """Column indices of X, Y, Z: from ``point_format`` (``ChannelType`` names or ids), or
    0, 1, 2 when the record has none (dgp reads such arrays "as XYZI")."""
    if not point_format:
        return [0, 1, 2]
    ids = {0: "X", 1: "Y", 2: "Z"}
    names = [ids.get(c, str(c)) if isinstance(c, int) else str(c).upper() for c in point_format]
    if len(names) != n_cols or not {"X", "Y", "Z"} <= set(names):
        raise CorruptFileError(f"{where(record, frame, field)}: {point_format} does not "
                               f"describe the {n_cols} columns of the point cloud; expected "
                               "one name per column, including X, Y, Z")
    return [names.index(c) for c in "XYZ"]


def _find_dataset_json(root: Path) -> Path:
    """The SceneDataset JSON: ``root`` itself if it is a file, else the one ``*.json`` in
    ``root`` whose content has ``scene_splits``."""
    if root.is_file():
        return root.resolve()
    if not root.is_dir():
        raise MissingFileError(f"{root}: no such dataset folder or dataset JSON")
    found = []
    for p in sorted(root.glob("*.json")):
        try:
            obj = json.loads(p.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, json.JSONDecodeError):
            continue
        if isinstance(obj, dict) and isinstance(obj.get("scene_splits"), dict):
            found.append(p)
    if not found:
        raise MissingFileError(f"{root}: no DGP SceneDataset JSON (a *.json with "
                               "'scene_splits', e.g. ddad.json) at the root; pass the folder "
                               "holding it or its path")
    if len(found) > 1:
        raise UsageError(f"{root}: several SceneDataset JSONs {[p.name for p in found]}; pass "
                         "the path of the one to read")
    return found[0].resolve()


def _split_ids(split: str | None) -> list[str]:
    """``scene_splits`` ids of ``--split`` (empty: all)."""
    if split is None:
        return []
    s = split.strip().lower()
    if s in SPLITS:
        return [SPLITS[s]]
    if s in SPLITS.values():
        return [s]
    raise UsageError(f"DDAD split {split!r} unknown; expected one of {', '.join(SPLITS)} or "
                     f"the DGP ids {', '.join(SPLITS.values())}")


def _split_name(sid: str) -> str:
    return {v: k for k, v in SPLITS.items()}.get(sid, sid)


def _split_order(sid: str) -> tuple[int, str]:
    return (int(sid), sid) if sid.isdigit() else (1 << 30, sid)


def _read_split_file(path: Path | None) -> list[str]:
    """Scene entries of a split file: one per line, ``#`` comments and blanks ignored,
    ``./`` prefixes and trailing ``/`` dropped."""
    if path is None:
        return []
    try:
        lines = Path(path).read_text(encoding="utf-8").splitlines()
    except FileNotFoundError:
        raise MissingFileError(f"{path}: split file is missing") from None
    except (OSError, UnicodeDecodeError) as e:
        raise UsageError(f"{path}: split file cannot be read ({e})") from None
    out = []
    for line in lines:
        entry = line.split("#", 1)[0].strip().rstrip("/")
        while entry.startswith("./"):
            entry = entry[2:]
        if entry:
            out.append(entry)
    if not out:
        raise UsageError(f"{path}: split file lists no scene; expected one scene per line")
    return out
