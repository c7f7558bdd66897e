"""Scan-to-map matching: the pose near a prediction at which a lidar scan fits an occupancy grid best.

Point-to-line ICP against the grid. The distance transform of the known-occupied cells gives every
cell its nearest occupied cell, so each scan hit finds its map counterpart by one lookup; the residual
is the hit's offset from that cell's centre along the surface normal, taken from the hit's neighbours
in the scan. Gauss-Newton over (x, y, yaw) minimizes the Huber-weighted squared residuals, starting
from the odometry's prediction. The residual is signed and linear across a surface, so the fit
converges in 2-4 steps. The plain distance field (Gauss-Newton on the bilinear distance to the nearest
occupied cell) has a V-shaped valley at every surface, its gradient flipping sign there, and zig-zags.
Measured with mapping at the estimated pose, worst position error, point-to-line against the distance
field (both holding unseen directions, below): 0.09 m against 0.24 m on the loop of tests/test_slam.py
(4 noise draws at each of -15, 0, +15 mm of lidar range offset), 0.24 m against 0.43 m on 18 random
drives of 28-48 m through 6 layouts.

Three guards keep a robot that maps at its own estimate from drifting off with its map:
- directions of (x, y, yaw) that the scan hardly sees (along a lone wall, where only noise in the
  normals and the cells' steps speaks) are held at the prediction, not fitted to that noise;
- hits count by how sure the map is of the cell they land on (`TRUST_MIN` for a cell seen once, full
  weight from `LOCAL_LIMIT`): what was seen often anchors the fit, the latest few scans less;
- a fit that agrees with the map poorly, or moves the prediction further than the odometry drifts in
  metres of travel, is rejected (`Match.accepted`) and the prediction stands.
Hits further than `CAP` from anything mapped (a new wall, a peer, a dropout) drop out of the fit.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from base.platform import wrap_angle
from mapping.grid import LOCAL_LIMIT, GridSpec, known_occupied

Pose = tuple[float, float, float]

CAP = 0.5  # m: a hit further from any occupied cell has no counterpart in the map
HUBER = 0.05  # m: beyond this a hit's pull stops growing (cells are 0.05 m, the lidar's noise 5 mm)
INLIER = 0.1  # m: a hit this close to an occupied cell after the fit agrees with the map
PRIOR = 0.01  # weight of the pull toward the prediction, per m² and rad²: a tie-breaker only
#: Information (about the number of hits squarely on a surface) below which a direction is held.
#: Measured on the drives of tests/test_slam.py: 5 let the pose slide along lone walls, 20 held so
#: much that the odometry's drift came through.
MIN_INFO = 10.0
HOLD = 1e6  # weight that holds a direction the scan cannot see at the prediction
TRUST_MIN = 0.25  # weight of a hit on a cell seen once, against one seen `LOCAL_LIMIT` log-odds' worth
ITERATIONS = 10  # Gauss-Newton steps at most
CONVERGED = 1e-4  # m and rad: a step this small ends the fit
NEAREST = 0.05  # m: a range this short is the robot's own body or a smudge, not the world
NEIGHBOURS = 0.3  # m: hits on either side of a hit further apart than this straddle an edge: no normal
MIN_HITS = 30  # scan hits (with a normal) needed to try a fit
MIN_OCCUPIED = 40  # occupied cells (2 m of wall) the map needs before a scan is matched to it
MIN_FRACTION = 0.5  # share of the hits that must agree with the map after the fit
MAX_SHIFT = 0.3  # m: a larger correction of the prediction is a wrong fit, not drift
MAX_TURN = 0.2  # rad: likewise for the heading


class NearestMap:
    """For every cell, the centre of the nearest known-occupied cell and how sure the map is of it."""

    def __init__(self, spec: GridSpec, logodds: np.ndarray) -> None:
        self.spec = spec
        occupied = known_occupied(logodds)
        self.occupied = int(occupied.sum())
        if self.occupied:
            from scipy.ndimage import distance_transform_edt  # here: 0.3-0.6 s to import, and `--help` needs none

            rows, cols = distance_transform_edt(~occupied, return_distances=False, return_indices=True)
            self.x = spec.origin_x + (cols + 0.5) * spec.resolution
            self.y = spec.origin_y + (rows + 0.5) * spec.resolution
            self.trust = np.clip(logodds[rows, cols] / LOCAL_LIMIT, TRUST_MIN, 1.0)
        else:  # nothing anywhere: every hit is an outlier
            self.x = self.y = np.full(spec.shape, np.inf)
            self.trust = np.zeros(spec.shape)

    def nearest(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Centre and trust of the nearest occupied cell to each point's cell; infinitely far for points
        off the grid."""
        rows, cols = self.spec.cell_of(x, y)
        inside = (rows >= 0) & (rows < self.spec.height) & (cols >= 0) & (cols < self.spec.width)
        rows, cols = np.where(inside, rows, 0), np.where(inside, cols, 0)
        return (
            np.where(inside, self.x[rows, cols], np.inf),
            np.where(inside, self.y[rows, cols], np.inf),
            self.trust[rows, cols],
        )


