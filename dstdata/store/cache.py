"""Reading a remote store's committed domains through a bounded local cache
(``open_store(url, cache=DIR, cache_max_bytes=N)``).

Training reads every frame once an epoch; on an object store that is one request per shard
and array each epoch.  With a cache folder, the first read of a file (a shard file, a
table, a Zarr ``zarr.json``) downloads it whole into the cache and every later read — the
next epoch, another DataLoader worker on this machine — is served from the local copy.

**Versions.** A committed domain's files never change while it stays committed with the same
manifest entry: rewriting a domain (``--overwrite``, ``repair``, a new layer) changes its entry
(table checksum, layers).  So each domain is cached under ``DIR/<key>`` where ``key`` hashes
the store URL, the domain name and its manifest entry: a rewritten domain is read into a
fresh folder and never from stale copies.  The manifest itself, staging files and leases are
never cached; writes never go through the cache.

**The bound.** ``cache_max_bytes`` limits the bytes of every cached file under ``DIR``
together (all domains and versions: an old version's files age out like any other); it is
passed only while files it would evict are being read at that moment.  When a
download would pass the limit, the least recently used whole files are evicted first
(recency is each file's modification time, bumped on every read, so it is shared by every
process using the folder).  A file larger than the limit on its own is served from memory
and not kept.  Without a limit the cache grows until ``DIR`` is deleted.

**Processes.** Any number of processes (DataLoader workers, concurrent training jobs on one
machine) may share ``DIR``:

* a download lands through a temporary name and a rename, so nobody sees a partial file and a
  reader killed mid-download leaves none behind (stale temporary files are removed by the
  next eviction);
* eviction (and the rename that adds a file) runs under an exclusive ``flock`` of
  ``DIR/.dst-cache.lock``, so two processes never evict past each other's accounting;
* a reader holds a shared ``flock`` on the cached file while it reads it, and eviction skips
  any file it cannot lock exclusively at once — a file in use is never evicted under a
  reader.  (Even an evicted file would still read whole through an open descriptor: POSIX
  keeps an unlinked file's data until the last descriptor closes.)

A reader that finds its file evicted between two reads downloads it again: correct, only
slower — a bound smaller than an epoch's files makes every epoch download again (MosaicML
Streaming's users report the same thrashing with a ``cache_limit`` below the dataset).

Why not fsspec's own ``simplecache``/``filecache``: Zarr reads a shard's index with a
suffix request (``_cat_file(path, start=-n)``), which their async ``_cat_file`` seeks to as
an absolute offset (an ``OSError``); ``filecache``'s async path does not record what it
downloaded (every read downloads again); both write the cached copy in place, so a reader
killed mid-download leaves a truncated file that later reads take as whole; and neither
bounds the folder with readers in other processes.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import hashlib
import io
import json
import os
import time
import uuid
from collections.abc import Iterator
from typing import Any

from fsspec.spec import AbstractFileSystem

__all__ = ["CachedReadFileSystem", "cache_usage", "domain_cache_key", "zarr_store"]

LOCK_NAME = ".dst-cache.lock"
PARTIAL = ".partial"
#: A temporary download older than this (s) belongs to a dead reader and is removed.
STALE_PARTIAL_S = 3600.0


def domain_cache_key(url: str, name: str, entry: dict[str, Any]) -> str:
    """Folder name of domain ``name``'s cache: a hash of the store URL, the name and the
    domain's manifest entry (changes whenever the domain is rewritten)."""
    text = json.dumps({"url": url, "domain": name, "entry": entry}, sort_keys=True)
    return f"{name}-{hashlib.sha256(text.encode()).hexdigest()[:20]}"


def _cached_files(root: str) -> Iterator[os.DirEntry[str]]:
    """Every cached copy under ``root`` (one level of domain folders); temporary downloads
    and the lock file excluded."""
    try:
        tops = list(os.scandir(root))
    except FileNotFoundError:
        return
    for top in tops:
        if not top.is_dir(follow_symlinks=False):
            continue
        try:
            inner = list(os.scandir(top.path))
        except FileNotFoundError:
            continue
        for e in inner:
            if e.is_file(follow_symlinks=False):
                yield e


