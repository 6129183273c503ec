"""Checkpoints of a training run: atomic writes, ``weights_only`` loads, RNG states.

A checkpoint is a ``dict`` of tensors and plain containers (str, int, float, bool, None, list,
tuple, dict) so that ``torch.load(path, weights_only=True)`` reads it — no pickled objects::

    {"format": "dsttrain-checkpoint", "version": 1, "step": int, "epoch": int,
     "models": {"depth": state_dict, "pose": state_dict (self mode)},
     "optimizer": ..., "scheduler": ..., "sampler": ..., "rng": rng_state(), "config": dict}

Files are ``RUN/checkpoints/step_XXXXXX.pt`` plus ``RUN/checkpoints/last.pt`` (a hard link to
the newest, or a copy where links are not supported), each written under a temporary name and
renamed, so a kill never leaves a half-written checkpoint under a real name.
"""

from __future__ import annotations

import hashlib
import os
import random
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import torch

from dstdata.errors import CorruptFileError, InvalidValueError, MissingFileError

__all__ = [
    "CHECKPOINT_DIR",
    "FORMAT",
    "checkpoint_path",
    "file_sha256",
    "load_checkpoint",
    "resolve_checkpoint",
    "rng_state",
    "save_checkpoint",
    "set_rng_state",
]

FORMAT = "dsttrain-checkpoint"
VERSION = 1
CHECKPOINT_DIR = "checkpoints"
LAST = "last.pt"


def checkpoint_path(run: str | os.PathLike[str], step: int) -> Path:
    """``RUN/checkpoints/step_XXXXXX.pt`` for ``step``."""
    return Path(run) / CHECKPOINT_DIR / f"step_{step:06d}.pt"


def _atomic_save(obj: Any, path: Path) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    with open(tmp, "wb") as f:
        torch.save(obj, f)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def save_checkpoint(run: str | os.PathLike[str], state: dict[str, Any]) -> Path:
    """Write ``state`` (with ``state["step"]``) as ``step_XXXXXX.pt`` and point ``last.pt``
    at it; returns the step file's path."""
    folder = Path(run) / CHECKPOINT_DIR
    folder.mkdir(parents=True, exist_ok=True)
    full = {"format": FORMAT, "version": VERSION, **state}
    path = checkpoint_path(run, int(state["step"]))
    _atomic_save(full, path)
    tmp = folder / f".{LAST}.{os.getpid()}.tmp"
    tmp.unlink(missing_ok=True)
    try:
        os.link(path, tmp)
    except OSError:
        shutil.copyfile(path, tmp)
    os.replace(tmp, folder / LAST)
    return path


def resolve_checkpoint(run: str | os.PathLike[str], which: str = "last") -> Path:
    """``"last"`` → ``RUN/checkpoints/last.pt``; anything else is a file path (absolute, or
    relative to the working directory, or to ``RUN/checkpoints``)."""
    folder = Path(run) / CHECKPOINT_DIR
    if which == "last":
        path = folder / LAST
        if not path.is_file():
            raise MissingFileError(
                f"{path}: no such file; the run {run} has no checkpoint yet (train it first)"
            )
        return path
    for path in (Path(which), folder / which):
        if path.is_file():
            return path
    raise MissingFileError(f"checkpoint {which!r}: no such file (nor {folder / which})")


def load_checkpoint(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Read a checkpoint with ``weights_only=True`` onto the CPU; checks its format."""
    path = Path(path)
    if not path.is_file():
        raise MissingFileError(f"{path}: no such checkpoint file")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises pickle/zip/runtime errors alike
        raise CorruptFileError(
            f"{path}: not a readable dsttrain checkpoint ({type(exc).__name__}: {exc})"
        ) from None
    if not isinstance(state, dict) or state.get("format") != FORMAT:
        raise CorruptFileError(
            f"{path}: not a dsttrain checkpoint (expected a dict with format={FORMAT!r})"
        )
    if state.get("version") != VERSION:
        raise InvalidValueError(
            f"{path}: checkpoint version {state.get('version')!r}; this dsttrain reads {VERSION}"
        )
    return state


def file_sha256(path: str | os.PathLike[str]) -> str:
    """Hex sha256 of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def rng_state() -> dict[str, Any]:
    """The torch (CPU, and CUDA when initialised), numpy-global and ``random`` states as
    tensors and plain containers."""
    np_state = np.random.get_state(legacy=False)
    py_version, py_internal, py_gauss = random.getstate()
    state: dict[str, Any] = {
        "torch": torch.get_rng_state(),
        "numpy": {
            "bit_generator": np_state["bit_generator"],
            "key": torch.from_numpy(np.asarray(np_state["state"]["key"], dtype=np.int64)),
            "pos": int(np_state["state"]["pos"]),
            "has_gauss": int(np_state["has_gauss"]),
            "gauss": float(np_state["gauss"]),
        },
        "python": {"version": py_version,
                   "internal": torch.tensor(py_internal, dtype=torch.int64),
                   "gauss": py_gauss},
    }
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def set_rng_state(state: dict[str, Any]) -> None:
    """Restore what :func:`rng_state` returned."""
    torch.set_rng_state(state["torch"])
    n = state["numpy"]
    np.random.set_state({
        "bit_generator": n["bit_generator"],
        "state": {"key": n["key"].numpy().astype(np.uint32), "pos": n["pos"]},
        "has_gauss": n["has_gauss"],
        "gauss": n["gauss"],
    })
    p = state["python"]
    random.setstate((p["version"], tuple(int(v) for v in p["internal"].tolist()), p["gauss"]))
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])
