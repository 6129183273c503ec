"""Cityscapes → native domain: the left camera's video snippets, with stereo depth from the
released disparity maps on the annotated frames.

``root`` holds the Cityscapes packages as they unzip, each ``<package>/<split>/<city>/``
with files ``<city>_<seq>_<frame>_<type>.<ext>`` (``seq``, ``frame`` six digits):

* ``leftImg8bit`` (the annotated frame of every snippet) and, when present,
  ``leftImg8bit_sequence`` (the 30-frame, 17 Hz snippets around it: the annotated frame is
  their 20th);
* ``disparity`` (uint16 PNG per annotated frame; ``disparity_sequence`` too if present),
  ``camera`` (JSON per annotated frame), ``timestamp_sequence`` / ``timestamp`` (ns text
  files; optional).  ``vehicle`` (odometry) is not read, see below.

Frames: every image of the selected splits, one ``sequence`` per snippet, named after its
annotated frame (``aachen_000000_000019``); a snippet is a run of consecutive frame numbers
of one ``<city>_<seq>`` (a val/test sequence holds several snippets far apart).

* ``frame_key`` = ``<city>_<seq>_<frame>``; ``timestamp_us`` = the timestamp file's ns // 1000
  when every frame of the snippet has one, else ``frame / 17 Hz`` (the recording rate);
  ``split`` = the split folder (``train``, ``val``, ``test``, ``train_extra``) or the
  ``split_file`` stem.
* Intrinsics: the camera JSON ``intrinsic`` ``fx fy u0 v0`` of the snippet's annotated frame
  (the only frame with a camera file, as SfMLearner and ManyDepth read them); the images are
  rectified and undistorted.  ``camera_height_m`` = ``extrinsic.z`` (the vehicle frame is ISO
  8855 with its origin on the ground below the rear axle: cityscapesScripts'
  ``box3dImageTransform``).
* Depth (annotated frames, ``depth_kind "dense"``): the README's definition, ``d = (p − 1)/256``
  px for ``p > 0`` and ``z = baseline · fx / d`` with ``baseline`` = ``extrinsic.baseline``;
  ``p = 0`` is invalid and so is ``p = 1`` (``d = 0``: infinitely far).  Other frames carry
  none unless ``disparity_sequence`` has theirs.
* The ego car: its hood fills the bottom of every image.  ``hood`` = ``crop`` (default) keeps
  the top ``H·3//4`` rows, as ManyDepth (``cityscapes_evaldataset.py``: ``crop_h = h * 3 //
  4``; its evaluation crops the ground truth the same way) and SfMLearner
  (``cityscapes_loader.py``, ``crop_bottom``: "crop out the bottom 25% of the image to remove
  the car logo") do; cropping rows from the bottom leaves K unchanged.  ``keep`` stores the
  whole frame.
* Poses: none (``world_T_camera`` empty).  ``vehicle`` JSON gives speed, yaw rate and a GPS fix
  per annotated frame only (``vehicle_sequence`` adds them per frame): dead reckoning from two
  scalars gives no pitch, roll or height, and the units of ``yawRate`` are defined only in
  ``csCalibration.pdf``; the self-supervised trainer estimates the relative poses itself.

Errors: a root without ``leftImg8bit*/``, an unknown split or camera stop the plan; per-frame
damage raises from :meth:`CityscapesSource.load`: a missing camera JSON or field, or
non-finite numbers (:class:`CalibrationError`), bad intrinsics (:class:`IntrinsicsError`), a
missing file (:class:`MissingFileError`), an undecodable or wrongly sized image, disparity or
timestamp file (:class:`CorruptFileError`).  Each names the file, the frame
(``cityscapes/<snippet>/<frame_key>``) and the field.
"""

from __future__ import annotations

import json
import logging
import math
import re
from collections.abc import Mapping
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
from numpy.typing import NDArray

from dstdata.camera import crop_intrinsics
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
    resolve_inside,
    where,
)
from dstdata.sources.base import FrameRef, SourceOptions
from dstdata.types import Frame, Intrinsics, Pose

