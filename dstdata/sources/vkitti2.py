"""Virtual KITTI 2 (Cabon et al. 2020), read as it ships (``formats.md`` §2).

Layout of one sequence (a scene × variation, e.g. ``Scene01/clone``)::

    <rgb root>/SceneXX/<variation>/frames/rgb/Camera_{0,1}/rgb_00000.jpg
    <depth root>/SceneXX/<variation>/frames/depth/Camera_{0,1}/depth_00000.png
    <class root>/SceneXX/<variation>/frames/classSegmentation/Camera_{0,1}/classgt_00000.png
    <inst root>/SceneXX/<variation>/frames/instanceSegmentation/Camera_{0,1}/instancegt_00000.png
    <textgt root>/SceneXX/<variation>/{intrinsic,extrinsic,colors,bbox}.txt

Both root conventions are accepted: the **merged tree** (every ``<… root>`` is ``ROOT``) and
**one root per modality**, i.e. ``ROOT`` holds the release's tarballs unpacked side by side
(``vkitti_2.0.3_rgb/``, ``vkitti_2.0.3_depth/``, ``vkitti_2.0.3_textgt/`` … or vidar's
``rgb/``, ``depth/``, ``textgt/`` …).  Each modality root is found by what it contains
(``Scene*/*/frames/<modality>/`` or ``Scene*/*/intrinsic.txt``), never by its folder name, and
paths are built from their parts (never by replacing ``rgb`` in a path string, vidar's
pitfall).  Files must resolve inside their modality root (a modality root may itself be a
symlink).  RGB and textgt are required; depth, class and instance maps are read when their
root exists.

What is stored, per frame of the chosen camera:

* intrinsics from ``intrinsic.txt`` rows ``frame cameraID K[0,0] K[1,1] K[0,2] K[1,2]`` (px),
  at the size of the RGB image; rows are matched by their ``frame cameraID`` columns;
* ``world_T_camera`` = inverse of the ``extrinsic.txt`` row (world→camera, 4×4 row-major,
  OpenCV camera axes).  The world is vKITTI2's own **y-down** frame, stored as given: one fixed
  world frame per sequence is all the store needs;
* depth: uint16 PNG in centimetres of z-depth, ``/100`` → metres; the 655.35 m clip (65535,
  sky and anything farther) is stored as 0 (invalid); depth kind ``dense``;
* semantic: each pixel's RGB looked up in the sequence's ``colors.txt`` (by colour, never by an
  assumed id order) → vKITTI2 class → Cityscapes trainId (:data:`CLASS_TO_TRAINID`, 255 =
  ignore); a colour missing from ``colors.txt`` is a :class:`CorruptFileError`;
* instance: the 8-bit palette ``instancegt`` PNG's raw index (``trackID + 1``, 0 = none) as
  uint16;
* motion (with the instance maps): ``bbox.txt``'s ``isMoving`` of each (frame, cameraID,
  trackID) row painted on that track's instance pixels — 1 where the object moves in that
  frame, 0 elsewhere; a track seen in ``instancegt`` without a ``bbox.txt`` row for the frame
  and camera is a :class:`CorruptFileError` (field ``motion``);
* timestamps: vKITTI2 has none, so frame index × 100 ms (10 Hz, the KITTI rate it clones);
* camera height: :data:`CAMERA_HEIGHT_M` (the paper's 1.58 m; the extrinsics carry no ground).

``options.camera``: ``Camera_0`` (default; also ``0``), ``Camera_1`` (``1``) or ``both``.
``options.split``: a variation name, or several separated by commas (``clone,fog``); the
variation is then recorded as each frame's split.  Without it every variation is read and
split is empty.  ``options.test_fraction`` ``f`` (the paper's 0.1) replaces that label with a
per-sequence train/test split, whatever variations are selected: of each sequence's ``n``
frames (per camera, in frame order) the first ``⌊(1 − f)·n + ½⌋`` are ``train``, the rest
``test`` — consecutive frames, so a temporal triplet crosses the cut only at its one boundary
(``dsttrain`` leaves test frames out of training samples altogether, docs/pipeline.md).
Per-frame problems are raised when that frame is loaded, so ``--on-error skip`` reports
them.  See ``docs/sources/vkitti2.md``.
"""

from __future__ import annotations

import logging
import math
import re
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
from numpy.typing import NDArray
from PIL import Image

from dstdata import errors
from dstdata.errors import (
    CalibrationError,
    CorruptFileError,
    IntrinsicsError,
    MissingFileError,
    UsageError,
)
from dstdata.sources._common import (
    image_size,
    read_image,
    read_png_uint16,
    read_rgb,
    resolve_inside,
    where,
)
from dstdata.sources.base import FrameRef, SourceOptions
from dstdata.types import Frame, Intrinsics, Pose

