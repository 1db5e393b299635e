"""The shard schema: ``schemas/and_shard.v<major>.json``, shared by writer and reader."""

from __future__ import annotations

import json
from functools import cache
from importlib import resources

import pyarrow as pa

from and_dataset.core.errors import InputError

SCHEMA_FILE = "and_shard.v1.json"
DATASET_FORMAT = "and-dataset"
META_SCHEMA = b"and.schema"
META_VERSION = b"and.schema_version"
META_TABLE = b"and.table"

_TYPES = {
    "string": pa.string(),
    "binary": pa.binary(),
    "int32": pa.int32(),
    "int64": pa.int64(),
    "float32": pa.float32(),
    "float64": pa.float64(),
    "bool": pa.bool_(),
}


@cache
def schema_text() -> str:
    """The schema file's exact text (embedded in every shard)."""
    return resources.files("and_schemas").joinpath(SCHEMA_FILE).read_text()


def schema_spec() -> dict:
    return json.loads(schema_text())


def version() -> str:
    return schema_spec()["version"]


def major(version_text: str) -> int:
    return int(str(version_text).split(".")[0])


def _parts(version_text: str) -> tuple[int, ...]:
    return tuple(int(p) for p in str(version_text).split("."))


def added_after(table: str, found: str) -> set[str]:
    """Columns of ``table`` added in a minor version after ``found`` (absent from its shards)."""
    cols = schema_spec()["tables"][table]["columns"]
    return {c["name"] for c in cols if "since" in c and _parts(c["since"]) > _parts(found)}


def _size(shape: list, T: int) -> int:
    n = 1
    for dim in shape:
        n *= T if dim == "T" else int(dim)
    return n


def arrow_schema(table: str, T: int) -> pa.Schema:
    """The pyarrow schema of ``table`` for clips of ``T`` frames, with the schema embedded."""
    spec = schema_spec()
    fields = []
    for col in spec["tables"][table]["columns"]:
        typ = _TYPES[col["type"]]
        if "shape" in col:
            typ = pa.list_(typ, _size(col["shape"], T))
        fields.append(pa.field(col["name"], typ, nullable=col.get("nullable", False)))
    meta = {
        META_SCHEMA: schema_text().encode(),
        META_VERSION: spec["version"].encode(),
        META_TABLE: table.encode(),
    }
    return pa.schema(fields, metadata=meta)


def check_shard_schema(schema: pa.Schema, table: str, T: int, path) -> None:
    """Refuse a shard of another major version, another table, or with other columns.

    A shard of an older minor version may lack the columns added since (``since`` in the
    schema); every other column must be there with its type."""
    meta = schema.metadata or {}
    if META_VERSION not in meta:
        raise InputError("not an AND shard (no and.schema_version in its metadata)", path)
    found = meta[META_VERSION].decode()
    if major(found) != major(version()):
        raise InputError(
            f"shard schema version {found} is not readable by this toolkit (reads "
            f"{major(version())}.x); use a toolkit release for schema {major(found)}.x",
            path,
        )
    if meta.get(META_TABLE, b"").decode() != table:
        raise InputError(f"expected a {table} shard, found {meta.get(META_TABLE)!r}", path)
    expected = arrow_schema(table, T)
    optional = added_after(table, found)
    for field in expected:
        if field.name not in schema.names:
            if field.name in optional:
                continue  # an older 1.x shard: readers treat the column as absent
            raise InputError(f"column {field.name} is missing", path)
        if schema.field(field.name).type != field.type:
            raise InputError(
                f"column {field.name} is {schema.field(field.name).type}, expected {field.type}",
                path,
            )
