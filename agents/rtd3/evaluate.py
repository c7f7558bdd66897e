"""`dream eval policy`: a navigation policy on arenas that training never saw.

Layout seeds start at `EVAL_SEED_BASE` (training draws its layouts below `VALIDATION_SEED_BASE`),
so `--seed S` picks a set of unseen arenas; the RTD3 and the reactive policy meet the very same
arenas for the same seed. `mean_path_ratio` (path length over the start-goal distance) is over the
successful episodes only: a path that ends at an obstacle says nothing about efficiency.
`--world realistic` (the default, as `dream run`'s) evaluates in the realistic world core, with a
noisy lidar and acceleration limits; `ideal` in the world that training sees.

`mean_score` is the BARN challenge's metric (Xiao et al. 2022), over all (robot-)episodes, so that
speed and success are weighed in one number, as the navigation benchmarks report them: an episode
scores success × t_opt / clip(t, 2·t_opt, 8·t_opt), with t its time (steps × the tick) and t_opt the
shortest collision-free path's length on the true grid over the top speed (`optimal_time`). A robot
at top speed on the optimal path scores 0.5 (the clip allows for turning and slowing down); one that
takes eight times as long or longer, 1/8; a failure, 0. t_opt ignores the other robots, which move.
"""

from __future__ import annotations

import argparse
import functools
import json
import math
import sys
from collections.abc import Callable
from dataclasses import replace
from typing import cast

import numpy as np
import torch
from tqdm import tqdm

from agents.controller import load_actor
from agents.observation import Observation
from agents.policy_api import observation_policy
from agents.rtd3.env import EVAL_SEED_BASE, VALIDATION_SEED_BASE, NavEnv, resolve_level
from agents.rtd3.evaluate_cli import build_parser as build_parser  # re-exported: the options live in a light module
from agents.rtd3.multi_env import MultiNavEnv
from agents.rtd3.networks import Actor, parameter_counts
from agents.rtd3.routed import Routed
from base.platform import LIDAR_ERROR, ROBOT_WIDTH, V_MAX, Ramp
from mapping.grid import GridSpec
from mapping.paths import clearance, shortest_path, taut_length
from mapping.truth import truth
from protocol.messages import MissionSpec

#: obs vector -> the command (v, omega) in SI units, reverse included (the env's `drive`); a fresh one
#: per robot and episode (controllers may keep state).
Controller = Callable[[np.ndarray], tuple[float, float]]
#: Makes a controller, given a function that returns the robot's current SI observation.
Factory = Callable[[Callable[[], Observation]], Controller]


def actor_controller(
    actor: torch.nn.Module,
    shield: bool = False,
    turn_first: bool = False,
    realistic: bool = False,
    passage: bool = False,
) -> Factory:
    """A deterministic controller from an actor network (in eval mode: no dropout); with `turn_first`
    and `shield`, it turns to a target well off its heading first and its commands pass the safety
    shield, as in the agents (`realistic`: allowing for the realistic world's acceleration limits and
    lidar error)."""

    def make(raw: Callable[[], Observation]) -> Controller:
        command = (
            observation_policy(actor, shield, turn_first, Ramp(), LIDAR_ERROR, passage=passage)
            if realistic
            else observation_policy(actor, shield, turn_first, passage=passage)
        )
        return lambda obs: command(raw())

    return make


def reactive_controller() -> Factory:
    """The reactive baseline of `agents.reactive`, fed the SI observation of the same robot."""
    try:
        from agents.reactive import ReactivePolicy
    except ImportError as e:
        raise RuntimeError("--policy reactive needs agents/reactive.py with class ReactivePolicy") from e

    def make(raw: Callable[[], Observation]) -> Controller:
        policy = ReactivePolicy()

        def control(obs: np.ndarray) -> tuple[float, float]:
            return policy(raw())

        return control

    return make


@functools.lru_cache(maxsize=4)
def _room(spec: MissionSpec) -> tuple[GridSpec, np.ndarray, np.ndarray]:
    """The layout's grid, its true free cells and their clearance (m): once per layout, for all its robots."""
    grid = GridSpec.for_arena(spec.arena)
    free, occupied = truth(spec, grid)
    return grid, free, clearance(occupied, grid.resolution)


