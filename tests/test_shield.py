"""The safety shield: invariants with a scripted reckless driver in real PyBullet arenas, and its rules."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

import agents.shield as shield_module
from agents.controller import navigation
from agents.observation import Observation, Peer, goal_polar
from agents.policy_api import load_policy
from agents.rtd3.env import NavEnv, resolve_level
from agents.shield import P3DX, TURN_SLACK, Footprint, SafetyShield
from base.platform import (
    LIDAR_ERROR,
    LIDAR_RANGE,
    LIDAR_RAYS,
    OMEGA_MAX,
    ROBOT_LENGTH,
    ROBOT_RADIUS,
    ROBOT_WIDTH,
    V_MAX,
    LidarGeometry,
    Ramp,
    wrap_angle,
)
from protocol.messages import MissionSpec, Obstacle, Pose2D
from slam.localizer import compose, inverse
from world.core import World
from world.scenario import FLEET, generate
from world.sensors import Realism, realism_for


def reckless_collisions(
    shield: bool,
    arenas: int = 8,
    ticks: int = 200,
    world_model: str = "ideal",
    ramp: Ramp | None = None,
    error: float = 0.0,
) -> int:
    """Episodes that end in contact when a driver goes full speed with a random turn held for 1 s."""
    env = NavEnv(resolve_level("clutter"), max_steps=ticks, scale_steps=False, world_model=world_model)
    rng = np.random.default_rng(0)
    collisions = 0
    try:
        for arena in range(arenas):
            env.reset(options={"layout_seed": 10_000 + arena})
            guard = SafetyShield(ramp=ramp, error=error)
            for tick in range(ticks):
                if tick % 10 == 0:
                    omega = rng.uniform(-OMEGA_MAX, OMEGA_MAX)
                v, w = guard.filter(env.raw_observation(), V_MAX, omega) if shield else (V_MAX, omega)
                *_, terminated, truncated, info = env.drive((v, w))
                if terminated or truncated:
                    collisions += info["outcome"] == "collision"
                    break
    finally:
        env.close()
    return collisions


def test_a_reckless_driver_behind_the_shield_never_touches_anything() -> None:
    assert reckless_collisions(shield=False) >= 4  # the same driver without it: the test can fail
    assert reckless_collisions(shield=True) == 0


def test_in_the_realistic_world_the_shield_brakes_in_time() -> None:
    """In the realistic world a robot needs 0.42 m to stop from full speed: a shield that predicts with
    the P3-DX's ramp keeps the reckless driver clear; one that assumes it stops at once does not. (Its
    allowance for the lidar's error, `LIDAR_ERROR`, no longer shows here since a boxed-in robot backs
    up: before, 1 of these 8 arenas touched without it.)"""
    realistic = {"world_model": "realistic", "arenas": 8}
    assert reckless_collisions(shield=True, ramp=None, error=LIDAR_ERROR, **realistic) >= 3
    assert reckless_collisions(shield=True, ramp=Ramp(), error=LIDAR_ERROR, **realistic) == 0


def test_two_robots_met_in_a_narrow_passage_both_get_out_untouched() -> None:
    # exploring, 3 robots, seed 0, tick 1470: robot 1 came south between the cylinder at (3.5, 3.9)
    # and the east wall onto robot 0, which had to turn round; each had the other's corner about
    # 1 cm outside the circle its own corners sweep, and both stood for 450 s (and do so here with
    # the half-margin rule alone: the test can fail)
    spec = replace(
        generate(3, 0),
        goals=(),
        assignment=(),
        starts=(
            Pose2D(x=4.176627449322804, y=3.075646128240054, yaw=1.6920692359202167),  # as logged
            Pose2D(x=4.0883696576703, y=3.774498069657339, yaw=-2.0337180356054834),
        ),
    )
    homes = [(1.178, -1.980), (0.917, 1.974)]
    drivers = [navigation("rtd3") for _ in homes]  # as the agents drive
    with World(spec) as world:
        for _ in range(400):
            commands = {}
            for k, (r, (x, y)) in enumerate(zip(world.robots, homes)):
                d = math.hypot(x - r.x, y - r.y)
                if d > spec.goal_radius:
                    angle = wrap_angle(math.atan2(y - r.y, x - r.x) - r.yaw)
                    commands[k] = drivers[k](Observation.from_raw(world.scans([k])[0], d, angle, r.v, r.omega))
            if not commands:
                break
            world.step(commands)
        assert not commands, [(round(r.x, 2), round(r.y, 2)) for r in world.robots]
        assert [r.collisions for r in world.robots] == [0, 0]


def meet_at_the_lidars_edge(peers: bool) -> tuple[list[int], bool]:
    """Goal missions, 8 robots, seed 7, the realistic world, from tick 26: robot 3 slows onto its goal
    heading south while robot 6, turning right past it, has it at the very left edge of its lidar;
    they touched at tick 62 and stood in contact for the rest of the mission. Here the two fly from
    their logged poses (at rest) to their logged targets, the shield told where the other is (its
    true pose, as an estimate would say) or not: each robot's collisions, and whether both got there."""
    starts = ((0.518, -2.057, -0.22), (0.968, -3.922, 1.004))
    targets = ((1.651, -2.575), (4.023, -2.451))
    spec = replace(generate(8, 7), goals=(), assignment=(), starts=tuple(Pose2D(x=x, y=y, yaw=t) for x, y, t in starts))
    spec = replace(spec, accel=0.3, decel=0.3, alpha=math.radians(100))
    drivers = [navigation("rtd3", ramp=Ramp(), lidar_error=LIDAR_ERROR, peer_error=0.1) for _ in targets]
    with World(spec, realism=realism_for("realistic", 7)) as world:
        for _ in range(300):
            commands = {}
            for k, (r, (x, y)) in enumerate(zip(world.robots, targets)):
                d, angle = goal_polar(r.x, r.y, r.yaw, x, y)
                if d > spec.goal_radius:
                    others = [o for o in world.robots if o is not r] if peers else []
                    near = tuple(
                        Peer(*compose(inverse((r.x, r.y, r.yaw)), (o.x, o.y, o.yaw)), o.v, o.omega) for o in others
                    )
                    obs = Observation.from_raw(world.scans([k], exact=False)[0], d, angle, r.v, r.omega, peers=near)
                    commands[k] = drivers[k](obs)
            if not commands:
                break
            world.step(commands)
        return [r.collisions for r in world.robots], not commands


