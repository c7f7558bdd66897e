"""The world's ground truth on the map's grid, and how well a map matches it.

- `coverage`: the share of the arena's free cells that the map knows (free or occupied);
- `map_iou`: the IoU of occupied cells with a one-cell tolerance. A lidar sees the surfaces of walls
  and obstacles, never their insides, so the true occupied cells are the surface cells (occupied,
  with a free neighbour). A mapped occupied cell counts as right when a true one lies within one
  cell of it (8-neighbourhood); a true one counts as missed when no mapped one does:
  IoU = right / (mapped + missed).
"""

from __future__ import annotations

import math

import numpy as np

from base.platform import WALL_THICKNESS
from mapping.grid import GridSpec, known_free, known_occupied
from protocol.messages import MissionSpec


def truth(spec: MissionSpec, grid: GridSpec) -> tuple[np.ndarray, np.ndarray]:
    """(free, occupied) masks of the grid's cells, by cell centre. Cells beyond the walls are neither."""
    x, y = grid.centres()
    half = spec.arena / 2
    inside = (np.abs(x) < half) & (np.abs(y) < half)
    occupied = ~inside & (np.abs(x) < half + WALL_THICKNESS) & (np.abs(y) < half + WALL_THICKNESS)
    for ob in spec.obstacles:
        dx, dy = x - ob.x, y - ob.y
        if ob.shape == "cylinder":
            occupied |= np.hypot(dx, dy) <= ob.size_x / 2
        else:
            c, s = math.cos(ob.yaw), math.sin(ob.yaw)
            u, v = c * dx + s * dy, -s * dx + c * dy
            occupied |= (np.abs(u) <= ob.size_x / 2) & (np.abs(v) <= ob.size_y / 2)
    return inside & ~occupied, occupied


def _neighbours(mask: np.ndarray, diagonal: bool) -> np.ndarray:
    """Cells with a `mask` cell among their 4 (or 8) neighbours, or themselves in it."""
    out = mask.copy()
    padded = np.pad(mask, 1)
    h, w = mask.shape
    for di in (-1, 0, 1):
        for dj in (-1, 0, 1):
            if (di or dj) and (diagonal or not (di and dj)):
                out |= padded[1 + di : 1 + di + h, 1 + dj : 1 + dj + w]
    return out


def surface(free: np.ndarray, occupied: np.ndarray) -> np.ndarray:
    """Occupied cells that touch a free cell: what a lidar can see."""
    return occupied & _neighbours(free, diagonal=False)


def score(logodds: np.ndarray, spec: MissionSpec, grid: GridSpec) -> dict[str, float]:
    """`coverage` and `map_iou` of a merged map against the mission's true layout."""
    free, occupied = truth(spec, grid)
    seen = known_free(logodds) | known_occupied(logodds)
    mapped = known_occupied(logodds)
    true = surface(free, occupied)
    right = int((mapped & _neighbours(true, diagonal=True)).sum())
    missed = int((true & ~_neighbours(mapped, diagonal=True)).sum())
    total = int(mapped.sum()) + missed
    return {
        "coverage": round(float((seen & free).sum() / max(free.sum(), 1)), 4),
        "map_iou": round(right / total, 4) if total else 0.0,
    }
