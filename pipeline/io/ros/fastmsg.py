"""Direct decoders for the few message types ingest reads most: TF, PointStamped, PoseStamped.

They read only the fields ingest needs, with ``struct`` from the serialized bytes, in ROS 2 CDR
(either byte order) and in ROS 1 serialization. Anything they do not recognise returns ``None``
and the message goes to the full decoder (``mcap_ros2``, ``mcap_ros1``, ``rosbags``) instead.
The tests check them against ``rosbags`` on the same bytes.

Returned records: ``(frame_id, child_frame_id or "", stamp_ns, xyz, xyzw or None)``.
"""

from __future__ import annotations

import struct
from collections.abc import Callable

Record = tuple[str, str, int, tuple[float, ...], tuple[float, ...] | None]

_D3 = {"<": struct.Struct("<3d"), ">": struct.Struct(">3d")}
_D7 = {"<": struct.Struct("<7d"), ">": struct.Struct(">7d")}
_U = {"<": struct.Struct("<I"), ">": struct.Struct(">I")}
_STAMP = {"<": struct.Struct("<iI"), ">": struct.Struct(">iI")}
_R1_HEAD = struct.Struct("<III")
_R1_U = struct.Struct("<I")
_R1_D3 = struct.Struct("<3d")
_R1_D7 = struct.Struct("<7d")


def _cdr_header(data: bytes, off: int, bo: str) -> tuple[int, str, int]:
    sec, nsec = _STAMP[bo].unpack_from(data, off)
    n = _U[bo].unpack_from(data, off + 8)[0]
    frame = data[off + 12 : off + 12 + n - 1].decode()
    return sec * 1_000_000_000 + nsec, frame, off + 12 + n


def cdr_align(off: int, k: int) -> int:
    """``off`` rounded up to a multiple of ``k`` in CDR (the payload's own offsets)."""
    rel = off - 4  # CDR alignment is relative to the payload after the 4-byte encapsulation header
    return 4 + ((rel + k - 1) & ~(k - 1))


def cdr_byte_order(data: bytes) -> str | None:
    """``<`` or ``>`` from a CDR payload's encapsulation header, or ``None`` for anything else."""
    if len(data) < 4 or data[0] != 0:
        return None
    return "<" if data[1] == 1 else ">" if data[1] == 0 else None


_Layout = tuple[struct.Struct, tuple[tuple[int, int, bytes], ...], tuple[tuple[str, str], ...]]
_LAYOUTS: dict[tuple[int, bytes], list[_Layout]] = {}
"""TF layouts seen before, by payload length, byte order, transform count and first name length:
one precompiled struct reads every stamp and pose of such a message; the frame names are compared
byte for byte, so a message with other names falls through to the full parse."""


def _tf_layout_key(data: bytes) -> tuple[int, bytes]:
    return len(data), data[:8] + data[16:20]


def cdr_tf(data: bytes) -> list[Record] | None:
    for st, checks, names in _LAYOUTS.get(_tf_layout_key(data), ()):
        if all(data[a:b] == want for a, b, want in checks):
            v = st.unpack_from(data, 0)
            out: list[Record] = []
            for j, (frame, child) in enumerate(names):
                o = 9 * j
                stamp = v[o] * 1_000_000_000 + v[o + 1]
                out.append(
                    (frame, child, stamp, (v[o + 2], v[o + 3], v[o + 4]), (v[o + 5], v[o + 6], v[o + 7], v[o + 8]))
                )
            return out
    out_full = _cdr_tf_parse(data)
    if out_full is not None:
        _remember_tf(data, out_full)
    return out_full


def _remember_tf(data: bytes, records: list[Record]) -> None:
    """Compile the layout of a parsed TF message (only the first transform's stamp may sit in the key)."""
    bo = "<" if data[1] == 1 else ">"
    fmt, pos, checks, names = bo, 0, [], []
    off = 8
    n = len(records)
    for frame, child, *_ in records:
        fb, cb = frame.encode(), child.encode()
        fmt += f"{off - pos}x" if off > pos else ""
        fmt += "iI"
        pos = off + 8
        checks.append((off + 12, off + 12 + len(fb), fb))
        off = cdr_align(off + 12 + len(fb) + 1, 4)
        checks.append((off + 4, off + 4 + len(cb), cb))
        off = cdr_align(off + 4 + len(cb) + 1, 8)
        fmt += f"{off - pos}x7d" if off > pos else "7d"
        pos = off + 56
        off = pos
        names.append((frame, child))
    layouts = _LAYOUTS.setdefault(_tf_layout_key(data), [])
    if n and len(layouts) < 8 and len(_LAYOUTS) < 1024:
        layouts.append((struct.Struct(fmt), tuple(checks), tuple(names)))


