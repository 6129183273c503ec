"""Synthetic Virtual KITTI 2 writer (layout of ``formats.md`` §2, merged-tree root).

Layout written under ``out`` (recordings become ``Scene01, Scene02, Scene06, Scene18,
Scene20`` — the real scene names, in order — then ``Scene21, Scene22, …``; one variation,
``clone``)::

    Scene01/clone/frames/rgb/Camera_{0,1}/rgb_00000.jpg                   (JPEG, quality 95)
    Scene01/clone/frames/depth/Camera_{0,1}/depth_00000.png               (uint16, cm)
    Scene01/clone/frames/classSegmentation/Camera_{0,1}/classgt_00000.png (RGB, colors.txt)
    Scene01/clone/frames/instanceSegmentation/Camera_{0,1}/instancegt_00000.png  (8-bit "P")
    Scene01/clone/{intrinsic,extrinsic,bbox,info,colors}.txt              (textgt, headers)

* **depth**: z-depth in centimetres, ``round(100·z)``; sky (no hit) and anything at or beyond
  655.35 m is the clip value 65535.
* **classgt**: each Cityscapes trainId of the Recording is painted with the colour of its
  vKITTI2 class (:data:`TRAINID_TO_CLASS`, colours :data:`CLASS_COLOURS` as in ``colors.txt``).
  vKITTI2 has no sidewalk, wall, person, rider, bus, train or two-wheeler classes: sidewalk is
  painted Road (paved ground; an assumption, UNVERIFIED against the real renders), wall →
  Building, fence → GuardRail, bus → Truck, person/rider/train/motorcycle/bicycle → Misc,
  trainId 255 → Undefined.  :data:`CLASS_TO_TRAINID` maps the colours back.
* **instancegt**: 8-bit palette PNG, pixel = ``trackID + 1`` (0 = no vehicle), trackIDs
  ``0, 1, …`` numbering the Recording's vehicle instance ids of the scene in increasing order
  (a scene may hold at most 255 vehicles); ``info.txt`` lists each trackID's label
  (Car/Truck/Van from the majority class of its pixels), model ``Synthetic<instance id>``
  (the Recording's id, so a reader can map back) and colour ``Unknown``.  ``bbox.txt`` has
  one row per visible (frame, camera, track) with the inclusive pixel box, pixel count,
  ``truncation_ratio`` 0 (the unclipped extent is unknown), ``occupancy_ratio`` = pixels / box
  area and ``isMoving``.
  ``pose.txt`` (3-D object poses) is not written: the Recording carries no object boxes.
* **extrinsic.txt**: ``camera_T_world`` (world→camera, OpenCV camera axes), 4×4 row-major,
  rows ``frame*2 + cameraID``.  Its world frame is the vKITTI2-style **y-down** frame
  ``(x, y, z)_vk = (x, −z, y)_ours`` of the Recording's world (z up): a reader recovers our
  z-up world with map4d's fixed ``[[1,0,0],[0,0,1],[0,−1,0]]``, i.e.
  ``world_T_camera = M · inv(extrinsic)``.
* The Recording's LiDAR is ignored (vKITTI2 has dense depth, no scans).

Extra ground truth, written when the Recording carries it (``record_drive(truth=True)``,
``dstdata synth --truth``):

* ``frames/forwardFlow/Camera_{0,1}/flow_00000.png``: the release's forward optical flow
  encoding (3-channel uint16 PNG; read back, as the official snippet does, with
  ``cv2.IMREAD_ANYCOLOR | cv2.IMREAD_ANYDEPTH``: channel 0 (B) ``0`` = invalid (sky), written
  65535 where valid (the release's exact valid value is UNVERIFIED); channels 2 (R) and 1 (G)
  ``(f/(W−1 or H−1) + 1)/2 · 65535`` for the flow's x and y, clipped to ±(W−1), ±(H−1)
  pixels); every frame but a sequence's last (:func:`read_flow`);
* ``frames/staticDepth/Camera_{0,1}/staticDepth_00000.png``: **not a release file** — the
  z-depth of the scene with the moving vehicles removed, in the depth PNG's encoding
  (:func:`read_static_depth`; readers of the release never look for it).
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray
from PIL import Image
from scipy import ndimage

from dstdata.errors import UsageError
from dstdata.synth.recording import CameraSpec, LidarSpec, Recording
from dstdata.synth.writers import RigPreset
from dstdata.synth.writers._checks import rig_overrides
from dstdata.types import Intrinsics, Pose

__all__ = [
    "CAMERAS",
    "CLASS_COLOURS",
    "CLASS_TO_TRAINID",
    "DEPTH_SKY",
    "HEADERS",
    "TRAINID_TO_CLASS",
    "VK_T_WORLD",
    "read_flow",
    "read_static_depth",
    "rig",
    "scene_names",
    "write",
]

log = logging.getLogger(__name__)

CAMERAS = ("Camera_0", "Camera_1")
VARIATION = "clone"
_NATIVE_SIZE = (1242, 375)
_FX = 725.0087
_CX, _CY = 620.5, 187.0
_BASELINE_M = 0.532725
_CAMERA_HEIGHT_M = 1.58  # the paper's vKITTI2 camera height (formats.md §5, UNVERIFIED)
_FPS = 10.0
_SPEED_MPS = 8.0
_JPEG_QUALITY = 95
#: Depth PNG value of sky / anything at or beyond 655.35 m.
DEPTH_SKY = 65535
_REAL_SCENES = ("Scene01", "Scene02", "Scene06", "Scene18", "Scene20")

#: vKITTI2 class colours (RGB), in the order of the real ``colors.txt``.
CLASS_COLOURS: dict[str, tuple[int, int, int]] = {
    "Terrain": (210, 0, 200),
    "Sky": (90, 200, 255),
    "Tree": (0, 199, 0),
    "Vegetation": (90, 240, 0),
    "Building": (140, 140, 140),
    "Road": (100, 60, 100),
    "GuardRail": (250, 100, 255),
    "TrafficSign": (255, 255, 0),
    "TrafficLight": (200, 200, 0),
    "Pole": (255, 130, 0),
    "Misc": (80, 80, 80),
    "Truck": (160, 60, 60),
    "Car": (255, 127, 80),
    "Van": (0, 139, 139),
    "Undefined": (0, 0, 0),
}
#: Cityscapes trainId → vKITTI2 class (ids absent here, and 255, are Undefined).
TRAINID_TO_CLASS: dict[int, str] = {
    0: "Road", 1: "Road", 2: "Building", 3: "Building", 4: "GuardRail", 5: "Pole",
    6: "TrafficLight", 7: "TrafficSign", 8: "Vegetation", 9: "Terrain", 10: "Sky",
    11: "Misc", 12: "Misc", 13: "Car", 14: "Truck", 15: "Truck", 16: "Misc", 17: "Misc",
    18: "Misc",
}  # fmt: skip
#: vKITTI2 class → Cityscapes trainId, for readers (255 = ignore).
CLASS_TO_TRAINID: dict[str, int] = {
    "Terrain": 9, "Sky": 10, "Tree": 8, "Vegetation": 8, "Building": 2, "Road": 0,
    "GuardRail": 4, "TrafficSign": 7, "TrafficLight": 6, "Pole": 5, "Misc": 255, "Truck": 14,
    "Car": 13, "Van": 13, "Undefined": 255,
}  # fmt: skip
#: The exact header line of each textgt file.
HEADERS: dict[str, str] = {
    "intrinsic.txt": "frame cameraID K[0,0] K[1,1] K[0,2] K[1,2]",
    "extrinsic.txt": "frame cameraID r1,1 r1,2 r1,3 t1 r2,1 r2,2 r2,3 t2 r3,1 r3,2 r3,3 t3 0 0 0 1",
    "bbox.txt": "frame cameraID trackID left right top bottom number_pixels truncation_ratio "
    "occupancy_ratio isMoving",
    "info.txt": "trackID label model color",
    "colors.txt": "Category r g b",
}
#: ``vk_T_world``: our z-up world → the vKITTI2-style y-down world frame of ``extrinsic.txt``.
VK_T_WORLD: NDArray[np.float64] = np.array(
    [[1.0, 0.0, 0.0, 0.0], [0.0, 0.0, -1.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]]
)

_LUT = np.zeros((256, 3), dtype=np.uint8)  # trainId → RGB
for _tid in range(256):
    _LUT[_tid] = CLASS_COLOURS[TRAINID_TO_CLASS.get(_tid, "Undefined")]
_VEHICLE_LABELS = {"Car", "Truck", "Van"}
_PALETTE = [0, 0, 0] + [
    int(c) for i in range(1, 256) for c in ((i * 67) % 256, (i * 151) % 256, (i * 213) % 256)
]
_VEHICLE_R_CAMERA = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
_LIDAR_ELEVATIONS = tuple(float(e) for e in np.linspace(2.0, -24.0, 16))


def rig(
    *,
    size: tuple[int, int] | None = None,
    fov_deg: float | None = None,
    fx: float | None = None,
    camera_height_m: float | None = None,
) -> RigPreset:
    """The vKITTI2 rig: ``Camera_0`` (left) and ``Camera_1`` (0.532725 m to its right).

    Defaults: 1242×375 px, ``fx = fy = 725.0087`` px, ``(cx, cy) = (620.5, 187)`` px (the
    image centre), cameras level at 1.58 m, 10 Hz, 8 m/s.  ``size`` ``(W, H)`` keeps the FOV
    (focal scaled by ``W/1242``) and centres the principal point; ``fov_deg`` (degrees) or
    ``fx`` (px) sets the focal; ``camera_height_m`` (metres) the height.  The LiDAR is a cheap
    16-beam placeholder (a Recording needs one; the writer ignores it).  Raises
    :class:`UsageError` for impossible overrides.
    """
    w, h, f, height = rig_overrides(
        "vKITTI2", size=size, fov_deg=fov_deg, fx=fx, camera_height_m=camera_height_m,
        native_size=_NATIVE_SIZE, native_fx=_FX, native_height_m=_CAMERA_HEIGHT_M,
    )
    if size is None:
        cx, cy = _CX, _CY
    else:
        cx, cy = (w - 1) / 2, (h - 1) / 2
    k = Intrinsics(f, f, cx, cy, w, h)
    cams = tuple(
        CameraSpec(name, k, Pose.from_rt(_VEHICLE_R_CAMERA, [1.5, -b, height]))
        for name, b in zip(CAMERAS, (0.0, _BASELINE_M), strict=True)
    )
    lidar = LidarSpec(
        vehicle_T_lidar=Pose.from_rt(np.eye(3), [1.2, 0.0, height + 0.15]),
        elevations_deg=_LIDAR_ELEVATIONS,
        azimuth_step_deg=2.0,
        min_range_m=1.0,
        max_range_m=120.0,
    )
    return RigPreset(cams, lidar, fps=_FPS, speed_mps=_SPEED_MPS, camera_height_m=height)


def scene_names(n: int) -> list[str]:
    """Scene folder names of ``n`` recordings: the five real ones, then ``Scene21, …``."""
    return [_REAL_SCENES[i] if i < len(_REAL_SCENES) else f"Scene{i + 16:02d}" for i in range(n)]


def _num(v: float) -> str:
    """Plain decimal text (up to 10 significant digits), no negative zero."""
    v = float(v)
    return f"{0.0 if abs(v) < 1e-12 else v:.10g}"


def _png(path: Path, array: NDArray[np.uint8] | NDArray[np.uint16], files: list[Path]) -> None:
    if not cv2.imwrite(str(path), array):
        raise OSError(f"cv2.imwrite could not write {path}")
    files.append(path)


def _encode_depth(depth_m: NDArray[np.float32]) -> NDArray[np.uint16]:
    cm = np.rint(depth_m.astype(np.float64) * 100.0)
    cm[(depth_m <= 0) | (cm >= DEPTH_SKY)] = DEPTH_SKY  # sky and far: the clip value
    return np.maximum(cm, 1).astype(np.uint16)


def _encode_flow(flow: NDArray[np.float32], valid: NDArray[np.bool_]) -> NDArray[np.uint16]:
    """``(H, W, 3)`` uint16 in cv2's BGR order: B valid flag, G flow y, R flow x."""
    h, w = valid.shape
    out = np.zeros((h, w, 3), dtype=np.uint16)
    for ch, comp, n in ((2, 0, w), (1, 1, h)):
        norm = np.clip(flow[..., comp].astype(np.float64) / max(n - 1, 1), -1.0, 1.0)
        out[..., ch] = np.rint((norm + 1.0) / 2.0 * 65535.0).astype(np.uint16)
    out[..., 0] = np.where(valid, 65535, 0).astype(np.uint16)
    return out