@functools.lru_cache(maxsize=4096)
def optimal_time(spec: MissionSpec, robot: int) -> tuple[float, bool]:
    """Seconds that robot `robot` needs at `V_MAX` along the shortest path from its start to its goal
    on the true grid with its centre kept `ROBOT_WIDTH`/2 from every occupied cell (pulled taut, see
    `taut_length`), and whether that path exists. If it does not (a start or goal nearer an obstacle
    than that: the grid's rounding, a tight layout), the inflation one cell less; failing that, the
    straight line. Neither is longer than any path the robot can drive, so a fallback never flatters
    a score. Cached: training validates on the same layouts again and again."""
    grid, free, clear = _room(spec)
    start, goal = spec.starts[robot], spec.goals[robot]
    rows, cols = grid.cell_of(np.array([start.x, goal.x]), np.array([start.y, goal.y]))
    ends = (int(rows[0]), int(cols[0])), (int(rows[1]), int(cols[1]))
    for radius in (ROBOT_WIDTH / 2, ROBOT_WIDTH / 2 - grid.resolution):
        room = free & (clear >= radius)
        cells = shortest_path(room, *ends)
        if cells is not None:
            return taut_length(cells, room, grid.resolution) / V_MAX, radius == ROBOT_WIDTH / 2
    return math.hypot(goal.x - start.x, goal.y - start.y) / V_MAX, False


def barn_score(spec: MissionSpec, robot: int, outcome: str, steps: int) -> dict:
    """An episode's BARN score (see the module's docstring), its `t_opt_s`, and `no_path` if
    `optimal_time` had to fall back."""
    t_opt, found = optimal_time(spec, robot)
    t = steps * spec.dt
    return {
        "t_opt_s": t_opt,
        "score": (outcome == "goal") * t_opt / float(np.clip(t, 2 * t_opt, 8 * t_opt)),
        "no_path": not found,
    }


def observe(env: NavEnv | MultiNavEnv, k: int, planner: bool) -> Callable[[], Observation]:
    """Robot k's observation of the episode just reset: of its goal, or (`planner`) of its route's next
    waypoint on the map it makes of its scans (`agents.rtd3.routed`)."""
    raw = functools.partial(env.raw_observation, k)
    if not planner:
        return raw
    robot = env.world.robots[k]
    assert env.mission is not None  # reset() made it
    return Routed(raw, lambda: (robot.x, robot.y, robot.yaw), env.mission.arena)


def run_episode(env: NavEnv, make: Factory, layout_seed: int, planner: bool = False) -> dict:
    """One episode on one layout; returns its outcome, steps, path ratio and score."""
    obs, _ = env.reset(options={"layout_seed": layout_seed})
    control = make(observe(env, 0, planner))
    while True:
        obs, _, terminated, truncated, info = env.drive(control(obs))
        if terminated or truncated:
            break
    assert env.mission is not None  # reset() made it
    return {
        "layout_seed": layout_seed,
        "outcome": info["outcome"],
        "steps": env.steps,
        "path_ratio": info["path_length"] / max(info["start_distance"], 1e-9),
        **barn_score(env.mission, 0, info["outcome"], env.steps),
    }


def run_multi_episode(env: MultiNavEnv, make: Factory, layout_seed: int, planner: bool = False) -> list[dict]:
    """One episode of all robots on one layout; one result per robot."""
    obs, _ = env.reset(options={"layout_seed": layout_seed})
    controls = {a: make(observe(env, k, planner)) for k, a in enumerate(env.possible_agents)}
    steps: dict[str, int] = {}
    while env.agents:
        obs, _, terms, truncs, _ = env.drive({a: controls[a](obs[a]) for a in env.agents})
        steps.update({a: env.steps for a in terms if terms[a] or truncs[a]})
    spec = env.mission
    assert spec is not None  # reset() made it
    return [
        {
            "layout_seed": layout_seed,
            "outcome": env.outcomes[a],
            "steps": steps[a],
            "path_ratio": env.path_ratio(k),
            **barn_score(spec, k, env.outcomes[a], steps[a]),
        }
        for k, a in enumerate(env.possible_agents)
    ]


