"""Mission layouts: where obstacles, robot starts, goals and homes go, by seed and curriculum level.

Pure NumPy (and `mapping`'s path search, to check that a dense layout is solvable); the PyBullet
scene is built from a layout by `world.core.World`. A layout is the protocol's `MissionSpec`, the
same description the world process serves to agents and tools.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from base.platform import DT, ROBOT_WIDTH, WALL_MARGIN
from mapping.grid import GridSpec
from mapping.paths import clearance, shortest_path, taut_length
from mapping.truth import truth
from protocol.messages import MissionSpec, Obstacle, Pose2D

ROBOT_CLEARANCE = 0.75  # free radius kept around starts, goals and homes (m)
#: How far a robot's centre must keep from every occupied cell for `solvable`: half the P3-DX's
#: width is the least any gap it drives through must leave on either side (it passes a gap aligned
#: with it, not turning), and 3 cm more covers the 5 cm grid's rounding (a cell counts as occupied
#: by its centre, so a rasterized surface lies up to about half a cell off the true one).
FIT = ROBOT_WIDTH / 2 + 0.03
DENSE_JITTER = 0.04  # m each way: how far a dense field's cylinder strays from its grid point
DENSE_CLOSED = 0.4  # the share of a dense field's gaps closed by two more cylinders
DENSE_STRIP = 1.2  # m: depth of the strips beside a dense field where starts (and goals) may lie
DENSE_DRAWS = 100  # dense fields drawn for one layout before giving up on finding a solvable one
#: The longest way through a dense field, over the straight line: the RL env's episodes last twice the
#: straight line's driving time at full speed, so that a quarter of it is left for turns and slow passages.
DENSE_DETOUR = 1.5


@dataclass(frozen=True)
class Level:
    """One rung of the curriculum (and the fleet's default arena)."""

    obstacles: int = 6
    size: tuple[float, float] = (0.2, 1.0)  # obstacle width range (m)
    goal_distance: tuple[float, float] = (3.0, 8.0)
    gap: float = 0.9  # free space kept between obstacles (m)
    fixed_layout: bool = False  # the same obstacles whatever the seed
    dense: bool = False  # a field of thin cylinders (`size`, `gap`) between starts and goals, not `obstacles`
    #: An episode's time limit in straight-line driving times to the goal at top speed (`agents.rtd3.env`)
    time_factor: float = 2.0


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
#: Thin cylinders wall to wall between starts and goals: passages from the robot's width + 10 cm,
#: dead ends and U-shaped pockets where some gaps are closed (see `_dense_obstacles`).
#: Its time limit is eight straight-line times: the BARN score's floor is at 8 t_opt, and t_opt is at
#: most 1.5 straight-line times here (`DENSE_DETOUR`), so a robot has more than 5 t_opt to get through.
DENSE = Level(
    obstacles=0, size=(0.10, 0.20), goal_distance=(5.0, 9.0), gap=ROBOT_WIDTH + 0.1, dense=True, time_factor=8.0
)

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
    robot waiting at home or at a goal never blocks another robot's way in. A `dense` level puts the
    starts west of its field and the goals east of it, and draws fields until `solvable`.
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

    # a dense field's starts lie west of it, its goals east; other levels' anywhere
    edge = _dense_edge(level, arena) if level.dense else -math.inf
    starts = []
    for _ in range(robots):
        x, y = free_point(lambda x, y: x <= -edge)
        starts.append(Pose2D(x=x, y=y, yaw=float(rng.uniform(-math.pi, math.pi))))
    goals = []
    lo, hi = level.goal_distance
    for s in starts:
        x, y = free_point(lambda x, y, s=s: x >= edge and lo <= math.hypot(x - s.x, y - s.y) <= hi)
        goals.append(Pose2D(x=x, y=y, yaw=0.0))

    obstacles = list(_FIXED) if level.fixed_layout else []
    if level.dense:
        obstacles = _solvable_field(rng, level, arena, starts, goals)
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


def solvable(spec: MissionSpec, detour: float = math.inf) -> bool:
    """Whether every robot has a way from its start to its goal on the layout's true grid, its centre
    kept `FIT` from every occupied cell, at most `detour` times the straight line long (pulled taut):
    a layout where one has none cannot be navigated at all, or not in an episode's time."""
    grid = GridSpec.for_arena(spec.arena)
    free, occupied = truth(spec, grid)
    room = free & (clearance(occupied, grid.resolution) >= FIT)
    for s, g in zip(spec.starts, spec.goals):
        rows, cols = grid.cell_of(np.array([s.x, g.x]), np.array([s.y, g.y]))
        cells = shortest_path(room, (int(rows[0]), int(cols[0])), (int(rows[1]), int(cols[1])))
        if cells is None or taut_length(cells, room, grid.resolution) > detour * math.hypot(g.x - s.x, g.y - s.y):
            return False
    return True


def _dense_pitch(level: Level, arena: float) -> float:
    """The dense field's grid spacing: the arena's width in whole steps, each wide enough that two
    neighbours, jittered toward each other and at their widest, still leave `level.gap` between them."""
    least = level.gap + level.size[1] + 2 * DENSE_JITTER
    return arena / math.floor(arena / least)


def _dense_columns(level: Level, arena: float) -> np.ndarray:
    """x of the dense field's grid columns: centred, as many as leave a `DENSE_STRIP` for the starts
    (and goals) between the field's `ROBOT_CLEARANCE` and the walls' `WALL_MARGIN`."""
    pitch = _dense_pitch(level, arena)
    reach = arena / 2 - WALL_MARGIN - DENSE_STRIP - ROBOT_CLEARANCE - level.size[1] / 2 - DENSE_JITTER
    if reach < 0:
        raise LayoutError(f"no room for a dense field in a {arena} m arena")
    steps = math.floor(2 * reach / pitch)
    return (np.arange(steps + 1) - steps / 2) * pitch


def _dense_edge(level: Level, arena: float) -> float:
    """The least |x| of a start or goal beside a dense field: `ROBOT_CLEARANCE` from its cylinders."""
    return float(_dense_columns(level, arena)[-1]) + DENSE_JITTER + level.size[1] / 2 + ROBOT_CLEARANCE


def _solvable_field(
    rng: np.random.Generator, level: Level, arena: float, starts: list[Pose2D], goals: list[Pose2D]
) -> list[Obstacle]:
    """Dense fields drawn from `rng` until one is `solvable` for every robot within `DENSE_DETOUR`:
    closed gaps can wall the starts off from the goals, or leave only a long way round."""
    for _ in range(DENSE_DRAWS):
        obstacles = _dense_obstacles(rng, level, arena)
        spec = MissionSpec(arena=arena, obstacles=tuple(obstacles), starts=tuple(starts), goals=tuple(goals))
        if solvable(spec, DENSE_DETOUR):
            return obstacles
    raise LayoutError(f"no solvable dense field in {DENSE_DRAWS} draws")


def _dense_obstacles(rng: np.random.Generator, level: Level, arena: float) -> list[Obstacle]:
    """One dense field: cylinders of `level.size` diameters on a jittered square grid whose outermost
    rows are the arena's north and south walls, so that there is no way round it; between grid
    neighbours (and a wall) `level.gap` or more. Then a `DENSE_CLOSED` share of those gaps is closed
    by two cylinders at its thirds, which leaves gaps of under 0.3 m (a third of the spacing, less the
    cylinders), far narrower than the robot: walls of cylinders, with dead ends and U-shaped pockets
    where they meet."""
    pitch = _dense_pitch(level, arena)
    xs = _dense_columns(level, arena)
    ys = np.arange(round(arena / pitch) + 1) * pitch - arena / 2  # the first and the last: the walls
    grid = np.stack(np.meshgrid(xs, ys, indexing="ij"), axis=-1)  # (column, row, xy)
    grid[:, 1:-1] += rng.uniform(-DENSE_JITTER, DENSE_JITTER, grid[:, 1:-1].shape)
    closed_ns = rng.random((len(xs), len(ys) - 1)) < DENSE_CLOSED  # row j to j + 1, walls included
    closed_we = rng.random((len(xs) - 1, len(ys) - 2)) < DENSE_CLOSED  # column i to i + 1, off the walls
    a = np.concatenate([grid[:, :-1][closed_ns], grid[:-1, 1:-1][closed_we]])
    b = np.concatenate([grid[:, 1:][closed_ns], grid[1:, 1:-1][closed_we]])
    centres = np.concatenate([grid[:, 1:-1].reshape(-1, 2), a + (b - a) / 3, a + 2 * (b - a) / 3])
    diameters = rng.uniform(*level.size, len(centres))
    return [
        Obstacle(shape="cylinder", x=float(x), y=float(y), size_x=float(d), size_y=float(d))
        for (x, y), d in zip(centres, diameters)
    ]
