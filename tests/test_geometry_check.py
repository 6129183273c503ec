"""``validate --geometry``: the road plane from depth and K against the declared camera height
and the direction of travel.

Pure functions against hand-computed planes; synthetic KITTI (LiDAR) and DDAD domains, clean
and with injected faults (K of an image twice the size, fy 10 % off, a wrong declared height),
each flagged by frame and value; the real DDAD front camera passes (road 1.38 m below it,
extrinsic z 1.355 m)."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dstdata.cli import main
from dstdata.ingest import ingest
from dstdata.sources import SourceOptions
from dstdata.sources.ddad import DdadSource
from dstdata.sources.kitti import KittiSource
from dstdata.store import Store
from dstdata.store.writer import write_frames
from dstdata.synth import SynthConfig, synthesize
from dstdata.types import Frame, Intrinsics
from dstdata.validate import Finding, validate_store
from dstdata.validate.road_plane import (
    diagnose_height_ratio,
    estimate_road_plane,
    fit_plane,
    ransac_plane,
    road_points,
    travel_angle_deg,
)

REAL_DDAD = Path(__file__).resolve().parents[1].parent / "shared" / "realdata" / "ddad_dgp"


def _flat_road_depth(k: Intrinsics, height: float, pitch_deg: float) -> np.ndarray:
    """Exact z-depth of a flat road ``height`` below a camera pitched down by ``pitch_deg``:
    the ray of pixel (u, v) is r = ((u−cx)/fx, (v−cy)/fy, 1); the road's unit normal in the
    camera frame is n = (0, cos θ, sin θ), so the road is at z = h / (n·r) where n·r > 0."""
    v = np.mgrid[0 : k.height, 0 : k.width][0].astype(np.float64)
    t = math.radians(pitch_deg)
    nr = math.cos(t) * (v - k.cy) / k.fy + math.sin(t)
    with np.errstate(divide="ignore"):
        z = np.where(nr > 1e-3, height / nr, 0.0)
    return np.where(z < 80, z, 0).astype(np.float32)


# ---------------------------------------------------------------------------- pure functions


@settings(max_examples=30, deadline=None)
@given(
    st.floats(-0.4, 0.4), st.floats(-0.4, 0.4), st.floats(0.3, 3.0), st.integers(0, 10_000)
)
def test_fit_plane_recovers_a_plane(nx: float, nz: float, h: float, seed: int) -> None:
    n = np.array([nx, 1.0, nz]) / math.sqrt(nx * nx + 1 + nz * nz)
    rng = np.random.default_rng(seed)
    a = np.cross(n, [1.0, 0, 0])
    a /= np.linalg.norm(a)
    b = np.cross(n, a)
    pts = h * n + rng.uniform(-10, 10, (40, 1)) * a + rng.uniform(-10, 10, (40, 1)) * b
    got_n, got_h = fit_plane(pts)
    np.testing.assert_allclose(got_n, n, atol=1e-9)
    assert got_h == pytest.approx(h, abs=1e-9)


def test_ransac_takes_the_lowest_dominant_plane() -> None:
    """A car roof (more points, 0.3 m below the camera) over a smaller road 1.6 m below: the
    road is the plane, because nothing lies under a road."""
    rng = np.random.default_rng(1)
    road = np.column_stack([rng.uniform(-5, 5, 300), np.full(300, 1.6), rng.uniform(4, 20, 300)])
    roof = np.column_stack([rng.uniform(-1, 1, 600), np.full(600, 0.3), rng.uniform(5, 9, 600)])
    pts = np.vstack([road, roof])
    inl = ransac_plane(pts, rng=np.random.default_rng(0))
    assert inl[:300].all() and not inl[300:].any()
    # without the rule the roof wins: the rule is what picks the road
    most = ransac_plane(pts, rng=np.random.default_rng(0), max_below=1.0)
    assert most[300:].all()


@pytest.mark.parametrize("pitch", [0.0, 3.0, -2.0])
def test_height_and_pitch_of_an_exact_road(pitch: float) -> None:
    k = Intrinsics(240.0, 240.0, 207.5, 63.5, 416, 128)
    depth = _flat_road_depth(k, 1.65, pitch)
    plane = estimate_road_plane(road_points(depth, k))
    assert plane is not None
    assert plane.height_m == pytest.approx(1.65, abs=1e-6)
    assert plane.pitch_deg == pytest.approx(pitch, abs=1e-5)
    assert plane.roll_deg == pytest.approx(0.0, abs=1e-6)
    # travelling along the optical axis levelled onto the road: in the plane
    t = math.radians(pitch)
    assert travel_angle_deg(plane, np.array([0.0, -math.sin(t), math.cos(t)])) < 1e-4


def test_a_wrong_k_is_a_linear_map_of_the_road() -> None:
    """Depth projected with K, read back with 2·K (another resolution): the road stays a
    plane, at height h/(2·√(1+b²)) and tilted by atan(b) against the travel direction, with
    b = (cy'−cy)/fy' (hand-derived: P' = K'⁻¹·K·P)."""
    k = Intrinsics(240.0, 240.0, 207.5, 63.5, 416, 128)
    k2 = Intrinsics(480.0, 480.0, 415.5, 127.5 - 0.5, 416, 128)
    depth = _flat_road_depth(k, 1.65, 0.0)
    plane = estimate_road_plane(road_points(depth, k2))
    assert plane is not None
    b = (k2.cy - k.cy) / k2.fy
    assert plane.height_m == pytest.approx(1.65 / 2 / math.sqrt(1 + b * b), rel=1e-6)
    assert travel_angle_deg(plane, np.array([0.0, 0.0, 1.0])) == pytest.approx(
        math.degrees(math.atan(b)), rel=1e-6)


def test_road_points_use_the_road_label() -> None:
    k = Intrinsics(100.0, 100.0, 49.5, 24.5, 100, 50)
    depth = np.full((50, 100), 10.0, np.float32)
    sem = np.full((50, 100), 8, np.uint8)  # vegetation
    sem[10:20, 30:60] = 0  # road, in the upper half
    pts = road_points(depth, k, semantic=sem, min_road_pixels=10)
    assert len(pts) == 300
    np.testing.assert_allclose(pts[:, 1].min(), (10 - 24.5) / 100 * 10)
    # too few labelled road pixels: the lower half instead
    pts = road_points(depth, k, semantic=sem, min_road_pixels=1000)
    assert len(pts) == 25 * 100 and pts[:, 1].min() == pytest.approx((25 - 24.5) / 10)


def test_diagnosis_names_the_fault() -> None:
    assert "2x too large" in diagnose_height_ratio(0.497, 721.5, 721.5, 0.06)
    assert "2x too small" in diagnose_height_ratio(2.02, 721.5, 721.5, 0.06)
    assert "swapped" in diagnose_height_ratio(1.0 / 1.25, 1000.0, 800.0, 0.06)
    assert "fy is off by 1.100x" in diagnose_height_ratio(1 / 1.1, 721.5, 721.5, 0.06)


# ---------------------------------------------------------------------------- synthetic stores


def _ingested(tmp: Path, fmt: str) -> Store:
    root = tmp / fmt
    size = (416, 128) if fmt == "kitti" else (480, 304)
    synthesize(fmt, root, SynthConfig(frames=4, size=size))
    store = Store.create(tmp / f"{fmt}_store")
    src = KittiSource(root) if fmt == "kitti" else DdadSource(root, SourceOptions())
    ingest(src, store, "clean")
    return store


@pytest.fixture(scope="module", params=["kitti", "ddad"])
def synth_store(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> Store:
    return _ingested(tmp_path_factory.mktemp(request.param), request.param)


def _faulty(store: Store, name: str, fault: str) -> list[Frame]:
    frames = [store.domain("clean").read_frame(i) for i in range(len(store.domain("clean")))]
    out = []
    for f in frames:
        k = f.intrinsics
        if fault == "k_x2":  # the calibration of an image twice the size
            k = Intrinsics(2 * k.fx, 2 * k.fy, 2 * (k.cx + 0.5) - 0.5, 2 * (k.cy + 0.5) - 0.5,
                           k.width, k.height)
            f = dataclasses.replace(f, intrinsics=k)
        elif fault == "fy_10":
            f = dataclasses.replace(f, intrinsics=dataclasses.replace(k, fy=1.1 * k.fy))
        elif fault == "height":
            assert f.camera_height_m is not None
            f = dataclasses.replace(f, camera_height_m=1.25 * f.camera_height_m)
        out.append(f)
    write_frames(store, name, out)
    return out


def _geometry(findings: list[Finding], severity: str = "error") -> list[Finding]:
    return [f for f in findings if f.check.startswith("geometry") and f.severity == severity]


def test_clean_synthetic_domain_passes(synth_store: Store) -> None:
    findings = validate_store(synth_store.url, domain="clean", geometry=True)
    assert [f for f in findings if f.severity != "info"] == []
    summary = {f.field: f.value for f in findings if f.check == "geometry"}
    assert set(summary) == {"road_height_m", "road_pitch_deg", "height_ratio", "travel_angle_deg"}
    assert summary["height_ratio"].startswith("median 1.00")


@pytest.mark.parametrize("fault", ["k_x2", "fy_10", "height"])
def test_each_fault_is_flagged_by_frame_and_value(synth_store: Store, fault: str) -> None:
    name = f"bad_{fault}"
    frames = _faulty(synth_store, name, fault)
    findings = validate_store(synth_store.url, domain=name, geometry=True)
    structural = [f for f in findings
                  if f.severity == "error" and not f.check.startswith("geometry")]
    k = frames[0].intrinsics
    if k.cx <= k.width - 0.5 and k.cy <= k.height - 0.5:
        assert structural == []  # the structural checks see nothing wrong: only geometry can
    else:  # DDAD's principal point lies below the centre: doubled, it leaves the image
        assert {f.field for f in structural} == {"cy"}
    heights = {f.index: f for f in _geometry(findings)
               if f.check == "geometry-height" and f.index is not None}
    assert sorted(heights) == list(range(len(frames)))  # every frame, by index …
    for i, f in heights.items():
        assert f.frame_key == frames[i].name  # … and by the dataset's frame id
        declared = frames[i].camera_height_m
        assert declared is not None
        # value: the height the road says; hand-expected from the fault
        true_h = declared / 1.25 if fault == "height" else declared
        want = {"k_x2": true_h / 2, "fy_10": true_h / 1.1, "height": true_h}[fault]
        assert f.value == pytest.approx(want, rel=0.03)
        assert str(declared) in f.expected or f"{declared:g}" in f.expected
    fixes = {f.fix for f in heights.values()}
    if fault == "k_x2":
        assert all("2x too large" in x for x in fixes)
        travel = [f for f in _geometry(findings) if f.check == "geometry-travel"]
        assert {f.index for f in travel} == set(range(len(frames)))  # the tilted road
    else:
        assert all("fy is off" in x for x in fixes)
        assert not [f for f in _geometry(findings) if f.check == "geometry-travel"]


def test_cli_flag(synth_store: Store, capsys: pytest.CaptureFixture[str]) -> None:
    if "bad_height" not in synth_store.domains:
        _faulty(synth_store, "bad_height", "height")
    assert main(["validate", synth_store.url, "--domain", "clean", "--geometry"]) == 0
    assert main(["validate", synth_store.url, "--domain", "bad_height"]) == 0  # not asked
    assert main(["validate", synth_store.url, "--domain", "bad_height", "--geometry"]) == 1
    out = capsys.readouterr().out
    assert "geometry-height" in out and "road_height_m" in out


@pytest.mark.skipif(not REAL_DDAD.is_dir(), reason=(
    f"real DDAD sample absent ({REAL_DDAD}): the geometry check goes unchecked on real LiDAR "
    "depth and a real K (front camera 1.38 m above its road, extrinsic z 1.355 m)"))
def test_real_ddad_front_camera_passes(tmp_path: Path) -> None:
    store = Store.create(tmp_path / "s")
    ingest(DdadSource(REAL_DDAD, SourceOptions(camera="CAMERA_01")), store, "front")
    findings = validate_store(store.url, geometry=True)
    assert [f for f in findings if f.severity != "info"] == []
    summary = {f.field: f.value for f in findings if f.check == "geometry"}
    med = float(summary["road_height_m"].split()[1])
    assert med == pytest.approx(1.38, abs=0.01)  # extrinsic z 1.355 m: ratio 1.02
