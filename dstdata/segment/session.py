"""One ONNX Runtime session for a card, checked against it on load.

:func:`open_session` builds the session on the requested device (``cpu``, or ``cuda`` through
``CUDAExecutionProvider`` when this onnxruntime offers it) and compares the model's input and
outputs with the card: names, ranks, dtypes, the channel count, a fixed input size, and the
class count where the model's output fixes it.  A mismatch is a
:class:`~dstdata.errors.ModelCardError` naming the card field and the model's actual value —
the usual sign of a card written for another model.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from dstdata.errors import UsageError
from dstdata.segment.card import FAMILY_OUTPUTS, Card

__all__ = ["DEVICES", "Segmenter", "open_session", "providers_for"]

DEVICES = ("cpu", "cuda")

_ORT_TYPES = {"float32": "tensor(float)", "float16": "tensor(float16)", "uint8": "tensor(uint8)"}
_FLOAT = ("tensor(float)", "tensor(float16)", "tensor(double)")
_INT = ("tensor(int64)", "tensor(int32)", "tensor(uint8)", "tensor(int8)", "tensor(uint16)",
        "tensor(int16)", "tensor(uint32)", "tensor(uint64)")
#: family → per output role: (rank, allowed ONNX types)
_EXPECT: dict[str, tuple[tuple[int, tuple[str, ...]], ...]] = {
    "semantic-logits": ((4, _FLOAT),),
    "semantic-labels": ((3, _INT),),  # or (N, 1, h, w), as mmdeploy exports
    "maskrcnn": ((2, _FLOAT), (1, _INT), (1, _FLOAT), (4, _FLOAT)),
    "yolo-seg": ((3, _FLOAT), (4, _FLOAT)),
}


def providers_for(device: str) -> list[str]:
    """ONNX Runtime execution providers for ``device`` (``cpu`` | ``cuda``)."""
    import onnxruntime as ort

    if device == "cpu":
        return ["CPUExecutionProvider"]
    if device == "cuda":
        have = ort.get_available_providers()
        if "CUDAExecutionProvider" not in have:
            raise UsageError(
                f"--device cuda: this onnxruntime ({ort.__version__}) offers no "
                f"CUDAExecutionProvider (it has {have}); install onnxruntime-gpu or use "
                "--device cpu"
            )
        return ["CUDAExecutionProvider", "CPUExecutionProvider"]
    raise UsageError(f"--device {device!r}: expected one of {', '.join(DEVICES)}")


@dataclass
class Segmenter:
    """A card with its live session.  ``max_batch`` is the model's fixed batch size (1 for a
    ``CHW`` input) or None when the batch axis is free."""

    card: Card
    session: Any
    max_batch: int | None

    def run(self, x: NDArray[Any]) -> list[NDArray[Any]]:
        """Run the model on one input tensor; outputs in the card's role order."""
        out: list[NDArray[Any]] = self.session.run(list(self.card.outputs),
                                                   {self.card.input_name: x})
        return out


def _dim(d: Any) -> int | None:
    return d if isinstance(d, int) and d > 0 else None


def open_session(card: Card, device: str = "cpu", *, threads: int = 0) -> Segmenter:
    """The checked session of ``card`` on ``device``; ``threads`` intra-op threads
    (0 = onnxruntime's default)."""
    import onnxruntime as ort

    opts = ort.SessionOptions()
    opts.intra_op_num_threads = threads
    opts.inter_op_num_threads = 1
    opts.log_severity_level = 3
    try:
        sess = ort.InferenceSession(str(card.model_path), sess_options=opts,
                                    providers=providers_for(device))
    except UsageError:
        raise
    except Exception as e:  # onnxruntime raises its own exception types for bad files
        raise card.error("/model", f"{card.model_path} cannot be loaded by onnxruntime: "
                         f"{type(e).__name__}: {str(e).strip()[:300]}") from None
    return Segmenter(card, sess, check_model(card, sess))


