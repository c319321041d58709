"""Bulk reading of intact, indexed recordings: raw payloads chunk by chunk, fixed layouts decoded at once.

A position or TF stream repeats one layout: the same frame names, so the same length and the same
byte offsets for its stamps and numbers. :func:`decode_group` learns that layout from one message and
reads the stamps and poses of every message of that length with numpy views over a ``(k, L)`` byte
matrix; the bytes outside those fields (counts, string lengths, names, padding) must equal the first
message's, or that message goes to the per-message decoder. Layouts are known for TFMessage,
PointStamped, PoseStamped and JointState (a fixed set of joints) in ROS 2 CDR (either byte order) and ROS 1.

:func:`read_raw` gets the payloads of an MCAP file (chunks listed in its summary, decompressed with
the compressors ``mcap`` uses) or of a ROS 1 bag (chunks and message index from ``rosbags``), in the
order the libraries' readers yield them (log time, stable). Anything unexpected returns ``None``: the
caller then reads the file message by message, which also handles damage.
"""

from __future__ import annotations

import functools
import struct
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

import numba
import numpy as np
from numpy.typing import NDArray

from pipeline.io.ros.fastmsg import cdr_align, cdr_byte_order

__all__ = [
    "Decoded",
    "DecodedJoints",
    "JointLayout",
    "Layout",
    "RawBlock",
    "decode_group",
    "decode_joint_group",
    "layout_of",
    "read_raw",
]

TF = ("tf2_msgs/msg/TFMessage", "tf/msg/tfMessage")
POINT = "geometry_msgs/msg/PointStamped"
POSE = "geometry_msgs/msg/PoseStamped"


@dataclass(frozen=True)
class Layout:
    """Where the fields of one message layout sit (byte offsets from the payload start).

    Attributes:
        byte_order: ``<`` or ``>``.
        stamps: offset of each record's ``(sec int32, nsec uint32)``.
        values: offset of each record's first float64 (3: a point; 7: position and quaternion).
        n_values: 3 or 7.
        varying: byte ranges ``[a, b)`` that may differ between messages (stamps, values, ROS 1 ``seq``).
        names: ``(frame_id, child_frame_id or "")`` of each record.
        length: payload length.
    """

    byte_order: str
    stamps: tuple[int, ...]
    values: tuple[int, ...]
    n_values: int
    varying: tuple[tuple[int, int], ...]
    names: tuple[tuple[str, str], ...]
    length: int


def _cdr_string(data: bytes, off: int, bo: str) -> tuple[str, int]:
    n = struct.unpack_from(bo + "I", data, off)[0]
    if n < 1 or off + 4 + n > len(data) or data[off + 4 + n - 1] != 0:
        raise ValueError("not a CDR string")
    return data[off + 4 : off + 4 + n - 1].decode(), off + 4 + n


def _cdr_layout(msgtype: str, data: bytes) -> Layout | None:
    bo = cdr_byte_order(data)
    if bo is None or len(data) < 8:
        return None
    stamps, values, names, varying = [], [], [], []
    if msgtype in TF:
        count = struct.unpack_from(bo + "I", data, 4)[0]
        off = 8
        nv = 7
        for _ in range(count):
            stamps.append(off)
            frame, off = _cdr_string(data, off + 8, bo)
            child, off = _cdr_string(data, cdr_align(off, 4), bo)
            off = cdr_align(off, 8)
            values.append(off)
            names.append((frame, child))
            off += 56
    else:
        nv = 3 if msgtype == POINT else 7
        stamps.append(4)
        frame, off = _cdr_string(data, 12, bo)
        off = cdr_align(off, 8)
        values.append(off)
        names.append((frame, ""))
        off += 8 * nv
    if not 0 <= len(data) - off < 8:
        return None
    for s, v in zip(stamps, values, strict=True):
        varying += [(s, s + 8), (v, v + 8 * nv)]
    return Layout(bo, tuple(stamps), tuple(values), nv, tuple(varying), tuple(names), len(data))


