"""Mission layouts: where obstacles, robot starts, goals and homes go, by seed and curriculum level.

Pure NumPy; the PyBullet scene is built from a layout by `world.core.World`. A layout is the
protocol's `MissionSpec`, the same description the world process serves to agents and tools.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from base.platform import DT, WALL_MARGIN
from protocol.messages import MissionSpec, Obstacle, Pose2D

ROBOT_CLEARANCE = 0.75  # free radius kept around starts, goals and homes (m)


@dataclass(frozen=True)
class Level:
    """One rung of the curriculum (and the fleet's default arena)."""

    obstacles: int = 6
    size: tuple[float, float] = (0.2, 1.0)  # obstacle width range (m)
    goal_distance: tuple[float, float] = (3.0, 8.0)
    gap: float = 0.9  # free space kept between obstacles (m)
    fixed_layout: bool = False  # the same obstacles whatever the seed


#: The fleet's default (`dream run`): sparse obstacles, far goals, gaps wide enough for two robots.
FLEET = Level()
#: The curriculum, easiest first; its last level is the evaluation default.
CURRICULUM: tuple[Level, ...] = (
    Level(obstacles=4, goal_distance=(1.0, 3.0), fixed_layout=True),
    Level(obstacles=8, goal_distance=(2.0, 5.0), gap=0.8),
    Level(obstacles=14, goal_distance=(3.0, 8.0), gap=0.7),
    Level(obstacles=20, goal_distance=(3.0, 8.0), gap=0.6),
)
#: The harder evaluation setting where reactive control meets local minima.
CLUTTER = Level(obstacles=30, goal_distance=(3.0, 8.0), gap=0.5)

_FIXED = (  # level 0's layout in a 10 m arena: four pillars around the centre
    Obstacle(shape="box", x=-2.5, y=-2.5, size_x=1.0, size_y=1.0),
    Obstacle(shape="box", x=2.5, y=2.5, size_x=1.0, size_y=1.0),
    Obstacle(shape="cylinder", x=-2.5, y=2.5, size_x=0.8, size_y=0.8),
    Obstacle(shape="cylinder", x=2.5, y=-2.5, size_x=0.8, size_y=0.8),
)


def obstacle_radius(ob: Obstacle) -> float:
    """Radius of the circle that encloses the obstacle's footprint."""
    if ob.shape == "cylinder":
        return ob.size_x / 2
    return math.hypot(ob.size_x, ob.size_y) / 2


class LayoutError(RuntimeError):
    """No layout with the requested spacing was found: the arena is too crowded."""


DOCKS = ("start", "apart")


def generate(
    robots: int,
    seed: int,
    level: Level = FLEET,
    arena: float = 10.0,
    dt: float = DT,
    goal_radius: float = 0.3,
    tries: int = 20_000,
    docks: str = "start",
) -> MissionSpec:
    """A random layout with `robots` starts and one goal per robot; the home docks are the starts, or
    (`docks="apart"`) points of their own, drawn last so that the rest of the layout is the same.

    Points keep `ROBOT_CLEARANCE` from every obstacle and twice that from each other, so that a
    robot waiting at home or at a goal never blocks another robot's way in.
    """
    if docks not in DOCKS:
        raise ValueError(f"docks must be one of {DOCKS}, got {docks!r}")
    rng = np.random.default_rng(seed)
    half = arena / 2 - WALL_MARGIN
    if half < 0:
        raise LayoutError(f"no room for robots in a {arena} m arena: its walls keep {WALL_MARGIN} m clear")
    points: list[tuple[float, float]] = []

    def free_point(ok=lambda x, y: True) -> tuple[float, float]:
        for _ in range(tries):
            x, y = rng.uniform(-half, half, 2)
            if all(math.hypot(x - px, y - py) >= 2 * ROBOT_CLEARANCE for px, py in points) and ok(x, y):
                points.append((float(x), float(y)))
                return float(x), float(y)
        raise LayoutError(f"no room for {robots} robots and goals in a {arena} m arena")

    starts = []
    for _ in range(robots):
        x, y = free_point()
        starts.append(Pose2D(x=x, y=y, yaw=float(rng.uniform(-math.pi, math.pi))))
    goals = []
    lo, hi = level.goal_distance
    for s in starts:
        x, y = free_point(lambda x, y, s=s: lo <= math.hypot(x - s.x, y - s.y) <= hi)
        goals.append(Pose2D(x=x, y=y, yaw=0.0))

    obstacles = list(_FIXED) if level.fixed_layout else []
    while len(obstacles) < level.obstacles:
        for _ in range(tries):
            ob = _random_obstacle(rng, level, arena)
            r = obstacle_radius(ob)
            if all(math.hypot(ob.x - px, ob.y - py) >= r + ROBOT_CLEARANCE for px, py in points) and all(
                math.hypot(ob.x - o.x, ob.y - o.y) >= r + obstacle_radius(o) + level.gap for o in obstacles
            ):
                obstacles.append(ob)
                break
        else:
            raise LayoutError(f"no room for {level.obstacles} obstacles in a {arena} m arena")
    homes = starts
    if docks == "apart":

        def clear(x: float, y: float) -> bool:
            return all(math.hypot(x - o.x, y - o.y) >= obstacle_radius(o) + ROBOT_CLEARANCE for o in obstacles)

        homes = [Pose2D(x=x, y=y, yaw=0.0) for x, y in (free_point(clear) for _ in range(robots))]
    return MissionSpec(
        seed=seed,
        arena=arena,
        dt=dt,
        obstacles=tuple(obstacles),
        starts=tuple(starts),
        goals=tuple(goals),
        homes=tuple(homes),
        assignment=tuple(range(robots)),
        goal_radius=goal_radius,
    )


def _random_obstacle(rng: np.random.Generator, level: Level, arena: float) -> Obstacle:
    lo, hi = level.size
    half = arena / 2 - hi / 2
    x, y = rng.uniform(-half, half, 2)
    if rng.random() < 0.5:
        d = float(rng.uniform(lo, hi))
        return Obstacle(shape="cylinder", x=float(x), y=float(y), size_x=d, size_y=d)
    return Obstacle(
        shape="box",
        x=float(x),
        y=float(y),
        yaw=float(rng.uniform(-math.pi, math.pi)),
        size_x=float(rng.uniform(lo, hi)),
        size_y=float(rng.uniform(lo, hi)),
    )
