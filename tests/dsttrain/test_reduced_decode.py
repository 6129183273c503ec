"""Reduced-size JPEG decoding in ``TripletDataset`` (issue 19, item 2): a ``source`` JPEG
domain trained at ≤ half its canvas decodes at the largest DCT scale still at least the
training size, then resizes; the K pyramid is exactly the full-decode one and the pixels
land where the full decode puts them."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import torch

from dstdata import imagefile
from dstdata.store import Domain, create_store, spec_for_frames, write_frames
from dstdata.testing import as_jpeg, make_frames
from dsttrain.data import TripletDataset

W, H = 128, 64


def _frames() -> list:
    """Smooth frames with a bright block whose position moves with the frame index."""
    y, x = np.mgrid[0:H, 0:W].astype(np.float32)
    out = []
    for i, f in enumerate(make_frames(6, size=(W, H))):
        img = np.stack([90 + 40 * np.sin(x / 9.0), 100 + 30 * np.cos(y / 7.0),
                        60 + 0 * x], axis=-1)
        img[20:36, 40 + 4 * i : 64 + 4 * i] = (240, 235, 230)
        out.append(as_jpeg(dataclasses.replace(f, image=img.astype(np.uint8)), quality=95))
    return out


@pytest.fixture(scope="module")
def domains(tmp_path_factory: pytest.TempPathFactory) -> tuple[Domain, Domain]:
    """(source JPEG domain, lossless domain of the same decoded pixels), both named ``d``
    (the augmentation draw depends on the name)."""
    root: Path = tmp_path_factory.mktemp("reduced")
    frames = _frames()
    src = write_frames(create_store(root / "jpg"), "d", frames,
                       spec=spec_for_frames(frames, shard_frames=3, codecs={"image": "source"}))
    px = write_frames(create_store(root / "px"), "d", frames,
                      spec=spec_for_frames(frames, shard_frames=3))
    return src, px


def _centroid(img: torch.Tensor) -> tuple[float, float]:
    """(x, y) centroid of the bright block (pixels brighter than 0.85 in every channel)."""
    m = (img > 0.85).all(dim=0).float()
    ys, xs = torch.nonzero(m, as_tuple=True)
    wsum = m[ys, xs]
    return float((xs * wsum).sum() / wsum.sum()), float((ys * wsum).sum() / wsum.sum())


@pytest.mark.parametrize(("size", "scale"), [((16, 32), 4), ((32, 64), 2), ((8, 16), 8),
                                             ((24, 48), 2)])
def test_reduced_decode_scale_k_and_geometry(domains: tuple[Domain, Domain], size: tuple[int, int],
                                             scale: int, monkeypatch: pytest.MonkeyPatch) -> None:
    src, px = domains
    scales: list[int] = []
    real = imagefile.decode

    def spy(data: bytes, *, scale: int = 1) -> np.ndarray:
        scales.append(scale)
        return real(data, scale=scale)

    monkeypatch.setattr(imagefile, "decode", spy)
    reduced = TripletDataset(src, size=size, augment=False)
    full = TripletDataset(px, size=size, augment=False)
    for i in range(len(reduced)):
        a, b = reduced[i], full[i]
        assert torch.equal(a["K"], b["K"]) and torch.equal(a["inv_K"], b["inv_K"])
        assert a["image"].shape == b["image"].shape == (3, 3, *size)
        assert torch.equal(a["valid"], b["valid"])
        diff = (a["image"] - b["image"]).abs()
        assert float(diff.mean()) < 0.02, float(diff.mean())
        for f in range(3):  # the block sits where the full decode puts it
            (xa, ya), (xb, yb) = _centroid(a["image"][f]), _centroid(b["image"][f])
            assert abs(xa - xb) < 0.15 and abs(ya - yb) < 0.15, (f, xa, xb, ya, yb)
    assert set(scales) == {scale}  # every JPEG decoded at 1/scale, nothing at full size


def test_full_size_when_not_at_most_half(domains: tuple[Domain, Domain],
                                         monkeypatch: pytest.MonkeyPatch) -> None:
    src, px = domains
    scales: list[int] = []
    real = imagefile.decode
    monkeypatch.setattr(imagefile, "decode",
                        lambda data, *, scale=1: scales.append(scale) or real(data, scale=scale))
    a, b = TripletDataset(src, size=(40, 80), augment=False), TripletDataset(px, size=(40, 80),
                                                                             augment=False)
    torch.testing.assert_close(a[1]["image"], b[1]["image"], rtol=0, atol=0)
    c, d = TripletDataset(src, augment=True, seed=3), TripletDataset(px, augment=True, seed=3)
    for i in range(len(c)):  # at the canvas size the two codecs give identical samples
        for key in ("image", "K", "valid", "depth"):
            assert torch.equal(c[i][key], d[i][key]), key
    assert set(scales) == {1}
