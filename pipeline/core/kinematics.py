"""Arm kinematics with Pinocchio: forward kinematics, Jacobians and inverse kinematics along a path.

An :class:`Arm` is a Pinocchio model, the frame of its end effector (the hand) and where its base
sits in ``world`` (translation and yaw). Positions are in ``world`` (m), joint angles in rad.

Inverse kinematics is damped least squares on the frame Jacobian (position task, optionally
orientation), warm-started from the previous sample along a trajectory, with a null-space pull
towards a rest posture (so the redundant seventh degree of freedom is resolved smoothly and the
same way every time) and joint limits enforced by clipping.
"""

from __future__ import annotations

import contextlib
import os
import sys
from collections.abc import Iterator
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pipeline.core.jit import kernel
from pipeline.errors import PipelineError

if TYPE_CHECKING:
    import pinocchio as pin
else:

    class _Pinocchio:
        """``pinocchio``, imported on first use: a fifth of a second that Cartesian work never needs."""

        def __getattr__(self, name: str) -> Any:
            import pinocchio

            return getattr(pinocchio, name)

    pin = _Pinocchio()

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


_AXES = {"JointModelRX": (1.0, 0.0, 0.0), "JointModelRY": (0.0, 1.0, 0.0), "JointModelRZ": (0.0, 0.0, 1.0)}


MAX_URDF_BYTES = 16 << 20
"""A robot's URDF is kilobytes (a few MB with inline meshes); more is no URDF."""
MAX_LINKS = 1000
"""Links a URDF may have: an arm has a dozen, a humanoid about a hundred."""


def check_urdf(text: str, where: str = "URDF") -> None:
    """What Pinocchio would choke on, refused first: too large, not XML, more than :data:`MAX_LINKS`
    links, a joint whose parent or child is no link, a link with two parents, or a cycle."""
    import xml.etree.ElementTree as ET

    if len(text) > MAX_URDF_BYTES:
        raise KinematicsError(f"{where}: {len(text) >> 20} MB, larger than a URDF ({MAX_URDF_BYTES >> 20} MB)")
    try:
        root = ET.fromstring(text)
    except (ET.ParseError, ValueError) as exc:
        raise KinematicsError(f"{where}: not XML ({str(exc)[:80]})") from None
    links = {str(e.get("name")) for e in root.iter("link")}
    if len(links) > MAX_LINKS:
        raise KinematicsError(f"{where}: {len(links)} links, more than a robot has ({MAX_LINKS})")
    parent: dict[str, str] = {}
    for j in root.iter("joint"):
        p, c = j.find("parent"), j.find("child")
        pl, cl = (p.get("link") if p is not None else None), (c.get("link") if c is not None else None)
        if pl not in links or cl not in links:
            raise KinematicsError(f"{where}: joint {j.get('name')!r} joins {pl!r} to {cl!r}, not two links of it")
        if cl in parent:
            raise KinematicsError(f"{where}: link {cl!r} has two parents")
        parent[str(cl)] = str(pl)
    for link in parent:
        seen, n = set(), link
        while n in parent:
            if n in seen:
                raise KinematicsError(f"{where}: its joints make a cycle through link {n!r}")
            seen.add(n)
            n = parent[n]


@contextlib.contextmanager
def _native_stderr_captured() -> Iterator[None]:
    """The process's own stderr (file descriptor 2) sent to a temporary file while native code runs, so
    that a library's log lines (urdfdom's, which echo the URDF) do not reach the user's terminal."""
    import tempfile

    sys.stderr.flush()
    saved = os.dup(2)
    with tempfile.TemporaryFile() as sink:
        os.dup2(sink.fileno(), 2)
        try:
            yield
        finally:
            os.dup2(saved, 2)
            os.close(saved)


