"""The Foxglove channels of a real mission's MCAP file, each decoded with the schema the file holds,
checked against the raw wire messages beside them; and a replay of that file into a fresh logger."""

from __future__ import annotations

import dataclasses
import json
import math
import signal
import subprocess
import threading
import time
from collections import defaultdict
from pathlib import Path
from typing import Any, NamedTuple

import jsonschema
import numpy as np
import pytest
from conftest import DREAM, ROOT, dream_run, spawn
from mcap.records import Channel, Message, Schema
from mcap_protobuf.decoder import DecoderFactory

from base.platform import V_MAX
from logs.foxglove import PATH_STEP_M, SIM_TIME_METADATA, FoxgloveView, sim_ns
from logs.layout import layout
from logs.replay import replay
from logs.stream import LogInfo, read_stream
from mapping.grid import FleetMap, GridSpec, decode_band, occupancy_percent
from protocol.bus import Bus
from protocol.keys import Keys
from protocol.messages import (
    BatteryState,
    ClockTick,
    DecodeError,
    LidarScan,
    MissionSpec,
    Obstacle,
    Odometry,
    Pose2D,
    PoseEstimate,
    RadioLinks,
    RobotStatus,
    TaskState,
    decode,
    encode,
)
from protocol.session import open_session

ROBOTS = 2
LEVELS = {1: "DEBUG", 2: "INFO", 3: "WARNING", 4: "ERROR", 5: "FATAL"}


class Decoded(NamedTuple):
    log_ns: int
    value: Any  # a protocol message (wire), a protobuf message or a JSON body


class Log(NamedTuple):
    info: LogInfo
    channels: dict[str, Channel]
    schemas: dict[str, Schema | None]
    messages: dict[str, list[Decoded]]  # topic -> messages in file order

    @property
    def epoch_ns(self) -> int:
        return int(self.info.metadata[SIM_TIME_METADATA]["epoch_ns"])

    def wire(self, keys: Keys, k: int, topic: str) -> list[Any]:
        return [d.value for d in self.messages[keys.robot(k, topic)]]


def read_log(path: Path) -> Log:
    """Every message decoded by its channel's own schema: protobuf classes built from the file's
    descriptors, JSON validated against the file's JSON schema, msgpack by the wire protocol."""
    protobuf = DecoderFactory()
    validators: dict[int, Any] = {}
    channels: dict[str, Channel] = {}
    schemas: dict[str, Schema | None] = {}
    messages: dict[str, list[Decoded]] = defaultdict(list)

    def on_message(schema: Schema | None, channel: Channel, msg: Message) -> None:
        channels[channel.topic], schemas[channel.topic] = channel, schema
        if channel.message_encoding == "msgpack":
            try:
                value = decode(msg.data)
            except DecodeError:
                value = None  # logged as it came, garbage included
        elif channel.message_encoding == "protobuf":
            value = protobuf.decoder_for("protobuf", schema)(msg.data)
        else:
            assert channel.message_encoding == "json" and schema.encoding == "jsonschema"
            if schema.id not in validators:
                spec = json.loads(schema.data)
                validators[schema.id] = jsonschema.validators.validator_for(spec)(spec)
            value = json.loads(msg.data)
            validators[schema.id].validate(value)
        messages[channel.topic].append(Decoded(msg.log_time, value))

    info = read_stream(path, on_message)
    assert info.complete
    return Log(info, channels, schemas, dict(messages))


@pytest.fixture(scope="module")
def mission(tmp_path_factory: pytest.TempPathFactory) -> tuple[dict, Log]:
    summary = dream_run(tmp_path_factory.mktemp("foxglove"), "--robots", str(ROBOTS), "--seed", "4")
    assert summary["goals_reached"] == summary["robots_home"] == ROBOTS
    return summary, read_log(Path(summary["mcap"]))


def proto_ns(ts: Any) -> int:
    return ts.seconds * 1_000_000_000 + ts.nanos


