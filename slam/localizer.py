"""One robot's pose in the shared map frame, from its wheel odometry corrected by scan matching.

The odometry drifts, but between two scans only by millimetres; so the odometry's motion since the
last scan predicts the pose, and matching the scan against the map (the robot's own or the fleet's)
corrects it. The correction is kept as the transform map -> odom (what /tf publishes): odometry
starts at the robot's true start pose, so the two frames begin as one and the transform starts at
identity. A match that fits badly is rejected, and the prediction stands: the robot dead-reckons
until the scans agree with the map again.
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Sequence

import numpy as np

from base.platform import wrap_angle
from mapping.grid import GridSpec
from slam.matcher import MAX_SHIFT, MAX_TURN, MIN_HITS, MIN_OCCUPIED, Match, NearestMap, Pose, match, scan_hits

#: Scans between rebuilds of the nearest-cell map, at most (and only when the map changed; a robot
#: fuses every 2nd scan). A rebuild costs ~2 ms on a 10 m arena's grid, a match ~0.5 ms. Measured on
#: the drives of tests/test_slam.py, mapping at the estimated pose: rebuilding for every change gave
#: the same errors as every 5th scan (worst 0.09 m) at 1.7 ms against 0.7 ms a scan (median); every
#: 10th or 20th, 0.12 m and 0.23 m: matching misses the newest walls for too long.
REBUILD_EVERY = 5
#: m around another robot's estimate within which scan hits are that robot, not the map: left out of
#: the match (its half-diagonal, 0.30 m, and the two estimates' errors). Exploring seed 2, peers
#: passing a robot that turned in place pulled its estimate 0.28 m and 8° off in ten scans, for good.
PEER_RADIUS = 0.4
#: A fit may move the prediction by what the odometry can have drifted since the last accepted fit
#: (`world.sensors.Realism`: 1 % scale and 0.5 °/m heading, the worst draws 2-3 times that), plus what a
#: map that changed under it (a peer's band arriving) may shift by; a little more for every scan
#: rejected in a row, so that consistent evidence wins in the end; never more than the matcher's own
#: limits (`slam.matcher.MAX_SHIFT`, `MAX_TURN`).
SHIFT_FLOOR, SHIFT_PER_M, SHIFT_PER_REJECT = 0.05, 0.05, 0.005  # m, m per m, m per scan
TURN_FLOOR, TURN_PER_M, TURN_PER_RAD, TURN_PER_REJECT = 0.03, 0.03, 0.03, 0.002  # rad, per m, per rad, per scan
TIMINGS = 10_000  # per-call CPU times kept for benchmarks (1000 s of scans at 10 Hz)


def compose(a: Pose, b: Pose) -> Pose:
    """The pose b, given in frame a, in a's parent frame."""
    c, s = math.cos(a[2]), math.sin(a[2])
    return a[0] + c * b[0] - s * b[1], a[1] + s * b[0] + c * b[1], wrap_angle(a[2] + b[2])


def inverse(a: Pose) -> Pose:
    c, s = math.cos(a[2]), math.sin(a[2])
    return -c * a[0] - s * a[1], s * a[0] - c * a[1], wrap_angle(-a[2])


class Localizer:
    """One per robot: call `locate` with every scan and the odometry of the same tick."""

    def __init__(self, grid: GridSpec, match: bool = True) -> None:
        self.grid = grid
        self.match = match
        self._correction: Pose = (0.0, 0.0, 0.0)
        self._near: NearestMap | None = None
        self._near_version: int | None = None
        self._since_rebuild = 0
        self.last: Match | None = None  # the latest fit tried, accepted or not
        self.accepted = 0
        self.rejected = 0
        self.skipped = 0  # scans not matched: no map yet, or too few hits
        self.rebuilds = 0
        self._last_odom: Pose | None = None
        self._travel = (0.0, 0.0, 0)  # since the last accepted fit: metres, radians, scans rejected
        self._fitted = False  # before a first fit, a fit may move the prediction as far as the matcher allows
        #: (CPU seconds, whether the nearest-cell map was rebuilt) of the latest matching calls
        self.timings: deque[tuple[float, bool]] = deque(maxlen=TIMINGS)

    @property
    def correction(self) -> Pose:
        """The transform map -> odom: the map-frame pose is `compose(correction, odom)`."""
        return self._correction

    def locate(
        self,
        odom: Pose,
        ranges: np.ndarray,
        angle_min: float,
        increment: float,
        range_max: float,
        logodds: np.ndarray | None,
        version: int,
        peers: Sequence[tuple[float, float]] = (),
    ) -> Pose:
        """The pose in the map frame. `odom`: the wheel odometry's pose (odom frame); `logodds`: the map
        to match against and `version`, a number that changes whenever the map does; `peers`: where
        the other robots are (map frame), whose hits are not matched. With `match` off (dead
        reckoning), the odometry's pose unchanged."""
        if not self.match:
            return odom
        started = time.process_time()
        pose = compose(self._correction, odom)
        self._moved(odom)
        rebuilt = self._refresh(logodds, version)
        scan = scan_hits(ranges, angle_min, increment, range_max).without(pose, peers, PEER_RADIUS)
        if self._near is None or self._near.occupied < MIN_OCCUPIED or scan.hits < MIN_HITS:
            self.skipped += 1
        else:
            self.last = match(self._near, scan, pose, *self.allowance())
            if self.last.accepted:
                pose = self.last.pose
                self._correction = compose(pose, inverse(odom))
                self.accepted += 1
                self._travel, self._fitted = (0.0, 0.0, 0), True
            else:
                self.rejected += 1
                self._travel = (*self._travel[:2], self._travel[2] + 1)
        self.timings.append((time.process_time() - started, rebuilt))
        return pose

    def allowance(self) -> tuple[float, float]:
        """How far (m, rad) a fit may move the prediction now."""
        if not self._fitted:
            return MAX_SHIFT, MAX_TURN
        metres, radians, rejected = self._travel
        shift = SHIFT_FLOOR + SHIFT_PER_M * metres + SHIFT_PER_REJECT * rejected
        turn = TURN_FLOOR + TURN_PER_M * metres + TURN_PER_RAD * radians + TURN_PER_REJECT * rejected
        return min(shift, MAX_SHIFT), min(turn, MAX_TURN)

    def _moved(self, odom: Pose) -> None:
        if self._last_odom is not None:
            step = compose(inverse(self._last_odom), odom)
            metres, radians, rejected = self._travel
            self._travel = (metres + math.hypot(step[0], step[1]), radians + abs(step[2]), rejected)
        self._last_odom = odom

    def _refresh(self, logodds: np.ndarray | None, version: int) -> bool:
        """Rebuild the nearest-cell map if the map changed, at most every `REBUILD_EVERY` scans: True if so."""
        self._since_rebuild += 1
        if logodds is None:
            self._near, self._near_version = None, None
            return False
        if version == self._near_version or (self._near is not None and self._since_rebuild < REBUILD_EVERY):
            return False
        self._near = NearestMap(self.grid, logodds)
        self._near_version = version
        self._since_rebuild = 0
        self.rebuilds += 1
        return True
