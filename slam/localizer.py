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

import numpy as np

from base.platform import wrap_angle
from mapping.grid import GridSpec
from slam.matcher import MIN_HITS, MIN_OCCUPIED, Match, NearestMap, Pose, match, scan_hits

#: Scans between rebuilds of the nearest-cell map, at most (and only when the map changed; a robot
#: fuses every 2nd scan). A rebuild costs ~2 ms on a 10 m arena's grid, a match ~0.5 ms. Measured on
#: the drives of tests/test_slam.py, mapping at the estimated pose: rebuilding for every change gave
#: the same errors as every 5th scan (worst 0.09 m) at 1.7 ms against 0.7 ms a scan (median); every
#: 10th or 20th, 0.12 m and 0.23 m: matching misses the newest walls for too long.
REBUILD_EVERY = 5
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
    ) -> Pose:
        """The pose in the map frame. `odom`: the wheel odometry's pose (odom frame); `logodds`: the map
        to match against and `version`, a number that changes whenever the map does. With `match`
        off (dead reckoning), the odometry's pose unchanged."""
        if not self.match:
            return odom
        started = time.process_time()
        pose = compose(self._correction, odom)
        rebuilt = self._refresh(logodds, version)
        scan = scan_hits(ranges, angle_min, increment, range_max)
        if self._near is None or self._near.occupied < MIN_OCCUPIED or scan.hits < MIN_HITS:
            self.skipped += 1
        else:
            self.last = match(self._near, scan, pose)
            if self.last.accepted:
                pose = self.last.pose
                self._correction = compose(pose, inverse(odom))
                self.accepted += 1
            else:
                self.rejected += 1
        self.timings.append((time.process_time() - started, rebuilt))
        return pose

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
