"""The route planner (`agents.planner`) on maps drawn from layouts' truth."""

from __future__ import annotations

import math

import numpy as np
from scenes import routed

from agents.controller import Shielded, navigation
from agents.planner import RADIUS, TIGHT_RADIUS, RoutePlanner
from base.platform import ROBOT_RADIUS
from mapping.grid import HIT, MISS, GridSpec
from mapping.paths import clearance
from mapping.truth import truth
from protocol.messages import MissionSpec, Obstacle, Pose2D
from world.core import World

ARENA = 6.0


def pocket() -> MissionSpec:
    """A U of boxes opening toward the goal, with the robot inside it: straight for the goal is a
    dead end, the way out is back past the robot."""
    walls = (
        Obstacle(shape="box", x=1.0, y=0.0, size_x=0.1, size_y=1.6),  # the bottom of the U, ahead
        Obstacle(shape="box", x=0.0, y=0.8, size_x=2.0, size_y=0.1),
        Obstacle(shape="box", x=0.0, y=-0.8, size_x=2.0, size_y=0.1),
    )
    start, goal = Pose2D(x=0.0, y=0.0, yaw=0.0), Pose2D(x=2.2, y=0.0, yaw=0.0)
    return MissionSpec(
        seed=0,
        arena=ARENA,
        dt=0.1,
        obstacles=walls,
        starts=(start,),
        goals=(goal,),
        homes=(start,),
        assignment=(0,),
        goal_radius=0.3,
    )


def known(spec: MissionSpec, grid: GridSpec) -> np.ndarray:
    """A map that knows the whole layout: occupied cells at a hit's log-odds, free ones at a miss's."""
    free, occupied = truth(spec, grid)
    return np.where(occupied, HIT, np.where(free, MISS, 0)).astype(np.int16)


def test_the_route_leaves_a_pocket_the_way_it_came_and_keeps_clear_of_its_walls() -> None:
    spec = pocket()
    grid = GridSpec.for_arena(ARENA)
    logodds = known(spec, grid)
    planner = RoutePlanner(grid)
    goal = (spec.goals[0].x, spec.goals[0].y)
    wx, wy, left = planner.waypoint(0, 0.0, 0.0, goal, lambda: logodds)
    assert planner.route is not None and planner.plans == 1
    assert wx < 0.0, "the first waypoint lies behind the robot: out of the pocket"
    assert left > 2.0 + 2 * 0.8, "the route goes round an arm of the U, far longer than the 2.2 m straight line"
    _, occupied = truth(spec, grid)
    room = clearance(occupied, grid.resolution)
    rows, cols = grid.cell_of(planner.route[:, 0], planner.route[:, 1])
    far = np.hypot(planner.route[:, 0], planner.route[:, 1] - 0.0) > 0.3  # the robot starts 0.7 m from the walls
    assert np.all(room[rows[far], cols[far]] > RADIUS)
    assert math.dist(planner.route[-1], goal) < grid.resolution


def test_a_route_the_map_now_blocks_is_planned_again_and_no_route_means_straight_for_the_goal() -> None:
    spec = pocket()
    grid = GridSpec.for_arena(ARENA)
    open_map = np.zeros(grid.shape, dtype=np.int16)
    planner = RoutePlanner(grid)
    goal = (spec.goals[0].x, spec.goals[0].y)
    wx, wy, _ = planner.waypoint(0, 0.0, 0.0, goal, lambda: open_map)
    assert planner.plans == 1 and wx > 0.5 and abs(wy) < 0.1, "nothing known: straight ahead"
    walled = known(spec, grid)
    planner.waypoint(5, 0.0, 0.0, goal, lambda: walled)
    assert planner.plans == 1, "the map is checked only once a second"
    wx, _, _ = planner.waypoint(10, 0.0, 0.0, goal, lambda: walled)
    assert planner.plans == 2 and wx < 0.0
    shut = walled.copy()
    xs, _ = grid.centres()
    shut[np.abs(xs - 1.6) < 0.05] = HIT  # a wall across the whole arena before the goal
    wx, wy, left = planner.waypoint(20, 0.0, 0.0, goal, lambda: shut)
    assert planner.route is None and (wx, wy) == goal and left == math.dist((0.0, 0.0), goal)