def test_a_peer_is_predicted_over_every_commands_horizon() -> None:
    """A ramped robot turning brakes for longer than one driving straight: the peer's predicted poses
    must cover the longest prediction any command makes (a shorter one crashed agents exploring)."""
    peer = Peer(0.8, 0.3, math.pi, 0.3, 0.5)
    for v, w in ((0.0, 0.0), (0.5, 0.0), (0.5, OMEGA_MAX), (0.0, -OMEGA_MAX), (0.2, 0.7)):
        guard = SafetyShield(ramp=Ramp(), error=LIDAR_ERROR, peer_error=0.1)
        obs = Observation.from_raw(np.full(LIDAR_RAYS, LIDAR_RANGE), 3.0, 0.0, v, w, peers=(peer,))
        for cv in np.linspace(-0.2, V_MAX, 5):
            for cw in np.linspace(-OMEGA_MAX, OMEGA_MAX, 5):
                guard.filter(obs, float(cv), float(cw))


def test_robots_that_cannot_see_each_other_keep_apart_by_their_estimates() -> None:
    assert meet_at_the_lidars_edge(peers=False)[0] == [1, 1]  # on the lidar alone they touch
    assert meet_at_the_lidars_edge(peers=True) == ([0, 0], True)


ANGLES = LidarGeometry().angles()


def _obs(ranges: np.ndarray, v: float = 0.0, omega: float = 0.0) -> Observation:
    return Observation.from_raw(ranges, 5.0, 0.0, v, omega)


def _points(*points: tuple[float, float]) -> np.ndarray:
    """A scan that sees only these points (x ahead, y left), each on its nearest ray."""
    ranges = np.full(LIDAR_RAYS, LIDAR_RANGE)
    for x, y in points:
        ranges[int(np.argmin(np.abs(ANGLES - math.atan2(y, x))))] = math.hypot(x, y)
    return ranges


def test_a_clear_command_passes_unchanged() -> None:
    assert SafetyShield().filter(_obs(np.full(LIDAR_RAYS, LIDAR_RANGE)), 0.5, 0.3) == (0.5, 0.3)
    assert SafetyShield().filter(_obs(np.full(LIDAR_RAYS, 2.0)), 0.5, -0.4) == (0.5, -0.4)


