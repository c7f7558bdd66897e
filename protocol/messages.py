"""Typed messages of the fleet and their msgpack wire format.

Every message is a frozen dataclass with a common header (schema version, sender, per-sender
sequence number, sim-time stamp). `encode` turns one into bytes; `decode` validates bytes coming
off the network and raises `DecodeError` -- and nothing else -- for anything malformed, so that a
receiver can count and log a bad message and go on.

Field limits live in `field(metadata=...)` next to the field they guard: `lo`/`hi` bound numbers,
`max_len` bounds strings, byte strings and arrays, `min_len` arrays. Every float must be finite.
"""

from __future__ import annotations

import dataclasses
import math
import struct
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from functools import cache
from typing import Any, ClassVar, TypeVar, get_type_hints, overload

import msgpack
import numpy as np

from base.platform import DT

SCHEMA_VERSION = 1
MAX_PAYLOAD_BYTES = 64 * 1024
MAX_STR = 256
MAX_ARRAY = 4096
VERSION_KEY = "_v"  # envelope keys: underscored so that no message field can clash with them
TYPE_KEY = "_type"


class DecodeError(ValueError):
    """A payload that is not a valid message of this schema version."""


def _lim(lo: float | None = None, hi: float | None = None, **more: Any) -> dict[str, Any]:
    return {"lo": lo, "hi": hi, **more}


@dataclass(frozen=True, kw_only=True)
class Message:
    """Header carried by every message; subclasses add their fields and a wire `TYPE` name."""

    TYPE: ClassVar[str] = ""
    sender: str = field(default="", metadata={"max_len": 64})
    #: which start of the sender this is (`protocol.bus` uses its start time in ns): sequence numbers
    #: count from 0 again in a restarted process, so they are only comparable within one incarnation
    incarnation: int = field(default=0, metadata=_lim(0, 2**63 - 1))
    seq: int = field(default=0, metadata=_lim(0, 2**63 - 1))
    stamp: float = field(default=0.0, metadata=_lim(0.0, 1e9))


@dataclass(frozen=True, kw_only=True)
class ClockTick(Message):
    """The world's tick: agents answer tick `tick` with a command (lockstep clock)."""

    TYPE: ClassVar[str] = "clock"
    tick: int = field(default=0, metadata=_lim(0, 2**53))
    dt: float = field(default=DT, metadata=_lim(1e-4, 10.0))
    lockstep: bool = True


@dataclass(frozen=True, kw_only=True)
class LidarScan(Message):
    """Raw ranges in metres, from the robot's right (angle_min) to its left, evenly spaced."""

    TYPE: ClassVar[str] = "scan"
    robot: int = field(default=0, metadata=_lim(0, 10_000))
    tick: int = field(default=0, metadata=_lim(0, 2**53))
    angle_min: float = field(default=0.0, metadata=_lim(-math.pi, math.pi))
    angle_increment: float = field(default=0.0, metadata=_lim(0.0, math.pi))
    range_max: float = field(default=5.0, metadata=_lim(0.0, 1000.0))
    ranges: tuple[float, ...] = field(default=(), metadata=_lim(0.0, 1000.0, min_len=1, max_len=MAX_ARRAY))


@dataclass(frozen=True, kw_only=True)
class Odometry(Message):
    """The robot's wheel odometry this tick: its pose in its odometry frame (which starts at the
    robot's dock, in the map frame) and its body velocities. In the ideal world this is the truth;
    in the realistic one it drifts (`world.sensors`)."""

    TYPE: ClassVar[str] = "odom"
    robot: int = field(default=0, metadata=_lim(0, 10_000))
    tick: int = field(default=0, metadata=_lim(0, 2**53))
    x: float = field(default=0.0, metadata=_lim(-1e4, 1e4))
    y: float = field(default=0.0, metadata=_lim(-1e4, 1e4))
    yaw: float = field(default=0.0, metadata=_lim(-4.0, 4.0))
    v: float = field(default=0.0, metadata=_lim(-10.0, 10.0))
    omega: float = field(default=0.0, metadata=_lim(-10.0, 10.0))
    collisions: int = field(default=0, metadata=_lim(0, 2**31))


