"""Ingest and adjust on a Dask cluster (2 worker processes): the content equals the
single-process run byte for byte; a worker killed mid-task and a driver killed mid-run
change nothing once the command is rerun."""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

distributed = pytest.importorskip("distributed")

from moto_s3 import moto_s3  # noqa: E402

from dstdata.adjust import adjust_domain, canvas_from_domain  # noqa: E402
from dstdata.errors import (  # noqa: E402
    CorruptFileError,
    SchedulerError,
    SourceError,
    UsageError,
)
from dstdata.ingest import ingest  # noqa: E402
from dstdata.scheduler import map_tasks, parse_scheduler  # noqa: E402
from dstdata.sources.base import FrameRef  # noqa: E402
from dstdata.store import create_store, open_store  # noqa: E402
from dstdata.testing import FakeSource  # noqa: E402
from dstdata.types import Frame  # noqa: E402
from dstdata.validate import validate_store  # noqa: E402

CHILD = Path(__file__).with_name("dask_child.py")


@pytest.fixture(scope="module")
def cluster() -> Iterator[Any]:
    import cloudpickle

    cloudpickle.register_pickle_by_value(sys.modules[__name__])  # KillOnceSource below
    with distributed.LocalCluster(n_workers=2, processes=True, threads_per_worker=1,
                                  dashboard_address=None) as c:
        yield c


def files(root: Path) -> dict[str, bytes]:
    """Every file under ``root`` (relative path → bytes), the lock file aside."""
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*"))
            if p.is_file() and p.name != ".dst.lock"}


def assert_same_store(a: Path, b: Path) -> None:
    fa, fb = files(a), files(b)
    assert sorted(fa) == sorted(fb)
    assert [k for k in fa if fa[k] != fb[k]] == []


def test_ingest_and_adjust_equal_the_single_process_run(tmp_path: Path, cluster: Any) -> None:
    """Skipped frames (2 and 7) shift every later frame: the second round rewrites those
    shards densely; the stores are equal file for file, arrays, tables and reports."""
    src = FakeSource(14, sequences=2, fail=frozenset({2, 7}))
    ref, out = tmp_path / "ref", tmp_path / "dask"
    a = ingest(src, create_store(ref), "fake", shard_frames=3, on_error="skip")
    done: list[int] = []
    b = ingest(src, create_store(out), "fake", shard_frames=3, on_error="skip",
               scheduler=cluster.scheduler_address, progress=done.append)
    assert sum(done) == 14 and len(done) == 5  # one step per completed round-1 task
    assert (a.frames, a.skipped) == (b.frames, b.skipped) == (12, a.skipped)
    assert len(a.skipped) == 2
    for store in (create_store(ref), create_store(out)):
        d = store.domain("fake")
        canvas = canvas_from_domain(d, 40, 20)
        adjust_domain(store, "fake", "adj", canvas, scheduler=None if store.url == str(ref)
                      else cluster.scheduler_address)
    assert_same_store(ref, out)
    assert validate_store(str(out), deep=True) == []


def test_jpeg_source_ingest_equals_the_single_process_run(tmp_path: Path, cluster: Any) -> None:
    src = FakeSource(7, jpeg=True, fail=frozenset({2}))
    ref, out = tmp_path / "ref", tmp_path / "dask"
    ingest(src, create_store(ref), "fake", shard_frames=3, on_error="skip")
    ingest(src, create_store(out), "fake", shard_frames=3, on_error="skip",
           scheduler=cluster.scheduler_address)
    assert open_store(str(out)).domain("fake").codec("image") == "source"
    assert_same_store(ref, out)
    assert validate_store(str(out), deep=True) == []


def test_raise_stops_with_the_frame_error_and_keeps_shards(tmp_path: Path, cluster: Any) -> None:
    store = create_store(tmp_path / "s")
    with pytest.raises(CorruptFileError, match=r"frame seq1/0000000010, field image"):
        ingest(FakeSource(12, fail=frozenset({10})), store, "fake", shard_frames=4,
               scheduler=cluster.scheduler_address)
    res = ingest(FakeSource(12), store, "fake", shard_frames=4,  # the file was repaired
                 scheduler=cluster.scheduler_address)
    assert (res.frames, res.resumed, res.written) == (12, 2, 1)


class KillOnceSource(FakeSource):
    """Frame ``kill`` kills the worker process that loads it, the first time only."""

    def __init__(self, n: int, marker: str, kill: int, **kw: Any) -> None:
        super().__init__(n, **kw)
        self.marker, self.kill = marker, kill

    def load(self, ref: FrameRef) -> Frame:
        if int(ref.payload["i"]) == self.kill and not os.path.exists(self.marker):
            Path(self.marker).write_text(str(os.getpid()))
            os.kill(os.getpid(), signal.SIGKILL)
        return super().load(ref)