def test_a_wall_ahead_turns_the_robot_instead_of_driving_it_into_the_wall() -> None:
    wall = np.minimum((ROBOT_LENGTH / 2 + 0.1) / np.cos(ANGLES), LIDAR_RANGE)  # 10 cm ahead of the bumper
    shield = SafetyShield()
    v, w = shield.filter(_obs(wall), V_MAX, 0.0)
    assert v == 0.0 and w != 0.0 and shield.vetoes == 1
    assert shield.clearance(*shield.returns(_obs(wall)), v, w) >= shield.margin / 2


def test_a_policy_creeping_at_a_wall_is_turned_and_not_left_standing() -> None:
    """A policy slowing to a stop asks for a millimetre a second; where only a quarter of that keeps
    the margin, that quarter (0.3 mm/s) is the nearest clear fallback. It is standing all the same:
    the shield must turn the robot in place, not leave it facing the same scene for good (a robot
    stood so about 400 ticks with the way open)."""
    v = 0.0012  # m/s: as the actor asks slowing to a stop (0.24 % of full speed)
    shield = SafetyShield()
    # a wall ahead, as near as keeps the margin from the turning circle at v / 4 over the horizon, not at v / 2
    near = ROBOT_RADIUS - TURN_SLACK + shield.margin + 0.375 * v * shield.horizon
    wall = _obs(np.minimum(near / np.cos(ANGLES), LIDAR_RANGE))
    px, py = shield.returns(wall)
    assert shield.clearance(px, py, v / 2, 0.0) < shield.margin <= shield.clearance(px, py, v / 4, 0.0)
    assert shield.filter(wall, v, 0.0) in ((0.0, OMEGA_MAX), (0.0, -OMEGA_MAX))  # it turns in place


def test_a_robot_already_too_close_may_still_turn_away() -> None:
    ranges = np.full(LIDAR_RAYS, LIDAR_RANGE)
    ranges[:10] = 0.22  # something at its right side, closer than the margin
    shield = SafetyShield()
    v, w = shield.filter(_obs(ranges), 0.2, 0.8)  # drive on, turning left: away from it
    assert (v, w) != (0.0, 0.0)
    px, py = shield.returns(_obs(ranges))
    assert shield.clearance(px, py, v, w) >= shield.clearance(px, py, 0.0, 0.0) - 1e-9


def test_what_is_ahead_keeps_out_of_the_turning_circle_and_what_is_beside_need_not() -> None:
    ahead = P3DX.clearance_to_turn(np.array([ROBOT_LENGTH / 2 + 0.03]), np.array([0.0]))[0]
    beside = P3DX.clearance_to_turn(np.array([0.0]), np.array([ROBOT_WIDTH / 2 + 0.03]))[0]
    assert ahead == pytest.approx(ROBOT_LENGTH / 2 + 0.03 - ROBOT_RADIUS + TURN_SLACK)
    assert ahead < 0.01 < beside == pytest.approx(0.03)


def test_a_round_robot_is_kept_its_margin_at_the_sides_where_the_box_has_room() -> None:
    """The policy drives another robot behind a shield told its shape. A return 0.27 m to the left is
    8 cm off the P3-DX box's side (half its width: 0.19 m), 2 cm off a disc of 0.25 m radius: a
    swerve toward it passes for the box, not for the disc, and the policy drives each so."""
    disc = Footprint("disc", radius=0.25)
    ranges = _points((0.0, 0.27))
    swerve = (0.25, OMEGA_MAX)
    assert SafetyShield().filter(_obs(ranges), *swerve) == swerve
    round_guard = SafetyShield(footprint=disc)
    v, w = round_guard.filter(_obs(ranges), *swerve)
    px, py = round_guard.returns(_obs(ranges))
    assert (v, w) != swerve and round_guard.clearance(px, py, v, w) >= round_guard.clearance(px, py, 0.0, 0.0)
    d, angle = 3.0, 1.2  # a target to the left
    command = load_policy(shield=False, turn_first=False)(ranges, d, angle, 0.0, 0.0)
    driven = load_policy(turn_first=False, footprint=disc)(ranges, d, angle, 0.0, 0.0)
    assert driven == SafetyShield(footprint=disc).filter(_obs(ranges), *command)
    assert navigation("rtd3", footprint=disc).shield.footprint == disc  # as the agents drive
    with pytest.raises(ValueError):
        Footprint("disc")  # of no size