@dataclass(frozen=True, kw_only=True)
class PoseEstimate(Message):
    """Where an agent believes its robot is at tick `tick` (map frame), and the odometry pose it
    corrected: `/tf`'s map -> odom correction is the one composed with the other's inverse."""

    TYPE: ClassVar[str] = "pose"
    robot: int = field(default=0, metadata=_lim(0, 10_000))
    tick: int = field(default=0, metadata=_lim(0, 2**53))
    x: float = field(default=0.0, metadata=_lim(-1e4, 1e4))
    y: float = field(default=0.0, metadata=_lim(-1e4, 1e4))
    yaw: float = field(default=0.0, metadata=_lim(-4.0, 4.0))
    odom_x: float = field(default=0.0, metadata=_lim(-1e4, 1e4))
    odom_y: float = field(default=0.0, metadata=_lim(-1e4, 1e4))
    odom_yaw: float = field(default=0.0, metadata=_lim(-4.0, 4.0))
    matched: bool = False  # whether this tick's scan was matched to the map (else: odometry alone)
    v: float = field(default=0.0, metadata=_lim(-10.0, 10.0))  # m/s, the odometry's: for peers' shields
    omega: float = field(default=0.0, metadata=_lim(-10.0, 10.0))  # rad/s


@dataclass(frozen=True, kw_only=True)
class VelocityCommand(Message):
    """An agent's answer to tick `tick`: linear (m/s) and angular (rad/s) velocity."""

    TYPE: ClassVar[str] = "cmd_vel"
    robot: int = field(default=0, metadata=_lim(0, 10_000))
    tick: int = field(default=0, metadata=_lim(0, 2**53))
    v: float = field(default=0.0, metadata=_lim(-10.0, 10.0))
    omega: float = field(default=0.0, metadata=_lim(-10.0, 10.0))


@dataclass(frozen=True, kw_only=True)
class BatteryState(Message):
    """What an agent's battery model reports each tick."""

    TYPE: ClassVar[str] = "battery"
    robot: int = field(default=0, metadata=_lim(0, 10_000))
    soc: float = field(default=1.0, metadata=_lim(0.0, 1.0))
    voltage: float = field(default=0.0, metadata=_lim(0.0, 1000.0))
    current: float = field(default=0.0, metadata=_lim(-1000.0, 1000.0))
    energy_wh: float = field(default=0.0, metadata=_lim(0.0, 1e6))
    depleted: bool = False


@dataclass(frozen=True, kw_only=True)
class TaskState(Message):
    """Where an agent stands in its mission: heading to a goal, heading home, or home."""

    TYPE: ClassVar[str] = "task"
    PHASES: ClassVar[tuple[str, ...]] = ("waiting", "to_goal", "to_home", "home", "stopped")
    robot: int = field(default=0, metadata=_lim(0, 10_000))
    phase: str = field(default="waiting", metadata={"choices": PHASES})
    goal: int = field(default=-1, metadata=_lim(-1, 10_000))
    target_x: float = field(default=0.0, metadata=_lim(-1e4, 1e4))
    target_y: float = field(default=0.0, metadata=_lim(-1e4, 1e4))
    goals_reached: tuple[int, ...] = field(default=(), metadata=_lim(0, 10_000, max_len=MAX_ARRAY))
    # exploration goals this robot gave up on (it made no progress towards them): closed for everyone
    goals_dropped: tuple[int, ...] = field(default=(), metadata=_lim(0, 10_000, max_len=MAX_ARRAY))
    # the journey so far, for planning-model fits: metres driven, radians turned, Wh drawn
    distance_m: float = field(default=0.0, metadata=_lim(0.0, 1e7))
    turn_rad: float = field(default=0.0, metadata=_lim(0.0, 1e7))
    energy_wh: float = field(default=0.0, metadata=_lim(0.0, 1e6))


