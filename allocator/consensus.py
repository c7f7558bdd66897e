"""Decentralized allocation: the agents settle goals and docks among themselves, with no allocator process.

A *round* allocates one `View`: the robots taking part and the goals still open, as one agent sees
them. Its name is the view's digest plus an attempt number; agents whose views differ ignore each
other's messages until their views agree. A round goes in stages, each ending when every member's
contribution to it has arrived:

0. state: each robot's pose and state of charge; from these every member builds the same `Problem`;
1. ... the method's own exchanges (`Method.step`):
   - gnn: the layer-1 features of the robot's graph node (from everyone's, each member computes the
     second layer and the pair scores of the whole team, and decodes them);
   - auction: the robot's claim after each bidding round, until no claim changes;
   - random, greedy, optimal: none (every member computes the plan from the states);
last. the assignment each member decoded. Equal everywhere: agreed. Otherwise the round is retried
   as the next attempt, and after `MAX_ATTEMPTS` the lowest member's assignment is taken.

Every contribution is rounded to float32, the wire's precision, before anyone uses it (its sender
included), so that all members compute on the same numbers. Messages are cumulative and resent
until the round is agreed, so a member that missed one catches up from the next. A member whose
contribution has not arrived `timeout` seconds into a stage is reported by `Consensus.missing`,
and the agent drops it from its view. This module knows nothing of Zenoh: the agent sends what
`poll` returns and feeds in what it receives.
"""

from __future__ import annotations

import hashlib
import logging
from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import cached_property
from typing import TYPE_CHECKING, Protocol

import numpy as np

from allocator.auction import Claim, bid_step, values
from allocator.baselines import options
from allocator.energy import EnergyModel
from allocator.methods import make_allocator
from allocator.problem import Costs, Instance, Plan
from protocol.messages import AllocMessage, AllocPart

if TYPE_CHECKING:
    from allocator.gnn import AllocatorGNN, LocalGraph

log = logging.getLogger(__name__)
MAX_ATTEMPTS = 3
MAX_STAGES = 200
Payload = tuple[float, ...]
#: robot -> (goal id, or None for none, dock id), in mission numbering
Assignment = dict[int, tuple[int | None, int]]


def f32(values: Sequence[float] | np.ndarray) -> Payload:
    """`values` as they will arrive at the peers."""
    return tuple(np.asarray(values, dtype=np.float32).astype(float).tolist())


@dataclass(frozen=True)
class View:
    """Who takes part (sorted robot ids) and which goals are open (sorted goal ids). `generation` is
    raised by a robot whose plan has become infeasible, to ask for a new round of the same team.
    `taken`: the docks that robots left out of the round keep (sorted dock ids), out of play."""

    members: tuple[int, ...]
    open_goals: tuple[int, ...]
    generation: int = 0
    taken: tuple[int, ...] = ()

    @cached_property  # asked for on every message received
    def digest(self) -> str:
        """Names the round; it also seeds the random allocator, so a view that takes no dock keeps
        the digest it had before docks could be taken (the random plans measured stay as they were)."""
        fields = (self.members, self.open_goals, self.generation) + ((self.taken,) if self.taken else ())
        return hashlib.sha256(repr(fields).encode()).hexdigest()[:16]


@dataclass(frozen=True, eq=False)
class Mission:
    """The fixed part of every round: where the goals and docks are, and how energy is priced."""

    goals: np.ndarray  # (M, 2) every goal of the mission, by goal id
    docks: np.ndarray  # (D, 2) every dock, by dock id
    model: EnergyModel
    arena: float = 10.0


