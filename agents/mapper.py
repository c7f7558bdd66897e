"""An agent's part in the fleet's shared map.

Every agent maps on its own: it fuses its own scans into its own log-odds grid and publishes that
grid, in bands of rows, once a second of sim time. Nobody owns the fleet's map: whoever listens
(the other agents when exploring, the logger, `dream run`) sums the latest grids. There is no
mapping process to fail or to wait for, each robot's map is its own evidence, and a sum of log-odds
does not depend on who receives what in which order. Exploring, peers are not obstacles: hits within
reach of a peer's latest pose estimate clear up to the peer and mark nothing (in a goal mission the
agent hears no peer's pose, and a peer it sees is mapped until its cells are seen free again).

Scans are fused at the pose the robot's localization estimates (`slam.Localizer`), which matches
each scan against `reference()`: this robot's own map as it is now, plus its peers' latest maps.
"""

from __future__ import annotations

import numpy as np

from mapping.frontiers import interior, lattice, open_points
from mapping.grid import FleetMap, GridSpec, LocalGrid
from protocol.messages import LidarScan, LocalMap, MissionSpec, PoseEstimate

SCAN_EVERY = 2  # ticks between scans fused: the robot moves at most 10 cm in between
MAP_EVERY = 10  # ticks between map messages: 1 Hz of sim time


class Mapper:
    def __init__(self, robot: int, spec: MissionSpec) -> None:
        self.robot = robot
        self.grid = GridSpec.for_arena(spec.arena)
        self.own = LocalGrid(self.grid)
        self.fleet = FleetMap(self.grid)
        self.peers: dict[int, tuple[float, float]] = {}
        self.lattice = lattice(spec.arena)
        self.inside = interior(self.grid, spec.arena)
        self.scans = 0
        self._open: tuple[int, list[int]] | None = None  # (fleet map version, open lattice points)

    def on_peer(self, pose: PoseEstimate) -> None:
        self.peers[pose.robot] = (pose.x, pose.y)

    def on_scan(self, scan: LidarScan, x: float, y: float, yaw: float) -> None:
        """Fuse the scan of the tick (taken at the pose estimated for it), every `SCAN_EVERY` ticks."""
        if scan.tick % SCAN_EVERY:
            return
        others = [p for k, p in self.peers.items() if k != self.robot]
        self.own.integrate(
            x,
            y,
            yaw,
            np.asarray(scan.ranges),
            scan.angle_min,
            scan.angle_increment,
            scan.range_max,
            others,
        )
        self.scans += 1

    def messages(self, tick: int, stamp: float) -> list[LocalMap]:
        """The bands to publish now (every `MAP_EVERY` ticks, once the first scan is in)."""
        if tick % MAP_EVERY or not self.scans:
            return []
        g = self.grid
        out = []
        for row0, rows, cells in self.own.bands():
            self.fleet.update(self.robot, row0, self.own.logodds[row0 : row0 + rows])
            out.append(
                LocalMap(
                    stamp=stamp,
                    robot=self.robot,
                    tick=tick,
                    resolution=g.resolution,
                    origin_x=g.origin_x,
                    origin_y=g.origin_y,
                    width=g.width,
                    height=g.height,
                    row0=row0,
                    rows=rows,
                    cells=cells,
                )
            )
        return out

    def reference(self) -> tuple[np.ndarray, int]:
        """The map a scan is matched against, and a number that changes when it does: this robot's own
        map as it is now (the fleet map holds it only as last sent) plus every peer's latest."""
        total = self.own.logodds.astype(np.int16)
        for k, cells in self.fleet.maps.items():
            if k != self.robot:
                total += cells
        return total, self.scans + self.fleet.version

    def on_map(self, msg: LocalMap) -> None:
        """A peer's band; `mapping.grid.MapError` if it does not fit this mission's grid."""
        if msg.robot != self.robot:
            self.fleet.receive(msg)

    def open_goals(self) -> list[int] | None:
        """Lattice points worth exploring in the merged map; None before this robot's own map is in it."""
        if self.robot not in self.fleet.maps:
            return None
        if self._open is None or self._open[0] != self.fleet.version:
            self._open = (self.fleet.version, open_points(self.fleet.logodds, self.grid, self.lattice, self.inside))
        return self._open[1]
