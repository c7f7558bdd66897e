"""Log-odds occupancy grids: one robot's own map from its scans, and the fleet's merged map.

Log-odds are small integers (units of 0.1 nat): a lidar hit adds `HIT`, a ray passing through a cell
adds `MISS`. Integers make merging exact and the same on every machine: the fleet's map is the sum
of every robot's own map (each robot's observations are independent evidence, and a sum does not
depend on the order in which maps arrive). Cells are `CELL` metres; the grid covers the arena and
its walls with a margin. Pure NumPy: no Zenoh, no PyBullet.
"""

from __future__ import annotations

import math
import zlib
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from protocol.messages import LocalMap

CELL = 0.05  # m per cell (issue: 0.05 m)
HIT = 9  # log-odds of one hit: p(occupied) = 0.71
MISS = -4  # log-odds of one pass-through: p(occupied) = 0.40
LOCAL_LIMIT = 40  # a robot's own map saturates at p = 0.98, so that a moved robot can still be cleared
FREE_BELOW = -2  # merged log-odds at or below this: known free
OCCUPIED_ABOVE = 2  # at or above this: known occupied; in between (mostly 0, never seen): unknown
MARGIN = 0.25  # m of grid beyond the arena's inner walls (the walls are 0.1 m thick)
BAND_ROWS = 32  # rows per map message: a band stays far below the wire's 64 kB limit


class MapError(ValueError):
    """A map band that does not fit the grid it claims to belong to."""


