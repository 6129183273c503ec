"""``dstdata segment`` on a store: hand-computed layers, label copy, components, resume,
and bad input that is a clear error without a partial layer."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from models import constant_model, conv_logits_model, write_card
from scipy import ndimage

from dstdata.cli import main
from dstdata.segment import run as seg_run
from dstdata.segment.card import file_sha256
from dstdata.store import Domain, Store, create_store, open_store, spec_for_frames, write_frames
from dstdata.store.layers import incomplete_layers
from dstdata.testing import make_frame, make_frames
from dstdata.types import Intrinsics
from dstdata.validate import validate_store

CLASSES = ["road", "car", "sky"]
LUT = np.array([0, 13, 10], np.uint8)


def _store(path: Path) -> Store:
    """Domain ``d``: 7 frames 48×24 (W×H), frames 2 and 5 are 40×20; shards of 3; semantic
    and instance arrays (instance: 4×4 blocks numbered per frame)."""
    s = create_store(path)
    frames = make_frames(7, size=(48, 24), semantic=True)
    k = frames[0].intrinsics
    small = Intrinsics(k.fx, k.fy, k.cx, k.cy, 40, 20)
    for i in (2, 5):
        frames[i] = make_frame(i, size=(40, 20), intrinsics=small, semantic=True)
    out = []
    for f in frames:
        h, w = f.image.shape[:2]
        inst = (np.arange(h)[:, None] // 4 * 12 + np.arange(w)[None, :] // 4 + 1)
        inst[f.semantic < 13] = 0
        out.append(replace(f, instance=inst.astype(np.uint16)))
    write_frames(s, "d", out, spec=spec_for_frames(out, shard_frames=3))
    bare = make_frames(3, size=(48, 24))
    write_frames(s, "bare", bare, spec=spec_for_frames(bare, shard_frames=3))
    return s


@pytest.fixture
def store(tmp_path: Path) -> Store:
    return _store(tmp_path / "store")


@pytest.fixture
def card(tmp_path: Path) -> Path:
    model = conv_logits_model(tmp_path / "m.onnx", np.eye(3))
    return write_card(tmp_path / "card.json", model, classes=CLASSES,
                      map={"road": 0, "car": 13, "sky": 10})


def _expected_semantic(d: Domain, i: int) -> np.ndarray:
    """Identity logits: the class is the channel with the largest pixel value; 255 on the
    canvas padding."""
    k = d.intrinsics(i)
    img = d.read("image", i)
    w, h = d.canvas_size
    out = np.full((h, w), 255, np.uint8)
    out[: k.height, : k.width] = LUT[np.argmax(img[: k.height, : k.width], axis=-1)]
    return out


def _same_partition(a: np.ndarray, b: np.ndarray) -> bool:
    """Equal up to renumbering (0 stays 0)."""
    if not np.array_equal(a == 0, b == 0):
        return False
    pairs = np.unique(np.stack([a[a > 0], b[b > 0]]), axis=1)
    return len(np.unique(pairs[0])) == len(np.unique(pairs[1])) == pairs.shape[1]


def test_segment_model_and_components(store: Store, card: Path,
                                      capsys: pytest.CaptureFixture[str]) -> None:
    rc = main(["segment", store.url, "--domain", "d", "--model", str(card),
               "--instances", "components", "--batch", "2"])
    assert rc == 0, capsys.readouterr().err
    d = open_store(store.url).domain("d")
    assert d.layers == ("seg/instance", "seg/semantic")
    sem_info = d.layer_info("seg/semantic")
    assert sem_info["dtype"] == "uint8" and d.layer_info("seg/instance")["dtype"] == "uint16"
    attrs = sem_info["attrs"]
    assert attrs["card"] == str(card.resolve()) and attrs["producer"] == "dstdata segment"
    assert attrs["model_sha256"] == file_sha256(card.parent / "m.onnx")
    report = d.layer_sidecar("seg/instance")["report"]
    eight = np.ones((3, 3), int)
    for i in range(len(d)):
        sem = d.read("seg/semantic", i)
        assert np.array_equal(sem, _expected_semantic(d, i)), i
        inst = d.read("seg/instance", i)
        # an independent labelling: scipy, 8-connectivity, per vehicle class
        ref = np.zeros_like(inst, dtype=np.int64)
        for t in (13, 14, 15, 16, 17, 18):
            lab, _ = ndimage.label(sem == t, structure=eight)
            ref[lab > 0] = lab[lab > 0] + ref.max()
        assert _same_partition(inst, ref), i
        ids = report["train_ids"][i]
        assert sorted(map(int, ids)) == list(range(1, int(inst.max()) + 1))
        for k, t in ids.items():
            assert (sem[inst == int(k)] == t).all()
    assert report["instances"] == sum(len(x) for x in report["train_ids"])
    assert validate_store(store.url, deep=True) == []
    # a rerun with the same card does nothing
    capsys.readouterr()
    assert main(["segment", store.url, "--domain", "d", "--model", str(card),
                 "--instances", "components"]) == 0
    assert "already hold this; unchanged" in capsys.readouterr().out


def test_from_labels_copies_the_exact_arrays(store: Store) -> None:
    d = store.domain("d")
    res = seg_run.segment_domain(d, from_labels=True)
    assert res.written == ("seg/semantic", "seg/instance")
    d = res.domain
    report = d.layer_sidecar("seg/instance")["report"]
    for i in range(len(d)):
        assert np.array_equal(d.read("seg/semantic", i), d.read("semantic", i))
        inst = d.read("instance", i)
        assert np.array_equal(d.read("seg/instance", i), inst)
        sem = d.read("semantic", i)
        for k, t in report["train_ids"][i].items():  # the most frequent trainId under each id
            counts = np.bincount(sem[inst == int(k)], minlength=256)
            assert t == int(np.argmax(counts))
    assert d.layer_info("seg/instance")["attrs"]["source"] == "labels"


def test_resume_after_interruption_gives_the_same_layers(store: Store, card: Path,
                                                         tmp_path: Path,
                                                         monkeypatch: pytest.MonkeyPatch) -> None:
    clean = _store(tmp_path / "clean")
    ref = seg_run.segment_domain(clean.domain("d"), model=card, instances="components").domain
    calls = {"n": 0}
    real = seg_run._Engine.compute

    def flaky(self: seg_run._Engine, rng: range) -> object:
        calls["n"] += 1
        if calls["n"] == 2:
            raise KeyboardInterrupt
        return real(self, rng)

    monkeypatch.setattr(seg_run._Engine, "compute", flaky)
    with pytest.raises(KeyboardInterrupt):
        seg_run.segment_domain(store.domain("d"), model=card, instances="components")
    assert open_store(store.url).domain("d").layers == ()  # nothing half-committed
    monkeypatch.setattr(seg_run._Engine, "compute", real)
    done = seg_run.segment_domain(open_store(store.url).domain("d"), model=card,
                                  instances="components").domain
    for name in ("seg/semantic", "seg/instance"):
        for i in range(len(done)):
            assert np.array_equal(done.read(name, i), ref.read(name, i))
    assert (done.layer_sidecar("seg/instance")["report"]
            == ref.layer_sidecar("seg/instance")["report"])
    assert incomplete_layers(open_store(store.url)) == []


def test_instance_model_through_the_store(store: Store, card: Path, tmp_path: Path) -> None:
    # a YOLO-seg model with one car box [2, 10)×[4, 12): every frame gets that instance
    nc, nm = 2, 32
    out0 = np.zeros((1, 4 + nc + nm, 1), np.float32)
    out0[0, :5, 0] = (6.0, 8.0, 8.0, 8.0, 0.9)
    out0[0, 4 + nc, 0] = 1.0
    protos = np.zeros((1, nm, 6, 12), np.float32)
    protos[0, 0] = 10.0
    model = constant_model(tmp_path / "y.onnx", "images", [1, 3, "H", "W"],
                           {"output0": out0, "output1": protos})
    icard = write_card(tmp_path / "y.json", model, kind="instance", family="yolo-seg",
                       names=["output0", "output1"], classes=["car", "truck"],
                       map={"car": 13}, name="images")
    d = seg_run.segment_domain(store.domain("d"), model=card, instance_model=icard).domain
    expected = np.zeros((24, 48), np.uint16)
    expected[4:12, 2:10] = 1
    for i in range(len(d)):
        assert np.array_equal(d.read("seg/instance", i), expected)
    report = d.layer_sidecar("seg/instance")["report"]
    assert report["train_ids"] == [{"1": 13}] * len(d) and report["instances"] == len(d)
    assert d.layer_info("seg/instance")["attrs"]["model_sha256"] == file_sha256(model)


def test_a_card_for_another_model_writes_nothing(store: Store, tmp_path: Path,
                                                 capsys: pytest.CaptureFixture[str]) -> None:
    model = conv_logits_model(tmp_path / "m4.onnx", np.eye(4, 3))
    other = write_card(tmp_path / "other.json", model, classes=CLASSES, map={"car": 13})
    rc = main(["segment", store.url, "--domain", "d", "--model", str(other)])
    err = capsys.readouterr().err
    assert rc == 1 and err.startswith("ModelCardError: ") and "/classes" in err
    assert str(other.resolve()) in err and "4 channels" in err
    s = open_store(store.url)
    assert s.domain("d").layers == () and incomplete_layers(s) == []


def test_bad_input_is_a_clear_error(store: Store, card: Path,
                                    capsys: pytest.CaptureFixture[str]) -> None:
    def run(*argv: str) -> tuple[int, str]:
        rc = main(["segment", store.url, *argv])
        return rc, capsys.readouterr().err

    rc, err = run("--domain", "bare", "--from-labels")
    assert rc == 2 and "has no semantic array to copy" in err
    rc, err = run("--domain", "nope", "--model", str(card))
    assert rc == 1 and err.startswith("DomainNotFoundError")
    rc, err = run("--domain", "d", "--model", str(card), "--device", "cuda")
    import onnxruntime as ort

    if "CUDAExecutionProvider" not in ort.get_available_providers():
        assert rc == 2 and "no CUDAExecutionProvider" in err
    rc, err = run("--domain", "d", "--model", str(card.parent / "missing.json"))
    assert rc == 1 and "ModelCardError" in err and "not found" in err
    # an instance card where a semantic one belongs
    icard = write_card(card.parent / "i.json", card.parent / "m.onnx", kind="instance",
                       family="yolo-seg", names=["a", "b"], classes=CLASSES, map={})
    rc, err = run("--domain", "d", "--model", str(icard))
    assert rc == 1 and "--model takes a semantic card" in err
    s = open_store(store.url)
    assert s.domain("d").layers == () and s.domain("bare").layers == ()
    assert incomplete_layers(s) == []
    # another card over committed layers needs --overwrite
    assert run("--domain", "d", "--model", str(card))[0] == 0
    alt = write_card(card.parent / "alt.json", card.parent / "m.onnx", classes=CLASSES,
                     map={"road": 0}, color="BGR")
    rc, err = run("--domain", "d", "--model", str(alt))
    assert rc == 1 and "StoreExistsError" in err and "--overwrite" in err
    assert run("--domain", "d", "--model", str(alt), "--overwrite")[0] == 0


@pytest.mark.slow
def test_workers_give_the_same_layers(store: Store, card: Path, tmp_path: Path) -> None:
    clean = _store(tmp_path / "clean")
    ref = seg_run.segment_domain(clean.domain("d"), model=card, instances="components").domain
    par = seg_run.segment_domain(store.domain("d"), model=card, instances="components",
                                 workers=2).domain
    for name in ("seg/semantic", "seg/instance"):
        for i in range(len(par)):
            assert np.array_equal(par.read(name, i), ref.read(name, i))
    assert (par.layer_sidecar("seg/instance")["report"]
            == ref.layer_sidecar("seg/instance")["report"])


def test_outside_valid_is_ignore_and_no_instance(tmp_path: Path, card: Path) -> None:
    s = create_store(tmp_path / "v")
    frames = []
    for f in make_frames(4, size=(48, 24)):
        valid = np.ones((24, 48), np.uint8)
        valid[:, :10] = 0
        frames.append(replace(f, extra={"valid": valid}))
    write_frames(s, "v", frames, spec=spec_for_frames(frames, shard_frames=4))
    d = seg_run.segment_domain(s.domain("v"), model=card, instances="components").domain
    for i in range(len(d)):
        sem, inst = d.read("seg/semantic", i), d.read("seg/instance", i)
        assert (sem[:, :10] == 255).all() and (inst[:, :10] == 0).all()
        assert np.array_equal(sem[:, 10:], _expected_semantic(d, i)[:, 10:])
        assert ((inst[:, 10:] > 0) == (sem[:, 10:] == 13)).all()
