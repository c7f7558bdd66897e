"""The world core: lidar geometry, kinematics, collisions and layouts, on a real PyBullet scene."""

from __future__ import annotations

import math

import numpy as np
import pytest

from agents.observation import Observation, goal_polar, sector_minima
from agents.reactive import ReactivePolicy
from agents.tasks import TaskFollower
from base.platform import LIDAR_RANGE, ROBOT_LENGTH, ROBOT_WIDTH, V_MAX, LidarGeometry
from protocol.messages import MissionSpec, Obstacle, Pose2D
from world.core import World
from world.scenario import CLUTTER, CURRICULUM, FLEET, ROBOT_CLEARANCE, generate, obstacle_radius


def spec(obstacles=(), starts=(Pose2D(x=0.0, y=0.0, yaw=0.0),), arena: float = 10.0) -> MissionSpec:
    return MissionSpec(
        arena=arena, obstacles=tuple(obstacles), starts=tuple(starts), homes=tuple(starts), goals=(), assignment=()
    )


def test_lidar_reads_walls_and_obstacles_at_their_distance() -> None:
    box = Obstacle(shape="box", x=2.0, y=0.0, size_x=1.0, size_y=4.0)  # face at x = 1.5
    pillar = Obstacle(shape="cylinder", x=0.0, y=3.0, size_x=1.0, size_y=1.0)  # surface at y = 2.5
    with World(spec([box, pillar])) as w:
        ranges = w.scans()[0]
        angles = LidarGeometry().angles()
        ahead = np.abs(angles).argmin()
        left = np.abs(angles - math.pi / 2).argmin()
        right = np.abs(angles + math.pi / 2).argmin()
        assert ranges[ahead] == pytest.approx(1.5 / math.cos(angles[ahead]), abs=0.01)
        assert ranges[left] == pytest.approx(2.5, abs=0.01)  # left is the last ray: +90°
        assert ranges[right] == pytest.approx(LIDAR_RANGE)  # the wall at 5 m is at the range limit
        assert ranges.min() > ROBOT_WIDTH / 2  # a robot never sees itself


def test_other_robots_are_seen() -> None:
    with World(spec(starts=[Pose2D(x=0.0, y=0.0), Pose2D(x=1.5, y=0.0, yaw=math.pi)])) as w:
        a, b = w.scans()
        assert a[np.abs(LidarGeometry().angles()).argmin()] == pytest.approx(1.5 - ROBOT_LENGTH / 2, abs=0.01)
        assert b.min() == pytest.approx(1.5 - ROBOT_LENGTH / 2, abs=0.01)


def test_kinematics_and_limits() -> None:
    with World(spec()) as w:
        for _ in range(10):
            w.step({0: (5.0, 0.0)})  # asked for 5 m/s: gets the P3-DX's 0.5
        r = w.robots[0]
        assert (r.x, r.y, r.v) == pytest.approx((10 * 0.1 * V_MAX, 0.0, V_MAX))
        for _ in range(10):
            w.step({0: (-1.0, 3.0)})  # forward only; 1 rad/s at most
        assert (r.x, r.v, r.yaw, r.omega) == pytest.approx((0.5, 0.0, 1.0, 1.0))
        w.step({0: (math.nan, math.inf)})  # a broken command stops the robot
        assert (r.v, r.omega) == (0.0, 0.0)
        assert r.distance == pytest.approx(0.5)


def test_collision_is_counted_once_and_the_robot_stays_outside() -> None:
    wall = Obstacle(shape="box", x=1.0, y=0.0, size_x=0.2, size_y=2.0)  # face at x = 0.9
    with World(spec([wall])) as w:
        hits = [w.step({0: (0.5, 0.0)}) for _ in range(30)]
        r = w.robots[0]
        assert r.collisions == 1
        assert sum(1 for h in hits if h) > 1  # it kept pushing, counted once
        assert r.x + ROBOT_LENGTH / 2 <= 0.9 + 1e-6
        assert r.v == 0.0
        w.step({0: (0.0, 0.0)})
        w.step({0: (0.5, 0.0)})  # a new contact is a new collision
        assert r.collisions == 2


def test_a_blocked_robot_still_turns_in_place_and_can_drive_off() -> None:
    """Into a wall at an angle, then a command that drives on and turns away: the drive is blocked,
    the turn is not, so the robot comes round and leaves (with the whole move undone, the same
    command was blocked for good)."""
    wall = Obstacle(shape="box", x=1.0, y=0.0, size_x=0.2, size_y=4.0)  # face at x = 0.9
    with World(spec([wall], starts=(Pose2D(x=0.0, y=0.0, yaw=0.6),))) as w:
        r = w.robots[0]
        while not w.step({0: (0.5, 0.0)}):
            pass
        x_blocked, y_blocked, driven = r.x, r.y, r.distance
        for _ in range(20):
            w.step({0: (0.3, 1.0)})
        assert not r.in_contact and r.distance - driven > 0.3
        assert math.hypot(r.x - x_blocked, r.y - y_blocked) > 0.3


@pytest.mark.parametrize("robots", [1, 3, 8])
def test_layouts_are_reproducible_and_keep_clearance(robots: int) -> None:
    for seed in range(20):
        layout = generate(robots, seed)
        assert layout == generate(robots, seed)
        assert len(layout.obstacles) == FLEET.obstacles and len(layout.goals) == robots
        points = [(p.x, p.y) for p in layout.starts + layout.goals]
        for ob in layout.obstacles:
            assert all(math.hypot(ob.x - x, ob.y - y) >= obstacle_radius(ob) + ROBOT_CLEARANCE for x, y in points)
        for s, g in zip(layout.starts, layout.goals):
            assert FLEET.goal_distance[0] <= math.hypot(g.x - s.x, g.y - s.y) <= FLEET.goal_distance[1]
    assert generate(3, 1) != generate(3, 2)


def test_curriculum_and_clutter_layouts_fit() -> None:
    for level in CURRICULUM + (CLUTTER,):
        assert len(generate(1, 5, level).obstacles) == level.obstacles


def test_sector_minima() -> None:
    ranges = np.full(180, 4.0)
    ranges[7] = 1.0
    ranges[179] = math.nan  # a broken reading is danger, not free space
    s = sector_minima(ranges)
    assert s.shape == (30,) and s[1] == 1.0 and s[29] == 0.0 and s[0] == 4.0


def test_a_lone_robot_reaches_its_goal_and_comes_home() -> None:
    """The scripted baseline flies a full mission in the world core, no processes involved."""
    layout = generate(1, 3)
    policy, task = ReactivePolicy(), TaskFollower.for_robot(layout, 0)
    with World(layout) as w:
        for _ in range(2000):
            r = w.robots[0]
            task.update(r.x, r.y)
            if task.phase == "home":
                break
            _, gx, gy = task.target
            d, a = goal_polar(r.x, r.y, r.yaw, gx, gy)
            w.step({0: policy(Observation.from_raw(w.scans()[0], d, a, r.v, r.omega))})
        assert task.phase == "home" and task.reached == [0]
        assert w.robots[0].collisions == 0
