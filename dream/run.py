"""`dream run`: start the logger, the world and N agents as separate processes, fly, stop, summarise."""

from __future__ import annotations

import argparse
import json
import shlex
import sys
from pathlib import Path

from agents.agent import AgentConfig
from base.options import bounded
from base.runtime import free_port
from dream.config import FLEET_OPTIONS, FleetConfig, no_room, parse_soc, unwritable
from dream.fleet import fly
from dream.secure import SecureRouter
from dream.summary import print_summary
from dream.supervisor import SPAWN, StartupError
from logs.logger import LoggerConfig, default_path
from world.config import WorldConfig


def build_parser(parser: argparse.ArgumentParser) -> None:
    WorldConfig.add_arguments(parser, only=FLEET_OPTIONS["world"])
    AgentConfig.add_arguments(parser, only=FLEET_OPTIONS["agent"])
    LoggerConfig.add_arguments(parser, only=FLEET_OPTIONS["logger"])
    parser.add_argument(
        "--soc",
        default=None,
        metavar="S1,S2,...|random",
        help="initial state of charge: one value for all, one per robot, or 'random' "
        "(uniform in 0.3..1, by seed); default full",
    )
    parser.add_argument(
        "--max-sim-time",
        type=bounded(float, 0, strict=True),
        default=600.0,
        help="end the mission after this much sim time (s)",
    )
    parser.add_argument(
        "--force", action="store_true", help="start the fleet even if its agents do not fit in the available memory"
    )
    parser.add_argument("--summary", type=Path, default=None, help="write the summary as JSON here")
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
    parser.add_argument(
        "--spawn",
        choices=SPAWN,
        default="fork",
        help="start the processes forked from one warm parent that has imported torch, PyG and PyBaMM "
        "once, or each as a fresh interpreter",
    )


def main(args: argparse.Namespace) -> int:
    cfg = FleetConfig.of(
        **{name: getattr(args, name) for names in FLEET_OPTIONS.values() for name in names},
        max_sim_time=args.max_sim_time,
        soc_per_robot=parse_soc(args.soc, args.robots, args.seed),
        spawn=args.spawn,
    )
    cfg.logger.out = args.out or default_path()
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
        args.summary.write_text(json.dumps(summary.to_dict(), indent=2))
    print_summary(summary)
    goals_done = summary.goals_total is None or summary.goals_reached == summary.goals_total
    ok = goals_done and summary.robots_home == summary.robots and not summary.interrupted
    return 0 if ok else 1