def read_flow(path: str | Path) -> tuple[NDArray[np.float32], NDArray[np.bool_]]:
    """A ``forwardFlow`` PNG → ``flow`` ``(H, W, 2)`` float32 pixels ``(du, dv)`` (0 where
    invalid) and ``valid`` ``(H, W)`` bool, decoded as the official vKITTI snippet does."""
    bgr = cv2.imread(str(path), cv2.IMREAD_ANYCOLOR | cv2.IMREAD_ANYDEPTH)
    if bgr is None or bgr.dtype != np.uint16 or bgr.ndim != 3 or bgr.shape[2] != 3:
        raise UsageError(f"{path}: not a 3-channel uint16 vKITTI2 flow PNG")
    h, w = bgr.shape[:2]
    valid = bgr[..., 0] != 0
    flow = 2.0 / 65535.0 * bgr[..., 2:0:-1].astype(np.float32) - 1.0
    flow[..., 0] *= w - 1
    flow[..., 1] *= h - 1
    flow[~valid] = 0.0
    return flow.astype(np.float32), valid


def read_static_depth(path: str | Path) -> NDArray[np.float32]:
    """A ``staticDepth`` PNG → ``(H, W)`` float32 metres, 0 = sky or beyond 655.34 m."""
    raw = cv2.imread(str(path), cv2.IMREAD_ANYCOLOR | cv2.IMREAD_ANYDEPTH)
    if raw is None or raw.dtype != np.uint16 or raw.ndim != 2:
        raise UsageError(f"{path}: not a 1-channel uint16 depth PNG")
    return np.where(raw == DEPTH_SKY, 0.0, raw / 100.0).astype(np.float32)


