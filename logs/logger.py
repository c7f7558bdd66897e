"""`dream logger`: every message under the run prefix into one MCAP file, as it came off the wire.

One channel per key expression; each record holds the exact wire bytes, the publisher's timestamp
(Zenoh's, from the publishing session's clock) as publish time and the arrival time as log time.
Chunks are small, so a logger killed mid-mission loses little. The Zenoh callback only queues; a
writer thread does the file work. A `ctl/logger` query answers how much has been received and
written, so that `dream run` can stop the logger only once everything has arrived.
"""

from __future__ import annotations

import argparse
import json
import logging
import queue
import threading
import time
from pathlib import Path
from typing import NamedTuple

import zenoh
from mcap.writer import CompressionType, Writer

from dream.runtime import stop_event
from protocol.bus import Bus
from protocol.keys import Keys
from protocol.session import add_arguments, open_session, options_from_args

log = logging.getLogger(__name__)
CHUNK_BYTES = 32 * 1024
WIRE_ENCODING = "msgpack"


class Record(NamedTuple):
    key: str
    data: bytes
    publish_ns: int
    log_ns: int


def publish_ns(sample: zenoh.Sample, fallback: int) -> int:
    ts = sample.timestamp
    if ts is None:
        return fallback
    return int(ts.get_time().timestamp() * 1e9)


class McapLog:
    """An MCAP file with one schemaless msgpack channel per key."""

    def __init__(self, path: Path, chunk_bytes: int = CHUNK_BYTES) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        self.path = path
        self._file = path.open("wb")
        self._writer = Writer(self._file, chunk_size=chunk_bytes, compression=CompressionType.ZSTD)
        self._writer.start(profile="", library="dream")
        self._channels: dict[str, int] = {}
        self.written = 0

    def write(self, rec: Record) -> None:
        channel = self._channels.get(rec.key)
        if channel is None:
            channel = self._writer.register_channel(topic=rec.key, message_encoding=WIRE_ENCODING, schema_id=0)
            self._channels[rec.key] = channel
        self._writer.add_message(channel, log_time=rec.log_ns, publish_time=rec.publish_ns, data=rec.data,
                                 sequence=self.written)
        self.written += 1

    def close(self) -> None:
        self._writer.finish()
        self._file.close()


class Logger:
    def __init__(self, out: McapLog) -> None:
        self.out = out
        self.inbox: queue.SimpleQueue[Record] = queue.SimpleQueue()
        self.received = 0
        self._lock = threading.Lock()  # Zenoh may call on_sample from several threads

    def on_sample(self, sample: zenoh.Sample) -> None:
        now = time.time_ns()
        with self._lock:
            self.received += 1
        self.inbox.put(Record(str(sample.key_expr), sample.payload.to_bytes(), publish_ns(sample, now), now))

    def on_query(self, query: zenoh.Query) -> None:
        query.reply(query.key_expr, json.dumps(self.stats()))

    def stats(self) -> dict:
        return {"received": self.received, "written": self.out.written, "path": str(self.out.path)}

    def run(self, stop: threading.Event) -> None:
        while not stop.is_set():
            self.drain(0.05)
        self.drain(0.2)  # what is still in flight when asked to stop

    def drain(self, idle: float) -> None:
        """Write records until none arrives for `idle` seconds."""
        while True:
            try:
                self.out.write(self.inbox.get(timeout=idle))
            except queue.Empty:
                return


def default_path() -> Path:
    return Path("logs") / (time.strftime("%Y%m%d-%H%M%S") + ".mcap")


def build_parser(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--run", default="default", help="run id: the key prefix is dream/<run>")
    parser.add_argument("--out", type=Path, default=None, help="MCAP file to write (default logs/<time>.mcap)")
    parser.add_argument("--chunk-bytes", type=int, default=CHUNK_BYTES, help="MCAP chunk size: what a crash may lose")
    add_arguments(parser)


def main(args: argparse.Namespace) -> int:
    stop = stop_event()
    keys = Keys(args.run)
    out = McapLog(args.out or default_path(), args.chunk_bytes)
    with open_session(options_from_args(args)) as session:
        logger = Logger(out)
        bus = Bus(session, keys, "logger")
        subscriber = session.declare_subscriber(keys.all, logger.on_sample)
        queryable = session.declare_queryable(keys.ctl("logger"), logger.on_query)
        bus.declare_alive("logger")
        log.info("recording %s to %s", keys.all, out.path)
        logger.run(stop)
        bus.close()
        queryable.undeclare()
        subscriber.undeclare()
        logger.drain(0.0)
    out.close()
    log.info("wrote %d messages to %s", out.written, out.path)
    return 0
