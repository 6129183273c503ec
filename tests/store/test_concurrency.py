"""Concurrent writers (issue 13, item 4): commits of different domains at the same instant
all survive; two writers of one domain — exactly one proceeds; stale leases are reported,
taken over on resume and broken as documented."""

from __future__ import annotations

import json
import multiprocessing as mp
import os
import socket
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from moto_s3 import moto_s3

from dstdata.cli import main
from dstdata.errors import LeaseHeldError, UsageError
from dstdata.store import Store, create_store, open_store, spec_for_frames, write_frames
from dstdata.store.lock import break_lease, lease_parts, lease_state, read_lease
from dstdata.testing import make_frames
from dstdata.validate import validate_store

CTX = mp.get_context("fork")  # zarr and fsspec reset their I/O threads after fork
N_WRITERS = 8


def _frames(seed: int) -> list[Any]:
    return make_frames(4, size=(16, 8), seed=seed)


def _slow_reload(store_cls: Any) -> None:
    """Widen the read-modify-write window of the manifest (a slow filesystem): with no lock,
    every committer reads the same old manifest and only the last rename survives."""
    original = store_cls.reload

    def reload(self: Any) -> None:
        original(self)
        time.sleep(0.05)

    store_cls.reload = reload


def _commit_at_barrier(url: str, i: int, barrier: Any, out: Any) -> None:
    try:
        from dstdata.store.store import Store as S

        store = open_store(url)
        frames = _frames(i)
        spec = spec_for_frames(frames, shard_frames=2)
        writer = store.domain_writer(f"d{i}", spec)
        for k in writer.pending_shards():
            writer.write_shard(k, [frames[j] for j in spec.shard_range(k)])
        _slow_reload(S)
        barrier.wait(timeout=60)
        writer.commit()
        out.put((i, "ok"))
    except Exception as e:  # reported to the parent, which fails the test
        out.put((i, f"{type(e).__name__}: {e}"))


def test_eight_commits_at_the_same_instant_all_survive(tmp_path: Path) -> None:
    url = str(tmp_path / "store")
    create_store(url)
    barrier, out = CTX.Barrier(N_WRITERS), CTX.Queue()
    procs = [
        CTX.Process(target=_commit_at_barrier, args=(url, i, barrier, out))
        for i in range(N_WRITERS)
    ]
    for p in procs:
        p.start()
    results = dict(out.get(timeout=120) for _ in procs)
    for p in procs:
        p.join(timeout=60)
    assert results == {i: "ok" for i in range(N_WRITERS)}
    store = open_store(url)
    assert store.domains == tuple(sorted(f"d{i}" for i in range(N_WRITERS)))
    assert validate_store(url, deep=True) == []
    for i in range(N_WRITERS):
        np.testing.assert_array_equal(store.domain(f"d{i}").read("image", 3), _frames(i)[3].image)


def _same_domain(url: str, i: int, barrier: Any, go: Any, out: Any) -> None:
    try:
        store = open_store(url)
        frames = _frames(100 + i)
        spec = spec_for_frames(frames, shard_frames=2)
        barrier.wait(timeout=60)
        writer = store.domain_writer("same", spec)
        out.put((i, "lease", os.getpid()))
        go.wait(timeout=60)  # hold the lease until the other writer has been refused
        for k in writer.pending_shards():
            writer.write_shard(k, [frames[j] for j in spec.shard_range(k)])
        writer.commit()
        out.put((i, "committed", os.getpid()))
    except LeaseHeldError as e:
        out.put((i, f"LeaseHeldError: {e}", os.getpid()))
    except Exception as e:
        out.put((i, f"{type(e).__name__}: {e}", os.getpid()))


