"""MCAP output with ROS 2 (CDR) messages, readable by Foxglove, ``mcap`` and ``rosbags``.

Messages are built with the ``rosbags`` ROS 2 Humble type store and serialized with its CDR
serializer; schemas are the full concatenated ``ros2msg`` definitions that the type store
generates. The file is written under a temporary name and renamed when it is complete.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from pathlib import Path
from types import TracebackType
from typing import TYPE_CHECKING, Any

import numpy as np
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import MessageIndex
from mcap.writer import CompressionType, Writer
from numpy.typing import NDArray

from pipeline.errors import PipelineError
from pipeline.io import cdr
from pipeline.io.atomic import atomic_file, new_file
from pipeline.schema import load_schema

if TYPE_CHECKING:
    from rosbags.typesys.store import Typestore


@functools.cache
def typestore() -> Typestore:
    """rosbags' ROS 2 Humble type store, loaded on first use (its import costs 0.15 s of every start; the
    bulk encoders of :mod:`pipeline.io.cdr` and the schema texts of ``schemas/ros2msg.json`` need none)."""
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_HUMBLE)


def _type(name: str) -> Any:
    return typestore().types[name]


class McapOutputError(PipelineError, OSError):
    """The MCAP file could not be written."""


def stamp(t_ns: int) -> Any:
    """``builtin_interfaces/msg/Time`` for nanoseconds since the epoch of the recording."""
    return _type("builtin_interfaces/msg/Time")(sec=int(t_ns // 1_000_000_000), nanosec=int(t_ns % 1_000_000_000))


def header(t_ns: int, frame_id: str) -> Any:
    return _type("std_msgs/msg/Header")(stamp=stamp(t_ns), frame_id=frame_id)


def point(p: NDArray[np.float64]) -> Any:
    return _type("geometry_msgs/msg/Point")(x=float(p[0]), y=float(p[1]), z=float(p[2]))


def vector3(v: NDArray[np.float64]) -> Any:
    return _type("geometry_msgs/msg/Vector3")(x=float(v[0]), y=float(v[1]), z=float(v[2]))


def point_stamped(t_ns: int, frame_id: str, p: NDArray[np.float64]) -> Any:
    return _type("geometry_msgs/msg/PointStamped")(header=header(t_ns, frame_id), point=point(p))


def pose_stamped(t_ns: int, frame_id: str, p: NDArray[np.float64], quat_xyzw: NDArray[np.float64] | None = None) -> Any:
    q = np.array([0.0, 0.0, 0.0, 1.0]) if quat_xyzw is None else quat_xyzw
    orientation = _type("geometry_msgs/msg/Quaternion")(x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3]))
    pose = _type("geometry_msgs/msg/Pose")(position=point(p), orientation=orientation)
    return _type("geometry_msgs/msg/PoseStamped")(header=header(t_ns, frame_id), pose=pose)


def twist_stamped(t_ns: int, frame_id: str, linear: NDArray[np.float64], angular: NDArray[np.float64]) -> Any:
    twist = _type("geometry_msgs/msg/Twist")(linear=vector3(linear), angular=vector3(angular))
    return _type("geometry_msgs/msg/TwistStamped")(header=header(t_ns, frame_id), twist=twist)


def duration(ns: int) -> Any:
    """``builtin_interfaces/msg/Duration`` of ``ns`` nanoseconds (>= 0)."""
    return _type("builtin_interfaces/msg/Duration")(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def joint_trajectory(
    t_ns: int,
    names: list[str],
    from_start_ns: NDArray[np.int64],
    q: NDArray[np.float64],
    qd: NDArray[np.float64],
    qdd: NDArray[np.float64],
) -> Any:
    """``trajectory_msgs/JointTrajectory``: one point per sample ``(n,)`` with positions, velocities and
    accelerations ``(n, J)`` and ``time_from_start`` (ns); stamped ``t_ns`` (when it is to start)."""
    empty = np.zeros(0)
    points = [
        _type("trajectory_msgs/msg/JointTrajectoryPoint")(
            positions=q[k].astype(np.float64),
            velocities=qd[k].astype(np.float64),
            accelerations=qdd[k].astype(np.float64),
            effort=empty,
            time_from_start=duration(int(from_start_ns[k])),
        )
        for k in range(len(q))
    ]
    return _type("trajectory_msgs/msg/JointTrajectory")(header=header(t_ns, ""), joint_names=list(names), points=points)


def scene_markers(
    t_ns: int,
    frame_id: str,
    basket: NDArray[np.float64],
    hand_path: NDArray[np.float64],
    release: NDArray[np.float64] | None,
    flight: NDArray[np.float64] | None,
) -> bytes:
    """``visualization_msgs/MarkerArray`` of a synthesized throw, serialized, which Foxglove's and RViz's
    3-D panels draw: the basket opening (a flat cylinder at ``basket (3,)``), the hand path, the release
    point and the predicted flight."""
    ms = [
        cdr.Marker("basket", cdr.CYLINDER, basket[None], (0.3, 0.3, 0.02), (0.2, 0.6, 1.0, 0.8)),
        cdr.Marker("hand_path", cdr.LINE_STRIP, hand_path, (0.01, 0.0, 0.0), (1.0, 0.5, 0.1, 1.0)),
    ]
    if release is not None:
        ms.append(cdr.Marker("release", cdr.SPHERE, release[None], (0.06, 0.06, 0.06), (1.0, 0.1, 0.1, 1.0)))
    if flight is not None and len(flight) > 1:
        ms.append(cdr.Marker("flight", cdr.LINE_STRIP, flight, (0.01, 0.0, 0.0), (0.95, 0.95, 0.2, 1.0)))
    return cdr.marker_array(t_ns, frame_id, ms)


_MESSAGE_HEAD = np.dtype(
    [("op", "u1"), ("length", "<u8"), ("channel", "<u2"), ("sequence", "<u4"), ("log", "<u8"), ("publish", "<u8")]
)
"""An MCAP Message record up to its data: opcode, record length, channel, sequence, log and publish times."""


@functools.cache
def _definition(msgtype: str) -> bytes:
    """The ``ros2msg`` schema text of a type: from ``schemas/ros2msg.json``, else generated by rosbags
    (once per process: it costs milliseconds)."""
    known: dict[str, str] = load_schema("ros2msg")["definitions"]
    if msgtype in known:
        return known[msgtype].encode()
    return typestore().generate_msgdef(msgtype, ros_version=2)[0].encode()


_FEW = 4
"""Messages that :meth:`Ros2McapWriter.write_many` hands to ``add_message`` one by one (measured: a single
message cost about 0.2 ms as a block, 0.03 ms through ``add_message``)."""


class _BulkMessageIndex(MessageIndex):
    """A MessageIndex record kept as blocks of ``(log time, offset)`` arrays and written in one piece
    (``mcap`` keeps a tuple and writes two integers per message in Python); the same bytes. Entries that
    ``mcap``'s ``add_message`` appends to ``records`` keep their place."""

    def __init__(self, channel_id: int) -> None:
        super().__init__(channel_id=channel_id, records=[])
        self.blocks: list[NDArray[np.uint64]] = []

    def add(self, times: NDArray[np.int64], offsets: NDArray[np.int64]) -> None:
        if self.records:
            self.blocks.append(np.asarray(self.records, dtype=np.uint64).reshape(-1, 2))
            self.records.clear()
        self.blocks.append(np.column_stack([times, offsets]).astype(np.uint64))

    def write(self, stream: RecordBuilder) -> None:
        parts = [*self.blocks, np.asarray(self.records, dtype=np.uint64).reshape(-1, 2)]
        rows = np.concatenate(parts).astype("<u8")
        stream.start_record(Opcode.MESSAGE_INDEX)
        stream.write2(self.channel_id)
        stream.write4(len(rows) * 16)
        stream.write(rows.tobytes())
        stream.finish_record()


