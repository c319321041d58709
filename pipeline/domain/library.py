"""A common-knot movement library (paper §III-A, §III-C): build, save, load.

The library holds the common knots, each example's normal equations and own spline, the kernel
radii and the timing function: all that synthesis needs, in the folder layout of
``schemas/library.json``.
"""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

import numpy as np
from numpy.typing import NDArray

from pipeline.core.ballistics import FlightModel
from pipeline.core.bspline import DEGREE, evaluate, retime, rows_at
from pipeline.core.choices import AimChoice, Fit, FrameChoice, TimingChoice
from pipeline.core.fit import (
    SampleSet,
    evaluate_rows,
    evaluate_samples,
    normal_bands,
    solve_examples_from_bands,
)
from pipeline.core.frames import TrajectoryFrame
from pipeline.core.jit import thread_budget
from pipeline.core.kinematics import LimitUse, limit_use
from pipeline.core.knots import FoldStart, KnotResult, extract_common_knots, extract_common_knots_folds, finish_fold
from pipeline.core.regression import (
    METHODS,
    GoalRegressor,
    goal_groups,
    kernel_scales,
    kernel_scales_without,
    nearest_other_target,
)
from pipeline.core.timing import TimingFunction, fit_timing
from pipeline.domain.demonstrations import Demonstrations
from pipeline.domain.manifest import FitInfo, Manifest, Provenance, TimingInfo
from pipeline.domain.summary import goal_spans, html_summary, line_summary, span
from pipeline.errors import PipelineError
from pipeline.io.atomic import check_output
from pipeline.io.card import source_entry
from pipeline.io.tables import DatasetError, check_kind, make_table, numbers, read_dataset, write_dataset
from pipeline.progress import Progress, as_progress

if TYPE_CHECKING:
    import pandas as pd

    from pipeline.domain.flight import BallFlight
    from pipeline.domain.space import MovementSpace
    from pipeline.io.executor import Executor

__all__ = ["BuildError", "BuildOptions", "Library"]

SCHEMA = "library"
FITS: tuple[Fit, ...] = tuple(Fit)
DEFAULT_VELOCITY_WEIGHT = 0.01
"""Weight of velocity rows (normalized time) against position rows in fits and the knot criterion."""
DEFAULT_TOLERANCE = {"pos": 1e-4, "pos+vel": 2e-4}
"""Knot-extraction tolerance on the per-sample error, m (or rad)."""
DEFAULT_METHOD = "linear"
DEFAULT_MAX_MISS = 0.05
"""A synthesized throw predicted to land farther than this from its goal (m) is refused."""
MAX_SAMPLES = 10_000_000
"""Most samples one movement of a library may have (duration x sample rate): bounds what output allocates."""
FRAME_CHOICES: tuple[FrameChoice, ...] = tuple(FrameChoice)
AIM_CHOICES: tuple[AimChoice, ...] = tuple(AimChoice)


class BuildError(PipelineError, ValueError):
    """Demonstrations that cannot be made into a library, or options that do not fit them."""


