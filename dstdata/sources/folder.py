"""A folder of image sequences from a camera no reader knows, plus its intrinsics file.

Layout (see ``docs/sources/folder.md``; the file's schema is ``schemas/intrinsics-v1.json``)::

    ROOT/intrinsics.json | intrinsics.yaml | intrinsics.yml     exactly one
    ROOT/<sequence>/<frame>.png | .jpg | .jpeg                   8-bit colour (or grey) images
    ROOT/<sequence>/timestamps.txt                               optional: '<frame> <time>' lines
    ROOT/<depth folder>/<sequence>/<frame>.png                   optional: uint16, value/scale = m

* Sequences are ROOT's subfolders holding images (the depth folder and hidden folders are
  not sequences); frames are the images of a sequence in natural name order (digit runs
  compared as numbers, so ``2.png`` precedes ``10.png``); a frame's key is its file stem.
* Intrinsics of a frame: ``sequences/<seq>/frames/<frame>``, else ``sequences/<seq>``, else
  ``default`` — each a complete pinhole camera in pixels of the image on disk (pixel centres at
  integers).  The image must have the declared size.
* Timestamps: ``timestamps.txt`` in the declared unit (default seconds), else ``i / fps``.
* Depth: ``value / scale`` metres, 0 invalid, kind ``lidar`` or ``dense`` as declared.
* Camera height: the sequence's ``camera_height_m``, else the file's, else unknown.  There are
  no poses and no segmentation.

The intrinsics file is checked as a whole before anything is planned: a violation raises
:class:`CalibrationError` (:class:`IntrinsicsError` for a bad number) naming the file, the JSON
path and the value (``intrinsics.yaml: sequences/seq1/fx = -3.0: expected a finite value >
0``).  Problems of one frame (missing or wrongly sized image or depth, a path escaping the
root, no timestamp) are raised when that frame is loaded, so ``--on-error skip`` reports them.

Options: ``camera`` names the camera when the file does not (and must equal it when it does);
``split`` is recorded as every frame's split label; ``depth="none"`` ignores declared depth.
"""

from __future__ import annotations

import functools
import json
import logging
import math
import re
from collections.abc import Iterator
from dataclasses import dataclass
from decimal import Decimal, InvalidOperation
from pathlib import Path
from typing import Any, ClassVar

import jsonschema
import numpy as np
import yaml
from numpy.typing import NDArray

from dstdata import errors
from dstdata.errors import (
    CalibrationError,
    CorruptFileError,
    IntrinsicsError,
    MissingFileError,
    PathEscapeError,
    SourceError,
    UsageError,
)
from dstdata.schema_files import schemas_dir
from dstdata.sources._common import (
    image_size,
    read_image,
    read_png_uint16,
    resolve_inside,
    where,
)
from dstdata.sources.base import FrameRef, SourceOptions
from dstdata.types import Frame, Intrinsics

__all__ = ["IMAGE_SUFFIXES", "INTRINSICS_FILES", "SCHEMA_FILE", "CameraFile", "FolderSource",
           "read_camera_file"]

log = logging.getLogger(__name__)

DATASET = "folder"
#: Accepted intrinsics file names under ROOT (exactly one must exist).
INTRINSICS_FILES = ("intrinsics.json", "intrinsics.yaml", "intrinsics.yml")
#: The JSON Schema of the intrinsics file, in ``schemas/``.
SCHEMA_FILE = "intrinsics-v1.json"
#: Image file suffixes read as frames (case-insensitive).
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")
_K_FIELDS = ("fx", "fy", "cx", "cy", "width", "height")
_DEFAULT_CAMERA = "camera"
_DEFAULT_DEPTH_FOLDER = "depth"
_TIMESTAMPS = "timestamps.txt"
_US_PER_UNIT = {"s": Decimal(1_000_000), "ms": Decimal(1_000), "us": Decimal(1),
                "ns": Decimal("0.001")}
_UINT16_MAX = 65535


