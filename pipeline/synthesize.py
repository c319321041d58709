"""``pipeline synthesize``: a movement for a new goal from a library (paper §III-B, §III-C).

Regression gives the spline coefficients on normalized time, the timing function the duration T
and release time t_r; the knots are scaled by T (eq. 12), and the movement is turned from the
library frame back into ``world``.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pipeline.build import Library
from pipeline.core import ballistics
from pipeline.core.bspline import design_matrix, evaluate, retime
from pipeline.core.regression import SynthesisError
from pipeline.io import mcap_writer as mw

FRAME_ID = "world"


@dataclass(frozen=True)
class SynthesizedMovement:
    """A movement for one goal.

    Attributes:
        goal: ``(m,)`` query goal.
        method: regression method.
        knots: normalized knot vector K_L (the re-timed one is ``knots * duration``).
        coefficients: ``(N, D)`` in the library frame.
        duration: T, s.
        release_time: t_r, s, or ``None``.
        yaw: heading of the library frame, rad (0 for ``world``).
        contributors: ``(example_id, weight)`` with non-zero weight, largest first.
        extrapolated: the goal lies outside the bounding box of the examples' goals.
    """

    goal: NDArray[np.float64]
    method: str
    knots: NDArray[np.float64]
    coefficients: NDArray[np.float64]
    duration: float
    release_time: float | None
    yaw: float
    contributors: tuple[tuple[str, float], ...]
    extrapolated: bool
    library: Library

    def state(self, t: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Position ``(n, D)`` and velocity ``(n, D)`` (per second) in ``world`` at times ``t`` in [0, T]."""
        tt = np.clip(np.asarray(t, dtype=np.float64), 0.0, self.duration)
        k = retime(self.knots, self.duration)
        p = evaluate(self.coefficients, k, tt)
        v = evaluate(self.coefficients, k, tt, nu=1)
        wp, wv = self.library.frame.to_world(p, v, self.yaw)
        assert wv is not None
        return wp, wv

    def sample_times(self, rate_hz: float) -> NDArray[np.float64]:
        """Sample times over [0, T] at ``rate_hz``, on a grid that contains the release time exactly."""
        dt = 1.0 / rate_hz
        anchor = self.release_time if self.release_time is not None else 0.0
        k0 = -int(np.floor(anchor / dt + 1e-9))
        k1 = int(np.floor((self.duration - anchor) / dt + 1e-9))
        return np.asarray(anchor + dt * np.arange(k0, k1 + 1), dtype=np.float64)

    def describe(self) -> str:
        """One line for people: timing and, for a throw, where the ball is predicted to land."""
        text = f"{self.method}, T = {self.duration:.3f} s"
        if self.release_time is None:
            return text
        text += f", release at {self.release_time:.3f} s"
        height = self.library.manifest["goal_height_m"]
        if height is not None:
            p, v = self.release_state()
            if self.library.manifest["space"] == "joint":
                arm = library_arm(self.library)
                p, v = arm.fk(p)[0], arm.hand_velocity(p, v)[0]
            gx, gy = self.library.frame.goal_xy
            err = ballistics.landing_error(p, v, [self.goal[gx], self.goal[gy]], height)[0]
            text += f" at {np.linalg.norm(v):.2f} m/s, predicted landing {err * 1000:.1f} mm from the goal"
        if self.library.manifest["space"] == "joint":
            lim = self.limit_use()
            text += f", joint speed up to {lim.worst_speed_ratio:.2f}x its limit"
            if lim.exceeded:
                text += f" ({len(lim.exceeded)} joint limit(s) exceeded: {lim.exceeded[0]}" + (
                    ", ...)" if len(lim.exceeded) > 1 else ")"
                )
        return text + (" (extrapolated)" if self.extrapolated else "")

    def limit_use(self, rate_hz: float = 500.0) -> Any:
        """Joint-space movement: :class:`~pipeline.core.kinematics.LimitUse` of the re-timed joints."""
        from pipeline.core.kinematics import limit_use

        arm = library_arm(self.library)
        t = self.sample_times(rate_hz)
        _, qd = self.state(t)
        acc = self.library.manifest["robot"].get("acceleration_limits")
        return limit_use(t, qd, arm.joint_names, arm.velocity_limit, None if acc is None else np.asarray(acc))

    def release_state(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        if self.release_time is None:
            raise SynthesisError("this library's movements have no release time")
        p, v = self.state([self.release_time])
        return p[0], v[0]


def synthesize(library: Library, goals: ArrayLike, method: str | None = None) -> list[SynthesizedMovement]:
    """One movement per goal ``(g, m)``."""
    method = method or str(library.manifest["default_method"])
    q = np.atleast_2d(np.asarray(goals, dtype=np.float64))
    coeffs, weights = library.regressor.solve(q, method)
    durations, release = timing(library, q, method, weights)
    yaw = library.frame.yaw(q)
    lo, hi = library.goals.min(axis=0), library.goals.max(axis=0)
    out = []
    for g in range(len(q)):
        order = np.argsort(-weights[g], kind="stable")
        contrib = tuple((library.ids[i], float(weights[g, i])) for i in order if weights[g, i] > 0)
        out.append(
            SynthesizedMovement(
                goal=q[g],
                method=method,
                knots=library.knots,
                coefficients=coeffs[g],
                duration=float(durations[g]),
                release_time=None if release is None else float(release[g]),
                yaw=float(yaw[g]),
                contributors=contrib,
                extrapolated=bool(np.any(q[g] < lo - 1e-9) or np.any(q[g] > hi + 1e-9)),
                library=library,
            )
        )
    return out


def timing(
    library: Library, goals: NDArray[np.float64], method: str, weights: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64] | None]:
    """Duration ``(g,)`` and release time ``(g,)`` (or ``None``): the timing function (eq. 11), or the
    local model of the library's ``local`` timing mode, or for ``nearest`` the nearest example's own.
    Raises :class:`SynthesisError` where the predicted duration is implausible (see :func:`plausible_durations`)."""
    durations, release = timing_values(library, goals, method, weights)
    bad = np.nonzero(~plausible_durations(library, durations))[0]
    if bad.size:
        lo, hi = float(library.durations.min()), float(library.durations.max())
        raise SynthesisError(
            f"goal {goals[bad[0]].tolist()}: the timing function predicts a duration of {durations[bad[0]]:.4g} s, "
            f"more than {DURATION_FACTOR:g}x outside the examples' {lo:.3f}..{hi:.3f} s; "
            "the goal is too far outside the examples"
        )
    return durations, None if release is None else np.clip(release, 0.0, durations)


