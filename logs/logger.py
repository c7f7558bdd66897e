"""`dream logger`: every message under the run prefix into one MCAP file, as it came off the wire.

One channel per key expression; each record holds the exact wire bytes, the publisher's timestamp
(Zenoh's, from the publishing session's wall clock) as publish time, and as log time the sim time at
which it arrived (the world's clock as the logger last heard it). Beside these raw msgpack channels
the logger writes channels that Foxglove draws (`logs.foxglove`): protobuf and JSON, on topics that
start with `/`, stamped with their messages' sim time. Every channel of a file is on one sim-time
timeline (`logs.foxglove.FoxgloveView.time_ns`: one epoch per file); wall time is in publish times.
With `--foxglove [PORT]` the logger also serves the Foxglove WebSocket protocol (`FoxgloveLive`):
the same channels, schemas, bytes and log times as the file, so that a Foxglove app connected to
ws://127.0.0.1:PORT watches the run as it flies. Chunks are small, so a logger killed mid-mission
loses little. The Zenoh callback only queues; a writer thread does the file work, decoding and
converting included. A `ctl/logger` query answers how much has been received and written (raw
messages only: they are what the processes published), so that `dream run` can stop the logger only
once everything has arrived.

A full disk ends the file, not the logger (`--on-disk-full close`): a write that finds no room is
cut off the file again, so the file ends on a whole record; the messages that write held and every
later one are counted as dropped, and at the end the logger gives back the room it took at its start
(a ballast) and writes a footer (with no summary section) in it. The fleet never notices: the logger goes on
receiving and answering its query, which says how much was written and how much dropped.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import errno
import functools
import json
import logging
import math
import os
import queue
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, NamedTuple

from google.protobuf.message import Message as ProtoMessage
from mcap.data_stream import RecordBuilder
from mcap.records import DataEnd, Footer
from mcap.writer import MCAP0_MAGIC, CompressionType, Writer
from mcap_protobuf.schema import build_file_descriptor_set

from base.options import ProcessOptions, bounded, option
from base.runtime import stop_on_signals
from logs.foxglove import SIM_TIME_METADATA, FoxgloveView, JsonRecord, JsonSchema, Out, derives_from
from logs.stream import WIRE_ENCODING, read_stream
from protocol.identity import decode_from
from protocol.keys import Keys
from protocol.messages import DecodeError, MissionSpec, Odometry
from protocol.session import ZenohOptions, add_arguments, open_session, options_from_args

if TYPE_CHECKING:  # at run time Zenoh loads in `main`: `dream logger --help` does without it
    import foxglove  # ... and the foxglove SDK where a server starts
    import zenoh

log = logging.getLogger(__name__)
CHUNK_BYTES = 32 * 1024
MISSION_QUERY_S = 2.0
STOP_CHECK_S = 0.5  # the longest a stop request waits while messages keep coming
FINAL_DRAIN_S = 2.0  # the longest the in-flight tail may take once asked to stop
RECEIVE_BUFFER_BYTES = 4 * 1024 * 1024  # the kernel caps it at net.core.rmem_max (4 MiB here)
WATCHED_ROLES = ("world", "agent")
#: The room kept for a footer once the disk is full: DataEnd, Footer and the magic take 50 bytes,
#: which may need a page (or a block) of their own after the last whole chunk.
BALLAST_BYTES = 64 * 1024
NO_ROOM = (errno.ENOSPC, errno.EDQUOT)
ON_DISK_FULL = ("close", "crash")
FOXGLOVE_PORT = 8765  # Foxglove's own default for a WebSocket connection
FOXGLOVE_HOST = "127.0.0.1"  # the fleet's data is nobody else's unless asked (`--foxglove-host`)


class Record(NamedTuple):
    key: str
    data: bytes
    publish_ns: int
    log_ns: int


@dataclass(frozen=True)
class Alive:
    """A liveliness token of a fleet process appeared or vanished."""

    role: str
    index: int
    alive: bool
    log_ns: int


def publish_ns(sample: zenoh.Sample, fallback: int) -> int:
    ts = sample.timestamp
    if ts is None:
        return fallback
    return int(ts.get_time().timestamp() * 1e9)


class WholeRecords:
    """The MCAP file, unbuffered: the writer hands it whole records, and a write that fails (a full
    disk) is cut off the file again, so that the file always ends on a whole record."""

    def __init__(self, path: Path) -> None:
        self._file = path.open("wb", buffering=0)
        self.offset = 0

    def write(self, data: bytes) -> int:
        rest = memoryview(data)
        try:
            while rest:  # a nearly full disk takes only part of a write
                rest = rest[self._file.write(rest) :]
        except OSError:
            self.truncate(self.offset)
            raise
        self.offset += len(data)
        return len(data)

    def truncate(self, offset: int) -> None:
        self._file.truncate(offset)
        self._file.seek(offset)
        self.offset = offset

    def tell(self) -> int:
        return self.offset

    def flush(self) -> None:
        """Unbuffered: every write is already the file's."""

    def close(self) -> None:
        self._file.close()


