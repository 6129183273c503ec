"""The DDAD adapter on the real DGP sample in ``../shared/realdata/ddad_dgp`` (dgp's
``scene_01``: three samples, CAMERA_01/05/06 + LIDAR, 1936×1216 JPEGs).  Skips when absent.

Checked: K equals the calibration record exactly; ``world_T_camera`` equals the datum pose
exactly (and an independent hand conversion of its quaternion); the datum pose is the sensor
pose (``world_T_lidar · extrinsic``); the depth map equals an independent projection (hand
quaternions, own z-buffer); it has thousands of points, all within (0, 200] m; plausibility:
the road recedes (lower image rows nearer than the rows around the horizon) and, for the
front camera, ground points in the bottom rows lie one camera height below the camera.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from dstdata.camera import backproject
from dstdata.ingest import ingest
from dstdata.sources import SourceOptions
from dstdata.sources.ddad import DdadSource
from dstdata.store import Store
from dstdata.types import Frame, Pose
from dstdata.validate import validate_store

REAL = Path(__file__).resolve().parents[2].parent / "shared" / "realdata" / "ddad_dgp"
pytestmark = pytest.mark.skipif(not REAL.is_dir(), reason=(
    f"real DDAD sample absent ({REAL}): the DDAD adapter goes unchecked against real DGP "
    "files (K, poses, quaternions, LiDAR depth on real images)"
))
CAMERAS = ("CAMERA_01", "CAMERA_05", "CAMERA_06")


def hand_matrix(p: dict[str, Any]) -> np.ndarray:
    """DGP pose → 4×4, quaternion (qw, qx, qy, qz) expanded by hand."""
    q = p["rotation"]
    w, x, y, z = q["qw"], q["qx"], q["qy"], q["qz"]
    n = math.sqrt(w * w + x * x + y * y + z * z)
    w, x, y, z = w / n, x / n, y / n, z / n
    m = np.eye(4)
    m[:3, :3] = [
        [w * w + x * x - y * y - z * z, 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), w * w - x * x + y * y - z * z, 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), w * w - x * x - y * y + z * z],
    ]
    t = p["translation"]
    m[:3, 3] = [t["x"], t["y"], t["z"]]
    return m


@pytest.fixture(scope="module")
def real() -> dict[str, Any]:
    """The sample's JSON records, read with plain ``json``."""
    scene_file = next((REAL / "scene_01").glob("scene_*.json"))
    scene = json.loads(scene_file.read_text())
    (calib_file,) = (REAL / "scene_01" / "calibration").glob("*.json")
    return {"scene": scene, "calib": json.loads(calib_file.read_text()),
            "by_key": {d["key"]: d for d in scene["data"]}}


@pytest.fixture(scope="module")
def frames() -> dict[str, list[Frame]]:
    out = {}
    for cam in CAMERAS:
        src = DdadSource(REAL, SourceOptions(camera=cam.lower()))
        out[cam] = [src.load(r) for r in src.plan()]
    return out