def _ros1_string(data: bytes, off: int) -> tuple[str, int]:
    n = struct.unpack_from("<I", data, off)[0]
    if off + 4 + n > len(data):
        raise ValueError("not a ROS 1 string")
    return data[off + 4 : off + 4 + n].decode(), off + 4 + n


def _ros1_layout(msgtype: str, data: bytes) -> Layout | None:
    stamps, values, names, varying = [], [], [], []
    if msgtype in TF:
        count = struct.unpack_from("<I", data, 0)[0]
        off = 4
        nv = 7
        for _ in range(count):
            varying.append((off, off + 4))  # seq
            stamps.append(off + 4)
            frame, off = _ros1_string(data, off + 12)
            child, off = _ros1_string(data, off)
            values.append(off)
            names.append((frame, child))
            off += 56
    else:
        nv = 3 if msgtype == POINT else 7
        varying.append((0, 4))
        stamps.append(4)
        frame, off = _ros1_string(data, 12)
        values.append(off)
        names.append((frame, ""))
        off += 8 * nv
    if off != len(data):
        return None
    for s, v in zip(stamps, values, strict=True):
        varying += [(s, s + 8), (v, v + 8 * nv)]
    return Layout("<", tuple(stamps), tuple(values), nv, tuple(varying), tuple(names), len(data))


def layout_of(encoding: str, msgtype: str, data: bytes) -> Layout | None:
    """The layout of one message of a known type, or ``None`` (another type, or bytes it cannot read)."""
    if msgtype not in (*TF, POINT, POSE) or encoding not in ("cdr", "ros1"):
        return None
    try:
        return _cdr_layout(msgtype, data) if encoding == "cdr" else _ros1_layout(msgtype, data)
    except (struct.error, UnicodeDecodeError, ValueError, IndexError, OverflowError, MemoryError):
        return None


@dataclass(frozen=True)
class Decoded:
    """The messages of one group that share a layout: ``rows`` (positions in the group), and per record
    ``stamp_ns (k,)``, ``values (k, 3 | 7)``."""

    layout: Layout
    rows: NDArray[np.int64]
    stamp_ns: tuple[NDArray[np.int64], ...]
    values: tuple[NDArray[np.float64], ...]


L = TypeVar("L", Layout, "JointLayout")


def _layout_groups(
    learn: Callable[[bytes], L | None], buf: NDArray[np.uint8], start: NDArray[np.int64], length: NDArray[np.int64]
) -> tuple[list[tuple[L, NDArray[np.int64], NDArray[np.uint8]]], NDArray[np.int64]]:
    """The messages of one topic split by layout: ``(layout, positions, (k, L) bytes)`` for up to four
    layouts learnt by ``learn`` from the first message left, and the positions of the rest.

    A message belongs to a layout when it has its length and the same bytes outside its ``varying``
    ranges as the message the layout was learnt from."""
    out = []
    pending = np.arange(len(start))
    for _ in range(4):
        if not pending.size:
            break
        first = int(pending[0])
        try:
            lay = learn(bytes(buf[start[first] : start[first] + length[first]]))
        except (struct.error, UnicodeDecodeError, ValueError, IndexError, OverflowError, MemoryError):
            lay = None
        if lay is None:
            break
        same_len = pending[length[pending] == lay.length]
        rows = buf[start[same_len, None] + np.arange(lay.length)]  # (k, L)
        fixed = np.ones(lay.length, dtype=bool)
        for lo, hi in lay.varying:
            fixed[lo:hi] = False
        ok = np.all(rows[:, fixed] == rows[0, fixed], axis=1)
        out.append((lay, same_len[ok], rows[ok]))
        pending = np.setdiff1d(pending, same_len[ok], assume_unique=True)
    return out, pending


