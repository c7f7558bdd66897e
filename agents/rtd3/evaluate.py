"""`dream eval policy`: a navigation policy on arenas that training never saw.

Layout seeds start at `EVAL_SEED_BASE` (training draws its layouts below `VALIDATION_SEED_BASE`),
so `--seed S` picks a set of unseen arenas; the RTD3 and the reactive policy meet the very same
arenas for the same seed. `mean_path_ratio` (path length over the start-goal distance) is over the
successful episodes only: a path that ends at an obstacle says nothing about efficiency.
`--world realistic` (the default, as `dream run`'s) evaluates in the realistic world core, with a
noisy lidar and acceleration limits; `ideal` in the world that training sees.
"""

from __future__ import annotations

import argparse
import functools
import json
from collections.abc import Callable
from dataclasses import replace
from typing import cast

import numpy as np
import torch

from agents.controller import load_actor
from agents.observation import Observation
from agents.policy_api import observation_policy
from agents.rtd3.env import EVAL_SEED_BASE, VALIDATION_SEED_BASE, NavEnv, resolve_level
from agents.rtd3.evaluate_cli import build_parser as build_parser  # re-exported: the options live in a light module
from agents.rtd3.multi_env import MultiNavEnv
from agents.rtd3.networks import Actor, parameter_counts
from base.platform import LIDAR_ERROR, OMEGA_MAX, V_MAX, Ramp

#: obs vector -> action in [-1, 1]^2; a fresh one per robot and episode (controllers may keep state).
Controller = Callable[[np.ndarray], np.ndarray]
#: Makes a controller, given a function that returns the robot's current SI observation.
Factory = Callable[[Callable[[], Observation]], Controller]


def actor_controller(
    actor: torch.nn.Module, shield: bool = False, turn_first: bool = False, realistic: bool = False
) -> Factory:
    """A deterministic controller from an actor network (in eval mode: no dropout); with `turn_first`
    and `shield`, it turns to a target well off its heading first and its commands pass the safety
    shield, as in the agents (`realistic`: allowing for the realistic world's acceleration limits and
    lidar error)."""

    def make(raw: Callable[[], Observation]) -> Controller:
        command = (
            observation_policy(actor, shield, turn_first, Ramp(), LIDAR_ERROR)
            if realistic
            else observation_policy(actor, shield, turn_first)
        )
        return lambda obs: from_command(*command(raw()))

    return make


def reactive_controller() -> Factory:
    """The reactive baseline of `agents.reactive`, fed the SI observation of the same robot."""
    try:
        from agents.reactive import ReactivePolicy
    except ImportError as e:
        raise RuntimeError("--policy reactive needs agents/reactive.py with class ReactivePolicy") from e

    def make(raw: Callable[[], Observation]) -> Controller:
        policy = ReactivePolicy()

        def control(obs: np.ndarray) -> np.ndarray:
            return from_command(*policy(raw()))

        return control

    return make


def from_command(v: float, omega: float) -> np.ndarray:
    """(v, omega) in SI units -> the env's action in [-1, 1]^2 (the inverse of `to_command`)."""
    return np.array([2.0 * v / V_MAX - 1.0, omega / OMEGA_MAX], dtype=np.float32)


def run_episode(env: NavEnv, control: Controller, layout_seed: int) -> dict:
    """One episode on one layout; returns its outcome, steps and path ratio."""
    obs, _ = env.reset(options={"layout_seed": layout_seed})
    while True:
        obs, _, terminated, truncated, info = env.step(control(obs))
        if terminated or truncated:
            break
    return {
        "layout_seed": layout_seed,
        "outcome": info["outcome"],
        "steps": env.steps,
        "path_ratio": info["path_length"] / max(info["start_distance"], 1e-9),
    }


