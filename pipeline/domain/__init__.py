"""The domain layer: the objects every stage works on, with their contracts.

Stages, the CLI and notebooks use these; none of them imports another stage for a type or a formula.
"""

from pipeline.domain.demonstrations import Demonstrations
from pipeline.domain.library import BuildError, BuildOptions, Library
from pipeline.domain.manifest import FitInfo, Manifest, Provenance, TimingInfo
from pipeline.domain.space import CARTESIAN, MovementSpace, RobotSpec, SpaceError
from pipeline.domain.synthesis import Batch, SynthesisError, SynthesizedMovement, synthesize, synthesize_many

__all__ = [
    "CARTESIAN",
    "Batch",
    "BuildError",
    "BuildOptions",
    "Demonstrations",
    "FitInfo",
    "Library",
    "Manifest",
    "MovementSpace",
    "Provenance",
    "RobotSpec",
    "SpaceError",
    "SynthesisError",
    "SynthesizedMovement",
    "TimingInfo",
    "synthesize",
    "synthesize_many",
]
