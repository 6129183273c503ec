"""Each validate check against a store broken in exactly that way."""

from __future__ import annotations

import io
import json
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq
import pytest
import zarr

from dstdata.store import Store, spec_for_frames, write_frames
from dstdata.store._fs import sha256_hex
from dstdata.testing import make_frame, make_frames
from dstdata.types import Intrinsics
from dstdata.validate import Finding, validate_store


def _errors(url: str, **kw: object) -> list[Finding]:
    return [f for f in validate_store(url, **kw) if f.severity == "error"]


def _manifest(store: Store) -> Path:
    return Path(store.url) / "dst.json"


def rewrite_table(store: Store, name: str, fn: Callable[[pa.Table], pa.Table]) -> None:
    """Replace a domain's table by ``fn(table)`` and keep the manifest's sha256 in step, so
    only the table content is broken."""
    path = Path(store.url) / "tables" / f"{name}.parquet"
    table = fn(pq.read_table(path))
    buf = io.BytesIO()
    pq.write_table(table, buf)
    path.write_bytes(buf.getvalue())
    m = json.loads(_manifest(store).read_text())
    m["domains"][name]["table_sha256"] = sha256_hex(buf.getvalue())
    _manifest(store).write_text(json.dumps(m))


def set_cell(column: str, index: int, value: object) -> Callable[[pa.Table], pa.Table]:
    def fn(t: pa.Table) -> pa.Table:
        values = t.column(column).to_pylist()
        values[index] = value
        i = t.schema.get_field_index(column)
        return t.set_column(i, t.schema.field(i), pa.array(values, type=t.schema.field(i).type))

    return fn


def test_clean_store_has_no_findings(filled_store: Store) -> None:
    assert validate_store(filled_store.url, deep=True) == []


def test_missing_manifest(filled_store: Store) -> None:
    _manifest(filled_store).unlink()
    (f,) = validate_store(filled_store.url)
    assert (f.check, f.field, f.value) == ("manifest", "dst.json", "missing")


def test_manifest_schema_violation(filled_store: Store) -> None:
    m = json.loads(_manifest(filled_store).read_text())
    del m["domains"]["fake"]["table_sha256"]
    m["domains"]["fake"]["n_frames"] = -1
    _manifest(filled_store).write_text(json.dumps(m))
    found = _errors(filled_store.url)
    assert {f.check for f in found} == {"manifest-schema"}
    text = " ".join(str(f.value) for f in found)
    assert "'table_sha256' is a required property" in text and "domains/fake/n_frames" in text


def test_unknown_format_version(filled_store: Store) -> None:
    m = json.loads(_manifest(filled_store).read_text())
    m["format_version"] = 99
    _manifest(filled_store).write_text(json.dumps(m))
    (f,) = validate_store(filled_store.url)
    assert f.check == "manifest" and "version 99 is not supported" in f.value


def test_table_changed_behind_the_manifest(filled_store: Store) -> None:
    path = Path(filled_store.url) / "tables" / "fake.parquet"
    t = pq.read_table(path)
    pq.write_table(t.slice(0, 10), path, compression="gzip")  # same rows, other bytes
    (f,) = _errors(filled_store.url)
    assert (f.check, f.field) == ("table", "table_sha256")


def test_missing_column_and_wrong_type(filled_store: Store) -> None:
    rewrite_table(filled_store, "fake", lambda t: t.drop_columns(["fov_y_deg"]))
    (f,) = _errors(filled_store.url)
    assert (f.check, f.field, f.value) == ("schema", "fov_y_deg", "missing")
    rewrite_table(filled_store, "fake", lambda t: t.set_column(
        t.schema.get_field_index("width"), "width", pc.cast(t.column("width"), pa.float64())))
    found = _errors(filled_store.url)
    assert ("schema", "width", "double") in {(f.check, f.field, f.value) for f in found}


def test_row_count_and_index(filled_store: Store) -> None:
    rewrite_table(filled_store, "fake", set_cell("index", 3, 7))
    (f,) = _errors(filled_store.url)
    assert (f.check, f.index, f.field, f.value) == ("table", 3, "index", 7)
    assert f.frame_key == "fake/seq0/0000000003"
    rewrite_table(filled_store, "fake", lambda t: t.slice(0, 9))
    (f,) = _errors(filled_store.url)
    assert (f.check, f.field, f.value) == ("table", "rows", 9)


