"""The wire format: every message round-trips; anything malformed raises DecodeError and nothing else."""

from __future__ import annotations

import math

import msgpack
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dream.faults.mutants import mutants
from protocol.keys import Keys
from protocol.messages import (
    MAX_PAYLOAD_BYTES,
    MESSAGE_TYPES,
    SCHEMA_VERSION,
    TYPE_KEY,
    VERSION_KEY,
    AllocMessage,
    AllocPart,
    BatteryState,
    ClockTick,
    DecodeError,
    GoalBeacon,
    LidarScan,
    LocalMap,
    MissionSpec,
    Obstacle,
    Odometry,
    Pose2D,
    PoseEstimate,
    ProcessReport,
    RadioLinks,
    RobotStatus,
    TaskState,
    VelocityCommand,
    WorldTruth,
    decode,
    encode,
)

HEADER = dict(sender="agent/2", incarnation=1_797_000_000_123_456_789, seq=41, stamp=12.5)
SAMPLES = [
    ClockTick(**HEADER, tick=125, dt=0.1, lockstep=True),
    LidarScan(
        **HEADER,
        robot=2,
        tick=125,
        angle_min=-1.5620696,
        angle_increment=0.0174533,
        range_max=5.0,
        ranges=tuple(0.25 * (i % 20) for i in range(180)),
    ),
    Odometry(**HEADER, robot=2, tick=125, x=1.25, y=-3.5, yaw=0.75, v=0.5, omega=-0.25, collisions=1),
    PoseEstimate(
        **HEADER, robot=2, tick=125, x=1.5, y=-3.25, yaw=0.5, odom_x=1.25, odom_y=-3.5, odom_yaw=0.75, matched=True
    ),
    VelocityCommand(**HEADER, robot=2, tick=125, v=0.25, omega=1.0),
    BatteryState(**HEADER, robot=2, soc=0.5, voltage=24.5, current=2.25, energy_wh=3.5, depleted=False),
    TaskState(
        **HEADER,
        robot=2,
        phase="to_home",
        goal=-1,
        target_x=1.0,
        target_y=2.0,
        goals_reached=(2, 0),
        goals_dropped=(5,),
        distance_m=7.25,
        turn_rad=3.5,
        energy_wh=0.25,
    ),
    RobotStatus(**HEADER, robot=2, state="watchdog", rejected=3, detail="no scan"),
    MissionSpec(
        **HEADER,
        seed=7,
        arena=10.0,
        dt=0.1,
        obstacles=(
            Obstacle(shape="box", x=1.0, y=2.0, yaw=0.5, size_x=0.5, size_y=0.75),
            Obstacle(shape="cylinder", x=-1.0, y=0.0, size_x=0.5, size_y=0.5),
        ),
        starts=(Pose2D(x=1.0, y=1.0, yaw=0.0),),
        goals=(Pose2D(x=2.0, y=2.0),),
        homes=(Pose2D(x=1.0, y=1.0),),
        assignment=(0,),
        goal_radius=0.3,
    ),
    AllocMessage(
        **HEADER,
        robot=2,
        view="3f2a",
        attempt=1,
        members=(0, 2, 4),
        open_goals=(1, 3),
        parts=(AllocPart(values=(1.5, -2.0, 0.25, 0.75, 2.0)), AllocPart(values=(0.5,) * 128)),
    ),
    ProcessReport(**HEADER, role="agent", index=2, published=1234, rejected=5, extra='{"a": 1}'),
    WorldTruth(
        **HEADER,
        tick=125,
        x=(1.25, -3.5),
        y=(0.5, 2.0),
        yaw=(0.75, -0.25),
        collisions=(0, 1),
        in_contact=(1,),
        goal=(2, -1),
        dock=(-1, 0),
    ),
    GoalBeacon(**HEADER, tick=125, robot=2, goal=1),
    RadioLinks(**HEADER, tick=125, range_m=3.0, pairs=(0, 1, 1, 2)),
    LocalMap(
        **HEADER,
        robot=2,
        tick=125,
        resolution=0.05,
        origin_x=-5.25,
        origin_y=-5.25,
        width=210,
        height=210,
        row0=32,
        rows=32,
        cells=bytes(range(256)) * 3,
    ),
]
MAP = SAMPLES[-1]


def test_samples_cover_every_message_type() -> None:
    assert {type(m) for m in SAMPLES} == set(MESSAGE_TYPES.values())


@pytest.mark.parametrize("msg", SAMPLES, ids=lambda m: m.TYPE)
def test_round_trip(msg) -> None:
    assert decode(encode(msg)) == msg
    assert decode(encode(msg), type(msg)) == msg


def _body(msg) -> dict:
    return msgpack.unpackb(encode(msg), raw=False)


def _pack(body: dict) -> bytes:
    return msgpack.packb(body, use_bin_type=True)


