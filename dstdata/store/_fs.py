"""Filesystem access for the store: local paths and fsspec URLs, atomic whole-file writes."""

from __future__ import annotations

import hashlib
import os
import uuid
from dataclasses import dataclass
from typing import Any

import fsspec
from fsspec.implementations.local import LocalFileSystem

from dstdata.errors import MissingExtraError, StoreError

__all__ = ["StoreLocation", "sha256_hex"]


def sha256_hex(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


#: URL protocol → the fsspec backend package that reads it
_BACKENDS = {"s3": "s3fs", "s3a": "s3fs", "gs": "gcsfs", "gcs": "gcsfs", "az": "adlfs",
             "abfs": "adlfs"}


@dataclass(frozen=True)
class StoreLocation:
    """Where a store lives: an fsspec filesystem and the root path on it.

    ``url`` is a local path (``/data/store``) or an fsspec URL (``memory://store``,
    ``file:///data/store``, ``s3://bucket/store`` with the matching fsspec backend installed).
    """

    url: str
    fs: Any
    root: str

    @classmethod
    def parse(cls, url: str | os.PathLike[str]) -> StoreLocation:
        text = os.fspath(url)
        if "://" not in text:
            text = os.path.abspath(text)
        try:
            fs, root = fsspec.core.url_to_fs(text)
        except ImportError as exc:  # the protocol's fsspec backend is not installed
            proto = text.split("://", 1)[0]
            module = _BACKENDS.get(proto)
            if module is None:
                raise StoreError(f"{text}: cannot open {proto}:// URLs here ({exc})") from None
            raise MissingExtraError(f"the store {text}", module=module) from None
        except ValueError as exc:  # "Protocol not known"
            raise StoreError(f"{text}: not a path or a URL fsspec knows ({exc})") from None
        return cls(url=text, fs=fs, root=root.rstrip("/") or "/")

    @property
    def is_local(self) -> bool:
        return isinstance(self.fs, LocalFileSystem)

    def path(self, *parts: str) -> str:
        return "/".join([self.root, *parts])

    def zarr_url(self) -> str:
        """URL (or local path) of the ``arrays.zarr`` hierarchy."""
        if self.is_local:
            return self.path("arrays.zarr")
        proto = self.fs.protocol[0] if isinstance(self.fs.protocol, tuple) else self.fs.protocol
        return f"{proto}://{self.path('arrays.zarr').lstrip('/')}"

    def _fresh(self, path: str) -> str:
        """``path``, after dropping the filesystem's cached listings of it and its parents:
        other processes (a Dask worker, the single-host pool) write shards and markers, and
        s3fs would otherwise answer ``exists``/``ls`` from a listing made before them."""
        if not self.is_local:
            self.fs.invalidate_cache(path)
        return path

    def exists(self, *parts: str) -> bool:
        return bool(self.fs.exists(self._fresh(self.path(*parts))))

    def read_bytes(self, *parts: str) -> bytes:
        data: bytes = self.fs.cat_file(self.path(*parts))
        return data

    def write_atomic(self, data: bytes, *parts: str) -> None:
        """Write ``data`` to a temporary sibling, then rename it into place.

        A reader sees either the old file or the whole new one, never a partial one.
        """
        target = self.path(*parts)
        parent = target.rsplit("/", 1)[0]
        self.fs.makedirs(parent, exist_ok=True)
        tmp = f"{target}.{uuid.uuid4().hex}.partial"
        try:
            with self.fs.open(tmp, "wb") as f:
                f.write(data)
                if self.is_local:
                    f.flush()
                    os.fsync(f.fileno())
            if self.is_local:
                os.replace(tmp, target)
            else:
                self.fs.mv(tmp, target)
        except BaseException:
            if self.fs.exists(tmp):
                self.fs.rm(tmp)
            raise

    def listdir(self, *parts: str) -> list[str]:
        p = self._fresh(self.path(*parts))
        if not self.fs.exists(p):
            return []
        return sorted(x.rstrip("/").rsplit("/", 1)[-1] for x in self.fs.ls(p, detail=False))

    def remove(self, *parts: str) -> None:
        p = self.path(*parts)
        if self.fs.exists(p):
            self.fs.rm(p, recursive=True)

    def size_on_disk(self, *parts: str) -> int:
        p = self.path(*parts)
        if not self.fs.exists(p):
            return 0
        return int(self.fs.du(p, total=True))
