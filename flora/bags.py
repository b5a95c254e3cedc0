"""MCAP bags, ROS 2 flavoured, without rclpy.

Bags are written with the ``ros2`` profile, ``ros2msg`` schemas and ``cdr`` message encoding —
the layout rosbag2's MCAP storage writes, so ``ros2 bag``, ``rosbags`` and Foxglove read them.
Messages are plain field dicts (see :mod:`flora_msgs_py.convert`); schema text comes from the
installed ``.msg`` files (:mod:`flora_msgs_py.schemas`).

Crash safety: messages go into compressed chunks of ``chunk_size`` bytes, and each chunk is
flushed to disk when it closes, so a process that dies mid-episode leaves a file readable up to
its last complete chunk. :class:`BagReader` reads such a file, reports it as truncated and names
it; a file that is not MCAP at all raises :class:`BagError` naming the file.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

from mcap.exceptions import EndOfFile, InvalidMagic, McapError
from mcap.records import Channel, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType
from mcap.writer import Writer as McapWriter
from mcap_ros2._dynamic import serialize_dynamic
from mcap_ros2.decoder import DecoderFactory

from flora_msgs_py.schemas import schema_name, schema_text

log = logging.getLogger(__name__)
NS_PER_S = 1_000_000_000


class BagError(ValueError):
    """A bag that cannot be read (or written), with the file it concerns in the message."""


@dataclass(frozen=True)
class BagMessage:
    topic: str
    type_name: str  # "pkg/msg/Type"
    log_time_ns: int
    stamp_ns: int  # header stamp when the message has one, else log time
    msg: Any  # decoded message: attributes named like the .msg fields


@dataclass(frozen=True)
class SerializedBagMessage:
    topic: str
    type_name: str  # "pkg/msg/Type"
    log_time_ns: int
    data: bytes  # CDR, as rclpy publishes it (``Publisher.publish(bytes)``)


class BagWriter:
    """Writes one MCAP bag. Use as a context manager; ``close`` writes the summary and index.

    ``write`` takes a message as a field dict and encodes it; ``write_serialized`` takes CDR bytes
    as rclpy delivers them (``raw=True`` subscriptions), so the recorder node copies without decoding.
    """

    def __init__(
        self,
        path: str | Path,
        chunk_size: int = 256 * 1024,
        compression: str = "zstd",
        metadata: Mapping[str, Mapping[str, str]] | None = None,
    ) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        codecs = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}
        if compression not in codecs:
            raise BagError(f"{self.path}: unknown compression {compression!r} (zstd, lz4, none)")
        self._stream: IO[bytes] = _FlushingFile(self.path.open("wb"), chunk_size)
        self._writer: McapWriter | None = McapWriter(self._stream, chunk_size=chunk_size,
                                                     compression=codecs[compression])
        self._writer.start(profile="ros2", library="flora-ros")
        self._schemas: dict[str, int] = {}
        self._encoders: dict[str, Any] = {}
        self._channels: dict[str, tuple[int, str]] = {}
        self.message_count = 0
        for name, data in (metadata or {}).items():
            self.add_metadata(name, data)

    def add_metadata(self, name: str, data: Mapping[str, Any]) -> None:
        """A named string→string record (values that are not strings are stored as JSON)."""
        self._open().add_metadata(name, {k: v if isinstance(v, str) else json.dumps(v) for k, v in data.items()})

    def write(
        self,
        topic: str,
        type_name: str,
        fields: Mapping[str, Any],
        log_time_ns: int,
        publish_time_ns: int | None = None,
    ) -> None:
        encoder = self._encoders.get(type_name)
        if encoder is None:
            encoder = serialize_dynamic(schema_name(type_name), schema_text(type_name))[schema_name(type_name)]
            self._encoders[type_name] = encoder
        self.write_serialized(topic, type_name, encoder(dict(fields)), log_time_ns, publish_time_ns)

    def write_serialized(
        self, topic: str, type_name: str, data: bytes, log_time_ns: int, publish_time_ns: int | None = None
    ) -> None:
        writer = self._open()
        channel = self._channels.get(topic)
        if channel is None:
            schema_id = self._schemas.get(type_name)
            if schema_id is None:
                schema_id = writer.register_schema(schema_name(type_name), "ros2msg", schema_text(type_name).encode())
                self._schemas[type_name] = schema_id
            channel = (writer.register_channel(topic, "cdr", schema_id), type_name)
            self._channels[topic] = channel
        elif channel[1] != type_name:
            raise BagError(f"{self.path}: topic {topic} is {channel[1]}, not {type_name}")
        writer.add_message(channel[0], log_time=int(log_time_ns), data=bytes(data),
                           publish_time=int(log_time_ns if publish_time_ns is None else publish_time_ns))
        self.message_count += 1

    def _open(self) -> McapWriter:
        if self._writer is None:
            raise BagError(f"{self.path}: bag already closed")
        return self._writer

    def close(self) -> None:
        if self._writer is not None:
            self._writer.finish()
            self._stream.close()
            self._writer = None

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class _FlushingFile:
    """A file that is flushed whenever a chunk's worth of bytes has been written (crash safety)."""

    def __init__(self, raw: IO[bytes], flush_every: int) -> None:
        self._raw = raw
        self._flush_every = flush_every
        self._since_flush = 0

    def write(self, data: bytes) -> int:
        n = self._raw.write(data)
        self._since_flush += len(data)
        if self._since_flush >= self._flush_every:
            self._raw.flush()
            self._since_flush = 0
        return n

    def tell(self) -> int:
        return self._raw.tell()

    def flush(self) -> None:
        self._raw.flush()

    def close(self) -> None:
        self._raw.close()