@dataclass(frozen=True)
class Scan:
    """A scan's hits that have a surface normal, in the robot's frame: each of shape (2, n)."""

    points: np.ndarray
    normals: np.ndarray

    @property
    def hits(self) -> int:
        return self.points.shape[1]

    def without(self, pose: Pose, centres: Sequence[tuple[float, float]], radius: float) -> Scan:
        """The hits that, taken at `pose`, lie further than `radius` from every one of `centres`."""
        if not centres:
            return self
        c, s = math.cos(pose[2]), math.sin(pose[2])
        px, py = self.points
        hx, hy = pose[0] + c * px - s * py, pose[1] + s * px + c * py
        keep = np.ones(px.size, dtype=bool)
        for x, y in centres:
            keep &= np.hypot(hx - x, hy - y) >= radius
        return Scan(self.points[:, keep], self.normals[:, keep])


def scan_hits(ranges: np.ndarray, angle_min: float, increment: float, range_max: float) -> Scan:
    """The hit endpoints, each with the normal of the line through its neighbours. Rays that read
    nothing (non-finite, too short, or `range_max`: no return) are left out, and so are hits at an
    edge or beside a lost return, where no surface direction is known."""
    ranges = np.asarray(ranges, dtype=np.float64)
    angles = angle_min + increment * np.arange(ranges.size)
    ok = np.isfinite(ranges) & (ranges > NEAREST) & (ranges < range_max - 1e-3)
    r = np.where(ok, ranges, 0.0)
    p = np.stack([r * np.cos(angles), r * np.sin(angles)])
    tangent = p[:, 2:] - p[:, :-2]
    length = np.hypot(*tangent)
    keep = ok[1:-1] & ok[2:] & ok[:-2] & (length <= NEIGHBOURS) & (length > 0)
    t = tangent[:, keep] / length[keep]
    return Scan(p[:, 1:-1][:, keep], np.stack([-t[1], t[0]]))


@dataclass(frozen=True)
class Match:
    """The fitted pose and how well the scan agrees with the map there."""

    pose: Pose
    hits: int
    inliers: int  # hits within `INLIER` of an occupied cell at `pose`
    residual: float  # RMS offset of the inliers along their normals (m)
    iterations: int
    held: int  # directions of (x, y, yaw) that the scan left to the prediction (a lone wall: 1)
    accepted: bool  # enough agreement, and a correction small enough to be drift


def match(
    near: NearestMap, scan: Scan, prediction: Pose, max_shift: float = MAX_SHIFT, max_turn: float = MAX_TURN
) -> Match:
    """Fit `scan` to the map of `near`, starting from `prediction`; a fit further from it than
    `max_shift` (m) or `max_turn` (rad) is not accepted."""
    start = np.array(prediction, dtype=np.float64)
    pose = start.copy()
    iterations, weak = 0, np.zeros((3, 0))
    while iterations < ITERATIONS:
        iterations += 1
        residual, far, jac, trust = _terms(near, scan, pose, CAP)
        w = np.where(far, 0.0, trust * HUBER / np.maximum(np.abs(residual), HUBER))
        information = (jac * w) @ jac.T
        values, vectors = np.linalg.eigh(information)
        weak = vectors[:, values < MIN_INFO]
        held = PRIOR * np.eye(3) + HOLD * weak @ weak.T
        off = pose - start
        off[2] = wrap_angle(off[2])
        step = np.linalg.solve(information + held, -((jac * w) @ residual + held @ off))
        pose += step
        if np.all(np.abs(step) < CONVERGED):
            break
    pose[2] = wrap_angle(pose[2])
    residual, far, _, _ = _terms(near, scan, pose, INLIER)
    inliers = int((~far).sum())
    rms = float(np.sqrt(np.mean(residual[~far] ** 2))) if inliers else math.inf
    shift = math.hypot(pose[0] - start[0], pose[1] - start[1])
    turn = abs(wrap_angle(pose[2] - start[2]))
    accepted = scan.hits >= MIN_HITS and inliers >= MIN_FRACTION * scan.hits and shift <= max_shift and turn <= max_turn
    fitted = (float(pose[0]), float(pose[1]), float(pose[2]))
    return Match(fitted, scan.hits, inliers, rms, iterations, weak.shape[1], accepted)


def _terms(
    near: NearestMap, scan: Scan, pose: np.ndarray, reach: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """At `pose`: each hit's offset from its nearest occupied cell along its normal, which hits have no
    such cell within `reach` (their offset is 0), the offsets' Jacobian in (x, y, yaw) (normals held
    fixed, shape (3, n)) and the trust of the cells."""
    (px, py), (nx, ny) = scan.points, scan.normals
    c, s = math.cos(pose[2]), math.sin(pose[2])
    rx, ry = c * px - s * py, s * px + c * py  # points and normals turned into the map's axes
    mx, my = c * nx - s * ny, s * nx + c * ny
    qx, qy, trust = near.nearest(pose[0] + rx, pose[1] + ry)
    dx, dy = pose[0] + rx - qx, pose[1] + ry - qy
    far = ~(np.hypot(dx, dy) < reach)  # off the grid (infinitely far) included
    dx, dy = np.where(far, 0.0, dx), np.where(far, 0.0, dy)
    return mx * dx + my * dy, far, np.stack([mx, my, my * rx - mx * ry]), trust
