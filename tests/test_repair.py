"""``dstdata repair``: damaged frames re-derived shard by shard from the recorded dataset
(native) or the source domain (derived); afterwards the store validates clean and equals an
undamaged one; other shards are untouched (issue 13, item 3)."""

from __future__ import annotations

import shutil
import struct
from pathlib import Path

import numpy as np
import pytest

from dstdata.adjust import adjust_domain
from dstdata.cli import main
from dstdata.errors import CorruptStoreError
from dstdata.ingest import ingest
from dstdata.repair import repair_domain
from dstdata.store import Domain, Store, create_store, open_store
from dstdata.store.reading import shard_file
from dstdata.testing import FakeSource
from dstdata.types import Intrinsics
from dstdata.validate import validate_store

SHARD = 4


def _shard(d: Domain, array: str, index: int) -> Path:
    return Path(d.store.url) / shard_file(d, array, index)


def _flip_chunk(d: Domain, array: str, index: int) -> None:
    path = _shard(d, array, index)
    data = bytearray(path.read_bytes())
    # the index at the end: one (offset, nbytes) uint64 pair per chunk of the shard, crc32c
    off, _ = struct.unpack_from("<QQ", data[-(16 * SHARD + 4) : -4], 16 * (index % SHARD))
    for k in range(off, off + 32):
        data[k] ^= 0xFF
    path.write_bytes(bytes(data))


def _files(root: Path) -> dict[str, bytes]:
    return {
        str(p.relative_to(root)): p.read_bytes()
        for p in sorted(root.rglob("*"))
        if p.is_file() and p.name != ".dst.lock"
    }


def _assert_same_content(a: Domain, b: Domain) -> None:
    assert a.frames.equals(b.frames)
    assert a.array_names == b.array_names
    for name in a.array_names:
        for i in range(len(a)):
            np.testing.assert_array_equal(a.read(name, i), b.read(name, i), err_msg=f"{name}[{i}]")


@pytest.fixture
def native(tmp_path: Path) -> tuple[Store, Store]:
    """(store to damage, untouched reference), domain ``fake``: 10 frames, shards of 4."""
    a, b = create_store(tmp_path / "a"), create_store(tmp_path / "b")
    for s in (a, b):
        ingest(FakeSource(10), s, "fake", shard_frames=SHARD)
    return a, b


def test_native_repair_restores_the_undamaged_content(native: tuple[Store, Store]) -> None:
    store, ref = native
    d = store.domain("fake")
    _flip_chunk(d, "image", 1)  # shard 0: a chunk that does not decode
    _shard(d, "depth", 9).unlink()  # shard 2 (the short last one): a deleted file
    before = _files(Path(store.url))
    res = repair_domain(store, "fake", source=FakeSource(10))
    assert res.frames == [1, 8, 9] and res.shards == [0, 2] and res.remaining == []
    assert validate_store(store.url, deep=True) == []
    _assert_same_content(open_store(store.url).domain("fake"), ref.domain("fake"))
    # every other file is byte for byte what it was (the undamaged arrays of shards 0 and 2
    # were rewritten too, and encode to the same bytes)
    after = _files(Path(store.url))
    changed = {k for k in before.keys() | after.keys() if before.get(k) != after.get(k)}
    assert changed == {shard_file(d, "image", 1), shard_file(d, "depth", 9)}, sorted(changed)


