"""Parquet datasets: folders of tables described in ``schemas/``, written atomically.

A dataset is written into a temporary sibling folder and renamed into place at the end, so a
failed run leaves nothing half-written (and an existing dataset stays as it was until then).
"""

from __future__ import annotations

import itertools
import json
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from numpy.typing import NDArray

from pipeline.errors import PipelineError
from pipeline.io.atomic import atomic_file, fill_dir, read_marker
from pipeline.io.card import write_card
from pipeline.schema import SchemaError, arrow_schema, load_schema, validate_table


class DatasetError(PipelineError, ValueError):
    """A dataset folder that cannot be read or written."""


FOLDER_KINDS = {
    "ingested": "written by pipeline ingest",
    "demonstrations": "written by pipeline segment, simulate or retarget",
    "library": "written by pipeline build",
    "synthesized": "written by pipeline synthesize --goals",
    "report": "written by pipeline report",
    "recordings": "written by pipeline simulate --as-recording",
}
"""The kinds of folder output, and what writes each: a folder of one kind given for another is named."""


def check_kind(path: Path, name: str) -> None:
    """Refuse, naming what it is, one of our folders of another kind than ``name`` (a library given to
    ``build``); folders without our marker are left to the schema checks."""
    marker = read_marker(path)
    kind = marker.get("kind") if marker else None
    if name in FOLDER_KINDS and isinstance(kind, str) and kind != name:
        made = FOLDER_KINDS.get(kind, "")
        article = "an" if name[0] in "aeiou" else "a"
        raise DatasetError(
            f"{path}: this is a {kind} folder{f' ({made})' if made else ''}, not {article} {name} folder"
        )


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
    """A table with the schema of ``schemas/<name>.json``; raises :class:`SchemaError` on a mismatch.

    ``columns`` maps every column of the schema to a sequence or numpy array (``None``: null) or an Arrow
    array of its type."""
    schema = arrow_schema(name, table, encode_metadata(metadata) if metadata else None)
    where = f"cannot build table '{table}' of schemas/{name}.json"
    missing = [f.name for f in schema if f.name not in columns]
    extra = [c for c in columns if c not in schema.names]
    problems = ([f"no column(s) {', '.join(missing)}"] if missing else []) + (
        [f"column(s) {', '.join(extra)} not in it"] if extra else []
    )
    if problems:
        raise SchemaError(f"{where}: {'; '.join(problems)}")
    arrays = []
    for field in schema:
        try:
            arrays.append(arrow_array(columns[field.name], field.type))
        except (TypeError, ValueError, OverflowError, pa.ArrowException) as exc:
            raise SchemaError(f"{where}: column '{field.name}': {exc}") from exc
    lengths = {len(a) for a in arrays}
    if len(lengths) > 1:
        raise SchemaError(f"{where}: columns of different lengths {sorted(lengths)}")
    return pa.Table.from_arrays(arrays, schema=schema)


# Arrays are built from and read into numpy buffers, not with ``pa.array``/``to_numpy``: those import
# pandas on first use (0.4 s at the start of every command), to check whether the data are pandas objects.


def _validity(values: list[Any], fill: Any = None) -> tuple[list[Any], pa.Buffer | None, int]:
    """The values with every null replaced by ``fill`` (by default the first value that is not null, so
    that the slots hold one kind of value), the validity bitmap and the null count."""
    if not any(v is None for v in values):
        return values, None, 0
    valid = np.array([v is not None for v in values], dtype=np.bool_)
    if fill is None:
        fill = next((v for v in values if v is not None), 0)
    filled = [fill if v is None else v for v in values]
    return filled, pa.py_buffer(np.packbits(valid, bitorder="little")), int(len(valid) - np.count_nonzero(valid))


def nan_as_null(values: NDArray[np.float64]) -> pa.Array:
    """A float64 column whose NaN (and infinite) values are nulls: what SQL and pandas treat as missing."""
    a = np.ascontiguousarray(values, dtype=np.float64)
    valid = np.isfinite(a)
    if valid.all():
        return pa.Array.from_buffers(pa.float64(), len(a), [None, pa.py_buffer(a)], null_count=0)
    bitmap = pa.py_buffer(np.packbits(valid, bitorder="little"))
    return pa.Array.from_buffers(pa.float64(), len(a), [bitmap, pa.py_buffer(a)], null_count=int(len(a) - valid.sum()))


