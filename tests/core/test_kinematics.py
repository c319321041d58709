import numpy as np
import pytest

from pipeline.core.kinematics import DEFAULT_URDF, Arm, KinematicsError, ik_path, joint_velocities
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
    with pytest.raises(KinematicsError, match="bad.urdf: not a URDF Pinocchio can read"):
        Arm.load(bad)
    with pytest.raises(KinematicsError, match="cannot read the URDF"):
        Arm.load(tmp_path / "missing.urdf")
    assert DEFAULT_URDF.is_file()
