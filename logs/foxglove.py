"""From the fleet's wire messages to channels that Foxglove draws without an extension.

Foxglove decodes protobuf and JSON, not msgpack, so the logger writes, beside the raw wire
channels, Foxglove's well-known protobuf schemas (LaserScan, FrameTransforms, SceneUpdate, Log)
and JSON channels with a JSON schema (battery, speeds, tasks) that the Plot and Table panels read.
The robots' map bands are merged (`mapping.grid.FleetMap`, as every listener does) into one
`foxglove.Grid`, once a second of sim time.

The functions here are pure: decoded protocol messages in, foxglove messages out. `FoxgloveView`
holds the little state that spans messages (the mission, each robot's path, the last task and
status) and knows no Zenoh, so the logger's writer thread calls it and tests can too.

Times: every derived message is logged at its sim stamp, offset by one epoch per file (the wall
time at which the logger's first message arrived, less the sim time then: 0). The raw channels are
logged at the world's sim time when they arrived (`stamp`, moved by clock ticks only: the world's
clock, not a peer's claim), on the same epoch, so that one file has one timeline; pure sim time (ns
since 1970-01-01) would put the run in 1970. The epoch is written as MCAP metadata
`dream.sim_time`, so that `(log_time - epoch_ns) / 1e9` is a message's sim time.
"""

from __future__ import annotations

import dataclasses
import json
import math
import typing
from typing import Any, NamedTuple, TypeGuard

import numpy as np
from foxglove_schemas_protobuf.ArrowPrimitive_pb2 import ArrowPrimitive
from foxglove_schemas_protobuf.Color_pb2 import Color
from foxglove_schemas_protobuf.CubePrimitive_pb2 import CubePrimitive
from foxglove_schemas_protobuf.CylinderPrimitive_pb2 import CylinderPrimitive
from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.Grid_pb2 import Grid
from foxglove_schemas_protobuf.LaserScan_pb2 import LaserScan
from foxglove_schemas_protobuf.LinePrimitive_pb2 import LinePrimitive
from foxglove_schemas_protobuf.Log_pb2 import Log
from foxglove_schemas_protobuf.PackedElementField_pb2 import PackedElementField
from foxglove_schemas_protobuf.Point3_pb2 import Point3
from foxglove_schemas_protobuf.Pose_pb2 import Pose
from foxglove_schemas_protobuf.Quaternion_pb2 import Quaternion
from foxglove_schemas_protobuf.SceneEntity_pb2 import SceneEntity
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from foxglove_schemas_protobuf.TextPrimitive_pb2 import TextPrimitive
from foxglove_schemas_protobuf.Vector2_pb2 import Vector2
from foxglove_schemas_protobuf.Vector3_pb2 import Vector3
from google.protobuf.message import Message as ProtoMessage
from google.protobuf.timestamp_pb2 import Timestamp

from base.platform import ROBOT_HEIGHT, ROBOT_LENGTH, ROBOT_WIDTH, WALL_THICKNESS, wrap_angle
from mapping.grid import FleetMap, MapError, occupancy_percent
from protocol.messages import (
    BatteryState,
    ClockTick,
    LidarScan,
    LocalMap,
    Message,
    MissionSpec,
    Obstacle,
    Odometry,
    PoseEstimate,
    ProcessReport,
    RadioLinks,
    RobotStatus,
    TaskState,
    VelocityCommand,
)

