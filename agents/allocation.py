"""An agent's part in goal allocation: its view of the team, and when a new round is needed.

The view comes from what every agent sees on the bus: liveliness tokens (who is alive) and task
states (who has stopped for good, which goals are reached). A round is started at mission start,
when the members change (a robot died, stopped, rejoined, or stopped answering), and when a goal
is left without a holder while some robot is free to take it. The rounds themselves are
`allocator.consensus`; this class only feeds them and hands the agreed assignment to the agent.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from allocator.consensus import Assignment, Consensus, Mission, View, make_method
from allocator.energy import EnergyModel
from protocol.messages import AllocMessage, MissionSpec, TaskState

log = logging.getLogger(__name__)
METHODS = ("gnn", "optimal", "greedy", "random", "auction")


@dataclass(frozen=True)
class Liveness:
    """A liveliness change of an agent, as an inbox item."""

    robot: int
    alive: bool


class Allocation:
    def __init__(self, robot: int, spec: MissionSpec, method: str, model: EnergyModel, timeout: float = 1.0,
                 seed: int = 0) -> None:
        """`seed` (with the layout's) drives the random allocator's draws."""
        if method not in METHODS:
            raise ValueError(f"unknown allocator {method!r}; choose from {METHODS}")
        self.robot, self.method = robot, method
        mission = Mission(np.array([[g.x, g.y] for g in spec.goals]).reshape(-1, 2),
                          np.array([[h.x, h.y] for h in spec.homes]).reshape(-1, 2), model, spec.arena)
        self.consensus = Consensus(robot, make_method(method), mission, timeout, seed=spec.seed ^ (seed << 20))
        self.n_goals = len(spec.goals)
        self.live: set[int] = set()
        self.retired: set[int] = set()
        self.reached: set[int] = set()
        self.suspects: dict[int, float] = {}   # robot -> until when it is left out
        self.suspect_for = 4 * timeout
        self.plan: Assignment | None = None
        self.plan_view: View | None = None
        self._taken: object | None = None      # the round whose agreement was handed out last
        self.rounds: list[dict] = []           # what each agreed round took, for the report

    # ------------------------------------------------------------ what the bus tells
    def on_alive(self, item: Liveness) -> None:
        (self.live.add if item.alive else self.live.discard)(item.robot)
        if item.alive:
            self.suspects.pop(item.robot, None)

    def on_task(self, msg: TaskState) -> None:
        self.reached.update(msg.goals_reached)
        if msg.phase == "stopped":
            self.retired.add(msg.robot)

    def on_message(self, msg: AllocMessage) -> None:
        self.consensus.receive(msg, time.monotonic())

    # ------------------------------------------------------------ deciding
    def view(self, now: float) -> View:
        self.suspects = {r: t for r, t in self.suspects.items() if t > now}
        members = (self.live | {self.robot}) - self.retired - set(self.suspects)
        return View(tuple(sorted(members)), tuple(g for g in range(self.n_goals) if g not in self.reached))

    def needs_round(self, view: View) -> bool:
        if self.plan is None or self.plan_view is None:
            return True
        if set(view.members) != set(self.plan_view.members):
            return True
        if view == self.plan_view:
            return False
        held = {g for r, (g, _) in self.plan.items() if r in view.members and g in view.open_goals}
        free = any(r not in self.plan or self.plan[r][0] not in view.open_goals for r in view.members)
        return free and bool(set(view.open_goals) - held)

    def poll(self, state: Sequence[float]) -> tuple[AllocMessage | None, Assignment | None]:
        """What to send, and a newly agreed assignment if there is one. `state` is (x, y, yaw, soc)."""
        now = time.monotonic()
        view = self.view(now)
        rnd = self.consensus.round
        if self.robot in view.members and (rnd is None or rnd.view != view):
            pending = self.consensus.pending(view)
            if pending is not None or self.needs_round(view):
                self.consensus.start(view, state, now, pending or 0)
        for r in self.consensus.missing(now):
            log.warning("robot %d: robot %d did not answer in the allocation round: leaving it out", self.robot, r)
            self.suspects[r] = now + self.suspect_for
        msg = self.consensus.poll(now)
        rnd = self.consensus.round
        fresh = None
        if rnd is not None and rnd.agreed is not None and rnd is not self._taken:
            self._taken = rnd
            self.plan, self.plan_view, fresh = rnd.agreed, rnd.view, rnd.agreed
            self.rounds.append({"members": list(rnd.view.members), "open_goals": list(rnd.view.open_goals),
                                "attempts": rnd.attempt + 1, "agreed_ms": round((rnd.agreed_at - rnd.started) * 1e3, 2),
                                "assignment": {str(r): list(a) for r, a in rnd.agreed.items()}})
        return msg, fresh

    @property
    def busy(self) -> bool:
        """A round is under way: the agent should poll often."""
        rnd = self.consensus.round
        return rnd is not None and rnd.agreed is None