def test_killed_worker_task_reruns_elsewhere(tmp_path: Path, cluster: Any) -> None:
    marker = tmp_path / "killed"
    src = KillOnceSource(12, str(marker), kill=5, fail=frozenset({1}))
    ingest(FakeSource(12, fail=frozenset({1})), create_store(tmp_path / "ref"), "fake",
           shard_frames=3, on_error="skip")
    res = ingest(src, create_store(tmp_path / "dask"), "fake", shard_frames=3,
                 on_error="skip", scheduler=cluster.scheduler_address)
    assert marker.exists()  # a worker really died inside a shard task
    assert res.frames == 11
    assert_same_store(tmp_path / "ref", tmp_path / "dask")


class SecondLoadFails(FakeSource):
    """Frame ``flaky`` loads the first time and fails the second (in round 2)."""

    def __init__(self, n: int, marker: str, flaky: int, **kw: Any) -> None:
        super().__init__(n, **kw)
        self.marker, self.flaky = marker, flaky

    def load(self, ref: FrameRef) -> Frame:
        if int(ref.payload["i"]) == self.flaky:
            if os.path.exists(self.marker):
                raise CorruptFileError(f"/fake/{ref.files[0]}: changed under the ingest")
            Path(self.marker).write_text("loaded once")
        return super().load(ref)


def test_stopped_in_the_dense_round_resumes_only_what_is_missing(
        tmp_path: Path, cluster: Any) -> None:
    """A driver stopped during round 2 (here: a frame that no longer loads) leaves dense
    shards; the rerun keeps those whose cursor holds the layout's frames."""
    fail, addr = frozenset({0}), cluster.scheduler_address
    ingest(FakeSource(18, fail=fail), create_store(tmp_path / "ref"), "fake", shard_frames=3,
           on_error="skip")
    store = create_store(tmp_path / "dask")
    flaky = SecondLoadFails(18, str(tmp_path / "marker"), flaky=17, fail=fail)
    with pytest.raises(SourceError, match="loaded in the first pass but not now"):
        ingest(flaky, store, "fake", shard_frames=3, on_error="skip", scheduler=addr)
    staging = tmp_path / "dask" / "staging" / "fake"
    dense = [i for i in range(18) if i not in fail]
    marked = sorted(int(p.stem) for p in (staging / "shards").glob("*.parquet"))
    assert 5 not in marked  # planned shard 5 (frames 15-17) was unmarked, then failed
    for k in marked:  # every marked shard holds the dense layout's frames
        cursor = json.loads((staging / "cursors" / f"{k:06d}.json").read_text())
        assert cursor["refs"] == dense[3 * k : 3 * k + 3]
    res = ingest(FakeSource(18, fail=fail), store, "fake", shard_frames=3, on_error="skip",
                 scheduler=addr)
    assert res.frames == 17
    assert 1 <= res.written < 6  # 6 dense shards, only the unwritten ones again
    assert_same_store(tmp_path / "ref", tmp_path / "dask")


def test_killed_driver_resumes_on_rerun(tmp_path: Path, cluster: Any) -> None:
    sys.path.insert(0, str(CHILD.parent))
    try:
        from dask_child import source  # type: ignore[import-not-found]
    finally:
        sys.path.remove(str(CHILD.parent))
    ingest(source(), create_store(tmp_path / "ref"), "fake", shard_frames=3, on_error="skip")
    url, addr = str(tmp_path / "dask"), cluster.scheduler_address
    with subprocess.Popen([sys.executable, str(CHILD), url, addr], stdout=subprocess.PIPE,
                          text=True) as proc:
        assert proc.stdout is not None
        for line in proc.stdout:
            if line.startswith("progress"):
                proc.send_signal(signal.SIGKILL)
                break
        proc.wait()
    assert proc.returncode == -signal.SIGKILL
    assert [f.check for f in validate_store(url)] == ["incomplete"]
    rerun = subprocess.run([sys.executable, str(CHILD), url, addr], check=True,
                           capture_output=True, text=True)
    resumed = int(rerun.stdout.strip().splitlines()[-1].split()[1])
    assert resumed >= 1  # shards of the killed run were kept, not redone
    assert_same_store(tmp_path / "ref", tmp_path / "dask")


def _set_worker_env(env: dict[str, str]) -> None:
    """On a worker: the S3 endpoint and credentials, as a deployment sets them."""
    import s3fs

    os.environ.update(env)
    s3fs.S3FileSystem.clear_instance_cache()