__all__ = ["CAMERAS", "CAMERA_HEIGHT_M", "CLASS_TO_TRAINID", "DEPTH_CAP_M", "DEPTH_SKY",
           "FPS", "VARIATIONS", "VKitti2Source", "decode_classgt", "motion_plane", "read_bbox",
           "read_colors", "read_extrinsics", "read_intrinsics", "train_count"]

log = logging.getLogger(__name__)

DATASET = "vkitti2"
#: The paper's vKITTI2 camera height above the road (metres; formats.md §5, UNVERIFIED).
CAMERA_HEIGHT_M = 1.58
#: Cameras: ``Camera_0`` left, ``Camera_1`` right (cameraID 0 / 1 in the textgt files).
CAMERAS = ("Camera_0", "Camera_1")
#: The release's variations (any other folder with ``frames/rgb`` is read too).
VARIATIONS = ("15-deg-left", "15-deg-right", "30-deg-left", "30-deg-right", "clone", "fog",
              "morning", "overcast", "rain", "sunset")
#: Frame rate assumed for timestamps (vKITTI2 ships none).
FPS = 10.0
#: Depth PNG value of the clip (655.35 m: sky and anything farther); stored as 0.
DEPTH_SKY = 65535
#: Largest depth a vKITTI2 PNG can hold (metres); recorded as the domain's ``depth_cap_m``.
DEPTH_CAP_M = 655.35
_CM_PER_M = 100.0
#: vKITTI2 class name (``colors.txt``) → Cityscapes trainId; 255 = ignore.  GuardRail → fence
#: (4, the nearest trainable class; Cityscapes' own "guard rail" label is void), Tree and
#: Vegetation → vegetation, Van → car (Cityscapes' car includes vans), Misc and Undefined →
#: ignore.  Names not listed here map to 255 with a warning.
CLASS_TO_TRAINID: dict[str, int] = {
    "Road": 0, "Building": 2, "GuardRail": 4, "Pole": 5, "TrafficLight": 6, "TrafficSign": 7,
    "Tree": 8, "Vegetation": 8, "Terrain": 9, "Sky": 10, "Car": 13, "Van": 13, "Truck": 14,
    "Misc": 255, "Undefined": 255,
}  # fmt: skip
_IGNORE = 255

_HEADERS = {
    "intrinsic.txt": "frame cameraID K[0,0] K[1,1] K[0,2] K[1,2]",
    "extrinsic.txt": "frame cameraID r1,1 r1,2 r1,3 t1 r2,1 r2,2 r2,3 t2 r3,1 r3,2 r3,3 t3 0 0 0 1",
    "colors.txt": "Category r g b",
    "bbox.txt": "frame cameraID trackID left right top bottom number_pixels truncation_ratio "
                "occupancy_ratio isMoving",
}
_BBOX_COLUMNS = 11
_MOVING_WORDS = {"true": True, "1": True, "false": False, "0": False}
_K_FIELDS = ("K[0,0]", "K[1,1]", "K[0,2]", "K[1,2]")
#: modality folder under ``frames/`` → file name prefix and extension.
_MODALITIES = {"rgb": ("rgb", ".jpg"), "depth": ("depth", ".png"),
               "classSegmentation": ("classgt", ".png"),
               "instanceSegmentation": ("instancegt", ".png")}
_CAMERA_ALIASES = {"camera_0": ("Camera_0",), "0": ("Camera_0",), "camera_1": ("Camera_1",),
                   "1": ("Camera_1",), "both": CAMERAS}
_SCENE_RE = re.compile(r"Scene\d+")
_RGB_RE = re.compile(r"rgb_(\d+)\.(?:jpg|jpeg|png)")
_ROT_REPAIR_TOL = 1e-4  # extrinsics are printed with limited digits: re-orthonormalise


def _label(sequence: str, key: str, camera: str) -> str:
    """How errors name a frame: ``vkitti2/Scene01/clone/00003 Camera_1``."""
    return f"{DATASET}/{sequence}/{key} {camera}"


# ------------------------------------------------------------------------------ textgt


#: A parsed textgt table: (frame, cameraID) → (line number, numbers), or what is wrong with
#: its row (``line n: …``).
Rows = dict[tuple[int, int], tuple[int, NDArray[np.float64]] | str]


def _text_lines(path: Path, frame: str | None, field: str) -> list[str]:
    if not path.is_file():
        raise MissingFileError(f"{where(path, frame, field)}: textgt file is missing")
    try:
        return path.read_text(encoding="ascii", errors="replace").splitlines()
    except OSError as e:
        raise CorruptFileError(f"{where(path, frame, field)}: cannot be read: {e}") from e