@dataclass(frozen=True, eq=False)
class Problem:
    """One round's allocation problem, built identically by every member from the exchanged states.

    The docks in play are all but the view's `taken`: those that robots outside the round are on or
    bound for, which need not be their own once a plan has moved docks around. Members that cannot
    afford any open goal's journey are `parked`: they get the docks cheapest to reach, first; the
    others (`robots`, in id order) share the open goals and the remaining docks.
    """

    view: View
    robots: tuple[int, ...]
    parked: dict[int, int]  # robot -> dock id
    goal_ids: tuple[int, ...]
    dock_ids: tuple[int, ...]
    instance: Instance | None  # None when no robot can take a goal

    @classmethod
    def build(cls, view: View, states: dict[int, Payload], mission: Mission) -> Problem:
        members = view.members
        poses = np.array([states[r] for r in members], dtype=float).reshape(len(members), 4)
        goals = mission.goals[list(view.open_goals)].reshape(-1, 2)
        in_play = [k for k in range(len(mission.docks)) if k not in view.taken]
        everyone = Instance(poses, goals, mission.docks[in_play], mission.arena)
        costs = Costs.of(everyone, mission.model)
        can_go = costs.journey.reshape(len(members), -1).min(axis=1, initial=np.inf) <= costs.budget
        parked_rows = np.flatnonzero(~can_go)
        parked: dict[int, int] = {}
        if len(parked_rows):
            from scipy.optimize import linear_sum_assignment  # here: `dream run --help` imports this module

            rows, docks = linear_sum_assignment(costs.direct[parked_rows])
            parked = {members[parked_rows[r]]: in_play[k] for r, k in zip(rows, docks)}
        robots = tuple(r for r in members if r not in parked)
        dock_ids = tuple(k for k in in_play if k not in parked.values())
        instance = None
        if robots and goals.size:
            instance = Instance(poses[can_go], goals, mission.docks[list(dock_ids)], mission.arena)
        return cls(view, robots, parked, view.open_goals, dock_ids, instance)

    def assignment(self, plan: Plan | None) -> Assignment:
        """The plan in mission numbering, parked robots included; no plan: everyone docks."""
        out: Assignment = {r: (None, k) for r, k in self.parked.items()}
        if plan is None:
            free = iter(self.dock_ids)
            out.update({r: (None, next(free)) for r in self.robots})
            return out
        for r, g, k in zip(self.robots, plan.goals, plan.docks):
            out[r] = (None if g is None else self.goal_ids[g], self.dock_ids[k])
        return out


def encode_assignment(view: View, assignment: Assignment) -> Payload:
    flat: list[float] = []
    for r in view.members:
        goal, dock = assignment[r]
        flat += (-1 if goal is None else goal, dock)
    return f32(flat)


def decode_assignment(view: View, payload: Payload) -> Assignment:
    pairs = np.asarray(payload).reshape(len(view.members), 2).astype(int)
    return {r: (None if g < 0 else int(g), int(k)) for r, (g, k) in zip(view.members, pairs)}


class Method(Protocol):
    """How a method contributes to stage `stage` >= 1, from every member's parts of the earlier stages
    (`parts[r][s]`): a payload to exchange, or, once it can decide, the assignment."""

    def step(
        self, stage: int, me: int, problem: Problem, parts: dict[int, list[Payload]], mission: Mission, seed: int
    ) -> Payload | Assignment: ...


class Central:
    """random, greedy, optimal: nothing to exchange but the states; every member computes the plan."""

    def __init__(self, name: str) -> None:
        self.name = name

    def step(
        self, stage: int, me: int, problem: Problem, parts: dict[int, list[Payload]], mission: Mission, seed: int
    ) -> Payload | Assignment:
        if problem.instance is None:
            return problem.assignment(None)
        return problem.assignment(make_allocator(self.name, seed).allocate(problem.instance, mission.model))


