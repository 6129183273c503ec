"""Derived domains through the store: canvas from a target, validate, resume, CLI."""

from pathlib import Path

import numpy as np
import pytest

from dstdata.adjust import adjust_domain, canvas_from_domain
from dstdata.cli import main
from dstdata.errors import StoreExistsError
from dstdata.fov import adjust_frame
from dstdata.store import Store, open_store, spec_for_frames, write_frames
from dstdata.testing import make_frame
from dstdata.types import Intrinsics
from dstdata.validate import validate_store

WIDE = Intrinsics(40.0, 40.0, 31.5, 15.5, 64, 32)  # source: wide FOV
NARROW = Intrinsics(90.0, 88.0, 40.2, 22.9, 80, 48)  # target: narrow FOV, off-centre


@pytest.fixture
def two_domains(store: Store) -> Store:
    src = [make_frame(i, size=(64, 32), intrinsics=WIDE, sequence=f"s{i // 4}", semantic=True,
                      split="train" if i < 6 else "val") for i in range(8)]
    tgt = [make_frame(i, size=(80, 48), intrinsics=NARROW) for i in range(3)]
    write_frames(store, "src", src, spec=spec_for_frames(src, shard_frames=3))
    write_frames(store, "tgt", tgt)
    return store


def test_canvas_is_the_target_median_k_scaled(two_domains: Store) -> None:
    k = canvas_from_domain(two_domains.domain("tgt"), 160, 96)
    assert (k.fx, k.fy, k.width, k.height) == (180.0, 176.0, 160, 96)
    assert k.cx == pytest.approx(2 * (40.2 + 0.5) - 0.5)


def test_adjusted_domain_holds_each_frame_warped(two_domains: Store) -> None:
    canvas = canvas_from_domain(two_domains.domain("tgt"), 80, 48)
    res = adjust_domain(two_domains, "src", "src_on_tgt", canvas, target="tgt", workers=2)
    assert (res.frames, res.written) == (8, 3)
    d = two_domains.domain("src_on_tgt")
    assert d.attrs["canvas_K"] == {"fx": 90.0, "fy": 88.0, "cx": 40.2, "cy": 22.9}
    assert d.attrs["kind"] == "derived" and d.attrs["source_domain"] == "src"
    src = two_domains.domain("src")
    for i in (0, 5):
        expected = adjust_frame(src.read_frame(i), canvas)
        np.testing.assert_array_equal(d.read("image", i), expected.frame.image)
        np.testing.assert_array_equal(d.read("depth", i), expected.frame.depth)
        np.testing.assert_array_equal(d.read("valid", i), expected.valid)
        row = d.row(i)
        assert row["source_frame"] == i and row["source_domain"] == "src"
        np.testing.assert_allclose(row["affine"], expected.affine.ravel())
        assert d.intrinsics(i) == canvas
    assert validate_store(two_domains.url, deep=True) == []
    # prev/next stay within the source sequences
    assert d.frames.column("prev").to_pylist() == [-1, 0, 1, 2, -1, 4, 5, 6]


def test_split_selection_idempotence_and_overwrite(two_domains: Store) -> None:
    canvas = canvas_from_domain(two_domains.domain("tgt"), 80, 48)
    res = adjust_domain(two_domains, "src", "val", canvas, split="val")
    assert res.frames == 2
    assert two_domains.domain("val").frames.column("source_frame").to_pylist() == [6, 7]
    assert adjust_domain(two_domains, "src", "val", canvas, split="val").unchanged
    with pytest.raises(StoreExistsError, match="exists with other content"):
        adjust_domain(two_domains, "src", "val", canvas, split="train")


def test_naive_methods_record_their_own_k(two_domains: Store) -> None:
    canvas = canvas_from_domain(two_domains.domain("tgt"), 80, 48)
    adjust_domain(two_domains, "src", "naive", canvas, method="naive-crop")
    # the naive methods do not claim the canvas K, so validate does not demand it
    assert validate_store(two_domains.url) == []
    assert two_domains.domain("naive").intrinsics(0).fx == WIDE.fx


def test_cli_adjust_and_show(two_domains: Store, tmp_path: Path,
                             capsys: pytest.CaptureFixture[str]) -> None:
    url = two_domains.url
    assert main(["adjust", url, "--source", "src", "--target", "tgt", "--size", "80x48",
                 "--into", "a"]) == 0
    assert "8 frames on canvas 80x48" in capsys.readouterr().out
    assert main(["adjust", url, "--source", "src", "--size", "80x48", "--into", "b",
                 "--fx", "50", "--fy", "50", "--cx", "39.5", "--cy", "23.5"]) == 0
    assert main(["adjust", url, "--source", "src", "--size", "80x48", "--into", "c"]) == 2
    assert "needs --target" in capsys.readouterr().err
    # the old H×W spelling is the other orientation than the target's: refused, not flipped
    assert main(["adjust", url, "--source", "src", "--target", "tgt", "--size", "48x80",
                 "--into", "d"]) == 2
    assert "did you mean 80x48?" in capsys.readouterr().err and "d" not in open_store(
        url).domains
    assert main(["adjust", url, "--source", "src", "--target", "tgt", "--size", "48x80",
                 "--into", "d", "--force-aspect"]) == 0
    assert open_store(url).domain("d").canvas_size == (48, 80)
    # an explicit camera has no target to compare with: its principal point gives it away
    explicit = ["--fx", "50", "--fy", "50", "--cx", "39.5", "--cy", "23.5"]
    assert main(["adjust", url, "--source", "src", "--size", "48x80", "--into", "e",
                 *explicit]) == 2
    assert "did you mean 80x48?" in capsys.readouterr().err
    assert main(["adjust", url, "--source", "src", "--size", "640x192", "--into", "e",
                 "--fx", "500", "--fy", "500", "--cx", "319.5", "--cy", "40"]) == 0  # a crop
    png = tmp_path / "p.png"
    assert main(["show", url, "--domain", "a", "--index", "2", "--out", str(png)]) == 0
    import cv2

    img = cv2.imread(str(png), cv2.IMREAD_UNCHANGED)
    assert img.shape[2] == 4  # RGBA: invalid depth is transparent
    assert img.shape[1] == 2 * 80
    assert (img[..., 3] == 0).any()


def test_an_interrupted_adjust_resumes_from_its_shards(two_domains: Store) -> None:
    from dstdata.adjust import _spec, _write_shard

    canvas = canvas_from_domain(two_domains.domain("tgt"), 80, 48)
    src = two_domains.domain("src")
    spec = _spec(src, list(range(8)), canvas, "fov", "tgt")
    writer = two_domains.domain_writer("r", spec)
    # what a killed run left behind: shard 1 written, nothing committed
    _write_shard((two_domains.url, "src", "r", spec, 1, [3, 4, 5], canvas, "fov"))
    assert writer.pending_shards() == [0, 2]
    res = adjust_domain(two_domains, "src", "r", canvas, target="tgt")
    assert res.written == 2
    fresh = adjust_domain(two_domains, "src", "fresh", canvas, target="tgt")
    assert fresh.written == 3
    assert two_domains.domain("r").frames.column("checksum").equals(
        two_domains.domain("fresh").frames.column("checksum"))
