"""An agent's part in goal allocation: its view of the team, and when a new round is needed.

The view comes from what every agent sees on the bus: liveliness tokens (who is alive) and task
states (who has stopped for good, which goals are reached or given up). A goal counts as reached when
the robot that claims it is borne out by the goal's beacon (`agents.claims`), or, for an agent that
missed both (it restarted), when a peer's round leaves it closed. The goals are the mission's,
or, exploring, the lattice points that the shared map's frontiers make worth a visit (`frontier`).
A round is started at mission start, when the members change (a robot died, stopped, rejoined, or
stopped answering), when a goal is left without a holder while some robot is free to take it, and
when a robot finds that its charge no longer covers what is left of its journey (it raises the
view's generation; peers follow), and when a robot left out turns out to keep a member's dock. A
robot left out keeps the dock it is on or bound for (`kept_dock`), and, alive, the goal it drives
to (`kept_goal`): a round shares out the others.
The rounds themselves are `allocator.consensus`; this class only feeds them and hands the agreed
assignment to the agent.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from agents.claims import GoalClaims
from allocator.budget import usable_wh, wh_per_unit
from allocator.consensus import Assignment, Consensus, Mission, Round, View, make_method
from allocator.energy import EnergyModel
from protocol.messages import AllocMessage, GoalBeacon, MissionSpec, TaskState

log = logging.getLogger(__name__)
METHODS = ("gnn", "optimal", "greedy", "random", "auction", "hungarian")
ENERGY_AWARE = ("gnn", "optimal", "auction", "hungarian")  # the methods that plan with the batteries
MAX_BUMPS = 3  # new rounds one robot may ask for because its plan became infeasible
#: A woken agent plans again only after this (its session has seen to links and tokens that lapsed
#: while it was stopped), and alone only after REJOIN_S, Zenoh's liveliness lease, in which links
#: that closed while it was stopped come back.
WAKE_SETTLE_S = 1.0
REJOIN_S = 10.0


@dataclass(frozen=True)
class Liveness:
    """A liveliness change of an agent, as an inbox item."""

    robot: int
    alive: bool


class Allocation:
    def __init__(
        self,
        robot: int,
        spec: MissionSpec,
        method: str,
        model: EnergyModel,
        timeout: float = 1.0,
        seed: int = 0,
        goals: np.ndarray | None = None,
        frontier: Callable[[], list[int] | None] | None = None,
        check_claims: bool = True,
        joined_late: bool = False,
    ) -> None:
        """`seed` (with the layout's) drives the random allocator's draws. `goals` (N, 2) replaces the
        mission's goals; `frontier` then says which of them are open now (None: not known yet).
        `joined_late`: the agent joined a mission under way (it restarted), and missed the claims and
        beacons of goals reached before. Without `check_claims` (a negative control) every peer's word
        that a goal is reached is believed."""
        if method not in METHODS:
            raise ValueError(f"unknown allocator {method!r}; choose from {METHODS}")
        self.robot, self.method = robot, method
        self.energy_aware = method in ENERGY_AWARE
        self.goals = np.array([[g.x, g.y] for g in spec.goals]).reshape(-1, 2) if goals is None else goals
        self.frontier = frontier
        self.homes = np.array([[h.x, h.y] for h in spec.homes]).reshape(-1, 2)
        mission = Mission(self.goals, self.homes, model, spec.arena)
        self.consensus = Consensus(robot, make_method(method), mission, timeout, seed=spec.seed ^ (seed << 20))
        self.consensus.rehearse({k: (p.x, p.y, p.yaw, 1.0) for k, p in enumerate(spec.starts)})
        self.n_goals = len(self.goals)
        self.live: set[int] = set()
        self.retired: set[int] = set()
        self.reached: set[int] = set()
        self.claims = GoalClaims(beacons=check_claims and frontier is None)
        self.learns_from_peers = joined_late or not check_claims  # goals closed in a peer's rounds
        self.dropped: set[int] = set()
        self.following: set[int] = set()  # robots whose task state shows they follow a plan
        self.tasks: dict[int, TaskState] = {}  # each robot's latest task state
        self.bound: dict[int, int] = {}  # robot -> its dock in the latest plan that included it
        self.last_home: dict[int, int] = {}  # robot -> the dock it was last home on
        self.suspects: dict[int, float] = {}  # robot -> until when it is left out
        self.suspect_for = 4 * timeout
        self.plan: Assignment | None = None
        self.plan_view: View | None = None
        self.generation = 0
        self._bumped_for: View | None = None  # the plan this robot found infeasible last
        self.bumps = 0
        self.model = model
        self.spec = spec
        self._taken: object | None = None  # the round whose agreement was handed out last
        self.rounds: list[dict] = []  # what each agreed round took, for the report
        self.lost_at: dict[str, float] = {}  # robot -> when (monotonic) its liveliness token vanished
        self.woke_at: float | None = None  # when it woke from a stop (monotonic), until it may plan again
        self._warned_in: Round | None = None  # the round whose overdue members were warned of
        self._warned: set[int] = set()

    # ------------------------------------------------------------ what the bus tells
    def on_alive(self, item: Liveness) -> None:
        (self.live.add if item.alive else self.live.discard)(item.robot)
        if item.alive:
            self.suspects.pop(item.robot, None)
        else:
            self.lost_at.setdefault(str(item.robot), time.monotonic())

    def on_task(self, msg: TaskState) -> None:
        self.tasks[msg.robot] = msg
        if msg.phase == "home":
            self.last_home[msg.robot] = self._dock_of(msg)
        self.reached |= self.claims.claim(msg.robot, msg.goals_reached)
        self.dropped.update(msg.goals_dropped)
        if msg.phase != "waiting":
            self.following.add(msg.robot)
        if msg.phase == "stopped":
            self.retired.add(msg.robot)

    def on_beacon(self, msg: GoalBeacon) -> None:
        self.reached |= self.claims.sighting(msg.robot, msg.goal)

    def on_message(self, msg: AllocMessage) -> None:
        if self.robot in msg.members:
            # What a peer knows that this agent may not: a later generation, and, for an agent that
            # restarted (it missed the claims and beacons of goals reached before), the goals the
            # peer counts as reached (a mission's goal reached stays reached; a frontier point that
            # is not open now may open later). An agent there from the start takes no peer's word
            # for them: one robot's keys in hostile hands could close every goal so.
            self.generation = max(self.generation, msg.generation)
            if self.frontier is None and self.learns_from_peers:
                self.reached.update(set(range(self.n_goals)) - set(msg.open_goals))
        self.consensus.receive(msg, time.monotonic())

    def woke(self) -> None:
        """This agent could not run for a while (a stopped process): ask the team for a new round,
        as a robot whose plan no longer holds does, since its peers may have shared out its goal. Its
        links may have closed meanwhile, and its view of who is alive is stale: it starts no round for
        WAKE_SETTLE_S, then none while it hears no peer alive (at most REJOIN_S), for alone it would
        take back its old goal, which a peer may hold by now (`dream faults run pause-agent-long`: 2 of
        5 runs so)."""
        self.generation += 1
        self.woke_at = time.monotonic()

    def check_plan(self, x: float, y: float, yaw: float, soc: float, goal: int | None) -> None:
        """Ask for a new round if the charge left no longer covers this robot's journey: what is left
        of it (to `goal`, if not reached yet, then the dock) against all its usable energy, margin
        spent too. Once per plan."""
        if not self.energy_aware:
            return  # random and greedy would ignore the battery again: the paper's baseline stays blind
        if (
            self.plan is None
            or self.robot not in self.plan
            or self._bumped_for is self.plan_view
            or self.plan[self.robot][0] is None
            or self.bumps >= MAX_BUMPS
        ):
            return  # (a robot without a goal already has the cheapest dock: a new round cannot help it)
        _, dock = self.plan[self.robot]
        points = [] if goal is None else [tuple(self.goals[goal])]
        points.append((self.spec.homes[dock].x, self.spec.homes[dock].y))
        need = self.model.journey(x, y, yaw, points) * wh_per_unit(self.model)
        if need > usable_wh(soc):
            log.warning(
                "robot %d: %.3f Wh left cannot cover the %.3f Wh of its journey: asking for a new plan",
                self.robot,
                usable_wh(soc),
                need,
            )
            self._bumped_for = self.plan_view
            self.generation += 1
            self.bumps += 1

    # ------------------------------------------------------------ deciding
    def view(self, now: float, frontier: list[int] | None = None) -> View:
        self.suspects = {r: t for r, t in self.suspects.items() if t > now}
        members = (self.live | {self.robot}) - self.retired - set(self.suspects)
        candidates = range(self.n_goals) if frontier is None else frontier
        # a live robot left out (it did not answer: stopped, or slow) may still be driving to its goal
        done = self.reached | self.dropped | {self.kept_goal(r) for r in self.live - members}
        taken = {self.kept_dock(r) for r in range(len(self.spec.starts)) if r not in members}
        return View(
            tuple(sorted(members)), tuple(g for g in candidates if g not in done), self.generation, tuple(sorted(taken))
        )

    def kept_goal(self, robot: int) -> int:
        """The goal that `robot`, alive but left out of a round, keeps from it (-1: none): the one its
        task state says it drives to. A round of robots that wrongly suspect each other (a robot woke
        from a stop while its peers had left it out) must not send two robots to one goal."""
        task = self.tasks.get(robot)
        return task.goal if task is not None and task.phase == "to_goal" else -1

    def kept_dock(self, robot: int) -> int:
        """The dock that `robot`, left out of a round, keeps from it, so that no member is sent where it
        stands or will stand. Its task state names the dock it is on (home), is driving to, was driving
        to when it stopped for good or died (it may be nearly there, or there: its agent can vanish
        before its last task state is heard), or waits by. Driving to a goal, it is bound for its plan's
        dock; dead on the way to a goal, it stands somewhere past the dock it set out from: the one it
        was last home on, or its own (dock k is robot k's start, by default). One not heard from keeps
        its own. One dock each: the members are always left as many as they need."""
        task = self.tasks.get(robot)
        if task is None:
            return robot
        if task.phase != "to_goal":
            return self._dock_of(task)
        return (self.bound if robot in self.live else self.last_home).get(robot, robot)

    def _dock_of(self, task: TaskState) -> int:
        """The dock a task state's target is (the nearest: the target went over the wire)."""
        return int(np.argmin(np.hypot(*(self.homes - (task.target_x, task.target_y)).T)))

    def needs_round(self, view: View) -> bool:
        if self.plan is None or self.plan_view is None:
            return True
        if set(view.members) != set(self.plan_view.members) or view.generation != self.plan_view.generation:
            return True
        if view == self.plan_view:
            return False
        if any(k in view.taken for r, (_, k) in self.plan.items() if r in view.members):
            return True  # a robot left out keeps a member's dock (its task state was heard late)
        held = {g for r, (g, _) in self.plan.items() if r in view.members and g in view.open_goals}
        free = any(r not in self.plan or self.plan[r][0] not in view.open_goals for r in view.members)
        return free and bool(set(view.open_goals) - held)

    def poll(self, state: Sequence[float], start: bool = True) -> tuple[AllocMessage | None, Assignment | None]:
        """What to send, and a newly agreed assignment if there is one. `state` is (x, y, yaw, soc).
        Without `start` no new round is begun (an agent on its way out only ends the one under way)."""
        now = time.monotonic()
        frontier = self.frontier() if self.frontier is not None else None
        if self.frontier is not None and frontier is None:
            return None, None  # exploring, and the map is not in yet: there is nothing to share out
        view = self.view(now, frontier)
        rnd = self.consensus.round
        if self.woke_at is not None:
            since, alone = now - self.woke_at, not self.live - {self.robot}
            if since < WAKE_SETTLE_S or (alone and since < REJOIN_S):
                if start:
                    return None, None  # woken, and its peers not heard yet: wait for the links to come back
            else:
                self.woke_at = None
        if start and self.robot in view.members and (rnd is None or rnd.view != view):
            pending = self.consensus.pending(view)
            if pending is not None or self.needs_round(view):
                self.consensus.start(view, state, now, pending or 0)
            elif self._stalled(rnd):
                self.consensus.abandon()
        self._report_missing(now)
        msg = self.consensus.poll(now)
        rnd = self.consensus.round
        fresh = None
        if rnd is not None and rnd.agreed is not None and rnd is not self._taken:
            self._taken = rnd
            assert rnd.agreed_at is not None  # set with `agreed`
            self.plan, self.plan_view, fresh = rnd.agreed, rnd.view, rnd.agreed
            self.bound.update({r: k for r, (_, k) in rnd.agreed.items()})
            self.rounds.append(
                {
                    "members": list(rnd.view.members),
                    "open_goals": len(rnd.view.open_goals),
                    "attempts": rnd.attempt + 1,
                    "agreed_ms": round((rnd.agreed_at - rnd.started) * 1e3, 2),
                    "started_at": rnd.started,
                    "agreed_at": rnd.agreed_at,
                    "assignment": {str(r): list(a) for r, a in rnd.agreed.items()},
                }
            )
        return msg, fresh

    def _stalled(self, rnd: Round | None) -> bool:
        """`rnd`, unagreed, waits on a member now left out: called while no new round is needed (the
        view without the suspect is the agreed plan's: it had rejoined, and is slow again), it would
        stay under way for good, the agent polling it every few ms."""
        return rnd is not None and rnd.agreed is None and bool(self.consensus.waiting_for() & set(self.suspects))

    def _report_missing(self, now: float) -> None:
        """Leave out the members overdue in the round under way; warn once per robot and round."""
        missing = self.consensus.missing(now)
        if not missing:
            return
        rnd = self.consensus.round
        if self._warned_in is not rnd:
            self._warned_in, self._warned = rnd, set()
        for r in sorted(missing - self._warned):
            log.warning("robot %d: robot %d did not answer in the allocation round: leaving it out", self.robot, r)
        self._warned |= missing
        for r in missing:
            self.suspects[r] = now + self.suspect_for

    @property
    def team_follows(self) -> bool:
        """Every robot of the agreed plan follows it (its task state has said so): the round is over
        for all of them, not only for this agent."""
        return self.plan is not None and set(self.plan) <= self.following | {self.robot}

    @property
    def busy(self) -> bool:
        """A round is under way: the agent should poll often."""
        rnd = self.consensus.round
        return rnd is not None and rnd.agreed is None