def write(recordings: Sequence[Recording], out: Path) -> list[Path]:
    """Write ``recordings`` (one per scene) as vKITTI2 ``clone`` variations under ``out``.

    Returns the files written, in write order.  Raises :class:`UsageError` when a recording
    lacks ``Camera_0``/``Camera_1``, when a scene has more than 255 vehicle instances, or
    when no recordings are given.
    """
    if not recordings:
        raise UsageError("vKITTI2 writer: no recordings to write")
    out = Path(out)
    files: list[Path] = []
    for rec, scene in zip(recordings, scene_names(len(recordings)), strict=True):
        _write_scene(rec, out / scene / VARIATION, files)
        log.info("vKITTI2: wrote %s/%s (%d frames)", scene, VARIATION, len(rec.frames))
    return files


def _track_ids(rec: Recording) -> NDArray[np.int64]:
    ids: set[int] = set()
    for frame in rec.frames:
        for name in CAMERAS:
            ids.update(int(i) for i in np.unique(frame.cameras[name].instance) if i > 0)
    if len(ids) > 255:
        raise UsageError(
            f"recording {rec.name!r} shows {len(ids)} vehicle instances; vKITTI2's 8-bit "
            "instancegt holds at most 255 per scene: record a shorter drive"
        )
    return np.array(sorted(ids), dtype=np.int64)


