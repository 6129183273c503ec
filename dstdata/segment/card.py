"""Segmenter model cards: the JSON beside an ``.onnx`` that says how to run it.

A card conforms to ``schemas/segmenter-v1.json`` (checked with ``jsonschema``); on top of the
schema, :func:`load_card` checks what a schema cannot: the family's output count, ``map`` keys
that are class names and ``map`` values that are Cityscapes trainIds (0..18 or 255), and a
``uint8`` input that cannot be normalised.  Every error is a
:class:`~dstdata.errors.ModelCardError` naming the card file and the field as a JSON path
(``/input/mean``).

The network sees ``(pixel · scale − mean) / std`` per channel, channels in ``input.color``
order, ``pixel`` the 0–255 value.
"""

from __future__ import annotations

import functools
import hashlib
import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import jsonschema

from dstdata.errors import ModelCardError
from dstdata.schema_files import schemas_dir

__all__ = [
    "FAMILIES",
    "FAMILY_OUTPUTS",
    "IGNORE",
    "TRAIN_IDS",
    "VEHICLE_TRAIN_IDS",
    "Card",
    "card_error",
    "file_sha256",
    "load_card",
    "validate_card",
]

#: Cityscapes trainId → name (the store's ``semantic`` convention); 255 = ignore.
TRAIN_IDS: dict[int, str] = dict(enumerate((
    "road", "sidewalk", "building", "wall", "fence", "pole", "traffic light", "traffic sign",
    "vegetation", "terrain", "sky", "person", "rider", "car", "truck", "bus", "train",
    "motorcycle", "bicycle",
)))
IGNORE = 255
#: car, truck, bus, train, motorcycle, bicycle.
VEHICLE_TRAIN_IDS: tuple[int, ...] = (13, 14, 15, 16, 17, 18)

#: family → the output roles ``output.names`` lists, in order.
FAMILY_OUTPUTS: dict[str, tuple[str, ...]] = {
    "semantic-logits": ("logits",),
    "semantic-labels": ("labels",),
    "maskrcnn": ("boxes", "labels", "scores", "masks"),
    "yolo-seg": ("output0", "output1"),
}
FAMILIES = tuple(FAMILY_OUTPUTS)
_KIND = {"semantic-logits": "semantic", "semantic-labels": "semantic", "maskrcnn": "instance",
         "yolo-seg": "instance"}


@dataclass(frozen=True)
class Card:
    """A checked card.  ``path`` the card file, ``model_path`` the ``.onnx`` it names
    (resolved), ``size`` ``(H, W)`` or None, ``mean``/``std`` per channel in ``color`` order,
    ``outputs`` the model output names in the family's role order (:data:`FAMILY_OUTPUTS`),
    ``classes`` index → name, ``train_ids`` index → trainId (255 where unmapped), ``sha256``
    of the card file's bytes."""

    path: Path
    kind: str
    model_path: Path
    input_name: str
    layout: str
    color: str
    size: tuple[int, int] | None
    resize: str
    pad_value: float
    scale: float
    mean: tuple[float, float, float]
    std: tuple[float, float, float]
    dtype: str
    family: str
    outputs: tuple[str, ...]
    score_threshold: float
    nms_iou: float
    mask_threshold: float
    max_detections: int
    classes: tuple[str, ...]
    train_ids: tuple[int, ...]
    sha256: str

    @property
    def n_classes(self) -> int:
        return len(self.classes)

    def error(self, field: str, message: str) -> ModelCardError:
        """A :class:`ModelCardError` about ``field`` (JSON path) of this card."""
        return card_error(self.path, field, message)


def card_error(path: str | os.PathLike[str], field: str, message: str) -> ModelCardError:
    return ModelCardError(f"{path}: field {field}: {message}")


@functools.cache
def _schema() -> dict[str, Any]:
    path = schemas_dir() / "segmenter-v1.json"
    try:
        data: dict[str, Any] = json.loads(path.read_text())
    except FileNotFoundError:
        raise ModelCardError(
            f"schema file {path} is missing; reinstall dst (its wheel carries the schemas) "
            "or point DST_SCHEMAS_DIR at the schemas folder"
        ) from None
    return data


