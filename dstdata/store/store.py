"""Opening and creating stores, and reading committed domains.

A store is a folder (or fsspec URL) holding ``dst.json`` (the manifest, rewritten atomically;
a domain exists once the manifest lists it), ``arrays.zarr/<domain>/<array>`` (Zarr v3) and
``tables/<domain>.parquet`` (the frames table).  See ``docs/store-format.md``.
"""

from __future__ import annotations

import json
import logging
import os
from collections.abc import Iterator, Mapping, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
import pyarrow as pa
import zarr
from numpy.typing import NDArray

from dstdata._version import __version__
from dstdata.errors import (
    ArrayNotFoundError,
    CorruptStoreError,
    DomainNotFoundError,
    FrameIndexError,
    IncompleteStoreError,
    StoreError,
    StoreExistsError,
    UsageError,
)
from dstdata.store import reading
from dstdata.store._fs import StoreLocation
from dstdata.store.lock import check_staging_free, clear_staging, list_leases, store_lock
from dstdata.store.reading import FrameBatch, load_table, quiet_zarr
from dstdata.store.rows import row_frame, row_intrinsics
from dstdata.store.schema import FORMAT_NAME, FORMAT_VERSION, parse_format_version
from dstdata.types import Frame, Intrinsics

if TYPE_CHECKING:
    from dstdata.store.layers import LayerWriter
    from dstdata.store.writer import DomainSpec, DomainWriter

__all__ = ["MANIFEST", "Domain", "Store", "create_store", "open_store"]

log = logging.getLogger(__name__)

MANIFEST = "dst.json"


#: what a store folder holds (docs/store-format.md); hidden files (``.dst.lock``,
#: ``.DS_Store`` …) are not counted
STORE_ENTRIES = frozenset({MANIFEST, "arrays.zarr", "tables", "staging", "reports", "layers",
                           "layer-staging"})


def _foreign_entries(loc: StoreLocation) -> list[str]:
    """The entries of the store's folder that no store has (empty when it is absent)."""
    if not loc.fs.isdir(loc.root):
        return []
    names = sorted(p.rstrip("/").rsplit("/", 1)[-1] for p in loc.fs.ls(loc.root, detail=False))
    return [n for n in names if n not in STORE_ENTRIES and not n.startswith(".")]


def _dumps(obj: Any) -> bytes:
    return (json.dumps(obj, indent=2, sort_keys=True) + "\n").encode()


