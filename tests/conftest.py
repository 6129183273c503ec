"""Shared fixtures: small stores written through the public API."""

from __future__ import annotations

import uuid
from pathlib import Path

import pytest

from dstdata.store import Store, create_store, write_frames
from dstdata.testing import make_frames

SHARED = Path(__file__).resolve().parents[1].parent / "shared"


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
