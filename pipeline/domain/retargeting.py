"""Retargeting: Cartesian demonstrations -> joint-space demonstrations of a 7-DoF arm (Pinocchio IK).

Every sample of every demonstration is solved by damped least-squares IK, warm-started along the
trajectory. Examples whose IK misses by more than a tolerance are rejected with the reason. By
default each example is then indexed by the goal the robot's own movement achieves: forward
kinematics and Jacobian at the release give the ball's release state, and its ballistic flight the
landing point (the recorded goal is kept in the report).
"""

from __future__ import annotations

import itertools
from collections.abc import Iterable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
from numpy.typing import NDArray

from pipeline.core.ballistics import FlightModel
from pipeline.core.fit import state_at
from pipeline.core.kinematics import (
    DEFAULT_EE,
    DEFAULT_LIMITS,
    DEFAULT_MOUNT_YAW,
    DEFAULT_URDF,
    SHOULDER_HEIGHT_ABOVE_BASE,
    Arm,
    IkOptions,
    ik_path,
    joint_velocities,
    limit_use,
)
from pipeline.domain.demonstrations import Demonstrations
from pipeline.domain.space import MovementSpace, RobotSpec
from pipeline.errors import PipelineError
from pipeline.io.executor import Executor, TaskFailure
from pipeline.io.tables import make_table
from pipeline.progress import Progress

__all__ = ["RetargetError", "RetargetOptions", "RetargetReport", "make_robot", "retarget"]


class RetargetError(PipelineError, ValueError):
    """Demonstrations or a robot that cannot be retargeted."""


@dataclass(frozen=True)
class RetargetOptions:
    """Attributes:
    urdf, ee_frame: the robot model and its hand frame.
    base: base position in world (m); default: hung upside down above the demonstrator's shoulder.
    yaw: base yaw (rad). inverted: the base hangs upside down (its z axis pointing down).
    shoulder_height: height of the demonstrator's shoulder (m), with the demonstrations' base x, y.
    anchor, scale: human demonstrations are mapped as ``shoulder + scale (p - anchor)``; no mapping
        when ``anchor`` is None.
    max_residual: examples whose IK misses a sample by more than this (m) are rejected.
    index_by_achieved: index each example by the goal its joint movement achieves.
    rest_heading: goal heading (rad, about z from the base) the arm's rest posture is meant for; for
        other goals the IK pulls towards the rest posture turned by the first joint. Default: the
        mount yaw - 90 deg (the default arm hangs turned so that it throws along world +x).
    acceleration_limits: per joint, rad/s^2 (URDF carries none); exceedances are then reported too.
    limits: a joint limits file (see below).
    """

    urdf: Path = DEFAULT_URDF
    ee_frame: str = DEFAULT_EE
    base: tuple[float, float, float] | None = None
    yaw: float = DEFAULT_MOUNT_YAW
    inverted: bool = True
    shoulder_height: float = 1.2
    anchor: tuple[float, float, float] | None = None
    scale: float = 1.0
    max_residual: float = 1e-3
    index_by_achieved: bool = True
    rest_heading: float | None = None
    acceleration_limits: tuple[float, ...] | None = None
    limits: Path | None = None
    """ros2_control ``joint_limits.yaml`` (velocity, acceleration, jerk); default: the shipped arm's own
    (``pipeline/robots/arm7_limits.yaml``) for the shipped URDF, none for another."""


