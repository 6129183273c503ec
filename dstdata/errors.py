"""One error hierarchy for dstdata and dsttrain.

::

    DstDataError (Exception)
    ├── InvalidValueError (ValueError)         a value outside its allowed range
    │   ├── IntrinsicsError                    focal <= 0, NaN, principal point off the image
    │   ├── PoseError                          not a rigid transform, non-unit quaternion
    │   ├── ShapeError                         an array of the wrong shape or dtype
    │   ├── WeightsError                       a weights file whose keys/shapes do not fit the net
    │   ├── ModelCardError                     a segmenter card off its schema, a model off its card
    │   └── FrameIndexError (IndexError)       a frame index outside a domain's frames
    ├── SourceError                            a dataset on disk cannot be read as it should
    │   ├── MissingFileError (FileNotFoundError)
    │   ├── CalibrationError                   missing or malformed calibration line/record
    │   ├── CorruptFileError                   truncated scan, unreadable or wrongly sized image
    │   └── PathEscapeError                    a record pointing outside the dataset root
    ├── StoreError                             the store cannot be created, opened or written
    │   ├── SchemaVersionError                 unknown format version (names found and supported)
    │   ├── StoreExistsError (FileExistsError) refusing to replace without overwrite
    │   ├── DomainNotFoundError (KeyError)
    │   ├── ArrayNotFoundError (KeyError)      a domain has no array or layer of that name
    │   ├── IncompleteStoreError               manifest missing: an interrupted write
    │   ├── CorruptStoreError                  a chunk, shard, table or manifest damaged on disk
    │   └── LeaseHeldError                     another writer holds the domain's lease
    ├── ValidationError                        validate found problems (carries the findings)
    ├── SchedulerError                         --scheduler: Dask missing or scheduler unreachable
    ├── MissingExtraError (ImportError)        an optional extra (s3, dask) is not installed
    └── UsageError                             a command asked for something impossible

Every message says the value, what was expected and, where there is one, the fix; errors
about a frame name it as ``dataset/sequence/frame_key`` and the file it came from.  The CLI
catches :class:`DstDataError` at the boundary, prints ``TypeName: message`` and exits 1.
"""

from __future__ import annotations

from typing import ClassVar

__all__ = [
    "ArrayNotFoundError",
    "CalibrationError",
    "CorruptFileError",
    "CorruptStoreError",
    "DomainNotFoundError",
    "DstDataError",
    "FrameIndexError",
    "IncompleteStoreError",
    "IntrinsicsError",
    "InvalidValueError",
    "LeaseHeldError",
    "MissingExtraError",
    "MissingFileError",
    "ModelCardError",
    "PathEscapeError",
    "PoseError",
    "SchedulerError",
    "SchemaVersionError",
    "ShapeError",
    "SourceError",
    "StoreError",
    "StoreExistsError",
    "UsageError",
    "ValidationError",
    "WeightsError",
]


class DstDataError(Exception):
    """Root of every error this project raises on purpose."""


class InvalidValueError(DstDataError, ValueError):
    """A value outside the range the convention allows."""


class IntrinsicsError(InvalidValueError):
    """Camera intrinsics that cannot describe a pinhole camera of the stored image."""


class PoseError(InvalidValueError):
    """A pose that is not a rigid transform, or a quaternion that is not unit length."""


class ShapeError(InvalidValueError):
    """An array of the wrong shape or dtype.

    Attributes ``actual`` and ``expected`` hold the two shapes (or dtypes) compared.
    """

    def __init__(self, message: str, *, actual: object = None, expected: object = None) -> None:
        super().__init__(message)
        self.actual = actual
        self.expected = expected


class WeightsError(InvalidValueError):
    """A weights file (state dict) whose keys or shapes do not fit the network it is loaded into.

    The message names the file, the offending key(s) and the fix; nothing was loaded.
    """


class ModelCardError(InvalidValueError):
    """A segmenter model card (``schemas/segmenter-v1.json``) that does not conform, names an
    unknown trainId, or describes another model than its ``.onnx`` (input/output names, ranks,
    dtypes, class count).  The message names the card file, the field as a JSON path, the
    value found and the value expected."""


class FrameIndexError(InvalidValueError, IndexError):
    """A frame index outside ``0 .. len(domain) - 1`` (also an :class:`IndexError`, so
    sequence iteration over a domain still stops at its end)."""


