"""Segmentation through ONNX Runtime: model cards, sessions, output decoding, the
``dstdata segment`` layers ``seg/semantic`` (uint8 trainIds) and ``seg/instance`` (uint16).

See ``docs/segmentation.md`` for writing cards for public exports.
"""

from __future__ import annotations

from dstdata.segment.card import (
    IGNORE,
    TRAIN_IDS,
    VEHICLE_TRAIN_IDS,
    Card,
    load_card,
    validate_card,
)
from dstdata.segment.components import vehicle_components
from dstdata.segment.decode import Detections, decode_instances, decode_semantic, nms
from dstdata.segment.preprocess import Geometry, preprocess
from dstdata.segment.run import INSTANCE, SEMANTIC, SegmentResult, segment_domain
from dstdata.segment.session import Segmenter, open_session

__all__ = [
    "IGNORE",
    "INSTANCE",
    "SEMANTIC",
    "TRAIN_IDS",
    "VEHICLE_TRAIN_IDS",
    "Card",
    "Detections",
    "Geometry",
    "SegmentResult",
    "Segmenter",
    "decode_instances",
    "decode_semantic",
    "load_card",
    "nms",
    "open_session",
    "preprocess",
    "segment_domain",
    "validate_card",
    "vehicle_components",
]
