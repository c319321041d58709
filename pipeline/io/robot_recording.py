"""Write a simulated robot session as the robot would log it: an MCAP (ROS 2) with the arm's
``sensor_msgs/JointState`` at the controller rate, the ball seen by a tracking system as
``geometry_msgs/PointStamped``, the basket at 10 Hz, and the gripper opening as ``std_msgs/Empty``
on ``/gripper/open`` (no header: its log time is the release)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from pipeline.io import mcap_writer as mw

EPOCH_NS = 1_700_000_000_000_000_000
WORLD_FRAME = "world"
URDF_NAME = "arm7.urdf"
LIMITS_NAME = "arm7_limits.yaml"

TOPIC_MAP = f"""# Topic map for robot sessions written by `pipeline simulate --as-recording --format robot`:
# the arm's own joint log; the hand is the forward kinematics of [robot].
world_frame = "{WORLD_FRAME}"

[joints]
topic = "/joint_states"

[robot]
urdf = "{URDF_NAME}"
ee_frame = "{{ee_frame}}"
base = [{{base}}]
yaw = {{yaw}}
inverted = {{inverted}}
limits = "{LIMITS_NAME}"    # ros2_control joint_limits.yaml: velocity and acceleration limits

[ball]
topic = "/ball/position"

[target]
topic = "/basket/position"

[release]
topic = "/gripper/open"
"""


def write_robot_mcap(
    path: Path,
    t: NDArray[np.float64],
    names: list[str],
    q: NDArray[np.float64],
    qd: NDArray[np.float64],
    ball: NDArray[np.float64],
    basket_t: NDArray[np.float64],
    basket: NDArray[np.float64],
    releases: NDArray[np.float64],
) -> Path:
    """One robot session: joints ``(n, J)`` and velocities at times ``t (n,)`` s, the ball ``(n, 3)``
    (NaN where not seen), the basket ``(k, 3)`` at ``basket_t``, and the release times, s."""
    T = mw.typestore().types
    ns = EPOCH_NS + np.round(t * 1e9).astype(np.int64)
    with mw.Ros2McapWriter(path) as w:
        ch_js = w.channel("/joint_states", "sensor_msgs/msg/JointState")
        ch_ball = w.channel("/ball/position", "geometry_msgs/msg/PointStamped")
        ch_basket = w.channel("/basket/position", "geometry_msgs/msg/PointStamped")
        ch_open = w.channel("/gripper/open", "std_msgs/msg/Empty")
        events: list[tuple[int, int, Any]] = []
        for k in range(len(t)):
            msg = T["sensor_msgs/msg/JointState"](
                header=mw.header(int(ns[k]), ""), name=list(names), position=q[k].astype(np.float64),
                velocity=qd[k].astype(np.float64), effort=np.zeros(0),
            )  # fmt: skip
            events.append((int(ns[k]), ch_js, msg))
            if np.isfinite(ball[k, 0]):
                events.append((int(ns[k]), ch_ball, mw.point_stamped(int(ns[k]), WORLD_FRAME, ball[k])))
        for tb, pb in zip(basket_t, basket, strict=True):
            tn = EPOCH_NS + round(float(tb) * 1e9)
            events.append((tn, ch_basket, mw.point_stamped(tn, WORLD_FRAME, pb)))
        for tr in releases:
            tn = EPOCH_NS + round(float(tr) * 1e9)
            events.append((tn, ch_open, T["std_msgs/msg/Empty"]()))
        for tn, ch, msg in sorted(events, key=lambda e: e[0]):
            w.write(ch, msg, tn)
    return path