def _stamps(rows: NDArray[np.uint8], at: int, byte_order: str) -> NDArray[np.int64]:
    """``(k,)`` ns of the ``(sec int32, nsec uint32)`` at byte offset ``at`` of every row."""
    sec = np.ascontiguousarray(rows[:, at : at + 4]).view(np.dtype(byte_order + "i4"))[:, 0].astype(np.int64)
    nsec = np.ascontiguousarray(rows[:, at + 4 : at + 8]).view(np.dtype(byte_order + "u4"))[:, 0].astype(np.int64)
    return np.asarray(sec * 1_000_000_000 + nsec, dtype=np.int64)


def _doubles(rows: NDArray[np.uint8], at: tuple[int, int], byte_order: str) -> NDArray[np.float64]:
    """``(k, n)`` float64 at byte offset ``at[0]`` of every row of ``rows (k, L)``, ``n = at[1]``."""
    o, n = at
    f8 = np.dtype(byte_order + "f8")
    return np.ascontiguousarray(rows[:, o : o + 8 * n]).view(f8).astype(np.float64).reshape(len(rows), n)


def decode_group(
    encoding: str, msgtype: str, buf: NDArray[np.uint8], start: NDArray[np.int64], length: NDArray[np.int64]
) -> tuple[list[Decoded], NDArray[np.int64]]:
    """Decode the payloads ``buf[start[i] : start[i] + length[i]]`` of one topic in bulk.

    Returns the decoded layouts (a few at most: a topic rarely changes layout) and the positions of
    the messages that fit none of them (for the per-message decoder).
    """
    groups, rest = _layout_groups(lambda data: layout_of(encoding, msgtype, data), buf, start, length)
    out = [
        Decoded(lay, take, tuple(_stamps(rows, s, lay.byte_order) for s in lay.stamps),
                tuple(_doubles(rows, (v, lay.n_values), lay.byte_order) for v in lay.values))
        for lay, take, rows in groups
    ]  # fmt: skip
    return out, rest


JOINT_STATE = "sensor_msgs/msg/JointState"


@dataclass(frozen=True)
class JointLayout:
    """Where the fields of one JointState layout sit: the stamp, the joint names, and the offset and
    length of the position and velocity arrays (``(0, 0)``: empty); other bytes fixed, as :class:`Layout`."""

    byte_order: str
    stamp: int
    names: tuple[str, ...]
    position: tuple[int, int]
    velocity: tuple[int, int]
    varying: tuple[tuple[int, int], ...]
    length: int


MAX_LAYOUT_JOINTS = 1000
"""Joints of a JointState layout decoded in bulk (as ``tracks.MAX_JOINTS``)."""


def _joint_layout(encoding: str, data: bytes) -> JointLayout | None:
    cdr = encoding == "cdr"
    bo = cdr_byte_order(data) if cdr else "<"
    if bo is None or (cdr and len(data) < 8):
        return None
    u32 = struct.Struct(bo + "I")
    varying: list[tuple[int, int]] = [] if cdr else [(0, 4)]
    stamp = 4
    if cdr:
        _, off = _cdr_string(data, 12, bo)
        off = cdr_align(off, 4)
    else:
        _, off = _ros1_string(data, 12)
    count = u32.unpack_from(data, off)[0]
    if count > MAX_LAYOUT_JOINTS:  # no robot: left to the per-message path, which skips it with the reason
        return None
    off += 4
    names = []
    for _ in range(count):
        if cdr:
            name, off = _cdr_string(data, cdr_align(off, 4), bo)
        else:
            name, off = _ros1_string(data, off)
        names.append(name)
    arrays = []
    for _ in range(3):  # position, velocity, effort
        if cdr:
            off = cdr_align(off, 4)
        n = u32.unpack_from(data, off)[0]
        off += 4
        if cdr and n:
            off = cdr_align(off, 8)
        arrays.append((off, n))
        varying.append((off, off + 8 * n))
        off += 8 * n
    if (cdr and not 0 <= len(data) - off < 8) or (not cdr and off != len(data)) or arrays[0][1] != count:
        return None  # names and positions of different lengths: the per-message decoder says so
    varying.append((stamp, stamp + 8))
    return JointLayout(bo, stamp, tuple(names), arrays[0], arrays[1], tuple(varying), len(data))


