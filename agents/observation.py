"""What a navigation policy sees: 30 lidar sector minima over 180° plus the goal and the robot's speed.

This is the one code path from raw sensor values to a policy input, used by the agent process, the
training environments and the stand-alone `agents.policy_api`. Pure NumPy.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from base.platform import LIDAR_RANGE, OMEGA_MAX, V_MAX, LidarGeometry, wrap_angle

if TYPE_CHECKING:
    from protocol.messages import LidarScan

LIDAR = LidarGeometry()  # the platform's lidar: the geometry of ranges that come without their own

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
class Peer:
    """Another robot as this one believes it to be now, in this robot's frame (x ahead, y to the
    left), with its own velocities (v along its heading, omega): from the pose estimates it sends."""

    x: float
    y: float
    yaw: float
    v: float
    omega: float


@dataclass(frozen=True)
class Observation:
    """The policy input in SI units; `vector()` is the normalised 34-value array."""

    sectors: np.ndarray  # (30,) metres
    goal_distance: float  # metres
    goal_angle: float  # radians, relative to the heading, positive to the left
    v: float  # m/s
    omega: float  # rad/s
    ranges: np.ndarray | None = None  # the raw ranges it was reduced from (the safety shield's input)
    angle_min: float = LIDAR.angle_min  # rad: the first ray's direction, relative to the heading
    angle_increment: float = LIDAR.increment  # rad between rays
    peers: tuple[Peer, ...] = ()  # the robots near, whether the lidar sees them or not (the shield's)

    @classmethod
    def from_raw(
        cls,
        ranges: np.ndarray | Sequence[float],
        goal_distance: float,
        goal_angle: float,
        v: float,
        omega: float,
        angle_min: float = LIDAR.angle_min,
        angle_increment: float = LIDAR.increment,
        peers: tuple[Peer, ...] = (),
    ) -> Observation:
        """From raw ranges over the ray directions `angle_min` + i `angle_increment` (default: the
        platform's 180° lidar)."""
        raw = np.asarray(ranges, dtype=np.float64)
        return cls(
            sector_minima(raw), float(goal_distance), float(goal_angle), float(v), float(omega), raw,
            float(angle_min), float(angle_increment), peers,
        )  # fmt: skip

    @classmethod
    def from_scan(
        cls,
        scan: LidarScan,
        goal_distance: float,
        goal_angle: float,
        v: float,
        omega: float,
        peers: tuple[Peer, ...] = (),
    ) -> Observation:
        """From a scan as the world sent it, with the scan's own ray geometry."""
        return cls.from_raw(
            scan.ranges, goal_distance, goal_angle, v, omega, scan.angle_min, scan.angle_increment, peers
        )

    def ray_angles(self) -> np.ndarray:
        """The direction of each raw range (rad, relative to the heading)."""
        if self.ranges is None:
            raise ValueError("no raw ranges: build the observation with Observation.from_raw or from_scan")
        return self.angle_min + self.angle_increment * np.arange(self.ranges.size)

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


#: The one controller interface: what to command (v m/s, omega rad/s) on this tick's observation.
#: The agents' stack of them is `agents.controller.navigation`.
Controller = Callable[[Observation], tuple[float, float]]


def goal_polar(x: float, y: float, yaw: float, gx: float, gy: float) -> tuple[float, float]:
    """Distance and heading-relative angle from pose (x, y, yaw) to the point (gx, gy)."""
    dx, dy = gx - x, gy - y
    angle = math.atan2(dy, dx) - yaw
    return math.hypot(dx, dy), wrap_angle(angle)
