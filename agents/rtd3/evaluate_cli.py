"""`dream eval policy`'s options, apart from the evaluation (`agents.rtd3.evaluate`, which loads torch
and PyBullet): `--help` and a bad value answer without loading either."""

from __future__ import annotations

import argparse
from pathlib import Path

from world.sensors import WORLD_MODELS


def build_parser(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--weights", type=Path, default=None, help="actor file (default: the shipped RTD3 weights)")
    parser.add_argument(
        "--episodes",
        type=int,
        default=200,
        help="arenas, one episode each (with --robots N, N robot-episodes per arena)",
    )
    parser.add_argument("--seed", type=int, default=0, help="picks the set of unseen arenas")
    parser.add_argument(
        "--split",
        choices=("eval", "validation"),
        default="eval",
        help="eval: arenas training never saw; validation: training's progress-check arenas "
        "(to choose a checkpoint without touching the eval arenas)",
    )
    parser.add_argument(
        "--level",
        default=None,
        help="a curriculum level index, or top, clutter or dense as in --setting (default: --setting)",
    )
    parser.add_argument(
        "--setting",
        choices=("top", "clutter", "dense"),
        default="top",
        help="top: the curriculum's last level; clutter: 30 obstacles; dense: a field of thin cylinders "
        "wall to wall between start and goal, with dead ends and pockets (world.scenario.DENSE)",
    )
    parser.add_argument(
        "--obstacles",
        type=int,
        default=None,
        help="override the number of obstacles (not the dense level's: its field sets its own)",
    )
    parser.add_argument(
        "--policy",
        choices=("rtd3", "reactive"),
        default="rtd3",
        help="rtd3: the actor of --weights; reactive: the reactive baseline (agents.reactive)",
    )
    parser.add_argument(
        "--shield",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="rtd3: pass the actor's commands through the safety shield (agents.shield), as "
        "the agents do; --no-shield evaluates the bare actor",
    )
    parser.add_argument(
        "--turn-first",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="rtd3: turn on the spot to a goal more than 1 rad off the heading before the "
        "actor drives (agents.turn_first), as the agents do",
    )
    parser.add_argument(
        "--passage",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="rtd3 with the shield and the route: in a gap (obstacles near at both sides of the way), the "
        "passage planner drives (agents.passage), as the agents do",
    )
    parser.add_argument(
        "--planner",
        choices=("route", "none"),
        default="route",
        help="route: the robot maps its own scans and drives for the waypoints of a route on that map "
        "(agents.planner), as the agents do; none: straight for the goal",
    )
    parser.add_argument(
        "--beside",
        action="store_true",
        help="also evaluate, on the same arenas in the same run, the policy with --planner none and the "
        "reactive controller, and print the three side by side",
    )
    parser.add_argument(
        "--robots",
        type=int,
        default=1,
        help="robots per arena; more than 1 runs the policy on each in the ParallelEnv, "
        "where the others are moving obstacles (rates are per robot-episode)",
    )
    parser.add_argument(
        "--collision",
        choices=("contact", "lidar"),
        default="contact",
        help="what ends an episode as a collision (see agents.rtd3.env)",
    )
    parser.add_argument(
        "--world",
        choices=WORLD_MODELS,
        default="realistic",
        help="realistic: a noisy lidar, acceleration limits, measured velocities (as `dream run`); "
        "ideal: the exact world that training sees",
    )
    parser.add_argument("--json", type=Path, default=None, help="also write the results here")


def main(args: argparse.Namespace) -> int:
    """Evaluate; torch and PyBullet load only here, once the options are known to be good."""
    from agents.rtd3 import evaluate

    return evaluate.main(args)
