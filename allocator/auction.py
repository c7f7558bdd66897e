"""A CBAA-style consensus auction for goals and docks (Choi, Brunet, How 2009, single assignment).

Each robot claims one (goal, dock) option with a bid: the option's value to it. A robot keeps its
claim while no other robot bids more for its goal or its dock; otherwise it drops it and claims the
best option on which it now outbids every holder. Bids never change, so the highest claim can only
grow and the auction settles. `bid_step` is a pure function of one robot's own value table and
everybody's current claims, so the fleet can run the same rounds with the claims sent over Zenoh;
`AuctionAllocator` runs the rounds in one process.

`run_auction_over` runs them over a radio graph instead, as CBAA does: each robot bids on what it
believes the claims are, and after each round takes from the robots it hears the newest claim they
know of every robot (one hop a round, so claims spread hop by hop). Within a connected group the
beliefs become equal and the claims conflict-free; groups apart never learn of each other.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from allocator.baselines import options
from allocator.energy import EnergyModel
from allocator.problem import Costs, Instance, Plan
from protocol.radio import neighbours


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


@dataclass(frozen=True)
class Belief:
    """What one robot believes every robot's claim is, each with the round it was made in."""

    claims: tuple[Claim | None, ...]
    made: tuple[int, ...]

    def with_own(self, robot: int, claim: Claim | None) -> Belief:
        """This belief once `robot` has made `claim` (a new one counts as newer than any before)."""
        if claim == self.claims[robot]:
            return self
        claims, made = list(self.claims), list(self.made)
        claims[robot], made[robot] = claim, made[robot] + 1
        return Belief(tuple(claims), tuple(made))

    @staticmethod
    def newest(heard: Sequence[Belief]) -> Belief:
        """Of every robot, the newest claim that any of `heard` knows."""
        pick = [max(heard, key=lambda b, r=r: b.made[r]) for r in range(len(heard[0].made))]  # type: ignore[misc]
        return Belief(tuple(b.claims[r] for r, b in enumerate(pick)), tuple(b.made[r] for r, b in enumerate(pick)))


def run_auction_over(
    tables: Sequence[np.ndarray], n_goals: int, pairs: Sequence[int], max_rounds: int = 10_000
) -> tuple[list[Claim], int]:
    """Synchronous rounds of bidding and passing on (`pairs`: the radio's links) until no belief
    changes: each robot's own claim, and how many rounds it took."""
    n = len(tables)
    hears = [sorted(neighbours(pairs, i) | {i}) for i in range(n)]
    beliefs = [Belief((None,) * n, (-1,) * n)] * n
    rounds = 0
    while True:
        rounds += 1
        bids = [b.with_own(i, bid_step(i, tables[i], b.claims, n_goals)) for i, b in enumerate(beliefs)]
        new = [Belief.newest([bids[k] for k in hears[i]]) for i in range(n)]
        if new == beliefs:
            break
        if rounds == max_rounds:
            raise RuntimeError(f"auction did not settle in {max_rounds} rounds")
        beliefs = new
    own = [b.claims[i] for i, b in enumerate(beliefs)]
    if any(c is None for c in own):
        raise RuntimeError("auction settled with a robot that has no option")
    return own, rounds  # type: ignore[return-value]


class AuctionAllocator:
    """The consensus auction over journey energies, with stranding options priced out."""

    name = "auction"

    def allocate(self, instance: Instance, model: EnergyModel) -> Plan:
        claims = run_auction(self.tables(instance, model), instance.n_goals)
        return Plan(tuple(c.goal for c in claims), tuple(c.dock for c in claims))

    def allocate_over(self, instance: Instance, model: EnergyModel, pairs: Sequence[int]) -> tuple[Plan, int]:
        """The auction over a radio graph (`run_auction_over`): each robot's own claim, not checked
        (groups apart may clash), and the rounds it took."""
        claims, rounds = run_auction_over(self.tables(instance, model), instance.n_goals, pairs)
        return Plan(tuple(c.goal for c in claims), tuple(c.dock for c in claims)), rounds

    @staticmethod
    def tables(instance: Instance, model: EnergyModel) -> list[np.ndarray]:
        """Each robot's value of every option."""
        costs = Costs.of(instance, model)
        table = options(costs)
        return [values(table[i], costs.budget[i], costs.n_goals) for i in range(costs.n_robots)]
