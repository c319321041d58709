"""Reading recordings: MCAP (ROS 2 CDR, ROS 1, JSON; indexed or streamed), ROS 1 bags and ROS 2 bag folders.

No container is parsed by hand: MCAP records come from ``mcap``'s stream reader (which also reads
files without index or summary, and files cut short, up to the cut), their payloads from the
``mcap_ros2`` / ``mcap_ros1`` decoders or JSON; bags come from ``rosbags`` (``AnyReader``, and its
ROS 1 reader with the Noetic type store for old bags whose definitions say ``roslib/Header``).

Every message read is yielded, decoded or with the reason it could not be.
"""

from __future__ import annotations

import json
import struct
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from pipeline.errors import PipelineError

MCAP_MAGIC = b"\x89MCAP0\r\n"
ROSBAG_MAGIC = b"#ROSBAG V2.0"


class RecordingError(PipelineError, ValueError):
    """A recording that cannot be read."""


_UNSET = object()


class RawMessage:
    """One message as read; ``msg`` decodes it on first access.

    Attributes:
        topic, msgtype: channel topic and message type (ROS 2 style ``pkg/msg/Name`` where known).
        encoding: message encoding (``cdr``, ``ros1``, ``json``, or whatever the file says).
        log_ns: log (receive) time, ns.
        data: the serialized payload.
        msg: the decoded message (attribute access; dicts for JSON), or ``None``.
        skip_reason: why ``msg`` is ``None``.
    """

    __slots__ = ("_decode", "_msg", "data", "encoding", "log_ns", "msgtype", "skip_reason", "topic")

    def __init__(
        self,
        topic: str,
        msgtype: str,
        encoding: str,
        log_ns: int,
        data: bytes | None = None,
        decode: Callable[[bytes], Any] | None = None,
        skip_reason: str | None = None,
    ) -> None:
        self.topic, self.msgtype, self.encoding, self.log_ns = topic, msgtype, encoding, log_ns
        self.data, self._decode, self.skip_reason = data, decode, skip_reason
        self._msg: Any = _UNSET

    @property
    def msg(self) -> Any:
        if self._msg is _UNSET:
            self._msg = None
            if self._decode is not None and self.data is not None:
                try:
                    self._msg = self._decode(self.data)
                except Exception as exc:  # a payload its decoder rejects is skipped, with the reason
                    self.skip_reason = f"decode failed: {exc}"
        return self._msg


def detect_format(path: Path) -> str:
    """``mcap``, ``ros1`` or ``rosbag2`` from the file's magic bytes (or a bag folder's metadata.yaml)."""
    path = Path(path)
    if path.is_dir():
        if (path / "metadata.yaml").is_file():
            return "rosbag2"
        raise RecordingError(f"{path}: a folder without metadata.yaml is not a ROS 2 bag")
    if not path.is_file():
        raise RecordingError(f"{path}: no such file")
    with open(path, "rb") as f:
        head = f.read(16)
    if head.startswith(MCAP_MAGIC):
        return "mcap"
    if head.startswith(ROSBAG_MAGIC):
        return "ros1"
    if head.startswith(b"SQLite format 3"):
        if (path.parent / "metadata.yaml").is_file():
            return "rosbag2"
        raise RecordingError(f"{path}: an SQLite file without metadata.yaml beside it is not a ROS 2 bag")
    raise RecordingError(f"{path}: not an MCAP file, ROS 1 bag or ROS 2 bag (its first bytes are no such signature)")


MAX_ROSBAGS_CHANNELS = 1000
"""An indexed MCAP with more channels is read by the stream reader, which parses each schema once; rosbags
parses the definition of every channel (50,000 channels of one type: 47 s)."""