@dataclass(frozen=True)
class BuildOptions:
    """How a library is built; every option is checked when the options are made.

    Attributes
    ----------
    fit : {"pos+vel", "pos"}
        Rows of the fits and of eq. (6): positions and velocities (the paper's Table I) or positions
        only (Table II).
    frame : {"auto", "goal_facing", "world"}
        ``goal_facing`` stores examples turned about the thrower's vertical axis to face their goal;
        ``auto``: goal_facing for Cartesian demonstrations with a known base, or for an arm whose first
        joint is vertical through its base; else world.
    pivot : (x, y) or None
        Vertical axis of ``goal_facing``, m; default: the demonstrations' base.
    tolerance : float or None
        Knot tolerance, m (or rad); default per fit (:data:`DEFAULT_TOLERANCE`).
    velocity_weight : float
        Weight of velocity rows for ``pos+vel``.
    max_interior_knots : int
        Cap on knot insertions.
    knot_criterion : {"pos", "pos+vel"} or None
        Error used for knot extraction; default: same as ``fit``.
    kernel_neighbors : int or None
        Kernel radius from the k-th nearest target (1 = the paper's eq. 8); None: chosen from the goals
        (1 for a regular design, 3 for scattered goals; see :func:`choose_defaults`).
    timing : {"auto", "spline", "local"}
        ``spline``: the paper's eqs. 10-11 (a tensor-product B-spline of the goal); ``local``: the same
        locally weighted model and weights as the trajectory; ``auto``: spline when it fits the examples'
        timings to within a millisecond, else local.
    max_miss : float
        Synthesis refuses a throw predicted to land farther than this from its goal, m.
    aim : {"auto", "flight", "none"}
        ``flight``: each synthesized duration is scaled (shape and release phase kept) so that the
        released ball reaches the goal's distance along the throw; ``none``: the timing model's duration
        as it is (the paper's method); ``auto``: flight for throws (release times and a basket height).
    """

    fit: Fit = Fit.POS_VEL
    frame: FrameChoice = FrameChoice.AUTO
    pivot: tuple[float, float] | None = None
    tolerance: float | None = None
    velocity_weight: float = DEFAULT_VELOCITY_WEIGHT
    max_interior_knots: int = 120
    knot_criterion: Fit | None = None
    kernel_neighbors: int | None = None
    timing: TimingChoice = TimingChoice.AUTO
    max_miss: float = DEFAULT_MAX_MISS
    aim: AimChoice = AimChoice.AUTO

    def __post_init__(self) -> None:
        # strings are taken as the enum members they name (a typo is refused here, once)
        for name, kind in (("aim", AimChoice), ("timing", TimingChoice), ("fit", Fit), ("frame", FrameChoice),
                           ("knot_criterion", Fit)):  # fmt: skip
            value = getattr(self, name)
            if value is None and name == "knot_criterion":
                continue
            if value not in tuple(kind):
                what = name.replace("_", " ")
                raise BuildError(f"unknown {what} '{value}'; choose one of {', '.join(kind)}")
            object.__setattr__(self, name, kind(value))
        if not (np.isfinite(self.max_miss) and self.max_miss > 0):
            raise BuildError(f"max miss must be a positive number of metres, got {self.max_miss}")
        if self.tolerance is not None and not (np.isfinite(self.tolerance) and self.tolerance > 0):
            raise BuildError(f"knot tolerance must be a positive number, got {self.tolerance}")
        if not (np.isfinite(self.velocity_weight) and self.velocity_weight >= 0):
            raise BuildError(f"velocity weight must be a number >= 0, got {self.velocity_weight}")
        if not 0 <= self.max_interior_knots <= 10_000:
            raise BuildError(f"max interior knots must be between 0 and 10000, got {self.max_interior_knots}")
        if self.kernel_neighbors is not None and self.kernel_neighbors < 1:
            raise BuildError(f"kernel neighbors must be at least 1, got {self.kernel_neighbors}")
        if self.pivot is not None and not all(np.isfinite(self.pivot)):
            raise BuildError(f"pivot must be finite X,Y in metres, got {self.pivot}")

    @property
    def criterion(self) -> str:
        return self.knot_criterion or self.fit

    @staticmethod
    def of(manifest: Manifest) -> BuildOptions:
        """The options a library was built with (to rebuild it from a subset of its examples)."""
        fit, frame = manifest.fit, manifest.frame
        return BuildOptions(
            fit=Fit(fit.rows),
            frame=FrameChoice(frame.kind),
            pivot=frame.pivot if frame.kind == "goal_facing" else None,
            tolerance=fit.knot_tolerance,
            velocity_weight=fit.velocity_weight or fit.knot_velocity_weight or DEFAULT_VELOCITY_WEIGHT,
            max_interior_knots=fit.max_interior_knots,
            knot_criterion=Fit(fit.knot_criterion),
            kernel_neighbors=fit.kernel_neighbors,
            timing=TimingChoice(manifest.timing.mode),
            max_miss=manifest.max_miss,
            aim=AimChoice(manifest.timing.aim),
        )