def test_array_missing_or_misshapen(filled_store: Store) -> None:
    root = zarr.open_group(str(Path(filled_store.url) / "arrays.zarr"), mode="a")
    root["fake/semantic"].resize((9, 24, 48))
    (f,) = _errors(filled_store.url)
    assert (f.check, f.field) == ("arrays", "semantic") and "(9, 24, 48)" in f.value
    del root["fake/semantic"]
    (f,) = _errors(filled_store.url)
    assert (f.check, f.field, f.value) == ("arrays", "semantic", "missing")


@pytest.mark.parametrize(
    ("column", "value", "check", "severity"),
    [
        ("fx", -5.0, "intrinsics", "error"),
        ("fy", 0.0, "intrinsics", "error"),
        ("cx", 60.0, "intrinsics", "error"),  # image is 48 wide: outside [-0.5, 47.5]
        ("cy", -3.0, "intrinsics", "error"),
        ("fov_x_deg", 10.0, "fov", "error"),
        ("width", 64, "size", "error"),  # wider than the 48 px canvas
    ],
)
def test_per_frame_intrinsics(filled_store: Store, column: str, value: float, check: str,
                              severity: str) -> None:
    rewrite_table(filled_store, "fake", set_cell(column, 4, value))
    found = [f for f in validate_store(filled_store.url) if f.check == check]
    assert found, validate_store(filled_store.url)
    f = found[0]
    assert (f.index, f.field, f.severity) == (4, column if check != "size" else "width×height",
                                              severity)
    assert f.frame_key == "fake/seq0/0000000004" and f.expected


def test_aspect_ratio_is_a_warning_and_constant_k_is_flagged(store: Store) -> None:
    frames = make_frames(4)
    k = frames[0].intrinsics
    odd = Intrinsics(k.fx, k.fx * 1.2, k.cx, k.cy, k.width, k.height)
    from dataclasses import replace

    frames[2] = replace(frames[2], intrinsics=odd)
    write_frames(store, "d", frames)
    found = validate_store(store.url)
    assert {(f.check, f.index, f.severity) for f in found} == {
        ("intrinsics", 2, "warning"),
        ("intrinsics-constant", 2, "warning"),
    }
    # fov is consistent, so nothing fails
    assert _errors(store.url) == []


def test_derived_domain_k_must_equal_canvas(store: Store) -> None:
    frames = make_frames(3)
    k = frames[0].intrinsics
    attrs = {"kind": "derived", "method": "fov",
             "canvas_K": {"fx": k.fx, "fy": k.fy, "cx": k.cx, "cy": k.cy}}
    write_frames(store, "adj", frames, spec=spec_for_frames(frames, attrs=attrs))
    assert _errors(store.url) == []
    rewrite_table(store, "adj", set_cell("cx", 1, k.cx + 1e-9))
    found = [f for f in _errors(store.url) if f.check == "canvas"]
    assert [(f.index, f.field) for f in found] == [(1, "cx")]


@pytest.mark.parametrize(
    ("value", "what"), [(np.nan, "NaN/inf"), (-1.0, "negative"), (500.0, "cap")]
)
def test_depth_values(store: Store, value: float, what: str) -> None:
    frames = make_frames(4)
    write_frames(store, "d", frames, spec=spec_for_frames(frames, attrs={"depth_cap_m": 80.0}))
    arr = zarr.open_group(str(Path(store.url) / "arrays.zarr"), mode="a")["d/depth"]
    plane = arr[2]
    plane[plane > 0] = value  # keep the valid count unchanged for NaN / cap cases
    arr[2] = plane
    found = [f for f in _errors(store.url) if f.field == "depth"]
    assert [f.index for f in found] == [2]
    assert what in str(found[0].value) + found[0].expected


def test_depth_valid_count(filled_store: Store) -> None:
    rewrite_table(filled_store, "fake", set_cell("depth_valid_count", 1, 5))
    (f,) = _errors(filled_store.url)
    assert (f.check, f.index, f.field, f.value) == ("depth", 1, "depth_valid_count", 5)


def test_neighbour_across_sequences_and_time(filled_store: Store) -> None:
    rewrite_table(filled_store, "fake", set_cell("next", 4, 5))  # 4 ends seq0, 5 starts seq1
    found = [f for f in _errors(filled_store.url) if f.check == "neighbours"]
    assert (found[0].index, found[0].field) == (4, "next")
    assert "sequence 'seq0'" in found[0].expected
    rewrite_table(filled_store, "fake", set_cell("next", 4, -1))
    rewrite_table(filled_store, "fake", set_cell("timestamp_us", 2, 0))
    found = [f for f in _errors(filled_store.url) if f.check == "neighbours"]
    assert {(f.index, f.field) for f in found} >= {(1, "next"), (2, "prev")}
    assert any("later timestamp" in f.expected for f in found)