class Ballast:
    """Room taken on the log's disk at its start, given back when the disk is full: the room the
    footer is then written in. An unnamed file (unlinked as soon as made) with its blocks allocated
    (not a sparse one): closing it gives them back, and a logger that dies gives them back with its
    descriptors, so no file is ever left behind."""

    def __init__(self, beside: Path, size: int = BALLAST_BYTES) -> None:
        path = beside.with_name(beside.name + ".ballast")
        self._fd: int | None = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        os.unlink(path)
        os.posix_fallocate(self._fd, 0, size)

    def free(self) -> None:
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None


def unless_full(method: Callable[..., None]) -> Callable[..., None]:
    """A McapLog write that does nothing once the disk is full, and whose running out of room ends
    the file's writing (`McapLog.out_of_room`) instead of the logger."""

    @functools.wraps(method)
    def guarded(self: McapLog, *args) -> None:
        if self.full:
            return
        try:
            method(self, *args)
        except OSError as err:
            if not self.out_of_room(err):
                raise

    return guarded


class ChannelSchema(NamedTuple):
    """How a channel's messages are encoded and described: the same in the MCAP file and live."""

    message_encoding: str
    name: str
    encoding: str
    data: bytes


#: A raw wire channel: msgpack, no schema (the MCAP's schema id 0; an empty schema over the WebSocket).
WIRE_SCHEMA = ChannelSchema(WIRE_ENCODING, "", "", b"")


_PROTO_SCHEMAS: dict[str, ChannelSchema] = {}


def _proto_schema(cls: type[ProtoMessage]) -> ChannelSchema:
    name = cls.DESCRIPTOR.full_name
    if name not in _PROTO_SCHEMAS:
        data = build_file_descriptor_set(cls).SerializeToString()  # what mcap_protobuf registers too
        _PROTO_SCHEMAS[name] = ChannelSchema("protobuf", name, "protobuf", data)
    return _PROTO_SCHEMAS[name]


@functools.cache
def _json_schema(schema: JsonSchema) -> ChannelSchema:
    return ChannelSchema("json", schema.name, "jsonschema", schema.text.encode())


def schema_of(out: Out) -> ChannelSchema:
    """The schema of a derived message's channel, built once per message type."""
    if isinstance(out.message, JsonRecord):
        return _json_schema(out.message.schema)
    return _proto_schema(type(out.message))


def encoded(out: Out) -> bytes:
    """A derived message's bytes, once for the file and the live server alike."""
    if isinstance(out.message, JsonRecord):
        return json.dumps(out.message.body).encode()
    return out.message.SerializeToString()


def tcp_port(text: str) -> int:
    port = int(text)
    if not 0 <= port <= 65535:
        raise argparse.ArgumentTypeError(f"expected a TCP port 0..65535 (0: any free one), got {text}")
    return port


tcp_port.__name__ = "port"  # argparse names it in "invalid port value"