def test_two_writers_of_one_domain_exactly_one_proceeds(tmp_path: Path) -> None:
    url = str(tmp_path / "store")
    create_store(url)
    barrier, go, out = CTX.Barrier(2), CTX.Event(), CTX.Queue()
    procs = [CTX.Process(target=_same_domain, args=(url, i, barrier, go, out)) for i in (0, 1)]
    for p in procs:
        p.start()
    first = [out.get(timeout=120) for _ in range(2)]
    go.set()
    winners = [r for r in first if r[1] == "lease"]
    losers = [r for r in first if r[1].startswith("LeaseHeldError")]
    assert len(winners) == 1 and len(losers) == 1, first
    done = out.get(timeout=120)
    for p in procs:
        p.join(timeout=60)
    winner, (_, message, _) = winners[0], losers[0]
    assert done == (winner[0], "committed", winner[2])
    # the refusal names the holder (host, pid, start time) and how to break a stale lease
    assert f"host {socket.gethostname()} pid {winner[2]} since 20" in message
    assert "dstdata lease break" in message and "staging/same/lease.json" in message
    assert validate_store(url, deep=True) == []
    got = open_store(url).domain("same").read("image", 1)
    np.testing.assert_array_equal(got, _frames(100 + winner[0])[1].image)


def _begin_and_die(url: str) -> None:
    frames = _frames(7)
    spec = spec_for_frames(frames, shard_frames=2)
    writer = open_store(url).domain_writer("d", spec)
    writer.write_shard(0, frames[:2])
    os._exit(0)  # killed mid-write: no commit, the lease stays behind


def _begin_and_hold(url: str, ready: Any, stop: Any) -> None:
    frames = _frames(7)
    open_store(url).domain_writer("d", spec_for_frames(frames, shard_frames=2))
    ready.set()
    stop.wait(timeout=60)
    os._exit(0)


def test_stale_lease_is_reported_then_taken_over_by_the_resuming_writer(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], caplog: pytest.LogCaptureFixture
) -> None:
    url = str(tmp_path / "store")
    create_store(url)
    p = CTX.Process(target=_begin_and_die, args=(url,))
    p.start()
    p.join(timeout=60)
    lease = read_lease(open_store(url).location, lease_parts("d"))
    assert lease is not None and lease.pid == p.pid and lease_state(lease) == "stale"

    assert main(["lease", "show", url]) == 0
    out = capsys.readouterr().out
    assert f"pid {p.pid}" in out and "stale" in out

    # the rerun on the same host resumes: takes the dead writer's lease over, keeps shard 0
    frames = _frames(7)
    spec = spec_for_frames(frames, shard_frames=2)
    writer = open_store(url).domain_writer("d", spec)
    assert "taking over the stale lease" in caplog.text
    assert writer.pending_shards() == [1]
    writer.write_shard(1, frames[2:])
    writer.commit()
    assert validate_store(url, deep=True) == []
    assert not (tmp_path / "store" / "staging" / "d").exists()  # commit released the lease


