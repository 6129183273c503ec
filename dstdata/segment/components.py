"""Vehicle instances without an instance model: connected components of the semantic result.

Each vehicle trainId (car 13, truck 14, bus 15, train 16, motorcycle 17, bicycle 18) is split
into its 8-connected components (``cv2.connectedComponents``); ids ``1..K`` run over the classes
in that order and, within a class, in OpenCV's label order (first pixel in raster order).
Touching vehicles of one class become one instance — the price of having no instance model.
"""

from __future__ import annotations

import cv2
import numpy as np
from numpy.typing import NDArray

from dstdata.segment.card import VEHICLE_TRAIN_IDS

__all__ = ["vehicle_components"]


def vehicle_components(semantic: NDArray[np.uint8]) -> tuple[NDArray[np.uint16], list[int]]:
    """Instance ids ``(H, W)`` uint16 (0 = none) and the trainId of each id ``1..K``."""
    ids = np.zeros(semantic.shape, np.uint16)
    train_ids: list[int] = []
    for tid in VEHICLE_TRAIN_IDS:
        m = semantic == tid
        if not m.any():
            continue
        n, lab = cv2.connectedComponents(m.astype(np.uint8), connectivity=8, ltype=cv2.CV_32S)
        base = len(train_ids)
        if base + n - 1 > np.iinfo(np.uint16).max:
            n = np.iinfo(np.uint16).max - base + 1  # more than 65535 instances: keep the first
            m &= (lab > 0) & (lab < n)
        ids[m] = (lab[m] + base).astype(np.uint16)
        train_ids.extend([tid] * (n - 1))
    return ids, train_ids
