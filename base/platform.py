"""The robot platform (a Pioneer P3-DX footprint and limits, its 180° lidar, the control tick) and the
arena's walls. Pure data, in the base layer: the world builds from these numbers, and agents, the
allocator, the maps and the logs use them without PyBullet.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

ROBOT_LENGTH = 0.455  # m, P3-DX
ROBOT_WIDTH = 0.381  # m, P3-DX
ROBOT_HEIGHT = 0.3  # m (the lidar sits at LIDAR_HEIGHT inside it)
V_MAX = 0.5  # m/s, forward only
OMEGA_MAX = 1.0  # rad/s
#: Radius of the circle around the footprint: what turning in place sweeps.
ROBOT_RADIUS = math.hypot(ROBOT_LENGTH, ROBOT_WIDTH) / 2
DT = 0.1  # s, the control tick

LIDAR_RAYS = 180
LIDAR_FOV = math.pi
LIDAR_RANGE = 5.0
LIDAR_HEIGHT = 0.2

WALL_THICKNESS = 0.1  # m, the arena's walls
WALL_MARGIN = 0.7  # m, how close to a wall a start, goal or home may lie


@dataclass(frozen=True)
class LidarGeometry:
    """Ray directions of the 180° lidar, from the robot's right (-90°) to its left (+90°)."""

    rays: int = LIDAR_RAYS
    fov: float = LIDAR_FOV
    range_max: float = LIDAR_RANGE

    @property
    def increment(self) -> float:
        return self.fov / self.rays

    @property
    def angle_min(self) -> float:
        return -self.fov / 2 + self.increment / 2

    def angles(self) -> np.ndarray:
        return self.angle_min + self.increment * np.arange(self.rays)


def wrap_angle(a: float) -> float:
    """The angle in [-pi, pi)."""
    return (a + math.pi) % (2 * math.pi) - math.pi
