"""Faults of both commands as a user meets them (issue 22, docs/cli.md "Exit status"): each
is one line on stderr with its exit status, and the store is still valid afterwards.

The commands run as real subprocesses where the fault is about the process: Ctrl-C (SIGINT to
the whole process group, as a terminal sends it, from the writer's own crash point
``DST_CRASHPOINT=after-fragment@N:INT`` so it lands mid-write every time, worker processes
included), a missing optional extra (the package blocked in ``sys.modules``), a deleted array
folder, a store folder that holds a dataset, a failed ingest.  What follows each fault —
``validate``, the rerun, ``domains remove`` — runs in-process.  The parse-level grammar (every
subcommand, Ctrl-C out of any of them) is tests/test_cli_args.py; ``domains remove`` against a
live writer's lease is tests/store/test_concurrency.py; an interrupted or failed stage of
``dsttrain run`` is tests/dsttrain/test_pipeline.py; ``train --resume`` with the store spelled
another way and Ctrl-C during ``dsttrain train`` are tests/dsttrain/test_train.py.
"""

from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
from pathlib import Path

import pytest

from dstdata.cli import main
from dstdata.store import open_store
from dstdata.synth import SynthConfig, synthesize
from dstdata.validate import validate_store

ROOT = Path(__file__).resolve().parents[1]


def _env(**extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k != "DST_CRASHPOINT"}
    return {**env, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(ROOT), **extra}


def _dstdata(*argv: str, env: dict[str, str] | None = None, block: str | None = None
             ) -> subprocess.Popen[str]:
    """``dstdata ARGV`` as its own process group (a terminal's foreground job); ``block``: a
    module made unimportable first, as if its extra were not installed."""
    code = "import sys\n"
    if block is not None:
        code += f"sys.modules[{block!r}] = None\n"
    code += "from dstdata.cli import main\nsys.exit(main(sys.argv[1:]))\n"
    return subprocess.Popen([sys.executable, "-c", code, *argv], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env or _env(),
                            start_new_session=True)


def _one_line(proc: subprocess.Popen[str], status: int, *tokens: str) -> str:
    """The process's single stderr line, after checking its exit status and tokens."""
    out, err = proc.communicate(timeout=180)
    lines = err.splitlines()
    assert proc.returncode == status, (proc.returncode, out, err)
    assert len(lines) == 1 and "Traceback" not in err, err
    for token in tokens:
        assert token in lines[0], (token, lines[0])
    return lines[0]


def _checks(url: str) -> list[tuple[str, str]]:
    return [(f.severity, f.check) for f in validate_store(url)]


