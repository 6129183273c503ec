"""ShardPipeline: shards written in a background thread, one at a time, in order; errors
reach the caller; the shard in flight is finished when the caller fails."""

from __future__ import annotations

import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from dstdata.errors import ShapeError
from dstdata.store import create_store, spec_for_frames, write_frames
from dstdata.store.writer import DomainWriter, ShardPipeline
from dstdata.testing import make_frames

FRAMES = make_frames(7, sequences=2, size=(32, 20), semantic=True)
SPEC = spec_for_frames(FRAMES, shard_frames=3)


def _shard(k: int) -> list[Any]:
    return [FRAMES[i] for i in SPEC.shard_range(k)]


def test_writes_in_order_one_at_a_time_and_equals_a_plain_write(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    store = create_store(tmp_path / "s")
    writer = store.domain_writer("d", SPEC)
    running, peak, order, overlapped = [0], [0], [], []
    handed_over = threading.Event()
    lock = threading.Lock()
    orig = DomainWriter.write_shard

    def slow(self: DomainWriter, shard: int, *a: Any, **k: Any) -> None:
        with lock:
            running[0] += 1
            peak[0] = max(peak[0], running[0])
        time.sleep(0.02)  # the caller would run ahead if submit did not wait
        if shard == SPEC.n_shards - 1:  # the caller goes on while the last shard is written
            overlapped.append(handed_over.wait(timeout=20))
        orig(self, shard, *a, **k)
        with lock:
            running[0] -= 1
            order.append(shard)

    monkeypatch.setattr(DomainWriter, "write_shard", slow)
    with ShardPipeline(writer) as pipe:
        for k in range(SPEC.n_shards):
            pipe.submit(k, _shard(k))
        handed_over.set()
    assert overlapped == [True]  # the last submit returned before its write ended
    assert order == [0, 1, 2] and peak[0] == 1
    ours = writer.commit()
    ref = write_frames(create_store(tmp_path / "ref"), "d", FRAMES, spec=SPEC)
    assert ours.frames.column("checksum").equals(ref.frames.column("checksum"))
    for name in ref.array_names:
        np.testing.assert_array_equal(ours.array(name)[:], ref.array(name)[:])


def test_a_failed_write_is_raised_and_later_shards_are_not_written(tmp_path: Path) -> None:
    store = create_store(tmp_path / "s")
    writer = store.domain_writer("d", SPEC)

    def run() -> None:
        with ShardPipeline(writer) as pipe:
            pipe.submit(0, _shard(0))
            pipe.submit(1, _shard(1)[:2])  # one frame short: fails in the writer thread
            pipe.submit(2, _shard(2))  # raises the error of shard 1; 2 is not handed over

    with pytest.raises(ShapeError, match="shard 1"):
        run()
    assert writer.committed_shards() == [0]


def test_the_shard_in_flight_is_finished_when_the_caller_fails(tmp_path: Path) -> None:
    store = create_store(tmp_path / "s")
    writer = store.domain_writer("d", SPEC)

    def run() -> None:
        with ShardPipeline(writer) as pipe:
            pipe.submit(0, _shard(0))
            pipe.submit(1, _shard(1))
            raise RuntimeError("decoder broke")

    with pytest.raises(RuntimeError, match="decoder broke"):
        run()
    assert writer.committed_shards() == [0, 1]  # committed, so a rerun resumes after them
