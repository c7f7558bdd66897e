"""Reading a run's MCAP file as a stream, and rewriting a broken one whole.

Both read the file as a stream, record by record, so they work on a file whose writer was killed
(no footer, a torn last chunk): everything up to the damage is read.

A run's file holds two kinds of channels: the raw wire channels (msgpack, what the processes
published: the counts that `dream run` checks) and the channels derived for Foxglove.
"""

from __future__ import annotations

import shlex
import struct
from dataclasses import dataclass, field
from pathlib import Path

from mcap.exceptions import McapError
from mcap.records import Channel, Footer, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

WIRE_ENCODING = "msgpack"


@dataclass
class ChannelInfo:
    topic: str
    encoding: str
    schema: str
    messages: int = 0

    @property
    def wire(self) -> bool:
        """A raw channel: the exact bytes a process published."""
        return self.encoding == WIRE_ENCODING


@dataclass
class LogInfo:
    path: str
    complete: bool = False
    error: str = ""
    records: int = 0  # none: not an MCAP file at all (or cut before its header)
    messages: int = 0
    start_ns: int | None = None
    end_ns: int | None = None
    channels: dict[int, ChannelInfo] = field(default_factory=dict)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)

    @property
    def wire_messages(self) -> int:
        return sum(c.messages for c in self.channels.values() if c.wire)

    @property
    def wire_channels(self) -> int:
        return sum(c.wire for c in self.channels.values())

    @property
    def duration_s(self) -> float:
        return 0.0 if self.start_ns is None or self.end_ns is None else (self.end_ns - self.start_ns) / 1e9


def read_stream(path: Path, on_message=None) -> LogInfo:
    """Walk every readable record; `on_message(schema, channel, message)` sees each message."""
    info = LogInfo(str(path))
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    with path.open("rb") as f:
        try:
            for record in StreamReader(f, skip_magic=False).records:
                info.records += 1
                if isinstance(record, Schema):
                    schemas[record.id] = record
                elif isinstance(record, Channel) and record.id not in channels:  # the summary repeats them
                    channels[record.id] = record
                    schema = schemas.get(record.schema_id)
                    info.channels[record.id] = ChannelInfo(
                        record.topic, record.message_encoding, schema.name if schema else ""
                    )
                elif isinstance(record, Message):
                    info.messages += 1
                    info.channels[record.channel_id].messages += 1
                    t = record.log_time
                    info.start_ns = t if info.start_ns is None else min(info.start_ns, t)
                    info.end_ns = t if info.end_ns is None else max(info.end_ns, t)
                    if on_message:
                        channel = channels[record.channel_id]
                        on_message(schemas.get(channel.schema_id), channel, record)
                elif isinstance(record, Metadata):
                    info.metadata[record.name] = dict(record.metadata)
                elif isinstance(record, Footer):
                    info.complete = True
        # a torn tail: stop at the damage (struct.error: a file shorter than the magic)
        except (McapError, EOFError, ValueError, KeyError, struct.error) as err:
            info.error = f"{type(err).__name__}: {err}" if str(err) else type(err).__name__
    return info


def read_log(path: Path, on_message=None) -> LogInfo:
    """`read_stream` for a path a user gave a `dream log` command: a file with no MCAP record in it
    is a one-line error, not an empty log (a torn one still reads up to the damage)."""
    info = read_stream(path, on_message)
    if not info.records:
        raise SystemExit(no_record(path))
    return info


def no_record(path: Path) -> str:
    """What `read_log` and `dream log recover` say of a file that holds nothing to read."""
    return f"{path}: no MCAP record in it (not an MCAP file, or cut off before its header)"


def recover_hint(info: LogInfo) -> str:
    """The line that says a file is incomplete and how to save what it holds."""
    path = Path(info.path)
    fixed = path.with_name(f"{path.stem}-recovered{path.suffix or '.mcap'}")
    return (
        f"{path} is incomplete (no footer{': ' + info.error if info.error else ''}): "
        f"`dream log recover {shlex.quote(str(path))} {shlex.quote(str(fixed))}` writes a complete copy of what it holds"
    )


def recover(broken: Path, fixed: Path) -> LogInfo:
    """Rewrite every message that can be read from `broken` into a complete file `fixed`."""
    broken.open("rb").close()  # first: a missing or unreadable `broken` leaves no `fixed` behind
    fixed.parent.mkdir(parents=True, exist_ok=True)
    with fixed.open("wb") as out:
        writer = Writer(out, compression=CompressionType.ZSTD)
        writer.start(profile="", library="dream log recover")
        schema_ids: dict[int, int] = {}
        channel_ids: dict[int, int] = {}

        def copy(schema: Schema | None, channel: Channel, msg: Message) -> None:
            if channel.id not in channel_ids:
                sid = 0
                if schema is not None:
                    if schema.id not in schema_ids:
                        schema_ids[schema.id] = writer.register_schema(schema.name, schema.encoding, schema.data)
                    sid = schema_ids[schema.id]
                channel_ids[channel.id] = writer.register_channel(
                    channel.topic, channel.message_encoding, sid, channel.metadata
                )
            writer.add_message(channel_ids[channel.id], msg.log_time, msg.data, msg.publish_time, msg.sequence)

        info = read_stream(broken, copy)
        for name, data in info.metadata.items():
            writer.add_metadata(name, data)
        writer.finish()
    return info
