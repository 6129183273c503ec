"""The bounded read cache (``open_store(url, cache=DIR, cache_max_bytes=N)``) on moto's S3
server: the bound holds, least recently used files go first, a file being read is never
evicted, two processes share one folder, and epochs through a cache smaller than the domain
still read every frame exactly (issue 19, item 3)."""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import uuid
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("moto.server")
s3fs = pytest.importorskip("s3fs")
torch = pytest.importorskip("torch")

from moto_s3 import moto_s3  # noqa: E402

from dstdata.errors import UsageError  # noqa: E402
from dstdata.ingest import ingest  # noqa: E402
from dstdata.store import create_store, open_store  # noqa: E402
from dstdata.store.cache import CachedReadFileSystem, cache_usage  # noqa: E402
from dstdata.store.rows import frame_checksum  # noqa: E402
from dstdata.testing import FakeSource  # noqa: E402
from dsttrain.data import TripletDataset  # noqa: E402

BUCKET = "dst-cache"


@pytest.fixture(scope="module")
def endpoint() -> Iterator[str]:
    with pytest.MonkeyPatch.context() as mp, moto_s3(mp, BUCKET) as env:
        yield env["AWS_ENDPOINT_URL"]


@pytest.fixture(scope="module")
def remote(endpoint: str) -> str:
    """A JPEG-source domain ``fake`` on S3: 8 frames, shards of 2 (4 shard files an
    array)."""
    url = f"s3://{BUCKET}/store-{uuid.uuid4().hex[:8]}"
    ingest(FakeSource(8, sequences=1, jpeg=True), create_store(url), "fake", shard_frames=2)
    return url


@pytest.fixture
def objects(endpoint: str) -> tuple[s3fs.S3FileSystem, list[str]]:
    """Five 1000-byte objects (distinct contents) and the filesystem holding them."""
    fs = s3fs.S3FileSystem(skip_instance_cache=True)
    prefix = f"{BUCKET}/obj-{uuid.uuid4().hex[:8]}"
    paths = [f"{prefix}/{k}" for k in "abcde"]
    for k, p in enumerate(paths):
        fs.pipe_file(p, bytes([k]) * 1000)
    return fs, paths


def _cached(fs: CachedReadFileSystem, paths: list[str]) -> list[bool]:
    return [os.path.exists(fs.local_path(p)) for p in paths]


def test_the_bound_holds_and_lru_goes_first(objects: tuple[object, list[str]],
                                            tmp_path: Path) -> None:
    target, paths = objects
    a, b, c, d, e = paths
    fs = CachedReadFileSystem(target, str(tmp_path / "c" / "dom"), max_bytes=3500)
    for p in (a, b, c):
        assert fs.cat_file(p) == bytes([paths.index(p)]) * 1000
    assert fs.cat_file(a, start=-10) == b"\0" * 10  # a is now the most recently used
    assert fs.cat_file(d) == b"\3" * 1000  # 4000 > 3500: the LRU file (b) goes
    assert _cached(fs, paths) == [True, False, True, True, False]
    assert fs.cat_file(e) == b"\4" * 1000  # then c
    assert _cached(fs, paths) == [True, False, False, True, True]
    assert cache_usage(tmp_path / "c") == 3000 <= fs.max_bytes  # type: ignore[operator]
    assert (fs.fetched, fs.evicted) == (5, 2)
    assert fs.cat_file(b) == b"\1" * 1000  # evicted files come back from S3, whole
    assert fs.fetched == 6


def test_a_file_being_read_is_never_evicted(objects: tuple[object, list[str]],
                                            tmp_path: Path) -> None:
    target, paths = objects
    a, b, c, d, _ = paths
    fs = CachedReadFileSystem(target, str(tmp_path / "c" / "dom"), max_bytes=2500)
    fs.cat_file(a)
    fs.cat_file(b)
    other = CachedReadFileSystem(target, str(tmp_path / "c" / "dom"), max_bytes=2500)
    with fs.reading(a) as f:  # a (the LRU file) is held open by a reader
        other.cat_file(c)  # needs room: b goes, not a
        assert _cached(fs, paths)[:3] == [True, False, True]
        other.cat_file(d)  # c goes; a is still in use
        assert _cached(fs, paths)[:4] == [True, False, False, True]
        assert f.read() == b"\0" * 1000
    other.cat_file(b)  # a is free now, and least recently used
    assert _cached(fs, paths)[:4] == [False, True, False, True]