def test_a_passage_narrower_than_the_margin_but_wider_than_the_robot_is_taken() -> None:
    """A gap of the robot's width + 6 cm (the dense level's narrowest, width + 10 cm, as a map that
    thickens an obstacle by a few centimetres shows it) fails the full margin; the tight one lets it
    through."""
    gap = 0.381 + 0.06
    walls = (  # from the gap's edges to the arena's walls
        Obstacle(shape="box", x=1.0, y=gap / 2 + 1.4, size_x=0.1, size_y=2.8),
        Obstacle(shape="box", x=1.0, y=-gap / 2 - 1.4, size_x=0.1, size_y=2.8),
    )
    spec = MissionSpec(
        seed=0,
        arena=ARENA,
        dt=0.1,
        obstacles=walls,
        starts=(Pose2D(x=0.0, y=0.0, yaw=0.0),),
        goals=(Pose2D(x=2.0, y=0.0, yaw=0.0),),
        homes=(Pose2D(x=0.0, y=0.0, yaw=0.0),),
        assignment=(0,),
        goal_radius=0.3,
    )
    grid = GridSpec.for_arena(ARENA)
    logodds = known(spec, grid)
    planner = RoutePlanner(grid)
    _, _, left = planner.waypoint(0, 0.0, 0.0, (2.0, 0.0), lambda: logodds)
    assert planner.route is not None and left < 2.3, "through the gap, not round the walls"
    rows, cols = grid.cell_of(planner.route[:, 0], planner.route[:, 1])
    _, occupied = truth(spec, grid)
    assert np.all(clearance(occupied, grid.resolution)[rows, cols] > TIGHT_RADIUS)


def test_a_robot_in_a_pocket_it_cannot_turn_round_in_backs_out_and_reaches_its_goal() -> None:
    """A dead end 0.55 m wide (the circle the P3-DX's corners sweep turning in place is 0.59 m) and
    1.2 m deep, its mouth at x = 0. The robot is driven in straight, through the stack's own shield,
    while its map and the shield's memory take in the walls (the actor does not drive into a passage
    this narrow: it crawls at the mouth and stands inside); then its goal is behind it, outside. The
    route leads back out; the stack backs out (`SafetyShield.cornered`: without it the robot stood in
    there for good, turning to and fro), turns round outside and gets there, touching nothing."""
    width, depth = 0.55, 1.2
    assert width < 2 * ROBOT_RADIUS
    walls = (
        Obstacle(shape="box", x=depth / 2, y=width / 2 + 0.05, size_x=depth, size_y=0.1),
        Obstacle(shape="box", x=depth / 2, y=-width / 2 - 0.05, size_x=depth, size_y=0.1),
        Obstacle(shape="box", x=depth + 0.05, y=0.0, size_x=0.1, size_y=width + 0.2),
    )
    start, inside, goal = Pose2D(x=-0.8, y=0.0, yaw=0.0), (0.8, 0.0), (-1.5, 0.0)
    spec = MissionSpec(
        seed=0,
        arena=ARENA,
        dt=0.1,
        obstacles=walls,
        starts=(start,),
        goals=(Pose2D(x=goal[0], y=goal[1]),),
        homes=(start,),
        assignment=(0,),
        goal_radius=0.3,
    )
    controller = navigation("rtd3")
    assert isinstance(controller, Shielded)
    target = inside
    with World(spec) as world:
        robot, observe = world.robots[0], routed(world, lambda: target)
        collided = False
        while robot.x < inside[0] - 0.01 and world.tick < 100:
            collided |= 0 in world.step({0: controller.shield.filter(observe(), 0.3, 0.0)})
        assert robot.x > inside[0] - 0.02 and not collided, "driven in, to 0.4 m from its bottom"
        target, entered, backed, most_turned = goal, world.tick, 0.0, 0.0
        while math.dist((robot.x, robot.y), goal) > spec.goal_radius and world.tick < entered + 600:
            v, omega = controller(observe())
            if robot.x > 0.0:
                backed += max(-v, 0.0) * spec.dt
                most_turned = max(most_turned, abs(robot.yaw))
            collided |= 0 in world.step({0: (v, omega)})
        seconds = (world.tick - entered) * spec.dt
    assert math.dist((robot.x, robot.y), goal) <= spec.goal_radius, f"not there in {seconds:.0f} s: {robot}"
    assert not collided
    assert backed > 0.6, f"backed {backed:.2f} m inside the pocket"
    assert most_turned < 0.5, "it turned round outside the pocket, not in it"
    assert seconds < 30.0
