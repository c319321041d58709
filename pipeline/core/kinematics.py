"""Arm kinematics with Pinocchio: forward kinematics, Jacobians and inverse kinematics along a path.

An :class:`Arm` is a Pinocchio model, the frame of its end effector (the hand) and where its base
sits in ``world`` (translation and yaw). Positions are in ``world`` (m), joint angles in rad.

Inverse kinematics is damped least squares on the frame Jacobian (position task, optionally
orientation), warm-started from the previous sample along a trajectory, with a null-space pull
towards a rest posture (so the redundant seventh degree of freedom is resolved smoothly and the
same way every time) and joint limits enforced by clipping.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pinocchio as pin
from numpy.typing import ArrayLike, NDArray

from pipeline.errors import PipelineError

DEFAULT_URDF = Path(__file__).resolve().parents[1] / "robots" / "arm7.urdf"
DEFAULT_LIMITS = DEFAULT_URDF.with_name("arm7_limits.yaml")
"""ros2_control joint limits of the shipped arm (velocities as the URDF's, accelerations)."""
DEFAULT_EE = "hand"
SHOULDER_HEIGHT_ABOVE_BASE = 0.36
"""Distance of the default arm's shoulder (joint 2) from its base along the first joint axis, m."""
DEFAULT_MOUNT_YAW = np.pi / 2
"""The default arm hangs upside down from above the shoulder, turned 90 deg about z, so that the
throws stay clear of its joint limits and of the shoulder singularity (joints 1 and 3 aligned)."""
DEFAULT_REST = np.array([0.0, 0.3, 0.0, -0.8, 0.0, 0.4, 0.0])
"""Rest posture of the default arm hung upside down at the shoulder: elbow slightly bent (rad)."""


class KinematicsError(PipelineError, ValueError):
    """A robot model, frame or target that inverse kinematics cannot serve."""


@dataclass
class Arm:
    model: pin.Model
    data: pin.Data
    ee_frame: int
    ee_name: str
    base: NDArray[np.float64]
    yaw: float
    inverted: bool
    urdf: str
    rest: NDArray[np.float64]

    @staticmethod
    def load(
        urdf: Path = DEFAULT_URDF,
        ee_frame: str = DEFAULT_EE,
        base: ArrayLike = (0.0, 0.0, 0.0),
        yaw: float = 0.0,
        rest: ArrayLike | None = None,
        inverted: bool = False,
    ) -> Arm:
        path = Path(urdf)
        try:
            text = path.read_text()
        except OSError as exc:
            raise KinematicsError(f"{path}: cannot read the URDF ({exc.strerror})") from exc
        return Arm.from_text(text, ee_frame, base, yaw, rest, inverted, where=str(path))

    @staticmethod
    def from_text(
        text: str,
        ee_frame: str = DEFAULT_EE,
        base: ArrayLike = (0.0, 0.0, 0.0),
        yaw: float = 0.0,
        rest: ArrayLike | None = None,
        inverted: bool = False,
        where: str = "URDF",
    ) -> Arm:
        """An arm from URDF text (``where`` names it in errors)."""
        path = where
        try:
            model = pin.buildModelFromXML(text)
        except (RuntimeError, ValueError) as exc:
            raise KinematicsError(f"{path}: not a URDF Pinocchio can read ({exc})") from exc
        if not model.existFrame(ee_frame):
            names = ", ".join(f.name for f in model.frames if f.name != "universe")
            raise KinematicsError(f"{path}: no frame named '{ee_frame}' (frames: {names})")
        if rest is not None:
            q_rest = np.asarray(rest, dtype=np.float64)
        else:
            q_rest = DEFAULT_REST if model.nq == 7 else np.asarray(pin.neutral(model), dtype=np.float64)
        if q_rest.shape != (model.nq,):
            raise KinematicsError(f"{path}: rest posture has {q_rest.size} values, the model has {model.nq} joints")
        return Arm(model, model.createData(), model.getFrameId(ee_frame), ee_frame,
                   np.asarray(base, dtype=np.float64), float(yaw), inverted, text, q_rest)  # fmt: skip

    @property
    def joint_names(self) -> list[str]:
        return [str(self.model.names[i]) for i in range(1, self.model.njoints)]

    @property
    def lower(self) -> NDArray[np.float64]:
        return np.asarray(self.model.lowerPositionLimit, dtype=np.float64)

    @property
    def upper(self) -> NDArray[np.float64]:
        return np.asarray(self.model.upperPositionLimit, dtype=np.float64)

    @property
    def velocity_limit(self) -> NDArray[np.float64]:
        return np.asarray(self.model.velocityLimit, dtype=np.float64)

    def _rot(self) -> NDArray[np.float64]:
        """Orientation of the base in world: yaw about z, after a half turn about x if hung upside down."""
        c, s = np.cos(self.yaw), np.sin(self.yaw)
        rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        return rz @ np.diag([1.0, -1.0, -1.0]) if self.inverted else rz

    def fk(self, q: ArrayLike) -> NDArray[np.float64]:
        """Hand positions in world ``(n, 3)`` for joint angles ``(n, nq)``."""
        qq = np.atleast_2d(np.asarray(q, dtype=np.float64))
        out = np.empty((len(qq), 3))
        rot = self._rot()
        for k, qk in enumerate(qq):
            pin.framesForwardKinematics(self.model, self.data, qk)
            out[k] = rot @ self.data.oMf[self.ee_frame].translation + self.base
        return out

    def chain_points(self, q: ArrayLike) -> NDArray[np.float64]:
        """World positions ``(n, njoints + 1, 3)`` of the base, every joint origin and the hand, for
        drawing the arm as a polyline, for joint angles ``(n, nq)``."""
        qq = np.atleast_2d(np.asarray(q, dtype=np.float64))
        rot = self._rot()
        out = np.empty((len(qq), self.model.njoints + 1, 3))
        for k, qk in enumerate(qq):
            pin.framesForwardKinematics(self.model, self.data, qk)
            pts = [np.zeros(3)] + [self.data.oMi[i].translation for i in range(1, self.model.njoints)]
            pts.append(self.data.oMf[self.ee_frame].translation)
            out[k] = np.asarray(pts) @ rot.T + self.base
        return out

    def link_poses(self, q: ArrayLike) -> list[tuple[str, str, NDArray[np.float64], NDArray[np.float64]]]:
        """``(parent link, child link, translation, quaternion xyzw)`` of every link below the root, for ``/tf``."""
        pin.framesForwardKinematics(self.model, self.data, np.asarray(q, dtype=np.float64))
        frames = self.model.frames
        out = []
        for i, f in enumerate(frames):
            if f.type != pin.FrameType.BODY:
                continue
            parent = f.parentFrame
            while parent and frames[parent].type != pin.FrameType.BODY:
                parent = frames[parent].parentFrame
            if frames[parent].type != pin.FrameType.BODY or parent == i:
                continue  # the root link: placed in world by the static base transform
            rel = self.data.oMf[parent].inverse() * self.data.oMf[i]
            quat = pin.Quaternion(rel.rotation)
            out.append(
                (frames[parent].name, f.name, np.array(rel.translation), np.array([quat.x, quat.y, quat.z, quat.w]))
            )
        return out

    def first_joint_axis(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """World direction of the first joint's axis and a point on it (the joint's origin)."""
        q = pin.neutral(self.model)
        pin.computeJointJacobians(self.model, self.data, q)
        pin.updateFramePlacements(self.model, self.data)
        jac = pin.getFrameJacobian(self.model, self.data, self.ee_frame, pin.LOCAL_WORLD_ALIGNED)
        axis = self._rot() @ jac[3:, 0]
        return axis / np.linalg.norm(axis), self._rot() @ self.data.oMi[1].translation + self.base

    def vertical_first_joint(self) -> float:
        """+1/-1 if the first joint turns the arm about world +z/-z through its base, else 0."""
        axis, point = self.first_joint_axis()
        if abs(abs(axis[2]) - 1.0) > 1e-9 or np.hypot(*(point[:2] - self.base[:2])) > 1e-9:
            return 0.0
        return float(np.sign(axis[2]))

    def rest_towards(self, heading: float, reference: float) -> NDArray[np.float64]:
        """The rest posture turned by the first joint through ``heading - reference`` (rad, about
        world z), when that joint is vertical through the base; otherwise the rest posture.

        ``reference`` is the goal heading the rest posture is meant for. Pulling the null space
        towards a posture turned with the goal makes the IK of a movement turned about the base
        exactly the turned IK (an offset of the first joint), so redundancy is resolved the same way
        for every goal direction and a goal-facing library sees one movement family.
        """
        s = self.vertical_first_joint()
        rest = np.array(self.rest, dtype=np.float64)
        if s != 0.0:
            turn = float(np.angle(np.exp(1j * (heading - reference))))
            rest[0] = np.clip(rest[0] + s * turn, self.lower[0], self.upper[0])
        return rest

    def jacobian(self, q: NDArray[np.float64]) -> NDArray[np.float64]:
        """Linear velocity Jacobian of the hand in world ``(3, nv)``."""
        pin.computeJointJacobians(self.model, self.data, q)
        pin.updateFramePlacements(self.model, self.data)
        j = pin.getFrameJacobian(self.model, self.data, self.ee_frame, pin.LOCAL_WORLD_ALIGNED)[:3]
        return np.asarray(self._rot() @ j)

    def hand_velocity(self, q: ArrayLike, qdot: ArrayLike) -> NDArray[np.float64]:
        """Hand velocities in world ``(n, 3)`` from joint angles and velocities ``(n, nq)``."""
        qq, dd = np.atleast_2d(q), np.atleast_2d(qdot)
        return np.array([self.jacobian(qk) @ dk for qk, dk in zip(qq, dd, strict=True)])

    def reach(self) -> tuple[NDArray[np.float64], float]:
        """Shoulder (the second joint) in world and the largest hand distance from it, m."""
        pin.framesForwardKinematics(self.model, self.data, pin.neutral(self.model))
        joints = [self.data.oMi[i].translation for i in range(1, self.model.njoints)]
        shoulder_b = joints[1] if len(joints) > 1 else joints[0]
        hand_b = self.data.oMf[self.ee_frame].translation
        chain = np.r_[[shoulder_b], joints[2:], [hand_b]]
        length = float(np.sum(np.linalg.norm(np.diff(chain, axis=0), axis=1)))
        return self._rot() @ shoulder_b + self.base, length


@dataclass(frozen=True)
class IkOptions:
    damping: float = 1e-3
    null_gain: float = 0.5
    tolerance: float = 1e-6
    max_iterations: int = 60


def ik_path(
    arm: Arm,
    targets: ArrayLike,
    q0: ArrayLike | None = None,
    options: IkOptions = IkOptions(),
    rest: ArrayLike | None = None,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.int64]]:
    """Joint angles ``(n, nq)`` reaching hand targets ``(n, 3)`` in order, the residual (m) and iterations.

    Each sample starts from the previous solution (the first from ``q0`` or the rest posture).
    ``rest`` (default ``arm.rest``) is the posture the null space is pulled towards.
    """
    p = np.atleast_2d(np.asarray(targets, dtype=np.float64))
    q_rest = np.asarray(arm.rest if rest is None else rest, dtype=np.float64)
    q = np.array(q_rest if q0 is None else q0, dtype=np.float64)
    lo, hi = arm.lower, arm.upper
    out = np.empty((len(p), arm.model.nq))
    res = np.empty(len(p))
    its = np.empty(len(p), dtype=np.int64)
    rot = arm._rot()
    lam2 = options.damping**2
    eye = np.eye(arm.model.nv)
    model, data, ee = arm.model, arm.data, arm.ee_frame
    # revolute and prismatic joints integrate by addition (pin.integrate costs a call per step)
    additive = all(j.shortname().startswith(("JointModelR", "JointModelP")) for j in model.joints[1:])
    lwa = pin.LOCAL_WORLD_ALIGNED
    for k in range(len(p)):
        # The first sample starts from afar (the rest posture) and must also settle in the null
        # space, or the redundant joints would drift during the first samples of the movement.
        first = k == 0
        settling = first  # the first sample pulls in the null space until its steps vanish
        it = 0
        for it in range(options.max_iterations * (50 if first else 1)):
            if it == 0 or settling:
                jac6 = pin.computeFrameJacobian(model, data, q, ee, lwa)  # also places the frame
            else:  # a check after a step: the hand position only, the Jacobian if another step is needed
                pin.forwardKinematics(model, data, q)
                pin.updateFramePlacement(model, data, ee)
                jac6 = None
            err = p[k] - (rot @ data.oMf[ee].translation + arm.base)
            close = np.dot(err, err) < options.tolerance**2
            if close and not settling and it > 0:
                break
            if jac6 is None:
                jac6 = pin.computeFrameJacobian(model, data, q, ee, lwa)
            jac = rot @ jac6[:3]
            pinv = jac.T @ _inv3(jac @ jac.T, lam2)
            dq = pinv @ err
            if settling or it == 0:  # one null-space step per sample: the same pull whatever the iterations
                dq += (eye - pinv @ jac) @ (options.null_gain * (q_rest - q))
            q = np.clip(q + dq if additive else pin.integrate(model, q, dq), lo, hi)
            # Settled: the damped task step and the pull balance; the last task steps close the residual
            # the pull leaves (with the pull in every step it would stay above the tolerance).
            settling = settling and bool(np.linalg.norm(dq) >= 1e-9)
        out[k], res[k], its[k] = q, float(np.linalg.norm(err)), it
    return out, res, its


def _inv3(a: NDArray[np.float64], damping2: float) -> NDArray[np.float64]:
    """``(a + damping2 I)^-1`` of a symmetric 3 x 3 matrix by cofactors (LAPACK's call costs more here)."""
    (a00, a01, a02), (_, a11, a12), (_, _, a22) = a.tolist()
    a00, a11, a22 = a00 + damping2, a11 + damping2, a22 + damping2
    c00, c01, c02 = a11 * a22 - a12 * a12, a02 * a12 - a01 * a22, a01 * a12 - a02 * a11
    c11, c12, c22 = a00 * a22 - a02 * a02, a01 * a02 - a00 * a12, a00 * a11 - a01 * a01
    det = a00 * c00 + a01 * c01 + a02 * c02
    return np.array([[c00, c01, c02], [c01, c11, c12], [c02, c12, c22]], dtype=np.float64) / float(det)


def joint_velocities(
    arm: Arm,
    q: NDArray[np.float64],
    v: NDArray[np.float64],
    null_rate: NDArray[np.float64] | None = None,
    damping: float = 1e-6,
) -> NDArray[np.float64]:
    """Joint velocities ``(n, nv)`` that move the hand with world velocities ``v (n, 3)``: the damped
    pseudo-inverse ``J^+ v``, plus the null-space part of ``null_rate (n, nv)`` (e.g. the finite
    difference of an IK path, whose redundant joints drift towards the rest posture)."""
    out = np.empty((len(q), arm.model.nv))
    eye = np.eye(arm.model.nv)
    for k in range(len(q)):
        jac = arm.jacobian(q[k])
        pinv = jac.T @ np.linalg.inv(jac @ jac.T + damping**2 * np.eye(3))
        out[k] = pinv @ v[k]
        if null_rate is not None:
            out[k] += (eye - pinv @ jac) @ null_rate[k]
    return out


@dataclass(frozen=True)
class LimitUse:
    """Peak joint speeds and accelerations of a timed joint trajectory against the arm's limits.

    Attributes:
        peak_speed: ``(nv,)`` max |qdot|, rad/s. speed_limit: ``(nv,)`` rad/s.
        peak_acceleration: ``(nv,)`` max |qddot|, rad/s^2. acceleration_limit: ``(nv,)`` or None (unknown).
        exceeded: one line per limit exceeded, e.g. ``"joint_2 speed 4.52 rad/s = 2.63x limit at 0.412 s"``.
    """

    peak_speed: NDArray[np.float64]
    speed_limit: NDArray[np.float64]
    peak_acceleration: NDArray[np.float64]
    acceleration_limit: NDArray[np.float64] | None
    exceeded: tuple[str, ...]

    @property
    def worst_speed_ratio(self) -> float:
        return float(np.max(self.peak_speed / self.speed_limit))


def limit_use(
    t: NDArray[np.float64],
    qdot: NDArray[np.float64],
    names: list[str],
    speed_limit: NDArray[np.float64],
    acceleration_limit: NDArray[np.float64] | None = None,
) -> LimitUse:
    """Which joint limits a trajectory sampled at times ``t (n,)`` s with velocities ``qdot (n, nv)`` exceeds.

    Accelerations are the time derivative of ``qdot`` (second-order finite differences).
    """
    qdd = np.gradient(qdot, t, axis=0, edge_order=2) if len(t) > 2 else np.zeros_like(qdot)
    speed, acc = np.abs(qdot), np.abs(qdd)
    peak_v, peak_a = speed.max(axis=0), acc.max(axis=0)
    lines = []
    for j in np.nonzero(peak_v > speed_limit)[0]:
        k = int(np.argmax(speed[:, j]))
        ratio = peak_v[j] / speed_limit[j]
        lines.append(f"{names[j]} speed {peak_v[j]:.2f} rad/s = {ratio:.2f}x limit at {t[k]:.3f} s")
    if acceleration_limit is not None:
        for j in np.nonzero(peak_a > acceleration_limit)[0]:
            k = int(np.argmax(acc[:, j]))
            lines.append(
                f"{names[j]} acceleration {peak_a[j]:.1f} rad/s^2 = {peak_a[j] / acceleration_limit[j]:.2f}x limit "
                f"at {t[k]:.3f} s"
            )
    return LimitUse(peak_v, np.asarray(speed_limit, dtype=np.float64), peak_a,
                    None if acceleration_limit is None else np.asarray(acceleration_limit, dtype=np.float64),
                    tuple(lines))  # fmt: skip
