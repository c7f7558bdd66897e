"""A Gymnasium env for one robot navigating to a goal, over the fleet's own world core.

The paper trains one robot and deploys its policy on many, so training sees the very lidar,
collision test and kinematics of `world.core.World` that the world process runs.

Reward (the paper's): +200 on reaching the goal, -100 on a collision, otherwise v - |omega|.
Collision is the world core's contact test by default: it is what the fleet counts as a collision.
`collision="lidar"` also ends the episode when the closest lidar return is under
`collision_distance` (the paper's definition, a safety margin in front of the robot; the lidar
sees only the front half, so contact still counts as a collision behind it).

`shaping=k` adds k * (progress toward the goal in metres) each tick: the potential-based shaping
of Ng, Harada and Russell (1999) with Phi = -k * distance, taken undiscounted. Undiscounted, its
sum over an episode is k * (start distance - end distance), so the robot hears at once which way
the goal is. (The exactly invariant discounted form, gamma * Phi(s') - Phi(s), pays k(1 - gamma)d
per tick for standing still far away, and in trial runs here the policy learned to stand still.)
Off (k = 0) by default: the reward is then exactly the paper's.

`world_model="realistic"` runs the realistic world core (`world.sensors`): the policy then sees a
noisy lidar, velocities that ramp at the acceleration limits, and the wheels' measured velocities.
The goal vector and the reward keep the true pose (localization is not the policy's problem).

Step limit: 250 ticks, raised for far goals to twice the straight-line driving time so that an
8 m goal (16 s at full speed) leaves as much slack for detours as a 4 m one (the dense level: eight
times, `world.scenario.DENSE`).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np

from agents.observation import SECTORS, Observation, goal_polar
from agents.rtd3.networks import to_command
from base.platform import DT, V_MAX
from protocol.messages import MissionSpec
from world.core import World
from world.scenario import CLUTTER, CURRICULUM, DENSE, Level, generate
from world.sensors import realism_for

GOAL_REWARD = 200.0
COLLISION_REWARD = -100.0
MAX_STEPS = 250
#: Layout seeds: training draws below VALIDATION_SEED_BASE, training's own progress checks use
#: [VALIDATION_SEED_BASE, EVAL_SEED_BASE), `dream eval policy` from EVAL_SEED_BASE up; never shared.
VALIDATION_SEED_BASE = 2**30
EVAL_SEED_BASE = 2**31


def resolve_level(level: int | str | Level) -> Level:
    """A curriculum index, "top", "clutter", "dense", or a `Level` itself."""
    if isinstance(level, Level):
        return level
    if level == "top":
        return CURRICULUM[-1]
    if level == "clutter":
        return CLUTTER
    if level == "dense":
        return DENSE
    return CURRICULUM[int(level)]


def step_reward(v: float, omega: float) -> float:
    """The paper's per-tick reward: go fast, do not turn."""
    return v - abs(omega)


def observation_space() -> gym.spaces.Box:
    """Bounds of `Observation.vector()`: ranges and goal distance in [0, 1], v in [0, 1], angles in [-1, 1]."""
    low = np.zeros(SECTORS + 4, dtype=np.float32)
    low[SECTORS + 1] = low[SECTORS + 3] = -1.0
    return gym.spaces.Box(low, np.ones(SECTORS + 4, dtype=np.float32), dtype=np.float32)


def action_space() -> gym.spaces.Box:
    return gym.spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)


def step_limit(distance: float, base: int = MAX_STEPS, factor: float = 2.0) -> int:
    """`base` ticks, or `factor` (the level's `time_factor`) times the straight-line driving time to
    the goal if that is longer."""
    return max(base, math.ceil(factor * distance / (V_MAX * DT)))


class WorldCache:
    """Holds one `World` and rebuilds it only when the obstacles change (≈17 ms a build);
    a fixed layout is then a teleport, not a new PyBullet scene. A realistic world is seeded by the
    layout seed, and rebuilt for a new one, so that an episode's noise depends on its layout alone."""

    def __init__(self, world_model: str = "ideal") -> None:
        self.world_model = world_model
        self.world: World | None = None

    def get(self, spec: MissionSpec) -> World:
        w, realism = self.world, realism_for(self.world_model, spec.seed)
        if (
            w is not None
            and w.spec.obstacles == spec.obstacles
            and len(w.robots) == len(spec.starts)
            and w.realism == realism
        ):
            for k, pose in enumerate(spec.starts):
                w.place_robot(k, pose)
            w.spec = spec
            w.tick = 0
            return w
        self.close()
        self.world = World(spec, realism=realism)
        return self.world

    def close(self) -> None:
        if self.world is not None:
            self.world.close()
            self.world = None


