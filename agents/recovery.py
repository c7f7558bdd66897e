"""A recovery behaviour: when the learned policy stops getting closer to its target, the classical
controller drives for a while.

A learned policy can settle into a limit cycle: the shipped RTD3 actor, 2.7 m from a goal in one
fleet mission (3 robots, seed 7), turned left and right in place for 590 s. The reactive controller
follows boundaries out of such places. So the agent drives with the primary policy (RTD3, turning
first) and, after `stall_ticks` without `progress` metres of gain on the best distance to the
target so far, hands the wheel to the fallback for `handover_ticks`. The primary is still asked
every tick, and its answer dropped while the fallback drives, so that state it keeps (how far into
its leg it is) stays true. The agents put the safety shield round both (`agents.controller`): the
fallback's commands are checked too. A target further away than the best distance by more
than `new_target` metres is a new one and starts the count again.
"""

from __future__ import annotations

import math

from agents.observation import Controller, Observation


class Recovering:
    """A controller that drives as `primary`, and as `fallback` for a while after a stall."""

    def __init__(
        self,
        primary: Controller,
        fallback: Controller,
        stall_ticks: int = 100,
        handover_ticks: int = 100,
        progress: float = 0.2,
        new_target: float = 0.5,
    ) -> None:
        self.primary, self.fallback = primary, fallback
        self.stall_ticks, self.handover_ticks = stall_ticks, handover_ticks
        self.progress, self.new_target = progress, new_target
        self._best = math.inf  # least distance to the target so far
        self._stalled = 0  # ticks since the best improved by `progress`
        self._left = 0  # ticks the fallback still drives
        self.handovers = 0  # times the fallback took over

    def __call__(self, obs: Observation) -> tuple[float, float]:
        command, goal_distance = self.primary(obs), obs.goal_distance
        if goal_distance > self._best + self.new_target or goal_distance < self._best - self.progress:
            self._best, self._stalled = goal_distance, 0
        else:
            self._stalled += 1
        if self._left == 0 and self._stalled >= self.stall_ticks:
            self._left, self._stalled = self.handover_ticks, 0
            self.handovers += 1
        if self._left > 0:
            self._left -= 1
            return self.fallback(obs)
        return command