def test_repair_restores_a_damaged_jpeg_bit_for_bit(tmp_path: Path) -> None:
    """A ``source`` domain: one flipped byte in a stored JPEG; repair reads the dataset's
    file again and the shard file is the original byte for byte."""
    store = create_store(tmp_path / "s")
    src = FakeSource(10, jpeg=True)
    ingest(src, store, "fake", shard_frames=SHARD)
    d = store.domain("fake")
    path = _shard(d, "image", 5)
    original = path.read_bytes()
    off, nbytes = struct.unpack_from("<QQ", original[-(16 * SHARD + 4) : -4], 16 * (5 % SHARD))
    data = bytearray(original)
    data[off + nbytes // 2] ^= 0x01
    path.write_bytes(bytes(data))
    with pytest.raises(CorruptStoreError, match="frame 5"):
        open_store(store.url).domain("fake").read("image", 5)
    res = repair_domain(store, "fake", source=FakeSource(10, jpeg=True))
    assert res.frames == [5] and res.shards == [1] and res.remaining == []
    assert path.read_bytes() == original
    assert open_store(store.url).domain("fake").read_stored("image", 5) == src.load(
        src.plan()[5]).image_file.data  # type: ignore[union-attr]


def test_repair_of_an_intact_domain_does_nothing(native: tuple[Store, Store]) -> None:
    store, _ = native
    before = _files(Path(store.url))
    res = repair_domain(store, "fake", source=FakeSource(10))
    assert (res.frames, res.shards, res.remaining) == ([], [], [])
    assert _files(Path(store.url)) == before


def test_a_changed_source_is_refused_and_nothing_is_written(native: tuple[Store, Store]) -> None:
    store, _ = native
    d = store.domain("fake")
    _flip_chunk(d, "depth", 6)
    before = _files(Path(store.url))
    with pytest.raises(CorruptStoreError, match="does not reproduce the checksum") as info:
        repair_domain(store, "fake", source=FakeSource(10, seed=1))  # other content
    assert "--overwrite" in str(info.value) and info.value.index == 4
    assert _files(Path(store.url)) == before


def test_damage_repair_cannot_rederive_is_refused(native: tuple[Store, Store]) -> None:
    store, _ = native
    table = Path(store.url) / "tables" / "fake.parquet"
    table.write_bytes(table.read_bytes()[:-100])
    with pytest.raises(CorruptStoreError, match=r"cannot re-derive.*--overwrite"):
        repair_domain(store, "fake", source=FakeSource(10))


def test_derived_repair_readjusts_from_the_source_domain(native: tuple[Store, Store]) -> None:
    store, _ = native
    canvas = Intrinsics(30.0, 30.0, 19.5, 9.5, 40, 20)
    adjust_domain(store, "fake", "adj", canvas)
    ref = Path(store.url).parent / "ref"
    shutil.copytree(store.url, ref)
    d = store.domain("adj")
    _flip_chunk(d, "valid", 5)
    _flip_chunk(d, "image", 6)
    res = repair_domain(store, "adj")
    assert res.frames == [5, 6] and res.shards == [1] and res.remaining == []
    assert validate_store(store.url, deep=True) == []
    _assert_same_content(open_store(store.url).domain("adj"), open_store(ref).domain("adj"))


def test_damaged_layer_is_reported_for_its_producer(native: tuple[Store, Store]) -> None:
    from dstdata.store.layers import write_layer

    store, _ = native
    d = store.domain("fake")
    w, h = d.canvas_size
    d = write_layer(
        d,
        "masks/sky",
        "uint8",
        lambda r: np.stack([np.full((h, w), i % 2, np.uint8) for i in r]),
        attrs={"producer": "sky-segmenter v2"},
    )
    _flip_chunk(d, "masks/sky", 3)  # odd frames hold ones (even ones: empty chunks)
    res = repair_domain(store, "fake", source=FakeSource(10))
    assert res.layers == {"masks/sky": "sky-segmenter v2"} and res.frames == []


def test_cli_repair_from_the_recorded_dataset_root(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from dstdata.synth import SynthConfig, synthesize

    root = tmp_path / "kitti"
    synthesize("kitti", root, SynthConfig(frames=5, size=(96, 32)))
    store, ref = str(tmp_path / "s"), str(tmp_path / "ref")
    for s in (store, ref):
        assert main(["ingest", "kitti", str(root), s, "--shard-frames", "2"]) == 0
    d = open_store(store).domain("kitti")
    assert d.attrs["source_root"] == str(root.resolve())
    _flip_chunk_2(d, "depth", 3)
    capsys.readouterr()
    assert main(["validate", store, "--deep"]) == 1
    assert main(["repair", store, "--domain", "kitti"]) == 0
    out = capsys.readouterr().out
    assert "re-derived 1 frame(s) in 1 shard(s)" in out and "validate --deep: clean" in out
    _assert_same_content(open_store(store).domain("kitti"), open_store(ref).domain("kitti"))
    # the dataset moved: repair refuses by name, then works with --root
    moved = tmp_path / "moved"
    root.rename(moved)
    _flip_chunk_2(open_store(store).domain("kitti"), "image", 0)
    assert main(["repair", store, "--domain", "kitti"]) == 1
    err = capsys.readouterr().err
    assert err.startswith(("MissingFileError", "SourceError")) and "Traceback" not in err
    assert main(["repair", store, "--domain", "kitti", "--root", str(moved)]) == 0
    assert validate_store(store, deep=True) == []


def _flip_chunk_2(d: Domain, array: str, index: int) -> None:
    """Flip the first bytes of a chunk in a domain of shards of 2 (5 frames)."""
    path = _shard(d, array, index)
    data = bytearray(path.read_bytes())
    off, _ = struct.unpack_from("<QQ", data[-(16 * 2 + 4) : -4], 16 * (index % 2))
    for k in range(off, off + 32):
        data[k] ^= 0xFF
    path.write_bytes(bytes(data))