def _write_scene(rec: Recording, root: Path, files: list[Path]) -> None:
    names = {c.name for c in rec.cameras}
    missing = [c for c in CAMERAS if c not in names]
    if missing:
        raise UsageError(
            f"recording {rec.name!r} has cameras {sorted(names)}, lacks {missing}; the vKITTI2 "
            "writer needs Camera_0 and Camera_1: record it with vkitti2.rig()"
        )
    tracks = _track_ids(rec)
    lut = np.zeros(int(tracks.max()) + 1 if len(tracks) else 1, dtype=np.uint8)
    lut[tracks] = np.arange(1, len(tracks) + 1)
    frames_dir = root / "frames"
    kinds = ["rgb", "depth", "classSegmentation", "instanceSegmentation"]
    renders = [f.cameras[c] for f in rec.frames for c in CAMERAS]
    if any(r.flow is not None for r in renders):
        kinds.append("forwardFlow")
    if any(r.static_depth is not None for r in renders):
        kinds.append("staticDepth")
    for kind in kinds:
        for cam in CAMERAS:
            (frames_dir / kind / cam).mkdir(parents=True, exist_ok=True)
    intr = [HEADERS["intrinsic.txt"]]
    extr = [HEADERS["extrinsic.txt"]]
    bbox = [HEADERS["bbox.txt"]]
    votes: dict[int, dict[str, int]] = {}
    for i, frame in enumerate(rec.frames):
        for c, cam in enumerate(CAMERAS):
            r = frame.cameras[cam]
            k = rec.camera(cam).intrinsics
            path = frames_dir / "rgb" / cam / f"rgb_{i:05d}.jpg"
            if not cv2.imwrite(str(path), r.image[:, :, ::-1],
                               [cv2.IMWRITE_JPEG_QUALITY, _JPEG_QUALITY]):
                raise OSError(f"cv2.imwrite could not write {path}")
            files.append(path)
            _png(frames_dir / "depth" / cam / f"depth_{i:05d}.png", _encode_depth(r.depth), files)
            if r.flow is not None and r.flow_valid is not None:
                _png(frames_dir / "forwardFlow" / cam / f"flow_{i:05d}.png",
                     _encode_flow(r.flow, r.flow_valid), files)
            if r.static_depth is not None:
                _png(frames_dir / "staticDepth" / cam / f"staticDepth_{i:05d}.png",
                     _encode_depth(r.static_depth), files)
            classgt = _LUT[r.semantic]
            _png(frames_dir / "classSegmentation" / cam / f"classgt_{i:05d}.png",
                 classgt[:, :, ::-1], files)
            inst = lut[r.instance]  # every id of the scene is in `tracks`
            img = Image.frombytes("P", (k.width, k.height), inst.astype(np.uint8).tobytes())
            img.putpalette(_PALETTE)
            path = frames_dir / "instanceSegmentation" / cam / f"instancegt_{i:05d}.png"
            img.save(path, format="PNG")
            files.append(path)
            intr.append(f"{i} {c} " + " ".join(_num(v) for v in (k.fx, k.fy, k.cx, k.cy)))
            cam_T_vk = r.world_T_camera.inverse().matrix @ np.linalg.inv(VK_T_WORLD)
            extr.append(f"{i} {c} " + " ".join(_num(v) for v in cam_T_vk.ravel()))
            bbox += _bbox_rows(i, c, inst, r.semantic, tracks, frame.moving, votes)
    for name, lines in (("intrinsic.txt", intr), ("extrinsic.txt", extr), ("bbox.txt", bbox)):
        _text(root / name, lines, files)
    info = [HEADERS["info.txt"]]
    for t, inst_id in enumerate(tracks):
        v = votes.get(t, {})
        label = max(sorted(v), key=lambda n: v[n]) if v else "Car"
        label = label if label in _VEHICLE_LABELS else "Car"
        info.append(f"{t} {label} Synthetic{inst_id} Unknown")
    _text(root / "info.txt", info, files)
    colours = [HEADERS["colors.txt"]] + [f"{n} {r} {g} {b}" for n, (r, g, b) in
                                         CLASS_COLOURS.items()]
    _text(root / "colors.txt", colours, files)


