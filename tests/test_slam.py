"""Scan-to-map localization: one robot drives a loop through a real PyBullet layout with a noisy lidar
and drifting odometry, maps at its estimated pose as an agent does, and must stay within centimetres
of the truth; and the cases where matching must not move the pose.

`python tests/test_slam.py` measures the same loop for several noise draws and lidar range offsets:
position errors with matching and dead reckoning, and CPU time per `Localizer.locate` call.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pytest

from base.platform import OMEGA_MAX, V_MAX, LidarGeometry, wrap_angle
from mapping.grid import GridSpec, LocalGrid
from protocol.messages import Pose2D
from slam.localizer import REBUILD_EVERY, Localizer, compose, inverse
from slam.matcher import NearestMap, match, scan_hits
from world.core import World
from world.scenario import FLEET, generate

LIDAR = LidarGeometry()
GRID = GridSpec.for_arena(10.0)
ARGS = (LIDAR.angle_min, LIDAR.increment, LIDAR.range_max)
SPEC = generate(1, 0, FLEET, arena=10.0)
#: A loop through the layout of seed 0 (its six obstacles clear by 0.4 m or more), back to the start.
WAYPOINTS = ((-3.2, -3.2), (-1.0, -0.5), (-0.5, 3.5), (2.0, 2.0), (3.5, -1.0), (3.0, -3.5), (1.2, -2.0))
SCALE = 1.02  # odometry's distance per true distance
HEADING_DRIFT = 0.01  # rad of odometry heading per metre driven
FUSE_EVERY = 2  # ticks between scans fused into the map, as `agents.mapper` does


@dataclass
class Drive:
    truth: np.ndarray  # (ticks, 3) true pose at each scan
    odom: np.ndarray  # (ticks, 3) drifting odometry at each scan
    scans: np.ndarray  # (ticks, rays) noisy ranges
    distance: float  # m driven


def noisy(exact: np.ndarray, rng: np.random.Generator, offset: float) -> np.ndarray:
    """The lidar the world will give: 5 mm noise, a fixed range offset, 1 % of returns lost."""
    ranges = exact + offset + rng.normal(0.0, 0.005, exact.shape)
    lost = (rng.random(exact.shape) < 0.01) | (exact >= LIDAR.range_max)
    return np.where(lost, LIDAR.range_max, np.clip(ranges, 0.0, LIDAR.range_max))


def steer(x: float, y: float, yaw: float, goal: tuple[float, float]) -> tuple[float, float]:
    """Toward `goal` on the true pose: turn on the spot when far off the bearing, else drive and steer."""
    off = wrap_angle(math.atan2(goal[1] - y, goal[0] - x) - yaw)
    return V_MAX * max(0.0, 1.0 - abs(off) / 0.4), float(np.clip(2.0 * off, -OMEGA_MAX, OMEGA_MAX))


def drive(seed: int = 1, offset: float = 0.0) -> Drive:
    """The scripted loop: true poses, noisy scans, and odometry drifting from the true increments."""
    rng = np.random.default_rng(seed)
    truth, odom, scans = [], [], []
    start = SPEC.starts[0]
    o = (start.x, start.y, start.yaw)
    with World(SPEC) as world:
        robot = world.robots[0]
        for goal in WAYPOINTS:
            while math.hypot(goal[0] - robot.x, goal[1] - robot.y) > 0.15:
                before = (robot.x, robot.y, robot.yaw)
                truth.append(before)
                odom.append(o)
                scans.append(noisy(world.scans()[0], rng, offset))
                assert not world.step({0: steer(*before, goal)}), "the scripted path hit something"
                assert len(truth) < 2000, "the scripted path does not reach its waypoints"
                moved = math.hypot(robot.x - before[0], robot.y - before[1])
                turned = wrap_angle(robot.yaw - before[2])
                d = SCALE * moved + rng.normal(0.0, 0.002) * math.sqrt(moved)
                t = turned + HEADING_DRIFT * moved + rng.normal(0.0, 0.002) * math.sqrt(moved)
                o = compose(o, (d * math.cos(t / 2), d * math.sin(t / 2), t))
        distance = robot.distance
    return Drive(np.array(truth), np.array(odom), np.array(scans), distance)


@pytest.fixture(scope="module")
def path() -> Drive:
    return drive()


def replay(path: Drive, matching: bool) -> tuple[np.ndarray, Localizer]:
    """Localize along the path, mapping at the estimated pose every `FUSE_EVERY` ticks like an agent."""
    own = LocalGrid(GRID)
    loc = Localizer(GRID, match=matching)
    version = 0
    poses = []
    for tick, (odom, ranges) in enumerate(zip(path.odom, path.scans)):
        pose = loc.locate(tuple(odom), ranges, *ARGS, own.logodds, version)
        if tick % FUSE_EVERY == 0:
            own.integrate(*pose, ranges, *ARGS)
            version += 1
        poses.append(pose)
    return np.array(poses), loc


def errors(path: Drive, poses: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Position (m) and heading (rad) error at each scan."""
    position = np.hypot(*(poses[:, :2] - path.truth[:, :2]).T)
    heading = np.abs((poses[:, 2] - path.truth[:, 2] + math.pi) % (2 * math.pi) - math.pi)
    return position, heading