__all__ = ["CAMERA", "FPS", "HOODS", "SPLITS", "CityscapesSource", "camera_extrinsics",
           "depth_from_disparity", "parse_name"]

log = logging.getLogger(__name__)

CAMERA = "leftImg8bit"
#: The split folders of the packages.
SPLITS = ("train", "val", "test", "train_extra")
#: ``hood`` options: ``crop`` the bottom quarter (ManyDepth, SfMLearner), or ``keep`` it.
HOODS = ("crop", "keep")
#: The recording rate of the video snippets (Hz).
FPS = 17.0
_NATIVE_SIZE = (2048, 1024)
_NAME_RE = re.compile(r"(?P<city>[a-z][a-z_-]*)_(?P<seq>\d{6})_(?P<frame>\d{6})")
_ISO_R_CAMERA = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def parse_name(name: str) -> tuple[str, int, int] | None:
    """``(city, sequence, frame)`` of a core name ``<city>_<seq>_<frame>`` (else None)."""
    m = _NAME_RE.fullmatch(name)
    return None if m is None else (m["city"], int(m["seq"]), int(m["frame"]))


def depth_from_disparity(p: NDArray[np.uint16], baseline_m: float,
                         fx_px: float) -> NDArray[np.float32]:
    """z-depth (m, float32, 0 = invalid) of a Cityscapes disparity PNG: ``d = (p − 1)/256``
    px for ``p > 0``, ``z = baseline·fx/d``; ``p = 0`` (invalid) and ``p = 1`` (``d = 0``) → 0.

    >>> depth_from_disparity(np.array([[0, 1, 257, 513]], np.uint16), 0.2, 100.0).tolist()
    [[0.0, 0.0, 20.0, 10.0]]
    """
    p = np.asarray(p)
    d = (p.astype(np.float64) - 1.0) / 256.0
    with np.errstate(divide="ignore"):
        z = np.where(p > 1, baseline_m * fx_px / np.where(p > 1, d, 1.0), 0.0)
    return z.astype(np.float32)


def camera_extrinsics(ext: Mapping[str, float]) -> Pose:
    """``vehicle_T_camera`` (OpenCV camera axes; vehicle ISO 8855: x forward, y left, z up) of a
    camera JSON ``extrinsic``: position ``x y z`` (m), rotation ``Rz(yaw)·Ry(pitch)·Rx(roll)``
    (rad) of the camera's ISO-aligned axes.  Its inverse's rotation and translation, with the
    ISO-aligned axes, are cityscapesScripts' ``sensor_T_ISO_8855``."""
    cy, sy = math.cos(ext["yaw"]), math.sin(ext["yaw"])
    cp, sp = math.cos(ext["pitch"]), math.sin(ext["pitch"])
    cr, sr = math.cos(ext["roll"]), math.sin(ext["roll"])
    rz = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
    ry = np.array([[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]])
    rx = np.array([[1.0, 0.0, 0.0], [0.0, cr, -sr], [0.0, sr, cr]])
    return Pose.from_rt(rz @ ry @ rx @ _ISO_R_CAMERA, [ext["x"], ext["y"], ext["z"]])


