"""Throws designed for a real arm within its joint limits (the paper's robot experiment, §IV-B).

A :class:`RobotDesign` is one release posture that throws along world heading 0 at an elevation, for
an arm placed in ``world`` (:class:`~pipeline.domain.space.RobotSpec` with its limits); turning the
first joint (vertical through the base) aims it anywhere. For a goal, the release speed follows from
ballistics, the joint velocities from the fastest release within the speed limits
(:func:`~pipeline.core.robot_throw.fastest_release`) scaled to it, and the wind-up and
follow-through take the time the fastest throw needs within the acceleration limits (the same for
every goal: slower throws are smaller, not slower, movements). Everything is designed at ``margin`` of the limits, so
that what synthesis blends from these examples stays within them.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from functools import cached_property
from typing import Any

import numpy as np
from numpy.typing import NDArray

from pipeline.core import ballistics
from pipeline.core.kinematics import DEFAULT_EE, DEFAULT_LIMITS, DEFAULT_MOUNT_YAW, DEFAULT_URDF
from pipeline.core.robot_throw import RobotThrowError, fastest_release, piece_duration, throw_profile
from pipeline.core.throw_design import ThrowScenario
from pipeline.domain.demonstrations import Demonstrations
from pipeline.domain.flight import BallFlight
from pipeline.domain.space import MovementSpace, RobotSpec

__all__ = [
    "PAPER_LINE_M",
    "RobotDesign",
    "area_goals",
    "default_robot_design",
    "line_goals",
    "robot_demonstrations",
    "search_release",
]

PAPER_LINE_M = (1.37, 1.63, 1.77, 1.98, 2.18)
"""The paper's robot experiment: five examples along a line at these distances (tested 1.4-2.1 m)."""
DEFAULT_RELEASE = (1.744, 1.424, -2.673, -0.416, 0.013, 0.469, -0.016)
"""Release posture of the shipped arm hung at 1.56 m (``retarget``'s placement) that throws farthest
within 90 % of its joint speeds, landing on the line ahead of its base: found by a search like
:func:`search_release`'s (1500 random starts, then Nelder-Mead on the landing distance of the fastest
release, :func:`fastest_release`). It reaches 1.79 m from the base at 2.64 m/s."""
DEFAULT_ELEVATION = np.radians(55.3)


