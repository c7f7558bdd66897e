"""The classical baseline: goal attraction plus lidar-based avoidance (a corridor-checking VFH).

For a set of candidate headings the controller works out how far the robot could drive straight
along each before its swept corridor (footprint radius plus a margin) meets a lidar return, keeps
the headings that are clear far enough, and takes the one closest to the goal. When nothing ahead
is clear it turns in place, keeping one turning direction until a way opens so that it does not
dither. Ties go to the right, so two robots that meet head-on both pass on the right.
"""

from __future__ import annotations

import math

import numpy as np

from agents.observation import Observation, sector_angles
from world.robot import OMEGA_MAX, ROBOT_RADIUS, V_MAX

CANDIDATES = np.linspace(-math.pi / 2, math.pi / 2, 61)  # headings tried, rad, relative to the robot
FRONT = math.radians(30)  # after turning in place, go on only once a heading this close ahead is clear


class ReactivePolicy:
    """Deterministic reactive navigation; `act(obs) -> (v, omega)` in SI units."""

    def __init__(self, margin: float = 0.12, lookahead: float = 1.0, stop_distance: float = 0.45,
                 gain: float = 1.5) -> None:
        self.half_width = ROBOT_RADIUS + margin   # half the corridor a heading must leave free
        self.lookahead = lookahead                # how far ahead a heading must be clear (m)
        self.stop_distance = stop_distance        # slow to zero as the clear distance falls to this
        self.gain = gain                          # heading error -> turn rate
        self._angles = sector_angles()
        self._turning = 0.0                       # remembered turn-in-place direction (+1 left, -1 right)

    def clear_distance(self, sectors: np.ndarray) -> np.ndarray:
        """For each candidate heading, the distance the robot can drive straight before a return
        falls inside its corridor (infinite if none does)."""
        rel = self._angles[None, :] - CANDIDATES[:, None]
        along = sectors[None, :] * np.cos(rel)
        across = np.abs(sectors[None, :] * np.sin(rel))
        blocking = (along > 0) & (across < self.half_width)
        return np.where(blocking, along, np.inf).min(axis=1)

    def act(self, obs: Observation) -> tuple[float, float]:
        clear = self.clear_distance(obs.sectors)
        need = min(self.lookahead, obs.goal_distance + 0.1)
        goal = obs.goal_angle
        if abs(goal) > math.pi / 2 and clear[np.abs(CANDIDATES - math.copysign(math.pi / 2, goal)).argmin()] > need:
            return 0.0, math.copysign(OMEGA_MAX, goal)          # goal behind: turn toward it in place
        ok = clear >= need
        if self._turning and not ok[np.abs(CANDIDATES) < FRONT].any():
            return 0.0, self._turning * OMEGA_MAX             # keep turning until the front opens
        if not ok.any():                                        # boxed in: pick the more open side once
            self._turning = 1.0 if obs.sectors[15:].mean() > obs.sectors[:15].mean() else -1.0
            return 0.0, self._turning * OMEGA_MAX
        # closest clear heading to the goal; the small bias breaks ties toward the right
        cost = np.abs(CANDIDATES - np.clip(goal, -math.pi / 2, math.pi / 2)) + 1e-3 * CANDIDATES
        heading = float(CANDIDATES[np.where(ok, cost, np.inf).argmin()])
        self._turning = 0.0
        omega = float(np.clip(self.gain * heading, -OMEGA_MAX, OMEGA_MAX))
        ahead = float(clear[np.abs(CANDIDATES).argmin()])       # the robot moves along its heading now
        room = float(np.clip((ahead - self.stop_distance) / 0.6, 0.0, 1.0))
        v = V_MAX * room * max(0.0, math.cos(heading)) ** 2 * min(1.0, obs.goal_distance / 0.5 + 0.3)
        return v, omega
