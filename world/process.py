"""`dream world`: the world core on the bus.

Each tick it publishes the clock, every robot's odometry and scan and, last (no agent waits for
it), its truth (`WorldTruth`, what the run is judged by: reliably, in realtime too, so that no
verdict hangs on a dropped tick) and the goals' beacons (`GoalBeacon`: who has just come within
reach of which goal, the only word agents take for a goal reached), then applies each robot's
latest command. In `lockstep` it waits for every live agent's answer to the tick (with a timeout,
so that a dead or slow agent cannot stall the others), and holds the clock while none is live; in
`realtime` it ticks on the wall clock at
10 Hz and counts the ticks it could not finish in time.

An agent's odometry and scan are what its sensors read (`--world realistic`: a noisy lidar and
wheel odometry that drifts, `world.sensors`; `ideal`: the truth); the truth goes only on `truth`.

Tick 0 waits for the fleet to be up and, in a goals mission, for the agents' first allocation round:
until every agent's task state has left "waiting" (at most `PLAN_WAIT_S`). The round then has the
cores to itself; with the first tick's lidar, its logging and every agent's reading of it beside it,
the slowest of ten agents took about 10 ms longer (back-to-back runs). (Exploring, the first plan
needs the first scans.)

As a simulator it can also break a sensor on request (`ctl/world`, for fault-injection tests): a
robot's lidar then reads NaN, infinity or zero everywhere for a number of ticks.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import threading
import time
from typing import TYPE_CHECKING

from base.cpu import StageClock, thread_cpu_s
from base.platform import ACCEL_MAX, ALPHA_MAX, DECEL_MAX, LIDAR_ERROR
from base.runtime import stop_on_signals
from base.stats import percentiles
from protocol.keys import Keys
from protocol.messages import (
    ClockTick,
    GoalBeacon,
    LidarScan,
    MissionSpec,
    Odometry,
    RadioLinks,
    TaskState,
    VelocityCommand,
    WorldTruth,
    encode,
)
from protocol.radio import connected, links_within
from protocol.session import add_arguments, open_session, options_from_args
from world.config import WorldConfig
from world.scenario import FLEET, generate
from world.sensors import realism_for

if TYPE_CHECKING:  # at run time they load in `main`: `dream world --help` needs neither PyBullet nor Zenoh
    import numpy as np
    import zenoh

    from protocol.bus import Bus
    from world.core import World

log = logging.getLogger(__name__)
STALE_COMMAND_S = 0.5  # realtime: a command older than this (wall time) is replaced by a stop
LIDAR_FAULTS = {"nan": float("nan"), "inf": float("inf"), "zeros": 0.0}
PLAN_WAIT_S = 1.0  # at most this long (wall time) for the first plan before tick 0
REPEAT_S = 1.0  # beacons' sightings and radio links are told again this often (sim time), for those that missed them


class WorldNode:
    def __init__(
        self,
        bus: Bus,
        world: World,
        clock: str = "lockstep",
        lockstep_timeout: float = 0.5,
        fresh_only: bool = True,
        radio_range: float = 0.0,
    ) -> None:
        """`fresh_only`: a lockstep tick applies only commands for that tick, and stops a robot whose
        answer is late; off (a negative control only), it applies each robot's latest command.
        `radio_range` > 0: the robots' radios reach that far, and the world says who reaches whom."""
        self.bus, self.world, self.keys = bus, world, bus.keys
        self.lockstep = clock == "lockstep"
        self.lockstep_timeout = lockstep_timeout
        self.fresh_only = fresh_only
        self.n = len(world.robots)
        self._cond = threading.Condition()
        self._commands: dict[int, VelocityCommand] = {}
        self._received_at: dict[int, float] = {}
        self.live: set[int] = set()
        self.logger_live = False
        self.following: set[int] = set()  # agents whose task state has left "waiting": they have a plan
        self.late_ticks = 0
        self.timeouts = 0
        self.tick_ms: list[float] = []
        self.cpu = StageClock()  # where each tick's CPU goes (the summary's `cpu`)
        self.latency_ms: list[float] = []  # scan published -> that tick's command received
        self._scan_sent: dict[int, float] = {}
        self.wall_s = 0.0
        self.lidar_faults: dict[int, tuple[float, int]] = {}  # robot -> (reading, last faulty tick)
        self._at_goal: dict[int, int] = {}  # robot -> the goal it was within reach of at the last truth
        self._sightings: dict[tuple[int, int], int] = {}  # (robot, goal) -> the tick a beacon first saw it
        self.radio_range = radio_range
        self._links: tuple[int, ...] | None = None  # the radio links last told
        self.radio_ticks = self.connected_ticks = 0  # ticks with a finite radio, and those it connected all

    # ------------------------------------------------------------ inputs (Zenoh threads)
    def on_command(self, cmd: VelocityCommand) -> None:
        if 0 <= cmd.robot < self.n:
            with self._cond:
                if cmd.tick == self.world.tick and cmd.robot in self._scan_sent:
                    self.latency_ms.append((time.monotonic() - self._scan_sent.pop(cmd.robot)) * 1000)
                self._commands[cmd.robot] = cmd
                self._received_at[cmd.robot] = time.monotonic()
                self._cond.notify_all()

    def on_agent(self, k: int, alive: bool) -> None:
        with self._cond:
            (self.live.add if alive else self.live.discard)(k)
            self._cond.notify_all()
        log.info("agent %d %s", k, "joined" if alive else "is gone")

    def on_task(self, msg: TaskState) -> None:
        if msg.phase != "waiting":
            with self._cond:
                self.following.add(msg.robot)
                self._cond.notify_all()

    def on_logger(self, k: int, alive: bool) -> None:
        with self._cond:
            self.logger_live = alive
            self._cond.notify_all()

    def on_query(self, query: zenoh.Query) -> None:
        query.reply(
            self.keys.mission,
            encode(
                dataclasses.replace(
                    self.world.spec, sender=self.bus.sender, incarnation=self.bus.incarnation, tick=self.world.tick
                )
            ),
        )

    def on_ctl(self, query: zenoh.Query) -> None:
        """`{"lidar_fault": {"robot": K, "mode": "nan"|"inf"|"zeros", "ticks": N}}`: break robot K's lidar."""
        try:
            fault = json.loads(query.payload.to_bytes() if query.payload else b"{}")["lidar_fault"]
            robot, reading, ticks = int(fault["robot"]), LIDAR_FAULTS[fault["mode"]], int(fault["ticks"])
            if not 0 <= robot < self.n or ticks < 1:
                raise ValueError(f"robot {robot} or ticks {ticks} out of range")
        except (ValueError, KeyError, TypeError) as err:
            query.reply(query.key_expr, json.dumps({"ok": False, "error": f"{type(err).__name__}: {err}"}))
            return
        with self._cond:
            first = self.world.tick + 1
            self.lidar_faults[robot] = (reading, first + ticks - 1)
        log.warning("robot %d: lidar reads %s from tick %d for %d ticks (injected)", robot, fault["mode"], first, ticks)
        query.reply(query.key_expr, json.dumps({"ok": True, "first_tick": first, "last_tick": first + ticks - 1}))

    # ------------------------------------------------------------ loop
    def wait_for_fleet(self, expect_logger: bool, timeout: float, stop: threading.Event) -> None:
        """Hold tick 0 until every agent (and the logger) is up, so that nothing is missed."""
        deadline = time.monotonic() + timeout
        with self._cond:
            while not stop.is_set() and time.monotonic() < deadline:
                if len(self.live) == self.n and (self.logger_live or not expect_logger):
                    return
                self._cond.wait(0.1)
        log.warning(
            "starting with agents %s of %d%s",
            sorted(self.live),
            self.n,
            "" if self.logger_live or not expect_logger else ", without the logger",
        )

    def wait_for_plans(self, stop: threading.Event, timeout: float = PLAN_WAIT_S) -> None:
        """Hold tick 0 until no live agent is still waiting for its first plan (see the module's docstring)."""
        deadline = time.monotonic() + timeout
        with self._cond:
            while not stop.is_set() and time.monotonic() < deadline:
                if self.live <= self.following:
                    return
                self._cond.wait(0.05)
        log.warning("starting while agents %s still wait for a plan", sorted(self.live - self.following))

    def hold_while_alone(self, stop: threading.Event) -> bool:
        """Lockstep: hold the clock while no agent is live (every one is gone, or this world lost its
        link to them: the router died), as tick 0 waits for the fleet. Ticking on would step robots
        that nobody drives, as fast as the machine goes (a 2 s outage of the router: some 1500 ticks),
        into a bus that may carry them nowhere; held, the clock goes on from where it stopped once an
        agent is back. False once `stop` is set."""
        with self._cond:
            while not self.live and not stop.is_set():
                self._cond.wait(0.1)
        return not stop.is_set()

    def publish_tick(self, scans: np.ndarray) -> None:
        """The tick's clock, and each robot's odometry and scan (`scans`: the lidar's, this tick)."""
        w, t, stamp = self.world, self.world.tick, self.world.sim_time
        self.bus.publish(
            self.keys.clock, ClockTick(stamp=stamp, tick=t, dt=w.dt, lockstep=self.lockstep), reliable=False
        )
        lidar = w.lidar
        for k, r in enumerate(w.robots):
            o = w.odometry(k)  # what the wheels report; the collisions are the bumper's
            self.bus.publish(
                self.keys.odom(k),
                Odometry(
                    stamp=stamp, robot=k, tick=t, x=o.x, y=o.y, yaw=o.yaw, v=o.v, omega=o.omega, collisions=r.collisions
                ),
                reliable=False,
            )
            with self._cond:
                self._scan_sent[k] = time.monotonic()
            ranges = tuple(scans[k])
            fault = self.lidar_faults.get(k)
            if fault is not None and t <= fault[1]:
                ranges = (fault[0],) * len(ranges)
            self.bus.publish(
                self.keys.scan(k),
                LidarScan(
                    stamp=stamp,
                    robot=k,
                    tick=t,
                    angle_min=lidar.angle_min,
                    angle_increment=lidar.increment,
                    range_max=lidar.range_max,
                    ranges=ranges,
                ),
                reliable=False,
            )
        self.publish_truth()

    def publish_truth(self) -> None:
        """The tick's truth; a goal beacon's word for each robot that has just come within reach of a
        goal (once per visit, reliably: an agent believes a claimed goal only on that word); and, with
        a finite radio, who reaches whom when that changes. Every sighting so far and the links are
        told again each REPEAT_S: a robot cut off from the network or stopped when a peer reached a
        goal would otherwise never believe that peer's claim, and would go to the goal again
        (`dream faults run partition`: robot 1 reached all three goals so)."""
        truth = self.world.truth()
        self.bus.publish(self.keys.truth, truth)
        repeat = truth.tick > 0 and truth.tick % max(1, round(REPEAT_S / self.world.dt)) == 0
        for k, g in enumerate(truth.goal):
            if g >= 0 and self._at_goal.get(k) != g:
                self._sightings.setdefault((k, g), truth.tick)
                self._tell_beacon(truth.stamp, self._sightings[(k, g)], k, g)
            self._at_goal[k] = g
        if repeat:
            for (k, g), tick in self._sightings.items():
                self._tell_beacon(truth.stamp, tick, k, g)
        self.publish_links(truth, repeat)

    def publish_links(self, truth: WorldTruth, repeat: bool = False) -> None:
        """Who reaches whom by radio where `truth` has the robots: when it changed, or `repeat`."""
        if self.radio_range <= 0:
            return
        pairs = links_within(truth.x, truth.y, self.radio_range)
        self.radio_ticks += 1
        self.connected_ticks += connected(pairs, self.n)
        if pairs != self._links or repeat:
            links = RadioLinks(stamp=truth.stamp, tick=truth.tick, range_m=self.radio_range, pairs=pairs)
            self.bus.publish(self.keys.radio, links)
            self._links = pairs

    def _tell_beacon(self, stamp: float, tick: int, robot: int, goal: int) -> None:
        self.bus.publish(self.keys.beacon, GoalBeacon(stamp=stamp, tick=tick, robot=robot, goal=goal))

    def commands_for_tick(self, tick: int, deadline: float) -> dict[int, tuple[float, float]]:
        with self._cond:
            if self.lockstep:

                def answered() -> bool:
                    return all(k in self._commands and self._commands[k].tick >= tick for k in self.live)

                while not answered():
                    left = deadline - time.monotonic()
                    if left <= 0:
                        self.timeouts += 1
                        break
                    self._cond.wait(left)
                fresh = {
                    k: c
                    for k, c in self._commands.items()
                    if (c.tick >= tick or not self.fresh_only) and k in self.live
                }
            else:
                now = time.monotonic()
                fresh = {
                    k: c
                    for k, c in self._commands.items()
                    if k in self.live and now - self._received_at[k] < STALE_COMMAND_S
                }
        return {k: (c.v, c.omega) for k, c in fresh.items()}

    def run(self, stop: threading.Event) -> None:
        period = self.world.dt
        next_tick = t0 = time.monotonic()
        while not stop.is_set():
            if self.lockstep and not self.hold_while_alone(stop):
                break
            start = time.monotonic()
            self.cpu.tick()
            with self.cpu.stage("lidar"):
                scans = self.world.scans()
            with self.cpu.stage("publish"):
                self.publish_tick(scans)
            if self.lockstep:
                commands = self.commands_for_tick(self.world.tick, start + self.lockstep_timeout)
            else:
                next_tick += period
                if stop.wait(max(0.0, next_tick - time.monotonic() - 0.002)):
                    break
                commands = self.commands_for_tick(self.world.tick, next_tick)
                if time.monotonic() > next_tick + 0.1 * period:
                    self.late_ticks += 1
                    next_tick = time.monotonic()  # do not try to catch up in a burst
            with self.cpu.stage("physics"):
                self.world.step(commands)
            self.tick_ms.append((time.monotonic() - start) * 1000)
        self.wall_s = time.monotonic() - t0

    def summary(self) -> dict:
        return {
            "world": "ideal" if self.world.realism is None else "realistic",
            "ticks": self.world.tick,
            "sim_time_s": round(self.world.sim_time, 3),
            "wall_s": round(self.wall_s, 3),
            "late_ticks": self.late_ticks,
            "lockstep_timeouts": self.timeouts,
            "radio": {
                "range_m": self.radio_range,  # 0: unlimited
                "mesh": self.world.spec.radio_mesh,
                "connected_share": round(self.connected_ticks / self.radio_ticks, 4) if self.radio_ticks else 1.0,
            },
            "tick_ms": percentiles(self.tick_ms),
            "scan_to_command_ms": percentiles(self.latency_ms),
            "cpu": {"ms_per_tick": self.cpu.per_tick(), "threads_s": thread_cpu_s()},
            "per_robot": [
                {"id": k, "collisions": r.collisions, "distance_m": round(r.distance, 3)}
                for k, r in enumerate(self.world.robots)
            ],
        }