def test_cluster_run_into_an_s3_store(tmp_path: Path, cluster: Any,
                                      monkeypatch: pytest.MonkeyPatch) -> None:
    """Workers write the shards into S3 (moto's server), the driver commits: the driver
    must see the workers' shards (no stale listing) and the content equals a local run.
    (Adjust on S3 is in tests/store/test_s3.py, adjust on Dask above.)"""
    with moto_s3(monkeypatch, "dst-dask") as env:
        with distributed.Client(cluster.scheduler_address) as client:
            client.run(_set_worker_env, env)
        src, url = FakeSource(6, fail=frozenset({1})), "s3://dst-dask/store"
        for target, sched in ((str(tmp_path / "ref"), None), (url, cluster.scheduler_address)):
            ingest(src, create_store(target), "fake", shard_frames=3, on_error="skip",
                   scheduler=sched)  # round 2 rewrites shard 0 densely, the driver commits
        ref, s3 = open_store(tmp_path / "ref").domain("fake"), open_store(url).domain("fake")
        assert s3.entry["table_sha256"] == ref.entry["table_sha256"]
        assert s3.report() == ref.report()
        assert validate_store(url, deep=True) == []


def _fail_on_two(x: int) -> int:
    if x == 2:
        raise ValueError("task 2 failed")
    return x


def test_map_tasks_yields_results_and_reraises_a_task_error(cluster: Any) -> None:
    got = dict(map_tasks(cluster.scheduler_address, abs, [-3, 4, -5]))
    assert got == {0: 3, 1: 4, 2: 5}
    with pytest.raises(ValueError, match="task 2 failed"):
        list(map_tasks(cluster.scheduler_address, _fail_on_two, [1, 2, 3]))


def test_scheduler_flag_and_errors(tmp_path: Path) -> None:
    assert parse_scheduler("local").workers == (os.cpu_count() or 1)
    assert parse_scheduler("local:2").workers == 2
    assert parse_scheduler("tcp://host:8786").address == "tcp://host:8786"
    for bad in ("local:0", "local:x", "http://host", "host:8786"):
        with pytest.raises(UsageError, match="--scheduler"):
            parse_scheduler(bad)
    import dask

    store = create_store(tmp_path / "s")
    with dask.config.set({"distributed.comm.timeouts.connect": "1s"}):
        with pytest.raises(SchedulerError, match="cannot reach the Dask scheduler"):
            list(map_tasks("tcp://127.0.0.1:9", abs, [1]))
        with pytest.raises(SchedulerError, match="cannot reach"):
            ingest(FakeSource(4), store, "f", scheduler="tcp://127.0.0.1:9")
    assert store.pending_domains() == ()  # refused before the store was touched
    from dstdata.cli import main

    with pytest.raises(SystemExit) as exit_:
        main(["adjust", str(tmp_path / "s"), "--source", "f", "--into", "g", "--size", "8x8",
              "--fx", "5", "--fy", "5", "--cx", "4", "--cy", "4", "--scheduler", "local:x"])
    assert exit_.value.code == 2
    with pytest.raises(UsageError, match="not both"):
        ingest(FakeSource(4), store, "f", workers=2, scheduler="local:1")


# -- layer commands: segment, masks, dsttrain predict -------------------------------------
def _layer_store(path: Path) -> Any:
    """Domain ``d``: 7 frames 48×24 (W×H), frame 2 is 40×20 (canvas padding); shards of 3;
    a ``valid`` array that blanks the first 4 columns; pred/sup and pred/unsup depths, the
    unsup one halved on every pixel whose image is red-dominant (a "moving" thing)."""
    import numpy as np

    from dstdata.store import spec_for_frames, write_frames
    from dstdata.store.layers import write_layer
    from dstdata.testing import make_frame, make_frames
    from dstdata.types import Intrinsics

    frames = make_frames(7, size=(48, 24))
    k = frames[0].intrinsics
    frames[2] = make_frame(2, size=(40, 20), intrinsics=Intrinsics(k.fx, k.fy, k.cx, k.cy,
                                                                   40, 20))
    out = []
    for f in frames:
        h, w = f.image.shape[:2]
        valid = np.ones((h, w), np.uint8)
        valid[:, :4] = 0
        out.append(dataclasses.replace(f, extra={"valid": valid}))
    store = create_store(path)
    write_frames(store, "d", out, spec=spec_for_frames(out, shard_frames=3))
    d = store.domain("d")
    w_c, h_c = d.canvas_size
    rng = np.random.default_rng(1)
    sup = rng.uniform(5, 50, (len(d), h_c, w_c)).astype(np.float16)
    red = np.stack([d.read("image", i)[..., 0] > 128 for i in range(len(d))])
    unsup = (sup * np.where(red, 0.5, 1.0) * rng.uniform(0.98, 1.02, sup.shape)
             ).astype(np.float16)
    for name, planes in (("pred/sup", sup), ("pred/unsup", unsup)):
        d = write_layer(d, name, np.float16, lambda r, p=planes: p[r.start:r.stop],
                        attrs={"test": name})
    return store