def run_multi_episode(env: MultiNavEnv, make: Factory, layout_seed: int) -> list[dict]:
    """One episode of all robots on one layout; one result per robot."""
    obs, _ = env.reset(options={"layout_seed": layout_seed})
    controls = {a: make(functools.partial(env.raw_observation, k)) for k, a in enumerate(env.possible_agents)}
    steps: dict[str, int] = {}
    while env.agents:
        obs, _, terms, truncs, _ = env.step({a: controls[a](obs[a]) for a in env.agents})
        steps.update({a: env.steps for a in terms if terms[a] or truncs[a]})
    return [
        {"layout_seed": layout_seed, "outcome": env.outcomes[a], "steps": steps[a], "path_ratio": env.path_ratio(k)}
        for k, a in enumerate(env.possible_agents)
    ]


def evaluate(env: NavEnv | MultiNavEnv, make: Factory, seeds: list[int]) -> dict:
    """Rates over the episodes on `seeds` (over robot-episodes in a multi-robot env)."""
    if isinstance(env, MultiNavEnv):
        runs = [r for s in seeds for r in run_multi_episode(env, make, s)]
    else:
        # pettingzoo ships no types: with `ParallelEnv` as Any, mypy cannot rule MultiNavEnv out here
        nav = cast(NavEnv, env)
        runs = [run_episode(nav, make(nav.raw_observation), s) for s in seeds]
    n = len(runs)
    rate = {k: sum(r["outcome"] == k for r in runs) / n for k in ("goal", "collision", "timeout")}
    ratios = [r["path_ratio"] for r in runs if r["outcome"] == "goal"]
    return {
        "episodes": n,
        "success_rate": rate["goal"],
        "collision_rate": rate["collision"],
        "timeout_rate": rate["timeout"],
        "mean_steps": float(np.mean([r["steps"] for r in runs])),
        "mean_path_ratio": float(np.mean(ratios)) if ratios else float("nan"),
    }


def eval_seeds(seed: int, episodes: int, split: str = "eval") -> list[int]:
    """The layout seeds of `dream eval policy --seed seed`: disjoint from training's and per seed.
    `validation`: the layouts training checks its progress on (seed 0 starts with the very ones), for
    choosing between checkpoints without looking at the evaluation arenas."""
    base = EVAL_SEED_BASE if split == "eval" else VALIDATION_SEED_BASE
    return [base + seed * 1_000_000 + i for i in range(episodes)]


def main(args: argparse.Namespace) -> int:
    torch.set_num_threads(1)
    level = resolve_level(args.level if args.level is not None else args.setting)
    if args.obstacles is not None:
        level = replace(level, obstacles=args.obstacles)
    if args.episodes < 1 or args.seed < 0 or args.robots < 1:
        raise SystemExit("--episodes and --robots must be >= 1 and --seed >= 0")
    if args.policy == "rtd3":
        actor = load_actor(args.weights)
        make = actor_controller(actor, args.shield, args.turn_first, args.world == "realistic")
        counts = parameter_counts("rtd3" if isinstance(actor, Actor) else "td3")
    else:
        make = reactive_controller()
        counts = {"actor_params": 0, "critic_params": 0}
    env = (
        NavEnv(level, collision=args.collision, world_model=args.world)
        if args.robots == 1
        else MultiNavEnv(args.robots, level, world_model=args.world)
    )
    try:
        rates = evaluate(env, make, eval_seeds(args.seed, args.episodes, args.split))
        result = {
            "policy": args.policy,
            "shield": args.policy == "rtd3" and args.shield,
            "turn_first": args.policy == "rtd3" and args.turn_first,
            "seed": args.seed,
            "split": args.split,
            "world": args.world,
            "robots": args.robots,
            "arenas": args.episodes,
            "level": vars(level),
            **rates,
            **counts,
        }
    finally:
        env.close()
    for key in (
        "episodes",
        "success_rate",
        "collision_rate",
        "timeout_rate",
        "mean_steps",
        "mean_path_ratio",
        "actor_params",
        "critic_params",
    ):
        print(f"{key:16s} {result[key]:.4g}" if isinstance(result[key], float) else f"{key:16s} {result[key]}")
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(result, indent=2) + "\n")
    return 0
