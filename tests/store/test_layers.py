"""Layers on committed domains: write, read with plain zarr, resume, idempotence, removal."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import zarr

from dstdata.errors import InvalidValueError, ShapeError, StoreError, StoreExistsError, UsageError
from dstdata.store import Domain, Store, open_store, write_layer
from dstdata.store.layers import check_layer_name, default_layer_dtype
from dstdata.store.rows import frame_checksum
from dstdata.store.schema import validate_manifest
from dstdata.validate import validate_store

CHILD = Path(__file__).with_name("kill_layer_writer.py")
ATTRS = {"producer": "test", "run": "r1", "checkpoint_sha256": "ab" * 32, "parameters": {"k": 1}}


def _values(d: Domain, seed: int = 0) -> np.ndarray:
    w, h = d.canvas_size
    return np.random.default_rng(seed).uniform(0, 80, (len(d), h, w)).astype(np.float16)


def _write(d: Domain, values: np.ndarray, **kw: object) -> Domain:
    return write_layer(
        d,
        "pred/a",
        np.float16,
        lambda r: values[r.start : r.stop],
        attrs=ATTRS,
        **kw,  # type: ignore[arg-type]
    )


def test_layer_round_trip_with_plain_zarr(filled_store: Store) -> None:
    d = filled_store.domain("fake")
    values = _values(d)
    d2 = _write(d, values, report={"frames_skipped": []})
    assert d2.layers == ("pred/a",) and d2.has("pred/a") and not d.has("pred/b")
    info = d2.layer_info("pred/a")
    assert info["dtype"] == "float16" and info["shape"] == [10, 24, 48]
    assert info["attrs"] == ATTRS and info["codec"] == "blosc-zstd-3"
    # plain zarr, bit-exact, one frame per chunk, the domain's shards
    arr = zarr.open_group(Path(filled_store.url) / "arrays.zarr", mode="r")["fake/pred/a"]
    assert arr.dtype == np.float16 and arr.chunks == (1, 24, 48) and arr.shards == (4, 24, 48)
    assert np.array_equal(arr[:].view(np.uint16), values.view(np.uint16))
    # through the API too, and reopened from disk
    again = open_store(filled_store.url).domain("fake")
    for i in (0, 5, 9):
        assert np.array_equal(again.read("pred/a", i), values[i])
    assert again.array("pred/a").shape == (10, 24, 48)
    side = again.layer_sidecar("pred/a")
    assert side["checksums"] == [frame_checksum({"pred/a": values[i]}) for i in range(10)]
    assert side["report"] == {"frames_skipped": []}
    # the domain's own arrays and checksums are untouched
    assert again.array_names == d.array_names
    assert validate_store(filled_store.url, deep=True) == []
    assert validate_manifest(json.loads((Path(filled_store.url) / "dst.json").read_text())) == []


def test_old_store_without_layers_opens_and_validates(filled_store: Store) -> None:
    m = json.loads((Path(filled_store.url) / "dst.json").read_text())
    assert "layers" not in m["domains"]["fake"]
    assert open_store(filled_store.url).domain("fake").layers == ()
    assert validate_store(filled_store.url) == []


def test_idempotent_and_overwrite_refusal(filled_store: Store) -> None:
    d = filled_store.domain("fake")
    values = _values(d)
    d = _write(d, values)
    w = d.layer_writer("pred/a", np.float16, attrs=ATTRS)
    assert w.done and w.pending_shards() == []
    calls: list[range] = []
    write_layer(
        d,
        "pred/a",
        np.float16,
        lambda r: calls.append(r) or values[r.start : r.stop],  # type: ignore[func-returns-value]
        attrs=ATTRS,
    )
    assert calls == []
    with pytest.raises(StoreExistsError, match=r"pred/a.*--overwrite"):
        d.layer_writer("pred/a", np.float16, attrs={**ATTRS, "run": "r2"})
    with pytest.raises(StoreExistsError, match="--overwrite"):
        d.layer_writer("pred/a", np.float32, attrs=ATTRS)
    other = _values(d, seed=1)
    d = write_layer(
        d,
        "pred/a",
        np.float16,
        lambda r: other[r.start : r.stop],
        attrs={**ATTRS, "run": "r2"},
        overwrite=True,
    )
    assert d.layer_info("pred/a")["attrs"]["run"] == "r2"
    assert np.array_equal(d.read("pred/a", 3), other[3])


def test_remove_layer_manifest_first_then_files(filled_store: Store) -> None:
    d = _write(filled_store.domain("fake"), _values(filled_store.domain("fake")))
    root = Path(filled_store.url)
    assert (root / "arrays.zarr/fake/pred/a").exists() and (
        root / "layers/fake/pred/a.json"
    ).exists()
    d = d.remove_layer("pred/a")
    assert (
        d.layers == ()
        and "layers" not in json.loads((root / "dst.json").read_text())["domains"]["fake"]
    )
    assert not (root / "arrays.zarr/fake/pred/a").exists()
    assert not (root / "layers/fake/pred/a.json").exists()
    with pytest.raises(KeyError):
        d.read("pred/a", 0)
    with pytest.raises(UsageError, match="no layer"):
        d.remove_layer("pred/a")
    assert validate_store(filled_store.url, deep=True) == []
    # removing the domain removes its layers' files too
    d = _write(d, _values(d))
    filled_store.remove_domain("fake")
    assert not (root / "layers/fake").exists()


@pytest.mark.parametrize(
    "name", ["pred", "pred/", "pred/a/b", "seg/other", "masks/../x", "depth", "image", "foo/x"]
)
def test_bad_layer_names_are_usage_errors(filled_store: Store, name: str) -> None:
    with pytest.raises(UsageError, match="layer name"):
        filled_store.domain("fake").layer_writer(name, np.uint8, attrs={})


def test_default_dtypes() -> None:
    assert default_layer_dtype("pred/x") == np.float16
    assert default_layer_dtype("masks/motion") == np.uint8
    assert default_layer_dtype("seg/semantic") == np.uint8
    assert default_layer_dtype("seg/instance") == np.uint16
    assert check_layer_name("masks/motion.v2") == "masks/motion.v2"


def test_write_shard_refuses_bad_blocks(filled_store: Store) -> None:
    d = filled_store.domain("fake")
    w = d.layer_writer("pred/a", np.float16, attrs=ATTRS)
    assert w.shard_range(2) == range(8, 10)
    with pytest.raises(ShapeError, match=r"\(4, 24, 48\)"):
        w.write_shard(0, np.zeros((4, 24, 47), np.float16))
    bad = np.zeros((4, 24, 48), np.float32)
    bad[2, 3, 4] = np.nan
    with pytest.raises(InvalidValueError, match=r"frame 2 \(fake/seq0/0000000002\).*NaN"):
        w.write_shard(0, bad)
    big = np.full((4, 24, 48), 1e6, np.float32)  # finite as float32, inf as float16
    with pytest.raises(InvalidValueError, match="NaN/inf"):
        w.write_shard(0, big)
    m = d.layer_writer("masks/m", np.uint8, attrs={})
    with pytest.raises(InvalidValueError, match="outside uint8"):
        m.write_shard(0, np.full((4, 24, 48), 256, np.int64))
    with pytest.raises(StoreError, match="not written yet"):
        m.commit()
    assert m.pending_shards() == [0, 1, 2]  # nothing was marked committed by a refused block


def _kill_after(url: str, line: str) -> None:
    with subprocess.Popen(
        [sys.executable, str(CHILD), url], stdout=subprocess.PIPE, text=True
    ) as proc:
        assert proc.stdout is not None
        for out in proc.stdout:
            if out.strip() == line:
                proc.send_signal(signal.SIGKILL)
                break
        proc.wait()
    assert proc.returncode == -signal.SIGKILL


def _uninterrupted(url: str) -> None:
    """What kill_layer_writer.py writes, in this process and without a kill."""
    from dstdata.store import create_store, spec_for_frames, write_frames
    from dstdata.testing import make_frames

    frames = make_frames(24, sequences=3, size=(32, 16))
    d = write_frames(create_store(url), "d", frames, spec=spec_for_frames(frames, shard_frames=3))
    values = np.random.default_rng(7).uniform(0, 80, (24, 16, 32)).astype(np.float16)
    w = d.layer_writer("pred/k", np.float16, attrs={"producer": "kill_layer_writer"})
    for shard in w.pending_shards():
        w.write_shard(shard, values[w.shard_range(shard).start : w.shard_range(shard).stop])
    w.commit({"frames": 24})


@pytest.mark.parametrize("kill_at", ["start 4"])  # after shards 0..3 committed
def test_sigkill_mid_layer_then_resume_equals_uninterrupted(tmp_path: Path, kill_at: str) -> None:
    ref, url = str(tmp_path / "ref"), str(tmp_path / "killed")
    _uninterrupted(ref)
    _kill_after(url, kill_at)
    d = open_store(url).domain("d")
    assert d.layers == ()  # not committed: the manifest does not list it
    # an unfinished layer leaves a valid store: one warning, no error
    (warn,) = validate_store(url, deep=True)
    assert (warn.severity, warn.check, warn.domain, warn.field) == (
        "warning",
        "layer-incomplete",
        "d",
        "pred/k",
    )
    assert warn.value == ("4 of 8 shards committed" if kill_at == "start 4" else warn.value)
    out = subprocess.run(
        [sys.executable, str(CHILD), url], check=True, capture_output=True, text=True
    ).stdout
    started = [int(x.split()[1]) for x in out.splitlines() if x.startswith("start")]
    if kill_at == "start 4":
        assert started[0] == 4  # shards 0..3 were committed before the kill and are kept
    a, b = open_store(ref).domain("d"), open_store(url).domain("d")
    assert a.layer_info("pred/k") == {**b.layer_info("pred/k")}
    assert a.layer_sidecar("pred/k") == b.layer_sidecar("pred/k")
    assert np.array_equal(a.array("pred/k")[:], b.array("pred/k")[:])
    assert validate_store(url, deep=True) == []
    assert not (Path(url) / "layer-staging").exists()


def _layer_store(filled_store: Store) -> tuple[Domain, Path]:
    d = _write(filled_store.domain("fake"), _values(filled_store.domain("fake")))
    return d, Path(filled_store.url)


def test_validate_catches_a_changed_frame_only_under_deep(filled_store: Store) -> None:
    _, root = _layer_store(filled_store)
    arr = zarr.open_group(root / "arrays.zarr", mode="r+")["fake/pred/a"]
    frame = arr[6]
    frame[0, 0] += 1
    arr[6] = frame
    assert validate_store(filled_store.url) == []
    (f,) = validate_store(filled_store.url, deep=True)
    assert (f.check, f.domain, f.field, f.index, f.frame_key) == (
        "layer-checksum",
        "fake",
        "pred/a",
        6,
        "fake/seq1/0000000006",
    )


def test_validate_catches_nan_in_a_float_layer(filled_store: Store) -> None:
    _, root = _layer_store(filled_store)
    arr = zarr.open_group(root / "arrays.zarr", mode="r+")["fake/pred/a"]
    frame = arr[2]
    frame[3, 4] = np.nan
    arr[2] = frame
    found = validate_store(filled_store.url)
    assert [(f.check, f.field, f.index, f.value) for f in found] == [
        ("layer", "pred/a", 2, "1 NaN/inf pixels")
    ]
    assert found[0].frame_key == "fake/seq0/0000000002"


def test_validate_catches_a_layer_of_the_wrong_shape(filled_store: Store) -> None:
    _, root = _layer_store(filled_store)
    arr = zarr.open_group(root / "arrays.zarr", mode="r+")["fake/pred/a"]
    arr.resize((9, 24, 48))
    (f,) = validate_store(filled_store.url)
    assert (f.check, f.field, f.value) == ("layer", "pred/a", "(9, 24, 48) float16")
    assert "(10, 24, 48) float16" in f.expected


def test_validate_catches_a_bad_manifest_entry_and_a_tampered_sidecar(filled_store: Store) -> None:
    _, root = _layer_store(filled_store)
    side = root / "layers/fake/pred/a.json"
    side.write_text(side.read_text().replace('"report": null', '"report": 1'))
    (f,) = validate_store(filled_store.url, deep=True)
    assert (f.check, f.field) == ("layer", "pred/a.sidecar_sha256")
    m = json.loads((root / "dst.json").read_text())
    del m["domains"]["fake"]["layers"]["pred/a"]["sidecar_sha256"]
    (root / "dst.json").write_text(json.dumps(m))
    found = validate_store(filled_store.url)
    assert [f.check for f in found] == ["manifest-schema"]
    assert "sidecar_sha256" in str(found[0].value)


def test_fsspec_memory_store_and_shards_in_any_order(memory_url: str) -> None:
    from dstdata.store import create_store, spec_for_frames, write_frames
    from dstdata.testing import make_frames

    frames = make_frames(6, size=(16, 8))
    d = write_frames(
        create_store(memory_url), "d", frames, spec=spec_for_frames(frames, shard_frames=4)
    )
    v = np.arange(6 * 8 * 16, dtype=np.uint16).reshape(6, 8, 16)
    w = d.layer_writer("seg/instance", np.uint16, attrs={"x": 1})
    w.write_shard(1, v[4:6])  # the last shard first, as a second worker would
    assert w.pending_shards() == [0]
    # a second writer (another process) sees the same plan and the committed shard
    w2 = open_store(memory_url).domain("d").layer_writer("seg/instance", "uint16", attrs={"x": 1})
    assert not w2.done and w2.pending_shards() == [0]
    w2.write_shard(0, v[0:4])
    d = w2.commit()
    assert d.layers == ("seg/instance",)
    assert np.array_equal(open_store(memory_url).domain("d").array("seg/instance")[:], v)
    assert validate_store(memory_url, deep=True) == []


def test_a_live_writer_holds_the_layer_and_a_killed_one_is_taken_over(tmp_path: Path) -> None:
    from dstdata.errors import LeaseHeldError

    url = str(tmp_path / "s")
    with subprocess.Popen(
        [sys.executable, str(CHILD), url, "hold"], stdout=subprocess.PIPE, text=True
    ) as proc:
        assert proc.stdout is not None and proc.stdout.readline().strip() == "holding"
        d = open_store(url).domain("d")
        with pytest.raises(LeaseHeldError, match="pred/k"):
            d.layer_writer("pred/k", np.float16, attrs={"producer": "kill_layer_writer"})
        with pytest.raises(LeaseHeldError):
            d.remove_layer("pred/k")  # its files are not ours to delete
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    w = d.layer_writer("pred/k", np.float16, attrs={"producer": "kill_layer_writer"})
    assert w.pending_shards() == list(range(8))  # the dead writer's stale lease is taken over


def test_staging_left_after_a_commit_is_not_incomplete_and_is_cleaned(filled_store: Store) -> None:
    d = _write(filled_store.domain("fake"), _values(filled_store.domain("fake")))
    left = Path(filled_store.url) / "layer-staging/fake/pred/a"
    (left / "shards").mkdir(parents=True)  # as if killed after the manifest, before cleanup
    (left / "plan.json").write_text("{}")
    assert validate_store(filled_store.url, deep=True) == []
    assert d.layer_writer("pred/a", np.float16, attrs=ATTRS).done
    assert not (Path(filled_store.url) / "layer-staging").exists()