class FoxgloveLive:
    """A Foxglove WebSocket server (the foxglove-sdk's) beside the file: each channel is advertised
    as its first message comes, with the file's encoding and schema, and every message goes out with
    the file's bytes and log time. Its own SDK context: nothing else logged with the SDK reaches it.
    The SDK sends a channel's messages only to the clients subscribed to it, so an unwatched channel
    costs one call."""

    def __init__(self, port: int, host: str = FOXGLOVE_HOST) -> None:
        import foxglove

        self._sdk = foxglove
        self._context = foxglove.Context()
        try:
            self._server = foxglove.start_server(name="dream", host=host, port=port, context=self._context)
        except RuntimeError as err:  # the SDK's FoxgloveError: a port in use, an unknown host
            raise SystemExit(f"--foxglove: cannot serve on {host}:{port}: {err}") from None
        self.url = f"ws://{host}:{self._server.port}"
        self._channels: dict[str, foxglove.Channel] = {}
        log.info("serving Foxglove on %s", self.url)

    def log(self, topic: str, schema: ChannelSchema, data: bytes, log_ns: int) -> None:
        channel = self._channels.get(topic)
        if channel is None:
            sdk_schema = self._sdk.Schema(name=schema.name, encoding=schema.encoding, data=schema.data)
            channel = self._sdk.Channel(
                topic, message_encoding=schema.message_encoding, schema=sdk_schema, context=self._context
            )
            self._channels[topic] = channel
        channel.log(data, log_time=log_ns)

    def close(self) -> None:
        self._server.stop()


@contextlib.contextmanager
def serving(port: int | None, host: str = FOXGLOVE_HOST) -> Iterator[FoxgloveLive | None]:
    """A Foxglove server for the block on `port`; None (serving nothing) without one."""
    live = None if port is None else FoxgloveLive(port, host)
    try:
        yield live
    finally:
        if live is not None:
            live.close()


