"""What a navigation policy sees: 30 lidar sector minima over 180° plus the goal and the robot's speed.

This is the one code path from raw sensor values to a policy input, used by the agent process, the
training environments and the stand-alone `agents.policy_api`. Pure NumPy.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from base.platform import LIDAR_RANGE, OMEGA_MAX, V_MAX, wrap_angle

SECTORS = 30
GOAL_SCALE = 10.0  # goal distances are divided by this (m): the default arena's side


#: A reading this short is inside the robot's own body (its lidar sits at the centre of a 0.25 m
#: radius): a lidar that reads so on most rays is broken, not looking at a wall.
BLIND_RANGE = 0.05


def blind(ranges: np.ndarray | tuple[float, ...]) -> bool:
    """True when most readings are impossible (non-finite or inside the robot): do not drive on them."""
    r = np.asarray(ranges, dtype=np.float64)
    bad = ~np.isfinite(r) | (r < BLIND_RANGE)
    return bool(bad.mean() > 0.5)


def sector_minima(ranges: np.ndarray, sectors: int = SECTORS) -> np.ndarray:
    """Minimum range in each of `sectors` equal sectors, right (-90°) to left (+90°).

    Non-finite readings (a broken sensor) count as 0 m: the policy must see them as danger.
    """
    r = np.nan_to_num(np.asarray(ranges, dtype=np.float64), nan=0.0, posinf=0.0, neginf=0.0)
    if r.size % sectors:
        raise ValueError(f"{r.size} lidar rays do not split into {sectors} equal sectors")
    return r.reshape(sectors, -1).min(axis=1)


def sector_angles(sectors: int = SECTORS, fov: float = math.pi) -> np.ndarray:
    """Centre angle of each sector relative to the heading (rad), right to left."""
    width = fov / sectors
    return -fov / 2 + width / 2 + width * np.arange(sectors)


@dataclass(frozen=True)
class Observation:
    """The policy input in SI units; `vector()` is the normalised 34-value array."""

    sectors: np.ndarray  # (30,) metres
    goal_distance: float  # metres
    goal_angle: float  # radians, relative to the heading, positive to the left
    v: float  # m/s
    omega: float  # rad/s
    ranges: np.ndarray | None = None  # the raw ranges it was reduced from (the safety shield's input)

    @classmethod
    def from_raw(
        cls, ranges: np.ndarray | Sequence[float], goal_distance: float, goal_angle: float, v: float, omega: float
    ) -> Observation:
        raw = np.asarray(ranges, dtype=np.float64)
        return cls(sector_minima(raw), float(goal_distance), float(goal_angle), float(v), float(omega), raw)

    def vector(self) -> np.ndarray:
        return np.concatenate(
            [
                np.clip(self.sectors / LIDAR_RANGE, 0.0, 1.0),
                [
                    min(self.goal_distance / GOAL_SCALE, 1.0),
                    self.goal_angle / math.pi,
                    self.v / V_MAX,
                    self.omega / OMEGA_MAX,
                ],
            ]
        ).astype(np.float32)


def goal_polar(x: float, y: float, yaw: float, gx: float, gy: float) -> tuple[float, float]:
    """Distance and heading-relative angle from pose (x, y, yaw) to the point (gx, gy)."""
    dx, dy = gx - x, gy - y
    angle = math.atan2(dy, dx) - yaw
    return math.hypot(dx, dy), wrap_angle(angle)
