"""Reading a remote store's committed domains through a local cache (``open_store(url,
cache=DIR)``).

Training reads every frame once an epoch; on an object store that is one request per shard
and array each epoch.  With a cache folder, the first read of a file (a shard file, a
table, a Zarr ``zarr.json``) downloads it whole into the cache and every later read — the
next epoch, another DataLoader worker on this machine — is served from the local copy, so a
second epoch makes no request at all.

A committed domain's files never change while it stays committed with the same manifest
entry: rewriting a domain (``--overwrite``, ``repair``, a new layer) changes its entry
(table checksum, layers).  So each domain is cached under ``DIR/<key>`` where ``key`` hashes
the store URL, the domain name and its manifest entry: a rewritten domain is read into a
fresh folder and never from stale copies.  The manifest itself, staging files and leases
are never cached; writes never go through the cache.  Files land in the cache through a
temporary name and a rename, so a reader killed mid-download leaves no partial file, and
several processes may share one cache folder.  Old folders are not removed automatically;
delete ``DIR`` (or its subfolders) to reclaim space.

Why not fsspec's own ``simplecache``/``filecache``: Zarr reads a shard's index with a
suffix request (``_cat_file(path, start=-n)``), which their async ``_cat_file`` seeks to as
an absolute offset (an ``OSError``); ``filecache``'s async path does not record what it
downloaded (every read downloads again); and both write the cached copy in place, so a
reader killed mid-download leaves a truncated file that later reads take as whole.
"""

from __future__ import annotations

import hashlib
import json
import os
import uuid
from typing import Any

from fsspec.spec import AbstractFileSystem

__all__ = ["CachedReadFileSystem", "domain_cache_key", "zarr_store"]


def domain_cache_key(url: str, name: str, entry: dict[str, Any]) -> str:
    """Folder name of domain ``name``'s cache: a hash of the store URL, the name and the
    domain's manifest entry (changes whenever the domain is rewritten)."""
    text = json.dumps({"url": url, "domain": name, "entry": entry}, sort_keys=True)
    return f"{name}-{hashlib.sha256(text.encode()).hexdigest()[:20]}"


class CachedReadFileSystem(AbstractFileSystem):
    """A read-only view of ``target`` (any fsspec filesystem) whose file contents come from
    whole-file copies in ``storage``; listings and ``info`` go to ``target``.

    ``fetched`` counts the files downloaded by this instance (the rest were cache hits)."""

    protocol = "dstcache"
    cachable = False

    def __init__(self, target: Any, storage: str) -> None:
        super().__init__()
        self.target = target
        self.storage = storage
        self.fetched = 0
        os.makedirs(storage, exist_ok=True)

    def _strip_protocol(self, path: str) -> str:
        stripped: str = self.target._strip_protocol(path)
        return stripped

    def local_path(self, path: str) -> str:
        """Where the cached copy of remote ``path`` lives (whether or not it is there yet)."""
        name = hashlib.sha256(self._strip_protocol(path).encode()).hexdigest()
        return os.path.join(self.storage, name)

    def fetch(self, path: str) -> str:
        """The local copy of ``path``, downloading it whole first if it is not cached yet
        (:class:`FileNotFoundError` when the remote file does not exist)."""
        local = self.local_path(path)
        if not os.path.exists(local):
            data = self.target.cat_file(self._strip_protocol(path))
            tmp = f"{local}.{uuid.uuid4().hex}.partial"
            with open(tmp, "wb") as f:
                f.write(data)
            os.replace(tmp, local)
            self.fetched += 1
        return local

    def cat_file(
        self, path: str, start: int | None = None, end: int | None = None, **kwargs: Any
    ) -> bytes:
        """Bytes ``start:end`` of ``path`` (negative offsets count from the end, as fsspec's
        ``cat_file``), read from the cached copy."""
        local = self.fetch(path)
        size = os.path.getsize(local)
        lo = 0 if start is None else (max(0, size + start) if start < 0 else start)
        hi = size if end is None else (max(0, size + end) if end < 0 else min(end, size))
        with open(local, "rb") as f:
            f.seek(lo)
            return f.read(max(0, hi - lo))

    def _open(self, path: str, mode: str = "rb", **kwargs: Any) -> Any:
        if "r" not in mode or "+" in mode:
            raise PermissionError(f"{path}: the store cache is read-only")
        return open(self.fetch(path), mode)

    def exists(self, path: str, **kwargs: Any) -> bool:
        return os.path.exists(self.local_path(path)) or bool(self.target.exists(path))

    def info(self, path: str, **kwargs: Any) -> dict[str, Any]:
        local = self.local_path(path)
        if os.path.exists(local):
            return {"name": self._strip_protocol(path), "size": os.path.getsize(local),
                    "type": "file"}
        info: dict[str, Any] = self.target.info(path, **kwargs)
        return info

    def ls(self, path: str, detail: bool = True, **kwargs: Any) -> Any:
        return self.target.ls(path, detail=detail, **kwargs)


def zarr_store(fs: CachedReadFileSystem, path: str) -> Any:
    """A read-only Zarr store of the hierarchy at ``path`` read through ``fs``."""
    from fsspec.implementations.asyn_wrapper import AsyncFileSystemWrapper
    from zarr.storage import FsspecStore

    return FsspecStore(AsyncFileSystemWrapper(fs, asynchronous=True), path=path, read_only=True)
