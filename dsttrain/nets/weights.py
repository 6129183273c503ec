"""Load torchvision ImageNet state-dict files into the encoders, strictly.

A torchvision file holds the whole classifier; the encoders build only the convolutional trunk
they use.  :func:`load_torchvision_weights` therefore skips exactly the keys of the parts not
built — ``features.18.*`` and ``classifier.*`` for ``mobilenet_v2``, ``fc.*`` for ``resnet18``/
``resnet34`` — and returns (and logs) them.  Anything else is an error that names the key, the
file and the fix: a key the network has that the file lacks, a key the file has that the network
does not, a shape that differs.  Nothing is loaded unless everything fits (no partial load).

Two tolerated differences:

* **Multi-image first conv.**  When the encoder's first conv (``features.0.0.weight`` /
  ``conv1.weight``) takes ``3k`` channels and the file's takes 3, the file's kernel ``w`` is
  loaded as ``cat([w] · k, dim=1) / k`` — Monodepth2's way to start a pose encoder on two
  stacked frames from ImageNet weights.
* **``num_batches_tracked``.**  Files written before PyTorch 0.4.1 (torchvision's
  ``resnet18-5c106cde.pth`` is one) lack these BatchNorm step counters; they are not weights,
  so a missing one keeps the module's own value.  (It only matters for BN ``momentum=None``.)

The file is read with ``torch.load(path, map_location="cpu", weights_only=True)``: a plain
state dict (``str → Tensor``), as ``torch.save(model.state_dict(), path)`` writes it.
"""

from __future__ import annotations

import logging
import pickle
from collections.abc import Mapping
from pathlib import Path
from typing import Literal

import torch
from torch import Tensor, nn

from dstdata.errors import CorruptFileError, InvalidValueError, MissingFileError, WeightsError

__all__ = ["FIRST_CONV", "UNUSED_PREFIXES", "Arch", "load_torchvision_weights", "read_state_dict"]

log = logging.getLogger(__name__)

Arch = Literal["mobilenet_v2", "resnet18", "resnet34"]

#: Key prefixes of the torchvision parts the encoders do not build, per architecture.
UNUSED_PREFIXES: dict[str, tuple[str, ...]] = {
    "mobilenet_v2": ("features.18.", "classifier."),
    "resnet18": ("fc.",),
    "resnet34": ("fc.",),
}
#: The first convolution's weight key, per architecture (widened for stacked images).
FIRST_CONV: dict[str, str] = {
    "mobilenet_v2": "features.0.0.weight",
    "resnet18": "conv1.weight",
    "resnet34": "conv1.weight",
}

_COUNTER = "num_batches_tracked"
_SHOW = 5  # keys listed in a message before "... (N in all)"


def _listing(keys: list[str]) -> str:
    shown = ", ".join(repr(k) for k in keys[:_SHOW])
    return shown + (f", … ({len(keys)} in all)" if len(keys) > _SHOW else "")


def read_state_dict(path: str | Path) -> dict[str, Tensor]:
    """Read a state-dict file on the CPU with ``weights_only=True``; ``str → Tensor`` checked.

    Raises :class:`MissingFileError` (no such file), :class:`CorruptFileError` (unreadable,
    or a pickle that is more than tensors) or :class:`WeightsError` (not a ``str → Tensor``
    mapping).
    """
    p = Path(path)
    if not p.is_file():
        raise MissingFileError(
            f"weights file {str(p)!r} does not exist; give the path of a torchvision state-dict "
            "file (.pth), e.g. one saved with torch.save(model.state_dict(), path)"
        )
    try:
        obj = torch.load(p, map_location="cpu", weights_only=True)
    except (pickle.UnpicklingError, RuntimeError, EOFError, OSError, ValueError) as e:
        raise CorruptFileError(
            f"weights file {str(p)!r} cannot be read by torch.load(weights_only=True): "
            f"{type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''}; expected a plain "
            "state dict: save it with torch.save(model.state_dict(), path), not the whole model"
        ) from e
    if not isinstance(obj, Mapping):
        raise WeightsError(
            f"weights file {str(p)!r} holds a {type(obj).__name__}, not a state dict "
            "(a mapping of key → tensor); save model.state_dict()"
        )
    bad = [k for k, v in obj.items() if not isinstance(k, str) or not isinstance(v, Tensor)]
    if bad:
        hint = ""
        if any(k in obj for k in ("state_dict", "model")):
            hint = " (it looks like a training checkpoint: save its ['state_dict'] or ['model'])"
        raise WeightsError(
            f"weights file {str(p)!r} is not a plain state dict: entries "
            f"{_listing([str(k) for k in bad])} are not str → Tensor{hint}"
        )
    return dict(obj)