def _natural(name: str) -> tuple[tuple[int, int | str], ...]:
    """Sort key comparing digit runs as numbers: ``2`` < ``10``."""
    return tuple((0, int(p)) if p.isdigit() else (1, p) for p in re.split(r"(\d+)", name) if p)


# ------------------------------------------------------------------------ the file


@functools.cache
def _schema() -> dict[str, Any]:
    path = schemas_dir() / SCHEMA_FILE
    try:
        schema: dict[str, Any] = json.loads(path.read_text())
    except FileNotFoundError:
        raise SourceError(f"schema file {path} is missing; install dst from its source tree "
                          "or point DST_SCHEMAS_DIR at the schemas folder") from None
    return schema


def _show(v: Any) -> str:
    if isinstance(v, (dict, list)):
        text = json.dumps(v, default=str)
        return text if len(text) <= 60 else text[:57] + "..."
    return repr(v)


def _jpath(parts: Any) -> str:
    return "/".join(str(p) for p in parts) or "(top level)"


def _walk(node: Any, path: tuple[Any, ...] = ()) -> Iterator[tuple[tuple[Any, ...], Any]]:
    yield path, node
    if isinstance(node, dict):
        for k, v in node.items():
            yield from _walk(v, (*path, k))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            yield from _walk(v, (*path, i))


def _pre_checks(doc: Any) -> list[tuple[str, bool, str]]:
    """Problems JSON Schema cannot see: non-string keys (YAML reads ``000123`` as a number)
    and non-finite numbers.  ``(json path, is a value problem, message)``."""
    found = []
    for path, node in _walk(doc):
        if isinstance(node, dict):
            for k in node:
                if not isinstance(k, str):
                    found.append((_jpath(path), False, f"{_jpath(path)}: key {k!r} is not a "
                                  "string (YAML reads unquoted 000123 as a number); quote "
                                  "sequence and frame names, e.g. '000123'"))
        elif isinstance(node, float) and not math.isfinite(node):
            want = "a finite value > 0" if path and path[-1] in ("fx", "fy") else "a finite value"
            found.append((_jpath(path), True, f"{_jpath(path)} = {node!r}: expected {want}"))
    return found


def _schema_message(e: jsonschema.ValidationError) -> tuple[bool, str]:
    """``(is a value problem, 'json/path = value: expected …')`` for one schema error."""
    p, v, want, inst = _jpath(e.absolute_path), e.validator, e.validator_value, e.instance
    if "propertyNames" in e.absolute_schema_path:
        return False, (f"{p}: name {inst!r}: expected letters, digits, _ . - (no slashes, not "
                       "starting with a dot)")
    if v in ("required", "dependentRequired"):
        need = list(want) if v == "required" else list(_K_FIELDS)
        missing = [n for n in need if n not in inst]
        tail = " (all six, or none)" if v == "dependentRequired" else ""
        return False, f"{p}: missing {', '.join(missing)}; expected {', '.join(need)}{tail}"
    if v == "additionalProperties":
        allowed = sorted(e.schema.get("properties", {}))
        key = next((k for k in inst if k not in allowed), "?")
        at = f"{p}/{key}" if e.absolute_path else str(key)
        return False, (f"{at} = {_show(inst.get(key))}: unknown key; expected one of "
                       f"{', '.join(allowed)}")
    if v == "enum":
        text = "one of " + ", ".join(map(repr, want))
    else:
        text = {"exclusiveMinimum": f"a finite value > {want}", "minimum": f"a value ≥ {want}",
                "type": f"a value of type {want}", "const": repr(want)}.get(str(v), e.message)
    return v in ("exclusiveMinimum", "minimum"), f"{p} = {_show(inst)}: expected {text}"


