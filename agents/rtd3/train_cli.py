"""`dream train policy`'s options, apart from the training (`agents.rtd3.train`, which loads torch and
PyBullet): `--help` and a bad value answer without loading either."""

from __future__ import annotations

import argparse
from pathlib import Path

from world.sensors import WORLD_MODELS


def build_parser(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--steps", type=int, default=150_000, help="environment steps in total (a resumed run continues up to this)"
    )
    parser.add_argument(
        "--seed",
        type=int,
        default=0,
        help="seeds the networks' initialisation, the exploration noise, replay sampling and the training layouts",
    )
    parser.add_argument("--out", type=Path, default=Path("runs/policy"), help="output directory")
    parser.add_argument(
        "--buffer",
        choices=("categorized", "balanced", "uniform"),
        default="uniform",
        help="replay: the paper's proportional split, an equal share per category, or uniform "
        "(the default: measured best, docs/policy.md 'Ablation')",
    )
    parser.add_argument("--arch", choices=("rtd3", "td3"), default="rtd3", help="td3: the plain 800/600 baseline")
    parser.add_argument(
        "--no-curriculum", dest="curriculum", action="store_false", help="train at the top level from the start"
    )
    parser.add_argument(
        "--dense",
        action="store_true",
        help="add the dense level (world.scenario.DENSE: thin cylinders, dead ends, pockets) as the "
        "curriculum's last rung; validation stays at the default top level",
    )
    parser.add_argument("--resume", action="store_true", help="continue from OUT/last.pt")
    parser.add_argument("--batch-size", type=int, default=256, help="transitions per gradient update")
    parser.add_argument("--buffer-size", type=int, default=300_000, help="replay buffer capacity, in transitions")
    parser.add_argument("--learning-starts", type=int, default=2_000, help="steps before the first update")
    parser.add_argument(
        "--warmup",
        choices=("random", "reactive"),
        default="random",
        help="who acts in the first --warmup-steps: uniform random actions, or the reactive "
        "controller with exploration noise (its episodes seed the replay buffer)",
    )
    parser.add_argument("--warmup-steps", type=int, default=None, help="default: --learning-starts")
    parser.add_argument("--utd", type=float, default=1.0, help="gradient updates per environment step")
    parser.add_argument("--expl-noise", type=float, default=0.3, help="action noise std at the start")
    parser.add_argument("--expl-noise-end", type=float, default=0.05, help="... decayed linearly to this")
    parser.add_argument("--gamma", type=float, default=0.99, help="discount factor of future rewards")
    parser.add_argument("--tau", type=float, default=0.005, help="Polyak factor of the target networks")
    parser.add_argument("--window", type=int, default=50, help="episodes in the success window")
    parser.add_argument("--promote", type=float, default=0.85, help="window success rate that promotes")
    parser.add_argument("--eval-every", type=int, default=5_000, help="steps between validations")
    parser.add_argument("--eval-episodes", type=int, default=30, help="validation episodes (top level)")
    parser.add_argument(
        "--collision",
        choices=("contact", "lidar"),
        default="contact",
        help="what ends an episode as a collision, in training and validation (see agents.rtd3.env)",
    )
    parser.add_argument(
        "--shaping",
        type=float,
        default=0.0,
        help="reward per metre of progress toward the goal (0: the paper's reward alone)",
    )
    parser.add_argument(
        "--peers",
        type=int,
        default=0,
        help="other robots in each training arena, driven by the learner's own actor: moving "
        "obstacles, as team mates are in a fleet (validation stays one robot alone)",
    )
    parser.add_argument(
        "--world",
        choices=WORLD_MODELS,
        default="ideal",
        help="the world core trained (and validated) in: ideal (exact, as the shipped weights were trained), "
        "or realistic (a noisy lidar, acceleration limits, measured velocities)",
    )
    parser.add_argument("--threads", type=int, default=1, help="torch threads")


def main(args: argparse.Namespace) -> int:
    """Train; torch and PyBullet load only here, once the options are known to be good."""
    from agents.rtd3 import train

    return train.main(args)