class BagReader:
    """Reads a bag written by :class:`BagWriter`, rosbag2, or anything producing ROS 2 MCAP.

    Reads sequentially, so a file cut short by a crash yields every message up to its last
    complete chunk; ``truncated`` then becomes True (and ``strict=True`` raises instead).
    """

    def __init__(self, path: str | Path, strict: bool = False) -> None:
        self.path = Path(path)
        self.strict = strict
        self.truncated = False
        if not self.path.is_file():
            raise BagError(f"{self.path}: no such bag file")
        with self.path.open("rb") as stream:
            magic = stream.read(8)
        if len(magic) < 8 or not magic.startswith(b"\x89MCAP"):
            raise BagError(f"{self.path}: not an MCAP file (bad magic bytes)")
        self._decoder = DecoderFactory()
        self._decoders: dict[int, Any] = {}

    def _records(self) -> Iterator[Any]:
        with self.path.open("rb") as stream:
            reader = StreamReader(stream, skip_magic=False, validate_crcs=True)
            try:
                yield from reader.records
            except (EndOfFile, InvalidMagic, McapError, ValueError, EOFError) as exc:
                # A crash leaves a partial chunk or a missing footer: everything before it stands.
                self.truncated = True
                message = f"{self.path}: truncated or corrupt after the last complete record ({type(exc).__name__})"
                if self.strict:
                    raise BagError(message) from exc
                log.warning(message)

    def topics(self) -> dict[str, str]:
        """Topic → ``pkg/msg/Type`` for every channel in the bag."""
        schemas: dict[int, Schema] = {}
        out: dict[str, str] = {}
        for record in self._records():
            if isinstance(record, Schema):
                schemas[record.id] = record
            elif isinstance(record, Channel):
                out[record.topic] = schemas[record.schema_id].name if record.schema_id in schemas else ""
        return out

    def metadata(self) -> dict[str, dict[str, str]]:
        return {r.name: dict(r.metadata) for r in self._records() if isinstance(r, Metadata)}

    def _channel_records(self, topics: Iterable[str] | None) -> Iterator[tuple[Channel, Schema, Message]]:
        """(channel, schema, message record) of every message on ``topics`` (all when None), in file order."""
        wanted = None if topics is None else set(topics)
        schemas: dict[int, Schema] = {}
        channels: dict[int, Channel] = {}
        for record in self._records():
            if isinstance(record, Schema):
                schemas[record.id] = record
            elif isinstance(record, Channel):
                channels[record.id] = record
            elif isinstance(record, Message):
                channel = channels.get(record.channel_id)
                if channel is None:
                    raise BagError(f"{self.path}: message on unknown channel {record.channel_id}")
                if wanted is not None and channel.topic not in wanted:
                    continue
                schema = schemas.get(channel.schema_id)
                if schema is None:
                    raise BagError(f"{self.path}: channel {channel.topic} has no schema")
                yield channel, schema, record

    def serialized(self, topics: Iterable[str] | None = None) -> Iterator[SerializedBagMessage]:
        """Messages as stored (CDR bytes, not decoded) in file order: what a player re-publishes."""
        for channel, schema, record in self._channel_records(topics):
            if channel.message_encoding != "cdr":
                raise BagError(f"{self.path}: {channel.topic} is {channel.message_encoding}, not cdr")
            yield SerializedBagMessage(channel.topic, schema.name, record.log_time, bytes(record.data))

    def messages(self, topics: Iterable[str] | None = None) -> Iterator[BagMessage]:
        """Decoded messages in file order (the order they were written)."""
        for channel, schema, record in self._channel_records(topics):
            decoder = self._decoders.get(schema.id)
            if decoder is None:
                decoder = self._decoder.decoder_for(channel.message_encoding, schema)
                if decoder is None:
                    raise BagError(f"{self.path}: cannot decode {channel.message_encoding} on {channel.topic}")
                self._decoders[schema.id] = decoder
            try:
                msg = decoder(record.data)
            except Exception as exc:  # corrupt payload: name the file, topic and time
                raise BagError(
                    f"{self.path}: cannot decode {schema.name} on {channel.topic} at {record.log_time}: {exc}"
                ) from exc
            header = getattr(msg, "header", None)
            stamp = (
                int(header.stamp.sec) * NS_PER_S + int(header.stamp.nanosec)
                if header is not None and hasattr(header, "stamp")
                else record.log_time
            )
            yield BagMessage(channel.topic, schema.name, record.log_time, stamp, msg)

