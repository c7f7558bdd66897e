"""Whole fleets: real processes, real Zenoh on loopback, a real PyBullet world, MCAP read back."""

from __future__ import annotations

import contextlib
import copy
import json
import shlex
import signal
import subprocess
import threading
import time
from pathlib import Path

import jsonschema
import psutil
import pytest
from conftest import DREAM, ROOT, dream_run, spawn
from mcap.reader import make_reader

from protocol.bus import Bus
from protocol.keys import Keys
from protocol.messages import RobotStatus, TaskState, VelocityCommand, decode
from protocol.session import ZenohOptions, open_session

SUMMARY_KEYS = {
    "robots",
    "goals_total",
    "goals_reached",
    "robots_home",
    "collisions",
    "stranded",
    "sim_time_s",
    "wall_time_s",
    "messages_published",
    "messages_logged",
    "mcap",
    "per_robot",
}
ROBOT_TOPICS = ("scan", "odom", "cmd_vel", "task", "battery")


def check_mission(summary: dict, robots: int) -> None:
    assert SUMMARY_KEYS <= set(summary)
    assert summary["robots"] == robots == len(summary["per_robot"])
    assert summary["goals_reached"] == summary["goals_total"] == robots
    assert summary["robots_home"] == robots
    assert summary["collisions"] == 0 and summary["stranded"] == 0
    assert summary["messages_logged"] == summary["messages_published"] > 0
    assert {
        "id",
        "goals_reached",
        "distance_m",
        "collisions",
        "home",
        "soc_start",
        "soc_end",
        "energy_wh",
        "stranded",
    } <= set(summary["per_robot"][0])
    assert all(r["distance_m"] > 1.0 for r in summary["per_robot"])
    assert all(0 < r["soc_end"] < r["soc_start"] and r["energy_wh"] > 0 for r in summary["per_robot"])
    assert summary["energy_wh"] == pytest.approx(sum(r["energy_wh"] for r in summary["per_robot"]), abs=1e-3)


def check_schema(summary: dict) -> None:
    """The summary is what docs/summary.schema.json says; and the schema tells when one is not (a key
    missing, one too many, a type changed)."""
    schema = json.loads((ROOT / "docs" / "summary.schema.json").read_text())
    jsonschema.validate(summary, schema)
    missing = copy.deepcopy(summary)
    del missing["per_robot"][0]["journey"]
    retyped = copy.deepcopy(summary)
    retyped["allocation"]["rounds"] = str(retyped["allocation"]["rounds"])
    for broken in (missing, retyped, {**summary, "goals_missed": 0}):
        with pytest.raises(jsonschema.ValidationError):
            jsonschema.validate(broken, schema)


def check_log(path: Path, keys: Keys, robots: int, expected: int) -> None:
    with path.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None, "the MCAP file is not complete"
        wire = {i: c for i, c in summary.channels.items() if c.message_encoding == "msgpack"}  # not Foxglove's
        topics = [c.topic for c in wire.values()]
        counts = {i: n for i, n in summary.statistics.channel_message_counts.items() if i in wire}
        messages = list(reader.iter_messages(topics=topics))
    assert len(topics) == len(set(topics)), "one channel per key"
    assert sum(counts.values()) == len(messages) == expected
    for k in range(robots):
        for topic in ROBOT_TOPICS:
            assert keys.robot(k, topic) in topics
    assert keys.clock in topics and keys.mission in topics
    assert all(t.startswith(keys.prefix + "/") for t in topics)
    for _, _, message in messages[:200]:
        decode(message.data)  # the exact wire bytes: they decode


def check_first_tick_waits_for_the_plan(path: Path, keys: Keys, robots: int) -> None:
    """The world publishes tick 0 only once every robot follows the first plan (publish times: one clock)."""
    following: dict[int, int] = {}
    with path.open("rb") as f:
        topics = [keys.clock] + [keys.robot(k, "task") for k in range(robots)]
        # in publish order: the logger receives the world's and the agents' messages by different paths
        records = sorted(make_reader(f).iter_messages(topics=topics), key=lambda r: r[2].publish_time)
        for _, channel, message in records:
            if channel.topic == keys.clock:
                assert len(following) == robots, (
                    f"tick 0 before robots {set(range(robots)) - set(following)} had a plan"
                )
                assert max(following.values()) < message.publish_time
                return
            msg = decode(message.data)
            if msg.phase != "waiting":
                following.setdefault(msg.robot, message.publish_time)
    raise AssertionError("no clock tick in the log")


def check_beacons(path: Path, keys: Keys, summary: dict) -> None:
    """Each goal's beacon saw the robot that truly reached it (the word agents take for a goal reached)."""
    with path.open("rb") as f:
        records = make_reader(f).iter_messages(topics=[keys.beacon])
        seen = {(m.robot, m.goal) for m in (decode(r.data) for _, _, r in records)}
    truly = {(r, int(g)) for g, rs in summary["reached_by"].items() for r in rs}
    assert truly and truly <= seen