@dataclass(frozen=True, kw_only=True)
class LocalMap(Message):
    """A band of rows of one robot's own log-odds occupancy grid (`mapping.grid`), whole, so that a
    lost message costs nothing once the band is sent again. `cells` holds `rows` x `width` int8
    log-odds, zlib-compressed."""

    TYPE: ClassVar[str] = "map"
    robot: int = field(default=0, metadata=_lim(0, 10_000))
    tick: int = field(default=0, metadata=_lim(0, 2**53))
    resolution: float = field(default=0.05, metadata=_lim(1e-3, 10.0))
    origin_x: float = field(default=0.0, metadata=_lim(-1e4, 1e4))
    origin_y: float = field(default=0.0, metadata=_lim(-1e4, 1e4))
    width: int = field(default=1, metadata=_lim(1, 100_000))
    height: int = field(default=1, metadata=_lim(1, 100_000))
    row0: int = field(default=0, metadata=_lim(0, 100_000))
    rows: int = field(default=1, metadata=_lim(1, 100_000))
    cells: bytes = field(default=b"", metadata={"max_len": MAX_PAYLOAD_BYTES})


@dataclass(frozen=True, kw_only=True)
class RobotStatus(Message):
    """Health of an agent: `ok`, or why it is holding still."""

    TYPE: ClassVar[str] = "status"
    STATES: ClassVar[tuple[str, ...]] = ("ok", "watchdog", "sensor", "depleted", "stopped")
    robot: int = field(default=0, metadata=_lim(0, 10_000))
    state: str = field(default="ok", metadata={"choices": STATES})
    rejected: int = field(default=0, metadata=_lim(0, 2**63 - 1))
    detail: str = field(default="", metadata={"max_len": MAX_STR})


@dataclass(frozen=True, kw_only=True)
class Obstacle:
    """A box (size_x × size_y) or a cylinder (diameter size_x), centred at (x, y), turned by yaw."""

    SHAPES: ClassVar[tuple[str, ...]] = ("box", "cylinder")
    shape: str = field(default="box", metadata={"choices": SHAPES})
    x: float = field(default=0.0, metadata=_lim(-1e4, 1e4))
    y: float = field(default=0.0, metadata=_lim(-1e4, 1e4))
    yaw: float = field(default=0.0, metadata=_lim(-4.0, 4.0))
    size_x: float = field(default=0.5, metadata=_lim(0.01, 100.0))
    size_y: float = field(default=0.5, metadata=_lim(0.01, 100.0))


@dataclass(frozen=True, kw_only=True)
class Pose2D:
    x: float = field(default=0.0, metadata=_lim(-1e4, 1e4))
    y: float = field(default=0.0, metadata=_lim(-1e4, 1e4))
    yaw: float = field(default=0.0, metadata=_lim(-4.0, 4.0))


MISSIONS = ("goals", "explore")  # reach the layout's goals, or map the arena (goals from the map's frontiers)
CLOCKS = ("lockstep", "realtime")  # as fast as every agent answers, or 10 Hz of wall time


@dataclass(frozen=True, kw_only=True)
class MissionSpec(Message):
    """The world description: arena, obstacles, robot starts, goals, homes and who goes where."""

    TYPE: ClassVar[str] = "mission"
    seed: int = field(default=0, metadata=_lim(0, 2**63 - 1))
    arena: float = field(default=10.0, metadata=_lim(1.0, 1000.0))
    dt: float = field(default=DT, metadata=_lim(1e-4, 10.0))
    obstacles: tuple[Obstacle, ...] = field(default=(), metadata={"max_len": 1024})
    starts: tuple[Pose2D, ...] = field(default=(), metadata={"max_len": 1024})
    goals: tuple[Pose2D, ...] = field(default=(), metadata={"max_len": 1024})
    homes: tuple[Pose2D, ...] = field(default=(), metadata={"max_len": 1024})
    assignment: tuple[int, ...] = field(default=(), metadata=_lim(-1, 1024, max_len=1024))
    goal_radius: float = field(default=0.3, metadata=_lim(0.0, 100.0))
    tick: int = field(default=0, metadata=_lim(0, 2**53))  # the world's tick when it sent this copy
    #: The robots' acceleration limits (m/s² up, down; rad/s²), as a robot knows its own platform;
    #: 0: a commanded velocity is reached in one tick (the ideal world)
    accel: float = field(default=0.0, metadata=_lim(0.0, 100.0))
    decel: float = field(default=0.0, metadata=_lim(0.0, 100.0))
    alpha: float = field(default=0.0, metadata=_lim(0.0, 100.0))
    #: How much further than it is the robots' lidar may read a return (m; its datasheet's figures)
    lidar_error: float = field(default=0.0, metadata=_lim(0.0, 1.0))
    #: How far a robot's radio reaches (m); 0: every robot hears every robot (`protocol.radio`)
    radio_range: float = field(default=0.0, metadata=_lim(0.0, 1e6))
    #: whether the radios forward packets hop by hop (a mesh), so a robot hears its connected group
    radio_mesh: bool = False


