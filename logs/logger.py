"""`dream logger`: every message under the run prefix into one MCAP file, as it came off the wire.

One channel per key expression; each record holds the exact wire bytes, the publisher's timestamp
(Zenoh's, from the publishing session's clock) as publish time and the arrival time as log time.
Beside these raw msgpack channels the logger writes channels that Foxglove draws (`logs.foxglove`):
protobuf and JSON, on topics that start with `/`, stamped with sim time.
Chunks are small, so a logger killed mid-mission loses little. The Zenoh callback only queues; a
writer thread does the file work, decoding and converting included. A `ctl/logger` query answers
how much has been received and written (raw messages only: they are what the processes published),
so that `dream run` can stop the logger only once everything has arrived.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import queue
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import NamedTuple

import zenoh
from mcap.writer import CompressionType, Writer
from mcap_protobuf.schema import register_schema

from dream.runtime import stop_event
from logs.foxglove import SIM_TIME_METADATA, FoxgloveView, JsonRecord, Out, derives_from
from logs.stream import WIRE_ENCODING
from protocol.bus import Bus
from protocol.keys import Keys
from protocol.identity import decode_from
from protocol.messages import DecodeError, MissionSpec, Odometry
from protocol.session import ZenohOptions, add_arguments, open_session, options_from_args

log = logging.getLogger(__name__)
CHUNK_BYTES = 32 * 1024
MISSION_QUERY_S = 2.0
STOP_CHECK_S = 0.5     # the longest a stop request waits while messages keep coming
FINAL_DRAIN_S = 2.0    # the longest the in-flight tail may take once asked to stop
RECEIVE_BUFFER_BYTES = 4 * 1024 * 1024   # the kernel caps it at net.core.rmem_max (4 MiB here)
WATCHED_ROLES = ("world", "agent")


class Record(NamedTuple):
    key: str
    data: bytes
    publish_ns: int
    log_ns: int


class Alive(NamedTuple):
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


class McapLog:
    """An MCAP file: one schemaless msgpack channel per key, and the derived Foxglove channels."""

    def __init__(self, path: Path, chunk_bytes: int = CHUNK_BYTES) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        self.path = path
        self._file = path.open("wb")
        self._writer = Writer(self._file, chunk_size=chunk_bytes, compression=CompressionType.ZSTD)
        self._writer.start(profile="", library="dream")
        self._channels: dict[str, int] = {}
        self._schemas: dict[str, int] = {}
        self._derived_seq: dict[str, int] = {}
        self.written = 0   # raw messages: what the processes published
        self.derived = 0

    def write(self, rec: Record) -> None:
        channel = self._channels.get(rec.key)
        if channel is None:
            channel = self._writer.register_channel(topic=rec.key, message_encoding=WIRE_ENCODING, schema_id=0)
            self._channels[rec.key] = channel
        self._writer.add_message(channel, log_time=rec.log_ns, publish_time=rec.publish_ns, data=rec.data,
                                 sequence=self.written)
        self.written += 1

    def write_derived(self, out: Out) -> None:
        """A Foxglove message; its publish time is its log time (sim time: it has no other)."""
        if isinstance(out.message, JsonRecord):
            data = json.dumps(out.message.body).encode()
        else:
            data = out.message.SerializeToString()
        channel = self._channels.get(out.topic)
        if channel is None:
            channel = self._register(out)
        seq = self._derived_seq.get(out.topic, 0)
        self._derived_seq[out.topic] = seq + 1
        self._writer.add_message(channel, log_time=out.log_ns, publish_time=out.log_ns, data=data, sequence=seq)
        self.derived += 1

    def _register(self, out: Out) -> int:
        if isinstance(out.message, JsonRecord):
            name, encoding = out.message.schema.name, "json"
            if name not in self._schemas:
                self._schemas[name] = self._writer.register_schema(name, "jsonschema",
                                                                   out.message.schema.text.encode())
        else:
            name, encoding = out.message.DESCRIPTOR.full_name, "protobuf"
            if name not in self._schemas:
                self._schemas[name] = register_schema(self._writer, type(out.message))
        channel = self._writer.register_channel(topic=out.topic, message_encoding=encoding,
                                                schema_id=self._schemas[name])
        self._channels[out.topic] = channel
        return channel

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        self._writer.add_metadata(name, data)

    def close(self) -> None:
        self._writer.finish()
        self._file.close()


class Logger:
    """Queues what arrives (Zenoh threads) and writes it (one writer thread).

    `fetch_mission`, when given, asks the world for the mission: the writer calls it once, at the
    first odometry, if the mission message itself was missed (a logger started after the world).
    """

    def __init__(self, out: McapLog, fetch_mission: Callable[[], MissionSpec | None] | None = None) -> None:
        self.out = out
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
        return {"received": self.received, "written": self.out.written, "derived": self.out.derived,
                "rejected": self.rejected, "path": str(self.out.path)}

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
                self.out.write(item)
                self.write_all(self.derive(item))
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
        except Exception as err:   # malformed (DecodeError), or valid but not drawable: the raw record stays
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
            self.out.write_derived(out)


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


def build_parser(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--run", default="default", help="run id: the key prefix is dream/<run>")
    parser.add_argument("--out", type=Path, default=None, help="MCAP file to write (default logs/<time>.mcap)")
    parser.add_argument("--chunk-bytes", type=int, default=CHUNK_BYTES, help="MCAP chunk size: what a crash may lose")
    parser.add_argument("--receive-buffer", type=int, default=RECEIVE_BUFFER_BYTES, metavar="BYTES",
                        help="socket receive buffer: what the fleet may send while the logger cannot read "
                             "(0: the system's default)")
    add_arguments(parser)


def main(args: argparse.Namespace) -> int:
    stop = stop_event()
    keys = Keys(args.run)
    out = McapLog(args.out or default_path(), args.chunk_bytes)
    try:   # whatever happens, the file gets its footer
        with open_session(receiving(options_from_args(args), args.receive_buffer)) as session:
            logger = Logger(out, mission_fetcher(session, keys))
            bus = Bus(session, keys, "logger")
            subscriber = session.declare_subscriber(keys.all, logger.on_sample)
            queryable = session.declare_queryable(keys.ctl("logger"), logger.on_query)
            for role in WATCHED_ROLES:
                bus.watch_alive(role, logger.on_alive(role))
            bus.declare_alive("logger")
            log.info("recording %s to %s", keys.all, out.path)
            logger.run(stop)
            bus.close()
            queryable.undeclare()
            subscriber.undeclare()
            logger.finish()
    finally:
        out.close()
    log.info("wrote %d messages and %d for Foxglove to %s", out.written, out.derived, out.path)
    return 0
