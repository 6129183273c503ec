"""``dsttrain train-seg`` → ``export-onnx`` → ``dstdata segment``: the exported card runs and
its pixel accuracy on the training frames beats an untrained network and the majority class."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from dstdata.cli import main as dstdata_main
from dstdata.segment import load_card
from dstdata.store import Store, create_store, open_store, spec_for_frames, write_frames
from dstdata.testing import make_frames
from dsttrain.cli import main as dsttrain_main
from dsttrain.segnet import SegNet, load_sample


def _world(path: Path, n: int = 6) -> Store:
    """Frames 96×64: sky (10) above a horizon, road (0) below, a red car (13) box, noise;
    the horizon and the car move from frame to frame."""
    rng = np.random.default_rng(0)
    frames = []
    for i, f in enumerate(make_frames(n, size=(96, 64))):
        sem = np.zeros((64, 96), np.uint8)
        horizon = 24 + 3 * i
        sem[:horizon] = 10
        x0, y0 = 10 + 12 * i, horizon + 4
        sem[y0:y0 + 16, x0:x0 + 24] = 13
        colours = np.zeros((256, 3), np.int16)
        colours[0], colours[10], colours[13] = (110, 110, 110), (70, 130, 230), (200, 30, 30)
        img = colours[sem] + rng.integers(-20, 21, (64, 96, 3))
        frames.append(replace(f, image=np.clip(img, 0, 255).astype(np.uint8), semantic=sem))
    s = create_store(path)
    write_frames(s, "world", frames, spec=spec_for_frames(frames, shard_frames=4))
    return s


def test_train_export_segment(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    torch.set_num_threads(1)
    store = _world(tmp_path / "store")
    run, out = tmp_path / "run", tmp_path / "export"
    assert dsttrain_main(["train-seg", store.url, "--domains", "world", "--out", str(run),
                          "--size", "64x32", "--force-aspect", "--steps", "20", "--batch", "2",
                          "--lr", "3e-3", "--no-progress"]) == 0
    assert dsttrain_main(["export-onnx", str(run), "--out", str(out)]) == 0
    card = load_card(out / "card.json")
    assert card.size == (32, 64) and card.family == "semantic-logits"
    assert card.train_ids == tuple(range(19))
    assert dstdata_main(["segment", store.url, "--domain", "world", "--model",
                         str(out / "card.json")]) == 0, capsys.readouterr().err
    d = open_store(store.url).domain("world")
    gt = np.stack([d.read("semantic", i) for i in range(len(d))])
    pred = np.stack([d.read("seg/semantic", i) for i in range(len(d))])
    acc = float((pred == gt).mean())
    # an untrained network of the same architecture, in eval mode as exported
    torch.manual_seed(0)
    net = SegNet().eval()
    with torch.no_grad():
        x = torch.from_numpy(np.stack([load_sample(d, i, (32, 64))[0] for i in range(len(d))])
                             .transpose(0, 3, 1, 2).astype(np.float32) / 255)
        small = net(x).argmax(1).numpy()
    rows = np.floor((np.arange(64) + 0.5) / 2).astype(int)  # nearest back to 64×96
    cols = np.floor((np.arange(96) + 0.5) * 2 / 3).astype(int)
    untrained = small[:, rows][:, :, cols]
    acc0 = float((untrained == gt).mean())
    majority = float(np.bincount(gt.ravel()).max() / gt.size)
    print(f"pixel accuracy: trained {acc:.3f}, untrained {acc0:.3f}, majority {majority:.3f}")
    assert acc > max(acc0, majority) + 0.1


def test_train_seg_refuses_a_domain_without_labels(tmp_path: Path,
                                                   capsys: pytest.CaptureFixture[str]) -> None:
    s = create_store(tmp_path / "s")
    frames = make_frames(2)
    write_frames(s, "bare", frames, spec=spec_for_frames(frames))
    rc = dsttrain_main(["train-seg", s.url, "--domains", "bare", "--out",
                        str(tmp_path / "r"), "--steps", "1", "--size", "32x32"])
    assert rc == 2 and "has no semantic array to train on" in capsys.readouterr().err
    rc = dsttrain_main(["export-onnx", str(tmp_path / "none"), "--out", str(tmp_path / "o")])
    assert rc == 1 and "no segmenter checkpoint" in capsys.readouterr().err