def _records(raw: bytes, payloads: Sequence[bytes], size: NDArray[np.int64], k: int, m: int) -> bytes:
    """Message records ``k .. k + m``: 31 header bytes from ``raw`` then each payload."""
    if m and np.all(size[k : k + m] == size[k]):  # one layout: one byte matrix
        rec = np.empty((m, 31 + int(size[k])), dtype=np.uint8)
        rec[:, :31] = np.frombuffer(raw, dtype=np.uint8, count=31 * m, offset=31 * k).reshape(m, 31)
        if isinstance(payloads, cdr.Encoded):
            rec[:, 31:] = payloads.rows[k : k + m]
        else:
            rec[:, 31:] = np.frombuffer(b"".join(payloads[k : k + m]), dtype=np.uint8).reshape(m, -1)
        return rec.tobytes()
    parts: list[bytes] = [b""] * (2 * m)
    parts[0::2] = [raw[31 * j : 31 * j + 31] for j in range(k, k + m)]
    parts[1::2] = payloads[k : k + m]
    return b"".join(parts)


class Ros2McapWriter:
    """Context manager writing one MCAP file (profile ``ros2``, zstd chunks) atomically.

    >>> with Ros2McapWriter(path) as w:
    ...     ch = w.channel("/goal", "geometry_msgs/msg/PointStamped")
    ...     w.write(ch, msg, t_ns)
    """

    def __init__(self, path: Path, atomic: bool = True) -> None:
        """``atomic=False``: ``path`` lies in a temporary folder that is swapped in whole, so the file is
        written at its own name (and removed if writing fails)."""
        self.path = Path(path)
        self._atomic = atomic_file(self.path) if atomic else new_file(self.path)
        self._tmp = self._atomic.__enter__()
        self._file = open(self._tmp, "wb")
        self._writer = Writer(self._file, compression=CompressionType.ZSTD)
        self._writer.start(profile="ros2", library="throwlib-pipeline")
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, tuple[int, str]] = {}
        self._sequence: dict[int, int] = {}

    def channel(self, topic: str, msgtype: str) -> int:
        """Register (once) and return the channel id of ``topic`` carrying ``msgtype``."""
        if topic in self._channels:
            cid, known = self._channels[topic]
            if known != msgtype:
                raise McapOutputError(f"{self.path}: topic {topic} already carries {known}, not {msgtype}")
            return cid
        if msgtype not in self._schemas:
            self._schemas[msgtype] = self._writer.register_schema(msgtype, "ros2msg", _definition(msgtype))
        cid = self._writer.register_channel(topic, "cdr", self._schemas[msgtype])
        self._channels[topic] = (cid, msgtype)
        return cid

    def write(self, channel_id: int, msg: Any, t_ns: int) -> None:
        """Serialize ``msg`` and write it with log time = publish time = ``t_ns``."""
        typename = msg.__msgtype__
        data = typestore().serialize_cdr(msg, typename)
        seq = self._sequence.get(channel_id, 0)
        self._sequence[channel_id] = seq + 1
        self._writer.add_message(channel_id, log_time=int(t_ns), data=bytes(data), publish_time=int(t_ns), sequence=seq)

    def write_many(
        self, channel_id: int, payloads: Sequence[bytes], t_ns: NDArray[np.int64], bulk: bool = True
    ) -> None:
        """Write serialized messages (e.g. :class:`pipeline.io.cdr.Encoded`) with log times ``t_ns``.

        The message records go into the writer's chunk as one block per chunk (``mcap``'s
        ``add_message`` costs about 30 us a message in Python); chunk boundaries, message indexes and
        statistics are kept as ``add_message`` keeps them, so the file is byte for byte the same
        (``bulk=False`` writes message by message; the tests compare the two). A few messages go
        through ``add_message``: for them the block costs more than it saves."""
        t = np.asarray(t_ns, dtype=np.int64)
        seq = self._sequence.get(channel_id, 0)
        self._sequence[channel_id] = seq + len(payloads)
        w = self._writer
        builder = getattr(w, "_Writer__chunk_builder", None)
        stats = getattr(w, "_Writer__statistics", None)
        limit = getattr(w, "_Writer__chunk_size", None)
        finalize = getattr(w, "_Writer__finalize_chunk", None)
        few = len(payloads) <= _FEW
        if few or not bulk or builder is None or stats is None or limit is None or finalize is None:
            for k, (data, tk) in enumerate(zip(payloads, t.tolist(), strict=True)):
                w.add_message(channel_id, log_time=tk, data=data, publish_time=tk, sequence=seq + k)
            return
        n = len(payloads)
        head = np.zeros(n, dtype=_MESSAGE_HEAD)
        if isinstance(payloads, cdr.Encoded):
            size = np.full(n, payloads.rows.shape[1], dtype=np.int64)
        else:
            size = np.fromiter(map(len, payloads), dtype=np.int64, count=n)
        head["op"], head["length"], head["channel"] = 0x05, size + 22, channel_id
        head["sequence"], head["log"], head["publish"] = (seq + np.arange(n)) & 0xFFFFFFFF, t, t
        raw = head.tobytes()
        record = size + 31
        k = 0
        while k < n:
            # as add_message: a message joins the chunk, then the chunk closes once it exceeds the size
            ends = builder.count + np.cumsum(record[k:])
            m = int(np.searchsorted(ends, limit, side="right")) + 1
            m = min(m, n - k)
            offsets = ends[:m] - record[k : k + m]
            times = t[k : k + m]
            lo, hi = int(times.min()), int(times.max())
            builder.message_start_time = lo if builder.num_messages == 0 else min(builder.message_start_time, lo)
            builder.message_end_time = max(builder.message_end_time, hi)
            index = builder.message_indices.get(channel_id)
            if not isinstance(index, _BulkMessageIndex):  # mcap's own, if add_message came first: taken over
                index, earlier = _BulkMessageIndex(channel_id), (index.records if index else [])
                index.records.extend(earlier)
                builder.message_indices[channel_id] = index
            index.add(times, offsets)
            builder.num_messages += m
            builder.record_writer.write(_records(raw, payloads, size, k, m))
            stats.message_start_time = lo if stats.message_count == 0 else min(stats.message_start_time, lo)
            stats.message_end_time = max(stats.message_end_time, hi)
            stats.channel_message_counts[channel_id] += m
            stats.message_count += m
            if builder.count > limit:
                finalize()
            k += m

    def metadata(self, name: str, values: dict[str, str]) -> None:
        self._writer.add_metadata(name, {k: str(v) for k, v in values.items()})

    def attachment(self, name: str, media_type: str, data: bytes, t_ns: int = 0) -> None:
        self._writer.add_attachment(create_time=t_ns, log_time=t_ns, name=name, media_type=media_type, data=data)

    def __enter__(self) -> Ros2McapWriter:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        try:
            if exc_type is None:
                self._writer.finish()
            self._file.close()
        except BaseException as err:
            self._atomic.__exit__(type(err), err, err.__traceback__)
            raise
        self._atomic.__exit__(exc_type, exc, tb)
