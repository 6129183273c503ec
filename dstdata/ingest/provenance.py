"""Where a native domain came from: recorded in its attrs at ingest, read back to open the
dataset again (``dstdata repair`` re-derives damaged frames from it)."""

from __future__ import annotations

from dataclasses import asdict
from pathlib import Path
from typing import Any

from dstdata.errors import UsageError
from dstdata.sources import SOURCES, SourceOptions, open_source
from dstdata.sources.base import Source

__all__ = ["open_recorded_source", "source_provenance"]


def source_provenance(source: Any) -> dict[str, Any]:
    """What ``repair`` needs to open the dataset again, recorded in a native domain's attrs
    at ingest: the absolute ``source_root`` and the adapter's ``source_options``."""
    options = getattr(source, "options", None)
    opts: dict[str, Any] = {}
    if options is not None:
        for k, v in asdict(options).items():
            opts[k] = str(Path(v).resolve()) if isinstance(v, Path) else v
    return {"source_root": str(Path(source.root).resolve()), "source_options": opts}


def open_recorded_source(attrs: dict[str, Any], root: str | Path | None, *, where: str) -> Source:
    """The adapter a native domain was ingested with (attrs ``source``, ``source_root``,
    ``source_options``), on ``root`` when the dataset moved.  ``where`` names the domain in
    errors (``STORE: domain 'NAME'``)."""
    name = attrs.get("source")
    if name not in SOURCES:
        raise UsageError(
            f"{where} was ingested by adapter {name!r}, which is not in the registry "
            f"{sorted(SOURCES)}; pass the adapter object (repair_domain(..., source=...)) or "
            "re-ingest with --overwrite"
        )
    path = root or attrs.get("source_root")
    if path is None:
        raise UsageError(
            f"{where} does not record its dataset root (ingested before dstdata recorded "
            "source_root); pass --root DATASET_ROOT"
        )
    opts = dict(attrs.get("source_options") or {})
    if opts.get("split_file"):
        opts["split_file"] = Path(opts["split_file"])
    return open_source(str(name), path, SourceOptions(**opts))