def cache_usage(root: str | os.PathLike[str]) -> int:
    """Bytes of the cached copies under cache folder ``root``."""
    total = 0
    for e in _cached_files(os.fspath(root)):
        if PARTIAL in e.name:
            continue
        with contextlib.suppress(FileNotFoundError):
            total += e.stat(follow_symlinks=False).st_size
    return total


@contextlib.contextmanager
def _folder_lock(root: str) -> Iterator[None]:
    """The cache folder's exclusive lock (eviction and adding files)."""
    fd = os.open(os.path.join(root, LOCK_NAME), os.O_RDWR | os.O_CREAT, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)  # closing drops the lock


class CachedReadFileSystem(AbstractFileSystem):
    """A read-only view of ``target`` (any fsspec filesystem) whose file contents come from
    whole-file copies in ``storage`` (a folder inside the cache folder ``root``, default its
    parent); listings and ``info`` go to ``target``.  ``max_bytes`` bounds every copy under
    ``root`` together (None: unbounded).

    ``fetched`` counts the files downloaded by this instance, ``evicted`` the files it
    evicted (from any domain folder of ``root``)."""

    protocol = "dstcache"
    cachable = False

    def __init__(self, target: Any, storage: str, *, root: str | None = None,
                 max_bytes: int | None = None) -> None:
        super().__init__()
        if max_bytes is not None and max_bytes < 1:
            raise ValueError(f"cache_max_bytes={max_bytes}: expected a positive byte count")
        self.target = target
        self.storage = storage
        self.root = os.path.dirname(os.path.abspath(storage)) if root is None else root
        self.max_bytes = max_bytes
        self.fetched = 0
        self.evicted = 0
        os.makedirs(storage, exist_ok=True)

    def _strip_protocol(self, path: str) -> str:
        stripped: str = self.target._strip_protocol(path)
        return stripped

    def local_path(self, path: str) -> str:
        """Where the cached copy of remote ``path`` lives (whether or not it is there yet)."""
        name = hashlib.sha256(self._strip_protocol(path).encode()).hexdigest()
        return os.path.join(self.storage, name)

    # -- filling and evicting ----------------------------------------------------------
    def _download(self, path: str) -> bytes:
        data: bytes = self.target.cat_file(self._strip_protocol(path))
        self.fetched += 1
        return data

    def _store(self, local: str, data: bytes) -> bool:
        """Add ``data`` as ``local`` within the bound; False when it is not kept (larger than
        the bound on its own)."""
        if self.max_bytes is not None and len(data) > self.max_bytes:
            return False
        tmp = f"{local}.{uuid.uuid4().hex}{PARTIAL}"
        with open(tmp, "wb") as f:
            f.write(data)
        try:
            with _folder_lock(self.root):
                if self.max_bytes is not None:
                    self._evict(len(data), keep=local)
                os.replace(tmp, local)
                _touch(local)
        finally:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(tmp)
        return True

    def _evict(self, incoming: int, *, keep: str) -> None:
        """Under the folder lock: remove least recently used copies until ``incoming`` more
        bytes fit the bound; files a reader holds (shared lock) are skipped."""
        assert self.max_bytes is not None
        entries = []
        total = 0
        now = time.time()
        for e in _cached_files(self.root):
            try:
                st = e.stat(follow_symlinks=False)
            except FileNotFoundError:
                continue
            if PARTIAL in e.name:
                if now - st.st_mtime > STALE_PARTIAL_S:  # a dead reader's download
                    with contextlib.suppress(FileNotFoundError):
                        os.unlink(e.path)
                continue
            if e.path == keep:  # being replaced by the same content
                continue
            total += st.st_size
            entries.append((st.st_mtime_ns, e.path, st.st_size))
        entries.sort()
        for _, path, size in entries:
            if total + incoming <= self.max_bytes:
                break
            if _evict_unused(path):
                total -= size
                self.evicted += 1

    # -- reading -----------------------------------------------------------------------
    @contextlib.contextmanager
    def reading(self, path: str) -> Iterator[Any]:
        """An open binary file with the bytes of ``path`` — the cached copy, held under a
        shared lock (so it is not evicted meanwhile) and marked as just used — downloading it
        first when it is not cached (:class:`FileNotFoundError` when the remote file does not
        exist)."""
        local = self.local_path(path)
        for _ in range(3):  # an eviction may remove the copy between download and open
            try:
                f = open(local, "rb")
            except FileNotFoundError:
                data = self._download(path)
                if not self._store(local, data):
                    yield io.BytesIO(data)
                    return
                continue
            try:
                fcntl.flock(f.fileno(), fcntl.LOCK_SH)
                _touch(local)  # most recently used (shared with other processes)
                yield f
            finally:
                f.close()  # drops the shared lock
            return
        yield io.BytesIO(self._download(path))  # evicted over and over: serve it uncached

    def fetch(self, path: str) -> str:
        """The local copy of ``path``, downloading it whole first if it is not cached yet
        (:class:`FileNotFoundError` when the remote file does not exist).  With a bound, the
        copy may be evicted once no reader holds it; read through :meth:`reading`."""
        local = self.local_path(path)
        if not os.path.exists(local):
            self._store(local, self._download(path))
        return local

    def cat_file(
        self, path: str, start: int | None = None, end: int | None = None, **kwargs: Any
    ) -> bytes:
        """Bytes ``start:end`` of ``path`` (negative offsets count from the end, as fsspec's
        ``cat_file``), read from the cached copy."""
        with self.reading(path) as f:
            size = f.seek(0, os.SEEK_END)
            lo = 0 if start is None else (max(0, size + start) if start < 0 else start)
            hi = size if end is None else (max(0, size + end) if end < 0 else min(end, size))
            f.seek(lo)
            data: bytes = f.read(max(0, hi - lo))
            return data

    def _open(self, path: str, mode: str = "rb", **kwargs: Any) -> Any:
        if "r" not in mode or "+" in mode:
            raise PermissionError(f"{path}: the store cache is read-only")
        return io.BytesIO(self.cat_file(path))

    def exists(self, path: str, **kwargs: Any) -> bool:
        return os.path.exists(self.local_path(path)) or bool(self.target.exists(path))

    def info(self, path: str, **kwargs: Any) -> dict[str, Any]:
        local = self.local_path(path)
        with contextlib.suppress(FileNotFoundError):
            return {"name": self._strip_protocol(path), "size": os.path.getsize(local),
                    "type": "file"}
        info: dict[str, Any] = self.target.info(path, **kwargs)
        return info

    def ls(self, path: str, detail: bool = True, **kwargs: Any) -> Any:
        return self.target.ls(path, detail=detail, **kwargs)


def _touch(path: str) -> None:
    """Mark ``path`` as used now, to the nanosecond (file systems stamp writes with a coarser
    clock, which would tie files used within a few milliseconds)."""
    now = time.time_ns()
    with contextlib.suppress(FileNotFoundError):
        os.utime(path, ns=(now, now))


def _evict_unused(path: str) -> bool:
    """Remove cached copy ``path`` unless a reader holds it; True when removed."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except FileNotFoundError:
        return True
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as e:
            if e.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                return False  # in use
            raise
        with contextlib.suppress(FileNotFoundError):
            os.unlink(path)
        return True
    finally:
        os.close(fd)


def zarr_store(fs: CachedReadFileSystem, path: str) -> Any:
    """A read-only Zarr store of the hierarchy at ``path`` read through ``fs``."""
    from fsspec.implementations.asyn_wrapper import AsyncFileSystemWrapper
    from zarr.storage import FsspecStore

    return FsspecStore(AsyncFileSystemWrapper(fs, asynchronous=True), path=path, read_only=True)
