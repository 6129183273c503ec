"""The contract every dataset adapter keeps, checked on each adapter of the registry.

For every name in :data:`dstdata.sources.SOURCES`, on its synthetic layout (written once per
session from :mod:`dstdata.synth`: two short sequences at 64×32):

* ``plan()`` is cheap — it decodes no image, depth map or point cloud (the decoders are
  replaced by ones that fail) — and deterministic (two plans, and a fresh adapter's plan,
  are equal);
* refs and the adapter pickle (worker processes load frames), and load the same frame back;
* ``load()`` gives frames that agree with their ref (name, camera, time, size) and pass
  ``Frame`` validation with the principal point inside the image ``[-0.5, W-0.5]``;
* damaged inputs — a truncated image file, and a broken calibration/pose record — raise the
  named error type with the file, the frame and the field in the message; ingesting with
  ``on_error="skip"`` lists exactly the broken frames in the domain's report, keeps the rest,
  and the store validates clean (``validate --deep``).

A new adapter added to the registry gets the suite for free: it needs a layout (``LAYOUTS``)
and damage recipes (``DAMAGES``) here, and the suite fails, saying so, until it has both.
"""

from __future__ import annotations

import dataclasses
import json
import math
import pickle
import shutil
from collections.abc import Callable
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest

from dstdata.errors import CalibrationError, CorruptFileError, DstDataError
from dstdata.ingest import ingest
from dstdata.sources import SOURCES, FrameRef, Source, open_source
from dstdata.store import create_store
from dstdata.store.rows import frame_checksum
from dstdata.synth import SynthConfig, record, synthesize
from dstdata.types import Frame
from dstdata.validate import validate_store

SIZE = (64, 32)
CONFIG = SynthConfig(frames=2, sequences=2, size=SIZE, seed=4)


# ------------------------------------------------------------------------------ layouts


def _folder_layout(root: Path) -> None:
    """The folder adapter's layout (``docs``: dst-intrinsics v1), filled from a synthetic
    recording (the DDAD front camera): ``<seq>/<i>.png`` RGB, ``gt/<seq>/<i>.png`` depth ×
    256, one default camera, frame times from ``fps``."""
    recs = record("ddad", CONFIG)
    spec = recs[0].cameras[0]
    k = spec.intrinsics
    for s, rec in enumerate(recs):
        seq = f"seq{s}"
        (root / seq).mkdir(parents=True)
        (root / "gt" / seq).mkdir(parents=True)
        for i, fr in enumerate(rec.frames):
            cam = fr.cameras[spec.name]
            cv2.imwrite(str(root / seq / f"{i:04d}.png"), cam.image[:, :, ::-1])
            depth = np.clip(np.round(cam.depth * 256.0), 0, 65535).astype(np.uint16)
            depth[cam.depth > 80.0] = 0
            cv2.imwrite(str(root / "gt" / seq / f"{i:04d}.png"), depth)
    doc = {
        "format": "dst-intrinsics", "version": 1, "camera": "contractcam", "fps": 10,
        "camera_height_m": 1.65,
        "default": {"fx": k.fx, "fy": k.fy, "cx": k.cx, "cy": k.cy, "width": k.width,
                    "height": k.height},
        "depth": {"folder": "gt", "scale": 256.0, "kind": "dense"},
    }
    (root / "intrinsics.json").write_text(json.dumps(doc, indent=1))


def _synth_layout(fmt: str) -> Callable[[Path], None]:
    def make(root: Path) -> None:
        synthesize(fmt, root, CONFIG)
    return make


#: How each registered adapter's synthetic layout is written.
LAYOUTS: dict[str, Callable[[Path], None]] = {
    "kitti": _synth_layout("kitti"),
    "vkitti2": _synth_layout("vkitti2"),
    "ddad": _synth_layout("ddad"),
    "nuscenes": _synth_layout("nuscenes"),
    "folder": _folder_layout,
    "av2": _synth_layout("av2"),
    "cityscapes": _synth_layout("cityscapes"),
    "waymo": _synth_layout("waymo"),
}


