"""A writer killed with SIGKILL mid-write leaves an incomplete (not corrupt) store that a
rerun completes to the same content as an uninterrupted write.

Two ways to kill: from the parent on a line the child announces (between shards), and from
inside the writer at each named crash point of its sequence (``DST_CRASHPOINT``, see
:mod:`dstdata.store._crashpoints` and ``docs/testing.md``) — between arrays, between the arrays
and the shard's table fragment, between the fragment and the manifest — on a store that already
holds another domain, which must stay byte for byte as it was.
"""

import hashlib
import importlib.util
import json
import os
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from dstdata.store import create_store, open_store, spec_for_frames, write_frames
from dstdata.testing import make_frames
from dstdata.validate import validate_store

CHILD = Path(__file__).with_name("kill_writer.py")
_spec = importlib.util.spec_from_file_location("kill_writer", CHILD)
assert _spec is not None and _spec.loader is not None
kill_writer = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(kill_writer)


def _run(url: str, crashpoint: str | None = None) -> subprocess.CompletedProcess[str]:
    env = {k: v for k, v in os.environ.items() if k != "DST_CRASHPOINT"}
    if crashpoint is not None:
        env["DST_CRASHPOINT"] = crashpoint
    return subprocess.run(
        [sys.executable, str(CHILD), url, "d"], capture_output=True, text=True, env=env
    )


def _kill_after(url: str, line: str) -> None:
    env = {k: v for k, v in os.environ.items() if k != "DST_CRASHPOINT"}
    with subprocess.Popen(
        [sys.executable, str(CHILD), url, "d"], stdout=subprocess.PIPE, text=True, env=env
    ) as proc:
        assert proc.stdout is not None
        for out in proc.stdout:
            if out.strip() == line:
                proc.send_signal(signal.SIGKILL)
                break
        proc.wait()
    assert proc.returncode == -signal.SIGKILL


def _assert_same_domain(ref: str, url: str) -> None:
    a, b = open_store(ref).domain("d"), open_store(url).domain("d")
    assert a.frames.equals(b.frames)
    assert a.array_names == b.array_names
    for name in a.array_names:
        for i in range(len(a)):
            np.testing.assert_array_equal(a.read(name, i), b.read(name, i))


@pytest.mark.parametrize("kill_at", ["start 0", "done 2", "start 5"])
def test_sigkill_then_resume_equals_uninterrupted(tmp_path: Path, kill_at: str) -> None:
    ref, url = str(tmp_path / "ref"), str(tmp_path / "killed")
    assert _run(ref).returncode == 0
    _kill_after(url, kill_at)

    findings = validate_store(url)
    assert [f.check for f in findings] == ["incomplete"], [str(f) for f in findings]
    assert findings[0].domain == "d"

    assert _run(url).returncode == 0
    assert validate_store(url, deep=True) == []
    _assert_same_domain(ref, url)


# -- kills inside a shard write, with another domain in the store ---------------------------


def _files(root: Path) -> dict[str, str]:
    """sha256 of every file under ``root``, by relative path."""
    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


def _not_d(files: dict[str, str]) -> dict[str, str]:
    """The files that do not belong to domain ``d`` (the manifest is compared separately)."""
    own = ("staging/d/", "arrays.zarr/d/", "tables/d.parquet", "reports/d.json", "dst.json")
    return {p: h for p, h in files.items() if not p.startswith(own)}


@pytest.fixture(scope="module")
def base_and_ref(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """A store holding domain ``other`` (two shards), and a copy of it to which ``d`` was
    written without interruption."""
    root = tmp_path_factory.mktemp("kill")
    base = root / "base"
    frames = make_frames(6, sequences=2, size=(40, 20), seed=5, semantic=True)
    write_frames(create_store(base), "other", frames, spec=spec_for_frames(frames, shard_frames=3))
    ref = root / "ref"
    shutil.copytree(base, ref)
    kill_writer.write(str(ref), "d")
    return base, ref


# (crash point, the shard it fires in — 0-based — or None for the commit).  Every step of
# the writer's sequence: arrays (depth, image, semantic) → fragment → … → table → manifest.
INSIDE = [
    ("after-array:depth@3", 2),  # between arrays of the third shard
    ("before-fragment@3", 2),  # all arrays of the shard written, its fragment not
    ("after-fragment@3", 2),  # shard 2 committed, shard 3 not started
    ("before-manifest", None),  # every shard and the table written, the manifest not
    ("after-manifest", None),  # manifest written, staging not yet removed
]


@pytest.mark.parametrize(("point", "shard"), INSIDE, ids=[p for p, _ in INSIDE])
def test_kill_inside_a_shard_write(
    tmp_path: Path, base_and_ref: tuple[Path, Path], point: str, shard: int | None
) -> None:
    base, ref = base_and_ref
    store = tmp_path / "store"
    shutil.copytree(base, store)
    before = _files(store)
    other_entry = json.loads((store / "dst.json").read_text())["domains"]["other"]

    run = _run(str(store), point)
    assert run.returncode == -signal.SIGKILL, (run.returncode, run.stderr[-2000:])
    announced = run.stdout.split()
    if shard is not None:  # the kill came inside that shard: it started and never finished
        assert f"start {shard}" in run.stdout and f"done {shard}" not in run.stdout, announced

    # the other domain is untouched, byte for byte, and still validates
    assert _not_d(_files(store)) == _not_d(before)
    assert json.loads((store / "dst.json").read_text())["domains"]["other"] == other_entry
    assert validate_store(str(store), domain="other", deep=True) == []
    # d is either not committed (and reported incomplete) or committed in full
    manifest = json.loads((store / "dst.json").read_text())
    if point == "after-manifest":
        assert "d" in manifest["domains"]
        _assert_same_domain(str(ref), str(store))
    else:
        assert "d" not in manifest["domains"]
        checks = [(f.check, f.domain) for f in validate_store(str(store))]
        assert checks == [("incomplete", "d")], checks

    kill_writer.write(str(store), "d")  # the rerun
    findings = [(f.check, f.severity) for f in validate_store(str(store), deep=True)]
    files = _files(store)
    # after-manifest: the staging folder whose removal the kill prevented is gone after the
    # rerun (it found the domain committed with the same plan and cleaned up)
    assert findings == []
    _assert_same_domain(str(ref), str(store))
    # the whole store equals the uninterrupted one, file for file
    assert files == _files(ref)
