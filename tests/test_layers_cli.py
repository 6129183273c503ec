"""``dstdata layers import|export|list|remove``, ``info`` and ``show --layer`` on small
in-memory domains."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from dstdata.cli import main
from dstdata.store import Domain, Store, create_store, open_store, spec_for_frames, write_frames
from dstdata.testing import make_frame
from dstdata.types import Intrinsics
from dstdata.validate import validate_store

SIZES = [(40, 20), (40, 20), (36, 18), (40, 20), (36, 18), (40, 20)]  # (W, H) per frame


@pytest.fixture
def mixed(tmp_path: Path) -> Store:
    """6 frames of two sizes on a 40×20 canvas (the smaller ones top-left), shards of 4."""
    frames = [
        make_frame(
            i, size=(w, h), intrinsics=Intrinsics(30.0, 30.0, (w - 1) / 2, (h - 1) / 2, w, h)
        )
        for i, (w, h) in enumerate(SIZES)
    ]
    s = create_store(tmp_path / "store")
    write_frames(s, "d", frames, spec=spec_for_frames(frames, shard_frames=4))
    return s


def _planes(seed: int = 0) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    # values exact in float16: multiples of 1/8 below 64
    return [(rng.integers(1, 512, (h, w)) / 8).astype(np.float32) for w, h in SIZES]


def _key(i: int) -> str:
    return f"{i:010d}"


def _run(*argv: str) -> int:
    return main(list(argv))


def _check_layer(d: Domain, name: str, planes: list[np.ndarray | None], dtype: str) -> None:
    w, h = d.canvas_size
    for i, p in enumerate(planes):
        got = d.read(name, i)
        assert got.dtype == np.dtype(dtype) and got.shape == (h, w)
        want = np.zeros((h, w), np.float64)
        if p is not None:
            want[: p.shape[0], : p.shape[1]] = p
        np.testing.assert_array_equal(got.astype(np.float64), want)


def test_npz_import_export_round_trip(
    mixed: Store, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    planes = _planes()
    src = tmp_path / "pred.npz"
    np.savez(src, **{_key(i): p for i, p in enumerate(planes)})
    assert (
        _run(
            "layers", "import", mixed.url, "--domain", "d", "--into", "pred/ext", "--from", str(src)
        )
        == 0
    )
    assert "6 frames, written" in capsys.readouterr().out
    d = open_store(mixed.url).domain("d")
    _check_layer(d, "pred/ext", list(planes), "float16")
    info = d.layer_info("pred/ext")["attrs"]
    assert info["producer"] == "dstdata layers import" and info["scale"] == 1.0
    assert d.layer_sidecar("pred/ext")["report"]["missing"] == []
    assert [str(f) for f in validate_store(mixed.url, deep=True) if f.severity == "error"] == []
    # export: keyed by frame_key, each cropped to the frame's real size
    out = tmp_path / "out" / "back.npz"
    assert (
        _run(
            "layers", "export", mixed.url, "--domain", "d", "--layer", "pred/ext", "--out", str(out)
        )
        == 0
    )
    with np.load(out) as z:
        assert sorted(z.files) == [_key(i) for i in range(6)]
        for i, p in enumerate(planes):
            assert z[_key(i)].dtype == np.float16 and z[_key(i)].shape == p.shape
            np.testing.assert_array_equal(z[_key(i)].astype(np.float32), p)
    # the same import again: nothing to do
    assert (
        _run(
            "layers", "import", mixed.url, "--domain", "d", "--into", "pred/ext", "--from", str(src)
        )
        == 0
    )
    assert "nothing to do" in capsys.readouterr().out
    # other content without --overwrite: refused, naming the layer and the flag
    np.savez(src, **{_key(i): p * 2 for i, p in enumerate(planes)})
    assert (
        _run(
            "layers", "import", mixed.url, "--domain", "d", "--into", "pred/ext", "--from", str(src)
        )
        == 1
    )
    err = capsys.readouterr().err
    assert err.startswith("StoreExistsError:") and "pred/ext" in err and "--overwrite" in err
    assert (
        _run(
            "layers",
            "import",
            mixed.url,
            "--domain",
            "d",
            "--into",
            "pred/ext",
            "--from",
            str(src),
            "--overwrite",
        )
        == 0
    )
    _check_layer(open_store(mixed.url).domain("d"), "pred/ext", [p * 2 for p in planes], "float16")


def test_npz_by_index_and_missing_frames_are_reported(
    mixed: Store, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    planes = _planes(1)
    src = tmp_path / "idx.npz"
    np.savez(src, **{str(i): planes[i] for i in (0, 2, 5)}, stray=planes[0])
    assert (
        _run("layers", "import", mixed.url, "--domain", "d", "--into", "pred/i", "--from", str(src))
        == 0
    )
    out = capsys.readouterr().out
    assert (
        "3 frame(s) missing from the input (left 0): fake/seq0/0000000001, "
        "fake/seq0/0000000003, fake/seq0/0000000004" in out
    )
    assert "1 input key(s) name no frame: stray" in out
    d = open_store(mixed.url).domain("d")
    _check_layer(d, "pred/i", [planes[0], None, planes[2], None, None, planes[5]], "float16")
    rep = d.layer_sidecar("pred/i")["report"]
    assert rep["missing_count"] == 3 and rep["unmatched_keys"] == ["stray"]


def test_npy_dir_and_16bit_png_dir_with_scale(mixed: Store, tmp_path: Path) -> None:
    planes = _planes(2)
    npy = tmp_path / "npy"
    npy.mkdir()
    for i, p in enumerate(planes):
        np.save(npy / f"{_key(i)}.npy", p)
    assert (
        _run(
            "layers", "import", mixed.url, "--domain", "d", "--into", "pred/npy", "--from", str(npy)
        )
        == 0
    )
    _check_layer(open_store(mixed.url).domain("d"), "pred/npy", list(planes), "float16")
    png = tmp_path / "png"
    png.mkdir()
    for i, p in enumerate(planes):  # KITTI style: uint16 = metres · 256
        assert cv2.imwrite(str(png / f"{_key(i)}.png"), (p * 256).astype(np.uint16))
    assert (
        _run(
            "layers",
            "import",
            mixed.url,
            "--domain",
            "d",
            "--into",
            "pred/png",
            "--from",
            str(png),
            "--scale",
            str(1 / 256),
        )
        == 0
    )
    _check_layer(open_store(mixed.url).domain("d"), "pred/png", list(planes), "float16")
    # masks from an 8-bit PNG folder: uint8 by default
    masks = tmp_path / "masks"
    masks.mkdir()
    m = [(p > 20).astype(np.uint8) for p in planes]
    for i, p in enumerate(m):
        cv2.imwrite(str(masks / f"{_key(i)}.png"), p)
    assert (
        _run(
            "layers",
            "import",
            mixed.url,
            "--domain",
            "d",
            "--into",
            "masks/m",
            "--from",
            str(masks),
        )
        == 0
    )
    _check_layer(open_store(mixed.url).domain("d"), "masks/m", list(m), "uint8")
    assert [str(f) for f in validate_store(mixed.url, deep=True) if f.severity == "error"] == []


def test_size_mismatch_is_an_error_naming_the_frame_unless_resized(
    mixed: Store, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    planes = _planes(3)
    planes[2] = np.ones((9, 18), np.float32) * 3  # half of the frame's 36x18
    src = tmp_path / "bad.npz"
    np.savez(src, **{_key(i): p for i, p in enumerate(planes)})
    argv = ["layers", "import", mixed.url, "--domain", "d", "--into", "pred/r", "--from", str(src)]
    assert _run(*argv) == 1
    err = capsys.readouterr().err
    assert (
        err.startswith("ShapeError:")
        and "fake/seq0/0000000002" in err
        and "18x9" in err
        and "36x18" in err
    )
    assert "pred/r" not in open_store(mixed.url).domain("d").layers  # nothing committed
    assert _run(*argv, "--resize", "nearest") == 0
    d = open_store(mixed.url).domain("d")
    np.testing.assert_array_equal(d.read("pred/r", 2)[:18, :36], np.full((18, 36), 3, np.float16))
    assert not d.read("pred/r", 2)[18:, :].any() and not d.read("pred/r", 2)[:, 36:].any()
    # labels: nearest only
    assert _run(*argv[:6], "masks/x", *argv[7:], "--resize", "bilinear") == 2
    assert "UsageError" in capsys.readouterr().err


def test_list_info_remove_and_show(
    mixed: Store, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    planes = _planes(4)
    src = tmp_path / "p.npz"
    np.savez(src, **{_key(i): p for i, p in enumerate(planes)})
    assert (
        _run("layers", "import", mixed.url, "--domain", "d", "--into", "pred/a", "--from", str(src))
        == 0
    )
    sem = tmp_path / "sem.npz"
    np.savez(sem, **{_key(i): np.full(p.shape, i % 19, np.uint8) for i, p in enumerate(planes)})
    assert (
        _run(
            "layers",
            "import",
            mixed.url,
            "--domain",
            "d",
            "--into",
            "seg/semantic",
            "--from",
            str(sem),
        )
        == 0
    )
    capsys.readouterr()
    assert _run("layers", "list", mixed.url, "--json") == 0
    rows = json.loads(capsys.readouterr().out)
    assert [(r["domain"], r["layer"], r["dtype"]) for r in rows] == [
        ("d", "pred/a", "float16"),
        ("d", "seg/semantic", "uint8"),
    ]
    assert _run("layers", "list", mixed.url, "--domain", "d") == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[1].split()[:4] == ["d", "pred/a", "float16", "6x20x40"]
    assert _run("info", mixed.url) == 0
    text = capsys.readouterr().out
    assert "layers:" in text and "pred/a  float16  dstdata layers import" in text
    assert _run("info", mixed.url, "--json") == 0
    (row,) = json.loads(capsys.readouterr().out)
    assert sorted(row["layers"]) == ["pred/a", "seg/semantic"] and row["layers"]["pred/a"][
        "shape"
    ] == [6, 20, 40]
    # show --layer: rgb + the layer; float colour-mapped, 0 (padding) transparent
    png = tmp_path / "show.png"
    assert (
        _run(
            "show",
            mixed.url,
            "--domain",
            "d",
            "--index",
            "2",
            "--layer",
            "pred/a",
            "--out",
            str(png),
        )
        == 0
    )
    assert "(rgb, pred/a)" in capsys.readouterr().out
    img = cv2.imread(str(png), cv2.IMREAD_UNCHANGED)
    assert img.shape == (22 + 22 + 20, 80, 4)
    cell = img[44:, 40:]  # the layer's panel: frame 2 is 36x18 on the 40x20 canvas
    assert (
        (cell[:18, :36, 3] == 255).all()
        and (cell[18:, :, 3] == 0).all()
        and (cell[:, 36:, 3] == 0).all()
    )
    assert (
        _run("show", mixed.url, "--domain", "d", "--layer", "seg/semantic", "--out", str(png)) == 0
    )
    assert _run("show", mixed.url, "--domain", "d", "--layer", "pred/nope", "--out", str(png)) == 2
    capsys.readouterr()
    assert _run("layers", "remove", mixed.url, "--domain", "d", "--layer", "pred/a") == 0
    assert open_store(mixed.url).domain("d").layers == ("seg/semantic",)
    assert _run("layers", "remove", mixed.url, "--domain", "d", "--layer", "pred/a") == 2
    assert _run("layers", "remove", mixed.url, "--domain", "d", "--layer", "bogus") == 2
    assert [str(f) for f in validate_store(mixed.url, deep=True) if f.severity == "error"] == []


def test_show_mask_layer_overlays_red_on_rgb(mixed: Store, tmp_path: Path) -> None:
    d = mixed.domain("d")
    w, h = d.canvas_size
    mask = np.zeros((len(d), h, w), np.uint8)
    mask[:, 2:5, 3:9] = 1
    from dstdata.store import write_layer
    from dstdata.view.preview import layer_panels

    d = write_layer(d, "masks/m", np.uint8, lambda r: mask[r.start : r.stop], attrs={})
    panels = layer_panels(d, 0, "masks/m")
    rgb, over = panels["rgb"], panels["masks/m"]
    np.testing.assert_array_equal(over[mask[0] == 0], rgb[mask[0] == 0])
    on = over[mask[0] == 1].astype(int)
    want = np.rint(0.45 * rgb[mask[0] == 1][:, :3] + 0.55 * np.array([255, 0, 0])).astype(int)
    np.testing.assert_array_equal(on[:, :3], want)
