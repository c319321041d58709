"""ROS recordings: MCAP (ROS 2, ROS 1 and JSON messages), ROS 1 bags and ROS 2 bag folders.

``recording`` opens a file by its magic bytes and passes over its messages (``mcap``, ``rosbags``), or over
an intact, indexed file in bulk (``bulk``, decoding the fixed layouts of TF, PointStamped, PoseStamped and
JointState with numpy views, ``fastmsg`` the rest); ``messages`` takes the fields a role needs from a
decoded message. The rules are in ``pipeline/io/FORMATS.md``.
"""

from __future__ import annotations

from pipeline.io.ros.recording import RawMessage, Recording, RecordingError, detect_format, scan, stamp_ns

__all__ = ["RawMessage", "Recording", "RecordingError", "detect_format", "scan", "stamp_ns"]