def _numbers(values: Any, dtype: pa.DataType) -> pa.Array:
    if isinstance(values, np.ndarray) and values.dtype != object:
        if values.ndim != 1:
            raise ValueError(f"expected one value per row, got an array of shape {values.shape}")
        raw, bitmap, nulls = values, None, 0
    else:
        filled, bitmap, nulls = _validity(list(values))
        raw = np.asarray(filled)
        if raw.dtype == object or raw.ndim != 1:
            raise TypeError("values are not all numbers")
    kind = raw.dtype.kind
    if pa.types.is_boolean(dtype):
        if kind != "b" and raw.size:
            raise TypeError(f"expected booleans, got {raw.dtype}")
        data = pa.py_buffer(np.packbits(raw.astype(np.bool_), bitorder="little"))
    else:
        target = np.float64 if pa.types.is_floating(dtype) else np.int64
        if raw.size and kind not in "biuf":
            raise TypeError(f"expected numbers, got {raw.dtype}")
        if target is np.int64 and kind == "f" and not np.all(np.isfinite(raw) & (raw == np.round(raw))):
            raise ValueError("integer column holds fractional or non-finite values")
        data = pa.py_buffer(np.ascontiguousarray(raw, dtype=target))
    return pa.Array.from_buffers(dtype, len(raw), [bitmap, data], null_count=nulls)


def _offsets(lengths: np.ndarray) -> pa.Buffer:
    ends = np.concatenate([[0], np.cumsum(lengths, dtype=np.int64)])
    if ends[-1] >= 2**31:
        raise OverflowError("more than 2**31 values in one column")
    return pa.py_buffer(ends.astype(np.int32))


def _strings(values: Sequence[Any]) -> pa.Array:
    filled, bitmap, nulls = _validity(list(values), "")
    bad = next((v for v in filled if not isinstance(v, str)), None)
    if bad is not None:
        raise TypeError(f"expected strings, got {type(bad).__name__} {bad!r}")
    data = "".join(filled).encode("utf-8")
    lengths = np.fromiter(map(len, filled), dtype=np.int64, count=len(filled))
    if len(data) != int(lengths.sum()):  # not all ASCII: lengths in bytes
        lengths = np.fromiter((len(v.encode("utf-8")) for v in filled), dtype=np.int64, count=len(filled))
    return pa.Array.from_buffers(
        pa.string(), len(filled), [bitmap, _offsets(lengths), pa.py_buffer(data)], null_count=nulls
    )


def _lists(values: Any, dtype: pa.ListType) -> pa.Array:
    if isinstance(values, np.ndarray) and values.dtype != object and values.ndim == 2:
        rows: Any = values
        lengths = np.full(len(values), values.shape[1], dtype=np.int64)
        bitmap, nulls = None, 0
        flat: Any = values.ravel()
    else:
        rows = list(values)
        filled, bitmap, nulls = _validity(rows, ())
        lengths = np.fromiter(map(len, filled), np.int64, len(filled))
        flat = list(itertools.chain.from_iterable(filled))
        if pa.types.is_floating(dtype.value_type):
            flat = np.asarray(flat, dtype=np.float64) if flat else np.zeros(0)
    child = arrow_array(flat, dtype.value_type)
    return pa.Array.from_buffers(dtype, len(rows), [bitmap, _offsets(lengths)], null_count=nulls, children=[child])


def arrow_array(values: Any, dtype: pa.DataType) -> pa.Array:
    """An Arrow array of type ``dtype`` (a type of ``schemas/``: string, float64, int64, bool or a list of
    float64 or string) from a sequence or numpy array, ``None`` for null; Arrow arrays are cast."""
    if isinstance(values, pa.ChunkedArray):
        values = values.combine_chunks()
    if isinstance(values, pa.Array):
        return values if values.type == dtype else values.cast(dtype)
    if pa.types.is_string(dtype):
        return _strings(values)
    if pa.types.is_list(dtype):
        return _lists(values, dtype)
    if pa.types.is_floating(dtype) or pa.types.is_integer(dtype) or pa.types.is_boolean(dtype):
        return _numbers(values, dtype)
    raise TypeError(f"no builder for Arrow type {dtype}")


def list_offsets(arr: pa.ListArray) -> NDArray[np.int32]:
    """The ``len(arr) + 1`` offsets of a list array's rows into its values, read from its buffer
    (``value_lengths`` and ``flatten`` import ``pyarrow.compute``: 40 ms of a one-goal CLI call)."""
    if not len(arr):
        return np.zeros(1, dtype=np.int32)
    return np.frombuffer(arr.buffers()[1], dtype=np.int32)[arr.offset : arr.offset + len(arr) + 1]


def _list_values(arr: pa.ListArray) -> pa.Array:
    """``arr.flatten()``; without nulls, as a slice of its values (no ``pyarrow.compute``)."""
    if arr.null_count:
        return arr.flatten()
    offsets = list_offsets(arr)
    return arr.values.slice(int(offsets[0]), int(offsets[-1] - offsets[0]))