@dataclass(frozen=True, eq=False)
class RobotDesign:
    """Attributes: spec (the arm, placed, with its limits), release (posture ``(J,)`` throwing along world
    heading 0), elevation (rad), margin (fraction of the limits designed to), rate_hz (samples)."""

    spec: RobotSpec
    release: NDArray[np.float64]
    elevation: float
    margin: float = 0.9
    rate_hz: float = 500.0

    @cached_property
    def _fastest(self) -> tuple[float, NDArray[np.float64]]:
        """The fastest release at the design posture (one linear program per design)."""
        arm = self.spec.arm()
        u = np.array([np.cos(self.elevation), 0.0, np.sin(self.elevation)])
        return fastest_release(arm.jacobian(self.release), u, self.margin * self.spec.speed_limits())

    @property
    def max_speed(self) -> float:
        """The largest release speed within ``margin`` of the joint speed limits, m/s."""
        return self._fastest[0]

    def reach(self, height: float) -> float:
        """How far from the base (horizontally) the fastest release lands at ``height``, m."""
        land = self._farthest(height)
        base = self.spec.arm().base
        return float(np.hypot(land[0] - base[0], land[1] - base[1]))

    def aside(self, height: float) -> float:
        """How far the fastest release lands beside the line straight ahead of the base, m (the design
        aims by turning the base, so it must throw along that line)."""
        return float(abs(self._farthest(height)[1] - self.spec.arm().base[1]))

    def _farthest(self, height: float) -> NDArray[np.float64]:
        p, u = self._release_state(0.0)
        return np.asarray(ballistics.landing_point(p[None], (self.max_speed * u)[None], height)[0])

    def _release_state(self, heading: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        q = self._posture(heading)
        u = np.array([np.cos(self.elevation) * np.cos(heading), np.cos(self.elevation) * np.sin(heading),
                      np.sin(self.elevation)])  # fmt: skip
        return self.spec.arm().fk(q[None])[0], u

    def _posture(self, heading: float) -> NDArray[np.float64]:
        arm = self.spec.arm()
        q = self.release.copy()
        q[0] += arm.vertical_first_joint() * heading
        return q

    def throw(self, goal: NDArray[np.float64], height: float) -> tuple[NDArray[np.float64], ...]:
        """Times, joints, joint velocities, the release time and the landing of the throw at ``goal (2,)``."""
        arm = self.spec.arm()
        heading = float(np.arctan2(goal[1] - arm.base[1], goal[0] - arm.base[0]))
        q_r = self._posture(heading)
        p, u = self._release_state(heading)
        speed = float(ballistics.speed_scale_to_reach(p[None], u[None], goal[None], height)[0])
        s_max, qd_max = self._fastest
        if not np.isfinite(speed) or speed > s_max:
            raise RobotThrowError(
                f"goal ({goal[0]:.3f}, {goal[1]:.3f}) needs a release at {speed:.2f} m/s, more than the arm's "
                f"{s_max:.2f} m/s within {self.margin:.0%} of its joint speed limits"
            )
        qd_r = qd_max * (speed / s_max)
        acc = self.spec.acceleration_array()
        if acc is None:
            raise RobotThrowError("designing robot throws needs acceleration limits (a joint_limits.yaml)")
        # One wind-up time for every goal, the one the fastest throw needs: slower throws then move less
        # (their accelerations are lower), and what synthesis blends of them stays within the limits.
        t, q, qd, t_r = throw_profile(q_r, qd_r, piece_duration(qd_max, self.margin * acc), self.rate_hz)
        out = np.nonzero((q < arm.lower - 1e-9) | (q > arm.upper + 1e-9))
        if out[0].size:
            j = int(out[1][0])
            raise RobotThrowError(f"goal ({goal[0]:.3f}, {goal[1]:.3f}): the wind-up passes {arm.joint_names[j]}'s "
                                  "position limit")  # fmt: skip
        hand_v = arm.hand_velocity(q_r[None], qd_r[None])[0]
        landing = ballistics.landing_point(p[None], hand_v[None], height)[0]
        return t, q, qd, np.array(t_r), landing


def default_robot_design(scenario: ThrowScenario | None = None, margin: float = 0.9) -> RobotDesign:
    """The shipped arm, placed as ``retarget`` places it (hung at 1.56 m over the thrower's base), with its
    joint limits file and the release posture :data:`DEFAULT_RELEASE`."""
    scenario = scenario or ThrowScenario()
    base = (scenario.base_xy[0], scenario.base_xy[1], 1.56)
    spec = RobotSpec.from_urdf_file(DEFAULT_URDF, DEFAULT_EE, base, DEFAULT_MOUNT_YAW, True, limits_file=DEFAULT_LIMITS)
    return RobotDesign(spec, np.array(DEFAULT_RELEASE), float(DEFAULT_ELEVATION), margin)


def robot_demonstrations(
    design: RobotDesign, goals: NDArray[np.float64], height: float, source: str
) -> tuple[Demonstrations, list[tuple[str, str]]]:
    """Joint-space demonstrations of the designed throws at ``goals (g, 2)``, each indexed by where its
    ball lands, and the goals the arm cannot throw to within its limits, with why."""
    rows: list[tuple[Any, ...]] = []
    rejected: list[tuple[str, str]] = []
    for k, goal in enumerate(np.atleast_2d(goals)):
        try:
            rows.append((k, goal, *design.throw(goal, height)))
        except RobotThrowError as exc:
            rejected.append((f"robot_throw_{k:03d}", str(exc)))
    if len(rows) < 2:
        raise RobotThrowError(
            f"only {len(rows)} of {len(goals)} goals are within the arm's reach ({design.reach(height):.2f} m from "
            "its base)"
        )
    arm = design.spec.arm()
    n = len(rows)
    return Demonstrations(
        ids=[f"robot_throw_{k:03d}_x{g[0]:.3f}_y{g[1]:.3f}" for k, g, *_ in rows],
        sources=[source] * n,
        goals=np.array([r[6] for r in rows]),
        durations=np.array([r[2][-1] for r in rows]),
        release_times=np.array([float(r[5]) for r in rows]),
        outcomes=["designed"] * n,
        miss_distances=np.zeros(n),
        times=[r[2] for r in rows],
        positions=[r[3] for r in rows],
        velocities=[r[4] for r in rows],
        goal_names=["basket_x", "basket_y"],
        goal_units=["m", "m"],
        position_names=list(arm.joint_names),
        position_units=["rad"] * len(arm.joint_names),
        space=MovementSpace(design.spec),
        flight=BallFlight(source="designed"),
        goal_height=height,
        base_xy=(float(arm.base[0]), float(arm.base[1])),
    ), rejected


def line_goals(
    design: RobotDesign, height: float, distances: tuple[float, ...] = PAPER_LINE_M
) -> tuple[NDArray[np.float64], float]:
    """The paper's line of baskets straight ahead of the base, its distances scaled so that the farthest
    is 97 % of the arm's reach: goals ``(k, 2)`` and the scale."""
    base = design.spec.arm().base
    scale = 0.97 * design.reach(height) / max(distances)
    return np.array([[base[0] + scale * d, base[1]] for d in distances]), scale


def area_goals(
    design: RobotDesign,
    height: float,
    n_range: int,
    n_heading: int,
    near: float = 0.6,
    far: float = 0.97,
    half_angle_deg: float = 25.0,
) -> NDArray[np.float64]:
    """Goals ``(n_range * n_heading, 2)`` on a polar grid in front of the base: ``near`` to ``far`` of the
    arm's reach, headings within ``half_angle_deg`` of straight ahead."""
    base = design.spec.arm().base
    reach = design.reach(height)
    r = np.linspace(near * reach, far * reach, n_range)
    a = np.radians(np.linspace(-half_angle_deg, half_angle_deg, n_heading))
    rr, aa = np.meshgrid(r, a)
    return np.column_stack([base[0] + (rr * np.cos(aa)).ravel(), base[1] + (rr * np.sin(aa)).ravel()])


def search_release(design: RobotDesign, height: float, starts: int = 400, seed: int = 0) -> RobotDesign:
    """The design with the release posture and elevation that throw farthest straight ahead (landing
    on the line ahead of the base) within ``margin`` of the speed limits: random postures inside 80 %
    of the joint ranges, then Nelder-Mead from the best few."""
    from scipy.optimize import minimize

    arm = design.spec.arm()
    rng = np.random.default_rng(seed)

    def distance(x: NDArray[np.float64]) -> float:
        trial = replace(design, release=np.clip(x[:-1], arm.lower, arm.upper), elevation=float(x[-1]))
        try:
            d = trial.reach(height) - 10.0 * trial.aside(height)
        except RobotThrowError:
            return 0.0
        return d if np.isfinite(d) else 0.0

    lo, hi = 0.8 * arm.lower, 0.8 * arm.upper
    cands = [np.append(rng.uniform(lo, hi), rng.uniform(0.3, 1.0)) for _ in range(starts)]
    cands.sort(key=distance, reverse=True)
    best = max((minimize(lambda x: -distance(x), c, method="Nelder-Mead", options={"maxiter": 800}).x
                for c in cands[:3]), key=distance)  # fmt: skip
    if distance(best) <= 0:
        raise RobotThrowError("no release posture of this arm throws the ball forward within its limits")
    return replace(design, release=np.clip(best[:-1], arm.lower, arm.upper), elevation=float(best[-1]))