MAP = "map"
TF_TOPIC = "/tf"
SCENE_TOPIC = "/scene"
LOG_TOPIC = "/log"
TASKS_TOPIC = "/fleet/tasks"
MAP_TOPIC = "/map"
SIM_TIME_METADATA = "dream.sim_time"
SCENE_PERIOD_S = 0.5  # sim seconds between scene updates: 2 Hz is plenty for walls and paths
GRID_PERIOD_S = 1.0  # ... and between map grids: the robots send their maps at 1 Hz
PATH_STEP_M = 0.05  # a new path point once the robot has moved 5 cm ...
PATH_POINTS = 400  # ... until a path has this many: then every other point goes, and the step doubles.
# Every scene holds every path, so this bounds a scene (≈8 kB a robot) and the file.
LEAVE_GRACE_NS = 2_000_000_000  # how long a vanished process's final report may lag its token (wall)
# display only: the world's walls and obstacles are this thick and tall (world.core builds them)
OBSTACLE_HEIGHT = 0.5
PALETTE = (
    (0.12, 0.47, 0.71),
    (1.0, 0.5, 0.05),
    (0.17, 0.63, 0.17),
    (0.84, 0.15, 0.16),
    (0.58, 0.4, 0.74),
    (0.55, 0.34, 0.29),
    (0.89, 0.47, 0.76),
    (0.5, 0.5, 0.5),
    (0.74, 0.74, 0.13),
    (0.09, 0.75, 0.81),
)
STATUS_LEVEL = {
    "ok": Log.INFO,
    "watchdog": Log.WARNING,
    "sensor": Log.WARNING,
    "stopped": Log.WARNING,
    "depleted": Log.ERROR,
}


# the last part of every key whose messages are drawn; the rest (allocation rounds: most of an
# allocating fleet's traffic) is only logged raw, and not even decoded
SOURCE_TOPICS = frozenset(
    {"scan", "odom", "pose", "cmd_vel", "battery", "task", "status", "clock", "mission", "map", "radio"}
)


def derives_from(key: str) -> bool:
    """Whether messages on wire key `key` feed a Foxglove channel."""
    return key.rsplit("/", 1)[-1] in SOURCE_TOPICS or "/report/" in key


# ---------------------------------------------------------------- frames and times


def base_link(k: int) -> str:
    return f"robot_{k}/base_link"


def robot_topic(k: int, name: str) -> str:
    return f"/robot_{k}/{name}"


def sim_ns(stamp: float) -> int:
    return round(stamp * 1e9)


def timestamp(t_ns: int) -> Timestamp:
    return Timestamp(seconds=t_ns // 1_000_000_000, nanos=t_ns % 1_000_000_000)


def yaw_quaternion(yaw: float) -> Quaternion:
    return Quaternion(x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2))


def pose(x: float = 0.0, y: float = 0.0, z: float = 0.0, yaw: float = 0.0) -> Pose:
    return Pose(position=Vector3(x=x, y=y, z=z), orientation=yaw_quaternion(yaw))


def color(k: int, alpha: float = 1.0) -> Color:
    r, g, b = PALETTE[k % len(PALETTE)]
    return Color(r=r, g=g, b=b, a=alpha)


# ---------------------------------------------------------------- protobuf messages


def laser_scan(scan: LidarScan, t_ns: int) -> LaserScan:
    """The 180° scan in the robot's own frame, bearings counter-clockwise from its right."""
    n = len(scan.ranges)
    return LaserScan(
        timestamp=timestamp(t_ns),
        frame_id=base_link(scan.robot),
        pose=pose(),
        start_angle=scan.angle_min,
        end_angle=scan.angle_min + (n - 1) * scan.angle_increment,
        ranges=scan.ranges,
    )


def transform(parent: str, child: str, t_ns: int, x: float = 0.0, y: float = 0.0, yaw: float = 0.0) -> FrameTransform:
    return FrameTransform(
        timestamp=timestamp(t_ns),
        parent_frame_id=parent,
        child_frame_id=child,
        translation=Vector3(x=x, y=y, z=0.0),
        rotation=yaw_quaternion(yaw),
    )


