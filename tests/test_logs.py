"""The logger and the log tools on real files: a SIGKILLed logger's file is recovered up to its last chunk."""

from __future__ import annotations

import argparse
import json
import math
import signal
import subprocess
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest
from conftest import DREAM, ROOT, dream_run, spawn

from logs.logger import CHUNK_BYTES, Logger
from logs.logger import build_parser as logger_build_parser
from logs.logger import main as logger_main
from logs.stream import read_stream
from protocol.bus import Bus
from protocol.keys import Keys
from protocol.messages import VelocityCommand, decode, encode
from protocol.session import open_session

KEYS = Keys("logs-test")


@contextmanager
def running_logger(path: Path, hub, endpoint: str) -> Iterator[tuple[subprocess.Popen, Bus]]:
    """A real logger process recording KEYS into `path`, up and listening, and a bus to feed it."""
    logger = spawn("logger", "--run", KEYS.run, "--out", str(path), "--connect", endpoint)
    with open_session(hub) as session:
        bus = Bus(session, KEYS, "test")
        up = threading.Event()
        bus.watch_alive("logger", lambda k, alive: up.set() if alive else None)
        assert up.wait(60)
        yield logger, bus


def logger_written(session) -> int:
    for reply in session.get(KEYS.ctl("logger"), timeout=2.0):
        if reply.ok is not None:
            return json.loads(reply.ok.payload.to_bytes())["written"]
    return -1


def test_killed_logger_loses_at_most_its_last_chunk(tmp_path: Path, hub, endpoint) -> None:
    path = tmp_path / "killed.mcap"
    with running_logger(path, hub, endpoint) as (logger, bus):
        session = bus.session
        sent = 3000
        for i in range(sent):
            bus.publish(KEYS.cmd_vel(0), VelocityCommand(robot=0, tick=i, v=0.1))
        deadline = time.monotonic() + 20
        while logger_written(session) < sent and time.monotonic() < deadline:
            time.sleep(0.05)
        assert logger_written(session) == sent
        logger.send_signal(signal.SIGKILL)
        logger.wait()
    info = read_stream(path)
    assert not info.complete
    fixed = tmp_path / "fixed.mcap"
    out = subprocess.run(
        DREAM + ["log", "recover", str(path), str(fixed)], cwd=ROOT, capture_output=True, text=True, check=True
    ).stdout
    recovered: list[int] = []

    def keep_wire(schema, channel, msg) -> None:
        if channel.message_encoding == "msgpack":  # the commands, not what the logger derived from them
            recovered.append(decode(msg.data).seq)

    fixed_info = read_stream(fixed, keep_wire)
    assert fixed_info.complete and f"({len(recovered)} raw)" in out
    assert recovered == list(range(len(recovered))), "a prefix of what was sent, in order, nothing skipped"
    wire = len(encode(VelocityCommand(robot=0, tick=0, v=0.1, sender="test")))
    assert sent - len(recovered) <= CHUNK_BYTES // wire + 1, "lost more than one chunk"
    assert len(recovered) > 0


def test_log_info_reports_channels_and_completeness(tmp_path: Path) -> None:
    summary = dream_run(tmp_path, "--robots", "1", "--seed", "1", "--world", "ideal")
    out = subprocess.run(
        DREAM + ["log", "info", summary["mcap"], "--json"], cwd=ROOT, capture_output=True, text=True, check=True
    ).stdout
    info = json.loads(out)
    assert info["complete"] and info["wire_messages"] == summary["messages_logged"] == summary["messages_published"]
    wire = [c for c in info["channels"] if c["encoding"] == "msgpack"]
    assert len(wire) == info["wire_channels"] == summary["channels"]
    assert sum(c["messages"] for c in wire) == info["wire_messages"]
    assert sum(c["messages"] for c in info["channels"]) == info["messages"] > info["wire_messages"]
    assert {c["encoding"] for c in info["channels"]} == {"msgpack", "protobuf", "json"}
    assert all(c["schema"] == "" for c in wire), "the wire channels are schemaless msgpack, as they came"


def test_logger_stops_under_a_steady_stream(tmp_path: Path, hub, endpoint) -> None:
    """A stop request is seen even while messages keep coming faster than the logger's idle timeout."""
    path = tmp_path / "stream.mcap"
    with running_logger(path, hub, endpoint) as (logger, bus):
        done = threading.Event()

        def stream() -> None:
            tick = 0
            while not done.wait(0.005):  # 200 Hz: never 50 ms of quiet
                bus.publish(KEYS.cmd_vel(0), VelocityCommand(robot=0, tick=tick, v=0.1))
                tick += 1

        streamer = threading.Thread(target=stream)
        streamer.start()
        try:
            time.sleep(1.0)
            logger.send_signal(signal.SIGINT)
            t0 = time.monotonic()
            assert logger.wait(10) == 0
            assert time.monotonic() - t0 < 5.0
        finally:
            done.set()
            streamer.join()
    assert read_stream(path).complete


def test_a_logger_that_raises_mid_run_still_closes_a_complete_mcap(tmp_path: Path, hub, endpoint, monkeypatch) -> None:
    """The logger's writer loop fails (an error injected after its first few records, in a real
    logger on a real session): the error ends it, and the file it leaves has its footer."""
    path = tmp_path / "raised.mcap"
    drain = Logger.drain

    def drain_then_fail(self: Logger, idle: float, until: float = math.inf) -> None:
        drain(self, idle, until)
        if self.out.written >= 5:
            raise RuntimeError("injected")

    monkeypatch.setattr(Logger, "drain", drain_then_fail)
    parser = argparse.ArgumentParser()
    logger_build_parser(parser)
    args = parser.parse_args(["--run", KEYS.run, "--out", str(path), "--connect", endpoint])
    done = threading.Event()

    def feed() -> None:  # once the logger is up, a steady stream until the test is over
        with open_session(hub) as session, Bus(session, KEYS, "test") as bus:
            up = threading.Event()
            bus.watch_alive("logger", lambda k, alive: up.set() if alive else None)
            up.wait(60)
            tick = 0
            while not done.wait(0.01):
                bus.publish(KEYS.cmd_vel(0), VelocityCommand(robot=0, tick=tick, v=0.1))
                tick += 1

    feeder = threading.Thread(target=feed)
    feeder.start()
    try:
        with pytest.raises(RuntimeError, match="injected"):
            logger_main(args)
    finally:
        done.set()
        feeder.join()
    info = read_stream(path)
    assert info.complete and info.messages >= 5
