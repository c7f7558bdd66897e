"""What `dream run` watches on the bus while a mission flies: the clock, the task states, the goals'
beacons, the maps, the batteries and every process's last report."""

from __future__ import annotations

import json
import logging
import sys
import threading
import time
from collections.abc import Mapping
from typing import TextIO

from tqdm import tqdm

from agents.agent import AgentReport
from agents.claims import GoalClaims
from mapping.grid import FleetMap, GridSpec, MapError
from mapping.truth import score as score_map
from protocol.bus import Bus
from protocol.messages import BatteryState, ClockTick, GoalBeacon, LocalMap, MissionSpec, ProcessReport, TaskState

log = logging.getLogger(__name__)

SETTLE_S = 2.0

#: Why a mission ended (`RunSummary.ended`), and how the summary says it.
ENDED = {
    "complete": "complete",
    "time limit": "ended at its sim-time limit",
    "interrupted": "interrupted",
    "stalled": "stalled (its clock stopped)",
    "world exited": "ended when its world process exited",
}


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


class Progress:
    """What `dream run` shows on stderr while a mission flies: the agents starting (`starting 8
    agents… 3/8 live`: they take tens of seconds to load), then the goals reached (exploring: the map's
    coverage) with the sim time and the real-time factor, then why it ended. The children's lines go
    through `write`, above the bar, never onto it. Disabled (`--quiet`), it shows nothing at all."""

    SCORE_EVERY_S = 1.0  # the map's coverage takes some 20 ms (2 cores): not at every update

    def __init__(self, monitor: Monitor, max_sim_time: float, enabled: bool, file: TextIO = sys.stderr) -> None:
        self.monitor, self.max_sim_time, self.file = monitor, max_sim_time, file
        self.bar: tqdm | None = None
        self.flying = False  # past the start-up
        self.first_tick: tuple[float, float] | None = None  # (wall, sim) when the clock was first seen ticking
        self.scored_at = 0.0
        if enabled:
            n = monitor.robots
            self.bar = tqdm(
                total=n, file=file, desc=f"starting {n} agents…", bar_format="{desc} {n}/{total} live [{elapsed}]"
            )

    def update(self) -> None:
        m, bar, now = self.monitor, self.bar, time.monotonic()
        if bar is None:
            return
        if m.sim_time > 0 and self.first_tick is None:
            self.first_tick = (now, m.sim_time)
        if not self.flying:
            bar.n = len(m.live)
            if bar.n < m.robots and self.first_tick is None:
                bar.refresh()
                return
            bar.close()  # it stays, saying how long the start-up took
            self.flying = True
            shows = "{n}/{total} goals" if m.goals is not None else "{n}% of the map seen"
            bar = self.bar = tqdm(
                total=m.goals or 100,
                file=self.file,
                desc=f"{m.robots} robots",
                bar_format="{desc} |{bar:24}| " + shows + "{postfix}",
            )
        if m.goals is not None:
            bar.n = m.goals_reached
        elif now - self.scored_at >= self.SCORE_EVERY_S:
            self.scored_at = now
            bar.n = round(100 * (m.map_score()["coverage"] or 0.0))
        rtf = ""
        if self.first_tick is not None:
            wall, sim = now - self.first_tick[0], m.sim_time - self.first_tick[1]
            if wall > 0 and (wall > 0.5 or sim >= 1.0):  # a few ticks (or a fast fleet's second): worth showing
                rtf = f", {sim / wall:.1f}x real time"
        home = sum(t.phase == "home" for t in m.tasks.values())
        bar.set_postfix_str(f"sim {m.sim_time:.1f} of {self.max_sim_time:g} s{rtf}, {home}/{m.robots} home")

    def write(self, line: str) -> None:
        """A child's line, above the bar (tqdm's lock keeps the threads' lines whole)."""
        tqdm.write(line, file=self.file)

    def close(self, ended: str | None) -> None:
        """The last state, and why the mission ended (None: it did not begin, or an error ended it):
        the fleet's stop (its last reports, the log: seconds) follows."""
        if self.bar is None:
            return
        if self.flying:
            self.update()
        self.bar.close()
        self.bar = None
        if ended is None:
            return
        self.write(f"ended ({ended}) at {self.monitor.sim_time:.1f} s sim: stopping the fleet and closing the log…")
