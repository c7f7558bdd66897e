"""One mission end to end: start the fleet, watch it fly, stop it in order, summarise.

Every child connects to this process's Zenoh endpoint; gossip then links the peers directly, so
the fleet keeps talking if this process dies.
"""

from __future__ import annotations

import json
import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import zenoh

from base.runtime import stop_on_signals
from dream.config import FleetConfig
from dream.monitor import Monitor, Progress
from dream.summary import RunSummary, summarize
from dream.supervisor import GRACE_S, Fleet
from protocol.bus import Bus
from protocol.keys import Keys
from protocol.session import ZenohOptions, open_session

log = logging.getLogger(__name__)

WORLD_GONE_S = 2.0


STALL_S = 60.0  # wall seconds without a clock tick, once it has ticked: the mission is stuck, end it


@dataclass
class Flight:
    """A mission under way, as a fault injector sees it (`fly(..., inject=...)`)."""

    cfg: FleetConfig
    monitor: Monitor
    fleet: Fleet
    session: zenoh.Session
    keys: Keys


def fly(cfg: FleetConfig, progress: bool = True, inject: Callable[[Flight], None] | None = None) -> RunSummary:
    """Run one mission end to end and return its summary. `inject` is called every few tenths of a
    second while the mission runs (fault-injection scenarios act through it)."""
    keys = Keys(cfg.run)
    stop = stop_on_signals(watch_parent=False)
    t0 = time.monotonic()
    with open_session(cfg.own_session or ZenohOptions(listen=[cfg.endpoint])) as session:
        bus = Bus(session, keys, "run")
        monitor = Monitor(bus, cfg.robots, cfg.world.arena, explore=cfg.world.mission == "explore")
        shown = Progress(monitor, cfg.max_sim_time, enabled=progress)
        fleet = Fleet(cfg.commands(), relay=shown.write if progress else None, spawn=cfg.spawn)
        flight = Flight(cfg, monitor, fleet, session, keys)
        logger_up, logger_live = threading.Event(), threading.Event()

        def on_logger(k: int, alive: bool) -> None:
            if alive:
                logger_up.set()
                logger_live.set()
            else:
                logger_live.clear()

        bus.watch_alive("logger", on_logger)
        try:
            fleet.start_all(logger_up, stop)
        except BaseException:
            shown.close(None)  # the start-up failed: it says why
            raise
        ended: str | None = None  # why the mission ended: a key of `ENDED`
        last_tick = (monitor.sim_time, time.monotonic())
        try:
            while ended is None:
                if stop.is_set():
                    ended = "interrupted"
                elif monitor.complete and fleet.agents_up(monitor.live):
                    ended = "complete"
                elif monitor.sim_time >= cfg.max_sim_time:
                    ended = "time limit"
                elif monitor.sim_time != last_tick[0]:
                    last_tick = (monitor.sim_time, time.monotonic())
                elif monitor.sim_time > 0 and time.monotonic() - last_tick[1] > STALL_S:
                    # A lockstep world waits for every live agent: one that hangs stops the clock.
                    log.error(
                        "no clock tick for %.0f s at %.1f s sim: ending the stalled mission", STALL_S, monitor.sim_time
                    )
                    ended = "stalled"
                if ended is not None:
                    break
                if not fleet.alive("world"):
                    # The mission cannot go on: a new world would start from a new layout, not from
                    # where the robots are. Give the agents time to notice (their watchdogs stop the
                    # robots and report it), then end the run in order.
                    log.error("the world process exited: ending the mission in %.0f s", WORLD_GONE_S)
                    stop.wait(WORLD_GONE_S)
                    ended = "world exited"
                    break
                monitor.changed.wait(0.2)
                monitor.changed.clear()
                if inject is not None:
                    inject(flight)
                shown.update()
        finally:
            shown.close(ended)  # None: an error, which says why
            memory = fleet.memory()
            if fleet.alive("logger") and not logger_live.is_set():
                # Running but not heard (stopped past its liveliness lease, cut off): the last truth and
                # every report must reach it, so the fleet is stopped only once it is back, or time is up.
                log.warning("the logger is not live: waiting up to %.0f s for it before stopping", GRACE_S)
                logger_live.wait(GRACE_S)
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
            fleet.join_relays()
    wall = time.monotonic() - t0
    startup = [monitor.joined_at[k] - fleet.started_at[f"agent/{k}"] for k in monitor.joined_at]
    all_joined = len(monitor.joined_at) == cfg.robots
    fleet_up = max(monitor.joined_at.values()) - t0 if all_joined else None
    summary = summarize(cfg, monitor, wall, memory, startup, fleet_up, logger)
    summary.exit_codes = {role: proc.returncode for role, proc in fleet.procs.items()}
    summary.stalled = ended == "stalled"
    summary.interrupted = stop.is_set()
    summary.ended = ended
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