# ------------------------------------------------------------------------------ damages


@dataclasses.dataclass(frozen=True)
class Damage:
    """One way to break a layout.  ``apply(root, refs)`` breaks the copy at ``root`` (``refs``:
    the undamaged plan) and returns ``(file, frames, field)``: the file broken, the names
    (``ref.name``) of the frames it breaks, and the text naming the field.  ``error`` is the
    type raised; ``stage`` is ``"load"`` (per frame: skipped under ``on_error="skip"``) or
    ``"plan"`` (a whole file the plan needs: stops the ingest in either mode)."""

    name: str
    apply: Callable[[Path, list[FrameRef]], tuple[Path, list[str], str]]
    error: type[DstDataError]
    stage: str = "load"


def _truncate(path: Path) -> None:
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])


def _truncated_image(pick: Callable[[FrameRef], str]) -> Damage:
    """Cut the image file of the second planned frame in half."""
    def apply(root: Path, refs: list[FrameRef]) -> tuple[Path, list[str], str]:
        ref = refs[1]
        path = root / pick(ref)
        _truncate(path)
        return path, [ref.name], "field image"
    return Damage("truncated image", apply, CorruptFileError)


def _first_image(ref: FrameRef) -> str:
    (name,) = [f for f in ref.files if Path(f).suffix in (".png", ".jpg", ".jpeg")][:1]
    return name


def _kitti_oxts(root: Path, refs: list[FrameRef]) -> tuple[Path, list[str], str]:
    ref = refs[1]  # not the drive's first frame, whose record is every frame's reference
    path = root / ref.payload["oxts"]
    path.write_text("49.0 8.4 oops\n")
    return path, [ref.name], "field oxts"


def _vkitti2_intrinsic(root: Path, refs: list[FrameRef]) -> tuple[Path, list[str], str]:
    ref = refs[1]
    path = root / ref.payload["inner"]["intrinsic.txt"]
    lines = path.read_text().splitlines()
    prefix = f"{ref.payload['index']} {ref.payload['cam']} "
    (i,) = [j for j, ln in enumerate(lines) if ln.startswith(prefix)]
    lines[i] = prefix + "93.4 93.4 oops 23.5"
    path.write_text("\n".join(lines) + "\n")
    return path, [ref.name], "field intrinsic"


def _ddad_calibration(root: Path, refs: list[FrameRef]) -> tuple[Path, list[str], str]:
    ref = refs[0]
    path = root / ref.payload["calibration"]
    cal = json.loads(path.read_text())
    i = cal["names"].index(ref.camera)
    cal["intrinsics"][i]["skew"] = 0.5  # the pinhole model has none
    path.write_text(json.dumps(cal))
    hit = [r.name for r in refs if r.payload["calibration"] == ref.payload["calibration"]]
    return path, hit, f"intrinsics[{i}]"


def _nuscenes_calibrated_sensor(root: Path, refs: list[FrameRef]) -> tuple[Path, list[str], str]:
    ref = refs[0]
    token = ref.payload["cam"]["calibrated_sensor_token"]
    (path,) = root.glob("*/calibrated_sensor.json")
    records = json.loads(path.read_text())
    next(r for r in records if r["token"] == token)["camera_intrinsic"] = []
    path.write_text(json.dumps(records))
    hit = [r.name for r in refs if r.payload["cam"]["calibrated_sensor_token"] == token]
    return path, hit, f"calibrated_sensor[{token}].camera_intrinsic"


def _folder_intrinsics(root: Path, refs: list[FrameRef]) -> tuple[Path, list[str], str]:
    path = root / "intrinsics.json"
    doc = json.loads(path.read_text())
    del doc["default"]["fx"]
    path.write_text(json.dumps(doc))
    return path, [r.name for r in refs], "default: missing fx"