@dataclass(frozen=True)
class DecodedJoints:
    """JointState messages of one layout: ``rows`` (positions in the group), ``stamp_ns (k,)``,
    ``position (k, J)`` and ``velocity (k, J)`` (None unless there is one per position)."""

    layout: JointLayout
    rows: NDArray[np.int64]
    stamp_ns: NDArray[np.int64]
    position: NDArray[np.float64]
    velocity: NDArray[np.float64] | None


def decode_joint_group(
    encoding: str, buf: NDArray[np.uint8], start: NDArray[np.int64], length: NDArray[np.int64]
) -> tuple[list[DecodedJoints], NDArray[np.int64]]:
    """:func:`decode_group` for ``sensor_msgs/msg/JointState`` with a fixed set of joints."""
    groups, rest = _layout_groups(lambda data: _joint_layout(encoding, data), buf, start, length)
    out = []
    for lay, take, rows in groups:
        vel = _doubles(rows, lay.velocity, lay.byte_order) if lay.velocity[1] == lay.position[1] else None
        out.append(DecodedJoints(lay, take, _stamps(rows, lay.stamp, lay.byte_order),
                                 _doubles(rows, lay.position, lay.byte_order), vel))  # fmt: skip
    return out, rest


@dataclass
class RawBlock:
    """Every message of a recording, raw, in read order.

    Attributes:
        channels: ``(topic, msgtype, encoding)`` per channel (ROS 2 style type names).
        channel: ``(n,)`` channel of each message.
        log_ns: ``(n,)`` log times.
        buf: every payload, concatenated.
        start, length: ``(n,)`` where each payload sits in ``buf``.
        decoders: a per-message decoder for each channel, or ``None`` and why the type cannot be decoded.
    """

    channels: list[tuple[str, str, str]]
    channel: NDArray[np.int64]
    log_ns: NDArray[np.int64]
    buf: NDArray[np.uint8]
    start: NDArray[np.int64]
    length: NDArray[np.int64]
    decoders: list[tuple[Callable[[bytes], Any] | None, str | None]]

    def payload(self, i: int) -> bytes:
        return bytes(self.buf[self.start[i] : self.start[i] + self.length[i]])


BULK_MAX_BYTES = 1 << 30
"""Largest recording read in bulk (its payloads are held in memory at once, uncompressed); a larger one
is read message by message, as a stream."""


def read_raw(path: Path, fmt: str) -> RawBlock | None:
    """The raw messages of an intact, indexed MCAP file or ROS 1 bag of at most :data:`BULK_MAX_BYTES`
    (uncompressed, as far as the file tells); ``None`` for anything else."""
    try:
        if Path(path).stat().st_size > BULK_MAX_BYTES:
            return None
        if fmt == "mcap":
            return _read_mcap(path)
        if fmt == "ros1":
            return _read_ros1(path)
    except Exception:  # damage or a layout these readers do not expect: the per-message readers decide
        return None
    return None


def _index_of(ids: list[int]) -> Callable[[NDArray[np.int64]], NDArray[np.int64]]:
    """Positions in ``ids`` of an array of ids (a lookup table, not a dict per message); an id not in
    ``ids`` raises, and the bulk read gives the file to the per-message reader."""
    lut = np.full(max(ids) + 1, -1, dtype=np.int64)
    lut[ids] = np.arange(len(ids))

    def index(found: NDArray[np.int64]) -> NDArray[np.int64]:
        k = lut[found]  # an id above every known one raises IndexError
        if np.any(k < 0) or np.any(found < 0):
            raise KeyError("a message on a channel the file does not describe")
        return k

    return index


def _order(block: RawBlock) -> RawBlock:
    order = np.argsort(block.log_ns, kind="stable")
    block.channel, block.log_ns = block.channel[order], block.log_ns[order]
    block.start, block.length = block.start[order], block.length[order]
    return block


