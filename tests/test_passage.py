"""The passage planner (`agents.passage`): through a gap of the robot's width + 10 cm, the dense
level's narrowest, where the shield's margin keeps the policy out."""

from __future__ import annotations

import math

import numpy as np
from scenes import routed

from agents.controller import Shielded, navigation
from agents.observation import Observation
from agents.passage import Passage
from base.platform import LIDAR_ERROR, ROBOT_WIDTH, Ramp
from protocol.messages import MissionSpec, Obstacle, Pose2D
from world.core import World
from world.sensors import Realism


def fence(gap: float, centre: float) -> MissionSpec:
    """A fence of 20 cm cylinders 30 cm apart (10 cm gaps) across a 6 m arena at x = 0, with one gap
    of `gap` centred at y = `centre`; the robot 1.5 m before it, its goal 1.5 m beyond."""
    radius, pitch = 0.1, 0.3
    lower = np.arange(centre - gap / 2 - radius, -2.95, -pitch)
    upper = np.arange(centre + gap / 2 + radius, 2.95, pitch)
    posts = tuple(
        Obstacle(shape="cylinder", x=0.0, y=float(y), size_x=2 * radius, size_y=2 * radius)
        for y in np.concatenate([lower, upper])
    )
    start = Pose2D(x=-1.5, y=0.0)
    return MissionSpec(
        seed=0,
        arena=6.0,
        dt=0.1,
        obstacles=posts,
        starts=(start,),
        goals=(Pose2D(x=1.5, y=0.0),),
        homes=(start,),
        assignment=(0,),
        goal_radius=0.3,
    )


def drive(spec: MissionSpec, passage: bool, ticks: int) -> tuple[bool, float, int, int]:
    """The agents' stack (route on the robot's own map, actor, shield, with or without the passage
    planner) in the realistic world: whether it got there in `ticks`, the seconds it took, its
    collisions and the ticks the passage planner drove."""
    controller = navigation("rtd3", None, spec.dt, Ramp(), LIDAR_ERROR, passage=passage)
    assert isinstance(controller, Shielded)
    goal = (spec.goals[0].x, spec.goals[0].y)
    with World(spec, realism=Realism(seed=0)) as world:
        robot, observe = world.robots[0], routed(world, lambda: goal)
        while math.dist((robot.x, robot.y), goal) > spec.goal_radius and world.tick < ticks:
            world.step({0: controller(observe())})
        there = math.dist((robot.x, robot.y), goal) <= spec.goal_radius
        driven = controller.passage.ticks if controller.passage is not None else 0
        return there, world.tick * spec.dt, robot.collisions, driven


def test_a_gap_of_the_width_and_10_cm_is_passed_where_the_shield_alone_keeps_out() -> None:
    spec = fence(ROBOT_WIDTH + 0.10, centre=0.4)  # askew: 0.4 m to the side of the straight line
    there, seconds, collisions, driven = drive(spec, passage=True, ticks=300)
    assert there and collisions == 0, f"not through in {seconds:.0f} s ({collisions} collisions)"
    assert seconds < 15.0 and driven > 0
    # the control: the policy behind the shield alone stands or wanders at the fence
    assert drive(spec, passage=False, ticks=300)[:3] == (False, 30.0, 0)


def test_the_planner_takes_over_only_in_a_gap_and_hands_back_in_the_open() -> None:
    spec = fence(ROBOT_WIDTH + 0.10, centre=0.0)
    controller = navigation("rtd3", None, spec.dt, Ramp(), LIDAR_ERROR, passage=True)
    assert isinstance(controller, Shielded) and isinstance(controller.passage, Passage)
    open_field = Observation.from_raw(np.full(180, 5.0), 3.0, 0.0, 0.0, 0.0)
    for _ in range(5):
        controller(open_field)
    assert controller.passage.ticks == 0 and controller.passage.hold == 0
