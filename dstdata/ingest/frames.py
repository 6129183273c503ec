"""Loading planned frames, shared by both ingest engines (:mod:`~dstdata.ingest.engine` on
this host, :mod:`~dstdata.ingest.cluster` on Dask): the one decoding path with its error
wrapping, the report entry of a frame skipped under ``on_error="skip"``, and the report a
domain is committed with (``reports/<domain>.json``)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from dstdata.errors import DstDataError, SourceError
from dstdata.sources.base import FrameRef, Source
from dstdata.types import Frame

__all__ = ["load_frame", "skip_entry", "skip_report"]


def load_frame(source: Source, ref: FrameRef) -> Frame | DstDataError:
    """``source.load(ref)``, or the error that stops (or, skipped, is reported for) this frame:
    a :class:`DstDataError` as raised, an ``OSError``/``ValueError`` of a decoder (a damaged
    file) as a :class:`SourceError` naming the frame's first file and the frame."""
    try:
        return source.load(ref)
    except DstDataError as e:
        return e
    except (OSError, ValueError) as e:  # decoders raise these on damaged files
        where = ref.files[0] if ref.files else source.root
        return SourceError(f"{where} (frame {ref.name}): {type(e).__name__}: {e}")


def skip_entry(source: Source, ref: FrameRef, err: DstDataError) -> dict[str, str]:
    """The report entry of a frame left out: ``frame`` (``source/sequence/frame_key``),
    ``camera``, ``error`` (the error's class) and ``message``."""
    return {"frame": f"{source.name}/{ref.name}", "camera": ref.camera,
            "error": type(err).__name__, "message": str(err)}


def skip_report(skipped: Sequence[dict[str, str]], planned: int) -> dict[str, Any] | None:
    """The domain's report: the skipped frames' entries and how many frames were planned;
    None when nothing was skipped (no report is written)."""
    return {"skipped": list(skipped), "planned": planned} if skipped else None