def test_turning_in_place_sweeps_the_corners() -> None:
    shield = SafetyShield()
    px, py = shield.returns(_obs(_points((0.262, 0.1835))))  # just off the front-left corner
    still = shield.clearance(px, py, 0.0, 0.0)
    assert shield.clearance(px, py, 0.0, -OMEGA_MAX) < still - 0.005  # turning right swings the corner at it
    assert shield.clearance(px, py, 0.0, OMEGA_MAX) >= still  # turning left swings it away


def test_what_went_out_of_view_is_remembered() -> None:
    beside = _points((0.01, 0.215))  # 2.5 cm off its left side, and behind it after a tick of driving on
    empty = np.full(LIDAR_RAYS, LIDAR_RANGE)
    shield = SafetyShield()
    assert shield.filter(_obs(beside), V_MAX, 0.0) == (V_MAX, 0.0)
    turn_right = (0.0, -OMEGA_MAX)  # would swing its rear-left corner into what it passed
    later = _obs(empty, v=V_MAX)
    assert SafetyShield().filter(later, *turn_right) == turn_right  # a shield that never saw it
    assert shield.filter(later, *turn_right) != turn_right


def drive_there(spec: MissionSpec, goal: tuple[float, float], ticks: int) -> tuple[bool, int, int]:
    """Whether the shipped controller gets robot 0 of `spec`, in the realistic world, to within 0.3 m
    of `goal` in `ticks`; its collisions, its backups."""
    controller = navigation("rtd3", None, spec.dt, Ramp(), LIDAR_ERROR)
    lidar = LidarGeometry()
    with World(spec, realism=Realism(seed=0)) as world:
        for _ in range(ticks):
            r, odom = world.robots[0], world.odometry(0)
            dist, angle = goal_polar(r.x, r.y, r.yaw, *goal)
            if dist < 0.3:
                break
            obs = Observation.from_raw(
                tuple(world.scans()[0]), dist, angle, odom.v, odom.omega, lidar.angle_min, lidar.increment
            )
            world.step({0: controller(obs)})
        return dist < 0.3, world.robots[0].collisions, controller.shield.backups


def drive_home_from_a_pocket(monkeypatch, backup: bool, room: bool) -> tuple[bool, int, int]:
    """Exploring seed 0 in the realistic world: robot 2 came to stand between a cylinder and the north
    wall, its goal behind it, the cylinder inside the circle its corners sweep. Whether the shipped
    controller gets it to within 0.3 m of the goal in 60 s, its collisions, its backups; with a shield
    that backs up when boxed in or not, and makes room to turn the policy's way (`room`) or not."""
    spec = replace(generate(3, 0, FLEET, arena=10.0), starts=(Pose2D(x=3.34, y=4.49, yaw=0.1),))
    with monkeypatch.context() as m:
        if not backup:
            m.setattr(shield_module, "BOXED_TICKS", 10**9)
        if not room:
            m.setattr(SafetyShield, "room", lambda *_: None)
        return drive_there(spec, (0.92, 1.97), 600)


def test_a_robot_boxed_in_backs_out_and_goes_on(monkeypatch) -> None:
    assert drive_home_from_a_pocket(monkeypatch, backup=False, room=False)[0] is False  # stuck for good
    arrived, collisions, backups = drive_home_from_a_pocket(monkeypatch, backup=True, room=False)
    assert arrived and collisions == 0 and backups >= 1
    # making room to turn its way first, it is never boxed in
    assert drive_home_from_a_pocket(monkeypatch, backup=True, room=True) == (True, 0, 0)


def test_a_robot_with_a_cylinder_at_its_front_left_corner_backs_off_and_turns_to_its_target_left() -> None:
    """The turn left sweeps the front-left corner into the cylinder: the shield's escape turned the
    robot right, away from it, and the policy (turning first to its target) back left, over and over
    (a robot exploring was wedged so 60 s; here 44 s, backed out four times when boxed in). Backed
    off a little first, then turned left, it is there within 10 s (in 8.4 s), never boxed in."""
    spec = MissionSpec(
        obstacles=(Obstacle(shape="cylinder", x=0.2, y=0.36, size_x=0.3, size_y=0.3),), starts=(Pose2D(),)
    )
    target = (2.5 * math.cos(1.6), 2.5 * math.sin(1.6))  # 2.5 m away, 1.6 rad to the left
    assert drive_there(spec, target, 100) == (True, 0, 0)
