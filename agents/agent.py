"""`dream agent --id K`: one robot's process, a small loop over clearly named parts.

    scan + odometry of tick t  ->  localizer (where it is)  ->  task follower (where to go)  ->  policy (how)
                               ->  command for tick t
                               ->  battery (what the last tick drew)  ->  battery state
                               ->  mapper (its own occupancy grid)  ->  map bands, once a second
    peers' allocation messages, task states, liveliness  ->  allocation (who goes where)  ->  task follower
    peers' map bands (exploring)  ->  mapper (the merged map's frontiers)  ->  allocation's open goals

The world sends a robot only what its sensors read: the lidar and the wheel odometry (which drifts in
the realistic world). Where the robot is, the localizer says (`slam.Localizer`, scan-to-map matching
on the mapper's map); that estimate is what every part above works with, and it is published
(`PoseEstimate`) for `/tf` and for peers that map around each other.

The Zenoh callbacks only put messages into the inbox; all work happens in the loop. A watchdog
commands a stop when scans have not arrived for a while (the world died, or the link did).
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import queue
import threading
import time
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import zenoh

from agents.allocation import METHODS, Allocation, Liveness
from agents.battery import MODELS as BATTERY_MODELS
from agents.battery import Battery
from agents.mapper import Mapper
from agents.observation import Controller, Observation, Peer, blind, goal_polar
from agents.planner import RoutePlanner
from agents.power import power
from agents.tasks import TaskFollower
from allocator.energy import MODELS as ENERGY_MODELS
from allocator.energy import energy_model
from base.cpu import StageClock, thread_cpu_s
from base.options import ProcessOptions, bounded, option
from base.platform import Ramp
from base.runtime import stop_on_signals
from base.stats import percentiles
from mapping.grid import MapError
from protocol.bus import Bus
from protocol.identity import decode_from
from protocol.keys import Keys
from protocol.messages import (
    MISSIONS,
    AllocMessage,
    BatteryState,
    DecodeError,
    GoalBeacon,
    LidarScan,
    LocalMap,
    Message,
    MissionSpec,
    Odometry,
    PoseEstimate,
    RobotStatus,
    TaskState,
    VelocityCommand,
)
from protocol.session import add_arguments, open_session, options_from_args
from slam.localizer import Localizer, compose, inverse

log = logging.getLogger(__name__)
POLICIES = ("reactive", "rtd3")  # `agents.controller.navigation` builds them
#: The shipped RTD3 actor turning first (agents.turn_first), with the reactive controller as its
#: recovery (agents.recovery), both behind the safety shield (agents.shield). Without the shield,
#: RTD3 robots collided in 10 of 40 fixed-assignment missions (docs/policy.md, "Whole fleets").
DEFAULT_POLICY = "rtd3"
REPORT_ROUNDS = 50  # allocation rounds kept in the final report
GIVE_UP_S = 20.0  # exploring: sim seconds without getting closer before a goal is dropped
TASK_EVERY = 10  # ticks between task-state repeats (also sent on every change)
#: How long an agent may hold back its answer to tick 0 while the first plan is agreed: below the
#: watchdog (0.5 s) and the world's lockstep timeout (0.5 s), so that neither trips over it.
FIRST_PLAN_WAIT_S = 0.4
ROUND_GRACE_S = 1.0  # how long a stopping agent lets a round under way end (as --alloc-timeout by default)
#: handlings a negative control may switch off
DISABLE = ("watchdog", "sensor-check", "identity", "claim-check", "radio", "passage")
#: slam: each scan matched to the robot's map (the realistic world's default); odometry: dead reckoning,
#: the wheel odometry taken for the pose (exact in the ideal world)
LOCALIZATION = ("slam", "odometry")
PLANNERS = ("route", "none")
#: m. A robot whose sensors err (the realistic world: `MissionSpec.lidar_error` > 0) counts a goal or
#: its dock reached this much inside the goal radius of where it believes it is, so that it truly is
#: within the radius (judged by the world's truth): its estimate is off by 0.02-0.09 m (8 robots,
#: seed 3), and at the full radius 2 of 8 goals were claimed but not truly reached.
ARRIVAL_SLACK = 0.15
#: A loop that has not turned for this long (wall time; it turns every 5-50 ms) was stopped: its
#: process was paused, and past the liveliness lease its peers have shared out its goal.
WOKE_S = 2.0
PEER_STALE = 5  # ticks: a peer's estimate older than this no longer says where it is
#: m: how far apart two robots' estimates may put them from where they are (each 0.02-0.09 m off,
#: `ARRIVAL_SLACK`; two at a time rarely both at the worst, in opposite directions)
PEER_ERROR = 0.1


class Watchdog:
    """Trips when scans that were flowing have stopped for `timeout` seconds of wall time."""

    def __init__(self, timeout: float) -> None:
        self.timeout = timeout
        self.last: float | None = None  # armed by the first scan: before it there is nothing to stop

    def feed(self) -> None:
        self.last = time.monotonic()

    @property
    def tripped(self) -> bool:
        return self.last is not None and time.monotonic() - self.last > self.timeout


@dataclass(frozen=True)
class BatteryFault:
    """An injected loss of charge, as an inbox item."""

    soc: float


@dataclass
class AgentReport:
    """What an agent's final report says beside its counts (`ProcessReport.extra`, as JSON), for the
    run's summary and the fault checks."""

    allocation: list[dict[str, Any]]  # the rounds it took part in, as `Allocation.rounds` has them
    rounds_total: int  # how many there were
    peers_lost: dict[str, float]  # robot -> when (monotonic) its liveliness token vanished
    watchdog_trips: list[float]  # when (monotonic) the watchdog stopped the robot
    claims_unconfirmed: dict[str, list[int]]  # robot -> the goals it claimed that no beacon bore out
    #: scans matched, rejected (a bad fit), skipped (no map yet, too few returns); the distance field's
    #: rebuilds; CPU per matching call (`base.stats.percentiles`; none by dead reckoning)
    localization: dict[str, Any]
    #: CPU ms per tick of each stage of `Agent.step` (`base.cpu.StageClock`), the ticks stepped, and the
    #: CPU seconds of each of the process's threads (the Zenoh runtime's decode and deliver messages)
    cpu: dict[str, Any]
    #: messages from robots out of radio reach that its bus dropped (0 without a radio)
    radio_dropped: int