class NavEnv(gym.Env):
    """One robot, one goal, a random arena of the chosen curriculum level per episode.

    `reset(options={"layout_seed": s})` fixes the arena (validation and evaluation do this with
    their own seed ranges); otherwise the layout seed is drawn from the env's RNG, below them.
    `options={"level": L}` or `set_level(L)` changes the curriculum level.

    `peers` other robots share the arena, each with its own goal, driven by `peer_policy` (a batch
    of observation vectors -> a batch of actions; training passes the learner's own actor). To the
    learning robot they are moving obstacles, as its team mates are in a fleet. A peer that reaches
    its goal or collides stands still for the rest of the episode.

    `world_model`: "ideal" (training's world) or "realistic" (see the module's docstring).
    """

    metadata = {"render_modes": []}

    def __init__(
        self,
        level: int | str | Level = 0,
        *,
        collision: str = "contact",
        collision_distance: float = 0.35,
        max_steps: int = MAX_STEPS,
        scale_steps: bool = True,
        arena: float = 10.0,
        shaping: float = 0.0,
        peers: int = 0,
        peer_policy: Callable[[np.ndarray], np.ndarray] | None = None,
        world_model: str = "ideal",
    ) -> None:
        if collision not in ("contact", "lidar"):
            raise ValueError(f"collision must be 'contact' or 'lidar', not {collision!r}")
        if peers and peer_policy is None:
            raise ValueError("peers need a peer_policy")
        self.level = resolve_level(level)
        self.collision = collision
        self.collision_distance = collision_distance
        self.max_steps = max_steps
        self.scale_steps = scale_steps
        self.arena = arena
        self.shaping = shaping
        self.peers, self.peer_policy = peers, peer_policy
        self._moving: list[int] = []  # the peers still driving
        self.observation_space = observation_space()
        self.action_space = action_space()
        self._cache = WorldCache(world_model)
        self.mission: MissionSpec | None = None
        self.steps = 0
        self.limit = max_steps
        self.start_distance = 0.0
        self._goal_distance = 0.0
        self._ranges = np.zeros((1, 0))

    def set_level(self, level: int | str | Level) -> None:
        self.level = resolve_level(level)

    @property
    def world(self) -> World:
        assert self._cache.world is not None, "call reset() first"
        return self._cache.world

    @property
    def _spec(self) -> MissionSpec:
        assert self.mission is not None, "call reset() first"
        return self.mission

    def raw_observation(self, k: int = 0) -> Observation:
        """Robot k's observation in SI units (what a non-learned controller such as the reactive one
        takes); robot 0 is the one that learns. The goal from the true pose, the velocities measured."""
        r, o = self.world.robots[k], self.world.odometry(k)
        g = self._spec.goals[k]
        d, a = goal_polar(r.x, r.y, r.yaw, g.x, g.y)
        return Observation.from_raw(self._ranges[k], d, a, o.v, o.omega)

    def _at_goal(self, k: int) -> bool:
        r, g = self.world.robots[k], self._spec.goals[k]
        return math.hypot(g.x - r.x, g.y - r.y) <= self._spec.goal_radius

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        options = options or {}
        if "level" in options:
            self.set_level(options["level"])
        layout_seed = options.get("layout_seed")
        if layout_seed is None:
            layout_seed = int(self.np_random.integers(0, VALIDATION_SEED_BASE))
        spec = generate(1 + self.peers, int(layout_seed), self.level, arena=self.arena)
        self.mission = spec
        world = self._cache.get(spec)
        self.steps = 0
        s, g = spec.starts[0], spec.goals[0]
        self.start_distance = math.hypot(g.x - s.x, g.y - s.y)
        scaled = step_limit(self.start_distance, self.max_steps, self.level.time_factor)
        self.limit = scaled if self.scale_steps else self.max_steps
        self._moving = list(range(1, 1 + self.peers))
        self._ranges = world.scans()
        self._goal_distance = self.start_distance
        return self.raw_observation().vector(), {"layout_seed": int(layout_seed), "level": self.level}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        return self.drive(to_command(action))

    def drive(self, command: tuple[float, float]) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """`step` with the learning robot's command in SI units (v, omega): the learner's actions are
        forward only, the agents' stack is not (the shield backs out of a pocket), and an evaluation
        drives as the agents do."""
        commands = {0: command}
        if self._moving:
            assert self.peer_policy is not None  # `__init__` requires one for peers
            peer_obs = np.stack([self.raw_observation(k).vector() for k in self._moving])
            commands.update(zip(self._moving, map(to_command, self.peer_policy(peer_obs))))
        hits = set(self.world.step(commands))
        hit = 0 in hits
        self.steps += 1
        self._ranges = self.world.scans()
        self._moving = [k for k in self._moving if k not in hits and not self._at_goal(k)]
        obs = self.raw_observation()
        if self.collision == "lidar" and float(self._ranges[0].min()) < self.collision_distance:
            hit = True
        if obs.goal_distance <= self._spec.goal_radius:
            reward, outcome = GOAL_REWARD, "goal"
        elif hit:
            reward, outcome = COLLISION_REWARD, "collision"
        else:
            r = self.world.robots[0]
            reward, outcome = step_reward(r.v, r.omega), None
        terminated = outcome is not None
        paper_reward = reward
        reward += self.shaping * (self._goal_distance - obs.goal_distance)
        self._goal_distance = obs.goal_distance
        truncated = not terminated and self.steps >= self.limit
        if truncated:
            outcome = "timeout"
        info = {
            "outcome": outcome,
            "paper_reward": paper_reward,
            "path_length": self.world.robots[0].distance,
            "start_distance": self.start_distance,
        }
        return obs.vector(), float(reward), terminated, truncated, info

    def close(self) -> None:
        self._cache.close()