def _av2_pose(root: Path, refs: list[FrameRef]) -> tuple[Path, list[str], str]:
    """A NaN in the pose row of the second frame's image timestamp (one row per timestamp)."""
    import pyarrow.feather as feather

    ref = refs[1]
    path = root / ref.payload["log"] / "city_SE3_egovehicle.feather"
    table = feather.read_table(str(path)).to_pydict()
    i = table["timestamp_ns"].index(ref.payload["cam_ns"])
    table["qw"][i] = float("nan")
    import pyarrow as pa

    feather.write_feather(pa.table(table), str(path))
    return path, [ref.name], f"city_SE3_egovehicle[timestamp_ns={ref.payload['cam_ns']}]"


def _cityscapes_camera(root: Path, refs: list[FrameRef]) -> tuple[Path, list[str], str]:
    ref = refs[0]
    path = root / ref.payload["camera"]
    doc = json.loads(path.read_text())
    doc["intrinsic"]["fx"] = "oops"
    path.write_text(json.dumps(doc))
    hit = [r.name for r in refs if r.payload["camera"] == ref.payload["camera"]]
    return path, hit, "intrinsic.fx"


def _waymo_rewrite(path: Path, column: str, change: Callable[[list[Any]], None]) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    t = pq.read_table(path)
    values = t.column(column).to_pylist()
    change(values)
    i = t.schema.get_field_index(column)
    pq.write_table(t.set_column(i, t.schema.field(i), pa.array(values, t.schema.field(i).type)),
                   path)