class Agent:
    def __init__(
        self,
        bus: Bus,
        robot: int,
        spec: MissionSpec,
        policy: Controller,
        battery: Battery,
        watchdog: float = 0.5,
        allocation: Allocation | None = None,
        mapper: Mapper | None = None,
        explore: bool = False,
        sensor_check: bool = True,
        localizer: Localizer | None = None,
        planner: RoutePlanner | None = None,
    ) -> None:
        """Without `allocation` the robot follows the mission's fixed assignment. `explore`: the goals
        are the frontiers of the shared map (`allocation` built on `mapper`'s). Without `sensor_check`
        a lidar that reads nothing plausible is driven on (a negative control). Without `localizer`
        the odometry is taken for the pose. With `planner` the policy drives for the next waypoint of a
        route on the robot's map (`agents.planner`), else straight for the target."""
        self.bus, self.keys, self.robot = bus, bus.keys, robot
        self.spec = spec
        self.policy = policy
        self.battery = battery
        self.dt = spec.dt
        self.allocation = allocation
        self.mapper = mapper or Mapper(robot, spec)
        self.localizer = localizer or Localizer(self.mapper.grid, match=False)
        self.planner = planner
        self.pose: tuple[float, float, float] | None = None  # the estimate at tick `located`
        self.located = -1
        self.matched = False  # whether the scan of tick `located` was matched to the map
        self.explore = explore
        self.sensor_check = sensor_check
        self.tasks = TaskFollower.for_robot(spec, robot, allocated=allocation is not None)
        if spec.lidar_error > 0:  # sensors that err: aim closer, so that the true pose is within reach
            self.tasks.radius = spec.goal_radius - ARRIVAL_SLACK
        if explore:
            self.tasks.give_up_s = GIVE_UP_S
        self.mapped = -1
        self.peer_poses: dict[int, PoseEstimate] = {}  # each peer's latest estimate
        self.watchdog = Watchdog(watchdog)
        self.cpu = StageClock()  # where each tick's CPU goes (the final report's `cpu`)
        self.watchdog_trips: list[float] = []  # when (monotonic) it stopped the robot: its status may not get out
        # a Queue, not a SimpleQueue: in CPython 3.11 SimpleQueue.get(timeout) can block until the next
        # put when a signal handler runs past the timeout, and after a Ctrl-C nothing more may come
        self.inbox: queue.Queue[Message | Liveness | BatteryFault] = queue.Queue()
        self.scan: LidarScan | None = None
        self.odom: Odometry | None = None
        self.odom_prev: Odometry | None = None
        self.answered = -1
        self.first_tick_at: float | None = None
        self.distance = 0.0
        self.turned = 0.0
        self.state = "ok"

    def subscribe(self) -> None:
        self.bus.subscribe(self.keys.scan(self.robot), LidarScan, self.inbox.put)
        self.bus.subscribe(self.keys.odom(self.robot), Odometry, self.inbox.put)
        # every robot's pose estimate: the shield keeps clear of robots its lidar does not see, and an
        # explorer does not map its peers as obstacles
        self.bus.subscribe(self.keys.robots("pose"), PoseEstimate, self.inbox.put)
        if self.explore:
            self.bus.subscribe(self.keys.robots("map"), LocalMap, self.inbox.put)
        if self.allocation is not None:
            self.bus.subscribe(self.keys.alloc("*"), AllocMessage, self.inbox.put)
            if not self.explore:
                self.bus.subscribe(self.keys.beacon, GoalBeacon, self.inbox.put)
            self.bus.subscribe(self.keys.robots("task"), TaskState, self.inbox.put)
            self.bus.watch_alive("agent", lambda k, alive: self.inbox.put(Liveness(k, alive)))

    # ------------------------------------------------------------ publishing
    def publishes(self) -> list[str]:
        """Every key this agent publishes on (declared before it joins)."""
        k = self.robot
        keys = [
            self.keys.cmd_vel(k),
            self.keys.pose(k),
            self.keys.battery(k),
            self.keys.task(k),
            self.keys.status(k),
            self.keys.map(k),
        ]
        return keys + ([self.keys.alloc(str(k))] if self.allocation is not None else [])

    def publish_task(self, stamp: float) -> None:
        goal, tx, ty = self.tasks.target
        self.bus.publish(
            self.keys.task(self.robot),
            TaskState(
                stamp=stamp,
                robot=self.robot,
                phase=self.tasks.phase,
                goal=goal,
                target_x=tx,
                target_y=ty,
                goals_reached=tuple(self.tasks.reached),
                goals_dropped=tuple(self.tasks.dropped),
                distance_m=self.distance,
                turn_rad=self.turned,
                energy_wh=self.battery.reading.energy_wh,
            ),
        )

    def set_state(self, state: str, stamp: float, detail: str = "") -> None:
        """A new state, published as the robot's status and logged: a warning for any but `ok`. Back to
        `ok` from a watchdog stop is logged at debug level: a starved process flaps (stop, ok, stop...
        every second or so), and its stops, collapsed to one line per 10 s with their count
        (`base.logrepeats`), say all there is (#21: an exploration under load printed 228 flaps)."""
        if state != self.state:
            level = logging.WARNING if state != "ok" else logging.DEBUG if self.state == "watchdog" else logging.INFO
            self.state = state
            self.bus.publish(
                self.keys.status(self.robot),
                RobotStatus(stamp=stamp, robot=self.robot, state=state, rejected=self.bus.rejected, detail=detail),
            )
            log.log(level, "robot %d: %s %s", self.robot, state, detail)

    def command(self, tick: int, stamp: float, v: float, omega: float) -> None:
        self.bus.publish(
            self.keys.cmd_vel(self.robot), VelocityCommand(stamp=stamp, robot=self.robot, tick=tick, v=v, omega=omega)
        )

    def drain_battery(self, odom: Odometry) -> None:
        """Draw what the robot used over the last tick (the speeds the world applied), and report it."""
        was_depleted = self.battery.reading.depleted
        r = self.battery.draw(power(odom.v, odom.omega), self.dt)
        self.bus.publish(
            self.keys.battery(self.robot),
            BatteryState(
                stamp=odom.stamp,
                robot=self.robot,
                soc=r.soc,
                voltage=r.voltage,
                current=r.current,
                energy_wh=r.energy_wh,
                depleted=r.depleted,
            ),
        )
        if r.depleted and not was_depleted:
            self.tasks.stop()
            self.publish_task(odom.stamp)
            self.set_state("depleted", odom.stamp, f"battery at cut-off ({r.voltage:.2f} V): stopped where it is")

    # ------------------------------------------------------------ loop
    def step(self, scan: LidarScan, odom: Odometry) -> None:
        """Answer one tick: follow the task, ask the policy, command; then the slower bookkeeping. A step
        that took longer than WOKE_S was stopped inside (SIGSTOP): what it would send is of the old
        plan, so it sends nothing and wakes instead."""
        began = time.monotonic()
        self.cpu.tick()
        with self.cpu.stage("localize"):
            x, y, yaw = self.locate(scan, odom)
        changed = self.tasks.update(x, y, odom.stamp)
        if self.sensor_check and blind(scan.ranges):
            self.set_state("sensor", scan.stamp, "the lidar reads nothing plausible: holding still")
        elif self.state == "sensor":
            self.set_state("ok", scan.stamp)
        if self.tasks.phase in ("waiting", "home", "stopped") or self.state == "sensor":
            v, omega = 0.0, 0.0
        else:
            _, gx, gy = self.tasks.target
            dist, angle = goal_polar(x, y, yaw, gx, gy)
            if self.planner is not None:
                with self.cpu.stage("route"):
                    wx, wy, dist = self.planner.waypoint(scan.tick, x, y, (gx, gy), lambda: self.mapper.reference()[0])
                angle = goal_polar(x, y, yaw, wx, wy)[1]
            with self.cpu.stage("policy+shield"):
                peers = self.peers_near(scan.tick, (x, y, yaw))
                v, omega = self.policy(Observation.from_scan(scan, dist, angle, odom.v, odom.omega, peers))
            if self.tasks.phase == "to_home" and self.spec.decel > 0:  # brake so as to stand at the dock
                v = min(v, math.sqrt(2 * self.spec.decel * dist))
        if self.woke_in(began):
            return
        with self.cpu.stage("command"):
            self.command(scan.tick, scan.stamp, v, omega)
        self.answered = scan.tick
        # after the command, so that neither the battery model nor the reports add to its latency
        if self.odom_prev is not None:
            self.distance += ((odom.x - self.odom_prev.x) ** 2 + (odom.y - self.odom_prev.y) ** 2) ** 0.5
        self.odom_prev = odom
        self.turned += abs(odom.omega) * self.dt
        with self.cpu.stage("battery"):
            self.drain_battery(odom)
        with self.cpu.stage("map"):
            self.update_map(scan, odom)
        with self.cpu.stage("publish"):
            self.publish_pose(scan, odom)
            if (changed or scan.tick % TASK_EVERY == 0) and not self.woke_in(began):
                self.publish_task(scan.stamp)

    def peers_near(self, tick: int, pose: tuple[float, float, float]) -> tuple[Peer, ...]:
        """The peers as their latest estimates put them, in this robot's frame, moved on at their
        speeds to `tick`; none whose latest is older than `PEER_STALE` ticks (or from the future)."""
        near = []
        back = inverse(pose)
        for p in self.peer_poses.values():
            age = tick - p.tick
            if 0 <= age <= PEER_STALE:
                ahead = p.v * age * self.dt
                x, y, yaw = compose(back, (p.x + ahead * math.cos(p.yaw), p.y + ahead * math.sin(p.yaw), p.yaw))
                near.append(Peer(x, y, yaw, p.v, p.omega))
        return tuple(near)

    def woke_in(self, began: float) -> bool:
        """Whether the process was stopped since `began` (monotonic); if so, it wakes (`wake`)."""
        away = time.monotonic() - began
        if away > WOKE_S:
            self.wake(away)
        return away > WOKE_S

    def locate(self, scan: LidarScan, odom: Odometry) -> tuple[float, float, float]:
        """Where the robot is at this tick (map frame): the localizer's estimate, once per tick."""
        if self.pose is None or scan.tick != self.located:
            logodds, version = self.mapper.reference()
            accepted = self.localizer.accepted
            self.pose = self.localizer.locate(
                (odom.x, odom.y, odom.yaw),
                np.asarray(scan.ranges),
                scan.angle_min,
                scan.angle_increment,
                scan.range_max,
                logodds,
                version,
                [(p.x, p.y) for p in self.peers_near(scan.tick, (0.0, 0.0, 0.0))],  # in the map frame
            )
            self.located, self.matched = scan.tick, self.localizer.accepted > accepted
        return self.pose

    def publish_pose(self, scan: LidarScan, odom: Odometry) -> None:
        x, y, yaw = self.locate(scan, odom)
        self.bus.publish(
            self.keys.pose(self.robot),
            PoseEstimate(
                stamp=scan.stamp,
                robot=self.robot,
                tick=scan.tick,
                x=x,
                y=y,
                yaw=yaw,
                odom_x=odom.x,
                odom_y=odom.y,
                odom_yaw=odom.yaw,
                matched=self.matched,
                v=odom.v,
                omega=odom.omega,
            ),
            reliable=False,
        )

    def update_map(self, scan: LidarScan, odom: Odometry) -> None:
        """Fuse the tick's scan into the robot's own map and publish what is due, once per tick."""
        if scan.tick <= self.mapped:
            return
        self.mapped = scan.tick
        if not blind(scan.ranges):
            self.mapper.on_scan(scan, *self.locate(scan, odom))
        for band in self.mapper.messages(scan.tick, scan.stamp):
            self.bus.publish(self.keys.map(self.robot), band)

    def allocate(self, start: bool = True) -> None:
        """Take part in the allocation rounds (without `start`, only in the one under way) and follow
        what is agreed. In a mission that has not begun (the world sent the mission at tick 0, and
        no robot moves before this agent answers tick 0) the first round starts from the start pose
        as soon as the whole team is up; an agent that joins later (a restart) waits for the world's
        odometry: its robot is where it stopped."""
        if self.allocation is None:
            return
        if self.pose is not None:
            pose = self.pose
        elif self.spec.tick == 0 and self.team_up():
            origin = self.spec.starts[self.robot]
            pose = (origin.x, origin.y, origin.yaw)
        else:
            return
        soc = self.battery.reading.soc
        if self.tasks.phase in ("to_goal", "to_home"):
            self.allocation.check_plan(*pose, soc, self.tasks.target[0] if self.tasks.phase == "to_goal" else None)
        out, agreed = self.allocation.poll((*pose, soc), start)
        if out is not None:
            self.bus.publish(self.keys.alloc(str(self.robot)), out)
        if agreed is not None and self.robot in agreed:
            goal, dock = agreed[self.robot]
            home = self.spec.homes[dock]
            if goal is None:
                goals = []
            else:
                gx, gy = self.allocation.goals[goal]  # (N, 2)
                goals = [(goal, float(gx), float(gy))]
            self.tasks.assign(goals, (home.x, home.y))
            self.publish_task(self.odom.stamp if self.odom else 0.0)

    def team_up(self) -> bool:
        """Whether every robot this one hears is up: the whole team, or with a finite radio those in
        reach (once the world has said who they are)."""
        reach = self.bus.in_reach()
        if self.bus.radio is not None and reach is None:
            return False
        team = set(range(len(self.spec.starts))) if reach is None else reach
        return self.allocation is not None and team <= self.allocation.live | {self.robot}

    def on_ctl(self, query: zenoh.Query) -> None:
        """`{"battery_fault": {"soc": S}}`: the pack suddenly loses charge down to S (fault injection)."""
        try:
            soc = float(json.loads(query.payload.to_bytes() if query.payload else b"{}")["battery_fault"]["soc"])
            if not 0.0 <= soc <= 1.0:
                raise ValueError(f"soc {soc} outside 0..1")
        except (ValueError, KeyError, TypeError) as err:
            query.reply(query.key_expr, json.dumps({"ok": False, "error": f"{type(err).__name__}: {err}"}))
            return
        self.inbox.put(BatteryFault(soc))
        query.reply(query.key_expr, json.dumps({"ok": True}))

    def handle(self, msg: Message | Liveness | BatteryFault) -> None:
        if isinstance(msg, BatteryFault):
            was = self.battery.reading.soc
            r = self.battery.drain_to(msg.soc)
            log.warning("robot %d: battery fault: state of charge %.3f -> %.3f (injected)", self.robot, was, r.soc)
            return
        if isinstance(msg, (AllocMessage, Liveness, TaskState, GoalBeacon)):
            assert self.allocation is not None  # `subscribe` asks for these only with an allocation
            if isinstance(msg, AllocMessage):
                self.allocation.on_message(msg)
            elif isinstance(msg, Liveness):
                self.allocation.on_alive(msg)
            elif isinstance(msg, TaskState):  # the peers' and this robot's own
                self.allocation.on_task(msg)
            else:
                self.allocation.on_beacon(msg)
            return
        if isinstance(msg, LocalMap):
            try:
                self.mapper.on_map(msg)
            except MapError as err:
                self.bus.reject(self.keys.map(msg.robot), err)
            return
        if isinstance(msg, LidarScan):
            self.scan = msg
            self.watchdog.feed()
        elif isinstance(msg, PoseEstimate):
            if msg.robot != self.robot:
                self.peer_poses[msg.robot] = msg
                self.mapper.on_peer(msg)
            return
        elif isinstance(msg, Odometry):
            self.odom = msg
        self.answer()

    def answer(self) -> None:
        """Step on a tick whose scan and odometry are both in, unless this is the mission's first
        tick and the first plan is still being agreed: a lockstep world then waits (at most its
        lockstep timeout), so the first round has the machine to itself instead of sharing it with
        every agent's control loop and battery. Agreed is not enough: until every robot of the plan
        follows it, a peer may still be settling, and this agent's first step would take the cores
        from it (10 robots: the slowest agent's round took about 30 ms longer, median of 5 back-to-back
        runs). The world cannot go on before that peer's answer anyway."""
        scan, odom = self.scan, self.odom
        if not (scan and odom and scan.tick == odom.tick and scan.tick > self.answered):
            return
        if scan.tick == 0 and self.allocation is not None and not self.allocation.team_follows:
            if self.explore:  # the first plan needs the first map; otherwise it waits its turn in `step`
                self.update_map(scan, odom)
            self.first_tick_at = self.first_tick_at or time.monotonic()
            if time.monotonic() - self.first_tick_at < FIRST_PLAN_WAIT_S:
                return
        if self.state == "watchdog":
            self.set_state("ok", scan.stamp)
        self.step(scan, odom)

    def report(self) -> AgentReport:
        """What the final report adds (`AgentReport`); only the first and the latest allocation rounds:
        an exploration has many, and the report must fit one message."""
        loc = self.localizer
        localization = {
            "matched": loc.accepted,
            "rejected": loc.rejected,
            "skipped": loc.skipped,
            "field_rebuilds": loc.rebuilds,
            "cpu_ms": percentiles([t * 1000 for t, _ in loc.timings]),
        }
        cpu = {"ms_per_tick": self.cpu.per_tick(), "ticks": self.cpu.ticks, "threads_s": thread_cpu_s()}
        radio_dropped = self.bus.radio.dropped if self.bus.radio is not None else 0
        if self.allocation is None:
            return AgentReport(
                allocation=[],
                rounds_total=0,
                peers_lost={},
                watchdog_trips=self.watchdog_trips,
                claims_unconfirmed={},
                localization=localization,
                cpu=cpu,
                radio_dropped=radio_dropped,
            )
        rounds = self.allocation.rounds
        return AgentReport(
            allocation=rounds if len(rounds) <= REPORT_ROUNDS else rounds[:10] + rounds[10 - REPORT_ROUNDS :],
            rounds_total=len(rounds),
            peers_lost=self.allocation.lost_at,
            watchdog_trips=self.watchdog_trips,
            claims_unconfirmed=self.allocation.claims.unconfirmed(),
            localization=localization,
            cpu=cpu,
            radio_dropped=radio_dropped,
        )

    def run(self, stop: threading.Event) -> None:
        self.publish_task(0.0)
        while not stop.is_set():
            busy = self.allocation is not None and self.allocation.busy
            turned = time.monotonic()
            try:
                msg: Message | Liveness | BatteryFault | None = self.inbox.get(timeout=0.005 if busy else 0.05)
            except queue.Empty:
                msg = None
            # before the message is handled: a scan that waited out the stop must not be answered on the
            # old plan (where a stopped process most likely stood: in `get`)
            if time.monotonic() - turned > WOKE_S:
                self.wake(time.monotonic() - turned)
            if msg is not None:
                self.handle(msg)
            self.allocate()
            self.answer()
            if self.watchdog.tripped and self.state == "ok":
                stamp = self.scan.stamp if self.scan else 0.0
                self.watchdog_trips.append(time.monotonic())
                self.command(self.answered, stamp, 0.0, 0.0)
                self.set_state("watchdog", stamp, f"no scan for {self.watchdog.timeout} s: stopping")
        self.finish_round()
        self.publish_task(self.scan.stamp if self.scan else 0.0)

    def wake(self, away_s: float) -> None:
        """After a stop of `away_s` s: hold still, and ask for a new plan before driving on its old
        one (`dream faults run pause-agent-long`: woken 12 s later, it drove for its old goal, which a
        peer held by then)."""
        if self.allocation is None or self.tasks.phase not in ("to_goal", "to_home"):
            return
        log.warning("robot %d: did not run for %.1f s: holding still until a new plan", self.robot, away_s)
        self.tasks.wait()
        self.allocation.woke()
        self.publish_task(self.scan.stamp if self.scan else 0.0)

    def finish_round(self) -> None:
        """On the way out, let an allocation round under way end (at most ROUND_GRACE_S), so that the
        report says how it ended. A mission can end while its last round runs (a robot stranded as
        the others reached home starts one), and a report taken mid-round showed agents as ending
        with different plans when only the report was early (1 of 8 runs of seed 6 at 12.3 %)."""
        deadline = time.monotonic() + ROUND_GRACE_S
        while self.allocation is not None and self.allocation.busy and time.monotonic() < deadline:
            try:
                msg = self.inbox.get(timeout=0.005)
            except queue.Empty:
                msg = None
            if isinstance(msg, AllocMessage):  # nothing else: the robot does not drive any more
                self.allocation.on_message(msg)
            self.allocate(start=False)  # peers leaving now must not start rounds of their own