def test_ingest_validates(tmp_path: Path) -> None:
    """Also issue 19's real-sample checks of the ``source`` image codec (DDAD's default):
    the image array is the JPEG files' size, every frame decodes to Pillow's decode of its
    file, validate --deep passes, a flipped byte in one stored JPEG is a CorruptStoreError
    naming the frame, and ``repair`` (from the recorded dataset root) restores it bit for
    bit."""
    import struct

    from PIL import Image

    from dstdata.errors import CorruptStoreError
    from dstdata.repair import repair_domain
    from dstdata.store import open_store
    from dstdata.store.reading import shard_file

    store = Store.create(tmp_path / "s")
    res = ingest(DdadSource(REAL, SourceOptions(camera="CAMERA_01")), store, "front")
    assert res.frames == 3  # scene_01 is listed under train and val: ingested once
    assert validate_store(store.url, deep=True) == []
    d = store.domain("front")
    assert d.codec("image") == "source"
    jpegs = [REAL / d.row(i)["source_files"][0] for i in range(3)]
    stored = sum(p.stat().st_size for p in (tmp_path / "s/arrays.zarr/front/image").rglob("*")
                 if p.is_file() and p.name != "zarr.json")
    assert stored <= 1.05 * sum(p.stat().st_size for p in jpegs)
    for i, jpg in enumerate(jpegs):
        assert d.read_stored("image", i) == jpg.read_bytes()
        np.testing.assert_array_equal(d.read("image", i),
                                      np.asarray(Image.open(jpg).convert("RGB")))
    shard = tmp_path / "s" / shard_file(d, "image", 1)
    original = shard.read_bytes()
    off, n = struct.unpack_from("<QQ", original[-(16 * 3 + 4) : -4], 16)
    damaged = bytearray(original)
    damaged[off + n // 2] ^= 0x10
    shard.write_bytes(bytes(damaged))
    with pytest.raises(CorruptStoreError, match=r"frame 1 [(]ddad/") as info:
        open_store(store.url).domain("front").read("image", 1)
    assert info.value.index == 1
    out = repair_domain(open_store(store.url), "front")  # reopens the recorded DDAD root
    assert (out.frames, out.remaining) == ([1], [])
    assert shard.read_bytes() == original

    t = store.domain("front").frames.to_pylist()
    assert [r["split"] for r in t] == ["train"] * 3
    assert [r["frame_key"] for r in t] == ["15569195938415230", "15569195939415230",
                                           "15569195940415242"]  # = file stems = id.timestamp
    assert [r["prev"] for r in t] == [-1, 0, 1]


@pytest.mark.parametrize("cam", CAMERAS)
def test_intrinsics_and_poses_are_the_records(cam: str, real: dict[str, Any],
                                              frames: dict[str, list[Frame]]) -> None:
    calib = real["calib"]
    i = calib["names"].index(cam)
    k = calib["intrinsics"][i]
    ext = hand_matrix(calib["extrinsics"][i])
    samples = real["scene"]["samples"]
    for f, sample in zip(frames[cam], samples, strict=True):
        assert (f.intrinsics.fx, f.intrinsics.fy, f.intrinsics.cx, f.intrinsics.cy) == (
            k["fx"], k["fy"], k["cx"], k["cy"])
        assert f.intrinsics.size == (1936, 1216) and f.image.shape == (1216, 1936, 3)
        datums = {real["by_key"][key]["id"]["name"]: real["by_key"][key]
                  for key in sample["datum_keys"]}
        p = datums[cam]["datum"]["image"]["pose"]
        q, t = p["rotation"], p["translation"]
        exact = Pose.from_quat_wxyz([q["qw"], q["qx"], q["qy"], q["qz"]],
                                    [t["x"], t["y"], t["z"]])
        assert f.world_T_camera == exact
        assert f.world_T_camera is not None
        np.testing.assert_allclose(f.world_T_camera.matrix, hand_matrix(p), rtol=0, atol=1e-12)
        # The datum pose is the sensor's world pose: world_T_lidar · vehicle_T_camera.  (This
        # vehicle is standing still, so the ~0.2 s between LiDAR and camera does not show.)
        w_l = hand_matrix(datums["LIDAR"]["datum"]["point_cloud"]["pose"])
        np.testing.assert_allclose(w_l @ ext, hand_matrix(p), atol=2e-6)
        assert f.camera_height_m == calib["extrinsics"][i]["translation"]["z"]
        assert Path(f.source_files[0]).stem == f.frame_key == str(f.timestamp_us)


@pytest.mark.parametrize("cam", CAMERAS)
def test_lidar_depth_is_on_the_image_and_plausible(cam: str, real: dict[str, Any],
                                                   frames: dict[str, list[Frame]]) -> None:
    calib = real["calib"]
    k = calib["intrinsics"][calib["names"].index(cam)]
    for f, sample in zip(frames[cam], real["scene"]["samples"], strict=True):
        d = f.depth
        assert d is not None
        datums = {real["by_key"][key]["id"]["name"]: real["by_key"][key]
                  for key in sample["datum_keys"]}
        pc = datums["LIDAR"]["datum"]["point_cloud"]
        pts = np.load(REAL / "scene_01" / pc["filename"])["data"]
        assert pts.dtype == np.float64 and pts.shape[1] == 4  # X, Y, Z, INTENSITY
        # Independent projection: hand quaternions, K from the record, own z-buffer.
        w_l = hand_matrix(pc["pose"])
        w_c = hand_matrix(datums[cam]["datum"]["image"]["pose"])
        c = (pts[:, :3] @ w_l[:3, :3].T + w_l[:3, 3] - w_c[:3, 3]) @ w_c[:3, :3]
        c = c[(c[:, 2] > 1e-3) & (c[:, 2] <= 200)]
        col = np.floor(k["fx"] * c[:, 0] / c[:, 2] + k["cx"] + 0.5).astype(int)
        row = np.floor(k["fy"] * c[:, 1] / c[:, 2] + k["cy"] + 0.5).astype(int)
        inside = (col >= 0) & (col < 1936) & (row >= 0) & (row < 1216)
        own = np.zeros_like(d)
        order = np.argsort(-c[inside, 2], kind="stable")
        own[row[inside][order], col[inside][order]] = c[inside, 2][order]
        np.testing.assert_allclose(d, own, rtol=1e-6, atol=0)

        rows, cols = np.nonzero(d)
        z = d[rows, cols]
        assert len(z) > 3000  # ~4.8k (CAMERA_01) to ~10k (side cameras) of ~40k points
        assert z.min() > 0 and z.max() < 250
        h = f.intrinsics.height
        low, mid = rows >= 0.75 * h, (rows >= 0.25 * h) & (rows < 0.5 * h)
        assert np.median(z[low]) < 0.5 * np.median(z[mid])  # the road recedes to the horizon
        if cam == "CAMERA_01":
            # Ground under the front camera: bottom-quarter points lie ~one camera height
            # below it (camera y is down).  Measured: median 1.38 m vs extrinsic z 1.355 m.
            xyz = backproject(f.intrinsics, np.stack([cols, rows], 1)[low], z[low])
            assert f.camera_height_m is not None
            assert abs(np.median(xyz[:, 1]) - f.camera_height_m) < 0.1