def numbers(column: pa.ChunkedArray | pa.Array) -> np.ndarray:
    """A numeric or boolean column (or the flattened values of a list column) as a numpy array; nulls of a
    float column are NaN (other columns with nulls are an error)."""
    arr = column.combine_chunks() if isinstance(column, pa.ChunkedArray) else column
    if pa.types.is_list(arr.type):
        arr = _list_values(arr)
    n, off = len(arr), arr.offset
    bitmap, data = arr.buffers()[:2]
    if pa.types.is_boolean(arr.type):
        out = np.unpackbits(np.frombuffer(data, np.uint8), bitorder="little")[off : off + n].astype(np.bool_)
    elif pa.types.is_floating(arr.type) or pa.types.is_integer(arr.type):
        out = np.frombuffer(data, dtype=arr.type.to_pandas_dtype())[off : off + n].copy()
    else:
        raise TypeError(f"column of type {arr.type} is not numeric")
    if arr.null_count:
        if not pa.types.is_floating(arr.type):
            raise ValueError(f"column of type {arr.type} holds nulls")
        valid = np.unpackbits(np.frombuffer(bitmap, np.uint8), bitorder="little")[off : off + n].astype(np.bool_)
        out[~valid] = np.nan
    return out


def write_atomic_dir(
    out: Path,
    fill: Callable[[Path], None],
    kind: str,
    sources: list[dict[str, Any]] | Callable[[], list[dict[str, Any]]] | None = None,
    options: dict[str, Any] | None = None,
    resumable: bool = False,
    known: dict[str, dict[str, Any]] | None = None,
) -> Path:
    """Create folder ``out`` (a ``kind`` output) by letting ``fill`` write into a temporary sibling, then
    swapping it into place, with its dataset card (``dataset.json``: the files, and the ``sources`` and
    ``options`` a stage gives, or that ``sources``, called, returns once ``fill`` is done; ``known``: card
    entries ``fill`` already has, by path)."""

    def filled(tmp: Path) -> None:
        fill(tmp)
        listed = sources() if callable(sources) else sources
        write_card(tmp, kind, listed, options, final=Path(out), known=known)

    return fill_dir(out, filled, kind, resumable)


def write_parquet(tab: pa.Table, where: Any) -> None:
    """Every Parquet file here: zstd, dictionary pages for text columns only (for numbers they cost the
    writer a hash table of every value, 35 MB for a 5 MB library, and save nothing)."""
    text = [f.name for f in tab.schema if pa.types.is_string(f.type) or pa.types.is_dictionary(f.type)
            or (pa.types.is_list(f.type) and pa.types.is_string(f.type.value_type))]  # fmt: skip
    pq.write_table(tab, where, compression="zstd", use_dictionary=text)


def write_table_atomic(tab: pa.Table, path: Path, name: str, table: str) -> Path:
    """Validate ``tab`` against ``schemas/<name>.json`` and write it as one Parquet file, atomically."""
    validate_table(tab, name, table, path)
    with atomic_file(path) as tmp:
        write_parquet(tab, tmp)
    return Path(path)


PART = "part-0.parquet"
"""The file of one partition, as Spark, Arrow and DuckDB name them."""

HIVE_NULL = "__HIVE_DEFAULT_PARTITION__"
"""The partition of rows whose partition column is null (Hive's name, which Arrow reads as null)."""


def partition_key(spec: dict[str, Any]) -> str | None:
    """The Hive partition key of a table spec (``recording`` for ``"partition": "recording_id"``), or None."""
    col = spec.get("partition")
    return None if col is None else str(col).removesuffix("_id")


def partition_dir(folder: Path, spec: dict[str, Any], value: str) -> Path:
    """Folder of one partition of a partitioned table: ``<table>/<key>=<value>/`` (the value URI-encoded,
    as Arrow's and DuckDB's Hive partitioning decode it)."""
    from urllib.parse import quote

    return Path(folder) / Path(spec["file"]).stem / f"{partition_key(spec)}={quote(value, safe='')}"


def partition_values(folder: Path, spec: dict[str, Any]) -> list[str]:
    """The values of a partitioned table's partitions in ``folder``, sorted."""
    from urllib.parse import unquote

    root, prefix = Path(folder) / Path(spec["file"]).stem, f"{partition_key(spec)}="
    if not root.is_dir():
        return []
    return sorted(unquote(p.name[len(prefix) :]) for p in root.iterdir() if p.name.startswith(prefix) and p.is_dir())


def parquet_bytes(tab: pa.Table, name: str, table: str, where: str | Path = "") -> bytes:
    """``tab``, validated against ``schemas/<name>.json``, as the bytes of the Parquet file every writer
    here writes (zstd): what a worker hands back for its driver to store."""
    validate_table(tab, name, table, where or f"table '{table}'")
    sink = pa.BufferOutputStream()
    write_parquet(tab, sink)
    return sink.getvalue().to_pybytes()