class Recording:
    """A recording opened for reading; iterate :meth:`messages` (each call is a new pass).

    A pass never raises for damage inside the file: whatever ``mcap``, ``rosbags`` or their decompressors
    raise while reading ends the pass, and ``truncated`` then says where (after which message) and why,
    in one line, so that the caller can refuse the file or keep what came before the damage.
    """

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self.format = detect_format(self.path)
        self.truncated: str | None = None

    def messages(self, topics: set[str] | None = None, decode: bool = True) -> Iterator[RawMessage]:
        self.truncated = None
        count = 0
        try:
            for m in self._mcap(topics, decode) if self.format == "mcap" else self._bag(topics, decode):
                count += 1
                yield m
        except RecordingError as exc:
            if count == 0:
                raise
            self.truncated = f"after message {count}: {str(exc).split(': ', 1)[-1]}"
        except (KeyboardInterrupt, GeneratorExit):
            raise
        except Exception as exc:  # any damage the libraries trip over: zstd, lz4, struct, asserts, ...
            if count == 0 and not isinstance(exc, MemoryError | OverflowError):
                raise RecordingError(f"{self.path}: cannot be read ({_cause(exc)})") from None
            self.truncated = f"after message {count}: {_cause(exc)}"

    # MCAP -------------------------------------------------------------------------------------
    def _ros2_indexed(self) -> bool:
        """An intact, indexed MCAP whose channels are all ROS 2 CDR: rosbags reads those fastest."""
        from mcap.reader import make_reader

        try:
            with open(self.path, "rb") as f:
                summary = make_reader(f).get_summary()
        except Exception:  # no or damaged summary: the stream reader handles it
            return False
        if summary is None or not summary.channels or summary.statistics is None:
            return False
        if len(summary.channels) > MAX_ROSBAGS_CHANNELS:  # rosbags parses a definition per channel
            return False
        return all_ros2(summary)

    def _mcap(self, topics: set[str] | None, decode: bool) -> Iterator[RawMessage]:
        if self._ros2_indexed():
            count = 0
            try:
                for m in self._bag(topics, decode):
                    count += 1
                    yield m
                return
            except Exception:
                if count:  # damage after some messages: the stream reader would yield them again
                    raise
            # nothing read yet: the stream reader reads up to any damage
        yield from self._mcap_stream(topics, decode)

    def _mcap_stream(self, topics: set[str] | None, decode: bool) -> Iterator[RawMessage]:
        from mcap.exceptions import McapError
        from mcap.records import Channel, Message, Schema
        from mcap.stream_reader import StreamReader

        schemas: dict[int, Any] = {}
        channels: dict[int, Any] = {}
        decoders: dict[tuple[str, int], tuple[Callable[[bytes], Any] | None, str | None]] = {}
        with open(self.path, "rb") as f:
            records = StreamReader(f, skip_magic=False).records
            while True:
                try:
                    rec = next(records)
                except StopIteration:
                    break
                except (McapError, struct.error, EOFError, ValueError) as exc:
                    self.truncated = _cause(exc)
                    break
                if isinstance(rec, Schema):
                    schemas[rec.id] = rec
                elif isinstance(rec, Channel):
                    channels[rec.id] = rec
                elif isinstance(rec, Message):
                    ch = channels.get(rec.channel_id)
                    if ch is None:
                        yield RawMessage(
                            "", "", "", rec.log_time, None, None, f"message on unknown channel {rec.channel_id}"
                        )
                        continue
                    if topics is not None and ch.topic not in topics:
                        continue
                    schema = schemas.get(ch.schema_id)
                    msgtype = _ros2_name(schema.name) if schema is not None else ""
                    key = (ch.message_encoding, ch.schema_id)  # one decoder per schema, however many channels
                    if key not in decoders:
                        decoders[key] = _mcap_decoder(ch, schema) if decode else (None, "not decoded")
                    fn, why = decoders[key]
                    yield RawMessage(ch.topic, msgtype, ch.message_encoding, rec.log_time, rec.data, fn, why)

    # Bags -------------------------------------------------------------------------------------
    def _bag(self, topics: set[str] | None, decode: bool) -> Iterator[RawMessage]:
        from rosbags.highlevel import AnyReader, AnyReaderError

        encoding = "ros1" if self.format == "ros1" else "cdr"
        target = self.path if self.format in ("ros1", "mcap") or self.path.is_dir() else self.path.parent
        if self.format == "ros1" and target.suffix != ".bag":  # rosbags tells a ROS 1 bag by its name
            yield from self._renamed(topics, decode)
            return
        try:
            reader = AnyReader([target])
            reader.open()
        except AnyReaderError as exc:
            if self.format == "ros1" and "is unknown" in str(exc):
                yield from self._ros1_noetic(topics, decode)
                return
            raise RecordingError(f"{self.path}: {_cause(exc)}") from None
        except Exception as exc:  # rosbags raises assorted errors for damaged headers and indexes
            raise RecordingError(f"{self.path}: cannot be opened ({_cause(exc)})") from None
        try:
            conns = [c for c in reader.connections if topics is None or c.topic in topics]
            for conn, log_ns, raw in reader.messages(connections=conns):
                fn = (lambda data, t=conn.msgtype: reader.deserialize(data, t)) if decode else None
                yield RawMessage(conn.topic, conn.msgtype, encoding, log_ns, raw, fn, None if decode else "not decoded")
        finally:
            reader.close()

    def _renamed(self, topics: set[str] | None, decode: bool) -> Iterator[RawMessage]:
        """A ROS 1 bag under another name (``.mcap``, none): read through a ``.bag`` link to it, so that
        rosbags reads it as what its magic bytes say it is."""
        import tempfile

        with tempfile.TemporaryDirectory() as tmp:
            link = Path(tmp) / (self.path.stem + ".bag")
            link.symlink_to(self.path.resolve())
            inner = Recording(link)
            try:
                yield from inner._bag(topics, decode)
            except RecordingError as exc:  # named by the user's file, not the link
                raise RecordingError(str(exc).replace(str(link), str(self.path))) from None

    def _ros1_noetic(self, topics: set[str] | None, decode: bool) -> Iterator[RawMessage]:
        """Old ROS 1 bags whose definitions say ``roslib/Header``: decode with the Noetic type store."""
        from rosbags.rosbag1 import Reader, ReaderError
        from rosbags.typesys import Stores, get_typestore

        store = get_typestore(Stores.ROS1_NOETIC)
        try:
            reader = Reader(self.path)
            reader.open()
        except ReaderError as exc:
            raise RecordingError(f"{self.path}: {_cause(exc)}") from None
        except Exception as exc:
            raise RecordingError(f"{self.path}: cannot be opened ({_cause(exc)})") from None
        try:
            conns = [c for c in reader.connections if topics is None or c.topic in topics]
            for conn, log_ns, raw in reader.messages(connections=conns):
                if not decode or conn.msgtype not in store.types:
                    why = "not decoded" if not decode else f"unknown type {conn.msgtype}"
                    yield RawMessage(conn.topic, conn.msgtype, "ros1", log_ns, raw, None, why)
                    continue
                fn = lambda data, t=conn.msgtype: store.deserialize_ros1(data, t)  # noqa: E731
                yield RawMessage(conn.topic, conn.msgtype, "ros1", log_ns, raw, fn)
        finally:
            reader.close()


