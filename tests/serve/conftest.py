"""Fixtures of the serve tests: one store with every kind of plane, a server over it."""

from __future__ import annotations

from collections.abc import Iterator

import pytest
from serve_helpers import fill_store, start, stop

from dstdata.store import Store, create_store
from dstdata.view.serve import StoreServer


@pytest.fixture(scope="session")
def serve_store(tmp_path_factory: pytest.TempPathFactory) -> Store:
    """:func:`fill_store` in a temporary folder, made once for the session."""
    return fill_store(create_store(tmp_path_factory.mktemp("serve") / "store"))


@pytest.fixture(scope="module")
def server(serve_store: Store) -> Iterator[StoreServer]:
    """A server over :func:`serve_store` on a free loopback port."""
    srv, thread = start(serve_store.url)
    yield srv
    stop(srv, thread)
