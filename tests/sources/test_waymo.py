"""The Waymo Open Dataset v2 reader on the synthetic layout, against the recording's truth and
against the format's own definitions (no official client installs here: it needs TensorFlow).

* the files carry the published component columns and Arrow types (v2/perception/*.py);
* K is converted from Waymo's edge-origin pixels (c_u − 0.5), the lens recorded as radtan;
  poses equal the recording's; the range image → point conversion (inclinations, azimuth,
  extrinsic, per-pixel poses) gives back the world's returns;
* our lens projection lands in the pixel Waymo's own projection (lidar_camera_projection,
  edge origin) names — and would not without the half-pixel conversion;
* depth is camera z and equals an independent projection of the recording's points; the
  devkit's Euclidean range would be off by percent away from the image centre;
* temporal neighbours stay within a segment; ``--depth projection``, ``--camera``,
  ``--split`` and ``--lidar-compensation none`` do what they say.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from dstdata.adjust import adjust_domain, canvas_from_domain
from dstdata.errors import UsageError
from dstdata.ingest import ingest
from dstdata.lidar import zbuffer
from dstdata.sources import SourceOptions, open_source
from dstdata.store import create_store
from dstdata.synth import SynthConfig, record
from dstdata.synth.recording import Recording
from dstdata.synth.writers import waymo as writer
from dstdata.validate import validate_store

CONFIG = SynthConfig(frames=3, sequences=2, size=(160, 106), seed=11,
                     cameras=("FRONT", "SIDE_LEFT"))


@pytest.fixture(scope="module")
def dataset(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[Recording]]:
    root = tmp_path_factory.mktemp("waymo")
    recordings = record("waymo", CONFIG)
    writer.write(recordings, root)
    return root, recordings


_T16 = pa.list_(pa.float64(), 16)
_RI = {"values": pa.list_(pa.float32()), "shape": pa.list_(pa.int32(), 3)}
#: The published definitions (waymo_open_dataset/v2/perception/*.py, v2/column_types.py).
PUBLISHED = {
    "camera_image": {
        "key.segment_context_name": pa.string(), "key.frame_timestamp_micros": pa.int64(),
        "key.camera_name": pa.int8(), "[CameraImageComponent].image": pa.binary(),
        "[CameraImageComponent].pose.transform": _T16,
        **{f"[CameraImageComponent].velocity.linear_velocity.{a}": pa.float32() for a in "xyz"},
        **{f"[CameraImageComponent].velocity.angular_velocity.{a}": pa.float64()
           for a in "xyz"},
        "[CameraImageComponent].pose_timestamp": pa.float64(),
        **{f"[CameraImageComponent].rolling_shutter_params.{n}": pa.float64()
           for n in ("shutter", "camera_trigger_time", "camera_readout_done_time")},
    },
    "camera_calibration": {
        "key.segment_context_name": pa.string(), "key.camera_name": pa.int8(),
        **{f"[CameraCalibrationComponent].intrinsic.{n}": pa.float64()
           for n in ("f_u", "f_v", "c_u", "c_v", "k1", "k2", "p1", "p2", "k3")},
        "[CameraCalibrationComponent].extrinsic.transform": _T16,
        "[CameraCalibrationComponent].width": pa.int32(),
        "[CameraCalibrationComponent].height": pa.int32(),
        "[CameraCalibrationComponent].rolling_shutter_direction": pa.int8(),
    },
    "lidar": {"key.segment_context_name": pa.string(), "key.frame_timestamp_micros": pa.int64(),
              "key.laser_name": pa.int8(),
              **{f"[LiDARComponent].range_image_return{r}.{f}": t
                 for r in (1, 2) for f, t in _RI.items()}},
    "lidar_calibration": {
        "key.segment_context_name": pa.string(), "key.laser_name": pa.int8(),
        "[LiDARCalibrationComponent].extrinsic.transform": _T16,
        "[LiDARCalibrationComponent].beam_inclination.min": pa.float64(),
        "[LiDARCalibrationComponent].beam_inclination.max": pa.float64(),
        "[LiDARCalibrationComponent].beam_inclination.values": pa.list_(pa.float64()),
    },
    "lidar_pose": {"key.segment_context_name": pa.string(),
                   "key.frame_timestamp_micros": pa.int64(), "key.laser_name": pa.int8(),
                   **{f"[LiDARPoseComponent].range_image_return1.{f}": t
                      for f, t in _RI.items()}},
    "vehicle_pose": {"key.segment_context_name": pa.string(),
                     "key.frame_timestamp_micros": pa.int64(),
                     "[VehiclePoseComponent].world_from_vehicle.transform": _T16},
    "lidar_camera_projection": {
        "key.segment_context_name": pa.string(), "key.frame_timestamp_micros": pa.int64(),
        "key.laser_name": pa.int8(),
        **{f"[LiDARCameraProjectionComponent].range_image_return{r}.{f}": t
           for r in (1, 2) for f, t in _RI.items()}},
}


def test_components_have_the_published_columns(dataset: tuple[Path, list[Recording]]) -> None:
    root, recs = dataset
    segs = sorted(p.stem for p in root.glob("*/camera_image/*.parquet"))
    assert len(segs) == len(recs) and {p.name for p in root.iterdir()} == {"training",
                                                                           "validation"}
    for comp, cols in PUBLISHED.items():
        for path in root.glob(f"*/{comp}/*.parquet"):
            schema = pq.read_schema(path)
            assert {n: schema.field(n).type for n in schema.names} == cols, (comp, path)


def _truth(recs: list[Recording], ref_seq_index: int, frame: int):  # type: ignore[no-untyped-def]
    return recs[ref_seq_index].frames[frame]


def test_intrinsics_pose_and_points_match_the_recording(
        dataset: tuple[Path, list[Recording]]) -> None:
    root, recs = dataset
    src = open_source("waymo", root)
    refs = src.plan()
    assert len(refs) == CONFIG.frames * CONFIG.sequences
    segments = sorted({r.sequence for r in refs})
    for ref in refs[:: CONFIG.frames]:
        rec = recs[[writer._segment_name(r) for r in recs].index(ref.sequence)]
        i = [str(f.lidar.start_us) for f in rec.frames].index(ref.frame_key)
        truth = rec.frames[i]
        spec = rec.camera("FRONT")
        frame = src.load(ref)
        assert frame.intrinsics == spec.intrinsics  # c_u − 0.5 back to pixel centres
        # the JPEG bytes as shipped ride along (image codec "source" keeps them)
        shipped = pq.read_table(root / ref.payload["dir"] / "camera_image" /
                                f"{ref.sequence}.parquet",
                                filters=[("key.frame_timestamp_micros", "=",
                                          int(ref.frame_key)), ("key.camera_name", "=", 1)])
        assert frame.image_file is not None and frame.image_file.format == "jpeg"
        assert frame.image_file.data == shipped.column("[CameraImageComponent].image")[0].as_py()
        cal = pq.read_table(root / ref.payload["dir"] / "camera_calibration" /
                            f"{ref.sequence}.parquet").to_pylist()[0]
        assert cal["[CameraCalibrationComponent].intrinsic.c_u"] == spec.intrinsics.cx + 0.5
        np.testing.assert_allclose(frame.world_T_camera.matrix,
                                   truth.cameras["FRONT"].world_T_camera.matrix, atol=1e-12)
        assert frame.timestamp_us == truth.cameras["FRONT"].timestamp_us
        # the range image + per-pixel poses give back the world's returns (float32 storage)
        world, info = src.world_points(ref)
        exact = truth.lidar.world_points()
        assert len(world) == len(exact) == info[0]["count"]
        order = np.lexsort(np.round(world, 2).T)
        order_t = np.lexsort(np.round(exact, 2).T)
        assert np.abs(world[order] - exact[order_t]).max() < 2e-3
    assert len(segments) == CONFIG.sequences


def _cv_depth(rec: Recording, frame: int, camera: str, *, fold: bool = False) -> np.ndarray:
    """An independent depth: the recording's exact world points through OpenCV's
    projectPoints with the recording's K (pixel centres at integers) and lens, without the
    points beyond the radius where the rig's radial map (k1, k2; k3 = 0) turns, solved here
    by hand: 1 + 3·k1·s + 5·k2·s² = 0 (``fold``: keep them, as bare OpenCV does)."""
    spec = rec.camera(camera)
    k = spec.intrinsics
    k1, k2, _, _, k3 = k.distortion.coeffs
    assert k3 == 0 and k2 < 0
    s_turn = (-3 * k1 - np.sqrt(9 * k1 * k1 - 20 * k2)) / (10 * k2)
    fr = rec.frames[frame]
    p = fr.cameras[camera].world_T_camera.inverse().apply(fr.lidar.world_points())
    p = p[p[:, 2] > 0.5]
    if not fold:
        p = p[(p[:, 0] ** 2 + p[:, 1] ** 2) / p[:, 2] ** 2 < s_turn]
    uv, _ = cv2.projectPoints(p.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), k.matrix(),
                              np.asarray(k.distortion.coeffs))
    uv = uv.reshape(-1, 2)
    col, row = np.floor(uv + 0.5).astype(np.int64).T
    return zbuffer(col, row, p[:, 2], k.width, k.height)


@pytest.mark.parametrize("camera", ["FRONT", "SIDE_LEFT"])
def test_depth_is_camera_z_of_an_independent_projection(
        dataset: tuple[Path, list[Recording]], camera: str) -> None:
    root, recs = dataset
    src = open_source("waymo", root, SourceOptions(camera=camera))
    ref = src.plan()[1]
    rec = recs[[writer._segment_name(r) for r in recs].index(ref.sequence)]
    i = [str(f.lidar.start_us) for f in rec.frames].index(ref.frame_key)
    got = src.load(ref).depth
    want = _cv_depth(rec, i, camera)
    folded = _cv_depth(rec, i, camera, fold=True)
    assert np.count_nonzero(folded != want) > 50  # bare OpenCV folds far points back in
    both = (got > 0) & (want > 0)
    assert both.sum() > 0.98 * max((got > 0).sum(), (want > 0).sum()) > 300
    rel = np.abs(got[both] - want[both]) / want[both]
    assert np.mean(rel < 1e-4) > 0.99
    # against the world's own render: z (not range) within 1 % on most LiDAR pixels
    render = rec.frames[i].cameras[camera].depth
    ok = both & (render > 0)
    rel_world = np.abs(got[ok] - render[ok]) / render[ok]
    assert np.median(rel_world) < 0.01
    # the devkit's Euclidean range differs from z by percent away from the centre
    k = src.load(ref).intrinsics
    v, u = np.nonzero(ok)
    corner = np.hypot((u - k.cx) / k.fx, (v - k.cy) / k.fy) > 0.35
    ray = np.sqrt(1 + ((u - k.cx) / k.fx) ** 2 + ((v - k.cy) / k.fy) ** 2)
    assert corner.sum() > 20 and np.median((ray - 1)[corner]) > 0.05


def test_our_projection_names_waymos_pixels(dataset: tuple[Path, list[Recording]]) -> None:
    """lidar_camera_projection (computed by the writer with Waymo's camera-model definition:
    edge-origin pixels, radial factor in [0.8, 1.2]) against the reader's OpenCV projection
    through the converted K; a reader that forgot the half-pixel shift disagrees."""
    root, _ = dataset
    src = open_source("waymo", root)
    ref = src.plan()[0]
    k, _ = src.calibration(ref)
    frame = src.load(ref)
    world, info = src.world_points(ref)
    col, row = src.projection_pixels(ref, info, "t")
    from dstdata.camera import project

    cam = frame.world_T_camera.inverse().apply(world)
    seen = col >= 0
    assert seen.sum() > 500

    def agreement(kk: object) -> float:
        uv, _ = project(kk, cam[seen])  # type: ignore[arg-type]
        ours = np.floor(uv + 0.5).astype(np.int64)
        return float(np.mean((ours[:, 0] == col[seen]) & (ours[:, 1] == row[seen])))

    assert agreement(k) > 0.995
    unshifted = replace(k, cx=k.cx + 0.5, cy=k.cy + 0.5)  # Waymo's c_u used as is
    assert agreement(unshifted) < 0.6
    proj = open_source("waymo", root, SourceOptions(depth="projection")).load(ref).depth
    both = (proj > 0) & (frame.depth > 0)
    assert both.sum() > 0.99 * (frame.depth > 0).sum()
    assert np.mean(proj[both] == frame.depth[both]) > 0.99


def test_ingest_links_neighbours_within_segments_and_adjusts(
        dataset: tuple[Path, list[Recording]], tmp_path: Path) -> None:
    root, _ = dataset
    store = create_store(tmp_path / "store")
    res = ingest(open_source("waymo", root), store, "waymo", shard_frames=2)
    assert res.frames == CONFIG.frames * CONFIG.sequences
    t = store.domain("waymo").frames.to_pydict()
    for i, seq in enumerate(t["sequence"]):
        for nb in (t["prev"][i], t["next"][i]):
            assert nb == -1 or t["sequence"][nb] == seq
    assert sum(p == -1 for p in t["prev"]) == CONFIG.sequences
    assert set(t["distortion_model"]) == {"radtan"} and set(t["split"]) == {"training",
                                                                             "validation"}
    d = store.domain("waymo")
    canvas = canvas_from_domain(d, 128, 80)
    adjust_domain(store, "waymo", "waymo-pinhole", canvas)
    assert set(store.domain("waymo-pinhole").frames.column("distortion_model").to_pylist()) == {
        "none"}
    assert [f for f in validate_store(store.url, deep=True) if f.severity == "error"] == []


def test_options(dataset: tuple[Path, list[Recording]]) -> None:
    root, recs = dataset
    val = open_source("waymo", root, SourceOptions(split="validation")).plan()
    assert {r.split for r in val} == {"validation"} and len(val) == CONFIG.frames
    only = open_source("waymo", root / "validation").plan()
    assert [r.name for r in only] == [r.name for r in val]
    assert {r.camera for r in open_source("waymo", root, SourceOptions(camera="4")).plan()} == {
        "SIDE_LEFT"}
    for bad in (SourceOptions(camera="REAR"), SourceOptions(depth="range"),
                SourceOptions(split="nope")):
        with pytest.raises(UsageError):
            open_source("waymo", root, bad).plan()
    # without the per-pixel poses the rotating sweep's points sit where the ego was at the
    # frame's pose: up to 8 m/s × 50 ms off, so the depth no longer matches
    ref = open_source("waymo", root).plan()[1]
    rec = recs[[writer._segment_name(r) for r in recs].index(ref.sequence)]
    i = [str(f.lidar.start_us) for f in rec.frames].index(ref.frame_key)
    want = _cv_depth(rec, i, "FRONT")
    for comp, least in (("ego", 0.99), ("none", None)):
        got = open_source("waymo", root, SourceOptions(lidar_compensation=comp)).load(ref).depth
        both = (got > 0) & (want > 0)
        frac = float(np.mean(np.abs(got[both] - want[both]) < 1e-3 * want[both]))
        if least is not None:
            assert frac > least
        else:
            assert frac < 0.5