def _cdr_tf_parse(data: bytes) -> list[Record] | None:
    bo = cdr_byte_order(data)
    if bo is None:
        return None
    n = _U[bo].unpack_from(data, 4)[0]
    off = 8
    out: list[Record] = []
    for _ in range(n):
        stamp, frame, off = _cdr_header(data, off, bo)
        off = cdr_align(off, 4)
        k = _U[bo].unpack_from(data, off)[0]
        child = data[off + 4 : off + 4 + k - 1].decode()
        off = cdr_align(off + 4 + k, 8)
        v = _D7[bo].unpack_from(data, off)
        off += 56
        out.append((frame, child, stamp, (v[0], v[1], v[2]), (v[3], v[4], v[5], v[6])))
    return out if 0 <= len(data) - off < 8 else None


def cdr_point(data: bytes) -> list[Record] | None:
    bo = cdr_byte_order(data)
    if bo is None:
        return None
    stamp, frame, off = _cdr_header(data, 4, bo)
    off = cdr_align(off, 8)
    x = _D3[bo].unpack_from(data, off)
    return [(frame, "", stamp, (x[0], x[1], x[2]), None)] if 0 <= len(data) - off - 24 < 8 else None


def cdr_pose(data: bytes) -> list[Record] | None:
    bo = cdr_byte_order(data)
    if bo is None:
        return None
    stamp, frame, off = _cdr_header(data, 4, bo)
    off = cdr_align(off, 8)
    v = _D7[bo].unpack_from(data, off)
    return [(frame, "", stamp, (v[0], v[1], v[2]), (v[3], v[4], v[5], v[6]))] if 0 <= len(data) - off - 56 < 8 else None


def _r1_header(data: bytes, off: int) -> tuple[int, str, int]:
    _, sec, nsec = _R1_HEAD.unpack_from(data, off)
    n = _R1_U.unpack_from(data, off + 12)[0]
    return sec * 1_000_000_000 + nsec, data[off + 16 : off + 16 + n].decode(), off + 16 + n


def ros1_tf(data: bytes) -> list[Record] | None:
    n = _R1_U.unpack_from(data, 0)[0]
    off = 4
    out: list[Record] = []
    for _ in range(n):
        stamp, frame, off = _r1_header(data, off)
        k = _R1_U.unpack_from(data, off)[0]
        child = data[off + 4 : off + 4 + k].decode()
        v = _R1_D7.unpack_from(data, off + 4 + k)
        off += 4 + k + 56
        out.append((frame, child, stamp, (v[0], v[1], v[2]), (v[3], v[4], v[5], v[6])))
    return out if off == len(data) else None


def ros1_point(data: bytes) -> list[Record] | None:
    stamp, frame, off = _r1_header(data, 0)
    x = _R1_D3.unpack_from(data, off)
    return [(frame, "", stamp, (x[0], x[1], x[2]), None)] if off + 24 == len(data) else None


def ros1_pose(data: bytes) -> list[Record] | None:
    stamp, frame, off = _r1_header(data, 0)
    v = _R1_D7.unpack_from(data, off)
    return [(frame, "", stamp, (v[0], v[1], v[2]), (v[3], v[4], v[5], v[6]))] if off + 56 == len(data) else None


DECODERS: dict[tuple[str, str], Callable[[bytes], list[Record] | None]] = {
    ("cdr", "tf2_msgs/msg/TFMessage"): cdr_tf,
    ("cdr", "geometry_msgs/msg/PointStamped"): cdr_point,
    ("cdr", "geometry_msgs/msg/PoseStamped"): cdr_pose,
    ("ros1", "tf2_msgs/msg/TFMessage"): ros1_tf,
    ("ros1", "tf/msg/tfMessage"): ros1_tf,
    ("ros1", "geometry_msgs/msg/PointStamped"): ros1_point,
    ("ros1", "geometry_msgs/msg/PoseStamped"): ros1_pose,
}


def decode(encoding: str, msgtype: str, data: bytes) -> list[Record] | None:
    """Records of a message of a known type, or ``None`` (unknown type, or bytes it cannot read)."""
    fn = DECODERS.get((encoding, msgtype))
    if fn is None:
        return None
    try:
        return fn(data)
    except (struct.error, UnicodeDecodeError, IndexError, ValueError, OverflowError, MemoryError):
        return None