@dataclass(frozen=True, eq=False)
class Library:
    """A built library: its :class:`~pipeline.domain.manifest.Manifest` and the arrays synthesis works on.

    Attributes
    ----------
    manifest : Manifest
    regressor : GoalRegressor
        Goals ``(n, m)``, kernel radii ``(n,)``, normal equations (Gram bands ``(n, N, degree + 1)``,
        right-hand sides ``(n, N, D)``) and
        each example's own coefficients ``(n, N, D)`` in the library frame.
    durations, release_times : ndarray, shape (n,)
        The examples' T_i and t_r, s (NaN where there is no release).
    sources : tuple of str
        Provenance of each example.
    fit_rms, fit_max : ndarray, shape (n,)
        Residual of each example's own spline on the common knots, m or rad.
    n_samples : ndarray, shape (n,)
        Samples per example.
    """

    manifest: Manifest
    regressor: GoalRegressor
    durations: NDArray[np.float64]
    release_times: NDArray[np.float64]
    sources: tuple[str, ...]
    fit_rms: NDArray[np.float64]
    fit_max: NDArray[np.float64]
    n_samples: NDArray[np.int64]

    @property
    def ids(self) -> tuple[str, ...]:
        return self.regressor.ids

    def __len__(self) -> int:
        return len(self.ids)

    def _summary(self) -> dict[str, str]:
        m = self.manifest
        goals = goal_spans(m.goal_names, m.goal_units, self.goals)
        return {
            "space": f"joints of {m.space.robot.urdf_name}" if m.space.robot is not None else "Cartesian hand path",
            "common knots": f"{m.n_basis} basis functions, {len(m.knots) - 12} interior knots",
            "method": m.default_method,
            "goals": goals,
            "durations": span(self.durations, "s"),
            "fit rms": span(self.fit_rms * 1000, "mm" if not m.space.is_joint else "mrad"),
            "timing": f"{m.timing.aim} aim",
            "flight": m.flight.describe(),
        }

    def __repr__(self) -> str:
        return line_summary("Library", f"of {len(self)} examples", self._summary())

    def _repr_html_(self) -> str:
        return html_summary("Library", f"of {len(self)} examples", self._summary())

    def to_pandas(self) -> pd.DataFrame:
        """One row per example: id, source, goal (one column per dimension), duration and release time
        (s), samples and the residual of its own spline on the common knots (rms and max, m or rad)."""
        import pandas as pd

        cols: dict[str, object] = {"example_id": list(self.ids), "source": list(self.sources)}
        for k, name in enumerate(self.manifest.goal_names):
            cols[f"goal_{name}"] = self.goals[:, k]
        cols |= {"duration_s": self.durations, "release_time_s": self.release_times, "samples": self.n_samples,
                 "fit_rms": self.fit_rms, "fit_max": self.fit_max}  # fmt: skip
        return pd.DataFrame(cols)

    @property
    def goals(self) -> NDArray[np.float64]:
        return self.regressor.goals

    @property
    def knots(self) -> NDArray[np.float64]:
        return self.manifest.knots

    @property
    def frame(self) -> TrajectoryFrame:
        return self.manifest.frame

    @property
    def timing(self) -> TimingFunction:
        return self.manifest.timing.function

    @property
    def has_release(self) -> bool:
        return "release_time_s" in self.timing.names

    @property
    def is_throw(self) -> bool:
        """A throw: examples with release times and a basket height, so a landing can be predicted."""
        return self.manifest.goal_height is not None and self.has_release

    @property
    def flight(self) -> FlightModel:
        """The ball's flight model (drag constant, gravity) of the library."""
        return self.manifest.flight.model

    def landing(self, position: NDArray[np.float64], velocity: NDArray[np.float64]) -> NDArray[np.float64]:
        """Where balls released from the hand states ``(g, 3)`` (m, m/s, world) descend through the basket
        height ``(g, 2)``, m: the ball leaves with the hand's velocity (as a gripper releases it) and flies
        by the library's flight model (eq. 13 when drag-free); NaN where it never does or the library has
        no basket height."""
        height = self.manifest.goal_height
        if height is None:
            return np.full((len(np.atleast_2d(position)), 2), np.nan)
        return self.flight.landing_point(position, velocity, height)

    def example_fit(self, index: int) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """Example ``index`` as the library holds it (its own spline on the common knots), sampled at the
        library's rate: times ``(n,)`` s, positions and velocities ``(n, D)`` in world."""
        T = float(self.durations[index])
        t = np.linspace(0.0, T, max(2, int(np.floor(T * self.manifest.sample_rate_hz)) + 1))
        k = retime(self.knots, T)
        c = self.regressor.coefficients[index]
        yaw = self.frame.yaw(self.goals[index : index + 1])[0]
        p, v = self.frame.to_world(evaluate(c, k, t), evaluate(c, k, t, nu=1), yaw)
        assert v is not None
        return t, p, v

    def limit_use(self) -> list[LimitUse]:
        """Joint-space libraries: each example's peak joint speeds and accelerations against the arm's
        limits, on its own spline (what synthesis blends); empty for Cartesian libraries."""
        robot = self.manifest.space.robot
        if robot is None:
            return []
        names = robot.arm().joint_names
        out = []
        for i in range(len(self.ids)):
            t, _, qd = self.example_fit(i)
            out.append(limit_use(t, qd, names, robot.speed_limits(), robot.acceleration_array()))
        return out

    def local_folds(self) -> Iterator[tuple[int, Library]]:
        """``(i, self.without(i))`` for every example ``i``, each timed locally (the timing mode ``local``;
        the timing spline, which local timing does not use, is not refitted): the folds of a leave-one-out
        on this library's own knots, for many examples. The folds share their arrays, each valid until the
        next is made: fold ``i + 1`` is fold ``i`` with one row put back, and the kernel radii are computed
        again only near the held-out goal (:func:`kernel_scales_without`)."""
        n = len(self.ids)
        reg, m = self.regressor, self.manifest
        arrays = (reg.goals, reg.band, reg.rhs, reg.coefficients, self.durations, self.release_times,
                  self.fit_rms, self.fit_max, self.n_samples)  # fmt: skip
        bufs: list[Any] = [a[1:].copy() for a in arrays]  # without example 0
        manifest = replace(
            m, timing=replace(m.timing, mode=TimingChoice.LOCAL), provenance=Provenance(m.provenance.source, n - 1)
        )
        from scipy.spatial import cKDTree

        group, tree = goal_groups(reg.goals), cKDTree(reg.goals)
        for i in range(n):
            if i:
                for buf, a in zip(bufs, arrays, strict=True):
                    buf[i - 1] = a[i - 1]
            goals, band, rhs, coefficients, durations, release, fit_rms, fit_max, n_samples = bufs
            ids = reg.ids[:i] + reg.ids[i + 1 :]
            scales = kernel_scales_without(reg.goals, reg.scales, m.fit.kernel_neighbors, i, reg.ids, group, tree)
            yield (
                i,
                Library(
                    manifest=manifest,
                    regressor=GoalRegressor(goals, scales, band, rhs, coefficients, ids),
                    durations=durations,
                    release_times=release,
                    sources=self.sources[:i] + self.sources[i + 1 :],
                    fit_rms=fit_rms,
                    fit_max=fit_max,
                    n_samples=n_samples,
                ),
            )

    def without(self, index: int) -> Library:
        """This library without example ``index``, on the same common knots: kernel radii and the timing
        function are refitted on the others (the knots still saw the example)."""
        keep = np.arange(len(self.ids)) != index
        reg = self.regressor
        ids = tuple(i for k, i in enumerate(reg.ids) if keep[k])
        goals = reg.goals[keep]
        cols = [self.durations[keep]] + ([self.release_times[keep]] if self.has_release else [])
        timing = fit_timing(goals, np.column_stack(cols), self.timing.names)
        m = self.manifest
        manifest = replace(
            m, timing=replace(m.timing, function=timing), provenance=Provenance(m.provenance.source, len(ids))
        )
        scales = kernel_scales_without(reg.goals, reg.scales, m.fit.kernel_neighbors, index, reg.ids)
        return Library(
            manifest=manifest,
            regressor=GoalRegressor(goals, scales, reg.band[keep], reg.rhs[keep], reg.coefficients[keep], ids),
            durations=self.durations[keep],
            release_times=self.release_times[keep],
            sources=tuple(s for k, s in enumerate(self.sources) if keep[k]),
            fit_rms=self.fit_rms[keep],
            fit_max=self.fit_max[keep],
            n_samples=self.n_samples[keep],
        )

    # ------------------------------------------------------------------------------------------ build

    @staticmethod
    def build(
        demos: Demonstrations,
        options: BuildOptions | None = None,
        source: Path | None = None,
        progress: bool | Progress = False,
    ) -> Library:
        """Common knots, per-example normal equations and the timing function for ``demos``.

        Parameters
        ----------
        demos : Demonstrations
            At least two examples with distinct goals.
        options : BuildOptions, optional
        source : Path, optional
            The demonstrations folder (recorded, relative to where the library is saved).
        progress : bool or callable
            True shows a bar (on stderr) over the knot insertions, the long part; or a
            ``progress(iterable, desc, total)`` wrapper.
        """
        plan = _Plan.of(demos, options, source)
        samples = library_samples(demos, plan.frame)
        plan = replace(plan, demos=_Examples.of(demos))  # the samples are in ``samples`` now: a caller that
        del demos  # keeps no reference of its own (``pipeline build``) has the recorded ones freed
        result = _common_knots(samples, plan.tolerance, plan.knot_weight, plan.options.max_interior_knots, progress)
        return plan.library(result, _Fits.of(samples, result.knots, plan.fit_weight))

    # ------------------------------------------------------------------------------------------ files

    def save(self, out: Path, overwrite: bool = False) -> Path:
        """Write the library folder atomically (the manifest's source relative to ``out``). As ``--out``
        does: ``out`` must be new, empty, or an earlier library of this tool; anything else (a user's
        folder or file, demonstrations) is refused unless ``overwrite`` (``--force``)."""
        out = Path(out).expanduser()
        check_output(out, SCHEMA, (), overwrite)
        reg = self.regressor
        n = reg.rhs.shape[0]
        ids = list(reg.ids)
        rel = [None if np.isnan(v) else float(v) for v in self.release_times]
        examples = make_table(
            SCHEMA,
            "examples",
            {
                "example_id": ids,
                "source": list(self.sources),
                "goal": reg.goals,
                "duration_s": self.durations.tolist(),
                "release_time_s": rel,
                "kernel_radius": reg.scales.tolist(),
                "fit_rms": self.fit_rms.tolist(),
                "fit_max": self.fit_max.tolist(),
                "n_samples": self.n_samples.tolist(),
            },
        )
        coefficients = make_table(
            SCHEMA, "coefficients", {"example_id": ids, "coefficients": reg.coefficients.reshape(n, -1)}
        )
        normal = make_table(
            SCHEMA,
            "normal_equations",
            {"example_id": ids, "gram_band": reg.band.reshape(n, -1), "rhs": reg.rhs.reshape(n, -1)},
        )
        doc = self.manifest.to_dict(Path(out))
        Manifest.from_dict(doc, Path(out), Path(out) / "manifest.json")  # what is written must read back
        src = self.manifest.provenance.source
        return write_dataset(
            out,
            SCHEMA,
            {"examples": examples, "coefficients": coefficients, "normal_equations": normal},
            {"manifest.json": json.dumps(doc, indent=2)},
            sources=[source_entry(Path(src))] if src is not None else None,
            options={"build": dataclasses.asdict(BuildOptions.of(self.manifest))},
        )

    @staticmethod
    def load(path: Path) -> Library:
        """Read and validate a library folder written by :meth:`save`."""
        path = Path(path)
        check_kind(path, SCHEMA)
        manifest = Manifest.read(path / "manifest.json")
        tabs = read_dataset(path, SCHEMA)
        ex = tabs["examples"]
        ids = tuple(str(i) for i in ex.column("example_id").to_pylist())
        for name in ("coefficients", "normal_equations"):
            if tuple(str(i) for i in tabs[name].column("example_id").to_pylist()) != ids:
                raise DatasetError(f"{path}: {name}.parquet lists other examples than examples.parquet")
        if len(ids) != manifest.provenance.n_examples or len(ids) < 2:
            raise DatasetError(f"{path}: {len(ids)} examples, the manifest says {manifest.provenance.n_examples}")
        nb, dim, n = manifest.n_basis, len(manifest.position_names), len(ids)

        def arr(table: str, col: str, shape: tuple[int, ...]) -> NDArray[np.float64]:
            flat = numbers(tabs[table].column(col))
            if flat.size != int(np.prod(shape)):
                raise DatasetError(f"{path / (table + '.parquet')}: '{col}' does not hold {shape} values")
            out = np.asarray(flat, dtype=np.float64).reshape(shape)
            if not np.all(np.isfinite(out)):
                raise DatasetError(f"{path / (table + '.parquet')}: '{col}' holds non-finite values")
            return out

        scales = numbers(ex.column("kernel_radius")).astype(np.float64)
        if not np.all(np.isfinite(scales) & (scales > 0)):
            raise DatasetError(f"{path / 'examples.parquet'}: kernel radii must be positive numbers")
        reg = GoalRegressor(
            goals=arr("examples", "goal", (n, len(manifest.goal_names))),
            scales=scales,
            band=arr("normal_equations", "gram_band", (n, nb, manifest.degree + 1)),
            rhs=arr("normal_equations", "rhs", (n, nb, dim)),
            coefficients=arr("coefficients", "coefficients", (n, nb, dim)),
            ids=ids,
        )
        durations = numbers(ex.column("duration_s")).astype(np.float64)
        if not np.all(np.isfinite(durations) & (durations > 0)):
            raise DatasetError(f"{path / 'examples.parquet'}: durations must be positive numbers")
        if durations.max() * manifest.sample_rate_hz > MAX_SAMPLES:
            raise DatasetError(
                f"{path}: examples of {durations.max():.4g} s at {manifest.sample_rate_hz:.4g} Hz would be more than "
                f"{MAX_SAMPLES} samples per movement"
            )
        return Library(
            manifest=manifest,
            regressor=reg,
            durations=durations,
            release_times=numbers(ex.column("release_time_s")).astype(np.float64),
            sources=tuple(str(s) for s in ex.column("source").to_pylist()),
            fit_rms=numbers(ex.column("fit_rms")).astype(np.float64),
            fit_max=numbers(ex.column("fit_max")).astype(np.float64),
            n_samples=numbers(ex.column("n_samples")).astype(np.int64),
        )


