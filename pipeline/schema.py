"""Access to ``schemas/``, the single source of truth for every table and message the pipeline writes.

Writers build their Arrow schemas with :func:`arrow_schema`; readers check what they read with
:func:`validate_table`. Both raise :class:`SchemaError` with a message naming the file.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from functools import cache
from pathlib import Path
from typing import Any

import pyarrow as pa

from pipeline.errors import PipelineError

_TYPES: dict[str, pa.DataType] = {
    "string": pa.string(),
    "float64": pa.float64(),
    "int64": pa.int64(),
    "bool": pa.bool_(),
    "list<float64>": pa.list_(pa.float64()),
    "list<string>": pa.list_(pa.string()),
}


class SchemaError(PipelineError, ValueError):
    """Data that does not match its schema in ``schemas/``."""


def schema_dir() -> Path:
    """The ``schemas/`` folder: inside the installed package, or at the repository root."""
    here = Path(__file__).resolve().parent
    for candidate in (here / "_schemas", here.parent / "schemas"):
        if candidate.is_dir():
            return candidate
    raise SchemaError(f"schemas folder not found next to {here}")


@cache
def load_schema(name: str) -> dict[str, Any]:
    """The parsed ``schemas/<name>.json``."""
    path = schema_dir() / f"{name}.json"
    try:
        return dict(json.loads(path.read_text()))
    except FileNotFoundError as exc:
        raise SchemaError(f"{path}: no such schema") from exc


def table_spec(name: str, table: str) -> dict[str, Any]:
    spec = load_schema(name)["tables"]
    if table not in spec:
        raise SchemaError(f"schema '{name}' has no table '{table}'")
    return dict(spec[table])


def columns_of(
    name: str, table: str, metadata: dict[str, str] | dict[bytes, bytes] | None = None
) -> list[dict[str, Any]]:
    """The columns of ``table``, a column named with ``{goal}`` once per goal dimension: the names in the
    table's ``goal_names`` metadata (a JSON list), so that a table stays flat whatever its goals."""
    out: list[dict[str, Any]] = []
    meta = {(k.decode() if isinstance(k, bytes) else k): v for k, v in (metadata or {}).items()}
    for c in table_spec(name, table)["columns"]:
        if "{goal}" not in c["name"]:
            out.append(c)
            continue
        raw = meta.get("goal_names")
        try:
            names = json.loads(raw.decode() if isinstance(raw, bytes) else raw) if raw is not None else None
        except (json.JSONDecodeError, UnicodeDecodeError):
            names = None
        if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
            raise SchemaError(f"table '{table}' of schemas/{name}.json needs goal_names metadata (a list of names)")
        out += [{**c, "name": c["name"].replace("{goal}", n)} for n in names]
    return out


def arrow_schema(name: str, table: str, metadata: dict[str, str] | None = None) -> pa.Schema:
    """Arrow schema of ``table`` in schema ``name``, with optional key-value metadata."""
    fields = [
        pa.field(c["name"], _TYPES[c["type"]], nullable=bool(c["nullable"])) for c in columns_of(name, table, metadata)
    ]
    return pa.schema(fields, metadata=metadata)


def validate_table(tab: pa.Table, name: str, table: str, where: str | Path) -> None:
    """Check columns, types and nulls of ``tab`` against the schema; ``where`` names the file in errors."""
    spec = table_spec(name, table)
    try:
        columns = {c["name"]: c for c in columns_of(name, table, tab.schema.metadata)}
    except SchemaError as exc:
        raise SchemaError(f"{where}: {exc}") from None
    missing = [c for c in columns if c not in tab.column_names]
    if missing:
        raise SchemaError(f"{where}: missing column(s) {', '.join(missing)} required by schemas/{name}.json")
    extra = [c for c in tab.column_names if c not in columns]
    if extra:
        raise SchemaError(f"{where}: unexpected column(s) {', '.join(extra)} not in schemas/{name}.json")
    for cname, col in columns.items():
        expected = _TYPES[col["type"]]
        actual = tab.schema.field(cname).type
        if actual != expected and not (pa.types.is_large_string(actual) and expected == pa.string()):
            raise SchemaError(f"{where}: column '{cname}' has type {actual}, schemas/{name}.json says {col['type']}")
        if not col["nullable"] and tab.column(cname).null_count:
            raise SchemaError(f"{where}: column '{cname}' has {tab.column(cname).null_count} null value(s)")
    required = spec.get("metadata", {})
    meta = tab.schema.metadata or {}
    absent = [k for k in required if k.encode() not in meta and not _optional_meta(required[k])]
    if absent:
        raise SchemaError(f"{where}: missing metadata key(s) {', '.join(absent)}")


