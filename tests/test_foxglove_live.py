"""`--foxglove PORT`: the logger (and `dream log replay`) serve the Foxglove WebSocket protocol with the
channels and schemas the MCAP gets, at the MCAP's log times.

Real processes and a real WebSocket client (the `websockets` library, not the SDK that serves): it
reads the advertised channels, subscribes, and decodes each binary frame by its advertised schema.
"""

from __future__ import annotations

import asyncio
import base64
import json
import re
import struct
import subprocess
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, NamedTuple

import pytest
import websockets
from conftest import DREAM, ROOT
from google.protobuf import descriptor_pool, message_factory
from google.protobuf.descriptor_pb2 import FileDescriptorSet
from mcap.reader import make_reader
from websockets.typing import Subprotocol

from base.runtime import free_port
from protocol.messages import LidarScan, decode

#: The SDK's server speaks the Foxglove WebSocket protocol under this name (and v1.1); it refuses
#: the older name "foxglove.websocket.v1" with HTTP 400, although the protocol is the same.
SUBPROTOCOL = Subprotocol("foxglove.sdk.v1")
MESSAGE_DATA = 0x01  # the binary opcode of a message: u8 opcode, u32 subscription id, u64 log time, payload
SCAN, SCENE, BATTERY = "/robot_0/scan", "/scene", "/robot_0/battery"
FRAMES = 3  # frames wanted on every watched channel ...
WATCHED = 4  # ... of this many (`picks`)
RUN = "fxlive"

Frame = tuple[int, bytes]  # (log time, payload)


class Served(NamedTuple):
    """A process that serves, and the file its output goes to (a pipe nobody reads could fill)."""

    proc: subprocess.Popen
    log: Path

    @classmethod
    def start(cls, args: list[str], log: Path) -> Served:
        with log.open("w") as out:
            return cls(subprocess.Popen(DREAM + args, cwd=ROOT, stdin=subprocess.DEVNULL, stdout=out, stderr=out), log)

    def output(self) -> str:
        return self.log.read_text()[-3000:]

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()


def proto_class(name: str, schema_b64: str) -> Any:
    """The message class of an advertised protobuf schema: a base64 FileDescriptorSet."""
    pool = descriptor_pool.DescriptorPool()
    for file in FileDescriptorSet.FromString(base64.b64decode(schema_b64)).file:
        pool.Add(file)  # dependencies come first in the set
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(name))


async def connect(port: int, deadline: float, server: Served) -> Any:
    """The server comes up with its process: try until it accepts, or the process is gone."""
    while True:
        try:
            return await websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=[SUBPROTOCOL], max_size=None)
        except OSError:
            if server.proc.poll() is not None:
                raise AssertionError(
                    f"exited {server.proc.returncode} serving nothing on {port}: {server.output()}"
                ) from None
            if time.monotonic() > deadline:
                raise
            await asyncio.sleep(0.2)


def picks(raw_suffix: str) -> Callable[[dict], bool]:
    """The channels watched: a scan, the scene, a JSON channel, and the raw (msgpack) scan of robot 0."""
    return lambda ch: ch["topic"] in {SCAN, SCENE, BATTERY} or ch["topic"].endswith(raw_suffix)


async def watch(
    port: int, server: Served, wanted: Callable[[dict], bool], timeout: float = 120.0
) -> tuple[dict, dict[str, list]]:
    """Channels advertised on `port` by `server` (topic -> advertisement) and `FRAMES` frames (log time,
    payload) of each of the `WATCHED` channels that `wanted` picks, subscribed to as advertised.

    The SDK (0.30.3) may refuse a subscription sent right after the advertisement ("Unknown channel
    ID", a race on its side): such a subscription is sent again, a moment later."""
    deadline = time.monotonic() + timeout
    ws = await connect(port, deadline, server)
    assert ws.subprotocol == SUBPROTOCOL
    channels: dict[str, dict] = {}
    topic_of: list[str] = []  # subscription id -> topic
    frames: dict[str, list[Frame]] = {}
    statuses: list[str] = []

    async def subscribe(chs: list[dict]) -> None:
        subs = [{"id": len(topic_of) + i, "channelId": ch["id"]} for i, ch in enumerate(chs)]
        topic_of.extend(ch["topic"] for ch in chs)
        await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))

    try:
        while len(frames) < WATCHED or any(len(f) < FRAMES for f in frames.values()):
            try:
                raw = await asyncio.wait_for(ws.recv(), deadline - time.monotonic())
            except websockets.ConnectionClosed as err:
                got = {t: len(f) for t, f in frames.items()}
                raise AssertionError(
                    f"closed ({err}; exit {server.proc.poll()}) with frames {got}; {statuses}"
                ) from None
            if isinstance(raw, str):
                op = json.loads(raw)
                if op["op"] == "advertise":
                    for ch in op["channels"]:
                        channels[ch["topic"]] = ch
                    new = [ch for ch in op["channels"] if wanted(ch) and ch["topic"] not in frames]
                    frames.update({ch["topic"]: [] for ch in new})
                    if new:
                        await subscribe(new)
                elif op["op"] == "status":
                    statuses.append(op["message"])
                    refused = re.fullmatch(r"Unknown channel ID: (\d+)", op["message"])
                    again = [ch for ch in channels.values() if refused and ch["id"] == int(refused[1])]
                    if again and len(statuses) < 20:
                        await asyncio.sleep(0.05)
                        await subscribe(again)
            elif raw[0] == MESSAGE_DATA:
                sub, log_ns = struct.unpack_from("<IQ", raw, 1)
                frames[topic_of[sub]].append((log_ns, bytes(raw[13:])))
    finally:
        await ws.close()
    return channels, frames


