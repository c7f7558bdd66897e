"""What a `dream run` fleet is: its configuration, the command line of each of its processes, and
the checks that refuse a fleet that cannot work here (no room in the arena or in memory, an
unwritable file) before anything starts."""

from __future__ import annotations

import os
import sys
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import psutil

from agents.agent import DEFAULT_POLICY
from logs.logger import default_path
from protocol.session import ZenohOptions
from world.scenario import FLEET, LayoutError, generate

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