def frame_transforms(pose: PoseEstimate, t_ns: int) -> FrameTransforms:
    """One robot's chain map -> robot_k/map -> robot_k/odom -> robot_k/base_link, as in the paper.

    Robots start at known docks in the shared frame, so each robot's map frame is the shared map's;
    its odom frame is where its wheel odometry puts it, and the localization's correction is the
    map -> odom transform: the estimate composed with the odometry pose's inverse.
    """
    k = pose.robot
    yaw = wrap_angle(pose.yaw - pose.odom_yaw)
    c, s = math.cos(yaw), math.sin(yaw)
    x = pose.x - (c * pose.odom_x - s * pose.odom_y)
    y = pose.y - (s * pose.odom_x + c * pose.odom_y)
    return FrameTransforms(
        transforms=[
            transform(MAP, f"robot_{k}/map", t_ns),
            transform(f"robot_{k}/map", f"robot_{k}/odom", t_ns, x, y, yaw),
            transform(f"robot_{k}/odom", base_link(k), t_ns, pose.odom_x, pose.odom_y, pose.odom_yaw),
        ]
    )


GRID_FIELDS = [PackedElementField(name="occupancy", offset=0, type=PackedElementField.INT8)] + [
    PackedElementField(name=c, offset=1 + i, type=PackedElementField.UINT8)
    for i, c in enumerate(("red", "green", "blue", "alpha"))
]


def occupancy_grid(fleet_map: FleetMap, t_ns: int) -> Grid:
    """The merged map, rows along +y. Each cell: `occupancy` int8 (-1 unknown, else p(occupied) in
    percent, as a ROS map) and its colour (red, green, blue, alpha: the 3D panel draws these without
    any setting): unknown faint grey, known cells white (free) to black (occupied)."""
    g = fleet_map.spec
    occupancy = occupancy_percent(fleet_map.logodds).ravel()
    cells = np.empty((occupancy.size, 5), dtype=np.uint8)
    cells[:, 0] = occupancy.view(np.uint8)
    grey = np.rint(255 * (1 - occupancy.clip(0, 100) / 100)).astype(np.uint8)
    unknown = occupancy < 0
    cells[:, 1:4] = np.where(unknown, 128, grey)[:, None]
    cells[:, 4] = np.where(unknown, 40, 200)
    return Grid(
        timestamp=timestamp(t_ns),
        frame_id=MAP,
        pose=pose(g.origin_x, g.origin_y),
        column_count=g.width,
        cell_size=Vector2(x=g.resolution, y=g.resolution),
        row_stride=5 * g.width,
        cell_stride=5,
        fields=GRID_FIELDS,
        data=cells.tobytes(),
    )


def log_message(level: int, text: str, name: str, t_ns: int) -> Log:
    # the protobuf stubs want the enum's NewType `Log.Level.ValueType`; any level number is one
    return Log(timestamp=timestamp(t_ns), level=level, message=text, name=name)  # type: ignore[arg-type]


def _cube(x: float, y: float, z: float, yaw: float, sx: float, sy: float, sz: float, c: Color) -> CubePrimitive:
    return CubePrimitive(pose=pose(x, y, z, yaw), size=Vector3(x=sx, y=sy, z=sz), color=c)


def _cylinder(x: float, y: float, z: float, diameter: float, height: float, c: Color) -> CylinderPrimitive:
    return CylinderPrimitive(
        pose=pose(x, y, z), size=Vector3(x=diameter, y=diameter, z=height), bottom_scale=1.0, top_scale=1.0, color=c
    )


def _label(x: float, y: float, z: float, text: str) -> TextPrimitive:
    return TextPrimitive(
        pose=pose(x, y, z),
        billboard=True,
        font_size=14.0,
        scale_invariant=True,
        color=Color(r=1.0, g=1.0, b=1.0, a=1.0),
        text=text,
    )


def _entity(entity_id: str, frame: str, t_ns: int, **primitives: Any) -> SceneEntity:
    return SceneEntity(timestamp=timestamp(t_ns), frame_id=frame, id=entity_id, **primitives)


def obstacle_entity(obstacles: tuple[Obstacle, ...], t_ns: int) -> SceneEntity:
    grey = Color(r=0.45, g=0.45, b=0.5, a=1.0)
    h = OBSTACLE_HEIGHT
    cubes = [_cube(o.x, o.y, h / 2, o.yaw, o.size_x, o.size_y, h, grey) for o in obstacles if o.shape == "box"]
    cylinders = [_cylinder(o.x, o.y, h / 2, o.size_x, h, grey) for o in obstacles if o.shape == "cylinder"]
    return _entity("obstacles", MAP, t_ns, cubes=cubes, cylinders=cylinders)


