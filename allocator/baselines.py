"""Allocators behind one interface, and the baselines the GNN is measured against.

- `RandomAllocator`: the paper's baseline, a random goal and a random dock for each robot.
- `GreedyAllocator`: nearest first, blind to batteries.
- `OptimalAllocator`: the exact optimum of the joint goal-and-dock assignment (fewest stranded
  robots, then least energy): brute force for small teams, `scipy.optimize.milp` for larger ones.
- `AuctionAllocator` (in `allocator.auction`): a CBAA-style consensus auction.
"""

from __future__ import annotations

import itertools
import math
from typing import Protocol

import numpy as np

from allocator.energy import EnergyModel
from allocator.problem import Costs, Instance, Plan

#: Brute force is used while it enumerates at most this many (plan, robot) cells.
BRUTE_FORCE_CELLS = 2_000_000
SOLVERS = ("auto", "brute", "milp")


class Allocator(Protocol):
    """What the fleet and `dream eval allocator` call: one plan for one instance."""

    name: str

    def allocate(self, instance: Instance, model: EnergyModel) -> Plan: ...


class RandomAllocator:
    """A random goal and a random dock for each robot (no goal or dock twice), as in the paper."""

    name = "random"

    def __init__(self, seed: int = 0) -> None:
        self.rng = np.random.default_rng(seed)

    def allocate(self, instance: Instance, model: EnergyModel) -> Plan:
        n, m = instance.n_robots, instance.n_goals
        goals: list[int | None] = [int(g) for g in self.rng.permutation(m)[:n]] + [None] * max(0, n - m)
        order = self.rng.permutation(n)
        docks = self.rng.permutation(instance.n_docks)[:n]
        return Plan(tuple(goals[o] for o in order), tuple(int(d) for d in docks))


class GreedyAllocator:
    """Nearest first: the cheapest free robot -> goal leg, repeatedly; then, in the same order, the
    dock cheapest to reach from each robot's goal. It ignores the batteries, as a naive planner would."""

    name = "greedy"

    def allocate(self, instance: Instance, model: EnergyModel) -> Plan:
        costs = Costs.of(instance, model)
        n, m = costs.n_robots, costs.n_goals
        goals: list[int | None] = [None] * n
        order = []
        for flat in np.argsort(costs.first, axis=None, kind="stable"):
            i, j = divmod(int(flat), m)
            if goals[i] is None and j not in goals:
                goals[i] = j
                order.append(i)
        order += [i for i in range(n) if goals[i] is None]
        docks = [-1] * n
        for i in order:
            g = goals[i]
            row = costs.direct[i] if g is None else costs.journey[i, g]
            docks[i] = next(int(k) for k in np.argsort(row, kind="stable") if k not in docks)
        return Plan(tuple(goals), tuple(docks))


def options(costs: Costs) -> np.ndarray:
    """Journey energies (N, M', D) where goal index M (present only when goals are fewer than robots)
    means "no goal, straight to the dock"."""
    if costs.n_goals >= costs.n_robots:
        return costs.journey
    return np.concatenate([costs.journey, costs.direct[:, None, :]], axis=1)


def _goal_assignments(n: int, m: int) -> np.ndarray:
    """Every legal goal column per robot, (P, n); column m is "no goal" when m < n."""
    if m >= n:
        return np.array(list(itertools.permutations(range(m), n)), dtype=np.int64)
    rows = []
    for chosen in itertools.combinations(range(n), m):
        for perm in itertools.permutations(range(m)):
            row = np.full(n, m)
            row[list(chosen)] = perm
            rows.append(row)
    return np.array(rows, dtype=np.int64)


def _to_plan(cols: np.ndarray, docks: np.ndarray, m: int) -> Plan:
    return Plan(tuple(None if c == m else int(c) for c in cols), tuple(int(k) for k in docks))