def _bbox_rows(
    frame: int,
    camera: int,
    inst: NDArray[np.uint8],
    semantic: NDArray[np.uint8],
    tracks: NDArray[np.int64],
    moving: dict[int, bool],
    votes: dict[int, dict[str, int]],
) -> list[str]:
    rows = []
    counts = np.bincount(inst.ravel(), minlength=len(tracks) + 1)
    for label, sl in enumerate(ndimage.find_objects(inst), start=1):
        if sl is None:
            continue
        t = label - 1
        top, bottom, left, right = sl[0].start, sl[0].stop - 1, sl[1].start, sl[1].stop - 1
        n = int(counts[label])
        occupancy = n / ((right - left + 1) * (bottom - top + 1))
        is_moving = moving.get(int(tracks[t]), False)
        rows.append(f"{frame} {camera} {t} {left} {right} {top} {bottom} {n} 0 "
                    f"{occupancy:.7g} {is_moving}")
        cls, cnt = np.unique(semantic[inst == label], return_counts=True)
        v = votes.setdefault(t, {})
        for s, m in zip(cls, cnt, strict=True):
            name = TRAINID_TO_CLASS.get(int(s), "Undefined")
            v[name] = v.get(name, 0) + int(m)
    return rows


def _text(path: Path, lines: list[str], files: list[Path]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines) + "\n", encoding="ascii", newline="\n")
    files.append(path)
