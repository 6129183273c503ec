"""The ingest engine on an in-memory source: resume, idempotence, skip reports, SIGKILL."""

import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from dstdata.errors import CorruptFileError, StoreExistsError
from dstdata.ingest import ingest
from dstdata.store import Store, open_store
from dstdata.testing import FakeSource, make_frame
from dstdata.validate import validate_store


def test_ingest_writes_every_frame(store: Store) -> None:
    res = ingest(FakeSource(10), store, "fake", shard_frames=4)
    assert (res.frames, res.written, res.skipped) == (10, 3, [])
    d = store.domain("fake")
    np.testing.assert_array_equal(d.read("image", 7), make_frame(7, sequence="seq1").image)
    assert d.attrs["source"] == "fake"
    assert validate_store(store.url, deep=True) == []


def test_parallel_ingest_equals_serial(tmp_path: Path) -> None:
    from dstdata.store import create_store

    a, b = create_store(tmp_path / "a"), create_store(tmp_path / "b")
    ingest(FakeSource(9), a, "f", shard_frames=2, workers=1)
    ingest(FakeSource(9), b, "f", shard_frames=2, workers=2)
    assert a.domain("f").frames.equals(b.domain("f").frames)


def test_rerun_is_idempotent_and_other_content_is_refused(store: Store) -> None:
    ingest(FakeSource(6), store, "fake", shard_frames=4)
    again = ingest(FakeSource(6), store, "fake", shard_frames=4)
    assert again.unchanged and again.written == 0
    with pytest.raises(StoreExistsError, match="exists with other content; pass --overwrite"):
        ingest(FakeSource(5), store, "fake", shard_frames=4)
    assert ingest(FakeSource(5), store, "fake", shard_frames=4, overwrite=True).frames == 5


def test_skip_reports_bad_frames_and_keeps_the_store_valid(store: Store) -> None:
    res = ingest(FakeSource(10, fail=frozenset({2, 7})), store, "fake", shard_frames=4,
                 on_error="skip")
    assert res.frames == 8
    assert [s["frame"] for s in res.skipped] == ["fake/seq0/0000000002", "fake/seq1/0000000007"]
    d = store.domain("fake")
    assert d.report()["skipped"][1]["error"] == "CorruptFileError"
    assert d.frames.column("frame_key").to_pylist() == [
        f"{i:010d}" for i in range(10) if i not in (2, 7)
    ]
    np.testing.assert_array_equal(d.read("image", 2), make_frame(3).image)
    assert validate_store(store.url, deep=True) == []


def test_raise_keeps_committed_shards_and_resumes(store: Store) -> None:
    with pytest.raises(CorruptFileError, match=r"frame seq1/0000000009, field image"):
        ingest(FakeSource(12, fail=frozenset({9})), store, "fake", shard_frames=4)
    assert [f.check for f in validate_store(store.url)] == ["incomplete"]
    res = ingest(FakeSource(12), store, "fake", shard_frames=4)  # the file was repaired
    assert (res.resumed, res.written, res.frames) == (2, 1, 12)


CHILD = Path(__file__).with_name("ingest_child.py")


def test_sigkill_and_rerun_equals_uninterrupted(tmp_path: Path) -> None:
    ref, url = str(tmp_path / "ref"), str(tmp_path / "killed")
    subprocess.run([sys.executable, str(CHILD), ref], check=True, capture_output=True)
    with subprocess.Popen([sys.executable, str(CHILD), url], stdout=subprocess.PIPE, text=True
                          ) as proc:
        assert proc.stdout is not None
        for line in proc.stdout:
            if line.strip() == "progress 9":
                proc.send_signal(signal.SIGKILL)
                break
        proc.wait()
    assert [f.check for f in validate_store(url)] == ["incomplete"]
    subprocess.run([sys.executable, str(CHILD), url], check=True, capture_output=True)
    a, b = open_store(ref).domain("fake"), open_store(url).domain("fake")
    assert a.frames.equals(b.frames)
    assert a.report() == b.report()
    for i in range(len(a)):
        np.testing.assert_array_equal(a.read("image", i), b.read("image", i))