def test_deep_recomputes_checksums(filled_store: Store) -> None:
    arr = zarr.open_group(str(Path(filled_store.url) / "arrays.zarr"), mode="a")["fake/image"]
    img = arr[6]
    img[0, 0, 0] ^= 1
    arr[6] = img
    assert _errors(filled_store.url) == []  # shallow validation does not read images
    (f,) = _errors(filled_store.url, deep=True)
    assert (f.check, f.index, f.field) == ("checksum", 6, "checksum")


def test_neighbours_must_be_reciprocal(filled_store: Store) -> None:
    # frame 3's prev → 1: same sequence, earlier, in range — only the reciprocity is wrong
    # (frame 1's next is 2, not 3); and frame 2's next (3) no longer points back
    rewrite_table(filled_store, "fake", set_cell("prev", 3, 1))
    found = {(f.index, f.field, f.value): f for f in _errors(filled_store.url)
             if f.check == "neighbours"}
    assert set(found) == {(3, "prev", 1), (2, "next", 3)}
    assert "whose next is 3" in found[3, "prev", 1].expected


def test_neighbours_must_be_reciprocal_forward(filled_store: Store) -> None:
    rewrite_table(filled_store, "fake", set_cell("next", 5, 7))  # 5, 7 both in seq1
    found = {(f.index, f.field, f.value) for f in _errors(filled_store.url)
             if f.check == "neighbours"}
    assert found == {(5, "next", 7), (6, "prev", 5)}


@pytest.mark.parametrize(
    ("column", "value", "bad"),
    [
        # the image is 48×24 px and covers [-0.5, 47.5] × [-0.5, 23.5] (centres at integers)
        ("cx", -0.5, False),
        ("cx", -0.5 - 1e-6, True),
        ("cx", 47.5, False),
        ("cx", 47.5 + 1e-6, True),
        ("cy", -0.5, False),
        ("cy", -0.5 - 1e-6, True),
        ("cy", 23.5, False),
        ("cy", 23.5 + 1e-6, True),
    ],
)
def test_principal_point_bounds_are_the_image_extent(
    filled_store: Store, column: str, value: float, bad: bool
) -> None:
    d = filled_store.domain("fake")
    assert (int(d.frames.column("width")[4].as_py()), int(d.frames.column("height")[4].as_py())) \
        == (48, 24)
    rewrite_table(filled_store, "fake", set_cell(column, 4, value))
    found = [(f.index, f.field) for f in _errors(filled_store.url) if f.check == "intrinsics"]
    assert found == ([(4, column)] if bad else [])


def _distorted_store(store: Store) -> Store:
    from dstdata.types import Distortion

    k = Intrinsics(40.0, 40.0, 23.5, 11.5, 48, 24,
                   Distortion("radtan", (-0.2, 0.05, 0.001, 0.0, 0.0)))
    frames = [make_frame(i, intrinsics=k) for i in range(6)]
    write_frames(store, "lens", frames, spec=spec_for_frames(frames, shard_frames=4))
    return store


@pytest.mark.parametrize(("column", "value", "field", "text"), [
    ("distortion", [-0.2, float("nan"), 0.0, 0.0, 0.0], "distortion", "k2=nan"),
    ("distortion", [-0.2, 0.05], "distortion", "5 coefficients"),
    ("distortion", [-0.9, 0.0, 0.0, 0.0, 0.0], "distortion", "monotonic over the whole image"),
    ("distortion_model", "fisheye", "distortion_model", "one of"),
])
def test_distortion_coefficients(store: Store, column: str, value: object, field: str,
                                 text: str) -> None:
    _distorted_store(store)
    assert _errors(store.url, deep=True) == []  # a distorted native domain is fine
    rewrite_table(store, "lens", set_cell(column, 3, value))
    found = [f for f in _errors(store.url) if f.check == "distortion"]
    assert [(f.index, f.field) for f in found] == [(3, field)], found
    assert text in str(found[0]) and found[0].frame_key == "fake/seq0/0000000003"
    assert found[0].fix


def test_tables_without_the_distortion_columns_read_as_pinhole(filled_store: Store) -> None:
    """Stores written before the lens model existed: no schema finding, pinhole frames."""
    rewrite_table(filled_store, "fake",
                  lambda t: t.drop_columns(["distortion_model", "distortion"]))
    assert validate_store(filled_store.url, deep=True) == []
    from dstdata.store import open_store

    assert open_store(filled_store.url).domain("fake").intrinsics(2).is_pinhole