@pytest.fixture(scope="module")
def kitti(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("faults") / "kitti"
    synthesize("kitti", root, SynthConfig(frames=16, size=(64, 32)))
    return root


def test_ctrl_c_with_worker_processes_leaves_a_store_that_validates_and_resumes(
        kitti: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Ctrl-C while the second shard commits, in ingest (decoding workers) and in adjust
    (workers writing shards): exit 130, one line, every process of the group stopped quietly;
    validate passes (a warning: the domain is incomplete); the same command resumes."""
    store = str(tmp_path / "store")
    ctrl_c = _env(DST_CRASHPOINT="after-fragment@2:INT")
    ingest = ["ingest", "kitti", str(kitti), store, "--shard-frames", "2"]
    _one_line(_dstdata(*ingest, "--workers", "2", env=ctrl_c), 130,
              "interrupted: dstdata ingest stopped by Ctrl-C", "rerun the same command")
    assert _checks(store) == [("warning", "incomplete")]
    assert main(["info", store]) == 0 and "incomplete (being written): kitti" in (
        capsys.readouterr().out)
    assert main(ingest) == 0  # resumed in this process (the worker count is no part of it)
    assert "16 frames, 6 shards written, 2 resumed" in capsys.readouterr().out

    adjust = ["adjust", store, "--source", "kitti", "--target", "kitti", "--size", "64x32",
              "--into", "k64"]
    _one_line(_dstdata(*adjust, "--workers", "2", env=ctrl_c), 130,
              "interrupted: dstdata adjust stopped")
    assert _checks(store) == [("warning", "incomplete")]
    # each worker counts its own fragments: at least the interrupting worker's two are in
    done = len(list((Path(store) / "staging" / "k64" / "shards").iterdir()))
    assert 2 <= done < 8
    assert main(adjust) == 0 and f"{8 - done} shards written" in capsys.readouterr().out
    assert validate_store(store, deep=True) == []


def test_a_missing_extra_is_one_line_naming_it(kitti: Path, tmp_path: Path) -> None:
    """An s3:// store without s3fs, --scheduler without Dask: one line naming the extra's
    pip install, exit 1, nothing written."""
    store = str(tmp_path / "store")
    assert main(["ingest", "kitti", str(kitti), store, "--limit", "4"]) == 0
    s3 = _dstdata("info", "s3://bucket/store", block="s3fs")
    dask = _dstdata("adjust", store, "--source", "kitti", "--target", "kitti", "--size",
                    "64x32", "--into", "k", "--scheduler", "local:1", block="distributed")
    _one_line(s3, 1, "MissingExtraError: the store s3://bucket/store", "'s3fs'",
              "pip install 'dst[s3]'")
    _one_line(dask, 1, "MissingExtraError: --scheduler", "'distributed'",
              "pip install 'dst[dask]'")
    assert open_store(store).domains == ("kitti",) and open_store(store).pending_domains() == ()
    assert validate_store(store, deep=True) == []


def test_a_deleted_array_folder_is_a_corrupt_store_error_and_the_domain_removable(
        kitti: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    store = tmp_path / "store"
    assert main(["ingest", "kitti", str(kitti), str(store), "--limit", "4"]) == 0
    assert main(["ingest", "kitti", str(kitti), str(store), "--limit", "2", "--domain",
                 "other"]) == 0
    capsys.readouterr()
    for path in sorted((store / "arrays.zarr" / "kitti" / "depth").rglob("*"), reverse=True):
        path.unlink() if path.is_file() else path.rmdir()
    (store / "arrays.zarr" / "kitti" / "depth").rmdir()
    _one_line(_dstdata("show", str(store), "--domain", "kitti", "--out",
                       str(tmp_path / "p.png")), 1,
              "CorruptStoreError: ", "domain 'kitti'", "array 'depth'",
              "arrays.zarr/kitti/depth is missing")
    assert ("error", "arrays") in _checks(str(store))
    assert main(["domains", "remove", str(store), "kitti"]) == 0
    assert "removed domain kitti" in capsys.readouterr().out
    assert validate_store(str(store), deep=True) == []
    assert open_store(store).domains == ("other",)


def test_ingest_refuses_a_dataset_folder_as_its_store(kitti: Path, tmp_path: Path) -> None:
    """The dataset's own folder as STORE: refused before anything is written there; an empty
    folder or an existing store is fine."""
    before = sorted(p.name for p in kitti.iterdir())
    _one_line(_dstdata("ingest", "kitti", str(kitti), str(kitti)), 1,
              f"StoreError: {kitti}: this folder holds files that are not a store's",
              "2011_09_26", "choose another path")
    assert sorted(p.name for p in kitti.iterdir()) == before  # no dst.json among its files
    empty = tmp_path / "empty"
    empty.mkdir()
    assert main(["ingest", "kitti", str(kitti), str(empty), "--limit", "2"]) == 0
    assert main(["ingest", "kitti", str(kitti), str(empty), "--limit", "2", "--domain",
                 "again"]) == 0
    assert open_store(empty).domains == ("again", "kitti")


def test_an_ingest_failed_on_a_bad_frame_validates_and_domains_remove_drops_it(
        kitti: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """A truncated image under --on-error raise: one line naming the frame, exit 1; validate
    passes with the unfinished write as a warning; domains list shows it; domains remove
    drops its staging and the store is clean."""
    import shutil

    root = tmp_path / "kitti"
    shutil.copytree(kitti, root)
    image = sorted(root.rglob("image_02/data/*.png"))[5]
    image.write_bytes(image.read_bytes()[:100])
    store = str(tmp_path / "store")
    _one_line(_dstdata("ingest", "kitti", str(root), store, "--shard-frames", "2"), 1,
              f"/{image.stem}", "image")
    assert _checks(store) == [("warning", "incomplete")]
    capsys.readouterr()
    assert main(["domains", "list", store]) == 0
    assert "kitti: unfinished write" in capsys.readouterr().out
    assert main(["domains", "remove", store, "kitti"]) == 0
    assert "removed unfinished write of domain kitti" in capsys.readouterr().out
    assert _checks(store) == [] and open_store(store).pending_domains() == ()
    assert main(["domains", "remove", store, "kitti"]) == 1
    assert capsys.readouterr().err.startswith("DomainNotFoundError: ")


def test_the_readme_test_command_passes_under_ci_true(monkeypatch: pytest.MonkeyPatch) -> None:
    """Hosted CI services set CI=true for every job: the devkit tests then skip when their
    environment is absent; only the project's own DST_STRICT_DEVKIT=1 (.ci/run) fails them."""
    spec = importlib.util.spec_from_file_location("conftest_copy", ROOT / "tests" / "conftest.py")
    assert spec is not None and spec.loader is not None
    conftest = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(conftest)
    monkeypatch.setattr(conftest, "CLIENT_ENVS", {
        "devkit": (ROOT / "no-such-venv" / "bin" / "python", ".ci/devkit-env.sh", "unchecked")})

    class Item:
        def get_closest_marker(self, name: str) -> object | None:
            return object() if name == "devkit" else None

    monkeypatch.setenv("CI", "true")
    monkeypatch.delenv("DST_STRICT_DEVKIT", raising=False)
    with pytest.raises(pytest.skip.Exception):
        conftest.pytest_runtest_setup(Item())
    monkeypatch.setenv("DST_STRICT_DEVKIT", "1")
    with pytest.raises(pytest.fail.Exception, match="DST_STRICT_DEVKIT=1"):
        conftest.pytest_runtest_setup(Item())