# the ideal world's mission is slow-marked to keep `make test` under 10 minutes: the battery and
# allocation missions below fly the ideal world too
@pytest.mark.parametrize(("seed", "world"), [(0, "realistic"), pytest.param(17, "ideal", marks=pytest.mark.slow)])
def test_three_robot_mission_in_lockstep(tmp_path: Path, seed: int, world: str) -> None:
    summary = dream_run(tmp_path, "--robots", "3", "--seed", str(seed), "--world", world)
    assert summary["world_model"] == world
    check_mission(summary, 3)
    check_schema(summary)
    assert summary["clock"] == "lockstep"
    assert summary["world"]["lockstep_timeouts"] <= 2  # agents answered (a loaded CI machine may miss one)
    check_log(Path(summary["mcap"]), Keys(summary["run"]), 3, summary["messages_published"])
    check_first_tick_waits_for_the_plan(Path(summary["mcap"]), Keys(summary["run"]), 3)
    check_beacons(Path(summary["mcap"]), Keys(summary["run"]), summary)


def test_printed_commands_start_a_working_fleet(tmp_path: Path, endpoint: str) -> None:
    """`dream run --print-commands` gives command lines that fly the mission when started by hand."""
    out = subprocess.run(
        DREAM
        + [
            "run",
            "--print-commands",
            "--robots",
            "2",
            "--seed",
            "4",
            "--listen",
            endpoint,
            "--out",
            str(tmp_path / "hand.mcap"),
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    lines = [shlex.split(line) for line in out.splitlines() if line.startswith("dream ")]
    assert [line[1] for line in lines] == ["world", "logger", "agent", "agent"]
    run = Keys(lines[0][lines[0].index("--run") + 1])
    procs = [spawn(*line[1:]) for line in lines]
    try:
        with open_session(ZenohOptions(connect=[endpoint])) as session:
            home: set[int] = set()
            done = threading.Event()

            def on_task(t: TaskState) -> None:
                if t.phase == "home":
                    home.add(t.robot)
                    if len(home) == 2:
                        done.set()

            bus = Bus(session, run, "test")
            bus.subscribe(run.robots("task"), TaskState, on_task)
            assert done.wait(120), f"robots home: {sorted(home)}"
    finally:
        for p in procs:
            p.send_signal(signal.SIGINT)
        for p in procs:
            assert p.wait(20) == 0


def test_watchdog_stops_the_robot_when_the_world_dies(tmp_path: Path, endpoint: str, hub) -> None:
    run = Keys("watchdog")
    with open_session(hub) as session:
        bus = Bus(session, run, "test")
        commands: list[tuple[float, VelocityCommand]] = []
        statuses: list[tuple[float, RobotStatus]] = []
        bus.subscribe(run.cmd_vel(0), VelocityCommand, lambda m: commands.append((time.monotonic(), m)))
        bus.subscribe(run.status(0), RobotStatus, lambda m: statuses.append((time.monotonic(), m)))
        world = spawn("world", "--run", run.run, "--robots", "1", "--seed", "2", "--connect", endpoint)
        agent = spawn("agent", "--id", "0", "--run", run.run, "--connect", endpoint)
        try:
            deadline = time.monotonic() + 60
            # driving, not only turning first to its goal (seed 2: a turn of about 2 s on the spot)
            while not (len(commands) >= 20 and any(c.v > 0 for _, c in commands)) and time.monotonic() < deadline:
                time.sleep(0.05)
            assert len(commands) >= 20 and any(c.v > 0 for _, c in commands)
            world.send_signal(signal.SIGKILL)
            killed = time.monotonic()
            world.wait()
            time.sleep(1.5)
            # (a loaded machine may trip it earlier too, when the world is slow: only trips after the kill count)
            trips = [t for t, s in statuses if s.state == "watchdog" and t > killed]
            assert trips, "the agent never reported its watchdog"
            assert 0.4 < trips[0] - killed < 2.0
            after = [c for t, c in commands if t > killed + 0.3]
            assert after and all(c.v == 0.0 and c.omega == 0.0 for c in after)
            assert agent.poll() is None, "the agent must outlive the world"
        finally:
            if world.poll() is None:  # the test failed before it killed the world: leave no orphan
                world.kill()
                world.wait()
            agent.send_signal(signal.SIGINT)
            assert agent.wait(20) == 0


@pytest.mark.slow  # 35-50 s, out of `make test`'s 10 minutes; `make test-slow` flies 8 robots on 50 seeds below too
def test_eight_robot_mission(tmp_path: Path) -> None:
    summary = dream_run(tmp_path, "--robots", "8", "--seed", "3")
    check_mission(summary, 8)
    check_log(Path(summary["mcap"]), Keys(summary["run"]), 8, summary["messages_published"])


@pytest.mark.slow
@pytest.mark.parametrize("robots", [3, 8])
@pytest.mark.parametrize("seed", range(50))
def test_every_seed_completes(tmp_path: Path, robots: int, seed: int) -> None:
    summary = dream_run(tmp_path, "--robots", str(robots), "--seed", str(seed))
    check_mission(summary, robots)


def test_a_robot_too_low_to_come_back_is_stranded_without_allocation(tmp_path: Path) -> None:
    """Robot 1 starts with 10 % charge: enough to reach its goal, not to drive home (issue 4). With the
    mission's fixed assignment it goes anyway and is stranded."""
    # (the battery and allocation tests fly the ideal world they were measured in: their margins are Wh)
    summary = dream_run(
        tmp_path, "--robots", "3", "--seed", "0", "--soc", "1,0.1,1", "--allocator", "fixed", "--world", "ideal"
    )
    low, *others = [summary["per_robot"][i] for i in (1, 0, 2)]
    assert low["stranded"] and not low["home"] and low["soc_start"] == 0.1
    assert summary["stranded"] == 1
    assert all(r["home"] and not r["stranded"] for r in others)
    assert summary["messages_logged"] == summary["messages_published"]


def test_the_allocation_keeps_a_low_robot_home_and_its_goal_is_taken(tmp_path: Path) -> None:
    """The same mission allocated by the agents (gnn, the default): robot 1 cannot afford any journey,
    so it stays docked, and a robot that has finished its own goal takes robot 1's."""
    summary = dream_run(tmp_path, "--robots", "3", "--seed", "0", "--soc", "1,0.1,1", "--world", "ideal")
    assert summary["stranded"] == 0 and summary["robots_home"] == 3 and summary["collisions"] == 0
    assert summary["per_robot"][1]["goals_reached"] == 0
    assert sorted(summary["reached_by"]) == ["0", "1", "2"] and all(len(r) == 1 for r in summary["reached_by"].values())
    assert summary["allocation"]["rounds"] >= 2 and summary["allocation"]["same_final_assignment"]


@pytest.mark.parametrize("allocator", ["gnn", "random"])
def test_gnn_spares_the_low_robot_that_random_strands(tmp_path: Path, allocator: str) -> None:
    """Seed 6, robot 1 at 12.3 %: it can afford the goal and dock nearest to it and not much more.
    The GNN gives it those (0.12 Wh by the planning model, within its 0.13 Wh budget); the paper's
    random allocation sends it four times as far (0.49 Wh), and it is stranded. (At 12.1 % it can
    afford no goal at all by this model, and every allocator keeps it home.)"""
    summary = dream_run(
        tmp_path, "--robots", "3", "--seed", "6", "--soc", "1,0.123,1", "--allocator", allocator, "--world", "ideal"
    )
    low = summary["per_robot"][1]
    assert low["soc_start"] == 0.123
    if allocator == "gnn":
        assert summary["stranded"] == 0 and summary["robots_home"] == 3 and summary["goals_reached"] == 3
    else:
        assert low["stranded"] and not low["home"] and summary["stranded"] == 1
    assert summary["allocation"]["same_final_assignment"]


def test_no_orphans_when_dream_run_is_killed(tmp_path: Path) -> None:
    """Children watch their parent: a SIGKILLed `dream run` takes its whole fleet down with it."""
    run = subprocess.Popen(
        DREAM + ["run", "--quiet", "--robots", "2", "--clock", "realtime", "--out", str(tmp_path / "orphan.mcap")],
        cwd=ROOT,
        stdin=subprocess.DEVNULL,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    parent = psutil.Process(run.pid)

    def children() -> list[psutil.Process]:
        """Its logger, world and agents (forked by its fork server, so its grandchildren)."""
        found = []
        for p in parent.children(recursive=True):
            with contextlib.suppress(psutil.Error):
                if "dream.cli" in " ".join(p.cmdline()):
                    found.append(p)
        return found

    deadline = time.monotonic() + 90
    while len(children()) < 4 and time.monotonic() < deadline:  # logger, world, 2 agents
        time.sleep(0.2)
    fleet = children()
    assert len(fleet) == 4
    run.kill()
    run.wait()
    gone, alive = psutil.wait_procs(fleet, timeout=15)
    assert not alive, f"orphans left: {[p.cmdline() for p in alive]}"


def test_summary_counts_everything_after_a_clean_stop(tmp_path: Path) -> None:
    """An interrupted mission (Ctrl-C) still stops in order: every report in, nothing lost. (In
    lockstep: a realtime world publishes scans and odometry best-effort, and may drop one.)"""
    summary_path = tmp_path / "s.json"
    run = subprocess.Popen(
        DREAM
        + ["run", "--quiet", "--robots", "2", "--out", str(tmp_path / "int.mcap"), "--summary", str(summary_path)],
        cwd=ROOT,
        stdin=subprocess.DEVNULL,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    mcap = tmp_path / "int.mcap"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and (not mcap.exists() or mcap.stat().st_size < 64 * 1024):
        time.sleep(0.2)  # until a few chunks of the mission are on disk: the robots are moving
    run.send_signal(signal.SIGINT)
    assert run.wait(60) == 1, "interrupted before the robots were home: the run reports failure"
    summary = json.loads(summary_path.read_text())
    # (home is where the truth puts a robot: at 2 s it may still stand on its dock, its goal not reached)
    assert 0 < summary["sim_time_s"] and summary["goals_reached"] < 2 and summary["interrupted"]
    assert summary["reports"] == ["agent/0", "agent/1", "world"]
    assert summary["messages_logged"] == summary["messages_published"] > 0
