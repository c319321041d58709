"""Bulk CDR (ROS 2, little-endian) encoding of fixed-layout messages with numpy.

A message whose strings are the same in every sample (a frame id) has one byte layout; the numbers
of ``n`` samples are written into an ``(n, size)`` byte array through strided views, in one pass per
field, instead of one Python object and one serializer call per message. The layouts follow the CDR
rules ``rosbags`` applies (4-byte encapsulation header, each primitive aligned to its size from the
start of the payload); the tests hold the bytes equal to ``rosbags``' own serialization.
"""

from __future__ import annotations

import functools
import struct
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from typing import overload

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "CYLINDER",
    "LINE_STRIP",
    "SPHERE",
    "Encoded",
    "Marker",
    "marker_array",
    "point_stamped",
    "pose_stamped",
    "tf_message",
    "time",
    "twist_stamped",
]

_ENCAPSULATION = b"\x00\x01\x00\x00"  # CDR_LE


class Encoded(Sequence[bytes]):
    """Serialized messages of one byte layout: message ``k`` is row ``k`` of ``rows (n, size)`` (uint8), so
    that a writer can copy them in one block; indexing gives each message's bytes."""

    def __init__(self, rows: NDArray[np.uint8]) -> None:
        self.rows = rows

    def __len__(self) -> int:
        return len(self.rows)

    @overload
    def __getitem__(self, k: int) -> bytes: ...
    @overload
    def __getitem__(self, k: slice) -> Encoded: ...
    def __getitem__(self, k: int | slice) -> bytes | Encoded:
        return Encoded(self.rows[k]) if isinstance(k, slice) else self.rows[k].tobytes()

    def __iter__(self) -> Iterator[bytes]:
        return (row.tobytes() for row in self.rows)


class _Payload:
    """A CDR payload written field by field: each primitive aligned to its size from the payload's start."""

    def __init__(self) -> None:
        self.buf = bytearray()

    def align(self, size: int) -> None:
        self.buf += b"\x00" * ((-len(self.buf)) % size)

    def pack(self, fmt: str, *values: float | int | bool, align: int = 4) -> None:
        self.align(align)
        self.buf += struct.pack("<" + fmt, *values)

    def f64(self, values: NDArray[np.float64]) -> None:
        self.align(8)
        self.buf += np.ascontiguousarray(values, dtype="<f8").tobytes()

    def string(self, text: str) -> None:
        data = text.encode("utf-8") + b"\x00"
        self.pack("I", len(data))
        self.buf += data


class _Layout(_Payload):
    """Byte layout of one message: its constant bytes, and where each numeric field goes."""

    def __init__(self) -> None:
        super().__init__()
        self.fields: dict[str, tuple[int, str, int]] = {}  # name -> (offset, dtype, count)

    def number(self, name: str, dtype: str, count: int = 1) -> None:
        size = np.dtype(dtype).itemsize
        self.align(size)
        self.fields[name] = (len(self.buf), dtype, count)
        self.buf += b"\x00" * (size * count)

    def header(self, frame_id: str) -> None:
        self.number("sec", "<i4")
        self.number("nanosec", "<u4")
        self.string(frame_id)

    def encode(self, n: int, values: dict[str, NDArray[np.generic]]) -> Encoded:
        buf = np.empty((n, len(_ENCAPSULATION) + len(self.buf)), dtype=np.uint8)
        buf[:] = np.frombuffer(_ENCAPSULATION + bytes(self.buf), dtype=np.uint8)
        for name, (off, dtype, count) in self.fields.items():
            start = len(_ENCAPSULATION) + off
            size = np.dtype(dtype).itemsize * count
            col = np.ascontiguousarray(np.asarray(values[name], dtype=dtype).reshape(n, count))
            buf[:, start : start + size] = col.view(np.uint8).reshape(n, size)
        return Encoded(buf)


