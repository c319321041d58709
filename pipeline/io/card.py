"""The dataset card: ``dataset.json`` in every folder output, describing the folder from inside it.

In the spirit of LeRobot's ``meta/info.json``: what kind of output it is, which software wrote it, its
conventions (units, frames), every file with its size, content hash and, for Parquet, rows and columns
with their units and frames from ``schemas/``, and where a stage gives them, its sources (with content
hashes) and options. Paths are relative to the folder, so the card travels with it.
"""

from __future__ import annotations

import hashlib
import json
import os
from functools import cache
from pathlib import Path, PurePosixPath
from typing import Any

import pyarrow.parquet as pq

from pipeline.schema import load_schema, schema_dir, validate_keys

__all__ = ["CARD", "CARD_VERSION", "CONVENTIONS", "file_entry", "sha256_of", "source_entry", "write_card"]

CARD = "dataset.json"
CARD_VERSION = 1
CONVENTIONS = {
    "units": "SI: metres, seconds, radians (units named in column names and in schemas/)",
    "frames": "REP 103: world is x forward, y left, z up; positions in world unless a column says otherwise",
    "times": "*_unix_s: Unix time of the recording's clock; *_time_s and t_s: from the movement's start",
}


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("throwlib-pipeline")
    except PackageNotFoundError:
        return "0+unknown"


@cache
def _tables_by_file() -> dict[str, tuple[str, dict[str, Any]]]:
    """File name -> (schema name, table spec) over every schema in ``schemas/``."""
    out: dict[str, tuple[str, dict[str, Any]]] = {}
    for path in sorted(schema_dir().glob("*.json")):
        doc = load_schema(path.stem)
        for spec in doc.get("tables", {}).values():
            if isinstance(spec, dict) and "file" in spec:
                out.setdefault(spec["file"], (path.stem, spec))
    return out


def sha256_of(path: Path) -> str:
    """SHA-256 of a file's content, or of a folder's files concatenated in name order (a ROS 2 bag)."""
    path = Path(path)
    files = [path] if path.is_file() else sorted(p for p in path.iterdir() if p.is_file())
    h = hashlib.sha256()
    for f in files:
        with open(f, "rb") as fh:
            while block := fh.read(1 << 20):
                h.update(block)
    return h.hexdigest()


def _entry(folder: Path, path: Path) -> dict[str, Any]:
    rel = path.relative_to(folder).as_posix()
    if path.suffix == ".parquet":
        return file_entry(rel, path.read_bytes())
    return {"path": rel, "bytes": path.stat().st_size, "sha256": sha256_of(path)}


def file_entry(rel: str, data: bytes) -> dict[str, Any]:
    """The card's entry of a file at ``rel`` (relative to its folder) holding ``data``: size and hash, and
    for Parquet its schema, rows and columns with their units and frames; a worker that wrote the bytes
    can give it, so that the card need not read the file again."""
    import io

    name = PurePosixPath(rel)
    entry: dict[str, Any] = {"path": rel, "bytes": len(data), "sha256": hashlib.sha256(data).hexdigest()}
    known = _tables_by_file().get(name.name)
    if known is None and name.name == "part-0.parquet":  # a partition: <table>/<key>=<value>/part-0.parquet
        known = _tables_by_file().get(f"{name.parent.parent.name}.parquet")
    if known is not None:
        entry["schema"] = f"schemas/{known[0]}.json"
    if name.suffix == ".parquet":
        meta = pq.read_metadata(io.BytesIO(data))
        entry["rows"] = meta.num_rows
        units = {c["name"]: c for c in known[1]["columns"]} if known else {}
        entry["columns"] = [
            {"name": f.name, "type": str(f.type),
             **{k: units[f.name][k] for k in ("unit", "frame") if f.name in units and units[f.name][k]}}
            for f in meta.schema.to_arrow_schema()
        ]  # fmt: skip
    return entry


def source_entry(path: Path | str, sha256: str | None = None) -> dict[str, Any]:
    """A source of an output: its path (or URI) as given and its content hash (:func:`sha256_of`), computed
    unless given (an ingested recording's is known already)."""
    if "://" in str(path):
        return {"path": str(path), "sha256": sha256}
    p = Path(path)
    return {"path": str(path), "sha256": sha256 if sha256 is not None or not p.exists() else sha256_of(p)}


def write_card(
    folder: Path,
    kind: str,
    sources: list[dict[str, Any]] | None = None,
    options: dict[str, Any] | None = None,
    final: Path | None = None,
    known: dict[str, dict[str, Any]] | None = None,
) -> None:
    """Write ``dataset.json`` into ``folder`` (the temporary folder of an output, once it is filled):
    ``sources`` as :func:`source_entry` gives them, their paths stored relative to ``final`` (where the
    output ends up), ``options`` as JSON values; ``known``: entries (:func:`file_entry`) already computed,
    by path, used where the file's size agrees."""
    files = sorted(p for p in folder.rglob("*") if p.is_file() and not p.name.startswith(".") and p.name != CARD)
    known = known or {}
    entries = []
    for p in files:  # an entry given by the writer of the file stands where its size agrees
        rel = p.relative_to(folder).as_posix()
        given = known.get(rel)
        entries.append(given if given is not None and given["bytes"] == p.stat().st_size else _entry(folder, p))
    card: dict[str, Any] = {
        "card_version": CARD_VERSION,
        "kind": kind,
        "software": {"name": "throwlib-pipeline", "version": _version()},
        "conventions": CONVENTIONS,
        "counts": {"files": len(entries), **{e["path"]: e["rows"] for e in entries if "rows" in e}},
        "files": entries,
    }
    card["sources"] = None
    if sources is not None:
        where = Path(final if final is not None else folder).resolve()
        card["sources"] = [{**e, "path": e["path"] if "://" in str(e["path"]) else  # a URI stays one
                            Path(os.path.relpath(Path(e["path"]).resolve(), where)).as_posix()}
                           for e in sources]  # fmt: skip
    card["options"] = json.loads(json.dumps(options, default=str)) if options is not None else None
    validate_keys(card, load_schema("dataset_card")["card"]["keys"], folder / CARD)  # schemas/dataset_card.json
    (folder / CARD).write_text(json.dumps(card, indent=1, default=str) + "\n", encoding="utf-8")
