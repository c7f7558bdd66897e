"""Which claims of goals reached to believe: a robot's claim, borne out by the goal's beacon.

A robot says which goals it has reached in its task states (`goals_reached`); its keys, in hostile
hands (stolen credentials), can say anything, and a goal that its peers count as reached is never
visited. Each mission goal has a beacon (`GoalBeacon`, from the world) that says which robot came
within reach of it. A claim counts once the beacon has seen the claimer there, whichever of the two
is heard first. Exploring, the goals are frontier points of the agents' own making, which no beacon
marks: there a claim is believed as it stands.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Iterable


class GoalClaims:
    """Claims and beacon sightings per robot; `confirmed` goals are those of both."""

    def __init__(self, beacons: bool = True) -> None:
        self.beacons = beacons
        self.claimed: dict[int, set[int]] = defaultdict(set)
        self.seen: dict[int, set[int]] = defaultdict(set)  # robot -> goals a beacon saw it at
        self.confirmed: set[int] = set()

    def claim(self, robot: int, goals: Iterable[int]) -> set[int]:
        """Robot `robot` says it reached `goals`: the goals this confirms for the first time."""
        self.claimed[robot].update(goals)
        return self._confirm(robot)

    def sighting(self, robot: int, goal: int) -> set[int]:
        """Goal `goal`'s beacon saw robot `robot`: the goals this confirms for the first time."""
        self.seen[robot].add(goal)
        return self._confirm(robot)

    def _confirm(self, robot: int) -> set[int]:
        held = self.claimed[robot] & self.seen[robot] if self.beacons else set(self.claimed[robot])
        new = held - self.confirmed
        self.confirmed |= new
        return new

    def unconfirmed(self) -> dict[str, list[int]]:
        """Robot -> the goals it claimed that no beacon bore out (JSON-ready; empty when all hold)."""
        return {
            str(r): sorted(gs - self.seen[r])
            for r, gs in sorted(self.claimed.items())
            if self.beacons and gs - self.seen[r]
        }
