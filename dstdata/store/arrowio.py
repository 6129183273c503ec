"""Parquet bytes ↔ Arrow tables without handing Python-owned memory to Arrow.

``pq.read_table(io.BytesIO(data))`` (or ``pa.BufferReader(data)`` over Python ``bytes``)
lets Arrow's I/O threads hold references to Python objects; when such a thread releases one
after interpreter shutdown has begun, the process aborts at exit (``terminate called without
an active exception``, status 134 — the shutdown race of apache/arrow#33975).  Every parse
here first copies the bytes into a buffer Arrow allocated itself and reads it on the calling
thread, so nothing Arrow frees at exit belongs to Python.  Writing goes to an Arrow output
stream for the same reason.  ``tests/store/test_exit_status.py`` runs a fresh interpreter
50 times and requires exit 0 with an empty stderr.
"""

from __future__ import annotations

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

__all__ = ["read_parquet", "write_parquet"]


def read_parquet(data: bytes) -> pa.Table:
    """The table in Parquet file bytes ``data`` (an Arrow-owned copy is parsed, no threads).

    Raises what pyarrow raises on bytes that are not a Parquet file (``pa.ArrowException``,
    ``OSError``); callers name the file."""
    buf = pa.allocate_buffer(len(data))
    if len(data):
        np.frombuffer(buf, dtype=np.uint8)[:] = np.frombuffer(data, dtype=np.uint8)
    return pq.read_table(pa.BufferReader(buf), use_threads=False)


def write_parquet(table: pa.Table) -> bytes:
    """``table`` as Parquet file bytes."""
    sink = pa.BufferOutputStream()
    pq.write_table(table, sink)
    out: bytes = sink.getvalue().to_pybytes()
    return out
