"""Recordings and outputs named by URI (``s3://bucket/archive``, ``gs://...``, ``file:///data/...``), through
``pyarrow.fs``: whatever filesystem Arrow reaches there (S3 and GCS built in, others with their package).

A recording named by URI is copied to a local temporary file by the task that reads it (the readers
seek); an output named by URI is written locally as usual, then uploaded with its dataset card and
marker last, so that a reader that finds the card finds every file it lists. An existing output at
the URI is replaced only when it is this tool's output of the same kind (its marker says so).
"""

from __future__ import annotations

import json
import shutil
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path, PurePosixPath
from typing import Any

from pipeline.errors import PipelineError

__all__ = ["UriError", "fetched", "is_uri", "list_recordings", "published"]

URI_SUFFIXES = (".mcap", ".bag")
"""What a folder URI is searched for (with ROS 2 bag folders: those with a metadata.yaml)."""


class UriError(PipelineError, ValueError):
    """A URI that cannot be reached or holds nothing to read."""


def is_uri(text: str | Path) -> bool:
    """Whether ``text`` names a location by URI (``scheme://...``) rather than a local path."""
    return isinstance(text, str) and "://" in text


def _open(uri: str) -> tuple[Any, str]:
    import pyarrow.fs as pafs

    try:
        return pafs.FileSystem.from_uri(uri)
    except Exception as exc:  # Arrow raises its own kinds for an unknown scheme, a bad bucket, credentials
        first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise UriError(f"{uri}: cannot be opened ({first})") from None


def _join(uri: str, name: str) -> str:
    return uri.rstrip("/") + "/" + name


def list_recordings(uri: str) -> list[str]:
    """The recordings a URI names: itself for a file, else the MCAP and ROS 1 bag files and ROS 2 bag
    folders inside it (not deeper), sorted."""
    import pyarrow.fs as pafs

    fs, path = _open(uri)
    info = fs.get_file_info(path)
    if info.type == pafs.FileType.File:
        return [uri]
    if info.type != pafs.FileType.Directory:
        raise UriError(f"{uri}: no such file or folder")
    if fs.get_file_info(str(PurePosixPath(path) / "metadata.yaml")).type == pafs.FileType.File:
        return [uri]  # a ROS 2 bag folder
    found = []
    for entry in fs.get_file_info(pafs.FileSelector(path)):
        name = PurePosixPath(entry.path).name
        if entry.type == pafs.FileType.File and PurePosixPath(name).suffix.lower() in URI_SUFFIXES:
            found.append(_join(uri, name))
        elif entry.type == pafs.FileType.Directory:
            if fs.get_file_info(str(PurePosixPath(entry.path) / "metadata.yaml")).type == pafs.FileType.File:
                found.append(_join(uri, name))
    if not found:
        raise UriError(f"{uri}: no recordings (.mcap, .bag or ROS 2 bag folders) inside")
    return sorted(found)


@contextmanager
def fetched(uri: str) -> Iterator[Path]:
    """A local copy of the file or folder at ``uri`` (same name), removed afterwards."""
    import pyarrow.fs as pafs

    fs, path = _open(uri)
    with tempfile.TemporaryDirectory(prefix="throwlib-fetch-") as tmp:
        local = Path(tmp) / PurePosixPath(path).name
        try:  # a file to a file, a folder's files into the folder
            pafs.copy_files(path, str(local), source_filesystem=fs, destination_filesystem=pafs.LocalFileSystem())
        except OSError as exc:
            raise UriError(f"{uri}: cannot be read ({str(exc).splitlines()[0]})") from None
        yield local


def _absolute_sources(card: Path) -> None:
    """The card's sources, stored relative to the folder, as ``file://`` URIs: relative to a folder that
    is uploaded elsewhere they would name nothing."""
    if not card.is_file():
        return
    doc = json.loads(card.read_text(encoding="utf-8"))
    for source in doc.get("sources") or []:
        if "://" not in source["path"]:
            source["path"] = (card.parent / source["path"]).resolve().as_uri()
    card.write_text(json.dumps(doc, indent=1, default=str) + "\n", encoding="utf-8")


def _marker_kind(fs: Any, path: str) -> str | None:
    from pipeline.io.atomic import MARKER, TOOL

    try:
        with fs.open_input_stream(str(PurePosixPath(path) / MARKER)) as f:
            doc = json.loads(f.read().decode("utf-8"))
    except (OSError, ValueError):
        return None
    return str(doc.get("kind")) if isinstance(doc, dict) and doc.get("tool") == TOOL else None


@contextmanager
def published(uri: str, kind: str, force: bool = False) -> Iterator[Path]:
    """A local folder to write an output into; uploaded to ``uri`` when the block succeeds (every file,
    then the dataset card, then the marker), nothing uploaded when it fails. ``uri`` must be new, empty
    or this tool's earlier output of ``kind`` (whose files are removed first), unless ``force``."""
    import pyarrow.fs as pafs

    from pipeline.io.atomic import MARKER, OutputError
    from pipeline.io.card import CARD

    fs, path = _open(uri)
    info = fs.get_file_info(path)
    if info.type == pafs.FileType.File:
        raise OutputError(f"{uri}: is a file, not this tool's {kind} output; choose another --out (nothing changed)")
    existing = info.type == pafs.FileType.Directory and bool(fs.get_file_info(pafs.FileSelector(path)))
    if existing and not force:
        found = _marker_kind(fs, path)
        if found != kind:
            what = f"holds a {found} output, not {kind}" if found else "exists and is not an output of this tool"
            raise OutputError(f"{uri}: {what}; choose another --out (nothing was changed)")
    with tempfile.TemporaryDirectory(prefix="throwlib-publish-") as tmp:
        local = Path(tmp) / "out"
        yield local
        _absolute_sources(local / CARD)
        if existing:
            fs.delete_dir_contents(path)
        fs.create_dir(path, recursive=True)
        last = [CARD, MARKER]
        for f in sorted(p for p in local.rglob("*") if p.is_file() and p.name not in last):
            rel = f.relative_to(local).as_posix()
            fs.create_dir(str(PurePosixPath(path) / rel).rsplit("/", 1)[0], recursive=True)
            with fs.open_output_stream(str(PurePosixPath(path) / rel)) as dst, open(f, "rb") as src:
                shutil.copyfileobj(src, dst)
        for name in last:
            if (local / name).is_file():
                with fs.open_output_stream(str(PurePosixPath(path) / name)) as dst:
                    dst.write((local / name).read_bytes())