def wall_entity(arena: float, t_ns: int) -> SceneEntity:
    """The four walls around the square arena centred on the map origin."""
    h, t, z = arena / 2, WALL_THICKNESS, OBSTACLE_HEIGHT
    c = Color(r=0.3, g=0.3, b=0.35, a=1.0)
    long = arena + 2 * t
    return _entity(
        "walls",
        MAP,
        t_ns,
        cubes=[
            _cube(0.0, h + t / 2, z / 2, 0.0, long, t, z, c),
            _cube(0.0, -h - t / 2, z / 2, 0.0, long, t, z, c),
            _cube(h + t / 2, 0.0, z / 2, 0.0, t, long, z, c),
            _cube(-h - t / 2, 0.0, z / 2, 0.0, t, long, z, c),
        ],
    )


def robot_entity(k: int, t_ns: int) -> SceneEntity:
    """A robot's body drawn in its own frame, locked to it: it moves with every transform, not
    only at each (slower) scene update."""
    body = _cube(0.0, 0.0, ROBOT_HEIGHT / 2, 0.0, ROBOT_LENGTH, ROBOT_WIDTH, ROBOT_HEIGHT, color(k))
    arrow = ArrowPrimitive(
        pose=pose(0.0, 0.0, ROBOT_HEIGHT + 0.02),
        shaft_length=0.3,
        shaft_diameter=0.04,
        head_length=0.12,
        head_diameter=0.1,
        color=color(k),
    )
    entity = _entity(
        f"robot_{k}",
        base_link(k),
        t_ns,
        cubes=[body],
        arrows=[arrow],
        texts=[_label(0.0, 0.0, ROBOT_HEIGHT + 0.3, f"robot {k}")],
    )
    entity.frame_locked = True
    return entity


def scene_update(
    mission: MissionSpec | None,
    robots: list[int],
    paths: dict[int, list[tuple[float, float]]],
    reached: set[int],
    t_ns: int,
    targets: dict[int, tuple[float, float]] | None = None,
    links: tuple[int, ...] = (),
) -> SceneUpdate:
    """The whole scene, every time: a seek in Foxglove shows only the last update before it.
    `targets`: the goal each robot is heading for (exploring, a frontier point), in its colour.
    `links`: the radio's (`RadioLinks.pairs`), drawn as grey lines between the robots' last path points."""
    entities = []
    if mission is not None:
        entities += [wall_entity(mission.arena, t_ns), obstacle_entity(mission.obstacles, t_ns)]
        done, todo = Color(r=0.2, g=0.8, b=0.3, a=0.8), Color(r=1.0, g=0.75, b=0.1, a=0.8)
        goals = [
            _cylinder(g.x, g.y, 0.01, 2 * mission.goal_radius, 0.02, done if j in reached else todo)
            for j, g in enumerate(mission.goals)
        ]
        entities.append(
            _entity(
                "goals",
                MAP,
                t_ns,
                cylinders=goals,
                texts=[_label(g.x, g.y, 0.2, f"goal {j}") for j, g in enumerate(mission.goals)],
            )
        )
        blue = Color(r=0.3, g=0.55, b=1.0, a=0.6)
        homes = [_cube(h.x, h.y, 0.01, h.yaw, 0.6, 0.6, 0.02, blue) for h in mission.homes]
        entities.append(
            _entity(
                "homes",
                MAP,
                t_ns,
                cubes=homes,
                texts=[_label(h.x, h.y, 0.2, f"home {j}") for j, h in enumerate(mission.homes)],
            )
        )
    for k in robots:
        entities.append(robot_entity(k, t_ns))
        points = paths.get(k, [])
        if len(points) >= 2:  # z = 0 in the points costs no bytes (proto3): the line's pose lifts them
            line = LinePrimitive(
                type=LinePrimitive.LINE_STRIP,
                pose=pose(z=0.02),
                thickness=0.03,
                color=color(k, 0.9),
                points=[Point3(x=x, y=y) for x, y in points],
            )
            entities.append(_entity(f"path_{k}", MAP, t_ns, lines=[line]))
        if targets and k in targets:
            tx, ty = targets[k]
            entities.append(_entity(f"target_{k}", MAP, t_ns, cylinders=[_cylinder(tx, ty, 0.15, 0.15, 0.3, color(k))]))
    ends = [
        Point3(x=x, y=y, z=ROBOT_HEIGHT)
        for a, b in zip(links[0::2], links[1::2])
        if paths.get(a) and paths.get(b)
        for x, y in (paths[a][-1], paths[b][-1])
    ]
    if ends:
        grey = Color(r=0.6, g=0.6, b=0.6, a=0.8)
        line = LinePrimitive(type=LinePrimitive.LINE_LIST, pose=pose(), thickness=0.02, color=grey, points=ends)
        entities.append(_entity("radio", MAP, t_ns, lines=[line]))
    return SceneUpdate(entities=entities)


