"""`dream run`: start the logger, the world and N agents as separate processes, fly, stop, summarise."""

from __future__ import annotations

import argparse
import json
import math
import shlex
import sys
from collections.abc import Callable
from pathlib import Path

from agents.agent import DEFAULT_POLICY, MISSIONS, POLICIES
from agents.allocation import add_arguments as add_allocation_arguments
from agents.battery import MODELS as BATTERY_MODELS
from base.runtime import free_port
from dream.config import FleetConfig, no_room, parse_soc, unwritable
from dream.fleet import fly
from dream.secure import SecureRouter
from dream.summary import print_summary
from dream.supervisor import StartupError
from logs.logger import default_path
from world.scenario import DOCKS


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
