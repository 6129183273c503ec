"""``dstdata masks`` on a synthetic vKITTI2 world whose motion is known.

The world's drive is written in the vKITTI2 layout and ingested (dense depth, exact
semantic/instance, ``motion`` from bbox.txt's isMoving).  ``pred/sup`` is the dense depth;
``pred/unsup`` is what self-supervision makes of it: an unknown global scale, 5 % pixel
noise, and every moving vehicle at its static-scene depth ``u / (u − v_z)`` times the true
one (``docs/motion-masks.md``), from the world's own lane speeds and the rig's ego speed.
``dstdata masks`` must then flag exactly the moving vehicles (per instance, every frame) and
mask exactly their pixels; and every bad input must stop before anything is written.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
import zarr

import dstdata.motion
from dstdata.cli import main
from dstdata.ingest import ingest
from dstdata.motion import MaskParams, apparent_depth_factor, motion_masks, static_scene_depth
from dstdata.sources import SourceOptions
from dstdata.sources.vkitti2 import VKitti2Source
from dstdata.store import Domain, Store, create_store, open_store
from dstdata.store.layers import write_layer
from dstdata.synth import SynthConfig, record
from dstdata.synth.recording import Recording
from dstdata.synth.world import World
from dstdata.synth.writers import vkitti2 as writer
from dstdata.validate import validate_store

SIZE = (320, 96)
N = 6
SEED = 5  # lane speeds 12.8 (with the ego), 13.37 and 13.42 m/s (oncoming); ego 8 m/s
NOISE = 0.05
SCALE = 0.04  # self-supervised depth is up to scale


@dataclasses.dataclass
class World_:
    store: Store
    rec: Recording
    factors: dict[int, float]  # store instance id (trackID + 1) → static-scene depth factor


def _track_to_world_id(root: Path) -> dict[int, int]:
    """``info.txt``: trackID → the world's instance id (model ``Synthetic<id>``)."""
    rows = (root / "Scene01" / "clone" / "info.txt").read_text().splitlines()[1:]
    return {int(r.split()[0]): int(r.split()[2][len("Synthetic"):]) for r in rows}


def _write(domain: Domain, name: str, planes: list[np.ndarray], **kw: Any) -> Domain:
    w, h = domain.canvas_size

    def compute(rng: range) -> np.ndarray:
        block = np.zeros((len(rng), h, w), planes[0].dtype)
        for j, i in enumerate(rng):
            block[j, : planes[i].shape[0], : planes[i].shape[1]] = planes[i]
        return block

    return write_layer(domain, name, planes[0].dtype, compute, attrs={"test": name}, **kw)


@pytest.fixture(scope="module")
def world(tmp_path_factory: pytest.TempPathFactory) -> World_:
    (rec,) = record("vkitti2", SynthConfig(frames=N, sequences=1, size=SIZE, seed=SEED))
    root = tmp_path_factory.mktemp("vk")
    writer.write([rec], root)
    store = create_store(tmp_path_factory.mktemp("vk_store") / "s")
    ingest(VKitti2Source(root, SourceOptions()), store, "vk", shard_frames=4)
    d = store.domain("vk")
    # the world's velocities (m/s along x = the camera's optical axis) and the ego speed
    vx = {b.instance: b.velocity[0] for b in World.generate(SEED * 1000).boxes if b.instance}
    ego = writer.rig().speed_mps
    factors = {t + 1: apparent_depth_factor(ego, vx[wid])
               for t, wid in _track_to_world_id(root).items() if vx[wid] != 0.0}
    assert factors and all(f == np.inf or f < 0.45 for f in factors.values())
    rng = np.random.default_rng(0)
    sup, unsup = [], []
    for i in range(len(d)):
        depth, inst = d.read("depth", i), d.read("instance", i)
        sup.append(depth.astype(np.float16))
        noisy = static_scene_depth(depth, inst, factors) * rng.uniform(1 - NOISE, 1 + NOISE,
                                                                        depth.shape)
        unsup.append((SCALE * noisy).astype(np.float16))
    d = _write(d, "pred/sup", sup)
    _write(d, "pred/unsup", unsup)
    return World_(store, rec, factors)


def _run(*argv: str) -> int:
    return main(list(argv))