@dataclass
class RetargetReport:
    """Per retargeted example: ``example_id``, ``max_residual_m``, ``recorded_goal``, ``achieved_goal``,
    ``limits`` (:class:`LimitUse`); per-sample ``residuals`` and ``times``; ``rejected`` (id, reason)."""

    rows: list[dict[str, Any]] = field(default_factory=list)
    rejected: list[tuple[str, str]] = field(default_factory=list)
    robot: RobotSpec | None = None
    rest_heading: float = 0.0

    def markdown(self, arm: Arm, options: RetargetOptions) -> str:
        spec = self.robot
        acc = (
            str(list(spec.acceleration_limits)) + " rad/s^2"
            if spec is not None and spec.acceleration_limits is not None
            else "none given (a URDF carries none; see --limits or --accel-limits)"
        )
        speeds = spec.speed_limits() if spec is not None else arm.velocity_limit
        lines = [
            "# Retargeting report",
            "",
            f"- robot: `{Path(options.urdf).name}`, hand frame `{arm.ee_name}`, "
            f"base at {np.round(arm.base, 4).tolist()} m, "
            f"yaw {np.degrees(arm.yaw):.1f} deg, {'hung upside down' if arm.inverted else 'upright'}",
            "- mapping: "
            + (
                f"shoulder + {options.scale:g} x (p - {list(options.anchor)})"
                if options.anchor is not None
                else "none (the demonstrations are in the robot's workspace)"
            ),
            f"- joint speed limits (rad/s): {np.round(speeds, 3).tolist()}; acceleration limits: {acc}",
            f"- examples retargeted: {len(self.rows)}; rejected: {len(self.rejected)}",
            f"- worst IK residual: {max((r['max_residual_m'] for r in self.rows), default=0):.2e} m",
            f"- examples exceeding a joint limit: {sum(bool(r['limits'].exceeded) for r in self.rows)}",
            "",
            "| example | worst residual (m) | recorded goal (m) | achieved goal (m) | joint speed / limit (worst) "
            "| peak acceleration (rad/s^2, worst joint) |",
            "|---|---|---|---|---|---|",
        ]
        for r in self.rows:
            lim = r["limits"]
            ratio = lim.peak_speed / lim.speed_limit
            ja = int(np.argmax(lim.peak_acceleration))
            lines.append(
                f"| {r['example_id']} | {r['max_residual_m']:.2e} | {np.round(r['recorded_goal'], 4).tolist()} | "
                f"{np.round(r['achieved_goal'], 4).tolist()} | {ratio.max():.2f} (joint {int(np.argmax(ratio)) + 1}) "
                f"| {lim.peak_acceleration[ja]:.1f} (joint {ja + 1}) |"
            )
        exceeded = [(r["example_id"], line) for r in self.rows for line in r["limits"].exceeded]
        if exceeded:
            lines += ["", "## Joint limits exceeded", ""] + [f"- {e}: {line}" for e, line in exceeded]
        if self.rejected:
            lines += ["", "## Rejected", ""] + [f"- {e}: {why}" for e, why in self.rejected]
        return "\n".join(lines) + "\n"

    def tables(self, options: RetargetOptions) -> dict[str, pa.Table]:
        """The tables of ``schemas/retargeting.json``."""
        assert self.robot is not None
        rest_heading = self.rest_heading
        meta = {
            "robot": {k: v for k, v in self.robot.to_dict().items() if k != "urdf_text"},
            "mapping": {"anchor": None if options.anchor is None else list(options.anchor), "scale": options.scale},
            "rest_heading_rad": rest_heading,
        }
        lim = [r["limits"] for r in self.rows]
        examples = make_table(
            "retargeting",
            "examples",
            {
                "example_id": [r["example_id"] for r in self.rows],
                "max_residual_m": [r["max_residual_m"] for r in self.rows],
                "recorded_goal": [list(r["recorded_goal"]) for r in self.rows],
                "achieved_goal": [list(r["achieved_goal"]) for r in self.rows],
                "peak_speed_rad_s": [u.peak_speed.tolist() for u in lim],
                "speed_limit_rad_s": [u.speed_limit.tolist() for u in lim],
                "peak_acceleration_rad_s2": [u.peak_acceleration.tolist() for u in lim],
                "acceleration_limit_rad_s2": [
                    None if u.acceleration_limit is None else u.acceleration_limit.tolist() for u in lim
                ],
                "limits_exceeded": [list(u.exceeded) for u in lim],
            },
            meta,
        )
        counts = [len(r["residuals"]) for r in self.rows]
        samples = make_table(
            "retargeting",
            "samples",
            {
                "example_id": np.repeat(np.array([r["example_id"] for r in self.rows], dtype=object), counts).tolist(),
                "t_s": np.concatenate([r["times"] for r in self.rows]) if self.rows else [],
                "residual_m": np.concatenate([r["residuals"] for r in self.rows]) if self.rows else [],
            },
        )
        rejected = make_table(
            "retargeting",
            "rejected",
            {"example_id": [e for e, _ in self.rejected], "reason": [w for _, w in self.rejected]},
        )
        return {"examples": examples, "samples": samples, "rejected": rejected}


def make_robot(demos: Demonstrations, options: RetargetOptions) -> RobotSpec:
    """The robot of ``options`` (its URDF read from the file the user named), placed for ``demos``."""
    base = options.base
    if base is None:
        if demos.base_xy is None:
            raise RetargetError("the demonstrations name no thrower base; give --base X,Y,Z")
        up = -1.0 if options.inverted else 1.0
        base = (demos.base_xy[0], demos.base_xy[1], options.shoulder_height - up * SHOULDER_HEIGHT_ABOVE_BASE)
    limits = options.limits
    if limits is None and Path(options.urdf).resolve() == DEFAULT_URDF.resolve():
        limits = DEFAULT_LIMITS
    return RobotSpec.from_urdf_file(
        options.urdf, options.ee_frame, base, options.yaw, options.inverted, options.acceleration_limits, limits
    )