class Store:
    """A store at a local path or fsspec URL.  Use :func:`open_store` / :func:`create_store`."""

    def __init__(
        self, location: StoreLocation, manifest: dict[str, Any], *,
        cache: str | os.PathLike[str] | None = None, cache_max_bytes: int | None = None,
    ) -> None:
        self.location = location
        self._manifest = manifest
        # committed domains of a remote store are read through this local folder
        # (dstdata.store.cache), holding at most cache_max_bytes; None: read directly
        self.cache = None if cache is None else os.path.abspath(os.fspath(cache))
        if cache_max_bytes is not None and (
                isinstance(cache_max_bytes, bool) or int(cache_max_bytes) < 1):
            raise UsageError(
                f"cache_max_bytes={cache_max_bytes!r}: expected a positive number of bytes")
        self.cache_max_bytes = None if cache_max_bytes is None else int(cache_max_bytes)

    # -- opening -----------------------------------------------------------------------
    @classmethod
    def open(
        cls, url: str | os.PathLike[str], *, cache: str | os.PathLike[str] | None = None,
        cache_max_bytes: int | None = None,
    ) -> Store:
        loc = StoreLocation.parse(url)
        if not loc.exists(MANIFEST):
            if loc.exists("arrays.zarr") or loc.exists("staging"):
                raise IncompleteStoreError(
                    f"{loc.url}: arrays exist but {MANIFEST} is missing; the store was never "
                    "committed. Recreate it with create_store(..., overwrite=True)."
                )
            raise StoreError(f"{loc.url}: no dst store here ({MANIFEST} not found)")
        try:
            manifest = json.loads(loc.read_bytes(MANIFEST))
        except json.JSONDecodeError as e:
            raise CorruptStoreError(
                f"{loc.url}/{MANIFEST} is not valid JSON: {e}; it was edited or damaged outside "
                "dstdata: restore it from a backup, or recreate the store",
                store=loc.url,
                path=MANIFEST,
            ) from None
        parse_format_version(manifest, f"{loc.url}/{MANIFEST}")
        return cls(loc, manifest, cache=cache, cache_max_bytes=cache_max_bytes)

    @classmethod
    def create(cls, url: str | os.PathLike[str], *, overwrite: bool = False) -> Store:
        loc = StoreLocation.parse(url)
        if loc.exists(MANIFEST) and not overwrite:
            return cls.open(url)
        if overwrite:
            for part in (
                MANIFEST, "arrays.zarr", "tables", "staging", "reports", "layers", "layer-staging"
            ):
                loc.remove(part)
        elif loc.exists("arrays.zarr"):
            raise StoreExistsError(
                f"{loc.url}: holds arrays but no {MANIFEST}; pass overwrite=True to replace it"
            )
        if loc.fs.isfile(loc.root):
            raise StoreError(f"{loc.url}: is a file, not a store folder; choose another path")
        foreign = _foreign_entries(loc)
        if foreign:
            shown = ", ".join(foreign[:5]) + (" …" if len(foreign) > 5 else "")
            raise StoreError(
                f"{loc.url}: this folder holds files that are not a store's ({len(foreign)}: "
                f"{shown}), perhaps a dataset; a store goes in an empty folder or an existing "
                f"store: choose another path (e.g. {loc.url.rstrip('/')}-store)"
            )
        try:
            loc.fs.makedirs(loc.root, exist_ok=True)
        except OSError as exc:  # a file on the path, no permission
            raise StoreError(f"{loc.url}: cannot create the store folder ({exc})") from exc
        zarr.open_group(loc.zarr_url(), mode="a")
        manifest = {
            "format": FORMAT_NAME,
            "format_version": FORMAT_VERSION,
            "created_by": f"dstdata {__version__}",
            "domains": {},
        }
        with store_lock(loc):  # a concurrent creator may have made it (and committed) meanwhile
            if loc.exists(MANIFEST) and not overwrite:
                return cls.open(url)
            loc.write_atomic(_dumps(manifest), MANIFEST)
        return cls(loc, manifest)

    # -- manifest ----------------------------------------------------------------------
    @property
    def url(self) -> str:
        return self.location.url

    @property
    def manifest(self) -> dict[str, Any]:
        return self._manifest

    def reload(self) -> None:
        self._manifest = json.loads(self.location.read_bytes(MANIFEST))

    def update_manifest(
        self, domain: str, entry: dict[str, Any] | None, *, layer: str | None = None
    ) -> None:
        """The one read-modify-write of the manifest, under the store lock: set (or, with
        ``None``, drop) ``domain``'s entry, or with ``layer`` that layer's entry under the
        domain's ``layers``.  Every commit goes through it (:meth:`DomainWriter.commit`,
        :meth:`LayerWriter.commit`, layer and domain removal); concurrent commits of other
        domains or layers are kept, since the manifest is re-read under the lock."""
        with store_lock(self.location):  # concurrent commits: none erases another
            self.reload()
            if layer is not None:
                if domain not in self._manifest["domains"]:
                    raise DomainNotFoundError(
                        f"{self.url}: no domain {domain!r} (removed meanwhile?)"
                    )
                dom = self._manifest["domains"][domain]
                layers = dom.setdefault("layers", {})
                if entry is None:
                    layers.pop(layer, None)
                else:
                    layers[layer] = entry
                if not layers:
                    del dom["layers"]
            elif entry is None:
                self._manifest["domains"].pop(domain, None)
            else:
                self._manifest["domains"][domain] = entry
            self.location.write_atomic(_dumps(self._manifest), MANIFEST)

    # -- domains -----------------------------------------------------------------------
    @property
    def domains(self) -> tuple[str, ...]:
        """Names of the committed domains."""
        return tuple(sorted(self._manifest["domains"]))

    def pending_domains(self) -> tuple[str, ...]:
        """Domains with a write in progress (staged, not committed)."""
        return tuple(self.location.listdir("staging"))

    def domain(self, name: str) -> Domain:
        if name not in self._manifest["domains"]:
            if name in self.pending_domains():
                raise IncompleteStoreError(
                    f"{self.url}: domain {name!r} is being written and was never committed; "
                    "rerun the command that writes it to resume"
                )
            raise DomainNotFoundError(
                f"{self.url}: no domain {name!r}; the store has {list(self.domains)}"
            )
        return Domain(self, name)

    def __iter__(self) -> Iterator[Domain]:
        return (self.domain(n) for n in self.domains)

    def holds_plan(self, name: str, spec: DomainSpec, *, overwrite: bool = False) -> bool:
        """True when domain ``name`` is committed with the same plan as ``spec`` (its
        ``plan_sha256`` attribute): the write that would make it has nothing to do.  False when
        it is absent or ``overwrite`` asks to replace it; :class:`StoreExistsError` when it
        holds other content."""
        if name not in self.domains or overwrite:
            return False
        if self.domain(name).attrs.get("plan_sha256") == spec.attrs.get("plan_sha256"):
            self._drop_leftover_staging(name)
            return True
        raise StoreExistsError(
            f"{self.url}: domain {name!r} exists with other content; pass --overwrite to "
            "replace it"
        )

    def _drop_leftover_staging(self, name: str) -> None:
        """Remove ``staging/<name>`` left by a writer killed between recording the domain in
        the manifest and removing its staging folder; a live writer's folder is left alone."""
        from dstdata.errors import LeaseHeldError
        from dstdata.store.lock import clear_staging

        if not self.location.exists("staging", name):
            return
        try:
            clear_staging(self.location, "staging", name)
        except LeaseHeldError:
            log.info("staging/%s belongs to a live writer; left in place", name)

    def domain_writer(
        self, name: str, spec: DomainSpec, *, overwrite: bool = False
    ) -> DomainWriter:
        """A writer for a new domain, or the resumption of an interrupted one."""
        from dstdata.store.writer import DomainWriter

        return DomainWriter.begin(self, name, spec, overwrite=overwrite)

    def remove_domain(self, name: str, *, force: bool = False) -> list[str]:
        """Uncommit (manifest first), then delete a domain's arrays, table, staging, report
        and layers; a domain that was never committed (an interrupted or failed write) loses
        its staging.  Returns the committed domains derived from it (left as they are).

        The lease rules of ``dstdata lease break``: while another live process on this host
        writes the domain or one of its layers, :class:`LeaseHeldError` (stop it first); a
        lease from another host (which cannot be checked from here) is refused unless
        ``force``; a stale lease (its process is gone) is no obstacle, and a lease of this
        process (a writer replacing the domain) is kept.  :class:`DomainNotFoundError` when
        the store has no such domain, committed or staged."""
        loc = self.location
        self.reload()
        if name not in self.domains and name not in self.pending_domains():
            raise DomainNotFoundError(
                f"{self.url}: no domain {name!r}, committed or being written; the store has "
                f"{list(self.domains)}"
                + (f" and unfinished {list(self.pending_domains())}"
                   if self.pending_domains() else "")
            )
        check_staging_free(loc, "staging", name, force=force)
        for path, _ in list_leases(loc):
            parts = tuple(path.split("/"))
            if parts[:2] == ("layer-staging", name):
                check_staging_free(loc, *parts[:-1], force=force)
        derived = sorted(d for d, e in self._manifest["domains"].items()
                         if e.get("attrs", {}).get("source_domain") == name and d != name)
        self.update_manifest(name, None)
        loc.remove("arrays.zarr", name)
        loc.remove("tables", f"{name}.parquet")
        if force:  # a lease from another host the caller has declared gone
            loc.remove("staging", name)
            loc.remove("layer-staging", name)
        clear_staging(loc, "staging", name)
        loc.remove("reports", f"{name}.json")
        loc.remove("layers", name)
        loc.remove("layer-staging", name)
        return derived

    def __repr__(self) -> str:
        return f"Store({self.url!r}, domains={list(self.domains)})"


