"""Tiny ONNX models of each output family, built with ``onnx.helper``, and their cards.

Every model is small enough that its decoded output can be worked out by hand in the tests.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

__all__ = [
    "constant_model",
    "conv_logits_model",
    "labels_model",
    "write_card",
    "write_model",
]

OPSET = [helper.make_opsetid("", 17)]


def _value(name: str, elem: int, shape: list[Any]) -> onnx.ValueInfoProto:
    return helper.make_tensor_value_info(name, elem, shape)


def write_model(graph: onnx.GraphProto, path: Path) -> Path:
    model = helper.make_model(graph, opset_imports=OPSET, producer_name="dst-tests")
    model.ir_version = 8
    onnx.checker.check_model(model)
    onnx.save(model, str(path))
    return path


def conv_logits_model(path: Path, weights: np.ndarray, *, bias: np.ndarray | None = None,
                      input_name: str = "image", output_name: str = "logits",
                      stride: int = 1, size: tuple[int, int] | None = None) -> Path:
    """``logits = Conv1x1(x; weights (C, 3), bias)`` with ``stride``: ``(N, 3, H, W) →
    (N, C, H/stride, W/stride)``; H, W free unless ``size``."""
    c = weights.shape[0]
    h, w = size if size is not None else ("H", "W")
    init = [numpy_helper.from_array(weights.reshape(c, 3, 1, 1).astype(np.float32), "Wt"),
            numpy_helper.from_array((np.zeros(c) if bias is None else bias).astype(np.float32),
                                    "Bs")]
    node = helper.make_node("Conv", [input_name, "Wt", "Bs"], [output_name],
                            kernel_shape=[1, 1], strides=[stride, stride])
    graph = helper.make_graph(
        [node], "logits", [_value(input_name, TensorProto.FLOAT, ["N", 3, h, w])],
        [_value(output_name, TensorProto.FLOAT, ["N", c, None, None])], init)
    return write_model(graph, path)


def labels_model(path: Path, weights: np.ndarray, *, keepdims: bool = False) -> Path:
    """``labels = ArgMax_C(Conv1x1(x; weights))`` as int64 ``(N, H, W)`` (``(N, 1, H, W)``
    with ``keepdims``)."""
    c = weights.shape[0]
    init = [numpy_helper.from_array(weights.reshape(c, 3, 1, 1).astype(np.float32), "Wt")]
    nodes = [helper.make_node("Conv", ["image", "Wt"], ["z"], kernel_shape=[1, 1]),
             helper.make_node("ArgMax", ["z"], ["labels"], axis=1, keepdims=int(keepdims))]
    shape: list[Any] = ["N", 1, "H", "W"] if keepdims else ["N", "H", "W"]
    graph = helper.make_graph(
        nodes, "labels", [_value("image", TensorProto.FLOAT, ["N", 3, "H", "W"])],
        [_value("labels", TensorProto.INT64, shape)], init)
    return write_model(graph, path)


def constant_model(path: Path, input_name: str, input_shape: list[Any],
                   outputs: dict[str, np.ndarray]) -> Path:
    """A model whose outputs are the given constants (the input only has to be fed)."""
    nodes, outs = [], []
    for name, value in outputs.items():
        nodes.append(helper.make_node("Constant", [], [name],
                                      value=numpy_helper.from_array(value, name + "_c")))
        elem = helper.np_dtype_to_tensor_dtype(value.dtype)
        outs.append(_value(name, elem, list(value.shape)))
    graph = helper.make_graph(nodes, "const", [_value(input_name, TensorProto.FLOAT,
                                                      input_shape)], outs)
    return write_model(graph, path)


def write_card(path: Path, model: Path, *, kind: str = "semantic",
               family: str = "semantic-logits", names: list[str] | None = None,
               classes: list[str], map: dict[str, int], **inp: Any) -> Path:
    """A card beside ``model`` (``inp`` overrides the input block; ``output_*`` keys the
    output block)."""
    out = {k[len("output_"):]: v for k, v in inp.items() if k.startswith("output_")}
    inp = {k: v for k, v in inp.items() if not k.startswith("output_")}
    card = {
        "format": "dst-segmenter-v1",
        "kind": kind,
        "model": str(Path(model).relative_to(path.parent)),
        "input": {"name": "image", "layout": "NCHW", "color": "RGB", "size": None,
                  "scale": 1.0, "mean": [0, 0, 0], "std": [1, 1, 1], "dtype": "float32",
                  **inp},
        "output": {"family": family, "names": names or ["logits"], **out},
        "classes": classes,
        "map": map,
    }
    path.write_text(json.dumps(card, indent=1))
    return path