class SourceError(DstDataError):
    """A dataset on disk that cannot be read as its format says."""


class MissingFileError(SourceError, FileNotFoundError):
    """A file the dataset layout or one of its records requires is absent."""


class CalibrationError(SourceError):
    """A calibration file or record that is missing a field or cannot be parsed."""


class CorruptFileError(SourceError):
    """A file that exists but is truncated, unreadable or of the wrong size."""


class PathEscapeError(SourceError):
    """A path in a record that resolves outside the dataset root."""


class StoreError(DstDataError):
    """The store cannot be created, opened or written."""


class SchemaVersionError(StoreError):
    """The store's format version is not one this library reads."""


class StoreExistsError(StoreError, FileExistsError):
    """The target exists and ``overwrite`` was not asked for."""


class DomainNotFoundError(StoreError, KeyError):
    """No domain of that name in the store."""

    def __str__(self) -> str:  # KeyError quotes its message; keep it readable
        return str(self.args[0]) if self.args else ""


class ArrayNotFoundError(StoreError, KeyError):
    """No array or layer of that name in the domain (the message lists the ones it has)."""

    def __str__(self) -> str:  # KeyError quotes its message; keep it readable
        return str(self.args[0]) if self.args else ""


class IncompleteStoreError(StoreError):
    """The store (or a domain) was never committed: an interrupted write.  Resume it."""


class CorruptStoreError(StoreError):
    """Committed data that no longer reads back: a chunk that fails to decompress, a damaged
    shard index, a missing or truncated shard file, a table or manifest edited outside dstdata.

    The message names store, domain, array, frame index and ``dataset/sequence/frame_key``,
    the file, and the fix; the same values are attributes (``None`` where unknown).
    """

    def __init__(
        self,
        message: str,
        *,
        store: str | None = None,
        domain: str | None = None,
        array: str | None = None,
        index: int | None = None,
        frame: str | None = None,
        path: str | None = None,
    ) -> None:
        super().__init__(message)
        self.store, self.domain, self.array = store, domain, array
        self.index, self.frame, self.path = index, frame, path

    def __reduce__(self) -> tuple[object, ...]:  # keyword-only fields survive pickling
        kw = {k: getattr(self, k) for k in ("store", "domain", "array", "index", "frame", "path")}
        return (_rebuild_corrupt, (str(self), kw))


def _rebuild_corrupt(message: str, kw: dict[str, object]) -> CorruptStoreError:
    return CorruptStoreError(message, **kw)  # type: ignore[arg-type]


class LeaseHeldError(StoreError):
    """Another writer holds the lease on the domain (or layer) being written; the message
    names its host, pid and start time and how to break the lease if that writer is gone."""


class ValidationError(DstDataError):
    """Validation found problems; ``findings`` holds them."""

    def __init__(self, message: str, findings: list[object] | None = None) -> None:
        super().__init__(message)
        self.findings = findings or []


class SchedulerError(DstDataError):
    """``--scheduler``: Dask distributed is not installed, or the scheduler cannot be reached."""


class MissingExtraError(DstDataError, ImportError):
    """What was asked needs a package of an optional extra that is not installed: the message
    names the package and the ``pip install`` that brings it (``module`` and ``extra`` are
    attributes; ``extra`` None for a package no extra of dst carries)."""

    #: top-level module → the extra of the ``dst`` distribution that installs it
    EXTRAS: ClassVar[dict[str, str]] = {"s3fs": "s3", "distributed": "dask", "dask": "dask"}

    def __init__(self, what: str, *, module: str, extra: str | None = None) -> None:
        extra = extra or self.EXTRAS.get(module.split(".")[0])
        how = (f"pip install 'dst[{extra}]' (in a clone: pip install -e '.[{extra}]')"
               if extra else f"pip install {module.split('.')[0]}")
        super().__init__(f"{what} needs the package {module.split('.')[0]!r}, which is not "
                         f"installed: {how}")
        self.module, self.extra = module, extra

    def __reduce__(self) -> tuple[object, ...]:
        return (_rebuild_extra, (self.args[0], self.module, self.extra))


def _rebuild_extra(message: str, module: str, extra: str | None) -> MissingExtraError:
    err = MissingExtraError("", module=module, extra=extra)
    err.args = (message,)
    return err


class UsageError(DstDataError):
    """A command or call that asks for something impossible (bad flag combination, size)."""
