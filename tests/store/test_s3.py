"""A store on a real S3-compatible server (moto's server mode, over HTTP, through s3fs):
ingest, adjust, validate, read a frame, stream training epochs — the second one through the
local cache makes no request at all."""

from __future__ import annotations

import collections
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

moto_server = pytest.importorskip("moto.server")
s3fs = pytest.importorskip("s3fs")
boto3 = pytest.importorskip("boto3")
torch = pytest.importorskip("torch")

from moto_s3 import moto_s3  # noqa: E402

from dstdata.adjust import adjust_domain, canvas_from_domain  # noqa: E402
from dstdata.ingest import ingest  # noqa: E402
from dstdata.store import create_store, open_store  # noqa: E402
from dstdata.testing import FakeSource  # noqa: E402
from dstdata.validate import validate_store  # noqa: E402
from dsttrain.data import TripletDataset  # noqa: E402

BUCKET = "dst-test"


@pytest.fixture(scope="module")
def endpoint() -> Iterator[str]:
    """A moto S3 server holding the bucket :data:`BUCKET` (:func:`moto_s3.moto_s3`)."""
    with pytest.MonkeyPatch.context() as mp, moto_s3(mp, BUCKET) as env:
        yield env["AWS_ENDPOINT_URL"]


@pytest.fixture
def s3_url(endpoint: str) -> str:
    return f"s3://{BUCKET}/store-{uuid.uuid4().hex[:8]}"


@pytest.fixture
def requests(monkeypatch: pytest.MonkeyPatch) -> collections.Counter[str]:
    """Every S3 API call s3fs makes in this process, by operation (``get_object``, …)."""
    calls: collections.Counter[str] = collections.Counter()
    original = s3fs.S3FileSystem._call_s3

    async def counting(self: Any, method: Any, *args: Any, **kwargs: Any) -> Any:
        calls[str(method)] += 1
        return await original(self, method, *args, **kwargs)

    monkeypatch.setattr(s3fs.S3FileSystem, "_call_s3", counting)
    return calls


def test_ingest_adjust_validate_read_on_s3(s3_url: str, tmp_path: Path,
                                           requests: collections.Counter[str]) -> None:
    src = FakeSource(10, fail=frozenset({3}))
    local = create_store(tmp_path / "local")
    ingest(src, local, "fake", shard_frames=4, on_error="skip")
    remote = create_store(s3_url)
    res = ingest(src, remote, "fake", shard_frames=4, on_error="skip")
    assert (res.frames, len(res.skipped)) == (9, 1)
    assert requests["put_object"] > 0  # really over HTTP to the server
    canvas = canvas_from_domain(remote.domain("fake"), 40, 20)
    for store in (local, remote):
        adjust_domain(store, "fake", "adj", canvas)
    assert validate_store(s3_url, deep=True) == []
    again = open_store(s3_url)  # a fresh reader: both commits are in the manifest
    assert again.domains == ("adj", "fake")
    for name in again.domains:
        a, b = local.domain(name), again.domain(name)
        assert a.entry["table_sha256"] == b.entry["table_sha256"]  # same rows, checksums
        assert b.report() == a.report()
    fa, fb = local.domain("adj").read_frame(5), again.domain("adj").read_frame(5)
    np.testing.assert_array_equal(fa.image, fb.image)
    np.testing.assert_array_equal(fa.extra["valid"], fb.extra["valid"])
    assert fa.name == fb.name == "fake/seq1/0000000006"


def test_source_and_jpeg_codecs_on_s3(s3_url: str, tmp_path: Path) -> None:
    """A JPEG dataset on S3: ``source`` native domain, ``jpeg:90`` derived domain, both equal
    to the local store's and valid; a cached reader decodes the same frames."""
    src = FakeSource(6, jpeg=True)
    local, remote = create_store(tmp_path / "local"), create_store(s3_url)
    for store in (local, remote):
        ingest(src, store, "fake", shard_frames=4)
        adjust_domain(store, "fake", "adj", canvas_from_domain(store.domain("fake"), 40, 20),
                      image_codec="jpeg:90")
    assert validate_store(s3_url, deep=True) == []
    cached = open_store(s3_url, cache=tmp_path / "cache", cache_max_bytes=10**6)
    for name, codec in (("fake", "source"), ("adj", "jpeg:90")):
        a, b, c = local.domain(name), open_store(s3_url).domain(name), cached.domain(name)
        assert b.codec("image") == codec
        assert a.entry["table_sha256"] == b.entry["table_sha256"]
        for i in range(len(a)):
            assert a.read_stored("image", i) == b.read_stored("image", i)
            np.testing.assert_array_equal(a.read("image", i), c.read("image", i))


def test_listings_see_files_written_by_other_processes(s3_url: str) -> None:
    """s3fs caches directory listings per instance; a shard written by another process (a
    Dask worker) must still be seen by the driver's ``listdir``/``exists`` before it
    commits."""
    from dstdata.store._fs import StoreLocation

    loc = StoreLocation.parse(s3_url)
    shards = ("staging", "d", "shards")
    loc.write_atomic(b"0", *shards, "000000.parquet")
    assert loc.listdir(*shards) == ["000000.parquet"]
    assert not loc.exists(*shards, "000001.parquet")
    other = s3fs.S3FileSystem(skip_instance_cache=True)  # as another process would
    other.pipe_file(loc.path(*shards, "000001.parquet"), b"1")
    assert loc.listdir(*shards) == ["000000.parquet", "000001.parquet"]
    assert loc.exists(*shards, "000001.parquet")


def test_second_epoch_through_the_cache_reads_nothing_remote(
        s3_url: str, tmp_path: Path, requests: collections.Counter[str]) -> None:
    ingest(FakeSource(8, sequences=1), create_store(s3_url), "fake", shard_frames=4)
    cache = tmp_path / "cache"
    direct = TripletDataset(open_store(s3_url).domain("fake"), augment=False)
    ds = TripletDataset(open_store(s3_url, cache=cache).domain("fake"), augment=False)
    requests.clear()
    first = list(torch.utils.data.DataLoader(ds, batch_size=3))
    assert requests["get_object"] >= 3  # the shard files (image, depth, semantic) came in
    requests.clear()
    second = list(torch.utils.data.DataLoader(ds, batch_size=3))
    assert sum(requests.values()) == 0, dict(requests)
    reference = list(torch.utils.data.DataLoader(direct, batch_size=3))
    assert len(first) == len(second) == len(reference) == 2
    for a, b, c in zip(first, second, reference, strict=True):
        assert sorted(a) == sorted(c)
        for key in a:
            if isinstance(a[key], torch.Tensor):
                assert torch.equal(a[key], c[key]) and torch.equal(b[key], c[key]), key


def test_cache_never_serves_a_rewritten_domain(s3_url: str, tmp_path: Path) -> None:
    cache = tmp_path / "cache"
    store = create_store(s3_url)
    ingest(FakeSource(6, seed=0), store, "fake", shard_frames=4)
    old = open_store(s3_url, cache=cache).domain("fake").read("image", 2)
    ingest(FakeSource(6, seed=1), store, "fake", shard_frames=4, overwrite=True)
    d = open_store(s3_url, cache=cache).domain("fake")
    new = d.read("image", 2)
    assert not np.array_equal(old, new)
    np.testing.assert_array_equal(new, open_store(s3_url).domain("fake").read("image", 2))
    assert len([p for p in cache.iterdir() if p.is_dir()]) == 2  # a folder per version
