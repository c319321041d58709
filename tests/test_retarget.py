"""Retargeting designed throws to the default 7-DoF arm with Pinocchio IK."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.core.regression import SynthesisError
from pipeline.domain.demonstrations import Demonstrations
from pipeline.domain.retargeting import RetargetError, RetargetOptions, retarget
from pipeline.retarget import run

pytestmark = pytest.mark.slow


def test_retarget_residual_continuity_and_achieved_goals(tmp_path, demos_1m):
    joint, report, arm = retarget(demos_1m)
    assert len(joint) == len(demos_1m) and not report.rejected
    assert max(r["max_residual_m"] for r in report.rows) < 1e-4  # 0.1 mm
    for q in joint.positions:
        assert np.abs(np.diff(q, axis=0)).max() < 0.1  # no branch flip between samples
    # forward kinematics of the joints reproduces the hand path
    assert np.allclose(arm.fk(joint.positions[3]), demos_1m.positions[3], atol=1e-4)
    # the robot's own movement sends the ball close to the designed goal
    assert np.max(np.linalg.norm(joint.goals - demos_1m.goals, axis=1)) < 0.03
    assert joint.space.is_joint and joint.position_units == ["rad"] * 7
    run_dir = tmp_path / "j"
    demos_1m.write(tmp_path / "d")
    run(tmp_path / "d", run_dir, RetargetOptions())
    back = Demonstrations.read(run_dir)
    assert back.space.robot is not None and back.space.robot.ee_frame == "hand"
    assert "worst IK residual" in (run_dir / "report.md").read_text()


def test_joint_library_carries_its_arm(demos_1m):
    from pipeline.domain.library import BuildOptions, Library

    joint, _, arm = retarget(demos_1m)
    lib = Library.build(joint, BuildOptions(fit="pos"))
    assert lib.frame.kind == "goal_facing" and lib.frame.joint_axis_z == -1.0  # the first joint is vertical
    assert lib.manifest.space.robot is not None and lib.manifest.space.robot.urdf_text.startswith("<?xml")
    again = lib.manifest.space.arm()
    q = joint.positions[0][100]
    assert np.allclose(again.fk(q), arm.fk(q))


def test_unreachable_and_bad_robot(demos_1m):
    far = Demonstrations(**{**demos_1m.__dict__, "positions": [p * 3 for p in demos_1m.positions]})
    with pytest.raises(RetargetError, match="no example could be retargeted: reaches .* beyond the arm's 1.046 m"):
        retarget(far)
    from pipeline.core.kinematics import KinematicsError

    with pytest.raises(KinematicsError, match="no frame named 'tool0'"):
        retarget(demos_1m, RetargetOptions(ee_frame="tool0"))


def test_cli_retarget_then_build(tmp_path, demos_1m):
    from click.testing import CliRunner

    from pipeline.cli import cli

    demos_1m.write(tmp_path / "d")
    res = CliRunner().invoke(cli, ["retarget", str(tmp_path / "d"), "--out", str(tmp_path / "j")])
    assert res.exit_code == 0 and "worst IK residual 0.00" in res.output, res.output
    res = CliRunner().invoke(cli, ["build", str(tmp_path / "j"), "--out", str(tmp_path / "lib"), "--fit", "pos"])
    assert res.exit_code == 0, res.output
    res = CliRunner().invoke(cli, ["retarget", str(tmp_path / "d"), "--out", str(tmp_path / "x"), "--base", "1,2"])
    assert res.exit_code == 2 and "is not X,Y,Z[,YAW]" in res.output


def test_joint_space_mcap_fk_of_joint_states_reproduces_the_hand(tmp_path, demos_1m):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    from pipeline.core.kinematics import Arm
    from pipeline.domain.library import BuildOptions, Library
    from pipeline.domain.synthesis import synthesize
    from pipeline.synthesize import write_mcap

    joint, _, arm = retarget(demos_1m)
    lib = Library.build(joint, BuildOptions(fit="pos"))
    # the designed throws are faster than the arm: refused by default, naming the joint and the ratio
    with pytest.raises(
        SynthesisError, match=r"goal \(3.2, 1.1\): the movement exceeds the arm's limits: joint_1 speed"
    ):
        synthesize(lib, [[3.2, 1.1]])
    mv = synthesize(lib, [[3.2, 1.1]], allow_over_limits=True)[0]
    assert "joint_2 speed" in mv.over_limits and "acceleration" in mv.over_limits
    path = write_mcap(mv, tmp_path / "j.mcap", "lib")
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        msgs: dict[str, list] = {}
        for _, ch, m, dec in reader.iter_decoded_messages():
            msgs.setdefault(ch.topic, []).append((m.log_time, dec))
        urdf = next(a for a in reader.iter_attachments() if a.name == "robot_description.urdf").data
    (tmp_path / "arm.urdf").write_bytes(urdf)
    assert msgs["/robot_description"][0][1].data == urdf.decode()
    static = msgs["/tf_static"][0][1].transforms[0]
    assert (static.header.frame_id, static.child_frame_id) == ("world", "base_link")
    t = static.transform.translation
    again = Arm.load(tmp_path / "arm.urdf", "hand", [t.x, t.y, t.z], arm.yaw, inverted=arm.inverted)
    q = np.array([list(js.position) for _, js in msgs["/synthesized/joint_states"]])
    hand = np.array([[m.pose.position.x, m.pose.position.y, m.pose.position.z] for _, m in msgs["/synthesized/hand"]])
    assert q.shape[1] == 7 and np.max(np.linalg.norm(again.fk(q) - hand, axis=1)) < 1e-4
    assert {tr.child_frame_id for tr in msgs["/tf"][0][1].transforms} >= {"link_1", "link_7"}  # the moving links
    assert {tr.child_frame_id for tr in msgs["/tf_static"][0][1].transforms} >= {"flange", "hand"}  # fixed: once


def test_joint_topics_are_in_the_schema():
    from pipeline.schema import load_schema

    topics = {t["topic"]: t["type"] for t in load_schema("synthesized")["joint_topics"]}
    assert topics["/synthesized/joint_states"] == "sensor_msgs/msg/JointState"
    assert topics["/robot_description"] == "std_msgs/msg/String"


def test_retargeting_tables_keep_every_residual_and_limit(tmp_path, demos_1m):
    from pipeline.io.tables import read_dataset

    demos_1m.write(tmp_path / "d")
    far = Demonstrations(
        **{**demos_1m.__dict__, "positions": [p * (3 if i == 2 else 1) for i, p in enumerate(demos_1m.positions)]}
    )
    far.write(tmp_path / "far")
    joint, report = run(tmp_path / "far", tmp_path / "j", RetargetOptions(acceleration_limits=(50.0,) * 7))
    tabs = read_dataset(tmp_path / "j", "retargeting")
    ex, sm, rej = (tabs[k].to_pydict() for k in ("examples", "samples", "rejected"))
    assert rej["example_id"] == [demos_1m.ids[2]] and "beyond the arm's" in rej["reason"][0]
    assert ex["example_id"] == joint.ids and len(sm["t_s"]) == sum(len(t) for t in joint.times)
    assert max(sm["residual_m"]) == pytest.approx(max(ex["max_residual_m"])) and max(sm["residual_m"]) < 1e-4
    # the designed throws are faster than the iiwa's joints: speed limits are exceeded and listed
    assert all(any("speed" in line for line in lines) for lines in ex["limits_exceeded"])
    assert any("acceleration" in line for lines in ex["limits_exceeded"] for line in lines)
    text = (tmp_path / "j" / "report.md").read_text()
    assert "## Joint limits exceeded" in text and "## Rejected" in text
    assert tabs["examples"].schema.metadata[b"mapping"] == b'{"anchor": null, "scale": 1.0}'
    with pytest.raises(RetargetError, match="7 positive values needed"):
        retarget(demos_1m, RetargetOptions(acceleration_limits=(1.0, 2.0)))


def test_joint_library_is_one_family_in_the_goal_facing_frame(demos_1m):
    """A throw and the same throw turned about the base towards another goal give the same joint
    trajectories once the first joint is turned back: the goal_facing library sees one family."""
    from pipeline.core.frames import TrajectoryFrame
    from pipeline.core.throw_design import ThrowScenario, design_throw

    base = np.array([*demos_1m.base_xy])
    goal = np.array([3.2, 1.1])
    r = goal - base
    c, s = np.cos(0.35), np.sin(0.35)
    turned = base + np.array([c * r[0] - s * r[1], s * r[0] + c * r[1]])
    pair = Demonstrations(**{**demos_1m.__dict__, "goals": np.array([goal, turned])})
    for name in ("ids", "sources", "outcomes"):
        setattr(pair, name, [f"{getattr(demos_1m, name)[0]}_{k}" for k in range(2)])
    throws = [design_throw(g, ThrowScenario()) for g in pair.goals]
    pair.times, pair.positions, pair.velocities = (
        [getattr(t, a) for t in throws] for a in ("t", "position", "velocity")
    )
    pair.durations = np.array([t.duration for t in throws])
    pair.release_times = np.array([t.release_time for t in throws])
    pair.miss_distances = np.zeros(2)
    joint, _, _ = retarget(pair)
    frame = TrajectoryFrame("goal_facing", demos_1m.base_xy, (0, 1), joint_axis_z=-1.0)
    yaw = frame.yaw(joint.goals)
    a, b = (frame.to_local(joint.positions[i], None, yaw[i])[0] for i in range(2))
    assert a.shape == b.shape and np.abs(a - b).max() < 1e-4
    assert np.abs(joint.positions[0][:, 0] - joint.positions[1][:, 0]).min() > 0.3  # in world: turned
