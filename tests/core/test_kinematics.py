import numpy as np
import pytest

from pipeline.core.kinematics import DEFAULT_MOUNT_YAW, DEFAULT_URDF, Arm, KinematicsError, ik_path, joint_velocities
from pipeline.core.throw_design import ThrowScenario, design_throw

SC = ThrowScenario()


@pytest.fixture(scope="module")
def arm():
    return Arm.load(base=SC.shoulder + np.array([0.0, 0.0, 0.36]), inverted=True)


def test_model_and_reach(arm):
    assert arm.model.nq == 7 and arm.joint_names == [f"joint_{i}" for i in range(1, 8)]
    shoulder, length = arm.reach()
    assert shoulder == pytest.approx(SC.shoulder) and length == pytest.approx(1.046)
    # hung upside down, the zero posture points the arm straight down from its base
    assert arm.fk(np.zeros(7))[0] == pytest.approx(SC.shoulder + np.array([0.0, 0.0, 0.36 - 1.406]))


def test_jacobian_matches_finite_differences(arm):
    q = np.array([0.2, 0.4, -0.3, -1.0, 0.5, 0.3, 0.1])
    h = 1e-7
    fd = np.column_stack([(arm.fk(q + h * e)[0] - arm.fk(q - h * e)[0]) / (2 * h) for e in np.eye(7)])
    assert np.allclose(arm.jacobian(q), fd, atol=1e-6)
    v = arm.hand_velocity(q, np.ones(7))[0]
    qd = joint_velocities(arm, q[None], v[None])[0]
    assert np.allclose(arm.jacobian(q) @ qd, v, atol=1e-6)


def test_ik_tracks_a_designed_throw_continuously(arm):
    th = design_throw([3.2, 1.1], SC)
    q, res, its = ik_path(arm, th.position)
    assert res.max() < 1e-4  # 0.1 mm
    assert np.abs(np.diff(q, axis=0)).max() < 0.1  # no branch flip between 2 ms samples
    assert np.allclose(arm.fk(q), th.position, atol=1e-4)
    assert np.all(q >= arm.lower - 1e-12) and np.all(q <= arm.upper + 1e-12)


def test_bad_models(tmp_path):
    with pytest.raises(KinematicsError, match="no frame named 'gripper'"):
        Arm.load(ee_frame="gripper")
    bad = tmp_path / "bad.urdf"
    bad.write_text("<robot>")
    with pytest.raises(KinematicsError, match="bad.urdf: not (XML|a URDF Pinocchio can read)"):
        Arm.load(bad)
    with pytest.raises(KinematicsError, match="cannot read the URDF"):
        Arm.load(tmp_path / "missing.urdf")
    assert DEFAULT_URDF.is_file()


def test_ik_with_turned_rest_is_the_turned_ik(arm):
    """A throw turned about the base by the first joint's axis is solved as the same joints with the
    first one offset, when the null space pulls towards the rest posture turned with it."""
    from pipeline.core.frames import rotate_z

    arm = Arm.load(base=arm.base, yaw=DEFAULT_MOUNT_YAW, inverted=True)  # the default mount
    th = design_throw([3.2, 0.1], SC)  # straight ahead of the base (y = 0.1)
    turn = 0.4
    base = np.array([arm.base[0], arm.base[1], 0.0])
    turned = rotate_z(th.position - base, turn) + base
    assert arm.vertical_first_joint() == -1.0  # hung upside down: joint 1 turns about world -z
    q, _, _ = ik_path(arm, th.position, rest=arm.rest_towards(0.0, 0.0))
    qt, res, _ = ik_path(arm, turned, rest=arm.rest_towards(turn, 0.0))
    assert res.max() < 1e-4
    assert np.allclose(qt[:, 0], q[:, 0] - turn, atol=1e-5)
    assert np.allclose(qt[:, 1:], q[:, 1:], atol=1e-5)
    # without the turned rest the redundancy is resolved differently for the turned throw
    qf, _, _ = ik_path(arm, turned)
    assert np.abs(qf[:, 1:] - q[:, 1:]).max() > 1e-2


def test_limit_use_reports_every_exceeded_limit():
    from pipeline.core.kinematics import limit_use

    t = np.linspace(0.0, 1.0, 1001)
    qd = np.column_stack([2.0 * np.sin(np.pi * t), 0.5 * t**2])  # joint a peaks at 2 rad/s at 0.5 s
    use = limit_use(t, qd, ["a", "b"], np.array([1.0, 1.0]), np.array([100.0, 0.1]))
    assert use.peak_speed == pytest.approx([2.0, 0.5], abs=1e-6)
    assert use.peak_acceleration == pytest.approx([2 * np.pi, 1.0], rel=1e-4)
    assert use.worst_speed_ratio == pytest.approx(2.0, abs=1e-6)
    assert use.exceeded == (
        "a speed 2.00 rad/s = 2.00x limit at 0.500 s",
        "b acceleration 1.0 rad/s^2 = 10.00x limit at 1.000 s",
    )
    assert limit_use(t, qd, ["a", "b"], np.array([3.0, 3.0])).exceeded == ()