@dataclass(frozen=True, kw_only=True)
class AllocPart:
    """One stage's contribution of a robot to an allocation round (see `allocator.consensus`)."""

    values: tuple[float, ...] = field(default=(), metadata=_lim(-1e9, 1e9, max_len=MAX_ARRAY))


@dataclass(frozen=True, kw_only=True)
class AllocMessage(Message):
    """A robot's contributions so far to one allocation round: the round is named by the digest
    of the view it allocates (members, open goals) and an attempt number. The message is
    cumulative (every stage done so far), so a peer that missed one catches up from the next.
    `agreed` says the sender has settled the round: peers answer only a sender that has not."""

    TYPE: ClassVar[str] = "alloc"
    robot: int = field(default=0, metadata=_lim(0, 10_000))
    view: str = field(default="", metadata={"max_len": 64})
    attempt: int = field(default=0, metadata=_lim(0, 1_000))
    generation: int = field(default=0, metadata=_lim(0, 2**31))
    members: tuple[int, ...] = field(default=(), metadata=_lim(0, 10_000, max_len=1024))
    open_goals: tuple[int, ...] = field(default=(), metadata=_lim(0, 10_000, max_len=1024))
    parts: tuple[AllocPart, ...] = field(default=(), metadata={"max_len": 256})
    agreed: bool = False


@dataclass(frozen=True, kw_only=True)
class ProcessReport(Message):
    """Sent once by each process as it shuts down: what it published and rejected.

    `published` counts every message the process put under the run prefix, this report included,
    so that the sum over reports equals what a complete log holds.
    """

    TYPE: ClassVar[str] = "report"
    role: str = field(default="", metadata={"max_len": 32})
    index: int = field(default=0, metadata=_lim(0, 10_000))
    published: int = field(default=0, metadata=_lim(0, 2**63 - 1))
    rejected: int = field(default=0, metadata=_lim(0, 2**63 - 1))
    extra: str = field(default="", metadata={"max_len": 16384})


@dataclass(frozen=True, kw_only=True)
class WorldTruth(Message):
    """The world's own account of tick `tick`, which a run is judged by (`logs.truth`) rather than by
    what the agents say: entry k of each tuple is robot k's true pose, its collisions so far and the
    goal and dock (indices into the mission's `goals` and `homes`) it is within `goal_radius` of, -1
    for none (the nearest where several are: layouts keep them far apart). `in_contact` lists the
    robots whose last move touched something."""

    TYPE: ClassVar[str] = "truth"
    tick: int = field(default=0, metadata=_lim(0, 2**53))
    x: tuple[float, ...] = field(default=(), metadata=_lim(-1e4, 1e4, max_len=1024))
    y: tuple[float, ...] = field(default=(), metadata=_lim(-1e4, 1e4, max_len=1024))
    yaw: tuple[float, ...] = field(default=(), metadata=_lim(-4.0, 4.0, max_len=1024))
    collisions: tuple[int, ...] = field(default=(), metadata=_lim(0, 2**31, max_len=1024))
    in_contact: tuple[int, ...] = field(default=(), metadata=_lim(0, 1024, max_len=1024))
    goal: tuple[int, ...] = field(default=(), metadata=_lim(-1, 1024, max_len=1024))
    dock: tuple[int, ...] = field(default=(), metadata=_lim(-1, 1024, max_len=1024))