def fetch_mission(bus: Bus, stop: threading.Event, timeout: float) -> MissionSpec | None:
    """Ask the world for the mission until it answers (it may start after us)."""
    deadline = time.monotonic() + timeout
    while not stop.is_set() and time.monotonic() < deadline:
        for reply in bus.session.get(bus.keys.mission, timeout=1.0):
            if reply.ok is None:
                continue
            try:
                return decode_from(str(reply.ok.key_expr), reply.ok.payload.to_bytes(), MissionSpec)
            except DecodeError as err:
                bus.reject(bus.keys.mission, err)
        stop.wait(0.2)
    return None


def wait_alive(bus: Bus, role: str, stop: threading.Event, timeout: float) -> bool:
    seen = threading.Event()
    bus.watch_alive(role, lambda k, alive: seen.set() if alive else None)
    deadline = time.monotonic() + timeout
    while not stop.is_set() and time.monotonic() < deadline:
        if seen.wait(0.1):
            return True
    return False


@dataclass
class AgentConfig(ProcessOptions):
    """What `dream agent` is started with (`dream run` writes it for each of its agents: `dream.config`)."""

    id: int = option(0, "robot index K", type=bounded(int, 0), required=True)
    policy: str = option(DEFAULT_POLICY, "navigation policy", choices=POLICIES)
    weights: str | None = option(None, "actor weights for --policy rtd3 (default: the shipped ones)", type=str)
    watchdog: float = option(0.5, "stop after this many seconds without a scan", type=bounded(float, 0, strict=True))
    battery_model: str = option("dfn", "PyBaMM battery model", choices=sorted(BATTERY_MODELS))
    soc: float = option(1.0, "initial state of charge, 0..1", type=bounded(float, 0))
    battery_interval: float = option(
        1.0, "seconds between the battery model's steps (0: every tick)", type=bounded(float, 0)
    )
    mission: str = option(
        "goals", "goals: the mission's goals; explore: goals from the frontiers of the shared map", choices=MISSIONS
    )
    allocator: str = option(
        "gnn",
        "how the agents share out goals and docks among themselves over Zenoh (fixed: robot k to goal k, no allocation)",
        choices=METHODS + ("fixed",),
    )
    energy_model: str = option("fitted", "energy model the allocation plans with", choices=ENERGY_MODELS)
    planner: str = option(
        "route",
        "route: drive for the next waypoint of a route planned on the robot's own map; none: straight for the goal",
        choices=PLANNERS,
    )
    localization: str = option(
        "slam",
        "slam: match every scan to the robot's map to correct its odometry; odometry: dead reckoning, the wheel "
        "odometry taken for the pose (exact in the ideal world)",
        choices=LOCALIZATION,
    )
    alloc_seed: int = option(0, "seed of the random allocator's draws")
    alloc_timeout: float = option(
        1.0, "seconds a peer may take to answer an allocation stage before it is left out", type=bounded(float, 0, True)
    )
    expect_logger: bool = option(False, "wait for the logger before joining")
    startup_timeout: float = option(60.0, "seconds to wait for the world")
    disable: list[str] = option(
        [],
        "switch a fault handling off, for a fault scenario's negative control only: the watchdog, the blind-lidar "
        "check, the check that a message speaks for its key, that a peer's claim of a goal is borne out by its "
        "beacon, or the radio's reach (hear every robot whatever the mission's radio range); or the passage planner "
        "that drives the route through gaps (agents.passage), to compare",
        choices=DISABLE,
    )


