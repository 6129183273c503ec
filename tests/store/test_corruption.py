"""A damaged store gives a named CorruptStoreError or finding on every read path, never a
traceback (issue 13, item 2).  One test per kind of damage; each damages frames in two shards
so that ``validate --deep`` must go on past the first bad frame and list them all."""

from __future__ import annotations

import dataclasses
import json
import struct
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow.parquet as pq
import pytest

from dstdata.adjust import adjust_domain
from dstdata.cli import main
from dstdata.errors import CorruptStoreError
from dstdata.store import Store, create_store, open_store, spec_for_frames, write_frames
from dstdata.store.reading import shard_file
from dstdata.testing import make_frames
from dstdata.types import Frame, Intrinsics
from dstdata.validate import Finding, validate_store

SHARD = 4
BAD = (1, 6)  # one frame in shard 0, one in shard 1


def _frames() -> list[Frame]:
    frames = make_frames(10, sequences=2, size=(48, 24), semantic=True)
    cols = np.arange(48)[None, :].repeat(24, 0)
    return [
        dataclasses.replace(f, motion=(cols % (i + 2) == 0).astype(np.uint8))
        for i, f in enumerate(frames)
    ]


@pytest.fixture
def damaged(tmp_path: Path) -> Store:
    """Domain ``fake``: image, depth, semantic, motion; 10 frames, shards of 4."""
    store = create_store(tmp_path / "store")
    frames = _frames()
    write_frames(store, "fake", frames, spec=spec_for_frames(frames, shard_frames=SHARD))
    return store


def _shard_path(store: Store, array: str, index: int) -> Path:
    d = store.domain("fake")
    return Path(store.url) / shard_file(d, array, index)


def _chunk_span(path: Path, index: int) -> tuple[int, int]:
    """(offset, nbytes) of frame ``index``'s chunk inside its shard (index at the end:
    one (offset, nbytes) uint64 pair per inner chunk, then a crc32c)."""
    data = path.read_bytes()
    index_bytes = data[-(16 * SHARD + 4) : -4]
    off, nbytes = struct.unpack_from("<QQ", index_bytes, 16 * (index % SHARD))
    return int(off), int(nbytes)


def _flip(path: Path, at: int, n: int = 64) -> None:
    data = bytearray(path.read_bytes())
    for k in range(at, min(at + n, len(data))):
        data[k] ^= 0xFF
    path.write_bytes(bytes(data))


def _flip_chunk(store: Store, array: str, index: int) -> None:
    """Flip 64 bytes of frame ``index``'s compressed chunk, from its first byte (the codec's
    header: decoding must fail, not return noise)."""
    path = _shard_path(store, array, index)
    off, nbytes = _chunk_span(path, index)
    _flip(path, off, min(64, nbytes))


def _errors(findings: list[Finding]) -> list[Finding]:
    return [f for f in findings if f.severity == "error"]


def _assert_named(e: CorruptStoreError, store: Store, array: str, index: int) -> None:
    d = store.domain("fake")
    row = d.row(index)
    msg = str(e)
    assert store.url in msg and "'fake'" in msg and f"'{array}'" in msg, msg
    assert f"frame {index} " in msg and f"fake/{row['sequence']}/{row['frame_key']}" in msg, msg
    assert shard_file(d, array, index) in msg, msg
    assert f"dstdata repair {store.url} --domain fake" in msg and "--overwrite" in msg, msg
    assert (e.domain, e.array, e.index) == ("fake", array, index)


def _assert_every_read_path_names(store: Store, array: str) -> None:
    d = open_store(store.url).domain("fake")
    for i in BAD:
        with pytest.raises(CorruptStoreError) as info:
            d.read(array, i)
        _assert_named(info.value, store, array, i)
        with pytest.raises(CorruptStoreError):
            d.read_frame(i)
    for i in set(range(len(d))) - set(BAD) - {j for b in BAD for j in _same_shard(b)}:
        d.read_frame(i)  # frames of undamaged shards still read


def _same_shard(i: int) -> range:
    lo = i // SHARD * SHARD
    return range(lo, lo + SHARD)


def _assert_validate_lists(store: Store, check: str, field: str, expect: tuple[int, ...]) -> None:
    findings = _errors(validate_store(store.url, deep=True))
    got = sorted(f.index for f in findings if f.check == check and f.field == field)
    assert got == sorted(expect), [str(f) for f in findings]
    for f in findings:
        assert f.fix and "dstdata repair" in f.fix, str(f)
        assert f.frame_key is not None and f.frame_key.startswith("fake/seq"), str(f)


def _assert_cli_reports(store: Store, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["validate", store.url, "--deep"]) == 1
    out, err = capsys.readouterr()
    assert "Traceback" not in out + err and "FAILED" in out


@pytest.mark.parametrize("array", ["image", "depth", "motion"])
def test_flipped_bytes_in_chunk_data(
    damaged: Store, array: str, capsys: pytest.CaptureFixture[str]
) -> None:
    for i in BAD:
        _flip_chunk(damaged, array, i)
    _assert_every_read_path_names(damaged, array)
    _assert_validate_lists(damaged, "corrupt", array, BAD)
    _assert_cli_reports(damaged, capsys)