@dataclass(frozen=True, kw_only=True)
class GoalBeacon(Message):
    """A mission goal's beacon: robot `robot` came within `goal_radius` of goal `goal`, first at tick
    `tick`. The world simulates the beacons as it simulates the lidar, and tells every sighting again
    each second, for a robot that was out of reach when it happened. Agents believe a robot's claim to have
    reached a goal only with its beacon's word (`agents.allocation`): a robot's own keys, in hostile
    hands, can claim anything."""

    TYPE: ClassVar[str] = "beacon"
    tick: int = field(default=0, metadata=_lim(0, 2**53))
    robot: int = field(default=0, metadata=_lim(0, 10_000))
    goal: int = field(default=0, metadata=_lim(0, 10_000))


@dataclass(frozen=True, kw_only=True)
class RadioLinks(Message):
    """Which robots' radios reach each other now: the world simulates the medium from where the
    robots truly are, as it simulates the lidar (`protocol.radio`). `pairs` lists the robots of each
    link, lower first, flattened: (0, 1, 1, 2) links 0 with 1 and 1 with 2."""

    TYPE: ClassVar[str] = "radio"
    tick: int = field(default=0, metadata=_lim(0, 2**53))
    range_m: float = field(default=0.0, metadata=_lim(0.0, 1e6))
    pairs: tuple[int, ...] = field(default=(), metadata=_lim(0, 10_000, max_len=MAX_ARRAY))


MESSAGE_TYPES: dict[str, type[Message]] = {
    cls.TYPE: cls
    for cls in (
        ClockTick,
        LidarScan,
        Odometry,
        PoseEstimate,
        VelocityCommand,
        BatteryState,
        TaskState,
        LocalMap,
        RobotStatus,
        MissionSpec,
        AllocMessage,
        ProcessReport,
        WorldTruth,
        GoalBeacon,
        RadioLinks,
    )
}
_NESTED: dict[str, type] = {"Obstacle": Obstacle, "Pose2D": Pose2D, "AllocPart": AllocPart}

M = TypeVar("M", bound=Message)


@cache
def _hints(cls: type) -> dict[str, Any]:
    return get_type_hints(cls, localns=_NESTED)


# ---------------------------------------------------------------- encoding


def _pack_floats(value: tuple[float, ...]) -> bytes:
    return struct.pack(f"<{len(value)}f", *value)  # float arrays travel as float32


def _field_encoder(hint: Any) -> Callable[[Any], Any] | None:
    """How one field of type `hint` goes on the wire (None: as it is)."""
    if hint == tuple[float, ...]:
        return _pack_floats
    if getattr(hint, "__origin__", None) is tuple:
        item = hint.__args__[0]
        if isinstance(item, type) and dataclasses.is_dataclass(item):
            return lambda value: [_to_wire(v) for v in value]
        return list
    if isinstance(hint, type) and dataclasses.is_dataclass(hint):
        return _to_wire
    return None


@cache
def _encoders(cls: type) -> tuple[tuple[str, Callable[[Any], Any] | None], ...]:
    """Each field of `cls` with how it is encoded, worked out once per class: every message a process
    publishes is encoded, so nothing of the schema is looked up per message."""
    hints = _hints(cls)
    return tuple((f.name, _field_encoder(hints[f.name])) for f in dataclasses.fields(cls))


def _to_wire(obj: Any) -> dict[str, Any]:
    kind: type = type(obj)
    out: dict[str, Any] = {}
    for name, encoder in _encoders(kind):
        value = getattr(obj, name)
        out[name] = value if encoder is None else encoder(value)
    return out


def encode(msg: Message) -> bytes:
    """The wire bytes of `msg`: a msgpack map of its fields plus the schema version and type name."""
    body = _to_wire(msg)
    body[VERSION_KEY] = SCHEMA_VERSION
    body[TYPE_KEY] = msg.TYPE
    return msgpack.packb(body, use_bin_type=True)