def test_the_path_is_long_and_turns(path: Drive) -> None:
    assert path.distance >= 15.0
    assert np.ptp(np.unwrap(path.truth[:, 2])) > 2 * math.pi  # a full loop and more of turning


def test_matching_holds_the_pose_along_the_path(path: Drive) -> None:
    poses, loc = replay(path, matching=True)
    position, heading = errors(path, poses)
    assert position.max() < 0.10, f"max position error {position.max():.3f} m"
    assert math.degrees(heading[-1]) < 2.0, f"final heading error {math.degrees(heading[-1]):.2f}°"
    assert loc.accepted > 0.9 * len(poses)


def test_dead_reckoning_drifts_on_the_same_path(path: Drive) -> None:
    poses, loc = replay(path, matching=False)
    np.testing.assert_array_equal(poses, path.odom)
    position, _ = errors(path, poses)
    assert position[-1] > 0.3, f"dead reckoning ends only {position[-1]:.3f} m off"
    assert loc.accepted == loc.rejected == 0 and loc.correction == (0.0, 0.0, 0.0)


def survey(pose: tuple[float, float, float], at: tuple[float, float, float] | None = None) -> LocalGrid:
    """A map of the layout from exact scans turning on the spot at `pose`, fused as if taken at `at`."""
    at = at or pose
    own = LocalGrid(GRID)
    with World(SPEC) as world:
        for turn in (0.0, math.pi / 2, math.pi, -math.pi / 2):
            world.place_robot(0, Pose2D(x=pose[0], y=pose[1], yaw=pose[2] + turn))
            own.integrate(at[0], at[1], at[2] + turn, world.scans()[0], *ARGS)
    return own


def exact_scan(pose: tuple[float, float, float]) -> np.ndarray:
    with World(SPEC) as world:
        world.place_robot(0, Pose2D(x=pose[0], y=pose[1], yaw=pose[2]))
        return world.scans()[0]


HERE = (2.5, -3.0, -0.6)  # facing the corner at (5, -5): two walls in view


def test_a_match_pulls_a_wrong_prediction_back() -> None:
    near = NearestMap(GRID, survey(HERE).logodds)
    scan = scan_hits(exact_scan(HERE), *ARGS)
    fit = match(near, scan, (HERE[0] + 0.12, HERE[1] - 0.08, HERE[2] + 0.06))
    assert fit.accepted and fit.inliers > 0.9 * fit.hits and fit.held == 0
    # within half a cell's diagonal: the map holds the cells that the surfaces lie in, no finer
    assert math.hypot(fit.pose[0] - HERE[0], fit.pose[1] - HERE[1]) < 0.04
    assert abs(fit.pose[2] - HERE[2]) < math.radians(0.5)


def test_a_lone_wall_corrects_across_it_and_keeps_the_prediction_along_it() -> None:
    """A wall at x = 1.025 (on cell centres), seen from the origin facing it: y is anyone's guess."""
    logodds = np.zeros(GRID.shape, dtype=np.int8)
    _, column = GRID.cell_of(np.array([1.025]), np.array([0.0]))
    logodds[:, column[0]] = 40
    angles = LIDAR.angles()
    ranges = np.where(np.cos(angles) > 1.025 / 4.9, 1.025 / np.maximum(np.cos(angles), 1e-9), LIDAR.range_max)
    fit = match(NearestMap(GRID, logodds), scan_hits(ranges, *ARGS), (0.06, 0.2, 0.03))
    assert fit.accepted and fit.held == 1
    assert fit.pose == pytest.approx((0.0, 0.2, 0.0), abs=0.005)


def test_no_map_a_wrong_map_or_a_blind_scan_leave_the_odometry() -> None:
    scan = exact_scan(HERE)
    odom = (HERE[0] + 0.15, HERE[1], HERE[2])  # off the truth: a match would move it
    good = survey(HERE).logodds
    cases = [  # the scan, the map, and whether a fit is tried (and rejected)
        (scan, None, False),
        (scan, np.zeros(GRID.shape, dtype=np.int8), False),
        (scan, survey((-2.0, 2.5, 2.0)).logodds, True),  # another part of the arena
        (scan, survey(HERE, at=(HERE[0] + 0.6, HERE[1], HERE[2] + 0.3)).logodds, True),  # a map 0.6 m off
        (np.full(LIDAR.rays, LIDAR.range_max), good, False),  # no returns
        (np.full(LIDAR.rays, np.nan), good, False),
        (np.full(LIDAR.rays, 0.01), good, False),  # blinded up close
    ]
    for ranges, logodds, tried in cases:
        loc = Localizer(GRID)
        assert loc.locate(odom, ranges, *ARGS, logodds, 0) == pytest.approx(odom, abs=1e-12)
        assert loc.correction == pytest.approx((0.0, 0.0, 0.0), abs=1e-12)
        assert (loc.accepted, loc.rejected, loc.skipped) == ((0, 1, 0) if tried else (0, 0, 1))
    loc = Localizer(GRID)
    pose = loc.locate(odom, scan, *ARGS, good, 0)  # the good map does move it, and the correction with it
    assert math.hypot(pose[0] - odom[0], pose[1] - odom[1]) > 0.1 and loc.accepted == 1
    assert compose(loc.correction, odom) == pytest.approx(pose)