class GNNMethod:
    """The graph network, one node per agent: the layer-1 features are exchanged.

    Each robot's row of scores could be computed by the robot alone and exchanged as a further
    stage, but its inputs (every robot's layer-1 features) are what every member holds by then, so
    every member computes all rows: one exchange fewer, about a quarter off a 10-robot round."""

    def __init__(self, net: AllocatorGNN | None = None) -> None:
        import torch  # only where the GNN is asked for

        from allocator.gnn import WEIGHTS, AllocatorGNN

        if net is None:
            net = AllocatorGNN(pyg=False)
            net.load_state_dict(torch.load(WEIGHTS, map_location="cpu", weights_only=True))
        self.net = net.eval()
        self._cache: tuple[Problem, LocalGraph, Costs] | None = None

    def _graph(self, problem: Problem, mission: Mission) -> tuple[LocalGraph, Costs]:
        from allocator.gnn import LocalGraph, encode, with_virtual_goals

        assert problem.instance is not None  # `step` asks only for a problem with an instance
        if self._cache is None or self._cache[0] is not problem:
            full = with_virtual_goals(problem.instance)
            costs = Costs.of(full, mission.model)
            self._cache = (problem, LocalGraph(self.net, encode(full, mission.model, costs)), costs)
        return self._cache[1], self._cache[2]

    def step(
        self, stage: int, me: int, problem: Problem, parts: dict[int, list[Payload]], mission: Mission, seed: int
    ) -> Payload | Assignment:
        if problem.instance is None:
            return problem.assignment(None)
        graph, costs = self._graph(problem, mission)
        if stage == 1:  # a parked robot has no node, but keeps the stages in step
            return f32(graph.robot_layer1(problem.robots.index(me))) if me in problem.robots else ()
        from allocator.gnn import decide

        s_rg, s_gd = graph.scores(np.array([parts[r][1] for r in problem.robots]))
        return problem.assignment(decide(costs, problem.instance.n_goals, s_rg, s_gd))


class AuctionMethod:
    """The consensus auction: each stage one bidding round, claims exchanged, until none changes."""

    def step(
        self, stage: int, me: int, problem: Problem, parts: dict[int, list[Payload]], mission: Mission, seed: int
    ) -> Payload | Assignment:
        if problem.instance is None:
            return problem.assignment(None)
        costs = Costs.of(problem.instance, mission.model)
        n_goals = costs.n_goals

        def claims(s: int) -> list[Claim | None]:
            out: list[Claim | None] = []
            for i, r in enumerate(problem.robots):
                p = parts[r][s]
                out.append(None if p[0] < -1.5 else Claim(i, None if p[0] < 0 else int(p[0]), int(p[1]), p[2]))
            return out

        if stage >= 3 and claims(stage - 1) == claims(stage - 2):
            final = [c for c in claims(stage - 1) if c is not None]
            if len(final) < len(problem.robots):
                raise RuntimeError("the auction settled with a robot that has no option")
            return problem.assignment(Plan(tuple(c.goal for c in final), tuple(c.dock for c in final)))
        if stage >= MAX_STAGES:
            raise RuntimeError(f"the auction did not settle in {MAX_STAGES} rounds")
        if me not in problem.robots:
            return ()
        i = problem.robots.index(me)
        table = np.asarray(f32(values(options(costs)[i], costs.budget[i], n_goals).ravel()))
        table = table.reshape(options(costs).shape[1:])
        current = claims(stage - 1) if stage >= 2 else [None] * len(problem.robots)
        c = bid_step(i, table, current, n_goals)
        return (-2.0, -1.0, 0.0) if c is None else f32([-1 if c.goal is None else c.goal, c.dock, c.bid])


def make_method(name: str) -> Method:
    if name == "gnn":
        return GNNMethod()
    if name == "auction":
        return AuctionMethod()
    return Central(name)


@dataclass
class Round:
    """This agent's part in one round: every member's contributions so far, and its own."""

    view: View
    attempt: int
    me: int
    started: float
    parts: dict[int, list[Payload]] = field(default_factory=dict)
    problem: Problem | None = None
    final_stage: int | None = None  # the stage whose parts are the members' assignments
    stage_started: float = 0.0
    agreed: Assignment | None = None
    agreed_at: float | None = None

    @property
    def stage(self) -> int:
        """The stage this agent has contributed to last."""
        return len(self.parts[self.me]) - 1

    def complete(self, stage: int) -> bool:
        return all(len(self.parts.get(r, ())) > stage for r in self.view.members)

    def message(self) -> AllocMessage:
        return AllocMessage(
            robot=self.me,
            view=self.view.digest,
            attempt=self.attempt,
            generation=self.view.generation,
            members=self.view.members,
            open_goals=self.view.open_goals,
            parts=tuple(AllocPart(values=p) for p in self.parts[self.me]),
            agreed=self.agreed is not None,
        )