class McapLog:
    """An MCAP file: one schemaless msgpack channel per key, and the derived Foxglove channels.

    `on_disk_full`: `close` ends the file readable when the disk is full (the module docstring);
    `crash` lets the error end the logger (no ballast, no footer: `--on-disk-full crash`)."""

    def __init__(self, path: Path, chunk_bytes: int = CHUNK_BYTES, on_disk_full: str = "close") -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        self.path = path
        self._file = WholeRecords(path)
        self._ballast = Ballast(path) if on_disk_full == "close" else None
        # mcap types its output as IO, but uses only `write` and `tell`, which `WholeRecords` has
        self._writer = Writer(self._file, chunk_size=chunk_bytes, compression=CompressionType.ZSTD)  # type: ignore[arg-type]
        self._writer.start(profile="", library="dream")
        self._channels: dict[str, int] = {}
        self._schemas: dict[str, int] = {}
        self._derived_seq: dict[str, int] = {}
        self.offered = 0  # raw messages handed to `write`
        self.written = 0  # ... of them in the file: what the processes published
        self.derived = 0
        self.full = False  # the disk is full: nothing more is written

    @property
    def dropped(self) -> int:
        """Raw messages that found no room on the disk."""
        return self.offered - self.written

    def write(self, rec: Record) -> None:
        self.offered += 1
        self._add(rec)

    @unless_full
    def _add(self, rec: Record) -> None:
        channel = self._channels.get(rec.key)
        if channel is None:
            channel = self._writer.register_channel(topic=rec.key, message_encoding=WIRE_ENCODING, schema_id=0)
            self._channels[rec.key] = channel
        self._writer.add_message(
            channel, log_time=rec.log_ns, publish_time=rec.publish_ns, data=rec.data, sequence=self.written
        )
        self.written += 1

    @unless_full
    def write_derived(self, out: Out, data: bytes) -> None:
        """A Foxglove message (`data`: `encoded(out)`); its publish time is its log time (sim time:
        it has no other)."""
        channel = self._channels.get(out.topic)
        if channel is None:
            channel = self._register(out)
        seq = self._derived_seq.get(out.topic, 0)
        self._derived_seq[out.topic] = seq + 1
        self._writer.add_message(channel, log_time=out.log_ns, publish_time=out.log_ns, data=data, sequence=seq)
        self.derived += 1

    def _register(self, out: Out) -> int:
        schema = schema_of(out)
        if schema.name not in self._schemas:
            self._schemas[schema.name] = self._writer.register_schema(schema.name, schema.encoding, schema.data)
        channel = self._writer.register_channel(
            topic=out.topic, message_encoding=schema.message_encoding, schema_id=self._schemas[schema.name]
        )
        self._channels[out.topic] = channel
        return channel

    @unless_full
    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        self._writer.add_metadata(name, data)

    def out_of_room(self, err: OSError) -> bool:
        """Whether `err` is a full disk this log handles: then it writes no more. The failed write
        left no part of itself in the file (`WholeRecords`); what the file holds is counted from the
        file itself, since the writer had counted the chunk that found no room."""
        if self._ballast is None or err.errno not in NO_ROOM:
            return False
        self.full = True
        kept = read_stream(self.path)
        self.written, self.derived = kept.wire_messages, kept.messages - kept.wire_messages
        log.error(
            "%s: %s: writing no more; it keeps %d messages, every other one is dropped",
            self.path,
            err.strerror,
            self.written,
        )
        return True

    @unless_full
    def _last_chunk(self) -> None:
        self._writer.flush()

    @unless_full
    def _summary(self) -> None:
        self._writer.finish()

    def close(self) -> None:
        """The summary and footer; out of room, a footer alone after the last whole chunk. The file
        is closed and the ballast given back whatever happens."""
        try:
            self._last_chunk()
            end = self._file.offset  # after the last chunk: finish() writes DataEnd and the summary
            self._summary()
            if self.full:
                self._footer(end)
        finally:
            self._file.close()
            if self._ballast is not None:
                self._ballast.free()

    def _footer(self, end: int) -> None:
        """Out of room: what finish() may have begun cut off, the ballast given back, and a footer
        with no summary (stream readers read every record; indexed ones fall back to a scan)."""
        self._file.truncate(end)
        assert self._ballast is not None  # only a log with ballast runs out of room (`out_of_room`)
        self._ballast.free()
        records = RecordBuilder()
        DataEnd(data_section_crc=0).write(records)
        Footer(summary_start=0, summary_offset_start=0, summary_crc=0).write(records)
        self._file.write(records.end() + MCAP0_MAGIC)


