"""Shared fixtures: small stores written through the public API."""

from __future__ import annotations

import os
import signal
import uuid
from pathlib import Path

import pytest

# A shell without job control starts background jobs with SIGINT ignored, and children inherit
# that across exec: then no process the tests start can be stopped by Ctrl-C, and the Ctrl-C
# tests (exit 130, one line) hang or see exit 0.  Handling SIGINT here (Python's default
# handler) makes every child start with the default disposition again.
if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)

from dstdata.store import Store, create_store, write_frames
from dstdata.testing import make_frames

HERE = Path(__file__).resolve().parent
SHARED = HERE.parent.parent / "shared"
DEVKIT_PY = HERE.parent / ".devkit-venv" / "bin" / "python"
AV2_PY = HERE.parent / ".av2-venv" / "bin" / "python"
#: Official clients in their own environments: marker → (interpreter, how to build it, what).
CLIENT_ENVS = {
    "devkit": (DEVKIT_PY, ".ci/devkit-env.sh",
               "the nuScenes tables and projections go unchecked against the official "
               "nuscenes-devkit"),
    "av2": (AV2_PY, ".ci/av2-env.sh",
            "the Argoverse 2 intrinsics, poses and projections go unchecked against the "
            "official av2 devkit"),
}

# Child scripts and helper modules beside the tests (kill_writer.py, devkit_check.py, …) run
# their work at import; --doctest-modules must not import them.  They are never test files.
collect_ignore = [
    str(p.relative_to(HERE))
    for p in HERE.rglob("*.py")
    if not p.name.startswith("test_") and p.name not in ("conftest.py", "__init__.py")
]


def pytest_runtest_setup(item: pytest.Item) -> None:
    """Tests marked ``devkit`` need ``.devkit-venv`` (built by ``.ci/devkit-env.sh``), those
    marked ``av2`` need ``.av2-venv`` (``.ci/av2-env.sh``).  They are the only checks against
    those official clients, so under the project's strict switch (``DST_STRICT_DEVKIT=1``, set
    by ``.ci/run``) a missing environment fails them; elsewhere they skip, saying what goes
    unchecked.  The switch is the project's own: hosted CI services set ``CI=true`` for
    everyone, and the README's test command must pass there."""
    for marker, (python, script, unchecked) in CLIENT_ENVS.items():
        if item.get_closest_marker(marker) is None or python.exists():
            continue
        what = f"{python} is absent (build it with `bash {script}`): {unchecked}"
        if os.environ.get("DST_STRICT_DEVKIT", "").lower() in ("true", "1"):
            pytest.fail(f"DST_STRICT_DEVKIT=1 and {what}", pytrace=False)
        pytest.skip(what)


@pytest.fixture
def store(tmp_path: Path) -> Store:
    """A fresh empty store in a temporary folder."""
    return create_store(tmp_path / "store")


@pytest.fixture
def memory_url() -> str:
    """A unique ``memory://`` URL (the fsspec in-memory filesystem is process-global)."""
    return f"memory://dst-test-{uuid.uuid4().hex}"


@pytest.fixture
def filled_store(tmp_path: Path) -> Store:
    """A store with one committed domain ``fake``: 10 frames in 2 sequences, shards of 4."""
    s = create_store(tmp_path / "store")
    frames = make_frames(10, sequences=2, semantic=True)
    from dstdata.store import spec_for_frames

    write_frames(s, "fake", frames, spec=spec_for_frames(frames, shard_frames=4))
    return s