def test_a_fit_may_move_the_estimate_only_as_far_as_the_odometry_can_have_drifted() -> None:
    """A robot standing still, its estimate fitted, whose map suddenly says it is 0.15 m off (a wrong
    fit: peers passing an explorer pulled it 0.17 m in one scan): the jump is refused, the estimate
    moves at most the allowance a scan (`SHIFT_FLOOR`, growing by `SHIFT_PER_REJECT` for each scan
    refused in a row), and consistent evidence wins in the end."""
    scan, odom = exact_scan(HERE), HERE
    loc = Localizer(GRID)
    last = loc.locate(odom, scan, *ARGS, survey(HERE).logodds, 0)
    assert last == pytest.approx(HERE, abs=0.04)
    shifted = survey(HERE, at=(HERE[0] + 0.15, HERE[1], HERE[2])).logodds
    for _ in range(30):
        allowed = loc.allowance()[0]
        pose = loc.locate(odom, scan, *ARGS, shifted, 1)
        assert math.dist(pose[:2], last[:2]) <= allowed + 1e-9
        last = pose
    assert loc.rejected >= 1, "the jump itself is refused"
    assert pose[0] == pytest.approx(HERE[0] + 0.15, abs=0.04), "consistent evidence wins in the end"


def test_hits_on_a_peer_are_not_matched() -> None:
    """The hits within `PEER_RADIUS` of a peer's estimate are left out of the fit."""
    ranges = exact_scan(HERE)
    loc = Localizer(GRID)
    loc.locate(HERE, ranges, *ARGS, survey(HERE).logodds, 0)
    all_hits = loc.last.hits
    loc.locate(HERE, ranges, *ARGS, survey(HERE).logodds, 0, peers=[(4.8, -3.5)])  # by the east wall
    assert 0 < loc.last.hits < all_hits


def test_the_map_is_reindexed_only_when_it_changed_and_not_every_scan() -> None:
    logodds = survey(HERE).logodds
    scan = exact_scan(HERE)
    loc = Localizer(GRID)
    for _ in range(3 * REBUILD_EVERY):
        loc.locate(HERE, scan, *ARGS, logodds, 7)
    assert loc.rebuilds == 1
    for version in range(3 * REBUILD_EVERY):
        loc.locate(HERE, scan, *ARGS, logodds, version)
    assert loc.rebuilds == 4
    assert [rebuilt for _, rebuilt in loc.timings].count(True) == 4


def test_correction_is_map_to_odom() -> None:
    a, b = (1.0, -2.0, 2.5), (0.3, 0.7, -3.0)
    assert compose(inverse(a), compose(a, b)) == pytest.approx(b)
    assert compose(a, inverse(a)) == pytest.approx((0.0, 0.0, 0.0))


def benchmark(seeds: range = range(1, 5), offsets: tuple[float, ...] = (-0.015, 0.0, 0.015)) -> None:
    """Print the loop's errors with matching and dead reckoning, and the CPU time per locate call."""
    print("offset  seed  metres  matching RMSE / max   dead reckoning RMSE / max")
    rebuilt: list[float] = []
    plain: list[float] = []
    for offset in offsets:
        for seed in seeds:
            run = drive(seed, offset)
            poses, loc = replay(run, matching=True)
            matched, _ = errors(run, poses)
            reckoned, _ = errors(run, replay(run, matching=False)[0])
            print(
                f"{offset * 1000:+4.0f} mm  {seed:4d}  {run.distance:6.1f}  "
                f"{np.sqrt(np.mean(matched**2)):.3f} / {matched.max():.3f} m      "
                f"{np.sqrt(np.mean(reckoned**2)):.3f} / {reckoned.max():.3f} m"
            )
            for cpu, fresh in loc.timings:
                (rebuilt if fresh else plain).append(cpu * 1000)
    everything = rebuilt + plain
    for name, ms in (("all calls", everything), ("without a rebuild", plain), ("with a rebuild", rebuilt)):
        print(f"locate, {name:18s}: median {np.median(ms):.2f} ms, p90 {np.percentile(ms, 90):.2f} ms ({len(ms)})")


if __name__ == "__main__":
    benchmark()