DURATION_FACTOR = 2.0
"""A synthesized duration must lie within this factor of the examples' shortest and longest."""


def plausible_durations(library: Library, durations: NDArray[np.float64]) -> NDArray[np.bool_]:
    """``(g,)`` True where a predicted duration lies in ``[min / f, max * f]`` of the examples' durations
    (``f`` = :data:`DURATION_FACTOR`): far outside the examples a timing model extrapolates wildly."""
    lo, hi = float(library.durations.min()), float(library.durations.max())
    d = np.asarray(durations, dtype=np.float64)
    return np.asarray((d >= lo / DURATION_FACTOR) & (d <= hi * DURATION_FACTOR))


def timing_values(
    library: Library, goals: NDArray[np.float64], method: str, weights: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64] | None]:
    """What :func:`timing` predicts, unchecked and unclipped (for maps over the goal area)."""
    if method == "nearest":
        near = np.argmax(weights, axis=1)
        return library.durations[near], (library.release_times[near] if library.has_release else None)
    if library.manifest["timing"].get("mode") == "local":
        cols = [library.durations] + ([library.release_times] if library.has_release else [])
        values = library.regressor.local_values(goals, weights, np.column_stack(cols), method)
    else:
        values = library.timing(goals)
    return values[:, 0], (values[:, 1] if library.has_release else None)