def all_ros2(summary: Any) -> bool:
    """Whether every channel of an MCAP summary carries ROS 2 CDR with a ``ros2msg`` schema (then the
    file is read with ``rosbags``, in log-time order)."""
    schemas = summary.schemas
    return all(
        ch.message_encoding == "cdr" and ch.schema_id in schemas and schemas[ch.schema_id].encoding == "ros2msg"
        for ch in summary.channels.values()
    )


def _cause(exc: BaseException) -> str:
    """One line naming an exception: its type and the first line of its message (no file content)."""
    text = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
    if len(text) > 120:
        text = text[:117] + "..."
    return text or type(exc).__name__


def _ros2_name(name: str) -> str:
    """``pkg/Name`` -> ``pkg/msg/Name`` (ROS 1 schema names); other names unchanged."""
    parts = name.split("/")
    return f"{parts[0]}/msg/{parts[1]}" if len(parts) == 2 else name


def _mcap_decoder(channel: Any, schema: Any) -> tuple[Callable[[bytes], Any] | None, str | None]:
    enc = channel.message_encoding
    if enc == "json":
        return (lambda data: json.loads(data)), None
    if schema is None:
        return None, f"schemaless channel with message encoding '{enc}'"
    try:
        if enc == "cdr" and schema.encoding == "ros2msg":
            from mcap_ros2.decoder import DecoderFactory as Ros2Factory

            fn = Ros2Factory().decoder_for(enc, schema)
        elif enc == "ros1" and schema.encoding == "ros1msg":
            from mcap_ros1.decoder import DecoderFactory as Ros1Factory

            fn = Ros1Factory().decoder_for(enc, schema)
        else:
            return None, f"no decoder for message encoding '{enc}' with schema encoding '{schema.encoding}'"
    except Exception as exc:  # the decoder factories raise their own types for bad schemas
        return None, f"schema '{schema.name}' cannot be parsed: {exc}"
    if fn is None:
        return None, f"no decoder for message encoding '{enc}'"
    return fn, None


