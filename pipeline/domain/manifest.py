"""The typed manifest of a library (``manifest.json``, ``schemas/library.json``).

Every key is validated against the schema (nested keys, types and ranges) when a manifest is read,
and held in frozen dataclasses, so no code reads an untyped dict or repeats a default. References
to other artifacts (the demonstrations a library was built from) are stored relative to the
library's own folder, so a library can be moved with its demonstrations or used from anywhere.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from pipeline.core.bspline import n_basis
from pipeline.core.choices import AimChoice, TimingChoice
from pipeline.core.frames import TrajectoryFrame
from pipeline.core.timing import TimingFunction
from pipeline.core.uncertainty import LandingUncertainty
from pipeline.domain.flight import BallFlight
from pipeline.domain.space import JsonValue, MovementSpace, SpaceError
from pipeline.io.tables import DatasetError
from pipeline.schema import SchemaError, validate_manifest

__all__ = ["FORMAT", "FORMAT_VERSION", "FitInfo", "Manifest", "Provenance", "TimingInfo"]

FORMAT = "throwlib-library"
FORMAT_VERSION = 6
TIMING_MODES: tuple[TimingChoice, ...] = (TimingChoice.SPLINE, TimingChoice.LOCAL)
AIMS: tuple[AimChoice, ...] = (AimChoice.FLIGHT, AimChoice.NONE)


@dataclass(frozen=True)
class FitInfo:
    """How the fits and the common knots were made (see :class:`~pipeline.domain.library.BuildOptions`)."""

    rows: str
    velocity_weight: float
    knot_criterion: str
    knot_velocity_weight: float
    knot_tolerance: float
    max_interior_knots: int
    kernel_neighbors: int
    converged: bool
    max_error: float
    stopped_because: str
    error_history: tuple[float, ...]

    def to_dict(self) -> dict[str, JsonValue]:
        return {
            "rows": self.rows,
            "velocity_weight": self.velocity_weight,
            "knot_criterion": self.knot_criterion,
            "knot_velocity_weight": self.knot_velocity_weight,
            "knot_tolerance": self.knot_tolerance,
            "max_interior_knots": self.max_interior_knots,
            "kernel_neighbors": self.kernel_neighbors,
            "converged": self.converged,
            "max_error": self.max_error,
            "stopped_because": self.stopped_because,
            "error_history": list(self.error_history),
        }


@dataclass(frozen=True, eq=False)
class TimingInfo:
    """The timing function (eqs. 10-11); whether synthesis uses it (``spline``) or the trajectory's own
    locally weighted model (``local``); and whether the duration is then aimed by the flight (``flight``:
    scaled so that the ball, leaving with the hand's velocity, reaches the goal's distance) or kept
    (``none``)."""

    mode: str
    function: TimingFunction
    aim: str = "none"

    def to_dict(self) -> dict[str, JsonValue]:
        d: dict[str, JsonValue] = dict(self.function.to_dict())
        d["mode"] = self.mode
        d["aim"] = self.aim
        return d


@dataclass(frozen=True)
class Provenance:
    """Where a library came from: ``source`` is the demonstrations folder (a resolved path at run time,
    stored relative to the library folder), or None when the library was built in memory."""

    source: Path | None
    n_examples: int

    def stored(self, folder: Path) -> str:
        if self.source is None:
            return ""
        return Path(os.path.relpath(Path(self.source).resolve(), Path(folder).resolve())).as_posix()


@dataclass(frozen=True, eq=False)
class Manifest:
    """Everything about a library but its arrays.

    Attributes
    ----------
    degree : int
        Spline degree (5).
    knots : ndarray, shape (N + degree + 1,)
        Common clamped knot vector on normalized time [0, 1].
    space : MovementSpace
        Cartesian, or joint space with its robot.
    goal_names, goal_units, position_names, position_units : tuple of str
        Dimension names and units (m, rad).
    goal_height : float or None
        Height of the basket opening, m.
    frame : TrajectoryFrame
        Frame the trajectories are stored in.
    fit : FitInfo
    timing : TimingInfo
    default_method : str
        Synthesis method used when none is asked for.
    sample_rate_hz : float
        Median sample rate of the examples, Hz.
    provenance : Provenance
    max_miss : float
        A throw predicted to land farther than this from its goal is refused, m.
    flight : BallFlight
        The ball's flight model (drag), from the demonstrations.
    """

    degree: int
    knots: NDArray[np.float64]
    space: MovementSpace
    goal_names: tuple[str, ...]
    goal_units: tuple[str, ...]
    position_names: tuple[str, ...]
    position_units: tuple[str, ...]
    goal_height: float | None
    frame: TrajectoryFrame
    fit: FitInfo
    timing: TimingInfo
    default_method: str
    sample_rate_hz: float
    provenance: Provenance
    max_miss: float = 0.05
    choices: dict[str, str] | None = None
    """Options chosen from the data, with why (``kernel_neighbors``, ``timing``)."""
    flight: BallFlight = field(default_factory=BallFlight)
    uncertainty: LandingUncertainty | None = None
    """The landing radius model, learned from leave-one-out (``Library.with_uncertainty``)."""

    @property
    def n_basis(self) -> int:
        return n_basis(self.knots, self.degree)

    @property
    def source_name(self) -> str:
        """The demonstrations folder, for messages."""
        return str(self.provenance.source) if self.provenance.source is not None else "library"

    def to_dict(self, folder: Path) -> dict[str, JsonValue]:
        """The JSON document, with the source relative to ``folder`` (where the library is written)."""
        return {
            "format": FORMAT,
            "format_version": FORMAT_VERSION,
            "degree": self.degree,
            "knots": self.knots.tolist(),
            "n_basis": self.n_basis,
            "space": self.space.kind,
            "goal_names": list(self.goal_names),
            "goal_units": list(self.goal_units),
            "position_names": list(self.position_names),
            "position_units": list(self.position_units),
            "goal_height_m": self.goal_height,
            "frame": self.frame.to_dict(),
            "fit": self.fit.to_dict(),
            "timing": self.timing.to_dict(),
            "default_method": self.default_method,
            "sample_rate_hz": self.sample_rate_hz,
            "source": self.provenance.stored(folder),
            "n_examples": self.provenance.n_examples,
            "robot": None if self.space.robot is None else self.space.robot.to_dict(),
            "flight": self.flight.to_dict(),
            "max_miss_m": self.max_miss,
            "choices": dict(self.choices or {}),
            "landing_uncertainty": self.uncertainty.to_dict() if self.uncertainty is not None else None,
        }

    @staticmethod
    def read(path: Path) -> Manifest:
        """Read and validate ``path`` (a library's ``manifest.json``): UTF-8 JSON matching the schema."""
        path = Path(path)
        if not path.is_file():
            raise DatasetError(f"{path}: missing; {path.parent} is not a library folder")
        try:
            doc = json.loads(path.read_bytes().decode("utf-8"))
        except UnicodeDecodeError:
            raise DatasetError(f"{path}: not UTF-8 text") from None
        except (json.JSONDecodeError, RecursionError) as exc:
            raise DatasetError(f"{path}: not valid JSON ({str(exc)[:80]})") from None
        return Manifest.from_dict(doc, path.parent, path)

    @staticmethod
    def from_dict(doc: dict[str, JsonValue], folder: Path, where: str | Path) -> Manifest:
        """A validated manifest; ``folder`` is the library folder its source is relative to."""
        if isinstance(doc, dict) and (doc.get("format"), doc.get("format_version")) != (FORMAT, FORMAT_VERSION):
            raise DatasetError(
                f"{where}: format {doc.get('format')!r} v{doc.get('format_version')!r}, this version reads "
                f"{FORMAT} v{FORMAT_VERSION}; rebuild the library with `pipeline build`"
            )
        validate_manifest(doc, where)
        return _parse(doc, Path(folder), str(where))


def _source_path(folder: Path, source: object, where: str) -> Path | None:
    """The demonstrations folder a library was built from, resolved against the library's folder."""
    if not source:
        return None
    try:
        return (folder / str(source)).resolve()
    except (ValueError, OSError) as exc:  # a NUL byte, a name the file system refuses
        raise SchemaError(f"{where}: source {str(source)[:60]!r} is not a path ({exc})") from None


def _parse(d: dict[str, JsonValue], folder: Path, where: str) -> Manifest:
    """The typed manifest of a document that passed the schema."""
    knots = np.asarray(d["knots"], dtype=np.float64)
    if int(d["n_basis"]) != n_basis(knots, int(d["degree"])):  # type: ignore[arg-type]
        raise SchemaError(f"{where}: n_basis {d['n_basis']} does not match {len(knots)} knots of degree {d['degree']}")
    if np.any(np.diff(knots) < 0) or knots[0] != 0.0 or knots[-1] != 1.0:
        raise SchemaError(f"{where}: knots must be non-decreasing from 0 to 1")
    try:
        space = MovementSpace.parse(d["space"], d["robot"], where)  # type: ignore[arg-type]
    except SpaceError as exc:
        raise SchemaError(str(exc)) from exc
    fit, timing, frame = d["fit"], d["timing"], d["frame"]
    assert isinstance(fit, dict) and isinstance(timing, dict) and isinstance(frame, dict)
    try:
        function = TimingFunction.from_dict(timing)
        traj_frame = TrajectoryFrame.from_dict(frame)
    except (ValueError, TypeError) as exc:
        raise SchemaError(f"{where}: timing or frame do not describe a valid function ({str(exc)[:80]})") from None
    goal_names = tuple(str(v) for v in d["goal_names"])  # type: ignore[union-attr]
    expected = tuple(len(k) - deg - 1 for k, deg in zip(function.knots, function.degrees, strict=False))
    if (
        len(function.knots) != len(goal_names)
        or len(function.degrees) != len(goal_names)
        or function.coefficients.shape[:-1] != expected
        or (traj_frame.kind == "goal_facing" and max(traj_frame.goal_xy) >= len(goal_names))
    ):
        raise SchemaError(f"{where}: timing or frame do not match the {len(goal_names)} goal dimension(s)")
    source = str(d["source"])
    return Manifest(
        degree=int(d["degree"]),  # type: ignore[arg-type]
        knots=knots,
        space=space,
        goal_names=goal_names,
        goal_units=tuple(str(v) for v in d["goal_units"]),  # type: ignore[union-attr]
        position_names=tuple(str(v) for v in d["position_names"]),  # type: ignore[union-attr]
        position_units=tuple(str(v) for v in d["position_units"]),  # type: ignore[union-attr]
        goal_height=None if d["goal_height_m"] is None else float(d["goal_height_m"]),  # type: ignore[arg-type]
        frame=traj_frame,
        fit=FitInfo(
            rows=str(fit["rows"]),
            velocity_weight=float(fit["velocity_weight"]),  # type: ignore[arg-type]
            knot_criterion=str(fit["knot_criterion"]),
            knot_velocity_weight=float(fit["knot_velocity_weight"]),  # type: ignore[arg-type]
            knot_tolerance=float(fit["knot_tolerance"]),  # type: ignore[arg-type]
            max_interior_knots=int(fit["max_interior_knots"]),  # type: ignore[arg-type]
            kernel_neighbors=int(fit["kernel_neighbors"]),  # type: ignore[arg-type]
            converged=bool(fit["converged"]),
            max_error=float(fit["max_error"]),  # type: ignore[arg-type]
            stopped_because=str(fit["stopped_because"]),
            error_history=tuple(float(v) for v in fit["error_history"]),  # type: ignore[union-attr, arg-type]
        ),
        timing=TimingInfo(str(timing["mode"]), function, str(timing["aim"])),
        default_method=str(d["default_method"]),
        sample_rate_hz=float(d["sample_rate_hz"]),  # type: ignore[arg-type]
        provenance=Provenance(_source_path(folder, source, where), int(d["n_examples"])),  # type: ignore[arg-type]
        max_miss=float(d["max_miss_m"]),  # type: ignore[arg-type]
        choices={str(k): str(v) for k, v in d["choices"].items()},  # type: ignore[union-attr]
        flight=_flight(d["flight"], where),
        uncertainty=_uncertainty(d["landing_uncertainty"], where),
    )


def _uncertainty(d: JsonValue, where: str) -> LandingUncertainty | None:
    if d is None:
        return None
    try:
        u = LandingUncertainty.from_dict(d)  # type: ignore[arg-type]
    except (KeyError, TypeError, ValueError) as exc:
        raise SchemaError(f"{where}: landing_uncertainty is not a radius model ({str(exc)[:60]})") from None
    if not all(np.isfinite([u.ratio, u.spacing, u.quantile, u.coverage])) or u.ratio < 0 or not 0 < u.quantile < 1:
        raise SchemaError(f"{where}: landing_uncertainty holds values out of range")
    return u


def _flight(d: JsonValue, where: str) -> BallFlight:
    try:
        return BallFlight.from_dict(d, where)
    except DatasetError as exc:
        raise SchemaError(str(exc)) from None