class Domain:
    """Read access to one committed domain.

    Pickles as ``(store url, name)``: safe to hand to worker processes, which reopen lazily.
    """

    def __init__(self, store: Store, name: str) -> None:
        self.store = store
        self.name = name
        self.entry: dict[str, Any] = store.manifest["domains"][name]
        self._frames: pa.Table | None = None
        self._arrays: dict[str, Any] = {}
        self._pid = os.getpid()
        self._cache_fs: Any = None
        self._shard_reader: Any = None
        self._shard_reader_pid = -1
        self._sizes: NDArray[np.int64] | None = None

    def __getstate__(self) -> dict[str, Any]:
        return {"url": self.store.url, "name": self.name, "cache": self.store.cache,
                "cache_max_bytes": self.store.cache_max_bytes}

    def __setstate__(self, state: dict[str, Any]) -> None:
        other = open_store(state["url"], cache=state.get("cache"),
                           cache_max_bytes=state.get("cache_max_bytes")).domain(state["name"])
        self.__dict__.update(other.__dict__)

    # -- reading through the store's cache (dstdata.store.cache) ------------------------
    @property
    def cache_fs(self) -> Any:
        """The :class:`~dstdata.store.cache.CachedReadFileSystem` this domain is read
        through, or None (a local store, or opened without ``cache``)."""
        if self.store.cache is None or self.store.location.is_local:
            return None
        if self._cache_fs is None:
            from dstdata.store.cache import CachedReadFileSystem, domain_cache_key

            key = domain_cache_key(self.store.url, self.name, self.entry)
            self._cache_fs = CachedReadFileSystem(
                self.store.location.fs, os.path.join(self.store.cache, key),
                root=self.store.cache, max_bytes=self.store.cache_max_bytes,
            )
        return self._cache_fs

    def read_file(self, path: str) -> bytes:
        """The bytes of committed file ``path`` (relative to the store) of this domain."""
        if self.cache_fs is None:
            return self.store.location.read_bytes(path)
        data: bytes = self.cache_fs.cat_file(self.store.location.path(path))
        return data

    def _zarr_root(self) -> Any:
        """What ``zarr.open_group`` opens for reading: the store's ``arrays.zarr`` URL, or a
        Zarr store over the cache."""
        if self.cache_fs is None:
            return self.store.location.zarr_url()
        from dstdata.store.cache import zarr_store

        return zarr_store(self.cache_fs, self.store.location.path("arrays.zarr"))

    # -- metadata ----------------------------------------------------------------------
    @property
    def attrs(self) -> dict[str, Any]:
        attrs: dict[str, Any] = self.entry["attrs"]
        return attrs

    @property
    def array_names(self) -> tuple[str, ...]:
        return tuple(sorted(self.entry["arrays"]))

    @property
    def canvas_size(self) -> tuple[int, int]:
        """``(width, height)`` of every stored array plane."""
        return int(self.attrs["canvas_width"]), int(self.attrs["canvas_height"])

    def __len__(self) -> int:
        return int(self.entry["n_frames"])

    @property
    def frames(self) -> pa.Table:
        """The frames table (row ``i`` describes array index ``i``)."""
        if self._frames is None:  # CorruptStoreError when missing, edited or unparseable
            self._frames = load_table(self)
        return self._frames

    def row(self, index: int) -> dict[str, Any]:
        self._check_index(index)
        return {k: v[0] for k, v in self.frames.slice(index, 1).to_pydict().items()}

    def intrinsics(self, index: int) -> Intrinsics:
        return row_intrinsics(self.row(index))

    # -- arrays ------------------------------------------------------------------------
    def _check_index(self, index: int) -> None:
        if not 0 <= index < len(self):
            raise FrameIndexError(
                f"frame index {index}: domain {self.name!r} has {len(self)} frames "
                f"(0..{len(self) - 1})"
            )

    def array(self, name: str) -> Any:
        """The Zarr array ``name``, an array or a layer, as stored (opened once per process).
        An ``image`` kept as image files is a 1-D array of ``bytes``; read planes with
        :meth:`read`, :meth:`read_many` or :meth:`read_batch`."""
        if os.getpid() != self._pid:
            self._arrays, self._pid = {}, os.getpid()
        if name not in self._arrays:
            if not self.has(name):
                raise ArrayNotFoundError(
                    f"domain {self.name!r} has no array or layer {name!r}; it has arrays "
                    f"{list(self.array_names)} and layers {list(self.layers)}"
                )
            where = f"arrays.zarr/{self.name}/{name}"
            try:
                with quiet_zarr():
                    group = zarr.open_group(self._zarr_root(), mode="r")
                    self._arrays[name] = group[f"{self.name}/{name}"]
            except (KeyError, FileNotFoundError) as exc:
                kind = "layer" if name in self.layers else "array"
                raise CorruptStoreError(
                    f"{self.store.url}: domain {self.name!r}: the manifest lists {kind} "
                    f"{name!r} but {where} is missing or unreadable ({type(exc).__name__}); "
                    f"the store was changed outside dstdata: run dstdata validate "
                    f"{self.store.url} --domain {self.name}, then dstdata repair (a damaged "
                    f"array) or remove and re-create the domain",
                    store=self.store.url, domain=self.name, array=name, path=where,
                ) from None
        return self._arrays[name]

    def codec(self, name: str) -> str:
        """The codec of array or layer ``name`` (``zstd-1``, ``source``, ``jpeg:95`` …)."""
        if name in self.entry["arrays"]:
            return str(self.entry["arrays"][name]["codec"])
        return str(self.layer_info(name)["codec"])

    def holds_files(self, name: str) -> bool:
        """True when array ``name`` keeps image files (codec ``source`` or ``jpeg:<Q>``)."""
        return reading.holds_files(self, name)

    @property
    def frame_sizes(self) -> NDArray[np.int64]:
        """``(N, 2)`` ``(width, height)`` of every frame's real size (from the table)."""
        if self._sizes is None:
            t = self.frames
            self._sizes = np.stack([t.column("width").to_numpy(),
                                    t.column("height").to_numpy()], axis=1).astype(np.int64)
        return self._sizes

    def shard_reader(self) -> Any:
        """The direct reader of this domain's local shard files (:mod:`._shardread`, one per
        process), or None for a remote store read without a cache."""
        if not (self.store.location.is_local and self.cache_fs is None):
            return None
        if self._shard_reader is None or self._shard_reader_pid != os.getpid():
            from dstdata.store._shardread import ShardReader

            root = self.store.location.path("arrays.zarr", self.name)
            self._shard_reader, self._shard_reader_pid = ShardReader(root), os.getpid()
        return self._shard_reader

    def read(self, array_name: str, index: int) -> NDArray[Any]:
        """Array or layer ``array_name`` at frame ``index``, the whole canvas ``(H, W[, C])``
        (an image file decoded and placed at ``[0:height, 0:width]``)."""
        self._check_index(index)
        return reading.read_plane(self, array_name, index)  # damage → CorruptStoreError

    def read_stored(self, array_name: str, index: int) -> Any:
        """Frame ``index`` of ``array_name`` as stored: a plane, or for an ``image`` kept
        as image files the file's bytes (what the frame's checksum covers)."""
        self._check_index(index)
        return reading.read_stored(self, array_name, index)

    def read_many(self, array_name: str, indices: Sequence[int]) -> NDArray[Any]:
        """Frames ``indices`` of ``array_name`` as ``(len(indices), H, W[, C])``, each equal
        to :meth:`read` of it (one :meth:`read_batch` request)."""
        return self.read_batch({array_name: indices}).planes[array_name]

    def read_block(self, array_name: str, lo: int, hi: int, *, decode: bool = True
                   ) -> tuple[Any, dict[int, str]]:
        """Frames ``lo:hi`` (a shard) and ``{index: error}`` for those that cannot be read,
        so checks go on past a bad frame (:func:`dstdata.store.reading.read_block`)."""
        if not 0 <= lo <= hi <= len(self):
            raise FrameIndexError(f"frames {lo}:{hi} outside domain {self.name!r} (0..{len(self)})")
        return reading.read_block(self, array_name, lo, hi, decode=decode)

    def read_batch(self, requests: Mapping[str, Sequence[int]], *,
                   image_min_size: tuple[int, int] | None = None) -> FrameBatch:
        """``{array or layer: frame indices}`` → :class:`FrameBatch` (``planes[name]``
        stacked, each equal to :meth:`read`), fetched together; with ``image_min_size``
        ``(W, H)`` an ``image`` kept as JPEG files decodes at the largest DCT scale (1/2,
        1/4, 1/8) whose canvas is still at least that size (``FrameBatch.image_scale``).
        Damage → :class:`CorruptStoreError` naming the frame."""
        return reading.read_batch(self, requests, image_min_size=image_min_size)

    def read_frame(self, index: int) -> Frame:
        """Frame ``index`` rebuilt as a :class:`Frame`, cropped to its real size."""
        return row_frame(self.row(index), {n: self.read(n, index) for n in self.array_names})

    # -- layers (see dstdata.store.layers) ----------------------------------------------
    @property
    def layers(self) -> tuple[str, ...]:
        """Names of the committed layers (``pred/…``, ``seg/…``, ``masks/…``)."""
        return tuple(sorted(self.entry.get("layers", {})))

    def has(self, name: str) -> bool:
        """True when ``name`` is an array or a committed layer of this domain."""
        return name in self.entry["arrays"] or name in self.entry.get("layers", {})

    def layer_info(self, name: str) -> dict[str, Any]:
        """The manifest entry of layer ``name``: dtype, shape, codec, attrs, sidecar."""
        if name not in self.entry.get("layers", {}):
            raise KeyError(
                f"domain {self.name!r} has no layer {name!r}; it has {list(self.layers)}"
            )
        info: dict[str, Any] = self.entry["layers"][name]
        return info

    def layer_sidecar(self, name: str) -> dict[str, Any]:
        """Layer ``name``'s sidecar: ``checksums`` (one per frame) and ``report``."""
        from dstdata.store.layers import read_sidecar

        return read_sidecar(self, name)

    def layer_writer(
        self,
        name: str,
        dtype: Any,
        *,
        attrs: Mapping[str, Any],
        codec: str | None = None,
        overwrite: bool = False,
    ) -> LayerWriter:
        """A writer for layer ``name`` (resumes an interrupted one; ``done`` when committed
        with the same attrs)."""
        from dstdata.store.layers import LayerWriter

        return LayerWriter.begin(self, name, dtype, attrs=attrs, codec=codec, overwrite=overwrite)

    def remove_layer(self, name: str) -> Domain:
        """Uncommit layer ``name`` (manifest first), delete its files; a fresh Domain."""
        from dstdata.store.layers import remove_layer

        return remove_layer(self, name)

    def report(self) -> dict[str, Any] | None:
        """The error report stored with the domain (frames skipped at ingest), if any."""
        path = self.entry.get("report")
        return None if not path else json.loads(self.store.location.read_bytes(path))

    def __repr__(self) -> str:
        w, h = self.canvas_size
        return f"Domain({self.name!r}, frames={len(self)}, canvas={w}x{h})"


def open_store(
    url: str | os.PathLike[str], *, cache: str | os.PathLike[str] | None = None,
    cache_max_bytes: int | None = None,
) -> Store:
    """Open an existing store (local path or fsspec URL such as ``memory://name``).

    ``cache``: a local folder through which the committed domains of a remote store are
    read (whole files, downloaded once; see :mod:`dstdata.store.cache`); ``cache_max_bytes``
    bounds it: least recently used whole files are evicted (None: unbounded).  Processes may
    share one folder (DataLoader workers, concurrent jobs)."""
    return Store.open(url, cache=cache, cache_max_bytes=cache_max_bytes)


def create_store(url: str | os.PathLike[str], *, overwrite: bool = False) -> Store:
    """Create a store (or open it if it exists, unless ``overwrite`` asks to wipe it)."""
    return Store.create(url, overwrite=overwrite)