def validate_card(data: Any) -> list[tuple[str, str]]:
    """``(JSON path, message)`` for each way ``data`` breaks ``segmenter-v1.json``."""
    validator = jsonschema.Draft202012Validator(_schema())
    out = []
    for err in sorted(validator.iter_errors(data), key=lambda e: list(e.absolute_path)):
        where = "/" + "/".join(str(p) for p in err.absolute_path)
        out.append((where, err.message))
    return out


def file_sha256(path: str | os.PathLike[str]) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def load_card(path: str | os.PathLike[str]) -> Card:
    """Read and check the card at ``path`` (see the module docstring); the model file must
    exist.  Raises :class:`ModelCardError`."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise ModelCardError(f"{path}: model card not found; pass the card JSON beside the "
                             ".onnx (see docs/segmentation.md)") from None
    try:
        data = json.loads(raw)
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ModelCardError(f"{path}: not a JSON model card ({e})") from None
    problems = validate_card(data)
    if problems:
        listed = "; ".join(f"field {w}: {m}" for w, m in problems[:5])
        more = f" (and {len(problems) - 5} more)" if len(problems) > 5 else ""
        raise ModelCardError(
            f"{path}: does not conform to schemas/segmenter-v1.json: {listed}{more}"
        )
    inp, out = data["input"], data["output"]
    family = out["family"]
    if _KIND[family] != data["kind"]:
        raise card_error(path, "/kind", f"{data['kind']!r} but output family {family!r} is "
                         f"a {_KIND[family]} family; set kind to {_KIND[family]!r}")
    roles = FAMILY_OUTPUTS[family]
    if len(out["names"]) != len(roles):
        raise card_error(path, "/output/names", f"{len(out['names'])} name(s) {out['names']} "
                         f"but family {family!r} has {len(roles)} outputs {list(roles)}, in "
                         "that order")
    if inp["dtype"] == "uint8" and (inp["scale"] != 1 or any(inp["mean"]) or
                                    any(s != 1 for s in inp["std"])):
        raise card_error(path, "/input/dtype", "uint8 input takes the pixels as they are; set "
                         "scale 1, mean [0, 0, 0], std [1, 1, 1] (or a float dtype)")
    if inp.get("resize") == "letterbox" and inp["size"] is None:
        raise card_error(path, "/input/resize", "letterbox needs a fixed input size; give "
                         "/input/size [H, W] or drop resize")
    classes = tuple(data["classes"])
    index: dict[str, int] = {}
    for i, name in enumerate(classes):
        index.setdefault(name, i)
    train_ids = [IGNORE] * len(classes)
    for name, tid in data["map"].items():
        if name not in index:
            raise card_error(path, f"/map/{name}", f"{name!r} is not one of the card's classes "
                             f"({len(classes)} listed under /classes)")
        if tid != IGNORE and tid not in TRAIN_IDS:
            raise card_error(path, f"/map/{name}", f"trainId {tid} is not a Cityscapes "
                             "trainId; expected 0..18 (road 0 … car 13, truck 14, bus 15, "
                             "train 16, motorcycle 17, bicycle 18) or 255 (ignore)")
        for i, c in enumerate(classes):  # a name listed twice maps every index
            if c == name:
                train_ids[i] = int(tid)
    model_path = (path.parent / data["model"]).resolve()
    if not model_path.is_file():
        raise card_error(path, "/model", f"{data['model']!r} → {model_path} does not exist; "
                         "the path is relative to the card")
    size = inp["size"]
    return Card(
        path=path.resolve(), kind=data["kind"], model_path=model_path, input_name=inp["name"],
        layout=inp["layout"], color=inp["color"],
        size=None if size is None else (int(size[0]), int(size[1])),
        resize=inp.get("resize", "stretch"), pad_value=float(inp.get("pad_value", 114)),
        scale=float(inp["scale"]),
        mean=(float(inp["mean"][0]), float(inp["mean"][1]), float(inp["mean"][2])),
        std=(float(inp["std"][0]), float(inp["std"][1]), float(inp["std"][2])),
        dtype=inp["dtype"], family=family, outputs=tuple(out["names"]),
        score_threshold=float(out.get("score_threshold", 0.5)),
        nms_iou=float(out.get("nms_iou", 0.7)),
        mask_threshold=float(out.get("mask_threshold", 0.5)),
        max_detections=int(out.get("max_detections", 300)),
        classes=classes, train_ids=tuple(train_ids), sha256=hashlib.sha256(raw).hexdigest(),
    )