# ---------------------------------------------------------------- decoding

#: A compiled check of one field: (name for the error, value off the wire) -> the value to keep.
Check = Callable[[str, Any], Any]


def _check_number(name: str, value: Any, kind: type, lo: float | None, hi: float | None) -> Any:
    if isinstance(value, bool) or not isinstance(value, (int, float) if kind is float else int):
        raise DecodeError(
            f"{name}: expected {'a number' if kind is float else 'an integer'}, got {type(value).__name__}"
        )
    if kind is float:
        value = float(value)
        if not math.isfinite(value):
            raise DecodeError(f"{name}: not finite ({value})")
    if lo is not None and value < lo or hi is not None and value > hi:
        raise DecodeError(f"{name}: {value} outside [{lo}, {hi}]")
    return value


def _check_len(name: str, n: int, meta: Mapping[str, Any]) -> None:
    if n < meta.get("min_len", 0) or n > meta.get("max_len", MAX_ARRAY):
        raise DecodeError(f"{name}: length {n} outside [{meta.get('min_len', 0)}, {meta.get('max_len', MAX_ARRAY)}]")


def _of_type(kind: type, what: str) -> Check:
    def check(name: str, value: Any) -> Any:
        if not isinstance(value, kind):
            raise DecodeError(f"{name}: expected {what}, got {type(value).__name__}")
        return value

    return check


def _number_checker(kind: type, lo: float | None, hi: float | None) -> Check:
    """A number's check, with a fast path for a value of the exact type within finite limits (most of
    what arrives; NaN fails the comparison), and the full check, which says what is wrong, for the rest."""
    if lo is None or hi is None:
        return lambda name, value: _check_number(name, value, kind, lo, hi)
    low, high = lo, hi

    def check(name: str, value: Any) -> Any:
        number: Any = value  # (as `Any`: the type test below would narrow `value` to `object`)
        if type(value) is kind and low <= number <= high:
            return value
        return _check_number(name, value, kind, lo, hi)

    return check


def _checker(hint: Any, meta: Mapping[str, Any]) -> Check:
    """The check of a field of type `hint` with limits `meta`, built once per message class: decoding
    runs on every message a process receives, so nothing of the schema is looked up per value."""
    lo, hi = meta.get("lo"), meta.get("hi")
    if hint is int or hint is float:
        return _number_checker(hint, lo, hi)
    if hint is bool:
        return _of_type(bool, "a bool")
    if hint is bytes:
        is_bytes = _of_type(bytes, "bytes")

        def check_bytes(name: str, value: Any) -> bytes:
            _check_len(name, len(is_bytes(name, value)), meta)
            return value

        return check_bytes
    if hint is str:
        is_str = _of_type(str, "a string")

        def check_str(name: str, value: Any) -> str:
            if len(is_str(name, value)) > meta.get("max_len", MAX_STR):
                raise DecodeError(f"{name}: string of {len(value)} characters is too long")
            if "choices" in meta and value not in meta["choices"]:
                raise DecodeError(f"{name}: {_short(value)} is not one of {meta['choices']}")
            return value

        return check_str
    if getattr(hint, "__origin__", None) is tuple:
        return _tuple_checker(hint.__args__[0], meta)
    cls: type = hint
    if dataclasses.is_dataclass(cls):
        return lambda name, value: _build(name, cls, value)
    raise TypeError(f"unsupported field type {hint!r}")  # a schema bug, not bad input


