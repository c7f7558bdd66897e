"""Shortest paths on an occupancy grid, for a robot of a given size.

A robot fits where its centre keeps `radius` from every occupied cell: the grid is *inflated* by
the robot (configuration space), and a path is a chain of free cells, 8-connected. Edges cost their
length, more near obstacles (`clearance`): a route through the middle of a passage is worth a few
centimetres more than one that grazes its edge, where a robot that drifts must slow down. Both the
scenario generator (is a layout solvable?), the evaluation (the shortest path's time) and the
agents' route planner (`agents.planner`) use it. Pure NumPy and SciPy.
"""

from __future__ import annotations

import math

import numpy as np

#: the 8 neighbours (row, column) and their lengths in cells
STEPS = ((-1, -1), (-1, 0), (-1, 1), (0, -1), (0, 1), (1, -1), (1, 0), (1, 1))


def clearance(occupied: np.ndarray, resolution: float) -> np.ndarray:
    """Metres from every cell's centre to the nearest occupied cell's (inf when none is)."""
    if not occupied.any():
        return np.full(occupied.shape, np.inf)
    from scipy.ndimage import distance_transform_edt  # here: SciPy takes a third of a second to import

    return distance_transform_edt(~occupied) * resolution


def shortest_path(
    free: np.ndarray,
    start: tuple[int, int],
    goal: tuple[int, int],
    extra: np.ndarray | None = None,
) -> list[tuple[int, int]] | None:
    """The cheapest 8-connected chain of `free` cells from `start` to `goal` (row, column), both ends
    included, or None if none joins them. An edge costs its length in cells times 1 + the mean of its
    two cells' `extra` (a cost per cell, >= 0). A diagonal step must not cut a corner: both cells
    beside it must be free too."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import dijkstra

    h, w = free.shape
    if not (_inside(start, h, w) and _inside(goal, h, w) and free[start] and free[goal]):
        return None
    weight = np.ones(free.shape) if extra is None else 1.0 + extra
    index = np.arange(h * w).reshape(h, w)
    rows, cols, costs = [], [], []
    for di, dj in STEPS:
        a = (slice(max(0, -di), h - max(0, di)), slice(max(0, -dj), w - max(0, dj)))
        b = (slice(max(0, di), h - max(0, -di)), slice(max(0, dj), w - max(0, -dj)))
        ok = free[a] & free[b]
        if di and dj:  # no corner cutting
            ok &= free[b[0], a[1]] & free[a[0], b[1]]
        rows.append(index[a][ok])
        cols.append(index[b][ok])
        costs.append(math.hypot(di, dj) * (weight[a][ok] + weight[b][ok]) / 2)
    graph = coo_matrix((np.concatenate(costs), (np.concatenate(rows), np.concatenate(cols))), shape=(h * w, h * w))
    s, g = int(index[start]), int(index[goal])
    dist, pred = dijkstra(graph.tocsr(), indices=s, return_predecessors=True)
    if not np.isfinite(dist[g]):
        return None
    path = [g]
    while path[-1] != s:
        path.append(int(pred[path[-1]]))
    return [(p // w, p % w) for p in reversed(path)]


def taut_length(cells: list[tuple[int, int]], free: np.ndarray, resolution: float) -> float:
    """Metres along a chain of cells pulled taut over `free` cells. An 8-connected chain is up to 8 %
    longer than the straight line it stands for (at 22.5°), which would flatter every score by as
    much. Three pulls, from alternate ends: one pull cuts no corner beyond the first it reaches, and
    the third takes less than a centimetre more off any layout tried."""
    points = np.asarray(cells, dtype=float)
    for _ in range(3):
        points = _pull(points, free)[::-1]
    return float(np.hypot(*np.diff(points, axis=0).T).sum()) * resolution


def _pull(points: np.ndarray, free: np.ndarray) -> np.ndarray:
    """The chain from its first point straight on to the farthest point of it in sight, and again from
    there; as points a cell or less apart along the new segments, so that the next pull may cut anywhere."""
    out, a = [points[:1]], 0
    while a < len(points) - 1:
        b = a + 1
        while b + 1 < len(points) and in_sight(free, points[a], points[b + 1]):
            b += 1
        n = max(int(np.ceil(np.abs(points[b] - points[a]).max())), 1)
        out.append(points[a] + (points[b] - points[a]) * np.linspace(0.0, 1.0, n + 1)[1:, None])
        a = b
    return np.concatenate(out)


def in_sight(free: np.ndarray, p: np.ndarray, q: np.ndarray) -> bool:
    """Whether the segment between two points (row, column, in cells) stays on `free` cells (sampled
    every half cell)."""
    n = max(int(np.ceil(2 * np.abs(q - p).max())), 1)
    i, j = np.rint(p[:, None] + (q - p)[:, None] * (np.arange(n + 1) / n)).astype(int)
    return bool(free[i, j].all())


def _inside(cell: tuple[int, int], h: int, w: int) -> bool:
    return 0 <= cell[0] < h and 0 <= cell[1] < w
