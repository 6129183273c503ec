"""The arrays a domain may hold: name → dtype, per-frame trailing shape, fill value."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["ARRAYS", "ArrayLayout"]


@dataclass(frozen=True)
class ArrayLayout:
    """``dtype``; ``channels`` (0 for a plane ``(H, W)``, 3 for ``(H, W, 3)``); ``fill`` for
    canvas padding and frames that lack the array; ``unit`` for documentation."""

    dtype: np.dtype
    channels: int
    fill: int | float
    unit: str

    def frame_shape(self, height: int, width: int) -> tuple[int, ...]:
        return (height, width, self.channels) if self.channels else (height, width)


ARRAYS: dict[str, ArrayLayout] = {
    "image": ArrayLayout(np.dtype("uint8"), 3, 0, "RGB 0-255"),
    "depth": ArrayLayout(np.dtype("float32"), 0, 0.0, "metres z-depth, 0 = invalid"),
    "valid": ArrayLayout(np.dtype("uint8"), 0, 0, "1 = pixel came from the real image"),
    "semantic": ArrayLayout(np.dtype("uint8"), 0, 255, "Cityscapes trainId, 255 = ignore"),
    "instance": ArrayLayout(np.dtype("uint16"), 0, 0, "instance id, 0 = none"),
    "motion": ArrayLayout(np.dtype("uint8"), 0, 0, "1 = moving (local-motion mask)"),
}
