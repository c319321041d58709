"""Evaluation without a simulator: leave-one-out cross-validation and the coverage of the goal area.

Leave-one-out: for each example, a library is built from all the others (``refit``: common knots,
fits, kernel radii and timing all without it; ``shared``: the library's own knots and fits with the
example's rows dropped, when only a library is at hand), a movement is synthesized at the example's
goal with every method, and it is compared with the example: the trajectory difference over
normalized time, the duration and release-time errors and, for a throw, where the synthesized ball
lands relative to the example's goal (its own release state flown ballistically). These are the
numbers to trust on recorded data, where no simulator can score a new goal.

Coverage: over a grid of the goal area, whether a goal is inside the convex hull of the examples'
goals (interpolated), outside it but within some example's kernel support (extrapolated), or refused
(outside every support, or, for the ``linear`` method, supported by examples that do not span the
goal space, or with a predicted duration far outside the examples'), and how many examples carry weight there.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from pipeline.core.regression import METHODS
from pipeline.domain.demonstrations import Demonstrations
from pipeline.domain.library import BuildOptions, Library, fold_libraries
from pipeline.domain.synthesis import SynthesizedMovement, synthesize, synthesize_many
from pipeline.errors import PipelineError
from pipeline.io.executor import Executor
from pipeline.progress import Progress, as_progress

__all__ = ["Coverage", "LooRow", "coverage", "leave_one_out", "loo_summary"]


@dataclass(frozen=True)
class LooRow:
    """One held-out example under one method. Errors are NaN where they do not apply; ``refused``
    holds the reason when the method could not synthesize at that goal."""

    example_id: str
    method: str
    goal: tuple[float, ...]
    trajectory_rms: float
    """RMS over the example's samples at equal normalized time, in the trajectory's units (m or rad)."""
    hand_rms_m: float
    """The same for the hand in world (m): equals trajectory_rms in Cartesian space, FK in joint space."""
    duration_error_s: float
    release_error_s: float
    landing_error_m: float
    refused: str = ""
    movement: SynthesizedMovement | None = field(default=None, compare=False, repr=False)
    """The movement synthesized for the held-out goal, where ``leave_one_out(keep=...)`` kept it."""


def _example_world(lib: Library, demos: Demonstrations | None, i: int) -> tuple[NDArray[np.float64], ...]:
    """Sample times and positions in world of example ``i``: the recording, or the library's own fit."""
    if demos is not None:
        return demos.times[i], demos.positions[i]
    t, p, _ = lib.example_fit(i)
    return t, p


def leave_one_out(
    library: Library,
    demos: Demonstrations | None = None,
    options: BuildOptions | None = None,
    methods: tuple[str, ...] = METHODS,
    progress: bool | Progress = False,
    keep: str | None = None,
    executor: Executor | None = None,
) -> list[LooRow]:
    """Leave-one-out rows for every example and method. With ``demos`` (the library's examples, in its
    order) each fold is rebuilt from the others with ``options`` (default: the library's own).
    ``progress``: True shows a bar (on stderr), or a ``progress(iterable, desc, total)`` wrapper.
    ``keep``: a method whose synthesized movements the rows keep (:attr:`LooRow.movement`), for replay.
    ``executor`` (:mod:`pipeline.io.executor`): where the folds that leave the shared knot search finish,
    one task each (:func:`pipeline.domain.library.fold_libraries`); the same rows."""
    if demos is not None and tuple(demos.ids) != tuple(library.ids):
        raise PipelineError("leave-one-out: the demonstrations are not the library's examples")
    opts = options or BuildOptions.of(library.manifest)
    n = len(library.ids)
    if demos is not None:
        folds: Iterator[tuple[int, Library]] = fold_libraries(demos, opts, executor=executor)
    else:
        folds = ((i, library.without(i)) for i in range(n))
    by_fold: dict[int, list[LooRow]] = {}
    for i, fold in as_progress(progress)(folds, "leave-one-out", n):
        by_fold[i] = _fold_rows(library, demos, fold, i, methods, keep)
    return [row for i in sorted(by_fold) for row in by_fold[i]]


def _fold_rows(
    library: Library, demos: Demonstrations | None, fold: Library, i: int, methods: tuple[str, ...], keep: str | None
) -> list[LooRow]:
    """The rows of fold ``i``: each method's movement from ``fold`` at example ``i``'s goal against it."""
    space = library.manifest.space
    gx, gy = library.frame.goal_xy
    goal = library.goals[i]
    t, p_ex = _example_world(library, demos, i)
    s = t / float(library.durations[i])
    hand_ex = space.hand_positions(p_ex)
    rows: list[LooRow] = []
    for method in methods:
        try:
            mv = synthesize(fold, goal[None], method, max_miss=np.inf, allow_over_limits=True)[0]  # measured
        except PipelineError as exc:
            nan = np.nan
            rows.append(LooRow(library.ids[i], method, tuple(goal), nan, nan, nan, nan, nan, str(exc)))
            continue
        p_syn, _ = mv.state(s * mv.duration)
        traj = float(np.sqrt(np.mean(np.sum((p_syn - p_ex) ** 2, axis=1))))
        hand = float(np.sqrt(np.mean(np.sum((space.hand_positions(p_syn) - hand_ex) ** 2, axis=1))))
        rel_err = land = np.nan
        if mv.release_time is not None and np.isfinite(library.release_times[i]):
            rel_err = mv.release_time - float(library.release_times[i])
            landed = mv.predicted_landing()
            if landed is not None:
                d = float(np.linalg.norm(landed - goal[[gx, gy]]))
                land = d if np.isfinite(d) else np.inf
        rows.append(
            LooRow(
                library.ids[i],
                method,
                tuple(goal),
                traj,
                hand,
                mv.duration - float(library.durations[i]),
                rel_err,
                land,
                movement=mv if method == keep else None,
            )
        )
    return rows