def partition_file(folder: Path, name: str, table: str, value: str) -> Path:
    """The file of partition ``value`` of a partitioned table of ``schemas/<name>.json`` in ``folder``."""
    return partition_dir(folder, load_schema(name)["tables"][table], value) / PART


def write_partition(folder: Path, name: str, table: str, value: str, tab: pa.Table) -> Path:
    """Write the rows of partition ``value`` of a partitioned table of ``schemas/<name>.json`` into
    ``folder`` (the temporary folder of an output, swapped in whole)."""
    path = partition_file(folder, name, table, value)
    validate_table(tab, name, table, path)
    path.parent.mkdir(parents=True, exist_ok=True)
    write_parquet(tab, path)
    return path


def write_dataset(
    out: Path,
    name: str,
    tables: dict[str, pa.Table],
    extra: dict[str, str] | None = None,
    also: dict[str, dict[str, pa.Table]] | None = None,
    sources: list[dict[str, Any]] | None = None,
    options: dict[str, Any] | None = None,
) -> Path:
    """Write ``tables`` of schema ``name`` (and extra text files, and the tables of other schemas
    ``also = {schema: {table: tab}}`` beside them) into folder ``out``, atomically, with its dataset card
    (``sources`` and ``options`` as :func:`pipeline.io.card.write_card` takes them). A partitioned table
    is written one partition per value of its partition column."""
    groups = {name: tables, **(also or {})}

    def fill(tmp: Path) -> None:
        for schema, tabs in groups.items():
            spec = load_schema(schema)["tables"]
            for table, tab in tabs.items():
                if spec[table].get("partition"):
                    col = spec[table]["partition"]
                    keys = [HIVE_NULL if v is None else v for v in tab.column(col).to_pylist()]
                    order = {k: i for i, k in enumerate(dict.fromkeys(keys))}
                    codes = np.fromiter((order[k] for k in keys), np.int64, len(keys))
                    rows = np.argsort(codes, kind="stable")
                    bounds = np.searchsorted(codes[rows], np.arange(len(order) + 1))
                    for key, i in order.items():
                        write_partition(tmp, schema, table, key, tab.take(pa.array(rows[bounds[i] : bounds[i + 1]])))
                    continue
                validate_table(tab, schema, table, tmp / spec[table]["file"])
                write_parquet(tab, tmp / spec[table]["file"])
        for fname, text in (extra or {}).items():
            (tmp / fname).write_text(text)

    return write_atomic_dir(out, fill, name, sources, options)


def _read_parquet(file: Path, name: str, table: str) -> pa.Table:
    try:
        with pq.ParquetFile(file) as parquet:  # not pq.read_table: that imports pyarrow.dataset, and pandas
            tab = parquet.read()
    except (pa.ArrowInvalid, OSError) as exc:
        raise DatasetError(f"{file}: not a readable Parquet file ({exc})") from exc
    validate_table(tab, name, table, file)
    return tab


def read_table(path: Path, name: str, table: str, values: list[str] | None = None) -> pa.Table | None:
    """Table ``table`` of schema ``name`` from folder ``path``: a partitioned table's partitions in the
    order of their values (only ``values`` where given: a value without a partition has no rows), or the
    single file an older folder holds (only the rows of ``values`` where given); None where an optional
    table is absent."""
    spec = load_schema(name)["tables"][table]
    file = Path(path) / spec["file"]
    if spec.get("partition") and not file.is_file():
        parts = []
        for value in partition_values(path, spec) if values is None else values:
            part = partition_dir(path, spec, value) / PART
            if not part.is_file():
                if values is not None:
                    continue  # no rows in this table
                raise DatasetError(f"{part}: missing; {path} is not a complete {name} folder")
            parts.append(_read_parquet(part, name, table))
        if parts:
            return pa.concat_tables(parts)
        return arrow_schema(name, table).empty_table()
    if not file.is_file() and spec.get("optional"):  # added in a later version: older folders lack it
        return None
    if not file.is_file():
        raise DatasetError(f"{file}: missing; {path} is not a complete {name} folder")
    tab = _read_parquet(file, name, table)
    if values is not None and spec.get("partition"):
        import pyarrow.compute as pc

        tab = tab.filter(pc.is_in(tab.column(spec["partition"]), pa.array(values)))
    return tab


def read_dataset(path: Path, name: str) -> dict[str, pa.Table]:
    """Read and validate every table of schema ``name`` from folder ``path``."""
    path = Path(path)
    if not path.is_dir():
        raise DatasetError(f"{path}: not a {name} folder (it does not exist or is not a directory)")
    check_kind(path, name)
    out = {}
    for table in load_schema(name)["tables"]:
        tab = read_table(path, name, table)
        if tab is not None:
            out[table] = tab
    return out