class Logger:
    """Queues what arrives (Zenoh threads) and writes it (one writer thread).

    `fetch_mission`, when given, asks the world for the mission: the writer calls it once, at the
    first odometry, if the mission message itself was missed (a logger started after the world).
    `live`, when given, gets every message the file gets, even once the disk is full.
    """

    def __init__(
        self,
        out: McapLog,
        fetch_mission: Callable[[], MissionSpec | None] | None = None,
        live: FoxgloveLive | None = None,
    ) -> None:
        self.out = out
        self.live = live
        self.view = FoxgloveView()
        self.fetch_mission = fetch_mission
        # not a SimpleQueue: in CPython 3.11 its get(timeout) blocks until the next put if a signal
        # (our Ctrl-C) is handled past the timeout, and after a stop nothing more is put
        self.inbox: queue.Queue[Record | Alive] = queue.Queue()
        self.received = 0
        self.rejected = 0
        self._epoch_written = False
        self._lock = threading.Lock()  # Zenoh may call on_sample from several threads

    def on_sample(self, sample: zenoh.Sample) -> None:
        now = time.time_ns()
        with self._lock:
            self.received += 1
        self.inbox.put(Record(str(sample.key_expr), sample.payload.to_bytes(), publish_ns(sample, now), now))

    def on_alive(self, role: str) -> Callable[[int, bool], None]:
        return lambda k, alive: self.inbox.put(Alive(role, k, alive, time.time_ns()))

    def on_query(self, query: zenoh.Query) -> None:
        query.reply(query.key_expr, json.dumps(self.stats()))

    def stats(self) -> dict:
        return {
            "received": self.received,
            "written": self.out.written,
            "derived": self.out.derived,
            "dropped": self.out.dropped,
            "disk_full": self.out.full,
            "rejected": self.rejected,
            "path": str(self.out.path),
        }

    def run(self, stop: threading.Event) -> None:
        while not stop.is_set():  # a steady stream never leaves the inbox idle: look at `stop` anyway
            self.drain(0.05, until=time.monotonic() + STOP_CHECK_S)
        self.drain(0.2, until=time.monotonic() + FINAL_DRAIN_S)  # what is still in flight when asked to stop

    def drain(self, idle: float, until: float = math.inf) -> None:
        """Write records until none arrives for `idle` seconds, or the monotonic clock reaches `until`."""
        while time.monotonic() < until:
            self.write_all(self.view.expire(time.time_ns()))
            try:
                item = self.inbox.get(timeout=idle)
            except queue.Empty:
                return
            if isinstance(item, Record):
                derived = self.derive(item)  # first: a clock tick moves the sim time it is logged at
                rec = item._replace(log_ns=self.view.time_ns(self.view.stamp, item.log_ns))
                self.out.write(rec)
                if self.live is not None:
                    self.live.log(rec.key, WIRE_SCHEMA, rec.data, rec.log_ns)
                self.write_all(derived)
            else:
                self.write_all(self.view.on_alive(item.role, item.index, item.alive, item.log_ns))

    def finish(self) -> None:
        """Write what is left once nothing more can arrive: a process still without its report is lost."""
        self.drain(0.0)
        self.write_all(self.view.expire(None))

    def derive(self, rec: Record) -> list[Out]:
        if not derives_from(rec.key):
            return []
        try:
            msg = decode_from(rec.key, rec.data)
            if isinstance(msg, Odometry) and self.view.mission is None and self.fetch_mission is not None:
                fetch, self.fetch_mission = self.fetch_mission, None
                spec = fetch()
                if spec is not None:
                    self.view.mission = spec
            return self.view.on_message(msg, rec.log_ns)
        except Exception as err:  # malformed (DecodeError), or valid but not drawable: the raw record stays
            self.rejected += 1
            if self.rejected <= 10 or self.rejected % 1000 == 0:  # a flood must not flood the log as well
                log.warning("rejected message #%d on %s: %s: %s", self.rejected, rec.key, type(err).__name__, err)
                return self.view.on_reject(rec.key, err, rec.log_ns)
            return []

    def write_all(self, outs: list[Out]) -> None:
        if not self._epoch_written and self.view.epoch_ns is not None:
            self.out.add_metadata(SIM_TIME_METADATA, {"epoch_ns": str(self.view.epoch_ns)})
            self._epoch_written = True
        for out in outs:
            data = encoded(out)
            self.out.write_derived(out, data)
            if self.live is not None:
                self.live.log(out.topic, schema_of(out), data, out.log_ns)


def mission_fetcher(session: zenoh.Session, keys: Keys) -> Callable[[], MissionSpec | None]:
    """Ask the world's mission queryable (from the writer thread, never a Zenoh callback)."""

    def fetch() -> MissionSpec | None:
        for reply in session.get(keys.mission, timeout=MISSION_QUERY_S):
            if reply.ok is not None:
                try:
                    return decode_from(str(reply.ok.key_expr), reply.ok.payload.to_bytes(), MissionSpec)
                except DecodeError as err:
                    log.warning("the mission the world answered is malformed: %s", err)
        log.warning("no mission from the world: the scene has no walls or obstacles")
        return None

    return fetch


def receiving(options: ZenohOptions, buffer_bytes: int) -> ZenohOptions:
    """The logger's session with room to receive while it cannot read (a paused or slow logger):
    the fleet's reliable publishers block once a subscriber's socket and their own queues are full,
    and the whole lockstep fleet with them (`dream faults run pause-logger`). 0: the system's default."""
    if buffer_bytes:
        options.extra.append(("transport/link/tcp/so_rcvbuf", json.dumps(buffer_bytes)))
    return options


