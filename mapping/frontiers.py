"""Exploration goals from the merged map's frontiers.

The goals of an exploration mission are the points of a fixed lattice over the arena, the same for
every robot (so that goal ids mean the same everywhere). A lattice point is *open* when the merged
map says a robot can stand there (every cell within `CLEAR_M` known free) and turn round anywhere
it may stop for it (nothing seen within `ROOM_M`), and that something is
left to see near it (at least `MIN_FRONTIER` frontier cells, known free beside unknown, within
`REACH_M`). The arena's size is known: what lies beyond its walls is not left to see, nor the
cells at their very face, which grazing rays leave half seen. Open points are a pure function of
the merged map, so robots holding the same maps agree on them; the allocator shares them out.
"""

from __future__ import annotations

import numpy as np

from base.platform import WALL_MARGIN
from mapping.grid import CELL, GridSpec, known_free, known_occupied

SPACING_M = 1.0  # lattice pitch
EDGE_M = WALL_MARGIN  # the lattice keeps this far from the walls
CLEAR_M = 0.4  # free radius a goal needs: the robot's footprint and a little
#: No occupied cell this close to a goal: a robot stops up to the goal radius (0.3 m) short of it,
#: and a forward-only robot must then turn round where it stands (its corners sweep 0.29 m). A goal
#: 0.48 m from a cylinder (exploring, seed 4) left a robot wedged between it and the walls for 540 s.
#: Below EDGE_M, so that the walls never close a point.
ROOM_M = 0.6
REACH_M = 1.5  # frontier cells this close make a point worth visiting
MIN_FRONTIER = 8  # ... at least this many (0.4 m of frontier at 5 cm cells)


def lattice(arena: float, spacing: float = SPACING_M, edge: float = EDGE_M) -> np.ndarray:
    """(N, 2) lattice points, row by row: evenly spread, `edge` from the walls, at most `spacing` apart."""
    half = arena / 2 - edge
    n = int(np.ceil(round(2 * half / spacing, 6))) + 1
    line = np.linspace(-half, half, n)
    xs, ys = np.meshgrid(line, line)
    return np.stack([xs.ravel(), ys.ravel()], axis=1)


def interior(grid: GridSpec, arena: float, face: float = 2 * CELL) -> np.ndarray:
    """Cells more than `face` inside the arena's walls."""
    x, y = grid.centres()
    return (np.abs(x) < arena / 2 - face) & (np.abs(y) < arena / 2 - face)


def frontier_cells(logodds: np.ndarray, inside: np.ndarray) -> np.ndarray:
    """Known free cells with an unknown 4-neighbour `inside` the arena."""
    free = known_free(logodds)
    unknown = ~free & ~known_occupied(logodds) & inside
    padded = np.pad(unknown, 1)
    h, w = logodds.shape
    beside = padded[:-2, 1:-1] | padded[2:, 1:-1] | padded[1:-1, :-2] | padded[1:-1, 2:]
    return free & beside[:h, :w]


def _disc_counts(mask: np.ndarray, grid: GridSpec, points: np.ndarray, radius: float) -> tuple[np.ndarray, int]:
    """How many `mask` cells lie within `radius` of each point, and how many cells such a disc has."""
    r = int(np.ceil(radius / grid.resolution))
    offs = np.arange(-r, r + 1)
    di, dj = np.meshgrid(offs, offs, indexing="ij")
    disc = (di**2 + dj**2) * grid.resolution**2 <= radius**2
    di, dj = di[disc], dj[disc]
    rows, cols = grid.cell_of(points[:, 0], points[:, 1])
    ii, jj = rows[:, None] + di[None, :], cols[:, None] + dj[None, :]
    inside = (ii >= 0) & (ii < grid.height) & (jj >= 0) & (jj < grid.width)
    hits = np.zeros(ii.shape, dtype=bool)
    hits[inside] = mask[ii[inside], jj[inside]]
    return hits.sum(axis=1), int(disc.sum())


def open_points(logodds: np.ndarray, grid: GridSpec, points: np.ndarray, inside: np.ndarray) -> list[int]:
    """Ids of the lattice points that are worth visiting now (`inside`: the arena's `interior`)."""
    free_near, disc = _disc_counts(known_free(logodds), grid, points, CLEAR_M)
    occupied_near, _ = _disc_counts(known_occupied(logodds), grid, points, ROOM_M)
    frontier_near, _ = _disc_counts(frontier_cells(logodds, inside), grid, points, REACH_M)
    return [
        int(i) for i in np.flatnonzero((free_near == disc) & (occupied_near == 0) & (frontier_near >= MIN_FRONTIER))
    ]
