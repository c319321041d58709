"""Parquet datasets: folders of tables described in ``schemas/``, written atomically.

A dataset is written into a temporary sibling folder and renamed into place at the end, so a
failed run leaves nothing half-written (and an existing dataset stays as it was until then).
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq

from pipeline.errors import PipelineError
from pipeline.io.atomic import atomic_file, fill_dir
from pipeline.schema import SchemaError, arrow_schema, load_schema, validate_table


class DatasetError(PipelineError, ValueError):
    """A dataset folder that cannot be read or written."""


def encode_metadata(meta: dict[str, Any]) -> dict[str, str]:
    """Schema-level Parquet metadata: every value JSON-encoded."""
    return {k: json.dumps(v) for k, v in meta.items()}


def decode_metadata(tab: pa.Table) -> dict[str, Any]:
    raw = tab.schema.metadata or {}
    out: dict[str, Any] = {}
    for k, v in raw.items():
        key = k.decode()
        if key.startswith("pandas") or key.startswith("ARROW"):
            continue
        out[key] = json.loads(v.decode())
    return out


def make_table(name: str, table: str, columns: dict[str, Any], metadata: dict[str, Any] | None = None) -> pa.Table:
    """A table with the schema of ``schemas/<name>.json``; raises :class:`SchemaError` on a mismatch."""
    schema = arrow_schema(name, table, encode_metadata(metadata) if metadata else None)
    try:
        return pa.Table.from_pydict(columns, schema=schema)
    except (pa.ArrowInvalid, pa.ArrowTypeError, KeyError) as exc:
        raise SchemaError(f"cannot build table '{table}' of schemas/{name}.json: {exc}") from exc


def write_atomic_dir(out: Path, fill: Callable[[Path], None], kind: str) -> Path:
    """Create folder ``out`` (a ``kind`` output) by letting ``fill`` write into a temporary sibling, then
    swapping it into place."""
    return fill_dir(out, fill, kind)


def write_table_atomic(tab: pa.Table, path: Path, name: str, table: str) -> Path:
    """Validate ``tab`` against ``schemas/<name>.json`` and write it as one Parquet file, atomically."""
    validate_table(tab, name, table, path)
    with atomic_file(path) as tmp:
        pq.write_table(tab, tmp, compression="zstd")
    return Path(path)


def write_dataset(
    out: Path,
    name: str,
    tables: dict[str, pa.Table],
    extra: dict[str, str] | None = None,
    also: dict[str, dict[str, pa.Table]] | None = None,
) -> Path:
    """Write ``tables`` of schema ``name`` (and extra text files, and the tables of other schemas
    ``also = {schema: {table: tab}}`` beside them) into folder ``out``, atomically."""
    groups = {name: tables, **(also or {})}

    def fill(tmp: Path) -> None:
        for schema, tabs in groups.items():
            spec = load_schema(schema)["tables"]
            for table, tab in tabs.items():
                validate_table(tab, schema, table, tmp / spec[table]["file"])
                pq.write_table(tab, tmp / spec[table]["file"], compression="zstd")
        for fname, text in (extra or {}).items():
            (tmp / fname).write_text(text)

    return write_atomic_dir(out, fill, name)


def read_dataset(path: Path, name: str) -> dict[str, pa.Table]:
    """Read and validate every table of schema ``name`` from folder ``path``."""
    path = Path(path)
    if not path.is_dir():
        raise DatasetError(f"{path}: not a {name} folder (it does not exist or is not a directory)")
    out = {}
    for table, spec in load_schema(name)["tables"].items():
        file = path / spec["file"]
        if not file.is_file():
            raise DatasetError(f"{file}: missing; {path} is not a complete {name} folder")
        try:
            tab = pq.read_table(file)
        except (pa.ArrowInvalid, OSError) as exc:
            raise DatasetError(f"{file}: not a readable Parquet file ({exc})") from exc
        validate_table(tab, name, table, file)
        out[table] = tab
    return out
