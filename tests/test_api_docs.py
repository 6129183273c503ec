"""docs/api.md's examples are tests: every ```python block runs, in order, in one namespace,
in an empty temporary folder (the first block makes the store the others use).

A block preceded by the line ``<!-- slow -->`` (the one that trains a network) runs in
:func:`test_api_doc_slow_examples_run`, marked ``slow``, after the first block."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

DOC = Path(__file__).resolve().parents[1] / "docs" / "api.md"
FENCE = re.compile(r"^(<!-- slow -->\n)?```python\n(.*?)^```", re.S | re.M)


def _blocks() -> list[tuple[int, str, bool]]:
    """``(line of the fence, code, slow)`` of every ```python block, in order."""
    text = DOC.read_text()
    return [(text.count("\n", 0, m.start()) + 1 + bool(m.group(1)), m.group(2),
             bool(m.group(1))) for m in FENCE.finditer(text)]


def _run(blocks: list[tuple[int, str, bool]]) -> None:
    namespace: dict[str, object] = {"__name__": "api_md"}
    for line, code, _ in blocks:
        exec(compile(code, f"{DOC}:{line}", "exec"), namespace)


def test_api_doc_covers_what_a_trainer_and_a_data_engineer_use() -> None:
    text = DOC.read_text()
    for name in ("open_store", "create_store", "store.domains", "summarize", "d.frames",
                 "read_many", "read_frame", "Intrinsics", "Pose", "write_layer",
                 "import_layer", "export_layer", "remove_layer", "TripletDataset", "inv_K",
                 "set_epoch", "excluded_by_reason", "MixedBatchSampler", "mixed_dataset",
                 "world_size", "torchrun", "TrainConfig", "predict(", "fit_scale_store",
                 "evaluate_store"):
        assert name in text, f"docs/api.md does not mention {name}"
    blocks = _blocks()
    assert len(blocks) >= 9 and sum(slow for *_, slow in blocks) == 1
    assert text.count("```python") == len(blocks), "a python block the pattern missed"


def test_api_doc_examples_run(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    _run([b for b in _blocks() if not b[2]])


@pytest.mark.slow
def test_api_doc_slow_examples_run(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    blocks = _blocks()
    _run([blocks[0], *(b for b in blocks if b[2])])
