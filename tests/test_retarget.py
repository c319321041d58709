"""Retargeting designed throws to the default 7-DoF arm with Pinocchio IK."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.demonstrations import Demonstrations
from pipeline.retarget import RetargetError, RetargetOptions, retarget, run
from pipeline.synthesize import library_arm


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
    assert joint.space == "joint" and joint.position_units == ["rad"] * 7
    run_dir = tmp_path / "j"
    demos_1m.write(tmp_path / "d")
    run(tmp_path / "d", run_dir, RetargetOptions())
    back = Demonstrations.read(run_dir)
    assert back.robot is not None and back.robot["ee_frame"] == "hand"
    assert "worst IK residual" in (run_dir / "report.md").read_text()


def test_joint_library_carries_its_arm(demos_1m):
    from pipeline.build import BuildOptions, build_library

    joint, _, arm = retarget(demos_1m)
    lib = build_library(joint, BuildOptions(fit="pos"))
    assert lib.frame.kind == "goal_facing" and lib.frame.joint_axis_z == -1.0  # the first joint is vertical
    assert lib.manifest["robot"]["urdf_text"].startswith("<?xml")
    again = library_arm(lib)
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

    from pipeline.build import BuildOptions, build_library
    from pipeline.core.kinematics import Arm
    from pipeline.synthesize import synthesize, write_mcap

    joint, _, arm = retarget(demos_1m)
    lib = build_library(joint, BuildOptions(fit="pos"))
    path = write_mcap(synthesize(lib, [[3.2, 1.1]])[0], tmp_path / "j.mcap", "lib")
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
    assert {tr.child_frame_id for tr in msgs["/tf"][0][1].transforms} >= {"link_1", "link_7", "hand"}


def test_joint_topics_are_in_the_schema():
    from pipeline.schema import load_schema

    topics = {t["topic"]: t["type"] for t in load_schema("synthesized")["joint_topics"]}
    assert topics["/synthesized/joint_states"] == "sensor_msgs/msg/JointState"
    assert topics["/robot_description"] == "std_msgs/msg/String"
