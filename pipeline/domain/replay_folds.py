"""Leave-one-out folds as :class:`~pipeline.io.evaluation_mcap.Fold` values for ``evaluation.mcap``: each
held-out throw as recorded (hand, release, the ball as tracked where segmentation kept it, the arm in
joint space) beside the throw synthesized for its goal from the other examples."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pyarrow as pa
from numpy.typing import NDArray

from pipeline.domain.demonstrations import Demonstrations
from pipeline.domain.evaluation import LooRow
from pipeline.domain.library import Library
from pipeline.domain.throw_file import arm_track, goal_height, throw_file
from pipeline.io.evaluation_mcap import FOLD_GAP_S, Fold, RecordedThrow

__all__ = ["folds_of"]


def _tracked(flights: pa.Table | None) -> dict[str, tuple[NDArray[np.float64], NDArray[np.float64]]]:
    """``seg_flights.parquet`` by example: times after the release and positions."""
    if flights is None or flights.num_rows == 0:
        return {}
    ids = np.asarray(flights.column("example_id").to_pylist(), dtype=object)
    t = flights.column("t_s").to_numpy()
    xyz = np.column_stack([flights.column(c).to_numpy() for c in ("x_m", "y_m", "z_m")])
    return {str(e): (t[ids == e], xyz[ids == e]) for e in dict.fromkeys(ids.tolist())}


def _num(v: float) -> float | None:
    return float(v) if math.isfinite(v) else None


def _recorded(lib: Library, demos: Demonstrations | None, i: int, ball: Any) -> RecordedThrow:
    space = lib.manifest.space
    if demos is not None:
        t, p = demos.times[i], demos.positions[i]
    else:
        t, p, _ = lib.example_fit(i)
    hand = space.hand_positions(p)
    rt = float(lib.release_times[i])
    release = np.array([np.interp(rt, t, hand[:, d]) for d in range(3)]) if math.isfinite(rt) else None
    arm = None
    if space.is_joint:
        qd = np.gradient(p, t, axis=0)
        arm = arm_track(space.arm(), p, qd, np.gradient(qd, t, axis=0))
    bt, bp = ball if ball is not None else (None, None)
    return RecordedThrow(t, hand, rt if release is not None else None, release, bt, bp, arm)


def folds_of(
    set_name: str, lib: Library, demos: Demonstrations | None, rows: list[LooRow], flights: pa.Table | None,
    start_ns: int = 0,
) -> list[Fold]:  # fmt: skip
    """The folds of ``rows`` (one method's, movements kept), one after the other from ``start_ns``."""
    tracked = _tracked(flights)
    height = goal_height(lib)
    gx, gy = lib.frame.goal_xy
    out: list[Fold] = []
    t0 = start_ns
    for r in rows:
        i = lib.ids.index(r.example_id)
        rec = _recorded(lib, demos, i, tracked.get(r.example_id))
        goal = np.array([lib.goals[i, gx], lib.goals[i, gy], height])
        mv = r.movement
        landing = mv.predicted_landing() if mv is not None else None
        row = {"set": set_name, "example_id": r.example_id, "method": r.method, "goal": [float(g) for g in r.goal],
               "landing_error_m": _num(r.landing_error_m), "hand_rms_m": _num(r.hand_rms_m),
               "duration_error_s": _num(r.duration_error_s), "release_error_s": _num(r.release_error_s),
               "refused": r.refused}  # fmt: skip
        synthesized = throw_file(mv, set_name, t0, radius=False) if mv is not None else None
        fold = Fold(r.example_id, goal, t0, rec, synthesized, landing, float(r.landing_error_m), row)
        out.append(fold)
        t0 = fold.end_ns + round(FOLD_GAP_S * 1e9)
    return out