def _parse(path: Path) -> Any:
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as e:
        raise CorruptFileError(f"{where(path, None, 'intrinsics')}: cannot be read: {e}") from e
    try:
        if path.suffix == ".json":
            return json.loads(text)
        return yaml.safe_load(text)
    except json.JSONDecodeError as e:
        raise CalibrationError(f"{path}: not valid JSON at line {e.lineno} column {e.colno}: "
                               f"{e.msg}") from None
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        at = f" at line {mark.line + 1} column {mark.column + 1}" if mark is not None else ""
        raise CalibrationError(f"{path}: not valid YAML{at}: {getattr(e, 'problem', e)}"
                               ) from None


@dataclass(frozen=True)
class CameraFile:
    """A validated intrinsics file: ``path``; ``doc`` the parsed mapping (schema-valid)."""

    path: Path
    doc: dict[str, Any]

    @property
    def camera(self) -> str | None:
        c = self.doc.get("camera")
        return None if c is None else str(c)

    @property
    def fps(self) -> float | None:
        f = self.doc.get("fps")
        return None if f is None else float(f)

    @property
    def sequences(self) -> dict[str, dict[str, Any]]:
        s: dict[str, dict[str, Any]] = self.doc.get("sequences", {})
        return s

    @property
    def depth(self) -> dict[str, Any] | None:
        d: dict[str, Any] | None = self.doc.get("depth")
        return d

    @property
    def unit(self) -> str:
        return str(self.doc.get("timestamps", {}).get("unit", "s"))

    def pinhole(self, seq: str, frame: str) -> tuple[str, dict[str, Any]] | None:
        """``(json path, record)`` of the intrinsics that apply to ``seq/frame``, or None."""
        rec = self.sequences.get(seq, {})
        if frame in rec.get("frames", {}):
            return f"sequences/{seq}/frames/{frame}", rec["frames"][frame]
        if "fx" in rec:
            return f"sequences/{seq}", rec
        if "default" in self.doc:
            return "default", self.doc["default"]
        return None

    def camera_height_m(self, seq: str) -> float | None:
        h = self.sequences.get(seq, {}).get("camera_height_m", self.doc.get("camera_height_m"))
        return None if h is None else float(h)


def read_camera_file(path: Path) -> CameraFile:
    """Parse and validate an intrinsics file (JSON or YAML) against ``intrinsics-v1.json``.

    Raises CalibrationError (IntrinsicsError when every problem is a bad number) listing up
    to five problems, each as ``json/path = value: expected …``."""
    doc = _parse(path)
    if not isinstance(doc, dict):
        raise CalibrationError(f"{path}: (top level) = {_show(doc)}: expected a mapping with "
                               "format: dst-intrinsics, version: 1, …")
    problems = _pre_checks(doc)
    if not problems:
        validator = jsonschema.Draft202012Validator(_schema())
        for e in sorted(validator.iter_errors(doc), key=lambda e: [str(p) for p in e.path]):
            value, msg = _schema_message(e)
            problems.append((_jpath(e.absolute_path), value, msg))
    if problems:
        msgs = list(dict.fromkeys(m for _, _, m in problems))
        cls = IntrinsicsError if all(v for _, v, _ in problems) else CalibrationError
        more = f" (and {len(msgs) - 5} more)" if len(msgs) > 5 else ""
        raise cls(f"{path}: " + f"; {path.name}: ".join(msgs[:5]) + more)
    return CameraFile(path, doc)


# ------------------------------------------------------------------------------ source


def _error(cls: type[errors.DstDataError], msg: str) -> list[str]:
    return [cls.__name__, msg]