def _stamps(stamps_ns: NDArray[np.int64]) -> dict[str, NDArray[np.generic]]:
    ns = np.asarray(stamps_ns, dtype=np.int64)
    return {"sec": ns // 1_000_000_000, "nanosec": ns % 1_000_000_000}


@functools.cache
def _layout(kind: str, frame_id: str = "", child: str = "") -> _Layout:
    """The byte layout of one message kind (built once per process: it is the same for every call)."""
    lay = _Layout()
    if kind == "time":
        lay.number("sec", "<i4")
        lay.number("nanosec", "<u4")
        return lay
    if kind == "tf":
        lay.pack("I", 1)
    lay.header(frame_id)
    if kind == "tf":
        lay.string(child)
    lay.number({"point": "point", "pose": "pose", "twist": "twist", "tf": "transform"}[kind], "<f8",
               {"point": 3, "pose": 7, "twist": 6, "tf": 7}[kind])  # fmt: skip
    return lay


def time(stamps_ns: NDArray[np.int64]) -> Encoded:
    """``builtin_interfaces/Time`` of each of ``stamps_ns (n,)``."""
    return _layout("time").encode(len(stamps_ns), _stamps(stamps_ns))


def point_stamped(stamps_ns: NDArray[np.int64], frame_id: str, points: NDArray[np.float64]) -> Encoded:
    """``geometry_msgs/PointStamped`` of ``points (n, 3)`` at ``stamps_ns (n,)``."""
    return _layout("point", frame_id).encode(len(points), {**_stamps(stamps_ns), "point": points})


def pose_stamped(stamps_ns: NDArray[np.int64], frame_id: str, positions: NDArray[np.float64]) -> Encoded:
    """``geometry_msgs/PoseStamped`` of ``positions (n, 3)`` with identity orientation."""
    n = len(positions)
    pose = np.column_stack([positions, np.zeros((n, 3)), np.ones(n)])
    return _layout("pose", frame_id).encode(n, {**_stamps(stamps_ns), "pose": pose})


def twist_stamped(stamps_ns: NDArray[np.int64], frame_id: str, linear: NDArray[np.float64]) -> Encoded:
    """``geometry_msgs/TwistStamped`` of ``linear (n, 3)`` velocities, angular zero."""
    n = len(linear)
    twist = np.column_stack([linear, np.zeros((n, 3))])
    return _layout("twist", frame_id).encode(n, {**_stamps(stamps_ns), "twist": twist})


def tf_message(stamps_ns: NDArray[np.int64], parent: str, child: str, translations: NDArray[np.float64]) -> Encoded:
    """``tf2_msgs/TFMessage`` with one transform ``parent -> child`` per sample: ``translations (n, 3)``,
    identity rotation."""
    n = len(translations)
    tr = np.column_stack([translations, np.zeros((n, 3)), np.ones(n)])
    return _layout("tf", parent, child).encode(n, {**_stamps(stamps_ns), "transform": tr})


SPHERE, CYLINDER, LINE_STRIP = 2, 3, 4
"""``visualization_msgs/Marker`` types (its constants); ADD is 0."""


@dataclass(frozen=True)
class Marker:
    """One ``visualization_msgs/Marker`` (ADD, id 0, lasting for ever, no texture, mesh or text): a shape
    of ``kind`` at ``points[0]``, or a line strip through ``points (n, 3)``; ``scale`` m, ``color`` RGBA
    in [0, 1]."""

    ns: str
    kind: int
    points: NDArray[np.float64]
    scale: tuple[float, float, float]
    color: tuple[float, float, float, float]


def marker_array(t_ns: int, frame_id: str, markers: Sequence[Marker]) -> bytes:
    """``visualization_msgs/MarkerArray`` of ``markers``, all stamped ``t_ns`` in ``frame_id``: the bytes
    ``rosbags`` serializes for the same message objects (the tests hold them equal), without building
    one Python object per point of a line strip."""
    sec, nanosec = divmod(int(t_ns), 1_000_000_000)
    out = _Payload()
    out.pack("I", len(markers))
    for m in markers:
        pts = np.asarray(m.points, dtype=np.float64).reshape(-1, 3)
        strip = m.kind == LINE_STRIP
        out.pack("iI", sec, nanosec)
        out.string(frame_id)
        out.string(m.ns)
        out.pack("iii", 0, m.kind, 0)  # id, type, action ADD
        out.f64(np.concatenate([np.zeros(3) if strip else pts[0], [0.0, 0.0, 0.0, 1.0]]))  # pose
        out.f64(np.asarray(m.scale))
        out.pack("4f", *m.color)
        out.pack("iI", 0, 0)  # lifetime 0: for ever
        out.pack("?", False, align=1)  # frame_locked
        out.pack("I", len(pts) if strip else 0)
        if strip and len(pts):
            out.f64(pts.ravel())
        out.pack("I", 0)  # colors
        out.string("")  # texture_resource
        out.pack("iI", 0, 0)  # texture: sensor_msgs/CompressedImage, empty
        out.string("")
        out.string("")
        out.pack("I", 0)
        out.pack("I", 0)  # uv_coordinates
        out.string("")  # text
        out.string("")  # mesh_resource
        out.string("")  # mesh_file: visualization_msgs/MeshFile, empty
        out.pack("I", 0)
        out.pack("?", False, align=1)  # mesh_use_embedded_materials
    return _ENCAPSULATION + bytes(out.buf)