def _read_mcap(path: Path) -> RawBlock | None:
    from io import BytesIO

    from mcap.data_stream import ReadDataStream
    from mcap.reader import make_reader
    from mcap.records import Chunk
    from mcap.stream_reader import get_chunk_data_stream

    from pipeline.io.ros.recording import _mcap_decoder, _ros2_name, all_ros2

    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
        if summary is None or summary.statistics is None or not summary.chunk_indexes:
            return None
        if sum(ci.uncompressed_size for ci in summary.chunk_indexes) > BULK_MAX_BYTES:
            return None
        ids = sorted(summary.channels)
        index_of = _index_of(ids)
        channels, decoders = [], []
        by_schema: dict[tuple[str, int], Any] = {}  # one decoder per schema, however many channels share it
        for cid in ids:
            ch = summary.channels[cid]
            if ch.schema_id and ch.schema_id not in summary.schemas:
                return None  # a summary without the schemas: the stream has them
            schema = summary.schemas.get(ch.schema_id)
            channels.append((ch.topic, _ros2_name(schema.name) if schema is not None else "", ch.message_encoding))
            key = (ch.message_encoding, ch.schema_id)
            if key not in by_schema:
                by_schema[key] = _mcap_decoder(ch, schema)
            decoders.append(by_schema[key])
        parts, chans, logs, starts, lens = [], [], [], [], []
        base = 0
        for ci in sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset):
            f.seek(ci.chunk_start_offset)
            raw = f.read(ci.chunk_length)
            if len(raw) != ci.chunk_length or raw[0] != 0x06:
                return None
            chunk = Chunk.read(ReadDataStream(BytesIO(raw[9:])))
            stream, size = get_chunk_data_stream(chunk, validate_crc=True)
            data = np.frombuffer(stream.read(size), dtype=np.uint8)
            offs, lens_k, cids, logs_k, end = _scan_mcap_records(data)
            if end != size:
                return None
            chans.append(index_of(cids))
            logs.append(logs_k)
            starts.append(base + offs)
            lens.append(lens_k)
            parts.append(data)
            base += size
    chan = np.concatenate(chans) if chans else np.zeros(0, np.int64)
    if len(chan) != summary.statistics.message_count:
        return None  # messages outside chunks: the per-message reader reads them
    log_ns = np.concatenate(logs) if logs else np.zeros(0, np.uint64)
    if log_ns.size and int(log_ns.max()) >= 2**63:
        return None
    block = RawBlock(channels, chan, log_ns.astype(np.int64), np.concatenate(parts), np.concatenate(starts),
                     np.concatenate(lens), decoders)  # fmt: skip
    # in the order the per-message readers yield: rosbags (ROS 2 channels only) by log time, else file order
    return _order(block) if all_ros2(summary) else block


@numba.njit(cache=True)
def _scan_mcap_records(data: NDArray[np.uint8]) -> tuple[Any, Any, Any, Any, int]:  # pragma: no cover - compiled
    """The message records of a decompressed MCAP chunk: payload offsets and lengths, channel ids and log
    times; and where the scan ended (the chunk's size when every record fits)."""
    size = data.size
    cap = size // 31 + 1
    offs = np.empty(cap, np.int64)
    lens = np.empty(cap, np.int64)
    cids = np.empty(cap, np.int64)
    logs = np.empty(cap, np.uint64)
    k = 0
    off = 0
    while off + 9 <= size:
        n = 0
        for b in range(8):
            n |= int(data[off + 1 + b]) << (8 * b)
        if n < 0 or off + 9 + n > size:
            break
        if data[off] == 0x05:
            if n < 22:
                break
            cids[k] = np.int64(data[off + 9]) | (np.int64(data[off + 10]) << 8)
            t = np.uint64(0)
            for b in range(8):
                t |= np.uint64(data[off + 15 + b]) << np.uint64(8 * b)
            logs[k] = t
            offs[k] = off + 31
            lens[k] = n - 22
            k += 1
        off += 9 + n
    return offs[:k], lens[:k], cids[:k], logs[:k], off


