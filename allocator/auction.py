"""A CBAA-style consensus auction for goals and docks (Choi, Brunet, How 2009, single assignment).

Each robot claims one (goal, dock) option with a bid: the option's value to it. A robot keeps its
claim while no other robot bids more for its goal or its dock; otherwise it drops it and claims the
best option on which it now outbids every holder. Bids never change, so the highest claim can only
grow and the auction settles. `bid_step` is a pure function of one robot's own value table and
everybody's current claims, so the fleet can run the same rounds with the claims sent over Zenoh;
`AuctionAllocator` runs the rounds in one process.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from allocator.baselines import options
from allocator.energy import EnergyModel
from allocator.problem import Costs, Instance, Plan


@dataclass(frozen=True)
class Claim:
    """A robot's claim on a goal (None: no goal) and a dock, with its bid."""

    robot: int
    goal: int | None
    dock: int
    bid: float

    def beats(self, other: Claim | None) -> bool:
        """Higher bid wins; ties go to the lower robot id."""
        return other is None or self.bid > other.bid or (self.bid == other.bid and self.robot < other.robot)


def values(row: np.ndarray, budget: float, n_goals: int) -> np.ndarray:
    """One robot's value of every option, (M', D), from its journey energies `row` (see `options`).

    The value is minus the energy, less a penalty larger than any energy where the journey would
    strand the robot; a goal is worth a bonus over no goal, so that goals are taken while any is left.
    """
    scale = float(row.max()) + 1.0
    value = -row - 3 * scale * (row > budget)
    value[:n_goals] += scale
    return value


def bid_step(robot: int, table: np.ndarray, claims: Sequence[Claim | None], n_goals: int) -> Claim | None:
    """Robot `robot`'s claim after one round, from its value table and the current claims of all robots."""
    others = [c for c in claims if c is not None and c.robot != robot]
    goal_holder: dict[int, Claim] = {}
    dock_holder: dict[int, Claim] = {}
    for c in others:
        if c.goal is not None and c.beats(goal_holder.get(c.goal)):
            goal_holder[c.goal] = c
        if c.beats(dock_holder.get(c.dock)):
            dock_holder[c.dock] = c

    def claim(col: int, dock: int) -> Claim:
        return Claim(robot, None if col == n_goals else col, dock, float(table[col, dock]))

    own = claims[robot]
    if own is not None:
        mine = claim(n_goals if own.goal is None else own.goal, own.dock)
        if (own.goal is None or mine.beats(goal_holder.get(own.goal))) and mine.beats(dock_holder.get(own.dock)):
            return own
    best: Claim | None = None
    for col, dock in zip(*np.unravel_index(np.argsort(-table, axis=None, kind="stable"), table.shape)):
        c = claim(int(col), int(dock))
        if (c.goal is None or c.beats(goal_holder.get(c.goal))) and c.beats(dock_holder.get(c.dock)):
            best = c
            break
    return best


def run_auction(tables: Sequence[np.ndarray], n_goals: int, max_rounds: int = 1000) -> list[Claim]:
    """Synchronous rounds of `bid_step` for every robot until no claim changes."""
    claims: list[Claim | None] = [None] * len(tables)
    for _ in range(max_rounds):
        new = [bid_step(r, t, claims, n_goals) for r, t in enumerate(tables)]
        if new == claims:
            break
        claims = new
    else:
        raise RuntimeError(f"auction did not settle in {max_rounds} rounds")
    if any(c is None for c in claims):
        raise RuntimeError("auction settled with a robot that has no option")
    return claims  # type: ignore[return-value]


class AuctionAllocator:
    """The consensus auction over journey energies, with stranding options priced out."""

    name = "auction"

    def allocate(self, instance: Instance, model: EnergyModel) -> Plan:
        costs = Costs.of(instance, model)
        table = options(costs)
        claims = run_auction(
            [values(table[i], costs.budget[i], costs.n_goals) for i in range(costs.n_robots)], costs.n_goals
        )
        return Plan(tuple(c.goal for c in claims), tuple(c.dock for c in claims))