REGULAR_CV = 0.1
"""Goals whose nearest-target distances vary less than this (coefficient of variation) are a regular design."""
SMOOTH_TIMING_S = 1e-3
"""Timings that a smooth function of the goal fits to within this (RMS, s) are taken as exact."""


def choose_defaults(
    goals: NDArray[np.float64], values: NDArray[np.float64], timing: TimingFunction, options: BuildOptions
) -> tuple[BuildOptions, dict[str, str]]:
    """Resolve ``kernel_neighbors=None`` and ``timing="auto"`` from the examples, with why.

    A regular design (the paper's grids: nearest-target distances all alike) keeps the paper's settings,
    1 neighbour; scattered goals (recorded throws, relabelled misses) take radii from the 3rd nearest
    target, so that every local model has support. Timings that the tensor B-spline of the goal fits to
    within :data:`SMOOTH_TIMING_S` keep it (the paper's eqs. 10-11); scattered ones (segmentation noise
    of a few ms) use the trajectory's own locally weighted model, which stays consistent with it.
    """
    choices: dict[str, str] = {}
    group = goal_groups(goals)
    targets = int(group.max()) + 1
    k = options.kernel_neighbors
    if k is None:
        nn = nearest_other_target(np.asarray(goals, dtype=np.float64), group, 1)  # inf with one target
        cv = float(np.std(nn) / np.mean(nn)) if np.all(np.isfinite(nn)) else 0.0
        k = 1 if cv < REGULAR_CV else min(3, targets - 1)
        how = "a regular design" if cv < REGULAR_CV else "scattered"
        choices["kernel_neighbors"] = f"{k}: the goals are {how} (nearest-target distances vary {cv:.0%})"
    else:
        choices["kernel_neighbors"] = f"{k}: given"
    mode = options.timing
    if mode == "auto":
        rms = float(np.max(np.sqrt(np.mean((timing(goals) - values) ** 2, axis=0))))
        mode = TimingChoice.SPLINE if rms < SMOOTH_TIMING_S else TimingChoice.LOCAL
        choices["timing"] = (
            f"{mode}: the timing spline fits the examples' timings to {rms * 1000:.3g} ms RMS "
            f"({'<' if mode == 'spline' else '>='} {SMOOTH_TIMING_S * 1000:g} ms)"
        )
    else:
        choices["timing"] = f"{mode}: given"
    return replace(options, kernel_neighbors=k, timing=mode), choices