# ---------------------------------------------------------------- JSON channels


class JsonSchema(NamedTuple):
    name: str
    text: str  # the JSON schema, serialised once


class JsonRecord(NamedTuple):
    schema: JsonSchema
    body: dict


def _json_type(hint: Any, meta: dict) -> dict:
    if hint is bool:
        return {"type": "boolean"}
    if hint in (int, float):
        out: dict[str, Any] = {"type": "integer" if hint is int else "number"}
        if meta.get("lo") is not None:
            out["minimum"] = meta["lo"]
        if meta.get("hi") is not None:
            out["maximum"] = meta["hi"]
        return out
    if hint is str:
        return {"type": "string", "enum": list(meta["choices"])} if "choices" in meta else {"type": "string"}
    if typing.get_origin(hint) is tuple:
        return {"type": "array", "items": _json_type(typing.get_args(hint)[0], meta)}
    raise TypeError(f"no JSON schema for {hint!r}")


def json_schema(cls: type[Message]) -> dict:
    """A JSON schema of a message type, from its fields and their limits."""
    hints = typing.get_type_hints(cls)
    fields = dataclasses.fields(cls)
    return {
        "title": f"dream.{cls.__name__}",
        "type": "object",
        "additionalProperties": False,
        "required": [f.name for f in fields],
        "properties": {f.name: _json_type(hints[f.name], dict(f.metadata)) for f in fields},
    }


def _schema(name: str, schema: dict) -> JsonSchema:
    return JsonSchema(name, json.dumps(schema, sort_keys=True))


JSON_SCHEMAS: dict[type[Message], JsonSchema] = {
    cls: _schema(f"dream.{cls.__name__}", json_schema(cls))
    for cls in (BatteryState, Odometry, VelocityCommand, TaskState)
}
TASKS_SCHEMA = _schema(
    "dream.FleetTasks",
    {
        "title": "dream.FleetTasks",
        "type": "object",
        "additionalProperties": False,
        "required": ["stamp", "robots"],
        "properties": {
            "stamp": {"type": "number", "minimum": 0},
            "robots": {"type": "array", "items": json_schema(TaskState)},
        },
    },
)
JSON_TOPIC = {BatteryState: "battery", Odometry: "odom", VelocityCommand: "cmd_vel", TaskState: "task"}
JsonMessage = BatteryState | Odometry | VelocityCommand | TaskState


def has_json_topic(msg: Message) -> TypeGuard[JsonMessage]:
    """Whether `msg` (of exactly a `JSON_TOPIC` type) goes on a robot's JSON channel too."""
    return type(msg) in JSON_TOPIC


def json_body(msg: Message) -> dict:
    """The fields of a flat message (no nested dataclasses), several times faster than `asdict`."""
    return dict(vars(msg))


