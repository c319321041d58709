import numpy as np
import pytest

from pipeline.core.frames import FrameError, TrajectoryFrame, rotate_z


def test_goal_facing_round_trip_and_heading():
    f = TrajectoryFrame("goal_facing", (-0.5, 0.1))
    goals = np.array([[3.0, 2.0], [1.2, 0.1]])
    yaw = f.yaw(goals)
    assert yaw[1] == 0.0 and yaw[0] == pytest.approx(np.arctan2(1.9, 3.5))
    p = np.random.default_rng(0).normal(size=(10, 3))
    v = np.random.default_rng(1).normal(size=(10, 3))
    lp, lv = f.to_local(p, v, yaw[0])
    bp, bv = f.to_world(lp, lv, yaw[0])
    assert np.allclose(bp, p) and np.allclose(bv, v)
    # the goal itself lies on +x of the local frame
    g3 = np.array([[3.0, 2.0, 0.3]])
    lg, _ = f.to_local(g3, None, yaw[0])
    assert lg[0, 1] == pytest.approx(0.0) and lg[0, 0] > 0 and lg[0, 2] == 0.3


def test_world_is_identity_and_rotation():
    f = TrajectoryFrame()
    p = np.ones((2, 3))
    assert f.to_local(p, None, 1.0)[0] is p
    assert np.allclose(rotate_z(np.array([1.0, 0.0, 2.0]), np.pi / 2), [0.0, 1.0, 2.0])
    with pytest.raises(FrameError, match="unknown frame 'polar'; choose one of world, goal_facing"):
        TrajectoryFrame("polar")