def _optional_meta(description: str) -> bool:
    return "absent if" in description


def _is_number(v: object) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


def _is_int(v: object) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


_CHECKS: dict[str, Callable[[object], bool]] = {
    "string": lambda v: isinstance(v, str),
    "integer": _is_int,
    "bool": lambda v: isinstance(v, bool),
    "float64": _is_number,
    "float64|null": lambda v: v is None or _is_number(v),
    "object": lambda v: isinstance(v, dict),
    "object|null": lambda v: v is None or isinstance(v, dict),
    "list": lambda v: isinstance(v, list),
    "list|null": lambda v: v is None or isinstance(v, list),
    "list<float64>": lambda v: isinstance(v, list) and all(_is_number(x) for x in v),
    "list<float64>|null": lambda v: v is None or (isinstance(v, list) and all(_is_number(x) for x in v)),
    "list<integer>": lambda v: isinstance(v, list) and all(_is_int(x) for x in v),
    "list<string>": lambda v: isinstance(v, list) and all(isinstance(x, str) for x in v),
}


def validate_keys(doc: dict[str, Any], keys: dict[str, Any], where: str | Path, prefix: str = "") -> None:
    """Check ``doc`` against a schema's ``keys``: every key present with its type, and the
    ``enum``, ``minimum``, ``maximum``, ``exclusive_minimum``, ``min_items``, ``max_items`` and nested
    ``keys`` the schema gives. Raises :class:`SchemaError` naming the key."""
    missing = [prefix + k for k in keys if k not in doc]
    if missing:
        raise SchemaError(f"{where}: missing manifest key(s) {', '.join(missing)}")
    for key, spec in keys.items():
        value, name = doc[key], prefix + key
        if not _CHECKS[spec["type"]](value):
            shown = repr(value) if len(repr(value)) <= 60 else repr(value)[:57] + "..."
            raise SchemaError(f"{where}: manifest key '{name}' should be {spec['type']}, got {shown}")
        if value is None:
            continue
        if "enum" in spec and value not in spec["enum"]:
            raise SchemaError(f"{where}: manifest key '{name}' is {value!r}, expected one of {spec['enum']}")
        _check_range(value, spec, where, name)
        if "keys" in spec:
            validate_keys(value, spec["keys"], where, name + ".")


def _check_range(value: Any, spec: dict[str, Any], where: str | Path, name: str) -> None:
    if isinstance(value, list):
        lo, hi = spec.get("min_items", 0), spec.get("max_items", 1_000_000)
        if not lo <= len(value) <= hi:
            raise SchemaError(f"{where}: manifest key '{name}' has {len(value)} items, expected {lo} to {hi}")
        return
    if not _is_number(value):
        return
    if "minimum" in spec and value < spec["minimum"]:
        raise SchemaError(f"{where}: manifest key '{name}' is {value}, at least {spec['minimum']} expected")
    if "maximum" in spec and value > spec["maximum"]:
        raise SchemaError(f"{where}: manifest key '{name}' is {value}, at most {spec['maximum']} expected")
    if "exclusive_minimum" in spec and not value > spec["exclusive_minimum"]:
        raise SchemaError(f"{where}: manifest key '{name}' is {value}, more than {spec['exclusive_minimum']} expected")


def validate_manifest(manifest: dict[str, Any], where: str | Path) -> None:
    """Check a library manifest against ``schemas/library.json``, nested keys, types and ranges included."""
    if not isinstance(manifest, dict):
        raise SchemaError(f"{where}: a manifest is a JSON object")
    validate_keys(manifest, load_schema("library")["manifest"]["keys"], where)
