"""TripletDataset: item contents against hand-computed values, augmentation, processes."""

from __future__ import annotations

import colorsys
import dataclasses
import itertools
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from dstdata.errors import UsageError
from dstdata.store import Domain, Store, create_store, spec_for_frames, write_frames
from dstdata.testing import make_frame
from dstdata.types import Frame, Intrinsics
from dsttrain.data import (
    TripletDataset,
    color_jitter,
    intrinsics_pyramid,
    rerasterize_depth,
)

W, H = 32, 16
# an off-centre principal point, so that a flip changes cx
K0 = Intrinsics(30.0, 28.0, 10.0, 5.0, W, H)


def _frames(
    n: int = 10, *, per_seq: int = 5, splits: tuple[str, ...] = ("train",), same: bool = False
) -> list[Frame]:
    out = []
    for i in range(n):
        f = make_frame(i, sequence=f"seq{i // per_seq}", size=(W, H), intrinsics=K0,
                       split=splits[i % len(splits)])
        rng = np.random.default_rng(100 + i)
        motion = (rng.random((H, W)) < 0.2).astype(np.uint8)
        motion[:, : W // 4] = 1  # an asymmetric block, so a flip shows
        image = make_frame(0, size=(W, H)).image if same else f.image
        out.append(dataclasses.replace(f, motion=motion, image=image))
    return out


def _domain(store: Store, name: str, frames: list[Frame]) -> Domain:
    return write_frames(store, name, frames, spec=spec_for_frames(frames, shard_frames=4))


@pytest.fixture
def dom(store: Store) -> Domain:
    return _domain(store, "d", _frames())


def _raw(domain: Domain, ids: Any) -> torch.Tensor:
    rgb = np.stack([domain.read("image", int(j)) for j in ids])
    return torch.from_numpy(rgb).permute(0, 3, 1, 2).float() / 255


def _find(ds: TripletDataset, want: Any) -> int:
    """An item whose draw satisfies ``want`` (searching epochs; the dataset is left there)."""
    for e in range(50):
        ds.set_epoch(e)
        for i in range(len(ds)):
            if want(ds.augmentation(i)):
                return i
    raise AssertionError("no item with the wanted augmentation draw")


# -- contents ---------------------------------------------------------------------------


def test_item_without_augmentation_is_the_stored_triplet(dom: Domain) -> None:
    ds = TripletDataset(dom, augment=False, motion_layer="motion")
    assert list(ds.indices) == [1, 2, 3, 6, 7, 8]
    item = ds[0]
    assert item["index"] == 1 and item["domain"] == "d"
    assert item["image"].shape == (3, 3, H, W) and item["image"].dtype == torch.float32
    torch.testing.assert_close(item["image"], _raw(dom, [0, 1, 2]), rtol=0, atol=0)
    np.testing.assert_array_equal(item["depth"][0].numpy(), dom.read("depth", 1))
    np.testing.assert_array_equal(item["motion"][0].numpy(), dom.read("motion", 1))
    assert item["valid"].shape == (3, 1, H, W) and bool((item["valid"] == 1).all())
    k = item["K"][0].numpy()
    np.testing.assert_allclose(k[:3, :3], [[30, 0, 10], [0, 28, 5], [0, 0, 1]], rtol=1e-6)
    # frames apart (offsets −2, 0, +2) come in offsets order too
    apart = TripletDataset(dom, augment=False, offsets=(2, 0, -2), motion_layer="motion")
    assert apart.frame_ids.tolist()[0] == [4, 2, 0]
    torch.testing.assert_close(apart[0]["image"], _raw(dom, [4, 2, 0]), rtol=0, atol=0)
    np.testing.assert_array_equal(apart[0]["motion"][0].numpy(), dom.read("motion", 2))


def test_K_is_rescaled_per_half_pixel_convention_at_each_scale(dom: Domain) -> None:
    ds = TripletDataset(dom, augment=False, size=(8, 16))
    item = ds[0]
    # canvas 32×16 → 16×8: s = 0.5: f' = 0.5 f, c' = 0.5 (c + 0.5) − 0.5
    expect = {  # scale: (fx, fy, cx, cy), hand-computed
        0: (15.0, 14.0, 4.75, 2.25),
        1: (7.5, 7.0, 2.125, 0.875),  # s = 0.25 of the canvas
        2: (3.75, 3.5, 0.8125, 0.1875),
        3: (1.875, 1.75, 0.15625, -0.15625),
    }
    for s, (fx, fy, cx, cy) in expect.items():
        k = item["K"][s].numpy()
        np.testing.assert_allclose([k[0, 0], k[1, 1], k[0, 2], k[1, 2]], [fx, fy, cx, cy],
                                   rtol=1e-6)
        np.testing.assert_allclose(k[2:], np.eye(4)[2:])
        np.testing.assert_allclose(item["inv_K"][s].numpy() @ k, np.eye(4), atol=1e-6)
    assert item["image"].shape == (3, 3, 8, 16)
    assert item["valid"].shape == (3, 1, 8, 16) and item["depth"].shape == (1, 8, 16)


def test_intrinsics_pyramid_inverse() -> None:
    k, inv = intrinsics_pyramid(100.0, 90.0, 31.5, 15.5)
    assert k.shape == inv.shape == (4, 4, 4)
    np.testing.assert_allclose(k[3, 0, 2].item(), (31.5 + 0.5) / 8 - 0.5)
    np.testing.assert_allclose((inv @ k).numpy(), np.broadcast_to(np.eye(4), (4, 4, 4)),
                               atol=1e-6)


def test_flip_maps_cx_and_flips_every_plane(store: Store) -> None:
    frames = _frames()
    frames[2] = dataclasses.replace(  # a frame smaller than the canvas: padding on the right
        make_frame(2, size=(W - 8, H - 4), intrinsics=Intrinsics(30, 28, 10, 5, W - 8, H - 4)),
        motion=np.ones((H - 4, W - 8), np.uint8),
    )
    dom = _domain(store, "p", frames)
    ds = TripletDataset(dom, augment=True, motion_layer="motion", seed=3)
    i = _find(ds, lambda a: a.flip and a.jitter is None)
    item = ds[i]
    ids = ds.frame_ids[i]
    raw = _raw(dom, ids)
    u = np.arange(W)
    # output pixel u holds input pixel W − 1 − u
    torch.testing.assert_close(item["image"][..., u], raw[..., W - 1 - u], rtol=0, atol=0)
    t = int(ids[1])
    np.testing.assert_array_equal(item["depth"][0].numpy(), dom.read("depth", t)[:, ::-1])
    np.testing.assert_array_equal(item["motion"][0].numpy(), dom.read("motion", t)[:, ::-1])
    k = item["K"][0].numpy()
    assert k[0, 2] == pytest.approx(W - 1 - 10.0) and k[1, 2] == pytest.approx(5.0)
    assert item["K"][1, 0, 2].item() == pytest.approx(W / 2 - 1 - ((10.0 + 0.5) / 2 - 0.5))
    # valid of each frame: the padding frame (index 2) is real on [0:12, 0:24] → flipped
    for f, j in enumerate(ids):
        v = item["valid"][f, 0].numpy()
        if j == 2:
            assert v[:12, W - 24 :].all() and v[12:].sum() == 0 and v[:, : W - 24].sum() == 0
        else:
            assert v.all()


def test_padding_is_not_valid(store: Store) -> None:
    frames = _frames()
    frames[1] = make_frame(1, size=(20, 10), intrinsics=Intrinsics(20, 20, 9.5, 4.5, 20, 10))
    dom = _domain(store, "pad", frames)
    ds = TripletDataset(dom, augment=False)
    valid = ds[0]["valid"]  # frames 0, 1, 2 — frame 1 is 20×10 on a 32×16 canvas
    assert valid[1, 0, :10, :20].all() and valid[1].sum() == 200
    assert valid[0].all() and valid[2].all()
    k = ds[0]["K"][0]  # the target's own intrinsics, not the canvas's
    assert (k[0, 0].item(), k[0, 2].item()) == (20.0, 9.5)


def test_valid_array_of_a_derived_domain_is_used(store: Store) -> None:
    frames = _frames()
    for i, f in enumerate(frames):
        v = np.ones((H, W), np.uint8)
        v[:, : i + 1] = 0
        frames[i] = dataclasses.replace(f, extra={"valid": v})
    dom = _domain(store, "der", frames)
    item = TripletDataset(dom, augment=False)[1]  # frames 1, 2, 3
    for slot, j in enumerate((1, 2, 3)):
        np.testing.assert_array_equal(item["valid"][slot, 0].numpy(), dom.read("valid", j))


def test_resized_sparse_depth_is_rerasterised_not_interpolated(dom: Domain) -> None:
    ds = TripletDataset(dom, augment=False, size=(8, 16))
    d = ds[0]["depth"][0].numpy()
    src = dom.read("depth", 1)
    np.testing.assert_array_equal(d, rerasterize_depth(src, 8, 16))
    assert set(d[d > 0].tolist()) <= set(src[src > 0].tolist())


def test_rerasterize_depth_by_hand() -> None:
    d = np.zeros((4, 4), np.float32)
    d[0, 0], d[0, 1], d[1, 1] = 5.0, 3.0, 4.0  # all land in output pixel (0, 0): 3 wins
    d[3, 2] = 7.0  # centre (2, 3) → (0.75, 1.25) → pixel (col 1, row 1)
    out = rerasterize_depth(d, 2, 2)
    np.testing.assert_array_equal(out, [[3.0, 0.0], [0.0, 7.0]])
    up = rerasterize_depth(d, 8, 8)  # upsampling: (u, v) → (2u + 0.5, 2v + 0.5) → (2u+1, 2v+1)
    assert up[7, 5] == 7.0 and up[1, 1] == 5.0 and np.count_nonzero(up) == 4


@settings(max_examples=30, deadline=None)
@given(
    st.integers(2, 12), st.integers(2, 12), st.integers(1, 16), st.integers(1, 16),
    st.integers(0, 2**31 - 1),
)
def test_rerasterize_depth_never_invents_values(h: int, w: int, h2: int, w2: int,
                                                seed: int) -> None:
    rng = np.random.default_rng(seed)
    d = np.where(rng.random((h, w)) < 0.4, rng.uniform(1, 80, (h, w)), 0).astype(np.float32)
    out = rerasterize_depth(d, h2, w2)
    assert out.shape == (h2, w2)
    assert set(out[out > 0].tolist()) <= set(d[d > 0].tolist())
    assert np.count_nonzero(out) <= np.count_nonzero(d)
    if h2 >= h and w2 >= w:  # upsampling keeps every point
        assert np.count_nonzero(out) == np.count_nonzero(d)


# -- colour jitter ------------------------------------------------------------------------


def test_one_jitter_draw_for_the_whole_triplet(store: Store) -> None:
    dom = _domain(store, "same", _frames(same=True))
    ds = TripletDataset(dom, seed=5)
    i = _find(ds, lambda a: a.jitter is not None and not a.flip)
    img = ds[i]["image"]
    raw = _raw(dom, ds.frame_ids[i])
    assert not torch.allclose(img[1], raw[1], atol=1e-3)  # it was jittered
    torch.testing.assert_close(img[0], img[1], rtol=0, atol=0)
    torch.testing.assert_close(img[2], img[1], rtol=0, atol=0)


def test_jitter_recomputed_from_the_draw(dom: Domain) -> None:
    ds = TripletDataset(dom, seed=2)
    i = _find(ds, lambda a: a.jitter is not None and a.flip)
    aug = ds.augmentation(i)
    assert aug.jitter is not None
    raw = _raw(dom, ds.frame_ids[i]).flip(-1).permute(0, 2, 3, 1).numpy()  # (F, H, W, 3)
    expect = color_jitter(raw, *aug.jitter).transpose(0, 3, 1, 2)
    np.testing.assert_allclose(ds[i]["image"].numpy(), expect, rtol=0, atol=1e-6)


def test_draws_follow_monodepth2_ranges_and_probabilities(dom: Domain) -> None:
    ds = TripletDataset(dom)
    draws = [ds.augmentation(i, epoch=e) for e in range(300) for i in range(len(ds))]
    flips = np.mean([a.flip for a in draws])
    jit = [a.jitter for a in draws if a.jitter is not None]
    assert 0.45 < flips < 0.55 and 0.45 < len(jit) / len(draws) < 0.55
    b, c, s, h = (np.array([j[k] for j in jit]) for k in range(1, 5))
    for x in (b, c, s):
        assert x.min() >= 0.8 and x.max() <= 1.2 and x.max() - x.min() > 0.38
    assert h.min() >= -0.1 and h.max() <= 0.1 and h.max() - h.min() > 0.19
    assert {j[0] for j in jit} == set(itertools.permutations(range(4)))


def _np_jitter(img: np.ndarray, op: int, f: float) -> np.ndarray:
    """Independent numpy/colorsys version of one torchvision ColorJitter operation."""
    grey = 0.2989 * img[0] + 0.587 * img[1] + 0.114 * img[2]
    if op == 0:
        return np.clip(f * img, 0, 1)
    if op == 1:
        return np.clip(f * img + (1 - f) * grey.mean(), 0, 1)
    if op == 2:
        return np.clip(f * img + (1 - f) * grey[None], 0, 1)
    out = np.empty_like(img)
    for y in range(img.shape[1]):
        for x in range(img.shape[2]):
            hh, ss, vv = colorsys.rgb_to_hsv(*img[:, y, x])
            out[:, y, x] = colorsys.hsv_to_rgb((hh + f) % 1.0, ss, vv)
    return out


@settings(max_examples=25, deadline=None)
@given(st.permutations(range(4)), st.floats(0.8, 1.2), st.floats(0.8, 1.2),
       st.floats(0.8, 1.2), st.floats(-0.1, 0.1), st.integers(0, 2**31 - 1))
def test_color_jitter_matches_an_independent_implementation(
    order: list[int], b: float, c: float, s: float, h: float, seed: int
) -> None:
    rng = np.random.default_rng(seed)
    img = rng.random((3, 5, 6)).astype(np.float32).astype(np.float64)
    img[:, 0, 0] = 0.5  # a grey pixel (hue undefined)
    img[:, 0, 1] = [1.0, 0.2, 0.2]  # max at r
    img[:, 0, 2] = [0.1, 0.9, 0.3]  # max at g
    img[:, 0, 3] = [0.2, 0.3, 0.8]  # max at b
    expect = img.copy()
    for op in order:
        expect = _np_jitter(expect, op, (b, c, s, h)[op])
    two = np.stack([img, img[:, ::-1]]).transpose(0, 2, 3, 1)  # (2, H, W, 3): two images
    got = color_jitter(two, order, b, c, s, h)
    assert got.dtype == np.float32
    np.testing.assert_allclose(got[0].transpose(2, 0, 1), expect, atol=2e-5)
    second = two[1].transpose(2, 0, 1)
    for op in order:
        second = _np_jitter(second, op, (b, c, s, h)[op])
    np.testing.assert_allclose(got[1].transpose(2, 0, 1), second, atol=2e-5)


@pytest.mark.parametrize("hue", [-0.1, -0.03, 0.04, 0.1])
def test_hue_on_a_full_size_image_matches_an_independent_implementation(hue: float) -> None:
    """Large enough for OpenCV's vectorised HSV path (a few pixels take its scalar path,
    which wraps negative hues by itself, so the small-image test above cannot see it)."""
    rng = np.random.default_rng(7)
    img = rng.random((3, 24, 64)).astype(np.float32).astype(np.float64)
    img[:, :4] = [[[1.0]], [[0.1]], [[0.05]]]  # red rows: H near 0, wraps for hue < 0
    got = color_jitter(img.transpose(1, 2, 0)[None], (3, 0, 1, 2), 1.0, 1.0, 1.0, hue)[0]
    np.testing.assert_allclose(got.transpose(2, 0, 1), _np_jitter(img, 3, hue), atol=2e-5)


# -- selection --------------------------------------------------------------------------


def test_exclusions_are_counted_by_reason(dom: Domain) -> None:
    ds = TripletDataset(dom)
    assert ds.excluded == 4
    assert ds.excluded_by_reason == {"no_prev": 2, "no_next": 2, "split": 0}
    wide = TripletDataset(dom, offsets=(-2, 0, 1))  # per 5-frame sequence: targets 2, 3
    assert list(wide.indices) == [2, 3, 7, 8]
    assert wide.excluded_by_reason == {"no_prev": 4, "no_next": 2, "split": 0}
    assert wide.frame_ids.tolist()[0] == [0, 2, 3]


def test_split_filter_keeps_targets_of_that_split(store: Store) -> None:
    dom = _domain(store, "sp", _frames(splits=("train", "val")))
    ds = TripletDataset(dom, split="val")
    assert list(ds.indices) == [1, 3, 7]  # odd indices are val; 5 and 9 lack a neighbour
    assert ds.excluded_by_reason == {"no_prev": 1, "no_next": 1, "split": 5}
    assert ds.frame_ids.tolist()[0] == [0, 1, 2]  # neighbours may be of any split


def test_bad_arguments_are_usage_errors(dom: Domain) -> None:
    with pytest.raises(UsageError, match="including 0"):
        TripletDataset(dom, offsets=(-1, 1))
    with pytest.raises(UsageError, match="no array or layer 'masks/nope'"):
        TripletDataset(dom, motion_layer="masks/nope")
    with pytest.raises(UsageError, match="split 'test'"):
        TripletDataset(dom, split="test")
    with pytest.raises(IndexError):
        TripletDataset(dom)[6]


# -- determinism and processes -----------------------------------------------------------


def test_seeded_per_seed_epoch_index(dom: Domain) -> None:
    a, b = TripletDataset(dom, seed=7), TripletDataset((dom.store.url, "d"), seed=7)
    a.set_epoch(3)
    b.set_epoch(3)
    torch.testing.assert_close(a[2]["image"], b[2]["image"], rtol=0, atol=0)
    epochs = [a.augmentation(2, epoch=e) for e in range(8)]
    assert len(set(epochs)) > 1  # a new draw each epoch
    assert a.augmentation(2) == a.augmentation(2, epoch=3)
    assert TripletDataset(dom, seed=8).augmentation(2, epoch=3) != a.augmentation(2)


def _loader_items(ds: TripletDataset, ctx: str | None, workers: int,
                  persistent: bool) -> list[dict[str, Any]]:
    loader = torch.utils.data.DataLoader(
        ds, batch_size=2, shuffle=False, num_workers=workers, multiprocessing_context=ctx,
        persistent_workers=persistent,
    )
    out = []
    for e in (0, 1):
        ds.set_epoch(e)
        out.extend(list(loader))
    return out


@pytest.mark.parametrize("ctx", [
    "fork",
    # these two start fresh interpreters that import torch: seconds each on a quiet machine
    pytest.param("forkserver", marks=pytest.mark.slow),
    pytest.param("spawn", marks=pytest.mark.slow),
])
def test_workers_and_start_methods_give_the_same_samples(tmp_path: Path, ctx: str) -> None:
    store = create_store(tmp_path / "s")
    dom = _domain(store, "d", _frames(8, per_seq=4))
    ds = TripletDataset((store.url, "d"), motion_layer="motion", seed=11, size=(8, 16))
    ref = _loader_items(ds, None, 0, False)
    got = _loader_items(ds, ctx, 2, persistent=True)
    assert len(ref) == len(got) == 4
    for r, g in zip(ref, got, strict=True):
        assert r.keys() == g.keys()
        for k in r:
            if isinstance(r[k], torch.Tensor):
                torch.testing.assert_close(r[k], g[k], rtol=0, atol=0)
            else:
                assert r[k] == g[k]
    assert not torch.equal(ref[0]["image"], ref[2]["image"])  # epoch 1 drew anew
    assert len(dom) == 8


def test_non_persistent_fork_workers(dom: Domain) -> None:
    ds = TripletDataset(dom, seed=1)
    ref = _loader_items(ds, None, 0, False)
    got = _loader_items(ds, "fork", 2, persistent=False)
    for r, g in zip(ref, got, strict=True):
        torch.testing.assert_close(r["image"], g["image"], rtol=0, atol=0)


def test_damaged_store_is_reported_not_streamed_as_zeros(dom: Domain) -> None:
    from dstdata.errors import CorruptStoreError
    from dstdata.store.reading import shard_file

    path = Path(dom.store.url) / shard_file(dom, "image", 1)
    path.unlink()  # frames 0..3 of the image now read as fill values
    with pytest.raises(CorruptStoreError, match="image"):
        TripletDataset(dom, augment=False)[0]
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(b"not a shard")
    with pytest.raises(CorruptStoreError, match="image"):
        TripletDataset(dom, augment=False)[0]