class Consensus:
    """One agent's side of the allocation rounds."""

    def __init__(
        self, me: int, method: Method, mission: Mission, timeout: float = 1.0, resend: float = 0.2, seed: int = 0
    ) -> None:
        self.me, self.method, self.mission = me, method, mission
        self.timeout, self.resend, self.seed = timeout, resend, seed
        self.round: Round | None = None
        self._sent_at = -1.0
        self._sent_parts = 0  # how many parts the last message sent held
        self._lagging = False  # a peer of this round is behind: send again soon
        self._early: dict[tuple[str, int], dict[int, AllocMessage]] = {}  # messages of a round not begun here yet

    def rehearse(self, states: dict[int, Sequence[float]]) -> None:
        """Play a round alone before the mission, every member's part computed here and nothing sent,
        so that the first real round finds the method warm. Cold, a process's first GNN round spends
        about 25 ms more in torch's first calls and lazy imports: ten agents doing that at once on 2
        cores made a 10-robot round about a fifth slower. The goals are the mission's first, one per member."""
        import scipy.optimize  # noqa: F401  (now, at start-up, not in a mission's first parked round: `Problem.build`)

        members = tuple(sorted(states))
        view = View(members, tuple(range(min(len(members), len(self.mission.goals)))))
        parts = {r: [f32(states[r])] for r in members}
        problem = Problem.build(view, {r: p[0] for r, p in parts.items()}, self.mission)
        try:
            for stage in range(1, MAX_STAGES + 1):
                outs = []
                for r in members:
                    out = self.method.step(stage, r, problem, parts, self.mission, self.seed)
                    if isinstance(out, dict):  # one member's decision is enough: every code path has run
                        return
                    outs.append(out)
                for r, out in zip(members, outs):
                    parts[r].append(out)
        except RuntimeError as err:  # a rehearsal that does not settle is no reason to stop the agent
            log.warning("robot %d: the allocation rehearsal failed (%s)", self.me, err)

    # ------------------------------------------------------------ inputs
    def start(self, view: View, state: Sequence[float], now: float, attempt: int = 0) -> None:
        """Begin the round for `view`, contributing this robot's (x, y, yaw, soc)."""
        if self.me not in view.members:
            raise ValueError(f"robot {self.me} is not a member of {view}")
        self.round = Round(view, attempt, self.me, now, {self.me: [f32(state)]}, stage_started=now)
        self._sent_parts = 0
        for msg in self._early.pop((view.digest, attempt), {}).values():
            self._store(msg)
        self._early.clear()
        self._advance(now)

    def receive(self, msg: AllocMessage, now: float) -> None:
        """A peer's message: stored if it belongs to this round, kept for later if it may start one."""
        if msg.robot == self.me:
            return
        rnd = self.round
        if rnd is not None and msg.view == rnd.view.digest:
            if msg.attempt == rnd.attempt:
                # A peer behind this agent gets its parts again soon; so does one that has not agreed
                # yet while this agent has (it misses someone's plan). Never answer an agreed peer:
                # two agreed agents would answer each other for good.
                behind = not msg.agreed and (len(msg.parts) < len(rnd.parts[self.me]) or rnd.agreed is not None)
                self._store(msg)
                self._advance(now)
                self._lagging |= behind
                return
            if msg.attempt > rnd.attempt:  # the peer retried first: follow it
                self._early.setdefault((msg.view, msg.attempt), {})[msg.robot] = msg
                self.start(rnd.view, rnd.parts[self.me][0], now, msg.attempt)
                return
            self._lagging = True
            return
        if self.me in msg.members:
            self._early.setdefault((msg.view, msg.attempt), {})[msg.robot] = msg

    def pending(self, view: View) -> int | None:
        """The attempt of a round for `view` that a peer has begun and this agent has not, if any."""
        attempts = [a for (digest, a) in self._early if digest == view.digest]
        return max(attempts) if attempts else None

    # ------------------------------------------------------------ outputs
    def poll(self, now: float) -> AllocMessage | None:
        """What to send now: this agent's parts, resent until the round is agreed, or when a peer lags."""
        rnd = self.round
        if rnd is None:
            return None
        grown = len(rnd.parts[self.me]) != self._sent_parts
        lagging = self._lagging and now - self._sent_at >= self.resend / 5
        if grown or lagging or (rnd.agreed is None and now - self._sent_at >= self.resend):
            self._lagging = False
            self._sent_at, self._sent_parts = now, len(rnd.parts[self.me])
            return rnd.message()
        return None

    def waiting_for(self) -> set[int]:
        """Members whose contribution to the current stage has not arrived yet: the round cannot go on
        without them (none once it is agreed, or when there is no round)."""
        rnd = self.round
        if rnd is None or rnd.agreed is not None:
            return set()
        return {r for r in rnd.view.members if len(rnd.parts.get(r, ())) <= rnd.stage}

    def missing(self, now: float) -> set[int]:
        """Members whose contribution to the current stage is overdue."""
        rnd = self.round
        if rnd is None or now - rnd.stage_started < self.timeout:
            return set()
        return self.waiting_for()

    def abandon(self) -> None:
        """Drop the round under way: its agent no longer wants it, and it waits on a member it has left
        out. Kept, it would be resent and reported missing on every poll for as long as nothing else
        replaces it. Messages kept for rounds not begun here stay: a peer's round may still be joined."""
        self.round = None
        self._sent_parts = 0
        self._lagging = False

    @property
    def agreed(self) -> Assignment | None:
        return self.round.agreed if self.round else None

    # ------------------------------------------------------------ the rounds
    def _store(self, msg: AllocMessage) -> None:
        rnd = self.round
        assert rnd is not None  # only stored into a round begun
        have = rnd.parts.get(msg.robot, [])
        if len(msg.parts) > len(have):
            rnd.parts[msg.robot] = [p.values for p in msg.parts]

    def _advance(self, now: float) -> None:
        rnd = self.round
        assert rnd is not None  # only advanced once a round has begun
        while rnd.agreed is None and rnd.complete(rnd.stage):
            if rnd.final_stage is not None:
                self._settle(rnd, now)
                return
            if rnd.problem is None:
                rnd.problem = Problem.build(rnd.view, {r: p[0] for r, p in rnd.parts.items()}, self.mission)
            seed = int(rnd.view.digest[:8], 16) ^ rnd.attempt ^ self.seed
            try:
                out = self.method.step(rnd.stage + 1, self.me, rnd.problem, rnd.parts, self.mission, seed)
            except RuntimeError as err:  # e.g. an auction that did not settle: try again
                log.warning("robot %d: allocation failed (%s); retrying", self.me, err)
                self._retry(rnd, now)
                return
            if isinstance(out, dict):
                rnd.final_stage = rnd.stage + 1
                out = encode_assignment(rnd.view, out)
            rnd.parts[self.me].append(out)
            rnd.stage_started = now

    def _settle(self, rnd: Round, now: float) -> None:
        final = rnd.final_stage
        assert final is not None  # `_advance` settles only once the final stage is known
        plans = [tuple(rnd.parts[r][final]) for r in rnd.view.members]
        if len(set(plans)) == 1 or rnd.attempt + 1 >= MAX_ATTEMPTS:
            if len(set(plans)) > 1:
                log.warning(
                    "robot %d: members still disagree after %d attempts: taking robot %d's plan",
                    self.me,
                    rnd.attempt + 1,
                    rnd.view.members[0],
                )
            rnd.agreed = decode_assignment(rnd.view, plans[0])
            rnd.agreed_at = now
            return
        log.warning("robot %d: members disagree on the plan: attempt %d", self.me, rnd.attempt + 2)
        self._retry(rnd, now)

    def _retry(self, rnd: Round, now: float) -> None:
        self.start(rnd.view, rnd.parts[self.me][0], now, rnd.attempt + 1)