def _achieved_landing(
    arm: Arm,
    t: NDArray[np.float64],
    p: NDArray[np.float64],
    v: NDArray[np.float64],
    q: NDArray[np.float64],
    tr: float,
    rest: NDArray[np.float64],
    height: float,
    model: FlightModel,
) -> NDArray[np.float64] | None:
    """Where the robot's own movement ``q`` sends the ball released at ``tr`` s (FK and Jacobian of the
    IK of the hand's release state), or None without a release or a landing."""
    if not np.isfinite(tr):
        return None
    k = int(np.clip(np.searchsorted(t, tr), 1, len(t) - 1))
    hand_p, hand_v = state_at(t, p, v, tr)
    qr, _, _ = ik_path(arm, hand_p[None], q[k - 1], rest=rest)  # warm start: the sample before
    qdr = joint_velocities(arm, qr, hand_v[None])
    pr, vr = arm.fk(qr)[0], arm.hand_velocity(qr, qdr)[0]
    land = model.landing_point(pr, vr, height)[0]
    return np.asarray(land, dtype=np.float64) if np.all(np.isfinite(land)) else None


def retarget(
    demos: Demonstrations,
    options: RetargetOptions = RetargetOptions(),
    progress: Progress | None = None,
    executor: Executor | None = None,
) -> tuple[Demonstrations, RetargetReport, Arm]:
    """Joint-space demonstrations of ``demos`` (Cartesian) for the arm; ``progress(iterable, desc, total)``
    wraps the loop over examples (a progress bar). ``executor``: where the examples' IK runs, one task
    each (:mod:`pipeline.io.executor`; default: here); the result is the same."""
    if demos.space.is_joint or len(demos.position_names) != 3:
        raise RetargetError(f"retargeting needs Cartesian (x, y, z) demonstrations, these are '{demos.space.kind}'")
    spec = make_robot(demos, options)
    arm = spec.arm()
    report = RetargetReport()
    keep: list[int] = []
    joints: list[NDArray[np.float64]] = []
    joint_vel: list[NDArray[np.float64]] = []
    goals: list[NDArray[np.float64]] = []
    height = demos.goal_height if demos.goal_height is not None else 0.0
    accel = spec.acceleration_array()
    if accel is not None and (accel.shape != (arm.model.nv,) or np.any(accel <= 0)):
        raise RetargetError(f"acceleration limits: {arm.model.nv} positive values needed (rad/s^2), got {list(accel)}")
    speed = spec.speed_limits()
    rest_heading = options.yaw - np.pi / 2 if options.rest_heading is None else options.rest_heading
    names = demos.goal_names
    gx, gy = (names.index("basket_x"), names.index("basket_y")) if {"basket_x", "basket_y"} <= set(names) else (0, 1)
    shared = _Shared(spec, options, height, demos.flight.model, speed, accel, rest_heading)
    jobs = [(eid, demos.times[i], demos.positions[i], None if demos.velocities is None else demos.velocities[i],
             demos.goals[i], float(demos.release_times[i]), (gx, gy)) for i, eid in enumerate(demos.ids)]  # fmt: skip
    if executor is None:
        results: Iterable[tuple[int, Any]] = ((i, retarget_example(job, shared)) for i, job in enumerate(jobs))
    else:
        per_job = 2e-5 * float(np.mean([len(t) for t in demos.times]))  # about 20 us of IK per sample
        results = executor.run(retarget_example, jobs, shared, seconds_per_job=per_job)
    done: dict[int, Any] = {}
    for i, result in progress(results, "retarget", len(jobs)) if progress else results:
        done[i] = result
    for i in range(len(jobs)):  # in the examples' order, however the tasks finished
        result = done[i]
        if isinstance(result, TaskFailure):
            report.rejected.append((demos.ids[i], result.reason))
        elif isinstance(result, str):
            report.rejected.append((demos.ids[i], result))
        else:
            row, q, qd, achieved = result
            report.rows.append(row)
            keep.append(i)
            joints.append(q)
            joint_vel.append(qd)
            goals.append(achieved)
    if not keep:
        raise RetargetError(f"no example could be retargeted: {report.rejected[0][1] if report.rejected else ''}")
    out = replace(
        demos.subset(keep),
        goals=np.array(goals),
        positions=joints,
        velocities=joint_vel,
        position_names=arm.joint_names,
        position_units=["rad"] * len(arm.joint_names),
        space=MovementSpace(spec),
    )
    report.robot = spec
    report.rest_heading = rest_heading
    return out, report, arm