def _aimed(
    manifest: Manifest,
    options: BuildOptions,
    choices: dict[str, str],
    demos: Demonstrations | _Examples,
    coefficients: NDArray[np.float64],
) -> Manifest:
    """The manifest with the aim resolved; for throws the choice also says how well the hand's release
    states explain the examples' goals (a ratio far from 1: the tracked point is not where the ball left)."""
    throw = (
        manifest.goal_height is not None
        and bool(np.all(np.isfinite(demos.release_times)))
        and demos.goals.shape[1] > max(manifest.frame.goal_xy)
    )
    ratio = ball_speed_ratio(manifest, demos.goals, coefficients, demos.durations, demos.release_times)
    aim = options.aim
    if aim == "auto":
        aim = AimChoice.FLIGHT if throw else AimChoice.NONE
        why = "a throw (release times and a basket height)" if throw else "not a throw (no release or no basket height)"
        choices["aim"] = f"{aim}: {why}"
    else:
        choices["aim"] = f"{aim}: given"
        if aim == "flight" and not throw:
            raise BuildError(
                f"{manifest.source_name}: --aim flight needs throws with release times and a basket height"
            )
    if throw:
        choices["aim"] += (
            f"; the examples' goals are where their hand release states fly at {ratio:.4g}x the hand's speed "
            f"(median; 1 = the ball leaves with the hand's velocity) with the flight {manifest.flight.describe()}"
        )
    return replace(manifest, timing=replace(manifest.timing, aim=aim), choices=choices)


