"""One contract for the store's writers, checked on each: :class:`DomainWriter` (a domain's
arrays and table) and :class:`LayerWriter` (a layer added to a committed domain).

* **resume**: a write interrupted after some shards (any of them, not only a prefix) resumes
  with exactly the missing shards, and ends with the same content and checksums as an
  uninterrupted write;
* **idempotence**: rerunning a finished write of the same content changes no file;
* **refusal**: other content over a committed result, or over an interrupted write, is
  refused with :class:`StoreExistsError` unless overwriting; overwriting gives the same
  content as a fresh write of the new content;
* a commit with shards missing is refused and leaves nothing committed.

Each writer is driven through a small harness (``HARNESSES``); a new writer gets the suite by
adding one.
"""

from __future__ import annotations

import hashlib
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from dstdata.errors import StoreError, StoreExistsError
from dstdata.store import Store, create_store, spec_for_frames, write_frames
from dstdata.store.layers import read_sidecar
from dstdata.testing import make_frames

N, SHARD = 7, 3  # three shards, the last one short
LAYER = "masks/contract"


class DomainHarness:
    """Domain ``d``: 7 frames in 2 sequences; content variant ``v`` = frames of seed ``v``."""

    name = "domain"

    def setup(self, store: Store) -> None:
        pass

    def _frames(self, v: int) -> list[Any]:
        return make_frames(N, sequences=2, size=(40, 24), seed=v, semantic=True)

    def _spec(self, v: int) -> Any:
        return spec_for_frames(self._frames(v), shard_frames=SHARD, attrs={"plan_sha256": f"v{v}"})

    def begin(self, store: Store, v: int, overwrite: bool = False) -> Any:
        spec = self._spec(v)
        if store.holds_plan("d", spec, overwrite=overwrite):  # as ingest/adjust decide
            return None
        return store.domain_writer("d", spec, overwrite=overwrite)

    def pending(self, w: Any) -> list[int]:
        return list(w.pending_shards())

    def write(self, w: Any, v: int, shard: int) -> None:
        frames = self._frames(v)
        w.write_shard(shard, [frames[i] for i in w.spec.shard_range(shard)])

    def commit(self, w: Any) -> None:
        w.commit()

    def committed(self, store: Store) -> bool:
        store.reload()
        return "d" in store.domains

    def snapshot(self, store: Store) -> dict[str, Any]:
        store.reload()
        d = store.domain("d")
        out: dict[str, Any] = {n: d.array(n)[:] for n in d.array_names}
        out["checksum"] = d.frames.column("checksum").to_pylist()
        return out


class LayerHarness:
    """Layer ``masks/contract`` (uint8) of a committed 7-frame domain; variant ``v`` is in
    its attrs and in its values."""

    name = "layer"

    def setup(self, store: Store) -> None:
        frames = make_frames(N, sequences=2, size=(40, 24), seed=9)
        write_frames(store, "base", frames, spec=spec_for_frames(frames, shard_frames=SHARD))

    def _block(self, v: int, rng: range) -> np.ndarray:
        rs = np.random.default_rng([v, rng.start])
        return rs.integers(0, 2, (len(rng), 24, 40), dtype=np.uint8)

    def begin(self, store: Store, v: int, overwrite: bool = False) -> Any:
        store.reload()
        w = store.domain("base").layer_writer(LAYER, np.uint8, attrs={"variant": v},
                                              overwrite=overwrite)
        return None if w.done else w

    def pending(self, w: Any) -> list[int]:
        return list(w.pending_shards())

    def write(self, w: Any, v: int, shard: int) -> None:
        w.write_shard(shard, self._block(v, w.shard_range(shard)))

    def commit(self, w: Any) -> None:
        w.commit()

    def committed(self, store: Store) -> bool:
        store.reload()
        return LAYER in store.domain("base").layers

    def snapshot(self, store: Store) -> dict[str, Any]:
        store.reload()
        d = store.domain("base")
        return {"layer": np.stack([d.read(LAYER, i) for i in range(N)]),
                "checksum": read_sidecar(d, LAYER)["checksums"]}


HARNESSES = [DomainHarness(), LayerHarness()]


@pytest.fixture(params=HARNESSES, ids=[h.name for h in HARNESSES])
def harness(request: pytest.FixtureRequest) -> Any:
    return request.param


def _store(tmp_path: Path, harness: Any, name: str) -> Store:
    store = create_store(tmp_path / name)
    harness.setup(store)
    return store


def _fresh(tmp_path: Path, harness: Any, v: int, name: str = "fresh") -> dict[str, Any]:
    store = _store(tmp_path, harness, name)
    w = harness.begin(store, v)
    for shard in harness.pending(w):
        harness.write(w, v, shard)
    harness.commit(w)
    return dict(harness.snapshot(store))


def _same(a: dict[str, Any], b: dict[str, Any]) -> None:
    assert a.keys() == b.keys()
    for k in a:
        if isinstance(a[k], np.ndarray):
            np.testing.assert_array_equal(a[k], b[k], err_msg=k)
        else:
            assert a[k] == b[k], k


def _files(root: Path) -> dict[str, str]:
    """Every file's sha256, leases and locks aside (they belong to the running process)."""
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()
            and not any(x in p.name for x in ("lease", "lock"))}


def test_an_interrupted_write_resumes_with_the_missing_shards(tmp_path: Path,
                                                              harness: Any) -> None:
    store = _store(tmp_path, harness, "s")
    w = harness.begin(store, 1)
    assert harness.pending(w) == [0, 1, 2]
    harness.write(w, 1, 2)  # the short last shard first: not a prefix
    del w  # the writer "dies"; nothing committed
    assert not harness.committed(store)
    w = harness.begin(store, 1)
    assert harness.pending(w) == [0, 1]
    for shard in harness.pending(w):
        harness.write(w, 1, shard)
    harness.commit(w)
    _same(harness.snapshot(store), _fresh(tmp_path, harness, 1))


def test_rerunning_a_finished_write_changes_nothing(tmp_path: Path, harness: Any) -> None:
    store = _store(tmp_path, harness, "s")
    w = harness.begin(store, 1)
    for shard in harness.pending(w):
        harness.write(w, 1, shard)
    harness.commit(w)
    before = _files(tmp_path / "s")
    assert harness.begin(store, 1) is None  # nothing to do
    assert _files(tmp_path / "s") == before


def test_other_content_is_refused_unless_overwriting(tmp_path: Path, harness: Any) -> None:
    store = _store(tmp_path, harness, "s")
    w = harness.begin(store, 1)
    harness.write(w, 1, 0)
    with pytest.raises(StoreExistsError, match="different plan"):  # over an interrupted write
        harness.begin(store, 2)
    for shard in harness.pending(w):
        harness.write(w, 1, shard)
    harness.commit(w)
    committed = _files(tmp_path / "s")
    with pytest.raises(StoreExistsError, match="other content"):  # over a committed one
        harness.begin(store, 2)
    assert _files(tmp_path / "s") == committed
    w = harness.begin(store, 2, overwrite=True)
    assert harness.pending(w) == [0, 1, 2]
    for shard in harness.pending(w):
        harness.write(w, 2, shard)
    harness.commit(w)
    _same(harness.snapshot(store), _fresh(tmp_path, harness, 2))


def test_a_commit_with_shards_missing_is_refused(tmp_path: Path, harness: Any) -> None:
    store = _store(tmp_path, harness, "s")
    w = harness.begin(store, 1)
    harness.write(w, 1, 0)
    harness.write(w, 1, 2)
    with pytest.raises(StoreError, match=r"shards \[1\]"):
        harness.commit(w)
    assert not harness.committed(store)
