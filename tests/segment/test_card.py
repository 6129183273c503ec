"""Cards: schema conformance, trainIds, and a model that does not match its card."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from models import constant_model, conv_logits_model, write_card

from dstdata.errors import ModelCardError, UsageError
from dstdata.segment import load_card, open_session, validate_card

CLASSES = ["road", "car", "sky"]
MAP = {"road": 0, "car": 13, "sky": 10}


@pytest.fixture
def logits(tmp_path: Path) -> Path:
    return conv_logits_model(tmp_path / "m.onnx", np.eye(3))


def _edit(path: Path, **changes: object) -> Path:
    """Set JSON paths ``a__b=value`` in the card at ``path``; ``value=...`` deletes."""
    data = json.loads(path.read_text())
    for key, value in changes.items():
        *parents, leaf = key.split("__")
        node = data
        for p in parents:
            node = node[p]
        if value is ...:
            del node[leaf]
        else:
            node[leaf] = value
    path.write_text(json.dumps(data))
    return path


def test_good_card_loads(tmp_path: Path, logits: Path) -> None:
    c = load_card(write_card(tmp_path / "card.json", logits, classes=CLASSES, map=MAP))
    assert c.train_ids == (0, 13, 10) and c.model_path == logits.resolve()
    assert c.family == "semantic-logits" and c.outputs == ("logits",) and len(c.sha256) == 64


@pytest.mark.parametrize(("change", "field"), [
    ({"map": ...}, "map"),
    ({"input__layout": "NHWC"}, "/input/layout"),
    ({"input__mean": [0, 0]}, "/input/mean"),
    ({"input__std": [1, 0, 1]}, "/input/std/1"),
    ({"input__size": [4]}, "/input/size"),
    ({"output__family": "deeplab"}, "/output/family"),
    ({"kind": "panoptic"}, "/kind"),
    ({"extra": 1}, "extra"),
])
def test_nonconforming_card_names_file_and_field(tmp_path: Path, logits: Path,
                                                 change: dict[str, object], field: str) -> None:
    path = _edit(write_card(tmp_path / "card.json", logits, classes=CLASSES, map=MAP), **change)
    with pytest.raises(ModelCardError, match="does not conform") as e:
        load_card(path)
    assert str(path) in str(e.value) and field in str(e.value)


def test_schema_reports_json_paths() -> None:
    problems = dict(validate_card({"format": "dst-segmenter-v1", "input": {"scale": -1}}))
    assert "/input" in problems and "/" in problems


@pytest.mark.parametrize(("mapping", "field", "text"), [
    ({"car": 19}, "/map/car", "trainId 19 is not a Cityscapes trainId"),
    ({"car": -1}, "/map/car", "trainId -1"),
    ({"lorry": 14}, "/map/lorry", "not one of the card's classes"),
])
def test_unknown_train_id_or_class_refused(tmp_path: Path, logits: Path,
                                           mapping: dict[str, int], field: str,
                                           text: str) -> None:
    path = write_card(tmp_path / "card.json", logits, classes=CLASSES, map=mapping)
    with pytest.raises(ModelCardError, match=text) as e:
        load_card(path)
    assert f"field {field}" in str(e.value) and str(path) in str(e.value)


def test_ignore_255_and_card_level_checks(tmp_path: Path, logits: Path) -> None:
    assert load_card(write_card(tmp_path / "a.json", logits, classes=CLASSES,
                                map={"sky": 255})).train_ids == (255, 255, 255)
    with pytest.raises(ModelCardError, match=r"/output/names.*2 name\(s\).*1 outputs"):
        load_card(write_card(tmp_path / "b.json", logits, classes=CLASSES, map=MAP,
                             names=["logits", "aux"]))
    with pytest.raises(ModelCardError, match=r"/kind.*'instance'.*semantic family"):
        load_card(write_card(tmp_path / "c.json", logits, classes=CLASSES, map=MAP,
                             kind="instance"))
    with pytest.raises(ModelCardError, match=r"/model.*does not exist"):
        load_card(_edit(write_card(tmp_path / "d.json", logits, classes=CLASSES, map=MAP),
                        model="gone.onnx"))
    with pytest.raises(ModelCardError, match=r"/input/dtype.*uint8"):
        load_card(write_card(tmp_path / "e.json", logits, classes=CLASSES, map=MAP,
                             dtype="uint8", scale=0.5))
    (tmp_path / "f.json").write_text("{not json")
    with pytest.raises(ModelCardError, match="not a JSON model card"):
        load_card(tmp_path / "f.json")
    with pytest.raises(ModelCardError, match="not found"):
        load_card(tmp_path / "none.json")


# -- card/model mismatch ----------------------------------------------------------------------
def test_input_name_mismatch_names_the_models_input(tmp_path: Path, logits: Path) -> None:
    path = write_card(tmp_path / "card.json", logits, classes=CLASSES, map=MAP, name="pixels")
    with pytest.raises(ModelCardError, match=r"field /input/name: 'pixels'.*\['image'\]"):
        open_session(load_card(path))


def test_class_count_mismatch(tmp_path: Path, logits: Path) -> None:
    path = write_card(tmp_path / "card.json", logits, classes=[*CLASSES, "person"], map=MAP)
    with pytest.raises(ModelCardError, match=r"/classes: 4 classes.*3 channels"):
        open_session(load_card(path))


def test_output_name_and_count_mismatch(tmp_path: Path) -> None:
    # a 2-output model (yolo-like) under a maskrcnn card: the missing outputs are named
    model = constant_model(tmp_path / "two.onnx", "images", [3, "H", "W"], {
        "boxes": np.zeros((0, 4), np.float32), "labels": np.zeros(0, np.int64)})
    path = write_card(tmp_path / "card.json", model, kind="instance", family="maskrcnn",
                      names=["boxes", "labels", "scores", "masks"], classes=CLASSES, map=MAP,
                      name="images", layout="CHW")
    with pytest.raises(ModelCardError, match=r"/output/names/2: 'scores'.*\['boxes', 'labels'\]"):
        open_session(load_card(path))


def test_rank_dtype_and_size_mismatch(tmp_path: Path, logits: Path) -> None:
    with pytest.raises(ModelCardError, match=r"/input/layout: CHW.*rank 4"):
        open_session(load_card(write_card(tmp_path / "a.json", logits, classes=CLASSES,
                                          map=MAP, layout="CHW")))
    with pytest.raises(ModelCardError, match=r"/input/dtype: 'float16'.*tensor\(float\)"):
        open_session(load_card(write_card(tmp_path / "b.json", logits, classes=CLASSES,
                                          map=MAP, dtype="float16")))
    fixed = conv_logits_model(tmp_path / "f.onnx", np.eye(3), size=(8, 8))
    with pytest.raises(ModelCardError, match=r"/input/size: \[8, 6\].*\[8, 8\]"):
        open_session(load_card(write_card(tmp_path / "c.json", fixed, classes=CLASSES,
                                          map=MAP, size=[8, 6])))
    # semantic-logits card on a labels-rank output
    model = constant_model(tmp_path / "l.onnx", "image", ["N", 3, "H", "W"],
                           {"logits": np.zeros((1, 4, 4), np.float32)})
    with pytest.raises(ModelCardError, match=r"/output/names/0.*rank 4.*\[1, 4, 4\]"):
        open_session(load_card(write_card(tmp_path / "d.json", model, classes=CLASSES,
                                          map=MAP)))


def test_not_an_onnx_file(tmp_path: Path) -> None:
    (tmp_path / "bad.onnx").write_bytes(b"not a model")
    path = write_card(tmp_path / "card.json", tmp_path / "bad.onnx", classes=CLASSES, map=MAP)
    with pytest.raises(ModelCardError, match=r"/model.*cannot be loaded by onnxruntime"):
        open_session(load_card(path))


def test_cuda_without_provider_is_a_clear_error(tmp_path: Path, logits: Path) -> None:
    import onnxruntime as ort

    if "CUDAExecutionProvider" in ort.get_available_providers():
        pytest.skip("this onnxruntime offers CUDA: the refusal cannot be seen here")
    c = load_card(write_card(tmp_path / "card.json", logits, classes=CLASSES, map=MAP))
    with pytest.raises(UsageError, match="no CUDAExecutionProvider"):
        open_session(c, "cuda")
