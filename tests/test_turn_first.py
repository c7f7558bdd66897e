"""Turning to a target well off the heading before the policy drives: its rule, and what it saves in a
real PyBullet arena with the shipped actor."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from agents.controller import navigation
from agents.observation import Observation, goal_polar
from agents.policy_api import load_policy
from agents.turn_first import TurnFirst
from base.platform import LIDAR_RAYS, OMEGA_MAX, wrap_angle
from protocol.messages import MissionSpec, Obstacle, Pose2D
from world.core import World
from world.scenario import generate

POLICY = (0.4, 0.2)  # what a policy asked for


def seen(goal_distance: float, goal_angle: float) -> Observation:
    return Observation.from_raw(np.full(LIDAR_RAYS, 2.0), goal_distance, goal_angle, 0.3, 0.0)


def test_a_new_target_behind_is_turned_to_in_place_then_the_policy_drives() -> None:
    align = TurnFirst()
    assert align(seen(5.0, 2.5), POLICY) == (0.0, OMEGA_MAX)  # a target behind, to the left: turn left
    assert align(seen(5.0, 0.5), POLICY) == (0.0, OMEGA_MAX)  # still turning until within 0.3 rad
    assert align(seen(5.0, 0.2), POLICY) == POLICY  # then the policy drives
    assert align(seen(6.0, -1.5), POLICY) == (0.0, -OMEGA_MAX)  # a new target, to the right: turn right


def test_mid_leg_the_target_is_turned_to_once_per_leg_after_the_policy_drove_a_while() -> None:
    align = TurnFirst()
    assert align(seen(5.0, 0.2), POLICY) == POLICY
    for _ in range(align.rest - 1):
        assert align(seen(4.5, 1.5), POLICY) == POLICY  # off the bearing: its detour, for now
    assert align(seen(4.5, 1.5), POLICY) == (0.0, OMEGA_MAX)  # then it is turned to the target
    assert align(seen(4.5, 0.2), POLICY) == POLICY
    for _ in range(3 * align.rest):
        assert align(seen(4.4, 1.5), POLICY) == POLICY  # once per leg: then the policy's detour
    assert align(seen(0.6, 1.5), POLICY) == (0.0, OMEGA_MAX)  # near the target: turn to it at once
    assert align(seen(0.6, 0.2), POLICY) == POLICY
    assert align(seen(6.0, 0.2), POLICY) == POLICY  # a new leg: one mid-leg turn again
    for _ in range(align.rest):
        align(seen(5.5, 0.2), POLICY)
    assert align(seen(5.5, 1.5), POLICY) == (0.0, OMEGA_MAX)


def test_a_turn_that_gets_nowhere_is_given_up_and_the_policy_drives_a_while() -> None:
    align = TurnFirst()
    for _ in range(align.max_turn + 1):
        assert align(seen(0.6, -1.4), POLICY) == (0.0, -OMEGA_MAX)  # vetoed: the angle never closes
    for _ in range(1 + align.rest):
        assert align(seen(0.6, -1.4), POLICY) == POLICY  # given up: the policy finds a way
    assert align(seen(0.6, -1.4), POLICY) == (0.0, -OMEGA_MAX)  # then it may try again


def test_turning_to_and_fro_on_the_spot_starts_a_turn_to_the_target() -> None:
    def standing(omega: float) -> Observation:  # the target 0.8 rad to the right: under `start`
        return Observation.from_raw(np.full(LIDAR_RAYS, 2.0), 5.0, -0.8, 0.0, omega)

    align = TurnFirst()
    for k in range(align.stall_ticks - 1):
        assert align(standing(0.4 if k % 2 else -0.4), POLICY) == POLICY
    assert align(standing(0.4), POLICY) == (0.0, -OMEGA_MAX)
    steady = TurnFirst()
    assert all(steady(standing(0.4), POLICY) == POLICY for _ in range(3 * align.stall_ticks))  # its own turn


def journey(seed: int, k: int, turn_first: bool, ticks: int = 900) -> tuple[float, int]:
    """Metres driven and ticks taken by the shipped actor (behind its shield), alone in fleet layout
    `seed`, on robot k's journey start -> goal k -> home k."""
    layout = generate(3, seed)
    spec = replace(layout, starts=(layout.starts[k],))
    stops = [(layout.goals[k].x, layout.goals[k].y), (layout.homes[k].x, layout.homes[k].y)]
    act = load_policy(turn_first=turn_first)
    with World(spec) as world:
        for tick in range(ticks):
            r = world.robots[0]
            if math.hypot(stops[0][0] - r.x, stops[0][1] - r.y) < spec.goal_radius:
                stops.pop(0)
                if not stops:
                    assert r.collisions == 0
                    return r.distance, tick
            x, y = stops[0]
            angle = wrap_angle(math.atan2(y - r.y, x - r.x) - r.yaw)
            world.step({0: act(world.scans([0])[0], math.hypot(x - r.x, y - r.y), angle, r.v, r.omega)})
    raise AssertionError(f"robot {k} of layout {seed} did not get home in {ticks} ticks")