@pytest.fixture(scope="module")
def seg_card(tmp_path_factory: pytest.TempPathFactory) -> Path:
    import numpy as np

    sys.path.insert(0, str(Path(__file__).with_name("segment")))
    try:
        from models import conv_logits_model, write_card  # type: ignore[import-not-found]
    finally:
        sys.path.pop(0)
    tmp = tmp_path_factory.mktemp("card")
    model = conv_logits_model(tmp / "m.onnx", np.eye(3))
    card: Path = write_card(tmp / "card.json", model, classes=["road", "car", "sky"],
                            map={"road": 0, "car": 13, "sky": 10})
    return card


def test_segment_and_masks_equal_the_single_process_run(tmp_path: Path, cluster: Any,
                                                        seg_card: Path) -> None:
    """An ONNX card (each worker process opens its own session) with component instances
    (their per-shard class lists staged by the tasks), then motion masks from those layers:
    both stores equal file for file — arrays, sidecars (checksums, reports), manifest."""
    from dstdata.motion import MaskParams, motion_masks
    from dstdata.segment import segment_domain

    params = MaskParams(min_road_px=10, min_vehicle_px=5)
    stores = {"ref": _layer_store(tmp_path / "ref"), "dask": _layer_store(tmp_path / "dask")}
    done: list[int] = []
    for key, store in stores.items():
        sched = cluster.scheduler_address if key == "dask" else None
        res = segment_domain(store.domain("d"), model=seg_card, instances="components",
                             scheduler=sched, progress=done.append if sched else None)
        assert res.written == ("seg/semantic", "seg/instance") and res.instances
    assert sorted(done) == [1, 3, 3]  # one step per completed task: shards of 3, 3, 1
    assert_same_store(tmp_path / "ref", tmp_path / "dask")
    for key, store in stores.items():
        sched = cluster.scheduler_address if key == "dask" else None
        m = motion_masks(open_store(store.url).domain("d"), unsup="pred/unsup", sup="pred/sup",
                         params=params, scheduler=sched)
        assert m.report["flagged_total"] > 0 and not m.unchanged
    assert_same_store(tmp_path / "ref", tmp_path / "dask")
    assert validate_store(str(tmp_path / "dask"), deep=True) == []
    # already committed: the dask run does nothing and says so
    again = motion_masks(open_store(tmp_path / "dask").domain("d"), unsup="pred/unsup",
                         sup="pred/sup", params=params, scheduler=cluster.scheduler_address)
    assert again.unchanged
    assert_same_store(tmp_path / "ref", tmp_path / "dask")


def test_predict_equals_the_single_process_run(tmp_path: Path, cluster: Any) -> None:
    """Each worker loads the checkpoint once; the layer equals an in-process predict (the
    driver's torch here uses one thread, as the workers do)."""
    import torch

    from dsttrain.predict import predict
    from dsttrain.train import train
    from dsttrain.train.config import TrainConfig

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        stores = {k: _layer_store(tmp_path / k) for k in ("ref", "dask")}
        run = tmp_path / "run"
        train(TrainConfig(store=stores["ref"].url, domains=("d",), mode="sup", out=str(run),
                          steps=1, batch=2, size=(64, 64)), progress=False)
        for key, store in stores.items():
            sched = cluster.scheduler_address if key == "dask" else None
            predict(run, store.url, "d", "net", batch=2, progress=False, scheduler=sched)
    finally:
        torch.set_num_threads(threads)
    assert_same_store(tmp_path / "ref", tmp_path / "dask")
    d = open_store(tmp_path / "dask").domain("d")
    assert d.read("pred/net", 0).any()


def test_layer_commands_refuse_a_bad_scheduler_before_writing(tmp_path: Path,
                                                              seg_card: Path) -> None:
    from dstdata.cli import main
    from dstdata.segment import segment_domain

    store = _layer_store(tmp_path / "s")
    with pytest.raises(UsageError, match="not both"):
        segment_domain(store.domain("d"), model=seg_card, workers=2, scheduler="local:1")
    for argv in (["segment", str(tmp_path / "s"), "--domain", "d", "--from-labels"],
                 ["masks", str(tmp_path / "s"), "--domain", "d", "--unsup", "pred/unsup",
                  "--sup", "pred/sup"]):
        with pytest.raises(SystemExit) as exit_:
            main([*argv, "--scheduler", "local:0"])
        assert exit_.value.code == 2
    from dsttrain.cli import main as train_main

    with pytest.raises(SystemExit) as exit_:
        train_main(["predict", str(tmp_path / "run"), str(tmp_path / "s"), "--domain", "d",
                    "--into", "x", "--scheduler", "http://nope"])
    assert exit_.value.code == 2
    assert open_store(tmp_path / "s").domain("d").layers == ("pred/sup", "pred/unsup")