def test_one_flipped_byte_in_a_stored_jpeg(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A ``source`` domain keeps each frame's JPEG file; one byte flipped in the middle of
    its entropy-coded data (a JPEG decoder would show a smeared block, not fail) is caught by
    the chunk's CRC32C: a CorruptStoreError naming the frame on every read path, a
    ``corrupt`` finding in validate --deep."""
    from dstdata.ingest import ingest
    from dstdata.testing import FakeSource

    store = create_store(tmp_path / "store")
    ingest(FakeSource(10, sequences=2, jpeg=True), store, "fake", shard_frames=SHARD)
    assert store.domain("fake").codec("image") == "source"
    for i in BAD:
        path = _shard_path(store, "image", i)
        off, nbytes = _chunk_span(path, i)
        _flip(path, off + nbytes // 2, 1)
    _assert_every_read_path_names(store, "image")
    d = open_store(store.url).domain("fake")
    for i in BAD:
        with pytest.raises(CorruptStoreError) as info:
            d.read_many("image", [i, (i + 1) % 10])
        _assert_named(info.value, store, "image", i)
    _assert_validate_lists(store, "corrupt", "image", BAD)
    _assert_cli_reports(store, capsys)


def test_flipped_bytes_in_layer_chunk_data(
    damaged: Store, capsys: pytest.CaptureFixture[str]
) -> None:
    from dstdata.store.layers import write_layer

    d = damaged.domain("fake")
    w, h = d.canvas_size
    write_layer(
        d,
        "masks/road",
        "uint8",
        lambda r: np.stack([(np.arange(w)[None, :].repeat(h, 0) % (i + 3) == 0) for i in r]),
        attrs={"producer": "test"},
    )
    for i in BAD:
        _flip_chunk(damaged, "masks/road", i)
    _assert_every_read_path_names_layer(damaged)
    findings = _errors(validate_store(damaged.url, deep=True))
    got = sorted(f.index for f in findings if f.check == "corrupt" and f.field == "masks/road")
    assert got == list(BAD), [str(f) for f in findings]
    _assert_cli_reports(damaged, capsys)


def _assert_every_read_path_names_layer(store: Store) -> None:
    d = open_store(store.url).domain("fake")
    for i in BAD:
        with pytest.raises(CorruptStoreError) as info:
            d.read("masks/road", i)
        _assert_named(info.value, store, "masks/road", i)
    d.read("masks/road", 9)


def test_flipped_bytes_in_a_shard_index(
    damaged: Store, capsys: pytest.CaptureFixture[str]
) -> None:
    for i in BAD:
        path = _shard_path(damaged, "depth", i)
        _flip(path, path.stat().st_size - 40, 8)  # inside the index, before its crc32c
    _assert_every_read_path_names(damaged, "depth")
    # the whole shard is unreadable: every frame of both shards is listed
    _assert_validate_lists(damaged, "corrupt", "depth", (*_same_shard(1), *_same_shard(6)))
    _assert_cli_reports(damaged, capsys)


def test_truncated_shard(damaged: Store, capsys: pytest.CaptureFixture[str]) -> None:
    for i in BAD:
        path = _shard_path(damaged, "image", i)
        path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    d = open_store(damaged.url).domain("fake")
    for i in BAD:
        with pytest.raises(CorruptStoreError) as info:
            d.read("image", i)
        _assert_named(info.value, damaged, "image", i)
    findings = _errors(validate_store(damaged.url, deep=True))
    listed = {f.index for f in findings if f.field in ("image", "checksum")}
    assert listed == {*_same_shard(1), *_same_shard(6)}, [str(f) for f in findings]
    _assert_cli_reports(damaged, capsys)


def test_deleted_shard_file(damaged: Store, capsys: pytest.CaptureFixture[str]) -> None:
    for i in BAD:
        _shard_path(damaged, "semantic", i).unlink()
    d = open_store(damaged.url).domain("fake")
    for i in BAD:  # a missing shard reads as fill values; the checksum gives it away
        with pytest.raises(CorruptStoreError, match="shard file is missing") as info:
            d.read("semantic", i)
        _assert_named(info.value, damaged, "semantic", i)
    _assert_validate_lists(damaged, "checksum", "checksum", (*_same_shard(1), *_same_shard(6)))
    findings = _errors(validate_store(damaged.url, deep=True))
    assert all("missing" in str(f.value) for f in findings), [str(f) for f in findings]
    _assert_cli_reports(damaged, capsys)


def test_a_frame_without_depth_is_not_mistaken_for_a_deleted_shard(store: Store) -> None:
    """An all-fill plane whose shard file is absent is only an error when the checksum says
    so: a shard of frames without depth holds nothing, and losing it loses nothing."""
    frames = make_frames(4, size=(16, 8))
    frames = [dataclasses.replace(f, depth=np.zeros_like(f.depth)) for f in frames]
    d = write_frames(store, "nodepth", frames, spec=spec_for_frames(frames, shard_frames=2))
    path = Path(store.url) / shard_file(d, "depth", 0)
    if path.exists():
        path.unlink()
    assert not d.read("depth", 1).any()
    assert validate_store(store.url, deep=True) == []


def test_edited_frames_table(damaged: Store, capsys: pytest.CaptureFixture[str]) -> None:
    path = Path(damaged.url) / "tables" / "fake.parquet"
    table = pq.read_table(path)
    fx = table.column("fx").to_pylist()
    fx[6] = fx[6] * 1.5
    table = table.set_column(table.schema.get_field_index("fx"), "fx", [fx])
    pq.write_table(table, path)
    with pytest.raises(CorruptStoreError, match="does not match the sha256") as info:
        _ = open_store(damaged.url).domain("fake").frames
    assert "tables/fake.parquet" in str(info.value) and "dstdata repair" in str(info.value)
    with pytest.raises(CorruptStoreError):
        open_store(damaged.url).domain("fake").read_frame(0)
    checks = {(f.check, f.field) for f in _errors(validate_store(damaged.url, deep=True))}
    assert ("table", "table_sha256") in checks and ("fov", "fov_x_deg") in checks, checks
    _assert_cli_reports(damaged, capsys)


def test_garbage_frames_table(damaged: Store, capsys: pytest.CaptureFixture[str]) -> None:
    path = Path(damaged.url) / "tables" / "fake.parquet"
    path.write_bytes(b"not parquet at all" * 10)
    with pytest.raises(CorruptStoreError, match=r"tables/fake\.parquet"):
        _ = open_store(damaged.url).domain("fake").frames
    findings = _errors(validate_store(damaged.url, deep=True))
    assert [f.check for f in findings] == ["table"], [str(f) for f in findings]
    _assert_cli_reports(damaged, capsys)


@pytest.mark.parametrize("edit", ["not-json", "n_frames", "shape"])
def test_edited_manifest(damaged: Store, edit: str, capsys: pytest.CaptureFixture[str]) -> None:
    path = Path(damaged.url) / "dst.json"
    doc = json.loads(path.read_text())
    if edit == "not-json":
        path.write_text(path.read_text()[:-40])
        with pytest.raises(CorruptStoreError, match=r"dst\.json is not valid JSON"):
            open_store(damaged.url)
        checks = [f.check for f in validate_store(damaged.url, deep=True)]
        assert checks == ["manifest"]
    else:
        if edit == "n_frames":
            doc["domains"]["fake"]["n_frames"] = 12
        else:
            doc["domains"]["fake"]["arrays"]["depth"]["shape"][1] = 99
        path.write_text(json.dumps(doc))
        findings = _errors(validate_store(damaged.url, deep=True))
        want = {"n_frames": ("table", "rows"), "shape": ("arrays", "depth")}[edit]
        assert [(f.check, f.field) for f in findings] == [want], [str(f) for f in findings]
    _assert_cli_reports(damaged, capsys)


def test_content_changed_so_checksum_no_longer_matches(
    damaged: Store, capsys: pytest.CaptureFixture[str]
) -> None:
    """Data that decodes but is not what was written (bytes flipped inside compressed RGB
    that zstd stores raw, or a rewrite outside dstdata): only the checksum can tell."""
    import zarr

    arr = zarr.open_group(str(Path(damaged.url) / "arrays.zarr"), mode="r+")["fake/image"]
    for i in BAD:
        plane = arr[i]
        plane[3, 5] ^= 1
        arr[i] = plane
    _assert_validate_lists(damaged, "checksum", "checksum", BAD)
    _assert_cli_reports(damaged, capsys)


def test_adjust_of_a_damaged_source_names_the_frame(damaged: Store) -> None:
    _flip_chunk(damaged, "depth", 6)
    canvas = Intrinsics(30.0, 30.0, 23.5, 11.5, 48, 24)
    with pytest.raises(CorruptStoreError) as info:
        adjust_domain(open_store(damaged.url), "fake", "adj", canvas, workers=1)
    _assert_named(info.value, damaged, "depth", 6)


def test_corrupt_store_error_pickles_with_its_fields(damaged: Store) -> None:
    import pickle

    _flip_chunk(damaged, "image", 1)
    with pytest.raises(CorruptStoreError) as info:
        open_store(damaged.url).domain("fake").read("image", 1)
    back: Any = pickle.loads(pickle.dumps(info.value))
    assert str(back) == str(info.value) and (back.array, back.index) == ("image", 1)



def test_training_dataset_names_the_damaged_frame(damaged: Store) -> None:
    """dsttrain's TripletDataset reads through Domain.read: the same named error."""
    pytest.importorskip("torch")
    from dsttrain.data import TripletDataset

    _flip_chunk(damaged, "image", 6)
    ds = TripletDataset((damaged.url, "fake"), augment=False)
    pos = int(np.flatnonzero(np.asarray(ds.indices) == 6)[0])  # the sample whose target is 6
    with pytest.raises(CorruptStoreError) as info:
        ds[pos]
    _assert_named(info.value, damaged, "image", 6)