def evaluate(
    env: NavEnv | MultiNavEnv, make: Factory, seeds: list[int], planner: bool = False, progress: str | None = None
) -> dict:
    """Rates, means and the BARN score over the episodes on `seeds` (over robot-episodes in a
    multi-robot env); `no_path`: the episodes whose `optimal_time` fell back. With `planner` every
    robot drives for its route's waypoints (`observe`). `progress`: a bar on stderr, so named."""
    shown = tqdm(seeds, desc=progress, disable=progress is None, file=sys.stderr, unit="arena", leave=False)
    if isinstance(env, MultiNavEnv):
        runs = [r for s in shown for r in run_multi_episode(env, make, s, planner)]
    else:
        # pettingzoo ships no types: with `ParallelEnv` as Any, mypy cannot rule MultiNavEnv out here
        nav = cast(NavEnv, env)
        runs = [run_episode(nav, make, s, planner) for s in shown]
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
        "mean_score": float(np.mean([r["score"] for r in runs])),
        "no_path": sum(r["no_path"] for r in runs),
    }


def eval_seeds(seed: int, episodes: int, split: str = "eval") -> list[int]:
    """The layout seeds of `dream eval policy --seed seed`: disjoint from training's and per seed.
    `validation`: the layouts training checks its progress on (seed 0 starts with the very ones), for
    choosing between checkpoints without looking at the evaluation arenas."""
    base = EVAL_SEED_BASE if split == "eval" else VALIDATION_SEED_BASE
    return [base + seed * 1_000_000 + i for i in range(episodes)]


#: What `dream eval policy` prints of each evaluation, in this order.
SHOWN = (
    "episodes",
    "success_rate",
    "collision_rate",
    "timeout_rate",
    "mean_steps",
    "mean_path_ratio",
    "mean_score",
    "no_path",
    "actor_params",
    "critic_params",
)


def main(args: argparse.Namespace) -> int:
    torch.set_num_threads(1)
    level = resolve_level(args.level if args.level is not None else args.setting)
    if args.obstacles is not None:
        level = replace(level, obstacles=args.obstacles)
    if args.episodes < 1 or args.seed < 0 or args.robots < 1:
        raise SystemExit("--episodes and --robots must be >= 1 and --seed >= 0")
    runs = [(args.policy, args.planner == "route")]
    if args.beside:
        runs += [r for r in (("rtd3", False), ("reactive", False)) if r != runs[0]]
    env = (
        NavEnv(level, collision=args.collision, world_model=args.world)
        if args.robots == 1
        else MultiNavEnv(args.robots, level, world_model=args.world)
    )
    seeds = eval_seeds(args.seed, args.episodes, args.split)
    results = []
    try:
        for policy, planner in runs:
            if policy == "rtd3":
                actor = load_actor(args.weights)
                passage = args.passage and planner  # it needs the route's waypoints (agents.passage)
                make = actor_controller(actor, args.shield, args.turn_first, args.world == "realistic", passage)
                counts = parameter_counts("rtd3" if isinstance(actor, Actor) else "td3")
            else:
                make = reactive_controller()
                counts = {"actor_params": 0, "critic_params": 0}
            name = f"{policy}{' + route' if planner else ''}"
            rates = evaluate(env, make, seeds, planner, progress=name if sys.stderr.isatty() else None)
            results.append(
                {
                    "name": name,
                    "policy": policy,
                    "planner": "route" if planner else "none",
                    "shield": policy == "rtd3" and args.shield,
                    "turn_first": policy == "rtd3" and args.turn_first,
                    "passage": policy == "rtd3" and args.shield and args.passage and planner,
                    "seed": args.seed,
                    "split": args.split,
                    "world": args.world,
                    "robots": args.robots,
                    "arenas": args.episodes,
                    "level": vars(level),
                    **rates,
                    **counts,
                }
            )
    finally:
        env.close()
    wide = len(results) > 1  # side by side, a column each
    if wide:
        print(f"{'':16s}" + "".join(f"{r['name']:>18s}" for r in results))
    for key in SHOWN:
        cells = [f"{r[key]:.4g}" if isinstance(r[key], float) else str(r[key]) for r in results]
        print(f"{key:16s}" + ("".join(f"{c:>18s}" for c in cells) if wide else f" {cells[0]}"))
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        out = {**results[0], "beside": results[1:]} if args.beside else results[0]
        args.json.write_text(json.dumps(out, indent=2) + "\n")
    return 0
