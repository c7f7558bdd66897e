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
V_MAX = 0.5  # m/s, forward
#: m/s, backwards: our cap, well under what the P3-DX can (its lidar does not see behind it). Only
#: the safety shield backs up, out of a place where the robot can no longer turn (`agents.shield`).
V_REVERSE = 0.2
OMEGA_MAX = 1.0  # rad/s
#: Radius of the circle around the footprint: what turning in place sweeps.
ROBOT_RADIUS = math.hypot(ROBOT_LENGTH, ROBOT_WIDTH) / 2
DT = 0.1  # s, the control tick
#: Acceleration limits of the P3-DX's controller, its ARCOS firmware defaults (Pioneer 3 Operations
#: Manual, MobileRobots 2006, the FLASH parameters TransAccel/TransDecel 300 mm/s², RotAccel/RotDecel
#: 100 °/s²). The realistic world approaches a commanded velocity at these rates; the shield predicts
#: its braking with them. From full speed, the robot needs 1.7 s and 0.42 m to stop.
ACCEL_MAX = 0.3  # m/s², speeding up
DECEL_MAX = 0.3  # m/s², slowing down
ALPHA_MAX = math.radians(100.0)  # rad/s², turn rate up and down
WHEEL_TRACK = 0.33  # m between the P3-DX's drive wheels (what the wheel odometry turns on)


@dataclass(frozen=True)
class Ramp:
    """How fast a robot's velocities may change: m/s² speeding up and slowing down, rad/s² turning."""

    accel: float = ACCEL_MAX
    decel: float = DECEL_MAX
    alpha: float = ALPHA_MAX

    def step(self, v: float, omega: float, v_cmd: float, omega_cmd: float, dt: float) -> tuple[float, float]:
        """The velocities `dt` later, on the way from (v, omega) to the command."""
        return approach(v, v_cmd, self.accel, self.decel, dt), approach(omega, omega_cmd, self.alpha, self.alpha, dt)


LIDAR_RAYS = 180
LIDAR_FOV = math.pi
LIDAR_RANGE = 5.0
LIDAR_HEIGHT = 0.2
#: The lidar's errors, from the SICK LMS200's datasheet (the P3-DX's classic lidar; mm mode, ranges up
#: to 8 m): systematic ±15 mm, statistical 5 mm (1σ). The realistic world reads with them
#: (`world.sensors`).
LIDAR_BIAS = 0.015
LIDAR_SIGMA = 0.005
#: How much nearer than it reads the shield takes a return: two standard deviations. Measured with the
#: reckless driver of tests/test_shield.py (realistic world, 16 arenas, before the shield backed up):
#: 0 collisions at 10 mm, 15 mm and 20 mm, 1 in 8 arenas at 0. The full 25 mm (bias and 2σ) trapped
#: a robot between a box's corner and a wall (exploring, seed 0), before it could back up.
LIDAR_ERROR = 2 * LIDAR_SIGMA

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


def approach(current: float, target: float, up: float, down: float, dt: float) -> float:
    """The velocity one tick of `dt` later, moving from `current` toward `target` at most `up` per
    second while its magnitude grows and `down` while it shrinks (a motor controller's ramp)."""
    step = target - current
    limit = (up if abs(target) > abs(current) and target * current >= 0 else down) * dt
    return current + max(-limit, min(limit, step))


def wrap_angle(a: float) -> float:
    """The angle in [-pi, pi)."""
    return (a + math.pi) % (2 * math.pi) - math.pi
