"""Helpers for tests that drive the agents' stack in a hand-built scene."""

from __future__ import annotations

from collections.abc import Callable

from agents.observation import Observation, goal_polar
from agents.rtd3.routed import Routed
from world.core import World


def routed(world: World, target: Callable[[], tuple[float, float]]) -> Routed:
    """Robot 0's observation of `target()` (asked each tick: a test may move it) with the goal replaced
    by its route's waypoint on the map of its own scans, as in the evaluation envs (the true pose)."""
    robot = world.robots[0]

    def raw() -> Observation:
        odometry = world.odometry(0)
        distance, angle = goal_polar(robot.x, robot.y, robot.yaw, *target())
        return Observation.from_raw(world.scans([0])[0], distance, angle, odometry.v, odometry.omega)

    return Routed(raw, lambda: (robot.x, robot.y, robot.yaw), world.spec.arena)