def json_record(msg: Message) -> JsonRecord:
    return JsonRecord(JSON_SCHEMAS[type(msg)], json_body(msg))


# ---------------------------------------------------------------- the view


class Out(NamedTuple):
    """One derived message: a foxglove protobuf message or a JSON record, at a log time."""

    topic: str
    log_ns: int
    message: ProtoMessage | JsonRecord


class FoxgloveView:
    """Turns the run's messages, in arrival order, into Foxglove channels."""

    def __init__(self, scene_period: float = SCENE_PERIOD_S) -> None:
        self.scene_period = scene_period
        self.mission: MissionSpec | None = None
        self.epoch_ns: int | None = None
        self.stamp = 0.0  # the world's latest clock tick: the time of what carries no stamp of its own
        self.next_scene = 0.0
        self.robots: set[int] = set()
        self.paths: dict[int, list[tuple[float, float]]] = {}
        self.path_step: dict[int, float] = {}
        self.tasks: dict[int, TaskState] = {}
        self.status: dict[int, RobotStatus] = {}
        self.reported: set[tuple[str, int]] = set()
        self.vanished: dict[tuple[str, int], tuple[int, int]] = {}  # no report yet: (wall ns, log time)
        self.map: FleetMap | None = None
        self.links: tuple[int, ...] = ()  # the radio's latest links (none: an unlimited radio, or none in reach)
        self.next_grid = 0.0
        self.grid_version = 0

    def time_ns(self, stamp: float, log_ns: int) -> int:
        """Log time of sim time `stamp`; the first call fixes the epoch."""
        if self.epoch_ns is None:
            self.epoch_ns = log_ns - sim_ns(stamp)
        return self.epoch_ns + sim_ns(stamp)

    def on_message(self, msg: Message, log_ns: int) -> list[Out]:
        if isinstance(msg, ClockTick):
            self.stamp = max(self.stamp, msg.stamp)
        t = self.time_ns(msg.stamp, log_ns)
        out: list[Out] = []
        if has_json_topic(msg):
            out.append(Out(robot_topic(msg.robot, JSON_TOPIC[type(msg)]), t, json_record(msg)))
        if isinstance(msg, MissionSpec):
            self.mission = msg
        elif isinstance(msg, ClockTick):
            if msg.stamp >= self.next_scene:
                self.next_scene = msg.stamp + self.scene_period
                out.append(Out(SCENE_TOPIC, t, self.scene(t)))
            if self.map is not None and msg.stamp >= self.next_grid and self.map.version != self.grid_version:
                self.next_grid, self.grid_version = msg.stamp + GRID_PERIOD_S, self.map.version
                out.append(Out(MAP_TOPIC, t, occupancy_grid(self.map, t)))
        elif isinstance(msg, LocalMap):
            out += self.on_map(msg, t)
        elif isinstance(msg, LidarScan):
            out.append(Out(robot_topic(msg.robot, "scan"), t, laser_scan(msg, t)))
        elif isinstance(msg, PoseEstimate):
            self.robots.add(msg.robot)
            self.extend_path(msg)
            out.append(Out(TF_TOPIC, t, frame_transforms(msg, t)))
        elif isinstance(msg, TaskState):
            self.tasks[msg.robot] = msg
            body = {"stamp": msg.stamp, "robots": [json_body(self.tasks[k]) for k in sorted(self.tasks)]}
            out.append(Out(TASKS_TOPIC, t, JsonRecord(TASKS_SCHEMA, body)))
        elif isinstance(msg, RobotStatus):
            out += self.on_status(msg, t)
        elif isinstance(msg, RadioLinks):
            self.links = msg.pairs
        elif isinstance(msg, ProcessReport):
            self.reported.add((msg.role, msg.index))
            if (msg.role, msg.index) in self.vanished:  # its report came in after its token went
                _, left = self.vanished.pop((msg.role, msg.index))
                out.append(Out(LOG_TOPIC, left, log_message(Log.INFO, f"{msg.role} {msg.index} left", "logger", left)))
            if msg.rejected:
                out.append(
                    Out(
                        LOG_TOPIC,
                        t,
                        log_message(
                            Log.WARNING, f"{msg.role} {msg.index} rejected {msg.rejected} messages", msg.sender, t
                        ),
                    )
                )
        return out

    def on_map(self, msg: LocalMap, t: int) -> list[Out]:
        """A robot's map band, into the merged map (the first band fixes the grid)."""
        self.map = self.map or FleetMap.like(msg)
        try:
            self.map.receive(msg)
        except MapError as err:
            return [Out(LOG_TOPIC, t, log_message(Log.WARNING, f"robot {msg.robot}: bad map band: {err}", "logger", t))]
        return []

    def on_status(self, msg: RobotStatus, t: int) -> list[Out]:
        """Agents publish their status only when it changes: each one is worth a log line."""
        last = self.status.get(msg.robot)
        self.status[msg.robot] = msg
        text = f"robot {msg.robot}: {msg.state}" + (f" ({msg.detail})" if msg.detail else "")
        out = [Out(LOG_TOPIC, t, log_message(STATUS_LEVEL.get(msg.state, Log.WARNING), text, msg.sender, t))]
        if msg.rejected > (last.rejected if last else 0):
            out.append(
                Out(
                    LOG_TOPIC,
                    t,
                    log_message(Log.WARNING, f"robot {msg.robot} has rejected {msg.rejected} messages", msg.sender, t),
                )
            )
        return out

    def on_reject(self, key: str, err: Exception, log_ns: int) -> list[Out]:
        """A message the logger could not decode (it is still logged raw, as it came)."""
        t = self.time_ns(self.stamp, log_ns)
        return [Out(LOG_TOPIC, t, log_message(Log.WARNING, f"rejected a message on {key}: {err}", "logger", t))]

    def on_alive(self, role: str, index: int, alive: bool, log_ns: int) -> list[Out]:
        """A process joined, or left: after its final report, or (see `expire`) without one."""
        t = self.time_ns(self.stamp, log_ns)
        if alive:
            return [Out(LOG_TOPIC, t, log_message(Log.INFO, f"{role} {index} joined", "logger", t))]
        if (role, index) in self.reported:
            return [Out(LOG_TOPIC, t, log_message(Log.INFO, f"{role} {index} left", "logger", t))]
        self.vanished[role, index] = (log_ns, t)  # its report may still be on its way, by another path
        return []

    def expire(self, now_ns: int | None, grace_ns: int = LEAVE_GRACE_NS) -> list[Out]:
        """Processes whose token vanished `grace_ns` ago (or, with None, at all) and sent no report:
        they were lost (a crash, a cut link)."""
        out = []
        for (role, index), (wall, t) in list(self.vanished.items()):
            if now_ns is None or now_ns - wall >= grace_ns:
                del self.vanished[role, index]
                out.append(
                    Out(
                        LOG_TOPIC,
                        t,
                        log_message(
                            Log.ERROR,
                            f"{role} {index} lost: its liveliness token vanished without a final report",
                            "logger",
                            t,
                        ),
                    )
                )
        return out

    def extend_path(self, pose: PoseEstimate) -> None:
        """The path the robot believes it drove (its estimates)."""
        path = self.paths.setdefault(pose.robot, [])
        step = self.path_step.setdefault(pose.robot, PATH_STEP_M)
        if path and math.hypot(pose.x - path[-1][0], pose.y - path[-1][1]) < step:
            return
        path.append((pose.x, pose.y))
        if len(path) > PATH_POINTS:
            path[:] = path[::2]
            self.path_step[pose.robot] = 2 * step

    def scene(self, t_ns: int) -> SceneUpdate:
        reached = {j for task in self.tasks.values() for j in task.goals_reached}
        targets = {k: (t.target_x, t.target_y) for k, t in self.tasks.items() if t.phase == "to_goal"}
        return scene_update(self.mission, sorted(self.robots), self.paths, reached, t_ns, targets, self.links)
