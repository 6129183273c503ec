"""Frames ↔ table rows, and the per-frame content checksum."""

from __future__ import annotations

import hashlib
from collections.abc import Mapping
from typing import Any

import numpy as np
import pyarrow as pa
from numpy.typing import NDArray

from dstdata.types import Distortion, Frame, Intrinsics, Pose

__all__ = ["frame_checksum", "frame_row", "link_neighbours", "row_distortion", "row_intrinsics",
           "row_pose"]


def frame_checksum(arrays: Mapping[str, Any]) -> str:
    """sha256 over each array's stored bytes, arrays taken in name order: a plane's C-order
    bytes, or for an image kept as an image file the file's bytes."""
    h = hashlib.sha256()
    for name in sorted(arrays):
        h.update(name.encode())
        value = arrays[name]
        if isinstance(value, bytes | bytearray | memoryview):
            h.update(value)
        else:
            h.update(np.ascontiguousarray(value).data)  # no copy of a contiguous plane
    return h.hexdigest()


def frame_row(
    frame: Frame, *, index: int, checksum: str, extra: Mapping[str, Any] | None = None
) -> dict[str, Any]:
    """The frames-table row of ``frame`` stored at ``index`` (prev/next filled at commit)."""
    k = frame.intrinsics
    depth_valid = 0 if frame.depth is None else int(np.count_nonzero(frame.depth))
    row: dict[str, Any] = {
        "index": index,
        "dataset": frame.dataset,
        "camera": frame.camera,
        "split": frame.split,
        "sequence": frame.sequence,
        "frame_key": frame.frame_key,
        "timestamp_us": int(frame.timestamp_us),
        "prev": -1,
        "next": -1,
        "width": k.width,
        "height": k.height,
        "fx": k.fx,
        "fy": k.fy,
        "cx": k.cx,
        "cy": k.cy,
        "fov_x_deg": k.fov_x_deg,
        "fov_y_deg": k.fov_y_deg,
        "distortion_model": k.distortion.model,
        "distortion": list(k.distortion.coeffs),
        "camera_height_m": frame.camera_height_m,
        "world_T_camera": (
            None if frame.world_T_camera is None else frame.world_T_camera.matrix.ravel().tolist()
        ),
        "depth_kind": frame.depth_kind,
        "depth_valid_count": depth_valid,
        "source_files": list(frame.source_files),
        "checksum": checksum,
        "source_domain": None,
        "source_frame": None,
        "affine": None,
    }
    if extra:
        unknown = set(extra) - set(row)
        if unknown:
            raise KeyError(f"extra columns {sorted(unknown)} are not in the frames schema")
        row.update(extra)
    return row


def link_neighbours(table: pa.Table) -> pa.Table:
    """Fill ``prev``/``next``: within each (sequence, camera), frames ordered by timestamp."""
    n = table.num_rows
    prev = np.full(n, -1, dtype=np.int64)
    nxt = np.full(n, -1, dtype=np.int64)
    seq = table.column("sequence").to_pylist()
    cam = table.column("camera").to_pylist()
    ts = table.column("timestamp_us").to_numpy()
    groups: dict[tuple[str, str], list[int]] = {}
    for i, key in enumerate(zip(seq, cam, strict=True)):
        groups.setdefault(key, []).append(i)
    for members in groups.values():
        idx = np.asarray(members, dtype=np.int64)
        idx = idx[np.argsort(ts[idx], kind="stable")]
        prev[idx[1:]] = idx[:-1]
        nxt[idx[:-1]] = idx[1:]
    for name, values in (("prev", prev), ("next", nxt)):
        i = table.schema.get_field_index(name)
        table = table.set_column(i, table.schema.field(i), pa.array(values))
    return table


def row_distortion(row: Mapping[str, Any]) -> Distortion:
    """The lens model of a table row; tables written before the distortion columns existed
    (and rows without them) read as no distortion."""
    model = row.get("distortion_model") or "none"
    return Distortion(model, tuple(row.get("distortion") or ()))


def row_intrinsics(row: Mapping[str, Any]) -> Intrinsics:
    return Intrinsics(row["fx"], row["fy"], row["cx"], row["cy"], row["width"], row["height"],
                      row_distortion(row))


def row_pose(row: Mapping[str, Any]) -> Pose | None:
    m = row.get("world_T_camera")
    return None if m is None else Pose(np.asarray(m, dtype=np.float64).reshape(4, 4))


def row_frame(row: Mapping[str, Any], planes: Mapping[str, NDArray[Any]]) -> Frame:
    """The :class:`Frame` of table ``row`` and its whole-canvas ``planes`` (array name → plane),
    each plane cropped to the frame's real size; ``valid`` goes to ``extra``."""
    k = row_intrinsics(row)
    p = {n: v[: k.height, : k.width] for n, v in planes.items()}
    return Frame(
        image=p["image"],
        intrinsics=k,
        dataset=row["dataset"],
        sequence=row["sequence"],
        frame_key=row["frame_key"],
        camera=row["camera"],
        timestamp_us=row["timestamp_us"],
        depth=p.get("depth") if row["depth_kind"] != "none" else None,
        depth_kind=row["depth_kind"],
        semantic=p.get("semantic"),
        instance=p.get("instance"),
        motion=p.get("motion"),
        world_T_camera=row_pose(row),
        camera_height_m=row["camera_height_m"],
        split=row["split"],
        source_files=tuple(row["source_files"]),
        extra={"valid": p["valid"]} if "valid" in p else {},
    )
