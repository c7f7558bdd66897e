"""The classical baseline: a corridor-checking VFH with Bug-style boundary following.

For a set of candidate headings the controller works out how far the robot could drive straight
along each before its swept corridor (footprint radius plus a margin) meets a lidar return, and
keeps the headings that are clear far enough (1 m, or 0.6 m where nothing is clear that far, so
that it can still manoeuvre in a tight spot). Then, by mode:

- goal mode: the clear heading closest to the goal. Leftward detours cost more than rightward
  ones, so two robots that meet head-on both keep right and pass each other without talking.
- boundary mode, entered when goal mode stops making progress (a local minimum, a robot parked in
  the way, robots blocking each other): the robot keeps whatever blocks it on one side, taking
  the clear heading closest to the nearest return on its free side. It goes back to goal mode as
  in DistBug, once driving at the goal would bring it clearly closer than it has been along this
  boundary; or once it has turned a full circle (it went round an island, or the boundary was a
  robot that drove off). A boundary that holds it too long (the long way round a wall) makes it
  try the other side, for twice as long each time.

A robot that cannot drive towards its heading turns in place, keeping one turning direction until
it can drive, so that it never dithers left and right. Everything is deterministic.
"""

from __future__ import annotations

import math

import numpy as np

from agents.observation import Observation, sector_angles
from base.platform import DT, OMEGA_MAX, ROBOT_RADIUS, V_MAX

CANDIDATES = np.linspace(-math.pi / 2, math.pi / 2, 61)  # headings tried, rad, relative to the robot
AHEAD = len(CANDIDATES) // 2  # index of the current heading
FRONT = math.radians(30)  # a heading further off than this is turned to in place