def test_turning_first_drives_the_planned_legs_where_the_actor_alone_arcs_round() -> None:
    # layout 2008, robot 0: its goal lies 1.9 rad off its heading; the actor alone swings out north
    # round a box (16.2 m), turning first it drives the legs (13.7 m planned, to 0.3 m of each stop)
    layout = generate(3, 2008)
    s, g, h = layout.starts[0], layout.goals[0], layout.homes[0]
    planned = math.hypot(g.x - s.x, g.y - s.y) + math.hypot(h.x - g.x, h.y - g.y)
    first, first_ticks = journey(2008, 0, turn_first=True)
    arc, arc_ticks = journey(2008, 0, turn_first=False)
    assert first < planned
    assert arc > first + 1.5 and arc_ticks > first_ticks  # the test can fail


def test_a_robot_beside_an_obstacle_that_hides_its_target_gets_there_untouched() -> None:
    # exploring, 3 robots, seed 0: robot 2 came round the north of the cylinder at (3.5, 3.9) with its
    # target beyond it; the turn to the target was vetoed for good (its corner would sweep into the
    # cylinder) and the reactive recovery, unshielded then, turned into it: 570 s on the spot, 9 touches
    layout = generate(3, 0)
    spec = replace(layout, goals=(), assignment=(), starts=(Pose2D(x=2.366, y=4.01, yaw=-0.135),))
    gx, gy = 4.3, 3.344
    act = navigation("rtd3")  # as the agents drive
    with World(spec) as world:
        r = world.robots[0]
        for _ in range(300):
            if math.hypot(gx - r.x, gy - r.y) < spec.goal_radius:
                break
            angle = wrap_angle(math.atan2(gy - r.y, gx - r.x) - r.yaw)
            d = math.hypot(gx - r.x, gy - r.y)
            world.step({0: act(Observation.from_raw(world.scans([0])[0], d, angle, r.v, r.omega))})
        assert math.hypot(gx - r.x, gy - r.y) < spec.goal_radius, (r.x, r.y)
        assert r.collisions == 0


def test_an_actor_standing_and_turning_to_and_fro_is_turned_to_its_target() -> None:
    # a scene found among random ones round a robot with its target 0.6-0.95 rad off (not a log's): a
    # cylinder 11 cm ahead of its bumper, a large one ahead to the right, the target 2.4 m off, 0.84 rad
    # right, beyond it. The actor stands (0 m/s), turning left and right, the target 0.66-0.82 rad off,
    # until the recovery takes over at 10 s (there at 17 s); turned to the target after 1.5 s of it, it
    # sees the large cylinder, goes round it and is there at 8.5 s
    spec = MissionSpec(
        obstacles=(
            Obstacle(shape="cylinder", x=0.49, y=0.051, size_x=0.311, size_y=0.311),
            Obstacle(shape="cylinder", x=0.843, y=-0.487, size_x=0.969, size_y=0.969),
            Obstacle(shape="box", x=-0.137, y=0.668, yaw=0.083, size_x=0.271, size_y=0.378),
        ),
        starts=(Pose2D(),),
    )
    target = (1.623, -1.823)
    act = navigation("rtd3")  # as the agents drive
    with World(spec) as world:
        r = world.robots[0]
        for _ in range(120):
            d, angle = goal_polar(r.x, r.y, r.yaw, *target)
            if d < spec.goal_radius:
                break
            world.step({0: act(Observation.from_raw(world.scans([0])[0], d, angle, r.v, r.omega))})
        assert d < spec.goal_radius, (r.x, r.y)
        assert r.collisions == 0