def test_a_file_larger_than_the_bound_is_served_not_kept(
        objects: tuple[object, list[str]], remote: str, tmp_path: Path) -> None:
    target, paths = objects
    fs = CachedReadFileSystem(target, str(tmp_path / "c" / "dom"), max_bytes=999)
    assert fs.cat_file(paths[0], start=10, end=20) == b"\0" * 10
    assert cache_usage(tmp_path / "c") == 0
    with pytest.raises(UsageError, match="cache_max_bytes"):
        open_store(remote, cache=tmp_path, cache_max_bytes=0)


def _reference(url: str) -> list[str]:
    d = open_store(url).domain("fake")
    return [frame_checksum({n: d.read_stored(n, i) for n in d.array_names})
            for i in range(len(d))]


def test_epochs_through_a_cache_smaller_than_the_domain(remote: str, tmp_path: Path) -> None:
    """A bound of ~half the domain: every epoch evicts and downloads again, every sample
    still equals the direct read; DataLoader workers share the bound."""
    cache = tmp_path / "cache"
    full = open_store(remote, cache=tmp_path / "measure").domain("fake")
    for n in full.array_names:
        full.read_many(n, list(range(8)))
    domain_bytes = cache_usage(tmp_path / "measure")
    bound = domain_bytes // 2
    direct = TripletDataset(open_store(remote).domain("fake"), augment=False)
    ds = TripletDataset(open_store(remote, cache=cache, cache_max_bytes=bound).domain("fake"),
                        augment=False)
    want = [direct[i] for i in range(len(direct))]
    for epoch, workers in ((0, 0), (1, 2)):
        loader = torch.utils.data.DataLoader(ds, batch_size=1, num_workers=workers)
        got = list(loader)
        assert len(got) == len(want) == 6, epoch
        for a, b in zip(got, want, strict=True):
            for key in ("image", "depth", "valid", "K"):
                assert torch.equal(a[key][0], b[key]), (epoch, key)
        assert cache_usage(cache) <= bound, (epoch, cache_usage(cache), bound)
    d = open_store(remote, cache=cache, cache_max_bytes=bound).domain("fake")
    sums = [frame_checksum({n: d.read_stored(n, i) for n in d.array_names}) for i in range(8)]
    assert sums == _reference(remote) == d.frames.column("checksum").to_pylist()
    assert d.cache_fs.evicted > 0  # the bound really bit


CHILD = """
import sys
from dstdata.store import open_store
from dstdata.store.rows import frame_checksum
url, cache, bound = sys.argv[1], sys.argv[2], int(sys.argv[3])
d = open_store(url, cache=cache, cache_max_bytes=bound).domain("fake")
for rnd in range(2):
    order = range(len(d)) if rnd % 2 == 0 else reversed(range(len(d)))
    for i in order:
        got = frame_checksum({n: d.read_stored(n, i) for n in d.array_names})
        assert got == d.frames.column("checksum")[i].as_py(), (rnd, i)
print("ok", d.cache_fs.fetched, d.cache_fs.evicted, flush=True)
"""


def test_two_processes_share_one_bounded_cache(remote: str, tmp_path: Path) -> None:
    cache = tmp_path / "shared"
    measure = open_store(remote, cache=tmp_path / "m").domain("fake")
    for n in measure.array_names:
        measure.read_many(n, list(range(8)))
    bound = cache_usage(tmp_path / "m") // 3
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[2])}
    procs = [subprocess.Popen([sys.executable, "-c", CHILD, remote, str(cache), str(bound)],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
             for _ in range(2)]
    outs = [p.communicate(timeout=240) for p in procs]
    for p, (out, err) in zip(procs, outs, strict=True):
        assert p.returncode == 0, err[-3000:]
        assert out.startswith("ok"), out
    evicted = sum(int(out.split()[2]) for out, _ in outs)
    assert evicted > 0
    assert cache_usage(cache) <= bound
    assert not [p for p in cache.rglob("*.partial")]  # no temporary download left behind


def test_threads_reading_while_evicting(remote: str, tmp_path: Path) -> None:
    """Readers in threads of one process with a tiny bound: no read ever fails or returns
    another file's bytes."""
    d = open_store(remote, cache=tmp_path / "c", cache_max_bytes=1).domain("fake")
    ref = _reference(remote)
    errors: list[BaseException] = []

    def run(k: int) -> None:
        try:
            for i in [(k + 3 * j) % 8 for j in range(3)]:
                got = frame_checksum({n: d.read_stored(n, i) for n in d.array_names})
                assert got == ref[i], i
        except BaseException as e:  # handed to the test thread
            errors.append(e)

    threads = [threading.Thread(target=run, args=(k,)) for k in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert errors == []
    np.testing.assert_array_equal(d.read("image", 3), open_store(remote).domain("fake").read(
        "image", 3))
