"""The world core: a PyBullet scene of walls, obstacles and differential-drive robots with lidars.

One class, used by the world process, by the training environments and by tests, so that all of
them see the same lidar and the same physics. It knows nothing of Zenoh.

Robots move kinematically (unicycle model, velocity limits of a Pioneer P3-DX); PyBullet provides
the geometry: ray casts for the lidar and contact tests for collisions. A robot whose move would
touch anything is put back where it was, stopped, and a collision is counted.

Ideal by default: an exact lidar, the true pose as odometry, a commanded velocity reached in one
tick. With a `Realism` (`world.sensors`) it is the realistic world: the lidar is noisy, the
odometry integrates noisy wheel travel and drifts, and velocities ramp at the P3-DX's acceleration
limits. `truth()` is the ground truth in both.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pybullet as pb

from base.platform import (
    LIDAR_HEIGHT,
    OMEGA_MAX,
    ROBOT_HEIGHT,
    ROBOT_LENGTH,
    ROBOT_WIDTH,
    V_MAX,
    V_REVERSE,
    WALL_THICKNESS,
    LidarGeometry,
    Ramp,
    wrap_angle,
)
from protocol.messages import MissionSpec, Obstacle, Pose2D, WorldTruth
from world.sensors import NoisyLidar, OdometryReading, Realism, WheelOdometry

OBSTACLE_HEIGHT = 0.5
RAMP = Ramp()  # the P3-DX's acceleration limits, which the realistic world holds its robots to


@dataclass
class RobotState:
    x: float
    y: float
    yaw: float
    v: float = 0.0
    omega: float = 0.0
    distance: float = 0.0
    collisions: int = 0
    in_contact: bool = False


class World:
    """A PyBullet DIRECT client holding one mission layout. Use as a context manager, or `close()`.

    `realism`: the realistic world's errors and their seed (None: the ideal world)."""

    def __init__(
        self, spec: MissionSpec, lidar: LidarGeometry = LidarGeometry(), realism: Realism | None = None
    ) -> None:
        self.spec = spec
        self.lidar = lidar
        self.realism = realism
        self._lidars: list[NoisyLidar] = []
        self._odometry: list[WheelOdometry] = []
        self.dt = spec.dt
        self.tick = 0
        self.client = pb.connect(pb.DIRECT)
        self._robot_shape = pb.createCollisionShape(
            pb.GEOM_BOX, halfExtents=[ROBOT_LENGTH / 2, ROBOT_WIDTH / 2, ROBOT_HEIGHT / 2], physicsClientId=self.client
        )
        self._build_walls(spec.arena)
        self.obstacle_ids = [self._add_obstacle(ob) for ob in spec.obstacles]
        self.robots: list[RobotState] = []
        self.robot_ids: list[int] = []
        for start in spec.starts:
            self.add_robot(start)
        angles = lidar.angles()
        self._ray_cos, self._ray_sin = np.cos(angles), np.sin(angles)

    # ------------------------------------------------------------ scene
    def _body(self, shape: int, x: float, y: float, z: float, yaw: float = 0.0, mass: float = 0.0) -> int:
        return pb.createMultiBody(
            baseMass=mass,
            baseCollisionShapeIndex=shape,
            basePosition=[x, y, z],
            baseOrientation=pb.getQuaternionFromEuler([0, 0, yaw]),
            physicsClientId=self.client,
        )

    def _build_walls(self, arena: float) -> None:
        h, t = arena / 2, WALL_THICKNESS
        long = pb.createCollisionShape(
            pb.GEOM_BOX, halfExtents=[h + t, t / 2, OBSTACLE_HEIGHT / 2], physicsClientId=self.client
        )
        for x, y, yaw in (
            (0, h + t / 2, 0),
            (0, -h - t / 2, 0),
            (h + t / 2, 0, math.pi / 2),
            (-h - t / 2, 0, math.pi / 2),
        ):
            self._body(long, x, y, OBSTACLE_HEIGHT / 2, yaw)

    def _add_obstacle(self, ob: Obstacle) -> int:
        if ob.shape == "cylinder":
            shape = pb.createCollisionShape(
                pb.GEOM_CYLINDER, radius=ob.size_x / 2, height=OBSTACLE_HEIGHT, physicsClientId=self.client
            )
        else:
            shape = pb.createCollisionShape(
                pb.GEOM_BOX,
                halfExtents=[ob.size_x / 2, ob.size_y / 2, OBSTACLE_HEIGHT / 2],
                physicsClientId=self.client,
            )
        return self._body(shape, ob.x, ob.y, OBSTACLE_HEIGHT / 2, ob.yaw)

    def add_robot(self, pose: Pose2D) -> int:
        """Add a robot at `pose`; robots have mass so that PyBullet reports their contacts."""
        k = len(self.robots)
        self.robots.append(RobotState(pose.x, pose.y, pose.yaw))
        self.robot_ids.append(self._body(self._robot_shape, pose.x, pose.y, ROBOT_HEIGHT / 2, pose.yaw, mass=1.0))
        if self.realism is not None:
            self._lidars.append(NoisyLidar(self.realism, k, self.lidar.range_max))
            self._odometry.append(WheelOdometry(self.realism, k, pose.x, pose.y, pose.yaw))
        return k

    def place_robot(self, k: int, pose: Pose2D) -> None:
        """Teleport robot `k` (for training resets); its counters are cleared, its odometry set there."""
        self.robots[k] = RobotState(pose.x, pose.y, pose.yaw)
        if self._odometry:
            self._odometry[k].reset(pose.x, pose.y, pose.yaw)
        self._sync(k)

    def _sync(self, k: int) -> None:
        r = self.robots[k]
        pb.resetBasePositionAndOrientation(
            self.robot_ids[k],
            [r.x, r.y, ROBOT_HEIGHT / 2],
            pb.getQuaternionFromEuler([0, 0, r.yaw]),
            physicsClientId=self.client,
        )

    # ------------------------------------------------------------ stepping
    def step(self, commands: dict[int, tuple[float, float]]) -> list[int]:
        """Advance one tick; `commands` maps robot -> (v, omega), clipped to the P3-DX limits.

        Robots without a command stand still (in the realistic world: brake to a stop at the
        acceleration limits, as they approach any command). Returns the robots that collided in this
        tick. A robot that would touch something does not move forward, and stops at once; it still
        turns in place when the turn alone is free, as a differential drive can (without that, a
        policy that keeps asking for the same blocked move while its lidar shows the same scene is
        stuck for good).
        """
        old = [(r.x, r.y, r.yaw) for r in self.robots]
        for k, r in enumerate(self.robots):
            v, w = commands.get(k, (0.0, 0.0))
            v = float(np.clip(v, -V_REVERSE, V_MAX)) if math.isfinite(v) else 0.0
            w = float(np.clip(w, -OMEGA_MAX, OMEGA_MAX)) if math.isfinite(w) else 0.0
            r.v, r.omega = (v, w) if self.realism is None else RAMP.step(r.v, r.omega, v, w, self.dt)
            mid = r.yaw + r.omega * self.dt / 2
            r.x += r.v * math.cos(mid) * self.dt
            r.y += r.v * math.sin(mid) * self.dt
            r.yaw = wrap_angle(r.yaw + r.omega * self.dt)
            self._sync(k)
        hit = self._in_contact()
        for k in hit:  # blocked: the drive into the obstacle is undone, the turn kept where it is free
            r = self.robots[k]
            r.x, r.y = old[k][:2]
            r.v = 0.0
            self._sync(k)
        free = set(hit) - set(self._in_contact()) if hit else set()
        for k, r in enumerate(self.robots):
            if k in hit:
                if not r.in_contact:
                    r.collisions += 1
                if k not in free:
                    r.yaw = old[k][2]
                    r.omega = 0.0
                    self._sync(k)
            else:
                r.distance += math.hypot(r.x - old[k][0], r.y - old[k][1])
            r.in_contact = k in hit
        for odometry, r, before in zip(self._odometry, self.robots, old):
            odometry.update(before, (r.x, r.y, r.yaw), self.dt)
        self.tick += 1
        return hit

    def _in_contact(self) -> list[int]:
        pb.performCollisionDetection(physicsClientId=self.client)
        return [
            k for k, body in enumerate(self.robot_ids) if pb.getContactPoints(bodyA=body, physicsClientId=self.client)
        ]

    @property
    def sim_time(self) -> float:
        return self.tick * self.dt

    # ------------------------------------------------------------ truth
    def within(self, points: tuple[Pose2D, ...], radius: float) -> list[int]:
        """Per robot, the index of the nearest of `points` at most `radius` away (-1: none), as the
        agents judge arrival (`agents.tasks.TaskFollower`)."""
        if not points or not self.robots:
            return [-1] * len(self.robots)
        diff = np.array([[r.x, r.y] for r in self.robots])[:, None] - np.array([[p.x, p.y] for p in points])[None]
        d = np.hypot(diff[..., 0], diff[..., 1])
        nearest = d.argmin(axis=1)
        return [int(g) if d[k, g] <= radius else -1 for k, g in enumerate(nearest)]

    def truth(self) -> WorldTruth:
        """Where every robot really is now, and what it has hit: what a run is judged by."""
        rs, radius = self.robots, self.spec.goal_radius
        return WorldTruth(
            stamp=self.sim_time,
            tick=self.tick,
            x=tuple(r.x for r in rs),
            y=tuple(r.y for r in rs),
            yaw=tuple(r.yaw for r in rs),
            collisions=tuple(r.collisions for r in rs),
            in_contact=tuple(k for k, r in enumerate(rs) if r.in_contact),
            goal=tuple(self.within(self.spec.goals, radius)),
            dock=tuple(self.within(self.spec.homes, radius)),
        )

    # ------------------------------------------------------------ sensing
    def odometry(self, k: int) -> OdometryReading:
        """What robot `k`'s wheel odometry reports: the truth in the ideal world, a drifting
        estimate in the realistic one."""
        if self._odometry:
            return self._odometry[k].reading
        r = self.robots[k]
        return OdometryReading(r.x, r.y, r.yaw, r.v, r.omega)

    def scans(self, robots: list[int] | None = None, exact: bool = False) -> np.ndarray:
        """Lidar ranges in metres, one row per robot (range_max where nothing is hit): what the
        lidars read, a new scan each call in the realistic world; `exact`: the true ranges.

        All robots' rays go to PyBullet in one batch. Rays start at the lidar inside the robot's
        own box: Bullet ignores the shape that a ray starts in, so a robot never sees itself.
        """
        robots = list(range(len(self.robots))) if robots is None else robots
        rng, n = self.lidar.range_max, self.lidar.rays
        starts, ends = [], []
        for k in robots:
            r = self.robots[k]
            c, s = math.cos(r.yaw), math.sin(r.yaw)
            dx = c * self._ray_cos - s * self._ray_sin
            dy = s * self._ray_cos + c * self._ray_sin
            starts += [[r.x, r.y, LIDAR_HEIGHT]] * n
            ends.append(np.stack([r.x + rng * dx, r.y + rng * dy, np.full(n, LIDAR_HEIGHT)], axis=1))
        if not robots:
            return np.zeros((0, n))
        hits = pb.rayTestBatch(starts, np.concatenate(ends).tolist(), physicsClientId=self.client)
        ranges = np.array([h[2] for h in hits], dtype=np.float64).reshape(len(robots), n) * rng
        if exact or not self._lidars:
            return ranges
        return np.stack([self._lidars[k].read(row) for k, row in zip(robots, ranges)])

    def close(self) -> None:
        if self.client is not None and pb.isConnected(physicsClientId=self.client):
            pb.disconnect(physicsClientId=self.client)
        self.client = None

    def __enter__(self) -> World:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