SCAN = SAMPLES[1]
ODOM = SAMPLES[2]
MALFORMED = {
    "empty": b"",
    "garbage": b"\x00\xff\x13garbage\x99",
    "truncated": encode(SCAN)[:-7],
    "not a map": _pack([1, 2, 3]),
    "unknown version": _pack({**_body(ODOM), VERSION_KEY: SCHEMA_VERSION + 1}),
    "no version": _pack({k: v for k, v in _body(ODOM).items() if k != VERSION_KEY}),
    "unknown type": _pack({**_body(ODOM), TYPE_KEY: "teleport"}),
    "missing field": _pack({k: v for k, v in _body(ODOM).items() if k != "x"}),
    "extra field": _pack({**_body(ODOM), "z": 1.0}),
    "NaN": _pack({**_body(ODOM), "x": math.nan}),
    "infinity": _pack({**_body(ODOM), "omega": math.inf}),
    "string for a number": _pack({**_body(ODOM), "x": "1.0"}),
    "bool for an int": _pack({**_body(ODOM), "tick": True}),
    "float for an int": _pack({**_body(ODOM), "tick": 1.5}),
    "out of range": _pack({**_body(ODOM), "v": 1e6}),
    "negative seq": _pack({**_body(ODOM), "seq": -1}),
    "NaN in ranges": _pack({**_body(SCAN), "ranges": b"\x00\x00\xc0\x7f" * 180}),
    "ranges not float32": _pack({**_body(SCAN), "ranges": b"\x00" * 181}),
    "no ranges": _pack({**_body(SCAN), "ranges": b""}),
    "ranges as list": _pack({**_body(SCAN), "ranges": [1.0] * 180}),
    "unknown phase": _pack({**_body(SAMPLES[5]), "phase": "dancing"}),
    "long sender": _pack({**_body(ODOM), "sender": "x" * 1000}),
    "oversized": b"\x00" * (MAX_PAYLOAD_BYTES + 1),
    "cells as a list": _pack({**_body(MAP), "cells": [1, 2, 3]}),
    "cells as a string": _pack({**_body(MAP), "cells": "abc"}),
    "bad nested obstacle": _pack({**_body(SAMPLES[7]), "obstacles": [{"shape": "box"}]}),
}


@pytest.mark.parametrize("name", MALFORMED)
def test_malformed_is_rejected_clearly(name: str) -> None:
    with pytest.raises(DecodeError):
        decode(MALFORMED[name])


def test_wrong_type_for_the_key_is_rejected() -> None:
    with pytest.raises(DecodeError, match="expected a 'cmd_vel'"):
        decode(encode(ODOM), VelocityCommand)


def test_non_bytes_payload_is_rejected() -> None:
    with pytest.raises(DecodeError):
        decode("a string")  # type: ignore[arg-type]


@settings(max_examples=2000, deadline=None)
@given(st.binary(max_size=2048))
def test_random_bytes_raise_only_decode_error(data: bytes) -> None:
    try:
        decode(data)
    except DecodeError:
        pass


@settings(max_examples=500, deadline=None)
@given(st.data())
def test_mutated_messages_raise_only_decode_error(data) -> None:
    """Bytes that start as a real message and are then cut or flipped reach deeper validation paths."""
    wire = bytearray(encode(data.draw(st.sampled_from(SAMPLES))))
    for _ in range(data.draw(st.integers(1, 4))):
        i = data.draw(st.integers(0, len(wire) - 1))
        wire[i] = data.draw(st.integers(0, 255))
    wire = wire[: data.draw(st.integers(0, len(wire)))]
    try:
        decode(bytes(wire))
    except DecodeError:
        pass


POISON = bytes.fromhex("82a25f7601a55f7479706590")  # {"_v": 1, "_type": []}: it once escaped as a TypeError


def test_the_unhashable_type_name_is_a_decode_error() -> None:
    with pytest.raises(DecodeError, match="unknown message type") as err:
        decode(POISON)
    assert err.value.__cause__ is None


def decodes_or_rejects(cases) -> dict[str, int]:
    """Decode every (what, payload): each must be a valid message (it round-trips) or a DecodeError
    raised by the checks themselves, not by decode's last-resort net (which sets `__cause__`)."""
    seen = {"valid": 0, "rejected": 0}
    for what, data in cases:
        try:
            msg = decode(data)
        except DecodeError as err:
            assert err.__cause__ is None, f"{what}: only the net caught it: {err}"
            seen["rejected"] += 1
        else:
            assert decode(encode(msg)) == msg, what
            seen["valid"] += 1
    return seen


def test_messages_broken_field_by_field_raise_only_decode_error() -> None:
    """10,000 mutants of well-formed messages: every field at any depth (the envelope too) given a
    wrong type, an unhashable, deep nesting, a huge or an empty value, deleted, or joined by another."""
    seen = decodes_or_rejects(mutants(SAMPLES, 10_000))
    assert sum(seen.values()) == 10_000 and seen["rejected"] > 9_000, seen


@pytest.mark.slow
def test_a_hundred_thousand_broken_messages_raise_only_decode_error() -> None:
    seen = decodes_or_rejects(mutants(SAMPLES, 100_000, seed=1))
    assert sum(seen.values()) == 100_000, seen


def test_keys_layout() -> None:
    keys = Keys("run-7")
    assert keys.scan(3) == "dream/run-7/robot/3/scan"
    assert keys.alive("agent", 3) == "dream/run-7/alive/agent/3"
    assert Keys.parse_alive(keys.alive("agent", 3)) == ("agent", 3)
    assert keys.all == "dream/run-7/**"
    with pytest.raises(ValueError):
        Keys("bad/run")