def load_torchvision_weights(module: nn.Module, path: str | Path, *, arch: Arch) -> list[str]:
    """Load a torchvision ``arch`` state-dict file into ``module`` (an encoder); strict.

    Parameters
    ----------
    module:
        A :class:`~dsttrain.nets.MobileNetV2Encoder` (``arch="mobilenet_v2"``) or
        :class:`~dsttrain.nets.ResNetEncoder` (``"resnet18"``/``"resnet34"``), any
        ``num_input_images``.
    path:
        The ``.pth`` file (``torch.save`` of torchvision's ``model.state_dict()``).
    arch:
        The torchvision architecture the file is for.

    Returns
    -------
    list[str]
        The file's keys that were skipped, sorted: exactly those under the prefixes
        :data:`UNUSED_PREFIXES` of ``arch`` that the module does not have.

    Raises
    ------
    MissingFileError, CorruptFileError
        The file is absent or unreadable.
    WeightsError
        A key missing from the file, a key the module does not know, or a shape that differs:
        the message names the key(s) and the file.  The module is left unchanged.
    """
    if arch not in UNUSED_PREFIXES:
        raise InvalidValueError(
            f"arch={arch!r} is not one of {sorted(UNUSED_PREFIXES)}; name the torchvision "
            "architecture the file was saved from"
        )
    p = Path(path)
    state = read_state_dict(p)
    own = module.state_dict()
    first = FIRST_CONV[arch]
    if first not in own:
        raise WeightsError(
            f"a {type(module).__name__} has no {first!r}: arch={arch!r} does not fit it; pass "
            f"the arch the module is built as (loading {str(p)!r})"
        )
    prefixes = UNUSED_PREFIXES[arch]
    extra = sorted(k for k in state if k not in own)
    skipped = [k for k in extra if k.startswith(prefixes)]
    unexpected = [k for k in extra if not k.startswith(prefixes)]
    missing = sorted(k for k in own if k not in state and not k.endswith("." + _COUNTER))
    if missing or unexpected:
        parts = []
        if missing:
            parts.append(f"the file lacks {_listing(missing)}")
        if unexpected:
            parts.append(f"the file has keys the {arch} encoder does not: {_listing(unexpected)}")
        hint = ""
        if unexpected and all(k.startswith("module.") for k in unexpected):
            hint = " The keys start with 'module.' (a DataParallel/DDP save): strip that prefix."
        raise WeightsError(
            f"weights file {str(p)!r} does not fit {arch}: " + "; ".join(parts) + ". Expected a "
            f"torchvision {arch} state dict (keys as torchvision names them; only "
            f"{', '.join(x + '*' for x in prefixes)} may be extra); re-save it from torchvision's "
            f"{arch}() or rename the keys.{hint}"
        )
    new: dict[str, Tensor] = {}
    for k, target in own.items():
        if k not in state:  # a num_batches_tracked counter absent from an old file
            new[k] = target
            continue
        src = state[k]
        if k == first and src.dim() == 4 and target.dim() == 4 and src.shape[1] == 3 \
                and target.shape[1] % 3 == 0 and target.shape[1] > 3 \
                and src.shape[0] == target.shape[0] and src.shape[2:] == target.shape[2:]:
            n = target.shape[1] // 3
            src = torch.cat([src] * n, dim=1) / n
        if tuple(src.shape) != tuple(target.shape):
            raise WeightsError(
                f"weights file {str(p)!r}: {k!r} has shape {tuple(state[k].shape)}, the {arch} "
                f"encoder expects {tuple(target.shape)}; is the file a torchvision {arch} "
                "(width 1.0) state dict? Re-save it from that architecture"
            )
        if src.is_floating_point() != target.is_floating_point():
            raise WeightsError(
                f"weights file {str(p)!r}: {k!r} has dtype {src.dtype}, the encoder expects "
                f"{target.dtype}; re-save the file from torchvision's {arch}()"
            )
        new[k] = src
    module.load_state_dict(new, strict=True)
    filled = sum(1 for k in own if k not in state)
    log.info("loaded %s weights from %s into %s; skipped %d unused keys (%s)%s", arch, p,
             type(module).__name__, len(skipped), ", ".join(x + "*" for x in prefixes),
             f"; {filled} BN counters absent from the file kept" if filled else "")
    return skipped