def brute_force(costs: Costs) -> Plan:
    """Every conflict-free plan tried: the one with fewest stranded robots, then least energy."""
    n, m, d = costs.n_robots, costs.n_goals, costs.n_docks
    table = options(costs)
    goals = _goal_assignments(n, m)  # (P, n)
    docks = np.array(list(itertools.permutations(range(d), n)), dtype=np.int64)  # (Q, n)
    robot = np.arange(n)
    cell = table[robot, goals[:, None, :], docks[None, :, :]]  # (P, Q, n)
    stranded = (cell > costs.budget).sum(axis=2)
    energy = np.where(stranded == stranded.min(), cell.sum(axis=2), np.inf)
    p, q = np.unravel_index(int(np.argmin(energy)), energy.shape)
    return _to_plan(goals[p], docks[q], m)


def brute_force_cells(n: int, m: int, d: int) -> int:
    """How many (plan, robot) cells brute force enumerates."""
    k = min(n, m)
    return math.perm(m, k) * math.comb(n, k) * math.perm(d, n) * n


def solve_milp(costs: Costs, table: np.ndarray | None = None, allowed: np.ndarray | None = None) -> Plan | None:
    """Least-`table` conflict-free plan as a binary program over (robot, goal column, dock) triples,
    or None when no plan uses only `allowed` triples. `table` defaults to the journey energies."""
    from scipy.optimize import Bounds, LinearConstraint, milp  # here: every agent imports this module, and
    from scipy.sparse import coo_matrix  # `dream run --help` with it; SciPy costs a fifth of a second

    n, m, d = costs.n_robots, costs.n_goals, costs.n_docks
    table = options(costs) if table is None else table
    cols = table.shape[1]
    i, j, k = (a.ravel() for a in np.indices(table.shape))
    var = np.arange(table.size)
    real_goal = j < m
    rows = [i, n + np.where(real_goal, j, 0), n + m + k]
    keep = [np.ones_like(var, bool), real_goal, np.ones_like(var, bool)]
    a = coo_matrix(
        (
            np.ones(int(sum(kp.sum() for kp in keep))),
            (np.concatenate([r[kp] for r, kp in zip(rows, keep)]), np.concatenate([var[kp] for kp in keep])),
        ),
        shape=(n + m + d, table.size),
    ).tocsr()
    goal_lb = 1.0 if m <= n else 0.0
    lb = np.r_[np.ones(n), np.full(m, goal_lb), np.zeros(d)]
    ub = np.r_[np.ones(n), np.ones(m), np.ones(d)]
    upper = np.ones(table.size) if allowed is None else allowed.ravel().astype(float)
    res = milp(
        table.ravel(),
        constraints=LinearConstraint(a, lb, ub),
        integrality=np.ones(table.size),
        bounds=Bounds(np.zeros(table.size), upper),
        options={"mip_rel_gap": 1e-9},
    )
    if res.x is None:
        return None
    chosen = np.flatnonzero(res.x > 0.5)
    goal_col, dock = np.full(n, cols - 1), np.zeros(n, dtype=np.int64)
    goal_col[i[chosen]], dock[i[chosen]] = j[chosen], k[chosen]
    return _to_plan(goal_col, dock, m)


def milp_optimum(costs: Costs) -> Plan:
    """The optimum by integer programming: stranding triples excluded; if that leaves no plan, the
    fewest stranded robots first (a penalty larger than any plan's energy), then least energy."""
    table = options(costs)
    feasible = table <= costs.budget[:, None, None]
    plan = solve_milp(costs, table, feasible)
    if plan is None:
        penalty = table.max(axis=(1, 2)).sum() + 1.0
        plan = solve_milp(costs, table + penalty * ~feasible)
    assert plan is not None  # without exclusions a conflict-free plan always exists
    return plan


class OptimalAllocator:
    """The exact optimum: brute force while it is small, else the integer program."""

    name = "optimal"

    def __init__(self, solver: str = "auto") -> None:
        if solver not in SOLVERS:
            raise ValueError(f"solver must be one of {SOLVERS}, got {solver!r}")
        self.solver = solver

    def allocate(self, instance: Instance, model: EnergyModel) -> Plan:
        costs = Costs.of(instance, model)
        small = brute_force_cells(costs.n_robots, costs.n_goals, costs.n_docks) <= BRUTE_FORCE_CELLS
        if self.solver == "brute" or (self.solver == "auto" and small):
            return brute_force(costs)
        return milp_optimum(costs)
