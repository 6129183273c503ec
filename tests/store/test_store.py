import json
import multiprocessing as mp
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
import zarr

from dstdata.errors import (
    DomainNotFoundError,
    IncompleteStoreError,
    SchemaVersionError,
    ShapeError,
    StoreError,
    StoreExistsError,
)
from dstdata.store import DomainSpec, Store, create_store, open_store, spec_for_frames, write_frames
from dstdata.store.rows import frame_checksum
from dstdata.store.schema import frames_schema
from dstdata.testing import make_frame, make_frames


def test_round_trip_through_api(filled_store: Store) -> None:
    s = open_store(filled_store.url)
    assert s.domains == ("fake",)
    d = s.domain("fake")
    frames = make_frames(10, sequences=2, semantic=True)
    assert len(d) == 10
    for i, f in enumerate(frames):
        np.testing.assert_array_equal(d.read("image", i), f.image)
        np.testing.assert_array_equal(d.read("depth", i), f.depth)
        back = d.read_frame(i)
        assert back.name == f.name
        assert back.intrinsics == f.intrinsics
        assert back.world_T_camera == f.world_T_camera
        np.testing.assert_array_equal(back.semantic, f.semantic)
    t = d.frames
    assert t.schema.equals(frames_schema(), check_metadata=False)
    # prev/next linked inside each sequence only (5 frames each)
    assert t.column("prev").to_pylist() == [-1, 0, 1, 2, 3, -1, 5, 6, 7, 8]
    assert t.column("next").to_pylist() == [1, 2, 3, 4, -1, 6, 7, 8, 9, -1]


def test_plain_zarr_and_pyarrow_read_back_bit_exact(filled_store: Store) -> None:
    root = Path(filled_store.url)
    table = pq.read_table(root / "tables" / "fake.parquet")
    group = zarr.open_group(str(root / "arrays.zarr"), mode="r")
    frames = make_frames(10, sequences=2, semantic=True)
    image, depth = group["fake/image"], group["fake/depth"]
    assert image.shape == (10, 24, 48, 3) and image.dtype == np.uint8
    assert image.chunks == (1, 24, 48, 3) and image.shards == (4, 24, 48, 3)
    for i, f in enumerate(frames):
        assert image[i].tobytes() == f.image.tobytes()
        assert depth[i].tobytes() == f.depth.tobytes()
        arrays = {n: group[f"fake/{n}"][i] for n in ("depth", "image", "semantic")}
        assert table.column("checksum")[i].as_py() == frame_checksum(arrays)
    manifest = json.loads((root / "dst.json").read_text())
    assert manifest["format_version"] == 1
    assert manifest["domains"]["fake"]["arrays"]["depth"]["codec"] == "zstd-1"
    assert group["fake"].attrs["canvas_width"] == 48


def test_memory_url_store(memory_url: str) -> None:
    s = create_store(memory_url)
    frames = make_frames(5)
    write_frames(s, "m", frames, spec=spec_for_frames(frames, shard_frames=2))
    d = open_store(memory_url).domain("m")
    np.testing.assert_array_equal(d.read("image", 4), frames[4].image)
    assert d.frames.num_rows == 5


def test_frames_smaller_than_canvas_are_padded(store: Store) -> None:
    frames = [make_frame(0, size=(40, 20)), make_frame(1, size=(48, 24))]
    d = write_frames(store, "mixed", frames)
    assert d.canvas_size == (48, 24)
    full = d.read("image", 0)
    assert full.shape == (24, 48, 3)
    np.testing.assert_array_equal(full[:20, :40], frames[0].image)
    assert not full[20:].any() and not full[:, 40:].any()
    assert d.read_frame(0).image.shape == (20, 40, 3)


def test_unknown_format_version_names_both(store: Store) -> None:
    path = Path(store.url) / "dst.json"
    m = json.loads(path.read_text())
    m["format_version"] = 7
    path.write_text(json.dumps(m))
    msg = r"version 7 is not supported.*reads version\(s\) 1"
    with pytest.raises(SchemaVersionError, match=msg):
        open_store(store.url)


def test_existing_domain_needs_overwrite(filled_store: Store) -> None:
    frames = make_frames(3)
    with pytest.raises(StoreExistsError, match="domain 'fake' exists; pass overwrite"):
        write_frames(filled_store, "fake", frames)
    d = write_frames(filled_store, "fake", frames, overwrite=True)
    assert len(d) == 3
    assert len(open_store(filled_store.url).domain("fake")) == 3


def test_missing_domain_and_missing_store(tmp_path: Path, filled_store: Store) -> None:
    with pytest.raises(DomainNotFoundError, match=r"no domain 'nope'; the store has \['fake'\]"):
        filled_store.domain("nope")
    with pytest.raises(StoreError, match="no dst store here"):
        open_store(tmp_path / "nothing")


def test_resume_skips_committed_shards(store: Store) -> None:
    frames = make_frames(9)
    spec = spec_for_frames(frames, shard_frames=3)
    w = store.domain_writer("r", spec)
    w.write_shard(1, frames[3:6])
    assert w.pending_shards() == [0, 2]
    with pytest.raises(IncompleteStoreError, match="never committed"):
        store.domain("r")
    w2 = store.domain_writer("r", spec)  # a new process would do the same
    assert w2.pending_shards() == [0, 2]
    with pytest.raises(StoreError, match=r"shards \[0, 2\]"):
        w2.commit()
    w2.write_shard(0, frames[0:3])
    w2.write_shard(2, frames[6:9])
    d = w2.commit()
    np.testing.assert_array_equal(d.read("image", 4), frames[4].image)
    assert not (Path(store.url) / "staging" / "r").exists()


def test_resume_with_a_different_plan_is_refused(store: Store) -> None:
    frames = make_frames(6)
    w = store.domain_writer("r", spec_for_frames(frames, shard_frames=3))
    w.write_shard(0, frames[:3])
    with pytest.raises(StoreExistsError, match=r"different plan \(differs in \['shard_frames'\]\)"):
        store.domain_writer("r", spec_for_frames(frames, shard_frames=2))


def test_shard_of_wrong_length_and_oversized_frame(store: Store) -> None:
    frames = make_frames(4)
    w = store.domain_writer("x", spec_for_frames(frames, shard_frames=2))
    with pytest.raises(ShapeError, match=r"shard 1 holds frames 2\.\.3 \(2 frames\), got 1"):
        w.write_shard(1, frames[2:3])
    w2 = store.domain_writer(
        "y", DomainSpec(n_frames=1, canvas_width=10, canvas_height=10, arrays=("image",))
    )
    with pytest.raises(ShapeError, match="larger than the domain canvas 10x10"):
        w2.write_shard(0, frames[:1])


def _read_in_child(args: tuple[str, int]) -> str:
    url, i = args
    d = open_store(url).domain("fake")
    return frame_checksum({n: d.read(n, i) for n in d.array_names})


def test_reader_is_safe_from_several_processes(filled_store: Store) -> None:
    d = filled_store.domain("fake")
    expected = d.frames.column("checksum").to_pylist()
    ctx = mp.get_context("spawn")
    with ctx.Pool(2) as pool:
        got = pool.map(_read_in_child, [(filled_store.url, i) for i in range(10)])
    assert got == expected


def test_domain_pickles_by_reference(filled_store: Store) -> None:
    import pickle

    d = filled_store.domain("fake")
    d2 = pickle.loads(pickle.dumps(d))
    np.testing.assert_array_equal(d2.read("depth", 3), d.read("depth", 3))