def test_laser_scans_equal_the_scans_sent(mission) -> None:
    summary, log = mission
    keys = Keys(summary["run"])
    for k in range(ROBOTS):
        sent = {sim_ns(s.stamp): s for s in log.wire(keys, k, "scan")}
        scans = log.messages[f"/robot_{k}/scan"]
        assert log.schemas[f"/robot_{k}/scan"].name == "foxglove.LaserScan"
        assert len(scans) == len(sent) > 50
        for d in scans:
            scan, raw = d.value, sent[proto_ns(d.value.timestamp) - log.epoch_ns]
            assert isinstance(raw, LidarScan) and raw.robot == k
            assert scan.frame_id == f"robot_{k}/base_link"
            assert list(scan.ranges) == list(raw.ranges), "the ranges that were sent, exactly"
            assert scan.start_angle == raw.angle_min
            assert scan.end_angle == pytest.approx(raw.angle_min + (len(raw.ranges) - 1) * raw.angle_increment)
            assert scan.end_angle - scan.start_angle + raw.angle_increment == pytest.approx(math.pi), "180°"


def test_map_grid_is_the_merge_of_the_bands_sent(mission) -> None:
    """Each foxglove.Grid equals the sum of the robots' map bands written before it (file order: the
    logger derives as it writes); it is the map that `dream run` scored, and that map is good."""
    summary, log = mission
    keys = Keys(summary["run"])
    assert log.schemas["/map"].name == "foxglove.Grid"
    assert len(log.messages["/map"]) >= summary["sim_time_s"] // 2, "about once a second of sim time"
    bands = {keys.map(k) for k in range(ROBOTS)}
    merged: FleetMap | None = None
    checked = []

    def on_message(schema: Schema | None, channel: Channel, msg: Message) -> None:
        nonlocal merged
        if channel.topic in bands:
            band = decode(msg.data)
            merged = merged or FleetMap(GridSpec(band.origin_x, band.origin_y, band.width, band.height))
            merged.update(
                band.robot,
                band.row0,
                decode_band(merged.spec, band.row0, band.rows, band.width, band.height, band.cells),
            )
        elif channel.topic == "/map":
            grid = DecoderFactory().decoder_for("protobuf", schema)(msg.data)
            assert grid.frame_id == "map" and grid.cell_size.x == merged.spec.resolution == 0.05
            assert (grid.pose.position.x, grid.column_count) == (merged.spec.origin_x, merged.spec.width)
            assert [f.name for f in grid.fields] == ["occupancy", "red", "green", "blue", "alpha"]
            cells = np.frombuffer(grid.data, dtype=np.uint8).reshape(-1, grid.cell_stride)
            checked.append(np.array_equal(cells[:, 0].view(np.int8), occupancy_percent(merged.logodds).ravel()))

    read_stream(Path(summary["mcap"]), on_message)
    assert checked and all(checked)
    assert summary["coverage"] > 0.5 and summary["map_iou"] > 0.85, (summary["coverage"], summary["map_iou"])


def test_plot_map_draws_and_scores_the_logged_map(mission, tmp_path: Path) -> None:
    summary, _ = mission
    png = tmp_path / "map.png"
    out = json.loads(
        subprocess.run(
            DREAM + ["log", "plot-map", summary["mcap"], str(png), "--json"],
            cwd=ROOT,
            capture_output=True,
            text=True,
            check=True,
        ).stdout
    )
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000
    assert out["robots"] == list(range(ROBOTS)) and out["complete_file"] and out["rejected"] == 0
    assert out["coverage"] == pytest.approx(summary["coverage"], abs=0.01)
    assert out["map_iou"] == pytest.approx(summary["map_iou"], abs=0.01)
    missing = subprocess.run(
        DREAM + ["log", "plot-map", str(tmp_path / "none.mcap"), str(png)], cwd=ROOT, capture_output=True, text=True
    )
    assert missing.returncode != 0 and "no such file" in missing.stderr.lower()


