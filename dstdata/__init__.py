"""dstdata: ingest driving datasets into one validated store, adjust their field of view."""

from __future__ import annotations

__version__ = "0.1.0"