def _read_ros1(path: Path) -> RawBlock | None:
    """The bag's header, connections and chunk infos read by ``rosbags`` (its record parsers, without
    the per-message index it builds on open); the message records scanned chunk by chunk."""
    from rosbags.rosbag1.reader import Header, Reader, RecordType

    reader = Reader(path)
    with open(path, "rb") as bio:
        if bio.readline() != b"#ROSBAG V2.0\n":
            return None
        reader.bio = bio
        try:
            header = Header.read(bio, RecordType.BAGHEADER)
            if "encryptor" in header and header.get_string("encryptor"):
                return None
            index_pos = header.get_uint64("index_pos")
            n_conn, n_chunk = header.get_uint32("conn_count"), header.get_uint32("chunk_count")
            if index_pos == 0 or n_chunk == 0 or n_conn == 0:
                return None
            bio.seek(index_pos)
            conns = [reader.read_connection() for _ in range(n_conn)]
            infos = [reader.read_chunk_info() for _ in range(n_chunk)]
            parts, chans, logs, starts, lens, cpos, coff = [], [], [], [], [], [], []
            index_of = _index_of([c.id for c in conns])
            base = 0
            for info in infos:
                bio.seek(info.pos)
                chunk = reader.read_chunk()
                bio.seek(chunk.datapos)
                data = np.frombuffer(chunk.decompressor(bio.read(chunk.datasize)), dtype=np.uint8)
                offs, lens_k, cids, times, recs, leads, end = _scan_ros1_records(data)
                if end != data.size or sum(info.connection_counts.values()) != len(offs):
                    return None
                if not _index_agrees(bio, len(info.connection_counts), cids, times, recs, leads):
                    return None
                chans.append(index_of(cids))
                logs.append(times)
                starts.append(base + offs)
                lens.append(lens_k)
                cpos.append(np.full(len(offs), info.pos, dtype=np.int64))
                coff.append(offs)
                parts.append(data)
                base += data.size
                if base > BULK_MAX_BYTES:  # compressed chunks larger than memory should hold: stream instead
                    return None
        finally:
            reader.bio = None
    log_ns = np.concatenate(logs)
    # rosbags merges the per-connection indexes: by time, then chunk position, then offset in the chunk
    order = np.lexsort((np.concatenate(coff), np.concatenate(cpos), log_ns))
    store = _ros1_store(conns)
    if store is None:
        return None
    decoders: list[tuple[Callable[[bytes], Any] | None, str | None]] = [
        (functools.partial(store.deserialize_ros1, typename=c.msgtype), None)
        if c.msgtype in store.fielddefs
        else (None, f"unknown type {c.msgtype}")
        for c in conns
    ]
    channels = [(c.topic, c.msgtype, "ros1") for c in conns]
    starts_all, lens_all = np.concatenate(starts)[order], np.concatenate(lens)[order]
    return RawBlock(
        channels, np.concatenate(chans)[order], log_ns[order], np.concatenate(parts), starts_all, lens_all, decoders
    )


@numba.njit(cache=True)
def _u32(data: NDArray[np.uint8], at: int) -> int:  # pragma: no cover - compiled
    return int(data[at]) | (int(data[at + 1]) << 8) | (int(data[at + 2]) << 16) | (int(data[at + 3]) << 24)


