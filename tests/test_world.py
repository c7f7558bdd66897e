"""The world core: lidar geometry, kinematics, collisions and layouts, on a real PyBullet scene."""

from __future__ import annotations

import math

import numpy as np
import pytest

from agents.observation import Observation, goal_polar, sector_minima
from agents.reactive import ReactivePolicy
from agents.tasks import TaskFollower
from base.platform import ACCEL_MAX, DECEL_MAX, LIDAR_RANGE, ROBOT_LENGTH, ROBOT_WIDTH, V_MAX, V_REVERSE, LidarGeometry
from protocol.messages import MissionSpec, Obstacle, Pose2D
from world.core import World
from world.scenario import (
    CLUTTER,
    CURRICULUM,
    DENSE,
    DENSE_DETOUR,
    FLEET,
    ROBOT_CLEARANCE,
    generate,
    obstacle_radius,
    solvable,
)
from world.sensors import OdometryReading, Realism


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
            w.step({0: (-1.0, 3.0)})  # backwards at V_REVERSE at most; 1 rad/s at most
        assert (r.v, r.yaw, r.omega) == pytest.approx((-V_REVERSE, 1.0, 1.0))
        w.step({0: (math.nan, math.inf)})  # a broken command stops the robot
        assert (r.v, r.omega) == (0.0, 0.0)
        assert r.distance == pytest.approx(0.5 + 10 * 0.1 * V_REVERSE)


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


def _passages(layout: MissionSpec) -> np.ndarray:
    """Free widths between each cylinder and a neighbour (or its nearest wall) with no third cylinder
    in the way: no centre inside the circle on the two as diameter (the Gabriel graph)."""
    c = np.array([(o.x, o.y) for o in layout.obstacles])
    r = np.array([o.size_x / 2 for o in layout.obstacles])
    half = layout.arena / 2
    wall = np.argmax(np.abs(c), axis=1)  # the nearer wall's axis; its foot is the other end
    foot = c.copy()
    foot[np.arange(len(c)), wall] = np.sign(c[np.arange(len(c)), wall]) * half
    i, j = np.triu_indices(len(c), 1)
    near = np.hypot(*(c[i] - c[j]).T) < 1.5  # farther than that is wide open anyway
    a = np.concatenate([c[i[near]], c])
    b = np.concatenate([c[j[near]], foot])
    gaps = np.concatenate([np.hypot(*(a - b).T)[: near.sum()] - r[i[near]] - r[j[near]], np.hypot(*(c - foot).T) - r])
    mid, rad = (a + b) / 2, np.hypot(*(a - b).T) / 2
    inside = np.hypot(mid[:, None, 0] - c[None, :, 0], mid[:, None, 1] - c[None, :, 1]) < rad[:, None] - 1e-9
    ends = np.concatenate([np.stack([i[near], j[near]], 1), np.stack([np.arange(len(c))] * 2, 1)])
    inside[np.arange(len(ends)), ends[:, 0]] = inside[np.arange(len(ends)), ends[:, 1]] = False
    return gaps[~inside.any(axis=1)]


def test_dense_layouts_are_solvable_fields_of_thin_cylinders_with_dead_ends() -> None:
    layouts = [generate(1, seed, DENSE) for seed in range(3)]
    assert layouts[0] == generate(1, 0, DENSE) and layouts[0] != layouts[1]
    for layout in layouts:
        assert solvable(layout, DENSE_DETOUR)
        assert len(layout.obstacles) > 100
        assert all(o.shape == "cylinder" and o.size_x == o.size_y for o in layout.obstacles)
        assert all(DENSE.size[0] <= o.size_x <= DENSE.size[1] for o in layout.obstacles)
        gaps = _passages(layout)
        closed, open_ = gaps[gaps < ROBOT_WIDTH], gaps[gaps >= ROBOT_WIDTH]
        assert len(closed) > 0 and len(open_) > 0  # walls of cylinders, and ways between them
        assert open_.min() >= ROBOT_WIDTH + 0.1 and closed.max() < ROBOT_WIDTH - 0.03
        (s,), (g,) = layout.starts, layout.goals
        xs = [o.x for o in layout.obstacles]
        assert s.x < min(xs) - ROBOT_CLEARANCE and g.x > max(xs) + ROBOT_CLEARANCE  # the field lies between
        assert DENSE.goal_distance[0] <= math.hypot(g.x - s.x, g.y - s.y) <= DENSE.goal_distance[1]


def test_dense_layouts_for_a_few_robots() -> None:
    layout = generate(3, 1, DENSE)
    assert solvable(layout, DENSE_DETOUR)
    points = [(p.x, p.y) for p in layout.starts + layout.goals]
    assert all(math.dist(p, q) >= 2 * ROBOT_CLEARANCE for k, p in enumerate(points) for q in points[k + 1 :])
    xs = [o.x for o in layout.obstacles]
    assert all(s.x < min(xs) < max(xs) < g.x for s, g in zip(layout.starts, layout.goals))


