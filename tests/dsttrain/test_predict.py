"""``dsttrain predict``: a layer ``pred/NAME`` at the canvas size that validate passes, with
the run's attrs, 0 outside valid, metres for a sup run."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
import torch.nn.functional as F

from dstdata.errors import StoreExistsError
from dstdata.store import Store, create_store, open_store, spec_for_frames, write_frames
from dstdata.testing import make_frame, make_frames
from dstdata.types import Intrinsics
from dstdata.validate import validate_store
from dsttrain.cli import main
from dsttrain.predict import PRODUCER, load_depth_net, predict
from dsttrain.train import train
from dsttrain.train.checkpoint import file_sha256
from dsttrain.train.config import TrainConfig


@pytest.fixture(autouse=True)
def _one_thread() -> None:
    torch.set_num_threads(1)


def _store(path: Path) -> Store:
    """Domain ``d``: canvas 96×64 (W×H); frames 1 and 4 are 80×48 (no valid array: their real
    size is the valid region); domain ``v`` has an explicit ``valid`` array."""
    s = create_store(path)
    frames = make_frames(6, size=(96, 64))
    k = frames[0].intrinsics
    small = Intrinsics(k.fx, k.fy, k.cx, k.cy, 80, 48)  # same camera, a smaller image
    frames[1], frames[4] = (make_frame(i, size=(80, 48), intrinsics=small) for i in (1, 4))
    write_frames(s, "d", frames, spec=spec_for_frames(frames, shard_frames=4))
    masked = []
    for f in make_frames(5, size=(96, 64), seed=3):
        valid = np.ones((64, 96), dtype=np.uint8)
        valid[:, :20] = 0
        masked.append(replace(f, extra={"valid": valid}))
    write_frames(s, "v", masked, spec=spec_for_frames(masked, shard_frames=4))
    return s


@pytest.fixture(scope="module")
def trained(tmp_path_factory: pytest.TempPathFactory) -> tuple[Store, Path]:
    torch.set_num_threads(1)
    tmp = tmp_path_factory.mktemp("predict")
    store = _store(tmp / "store")
    run = tmp / "run"
    train(TrainConfig(store=store.url, domains=("d",), mode="sup", out=str(run), steps=1,
                      batch=2, size=(64, 64)), progress=False)
    return store, run


def _expected(net: torch.nn.Module, image: np.ndarray, max_depth: float) -> np.ndarray:
    """Independent: shrink to 64×64 as the training samples are (OpenCV's area filter on the
    uint8 image), net, bilinear back, metres."""
    small = cv2.resize(image, (64, 64), interpolation=cv2.INTER_AREA)
    x = torch.from_numpy(small).permute(2, 0, 1)[None].float() / 255
    with torch.no_grad():
        d = net(x)[0]
    d = F.interpolate(d, size=image.shape[:2], mode="bilinear", align_corners=False)
    return (max_depth * d[0, 0]).numpy()


def test_predict_writes_a_valid_layer_at_the_canvas(trained: tuple[Store, Path]) -> None:
    store, run = trained
    result = predict(run, store.url, "d", "sup1", batch=4, progress=False)
    dom = open_store(store.url).domain("d")
    assert result.name == "pred/sup1" and "pred/sup1" in dom.layers
    info = dom.layer_info("pred/sup1")
    assert info["dtype"] == "float16" and info["shape"] == [6, 64, 96]
    a = info["attrs"]
    assert a["producer"] == PRODUCER and a["mode"] == "sup" and a["unit"] == "metres"
    assert a["checkpoint_sha256"] == file_sha256(run / "checkpoints" / "last.pt")
    assert a["run"] == str(run.resolve()) and a["size"] == [64, 64] and a["step"] == 1
    assert validate_store(store.url, deep=True) == []
    net, *_ = load_depth_net(run)
    for i in range(6):
        got = dom.read("pred/sup1", i)
        assert got.dtype == np.float16 and got.shape == (64, 96)
        h, w = (48, 80) if i in (1, 4) else (64, 96)
        assert (got[h:] == 0).all() and (got[:, w:] == 0).all()
        assert (got[:h, :w] > 0).all() and (got <= 80).all()
        want = _expected(net, dom.read("image", i), 80.0)
        np.testing.assert_allclose(got[:h, :w], want[:h, :w], rtol=2e-3, atol=2e-3)
    # same run and checkpoint again: nothing to do; another checkpoint needs --overwrite
    predict(run, store.url, "d", "sup1", progress=False)
    with pytest.raises(StoreExistsError, match="overwrite"):
        predict(run, store.url, "d", "sup1", progress=False, size=(32, 64))


def test_predict_zeroes_outside_the_valid_mask(trained: tuple[Store, Path],
                                               capsys: pytest.CaptureFixture[str]) -> None:
    store, run = trained
    assert main(["predict", str(run), store.url, "--domain", "v", "--into", "m",
                 "--batch", "3", "--no-progress"]) == 0
    assert "wrote layer pred/m of v (5 frames, metres" in capsys.readouterr().out
    dom = open_store(store.url).domain("v")
    for i in range(5):
        got = dom.read("pred/m", i)
        assert (got[:, :20] == 0).all() and (got[:, 20:] > 0).all()
    assert validate_store(store.url, deep=True) == []


def test_predict_cli_errors(trained: tuple[Store, Path], tmp_path: Path,
                            capsys: pytest.CaptureFixture[str]) -> None:
    store, run = trained
    assert main(["predict", str(tmp_path), store.url, "--domain", "d", "--into", "x"]) == 1
    assert capsys.readouterr().err.startswith("MissingFileError: ")
    assert main(["predict", str(run), store.url, "--domain", "d", "--into", "a/b",
                 "--no-progress"]) == 2
    assert capsys.readouterr().err.startswith("UsageError: layer name 'pred/a/b'")
    assert main(["predict", str(run), store.url, "--domain", "d", "--into", "x",
                 "--checkpoint", "nope.pt"]) == 1
    assert capsys.readouterr().err.startswith("MissingFileError: checkpoint 'nope.pt'")
