"""The bus over real Zenoh sessions on loopback: exact counts, rejected garbage, liveliness."""

from __future__ import annotations

import signal
import threading
import time

import zenoh
from conftest import spawn

from protocol.bus import Bus
from protocol.keys import Keys
from protocol.messages import (
    BatteryState,
    ClockTick,
    Odometry,
    ProcessReport,
    RadioLinks,
    TaskState,
    VelocityCommand,
    encode,
)
from protocol.radio import Radio, connected, group, links_within, neighbours
from protocol.session import ZenohOptions, open_session

KEYS = Keys("bus-test")
BLOCK = zenoh.CongestionControl.BLOCK  # exact counts: nothing may be dropped


def wait_for(cond, timeout: float = 10.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(0.02)
    return cond()


def test_valid_messages_arrive_in_order_and_garbage_is_counted(hub, endpoint) -> None:
    with open_session(hub) as rx_session, open_session(ZenohOptions(connect=[endpoint])) as tx_session:
        rx = Bus(rx_session, KEYS, "logger")
        tx = Bus(tx_session, KEYS, "agent/1")
        got: list[VelocityCommand] = []
        rx.subscribe(KEYS.cmd_vel(1), VelocityCommand, got.append)
        ready = threading.Event()
        rx.watch_alive("agent", lambda k, alive: None)
        tx.watch_alive("logger", lambda k, alive: ready.set())
        rx.declare_alive("logger")  # the token follows the subscriber: routes are in place
        assert ready.wait(10)
        for i in range(50):
            tx.publish(KEYS.cmd_vel(1), VelocityCommand(robot=1, tick=i, v=0.1))
            tx_session.put(KEYS.cmd_vel(1), b"\x93garbage" * (i % 5), congestion_control=BLOCK)
        tx.publish(KEYS.cmd_vel(1), Odometry(robot=1))  # valid, but not a command
        assert wait_for(lambda: len(got) == 50 and rx.rejected == 51), (len(got), rx.rejected)
        assert [m.tick for m in got] == list(range(50))
        assert [m.seq for m in got] == list(range(50)) and {m.sender for m in got} == {"agent/1"}
        assert {m.incarnation for m in got} == {tx.incarnation}
        assert tx.published == 51
        time.sleep(0.2)
        assert len(got) == 50 and rx.rejected == 51


def test_a_killed_process_vanishes_for_its_peers(hub, endpoint) -> None:
    with open_session(hub) as session:
        bus = Bus(session, KEYS, "test")
        events: list[tuple[float, int, bool]] = []
        bus.watch_alive("world", lambda k, alive: events.append((time.monotonic(), k, alive)))
        world = spawn("world", "--run", KEYS.run, "--robots", "1", "--connect", endpoint, "--startup-timeout", "600")
        try:
            assert wait_for(lambda: any(alive for _, _, alive in events), 60)
            world.send_signal(signal.SIGKILL)
            killed = time.monotonic()
            assert wait_for(lambda: any(not alive for _, _, alive in events), 5)
            gone = next(t for t, _, alive in events if not alive)
            assert gone - killed < 1.0
        finally:
            world.kill()
            world.wait()


def test_identity_comes_from_the_key_not_the_payload(hub, endpoint) -> None:
    """Robot 1, on its own keys, writes robot 2 or agent/2 into its messages: none is believed, each
    is counted, and a callback that raises on a valid message is counted too, never into Zenoh."""
    with open_session(hub) as rx_session, open_session(ZenohOptions(connect=[endpoint])) as tx_session:
        rx = Bus(rx_session, KEYS, "world")
        commands: list[VelocityCommand] = []
        reports: list[ProcessReport] = []
        rx.subscribe(KEYS.robots("cmd_vel"), VelocityCommand, commands.append)
        rx.subscribe(KEYS.reports, ProcessReport, reports.append)
        rx.subscribe(KEYS.robots("battery"), BatteryState, lambda msg: 1 / 0)
        tokens: list[int] = []
        rx.watch_alive("agent", lambda k, alive: tokens.append(k))
        robot1 = Bus(tx_session, KEYS, "agent/1")
        ready = threading.Event()
        robot1.watch_alive("logger", lambda k, alive: ready.set())
        rx.declare_alive("logger")
        assert ready.wait(10)
        robot1.publish(KEYS.cmd_vel(1), VelocityCommand(robot=2, v=1.0))  # another robot
        robot1.publish(KEYS.report("agent", 1), ProcessReport(role="agent", index=2))  # another index
        robot1.publish(KEYS.report("agent", 1), ProcessReport(role="world", index=1))  # another role
        forged = encode(VelocityCommand(sender="agent/2", robot=1, v=1.0))  # another sender
        tx_session.put(KEYS.cmd_vel(1), forged, congestion_control=BLOCK)
        tx_session.put(
            f"{KEYS.prefix}/robot/x/cmd_vel",
            encode(VelocityCommand(sender="agent/1", robot=1)),
            congestion_control=BLOCK,
        )  # a key of no robot
        robot1.publish(KEYS.battery(1), BatteryState(robot=1))  # valid; the callback raises
        bad_token = tx_session.liveliness().declare_token(f"{KEYS.prefix}/alive/agent/x")
        robot1.publish(KEYS.cmd_vel(1), VelocityCommand(robot=1, v=0.5))  # the one to believe
        robot1.declare_alive("agent", 1)
        assert wait_for(lambda: rx.rejected == 7 and commands and 1 in tokens), (rx.rejected, commands, tokens)
        time.sleep(0.2)
        assert [(c.robot, c.v) for c in commands] == [(1, 0.5)] and reports == [] and tokens == [1]
        assert rx.rejected == 7
        bad_token.undeclare()


def test_a_tuned_radio_hears_only_robots_in_reach(hub, endpoint) -> None:
    """Robot 0's bus, tuned to the radio, hears robot 1 (its messages and its liveliness) only while
    the world's links join the two; the world it always hears. What it drops it counts."""
    with open_session(hub) as rx_session, open_session(ZenohOptions(connect=[endpoint])) as tx_session:
        rx = Bus(rx_session, KEYS, "agent/0")
        rx.tune_radio(0)
        tasks: list[TaskState] = []
        alive: list[tuple[int, bool]] = []
        rx.subscribe(KEYS.robots("task"), TaskState, tasks.append)
        rx.subscribe(KEYS.clock, ClockTick, lambda msg: alive.append((-1, True)))
        rx.watch_alive("agent", lambda k, up: alive.append((k, up)))
        robot1, world = Bus(tx_session, KEYS, "agent/1"), Bus(tx_session, KEYS, "world")
        ready = threading.Event()
        robot1.watch_alive("logger", lambda k, up: ready.set())
        rx.declare_alive("logger")
        assert ready.wait(10)
        robot1.declare_alive("agent", 1)
        robot1.publish(KEYS.task(1), TaskState(robot=1, goal=0))  # no links heard yet: nobody in reach
        world.publish(KEYS.clock, ClockTick(tick=1))
        assert wait_for(lambda: rx.radio is not None and rx.radio.dropped == 1 and (-1, True) in alive)
        assert rx.in_reach() is None and tasks == [] and (1, True) not in alive
        world.publish(KEYS.radio, RadioLinks(tick=1, range_m=3.0, pairs=links_within([0, 2, 9], [0, 0, 0], 3.0)))
        assert wait_for(lambda: (1, True) in alive)
        assert rx.in_reach() == {0, 1}
        robot1.publish(KEYS.task(1), TaskState(robot=1, goal=1))
        assert wait_for(lambda: [t.goal for t in tasks] == [1])
        world.publish(KEYS.radio, RadioLinks(tick=2, range_m=3.0, pairs=links_within([0, 4, 9], [0, 0, 0], 3.0)))
        assert wait_for(lambda: (1, False) in alive)
        robot1.publish(KEYS.task(1), TaskState(robot=1, goal=2))
        assert wait_for(lambda: rx.radio.dropped == 2)
        time.sleep(0.2)
        assert [t.goal for t in tasks] == [1] and rx.in_reach() == {0}
        assert [a for a in alive if a[0] == 1] == [(1, True), (1, False)]


def test_radio_links_join_robots_within_range() -> None:
    assert links_within([0, 2, 5, 2], [0, 0, 0, 2.9], 3.0) == (0, 1, 1, 2, 1, 3)
    assert neighbours((0, 1, 1, 2, 1, 3), 1) == {0, 2, 3} and neighbours((0, 1), 2) == set()
    assert group((0, 1, 1, 2, 3, 4), 0) == {0, 1, 2} and group((0, 1), 3) == {3}
    assert connected((0, 1, 1, 2), 3) and not connected((0, 1, 1, 2), 4)


def test_a_mesh_radio_hears_its_whole_connected_group_and_one_hop_only_its_neighbours() -> None:
    chain = RadioLinks(tick=3, pairs=(0, 1, 1, 2, 3, 4))  # 0-1-2, and 3-4 apart
    hop, mesh = Radio(0), Radio(0, mesh=True)
    assert hop.update(chain) == ({1}, set()) and mesh.update(chain) == ({1, 2}, set())
    assert hop.reach() == {0, 1} and mesh.reach() == {0, 1, 2} and not mesh.hears(3)
    assert mesh.update(RadioLinks(tick=2, pairs=())) is None, "older links than the last are ignored"
    assert mesh.update(RadioLinks(tick=4, pairs=(1, 2))) == (set(), {1, 2})