@pytest.mark.parametrize(("yaw", "inverted"), [(0.0, True), (0.8, False)])
def test_chain_kinematics_match_pinocchio(yaw, inverted):
    arm = Arm.load(base=(0.3, -0.2, 1.5), yaw=yaw, inverted=inverted)
    ref = arm.stepwise()
    rng = np.random.default_rng(3)
    q = rng.uniform(arm.lower, arm.upper, (50, 7))
    qd = rng.normal(size=(50, 7))
    assert np.allclose(arm.fk(q), ref.fk(q), atol=1e-13)
    assert np.allclose(arm.jacobians(q), ref.jacobians(q), atol=1e-13)
    assert np.allclose(arm.hand_velocity(q, qd), ref.hand_velocity(q, qd), atol=1e-12)
    v = rng.normal(size=(50, 3))
    ours, theirs = joint_velocities(arm, q, v, qd), joint_velocities(ref, q, v, qd)
    # the same 3 x 3 solve on Jacobians equal to rounding: within 7 eps cond(J J^T) of the result (norm-wise)
    jac = arm.jacobians(q)
    cond = np.linalg.cond(jac @ jac.transpose(0, 2, 1))
    tol = 2 * 7 * np.finfo(float).eps * cond * (np.linalg.norm(ours, axis=1) + np.linalg.norm(qd, axis=1))
    assert np.all(np.linalg.norm(ours - theirs, axis=1) <= tol) and tol.max() < 1e-6


def test_compiled_ik_takes_the_same_steps_as_pinocchio(arm):
    th = design_throw([2.6, 0.7], SC)
    q, res, its = ik_path(arm, th.position[::5])
    q_ref, res_ref, its_ref = ik_path(arm.stepwise(), th.position[::5])
    assert np.array_equal(its, its_ref)
    assert res.max() < 1e-6 and res_ref.max() < 1e-6
    # the same steps: each adds at most 7 eps cond(J J^T) of the angles in rounding (norm-wise, per sample)
    jac = arm.jacobians(q)
    cond = np.linalg.cond(jac @ jac.transpose(0, 2, 1))
    tol = 2 * 7 * np.finfo(float).eps * cond * np.linalg.norm(q, axis=1) * np.maximum(its, 1)
    assert np.all(np.linalg.norm(q - q_ref, axis=1) <= tol) and tol.max() < 1e-9


def test_urdfs_pinocchio_would_choke_on_are_refused_first():
    from pipeline.core.kinematics import Arm, KinematicsError

    chain = "".join(f'<link name="l{i}"/>' for i in range(100_001)) + "".join(
        f'<joint name="j{i}" type="fixed"><parent link="l{i}"/><child link="l{i + 1}"/></joint>' for i in range(100_000)
    )
    with pytest.raises(KinematicsError, match=r"arm\.urdf: 100001 links, more than a robot has \(1000\)"):
        Arm.from_text(f'<robot name="r">{chain}</robot>', where="arm.urdf")  # a segfault in Pinocchio before
    cycle = ('<robot name="r"><link name="a"/><link name="b"/>'
             '<joint name="j1" type="fixed"><parent link="a"/><child link="b"/></joint>'
             '<joint name="j2" type="fixed"><parent link="b"/><child link="a"/></joint></robot>')  # fmt: skip
    with pytest.raises(KinematicsError, match="cycle|two parents"):
        Arm.from_text(cycle, where="arm.urdf")
    with pytest.raises(KinematicsError, match=r"arm\.urdf: not XML"):
        Arm.from_text("<robot", where="arm.urdf")
    # a billion laughs: nine levels of ten entities, 1e10 characters from 1 kB, refused by expat's limit
    laughs = '<?xml version="1.0"?><!DOCTYPE r [<!ENTITY a "aaaaaaaaaa">' + "".join(
        f'<!ENTITY {chr(98 + i)} "{("&" + chr(97 + i) + ";") * 10}">' for i in range(9)
    )
    with pytest.raises(KinematicsError, match=r"arm\.urdf: not XML \(limit on input amplification"):
        Arm.from_text(laughs + ']><robot name="&j;"><link name="x"/></robot>', where="arm.urdf")
