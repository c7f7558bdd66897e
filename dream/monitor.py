"""What `dream run` watches on the bus while a mission flies: the clock, the task states, the goals'
beacons, the maps, the batteries and every process's last report."""

from __future__ import annotations

import json
import logging
import threading
import time
from collections.abc import Mapping

from agents.agent import AgentReport
from agents.claims import GoalClaims
from mapping.grid import FleetMap, GridSpec, MapError
from mapping.truth import score as score_map
from protocol.bus import Bus
from protocol.messages import BatteryState, ClockTick, GoalBeacon, LocalMap, MissionSpec, ProcessReport, TaskState

log = logging.getLogger(__name__)

SETTLE_S = 2.0


class Monitor:
    """What `dream run` watches on the bus: the clock, every task state, the robots' maps and the
    final reports."""

    def __init__(self, bus: Bus, robots: int, arena: float = 10.0, explore: bool = False) -> None:
        """`explore`: there are no fixed goals (one per robot otherwise)."""
        self.bus = bus
        self.robots = robots
        self.goals = None if explore else robots
        self.sim_time = 0.0
        self.tasks: dict[int, TaskState] = {}
        self.arrived: dict[int, TaskState] = {}  # the task state at which each robot got home
        self.battery: dict[int, BatteryState] = {}
        self.reports: dict[str, ProcessReport] = {}
        self.agent_reports: dict[str, AgentReport] = {}  # what the agents' latest reports say, parsed once
        self.joined_at: dict[int, float] = {}
        self.live: set[int] = set()
        self.reached: dict[int, set[int]] = {}  # every goal each robot has reported reached
        self.claims = GoalClaims(beacons=not explore)  # ... and those the goals' beacons bore out
        self.dropped: dict[int, set[int]] = {}  # ... and given up (exploring)
        self.idle_since: float | None = None  # since when every live robot has been parked
        self.changed = threading.Event()
        self.map = FleetMap(GridSpec.for_arena(arena))
        self.mission: MissionSpec | None = None
        self._map_lock = threading.Lock()
        bus.watch_alive("agent", self.on_agent)
        bus.subscribe(bus.keys.robots("map"), LocalMap, self.on_map)
        bus.subscribe(bus.keys.mission, MissionSpec, self.on_mission)
        bus.subscribe(bus.keys.clock, ClockTick, self.on_clock)
        bus.subscribe(bus.keys.robots("task"), TaskState, self.on_task)
        bus.subscribe(bus.keys.beacon, GoalBeacon, self.on_beacon)
        bus.subscribe(bus.keys.reports, ProcessReport, self.on_report)
        bus.subscribe(bus.keys.robots("battery"), BatteryState, self.on_battery)

    def on_agent(self, k: int, alive: bool) -> None:
        (self.live.add if alive else self.live.discard)(k)
        if alive:
            self.joined_at.setdefault(k, time.monotonic())
        self.changed.set()

    def on_clock(self, msg: ClockTick) -> None:
        self.sim_time = msg.stamp

    def on_task(self, msg: TaskState) -> None:
        self.tasks[msg.robot] = msg
        self.reached.setdefault(msg.robot, set()).update(msg.goals_reached)
        self.claims.claim(msg.robot, msg.goals_reached)
        self.dropped.setdefault(msg.robot, set()).update(msg.goals_dropped)
        if msg.phase == "home":
            self.arrived.setdefault(msg.robot, msg)
        self.changed.set()

    def on_beacon(self, msg: GoalBeacon) -> None:
        self.claims.sighting(msg.robot, msg.goal)
        self.changed.set()

    def on_battery(self, msg: BatteryState) -> None:
        self.battery[msg.robot] = msg

    def on_map(self, msg: LocalMap) -> None:
        with self._map_lock:
            try:
                self.map.receive(msg)
            except MapError as err:
                self.bus.reject(self.bus.keys.map(msg.robot), err)

    def on_mission(self, msg: MissionSpec) -> None:
        self.mission = msg

    def map_score(self) -> Mapping[str, float | None]:
        """`coverage` and `map_iou` of the fleet's merged map against the world's layout."""
        with self._map_lock:
            if self.mission is None:
                return {"coverage": None, "map_iou": None}
            return score_map(self.map.logodds, self.mission, self.map.spec)

    def on_report(self, msg: ProcessReport) -> None:
        name = f"{msg.role}/{msg.index}" if msg.role == "agent" else msg.role
        self.reports[name] = msg
        self.agent_reports.pop(name, None)  # only the latest report speaks
        if msg.role == "agent" and msg.extra:
            try:
                self.agent_reports[name] = AgentReport(**json.loads(msg.extra))
            except (ValueError, TypeError) as err:  # bad JSON, or keys that are not a report's
                log.warning("%s: its report's extra is no agent report, left out: %s", name, err)
        self.changed.set()

    @property
    def goals_reached(self) -> int:
        """Goals claimed and borne out by their beacons (all claimed, exploring)."""
        return len(self.claims.confirmed)

    @property
    def reached_by(self) -> dict[int, list[int]]:
        """Goal -> the robots that reached it (one each, in a mission that went right)."""
        out: dict[int, list[int]] = {}
        for robot, goals in sorted(self.reached.items()):
            for g in goals:
                out.setdefault(g, []).append(robot)
        return out

    @property
    def complete(self) -> bool:
        """Every goal is reached and every live robot is home or stopped for good (an empty battery);
        or, with goals left (or none fixed: exploring), every live robot has stayed parked for
        `SETTLE_S` (nobody will take them)."""
        if len(self.tasks) < self.robots:
            return False
        parked = all(self.tasks[k].phase in ("home", "stopped") for k in self.live if k in self.tasks)
        if not parked or not self.live:
            self.idle_since = None
            return False
        if self.goals is not None and self.goals_reached >= self.goals:
            return True
        now = time.monotonic()
        self.idle_since = self.idle_since or now
        return now - self.idle_since >= SETTLE_S