class CityscapesSource:
    """The Cityscapes adapter (see the module docstring).  Options: ``camera`` (only
    ``leftImg8bit``), ``split`` (a split folder) or ``split_file`` (one annotated-frame name
    ``<city>_<seq>_<frame>`` per line, ``#`` comments: their snippets), ``hood``."""

    name: ClassVar[str] = "cityscapes"
    EXTRA_OPTIONS: ClassVar[tuple[str, ...]] = ("hood",)

    def __init__(self, root: Path, options: SourceOptions) -> None:
        self.root = Path(root)
        self.options = options
        if options.camera not in (None, CAMERA):
            raise UsageError(f"camera {options.camera!r}: the Cityscapes reader reads the left "
                             f"camera, {CAMERA!r}")
        if options.split is not None and options.split_file is not None:
            raise UsageError("give a Cityscapes --split or a --split-file, not both")
        if options.split is not None and options.split not in SPLITS:
            raise UsageError(f"unknown Cityscapes split {options.split!r}; expected one of "
                             f"{list(SPLITS)} or a --split-file of annotated frame names")
        if options.depth not in (None, "disparity"):
            raise UsageError(f"depth={options.depth!r}: Cityscapes has only 'disparity' depth")
        self.hood = options.hood or HOODS[0]
        if self.hood not in HOODS:
            raise UsageError(f"hood={options.hood!r}, expected one of {list(HOODS)}")

    @property
    def arrays(self) -> tuple[str, ...]:
        return ("depth", "image")

    def domain_attrs(self) -> dict[str, Any]:
        return {"dataset": self.name, "camera": CAMERA, "depth_source": "disparity (stereo)",
                "depth_cap_m": None, "hood": self.hood,
                "hood_rows_kept": "top H*3//4" if self.hood == "crop" else "all"}

    # -- planning ----------------------------------------------------------------------------

    def _images(self) -> dict[tuple[str, str], dict[str, Path]]:
        """``{(split, core name): {"annotated"|"sequence": image file}}``."""
        if not self.root.is_dir():
            raise MissingFileError(f"{self.root}: dataset root is missing; expected the folder "
                                   "holding leftImg8bit/ (and leftImg8bit_sequence/)")
        out: dict[tuple[str, str], dict[str, Path]] = {}
        found = False
        for package, kind in (("leftImg8bit", "annotated"), ("leftImg8bit_sequence", "sequence")):
            base = self.root / package
            if not base.is_dir():
                continue
            found = True
            for split_dir in sorted(p for p in base.iterdir() if p.is_dir()):
                if self.options.split is not None and split_dir.name != self.options.split:
                    continue
                for f in sorted(split_dir.glob(f"*/*_{CAMERA}.png")):
                    core = f.name[: -len(f"_{CAMERA}.png")]
                    if parse_name(core) is None or f.parent.name != core.split("_")[0]:
                        log.warning("%s: not named <city>_<seq>_<frame>_%s.png in its city "
                                    "folder; ignored", f, CAMERA)
                        continue
                    out.setdefault((split_dir.name, core), {})[kind] = f
        if not found:
            raise UsageError(f"{self.root}: no leftImg8bit/ or leftImg8bit_sequence/ folder; "
                             "expected the Cityscapes packages unzipped here")
        return out

    def _snippets(self) -> list[tuple[str, str, list[str], str | None]]:
        """``(split, snippet name, frame cores in order, annotated core)`` of every snippet."""
        images = self._images()
        runs: dict[tuple[str, str, int], list[tuple[int, str]]] = {}
        for split, core in images:
            city, seq, frame = parse_name(core) or ("", 0, 0)
            runs.setdefault((split, city, seq), []).append((frame, core))
        out = []
        for (split, _city, _seq), frames in sorted(runs.items()):
            frames.sort()
            run: list[tuple[int, str]] = []
            for fr in [*frames, (-2, "")]:  # sentinel closes the last run
                if run and fr[0] != run[-1][0] + 1:
                    cores = [c for _n, c in run]
                    ann = [c for c in cores if "annotated" in images[(split, c)]]
                    out.append((split, ann[0] if ann else cores[0], cores,
                                ann[0] if ann else None))
                    run = []
                run.append(fr)
        return sorted(out, key=lambda sn: (sn[1], sn[0]))  # frames in (snippet, time) order

    def _selected(self) -> list[tuple[str, str, str, list[str], str | None]]:
        """``(split folder, split label, snippet name, frame cores, annotated core)``."""
        snippets = self._snippets()
        if self.options.split_file is None:
            return [(s, s, name, cores, ann) for s, name, cores, ann in snippets]
        path = Path(self.options.split_file)
        if not path.is_file():
            raise MissingFileError(f"{where(path, field='split_file')}: split file is missing")
        want = {tok for ln in path.read_text().splitlines()
                for tok in ln.split("#")[0].split() if parse_name(tok)}
        if not want:
            raise UsageError(f"{where(path, field='split_file')}: no frame names; expected one "
                             "<city>_<seq>_<frame> (e.g. aachen_000000_000019) per line")
        return [(s, path.stem, name, cores, ann) for s, name, cores, ann in snippets
                if want & set(cores)]

    def plan(self) -> list[FrameRef]:
        """Every image of the selected snippets, in (snippet, time) order; reads file names,
        image headers and timestamp files, decodes no pixels."""
        images = self._images()
        refs = []
        for split, label, name, cores, ann in self._selected():
            city, seq, _ = parse_name(name) or ("", 0, 0)
            folder = f"{split}/{city}"
            cam_json = self._camera_file(split, city, seq, ann)
            stamps = [self._timestamp(split, city, c) for c in cores]
            use_files = all(s[0] is not None for s in stamps)
            if not use_files and any(s[0] is not None for s in stamps):
                log.warning("snippet %s: timestamp files for only some frames; using frame "
                            "numbers at %g Hz for all", name, FPS)
            size = None
            for core, (ts_ns, ts_err, ts_file) in zip(cores, stamps, strict=True):
                entry = images[(split, core)]
                img = entry.get("sequence", entry.get("annotated"))
                assert img is not None
                size = image_size(img) or size or _NATIVE_SIZE
                frame_no = (parse_name(core) or ("", 0, 0))[2]
                t_us = ts_ns // 1000 if use_files and ts_ns is not None else round(
                    frame_no * 1e6 / FPS)
                disp = None
                for package in ("disparity", "disparity_sequence"):
                    p = self.root / package / folder / f"{core}_disparity.png"
                    if p.is_file():
                        disp = p
                        break
                files = [self._rel(img)] + ([self._rel(disp)] if disp is not None else [])
                if cam_json is not None:
                    files.append(self._rel(cam_json))
                payload = {"image": self._rel(img), "size": list(size),
                           "disparity": None if disp is None else self._rel(disp),
                           "camera": None if cam_json is None else self._rel(cam_json),
                           "timestamp_error": ts_err if use_files else None,
                           "timestamp_file": ts_file}
                h = size[1] * 3 // 4 if self.hood == "crop" else size[1]
                refs.append(FrameRef(sequence=name, frame_key=core, camera=CAMERA,
                                     timestamp_us=int(t_us), width=int(size[0]), height=int(h),
                                     split=label, files=tuple(files), payload=payload))
        log.info("Cityscapes: %d frames (%d with disparity) in %d snippets, hood %s", len(refs),
                 sum(r.payload["disparity"] is not None for r in refs),
                 len({r.sequence for r in refs}), self.hood)
        return refs

    def _rel(self, path: Path) -> str:
        return path.relative_to(self.root).as_posix()

    def _camera_file(self, split: str, city: str, seq: int, ann: str | None) -> Path | None:
        """The snippet's camera JSON: its annotated frame's, else the nearest one of the same
        ``<city>_<seq>`` (SfMLearner takes any of the sequence), else None."""
        folder = self.root / "camera" / split / city
        if ann is not None and (folder / f"{ann}_camera.json").is_file():
            return folder / f"{ann}_camera.json"
        cands = sorted(folder.glob(f"{city}_{seq:06d}_*_camera.json")) if folder.is_dir() else []
        return cands[0] if cands else None

    def _timestamp(self, split: str, city: str, core: str) -> tuple[int | None, str | None,
                                                                    str | None]:
        """``(ns, bad text, file)`` of a frame's timestamp file (``(None, None, None)`` if
        none; ``bad text`` is what a file that is not one integer holds)."""
        for package in ("timestamp_sequence", "timestamp"):
            p = self.root / package / split / city / f"{core}_timestamp.txt"
            if p.is_file():
                text = p.read_text(errors="replace").strip()
                if text.isdigit():
                    return int(text), None, self._rel(p)
                return 0, text[:40], self._rel(p)
        return None, None, None

    # -- loading -----------------------------------------------------------------------------

    def _calibration(self, ref: FrameRef, frame: str) -> tuple[Intrinsics, Pose, float]:
        """``(K of the full image, vehicle_T_camera, baseline m)`` from the camera JSON."""
        rel = ref.payload["camera"]
        if rel is None:
            city, seq, _ = parse_name(ref.frame_key) or ("", 0, 0)
            folder = Path(ref.payload["image"]).parent.parent.name
            raise CalibrationError(
                f"{where(self.root / 'camera' / folder / city, frame, 'camera')}: no "
                f"{city}_{seq:06d}_*_camera.json for this snippet; expected the camera package "
                "(camera_trainvaltest) beside leftImg8bit")
        path = resolve_inside(self.root, rel, frame=frame, field="camera")
        try:
            doc = json.loads(path.read_bytes())
        except (json.JSONDecodeError, UnicodeDecodeError) as e:
            raise CalibrationError(f"{where(path, frame, 'camera')}: not valid JSON ({e})"
                                   ) from None
        vals: dict[str, float] = {}
        for group, keys in (("intrinsic", ("fx", "fy", "u0", "v0")),
                            ("extrinsic", ("baseline", "x", "y", "z", "yaw", "pitch", "roll"))):
            sub = doc.get(group) if isinstance(doc, dict) else None
            for key in keys:
                v = sub.get(key) if isinstance(sub, dict) else None
                if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                    raise CalibrationError(f"{where(path, frame, f'{group}.{key}')}: {v!r}, "
                                           "expected a finite number")
                vals[key] = float(v)
        w, h = ref.payload["size"]
        try:
            k = Intrinsics(vals["fx"], vals["fy"], vals["u0"], vals["v0"], int(w), int(h))
        except IntrinsicsError as e:
            raise IntrinsicsError(f"{where(path, frame, 'intrinsic')}: {e}") from None
        if vals["baseline"] <= 0:
            raise CalibrationError(f"{where(path, frame, 'extrinsic.baseline')}: "
                                   f"{vals['baseline']!r}, expected metres > 0")
        return k, camera_extrinsics(vals), vals["baseline"]

    def load(self, ref: FrameRef) -> Frame:
        """Image, intrinsics, height and (annotated frames) stereo depth of one frame."""
        frame = f"{self.name}/{ref.name}"
        bad = ref.payload["timestamp_error"]
        if bad is not None:
            at = where(self.root / ref.payload["timestamp_file"], frame, "timestamp")
            raise CorruptFileError(f"{at}: {bad!r}, expected one integer (ns since the "
                                   "sequence's first frame)")
        k, vehicle_T_cam, baseline = self._calibration(ref, frame)
        w, h = ref.payload["size"]
        size = (int(w), int(h))
        path = resolve_inside(self.root, ref.payload["image"], frame=frame, field="image")
        image_file = read_image(path, frame=frame, size=size)
        image = image_file.decoded
        depth = None
        if ref.payload["disparity"] is not None:
            dpath = resolve_inside(self.root, ref.payload["disparity"], frame=frame,
                                   field="disparity")
            p = read_png_uint16(dpath, frame=frame, field="disparity", size=size)
            depth = depth_from_disparity(p, baseline, k.fx)
        if self.hood == "crop":
            rows = ref.height
            image = np.ascontiguousarray(image[:rows])
            depth = None if depth is None else np.ascontiguousarray(depth[:rows])
            k = crop_intrinsics(k, 0, 0, k.width, rows)
        height = float(vehicle_T_cam.translation[2])
        return Frame(
            image=image, intrinsics=k, dataset=self.name, sequence=ref.sequence,
            frame_key=ref.frame_key, camera=CAMERA, timestamp_us=ref.timestamp_us,
            depth=depth, depth_kind="none" if depth is None else "dense",
            world_T_camera=None, camera_height_m=height if height > 0 else None,
            split=ref.split, source_files=ref.files,
            image_file=image_file,  # dropped by Frame when the hood was cropped off
        )