def build_parser(parser: argparse.ArgumentParser) -> None:
    WorldConfig.add_arguments(parser)
    add_arguments(parser)


def main(args: argparse.Namespace) -> int:
    from protocol.bus import Bus
    from world.core import World

    cfg = WorldConfig.from_args(args)
    stop = stop_on_signals()
    level = dataclasses.replace(FLEET, obstacles=cfg.obstacles)
    spec: MissionSpec = generate(cfg.robots, cfg.seed, level, arena=cfg.arena, docks=cfg.docks)
    if cfg.mission == "explore":
        spec = dataclasses.replace(spec, goals=(), assignment=())
    if cfg.world_model == "realistic":  # the robots' own platform: velocities that ramp, a lidar that errs
        spec = dataclasses.replace(spec, accel=ACCEL_MAX, decel=DECEL_MAX, alpha=ALPHA_MAX, lidar_error=LIDAR_ERROR)
    spec = dataclasses.replace(spec, radio_range=cfg.radio_range, radio_mesh=cfg.radio_mesh)
    keys = Keys(cfg.run)
    with (
        open_session(options_from_args(args)) as session,
        World(spec, realism=realism_for(cfg.world_model, spec.seed)) as world,
        Bus(session, keys, "world", block_all=cfg.clock == "lockstep", trust_payload="identity" in cfg.disable) as bus,
    ):
        node = WorldNode(
            bus,
            world,
            cfg.clock,
            cfg.lockstep_timeout,
            fresh_only="freshness" not in cfg.disable,
            radio_range=cfg.radio_range,
        )
        bus.serve(keys.mission, node.on_query)
        bus.serve(keys.ctl("world"), node.on_ctl)
        bus.subscribe(keys.robots("cmd_vel"), VelocityCommand, node.on_command)
        bus.subscribe(keys.robots("task"), TaskState, node.on_task)
        bus.watch_alive("agent", node.on_agent)
        bus.watch_alive("logger", node.on_logger)
        for key in [
            keys.clock,
            keys.mission,
            keys.truth,
            keys.beacon,
            keys.radio,
            *(keys.odom(k) for k in range(cfg.robots)),
            *(keys.scan(k) for k in range(cfg.robots)),
        ]:
            bus.declare(key, reliable=key in (keys.mission, keys.truth, keys.beacon, keys.radio))
        bus.declare_alive("world")
        node.wait_for_fleet(cfg.expect_logger, cfg.startup_timeout, stop)
        node.publish_links(world.truth())  # who hears whom at the starts: the first round needs it
        if cfg.mission != "explore":
            node.wait_for_plans(stop)
        bus.publish(keys.mission, spec)
        log.info(
            "mission seed %d: %d robots, %d obstacles, clock %s, %s world",
            spec.seed,
            len(spec.starts),
            len(spec.obstacles),
            cfg.clock,
            cfg.world_model,
        )
        node.run(stop)
        node.publish_truth()  # where the last step left the robots: no tick published that
        bus.report("world", 0, extra=json.dumps(node.summary()))
    return 0