_KNOTS_SEEN: dict[str, KnotResult] = {}


def _common_knots(
    samples: SampleSet, tolerance: float, velocity_weight: float, max_knots: int, progress: bool | Progress = False
) -> KnotResult:
    """:func:`extract_common_knots`, remembered for the last few sample sets of this process: libraries
    that differ only in their timing options (the flight aim, the kernel) share their knots."""
    h = hashlib.sha1()
    for a in (samples.example, samples.s, samples.position, samples.velocity):
        if a is not None:
            h.update(np.ascontiguousarray(a).tobytes())
    key = f"{h.hexdigest()}:{samples.n_examples}:{tolerance!r}:{velocity_weight!r}:{max_knots}"
    ticks = iter(as_progress(progress)(range(max_knots + 1), "common knots", max_knots + 1))
    if key not in _KNOTS_SEEN:
        if len(_KNOTS_SEEN) >= 4:
            _KNOTS_SEEN.pop(next(iter(_KNOTS_SEEN)))
        _KNOTS_SEEN[key] = extract_common_knots(
            samples, tolerance, velocity_weight, max_knots, on_knot=lambda n, err: next(ticks, None)
        )
    for _ in ticks:  # the bar ends full: the search stopped (tolerance, plateau or cap), or was remembered
        pass
    return _KNOTS_SEEN[key]


@dataclass(frozen=True)
class _Examples:
    """What a build keeps of its demonstrations once their samples are in the library frame: all but the
    samples (whose median rate it keeps)."""

    ids: list[str]
    sources: list[str]
    goals: NDArray[np.float64]
    durations: NDArray[np.float64]
    release_times: NDArray[np.float64]
    space: MovementSpace
    goal_names: list[str]
    goal_units: list[str]
    position_names: list[str]
    position_units: list[str]
    goal_height: float | None
    flight: BallFlight
    sample_rate_hz: float

    @staticmethod
    def of(demos: Demonstrations | _Examples, rates_hz: NDArray[np.float64] | None = None) -> _Examples:
        """``rates_hz``: :func:`example_rates` of ``demos``, if known (the folds of a leave-one-out take
        theirs from the whole set's: each example's median costs as much as its samples)."""
        if isinstance(demos, _Examples):
            return demos
        rate = float(np.median(example_rates(demos) if rates_hz is None else rates_hz))
        return _Examples(list(demos.ids), list(demos.sources), demos.goals, demos.durations, demos.release_times,
                         demos.space, list(demos.goal_names), list(demos.goal_units), list(demos.position_names),
                         list(demos.position_units), demos.goal_height, demos.flight, rate)  # fmt: skip

    def __len__(self) -> int:
        return len(self.ids)


def example_rates(demos: Demonstrations) -> NDArray[np.float64]:
    """Each example's sample rate (Hz): one over the median interval between its samples."""
    return np.array([1.0 / np.median(np.diff(t)) for t in demos.times])


@dataclass(frozen=True)
class _Plan:
    """What a build decides before the knots: checked demonstrations, resolved options, timing and frame."""

    demos: Demonstrations | _Examples
    options: BuildOptions
    choices: dict[str, str]
    timing: TimingFunction
    scales: NDArray[np.float64]
    frame: TrajectoryFrame
    source: Path | None

    @staticmethod
    def of(demos: Demonstrations, options: BuildOptions | None, source: Path | None) -> _Plan:
        options = options or BuildOptions()
        where = str(source) if source is not None else "demonstrations"
        uses_vel = "pos+vel" in (options.fit, options.criterion)
        if uses_vel and demos.velocities is None:
            raise BuildError(f"{where}: no velocities in the samples; use --fit pos")
        if len(demos) < 2:
            raise BuildError(f"{where}: a library needs at least 2 examples, got {len(demos)}")
        has_release = bool(np.all(np.isfinite(demos.release_times)))
        values = np.column_stack([demos.durations, demos.release_times]) if has_release else demos.durations[:, None]
        names = ("duration_s", "release_time_s") if has_release else ("duration_s",)
        timing = fit_timing(demos.goals, values, names)
        options, choices = choose_defaults(demos.goals, values, timing, options)
        assert options.kernel_neighbors is not None
        scales = kernel_scales(demos.goals, demos.ids, options.kernel_neighbors)
        return _Plan(demos, options, choices, timing, scales, _frame(demos, options, where), source)

    @property
    def tolerance(self) -> float:
        o = self.options
        return o.tolerance if o.tolerance is not None else DEFAULT_TOLERANCE[o.criterion]

    @property
    def knot_weight(self) -> float:
        return self.options.velocity_weight if self.options.criterion == "pos+vel" else 0.0

    @property
    def fit_weight(self) -> float:
        return self.options.velocity_weight if self.options.fit == "pos+vel" else 0.0

    def library(self, result: KnotResult, fits: _Fits) -> Library:
        """The library of these demonstrations on the knots of ``result`` with their ``fits``."""
        demos, options, choices = _Examples.of(self.demos), self.options, dict(self.choices)
        assert options.kernel_neighbors is not None
        fit = FitInfo(options.fit, self.fit_weight, options.criterion, self.knot_weight, self.tolerance,
                      options.max_interior_knots, options.kernel_neighbors, result.converged, result.max_error,
                      result.stopped_because, tuple(result.history))  # fmt: skip
        manifest = Manifest(
            degree=DEGREE,
            knots=result.knots,
            space=demos.space,
            goal_names=tuple(demos.goal_names),
            goal_units=tuple(demos.goal_units),
            position_names=tuple(demos.position_names),
            position_units=tuple(demos.position_units),
            goal_height=demos.goal_height,
            frame=self.frame,
            fit=fit,
            timing=TimingInfo(options.timing, self.timing),
            default_method=DEFAULT_METHOD,
            sample_rate_hz=demos.sample_rate_hz,
            provenance=Provenance(None if self.source is None else Path(self.source).resolve(), len(demos)),
            max_miss=options.max_miss,
            choices=choices,
            flight=demos.flight,
        )
        manifest = _aimed(manifest, options, choices, demos, fits.coefficients)
        assert DEFAULT_METHOD in METHODS
        regressor = GoalRegressor(
            demos.goals.copy(), self.scales, fits.band, fits.rhs, fits.coefficients, tuple(demos.ids)
        )
        return Library(manifest, regressor, demos.durations.copy(), demos.release_times.copy(),
                       tuple(demos.sources), fits.fit_rms, fits.fit_max, fits.counts)  # fmt: skip