@dataclass(frozen=True)
class _Shared:
    spec: RobotSpec
    options: RetargetOptions
    height: float
    model: FlightModel
    speed: Any
    accel: NDArray[np.float64] | None
    rest_heading: float


def retarget_example(job: tuple[Any, ...], shared: _Shared) -> tuple[dict[str, Any], Any, Any, Any] | str:
    """One task: the IK of one example ``job = (id, times, positions, velocities or None, goal, release
    time, goal axes)``: its report row, joints, joint velocities and achieved goal, or why it is rejected."""
    eid, t, p, vel, goal, release, (gx, gy) = job
    options = shared.options
    arm = shared.spec.arm()  # built once per process and spec
    shoulder, reach = arm.reach()
    if options.anchor is not None:
        p = shoulder + options.scale * (p - np.asarray(options.anchor))
    far = float(np.max(np.linalg.norm(p - shoulder, axis=1)))
    if far > reach:
        return f"reaches {far:.3f} m from the shoulder, beyond the arm's {reach:.3f} m"
    rest = arm.rest_towards(float(np.arctan2(*(goal[[gy, gx]] - arm.base[[1, 0]]))), shared.rest_heading)
    q, res, _ = ik_path(arm, p, options=IkOptions(), rest=rest)
    if res.max() > options.max_residual:
        k = int(np.argmax(res))
        return f"IK misses sample {k} by {res[k]:.4f} m (max {options.max_residual} m)"
    # The hand's velocity mapped exactly (J^+ v) plus the null-space drift of the IK path (from its
    # finite differences): J qdot = v, and qdot is the derivative of q, as pos+vel fits need.
    v = vel * options.scale if vel is not None else np.gradient(p, t, axis=0)
    qd = joint_velocities(arm, q, v, np.gradient(q, t, axis=0, edge_order=2))
    limits = limit_use(t, qd, arm.joint_names, shared.speed, shared.accel)
    achieved = goal
    land = _achieved_landing(arm, t, p, v, q, release, rest, shared.height, shared.model)
    if land is not None and options.index_by_achieved:
        achieved = land
    row = {"example_id": eid, "max_residual_m": float(res.max()), "recorded_goal": goal.tolist(),
           "achieved_goal": np.asarray(achieved).tolist(), "limits": limits, "residuals": res, "times": t}  # fmt: skip
    return row, q, qd, np.asarray(achieved, dtype=np.float64)


def session_joints(
    spec: RobotSpec,
    t: NDArray[np.float64],
    hand: NDArray[np.float64],
    windows: NDArray[np.float64],
    goals: NDArray[np.float64],
    rest_heading: float,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Joints ``(n, J)`` of a robot executing a session: inside each throw's window ``(k, 2)`` s, the IK of
    the hand path ``(n, 3)`` solved as :func:`retarget` solves an example (from the rest posture turned to
    the throw's goal ``(k, 2)``); between windows a minimum-jerk move in joint space from one window's
    last posture to the next one's first (a robot moves between throws in its joints, not the hand's
    path). Also the IK residual ``(n,)``, m (0 outside the windows)."""
    arm = spec.arm()
    q = np.empty((len(t), arm.model.nq))
    res = np.zeros(len(t))
    spans = [(int(np.searchsorted(t, a)), int(np.searchsorted(t, b, side="right"))) for a, b in windows]
    for (a, b), goal in zip(spans, goals, strict=True):
        heading = float(np.arctan2(goal[1] - arm.base[1], goal[0] - arm.base[0]))
        rest = arm.rest_towards(heading, rest_heading)
        q[a:b], res[a:b], _ = ik_path(arm, hand[a:b], options=IkOptions(), rest=rest)
    q[: spans[0][0]] = q[spans[0][0]]
    q[spans[-1][1] :] = q[spans[-1][1] - 1]
    for (_, b0), (a1, _) in itertools.pairwise(spans):
        x = (t[b0:a1] - t[b0 - 1]) / (t[a1] - t[b0 - 1])
        s = 10 * x**3 - 15 * x**4 + 6 * x**5
        q[b0:a1] = q[b0 - 1] + s[:, None] * (q[a1] - q[b0 - 1])
    return q, res