def _tuple_checker(item: Any, meta: Mapping[str, Any]) -> Check:
    lo, hi = meta.get("lo"), meta.get("hi")
    if item is float:

        def check_floats(name: str, value: Any) -> tuple[float, ...]:
            if not isinstance(value, bytes) or len(value) % 4:
                raise DecodeError(f"{name}: expected packed float32 bytes")
            _check_len(name, len(value) // 4, meta)
            arr = np.frombuffer(value, dtype="<f4")
            if not np.isfinite(arr).all():
                raise DecodeError(f"{name}: holds values that are not finite")
            if arr.size and (lo is not None and arr.min() < lo or hi is not None and arr.max() > hi):
                raise DecodeError(f"{name}: values outside [{lo}, {hi}]")
            return tuple(arr.tolist())

        return check_floats
    each = _checker(item, meta)

    def check_items(name: str, value: Any) -> tuple[Any, ...]:
        if not isinstance(value, list):
            raise DecodeError(f"{name}: expected a list, got {type(value).__name__}")
        _check_len(name, len(value), meta)
        if (
            item is int
            and all(type(v) is int for v in value)
            and (  # the common case, in one pass
                not value or (lo is None or min(value) >= lo) and (hi is None or max(value) <= hi)
            )
        ):
            return tuple(value)
        return tuple(each(f"{name}[{i}]", v) for i, v in enumerate(value))

    return check_items


@cache
def _schema(cls: type) -> tuple[frozenset[str], tuple[tuple[str, Check], ...]]:
    """`cls`'s field names, and each field's compiled check."""
    hints = _hints(cls)
    fields = dataclasses.fields(cls)
    return frozenset(f.name for f in fields), tuple((f.name, _checker(hints[f.name], f.metadata)) for f in fields)


def _build(name: str, cls: type, body: Any, skip: tuple[str, ...] = ()) -> Any:
    if not isinstance(body, dict):
        raise DecodeError(f"{name}: expected a map, got {type(body).__name__}")
    expected, checks = _schema(cls)
    got = body.keys() - set(skip)
    if got != expected:
        missing, unknown = sorted(expected - got), sorted(map(str, got - expected))
        raise DecodeError(f"{name}: missing fields {missing}, unknown fields {_short(unknown)}")
    return cls(**{field_name: check(f"{name}.{field_name}", body[field_name]) for field_name, check in checks})


@overload
def decode(data: bytes, expected: None = None) -> Message: ...
@overload
def decode(data: bytes, expected: type[M]) -> M: ...
def decode(data: bytes, expected: type[Message] | None = None) -> Message:
    """Validate `data` and return the message it holds; raise `DecodeError` if it is malformed.

    With `expected`, a valid message of another type is rejected too (a scan on a command key).
    """
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise DecodeError(f"payload must be bytes, got {type(data).__name__}")
    if len(data) > MAX_PAYLOAD_BYTES:
        raise DecodeError(f"payload of {len(data)} bytes exceeds {MAX_PAYLOAD_BYTES}")
    try:
        body = msgpack.unpackb(
            bytes(data), raw=False, strict_map_key=True, max_bin_len=MAX_PAYLOAD_BYTES, max_str_len=MAX_PAYLOAD_BYTES
        )
    except Exception as exc:  # msgpack raises a zoo of types for garbage; fold them into one
        raise DecodeError(f"not msgpack: {type(exc).__name__}: {exc}") from None
    if not isinstance(body, dict):
        raise DecodeError(f"expected a map at the top, got {type(body).__name__}")
    version = body.get(VERSION_KEY)
    if type(version) is not int or version != SCHEMA_VERSION:  # not True, not 1.0
        raise DecodeError(f"unknown schema version {_short(version)} (this build speaks {SCHEMA_VERSION})")
    type_name = body.get(TYPE_KEY)
    cls = MESSAGE_TYPES.get(type_name) if isinstance(type_name, str) else None  # a list is unhashable
    if cls is None:
        raise DecodeError(f"unknown message type {_short(type_name)}")
    if expected is not None and cls is not expected:
        raise DecodeError(f"expected a {expected.TYPE!r} message, got {cls.TYPE!r}")
    try:
        return _build(cls.TYPE, cls, body, skip=(VERSION_KEY, TYPE_KEY))
    except DecodeError:
        raise
    except Exception as exc:  # a hole in the checks above: still bad input to the caller, never a crash
        raise DecodeError(f"{cls.TYPE}: malformed ({type(exc).__name__}: {exc})") from exc


def _short(value: Any) -> str:
    """`value` for an error message, cut short: a hostile payload must not fill the log."""
    text = repr(value)
    return text if len(text) <= 40 else text[:37] + "..."
