"""Each output family, on tiny ONNX models, decodes to hand-computed labels and instances."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from models import constant_model, conv_logits_model, labels_model, write_card

from dstdata.errors import ModelCardError
from dstdata.segment import decode_instances, load_card, nms, open_session, preprocess
from dstdata.segment.decode import paint_instances
from dstdata.segment.run import _run_instances, _run_semantic

CLASSES = ["road", "car", "sky"]
MAP = {"road": 0, "car": 13, "sky": 10}


def _image(pixels: list[tuple[int, int, int]], h: int = 2) -> np.ndarray:
    """Columns of constant colour: ``(h, len(pixels), 3)``."""
    return np.repeat(np.array(pixels, np.uint8)[None], h, axis=0)


def _semantic(tmp_path: Path, image: np.ndarray, **card: object) -> np.ndarray:
    model = conv_logits_model(tmp_path / "m.onnx", np.eye(3))
    c = load_card(write_card(tmp_path / "card.json", model, classes=CLASSES, map=MAP, **card))
    return _run_semantic(open_session(c), [image], 4)[0]


def test_logits_argmax_maps_to_train_ids(tmp_path: Path) -> None:
    # identity 1x1 conv: the winning class is the largest channel the network sees
    img = _image([(200, 50, 10), (10, 200, 50), (10, 50, 200)])
    assert _semantic(tmp_path, img).tolist() == [[0, 13, 10]] * 2


def test_bgr_card_reverses_the_channels(tmp_path: Path) -> None:
    img = _image([(200, 50, 10), (10, 200, 50), (10, 50, 200)])
    # the network sees (B, G, R): class 0 wins where blue is largest
    assert _semantic(tmp_path, img, color="BGR").tolist() == [[10, 13, 0]] * 2


def test_mean_std_preprocessing(tmp_path: Path) -> None:
    # pixel (100, 120, 90): raw argmax G; with mean G=100 the network sees (100, 20, 90) → R
    # and with std B=0.1 it sees (100, 200, 900) → B
    img = _image([(100, 120, 90)])
    assert _semantic(tmp_path, img).tolist() == [[13], [13]]
    assert _semantic(tmp_path, img, mean=[0, 100, 0]).tolist() == [[0], [0]]
    assert _semantic(tmp_path, img, std=[1, 1, 0.1]).tolist() == [[10], [10]]
    # scale applies before the mean: 0.01·(100, 120, 90) − (0, 0.5, 0) = (1, 0.7, 0.9) → R
    assert _semantic(tmp_path, img, scale=0.01, mean=[0, 0.5, 0]).tolist() == [[0], [0]]


def test_unmapped_class_is_ignore(tmp_path: Path) -> None:
    model = conv_logits_model(tmp_path / "m.onnx", np.eye(3))
    c = load_card(write_card(tmp_path / "card.json", model, classes=CLASSES,
                             map={"road": 0, "car": 13}))
    out = _run_semantic(open_session(c), [_image([(0, 0, 9), (9, 0, 0)])], 4)[0]
    assert out.tolist() == [[255, 0]] * 2


def test_fixed_size_resize_and_nearest_back(tmp_path: Path) -> None:
    # frame 8×12 of constant 2×2 blocks → card size 4×6 (exact halving) → labels of the
    # blocks → nearest back: frame pixel x takes block x // 2
    rng = np.random.default_rng(0)
    blocks = rng.integers(0, 3, (4, 6))
    colours = np.array([(200, 0, 0), (0, 200, 0), (0, 0, 200)], np.uint8)
    img = colours[np.kron(blocks, np.ones((2, 2), int))]
    model = conv_logits_model(tmp_path / "m.onnx", np.eye(3), size=(4, 6))
    c = load_card(write_card(tmp_path / "card.json", model, classes=CLASSES, map=MAP,
                             size=[4, 6]))
    out = _run_semantic(open_session(c), [img], 4)[0]
    lut = np.array([0, 13, 10])
    assert out.shape == (8, 12)
    assert np.array_equal(out, lut[np.kron(blocks, np.ones((2, 2), int))])


def test_low_resolution_logits_go_back_nearest(tmp_path: Path) -> None:
    # a stride-2 conv samples input pixels (2i, 2j); logits (h/2, w/2) → frame x takes
    # logit column floor((x + 0.5)/2) = x // 2, which saw input column 2·(x // 2)
    rng = np.random.default_rng(1)
    cls = rng.integers(0, 3, (6, 10))
    colours = np.array([(200, 0, 0), (0, 200, 0), (0, 0, 200)], np.uint8)
    model = conv_logits_model(tmp_path / "m.onnx", np.eye(3), stride=2)
    c = load_card(write_card(tmp_path / "card.json", model, classes=CLASSES, map=MAP))
    out = _run_semantic(open_session(c), [colours[cls]], 4)[0]
    lut = np.array([0, 13, 10])
    ys, xs = np.mgrid[0:6, 0:10]
    assert np.array_equal(out, lut[cls[2 * (ys // 2), 2 * (xs // 2)]])


def test_semantic_labels_family(tmp_path: Path) -> None:
    model = labels_model(tmp_path / "m.onnx", np.eye(3))
    c = load_card(write_card(tmp_path / "card.json", model, family="semantic-labels",
                             names=["labels"], classes=CLASSES, map=MAP))
    out = _run_semantic(open_session(c), [_image([(200, 50, 10), (10, 50, 200)])], 4)[0]
    assert out.tolist() == [[0, 10]] * 2
    # labels as (N, 1, h, w), as mmdeploy exports them
    model4 = labels_model(tmp_path / "m4.onnx", np.eye(3), keepdims=True)
    c4 = load_card(write_card(tmp_path / "card4.json", model4, family="semantic-labels",
                              names=["labels"], classes=CLASSES, map=MAP))
    out4 = _run_semantic(open_session(c4), [_image([(200, 50, 10), (10, 50, 200)])], 4)[0]
    assert out4.tolist() == [[0, 10]] * 2
    # a card with fewer classes than the model's labels reach: a clear error
    c2 = load_card(write_card(tmp_path / "card2.json", model, family="semantic-labels",
                              names=["labels"], classes=["road", "car"], map={"road": 0}))
    with pytest.raises(ModelCardError, match=r"/classes.*class index 2.*2 classes"):
        _run_semantic(open_session(c2), [_image([(10, 50, 200)])], 4)


# -- Mask R-CNN -----------------------------------------------------------------------------
COCO = ["__background__", "person", "bicycle", "car", "motorcycle", "kite"]
COCO_MAP = {"person": 11, "bicycle": 18, "car": 13, "motorcycle": 17}


def _rect(h: int, w: int, y0: int, y1: int, x0: int, x1: int) -> np.ndarray:
    m = np.zeros((h, w), np.float32)
    m[y0:y1, x0:x1] = 0.9
    return m


def _maskrcnn(tmp_path: Path, boxes: list[list[float]], labels: list[int],
              scores: list[float], masks: list[np.ndarray], h: int = 6, w: int = 8,
              **card: object) -> tuple[np.ndarray, list[int]]:
    k = len(scores)
    model = constant_model(tmp_path / "mrcnn.onnx", "images", [3, "H", "W"], {
        "boxes": np.array(boxes, np.float32).reshape(k, 4),
        "labels": np.array(labels, np.int64).reshape(k),
        "scores": np.array(scores, np.float32).reshape(k),
        "masks": np.array(masks, np.float32).reshape(k, 1, h, w),
    })
    c = load_card(write_card(tmp_path / "mrcnn.json", model, kind="instance", family="maskrcnn",
                             names=["boxes", "labels", "scores", "masks"], classes=COCO,
                             map=COCO_MAP, name="images", layout="CHW", scale=1 / 255, **card))
    seg = open_session(c)
    assert seg.max_batch == 1
    img = np.zeros((h, w, 3), np.uint8)
    valid = np.ones((h, w), bool)
    return _run_instances(seg, [img], [valid], 4)[0]


def test_maskrcnn_instances_by_score_without_overwrite(tmp_path: Path) -> None:
    h, w = 6, 8
    ids, tids = _maskrcnn(
        tmp_path,
        boxes=[[2, 1, 6, 4], [0, 0, 4, 3], [0, 0, 8, 6], [5, 3, 8, 6], [0, 4, 2, 6]],
        labels=[4, 3, 1, 5, 2],
        scores=[0.8, 0.9, 0.3, 0.95, 0.6],
        masks=[_rect(h, w, 1, 4, 2, 6),   # motorcycle 0.8: overlaps the car
               _rect(h, w, 0, 3, 0, 4),   # car 0.9: painted first
               _rect(h, w, 0, 6, 0, 8),   # person 0.3: below the 0.5 threshold
               _rect(h, w, 3, 6, 5, 8),   # kite 0.95: class not mapped → dropped
               _rect(h, w, 4, 6, 0, 2)],  # bicycle 0.6 at the bottom-left image border
    )
    expected = np.zeros((h, w), np.uint16)
    expected[0:3, 0:4] = 1                    # car (score 0.9), though second in the model
    expected[1:4, 2:6][expected[1:4, 2:6] == 0] = 2  # motorcycle keeps what the car left
    expected[4:6, 0:2] = 3                    # bicycle, touching two borders
    assert np.array_equal(ids, expected)
    assert tids == [13, 17, 18]


def test_maskrcnn_empty_detection_set(tmp_path: Path) -> None:
    ids, tids = _maskrcnn(tmp_path, boxes=[], labels=[], scores=[], masks=[])
    assert ids.shape == (6, 8) and not ids.any() and tids == []


def test_maskrcnn_threshold_and_fully_covered_detection(tmp_path: Path) -> None:
    h, w = 6, 8
    ids, tids = _maskrcnn(
        tmp_path, boxes=[[0, 0, 8, 6], [1, 1, 3, 3]], labels=[3, 3], scores=[0.7, 0.6],
        masks=[_rect(h, w, 0, 6, 0, 8), _rect(h, w, 1, 3, 1, 3)], output_score_threshold=0.65)
    # the second (0.6) is below the card's threshold 0.65; the first covers everything
    assert (ids == 1).all() and tids == [13]
    ids, tids = _maskrcnn(
        tmp_path, boxes=[[0, 0, 8, 6], [1, 1, 3, 3]], labels=[3, 3], scores=[0.7, 0.6],
        masks=[_rect(h, w, 0, 6, 0, 8), _rect(h, w, 1, 3, 1, 3)])
    # the second is kept but has no free pixel left: it gets no id (ids stay 1..K)
    assert (ids == 1).all() and tids == [13]


# -- YOLO-seg -------------------------------------------------------------------------------
NM = 32


def _yolo_outputs(dets: list[tuple[float, float, float, float, int, float, float]],
                  nc: int, mh: int, mw: int) -> dict[str, np.ndarray]:
    """Anchors ``(cx, cy, w, h, class, score, coefficient on prototype 0)``; prototype 0 is
    +10 everywhere (sigmoid ≈ 1), so a coefficient 1 gives a full mask cut to its box and −1
    an empty one."""
    a = len(dets)
    out0 = np.zeros((1, 4 + nc + NM, a), np.float32)
    for j, (cx, cy, bw, bh, cls, score, coef) in enumerate(dets):
        out0[0, :4, j] = (cx, cy, bw, bh)
        out0[0, 4 + cls, j] = score
        out0[0, 4 + nc, j] = coef
    protos = np.zeros((1, NM, mh, mw), np.float32)
    protos[0, 0] = 10.0
    return {"output0": out0, "output1": protos}


def _yolo(tmp_path: Path, dets: list[tuple[float, float, float, float, int, float, float]],
          image_hw: tuple[int, int], proto_hw: tuple[int, int], *, size: list[int] | None = None,
          **card: object) -> tuple[np.ndarray, list[int]]:
    model = constant_model(tmp_path / "yolo.onnx", "images", [1, 3, "H", "W"],
                           _yolo_outputs(dets, 2, *proto_hw))
    c = load_card(write_card(tmp_path / "yolo.json", model, kind="instance", family="yolo-seg",
                             names=["output0", "output1"], classes=["car", "truck"],
                             map={"car": 13, "truck": 14}, name="images", size=size,
                             scale=1 / 255, **card))
    img = np.zeros((*image_hw, 3), np.uint8)
    return _run_instances(open_session(c), [img], [np.ones(image_hw, bool)], 4)[0]


def test_yolo_nms_per_class_crop_and_border(tmp_path: Path) -> None:
    h, w = 10, 12
    ids, tids = _yolo(tmp_path, [
        (4.0, 4.0, 4.0, 4.0, 0, 0.9, 1.0),    # car [2,6)×[2,6)
        (4.5, 4.0, 4.0, 4.0, 0, 0.8, 1.0),    # car, IoU 14/18 = 0.78 > 0.7 with it: suppressed
        (4.5, 4.0, 4.0, 4.0, 1, 0.85, 1.0),   # truck, same box: another class, kept
        (9.0, 8.0, 2.0, 2.0, 1, 0.2, 1.0),    # below the threshold
        (0.0, 10.0, 4.0, 4.0, 0, 0.7, 1.0),   # car [-2,2)×[8,12): cut by the image border
        (10.0, 2.0, 2.0, 2.0, 1, 0.6, -1.0),  # mask sigmoid(−10) ≈ 0: no pixel, no id
    ], (h, w), (5, 6))
    expected = np.zeros((h, w), np.uint16)
    expected[2:6, 2:6] = 1          # car
    expected[2:6, 6] = 2            # truck: pixel centres x ∈ [2.5, 6.5) not taken by the car
    expected[8:10, 0:2] = 3         # car at the border
    assert np.array_equal(ids, expected)
    assert tids == [13, 14, 13]


def test_yolo_empty_detection_set(tmp_path: Path) -> None:
    ids, tids = _yolo(tmp_path, [(4.0, 4.0, 4.0, 4.0, 0, 0.3, 1.0)], (10, 12), (5, 6))
    assert not ids.any() and tids == []


def test_yolo_letterbox_maps_boxes_back(tmp_path: Path) -> None:
    # frame 8×16 into a 16×16 letterbox: scale 1, padded 4 rows on top (round(4 − 0.1))
    ids, tids = _yolo(tmp_path, [(4.0, 8.0, 4.0, 4.0, 1, 0.9, 1.0)], (8, 16), (4, 4),
                      size=[16, 16], resize="letterbox")
    expected = np.zeros((8, 16), np.uint16)
    expected[2:6, 2:6] = 1  # input rows [6, 10) are frame rows 2..5
    assert np.array_equal(ids, expected) and tids == [14]


def test_letterbox_preprocess_pads_with_pad_value(tmp_path: Path) -> None:
    model = conv_logits_model(tmp_path / "m.onnx", np.eye(3), size=(16, 16))
    c = load_card(write_card(tmp_path / "c.json", model, classes=CLASSES, map=MAP,
                             size=[16, 16], resize="letterbox", scale=1 / 255,
                             mean=[0.5, 0.5, 0.5], std=[0.5, 0.5, 0.5]))
    img = np.full((8, 16, 3), 255, np.uint8)
    x, (g,) = preprocess([img], c)
    pad = (114 / 255 - 0.5) / 0.5
    assert x.shape == (1, 3, 16, 16)
    assert np.allclose(x[0, :, :4], pad) and np.allclose(x[0, :, 12:], pad)
    assert np.allclose(x[0, :, 4:12], 1.0)
    assert (g.new_h, g.new_w, g.pad_y, g.pad_x) == (8, 16, 4, 0)


def test_paint_respects_allowed_pixels(tmp_path: Path) -> None:
    # pixels outside the frame's valid mask never get an id
    model = constant_model(tmp_path / "yolo.onnx", "images", [1, 3, "H", "W"],
                           _yolo_outputs([(3.0, 3.0, 6.0, 6.0, 0, 0.9, 1.0)], 2, 3, 3))
    c = load_card(write_card(tmp_path / "y.json", model, kind="instance", family="yolo-seg",
                             names=["output0", "output1"], classes=["car", "truck"],
                             map={"car": 13}, name="images"))
    seg = open_session(c)
    x, geoms = preprocess([np.zeros((6, 6, 3), np.uint8)], c)
    (det,) = decode_instances(c, seg.run(x), 1)
    allowed = np.ones((6, 6), bool)
    allowed[:, :2] = False
    ids, tids = paint_instances(c, det, geoms[0], allowed=allowed)
    assert (ids[:, :2] == 0).all() and (ids[:, 2:] == 1).all() and tids == [13]


# -- NMS against its definition ---------------------------------------------------------------
def _iou(a: np.ndarray, b: np.ndarray) -> float:
    iw = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    ih = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = iw * ih
    union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
    return inter / union if union > 0 else 0.0


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 20), st.integers(0, 20), st.integers(1, 12),
                          st.integers(1, 12), st.integers(0, 9)), min_size=0, max_size=12),
       st.sampled_from([0.3, 0.5, 0.7]))
def test_nms_keeps_exactly_the_greedy_set(rows: list[tuple[int, int, int, int, int]],
                                          thr: float) -> None:
    boxes = np.array([(x, y, x + w, y + h) for x, y, w, h, _ in rows], float).reshape(-1, 4)
    scores = np.array([s / 10 for *_, s in rows], float)
    kept = list(nms(boxes, scores, thr))
    # the definition, one box at a time in decreasing score (ties: lower index first)
    order = sorted(range(len(rows)), key=lambda i: (-scores[i], i))
    ref: list[int] = []
    for i in order:
        if all(_iou(boxes[i], boxes[k]) <= thr for k in ref):
            ref.append(i)
    assert kept == ref
