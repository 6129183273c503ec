"""Image codecs per domain (issue 19, item 1): ``source`` keeps each frame's image file as
shipped, ``jpeg:Q`` encodes derived frames, ``lossless`` stores pixels.  The stored bytes are
the file's, the checksum covers them, reads decode to Pillow's pixels, the store reads with
plain zarr + Pillow, and the default follows the dataset's format."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
import pytest
import zarr
from PIL import Image

from dstdata.adjust import adjust_domain, canvas_from_domain
from dstdata.cli import main
from dstdata.errors import UsageError
from dstdata.ingest import ingest
from dstdata.repair import repair_domain
from dstdata.store import Domain, create_store, open_store, spec_for_frames, write_frames
from dstdata.store.codecs import check_codec, resolve_image_codec
from dstdata.store.rows import frame_checksum
from dstdata.testing import FakeSource, make_frame, make_frames
from dstdata.validate import validate_store


def _pillow(data: bytes) -> np.ndarray:
    return np.asarray(Image.open(io.BytesIO(data)).convert("RGB"))


@pytest.fixture
def jpeg_store(tmp_path: Path) -> Domain:
    """A JPEG dataset ingested with the default codec: 9 frames, shards of 4."""
    store = create_store(tmp_path / "s")
    ingest(FakeSource(9, jpeg=True), store, "fake", shard_frames=4)
    return open_store(store.url).domain("fake")


def test_default_codec_follows_the_dataset(tmp_path: Path) -> None:
    store = create_store(tmp_path / "s")
    ingest(FakeSource(4, jpeg=True), store, "jpg", shard_frames=2)
    ingest(FakeSource(4), store, "png", shard_frames=2)  # no image file: pixels
    ingest(FakeSource(4, jpeg=True), store, "forced", shard_frames=2, image_codec="lossless")
    s = open_store(store.url)
    assert s.domain("jpg").codec("image") == "source"
    assert s.domain("png").codec("image") == "zstd-1"
    assert s.domain("forced").codec("image") == "zstd-1"
    for i in range(4):  # lossless and source hold the very same pixels
        np.testing.assert_array_equal(s.domain("jpg").read("image", i),
                                      s.domain("forced").read("image", i))
    with pytest.raises(UsageError, match="only decoded pixels"):
        ingest(FakeSource(4), store, "bad", image_codec="source")


def test_source_frames_are_the_files_bytes_and_decode_to_pillow(jpeg_store: Domain) -> None:
    d = jpeg_store
    src = FakeSource(9, jpeg=True)
    assert d.holds_files("image") and d.entry["arrays"]["image"]["shape"] == [9, 24, 48, 3]
    for i, ref in enumerate(src.plan()):
        frame = src.load(ref)
        assert frame.image_file is not None
        data = d.read_stored("image", i)
        assert data == frame.image_file.data  # unchanged bytes
        np.testing.assert_array_equal(d.read("image", i), _pillow(data))
        planes = {n: d.read_stored(n, i) for n in d.array_names}
        assert frame_checksum(planes) == d.row(i)["checksum"]  # covers the stored bytes
    np.testing.assert_array_equal(d.read_many("image", [3, 8, 0]),
                                  np.stack([d.read("image", i) for i in (3, 8, 0)]))
    assert validate_store(d.store.url, deep=True) == []


def test_readable_with_plain_zarr_and_pillow(jpeg_store: Domain) -> None:
    """The route docs/store-format.md documents: no dstdata involved."""
    import pyarrow.parquet as pq

    root = Path(jpeg_store.store.url)
    table = pq.read_table(root / "tables" / "fake.parquet")
    arr = zarr.open_group(str(root / "arrays.zarr"), mode="r")["fake/image"]
    assert arr.shape == (9,) and str(arr.attrs["codec"]) == "source"
    for i in range(9):
        data = arr[i : i + 1][0]
        h, w = table["height"][i].as_py(), table["width"][i].as_py()
        rgb = np.asarray(Image.open(io.BytesIO(data)).convert("RGB"))
        assert rgb.shape == (h, w, 3)
        np.testing.assert_array_equal(rgb, jpeg_store.read("image", i)[:h, :w])


def test_mixed_frame_sizes_pad_to_the_canvas(tmp_path: Path) -> None:
    from dstdata.testing import as_jpeg

    frames = [as_jpeg(f) for f in make_frames(3, size=(48, 24))]
    frames += [as_jpeg(make_frame(i, sequence="small", size=(32, 16), seed=1)) for i in (3, 4)]
    spec = spec_for_frames(frames, shard_frames=2, codecs={"image": "source"})
    d = write_frames(create_store(tmp_path / "s"), "d", frames, spec=spec)
    small = d.read("image", 4)
    assert small.shape == (24, 48, 3) and not small[16:].any() and not small[:, 32:].any()
    np.testing.assert_array_equal(small[:16, :32], frames[4].image)
    assert [str(f) for f in validate_store(d.store.url, deep=True)
            if f.check != "intrinsics-constant"] == []


def test_adjust_writes_jpeg_q_and_repair_reproduces_it(jpeg_store: Domain) -> None:
    store = jpeg_store.store
    canvas = canvas_from_domain(jpeg_store, 40, 20)
    adjust_domain(store, "fake", "lossless", canvas)
    adjust_domain(store, "fake", "q90", canvas, image_codec="jpeg:90")
    s = open_store(store.url)
    a, b = s.domain("lossless"), s.domain("q90")
    assert b.codec("image") == "jpeg:90" and a.codec("image") == "zstd-1"
    for i in range(len(a)):
        x, y = a.read("image", i).astype(float), b.read("image", i).astype(float)
        assert 10 * np.log10(255**2 / max(np.mean((x - y) ** 2), 1e-9)) > 28  # near the pixels
        np.testing.assert_array_equal(b.read("valid", i), a.read("valid", i))
    assert validate_store(store.url, deep=True) == []
    shard = Path(store.url) / "arrays.zarr" / "q90" / "image" / "c" / "1"
    before = shard.read_bytes()
    shard.unlink()
    assert any(f.check == "checksum" for f in validate_store(store.url, deep=True))
    res = repair_domain(open_store(store.url), "q90")
    assert res.shards == [1] and res.remaining == []
    assert shard.read_bytes() == before  # the same deterministic JPEG encode
    with pytest.raises(UsageError, match="jpeg:Q"):
        adjust_domain(store, "fake", "src", canvas, image_codec="source")


def test_codec_names() -> None:
    assert resolve_image_codec("lossless") == "zstd-1"
    assert resolve_image_codec("jpeg:95") == "jpeg:95"
    assert check_codec("source", "image") == "source"
    for bad, array in (("jpeg:0", "image"), ("jpeg:101", "image"), ("jpeg", "image"),
                       ("source", "depth"), ("jpeg:90", "semantic"), ("source", None)):
        with pytest.raises(UsageError):
            check_codec(bad, array)


def test_cli_image_codec(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from dstdata.synth import SynthConfig, synthesize

    raw = tmp_path / "ddad"
    synthesize("ddad", raw, SynthConfig(frames=2))
    url = str(tmp_path / "s")
    assert main(["ingest", "ddad", str(raw), url]) == 0
    assert main(["ingest", "ddad", str(raw), url, "--domain", "px",
                 "--image-codec", "lossless"]) == 0
    s = open_store(url)
    assert (s.domain("ddad").codec("image"), s.domain("px").codec("image")) == (
        "source", "zstd-1")
    assert main(["adjust", url, "--source", "ddad", "--target", "ddad", "--size", "96x64",
                 "--into", "adj", "--image-codec", "jpeg:80"]) == 0
    assert open_store(url).domain("adj").codec("image") == "jpeg:80"
    with pytest.raises(SystemExit) as e:
        main(["adjust", url, "--source", "ddad", "--target", "ddad", "--size", "96x64",
              "--into", "x", "--image-codec", "jpeg:300"])
    assert e.value.code == 2
    assert "jpeg:300" in capsys.readouterr().err
    assert main(["validate", url, "--deep"]) == 0


def test_interrupted_source_ingest_resumes_to_the_same_content(tmp_path: Path) -> None:
    """A writer that stopped after one shard (its lease left behind, as a killed one leaves
    it) is resumed by rerunning the ingest: same table, same stored files."""
    from dstdata.ingest import plan_spec

    src = FakeSource(6, jpeg=True)
    ref = create_store(tmp_path / "ref")
    ingest(src, ref, "d", shard_frames=2)
    store = create_store(tmp_path / "s")
    codecs = {"image": "source"}
    writer = store.domain_writer("d", plan_spec(src, src.plan(), shard_frames=2, codecs=codecs))
    writer.write_shard(0, [src.load(r) for r in src.plan()[:2]],
                       cursor={"next_ref": 2, "skipped": []})
    assert (Path(store.url) / "staging" / "d" / "lease.json").exists()
    res = ingest(src, store, "d", shard_frames=2)
    assert (res.resumed, res.written) == (1, 2)
    a, b = open_store(ref.url).domain("d"), open_store(store.url).domain("d")
    assert a.entry["table_sha256"] == b.entry["table_sha256"]
    assert [a.read_stored("image", i) for i in range(6)] == [
        b.read_stored("image", i) for i in range(6)]
