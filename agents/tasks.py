"""An agent's mission: visit its goals in order, then drive home and stay there.

Goals come from the mission's fixed assignment, or from the allocation rounds (`assign`); until the
first round is agreed the robot is `waiting` where it stands. With `give_up_s` (exploration, whose
goals are guesses from a map still being made) a goal that the robot has not come closer to for that
long is dropped: a frontier behind obstacles is not worth a robot stuck in front of them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from protocol.messages import MissionSpec


@dataclass
class TaskFollower:
    """Which point the robot is heading for, and what it has done so far."""

    goals: list[tuple[int, float, float]]  # (goal id, x, y), in visiting order
    home: tuple[float, float]
    radius: float = 0.3
    reached: list[int] = field(default_factory=list)
    phase: str = "to_goal"
    give_up_s: float | None = None
    dropped: list[int] = field(default_factory=list)
    _closest: tuple[float, float] = (math.inf, 0.0)  # (closest distance to the goal so far, since when)

    @classmethod
    def for_robot(cls, spec: MissionSpec, robot: int, allocated: bool = False) -> TaskFollower:
        """The robot's tasks: its goals in the mission's assignment, or (`allocated`) none until a
        round assigns them."""
        home = spec.homes[robot]
        if allocated:
            return cls([], (home.x, home.y), spec.goal_radius, phase="waiting")
        ids = [g for g, r in enumerate(spec.assignment) if r == robot] if spec.assignment else []
        return cls(
            [(g, spec.goals[g].x, spec.goals[g].y) for g in ids],
            (home.x, home.y),
            spec.goal_radius,
            phase="to_goal" if ids else "to_home",
        )

    def assign(self, goals: list[tuple[int, float, float]], home: tuple[float, float] | None = None) -> None:
        """Replace the goals still to visit and maybe the dock (a new allocation); reached goals stay
        reached. A robot that has given up (`stopped`) stays stopped."""
        if self.phase == "stopped":
            return
        goals = [g for g in goals if g[0] not in self.reached]
        if goals[:1] != self.goals[:1]:
            self._closest = (math.inf, 0.0)
        self.goals = goals
        if home is not None and home != self.home:
            self.home, self.phase = home, "to_home"
        if self.goals:
            self.phase = "to_goal"
        elif self.phase != "home":
            self.phase = "to_home"

    @property
    def target(self) -> tuple[int, float, float]:
        """(goal id or -1 for home, x, y) of the point to drive to now."""
        if self.phase == "to_goal":
            return self.goals[0]
        return -1, *self.home  # waiting, heading home, home, or stopped: home is the point that matters

    def wait(self) -> None:
        """Hold still until the next allocation (`assign`): the plan this robot followed may have been
        shared out again while it could not hear (its process was stopped). Home or stopped, it stays so."""
        if self.phase in ("to_goal", "to_home"):
            self.phase = "waiting"

    def stop(self) -> None:
        """Give up where the robot is (an empty battery); a stop short of home leaves it stranded."""
        if self.phase != "home":
            self.phase = "stopped"

    def update(self, x: float, y: float, stamp: float = 0.0) -> bool:
        """Advance on arrival at the current target (or on giving it up); True when the phase changed."""
        if self.phase in ("waiting", "home", "stopped"):
            return False
        goal, tx, ty = self.target
        distance = math.hypot(tx - x, ty - y)
        if distance > self.radius:
            return self.phase == "to_goal" and self._no_progress(distance, stamp)
        if self.phase == "to_goal":
            self.reached.append(goal)
            self.goals.pop(0)
            self.phase = "to_goal" if self.goals else "to_home"
        else:
            self.phase = "home"
        return True

    def _no_progress(self, distance: float, stamp: float, step: float = 0.25) -> bool:
        """Drop the current goal if the robot has not come `step` closer to it for `give_up_s`."""
        if self.give_up_s is None:
            return False
        closest, since = self._closest
        if distance < closest - step or closest == math.inf:
            self._closest = (distance, stamp)
            return False
        if stamp - since < self.give_up_s:
            return False
        self.dropped.append(self.goals.pop(0)[0])
        self._closest = (math.inf, 0.0)
        self.phase = "to_goal" if self.goals else "to_home"
        return True
