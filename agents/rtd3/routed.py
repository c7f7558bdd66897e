"""The route planner in the evaluation envs, as the agents use it: the robot maps its own scans and
is fed its route's next waypoint instead of the far goal (`agents.planner`).

The envs give the true pose (localization is not the policy's problem there: `agents.rtd3.env`), so
the map is fused at it; in the realistic world the scans it fuses are the noisy ones. What the robot
sees is its map: nothing of the layout is given to it.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import replace

from agents.mapper import SCAN_EVERY
from agents.observation import LIDAR, Observation, goal_polar
from agents.planner import RoutePlanner
from mapping.grid import GridSpec, LocalGrid

Pose = tuple[float, float, float]


class Routed:
    """`raw()` (an observation of the true goal) with the goal replaced by the route's waypoint; one
    per robot and episode (it keeps the robot's map and route). `pose()`: the robot's true pose."""

    def __init__(self, raw: Callable[[], Observation], pose: Callable[[], Pose], arena: float) -> None:
        self.raw, self.pose = raw, pose
        grid = GridSpec.for_arena(arena)
        self.map = LocalGrid(grid)
        self.planner = RoutePlanner(grid)
        self.tick = 0

    def __call__(self) -> Observation:
        obs, (x, y, yaw) = self.raw(), self.pose()
        if self.tick % SCAN_EVERY == 0 and obs.ranges is not None:
            self.map.integrate(x, y, yaw, obs.ranges, obs.angle_min, obs.angle_increment, LIDAR.range_max)
        heading = yaw + obs.goal_angle
        goal = (x + obs.goal_distance * math.cos(heading), y + obs.goal_distance * math.sin(heading))
        wx, wy, left = self.planner.waypoint(self.tick, x, y, goal, lambda: self.map.logodds)
        self.tick += 1
        return replace(obs, goal_distance=left, goal_angle=goal_polar(x, y, yaw, wx, wy)[1])