def test_transforms_form_one_tree_rooted_at_map(mission) -> None:
    summary, log = mission
    keys = Keys(summary["run"])
    parents: dict[str, set[str]] = defaultdict(set)
    tf_times: dict[str, set[int]] = defaultdict(set)
    poses: dict[tuple[str, int], Any] = {}
    assert log.schemas["/tf"].name == "foxglove.FrameTransforms"
    for d in log.messages["/tf"]:
        for tf in d.value.transforms:
            parents[tf.child_frame_id].add(tf.parent_frame_id)
            tf_times[tf.child_frame_id].add(proto_ns(tf.timestamp))
            poses[tf.child_frame_id, proto_ns(tf.timestamp)] = tf
    assert all(len(p) == 1 for p in parents.values()), f"a frame with several parents: {dict(parents)}"
    parent = {child: p.pop() for child, p in parents.items()}
    assert "map" not in parent, "map is the root"
    for frame in parent:
        seen = [frame]
        while seen[-1] != "map":
            assert seen[-1] in parent and parent[seen[-1]] not in seen, f"{frame} does not reach map: {seen}"
            seen.append(parent[seen[-1]])
    for k in range(ROBOTS):
        assert [parent[f"robot_{k}/base_link"], parent[f"robot_{k}/odom"], parent[f"robot_{k}/map"]] == [
            f"robot_{k}/odom",
            f"robot_{k}/map",
            "map",
        ]
        scans = {proto_ns(d.value.timestamp) for d in log.messages[f"/robot_{k}/scan"]}
        answered = tf_times[f"robot_{k}/base_link"]  # the agent's estimates: one per scan it answered
        assert answered <= scans and all(t > max(answered) for t in scans - answered), (
            "every scan has the robot's pose at its own time, but those the mission ended before"
        )
        odoms = {o.tick: o for o in log.wire(keys, k, "odom")}
        for est in log.wire(keys, k, "pose"):
            tf, odom = poses[f"robot_{k}/base_link", log.epoch_ns + sim_ns(est.stamp)], odoms[est.tick]
            assert (tf.translation.x, tf.translation.y) == (odom.x, odom.y) == (est.odom_x, est.odom_y)
            assert 2 * math.atan2(tf.rotation.z, tf.rotation.w) == pytest.approx(odom.yaw, abs=1e-9)


def test_scene_holds_the_mission(mission) -> None:
    summary, log = mission
    keys = Keys(summary["run"])
    [spec] = [d.value for d in log.messages[keys.mission]]
    assert isinstance(spec, MissionSpec) and spec.obstacles
    scenes = log.messages["/scene"]
    assert log.schemas["/scene"].name == "foxglove.SceneUpdate"
    assert len(scenes) == pytest.approx(summary["sim_time_s"] / 0.5, abs=2), "2 Hz of sim time"
    last = {e.id: e for e in scenes[-1].value.entities}
    assert {"walls", "obstacles", "goals", "homes"} | {f"robot_{k}" for k in range(ROBOTS)} <= set(last)
    assert len(last["walls"].cubes) == 4
    drawn = sorted(
        [(c.pose.position.x, c.pose.position.y, c.size.x, c.size.y) for c in last["obstacles"].cubes]
        + [(c.pose.position.x, c.pose.position.y, c.size.x, c.size.x) for c in last["obstacles"].cylinders]
    )
    assert drawn == sorted((o.x, o.y, o.size_x, o.size_y if o.shape == "box" else o.size_x) for o in spec.obstacles)
    assert len(last["goals"].cylinders) == len(spec.goals) and len(last["homes"].cubes) == len(spec.homes)
    for k in range(ROBOTS):
        robot = last[f"robot_{k}"]
        assert robot.frame_id == f"robot_{k}/base_link" and robot.frame_locked
        path = [(p.x, p.y) for p in last[f"path_{k}"].lines[0].points]
        poses = [(p.x, p.y) for p in log.wire(keys, k, "pose")]
        assert len(path) > 10 and path[0] == poses[0] and set(path) <= set(poses), "where it believed it was"
        assert all(math.dist(a, b) >= PATH_STEP_M for a, b in zip(path, path[1:]))
        targets = {(t.target_x, t.target_y) for t in log.wire(keys, k, "task") if t.phase == "to_goal"}
        drawn_targets = {
            (c.pose.position.x, c.pose.position.y)
            for d in scenes
            for e in d.value.entities
            if e.id == f"target_{k}"
            for c in e.cylinders
        }
        assert drawn_targets and drawn_targets <= targets, "the goal the robot was heading for"
        assert math.dist(path[-1], poses[-1]) < PATH_STEP_M + 0.5 * V_MAX, "at most one scene period behind"


def test_json_channels_validate_and_plot_state_of_charge(mission) -> None:
    summary, log = mission
    keys = Keys(summary["run"])
    for k in range(ROBOTS):
        for topic in ("battery", "odom", "cmd_vel", "task"):
            channel, schema = log.channels[f"/robot_{k}/{topic}"], log.schemas[f"/robot_{k}/{topic}"]
            assert channel.message_encoding == "json" and schema.encoding == "jsonschema"
            wire = log.wire(keys, k, topic)
            assert [d.value for d in log.messages[f"/robot_{k}/{topic}"]] == [
                json.loads(json.dumps(m.__dict__)) for m in wire
            ], "the same fields as on the wire"
        soc = [d.value["soc"] for d in log.messages[f"/robot_{k}/battery"]]
        assert all(0.0 <= s <= 1.0 for s in soc) and soc[-1] < soc[0]
        assert isinstance(log.wire(keys, k, "battery")[0], BatteryState)
    tasks = log.messages["/fleet/tasks"][-1].value
    assert [t["robot"] for t in tasks["robots"]] == list(range(ROBOTS))
    assert all(t["phase"] == "home" for t in tasks["robots"])


