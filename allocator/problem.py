"""The allocation problem: robots, goals and docks; plans; what a plan costs and whom it strands.

Each robot gets at most one goal and exactly one dock, no goal or dock taken twice. With at least as
many goals as robots every robot gets a goal; with fewer, every goal is taken and the robots left
over drive straight to a dock. A robot's journey is start -> goal -> dock as turn-then-drive legs
(`allocator.energy.legs`), priced by an `EnergyModel`; all of them are computed at once here as a
cost tensor, which is what every allocator works from.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from allocator.budget import SAFETY_MARGIN_WH, budget_wh, wh_per_unit
from allocator.energy import EnergyModel
from base.platform import WALL_MARGIN

ARENA = 10.0
#: Random states of charge are drawn from this range: from just above what the smallest journeys
#: need (so that some robots are at risk) to full.
SOC_RANGE = (0.12, 1.0)
DOCK_MODES = ("apart", "start")


@dataclass(frozen=True, eq=False)
class Instance:
    """One allocation problem. `robots` rows are (x, y, yaw, soc); `goals` and `docks` rows (x, y)."""

    robots: np.ndarray
    goals: np.ndarray
    docks: np.ndarray
    arena: float = ARENA
    margin_wh: float = SAFETY_MARGIN_WH

    def __post_init__(self) -> None:
        if self.robots.ndim != 2 or self.robots.shape[1] != 4 or len(self.robots) == 0:
            raise ValueError("robots must be a non-empty (N, 4) array of x, y, yaw, soc")
        if self.goals.ndim != 2 or self.goals.shape[1] != 2 or self.docks.ndim != 2 or self.docks.shape[1] != 2:
            raise ValueError("goals and docks must be (M, 2) and (D, 2) arrays")
        if len(self.docks) < len(self.robots):
            raise ValueError(f"{len(self.robots)} robots need at least as many docks, got {len(self.docks)}")

    @property
    def n_robots(self) -> int:
        return len(self.robots)

    @property
    def n_goals(self) -> int:
        return len(self.goals)

    @property
    def n_docks(self) -> int:
        return len(self.docks)

    def budgets_wh(self) -> np.ndarray:
        """What each robot may spend (Wh): its usable energy minus the margin."""
        return np.array([budget_wh(float(s), self.margin_wh) for s in self.robots[:, 3]])


def random_instance(
    rng: np.random.Generator | int,
    robots: int,
    goals: int | None = None,
    docks: str = "apart",
    soc_range: tuple[float, float] = SOC_RANGE,
    arena: float = ARENA,
) -> Instance:
    """Uniform poses, goals and states of charge; docks `"start"` (at the robots' start positions,
    the fleet's default) or `"apart"` (one per robot, placed at random)."""
    if docks not in DOCK_MODES:
        raise ValueError(f"docks must be one of {DOCK_MODES}, got {docks!r}")
    rng = np.random.default_rng(rng)
    half = arena / 2 - WALL_MARGIN
    n_goals = robots if goals is None else goals
    xy = rng.uniform(-half, half, (robots, 2))
    yaw = rng.uniform(-math.pi, math.pi, (robots, 1))
    soc = rng.uniform(*soc_range, (robots, 1))
    goal_xy = rng.uniform(-half, half, (n_goals, 2))
    dock_xy = xy.copy() if docks == "start" else rng.uniform(-half, half, (robots, 2))
    return Instance(np.hstack([xy, yaw, soc]), goal_xy, dock_xy, arena)


@dataclass(frozen=True)
class Plan:
    """Goal (None: no goal, when goals are fewer than robots) and dock of each robot."""

    goals: tuple[int | None, ...]
    docks: tuple[int, ...]

    def check(self, instance: Instance) -> None:
        """Raise ValueError unless the plan is complete and conflict-free for `instance`."""
        n = instance.n_robots
        if len(self.goals) != n or len(self.docks) != n:
            raise ValueError(f"plan for {len(self.goals)}/{len(self.docks)} robots, instance has {n}")
        taken = [g for g in self.goals if g is not None]
        if len(set(taken)) != len(taken) or len(set(self.docks)) != n:
            raise ValueError(f"a goal or dock is taken twice: {self}")
        if any(not 0 <= g < instance.n_goals for g in taken) or any(not 0 <= d < instance.n_docks for d in self.docks):
            raise ValueError(f"goal or dock index out of range: {self}")
        if len(taken) != min(n, instance.n_goals):
            raise ValueError(f"{len(taken)} goals taken, {min(n, instance.n_goals)} must be")


def _wrap(a: np.ndarray) -> np.ndarray:
    return (a + math.pi) % (2 * math.pi) - math.pi


def _leg(
    model: EnergyModel, x: np.ndarray, y: np.ndarray, yaw: np.ndarray, tx: np.ndarray, ty: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Energy and final heading of turn-then-drive legs, broadcast like `allocator.energy.legs`."""
    d = np.hypot(tx - x, ty - y)
    heading = np.where(d > 1e-9, np.arctan2(ty - y, tx - x), yaw)
    return model.per_m * d / model.distance_scale + model.per_rad * np.abs(_wrap(heading - yaw)), heading


def journey_costs(
    robots: np.ndarray, goals: np.ndarray, docks: np.ndarray, model: EnergyModel
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Energies (model units) of the first leg robot -> goal, (..., N, M), of whole journeys
    robot -> goal -> dock, (..., N, M, D), and of robot -> dock, (..., N, D).

    Leading batch dimensions are allowed so that training can price many instances at once.
    """
    x, y, yaw = robots[..., :, None, 0], robots[..., :, None, 1], robots[..., :, None, 2]
    gx, gy = goals[..., None, :, 0], goals[..., None, :, 1]
    first, heading = _leg(model, x, y, yaw, gx, gy)  # (..., N, M)
    dx, dy = docks[..., None, None, :, 0], docks[..., None, None, :, 1]
    second, _ = _leg(model, gx[..., None], gy[..., None], heading[..., None], dx, dy)  # (..., N, M, D)
    direct, _ = _leg(model, x, y, yaw, docks[..., None, :, 0], docks[..., None, :, 1])  # (..., N, D)
    return first, first[..., None] + second, direct


@dataclass(frozen=True, eq=False)
class Costs:
    """Every journey's energy for one instance under one model, and each robot's budget, in model units."""

    first: np.ndarray  # (N, M): robot -> goal
    journey: np.ndarray  # (N, M, D): robot -> goal -> dock
    direct: np.ndarray  # (N, D): robot -> dock, for a robot without a goal
    budget: np.ndarray  # (N,)

    @classmethod
    def of(cls, instance: Instance, model: EnergyModel) -> Costs:
        first, journey, direct = journey_costs(instance.robots, instance.goals, instance.docks, model)
        return cls(first, journey, direct, instance.budgets_wh() / wh_per_unit(model))

    @property
    def n_robots(self) -> int:
        return self.journey.shape[0]

    @property
    def n_goals(self) -> int:
        return self.journey.shape[1]

    @property
    def n_docks(self) -> int:
        return self.journey.shape[2]

    def robot_energy(self, plan: Plan) -> np.ndarray:
        """Energy of each robot's journey under `plan`."""
        return np.array(
            [
                self.direct[i, d] if g is None else self.journey[i, g, d]
                for i, (g, d) in enumerate(zip(plan.goals, plan.docks))
            ]
        )

    def energy(self, plan: Plan) -> float:
        return float(self.robot_energy(plan).sum())

    def stranded(self, plan: Plan) -> np.ndarray:
        """Which robots `plan` strands: their journey needs more than their budget."""
        return self.robot_energy(plan) > self.budget