@dataclass(frozen=True)
class _Fits:
    """Every example's own fit on the common knots: normal equations (Gram lower bands), coefficients,
    residuals (``(n, ...)``)."""

    band: NDArray[np.float64]
    rhs: NDArray[np.float64]
    coefficients: NDArray[np.float64]
    fit_rms: NDArray[np.float64]
    fit_max: NDArray[np.float64]
    counts: NDArray[np.int64]

    @staticmethod
    def of(samples: SampleSet, knots: NDArray[np.float64], velocity_weight: float) -> _Fits:
        band, rhs = normal_bands(samples, knots, velocity_weight)
        coefficients = solve_examples_from_bands(band, rhs)
        residual = np.linalg.norm(evaluate_samples(samples, knots, coefficients) - samples.position, axis=1)
        n = samples.n_examples
        counts = np.bincount(samples.example, minlength=n)
        fit_rms = np.sqrt(np.bincount(samples.example, residual**2, n) / counts)
        fit_max = np.zeros(n)
        np.maximum.at(fit_max, samples.example, residual)
        return _Fits(band, rhs, coefficients, fit_rms, fit_max, counts.astype(np.int64))

    def without(self, example: int) -> _Fits:
        """The same fits without ``example`` (every example's fit is its own)."""
        return _Fits(*(np.delete(a, example, axis=0) for a in dataclasses.astuple(self)))


def _finish_fold(start: FoldStart, samples: SampleSet) -> KnotResult:
    """One task: the knot search of a fold that left the shared one (:func:`finish_fold`)."""
    return finish_fold(samples, start)


FOLD_THREADS = 8
"""Threads at most on which :func:`fold_libraries` finishes the folds that leave the shared knot search (each
holds a copy of the search's state)."""


def fold_libraries(
    demos: Demonstrations,
    options: BuildOptions | None = None,
    source: Path | None = None,
    executor: Executor | None = None,
) -> Iterator[tuple[int, Library]]:
    """``(i, Library.build(demos without example i, options))`` for every example ``i``, in the order the
    folds finish: the leave-one-out libraries, the same as building each from scratch, without doing so.

    What does not depend on the held-out example is done once: the samples in the library frame, the
    greedy knot search as far as the fold's knots agree with the others' (:func:`extract_common_knots_folds`)
    and, for the folds that end on the same knots, every example's fit (a fold's are the others' without
    its own). The timing, the kernel radii and the options a build resolves are the fold's own.

    ``executor``: the folds that leave the shared search finish there, one task each (the samples sent
    once), their shared steps done again in the task; the same libraries. Without one they finish on
    threads of this process beside the shared search, as many as its compiled work may use
    (:func:`pipeline.core.jit.thread_budget`, else its cores; at most :data:`FOLD_THREADS`)."""
    from pipeline.io.processes import usable_cores  # not at import: a one-goal synthesis does not need it

    plan = _Plan.of(demos, options, source)
    samples = library_samples(demos, plan.frame)
    n = len(demos)
    shared: dict[bytes, _Fits] = {}
    folds: Iterable[tuple[int, KnotResult | FoldStart, bool]] = extract_common_knots_folds(
        samples, plan.tolerance, plan.knot_weight, plan.options.max_interior_knots, defer=executor is not None,
        threads=1 if executor is not None else min(thread_budget() or usable_cores(), FOLD_THREADS),
    )  # fmt: skip
    starts: list[FoldStart] = []

    def finished() -> Iterator[tuple[int, KnotResult, bool]]:
        for i, result, on_path in folds:
            if isinstance(result, FoldStart):
                starts.append(result)
            else:
                yield i, result, on_path
        if starts and executor is not None:
            from pipeline.io.executor import TaskFailure

            for k, result in executor.run(_finish_fold, starts, samples, seconds_per_job=0.1):
                if isinstance(result, TaskFailure):
                    raise BuildError(f"leave-one-out fold {starts[k].example}: {result.reason}")
                yield starts[k].example, result, False

    rates = example_rates(demos)
    for i, result, on_path in finished():
        others = demos.subset([k for k in range(n) if k != i])
        fold = _Plan.of(others, options, source)
        fold = replace(fold, demos=_Examples.of(others, np.delete(rates, i)))
        if on_path:
            key = result.knots.tobytes()
            if key not in shared:
                if len(shared) >= 4:
                    shared.pop(next(iter(shared)))
                shared[key] = _Fits.of(samples, result.knots, fold.fit_weight)
            fits = shared[key].without(i)
        else:
            fits = _Fits.of(samples.without(i), result.knots, fold.fit_weight)
        yield i, fold.library(result, fits)


