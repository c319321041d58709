"""What a path holds: one detection shared by the commands that take any stage's output."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from pipeline.errors import PipelineError

__all__ = ["KINDS", "ArtifactError", "detect"]

KINDS = ("recording", "ingested", "demonstrations", "library", "synthesized", "report")
RECORDING_SUFFIXES = (".mcap", ".bag", ".db3")


class ArtifactError(PipelineError, ValueError):
    """A path that holds nothing this pipeline reads."""


def detect(path: Path) -> str:
    """One of :data:`KINDS` for ``path``: a recording (MCAP, ROS 1 bag, ROS 2 bag folder), an ingested,
    demonstrations, library or report folder, or a synthesized MCAP (one with a ``synthesis`` metadata
    record)."""
    path = Path(path)
    if not path.exists():
        raise ArtifactError(f"{path}: no such file or folder")
    if path.is_dir():
        for marker, kind in (
            ("manifest.json", "library"),
            ("samples.parquet", "demonstrations"),
            ("recordings.parquet", "ingested"),  # version 1; version 2 is partitioned (recordings/)
            ("recordings/", "ingested"),
            ("loo.parquet", "report"),
            ("metadata.yaml", "recording"),
        ):
            if (path / marker).is_dir() if marker.endswith("/") else (path / marker).is_file():
                return kind
        raise ArtifactError(f"{path}: not a recording, ingested, demonstrations, library or report folder")
    if path.suffix == ".mcap":
        return "synthesized" if _has_synthesis_metadata(path) else "recording"
    if path.suffix in RECORDING_SUFFIXES:
        return "recording"
    raise ArtifactError(f"{path}: not a recording (.mcap, .bag, ROS 2 bag folder) or a pipeline folder")


def _has_synthesis_metadata(path: Path) -> bool:
    from mcap.reader import make_reader

    try:
        with open(path, "rb") as f:
            return any(m.name == "synthesis" for m in make_reader(f).iter_metadata())
    except Exception:  # any damage: not one of ours; the recording readers will say what is wrong
        return False


def is_synthesized_mcap(path: Path) -> bool:
    """A file ``pipeline synthesize`` wrote (an MCAP with its ``synthesis`` metadata record)."""
    return Path(path).suffix == ".mcap" and _has_synthesis_metadata(Path(path))


TRAJECTORY_GOAL_HEAD = "# FollowJointTrajectory goal"


def is_trajectory_goal(path: Path) -> bool:
    """A FollowJointTrajectory goal (YAML) that ``pipeline synthesize --trajectory-out`` wrote."""
    try:
        with open(path, "rb") as f:
            return f.read(len(TRAJECTORY_GOAL_HEAD)).decode("utf-8", "replace") == TRAJECTORY_GOAL_HEAD
    except OSError:
        return False


def is_rerun_recording(path: Path) -> bool:
    """A Rerun ``.rrd`` file (by its magic bytes)."""
    try:
        with open(path, "rb") as f:
            return f.read(4) == b"RRF2"
    except OSError:
        return False


def is_table_of(schema: str) -> Callable[[Path], bool]:
    """A recogniser for a Parquet file whose columns are exactly those of ``schemas/<schema>.json``'s table."""

    def check(path: Path) -> bool:
        import pyarrow.parquet as pq

        from pipeline.schema import load_schema

        try:
            names = pq.read_schema(path).names
        except Exception:  # not Parquet at all
            return False
        return any(names == [c["name"] for c in t["columns"]] for t in load_schema(schema)["tables"].values())

    return check


def is_bench_json(path: Path) -> bool:
    """A ``reports/bench.json`` written by ``pipeline benchmark``: a JSON list of named entries."""
    import json

    try:
        doc = json.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return False
    return isinstance(doc, list) and all(isinstance(e, dict) and "name" in e for e in doc)