def _masks(w: World_, *extra: str) -> int:
    return _run("masks", w.store.url, "--domain", "vk", "--unsup", "pred/unsup", "--sup",
                "pred/sup", "--min-vehicle-px", "1", *extra)


def _truth(w: World_, i: int) -> tuple[set[int], set[int], np.ndarray]:
    """Moving and static world instance ids visible in frame i, and the moving pixels."""
    fr = w.rec.frames[i]
    inst = fr.cameras["Camera_0"].instance
    seen = {int(v) for v in np.unique(inst) if v}
    moving = {v for v in seen if fr.moving[v]}
    return moving, seen - moving, np.isin(inst, sorted(moving))


def _world_ids(w: World_, d: Domain, i: int, store_ids: list[int]) -> set[int]:
    """Store instance ids → the world's, through the pixels they cover."""
    inst, world_inst = d.read("instance", i), w.rec.frames[i].cameras["Camera_0"].instance
    out = set()
    for s in store_ids:
        (wid,) = np.unique(world_inst[inst == s])
        out.add(int(wid))
    return out


def _precision_recall(w: World_, d: Domain, name: str) -> tuple[float, float, int, int]:
    """Per instance over all frames: precision, recall, moving and static sightings."""
    rep = d.layer_sidecar(name)["report"]
    tp = fp = fn = static = 0
    for i in range(len(d)):
        moving, still, _ = _truth(w, i)
        flagged = _world_ids(w, d, i, rep["flagged_ids"][i])
        tp += len(flagged & moving)
        fp += len(flagged - moving)
        fn += len(moving - flagged)
        static += len(still)
    return tp / max(tp + fp, 1), tp / max(tp + fn, 1), tp + fn, static


def test_flags_exactly_the_moving_vehicles(world: World_, capsys: pytest.CaptureFixture[str]
                                           ) -> None:
    assert _masks(world) == 0
    out = capsys.readouterr().out
    d = open_store(world.store.url).domain("vk")
    precision, recall, n_moving, n_static = _precision_recall(world, d, "masks/motion")
    assert (precision, recall) == (1.0, 1.0)
    assert n_moving >= 5 * N and n_static >= 5 * N  # both kinds in every frame
    for i in range(len(d)):
        _, _, pixels = _truth(world, i)
        mask = d.read("masks/motion", i)
        assert mask.dtype == np.uint8 and np.array_equal(mask, pixels.astype(np.uint8))
        assert np.array_equal(mask, d.read("motion", i))  # = the reader's isMoving
    assert [str(f) for f in validate_store(world.store.url, deep=True)
            if f.severity == "error"] == []
    rep = d.layer_sidecar("masks/motion")["report"]
    assert rep["no_road_count"] == 0 and rep["frames"] == N
    assert rep["flagged_per_frame"] == [len(_truth(world, i)[0]) for i in range(N)]
    assert f"{rep['flagged_total']} vehicle(s) masked in {N} frame(s), written" in out
    attrs = d.layer_info("masks/motion")["attrs"]
    assert attrs["inputs"] == {"unsup": "pred/unsup", "sup": "pred/sup", "semantic": "semantic",
                               "instance": "instance"}
    assert attrs["input_fingerprints"]["sup"] == d.layer_info("pred/sup")["sidecar_sha256"]
    assert {k: attrs[k] for k in ("C", "R", "criterion", "min_road_px", "min_vehicle_px",
                                  "dilate")} == {**MaskParams(min_vehicle_px=1).to_attrs()}
    # same inputs and parameters: nothing to do; other parameters: refused, then replaced
    assert _masks(world) == 0 and "unchanged" in capsys.readouterr().out
    assert _masks(world, "--dilate", "2") == 1
    assert "StoreExistsError" in capsys.readouterr().err
    assert np.array_equal(open_store(world.store.url).domain("vk").read("masks/motion", 0),
                          d.read("masks/motion", 0))
    assert _masks(world, "--dilate", "2", "--into", "masks/dilated") == 0
    grown = open_store(world.store.url).domain("vk").read("masks/dilated", 0)
    assert grown.sum() > d.read("masks/motion", 0).sum() and (grown >= d.read("motion", 0)).all()


