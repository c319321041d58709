"""What a path holds: one detection shared by the commands that take any stage's output."""

from __future__ import annotations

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
            ("recordings.parquet", "ingested"),
            ("loo.parquet", "report"),
            ("metadata.yaml", "recording"),
        ):
            if (path / marker).is_file():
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