def test_live_lease_refused_and_broken_only_as_documented(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    url = str(tmp_path / "store")
    store = create_store(url)
    ready, stop = CTX.Event(), CTX.Event()
    p = CTX.Process(target=_begin_and_hold, args=(url, ready, stop))
    p.start()
    try:
        assert ready.wait(timeout=60)
        spec = spec_for_frames(_frames(7), shard_frames=2)
        with pytest.raises(LeaseHeldError, match=f"pid {p.pid} since"):
            store.domain_writer("d", spec)
        with pytest.raises(LeaseHeldError):  # nor may anyone delete its files under it
            store.remove_domain("d")
        with pytest.raises(UsageError, match="still running"):
            break_lease(store.location, lease_parts("d"), what="domain 'd'")
        assert main(["lease", "break", url, "--domain", "d"]) == 2
        assert "still running" in capsys.readouterr().err
        # dstdata domains remove: the same rules; --force never overrides a live local writer
        for force in ([], ["--force"]):
            assert main(["domains", "remove", url, "d", *force]) == 1
            (line,) = capsys.readouterr().err.splitlines()
            assert line.startswith("LeaseHeldError: ") and f"pid {p.pid}" in line
        assert (tmp_path / "store" / "staging" / "d" / "lease.json").exists()
    finally:
        stop.set()
        p.join(timeout=60)

    # the same lease as if written on another host: not checkable here, needs --force
    path = tmp_path / "store" / "staging" / "d" / "lease.json"
    doc = json.loads(path.read_text())
    path.write_text(json.dumps({**doc, "host": "elsewhere.example", "pid": 1}))
    with pytest.raises(LeaseHeldError, match=r"another host.*--force"):
        store.domain_writer("d", spec)
    assert main(["domains", "remove", url, "d"]) == 1
    assert "another host" in capsys.readouterr().err and path.exists()
    assert main(["lease", "break", url, "--domain", "d"]) == 2
    assert main(["lease", "break", url, "--domain", "d", "--force"]) == 0
    assert "broke the lease" in capsys.readouterr().out
    assert not path.exists()
    writer = store.domain_writer("d", spec)  # free again
    frames = _frames(7)
    for k in writer.pending_shards():
        writer.write_shard(k, [frames[j] for j in spec.shard_range(k)])
    writer.commit()
    assert validate_store(url, deep=True) == []

    # a live writer of one of its layers (pid 1 of this host, alive) keeps the domain too
    from dstdata.store.lock import _pid_start

    layer_lease = tmp_path / "store" / "layer-staging" / "d" / "pred" / "x" / "lease.json"
    layer_lease.parent.mkdir(parents=True)
    layer_lease.write_text(json.dumps({
        "host": socket.gethostname(), "pid": 1, "pid_start": _pid_start(1),
        "started": "2026-01-01T00:00:00+00:00", "what": "domain 'd' layer 'pred/x'"}))
    assert main(["domains", "remove", url, "d", "--force"]) == 1
    assert "LeaseHeldError: " in capsys.readouterr().err and "d" in open_store(url).domains
    layer_lease.write_text(json.dumps({**json.loads(layer_lease.read_text()),
                                       "host": "elsewhere.example"}))
    assert main(["domains", "remove", url, "d"]) == 1  # another host's: --force
    assert main(["domains", "remove", url, "d", "--force"]) == 0
    assert open_store(url).domains == () and not (tmp_path / "store" / "layer-staging" / "d"
                                                  ).exists()
    assert validate_store(url, deep=True) == []


def test_a_second_attempt_in_the_same_process_reuses_its_own_lease(store: Store) -> None:
    frames = _frames(3)
    spec = spec_for_frames(frames, shard_frames=2)
    store.domain_writer("d", spec).write_shard(0, frames[:2])  # then "raised"
    write_frames(store, "d", frames, spec=spec)  # same process: resumes, commits
    assert validate_store(store.url, deep=True) == []


def test_lease_on_s3_is_a_conditional_write(monkeypatch: pytest.MonkeyPatch) -> None:
    """On an object store the lease is created with ``If-None-Match: *`` (s3fs
    ``pipe_file(mode="create")``): a second create is refused by the server itself."""
    from dstdata.store._fs import StoreLocation
    from dstdata.store.lock import _create_exclusive, acquire_lease

    with moto_s3(monkeypatch, "leases"):
        loc = StoreLocation.parse(f"s3://leases/store-{os.getpid()}")
        loc.fs.invalidate_cache()
        parts = lease_parts("d")
        assert _create_exclusive(loc, parts, b"{}") is True
        assert _create_exclusive(loc, parts, b"{}") is False  # HTTP 412 from the server
        # a live holder (pid 1 on this host, with its real start time) refuses a new writer
        from dstdata.store.lock import _pid_start

        holder = {"host": socket.gethostname(), "pid": 1, "pid_start": _pid_start(1),
                  "started": "2026-01-01T00:00:00+00:00", "what": "domain 'd'"}
        loc.fs.pipe_file(loc.path(*parts), json.dumps(holder).encode())
        with pytest.raises(LeaseHeldError, match="pid 1 since 2026-01-01"):
            acquire_lease(loc, parts, what="domain 'd'")
