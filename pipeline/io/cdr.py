"""Bulk CDR (ROS 2, little-endian) encoding of fixed-layout messages with numpy.

A message whose strings are the same in every sample (a frame id) has one byte layout; the numbers
of ``n`` samples are written into an ``(n, size)`` byte array through strided views, in one pass per
field, instead of one Python object and one serializer call per message. The layouts follow the CDR
rules ``rosbags`` applies (4-byte encapsulation header, each primitive aligned to its size from the
start of the payload); the tests hold the bytes equal to ``rosbags``' own serialization.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

__all__ = ["point_stamped", "pose_stamped", "tf_message", "twist_stamped"]

_ENCAPSULATION = b"\x00\x01\x00\x00"  # CDR_LE


@dataclass
class _Layout:
    """Byte layout of one message: constant bytes, and where each numeric field goes."""

    const: bytearray = field(default_factory=bytearray)
    fields: dict[str, tuple[int, str, int]] = field(default_factory=dict)  # name -> (offset, dtype, count)

    def _align(self, size: int) -> None:
        self.const += b"\x00" * ((-len(self.const)) % size)

    def number(self, name: str, dtype: str, count: int = 1) -> None:
        size = np.dtype(dtype).itemsize
        self._align(size)
        self.fields[name] = (len(self.const), dtype, count)
        self.const += b"\x00" * (size * count)

    def u32(self, value: int) -> None:
        self._align(4)
        self.const += np.uint32(value).tobytes()

    def string(self, text: str) -> None:
        data = text.encode("utf-8") + b"\x00"
        self.u32(len(data))
        self.const += data

    def header(self, frame_id: str) -> None:
        self.number("sec", "<i4")
        self.number("nanosec", "<u4")
        self.string(frame_id)

    def encode(self, n: int, values: dict[str, NDArray[np.generic]]) -> list[bytes]:
        buf = np.empty((n, len(_ENCAPSULATION) + len(self.const)), dtype=np.uint8)
        buf[:, : len(_ENCAPSULATION)] = np.frombuffer(_ENCAPSULATION, dtype=np.uint8)
        buf[:, len(_ENCAPSULATION) :] = np.frombuffer(bytes(self.const), dtype=np.uint8)
        for name, (off, dtype, count) in self.fields.items():
            start = len(_ENCAPSULATION) + off
            size = np.dtype(dtype).itemsize * count
            col = np.ascontiguousarray(np.asarray(values[name], dtype=dtype).reshape(n, count))
            buf[:, start : start + size] = col.view(np.uint8).reshape(n, size)
        return [row.tobytes() for row in buf]


def _stamps(stamps_ns: NDArray[np.int64]) -> dict[str, NDArray[np.generic]]:
    ns = np.asarray(stamps_ns, dtype=np.int64)
    return {"sec": ns // 1_000_000_000, "nanosec": ns % 1_000_000_000}


def point_stamped(stamps_ns: NDArray[np.int64], frame_id: str, points: NDArray[np.float64]) -> list[bytes]:
    """``geometry_msgs/PointStamped`` of ``points (n, 3)`` at ``stamps_ns (n,)``."""
    lay = _Layout()
    lay.header(frame_id)
    lay.number("point", "<f8", 3)
    return lay.encode(len(points), {**_stamps(stamps_ns), "point": points})


def pose_stamped(stamps_ns: NDArray[np.int64], frame_id: str, positions: NDArray[np.float64]) -> list[bytes]:
    """``geometry_msgs/PoseStamped`` of ``positions (n, 3)`` with identity orientation."""
    lay = _Layout()
    lay.header(frame_id)
    lay.number("pose", "<f8", 7)
    n = len(positions)
    pose = np.column_stack([positions, np.zeros((n, 3)), np.ones(n)])
    return lay.encode(n, {**_stamps(stamps_ns), "pose": pose})


def twist_stamped(stamps_ns: NDArray[np.int64], frame_id: str, linear: NDArray[np.float64]) -> list[bytes]:
    """``geometry_msgs/TwistStamped`` of ``linear (n, 3)`` velocities, angular zero."""
    lay = _Layout()
    lay.header(frame_id)
    lay.number("twist", "<f8", 6)
    n = len(linear)
    return lay.encode(n, {**_stamps(stamps_ns), "twist": np.column_stack([linear, np.zeros((n, 3))])})


def tf_message(stamps_ns: NDArray[np.int64], parent: str, child: str, translations: NDArray[np.float64]) -> list[bytes]:
    """``tf2_msgs/TFMessage`` with one transform ``parent -> child`` per sample: ``translations (n, 3)``,
    identity rotation."""
    lay = _Layout()
    lay.u32(1)
    lay.header(parent)
    lay.string(child)
    lay.number("transform", "<f8", 7)
    n = len(translations)
    tr = np.column_stack([translations, np.zeros((n, 3)), np.ones(n)])
    return lay.encode(n, {**_stamps(stamps_ns), "transform": tr})
