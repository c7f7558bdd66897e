"""`dream run`: start the logger, the world and N agents as separate processes, fly, stop, summarise.

The children are spawned (fork + exec of a fresh interpreter: no Zenoh session is ever inherited)
in their own session, so that a Ctrl-C reaches only this process, which then stops them in order:
world and agents first (each publishes its last report), the logger once it has everything.
Every child connects to this process's Zenoh endpoint; gossip then links the peers directly, so
the fleet keeps talking if this process dies.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import shlex
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import psutil
import zenoh
from tqdm import tqdm

from agents.agent import DEFAULT_POLICY, MISSIONS, POLICIES
from agents.allocation import add_arguments as add_allocation_arguments
from agents.battery import MODELS as BATTERY_MODELS
from agents.claims import GoalClaims
from base.runtime import free_port, stop_event
from base.stats import percentiles
from dream.secure import SecureRouter
from logs.logger import default_path
from logs.stream import read_stream
from logs.truth import TruthReader
from mapping.grid import FleetMap, GridSpec, MapError
from mapping.truth import score as score_map
from protocol.bus import Bus
from protocol.keys import Keys
from protocol.messages import BatteryState, ClockTick, GoalBeacon, LocalMap, MissionSpec, ProcessReport, TaskState
from protocol.session import ZenohOptions, open_session
from world.scenario import DOCKS, FLEET, LayoutError, generate

log = logging.getLogger(__name__)
GRACE_S = 10.0  # for the last reports, and for the processes to exit: generous, a loaded machine is slow
SETTLE_S = 2.0
WORLD_GONE_S = 2.0
STALL_S = 60.0  # wall seconds without a clock tick, once it has ticked: the mission is stuck, end it
LOGGER_UP_S = 60.0  # wall seconds for the logger to come up, before anything else is started
#: What one agent process takes of the machine's memory, for `dream run` to refuse a fleet that cannot
#: fit: the PSS of `dream agent` (its own pages and its share of the shared ones), at its peak in a
#: 3-robot `dream run --seed 0`, sampled every 0.5 s with psutil's `memory_full_info`: 351 MiB each
#: (USS 285, RSS 519 MiB); 328-385 MiB in a 6-robot run (2 cores, 24 GB, Linux).
AGENT_BYTES = 350 * 2**20


@dataclass
class FleetConfig:
    robots: int = 3
    seed: int = 0
    clock: str = "lockstep"
    policy: str = DEFAULT_POLICY
    max_sim_time: float = 600.0
    out: Path = field(default_factory=default_path)
    run: str = field(default_factory=lambda: f"r{os.getpid()}x{time.time_ns() % 10**6}")
    endpoint: str = "tcp/127.0.0.1:7447"
    obstacles: int | None = None
    arena: float = 10.0
    battery_model: str = "dfn"
    soc: list[float] = field(default_factory=list)  # initial state of charge per robot (default full)
    allocator: str = "gnn"
    energy_model: str = "fitted"
    alloc_seed: int = 0
    docks: str = "start"
    mission: str = "goals"
    #: For fleets spread over network namespaces (fault scenarios): a command prefix per role (such as
    #: `ip netns exec NS`), the endpoint each role connects to instead of `endpoint`, and Zenoh flags
    #: given to every child (such as `--mode client`).
    role_prefix: dict[str, list[str]] = field(default_factory=dict)
    role_connect: dict[str, str] = field(default_factory=dict)
    zenoh_args: list[str] = field(default_factory=list)
    #: Flags for one role only (a secure run's credentials).
    role_args: dict[str, list[str]] = field(default_factory=dict)
    #: The `dream run` process's own session (default: a peer listening on `endpoint`).
    own_session: ZenohOptions | None = None

    def commands(self) -> dict[str, list[str]]:
        """Role name -> the command line of each process of the fleet."""
        dream = [sys.executable, "-m", "dream.cli"]
        common = ["--run", self.run, "--connect", self.endpoint, *self.zenoh_args]
        world = [
            "--robots",
            str(self.robots),
            "--seed",
            str(self.seed),
            "--clock",
            self.clock,
            "--arena",
            str(self.arena),
            "--docks",
            self.docks,
            "--mission",
            self.mission,
            "--expect-logger",
        ]
        if self.obstacles is not None:
            world += ["--obstacles", str(self.obstacles)]
        cmds = {
            "logger": dream + ["logger", "--out", str(self.out)] + common,
            "world": dream + ["world"] + world + common,
        }
        for k in range(self.robots):
            soc = self.soc[k] if self.soc else 1.0
            cmds[f"agent/{k}"] = (
                dream
                + [
                    "agent",
                    "--id",
                    str(k),
                    "--policy",
                    self.policy,
                    "--battery-model",
                    self.battery_model,
                    "--soc",
                    f"{soc:g}",
                    "--allocator",
                    self.allocator,
                    "--energy-model",
                    self.energy_model,
                    "--alloc-seed",
                    str(self.alloc_seed),
                    "--mission",
                    self.mission,
                    "--expect-logger",
                ]
                + common
            )
        for role, cmd in cmds.items():
            if role in self.role_connect:
                cmd[cmd.index("--connect") + 1] = self.role_connect[role]
            cmds[role] = self.role_prefix.get(role, []) + cmd + self.role_args.get(role, [])
        return cmds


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

    def map_score(self) -> dict[str, float | None]:
        """`coverage` and `map_iou` of the fleet's merged map against the world's layout."""
        with self._map_lock:
            if self.mission is None:
                return {"coverage": None, "map_iou": None}
            return score_map(self.map.logodds, self.mission, self.map.spec)

    def on_report(self, msg: ProcessReport) -> None:
        self.reports[f"{msg.role}/{msg.index}" if msg.role == "agent" else msg.role] = msg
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


class StartupError(RuntimeError):
    """The fleet could not start; what had started is stopped."""


class Fleet:
    """The child processes of one run."""

    def __init__(self, commands: dict[str, list[str]]) -> None:
        self.commands = commands
        self.procs: dict[str, subprocess.Popen] = {}
        self.started_at: dict[str, float] = {}

    def start(self, role: str) -> None:
        env = {**os.environ, "DREAM_PARENT_PID": str(os.getpid())}
        self.started_at[role] = time.monotonic()
        try:
            self.procs[role] = subprocess.Popen(
                self.commands[role], env=env, start_new_session=True, stdin=subprocess.DEVNULL
            )
        except OSError as err:  # out of processes or memory
            raise StartupError(f"cannot start {role}: {err}") from None

    def start_all(self, logger_up: threading.Event, stop: threading.Event) -> None:
        """The logger, then (once it is up) the world and the agents. Ends at once, stopping what it
        started, when a child exits (the fleet cannot fly without it, and spawning on would only load
        the machine: StartupError) or at Ctrl-C (`stop`: KeyboardInterrupt)."""
        try:
            self.start("logger")
            deadline = time.monotonic() + LOGGER_UP_S
            while not logger_up.wait(0.1):
                self._check(stop)
                if time.monotonic() > deadline:
                    raise StartupError(f"the logger did not come up within {LOGGER_UP_S:.0f} s")
            for role in self.commands:
                if role != "logger":
                    self._check(stop)
                    self.start(role)
        except BaseException:
            self.terminate()
            raise

    def _check(self, stop: threading.Event) -> None:
        """Whether the start-up may go on: no Ctrl-C, and no child gone."""
        if stop.is_set():
            raise KeyboardInterrupt
        for role, proc in self.procs.items():
            if proc.poll() is not None:
                raise StartupError(f"{role} exited with code {proc.returncode} while the fleet was starting")

    def terminate(self) -> None:
        """SIGTERM to every child, then wait: one still importing dies quietly (SIGINT would print a
        traceback), one running stops as at Ctrl-C."""
        for proc in self.procs.values():
            if proc.poll() is None:
                proc.terminate()
        self.wait(list(self.procs), GRACE_S)

    def rss_mb(self) -> dict[str, float]:
        """Resident memory of each live child, in MB."""
        out = {}
        for role, proc in self.procs.items():
            try:
                out[role] = psutil.Process(proc.pid).memory_info().rss / 1e6
            except psutil.Error:
                pass
        return out

    def agents_up(self, live: set[int]) -> bool:
        """Every agent process that is running has joined (one being restarted has not yet)."""
        return all(
            int(role.split("/")[1]) in live for role in self.procs if role.startswith("agent/") and self.alive(role)
        )

    def alive(self, role: str) -> bool:
        return role in self.procs and self.procs[role].poll() is None

    def interrupt(self, roles: list[str]) -> None:
        for role in roles:
            if self.alive(role):
                self.procs[role].send_signal(signal.SIGINT)

    def wait(self, roles: list[str], timeout: float) -> None:
        """Wait for `roles` to exit; SIGKILL whatever is left after `timeout`."""
        deadline = time.monotonic() + timeout
        for role in roles:
            proc = self.procs.get(role)
            if proc is None:
                continue
            try:
                proc.wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                log.warning("%s did not stop in time: killing it", role)
                proc.kill()
                proc.wait()


@dataclass
class Flight:
    """A mission under way, as a fault injector sees it (`fly(..., inject=...)`)."""

    cfg: FleetConfig
    monitor: Monitor
    fleet: Fleet
    session: zenoh.Session
    keys: Keys


def fly(cfg: FleetConfig, progress: bool = True, inject: Callable[[Flight], None] | None = None) -> dict:
    """Run one mission end to end and return its summary. `inject` is called every few tenths of a
    second while the mission runs (fault-injection scenarios act through it)."""
    keys = Keys(cfg.run)
    fleet = Fleet(cfg.commands())
    stop = stop_event(watch_parent=False)
    t0 = time.monotonic()
    with open_session(cfg.own_session or ZenohOptions(listen=[cfg.endpoint])) as session:
        bus = Bus(session, keys, "run")
        monitor = Monitor(bus, cfg.robots, cfg.arena, explore=cfg.mission == "explore")
        flight = Flight(cfg, monitor, fleet, session, keys)
        logger_up = threading.Event()
        bus.watch_alive("logger", lambda k, alive: logger_up.set() if alive else None)
        fleet.start_all(logger_up, stop)
        bar = tqdm(
            total=round(cfg.max_sim_time),
            unit="sim s",
            disable=not progress,
            file=sys.stderr,
            desc=f"{cfg.robots} robots",
        )
        stalled = False
        last_tick = (monitor.sim_time, time.monotonic())
        try:
            while (
                not stop.is_set()
                and not (monitor.complete and fleet.agents_up(monitor.live))
                and monitor.sim_time < cfg.max_sim_time
            ):
                if monitor.sim_time != last_tick[0]:
                    last_tick = (monitor.sim_time, time.monotonic())
                elif monitor.sim_time > 0 and time.monotonic() - last_tick[1] > STALL_S:
                    # A lockstep world waits for every live agent: one that hangs stops the clock.
                    log.error(
                        "no clock tick for %.0f s at %.1f s sim: ending the stalled mission", STALL_S, monitor.sim_time
                    )
                    stalled = True
                    break
                if not fleet.alive("world"):
                    # The mission cannot go on: a new world would start from a new layout, not from
                    # where the robots are. Give the agents time to notice (their watchdogs stop the
                    # robots and report it), then end the run in order.
                    log.error("the world process exited: ending the mission in %.0f s", WORLD_GONE_S)
                    stop.wait(WORLD_GONE_S)
                    break
                monitor.changed.wait(0.2)
                monitor.changed.clear()
                if inject is not None:
                    inject(flight)
                bar.n = min(round(monitor.sim_time), bar.total)
                bar.set_postfix(
                    goals=f"{monitor.goals_reached}/{monitor.goals or '-'}",
                    home=sum(t.phase == "home" for t in monitor.tasks.values()),
                )
        finally:
            bar.close()
            rss = fleet.rss_mb()
            movers = [r for r in fleet.commands if r != "logger"]
            fleet.interrupt(movers)
            deadline = time.monotonic() + GRACE_S
            while time.monotonic() < deadline and not all(r in monitor.reports for r in movers if r in fleet.procs):
                monitor.changed.wait(0.1)
                monitor.changed.clear()
            fleet.wait(movers, GRACE_S)
            expected = sum(r.published for r in monitor.reports.values())
            logger = wait_logged(session, keys, expected, GRACE_S)
            fleet.interrupt(["logger"])
            fleet.wait(["logger"], GRACE_S)
    wall = time.monotonic() - t0
    startup = [monitor.joined_at[k] - fleet.started_at[f"agent/{k}"] for k in monitor.joined_at]
    summary = summarize(cfg, monitor, wall, rss, startup, logger)
    summary["exit_codes"] = {role: proc.returncode for role, proc in fleet.procs.items()}
    summary["stalled"] = stalled
    summary["interrupted"] = stop.is_set()
    return summary


def wait_logged(session, keys: Keys, expected: int, timeout: float) -> dict:
    """Ask the logger until it has handled `expected` messages, written or dropped for lack of room
    on its disk (or time is up); its last answer (`logs.logger.Logger.stats`), {} if none came."""
    deadline = time.monotonic() + timeout
    stats: dict = {}
    while time.monotonic() < deadline:
        for reply in session.get(keys.ctl("logger"), timeout=1.0):
            if reply.ok is not None:
                stats = json.loads(reply.ok.payload.to_bytes())
        if stats.get("written", -1) + stats.get("dropped", 0) >= expected:
            break
        time.sleep(0.05)
    return stats


def summarize(
    cfg: FleetConfig, monitor: Monitor, wall: float, rss: dict[str, float], startup: list[float], logger: dict
) -> dict:
    """`logger`: what the logger last said it had written and dropped (`wait_logged`)."""
    world_report = monitor.reports.get("world")
    world = json.loads(world_report.extra) if world_report else {"per_robot": [], "sim_time_s": monitor.sim_time}
    by_id = {r["id"]: r for r in world["per_robot"]}
    # Goals, homes, collisions and strandings are the world's logged truth (`logs.truth`), never what
    # the agents say. Only a log cut short (its logger killed, or out of room on its disk: it dropped
    # messages) cannot show the rest of the run: there the agents' word is taken for what the log holds
    # no trace of (goals claimed after its end, and being home), and `truth.taken_from_claims` lists it.
    reader = TruthReader()
    log_info = read_stream(cfg.out, reader.on_message) if cfg.out.exists() else None
    truth = reader.verdict()
    cut = log_info is not None and (not log_info.complete or logger.get("dropped", 0) > 0)
    logged_claims = {k: {g for t in tasks for g in t.goals_reached} for k, tasks in reader.tasks.items()}
    later = {k: sorted(gs - logged_claims.get(k, set())) for k, gs in monitor.reached.items()} if cut else {}
    logged = log_info.wire_messages if log_info else 0  # raw channels: what was published
    channels = log_info.wire_channels if log_info else 0
    per_robot = []
    for k in range(cfg.robots):
        task = monitor.tasks.get(k)
        w = by_id.get(k, {})
        last, arrived = monitor.battery.get(k), monitor.arrived.get(k)
        seen = truth.robot(k)
        home = bool(task and task.phase == "home") if cut else seen.home
        goals = sorted({*seen.goals, *later.get(k, ())})
        per_robot.append(
            {
                "id": k,
                "goals_reached": len(goals),
                "goals": goals,
                "distance_m": w.get("distance_m", task.distance_m if task else 0.0),
                "collisions": seen.collisions,
                "home": home,
                "dock": seen.dock,
                "soc_start": cfg.soc[k] if cfg.soc else 1.0,
                "soc_end": round(last.soc, 4) if last else None,
                "energy_wh": round(last.energy_wh, 4) if last else 0.0,
                "stranded": not home,
                "why_stranded": None if home else seen.why,
                "unconfirmed_goals": seen.unconfirmed,  # claimed, and the truth says otherwise
                # what the journey to home cost, and what waiting at home cost after it
                "journey": arrived
                and {
                    "time_s": arrived.stamp,
                    "distance_m": round(arrived.distance_m, 3),
                    "turn_rad": round(arrived.turn_rad, 3),
                    "energy_wh": round(arrived.energy_wh, 5),
                },
                "idle": arrived
                and last
                and {
                    "time_s": round(last.stamp - arrived.stamp, 3),
                    "energy_wh": round(last.energy_wh - arrived.energy_wh, 5),
                },
            }
        )
    reached_by = truth.reached_by
    for k, goals in later.items():
        for g in set(goals) - set(truth.robot(k).goals):
            reached_by.setdefault(g, []).append(k)
    return {
        "run": cfg.run,
        "robots": cfg.robots,
        "seed": cfg.seed,
        "clock": cfg.clock,
        "policy": cfg.policy,
        "mission": cfg.mission,
        "goals_total": monitor.goals,  # none fixed when exploring
        "goals_reached": sum(r["goals_reached"] for r in per_robot),
        "goals_dropped": sum(len(g) for g in monitor.dropped.values()),
        **monitor.map_score(),
        "reached_by": {str(g): sorted(rs) for g, rs in sorted(reached_by.items())},
        "claimed_by": {str(g): rs for g, rs in sorted(monitor.reached_by.items())},  # what the agents said
        "robots_home": sum(r["home"] for r in per_robot),
        "collisions": sum(r["collisions"] for r in per_robot),
        "stranded": sum(r["stranded"] for r in per_robot),
        "energy_wh": round(sum(r["energy_wh"] for r in per_robot), 4),
        "sim_time_s": round(world.get("sim_time_s", monitor.sim_time), 3),
        "wall_time_s": round(wall, 3),
        "messages_published": sum(r.published for r in monitor.reports.values()),
        "messages_logged": logged,
        "mcap": str(cfg.out),
        "logger": logger,
        "truth": {
            **truth.coverage(),
            "log_cut": cut,
            "taken_from_claims": {
                "goals": {str(k): gs for k, gs in sorted(later.items()) if gs},
                "home": [r["id"] for r in per_robot if r["home"]] if cut else [],
            },
        },
        "channels": channels,
        "reports": sorted(monitor.reports),
        "world": {k: v for k, v in world.items() if k != "per_robot"},
        "allocation": allocation_summary(cfg, monitor),
        "agent_reports": {
            k: json.loads(r.extra) for k, r in sorted(monitor.reports.items()) if k.startswith("agent/") and r.extra
        },
        "processes": {
            "agent_rss_mb": percentiles([v for r, v in rss.items() if r.startswith("agent")]),
            "world_rss_mb": round(rss.get("world", 0.0), 1),
            "agent_startup_s": percentiles(startup),
        },
        "per_robot": per_robot,
    }


def allocation_summary(cfg: FleetConfig, monitor: Monitor) -> dict:
    """What the agents' rounds took, from their reports: how many, how long to agree, whether the
    agents ended with the same assignment."""
    rounds = {
        k: json.loads(r.extra).get("allocation", [])
        for k, r in monitor.reports.items()
        if k.startswith("agent/") and r.extra
    }
    first = [rs[0]["agreed_ms"] for rs in rounds.values() if rs]
    # The final round is the latest one agreed; the robots it left out (one that stopped for good,
    # say) keep an older plan, and rightly so: only its members must end with its assignment.
    final = max((rs[-1] for rs in rounds.values() if rs), key=lambda r: r["agreed_at"], default=None)
    last = {
        json.dumps(rounds[f"agent/{k}"][-1]["assignment"], sort_keys=True) if rounds.get(f"agent/{k}") else None
        for k in (final["members"] if final else [])
    }
    same = len(last) <= 1 and None not in last
    totals = [
        json.loads(r.extra).get("rounds_total", 0)
        for k, r in monitor.reports.items()
        if k.startswith("agent/") and r.extra
    ]
    return {
        "method": cfg.allocator,
        "rounds": max(totals, default=0),
        "first_agreed_ms": percentiles(first),
        "all_agreed_ms": percentiles([r["agreed_ms"] for rs in rounds.values() for r in rs]),  # as reported
        "same_final_assignment": same,
        # the plan the mission started with: the earliest round of the whole team (a member left
        # out of a round under load would make a partial plan look cheap)
        "first_assignment": min(
            (r for rs in rounds.values() for r in rs if len(r["members"]) == cfg.robots),
            key=lambda r: r["agreed_at"],
            default={},
        ).get("assignment"),
        "final_assignment": final["assignment"] if final and same else None,
    }


def print_summary(summary: dict) -> None:
    goals = (
        f"{summary['goals_reached']}/{summary['goals_total']} goals"
        if summary["goals_total"] is not None
        else f"explored {summary['goals_reached']} frontier goals ({summary['goals_dropped']} given up)"
    )
    print(
        f"\nmission {summary['mission']}{' interrupted' if summary['interrupted'] else ''}: {goals}, "
        f"{summary['robots_home']}/{summary['robots']} home, {summary['collisions']} collisions, "
        f"{summary['sim_time_s']:.1f} s sim in {summary['wall_time_s']:.1f} s wall"
    )
    if summary["coverage"] is not None:
        print(f"shared map: coverage {summary['coverage']:.3f}, map IoU {summary['map_iou']:.3f}")
    print(
        f"{'robot':>5} {'goals':>5} {'distance m':>10} {'collisions':>10} {'home':>5} {'SoC start':>9} "
        f"{'SoC end':>7} {'energy Wh':>9} {'stranded':>8}"
    )
    for r in summary["per_robot"]:
        soc_end = f"{r['soc_end']:.3f}" if r["soc_end"] is not None else "-"
        print(
            f"{r['id']:>5} {r['goals_reached']:>5} {r['distance_m']:>10.2f} {r['collisions']:>10} "
            f"{'yes' if r['home'] else 'no':>5} {r['soc_start']:>9.3f} {soc_end:>7} {r['energy_wh']:>9.3f} "
            f"{'YES' if r['stranded'] else 'no':>8}"
        )
    print(f"energy drawn: {summary['energy_wh']:.3f} Wh in all, {summary['stranded']} robots stranded")
    print(
        f"messages: {summary['messages_published']} published, {summary['messages_logged']} logged "
        f"in {summary['channels']} channels -> {summary['mcap']}"
    )
    if summary["logger"].get("disk_full"):
        print(
            f"logger: its disk was full: {summary['logger']['written']} messages written, "
            f"{summary['logger']['dropped']} dropped for lack of room (the log is cut short)"
        )


def parse_soc(text: str | None, robots: int, seed: int) -> list[float]:
    """`--soc`: nothing (all full), one value, one value per robot, or `random` by seed."""
    if text is None:
        return []
    if text == "random":
        rng = np.random.default_rng([seed, 0x50C])  # its own stream: the layout's draws stay as they are
        return [round(float(s), 3) for s in rng.uniform(0.3, 1.0, robots)]
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        raise SystemExit(f"--soc: expected numbers separated by commas or 'random', got {text!r}") from None
    if len(values) == 1:
        values *= robots
    if len(values) != robots or not all(0.0 <= v <= 1.0 for v in values):
        raise SystemExit(f"--soc: give one value or {robots} values, each in 0..1; got {text!r}")
    return values


def layout_room(cfg: FleetConfig, limit: int) -> int:
    """How many robots, up to `limit`, the world's layout holds: `generate` as the world runs it.

    A layout that fails is the slow one (every try of its last point), so this tries `limit`, then
    doubles up from 1 and halves the gap: few failures however large `limit` is.
    """
    level = replace(FLEET, obstacles=FLEET.obstacles if cfg.obstacles is None else cfg.obstacles)

    def fits(robots: int) -> bool:
        try:
            generate(robots, cfg.seed, level, arena=cfg.arena, docks=cfg.docks)
        except LayoutError:
            return False
        return True

    if fits(limit):
        return limit
    fit, over = 0, 1
    while over < limit and fits(over):
        fit, over = over, 2 * over
    over = min(over, limit)
    while over - fit > 1:
        mid = (fit + over) // 2
        fit, over = (mid, over) if fits(mid) else (fit, mid)
    return fit


def no_room(cfg: FleetConfig, force: bool) -> str | None:
    """Why the arena or the memory cannot hold the fleet, saying how many robots fit; None if they
    fit. `force`: whatever the memory."""
    available = psutil.virtual_memory().available
    by_memory = available // AGENT_BYTES
    limit = cfg.robots if force else min(cfg.robots, by_memory)
    fit = layout_room(cfg, limit)
    if fit == cfg.robots:
        return None
    why = []
    if fit < limit:
        why.append(f"the layout of a {cfg.arena:g} m arena (seed {cfg.seed}) holds {fit}")
    if limit < cfg.robots:
        why.append(
            f"memory holds {by_memory} ({available / 2**30:.1f} GiB available, {AGENT_BYTES / 2**20:.0f} MiB "
            "an agent; --force to try anyway)"
        )
    return f"only {fit} of {cfg.robots} robots fit: " + "; ".join(why)


def unwritable(path: Path) -> str | None:
    """Why `path` cannot be written, found by making it as its writer will (its folders first); None
    if it can. A file made here is removed again."""
    made = not path.exists()
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with path.open("ab"):
            pass
    except OSError as err:
        return f"cannot write {path}: {err}"
    if made:
        path.unlink()
    return None


def bounded(kind: Callable[[str], float], low: float, strict: bool) -> Callable[[str], float]:
    """An argparse type: a finite number of `kind` over `low` (`strict`) or at least `low`."""

    def parse(text: str) -> float:
        value = kind(text)
        if not math.isfinite(value) or value < low or strict and value == low:
            raise argparse.ArgumentTypeError(f"expected a number {'>' if strict else '>='} {low:g}, got {text}")
        return value

    parse.__name__ = kind.__name__  # argparse names it in "invalid int value"
    return parse


def build_parser(parser: argparse.ArgumentParser) -> None:
    count, positive = bounded(int, 0, strict=False), bounded(float, 0, strict=True)
    parser.add_argument(
        "--robots", type=bounded(int, 1, strict=False), default=3, help="number of robots (one agent process each)"
    )
    parser.add_argument(
        "--force", action="store_true", help="start the fleet even if its agents do not fit in the available memory"
    )
    parser.add_argument("--seed", type=count, default=0, help="layout seed: obstacles, starts, goals")
    parser.add_argument(
        "--obstacles", type=count, default=None, help="number of obstacles (default: the fleet arena's)"
    )
    parser.add_argument("--arena", type=positive, default=10.0, help="side of the square arena (m)")
    parser.add_argument("--out", type=Path, default=None, help="MCAP file (default logs/<time>.mcap)")
    parser.add_argument("--summary", type=Path, default=None, help="write the summary as JSON here")
    parser.add_argument(
        "--max-sim-time", type=positive, default=600.0, help="end the mission after this much sim time (s)"
    )
    parser.add_argument(
        "--clock",
        choices=("lockstep", "realtime"),
        default="lockstep",
        help="lockstep: as fast as the agents answer, reproducible; realtime: 10 Hz wall clock",
    )
    parser.add_argument("--policy", choices=POLICIES, default=DEFAULT_POLICY, help="navigation policy of every agent")
    parser.add_argument(
        "--battery-model", choices=sorted(BATTERY_MODELS), default="dfn", help="PyBaMM model of every agent's battery"
    )
    parser.add_argument(
        "--soc",
        default=None,
        metavar="S1,S2,...|random",
        help="initial state of charge: one value for all, one per robot, or 'random' "
        "(uniform in 0.3..1, by seed); default full",
    )
    add_allocation_arguments(parser)
    parser.add_argument(
        "--docks", choices=DOCKS, default="start", help="home docks at the robots' starts, or placed apart by seed"
    )
    parser.add_argument(
        "--mission",
        choices=MISSIONS,
        default="goals",
        help="goals: reach the layout's goals; explore: map the arena, goals from the shared "
        "map's frontiers, until none is left or the batteries call the robots home",
    )
    parser.add_argument(
        "--listen",
        default=None,
        metavar="ENDPOINT",
        help="Zenoh endpoint of this process that the children connect to (default: a free loopback port)",
    )
    parser.add_argument(
        "--print-commands", action="store_true", help="print the commands that start the same fleet by hand, and exit"
    )
    parser.add_argument(
        "--secure",
        action="store_true",
        help="every process a client of a Zenoh router with a password for each and "
        "access control: only robot k speaks for robot k (docs/security.md)",
    )
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def main(args: argparse.Namespace) -> int:
    cfg = FleetConfig(
        robots=args.robots,
        seed=args.seed,
        clock=args.clock,
        policy=args.policy,
        max_sim_time=args.max_sim_time,
        out=args.out or default_path(),
        obstacles=args.obstacles,
        arena=args.arena,
        battery_model=args.battery_model,
        soc=parse_soc(args.soc, args.robots, args.seed),
        allocator=args.allocator,
        energy_model=args.energy_model,
        alloc_seed=args.alloc_seed,
        docks=args.docks,
        mission=args.mission,
    )
    if args.print_commands:
        # By hand the world is the meeting point: it listens, every other process connects to it.
        cfg.endpoint = args.listen or "tcp/127.0.0.1:7447"
        cmds = cfg.commands()
        cmds["world"] = [c for c in cmds["world"] if c != "--connect" and c != cfg.endpoint] + [
            "--listen",
            cfg.endpoint,
        ]
        print("# start each in its own terminal (or machine), the world first:")
        for role in ["world", "logger"] + [r for r in cmds if r.startswith("agent")]:
            print(shlex.join(["dream"] + cmds[role][3:]))
        return 0
    # Refused before anything starts: what would fail only once the world, the logger or N agents run.
    problem = no_room(cfg, args.force) or unwritable(cfg.out) or (unwritable(args.summary) if args.summary else None)
    if problem:
        print(f"dream run: {problem}", file=sys.stderr)
        return 2
    cfg.endpoint = args.listen or f"tcp/127.0.0.1:{free_port()}"
    try:
        if args.secure:
            with SecureRouter(cfg.run, cfg.robots) as router:
                router.configure(cfg)
                summary = fly(cfg, progress=not args.quiet)
        else:
            summary = fly(cfg, progress=not args.quiet)
    except StartupError as err:
        print(f"dream run: {err}", file=sys.stderr)
        return 1
    if args.summary:  # first: printing can fail (a closed pipe)
        args.summary.write_text(json.dumps(summary, indent=2))
    print_summary(summary)
    goals_done = summary["goals_total"] is None or summary["goals_reached"] == summary["goals_total"]
    ok = goals_done and summary["robots_home"] == summary["robots"] and not summary["interrupted"]
    return 0 if ok else 1
