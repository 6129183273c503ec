"""``dstdata ingest``: a dataset adapter's frames → a native domain, resumably.

:mod:`~dstdata.ingest.engine` decodes on this host (``workers`` processes) and is the entry
point; :mod:`~dstdata.ingest.cluster` runs the same ingest as one Dask task per shard.
"""

from dstdata.ingest.engine import ON_ERROR, IngestResult, ingest, plan_spec

__all__ = ["ON_ERROR", "IngestResult", "ingest", "plan_spec"]