def test_solvable_fails_a_layout_walled_off() -> None:
    """The check the dense level redraws on: a wall of cylinders across the arena leaves no way."""
    wall = [Obstacle(shape="cylinder", x=0.0, y=y, size_x=0.2, size_y=0.2) for y in np.arange(-5.0, 5.01, 0.3)]
    layout = MissionSpec(starts=(Pose2D(x=-3.0, y=0.0),), goals=(Pose2D(x=3.0, y=0.0),), obstacles=tuple(wall))
    assert not solvable(layout)
    assert solvable(MissionSpec(starts=layout.starts, goals=layout.goals, obstacles=tuple(wall[:15] + wall[17:])))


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


def test_the_ideal_world_reads_the_truth_and_follows_commands_at_once() -> None:
    box = Obstacle(shape="box", x=2.0, y=0.0, size_x=1.0, size_y=4.0)
    with World(spec([box]), realism=None) as w:
        r = w.robots[0]
        w.step({0: (0.5, 0.8)})  # reached in one tick
        assert (r.v, r.omega) == (0.5, 0.8)
        for _ in range(20):
            w.step({0: (0.3, -0.4)})
            assert np.array_equal(w.scans(), w.scans(exact=True))
            assert (
                w.odometry(0)
                == OdometryReading(r.x, r.y, r.yaw, r.v, r.omega)
                == OdometryReading(r.x, r.y, r.yaw, 0.3, -0.4)
            )


def test_realistic_velocities_ramp_at_the_acceleration_limits() -> None:
    """0.5 m/s at 0.3 m/s²: 1.7 s (17 ticks) from rest, as many to stop; contact still stops at once."""
    wall = Obstacle(shape="box", x=3.0, y=0.0, size_x=0.2, size_y=2.0)
    with World(spec([wall]), realism=Realism(seed=1)) as w:
        r = w.robots[0]
        speeds = []
        for _ in range(20):
            w.step({0: (0.5, 0.0)})
            speeds.append(r.v)
        assert speeds[0] == pytest.approx(ACCEL_MAX * w.dt)
        assert speeds.index(0.5) == 16 and speeds[15] < 0.5  # reached in the 17th tick
        assert w.odometry(0).v == pytest.approx(0.5, rel=0.05)  # as the wheels measure it: within their errors
        braking = []
        for _ in range(20):
            w.step({0: (0.0, 0.0)})
            braking.append(r.v)
        assert braking[0] == pytest.approx(0.5 - DECEL_MAX * w.dt)
        assert braking.index(0.0) == 16 and braking[15] > 0.0
        while not w.step({0: (0.5, 0.0)}):  # speed up again until the wall is touched
            pass
        assert r.v == 0.0


def test_realistic_lidar_noise_and_dropouts_have_their_figures() -> None:
    realism = Realism(seed=2)
    with World(spec(arena=4.0), realism=realism) as w:  # every ray hits a wall 2-2.9 m away
        exact = w.scans(exact=True)[0]
        scans = np.stack([w.scans()[0] for _ in range(60)])
        assert np.all((scans >= 0.0) & (scans <= LIDAR_RANGE))
        dropped = scans == LIDAR_RANGE
        assert dropped.mean() == pytest.approx(realism.lidar_dropout, abs=0.004)
        error = (scans - exact)[~dropped]
        assert error.std() == pytest.approx(realism.lidar_sigma, rel=0.1)
        assert abs(error.mean()) <= realism.lidar_bias  # the robot's constant offset
        assert abs(error.mean()) > 3 * error.std() / math.sqrt(error.size)  # and there is one
    with World(spec(arena=14.0), realism=realism) as w:  # nothing within range: nothing read
        assert np.all(w.scans() == LIDAR_RANGE)


def _odometry_after_a_loop(seed: int) -> tuple[OdometryReading, World]:
    """Robot 0 once round a circle of 2 m radius (12.6 m)."""
    start = Pose2D(x=0.0, y=-2.0, yaw=0.0)
    with World(spec(starts=(start,)), realism=Realism(seed=seed)) as w:
        assert w.odometry(0) == OdometryReading(start.x, start.y, start.yaw, 0.0, 0.0)
        while w.robots[0].distance < 4 * math.pi:
            w.step({0: (0.5, 0.25)})
        assert w.robots[0].collisions == 0
        return w.odometry(0), w


def test_realistic_odometry_drifts_by_a_few_percent_reproducibly() -> None:
    for seed in range(5):
        odometry, w = _odometry_after_a_loop(seed)
        r = w.robots[0]
        error = math.hypot(odometry.x - r.x, odometry.y - r.y)
        assert 0.01 < error < 0.05 * r.distance
    assert _odometry_after_a_loop(3)[0] == _odometry_after_a_loop(3)[0]
    assert _odometry_after_a_loop(3)[0] != _odometry_after_a_loop(4)[0]


def test_placing_a_robot_sets_its_odometry_there() -> None:
    with World(spec(), realism=Realism(seed=0)) as w:
        for _ in range(30):
            w.step({0: (0.5, 0.3)})
        w.place_robot(0, Pose2D(x=1.0, y=-1.0, yaw=0.5))
        assert w.odometry(0) == OdometryReading(1.0, -1.0, 0.5, 0.0, 0.0)