def hand_release_states(
    manifest: Manifest,
    goals: NDArray[np.float64],
    coeffs: NDArray[np.float64],
    durations: NDArray[np.float64],
    release: NDArray[np.float64],
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Hand position and velocity ``(g, 3)`` in world at the release of movements with spline
    coefficients ``coeffs (g, N, D)`` (library frame), durations and release times ``(g,)`` s."""
    s = np.clip(release / durations, 0.0, 1.0)
    first, b0, b1 = rows_at(s, manifest.knots)  # the degree + 1 non-zero basis values and derivatives
    goal = np.arange(len(s))
    p = evaluate_rows(first, b0, coeffs, goal)
    v = evaluate_rows(first, b1, coeffs, goal) / durations[:, None]
    wp, wv = manifest.frame.to_world(p, v, manifest.frame.yaw(goals))
    assert wv is not None
    return manifest.space.hand(wp, wv)


def ball_speed_ratio(
    manifest: Manifest,
    goals: NDArray[np.float64],
    coeffs: NDArray[np.float64],
    durations: NDArray[np.float64],
    release: NDArray[np.float64],
) -> float:
    """The ball's speed at release over the hand's: the median over the examples of the factor that
    flies each example's hand release state (its own spline) to its goal; 1 where that cannot be said
    (no throws, or fewer than 2 examples whose factor is defined)."""
    gx, gy = manifest.frame.goal_xy
    if manifest.goal_height is None or not np.all(np.isfinite(release)) or goals.shape[1] <= max(gx, gy):
        return 1.0
    p, v = hand_release_states(manifest, goals, coeffs, durations, release)
    a = manifest.flight.model.speed_scale_to_reach(p, v, goals[:, [gx, gy]], manifest.goal_height)
    a = a[np.isfinite(a) & (a > 0)]
    return float(np.median(a)) if a.size >= 2 else 1.0


def library_samples(demos: Demonstrations, frame: TrajectoryFrame) -> SampleSet:
    """The demonstrations' samples, time-normalized and turned into the library frame (one example at a
    time, straight into the stacked arrays)."""
    yaw = frame.yaw(demos.goals)
    vels = demos.velocities if demos.velocities is not None else [None] * len(demos)
    local = (frame.to_local(p, v, a) for p, v, a in zip(demos.positions, vels, yaw, strict=True))
    if demos.velocities is None:
        return SampleSet.from_examples(demos.times, demos.durations, (p for p, _ in local))
    # one pass: from_examples takes a position and a velocity in turn, so the tee holds one example
    first, second = itertools.tee(local)
    return SampleSet.from_examples(
        demos.times, demos.durations, (p for p, _ in first), (cast(NDArray[np.float64], v) for _, v in second)
    )


def _frame(demos: Demonstrations, options: BuildOptions, where: str) -> TrajectoryFrame:
    kind = options.frame
    robot = demos.space.robot
    if kind == "auto":
        known = (options.pivot or demos.base_xy) is not None if robot is None else _joint_axis(demos, where) != 0
        kind = FrameChoice.GOAL_FACING if known else FrameChoice.WORLD
    if kind == "world":
        return TrajectoryFrame("world")
    joint_axis_z = 0.0
    pivot = options.pivot or demos.base_xy
    if robot is not None:
        joint_axis_z = _joint_axis(demos, where)
        if joint_axis_z == 0:
            raise BuildError(
                f"{where}: the arm's first joint is not a vertical axis through its base; use --frame world"
            )
        pivot = (robot.base[0], robot.base[1])
    if pivot is None:
        raise BuildError(
            f"{where}: no thrower base is known for the goal_facing frame; give --pivot X,Y or use --frame world"
        )
    names = demos.goal_names
    gx, gy = (names.index("basket_x"), names.index("basket_y")) if {"basket_x", "basket_y"} <= set(names) else (0, 1)
    return TrajectoryFrame("goal_facing", (float(pivot[0]), float(pivot[1])), (gx, gy), joint_axis_z)


def _joint_axis(demos: Demonstrations, where: str) -> float:
    """+1/-1 if the arm's first joint turns it about the vertical through its base, else 0."""
    return demos.space.arm().vertical_first_joint() if demos.space.is_joint else 0.0