def logged(path: Path, topics: set[str]) -> dict[str, set[Frame]]:
    """What the MCAP file holds on `topics`: (log time, data)."""
    out: dict[str, set[Frame]] = {t: set() for t in topics}
    with path.open("rb") as f:
        for _, channel, message in make_reader(f).iter_messages(topics=list(topics)):
            out[channel.topic].add((message.log_time, message.data))
    return out


def check(channels: dict, frames: dict[str, list[Frame]]) -> str:
    """Each frame decodes by its advertised schema; returns the raw scan's topic."""
    raw_topic = next(t for t in frames if not t.startswith("/"))
    scan_ch, scene_ch, battery_ch = channels[SCAN], channels[SCENE], channels[BATTERY]
    assert (scan_ch["encoding"], scan_ch["schemaName"]) == ("protobuf", "foxglove.LaserScan")
    assert (scene_ch["encoding"], scene_ch["schemaName"]) == ("protobuf", "foxglove.SceneUpdate")
    assert (battery_ch["encoding"], battery_ch["schemaEncoding"]) == ("json", "jsonschema")
    assert channels[raw_topic]["encoding"] == "msgpack"
    scan_cls = proto_class("foxglove.LaserScan", scan_ch["schema"])
    scene_cls = proto_class("foxglove.SceneUpdate", scene_ch["schema"])
    for _, data in frames[SCAN]:
        scan = scan_cls.FromString(data)
        assert len(scan.ranges) > 0 and scan.frame_id == "robot_0/base_link"
    scenes = [scene_cls.FromString(data) for _, data in frames[SCENE]]
    ids = {e.id for e in scenes[-1].entities}  # the first ones may come before a robot's first pose
    assert {"walls", "obstacles", "goals", "robot_0", "robot_1"} <= ids, ids
    battery_schema = json.loads(battery_ch["schema"])
    for _, data in frames[BATTERY]:
        assert set(json.loads(data)) == set(battery_schema["required"])
    for _, data in frames[raw_topic]:
        assert isinstance(decode(data), LidarScan)
    return raw_topic


def in_mcap(frames: dict[str, list[Frame]], mcap: Path, topic_in_file: Callable[[str], str]) -> None:
    """Every frame is a message of the MCAP, byte for byte, at the same log time."""
    in_file = logged(mcap, {topic_in_file(t) for t in frames})
    for topic, got in frames.items():
        missing = set(got) - in_file[topic_in_file(topic)]
        assert not missing, f"{topic}: {len(missing)} of {len(got)} frames are not in the MCAP at their log time"


@pytest.fixture(scope="module")
def live(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict, dict]:
    """A short 2-robot mission run with `--foxglove PORT`, watched while it flies."""
    tmp, port = tmp_path_factory.mktemp("fxlive"), free_port()
    mcap = tmp / "run.mcap"
    args = ["run", "--robots", "2", "--seed", "4", "--world", "ideal", "--quiet", "--out", str(mcap)]
    fleet = Served.start(args + ["--summary", str(tmp / "summary.json"), "--foxglove", str(port)], tmp / "run.log")
    try:
        channels, frames = asyncio.run(watch(port, fleet, picks("/robot/0/scan")))
        assert fleet.proc.wait(timeout=240) == 0, fleet.output()
    finally:
        fleet.stop()
    return mcap, channels, frames


def test_run_serves_its_channels_live(live: tuple[Path, dict, dict]) -> None:
    mcap, channels, frames = live
    assert {SCAN, SCENE, BATTERY, "/robot_1/scan", "/tf", "/log"} <= set(channels), sorted(channels)
    check(channels, frames)
    in_mcap(frames, mcap, lambda topic: topic)


def test_replay_serves_what_it_replays(live: tuple[Path, dict, dict], tmp_path: Path) -> None:
    """`dream log replay --foxglove`: the file's own channels, the raw ones re-keyed, at its log times."""
    mcap, recorded, _ = live
    port = free_port()
    args = ["log", "replay", str(mcap), "--run", RUN, "--speed", "2", "--quiet", "--foxglove", str(port)]
    replay = Served.start(args, tmp_path / "replay.log")
    try:
        channels, frames = asyncio.run(watch(port, replay, picks(f"dream/{RUN}/robot/0/scan")))
    finally:
        replay.stop()
    raw_topic = check(channels, frames)
    recorded_raw = next(t for t in recorded if t.endswith("/robot/0/scan"))
    in_mcap(frames, mcap, lambda topic: recorded_raw if topic == raw_topic else topic)


def test_foxglove_flag_alone_means_port_8765() -> None:
    """`--foxglove` without a port serves on 8765; without the flag, the logger serves nothing."""

    def logger_command(*flags: str) -> str:
        proc = subprocess.run(
            DREAM + ["run", "--print-commands", *flags], cwd=ROOT, capture_output=True, text=True, timeout=60
        )
        assert proc.returncode == 0, proc.stderr[-2000:]
        return next(line for line in proc.stdout.splitlines() if line.startswith("dream logger"))

    assert "--foxglove 8765" in logger_command("--foxglove")
    assert "--foxglove 9001" in logger_command("--foxglove", "9001")
    assert "--foxglove" not in logger_command()