def build_parser(parser: argparse.ArgumentParser) -> None:
    AgentConfig.add_arguments(parser)
    add_arguments(parser)


def main(args: argparse.Namespace) -> int:
    cfg = AgentConfig.from_args(args)
    stop = stop_on_signals()
    from agents.controller import navigation  # here: torch loads only in the process that drives

    with (
        open_session(options_from_args(args)) as session,
        Bus(session, Keys(cfg.run), f"agent/{cfg.id}", trust_payload="identity" in cfg.disable) as bus,
    ):
        spec = fetch_mission(bus, stop, cfg.startup_timeout)
        if spec is None:
            log.error("robot %d: no world answered within %.0f s", cfg.id, cfg.startup_timeout)
            return 1
        if not 0 <= cfg.id < len(spec.starts):
            log.error("robot %d: the mission has only %d robots", cfg.id, len(spec.starts))
            return 2
        if spec.radio_range > 0 and "radio" not in cfg.disable:
            bus.tune_radio(cfg.id, mesh=spec.radio_mesh)
        explore = cfg.mission == "explore"
        if explore and cfg.allocator == "fixed":
            log.error("robot %d: an exploration mission needs an allocator (its goals come from the map)", cfg.id)
            return 2
        ramp = Ramp(spec.accel, spec.decel, spec.alpha) if spec.accel > 0 else None
        # in the realistic world each robot's estimate may be some centimetres off (`ARRIVAL_SLACK`)
        peer_error = PEER_ERROR if spec.lidar_error > 0 else 0.0
        passage = cfg.planner == "route" and "passage" not in cfg.disable  # it needs the route's waypoints
        policy = navigation(cfg.policy, cfg.weights, spec.dt, ramp, spec.lidar_error, peer_error, passage=passage)
        mapper = Mapper(cfg.id, spec)
        allocation = None
        if cfg.allocator != "fixed":
            goals, frontier = (mapper.lattice, mapper.open_goals) if explore else (None, None)
            allocation = Allocation(
                cfg.id,
                spec,
                cfg.allocator,
                energy_model(cfg.energy_model, spec.arena),
                cfg.alloc_timeout,
                cfg.alloc_seed,
                goals,
                frontier,
                check_claims="claim-check" not in cfg.disable,
                joined_late=spec.tick > 0,
            )
        watchdog = math.inf if "watchdog" in cfg.disable else cfg.watchdog
        agent = Agent(
            bus,
            cfg.id,
            spec,
            policy,
            Battery(cfg.battery_model, cfg.soc, interval=cfg.battery_interval),
            watchdog,
            allocation,
            mapper,
            explore,
            sensor_check="sensor-check" not in cfg.disable,
            localizer=Localizer(mapper.grid, match=cfg.localization == "slam"),
            planner=RoutePlanner(mapper.grid) if cfg.planner == "route" else None,
        )
        agent.subscribe()
        if cfg.expect_logger and not wait_alive(bus, "logger", stop, cfg.startup_timeout):
            log.warning("robot %d: no logger seen; going on", cfg.id)
        bus.serve(bus.keys.ctl(f"agent/{cfg.id}"), agent.on_ctl)
        for key in agent.publishes():
            bus.declare(key)
        bus.declare_alive("agent", cfg.id)
        agent.run(stop)
        bus.report("agent", cfg.id, json.dumps(asdict(agent.report())))
    return 0