@dataclass(frozen=True, eq=False)
class _Chain:
    """The revolute joints of a Pinocchio model as arrays, for forward kinematics and the hand's
    Jacobian of many configurations at once (numpy over the batch, not a Pinocchio call per
    configuration). Built only for models whose every joint is revolute with one coordinate."""

    parents: tuple[int, ...]
    rotations: NDArray[np.float64]  # (nj, 3, 3) joint placements in their parents
    translations: NDArray[np.float64]  # (nj, 3)
    axes: NDArray[np.float64]  # (nj, 3) unit axes in the joint frames
    ee_joint: int
    ee_translation: NDArray[np.float64]  # (3,) hand in its joint's frame

    @cached_property
    def kernel_args(self) -> tuple[Any, ...]:
        """The chain as the compiled kernels take it: parents, placements, axes, hand joint and offset, and
        which joints lie between the root and the hand (the others do not move it)."""
        on_path = np.zeros(len(self.parents), dtype=bool)
        j = self.ee_joint
        while j >= 0:
            on_path[j] = True
            j = self.parents[j]
        parents = np.asarray(self.parents, dtype=np.int64)
        return (parents, self.rotations, self.translations, self.axes, self.ee_joint, self.ee_translation, on_path)

    @staticmethod
    def of(model: pin.Model, ee_frame: int) -> _Chain | None:
        axes = []
        for j in model.joints[1:]:
            name = j.shortname()
            if name in _AXES:
                axes.append(_AXES[name])
            elif name == "JointModelRevoluteUnaligned":
                axis = np.asarray(j.extract().axis, dtype=np.float64)
                axes.append(tuple(axis / np.linalg.norm(axis)))
            else:
                return None
        placements = list(model.jointPlacements)[1:]
        frame = model.frames[ee_frame]
        return _Chain(
            tuple(int(model.parents[i]) - 1 for i in range(1, model.njoints)),
            np.array([pl.rotation for pl in placements], dtype=np.float64).reshape(-1, 3, 3),
            np.array([pl.translation for pl in placements], dtype=np.float64).reshape(-1, 3),
            np.array(axes, dtype=np.float64).reshape(-1, 3),
            int(frame.parentJoint) - 1,
            np.asarray(frame.placement.translation, dtype=np.float64).copy(),
        )

    def hand(self, q: NDArray[np.float64], jacobian: bool) -> tuple[NDArray[np.float64], NDArray[np.float64] | None]:
        """Hand positions ``(n, 3)`` in the model's root frame for ``q (n, nq)``, and (``jacobian``) the
        linear Jacobians ``(n, 3, nv)`` (Pinocchio's LOCAL_WORLD_ALIGNED rows)."""
        qq = np.ascontiguousarray(q, dtype=np.float64)
        hands = np.empty((len(qq), 3))
        jacs = np.empty((len(qq), 3, len(self.parents)))
        _chain_many(*self.kernel_args, qq, hands, jacs)  # type: ignore[call-arg]  # numba types the call at run time
        return hands, jacs if jacobian else None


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
        check_urdf(text, where)
        try:
            with _native_stderr_captured():  # urdfdom logs to the process's stderr, URDF text included
                model = pin.buildModelFromXML(text)
        except (RuntimeError, ValueError) as exc:
            raise KinematicsError(f"{path}: not a URDF Pinocchio can read ({str(exc)[:120]})") from exc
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

    @cached_property
    def _chain(self) -> _Chain | None:
        return _Chain.of(self.model, self.ee_frame)

    def stepwise(self) -> Arm:
        """The same arm computing every step with Pinocchio calls, as arms that are not revolute chains
        do (the reference the compiled chain is compared with)."""
        other = Arm.from_text(self.urdf, self.ee_name, self.base, self.yaw, self.rest, self.inverted)
        other.__dict__["_chain"] = None  # the cached property, decided: no compiled chain
        return other

    def fk(self, q: ArrayLike) -> NDArray[np.float64]:
        """Hand positions in world ``(n, 3)`` for joint angles ``(n, nq)``."""
        qq = np.atleast_2d(np.asarray(q, dtype=np.float64))
        rot = self._rot()
        if self._chain is not None:
            return np.asarray(self._chain.hand(qq, False)[0] @ rot.T + self.base)
        out = np.empty((len(qq), 3))
        for k, qk in enumerate(qq):
            pin.framesForwardKinematics(self.model, self.data, qk)
            out[k] = rot @ self.data.oMf[self.ee_frame].translation + self.base
        return out

    def jacobians(self, q: ArrayLike) -> NDArray[np.float64]:
        """Linear velocity Jacobians of the hand in world ``(n, 3, nv)`` for joint angles ``(n, nq)``."""
        qq = np.atleast_2d(np.asarray(q, dtype=np.float64))
        if self._chain is not None:
            jac = self._chain.hand(qq, True)[1]
            assert jac is not None
            return np.asarray(self._rot() @ jac)
        return np.array([self.jacobian(qk) for qk in qq]).reshape(len(qq), 3, self.model.nv)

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

    def _body_links(self) -> list[tuple[int, int]]:
        """``(frame, parent frame)`` of every link below the root: body frames and their nearest body
        ancestor (the root link, placed in world by the static base transform, has none)."""
        frames = self.model.frames
        out = []
        for i, f in enumerate(frames):
            if f.type != pin.FrameType.BODY:
                continue
            parent = f.parentFrame
            while parent and frames[parent].type != pin.FrameType.BODY:
                parent = frames[parent].parentFrame
            if frames[parent].type == pin.FrameType.BODY and parent != i:
                out.append((i, parent))
        return out

    def link_poses(self, q: ArrayLike) -> list[tuple[str, str, NDArray[np.float64], NDArray[np.float64]]]:
        """``(parent link, child link, translation, quaternion xyzw)`` of every link below the root, for ``/tf``."""
        pin.framesForwardKinematics(self.model, self.data, np.asarray(q, dtype=np.float64))
        frames = self.model.frames
        out = []
        for i, parent in self._body_links():
            rel = self.data.oMf[parent].inverse() * self.data.oMf[i]
            quat = pin.Quaternion(rel.rotation)
            out.append(
                (frames[parent].name, frames[i].name, np.array(rel.translation),
                 np.array([quat.x, quat.y, quat.z, quat.w]))
            )  # fmt: skip
        return out

    def fixed_links(self) -> frozenset[str]:
        """The links of :meth:`link_poses` fixed to their parent link (no joint moves between them): their
        transforms are constant, for ``/tf_static``."""
        frames = self.model.frames
        return frozenset(
            frames[i].name for i, p in self._body_links() if frames[i].parentJoint == frames[p].parentJoint
        )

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
        dd = np.atleast_2d(np.asarray(qdot, dtype=np.float64))
        return np.asarray(np.einsum("nij,nj->ni", self.jacobians(q), dd))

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

    At the first sample, damped steps with a null-space pull towards the rest posture until the steps
    vanish (up to 50x the iteration cap), then task steps until the residual is below the tolerance; at
    every later sample one step with the pull, then task steps. Arms of revolute joints run a compiled
    kernel on the kinematic chain taken from the Pinocchio model (the same steps, to rounding); other
    models call Pinocchio per step.
    """
    p = np.atleast_2d(np.asarray(targets, dtype=np.float64))
    q_rest = np.asarray(arm.rest if rest is None else rest, dtype=np.float64)
    q = np.array(q_rest if q0 is None else q0, dtype=np.float64)
    chain = arm._chain
    if chain is not None:
        p_root = np.ascontiguousarray((p - arm.base) @ arm._rot())  # the damped step is the same in any rotated frame
        out, res, its = np.empty((len(p), arm.model.nq)), np.empty(len(p)), np.empty(len(p), dtype=np.int64)
        _ik_chain(*chain.kernel_args, p_root, q, q_rest, arm.lower, arm.upper, options.damping**2,  # type: ignore[call-arg]
                  options.tolerance**2, options.null_gain, options.max_iterations, out, res, its)  # fmt: skip
        return out, res, its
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


@kernel(cache=True, error_model="numpy")
def _chain_hand(  # pragma: no cover - compiled
    parents: NDArray[np.int64],
    rotations: NDArray[np.float64],
    translations: NDArray[np.float64],
    axes: NDArray[np.float64],
    ee_joint: int,
    ee_translation: NDArray[np.float64],
    on_path: NDArray[np.bool_],
    q: NDArray[np.float64],
    rots: NDArray[np.float64],
    origins: NDArray[np.float64],
    z: NDArray[np.float64],
    hand: NDArray[np.float64],
    jac: NDArray[np.float64],
) -> None:
    """Forward kinematics of one configuration: the hand (root frame) into ``hand`` and its linear
    Jacobian into ``jac (3, nv)``; ``rots``, ``origins``, ``z`` are work arrays ``(nj, 3, 3)``, ``(nj, 3)``."""
    nj = parents.size
    rf = np.empty((3, 3))  # each joint's frame, and its rotation by q
    rq = np.empty((3, 3))
    for i in range(nj):
        par = parents[i]
        for r in range(3):
            for c in range(3):
                acc = 0.0
                for m in range(3):
                    acc += (rots[par, r, m] if par >= 0 else (1.0 if r == m else 0.0)) * rotations[i, m, c]
                rf[r, c] = acc
        for r in range(3):
            acc = origins[par, r] if par >= 0 else 0.0
            for m in range(3):
                acc += (rots[par, r, m] if par >= 0 else (1.0 if r == m else 0.0)) * translations[i, m]
            origins[i, r] = acc
        ax, ay, az = axes[i, 0], axes[i, 1], axes[i, 2]
        for r in range(3):
            z[i, r] = rf[r, 0] * ax + rf[r, 1] * ay + rf[r, 2] * az
        c, s_ = np.cos(q[i]), np.sin(q[i])
        t = 1.0 - c
        # Rodrigues: rotation by q about the unit axis
        rq[0, 0], rq[0, 1], rq[0, 2] = c + t * ax * ax, t * ax * ay - s_ * az, t * ax * az + s_ * ay
        rq[1, 0], rq[1, 1], rq[1, 2] = t * ax * ay + s_ * az, c + t * ay * ay, t * ay * az - s_ * ax
        rq[2, 0], rq[2, 1], rq[2, 2] = t * ax * az - s_ * ay, t * ay * az + s_ * ax, c + t * az * az
        for r in range(3):
            for cc in range(3):
                rots[i, r, cc] = rf[r, 0] * rq[0, cc] + rf[r, 1] * rq[1, cc] + rf[r, 2] * rq[2, cc]
    for r in range(3):
        acc = origins[ee_joint, r]
        for m in range(3):
            acc += rots[ee_joint, r, m] * ee_translation[m]
        hand[r] = acc
    for i in range(nj):
        if on_path[i]:
            dx, dy, dz = hand[0] - origins[i, 0], hand[1] - origins[i, 1], hand[2] - origins[i, 2]
            jac[0, i] = z[i, 1] * dz - z[i, 2] * dy
            jac[1, i] = z[i, 2] * dx - z[i, 0] * dz
            jac[2, i] = z[i, 0] * dy - z[i, 1] * dx
        else:
            jac[0, i] = jac[1, i] = jac[2, i] = 0.0


@kernel(
    cache=True,
    error_model="numpy",
    aot="void(i8[::1], f8[:, :, ::1], f8[:, ::1], f8[:, ::1], i8, f8[::1], b1[::1], f8[:, ::1], f8[:, ::1], "
    "f8[:, :, ::1])",
)
def _chain_many(  # pragma: no cover - compiled
    parents: NDArray[np.int64],
    rotations: NDArray[np.float64],
    translations: NDArray[np.float64],
    axes: NDArray[np.float64],
    ee_joint: int,
    ee_translation: NDArray[np.float64],
    on_path: NDArray[np.bool_],
    q: NDArray[np.float64],
    hands: NDArray[np.float64],
    jacs: NDArray[np.float64],
) -> None:
    nj = parents.size
    rots = np.empty((nj, 3, 3))
    origins = np.empty((nj, 3))
    z = np.empty((nj, 3))
    for k in range(q.shape[0]):
        _chain_hand(parents, rotations, translations, axes, ee_joint, ee_translation, on_path, q[k],
                    rots, origins, z, hands[k], jacs[k])  # fmt: skip


@kernel(cache=True, error_model="numpy")
def _ik_chain(  # pragma: no cover - compiled
    parents: NDArray[np.int64],
    rotations: NDArray[np.float64],
    translations: NDArray[np.float64],
    axes: NDArray[np.float64],
    ee_joint: int,
    ee_translation: NDArray[np.float64],
    on_path: NDArray[np.bool_],
    targets: NDArray[np.float64],
    q0: NDArray[np.float64],
    rest: NDArray[np.float64],
    lo: NDArray[np.float64],
    hi: NDArray[np.float64],
    lam2: float,
    tol2: float,
    null_gain: float,
    max_iterations: int,
    out: NDArray[np.float64],
    res: NDArray[np.float64],
    its: NDArray[np.int64],
) -> None:
    """:func:`ik_path` on a chain of revolute joints: targets ``(n, 3)`` in the root frame."""
    nj = parents.size
    rots = np.empty((nj, 3, 3))
    origins = np.empty((nj, 3))
    z = np.empty((nj, 3))
    hand = np.empty(3)
    jac = np.empty((3, nj))
    pinv = np.empty((nj, 3))
    dq = np.empty(nj)
    q = q0.copy()
    err = np.empty(3)
    for k in range(targets.shape[0]):
        first = k == 0
        settling = first
        it = 0
        e2 = 0.0
        for it in range(max_iterations * (50 if first else 1)):
            _chain_hand(parents, rotations, translations, axes, ee_joint, ee_translation, on_path, q,
                        rots, origins, z, hand, jac)  # fmt: skip
            e2 = 0.0
            for r in range(3):
                err[r] = targets[k, r] - hand[r]
                e2 += err[r] * err[r]
            if e2 < tol2 and not settling and it > 0:
                break
            # (J J^T + lam2 I)^-1 by cofactors, then J^+ = J^T (J J^T + lam2 I)^-1
            a00 = lam2
            a01 = a02 = a11 = a12 = a22 = 0.0
            a11 += lam2
            a22 += lam2
            for j in range(nj):
                a00 += jac[0, j] * jac[0, j]
                a01 += jac[0, j] * jac[1, j]
                a02 += jac[0, j] * jac[2, j]
                a11 += jac[1, j] * jac[1, j]
                a12 += jac[1, j] * jac[2, j]
                a22 += jac[2, j] * jac[2, j]
            c00, c01, c02 = a11 * a22 - a12 * a12, a02 * a12 - a01 * a22, a01 * a12 - a02 * a11
            c11, c12, c22 = a00 * a22 - a02 * a02, a01 * a02 - a00 * a12, a00 * a11 - a01 * a01
            det = a00 * c00 + a01 * c01 + a02 * c02
            for j in range(nj):
                j0, j1, j2 = jac[0, j], jac[1, j], jac[2, j]
                pinv[j, 0] = (j0 * c00 + j1 * c01 + j2 * c02) / det
                pinv[j, 1] = (j0 * c01 + j1 * c11 + j2 * c12) / det
                pinv[j, 2] = (j0 * c02 + j1 * c12 + j2 * c22) / det
                dq[j] = pinv[j, 0] * err[0] + pinv[j, 1] * err[1] + pinv[j, 2] * err[2]
            if settling or it == 0:  # one null-space step per sample: the same pull whatever the iterations
                jv0 = jv1 = jv2 = 0.0
                for j in range(nj):
                    v = null_gain * (rest[j] - q[j])
                    jv0 += jac[0, j] * v
                    jv1 += jac[1, j] * v
                    jv2 += jac[2, j] * v
                for j in range(nj):
                    v = null_gain * (rest[j] - q[j])
                    dq[j] += v - (pinv[j, 0] * jv0 + pinv[j, 1] * jv1 + pinv[j, 2] * jv2)
            step2 = 0.0
            for j in range(nj):
                q[j] = min(max(q[j] + dq[j], lo[j]), hi[j])
                step2 += dq[j] * dq[j]
            # Settled: the damped task step and the pull balance; the last task steps close the residual
            # the pull leaves (with the pull in every step it would stay above the tolerance).
            settling = settling and step2 >= 1e-18
        for j in range(nj):
            out[k, j] = q[j]
        res[k] = np.sqrt(e2)
        its[k] = it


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
    jac = arm.jacobians(q)  # (n, 3, nv)
    jt = jac.transpose(0, 2, 1)
    pinv = jt @ np.linalg.inv(jac @ jt + damping**2 * np.eye(3))
    out = np.einsum("nij,nj->ni", pinv, np.asarray(v, dtype=np.float64))
    if null_rate is not None:
        r = np.asarray(null_rate, dtype=np.float64)
        out += r - np.einsum("nij,nj->ni", pinv, np.einsum("nij,nj->ni", jac, r))
    return np.asarray(out)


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
