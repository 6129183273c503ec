"""dstdata: ingest driving datasets into one validated store, adjust their field of view."""

from __future__ import annotations

from dstdata._version import __version__
from dstdata.store import Domain, DomainSpec, Store, create_store, open_store
from dstdata.types import Frame, Intrinsics, Pose

__all__ = [
    "Domain",
    "DomainSpec",
    "Frame",
    "Intrinsics",
    "Pose",
    "Store",
    "__version__",
    "create_store",
    "open_store",
]
