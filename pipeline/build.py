"""``pipeline build``: a common-knot movement library from a demonstrations set (paper §III-A, §III-C).

The library holds the common knots, each example's normal equations and own spline, the kernel
radii and the timing function: all that synthesis needs, in the folder layout of
``schemas/library.json``.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from pipeline.core.bspline import DEGREE, evaluate, n_basis, retime
from pipeline.core.fit import SampleSet, evaluate_samples, normal_equations, solve_examples
from pipeline.core.frames import TrajectoryFrame
from pipeline.core.knots import KnotResult, extract_common_knots
from pipeline.core.regression import METHODS, GoalRegressor, kernel_scales
from pipeline.core.timing import TimingFunction, fit_timing
from pipeline.demonstrations import Demonstrations
from pipeline.errors import PipelineError
from pipeline.io.tables import DatasetError, make_table, read_dataset, write_dataset
from pipeline.schema import validate_manifest

SCHEMA = "library"
FORMAT = "throwlib-library"
FORMAT_VERSION = 1

FITS = ("pos", "pos+vel")
DEFAULT_VELOCITY_WEIGHT = 0.01
"""Weight of velocity rows (normalized time) against position rows in fits and the knot criterion."""
DEFAULT_TOLERANCE = {"pos": 1e-4, "pos+vel": 2e-4}
"""Knot-extraction tolerance on the per-sample error, m (or rad)."""
DEFAULT_METHOD = "linear"


class BuildError(PipelineError, ValueError):
    """Demonstrations that cannot be made into a library, or options that do not fit them."""


@dataclass(frozen=True)
class BuildOptions:
    """Attributes:
    fit: rows of the fits and of eq. (6): ``pos`` (the paper's Table II) or ``pos+vel`` (Table I).
    frame: ``world``, ``goal_facing`` (see :mod:`pipeline.core.frames`) or ``auto``: goal_facing for
        Cartesian demonstrations with a known thrower base, else world.
    pivot: vertical axis of ``goal_facing`` (x, y), m; default: the demonstrations' base.
    tolerance: knot tolerance, m; default per fit in :data:`DEFAULT_TOLERANCE`.
    velocity_weight: weight of velocity rows for ``pos+vel``.
    max_interior_knots: cap on knot insertions.
    knot_criterion: ``pos`` or ``pos+vel`` error in knot extraction; default: same as ``fit``.
    kernel_neighbors: kernel radius from the k-th nearest example (1 = the paper's eq. 8).
    timing: ``spline`` (the paper's eqs. 10-11: a tensor-product B-spline of the goal) or ``local``
        (duration and release time by the same locally weighted model and weights as the
        trajectory; consistent with it where the examples' timings scatter, as recorded ones do).
    """

    fit: str = "pos+vel"
    frame: str = "auto"
    pivot: tuple[float, float] | None = None
    tolerance: float | None = None
    velocity_weight: float = DEFAULT_VELOCITY_WEIGHT
    max_interior_knots: int = 120
    knot_criterion: str | None = None
    kernel_neighbors: int = 1
    timing: str = "spline"

    @staticmethod
    def from_manifest(manifest: dict[str, Any]) -> BuildOptions:
        """The options a library was built with (to rebuild it from a subset of its examples)."""
        fit, frame = manifest["fit"], manifest["frame"]
        return BuildOptions(
            fit=fit["rows"],
            frame=frame["kind"],
            pivot=(float(frame["pivot"][0]), float(frame["pivot"][1])) if frame["kind"] == "goal_facing" else None,
            tolerance=fit["knot_tolerance"],
            velocity_weight=fit["velocity_weight"] or fit["knot_velocity_weight"] or DEFAULT_VELOCITY_WEIGHT,
            max_interior_knots=fit["max_interior_knots"],
            knot_criterion=fit["knot_criterion"],
            kernel_neighbors=fit.get("kernel_neighbors", 1),
            timing=manifest["timing"].get("mode", "spline"),
        )


@dataclass(frozen=True)
class Library:
    """A built library: the manifest and the arrays synthesis works on."""

    manifest: dict[str, Any]
    regressor: GoalRegressor
    timing: TimingFunction
    frame: TrajectoryFrame
    knots: NDArray[np.float64]
    durations: NDArray[np.float64]
    release_times: NDArray[np.float64]
    sources: tuple[str, ...]
    fit_rms: NDArray[np.float64]
    fit_max: NDArray[np.float64]
    n_samples: NDArray[np.int64]

    @property
    def ids(self) -> tuple[str, ...]:
        return self.regressor.ids

    @property
    def goals(self) -> NDArray[np.float64]:
        return self.regressor.goals

    def example_fit(self, index: int) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """Example ``index`` as the library holds it, its own spline fit on the common knots, sampled at the
        library's rate over its duration: times ``(n,)`` s, positions and velocities ``(n, D)`` in world."""
        T = float(self.durations[index])
        t = np.linspace(0.0, T, max(2, int(np.floor(T * float(self.manifest["sample_rate_hz"]))) + 1))
        k = retime(self.knots, T)
        c = self.regressor.coefficients[index]
        yaw = self.frame.yaw(self.goals[index : index + 1])[0]
        p, v = self.frame.to_world(evaluate(c, k, t), evaluate(c, k, t, nu=1), yaw)
        assert v is not None
        return t, p, v

    def without(self, index: int) -> Library:
        """This library without example ``index``, on the same common knots: kernel radii and the
        timing function are refitted on the others (the knots still saw the example)."""
        keep = np.arange(len(self.ids)) != index
        reg = self.regressor
        ids = tuple(i for k, i in enumerate(reg.ids) if keep[k])
        neighbors = int(self.manifest["fit"].get("kernel_neighbors", 1))
        goals = reg.goals[keep]
        cols = [self.durations[keep]] + ([self.release_times[keep]] if self.has_release else [])
        timing = fit_timing(goals, np.column_stack(cols), self.timing.names)
        mode = self.manifest["timing"].get("mode", "spline")
        manifest = {**self.manifest, "n_examples": len(ids), "timing": {**timing.to_dict(), "mode": mode}}
        return Library(
            manifest=manifest,
            regressor=GoalRegressor(
                goals, kernel_scales(goals, ids, neighbors), reg.gram[keep], reg.rhs[keep], reg.coefficients[keep], ids
            ),
            timing=timing,
            frame=self.frame,
            knots=self.knots,
            durations=self.durations[keep],
            release_times=self.release_times[keep],
            sources=tuple(s for k, s in enumerate(self.sources) if keep[k]),
            fit_rms=self.fit_rms[keep],
            fit_max=self.fit_max[keep],
            n_samples=self.n_samples[keep],
        )

    @property
    def has_release(self) -> bool:
        return "release_time_s" in self.timing.names

    def save(self, out: Path) -> Path:
        """Write the library folder atomically."""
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
                "goal": reg.goals.tolist(),
                "duration_s": self.durations.tolist(),
                "release_time_s": rel,
                "kernel_radius": reg.scales.tolist(),
                "fit_rms": self.fit_rms.tolist(),
                "fit_max": self.fit_max.tolist(),
                "n_samples": self.n_samples.tolist(),
            },
        )
        coefficients = make_table(
            SCHEMA, "coefficients", {"example_id": ids, "coefficients": reg.coefficients.reshape(n, -1).tolist()}
        )
        normal = make_table(
            SCHEMA,
            "normal_equations",
            {"example_id": ids, "gram": reg.gram.reshape(n, -1).tolist(), "rhs": reg.rhs.reshape(n, -1).tolist()},
        )
        validate_manifest(self.manifest, Path(out) / "manifest.json")
        return write_dataset(
            out,
            SCHEMA,
            {"examples": examples, "coefficients": coefficients, "normal_equations": normal},
            {"manifest.json": json.dumps(self.manifest, indent=2)},
        )

    @staticmethod
    def load(path: Path) -> Library:
        """Read and validate a library folder."""
        path = Path(path)
        mfile = path / "manifest.json"
        if not mfile.is_file():
            raise DatasetError(f"{mfile}: missing; {path} is not a library folder")
        try:
            manifest = json.loads(mfile.read_text())
        except json.JSONDecodeError as exc:
            raise DatasetError(f"{mfile}: not valid JSON ({exc})") from exc
        validate_manifest(manifest, mfile)
        if manifest["format"] != FORMAT or manifest["format_version"] != FORMAT_VERSION:
            raise DatasetError(
                f"{mfile}: format {manifest['format']} v{manifest['format_version']}, "
                f"this version reads {FORMAT} v{FORMAT_VERSION}"
            )
        tabs = read_dataset(path, SCHEMA)
        ex = tabs["examples"]
        ids = tuple(str(i) for i in ex.column("example_id").to_pylist())
        for name in ("coefficients", "normal_equations"):
            if tuple(str(i) for i in tabs[name].column("example_id").to_pylist()) != ids:
                raise DatasetError(f"{path}: {name}.parquet lists other examples than examples.parquet")
        nb = int(manifest["n_basis"])
        dim = len(manifest["position_names"])
        n = len(ids)
        knots = np.asarray(manifest["knots"], dtype=np.float64)
        if nb != n_basis(knots, int(manifest["degree"])):
            raise DatasetError(
                f"{mfile}: n_basis {nb} does not match {len(knots)} knots of degree {manifest['degree']}"
            )

        def arr(table: str, col: str, shape: tuple[int, ...]) -> NDArray[np.float64]:
            flat = tabs[table].column(col).combine_chunks().flatten().to_numpy(zero_copy_only=False)
            if flat.size != int(np.prod(shape)):
                raise DatasetError(f"{path / (table + '.parquet')}: '{col}' does not hold {shape} values")
            return np.asarray(flat, dtype=np.float64).reshape(shape)

        goals = arr("examples", "goal", (n, len(manifest["goal_names"])))
        reg = GoalRegressor(
            goals=goals,
            scales=ex.column("kernel_radius").to_numpy().astype(np.float64),
            gram=arr("normal_equations", "gram", (n, nb, nb)),
            rhs=arr("normal_equations", "rhs", (n, nb, dim)),
            coefficients=arr("coefficients", "coefficients", (n, nb, dim)),
            ids=ids,
        )
        return Library(
            manifest=manifest,
            regressor=reg,
            timing=TimingFunction.from_dict(manifest["timing"]),
            frame=TrajectoryFrame.from_dict(manifest["frame"]),
            knots=knots,
            durations=ex.column("duration_s").to_numpy().astype(np.float64),
            release_times=ex.column("release_time_s").to_numpy(zero_copy_only=False).astype(np.float64),
            sources=tuple(str(s) for s in ex.column("source").to_pylist()),
            fit_rms=ex.column("fit_rms").to_numpy().astype(np.float64),
            fit_max=ex.column("fit_max").to_numpy().astype(np.float64),
            n_samples=ex.column("n_samples").to_numpy().astype(np.int64),
        )


def build_library(demos: Demonstrations, options: BuildOptions = BuildOptions(), source: str = "") -> Library:
    """Common knots, per-example normal equations and the timing function for ``demos``."""
    if options.timing not in ("spline", "local"):
        raise BuildError(f"unknown timing '{options.timing}'; choose spline or local")
    if options.fit not in FITS:
        raise BuildError(f"unknown fit '{options.fit}'; choose one of {', '.join(FITS)}")
    criterion = options.knot_criterion or options.fit
    if criterion not in FITS:
        raise BuildError(f"unknown knot criterion '{criterion}'; choose one of {', '.join(FITS)}")
    uses_vel = "pos+vel" in (options.fit, criterion)
    if uses_vel and demos.velocities is None:
        raise BuildError(f"{source or 'demonstrations'}: no velocities in the samples; use --fit pos")
    if len(demos) < 2:
        raise BuildError(f"{source or 'demonstrations'}: a library needs at least 2 examples, got {len(demos)}")
    scales = kernel_scales(demos.goals, demos.ids, options.kernel_neighbors)
    frame = _frame(demos, options, source)
    samples = library_samples(demos, frame)
    vw_knots = options.velocity_weight if criterion == "pos+vel" else 0.0
    tolerance = options.tolerance if options.tolerance is not None else DEFAULT_TOLERANCE[criterion]
    vw_fit = options.velocity_weight if options.fit == "pos+vel" else 0.0
    result: KnotResult = extract_common_knots(samples, tolerance, vw_knots, options.max_interior_knots)
    gram, rhs = normal_equations(samples, result.knots, vw_fit)
    coefficients = solve_examples(gram, rhs)
    residual = np.linalg.norm(evaluate_samples(samples, result.knots, coefficients) - samples.position, axis=1)
    counts = np.bincount(samples.example, minlength=len(demos))
    fit_rms = np.sqrt(np.bincount(samples.example, residual**2, len(demos)) / counts)
    fit_max = np.zeros(len(demos))
    np.maximum.at(fit_max, samples.example, residual)

    has_release = bool(np.all(np.isfinite(demos.release_times)))
    values = np.column_stack([demos.durations, demos.release_times]) if has_release else demos.durations[:, None]
    names = ("duration_s", "release_time_s") if has_release else ("duration_s",)
    timing = fit_timing(demos.goals, values, names)
    rates = [1.0 / np.median(np.diff(t)) for t in demos.times]
    manifest: dict[str, Any] = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "degree": DEGREE,
        "knots": result.knots.tolist(),
        "n_basis": n_basis(result.knots),
        "space": demos.space,
        "goal_names": demos.goal_names,
        "goal_units": demos.goal_units,
        "position_names": demos.position_names,
        "position_units": demos.position_units,
        "goal_height_m": demos.goal_height,
        "frame": frame.to_dict(),
        "fit": {
            "rows": options.fit,
            "velocity_weight": vw_fit,
            "knot_criterion": criterion,
            "knot_velocity_weight": vw_knots,
            "knot_tolerance": tolerance,
            "max_interior_knots": options.max_interior_knots,
            "kernel_neighbors": options.kernel_neighbors,
            "converged": result.converged,
            "max_error": result.max_error,
            "stopped_because": result.stopped_because,
            "error_history": result.history,
        },
        "timing": {**timing.to_dict(), "mode": options.timing},
        "default_method": DEFAULT_METHOD,
        "sample_rate_hz": float(np.median(rates)),
        "source": source,
        "n_examples": len(demos),
        "robot": _robot(demos),
    }
    assert DEFAULT_METHOD in METHODS
    regressor = GoalRegressor(demos.goals.copy(), scales, gram, rhs, coefficients, tuple(demos.ids))
    return Library(
        manifest=manifest,
        regressor=regressor,
        timing=timing,
        frame=frame,
        knots=result.knots,
        durations=demos.durations.copy(),
        release_times=demos.release_times.copy(),
        sources=tuple(demos.sources),
        fit_rms=fit_rms,
        fit_max=fit_max,
        n_samples=counts.astype(np.int64),
    )


def _robot(demos: Demonstrations) -> dict[str, Any] | None:
    """The arm of joint-space demonstrations, with its URDF text so that the library stands alone."""
    if demos.robot is None:
        return None
    robot = dict(demos.robot)
    if "urdf_text" not in robot:
        try:
            robot["urdf_text"] = Path(robot["urdf"]).read_text()
        except OSError as exc:
            raise BuildError(f"{robot['urdf']}: cannot read the robot's URDF ({exc.strerror})") from exc
    return robot


def library_samples(demos: Demonstrations, frame: TrajectoryFrame) -> SampleSet:
    """The demonstrations' samples, time-normalized and turned into the library frame."""
    yaw = frame.yaw(demos.goals)
    local_p, local_v = [], []
    for i in range(len(demos)):
        vel = demos.velocities[i] if demos.velocities is not None else None
        p, v = frame.to_local(demos.positions[i], vel, yaw[i])
        local_p.append(p)
        if v is not None:
            local_v.append(v)
    return SampleSet.from_examples(demos.times, demos.durations, local_p, local_v if local_v else None)


def _frame(demos: Demonstrations, options: BuildOptions, source: str) -> TrajectoryFrame:
    where = source or "demonstrations"
    if options.frame == "auto":
        if demos.space == "cartesian":
            known = (options.pivot or demos.base_xy) is not None
        else:
            known = demos.robot is not None and _vertical_first_joint(demos, where, strict=False) != 0.0
        options = BuildOptions(**{**options.__dict__, "frame": "goal_facing" if known else "world"})
    if options.frame == "world":
        return TrajectoryFrame("world")
    if options.frame != "goal_facing":
        raise BuildError(f"unknown frame '{options.frame}'; choose world or goal_facing")
    joint_axis_z = 0.0
    pivot = options.pivot or demos.base_xy
    if demos.space != "cartesian":
        joint_axis_z = _vertical_first_joint(demos, where)
        base = demos.robot["base"] if demos.robot is not None else None
        pivot = (float(base[0]), float(base[1])) if base is not None else pivot
    if pivot is None:
        raise BuildError(
            f"{where}: no thrower base is known for the goal_facing frame; give --pivot X,Y or use --frame world"
        )
    try:
        gx, gy = demos.goal_names.index("basket_x"), demos.goal_names.index("basket_y")
    except ValueError:
        gx, gy = 0, 1
    return TrajectoryFrame("goal_facing", (float(pivot[0]), float(pivot[1])), (gx, gy), joint_axis_z)


def _vertical_first_joint(demos: Demonstrations, where: str, strict: bool = True) -> float:
    """+1/-1 if the arm's first joint turns it about the vertical through its base (0, or an error if
    ``strict``, otherwise)."""
    from pipeline.core.kinematics import Arm

    if demos.robot is None:
        if not strict:
            return 0.0
        raise BuildError(
            f"{where}: joint-space goal_facing needs the arm (retargeted demonstrations); use --frame world"
        )
    r = demos.robot
    arm = Arm.load(Path(r["urdf"]), r["ee_frame"], r["base"], r["yaw"], inverted=r["inverted"])
    axis, point = arm.first_joint_axis()
    if abs(abs(axis[2]) - 1.0) > 1e-9 or np.hypot(*(point[:2] - np.asarray(r["base"])[:2])) > 1e-9:
        if not strict:
            return 0.0
        raise BuildError(f"{where}: the arm's first joint is not a vertical axis through its base; use --frame world")
    return float(np.sign(axis[2]))


def run(demos_path: Path, out: Path, options: BuildOptions) -> Library:
    demos = Demonstrations.read(demos_path)
    library = build_library(demos, options, source=str(demos_path))
    library.save(out)
    return library