def test_derived_channels_share_the_sim_clock(mission) -> None:
    """Each derived message's log time is the epoch plus its sim stamp, whatever its channel."""
    _, log = mission
    for topic, decoded in log.messages.items():
        if log.channels[topic].message_encoding == "msgpack":
            continue
        for d in decoded:
            v = d.value
            if isinstance(v, dict):
                own = log.epoch_ns + sim_ns(v["stamp"])
            else:
                stamped = (
                    v.transforms[0] if hasattr(v, "transforms") else v.entities[0] if hasattr(v, "entities") else v
                )
                own = proto_ns(stamped.timestamp)
            assert d.log_ns == own, topic


def test_every_channel_lies_on_the_missions_sim_time(mission) -> None:
    """One clock: every channel's messages, raw and derived, are logged within the mission's sim-time
    span (on the file's epoch), and a raw message no earlier than the world's clock tick it followed."""
    summary, log = mission
    ticks = [d for d in log.messages[Keys(summary["run"]).clock]]
    end = max(d.value.stamp for d in ticks)
    assert end == pytest.approx(summary["sim_time_s"], abs=0.2)
    for topic, decoded in log.messages.items():
        first, last = min(d.log_ns for d in decoded), max(d.log_ns for d in decoded)
        assert log.epoch_ns <= first and last <= log.epoch_ns + sim_ns(end), topic
    for d in ticks:
        assert d.log_ns == log.epoch_ns + sim_ns(d.value.stamp)


def test_a_clean_mission_logs_joins_and_leaves_and_no_error(mission) -> None:
    _, log = mission
    lines = [(LEVELS[d.value.level], d.value.message) for d in log.messages["/log"]]
    assert log.schemas["/log"].name == "foxglove.Log"
    for role in ["world 0"] + [f"agent {k}" for k in range(ROBOTS)]:
        assert ("INFO", f"{role} joined") in lines and ("INFO", f"{role} left") in lines
    assert not [line for line in lines if line[0] in ("ERROR", "FATAL")]


def test_log_info_prints_schema_names(mission) -> None:
    summary, log = mission
    out = subprocess.run(
        DREAM + ["log", "info", summary["mcap"]], cwd=ROOT, capture_output=True, text=True, check=True
    ).stdout
    rows = {line.split()[0]: line.split()[1:] for line in out.splitlines()[3:]}
    assert rows["/robot_0/scan"][1:] == ["protobuf", "foxglove.LaserScan"]
    assert rows["/tf"][1:] == ["protobuf", "foxglove.FrameTransforms"]
    assert rows["/scene"][1:] == ["protobuf", "foxglove.SceneUpdate"]
    assert rows["/log"][1:] == ["protobuf", "foxglove.Log"]
    assert rows["/map"][1:] == ["protobuf", "foxglove.Grid"]
    assert rows["/robot_1/battery"][1:] == ["json", "dream.BatteryState"]
    assert rows[Keys(summary["run"]).scan(0)][1:] == ["msgpack", "-"]
    assert f"{summary['messages_published']} raw in {summary['channels']} wire channels" in out
    info = json.loads(
        subprocess.run(
            DREAM + ["log", "info", summary["mcap"], "--json"], cwd=ROOT, capture_output=True, text=True, check=True
        ).stdout
    )
    assert {c["topic"]: c["schema"] for c in info["channels"]}["/tf"] == "foxglove.FrameTransforms"
    assert info["wire_messages"] == summary["messages_logged"] == summary["messages_published"]


def logger_stats(session, keys: Keys) -> dict:
    for reply in session.get(keys.ctl("logger"), timeout=2.0):
        if reply.ok is not None:
            return json.loads(reply.ok.payload.to_bytes())
    return {}


def start_logger(session, keys: Keys, path: Path, endpoint: str) -> subprocess.Popen:
    logger = spawn("logger", "--run", keys.run, "--out", str(path), "--connect", endpoint)
    up = threading.Event()
    bus = Bus(session, keys, "test")
    bus.watch_alive("logger", lambda k, alive: up.set() if alive else None)
    assert up.wait(60)
    return logger