def default_path() -> Path:
    return Path("logs") / (time.strftime("%Y%m%d-%H%M%S") + ".mcap")


@dataclass
class LoggerConfig(ProcessOptions):
    """What `dream logger` is started with (`dream run` writes it for its logger: `dream.config`)."""

    out: Path | None = option(None, "MCAP file to write (default logs/<time>.mcap)", type=Path)
    chunk_bytes: int = option(CHUNK_BYTES, "MCAP chunk size: what a crash may lose", type=bounded(int, 1))
    receive_buffer: int = option(
        RECEIVE_BUFFER_BYTES,
        "socket receive buffer: what the fleet may send while the logger cannot read (0: the system's default)",
        type=bounded(int, 0),
        metavar="BYTES",
    )
    on_disk_full: str = option(
        "close",
        "close: stop writing, count what does not fit as dropped and close the file readable (a ballast of "
        f"{BALLAST_BYTES // 1024} KiB taken on its disk keeps the room for its footer); crash: let the error end "
        "the logger",
        choices=ON_DISK_FULL,
    )
    foxglove: int | None = option(
        None,
        "also serve the Foxglove WebSocket protocol on this port, with the file's channels (Foxglove: "
        f"Open connection, ws://localhost:PORT); the flag alone: port {FOXGLOVE_PORT}; 0: any free port",
        type=tcp_port,
        metavar="PORT",
    )
    foxglove_host: str = option(
        FOXGLOVE_HOST, "the address the Foxglove server binds to (0.0.0.0: every one)", metavar="HOST"
    )

    @classmethod
    def add_arguments(
        cls, parser: argparse.ArgumentParser | argparse._ArgumentGroup, only: Sequence[str] | None = None
    ) -> None:
        """Every option's argument; `--foxglove` may come without a value (argparse's `nargs="?"`,
        which `option` does not spell)."""
        names = [f.name for f in dataclasses.fields(cls) if only is None or f.name in only]
        super().add_arguments(parser, [n for n in names if n != "foxglove"])
        if "foxglove" in names:
            meta = {f.name: f.metadata for f in dataclasses.fields(cls)}["foxglove"]
            parser.add_argument(
                "--foxglove",
                dest="foxglove",
                nargs="?",
                const=FOXGLOVE_PORT,
                default=None,
                type=meta["type"],
                metavar=meta["metavar"],
                help=meta["help"],
            )


def build_parser(parser: argparse.ArgumentParser) -> None:
    LoggerConfig.add_arguments(parser)
    add_arguments(parser)


def main(args: argparse.Namespace) -> int:
    from protocol.bus import Bus

    cfg = LoggerConfig.from_args(args)
    stop = stop_on_signals()
    keys = Keys(cfg.run)
    # before the file is made: a port in use ends the logger with nothing written
    live = None if cfg.foxglove is None else FoxgloveLive(cfg.foxglove, cfg.foxglove_host)
    out = McapLog(cfg.out or default_path(), cfg.chunk_bytes, cfg.on_disk_full)
    try:  # whatever happens, the file gets its footer
        with (
            open_session(receiving(options_from_args(args), cfg.receive_buffer)) as session,
            Bus(session, keys, "logger") as bus,
        ):
            logger = Logger(out, mission_fetcher(session, keys), live)
            bus.listen(keys.all, logger.on_sample)
            bus.serve(keys.ctl("logger"), logger.on_query)
            for role in WATCHED_ROLES:
                bus.watch_alive(role, logger.on_alive(role))
            bus.declare_alive("logger")
            log.info("recording %s to %s", keys.all, out.path)
            logger.run(stop)
            bus.close()  # nothing more arrives: what is in the inbox is all there is
            logger.finish()
    finally:
        out.close()
        if live is not None:
            live.close()
    log.info("wrote %d messages and %d for Foxglove to %s", out.written, out.derived, out.path)
    if out.full:
        log.warning(
            "the disk was full: %d messages dropped for lack of room; %s holds what fitted", out.dropped, out.path
        )
    return 0
