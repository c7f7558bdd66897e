"""What a `dream run` fleet is: its configuration, the command line of each of its processes, and
the checks that refuse a fleet that cannot work here (no room in the arena or in memory, an
unwritable file) before anything starts."""

from __future__ import annotations

import os
import sys
import time
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import numpy as np
import psutil

from agents.agent import AgentConfig
from logs.logger import LoggerConfig, default_path
from protocol.session import ZenohOptions
from world.config import WorldConfig
from world.scenario import FLEET, LayoutError, generate

#: What one agent process takes of the machine's memory, for `dream run` to refuse a fleet that cannot
#: fit: the PSS of `dream agent` (its own pages and its share of the shared ones), at its peak in a
#: 3-robot `dream run --seed 0`, sampled every 0.5 s with psutil's `memory_full_info`. Started as a fresh
#: interpreter (`--spawn exec`): 351 MiB each (USS 285, RSS 519 MiB); 328-385 MiB in a 6-robot run.
#: Forked from the fork server (`--spawn fork`): 108-124 MiB each, the server 319-357 MiB once (goals
#: and a 60 s exploration; 2 cores, 24 GB, Linux). Rounded up.
AGENT_BYTES = {"exec": 350 * 2**20, "fork": 150 * 2**20}
FORK_SERVER_BYTES = {"exec": 0, "fork": 400 * 2**20}
#: The options of the fleet's processes that `dream run` takes (`--mission` sets the world's and the agents').
FLEET_OPTIONS = {
    "world": (
        "robots",
        "seed",
        "obstacles",
        "arena",
        "docks",
        "mission",
        "clock",
        "world_model",
        "radio_range",
        "radio_mesh",
    ),
    "agent": (
        "policy",
        "battery_model",
        "battery_interval",
        "allocator",
        "energy_model",
        "alloc_seed",
        "localization",
        "planner",
    ),
    "logger": ("out", "foxglove"),
}


@dataclass
class FleetConfig:
    """A fleet: its world's, every agent's and its logger's options, and how `dream run` starts them.
    `FleetConfig.of(robots=3, allocator="fixed")` sets options by name wherever they are defined."""

    world: WorldConfig = field(default_factory=lambda: WorldConfig(expect_logger=True))
    #: Every agent's options; `dream run` sets each one's `id`, and its `soc` from `soc_per_robot`.
    agent: AgentConfig = field(default_factory=lambda: AgentConfig(expect_logger=True))
    logger: LoggerConfig = field(default_factory=lambda: LoggerConfig(out=default_path()))
    soc_per_robot: list[float] = field(default_factory=list)  # initial state of charge (default: the agent's)
    max_sim_time: float = 600.0
    run: str = field(default_factory=lambda: f"r{os.getpid()}x{time.time_ns() % 10**6}")
    endpoint: str = "tcp/127.0.0.1:7447"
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
    #: How the processes start: forked from a warm fork server, or each a fresh interpreter (`dream.zygote`).
    spawn: str = "fork"

    @classmethod
    def of(cls, **options: Any) -> FleetConfig:
        """A fleet with `options` set by name: each where it is defined (the fleet's own, the world's,
        every agent's, the logger's); a name that several define (`mission`) is set in all of them."""
        cfg = cls()
        for name, value in options.items():
            parts = [p for p in (cfg, cfg.world, cfg.agent, cfg.logger) if name in {f.name for f in fields(p)}]
            if not parts:
                raise TypeError(f"no fleet option {name!r}")
            for part in parts:
                setattr(part, name, value)
        return cfg

    @property
    def robots(self) -> int:
        return self.world.robots

    @property
    def out(self) -> Path:
        """The MCAP file the logger writes: always named, for a fleet (it is set to `logger.out`)."""
        assert self.logger.out is not None, "a fleet's logger writes to a named file"
        return self.logger.out

    @property
    def localization(self) -> str:
        """The agents' localization: as asked in the realistic world; the odometry in the ideal one,
        where it is the truth and there is nothing to correct."""
        return self.agent.localization if self.world.world_model == "realistic" else "odometry"

    def commands(self) -> dict[str, list[str]]:
        """Role name -> the command line of each process of the fleet."""
        dream = [sys.executable, "-m", "dream.cli"]
        common = ["--connect", self.endpoint, *self.zenoh_args]
        cmds = {
            "logger": dream + ["logger", *replace(self.logger, run=self.run).argv()] + common,
            "world": dream + ["world", *replace(self.world, run=self.run).argv()] + common,
        }
        for k in range(self.robots):
            soc = self.soc_per_robot[k] if self.soc_per_robot else self.agent.soc
            agent = replace(self.agent, run=self.run, id=k, soc=soc, localization=self.localization)
            cmds[f"agent/{k}"] = dream + ["agent", *agent.argv()] + common
        for role, cmd in cmds.items():
            if role in self.role_connect:
                cmd[cmd.index("--connect") + 1] = self.role_connect[role]
            cmds[role] = self.role_prefix.get(role, []) + cmd + self.role_args.get(role, [])
        return cmds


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
    level = replace(FLEET, obstacles=cfg.world.obstacles)

    def fits(robots: int) -> bool:
        try:
            generate(robots, cfg.world.seed, level, arena=cfg.world.arena, docks=cfg.world.docks)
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
    agent = AGENT_BYTES[cfg.spawn]
    by_memory = max(0, available - FORK_SERVER_BYTES[cfg.spawn]) // agent
    limit = cfg.robots if force else min(cfg.robots, by_memory)
    fit = layout_room(cfg, limit)
    if fit == cfg.robots:
        return None
    why = []
    if fit < limit:
        why.append(f"the layout of a {cfg.world.arena:g} m arena (seed {cfg.world.seed}) holds {fit}")
    if limit < cfg.robots:
        why.append(
            f"memory holds {by_memory} ({available / 2**30:.1f} GiB available, {agent / 2**20:.0f} MiB "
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