def stamp_ns(stamp: Any) -> int:
    """Nanoseconds of a ROS time, whichever library decoded it (sec/nanosec, secs/nsecs, to_nsec)."""
    if hasattr(stamp, "nanosec"):
        return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)
    if hasattr(stamp, "nsecs"):
        return int(stamp.secs) * 1_000_000_000 + int(stamp.nsecs)
    if hasattr(stamp, "to_nsec"):
        return int(stamp.to_nsec())
    if isinstance(stamp, dict):
        frac = stamp.get("nanosec", stamp.get("nsec", 0))
        return int(stamp.get("sec", 0)) * 1_000_000_000 + int(frac or 0)
    raise RecordingError(f"unrecognized time stamp {stamp!r}")


ROS_SUFFIXES = (".mcap", ".bag")


def scan(paths: list[Path]) -> tuple[list[Path], list[tuple[Path, str]]]:
    """Recordings among ``paths``: files as given, ROS 2 bag folders, and inside other folders every file
    a reader here reads (by name: MCAP, ROS 1 bags, C3D, BVH, AMC, TRC; by content: a Motive or Nexus CSV,
    or any of these under another name), with every other file skipped and why."""
    from pipeline.io.mocap import MOCAP_SUFFIXES, detect_mocap

    named = {suffix for suffix, kind in MOCAP_SUFFIXES.items() if kind != "csv"}  # a CSV only by its content

    found: list[Path] = []
    skipped: list[tuple[Path, str]] = []
    for p in paths:
        if not (p.is_dir() and not (p / "metadata.yaml").is_file()):
            found.append(p)
            continue
        bags = sorted(q.parent for q in p.rglob("metadata.yaml"))
        for q in sorted(q for q in p.rglob("*") if q.is_file()):
            if any(b in q.parents for b in bags) or q.name.startswith("."):
                continue
            suffix = q.suffix.lower()
            kind = detect_mocap(q)
            if suffix in ROS_SUFFIXES or suffix in named or kind in ("c3d", "bvh", "asf/amc", "trc", "csv"):
                found.append(q)
            elif kind == "asf":
                skipped.append((q, "an ASF skeleton: it is read with the AMC motion beside it"))
            elif suffix == ".csv":
                skipped.append((q, "a CSV that is no Motive or Nexus marker export"))
            else:
                skipped.append((q, "not a recording or motion-capture export"))
        found += bags
    return found, skipped