class FolderSource:
    """The folder adapter (see the module docstring for the layout and what is read)."""

    name: ClassVar[str] = DATASET

    def __init__(self, root: Path, options: SourceOptions | None = None) -> None:
        self.root = Path(root)
        self.options = options or SourceOptions()
        if self.options.split_file is not None:
            raise UsageError("folder: has no split files; --split NAME labels every frame")
        if self.options.depth not in (None, "none"):
            raise UsageError(f"folder: depth {self.options.depth!r}, expected 'none' (ignore "
                             "the declared depth) or nothing (use it)")
        if not self.root.is_dir():
            raise MissingFileError(f"{self.root}: folder root is missing")
        self._file: CameraFile | None = None
        self._refs: list[FrameRef] | None = None

    @property
    def camera_file(self) -> CameraFile:
        """The validated intrinsics file (read on first use)."""
        if self._file is None:
            found = [self.root / n for n in INTRINSICS_FILES if (self.root / n).is_file()]
            if len(found) != 1:
                raise MissingFileError(
                    f"{self.root}: expected exactly one intrinsics file of "
                    f"{', '.join(INTRINSICS_FILES)}, found {[p.name for p in found] or 'none'}"
                    f" (its schema: schemas/{SCHEMA_FILE}, docs/sources/folder.md)")
            self._file = read_camera_file(found[0])
        return self._file

    @property
    def camera(self) -> str:
        mine, asked = self.camera_file.camera, self.options.camera
        if mine is not None and asked is not None and asked != mine:
            raise UsageError(f"folder: --camera {asked!r}, but {self.camera_file.path} names "
                             f"the camera {mine!r}")
        return mine or asked or _DEFAULT_CAMERA

    def _depth(self) -> dict[str, Any] | None:
        return None if self.options.depth == "none" else self.camera_file.depth

    @property
    def arrays(self) -> tuple[str, ...]:
        return ("depth", "image") if self._depth() is not None else ("image",)

    def _depth_folder(self) -> str | None:
        """The depth folder relative to the root (checked to stay inside it), or None."""
        d = self._depth()
        if d is None:
            return None
        folder = str(d.get("folder", _DEFAULT_DEPTH_FOLDER))
        try:
            resolve_inside(self.root, folder, field="depth/folder", must_exist=False)
        except PathEscapeError as e:
            raise PathEscapeError(f"{self.camera_file.path}: depth/folder = {folder!r}: {e}"
                                  ) from None
        return Path(folder).as_posix()

    # -- planning ---------------------------------------------------------------------
    def sequences(self) -> list[str]:
        """Subfolders of the root holding images, natural order (not the depth folder)."""
        depth = self._depth_folder()
        skip = Path(depth).parts[0] if depth else None
        found = sorted((d.name for d in self.root.iterdir()
                        if d.is_dir() and not d.name.startswith(".") and d.name != skip
                        and any(_is_image(p) for p in d.iterdir())), key=_natural)
        missing = [s for s in self.camera_file.sequences if s not in found]
        if missing:
            raise MissingFileError(f"{self.camera_file.path}: sequences/{missing[0]} names a "
                                   f"sequence with no image folder {self.root / missing[0]}")
        if not found:
            raise MissingFileError(f"{self.root}: no <sequence>/<frame>.png|jpg subfolders; "
                                   "expected one folder of images per sequence")
        return found

    def plan(self) -> list[FrameRef]:
        """Every frame, in (sequence, name) order; cached.  Reads the intrinsics file and the
        folder listings (image headers only for frames without declared intrinsics)."""
        if self._refs is None:
            camera = self.camera
            refs = [r for seq in self.sequences() for r in self._plan_sequence(seq, camera)]
            self._refs = refs
            log.info("folder: planned %d frames of camera %s from %s", len(refs), camera,
                     self.root)
        return list(self._refs)

    def _plan_sequence(self, seq: str, camera: str) -> list[FrameRef]:
        images: dict[str, list[str]] = {}
        for p in (self.root / seq).iterdir():
            if _is_image(p):
                images.setdefault(p.stem, []).append(p.name)
        named = set(self.camera_file.sequences.get(seq, {}).get("frames", {}))
        stems = sorted(set(images) | named, key=_natural)
        stamps, stamps_rel = self._timestamps(seq, stems)
        depth = self._depth_folder()
        refs = []
        for stem in stems:
            label = f"{DATASET}/{seq}/{stem}"
            files = sorted(images.get(stem, []))
            image_rel = f"{seq}/{files[0] if files else stem + '.png'}"
            depth_rel = f"{depth}/{seq}/{stem}.png" if depth else None
            k_rec = self.camera_file.pinhole(seq, stem)
            error, size = self._frame_problem(seq, stem, files, k_rec, label, stamps)
            ts = stamps.get(stem)
            payload = {"image": image_rel, "depth": depth_rel, "error": error,
                       "k": None if k_rec is None else [k_rec[0], dict(k_rec[1])]}
            provenance = [image_rel, *([depth_rel] if depth_rel else []),
                          self.camera_file.path.name, *([stamps_rel] if stamps_rel else [])]
            refs.append(FrameRef(sequence=seq, frame_key=stem, camera=camera,
                                 timestamp_us=ts if isinstance(ts, int) else 0, width=size[0],
                                 height=size[1], split=self.options.split or "",
                                 files=tuple(provenance), payload=payload))
        return refs

    def _frame_problem(self, seq: str, stem: str, files: list[str],
                       k_rec: tuple[str, dict[str, Any]] | None, label: str,
                       stamps: dict[str, int | str]) -> tuple[list[str] | None,
                                                              tuple[int, int]]:
        """The deferred error of a frame (or None) and its planned ``(W, H)``."""
        cf = self.camera_file
        size = (1, 1)
        if files:
            size = image_size(self.root / seq / files[0]) or size
        if k_rec is not None:
            size = (int(k_rec[1]["width"]), int(k_rec[1]["height"]))
        if not files:
            return _error(MissingFileError, f"{where(self.root / seq / stem, label, 'image')}: "
                          f"no image {stem}.png|jpg, but {cf.path.name} names it at "
                          f"sequences/{seq}/frames/{stem}"), size
        if len(files) > 1:
            return _error(CorruptFileError, f"{where(self.root / seq, label, 'image')}: "
                          f"several images {files} for one frame; expected one"), size
        if k_rec is None:
            return _error(CalibrationError, f"{where(cf.path, label, 'intrinsics')}: no "
                          f"intrinsics for this frame; expected default, sequences/{seq} or "
                          f"sequences/{seq}/frames/{stem} to give {', '.join(_K_FIELDS)}"), size
        try:
            Intrinsics.from_dict(k_rec[1])
        except errors.InvalidValueError as e:
            return _error(IntrinsicsError, f"{where(cf.path, label, k_rec[0])}: {e}"), size
        ts = stamps.get(stem)
        if isinstance(ts, str):
            return _error(CalibrationError, ts), size
        return None, size

    def _timestamps(self, seq: str, stems: list[str]) -> tuple[dict[str, int | str], str | None]:
        """µs per frame (or the message of what is wrong with it), and the timestamps file
        relative to the root (None when the times come from ``fps``)."""
        path = self.root / seq / _TIMESTAMPS
        if not path.is_file():
            fps = self.camera_file.fps
            if fps is None:
                raise CalibrationError(f"{self.camera_file.path}: fps is missing and {path} "
                                       "does not exist; give fps or a timestamps.txt per sequence")
            return {s: round(i * 1e6 / fps) for i, s in enumerate(stems)}, None
        out: dict[str, int | str] = {}
        unit = _US_PER_UNIT[self.camera_file.unit]
        for n, line in enumerate(path.read_text(encoding="utf-8", errors="replace")
                                 .splitlines(), start=1):
            parts = line.split()
            if not parts or parts[0].startswith("#"):
                continue
            at = f"{path}: line {n} {line.strip()[:60]!r}"
            if parts[0] not in stems:
                raise CalibrationError(f"{at}: names no frame of sequence {seq}; expected "
                                       "'<frame> <time>' lines")
            label = f"{DATASET}/{seq}/{parts[0]}"
            try:
                us = Decimal(parts[1]) * unit if len(parts) == 2 else None
            except InvalidOperation:
                us = None
            if us is None or not us.is_finite():
                out[parts[0]] = (f"{where(path, label, 'timestamp')}: line {n} is "
                                 f"{line.strip()[:60]!r}, expected '<frame> <time in "
                                 f"{self.camera_file.unit}>'")
            elif parts[0] in out:
                out[parts[0]] = f"{where(path, label, 'timestamp')}: line {n} repeats the frame"
            else:
                out[parts[0]] = int(us.to_integral_value())
        return self._check_stamps(out, stems, path, seq), str(path.relative_to(self.root))

    @staticmethod
    def _check_stamps(out: dict[str, int | str], stems: list[str], path: Path, seq: str
                      ) -> dict[str, int | str]:
        seen: dict[int, str] = {}
        for s in stems:
            label = f"{DATASET}/{seq}/{s}"
            v = out.get(s)
            if v is None:
                out[s] = f"{where(path, label, 'timestamp')}: no line for frame {s}"
            elif isinstance(v, int):
                if v in seen:
                    out[s] = (f"{where(path, label, 'timestamp')}: time {v} µs equals frame "
                              f"{seen[v]}'s; expected distinct capture times")
                seen.setdefault(v, s)
        return out

    # -- loading ----------------------------------------------------------------------
    def load(self, ref: FrameRef) -> Frame:
        """Decode one planned frame, or raise the error naming its file, frame and field."""
        p = ref.payload
        if p["error"]:
            cls = getattr(errors, p["error"][0], SourceError)
            raise cls(p["error"][1])
        label = f"{DATASET}/{ref.sequence}/{ref.frame_key}"
        k_path, k_rec = p["k"]
        k = Intrinsics.from_dict(k_rec)
        try:
            image_file = read_image(
                resolve_inside(self.root, p["image"], frame=label, field="image"),
                frame=label, size=k.size)
        except CorruptFileError as e:
            raise CorruptFileError(f"{e} ({self.camera_file.path.name}: {k_path})") from None
        depth = self._load_depth(p["depth"], label, k.size)
        kind = "none" if depth is None else str(self._depth_spec()["kind"])
        return Frame(
            image=image_file.decoded, intrinsics=k, dataset=DATASET, sequence=ref.sequence,
            frame_key=ref.frame_key, camera=ref.camera, timestamp_us=ref.timestamp_us,
            depth=depth, depth_kind=kind, image_file=image_file,
            camera_height_m=self.camera_file.camera_height_m(ref.sequence), split=ref.split,
            source_files=ref.files,
        )

    def _depth_spec(self) -> dict[str, Any]:
        d = self._depth()
        return {} if d is None else d

    def _load_depth(self, rel: str | None, label: str, size: tuple[int, int]
                    ) -> NDArray[np.float32] | None:
        if rel is None:
            return None
        spec = self._depth_spec()
        path = resolve_inside(self.root, rel, frame=label, field="depth", must_exist=False)
        if not path.exists():
            if spec.get("required", True):
                raise MissingFileError(f"{where(path, label, 'depth')}: depth PNG is missing; "
                                       f"{self.camera_file.path.name} declares depth (set "
                                       "depth/required: false to keep such frames without it)")
            return None
        raw = read_png_uint16(path, frame=label, field="depth", size=size)
        out: NDArray[np.float32] = raw.astype(np.float32) / np.float32(spec["scale"])
        return out

    def domain_attrs(self) -> dict[str, Any]:
        """``dataset``, ``camera``, the intrinsics file, depth kind/scale/cap, camera height,
        frame rate and timestamp unit."""
        self.plan()
        cf, d = self.camera_file, self._depth()
        return {
            "dataset": DATASET,
            "camera": self.camera,
            "intrinsics_file": cf.path.name,
            "depth_source": "none" if d is None else str(d["kind"]),
            "depth_scale": None if d is None else float(d["scale"]),
            "depth_cap_m": None if d is None else _UINT16_MAX / float(d["scale"]),
            "camera_height_m": cf.doc.get("camera_height_m"),
            "fps": cf.fps,
            "timestamps_unit": cf.unit,
            "split": self.options.split or "",
        }


def _is_image(p: Path) -> bool:
    return p.suffix.lower() in IMAGE_SUFFIXES and (p.is_file() or p.is_symlink())