def stop_logger(session, keys: Keys, logger: subprocess.Popen, written: int) -> None:
    deadline = time.monotonic() + 20
    while logger_stats(session, keys).get("written", -1) < written and time.monotonic() < deadline:
        time.sleep(0.05)
    assert logger_stats(session, keys)["written"] == written
    logger.send_signal(signal.SIGINT)
    assert logger.wait(30) == 0


def test_replay_drives_a_fresh_logger_under_a_new_run_id(mission, tmp_path: Path, hub, endpoint) -> None:
    summary, log = mission
    old, new = Keys(summary["run"]), Keys("replayed")
    path = tmp_path / "replayed.mcap"
    with open_session(hub) as session:
        logger = start_logger(session, new, path, endpoint)
        out = subprocess.run(
            DREAM
            + [
                "log",
                "replay",
                summary["mcap"],
                "--run",
                new.run,
                "--as-fast-as-possible",
                "--expect-logger",
                "--quiet",
                "--connect",
                endpoint,
            ],
            cwd=ROOT,
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert out.returncode == 0, out.stderr[-2000:]
        wire = log.info.wire_messages
        assert f"replayed {wire} messages on {log.info.wire_channels} channels as dream/replayed" in out.stdout
        stop_logger(session, new, logger, wire)
    again = read_log(path)
    assert again.info.wire_messages == wire == summary["messages_published"]
    raw = {t: [d.value for d in ds] for t, ds in log.messages.items() if t.startswith(old.prefix + "/")}
    replayed = {t: [d.value for d in ds] for t, ds in again.messages.items() if t.startswith(new.prefix + "/")}
    assert replayed == {new.prefix + t[len(old.prefix) :]: v for t, v in raw.items()}, "every message, in order"
    derived = {t: len(ds) for t, ds in log.messages.items() if t.startswith("/") and t != "/log"}
    assert {t: len(ds) for t, ds in again.messages.items() if t.startswith("/") and t != "/log"} == derived


def test_replay_keeps_sim_time_pace(mission, hub) -> None:
    """Replayed on the subscriber's own session: nothing in between but the replay's own pacing."""
    summary, log = mission
    keys, speed = Keys("paced"), 20.0
    arrivals: list[float] = []
    with open_session(hub) as session:
        sub = session.declare_subscriber(keys.all, lambda sample: arrivals.append(time.monotonic()))
        done = replay(session, log.info, keys.run, speed, progress=False)
        sub.undeclare()
    sim_span = log.messages[Keys(summary["run"]).clock][-1].value.stamp
    assert len(arrivals) == done.messages == log.info.wire_messages
    # never ahead of the sim clock; behind it by no more than a loaded machine's hiccup
    assert sim_span / speed * 0.95 <= arrivals[-1] - arrivals[0] <= sim_span / speed + 1.0


def test_logger_reports_trouble_and_asks_for_a_missed_mission(tmp_path: Path, hub, endpoint) -> None:
    """A logger that missed the mission asks the world's queryable for it; a garbage message, a robot
    on watchdog and an agent that vanishes without its report each become a foxglove.Log line."""
    keys, path = Keys("trouble"), tmp_path / "trouble.mcap"
    spec = MissionSpec(
        arena=8.0,
        obstacles=(Obstacle(shape="box", x=1.0, y=2.0), Obstacle(shape="cylinder", x=-2.0)),
        starts=(Pose2D(),),
        goals=(Pose2D(x=3.0),),
        homes=(Pose2D(y=-3.0),),
    )
    with open_session(hub) as session:
        world_spec = dataclasses.replace(spec, sender="world")
        queryable = session.declare_queryable(keys.mission, lambda query: query.reply(keys.mission, encode(world_spec)))
        logger = start_logger(session, keys, path, endpoint)
        world, agent = Bus(session, keys, "world"), Bus(session, keys, "agent/5")
        token = session.liveliness().declare_token(keys.alive("agent", 5))
        time.sleep(0.3)
        world.publish(keys.odom(5), Odometry(robot=5, stamp=0.1, tick=1, x=0.5))
        world.publish(keys.clock, ClockTick(stamp=0.2, tick=2))
        agent.publish(keys.status(5), RobotStatus(robot=5, stamp=0.2, state="watchdog", detail="no scan"))
        session.put(keys.robot(5, "task"), b"not msgpack at all")
        agent.publish(keys.task(5), TaskState(robot=5, stamp=0.2, phase="to_goal", goal=0))
        time.sleep(0.3)
        token.undeclare()
        time.sleep(0.3)
        stop_logger(session, keys, logger, world.published + agent.published + 1)
        queryable.undeclare()
    log = read_log(path)
    lines = [(LEVELS[d.value.level], d.value.message) for d in log.messages["/log"]]
    assert ("INFO", "agent 5 joined") in lines
    assert ("WARNING", "robot 5: watchdog (no scan)") in lines
    assert any(
        level == "WARNING" and text.startswith(f"rejected a message on {keys.robot(5, 'task')}")
        for level, text in lines
    )
    assert ("ERROR", "agent 5 lost: its liveliness token vanished without a final report") in lines
    [scene] = [d.value for d in log.messages["/scene"]]
    obstacles = {e.id: e for e in scene.entities}["obstacles"]
    assert len(obstacles.cubes) == len(obstacles.cylinders) == 1, "the mission the logger asked for"


def test_the_shipped_layout_is_the_generated_one_and_any_fleet_gets_its_own() -> None:
    """`docs/foxglove-layout.json` is `dream log layout --robots 5`, and a layout for N robots has a
    scan layer and a plot line for each."""
    shipped = json.loads((ROOT / "docs" / "foxglove-layout.json").read_text())
    assert shipped == layout(5)
    panels = layout(12)["configById"]
    assert [p["value"] for p in panels["Plot!soc"]["paths"]] == [f"/robot_{k}/battery.soc" for k in range(12)]
    assert {f"/robot_{k}/scan" for k in range(12)} <= set(panels["3D!dream"]["topics"])


def test_a_run_renders_as_its_truth_left_it(mission, tmp_path: Path) -> None:
    """`dream log render` draws the arena from the log's truth: every robot's box, in its colour."""
    import matplotlib.image

    from world.render import ROBOT_RGB

    summary, _ = mission
    out = tmp_path / "scene.png"
    subprocess.run([*DREAM, "log", "render", summary["mcap"], str(out), "--size", "480", "360"], check=True)
    image = (matplotlib.image.imread(out)[:, :, :3] * 255).round()
    assert image.shape == (360, 480, 3)
    for k in range(ROBOTS):  # lit, a box's faces stay within some 30 levels of its colour (robots 0, 1:
        # blue and orange, far from every colour of the scene's own)
        assert (np.abs(image - ROBOT_RGB[k]).max(axis=2) < 40).sum() > 20, f"robot {k} is not drawn"


def test_layout_shows_channels_the_logger_writes(mission) -> None:
    """Every topic the shipped layout draws, plots or tabulates exists (for the robots the run has)."""
    _, log = mission
    layout = json.loads((ROOT / "docs" / "foxglove-layout.json").read_text())
    panels = layout["configById"]
    paths = [p["value"] for p in panels["Plot!soc"]["paths"]] + [panels["Table!tasks"]["topicPath"]]
    topics = (
        list(panels["3D!dream"]["topics"]) + [panels["Log!log"]["topicToRender"]] + [p.split(".")[0] for p in paths]
    )
    present = [t for t in topics if not t.startswith("/robot_") or int(t.split("/")[1][6:]) < ROBOTS]
    assert {f"/robot_{k}/battery.soc" for k in range(5)} <= set(paths), "the layout has room for 5 robots"
    assert {f"/robot_{k}/scan" for k in range(5)} <= set(topics)
    assert set(present) <= set(log.channels)
    for path in paths:
        topic, field = path.split(".")
        if topic in log.channels:
            assert field in json.loads(log.schemas[topic].data)["properties"]


def test_the_scene_draws_the_radio_links_between_the_robots() -> None:
    """Robots 0 and 1 in reach of each other, 2 of neither: one grey line, from 0 to 1."""
    view = FoxgloveView()
    view.on_message(MissionSpec(arena=10.0, radio_range=3.0), 0)
    for k, x in enumerate((0.0, 2.0, 8.0)):
        view.on_message(PoseEstimate(robot=k, x=x, y=1.0), 0)
    view.on_message(RadioLinks(tick=0, range_m=3.0, pairs=(0, 1)), 0)
    [scene] = [o.message for o in view.on_message(ClockTick(tick=0), 0) if o.topic == "/scene"]
    [radio] = [e for e in scene.entities if e.id == "radio"]
    assert [(p.x, p.y) for p in radio.lines[0].points] == [(0.0, 1.0), (2.0, 1.0)]
