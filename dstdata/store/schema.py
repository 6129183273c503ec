"""Schemas of the store, loaded from the versioned JSON files in ``schemas/``
(:func:`dstdata.schema_files.schemas_dir` finds them).

``frames-v<N>.json`` lists the frames-table columns (name, Arrow type, nullability, unit);
``manifest-v<N>.json`` is a JSON Schema for ``dst.json``.  The code never spells a column
list of its own: :func:`frames_schema` builds the Arrow schema from the file.
"""

from __future__ import annotations

import functools
import json
import re
from dataclasses import dataclass
from typing import Any

import jsonschema
import pyarrow as pa

from dstdata.errors import SchemaVersionError, StoreError
from dstdata.schema_files import schemas_dir

__all__ = [
    "FORMAT_NAME",
    "FORMAT_VERSION",
    "SUPPORTED_VERSIONS",
    "Column",
    "frames_columns",
    "frames_schema",
    "parse_format_version",
    "schemas_dir",
    "validate_manifest",
]

FORMAT_NAME = "dst-store"
FORMAT_VERSION = 1
SUPPORTED_VERSIONS = (1,)


@functools.cache
def _load(name: str) -> dict[str, Any]:
    path = schemas_dir() / name
    try:
        data: dict[str, Any] = json.loads(path.read_text())
    except FileNotFoundError:
        raise StoreError(
            f"schema file {path} is missing; reinstall dst (its wheel carries the schemas) "
            "or point DST_SCHEMAS_DIR at the schemas folder"
        ) from None
    return data


@dataclass(frozen=True)
class Column:
    name: str
    type: pa.DataType
    nullable: bool
    unit: str
    description: str
    derived: bool
    #: May be absent from tables written before the column existed (read as its "none"
    #: value: ``distortion_model`` = ``none``, ``distortion`` = empty); the format version
    #: stays the same because such tables mean exactly that.
    optional: bool = False


_LIST = re.compile(r"^list<(\w+)>$")
_FIXED = re.compile(r"^fixed_size_list<(\w+)>\[(\d+)\]$")


def _arrow_type(text: str) -> pa.DataType:
    if m := _FIXED.match(text):
        return pa.list_(pa.field("element", _arrow_type(m.group(1))), int(m.group(2)))
    if m := _LIST.match(text):
        # "element" is the child name Parquet uses, so a round trip keeps the type equal
        return pa.list_(pa.field("element", _arrow_type(m.group(1))))
    try:
        return pa.type_for_alias(text)
    except ValueError:
        raise StoreError(f"schema names an unknown column type {text!r}") from None


def frames_columns(version: int = FORMAT_VERSION) -> tuple[Column, ...]:
    spec = _load(f"frames-v{version}.json")
    return tuple(
        Column(
            name=c["name"],
            type=_arrow_type(c["type"]),
            nullable=bool(c["nullable"]),
            unit=c.get("unit", ""),
            description=c.get("description", ""),
            derived=bool(c.get("derived", False)),
            optional=bool(c.get("optional", False)),
        )
        for c in spec["columns"]
    )


def frames_schema(version: int = FORMAT_VERSION) -> pa.Schema:
    """Arrow schema of the frames table, with units in the field metadata."""
    return pa.schema(
        [
            pa.field(c.name, c.type, nullable=c.nullable, metadata={"unit": c.unit})
            for c in frames_columns(version)
        ]
    )


def parse_format_version(manifest: dict[str, Any], where: str) -> int:
    """The manifest's format version, or :class:`SchemaVersionError` naming both versions."""
    if manifest.get("format") != FORMAT_NAME:
        raise SchemaVersionError(
            f"{where}: format is {manifest.get('format')!r}, expected {FORMAT_NAME!r}"
        )
    version = manifest.get("format_version")
    if version not in SUPPORTED_VERSIONS:
        raise SchemaVersionError(
            f"{where}: store format version {version!r} is not supported; this dstdata reads "
            f"version(s) {', '.join(map(str, SUPPORTED_VERSIONS))}. Upgrade dstdata or migrate "
            "the store."
        )
    return int(version)


def validate_manifest(manifest: dict[str, Any], version: int = FORMAT_VERSION) -> list[str]:
    """Messages for each way ``manifest`` breaks ``manifest-v<version>.json`` (empty if none)."""
    validator = jsonschema.Draft202012Validator(_load(f"manifest-v{version}.json"))
    out = []
    for err in sorted(validator.iter_errors(manifest), key=lambda e: list(e.absolute_path)):
        where = "/".join(str(p) for p in err.absolute_path) or "(root)"
        out.append(f"{where}: {err.message}")
    return out
