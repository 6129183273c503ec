"""The store: Zarr v3 arrays and Arrow/Parquet frame tables, written by whole shards."""

from dstdata.store._fs import StoreLocation, sha256_hex
from dstdata.store.codecs import DEFAULT_CODECS
from dstdata.store.layers import LayerWriter, write_layer
from dstdata.store.layout import ARRAYS
from dstdata.store.store import MANIFEST, Domain, Store, create_store, open_store
from dstdata.store.writer import DomainSpec, DomainWriter, spec_for_frames, write_frames

__all__ = [
    "ARRAYS",
    "DEFAULT_CODECS",
    "MANIFEST",
    "Domain",
    "DomainSpec",
    "DomainWriter",
    "LayerWriter",
    "Store",
    "StoreLocation",
    "create_store",
    "open_store",
    "sha256_hex",
    "spec_for_frames",
    "write_frames",
    "write_layer",
]
