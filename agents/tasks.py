"""An agent's mission: visit its goals in order, then drive home and stay there.

Goals come from the mission's fixed assignment, or from the allocation rounds (`assign`); until the
first round is agreed the robot is `waiting` where it stands.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from protocol.messages import MissionSpec


@dataclass
class TaskFollower:
    """Which point the robot is heading for, and what it has done so far."""

    goals: list[tuple[int, float, float]]        # (goal id, x, y), in visiting order
    home: tuple[float, float]
    radius: float = 0.3
    reached: list[int] = field(default_factory=list)
    phase: str = "to_goal"

    @classmethod
    def for_robot(cls, spec: MissionSpec, robot: int, allocated: bool = False) -> TaskFollower:
        """The robot's tasks: its goals in the mission's assignment, or (`allocated`) none until a
        round assigns them."""
        home = spec.homes[robot]
        if allocated:
            return cls([], (home.x, home.y), spec.goal_radius, phase="waiting")
        ids = [g for g, r in enumerate(spec.assignment) if r == robot] if spec.assignment else []
        return cls([(g, spec.goals[g].x, spec.goals[g].y) for g in ids], (home.x, home.y), spec.goal_radius,
                   phase="to_goal" if ids else "to_home")

    def assign(self, goals: list[tuple[int, float, float]], home: tuple[float, float] | None = None) -> None:
        """Replace the goals still to visit and maybe the dock (a new allocation); reached goals stay
        reached. A robot that has given up (`stopped`) stays stopped."""
        if self.phase == "stopped":
            return
        self.goals = [g for g in goals if g[0] not in self.reached]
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

    def stop(self) -> None:
        """Give up where the robot is (an empty battery); a stop short of home leaves it stranded."""
        if self.phase != "home":
            self.phase = "stopped"

    def update(self, x: float, y: float) -> bool:
        """Advance on arrival at the current target; True when the phase changed."""
        if self.phase in ("waiting", "home", "stopped"):
            return False
        goal, tx, ty = self.target
        if math.hypot(tx - x, ty - y) > self.radius:
            return False
        if self.phase == "to_goal":
            self.reached.append(goal)
            self.goals.pop(0)
            self.phase = "to_goal" if self.goals else "to_home"
        else:
            self.phase = "home"
        return True
