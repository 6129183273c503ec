"""The cards in docs/segmentation.md load (schema, classes, trainIds) as written."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from dstdata.segment import VEHICLE_TRAIN_IDS, load_card

DOC = Path(__file__).resolve().parents[2] / "docs" / "segmentation.md"
BLOCKS = re.findall(r"```json\n(.*?)```", DOC.read_text(), flags=re.S)


def test_the_doc_has_the_three_cards() -> None:
    families = [json.loads(b)["output"]["family"] for b in BLOCKS]
    assert families == ["semantic-logits", "maskrcnn", "yolo-seg"]


@pytest.mark.parametrize("block", BLOCKS, ids=lambda b: json.loads(b)["model"])
def test_doc_card_loads(block: str, tmp_path: Path) -> None:
    data = json.loads(block)
    (tmp_path / data["model"]).write_bytes(b"")  # load_card needs the file to exist
    (tmp_path / "card.json").write_text(block)
    card = load_card(tmp_path / "card.json")
    if card.kind == "instance":  # every vehicle class of COCO reaches its trainId
        names = {"car": 13, "truck": 14, "bus": 15, "train": 16, "motorcycle": 17,
                 "bicycle": 18}
        assert {card.train_ids[card.classes.index(n)] for n in names} == set(VEHICLE_TRAIN_IDS)
        assert card.classes.index("car") == (3 if card.family == "maskrcnn" else 2)
        assert len(card.classes) == (91 if card.family == "maskrcnn" else 80)
    else:
        assert card.train_ids == tuple(range(19))
