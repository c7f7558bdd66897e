"""`dream log replay PATH.mcap`: put a recorded run back on Zenoh, so that it drives a logger or any
subscriber again.

Only the raw wire channels are replayed, byte for byte and in the order they were logged; the
Foxglove channels are the logger's own work and a logger listening to the replay derives them anew.
Pace is sim time: each message waits until its sim `stamp`, scaled by `--speed`, is due (a lockstep
run's publish times follow how fast its agents answered, not the sim clock). `--run` re-keys every
message under another run id, so that a replay never mixes with the run it came from.
`--foxglove [PORT]` serves the Foxglove WebSocket protocol as well (`logs.logger.FoxgloveLive`): the
file's own channels, the raw ones (re-keyed) as they are published and the Foxglove ones the logger
derived as they come in the file (each right after what it was derived from), at their recorded log
times; a Foxglove app watches the recording without a logger.
"""

from __future__ import annotations

import argparse
import logging
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from mcap.records import Channel, Message, Schema
from tqdm import tqdm

from base.runtime import stop_on_signals
from logs.logger import WIRE_SCHEMA, ChannelSchema, FoxgloveLive, LoggerConfig, serving
from logs.stream import WIRE_ENCODING, LogInfo, read_log, read_stream
from protocol.keys import Keys
from protocol.messages import DecodeError, decode
from protocol.session import add_arguments, open_session, options_from_args

if TYPE_CHECKING:  # at run time Zenoh loads where a session is used: `dream log replay --help` does without
    import zenoh

log = logging.getLogger(__name__)
LOGGER_WAIT_S = 60.0


class Stopped(Exception):
    """Asked to stop (Ctrl-C) in the middle of a replay."""


@dataclass
class Replayed:
    messages: int
    channels: int
    run: str
    wall_s: float


def recorded_run(info: LogInfo) -> str:
    """The one run id of every wire key `dream/<run>/...` in the file."""
    runs = {
        c.topic.split("/")[1] if c.topic.startswith("dream/") and c.topic.count("/") >= 2 else None
        for c in info.channels.values()
        if c.wire
    }
    if len(runs) != 1 or None in runs:
        raise ValueError(f"{info.path}: expected the wire channels of one run, found runs {sorted(map(str, runs))}")
    run = runs.pop()
    assert run is not None  # ruled out above
    return run


class Pacer:
    """Holds each message until its sim stamp is due: wall = start + (stamp - first stamp) / speed."""

    def __init__(self, speed: float | None, stop: threading.Event) -> None:
        self.speed = speed
        self.stop = stop
        self.start: tuple[float, float] | None = None  # (wall, stamp) of the first message

    def wait(self, data: bytes) -> None:
        if self.speed is None:
            return
        try:
            stamp = decode(data).stamp
        except DecodeError:
            return  # it was garbage when recorded too: send it at once
        now = time.monotonic()
        if self.start is None:
            self.start = (now, stamp)
            return
        due = self.start[0] + (stamp - self.start[1]) / self.speed
        if due > now and self.stop.wait(due - now):
            raise Stopped


def replay(
    session: zenoh.Session,
    info: LogInfo,
    run: str | None = None,
    speed: float | None = 1.0,
    stop: threading.Event | None = None,
    progress: bool = True,
    live: FoxgloveLive | None = None,
) -> Replayed:
    """Publish the wire messages of the file that `info` describes (a first pass over it) on
    `session`, under `run`; `speed=None` sends them as fast as possible. `live` serves every channel."""
    import zenoh

    stop = stop or threading.Event()
    recorded = recorded_run(info)
    target = run or recorded
    old, new = Keys(recorded).prefix, Keys(target).prefix
    pacer = Pacer(speed, stop)
    publishers: dict[int, zenoh.Publisher] = {}
    bar = tqdm(total=info.wire_messages, unit="msg", disable=not progress, file=sys.stderr, desc="replay")
    sent = 0

    def send(schema: Schema | None, channel: Channel, msg: Message) -> None:
        nonlocal sent
        if channel.message_encoding != WIRE_ENCODING:
            if live is not None:
                described = (schema.name, schema.encoding, schema.data) if schema else ("", "", b"")
                live.log(channel.topic, ChannelSchema(channel.message_encoding, *described), msg.data, msg.log_time)
            return
        if stop.is_set():
            raise Stopped
        pub = publishers.get(channel.id)
        if pub is None:
            pub = session.declare_publisher(
                new + channel.topic[len(old) :], express=True, congestion_control=zenoh.CongestionControl.BLOCK
            )
            publishers[channel.id] = pub
        pacer.wait(msg.data)
        pub.put(msg.data)
        if live is not None:
            live.log(new + channel.topic[len(old) :], WIRE_SCHEMA, msg.data, msg.log_time)
        sent += 1
        bar.update()

    t0 = time.monotonic()
    try:
        read_stream(Path(info.path), send)
    finally:
        bar.close()
        for pub in publishers.values():
            pub.undeclare()
    return Replayed(sent, len(publishers), target, time.monotonic() - t0)


def wait_for_logger(session: zenoh.Session, keys: Keys, stop: threading.Event) -> bool:
    from protocol.bus import Bus

    bus = Bus(session, keys, "replay")
    up = threading.Event()
    bus.watch_alive("logger", lambda k, alive: up.set() if alive else None)
    deadline = time.monotonic() + LOGGER_WAIT_S
    while not up.wait(0.1) and not stop.is_set() and time.monotonic() < deadline:
        pass
    bus.close()
    return up.is_set()


def build_parser(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("path", type=Path, help="an MCAP file written by `dream logger` (a truncated one will do)")
    parser.add_argument("--run", default=None, help="publish under dream/<RUN> instead of the recorded run id")
    pace = parser.add_mutually_exclusive_group()
    pace.add_argument("--speed", type=float, default=1.0, help="sim seconds replayed per wall second")
    pace.add_argument("--as-fast-as-possible", action="store_true", help="no pacing: every message at once")
    parser.add_argument(
        "--expect-logger",
        action="store_true",
        help=f"wait (up to {LOGGER_WAIT_S:.0f} s) for a logger of the target run before replaying",
    )
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    LoggerConfig.add_arguments(parser, only=("foxglove", "foxglove_host"))
    add_arguments(parser)


def main(args: argparse.Namespace) -> int:
    if not args.as_fast_as_possible and args.speed <= 0:
        raise SystemExit("--speed must be positive")
    stop = stop_on_signals()
    info = read_log(args.path)
    try:
        run = Keys(args.run or recorded_run(info)).run
    except ValueError as err:
        raise SystemExit(str(err)) from None
    with open_session(options_from_args(args)) as session, serving(args.foxglove, args.foxglove_host) as live:
        if args.expect_logger and not wait_for_logger(session, Keys(run), stop):
            log.error("no logger of run %s showed up", run)
            return 1
        try:
            done = replay(
                session,
                info,
                run,
                None if args.as_fast_as_possible else args.speed,
                stop,
                progress=not args.quiet,
                live=live,
            )
        except Stopped:
            log.warning("stopped before the end")
            return 1
    print(f"replayed {done.messages} messages on {done.channels} channels as dream/{done.run} in {done.wall_s:.1f} s")
    return 0
