"""A route on the robot's own map: the policy is fed the next waypoint instead of the far goal.

The actor is reactive: it sees 5 m of lidar over its front half and the goal's bearing, so a dead
end or a pocket that opens toward the goal draws it in, and a forward-only robot then times out
there. Real stacks pair such a local controller with a route planned on the robot's map; so does
this. The map is the one the robot builds from its own scans (and, exploring, its peers'), cells
never seen counted free: the route is optimistic, and is planned again as the map shows it blocked.

The route is the cheapest chain of cells whose centres keep `RADIUS` from every cell the map says is
occupied (`mapping.paths`), costlier near obstacles, so that it runs down the middle of a passage.
The waypoint is the route's point `LOOKAHEAD` ahead of the robot, drawn nearer while the straight
line to it would pass an obstacle; where the map shows nothing in the way to the goal itself, the
waypoint is the goal, and the robot drives as it would without a route: the route's bends round the
costlier cells near obstacles turned the robot while it drove, which its localization takes worse
than a turn on the spot (goals, 2 robots, seed 4: map IoU 0.71 against 0.88 without a route). The policy's observation is unchanged: the goal's bearing is the
waypoint's, its distance what is left of the route (so that the actor does not slow down for a
waypoint as if for the goal, and `agents.turn_first` sees a new leg only when the goal changes).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from base.platform import ROBOT_WIDTH
from mapping.grid import CELL, GridSpec, known_occupied
from mapping.paths import clearance, in_sight, shortest_path

#: m the centre keeps from occupied cells: the box's half-width and a cell (a cell's centre lies up to
#: half a cell from the surface it marks; the shield keeps its own margin on the lidar's returns).
RADIUS = ROBOT_WIDTH / 2 + CELL
#: ...and where no route keeps that, the half-width less a cell: a passage that the coarse map makes
#: look a little narrower than it is (the dense level's narrowest are the width + 10 cm).
TIGHT_RADIUS = ROBOT_WIDTH / 2 - CELL
PREFER = 0.6  # m: cells nearer an obstacle than this cost more...
NEAR_COST = 3.0  # ...up to this many times their length more, at the obstacle
LOOKAHEAD = 1.0  # m along the route to the waypoint: two seconds at top speed
REPLAN_TICKS = 10  # the route is checked against the map once a second of sim time
OFF_ROUTE = 0.5  # m: a robot further than this from its route (pushed by the shield) plans again
FREE_AROUND = 0.3  # m round the robot and the goal in which any cell not occupied may be passed


class RoutePlanner:
    """One robot's route (it keeps state): `waypoint(tick, x, y, goal, logodds)` each tick, with
    `logodds()` the robot's map (asked for only when the route is checked)."""

    def __init__(self, grid: GridSpec) -> None:
        self.grid = grid
        self.xs, self.ys = grid.centres()
        self.route: np.ndarray | None = None  # (N, 2) cell centres, robot to goal
        self.clear = np.ones(grid.shape, dtype=bool)  # cells a line to the waypoint may cross (last check)
        self.open = np.ones(grid.shape, dtype=bool)  # ...and a line straight to the goal
        self.goal: tuple[float, float] | None = None
        self.along = 0  # index on the route the robot has come to
        self.checked = -REPLAN_TICKS  # tick of the last check against the map
        self.plans = 0  # routes planned (a count for the logs and tests)

    def waypoint(
        self, tick: int, x: float, y: float, goal: tuple[float, float], logodds: Callable[[], np.ndarray]
    ) -> tuple[float, float, float]:
        """(x, y) of the point to drive for, and the distance left to the goal along the route; the
        goal itself and its straight-line distance where the map offers no route."""
        if self.goal is None or math.dist(goal, self.goal) > CELL:
            self.goal, self.route, self.checked = goal, None, -REPLAN_TICKS
        if tick - self.checked >= REPLAN_TICKS:
            self.checked = tick
            self.check(x, y, logodds())
        if self.route is None or self.in_sight(x, y, *goal, self.open):
            return goal[0], goal[1], math.dist((x, y), goal)
        return self.pursue(x, y)

    def check(self, x: float, y: float, logodds: np.ndarray) -> None:
        """Plan again if there is no route, the robot has left it, or the map now blocks it."""
        occupied = known_occupied(logodds)
        room = clearance(occupied, self.grid.resolution)
        self.clear, self.open = room > TIGHT_RADIUS, room > RADIUS
        if self.route is not None:
            ahead = self.route[self.along :]
            apart = np.hypot(ahead[:, 0] - x, ahead[:, 1] - y)
            far = apart > FREE_AROUND
            rows, cols = self.grid.cell_of(ahead[far, 0], ahead[far, 1])
            if apart.min() <= OFF_ROUTE and not np.any(room[rows, cols] <= TIGHT_RADIUS):
                return
        self.route = self.plan(x, y, room, occupied)
        self.along = 0

    def plan(self, x: float, y: float, room: np.ndarray, occupied: np.ndarray) -> np.ndarray | None:
        assert self.goal is not None
        start = self.cell(x, y)
        end = self.cell(*self.goal)
        near_ends = (np.hypot(self.xs - x, self.ys - y) <= FREE_AROUND) | (
            np.hypot(self.xs - self.goal[0], self.ys - self.goal[1]) <= FREE_AROUND
        )
        extra = NEAR_COST * np.clip(PREFER - room, 0.0, None) / PREFER
        for radius in (RADIUS, TIGHT_RADIUS):
            cells = shortest_path((room > radius) | (near_ends & ~occupied), start, end, extra)
            if cells is not None:
                self.plans += 1
                rc = np.asarray(cells)
                return np.stack([self.xs[rc[:, 0], rc[:, 1]], self.ys[rc[:, 0], rc[:, 1]]], axis=1)
        return None

    def pursue(self, x: float, y: float) -> tuple[float, float, float]:
        """The waypoint `LOOKAHEAD` on from the route's point nearest the robot (searched ahead of
        where it was, so that a route that doubles back is not cut short)."""
        assert self.route is not None
        route = self.route
        window = route[self.along : self.along + int(4 * LOOKAHEAD / CELL)]
        self.along += int(np.argmin(np.hypot(window[:, 0] - x, window[:, 1] - y)))
        steps = np.hypot(*np.diff(route[self.along :], axis=0).T)
        walked = np.concatenate([[0.0], np.cumsum(steps)])
        k = self.along + int(np.searchsorted(walked, LOOKAHEAD))
        k = min(k, len(route) - 1)
        while k > self.along + 1 and not self.in_sight(x, y, float(route[k, 0]), float(route[k, 1]), self.clear):
            k -= 1
        wx, wy = route[k]
        return float(wx), float(wy), math.dist((x, y), (wx, wy)) + float(walked[-1] - walked[k - self.along])

    def in_sight(self, x: float, y: float, wx: float, wy: float, clear: np.ndarray) -> bool:
        """Whether the straight line to (wx, wy) crosses only `clear` cells, from `FREE_AROUND` on."""
        d = math.dist((x, y), (wx, wy))
        if d <= FREE_AROUND:
            return True
        f = FREE_AROUND / d
        near, far = self.cell(x + f * (wx - x), y + f * (wy - y)), self.cell(wx, wy)
        return in_sight(clear, np.array(near, dtype=float), np.array(far, dtype=float))

    def cell(self, x: float, y: float) -> tuple[int, int]:
        rows, cols = self.grid.cell_of(np.array([x]), np.array([y]))
        return int(np.clip(rows[0], 0, self.grid.height - 1)), int(np.clip(cols[0], 0, self.grid.width - 1))