def test_absdiff_as_printed_misses_near_vehicles(world: World_) -> None:
    """The printed formula (|Δ| > 1.5 road medians) is not scale-free in depth: 5 % noise on
    a static car hundreds of metres away exceeds it, a moving car seen at 37 % of its depth up
    close does not.  Why ``relative`` is the default."""
    d = motion_masks(open_store(world.store.url).domain("vk"), unsup="pred/unsup",
                     sup="pred/sup", params=MaskParams(criterion="absdiff", min_vehicle_px=1),
                     out="masks/absdiff").domain
    precision, recall, _, _ = _precision_recall(world, d, "masks/absdiff")
    print(f"absdiff: precision {precision:.3f} recall {recall:.3f}")
    assert precision < 1.0 and recall < 1.0  # 0.930 and 0.952 on this world


def _no_partial_layer(store: Store, name: str = "masks/motion2") -> None:
    s = open_store(store.url)
    assert name not in s.domain("vk").layers
    assert not s.location.exists("layer-staging", "vk", *name.split("/"))
    assert not s.location.exists("arrays.zarr", "vk", *name.split("/"))


def test_missing_layer_names_it_and_lists_the_layers(world: World_,
                                                     capsys: pytest.CaptureFixture[str]) -> None:
    assert _run("masks", world.store.url, "--domain", "vk", "--unsup", "pred/nope", "--sup",
                "pred/sup", "--into", "masks/motion2") == 2
    err = capsys.readouterr().err
    assert err.startswith("UsageError: domain 'vk' has no layer or array 'pred/nope' (--unsup)")
    assert "'pred/sup'" in err and "'pred/unsup'" in err and "Traceback" not in err
    assert _run("masks", world.store.url, "--domain", "vk", "--unsup", "pred/unsup", "--sup",
                "pred/sup", "--instance", "seg/instance", "--into", "masks/motion2") == 2
    assert "no layer or array 'seg/instance' (--instance)" in capsys.readouterr().err
    _no_partial_layer(world.store)