def loo_summary(rows: list[LooRow]) -> list[dict[str, Any]]:
    """Per method: examples, refused, mean/median/max landing error (m), mean trajectory RMS (the library's
    units: m, or rad for joints), mean hand path RMS (m) and mean absolute duration error (s). SI units,
    named in the keys, as in :class:`LooRow`."""
    out = []
    for method in dict.fromkeys(r.method for r in rows):
        rs = [r for r in rows if r.method == method]
        ok = [r for r in rs if not r.refused]
        land = np.array([r.landing_error_m for r in ok], dtype=np.float64)
        land = land[np.isfinite(land)]
        traj = np.array([r.trajectory_rms for r in ok])
        hand = np.array([r.hand_rms_m for r in ok])
        dur = np.abs([r.duration_error_s for r in ok])
        out.append(
            {
                "method": method,
                "examples": len(rs),
                "refused": len(rs) - len(ok),
                "landing_mean_m": float(np.mean(land)) if land.size else np.nan,
                "landing_median_m": float(np.median(land)) if land.size else np.nan,
                "landing_max_m": float(np.max(land)) if land.size else np.nan,
                "trajectory_rms_mean": float(np.mean(traj)) if traj.size else np.nan,
                "hand_rms_mean_m": float(np.mean(hand)) if hand.size else np.nan,
                "duration_error_mean_s": float(np.mean(dur)) if dur.size else np.nan,
            }
        )
    return out


@dataclass(frozen=True)
class Coverage:
    """Attributes:
    x, y: ``(nx,)``, ``(ny,)`` grid lines, m. support: ``(ny, nx)`` examples with non-zero kernel weight.
    status: ``(ny, nx)`` 0 interpolated (inside the goals' convex hull), 1 extrapolated, 2 refused,
    3 beyond the arm's joint limits (joint-space libraries; refused unless allowed).
    """

    x: NDArray[np.float64]
    y: NDArray[np.float64]
    support: NDArray[np.int64]
    status: NDArray[np.int64]

    def fractions(self) -> dict[str, float]:
        n = self.status.size
        return {
            k: float(np.sum(self.status == v)) / n
            for k, v in (("interpolated", 0), ("extrapolated", 1), ("refused", 2), ("over_limits", 3))
        }


def coverage(library: Library, margin: float = 0.25, resolution: int = 80, method: str | None = None) -> Coverage:
    """Coverage of the goals' bounding box grown by ``margin`` of its size on each side (2-D goals),
    for ``method`` (default: the library's)."""
    from scipy.spatial import Delaunay

    if not (isinstance(margin, int | float) and np.isfinite(margin) and 0 <= margin <= 10):
        raise PipelineError(f"coverage: margin must be a fraction of the goals' extent in [0, 10], got {margin}")
    if not (isinstance(resolution, int) and 2 <= resolution <= 2000):
        raise PipelineError(f"coverage: resolution must be a whole number of grid lines in [2, 2000], got {resolution}")

    gx, gy = library.frame.goal_xy
    goals = library.goals
    if goals.shape[1] != 2:
        raise PipelineError(f"coverage maps need 2-D goals, this library's have {goals.shape[1]}")
    lo, hi = goals.min(axis=0), goals.max(axis=0)
    span = np.maximum(hi - lo, 1e-3)
    x = np.linspace(lo[gx] - margin * span[gx], hi[gx] + margin * span[gx], resolution)
    y = np.linspace(
        lo[gy] - margin * span[gy], hi[gy] + margin * span[gy], max(2, int(resolution * span[gy] / span[gx]))
    )
    xx, yy = np.meshgrid(x, y)
    q = np.zeros((xx.size, 2))
    q[:, gx], q[:, gy] = xx.ravel(), yy.ravel()
    reg = library.regressor
    dist = np.linalg.norm(q[:, None, :] - reg.goals[None, :, :], axis=2)
    support = np.sum(dist < reg.scales[None, :], axis=1)
    batch = synthesize_many(library, q, method, allow_over_limits=True)  # every other rule synthesize refuses by
    refused = ~batch.ok
    over = np.array([bool(o) for o in batch.over_limits] or [False] * len(q))
    try:
        inside = Delaunay(reg.goals).find_simplex(q) >= 0
    except Exception:  # collinear goals: no 2-D hull
        inside = np.zeros(len(q), dtype=bool)
    status = np.where(refused, 2, np.where(over, 3, np.where(inside, 0, 1)))
    return Coverage(x, y, support.reshape(xx.shape), status.reshape(xx.shape))