def _waymo_image(root: Path, refs: list[FrameRef]) -> tuple[Path, list[str], str]:
    """Cut the JPEG bytes of the second planned frame in half inside camera_image."""
    import pyarrow.parquet as pq

    ref = refs[1]
    path = root / ref.payload["dir"] / "camera_image" / f"{ref.payload['segment']}.parquet"
    keys = pq.read_table(path, columns=["key.frame_timestamp_micros", "key.camera_name"])
    hit = [i for i, (k, c) in enumerate(zip(keys.column(0).to_pylist(),
                                            keys.column(1).to_pylist(), strict=True))
           if k == ref.payload["frame_us"] and c == 1]

    def cut(values: list[Any]) -> None:
        values[hit[0]] = values[hit[0]][: len(values[hit[0]]) // 2]
    _waymo_rewrite(path, "[CameraImageComponent].image", cut)
    return path, [ref.name], "field [CameraImageComponent].image"


def _waymo_calibration(root: Path, refs: list[FrameRef]) -> tuple[Path, list[str], str]:
    ref = refs[0]
    path = root / ref.payload["dir"] / "camera_calibration" / f"{ref.payload['segment']}.parquet"

    def nan(values: list[Any]) -> None:
        values[0] = math.nan
    _waymo_rewrite(path, "[CameraCalibrationComponent].intrinsic.f_u", nan)
    hit = [r.name for r in refs if r.sequence == ref.sequence]
    return path, hit, "[CameraCalibrationComponent].intrinsic.f_u"


#: How to damage each registered adapter's layout: a truncated image, a broken record.
DAMAGES: dict[str, list[Damage]] = {
    "kitti": [_truncated_image(lambda r: r.payload["image"]),
              Damage("oxts record", _kitti_oxts, CorruptFileError)],
    "vkitti2": [_truncated_image(lambda r: r.payload["inner"]["rgb"]),
                Damage("intrinsic.txt row", _vkitti2_intrinsic, CalibrationError)],
    "ddad": [_truncated_image(_first_image),
             Damage("calibration record", _ddad_calibration, CalibrationError)],
    "nuscenes": [_truncated_image(_first_image),
                 Damage("calibrated_sensor record", _nuscenes_calibrated_sensor,
                        CalibrationError)],
    "folder": [_truncated_image(_first_image),
               Damage("intrinsics file", _folder_intrinsics, CalibrationError, stage="plan")],
    "av2": [_truncated_image(_first_image),
            Damage("city_SE3_egovehicle row", _av2_pose, CalibrationError)],
    "cityscapes": [_truncated_image(_first_image),
                   Damage("camera JSON", _cityscapes_camera, CalibrationError)],
    "waymo": [Damage("truncated image", _waymo_image, CorruptFileError),
              Damage("camera_calibration row", _waymo_calibration, CalibrationError)],
}

ADAPTERS = sorted(SOURCES)
CASES = [(a, d.name) for a in ADAPTERS for d in DAMAGES.get(a, [])] + [
    (a, "no recipe") for a in ADAPTERS if a not in DAMAGES]


def test_every_registered_adapter_has_a_layout_and_both_damages() -> None:
    """What a new adapter must bring to get the suite: a layout and its damage recipes."""
    missing = sorted(set(SOURCES) - set(LAYOUTS)) + sorted(set(SOURCES) - set(DAMAGES))
    assert not missing, (f"adapters {missing} need a synthetic layout (LAYOUTS) and damage "
                         "recipes (DAMAGES) in tests/sources/test_contract.py")
    for name, damages in DAMAGES.items():
        kinds = [d.name for d in damages]
        assert "truncated image" in kinds and len(kinds) >= 2, (name, kinds)


# ------------------------------------------------------------------------------ fixtures


@pytest.fixture(scope="session")
def layouts(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Each adapter's synthetic layout, written once per session (lazily, on first use)."""
    return {"_base": tmp_path_factory.mktemp("contract")}


def _layout(layouts: dict[str, Path], name: str) -> Path:
    if name not in LAYOUTS:
        pytest.fail(f"adapter {name!r} is registered in dstdata.sources.SOURCES but has no "
                    "synthetic layout in tests/sources/test_contract.py: add one to LAYOUTS "
                    "(and its damage recipes to DAMAGES)")
    if name not in layouts:
        root = layouts["_base"] / name
        LAYOUTS[name](root)
        layouts[name] = root
    return layouts[name]


def _copy(layouts: dict[str, Path], name: str, tmp_path: Path) -> Path:
    return Path(shutil.copytree(_layout(layouts, name), tmp_path / name, symlinks=True))


@pytest.fixture(params=ADAPTERS)
def adapter(request: pytest.FixtureRequest, layouts: dict[str, Path]) -> tuple[str, Path]:
    name: str = request.param
    return name, _layout(layouts, name)


# ------------------------------------------------------------------------------ contract


def _no_decoding(monkeypatch: pytest.MonkeyPatch) -> list[str]:
    """Make every pixel / point decoder fail; header reads (PIL ``open``) stay allowed."""
    from PIL import Image

    calls: list[str] = []

    def refuse(what: str) -> Callable[..., Any]:
        def fail(*a: Any, **k: Any) -> Any:
            calls.append(what)
            raise AssertionError(f"plan() decoded data: {what}{a[:1]}")
        return fail

    for attr in ("imread", "imdecode", "imreadmulti"):
        monkeypatch.setattr(cv2, attr, refuse(f"cv2.{attr}"))
    monkeypatch.setattr(Image.Image, "load", refuse("PIL.Image.load"))
    monkeypatch.setattr(np, "fromfile", refuse("np.fromfile"))
    monkeypatch.setattr(np, "load", refuse("np.load"))
    return calls


def test_plan_is_cheap_and_deterministic(adapter: tuple[str, Path],
                                         monkeypatch: pytest.MonkeyPatch) -> None:
    name, root = adapter
    with monkeypatch.context() as m:
        calls = _no_decoding(m)
        source = open_source(name, root)
        first, second = source.plan(), source.plan()
        fresh = open_source(name, root).plan()
    assert calls == []
    assert len(first) == CONFIG.frames * CONFIG.sequences
    assert first == second == fresh
    order = [(r.sequence, r.camera, r.timestamp_us) for r in first]
    assert order == sorted(order)  # (sequence, camera, time), as the protocol says
    assert all(r.width > 0 and r.height > 0 for r in first)
    assert {r.sequence for r in first} and len({(r.name, r.camera) for r in first}) == len(first)


def test_refs_and_source_pickle_and_load_the_same_frame(adapter: tuple[str, Path]) -> None:
    name, root = adapter
    source = open_source(name, root)
    refs = source.plan()
    back: list[FrameRef] = pickle.loads(pickle.dumps(refs))
    assert back == refs
    other: Source = pickle.loads(pickle.dumps(source))
    a, b = source.load(refs[-1]), other.load(back[-1])
    assert _checksum(a) == _checksum(b)


def _checksum(f: Frame) -> str:
    planes = {n: getattr(f, n) for n in ("image", "depth", "semantic", "instance", "motion")}
    return frame_checksum({n: v for n, v in planes.items() if v is not None})


def test_load_gives_valid_frames_that_match_their_refs(adapter: tuple[str, Path]) -> None:
    name, root = adapter
    source = open_source(name, root)
    for ref in source.plan():
        frame = source.load(ref)
        dataclasses.replace(frame)  # runs Frame's validation again on what load returned
        k = frame.intrinsics
        assert (frame.sequence, frame.frame_key, frame.camera) == (ref.sequence, ref.frame_key,
                                                                   ref.camera)
        assert frame.timestamp_us == ref.timestamp_us
        assert frame.image.shape == (ref.height, ref.width, 3) == (k.height, k.width, 3)
        assert frame.image.dtype == np.uint8
        assert -0.5 <= k.cx <= k.width - 0.5 and -0.5 <= k.cy <= k.height - 0.5, k
        assert math.isfinite(k.fx) and k.fx > 0 and math.isfinite(k.fy) and k.fy > 0
        carried = {n for n in ("depth", "semantic", "instance", "motion")
                   if getattr(frame, n) is not None}
        assert carried <= set(source.arrays), (carried, source.arrays)
        if frame.depth is not None:
            assert frame.depth.dtype == np.float32 and frame.depth.shape == (k.height, k.width)
            assert np.isfinite(frame.depth).all() and (frame.depth >= 0).all()


@pytest.mark.parametrize(("name", "case"), CASES, ids=[f"{a}-{c}" for a, c in CASES])
def test_damaged_input_raises_a_named_error_and_skip_reports_it(
    name: str, case: str, layouts: dict[str, Path], tmp_path: Path
) -> None:
    if name not in DAMAGES:
        pytest.fail(f"adapter {name!r} has no damage recipes in tests/sources/test_contract.py:"
                    " add a truncated image and a broken calibration/pose record to DAMAGES")
    (damage,) = [d for d in DAMAGES[name] if d.name == case]
    root = _copy(layouts, name, tmp_path)
    refs = open_source(name, root).plan()
    path, broken, fld = damage.apply(root, refs)
    source = open_source(name, root)
    store = create_store(tmp_path / "store")

    if damage.stage == "plan":
        with pytest.raises(damage.error) as e:
            source.plan()
        assert str(path) in str(e.value) and fld in str(e.value), str(e.value)
        for mode in ("raise", "skip"):  # a plan that cannot be made stops the ingest
            with pytest.raises(damage.error):
                ingest(open_source(name, root), store, name, on_error=mode)
        return

    planned = {r.name: r for r in source.plan()}
    assert set(broken) <= set(planned) and len(broken) < len(planned)
    for frame_name in broken:
        with pytest.raises(DstDataError) as e:
            source.load(planned[frame_name])
        msg = str(e.value)
        assert type(e.value) is damage.error, (type(e.value), msg)
        assert str(path) in msg, msg
        assert f"frame {name}/{frame_name}" in msg, msg
        assert fld in msg, msg
    res = ingest(source, store, name, shard_frames=2, on_error="skip")
    assert sorted(s["frame"] for s in res.skipped) == sorted(f"{name}/{f}" for f in broken)
    assert {s["error"] for s in res.skipped} == {damage.error.__name__}
    assert res.frames == len(planned) - len(broken)
    report = store.domain(name).report()
    assert report is not None and report["skipped"] == res.skipped
    errors = [f for f in validate_store(store.url, deep=True) if f.severity == "error"]
    assert errors == []  # (warnings come from the tiny layouts: non-square pixels at 64×32)