def test_layer_of_another_size_is_refused_before_writing(
    world: World_, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    d = open_store(world.store.url).domain("vk")
    planes = [d.read("depth", i).astype(np.float16) for i in range(len(d))]
    d = _write(d, "pred/half", planes)
    # the array behind the layer replaced by one of another size (edited outside dstdata)
    group = zarr.open_group(d.store.location.zarr_url(), mode="a")["vk/pred"]
    del group["half"]
    group.create_array("half", shape=(N, SIZE[1] // 2, SIZE[0] // 2), dtype="float16")
    assert _run("masks", world.store.url, "--domain", "vk", "--unsup", "pred/unsup", "--sup",
                "pred/half", "--into", "masks/motion2") == 1
    err = capsys.readouterr().err
    assert err.startswith("ShapeError: domain 'vk': 'pred/half' (--sup) has shape (6, 48, 160), "
                          "the domain is (6, 96, 320)")
    _no_partial_layer(world.store)
    open_store(world.store.url).domain("vk").remove_layer("pred/half")
    assert _run("masks", world.store.url, "--domain", "vk", "--unsup", "pred/unsup", "--sup",
                "pred/sup", "--semantic", "image", "--into", "masks/motion2") == 1
    assert "'image' (--semantic) has shape (6, 96, 320, 3)" in capsys.readouterr().err
    _no_partial_layer(world.store)
    assert _run("masks", world.store.url, "--domain", "vk", "--unsup", "pred/unsup", "--sup",
                "pred/sup", "--instance", "pred/sup", "--into", "masks/motion2") == 1
    assert "'pred/sup' (--instance) holds float16, expected integer labels" in (
        capsys.readouterr().err)
    _no_partial_layer(world.store)


def test_frames_without_road_are_reported(world: World_, capsys: pytest.CaptureFixture[str]
                                          ) -> None:
    d = open_store(world.store.url).domain("vk")
    sem = [d.read("semantic", i) for i in range(len(d))]
    for i in (1, 4):  # no road in frames 1 and 4: relabelled sidewalk
        sem[i] = np.where(sem[i] == 0, 1, sem[i]).astype(np.uint8)
    d = _write(d, "seg/semantic", sem)
    try:
        assert _masks(world, "--into", "masks/noroad") == 0  # seg/semantic is the default now
        out = capsys.readouterr().out
        d = open_store(world.store.url).domain("vk")
        rep = d.layer_sidecar("masks/noroad")["report"]
        names = [f"vkitti2/Scene01/clone/{i:05d}" for i in (1, 4)]
        assert rep["no_road"] == names and rep["no_road_count"] == 2
        assert f"2 frame(s) with fewer than 500 road pixels got no mask: {', '.join(names)}" in out
        assert d.layer_info("masks/noroad")["attrs"]["inputs"]["semantic"] == "seg/semantic"
        for i in range(N):
            want = 0 if i in (1, 4) else len(_truth(world, i)[0])
            assert rep["flagged_per_frame"][i] == want
            assert (d.read("masks/noroad", i).sum() == 0) == (i in (1, 4))
        # no road anywhere: a layer of zeros, every frame reported, no crash
        none = [np.where(s == 0, 1, s).astype(np.uint8) for s in sem]
        d = _write(d, "seg/semantic", none, overwrite=True)
        res = motion_masks(d, unsup="pred/unsup", sup="pred/sup", out="masks/none",
                           overwrite=True)
        assert res.report["no_road_count"] == N and res.report["flagged_total"] == 0
        assert all(res.domain.read("masks/none", i).sum() == 0 for i in range(N))
    finally:
        d = open_store(world.store.url).domain("vk")
        for name in ("seg/semantic", "masks/noroad", "masks/none"):
            if name in d.layers:
                d = d.remove_layer(name)


def test_interrupted_write_resumes_with_a_complete_report(
    world: World_, monkeypatch: pytest.MonkeyPatch
) -> None:
    d = open_store(world.store.url).domain("vk")
    real = dstdata.motion.motion_mask
    calls: list[int] = []

    def failing(*args: Any, **kw: Any) -> Any:
        calls.append(1)
        if len(calls) > 4:  # the first shard (frames 0-3) is written, then a crash
            raise KeyboardInterrupt
        return real(*args, **kw)

    monkeypatch.setattr(dstdata.motion, "motion_mask", failing)
    params = MaskParams(min_vehicle_px=1)
    with pytest.raises(KeyboardInterrupt):
        motion_masks(d, unsup="pred/unsup", sup="pred/sup", params=params, out="masks/resumed")
    assert "masks/resumed" not in open_store(world.store.url).domain("vk").layers
    monkeypatch.setattr(dstdata.motion, "motion_mask", real)
    res = motion_masks(open_store(world.store.url).domain("vk"), unsup="pred/unsup",
                       sup="pred/sup", params=params, out="masks/resumed")
    ref = motion_masks(res.domain, unsup="pred/unsup", sup="pred/sup", params=params,
                       out="masks/uninterrupted").report
    assert res.report == ref  # frames of the resumed shard are in the report too
    assert len(ref["flagged_ids"]) == N and ref["flagged_total"] > 0
    for i in range(N):
        assert np.array_equal(res.domain.read("masks/resumed", i), res.domain.read("motion", i))


def test_show_overlays_the_mask(world: World_, tmp_path: Path,
                                capsys: pytest.CaptureFixture[str]) -> None:
    if "masks/motion" not in open_store(world.store.url).domain("vk").layers:
        assert _masks(world) == 0
    out = tmp_path / "m.png"
    assert _run("show", world.store.url, "--domain", "vk", "--index", "2", "--layer",
                "masks/motion", "--out", str(out)) == 0
    assert "rgb, masks/motion" in capsys.readouterr().out
    img = cv2.imread(str(out), cv2.IMREAD_UNCHANGED)
    d = open_store(world.store.url).domain("vk")
    mask = d.read("masks/motion", 2).astype(bool)
    panel = img[44:, SIZE[0]:, :3][..., ::-1].astype(int)  # banner + label rows, right cell
    rgb = d.read("image", 2).astype(int)
    assert (panel[mask, 0] - rgb[mask, 0] >= 0).all() and (panel[~mask] == rgb[~mask]).all()



def test_symmetric_flags_exactly_the_moving_vehicles_too(world: World_) -> None:
    """``--criterion symmetric``: on this world (moving cars seen infinitely far or at 0.37 of
    their depth, static ones within 5 %) it flags the same vehicles as ``relative``."""
    assert _masks(world, "--criterion", "symmetric", "--into", "masks/symmetric") == 0
    d = open_store(world.store.url).domain("vk")
    assert _precision_recall(world, d, "masks/symmetric")[:2] == (1.0, 1.0)
    assert d.layer_info("masks/symmetric")["attrs"]["criterion"] == "symmetric"
