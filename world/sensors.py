"""The realistic world's sensor errors: a noisy lidar and wheel odometry that drifts (pure NumPy).

The lidar's figures are the SICK LMS200's (the P3-DX's classic lidar), the odometry's are our own;
`Realism` names each one's source. Every draw comes from a generator seeded by the mission seed and the
robot, so a lockstep run is reproducible and one robot's draws do not depend on the others'.

Drift of the odometry with the defaults, measured in the world core (`World`, an open arena, robot
0 driving 20 m at 0.5 m/s, mission seeds 0-49; mean and worst): on a circle of 2 m radius, path
length off by 0.7 % (2.2 %), heading by 0.48 °/m (1.2 °/m), position by 1.9 % (4.5 %) of the
distance; in a straight line, path length off by 0.7 % (2.2 %), heading by 0.37 °/m (0.96 °/m),
position by 6.3 % (18 %): the left/right wheel difference turns the estimate, and a heading error
grows into a lateral one; the tyre scale error sets the length error.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from base.platform import LIDAR_BIAS, LIDAR_SIGMA, WHEEL_TRACK, wrap_angle

#: `--world`: the realistic world (the errors below, and the P3-DX's acceleration limits) or the ideal
#: one (exact lidar, the true pose as odometry, a commanded velocity reached in one tick).
WORLD_MODELS = ("realistic", "ideal")
_LIDAR, _ODOMETRY = 0x1D4, 0x0D0  # tags of the generators' streams, per robot


@dataclass(frozen=True)
class Realism:
    """The error figures of the realistic world, and the seed of all its draws."""

    seed: int = 0
    #: SICK LMS200 datasheet (`base.platform`): statistical error 5 mm (1 sigma) ...
    lidar_sigma: float = LIDAR_SIGMA  # m, Gaussian, per ray and scan
    #: ... and systematic error ±15 mm: a range offset per robot, drawn once in ±lidar_bias.
    lidar_bias: float = LIDAR_BIAS  # m
    #: Our own figure, not the datasheet's: returns lost on dark or glancing surfaces (read range_max).
    lidar_dropout: float = 0.01  # probability per ray and scan
    #: Our figure: the tyres' mean diameter off (common-mode wheel scale error, sigma), per robot, as
    #: worn or unevenly inflated pneumatic tyres are.
    odom_scale_sigma: float = 0.01
    #: Our figure: left against right wheel diameter (differential scale error, sigma), per robot:
    #: unequal wheel diameters, a dominant systematic odometry error in Borenstein and Feng's UMBmark (1996).
    odom_diff_sigma: float = 0.0025
    #: Our figure: slip and encoder quantisation, per tick sigma = odom_noise * sqrt(wheel travel in m),
    #: a random walk whose variance grows with distance (3 mm per wheel over a metre).
    odom_noise: float = 0.003

    def rng(self, robot: int, stream: int) -> np.random.Generator:
        """Robot `robot`'s own generator for one kind of draw."""
        return np.random.default_rng([self.seed, robot, stream])


def realism_for(world_model: str, seed: int) -> Realism | None:
    """The `Realism` of a `--world` choice (None: the ideal world), seeded by the mission seed."""
    if world_model not in WORLD_MODELS:
        raise ValueError(f"world model must be one of {WORLD_MODELS}, not {world_model!r}")
    return Realism(seed=seed) if world_model == "realistic" else None


class NoisyLidar:
    """One robot's lidar: its exact ranges with a fixed offset, Gaussian noise and lost returns."""

    def __init__(self, realism: Realism, robot: int, range_max: float) -> None:
        self.realism, self.range_max = realism, range_max
        self._rng = realism.rng(robot, _LIDAR)
        self.bias = float(self._rng.uniform(-realism.lidar_bias, realism.lidar_bias))

    def read(self, exact: np.ndarray) -> np.ndarray:
        """One scan from `exact` ranges (range_max where nothing is hit); each call is a new scan."""
        noisy = exact + self.bias + self._rng.normal(0.0, self.realism.lidar_sigma, exact.shape)
        lost = (self._rng.random(exact.shape) < self.realism.lidar_dropout) | (exact >= self.range_max)
        return np.where(lost, self.range_max, np.clip(noisy, 0.0, self.range_max))


@dataclass(frozen=True)
class OdometryReading:
    """Pose in the map frame and body velocities, as a robot's wheel odometry reports them."""

    x: float
    y: float
    yaw: float
    v: float
    omega: float


class WheelOdometry:
    """One robot's dead reckoning from the travel of its two wheels, each with a scale error (drawn
    once) and noise (per tick). It starts where the robot really is (robots start at known docks)."""

    def __init__(self, realism: Realism, robot: int, x: float, y: float, yaw: float) -> None:
        self.realism = realism
        self._rng = realism.rng(robot, _ODOMETRY)
        scale = self._rng.normal(0.0, realism.odom_scale_sigma)
        diff = self._rng.normal(0.0, realism.odom_diff_sigma)
        self.left_scale, self.right_scale = 1.0 + scale - diff / 2, 1.0 + scale + diff / 2
        self.reset(x, y, yaw)

    def reset(self, x: float, y: float, yaw: float) -> None:
        """Put the estimate at a known pose (a dock, a training reset), standing still."""
        self.reading = OdometryReading(x, y, yaw, 0.0, 0.0)

    def update(self, old: tuple[float, float, float], new: tuple[float, float, float], dt: float) -> OdometryReading:
        """Integrate one tick in which the robot really moved from pose `old` to `new` (x, y, yaw)."""
        turn = wrap_angle(new[2] - old[2])
        mid = old[2] + turn / 2
        forward = (new[0] - old[0]) * math.cos(mid) + (new[1] - old[1]) * math.sin(mid)
        left = self._measure(forward - turn * WHEEL_TRACK / 2, self.left_scale)
        right = self._measure(forward + turn * WHEEL_TRACK / 2, self.right_scale)
        s, dyaw = (left + right) / 2, (right - left) / WHEEL_TRACK
        r = self.reading
        heading = r.yaw + dyaw / 2
        self.reading = OdometryReading(
            r.x + s * math.cos(heading), r.y + s * math.sin(heading), wrap_angle(r.yaw + dyaw), s / dt, dyaw / dt
        )
        return self.reading

    def _measure(self, travel: float, scale: float) -> float:
        return travel * scale + float(self._rng.normal(0.0, self.realism.odom_noise * math.sqrt(abs(travel))))