class ReactivePolicy:
    """Deterministic reactive navigation: a controller, `(obs) -> (v, omega)` in SI units."""

    def __init__(
        self,
        margin: float = 0.08,
        lookahead: float = 1.0,
        short: float = 0.6,
        stop_distance: float = 0.45,
        gain: float = 1.5,
        keep_right: float = 0.5,
        stall_ticks: int = 40,
        leave_step: float = 1.5,
        follow_ticks: int = 300,
        follow_distance: float = 1.0,
    ) -> None:
        # half the corridor a heading must leave free: the radius the robot sweeps turning in place,
        # plus a margin small enough that the 0.9 m gaps of the fleet arena (between obstacles,
        # between parked robots) stay passable
        self.half_width = ROBOT_RADIUS + margin
        self.lookahead = lookahead  # how far ahead a heading should be clear (m)
        self.short = short  # ... and must be, where nothing clears lookahead
        self.stop_distance = stop_distance  # slow to zero as the clear distance falls to this
        self.gain = gain  # heading error -> turn rate
        self.keep_right = keep_right  # extra cost per radian of leftward detour
        self.stall_ticks = stall_ticks  # ticks without progress before following a boundary
        self.leave_step = leave_step  # progress the goal way must promise to leave it (m)
        self.follow_ticks = follow_ticks  # ticks on one side before trying the other
        self.follow_distance = follow_distance  # a return further than this is not the boundary (m)
        self._angles = sector_angles()
        self._last_distance = math.inf
        self._reset()

    def _reset(self) -> None:
        """Forget everything about the current target (a new one has been set)."""
        self._side = 0.0  # 0: goal mode; +1 / -1: following with the obstacle on the left / right
        self._turning = 0.0  # committed turn-in-place direction (+1 left, -1 right), 0 if driving
        self._best = math.inf  # closest to the target in goal mode so far
        self._stall = 0  # ticks since `_best` last improved
        self._closest = math.inf  # closest to the target while following this boundary
        self._follow_time = 0  # ticks on the current side
        self._follow_limit = self.follow_ticks
        self._turned = 0.0  # net rotation while following (rad): a full turn means it went round

    def _follow_boundary(self, side: float, closest: float, limit: int) -> None:
        """Enter boundary mode, keeping the obstacle on `side`, for at most `limit` ticks."""
        self._side, self._closest, self._follow_time, self._follow_limit = side, closest, 0, limit
        self._turned, self._turning = 0.0, 0.0

    def _seek_goal(self, d: float) -> None:
        """Enter goal mode at goal distance `d`: progress is measured from here."""
        self._side, self._best, self._stall, self._turning = 0.0, d, 0, 0.0

    def clear_distance(self, sectors: np.ndarray) -> np.ndarray:
        """For each candidate heading, the distance the robot can drive straight before a return
        falls inside its corridor (infinite if none does)."""
        rel = self._angles[None, :] - CANDIDATES[:, None]
        along = sectors[None, :] * np.cos(rel)
        across = np.abs(sectors[None, :] * np.sin(rel))
        blocking = (along > 0) & (across < self.half_width)
        return np.where(blocking, along, np.inf).min(axis=1)

    def _follow(self, sectors: np.ndarray, ok: np.ndarray) -> float:
        """Heading along the followed boundary: of the clear headings on the free side of the
        nearest return (on the followed side or ahead), the one closest to it, so the robot hugs
        the boundary at the corridor's width. With nothing near, turn towards the followed side to
        find the boundary again (round a corner); boxed in, turn away from it."""
        side = self._side
        near = np.where(side * self._angles > -FRONT, sectors, np.inf)
        k = int(np.argmin(near))
        if near[k] > self.follow_distance:
            return side * math.pi
        free = ok & (side * CANDIDATES < side * self._angles[k])
        if not free.any():
            return -side * math.pi
        return float(CANDIDATES[free][np.argmax(side * CANDIDATES[free])])

    def __call__(self, obs: Observation) -> tuple[float, float]:
        """The command (v m/s, omega rad/s) for one tick."""
        d, goal = obs.goal_distance, obs.goal_angle
        if abs(d - self._last_distance) > 0.3:  # no robot moves this far in a tick: a new target
            self._reset()
        self._last_distance = d
        clear = self.clear_distance(obs.sectors)
        ok = clear >= min(self.lookahead, d + 0.1)
        if not ok.any():
            ok = clear >= min(self.short, d + 0.1)

        # the clear heading closest to the goal, leftward detours costing more
        aim = float(np.clip(goal, -math.pi / 2, math.pi / 2))
        detour = CANDIDATES - aim
        cost = np.abs(detour) + self.keep_right * np.maximum(detour, 0.0)
        to_goal = float(CANDIDATES[np.where(ok, cost, np.inf).argmin()]) if ok.any() else aim
        if abs(goal) > math.pi / 2:
            to_goal = goal  # behind: turn round in place first

        if d < self._best - 0.05:
            self._best, self._stall = d, 0
        else:
            self._stall += 1
        if not self._side and self._stall > self.stall_ticks:
            # keep the obstacle on the side we were passing it on
            self._follow_boundary(1.0 if to_goal <= aim else -1.0, d, self.follow_ticks)
        elif self._side:
            self._closest = min(self._closest, d)
            self._follow_time += 1
            self._turned += obs.omega * DT
            # how far the robot could drive at the goal; only within 60 degrees of the heading,
            # since the corridor of a heading near the edge of the 180-degree view is half unseen
            k = int(np.abs(CANDIDATES - goal).argmin())
            free = float(clear[k]) if abs(goal) <= math.pi / 3 and ok[k] else 0.0
            if free >= d or d - free <= self._closest - self.leave_step or abs(self._turned) > 2 * math.pi:
                self._seek_goal(d)
            elif self._follow_time > self._follow_limit:
                self._follow_boundary(-self._side, self._closest, 2 * self._follow_limit)
        heading = self._follow(obs.sectors, ok) if self._side else to_goal
        return self._drive(heading, float(clear[AHEAD]), d)

    def _drive(self, heading: float, ahead: float, d: float) -> tuple[float, float]:
        """Turn towards `heading` while driving, slowing as the way straight ahead (`ahead`, m)
        closes and near the goal; or turn in place, in a committed direction, when the heading is
        far off or the way ahead is not clear."""
        if abs(heading) > FRONT or ahead <= self.stop_distance:
            if not self._turning:
                self._turning = 1.0 if heading > 0 else -1.0
            return 0.0, self._turning * float(np.clip(self.gain * abs(heading), 0.3, OMEGA_MAX))
        self._turning = 0.0
        omega = float(np.clip(self.gain * heading, -OMEGA_MAX, OMEGA_MAX))
        room = float(np.clip((ahead - self.stop_distance) / 0.6, 0.0, 1.0))
        v = V_MAX * room * math.cos(heading) ** 2 * min(1.0, d / 0.5 + 0.3)
        return v, omega
