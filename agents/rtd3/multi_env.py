"""A PettingZoo ParallelEnv: N robots in one arena of the world core, each with its own goal.

Each robot sees the others only through its lidar: to a policy trained alone they are moving
obstacles. Observations, actions, rewards and episode ends are those of `NavEnv`, per robot. A
robot that is done (goal or collision) leaves `agents` and stands still where it is, an obstacle
to the rest; the episode ends when every robot is done or at the step limit of the farthest goal.
"""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import numpy as np
from pettingzoo import ParallelEnv

from agents.observation import Observation, goal_polar
from agents.rtd3.env import (
    COLLISION_REWARD,
    GOAL_REWARD,
    MAX_STEPS,
    VALIDATION_SEED_BASE,
    WorldCache,
    action_space,
    observation_space,
    resolve_level,
    step_limit,
    step_reward,
)
from agents.rtd3.networks import to_command
from protocol.messages import MissionSpec
from world.core import World
from world.scenario import Level, generate

# one object each for every robot: PettingZoo expects the same space back on every call
OBSERVATION_SPACE, ACTION_SPACE = observation_space(), action_space()


class MultiNavEnv(ParallelEnv):
    """`robots` robots named "robot_0" ... on one layout per episode of the chosen level.

    `reset(options={"layout_seed": s})` fixes the layout, and `world_model` picks the world core's
    model, as in `NavEnv`.
    """

    metadata = {"name": "dream_multi_nav_v0", "render_modes": []}

    def __init__(
        self,
        robots: int = 4,
        level: int | str | Level = "top",
        *,
        max_steps: int = MAX_STEPS,
        scale_steps: bool = True,
        arena: float = 10.0,
        world_model: str = "ideal",
    ) -> None:
        self.n = robots
        self.level = resolve_level(level)
        self.max_steps = max_steps
        self.scale_steps = scale_steps
        self.arena = arena
        self.possible_agents = [f"robot_{k}" for k in range(robots)]
        self.agents: list[str] = []
        self._cache = WorldCache(world_model)
        self.mission: MissionSpec | None = None
        self.steps = 0
        self.limit = max_steps
        self._rng = np.random.default_rng()
        self._ranges = np.zeros((robots, 0))
        self.outcomes: dict[str, str] = {}

    def observation_space(self, agent: str) -> gym.spaces.Box:
        return OBSERVATION_SPACE

    def action_space(self, agent: str) -> gym.spaces.Box:
        return ACTION_SPACE

    @property
    def world(self) -> World:
        assert self._cache.world is not None, "call reset() first"
        return self._cache.world

    @property
    def _spec(self) -> MissionSpec:
        assert self.mission is not None, "call reset() first"
        return self.mission

    def raw_observation(self, k: int) -> Observation:
        r, o, g = self.world.robots[k], self.world.odometry(k), self._spec.goals[k]
        d, a = goal_polar(r.x, r.y, r.yaw, g.x, g.y)
        return Observation.from_raw(self._ranges[k], d, a, o.v, o.omega)

    def path_ratio(self, k: int) -> float:
        """Robot `k`'s path length so far over its start-goal distance."""
        s, g = self._spec.starts[k], self._spec.goals[k]
        return self.world.robots[k].distance / max(math.hypot(g.x - s.x, g.y - s.y), 1e-9)

    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, dict]]:
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        options = options or {}
        layout_seed = options.get("layout_seed")
        if layout_seed is None:
            layout_seed = int(self._rng.integers(0, VALIDATION_SEED_BASE))
        self.mission = generate(self.n, int(layout_seed), self.level, arena=self.arena)
        self._cache.get(self.mission)
        self.agents = list(self.possible_agents)
        self.outcomes = {}
        self.steps = 0
        far = max(math.hypot(g.x - s.x, g.y - s.y) for s, g in zip(self.mission.starts, self.mission.goals))
        self.limit = step_limit(far, self.max_steps, self.level.time_factor) if self.scale_steps else self.max_steps
        self._ranges = self.world.scans()
        obs = {a: self.raw_observation(k).vector() for k, a in enumerate(self.possible_agents)}
        return obs, {a: {"layout_seed": int(layout_seed)} for a in self.agents}

    def step(self, actions: dict[str, np.ndarray]) -> tuple[dict, dict, dict, dict, dict]:
        return self.drive({a: to_command(action) for a, action in actions.items()})

    def drive(self, commands: dict[str, tuple[float, float]]) -> tuple[dict, dict, dict, dict, dict]:
        """`step` with the robots' commands in SI units (v, omega), reverse included (`NavEnv.drive`)."""
        index = {a: self.possible_agents.index(a) for a in self.agents}
        hit = set(self.world.step({index[a]: commands[a] for a in self.agents if a in commands}))
        self.steps += 1
        self._ranges = self.world.scans()
        obs, rewards, terms, truncs, infos = {}, {}, {}, {}, {}
        timeout = self.steps >= self.limit
        outcome: str | None
        for a, k in index.items():
            o = self.raw_observation(k)
            if o.goal_distance <= self._spec.goal_radius:
                reward, outcome = GOAL_REWARD, "goal"
            elif k in hit:
                reward, outcome = COLLISION_REWARD, "collision"
            else:
                r = self.world.robots[k]
                reward, outcome = step_reward(r.v, r.omega), "timeout" if timeout else None
            obs[a], rewards[a] = o.vector(), float(reward)
            terms[a], truncs[a] = outcome in ("goal", "collision"), outcome == "timeout"
            infos[a] = {"outcome": outcome}
            if outcome is not None:
                self.outcomes[a] = outcome
        self.agents = [a for a in self.agents if not (terms[a] or truncs[a])]
        return obs, rewards, terms, truncs, infos

    def close(self) -> None:
        self._cache.close()