def _read_rows(path: Path, n_values: int, frame: str | None, field: str) -> Rows:
    """The rows ``frame cameraID v1 … vn`` of a textgt file after its header.

    A row whose numbers are malformed (wrong count, not numeric) is kept as the error of its
    ``(frame, cameraID)``; when even those two columns are unreadable, the error goes to the
    key its position implies (row ``frame*2 + cameraID``, formats.md §2.3)."""
    lines = _text_lines(path, frame, field)
    header = _HEADERS[path.name]
    if not lines or " ".join(lines[0].split()) != header:
        got = lines[0][:60] if lines else "an empty file"
        raise CalibrationError(f"{where(path, frame, 'line 1')}: header is {got!r}, expected "
                               f"{header!r}")
    rows: Rows = {}
    for n, line in enumerate(lines[1:], start=2):
        if not line.strip():
            continue
        parts = line.split()
        try:
            key = (int(parts[0]), int(parts[1]))
        except (ValueError, IndexError):
            key = ((n - 2) // 2, (n - 2) % 2)
            rows.setdefault(key, f"line {n} {line.strip()[:60]!r} does not start with "
                            "'frame cameraID' integers")
            continue
        try:
            values = np.array([float(v) for v in parts[2:]], dtype=np.float64)
            if values.size != n_values:
                raise ValueError(f"{values.size} numbers after 'frame cameraID'")
        except ValueError as e:
            rows[key] = (f"line {n} {line.strip()[:80]!r} is malformed ({e}); expected "
                         f"'frame cameraID' + {n_values} numbers ({header!r})")
            continue
        if key in rows and not isinstance(rows[key], str):
            rows[key] = f"line {n} is a second row for frame {key[0]} camera {key[1]}"
            continue
        rows[key] = (n, values)
    return rows


def _row(rows: Rows, path: Path, index: int, cam: int, frame: str, field: str
         ) -> tuple[int, NDArray[np.float64]]:
    """The row of ``(index, cam)``, or a CalibrationError naming the file, the frame, the field
    and what is wrong with the row (malformed, duplicated or missing)."""
    got = rows.get((index, cam))
    if got is None:
        raise CalibrationError(f"{where(path, frame, field)}: no row for frame {index} camera "
                               f"{cam}; expected one line '{index} {cam} …' per frame and camera")
    if isinstance(got, str):
        raise CalibrationError(f"{where(path, frame, field)}: {got}")
    return got


def read_intrinsics(path: Path, *, frame: str | None = None) -> Rows:
    """``intrinsic.txt``: (frame, cameraID) → (line, ``[fx, fy, cx, cy]`` px)."""
    return _read_rows(path, 4, frame, "intrinsic")


def read_extrinsics(path: Path, *, frame: str | None = None) -> Rows:
    """``extrinsic.txt``: (frame, cameraID) → (line, 16 numbers of ``camera_T_world``
    row-major, metres)."""
    return _read_rows(path, 16, frame, "extrinsic")


def _intrinsics(values: NDArray[np.float64], line: int, size: tuple[int, int], path: Path,
                frame: str) -> Intrinsics:
    for name, v in zip(_K_FIELDS, values, strict=True):
        if not np.isfinite(v):
            raise IntrinsicsError(f"{where(path, frame, name)}: line {line} has {name} = {v}; "
                                  "expected a finite number")
    try:
        fx, fy, cx, cy = (float(v) for v in values)
        return Intrinsics(fx, fy, cx, cy, size[0], size[1])
    except errors.InvalidValueError as e:
        raise IntrinsicsError(f"{where(path, frame, 'intrinsic')}: line {line}: {e}") from None


def _pose(values: NDArray[np.float64], line: int, path: Path, frame: str) -> Pose:
    """``world_T_camera`` from one extrinsic row (world→camera): re-orthonormalised when
    within :data:`_ROT_REPAIR_TOL` of a rotation, then inverted."""
    m = values.reshape(4, 4)
    what = f"{where(path, frame, 'extrinsic')}: line {line}"
    if not np.all(np.isfinite(m)):
        raise CalibrationError(f"{what} holds non-finite values; expected finite numbers")
    if not np.allclose(m[3], [0, 0, 0, 1], atol=1e-6):
        raise CalibrationError(f"{what}: last row {m[3].tolist()}, expected [0, 0, 0, 1]")
    r = m[:3, :3]
    err = float(np.abs(r @ r.T - np.eye(3)).max())
    if err > _ROT_REPAIR_TOL or np.linalg.det(r) <= 0:
        raise CalibrationError(f"{what}: rotation is not orthonormal (max |R·Rᵀ − I| = "
                               f"{err:.3g}); expected a rigid world→camera transform")
    u, _, vt = np.linalg.svd(r)
    fixed = m.copy()
    fixed[:3, :3] = u @ vt
    fixed[3] = [0.0, 0.0, 0.0, 1.0]
    return Pose(fixed).inverse()


# ------------------------------------------------------------------------ segmentation


def read_colors(path: Path, *, frame: str | None = None) -> dict[int, str]:
    """``colors.txt`` (``Category r g b``) → ``{0xRRGGBB: category}``."""
    lines = _text_lines(path, frame, "colors")
    header = _HEADERS["colors.txt"]
    if not lines or " ".join(lines[0].split()) != header:
        raise CalibrationError(f"{where(path, frame, 'line 1')}: header is "
                               f"{(lines[0][:60] if lines else '')!r}, expected {header!r}")
    out: dict[int, str] = {}
    for n, line in enumerate(lines[1:], start=2):
        parts = line.split()
        if not parts:
            continue
        try:
            r, g, b = (int(v) for v in parts[1:])
            if not all(0 <= c <= 255 for c in (r, g, b)):
                raise ValueError
        except ValueError:
            raise CalibrationError(f"{where(path, frame, f'line {n}')}: {line.strip()[:60]!r}, "
                                   "expected 'Category r g b' with 0-255 integers") from None
        out[(r << 16) | (g << 8) | b] = parts[0]
    return out


def decode_classgt(rgb: NDArray[np.uint8], colours: dict[int, str], *, path: Path,
                   frame: str) -> NDArray[np.uint8]:
    """Cityscapes trainIds ``(H, W)`` uint8 of a classgt image ``(H, W, 3)`` RGB, through
    ``colours`` (:func:`read_colors`) and :data:`CLASS_TO_TRAINID`."""
    codes = ((rgb[..., 0].astype(np.uint32) << 16) | (rgb[..., 1].astype(np.uint32) << 8)
             | rgb[..., 2].astype(np.uint32))
    keys = np.array(sorted(colours), dtype=np.uint32)
    unknown_names = sorted({n for n in colours.values() if n not in CLASS_TO_TRAINID})
    if unknown_names:
        log.warning("vkitti2: %s: classes %s have no Cityscapes trainId; stored as 255", path,
                    unknown_names)
    ids = np.array([CLASS_TO_TRAINID.get(colours[int(k)], _IGNORE) for k in keys],
                   dtype=np.uint8)
    pos = np.clip(np.searchsorted(keys, codes), 0, max(len(keys) - 1, 0))
    bad = keys[pos] != codes if len(keys) else np.ones(codes.shape, dtype=bool)
    if bad.any():
        y, x = (int(v[0]) for v in np.nonzero(bad))
        c = int(codes[y, x])
        raise CorruptFileError(
            f"{where(path, frame, 'semantic')}: {int(bad.sum())} pixels have colours not in "
            f"colors.txt, first RGB ({c >> 16}, {(c >> 8) & 255}, {c & 255}) at x={x}, y={y}; "
            "expected only the colours colors.txt lists")
    out: NDArray[np.uint8] = ids[pos]
    return out


def read_instance(path: Path, *, frame: str, size: tuple[int, int]) -> NDArray[np.uint16]:
    """An ``instancegt`` PNG's raw values ``(H, W)`` uint16 (``trackID + 1``, 0 = none): the
    palette index of an 8-bit "P"/"L" image (a 16-bit one is taken as is)."""
    if not path.is_file():
        raise MissingFileError(f"{where(path, frame, 'instance')}: file is missing")
    try:
        with Image.open(path) as img:
            mode = img.mode
            arr = np.asarray(img)
    except (OSError, SyntaxError, ValueError) as e:
        raise CorruptFileError(f"{where(path, frame, 'instance')}: cannot be decoded as a PNG: "
                               f"{e}") from None
    if mode not in ("P", "L", "I;16", "I") or arr.ndim != 2:
        raise CorruptFileError(f"{where(path, frame, 'instance')}: PNG mode {mode!r} shape "
                               f"{arr.shape}, expected a single-channel palette image")
    if (arr.shape[1], arr.shape[0]) != size:
        raise CorruptFileError(f"{where(path, frame, 'instance')}: PNG is {arr.shape[1]}x"
                               f"{arr.shape[0]}, expected {size[0]}x{size[1]}")
    if arr.min(initial=0) < 0 or arr.max(initial=0) > 65535:
        raise CorruptFileError(f"{where(path, frame, 'instance')}: values outside 0-65535")
    return arr.astype(np.uint16)


#: A parsed ``bbox.txt``: (frame, cameraID) → {trackID: isMoving}, or what is wrong with the
#: rows of that frame and camera (``line n: …``).
MovingRows = dict[tuple[int, int], dict[int, bool] | str]


def read_bbox(path: Path, *, frame: str | None = None) -> MovingRows:
    """``bbox.txt`` (header ``frame cameraID trackID left right top bottom number_pixels
    truncation_ratio occupancy_ratio isMoving``) → (frame, cameraID) → {trackID: isMoving}.

    ``isMoving`` is ``True``/``False`` in the release (``1``/``0`` accepted).  A malformed row,
    or two rows of one (frame, cameraID, trackID) that disagree, becomes the error of its
    (frame, cameraID), raised when that frame is loaded (so ``--on-error skip`` drops only
    it); a missing file or header is a :class:`CorruptFileError`/:class:`MissingFileError`
    at once."""
    lines = _text_lines(path, frame, "motion")
    header = _HEADERS["bbox.txt"]
    if not lines or " ".join(lines[0].split()) != header:
        got = lines[0][:60] if lines else "an empty file"
        raise CorruptFileError(f"{where(path, frame, 'motion')}: line 1 (header) is {got!r}, "
                               f"expected {header!r}")
    rows: MovingRows = {}
    for n, line in enumerate(lines[1:], start=2):
        parts = line.split()
        if not parts:
            continue
        try:
            key = (int(parts[0]), int(parts[1]))
        except (ValueError, IndexError):
            raise CorruptFileError(
                f"{where(path, frame, 'motion')}: line {n} {line.strip()[:60]!r} does not "
                "start with 'frame cameraID' integers") from None
        if isinstance(rows.get(key), str):
            continue
        moving = _MOVING_WORDS.get(parts[-1].lower()) if len(parts) == _BBOX_COLUMNS else None
        try:
            track = int(parts[2])
            if track < 0:
                raise ValueError
        except (ValueError, IndexError):
            track = -1
        if moving is None or track < 0:
            rows[key] = (f"line {n} {line.strip()[:80]!r} is malformed; expected {_BBOX_COLUMNS} "
                         f"columns ({header!r}) with a trackID ≥ 0 and isMoving True or False")
            continue
        tracks = rows.setdefault(key, {})
        assert isinstance(tracks, dict)
        if tracks.get(track, moving) != moving:
            rows[key] = (f"line {n}: frame {key[0]} camera {key[1]} track {track} has rows "
                         "with isMoving True and False; expected one value")
            continue
        tracks[track] = moving
    return rows


def motion_plane(instance: NDArray[np.uint16], moving: dict[int, bool], *, path: Path,
                 frame: str) -> NDArray[np.uint8]:
    """``(H, W)`` uint8: 1 on the pixels of tracks that move (``instance`` = trackID + 1),
    0 elsewhere.  A track in ``instance`` that ``moving`` (the frame's ``bbox.txt`` rows)
    does not list is a :class:`CorruptFileError` naming it and its pixel count."""
    ids, counts = np.unique(instance[instance > 0], return_counts=True)
    unknown = [(int(i) - 1, int(c)) for i, c in zip(ids, counts, strict=True)
               if int(i) - 1 not in moving]
    if unknown:
        listed = ", ".join(f"track {t} ({c} px)" for t, c in unknown[:5])
        raise CorruptFileError(
            f"{where(path, frame, 'motion')}: instancegt shows {listed} but bbox.txt has no "
            "row for it in this frame and camera; expected one row per visible track "
            f"(bbox.txt lists tracks {sorted(moving)})")
    lut = np.zeros(int(ids.max()) + 1 if ids.size else 1, dtype=np.uint8)
    for i in ids:
        lut[i] = 1 if moving[int(i) - 1] else 0
    out: NDArray[np.uint8] = lut[instance]
    return out


# ------------------------------------------------------------------------------ layout


@dataclass(frozen=True)
class Layout:
    """Where each modality lives, as folders relative to the root ("" = the root itself;
    None = absent): the keys of ``_MODALITIES`` plus ``textgt``."""

    roots: dict[str, str | None]

    @property
    def convention(self) -> str:
        found = [v for v in self.roots.values() if v is not None]
        return "merged" if all(v == "" for v in found) else "per-modality"


def _holds(base: Path, modality: str) -> bool:
    pattern = "Scene*/*/intrinsic.txt" if modality == "textgt" else f"Scene*/*/frames/{modality}"
    return any(True for _ in base.glob(pattern))


def find_layout(root: Path) -> Layout:
    """Find each modality's root: ``root`` itself, else the one subfolder that holds it."""
    subs = sorted(d for d in root.iterdir() if d.is_dir() and not _SCENE_RE.fullmatch(d.name))
    roots: dict[str, str | None] = {}
    for modality in (*_MODALITIES, "textgt"):
        if _holds(root, modality):
            roots[modality] = ""
            continue
        hits = [d.name for d in subs if _holds(d, modality)]
        if len(hits) > 1:
            raise UsageError(f"{root}: {modality} is in several folders {hits}; expected one "
                             "root per modality (point ROOT at one copy)")
        roots[modality] = hits[0] if hits else None
    for need, what in (("rgb", "Scene*/<variation>/frames/rgb/"),
                       ("textgt", "Scene*/<variation>/intrinsic.txt")):
        if roots[need] is None:
            raise MissingFileError(f"{root}: no {what} here or in a subfolder; expected a "
                                   "vKITTI2 merged tree or one root per modality (rgb, "
                                   "textgt, depth, …)")
    return Layout(roots)


# ------------------------------------------------------------------------------ source


def train_count(n: int, test_fraction: float) -> int:
    """Frames of an ``n``-frame sequence in ``train`` (the first ones): ``⌊(1 − f)·n + ½⌋``.

    >>> train_count(447, 0.1), train_count(10, 0.1), train_count(5, 0.1)
    (402, 9, 5)
    """
    return math.floor((1.0 - test_fraction) * n + 0.5)



class VKitti2Source:
    """The Virtual KITTI 2 adapter (see the module docstring for what is read and how)."""

    name: ClassVar[str] = DATASET
    #: options of SourceOptions only this adapter reads (others refuse them)
    EXTRA_OPTIONS: ClassVar[tuple[str, ...]] = ("test_fraction",)

    def __init__(self, root: Path, options: SourceOptions | None = None) -> None:
        self.root = Path(root)
        self.options = options or SourceOptions()
        o = self.options
        key = "camera_0" if o.camera is None else str(o.camera).strip().lower()
        if key not in _CAMERA_ALIASES:
            raise UsageError(f"vkitti2: camera {o.camera!r}, expected Camera_0, Camera_1 (or 0, "
                             "1) or both")
        self._cameras: tuple[str, ...] = _CAMERA_ALIASES[key]
        if o.split_file is not None:
            raise UsageError("vkitti2: has no split files; use --split VARIATION[,VARIATION…] "
                             f"(one of {', '.join(VARIATIONS)})")
        if o.depth not in (None, "dense"):
            raise UsageError(f"vkitti2: depth {o.depth!r}, expected 'dense' (the only kind)")
        self._variations: tuple[str, ...] | None = None
        if o.split is not None:
            self._variations = tuple(v.strip() for v in str(o.split).split(",") if v.strip())
            if not self._variations:
                raise UsageError(f"vkitti2: split {o.split!r} names no variation")
        f = o.test_fraction
        if f is not None and not (isinstance(f, int | float) and 0.0 < f < 1.0):
            raise UsageError(f"vkitti2: test_fraction {f!r}, expected a fraction in (0, 1) "
                             "(the paper: 0.1)")
        if not self.root.is_dir():
            raise MissingFileError(f"{self.root}: vKITTI2 root folder is missing")
        self._layout: Layout | None = None
        self._refs: list[FrameRef] | None = None
        self._cache: dict[Any, Any] = {}

    def __getstate__(self) -> dict[str, Any]:
        state = dict(self.__dict__)
        state["_cache"] = {}  # per-process parse caches are not shipped to workers
        return state

    @property
    def layout(self) -> Layout:
        """Where each modality lives (found on first use)."""
        if self._layout is None:
            self._layout = find_layout(self.root)
            log.info("vkitti2: %s layout under %s: %s", self._layout.convention, self.root,
                     self._layout.roots)
        return self._layout

    @property
    def arrays(self) -> tuple[str, ...]:
        have = self.layout.roots
        out = ["image"]
        out += [a for m, a in (("depth", "depth"), ("classSegmentation", "semantic"),
                               ("instanceSegmentation", "instance")) if have[m] is not None]
        if have["instanceSegmentation"] is not None:
            out.append("motion")  # bbox.txt's isMoving on the instance pixels
        return tuple(sorted(out))

    def _base(self, modality: str) -> Path:
        sub = self.layout.roots[modality]
        return self.root if not sub else self.root / sub

    def _rel(self, modality: str, inner: str) -> str:
        """A path inside ``modality``'s root, made relative to the dataset root."""
        sub = self.layout.roots[modality]
        return f"{sub}/{inner}" if sub else inner

    # -- planning ---------------------------------------------------------------------
    def sequences(self) -> list[str]:
        """``SceneXX/<variation>`` of every selected sequence that has RGB frames."""
        rgb = self._base("rgb")
        found = sorted(f"{d.parent.parent.parent.name}/{d.parent.parent.name}"
                       for d in rgb.glob("Scene*/*/frames/rgb")
                       if _SCENE_RE.fullmatch(d.parent.parent.parent.name) and d.is_dir())
        if self._variations is None:
            return found
        have = sorted({s.split("/")[1] for s in found})
        missing = [v for v in self._variations if v not in have]
        if missing:
            raise UsageError(f"vkitti2: split {self.options.split!r}: variations {missing} are "
                             f"not under {rgb}; found {have}")
        return [s for s in found if s.split("/")[1] in self._variations]

    def plan(self) -> list[FrameRef]:
        """Every frame of the selected sequences and cameras, in (sequence, camera, frame)
        order; cached.  Only folder listings and one image header per sequence are read."""
        if self._refs is None:
            refs = [ref for seq in self.sequences() for cam in self._cameras
                    for ref in self._plan_camera(seq, cam)]
            self._refs = refs
            log.info("vkitti2: planned %d frames from %s", len(refs), self.root)
        return list(self._refs)

    def _plan_camera(self, seq: str, cam: str) -> list[FrameRef]:
        folder = self._base("rgb") / seq / "frames" / "rgb" / cam
        frames = sorted(((int(m.group(1)), m.group(1), p.name) for p in folder.glob("rgb_*")
                         if (m := _RGB_RE.fullmatch(p.name))), key=lambda t: t[0])
        if not frames:
            log.warning("vkitti2: %s has no rgb_*.jpg frames", folder)
            return []
        size = self._plan_size(seq, cam, frames)
        refs = [self._ref(seq, cam, index, digits, rgb_name, size)
                for index, digits, rgb_name in frames]
        f = self.options.test_fraction
        if f is not None:
            n_train = train_count(len(refs), f)
            refs = [replace(r, split="train" if k < n_train else "test")
                    for k, r in enumerate(refs)]
        return refs

    def _plan_size(self, seq: str, cam: str, frames: list[tuple[int, str, str]]
                   ) -> tuple[int, int]:
        """The sequence's image size: the first RGB (else depth PNG) header that reads, so a
        damaged frame is reported when it is loaded, not while planning."""
        for _, digits, rgb_name in frames:
            size = image_size(self._base("rgb") / seq / "frames" / "rgb" / cam / rgb_name)
            if size is None and self.layout.roots["depth"] is not None:
                size = image_size(self._base("depth") / seq / "frames" / "depth" / cam
                                 / f"depth_{digits}.png")
            if size is not None:
                return size
        return (1, 1)

    def _ref(self, seq: str, cam: str, index: int, digits: str, rgb_name: str,
             size: tuple[int, int]) -> FrameRef:
        inner = {"rgb": f"{seq}/frames/rgb/{cam}/{rgb_name}"}
        for modality, (prefix, ext) in _MODALITIES.items():
            if modality != "rgb" and self.layout.roots[modality] is not None:
                inner[modality] = f"{seq}/frames/{modality}/{cam}/{prefix}_{digits}{ext}"
        for name, needs in (("intrinsic.txt", "rgb"), ("extrinsic.txt", "rgb"),
                            ("colors.txt", "classSegmentation"),
                            ("bbox.txt", "instanceSegmentation")):
            if needs in inner:
                inner[name] = f"{seq}/{name}"
        files = tuple(self._rel("textgt" if k.endswith(".txt") else k, v)
                      for k, v in inner.items())
        split = seq.split("/")[1] if self._variations is not None else ""
        return FrameRef(sequence=seq, frame_key=digits, camera=cam,
                        timestamp_us=round(index * 1e6 / FPS), width=size[0], height=size[1],
                        split=split, files=files,
                        payload={"index": index, "cam": CAMERAS.index(cam), "inner": inner})

    # -- loading ----------------------------------------------------------------------
    def _path(self, modality: str, inner: str, frame: str, field: str) -> Path:
        return resolve_inside(self._base(modality), inner, frame=frame, field=field)

    def _parsed(self, inner: str, parse: Callable[..., Any], frame: str, field: str) -> Any:
        """A textgt file parsed once per process (failures are not cached: each frame that
        needs the file names itself)."""
        key = ("textgt", inner)
        if key not in self._cache:
            self._cache[key] = parse(self._path("textgt", inner, frame, field), frame=frame)
        return self._cache[key]

    def load(self, ref: FrameRef) -> Frame:
        """Decode one planned frame, or raise the error naming its file, frame and field."""
        p = ref.payload
        inner: dict[str, str] = p["inner"]
        name = _label(ref.sequence, ref.frame_key, ref.camera)
        size = (ref.width, ref.height)
        k_path = self._path("textgt", inner["intrinsic.txt"], name, "intrinsic")
        line, values = _row(self._parsed(inner["intrinsic.txt"], read_intrinsics, name,
                                         "intrinsic"), k_path, p["index"], p["cam"], name,
                            "intrinsic")
        k = _intrinsics(values, line, size, k_path, name)
        e_path = self._path("textgt", inner["extrinsic.txt"], name, "extrinsic")
        line, values = _row(self._parsed(inner["extrinsic.txt"], read_extrinsics, name,
                                         "extrinsic"), e_path, p["index"], p["cam"], name,
                            "extrinsic")
        pose = _pose(values, line, e_path, name)
        image_file = read_image(self._path("rgb", inner["rgb"], name, "image"), frame=name,
                                size=size)
        depth = None
        if "depth" in inner:
            raw = read_png_uint16(self._path("depth", inner["depth"], name, "depth"),
                                  frame=name, field="depth", size=size)
            depth = np.where(raw == DEPTH_SKY, np.float32(0.0),
                             raw.astype(np.float32) / np.float32(_CM_PER_M))
        semantic = self._semantic(inner, name, size)
        instance = motion = None
        if "instanceSegmentation" in inner:
            instance = read_instance(self._path("instanceSegmentation",
                                                inner["instanceSegmentation"], name, "instance"),
                                     frame=name, size=size)
            motion = self._motion(inner, instance, p["index"], p["cam"], name)
        return Frame(
            image=image_file.decoded, intrinsics=k, dataset=DATASET, sequence=ref.sequence,
            frame_key=ref.frame_key, camera=ref.camera, timestamp_us=ref.timestamp_us,
            depth=depth, depth_kind="none" if depth is None else "dense", semantic=semantic,
            instance=instance, motion=motion, world_T_camera=pose, camera_height_m=CAMERA_HEIGHT_M,
            split=ref.split, source_files=ref.files, image_file=image_file,
        )

    def _semantic(self, inner: dict[str, str], name: str, size: tuple[int, int]
                  ) -> NDArray[np.uint8] | None:
        if "classSegmentation" not in inner:
            return None
        colours = self._parsed(inner["colors.txt"], read_colors, name, "colors")
        path = self._path("classSegmentation", inner["classSegmentation"], name, "semantic")
        try:
            rgb = read_rgb(path, frame=name, size=size)
        except CorruptFileError as e:  # read_rgb names the field "image"
            raise CorruptFileError(str(e).replace("field image", "field semantic")) from None
        return decode_classgt(rgb, colours, path=path, frame=name)

    def _motion(self, inner: dict[str, str], instance: NDArray[np.uint16], index: int,
                cam: int, name: str) -> NDArray[np.uint8]:
        """1 on the pixels of the tracks ``bbox.txt`` marks ``isMoving`` in this frame."""
        path = self._path("textgt", inner["bbox.txt"], name, "motion")
        rows: MovingRows = self._parsed(inner["bbox.txt"], read_bbox, name, "motion")
        got = rows.get((index, cam), {})
        if isinstance(got, str):
            raise CorruptFileError(f"{where(path, name, 'motion')}: {got}")
        return motion_plane(instance, got, path=path, frame=name)

    def domain_attrs(self) -> dict[str, Any]:
        """``dataset``, ``camera``, layout, variations, depth encoding and cap, class mapping,
        camera height and the assumed frame rate."""
        refs = self.plan()
        cams = sorted({r.camera for r in refs}) or list(self._cameras)
        return {
            "dataset": DATASET,
            "camera": cams[0] if len(cams) == 1 else ",".join(cams),
            "layout": self.layout.convention,
            "modality_roots": {k: v for k, v in self.layout.roots.items() if v is not None},
            "variations": sorted({r.sequence.split("/")[1] for r in refs}),
            "split": self.options.split or "",
            "test_fraction": self.options.test_fraction,
            "depth_source": "dense",
            "depth_encoding": "uint16 cm of z-depth; 65535 (655.35 m clip, sky) stored as 0",
            "depth_cap_m": DEPTH_CAP_M,
            "semantic": "Cityscapes trainIds from colors.txt colours",
            "class_to_trainid": dict(CLASS_TO_TRAINID),
            "instance": "instancegt value = trackID + 1, 0 = none",
            "motion": "1 on the instance pixels of tracks bbox.txt marks isMoving in the frame",
            "world_frame": "vKITTI2 extrinsic.txt world (y down), as given",
            "timestamps": f"frame index / {FPS:g} Hz (vKITTI2 ships none)",
            "camera_height_m": CAMERA_HEIGHT_M,
        }