def release_states(
    library: Library, goals: ArrayLike, method: str | None = None
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Vectorized release state for many goals: ``T (g,)``, ``t_r (g,)``, position and velocity ``(g, D)`` in world."""
    method = method or str(library.manifest["default_method"])
    q = np.atleast_2d(np.asarray(goals, dtype=np.float64))
    coeffs, weights = library.regressor.solve(q, method)
    durations, release = timing(library, q, method, weights)
    if release is None:
        raise SynthesisError("this library's movements have no release time")
    s = np.clip(release / durations, 0.0, 1.0)
    b0 = design_matrix(s, library.knots).toarray()
    b1 = design_matrix(s, library.knots, nu=1).toarray()
    p = np.einsum("gk,gkd->gd", b0, coeffs)
    v = np.einsum("gk,gkd->gd", b1, coeffs) / durations[:, None]
    wp, wv = library.frame.to_world(p, v, library.frame.yaw(q))
    assert wv is not None
    return durations, release, wp, wv


def _goal_height(library: Library) -> float:
    joint = library.manifest["space"] == "joint"
    if not joint and (library.manifest["space"] != "cartesian" or len(library.manifest["position_names"]) != 3):
        raise SynthesisError(
            f"{library.manifest['source']}: MCAP output needs a Cartesian (x, y, z) or a retargeted joint-space "
            f"library, this one is '{library.manifest['space']}' with "
            f"{len(library.manifest['position_names'])} dimensions"
        )
    if joint and library.manifest.get("robot") is None:
        raise SynthesisError(
            f"{library.manifest['source']}: a joint-space library without its arm cannot give the hand"
        )
    height = library.manifest["goal_height_m"]
    return float(height) if height is not None else 0.0


def write_mcap(movement: SynthesizedMovement, path: Path, library_name: str) -> Path:
    """Write one synthesized movement as an MCAP file (topics in ``schemas/synthesized.json``).

    For a joint-space library the hand topics are forward kinematics of the synthesized joints, which
    are written too (``/synthesized/joint_states``), with the arm's link transforms on ``/tf`` and its
    URDF as an attachment and on ``/robot_description``.
    """
    lib = movement.library
    height = _goal_height(lib)
    rate = float(lib.manifest["sample_rate_hz"])
    t = movement.sample_times(rate)
    ns = np.round(t * 1e9).astype(np.int64)
    arm = None
    if lib.manifest["space"] == "joint":
        arm = library_arm(lib)
        q, qd = movement.state(t)
        pos, vel = arm.fk(q), arm.hand_velocity(q, qd)
    else:
        pos, vel = movement.state(t)
    goal3 = np.array([movement.goal[lib.frame.goal_xy[0]], movement.goal[lib.frame.goal_xy[1]], height])
    meta: dict[str, str] = {
        "goal": json.dumps(movement.goal.tolist()),
        "goal_names": json.dumps(lib.manifest["goal_names"]),
        "method": movement.method,
        "library": library_name,
        "duration_s": repr(movement.duration),
        "release_time_s": repr(movement.release_time),
        "extrapolated": str(movement.extrapolated).lower(),
        "contributors": json.dumps([{"example_id": i, "weight": w} for i, w in movement.contributors]),
    }
    zero = np.zeros(3)
    with mw.Ros2McapWriter(path) as w:
        ch_goal = w.channel("/goal", "geometry_msgs/msg/PointStamped")
        w.write(ch_goal, mw.point_stamped(int(ns[0]), FRAME_ID, goal3), int(ns[0]))
        ch_hand = w.channel("/synthesized/hand", "geometry_msgs/msg/PoseStamped")
        ch_vel = w.channel("/synthesized/hand_velocity", "geometry_msgs/msg/TwistStamped")
        for k in range(len(t)):
            w.write(ch_hand, mw.pose_stamped(int(ns[k]), FRAME_ID, pos[k]), int(ns[k]))
            w.write(ch_vel, mw.twist_stamped(int(ns[k]), FRAME_ID, vel[k], zero), int(ns[k]))
        if arm is not None:
            _write_arm(w, arm, q, qd, ns)
        if movement.release_time is not None:
            p_r, v_r = movement.release_state()
            if arm is not None:
                p_r, v_r = arm.fk(p_r)[0], arm.hand_velocity(p_r, v_r)[0]
            t_r_ns = int(np.round(movement.release_time * 1e9))
            ch_rel = w.channel("/synthesized/release", "geometry_msgs/msg/PointStamped")
            w.write(ch_rel, mw.point_stamped(t_r_ns, FRAME_ID, p_r), t_r_ns)
            landing = ballistics.landing_point(p_r, v_r, height)[0]
            sampled = ballistics.sampled_flight(p_r, v_r, height, rate)
            if sampled is not None:
                ft, flight = sampled
                ch_ball = w.channel("/synthesized/ball", "geometry_msgs/msg/PointStamped")
                for k in range(len(ft)):
                    tk = t_r_ns + int(np.round(ft[k] * 1e9))
                    w.write(ch_ball, mw.point_stamped(tk, FRAME_ID, flight[k]), tk)
            meta["release_position"] = json.dumps(p_r.tolist())
            meta["release_velocity"] = json.dumps(v_r.tolist())
            meta["predicted_landing"] = json.dumps(landing.tolist())
            meta["predicted_error_m"] = repr(float(np.linalg.norm(landing - goal3[:2])))
        w.metadata("synthesis", meta)
    return path


def _write_arm(
    w: mw.Ros2McapWriter, arm: Any, q: NDArray[np.float64], qd: NDArray[np.float64], ns: NDArray[np.int64]
) -> None:
    """Joint states, the arm's TF tree (``world -> base_link`` static, links from forward kinematics) and its URDF."""
    T = mw.TYPESTORE.types
    w.attachment("robot_description.urdf", "application/xml", arm.urdf.encode(), int(ns[0]))
    ch_desc = w.channel("/robot_description", "std_msgs/msg/String")
    w.write(ch_desc, T["std_msgs/msg/String"](data=arm.urdf), int(ns[0]))
    rot = arm._rot()
    qw = _quat_of(rot)
    root = arm.model.frames[1].name if len(arm.model.frames) > 1 else "base_link"
    ch_static = w.channel("/tf_static", "tf2_msgs/msg/TFMessage")
    w.write(ch_static, T["tf2_msgs/msg/TFMessage"](transforms=[_transform(int(ns[0]), FRAME_ID, root, arm.base, qw)]),
            int(ns[0]))  # fmt: skip
    ch_js = w.channel("/synthesized/joint_states", "sensor_msgs/msg/JointState")
    ch_tf = w.channel("/tf", "tf2_msgs/msg/TFMessage")
    names = arm.joint_names
    for k in range(len(ns)):
        js = T["sensor_msgs/msg/JointState"](
            header=mw.header(int(ns[k]), ""), name=names, position=q[k].astype(np.float64),
            velocity=qd[k].astype(np.float64), effort=np.zeros(0),
        )  # fmt: skip
        w.write(ch_js, js, int(ns[k]))
        trs = [_transform(int(ns[k]), parent, child, tr, qu) for parent, child, tr, qu in arm.link_poses(q[k])]
        w.write(ch_tf, T["tf2_msgs/msg/TFMessage"](transforms=trs), int(ns[k]))


def _transform(stamp: int, parent: str, child: str, t: NDArray[np.float64], q: NDArray[np.float64]) -> Any:
    T = mw.TYPESTORE.types
    rot = T["geometry_msgs/msg/Quaternion"](x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3]))
    tr = T["geometry_msgs/msg/Transform"](translation=mw.vector3(t), rotation=rot)
    return T["geometry_msgs/msg/TransformStamped"](header=mw.header(stamp, parent), child_frame_id=child, transform=tr)