def check_model(card: Card, sess: Any) -> int | None:
    """Compare ``sess``'s inputs/outputs with ``card``; return the fixed batch size or None."""
    inputs = {i.name: i for i in sess.get_inputs()}
    if card.input_name not in inputs or len(inputs) != 1:
        raise card.error("/input/name", f"{card.input_name!r} but the model's input(s) are "
                         f"{sorted(inputs)}; the card must name the model's one input")
    inp = inputs[card.input_name]
    rank = 4 if card.layout == "NCHW" else 3
    if len(inp.shape) != rank:
        raise card.error("/input/layout", f"{card.layout} (rank {rank}) but the model's input "
                         f"{inp.name!r} has shape {inp.shape} (rank {len(inp.shape)})")
    if inp.type != _ORT_TYPES[card.dtype]:
        raise card.error("/input/dtype", f"{card.dtype!r} but the model's input {inp.name!r} "
                         f"is {inp.type}")
    c, h, w = inp.shape[-3:]
    if _dim(c) is not None and c != 3:
        raise card.error("/input/layout", f"{card.layout}: the model's input {inp.name!r} has "
                         f"{c} channels at axis {rank - 3}, expected 3")
    fixed = (_dim(h), _dim(w))
    if fixed[0] is not None or fixed[1] is not None:
        want = card.size
        if want is None or any(f is not None and f != s for f, s in zip(fixed, want, strict=True)):
            raise card.error("/input/size", f"{None if want is None else list(want)} but the "
                             f"model's input {inp.name!r} is fixed at H, W = {list(fixed)}")
    outputs = {o.name: o for o in sess.get_outputs()}
    roles = FAMILY_OUTPUTS[card.family]
    for j, (name, role, (want_rank, types)) in enumerate(
            zip(card.outputs, roles, _EXPECT[card.family], strict=True)):
        field = f"/output/names/{j}"
        if name not in outputs:
            raise card.error(field, f"{name!r} ({card.family} {role}) but the model's outputs "
                             f"are {sorted(outputs)}")
        o = outputs[name]
        labels4 = card.family == "semantic-labels" and len(o.shape) == 4 and o.shape[1] in (1, None)
        if len(o.shape) != want_rank and not labels4:  # labels may also be (N, 1, h, w)
            raise card.error(field, f"{name!r} is the {card.family} {role} output, rank "
                             f"{want_rank}, but the model gives shape {o.shape}")
        if o.type not in types:
            raise card.error(field, f"{name!r} is the {card.family} {role} output "
                             f"({'float' if types is _FLOAT else 'integer'}) but the model "
                             f"gives {o.type}")
    _check_classes(card, outputs)
    n = _dim(inp.shape[0]) if rank == 4 else 1
    return n


def _check_classes(card: Card, outputs: dict[str, Any]) -> None:
    """Where the model fixes its class count, it must be the card's."""
    if card.family == "semantic-logits":
        c = _dim(outputs[card.outputs[0]].shape[1])
        if c is not None and c != card.n_classes:
            raise card.error("/classes", f"{card.n_classes} classes but the model's logits "
                             f"{card.outputs[0]!r} have {c} channels")
    elif card.family == "yolo-seg":
        ch = _dim(outputs[card.outputs[0]].shape[1])
        nm = _dim(outputs[card.outputs[1]].shape[1])
        if nm is not None and ch is not None and ch != 4 + card.n_classes + nm:
            raise card.error("/classes", f"{card.n_classes} classes but the model's "
                             f"{card.outputs[0]!r} has {ch} rows = 4 + {ch - 4 - nm} classes + "
                             f"{nm} mask coefficients")


def as_input(x: NDArray[np.float32], dtype: str) -> NDArray[Any]:
    """The preprocessed float batch as the card's input dtype (uint8 rounded and clipped)."""
    if dtype == "uint8":
        return np.clip(np.rint(x), 0, 255).astype(np.uint8)
    return x.astype(np.dtype(dtype), copy=False)