@numba.njit(cache=True)
def _scan_ros1_records(data: NDArray[np.uint8]) -> tuple[Any, Any, Any, Any, Any, Any, int]:  # pragma: no cover
    """The message-data records of a decompressed ROS 1 chunk (connection records skipped): payload
    offsets and lengths, connection ids, times (ns), record starts, and where the run of connection
    records right before each record starts (its own start if none); and where the scan ended (-1:
    another record type)."""
    size = data.size
    cap = size // 16 + 1
    offs = np.empty(cap, np.int64)
    lens = np.empty(cap, np.int64)
    cids = np.empty(cap, np.int64)
    times = np.empty(cap, np.int64)
    recs = np.empty(cap, np.int64)
    leads = np.empty(cap, np.int64)
    k = 0
    off = 0
    lead = 0
    while off + 4 <= size:
        hl = _u32(data, off)
        h = off + 4
        if h + hl + 4 > size:
            break
        op, conn, t = -1, -1, -1
        j = 0
        while j + 4 <= hl:
            fl = _u32(data, h + j)
            f = h + j + 4
            if f + fl > h + hl:
                return offs[:k], lens[:k], cids[:k], times[:k], recs[:k], leads[:k], -1
            if fl == 4 and data[f] == 111 and data[f + 1] == 112 and data[f + 2] == 61:  # op=
                op = int(data[f + 3])
            elif fl == 9 and data[f] == 99 and data[f + 4] == 61:  # conn=
                conn = _u32(data, f + 5)
            elif fl == 13 and data[f] == 116 and data[f + 4] == 61:  # time=
                t = _u32(data, f + 5) * 1_000_000_000 + _u32(data, f + 9)
            j += 4 + fl
        dl = _u32(data, h + hl)
        d = h + hl + 4
        if d + dl > size:
            break
        if op == 2 and conn >= 0 and t >= 0:
            offs[k] = d
            lens[k] = dl
            cids[k] = conn
            times[k] = t
            recs[k] = off
            leads[k] = lead
            k += 1
            lead = d + dl
        elif op != 7:
            return offs[:k], lens[:k], cids[:k], times[:k], recs[:k], leads[:k], -1
        off = d + dl
    return offs[:k], lens[:k], cids[:k], times[:k], recs[:k], leads[:k], off


def _index_agrees(
    bio: Any, n_records: int, cids: NDArray[np.int64], times: NDArray[np.int64], recs: NDArray[np.int64],
    leads: NDArray[np.int64],
) -> bool:  # fmt: skip
    """Whether the chunk's index records (read from ``bio``, right after the chunk) list exactly the
    scanned messages: per connection, the same times and offsets in order (an offset may point at the
    connection records before a message, as ``rosbags`` allows). ``rosbags`` reads by the index and
    refuses a bag where the two disagree, so the bulk read must too."""
    from rosbags.rosbag1.reader import Header, RecordType, read_uint32

    entry = np.dtype([("sec", "<u4"), ("nsec", "<u4"), ("offset", "<u4")])
    for _ in range(n_records):
        head = Header.read(bio, RecordType.IDXDATA)
        if head.get_uint32("ver") != 1:
            return False
        conn, count = head.get_uint32("conn"), head.get_uint32("count")
        size = read_uint32(bio)
        raw = bio.read(size)
        if size != 12 * count or len(raw) != size:
            return False
        ent = np.frombuffer(raw, dtype=entry)
        mine = np.nonzero(cids == conn)[0]
        t = ent["sec"].astype(np.int64) * 1_000_000_000 + ent["nsec"]
        at = ent["offset"].astype(np.int64)
        if len(mine) != count or not np.array_equal(t, times[mine]):
            return False
        if not np.all((at == recs[mine]) | ((at >= leads[mine]) & (at < recs[mine]))):
            return False
    return True


def _ros1_store(conns: list[Any]) -> Any:
    """The type store ``AnyReader`` would decode these connections with: the bag's own definitions, or
    (definitions naming types they do not define, as old bags do) the Noetic store; ``None`` where
    ``AnyReader`` refuses the bag (a definition whose hash is not its md5sum)."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    types: dict[str, Any] = {}
    for c in conns:
        types.update(get_types_from_msg(c.msgdef.data, c.msgtype))
    store = get_typestore(Stores.EMPTY)
    store.register(types)
    for c in conns:
        try:
            digest = store.generate_msgdef(c.msgtype)[1]
        except Exception:  # a type the definitions use but do not define
            return get_typestore(Stores.ROS1_NOETIC)
        if c.digest and digest != c.digest:
            return None
    return store