def _quat_of(rot: NDArray[np.float64]) -> NDArray[np.float64]:
    import pinocchio as pin

    quat = pin.Quaternion(rot)
    return np.array([quat.x, quat.y, quat.z, quat.w])


def parse_goal(text: str, dims: int) -> NDArray[np.float64]:
    """``"3.1,1.25"`` -> array; the number of values must match the library's goal dimensions."""
    try:
        values = np.array([float(v) for v in text.split(",")])
    except ValueError as exc:
        raise SynthesisError(f"goal '{text}' is not a comma-separated list of numbers") from exc
    if values.size != dims:
        raise SynthesisError(f"goal '{text}' has {values.size} values, the library's goals have {dims}")
    return values


def read_goals(path: Path, dims: int) -> NDArray[np.float64]:
    """Goals from a CSV/whitespace text file, one goal per line (``#`` comments and a header line allowed)."""
    rows: list[list[float]] = []
    try:
        lines = Path(path).read_text().splitlines()
    except OSError as exc:
        raise SynthesisError(f"{path}: cannot read goals ({exc.strerror})") from exc
    for no, line in enumerate(lines, 1):
        text = line.split("#", 1)[0].strip()
        if not text:
            continue
        parts = [p for p in text.replace(",", " ").split() if p]
        try:
            row = [float(p) for p in parts]
        except ValueError:
            if not rows and no == 1:
                continue  # a header line
            raise SynthesisError(f"{path}:{no}: '{line.strip()}' is not a list of numbers") from None
        if len(row) != dims:
            raise SynthesisError(f"{path}:{no}: {len(row)} values, the library's goals have {dims}")
        rows.append(row)
    if not rows:
        raise SynthesisError(f"{path}: no goals in the file")
    return np.array(rows)


def run(
    library_path: Path, goals: NDArray[np.float64], out: Path, method: str | None, many: bool
) -> list[tuple[Path, SynthesizedMovement]]:
    """Synthesize and write: one file at ``out``, or (``many``) one file per goal in folder ``out``."""
    library = Library.load(library_path)
    movements = synthesize(library, goals, method)
    if not many:
        return [(write_mcap(movements[0], out, str(library_path)), movements[0])]
    out.mkdir(parents=True, exist_ok=True)
    return [(write_mcap(m, out / f"throw_{i:04d}.mcap", str(library_path)), m) for i, m in enumerate(movements)]


def library_arm(library: Library) -> Any:
    """The arm of a joint-space library (from the URDF text its manifest carries)."""
    from pipeline.core.kinematics import Arm

    robot = library.manifest.get("robot")
    if robot is None:
        raise SynthesisError(f"{library.manifest['source']}: a Cartesian library has no arm")
    return Arm.from_text(
        robot["urdf_text"],
        robot["ee_frame"],
        robot["base"],
        robot["yaw"],
        inverted=robot["inverted"],
        where=f"{library.manifest['source']} (robot URDF)",
    )


def hand_release_states(
    library: Library, goals: ArrayLike, method: str | None = None
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Hand position and velocity ``(g, 3)`` in world at the synthesized release, for either space
    (joint space: forward kinematics and Jacobian of the synthesized joints)."""
    _, _, p, v = release_states(library, goals, method)
    if library.manifest["space"] == "cartesian":
        return p, v
    arm = library_arm(library)
    return arm.fk(p), arm.hand_velocity(p, v)
