"""The distribution: every package folder listed in pyproject.toml, one version everywhere,
``--version`` on both commands, the schema files found where each install puts them, and a
wheel (a non-editable install) that carries them (and ``dstdata serve``'s page) and validates
a store from another folder."""

from __future__ import annotations

import importlib.metadata
import os
import shutil
import subprocess
import sys
import sysconfig
import tomllib
from pathlib import Path

import pytest

import dstdata
import dsttrain
from dstdata import schema_files
from dstdata.cli import main as dstdata_main
from dsttrain.cli import main as dsttrain_main

ROOT = Path(__file__).resolve().parents[1]
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())


def _package_folders() -> set[str]:
    return {
        ".".join(p.parent.relative_to(ROOT).parts)
        for top in ("dstdata", "dsttrain")
        for p in (ROOT / top).rglob("__init__.py")
    }


def test_every_package_folder_is_listed() -> None:
    """pyproject lists the packages (the schemas' mapping rules out a find): a package folder
    missing from the list would be missing from every wheel."""
    listed = set(PYPROJECT["tool"]["setuptools"]["packages"])
    missing = _package_folders() - listed
    assert not missing, f"add {sorted(missing)} to [tool.setuptools] packages in pyproject.toml"
    stale = listed - _package_folders() - {"dstdata.schemas"}
    assert not stale, f"pyproject.toml lists packages that do not exist: {sorted(stale)}"
    assert PYPROJECT["tool"]["setuptools"]["package-dir"] == {"dstdata.schemas": "schemas"}


def test_one_version() -> None:
    version = PYPROJECT["project"]["version"]
    assert dstdata.__version__ == dsttrain.__version__ == version
    assert importlib.metadata.version("dst") == version


@pytest.mark.parametrize(("main", "prog"), [(dstdata_main, "dstdata"), (dsttrain_main, "dsttrain")])
def test_version_flag(main, prog, capsys) -> None:
    with pytest.raises(SystemExit) as e:
        main(["--version"])
    assert e.value.code == 0
    assert capsys.readouterr().out == f"{prog} {dstdata.__version__}\n"


def test_schemas_dir_order(tmp_path, monkeypatch) -> None:
    """``$DST_SCHEMAS_DIR``, then the copy beside the package (a wheel), then the source tree."""
    monkeypatch.delenv("DST_SCHEMAS_DIR", raising=False)
    assert schema_files.schemas_dir() == ROOT / "schemas"  # the editable install of the tests
    package = tmp_path / "site" / "dstdata"
    (package / "schemas").mkdir(parents=True)
    monkeypatch.setattr(schema_files, "_PACKAGE", package)
    assert schema_files.schemas_dir() == package / "schemas"
    monkeypatch.setenv("DST_SCHEMAS_DIR", str(tmp_path / "mine"))
    assert schema_files.schemas_dir() == tmp_path / "mine"
    monkeypatch.delenv("DST_SCHEMAS_DIR")
    (package / "schemas").rmdir()
    assert schema_files.schemas_dir() == tmp_path / "site" / "schemas"
    assert {p.name for p in (ROOT / "schemas").glob("*.json")} >= {
        "frames-v1.json", "manifest-v1.json", "intrinsics-v1.json", "segmenter-v1.json"}


_STORE = """
import sys
from dstdata.store import create_store, spec_for_frames, write_frames
from dstdata.testing import make_frames
frames = make_frames(4)
write_frames(create_store(sys.argv[1]), "d", frames, spec=spec_for_frames(frames, shard_frames=2))
"""


@pytest.mark.slow
def test_wheel_carries_the_schemas(tmp_path) -> None:
    """``pip install`` of the wheel into a fresh environment (its dependencies taken from this
    one, so nothing is downloaded but the build backend), then from another folder: both
    ``--version`` flags, and ``dstdata validate`` on a store, which reads the frames and
    manifest schemas from the installed package — never from this source tree."""
    src = tmp_path / "src"  # a clean copy: no build/ or egg-info left by earlier builds
    src.mkdir()
    for name in ("pyproject.toml", "README.md"):
        shutil.copy(ROOT / name, src / name)
    for name in ("dstdata", "dsttrain", "schemas"):
        shutil.copytree(ROOT / name, src / name,
                        ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
    env = {k: v for k, v in os.environ.items()
           if k not in ("PYTHONPATH", "DST_SCHEMAS_DIR", "VIRTUAL_ENV")}
    run = dict(capture_output=True, text=True, env=env, cwd=tmp_path, timeout=300)
    pip = [sys.executable, "-m", "pip", "--disable-pip-version-check", "-q"]
    built = subprocess.run([*pip, "wheel", "--no-deps", "-w", str(tmp_path / "dist"), str(src)],
                           **run)
    assert built.returncode == 0, built.stderr[-2000:]
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True, **run)
    python = venv / "bin" / "python"
    wheel = next((tmp_path / "dist").glob("dst-*.whl"))
    done = subprocess.run([*pip, "--python", str(python), "install", "--no-deps", str(wheel)],
                          **run)
    assert done.returncode == 0, done.stderr[-2000:]
    site = Path(subprocess.run([str(python), "-c", "import sysconfig; "
                                "print(sysconfig.get_paths()['purelib'])"],
                               check=True, **run).stdout.strip())
    # the dependencies (numpy, zarr, torch …) from this environment, after the wheel's own files
    (site / "_deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    run["cwd"] = elsewhere
    where = subprocess.run([str(python), "-c", "import dstdata, dstdata.schema_files as s; "
                            "print(dstdata.__file__); print(s.schemas_dir())"],
                           check=True, **run).stdout.split()
    assert Path(where[0]).is_relative_to(site) and Path(where[1]) == site / "dstdata" / "schemas"
    assert (site / "dstdata" / "view" / "serve" / "static" / "index.html").is_file()  # serve's page
    for prog in ("dstdata", "dsttrain"):
        out = subprocess.run([str(venv / "bin" / prog), "--version"], **run)
        assert (out.returncode, out.stdout) == (0, f"{prog} {dstdata.__version__}\n"), out.stderr
    subprocess.run([str(python), "-c", _STORE, "store"], check=True, **run)
    out = subprocess.run([str(venv / "bin" / "dstdata"), "validate", "store"], **run)
    assert out.returncode == 0, out.stdout + out.stderr