@dataclass(frozen=True)
class GridSpec:
    """Where the grid lies: cell (row i, column j) covers x in origin_x + [j, j+1)·resolution,
    y in origin_y + [i, i+1)·resolution."""

    origin_x: float
    origin_y: float
    width: int
    height: int
    resolution: float = CELL

    @classmethod
    def for_arena(cls, arena: float, resolution: float = CELL) -> GridSpec:
        n = math.ceil(round((arena + 2 * MARGIN) / resolution, 6))
        origin = -(arena / 2 + MARGIN)
        return cls(origin, origin, n, n, resolution)

    @property
    def shape(self) -> tuple[int, int]:
        return self.height, self.width

    def cell_of(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Row and column indices of points (may lie outside the grid)."""
        return (
            np.floor((y - self.origin_y) / self.resolution).astype(np.int64),
            np.floor((x - self.origin_x) / self.resolution).astype(np.int64),
        )

    def centres(self) -> tuple[np.ndarray, np.ndarray]:
        """x and y of every cell centre, each of the grid's shape."""
        xs = self.origin_x + (np.arange(self.width) + 0.5) * self.resolution
        ys = self.origin_y + (np.arange(self.height) + 0.5) * self.resolution
        return np.meshgrid(xs, ys)


class LocalGrid:
    """One robot's own log-odds map, built from its scans only, and sent in bands of rows."""

    def __init__(self, spec: GridSpec) -> None:
        self.spec = spec
        self.logodds = np.zeros(spec.shape, dtype=np.int8)
        self._sent = np.zeros(spec.shape, dtype=np.int8)  # what the peers have of each band
        self._next_band = 0

    def integrate(
        self,
        x: float,
        y: float,
        yaw: float,
        ranges: np.ndarray,
        angle_min: float,
        increment: float,
        range_max: float,
        others: Sequence[tuple[float, float]] = (),
        other_radius: float = 0.4,
    ) -> None:
        """Fuse one scan taken at (x, y, yaw). Rays that read nothing plausible are skipped; a ray that
        reaches `range_max` clears its cells and marks none occupied. A hit within `other_radius` of
        another robot (`others`) is that robot, not the map: its ray clears up to the robot only."""
        ranges = np.asarray(ranges, dtype=np.float64)
        angles = yaw + angle_min + increment * np.arange(ranges.size)
        ok = np.isfinite(ranges) & (ranges > 0.0)
        ranges, angles = np.minimum(ranges[ok], range_max), angles[ok]
        if ranges.size == 0:
            return
        c, s = np.cos(angles), np.sin(angles)
        hit = ranges < range_max - 1e-3
        hx, hy = x + ranges * c, y + ranges * s
        for ox, oy in others:
            near = hit & (np.hypot(hx - ox, hy - oy) < other_radius)
            ranges = np.where(near, np.maximum(ranges - other_radius, 0.0), ranges)
            hit &= ~near
        # free cells: samples every half cell along each ray, short of the hit's own cell
        step = self.spec.resolution / 2
        t = np.arange(0.0, range_max, step)
        along = t[None, :] < (ranges - np.where(hit, step, 0.0))[:, None]
        free = self._flat(x + t[None, :] * c[:, None], y + t[None, :] * s[:, None], along)
        occupied = self._flat(hx, hy, hit)
        update = np.zeros(self.logodds.size, dtype=np.int16)
        update[free] = MISS
        update[occupied] = HIT  # a hit outweighs a pass in the same scan (a ray grazing the edge)
        new = self.logodds.astype(np.int16).ravel() + update
        self.logodds = np.clip(new, -LOCAL_LIMIT, LOCAL_LIMIT).astype(np.int8).reshape(self.spec.shape)

    def _flat(self, px: np.ndarray, py: np.ndarray, mask: np.ndarray) -> np.ndarray:
        rows, cols = self.spec.cell_of(px[mask], py[mask])
        inside = (rows >= 0) & (rows < self.spec.height) & (cols >= 0) & (cols < self.spec.width)
        return rows[inside] * self.spec.width + cols[inside]

    def bands(self) -> list[tuple[int, int, bytes]]:
        """(first row, rows, compressed cells) of every band that changed since it was last sent, and
        of one band more in turn: a band whose message was lost reaches the peers again in time."""
        height = self.spec.height
        starts = list(range(0, height, BAND_ROWS))
        changed = [
            r for r in starts if not np.array_equal(self.logodds[r : r + BAND_ROWS], self._sent[r : r + BAND_ROWS])
        ]
        again = starts[self._next_band % len(starts)]
        self._next_band += 1
        out = []
        for r in sorted(set(changed) | {again}):
            rows = min(BAND_ROWS, height - r)
            self._sent[r : r + rows] = self.logodds[r : r + rows]
            out.append((r, rows, zlib.compress(self.logodds[r : r + rows].tobytes(), 1)))
        return out


def decode_band(spec: GridSpec, row0: int, rows: int, width: int, height: int, cells: bytes) -> np.ndarray:
    """The int8 rows of a band message; `MapError` if it does not match `spec` or its own size."""
    if (width, height) != (spec.width, spec.height) or row0 + rows > height:
        raise MapError(
            f"band rows {row0}..{row0 + rows} of a {width}x{height} grid do not fit the {spec.width}x{spec.height} map"
        )
    inflate = zlib.decompressobj()
    try:
        raw = inflate.decompress(cells, rows * width + 1)
    except zlib.error as err:
        raise MapError(f"cells are not zlib data: {err}") from None
    if len(raw) != rows * width or inflate.unconsumed_tail:
        raise MapError(f"cells hold {len(raw)}+ bytes, expected {rows * width}")
    return np.frombuffer(raw, dtype=np.int8).reshape(rows, width)


class FleetMap:
    """The merged map: every robot's latest own map, summed. Whoever listens keeps one."""

    def __init__(self, spec: GridSpec) -> None:
        self.spec = spec
        self.maps: dict[int, np.ndarray] = {}
        self.version = 0  # bumped on every band: a cheap "has it changed" for whoever derives things

    @classmethod
    def like(cls, band: LocalMap) -> FleetMap:
        """An empty map on the grid that `band` says it belongs to (for a listener without the mission)."""
        return cls(GridSpec(band.origin_x, band.origin_y, band.width, band.height, band.resolution))

    def receive(self, band: LocalMap) -> None:
        """A robot's band off the wire, merged; `MapError` if it does not fit this grid."""
        self.update(
            band.robot, band.row0, decode_band(self.spec, band.row0, band.rows, band.width, band.height, band.cells)
        )

    def update(self, robot: int, row0: int, band: np.ndarray) -> None:
        """Robot `robot`'s rows from `row0` on are now `band`."""
        self.maps.setdefault(robot, np.zeros(self.spec.shape, dtype=np.int8))[row0 : row0 + band.shape[0]] = band
        self.version += 1

    @property
    def logodds(self) -> np.ndarray:
        """The merged int16 log-odds (robots summed in id order; the sum is exact)."""
        total = np.zeros(self.spec.shape, dtype=np.int16)
        for k in sorted(self.maps):
            total += self.maps[k]
        return total


def known_free(logodds: np.ndarray) -> np.ndarray:
    return logodds <= FREE_BELOW


def known_occupied(logodds: np.ndarray) -> np.ndarray:
    return logodds >= OCCUPIED_ABOVE


def occupancy_percent(logodds: np.ndarray) -> np.ndarray:
    """ROS/Foxglove style int8 cells: -1 unknown, else p(occupied) in percent."""
    p = np.rint(100.0 / (1.0 + np.exp(-logodds.astype(np.float64) / 10.0))).astype(np.int8)
    return np.where(known_free(logodds) | known_occupied(logodds), p, np.int8(-1)).astype(np.int8)
